//! Streaming reads of rosbag2 MCAP bags with bounded memory.

use std::collections::HashMap;
use std::fs::File;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

use mcap::records::Record;
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use ros2msg::dynamic::{self, Decoded};
use ros2msg::{Registry, TypeName};

use crate::metadata::BagLayout;
use crate::qos::QosProfile;
use crate::BagError;

/// A topic (MCAP channel) and everything needed to decode its messages.
#[derive(Debug)]
pub struct Topic {
    pub name: String,
    /// `pkg/msg/Type`, from the schema record.
    pub type_name: String,
    pub schema_encoding: String,
    /// The full definition text (ros2msg) stored in the bag.
    pub schema: String,
    pub message_encoding: String,
    /// `offered_qos_profiles`; empty if the bag has none (or they did not parse).
    pub qos: Vec<QosProfile>,
    /// Why `offered_qos_profiles` could not be read, if it could not.
    pub qos_error: Option<String>,
    pub type_hash: Option<String>,
    pub channel_id: u16,
    /// The bag file this channel was read from.
    pub file: PathBuf,
    registry: OnceLock<Result<Registry, String>>,
}

impl Topic {
    fn new(file: &Path, channel: &mcap::records::Channel, schema: Option<&SchemaRecord>) -> Self {
        Self::from_parts(
            file,
            channel.id,
            &channel.topic,
            &channel.message_encoding,
            &channel.metadata,
            schema,
        )
    }

    fn from_parts(
        file: &Path,
        channel_id: u16,
        topic: &str,
        message_encoding: &str,
        metadata: &std::collections::BTreeMap<String, String>,
        schema: Option<&SchemaRecord>,
    ) -> Self {
        let channel = ChannelParts {
            id: channel_id,
            topic,
            message_encoding,
            metadata,
        };
        let (qos, qos_error) = match channel
            .metadata
            .get("offered_qos_profiles")
            .map(|y| QosProfile::parse_list(y))
        {
            Some(Ok(q)) => (q, None),
            Some(Err(e)) => (Vec::new(), Some(e)),
            None => (Vec::new(), None),
        };
        Topic {
            name: channel.topic.to_string(),
            type_name: schema.map(|s| s.name.clone()).unwrap_or_default(),
            schema_encoding: schema.map(|s| s.encoding.clone()).unwrap_or_default(),
            schema: schema
                .map(|s| String::from_utf8_lossy(&s.data).into_owned())
                .unwrap_or_default(),
            message_encoding: channel.message_encoding.to_string(),
            qos,
            qos_error,
            type_hash: channel
                .metadata
                .get("topic_type_hash")
                .filter(|h| !h.is_empty())
                .cloned(),
            channel_id: channel.id,
            file: file.to_path_buf(),
            registry: OnceLock::new(),
        }
    }

    /// The definitions needed to decode this topic: the bag's own schema, or, when the
    /// bag carries none (or an empty one), the definitions tdp_msgs knows for the type.
    pub fn registry(&self) -> Result<&Registry, String> {
        self.registry
            .get_or_init(|| {
                let type_name =
                    TypeName::parse(&self.type_name).map_err(|e| format!("type name: {e}"))?;
                let builtin = tdp_msgs::registry();
                match self.schema_encoding.as_str() {
                    "ros2msg" if !self.schema.trim().is_empty() => {
                        Registry::from_schema(&type_name, &self.schema)
                            .map_err(|e| format!("schema: {e}"))
                    }
                    "" | "ros2msg" if builtin.get(&type_name).is_some() => Ok(builtin.clone()),
                    "" | "ros2msg" => Err(format!(
                        "no schema in the bag and {} is not a type tdp knows",
                        self.type_name
                    )),
                    other => Err(format!(
                        "unsupported schema encoding '{other}' (only ros2msg is understood)"
                    )),
                }
            })
            .as_ref()
            .map_err(Clone::clone)
    }

    /// Decodes one payload of this topic.
    pub fn decode(&self, payload: &[u8]) -> Result<Decoded, String> {
        if self.message_encoding != "cdr" {
            return Err(format!(
                "unsupported message encoding '{}' (only cdr)",
                self.message_encoding
            ));
        }
        let registry = self.registry()?;
        let type_name = TypeName::parse(&self.type_name).map_err(|e| e.to_string())?;
        dynamic::decode(registry, &type_name, payload).map_err(|e| e.to_string())
    }
}

