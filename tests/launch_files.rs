//! The files a robot user runs: the franka_ros2 controller YAMLs
//! (`config/franka_ros2/fr3_arm_controller_{humble,jazzy}.yaml`) against the parameter
//! names of ros2_controllers' joint_trajectory_controller on each distro and against
//! tdp_policy's chunk settings, and `launch_scripts/launch.sh` (help, argument errors,
//! and its process handling, with stand-in node scripts: nothing here speaks DDS).

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use serde_yaml::Value;

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .canonicalize()
        .unwrap()
}

fn load_yaml(path: &Path) -> Value {
    let text = std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
    serde_yaml::from_str(&text).unwrap_or_else(|e| panic!("{} is not YAML: {e}", path.display()))
}

/// `value[k0][k1]...`, panicking with the path when a key is missing.
fn at<'a>(value: &'a Value, keys: &[&str], file: &str) -> &'a Value {
    let mut v = value;
    for (i, k) in keys.iter().enumerate() {
        v = v
            .get(*k)
            .unwrap_or_else(|| panic!("{file}: no key {}", keys[..=i].join(".")));
    }
    v
}

fn f64_of(v: &Value, what: &str) -> f64 {
    v.as_f64()
        .unwrap_or_else(|| panic!("{what} is not a number: {v:?}"))
}

fn strings(v: &Value, what: &str) -> Vec<String> {
    v.as_sequence()
        .unwrap_or_else(|| panic!("{what} is not a list: {v:?}"))
        .iter()
        .map(|s| {
            s.as_str()
                .unwrap_or_else(|| panic!("{what}: {s:?}"))
                .to_string()
        })
        .collect()
}

fn keys(v: &Value, what: &str) -> BTreeSet<String> {
    v.as_mapping()
        .unwrap_or_else(|| panic!("{what} is not a map: {v:?}"))
        .keys()
        .map(|k| {
            k.as_str()
                .unwrap_or_else(|| panic!("{what}: key {k:?}"))
                .to_string()
        })
        .collect()
}

const FR3_JOINTS: [&str; 7] = [
    "fr3_joint1",
    "fr3_joint2",
    "fr3_joint3",
    "fr3_joint4",
    "fr3_joint5",
    "fr3_joint6",
    "fr3_joint7",
];
/// Franka's gains for fr3_arm_controller (franka_fr3_moveit_config), p and d per joint.
const FRANKA_GAINS: [(f64, f64); 7] = [
    (600.0, 30.0),
    (600.0, 30.0),
    (600.0, 30.0),
    (600.0, 30.0),
    (250.0, 10.0),
    (150.0, 10.0),
    (50.0, 5.0),
];

#[derive(Clone, Copy, Debug, PartialEq)]
enum Distro {
    Humble,
    Jazzy,
}

/// joint_trajectory_controller's parameters, from `src/joint_trajectory_controller_parameters.yaml`
/// on ros2_controllers' `humble` (2.54) and `jazzy` (4.42) branches. Top level, then the
/// per-joint keys under `gains.<joint>` and `constraints.<joint>`, then the other keys
/// of `constraints`. Deprecated ones are left out: a file of ours must not use them.
struct JtcParams {
    top: &'static [&'static str],
    gains: &'static [&'static str],
    constraints_joint: &'static [&'static str],
    constraints: &'static [&'static str],
}

const HUMBLE: JtcParams = JtcParams {
    top: &[
        "joints",
        "command_joints",
        "command_interfaces",
        "state_interfaces",
        "allow_partial_joints_goal",
        "open_loop_control",
        "allow_integration_in_goal_trajectories",
        "state_publish_rate",
        "set_last_command_interface_value_as_state_on_activation",
        "action_monitor_rate",
        "interpolation_method",
        "allow_nonzero_velocity_at_trajectory_end",
        "cmd_timeout",
        "gains",
        "constraints",
    ],
    // normalize_error is deprecated there (angle_wraparound replaces it).
    gains: &[
        "p",
        "i",
        "d",
        "i_clamp",
        "ff_velocity_scale",
        "angle_wraparound",
    ],
    constraints_joint: &["trajectory", "goal"],
    constraints: &["stopped_velocity_tolerance", "goal_time"],
};

