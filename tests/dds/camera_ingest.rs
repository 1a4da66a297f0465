//! camera_ingest between real processes: a bag of RealSense-like topics played in, its
//! outputs recorded, checked by an independent reader. Runs inside netns-run.

use std::process::Command;

mod common;
use common::{bin, repo_root, Running};

#[test]
fn sample_frames_become_policy_images_and_a_top_down_view() {
    assert_eq!(
        std::env::var("TDP_NETNS").as_deref(),
        Ok("1"),
        "run inside ../shared/tools/netns-run"
    );
    let domain = "31";
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ingest.mcap");
    let mut ingest = Command::new(bin("camera_ingest"));
    ingest.env("ROS_DOMAIN_ID", domain);
    let ingest = Running::spawn(ingest);
    let recorder = common::record(
        domain,
        &out,
        &[
            "/tdp/front/image",
            "/tdp/topdown/image",
            "/tdp/topdown/height",
        ],
        25,
    );
    common::play_through(
        ingest,
        recorder,
        domain,
        &repo_root().join("bags/tdp_sample.mcap"),
        &[
            "--topics",
            "/camera/camera/color/image_raw",
            "/camera/camera/aligned_depth_to_color/image_raw",
            "/camera/camera/color/camera_info",
            "--wait-for-subscribers",
            "10",
            "--delay",
            "2",
        ],
    );

    let info = Command::new(bin("tdp"))
        .args(["bag", "echo"])
        .arg(&out)
        .args(["--topic", "/tdp/front/image", "--json"])
        .output()
        .unwrap();
    let front: Vec<serde_json::Value> = String::from_utf8(info.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    // The sample has 10 colour frames at 10 Hz (best effort on loopback: allow one lost).
    assert!(front.len() >= 9, "{} policy images", front.len());
    for f in &front {
        assert_eq!(
            (
                f["width"].as_u64(),
                f["height"].as_u64(),
                f["encoding"].as_str()
            ),
            (Some(96), Some(96), Some("rgb8"))
        );
    }
    let view = Command::new(bin("tdp"))
        .args(["bag", "echo"])
        .arg(&out)
        .args(["--topic", "/tdp/topdown/height", "--json"])
        .output()
        .unwrap();
    let heights: Vec<serde_json::Value> = String::from_utf8(view.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert!(!heights.is_empty(), "a top-down height map was published");
    assert_eq!(
        (
            heights[0]["width"].as_u64(),
            heights[0]["encoding"].as_str()
        ),
        (Some(300), Some("32FC1"))
    );
}
