//! Generating grasps: an object as the camera sees it in, hands in the same frame out.
//!
//! This is what the node and `generate` call. It owns the whole serving path: condition to the
//! model's frame, standardisation, the decoder (small-batch kernel), unstandardisation and the
//! mapping back to the camera frame.

use std::path::Path;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::data::features::{condition_in_model_frame, hand_to_camera_frame};
use crate::layout::{condition, hand, MANO_POSE_DIM, NUM_CORNERS, NUM_JOINTS};
use crate::model::kernels::{KernelError, PackedMlp, Scratch};
use crate::model::latent_bank::LatentBank;
use crate::model::pool::for_each_item;
use crate::model_dir::quality_calibration::QualityCalibration;
use crate::model_dir::synthetic::synthetic_bundle;
use crate::model_dir::{ModelBundle, ModelConfig, ModelError, Scalers};

/// The object the decoder is conditioned on, in an OpenGL-convention camera frame, metres.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectCondition {
    pub obj_trans: [f32; 3],
    /// Axis-angle, radians.
    pub obj_rot: [f32; 3],
    /// Box corners after the object pose, in HO-3D objCorners3D order.
    pub corners: [[f32; 3]; NUM_CORNERS],
}

impl ObjectCondition {
    /// The 30 raw values in `layout::condition` order.
    pub fn to_vector(&self) -> Vec<f32> {
        let mut v = Vec::with_capacity(condition::DIM);
        v.extend_from_slice(&self.obj_trans);
        v.extend_from_slice(&self.obj_rot);
        self.corners.iter().for_each(|c| v.extend_from_slice(c));
        v
    }

    pub fn from_vector(v: &[f32]) -> Self {
        assert_eq!(v.len(), condition::DIM);
        let mut corners = [[0f32; 3]; NUM_CORNERS];
        for (k, c) in corners.iter_mut().enumerate() {
            c.copy_from_slice(&v[condition::CORNERS.start + 3 * k..][..3]);
        }
        Self {
            obj_trans: v[0..3].try_into().unwrap(),
            obj_rot: v[3..6].try_into().unwrap(),
            corners,
        }
    }
}

/// One generated hand, in the frame of the condition it was generated for.
#[derive(Debug, Clone, PartialEq)]
pub struct HandSample {
    /// 21 joints in HO-3D order, metres.
    pub joints: [[f32; 3]; NUM_JOINTS],
    /// MANO pose: global axis-angle then 15 local axis-angles, radians.
    pub mano_pose: [f32; MANO_POSE_DIM],
    /// MANO translation, metres.
    pub mano_trans: [f32; 3],
}

impl HandSample {
    pub fn from_vector(v: &[f32]) -> Self {
        assert_eq!(v.len(), hand::DIM);
        let mut joints = [[0f32; 3]; NUM_JOINTS];
        for (j, p) in joints.iter_mut().enumerate() {
            p.copy_from_slice(&v[hand::JOINTS.start + 3 * j..][..3]);
        }
        Self {
            joints,
            mano_pose: v[hand::POSE.range()].try_into().unwrap(),
            mano_trans: v[hand::TRANS.range()].try_into().unwrap(),
        }
    }

    /// The 114 raw values in `layout::hand` order.
    pub fn to_vector(&self) -> Vec<f32> {
        let mut v = Vec::with_capacity(hand::DIM);
        v.extend_from_slice(&self.mano_pose);
        v.extend_from_slice(&self.mano_trans);
        self.joints.iter().for_each(|j| v.extend_from_slice(j));
        v
    }
}

#[derive(Debug, thiserror::Error)]
pub enum SamplerError {
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error("{0}: the model has no fitted scalers (an imported checkpoint?), so it cannot generate hands in metres; `decode` works in standardised units")]
    NoScalers(String),
    #[error(transparent)]
    Kernel(#[from] KernelError),
}

