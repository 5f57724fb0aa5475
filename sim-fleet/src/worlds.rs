//! Built-in worlds (seed §4.6 and the real arena). Coordinates in metres, map frame.

use shared_map::{Point2, Pose2, World};

/// A world with its robot starts and sensor limit.
#[derive(Debug, Clone)]
pub struct WorldSpec {
    /// Name used on the command line.
    pub name: String,
    /// One line about it.
    pub description: String,
    /// Walls and islands.
    pub world: World,
    /// Start poses, one per robot (cycled when more robots are asked for).
    pub starts: Vec<Pose2>,
    /// Ranger maximum range, metres.
    pub range_max_m: f64,
}

fn rect(x0: f64, y0: f64, x1: f64, y1: f64) -> Vec<Point2> {
    vec![Point2::new(x0, y0), Point2::new(x1, y0), Point2::new(x1, y1), Point2::new(x0, y1)]
}

fn spec(
    name: &'static str,
    description: &'static str,
    outer: Vec<Point2>,
    islands: Vec<Vec<Point2>>,
    starts: &[(f64, f64)],
    range_max_m: f64,
) -> WorldSpec {
    let world =
        World::new(outer, islands).unwrap_or_else(|e| unreachable!("built-in world {name}: {e}"));
    let starts =
        starts.iter().enumerate().map(|(i, &(x, y))| Pose2::new(x, y, 0.5 * i as f64)).collect();
    WorldSpec {
        name: name.to_string(),
        description: description.to_string(),
        world,
        starts,
        range_max_m,
    }
}

/// Every built-in world.
pub fn builtin() -> Vec<WorldSpec> {
    let p = Point2::new;
    vec![
        spec(
            "seed-single-view",
            "seed world (a): a small room explorable from one view",
            rect(0.0, 0.0, 2.2, 1.6),
            vec![],
            &[(1.1, 0.8), (0.6, 0.5), (1.6, 1.1)],
            2.0,
        ),
        spec(
            "seed-multi-step",
            "seed world (b): an L-shaped room that needs motion to explore",
            vec![p(0.0, 0.0), p(5.0, 0.0), p(5.0, 1.4), p(1.6, 1.4), p(1.6, 4.0), p(0.0, 4.0)],
            vec![],
            &[(0.7, 0.7), (1.2, 0.6), (0.7, 1.4)],
            2.0,
        ),
        spec(
            "seed-islands",
            "seed world (d): a room with free-standing obstacles",
            rect(0.0, 0.0, 5.0, 4.0),
            vec![rect(1.4, 1.2, 1.9, 1.8), rect(3.1, 2.2, 3.8, 2.7), rect(2.2, 0.4, 2.6, 0.8)],
            &[(0.6, 0.6), (0.6, 1.2), (1.2, 0.6)],
            2.0,
        ),
        spec(
            "arena",
            "the real arena: 140 × 82 cm with one 23 × 33.5 cm obstacle, ranger trusted to 0.8 m",
            rect(0.0, 0.0, 1.40, 0.82),
            vec![rect(0.75, 0.30, 0.98, 0.635)],
            &[(0.25, 0.41), (1.18, 0.20), (1.18, 0.62)],
            0.8,
        ),
        spec(
            "two-rooms",
            "two 4 × 6 m rooms, a 0.9 m door in a 10 cm wall, an island",
            vec![
                p(0.0, 0.0),
                p(4.0, 0.0),
                p(4.0, 2.5),
                p(4.1, 2.5),
                p(4.1, 0.0),
                p(8.0, 0.0),
                p(8.0, 6.0),
                p(4.1, 6.0),
                p(4.1, 3.4),
                p(4.0, 3.4),
                p(4.0, 6.0),
                p(0.0, 6.0),
            ],
            vec![rect(5.8, 3.8, 6.5, 4.4)],
            &[(1.0, 1.0), (1.0, 1.6), (1.6, 1.0), (1.6, 1.6)],
            2.0,
        ),
    ]
}

/// The built-in world called `name`.
pub fn by_name(name: &str) -> Option<WorldSpec> {
    builtin().into_iter().find(|w| w.name == name)
}
