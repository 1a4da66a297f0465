//! The `node:` section every node config has (name, namespace, domain, sim time, remaps,
//! QoS). The YAML loader itself is `tdp_config`'s, re-exported here.

use std::collections::BTreeMap;

use ros2_client::ServiceMapping;
use serde::Deserialize;

pub use tdp_config::{
    load_layered, load_yaml, overrides_layer, parse_yaml, parse_yaml_layers, ConfigError, Layer,
};

use crate::qos::QosSpec;

/// The `node:` section of every node's config.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NodeSettings {
    /// Node name on the ROS graph (default: the program's own name).
    pub name: String,
    /// Namespace for relative topic names, e.g. `/` or `/cell1`.
    pub namespace: String,
    /// DDS domain (0-232). Default: `ROS_DOMAIN_ID` from the environment, else 0.
    pub domain_id: Option<u16>,
    /// Follow `/clock` (rosgraph_msgs/Clock) instead of the system clock, like ROS's
    /// `use_sim_time` parameter. Default false.
    pub use_sim_time: bool,
    /// Also publish log records on `/rosout`. Default true.
    pub rosout: bool,
    /// Topic remapping: the name the node uses → the name on the graph.
    pub remap: BTreeMap<String, String>,
    /// QoS per topic (graph name): a preset (`sensor_data`, `reliable`, `latched`,
    /// `default`) or explicit fields. Topics not listed use the node's own default.
    pub qos: BTreeMap<String, QosSpec>,
    /// How far discovery reaches: from the environment, as ROS 2 reads it
    /// (`ROS_AUTOMATIC_DISCOVERY_RANGE`, `ROS_LOCALHOST_ONLY`), filled in by `validate`.
    #[serde(skip)]
    pub discovery: Option<DiscoveryRange>,
    /// How services and actions (the gripper's) lay out requests and replies on DDS,
    /// which differs between RMWs: `auto` follows `RMW_IMPLEMENTATION` (the peers' RMW:
    /// Fast DDS, the ROS 2 default, when unset), or `enhanced` (rmw_fastrtps),
    /// `cyclone` (rmw_cyclonedds_cpp), `basic` (rmw_connextdds' default).
    pub request_reply: RequestReply,
    /// The mapping `request_reply` resolves to, filled in by `validate`.
    #[serde(skip)]
    pub service_mapping: Option<ServiceMapping>,
}

/// The `node.request_reply` setting.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RequestReply {
    /// As `RMW_IMPLEMENTATION` says.
    #[default]
    Auto,
    /// The DDS-RPC enhanced mapping: no header, the request's identity in-line (Fast DDS).
    Enhanced,
    /// rmw_cyclonedds_cpp's: a client GUID and sequence number before the payload.
    Cyclone,
    /// The DDS-RPC basic mapping: a request/reply header before the payload (Connext).
    Basic,
}

/// The request/reply mapping the RMW `rmw` speaks (`RMW_IMPLEMENTATION`; unset or empty:
/// ROS 2's default, Fast DDS). For rmw_connextdds, `connext_mapping` is its
/// `RMW_CONNEXT_REQUEST_REPLY_MAPPING` (`basic`, its default, or `extended`).
pub fn service_mapping_for_rmw(
    rmw: Option<&str>,
    connext_mapping: Option<&str>,
) -> Result<ServiceMapping, (&'static str, String)> {
    match rmw.map(str::trim).unwrap_or_default() {
        "" | "rmw_fastrtps_cpp" | "rmw_fastrtps_dynamic_cpp" | "rmw_fastdds_cpp" => {
            Ok(ServiceMapping::Enhanced)
        }
        "rmw_cyclonedds_cpp" => Ok(ServiceMapping::Cyclone),
        "rmw_connextdds" | "rmw_connextddsmicro" => {
            match connext_mapping.map(str::trim).unwrap_or_default() {
                "" | "basic" => Ok(ServiceMapping::Basic),
                "extended" => Ok(ServiceMapping::Enhanced),
                other => Err((
                    "RMW_CONNEXT_REQUEST_REPLY_MAPPING",
                    format!("'{other}' is not basic or extended"),
                )),
            }
        }
        other => Err((
            "RMW_IMPLEMENTATION",
            format!(
                "'{other}': no known request/reply mapping (rmw_fastrtps_cpp, \
                 rmw_cyclonedds_cpp, rmw_connextdds); set node.request_reply to \
                 enhanced, cyclone or basic"
            ),
        )),
    }
}

