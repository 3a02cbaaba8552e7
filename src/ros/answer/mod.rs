//! From checked inputs to the published answer: latents from (seed, stamp, object index), one
//! decoder batch for every object of an input, each object's grasps judged against its box
//! (`quality::judge`), selected (best first, `min_score`, the approach cone), given their gripper
//! grasp, mapped to the output frame (the input's convention, then `target_frame`), and the messages.
//!
//! Every grasp is judged and selected in the model's OpenGL frame; the approach cone, given in
//! the output frame, is turned into it. A rigid map changes no distance, so the quality figures and
//! the scores are those of the output frame as well.

use std::time::{Duration, Instant};

use crate::geometry::{opengl_from_optical, transform_hand, RigidTransform};
use crate::gripper::{gripper_grasp, GripperParams};
use crate::layout::{MANO_BETAS_DIM, NUM_CORNERS, NUM_JOINTS};
use crate::model::kernels::Scratch;
use crate::model::pool::{for_each_item, WorkerPool};
use crate::model_dir::quality_calibration::QualityCalibration;
use crate::quality::ranking::{select, select_in_cone, ApproachCone};
use crate::quality::{judge, scores, JudgedGrasp, QualityError};
use crate::ros::msgs::{HandGraspArray, Header, ObjectBox, Point};
use crate::ros::params::InputConvention;
use crate::sampler::{
    effective_oversample, keep_representatives, GraspModel, HandSample, ObjectCondition,
};
use messages::to_grasp;

/// With an approach cone, each object draws this many times more hands than without, and the
/// published ones are the best of those inside the cone (about half the draws of a
/// view-independent model approach from the side a robot can reach).
pub const CONE_DRAWS: usize = 4;

/// One object to answer.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectInput {
    /// Empty for a pose + box pair.
    pub detection_id: String,
    pub object_name: String,
    /// In the model's OpenGL frame.
    pub condition: ObjectCondition,
    /// The box corners in the input's frame, for the markers.
    pub corners: [Point; NUM_CORNERS],
}

/// One input to answer: a pose + box pair (one object) or a detection array (any number).
#[derive(Debug, Clone, PartialEq)]
pub struct Request {
    /// The input's header: its stamp seeds the latents and stamps the answer.
    pub header: Header,
    pub objects: Vec<ObjectInput>,
}

impl Request {
    /// The request of a checked pose + box pair: the pose's header, the box's name and corners.
    pub fn pair(header: Header, object: &ObjectBox, condition: ObjectCondition) -> Request {
        let input = ObjectInput {
            detection_id: String::new(),
            object_name: object.object_name.clone(),
            condition,
            corners: object.corners,
        };
        Request { header, objects: vec![input] }
    }
}

/// Where an answer is expressed: the output frame's id and the map from the input's frame to it
/// (`None`: the output frame is the input's).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Placement {
    pub frame_id: String,
    pub output_from_input: Option<RigidTransform>,
}

impl Placement {
    /// The answer in the input's own frame.
    pub fn input_frame(header: &Header) -> Placement {
        Placement { frame_id: header.frame_id.clone(), output_from_input: None }
    }
}

/// How answers are made: the node parameters (or a service request's overrides) that shape them.
#[derive(Debug, Clone)]
pub struct AnswerSettings {
    pub num_samples: usize,
    /// Prior draws per published grasp (see [`GraspModel::sample`]).
    pub oversample: usize,
    pub seed: u64,
    pub convention: InputConvention,
    pub mano_betas: [f32; MANO_BETAS_DIM],
    /// Best first by score (else in draw order).
    pub rank: bool,
    pub min_score: f64,
    /// In the output frame; `None`: every approach.
    pub cone: Option<ApproachCone>,
    pub refine_steps: usize,
    pub gripper: GripperParams,
    /// Leave out grasps wider than the gripper opens (else they are published, marked infeasible).
    pub drop_infeasible: bool,
    /// Most answers drawn on grasp/markers per second of input stamp time (0: every answer).
    pub markers_max_rate: f64,
}

impl AnswerSettings {
    /// The defaults of the node's parameters that shape grasps, for `num_samples` grasps.
    pub fn new(num_samples: usize, seed: u64) -> AnswerSettings {
        AnswerSettings {
            num_samples,
            oversample: crate::sampler::DEFAULT_OVERSAMPLE,
            seed,
            convention: InputConvention::OpenGl,
            mano_betas: [0.0; MANO_BETAS_DIM],
            rank: true,
            min_score: 0.0,
            cone: None,
            refine_steps: 0,
            gripper: GripperParams::default(),
            drop_infeasible: false,
            markers_max_rate: 0.0,
        }
    }

    /// Whether these settings can answer with this model: a positive `min_score` needs scores.
    pub fn check(&self, model: &GraspModel) -> Result<(), QualityError> {
        self.check_calibrated(model.quality_calibration().is_some())
    }

    /// [`check`](Self::check) for a model that has (`calibrated`) or lacks a quality calibration.
    pub fn check_calibrated(&self, calibrated: bool) -> Result<(), QualityError> {
        select(calibrated.then_some(&[][..]), self.rank, self.min_score, 0).map(|_| ())
    }
}

