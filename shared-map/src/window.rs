//! Booleans confined to a window: a merge costs what the scan touches, not what the map
//! holds.
//!
//! Every boolean of a merge cuts or adds shapes that lie near the scan, but a boolean
//! engine sweeps all the edges it is given, so merging into a 10 000-vertex map cost three
//! times as much as into a 1 000-vertex one although both scans changed the same few
//! square metres. Here a region `G` is **split** by an axis-aligned box `W` (on the
//! boolean's integer grid) that contains every shape of the operation:
//!
//! * the part of `G` inside `W`, as closed rings: each ring's pieces inside `W`, joined
//!   along the border of `W` (edges tagged [`Tag::Cut`]). Which way round the border a
//!   join runs decides the winding inside `W`, so it is the way that makes the loop
//!   "outside piece + join backwards" wind zero times around `W`: its winding is counted
//!   exactly, as signed crossings of a ray from the centre of `W` (integers only);
//! * the pieces of `G`'s boundary outside `W`, as chains from the point where a ring
//!   leaves `W` to the point where it comes back, and whole rings outside `W`. A whole
//!   ring that winds around `W` (an outer ring around it) adds the border of `W` itself.
//!
//! The operation runs on the inside part only. Its result's boundary inside `W` is then
//! **stitched** to the outside chains: edges along the border are the joins (dropped),
//! every other chain starts where an outside chain ends. Nothing outside `W` can change
//! (no shape of the operation reaches it), so the result is the whole-map boolean up to
//! the crossing points, which are rounded onto the border; where the original edge
//! survived unchanged the crossing point is taken out again, so no vertices accumulate
//! along window borders.
//!
//! The window is moved off every vertex of `G` (by whole grid units), so no edge of `G`
//! runs along its border and border edges are always joins. Anything this cannot
//! represent (an edge touching a corner, two crossings at one grid point, a result
//! piece that does not link) makes [`split`] or [`stitch`] return `None`, and the caller
//! runs the whole-map boolean instead: the window is a shortcut, never a different answer.

use crate::geom::{Point2, point_in_ring, signed_area};
use crate::label::EdgeLabel;
use crate::overlay::{Tag, TaggedPolygon, TaggedRing, from_grid, to_grid};
use crate::region::{Polygon, Ring, SafeRegion, probe};
use std::collections::HashMap;

/// A grid point (boolean units, 0.1 mm).
type Gp = (i64, i64);

/// How often [`Window::around`] moves a border off a vertex before it gives up.
const MAX_NUDGES: usize = 64;
/// The same, as a distance in grid units.
#[expect(clippy::cast_possible_wrap, reason = "64")]
const N: i64 = MAX_NUDGES as i64;

/// An axis-aligned box on the boolean grid, with no vertex of the split region on any of
/// its four border lines.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Window {
    x0: i64,
    y0: i64,
    x1: i64,
    y1: i64,
}

fn grid(p: Point2) -> Gp {
    let g = to_grid(p);
    (i64::from(g.x), i64::from(g.y))
}

fn point(g: Gp) -> Point2 {
    // Grid points come from `to_grid` and stay within its i32 range.
    let c = |v: i64| i32::try_from(v).unwrap_or(if v < 0 { i32::MIN } else { i32::MAX });
    from_grid(i_overlay::i_float::int::point::IntPoint::new(c(g.0), c(g.1)))
}

fn bbox_of(ring: &Ring) -> Option<(Gp, Gp)> {
    let mut it = ring.vertices().iter().map(|&p| grid(p));
    let first = it.next()?;
    Some(it.fold((first, first), |(lo, hi), p| {
        ((lo.0.min(p.0), lo.1.min(p.1)), (hi.0.max(p.0), hi.1.max(p.1)))
    }))
}

impl Window {
    /// The box `min..max` (metres), widened to whole grid units and by one more, then
    /// moved outwards off every vertex of `region` that lies on one of its border lines.
    /// `None` if that does not settle, or the box is degenerate.
    pub(crate) fn around(min: Point2, max: Point2, region: &SafeRegion) -> Option<Self> {
        let (lo, hi) = (grid(min), grid(max));
        let mut w = Window { x0: lo.0 - 1, y0: lo.1 - 1, x1: hi.0 + 1, y1: hi.1 + 1 };
        if w.x1 - w.x0 < 2 || w.y1 - w.y0 < 2 {
            return None;
        }
        // Every polygon the box can reach after moving (a side moves at most
        // `MAX_NUDGES` units).
        let reach = Window { x0: w.x0 - N, y0: w.y0 - N, x1: w.x1 + N, y1: w.y1 + N };
        let near: Vec<&Polygon> = region.polygons().iter().filter(|p| reach.reaches(p)).collect();
        for _ in 0..MAX_NUDGES {
            let mut moved = false;
            for &p in &near {
                for v in p.rings().flat_map(|r| r.vertices()).map(|&v| grid(v)) {
                    // Each border line steps outwards off a vertex lying on it.
                    for (line, coord, step) in [
                        (&mut w.x0, v.0, -1),
                        (&mut w.x1, v.0, 1),
                        (&mut w.y0, v.1, -1),
                        (&mut w.y1, v.1, 1),
                    ] {
                        if *line == coord {
                            *line += step;
                            moved = true;
                        }
                    }
                }
            }
            if !moved {
                return Some(w);
            }
        }
        None
    }

