//! The encapsulation header in front of every ROS 2 payload (DDS-XTYPES 7.6.3.1.2).
//!
//! ROS 2 sends and rosbag2 stores plain CDR (XCDR1): `00 01 00 00` for little endian,
//! `00 00 00 00` for big endian. Alignment counts from the byte after the header.

/// The header ROS 2 writes on little-endian machines (CDR_LE, options 0).
pub const CDR_LE_HEADER: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ByteOrder {
    Little,
    Big,
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EncapsulationError {
    #[error("payload of {0} bytes is shorter than the 4-byte CDR encapsulation header")]
    TooShort(usize),
    #[error("unsupported data representation 0x{0:04x} ({1}); ROS 2 uses plain CDR (0x0001 little endian, 0x0000 big endian)")]
    Unsupported(u16, &'static str),
}

/// Splits a payload into its byte order and the CDR body after the header.
pub fn split_header(payload: &[u8]) -> Result<(ByteOrder, &[u8]), EncapsulationError> {
    if payload.len() < 4 {
        return Err(EncapsulationError::TooShort(payload.len()));
    }
    let id = u16::from_be_bytes([payload[0], payload[1]]);
    let order = match id {
        0x0000 => ByteOrder::Big,
        0x0001 => ByteOrder::Little,
        0x0002 | 0x0003 => return Err(EncapsulationError::Unsupported(id, "parameter-list CDR")),
        0x0006..=0x000b => return Err(EncapsulationError::Unsupported(id, "XCDR2")),
        _ => return Err(EncapsulationError::Unsupported(id, "unknown")),
    };
    Ok((order, &payload[4..]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn headers() {
        assert_eq!(
            split_header(&[0, 1, 0, 0, 7]).unwrap(),
            (ByteOrder::Little, &[7u8][..])
        );
        assert_eq!(split_header(&[0, 0, 0, 0]).unwrap().0, ByteOrder::Big);
        assert_eq!(split_header(&[0, 1]), Err(EncapsulationError::TooShort(2)));
        assert!(split_header(&[0, 7, 0, 0])
            .unwrap_err()
            .to_string()
            .contains("XCDR2"));
    }
}