const JAZZY: JtcParams = JtcParams {
    // open_loop_control still parses there but is deprecated for
    // interpolate_from_desired_state; state_publish_rate was removed.
    top: &[
        "joints",
        "command_joints",
        "command_interfaces",
        "state_interfaces",
        "speed_scaling",
        "allow_partial_joints_goal",
        "interpolate_from_desired_state",
        "allow_integration_in_goal_trajectories",
        "set_last_command_interface_value_as_state_on_activation",
        "action_monitor_rate",
        "interpolation_method",
        "allow_nonzero_velocity_at_trajectory_end",
        "cmd_timeout",
        "gains",
        "constraints",
    ],
    // i_clamp is deprecated there (i_clamp_max / i_clamp_min); angle_wraparound removed
    // (read from the URDF's continuous joints).
    gains: &[
        "p",
        "i",
        "d",
        "i_clamp_max",
        "i_clamp_min",
        "ff_velocity_scale",
        "u_clamp_max",
        "u_clamp_min",
        "antiwindup_strategy",
        "tracking_time_constant",
        "error_deadband",
    ],
    constraints_joint: &["trajectory", "goal", "max_deceleration_on_cancel"],
    constraints: &[
        "stopped_velocity_tolerance",
        "goal_time",
        "decelerate_on_cancel",
    ],
};

/// Keys of the other distro that must not appear (they do nothing, or are deprecated).
const JAZZY_ONLY_TOP: &[&str] = &["interpolate_from_desired_state", "speed_scaling"];
const HUMBLE_ONLY_TOP: &[&str] = &["open_loop_control", "state_publish_rate"];

impl Distro {
    fn file(self) -> PathBuf {
        let name = match self {
            Distro::Humble => "fr3_arm_controller_humble.yaml",
            Distro::Jazzy => "fr3_arm_controller_jazzy.yaml",
        };
        repo_root().join("config/franka_ros2").join(name)
    }
    fn params(self) -> &'static JtcParams {
        match self {
            Distro::Humble => &HUMBLE,
            Distro::Jazzy => &JAZZY,
        }
    }
    /// The key that makes a new trajectory start from the last desired state.
    fn desired_start_key(self) -> &'static str {
        match self {
            Distro::Humble => "open_loop_control",
            Distro::Jazzy => "interpolate_from_desired_state",
        }
    }
}

struct ControllerFile {
    name: String,
    root: Value,
}

impl ControllerFile {
    fn load(distro: Distro) -> Self {
        let path = distro.file();
        Self {
            name: path.file_name().unwrap().to_string_lossy().into_owned(),
            root: load_yaml(&path),
        }
    }
    fn get(&self, keys: &[&str]) -> &Value {
        at(&self.root, keys, &self.name)
    }
    /// fr3_arm_controller's ros__parameters.
    fn jtc(&self) -> &Value {
        self.get(&["/**", "fr3_arm_controller", "ros__parameters"])
    }
    fn jtc_bool(&self, key: &str) -> bool {
        self.jtc()
            .get(key)
            .and_then(Value::as_bool)
            .unwrap_or_else(|| panic!("{}: fr3_arm_controller.{key} is not a bool", self.name))
    }
}

