//! Writing bags the way `ros2 bag record -s mcap` does.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use mcap::records::{MessageHeader, Metadata};
use mcap::{Compression, WriteOptions};
use tdp_msgs::RosMessage;

use crate::metadata::{
    BagFileInformation, BagMetadata, FileInformation, Nanoseconds, SinceEpoch, TopicMetadata,
    TopicWithCount,
};
use crate::qos::QosProfile;
use crate::BagError;

/// How chunks are written.
#[derive(Debug, Clone)]
pub struct WriterOptions {
    /// zstd (the default, what `ros2 bag record --compression-format zstd` gives per chunk)
    /// or none.
    pub compress: bool,
    /// Target uncompressed chunk size in bytes (rosbag2's default is 768 KiB).
    pub chunk_size: u64,
    /// Replace a bag that exists at the path (default: refuse). The old file is unlinked,
    /// never truncated, so a reader that has it open keeps reading it.
    pub overwrite: bool,
}

impl Default for WriterOptions {
    fn default() -> Self {
        Self {
            compress: true,
            chunk_size: 768 * 1024,
            overwrite: false,
        }
    }
}

struct TopicEntry {
    metadata: TopicMetadata,
    count: u64,
}

/// A rosbag2 MCAP being written. A path ending in `.mcap` gives a bare file; any other
/// path gives a rosbag2 directory `<path>/<name>_0.mcap` + `metadata.yaml` (on finish).
pub struct BagWriter {
    writer: Option<mcap::Writer<BufWriter<File>>>,
    file: PathBuf,
    dir: Option<PathBuf>,
    topics: BTreeMap<u16, TopicEntry>,
    by_topic: HashMap<String, u16>,
    time_range: Option<(u64, u64)>,
    sequence: u32,
}

impl BagWriter {
    pub fn create(path: impl AsRef<Path>, options: &WriterOptions) -> Result<Self, BagError> {
        let path = path.as_ref();
        let io = |source| BagError::Io {
            path: path.into(),
            source,
        };
        // Devices and pipes (`/dev/null`, a FIFO) are sinks, written into; a file or a
        // directory is a bag that must not be lost.
        let existing = std::fs::metadata(path).ok();
        let sink = existing
            .as_ref()
            .is_some_and(|m| !m.is_file() && !m.is_dir());
        if existing.is_some() && !sink {
            if !options.overwrite {
                return Err(BagError::Invalid {
                    path: path.into(),
                    message: "already exists; choose a new name (or overwrite it: --overwrite)"
                        .into(),
                });
            }
            if path.is_dir() {
                std::fs::remove_dir_all(path).map_err(io)?;
            } else {
                std::fs::remove_file(path).map_err(io)?;
            }
        }
        let (file, dir) = if sink || path.extension().is_some_and(|e| e == "mcap") {
            (path.to_path_buf(), None)
        } else {
            std::fs::create_dir_all(path).map_err(|source| BagError::Io {
                path: path.into(),
                source,
            })?;
            let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("bag");
            (
                path.join(format!("{name}_0.mcap")),
                Some(path.to_path_buf()),
            )
        };
        let opened = if sink {
            File::options().write(true).open(&file)
        } else {
            File::create_new(&file)
        };
        let out = opened.map_err(|source| BagError::Io {
            path: file.clone(),
            source,
        })?;
        let mcap_err = |source| BagError::McapWrite {
            path: file.clone(),
            source,
        };
        let mut writer = WriteOptions::new()
            .profile("ros2")
            .library(concat!("tdp_rosbag ", env!("CARGO_PKG_VERSION")))
            .compression(options.compress.then_some(Compression::Zstd))
            .chunk_size(Some(options.chunk_size))
            .create(BufWriter::with_capacity(1 << 20, out))
            .map_err(mcap_err)?;
        // What Humble's rosbag2 writes; readers use it to recognise a rosbag2 file.
        let distro = BTreeMap::from([("ROS_DISTRO".to_string(), "humble".to_string())]);
        writer
            .write_metadata(&Metadata {
                name: "rosbag2".into(),
                metadata: distro,
            })
            .map_err(mcap_err)?;
        Ok(Self {
            writer: Some(writer),
            file,
            dir,
            topics: BTreeMap::new(),
            by_topic: HashMap::new(),
            time_range: None,
            sequence: 0,
        })
    }

    fn mcap_error(&self, source: mcap::McapError) -> BagError {
        BagError::McapWrite {
            path: self.file.clone(),
            source,
        }
    }

    fn writer(&mut self) -> Result<&mut mcap::Writer<BufWriter<File>>, BagError> {
        let path = self.file.clone();
        self.writer.as_mut().ok_or(BagError::Invalid {
            path,
            message: "bag already finished".into(),
        })
    }