    /// `true` when the outer ring's bounding box meets the box: the polygon may have a
    /// part inside it.
    fn reaches(&self, poly: &Polygon) -> bool {
        bbox_of(&poly.outer).is_some_and(|(lo, hi)| {
            lo.0 <= self.x1 && self.x0 <= hi.0 && lo.1 <= self.y1 && self.y0 <= hi.1
        })
    }

    fn strictly_inside(&self, p: Gp) -> bool {
        self.x0 < p.0 && p.0 < self.x1 && self.y0 < p.1 && p.1 < self.y1
    }

    fn on_border(&self, p: Gp) -> bool {
        p.0 == self.x0 || p.0 == self.x1 || p.1 == self.y0 || p.1 == self.y1
    }

    fn same_side(&self, p: Gp, q: Gp) -> bool {
        (p.0 == self.x0 && q.0 == self.x0)
            || (p.0 == self.x1 && q.0 == self.x1)
            || (p.1 == self.y0 && q.1 == self.y0)
            || (p.1 == self.y1 && q.1 == self.y1)
    }

    fn is_corner(&self, p: Gp) -> bool {
        (p.0 == self.x0 || p.0 == self.x1) && (p.1 == self.y0 || p.1 == self.y1)
    }

    /// Doubled width and height.
    fn w2(&self) -> i64 {
        2 * (self.x1 - self.x0)
    }

    fn h2(&self) -> i64 {
        2 * (self.y1 - self.y0)
    }

    /// Position of a border point along the border, counter-clockwise from where the ray
    /// from the centre along +x leaves the box (doubled units, `0..perimeter`).
    fn along(&self, p: Gp) -> i64 {
        let (w2, h2) = (self.w2(), self.h2());
        let cy2 = self.y0 + self.y1;
        if p.0 == self.x1 {
            if 2 * p.1 >= cy2 { 2 * p.1 - cy2 } else { 2 * p.1 - cy2 + 2 * w2 + 2 * h2 }
        } else if p.1 == self.y1 {
            h2 / 2 + 2 * (self.x1 - p.0)
        } else if p.0 == self.x0 {
            h2 / 2 + w2 + 2 * (self.y1 - p.1)
        } else {
            h2 / 2 + w2 + h2 + 2 * (p.0 - self.x0)
        }
    }

    /// The four corners with their positions along the border, counter-clockwise.
    fn corners(&self) -> [(i64, Gp); 4] {
        let (w2, h2) = (self.w2(), self.h2());
        [
            (h2 / 2, (self.x1, self.y1)),
            (h2 / 2 + w2, (self.x0, self.y1)),
            (h2 / 2 + w2 + h2, (self.x0, self.y0)),
            (h2 / 2 + 2 * w2 + h2, (self.x1, self.y0)),
        ]
    }

    /// The corners passed going from border point `e` to border point `n`, counter-
    /// clockwise or clockwise.
    fn path(&self, e: Gp, n: Gp, ccw: bool) -> Vec<Gp> {
        let (se, sn) = (self.along(e), self.along(n));
        let corners = self.corners();
        let between = |from: i64, to: i64| -> Vec<Gp> {
            // Counter-clockwise from `from` to `to`, wrapping at the ray.
            let mut v: Vec<Gp> = Vec::new();
            if to > from {
                v.extend(corners.iter().filter(|c| from < c.0 && c.0 < to).map(|c| c.1));
            } else {
                v.extend(corners.iter().filter(|c| c.0 > from).map(|c| c.1));
                v.extend(corners.iter().filter(|c| c.0 < to).map(|c| c.1));
            }
            v
        };
        if ccw {
            between(se, sn)
        } else {
            let mut v = between(sn, se);
            v.reverse();
            v
        }
    }

    /// Signed crossings of the segment `a → b` with the ray from the centre along +x
    /// (half-open: a point with `y ≥ centre` counts as above): +1 upwards, −1 downwards.
    fn ray_crossing(&self, a: Gp, b: Gp) -> i64 {
        let (cx2, cy2) = (i128::from(self.x0 + self.x1), i128::from(self.y0 + self.y1));
        let above = |p: Gp| 2 * i128::from(p.1) >= cy2;
        let (ua, ub) = (above(a), above(b));
        if ua == ub {
            return 0;
        }
        let (ax, ay, bx, by) = (i128::from(a.0), i128::from(a.1), i128::from(b.0), i128::from(b.1));
        // Sign of (x at the crossing − centre x) · (by − ay).
        let s = (2 * ax - cx2) * (by - ay) + (cy2 - 2 * ay) * (bx - ax);
        let dy_positive = by > ay;
        let right = if dy_positive { s > 0 } else { s < 0 };
        match (right, ub) {
            (false, _) => 0,
            (true, true) => 1,
            (true, false) => -1,
        }
    }

