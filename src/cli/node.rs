//! `grasp_pose_gen node`: the ROS 2 node, configured the ROS way
//! (`--ros-args --params-file F -p name:=value -r from:=to -r __ns:=/ns -r __node:=name`).

use anyhow::Result;
use clap::Args;
use tracing::{error, info};

use crate::ros::diagnostics::logging;
use crate::ros::graph::args::parse_ros_args;
use crate::ros::graph::context::domain_id_from_env;
use crate::ros::graph::NodeSetup;
use crate::ros::node::{load_model, run_node};

#[derive(Args, Debug)]
#[command(
    after_help = "Example: grasp_pose_gen node --ros-args --params-file params/grasp_pose_gen.yaml -p num_samples:=8\n\
The domain comes from ROS_DOMAIN_ID. SIGINT or SIGTERM stops the node cleanly."
)]
pub struct NodeArgs {
    /// ROS arguments, passed through untouched: --ros-args [--params-file F] [-p name:=value]
    /// [-r from:=to] [-r __ns:=/ns] [-r __node:=name] [--log-level L] [--disable-rosout-logs]
    #[arg(trailing_var_arg = true, allow_hyphen_values = true, num_args = 0.., value_name = "ROS_ARGS")]
    pub ros_args: Vec<String>,
}

pub fn run(a: NodeArgs) -> Result<()> {
    let ros = parse_ros_args(&a.ros_args)?;
    let setup = NodeSetup::from_args(&ros, domain_id_from_env()?)?;
    logging::init(setup.params.log_level);
    let model = load_model(&setup.params)?;
    run_node(&setup, model, shutdown_signal())?;
    info!("stopped");
    Ok(())
}

/// Resolves on SIGINT or SIGTERM.
async fn shutdown_signal() {
    use tokio::signal::unix::{signal, SignalKind};
    match signal(SignalKind::terminate()) {
        Ok(mut term) => {
            tokio::select! {
                _ = tokio::signal::ctrl_c() => info!("SIGINT received"),
                _ = term.recv() => info!("SIGTERM received"),
            }
        }
        Err(e) => {
            error!("cannot listen for SIGTERM ({e}); stop the node with SIGINT");
            let _ = tokio::signal::ctrl_c().await;
        }
    }
}
