//! The summary section of an MCAP file (its channels, schemas and statistics), read with
//! plain file reads and every length checked before `mcap` parses a record.
//!
//! Why not `mcap::Summary::read`: it needs the whole file mapped (a file truncated under
//! the map is a SIGBUS), and `mcap` reserves what a string's length field says before it
//! reads the string, so one damaged byte in a topic name's length asks for gigabytes
//! (found by `tests/fuzz.rs`). [`check_lengths`] guards the data section's records too.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};

use mcap::records::{Record, Statistics};

/// MCAP's magic, at both ends of a file.
const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";
/// Footer record: opcode, length, summary start, summary offset start, summary CRC.
const FOOTER_BYTES: u64 = 1 + 8 + 8 + 8 + 4;
/// A summary larger than this is damage, not an index (ours are a few kB per hour).
const MAX_SUMMARY_BYTES: u64 = 256 << 20;

/// A channel as the summary lists it, with its schema when it has one.
pub(crate) struct SummaryChannel {
    pub id: u16,
    pub topic: String,
    pub message_encoding: String,
    pub metadata: BTreeMap<String, String>,
    pub schema: Option<crate::reader::SchemaRecord>,
}

pub(crate) struct Summary {
    pub channels: Vec<SummaryChannel>,
    pub stats: Option<Statistics>,
}

/// The file's summary, `None` when it has none or it cannot be trusted (the caller then
/// reads the data section instead); `Err` only when the file cannot be read at all.
pub(crate) fn read(file: &mut File) -> std::io::Result<Option<Summary>> {
    let len = file.metadata()?.len();
    if len < 8 + FOOTER_BYTES + 8 {
        return Ok(None);
    }
    let mut tail = [0u8; (FOOTER_BYTES + 8) as usize];
    file.seek(SeekFrom::Start(len - FOOTER_BYTES - 8))?;
    file.read_exact(&mut tail)?;
    let (footer, magic) = tail.split_at(FOOTER_BYTES as usize);
    if magic != MAGIC || footer[0] != 0x02 || u64_at(footer, 1) != FOOTER_BYTES - 9 {
        return Ok(None);
    }
    let summary_start = u64_at(footer, 9);
    let footer_start = len - FOOTER_BYTES - 8;
    if summary_start < 8 || summary_start > footer_start {
        return Ok(None); // 0: written without a summary
    }
    let size = footer_start - summary_start;
    if size > MAX_SUMMARY_BYTES {
        return Ok(None);
    }
    let mut section = vec![0u8; size as usize];
    file.seek(SeekFrom::Start(summary_start))?;
    file.read_exact(&mut section)?;
    Ok(parse_section(&section))
}

fn parse_section(mut rest: &[u8]) -> Option<Summary> {
    let mut schemas: BTreeMap<u16, crate::reader::SchemaRecord> = BTreeMap::new();
    let mut channels = Vec::new();
    let mut stats = None;
    while !rest.is_empty() {
        if rest.len() < 9 {
            return None;
        }
        let opcode = rest[0];
        let record_len = usize::try_from(u64_at(rest, 1)).ok()?;
        let data = rest.get(9..9usize.checked_add(record_len)?)?;
        rest = &rest[9 + record_len..];
        if !matches!(opcode, 0x03 | 0x04 | 0x0B) {
            continue; // indexes: not needed for topics and counts
        }
        check_lengths(opcode, data).ok()?;
        match mcap::parse_record(opcode, data).ok()? {
            Record::Schema { header, data } => {
                schemas.insert(
                    header.id,
                    crate::reader::SchemaRecord {
                        name: header.name,
                        encoding: header.encoding,
                        data: data.into_owned(),
                    },
                );
            }
            Record::Channel(c) => channels.push(c),
            Record::Statistics(s) => stats = Some(s),
            _ => {}
        }
    }
    // In id order, as the channels were numbered.
    channels.sort_by_key(|c| c.id);
    let channels = channels
        .into_iter()
        .map(|c| SummaryChannel {
            id: c.id,
            schema: schemas.get(&c.schema_id).cloned(),
            topic: c.topic,
            message_encoding: c.message_encoding,
            metadata: c.metadata,
        })
        .collect();
    Some(Summary { channels, stats })
}

fn u64_at(b: &[u8], at: usize) -> u64 {
    u64::from_le_bytes(b[at..at + 8].try_into().expect("8 bytes"))
}

/// Walks a record's fields and checks every length (string, byte array, map) against
/// the bytes that are left, for the records whose layout has them (MCAP spec, "Records").
pub(crate) fn check_lengths(opcode: u8, data: &[u8]) -> Result<(), String> {
    let mut c = Fields { data, at: 0 };
    match opcode {
        0x01 => {
            c.string("profile")?;
            c.string("library")?;
        }
        0x03 => {
            c.skip(2, "id")?;
            c.string("name")?;
            c.string("encoding")?;
            c.bytes32("data")?;
        }
        0x04 => {
            c.skip(2 + 2, "ids")?;
            c.string("topic")?;
            c.string("message_encoding")?;
            c.string_map("metadata")?;
        }
        0x06 => {
            c.skip(8 + 8 + 8 + 4, "chunk header")?;
            c.string("compression")?;
            c.bytes64("records")?;
        }
        0x07 => {
            c.skip(2, "channel_id")?;
            c.entries(8 + 8, "records")?;
        }
        0x08 => {
            c.skip(8 * 4, "chunk index header")?;
            c.entries(2 + 8, "message_index_offsets")?;
            c.skip(8, "message_index_length")?;
            c.string("compression")?;
        }
        0x09 => {
            c.skip(8 + 8, "times")?;
            c.string("name")?;
            c.string("media_type")?;
            c.bytes64("data")?;
        }
        0x0A => {
            c.skip(8 * 5, "attachment index header")?;
            c.string("name")?;
            c.string("media_type")?;
        }
        0x0B => {
            c.skip(8 + 2 + 4 * 4 + 8 + 8, "statistics")?;
            c.entries(2 + 8, "channel_message_counts")?;
        }
        0x0C => {
            c.string("name")?;
            c.string_map("metadata")?;
        }
        0x0D => {
            c.skip(8 + 8, "metadata index header")?;
            c.string("name")?;
        }
        _ => {} // fixed layouts (message, footer, data end, summary offset) or unknown
    }
    Ok(())
}