/// Time spent in each stage of one answer.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StageTimes {
    /// Latents and the decoder batch.
    pub decode: Duration,
    /// Refinement, quality, score and selection.
    pub quality: Duration,
    /// Output frame, gripper grasps and the messages.
    pub gripper: Duration,
}

/// The grasps of every object of a request, in input order, and what the selection left out.
#[derive(Debug, Clone, PartialEq)]
pub struct Answered {
    pub objects: Vec<HandGraspArray>,
    /// The box corners of each object, in the output frame.
    pub corners: Vec<[Point; NUM_CORNERS]>,
    /// Objects whose answer is short because too few draws lay in the approach cone.
    pub cone_short: usize,
    pub times: StageTimes,
}

/// Answers every object of `req` with one decoder batch. The grasps depend on (seed, stamp,
/// object index, condition) and the settings alone.
pub fn answer_objects(
    model: &GraspModel,
    settings: &AnswerSettings,
    req: &Request,
    placement: &Placement,
    scratch: &mut Scratch,
) -> Result<Answered, QualityError> {
    let started = Instant::now();
    let k = settings.num_samples;
    let per_grasp = effective_oversample(k, settings.oversample)
        * if settings.cone.is_some() { CONE_DRAWS } else { 1 };
    let conds: Vec<Vec<f32>> = req.objects.iter().map(|o| o.condition.to_vector()).collect();
    let cond_refs: Vec<&[f32]> = conds.iter().map(Vec::as_slice).collect();
    let stamp = (req.header.stamp.sec, req.header.stamp.nanosec);
    let draws = match req.objects.is_empty() {
        true => Vec::new(),
        false => model.draw_objects(&cond_refs, settings.seed, stamp, k * per_grasp, scratch),
    };
    let decoded = Instant::now();
    let output_from_gl = output_from_model_frame(settings.convention, placement);
    let cone_gl = settings
        .cone
        .map(|c| ApproachCone { direction: output_from_gl.rotation.inverse() * c.direction, ..c });
    let chosen = choose_each(model, settings, draws, &conds, cone_gl.as_ref(), scratch.pool())?;
    let judged = Instant::now();
    let header = Header { stamp: req.header.stamp, frame_id: placement.frame_id.clone() };
    let to_output = |p: Point| match &placement.output_from_input {
        Some(t) => Point::from_f32(t.apply([p.x as f32, p.y as f32, p.z as f32])),
        None => p,
    };
    let mut answered = Answered {
        objects: Vec::new(),
        corners: Vec::new(),
        cone_short: 0,
        times: StageTimes::default(),
    };
    for (object, choice) in req.objects.iter().zip(chosen) {
        answered.cone_short += usize::from(choice.cone_short);
        answered.objects.push(object_answer(
            model,
            settings,
            &header,
            object,
            choice,
            &output_from_gl,
        ));
        answered.corners.push(object.corners.map(to_output));
    }
    answered.times = StageTimes {
        decode: decoded - started,
        quality: judged - decoded,
        gripper: judged.elapsed(),
    };
    Ok(answered)
}

/// An object's selected grasps, still in the model's frame, and why fewer than asked.
struct ObjectSelection {
    grasps: Vec<(u32, JudgedGrasp)>,
    notes: Vec<String>,
    cone_short: bool,
}

type SelectionResult = Result<ObjectSelection, QualityError>;

/// [`choose`] for every object. With a pool the objects are shared between its threads, or, for
/// one object alone, the judging of its grasps is: each object's choice depends on its own draws
/// alone, and each grasp's judgement on that grasp alone, so the answer is the same on any number.
fn choose_each(
    model: &GraspModel,
    settings: &AnswerSettings,
    draws: Vec<Vec<HandSample>>,
    conds: &[Vec<f32>],
    cone: Option<&ApproachCone>,
    pool: Option<&WorkerPool>,
) -> Result<Vec<ObjectSelection>, QualityError> {
    if draws.len() == 1 {
        let object = draws.into_iter().next().expect("one object");
        return Ok(vec![choose(model, settings, object, &conds[0], cone, pool)?]);
    }
    let mut objects: Vec<(Vec<HandSample>, Option<SelectionResult>)> =
        draws.into_iter().map(|d| (d, None)).collect();
    for_each_item(pool, &mut objects, &|i, (draws, choice)| {
        *choice = Some(choose(model, settings, std::mem::take(draws), &conds[i], cone, None))
    });
    objects.into_iter().map(|(_, choice)| choice.expect("every object is chosen")).collect()
}

/// [`judge`] of `hands`, cut into one contiguous part per thread of `pool` (where there is one):
/// refinement and judging take most of an answer's time after the decode, and a single object's
/// grasps are independent of each other.
fn judge_shared(
    pool: Option<&WorkerPool>,
    hands: Vec<HandSample>,
    cond: &[f32],
    calibration: Option<&QualityCalibration>,
    refine_steps: usize,
) -> Vec<JudgedGrasp> {
    let parts = pool.map_or(1, WorkerPool::threads).min(hands.len());
    if parts < 2 {
        return judge(hands, cond, calibration, refine_steps);
    }
    let size = hands.len().div_ceil(parts);
    let mut rest = hands.into_iter();
    let mut pieces: Vec<(Vec<HandSample>, Vec<JudgedGrasp>)> =
        (0..parts).map(|_| (rest.by_ref().take(size).collect(), Vec::new())).collect();
    for_each_item(pool, &mut pieces, &|_, (hands, judged)| {
        *judged = judge(std::mem::take(hands), cond, calibration, refine_steps)
    });
    pieces.into_iter().flat_map(|(_, judged)| judged).collect()
}

