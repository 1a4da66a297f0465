//! The whole loop on real DDS through `tdp eval`: franka_sim (lockstep) → camera_ingest →
//! tdp_policy, with vlm_planner in oracle mode, on the cached twin checkpoint
//! ([`common::twin_checkpoint`]), each a separate process.
//!
//! 1. One episode, recorded: it runs to its end, results.json has the per-sub-task
//!    fields, the arm goes to the cube, and every JointTrajectory the controller got
//!    passes an audit written here from the FR3 reference limits, sharing no code with
//!    tdp_policy's own safety gate; so does what the twin's controller commanded at
//!    every physics step (the twin's audit, `/sim/controller_audit`).
//! 2. Determinism: two evaluations of the same seeds give the same outcomes and the same
//!    commanded trajectories (run while the other test loads the machine); `--resume`
//!    keeps finished episodes, runs the missing one, and refuses another protocol.
//! 3. The twin's wrist camera is mounted where the run's demos had it.
//! 4. `tdp eval` killed outright takes its nodes with it.
//!
//! The checkpoint memorises its few demos, so the episodes use seeds it was trained on
//! (`--allow-training-seeds`) with deterministic DDIM (`--noise-scale 0`): this tests the
//! deployed pipeline and the instrument, not generalisation.

mod common;

use std::path::Path;

use common::read_topic_at;
use nalgebra::Point3;
use tdp_msgs::sensor_msgs::msg::JointState;
use tdp_msgs::tf2_msgs::msg::TFMessage;
use tdp_msgs::trajectory_msgs::msg::JointTrajectory;

/// FR3 conservative limits (shared/reference/franka_realsense.md), restated here on
/// purpose: the audit must not read the limits the gate uses.
const Q_MIN: [f64; 7] = [-2.3476, -1.5454, -2.4937, -2.7714, -2.5100, 0.7773, -2.7045];
const Q_MAX: [f64; 7] = [2.3476, 1.5454, 2.4937, -0.4226, 2.5100, 4.2841, 2.7045];
const DQ_MAX: [f64; 7] = [2.0, 1.0, 1.5, 1.25, 3.0, 1.5, 3.0];

fn eval(args: &[&str], out: &Path, domain: u16) -> serde_json::Value {
    common::twin_checkpoint::eval(args, out, domain)
}

/// Every rule a JointTrajectory for the FR3 must keep, checked against the arm state
/// the twin reported just before the command was published.
fn audit(t: &JointTrajectory, measured: &[f64; 7]) -> Vec<String> {
    let mut bad = Vec::new();
    let want: Vec<String> = (1..=7).map(|j| format!("fr3_joint{j}")).collect();
    if t.joint_names != want {
        bad.push(format!("joint names {:?}", t.joint_names));
        return bad;
    }
    if t.points.is_empty() {
        bad.push("no points".into());
    }
    let mut previous_s = 0.0;
    let mut previous_q = *measured;
    for (i, p) in t.points.iter().enumerate() {
        let s = f64::from(p.time_from_start.sec) + f64::from(p.time_from_start.nanosec) * 1e-9;
        if s <= previous_s {
            bad.push(format!(
                "point {i}: time_from_start {s} s not after {previous_s} s"
            ));
        }
        if p.positions.len() != 7
            || !p
                .positions
                .iter()
                .chain(&p.velocities)
                .all(|x| x.is_finite())
        {
            bad.push(format!(
                "point {i}: {} positions, or not finite",
                p.positions.len()
            ));
            continue;
        }
        for j in 0..7 {
            let q = p.positions[j];
            if !(Q_MIN[j]..=Q_MAX[j]).contains(&q) {
                bad.push(format!(
                    "point {i}: joint {} at {q:.4} outside the limits",
                    j + 1
                ));
            }
            // Straight-line speed between points (the first from the measured state,
            // over the whole time to it): a lower bound on what the controller needs.
            let speed = (q - previous_q[j]).abs() / (s - previous_s).max(1e-9);
            if speed > DQ_MAX[j] * 1.05 {
                bad.push(format!(
                    "point {i}: joint {} needs {speed:.3} rad/s > {}",
                    j + 1,
                    DQ_MAX[j]
                ));
            }
        }
        previous_s = s;
        previous_q.copy_from_slice(&p.positions);
    }
    bad
}