/// A model ready to serve: decoder kernel plus scalers, feature frame and latent prior.
pub struct GraspModel {
    config: ModelConfig,
    scalers: Scalers,
    decoder: PackedMlp,
    /// Where latents come from: the model's bank of training posteriors, or N(0, I) without one.
    latent_bank: Option<LatentBank>,
    /// The training hands' figures that score its grasps (`quality`); `None` without one.
    calibration: Option<QualityCalibration>,
}

impl GraspModel {
    /// Loads a model directory; every error names the file and what was wrong.
    pub fn load(dir: &Path) -> Result<GraspModel, SamplerError> {
        let bundle = ModelBundle::load(dir)?;
        Self::from_bundle(bundle).map_err(|e| match e {
            SamplerError::NoScalers(_) => {
                SamplerError::NoScalers(dir.join("config.json").display().to_string())
            }
            other => other,
        })
    }

    /// Builds the serving model from a bundle; fails when the bundle has no scalers or the serving
    /// kernel asked for (`model::kernels::KERNEL_ENV`) cannot run here.
    pub fn from_bundle(bundle: ModelBundle) -> Result<GraspModel, SamplerError> {
        let Some(scalers) = bundle.config.scalers.clone() else {
            return Err(SamplerError::NoScalers(format!("model {}", bundle.config.model_id)));
        };
        let decoder = crate::model::decoder_kernel(&bundle.config.arch, &bundle.weights)?;
        Ok(GraspModel {
            config: bundle.config,
            scalers,
            decoder,
            latent_bank: bundle.latent_bank,
            calibration: bundle.quality_calibration,
        })
    }

    /// A model of random weights and plausible scalers ([`synthetic_bundle`]): the serving cost of
    /// a real one, for tests and benchmarks; its hands mean nothing. Fails only as
    /// [`from_bundle`](Self::from_bundle) does for the kernel.
    pub fn synthetic(seed: u64) -> Result<GraspModel, SamplerError> {
        GraspModel::from_bundle(synthetic_bundle(seed))
    }

    /// The same model sampling N(0, I) even if it has a latent bank (`eval --latents standard`).
    pub fn with_standard_prior(self) -> GraspModel {
        GraspModel { latent_bank: None, ..self }
    }

    /// The same model scoring its grasps with `calibration` (or scoring none).
    pub fn with_quality_calibration(self, calibration: Option<QualityCalibration>) -> GraspModel {
        GraspModel { calibration, ..self }
    }

    /// The quality calibration of its directory (`quality_calibration.json`), when it has one.
    pub fn quality_calibration(&self) -> Option<&QualityCalibration> {
        self.calibration.as_ref()
    }

    /// Entries of the latent bank the model samples from; 0 when it samples N(0, I).
    pub fn latent_bank_entries(&self) -> usize {
        self.latent_bank.as_ref().map_or(0, LatentBank::entries)
    }

    /// Where its latents come from, in words: `a bank of N training posteriors` or `N(0, I)`.
    pub fn latent_source(&self) -> String {
        match self.latent_bank_entries() {
            0 => "N(0, I)".into(),
            n => format!("a bank of {n} training posteriors"),
        }
    }

