//! `tdp bag play` and `tdp bag record`: bags to DDS and back, for any message type.

use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use clap::Args;
use futures::StreamExt;
use ros2msg::{dynamic, TypeName};
use tdp_msgs::rosgraph_msgs::msg::Clock;
use tdp_node::{
    raw::RawPayload, system_time_ns, NodeRuntime, NodeSettings, RawPublisher, Shutdown,
};
use tdp_rosbag::{BagReader, BagWriter, Durability, QosProfile, Reliability, Topic, WriterOptions};
use tokio::sync::mpsc;

use tdp_node::logging::RateLimitedLog;

#[derive(Debug, Args)]
pub struct PlayArgs {
    /// .mcap files or rosbag2 directories; several play as one recording, merged by
    /// time (a twin episode and its BAG.sim.mcap sidecar, say). A topic in two bags
    /// plays from the first.
    #[arg(required = true, value_name = "BAG")]
    bags: Vec<PathBuf>,
    /// Playback speed factor (2 = twice as fast).
    #[arg(long, default_value_t = 1.0)]
    rate: f64,
    /// Start again from the beginning when the bag ends.
    #[arg(long = "loop")]
    repeat: bool,
    /// Play only these topics (default: all but those that command the robot: the
    /// policy's enable, the arm's trajectory and the gripper's actions, which play only
    /// when named here).
    #[arg(long, num_args = 1..)]
    topics: Vec<String>,
    /// Publish /clock (rosgraph_msgs/Clock) with the bag's time at this rate [Hz], for
    /// nodes running with use_sim_time.
    #[arg(long, num_args = 0..=1, default_missing_value = "40")]
    clock: Option<f64>,
    /// Override a topic's recorded QoS: TOPIC=sensor_data|reliable|latched (repeatable).
    #[arg(long = "qos", value_name = "TOPIC=PRESET")]
    qos_overrides: Vec<String>,
    /// Before playing, wait up to this long for every played topic to have a subscriber [s].
    #[arg(long, default_value_t = 0.0)]
    wait_for_subscribers: f64,
    /// Wait this long after creating the publishers before the first message [s].
    #[arg(long, default_value_t = 0.2)]
    delay: f64,
    /// After the last message, wait up to this long for every reliable subscriber to
    /// acknowledge all of it before the publishers go (a lost sample is resent only while
    /// its writer exists) [s]; 0 leaves at once.
    #[arg(long, default_value_t = 5.0, value_name = "SECONDS")]
    wait_for_all_acked: f64,
}

#[derive(Debug, Args)]
pub struct RecordArgs {
    /// Output: a path ending in .mcap writes a bare file, any other a rosbag2 directory.
    output: PathBuf,
    /// Topics to record.
    #[arg(long, num_args = 1.., required_unless_present = "all")]
    topics: Vec<String>,
    /// Record every topic with a publisher (new ones are picked up as they appear).
    #[arg(long, conflicts_with = "topics")]
    all: bool,
    /// Stop after this long [s] (default: until Ctrl-C).
    #[arg(long)]
    duration: Option<f64>,
    /// Stop after this many messages in all.
    #[arg(long)]
    max_messages: Option<u64>,
    /// Write zstd-compressed chunks.
    #[arg(long)]
    compress: bool,
    /// Replace the output if it exists.
    #[arg(long)]
    overwrite: bool,
}

fn start_node(role: &str) -> anyhow::Result<NodeRuntime> {
    let name = format!("tdp_bag_{role}_{}", std::process::id());
    Ok(NodeRuntime::start(NodeSettings {
        rosout: false,
        ..NodeSettings::named(&name)
    })?)
}

fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    Ok(tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?)
}

struct PlayedTopic {
    topic: Arc<Topic>,
    /// The files of the bag it plays from.
    files: Vec<PathBuf>,
    type_name: TypeName,
    writer: RawPublisher,
}

/// Topics that move or arm a robot when a bag is played next to one: played only when
/// named (a recording of an enabled session must not enable the policy again).
pub(crate) fn commands_the_robot(topic: &str) -> bool {
    topic == "/tdp/policy/enable"
        || topic.ends_with("/joint_trajectory")
        || topic.contains("/_action/")
}

