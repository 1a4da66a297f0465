//! Byte-exact CDR against an independent implementation: the PyPI `rosbags` typestore
//! (ROS 2 Humble definitions) serializes values of every type we define; we must produce
//! the same bytes from the same values, decode its bytes to the same values, and agree
//! through both the typed structs and the schema-driven decoder.
//!
//! Needs the venv from `launch_scripts/setup.sh` (`TDP_PYTHON` or `<repo>/.venv`); fails
//! loudly without it.

use std::collections::BTreeSet;
use std::path::PathBuf;
use std::process::Command;

use ros2msg::{dynamic, TypeName, Value};
use tdp_msgs::{cdr, RosMessage};

fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("msgs/ is inside the repo")
        .to_path_buf()
}

fn python() -> PathBuf {
    std::env::var_os("TDP_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| repo_root().join(".venv/bin/python"))
}

struct Fixture {
    type_name: String,
    case: u64,
    value: serde_json::Value,
    cdr: Vec<u8>,
}

fn fixtures() -> Vec<Fixture> {
    let script = repo_root().join("tests/peers/cdr_fixtures.py");
    let output = Command::new(python())
        .arg(&script)
        .output()
        .unwrap_or_else(|e| {
            panic!(
                "cannot run {} (run launch_scripts/setup.sh): {e}",
                python().display()
            )
        });
    assert!(
        output.status.success(),
        "{} failed:\n{}",
        script.display(),
        String::from_utf8_lossy(&output.stderr)
    );
    String::from_utf8(output.stdout)
        .expect("utf-8 fixtures")
        .lines()
        .map(|line| {
            let v: serde_json::Value = serde_json::from_str(line).expect("fixture line is JSON");
            let hex = v["cdr"].as_str().expect("cdr is a hex string");
            let cdr = (0..hex.len())
                .step_by(2)
                .map(|i| u8::from_str_radix(&hex[i..i + 2], 16).expect("hex"))
                .collect();
            Fixture {
                type_name: v["type"].as_str().expect("type").to_string(),
                case: v["case"].as_u64().expect("case"),
                value: v["value"].clone(),
                cdr,
            }
        })
        .collect()
}

/// Typed path: rosbags bytes → struct → bytes, and rosbags values (JSON) → struct → bytes.
fn check_typed<T: RosMessage>(f: &Fixture) {
    let what = format!("{} case {}", f.type_name, f.case);
    let decoded: T = cdr::decode(&f.cdr).unwrap_or_else(|e| panic!("{what}: decode: {e}"));
    assert_eq!(
        cdr::encode(&decoded).unwrap(),
        f.cdr,
        "{what}: re-encoded bytes differ"
    );
    let from_values: T =
        serde_json::from_value(f.value.clone()).unwrap_or_else(|e| panic!("{what}: values: {e}"));
    assert_eq!(
        cdr::encode(&from_values).unwrap(),
        f.cdr,
        "{what}: bytes from values differ from rosbags'"
    );
    assert_eq!(from_values, decoded, "{what}");
}

#[test]
fn every_type_matches_rosbags_byte_for_byte() {
    let fixtures = fixtures();
    let registry = tdp_msgs::registry();
    let mut covered = BTreeSet::new();
    for f in &fixtures {
        let mut handled = false;
        macro_rules! typed {
            ($t:ty) => {
                if f.type_name == <$t as RosMessage>::ROS_NAME {
                    check_typed::<$t>(f);
                    handled = true;
                }
            };
        }
        tdp_msgs::for_each_message!(typed);
        assert!(handled, "no Rust type for {}", f.type_name);

        // Schema-driven path, with our .msg definitions: same values, same bytes.
        let name = TypeName::parse(&f.type_name).unwrap();
        let decoded = dynamic::decode(registry, &name, &f.cdr)
            .unwrap_or_else(|e| panic!("{}: {e}", f.type_name));
        assert_eq!(
            decoded.consumed, decoded.body_len,
            "{}: rosbags wrote no trailing bytes",
            f.type_name
        );
        assert_eq!(
            decoded.value.to_json(None),
            f.value,
            "{} case {}: dynamic decode",
            f.type_name,
            f.case
        );
        let encoded = dynamic::encode(registry, &name, &Value::from_json(&f.value)).unwrap();
        assert_eq!(
            encoded, f.cdr,
            "{} case {}: dynamic encode",
            f.type_name, f.case
        );
        covered.insert(f.type_name.clone());
    }
    let ours: BTreeSet<String> = tdp_msgs::DEFINITIONS
        .iter()
        .map(|(n, _)| n.to_string())
        .collect();
    assert_eq!(covered, ours, "every generated type has fixtures");
}

#[test]
fn schema_texts_list_dependencies_like_rosbag2() {
    use tdp_msgs::sensor_msgs::msg::CameraInfo;
    let deps: Vec<&str> = CameraInfo::DEFINITION
        .lines()
        .filter_map(|l| l.strip_prefix("MSG: "))
        .collect();
    // Observed in a bag from `ros2 bag record` on Humble (shared/external-bags).
    assert_eq!(
        deps,
        [
            "sensor_msgs/RegionOfInterest",
            "std_msgs/Header",
            "builtin_interfaces/Time"
        ]
    );
    assert_eq!(CameraInfo::DDS_NAME, "sensor_msgs::msg::dds_::CameraInfo_");
    assert_eq!(
        tdp_msgs::geometry_msgs::msg::Quaternion::default().w,
        1.0,
        ".msg defaults apply"
    );
    assert_eq!(tdp_msgs::visualization_msgs::msg::Marker::DELETEALL, 3);
}
