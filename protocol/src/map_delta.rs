//! The global map on the wire as **deltas**: a new version spelled as runs of the previous
//! version's edges plus the vertices that are new.
//!
//! One merge changes the map near one scan, yet the whole map used to go out after every
//! merge. A [`MapDelta`] names its `base_version`; each of its rings is a list of
//! [`RingPiece`]s: `Copy` takes `len` consecutive edges (vertex, label) of one ring of the
//! base, `New` brings vertices the base does not have. Rings of a map are numbered in
//! order, polygon by polygon, the outer ring first and then its holes.
//!
//! The pieces are found on exact bits: the sender looks each edge of the new map up
//! (start point, end point, label) among the base's edges and follows a match for as long
//! as both rings agree, wrapping around the base ring. Nothing here is geometry: `apply`
//! rebuilds exactly the rings `diff` was given, vertex for vertex, or fails with a
//! [`DeltaError`] (a piece that names a ring or a run the base does not have, or a result
//! larger than any map the contract allows). It never panics and never allocates more than
//! the bounded result.
//!
//! Each delta carries a digest of its base and of its result (a word hash over every
//! vertex's bits and label), so a receiver whose copy differs from the sender's (a forged version
//! slipped in, a bug) never builds on it: it reports a gap instead.
//!
//! A receiver follows the map with a [`MapFollower`]: keyframes ([`GlobalMap`]) reset it,
//! deltas whose base it holds move it on, and a delta on another base reports a gap, after
//! which the receiver asks the coordinator's queryable for a keyframe and takes it with
//! [`MapFollower::resync`] (whatever version it holds: so a forged version far ahead
//! holds a follower only until the real deltas show it is behind).
//!
//! ```
//! use protocol::map_delta::{diff, apply};
//! use protocol::fixtures;
//! let base = fixtures::global_map().polygons;
//! let mut next = base.clone();
//! next[0].outer.vertices[1].x_m = 2.5; // one corner moved
//! let pieces = diff(&base, &next);
//! assert_eq!(apply(&base, &pieces).unwrap(), next);
//! ```

use crate::check::{Check, Invalid, MAX_MAP_RINGS, MAX_MAP_VERTICES, MAX_RING_VERTICES};
use crate::codec::{self, AnyMessage, DecodeError, MessageKind};
use crate::msg::{EdgeLabel, GlobalMap, MapPolygon, MapRing, Point2, Timestamp};
use alloc::boxed::Box;
use alloc::vec::Vec;
use serde::{Deserialize, Serialize};

/// A global map version as the change from an earlier one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MapDelta {
    /// The version this delta makes.
    pub version: u64,
    /// The version its `Copy` pieces refer to.
    pub base_version: u64,
    /// The publishing coordinator process (see [`GlobalMap::origin`]): base and result
    /// are of this origin.
    pub origin: u64,
    /// [`digest`] of the base's polygons.
    pub base_digest: u64,
    /// [`digest`] of the polygons this delta makes.
    pub digest: u64,
    /// Time of the merge that made `version` (coordinator clock).
    pub stamp: Timestamp,
    /// The new map's polygons, in pieces.
    pub polygons: Vec<DeltaPolygon>,
    /// Total area of the new map, m².
    pub area_m2: f32,
    /// Total length of free edges of the new map, metres.
    pub free_edge_m: f32,
}

/// One polygon of a [`MapDelta`].
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct DeltaPolygon {
    /// Outer ring.
    pub outer: DeltaRing,
    /// Holes.
    pub holes: Vec<DeltaRing>,
}

/// One ring of a [`MapDelta`]: its edges in order, in pieces. Decoding refuses a ring of
/// no pieces (as [`MapRing`] refuses empty rings: no message may decode into many times
/// its size).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(try_from = "DeltaRingFields")]
pub struct DeltaRing {
    /// Pieces in ring order.
    pub pieces: Vec<RingPiece>,
}

#[derive(Deserialize)]
struct DeltaRingFields {
    pieces: Vec<RingPiece>,
}