    /// Adds a topic (channel + schema) and returns its channel id. `schema` is the full
    /// `ros2msg` text; adding the same topic again returns the existing id.
    pub fn add_topic(
        &mut self,
        topic: &str,
        type_name: &str,
        schema: &str,
        qos: &[QosProfile],
    ) -> Result<u16, BagError> {
        if let Some(id) = self.by_topic.get(topic) {
            return Ok(*id);
        }
        let qos_yaml = QosProfile::to_list_yaml(qos);
        let metadata = BTreeMap::from([
            ("offered_qos_profiles".to_string(), qos_yaml.clone()),
            ("topic_type_hash".to_string(), String::new()),
        ]);
        let writer = self.writer()?;
        let schema_id = writer.add_schema(type_name, "ros2msg", schema.as_bytes());
        let id = schema_id
            .and_then(|s| writer.add_channel(s, topic, "cdr", &metadata))
            .map_err(|e| self.mcap_error(e))?;
        self.by_topic.insert(topic.to_string(), id);
        self.topics.insert(
            id,
            TopicEntry {
                metadata: TopicMetadata {
                    name: topic.into(),
                    type_name: type_name.into(),
                    serialization_format: "cdr".into(),
                    offered_qos_profiles: qos_yaml,
                },
                count: 0,
            },
        );
        Ok(id)
    }

    /// [`Self::add_topic`] for a type tdp_msgs defines.
    pub fn add_typed_topic<T: RosMessage>(
        &mut self,
        topic: &str,
        qos: &[QosProfile],
    ) -> Result<u16, BagError> {
        self.add_topic(topic, T::ROS_NAME, T::DEFINITION, qos)
    }

    /// Writes one CDR payload (encapsulation header included).
    pub fn write(
        &mut self,
        channel: u16,
        log_time_ns: u64,
        publish_time_ns: u64,
        payload: &[u8],
    ) -> Result<(), BagError> {
        let Some(entry) = self.topics.get_mut(&channel) else {
            return Err(BagError::Invalid {
                path: self.file.clone(),
                message: format!("channel {channel} was never added"),
            });
        };
        entry.count += 1;
        self.time_range = Some(match self.time_range {
            None => (log_time_ns, log_time_ns),
            Some((a, b)) => (a.min(log_time_ns), b.max(log_time_ns)),
        });
        // rosbag2 leaves sequence 0; we number messages so gaps are visible.
        self.sequence = self.sequence.wrapping_add(1);
        let header = MessageHeader {
            channel_id: channel,
            sequence: self.sequence,
            log_time: log_time_ns,
            publish_time: publish_time_ns,
        };
        let result = self.writer()?.write_to_known_channel(&header, payload);
        result.map_err(|e| self.mcap_error(e))
    }

    /// Encodes and writes a typed message.
    pub fn write_message<T: RosMessage>(
        &mut self,
        channel: u16,
        log_time_ns: u64,
        message: &T,
    ) -> Result<(), BagError> {
        let payload = tdp_msgs::cdr::encode(message).map_err(|e| BagError::Invalid {
            path: self.file.clone(),
            message: e.to_string(),
        })?;
        self.write(channel, log_time_ns, log_time_ns, &payload)
    }

    /// Ends the current chunk and flushes it to disk, so a crash after this loses nothing
    /// written before (readers recover complete chunks of an unfinished file).
    pub fn flush(&mut self) -> Result<(), BagError> {
        let result = self.writer()?.flush();
        result.map_err(|e| self.mcap_error(e))
    }

    pub fn message_count(&self) -> u64 {
        self.topics.values().map(|t| t.count).sum()
    }

    /// Writes the summary (indexes, statistics) and, for a directory, `metadata.yaml`.
    pub fn finish(mut self) -> Result<PathBuf, BagError> {
        self.finish_in_place()?;
        Ok(self.dir.clone().unwrap_or_else(|| self.file.clone()))
    }

    fn finish_in_place(&mut self) -> Result<(), BagError> {
        let Some(mut writer) = self.writer.take() else {
            return Ok(());
        };
        writer.finish().map_err(|e| self.mcap_error(e))?;
        let mut inner = writer.into_inner();
        std::io::Write::flush(&mut inner).map_err(|source| BagError::Io {
            path: self.file.clone(),
            source,
        })?;
        if let Some(dir) = &self.dir {
            let (start, end) = self.time_range.unwrap_or((0, 0));
            let count = self.message_count();
            let file_name = self
                .file
                .file_name()
                .and_then(|n| n.to_str())
                .unwrap_or_default()
                .to_string();
            let metadata = BagMetadata {
                rosbag2_bagfile_information: BagFileInformation {
                    version: 5,
                    storage_identifier: "mcap".into(),
                    duration: Nanoseconds {
                        nanoseconds: end - start,
                    },
                    starting_time: SinceEpoch {
                        nanoseconds_since_epoch: start,
                    },
                    message_count: count,
                    topics_with_message_count: self
                        .topics
                        .values()
                        .map(|t| TopicWithCount {
                            topic_metadata: t.metadata.clone(),
                            message_count: t.count,
                        })
                        .collect(),
                    compression_format: String::new(),
                    compression_mode: String::new(),
                    relative_file_paths: vec![file_name.clone()],
                    files: vec![FileInformation {
                        path: file_name,
                        starting_time: SinceEpoch {
                            nanoseconds_since_epoch: start,
                        },
                        duration: Nanoseconds {
                            nanoseconds: end - start,
                        },
                        message_count: count,
                    }],
                },
            };
            metadata.write(dir)?;
        }
        Ok(())
    }
}

impl Drop for BagWriter {
    /// A writer dropped without `finish` (an error path, a panic) still closes its file
    /// properly rather than leaving it without a summary.
    fn drop(&mut self) {
        if self.writer.is_some() {
            if let Err(e) = self.finish_in_place() {
                tracing::error!("closing {}: {e}", self.file.display());
            }
        }
    }
}