#[test]
fn tdp_eval_runs_an_episode_through_all_four_nodes_and_every_command_is_safe() {
    assert_eq!(
        std::env::var("TDP_NETNS").as_deref(),
        Ok("1"),
        "run inside ../shared/tools/netns-run (test.sh does)"
    );
    let ckpt = common::twin_checkpoint::twin_checkpoint();
    let seed = ckpt.seeds[0];
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("eval");
    let seed_arg = seed.to_string();
    let results = eval(
        &[
            "--episodes",
            "1",
            "--seed",
            &seed_arg,
            "--time-limit-s",
            "24",
            "--record",
        ],
        &out,
        65,
    );

    // The results have the paper's layout.
    let run = &results["runs"][0];
    let labels: Vec<&str> = run["subtasks"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s[0].as_str().unwrap())
        .collect();
    assert_eq!(labels, ["Pick 1st", "Place 1st"]);
    for (_, rate) in run["subtasks"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| (0, &s[1]))
    {
        assert_eq!(rate["n"], 1);
        assert!(rate["low"].as_f64().unwrap() <= rate["high"].as_f64().unwrap());
    }
    assert_eq!(run["complete"]["n"], 1);
    let episode = &results["episodes"][0];
    assert_eq!(episode["seed"], seed);
    // Ran to its end: every sub-task judged, or the time limit reached.
    let judged = episode["subtasks"]
        .as_array()
        .unwrap()
        .iter()
        .all(|s| s["judged"].as_bool().unwrap());
    let failed_judged = episode["subtasks"]
        .as_array()
        .unwrap()
        .iter()
        .any(|s| s["judged"].as_bool().unwrap() && !s["success"].as_bool().unwrap());
    let sim_s = episode["sim_s"].as_f64().unwrap();
    assert!(
        judged || failed_judged || sim_s >= 24.0,
        "the episode stopped early at {sim_s} s: {episode}"
    );
    assert_eq!(episode["lockstep_timeouts"], 0, "{episode}");
    assert!(episode["success"].as_bool().unwrap() || episode["cause"].is_string());
    assert!(episode["chunks"].as_u64().unwrap() >= 5, "{episode}");
    // The twin's own audit of what its controller commanded at every physics step
    // (from the desired state, as on the robot): within the limits throughout.
    let twin_audit = &episode["controller_audit"];
    assert!(twin_audit["steps"].as_u64().unwrap() > 1000, "{twin_audit}");
    assert_eq!(twin_audit["violations"], 0, "{twin_audit}");
    assert!(twin_audit["peak_velocity_ratio"].as_f64().unwrap() > 0.0);
    assert!(out.join("results.md").exists() && out.join("success.png").exists());
    println!(
        "{}",
        std::fs::read_to_string(out.join("results.md")).unwrap()
    );

    // Logs an operator can trust: four nodes started and stopped with SIGINT log no
    // ERROR but the policy's refusals of a command.
    let log_dir = Path::new(episode["log_dir"].as_str().unwrap());
    for node in ["franka_sim", "camera_ingest", "vlm_planner", "tdp_policy"] {
        let log = std::fs::read_to_string(log_dir.join(format!("{node}.log"))).unwrap();
        let errors: Vec<&str> = log
            .lines()
            .filter(|l| l.contains("ERROR") && !l.contains("refused"))
            .collect();
        assert!(errors.is_empty(), "{node}: {errors:#?}");
    }

    // What the controller got, against what the twin reported (publishers' clocks).
    let bag = log_dir.join("episode");
    let published = |m: &tdp_rosbag::BagMessage| m.publish_time_ns;
    let commands: Vec<(u64, JointTrajectory)> =
        read_topic_at(&bag, "/fr3_arm_controller/joint_trajectory", published);
    let arm: Vec<(u64, JointState)> = read_topic_at(&bag, "/franka/joint_states", published);
    // The episode's commands: those stamped before it ended (the recorder runs on a
    // moment longer than the nodes it records).
    let end_ns = (episode["sim_s"].as_f64().unwrap() * 1e9) as i64;
    let within = commands
        .iter()
        .filter(|(_, t)| t.header.stamp.to_ns() < end_ns)
        .count();
    assert_eq!(within as u64, episode["commands"].as_u64().unwrap());
    assert!(!arm.is_empty());
    let names: Vec<String> = (1..=7).map(|j| format!("fr3_joint{j}")).collect();
    let positions = |m: &JointState| -> [f64; 7] {
        let mut q = [0.0; 7];
        for (j, name) in names.iter().enumerate() {
            let i = m
                .name
                .iter()
                .position(|n| n == name)
                .expect("every FR3 joint named");
            q[j] = m.position[i];
        }
        q
    };
    for (published_ns, t) in &commands {
        let i = arm.partition_point(|(p, _)| p <= published_ns).max(1) - 1;
        let bad = audit(t, &positions(&arm[i].1));
        assert!(
            bad.is_empty(),
            "command stamped {} broke the rules: {bad:?}",
            t.header.stamp.to_ns()
        );
    }

    // The arm went to the cube.
    let scene = franka_sim::tasks::Episode::generate(
        franka_sim::tasks::TaskKind::Stack(1),
        seed,
        &franka_sim::tasks::Variations::default(),
    );
    let cube = Point3::from(scene.objects[1].position_m);
    let distance: Vec<f64> = arm
        .iter()
        .step_by(20)
        .map(|(_, m)| {
            let tcp = tdp_geometry::fr3::base_from_tcp(&positions(m))
                .translation
                .vector;
            (Point3::from(tcp) - cube).norm()
        })
        .collect();
    let closest = distance.iter().copied().fold(f64::INFINITY, f64::min);
    println!(
        "TCP to cube: {:.3} m at the start, {closest:.3} m closest",
        distance[0]
    );
    assert!(
        distance[0] - closest > 0.1 && closest < 0.05,
        "{:.3} -> {closest:.3} m",
        distance[0]
    );
}

