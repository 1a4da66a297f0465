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
    let out = Command::new(common::bin("tdp"))
        .args(["eval", "offline", "--stride", "2", "--json", "--run"])
        .arg(&ckpt.run)
        .arg("--data")
        .arg(&ckpt.demos)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "tdp eval offline failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let r: Value = serde_json::from_slice(&out.stdout).unwrap();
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
        assert!(mean < JOINT_MEAN_MAX_RAD, "{name}: joint error mean {mean} rad");
        let grasps = e["grasps"].as_array().unwrap();
        assert_eq!(grasps.len(), 1, "{name}: stack1 has one pick");
        let g = &grasps[0];
        let demo = g["demo_sample"].as_i64().expect("the demo closes");
        let policy = g["policy_sample"]
            .as_i64()
            .unwrap_or_else(|| panic!("{name}: the policy never closes the gripper: {g}"));
        assert!(
            (policy - demo).abs() <= GRASP_TIMING_MAX_SAMPLES,
            "{name}: the policy closes at sample {policy}, the demo at {demo}"
        );
        let width = g["policy_min_width_m"].as_f64().unwrap();
        assert!(
            width < 0.05,
            "{name}: the policy's gripper only closes to {width} m (cube 0.04 m)"
        );
    }
}

/// Thresholds with margin over what the recipe reaches (see the report in
/// tests/fixtures/tdp_closed_loop.yaml).
const JOINT_MEAN_MAX_RAD: f64 = 0.05;
const GRASP_TIMING_MAX_SAMPLES: i64 = 5;
