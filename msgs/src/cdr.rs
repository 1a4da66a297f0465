//! Typed CDR: the one place that turns a message struct into a ROS 2 payload and back.
//!
//! Payload = 4-byte encapsulation header + XCDR1 body (see [`ros2msg::cdr`]). Decoding
//! accepts either byte order, tolerates trailing bytes (real bags have them) and ignores
//! padding contents, as rclcpp does.

use byteorder::{BigEndian, LittleEndian};
use ros2msg::cdr::{split_header, ByteOrder, EncapsulationError, CDR_LE_HEADER};
use serde::{de::DeserializeOwned, Serialize};

#[derive(Debug, thiserror::Error)]
pub enum CdrError {
    #[error(transparent)]
    Encapsulation(#[from] EncapsulationError),
    #[error("{type_name}: {source}")]
    Body {
        type_name: &'static str,
        source: cdr_encoding::Error,
    },
}

/// Encodes `message` as a little-endian CDR payload, header included.
pub fn encode<T: Serialize>(message: &T) -> Result<Vec<u8>, CdrError> {
    let mut payload = Vec::with_capacity(64);
    encode_into(message, &mut payload)?;
    Ok(payload)
}

/// Like [`encode`], appending to `payload` (cleared first) so a caller can reuse it.
pub fn encode_into<T: Serialize>(message: &T, payload: &mut Vec<u8>) -> Result<(), CdrError> {
    payload.clear();
    payload.extend_from_slice(&CDR_LE_HEADER);
    // Alignment counts from the serializer's own start, i.e. from after the header.
    cdr_encoding::to_writer::<T, LittleEndian, _>(&mut *payload, message).map_err(|source| {
        CdrError::Body {
            type_name: std::any::type_name::<T>(),
            source,
        }
    })
}

/// Decodes a payload (header included) into `T`.
pub fn decode<T: DeserializeOwned>(payload: &[u8]) -> Result<T, CdrError> {
    let (order, body) = split_header(payload)?;
    let result = match order {
        ByteOrder::Little => cdr_encoding::from_bytes::<T, LittleEndian>(body),
        ByteOrder::Big => cdr_encoding::from_bytes::<T, BigEndian>(body),
    };
    result
        .map(|(message, _consumed)| message)
        .map_err(|source| CdrError::Body {
            type_name: std::any::type_name::<T>(),
            source,
        })
}