fn check_controller_file(distro: Distro) {
    let f = ControllerFile::load(distro);
    let name = &f.name;
    let cm = f.get(&["/**", "controller_manager", "ros__parameters"]);
    assert_eq!(
        f64_of(at(cm, &["update_rate"], name), "update_rate"),
        1000.0,
        "{name}: Franka's 1 kHz loop"
    );
    assert_eq!(
        at(cm, &["fr3_arm_controller", "type"], name).as_str(),
        Some("joint_trajectory_controller/JointTrajectoryController"),
        "{name}"
    );
    // franka.launch.py spawns these two; controllers_yaml:= replaces franka's file.
    assert_eq!(
        at(cm, &["joint_state_broadcaster", "type"], name).as_str(),
        Some("joint_state_broadcaster/JointStateBroadcaster")
    );
    assert_eq!(
        at(cm, &["franka_robot_state_broadcaster", "type"], name).as_str(),
        Some("franka_robot_state_broadcaster/FrankaRobotStateBroadcaster")
    );

    let jtc = f.jtc();
    assert_eq!(
        strings(at(jtc, &["joints"], name), "joints"),
        FR3_JOINTS,
        "{name}"
    );
    assert_eq!(
        strings(at(jtc, &["command_interfaces"], name), "command_interfaces"),
        ["effort"],
        "{name}: Franka's recommended interface"
    );
    assert_eq!(
        strings(at(jtc, &["state_interfaces"], name), "state_interfaces"),
        ["position", "velocity"],
        "{name}"
    );
    let gains = at(jtc, &["gains"], name);
    assert_eq!(
        keys(gains, "gains"),
        FR3_JOINTS.iter().map(|s| s.to_string()).collect()
    );
    for (joint, (p, d)) in FR3_JOINTS.iter().zip(FRANKA_GAINS) {
        let g = at(gains, &[joint], name);
        assert_eq!(f64_of(at(g, &["p"], name), "p"), p, "{name}: {joint}.p");
        assert_eq!(f64_of(at(g, &["d"], name), "d"), d, "{name}: {joint}.d");
        if let Some(i) = g.get("i") {
            assert_eq!(f64_of(i, "i"), 0.0, "{name}: {joint}.i (Franka uses none)");
        }
    }
    assert_eq!(
        at(jtc, &["interpolation_method"], name).as_str(),
        Some("splines")
    );
    assert!(!f.jtc_bool("allow_partial_joints_goal"), "{name}");
    // Both files start a new chunk from the same state (desired), so the two distros
    // behave alike.
    assert!(
        f.jtc_bool(distro.desired_start_key()),
        "{name}: {} must be true (continuous hand-over, see the file's comment)",
        distro.desired_start_key()
    );

    let c = at(jtc, &["constraints"], name);
    let goal_time = f64_of(at(c, &["goal_time"], name), "goal_time");
    assert!(goal_time > 0.0, "{name}: goal_time");
    assert!(
        f64_of(
            at(c, &["stopped_velocity_tolerance"], name),
            "stopped_velocity_tolerance"
        ) > 0.0
    );
    for joint in FR3_JOINTS {
        let tol = at(c, &[joint], name);
        let traj = f64_of(at(tol, &["trajectory"], name), "trajectory");
        let goal = f64_of(at(tol, &["goal"], name), "goal");
        assert!(
            traj > 0.0 && traj <= 0.3,
            "{name}: {joint} trajectory tolerance {traj} (0 = unchecked)"
        );
        assert!(
            goal > 0.0 && goal <= traj,
            "{name}: {joint} goal tolerance {goal}"
        );
    }
    // The JTC ignores cmd_timeout unless it exceeds goal_time.
    let cmd_timeout = f64_of(at(jtc, &["cmd_timeout"], name), "cmd_timeout");
    assert!(
        cmd_timeout == 0.0 || cmd_timeout > goal_time,
        "{name}: cmd_timeout"
    );
    assert!(
        f64_of(
            at(jtc, &["action_monitor_rate"], name),
            "action_monitor_rate"
        ) > 0.0
    );
    if distro == Distro::Humble {
        assert!(f64_of(at(jtc, &["state_publish_rate"], name), "state_publish_rate") > 0.0);
    }
}

#[test]
fn humble_controller_file_is_franka_effort_jtc() {
    check_controller_file(Distro::Humble);
}

#[test]
fn jazzy_controller_file_is_franka_effort_jtc() {
    check_controller_file(Distro::Jazzy);
}

