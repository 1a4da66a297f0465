//! Schema-driven CDR: decode any payload into a [`Value`] and encode a [`Value`] back,
//! knowing only the message definitions. Both directions run through `cdr-encoding`,
//! the same serializer the typed messages use, so alignment rules live in one place.

use std::fmt;

use byteorder::{BigEndian, LittleEndian};
use cdr_encoding::CdrDeserializer;
use serde::de::{self, DeserializeSeed, SeqAccess, Visitor};
use serde::ser::{self, Serialize, SerializeSeq, SerializeTuple};

use crate::cdr::{split_header, ByteOrder, EncapsulationError, CDR_LE_HEADER};
use crate::{ArrayKind, BaseType, FieldType, MsgSpec, Primitive, Registry, TypeName, Value};

#[derive(Debug, thiserror::Error)]
pub enum DynamicError {
    #[error(transparent)]
    Encapsulation(#[from] EncapsulationError),
    #[error("type {0} is not in the schema")]
    UnknownType(String),
    #[error("{type_name}: {message}")]
    Cdr { type_name: String, message: String },
}

/// A decoded payload and how many body bytes it used (real bags sometimes carry
/// trailing bytes after the last field; they are allowed and reported here).
#[derive(Debug, Clone, PartialEq)]
pub struct Decoded {
    pub value: Value,
    pub body_len: usize,
    pub consumed: usize,
}

/// Decodes a full payload (encapsulation header included) of type `root`.
pub fn decode(
    registry: &Registry,
    root: &TypeName,
    payload: &[u8],
) -> Result<Decoded, DynamicError> {
    let spec = registry
        .get(root)
        .ok_or_else(|| DynamicError::UnknownType(root.ros_name()))?;
    let (order, body) = split_header(payload)?;
    let ctx = DecodeContext {
        registry,
        values: std::cell::Cell::new(0),
    };
    let seed = MessageSeed {
        ctx: &ctx,
        spec,
        depth: 0,
    };
    let result = match order {
        ByteOrder::Little => decode_body::<LittleEndian>(body, seed),
        ByteOrder::Big => decode_body::<BigEndian>(body, seed),
    };
    let (value, consumed) = result.map_err(|e| DynamicError::Cdr {
        type_name: root.ros_name(),
        message: e.to_string(),
    })?;
    Ok(Decoded {
        value,
        body_len: body.len(),
        consumed,
    })
}

/// Encodes `value` as a little-endian payload of type `root`, header included. Struct
/// fields missing from `value` take their zero value; unknown fields are an error.
pub fn encode(
    registry: &Registry,
    root: &TypeName,
    value: &Value,
) -> Result<Vec<u8>, DynamicError> {
    let spec = registry
        .get(root)
        .ok_or_else(|| DynamicError::UnknownType(root.ros_name()))?;
    let mut out = CDR_LE_HEADER.to_vec();
    let body = cdr_encoding::to_vec::<_, LittleEndian>(&EncodeMessage {
        registry,
        spec,
        value: Some(value),
        depth: 0,
    })
    .map_err(|e| DynamicError::Cdr {
        type_name: root.ros_name(),
        message: e.to_string(),
    })?;
    out.extend_from_slice(&body);
    Ok(out)
}

fn decode_body<BO: byteorder::ByteOrder>(
    body: &[u8],
    seed: MessageSeed<'_>,
) -> cdr_encoding::Result<(Value, usize)> {
    let mut deserializer = CdrDeserializer::<BO>::new(body);
    let value = seed.deserialize(&mut deserializer)?;
    Ok((value, deserializer.bytes_consumed()))
}

const MAX_DEPTH: usize = 64;

/// The one field rosidl gives a message without fields.
pub const EMPTY_PLACEHOLDER: &str = "structure_needs_at_least_one_member";

fn lookup<'a, E: de::Error>(
    registry: &'a Registry,
    name: &TypeName,
    depth: usize,
) -> Result<&'a MsgSpec, E> {
    if depth > MAX_DEPTH {
        return Err(E::custom(format!(
            "nesting deeper than {MAX_DEPTH} at {name}"
        )));
    }
    registry
        .get(name)
        .ok_or_else(|| E::custom(format!("type {name} is not in the schema")))
}

