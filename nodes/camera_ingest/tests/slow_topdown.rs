//! The policy images never wait for the top-down view: with a top-down computation made
//! 40x slower than a camera period, a 30 Hz stream of front + depth + wrist frames still
//! gets a policy image for every frame, while the view keeps up with the newest frame
//! (latest only) instead of queueing.

use std::sync::mpsc;
use std::time::{Duration, Instant};

use camera_ingest::config::CameraIngestConfig;
use camera_ingest::ingest::{Ingest, Output};
use camera_ingest::worker::TopDownWorker;
use nalgebra::Point3;
use tdp_msgs::sensor_msgs::msg::CameraInfo;
use tdp_msgs::std_msgs::msg::Header;
use tdp_vision::synthetic::{render, to_messages, SceneBox};
use tdp_vision::Intrinsics;

const FRAMES: u32 = 60;
const PERIOD: Duration = Duration::from_millis(33);
const SLOW: Duration = Duration::from_millis(1300);

#[test]
fn every_policy_image_goes_out_while_a_slow_top_down_view_runs_beside_them() {
    let mut config = CameraIngestConfig::embedded();
    config.topdown.rate_hz = 1e3; // every pair is due: the worst case for the camera path
    let v = config.validate().unwrap();
    let k = Intrinsics::new(300.0, 300.0, 159.5, 119.5, 320, 240).unwrap();
    let block = SceneBox {
        min_in_base: Point3::new(0.47, 0.07, 0.0),
        max_in_base: Point3::new(0.53, 0.13, 0.06),
        color: [200, 30, 30],
    };
    let (rgb, depth) = render(&k, &v.base_from_camera, &[block]);
    let header = Header {
        frame_id: "camera_color_optical_frame".into(),
        ..Default::default()
    };
    let (color_msg, depth_msg) = to_messages(&rgb, &depth, &header);
    let info = CameraInfo {
        width: 320,
        height: 240,
        k: [k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0],
        ..Default::default()
    };
    let mut ingest = Ingest::new(v);
    ingest.on_camera_info(&info).unwrap();

    let (tx, views) = mpsc::channel();
    let worker = TopDownWorker::spawn(
        |job| {
            std::thread::sleep(SLOW);
            (job.stamp.sec, job.compute())
        },
        move |view| tx.send(view).unwrap(),
    );
    let (mut front, mut wrist) = (Vec::new(), Vec::new());
    let start = Instant::now();
    for n in 1..=FRAMES {
        if let Some(wait) = (start + PERIOD * n).checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        let (mut c, mut d, mut w) = (color_msg.clone(), depth_msg.clone(), color_msg.clone());
        for h in [&mut c.header, &mut d.header, &mut w.header] {
            h.stamp.sec = n as i32;
        }
        let outputs = [
            ingest.on_front_color(&c).unwrap(),
            ingest.on_front_depth(&d).unwrap(),
            vec![ingest.on_wrist_color(&w).unwrap()],
        ];
        for out in outputs.into_iter().flatten() {
            match out {
                Output::FrontImage(img) => front.push(img.header.stamp.sec),
                Output::WristImage(img) => wrist.push(img.header.stamp.sec),
                Output::TopDownDue(job) => worker.submit(job),
            }
        }
    }
    let fed_for = start.elapsed();
    worker.wait_idle();
    let views: Vec<(i32, _)> = views.try_iter().collect();

    let all: Vec<i32> = (1..=FRAMES as i32).collect();
    assert_eq!(front, all, "a front policy image for every frame, in order");
    assert_eq!(wrist, all, "a wrist policy image for every frame, in order");
    // The stream was not held up by the 1.3 s views (it would take > 3 s if it were).
    assert!(
        fed_for < PERIOD * FRAMES + SLOW,
        "feeding {FRAMES} frames took {fed_for:?}"
    );
    // Latest only: about one view per SLOW, the newest frame's last, nothing queued.
    assert!(
        (2..=4).contains(&views.len()),
        "{} views for {FRAMES} due pairs",
        views.len()
    );
    assert_eq!(worker.superseded() as usize + views.len(), FRAMES as usize);
    assert_eq!(
        views.last().unwrap().0,
        FRAMES as i32,
        "the newest pair is viewed"
    );
    for (_, view) in &views {
        let view = view.as_ref().unwrap();
        assert_eq!(
            (view.image.width, view.height.encoding.as_str()),
            (300, "32FC1")
        );
    }
}
