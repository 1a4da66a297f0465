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
    #[command(flatten)]
    node: tdp_node::NodeArgs,
    /// Publish the policy images this `tdp train` run was trained on (size and front
    /// region from RUN_DIR/config.yaml), over the config's policy_image: a checkpoint
    /// trained on other images refuses them, or, with another region, sees a different
    /// scene than it learned.
    #[arg(long, value_name = "RUN_DIR")]
    policy_image_from: Option<PathBuf>,
}

fn main() -> ExitCode {
    tdp_node::allocator::reuse_frame_buffers();
    let rosout = tdp_node::logging::init();
    let args = Args::parse();
    let config = CameraIngestConfig::layered(args.node.config.as_deref(), &args.node.params)
        .and_then(|c| match &args.policy_image_from {
            Some(run) => c.with_policy_image_of(run),
            None => Ok(c),
        });
    let validated = match config.and_then(CameraIngestConfig::validate) {
        Ok(v) => v,
        Err(e) => return tdp_node::args::config_error(e),
    };
    if args.node.check {
        return tdp_node::args::config_ok("");
    }
    tdp_node::run_node_main(|shutdown| async move {
        camera_ingest::node::run(validated, &rosout, shutdown).await
    })
}
