//! `vlm_planner`: instruction -> sub-tasks -> a voxel trajectory per sub-task.

use std::process::ExitCode;

use clap::Parser;
use vlm_planner::config::PlannerConfig;

/// Plans instructions from /tdp/instruction into gripper-delimited sub-tasks and a
/// voxel trajectory per sub-task (/tdp/plan, /tdp/subtask, /tdp/voxel_trajectory),
/// advancing on gripper events. Runs on the defaults in config/vlm_planner.yaml without
/// arguments; the VLM's API key comes from the environment variable vlm.api_key_env names.
#[derive(Debug, Parser)]
#[command(version)]
struct Args {
    #[command(flatten)]
    node: tdp_node::NodeArgs,
}

fn main() -> ExitCode {
    tdp_node::allocator::reuse_frame_buffers();
    let rosout = tdp_node::logging::init();
    let args = Args::parse();
    let config = PlannerConfig::layered(args.node.config.as_deref(), &args.node.params);
    let validated = match config.and_then(PlannerConfig::validate) {
        Ok(v) => v,
        Err(e) => return tdp_node::args::config_error(e),
    };
    if args.node.check {
        return tdp_node::args::config_ok("");
    }
    tdp_node::run_node_main(|shutdown| async move {
        vlm_planner::node::run(validated, &rosout, shutdown).await
    })
}
