//! Training: the dissertation's recipe (sum-reduced MSE + beta * KL, Adam) with its flaws fixed:
//! scalers fitted on the training split only, whole sequences held out, validation errors sliced by
//! the true layout, the validation loss computed once per epoch; the kept weights are chosen by
//! validation generation error, and grasps can be shown on other objects' boxes (`Augment`).

use std::time::Instant;

use candle_core::{Device, Tensor};
use clap::builder::PossibleValuesParser;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::Serialize;

use crate::data::features::matrices_in_frame;
use crate::data::features::FeatureFrame;
use crate::data::grasp_transfer::{self, FacePlacement};
use crate::data::scaler::LayoutScaler;
use crate::data::split::{make_split, Split, SplitKind, SplitRecord, DEFAULT_SPLIT_SEED};
use crate::eval::mpjpe_mm;
use crate::eval::EvalError;
use crate::geometry::half_extents;
use crate::layout::{condition, hand};
use crate::model::arch::{ArchSpec, ARCH_NAMES, DEFAULT_ARCH};
use crate::model::cvae::{initial_weights, loss, Cvae, Mode, Trainer};
use crate::model::kernels::{KernelError, Scratch};
use crate::model::latent_bank::{bank_rows, LatentBank};
use crate::model::native::NativeError;
use crate::model::native::{Adam, BatchLoss, Coverage, NativeCvae};
use crate::model::weights::NamedTensors;
use crate::model_dir::ModelError;
use crate::model_dir::Scalers;
use crate::plot::PlotError;
use crate::quality::QualityError;
use crate::sampler::{HandSample, SamplerError};

mod bundle;
pub use bundle::{train_model, Progress, TrainRequest, TrainedModel};

/// Why training, or building and saving the trained model, failed.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error("the split leaves no training frames")]
    NoTrainingFrames,
    #[error("unknown architecture {0:?}")]
    UnknownArch(String),
    #[error("the candle engine has no coverage term: train with --coverage-candidates 0")]
    CandleHasNoCoverage,
    #[error("no epoch was trained (--epochs 0?)")]
    NoEpochs,
    #[error(transparent)]
    Native(#[from] NativeError),
    /// The message carries candle's, so it is not repeated as a cause.
    #[error("tensor computation failed: {0}")]
    Tensor(candle_core::Error),
    #[error(transparent)]
    Kernel(#[from] KernelError),
    #[error(transparent)]
    Sampler(#[from] SamplerError),
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error(transparent)]
    Json(#[from] serde_json::Error),
    /// A failure about the prepared file `file`.
    #[error("{file}: {reason}")]
    InData { file: String, reason: Box<TrainError> },
    #[error("{file}: {reason}")]
    Calibration { file: String, reason: QualityError },
    #[error("{file}: {reason}")]
    Evaluation { file: String, reason: EvalError },
    #[error("{file}: cannot hash")]
    Hash { file: String, source: std::io::Error },
    #[error("{file}: cannot write")]
    Write { file: String, source: std::io::Error },
    #[error("{file}: {reason}")]
    Plot { file: String, reason: PlotError },
}

/// Raw camera-frame features of a prepared set, with the sequence and object of every frame.
struct TrainingData<'a> {
    /// `[N, 114]` row-major.
    pub hands_cam: Vec<f32>,
    /// `[N, 30]` row-major.
    pub conds_cam: Vec<f32>,
    pub sequences: Vec<&'a str>,
    pub objects: Vec<&'a str>,
}

/// Prior candidates per row of the coverage term by default in the object frame (8 did as well
/// as 16 and 32 and costs least; see [`Coverage`]).
const DEFAULT_COVERAGE_CANDIDATES: usize = 8;

/// What a user sets for a training run: the `train` subcommand's options, declared here once so
/// that the command line, the run and the record in config.json cannot disagree.
#[derive(Debug, Clone, Serialize, clap::Args)]
pub struct TrainSettings {
    /// Architecture.
    #[arg(long, default_value = DEFAULT_ARCH, value_parser = PossibleValuesParser::new(ARCH_NAMES))]
    pub arch: String,
    #[arg(long, default_value_t = 200)]
    pub epochs: usize,
    #[arg(long, default_value_t = 64)]
    pub batch: usize,
    #[arg(long, default_value_t = 5e-4)]
    pub lr: f64,
    #[arg(long, default_value_t = 64)]
    pub latent: usize,
    /// Weight of the KL term.
    #[arg(long, default_value_t = 1.0)]
    pub beta: f64,
    /// `sequences` holds out whole sequences (60/20/20 of them, spread over the objects, every
    /// held-out object also in training); `frames` is the dissertation's random 60/20/20 of frames.
    #[arg(long, value_enum, default_value_t = SplitKind::Sequences)]
    pub split: SplitKind,
    #[arg(long, default_value_t = DEFAULT_SPLIT_SEED)]
    pub split_seed: u64,
    /// `object`: features in the object's own frame; `camera`: the dissertation's camera frame.
    #[arg(long, value_enum, default_value_t = FeatureFrame::Object)]
    pub frame: FeatureFrame,
    /// Seed of the initial weights, batch order and noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Threads of the native engine (each product's output columns are split between them; the
    /// weights do not depend on the count). Default: the machine's cores, at most 4.
    #[arg(long, default_value_t = default_training_threads())]
    pub threads: usize,
    /// Weight of the coverage term (beside the reconstruction's 1).
    #[arg(long, default_value_t = 1.0)]
    pub coverage_weight: f64,
}

/// The machine's cores, at most 4: at batch 64 a fifth thread's share of each product is too
/// small to pay for its hand-over.
fn default_training_threads() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get()).min(4)
}