    /// Where the segment `p → q` enters and leaves the closed box, as points on the
    /// border rounded to the grid (`None` for a part that is not there: the segment
    /// starts or ends inside). `Err` for a segment that only touches a corner.
    fn crossings(&self, p: Gp, q: Gp) -> Result<(Option<Gp>, Option<Gp>), ()> {
        let (dx, dy) = (i128::from(q.0 - p.0), i128::from(q.1 - p.1));
        let (px, py) = (i128::from(p.0), i128::from(p.1));
        // Liang–Barsky with exact rationals t = num / den, den > 0.
        let mut enter: (i128, i128, u8) = (0, 1, 255);
        let mut leave: (i128, i128, u8) = (1, 1, 255);
        let sides: [(i128, i128, u8); 4] = [
            (-dx, px - i128::from(self.x0), 0),
            (dx, i128::from(self.x1) - px, 1),
            (-dy, py - i128::from(self.y0), 2),
            (dy, i128::from(self.y1) - py, 3),
        ];
        for (pk, qk, side) in sides {
            if pk == 0 {
                if qk < 0 {
                    return Ok((None, None));
                }
                continue;
            }
            // t = qk / pk with a positive denominator.
            let (num, den) = if pk < 0 { (-qk, -pk) } else { (qk, pk) };
            if pk < 0 {
                if num * enter.1 > enter.0 * den {
                    enter = (num, den, side);
                }
            } else if num * leave.1 < leave.0 * den {
                leave = (num, den, side);
            }
        }
        let cmp = enter.0 * leave.1 - leave.0 * enter.1;
        if cmp > 0 {
            return Ok((None, None));
        }
        if cmp == 0 {
            return Err(());
        }
        let at = |(num, den, side): (i128, i128, u8)| -> Option<Gp> {
            if side == 255 {
                return None;
            }
            let round = |v: i128| -> i64 {
                // Nearest integer of v / den (den > 0).
                let q = v.div_euclid(den);
                let r = v.rem_euclid(den);
                let q = if 2 * r >= den { q + 1 } else { q };
                i64::try_from(q).unwrap_or(0)
            };
            Some(match side {
                0 => (self.x0, round(py * den + dy * num)),
                1 => (self.x1, round(py * den + dy * num)),
                2 => (round(px * den + dx * num), self.y0),
                _ => (round(px * den + dx * num), self.y1),
            })
        };
        Ok((at(enter), at(leave)))
    }
}

/// A piece of a ring's boundary outside the window, from where it leaves to where it
/// comes back; `labels[i]` labels the edge leaving `points[i]`.
#[derive(Debug)]
struct Chain {
    points: Vec<Gp>,
    labels: Vec<EdgeLabel>,
}

/// A crossing point and the edge of the region it was cut from.
#[derive(Debug, Clone, Copy)]
struct Cut {
    a: Gp,
    b: Gp,
    label: EdgeLabel,
}

/// A region split by a window (see the module docs).
#[derive(Debug)]
pub(crate) struct Split {
    window: Window,
    /// Polygons that do not reach the window, as they are.
    far: Vec<Polygon>,
    /// The reaching polygons' share of the window: the region's edges with their labels,
    /// joins along the border tagged `Cut`.
    pub(crate) inside: Vec<TaggedRing>,
    chains: Vec<Chain>,
    /// Rings of reaching polygons wholly outside the window.
    outside: Vec<Ring>,
    cuts: HashMap<Gp, Cut>,
}