pub fn play(a: PlayArgs) -> anyhow::Result<ExitCode> {
    let bags = a
        .bags
        .iter()
        .map(|b| BagReader::open(b).with_context(|| format!("opening {}", b.display())))
        .collect::<anyhow::Result<Vec<_>>>()?;
    if !(a.rate > 0.0 && a.rate.is_finite()) {
        bail!("--rate must be a positive number, got {}", a.rate);
    }
    let mut overrides = BTreeMap::new();
    for o in &a.qos_overrides {
        let (topic, preset) = o
            .split_once('=')
            .with_context(|| format!("--qos {o}: expected TOPIC=PRESET"))?;
        let qos = tdp_node::qos::preset(preset)
            .with_context(|| format!("--qos {o}: unknown preset '{preset}'"))?;
        overrides.insert(topic.to_string(), qos);
    }
    runtime()?.block_on(async move {
        let shutdown = Shutdown::install();
        let mut node = start_node("play")?;
        let mut played: BTreeMap<String, PlayedTopic> = BTreeMap::new();
        let mut topics = Vec::new();
        for bag in &bags {
            topics.extend(bag.topics()?.into_iter().map(|t| (t, &bag.files)));
        }
        for (topic, files) in topics {
            if let Some(first) = played.get(&topic.name) {
                tracing::warn!(
                    "{} is in {} and {}: playing it from the first only",
                    topic.name,
                    first.topic.file.display(),
                    topic.file.display()
                );
                continue;
            }
            if !a.topics.is_empty() && !a.topics.contains(&topic.name) {
                continue;
            }
            if a.topics.is_empty() && commands_the_robot(&topic.name) {
                tracing::warn!(
                    "not playing {}: it commands the robot (name it in --topics to play it)",
                    topic.name
                );
                continue;
            }
            let type_name = match TypeName::parse(&topic.type_name) {
                Ok(t) => t,
                Err(e) => {
                    tracing::error!(
                        "not playing {}: type '{}' is not a ROS type name ({e})",
                        topic.name,
                        topic.type_name
                    );
                    continue;
                }
            };
            // The QoS it was recorded with (the first offered profile), as ros2 bag play does.
            let qos = overrides
                .get(&topic.name)
                .copied()
                .or(topic.qos.first().copied())
                .unwrap_or_else(QosProfile::ros_default);
            let writer = node.raw_publisher(&topic.name, &type_name, qos)?;
            tracing::info!("playing {} [{}] with {qos}", topic.name, topic.type_name);
            played.insert(
                topic.name.clone(),
                PlayedTopic {
                    topic,
                    files: files.clone(),
                    type_name,
                    writer,
                },
            );
        }
        for t in &a.topics {
            if !played.contains_key(t) {
                tracing::warn!("{t} is not in the bag");
            }
        }
        if played.is_empty() {
            bail!("nothing to play");
        }
        let clock = match a.clock {
            Some(hz) if hz > 0.0 => Some((
                node.publisher::<Clock>(
                    "/clock",
                    QosProfile {
                        depth: 1,
                        ..QosProfile::ros_default()
                    },
                )?,
                Duration::from_secs_f64(1.0 / hz),
            )),
            _ => None,
        };
        let deadline = Instant::now() + Duration::from_secs_f64(a.wait_for_subscribers.max(0.0));
        while played.keys().any(|t| node.remote_subscriptions(t) == 0) && Instant::now() < deadline
        {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        tokio::time::sleep(Duration::from_secs_f64(a.delay.max(0.0))).await;

        let registry_errors = &mut RateLimitedLog::new(Duration::from_secs(5));
        let mut published = 0u64;
        'outer: loop {
            let mut start: Option<(u64, Instant)> = None;
            let mut next_clock = Instant::now();
            for message in tdp_rosbag::merged(&bags) {
                let message = match message {
                    Ok(m) => m,
                    Err(e) => {
                        tracing::error!("{e}; stopping playback");
                        break;
                    }
                };
                let Some(p) = played
                    .get(&message.topic.name)
                    .filter(|p| p.files.contains(&message.topic.file))
                else {
                    continue;
                };
                let (bag_t0, wall_t0) = *start.get_or_insert((message.log_time_ns, Instant::now()));
                let offset_ns = message.log_time_ns.saturating_sub(bag_t0) as f64 / a.rate;
                let due = wall_t0 + Duration::from_nanos(offset_ns as u64);
                // Sleep until the message is due, publishing /clock meanwhile.
                loop {
                    let now = Instant::now();
                    if let Some((clock_pub, period)) = &clock {
                        if now >= next_clock {
                            let bag_now =
                                bag_t0 + ((now - wall_t0).as_nanos() as f64 * a.rate) as u64;
                            let stamp =
                                tdp_msgs::builtin_interfaces::msg::Time::from_ns(bag_now as i64);
                            let _ = clock_pub.publish(Clock { clock: stamp });
                            next_clock = now + *period;
                        }
                    }
                    if now >= due {
                        break;
                    }
                    let wake = if clock.is_some() {
                        due.min(next_clock)
                    } else {
                        due
                    };
                    tokio::select! {
                        _ = shutdown.token.cancelled() => break 'outer,
                        _ = tokio::time::sleep_until(wake.into()) => {}
                    }
                }
                let payload = match ros2msg::cdr::split_header(&message.data) {
                    Ok((ros2msg::cdr::ByteOrder::Little, _)) => message.data,
                    // A big-endian payload is re-encoded from the bag's schema.
                    _ => match message.decode().map_err(|e| e.to_string()).and_then(|d| {
                        message.topic.registry().and_then(|r| {
                            dynamic::encode(r, &p.type_name, &d.value).map_err(|e| e.to_string())
                        })
                    }) {
                        Ok(bytes) => bytes,
                        Err(e) => {
                            registry_errors.log(&format!(
                                "{} (message {}): cannot republish: {e}",
                                p.topic.name, message.index
                            ));
                            continue;
                        }
                    },
                };
                if let Err(e) = p.writer.write(RawPayload { payload }, None) {
                    registry_errors.log(&format!("{}: publish failed: {e:?}", p.topic.name));
                } else {
                    published += 1;
                }
            }
            if !a.repeat {
                break;
            }
        }
        let unacknowledged = wait_for_all_acked(&played, a.wait_for_all_acked).await;
        if !unacknowledged.is_empty() {
            tracing::warn!(
                "not every subscriber acknowledged all of {} within {} s (--wait-for-all-acked); \
                 they may have missed the last messages",
                unacknowledged.join(", "),
                a.wait_for_all_acked
            );
        }
        drop(played);
        drop(clock);
        node.close().await;
        eprintln!("published {published} messages");
        Ok(ExitCode::SUCCESS)
    })
}