    /// The serving kernel's name (`avx512`, `avx2`, `portable`).
    pub fn kernel_name(&self) -> &'static str {
        self.decoder.isa().name()
    }

    pub fn config(&self) -> &ModelConfig {
        &self.config
    }

    pub fn model_id(&self) -> &str {
        &self.config.model_id
    }

    pub fn latent_dim(&self) -> usize {
        self.config.arch.latent_dim
    }

    /// The decoder's condition input for a raw camera-frame condition: in the model's frame, standardised.
    pub fn standardised_condition(&self, cond_cam: &[f32]) -> Vec<f32> {
        let mut cond = condition_in_model_frame(self.config.features.frame, cond_cam);
        self.scalers.condition.standardise(&mut cond);
        cond
    }

    /// The decoder alone: `[n, 114]` standardised hands in the model's frame, one per latent vector.
    pub fn decode_standardised(
        &self,
        cond_std: &[f32],
        latents: &[f32],
        scratch: &mut Scratch,
    ) -> Vec<f32> {
        let latent = self.latent_dim();
        assert_eq!(latents.len() % latent, 0, "latents are not a whole number of vectors");
        let n = latents.len() / latent;
        let mut input = vec![0.0; n * (latent + cond_std.len())];
        write_decoder_rows(&mut input, latents, latent, cond_std);
        let mut decoded = Vec::new();
        self.decoder.forward(&input, n, scratch, &mut decoded);
        decoded
    }

    /// Unstandardises decoded hands and maps them to the camera frame of `cond_cam`.
    pub fn hands_in_camera_frame(
        &self,
        cond_cam: &[f32],
        mut decoded_std: Vec<f32>,
    ) -> Vec<HandSample> {
        self.scalers.hand.unstandardise(&mut decoded_std);
        decoded_std
            .chunks_exact(hand::DIM)
            .map(|h| {
                HandSample::from_vector(&hand_to_camera_frame(
                    self.config.features.frame,
                    cond_cam,
                    h,
                ))
            })
            .collect()
    }

    pub fn scalers(&self) -> &Scalers {
        &self.scalers
    }

    /// The `k` grasps one request gets for a raw camera-frame condition: `k * oversample` draws
    /// of [`GraspModel::latents`], decoded as one batch, of which `k` [`representatives`] are kept
    /// (with `oversample` 1, or `k` 1, the draws themselves). Draw 0 is always sample 0.
    pub fn sample(
        &self,
        cond_cam: &[f32],
        seed: u64,
        stamp: (i32, u32),
        k: usize,
        oversample: usize,
        scratch: &mut Scratch,
    ) -> Vec<HandSample> {
        let draws = self
            .draw_objects(
                &[cond_cam],
                seed,
                stamp,
                k * effective_oversample(k, oversample),
                scratch,
            )
            .pop()
            .unwrap_or_default();
        keep_representatives(draws, k)
    }

    /// `count` draws for each object of one request, all objects decoded as one batch
    /// (`objects x count` rows). Object `i`'s latents are [`GraspModel::latents`] of
    /// [`object_seed`]`(seed, i)`: a function of (seed, stamp, object index, draw index) alone, so
    /// objects are independent of each other and object 0 draws what a single object draws.
    pub fn draw_objects(
        &self,
        conds_cam: &[&[f32]],
        seed: u64,
        stamp: (i32, u32),
        count: usize,
        scratch: &mut Scratch,
    ) -> Vec<Vec<HandSample>> {
        let row = self.latent_dim() + condition::DIM;
        // the objects' inputs and hands are shared between the decoder's threads, object by object
        let mut input = vec![0.0; conds_cam.len() * count * row];
        let mut object_inputs: Vec<&mut [f32]> = input.chunks_mut((count * row).max(1)).collect();
        for_each_item(scratch.pool(), &mut object_inputs, &|i, rows| {
            self.fill_decoder_input(conds_cam[i], object_seed(seed, i), stamp, count, rows)
        });
        let mut decoded = Vec::new();
        self.decoder.forward(&input, conds_cam.len() * count, scratch, &mut decoded);
        let mut hands: Vec<Vec<HandSample>> = vec![Vec::new(); conds_cam.len()];
        let object_rows =
            |i: usize| decoded[i * count * hand::DIM..(i + 1) * count * hand::DIM].to_vec();
        for_each_item(scratch.pool(), &mut hands, &|i, hands| {
            *hands = self.hands_in_camera_frame(conds_cam[i], object_rows(i))
        });
        hands
    }

    /// One object's `count` decoder input rows: its latents, each followed by its standardised
    /// condition.
    fn fill_decoder_input(
        &self,
        cond_cam: &[f32],
        seed: u64,
        stamp: (i32, u32),
        count: usize,
        rows: &mut [f32],
    ) {
        write_decoder_rows(
            rows,
            &self.latents(seed, stamp, count),
            self.latent_dim(),
            &self.standardised_condition(cond_cam),
        );
    }

    /// `count` latents for one request, `[count, latent]`, a function of (seed, stamp, count)
    /// alone: the standard normal draws of [`latents_for`], each turned into a draw of one bank
    /// entry's Gaussian when the model has a bank. The entries are stratified: the bank, in
    /// training-row order (sequence by sequence), is cut into `count` equal strata, turned by an
    /// offset drawn for the request, and draw `i` takes an entry at a random place in stratum `i`.
    /// So a request's draws spread over the training sequences instead of repeating some and
    /// missing others, and draw 0, like every draw, is equally likely to be any entry.
    ///
    /// Why a bank (`model::latent_bank`): bank draws decode nearer the held-out grasps than draws
    /// from N(0, I), and stratified ones cover more of them (figures in docs/accuracy_history.md).
    pub fn latents(&self, seed: u64, stamp: (i32, u32), count: usize) -> Vec<f32> {
        let dim = self.latent_dim();
        let mut latents = latents_for(seed, stamp.0, stamp.1, count, dim);
        if let Some(bank) = &self.latent_bank {
            let (sec, nsec) = (stamp.0 as u32 as u64, stamp.1 as u64);
            let offset = unit_interval(mix(&[seed, sec, nsec, BANK_OFFSET_WORD]));
            for (i, z) in latents.chunks_exact_mut(dim).enumerate() {
                let entry = bank.stratified_entry(
                    i,
                    count,
                    offset,
                    unit_interval(mix(&[seed, sec, nsec, i as u64, BANK_ENTRY_WORD])),
                );
                bank.draw_in_place(entry, z);
            }
        }
        latents
    }

    /// The dissertation's one-sample draw, decoded: z ~ N(0, I) (sample index 0 of the stamp, bank
    /// or not), standardised, in the model's frame, where its metric is taken (`eval`'s std_mse).
    pub fn standard_draw_standardised(
        &self,
        cond_cam: &[f32],
        seed: u64,
        stamp: (i32, u32),
        scratch: &mut Scratch,
    ) -> Vec<f32> {
        let z = latent_for(seed, stamp.0, stamp.1, 0, self.latent_dim());
        self.decode_standardised(&self.standardised_condition(cond_cam), &z, scratch)
    }
}