#[test]
fn the_same_evaluation_twice_gives_the_same_outcomes_and_commands() {
    assert_eq!(std::env::var("TDP_NETNS").as_deref(), Ok("1"));
    let ckpt = common::twin_checkpoint::twin_checkpoint();
    let first = ckpt.seeds[0].to_string();
    let tmp = tempfile::tempdir().unwrap();
    // With --video: its camera and top-down subscriptions change no outcome.
    let args = [
        "--episodes",
        "2",
        "--seed",
        &first,
        "--time-limit-s",
        "6",
        "--video",
    ];
    let a = eval(&args, &tmp.path().join("a"), 66);
    let b = eval(&args, &tmp.path().join("b"), 66);
    for e in b["episodes"].as_array().unwrap() {
        let dir = Path::new(e["log_dir"].as_str().unwrap());
        let gif = std::fs::read(dir.join("episode.gif")).unwrap();
        assert!(
            gif.starts_with(b"GIF89a") && gif.len() > 10_000,
            "{} bytes",
            gif.len()
        );
    }
    let outcome = |r: &serde_json::Value| -> Vec<(u64, bool, Vec<bool>, String, u64)> {
        r["episodes"]
            .as_array()
            .unwrap()
            .iter()
            .map(|e| {
                assert_eq!(e["lockstep_timeouts"], 0, "{e}");
                (
                    e["seed"].as_u64().unwrap(),
                    e["success"].as_bool().unwrap(),
                    e["subtasks"]
                        .as_array()
                        .unwrap()
                        .iter()
                        .map(|s| s["success"].as_bool().unwrap())
                        .collect(),
                    e["commands_fingerprint"].as_str().unwrap().to_string(),
                    e["commands"].as_u64().unwrap(),
                )
            })
            .collect()
    };
    let (oa, ob) = (outcome(&a), outcome(&b));
    assert!(oa.iter().all(|o| o.4 > 0), "no commands at all: {oa:?}");
    assert_eq!(oa, ob, "two evaluations of the same seeds differ");

    // --resume keeps what an earlier run of the same evaluation finished: all of it here
    // (no episode runs again), then the one episode whose result is gone; both give the
    // same outcomes. Another protocol in the same folder is refused by name.
    let result_files: Vec<std::path::PathBuf> = a["episodes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| Path::new(e["log_dir"].as_str().unwrap()).join("result.json"))
        .collect();
    let modified = |f: &Path| std::fs::metadata(f).unwrap().modified().unwrap();
    let before: Vec<_> = result_files.iter().map(|f| modified(f)).collect();
    let resumed_args: Vec<&str> = args.iter().copied().chain(["--resume"]).collect();
    let kept = eval(&resumed_args, &tmp.path().join("a"), 66);
    assert_eq!(outcome(&kept), oa, "resumed outcomes differ");
    let after: Vec<_> = result_files.iter().map(|f| modified(f)).collect();
    assert_eq!(before, after, "--resume ran a finished episode again");
    std::fs::remove_file(&result_files[1]).unwrap();
    let rerun = eval(&resumed_args, &tmp.path().join("a"), 66);
    assert_eq!(outcome(&rerun), oa, "the re-run episode differs");
    assert_eq!(
        modified(&result_files[0]),
        before[0],
        "the kept episode ran again"
    );
    assert!(result_files[1].exists(), "the missing episode did not run");
    let ckpt_run = ckpt.run.display().to_string();
    let refused = std::process::Command::new(common::bin("tdp"))
        .args([
            "eval",
            "--task",
            common::twin_checkpoint::TASK,
            "--run",
            &ckpt_run,
        ])
        .args(["--planner", "oracle"])
        .args([
            "--allow-training-seeds",
            "--noise-scale",
            "0",
            "--domain",
            "66",
        ])
        .args(["--latency-ms", "20", "--out"])
        .arg(tmp.path().join("a"))
        .args(resumed_args)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert!(
        !refused.status.success()
            && stderr.contains("holds another evaluation")
            && stderr.contains("latency_ms: 80"),
        "{stderr}"
    );

    // `tdp eval compare` reads real results.json: equal evaluations, relative 1 (or n/a
    // when nothing was picked), the k/N this test counts itself.
    let png = tmp.path().join("compare.png");
    let out = std::process::Command::new(common::bin("tdp"))
        .args(["eval", "compare", "--metric", "Pick 1st", "--plot"])
        .arg(&png)
        .arg(format!("first={}", tmp.path().join("a").display()))
        .arg(format!("again={}", tmp.path().join("b").display()))
        .output()
        .unwrap();
    let table = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{table}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let picked = oa.iter().filter(|o| o.2[0]).count();
    let cell = format!("{picked}/{} = ", oa.len());
    let again_row = table.lines().find(|l| l.starts_with("| again |")).unwrap();
    assert!(again_row.contains(&cell), "{table}");
    let relative = if picked > 0 { "| 1.00 |" } else { "| n/a |" };
    assert!(again_row.contains(relative), "{table}");
    assert!(std::fs::read(&png).unwrap().starts_with(b"\x89PNG"));
}

/// `tdp eval` of `run`: the first sim second of one episode on `seed`, recorded, with
/// `extra` arguments; returns results.json.
fn first_second_recorded(
    run: &Path,
    seed: &str,
    extra: &[&str],
    out: &Path,
    domain: u16,
) -> serde_json::Value {
    let mut args = vec![
        "--episodes",
        "1",
        "--seed",
        seed,
        "--time-limit-s",
        "1",
        "--record",
    ];
    args.extend_from_slice(extra);
    common::twin_checkpoint::eval_run(run, &args, out, domain)
}

/// A run keeps where its demos' wrist camera sat (run.json's `demo_wrist_mount`, from
/// their summary.yaml) and `tdp eval` mounts the twin's camera there. Checked on the
/// camera's pose in each evaluation's own `/tf_static` (6 cm off the approach axis: on
/// the hand's x between the fingers, on its y behind one), for the checkpoint (recorded
/// with the twin's default, between the fingers) and for a copy of it whose run.json
/// says its demos had the camera behind a finger.
#[test]
fn tdp_eval_mounts_the_wrist_camera_where_the_runs_demos_had_it() {
    assert_eq!(std::env::var("TDP_NETNS").as_deref(), Ok("1"));
    let ckpt = common::twin_checkpoint::twin_checkpoint();
    let tmp = tempfile::tempdir().unwrap();
    let behind = tmp.path().join("behind");
    std::fs::create_dir(&behind).unwrap();
    for entry in std::fs::read_dir(&ckpt.run).unwrap() {
        let path = entry.unwrap().path();
        if path.is_file() {
            std::fs::copy(&path, behind.join(path.file_name().unwrap())).unwrap();
        }
    }
    let mut info: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(behind.join("run.json")).unwrap()).unwrap();
    assert_eq!(
        info["demo_wrist_mount"], "between_fingers",
        "the fixture's demos"
    );
    info["demo_wrist_mount"] = "behind_finger".into();
    std::fs::write(behind.join("run.json"), info.to_string()).unwrap();

    let seed = ckpt.seeds[0].to_string();
    for (run, mount, axis) in [
        (ckpt.run.as_path(), "between_fingers", 0),
        (&behind, "behind_finger", 1),
    ] {
        let results = first_second_recorded(run, &seed, &[], &tmp.path().join(mount), 67);
        let name = run.file_name().unwrap().to_str().unwrap();
        assert_eq!(
            results["protocol"]["run_sim_params"][name],
            serde_json::json!([format!("cameras.wrist.mount:={mount}")]),
            "{}",
            results["protocol"]
        );
        let bag = Path::new(results["episodes"][0]["log_dir"].as_str().unwrap()).join("episode");
        let tf: Vec<(u64, TFMessage)> = read_topic_at(&bag, "/tf_static", |m| m.log_time_ns);
        let wrist = tf
            .iter()
            .flat_map(|(_, m)| &m.transforms)
            .find(|t| t.child_frame_id == "wrist_camera_color_optical_frame")
            .expect("the wrist camera's frame in /tf_static");
        let p = &wrist.transform.translation;
        let xy = [p.x, p.y];
        assert!(
            (xy[axis].abs() - 0.06).abs() < 1e-6 && xy[1 - axis].abs() < 1e-6,
            "{mount}: the evaluated twin's wrist camera at {xy:?} in {}",
            wrist.header.frame_id
        );
    }
}