impl TryFrom<DeltaRingFields> for DeltaRing {
    type Error = &'static str;

    fn try_from(f: DeltaRingFields) -> Result<Self, Self::Error> {
        if f.pieces.is_empty() {
            return Err("a delta ring of no pieces");
        }
        Ok(DeltaRing { pieces: f.pieces })
    }
}

/// A run of a ring's edges.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum RingPiece {
    /// Edges `start, start + 1, …` (wrapping) of base ring `ring`: `len` vertices and their
    /// labels.
    Copy {
        /// Ring number in the base (polygon by polygon, outer first, then holes).
        ring: u32,
        /// First vertex.
        start: u32,
        /// Number of vertices, at most the base ring's length.
        len: u32,
    },
    /// Vertices (and the labels of the edges leaving them) the base does not have (boxed:
    /// a `Copy` stays small in memory).
    New(Box<NewRun>),
}

/// Consecutive new vertices of a ring and the labels of the edges leaving them. Decoding
/// refuses an empty run or one whose label count differs.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(try_from = "NewRunFields")]
pub struct NewRun {
    /// Vertices, map frame.
    pub vertices: Vec<Point2>,
    /// One label per vertex: of the edge from it to the ring's next vertex.
    pub labels: Vec<EdgeLabel>,
}

#[derive(Deserialize)]
struct NewRunFields {
    vertices: Vec<Point2>,
    labels: Vec<EdgeLabel>,
}

impl TryFrom<NewRunFields> for NewRun {
    type Error = &'static str;

    fn try_from(f: NewRunFields) -> Result<Self, Self::Error> {
        if f.vertices.is_empty() {
            return Err("an empty run of new vertices");
        }
        if f.vertices.len() != f.labels.len() {
            return Err("new vertices whose label count differs");
        }
        Ok(NewRun { vertices: f.vertices, labels: f.labels })
    }
}

/// Why a delta cannot be applied.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum DeltaError {
    /// A `Copy` names a ring the base does not have.
    #[error("piece names base ring {ring}, the base has {rings}")]
    NoSuchRing {
        /// Ring asked for.
        ring: u32,
        /// Rings in the base.
        rings: usize,
    },
    /// A `Copy` starts beyond its ring, is empty or longer than its ring.
    #[error("piece copies {len} vertices from {start} of a {ring_len}-vertex ring")]
    BadRun {
        /// First vertex asked for.
        start: u32,
        /// Vertices asked for.
        len: u32,
        /// Length of the base ring.
        ring_len: usize,
    },
    /// A `New` piece, or a base ring, whose label count differs from its vertex count.
    #[error("a run of {vertices} vertices and {labels} labels")]
    Labels {
        /// Vertices.
        vertices: usize,
        /// Labels.
        labels: usize,
    },
    /// The result would have more vertices than a ring or a map may have, or more rings
    /// than a map may have.
    #[error("the delta makes more than {max} vertices or rings")]
    TooBig {
        /// The limit that was hit.
        max: usize,
    },
    /// A ring of fewer than 3 vertices (no map has one; refused before it is built, so
    /// a message of empty rings cannot make us allocate a ring per byte).
    #[error("the delta makes a ring of {vertices} vertices")]
    Degenerate {
        /// Vertices the ring would have.
        vertices: usize,
    },
}

/// Exact identity of one directed edge: both end points' bits and the label.
type EdgeKey = ([u32; 4], u8, u16, u16);

fn edge_key(a: Point2, b: Point2, label: EdgeLabel) -> EdgeKey {
    let (tag, o, s) = match label {
        EdgeLabel::Free => (0, 0, 0),
        EdgeLabel::Solid { observations, sigma_mm } => (1, observations, sigma_mm),
    };
    ([a.x_m.to_bits(), a.y_m.to_bits(), b.x_m.to_bits(), b.y_m.to_bits()], tag, o, s)
}

fn rings(polygons: &[MapPolygon]) -> impl Iterator<Item = &MapRing> {
    polygons.iter().flat_map(|p| core::iter::once(&p.outer).chain(&p.holes))
}

