//! Real DDS between real processes: `tdp` (RustDDS) against Eclipse Cyclone DDS (the DDS
//! of rmw_cyclonedds_cpp) running as a ROS 2 peer with ROS 2 topic and type names.
//!
//! Must run inside `../shared/tools/netns-run` (the test command does): DDS discovery
//! never leaves the private loopback-only namespace.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use ros2msg::{dynamic, TypeName, Value};
use serde_json::{json, Value as Json};
use tdp_rosbag::{BagWriter, QosProfile, WriterOptions};

mod common;
use common::{python, repo_root, Running};

fn require_netns() {
    assert_eq!(
        std::env::var("TDP_NETNS").as_deref(),
        Ok("1"),
        "DDS tests must run inside ../shared/tools/netns-run (use launch_scripts/test.sh)"
    );
}

/// The `tdp` binary next to this test's own executable (target/<profile>/tdp).
fn tdp_bin() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let bin = exe.parent().and_then(Path::parent).unwrap().join("tdp");
    assert!(
        bin.exists(),
        "{} is missing: run `cargo build --workspace` first",
        bin.display()
    );
    bin
}

/// Each test runs on its own DDS domain, so tests running at once don't hear each other.
fn peer(script: &str, domain: u16) -> Command {
    let mut c = Command::new(python());
    c.arg(repo_root().join("tests/peers").join(script))
        .env("ROS_DOMAIN_ID", domain.to_string());
    c
}

fn tdp(domain: u16) -> Command {
    let mut c = Command::new(tdp_bin());
    c.env("ROS_DOMAIN_ID", domain.to_string());
    c
}

/// The canonical JSON of a value of `type_name`: through our encoder and decoder, so
/// integers given for float fields become floats, missing fields zeros.
fn canonical(type_name: &str, value: &Json) -> Json {
    let t = TypeName::parse(type_name).unwrap();
    let payload = dynamic::encode(tdp_msgs::registry(), &t, &Value::from_json(value)).unwrap();
    dynamic::decode(tdp_msgs::registry(), &t, &payload)
        .unwrap()
        .value
        .to_json(None)
}