/// One message as stored: raw CDR payload and times in nanoseconds since the epoch.
#[derive(Debug, Clone)]
pub struct BagMessage {
    pub topic: Arc<Topic>,
    /// 0-based index of this message among its topic's messages.
    pub index: u64,
    pub log_time_ns: u64,
    pub publish_time_ns: u64,
    pub sequence: u32,
    pub data: Vec<u8>,
}

impl BagMessage {
    pub fn decode(&self) -> Result<Decoded, BagError> {
        self.topic
            .decode(&self.data)
            .map_err(|message| BagError::Decode {
                path: self.topic.file.clone(),
                topic: self.topic.name.clone(),
                index: self.index,
                message,
            })
    }
}

struct ChannelParts<'a> {
    id: u16,
    topic: &'a str,
    message_encoding: &'a str,
    metadata: &'a std::collections::BTreeMap<String, String>,
}

#[derive(Debug, Clone)]
pub(crate) struct SchemaRecord {
    pub(crate) name: String,
    pub(crate) encoding: String,
    pub(crate) data: Vec<u8>,
}

/// A bag to read: a bare `.mcap` file or a rosbag2 directory (`metadata.yaml` + files).
#[derive(Debug, Clone)]
pub struct BagReader {
    pub path: PathBuf,
    pub files: Vec<PathBuf>,
    pub metadata: Option<BagLayout>,
}

impl BagReader {
    pub fn open(path: impl AsRef<Path>) -> Result<Self, BagError> {
        let path = path.as_ref().to_path_buf();
        let meta = std::fs::metadata(&path).map_err(|source| BagError::Io {
            path: path.clone(),
            source,
        })?;
        if meta.is_file() {
            return Ok(Self {
                files: vec![path.clone()],
                path,
                metadata: None,
            });
        }
        let metadata = if path.join("metadata.yaml").exists() {
            Some(BagLayout::read(&path)?)
        } else {
            None
        };
        let mut files: Vec<PathBuf> = match &metadata {
            Some(m) if !m.relative_file_paths.is_empty() => {
                m.relative_file_paths.iter().map(|f| path.join(f)).collect()
            }
            _ => {
                let entries = std::fs::read_dir(&path).map_err(|source| BagError::Io {
                    path: path.clone(),
                    source,
                })?;
                let mut found: Vec<PathBuf> = entries
                    .filter_map(|e| e.ok().map(|e| e.path()))
                    .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
                    .collect();
                found.sort();
                found
            }
        };
        if let Some(m) = &metadata {
            let storage = &m.storage_identifier;
            if storage != "mcap" {
                return Err(BagError::Invalid {
                    path,
                    message: format!("storage '{storage}' is not supported (only mcap; convert with `ros2 bag convert`)"),
                });
            }
            if m.compression_mode.eq_ignore_ascii_case("file") {
                return Err(BagError::Invalid {
                    path,
                    message: format!(
                        "files are {}-compressed as a whole; run `ros2 bag decompress` (per-chunk compression is fine)",
                        m.compression_format
                    ),
                });
            }
        }
        files.retain(|f| f.extension().is_some_and(|e| e == "mcap") || f.exists());
        if files.is_empty() {
            return Err(BagError::Invalid {
                path,
                message: "directory holds no .mcap file".into(),
            });
        }
        Ok(Self {
            path,
            files,
            metadata,
        })
    }

    /// Every topic (channel) of the bag, from the summary section when there is one and by
    /// scanning otherwise; a topic in several files is listed once.
    pub fn topics(&self) -> Result<Vec<Arc<Topic>>, BagError> {
        let mut topics: Vec<Arc<Topic>> = Vec::new();
        for file in &self.files {
            let found = match summary_topics(file)? {
                Some(t) => t,
                None => {
                    let mut stream = FileStream::open(file)?;
                    let mut counts = HashMap::new();
                    while let Some(item) = stream.next_message(&mut counts) {
                        if item.is_err() {
                            break; // what was read before the fault is what there is
                        }
                    }
                    stream.channels.into_values().collect()
                }
            };
            for t in found {
                if !topics.iter().any(|known| known.name == t.name) {
                    topics.push(t);
                }
            }
        }
        topics.sort_by(|a, b| a.name.cmp(&b.name));
        Ok(topics)
    }

