//! `tdp plan` on the sample bag: against a local scripted Chat Completions server, then
//! in replay mode with no server, byte for byte.

use std::path::{Path, PathBuf};
use std::process::Command;

use vlm_planner::scripted::{planner_script, ScriptedServer};

fn sample_bag() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../bags/tdp_sample.mcap")
}

fn plan(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_tdp"))
        .arg("plan")
        .args(args)
        .env_remove("OPENAI_API_KEY")
        .output()
        .unwrap()
}

fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_file())
        .map(|p| {
            (
                p.file_name().unwrap().to_string_lossy().to_string(),
                std::fs::read(&p).unwrap(),
            )
        })
        .collect();
    out.sort();
    out
}

#[test]
fn a_pass_on_the_sample_bag_writes_the_plan_and_replays_byte_for_byte() {
    let dir = tempfile::tempdir().unwrap();
    let (first, second, cache) = (
        dir.path().join("vlm"),
        dir.path().join("replay"),
        dir.path().join("cache"),
    );
    let bag = sample_bag();
    let bag = bag.to_str().unwrap();
    {
        let server = ScriptedServer::start(planner_script).unwrap();
        let out = plan(&[
            "--bag",
            bag,
            "--instruction",
            "put the red block on the target",
            "--base-url",
            &server.base_url(),
            "--cache",
            cache.to_str().unwrap(),
            "--out",
            first.to_str().unwrap(),
            "--json",
        ]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert_eq!(server.received().len(), 3, "decomposition + 2 trajectories");
        let plan: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(plan["plan"]["subtasks"].as_array().unwrap().len(), 2);
        assert_eq!(plan["plan"]["source"], "vlm");
        // The second sub-task starts where the first ended (c3, level 0).
        let t = plan["trajectories"].as_array().unwrap();
        assert_eq!(
            t[0]["voxels"].as_array().unwrap().last().unwrap()["cell"],
            "c3"
        );
        assert_eq!(t[1]["voxels"][0]["cell"], "c3");
        assert_eq!(t[1]["voxels"][0]["level"], 0);
    }
    let names: Vec<String> = files(&first).into_iter().map(|(n, _)| n).collect();
    for expected in [
        "front.png",
        "path_0.png",
        "path_1.png",
        "plan.json",
        "prompt_0.png",
        "prompt_1.png",
        "topdown.png",
        "trajectory_0.json",
        "trajectory_1.json",
    ] {
        assert!(
            names.contains(&expected.to_string()),
            "{expected} in {names:?}"
        );
    }
    let msg: serde_json::Value =
        serde_json::from_slice(&std::fs::read(first.join("trajectory_0.json")).unwrap()).unwrap();
    assert_eq!(msg["dims"], serde_json::json!([6, 6, 6]));
    assert_eq!(msg["voxels"].as_array().unwrap().len(), 216);
    let prompt = image::open(first.join("prompt_0.png")).unwrap();
    assert_eq!((prompt.width(), prompt.height()), (1024, 768));

    // Replay: no server at all (the base URL points nowhere), same files.
    let out = plan(&[
        "--bag",
        bag,
        "--instruction",
        "put the red block on the target",
        "--base-url",
        "http://127.0.0.1:9/v1",
        "--mode",
        "replay",
        "--cache",
        cache.to_str().unwrap(),
        "--out",
        second.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let (a, b) = (files(&first), files(&second));
    assert_eq!(a.len(), b.len());
    for ((na, da), (nb, db)) in a.iter().zip(&b) {
        assert_eq!(na, nb);
        if na == "plan.json" || na.starts_with("trajectory_") {
            // Identical except for the source label.
            let la = String::from_utf8_lossy(da).replace("\"vlm\"", "\"replay\"");
            assert_eq!(la, String::from_utf8_lossy(db), "{na}");
        } else {
            assert!(da == db, "{na} differs");
        }
    }
    // A different instruction was never recorded: replay says so and fails.
    let out = plan(&[
        "--bag",
        bag,
        "--instruction",
        "something else",
        "--mode",
        "replay",
        "--cache",
        cache.to_str().unwrap(),
        "--out",
        dir.path().join("miss").to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("no recorded answer"), "{err}");
}

#[test]
fn oracle_mode_plans_what_the_demonstration_did() {
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("demo.mcap");
    tdp_demo::synthetic::write_demo_bag(&bag, &tdp_demo::synthetic::SyntheticDemo::default())
        .unwrap();
    let out_dir = dir.path().join("oracle");
    let out = plan(&[
        "--bag",
        bag.to_str().unwrap(),
        "--mode",
        "oracle",
        "--out",
        out_dir.to_str().unwrap(),
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let plan: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(plan["plan"]["source"], "oracle");
    // The synthetic demo closes at 1.5 s and opens at 3.2 s: grasp, then place.
    let events: Vec<&str> = plan["subtasks"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["ends_with_gripper"].as_str().unwrap())
        .collect();
    assert_eq!(events, ["close", "open"]);
    let t = plan["trajectories"].as_array().unwrap();
    assert!(t
        .iter()
        .all(|t| t["source"] == "oracle" && !t["voxels"].as_array().unwrap().is_empty()));
    assert!(out_dir.join("path_1.png").exists());
    assert!(
        !out_dir.join("prompt_0.png").exists(),
        "an oracle has no prompt"
    );
}

#[test]
fn image_files_plan_like_a_bag_and_bad_depth_is_refused() {
    use tdp_vision::synthetic::{render, SceneBox};
    let dir = tempfile::tempdir().unwrap();
    let ingest = camera_ingest::config::CameraIngestConfig::embedded()
        .validate()
        .unwrap();
    let k = tdp_vision::Intrinsics::new(300.0, 300.0, 160.0, 120.0, 320, 240).unwrap();
    let block = SceneBox {
        min_in_base: nalgebra::Point3::new(0.45, 0.05, 0.0),
        max_in_base: nalgebra::Point3::new(0.5, 0.1, 0.05),
        color: [220, 30, 30],
    };
    let (rgb, depth) = render(&k, &ingest.base_from_camera, &[block]);
    let (rgb_path, depth_path, info_path) = (
        dir.path().join("rgb.png"),
        dir.path().join("depth.png"),
        dir.path().join("camera_info.yaml"),
    );
    rgb.save(&rgb_path).unwrap();
    let mm = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(320, 240, |u, v| {
        let d = depth.at(u, v);
        image::Luma([if d.is_finite() {
            (d * 1000.0).round() as u16
        } else {
            0
        }])
    });
    mm.save(&depth_path).unwrap();
    std::fs::write(
        &info_path,
        "image_width: 320\nimage_height: 240\ncamera_name: front\ncamera_matrix:\n  rows: 3\n  cols: 3\n  data: [300, 0, 160, 0, 300, 120, 0, 0, 1]\ndistortion_model: plumb_bob\n",
    )
    .unwrap();
    let server = ScriptedServer::start(planner_script).unwrap();
    let out_dir = dir.path().join("out");
    let args = |depth: &Path| {
        vec![
            "--image".to_string(),
            rgb_path.display().to_string(),
            "--depth".into(),
            depth.display().to_string(),
            "--camera-info".into(),
            info_path.display().to_string(),
            "--instruction".into(),
            "put the red block on the target".into(),
            "--base-url".into(),
            server.base_url(),
            "--out".into(),
            out_dir.display().to_string(),
            "--json".into(),
        ]
    };
    let a = args(&depth_path);
    let out = plan(&a.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let plan_json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(plan_json["trajectories"].as_array().unwrap().len(), 2);
    // The 5 cm block is in the top-down view the VLM was shown.
    let topdown = image::open(out_dir.join("topdown.png")).unwrap().to_rgb8();
    assert!(topdown.pixels().any(|p| p.0 == [220, 30, 30]));
    // An 8-bit depth image is not millimetres.
    rgb.save(dir.path().join("depth8.png")).unwrap();
    let a = args(&dir.path().join("depth8.png"));
    let out = plan(&a.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("16-bit greyscale"));
}
