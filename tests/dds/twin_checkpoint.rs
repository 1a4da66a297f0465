//! The closed-loop tests' policy ([`common::twin_checkpoint`]) reproduces its own
//! demonstrations open loop (`tdp eval offline`): joint targets close to the expert's
//! and the gripper closing where the expert's does. No DDS; it builds (or reuses) the
//! cached checkpoint, so a closed-loop failure can be told apart from a recipe that did
//! not learn.

mod common;

use std::process::Command;

use serde_json::Value;

#[test]
fn twin_checkpoint_reproduces_its_demos_open_loop() {
    let ckpt = common::twin_checkpoint::twin_checkpoint();
    // camera_ingest accepts the config that makes it publish the checkpoint's image size.
    let tmp = tempfile::tempdir().unwrap();
    let ingest = ckpt.camera_ingest_config(tmp.path());
    let check = Command::new(common::bin("camera_ingest"))
        .arg("--config")
        .arg(&ingest)
        .arg("--check")
        .output()
        .unwrap();
    assert!(
        check.status.success(),
        "camera_ingest --check {}: {}",
        ingest.display(),
        String::from_utf8_lossy(&check.stderr)
    );
    let (w, h) = ckpt.policy_image_px();
    let text = std::fs::read_to_string(&ingest).unwrap();
    assert!(text.contains(&format!("width_px: {w}\n  height_px: {h}\n")));
    let r = eval_offline(&ckpt.run, &ckpt.demos);
    eprintln!(
        "open loop on {} demos (seeds {:?}): joints |err| mean {:.4} rad, max {:.4} rad; gripper |err| mean {:.4} m",
        r["episodes"].as_array().unwrap().len(),
        ckpt.seeds,
        r["joint_mean_abs_rad"],
        r["joint_max_abs_rad"],
        r["gripper_mean_abs_m"]
    );
    let episodes = r["episodes"].as_array().unwrap();
    assert_eq!(episodes.len(), ckpt.seeds.len());
    let mean = r["joint_mean_abs_rad"].as_f64().unwrap();
    assert!(mean < JOINT_MEAN_MAX_RAD, "joint error mean {mean} rad");
    for e in episodes {
        let name = e["episode"].as_str().unwrap();
        assert_eq!(e["split"], "train", "{name}");
        let mean = e["joint_mean_abs_rad"].as_f64().unwrap();
        assert!(
            mean < JOINT_MEAN_MAX_RAD,
            "{name}: joint error mean {mean} rad"
        );
        let grasps = e["grasps"].as_array().unwrap();
        assert_eq!(grasps.len(), 1, "{name}: stack1 has one pick");
        let g = &grasps[0];
        assert!(g["demo_sample"].is_u64(), "{name}: the demo closes: {g}");
        assert!(
            g["policy_sample"].is_u64(),
            "{name}: the policy never closes the gripper: {g}"
        );
        let agrees = g["policy_agrees_after"].as_f64().unwrap();
        assert!(
            agrees >= GRASP_AGREEMENT_MIN,
            "{name}: once the demo closes, the policy closes in only {agrees} of the chunks: {g}"
        );
        let early = g["policy_early_chunks"].as_u64().unwrap();
        assert!(
            early <= EARLY_CHUNKS_MAX,
            "{name}: {early} chunks close the gripper before the demo does: {g}"
        );
        let width = g["policy_width_m"].as_f64().unwrap();
        assert!(
            width < 0.05,
            "{name}: the policy's gripper only closes to {width} m (cube 0.04 m)"
        );
        // The place ends with an open: the demo's release is found where its width rises.
        let releases = e["releases"].as_array().unwrap();
        assert_eq!(releases.len(), 1, "{name}: stack1 has one place");
        let r = &releases[0];
        assert!(
            r["demo_sample"].as_u64() > g["demo_sample"].as_u64()
                && r["demo_width_m"].as_f64() > r["threshold_m"].as_f64(),
            "{name}: the demo's release is not after its grasp: {r}"
        );
        eprintln!("{name}: release {r}");
        eprintln!(
            "{name}: joints |err| mean {mean:.4} rad; grasp: demo at sample {}, policy first at {} ({} chunks early), agrees on {:.0} % after",
            g["demo_sample"],
            g["policy_sample"],
            g["policy_early_chunks"],
            100.0 * agrees
        );
    }

    // Another scene's path, or the path a cell off: the same observations and noise, so
    // any change in the error is the path reaching the network (`--path`, which measures
    // how much a TDP follows its path).
    for args in [
        &["--path", "swapped"][..],
        &["--path", "shifted", "--path-shift-cells", "2"][..],
    ] {
        let other = eval_offline_with(&ckpt.run, &ckpt.demos, args);
        assert_eq!(other["path"], args[1], "{args:?}");
        assert_eq!(other["chunks"], r["chunks"], "{args:?}");
        let (demonstrated, given) = (
            r["joint_mean_abs_rad"].as_f64().unwrap(),
            other["joint_mean_abs_rad"].as_f64().unwrap(),
        );
        eprintln!(
            "{args:?}: joints |err| mean {given:.4} rad (demonstrated paths {demonstrated:.4})"
        );
        assert_ne!(given, demonstrated, "{args:?}: the path made no difference");
    }

    // Train/val/unseen go by what a recording holds, not by its name: a training demo
    // under another name is still `train` (by name it would be `unseen`).
    let first = episodes[0]["episode"].as_str().unwrap();
    let renamed = tempfile::tempdir().unwrap();
    copy_bag(
        &ckpt.demos.join(first),
        &renamed.path().join("lab_recording_7"),
    );
    let r = eval_offline(&ckpt.run, renamed.path());
    let split: std::collections::BTreeMap<&str, &str> = r["episodes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| (e["episode"].as_str().unwrap(), e["split"].as_str().unwrap()))
        .collect();
    assert_eq!(split, [("lab_recording_7", "train")].into());

    // One episode has no other scene to swap paths with: refused, not its own path.
    let out = Command::new(common::bin("tdp"))
        .args(["eval", "offline", "--path", "swapped", "--run"])
        .arg(&ckpt.run)
        .arg("--data")
        .arg(renamed.path())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success(),
        "swapped on one episode ran: {stderr}"
    );
    assert!(stderr.contains("only one episode"), "{stderr}");
}