/// Every key in fr3_arm_controller's parameters exists (and is not deprecated) on that
/// distro; the other distro's own keys are absent.
#[test]
fn controller_files_use_only_their_distros_parameter_names() {
    for distro in [Distro::Humble, Distro::Jazzy] {
        let f = ControllerFile::load(distro);
        let p = distro.params();
        let name = &f.name;
        let jtc = f.jtc();
        for k in keys(jtc, "fr3_arm_controller") {
            assert!(
                p.top.contains(&k.as_str()),
                "{name}: '{k}' is not a {distro:?} joint_trajectory_controller parameter"
            );
        }
        let foreign = match distro {
            Distro::Humble => JAZZY_ONLY_TOP,
            Distro::Jazzy => HUMBLE_ONLY_TOP,
        };
        for k in foreign {
            assert!(
                jtc.get(*k).is_none(),
                "{name}: '{k}' belongs to the other distro"
            );
        }
        for joint in FR3_JOINTS {
            for k in keys(at(jtc, &["gains", joint], name), "gains") {
                assert!(p.gains.contains(&k.as_str()), "{name}: gains.{joint}.{k}");
            }
        }
        for k in keys(at(jtc, &["constraints"], name), "constraints") {
            if FR3_JOINTS.contains(&k.as_str()) {
                for jk in keys(at(jtc, &["constraints", &k], name), "constraints") {
                    assert!(
                        p.constraints_joint.contains(&jk.as_str()),
                        "{name}: constraints.{k}.{jk}"
                    );
                }
            } else {
                assert!(
                    p.constraints.contains(&k.as_str()),
                    "{name}: constraints.{k}"
                );
            }
        }
        // The controller manager's overrun settings exist on Jazzy's ros2_control only.
        let cm = f.get(&["/**", "controller_manager", "ros__parameters"]);
        if distro == Distro::Humble {
            assert!(
                cm.get("overruns").is_none(),
                "{name}: overruns is Jazzy-only"
            );
        }
    }
}

/// `command.end_velocity` of a tdp_policy config, None when the file or key is absent.
fn end_velocity(path: &Path) -> Option<String> {
    if !path.exists() {
        return None;
    }
    let v = load_yaml(path);
    v.get("command")
        .and_then(|c| c.get("end_velocity"))
        .map(|e| {
            e.as_str()
                .unwrap_or_else(|| panic!("{}: command.end_velocity: {e:?}", path.display()))
                .to_string()
        })
}

/// Jazzy rejects a last point with non-zero velocity unless
/// allow_nonzero_velocity_at_trajectory_end is true: the files must agree with what
/// tdp_policy sends (Humble's file sets the same value, so both distros act alike).
#[test]
fn end_velocity_agrees_with_tdp_policy_config() {
    let config = repo_root().join("config");
    let robot = config.join("tdp_policy.yaml");
    let robot_end = end_velocity(&robot).unwrap_or_else(|| {
        panic!(
            "{} has no command.end_velocity: the check needs it",
            robot.display()
        )
    });
    assert!(
        robot_end == "zero" || robot_end == "continue",
        "command.end_velocity must be zero or continue, not {robot_end}"
    );
    // The twin's config is layered over the robot's: an override there must not differ,
    // or the twin tests chunks the robot's controller treats otherwise.
    if let Some(sim_end) = end_velocity(&config.join("tdp_policy_sim.yaml")) {
        assert_eq!(sim_end, robot_end, "tdp_policy_sim.yaml vs tdp_policy.yaml");
    }
    let allow = robot_end == "continue";
    for distro in [Distro::Humble, Distro::Jazzy] {
        let f = ControllerFile::load(distro);
        assert_eq!(
            f.jtc_bool("allow_nonzero_velocity_at_trajectory_end"),
            allow,
            "{}: command.end_velocity is {robot_end}",
            f.name
        );
    }
}

// --- launch.sh -----------------------------------------------------------------------

fn launch_sh() -> Command {
    // SIGINT back to its default first: a test run started in the background of a
    // non-interactive shell inherits it ignored, and a shell cannot trap a signal that
    // was ignored when it started (so neither launch.sh nor the stand-ins would hear it).
    let mut c = Command::new("env");
    c.args(["--default-signal=INT", "bash"]);
    c.arg(repo_root().join("launch_scripts/launch.sh"));
    c.current_dir(repo_root());
    c
}

