//! Episodes from synthetic demonstration bags written with `BagWriter`.

use std::path::{Path, PathBuf};

use tdp_demo::synthetic::{write_demo_bag, SyntheticDemo};
use tdp_demo::{
    first_rgbd_frame, load_episode, load_episodes, DemoConfig, DemoError, GripperEvent, LoadOptions,
};
use tdp_geometry::VoxelGrid;

fn setup() -> (DemoConfig, VoxelGrid) {
    let cfg = DemoConfig::default();
    let grid = cfg.validate().expect("default config is valid");
    (cfg, grid)
}

fn write(dir: &Path, name: &str, demo: &SyntheticDemo) -> PathBuf {
    write_demo_bag(&dir.join(name), demo).expect("synthetic bag writes")
}

fn load_err(demo: SyntheticDemo) -> DemoError {
    let (cfg, grid) = setup();
    let dir = tempfile::tempdir().unwrap();
    let bag = write(dir.path(), "episode_0000", &demo);
    load_episode(&bag, &cfg, &grid, LoadOptions::default()).expect_err("must be refused")
}

#[test]
fn a_pick_and_place_is_two_subtasks_with_voxel_paths() {
    let (cfg, grid) = setup();
    let dir = tempfile::tempdir().unwrap();
    let demo = SyntheticDemo::default();
    let bag = write(dir.path(), "episode_0000", &demo);
    let ep = load_episode(&bag, &cfg, &grid, LoadOptions::default()).unwrap();

    // 5 s at 10 Hz; the last grid point (5.0 s) is past the last 30 Hz frame and
    // gripper state (4.99999995 s), so it is not a sample.
    assert_eq!(ep.samples.len(), 50);
    assert!(ep.images.is_none());
    for w in ep.samples.windows(2) {
        let dt = w[1].stamp_ns - w[0].stamp_ns;
        assert!((dt - 100_000_000).abs() <= 1_000, "dt {dt} ns");
    }
    // States are interpolated to the frame stamps: compare with the generator.
    for s in &ep.samples {
        let t_s = (s.stamp_ns as u64 - demo.start_ns) as f64 * 1e-9;
        let q = demo.joints_at(t_s);
        for (j, (got, want)) in s.joints_rad.iter().zip(q).enumerate() {
            assert!((got - want).abs() < 2e-3, "joint {j} at {t_s}");
        }
        assert!((s.gripper_width_m - demo.width_at(t_s)).abs() < 4e-3);
        let tcp = tdp_geometry::fr3::base_from_tcp(&s.joints_rad)
            .translation
            .vector;
        assert!((tcp - s.tcp_in_base.coords).norm() < 1e-12);
    }

    assert_eq!(ep.subtasks.len(), 2, "{:?}", ep.subtasks);
    let (grasp, place) = (&ep.subtasks[0], &ep.subtasks[1]);
    assert_eq!(grasp.ends_with, GripperEvent::Close);
    assert_eq!(place.ends_with, GripperEvent::Open);
    assert_eq!((grasp.start, place.start), (0, grasp.end));
    // Closing starts at 1.5 s and takes 0.4 s: the sub-task ends once it has settled.
    assert!(
        (18..=21).contains(&grasp.end),
        "grasp ends at {}",
        grasp.end
    );
    assert!(
        (35..=38).contains(&place.end),
        "place ends at {}",
        place.end
    );
    assert!(ep.samples[grasp.end - 1].gripper_width_m < 0.045);
    assert!(ep.samples[grasp.end - 5].gripper_width_m > 0.075);

    for st in &ep.subtasks {
        assert_eq!(st.tcp_path_in_base.len(), st.len());
        assert_eq!(st.voxels, grid.voxelise_path(&st.tcp_path_in_base));
        assert!(
            st.voxels.len() >= 2,
            "the arm crosses cells: {:?}",
            st.voxels
        );
        assert!(st.voxels.windows(2).all(|w| w[0] != w[1]));
        assert_eq!(
            st.voxels[0],
            grid.nearest_cell(&st.tcp_path_in_base[0]),
            "starts where the TCP starts"
        );
    }
    // The grasp goes down towards the table, the place lifts.
    let (first, last) = (grasp.voxels[0], *grasp.voxels.last().unwrap());
    assert!(last.k < first.k, "{first:?} -> {last:?}");
    let msg = grid.to_message(&place.voxels).unwrap();
    assert_eq!(msg.waypoints.len(), place.voxels.len());
}

