//! Robot–wall contact: "is any wall closer than the robot's radius to this point", asked
//! once per robot per simulation tick.
//!
//! Testing every wall segment costs the world's whole wall count per tick; a map drawn on
//! pixels has thousands of segments, and this one test was most of a run's time. Here each
//! segment is filed, once, under the grid cells within `radius` of it
//! ([`shared_map::cells::cells_along`], whose cost follows the segment's length). A point
//! closer than `radius` to a segment lies in one of that segment's cells, so looking only
//! at the segments filed under the point's own cell gives the same answer as testing them
//! all, with the same distance test: the simulation is unchanged, only faster.

use shared_map::cells::cells_along;
use shared_map::geom::point_segment_distance;
use shared_map::{Point2, World};
use std::collections::HashMap;

/// Wall segments bucketed by the cells within a fixed radius of them.
#[derive(Debug, Clone)]
pub(crate) struct ContactGrid {
    radius_m: f64,
    cell_m: f64,
    segments: Vec<(Point2, Point2)>,
    cells: HashMap<(i64, i64), Vec<usize>>,
}

impl ContactGrid {
    /// Files every wall of `world` for contact tests at `radius_m`.
    pub(crate) fn new(world: &World, radius_m: f64) -> Self {
        // Cells about the robot's size: a segment lands in few of them, a cell holds few
        // segments.
        let cell_m = (2.0 * radius_m).max(0.05);
        let segments: Vec<(Point2, Point2)> = world.walls().map(|(a, b, _)| (a, b)).collect();
        let mut cells: HashMap<(i64, i64), Vec<usize>> = HashMap::new();
        for (i, &(a, b)) in segments.iter().enumerate() {
            for key in cells_along(a, b, radius_m, cell_m) {
                cells.entry(key).or_default().push(i);
            }
        }
        Self { radius_m, cell_m, segments, cells }
    }

    /// `true` when some wall is closer than the radius to `p`.
    pub(crate) fn touches(&self, p: Point2) -> bool {
        #[expect(
            clippy::cast_possible_truncation,
            reason = "a grid key of a position inside a world bounded to 1 km (checked at load)"
        )]
        let key = ((p.x / self.cell_m).floor() as i64, (p.y / self.cell_m).floor() as i64);
        self.cells.get(&key).is_some_and(|ids| {
            ids.iter().any(|&i| {
                let (a, b) = self.segments[i];
                point_segment_distance(p, a, b) < self.radius_m
            })
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::rngs::StdRng;
    use rand::{Rng, SeedableRng};

    #[test]
    fn the_grid_answers_as_testing_every_wall_does() {
        let square = |x0: f64, y0: f64, s: f64| {
            vec![
                Point2::new(x0, y0),
                Point2::new(x0 + s, y0),
                Point2::new(x0 + s, y0 + s),
                Point2::new(x0, y0 + s),
            ]
        };
        // A diagonal island too: segments that cross cells obliquely.
        let diamond = vec![
            Point2::new(3.0, 1.0),
            Point2::new(4.0, 2.0),
            Point2::new(3.0, 3.0),
            Point2::new(2.0, 2.0),
        ];
        let world = World::new(square(0.0, 0.0, 6.0), vec![square(1.0, 4.0, 0.03), diamond])
            .unwrap_or_else(|e| panic!("{e}"));
        let mut rng = StdRng::seed_from_u64(7);
        for radius in [0.02, 0.1, 0.17, 0.4] {
            let grid = ContactGrid::new(&world, radius);
            let (mut near, mut far) = (0, 0);
            for _ in 0..20_000 {
                let p = Point2::new(rng.random_range(-0.5..6.5), rng.random_range(-0.5..6.5));
                let all = world.walls().any(|(a, b, _)| point_segment_distance(p, a, b) < radius);
                assert_eq!(grid.touches(p), all, "{p:?} at radius {radius}");
                if all {
                    near += 1;
                } else {
                    far += 1;
                }
            }
            assert!(near > 100 && far > 100, "both answers sampled: {near} / {far}");
        }
    }
}
