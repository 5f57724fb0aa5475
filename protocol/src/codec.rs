//! The wire codec: **the only module that names the encoding** (postcard).
//!
//! Every payload is a 3-byte header followed by the postcard body:
//!
//! | byte | meaning |
//! |---|---|
//! | 0 | magic `0xF1` (rejects stray non-fleet payloads cheaply) |
//! | 1 | [`PROTOCOL_VERSION`] |
//! | 2 | [`MessageKind`] |
//!
//! Decoding never panics: truncated, oversized, wrong-version, wrong-kind, trailing or
//! garbage input gives a [`DecodeError`]. Payloads longer than [`MAX_MESSAGE_BYTES`] are
//! rejected before any parsing, which also bounds what a decode can allocate.
//!
//! Decoding accepts non-canonical varints (postcard does), so two different byte strings
//! may decode to the same message; `encode` always writes the canonical form. Do not use
//! raw payload bytes as a message identity: use ids and sequence numbers.
//!
//! ```
//! use protocol::{codec, Control};
//! let bytes = codec::encode(&Control::Pause).unwrap();
//! assert_eq!(bytes, [0xF1, protocol::PROTOCOL_VERSION, 10, 1]);
//! assert_eq!(codec::decode::<Control>(&bytes).unwrap(), Control::Pause);
//! assert!(codec::decode::<Control>(&bytes[..2]).is_err());
//! ```

use crate::map_delta::MapDelta;
use crate::msg::{
    Control, GlobalMap, LocalMap, MarkerPose, NodeInfo, NodeStats, PoseEstimate, RobotStatus, Scan,
    TargetAssignment, Telemetry,
};
use alloc::string::{String, ToString};
use alloc::vec::Vec;
use core::fmt;
use serde::Serialize;
use serde::de::DeserializeOwned;

/// Version of the wire format. Bump it with every change of a message's bytes.
pub const PROTOCOL_VERSION: u8 = 4;

/// First header byte of every fleet payload.
pub const MAGIC: u8 = 0xF1;

/// Header length in bytes.
pub const HEADER_LEN: usize = 3;

/// Largest accepted payload, header included (2 MiB: a 10 000-vertex global map is ~100 kB).
pub const MAX_MESSAGE_BYTES: usize = 2 * 1024 * 1024;

/// Largest message sent in parts, header included (a global map of
/// [`MAX_MAP_VERTICES`](crate::check::MAX_MAP_VERTICES) fits).
pub const MAX_ASSEMBLED_BYTES: usize = 32 * 1024 * 1024;

/// Body bytes of one [`MessagePart`] (well inside [`MAX_MESSAGE_BYTES`]).
pub const PART_BYTES: usize = 1024 * 1024;

/// The kind byte of the header: which message type the body holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum MessageKind {
    /// [`Scan`]
    Scan = 1,
    /// [`PoseEstimate`]
    PoseEstimate = 2,
    /// [`LocalMap`]
    LocalMap = 3,
    /// [`GlobalMap`]
    GlobalMap = 4,
    /// [`TargetAssignment`]
    TargetAssignment = 5,
    /// [`RobotStatus`]
    RobotStatus = 6,
    /// [`Telemetry`]
    Telemetry = 7,
    /// [`MarkerPose`]
    MarkerPose = 8,
    /// [`NodeStats`]
    NodeStats = 9,
    /// [`Control`]
    Control = 10,
    /// [`NodeInfo`]
    NodeInfo = 11,
    /// [`MapDelta`]
    MapDelta = 12,
    /// [`MessagePart`]
    MessagePart = 13,
}

impl MessageKind {
    /// Every kind, in byte order.
    pub const ALL: [MessageKind; 13] = [
        Self::Scan,
        Self::PoseEstimate,
        Self::LocalMap,
        Self::GlobalMap,
        Self::TargetAssignment,
        Self::RobotStatus,
        Self::Telemetry,
        Self::MarkerPose,
        Self::NodeStats,
        Self::Control,
        Self::NodeInfo,
        Self::MapDelta,
        Self::MessagePart,
    ];