/// Judges an object's draws (on the threads of `pool`, where there is one) and picks those to
/// publish: without a cone, `k` representatives ranked and floored by `min_score`; with one, the
/// best `k` of the draws inside it.
fn choose(
    model: &GraspModel,
    settings: &AnswerSettings,
    draws: Vec<HandSample>,
    cond: &[f32],
    cone: Option<&ApproachCone>,
    pool: Option<&WorkerPool>,
) -> Result<ObjectSelection, QualityError> {
    let k = settings.num_samples;
    let calibration = model.quality_calibration();
    let mut notes = Vec::new();
    let (judged, order, cone_short) = match cone {
        None => {
            let judged = judge_shared(
                pool,
                keep_representatives(draws, k),
                cond,
                calibration,
                settings.refine_steps,
            );
            let order = select(
                scores(&judged).as_deref(),
                settings.rank,
                settings.min_score,
                judged.len(),
            )?;
            (judged, order, false)
        }
        Some(cone) => {
            let drawn = draws.len();
            let judged = judge_shared(pool, draws, cond, calibration, settings.refine_steps);
            let all_scores = scores(&judged);
            // the floor first (it checks min_score against the calibration), then the cone
            let floor = select(all_scores.as_deref(), false, settings.min_score, judged.len())?;
            let joints: Vec<[[f32; 3]; NUM_JOINTS]> =
                judged.iter().map(|g| g.hand.joints).collect();
            let ranked_by = if settings.rank { all_scores.as_deref() } else { None };
            let inside = select_in_cone(&joints, ranked_by, cone, drawn);
            if inside.inside < k {
                notes.push(format!(
                    "only {} of {drawn} draws approach within {} degrees of approach_direction",
                    inside.inside, cone.max_angle_deg
                ));
            }
            let order: Vec<usize> =
                inside.chosen.into_iter().filter(|i| floor.contains(i)).take(k).collect();
            (judged, order, inside.inside < k)
        }
    };
    let below = match cone {
        None => judged.len() - order.len(),
        Some(_) => 0,
    };
    if below > 0 {
        notes.push(format!(
            "{below} of {} grasps scored below min_score {}",
            judged.len(),
            settings.min_score
        ));
    }
    let mut slots: Vec<Option<JudgedGrasp>> = judged.into_iter().map(Some).collect();
    let grasps = order.into_iter().filter_map(|i| slots[i].take().map(|g| (i as u32, g))).collect();
    Ok(ObjectSelection { grasps, notes, cone_short })
}

/// The map from the model's OpenGL frame to the output frame: the input's convention, then
/// the placement's transform.
fn output_from_model_frame(convention: InputConvention, placement: &Placement) -> RigidTransform {
    let input_from_gl = match convention {
        InputConvention::OpenGl => RigidTransform::identity(),
        // diag(1, -1, -1) is its own inverse
        InputConvention::Optical => opengl_from_optical(),
    };
    match &placement.output_from_input {
        Some(t) => t.compose(&input_from_gl),
        None => input_from_gl,
    }
}

fn object_answer(
    model: &GraspModel,
    settings: &AnswerSettings,
    header: &Header,
    object: &ObjectInput,
    choice: ObjectSelection,
    output_from_gl: &RigidTransform,
) -> HandGraspArray {
    let moves = *output_from_gl != RigidTransform::identity();
    let mut grasps = Vec::with_capacity(choice.grasps.len());
    let mut infeasible = 0;
    for (sample_index, g) in choice.grasps {
        let hand = match moves {
            true => HandSample::from_vector(&transform_hand(output_from_gl, &g.hand.to_vector())),
            false => g.hand,
        };
        let gripper = gripper_grasp(&hand.joints, &g.quality.fingertip_contact, &settings.gripper);
        if settings.drop_infeasible && !gripper.feasible {
            infeasible += 1;
            continue;
        }
        grasps.push(to_grasp(
            &hand,
            &settings.mano_betas,
            sample_index,
            g.score,
            &g.quality,
            &gripper,
        ));
    }
    let mut notes = choice.notes;
    if infeasible > 0 {
        notes.push(format!(
            "{infeasible} grasps wider than gripper_max_width {} m were left out",
            settings.gripper.max_width
        ));
    }
    HandGraspArray {
        header: header.clone(),
        detection_id: object.detection_id.clone(),
        object_name: object.object_name.clone(),
        model_id: model.model_id().to_string(),
        grasps,
        requested: settings.num_samples as u32,
        message: notes.join("; "),
    }
}

pub mod markers;
pub mod messages;

#[cfg(test)]
mod tests;
