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
    /// Config file, layered over the shipped config/tdp_policy.yaml (give only what
    /// differs; config/tdp_policy_sim.yaml is the twin's).
    #[arg(long)]
    config: Option<PathBuf>,
    /// The `tdp train` run directory (overrides `checkpoint:`).
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// ROS-style parameter overrides, e.g. `-p safety.watchdog_ms:=200`.
    #[arg(short = 'p', long = "param", value_name = "KEY:=VALUE")]
    params: Vec<String>,
    /// Check the config and that the checkpoint loads, then exit.
    #[arg(long)]
    check: bool,
}

fn main() -> ExitCode {
    let rosout = tdp_node::logging::init();
    let args = Args::parse();
    let mut params = args.params.clone();
    if let Some(c) = &args.checkpoint {
        params.push(format!(
            "checkpoint:={}",
            serde_json::to_string(&c.display().to_string()).expect("a string serialises")
        ));
    }
    let validated = match PolicyNodeConfig::layered(args.config.as_deref(), &params)
        .and_then(PolicyNodeConfig::validate)
    {
        Ok(v) => v,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    if args.check {
        return match tdp_model::Policy::load(&validated.config.checkpoint, tch::Device::Cpu) {
            Ok(p) => {
                println!(
                    "config ok; checkpoint {} loads ({}, {} Hz)",
                    validated.config.checkpoint.display(),
                    p.cfg.model.variant.as_str(),
                    p.cfg.dataset.control_rate_hz
                );
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!(
                    "error: checkpoint {}: {e}",
                    validated.config.checkpoint.display()
                );
                ExitCode::from(2)
            }
        };
    }
    tdp_node::run_node_main(|shutdown| async move {
        tdp_policy::node::run(validated, &rosout, shutdown).await
    })
}
