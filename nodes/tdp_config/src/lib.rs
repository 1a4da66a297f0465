//! The one YAML loader of the workspace: unknown keys refused, errors that name the file
//! and the key, and layering (shipped defaults <- a file holding only what differs <-
//! ROS-style `key:=value` overrides). A crate of its own so that the network and the data
//! crates load YAML exactly as the nodes do without depending on the DDS stack.

use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;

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

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Inner {
        name: String,
        #[serde(default)]
        sim: bool,
    }

    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Conf {
        inner: Inner,
        limits: Vec<f64>,
        rate: f64,
    }

    #[test]
    fn bad_keys_are_named() {
        let err = parse_yaml::<Conf>("inner: {nmae: x}\nlimits: []\nrate: 1", "t.yaml")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("t.yaml") && err.contains("key 'inner.nmae'"),
            "{err}"
        );
        let err = parse_yaml::<Conf>("inner: {name: x}\nlimits: [a]\nrate: 1", "t.yaml")
            .unwrap_err()
            .to_string();
        assert!(err.contains("key 'limits[0]'"), "{err}");
    }

    #[test]
    fn layers_override_key_by_key_and_name_bad_keys() {
        let layer = |text: &str, name: &str| Layer {
            text: text.to_string().into(),
            source_name: name.into(),
        };
        let base = layer(
            "inner: {name: a, sim: false}\nlimits: [1, 2]\nrate: 10",
            "base",
        );
        let file = layer("inner: {sim: true}", "sim.yaml");
        let cli = overrides_layer(&["rate:=20.5".into(), "limits:=[3, 4, 5]".into()]).unwrap();
        let c: Conf = parse_yaml_layers(&[base, file, cli]).unwrap();
        assert_eq!(c.inner.name, "a");
        assert!(c.inner.sim);
        assert_eq!(c.limits, [3.0, 4.0, 5.0]);
        assert_eq!(c.rate, 20.5);
        let bad = overrides_layer(&["inner.nmae:=x".into()]).unwrap();
        let err = parse_yaml_layers::<Conf>(&[
            layer("inner: {name: a}\nlimits: []\nrate: 1", "base"),
            bad,
        ])
        .unwrap_err()
        .to_string();
        assert!(
            err.contains("inner.nmae") && err.contains("command line"),
            "{err}"
        );
        assert!(overrides_layer(&["rate=3".into()]).is_err());
    }
}