fn ring_edge(r: &MapRing, i: usize) -> Option<EdgeKey> {
    let n = r.vertices.len();
    let (a, b, l) = (r.vertices.get(i)?, r.vertices.get((i + 1) % n)?, r.labels.get(i)?);
    Some(edge_key(*a, *b, *l))
}

/// Number of the ring, for a `Copy` piece (rings beyond `u32` are not a map).
fn ring_u32(i: usize) -> u32 {
    u32::try_from(i).unwrap_or(u32::MAX)
}

/// A 64-bit hash over a map's shape: polygon and ring counts, every vertex's bits and
/// every label, taken a word at a time (each word xored in, multiplied by an odd
/// constant and folded, so every bit of a word reaches the whole state). Two maps with the
/// same digest are, short of a collision, the same map. One pass, no allocation. Not a
/// defence against a forger (who can compute it): it catches a follower whose copy
/// differs from the sender's.
///
/// ```
/// use protocol::map_delta::digest;
/// use protocol::fixtures;
/// let map = fixtures::global_map().polygons;
/// let mut moved = map.clone();
/// moved[0].outer.vertices[0].x_m += 0.001;
/// assert_eq!(digest(&map), digest(&map.clone()));
/// assert_ne!(digest(&map), digest(&moved));
/// ```
pub fn digest(polygons: &[MapPolygon]) -> u64 {
    const ODD: u64 = 0x9e37_79b9_7f4a_7c15;
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |word: u64| {
        h = (h ^ word).wrapping_mul(ODD);
        h ^= h >> 29;
    };
    eat(polygons.len() as u64);
    for p in polygons {
        eat(p.holes.len() as u64);
        for r in core::iter::once(&p.outer).chain(&p.holes) {
            eat(r.vertices.len() as u64);
            for v in &r.vertices {
                eat(u64::from(v.x_m.to_bits()) << 32 | u64::from(v.y_m.to_bits()));
            }
            for l in &r.labels {
                eat(match *l {
                    EdgeLabel::Free => 1 << 40,
                    EdgeLabel::Solid { observations, sigma_mm } => {
                        u64::from(observations) << 16 | u64::from(sigma_mm)
                    }
                });
            }
        }
    }
    h
}

/// The pieces that turn `base` into `new`. Cost: O(E log E) in the edges of both maps.
/// Rings whose labels do not match their vertices are sent as they are (`New`), and
/// `apply` reports them.
pub fn diff(base: &[MapPolygon], new: &[MapPolygon]) -> Vec<DeltaPolygon> {
    let base_rings: Vec<&MapRing> = rings(base).collect();
    let edges: usize = base_rings.iter().map(|r| r.vertices.len()).sum();
    // First edge of each key wins; a later equal edge is only a lost chance to copy.
    let mut index = EdgeIndex::with_capacity(edges);
    for (r, ring) in base_rings.iter().enumerate() {
        if ring.vertices.len() != ring.labels.len() {
            continue;
        }
        for i in 0..ring.vertices.len() {
            if let Some(k) = ring_edge(ring, i) {
                index.insert_first(k, r, i);
            }
        }
    }
    let piece_ring = |ring: &MapRing| DeltaRing { pieces: pieces_of(ring, &base_rings, &index) };
    new.iter()
        .map(|p| DeltaPolygon {
            outer: piece_ring(&p.outer),
            holes: p.holes.iter().map(piece_ring).collect(),
        })
        .collect()
}

/// The base's edges by exact identity: an open-addressing table (linear probing, at most
/// half full) over the edges in insertion order, so a diff is linear in the edges (`alloc`
/// has no hash map, and a tree of 50 000 keys cost more than the rest of the diff).
struct EdgeIndex {
    /// Index into `entries` plus one; 0 is an empty slot.
    slots: Vec<u32>,
    entries: Vec<(EdgeKey, usize, usize)>,
}

impl EdgeIndex {
    fn with_capacity(edges: usize) -> Self {
        let slots = (2 * edges.max(4)).next_power_of_two();
        EdgeIndex { slots: alloc::vec![0; slots], entries: Vec::with_capacity(edges) }
    }