    /// Streams every message of every file in file order, one chunk in memory at a time.
    /// After an error (truncation, bad CRC, ...) the stream ends.
    pub fn messages(&self) -> MessageStream {
        MessageStream {
            files: self.files.clone().into(),
            current: None,
            topic_counts: HashMap::new(),
            failed: false,
        }
    }
}

/// The messages of several bags as one stream in log-time order (ties: the earlier
/// bag first), as `ros2 bag play` plays several inputs. Each bag must be in time order
/// itself (what recorders write). An error from any bag is yielded and ends the stream.
pub fn merged(bags: &[BagReader]) -> Merged {
    Merged {
        streams: bags.iter().map(|b| b.messages().peekable()).collect(),
        failed: false,
    }
}

/// See [`merged`].
pub struct Merged {
    streams: Vec<std::iter::Peekable<MessageStream>>,
    failed: bool,
}

impl Iterator for Merged {
    type Item = Result<BagMessage, BagError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        // An error first, then the earliest head.
        let mut best: Option<(usize, u64)> = None;
        for (i, stream) in self.streams.iter_mut().enumerate() {
            match stream.peek() {
                None => {}
                Some(Err(_)) => {
                    self.failed = true;
                    return stream.next();
                }
                Some(Ok(m)) if best.is_none_or(|(_, t)| m.log_time_ns < t) => {
                    best = Some((i, m.log_time_ns));
                }
                Some(Ok(_)) => {}
            }
        }
        self.streams[best?.0].next()
    }
}

/// Iterator over a bag's messages; see [`BagReader::messages`].
pub struct MessageStream {
    files: std::collections::VecDeque<PathBuf>,
    current: Option<FileStream>,
    /// Per-topic message counts across files, for message indices.
    topic_counts: HashMap<String, u64>,
    failed: bool,
}

impl Iterator for MessageStream {
    type Item = Result<BagMessage, BagError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        loop {
            if self.current.is_none() {
                let path = self.files.pop_front()?;
                match FileStream::open(&path) {
                    Ok(s) => self.current = Some(s),
                    Err(e) => {
                        self.failed = true;
                        return Some(Err(e));
                    }
                }
            }
            let stream = self.current.as_mut().expect("set above");
            match stream.next_message(&mut self.topic_counts) {
                Some(Ok(m)) => return Some(Ok(m)),
                Some(Err(e)) => {
                    self.failed = true;
                    return Some(Err(e));
                }
                None => self.current = None,
            }
        }
    }
}

/// The largest record we accept (a 4K 16-bit depth image is ~25 MB).
const MAX_RECORD_BYTES: usize = 512 << 20;

/// The largest record, or decompressed chunk, a file of `file_bytes` may hold: the reader
/// allocates what a chunk header declares before it decompresses, so a damaged size
/// must not ask for more than the file could plausibly expand to (zstd on camera data
/// stays far below 1024x; all-zero frames reach that only in files over 16 KB).
fn record_limit(file_bytes: u64) -> usize {
    let plausible = usize::try_from(file_bytes.saturating_mul(1024)).unwrap_or(usize::MAX);
    plausible.clamp(16 << 20, MAX_RECORD_BYTES)
}

/// Read size per request; the reader asks for more when a record needs it.
const READ_SIZE: usize = 256 * 1024;

struct FileStream {
    path: PathBuf,
    file: File,
    /// Bytes of the file not read yet: no read request is granted more than this.
    unread_bytes: u64,
    reader: LinearReader,
    schemas: HashMap<u16, SchemaRecord>,
    channels: HashMap<u16, Arc<Topic>>,
    messages_read: u64,
}