#[test]
fn policy_images_come_from_camera_ingest_at_the_policy_size() {
    let (cfg, grid) = setup();
    let dir = tempfile::tempdir().unwrap();
    let bag = write(dir.path(), "episode_0000", &SyntheticDemo::default());
    let ep = load_episode(&bag, &cfg, &grid, LoadOptions { images: true }).unwrap();
    let images = ep.images.as_ref().unwrap();
    assert_eq!(images.front.len(), ep.samples.len());
    assert_eq!(images.wrist.len(), ep.samples.len());
    assert_eq!(images.front[0].dimensions(), (96, 96));
    assert_eq!(images.wrist[30].dimensions(), (96, 96));
    // The block rides in the gripper, so the views change over the episode.
    assert_ne!(images.front[0], images.front[25]);
    assert_ne!(images.wrist[0], images.wrist[25]);
    // What the node would publish for that frame: decode + resize + centre crop.
    let frame = first_rgbd_frame(&bag, &cfg).unwrap();
    let expected = tdp_vision::resize_center_crop(
        &frame.color,
        96,
        96,
        &mut fast_image_resize::Resizer::new(),
    );
    assert_eq!(images.front[0], expected);
}

#[test]
fn the_first_rgbd_frame_has_the_camera_pose_from_tf_static() {
    let (cfg, _) = setup();
    let dir = tempfile::tempdir().unwrap();
    let bag = write(dir.path(), "ep.mcap", &SyntheticDemo::default());
    let f = first_rgbd_frame(&bag, &cfg).unwrap();
    assert_eq!(f.color.dimensions(), (64, 48));
    assert_eq!((f.depth.width, f.depth.height), (64, 48));
    let pose = f.base_from_camera.expect("tf_static recorded");
    let expected = tdp_demo::synthetic::front_camera_pose();
    assert!((pose.translation.vector - expected.translation.vector).norm() < 1e-9);
    // The table is visible: depth readings of about the camera's distance to it.
    let centre = f.depth.at(32, 24);
    assert!(centre > 0.5 && centre < 2.5, "{centre}");
}

#[test]
fn bad_demonstrations_are_refused_with_the_reason() {
    let e = load_err(SyntheticDemo {
        omit_topic: Some("/wrist_camera/wrist_camera/color/image_raw".into()),
        ..Default::default()
    });
    assert_eq!(e.reason(), "missing_topic", "{e}");
    assert!(e
        .to_string()
        .contains("/wrist_camera/wrist_camera/color/image_raw"));

    let e = load_err(SyntheticDemo {
        duration_s: 0.8,
        close_at_s: Some(0.2),
        open_at_s: None,
        ..Default::default()
    });
    assert_eq!(e.reason(), "too_short", "{e}");
    assert!(e.to_string().contains("8 samples"), "{e}");

    let e = load_err(SyntheticDemo {
        close_at_s: None,
        open_at_s: None,
        ..Default::default()
    });
    assert_eq!(e.reason(), "gripper_never_closes", "{e}");

    let e = load_err(SyntheticDemo {
        arm_joint_names: (1..=7).map(|j| format!("panda_joint{j}")).collect(),
        ..Default::default()
    });
    assert_eq!(e.reason(), "joint_names_mismatch", "{e}");
    assert!(e.to_string().contains("fr3_joint1"), "{e}");

    let e = load_err(SyntheticDemo {
        nan_at_s: Some(2.0),
        ..Default::default()
    });
    assert_eq!(e.reason(), "non_finite_state", "{e}");
    assert!(e.to_string().contains("fr3_joint4"), "{e}");

    let e = load_err(SyntheticDemo {
        camera_rate_hz: 5.0,
        ..Default::default()
    });
    assert_eq!(e.reason(), "frame_gap", "{e}");
}

#[test]
fn a_recording_folder_reports_every_episode() {
    let (cfg, grid) = setup();
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), "episode_0000", &SyntheticDemo::default());
    write(
        dir.path(),
        "episode_0001",
        &SyntheticDemo {
            close_at_s: None,
            open_at_s: None,
            ..Default::default()
        },
    );
    // Ground truth next to the episodes is not an episode.
    write(
        dir.path(),
        "episode_0000.sim.mcap",
        &SyntheticDemo::default(),
    );
    std::fs::write(dir.path().join("summary.yaml"), "episodes: 2\n").unwrap();
    let results = load_episodes(dir.path(), &cfg, &grid, LoadOptions::default()).unwrap();
    assert_eq!(results.len(), 2);
    assert!(results[0].0.ends_with("episode_0000"));
    assert!(results[0].1.is_ok());
    assert_eq!(
        results[1].1.as_ref().unwrap_err().reason(),
        "gripper_never_closes"
    );
}

#[test]
fn the_dataset_section_refuses_unknown_keys_and_bad_values() {
    let cfg = DemoConfig {
        control_rate_hz: 0.0,
        ..DemoConfig::default()
    };
    assert_eq!(cfg.validate().unwrap_err().key, "control_rate_hz");
    let mut cfg = DemoConfig::default();
    cfg.arm_joints.pop();
    assert_eq!(cfg.validate().unwrap_err().key, "arm_joints");
    let err = tdp_node::parse_yaml::<DemoConfig>("bogus_key: 1\n", "test").unwrap_err();
    assert!(err.to_string().contains("bogus_key"), "{err}");
}