/// `tdp eval offline --json` of `run` on the recordings in `data`.
fn eval_offline(run: &std::path::Path, data: &std::path::Path) -> Value {
    eval_offline_with(run, data, &[])
}

/// The same with more arguments.
fn eval_offline_with(run: &std::path::Path, data: &std::path::Path, args: &[&str]) -> Value {
    let out = Command::new(common::bin("tdp"))
        .args(["eval", "offline", "--json", "--run"])
        .arg(run)
        .arg("--data")
        .arg(data)
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "tdp eval offline failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

/// A rosbag2 folder (flat: metadata.yaml + .mcap) copied under another name.
fn copy_bag(from: &std::path::Path, to: &std::path::Path) {
    std::fs::create_dir_all(to).unwrap();
    for f in std::fs::read_dir(from).unwrap() {
        let f = f.unwrap().path();
        std::fs::copy(&f, to.join(f.file_name().unwrap())).unwrap();
    }
}

/// Thresholds with margin under what the recipe reaches (tdp_closed_loop.yaml, 6 demos,
/// 3000 steps: joints 0.035 rad mean; the policy closes on 58-75 % of the chunks from
/// the demo's first closing one on, and on 1-3 of the ~40 before it, i.e. early).
const JOINT_MEAN_MAX_RAD: f64 = 0.07;
const GRASP_AGREEMENT_MIN: f64 = 0.4;
const EARLY_CHUNKS_MAX: u64 = 6;