/// A run's settings with its engine and coverage term decided.
#[derive(Debug, Clone, Serialize)]
pub struct TrainOptions {
    #[serde(flatten)]
    pub settings: TrainSettings,
    pub engine: EngineKind,
    /// Prior candidates per row of the coverage term (0: the dissertation's loss alone; see
    /// [`Coverage`]).
    pub coverage_candidates: usize,
}

/// The coverage term's prior candidates per row for a run: `asked`, or by default
/// DEFAULT_COVERAGE_CANDIDATES in the object frame and 0 in the camera frame (which reproduces the
/// dissertation); always 0 with the candle engine, which has no coverage term.
pub fn coverage_candidates(engine: EngineKind, frame: FeatureFrame, asked: Option<usize>) -> usize {
    match (engine, asked) {
        (EngineKind::Native, Some(k)) => k,
        (EngineKind::Native, None) => match frame {
            FeatureFrame::Object => DEFAULT_COVERAGE_CANDIDATES,
            FeatureFrame::Camera => 0,
        },
        (EngineKind::Candle, _) => 0,
    }
}

impl TrainOptions {
    /// The options of a run of `settings`: the engine asked for or the architecture's own
    /// ([`EngineKind::for_arch`]), and the coverage candidates asked for or the default
    /// ([`coverage_candidates`]).
    pub fn new(
        settings: TrainSettings,
        engine: Option<EngineKind>,
        coverage: Option<usize>,
    ) -> Result<TrainOptions, TrainError> {
        let arch = ArchSpec::named(&settings.arch, settings.latent)
            .ok_or_else(|| TrainError::UnknownArch(settings.arch.clone()))?;
        let engine = engine.unwrap_or_else(|| EngineKind::for_arch(&arch));
        let coverage_candidates = coverage_candidates(engine, settings.frame, coverage);
        Ok(TrainOptions { settings, engine, coverage_candidates })
    }

    /// The coverage term these options ask for, if any.
    pub fn coverage(&self) -> Option<Coverage> {
        (self.coverage_candidates > 0).then_some(Coverage {
            candidates: self.coverage_candidates,
            weight: self.settings.coverage_weight as f32,
        })
    }
}

/// One row of metrics.csv. Validation figures are in standardised units, per value.
#[derive(Debug, Clone, Serialize)]
pub struct EpochMetrics {
    pub epoch: usize,
    /// Mean per-sample loss (summed squared error + beta * KL, + the coverage term's weighted
    /// squared error when training with one) over the epoch's batches.
    pub train_loss: f64,
    pub val_loss: f64,
    /// Mean squared error of the reconstruction over all 114 values.
    pub val_recon: f64,
    pub val_pose: f64,
    pub val_trans: f64,
    pub val_joints: f64,
    pub val_kl: f64,
    /// Generation error on (up to 512) validation frames: MPJPE in mm of one prior sample and of
    /// the best of 16. The kept weights are those with the lowest best-of-16 error.
    pub val_mpjpe_mm_k1: f64,
    pub val_mpjpe_mm_best_of_k: f64,
    pub seconds: f64,
}