    fn slot_of(&self, k: &EdgeKey) -> usize {
        let mut h: u64 = 0x9e37_79b9_7f4a_7c15;
        let words =
            [k.0[0], k.0[1], k.0[2], k.0[3], u32::from(k.1), u32::from(k.2) << 16 | u32::from(k.3)];
        for w in words {
            h = (h ^ u64::from(w)).wrapping_mul(0xff51_afd7_ed55_8ccd);
            h ^= h >> 29;
        }
        // Only the low bits are kept, so truncating on a 32-bit target loses nothing.
        #[expect(clippy::cast_possible_truncation, reason = "masked to the table length")]
        let h = h as usize;
        h & (self.slots.len() - 1)
    }

    fn insert_first(&mut self, k: EdgeKey, ring: usize, at: usize) {
        let mut i = self.slot_of(&k);
        loop {
            match self.slots[i] {
                0 => {
                    self.entries.push((k, ring, at));
                    self.slots[i] = u32::try_from(self.entries.len()).unwrap_or(u32::MAX);
                    return;
                }
                e if self.entries.get(e as usize - 1).is_some_and(|(key, ..)| *key == k) => return,
                _ => i = (i + 1) & (self.slots.len() - 1),
            }
        }
    }

    fn get(&self, k: &EdgeKey) -> Option<(usize, usize)> {
        let mut i = self.slot_of(k);
        loop {
            let e = *self.slots.get(i)?;
            let (key, ring, at) = self.entries.get(e.checked_sub(1)? as usize)?;
            if key == k {
                return Some((*ring, *at));
            }
            i = (i + 1) & (self.slots.len() - 1);
        }
    }
}

fn pieces_of(ring: &MapRing, base: &[&MapRing], index: &EdgeIndex) -> Vec<RingPiece> {
    let n = ring.vertices.len();
    if n != ring.labels.len() {
        let run = NewRun { vertices: ring.vertices.clone(), labels: ring.labels.clone() };
        return alloc::vec![RingPiece::New(Box::new(run))];
    }
    let mut pieces = Vec::new();
    let mut fresh = NewRun::default();
    let mut j = 0;
    while j < n {
        let hit = ring_edge(ring, j).and_then(|k| index.get(&k));
        let Some((r, s)) = hit else {
            fresh.vertices.push(ring.vertices[j]);
            fresh.labels.push(ring.labels[j]);
            j += 1;
            continue;
        };
        let from = base[r];
        let m = from.vertices.len();
        let mut len = 1;
        while j + len < n && len < m && ring_edge(from, (s + len) % m) == ring_edge(ring, j + len) {
            len += 1;
        }
        if !fresh.vertices.is_empty() {
            pieces.push(RingPiece::New(Box::new(core::mem::take(&mut fresh))));
        }
        pieces.push(RingPiece::Copy { ring: ring_u32(r), start: ring_u32(s), len: ring_u32(len) });
        j += len;
    }
    if !fresh.vertices.is_empty() {
        pieces.push(RingPiece::New(Box::new(fresh)));
    }
    pieces
}

