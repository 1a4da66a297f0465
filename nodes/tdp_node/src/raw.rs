//! CDR payloads of any type, published and received without a Rust struct: what
//! `tdp bag play` republishes and `tdp bag record` / `tdp topic echo` receive.
//!
//! RustDDS adds and strips the 4-byte encapsulation header itself; these adapters pass
//! the body through untouched, so bytes go out exactly as they came in.

use rustdds::no_key::{Decode, DefaultDecoder, DeserializerAdapter, SerializerAdapter};
use rustdds::{bytes::Bytes, RepresentationIdentifier};

/// A payload as on the wire: encapsulation header + CDR body.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RawPayload {
    /// Header included, as rosbag2 stores it.
    pub payload: Vec<u8>,
}

impl RawPayload {
    /// The body after the 4-byte header, if the payload is little-endian CDR.
    fn body(&self) -> Option<&[u8]> {
        match ros2msg::cdr::split_header(&self.payload) {
            Ok((ros2msg::cdr::ByteOrder::Little, body)) => Some(body),
            _ => None,
        }
    }
}

#[derive(Debug, thiserror::Error)]
#[error("payload is not little-endian CDR (00 01 header); re-encode it before publishing")]
pub struct NotCdrLe;

/// RustDDS adapter: raw bytes in and out.
pub struct RawAdapter;

impl SerializerAdapter<RawPayload> for RawAdapter {
    type Error = NotCdrLe;

    fn output_encoding() -> RepresentationIdentifier {
        RepresentationIdentifier::CDR_LE
    }

    fn to_bytes(value: &RawPayload) -> Result<Bytes, NotCdrLe> {
        value.body().map(Bytes::copy_from_slice).ok_or(NotCdrLe)
    }
}

#[derive(Debug, thiserror::Error)]
#[error("unsupported representation {0:?}")]
pub struct UnsupportedRepresentation(RepresentationIdentifier);

impl DeserializerAdapter<RawPayload> for RawAdapter {
    type Error = UnsupportedRepresentation;
    type Decoded = RawPayload;

    fn supported_encodings() -> &'static [RepresentationIdentifier] {
        &[
            RepresentationIdentifier::CDR_LE,
            RepresentationIdentifier::CDR_BE,
        ]
    }

    fn transform_decoded(decoded: RawPayload) -> RawPayload {
        decoded
    }
}

/// Rebuilds the full payload (header + body) from what RustDDS hands over.
#[derive(Clone, Copy)]
pub struct RawDecoder;

impl<'de> Decode<'de, RawPayload> for RawDecoder {
    type Error = UnsupportedRepresentation;

    fn decode_bytes(
        self,
        input: &'de [u8],
        encoding: RepresentationIdentifier,
    ) -> Result<RawPayload, Self::Error> {
        let header: [u8; 4] = match encoding {
            RepresentationIdentifier::CDR_LE => [0, 1, 0, 0],
            RepresentationIdentifier::CDR_BE => [0, 0, 0, 0],
            other => return Err(UnsupportedRepresentation(other)),
        };
        let mut payload = Vec::with_capacity(input.len() + 4);
        payload.extend_from_slice(&header);
        payload.extend_from_slice(input);
        Ok(RawPayload { payload })
    }
}

impl DefaultDecoder<RawPayload> for RawAdapter {
    type Decoder = RawDecoder;
    const DECODER: RawDecoder = RawDecoder;
}

/// A writer of raw payloads on one topic.
pub type RawPublisher = rustdds::no_key::DataWriter<RawPayload, RawAdapter>;
/// A reader of raw payloads on one topic.
pub type RawSubscription = rustdds::no_key::SimpleDataReader<RawPayload, RawAdapter>;
