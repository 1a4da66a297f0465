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
        .with(stderr)
        .with(RosoutLayer { sink: sink.clone() })
        .try_init();
    sink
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
