//! `metadata.yaml` of a rosbag2 directory (read leniently, written as Humble does, v5).

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::BagError;

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BagMetadata {
    pub rosbag2_bagfile_information: BagFileInformation,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BagFileInformation {
    pub version: u32,
    pub storage_identifier: String,
    pub duration: Nanoseconds,
    pub starting_time: SinceEpoch,
    pub message_count: u64,
    #[serde(default)]
    pub topics_with_message_count: Vec<TopicWithCount>,
    #[serde(default)]
    pub compression_format: String,
    #[serde(default)]
    pub compression_mode: String,
    #[serde(default)]
    pub relative_file_paths: Vec<String>,
    #[serde(default)]
    pub files: Vec<FileInformation>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Nanoseconds {
    pub nanoseconds: u64,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SinceEpoch {
    pub nanoseconds_since_epoch: u64,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TopicWithCount {
    pub topic_metadata: TopicMetadata,
    pub message_count: u64,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TopicMetadata {
    pub name: String,
    #[serde(rename = "type")]
    pub type_name: String,
    pub serialization_format: String,
    #[serde(default)]
    pub offered_qos_profiles: String,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct FileInformation {
    pub path: String,
    pub starting_time: SinceEpoch,
    pub duration: Nanoseconds,
    pub message_count: u64,
}

/// What a reader needs from any distro's `metadata.yaml` (Humble v5 … Rolling), read
/// leniently: later versions add and restructure fields we do not use.
#[derive(Debug, Clone, PartialEq)]
pub struct BagLayout {
    pub storage_identifier: String,
    pub relative_file_paths: Vec<String>,
    pub compression_mode: String,
    pub compression_format: String,
}

impl BagLayout {
    pub fn read(dir: &Path) -> Result<Self, BagError> {
        let path = dir.join("metadata.yaml");
        let text = std::fs::read_to_string(&path).map_err(|source| BagError::Io {
            path: path.clone(),
            source,
        })?;
        let invalid = |message: String| BagError::Invalid {
            path: path.clone(),
            message,
        };
        let root: serde_yaml::Value =
            serde_yaml::from_str(&text).map_err(|e| invalid(format!("not YAML: {e}")))?;
        let info = root.get("rosbag2_bagfile_information").ok_or_else(|| {
            invalid("no rosbag2_bagfile_information: not a rosbag2 metadata file".into())
        })?;
        let text_field = |key: &str| {
            info.get(key)
                .and_then(|v| v.as_str())
                .unwrap_or_default()
                .to_string()
        };
        let relative_file_paths = info
            .get("relative_file_paths")
            .and_then(|v| v.as_sequence())
            .map(|s| {
                s.iter()
                    .filter_map(|p| p.as_str().map(String::from))
                    .collect()
            })
            .unwrap_or_default();
        Ok(Self {
            storage_identifier: text_field("storage_identifier"),
            relative_file_paths,
            compression_mode: text_field("compression_mode"),
            compression_format: text_field("compression_format"),
        })
    }
}

impl BagMetadata {
    pub fn write(&self, dir: &Path) -> Result<(), BagError> {
        let path = dir.join("metadata.yaml");
        let text = serde_yaml::to_string(self).map_err(|e| BagError::Invalid {
            path: path.clone(),
            message: e.to_string(),
        })?;
        std::fs::write(&path, text).map_err(|source| BagError::Io { path, source })
    }
}
