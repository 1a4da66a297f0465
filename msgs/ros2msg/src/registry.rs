//! A set of message specs and the `ros2msg` schema text rosbag2 stores for a type.

use std::collections::{BTreeMap, BTreeSet};

use crate::{parse_msg, BaseType, MsgSpec, ParseError, TypeName};

/// The 80 `=` line that separates definitions in a composed schema.
const SEPARATOR: &str =
    "================================================================================";

/// Nesting deeper than this is a malformed (cyclic) schema, not a real message.
const MAX_DEPTH: usize = 64;

#[derive(Debug, thiserror::Error)]
pub enum SchemaError {
    #[error("definition of {type_name}: {source}")]
    Parse {
        type_name: String,
        source: ParseError,
    },
    #[error("{type_name} uses {missing}, which the schema does not define")]
    MissingType { type_name: String, missing: String },
    #[error("schema section {index} does not start with 'MSG: pkg/Type'")]
    BadSection { index: usize },
    #[error("{type_name} nests deeper than {MAX_DEPTH} levels (cyclic definition?)")]
    TooDeep { type_name: String },
    #[error("unsupported schema encoding '{0}' (only ros2msg is understood)")]
    UnsupportedEncoding(String),
}

/// Message specs by name. Built from `.msg` files ([`Registry::insert_text`]) or from a
/// rosbag2 schema ([`Registry::from_schema`]).
#[derive(Debug, Clone, Default)]
pub struct Registry {
    specs: BTreeMap<TypeName, MsgSpec>,
}

impl Registry {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn get(&self, name: &TypeName) -> Option<&MsgSpec> {
        self.specs.get(name)
    }

    pub fn types(&self) -> impl Iterator<Item = &TypeName> {
        self.specs.keys()
    }

    /// Adds a spec; a second definition of the same name replaces the first.
    pub fn insert(&mut self, spec: MsgSpec) {
        self.specs.insert(spec.name.clone(), spec);
    }

    /// Parses and adds the `.msg` text of `name`.
    pub fn insert_text(&mut self, name: &TypeName, text: &str) -> Result<(), SchemaError> {
        let spec = parse_msg(name, text).map_err(|source| SchemaError::Parse {
            type_name: name.ros_name(),
            source,
        })?;
        self.insert(spec);
        Ok(())
    }

    /// Adds everything another registry knows that this one does not.
    pub fn extend(&mut self, other: &Registry) {
        for (name, spec) in &other.specs {
            self.specs
                .entry(name.clone())
                .or_insert_with(|| spec.clone());
        }
    }

    /// Reads a rosbag2 `ros2msg` schema: the root type's text, then for each dependency a
    /// separator line, `MSG: pkg/Type` and its text. Repeated sections (old rosbag2 wrote
    /// some types several times) keep the first. Every referenced type must be defined.
    pub fn from_schema(root: &TypeName, schema: &str) -> Result<Self, SchemaError> {
        let mut registry = Self::new();
        let mut sections = split_sections(schema).into_iter();
        let root_text = sections.next().unwrap_or_default();
        registry.insert_text(root, &root_text)?;
        for (index, section) in sections.enumerate() {
            let (first, body) = section.split_once('\n').unwrap_or((section.as_str(), ""));
            let name = first
                .strip_prefix("MSG:")
                .and_then(|n| TypeName::parse(n.trim()).ok())
                .ok_or(SchemaError::BadSection { index: index + 1 })?;
            if registry.get(&name).is_none() {
                registry.insert_text(&name, body)?;
            }
        }
        registry.check_complete(root)?;
        Ok(registry)
    }

    /// Every message type reachable from `root`, `root` first, then depth first with each
    /// level sorted by name and each type once: the order rosbag2 writes dependencies in.
    pub fn dependency_order(&self, root: &TypeName) -> Result<Vec<&MsgSpec>, SchemaError> {
        let mut seen = BTreeSet::new();
        let mut out = Vec::new();
        self.visit(root, root, 0, &mut seen, &mut out)?;
        Ok(out)
    }

