//! `franka_sim`: the MuJoCo twin of the FR3 + RealSense cell on DDS, speaking the topics
//! and actions of franka_ros2, franka_gripper and realsense2_camera. Ground truth for
//! evaluation and oracle planning is on `/sim/...` only.

use std::process::ExitCode;

use clap::Parser;
use franka_sim::config::SimConfig;

#[derive(Debug, Parser)]
#[command(version, about, long_about = None)]
struct Args {
    #[command(flatten)]
    node: tdp_node::NodeArgs,
    /// Task (overrides the config): stack1, stack2, stack4, bowl1, bowl2, bowl3.
    #[arg(long)]
    task: Option<String>,
    /// Episode seed (overrides the config).
    #[arg(long)]
    seed: Option<u64>,
    /// Lockstep with tdp_policy (evaluation): the world waits for the policy's answer
    /// to every camera frame; see physics.lockstep in config/franka_sim.yaml.
    #[arg(long)]
    lockstep: bool,
}

fn main() -> ExitCode {
    tdp_node::allocator::reuse_frame_buffers();
    let rosout = tdp_node::logging::init();
    let args = Args::parse();
    let mut config = match SimConfig::layered(args.node.config.as_deref(), &args.node.params) {
        Ok(c) => c,
        Err(e) => return tdp_node::args::config_error(e),
    };
    if let Some(t) = args.task {
        config.task = t;
    }
    if let Some(s) = args.seed {
        config.seed = s;
    }
    config.physics.lockstep |= args.lockstep;
    if let Err(e) = config.task_kind().and_then(|t| config.check_for_task(t)) {
        return tdp_node::args::config_error(e);
    }
    if args.node.check {
        let episode = franka_sim::tasks::Episode::generate(
            config.task_kind().expect("checked"),
            config.seed,
            &config.variations,
        );
        return match franka_sim::model::scene_xml(&config.scene(&episode)) {
            Ok(_) => tdp_node::args::config_ok("the Panda model loads"),
            Err(e) => tdp_node::args::config_error(e),
        };
    }
    tdp_node::run_node_main(|shutdown| async move {
        franka_sim::node::run(config, &rosout, shutdown).await
    })
}