struct Fields<'a> {
    data: &'a [u8],
    at: usize,
}

impl Fields<'_> {
    fn left(&self) -> usize {
        self.data.len() - self.at
    }

    fn skip(&mut self, n: usize, what: &str) -> Result<(), String> {
        if n > self.left() {
            return Err(format!(
                "{what}: needs {n} bytes, the record has {} left",
                self.left()
            ));
        }
        self.at += n;
        Ok(())
    }

    fn len32(&mut self, what: &str) -> Result<usize, String> {
        let bytes = self
            .data
            .get(self.at..self.at + 4)
            .ok_or(format!("{what}: no length"))?;
        self.at += 4;
        Ok(u32::from_le_bytes(bytes.try_into().expect("4 bytes")) as usize)
    }

    fn string(&mut self, what: &str) -> Result<(), String> {
        let n = self.len32(what)?;
        self.skip(n, what)
    }

    fn bytes32(&mut self, what: &str) -> Result<(), String> {
        self.string(what)
    }

    /// An array or map of fixed-size entries, prefixed by its length in bytes: mcap reads
    /// whole entries until it has passed that length, so a length that is not a multiple
    /// would shift every field after it.
    fn entries(&mut self, entry_bytes: usize, what: &str) -> Result<(), String> {
        let n = self.len32(what)?;
        if n % entry_bytes != 0 {
            return Err(format!(
                "{what}: {n} bytes is not a whole number of {entry_bytes}-byte entries"
            ));
        }
        self.skip(n, what)
    }

    fn bytes64(&mut self, what: &str) -> Result<(), String> {
        let bytes = self
            .data
            .get(self.at..self.at + 8)
            .ok_or(format!("{what}: no length"))?;
        self.at += 8;
        let n = u64::from_le_bytes(bytes.try_into().expect("8 bytes"));
        self.skip(usize::try_from(n).unwrap_or(usize::MAX), what)
    }

    fn string_map(&mut self, what: &str) -> Result<(), String> {
        let n = self.len32(what)?;
        if n > self.left() {
            return Err(format!(
                "{what}: {n} bytes, the record has {} left",
                self.left()
            ));
        }
        let end = self.at + n;
        let mut inner = Fields {
            data: &self.data[..end],
            at: self.at,
        };
        while inner.at < end {
            inner.string(what)?;
            inner.string(what)?;
        }
        self.at = end;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn string(s: &str) -> Vec<u8> {
        let mut v = (s.len() as u32).to_le_bytes().to_vec();
        v.extend_from_slice(s.as_bytes());
        v
    }

    #[test]
    fn a_length_beyond_the_record_is_refused_before_mcap_sees_it() {
        let mut channel = vec![1, 0, 1, 0];
        channel.extend(string("/joint_states"));
        channel.extend(string("cdr"));
        let mut map = string("k");
        map.extend(string("v"));
        channel.extend((map.len() as u32).to_le_bytes());
        channel.extend(&map);
        assert_eq!(check_lengths(0x04, &channel), Ok(()));
        assert!(
            mcap::parse_record(0x04, &channel).is_ok(),
            "a valid channel"
        );
        // The topic's length says 4 GB: refused, nothing reserved.
        let mut bad = channel.clone();
        bad[4..8].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(check_lengths(0x04, &bad).unwrap_err().contains("topic"));
        // A metadata value that runs past the map.
        let mut bad = channel.clone();
        let n = bad.len();
        bad[n - 5..n - 1].copy_from_slice(&1000u32.to_le_bytes());
        assert!(check_lengths(0x04, &bad).is_err());
        // Cut short.
        assert!(check_lengths(0x04, &channel[..10]).is_err());
        // A chunk index whose offsets map is not whole entries (u16 -> u64, 10 bytes).
        let mut index = vec![0u8; 32];
        index.extend(20u32.to_le_bytes());
        for channel in [1u16, 2] {
            index.extend(channel.to_le_bytes());
            index.extend(0u64.to_le_bytes());
        }
        index.extend(0u64.to_le_bytes());
        index.extend(string("zstd"));
        index.extend([0u8; 16]);
        assert_eq!(check_lengths(0x08, &index), Ok(()));
        assert!(
            mcap::parse_record(0x08, &index).is_ok(),
            "a valid chunk index"
        );
        index[32] = 23;
        assert!(check_lengths(0x08, &index)
            .unwrap_err()
            .contains("whole number"));
    }
}