/// Standardised features in the model's frame, the split and the fitted scalers.
struct PreparedFeatures {
    pub hands: Vec<f32>,
    pub conds: Vec<f32>,
    pub split: Split,
    pub split_record: SplitRecord,
    pub scalers: Scalers,
    /// Present when training rows are augmented on the fly.
    pub resizer: Option<BoxResizer>,
}

/// Splits, maps to the model's frame, fits the scalers on the training part and standardises.
fn prepare_features(
    data: &TrainingData,
    frame: FeatureFrame,
    split: SplitKind,
    split_seed: u64,
    augment: Augment,
) -> Result<PreparedFeatures, TrainError> {
    let (split, split_record) = make_split(split, split_seed, &data.sequences, &data.objects);
    if split.train.is_empty() {
        return Err(TrainError::NoTrainingFrames);
    }
    let (mut hands, mut conds) = matrices_in_frame(frame, &data.hands_cam, &data.conds_cam);
    let resizer = (frame == FeatureFrame::Object && augment == Augment::ResizedBoxes)
        .then(|| BoxResizer::new(hands.clone(), conds.clone(), &split.train));
    let scalers = Scalers {
        hand: LayoutScaler::fit(&hand::GROUPS, &hands, hand::DIM, &split.train),
        condition: LayoutScaler::fit(&condition::GROUPS, &conds, condition::DIM, &split.train),
    };
    scalers.hand.standardise(&mut hands);
    scalers.condition.standardise(&mut conds);
    Ok(PreparedFeatures { hands, conds, split, split_record, scalers, resizer })
}

/// Training-set augmentation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Augment {
    None,
    /// Object frame only: in each epoch, most training grasps are shown on a training object's
    /// box (its own or another's, boxes of similar size more often; each size jittered by up to
    /// 10 %; with that object's pose in the box frame), the hand moved with the face it holds, slid
    /// along it to where the training grasps hold faces of the new length, and its fingers curled
    /// to touch the new box as they touched the old (see `data::grasp_transfer`).
    /// A way of holding one box then teaches the same way of holding every box: the grasps of a new
    /// sequence are far more often like another object's grasp than like another grasp of the
    /// same object.
    ResizedBoxes,
}

/// Share of the training rows of an epoch shown on another box, and the size jitter. With the
/// fingers kept on the box (`grasp_transfer`), 0.8 did better than 0.6, 0.7, 0.9 and 0.95 (figures
/// in docs/accuracy_history.md).
const RESIZE_PROBABILITY: f64 = 0.8;
const RESIZE_JITTER: f64 = 0.1;
/// A row goes to a training box with a weight exp(-d / RESIZE_SIMILARITY), d the sum over the three
/// axes of |ln(new half extent / old)|: a box twice as long on one axis gets 0.71 of the weight of
/// the row's own, one 8 times as long 0.35. Grasps move better onto similar boxes: 2 did at least
/// as well as uniform choice, 0.5 and 1 (figures in docs/accuracy_history.md).
const RESIZE_SIMILARITY: f64 = 2.0;

/// On-the-fly `ResizedBoxes` augmentation: the raw box-frame rows and the training boxes.
struct BoxResizer {
    raw_hands: Vec<f32>,
    raw_conds: Vec<f32>,
    /// Half extents of each training box, and the object pose in its box frame (where the
    /// object's model origin lies relative to the box centre).
    boxes: Vec<([f64; 3], [f32; 6])>,
    /// Where the training grasps hold faces of each length.
    placement: FacePlacement,
}

impl BoxResizer {
    fn new(raw_hands: Vec<f32>, raw_conds: Vec<f32>, train: &[usize]) -> BoxResizer {
        let mut boxes: Vec<([f64; 3], [f32; 6])> = train
            .iter()
            .map(|&r| {
                let cond = &raw_conds[r * condition::DIM..(r + 1) * condition::DIM];
                let mut pose = [0f32; 6];
                pose[..3].copy_from_slice(&cond[condition::TRANS.range()]);
                pose[3..].copy_from_slice(&cond[condition::ROT.range()]);
                (half_extents(cond), pose)
            })
            .collect();
        boxes.sort_by(|a, b| a.0.partial_cmp(&b.0).expect("finite extents"));
        boxes.dedup_by(|a, b| (0..3).all(|i| (a.0[i] - b.0[i]).abs() < 1e-4));
        let placement = FacePlacement::fit(train.iter().map(|&r| {
            (
                &raw_hands[r * hand::DIM..(r + 1) * hand::DIM],
                half_extents(&raw_conds[r * condition::DIM..(r + 1) * condition::DIM]),
            )
        }));
        BoxResizer { raw_hands, raw_conds, boxes, placement }
    }

