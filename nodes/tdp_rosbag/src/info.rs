//! What `ros2 bag info` reports, from the summary section when the bag has one and by
//! scanning otherwise (truncated or unindexed bags).

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde::Serialize;

use crate::reader::BagReader;
use crate::BagError;

#[derive(Debug, Clone, Serialize)]
pub struct TopicInfo {
    pub name: String,
    #[serde(rename = "type")]
    pub type_name: String,
    pub count: u64,
    pub serialization_format: String,
    /// Each offered profile, e.g. `reliable, volatile, keep_last(10)`.
    pub qos: Vec<String>,
}

#[derive(Debug, Clone, Serialize)]
pub struct BagInfo {
    pub path: PathBuf,
    pub files: Vec<PathBuf>,
    pub size_bytes: u64,
    pub storage: String,
    pub message_count: u64,
    pub start_ns: Option<u64>,
    pub end_ns: Option<u64>,
    /// Topics by name.
    pub topics: Vec<TopicInfo>,
    /// Messages whose log time is earlier than the message before them (file order).
    pub out_of_order: u64,
    /// Whether counts came from the summary (`false`: from a full scan).
    pub from_summary: bool,
    /// The fault that ended the scan early, if any; counts cover what came before.
    pub error: Option<String>,
}

impl BagInfo {
    /// Reads the summary of every file; falls back to a scan when one is missing.
    pub fn read(bag: &BagReader) -> Result<Self, BagError> {
        let size_bytes = bag
            .files
            .iter()
            .filter_map(|f| std::fs::metadata(f).ok())
            .map(|m| m.len())
            .sum();
        let summary = Self::from_summaries(bag)?;
        let mut info = match summary {
            Some(info) => info,
            None => Self::scan(bag),
        };
        info.size_bytes = size_bytes;
        Ok(info)
    }

    fn empty(bag: &BagReader) -> Self {
        Self {
            path: bag.path.clone(),
            files: bag.files.clone(),
            size_bytes: 0,
            storage: "mcap".into(),
            message_count: 0,
            start_ns: None,
            end_ns: None,
            topics: Vec::new(),
            out_of_order: 0,
            from_summary: false,
            error: None,
        }
    }

    fn from_summaries(bag: &BagReader) -> Result<Option<Self>, BagError> {
        let mut info = Self::empty(bag);
        info.from_summary = true;
        let mut topics: BTreeMap<String, TopicInfo> = BTreeMap::new();
        for file in &bag.files {
            let Some(summary) = crate::reader::read_summary(file)? else {
                return Ok(None);
            };
            let Some(stats) = summary.stats else {
                return Ok(None);
            };
            info.message_count += stats.message_count;
            if stats.message_count > 0 {
                info.start_ns = Some(info.start_ns.map_or(stats.message_start_time, |s| {
                    s.min(stats.message_start_time)
                }));
                info.end_ns = Some(
                    info.end_ns
                        .map_or(stats.message_end_time, |e| e.max(stats.message_end_time)),
                );
            }
            for channel in &summary.channels {
                let count = stats
                    .channel_message_counts
                    .get(&channel.id)
                    .copied()
                    .unwrap_or(0);
                let entry = topics
                    .entry(channel.topic.clone())
                    .or_insert_with(|| TopicInfo {
                        name: channel.topic.clone(),
                        type_name: channel
                            .schema
                            .as_ref()
                            .map(|s| s.name.clone())
                            .unwrap_or_default(),
                        count: 0,
                        serialization_format: channel.message_encoding.clone(),
                        qos: qos_strings(channel.metadata.get("offered_qos_profiles")),
                    });
                entry.count += count;
            }
        }
        info.topics = topics.into_values().collect();
        Ok(Some(info))
    }

    /// Counts by reading every message (no decoding).
    pub fn scan(bag: &BagReader) -> Self {
        let mut info = Self::empty(bag);
        let mut topics: BTreeMap<String, TopicInfo> = BTreeMap::new();
        let mut last_log_time = None;
        for message in bag.messages() {
            let message = match message {
                Ok(m) => m,
                Err(e) => {
                    info.error = Some(e.to_string());
                    break;
                }
            };
            let t = &message.topic;
            let entry = topics.entry(t.name.clone()).or_insert_with(|| TopicInfo {
                name: t.name.clone(),
                type_name: t.type_name.clone(),
                count: 0,
                serialization_format: t.message_encoding.clone(),
                qos: t.qos.iter().map(ToString::to_string).collect(),
            });
            entry.count += 1;
            info.message_count += 1;
            let time = message.log_time_ns;
            info.start_ns = Some(info.start_ns.map_or(time, |s| s.min(time)));
            info.end_ns = Some(info.end_ns.map_or(time, |e| e.max(time)));
            if last_log_time.is_some_and(|last| time < last) {
                info.out_of_order += 1;
            }
            last_log_time = Some(time);
        }
        info.topics = topics.into_values().collect();
        info
    }

    pub fn duration_ns(&self) -> u64 {
        match (self.start_ns, self.end_ns) {
            (Some(s), Some(e)) => e - s,
            _ => 0,
        }
    }
}

fn qos_strings(yaml: Option<&String>) -> Vec<String> {
    match yaml.map(|y| crate::qos::QosProfile::parse_list(y)) {
        Some(Ok(list)) => list.iter().map(ToString::to_string).collect(),
        Some(Err(e)) => vec![format!("unreadable: {e}")],
        None => Vec::new(),
    }
}
