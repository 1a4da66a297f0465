//! A decoded message of any type, as a tree.

use serde_json::{json, Map, Number};

/// One value of a ROS 2 message; structs keep their fields in definition order.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    Bool(bool),
    Int(i64),
    UInt(u64),
    Float32(f32),
    Float64(f64),
    String(String),
    /// A `uint8`/`byte`/`char` array or sequence, kept as raw bytes.
    Bytes(Vec<u8>),
    Array(Vec<Value>),
    Struct(Vec<(String, Value)>),
}

impl Value {
    /// The field `name` of a struct value.
    pub fn field(&self, name: &str) -> Option<&Value> {
        match self {
            Value::Struct(fields) => fields.iter().find(|(n, _)| n == name).map(|(_, v)| v),
            _ => None,
        }
    }

    /// JSON with field names as in the .msg. Non-finite floats become the strings `"nan"`,
    /// `"inf"`, `"-inf"` (JSON has no such numbers). Byte arrays longer than
    /// `bytes_limit` are summarised as `"<N bytes>"`.
    pub fn to_json(&self, bytes_limit: Option<usize>) -> serde_json::Value {
        match self {
            Value::Bool(b) => json!(b),
            Value::Int(i) => json!(i),
            Value::UInt(u) => json!(u),
            Value::Float32(f) => float_json(f64::from(*f)),
            Value::Float64(f) => float_json(*f),
            Value::String(s) => json!(s),
            Value::Bytes(b) => match bytes_limit {
                Some(limit) if b.len() > limit => json!(format!("<{} bytes>", b.len())),
                _ => json!(b),
            },
            Value::Array(items) => items.iter().map(|v| v.to_json(bytes_limit)).collect(),
            Value::Struct(fields) => {
                let mut map = Map::new();
                for (name, value) in fields {
                    map.insert(name.clone(), value.to_json(bytes_limit));
                }
                serde_json::Value::Object(map)
            }
        }
    }

    /// A value from JSON (or YAML turned into JSON) to be encoded against a schema; the
    /// schema decides the exact types when encoding.
    pub fn from_json(json: &serde_json::Value) -> Value {
        match json {
            serde_json::Value::Null => Value::Struct(Vec::new()),
            serde_json::Value::Bool(b) => Value::Bool(*b),
            serde_json::Value::Number(n) => number_value(n),
            serde_json::Value::String(s) => Value::String(s.clone()),
            serde_json::Value::Array(items) => {
                Value::Array(items.iter().map(Value::from_json).collect())
            }
            serde_json::Value::Object(map) => Value::Struct(
                map.iter()
                    .map(|(k, v)| (k.clone(), Value::from_json(v)))
                    .collect(),
            ),
        }
    }
}

fn float_json(f: f64) -> serde_json::Value {
    if f.is_nan() {
        json!("nan")
    } else if f.is_infinite() {
        json!(if f > 0.0 { "inf" } else { "-inf" })
    } else {
        json!(f)
    }
}

fn number_value(n: &Number) -> Value {
    if let Some(u) = n.as_u64() {
        Value::UInt(u)
    } else if let Some(i) = n.as_i64() {
        Value::Int(i)
    } else {
        Value::Float64(n.as_f64().unwrap_or(f64::NAN))
    }
}