// ---------------------------------------------------------------------------------------
// Decoding

/// What every decoding step checks against: at most [`MAX_VALUES`] values in all. (Every
/// element takes at least one byte, zero-size types being refused when parsed, so a
/// corrupt count runs out of payload after as many elements as the payload has bytes.)
struct DecodeContext<'a> {
    registry: &'a Registry,
    values: std::cell::Cell<usize>,
}

/// Values one message may decode to (a 16 M-element sequence of bytes is one value).
pub const MAX_VALUES: usize = 1 << 24;

struct MessageSeed<'a> {
    ctx: &'a DecodeContext<'a>,
    spec: &'a MsgSpec,
    depth: usize,
}

impl<'de> DeserializeSeed<'de> for MessageSeed<'_> {
    type Value = Value;

    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> Result<Value, D::Error> {
        if self.spec.fields.is_empty() {
            // An empty message carries one placeholder octet on the wire; rclpy shows it
            // as a field, so do we.
            let placeholder = d.deserialize_u8(PrimitiveVisitor(Primitive::UInt8))?;
            return Ok(Value::Struct(vec![(
                EMPTY_PLACEHOLDER.to_string(),
                placeholder,
            )]));
        }
        d.deserialize_tuple(self.spec.fields.len(), self)
    }
}

impl<'de> Visitor<'de> for MessageSeed<'_> {
    type Value = Value;

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        write!(f, "{}", self.spec.name)
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Value, A::Error> {
        let mut fields = Vec::with_capacity(self.spec.fields.len());
        for field in &self.spec.fields {
            let seed = FieldSeed {
                ctx: self.ctx,
                ty: &field.ty,
                depth: self.depth,
            };
            let value = seq
                .next_element_seed(seed)
                .map_err(|e| de::Error::custom(format!("field {}: {e}", field.name)))?
                .ok_or_else(|| de::Error::custom(format!("field {}: missing", field.name)))?;
            fields.push((field.name.clone(), value));
        }
        Ok(Value::Struct(fields))
    }
}

struct FieldSeed<'a> {
    ctx: &'a DecodeContext<'a>,
    ty: &'a FieldType,
    depth: usize,
}

impl<'de> DeserializeSeed<'de> for FieldSeed<'_> {
    type Value = Value;

    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> Result<Value, D::Error> {
        let element = ElementSeed {
            ctx: self.ctx,
            base: &self.ty.base,
            depth: self.depth,
        };
        let octets = matches!(self.ty.base, BaseType::Primitive(p) if p.is_octet());
        match self.ty.array {
            ArrayKind::Scalar => element.deserialize(d),
            ArrayKind::Fixed(n) if octets => d.deserialize_tuple(n, OctetArrayVisitor(n, None)),
            ArrayKind::Fixed(n) => d.deserialize_tuple(
                n,
                ArrayVisitor {
                    element,
                    len: Some(n),
                    bound: None,
                },
            ),
            ArrayKind::Bounded(b) if octets => d.deserialize_bytes(OctetArrayVisitor(0, Some(b))),
            ArrayKind::Unbounded if octets => d.deserialize_bytes(OctetArrayVisitor(0, None)),
            ArrayKind::Bounded(b) => d.deserialize_seq(ArrayVisitor {
                element,
                len: None,
                bound: Some(b),
            }),
            ArrayKind::Unbounded => d.deserialize_seq(ArrayVisitor {
                element,
                len: None,
                bound: None,
            }),
        }
    }
}

#[derive(Clone, Copy)]
struct ElementSeed<'a> {
    ctx: &'a DecodeContext<'a>,
    base: &'a BaseType,
    depth: usize,
}

