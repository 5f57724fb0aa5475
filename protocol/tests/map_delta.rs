//! Map deltas: `apply(base, diff(base, new)) == new` for any edit, a follower that reads
//! the sender's publications holds every version exactly, hostile deltas and parts are
//! refused with a typed error, and a map beyond one message travels in parts.
#![allow(clippy::unwrap_used)]

mod common;

use proptest::collection::vec;
use proptest::prelude::*;
use protocol::codec::{self, MAX_MESSAGE_BYTES, MessagePart, PartError, Reassembly};
use protocol::map_delta::{
    DeltaError, DeltaPolygon, DeltaRing, FollowError, Followed, MapDelta, MapFollower, MapSender,
    NewRun, RingPiece, SendError, apply, diff,
};
use protocol::*;

/// Points on a coarse grid, so that edges of different rings coincide (the case where a
/// copy could pick the wrong run).
fn grid_point() -> impl Strategy<Value = Point2> {
    (0u8..6, 0u8..6).prop_map(|(x, y)| Point2 { x_m: f32::from(x) * 0.5, y_m: f32::from(y) * 0.5 })
}

fn label() -> impl Strategy<Value = EdgeLabel> {
    prop_oneof![
        (0u16..3, 0u16..2)
            .prop_map(|(observations, sigma_mm)| EdgeLabel::Solid { observations, sigma_mm }),
        Just(EdgeLabel::Free),
    ]
}

fn ring() -> impl Strategy<Value = MapRing> {
    vec((grid_point(), label()), 3..40).prop_map(|v| {
        let (vertices, labels) = v.into_iter().unzip();
        MapRing { vertices, labels }
    })
}

fn polygons() -> impl Strategy<Value = Vec<MapPolygon>> {
    vec((ring(), vec(ring(), 0..4)), 1..4)
        .prop_map(|v| v.into_iter().map(|(outer, holes)| MapPolygon { outer, holes }).collect())
}

/// One edit of the kinds a merge makes (and some it does not).
#[derive(Debug, Clone)]
enum Edit {
    Move(usize, usize, Point2),
    Insert(usize, usize, Point2, EdgeLabel),
    Remove(usize, usize),
    Relabel(usize, usize, EdgeLabel),
    Rotate(usize, usize),
    AddHole(usize, MapRing),
    DropPolygon(usize),
    Swap(usize, usize),
}

fn edit() -> impl Strategy<Value = Edit> {
    let i = || any::<usize>();
    prop_oneof![
        (i(), i(), grid_point()).prop_map(|(a, b, p)| Edit::Move(a, b, p)),
        (i(), i(), grid_point(), label()).prop_map(|(a, b, p, l)| Edit::Insert(a, b, p, l)),
        (i(), i()).prop_map(|(a, b)| Edit::Remove(a, b)),
        (i(), i(), label()).prop_map(|(a, b, l)| Edit::Relabel(a, b, l)),
        (i(), i()).prop_map(|(a, b)| Edit::Rotate(a, b)),
        (i(), ring()).prop_map(|(a, r)| Edit::AddHole(a, r)),
        i().prop_map(Edit::DropPolygon),
        (i(), i()).prop_map(|(a, b)| Edit::Swap(a, b)),
    ]
}

fn ring_mut(map: &mut [MapPolygon], at: usize) -> Option<&mut MapRing> {
    let n: usize = map.iter().map(|p| 1 + p.holes.len()).sum();
    if n == 0 {
        return None;
    }
    let mut k = at % n;
    for p in map.iter_mut() {
        if k == 0 {
            return Some(&mut p.outer);
        }
        k -= 1;
        if k < p.holes.len() {
            return Some(&mut p.holes[k]);
        }
        k -= p.holes.len();
    }
    None
}

