//! `tdp_policy` as a process on real DDS, fed like on the robot by this test (camera_ingest's
//! images at 30 Hz, joint states at 1 kHz, gripper at 15 Hz), with faults injected: the
//! cameras stop, a joint state turns NaN, the operator disables it while a chunk is being
//! made. Every trajectory that arrives is audited
//! against the safety rules. The checkpoint is an untrained "hold" run of the small test
//! network (its chunks all sit on the ready pose), so what is tested is the node's
//! timing and safety, not a model.

mod common;

use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use common::{bin, KillOnDrop};
use futures::StreamExt;
use tdp_geometry::fr3::READY_POSE_RAD;
use tdp_model::checkpoint::{write_hold_run, RunDir};
use tdp_msgs::sensor_msgs::msg::{Image, JointState};
use tdp_msgs::std_msgs::msg::{Bool, String as RosString};
use tdp_msgs::trajectory_msgs::msg::JointTrajectory;
use tdp_node::system_time_ns;
use tdp_policy::command::audit;
use tdp_policy::synthetic::SyntheticRobot;
use tdp_rosbag::QosProfile;

/// (received wall ns, trajectory)
type Received = Arc<Mutex<Vec<(i64, JointTrajectory)>>>;

#[test]
fn commands_stop_on_stale_or_bad_inputs_and_resume_by_themselves() {
    assert_eq!(
        std::env::var("TDP_NETNS").as_deref(),
        Ok("1"),
        "run inside ../shared/tools/netns-run (test.sh does)"
    );
    let domain: u16 = 64;
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("hold");
    let config = common::repo_root().join("nodes/tdp_model/tests/fixtures/tdp_tiny.yaml");
    let mut hold = READY_POSE_RAD.to_vec();
    hold.push(0.08);
    // Plain DP: no voxel trajectory needed (the TDP path is covered closed-loop).
    let text = std::fs::read_to_string(&config)
        .unwrap()
        .replace("variant: tdp", "variant: dp");
    assert!(text.contains("variant: dp"));
    write_hold_run(&RunDir::new(&run), &text, &hold, 1).unwrap();
    let log = std::fs::File::create(tmp.path().join("tdp_policy.log")).unwrap();
    let _node = KillOnDrop(
        Command::new(bin("tdp_policy"))
            .arg("--checkpoint")
            .arg(&run)
            .args(["-p", "enable.at_start:=true", "-p", "node.rosout:=false"])
            .env("ROS_DOMAIN_ID", domain.to_string())
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .unwrap(),
    );
    let limits = tdp_policy::PolicyNodeConfig::embedded()
        .validate()
        .unwrap()
        .limits;

    let runtime = common::runtime();
    let result = runtime.block_on(async {
        let settings = common::node_settings("policy_fault_test", domain);
        let mut rt = tdp_node::NodeRuntime::start(settings).unwrap();
        let sensor = QosProfile::sensor_data();
        let front = rt.publisher::<Image>("/tdp/front/image", sensor).unwrap();
        let wrist = rt.publisher::<Image>("/tdp/wrist/image", sensor).unwrap();
        let arm = rt.publisher::<JointState>("/franka/joint_states", sensor).unwrap();
        let fingers = rt
            .publisher::<JointState>("/franka_gripper/joint_states", sensor)
            .unwrap();
        let trajectories = rt
            .subscription::<JointTrajectory>(
                "/fr3_arm_controller/joint_trajectory",
                QosProfile::ros_default(),
            )
            .unwrap();
        let status = rt
            .subscription::<RosString>("/tdp/policy/status", tdp_node::qos::latched())
            .unwrap();
        let enable = rt
            .publisher::<Bool>("/tdp/policy/enable", tdp_node::qos::latched())
            .unwrap();

        let cameras_on = Arc::new(AtomicBool::new(true));
        let nan_on = Arc::new(AtomicBool::new(false));
        let received: Received = Arc::new(Mutex::new(Vec::new()));
        let last_status = Arc::new(Mutex::new(String::new()));
        let done = Arc::new(AtomicBool::new(false));

        // The robot and camera_ingest, at their rates.
        let feeder = {
            let (cameras_on, nan_on, done) = (cameras_on.clone(), nan_on.clone(), done.clone());
            tokio::spawn(async move {
                let mut robot = SyntheticRobot::new(32);
                let mut tick = tokio::time::interval(Duration::from_millis(1));
                let mut n = 0u64;
                while !done.load(Ordering::Relaxed) {
                    tick.tick().await;
                    n += 1;
                    let now = system_time_ns();
                    let mut state = robot.arm_state(now);
                    if nan_on.load(Ordering::Relaxed) {
                        state.position[3] = f64::NAN;
                    }
                    let _ = arm.publish(state);
                    if n.is_multiple_of(66) {
                        let _ = fingers.publish(robot.gripper_state(now));
                    }
                    if n.is_multiple_of(33) && cameras_on.load(Ordering::Relaxed) {
                        let _ = wrist.publish(robot.image(now));
                        let _ = front.publish(robot.image(now));
                    }
                }
            })
        };
        let reader = {
            let (received, last_status, done) = (received.clone(), last_status.clone(), done.clone());
            async move {
                let mut t = std::pin::pin!(trajectories.async_stream());
                let mut s = std::pin::pin!(status.async_stream());
                while !done.load(Ordering::Relaxed) {
                    tokio::select! {
                        Some(Ok((m, _))) = t.next() => received.lock().unwrap().push((system_time_ns(), m)),
                        Some(Ok((m, _))) = s.next() => *last_status.lock().unwrap() = m.data,
                        _ = tokio::time::sleep(Duration::from_millis(50)) => {}
                    }
                }
            }
        };
        let script = async {
            let count = || received.lock().unwrap().len();
            let wait_for = |n: usize, secs: u64| async move {
                let until = tokio::time::Instant::now() + Duration::from_secs(secs);
                while count() < n && tokio::time::Instant::now() < until {
                    tokio::time::sleep(Duration::from_millis(20)).await;
                }
                count() >= n
            };
            // 1. Good inputs: chunks flow (the node loads the checkpoint first).
            if !wait_for(3, 90).await {
                return Err(format!("no chunks with good inputs; status {}", last_status.lock().unwrap()));
            }
            // 2. The cameras stop: nothing may arrive later than the watchdog allows.
            cameras_on.store(false, Ordering::Relaxed);
            let stopped = system_time_ns();
            tokio::time::sleep(Duration::from_secs(2)).await;
            let late: Vec<f64> = received
                .lock()
                .unwrap()
                .iter()
                .map(|(t, _)| (t - stopped) as f64 * 1e-6)
                .filter(|ms| *ms > 300.0 + 50.0)
                .collect();
            if !late.is_empty() {
                return Err(format!("trajectories {late:?} ms after the cameras stopped (watchdog 300 ms)"));
            }
            let st = last_status.lock().unwrap().clone();
            if !st.contains("stale_image") {
                return Err(format!("status does not report the stale camera: {st}"));
            }
            // 3. They come back: chunks resume by themselves.
            let before = count();
            cameras_on.store(true, Ordering::Relaxed);
            if !wait_for(before + 2, 10).await {
                return Err("no chunks after the cameras came back".into());
            }
            // 4. Joint 4 reads NaN: no command at all.
            nan_on.store(true, Ordering::Relaxed);
            tokio::time::sleep(Duration::from_millis(400)).await;
            let before = count();
            tokio::time::sleep(Duration::from_secs(2)).await;
            if count() != before {
                return Err(format!("{} trajectories sent while the joint state was NaN", count() - before));
            }
            let st = last_status.lock().unwrap().clone();
            if !st.contains("arm joint state") {
                return Err(format!("status does not report the bad joint state: {st}"));
            }
            // 5. Good again: it recovers.
            nan_on.store(false, Ordering::Relaxed);
            if !wait_for(before + 2, 10).await {
                return Err("no chunks after the joint state was good again".into());
            }
            // 6. Disabled just before, as and just after the next chunk is due (timed
            // from the chunk period, so some land while the chunk is being made):
            // nothing may arrive once the disable has had time to reach the node, and
            // enabled again, chunks resume.
            for offset_ms in [-40i64, -15, -5, 0, 5, 15] {
                let n = count();
                if !wait_for(n + 2, 10).await {
                    return Err("no chunks to time the disable by".into());
                }
                let (last, period) = {
                    let r = received.lock().unwrap();
                    let k = r.len();
                    (r[k - 1].0, r[k - 1].0 - r[k - 2].0)
                };
                let at = last + period + offset_ms * 1_000_000;
                let wait_ns = (at - system_time_ns()).max(0) as u64;
                tokio::time::sleep(Duration::from_nanos(wait_ns)).await;
                let _ = enable.publish(Bool { data: false });
                let disabled = system_time_ns();
                tokio::time::sleep(Duration::from_millis(1500)).await;
                // Delivery on loopback takes a few ms: what was on the wire then may land.
                let after: Vec<f64> = received
                    .lock()
                    .unwrap()
                    .iter()
                    .map(|(t, _)| (t - disabled) as f64 * 1e-6)
                    .filter(|ms| *ms > 25.0)
                    .collect();
                if !after.is_empty() {
                    return Err(format!("disabled {offset_ms} ms from the chunk's time: trajectories {after:?} ms after the disable"));
                }
                let st = last_status.lock().unwrap().clone();
                if !st.contains("\"enabled\":false") {
                    return Err(format!("status does not say disabled: {st}"));
                }
                let _ = enable.publish(Bool { data: true });
                let n = count();
                if !wait_for(n + 1, 10).await {
                    return Err(format!("no chunks after enabling again (offset {offset_ms} ms)"));
                }
            }
            Ok(())
        };
        let (outcome, ()) = tokio::join!(
            async {
                let r = script.await;
                done.store(true, Ordering::Relaxed);
                r
            },
            reader
        );
        let _ = feeder.await;
        let all = received.lock().unwrap().clone();
        rt.close().await;
        outcome.map(|()| all)
    });
    let log = std::fs::read_to_string(tmp.path().join("tdp_policy.log")).unwrap_or_default();
    let all = result.unwrap_or_else(|e| panic!("{e}\n--- tdp_policy log ---\n{log}"));
    // Every command that went out keeps the rules (the arm holds the ready pose here).
    for (t_ns, traj) in &all {
        let bad = audit(traj, *t_ns, Some(&READY_POSE_RAD), &limits, 100_000_000);
        assert!(bad.is_empty(), "{bad:?}");
    }
    assert!(
        log.contains("stale image"),
        "the refusal is logged with its reason:\n{log}"
    );
}