/// The decoder's input rows: each latent vector of `latents` (`latent` floats each), followed by
/// the standardised condition, one row per vector, written into `rows`.
fn write_decoder_rows(rows: &mut [f32], latents: &[f32], latent: usize, cond_std: &[f32]) {
    for (row, z) in rows.chunks_exact_mut(latent + cond_std.len()).zip(latents.chunks_exact(latent))
    {
        let (row_z, row_cond) = row.split_at_mut(latent);
        row_z.copy_from_slice(z);
        row_cond.copy_from_slice(cond_std);
    }
}

/// Set the hashes that place a request's strata and a draw in its stratum apart from the one that
/// seeds each normal draw.
const BANK_ENTRY_WORD: u64 = 0xB4_4E_4B;
const BANK_OFFSET_WORD: u64 = 0x0FF_5E7;

/// A hash's top 53 bits as a number in [0, 1).
fn unit_interval(hash: u64) -> f64 {
    (hash >> 11) as f64 / (1u64 << 53) as f64
}

/// Draws per published grasp, by default (the node's `oversample`, `eval --oversample`): 2.
/// Medoids of twice as many draws lower held-out best-of-16 for a small cost per answer; 4 gains
/// little more (figures in docs/accuracy_history.md). One sample is always a plain draw: nothing to
/// choose among.
pub const DEFAULT_OVERSAMPLE: usize = 2;

/// The prior draws per kept sample that [`GraspModel::sample`] makes: `oversample`, except for a
/// single sample, which is always a plain draw.
pub fn effective_oversample(k: usize, oversample: usize) -> usize {
    if k > 1 {
        oversample.max(1)
    } else {
        1
    }
}