fn edited(mut map: Vec<MapPolygon>, edits: &[Edit]) -> Vec<MapPolygon> {
    for e in edits {
        match e {
            Edit::Move(r, v, p) => {
                if let Some(ring) = ring_mut(&mut map, *r) {
                    let n = ring.vertices.len();
                    ring.vertices[v % n] = *p;
                }
            }
            Edit::Insert(r, v, p, l) => {
                if let Some(ring) = ring_mut(&mut map, *r) {
                    let at = v % (ring.vertices.len() + 1);
                    ring.vertices.insert(at, *p);
                    ring.labels.insert(at, *l);
                }
            }
            Edit::Remove(r, v) => {
                if let Some(ring) = ring_mut(&mut map, *r)
                    && ring.vertices.len() > 3
                {
                    let at = v % ring.vertices.len();
                    ring.vertices.remove(at);
                    ring.labels.remove(at);
                }
            }
            Edit::Relabel(r, v, l) => {
                if let Some(ring) = ring_mut(&mut map, *r) {
                    let n = ring.labels.len();
                    ring.labels[v % n] = *l;
                }
            }
            Edit::Rotate(r, by) => {
                if let Some(ring) = ring_mut(&mut map, *r) {
                    let k = by % ring.vertices.len();
                    ring.vertices.rotate_left(k);
                    ring.labels.rotate_left(k);
                }
            }
            Edit::AddHole(p, hole) => {
                let n = map.len();
                if n > 0 {
                    map[p % n].holes.push(hole.clone());
                }
            }
            Edit::DropPolygon(p) => {
                if map.len() > 1 {
                    let n = map.len();
                    map.remove(p % n);
                }
            }
            Edit::Swap(a, b) => {
                let n = map.len();
                map.swap(a % n, b % n);
            }
        }
    }
    map
}

fn global(version: u64, polygons: Vec<MapPolygon>) -> GlobalMap {
    GlobalMap {
        version,
        origin: 7,
        stamp: Timestamp { micros: version },
        polygons,
        area_m2: 1.0,
        free_edge_m: 2.0,
    }
}

fn config(cases: u32) -> ProptestConfig {
    common::proptest_config(cases, 0x5eed_de17a)
}

proptest! {
    #![proptest_config(config(512))]

    /// Whatever the edit, the delta rebuilds the new map exactly.
    #[test]
    fn a_delta_rebuilds_the_new_map_exactly(base in polygons(), edits in vec(edit(), 0..6)) {
        let new = edited(base.clone(), &edits);
        let pieces = diff(&base, &new);
        prop_assert_eq!(apply(&base, &pieces).unwrap(), new);
    }

    /// Also through the wire: encode the delta, decode it, apply it.
    #[test]
    fn a_delta_survives_the_codec(base in polygons(), edits in vec(edit(), 1..4)) {
        let new = global(8, edited(base.clone(), &edits));
        let delta = MapDelta::between(7, &base, &new);
        let back: MapDelta = codec::decode(&codec::encode(&delta).unwrap()).unwrap();
        prop_assert_eq!(back.apply_to(&base).unwrap(), new);
    }

    /// A delta whose pieces were tampered with either applies (to something) or fails
    /// with a typed error; never a panic, never more than the limits.
    #[test]
    fn tampered_pieces_never_panic(
        base in polygons(),
        pieces in vec(any::<(u32, u32, u32)>(), 1..8),
    ) {
        let delta = vec![DeltaPolygon {
            outer: DeltaRing {
                pieces: pieces
                    .into_iter()
                    .map(|(ring, start, len)| RingPiece::Copy { ring: ring % 8, start: start % 64, len: len % 64 })
                    .collect(),
            },
            holes: vec![],
        }];
        let _ = apply(&base, &delta);
    }

    /// A follower that reads every publication of the sender holds each version exactly,
    /// and most versions go out as deltas smaller than the map.
    #[test]
    fn a_follower_holds_every_version_the_sender_sent(
        base in polygons(),
        steps in vec(vec(edit(), 1..3), 1..12),
    ) {
        let mut sender = MapSender::default();
        let mut follower = MapFollower::default();
        let mut map = base;
        for (i, edits) in steps.iter().enumerate() {
            map = edited(map, edits);
            let version = 1 + i as u64;
            let published = sender.next(&global(version, map.clone())).unwrap();
            prop_assert!(i > 0 || published.keyframe, "the first version is a keyframe");
            prop_assert_eq!(published.keyframe, published.payloads == published.snapshot);
            for p in &published.payloads {
                prop_assert_eq!(follower.accept(p).unwrap(), Followed::Updated(version));
            }
            prop_assert_eq!(&follower.map().unwrap().polygons, &map);
        }
    }
}

