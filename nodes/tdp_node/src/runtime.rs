//! A running node: DDS context, ros2-client node and spinner, publishers and
//! subscriptions (typed and raw), the graph, and shutdown.

use std::time::Duration;

use ros2_client::action::{ActionClient, ActionServer};
use ros2_client::{
    ActionTypeName, Context, MessageTypeName, Name, Node, NodeName, NodeOptions, ParameterValue,
    ServiceMapping,
};
use ros2msg::TypeName;
use rustdds::RTPSEntity;
use tdp_msgs::RosMessage;
use tdp_rosbag::QosProfile;
use tokio_util::sync::CancellationToken;

use crate::clock::RosClock;
use crate::config::{DiscoveryRange, NodeSettings};
use crate::qos::{from_dds, to_ros2_client};
use crate::raw::{RawPublisher, RawSubscription};

#[derive(Debug, thiserror::Error)]
pub enum RuntimeError {
    #[error("{0}")]
    Config(#[from] crate::config::ConfigError),
    #[error("DDS: {0}")]
    Dds(String),
    #[error("'{name}' is not a valid ROS topic name: {message}")]
    TopicName { name: String, message: String },
}

fn dds<E: std::fmt::Debug>(e: E) -> RuntimeError {
    RuntimeError::Dds(format!("{e:?}"))
}

fn action_name(name: &str) -> Result<Name, RuntimeError> {
    Name::parse(name).map_err(|e| RuntimeError::TopicName {
        name: name.into(),
        message: format!("not an action name: {e:?}"),
    })
}

/// A publisher (or subscription) seen on the graph.
#[derive(Debug, Clone)]
pub struct DiscoveredWriter {
    /// ROS topic name (`/chatter`), from the DDS name (`rt/chatter`).
    pub topic: String,
    /// ROS type name (`std_msgs/msg/String`), from the DDS name when it follows ROS rules.
    pub type_name: String,
    pub dds_type_name: String,
    pub qos: QosProfile,
}

/// Nanoseconds since the epoch of an RTPS timestamp (32.32 fixed point seconds).
pub fn timestamp_ns(t: rustdds::Timestamp) -> u64 {
    let ticks = t.to_ticks();
    (ticks >> 32) * 1_000_000_000 + (((ticks & 0xffff_ffff) * 1_000_000_000) >> 32)
}

/// `rt/chatter` → `/chatter`; other DDS topics (not ROS) → `None`.
pub fn ros_topic_name(dds_name: &str) -> Option<String> {
    dds_name.strip_prefix("rt/").map(|t| format!("/{t}"))
}

/// `std_msgs::msg::dds_::String_` → `std_msgs/msg/String`.
pub fn ros_type_name(dds_type: &str) -> Option<String> {
    let parts: Vec<&str> = dds_type.split("::").collect();
    match parts.as_slice() {
        [pkg, kind, "dds_", name] => Some(format!("{pkg}/{kind}/{}", name.strip_suffix('_')?)),
        _ => None,
    }
}

/// SIGINT/SIGTERM handling: the first signal cancels the token (finish cleanly), a
/// second one exits at once.
#[derive(Clone)]
pub struct Shutdown {
    pub token: CancellationToken,
}

impl Shutdown {
    /// Installs the handlers; call inside a tokio runtime.
    pub fn install() -> Self {
        let token = CancellationToken::new();
        let t = token.clone();
        tokio::spawn(async move {
            let mut term =
                match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
                    Ok(s) => s,
                    Err(e) => {
                        tracing::error!("cannot listen for SIGTERM: {e}");
                        return;
                    }
                };
            for count in 0.. {
                tokio::select! {
                    _ = tokio::signal::ctrl_c() => {}
                    _ = term.recv() => {}
                }
                if count == 0 {
                    tracing::info!("shutting down (signal again to abort)");
                    t.cancel();
                } else {
                    tracing::warn!("second signal: aborting");
                    std::process::exit(130);
                }
            }
        });
        Self { token }
    }
}

/// A started node. Drop order matters: publishers and subscriptions first, then the
/// node, then the context, so peers see us leave.
pub struct NodeRuntime {
    pub settings: NodeSettings,
    // Fields drop in this order: DDS publisher/subscriber, node, context.
    publisher: rustdds::Publisher,
    subscriber: rustdds::Subscriber,
    pub node: Node,
    pub context: Context,
    spinner: Option<tokio::task::JoinHandle<()>>,
    clock: RosClock,
}