fn run(c: &mut Command) -> (i32, String, String) {
    let Output {
        status,
        stdout,
        stderr,
    } = c.output().expect("bash runs");
    (
        status.code().unwrap_or(-1),
        String::from_utf8_lossy(&stdout).into_owned(),
        String::from_utf8_lossy(&stderr).into_owned(),
    )
}

#[test]
fn launch_help_names_every_node_and_option() {
    let (code, out, err) = run(launch_sh().arg("--help"));
    assert_eq!(code, 0, "{err}");
    for word in [
        "camera_ingest",
        "vlm_planner",
        "tdp_policy",
        "franka_sim",
        "franka_ros2",
        "realsense2_camera",
        "align_depth.enable:=true",
        "camera_namespace:=wrist_camera camera_name:=wrist_camera",
        "serial_no:=_<serial>",
        "realsense-ros >= 4.55",
        "fr3_arm_controller",
        "/tdp/policy/enable",
        "Must already be running",
        "--checkpoint",
        "--policy-config",
        "--ingest-config",
        "--planner-config",
        "--no-planner",
        "--sim",
        "--domain-id",
        "--log-dir",
    ] {
        assert!(out.contains(word), "--help does not mention {word}:\n{out}");
    }
}

#[test]
fn launch_refuses_bad_arguments() {
    for (args, expect) in [
        (vec!["--bogus"], "--bogus"),
        (vec!["--domain-id", "233"], "--domain-id"),
        (vec!["--domain-id", "x"], "--domain-id"),
        (vec!["--checkpoint"], "--checkpoint needs a value"),
        (vec!["--task", "stack1"], "--sim"),
        (vec!["--planner-mode", "oracle"], "--sim"),
        (vec!["--planner-mode", "gpt"], "--planner-mode"),
        (
            vec!["--policy-config", "/nonexistent/p.yaml"],
            "/nonexistent/p.yaml",
        ),
        (vec!["--cpus", "tdp_policy"], "NODE=VALUE"),
        (vec!["--cpus", "tdp_policy=0-"], "CPU list"),
        (vec!["--cpus", "tdp_policy=4095"], "online"),
        (vec!["--cpus", "franka_sim=0"], "does not start"),
        (vec!["--nice", "tdp_policy=20"], "-20..19"),
    ] {
        let (code, out, err) = run(launch_sh().args(&args));
        assert_eq!(code, 2, "{args:?}: {out}{err}");
        assert!(
            err.contains(expect),
            "{args:?}: stderr lacks '{expect}':\n{err}"
        );
        assert!(!err.contains("pid"), "{args:?} started something:\n{err}");
    }
}

#[test]
fn launch_names_missing_binaries_with_the_build_command() {
    let empty = tempfile::tempdir().unwrap();
    let (code, _, err) = run(launch_sh()
        .args(["--bin-dir"])
        .arg(empty.path())
        .args(["--checkpoint", "/nonexistent"]));
    assert_eq!(code, 2, "{err}");
    for n in ["camera_ingest", "vlm_planner", "tdp_policy"] {
        assert!(err.contains(&format!("{n}: no executable")), "{n}:\n{err}");
    }
    assert!(
        !err.contains("franka_sim"),
        "franka_sim is only needed with --sim:\n{err}"
    );
    assert!(err.contains("cargo build --release"), "{err}");
}

/// Stand-ins for the four node binaries: `--check` succeeds; otherwise each records its
/// arguments, ROS_DOMAIN_ID, the CPUs it may run on and its niceness (as the kernel
/// reports them), marks itself started, and runs until SIGINT/SIGTERM
/// (recording which) or, for the one named in `dies`, exits 3 after a moment.
struct FakeNodes {
    dir: tempfile::TempDir,
}

const NODES: [&str; 4] = ["camera_ingest", "vlm_planner", "tdp_policy", "franka_sim"];