/// Waits until each played topic's reliable subscribers acknowledged everything written
/// (RTPS repairs a lost sample only while its writer lives); the topics still waiting
/// after `seconds`.
async fn wait_for_all_acked(played: &BTreeMap<String, PlayedTopic>, seconds: f64) -> Vec<String> {
    let deadline = tokio::time::Instant::now() + Duration::from_secs_f64(seconds.max(0.0));
    let mut waiting = Vec::new();
    for (name, p) in played {
        let acked = tokio::time::timeout_at(deadline, p.writer.async_wait_for_acknowledgments());
        if !matches!(acked.await, Ok(Ok(true))) {
            waiting.push(name.clone());
        }
    }
    waiting
}

/// One received sample on its way to the bag.
struct Received {
    channel: u16,
    log_time_ns: u64,
    publish_time_ns: u64,
    payload: Vec<u8>,
}

/// A subscription compatible with every publisher seen: best effort if any offers only
/// that, transient-local only if all are (so latched messages are caught).
fn compatible_qos(offered: &[QosProfile]) -> QosProfile {
    let mut qos = QosProfile {
        depth: 100,
        ..QosProfile::ros_default()
    };
    if offered
        .iter()
        .any(|q| q.reliability == Reliability::BestEffort)
    {
        qos.reliability = Reliability::BestEffort;
    }
    if !offered.is_empty()
        && offered
            .iter()
            .all(|q| q.durability == Durability::TransientLocal)
    {
        qos.durability = Durability::TransientLocal;
    }
    qos
}

