//! The `grasp_pose_gen` command line: one subcommand per file.

use clap::{Parser, Subcommand};

pub mod bench;
pub mod bench_node;
pub mod calibrate;
pub mod decode;
pub mod eval;
pub mod generate;
pub mod import_pth;
pub mod node;
pub mod params;
pub mod prepare;
pub mod train;

#[derive(Parser, Debug)]
#[command(
    name = "grasp_pose_gen",
    version,
    about = "Human-like hand grasps for a seen object, from a conditional VAE"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    Train(train::TrainArgs),
    Eval(eval::EvalArgs),
    Calibrate(calibrate::CalibrateArgs),
    Generate(generate::GenerateArgs),
    ImportPth(import_pth::ImportPthArgs),
    Decode(decode::DecodeArgs),
    Bench(bench::BenchArgs),
    /// Run the ROS 2 node (object/pose + object/box in, grasp/hands + grasp/markers out).
    Node(node::NodeArgs),
    /// Benchmark the node over DDS on loopback: latency, zero-drop pair rate, memory.
    BenchNode(bench_node::BenchNodeArgs),
    /// Print the node's parameters (name, type, default, accepted values, description).
    Params(params::ParamsArgs),
    Prepare(prepare::PrepareArgs),
}

/// Runs the parsed command line.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    // a serving kernel asked for but not available stops every command before it starts
    crate::model::kernels::Isa::from_env()?;
    match cli.command {
        Command::Train(a) => train::run(a),
        Command::Eval(a) => eval::run(a),
        Command::Calibrate(a) => calibrate::run(a),
        Command::Generate(a) => generate::run(a),
        Command::ImportPth(a) => import_pth::run(a),
        Command::Decode(a) => decode::run(a),
        Command::Bench(a) => bench::run(a),
        Command::Node(a) => node::run(a),
        Command::BenchNode(a) => bench_node::run(a),
        Command::Params(a) => params::run(a),
        Command::Prepare(a) => prepare::run(a),
    }
}
