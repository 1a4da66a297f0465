//! `tdp topic list | echo | hz | pub`: the `ros2 topic` a user without ROS reaches for.

use std::collections::{BTreeMap, VecDeque};
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use clap::{Args, Subcommand, ValueEnum};
use futures::StreamExt;
use ros2msg::{dynamic, TypeName, Value};
use tdp_node::logging::RateLimitedLog;
use tdp_node::{raw::RawPayload, NodeRuntime, NodeSettings, Shutdown};
use tdp_rosbag::format::{to_json_line, to_yaml, BYTES_SUMMARY_LIMIT};
use tdp_rosbag::{Durability, QosProfile, Reliability};

#[derive(Debug, Subcommand)]
pub enum TopicCommand {
    /// List the topics publishers and subscribers announce, with their types.
    List {
        /// How long to listen to discovery first [s].
        #[arg(long, default_value_t = 2.0)]
        wait: f64,
    },
    /// Print messages of a topic (decoded with tdp's message definitions).
    Echo(EchoArgs),
    /// Print the rate at which a topic is published.
    Hz {
        topic: String,
        /// Messages in the averaging window.
        #[arg(long, default_value_t = 50)]
        window: usize,
        /// Message type, if no publisher is on the graph yet.
        #[arg(long = "type")]
        type_name: Option<String>,
    },
    /// Publish a message given as YAML (missing fields are zero), like `ros2 topic pub`.
    Pub(PubArgs),
}

/// QoS choices for a subscription.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum QosChoice {
    /// Best effort, volatile, keep last 5: matches every publisher.
    SensorData,
    /// Reliable, volatile, keep last 10: only reliable publishers match.
    Reliable,
}

#[derive(Debug, Args)]
pub struct EchoArgs {
    topic: String,
    /// Message type (`pkg/msg/Type`); discovered from the graph when not given.
    #[arg(long = "type")]
    type_name: Option<String>,
    /// Exit after this many messages.
    #[arg(long)]
    count: Option<u64>,
    /// One JSON object per line instead of YAML.
    #[arg(long)]
    json: bool,
    /// Subscription QoS; by default adapted to what the publishers offer.
    #[arg(long, value_enum)]
    qos: Option<QosChoice>,
    /// Print byte arrays in full.
    #[arg(long)]
    full: bool,
    /// How long to wait for a publisher when the type must be discovered [s].
    #[arg(long, default_value_t = 10.0)]
    wait: f64,
}

#[derive(Debug, Args)]
pub struct PubArgs {
    topic: String,
    /// Message type, e.g. `std_msgs/msg/String`.
    type_name: String,
    /// The message as YAML, e.g. `"{data: hello}"`.
    #[arg(default_value = "{}")]
    values: String,
    /// Publishing rate [Hz].
    #[arg(long, default_value_t = 1.0)]
    rate: f64,
    /// Stop after this many messages (default: until Ctrl-C).
    #[arg(long)]
    count: Option<u64>,
    /// Publish once and exit.
    #[arg(long)]
    once: bool,
    /// Wait this long for a subscriber before the first message [s].
    #[arg(long, default_value_t = 5.0)]
    wait: f64,
    /// Publisher QoS.
    #[arg(long, value_enum, default_value = "reliable")]
    qos: QosChoice,
}

fn qos_of(choice: QosChoice) -> QosProfile {
    match choice {
        QosChoice::SensorData => QosProfile::sensor_data(),
        QosChoice::Reliable => QosProfile::ros_default(),
    }
}

pub fn run(command: TopicCommand) -> anyhow::Result<ExitCode> {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    rt.block_on(async move {
        let shutdown = Shutdown::install();
        let name = format!("tdp_topic_{}", std::process::id());
        let mut node = NodeRuntime::start(NodeSettings {
            rosout: false,
            ..NodeSettings::named(&name)
        })?;
        let result = match command {
            TopicCommand::List { wait } => list(&node, wait).await,
            TopicCommand::Echo(a) => echo(&mut node, a, shutdown).await,
            TopicCommand::Hz {
                topic,
                window,
                type_name,
            } => hz(&mut node, &topic, window, type_name, shutdown).await,
            TopicCommand::Pub(a) => publish(&mut node, a, shutdown).await,
        };
        node.close().await;
        result
    })
}

async fn list(node: &NodeRuntime, wait_s: f64) -> anyhow::Result<ExitCode> {
    tokio::time::sleep(Duration::from_secs_f64(wait_s.max(0.0))).await;
    let mut topics: BTreeMap<String, String> = BTreeMap::new();
    for w in node.discovered_writers() {
        topics.entry(w.topic).or_insert(w.type_name);
    }
    for r in node.discovered_readers() {
        topics.entry(r.topic).or_insert(r.type_name);
    }
    for (topic, type_name) in topics {
        println!("{topic} [{type_name}]");
    }
    Ok(ExitCode::SUCCESS)
}