/// How far DDS discovery reaches (ROS 2's automatic discovery range).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DiscoveryRange {
    /// Every network of this host (ROS 2's default, `SUBNET`).
    Subnet,
    /// This host only: multicast and the addresses we announce are loopback's, so a peer
    /// on another host never learns of us (`LOCALHOST`, or Humble's
    /// `ROS_LOCALHOST_ONLY=1`).
    Localhost,
}

/// The discovery range from `ROS_LOCALHOST_ONLY` and `ROS_AUTOMATIC_DISCOVERY_RANGE`
/// (unset or empty: ROS 2's default). `ROS_LOCALHOST_ONLY=1` wins over any range: the
/// narrower one is the safe reading of two settings that disagree. `OFF` is refused
/// (without static peers, which RustDDS lacks, a node would hear nobody).
pub fn discovery_range(
    localhost_only: Option<&str>,
    range: Option<&str>,
) -> Result<DiscoveryRange, (&'static str, String)> {
    match localhost_only.map(str::trim) {
        None | Some("") | Some("0") => {}
        Some("1") => return Ok(DiscoveryRange::Localhost),
        Some(v) => return Err(("ROS_LOCALHOST_ONLY", format!("'{v}' is not 0 or 1"))),
    }
    match range.map(|r| r.trim().to_ascii_uppercase()).as_deref() {
        None | Some("") | Some("SUBNET") | Some("SYSTEM_DEFAULT") => Ok(DiscoveryRange::Subnet),
        Some("LOCALHOST") => Ok(DiscoveryRange::Localhost),
        Some("OFF") => Err((
            "ROS_AUTOMATIC_DISCOVERY_RANGE",
            "OFF (static peers only) is not supported by these nodes: use LOCALHOST, or SUBNET"
                .into(),
        )),
        Some(_) => Err((
            "ROS_AUTOMATIC_DISCOVERY_RANGE",
            format!(
                "'{}' is not SUBNET, LOCALHOST or SYSTEM_DEFAULT",
                range.unwrap_or_default()
            ),
        )),
    }
}

impl Default for NodeSettings {
    fn default() -> Self {
        Self {
            name: String::new(),
            namespace: "/".into(),
            domain_id: None,
            use_sim_time: false,
            rosout: true,
            remap: BTreeMap::new(),
            qos: BTreeMap::new(),
            discovery: None,
            request_reply: RequestReply::Auto,
            service_mapping: None,
        }
    }
}

impl NodeSettings {
    /// A named node with every other setting at its default.
    pub fn named(name: &str) -> Self {
        Self {
            name: name.into(),
            ..Self::default()
        }
    }