impl FileStream {
    fn open(path: &Path) -> Result<Self, BagError> {
        let file = File::open(path).map_err(|source| BagError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        // Stream chunk contents as they decompress and check each chunk's CRC when it ends,
        // so a truncated final chunk still yields its complete messages.
        // A record length above the limit is corruption, not data: refuse it rather than
        // allocate whatever a flipped bit asks for.
        let file_bytes = file.metadata().map(|m| m.len()).unwrap_or(u64::MAX);
        let options = LinearReaderOptions::default()
            .with_validate_chunk_crcs(true)
            .with_skip_end_magic(false)
            .with_record_length_limit(record_limit(file_bytes));
        Ok(Self {
            path: path.to_path_buf(),
            file,
            reader: LinearReader::new_with_options(options),
            schemas: HashMap::new(),
            channels: HashMap::new(),
            messages_read: 0,
            unread_bytes: file_bytes,
        })
    }

    fn stream_error(&self, source: mcap::McapError) -> BagError {
        BagError::Stream {
            path: self.path.clone(),
            messages_read: self.messages_read,
            source,
        }
    }

    fn next_message(
        &mut self,
        topic_counts: &mut HashMap<String, u64>,
    ) -> Option<Result<BagMessage, BagError>> {
        loop {
            let event = match self.reader.next_event()? {
                Ok(event) => event,
                Err(e) => return Some(Err(self.stream_error(e))),
            };
            let record = match event {
                LinearReadEvent::ReadRequest(need) => {
                    // A damaged length may ask for more than the file holds: grant what
                    // is there (the reader then meets the end of the file and says so).
                    let left = usize::try_from(self.unread_bytes).unwrap_or(usize::MAX);
                    let buf = self.reader.insert(need.max(READ_SIZE).min(left).max(1));
                    match read_some(&mut self.file, buf) {
                        Ok(n) => {
                            self.unread_bytes = self.unread_bytes.saturating_sub(n as u64);
                            self.reader.notify_read(n)
                        }
                        Err(source) => {
                            return Some(Err(BagError::Io {
                                path: self.path.clone(),
                                source,
                            }))
                        }
                    }
                    continue;
                }
                LinearReadEvent::Record { opcode, data } => {
                    // mcap reserves what a length field says: check them all first.
                    if let Err(message) = crate::summary::check_lengths(opcode, data) {
                        return Some(Err(BagError::DamagedRecord {
                            path: self.path.clone(),
                            messages_read: self.messages_read,
                            message,
                        }));
                    }
                    mcap::parse_record(opcode, data).map(Record::into_owned)
                }
            };
            match record {
                Err(e) => return Some(Err(self.stream_error(e))),
                Ok(Record::Schema { header, data }) => {
                    self.schemas.insert(
                        header.id,
                        SchemaRecord {
                            name: header.name,
                            encoding: header.encoding,
                            data: data.into_owned(),
                        },
                    );
                }
                Ok(Record::Channel(channel)) => {
                    let topic =
                        Topic::new(&self.path, &channel, self.schemas.get(&channel.schema_id));
                    self.channels.insert(channel.id, Arc::new(topic));
                }
                Ok(Record::Message { header, data }) => {
                    let Some(topic) = self.channels.get(&header.channel_id) else {
                        return Some(Err(BagError::UnknownChannel {
                            path: self.path.clone(),
                            topic: "?".into(),
                            index: self.messages_read,
                            channel: header.channel_id,
                        }));
                    };
                    let count = topic_counts.entry(topic.name.clone()).or_insert(0);
                    let index = *count;
                    *count += 1;
                    self.messages_read += 1;
                    return Some(Ok(BagMessage {
                        topic: Arc::clone(topic),
                        index,
                        log_time_ns: header.log_time,
                        publish_time_ns: header.publish_time,
                        sequence: header.sequence,
                        data: data.into_owned(),
                    }));
                }
                Ok(_) => {}
            }
        }
    }
}

fn summary_topics(file: &Path) -> Result<Option<Vec<Arc<Topic>>>, BagError> {
    let Some(summary) = read_summary(file)? else {
        return Ok(None);
    };
    let topics = summary
        .channels
        .iter()
        .map(|c| {
            Arc::new(Topic::from_parts(
                file,
                c.id,
                &c.topic,
                &c.message_encoding,
                &c.metadata,
                c.schema.as_ref(),
            ))
        })
        .collect();
    Ok(Some(topics))
}

/// The summary of one file (`None`: it has none we can trust).
pub(crate) fn read_summary(file: &Path) -> Result<Option<crate::summary::Summary>, BagError> {
    let io = |source| BagError::Io {
        path: file.to_path_buf(),
        source,
    };
    let mut handle = File::open(file).map_err(io)?;
    crate::summary::read(&mut handle).map_err(io)
}

/// Reads into `buf` until it is full or the file ends (0 = end of file).
fn read_some(file: &mut File, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut filled = 0;
    while filled < buf.len() {
        match file.read(&mut buf[filled..]) {
            Ok(0) => break,
            Ok(n) => filled += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(filled)
}
