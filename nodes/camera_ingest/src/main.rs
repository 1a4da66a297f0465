//! `camera_ingest`: RealSense frames → policy images and the planner's top-down view.

use std::path::PathBuf;
use std::process::ExitCode;

use camera_ingest::config::CameraIngestConfig;
use clap::Parser;

/// RealSense colour + aligned depth → /tdp/front/image, /tdp/wrist/image (policy size)
/// and /tdp/topdown/{image,height} for the planner. Runs on the defaults in
/// config/camera_ingest.yaml (the realsense2_camera topic names) without arguments.
#[derive(Debug, Parser)]
#[command(version)]
struct Args {
    /// Config file, layered over the shipped config/camera_ingest.yaml (give only what
    /// differs).
    #[arg(long)]
    config: Option<PathBuf>,
    /// ROS-style parameter overrides, e.g. `-p policy_image.width_px:=48`.
    #[arg(short = 'p', long = "param", value_name = "KEY:=VALUE")]
    params: Vec<String>,
    /// Publish the policy images this `tdp train` run was trained on (size and front
    /// region from RUN_DIR/config.yaml), over the config's policy_image: a checkpoint
    /// trained on other images refuses them, or, with another region, sees a different
    /// scene than it learned.
    #[arg(long, value_name = "RUN_DIR")]
    policy_image_from: Option<PathBuf>,
    /// Check the config and exit.
    #[arg(long)]
    check: bool,
}

fn main() -> ExitCode {
    let rosout = tdp_node::logging::init();
    let args = Args::parse();
    let config =
        CameraIngestConfig::layered(args.config.as_deref(), &args.params).and_then(|c| match &args
            .policy_image_from
        {
            Some(run) => c.with_policy_image_of(run),
            None => Ok(c),
        });
    let validated = match config.and_then(CameraIngestConfig::validate) {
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
        camera_ingest::node::run(validated, &rosout, shutdown).await
    })
}