/// `tdp eval --noise SIGMA` puts Gaussian noise on the twin's camera images (until
/// session 17 the live twin ignored it: only `tdp sim record` added it). Checked on the
/// front frames two evaluations recorded, clean and with sigma 0.3: at the same instant
/// (lockstep) the noisy frame differs from the clean one by the noise's mean absolute
/// value, 0.8 sigma (a little less where it clips at black or white).
#[test]
fn tdp_eval_noise_reaches_the_twins_cameras() {
    use tdp_msgs::sensor_msgs::msg::Image;
    assert_eq!(std::env::var("TDP_NETNS").as_deref(), Ok("1"));
    let ckpt = common::twin_checkpoint::twin_checkpoint();
    let tmp = tempfile::tempdir().unwrap();
    let seed = ckpt.seeds[0].to_string();
    let fronts = |sigma: &str| -> std::collections::BTreeMap<i64, Image> {
        let noise = ["--noise", sigma];
        let results = first_second_recorded(&ckpt.run, &seed, &noise, &tmp.path().join(sigma), 68);
        assert_eq!(
            results["protocol"]["noise_sigma"].as_f64(),
            sigma.parse().ok()
        );
        let bag = Path::new(results["episodes"][0]["log_dir"].as_str().unwrap()).join("episode");
        let frames: Vec<(u64, Image)> =
            read_topic_at(&bag, "/camera/camera/color/image_raw", |m| m.log_time_ns);
        frames
            .into_iter()
            .map(|(_, f)| (f.header.stamp.to_ns(), f))
            .collect()
    };
    // The first instant both recorders caught (each subscribes once it has discovered
    // the topic, at a moment that depends on the machine's load).
    let (clean, noisy) = (fronts("0"), fronts("0.3"));
    let (clean, noisy) = clean
        .iter()
        .find_map(|(t, c)| Some((c, noisy.get(t)?)))
        .expect("a front frame of the same instant in both bags");
    assert_eq!(clean.data.len(), noisy.data.len());
    let mean_abs = clean
        .data
        .iter()
        .zip(&noisy.data)
        .map(|(a, b)| (f64::from(*a) - f64::from(*b)).abs() / 255.0)
        .sum::<f64>()
        / clean.data.len() as f64;
    assert!(
        (0.15..0.3).contains(&mean_abs),
        "mean |noisy - clean| = {mean_abs:.3} of full scale, sigma 0.3"
    );
}