impl FakeNodes {
    fn new(dies: Option<&str>) -> Self {
        let dir = tempfile::tempdir().unwrap();
        for sub in ["bin", "out", "ckpt"] {
            std::fs::create_dir(dir.path().join(sub)).unwrap();
        }
        for f in ["config.yaml", "normalizer.json", "ema.safetensors"] {
            std::fs::write(dir.path().join("ckpt").join(f), "").unwrap();
        }
        let out = dir.path().join("out");
        for n in NODES {
            let tail = if dies == Some(n) {
                // Dies once the others have their signal traps in place (a loaded
                // machine may start them slower than 0.5 s), so the test sees how
                // launch.sh stops them, not a race with their start.
                // (The nodes every launch starts; at most 20 s, for runs without one: a
                // loaded machine may take seconds to start a shell.)
                let others: Vec<&str> = ["camera_ingest", "vlm_planner", "tdp_policy"]
                    .into_iter()
                    .filter(|o| *o != n)
                    .collect();
                format!(
                    "for o in {}; do i=0; while [ ! -f \"$out/$o.started\" ] && [ $i -lt 400 ]; do sleep 0.05; i=$((i+1)); done; done\n\
                     sleep 0.2\necho \"$name: giving up\" >&2\nexit 3\n",
                    others.join(" ")
                )
            } else {
                "while :; do sleep 0.05; done\n".to_string()
            };
            let script = format!(
                "#!/bin/sh\nname={n}\nout='{out}'\n\
                 for a in \"$@\"; do [ \"$a\" = --check ] && exit 0; done\n\
                 printf '%s\\n' \"$@\" > \"$out/$name.args\"\n\
                 echo \"${{ROS_DOMAIN_ID:-unset}}\" > \"$out/$name.domain\"\n\
                 grep Cpus_allowed_list /proc/$$/status | cut -f2 > \"$out/$name.cpus\"\n\
                 cut -d' ' -f19 /proc/$$/stat > \"$out/$name.nice\"\n\
                 trap 'echo INT > \"$out/$name.signal\"; exit 0' INT\n\
                 trap 'echo TERM > \"$out/$name.signal\"; exit 0' TERM\n\
                 echo \"$name up\"\n\
                 touch \"$out/$name.started\"\n{tail}",
                out = out.display()
            );
            let path = dir.path().join("bin").join(n);
            std::fs::write(&path, script).unwrap();
            use std::os::unix::fs::PermissionsExt;
            std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o755)).unwrap();
        }
        Self { dir }
    }
    fn path(&self, sub: &str) -> PathBuf {
        self.dir.path().join(sub)
    }
    fn out(&self, node: &str, what: &str) -> Option<String> {
        std::fs::read_to_string(self.path("out").join(format!("{node}.{what}")))
            .ok()
            .map(|s| s.trim_end().to_string())
    }
    fn launch(&self, extra: &[&str]) -> Command {
        let mut c = launch_sh();
        c.arg("--bin-dir")
            .arg(self.path("bin"))
            .arg("--checkpoint")
            .arg(self.path("ckpt"))
            .arg("--log-dir")
            .arg(self.path("log"))
            .args(extra);
        c
    }
}

