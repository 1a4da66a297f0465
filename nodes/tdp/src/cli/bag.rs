//! `tdp bag info | echo | filter`.

use std::collections::BTreeSet;
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, UNIX_EPOCH};

use anyhow::{bail, Context};
use clap::{Args, Subcommand};
use tdp_rosbag::format::{to_json_line, to_yaml, BYTES_SUMMARY_LIMIT};
use tdp_rosbag::{BagInfo, BagReader, BagWriter, QosProfile, WriterOptions};

#[derive(Debug, Subcommand)]
pub enum BagCommand {
    /// Summarise a bag like `ros2 bag info`: duration, start/end, message count, and per
    /// topic the type, count, serialization format and offered QoS.
    Info(InfoArgs),
    /// Print a topic's messages like `ros2 topic echo`, decoded with the schema stored in
    /// the bag (no Rust type or ROS install needed).
    ///
    /// On a damaged bag, prints every message before the fault, then reports it (bag,
    /// topic, message index) and exits non-zero.
    Echo(EchoArgs),
    /// Copy a subset of a bag (topics, time window) into a new rosbag2 MCAP, payloads,
    /// schemas, QoS and timestamps unchanged.
    Filter(FilterArgs),
    /// Publish a bag's messages over DDS with their original timing and recorded QoS, for
    /// any type (payloads are republished as recorded).
    Play(super::bag_dds::PlayArgs),
    /// Record topics from DDS into a rosbag2 MCAP, with each topic's offered QoS.
    /// Ctrl-C finishes a valid file; chunks are flushed every second, so a crash loses
    /// at most the last one.
    Record(super::bag_dds::RecordArgs),
    /// Write a small sample recording of every topic VLM-TDP speaks (1 s; what
    /// `bags/tdp_sample.mcap` holds), to try the tools without a robot.
    Sample {
        /// Output: a path ending in .mcap writes a bare file, any other a rosbag2 directory.
        output: PathBuf,
        /// Replace the output if it exists.
        #[arg(long)]
        overwrite: bool,
    },
}

#[derive(Debug, Args)]
pub struct InfoArgs {
    /// A .mcap file or a rosbag2 directory (metadata.yaml + .mcap files).
    bag: PathBuf,
    /// Print JSON instead of the text table.
    #[arg(long)]
    json: bool,
}

#[derive(Debug, Args)]
pub struct EchoArgs {
    /// A .mcap file or a rosbag2 directory.
    bag: PathBuf,
    /// Topic to print (repeat for several).
    #[arg(long, short, required = true)]
    topic: Vec<String>,
    /// Stop after this many messages (over all selected topics).
    #[arg(long, short = 'n')]
    limit: Option<u64>,
    /// One JSON object per line (fields as in the .msg, plus `_log_time_ns`) instead of YAML.
    #[arg(long)]
    json: bool,
    /// Print byte arrays (image data, ...) in full instead of summarising those over 64 bytes.
    #[arg(long)]
    full: bool,
}

#[derive(Debug, Args)]
pub struct FilterArgs {
    /// Input bag (.mcap file or rosbag2 directory).
    input: PathBuf,
    /// Output: a path ending in .mcap writes a bare file, any other a rosbag2 directory.
    output: PathBuf,
    /// Keep only these topics (default: all).
    #[arg(long, num_args = 1..)]
    topics: Vec<String>,
    /// Keep messages logged at or after this time: seconds since the bag's first message,
    /// or seconds since the epoch for values of 1e9 and more.
    #[arg(long)]
    start: Option<f64>,
    /// Keep messages logged at or before this time (same units as --start).
    #[arg(long)]
    end: Option<f64>,
    /// Write chunks without zstd compression.
    #[arg(long)]
    no_compression: bool,
    /// Replace the output if it exists (never the input: filtering in place is refused).
    #[arg(long)]
    overwrite: bool,
}

pub fn run(command: BagCommand) -> anyhow::Result<ExitCode> {
    match command {
        BagCommand::Info(a) => info(a),
        BagCommand::Echo(a) => echo(a),
        BagCommand::Filter(a) => filter(a),
        BagCommand::Play(a) => super::bag_dds::play(a),
        BagCommand::Record(a) => super::bag_dds::record(a),
        BagCommand::Sample { output, overwrite } => {
            let count = super::sample::write(&output, overwrite)
                .with_context(|| format!("writing {}", output.display()))?;
            eprintln!("wrote {count} messages to {}", output.display());
            Ok(ExitCode::SUCCESS)
        }
    }
}