/// The type to use for `topic`: given, or the one its publishers announce.
async fn resolve_type(
    node: &NodeRuntime,
    topic: &str,
    given: Option<String>,
    wait_s: f64,
) -> anyhow::Result<TypeName> {
    let writers = node
        .wait_for_writers(
            topic,
            Duration::from_secs_f64(if given.is_some() { 0.5 } else { wait_s }),
        )
        .await;
    let announced: Vec<&str> = writers.iter().map(|w| w.type_name.as_str()).collect();
    let name = match given {
        Some(g) => {
            let t = TypeName::parse(&g).with_context(|| format!("--type {g}"))?;
            if let Some(other) = announced.iter().find(|a| **a != t.ros_name()) {
                tracing::warn!(
                    "{topic} is published as {other}, not {t}: those publishers will not match"
                );
            }
            t
        }
        None => match announced.first() {
            Some(t) => TypeName::parse(t)
                .with_context(|| format!("{topic} is published with type '{t}', not a ROS type"))?,
            None => bail!(
                "no publisher of {topic} seen in {wait_s} s; start one or give --type pkg/msg/Type"
            ),
        },
    };
    if tdp_msgs::registry().get(&name).is_none() {
        bail!(
            "tdp has no definition of {name}; it knows {} types (see msgs/interfaces)",
            tdp_msgs::DEFINITIONS.len()
        );
    }
    Ok(name)
}

/// What `ros2 topic echo` does: best effort if any publisher is, transient-local if all are.
fn adapted_qos(node: &NodeRuntime, topic: &str) -> QosProfile {
    let writers: Vec<_> = node
        .discovered_writers()
        .into_iter()
        .filter(|w| w.topic == topic)
        .collect();
    let mut qos = QosProfile::ros_default();
    if writers
        .iter()
        .any(|w| w.qos.reliability == Reliability::BestEffort)
    {
        qos.reliability = Reliability::BestEffort;
    }
    if !writers.is_empty()
        && writers
            .iter()
            .all(|w| w.qos.durability == Durability::TransientLocal)
    {
        qos.durability = Durability::TransientLocal;
    }
    qos
}

/// Says so when a publisher can never match `qos` (instead of waiting silently).
fn warn_incompatible(node: &NodeRuntime, topic: &str, qos: &QosProfile) {
    for w in node
        .discovered_writers()
        .into_iter()
        .filter(|w| w.topic == topic)
    {
        if qos.reliability == Reliability::Reliable && w.qos.reliability == Reliability::BestEffort
        {
            tracing::warn!("a publisher of {topic} offers best_effort; this reliable subscription will never receive from it (use --qos sensor-data)");
        }
        if qos.durability == Durability::TransientLocal && w.qos.durability == Durability::Volatile
        {
            tracing::warn!("a publisher of {topic} is volatile; a transient_local subscription will not match it");
        }
    }
}

async fn echo(node: &mut NodeRuntime, a: EchoArgs, shutdown: Shutdown) -> anyhow::Result<ExitCode> {
    let type_name = resolve_type(node, &a.topic, a.type_name.clone(), a.wait).await?;
    let qos = a
        .qos
        .map(qos_of)
        .unwrap_or_else(|| adapted_qos(node, &a.topic));
    warn_incompatible(node, &a.topic, &qos);
    let reader = node.raw_subscription(&a.topic, &type_name, qos)?;
    let registry = tdp_msgs::registry();
    let bytes_limit = (!a.full).then_some(BYTES_SUMMARY_LIMIT);
    let mut stream = std::pin::pin!(reader.as_async_stream());
    let mut printed = 0u64;
    let mut bad = RateLimitedLog::new(Duration::from_secs(5));
    while a.count.is_none_or(|c| printed < c) {
        let sample = tokio::select! {
            _ = shutdown.token.cancelled() => break,
            s = stream.next() => s,
        };
        let Some(sample) = sample else { break };
        let sample = match sample {
            Ok(s) => s,
            Err(e) => {
                bad.log(&format!("{}: receive error: {e:?}", a.topic));
                continue;
            }
        };
        let RawPayload { payload } = sample.into_value();
        let value = match dynamic::decode(registry, &type_name, &payload) {
            Ok(d) => d.value,
            Err(e) => {
                bad.log(&format!(
                    "{}: dropped a malformed {type_name} ({} bytes): {e}",
                    a.topic,
                    payload.len()
                ));
                continue;
            }
        };
        let now_ns = tdp_node::system_time_ns() as u64;
        let text = if a.json {
            to_json_line(&value, now_ns, bytes_limit) + "\n"
        } else {
            to_yaml(&value, bytes_limit) + "---\n"
        };
        use std::io::Write;
        let mut out = std::io::stdout().lock();
        if out
            .write_all(text.as_bytes())
            .and_then(|_| out.flush())
            .is_err()
        {
            break; // reader went away
        }
        printed += 1;
    }
    Ok(ExitCode::SUCCESS)
}

