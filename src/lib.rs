//! grasp_pose_gen: human-like hand grasps for a seen object, from a conditional VAE, as a ROS 2 node.
//!
//! Layers, bottom up; a module uses its own layer and those below it, never one above
//! (`tests/layers.rs` checks it):
//! 1. [`layout`], [`geometry`], [`locks`]: the 114/30 feature layouts, rigid transforms (pure
//!    math) and the lock that outlives a panic;
//! 2. [`model`]: the network as pure math (architectures, weights, training engines, serving
//!    kernels, latent bank), and beside it, apart from it, [`data`]: HO-3D reading (pickles), the
//!    prepared feature file, feature frames, scalers and splits;
//! 3. [`model_dir`]: the model directory, the artifact over both (config, scalers, split, bank,
//!    provenance, `.pth` import);
//! 4. [`sampler`], [`train`], [`eval`], [`plot`], [`quality`], [`gripper`]: generating grasps,
//!    training and evaluating models, judging grasps against the object's box and deriving gripper
//!    grasps from them (no ROS, no DDS);
//! 5. [`ros`]: messages, parameters, the node's graph, diagnostics, the answer, its inputs and
//!    the node (layered in turn; see its module doc);
//! 6. [`bench`]: benchmarks that print figures: decode latency, training throughput, the node end
//!    to end over DDS;
//! 7. [`cli`]: the subcommands of the `grasp_pose_gen` binary, which parse and print.

// Errors here name the file, field or topic and what was wrong, so they carry paths and strings;
// they are returned on cold paths (loading, start-up, bad input), where their size costs nothing.
#![allow(clippy::result_large_err)]

pub mod bench;
pub mod cli;
pub mod data;
pub mod eval;
pub mod geometry;
pub mod gripper;
pub mod layout;
pub mod locks;
pub mod model;
pub mod model_dir;
pub mod plot;
pub mod quality;
pub mod ros;
pub mod sampler;
pub mod train;
