//! Built-in worlds (seed §4.6 and the real arena). Coordinates in metres, map frame.

use shared_map::geom::point_segment_distance;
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

/// A round pole of diameter `d_m` around (`x`, `y`), as a 12-gon.
fn pole(x: f64, y: f64, d_m: f64) -> Vec<Point2> {
    World::round_island(Point2::new(x, y), d_m, 12)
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
    with_starts(name, description, world, starts, range_max_m)
}

/// A spec from a world and start positions (headings fanned out so scans differ).
fn with_starts(
    name: &str,
    description: &str,
    world: World,
    starts: &[(f64, f64)],
    range_max_m: f64,
) -> WorldSpec {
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
        spec(
            "furnished",
            "6 × 4 m room: a table on four 3 cm legs, 3 and 8 cm poles, 2, 3 and 5 cm partitions",
            rect(0.0, 0.0, 6.0, 4.0),
            vec![
                // Table legs (1.2 × 0.7 m table).
                pole(1.0, 2.6, 0.03),
                pole(2.2, 2.6, 0.03),
                pole(1.0, 3.3, 0.03),
                pole(2.2, 3.3, 0.03),
                pole(3.4, 1.9, 0.03),
                pole(4.9, 3.0, 0.08),
                // Partitions: a 2 cm screen, a 3 cm board, a 5 cm panel.
                rect(1.0, 1.2, 2.2, 1.22),
                rect(4.4, 0.6, 4.43, 1.9),
                rect(3.0, 3.0, 3.9, 3.05),
            ],
            &[(0.5, 0.5), (5.5, 0.5), (0.5, 2.0), (5.5, 2.0)],
            2.0,
        ),
    ]
    .into_iter()
    .chain(larger_worlds())
    .collect()
}

/// A world drawn as wall rectangles `(x0, y0, x1, y1)` on a 5 cm raster inside a
/// `width × height` box (whose border is wall), converted like a ROS map: interior walls
/// become part of the outer boundary, free-standing blocks islands.
fn raster(width_m: f64, height_m: f64, walls: &[(f64, f64, f64, f64)]) -> World {
    let res = 0.05;
    #[expect(
        clippy::cast_possible_truncation,
        clippy::cast_sign_loss,
        reason = "cells of a built-in world a few tens of metres wide"
    )]
    let (w, h) = ((width_m / res).round() as usize + 2, (height_m / res).round() as usize + 2);
    let blocked = |row: usize, col: usize| {
        // Cell centre in map metres (one border cell of wall all round).
        let x = (col as f64 - 0.5) * res;
        let y = ((h - 1 - row) as f64 - 0.5) * res;
        let border = row == 0 || col == 0 || row == h - 1 || col == w - 1;
        border || walls.iter().any(|&(x0, y0, x1, y1)| x > x0 && x < x1 && y > y0 && y < y1)
    };
    crate::raster::world_from_free_cells(w, h, res, (-res, -res), |row, col| !blocked(row, col))
        .map(|(world, _)| world)
        .unwrap_or_else(|e| unreachable!("built-in raster world: {e}"))
}

fn raster_spec(
    name: &'static str,
    description: &'static str,
    world: World,
    starts: &[(f64, f64)],
) -> WorldSpec {
    with_starts(name, description, world, starts, 2.0)
}

fn larger_worlds() -> Vec<WorldSpec> {
    // seed (c): a snake of walls close together with 0.55 m passages.
    let complex = raster(
        5.0,
        4.0,
        &[(1.6, 0.0, 1.7, 3.45), (3.3, 0.55, 3.4, 4.0), (0.6, 1.8, 1.0, 2.2), (4.2, 1.0, 4.6, 1.3)],
    );
    // office: 16 × 10 m, a corridor (y 4.5–5.5) between four rooms on each side, 0.9 m doors.
    let mut office = Vec::new();
    for (y0, y1) in [(0.0, 4.5), (5.5, 10.0)] {
        for k in 1..4 {
            let x = f64::from(k) * 4.0;
            office.push((x - 0.05, y0, x + 0.05, y1));
        }
    }
    for (y0, y1) in [(4.4, 4.5), (5.5, 5.6)] {
        for k in 0..4 {
            let x = f64::from(k) * 4.0;
            office.push((x, y0, x + 1.5, y1));
            office.push((x + 2.4, y0, x + 4.0, y1));
        }
    }
    office.extend([(1.5, 1.5, 2.3, 2.1), (9.2, 7.2, 10.0, 7.8), (13.5, 1.6, 14.1, 2.4)]);
    // warehouse: 26 × 16 m with rows of shelves.
    let mut warehouse = Vec::new();
    for row in 0..4 {
        let y = 2.5 + f64::from(row) * 3.2;
        for col in 0..5 {
            let x = 2.5 + f64::from(col) * 4.6;
            warehouse.push((x, y, x + 3.0, y + 0.8));
        }
    }
    // maze: 8 × 8 m of 1.6 m cells.
    let maze = raster(
        8.0,
        8.0,
        &[
            (1.55, 0.0, 1.65, 4.8),
            (3.15, 1.6, 3.25, 8.0),
            (4.75, 0.0, 4.85, 3.2),
            (4.75, 4.8, 4.85, 8.0),
            (6.35, 1.6, 6.45, 6.4),
            (3.25, 4.75, 4.75, 4.85),
            (0.0, 6.35, 1.6, 6.45),
            (4.85, 3.15, 6.35, 3.25),
        ],
    );
    vec![
        raster_spec(
            "seed-complex",
            "seed world (c): walls close together, 0.55 m passages",
            complex,
            &[(0.6, 0.6), (0.6, 1.2), (1.1, 0.6)],
        ),
        raster_spec(
            "office",
            "16 × 10 m: a corridor between eight rooms with 0.9 m doors, furniture",
            raster(16.0, 10.0, &office),
            &[(1.0, 5.0), (2.0, 5.0), (3.0, 5.0), (4.0, 5.0)],
        ),
        raster_spec(
            "warehouse",
            "26 × 16 m with twenty rows of shelves",
            raster(26.0, 16.0, &warehouse),
            &[(1.0, 1.0), (1.0, 2.0), (2.0, 1.0), (2.0, 2.0)],
        ),
        raster_spec(
            "maze",
            "8 × 8 m maze of 1.6 m cells",
            maze,
            &[(0.8, 0.8), (0.8, 2.0), (0.8, 3.2)],
        ),
        raster_spec(
            "corridor",
            "12 × 7 m: a 0.4 m corridor, one robot wide, between six rooms; robots start \
             queued at its west end and wait for one another, crossing only in doors and rooms",
            raster(12.0, 7.0, &corridor_walls()),
            &[(0.3, 3.5), (0.7, 3.5), (1.1, 3.5), (1.5, 3.5)],
        ),
        with_starts(
            "room-map",
            "20 × 20 m ROS-style map (0.1 m/px, 20 cm walls with doors, two diagonal walls, \
             six crosses), 3.5 m ranger",
            room_map(),
            &[(1.0, 1.0), (1.0, 2.0), (2.0, 1.0), (2.0, 2.0)],
            3.5,
        ),
    ]
}

