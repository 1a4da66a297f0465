//! `vlm_planner`: instruction -> sub-tasks -> a voxel trajectory per sub-task.

use std::path::PathBuf;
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
    /// Config file, layered over the shipped config/vlm_planner.yaml (give only what
    /// differs).
    #[arg(long)]
    config: Option<PathBuf>,
    /// ROS-style parameter overrides, e.g. `-p mode:=oracle`.
    #[arg(short = 'p', long = "param", value_name = "KEY:=VALUE")]
    params: Vec<String>,
    /// Check the config (and the prompt files it names) and exit.
    #[arg(long)]
    check: bool,
}

fn main() -> ExitCode {
    let rosout = tdp_node::logging::init();
    let args = Args::parse();
    let config = PlannerConfig::layered(args.config.as_deref(), &args.params);
    let validated = match config.and_then(PlannerConfig::validate) {
        Ok(v) => v,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    if args.check {
        println!("config ok");
        return ExitCode::SUCCESS;
    }
    tdp_node::run_node_main(|shutdown| async move {
        vlm_planner::node::run(validated, &rosout, shutdown).await
    })
}