/// Rebuilds the polygons a delta describes from its base. The result's size is bounded
/// by [`MAX_RING_VERTICES`] per ring and [`MAX_MAP_VERTICES`] in all, checked before
/// anything is copied; a ring of fewer than 3 vertices is refused.
pub fn apply(base: &[MapPolygon], delta: &[DeltaPolygon]) -> Result<Vec<MapPolygon>, DeltaError> {
    let base_rings: Vec<&MapRing> = rings(base).collect();
    let mut total = 0usize;
    let mut build = |d: &DeltaRing| -> Result<MapRing, DeltaError> {
        // Sizes first, so a hostile delta cannot make us copy (or allocate) past the limit.
        let mut len = 0usize;
        for piece in &d.pieces {
            len = len.saturating_add(match piece {
                RingPiece::Copy { ring, start, len } => {
                    let from = base_rings
                        .get(*ring as usize)
                        .ok_or(DeltaError::NoSuchRing { ring: *ring, rings: base_rings.len() })?;
                    let m = from.vertices.len();
                    if from.labels.len() != m {
                        return Err(DeltaError::Labels { vertices: m, labels: from.labels.len() });
                    }
                    if *len == 0 || *start as usize >= m || *len as usize > m {
                        return Err(DeltaError::BadRun { start: *start, len: *len, ring_len: m });
                    }
                    *len as usize
                }
                RingPiece::New(r) => {
                    if r.vertices.len() != r.labels.len() {
                        return Err(DeltaError::Labels {
                            vertices: r.vertices.len(),
                            labels: r.labels.len(),
                        });
                    }
                    r.vertices.len()
                }
            });
            if len > MAX_RING_VERTICES {
                return Err(DeltaError::TooBig { max: MAX_RING_VERTICES });
            }
        }
        if len < 3 {
            return Err(DeltaError::Degenerate { vertices: len });
        }
        total = total.saturating_add(len);
        if total > MAX_MAP_VERTICES {
            return Err(DeltaError::TooBig { max: MAX_MAP_VERTICES });
        }
        let mut out =
            MapRing { vertices: Vec::with_capacity(len), labels: Vec::with_capacity(len) };
        for piece in &d.pieces {
            match piece {
                RingPiece::Copy { ring, start, len } => {
                    let from = base_rings[*ring as usize];
                    let m = from.vertices.len();
                    for k in 0..*len as usize {
                        let i = (*start as usize + k) % m;
                        out.vertices.push(from.vertices[i]);
                        out.labels.push(from.labels[i]);
                    }
                }
                RingPiece::New(r) => {
                    out.vertices.extend_from_slice(&r.vertices);
                    out.labels.extend_from_slice(&r.labels);
                }
            }
        }
        Ok(out)
    };
    let ring_count: usize = delta.iter().map(|p| 1 + p.holes.len()).sum();
    if ring_count > MAX_MAP_RINGS {
        return Err(DeltaError::TooBig { max: MAX_MAP_RINGS });
    }
    let mut polygons = Vec::with_capacity(delta.len());
    for p in delta {
        let outer = build(&p.outer)?;
        let holes = p.holes.iter().map(&mut build).collect::<Result<Vec<_>, _>>()?;
        polygons.push(MapPolygon { outer, holes });
    }
    Ok(polygons)
}

impl MapDelta {
    /// The delta from `base` (at `base_version`) to `map`.
    pub fn between(base_version: u64, base: &[MapPolygon], map: &GlobalMap) -> MapDelta {
        Self::between_digested(base_version, base, digest(base), map, digest(&map.polygons))
    }

    /// [`MapDelta::between`] with both digests already known (a sender keeps the last
    /// version's).
    fn between_digested(
        base_version: u64,
        base: &[MapPolygon],
        base_digest: u64,
        map: &GlobalMap,
        map_digest: u64,
    ) -> MapDelta {
        MapDelta {
            version: map.version,
            base_version,
            origin: map.origin,
            base_digest,
            digest: map_digest,
            stamp: map.stamp,
            polygons: diff(base, &map.polygons),
            area_m2: map.area_m2,
            free_edge_m: map.free_edge_m,
        }
    }

    /// Applies this delta to `base` (which must be the map at `base_version`; the
    /// digests are the caller's to compare, see [`MapFollower`]).
    pub fn apply_to(&self, base: &[MapPolygon]) -> Result<GlobalMap, DeltaError> {
        Ok(GlobalMap {
            version: self.version,
            origin: self.origin,
            stamp: self.stamp,
            polygons: apply(base, &self.polygons)?,
            area_m2: self.area_m2,
            free_edge_m: self.free_edge_m,
        })
    }
}