    /// Row `r` on another object: its box with half extents `new_h` (corners scaled) and its pose
    /// in the box frame `object_pose` (trans, rot), the hand moved onto it by
    /// [`grasp_transfer::move_to_box`].
    ///
    /// The object pose matters: in the box frame it is where the object's model origin lies, a
    /// constant of each object. Left at the source object's, it tells the model which object a
    /// grasp came from, and the model learns each object's own grasps again (a way of holding that
    /// no training sequence of an object shows was then never generated for it, on test sequences
    /// that hold it so).
    fn resized(&self, r: usize, new_h: [f64; 3], object_pose: [f32; 6]) -> (Vec<f32>, Vec<f32>) {
        let hand_vec = &self.raw_hands[r * hand::DIM..(r + 1) * hand::DIM];
        let mut cond = self.raw_conds[r * condition::DIM..(r + 1) * condition::DIM].to_vec();
        let h = half_extents(&cond);
        let moved = grasp_transfer::move_to_box(hand_vec, h, new_h, &self.placement);
        for (k, v) in cond[condition::CORNERS.range()].iter_mut().enumerate() {
            *v = (*v as f64 * new_h[k % 3] / h[k % 3]) as f32;
        }
        cond[condition::TRANS.range()].copy_from_slice(&object_pose[..3]);
        cond[condition::ROT.range()].copy_from_slice(&object_pose[3..]);
        (moved, cond)
    }

    /// A training box for row `r`, drawn with the weights of RESIZE_SIMILARITY.
    fn similar_box(&self, r: usize, rng: &mut ChaCha8Rng) -> usize {
        let own = half_extents(&self.raw_conds[r * condition::DIM..(r + 1) * condition::DIM]);
        let weight = |h: &[f64; 3]| {
            (-(0..3).map(|i| (h[i] / own[i]).ln().abs()).sum::<f64>() / RESIZE_SIMILARITY).exp()
        };
        let weights: Vec<f64> = self.boxes.iter().map(|(h, _)| weight(h)).collect();
        let mut u = rng.gen::<f64>() * weights.iter().sum::<f64>();
        for (i, w) in weights.iter().enumerate() {
            if u < *w {
                return i;
            }
            u -= w;
        }
        weights.len() - 1
    }

    /// A standardised batch in which each row is, with probability RESIZE_PROBABILITY, shown on
    /// a training box chosen by [`BoxResizer::similar_box`].
    fn batch(
        &self,
        rows: &[usize],
        scalers: &Scalers,
        rng: &mut ChaCha8Rng,
    ) -> (Vec<f32>, Vec<f32>) {
        let (mut x, mut c) = (
            Vec::with_capacity(rows.len() * hand::DIM),
            Vec::with_capacity(rows.len() * condition::DIM),
        );
        for &r in rows {
            let (h, k) = if rng.gen_bool(RESIZE_PROBABILITY) {
                let (target, pose) = self.boxes[self.similar_box(r, rng)];
                let new_h: [f64; 3] = std::array::from_fn(|i| {
                    target[i] * rng.gen_range(1.0 - RESIZE_JITTER..1.0 + RESIZE_JITTER)
                });
                self.resized(r, new_h, pose)
            } else {
                (
                    self.raw_hands[r * hand::DIM..(r + 1) * hand::DIM].to_vec(),
                    self.raw_conds[r * condition::DIM..(r + 1) * condition::DIM].to_vec(),
                )
            };
            x.extend(h);
            c.extend(k);
        }
        scalers.hand.standardise(&mut x);
        scalers.condition.standardise(&mut c);
        (x, c)
    }
}

/// The outcome of a training run.
struct TrainedWeights {
    pub arch: ArchSpec,
    /// Weights of the epoch with the lowest validation generation error.
    pub best: NamedTensors,
    pub best_epoch: usize,
    pub history: Vec<EpochMetrics>,
    pub seconds: f64,
}

/// Which implementation computes the training steps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum EngineKind {
    /// Hand-written passes over `gemm` with a fused Adam (fast; no BatchNorm/dropout).
    Native,
    /// candle's autograd and AdamW (every architecture; the reference).
    Candle,
}