/// Splits `region` by `window`; `None` where the split cannot be represented exactly.
pub(crate) fn split(region: &SafeRegion, window: &Window) -> Option<Split> {
    let w = *window;
    let mut out = Split {
        window: w,
        far: Vec::new(),
        inside: Vec::new(),
        chains: Vec::new(),
        outside: Vec::new(),
        cuts: HashMap::new(),
    };
    let mut winding_around = 0i64;
    let mut touched: Vec<Vec<Gp>> = Vec::new();
    let mut far_boxes: Vec<(Gp, Gp)> = Vec::new();
    for poly in region.polygons() {
        let Some(bb) = bbox_of(&poly.outer) else { continue };
        if !(bb.0.0 <= w.x1 && w.x0 <= bb.1.0 && bb.0.1 <= w.y1 && w.y0 <= bb.1.1) {
            out.far.push(poly.clone());
            far_boxes.push(bb);
            continue;
        }
        for ring in poly.rings() {
            let pts: Vec<Gp> = ring.vertices().iter().map(|&p| grid(p)).collect();
            let labels = ring.labels();
            let n = pts.len();
            // The ring as vertices and crossing points in order: (point, kind, edge).
            // kind: 0 vertex, 1 entry, 2 exit.
            let mut seq: Vec<(Gp, u8, usize)> = Vec::with_capacity(n + 4);
            let mut crossed = false;
            for i in 0..n {
                let (p, q) = (pts[i], pts[(i + 1) % n]);
                seq.push((p, 0, i));
                if w.strictly_inside(p) && w.strictly_inside(q) {
                    continue;
                }
                // Both beyond one border line: no crossing (most edges of a big map).
                if (p.0 < w.x0 && q.0 < w.x0)
                    || (p.0 > w.x1 && q.0 > w.x1)
                    || (p.1 < w.y0 && q.1 < w.y0)
                    || (p.1 > w.y1 && q.1 > w.y1)
                {
                    continue;
                }
                let (entry, exit) = w.crossings(p, q).ok()?;
                // A segment starting inside has no entry; one ending inside no exit.
                let entry = entry.filter(|_| !w.strictly_inside(p));
                let exit = exit.filter(|_| !w.strictly_inside(q));
                for (c, kind) in [(entry, 1u8), (exit, 2u8)] {
                    let Some(c) = c else { continue };
                    if w.is_corner(c) || c == p || c == q {
                        return None;
                    }
                    let cut = Cut { a: p, b: q, label: labels[i] };
                    if out.cuts.insert(c, cut).is_some() {
                        return None;
                    }
                    seq.push((c, kind, i));
                    crossed = true;
                }
            }
            touched.push(pts.clone());
            if !crossed {
                if w.strictly_inside(pts[0]) {
                    out.inside.push(TaggedRing {
                        points: ring.vertices().to_vec(),
                        tags: labels.iter().map(|&l| Tag::Label(l)).collect(),
                    });
                } else {
                    let m: i64 = (0..n).map(|i| w.ray_crossing(pts[i], pts[(i + 1) % n])).sum();
                    winding_around += m;
                    out.outside.push(ring.clone());
                }
                continue;
            }
            // Start at an exit: outside chains run exit → entry, inside ones entry → exit.
            let start = seq.iter().position(|s| s.1 == 2)?;
            seq.rotate_left(start);
            seq.push(seq[0]);
            let mut inside_pts: Vec<Point2> = Vec::new();
            let mut inside_tags: Vec<Tag> = Vec::new();
            let mut k = 0;
            while k + 1 < seq.len() {
                // Outside chain from seq[k] (an exit).
                let exit = seq[k].0;
                let mut chain = Chain { points: vec![exit], labels: vec![labels[seq[k].2]] };
                k += 1;
                while seq[k].1 == 0 {
                    chain.points.push(seq[k].0);
                    chain.labels.push(labels[seq[k].2]);
                    k += 1;
                }
                if seq[k].1 != 1 {
                    return None;
                }
                let entry = seq[k].0;
                chain.points.push(entry);
                let m: i64 = chain.points.windows(2).map(|s| w.ray_crossing(s[0], s[1])).sum();
                let wrap = i64::from(w.along(entry) < w.along(exit));
                let ccw = if m == wrap {
                    true
                } else if m == wrap - 1 {
                    false
                } else {
                    return None;
                };
                // The join from `exit` to `entry` along the border.
                inside_pts.push(point(exit));
                inside_tags.push(Tag::Cut);
                for c in w.path(exit, entry, ccw) {
                    inside_pts.push(point(c));
                    inside_tags.push(Tag::Cut);
                }
                out.chains.push(chain);
                // Inside chain from the entry to the next exit.
                inside_pts.push(point(entry));
                inside_tags.push(Tag::Label(labels[seq[k].2]));
                k += 1;
                while seq[k].1 == 0 {
                    inside_pts.push(point(seq[k].0));
                    inside_tags.push(Tag::Label(labels[seq[k].2]));
                    k += 1;
                }
                if seq[k].1 != 2 {
                    return None;
                }
            }
            out.inside.push(TaggedRing { points: inside_pts, tags: inside_tags });
        }
    }
    if near_touch(&touched, &out.far, &far_boxes, &out.cuts) {
        return None;
    }
    match winding_around {
        0 => {}
        1 | -1 => {
            let mut corners: Vec<Point2> = [(w.x0, w.y0), (w.x1, w.y0), (w.x1, w.y1), (w.x0, w.y1)]
                .into_iter()
                .map(point)
                .collect();
            if winding_around < 0 {
                corners.reverse();
            }
            out.inside.push(TaggedRing { tags: vec![Tag::Cut; 4], points: corners });
        }
        _ => return None,
    }
    Some(out)
}

/// Distance in grid units below which rounding a crossing point onto the border may
/// move an edge across something it nearly touches (a crossing point moves by at most
/// half a unit, so each of two bent edges moves by at most that).
const NEAR_UNITS: f64 = 2.0;

fn segment_distance_units(a: Gp, b: Gp, p: Gp, q: Gp) -> f64 {
    #[expect(clippy::cast_precision_loss, reason = "grid units stay within ±2^31")]
    let f = |g: Gp| Point2::new(g.0 as f64, g.1 as f64);
    crate::geom::segment_distance(f(a), f(b), f(p), f(q))
}

