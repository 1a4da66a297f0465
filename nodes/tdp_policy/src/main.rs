//! `tdp_policy`: the trajectory-conditioned diffusion policy on the robot.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use tdp_policy::PolicyNodeConfig;

/// Runs a `tdp train` checkpoint on camera_ingest's images and the arm's joint states,
/// and sends safe JointTrajectory chunks to /fr3_arm_controller/joint_trajectory and
/// grasp/move goals to franka_gripper.
///
/// Output is gated: with the robot config nothing is sent until `true` is published on
/// /tdp/policy/enable (std_msgs/Bool, transient local). Status (JSON, once a second):
/// `ros2 topic echo /tdp/policy/status`. Every key: config/tdp_policy.yaml.
#[derive(Debug, Parser)]
#[command(version)]
struct Args {
    /// (config/tdp_policy_sim.yaml is the twin's config file.)
    #[command(flatten)]
    node: tdp_node::NodeArgs,
    /// The `tdp train` run directory (overrides `checkpoint:`).
    #[arg(long)]
    checkpoint: Option<PathBuf>,
}

fn main() -> ExitCode {
    tdp_node::allocator::reuse_frame_buffers();
    let rosout = tdp_node::logging::init();
    let args = Args::parse();
    let mut params = args.node.params.clone();
    if let Some(c) = &args.checkpoint {
        params.push(format!(
            "checkpoint:={}",
            serde_json::to_string(&c.display().to_string()).expect("a string serialises")
        ));
    }
    let validated = match PolicyNodeConfig::layered(args.node.config.as_deref(), &params)
        .and_then(PolicyNodeConfig::validate)
    {
        Ok(v) => v,
        Err(e) => return tdp_node::args::config_error(e),
    };
    if args.node.check {
        let checkpoint = validated.config.checkpoint.display();
        return match tdp_model::Policy::load(&validated.config.checkpoint, tch::Device::Cpu) {
            Ok(p) => tdp_node::args::config_ok(&format!(
                "checkpoint {checkpoint} loads ({}, {} Hz)",
                p.cfg.model.variant.as_str(),
                p.cfg.dataset.control_rate_hz
            )),
            Err(e) => tdp_node::args::config_error(format!("checkpoint {checkpoint}: {e}")),
        };
    }
    tdp_node::run_node_main(|shutdown| async move {
        tdp_policy::node::run(validated, &rosout, shutdown).await
    })
}
