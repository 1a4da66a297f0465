//! The node runtime every VLM-TDP node (and `tdp topic` / `tdp bag play|record`) uses.
//!
//! - [`allocator`]: keeps freed camera-frame buffers for reuse (call first in `main`).
//! - [`args`]: the command line every node takes (`--config`, `-p key:=value`, `--check`).
//! - [`clock`]: the node's ROS clock (system time, or `/clock` under `use_sim_time`).
//! - [`config`]: the one YAML loader (unknown keys refused, errors name the key) and the
//!   `node:` section every node config has (name, namespace, domain, sim time, remaps, QoS).
//! - [`qos`]: named QoS presets and explicit profiles, and their DDS forms.
//! - [`runtime`]: a started node — DDS context on `ROS_DOMAIN_ID`, the ros2-client
//!   spinner, `/rosout` logging, typed and raw-CDR publishers/subscriptions, the graph,
//!   and shutdown on SIGINT/SIGTERM.
//! - [`raw`]: publish and receive CDR payloads of any type without a Rust struct.

pub mod allocator;
pub mod args;
pub mod clock;
pub mod config;
pub mod logging;
pub mod qos;
pub mod raw;
pub mod runtime;

pub use args::NodeArgs;
pub use clock::{system_time_ns, RosClock};
pub use config::{
    discovery_range, load_layered, load_yaml, overrides_layer, parse_yaml, parse_yaml_layers,
    service_mapping_for_rmw, ConfigError, DiscoveryRange, Layer, NodeSettings, RequestReply,
};
pub use qos::QosSpec;
pub use raw::{RawPayload, RawPublisher, RawSubscription};
pub use runtime::{
    run_node_main, timestamp_ns, DiscoveredWriter, NodeRuntime, RuntimeError, Shutdown,
};