fn square(x0: f32, n: usize) -> MapRing {
    // A ring of n vertices on a circle of 1 m radius around (x0, 0).
    let mut vertices = Vec::with_capacity(n);
    for i in 0..n {
        #[expect(clippy::cast_precision_loss, reason = "test ring sizes are far below 2^24")]
        let a = i as f32 / n as f32 * std::f32::consts::TAU;
        vertices.push(Point2 { x_m: x0 + a.cos(), y_m: a.sin() });
    }
    MapRing { labels: vec![EdgeLabel::Free; n], vertices }
}

#[test]
fn a_one_corner_change_costs_a_few_pieces_not_the_map() {
    let base = vec![MapPolygon { outer: square(0.0, 5_000), holes: vec![square(0.2, 50)] }];
    let mut new = base.clone();
    new[0].outer.vertices[1_234].x_m += 0.01;
    new[0].outer.vertices.rotate_left(700); // a merge may start the ring elsewhere
    new[0].outer.labels.rotate_left(700);
    let v1 = global(1, base.clone());
    let v2 = global(2, new.clone());
    let delta = MapDelta::between(1, &base, &v2);
    let delta_bytes = codec::encode(&delta).unwrap().len();
    let full_bytes = codec::encode(&v2).unwrap().len();
    assert_eq!(delta.apply_to(&v1.polygons).unwrap(), v2);
    let pieces: usize = delta.polygons[0].outer.pieces.len();
    assert!(pieces <= 4, "{pieces} pieces for one moved corner: {:?}", delta.polygons[0].outer);
    assert!(delta_bytes * 100 < full_bytes, "delta {delta_bytes} B, map {full_bytes} B");
}

#[test]
fn pieces_that_name_what_the_base_lacks_are_refused_by_name() {
    let base = vec![MapPolygon { outer: square(0.0, 10), holes: vec![] }];
    let copy = |ring, start, len| {
        vec![DeltaPolygon {
            outer: DeltaRing { pieces: vec![RingPiece::Copy { ring, start, len }] },
            holes: vec![],
        }]
    };
    assert_eq!(apply(&base, &copy(1, 0, 3)), Err(DeltaError::NoSuchRing { ring: 1, rings: 1 }));
    assert_eq!(
        apply(&base, &copy(0, 10, 3)),
        Err(DeltaError::BadRun { start: 10, len: 3, ring_len: 10 })
    );
    assert_eq!(
        apply(&base, &copy(0, 0, 0)),
        Err(DeltaError::BadRun { start: 0, len: 0, ring_len: 10 })
    );
    assert_eq!(
        apply(&base, &copy(0, 0, 11)),
        Err(DeltaError::BadRun { start: 0, len: 11, ring_len: 10 })
    );
    // Many copies of one ring: refused on the count before anything is copied.
    let many = vec![DeltaPolygon {
        outer: DeltaRing { pieces: vec![RingPiece::Copy { ring: 0, start: 0, len: 10 }; 30_000] },
        holes: vec![],
    }];
    assert!(matches!(apply(&base, &many), Err(DeltaError::TooBig { .. })));
    let unlabelled = vec![DeltaPolygon {
        outer: DeltaRing {
            pieces: vec![RingPiece::New(Box::new(NewRun {
                vertices: square(0.0, 3).vertices,
                labels: vec![],
            }))],
        },
        holes: vec![],
    }];
    assert_eq!(apply(&base, &unlabelled), Err(DeltaError::Labels { vertices: 3, labels: 0 }));
    let empty_rings = vec![DeltaPolygon::default(); 100_000];
    assert_eq!(apply(&base, &empty_rings), Err(DeltaError::Degenerate { vertices: 0 }));
}