    /// The kind for a header byte.
    pub fn from_byte(byte: u8) -> Option<Self> {
        Self::ALL.into_iter().find(|k| *k as u8 == byte)
    }
}

impl fmt::Display for MessageKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Debug::fmt(self, f)
    }
}

/// A type that travels on the wire under a fixed [`MessageKind`].
pub trait WireMessage: Serialize + DeserializeOwned {
    /// Its header kind.
    const KIND: MessageKind;
}

macro_rules! wire {
    ($($t:ident),*) => {$(
        impl WireMessage for $t {
            const KIND: MessageKind = MessageKind::$t;
        }
    )*};
}
wire!(
    Scan,
    PoseEstimate,
    LocalMap,
    GlobalMap,
    TargetAssignment,
    RobotStatus,
    Telemetry,
    MarkerPose,
    NodeStats,
    Control,
    NodeInfo,
    MapDelta,
    MessagePart
);

/// Why a payload could not be encoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EncodeError {
    /// The encoded message would exceed [`MAX_MESSAGE_BYTES`].
    #[error("encoded {kind} is {len} bytes, more than the {max}-byte limit")]
    Oversized {
        /// Message kind.
        kind: MessageKind,
        /// Encoded length.
        len: usize,
        /// The limit.
        max: usize,
    },
    /// The serializer failed (should not happen for fleet's types).
    #[error("cannot encode {kind}: {reason}")]
    Serialize {
        /// Message kind.
        kind: MessageKind,
        /// Serializer message.
        reason: String,
    },
}

/// Why a payload could not be decoded. Every variant names what was wrong so a receiver
/// can log it and count it.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// Shorter than the header.
    #[error("payload of {len} bytes is shorter than the {HEADER_LEN}-byte header")]
    Truncated {
        /// Received length.
        len: usize,
    },
    /// Longer than [`MAX_MESSAGE_BYTES`]; not parsed at all.
    #[error("payload of {len} bytes exceeds the {max}-byte limit")]
    Oversized {
        /// Received length.
        len: usize,
        /// The limit.
        max: usize,
    },
    /// First byte is not [`MAGIC`]: not a fleet payload.
    #[error("not a fleet payload (first byte {found:#04x}, expected {MAGIC:#04x})")]
    BadMagic {
        /// The byte found.
        found: u8,
    },
    /// Produced by another protocol version.
    #[error("protocol version {found} is not supported (this build speaks {supported})")]
    UnsupportedVersion {
        /// Version in the header.
        found: u8,
        /// [`PROTOCOL_VERSION`].
        supported: u8,
    },
    /// The kind byte names no known message.
    #[error("unknown message kind {0}")]
    UnknownKind(u8),
    /// A valid header of another message kind than the one asked for.
    #[error("expected a {expected} message, got {found}")]
    WrongKind {
        /// Kind asked for.
        expected: MessageKind,
        /// Kind in the header.
        found: MessageKind,
    },
    /// The body does not parse as the message (truncated body, bad enum tag, bad UTF-8,
    /// invalid run name, …).
    #[error("malformed {kind} body: {reason}")]
    Malformed {
        /// Kind in the header.
        kind: MessageKind,
        /// Parser message.
        reason: String,
    },
    /// Bytes left over after a complete message.
    #[error("{extra} trailing bytes after a complete {kind} message")]
    TrailingBytes {
        /// Kind in the header.
        kind: MessageKind,
        /// Number of extra bytes.
        extra: usize,
    },
}

/// Encodes `msg` with its header.
pub fn encode<M: WireMessage>(msg: &M) -> Result<Vec<u8>, EncodeError> {
    let mut out = Vec::with_capacity(64);
    out.extend_from_slice(&[MAGIC, PROTOCOL_VERSION, M::KIND as u8]);
    let out = postcard::to_extend(msg, out)
        .map_err(|e| EncodeError::Serialize { kind: M::KIND, reason: e.to_string() })?;
    if out.len() > MAX_MESSAGE_BYTES {
        return Err(EncodeError::Oversized {
            kind: M::KIND,
            len: out.len(),
            max: MAX_MESSAGE_BYTES,
        });
    }
    Ok(out)
}