    fn visit<'a>(
        &'a self,
        root: &TypeName,
        name: &TypeName,
        depth: usize,
        seen: &mut BTreeSet<TypeName>,
        out: &mut Vec<&'a MsgSpec>,
    ) -> Result<(), SchemaError> {
        if depth > MAX_DEPTH {
            return Err(SchemaError::TooDeep {
                type_name: root.ros_name(),
            });
        }
        let spec = self
            .specs
            .get(name)
            .ok_or_else(|| SchemaError::MissingType {
                type_name: root.ros_name(),
                missing: name.ros_name(),
            })?;
        seen.insert(name.clone());
        out.push(spec);
        let children: BTreeSet<&TypeName> = spec
            .fields
            .iter()
            .filter_map(|f| match &f.ty.base {
                BaseType::Message(t) => Some(t),
                _ => None,
            })
            .collect();
        // rosbag2 sorts by the `pkg/Type` spelling.
        let mut children: Vec<&TypeName> = children.into_iter().collect();
        children.sort_by_key(|t| t.short_name());
        for child in children {
            if !seen.contains(child) {
                self.visit(root, child, depth + 1, seen, out)?;
            }
        }
        Ok(())
    }

    /// Fails if `root` or anything it uses is undefined.
    pub fn check_complete(&self, root: &TypeName) -> Result<(), SchemaError> {
        self.dependency_order(root).map(|_| ())
    }

    /// The full `ros2msg` schema text of `root`, as `ros2 bag record` writes it.
    pub fn schema_text(&self, root: &TypeName) -> Result<String, SchemaError> {
        let specs = self.dependency_order(root)?;
        let mut text = specs[0].text.clone();
        for spec in &specs[1..] {
            text.push('\n');
            text.push_str(SEPARATOR);
            text.push_str("\nMSG: ");
            text.push_str(&spec.name.short_name());
            text.push('\n');
            text.push_str(&spec.text);
        }
        Ok(text)
    }
}

fn split_sections(schema: &str) -> Vec<String> {
    let mut sections = vec![String::new()];
    for line in schema.lines() {
        if line.trim_end() == SEPARATOR {
            // The blank line before a separator belongs to the separator.
            let previous = sections.last_mut().expect("sections starts non-empty");
            if previous.ends_with("\n\n") {
                previous.pop();
            }
            sections.push(String::new());
        } else {
            let s = sections.last_mut().expect("sections starts non-empty");
            s.push_str(line);
            s.push('\n');
        }
    }
    sections
}

/// A registry of Time, Header and the given `(pkg/Type, text)` definitions, for tests.
#[cfg(test)]
pub(crate) fn test_registry(definitions: &[(&str, &str)]) -> Registry {
    let base = [
        ("builtin_interfaces/Time", "int32 sec\nuint32 nanosec\n"),
        (
            "std_msgs/Header",
            "builtin_interfaces/Time stamp\nstring frame_id\n",
        ),
    ];
    let mut r = Registry::new();
    for (name, text) in base.iter().chain(definitions) {
        r.insert_text(
            &TypeName::parse(name).expect("test type names are valid"),
            text,
        )
        .expect("test definitions parse");
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    fn registry() -> Registry {
        test_registry(&[
            ("geometry_msgs/Vector3", "float64 x\nfloat64 y\nfloat64 z\n"),
            (
                "geometry_msgs/Quaternion",
                "float64 x\nfloat64 y\nfloat64 z\nfloat64 w\n",
            ),
            (
                "geometry_msgs/Transform",
                "Vector3 translation\nQuaternion rotation\n",
            ),
            (
                "sensor_msgs/Odd",
                "std_msgs/Header header\ngeometry_msgs/Transform[] t\nbuiltin_interfaces/Time t2\n",
            ),
        ])
    }

    #[test]
    fn dependencies_depth_first_sorted_once() {
        let r = registry();
        let order: Vec<String> = r
            .dependency_order(&TypeName::msg("sensor_msgs", "Odd"))
            .unwrap()
            .iter()
            .map(|s| s.name.short_name())
            .collect();
        assert_eq!(
            order,
            [
                "sensor_msgs/Odd",
                "builtin_interfaces/Time",
                "geometry_msgs/Transform",
                "geometry_msgs/Quaternion",
                "geometry_msgs/Vector3",
                "std_msgs/Header"
            ]
        );
    }

    #[test]
    fn schema_text_round_trips() {
        let r = registry();
        let root = TypeName::msg("sensor_msgs", "Odd");
        let text = r.schema_text(&root).unwrap();
        assert!(text.contains("\n\n================================================================================\nMSG: std_msgs/Header\n"));
        let back = Registry::from_schema(&root, &text).unwrap();
        assert_eq!(back.schema_text(&root).unwrap(), text);
    }

    #[test]
    fn missing_dependency_is_named() {
        let root = TypeName::msg("p", "A");
        let err = Registry::from_schema(&root, "p/B b\n").unwrap_err();
        assert!(err.to_string().contains("p/msg/B"), "{err}");
        let text = format!("int32 a\n{SEPARATOR}\nint32 b\n");
        assert!(matches!(
            Registry::from_schema(&root, &text),
            Err(SchemaError::BadSection { index: 1 })
        ));
    }
}