/// The seed of object `index` of a request: `seed` itself for object 0 (a single object, a pose +
/// box pair, draws as it always did), a hash of (seed, index) for the others.
pub fn object_seed(seed: u64, index: usize) -> u64 {
    match index {
        0 => seed,
        i => mix(&[seed, i as u64, OBJECT_WORD]),
    }
}

/// Sets the seeds of a request's further objects apart from every other hash of the seed.
const OBJECT_WORD: u64 = 0x0B_1EC7;

/// `k` [`representatives`] of the draws, in their order (all of them when there are `k` or fewer).
pub fn keep_representatives(draws: Vec<HandSample>, k: usize) -> Vec<HandSample> {
    match draws.len() > k {
        true => representatives(&draws, k).into_iter().map(|i| draws[i].clone()).collect(),
        false => draws,
    }
}

/// Rounds of k-medoids refinement in [`representatives`].
const MEDOID_ROUNDS: usize = 3;

/// Indices of `k` representatives of `draws`: the medoids of a k-medoids clustering of their joints
/// (seeded with draw 0 and then the draw farthest from those chosen, refined for a few rounds), draw
/// 0 kept first. Independent draws bunch up where the latents are dense (one way of holding may get
/// ten of sixteen samples); medoids of more draws (twice as many, by default) cover the ways of
/// holding, and the hand sizes and approaches within each, more evenly, as a planner choosing among
/// them wants (farthest points alone would pick outliers, and score worse than medoids). With `k`
/// draws or fewer, all of them.
pub fn representatives(draws: &[HandSample], k: usize) -> Vec<usize> {
    if draws.len() <= k {
        return (0..draws.len()).collect();
    }
    // all pairwise distances once: the sum over joints of their Euclidean distances (21 x MPJPE)
    let n = draws.len();
    let mut table = vec![0f64; n * n];
    for a in 0..n {
        for b in a + 1..n {
            let d: f64 = draws[a]
                .joints
                .iter()
                .zip(&draws[b].joints)
                .map(|(p, q)| (0..3).map(|i| ((p[i] - q[i]) as f64).powi(2)).sum::<f64>().sqrt())
                .sum();
            table[a * n + b] = d;
            table[b * n + a] = d;
        }
    }
    let distance = |a: usize, b: usize| table[a * n + b];
    let mut chosen = vec![0usize];
    let mut nearest: Vec<f64> = (0..draws.len()).map(|i| distance(i, 0)).collect();
    while chosen.len() < k {
        let next = (0..draws.len())
            .max_by(|&a, &b| nearest[a].total_cmp(&nearest[b]).then(b.cmp(&a)))
            .expect("draws");
        chosen.push(next);
        for (i, d) in nearest.iter_mut().enumerate() {
            *d = d.min(distance(i, next));
        }
    }
    for _ in 0..MEDOID_ROUNDS {
        let mut clusters: Vec<Vec<usize>> = vec![Vec::new(); k];
        for i in 0..draws.len() {
            let c = (0..k)
                .min_by(|&a, &b| distance(i, chosen[a]).total_cmp(&distance(i, chosen[b])))
                .expect("k > 0");
            clusters[c].push(i);
        }
        // cluster 0 keeps draw 0: sample 0 stays a plain prior sample (the k = 1 figures)
        for (c, members) in clusters.iter().enumerate().skip(1) {
            let cost = |m: usize| -> f64 { members.iter().map(|&j| distance(m, j)).sum() };
            if let Some(&medoid) = members.iter().min_by(|&&a, &&b| cost(a).total_cmp(&cost(b))) {
                chosen[c] = medoid;
            }
        }
    }
    chosen
}