impl<'de> DeserializeSeed<'de> for ElementSeed<'_> {
    type Value = Value;

    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> Result<Value, D::Error> {
        let values = self.ctx.values.get() + 1;
        if values > MAX_VALUES {
            return Err(de::Error::custom(format!(
                "more than {MAX_VALUES} values in one message"
            )));
        }
        self.ctx.values.set(values);
        match self.base {
            BaseType::Primitive(p) => {
                let v = PrimitiveVisitor(*p);
                match p {
                    Primitive::Bool => d.deserialize_bool(v),
                    Primitive::Byte | Primitive::Char | Primitive::UInt8 => d.deserialize_u8(v),
                    Primitive::Int8 => d.deserialize_i8(v),
                    Primitive::Int16 => d.deserialize_i16(v),
                    Primitive::UInt16 => d.deserialize_u16(v),
                    Primitive::Int32 => d.deserialize_i32(v),
                    Primitive::UInt32 => d.deserialize_u32(v),
                    Primitive::Int64 => d.deserialize_i64(v),
                    Primitive::UInt64 => d.deserialize_u64(v),
                    Primitive::Float32 => d.deserialize_f32(v),
                    Primitive::Float64 => d.deserialize_f64(v),
                }
            }
            BaseType::String { .. } => d.deserialize_string(StringVisitor),
            BaseType::WString { .. } => Err(de::Error::custom("wstring fields are not supported")),
            BaseType::Message(name) => {
                let spec = lookup(self.ctx.registry, name, self.depth + 1)?;
                MessageSeed {
                    ctx: self.ctx,
                    spec,
                    depth: self.depth + 1,
                }
                .deserialize(d)
            }
        }
    }
}

struct ArrayVisitor<'a> {
    element: ElementSeed<'a>,
    len: Option<usize>,
    /// `T[<=N]`: at most N elements.
    bound: Option<usize>,
}

impl<'de> Visitor<'de> for ArrayVisitor<'_> {
    type Value = Value;

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("an array")
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Value, A::Error> {
        // Cap the pre-allocation: a corrupt length must not reserve gigabytes.
        let hint = self.len.or(seq.size_hint()).unwrap_or(0).min(4096);
        let mut items = Vec::with_capacity(hint);
        while let Some(v) = seq.next_element_seed(self.element)? {
            items.push(v);
            check_count(items.len(), self.bound)?;
        }
        Ok(Value::Array(items))
    }
}

/// Bytes: (fixed length, `[<=N]` bound).
struct OctetArrayVisitor(usize, Option<usize>);

impl<'de> Visitor<'de> for OctetArrayVisitor {
    type Value = Value;

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("bytes")
    }

    fn visit_bytes<E: de::Error>(self, v: &[u8]) -> Result<Value, E> {
        check_count(v.len(), self.1)?;
        Ok(Value::Bytes(v.to_vec()))
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Value, A::Error> {
        let mut bytes = Vec::with_capacity(self.0.min(4096));
        while let Some(b) = seq.next_element::<u8>()? {
            bytes.push(b);
        }
        Ok(Value::Bytes(bytes))
    }
}

fn check_count<E: de::Error>(count: usize, bound: Option<usize>) -> Result<(), E> {
    match bound {
        Some(b) if count > b => Err(E::custom(format!(
            "{count} or more elements in a sequence bounded to {b}"
        ))),
        _ => Ok(()),
    }
}

struct StringVisitor;

impl<'de> Visitor<'de> for StringVisitor {
    type Value = Value;

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("a string")
    }

    fn visit_str<E: de::Error>(self, v: &str) -> Result<Value, E> {
        Ok(Value::String(v.to_string()))
    }
}

struct PrimitiveVisitor(Primitive);