#[test]
fn the_follower_reports_gaps_and_ignores_the_stale() {
    let v1 = global(1, vec![MapPolygon { outer: square(0.0, 10), holes: vec![] }]);
    let mut p2 = v1.polygons.clone();
    p2[0].outer.vertices[3].y_m += 0.5;
    let v2 = global(2, p2.clone());
    let mut p3 = p2.clone();
    p3[0].outer.vertices[5].y_m += 0.5;
    let v3 = global(3, p3);
    let d12 = codec::encode(&MapDelta::between(1, &v1.polygons, &v2)).unwrap();
    let d23 = codec::encode(&MapDelta::between(2, &v2.polygons, &v3)).unwrap();
    let k1 = codec::encode(&v1).unwrap();
    let mut f = MapFollower::default();
    assert_eq!(f.accept(&d23).unwrap(), Followed::Gap { held: None, base: 2 });
    assert_eq!(f.accept(&k1).unwrap(), Followed::Updated(1));
    // d12 lost on the way: d23 does not apply to version 1.
    assert_eq!(f.accept(&d23).unwrap(), Followed::Gap { held: Some(1), base: 2 });
    assert_eq!(f.accept(&d12).unwrap(), Followed::Updated(2));
    assert_eq!(f.accept(&d12).unwrap(), Followed::Stale);
    assert_eq!(f.accept(&k1).unwrap(), Followed::Stale);
    assert_eq!(f.accept(&d23).unwrap(), Followed::Updated(3));
    assert_eq!(f.map(), Some(&v3));
    // Not a map message; garbage; a delta that is not newer than its own base.
    let scan = codec::encode(&fixtures::scan(4, 1)).unwrap();
    assert_eq!(f.accept(&scan), Err(FollowError::Kind(MessageKind::Scan)));
    assert!(matches!(f.accept(&[0xF1, PROTOCOL_VERSION, 12, 0xFF]), Err(FollowError::Decode(_))));
    let mut backwards = MapDelta::between(5, &v3.polygons, &global(4, v3.polygons.clone()));
    backwards.version = 9;
    backwards.base_version = 9;
    assert!(matches!(f.accept(&codec::encode(&backwards).unwrap()), Err(FollowError::Invalid(_))));
    assert_eq!(f.version(), Some(3), "a refused input leaves the map as it was");
    // A restarted coordinator numbers versions again from its snapshot: its keyframe is
    // taken whatever its version, and the old origin's deltas no longer apply.
    let restarted = GlobalMap { origin: 8, ..v2.clone() };
    assert_eq!(f.accept(&codec::encode(&restarted).unwrap()).unwrap(), Followed::Updated(2));
    assert_eq!(f.accept(&d23).unwrap(), Followed::Gap { held: Some(2), base: 2 });
    assert_eq!(f.map(), Some(&restarted));
}

#[test]
fn a_map_beyond_one_message_travels_in_parts() {
    // Two 140 000-vertex rings: about 2.5 MB encoded, more than one message may hold.
    let big = global(
        5,
        vec![
            MapPolygon { outer: square(0.0, 140_000), holes: vec![] },
            MapPolygon { outer: square(5.0, 140_000), holes: vec![] },
        ],
    );
    assert!(codec::encode(&big).is_err(), "too large for one message");
    let parts = codec::encode_parts(&big, big.version).unwrap();
    assert!(parts.len() >= 3);
    assert!(parts.iter().all(|p| p.len() <= MAX_MESSAGE_BYTES));
    let mut f = MapFollower::default();
    for p in &parts[..parts.len() - 1] {
        assert_eq!(f.accept(p).unwrap(), Followed::Partial);
    }
    assert_eq!(f.accept(&parts[parts.len() - 1]).unwrap(), Followed::Updated(5));
    assert_eq!(f.map(), Some(&big));
    // The sender sends it so too.
    let mut sender = MapSender::default();
    let published = sender.next(&big).unwrap();
    assert!(published.keyframe);
    assert_eq!(published.payloads.len(), parts.len());
    let mut h = MapFollower::default();
    let last = published.payloads.iter().map(|p| h.accept(p).unwrap()).last();
    assert_eq!(last, Some(Followed::Updated(5)));
    assert_eq!(h.map(), Some(&big));
    // A lost middle part loses that message, and the next one starts clean.
    let mut g = MapFollower::default();
    assert_eq!(g.accept(&parts[0]).unwrap(), Followed::Partial);
    assert!(matches!(g.accept(&parts[2]), Err(FollowError::Part(PartError::OutOfOrder { .. }))));
    for p in &parts[..parts.len() - 1] {
        assert_eq!(g.accept(p).unwrap(), Followed::Partial);
    }
    assert_eq!(g.accept(&parts[parts.len() - 1]).unwrap(), Followed::Updated(5));
}