/// Checks the header and returns the kind and the body.
pub fn peek_kind(bytes: &[u8]) -> Result<(MessageKind, &[u8]), DecodeError> {
    peek_kind_within(bytes, MAX_MESSAGE_BYTES)
}

fn peek_kind_within(bytes: &[u8], max: usize) -> Result<(MessageKind, &[u8]), DecodeError> {
    if bytes.len() > max {
        return Err(DecodeError::Oversized { len: bytes.len(), max });
    }
    let [magic, version, kind, body @ ..] = bytes else {
        return Err(DecodeError::Truncated { len: bytes.len() });
    };
    if *magic != MAGIC {
        return Err(DecodeError::BadMagic { found: *magic });
    }
    if *version != PROTOCOL_VERSION {
        return Err(DecodeError::UnsupportedVersion {
            found: *version,
            supported: PROTOCOL_VERSION,
        });
    }
    let kind = MessageKind::from_byte(*kind).ok_or(DecodeError::UnknownKind(*kind))?;
    Ok((kind, body))
}

/// Decodes a message of type `M`, checking header, size and that nothing trails it.
pub fn decode<M: WireMessage>(bytes: &[u8]) -> Result<M, DecodeError> {
    let (kind, body) = peek_kind(bytes)?;
    if kind != M::KIND {
        return Err(DecodeError::WrongKind { expected: M::KIND, found: kind });
    }
    decode_body(kind, body)
}

fn decode_body<M: DeserializeOwned>(kind: MessageKind, body: &[u8]) -> Result<M, DecodeError> {
    let (msg, rest) = postcard::take_from_bytes::<M>(body)
        .map_err(|e| DecodeError::Malformed { kind, reason: e.to_string() })?;
    if !rest.is_empty() {
        return Err(DecodeError::TrailingBytes { kind, extra: rest.len() });
    }
    Ok(msg)
}

/// Any fleet message, for receivers (recorders, bridges) that take every kind.
#[derive(Debug, Clone, PartialEq)]
#[allow(missing_docs)]
pub enum AnyMessage {
    Scan(Scan),
    PoseEstimate(PoseEstimate),
    LocalMap(LocalMap),
    GlobalMap(GlobalMap),
    TargetAssignment(TargetAssignment),
    RobotStatus(RobotStatus),
    Telemetry(Telemetry),
    MarkerPose(MarkerPose),
    NodeStats(NodeStats),
    Control(Control),
    NodeInfo(NodeInfo),
    MapDelta(MapDelta),
    MessagePart(MessagePart),
}

impl AnyMessage {
    /// The header kind of the message held.
    pub fn kind(&self) -> MessageKind {
        match self {
            Self::Scan(_) => MessageKind::Scan,
            Self::PoseEstimate(_) => MessageKind::PoseEstimate,
            Self::LocalMap(_) => MessageKind::LocalMap,
            Self::GlobalMap(_) => MessageKind::GlobalMap,
            Self::TargetAssignment(_) => MessageKind::TargetAssignment,
            Self::RobotStatus(_) => MessageKind::RobotStatus,
            Self::Telemetry(_) => MessageKind::Telemetry,
            Self::MarkerPose(_) => MessageKind::MarkerPose,
            Self::NodeStats(_) => MessageKind::NodeStats,
            Self::Control(_) => MessageKind::Control,
            Self::NodeInfo(_) => MessageKind::NodeInfo,
            Self::MapDelta(_) => MessageKind::MapDelta,
            Self::MessagePart(_) => MessageKind::MessagePart,
        }
    }
}

/// Decodes a message of type `M` that was sent in parts and put together by a
/// [`Reassembly`] (up to [`MAX_ASSEMBLED_BYTES`]). The kind is checked before anything is
/// parsed: only the kind the receiver expects in parts (a [`GlobalMap`]) is decoded.
pub fn decode_assembled<M: WireMessage>(bytes: &[u8]) -> Result<M, DecodeError> {
    let (kind, body) = peek_kind_within(bytes, MAX_ASSEMBLED_BYTES)?;
    if kind != M::KIND {
        return Err(DecodeError::WrongKind { expected: M::KIND, found: kind });
    }
    decode_body(kind, body)
}