impl<'de> Visitor<'de> for PrimitiveVisitor {
    type Value = Value;

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str(self.0.name())
    }

    fn visit_bool<E: de::Error>(self, v: bool) -> Result<Value, E> {
        Ok(Value::Bool(v))
    }
    fn visit_i8<E: de::Error>(self, v: i8) -> Result<Value, E> {
        Ok(Value::Int(v.into()))
    }
    fn visit_i16<E: de::Error>(self, v: i16) -> Result<Value, E> {
        Ok(Value::Int(v.into()))
    }
    fn visit_i32<E: de::Error>(self, v: i32) -> Result<Value, E> {
        Ok(Value::Int(v.into()))
    }
    fn visit_i64<E: de::Error>(self, v: i64) -> Result<Value, E> {
        Ok(Value::Int(v))
    }
    fn visit_u8<E: de::Error>(self, v: u8) -> Result<Value, E> {
        Ok(Value::UInt(v.into()))
    }
    fn visit_u16<E: de::Error>(self, v: u16) -> Result<Value, E> {
        Ok(Value::UInt(v.into()))
    }
    fn visit_u32<E: de::Error>(self, v: u32) -> Result<Value, E> {
        Ok(Value::UInt(v.into()))
    }
    fn visit_u64<E: de::Error>(self, v: u64) -> Result<Value, E> {
        Ok(Value::UInt(v))
    }
    fn visit_f32<E: de::Error>(self, v: f32) -> Result<Value, E> {
        Ok(Value::Float32(v))
    }
    fn visit_f64<E: de::Error>(self, v: f64) -> Result<Value, E> {
        Ok(Value::Float64(v))
    }
}

// ---------------------------------------------------------------------------------------
// Encoding

struct EncodeMessage<'a> {
    registry: &'a Registry,
    spec: &'a MsgSpec,
    /// `None` encodes the zero value.
    value: Option<&'a Value>,
    depth: usize,
}

impl Serialize for EncodeMessage<'_> {
    fn serialize<S: ser::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let fields = match self.value {
            None => &[][..],
            Some(Value::Struct(fields)) => fields.as_slice(),
            Some(other) => {
                return Err(ser::Error::custom(format!(
                    "{}: expected a struct, got {other:?}",
                    self.spec.name
                )))
            }
        };
        if self.spec.fields.is_empty() {
            let placeholder = match fields {
                [] => 0,
                [(name, v)] if name == EMPTY_PLACEHOLDER => {
                    as_u64(v).and_then(|u| u8::try_from(u).ok()).unwrap_or(0)
                }
                _ => {
                    return Err(ser::Error::custom(format!(
                        "{} has no fields",
                        self.spec.name
                    )))
                }
            };
            return s.serialize_u8(placeholder);
        }
        for (name, _) in fields {
            if !self.spec.fields.iter().any(|f| &f.name == name) {
                return Err(ser::Error::custom(format!(
                    "{} has no field '{name}'",
                    self.spec.name
                )));
            }
        }
        let mut tuple = s.serialize_tuple(self.spec.fields.len())?;
        for field in &self.spec.fields {
            let value = fields
                .iter()
                .find(|(n, _)| n == &field.name)
                .map(|(_, v)| v);
            tuple.serialize_element(&EncodeField {
                registry: self.registry,
                ty: &field.ty,
                value,
                depth: self.depth,
                name: &field.name,
            })?;
        }
        tuple.end()
    }
}

struct EncodeField<'a> {
    registry: &'a Registry,
    ty: &'a FieldType,
    value: Option<&'a Value>,
    depth: usize,
    name: &'a str,
}

