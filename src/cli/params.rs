//! `grasp_pose_gen params`: the node's parameters as their declarations give them.

use clap::Args;

use crate::ros::params::{markdown_table, params_file_text, PARAMETERS};

/// Print the node's parameters: name, type, default, accepted values and description (a table);
/// `--yaml` as a params file of the defaults, `--markdown` as the README's table.
#[derive(Args, Debug)]
pub struct ParamsArgs {
    /// A ROS 2 params file of the defaults (what params/grasp_pose_gen.yaml holds).
    #[arg(long, conflicts_with = "markdown")]
    pub yaml: bool,
    /// A markdown table (what the README holds).
    #[arg(long)]
    pub markdown: bool,
}

pub fn run(a: ParamsArgs) -> anyhow::Result<()> {
    if a.yaml {
        print!("{}", params_file_text());
    } else if a.markdown {
        print!("{}", markdown_table());
    } else {
        for p in PARAMETERS {
            println!(
                "{:<18} {:<13} {:<26} {}",
                p.name,
                p.rule.ros_type(),
                p.rule.accepted(),
                p.description
            );
        }
    }
    Ok(())
}