fn json_lines(text: &str) -> Vec<Json> {
    text.lines()
        .filter(|l| l.starts_with('{'))
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// The test traffic: per topic, a type, a reliability and the messages (as JSON).
fn traffic() -> Vec<(&'static str, &'static str, bool, Vec<Json>)> {
    let strings: Vec<Json> = (0..4)
        .map(|i| json!({"data": format!("héllo wörld {i}")}))
        .collect();
    let joints: Vec<Json> = (0..4)
        .map(|i| {
            json!({
                "header": {"stamp": {"sec": 100 + i, "nanosec": 5}, "frame_id": "fr3_link0"},
                "name": (1..=7).map(|j| format!("fr3_joint{j}")).collect::<Vec<_>>(),
                "position": (0..7).map(|j| 0.1 * f64::from(j) + f64::from(i)).collect::<Vec<_>>(),
                "velocity": [], "effort": [0.5, -0.5, 0.0, 0.0, 0.0, 0.0, 1e-9]
            })
        })
        .collect();
    let images: Vec<Json> = (0..2)
        .map(|i| {
            let data: Vec<u8> = (0..1280 * 720 * 3).map(|p: u32| (p.wrapping_mul(31) + i * 7) as u8).collect();
            json!({"header": {"stamp": {"sec": i, "nanosec": 0}, "frame_id": "camera_color_optical_frame"},
                   "height": 720, "width": 1280, "encoding": "rgb8", "is_bigendian": 0, "step": 3840, "data": data})
        })
        .collect();
    let voxels: Vec<Json> = (0..3)
        .map(|i| {
            let mut grid = vec![0u8; 216];
            grid[95] = 1;
            grid[94 - i] = 2;
            json!({"header": {"frame_id": "fr3_link0"}, "plan_id": format!("plan-{i}"), "subtask_index": i,
                   "dims": [6, 6, 6], "workspace_min": {"x": 0.25, "y": -0.3, "z": 0.0},
                   "workspace_max": {"x": 0.75, "y": 0.3, "z": 0.5}, "voxels": grid, "waypoints": [95, 94 - i], "source": "oracle"})
        })
        .collect();
    let mut out = Vec::new();
    for (reliable, suffix) in [(true, ""), (false, "_be")] {
        let topic =
            |base: &str| -> &'static str { Box::leak(format!("{base}{suffix}").into_boxed_str()) };
        out.push((
            topic("/chatter"),
            "std_msgs/msg/String",
            reliable,
            strings.clone(),
        ));
        out.push((
            topic("/franka/joint_states"),
            "sensor_msgs/msg/JointState",
            reliable,
            joints.clone(),
        ));
        out.push((
            topic("/camera/camera/color/image_raw"),
            "sensor_msgs/msg/Image",
            reliable,
            images.clone(),
        ));
        out.push((
            topic("/tdp/voxel_trajectory"),
            "tdp_msgs/msg/VoxelTrajectory",
            reliable,
            voxels.clone(),
        ));
    }
    out
}

fn per_topic(lines: &[Json]) -> BTreeMap<String, Vec<Json>> {
    let mut out: BTreeMap<String, Vec<Json>> = BTreeMap::new();
    for l in lines {
        out.entry(l["topic"].as_str().unwrap().to_string())
            .or_default()
            .push(l["value"].clone());
    }
    out
}

fn assert_same_messages(
    what: &str,
    got: &BTreeMap<String, Vec<Json>>,
    expected: &BTreeMap<String, Vec<Json>>,
) {
    assert_eq!(
        got.keys().collect::<Vec<_>>(),
        expected.keys().collect::<Vec<_>>(),
        "{what}: topics"
    );
    for (topic, want) in expected {
        let have = &got[topic];
        assert_eq!(have.len(), want.len(), "{what}: {topic} count");
        for (i, (h, w)) in have.iter().zip(want).enumerate() {
            assert!(h == w, "{what}: {topic} message {i} differs");
        }
    }
}

/// rosbags' reading of a bag, per topic in order.
fn rosbags_read(bag: &Path) -> BTreeMap<String, Vec<Json>> {
    let out = peer("bag_dump.py", 0)
        .args(["--reader", "rosbags"])
        .arg(bag)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    per_topic(&json_lines(&String::from_utf8(out.stdout).unwrap()))
}

fn play_to_cyclone(bag: &Path, topics: &[String], domain: u16) {
    let sub = Running::spawn({
        let mut c = peer("cyclone_peer.py", domain);
        c.arg("sub-bag").arg(bag).args(["--timeout", "60"]);
        c
    });
    sub.wait_for("READY", Duration::from_secs(30));
    let play = Running::spawn({
        let mut c = tdp(domain);
        c.args(["bag", "play"])
            .arg(bag)
            .args(["--wait-for-subscribers", "20", "--delay", "1", "--topics"])
            .args(topics);
        c
    });
    let (ok, _, err) = play.finish(Duration::from_secs(90));
    assert!(ok, "tdp bag play failed: {err}");
    let (ok, out, err) = sub.finish(Duration::from_secs(60));
    assert!(ok, "cyclone subscriber: {err}");
    assert_same_messages(
        &format!("play {}", bag.display()),
        &per_topic(&json_lines(&out)),
        &rosbags_read(bag),
    );
}

fn topics_with_messages(bag: &Path) -> Vec<String> {
    let out = Command::new(tdp_bin())
        .args(["bag", "info", "--json"])
        .arg(bag)
        .output()
        .unwrap();
    let info: Json = serde_json::from_slice(&out.stdout).unwrap();
    info["topics"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|t| t["count"].as_u64().unwrap() > 0)
        .map(|t| t["name"].as_str().unwrap().to_string())
        .collect()
}

#[test]
fn bag_play_reaches_a_cyclone_subscriber_with_values_intact() {
    require_netns();
    // A bag ROS 2 recorded: every topic with messages, every value.
    let humble = repo_root().join("../shared/external-bags/humble_sample_topics.mcap");
    play_to_cyclone(&humble, &topics_with_messages(&humble), 11);

    // Our traffic: String, JointState, 1280x720 rgb8 Image, a tdp_msgs type; reliable and best effort.
    let dir = tempfile::tempdir().unwrap();
    let bag_path = dir.path().join("traffic.mcap");
    let mut bag = BagWriter::create(&bag_path, &WriterOptions::default()).unwrap();
    let mut t_ns = 1_765_000_000_000_000_000u64;
    for (topic, type_name, reliable, messages) in traffic() {
        let t = TypeName::parse(type_name).unwrap();
        let qos = if reliable {
            QosProfile::ros_default()
        } else {
            QosProfile::sensor_data()
        };
        let schema = tdp_msgs::registry().schema_text(&t).unwrap();
        let channel = bag.add_topic(topic, type_name, &schema, &[qos]).unwrap();
        for m in &messages {
            let payload = dynamic::encode(tdp_msgs::registry(), &t, &Value::from_json(m)).unwrap();
            t_ns += 100_000_000; // 10 Hz
            bag.write(channel, t_ns, t_ns, &payload).unwrap();
        }
    }
    bag.finish().unwrap();
    play_to_cyclone(&bag_path, &topics_with_messages(&bag_path), 11);
}

#[test]
fn cyclone_publishers_are_recorded_into_a_bag_rosbags_reads_identically() {
    require_netns();
    let dir = tempfile::tempdir().unwrap();
    let out_bag = dir.path().join("recorded");
    let traffic = traffic();
    let total: usize = traffic.iter().map(|t| t.3.len()).sum();
    let topics: Vec<&str> = traffic.iter().map(|t| t.0).collect();
    let record = Running::spawn({
        let mut c = tdp(12);
        c.args(["bag", "record"])
            .arg(&out_bag)
            .args([
                "--max-messages",
                &total.to_string(),
                "--duration",
                "120",
                "--topics",
            ])
            .args(&topics);
        c
    });
    for (topic, type_name, reliable, messages) in &traffic {
        let values = dir.path().join("values.json");
        std::fs::write(&values, serde_json::to_string(messages).unwrap()).unwrap();
        let out = peer("cyclone_peer.py", 12)
            .args([
                "pub",
                "--topic",
                topic,
                "--type",
                type_name,
                "--qos",
                if *reliable { "reliable" } else { "best_effort" },
                "--rate",
                "20",
                "--values-file",
            ])
            .arg(&values)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "cyclone pub {topic}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let (ok, _, err) = record.finish(Duration::from_secs(60));
    assert!(ok, "tdp bag record: {err}");
    let expected: BTreeMap<String, Vec<Json>> = traffic
        .iter()
        .map(|(topic, type_name, _, messages)| {
            (
                topic.to_string(),
                messages.iter().map(|m| canonical(type_name, m)).collect(),
            )
        })
        .collect();
    assert_same_messages(
        "recorded bag read by rosbags",
        &rosbags_read(&out_bag),
        &expected,
    );

    // The offered QoS of each publisher is in the bag.
    let info = Command::new(tdp_bin())
        .args(["bag", "info", "--json"])
        .arg(&out_bag)
        .output()
        .unwrap();
    let info: Json = serde_json::from_slice(&info.stdout).unwrap();
    for t in info["topics"].as_array().unwrap() {
        let qos = t["qos"][0].as_str().unwrap();
        let want = if t["name"].as_str().unwrap().ends_with("_be") {
            "best_effort"
        } else {
            "reliable"
        };
        assert!(qos.starts_with(want), "{}: {qos}", t["name"]);
    }
}

#[test]
fn topic_echo_prints_what_a_cyclone_publisher_sends() {
    require_netns();
    let echo = Running::spawn({
        let mut c = tdp(13);
        c.args([
            "topic", "echo", "/chatter", "--json", "--count", "3", "--wait", "30",
        ]);
        c
    });
    let values = json!([{"data": "one"}, {"data": "two ✓"}, {"data": "three"}]);
    let out = peer("cyclone_peer.py", 13)
        .args([
            "pub",
            "--topic",
            "/chatter",
            "--type",
            "std_msgs/msg/String",
            "--values",
            &values.to_string(),
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "cyclone pub: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let (ok, stdout, err) = echo.finish(Duration::from_secs(30));
    assert!(ok, "tdp topic echo: {err}");
    let got: Vec<Json> = json_lines(&stdout)
        .into_iter()
        .map(|mut v| {
            v.as_object_mut().unwrap().shift_remove("_log_time_ns");
            v
        })
        .collect();
    assert_eq!(Json::Array(got), values);
}

#[test]
fn reliable_echo_of_a_best_effort_publisher_says_why_nothing_arrives() {
    require_netns();
    let publisher = Running::spawn({
        let mut c = peer("cyclone_peer.py", 14);
        c.args([
            "pub",
            "--topic",
            "/be_only",
            "--type",
            "std_msgs/msg/String",
            "--qos",
            "best_effort",
            "--values",
            "[{\"data\": \"x\"}]",
            "--timeout",
            "15",
        ]);
        c
    });
    let echo = Running::spawn({
        let mut c = tdp(14);
        c.args([
            "topic", "echo", "/be_only", "--qos", "reliable", "--count", "1", "--wait", "20",
        ]);
        c
    });
    let lines = echo.wait_for("best_effort", Duration::from_secs(25));
    assert!(
        lines.iter().any(|l| l.contains("will never receive")),
        "{lines:?}"
    );
    drop(publisher);
}

/// `tdp topic pub /tick` at 20 Hz and `tdp bag record` of it into `bag`, on `domain`.
fn record_ticks(domain: u16, bag: &Path) -> (Running, Running) {
    let mut publisher = tdp(domain);
    publisher.args([
        "topic",
        "pub",
        "/tick",
        "std_msgs/msg/String",
        "{data: tick}",
        "--rate",
        "20",
        "--wait",
        "0",
    ]);
    let mut record = tdp(domain);
    record
        .args(["bag", "record"])
        .arg(bag)
        .args(["--topics", "/tick"]);
    (Running::spawn(publisher), Running::spawn(record))
}

#[test]
fn bag_record_finishes_a_valid_bag_on_ctrl_c() {
    require_netns();
    let dir = tempfile::tempdir().unwrap();
    let out_bag = dir.path().join("interrupted.mcap");
    let (_publisher, record) = record_ticks(15, &out_bag);
    record.wait_for("recording /tick", Duration::from_secs(20));
    std::thread::sleep(Duration::from_millis(1500));
    record.interrupt();
    let (ok, _, err) = record.finish(Duration::from_secs(20));
    assert!(ok, "Ctrl-C ends recording cleanly: {err}");
    let got = rosbags_read(&out_bag);
    let ticks = &got["/tick"];
    assert!(ticks.len() >= 10, "{} messages", ticks.len());
    assert!(ticks.iter().all(|m| m == &json!({"data": "tick"})));
}

#[test]
fn bag_record_killed_keeps_all_but_the_last_second_and_says_so() {
    require_netns();
    let dir = tempfile::tempdir().unwrap();
    let out_bag = dir.path().join("killed.mcap");
    let (_publisher, record) = record_ticks(20, &out_bag);
    record.wait_for("recording /tick", Duration::from_secs(20));
    std::thread::sleep(Duration::from_millis(3500));
    let _ = Command::new("kill")
        .args(["-KILL", &record.child.id().to_string()])
        .status();
    let _ = record.finish(Duration::from_secs(10));
    // No footer, no summary: the reader says so and gives what was flushed (once a
    // second: about 3 s of 20 Hz, at most the last second lost).
    let echo = Command::new(tdp_bin())
        .args(["bag", "echo"])
        .arg(&out_bag)
        .args(["--topic", "/tick", "--json"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&echo.stdout);
    let stderr = String::from_utf8_lossy(&echo.stderr);
    let ticks = stdout.lines().filter(|l| l.contains("tick")).count();
    assert!(ticks >= 30, "{ticks} messages readable; stderr: {stderr}");
    assert!(
        !echo.status.success() && !stderr.trim().is_empty(),
        "a killed recording is reported as cut short: {stderr}"
    );
}

#[test]
fn bag_record_onto_a_full_disk_stops_and_says_so() {
    require_netns();
    let dir = tempfile::tempdir().unwrap();
    let full = dir.path().join("full.mcap");
    std::os::unix::fs::symlink("/dev/full", &full).unwrap();
    let _publisher = Running::spawn({
        let mut c = tdp(16);
        c.args([
            "topic",
            "pub",
            "/tick",
            "std_msgs/msg/String",
            "{data: tick}",
            "--rate",
            "50",
            "--wait",
            "0",
        ]);
        c
    });
    let record = Running::spawn({
        let mut c = tdp(16);
        c.args(["bag", "record"])
            .arg(&full)
            .args(["--topics", "/tick", "--duration", "30"]);
        c
    });
    let (ok, _, err) = record.finish(Duration::from_secs(30));
    assert!(!ok, "a full disk is a failure");
    assert!(
        err.contains("No space left on device") && err.contains("full.mcap"),
        "{err}"
    );
}

#[test]
fn malformed_cdr_from_a_peer_is_reported_and_echo_keeps_running() {
    require_netns();
    let echo = Running::spawn({
        let mut c = tdp(17);
        c.args([
            "topic",
            "echo",
            "/mixed",
            "--type",
            "std_msgs/msg/String",
            "--json",
            "--count",
            "2",
            "--wait",
            "5",
        ]);
        c
    });
    std::thread::sleep(Duration::from_secs(1));
    // A JointState announced as std_msgs/String: its bytes are no valid String.
    let bad = json!([{"header": {"stamp": {"sec": 2000000000}}, "name": ["a"], "position": [1.0]}]);
    let out = peer("cyclone_peer.py", 17)
        .args([
            "pub",
            "--topic",
            "/mixed",
            "--type",
            "sensor_msgs/msg/JointState",
            "--as-type",
            "std_msgs/msg/String",
            "--values",
            &bad.to_string(),
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let good = json!([{"data": "still here"}, {"data": "and again"}]);
    let out = peer("cyclone_peer.py", 17)
        .args([
            "pub",
            "--topic",
            "/mixed",
            "--type",
            "std_msgs/msg/String",
            "--values",
            &good.to_string(),
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let (ok, stdout, err) = echo.finish(Duration::from_secs(30));
    assert!(ok, "{err}");
    assert!(
        err.contains("dropped a malformed std_msgs/msg/String"),
        "{err}"
    );
    let got: Vec<String> = json_lines(&stdout)
        .iter()
        .map(|v| v["data"].as_str().unwrap().to_string())
        .collect();
    assert_eq!(got, ["still here", "and again"]);
}

#[test]
fn topic_list_and_hz_see_a_publisher() {
    require_netns();
    let _publisher = Running::spawn({
        let mut c = tdp(18);
        c.args([
            "topic",
            "pub",
            "/rate_test",
            "std_msgs/msg/String",
            "{data: x}",
            "--rate",
            "20",
            "--wait",
            "0",
        ]);
        c
    });
    let list = tdp(18)
        .args(["topic", "list", "--wait", "3"])
        .output()
        .unwrap();
    let list = String::from_utf8(list.stdout).unwrap();
    assert!(
        list.lines()
            .any(|l| l == "/rate_test [std_msgs/msg/String]"),
        "{list}"
    );
    let hz = Running::spawn({
        let mut c = tdp(18);
        c.args(["topic", "hz", "/rate_test"]);
        c
    });
    std::thread::sleep(Duration::from_secs(5));
    hz.interrupt();
    let (ok, out, err) = hz.finish(Duration::from_secs(10));
    assert!(ok, "{err}");
    let rate: f64 = out
        .lines()
        .rev()
        .find_map(|l| l.strip_prefix("average rate: "))
        .expect("a rate line")
        .parse()
        .unwrap();
    assert!(
        (15.0..25.0).contains(&rate),
        "20 Hz measured as {rate}: {out}"
    );
}

#[test]
fn bag_play_leaves_out_what_commands_the_robot_unless_it_is_named() {
    require_netns();
    // A recording of an enabled session: the latched enable, and some traffic.
    let dir = tempfile::tempdir().unwrap();
    let bag_path = dir.path().join("enabled_session.mcap");
    let mut bag = BagWriter::create(&bag_path, &WriterOptions::default()).unwrap();
    let registry = tdp_msgs::registry();
    let mut t_ns = 1_765_000_000_000_000_000u64;
    for (topic, type_name, qos, value) in [
        (
            "/tdp/policy/enable",
            "std_msgs/msg/Bool",
            tdp_node::qos::latched(),
            json!({"data": true}),
        ),
        (
            "/chatter",
            "std_msgs/msg/String",
            QosProfile::ros_default(),
            json!({"data": "hello"}),
        ),
    ] {
        let t = TypeName::parse(type_name).unwrap();
        let schema = registry.schema_text(&t).unwrap();
        let channel = bag.add_topic(topic, type_name, &schema, &[qos]).unwrap();
        let payload = dynamic::encode(registry, &t, &Value::from_json(&value)).unwrap();
        t_ns += 100_000_000;
        bag.write(channel, t_ns, t_ns, &payload).unwrap();
    }
    bag.finish().unwrap();

    let echo = Running::spawn({
        let mut c = tdp(19);
        c.args([
            "topic",
            "echo",
            "/tdp/policy/enable",
            "--type",
            "std_msgs/msg/Bool",
            "--json",
            "--count",
            "1",
        ]);
        c
    });
    let play = |topics: &[&str]| {
        let mut c = tdp(19);
        c.args(["bag", "play"])
            .arg(&bag_path)
            .args(["--delay", "2"]);
        if !topics.is_empty() {
            c.arg("--topics").args(topics);
        }
        Running::spawn(c).finish(Duration::from_secs(60))
    };
    // Played as a whole: the enable stays out, and the log says why.
    let (ok, _, err) = play(&[]);
    assert!(ok, "{err}");
    assert!(
        err.contains("not playing /tdp/policy/enable"),
        "stderr: {err}"
    );
    std::thread::sleep(Duration::from_secs(2));
    let mut echo = echo;
    assert!(
        echo.child.try_wait().unwrap().is_none(),
        "the enable reached a subscriber"
    );
    // Named: played (the echo is a real subscriber that would see it).
    let (ok, _, err) = play(&["/tdp/policy/enable"]);
    assert!(ok, "{err}");
    let (ok, out, err) = echo.finish(Duration::from_secs(30));
    assert!(ok, "{err}");
    assert!(out.contains("true"), "{out}");
}

/// A Grasp goal through [`tdp_node::NodeRuntime::action_client`] (what tdp_policy uses)
/// to a Cyclone DDS action server that lays requests and replies out as
/// rmw_cyclonedds_cpp does (a header before each payload): with the mapping
/// `RMW_IMPLEMENTATION=rmw_cyclonedds_cpp` selects, the goal arrives with its values and
/// the result comes back; with Fast DDS's mapping (the old hard-coded one) the server
/// cannot read the goal and nothing is answered.
#[test]
fn a_grasp_goal_reaches_an_action_server_speaking_rmw_cyclonedds_request_reply() {
    use ros2_client::ActionTypeName;
    use tdp_msgs::franka_msgs::action::{GraspFeedback, GraspGoal, GraspResult};
    use tdp_msgs::franka_msgs::msg::GraspEpsilon;
    require_netns();

    let mapping =
        tdp_node::config::service_mapping_for_rmw(Some("rmw_cyclonedds_cpp"), None).unwrap();
    for (domain, mapping, answered) in [
        (91, mapping, true),
        (92, ros2_client::ServiceMapping::Enhanced, false),
    ] {
        let server = Running::spawn({
            let mut c = peer("cyclone_peer.py", domain);
            c.args([
                "action-server",
                "--action",
                "/franka_gripper/grasp",
                "--type",
                "franka_msgs/action/Grasp",
                "--result",
                r#"{"success": true, "error": "held"}"#,
                "--seconds",
                "60",
            ]);
            c
        });
        server.wait_for("READY", Duration::from_secs(30));
        let runtime = common::runtime();
        let result = runtime.block_on(async {
            let mut settings = common::node_settings("grasp_client", domain);
            settings.service_mapping = Some(mapping);
            let mut rt = tdp_node::NodeRuntime::start(settings).unwrap();
            let grasp = rt
                .action_client::<GraspGoal, GraspResult, GraspFeedback>(
                    "/franka_gripper/grasp",
                    &ActionTypeName::new("franka_msgs", "Grasp"),
                )
                .unwrap();
            let matched = Duration::from_secs(30);
            tokio::time::timeout(matched, grasp.goal_client().wait_for_service(&rt.node))
                .await
                .expect("the send_goal service is discovered");
            tokio::time::timeout(matched, grasp.result_client().wait_for_service(&rt.node))
                .await
                .expect("the get_result service is discovered");
            // ros2-client's wait returns once the graph shows the service; RustDDS matches
            // its request writer to the server's reader a moment later, and a volatile
            // request written before that is lost.
            tokio::time::sleep(Duration::from_secs(2)).await;
            let goal = GraspGoal {
                width: 0.04,
                epsilon: GraspEpsilon {
                    inner: 0.005,
                    outer: 0.01,
                },
                speed: 0.1,
                force: 20.0,
            };
            let answer = Duration::from_secs(if answered { 20 } else { 5 });
            let result = match tokio::time::timeout(answer, grasp.async_send_goal(goal)).await {
                Err(_) => None,
                Ok(sent) => {
                    let (id, response) = sent.unwrap();
                    assert!(response.accepted);
                    let (_, result) = tokio::time::timeout(answer, grasp.async_request_result(id))
                        .await
                        .expect("a result")
                        .unwrap();
                    Some(result)
                }
            };
            drop(grasp);
            rt.close().await;
            result
        });
        server.interrupt();
        let (_, out, err) = server.finish(Duration::from_secs(20));
        let requests = json_lines(&out);
        if answered {
            let result = result.unwrap_or_else(|| panic!("no answer; server:\n{err}\n{out}"));
            assert!(result.success && result.error == "held", "{result:?}");
            let goal = &requests
                .iter()
                .find(|r| r["service"] == "send_goal")
                .unwrap_or_else(|| panic!("no goal decoded: {out}{err}"))["request"]["goal"];
            assert_eq!(goal["width"], json!(0.04), "{goal}");
            assert_eq!(goal["force"], json!(20.0), "{goal}");
            assert_eq!(goal["epsilon"]["outer"], json!(0.01), "{goal}");
        } else {
            assert!(result.is_none(), "{result:?}");
            assert!(
                !requests
                    .iter()
                    .any(|r| r["service"] == "send_goal"
                        && r["request"]["goal"]["width"] == json!(0.04)),
                "the Cyclone server read a Fast DDS-layout goal correctly?\n{out}"
            );
        }
    }
}

/// A reliable 30 Hz 1280x720 rgb8 publisher (2.76 MB a frame) with a subscriber that
/// keeps up must not hold more than its History depth of acknowledged frames. Unpatched
/// RustDDS 0.15.1 held every frame until a 6 s cache-cleaning timer: 5 s of frames is
/// 414 MB (vendor/rustdds-0.15.1/PATCHES.md). The bound is the kernel's peak RSS of the
/// publisher process, not anything RustDDS reports about itself.
#[test]
fn a_reliable_camera_publisher_keeps_memory_flat() {
    require_netns();
    let domain = 29;
    let peer_args = |role: &str| {
        let mut c = tdp(domain);
        c.args([
            "bench",
            "dds-peer",
            "--role",
            role,
            "--reliability",
            "reliable",
        ])
        .args(["--rate", "30", "--seconds", "5"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null());
        c
    };
    let subscriber = peer_args("sub").spawn().unwrap();
    std::thread::sleep(Duration::from_secs(2));
    #[allow(clippy::zombie_processes)] // reaped by wait4 below, which also gives its rusage
    let publisher = peer_args("pub").spawn().unwrap();
    let mut status = 0;
    // SAFETY: plain FFI; all-zero bytes are a valid `rusage`, and the pointers are valid.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    let pid = publisher.id() as libc::pid_t;
    // SAFETY: waits for our own child.
    assert_eq!(unsafe { libc::wait4(pid, &mut status, 0, &mut usage) }, pid);
    assert!(libc::WIFEXITED(status) && libc::WEXITSTATUS(status) == 0);
    let peak_mb = usage.ru_maxrss as f64 * 1024.0 / 1e6;
    let out = subscriber.wait_with_output().unwrap();
    // Libraries and the runtime are ~120 MB; 10 frames of History are 28 MB.
    assert!(
        peak_mb < 300.0,
        "the publisher's peak RSS was {peak_mb:.0} MB for 150 frames of 2.76 MB"
    );
    let summary = json_lines(&String::from_utf8_lossy(&out.stdout));
    let received = summary.last().and_then(|s| s["received"].as_u64());
    assert_eq!(received, Some(150), "the subscriber's summary: {summary:?}");
}