pub fn record(a: RecordArgs) -> anyhow::Result<ExitCode> {
    let options = WriterOptions {
        compress: a.compress,
        overwrite: a.overwrite,
        ..WriterOptions::default()
    };
    let mut bag = BagWriter::create(&a.output, &options)
        .with_context(|| format!("creating {}", a.output.display()))?;
    runtime()?.block_on(async move {
        let shutdown = Shutdown::install();
        let mut node = start_node("record")?;
        // Bounded: if the disk cannot keep up, receivers wait rather than memory grow.
        let (tx, mut rx) = mpsc::channel::<Received>(1024);
        let mut subscribed: BTreeSet<String> = BTreeSet::new();
        let mut skipped: BTreeSet<String> = BTreeSet::new();
        let wanted: BTreeSet<String> = a.topics.iter().cloned().collect();
        let stop_at = a.duration.map(|d| Instant::now() + Duration::from_secs_f64(d));
        let mut rescan = tokio::time::interval(Duration::from_millis(250));
        let mut flush = tokio::time::interval(Duration::from_secs(1));
        let mut written = 0u64;
        let mut failed = false;
        let mut receivers = Vec::new();
        loop {
            tokio::select! {
                _ = shutdown.token.cancelled() => break,
                _ = rescan.tick() => {
                    if stop_at.is_some_and(|t| Instant::now() >= t) {
                        break;
                    }
                    let mut by_topic: BTreeMap<String, Vec<tdp_node::DiscoveredWriter>> = BTreeMap::new();
                    for w in node.discovered_writers() {
                        if (a.all || wanted.contains(&w.topic)) && !subscribed.contains(&w.topic) && !skipped.contains(&w.topic) {
                            by_topic.entry(w.topic.clone()).or_default().push(w);
                        }
                    }
                    for (topic, writers) in by_topic {
                        let type_name = writers[0].type_name.clone();
                        let Some(definition) = TypeName::parse(&type_name).ok().filter(|t| tdp_msgs::registry().get(t).is_some()) else {
                            tracing::error!("not recording {topic}: tdp has no definition of its type '{type_name}'");
                            skipped.insert(topic);
                            continue;
                        };
                        let schema = tdp_msgs::registry().schema_text(&definition)?;
                        let offered: Vec<QosProfile> = writers.iter().map(|w| w.qos).collect();
                        let channel = bag.add_topic(&topic, &type_name, &schema, &offered)?;
                        let reader = node.raw_subscription(&topic, &definition, compatible_qos(&offered))?;
                        tracing::info!("recording {topic} [{type_name}]");
                        let tx = tx.clone();
                        receivers.push(tokio::spawn(async move {
                            let mut stream = std::pin::pin!(reader.as_async_stream());
                            while let Some(sample) = stream.next().await {
                                let Ok(sample) = sample else { continue };
                                let log_time_ns = system_time_ns() as u64;
                                let publish_time_ns = sample.source_timestamp().map(tdp_node::timestamp_ns).unwrap_or(log_time_ns);
                                let payload = sample.into_value().payload;
                                if tx.send(Received { channel, log_time_ns, publish_time_ns, payload }).await.is_err() {
                                    break;
                                }
                            }
                        }));
                        subscribed.insert(topic);
                    }
                }
                _ = flush.tick() => {
                    // A crash after this loses at most the last second.
                    if let Err(e) = bag.flush() {
                        tracing::error!("{e}; stopping (the messages written so far are kept)");
                        failed = true;
                        break;
                    }
                }
                received = rx.recv() => {
                    let Some(r) = received else { break };
                    if let Err(e) = bag.write(r.channel, r.log_time_ns, r.publish_time_ns, &r.payload) {
                        tracing::error!("{e}; stopping (the messages written so far are kept)");
                        failed = true;
                        break;
                    }
                    written += 1;
                    if a.max_messages.is_some_and(|m| written >= m) {
                        break;
                    }
                }
            }
        }
        for t in &wanted {
            if !subscribed.contains(t) && !skipped.contains(t) {
                tracing::warn!("no publisher of {t} was seen; it is not in the bag");
            }
        }
        // Keep what already arrived, then stop the receivers (they own the readers).
        while let Ok(r) = rx.try_recv() {
            if failed || bag.write(r.channel, r.log_time_ns, r.publish_time_ns, &r.payload).is_err() {
                break;
            }
            written += 1;
        }
        // The bag is finished (index, summary, metadata.yaml) before leaving the graph: a
        // DDS teardown that hangs, and a second Ctrl-C, cannot cost the recording.
        let finished = bag.finish();
        if let Ok(path) = &finished {
            eprintln!("recorded {written} messages to {}", path.display());
        }
        for r in &receivers {
            r.abort();
        }
        for r in receivers {
            let _ = r.await;
        }
        node.close().await;
        finished?;
        Ok(if failed { ExitCode::FAILURE } else { ExitCode::SUCCESS })
    })
}