/// `corridor`: a corridor (y 3.3–3.7) closed at both ends (x = 0 and x = 12), three 4 × 3 m
/// rooms on each side with 0.8 m doors, and 10 cm walls. The corridor is narrower than two
/// robots with their clearance and separation, so robots cross only in a door or a room.
fn corridor_walls() -> Vec<(f64, f64, f64, f64)> {
    let (south, north) = (3.3, 3.7);
    let mut walls = Vec::new();
    for k in 0..3 {
        let x = f64::from(k) * 4.0;
        // Room dividers (the outer wall is the west and east ones).
        if k > 0 {
            walls.push((x - 0.05, 0.0, x + 0.05, south));
            walls.push((x - 0.05, north, x + 0.05, 7.0));
        }
        // Corridor walls with a 0.8 m door into each room, 2.4–3.2 m along it.
        for (y0, y1) in [(south - 0.1, south), (north, north + 0.1)] {
            walls.push((x, y0, x + 2.4, y1));
            walls.push((x + 3.2, y0, x + 4.0, y1));
        }
    }
    // A desk in two of the rooms.
    walls.extend([(1.0, 1.0, 1.8, 1.5), (9.5, 5.2, 10.3, 5.8)]);
    walls
}

/// `room-map`: drawn pixel by pixel as a ROS map_server map would be (0.1 m pixels,
/// origin at the lower-left corner) and converted the way `--world-file map.yaml` converts
/// one: a west–east wall (to x = 13) with two doors, a wall north from its end with one
/// door, a half wall from the south wall, a diagonal wall in the south-east and one in the
/// north-west, six crosses (1.2 m arms, 20 cm thick). The diagonal walls come out as pixel
/// staircases, as in a real map.
fn room_map() -> World {
    let res = 0.1;
    let size = 200;
    let boxes: &[(f64, f64, f64, f64)] = &[
        // Outer wall, 20 cm.
        (0.0, 0.0, 20.0, 0.2),
        (0.0, 19.8, 20.0, 20.0),
        (0.0, 0.0, 0.2, 20.0),
        (19.8, 0.0, 20.0, 20.0),
        // West–east wall at y = 10 to x = 13, doors 2.5–3.5 and 8–9.
        (0.0, 9.9, 2.5, 10.1),
        (3.5, 9.9, 8.0, 10.1),
        (9.0, 9.9, 13.1, 10.1),
        // North wall at x = 13, door 14–15.
        (12.9, 10.1, 13.1, 14.0),
        (12.9, 15.0, 13.1, 20.0),
        // Half wall from the south wall.
        (6.9, 0.0, 7.1, 6.0),
    ];
    let diagonals = [(13.5, 1.5, 18.5, 6.5), (1.5, 18.0, 5.5, 13.0)];
    let crosses = [(4.0, 5.0), (10.5, 4.0), (10.5, 7.5), (16.0, 14.0), (9.0, 16.0), (17.0, 17.5)];
    let blocked = |x: f64, y: f64| {
        boxes.iter().any(|&(x0, y0, x1, y1)| x > x0 && x < x1 && y > y0 && y < y1)
            || diagonals.iter().any(|&(ax, ay, bx, by)| {
                point_segment_distance(Point2::new(x, y), Point2::new(ax, ay), Point2::new(bx, by))
                    <= 0.1
            })
            || crosses.iter().any(|&(cx, cy)| {
                (x - cx).abs().min((y - cy).abs()) < 0.1 && (x - cx).abs().max((y - cy).abs()) < 0.6
            })
    };
    crate::raster::world_from_free_cells(size, size, res, (0.0, 0.0), |row, col| {
        // Pixel centre, row 0 on top.
        let (x, y) = ((col as f64 + 0.5) * res, ((size - 1 - row) as f64 + 0.5) * res);
        !blocked(x, y)
    })
    .map(|(world, _)| world)
    .unwrap_or_else(|e| unreachable!("built-in room map: {e}"))
}

/// The built-in world called `name`.
pub fn by_name(name: &str) -> Option<WorldSpec> {
    builtin().into_iter().find(|w| w.name == name)
}
