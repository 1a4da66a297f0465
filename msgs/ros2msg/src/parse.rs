//! The `.msg` grammar: one field or constant per line, `#` comments.
//!
//! ```text
//! std_msgs/Header header        # a nested message (same-package types may omit `pkg/`)
//! float64[9] k                  # fixed-size array
//! string<=8[<=3] names          # bounded string in a bounded sequence
//! uint8 ARROW=0                 # a constant
//! int32 count 5                 # a field with a default value
//! ```

use crate::{ParseError, TypeName};

/// A primitive ROS 2 type: its CDR size is its alignment.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Primitive {
    Bool,
    Byte,
    Char,
    Int8,
    UInt8,
    Int16,
    UInt16,
    Int32,
    UInt32,
    Int64,
    UInt64,
    Float32,
    Float64,
}

impl Primitive {
    pub fn from_name(name: &str) -> Option<Self> {
        Some(match name {
            "bool" => Self::Bool,
            "byte" => Self::Byte,
            "char" => Self::Char,
            "int8" => Self::Int8,
            "uint8" => Self::UInt8,
            "int16" => Self::Int16,
            "uint16" => Self::UInt16,
            "int32" => Self::Int32,
            "uint32" => Self::UInt32,
            "int64" => Self::Int64,
            "uint64" => Self::UInt64,
            "float32" => Self::Float32,
            "float64" => Self::Float64,
            _ => return None,
        })
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Bool => "bool",
            Self::Byte => "byte",
            Self::Char => "char",
            Self::Int8 => "int8",
            Self::UInt8 => "uint8",
            Self::Int16 => "int16",
            Self::UInt16 => "uint16",
            Self::Int32 => "int32",
            Self::UInt32 => "uint32",
            Self::Int64 => "int64",
            Self::UInt64 => "uint64",
            Self::Float32 => "float32",
            Self::Float64 => "float64",
        }
    }

    /// Its CDR size in bytes.
    pub fn size(self) -> usize {
        match self {
            Self::Bool | Self::Byte | Self::Char | Self::Int8 | Self::UInt8 => 1,
            Self::Int16 | Self::UInt16 => 2,
            Self::Int32 | Self::UInt32 | Self::Float32 => 4,
            Self::Int64 | Self::UInt64 | Self::Float64 => 8,
        }
    }

    /// One byte wide and unsigned: sequences of these are raw byte buffers.
    pub fn is_octet(self) -> bool {
        matches!(self, Self::Byte | Self::UInt8 | Self::Char)
    }
}

/// The element type of a field.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum BaseType {
    Primitive(Primitive),
    /// `string` or `string<=N`.
    String {
        bound: Option<usize>,
    },
    /// `wstring` or `wstring<=N` (UTF-16 code units on the wire).
    WString {
        bound: Option<usize>,
    },
    Message(TypeName),
}

/// Scalar, fixed array `T[N]`, bounded sequence `T[<=N]` or sequence `T[]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ArrayKind {
    Scalar,
    Fixed(usize),
    Bounded(usize),
    Unbounded,
}