async fn hz(
    node: &mut NodeRuntime,
    topic: &str,
    window: usize,
    type_name: Option<String>,
    shutdown: Shutdown,
) -> anyhow::Result<ExitCode> {
    let type_name = resolve_type(node, topic, type_name, 10.0).await?;
    let qos = adapted_qos(node, topic);
    let reader = node.raw_subscription(topic, &type_name, qos)?;
    let mut stream = std::pin::pin!(reader.as_async_stream());
    let mut arrivals: VecDeque<Instant> = VecDeque::new();
    let mut report = tokio::time::interval(Duration::from_secs(1));
    loop {
        tokio::select! {
            _ = shutdown.token.cancelled() => break,
            s = stream.next() => match s {
                Some(_) => {
                    arrivals.push_back(Instant::now());
                    while arrivals.len() > window.max(2) {
                        arrivals.pop_front();
                    }
                }
                None => break,
            },
            _ = report.tick() => {
                if arrivals.len() < 2 {
                    println!("no new messages");
                    continue;
                }
                let gaps: Vec<f64> = arrivals.iter().zip(arrivals.iter().skip(1)).map(|(a, b)| (*b - *a).as_secs_f64()).collect();
                let mean = gaps.iter().sum::<f64>() / gaps.len() as f64;
                let std = (gaps.iter().map(|g| (g - mean).powi(2)).sum::<f64>() / gaps.len() as f64).sqrt();
                let min = gaps.iter().copied().fold(f64::INFINITY, f64::min);
                let max = gaps.iter().copied().fold(0.0, f64::max);
                println!("average rate: {:.3}\n\tmin: {min:.3}s max: {max:.3}s std dev: {std:.5}s window: {}", 1.0 / mean, arrivals.len());
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}

async fn publish(
    node: &mut NodeRuntime,
    a: PubArgs,
    shutdown: Shutdown,
) -> anyhow::Result<ExitCode> {
    let type_name =
        TypeName::parse(&a.type_name).with_context(|| format!("type {}", a.type_name))?;
    let registry = tdp_msgs::registry();
    if registry.get(&type_name).is_none() {
        bail!("tdp has no definition of {type_name}");
    }
    let yaml: serde_yaml::Value = serde_yaml::from_str(&a.values)
        .with_context(|| format!("values '{}' are not YAML", a.values))?;
    let json = serde_json::to_value(&yaml).context("values must be a YAML map")?;
    let value = if json.is_null() {
        Value::Struct(Vec::new())
    } else {
        Value::from_json(&json)
    };
    let payload = dynamic::encode(registry, &type_name, &value)
        .with_context(|| format!("values do not fit {type_name}"))?;
    let writer = node.raw_publisher(&a.topic, &type_name, qos_of(a.qos))?;
    let deadline = Instant::now() + Duration::from_secs_f64(a.wait.max(0.0));
    while node.remote_subscriptions(&a.topic) == 0 && Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    if node.remote_subscriptions(&a.topic) == 0 {
        tracing::warn!(
            "no subscriber of {} after {} s; publishing anyway",
            a.topic,
            a.wait
        );
    }
    let count = if a.once { Some(1) } else { a.count };
    let mut ticker = tokio::time::interval(Duration::from_secs_f64(1.0 / a.rate.max(1e-3)));
    let mut sent = 0u64;
    while count.is_none_or(|c| sent < c) {
        tokio::select! {
            _ = shutdown.token.cancelled() => break,
            _ = ticker.tick() => {}
        }
        if let Err(e) = writer.write(
            RawPayload {
                payload: payload.clone(),
            },
            None,
        ) {
            tracing::error!("publishing on {}: {e:?}", a.topic);
        } else {
            sent += 1;
            eprintln!("publishing #{sent}: {}", a.values);
        }
    }
    // Give reliable delivery a moment before the writer goes away.
    tokio::time::sleep(Duration::from_millis(300)).await;
    Ok(ExitCode::SUCCESS)
}
