//! Marker dictionaries: OpenCV's predefined ones by name, and custom ones generated for a
//! large inter-marker distance (the seed's approach), stored as a small JSON file.
//!
//! A marker of size `k` is a `k × k` grid of bits (1 = white) inside a black border. The
//! camera sees it in any of four rotations, so the distance between two markers is the
//! smallest Hamming distance between one and any rotation of the other, and a marker must
//! also be far from its own rotations (else its heading is ambiguous). A dictionary whose
//! markers are at least `d` apart lets the detector correct `⌊(d − 1) / 2⌋` wrong bits and
//! still never read one robot's marker as another's.
//!
//! [`generate`] picks markers greedily: at each step it draws `candidates_per_marker`
//! random grids from a seeded generator and keeps the one whose smallest distance to the
//! markers already chosen (and to its own rotations) is largest. Same seed, same
//! dictionary. For eight robots this finds 4×4 dictionaries with distance 5–6, where
//! OpenCV's `DICT_4X4_50` guarantees 4 over its fifty markers.
//!
//! ```
//! use camera_tracker::dictionary::{generate, CustomDictionary};
//! let dict = generate(8, 4, 7, 500).unwrap();
//! assert_eq!(dict.markers.len(), 8);
//! assert!(dict.min_distance >= 4);
//! let again = CustomDictionary::from_json(&dict.to_json()).unwrap();
//! assert_eq!(again, dict);
//! ```

use rand::{Rng, SeedableRng, rngs::StdRng};
use serde::{Deserialize, Serialize};

/// Format name written into dictionary files.
pub const FORMAT: &str = "fleet-aruco-dictionary";
/// Version of the dictionary file format.
pub const FORMAT_VERSION: u32 = 1;
/// Marker sizes a custom dictionary may have (OpenCV's own range for predefined ones).
pub const MARKER_SIZES: std::ops::RangeInclusive<usize> = 3..=8;

/// OpenCV's predefined dictionaries, by the names OpenCV gives them, with their index in
/// `cv::aruco::PREDEFINED_DICTIONARY_NAME` (OpenCV 4.6).
pub const PREDEFINED: [(&str, i32); 21] = [
    ("DICT_4X4_50", 0),
    ("DICT_4X4_100", 1),
    ("DICT_4X4_250", 2),
    ("DICT_4X4_1000", 3),
    ("DICT_5X5_50", 4),
    ("DICT_5X5_100", 5),
    ("DICT_5X5_250", 6),
    ("DICT_5X5_1000", 7),
    ("DICT_6X6_50", 8),
    ("DICT_6X6_100", 9),
    ("DICT_6X6_250", 10),
    ("DICT_6X6_1000", 11),
    ("DICT_7X7_50", 12),
    ("DICT_7X7_100", 13),
    ("DICT_7X7_250", 14),
    ("DICT_7X7_1000", 15),
    ("DICT_ARUCO_ORIGINAL", 16),
    ("DICT_APRILTAG_16h5", 17),
    ("DICT_APRILTAG_25h9", 18),
    ("DICT_APRILTAG_36h10", 19),
    ("DICT_APRILTAG_36h11", 20),
];

/// The number of a predefined dictionary, by OpenCV's name (case-insensitive, the `DICT_`
/// prefix optional).
pub fn predefined(name: &str) -> Option<i32> {
    let upper = name.trim().to_ascii_uppercase();
    let full = if upper.starts_with("DICT_") { upper } else { format!("DICT_{upper}") };
    PREDEFINED.iter().find(|(n, _)| n.eq_ignore_ascii_case(&full)).map(|&(_, id)| id)
}

/// Why a dictionary could not be made or read.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum DictionaryError {
    /// Marker size outside [`MARKER_SIZES`].
    #[error("marker size {0} is outside 3..=8 bits")]
    MarkerSize(usize),
    /// No markers asked for, or more than the grid can tell apart.
    #[error("cannot make {count} distinct {size}x{size} markers")]
    Count {
        /// Markers asked for.
        count: usize,
        /// Marker size.
        size: usize,
    },
    /// The file is not a dictionary of this format.
    #[error("not a {FORMAT} file: {0}")]
    Format(String),
}

/// Most markers a custom dictionary may have (OpenCV's largest predefined has 1000).
pub const MAX_MARKERS: usize = 1000;