impl NodeRuntime {
    /// Creates the DDS participant on the configured domain and the ROS node, and starts
    /// the ros2-client spinner (graph, parameters, sim time) on the current tokio runtime.
    pub fn start(settings: NodeSettings) -> Result<Self, RuntimeError> {
        Self::start_with_logging(settings, None)
    }

    /// [`Self::start`], also sending our log records to this node's `/rosout`.
    pub fn start_with_logging(
        settings: NodeSettings,
        rosout: Option<&crate::logging::RosoutSink>,
    ) -> Result<Self, RuntimeError> {
        let settings = settings.validate()?;
        let domain_id = settings.domain_id.unwrap_or(0);
        if let Some(peers) = std::env::var("ROS_STATIC_PEERS")
            .ok()
            .filter(|p| !p.trim().is_empty())
        {
            tracing::warn!(
                "ROS_STATIC_PEERS={peers} is not supported (RustDDS has no static peers): \
                 this node discovers peers automatically only"
            );
        }
        let mut participant = rustdds::DomainParticipantBuilder::new(domain_id);
        if settings.discovery == Some(DiscoveryRange::Localhost) {
            participant = participant.with_only_networks([std::net::Ipv4Addr::LOCALHOST]);
        }
        let context =
            Context::from_domain_participant(participant.build().map_err(dds)?).map_err(dds)?;
        let name = NodeName::new(&settings.namespace, &settings.name).map_err(dds)?;
        let options = NodeOptions::new()
            .enable_rosout(settings.rosout)
            .declare_parameter(
                "use_sim_time",
                ParameterValue::Boolean(settings.use_sim_time),
            );
        let mut node = context.new_node(name, options).map_err(dds)?;
        if let (Some(sink), true) = (rosout, settings.rosout) {
            sink.attach(&node);
        }
        let spinner = node.spinner().map_err(dds)?;
        let spinner = tokio::spawn(async move {
            if let Err(e) = spinner.spin().await {
                tracing::error!("ROS spinner stopped: {e:?}");
            }
        });
        let participant = context.domain_participant();
        let publisher = participant
            .create_publisher(&rustdds::QosPolicyBuilder::new().build())
            .map_err(dds)?;
        let subscriber = participant
            .create_subscriber(&rustdds::QosPolicyBuilder::new().build())
            .map_err(dds)?;
        tracing::info!(
            "node {}{} on domain {domain_id}{}, request/reply mapping {:?}",
            settings.namespace.trim_end_matches('/'),
            format_args!("/{}", settings.name),
            if settings.discovery == Some(DiscoveryRange::Localhost) {
                " (discovery: this host only)"
            } else {
                ""
            },
            settings.service_mapping.unwrap_or(ServiceMapping::Enhanced)
        );
        let clock = if settings.use_sim_time {
            RosClock::simulated()
        } else {
            RosClock::system()
        };
        Ok(Self {
            settings,
            publisher,
            subscriber,
            node,
            context,
            spinner: Some(spinner),
            clock,
        })
    }

    /// This node's ROS clock (`node.use_sim_time`): stamp and judge ages with it. Under
    /// sim time it moves only while [`Self::follow_clock`] runs.
    pub fn clock(&self) -> RosClock {
        self.clock.clone()
    }

    /// Keeps [`Self::clock`] on `/clock` under sim time (never ends; returns at once
    /// never). Run it beside the node's loop, e.g. as a `select!` branch pinned outside
    /// the loop. With the system clock it only waits.
    pub async fn follow_clock(&self) {
        if !self.clock.is_simulated() {
            return std::future::pending().await;
        }
        let mut tick = tokio::time::interval(crate::clock::FOLLOW_PERIOD);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        loop {
            tick.tick().await;
            self.clock.set_sim_ns(self.node.time_now().to_nanos());
        }
    }

