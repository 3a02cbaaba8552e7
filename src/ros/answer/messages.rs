//! The answer as messages: HandGrasp (hand, score, quality, gripper grasp), the arrays of a pair
//! and of a detection array, the gripper poses, and the response to a refused request.

use super::markers::gripper_poses;
use super::Answered;
use crate::gripper::{GripperGrasp, Pose as GripperPose};
use crate::layout::MANO_BETAS_DIM;
use crate::quality::GraspQuality;
use crate::ros::msgs::{
    self, DetectionGrasps, GenerateGraspsResponse, HandGrasp, HandGraspArray, Header, Point,
    PoseArray, Quaternion, Vector3,
};
use crate::sampler::{GraspModel, HandSample};

/// A published HandGrasp: the hand in the output frame, its score (-1 without one), its quality
/// and its gripper grasp.
pub fn to_grasp(
    s: &HandSample,
    betas: &[f32; MANO_BETAS_DIM],
    sample_index: u32,
    score: Option<f64>,
    q: &GraspQuality,
    g: &GripperGrasp,
) -> HandGrasp {
    let t = s.mano_trans;
    HandGrasp {
        joints: s.joints.map(Point::from_f32),
        mano_pose: s.mano_pose,
        mano_trans: Vector3 { x: t[0] as f64, y: t[1] as f64, z: t[2] as f64 },
        mano_betas: *betas,
        sample_index,
        score: score.map_or(-1.0, |s| s as f32),
        quality: quality_msg(q),
        gripper: gripper_msg(g),
    }
}

fn quality_msg(q: &GraspQuality) -> msgs::GraspQuality {
    msgs::GraspQuality {
        penetration_depth: q.penetration_depth_m as f32,
        fingertip_contact: q.fingertip_contact,
        thumb_opposed: q.thumb_opposed,
        anatomical: match q.anatomical {
            None => msgs::GraspQuality::ANATOMICAL_UNKNOWN,
            Some(true) => msgs::GraspQuality::ANATOMICAL_PLAUSIBLE,
            Some(false) => msgs::GraspQuality::ANATOMICAL_IMPLAUSIBLE,
        },
    }
}

fn gripper_msg(g: &GripperGrasp) -> msgs::GripperGrasp {
    let pose = |p: &GripperPose| {
        let [x, y, z, w] = p.orientation;
        msgs::Pose {
            position: Point { x: p.position[0], y: p.position[1], z: p.position[2] },
            orientation: Quaternion { x, y, z, w },
        }
    };
    let [x, y, z] = g.approach;
    msgs::GripperGrasp {
        pose: pose(&g.pose),
        pregrasp_pose: pose(&g.pregrasp_pose),
        approach: Vector3 { x, y, z },
        width: g.width,
        mode: g.mode as u8,
        feasible: g.feasible,
    }
}

/// The answer to one pose + box pair (grasp/hands).
pub fn pair_answer(answered: &Answered) -> HandGraspArray {
    answered.objects.first().cloned().unwrap_or_default()
}

/// The answer to one detection array (grasp/detection_grasps, the service's grasps).
pub fn detection_answer(
    model: &GraspModel,
    answered: &Answered,
    header: &Header,
    skipped: u32,
) -> DetectionGrasps {
    DetectionGrasps {
        header: header.clone(),
        model_id: model.model_id().to_string(),
        objects: answered.objects.clone(),
        skipped,
    }
}

/// Every gripper pose of an answer, object by object, each object's best first
/// (grasp/gripper_poses).
pub fn all_gripper_poses(answered: &Answered, header: &Header) -> PoseArray {
    gripper_poses(header, answered.objects.iter().flat_map(|o| o.grasps.iter().map(|g| &g.gripper)))
}

/// The response to a request that is refused or cannot be answered: `success` false, the reason,
/// and no grasps.
pub fn failed_response(header: &Header, model_id: &str, message: String) -> GenerateGraspsResponse {
    GenerateGraspsResponse {
        success: false,
        message,
        grasps: DetectionGrasps {
            header: header.clone(),
            model_id: model_id.to_string(),
            ..Default::default()
        },
    }
}
