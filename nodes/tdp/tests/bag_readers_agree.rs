//! `tdp bag info/echo/filter` against two independent readers (rosbags, mcap-ros2-support)
//! on bags written by ROS 2 itself, and on bags we write.

mod common;

use std::collections::BTreeMap;
use std::path::Path;

use common::*;
use serde_json::Value;

/// (topic → [(log_time, value)]) from a reference reader, sorted by time within a topic.
fn reference(reader: &str, bag: &Path) -> BTreeMap<String, Vec<(u64, Value)>> {
    let mut by_topic: BTreeMap<String, Vec<(u64, Value)>> = BTreeMap::new();
    for line in json_lines(&peer(
        "bag_dump.py",
        &["--reader", reader, bag.to_str().unwrap()],
    )) {
        let topic = line["topic"].as_str().unwrap().to_string();
        by_topic
            .entry(topic)
            .or_default()
            .push((line["log_time_ns"].as_u64().unwrap(), line["value"].clone()));
    }
    for v in by_topic.values_mut() {
        v.sort_by_key(|(t, _)| *t);
    }
    by_topic
}

/// The same from `tdp bag echo --json --full` over every topic with messages.
fn ours(bag: &Path, topics: &[String]) -> BTreeMap<String, Vec<(u64, Value)>> {
    let mut by_topic = BTreeMap::new();
    for topic in topics {
        let out = tdp_ok(&[
            "bag",
            "echo",
            bag.to_str().unwrap(),
            "--topic",
            topic,
            "--json",
            "--full",
        ]);
        let mut messages: Vec<(u64, Value)> = json_lines(&out)
            .into_iter()
            .map(|mut v| {
                let t = v["_log_time_ns"].as_u64().unwrap();
                v.as_object_mut().unwrap().shift_remove("_log_time_ns");
                (t, v)
            })
            .collect();
        messages.sort_by_key(|(t, _)| *t);
        by_topic.insert(topic.clone(), messages);
    }
    by_topic
}

fn info(bag: &Path) -> Value {
    serde_json::from_str(&tdp_ok(&["bag", "info", bag.to_str().unwrap(), "--json"])).unwrap()
}

fn topics_with_messages(info: &Value) -> Vec<String> {
    info["topics"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|t| t["count"].as_u64().unwrap() > 0)
        .map(|t| t["name"].as_str().unwrap().to_string())
        .collect()
}

fn assert_same(
    bag: &Path,
    reader: &str,
    ours: &BTreeMap<String, Vec<(u64, Value)>>,
    theirs: &BTreeMap<String, Vec<(u64, Value)>>,
) {
    assert_eq!(
        ours.keys().collect::<Vec<_>>(),
        theirs.keys().collect::<Vec<_>>(),
        "{}: topics vs {reader}",
        bag.display()
    );
    for (topic, mine) in ours {
        let other = &theirs[topic];
        assert_eq!(
            mine.len(),
            other.len(),
            "{} {topic}: count vs {reader}",
            bag.display()
        );
        for (i, (a, b)) in mine.iter().zip(other).enumerate() {
            assert_eq!(
                a.0,
                b.0,
                "{} {topic} #{i}: log time vs {reader}",
                bag.display()
            );
            if let Some(d) = first_difference(&a.1, &b.1, "") {
                panic!(
                    "{} {topic} #{i}: values differ from {reader} at {d}",
                    bag.display()
                );
            }
        }
    }
}

/// The path of the first place two JSON values differ, with both sides.
fn first_difference(a: &Value, b: &Value, path: &str) -> Option<String> {
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            let keys: std::collections::BTreeSet<&String> = x.keys().chain(y.keys()).collect();
            keys.into_iter().find_map(|k| match (x.get(k), y.get(k)) {
                (Some(p), Some(q)) => first_difference(p, q, &format!("{path}.{k}")),
                (p, q) => Some(format!("{path}.{k}: {p:?} vs {q:?}")),
            })
        }
        (Value::Array(x), Value::Array(y)) if x.len() == y.len() => x
            .iter()
            .zip(y)
            .enumerate()
            .find_map(|(i, (p, q))| first_difference(p, q, &format!("{path}[{i}]"))),
        _ if a == b => None,
        _ => Some(format!("{path}: {a} vs {b}")),
    }
}

#[test]
fn external_bags_read_like_rosbags_and_mcap_ros2() {
    for bag in external_bags() {
        let info = info(&bag);
        let topics = topics_with_messages(&info);
        let mine = ours(&bag, &topics);
        for reader in ["rosbags", "mcap"] {
            let summary: Value = serde_json::from_str(&peer(
                "bag_dump.py",
                &["--reader", reader, "--info", bag.to_str().unwrap()],
            ))
            .unwrap();
            for t in info["topics"].as_array().unwrap() {
                let name = t["name"].as_str().unwrap();
                let count = t["count"].as_u64().unwrap();
                let theirs = summary["topics"].get(name);
                assert_eq!(
                    theirs.map_or(0, |x| x["count"].as_u64().unwrap()),
                    count,
                    "{} {name}: count vs {reader}",
                    bag.display()
                );
                if let Some(x) = theirs {
                    assert_eq!(
                        x["type"],
                        t["type"],
                        "{} {name}: type vs {reader}",
                        bag.display()
                    );
                }
            }
            assert_same(&bag, reader, &mine, &reference(reader, &bag));
        }
    }
}

#[test]
fn filtered_bags_open_in_rosbags_and_mcap_ros2_with_identical_values() {
    let source = shared_dir().join("external-bags/humble_sample_topics.mcap");
    let dir = tempfile::tempdir().unwrap();
    let src = source.to_str().unwrap();
    let all = ours(&source, &topics_with_messages(&info(&source)));
    let keep = ["/joint_state", "/image", "/camera_info", "/rosout"];
    // A window (seconds from the bag's start) that cuts some /joint_state and /rosout messages.
    let t0 = info(&source)["start_ns"].as_u64().unwrap();
    let (lo, hi) = (t0 + 1_000_000_000, t0 + 4_000_000_000);
    for out_name in ["cut.mcap", "cut_bag"] {
        let out = dir.path().join(out_name);
        let mut args = vec![
            "bag",
            "filter",
            src,
            out.to_str().unwrap(),
            "--start",
            "1",
            "--end",
            "4",
            "--topics",
        ];
        args.extend(keep);
        tdp_ok(&args);
        let expected: BTreeMap<String, Vec<(u64, Value)>> = all
            .iter()
            .filter(|(t, _)| keep.contains(&t.as_str()))
            .map(|(t, msgs)| {
                (
                    t.clone(),
                    msgs.iter()
                        .filter(|(time, _)| (lo..=hi).contains(time))
                        .cloned()
                        .collect::<Vec<_>>(),
                )
            })
            .filter(|(_, msgs)| !msgs.is_empty())
            .collect();
        assert!(
            expected["/joint_state"].len() < all["/joint_state"].len(),
            "the window must cut something"
        );
        let out_info = info(&out);
        let mine = ours(&out, &topics_with_messages(&out_info));
        assert_same(&out, "the source bag", &mine, &expected);
        for reader in ["rosbags", "mcap"] {
            assert_same(&out, reader, &mine, &reference(reader, &out));
        }
    }
}
