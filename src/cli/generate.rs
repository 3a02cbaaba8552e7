//! `grasp_pose_gen generate`: grasps for one object pose, without ROS.

use std::path::PathBuf;

use anyhow::{anyhow, bail};
use serde::Serialize;

use crate::layout::NUM_CORNERS;
use crate::model::kernels::Scratch;
use crate::sampler::{GraspModel, HandSample, ObjectCondition, DEFAULT_OVERSAMPLE};

/// Generate K grasps for an object given by its pose and box corners, in an OpenGL-convention
/// camera frame (HO-3D's), metres. Latents come from (seed, stamp 0, sample index), as the node
/// would draw them for a message stamped 0.
#[derive(clap::Args, Debug)]
pub struct GenerateArgs {
    #[arg(long, value_name = "DIR")]
    pub model: PathBuf,
    /// Object translation X,Y,Z (m).
    #[arg(long, value_name = "X,Y,Z", allow_hyphen_values = true)]
    pub obj_trans: String,
    /// Object rotation as an axis-angle RX,RY,RZ (rad).
    #[arg(long, value_name = "RX,RY,RZ", allow_hyphen_values = true)]
    pub obj_rot: String,
    /// The 8 box corners after the pose, 24 comma-separated values in objCorners3D order.
    #[arg(long, value_name = "C1,..,C24", allow_hyphen_values = true)]
    pub corners: String,
    /// Number of grasps.
    #[arg(short = 'n', long, default_value_t = 1)]
    pub num: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Draws per grasp: the K grasps are representatives of K x oversample draws, as the
    /// node makes them (1: K independent draws).
    #[arg(long, default_value_t = DEFAULT_OVERSAMPLE)]
    pub oversample: usize,
    #[arg(long)]
    pub json: bool,
}

fn numbers(flag: &str, text: &str, count: usize) -> anyhow::Result<Vec<f32>> {
    let values = text
        .split(',')
        .map(|v| v.trim().parse::<f32>().map_err(|_| anyhow!("--{flag}: {v:?} is not a number")))
        .collect::<anyhow::Result<Vec<f32>>>()?;
    if values.len() != count {
        bail!("--{flag}: expected {count} comma-separated values, found {}", values.len());
    }
    if let Some(bad) = values.iter().find(|v| !v.is_finite()) {
        bail!("--{flag}: {bad} is not finite");
    }
    Ok(values)
}

#[derive(Serialize)]
struct GraspJson<'a> {
    sample_index: usize,
    joints: &'a [[f32; 3]],
    mano_pose: &'a [f32],
    mano_trans: &'a [f32; 3],
}

pub fn run(a: GenerateArgs) -> anyhow::Result<()> {
    anyhow::ensure!(a.num > 0, "-n must be at least 1");
    anyhow::ensure!(a.oversample > 0, "--oversample must be at least 1");
    let trans = numbers("obj-trans", &a.obj_trans, 3)?;
    let rot = numbers("obj-rot", &a.obj_rot, 3)?;
    let corners = numbers("corners", &a.corners, 3 * NUM_CORNERS)?;
    let model = GraspModel::load(&a.model)?;
    let mut object = ObjectCondition {
        obj_trans: [0.0; 3],
        obj_rot: [0.0; 3],
        corners: [[0.0; 3]; NUM_CORNERS],
    };
    object.obj_trans.copy_from_slice(&trans);
    object.obj_rot.copy_from_slice(&rot);
    for (c, v) in object.corners.iter_mut().zip(corners.chunks_exact(3)) {
        c.copy_from_slice(v);
    }
    let hands = model.sample(
        &object.to_vector(),
        a.seed,
        (0, 0),
        a.num,
        a.oversample,
        &mut Scratch::default(),
    );
    if a.json {
        let out: Vec<GraspJson> = hands
            .iter()
            .enumerate()
            .map(|(i, h)| GraspJson {
                sample_index: i,
                joints: &h.joints,
                mano_pose: &h.mano_pose,
                mano_trans: &h.mano_trans,
            })
            .collect();
        println!(
            "{}",
            serde_json::to_string_pretty(
                &serde_json::json!({ "model_id": model.model_id(), "grasps": out })
            )?
        );
    } else {
        for (i, h) in hands.iter().enumerate() {
            print_grasp(i, h);
        }
    }
    Ok(())
}

fn print_grasp(i: usize, h: &HandSample) {
    let fmt3 = |p: &[f32]| format!("{:8.4} {:8.4} {:8.4}", p[0], p[1], p[2]);
    println!("grasp {i}: mano_trans {}", fmt3(&h.mano_trans));
    println!(
        "  mano_pose {}",
        h.mano_pose.iter().map(|v| format!("{v:.3}")).collect::<Vec<_>>().join(" ")
    );
    for (name, j) in crate::layout::JOINT_NAMES.iter().zip(&h.joints) {
        println!("  {name:<11} {}", fmt3(j));
    }
}