/// A custom dictionary.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CustomDictionary {
    /// Always [`FORMAT`].
    pub format: String,
    /// Always [`FORMAT_VERSION`].
    pub version: u32,
    /// Bits per side.
    pub marker_size: usize,
    /// Bits the detector may correct: `⌊(min_distance − 1) / 2⌋`.
    pub max_correction_bits: usize,
    /// Smallest distance between two markers or a marker and its own rotations.
    pub min_distance: usize,
    /// Seed it was generated with (for the record).
    pub seed: u64,
    /// One string per marker id, `marker_size²` characters `0`/`1`, row by row, 1 = white.
    pub markers: Vec<String>,
}

/// A marker's bits, row by row.
type Bits = Vec<bool>;

fn rotate(bits: &[bool], size: usize) -> Bits {
    // 90° clockwise: new (r, c) = old (size − 1 − c, r).
    (0..size * size)
        .map(|i| {
            let (r, c) = (i / size, i % size);
            bits[(size - 1 - c) * size + r]
        })
        .collect()
}

fn hamming(a: &[bool], b: &[bool]) -> usize {
    a.iter().zip(b).filter(|(x, y)| x != y).count()
}

/// Distance of `bits` to its own rotations by 90°, 180° and 270°.
fn self_distance(bits: &[bool], size: usize) -> usize {
    let mut r = bits.to_vec();
    (0..3)
        .map(|_| {
            r = rotate(&r, size);
            hamming(bits, &r)
        })
        .min()
        .unwrap_or(0)
}

/// Smallest distance between `a` and any rotation of `b`.
fn distance(a: &[bool], b: &[bool], size: usize) -> usize {
    let mut r = b.to_vec();
    let mut best = hamming(a, &r);
    for _ in 0..3 {
        r = rotate(&r, size);
        best = best.min(hamming(a, &r));
    }
    best
}

/// Generates `count` markers of `size × size` bits (see the module documentation).
pub fn generate(
    count: usize,
    size: usize,
    seed: u64,
    candidates_per_marker: usize,
) -> Result<CustomDictionary, DictionaryError> {
    if !MARKER_SIZES.contains(&size) {
        return Err(DictionaryError::MarkerSize(size));
    }
    // A grid has 2^(size²) patterns, a quarter of them up to rotation.
    let distinct = 1u128 << (size * size).min(100);
    if count == 0
        || count > MAX_MARKERS
        || u128::try_from(count).unwrap_or(u128::MAX) > distinct / 4
    {
        return Err(DictionaryError::Count { count, size });
    }
    let mut rng = StdRng::seed_from_u64(seed);
    let mut chosen: Vec<Bits> = Vec::with_capacity(count);
    let mut min_distance = usize::MAX;
    for _ in 0..count {
        let mut best: Option<(usize, Bits)> = None;
        for _ in 0..candidates_per_marker.max(1) {
            let candidate: Bits = (0..size * size).map(|_| rng.random::<bool>()).collect();
            let score = chosen
                .iter()
                .map(|m| distance(&candidate, m, size))
                .chain(std::iter::once(self_distance(&candidate, size)))
                .min()
                .unwrap_or(0);
            if best.as_ref().is_none_or(|(s, _)| score > *s) {
                best = Some((score, candidate));
            }
        }
        let (score, bits) = best.ok_or(DictionaryError::Count { count, size })?;
        if score == 0 {
            return Err(DictionaryError::Count { count, size });
        }
        min_distance = min_distance.min(score);
        chosen.push(bits);
    }
    Ok(CustomDictionary {
        format: FORMAT.to_owned(),
        version: FORMAT_VERSION,
        marker_size: size,
        max_correction_bits: (min_distance - 1) / 2,
        min_distance,
        seed,
        markers: chosen
            .iter()
            .map(|b| b.iter().map(|&w| if w { '1' } else { '0' }).collect())
            .collect(),
    })
}

impl CustomDictionary {
    /// The file's text.
    pub fn to_json(&self) -> String {
        let mut text = serde_json::to_string_pretty(self).unwrap_or_default();
        text.push('\n');
        text
    }