    /// Leaves the graph in order: stop the spinner and let it drop what it holds, then the
    /// node, then the DDS participant, so peers see us go (and RustDDS has nobody left
    /// to complain about). Readers and writers the caller made must be dropped first.
    pub async fn close(self) {
        let NodeRuntime {
            publisher,
            subscriber,
            node,
            context,
            spinner,
            ..
        } = self;
        drop((publisher, subscriber));
        drop(node); // tells the spinner to stop
        if let Some(handle) = spinner {
            if tokio::time::timeout(Duration::from_secs(2), handle)
                .await
                .is_err()
            {
                tracing::warn!("ROS spinner did not stop within 2 s");
            }
        }
        drop(context);
    }

    /// An action client for the action `name` (a graph name, `/franka_gripper/grasp`),
    /// in the request/reply mapping of the peers' RMW (`node.request_reply`).
    pub fn action_client<G, R, F>(
        &mut self,
        name: &str,
        type_name: &ActionTypeName,
    ) -> Result<ActionClient<G, R, F>, RuntimeError>
    where
        G: ros2_client::Message + Clone + 'static,
        R: ros2_client::Message + Clone + 'static,
        F: ros2_client::Message + 'static,
    {
        let name = action_name(name)?;
        let mapping = self.service_mapping();
        self.node
            .create_action_client(
                mapping,
                &name,
                type_name,
                crate::qos::action_client_policies(),
            )
            .map_err(dds)
    }

    /// An action server for `name`, as [`Self::action_client`].
    pub fn action_server<G, R, F>(
        &mut self,
        name: &str,
        type_name: &ActionTypeName,
    ) -> Result<ActionServer<G, R, F>, RuntimeError>
    where
        G: ros2_client::Message + Clone + 'static,
        R: ros2_client::Message + Clone + 'static,
        F: ros2_client::Message + 'static,
    {
        let name = action_name(name)?;
        let mapping = self.service_mapping();
        self.node
            .create_action_server(
                mapping,
                &name,
                type_name,
                crate::qos::action_server_policies(),
            )
            .map_err(dds)
    }

    /// The request/reply mapping this node speaks (resolved by `NodeSettings::validate`).
    pub fn service_mapping(&self) -> ServiceMapping {
        self.settings
            .service_mapping
            .unwrap_or(ServiceMapping::Enhanced)
    }

    /// The QoS for `topic`: the config's entry if there is one, else `default`. Every
    /// publisher and subscription made here applies it.
    fn qos_for(&self, topic: &str, default: QosProfile) -> QosProfile {
        self.settings.qos.get(topic).map(|q| q.0).unwrap_or(default)
    }

    fn dds_topic(
        &self,
        topic: &str,
        type_name: &TypeName,
        qos: &QosProfile,
    ) -> Result<rustdds::Topic, RuntimeError> {
        let graph_name = self.settings.resolve_topic(topic);
        let name = Name::parse(&graph_name).map_err(|e| RuntimeError::TopicName {
            name: graph_name.clone(),
            message: format!("{e:?}"),
        })?;
        self.node
            .create_topic(
                &name,
                MessageTypeName::new(&type_name.package, &type_name.name),
                &to_ros2_client(qos),
            )
            .map_err(dds)
    }

    /// A typed publisher with QoS `qos`, unless the config's `node.qos` names the topic
    /// (so does every publisher and subscription below).
    pub fn publisher<T: RosMessage>(
        &mut self,
        topic: &str,
        qos: QosProfile,
    ) -> Result<ros2_client::Publisher<T>, RuntimeError> {
        let qos = self.qos_for(topic, qos);
        let t = self.dds_topic(topic, &T::type_name(), &qos)?;
        self.node
            .create_publisher(&t, Some(to_ros2_client(&qos)))
            .map_err(dds)
    }

    /// A typed subscription.
    pub fn subscription<T: RosMessage>(
        &mut self,
        topic: &str,
        qos: QosProfile,
    ) -> Result<ros2_client::Subscription<T>, RuntimeError> {
        let qos = self.qos_for(topic, qos);
        let t = self.dds_topic(topic, &T::type_name(), &qos)?;
        self.node
            .create_subscription(&t, Some(to_ros2_client(&qos)))
            .map_err(dds)
    }

    /// A publisher of raw CDR payloads of `type_name`.
    pub fn raw_publisher(
        &mut self,
        topic: &str,
        type_name: &TypeName,
        qos: QosProfile,
    ) -> Result<RawPublisher, RuntimeError> {
        let qos = self.qos_for(topic, qos);
        let t = self.dds_topic(topic, type_name, &qos)?;
        self.publisher
            .create_datawriter_no_key(&t, Some(to_ros2_client(&qos).into()))
            .map_err(dds)
    }