fn open(path: &PathBuf) -> anyhow::Result<BagReader> {
    BagReader::open(path).with_context(|| format!("opening bag {}", path.display()))
}

fn format_time(ns: u64) -> String {
    let t = UNIX_EPOCH + Duration::from_nanos(ns);
    format!(
        "{} ({}.{:09})",
        humantime::format_rfc3339_nanos(t),
        ns / 1_000_000_000,
        ns % 1_000_000_000
    )
}

fn format_size(bytes: u64) -> String {
    const UNITS: [&str; 4] = ["B", "KiB", "MiB", "GiB"];
    let mut value = bytes as f64;
    let mut unit = 0;
    while value >= 1024.0 && unit + 1 < UNITS.len() {
        value /= 1024.0;
        unit += 1;
    }
    format!("{value:.1} {}", UNITS[unit])
}

fn info(args: InfoArgs) -> anyhow::Result<ExitCode> {
    let bag = open(&args.bag)?;
    let info = BagInfo::read(&bag)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&info)?);
    } else {
        let files: Vec<String> = info.files.iter().map(|f| f.display().to_string()).collect();
        println!("Files:             {}", files.join("\n                   "));
        println!("Bag size:          {}", format_size(info.size_bytes));
        println!("Storage id:        {}", info.storage);
        println!("Duration:          {:.9}s", info.duration_ns() as f64 / 1e9);
        if let (Some(s), Some(e)) = (info.start_ns, info.end_ns) {
            println!("Start:             {}", format_time(s));
            println!("End:               {}", format_time(e));
        }
        println!("Messages:          {}", info.message_count);
        for (i, t) in info.topics.iter().enumerate() {
            let lead = if i == 0 {
                "Topic information: "
            } else {
                "                   "
            };
            let qos = if t.qos.is_empty() {
                "none recorded".to_string()
            } else {
                t.qos.join(" / ")
            };
            println!(
                "{lead}Topic: {} | Type: {} | Count: {} | Serialization Format: {} | QoS: {qos}",
                t.name, t.type_name, t.count, t.serialization_format
            );
        }
        if info.out_of_order > 0 {
            println!("Note:              {} messages are stored before messages logged later (unsorted log times)", info.out_of_order);
        }
    }
    if let Some(error) = &info.error {
        eprintln!("error: {error}");
        eprintln!("the counts above cover the messages before the fault");
        return Ok(ExitCode::FAILURE);
    }
    Ok(ExitCode::SUCCESS)
}

/// Writes to stdout; a closed pipe (`| head`) ends the command quietly.
struct Output {
    out: BufWriter<io::StdoutLock<'static>>,
}

impl Output {
    fn new() -> Self {
        Self {
            out: BufWriter::with_capacity(1 << 16, io::stdout().lock()),
        }
    }

    /// `Ok(false)` when the reader went away.
    fn write(&mut self, text: &str) -> anyhow::Result<bool> {
        match self.out.write_all(text.as_bytes()) {
            Ok(()) => Ok(true),
            Err(e) if e.kind() == io::ErrorKind::BrokenPipe => Ok(false),
            Err(e) => Err(e).context("writing to stdout"),
        }
    }

    fn flush(&mut self) {
        let _ = self.out.flush();
    }
}

