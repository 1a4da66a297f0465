//! One logging set-up for every binary: `tracing` to stderr (filter from `RUST_LOG`) and,
//! once a node exists, INFO and above from our own crates to `/rosout` as well — where
//! `ros2 topic echo /rosout`, rqt_console and Foxglove look.

use std::fmt::Write as _;
use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant};

use ros2_client::{builtin_interfaces::Time, log::LogLevel, NodeLoggingHandle, RosoutRaw};
use tracing::field::{Field, Visit};
use tracing::{Event, Level, Subscriber};
use tracing_subscriber::layer::{Context, Layer};
use tracing_subscriber::prelude::*;

/// Where `/rosout` records go once a node is attached.
#[derive(Clone, Default)]
pub struct RosoutSink(Arc<OnceLock<NodeLoggingHandle>>);

impl RosoutSink {
    /// From now on, log records also go to this node's `/rosout` publisher.
    pub fn attach(&self, node: &ros2_client::Node) {
        let _ = self.0.set(node.logging_handle());
    }
}

/// The default filter: info for us; the DDS crates only report errors (RustDDS warns
/// about every large datagram).
pub const DEFAULT_FILTER: &str = "info,rustdds=error,ros2_client=error,mcap=warn";

/// Installs the global subscriber; returns the sink to attach a node to.
pub fn init() -> RosoutSink {
    let sink = RosoutSink::default();
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(DEFAULT_FILTER));
    let stderr = tracing_subscriber::fmt::layer()
        .with_writer(std::io::stderr)
        .with_target(false);
    let _ = tracing_subscriber::registry()
        .with(filter)
        .with(KnownDdsNoise)
        .with(stderr)
        .with(RosoutLayer { sink: sink.clone() })
        .try_init();
    sink
}

/// Drops three ERROR records RustDDS 0.15 / ros2-client 0.12 emit in normal operation,
/// which no order of ours can avoid, so that ERROR keeps meaning data lost or a command
/// refused (issue 21). Everything else passes.
/// - "Cannot remove Writer|Reader … Disconnected": an entity dropped after the
///   participant's event loop has stopped. At shutdown it comes even when our own
///   entities are dropped before the node (ros2-client's Node holds entities of its
///   own); there is nothing left to remove them from.
/// - "Inconsistent topic update … Clock_ … Time_": ros2-client's sim-time clock reader
///   subscribes /clock as builtin_interfaces/Time, not rosgraph_msgs/Clock, so the
///   first real /clock participant to appear is reported as inconsistent.
/// - "Participant was updated, but DB does not have it": discovery queues "updated" and
///   then "lost" for a participant that appeared and left at once (a short-lived tool's
///   participant, a node between two episodes); by the time the event loop handles the
///   update the participant is already gone, and the "lost" that follows cleans up.
pub struct KnownDdsNoise;

impl KnownDdsNoise {
    /// Whether an ERROR record with this text is one of the known cases.
    pub fn is_known(message: &str) -> bool {
        let teardown = (message.starts_with("Cannot remove Writer")
            || message.starts_with("Cannot remove Reader"))
            && message.contains("Disconnected");
        let clock = message.starts_with("Inconsistent topic update")
            && message.contains("Clock_")
            && message.contains("Time_");
        let gone_before_update =
            message.starts_with("Participant was updated, but DB does not have it");
        teardown || clock || gone_before_update
    }
}

impl<S: Subscriber> Layer<S> for KnownDdsNoise {
    fn event_enabled(&self, event: &Event<'_>, _ctx: Context<'_, S>) -> bool {
        if *event.metadata().level() != Level::ERROR {
            return true;
        }
        let mut message = Message(String::new());
        event.record(&mut message);
        !Self::is_known(&message.0)
    }
}

struct RosoutLayer {
    sink: RosoutSink,
}

struct Message(String);

impl Visit for Message {
    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        if field.name() == "message" {
            let _ = write!(self.0, "{value:?}");
        } else {
            let _ = write!(self.0, " {}={value:?}", field.name());
        }
    }

    fn record_str(&mut self, field: &Field, value: &str) {
        if field.name() == "message" {
            self.0.push_str(value);
        } else {
            let _ = write!(self.0, " {}={value}", field.name());
        }
    }
}