impl EngineKind {
    /// The name `--engine` takes.
    pub fn name(self) -> &'static str {
        match self {
            EngineKind::Native => "native",
            EngineKind::Candle => "candle",
        }
    }

    /// The native engine, or candle for an architecture with BatchNorm or dropout (which only
    /// candle trains).
    pub fn for_arch(arch: &ArchSpec) -> EngineKind {
        if arch.batch_norm || arch.dropout > 0.0 {
            EngineKind::Candle
        } else {
            EngineKind::Native
        }
    }
}

/// A training engine of either kind, behind one interface.
pub enum Engine {
    Native(NativeCvae),
    Candle(Trainer),
}

impl Engine {
    /// Builds an engine from initial weights. `threads` and `coverage` apply to the native engine;
    /// candle reads RAYON_NUM_THREADS once per process.
    pub fn new(
        kind: EngineKind,
        arch: &ArchSpec,
        w: &NamedTensors,
        lr: f64,
        beta: f64,
        threads: usize,
        coverage: Option<Coverage>,
    ) -> Result<Engine, TrainError> {
        if kind == EngineKind::Candle && coverage.is_some() {
            return Err(TrainError::CandleHasNoCoverage);
        }
        Ok(match kind {
            EngineKind::Native => Engine::Native(
                NativeCvae::new(arch, w, Adam::with_lr(lr), threads)?.with_coverage(coverage),
            ),
            EngineKind::Candle => {
                let model = Cvae::from_weights(arch, w, &Device::Cpu).map_err(candle_err)?;
                Engine::Candle(Trainer::new(model, lr, beta).map_err(candle_err)?)
            }
        })
    }

    /// One optimiser step on a batch of standardised rows; returns the summed loss terms.
    pub fn step(
        &mut self,
        x: &[f32],
        c: &[f32],
        rows: usize,
        beta: f64,
        rng: &mut ChaCha8Rng,
    ) -> Result<BatchLoss, TrainError> {
        match self {
            Engine::Native(m) => Ok(m.step(x, c, rows, beta as f32, rng)),
            Engine::Candle(t) => {
                let (xt, ct) = tensors(x, c, rows).map_err(candle_err)?;
                let (reconstruction, kl) = t.step(&xt, &ct, rng).map_err(candle_err)?;
                Ok(BatchLoss { reconstruction, kl, coverage: 0.0 })
            }
        }
    }

    /// Loss terms and reconstruction of a batch, in evaluation mode, without training.
    pub fn evaluate(
        &mut self,
        x: &[f32],
        c: &[f32],
        rows: usize,
        rng: &mut ChaCha8Rng,
    ) -> Result<(BatchLoss, Vec<f32>), TrainError> {
        match self {
            Engine::Native(m) => Ok(m.evaluate(x, c, rows, rng)),
            Engine::Candle(t) => {
                let mut run = || -> candle_core::Result<(BatchLoss, Vec<f32>)> {
                    let (xt, ct) = tensors(x, c, rows)?;
                    let out = t.model.forward(&xt, &ct, Mode::Eval, rng)?;
                    let terms = loss(&out, &xt, 1.0)?;
                    let rec = out.reconstruction.flatten_all()?.to_vec1()?;
                    Ok((
                        BatchLoss {
                            reconstruction: terms.reconstruction,
                            kl: terms.kl,
                            coverage: 0.0,
                        },
                        rec,
                    ))
                };
                run().map_err(candle_err)
            }
        }
    }

    /// Runs `f` on every thread the engine computes on (the native engine's workers and this
    /// thread; candle's own threads are out of reach, so this thread only).
    pub fn on_every_thread(&self, f: &(dyn Fn() + Sync)) {
        match self {
            Engine::Native(m) => m.on_every_thread(f),
            _ => f(),
        }
    }

    pub fn weights(&self) -> Result<NamedTensors, TrainError> {
        match self {
            Engine::Native(m) => Ok(m.weights()),
            Engine::Candle(t) => t.model.weights().map_err(candle_err),
        }
    }
}

fn tensors(x: &[f32], c: &[f32], rows: usize) -> candle_core::Result<(Tensor, Tensor)> {
    let dev = Device::Cpu;
    Ok((
        Tensor::from_slice(x, (rows, hand::DIM), &dev)?,
        Tensor::from_slice(c, (rows, condition::DIM), &dev)?,
    ))
}

fn candle_err(e: candle_core::Error) -> TrainError {
    TrainError::Tensor(e)
}