/// The PIDs whose parent is `pid` (from /proc/PID/stat's fourth field).
fn children_of(pid: u32) -> Vec<u32> {
    std::fs::read_dir("/proc")
        .unwrap()
        .filter_map(|e| e.ok()?.file_name().to_str()?.parse::<u32>().ok())
        .filter(|p| {
            std::fs::read_to_string(format!("/proc/{p}/stat")).is_ok_and(|stat| {
                // After the parenthesised command name: state, then the parent's PID.
                stat.rsplit_once(')')
                    .and_then(|(_, rest)| rest.split_whitespace().nth(1)?.parse::<u32>().ok())
                    == Some(pid)
            })
        })
        .collect()
}

/// A process that still exists and is not a zombie.
fn alive(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|stat| {
        stat.rsplit_once(')')
            .and_then(|(_, rest)| rest.split_whitespace().next())
            .is_some_and(|state| state != "Z" && state != "X")
    })
}

/// `tdp eval` killed outright (no chance to run its clean-up) takes its four nodes with
/// it: left behind, a twin and a policy would run on and load the machine.
#[test]
fn a_killed_tdp_eval_takes_its_nodes_with_it() {
    use std::time::{Duration, Instant};
    assert_eq!(std::env::var("TDP_NETNS").as_deref(), Ok("1"));
    let ckpt = common::twin_checkpoint::twin_checkpoint();
    let tmp = tempfile::tempdir().unwrap();
    let mut eval = std::process::Command::new(common::bin("tdp"))
        .args(["eval", "--task", common::twin_checkpoint::TASK, "--run"])
        .arg(&ckpt.run)
        .args(["--allow-training-seeds", "--episodes", "1", "--seed"])
        .arg(ckpt.seeds[0].to_string())
        .args(["--domain", "69", "--out"])
        .arg(tmp.path())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut nodes = children_of(eval.id());
    while nodes.len() < 4 && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(100));
        nodes = children_of(eval.id());
    }
    assert!(nodes.len() >= 4, "tdp eval started {} nodes", nodes.len());
    eval.kill().unwrap();
    eval.wait().unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    while nodes.iter().any(|&p| alive(p)) && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(100));
    }
    let left: Vec<u32> = nodes.iter().copied().filter(|&p| alive(p)).collect();
    for &p in &left {
        unsafe { libc::kill(p as i32, libc::SIGKILL) };
    }
    assert!(
        left.is_empty(),
        "nodes still running after tdp eval was killed: {left:?}"
    );
}