/// The latent vector of one sample, from an RNG seeded by (seed, stamp, sample index) alone, so the
/// same input gets the same answer whatever arrived before it or was dropped.
pub fn latent_for(
    seed: u64,
    stamp_sec: i32,
    stamp_nanosec: u32,
    sample_index: u32,
    dim: usize,
) -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(mix(&[
        seed,
        stamp_sec as u32 as u64,
        stamp_nanosec as u64,
        sample_index as u64,
    ]));
    (0..dim).map(|_| StandardNormal.sample(&mut rng)).collect()
}

/// The stamp a replayed HO-3D frame carries with `--stamp video`: 30 fps within its sequence, each
/// sequence 1000 s after the previous one in name order, so that stamps only ever increase. `eval`
/// draws its latents for these stamps, so it scores exactly the samples a replay through the node gets.
pub fn video_stamp(sequence_ordinal: usize, frame_number: u32) -> (i32, u32) {
    const FPS: u32 = 30;
    let sec = 1000 * (sequence_ordinal as i32 + 1) + (frame_number / FPS) as i32;
    let nanosec = ((frame_number % FPS) as u64 * 1_000_000_000 / FPS as u64) as u32;
    (sec, nanosec)
}

/// `count` latent vectors (sample indices 0..count) for one stamp, `[count, dim]` row-major.
pub fn latents_for(
    seed: u64,
    stamp_sec: i32,
    stamp_nanosec: u32,
    count: usize,
    dim: usize,
) -> Vec<f32> {
    (0..count as u32).flat_map(|i| latent_for(seed, stamp_sec, stamp_nanosec, i, dim)).collect()
}

