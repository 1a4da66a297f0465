//! `franka_sim`: the MuJoCo twin of the FR3 + RealSense cell on DDS, speaking the topics
//! and actions of franka_ros2, franka_gripper and realsense2_camera. Ground truth for
//! evaluation and oracle planning is on `/sim/...` only.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use franka_sim::config::SimConfig;

#[derive(Debug, Parser)]
#[command(version, about, long_about = None)]
struct Args {
    /// Config file, layered over the shipped config/franka_sim.yaml (give only what
    /// differs).
    #[arg(long)]
    config: Option<PathBuf>,
    /// ROS-style parameter overrides, e.g. `-p cameras.noise_sigma:=0.16`.
    #[arg(short = 'p', long = "param", value_name = "KEY:=VALUE")]
    params: Vec<String>,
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
    /// Check the config (and that the Panda model loads) and exit.
    #[arg(long)]
    check: bool,
}

fn main() -> ExitCode {
    let rosout = tdp_node::logging::init();
    let args = Args::parse();
    let mut config = match SimConfig::layered(args.config.as_deref(), &args.params) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    if let Some(t) = args.task {
        config.task = t;
    }
    if let Some(s) = args.seed {
        config.seed = s;
    }
    config.physics.lockstep |= args.lockstep;
    if let Err(e) = config.task_kind() {
        eprintln!("error: {e}");
        return ExitCode::from(2);
    }
    if args.check {
        let episode = franka_sim::tasks::Episode::generate(
            config.task_kind().expect("checked"),
            config.seed,
            &config.variations,
        );
        return match franka_sim::model::scene_xml(&config.scene(&episode)) {
            Ok(_) => {
                println!("config ok");
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("error: {e}");
                ExitCode::from(2)
            }
        };
    }
    tdp_node::run_node_main(|shutdown| async move {
        franka_sim::node::run(config, &rosout, shutdown).await
    })
}