/// `true` when some edge of the region comes within [`NEAR_UNITS`] of an edge cut at the
/// border (for a neighbour along the ring: its far end does). Rounding the crossing point
/// could then make the two cross, so the caller takes a wider window or the whole map.
/// `rings` are those of the polygons that reach the window; of the `far` ones (with their
/// grid boxes `far_boxes`) only those whose box meets the cut edges' box are looked at,
/// and of every ring only the edges whose box does.
fn near_touch(
    rings: &[Vec<Gp>],
    far: &[Polygon],
    far_boxes: &[(Gp, Gp)],
    cuts: &HashMap<Gp, Cut>,
) -> bool {
    let mut cut_edges: Vec<(Gp, Gp)> = cuts.values().map(|c| (c.a, c.b)).collect();
    cut_edges.sort_unstable();
    cut_edges.dedup();
    #[expect(clippy::cast_possible_truncation, reason = "a few grid units")]
    let m = NEAR_UNITS.ceil() as i64;
    let bb =
        |a: Gp, b: Gp| ((a.0.min(b.0) - m, a.1.min(b.1) - m), (a.0.max(b.0) + m, a.1.max(b.1) + m));
    let boxes: Vec<(Gp, Gp)> = cut_edges.iter().map(|&(a, b)| bb(a, b)).collect();
    let Some(all) = boxes.iter().copied().reduce(|x, y| {
        ((x.0.0.min(y.0.0), x.0.1.min(y.0.1)), (x.1.0.max(y.1.0), x.1.1.max(y.1.1)))
    }) else {
        return false;
    };
    let overlaps = |x: &(Gp, Gp), y: &(Gp, Gp)| {
        x.0.0 <= y.1.0 && y.0.0 <= x.1.0 && x.0.1 <= y.1.1 && y.0.1 <= x.1.1
    };
    let far_rings: Vec<Vec<Gp>> = far
        .iter()
        .zip(far_boxes)
        .filter(|(_, b)| overlaps(b, &all))
        .flat_map(|(p, _)| p.rings())
        .map(|r| r.vertices().iter().map(|&v| grid(v)).collect())
        .collect();
    for pts in rings.iter().chain(&far_rings) {
        let n = pts.len();
        for i in 0..n {
            let (p, q) = (pts[i], pts[(i + 1) % n]);
            let e = ((p.0.min(q.0), p.1.min(q.1)), (p.0.max(q.0), p.1.max(q.1)));
            if !overlaps(&e, &all) {
                continue;
            }
            for (k, &(a, b)) in cut_edges.iter().enumerate() {
                if (a, b) == (p, q) || !overlaps(&e, &boxes[k]) {
                    continue;
                }
                let d = if p == b || q == a || p == a || q == b {
                    // Neighbours share an end: their far ends must keep their distance.
                    let far_e = if p == a || p == b { q } else { p };
                    let far_c = if a == p || a == q { b } else { a };
                    segment_distance_units(far_e, far_e, a, b)
                        .min(segment_distance_units(far_c, far_c, p, q))
                } else {
                    segment_distance_units(a, b, p, q)
                };
                if d < NEAR_UNITS {
                    return true;
                }
            }
        }
    }
    false
}