    /// A subscription delivering raw CDR payloads of `type_name`.
    pub fn raw_subscription(
        &mut self,
        topic: &str,
        type_name: &TypeName,
        qos: QosProfile,
    ) -> Result<RawSubscription, RuntimeError> {
        let qos = self.qos_for(topic, qos);
        let t = self.dds_topic(topic, type_name, &qos)?;
        self.subscriber
            .create_simple_datareader_no_key(&t, Some(to_ros2_client(&qos).into()))
            .map_err(dds)
    }

    /// Publishers other participants announced, ROS topics only.
    pub fn discovered_writers(&self) -> Vec<DiscoveredWriter> {
        let own = self.context.domain_participant().guid().prefix;
        self.context
            .domain_participant()
            .discovered_writers()
            .into_iter()
            .filter(|w| w.publication_topic_data.key.prefix != own)
            .filter_map(|w| {
                let data = &w.publication_topic_data;
                let topic = ros_topic_name(&data.topic_name)?;
                Some(DiscoveredWriter {
                    topic,
                    type_name: ros_type_name(&data.type_name)
                        .unwrap_or_else(|| data.type_name.clone()),
                    dds_type_name: data.type_name.clone(),
                    qos: from_dds(&data.qos()),
                })
            })
            .collect()
    }

    /// Subscriptions other participants announced, ROS topics only (QoS is theirs).
    pub fn discovered_readers(&self) -> Vec<DiscoveredWriter> {
        let own = self.context.domain_participant().guid().prefix;
        self.context
            .domain_participant()
            .discovered_readers()
            .into_iter()
            .filter(|r| r.subscription_topic_data.key().prefix != own)
            .filter_map(|r| {
                let data = &r.subscription_topic_data;
                let topic = ros_topic_name(data.topic_name())?;
                Some(DiscoveredWriter {
                    topic,
                    type_name: ros_type_name(data.type_name())
                        .unwrap_or_else(|| data.type_name().clone()),
                    dds_type_name: data.type_name().clone(),
                    qos: from_dds(&data.qos()),
                })
            })
            .collect()
    }

    /// How many subscriptions of `topic` other participants announced (a writer's own
    /// matched count is not exposed by RustDDS 0.15).
    pub fn remote_subscriptions(&self, topic: &str) -> usize {
        self.discovered_readers()
            .iter()
            .filter(|r| r.topic == topic)
            .count()
    }

    /// Waits until some publisher of `topic` is on the graph (or `timeout` passes).
    pub async fn wait_for_writers(&self, topic: &str, timeout: Duration) -> Vec<DiscoveredWriter> {
        let deadline = tokio::time::Instant::now() + timeout;
        loop {
            let found: Vec<DiscoveredWriter> = self
                .discovered_writers()
                .into_iter()
                .filter(|w| w.topic == topic)
                .collect();
            if !found.is_empty() || tokio::time::Instant::now() >= deadline {
                return found;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }
}

/// The tail every node binary shares: a 2-worker tokio runtime, SIGINT/SIGTERM handling,
/// the node's async `run`, and the exit code (errors printed with their causes).
pub fn run_node_main<F, Fut, E>(run: F) -> std::process::ExitCode
where
    F: FnOnce(Shutdown) -> Fut,
    Fut: std::future::Future<Output = Result<(), E>>,
    E: std::fmt::Display,
{
    let runtime = match tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
    {
        Ok(r) => r,
        Err(e) => {
            eprintln!("error: tokio runtime: {e}");
            return std::process::ExitCode::FAILURE;
        }
    };
    match runtime.block_on(async { run(Shutdown::install()).await }) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ros_names_from_dds_names() {
        assert_eq!(
            ros_topic_name("rt/franka/joint_states").as_deref(),
            Some("/franka/joint_states")
        );
        assert_eq!(ros_topic_name("DCPSParticipant"), None);
        assert_eq!(
            ros_type_name("sensor_msgs::msg::dds_::Image_").as_deref(),
            Some("sensor_msgs/msg/Image")
        );
        assert_eq!(ros_type_name("Foo"), None);
    }
}
