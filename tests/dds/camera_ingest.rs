//! camera_ingest between real processes: a bag of RealSense-like topics played in, its
//! outputs recorded, checked by an independent reader. Runs inside netns-run.

use std::process::{Command, Stdio};
use std::time::Duration;

mod common;
use common::{bin, repo_root};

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
    let mut ingest = Command::new(bin("camera_ingest"))
        .env("ROS_DOMAIN_ID", domain)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut record = Command::new(bin("tdp"))
        .env("ROS_DOMAIN_ID", domain)
        .args(["bag", "record"])
        .arg(&out)
        .args([
            "--topics",
            "/tdp/front/image",
            "/tdp/topdown/image",
            "/tdp/topdown/height",
            "--duration",
            "25",
        ])
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_secs(3));
    let play = Command::new(bin("tdp"))
        .env("ROS_DOMAIN_ID", domain)
        .args(["bag", "play"])
        .arg(repo_root().join("bags/tdp_sample.mcap"))
        .args([
            "--topics",
            "/camera/camera/color/image_raw",
            "/camera/camera/aligned_depth_to_color/image_raw",
            "/camera/camera/color/camera_info",
        ])
        .args(["--wait-for-subscribers", "10", "--delay", "2"])
        .output()
        .unwrap();
    assert!(
        play.status.success(),
        "{}",
        String::from_utf8_lossy(&play.stderr)
    );
    std::thread::sleep(Duration::from_secs(3));
    let _ = Command::new("kill")
        .args(["-INT", &record.id().to_string()])
        .status();
    assert!(record.wait().unwrap().success());
    let _ = Command::new("kill")
        .args(["-INT", &ingest.id().to_string()])
        .status();
    let status = ingest.wait().unwrap();
    let mut err = String::new();
    std::io::Read::read_to_string(ingest.stderr.as_mut().unwrap(), &mut err).unwrap();
    assert!(status.success(), "camera_ingest: {err}");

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