impl<'a> Serialize for EncodeField<'a> {
    fn serialize<S: ser::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let err = |m: String| ser::Error::custom(format!("field {}: {m}", self.name));
        let element = |value: Option<&'a Value>| EncodeElement {
            registry: self.registry,
            base: &self.ty.base,
            value,
            depth: self.depth,
        };
        let octets = matches!(self.ty.base, BaseType::Primitive(p) if p.is_octet());
        if self.ty.array == ArrayKind::Scalar {
            return element(self.value)
                .serialize(s)
                .map_err(|e| err(e.to_string()));
        }
        let items: Vec<Option<&Value>> = match self.value {
            None => Vec::new(),
            Some(Value::Array(items)) => items.iter().map(Some).collect(),
            Some(Value::Bytes(_)) => Vec::new(),
            Some(other) => return Err(err(format!("expected an array, got {other:?}"))),
        };
        let bytes: Option<Vec<u8>> = match self.value {
            Some(Value::Bytes(b)) if octets => Some(b.clone()),
            Some(Value::Bytes(_)) => {
                return Err(err("a byte string fits only uint8/byte/char arrays".into()))
            }
            _ => None,
        };
        let len = bytes.as_ref().map_or(items.len(), Vec::len);
        match self.ty.array {
            ArrayKind::Scalar => unreachable!("handled above"),
            ArrayKind::Fixed(n) => {
                if self.value.is_some() && len != n {
                    return Err(err(format!("fixed array of {n} elements given {len}")));
                }
                let mut tuple = s.serialize_tuple(n)?;
                for i in 0..n {
                    match &bytes {
                        Some(b) => tuple.serialize_element(&b[i])?,
                        None => {
                            tuple.serialize_element(&element(items.get(i).copied().flatten()))?
                        }
                    }
                }
                tuple.end()
            }
            ArrayKind::Bounded(_) | ArrayKind::Unbounded => {
                if let ArrayKind::Bounded(bound) = self.ty.array {
                    if len > bound {
                        return Err(err(format!(
                            "sequence bounded to {bound} elements given {len}"
                        )));
                    }
                }
                if octets {
                    let raw = match bytes {
                        Some(b) => b,
                        None => items
                            .iter()
                            .map(|v| match v.map(as_u64) {
                                Some(Some(u)) if u <= 255 => Ok(u as u8),
                                _ => {
                                    Err(err(format!("byte values are integers 0..=255, got {v:?}")))
                                }
                            })
                            .collect::<Result<Vec<u8>, S::Error>>()?,
                    };
                    return s.serialize_bytes(&raw);
                }
                let mut seq = s.serialize_seq(Some(len))?;
                for item in &items {
                    seq.serialize_element(&element(*item))?;
                }
                seq.end()
            }
        }
    }
}

struct EncodeElement<'a> {
    registry: &'a Registry,
    base: &'a BaseType,
    value: Option<&'a Value>,
    depth: usize,
}

fn as_u64(v: &Value) -> Option<u64> {
    match v {
        Value::UInt(u) => Some(*u),
        Value::Int(i) => u64::try_from(*i).ok(),
        Value::Bool(b) => Some(u64::from(*b)),
        Value::Float64(f) if f.fract() == 0.0 && *f >= 0.0 => Some(*f as u64),
        _ => None,
    }
}

fn as_i64(v: &Value) -> Option<i64> {
    match v {
        Value::Int(i) => Some(*i),
        Value::UInt(u) => i64::try_from(*u).ok(),
        Value::Bool(b) => Some(i64::from(*b)),
        Value::Float64(f) if f.fract() == 0.0 => Some(*f as i64),
        _ => None,
    }
}

fn as_f64(v: &Value) -> Option<f64> {
    match v {
        Value::Float64(f) => Some(*f),
        Value::Float32(f) => Some(f64::from(*f)),
        Value::Int(i) => Some(*i as f64),
        Value::UInt(u) => Some(*u as f64),
        Value::String(s) => match s.as_str() {
            "nan" | "NaN" => Some(f64::NAN),
            "inf" | "Infinity" => Some(f64::INFINITY),
            "-inf" | "-Infinity" => Some(f64::NEG_INFINITY),
            _ => None,
        },
        _ => None,
    }
}

