//! CDR codec: the 4-byte encapsulation header, then the message in little-endian CDR
//! (the serialisation is delegated to the `cdr-encoding` crate through serde).
//!
//! Decoding is total: every input gives either a validated message or a typed
//! [`DecodeError`]; nothing here panics on bad bytes.

use byteorder::LittleEndian;
use serde::{Serialize, de::DeserializeOwned};

use crate::messages::MsgHeader;

/// The encapsulation header of little-endian plain CDR (`CDR_LE`), what ROS 2 writes.
pub const ENCAPSULATION_CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Largest payload accepted by [`decode`]. Shoal's largest messages (a long reference path)
/// stay well below it; anything bigger is rejected before any parsing.
pub const MAX_PAYLOAD_BYTES: usize = 1 << 20;

/// A message type of the protocol: serde for the layout, plus what the codec needs.
pub trait Message: Serialize + DeserializeOwned {
    /// `package/Name` as written in `.msg` files, e.g. `shoal_msgs/Imu`.
    const MSG_PATH: &'static str;

    /// The message's [`MsgHeader`] (stamp and sequence number), if it has one.
    fn header_stamp_seq(&self) -> Option<MsgHeader>;

    /// Checks everything the wire format cannot express: finite numbers, known enumeration
    /// values, bounded sequences, consistent lengths.
    fn validate(&self) -> Result<(), ValidationError>;
}

/// A value that the wire format can carry but the protocol does not allow.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ValidationError {
    /// A NaN or infinity where a number is required.
    #[error("field `{field}` is not finite")]
    NonFinite {
        /// Field path.
        field: &'static str,
    },
    /// An enumeration byte outside its defined constants.
    #[error("field `{field}` has unknown enumeration value {value}")]
    InvalidEnum {
        /// Field path.
        field: &'static str,
        /// The value found.
        value: u32,
    },
    /// A sequence or string longer than the protocol allows.
    #[error("field `{field}` has {len} elements, more than the maximum {max}")]
    TooLong {
        /// Field path.
        field: &'static str,
        /// Length found.
        len: usize,
        /// Maximum allowed.
        max: usize,
    },
    /// Any other out-of-range value.
    #[error("field `{field}` is invalid: {reason}")]
    InvalidValue {
        /// Field path.
        field: &'static str,
        /// What is wrong.
        reason: &'static str,
    },
}

/// Why a payload could not be decoded.
#[derive(Debug, thiserror::Error)]
pub enum DecodeError {
    /// The payload ends before the message does.
    #[error("payload truncated ({len} bytes)")]
    Truncated {
        /// Payload length.
        len: usize,
    },
    /// The first four bytes are not a little-endian CDR encapsulation header.
    #[error(
        "unsupported encapsulation header {header:02x?} (expected {ENCAPSULATION_CDR_LE:02x?})"
    )]
    Encapsulation {
        /// The bytes found (zero-padded when the payload is shorter).
        header: [u8; 4],
    },
    /// The payload is larger than [`MAX_PAYLOAD_BYTES`].
    #[error("payload of {len} bytes exceeds the maximum of {max}")]
    Oversize {
        /// Payload length.
        len: usize,
        /// The limit.
        max: usize,
    },
    /// Bytes left over after the message (beyond up to 3 zero alignment-padding bytes).
    #[error("{count} trailing bytes after the message")]
    TrailingBytes {
        /// How many.
        count: usize,
    },
    /// Structurally invalid CDR (bad boolean, bad UTF-8, ...).
    #[error("malformed CDR: {0}")]
    Malformed(String),
    /// Well-formed CDR carrying values the protocol does not allow.
    #[error(transparent)]
    Invalid(#[from] ValidationError),
}

/// Why a message could not be encoded.
#[derive(Debug, thiserror::Error)]
pub enum EncodeError {
    /// The message holds values the protocol does not allow; it would be rejected by every
    /// receiver, so it is not sent.
    #[error(transparent)]
    Invalid(#[from] ValidationError),
    /// The serialiser failed (only possible for sequences longer than `u32::MAX`).
    #[error("CDR serialisation failed: {0}")]
    Serialize(String),
}

/// The reason class of a rejected message, for counters (see `EstimatorStatistics`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum RejectReason {
    /// The key expression was not a valid Shoal key.
    Key,
    /// Truncated payload, trailing bytes or other malformed CDR.
    Truncated,
    /// Wrong encapsulation header.
    Encapsulation,
    /// Payload too large, or a sequence longer than allowed.
    Oversize,
    /// A NaN or infinity.
    NonFinite,
    /// Unknown enumeration value or other invalid value.
    Invalid,
}

impl DecodeError {
    /// The counter this error is counted under.
    pub fn reason(&self) -> RejectReason {
        match self {
            Self::Truncated { .. } | Self::TrailingBytes { .. } | Self::Malformed(_) => {
                RejectReason::Truncated
            }
            Self::Encapsulation { .. } => RejectReason::Encapsulation,
            Self::Oversize { .. } | Self::Invalid(ValidationError::TooLong { .. }) => {
                RejectReason::Oversize
            }
            Self::Invalid(ValidationError::NonFinite { .. }) => RejectReason::NonFinite,
            Self::Invalid(_) => RejectReason::Invalid,
        }
    }
}

/// Encodes `msg` (validated first) into a new buffer: header plus CDR.
pub fn encode<M: Message>(msg: &M) -> Result<Vec<u8>, EncodeError> {
    let mut buf = Vec::with_capacity(128);
    encode_into(msg, &mut buf)?;
    Ok(buf)
}

/// Encodes `msg` into `buf`, replacing its contents; lets a publisher reuse one allocation.
pub fn encode_into<M: Message>(msg: &M, buf: &mut Vec<u8>) -> Result<(), EncodeError> {
    msg.validate()?;
    buf.clear();
    buf.extend_from_slice(&ENCAPSULATION_CDR_LE);
    // Alignment in CDR counts from the end of the encapsulation header, which is what a
    // fresh serializer writing into the rest of the buffer does.
    cdr_encoding::to_writer::<M, LittleEndian, _>(&mut *buf, msg)
        .map_err(|e| EncodeError::Serialize(e.to_string()))
}

/// Decodes and validates one message.
pub fn decode<M: Message>(payload: &[u8]) -> Result<M, DecodeError> {
    if payload.len() > MAX_PAYLOAD_BYTES {
        return Err(DecodeError::Oversize {
            len: payload.len(),
            max: MAX_PAYLOAD_BYTES,
        });
    }
    let Some((header, body)) = payload.split_first_chunk::<4>() else {
        let mut header = [0u8; 4];
        header[..payload.len()].copy_from_slice(payload);
        return Err(DecodeError::Encapsulation { header });
    };
    // Byte 1 is the representation identifier (0x01 = CDR little endian); bytes 2-3 are
    // options, which ROS 2 writers leave zero or use to signal final padding: ignored.
    if header[0] != 0x00 || header[1] != 0x01 {
        return Err(DecodeError::Encapsulation { header: *header });
    }
    let (msg, consumed) =
        cdr_encoding::from_bytes::<M, LittleEndian>(body).map_err(|e| match e {
            cdr_encoding::Error::Eof => DecodeError::Truncated { len: payload.len() },
            other => DecodeError::Malformed(other.to_string()),
        })?;
    let rest = &body[consumed.min(body.len())..];
    if rest.len() > 3 || rest.iter().any(|&b| b != 0) {
        return Err(DecodeError::TrailingBytes { count: rest.len() });
    }
    msg.validate()?;
    Ok(msg)
}

#[cfg(test)]
#[path = "roundtrip_tests.rs"]
mod roundtrip_tests;