impl Check for MapDelta {
    fn check(&self) -> Result<(), Invalid> {
        if !(self.area_m2.is_finite() && self.free_edge_m.is_finite()) {
            return Err(Invalid::NotFinite("map totals"));
        }
        if self.version <= self.base_version {
            return Err(Invalid::Inconsistent("delta not newer than its base"));
        }
        if self.polygons.iter().map(|p| 1 + p.holes.len()).sum::<usize>() > MAX_MAP_RINGS {
            return Err(Invalid::TooMany("map rings"));
        }
        // The new vertices; the whole result is checked again once applied.
        let pieces = self.polygons.iter().flat_map(|p| core::iter::once(&p.outer).chain(&p.holes));
        for piece in pieces.flat_map(|r| &r.pieces) {
            if let RingPiece::New(r) = piece {
                if r.vertices.len() != r.labels.len() {
                    return Err(Invalid::Ring("label count differs from vertex count"));
                }
                for v in &r.vertices {
                    if !(v.x_m.is_finite() && v.y_m.is_finite()) {
                        return Err(Invalid::NotFinite("delta vertex"));
                    }
                }
            }
        }
        Ok(())
    }
}

/// What a [`MapFollower`] made of one input.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Followed {
    /// The follower now holds this version.
    Updated(u64),
    /// Not newer than the version held: ignored.
    Stale,
    /// The follower cannot build on what it holds: a delta on a base it does not hold (a
    /// publication was lost, the follower joined late, the coordinator was restarted),
    /// on a base whose digest differs from its copy, or deltas that stay behind the
    /// version it holds. Ask the queryable for a keyframe and [`MapFollower::resync`].
    Gap {
        /// Version held, if any.
        held: Option<u64>,
        /// The delta's base.
        base: u64,
    },
    /// One part of a message in several parts was taken; the message is not whole yet.
    Partial,
}