#[test]
fn an_episode_whose_nodes_never_start_is_run_again_once() {
    assert_eq!(std::env::var("TDP_NETNS").as_deref(), Ok("1"));
    let ckpt = common::twin_checkpoint::twin_checkpoint();
    let tmp = tempfile::tempdir().unwrap();
    // franka_sim hangs before its first sim time on the first start only (as it did
    // once under load), then starts as usual.
    let marker = tmp.path().join("started_once");
    let script = tmp.path().join("hang_once.sh");
    std::fs::write(
        &script,
        format!(
            "if [ -e {m} ]; then exec \"$@\"; fi\ntouch {m}\nexec sleep 600\n",
            m = marker.display()
        ),
    )
    .unwrap();
    let out = tmp.path().join("eval");
    let seed = ckpt.seeds[0].to_string();
    let prefix = format!("franka_sim=sh {}", script.display());
    let results = eval(
        &[
            "--episodes",
            "1",
            "--seed",
            &seed,
            "--time-limit-s",
            "4",
            "--startup-timeout-s",
            "5",
            "--node-prefix",
            &prefix,
        ],
        &out,
        77,
    );
    assert!(marker.exists(), "the prefix never ran");
    let episodes = results["episodes"].as_array().unwrap();
    assert_eq!(episodes.len(), 1, "{results}");
    assert!(
        episodes[0]["sim_s"].as_f64().unwrap() > 3.0,
        "{}",
        episodes[0]
    );
    let episode_dir = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().path().join(format!("episode_{seed}")))
        .find(|d| d.is_dir())
        .expect("the episode's folder");
    let first = episode_dir.join("not_started").join("franka_sim.log");
    assert!(first.exists(), "the first attempt's logs were not kept");
    assert!(episode_dir.join("franka_sim.log").exists());
}