fn wait_exit(child: &mut Child, within: Duration) -> i32 {
    let start = Instant::now();
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            return status.code().unwrap_or(-1);
        }
        if start.elapsed() > within {
            let _ = child.kill();
            panic!("launch.sh did not exit within {within:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn launch_stops_everything_when_a_node_dies() {
    let fakes = FakeNodes::new(Some("tdp_policy"));
    let mut child = fakes
        .launch(&["--domain-id", "7"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let code = wait_exit(&mut child, Duration::from_secs(30));
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(code, 1, "{stdout}{err}");
    assert!(
        err.contains("tdp_policy (pid") && err.contains("exited with status 3"),
        "{err}"
    );
    assert!(
        err.contains("tdp_policy: giving up"),
        "its log's tail is shown:\n{err}"
    );
    for n in ["camera_ingest", "vlm_planner", "tdp_policy"] {
        assert!(
            stdout.contains(n) && stdout.contains("pid"),
            "{n}'s pid:\n{stdout}"
        );
        assert_eq!(fakes.out(n, "domain").as_deref(), Some("7"), "{n}");
        let log = std::fs::read_to_string(fakes.path("log").join(format!("{n}.log"))).unwrap();
        assert!(
            log.starts_with("$ ") && log.contains(&format!("{n} up")),
            "{n}.log: {log}"
        );
    }
    for n in ["camera_ingest", "vlm_planner"] {
        assert_eq!(
            fakes.out(n, "signal").as_deref(),
            Some("INT"),
            "{n} was stopped"
        );
    }
    assert!(
        fakes.out("franka_sim", "started").is_none(),
        "no twin without --sim"
    );
    let args = fakes.out("tdp_policy", "args").unwrap();
    let args: Vec<&str> = args.lines().collect();
    let policy_config = repo_root().join("config/tdp_policy.yaml");
    let ckpt = fakes.path("ckpt");
    assert_eq!(
        args,
        [
            "--config",
            policy_config.to_str().unwrap(),
            "--checkpoint",
            ckpt.to_str().unwrap()
        ]
    );
}

#[test]
fn launch_sim_forwards_sigterm_and_uses_sim_time() {
    let fakes = FakeNodes::new(None);
    let mut child = fakes
        .launch(&[
            "--sim",
            "--task",
            "stack2",
            "--seed",
            "5",
            "--planner-mode",
            "oracle",
            "--domain-id",
            "42",
            "--",
            "-p",
            "safety.watchdog_ms:=200",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let start = Instant::now();
    while !NODES.iter().all(|n| fakes.out(n, "started").is_some()) {
        if let Some(status) = child.try_wait().unwrap() {
            let out = child.wait_with_output().unwrap();
            panic!(
                "launch.sh exited early ({status}): {}{}",
                String::from_utf8_lossy(&out.stdout),
                String::from_utf8_lossy(&out.stderr)
            );
        }
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "nodes did not start"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let status = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let code = wait_exit(&mut child, Duration::from_secs(30));
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(code, 0, "a clean stop:\n{err}");
    for n in NODES {
        assert_eq!(
            fakes.out(n, "signal").as_deref(),
            Some("TERM"),
            "{n}:\n{err}"
        );
        assert_eq!(fakes.out(n, "domain").as_deref(), Some("42"), "{n}");
    }
    let sim_args = fakes.out("franka_sim", "args").unwrap();
    let sim_config = repo_root().join("config/franka_sim.yaml");
    assert_eq!(
        sim_args.lines().collect::<Vec<_>>(),
        [
            "--config",
            sim_config.to_str().unwrap(),
            "--task",
            "stack2",
            "--seed",
            "5"
        ]
    );
    let policy_args = fakes.out("tdp_policy", "args").unwrap();
    let policy_config = repo_root().join("config/tdp_policy_sim.yaml");
    let ckpt = fakes.path("ckpt");
    assert_eq!(
        policy_args.lines().collect::<Vec<_>>(),
        [
            "--config",
            policy_config.to_str().unwrap(),
            "--checkpoint",
            ckpt.to_str().unwrap(),
            "-p",
            "safety.watchdog_ms:=200"
        ]
    );
    // camera_ingest and vlm_planner get copies of their configs that follow /clock,
    // everything else unchanged (the planner's mode as asked).
    for (n, shipped) in [
        ("camera_ingest", "camera_ingest.yaml"),
        ("vlm_planner", "vlm_planner.yaml"),
    ] {
        let args = fakes.out(n, "args").unwrap();
        let args: Vec<&str> = args.lines().collect();
        assert_eq!(args[0], "--config", "{n}: {args:?}");
        let copy = PathBuf::from(args[1]);
        assert!(copy.starts_with(fakes.path("log")), "{n}: {copy:?}");
        let mut derived = load_yaml(&copy);
        let mut original = load_yaml(&repo_root().join("config").join(shipped));
        assert_eq!(
            at(&derived, &["node", "use_sim_time"], n).as_bool(),
            Some(true),
            "{n}"
        );
        assert_eq!(
            at(&derived, &["node", "name"], n),
            at(&original, &["node", "name"], n)
        );
        for v in [&mut derived, &mut original] {
            let m = v.as_mapping_mut().unwrap();
            m.get_mut("node")
                .unwrap()
                .as_mapping_mut()
                .unwrap()
                .remove("use_sim_time");
            if n == "vlm_planner" {
                m.remove("mode");
            }
        }
        assert_eq!(
            derived, original,
            "{n}: only use_sim_time (and mode) differ"
        );
        if n == "vlm_planner" {
            let text = std::fs::read_to_string(&copy).unwrap();
            assert!(text.lines().any(|l| l == "mode: oracle"), "{text}");
        }
    }
}

/// The kernel's view of this process: (allowed CPUs, niceness).
fn own_cpus_and_nice() -> (String, String) {
    let status = std::fs::read_to_string("/proc/self/status").unwrap();
    let cpus = status
        .lines()
        .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))
        .unwrap()
        .trim()
        .to_string();
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap();
    // Fields after the command name, which is in parentheses: state is field 3.
    let after = &stat[stat.rfind(')').unwrap() + 2..];
    let nice = after.split(' ').nth(19 - 3).unwrap().to_string();
    (cpus, nice)
}

#[test]
fn launch_pins_nodes_to_cpus_and_sets_their_niceness() {
    let (own_cpus, own_nice) = own_cpus_and_nice();
    let niceness: i32 = own_nice.parse().unwrap();
    // Above our own niceness, so no privilege is needed.
    let (policy_nice, ingest_nice) = ((niceness + 7).min(19), (niceness + 3).min(19));
    let fakes = FakeNodes::new(None);
    let mut child = fakes
        .launch(&[
            "--cpus",
            "tdp_policy=0",
            &format!("--nice=tdp_policy={policy_nice}"),
            "--nice",
            &format!("camera_ingest={ingest_nice}"),
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let nodes = ["camera_ingest", "vlm_planner", "tdp_policy"];
    let start = Instant::now();
    while !nodes.iter().all(|n| fakes.out(n, "started").is_some()) {
        if let Some(status) = child.try_wait().unwrap() {
            let out = child.wait_with_output().unwrap();
            panic!(
                "launch.sh exited early ({status}): {}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "nodes did not start"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    let code = wait_exit(&mut child, Duration::from_secs(30));
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(code, 0, "{err}");
    assert_eq!(fakes.out("tdp_policy", "cpus").as_deref(), Some("0"));
    assert_eq!(
        fakes.out("tdp_policy", "nice"),
        Some(policy_nice.to_string())
    );
    assert_eq!(
        fakes.out("camera_ingest", "nice"),
        Some(ingest_nice.to_string())
    );
    assert_eq!(fakes.out("camera_ingest", "cpus"), Some(own_cpus.clone()));
    assert_eq!(fakes.out("vlm_planner", "cpus"), Some(own_cpus));
    assert_eq!(fakes.out("vlm_planner", "nice"), Some(own_nice));
    // The node was exec'd: launch.sh's signal reached it, not a taskset/nice wrapper.
    assert_eq!(fakes.out("tdp_policy", "signal").as_deref(), Some("INT"));
}

#[test]
fn launch_warns_when_the_socket_receive_buffer_is_too_small_for_images() {
    let rmem_max: u64 = std::fs::read_to_string("/proc/sys/net/core/rmem_max")
        .unwrap()
        .trim()
        .parse()
        .unwrap();
    let fakes = FakeNodes::new(None);
    let (code, _, err) = run(&mut fakes.launch(&["--dry-run"]));
    assert_eq!(code, 0, "{err}");
    let warned = err.contains("net.core.rmem_max is");
    assert_eq!(warned, rmem_max < 8 << 20, "rmem_max {rmem_max}:\n{err}");
    if warned {
        assert!(
            err.contains("sudo sysctl -w net.core.rmem_max=8388608"),
            "{err}"
        );
    }
}