/// Decodes whichever message the header names.
pub fn decode_any(bytes: &[u8]) -> Result<AnyMessage, DecodeError> {
    let (kind, body) = peek_kind(bytes)?;
    Ok(match kind {
        MessageKind::Scan => AnyMessage::Scan(decode_body(kind, body)?),
        MessageKind::PoseEstimate => AnyMessage::PoseEstimate(decode_body(kind, body)?),
        MessageKind::LocalMap => AnyMessage::LocalMap(decode_body(kind, body)?),
        MessageKind::GlobalMap => AnyMessage::GlobalMap(decode_body(kind, body)?),
        MessageKind::TargetAssignment => AnyMessage::TargetAssignment(decode_body(kind, body)?),
        MessageKind::RobotStatus => AnyMessage::RobotStatus(decode_body(kind, body)?),
        MessageKind::Telemetry => AnyMessage::Telemetry(decode_body(kind, body)?),
        MessageKind::MarkerPose => AnyMessage::MarkerPose(decode_body(kind, body)?),
        MessageKind::NodeStats => AnyMessage::NodeStats(decode_body(kind, body)?),
        MessageKind::Control => AnyMessage::Control(decode_body(kind, body)?),
        MessageKind::NodeInfo => AnyMessage::NodeInfo(decode_body(kind, body)?),
        MessageKind::MapDelta => AnyMessage::MapDelta(decode_body(kind, body)?),
        MessageKind::MessagePart => AnyMessage::MessagePart(decode_body(kind, body)?),
    })
}

/// Encodes whichever message `msg` holds (the inverse of [`decode_any`]; one exhaustive
/// match here, so the fuzz targets and tests cannot fall behind a new kind).
pub fn encode_any(msg: &AnyMessage) -> Result<Vec<u8>, EncodeError> {
    match msg {
        AnyMessage::Scan(m) => encode(m),
        AnyMessage::PoseEstimate(m) => encode(m),
        AnyMessage::LocalMap(m) => encode(m),
        AnyMessage::GlobalMap(m) => encode(m),
        AnyMessage::TargetAssignment(m) => encode(m),
        AnyMessage::RobotStatus(m) => encode(m),
        AnyMessage::Telemetry(m) => encode(m),
        AnyMessage::MarkerPose(m) => encode(m),
        AnyMessage::NodeStats(m) => encode(m),
        AnyMessage::Control(m) => encode(m),
        AnyMessage::NodeInfo(m) => encode(m),
        AnyMessage::MapDelta(m) => encode(m),
        AnyMessage::MessagePart(m) => encode(m),
    }
}

/// One piece of a message too large for one payload: the encoded message (header and
/// body) cut into consecutive slices, sent in order.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, serde::Deserialize)]
pub struct MessagePart {
    /// Identifies the message the part belongs to (for a global map: its version).
    pub id: u64,
    /// Length of the whole encoded message, bytes.
    pub total_len: u32,
    /// Where this part starts in it.
    pub offset: u32,
    /// The slice.
    pub bytes: Vec<u8>,
}