/// The whole region again: `result` (an operation on [`Split::inside`] whose shapes all
/// lie strictly inside the window) stitched to the outside chains. `None` if a piece does
/// not link.
pub(crate) fn stitch(split: Split, result: &[TaggedPolygon]) -> Option<SafeRegion> {
    let w = split.window;
    let mut closed: Vec<(Vec<Gp>, Vec<EdgeLabel>)> = Vec::new();
    // Inside chains by their first point.
    let mut inner: HashMap<Gp, (Vec<Gp>, Vec<EdgeLabel>)> = HashMap::new();
    // Edges of the result off the border: what a restored edge must keep clear of.
    let mut inside_edges: Vec<(Gp, Gp)> = Vec::new();
    for ring in result.iter().flatten() {
        let pts: Vec<Gp> = ring.points.iter().map(|&p| grid(p)).collect();
        let labels: Vec<EdgeLabel> = ring.tags.iter().map(|t| t.label()).collect();
        let n = pts.len();
        for i in 0..n {
            let (p, q) = (pts[i], pts[(i + 1) % n]);
            if !w.same_side(p, q) {
                inside_edges.push((p, q));
            }
        }
        let Some(first) = pts.iter().position(|&p| w.on_border(p)) else {
            closed.push((pts, labels));
            continue;
        };
        let mut i = first;
        let mut walked = 0;
        while walked < n {
            let start = i;
            let mut chain = (vec![pts[i]], Vec::new());
            loop {
                let j = (i + 1) % n;
                chain.1.push(labels[i]);
                chain.0.push(pts[j]);
                i = j;
                walked += 1;
                if w.on_border(pts[i]) || walked >= n {
                    break;
                }
            }
            let along_border = chain.0.len() == 2 && w.same_side(chain.0[0], chain.0[1]);
            if !along_border && inner.insert(pts[start], chain).is_some() {
                return None;
            }
        }
    }
    // Outside chains by their first point.
    let starts: HashMap<Gp, usize> =
        split.chains.iter().enumerate().map(|(k, c)| (c.points[0], k)).collect();
    let mut used = vec![false; split.chains.len()];
    let mut inner_used = 0;
    for first in 0..split.chains.len() {
        if used[first] {
            continue;
        }
        let (mut pts, mut labels): (Vec<Gp>, Vec<EdgeLabel>) = (Vec::new(), Vec::new());
        let mut k = first;
        loop {
            used[k] = true;
            let c = &split.chains[k];
            pts.extend_from_slice(&c.points[..c.points.len() - 1]);
            labels.extend_from_slice(&c.labels);
            let entry = *c.points.last()?;
            let (ip, il) = inner.get(&entry)?;
            inner_used += 1;
            pts.extend_from_slice(&ip[..ip.len() - 1]);
            labels.extend_from_slice(il);
            let exit = *ip.last()?;
            k = *starts.get(&exit)?;
            if k == first {
                break;
            }
            if used[k] {
                return None;
            }
        }
        let (pts, labels) = restore_cut_edges(pts, labels, &split.cuts, &inside_edges);
        closed.push((pts, labels));
    }
    if inner_used != inner.len() {
        return None;
    }
    // Rings → polygons: outer rings counter-clockwise, each hole in the smallest outer
    // ring around it.
    let mut outers: Vec<Ring> = Vec::new();
    let mut holes: Vec<Ring> = Vec::new();
    for (pts, labels) in closed {
        let ring = Ring::new(pts.into_iter().map(point).collect(), labels).ok()?;
        if ring.signed_area() > 0.0 { outers.push(ring) } else { holes.push(ring) }
    }
    for ring in split.outside {
        if ring.signed_area() > 0.0 { outers.push(ring) } else { holes.push(ring) }
    }
    let mut polygons: Vec<Polygon> =
        outers.into_iter().map(|outer| Polygon { outer, holes: Vec::new() }).collect();
    for hole in holes {
        let home = if polygons.len() == 1 {
            0
        } else {
            // Just outside the hole and just inside it: a polygon in a neighbouring hole
            // may hold the first (where the free strip between is thinner than the
            // probe's offset), never the second.
            let (out, inside) = (probe(&hole, false), probe(&hole, true));
            let holds = |k: usize| {
                let ring = polygons[k].outer.vertices();
                point_in_ring(out, ring) && point_in_ring(inside, ring)
            };
            (0..polygons.len()).filter(|&k| holds(k)).min_by(|&a, &b| {
                signed_area(polygons[a].outer.vertices())
                    .total_cmp(&signed_area(polygons[b].outer.vertices()))
            })?
        };
        polygons.get_mut(home)?.holes.push(hole);
    }
    let mut all = split.far;
    all.extend(polygons);
    Some(SafeRegion::from_polygons_unchecked(all))
}