fn gather(data: &[f32], width: usize, rows: &[usize]) -> Vec<f32> {
    rows.iter().flat_map(|&r| &data[r * width..(r + 1) * width]).copied().collect()
}

/// Denormal floats are two orders of magnitude slower on x86, and training makes them: the Adam
/// moments of a parameter whose gradient has died away decay through them. Without this, epochs of a
/// long run took twice as long as the first ones. Flushes them to zero on the calling thread (FTZ
/// and DAZ), as deep-learning kernels do; results stay deterministic as long as every thread that
/// computes does the same (see [`Engine::on_every_thread`]).
fn flush_denormals_on_this_thread() {
    #[cfg(target_arch = "x86_64")]
    {
        let mut csr: u32 = 0;
        // SAFETY: stmxcsr/ldmxcsr read and write only the SSE control register through a valid pointer.
        unsafe {
            std::arch::asm!("stmxcsr [{}]", in(reg) &mut csr, options(nostack));
            csr |= 0x8040; // bit 15 flush-to-zero, bit 6 denormals-are-zero
            std::arch::asm!("ldmxcsr [{}]", in(reg) &csr, options(nostack));
        }
    }
}

/// Trains a CVAE on prepared features. `on_epoch` sees every epoch's metrics as they come.
fn train(
    features: &PreparedFeatures,
    opts: &TrainOptions,
    mut on_epoch: impl FnMut(&EpochMetrics),
) -> Result<TrainedWeights, TrainError> {
    flush_denormals_on_this_thread();
    let arch = ArchSpec::named(&opts.settings.arch, opts.settings.latent)
        .ok_or_else(|| TrainError::UnknownArch(opts.settings.arch.clone()))?;
    let mut rng = ChaCha8Rng::seed_from_u64(opts.settings.seed);
    let init = initial_weights(&arch, &mut rng);
    let mut engine = Engine::new(
        opts.engine,
        &arch,
        &init,
        opts.settings.lr,
        opts.settings.beta,
        opts.settings.threads,
        opts.coverage(),
    )?;
    engine.on_every_thread(&flush_denormals_on_this_thread);
    // Validation falls back to the training part when a tiny split has none.
    let val_rows =
        if features.split.val.is_empty() { &features.split.train } else { &features.split.val };
    let started = Instant::now();
    let mut history = Vec::with_capacity(opts.settings.epochs);
    let mut best: Option<(f64, usize, NamedTensors)> = None;
    let mut order = features.split.train.clone();
    for epoch in 1..=opts.settings.epochs {
        let t0 = Instant::now();
        order.shuffle(&mut rng);
        let mut total = 0f64;
        for rows in order.chunks(opts.settings.batch) {
            let (x, c) = match &features.resizer {
                Some(resizer) => resizer.batch(rows, &features.scalers, &mut rng),
                None => (
                    gather(&features.hands, hand::DIM, rows),
                    gather(&features.conds, condition::DIM, rows),
                ),
            };
            let l = engine.step(&x, &c, rows.len(), opts.settings.beta, &mut rng)?;
            total += l.reconstruction as f64
                + opts.settings.beta * l.kl as f64
                + opts.settings.coverage_weight * l.coverage as f64;
        }
        let mut m = validate(&mut engine, features, val_rows, opts, epoch)?;
        let weights = engine.weights()?;
        (m.val_mpjpe_mm_k1, m.val_mpjpe_mm_best_of_k) =
            generation_error(&arch, &weights, features, val_rows, opts.settings.seed)?;
        m.train_loss = total / order.len() as f64;
        m.seconds = t0.elapsed().as_secs_f64();
        if best.as_ref().is_none_or(|(err, _, _)| m.val_mpjpe_mm_best_of_k < *err) {
            best = Some((m.val_mpjpe_mm_best_of_k, epoch, weights));
        }
        on_epoch(&m);
        history.push(m);
    }
    let (_, best_epoch, best) = best.ok_or(TrainError::NoEpochs)?;
    Ok(TrainedWeights { arch, best, best_epoch, history, seconds: started.elapsed().as_secs_f64() })
}