/// SplitMix64 over the words: a well-spread 64-bit seed from a few small integers.
fn mix(words: &[u64]) -> u64 {
    let mut h: u64 = 0x9E37_79B9_7F4A_7C15;
    for &w in words {
        h ^= w;
        h = h.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = h;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        h = z ^ (z >> 31);
    }
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hand_at(x: f32) -> HandSample {
        HandSample {
            joints: [[x, 0.0, 0.0]; NUM_JOINTS],
            mano_pose: [0.0; MANO_POSE_DIM],
            mano_trans: [x, 0.0, 0.0],
        }
    }

    #[test]
    fn representatives_cover_every_cluster_and_keep_draw_zero_first() {
        // three tight groups of draws, the first holding most of them
        let xs = [0.0, 0.001, 0.002, 0.003, 0.004, 0.005, 0.5, 0.501, 1.0, 1.001, 0.006, 0.007];
        let draws: Vec<HandSample> = xs.iter().map(|&x| hand_at(x)).collect();
        let chosen = representatives(&draws, 3);
        assert_eq!(chosen[0], 0);
        let mut groups: Vec<i32> = chosen.iter().map(|&i| (xs[i] * 2.0).round() as i32).collect();
        groups.sort();
        assert_eq!(groups, vec![0, 1, 2], "one representative per group: {chosen:?}");
        assert_eq!(representatives(&draws, 3), chosen, "deterministic");
        assert_eq!(representatives(&draws[..2], 3), vec![0, 1], "fewer draws than k: all of them");
    }

    /// A random model whose bank has three entries, each nearly a point (std 1e-6).
    fn model_with_point_bank() -> (GraspModel, Vec<Vec<f32>>) {
        let means: Vec<Vec<f32>> =
            (0..3).map(|e| (0..64).map(|i| (e * 64 + i) as f32 * 0.01 - 1.0).collect()).collect();
        let rows: Vec<f32> = means
            .iter()
            .flat_map(|m| m.iter().copied().chain(std::iter::repeat_n((1e-6f32).ln() * 2.0, 64)))
            .collect();
        let bank = LatentBank::from_encoder_output(&rows, 64);
        let bundle = crate::model_dir::synthetic::synthetic_bundle(3)
            .with_latent_bank(bank, "three points".into());
        (GraspModel::from_bundle(bundle).unwrap(), means)
    }

    #[test]
    fn a_model_with_a_bank_draws_its_latents_from_it_and_repeats_exactly() {
        let (model, means) = model_with_point_bank();
        assert_eq!(model.latent_bank_entries(), 3);
        let latents = model.latents(5, (10, 20), 30);
        let mut used = [0; 3];
        for z in latents.chunks_exact(64) {
            let e = means
                .iter()
                .position(|m| m.iter().zip(z).all(|(a, b)| (a - b).abs() < 1e-4))
                .expect("every latent lies at a bank entry");
            used[e] += 1;
        }
        // stratified: each entry's third of the strata, give or take the two strata the offset cuts
        assert!(used.iter().all(|&n| (9..=11).contains(&n)), "30 draws, 10 per entry: {used:?}");
        assert_eq!(model.latents(5, (10, 20), 30), latents, "same seed and stamp, same latents");
        assert_ne!(model.latents(6, (10, 20), 30), latents);
        // draw 0 of a request is any entry, not always the first stratum's
        let first_entries: std::collections::BTreeSet<usize> = (0..30)
            .map(|sec| {
                means
                    .iter()
                    .position(|m| (m[0] - model.latents(5, (sec, 0), 4)[0]).abs() < 1e-4)
                    .unwrap()
            })
            .collect();
        assert_eq!(first_entries.len(), 3, "draw 0 over 30 stamps: {first_entries:?}");
        // without the bank: the standard normal draws themselves
        let standard = model.with_standard_prior();
        assert_eq!(standard.latent_bank_entries(), 0);
        assert_eq!(standard.latents(5, (10, 20), 30), latents_for(5, 10, 20, 30, 64));
    }

    #[test]
    fn the_dissertation_draw_ignores_the_bank() {
        let (model, _) = model_with_point_bank();
        let pose =
            crate::geometry::RigidTransform::from_axis_angle([0.2, -0.4, 0.3], [0.05, -0.02, -0.5]);
        let mut cond = vec![0.05, -0.02, -0.5, 0.2, -0.4, 0.3];
        (0..8).for_each(|k| {
            cond.extend(pose.apply([
                [-0.05, 0.05][k & 1],
                [-0.1, 0.1][k >> 1 & 1],
                [-0.03, 0.03][k >> 2 & 1],
            ]))
        });
        let mut scratch = Scratch::default();
        let with_bank = model.standard_draw_standardised(&cond, 1, (2, 3), &mut scratch);
        let without =
            model.with_standard_prior().standard_draw_standardised(&cond, 1, (2, 3), &mut scratch);
        assert_eq!(with_bank, without);
    }

    #[test]
    fn latents_depend_on_seed_stamp_and_index_only() {
        let a = latent_for(7, 10, 500, 3, 64);
        assert_eq!(a, latent_for(7, 10, 500, 3, 64));
        assert_ne!(a, latent_for(8, 10, 500, 3, 64));
        assert_ne!(a, latent_for(7, 11, 500, 3, 64));
        assert_ne!(a, latent_for(7, 10, 501, 3, 64));
        assert_ne!(a, latent_for(7, 10, 500, 4, 64));
        let batch = latents_for(7, 10, 500, 5, 64);
        assert_eq!(&batch[3 * 64..4 * 64], &a[..]);
    }

    #[test]
    fn latents_look_standard_normal() {
        let z = latents_for(1, 0, 0, 200, 64);
        let n = z.len() as f64;
        let mean = z.iter().map(|v| *v as f64).sum::<f64>() / n;
        let var = z.iter().map(|v| (*v as f64 - mean).powi(2)).sum::<f64>() / n;
        assert!(mean.abs() < 0.03 && (var - 1.0).abs() < 0.05, "mean {mean}, var {var}");
    }

    #[test]
    fn vectors_round_trip_through_the_structs() {
        let h: Vec<f32> = (0..hand::DIM).map(|i| i as f32).collect();
        assert_eq!(HandSample::from_vector(&h).to_vector(), h);
        let c: Vec<f32> = (0..condition::DIM).map(|i| -(i as f32)).collect();
        assert_eq!(ObjectCondition::from_vector(&c).to_vector(), c);
    }
}