#[test]
fn hostile_parts_cannot_make_the_receiver_hold_more_than_arrived() {
    let mut r = Reassembly::default();
    let part = |id, total_len, offset, bytes: Vec<u8>| MessagePart { id, total_len, offset, bytes };
    // Announces 4 GiB: refused outright.
    assert!(matches!(r.push(&part(1, u32::MAX, 0, vec![0; 8])), Err(PartError::TooLarge { .. })));
    // Runs past its own total.
    assert!(matches!(r.push(&part(1, 8, 4, vec![0; 8])), Err(PartError::TooLarge { .. })));
    // A start, then a part of another message: the first is dropped.
    assert_eq!(r.push(&part(1, 8, 0, vec![0; 4])), Ok(None));
    assert!(matches!(r.push(&part(2, 8, 4, vec![0; 4])), Err(PartError::OutOfOrder { .. })));
    assert!(matches!(r.push(&part(1, 8, 4, vec![0; 4])), Err(PartError::OutOfOrder { .. })));
    // A whole message assembled from parts that is itself a part is refused on decode.
    let inner = codec::encode(&fixtures::message_part()).unwrap();
    let total = u32::try_from(inner.len()).unwrap();
    let whole = r.push(&part(3, total, 0, inner)).unwrap().unwrap();
    assert!(codec::decode_assembled::<GlobalMap>(&whole).is_err());
}

/// Twenty merges of a 2 000-vertex map, each changing a few vertices: after the first,
/// most go out as deltas, and the bytes sent are a fraction of twenty keyframes.
#[test]
fn a_growing_map_goes_out_mostly_as_deltas() {
    let mut sender = MapSender::default();
    let mut follower = MapFollower::default();
    let mut map = vec![MapPolygon { outer: square(0.0, 2_000), holes: vec![square(0.3, 40)] }];
    let (mut deltas, mut sent, mut keyframes_bytes) = (0, 0, 0);
    for version in 1..=20u64 {
        let k = usize::try_from(version).unwrap() * 97;
        map[0].outer.vertices[k].x_m += 0.01;
        map[0].outer.vertices.insert(k + 1, Point2 { x_m: 0.5, y_m: 0.5 });
        map[0].outer.labels.insert(k + 1, EdgeLabel::Free);
        let published = sender.next(&global(version, map.clone())).unwrap();
        deltas += usize::from(!published.keyframe);
        sent += published.payloads.iter().map(Vec::len).sum::<usize>();
        keyframes_bytes += published.snapshot.iter().map(Vec::len).sum::<usize>();
        for p in &published.payloads {
            assert_eq!(follower.accept(p).unwrap(), Followed::Updated(version));
        }
    }
    assert_eq!(follower.map().unwrap().polygons, map);
    assert!(deltas >= 18, "{deltas} deltas of 20");
    assert!(sent * 10 < keyframes_bytes, "sent {sent} B, keyframes would be {keyframes_bytes} B");
}