/// Encodes `msg` as one payload when it fits in [`MAX_MESSAGE_BYTES`], else as
/// [`MessagePart`]s of [`PART_BYTES`] each (up to [`MAX_ASSEMBLED_BYTES`] in all).
///
/// ```
/// use protocol::codec::{self, Reassembly};
/// use protocol::fixtures;
/// let map = fixtures::global_map();
/// let payloads = codec::encode_parts(&map, map.version).unwrap();
/// assert_eq!(payloads, vec![codec::encode(&map).unwrap()]); // small: one payload
/// ```
pub fn encode_parts<M: WireMessage>(msg: &M, id: u64) -> Result<Vec<Vec<u8>>, EncodeError> {
    let mut whole = Vec::with_capacity(64);
    whole.extend_from_slice(&[MAGIC, PROTOCOL_VERSION, M::KIND as u8]);
    let whole = postcard::to_extend(msg, whole)
        .map_err(|e| EncodeError::Serialize { kind: M::KIND, reason: e.to_string() })?;
    if whole.len() <= MAX_MESSAGE_BYTES {
        return Ok(alloc::vec![whole]);
    }
    let total_len = u32::try_from(whole.len()).ok().filter(|n| *n as usize <= MAX_ASSEMBLED_BYTES);
    let Some(total_len) = total_len else {
        return Err(EncodeError::Oversized {
            kind: M::KIND,
            len: whole.len(),
            max: MAX_ASSEMBLED_BYTES,
        });
    };
    let mut parts = Vec::new();
    for (i, slice) in whole.chunks(PART_BYTES).enumerate() {
        let offset = u32::try_from(i * PART_BYTES).unwrap_or(u32::MAX);
        parts.push(encode(&MessagePart { id, total_len, offset, bytes: slice.to_vec() })?);
    }
    Ok(parts)
}

/// Why a [`MessagePart`] was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum PartError {
    /// It announces a message larger than [`MAX_ASSEMBLED_BYTES`], or runs past its end.
    #[error("part at {offset} of {len} bytes for a {total_len}-byte message (limit {max})")]
    TooLarge {
        /// Part offset.
        offset: u32,
        /// Part length.
        len: usize,
        /// Announced total.
        total_len: u32,
        /// [`MAX_ASSEMBLED_BYTES`].
        max: usize,
    },
    /// Not the part that comes next (parts are sent in order; a lost one loses the message).
    #[error("part at {offset} of message {id}, expected {expected}")]
    OutOfOrder {
        /// Message id.
        id: u64,
        /// Offset received.
        offset: u32,
        /// Offset expected.
        expected: usize,
    },
}

/// Puts [`MessagePart`]s back together: one message at a time, taken in order, memory
/// bounded by what actually arrived (never by what a part announces). A part of another
/// message starts over; a gap drops the message.
///
/// ```
/// use protocol::codec::{MessagePart, Reassembly};
/// let mut r = Reassembly::default();
/// let part = |offset: u32, bytes: &[u8]| MessagePart { id: 1, total_len: 4, offset, bytes: bytes.to_vec() };
/// assert_eq!(r.push(&part(0, &[1, 2])), Ok(None));
/// assert_eq!(r.push(&part(2, &[3, 4])), Ok(Some(vec![1, 2, 3, 4])));
/// assert!(r.push(&part(2, &[3, 4])).is_err()); // no start: out of order
/// ```
#[derive(Debug, Default)]
pub struct Reassembly {
    id: Option<u64>,
    total_len: u32,
    bytes: Vec<u8>,
}

impl Reassembly {
    /// Takes one part; returns the whole message once its last part is in.
    pub fn push(&mut self, part: &MessagePart) -> Result<Option<Vec<u8>>, PartError> {
        let end = (part.offset as usize).saturating_add(part.bytes.len());
        if part.total_len as usize > MAX_ASSEMBLED_BYTES || end > part.total_len as usize {
            return Err(PartError::TooLarge {
                offset: part.offset,
                len: part.bytes.len(),
                total_len: part.total_len,
                max: MAX_ASSEMBLED_BYTES,
            });
        }
        if part.offset == 0 {
            self.id = Some(part.id);
            self.total_len = part.total_len;
            self.bytes.clear();
        }
        let expected = self.bytes.len();
        if self.id != Some(part.id)
            || self.total_len != part.total_len
            || part.offset as usize != expected
            || part.bytes.is_empty()
        {
            self.id = None;
            self.bytes = Vec::new();
            return Err(PartError::OutOfOrder { id: part.id, offset: part.offset, expected });
        }
        self.bytes.extend_from_slice(&part.bytes);
        if self.bytes.len() == self.total_len as usize {
            self.id = None;
            return Ok(Some(core::mem::take(&mut self.bytes)));
        }
        Ok(None)
    }
}
