//! Configuration: one loader for every YAML file, and the `node:` section.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;
use serde::Deserialize;

use crate::qos::QosSpec;

/// A config file that cannot be used; names the file, the key and what was expected.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{source_name}: key '{key}': {message}")]
    Invalid {
        source_name: String,
        key: String,
        message: String,
    },
}

/// Parses YAML into `T`, refusing unknown keys (when `T` says so) and naming the key at
/// fault. The only place that knows the YAML library.
pub fn parse_yaml<T: DeserializeOwned>(text: &str, source_name: &str) -> Result<T, ConfigError> {
    let deserializer = serde_yaml::Deserializer::from_str(text);
    serde_path_to_error::deserialize(deserializer).map_err(|e| {
        let key = e.path().to_string();
        ConfigError::Invalid {
            source_name: source_name.into(),
            key: if key == "." {
                "(top level)".into()
            } else {
                key
            },
            message: e.into_inner().to_string(),
        }
    })
}

/// Reads and parses a YAML config file.
pub fn load_yaml<T: DeserializeOwned>(path: &Path) -> Result<T, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
        path: path.into(),
        source,
    })?;
    parse_yaml(&text, &path.display().to_string())
}

/// One layer of configuration: a YAML text and the name errors call it by.
pub struct Layer<'a> {
    pub text: std::borrow::Cow<'a, str>,
    pub source_name: String,
}

/// Parses `layers` in order, each overriding the ones before key by key (maps merge
/// recursively, anything else is replaced), into `T`: a file then only holds what differs
/// from the shipped defaults. Errors name the layer a bad key came from when it is known.
pub fn parse_yaml_layers<T: DeserializeOwned>(layers: &[Layer]) -> Result<T, ConfigError> {
    let mut merged = serde_yaml::Value::Null;
    for layer in layers {
        let value: serde_yaml::Value =
            serde_yaml::from_str(&layer.text).map_err(|e| ConfigError::Invalid {
                source_name: layer.source_name.clone(),
                key: "(top level)".into(),
                message: e.to_string(),
            })?;
        merge_yaml(&mut merged, value);
    }
    let names: Vec<&str> = layers.iter().map(|l| l.source_name.as_str()).collect();
    serde_path_to_error::deserialize(merged).map_err(|e| {
        let key = e.path().to_string();
        ConfigError::Invalid {
            source_name: names.join(" + "),
            key: if key == "." {
                "(top level)".into()
            } else {
                key
            },
            message: e.into_inner().to_string(),
        }
    })
}

fn merge_yaml(base: &mut serde_yaml::Value, over: serde_yaml::Value) {
    match (base, over) {
        (serde_yaml::Value::Mapping(b), serde_yaml::Value::Mapping(o)) => {
            for (k, v) in o {
                match b.get_mut(&k) {
                    Some(slot) => merge_yaml(slot, v),
                    None => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (slot, v) => *slot = v,
    }
}

/// A node's config as every node loads it: the shipped defaults (`embedded`, named
/// `embedded_name`), then `file` layered over them (it holds only what differs), then
/// ROS-style `overrides` (`key:=value`).
pub fn load_layered<T: DeserializeOwned>(
    embedded: &str,
    embedded_name: &str,
    file: Option<&Path>,
    overrides: &[String],
) -> Result<T, ConfigError> {
    let mut layers = vec![Layer {
        text: embedded.into(),
        source_name: embedded_name.into(),
    }];
    if let Some(path) = file {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.into(),
            source,
        })?;
        layers.push(Layer {
            text: text.into(),
            source_name: path.display().to_string(),
        });
    }
    if !overrides.is_empty() {
        layers.push(overrides_layer(overrides)?);
    }
    parse_yaml_layers(&layers)
}

/// ROS-style parameter overrides (`-p safety.watchdog_ms:=200`, the `--ros-args` form) as
/// one config layer: dotted keys name nested maps, values are YAML scalars or flow lists.
pub fn overrides_layer(assignments: &[String]) -> Result<Layer<'static>, ConfigError> {
    let mut root = serde_yaml::Mapping::new();
    for a in assignments {
        let (key, value) = a.split_once(":=").ok_or_else(|| ConfigError::Invalid {
            source_name: "command line".into(),
            key: a.clone(),
            message: "expected KEY:=VALUE (e.g. safety.watchdog_ms:=200)".into(),
        })?;
        let value: serde_yaml::Value =
            serde_yaml::from_str(value).map_err(|e| ConfigError::Invalid {
                source_name: "command line".into(),
                key: key.into(),
                message: e.to_string(),
            })?;
        let mut map = &mut root;
        let parts: Vec<&str> = key.split('.').collect();
        for (i, part) in parts.iter().enumerate() {
            let k = serde_yaml::Value::String((*part).into());
            if i + 1 == parts.len() {
                map.insert(k, value.clone());
            } else {
                let entry = map
                    .entry(k)
                    .or_insert_with(|| serde_yaml::Value::Mapping(Default::default()));
                if !entry.is_mapping() {
                    *entry = serde_yaml::Value::Mapping(Default::default());
                }
                map = entry.as_mapping_mut().expect("made a mapping above");
            }
        }
    }
    Ok(Layer {
        text: serde_yaml::to_string(&root)
            .expect("a YAML mapping serialises")
            .into(),
        source_name: "command line".into(),
    })
}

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
    fn layers_override_key_by_key_and_name_bad_keys() {
        #[derive(Debug, Deserialize)]
        #[serde(deny_unknown_fields)]
        struct Conf {
            node: NodeSettings,
            limits: Vec<f64>,
            rate: f64,
        }
        let layer = |text: &str, name: &str| Layer {
            text: text.to_string().into(),
            source_name: name.into(),
        };
        let base = layer(
            "node: {name: a, use_sim_time: false}\nlimits: [1, 2]\nrate: 10",
            "base",
        );
        let file = layer("node: {use_sim_time: true}", "sim.yaml");
        let cli = overrides_layer(&["rate:=20.5".into(), "limits:=[3, 4, 5]".into()]).unwrap();
        let c: Conf = parse_yaml_layers(&[base, file, cli]).unwrap();
        assert_eq!(c.node.name, "a");
        assert!(c.node.use_sim_time);
        assert_eq!(c.limits, [3.0, 4.0, 5.0]);
        assert_eq!(c.rate, 20.5);
        let bad = overrides_layer(&["node.nmae:=x".into()]).unwrap();
        let err = parse_yaml_layers::<Conf>(&[
            layer("node: {name: a}\nlimits: []\nrate: 1", "base"),
            bad,
        ])
        .unwrap_err()
        .to_string();
        assert!(
            err.contains("node.nmae") && err.contains("command line"),
            "{err}"
        );
        assert!(overrides_layer(&["rate=3".into()]).is_err());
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