fn echo(args: EchoArgs) -> anyhow::Result<ExitCode> {
    let bag = open(&args.bag)?;
    let wanted: BTreeSet<&str> = args.topic.iter().map(String::as_str).collect();
    let bytes_limit = (!args.full).then_some(BYTES_SUMMARY_LIMIT);
    let mut out = Output::new();
    let mut printed = 0u64;
    let mut failed = false;
    let mut seen_topics = BTreeSet::new();
    for message in bag.messages() {
        let message = match message {
            Ok(m) => m,
            Err(e) => {
                out.flush();
                eprintln!("error: {e}");
                failed = true;
                break;
            }
        };
        if !wanted.contains(message.topic.name.as_str()) {
            seen_topics.insert(message.topic.name.clone());
            continue;
        }
        seen_topics.insert(message.topic.name.clone());
        if args.limit.is_some_and(|l| printed >= l) {
            break;
        }
        let decoded = match message.decode() {
            Ok(d) => d,
            Err(e) => {
                out.flush();
                eprintln!("error: {e}");
                failed = true;
                continue;
            }
        };
        let text = if args.json {
            to_json_line(&decoded.value, message.log_time_ns, bytes_limit) + "\n"
        } else {
            to_yaml(&decoded.value, bytes_limit) + "---\n"
        };
        if !out.write(&text)? {
            return Ok(ExitCode::SUCCESS);
        }
        printed += 1;
    }
    out.flush();
    let missing: Vec<&&str> = wanted
        .iter()
        .filter(|t| !seen_topics.contains(**t))
        .collect();
    if !missing.is_empty() && printed == 0 && !failed {
        let info = BagInfo::read(&bag)?;
        let known: Vec<&str> = info.topics.iter().map(|t| t.name.as_str()).collect();
        let absent: Vec<&&&str> = missing.iter().filter(|t| !known.contains(**t)).collect();
        if !absent.is_empty() {
            bail!(
                "{}: no topic {:?}; the bag has {}",
                args.bag.display(),
                absent,
                known.join(", ")
            );
        }
    }
    Ok(if failed {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    })
}

fn filter(args: FilterArgs) -> anyhow::Result<ExitCode> {
    if same_file(&args.input, &args.output) {
        bail!(
            "{} is the input: filtering in place would destroy it; write a new bag",
            args.output.display()
        );
    }
    let bag = open(&args.input)?;
    let info = BagInfo::read(&bag)?;
    let known: BTreeSet<&str> = info.topics.iter().map(|t| t.name.as_str()).collect();
    for t in &args.topics {
        if !known.contains(t.as_str()) {
            bail!(
                "{}: no topic {t}; the bag has {}",
                args.input.display(),
                known.iter().copied().collect::<Vec<_>>().join(", ")
            );
        }
    }
    let bag_start = info.start_ns.unwrap_or(0);
    let to_ns = |s: f64| -> anyhow::Result<u64> {
        if !s.is_finite() || s < 0.0 {
            bail!("times are non-negative seconds, got {s}");
        }
        Ok(if s >= 1e9 {
            (s * 1e9) as u64
        } else {
            bag_start + (s * 1e9) as u64
        })
    };
    let start = args.start.map(to_ns).transpose()?.unwrap_or(0);
    let end = args.end.map(to_ns).transpose()?.unwrap_or(u64::MAX);
    if start > end {
        bail!("--start is after --end");
    }
    let options = WriterOptions {
        compress: !args.no_compression,
        overwrite: args.overwrite,
        ..WriterOptions::default()
    };
    let mut writer = BagWriter::create(&args.output, &options)
        .with_context(|| format!("creating {}", args.output.display()))?;
    let mut channels = std::collections::HashMap::new();
    let mut failed = false;
    for message in bag.messages() {
        let message = match message {
            Ok(m) => m,
            Err(e) => {
                eprintln!("error: {e}");
                eprintln!("the output keeps every message before the fault");
                failed = true;
                break;
            }
        };
        let topic = &message.topic;
        if (!args.topics.is_empty() && !args.topics.iter().any(|t| *t == topic.name))
            || message.log_time_ns < start
            || message.log_time_ns > end
        {
            continue;
        }
        let channel = match channels.get(&topic.name) {
            Some(c) => *c,
            None => {
                let qos: &[QosProfile] = &topic.qos;
                let c = writer.add_topic(&topic.name, &topic.type_name, &topic.schema, qos)?;
                channels.insert(topic.name.clone(), c);
                c
            }
        };
        writer.write(
            channel,
            message.log_time_ns,
            message.publish_time_ns,
            &message.data,
        )?;
    }
    let count = writer.message_count();
    let written = writer.finish()?;
    eprintln!("wrote {count} messages to {}", written.display());
    Ok(if failed {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    })
}

/// Whether `output` names `input` or a file inside it (a rosbag2 directory), whether or not
/// `output` exists yet.
fn same_file(input: &Path, output: &Path) -> bool {
    let resolve = |p: &Path| -> Option<PathBuf> {
        if let Ok(c) = p.canonicalize() {
            return Some(c);
        }
        let parent = p
            .parent()
            .filter(|d| !d.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        Some(parent.canonicalize().ok()?.join(p.file_name()?))
    };
    match (resolve(input), resolve(output)) {
        (Some(i), Some(o)) => o == i || o.starts_with(&i) || i.starts_with(&o),
        _ => false,
    }
}
