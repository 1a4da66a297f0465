//! camera_ingest on the twin's recording, between real processes: a short episode is
//! recorded with `tdp sim record`, its camera topics and /tf_static are played through the
//! running node, the node's outputs are recorded, and the top-down view's blocks are
//! checked against the twin's ground truth. The node's configured camera pose is
//! deliberately wrong, so the view is only right if the pose comes from /tf_static.
//! Runs inside netns-run.

use std::collections::HashMap;
use std::path::Path;
use std::process::Command;

use camera_ingest::config::CameraIngestConfig;
use franka_sim::tasks::{Episode, ObjectKind, TaskKind, Variations};
use tdp_msgs::sensor_msgs::msg::Image;
use tdp_msgs::tf2_msgs::msg::TFMessage;

mod common;
use common::{bin, repo_root, Running};

const DOMAIN: &str = "33";
const SEED: u64 = 0;
const COLOR: &str = "/camera/camera/color/image_raw";
const WRIST: &str = "/wrist_camera/wrist_camera/color/image_raw";
/// The policy size this test configures (not the shipped 96x96, to see the config used).
const POLICY: (u32, u32) = (128, 96);

fn read<T: serde::de::DeserializeOwned>(bag: &Path, topic: &str) -> Vec<(u64, T)> {
    common::read_topic(bag, topic)
}

/// Messages per second over the span of their log times.
fn rate_hz(log_ns: &[u64]) -> f64 {
    let span = (log_ns[log_ns.len() - 1] - log_ns[0]) as f64 * 1e-9;
    (log_ns.len() - 1) as f64 / span
}

/// Chromaticity: a colour with its brightness divided out, so shading does not matter.
fn chroma(rgb: [f64; 3]) -> [f64; 3] {
    let sum = rgb.iter().sum::<f64>().max(1e-9);
    rgb.map(|c| c / sum)
}