/// A lost delta: the next one is a gap, and the queryable's keyframe heals it.
#[test]
fn a_lost_delta_is_a_gap_that_the_queried_keyframe_heals() {
    let mut sender = MapSender::default();
    let mut map = vec![MapPolygon { outer: square(0.0, 100), holes: vec![] }];
    let mut published = Vec::new();
    for version in 1..=4u64 {
        map[0].outer.vertices[usize::try_from(version).unwrap()].y_m += 0.1;
        published.push(sender.next(&global(version, map.clone())).unwrap());
    }
    let mut follower = MapFollower::default();
    assert_eq!(follower.accept(&published[0].payloads[0]).unwrap(), Followed::Updated(1));
    assert_eq!(follower.accept(&published[1].payloads[0]).unwrap(), Followed::Updated(2));
    // Version 3 is lost on the way.
    let got = follower.accept(&published[3].payloads[0]).unwrap();
    assert_eq!(got, Followed::Gap { held: Some(2), base: 3 });
    assert_eq!(follower.resync(&published[3].snapshot[0]).unwrap(), Followed::Updated(4));
    assert_eq!(follower.map().unwrap().polygons, map);
}

/// A forged keyframe of the real origin at version u64::MAX holds the follower only until
/// the real deltas have been behind it three times; a forged version just ahead (the
/// real next one) is caught by the base digest of the real delta after it.
#[test]
fn a_forged_version_does_not_freeze_the_follower() {
    let mut sender = MapSender::default();
    let mut follower = MapFollower::default();
    let other = |x0| vec![MapPolygon { outer: square(x0, 5), holes: vec![] }];
    let mut map = vec![MapPolygon { outer: square(0.0, 50), holes: vec![] }];
    let first = sender.next(&global(1, map.clone())).unwrap();
    follower.accept(&first.payloads[0]).unwrap();
    let forged = global(u64::MAX, other(9.0));
    let got = follower.accept(&codec::encode(&forged).unwrap()).unwrap();
    assert_eq!(got, Followed::Updated(u64::MAX));
    let mut answers = Vec::new();
    for v in 2..=4u64 {
        map[0].outer.vertices[usize::try_from(v).unwrap()].x_m += 0.1;
        let published = sender.next(&global(v, map.clone())).unwrap();
        answers.push(follower.accept(&published.payloads[0]).unwrap());
        if let Some(Followed::Gap { .. }) = answers.last() {
            for p in &published.snapshot {
                follower.resync(p).unwrap();
            }
        }
    }
    assert_eq!(answers[..2], [Followed::Stale, Followed::Stale]);
    assert!(matches!(answers[2], Followed::Gap { .. }), "{answers:?}");
    assert_eq!(follower.map().unwrap().polygons, map);

    // A forged v5 (the real next version, other content), then the real v5 (stale: same
    // version) and the real v6, whose base digest is not the forged map's.
    let got = follower.accept(&codec::encode(&global(5, other(7.0))).unwrap()).unwrap();
    assert_eq!(got, Followed::Updated(5));
    map[0].outer.vertices[9].x_m += 0.1;
    let p5 = sender.next(&global(5, map.clone())).unwrap();
    assert_eq!(follower.accept(&p5.payloads[0]).unwrap(), Followed::Stale);
    map[0].outer.vertices[10].x_m += 0.1;
    let p6 = sender.next(&global(6, map.clone())).unwrap();
    assert!(!p6.keyframe);
    let got = follower.accept(&p6.payloads[0]).unwrap();
    assert_eq!(got, Followed::Gap { held: Some(5), base: 5 });
    assert_eq!(follower.resync(&p6.snapshot[0]).unwrap(), Followed::Updated(6));
    assert_eq!(follower.map().unwrap().polygons, map);
}

/// A map every follower would refuse is not sent; the next version builds on the last
/// one that was.
#[test]
fn the_sender_does_not_send_a_map_the_contract_refuses() {
    let mut sender = MapSender::default();
    let mut follower = MapFollower::default();
    let ok = global(1, vec![MapPolygon { outer: square(0.0, 20), holes: vec![] }]);
    follower.accept(&sender.next(&ok).unwrap().payloads[0]).unwrap();
    let mut far = ok.clone();
    far.version = 2;
    far.polygons[0].outer.vertices[0].x_m = 20_000.0;
    assert!(matches!(sender.next(&far), Err(SendError::Invalid(_))));
    let mut next = ok.clone();
    next.version = 3;
    next.polygons[0].outer.vertices[1].x_m += 0.5;
    let published = sender.next(&next).unwrap();
    assert!(!published.keyframe);
    assert_eq!(follower.accept(&published.payloads[0]).unwrap(), Followed::Updated(3));
}