#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct FieldType {
    pub base: BaseType,
    pub array: ArrayKind,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Field {
    pub name: String,
    pub ty: FieldType,
    /// The default value as written in the .msg, if any.
    pub default: Option<String>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Constant {
    pub name: String,
    pub ty: FieldType,
    /// The value as written (quotes removed for strings).
    pub value: String,
}

/// One message type: its name, fields in wire order, constants, and the text it came from.
#[derive(Debug, Clone, PartialEq)]
pub struct MsgSpec {
    pub name: TypeName,
    pub fields: Vec<Field>,
    pub constants: Vec<Constant>,
    /// The definition text, as given (comments included), ending in a newline.
    pub text: String,
}

/// Parses the text of `name` (e.g. `sensor_msgs/msg/Image`).
pub fn parse_msg(name: &TypeName, text: &str) -> Result<MsgSpec, ParseError> {
    let mut fields = Vec::new();
    let mut constants = Vec::new();
    for (index, raw) in text.lines().enumerate() {
        let line_no = index + 1;
        let err = |m: String| ParseError::new(line_no, m);
        let line = raw.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let (type_text, rest) = split_first_token(line);
        let ty = parse_field_type(type_text, &name.package).map_err(err)?;
        let rest = rest.trim_start();
        // `NAME=value` (spaces around `=` allowed) is a constant; `name [default]` a field.
        let ident_end = rest
            .find(|c: char| !(c.is_ascii_alphanumeric() || c == '_'))
            .unwrap_or(rest.len());
        let ident = &rest[..ident_end];
        if ident.is_empty() || !ident.starts_with(|c: char| c.is_ascii_alphabetic()) {
            return Err(err(format!(
                "expected a field name after '{type_text}', found '{rest}'"
            )));
        }
        let after = rest[ident_end..].trim_start();
        let is_string = matches!(ty.base, BaseType::String { .. } | BaseType::WString { .. });
        if let Some(value) = after.strip_prefix('=') {
            if ty.array != ArrayKind::Scalar || matches!(ty.base, BaseType::Message(_)) {
                return Err(err(format!(
                    "constant {ident} must be a primitive or string scalar"
                )));
            }
            let value = literal(value, is_string);
            constants.push(Constant {
                name: ident.to_string(),
                ty,
                value,
            });
        } else {
            let default = literal(after, is_string);
            if !default.is_empty() && matches!(ty.base, BaseType::Message(_)) {
                return Err(err(format!(
                    "field {ident} of message type cannot have a default"
                )));
            }
            let default =
                (!default.is_empty() || after.starts_with(['"', '\''])).then_some(default);
            fields.push(Field {
                name: ident.to_string(),
                ty,
                default,
            });
        }
    }
    let mut text = text.to_string();
    if !text.ends_with('\n') {
        text.push('\n');
    }
    Ok(MsgSpec {
        name: name.clone(),
        fields,
        constants,
        text,
    })
}

/// Parses an `.action` text into its Goal, Result and Feedback messages
/// (`pkg/action/Name_Goal`, `_Result`, `_Feedback`).
pub fn parse_action(package: &str, name: &str, text: &str) -> Result<[MsgSpec; 3], ParseError> {
    let mut parts: Vec<String> = vec![String::new()];
    for line in text.lines() {
        if line.trim() == "---" {
            parts.push(String::new());
        } else {
            let part = parts.last_mut().expect("parts starts non-empty");
            part.push_str(line);
            part.push('\n');
        }
    }
    let [goal, result, feedback]: [String; 3] = parts.try_into().map_err(|p: Vec<String>| {
        ParseError::new(
            0,
            format!(
                "an action has 3 parts separated by '---', found {}",
                p.len()
            ),
        )
    })?;
    let part = |suffix: &str, text: &str| {
        let type_name = TypeName {
            package: package.into(),
            kind: "action".into(),
            name: format!("{name}_{suffix}"),
        };
        parse_msg(&type_name, text)
    };
    Ok([
        part("Goal", &goal)?,
        part("Result", &result)?,
        part("Feedback", &feedback)?,
    ])
}

fn split_first_token(line: &str) -> (&str, &str) {
    match line.find(char::is_whitespace) {
        Some(i) => (&line[..i], &line[i..]),
        None => (line, ""),
    }
}

/// A default or constant value: strings keep everything up to a closing quote (or the
/// line end), other types stop at a comment.
fn literal(text: &str, is_string: bool) -> String {
    let text = text.trim();
    if is_string {
        if let Some(q) = text.chars().next().filter(|c| *c == '"' || *c == '\'') {
            if let Some(end) = text[1..].find(q) {
                return text[1..1 + end].to_string();
            }
        }
        if text.starts_with('[') {
            return text
                .split('#')
                .next()
                .unwrap_or_default()
                .trim()
                .to_string();
        }
        return text.to_string();
    }
    text.split('#')
        .next()
        .unwrap_or_default()
        .trim()
        .to_string()
}

fn parse_bound(text: &str) -> Result<usize, String> {
    text.trim()
        .parse::<usize>()
        .map_err(|_| format!("'{text}' is not a valid size"))
}

pub(crate) fn parse_field_type(text: &str, package: &str) -> Result<FieldType, String> {
    let (base_text, array) = match text.find('[') {
        Some(open) => {
            let inner = text[open + 1..]
                .strip_suffix(']')
                .ok_or_else(|| format!("'{text}': array brackets must close at the end"))?;
            let array = if inner.is_empty() {
                ArrayKind::Unbounded
            } else if let Some(n) = inner.strip_prefix("<=") {
                ArrayKind::Bounded(parse_bound(n)?)
            } else {
                // A zero-length array has no size on the wire: a sequence of them would
                // decode forever from a few bytes (rosidl refuses it too).
                match parse_bound(inner)? {
                    0 => {
                        return Err(format!(
                            "'{text}': a fixed array needs at least one element"
                        ))
                    }
                    n => ArrayKind::Fixed(n),
                }
            };
            (&text[..open], array)
        }
        None => (text, ArrayKind::Scalar),
    };
    let (base_name, string_bound) = match base_text.split_once("<=") {
        Some((b, n)) => (b, Some(parse_bound(n)?)),
        None => (base_text, None),
    };
    let base = match base_name {
        "string" => BaseType::String {
            bound: string_bound,
        },
        "wstring" => BaseType::WString {
            bound: string_bound,
        },
        _ if string_bound.is_some() => {
            return Err(format!("'{text}': only strings take a '<=' bound"))
        }
        // ROS 1 spellings that still show up in hand-written schemas.
        "time" => BaseType::Message(TypeName::msg("builtin_interfaces", "Time")),
        "duration" => BaseType::Message(TypeName::msg("builtin_interfaces", "Duration")),
        "Header" if package != "std_msgs" => BaseType::Message(TypeName::msg("std_msgs", "Header")),
        name => match Primitive::from_name(name) {
            Some(p) => BaseType::Primitive(p),
            None => {
                let type_name = match name.split('/').collect::<Vec<_>>().as_slice() {
                    [t] => TypeName::msg(package, t),
                    [p, t] => TypeName::msg(p, t),
                    [p, "msg", t] => TypeName::msg(p, t),
                    _ => {
                        return Err(format!(
                            "'{name}' is not a type (expected a primitive or pkg/Type)"
                        ))
                    }
                };
                let valid = |s: &str| {
                    !s.is_empty() && s.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
                };
                if !valid(&type_name.package) || !valid(&type_name.name) {
                    return Err(format!("'{name}' is not a valid type name"));
                }
                BaseType::Message(type_name)
            }
        },
    };
    Ok(FieldType { base, array })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> MsgSpec {
        parse_msg(&TypeName::msg("pkg", "T"), text).unwrap()
    }

    #[test]
    fn fields_arrays_bounds_and_constants() {
        let spec = parse(
            "# comment\nstd_msgs/Header header\nfloat64[9] k # trailing\nstring<=8[<=3] names\n\
             uint8 ARROW = 0\nstring GREETING=\"hi # there\"\nint32 count 5\nPoint p\nbyte[] data\n",
        );
        let names: Vec<_> = spec.fields.iter().map(|f| f.name.as_str()).collect();
        assert_eq!(names, ["header", "k", "names", "count", "p", "data"]);
        assert_eq!(
            spec.fields[0].ty.base,
            BaseType::Message(TypeName::msg("std_msgs", "Header"))
        );
        assert_eq!(spec.fields[1].ty.array, ArrayKind::Fixed(9));
        assert_eq!(
            spec.fields[2].ty,
            FieldType {
                base: BaseType::String { bound: Some(8) },
                array: ArrayKind::Bounded(3)
            }
        );
        assert_eq!(spec.fields[3].default.as_deref(), Some("5"));
        assert_eq!(
            spec.fields[4].ty.base,
            BaseType::Message(TypeName::msg("pkg", "Point"))
        );
        assert_eq!(spec.constants.len(), 2);
        assert_eq!(spec.constants[0].value, "0");
        assert_eq!(spec.constants[1].value, "hi # there");
    }

    #[test]
    fn array_defaults_survive() {
        let spec = parse("int32[3] v [0, 1, -2]\nstring[2] s [\"\", \"x\"]\n");
        assert_eq!(spec.fields[0].default.as_deref(), Some("[0, 1, -2]"));
        assert_eq!(spec.fields[1].default.as_deref(), Some("[\"\", \"x\"]"));
    }

    #[test]
    fn rejects_what_ros_rejects() {
        for bad in [
            "int32[3 x",
            "float64<=3 x",
            "a/b/c/d x",
            "int32",
            "int32 3x",
            "std_msgs/Header h 5",
        ] {
            assert!(
                parse_msg(&TypeName::msg("pkg", "T"), bad).is_err(),
                "{bad} should fail"
            );
        }
    }

    #[test]
    fn actions_split_in_three() {
        let [g, r, f] = parse_action(
            "franka_msgs",
            "Grasp",
            "float64 width\nGraspEpsilon epsilon\n---\nbool success\n---\nfloat64 current_width\n",
        )
        .unwrap();
        assert_eq!(g.name.ros_name(), "franka_msgs/action/Grasp_Goal");
        assert_eq!(
            g.fields[1].ty.base,
            BaseType::Message(TypeName::msg("franka_msgs", "GraspEpsilon"))
        );
        assert_eq!(r.fields[0].name, "success");
        assert_eq!(f.name.name, "Grasp_Feedback");
        assert!(parse_action("p", "A", "int32 a\n---\nint32 b\n").is_err());
    }
}