#[test]
fn a_twin_episode_becomes_policy_images_and_a_top_down_view_matching_ground_truth() {
    assert_eq!(
        std::env::var("TDP_NETNS").as_deref(),
        Ok("1"),
        "run inside ../shared/tools/netns-run"
    );
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec");
    let sim = Command::new(bin("tdp"))
        .args(["sim", "record", "--task", "stack1", "--episodes", "1"])
        .args(["--seed", &SEED.to_string(), "--camera-size", "320x240"])
        .arg("--out")
        .arg(&rec)
        .output()
        .unwrap();
    assert!(
        sim.status.success(),
        "tdp sim record: {}",
        String::from_utf8_lossy(&sim.stderr)
    );
    let episode = rec.join("episode_0000");
    let truth = rec.join("episode_0000.sim.mcap");

    // The shipped config with a camera pose 30 cm off and a non-default policy size.
    let shipped = std::fs::read_to_string(repo_root().join("config/camera_ingest.yaml")).unwrap();
    let config_text = shipped
        .replace(
            "translation_m: [1.3, 0.0, 0.9]",
            "translation_m: [1.3, 0.3, 0.9]",
        )
        .replace(
            "policy_image:\n  width_px: 96\n  height_px: 96",
            &format!(
                "policy_image:\n  width_px: {}\n  height_px: {}",
                POLICY.0, POLICY.1
            ),
        );
    assert_eq!(config_text.matches("0.3, 0.9]").count(), 1);
    assert!(config_text.contains(&format!("width_px: {}", POLICY.0)));
    let config = dir.path().join("camera_ingest.yaml");
    std::fs::write(&config, &config_text).unwrap();

    let out = dir.path().join("ingest.mcap");
    let mut ingest = Command::new(bin("camera_ingest"));
    ingest
        .arg("--config")
        .arg(&config)
        .env("ROS_DOMAIN_ID", DOMAIN);
    let ingest = Running::spawn(ingest);
    let recorder = common::record(
        DOMAIN,
        &out,
        &[
            "/tdp/front/image",
            "/tdp/wrist/image",
            "/tdp/topdown/image",
            "/tdp/topdown/height",
        ],
        60,
    );
    let log = common::play_through(
        ingest,
        recorder,
        DOMAIN,
        &episode,
        &[
            "--topics",
            COLOR,
            "/camera/camera/aligned_depth_to_color/image_raw",
            "/camera/camera/color/camera_info",
            WRIST,
            "/tf_static",
            "--wait-for-subscribers",
            "10",
            "--delay",
            "2",
        ],
    );
    assert!(
        log.contains("front camera pose from /tf_static"),
        "camera_ingest did not take the pose from /tf_static: {log}"
    );
    // A normal start (frames before camera_info, before /tf_static) and a SIGINT stop:
    // nothing an operator should read as data lost.
    let errors: Vec<&str> = log.lines().filter(|l| l.contains("ERROR")).collect();
    assert!(errors.is_empty(), "camera_ingest logged ERROR: {errors:#?}");

    // Policy images: every camera frame (best effort on loopback: a few may be lost), at
    // the configured size, at the camera's rate.
    for (input, output) in [(COLOR, "/tdp/front/image"), (WRIST, "/tdp/wrist/image")] {
        let frames: Vec<(u64, Image)> = read(&episode, input);
        let images: Vec<(u64, Image)> = read(&out, output);
        assert!(
            images.len() as f64 >= 0.9 * frames.len() as f64,
            "{output}: {} images for {} frames",
            images.len(),
            frames.len()
        );
        for (_, img) in &images {
            assert_eq!(
                (img.width, img.height, img.encoding.as_str()),
                (POLICY.0, POLICY.1, "rgb8"),
                "{output}"
            );
            assert_eq!(img.data.len(), (POLICY.0 * POLICY.1 * 3) as usize);
        }
        let camera = rate_hz(&frames.iter().map(|f| f.0).collect::<Vec<_>>());
        let policy = rate_hz(&images.iter().map(|f| f.0).collect::<Vec<_>>());
        assert!(
            (policy - camera).abs() < 0.1 * camera,
            "{output}: {policy:.1} Hz for a {camera:.1} Hz camera"
        );
    }

    // The top-down view: each block's colour centroid, through the grid's pixel mapping,
    // lands where the twin has the block (at the view's stamp).
    let views: Vec<(u64, Image)> = read(&out, "/tdp/topdown/image");
    let heights: Vec<(u64, Image)> = read(&out, "/tdp/topdown/height");
    assert!(!views.is_empty() && heights.len() == views.len());
    let grid = tdp_node::parse_yaml::<CameraIngestConfig>(&config_text, "test config")
        .unwrap()
        .validate()
        .unwrap()
        .grid;
    let scene = Episode::generate(TaskKind::Stack(1), SEED, &Variations::default());
    let objects: Vec<(u64, TFMessage)> = read(&truth, "/sim/objects");
    let view = &views[0].1;
    let (w, h) = (view.width, view.height);
    assert_eq!(
        (view.encoding.as_str(), view.header.frame_id.as_str()),
        ("rgb8", "fr3_link0")
    );
    let extent = grid.max_in_base() - grid.min_in_base();
    let metres_per_px = (extent.x / f64::from(h)).max(extent.y / f64::from(w));
    let tolerance_m = metres_per_px + 0.01;
    // Ground truth at the view's stamp.
    let t = i128::from(view.header.stamp.to_ns());
    let (_, at) = objects
        .iter()
        .min_by_key(|(log_ns, _)| (i128::from(*log_ns) - t).abs())
        .unwrap();
    let truth_xy: HashMap<&str, (f64, f64)> = at
        .transforms
        .iter()
        .map(|tf| {
            let p = &tf.transform.translation;
            (tf.child_frame_id.as_str(), (p.x, p.y))
        })
        .collect();
    for object in &scene.objects {
        let [r, g, b, _] = object.rgba;
        let want = chroma([r, g, b].map(f64::from));
        let (mut su, mut sv, mut n) = (0.0, 0.0, 0usize);
        let mut tops = Vec::new();
        for (i, px) in view.data.chunks_exact(3).enumerate() {
            let c = chroma([px[0], px[1], px[2]].map(f64::from));
            let distance: f64 = c.iter().zip(want).map(|(a, b)| (a - b).abs()).sum();
            if distance < 0.2 {
                su += (i as u32 % w) as f64 + 0.5;
                sv += (i as u32 / w) as f64 + 0.5;
                n += 1;
                let bytes = &heights[0].1.data[i * 4..i * 4 + 4];
                tops.push(f32::from_le_bytes(bytes.try_into().unwrap()));
            }
        }
        assert!(
            n >= 20,
            "{} ({}): only {n} pixels of its colour in the top-down view",
            object.name,
            object.color_name
        );
        let (x, y) = grid.point_of_pixel(su / n as f64, sv / n as f64, w, h);
        let (tx, ty) = truth_xy[object.name.as_str()];
        let error = ((x - tx).powi(2) + (y - ty).powi(2)).sqrt();
        assert!(
            error <= tolerance_m,
            "{} ({}): top-down ({x:.4}, {y:.4}) vs truth ({tx:.4}, {ty:.4}): {error:.4} m > {tolerance_m:.4} m",
            object.name,
            object.color_name
        );
        // The height map agrees: the block's colour is at the block's top.
        let ObjectKind::Cube { half_size_m } = object.kind else {
            panic!("stack1 has only cubes")
        };
        tops.sort_by(f32::total_cmp);
        let top = f64::from(tops[tops.len() / 2]);
        assert!(
            (top - 2.0 * half_size_m).abs() < 0.01,
            "{}: its colour is {top:.3} m above the table (median)",
            object.name
        );
    }
}