    /// Checks names; fills the domain from `ROS_DOMAIN_ID` when not set.
    pub fn validate(mut self) -> Result<Self, ConfigError> {
        let invalid = |key: &str, message: String| ConfigError::Invalid {
            source_name: "node settings".into(),
            key: key.into(),
            message,
        };
        if self.name.is_empty()
            || !self
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_')
            || self.name.starts_with(|c: char| c.is_ascii_digit())
        {
            return Err(invalid(
                "node.name",
                format!(
                    "'{}' is not a ROS node name (letters, digits, _; not starting with a digit)",
                    self.name
                ),
            ));
        }
        if !self.namespace.starts_with('/') {
            return Err(invalid(
                "node.namespace",
                format!("'{}' must start with '/'", self.namespace),
            ));
        }
        if self.domain_id.is_none() {
            self.domain_id = Some(domain_from_env().map_err(|m| invalid("ROS_DOMAIN_ID", m))?);
        }
        if self.discovery.is_none() {
            let env = |k: &str| std::env::var(k).ok();
            let range = discovery_range(
                env("ROS_LOCALHOST_ONLY").as_deref(),
                env("ROS_AUTOMATIC_DISCOVERY_RANGE").as_deref(),
            )
            .map_err(|(var, m)| invalid(var, m))?;
            self.discovery = Some(range);
        }
        if self.service_mapping.is_none() {
            self.service_mapping = Some(match self.request_reply {
                RequestReply::Enhanced => ServiceMapping::Enhanced,
                RequestReply::Cyclone => ServiceMapping::Cyclone,
                RequestReply::Basic => ServiceMapping::Basic,
                RequestReply::Auto => {
                    let env = |k: &str| std::env::var(k).ok();
                    service_mapping_for_rmw(
                        env("RMW_IMPLEMENTATION").as_deref(),
                        env("RMW_CONNEXT_REQUEST_REPLY_MAPPING").as_deref(),
                    )
                    .map_err(|(var, m)| invalid(var, m))?
                }
            });
        }
        match self.domain_id {
            Some(d) if d > 232 => {
                return Err(invalid("node.domain_id", format!("{d} is outside 0-232")))
            }
            _ => {}
        }
        for (from, to) in &self.remap {
            for name in [from, to] {
                if name.is_empty() || name.contains(char::is_whitespace) {
                    return Err(invalid(
                        &format!("node.remap.{from}"),
                        format!("'{name}' is not a topic name"),
                    ));
                }
            }
        }
        Ok(self)
    }

    /// The graph name of `topic`: remapped, then made absolute in the namespace.
    pub fn resolve_topic(&self, topic: &str) -> String {
        let topic = self.remap.get(topic).map(String::as_str).unwrap_or(topic);
        if topic.starts_with('/') {
            topic.to_string()
        } else if let Some(private) = topic.strip_prefix("~/") {
            format!(
                "{}/{}/{private}",
                self.namespace.trim_end_matches('/'),
                self.name
            )
        } else {
            format!("{}/{topic}", self.namespace.trim_end_matches('/'))
        }
    }
}