/// Why an input on the map key was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FollowError {
    /// The payload does not decode.
    #[error(transparent)]
    Decode(#[from] DecodeError),
    /// A message kind that does not belong on the map key.
    #[error("a {0} message on the map key")]
    Kind(MessageKind),
    /// The message (or the map it makes) fails its plausibility check.
    #[error("implausible map: {0}")]
    Invalid(#[from] Invalid),
    /// The delta does not apply to its base.
    #[error(transparent)]
    Delta(#[from] DeltaError),
    /// A part out of order or beyond the size limit.
    #[error(transparent)]
    Part(#[from] codec::PartError),
}

impl FollowError {
    /// Whether a keyframe should be asked for: the delta matched our base and still did
    /// not apply, or a part of a keyframe was lost.
    pub fn needs_keyframe(&self) -> bool {
        matches!(self, Self::Delta(_) | Self::Part(_))
    }
}

/// Publications of the held origin in a row that are not newer than the held version
/// before the follower calls it a gap: the real coordinator's, while a forged version far
/// ahead is held.
const STALE_INPUTS_BEFORE_GAP: u32 = 3;

/// Follows the global map from keyframes, deltas and messages sent in parts.
///
/// ```
/// use protocol::map_delta::{Followed, MapDelta, MapFollower};
/// use protocol::{codec, fixtures};
/// let v9 = fixtures::global_map();
/// let mut v10 = v9.clone();
/// v10.version = 10;
/// v10.polygons[0].outer.vertices[1].x_m = 2.5;
/// let delta = MapDelta::between(9, &v9.polygons, &v10);
///
/// let mut follower = MapFollower::default();
/// let late = follower.accept(&codec::encode(&delta).unwrap()).unwrap();
/// assert_eq!(late, Followed::Gap { held: None, base: 9 });
/// assert_eq!(follower.accept(&codec::encode(&v9).unwrap()).unwrap(), Followed::Updated(9));
/// assert_eq!(follower.accept(&codec::encode(&delta).unwrap()).unwrap(), Followed::Updated(10));
/// assert_eq!(follower.map(), Some(&v10));
/// ```
#[derive(Debug, Default)]
pub struct MapFollower {
    /// The map held and its [`digest`].
    map: Option<(GlobalMap, u64)>,
    /// Parts from the subscription, and from the queryable's answers (a query in the
    /// middle of a published keyframe must not break either).
    parts: codec::Reassembly,
    query_parts: codec::Reassembly,
    /// Stale inputs of the held origin in a row.
    stale: u32,
    /// The version last taken through [`MapFollower::resync`] while nothing newer came by
    /// subscription: deltas up to it are the ones published while the query was on the
    /// way, not a sign that the follower is ahead of the coordinator.
    resynced: Option<u64>,
}

impl MapFollower {
    /// The map held, if any.
    pub fn map(&self) -> Option<&GlobalMap> {
        self.map.as_ref().map(|(m, _)| m)
    }

    /// Version held, if any.
    pub fn version(&self) -> Option<u64> {
        self.map().map(|m| m.version)
    }

    /// Takes one payload published on the map key.
    pub fn accept(&mut self, payload: &[u8]) -> Result<Followed, FollowError> {
        self.take(payload, false)
    }

    /// Takes one payload of the queryable's answer (a keyframe or one of its parts): the
    /// coordinator's own answer replaces the map held whatever its version (which is how
    /// a follower leaves a forged version far ahead). Ask only the coordinator: with the
    /// secure configuration only it may serve the map key.
    pub fn resync(&mut self, payload: &[u8]) -> Result<Followed, FollowError> {
        self.take(payload, true)
    }

    fn take(&mut self, payload: &[u8], force: bool) -> Result<Followed, FollowError> {
        let message = match codec::peek_kind(payload)?.0 {
            MessageKind::MessagePart => {
                let part = codec::decode::<codec::MessagePart>(payload)?;
                let parts = if force { &mut self.query_parts } else { &mut self.parts };
                match parts.push(&part)? {
                    Some(whole) => {
                        AnyMessage::GlobalMap(codec::decode_assembled::<GlobalMap>(&whole)?)
                    }
                    None => return Ok(Followed::Partial),
                }
            }
            _ => codec::decode_any(payload)?,
        };
        match message {
            AnyMessage::GlobalMap(map) => Ok(self.keyframe(map, force)?),
            AnyMessage::MapDelta(delta) => self.delta(&delta),
            other => Err(FollowError::Kind(other.kind())),
        }
    }

    /// Takes a whole map: a newer version, or any version of another origin (a restarted
    /// coordinator), or any version at all when `force`d (the queryable's answer).
    pub fn keyframe(&mut self, map: GlobalMap, force: bool) -> Result<Followed, Invalid> {
        let held = self.map();
        if !force && held.is_some_and(|m| m.origin == map.origin && map.version <= m.version) {
            let (held, base) = (self.version(), map.version);
            return Ok(self.stale_input(map.version, held, base));
        }
        map.check()?;
        let version = map.version;
        let d = digest(&map.polygons);
        self.map = Some((map, d));
        self.stale = 0;
        self.resynced = force.then_some(version);
        Ok(Followed::Updated(version))
    }

    /// A publication of the held origin not newer than the version held: stale, unless
    /// that keeps happening (the real coordinator's publications, while a forged version
    /// far ahead is held), which is a gap.
    fn stale_input(&mut self, version: u64, held: Option<u64>, base: u64) -> Followed {
        if self.resynced.is_some_and(|r| version <= r) {
            return Followed::Stale;
        }
        self.stale += 1;
        if self.stale < STALE_INPUTS_BEFORE_GAP {
            return Followed::Stale;
        }
        self.stale = 0;
        Followed::Gap { held, base }
    }

    /// Takes a delta.
    pub fn delta(&mut self, delta: &MapDelta) -> Result<Followed, FollowError> {
        delta.check()?;
        let held = self.version();
        let same_origin = self.map().is_some_and(|m| m.origin == delta.origin);
        if same_origin && held.is_some_and(|v| delta.version <= v) {
            return Ok(self.stale_input(delta.version, held, delta.base_version));
        }
        self.stale = 0;
        let Some((base, _)) = self.map.as_ref().filter(|(m, d)| {
            same_origin && m.version == delta.base_version && *d == delta.base_digest
        }) else {
            return Ok(Followed::Gap { held, base: delta.base_version });
        };
        let map = delta.apply_to(&base.polygons)?;
        let d = digest(&map.polygons);
        if d != delta.digest {
            // The sender's map is not the one we made: do not hold it.
            return Ok(Followed::Gap { held, base: delta.base_version });
        }
        map.check()?;
        self.map = Some((map, d));
        self.resynced = None;
        Ok(Followed::Updated(delta.version))
    }
}

/// How the coordinator sends each new version: a delta while the deltas since the last
/// keyframe stay smaller than a keyframe, else a keyframe (so a log or a follower never
/// has to replay more than one keyframe's worth of deltas).
///
/// ```
/// use protocol::map_delta::MapSender;
/// use protocol::fixtures;
/// let mut sender = MapSender::default();
/// let v9 = fixtures::global_map();
/// let first = sender.next(&v9).unwrap();
/// assert!(first.keyframe); // nothing to build on yet
/// let mut v10 = v9.clone();
/// v10.version = 10;
/// v10.polygons[0].outer.vertices[1].x_m = 2.5;
/// let second = sender.next(&v10).unwrap();
/// assert!(!second.keyframe);
/// assert!(second.payloads[0].len() < first.payloads[0].len());
/// ```
#[derive(Debug, Default)]
pub struct MapSender {
    /// The version published last, its polygons and their digest (the base of the next
    /// delta).
    last: Option<(u64, Vec<MapPolygon>, u64)>,
    /// Bytes of deltas since the last keyframe, and that keyframe's size.
    since_keyframe: usize,
    keyframe_bytes: usize,
}

/// What [`MapSender::next`] decided to publish for one version.
#[derive(Debug, Clone, PartialEq)]
pub struct MapPublication {
    /// The payloads to publish on the map key, in order (one, or a message in parts).
    pub payloads: Vec<Vec<u8>>,
    /// Whether they are a keyframe (else a delta).
    pub keyframe: bool,
    /// The keyframe of this version, for the queryable (one payload or its parts).
    pub snapshot: Vec<Vec<u8>>,
}

/// Why a map version was not sent.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SendError {
    /// Beyond the contract's limits: every follower would refuse it.
    #[error("map not sent: {0}")]
    Invalid(#[from] Invalid),
    /// Beyond what parts can carry.
    #[error(transparent)]
    Encode(#[from] codec::EncodeError),
}

/// The id of a keyframe's parts: origin and version mixed (a resumed coordinator that
/// numbers a version again sends other ids than its predecessor did).
fn part_id(map: &GlobalMap) -> u64 {
    map.origin.rotate_left(32) ^ map.version
}

impl MapSender {
    /// Encodes `map` (newer than the last one sent) as what to publish and what to serve.
    /// A map the contract refuses (a check every follower runs) is not sent, and the next
    /// version is then built on the last one that was.
    pub fn next(&mut self, map: &GlobalMap) -> Result<MapPublication, SendError> {
        map.check()?;
        let snapshot = codec::encode_parts(map, part_id(map))?;
        let snapshot_bytes: usize = snapshot.iter().map(Vec::len).sum();
        let map_digest = digest(&map.polygons);
        let delta = self.last.as_ref().and_then(|(base_version, base, base_digest)| {
            let delta =
                MapDelta::between_digested(*base_version, base, *base_digest, map, map_digest);
            codec::encode(&delta).ok()
        });
        let publication = match delta {
            Some(d) if self.since_keyframe + d.len() < self.keyframe_bytes.max(snapshot_bytes) => {
                self.since_keyframe += d.len();
                MapPublication { payloads: alloc::vec![d], keyframe: false, snapshot }
            }
            _ => self.keyframe_of(snapshot, snapshot_bytes),
        };
        self.last = Some((map.version, map.polygons.clone(), map_digest));
        Ok(publication)
    }

    fn keyframe_of(&mut self, snapshot: Vec<Vec<u8>>, bytes: usize) -> MapPublication {
        self.since_keyframe = 0;
        self.keyframe_bytes = bytes;
        MapPublication { payloads: snapshot.clone(), keyframe: true, snapshot }
    }
}
