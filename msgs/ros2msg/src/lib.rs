//! ROS 2 message definitions, as text and as data.
//!
//! - [`parse`]: the `.msg` / `.action` grammar (fields, arrays, bounds, constants, defaults).
//! - [`Registry`]: a set of message specs, built from `.msg` files or from a rosbag2
//!   `ros2msg` schema text, that composes the full schema text rosbag2 writes.
//! - [`dynamic`]: decode and encode CDR payloads of any type known to a registry into a
//!   [`Value`] tree, through the same `cdr-encoding` layer the typed messages use.
//! - [`cdr`]: the 4-byte encapsulation header shared by all payloads.

pub mod cdr;
pub mod dynamic;
mod parse;
mod registry;
mod value;

pub use parse::{
    parse_action, parse_msg, ArrayKind, BaseType, Constant, Field, FieldType, MsgSpec, Primitive,
};
pub use registry::{Registry, SchemaError};
pub use value::Value;

use std::fmt;

/// A fully qualified ROS 2 interface name: package, kind (`msg` or `action`), type name.
///
/// Action parts are messages named like `Grasp_Goal` in the `action` namespace.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct TypeName {
    pub package: String,
    pub kind: String,
    pub name: String,
}

impl TypeName {
    pub fn msg(package: &str, name: &str) -> Self {
        Self {
            package: package.into(),
            kind: "msg".into(),
            name: name.into(),
        }
    }

    /// Parses `pkg/msg/Type`, `pkg/action/Type` or the short `pkg/Type` (taken as `msg`).
    pub fn parse(text: &str) -> Result<Self, ParseError> {
        let parts: Vec<&str> = text.trim().split('/').collect();
        let ok =
            |s: &&str| !s.is_empty() && s.chars().all(|c| c.is_ascii_alphanumeric() || c == '_');
        match parts.as_slice() {
            [p, n] if ok(p) && ok(n) => Ok(Self::msg(p, n)),
            [p, k, n] if ok(p) && ok(n) && matches!(*k, "msg" | "action" | "srv") => Ok(Self {
                package: (*p).into(),
                kind: (*k).into(),
                name: (*n).into(),
            }),
            _ => Err(ParseError::new(
                0,
                format!("'{text}' is not a type name like pkg/msg/Type"),
            )),
        }
    }

    /// `sensor_msgs/msg/Image`: the name in bags, `ros2 topic` and schemas.
    pub fn ros_name(&self) -> String {
        format!("{}/{}/{}", self.package, self.kind, self.name)
    }

    /// `sensor_msgs/Image`: the name after `MSG:` in a composed schema (action parts keep
    /// their `action/` so they cannot collide with a message).
    pub fn short_name(&self) -> String {
        if self.kind == "msg" {
            format!("{}/{}", self.package, self.name)
        } else {
            self.ros_name()
        }
    }

    /// `sensor_msgs::msg::dds_::Image_`: the DDS type name ROS 2 RMWs register.
    pub fn dds_name(&self) -> String {
        format!("{}::{}::dds_::{}_", self.package, self.kind, self.name)
    }
}

impl fmt::Display for TypeName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.ros_name())
    }
}

/// A `.msg` text that does not follow the grammar.
#[derive(Debug, Clone, thiserror::Error)]
#[error("line {line}: {message}")]
pub struct ParseError {
    /// 1-based line in the text that failed (0 when not tied to a line).
    pub line: usize,
    pub message: String,
}

impl ParseError {
    pub(crate) fn new(line: usize, message: impl Into<String>) -> Self {
        Self {
            line,
            message: message.into(),
        }
    }
}