impl<S: Subscriber> Layer<S> for RosoutLayer {
    fn on_event(&self, event: &Event<'_>, _ctx: Context<'_, S>) {
        let meta = event.metadata();
        // Only our own records (ros2-client echoes what it publishes back into tracing).
        if *meta.level() > Level::INFO || !meta.target().starts_with("tdp") {
            return;
        }
        let Some(handle) = self.sink.0.get() else {
            return;
        };
        let mut message = Message(String::new());
        event.record(&mut message);
        let level = match *meta.level() {
            Level::ERROR => LogLevel::Error,
            Level::WARN => LogLevel::Warn,
            _ => LogLevel::Info,
        };
        handle.rosout_raw(
            Time::now(),
            level,
            handle.base_name(),
            &message.0,
            meta.file().unwrap_or_default(),
            meta.module_path().unwrap_or_default(),
            meta.line().unwrap_or_default(),
        );
    }
}

/// Logs a repeating problem once per interval, with how many were suppressed.
pub struct RateLimitedLog {
    interval: Duration,
    last: Option<Instant>,
    suppressed: u64,
}

impl RateLimitedLog {
    pub fn new(interval: Duration) -> Self {
        Self {
            interval,
            last: None,
            suppressed: 0,
        }
    }

    pub fn log(&mut self, message: &str) {
        if self.last.is_some_and(|t| t.elapsed() < self.interval) {
            self.suppressed += 1;
            return;
        }
        if self.suppressed > 0 {
            tracing::error!("{message} (and {} more like it)", self.suppressed);
        } else {
            tracing::error!("{message}");
        }
        self.last = Some(Instant::now());
        self.suppressed = 0;
    }
}

/// A [`RateLimitedLog`] per key (a topic, a cause), so one noisy source cannot hide
/// another: what a node loop uses for per-message problems.
pub struct RateLimitedLogs {
    interval: Duration,
    logs: std::collections::HashMap<String, RateLimitedLog>,
}

impl RateLimitedLogs {
    pub fn new(interval: Duration) -> Self {
        Self {
            interval,
            logs: std::collections::HashMap::new(),
        }
    }

    /// Logs `message` unless `key` logged less than the interval ago.
    pub fn log(&mut self, key: &str, message: &str) {
        let interval = self.interval;
        if let Some(log) = self.logs.get_mut(key) {
            log.log(message);
        } else {
            let mut log = RateLimitedLog::new(interval);
            log.log(message);
            self.logs.insert(key.to_string(), log);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Mutex;

    /// Collects the messages that reach the layers after the filter.
    struct Capture(Arc<Mutex<Vec<String>>>);

    impl<S: Subscriber> Layer<S> for Capture {
        fn on_event(&self, event: &Event<'_>, _ctx: Context<'_, S>) {
            let mut m = Message(String::new());
            event.record(&mut m);
            self.0.lock().unwrap().push(m.0);
        }
    }

    #[test]
    fn only_the_known_dds_errors_are_dropped() {
        let seen = Arc::new(Mutex::new(Vec::new()));
        let subscriber = tracing_subscriber::registry()
            .with(KnownDdsNoise)
            .with(Capture(seen.clone()));
        tracing::subscriber::with_default(subscriber, || {
            // RustDDS's own wording (rustdds 0.15.1 dds/pubsub.rs, discovery_db.rs,
            // rtps/dp_event_loop.rs).
            tracing::error!(
                "Cannot remove Writer GUID {{prefix: 01}} : TrySendError::Disconnected(..)"
            );
            tracing::error!("Cannot remove Reader GUID {{prefix: 02}} : Disconnected(GUID)");
            tracing::error!(
                "Inconsistent topic update from GuidPrefix(0a): type was: \"rosgraph_msgs::msg::dds_::Clock_\" new type: \"builtin_interfaces::msg::dds_::Time_\""
            );
            tracing::error!("Participant was updated, but DB does not have it. Strange.");
            // Kept: the same words about something else, and any other level.
            tracing::error!("Cannot remove Writer GUID {{prefix: 03}} : Timeout");
            tracing::error!(
                "Inconsistent topic update from GuidPrefix(0b): type was: \"std_msgs::msg::dds_::String_\" new type: \"std_msgs::msg::dds_::Bool_\""
            );
            tracing::warn!("Cannot remove Writer GUID {{prefix: 04}} : Disconnected");
            tracing::error!("Participant was updated, but the policy was not");
            tracing::error!("frame dropped: no camera_info yet");
        });
        let seen = seen.lock().unwrap();
        assert_eq!(seen.len(), 5, "{seen:?}");
        assert!(seen[0].ends_with("Timeout"));
        assert!(seen[1].contains("String_"));
        assert!(seen[2].contains("prefix: 04"));
        assert!(seen[3].contains("policy was not"));
        assert!(seen[4].contains("camera_info"));
    }
}
