//! Identifiers. Every id renders (via `Display`) as exactly one key-expression chunk that is
//! also a valid MQTT topic level: no `/`, no wildcard or reserved characters.

use alloc::string::String;
use core::fmt;
use serde::{Deserialize, Serialize};

/// A robot of the fleet. Renders as its decimal number, e.g. `3`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct RobotId(pub u16);

/// An ArUco marker id (the marker on top of a robot). Renders as its decimal number.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct MarkerId(pub u16);

/// A ceiling camera. Renders as its decimal number.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct CameraId(pub u16);

macro_rules! display_number {
    ($($t:ty),*) => {$(
        impl fmt::Display for $t {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                write!(f, "{}", self.0)
            }
        }
    )*};
}
display_number!(RobotId, MarkerId, CameraId);

/// Why a string is not a valid name chunk.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum IdError {
    /// Empty names cannot form a key chunk.
    #[error("name is empty")]
    Empty,
    /// Longer than [`RunName::MAX_LEN`] bytes.
    #[error("name is {len} bytes long, at most {max} allowed")]
    TooLong {
        /// Length of the rejected name.
        len: usize,
        /// The limit.
        max: usize,
    },
    /// A character outside `[A-Za-z0-9_.-]` (would break a key or an MQTT topic).
    #[error("character {0:?} is not allowed (use A-Z a-z 0-9 _ . -)")]
    BadChar(char),
}

/// Name of an exploration run (also its recording folder `runs/<name>/`).
///
/// Validated on construction *and* on deserialisation, so a decoded message can never carry
/// a name that would break a key expression or a file path.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct RunName(String);

impl RunName {
    /// Longest accepted name, in bytes.
    pub const MAX_LEN: usize = 64;

    /// Validates `name` as one key chunk and file name.
    ///
    /// ```
    /// use protocol::RunName;
    /// assert!(RunName::new("lab-2026.12.12_a").is_ok());
    /// assert!(RunName::new("a/b").is_err());
    /// assert!(RunName::new("..").is_err());
    /// ```
    pub fn new(name: impl Into<String>) -> Result<Self, IdError> {
        let name = name.into();
        validate_chunk(&name)?;
        Ok(Self(name))
    }

    /// The name as text.
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

/// Checks that `s` is a safe single chunk: `[A-Za-z0-9_.-]{1,64}`, not `.` or `..`.
pub(crate) fn validate_chunk(s: &str) -> Result<(), IdError> {
    if s.is_empty() {
        return Err(IdError::Empty);
    }
    if s.len() > RunName::MAX_LEN {
        return Err(IdError::TooLong { len: s.len(), max: RunName::MAX_LEN });
    }
    if let Some(c) =
        s.chars().find(|c| !(c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.')))
    {
        return Err(IdError::BadChar(c));
    }
    if s == "." || s == ".." {
        return Err(IdError::BadChar('.'));
    }
    Ok(())
}

impl TryFrom<String> for RunName {
    type Error = IdError;
    fn try_from(value: String) -> Result<Self, Self::Error> {
        Self::new(value)
    }
}

impl From<RunName> for String {
    fn from(value: RunName) -> Self {
        value.0
    }
}

impl fmt::Display for RunName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}