    /// Reads and checks a dictionary file's text: format, sizes, bits, and that the stored
    /// distance is the true one (a hand-edited file cannot claim more correction than its
    /// markers allow).
    pub fn from_json(text: &str) -> Result<Self, DictionaryError> {
        let text = text.strip_prefix('\u{feff}').unwrap_or(text);
        let dict: Self =
            serde_json::from_str(text).map_err(|e| DictionaryError::Format(e.to_string()))?;
        if dict.markers.len() > MAX_MARKERS {
            return Err(DictionaryError::Count {
                count: dict.markers.len(),
                size: dict.marker_size,
            });
        }
        if dict.format != FORMAT || dict.version != FORMAT_VERSION {
            return Err(DictionaryError::Format(format!(
                "format {:?} version {}, expected {FORMAT:?} version {FORMAT_VERSION}",
                dict.format, dict.version
            )));
        }
        if !MARKER_SIZES.contains(&dict.marker_size) {
            return Err(DictionaryError::MarkerSize(dict.marker_size));
        }
        let bits = dict.bits().ok_or_else(|| {
            DictionaryError::Format(format!(
                "every marker must be {} characters 0 or 1",
                dict.marker_size * dict.marker_size
            ))
        })?;
        if bits.is_empty() {
            return Err(DictionaryError::Count { count: 0, size: dict.marker_size });
        }
        let true_distance = min_distance(&bits, dict.marker_size);
        if true_distance == 0 {
            return Err(DictionaryError::Format(
                "two markers are the same (or one is its own rotation): ids would be ambiguous"
                    .into(),
            ));
        }
        if true_distance != dict.min_distance
            || dict.max_correction_bits > true_distance.saturating_sub(1) / 2
        {
            return Err(DictionaryError::Format(format!(
                "the markers are {true_distance} bits apart, the file says min_distance {} and \
                 max_correction_bits {}",
                dict.min_distance, dict.max_correction_bits
            )));
        }
        Ok(dict)
    }

    /// Every marker's bits, row by row (`None` if a string is malformed).
    pub fn bits(&self) -> Option<Vec<Bits>> {
        let n = self.marker_size * self.marker_size;
        self.markers
            .iter()
            .map(|s| {
                (s.len() == n).then_some(())?;
                s.chars()
                    .map(|c| match c {
                        '0' => Some(false),
                        '1' => Some(true),
                        _ => None,
                    })
                    .collect()
            })
            .collect()
    }
}

/// The smallest distance between any two markers or a marker and its rotations.
fn min_distance(markers: &[Bits], size: usize) -> usize {
    let mut best = usize::MAX;
    for (i, a) in markers.iter().enumerate() {
        best = best.min(self_distance(a, size));
        for b in &markers[i + 1..] {
            best = best.min(distance(a, b, size));
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotation_four_times_is_the_identity() {
        let bits: Bits = (0..16).map(|i| i % 3 == 0).collect();
        let mut r = bits.clone();
        for _ in 0..4 {
            r = rotate(&r, 4);
        }
        assert_eq!(r, bits);
        assert_ne!(rotate(&bits, 4), bits);
    }

    #[test]
    fn generated_markers_are_as_far_apart_as_the_file_says() {
        let dict = generate(8, 4, 42, 400).unwrap();
        let bits = dict.bits().unwrap();
        assert_eq!(min_distance(&bits, 4), dict.min_distance);
        assert!(dict.min_distance >= 5, "{}", dict.min_distance);
        assert_eq!(dict.max_correction_bits, (dict.min_distance - 1) / 2);
        // Same seed, same dictionary; another seed, another one.
        assert_eq!(generate(8, 4, 42, 400).unwrap(), dict);
        assert_ne!(generate(8, 4, 43, 400).unwrap().markers, dict.markers);
    }

    #[test]
    fn bad_requests_and_bad_files_are_refused() {
        assert_eq!(generate(8, 2, 0, 10), Err(DictionaryError::MarkerSize(2)));
        assert_eq!(generate(0, 4, 0, 10), Err(DictionaryError::Count { count: 0, size: 4 }));
        assert_eq!(generate(200, 3, 0, 10), Err(DictionaryError::Count { count: 200, size: 3 }));
        let dict = generate(4, 4, 1, 100).unwrap();
        let mut text = dict.to_json();
        assert!(CustomDictionary::from_json("{}").is_err());
        assert!(CustomDictionary::from_json("not json").is_err());
        // A claim of more correction than the markers allow.
        let mut greedy = dict.clone();
        greedy.max_correction_bits += 1;
        assert!(CustomDictionary::from_json(&greedy.to_json()).is_err());
        // A marker with a wrong character or length.
        let mut broken = dict.clone();
        broken.markers[0].replace_range(0..1, "2");
        assert!(CustomDictionary::from_json(&broken.to_json()).is_err());
        text = text.replace(FORMAT, "something-else");
        assert!(CustomDictionary::from_json(&text).is_err());
    }

    #[test]
    fn predefined_names_follow_opencv() {
        assert_eq!(predefined("DICT_4X4_50"), Some(0));
        assert_eq!(predefined("dict_6x6_250"), Some(10));
        assert_eq!(predefined("4X4_1000"), Some(3));
        assert_eq!(predefined("DICT_APRILTAG_36h11"), Some(20));
        assert_eq!(predefined("DICT_9X9_50"), None);
    }
}