/// `ROS_DOMAIN_ID` as ROS reads it: unset or empty means 0.
pub fn domain_from_env() -> Result<u16, String> {
    match std::env::var("ROS_DOMAIN_ID") {
        Err(_) => Ok(0),
        Ok(v) if v.trim().is_empty() => Ok(0),
        Ok(v) => v
            .trim()
            .parse::<u16>()
            .ok()
            .filter(|d| *d <= 232)
            .ok_or_else(|| format!("'{v}' is not a domain id (0-232)")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    struct File {
        node: NodeSettings,
    }

    #[test]
    fn bad_configs_name_the_key() {
        let cases = [
            ("node: {nmae: x}", "node.nmae", "unknown field `nmae`"),
            ("node: {domain_id: -1}", "node.domain_id", "expected u16"),
            (
                "node: {qos: {/a: fast}}",
                "node.qos./a",
                "unknown QoS preset 'fast'",
            ),
            (
                "node: {qos: {/a: {reliability: sometimes}}}",
                "node.qos./a",
                "reliability",
            ),
            (
                "node: {use_sim_time: maybe}",
                "node.use_sim_time",
                "invalid type",
            ),
        ];
        for (text, key, message) in cases {
            let err = parse_yaml::<File>(text, "test.yaml")
                .unwrap_err()
                .to_string();
            assert!(
                err.contains(&format!("key '{key}'")) && err.contains(message),
                "{text}: {err}"
            );
        }
        let ok: File = parse_yaml(
            "node: {name: cam, qos: {/a: sensor_data, /b: {reliability: best_effort, depth: 3}}}",
            "t",
        )
        .unwrap();
        assert_eq!(ok.node.qos.len(), 2);
        let err = NodeSettings {
            name: "2bad".into(),
            ..NodeSettings::default()
        }
        .validate()
        .unwrap_err();
        assert!(err.to_string().contains("node.name"));
    }

    #[test]
    fn documented_defaults_are_the_defaults() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/node.yaml");
        let file: File = load_yaml(&path).unwrap();
        assert_eq!(
            file.node,
            NodeSettings::named("tdp_node"),
            "config/node.yaml drifted from NodeSettings::default()"
        );
    }

    #[test]
    fn discovery_range_reads_the_environment_as_ros_2_does() {
        use DiscoveryRange::*;
        for (only, range, want) in [
            (None, None, Subnet),
            (Some(""), Some(""), Subnet),
            (Some("0"), Some("SUBNET"), Subnet),
            (None, Some("SYSTEM_DEFAULT"), Subnet),
            (None, Some("LOCALHOST"), Localhost),
            (None, Some("localhost"), Localhost),
            (Some("1"), None, Localhost),
            (Some("1"), Some("SUBNET"), Localhost),
        ] {
            assert_eq!(discovery_range(only, range), Ok(want), "{only:?} {range:?}");
        }
        for (only, range, var) in [
            (Some("yes"), None, "ROS_LOCALHOST_ONLY"),
            (None, Some("OFF"), "ROS_AUTOMATIC_DISCOVERY_RANGE"),
            (None, Some("LAN"), "ROS_AUTOMATIC_DISCOVERY_RANGE"),
        ] {
            let (name, message) = discovery_range(only, range).unwrap_err();
            assert_eq!(name, var);
            assert!(!message.is_empty());
        }
    }

    #[test]
    fn request_reply_follows_the_peers_rmw() {
        use ServiceMapping::*;
        for (rmw, connext, want) in [
            (None, None, Enhanced),
            (Some(""), None, Enhanced),
            (Some("rmw_fastrtps_cpp"), None, Enhanced),
            (Some("rmw_fastrtps_dynamic_cpp"), None, Enhanced),
            (Some("rmw_cyclonedds_cpp"), None, Cyclone),
            (Some(" rmw_cyclonedds_cpp\n"), None, Cyclone),
            (Some("rmw_connextdds"), None, Basic),
            (Some("rmw_connextdds"), Some("extended"), Enhanced),
        ] {
            assert_eq!(service_mapping_for_rmw(rmw, connext), Ok(want), "{rmw:?}");
        }
        for (rmw, connext, var) in [
            (Some("rmw_zenoh_cpp"), None, "RMW_IMPLEMENTATION"),
            (
                Some("rmw_connextdds"),
                Some("fancy"),
                "RMW_CONNEXT_REQUEST_REPLY_MAPPING",
            ),
        ] {
            let (name, message) = service_mapping_for_rmw(rmw, connext).unwrap_err();
            assert_eq!(name, var);
            assert!(message.contains("node.request_reply") || var != "RMW_IMPLEMENTATION");
        }
        // The config wins over the environment.
        let s = NodeSettings {
            request_reply: RequestReply::Cyclone,
            domain_id: Some(0),
            discovery: Some(DiscoveryRange::Subnet),
            ..NodeSettings::named("n")
        };
        assert_eq!(s.validate().unwrap().service_mapping, Some(Cyclone));
        let file: File = parse_yaml("node: {name: n, request_reply: cyclone}", "t").unwrap();
        assert_eq!(file.node.request_reply, RequestReply::Cyclone);
        let err = parse_yaml::<File>("node: {request_reply: zenoh}", "t").unwrap_err();
        assert!(err.to_string().contains("node.request_reply"), "{err}");
    }

    #[test]
    fn topic_resolution() {
        let mut s = NodeSettings::named("policy");
        s.namespace = "/cell1".into();
        s.remap
            .insert("joint_states".into(), "/franka/joint_states".into());
        assert_eq!(s.resolve_topic("joint_states"), "/franka/joint_states");
        assert_eq!(s.resolve_topic("image"), "/cell1/image");
        assert_eq!(s.resolve_topic("~/status"), "/cell1/policy/status");
        assert_eq!(s.resolve_topic("/abs"), "/abs");
    }
}
