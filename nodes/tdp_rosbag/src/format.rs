//! Human and machine views of decoded messages, as `ros2 topic echo` prints them.

use ros2msg::Value;

/// Byte arrays longer than this are summarised unless the full content is asked for.
pub const BYTES_SUMMARY_LIMIT: usize = 64;

/// YAML like `ros2 topic echo` (the caller prints the `---` separator).
pub fn to_yaml(value: &Value, bytes_limit: Option<usize>) -> String {
    let yaml = yaml_value(value, bytes_limit);
    serde_yaml::to_string(&yaml).unwrap_or_else(|e| format!("# cannot format as YAML: {e}\n"))
}

fn yaml_value(value: &Value, bytes_limit: Option<usize>) -> serde_yaml::Value {
    use serde_yaml::Value as Y;
    match value {
        Value::Bool(b) => Y::Bool(*b),
        Value::Int(i) => Y::Number((*i).into()),
        Value::UInt(u) => Y::Number((*u).into()),
        Value::Float32(f) => Y::Number(f64::from(*f).into()),
        Value::Float64(f) => Y::Number((*f).into()),
        Value::String(s) => Y::String(s.clone()),
        Value::Bytes(b) => match bytes_limit {
            Some(limit) if b.len() > limit => Y::String(format!("<{} bytes>", b.len())),
            _ => Y::Sequence(b.iter().map(|x| Y::Number(u64::from(*x).into())).collect()),
        },
        Value::Array(items) => {
            Y::Sequence(items.iter().map(|v| yaml_value(v, bytes_limit)).collect())
        }
        Value::Struct(fields) => {
            let mut map = serde_yaml::Mapping::new();
            for (name, v) in fields {
                map.insert(Y::String(name.clone()), yaml_value(v, bytes_limit));
            }
            Y::Mapping(map)
        }
    }
}

/// One JSON object: `_log_time_ns` first, then the fields as in the .msg.
pub fn to_json_line(value: &Value, log_time_ns: u64, bytes_limit: Option<usize>) -> String {
    let mut object = serde_json::Map::new();
    object.insert("_log_time_ns".into(), log_time_ns.into());
    match value.to_json(bytes_limit) {
        serde_json::Value::Object(fields) => object.extend(fields),
        other => {
            object.insert("value".into(), other);
        }
    }
    serde_json::Value::Object(object).to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yaml_and_json_keep_field_order_and_summarise_bytes() {
        let v = Value::Struct(vec![
            ("z".into(), Value::String("a: b".into())),
            ("a".into(), Value::Float32(0.1)),
            ("data".into(), Value::Bytes(vec![7; 100])),
            ("n".into(), Value::Float64(f64::NAN)),
        ]);
        let yaml = to_yaml(&v, Some(BYTES_SUMMARY_LIMIT));
        assert!(
            yaml.starts_with("z: 'a: b'\na: 0.10000000149011612\ndata: <100 bytes>\nn: .nan\n"),
            "{yaml}"
        );
        let json = to_json_line(&v, 42, Some(BYTES_SUMMARY_LIMIT));
        assert_eq!(
            json,
            r#"{"_log_time_ns":42,"z":"a: b","a":0.10000000149011612,"data":"<100 bytes>","n":"nan"}"#
        );
        assert!(to_json_line(&v, 0, None).contains("[7,7,"));
    }
}