impl Serialize for EncodeElement<'_> {
    fn serialize<S: ser::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let bad = |what: &str| ser::Error::custom(format!("expected {what}, got {:?}", self.value));
        macro_rules! int {
            ($t:ty, $method:ident, $conv:ident) => {{
                let v = match self.value {
                    None => 0,
                    Some(v) => $conv(v)
                        .and_then(|x| <$t>::try_from(x).ok())
                        .ok_or_else(|| bad(stringify!($t)))?,
                };
                s.$method(v)
            }};
        }
        match self.base {
            BaseType::Primitive(p) => match p {
                Primitive::Bool => s.serialize_bool(match self.value {
                    None => false,
                    Some(Value::Bool(b)) => *b,
                    Some(v) => match as_u64(v) {
                        Some(0) => false,
                        Some(1) => true,
                        _ => return Err(bad("a bool")),
                    },
                }),
                Primitive::Byte | Primitive::Char | Primitive::UInt8 => {
                    int!(u8, serialize_u8, as_u64)
                }
                Primitive::UInt16 => int!(u16, serialize_u16, as_u64),
                Primitive::UInt32 => int!(u32, serialize_u32, as_u64),
                Primitive::UInt64 => int!(u64, serialize_u64, as_u64),
                Primitive::Int8 => int!(i8, serialize_i8, as_i64),
                Primitive::Int16 => int!(i16, serialize_i16, as_i64),
                Primitive::Int32 => int!(i32, serialize_i32, as_i64),
                Primitive::Int64 => int!(i64, serialize_i64, as_i64),
                Primitive::Float32 => s.serialize_f32(match self.value {
                    None => 0.0,
                    Some(Value::Float32(f)) => *f,
                    Some(v) => as_f64(v).ok_or_else(|| bad("a number"))? as f32,
                }),
                Primitive::Float64 => s.serialize_f64(match self.value {
                    None => 0.0,
                    Some(v) => as_f64(v).ok_or_else(|| bad("a number"))?,
                }),
            },
            BaseType::String { bound } => {
                let text = match self.value {
                    None => "",
                    Some(Value::String(t)) => t.as_str(),
                    Some(_) => return Err(bad("a string")),
                };
                if let Some(bound) = bound {
                    if text.len() > *bound {
                        return Err(ser::Error::custom(format!(
                            "string bounded to {bound} bytes given {}",
                            text.len()
                        )));
                    }
                }
                s.serialize_str(text)
            }
            BaseType::WString { .. } => Err(ser::Error::custom("wstring fields are not supported")),
            BaseType::Message(name) => {
                let spec = self
                    .registry
                    .get(name)
                    .filter(|_| self.depth < MAX_DEPTH)
                    .ok_or_else(|| {
                        ser::Error::custom(format!("type {name} is not in the schema"))
                    })?;
                EncodeMessage {
                    registry: self.registry,
                    spec,
                    value: self.value,
                    depth: self.depth + 1,
                }
                .serialize(s)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn registry() -> Registry {
        crate::registry::test_registry(&[
            ("p/Mixed", "std_msgs/Header header\nuint8 a\nfloat64 b\nbool[2] flags\nuint8[] data\nint16[<=3] small\nstring[] names\nuint8[4] quad\n"),
            ("p/Empty", ""),
        ])
    }

    #[test]
    fn round_trip_with_alignment() {
        let r = registry();
        let t = TypeName::msg("p", "Mixed");
        let json = serde_json::json!({
            "header": {"stamp": {"sec": -3, "nanosec": 7}, "frame_id": "cam"},
            "a": 9, "b": 1.5, "flags": [true, false], "data": [1, 2, 3], "small": [-1, 2],
            "names": ["é", ""], "quad": [1, 2, 3, 4]
        });
        let bytes = encode(&r, &t, &Value::from_json(&json)).unwrap();
        // header: sec(4) nanosec(4) len(4) "cam\0"(4) | a(1) pad(7) b(8) ...
        assert_eq!(&bytes[..4], &CDR_LE_HEADER);
        assert_eq!(bytes[4 + 16], 9);
        assert_eq!(&bytes[4 + 24..4 + 32], &1.5f64.to_le_bytes());
        let decoded = decode(&r, &t, &bytes).unwrap();
        assert_eq!(decoded.consumed, decoded.body_len);
        assert_eq!(decoded.value.to_json(None), json);
        assert_eq!(
            decoded.value.field("data"),
            Some(&Value::Bytes(vec![1, 2, 3]))
        );
    }

    #[test]
    fn empty_message_has_one_octet() {
        let r = registry();
        let t = TypeName::msg("p", "Empty");
        let bytes = encode(&r, &t, &Value::Struct(vec![])).unwrap();
        assert_eq!(bytes, [0, 1, 0, 0, 0]);
        let value = decode(&r, &t, &bytes).unwrap().value;
        assert_eq!(
            value,
            Value::Struct(vec![(EMPTY_PLACEHOLDER.into(), Value::UInt(0))])
        );
        assert_eq!(encode(&r, &t, &value).unwrap(), bytes);
    }

    #[test]
    fn truncated_and_invalid_input_is_an_error_naming_the_field() {
        let r = registry();
        let t = TypeName::msg("p", "Mixed");
        let bytes = encode(&r, &t, &Value::Struct(vec![])).unwrap();
        for cut in 4..bytes.len() {
            let err = decode(&r, &t, &bytes[..cut]).unwrap_err().to_string();
            assert!(err.contains("field"), "cut at {cut}: {err}");
        }
        let err = encode(
            &r,
            &t,
            &Value::from_json(&serde_json::json!({"small": [1, 2, 3, 4]})),
        )
        .unwrap_err();
        assert!(err.to_string().contains("bounded to 3"), "{err}");
        let err = encode(&r, &t, &Value::from_json(&serde_json::json!({"a": 256}))).unwrap_err();
        assert!(err.to_string().contains("field a"), "{err}");
        let err = encode(&r, &t, &Value::from_json(&serde_json::json!({"nope": 1}))).unwrap_err();
        assert!(err.to_string().contains("no field 'nope'"), "{err}");
    }

    #[test]
    fn hostile_counts_fail_at_once_without_allocating() {
        let r = crate::registry::test_registry(&[
            (
                "p/Points",
                "int32[] values\nstring[] names\np/Pair[] pairs\n",
            ),
            ("p/Pair", "float64 a\nfloat64 b\n"),
            ("p/Small", "int16[<=3] small\nuint8[<=2] bytes\n"),
        ]);
        let points = TypeName::msg("p", "Points");
        // A 4-billion-element sequence in a 12-byte body: every element takes a byte, so
        // it runs out of payload at once.
        for field in 0..3 {
            let mut body = vec![0u8; 12];
            body[4 * field..4 * field + 4].copy_from_slice(&u32::MAX.to_le_bytes());
            let payload = [&CDR_LE_HEADER[..], &body].concat();
            let started = std::time::Instant::now();
            let err = decode(&r, &points, &payload).unwrap_err().to_string();
            assert!(err.contains("end of input"), "field {field}: {err}");
            assert!(started.elapsed() < std::time::Duration::from_millis(100));
        }
        // Bounded sequences hold to their bound on decode too.
        let small = TypeName::msg("p", "Small");
        let mut body = 4u32.to_le_bytes().to_vec();
        body.extend([0u8; 8]);
        body.extend(0u32.to_le_bytes());
        let err = decode(&r, &small, &[&CDR_LE_HEADER[..], &body].concat())
            .unwrap_err()
            .to_string();
        assert!(err.contains("bounded to 3"), "{err}");
        let mut body = 0u32.to_le_bytes().to_vec();
        body.extend(3u32.to_le_bytes());
        body.extend([1, 2, 3]);
        let err = decode(&r, &small, &[&CDR_LE_HEADER[..], &body].concat())
            .unwrap_err()
            .to_string();
        assert!(err.contains("bounded to 2"), "{err}");
        // Zero-size element types never get into a schema.
        let mut zero = Registry::new();
        let err = zero
            .insert_text(&TypeName::msg("p", "Z"), "uint8[0] nothing\n")
            .unwrap_err();
        assert!(err.to_string().contains("at least one element"), "{err}");
    }

    #[test]
    fn trailing_bytes_are_tolerated_and_reported() {
        let r = registry();
        let t = TypeName::msg("builtin_interfaces", "Time");
        let d = decode(&r, &t, &[0, 1, 0, 0, 1, 0, 0, 0, 2, 0, 0, 0, 0xaa, 0xbb]).unwrap();
        assert_eq!((d.consumed, d.body_len), (8, 10));
        let be = decode(&r, &t, &[0, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 2]).unwrap();
        assert_eq!(be.value.field("sec"), Some(&Value::Int(1)));
    }
}