/// Validation loss and errors by group, with noise from a per-epoch seed so that the figures of
/// different epochs differ only by the weights. The loss is added once per batch (the
/// dissertation's loop added it twice).
fn validate(
    engine: &mut Engine,
    f: &PreparedFeatures,
    rows: &[usize],
    opts: &TrainOptions,
    epoch: usize,
) -> Result<EpochMetrics, TrainError> {
    let mut rng = ChaCha8Rng::seed_from_u64(opts.settings.seed ^ 0x5EED_0000 ^ epoch as u64);
    let (mut loss_sum, mut kl_sum) = (0f64, 0f64);
    let mut sq = [0f64; 4]; // all values, then each hand group
    for chunk in rows.chunks(1024) {
        let x = gather(&f.hands, hand::DIM, chunk);
        let c = gather(&f.conds, condition::DIM, chunk);
        let (l, rec) = engine.evaluate(&x, &c, chunk.len(), &mut rng)?;
        loss_sum += l.reconstruction as f64 + opts.settings.beta * l.kl as f64;
        kl_sum += l.kl as f64;
        for (r, t) in rec.chunks_exact(hand::DIM).zip(x.chunks_exact(hand::DIM)) {
            for (i, (a, b)) in r.iter().zip(t).enumerate() {
                let d = ((a - b) as f64).powi(2);
                sq[0] += d;
                let g = hand::GROUPS
                    .iter()
                    .position(|g| g.range().contains(&i))
                    .expect("groups tile the hand");
                sq[g + 1] += d;
            }
        }
    }
    let n = rows.len() as f64;
    let per_value = |s: f64, width: usize| s / (n * width as f64);
    Ok(EpochMetrics {
        epoch,
        train_loss: 0.0,
        val_loss: loss_sum / n,
        val_recon: per_value(sq[0], hand::DIM),
        val_pose: per_value(sq[1], hand::POSE.len),
        val_trans: per_value(sq[2], hand::TRANS.len),
        val_joints: per_value(sq[3], hand::JOINTS.len),
        val_kl: kl_sum / n,
        val_mpjpe_mm_k1: 0.0,
        val_mpjpe_mm_best_of_k: 0.0,
        seconds: 0.0,
    })
}

/// Frames of the validation part scored for generation each epoch, samples per frame, and the
/// training frames of the latent bank they are drawn from.
const GENERATION_CHECK_FRAMES: usize = 512;
const GENERATION_CHECK_SAMPLES: usize = 16;
const GENERATION_CHECK_BANK: usize = 256;

/// MPJPE (mm) of samples on validation frames: what the model is for, and what the kept weights
/// are chosen by (the validation loss rewards reconstruction through the encoder, which keeps
/// rising while generation still improves). The latents come from a [`training_bank`] of
/// GENERATION_CHECK_BANK frames under these weights, as the node's come from the saved model's bank. Joints are
/// compared in the model's frame: the distance is the same in the camera frame, the change of
/// frame being rigid.
fn generation_error(
    arch: &ArchSpec,
    weights: &NamedTensors,
    f: &PreparedFeatures,
    rows: &[usize],
    seed: u64,
) -> Result<(f64, f64), KernelError> {
    let step = rows.len().div_ceil(GENERATION_CHECK_FRAMES).max(1);
    let picked: Vec<usize> = rows.iter().step_by(step).copied().collect();
    let decoder = crate::model::decoder_kernel(arch, weights)?;
    let (bank, _) = training_bank(arch, weights, f, GENERATION_CHECK_BANK)?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x6E4E_0000);
    let (k, l) = (GENERATION_CHECK_SAMPLES, arch.latent_dim);
    let mut scratch = Scratch::default();
    let (mut k1, mut best) = (0f64, 0f64);
    let mut input = Vec::with_capacity(k * (l + condition::DIM));
    let mut decoded = Vec::new();
    for &r in &picked {
        input.clear();
        for _ in 0..k {
            let mut z: Vec<f32> =
                (0..l).map(|_| -> f32 { StandardNormal.sample(&mut rng) }).collect();
            bank.draw_in_place(rng.gen_range(0..bank.entries()), &mut z);
            input.extend(z);
            input.extend_from_slice(&f.conds[r * condition::DIM..(r + 1) * condition::DIM]);
        }
        decoder.forward(&input, k, &mut scratch, &mut decoded);
        f.scalers.hand.unstandardise(&mut decoded);
        let mut truth = f.hands[r * hand::DIM..(r + 1) * hand::DIM].to_vec();
        f.scalers.hand.unstandardise(&mut truth);
        let errors: Vec<f64> = decoded
            .chunks_exact(hand::DIM)
            .map(|h| mpjpe_mm(&HandSample::from_vector(h).joints, &truth, false))
            .collect();
        k1 += errors[0];
        best += errors.iter().copied().fold(f64::INFINITY, f64::min);
    }
    let n = picked.len().max(1) as f64;
    Ok((k1 / n, best / n))
}