/// A forged keyframe far ahead while the coordinator sends keyframes only (a small map
/// that a merge rewrites): three stale keyframes in a row are a gap too.
#[test]
fn stale_keyframes_in_a_row_are_a_gap() {
    let mut follower = MapFollower::default();
    let real = |v| global(v, vec![MapPolygon { outer: square(0.0, 4), holes: vec![] }]);
    follower.accept(&codec::encode(&real(1)).unwrap()).unwrap();
    let forged = global(u64::MAX, vec![MapPolygon { outer: square(5.0, 4), holes: vec![] }]);
    follower.accept(&codec::encode(&forged).unwrap()).unwrap();
    let answers: Vec<_> =
        (2..=4).map(|v| follower.accept(&codec::encode(&real(v)).unwrap()).unwrap()).collect();
    assert_eq!(answers[..2], [Followed::Stale, Followed::Stale]);
    assert!(matches!(answers[2], Followed::Gap { .. }), "{answers:?}");
    assert_eq!(follower.resync(&codec::encode(&real(4)).unwrap()).unwrap(), Followed::Updated(4));
    // Right after a resync, the deltas that were on the way while the query was are stale,
    // not a sign of being ahead.
    for _ in 0..5 {
        assert_eq!(follower.accept(&codec::encode(&real(3)).unwrap()).unwrap(), Followed::Stale);
    }
}

/// A base ring whose labels do not match its vertices (never held by a follower, which
/// checks what it holds) is refused by `apply`, not a panic.
#[test]
fn apply_refuses_a_malformed_base() {
    let mut base = vec![MapPolygon { outer: square(0.0, 10), holes: vec![] }];
    base[0].outer.labels.truncate(4);
    let copy = vec![DeltaPolygon {
        outer: DeltaRing { pieces: vec![RingPiece::Copy { ring: 0, start: 0, len: 8 }] },
        holes: vec![],
    }];
    assert_eq!(apply(&base, &copy), Err(DeltaError::Labels { vertices: 10, labels: 4 }));
}

/// More rings than a map may have: refused before anything is built.
#[test]
fn a_delta_of_too_many_rings_is_refused() {
    let base = vec![MapPolygon { outer: square(0.0, 3), holes: vec![] }];
    let tiny = DeltaPolygon {
        outer: DeltaRing { pieces: vec![RingPiece::Copy { ring: 0, start: 0, len: 3 }] },
        holes: vec![],
    };
    let many = vec![tiny; check::MAX_MAP_RINGS + 1];
    assert!(matches!(apply(&base, &many), Err(DeltaError::TooBig { .. })));
}

/// Two coordinators (a resumed one numbering a version again) send that version's
/// keyframe in parts: interleaved, their parts never splice into one message.
#[test]
fn parts_of_two_origins_do_not_splice() {
    let big = |origin, x0| GlobalMap {
        origin,
        ..global(
            5,
            vec![
                MapPolygon { outer: square(x0, 140_000), holes: vec![] },
                MapPolygon { outer: square(x0 + 5.0, 140_000), holes: vec![] },
            ],
        )
    };
    let a = MapSender::default().next(&big(1, 0.0)).unwrap().payloads;
    let b = MapSender::default().next(&big(2, 20.0)).unwrap().payloads;
    assert!(a.len() >= 3 && a.len() == b.len());
    let mut f = MapFollower::default();
    assert_eq!(f.accept(&a[0]).unwrap(), Followed::Partial);
    assert!(matches!(f.accept(&b[1]), Err(FollowError::Part(PartError::OutOfOrder { .. }))));
    for p in &a[1..] {
        let _ = f.accept(p);
    }
    assert_eq!(f.map(), None, "a keyframe missing its first part was assembled");
    for p in &b {
        let _ = f.accept(p);
    }
    assert_eq!(f.map(), Some(&big(2, 20.0)));
}