/// Takes out crossing points whose edge came through (the vertices before and after the
/// run of crossing points of one edge lie on that edge, one label throughout, and
/// nothing the operation made comes near), so windows leave no vertices behind.
fn restore_cut_edges(
    pts: Vec<Gp>,
    labels: Vec<EdgeLabel>,
    cuts: &HashMap<Gp, Cut>,
    inside_edges: &[(Gp, Gp)],
) -> (Vec<Gp>, Vec<EdgeLabel>) {
    let n = pts.len();
    let Some(anchor) = (0..n).find(|&i| !cuts.contains_key(&pts[i])) else {
        return (pts, labels);
    };
    let mut keep = vec![true; n];
    let mut i = 1;
    while i < n {
        let at = (anchor + i) % n;
        let Some(cut) = cuts.get(&pts[at]) else {
            i += 1;
            continue;
        };
        // A run of crossing points of the same edge.
        let mut j = i;
        while j < n
            && cuts.get(&pts[(anchor + j) % n]).is_some_and(|c| c.a == cut.a && c.b == cut.b)
        {
            j += 1;
        }
        let before = (anchor + i + n - 1) % n;
        let after = (anchor + j) % n;
        let same_label = (i - 1..j).all(|k| labels[(anchor + k) % n] == cut.label);
        // The restored edge lies within half a unit of the pieces it replaces: nothing
        // the operation put inside the window may come that close to them.
        let clear = || {
            let run: Vec<Gp> = std::iter::once(pts[before])
                .chain((i..j).map(|k| pts[(anchor + k) % n]))
                .chain(std::iter::once(pts[after]))
                .collect();
            run.windows(2).all(|piece| {
                inside_edges.iter().all(|&(p, q)| {
                    if (p, q) == (piece[0], piece[1]) {
                        return true;
                    }
                    let shared = [p, q].iter().any(|x| run.contains(x));
                    let d = if shared {
                        // A neighbour: its far end must keep its distance.
                        [p, q]
                            .iter()
                            .filter(|x| !run.contains(x))
                            .map(|&x| segment_distance_units(x, x, piece[0], piece[1]))
                            .fold(f64::INFINITY, f64::min)
                    } else {
                        segment_distance_units(p, q, piece[0], piece[1])
                    };
                    d >= NEAR_UNITS
                })
            })
        };
        // The neighbours lie on the cut edge (its ends, or a point the operation put on
        // it), so the straight edge between them is that edge again.
        let on_edge = |p: Gp| segment_distance_units(p, p, cut.a, cut.b) <= 1.0;
        if on_edge(pts[before]) && on_edge(pts[after]) && same_label && n - (j - i) >= 3 && clear()
        {
            for k in i..j {
                keep[(anchor + k) % n] = false;
            }
        }
        i = j;
    }
    let (pts, labels) =
        pts.into_iter().zip(labels).zip(keep).filter(|(_, k)| *k).map(|(pl, _)| pl).unzip();
    (pts, labels)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::overlay::{Boolean, OverlayRule, ShapeType, into_region};

    fn ring(pts: &[(f64, f64)], label: EdgeLabel) -> Ring {
        Ring::uniform(pts.iter().map(|&(x, y)| Point2::new(x, y)).collect(), label)
            .unwrap_or_else(|e| panic!("{e}"))
    }

    /// A 10 × 10 m room (walls), an island 4..5 × 4..5, an opening on the east side
    /// (free edges), and a second room to the far east.
    fn rooms() -> SafeRegion {
        let wall = EdgeLabel::solid(0.005);
        let outer = Ring::new(
            [(0.0, 0.0), (10.0, 0.0), (10.0, 4.0), (10.0, 6.0), (10.0, 10.0), (0.0, 10.0)]
                .iter()
                .map(|&(x, y)| Point2::new(x, y))
                .collect(),
            vec![wall, wall, EdgeLabel::Free, wall, wall, wall],
        )
        .unwrap_or_else(|e| panic!("{e}"));
        let island = ring(&[(4.0, 4.0), (4.0, 5.0), (5.0, 5.0), (5.0, 4.0)], wall);
        let far = ring(&[(20.0, 0.0), (25.0, 0.0), (25.0, 5.0), (20.0, 5.0)], wall);
        SafeRegion::new(vec![
            Polygon { outer, holes: vec![island] },
            Polygon { outer: far, holes: vec![] },
        ])
        .unwrap_or_else(|e| panic!("{e}"))
    }

    fn holes(r: &SafeRegion) -> usize {
        r.polygons().iter().map(|p| p.holes.len()).sum()
    }

    /// `op` with `shapes` through a window `lo..hi`, and over the whole region.
    fn both(
        region: &SafeRegion,
        lo: (f64, f64),
        hi: (f64, f64),
        shapes: &[Vec<Point2>],
        rule: OverlayRule,
    ) -> (Option<SafeRegion>, SafeRegion) {
        let add = |b: &mut Boolean| {
            for s in shapes {
                b.add_ring(s, |_| Tag::Cut, ShapeType::Clip);
            }
        };
        let windowed = Window::around(Point2::new(lo.0, lo.1), Point2::new(hi.0, hi.1), region)
            .and_then(|w| split(region, &w))
            .and_then(|s| {
                let mut b = Boolean::new(64);
                for r in &s.inside {
                    b.add_ring(&r.points, |i| r.tags[i], ShapeType::Subject);
                }
                add(&mut b);
                let out = b.run(rule);
                stitch(s, &out)
            });
        let mut b = Boolean::new(64);
        b.add_region(region, ShapeType::Subject);
        add(&mut b);
        (windowed, into_region(b.run(rule)))
    }

    fn square(x: f64, y: f64, d: f64) -> Vec<Point2> {
        [(x, y), (x + d, y), (x + d, y + d), (x, y + d)]
            .iter()
            .map(|&(x, y)| Point2::new(x, y))
            .collect()
    }

    #[test]
    fn split_and_stitch_give_the_region_back_for_every_kind_of_window() {
        let region = rooms();
        // Across a wall, inside free space only, around the island, across the island,
        // across the opening, around everything.
        for (lo, hi) in [
            ((-1.0, 2.0), (3.0, 3.0)),
            ((1.0, 1.0), (2.0, 2.0)),
            ((3.0, 3.0), (6.0, 6.0)),
            ((4.5, 3.0), (6.0, 4.5)),
            ((9.0, 3.0), (11.0, 7.0)),
            ((-5.0, -5.0), (30.0, 15.0)),
        ] {
            let (windowed, whole) = both(&region, lo, hi, &[], OverlayRule::Subject);
            let windowed = windowed.unwrap_or_else(|| panic!("window {lo:?}..{hi:?} fell back"));
            assert!(windowed.validate().is_ok(), "{lo:?}: {:?}", windowed.validate());
            assert!((windowed.area() - whole.area()).abs() < 1e-9, "{lo:?}");
            assert!((windowed.area() - region.area()).abs() < 1e-9, "{lo:?}");
            assert_eq!(holes(&windowed), holes(&region), "{lo:?}");
            // Crossing points of edges that came through unchanged are taken out again.
            assert_eq!(windowed.vertex_count(), region.vertex_count(), "{lo:?}");
            assert!((windowed.solid_edge_length() - region.solid_edge_length()).abs() < 1e-9);
        }
    }

    #[test]
    fn an_operation_inside_the_window_matches_the_whole_map_boolean() {
        let region = rooms();
        let cases: [(&[Vec<Point2>], OverlayRule); 4] = [
            // A bay added through the west wall, a cut next to the island, a new island,
            // and a piece joining the island to free space.
            (&[square(-0.5, 2.0, 1.0)], OverlayRule::Union),
            (&[square(4.8, 3.5, 0.5)], OverlayRule::Difference),
            (&[square(7.0, 7.0, 0.3)], OverlayRule::Difference),
            (&[square(4.2, 4.2, 0.5)], OverlayRule::Union),
        ];
        for (shapes, rule) in cases {
            let b = Bbox2::of(shapes);
            let (windowed, whole) = both(&region, b.0, b.1, shapes, rule);
            let windowed = windowed.unwrap_or_else(|| panic!("{rule:?} fell back"));
            assert!(windowed.validate().is_ok(), "{rule:?}: {:?}", windowed.validate());
            assert!((windowed.area() - whole.area()).abs() < 1e-8, "{rule:?}");
            assert_eq!(holes(&windowed), holes(&whole), "{rule:?}");
            assert!((windowed.free_edge_length() - whole.free_edge_length()).abs() < 1e-6);
        }
    }

    struct Bbox2;
    impl Bbox2 {
        fn of(shapes: &[Vec<Point2>]) -> ((f64, f64), (f64, f64)) {
            let pts = shapes.iter().flatten();
            let (mut lo, mut hi) = ((f64::MAX, f64::MAX), (f64::MIN, f64::MIN));
            for p in pts {
                lo = (lo.0.min(p.x), lo.1.min(p.y));
                hi = (hi.0.max(p.x), hi.1.max(p.y));
            }
            ((lo.0 - 0.01, lo.1 - 0.01), (hi.0 + 0.01, hi.1 + 0.01))
        }
    }

    #[test]
    fn a_hole_goes_to_its_own_polygon_not_to_one_in_the_next_hole() {
        // A 30 × 10 m room with two long holes 1 cm apart; a free polygon lies inside the
        // lower one. Just outside the upper hole (the probe's offset, 2 cm) is inside that
        // polygon, and it is smaller than the room: it must not take the upper hole.
        let wall = EdgeLabel::solid(0.005);
        let room = ring(&[(0.0, 0.0), (30.0, 0.0), (30.0, 10.0), (0.0, 10.0)], wall);
        let upper = ring(&[(1.0, 1.0), (1.0, 2.0), (20.0, 2.0), (21.0, 1.0)], wall);
        let lower = ring(&[(1.0, 0.2), (1.0, 0.99), (21.0, 0.99), (21.0, 0.2)], wall);
        let inner = ring(&[(1.1, 0.3), (20.9, 0.3), (20.9, 0.985), (1.1, 0.985)], wall);
        let region = SafeRegion::new(vec![
            Polygon { outer: room, holes: vec![upper, lower] },
            Polygon { outer: inner, holes: vec![] },
        ])
        .unwrap_or_else(|e| panic!("{e}"));
        // A cut inside the inner polygon: nothing crosses the window, both outer rings
        // wind around it, every hole is reassigned.
        let (windowed, whole) = both(
            &region,
            (19.0, 0.5),
            (19.5, 0.8),
            &[square(19.2, 0.6, 0.1)],
            OverlayRule::Difference,
        );
        let windowed = windowed.unwrap_or_else(|| panic!("fell back"));
        assert!(windowed.validate().is_ok(), "{:?}", windowed.validate());
        assert!(!windowed.contains(Point2::new(11.0, 1.5)), "the upper hole became free");
        assert!((windowed.area() - whole.area()).abs() < 1e-9);
        assert_eq!(holes(&windowed), holes(&whole));
    }

    #[test]
    fn a_needle_spike_across_the_border_is_refused_not_guessed() {
        // A free spike 1 µm wide at its base pokes out of the room through x = 2.
        let wall = EdgeLabel::solid(0.005);
        let pts = [(0.0, 0.0), (1.0, 0.0), (3.0, 0.5), (1.0, 0.000_001), (1.0, 1.0), (0.0, 1.0)];
        let labels = vec![wall, EdgeLabel::Free, EdgeLabel::Free, wall, wall, wall];
        let outer = Ring::new(pts.iter().map(|&(x, y)| Point2::new(x, y)).collect(), labels)
            .unwrap_or_else(|e| panic!("{e}"));
        let region = SafeRegion::from_polygons_unchecked(vec![Polygon { outer, holes: vec![] }]);
        let w = Window::around(Point2::new(-1.0, -1.0), Point2::new(2.0, 2.0), &region);
        let w = w.unwrap_or_else(|| panic!("window"));
        assert!(split(&region, &w).is_none(), "two crossings within half a grid unit");
    }

    #[test]
    fn the_window_moves_off_vertices_on_its_border() {
        let region = rooms();
        // Widened by one unit, the box's west and north lines fall on x = 4 and y = 5,
        // where the island has vertices: they move one more unit out.
        let w = Window::around(Point2::new(4.0001, 3.0), Point2::new(6.0, 4.9999), &region)
            .unwrap_or_else(|| panic!("window"));
        assert_eq!((w.x0, w.y1), (39_999, 50_001), "{w:?}");
        assert!(split(&region, &w).is_some());
    }
}