/// The latent bank of at most `max` training frames, evenly spaced and as they are (not
/// augmented), under `weights`; and how many training frames there are.
fn training_bank(
    arch: &ArchSpec,
    weights: &NamedTensors,
    f: &PreparedFeatures,
    max: usize,
) -> Result<(LatentBank, usize), KernelError> {
    let rows = bank_rows(&f.split.train, max);
    let bank = crate::model::encode_latent_bank(
        arch,
        weights,
        &gather(&f.hands, hand::DIM, &rows),
        &gather(&f.conds, condition::DIM, &rows),
    )?;
    Ok((bank, f.split.train.len()))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A raw object-frame condition: object pose (trans, rot) and the corners of a box of half
    /// extents `h` centred at the origin.
    fn box_condition(h: [f32; 3], pose: [f32; 6]) -> Vec<f32> {
        let mut c = pose.to_vec();
        for k in 0..8 {
            c.extend((0..3).map(|i| if k >> i & 1 == 1 { h[i] } else { -h[i] }));
        }
        c
    }

    #[test]
    fn a_resized_row_is_the_grasp_on_the_other_object_box_and_pose() {
        // object A: the palm on its +x face; object B: wider in x, its model origin elsewhere
        let (pose_a, pose_b) = ([0.01, 0.0, 0.0, 0.0, 0.0, 0.0], [-0.02, 0.01, 0.0, 0.0, 0.1, 0.0]);
        let conds =
            [box_condition([0.05, 0.1, 0.03], pose_a), box_condition([0.08, 0.1, 0.03], pose_b)]
                .concat();
        let mut hand_a = vec![0f32; hand::DIM];
        for j in 0..21 {
            hand_a[hand::JOINTS.start + 3 * j..][..3].copy_from_slice(&[
                0.06,
                0.01 * j as f32,
                0.0,
            ]);
        }
        let hands = [hand_a.clone(), hand_a.clone()].concat();
        let resizer = BoxResizer::new(hands, conds.clone(), &[0, 1]);
        assert_eq!(resizer.boxes.len(), 2);
        let (target, pose) =
            resizer.boxes.iter().find(|(h, _)| (h[0] - 0.08).abs() < 1e-6).copied().unwrap();
        let (hand, cond) = resizer.resized(0, target, pose);
        assert_eq!(
            &cond[..6],
            &pose_b,
            "the target object's pose, so the grasp no longer tells its object"
        );
        assert_eq!(half_extents(&cond).map(|v| (v * 1e4).round() / 1e4), [0.08, 0.1, 0.03]);
        for j in 0..21 {
            let p = &hand[hand::JOINTS.start + 3 * j..][..3];
            assert!(
                (p[0] - 0.09).abs() < 1e-6
                    && (p[1] - 0.01 * j as f32).abs() < 1e-6
                    && p[2].abs() < 1e-6,
                "joint {j}: {p:?}"
            );
        }
    }

    #[test]
    fn rows_go_mostly_to_boxes_like_their_own() {
        // boxes 1, 2 and 8 times as long in x as row 0's: weights 1, 2^-1/2 and 8^-1/2 at similarity 2
        let conds: Vec<f32> = [0.05, 0.1, 0.4]
            .iter()
            .flat_map(|&x| box_condition([x, 0.05, 0.05], [0.0; 6]))
            .collect();
        let resizer = BoxResizer::new(vec![0f32; 3 * hand::DIM], conds, &[0, 1, 2]);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut counts = [0usize; 3];
        for _ in 0..20_000 {
            let h = resizer.boxes[resizer.similar_box(0, &mut rng)].0;
            counts[[0.05, 0.1, 0.4].iter().position(|&x| (h[0] - x).abs() < 1e-6).unwrap()] += 1;
        }
        let share = counts.map(|c| c as f64 / 20_000.0);
        let total = 1.0 + 0.5f64.sqrt() + 0.125f64.sqrt();
        let want = [1.0, 0.5f64.sqrt(), 0.125f64.sqrt()].map(|w| w / total);
        for i in 0..3 {
            assert!((share[i] - want[i]).abs() < 0.015, "box {i}: {share:?} against {want:?}");
        }
    }
}
