//! Training and deployment end a sub-task at the same moment: the dataset builder splits a
//! recorded demonstration (`tdp_demo::load_episode`), and the planner's live tracker is fed
//! the same gripper widths as messages; both must put the boundaries at the same samples.

use tdp_demo::synthetic::{write_demo_bag, SyntheticDemo};
use tdp_demo::{load_episode, DemoConfig, LoadOptions};
use tdp_msgs::sensor_msgs::msg::JointState;
use tdp_rosbag::BagReader;
use vlm_planner::config::PlannerConfig;
use vlm_planner::sequence::{GripperTracker, TrackedEvent};

fn tracker() -> GripperTracker {
    GripperTracker::new(PlannerConfig::embedded().validate().unwrap().config.gripper)
}

#[test]
fn the_planner_ends_sub_tasks_where_the_dataset_split_the_demonstration() {
    let dataset = DemoConfig::default();
    let planner = PlannerConfig::embedded().validate().unwrap().config.gripper;
    // The shipped configs agree on the keys that decide it.
    assert_eq!(planner.events(), dataset.gripper);
    assert_eq!(planner.sample_rate_hz, dataset.control_rate_hz);

    let dir = tempfile::tempdir().unwrap();
    for (n, demo) in [
        SyntheticDemo::default(),
        SyntheticDemo {
            close_at_s: Some(0.9),
            open_at_s: Some(2.35),
            gripper_rate_hz: 50.0,
            ..SyntheticDemo::default()
        },
    ]
    .into_iter()
    .enumerate()
    {
        let bag = write_demo_bag(&dir.path().join(format!("episode_{n}")), &demo).unwrap();
        let grid = dataset.validate().unwrap();
        let episode = load_episode(&bag, &dataset, &grid, LoadOptions::default()).unwrap();
        let dataset_ends: Vec<_> = episode
            .subtasks
            .iter()
            .map(|st| (st.ends_with, episode.samples[st.end - 1].stamp_ns))
            .collect();
        assert_eq!(dataset_ends.len(), 2, "demo {n}: grasp and place");

        // 1. The dataset's own samples, as messages stamped with the sample times.
        let mut live = tracker();
        let mut events: Vec<TrackedEvent> = episode
            .samples
            .iter()
            .flat_map(|s| live.update(s.gripper_width_m, s.stamp_ns))
            .collect();
        // The last sub-task ends at the recording's end; live, the next sample shows it.
        let last = episode.samples.last().unwrap();
        events.extend(live.update(last.gripper_width_m, last.stamp_ns + 100_000_000));
        let live_ends: Vec<_> = events.iter().map(|e| (e.kind, e.end_ns)).collect();
        for ((kind, t), (live_kind, live_t)) in dataset_ends.iter().zip(&live_ends) {
            assert_eq!(kind, live_kind, "demo {n}");
            // Sample stamps are camera frames, within a nanosecond of the 10 Hz grid.
            assert!((t - live_t).abs() < 1_000, "demo {n}: {t} vs {live_t} ns");
        }
        assert_eq!(
            live_ends.len(),
            dataset_ends.len(),
            "demo {n}: {live_ends:?}"
        );

        // 2. The recorded gripper joint states as the planner receives them (30-50 Hz,
        // its own sample phase): the same boundaries to within one sample.
        let mut live = tracker();
        let reader = BagReader::open(&bag).unwrap();
        let mut raw_ends = vec![];
        for m in reader.messages() {
            let m = m.unwrap();
            if m.topic.name != dataset.topics.gripper_joint_states {
                continue;
            }
            let js: JointState = tdp_msgs::cdr::decode(&m.data).unwrap();
            let width: f64 = js.position.iter().sum();
            raw_ends.extend(live.update(width, js.header.stamp.to_ns()));
        }
        raw_ends.extend(live.update(0.08, last.stamp_ns + 200_000_000));
        let raw: Vec<_> = raw_ends.iter().map(|e| (e.kind, e.end_ns)).collect();
        assert_eq!(raw.len(), dataset_ends.len(), "demo {n}: {raw:?}");
        for ((kind, t), (raw_kind, raw_t)) in dataset_ends.iter().zip(&raw) {
            assert_eq!(kind, raw_kind, "demo {n}");
            assert!(
                (t - raw_t).abs() <= 100_000_000,
                "demo {n}: {t} vs {raw_t} ns"
            );
        }
    }
}
