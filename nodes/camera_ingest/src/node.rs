//! The DDS shell around [`Ingest`]: subscriptions in, publications out.

use std::time::Duration;

use futures::StreamExt;
use tdp_msgs::sensor_msgs::msg::{CameraInfo, Image};
use tdp_msgs::tf2_msgs::msg::TFMessage;
use tdp_node::logging::RateLimitedLogs;
use tdp_node::{qos, NodeRuntime, Shutdown};
use tdp_rosbag::QosProfile;

use crate::config::Validated;
use crate::ingest::{Ingest, IngestError, Output, TopDownMessages};
use crate::worker::TopDownWorker;

pub async fn run(
    v: Validated,
    rosout: &tdp_node::logging::RosoutSink,
    shutdown: Shutdown,
) -> anyhow::Result<()> {
    let topics = v.config.topics.clone();
    let mut node = NodeRuntime::start_with_logging(v.config.node.clone(), Some(rosout))?;
    // Camera topics: best effort + volatile matches whatever the driver offers.
    let color = node.subscription::<Image>(&topics.front_color, QosProfile::sensor_data())?;
    let depth = node.subscription::<Image>(&topics.front_depth, QosProfile::sensor_data())?;
    let info =
        node.subscription::<CameraInfo>(&topics.front_camera_info, QosProfile::sensor_data())?;
    let wrist = node.subscription::<Image>(&topics.wrist_color, QosProfile::sensor_data())?;
    // Static transforms are latched; each broadcaster sends one message, so keep many (as
    // tf2 does) rather than the newest one.
    let tf_static = node.subscription::<TFMessage>(
        &topics.tf_static,
        QosProfile {
            depth: 100,
            ..qos::latched()
        },
    )?;
    // Policy images stream like camera images; the top-down view is latched so a planner
    // that starts later still gets the last one.
    let front_pub = node.publisher::<Image>(&topics.front_image, QosProfile::sensor_data())?;
    let wrist_pub = node.publisher::<Image>(&topics.wrist_image, QosProfile::sensor_data())?;
    let topdown_pub = node.publisher::<Image>(&topics.topdown_image, qos::latched())?;
    let height_pub = node.publisher::<Image>(&topics.topdown_height, qos::latched())?;

    let mut ingest = Ingest::new(v);
    // Top-down views come back from their own thread; the camera path never waits on them.
    let (view_tx, mut views) = tokio::sync::mpsc::unbounded_channel();
    let worker = TopDownWorker::spawn(
        |job| job.compute(),
        move |view: Result<TopDownMessages, IngestError>| {
            let _ = view_tx.send(view);
        },
    );
    // Per-frame problems (bad frames, undecodable samples): once per 10 s per cause.
    let mut logs = RateLimitedLogs::new(Duration::from_secs(10));
    let report = |logs: &mut RateLimitedLogs, e: IngestError| {
        logs.log(&e.cause(), &format!("frame dropped: {e}"))
    };
    tracing::info!(
        "camera_ingest: {} + {} -> {}, {}",
        topics.front_color,
        topics.front_depth,
        topics.front_image,
        topics.topdown_image
    );
    // The streams borrow the subscriptions; they end with this block, before the node closes.
    {
        let mut color_stream = std::pin::pin!(color.async_stream());
        let mut depth_stream = std::pin::pin!(depth.async_stream());
        let mut info_stream = std::pin::pin!(info.async_stream());
        let mut wrist_stream = std::pin::pin!(wrist.async_stream());
        let mut tf_stream = std::pin::pin!(tf_static.async_stream());
        loop {
            // Each arm makes its policy image in place (a few ms); DDS keeps only the
            // newest few frames, so a slow moment drops stale frames instead of queueing.
            let outputs: Result<Vec<Output>, IngestError> = tokio::select! {
                _ = shutdown.token.cancelled() => break,
                Some(m) = color_stream.next() => match m {
                    Ok((msg, _)) => tokio::task::block_in_place(|| ingest.on_front_color(&msg)),
                    Err(e) => { logs.log(&topics.front_color, &format!("{}: {e:?}", topics.front_color)); continue }
                },
                Some(m) = depth_stream.next() => match m {
                    Ok((msg, _)) => tokio::task::block_in_place(|| ingest.on_front_depth(&msg)),
                    Err(e) => { logs.log(&topics.front_depth, &format!("{}: {e:?}", topics.front_depth)); continue }
                },
                Some(m) = info_stream.next() => match m {
                    Ok((msg, _)) => ingest.on_camera_info(&msg).map(|_| Vec::new()),
                    Err(e) => { logs.log(&topics.front_camera_info, &format!("{}: {e:?}", topics.front_camera_info)); continue }
                },
                Some(m) = wrist_stream.next() => match m {
                    Ok((msg, _)) => tokio::task::block_in_place(|| ingest.on_wrist_color(&msg)).map(|o| vec![o]),
                    Err(e) => { logs.log(&topics.wrist_color, &format!("{}: {e:?}", topics.wrist_color)); continue }
                },
                Some(m) = tf_stream.next() => match m {
                    Ok((msg, _)) => ingest.on_tf_static(&msg).map(|_| Vec::new()),
                    Err(e) => { logs.log(&topics.tf_static, &format!("{}: {e:?}", topics.tf_static)); continue }
                },
                Some(view) = views.recv() => {
                    match view {
                        Ok(TopDownMessages { image, height }) => {
                            let sent = topdown_pub
                                .publish(image)
                                .map_err(|e| format!("{e:?}"))
                                .and_then(|_| height_pub.publish(height).map_err(|e| format!("{e:?}")));
                            if let Err(e) = sent {
                                tracing::warn!("publish failed: {e}");
                            }
                        }
                        Err(e) => report(&mut logs, e),
                    }
                    continue;
                }
            };
            if let Some(notice) = ingest.take_notice() {
                tracing::info!("{notice}");
            }
            for output in outputs.unwrap_or_else(|e| {
                report(&mut logs, e);
                Vec::new()
            }) {
                let result = match output {
                    Output::FrontImage(m) => front_pub.publish(m).map_err(|e| format!("{e:?}")),
                    Output::WristImage(m) => wrist_pub.publish(m).map_err(|e| format!("{e:?}")),
                    Output::TopDownDue(job) => {
                        worker.submit(job);
                        Ok(())
                    }
                };
                if let Err(e) = result {
                    tracing::warn!("publish failed: {e}");
                }
            }
        }
    }
    drop(worker);
    drop((
        color,
        depth,
        info,
        wrist,
        tf_static,
        front_pub,
        wrist_pub,
        topdown_pub,
        height_pub,
    ));
    node.close().await;
    Ok(())
}
