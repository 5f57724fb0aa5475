//! A raster of free and blocked cells as a world: the conversion ROS maps and the larger
//! built-in worlds share.
//!
//! Free cells are merged row by row into runs (rectangles one cell high), the runs are
//! unioned into polygons (i_overlay, non-zero rule), and the largest free component
//! becomes the world: its outline the outer wall, its holes islands. Row 0 is the top
//! (north) of the raster; cell `(row, col)` covers
//! `[x0 + col·res, x0 + (col+1)·res] × [y0 + (height−1−row)·res, … + res]`, `(x0, y0)` the
//! origin (the lower-left corner).

use i_overlay::core::fill_rule::FillRule;
use i_overlay::float::simplify::SimplifyShape;
use shared_map::geom::signed_area;
use shared_map::{Point2, World};

/// The world of the free cells of a `width × height` raster (`free(row, col)`), and the
/// areas of the free components left out (m², largest first). Errors say why there is no
/// world: no free cell, or a largest component that is not a valid world.
pub fn world_from_free_cells(
    width: usize,
    height: usize,
    resolution_m: f64,
    origin: (f64, f64),
    free: impl Fn(usize, usize) -> bool,
) -> Result<(World, Vec<f64>), String> {
    let res = resolution_m;
    let (ox, oy) = origin;
    let mut runs: Vec<Vec<[f64; 2]>> = Vec::new();
    for row in 0..height {
        let y0 = oy + (height - 1 - row) as f64 * res;
        let mut col = 0;
        while col < width {
            if !free(row, col) {
                col += 1;
                continue;
            }
            let start = col;
            while col < width && free(row, col) {
                col += 1;
            }
            let (x0, x1) = (ox + start as f64 * res, ox + col as f64 * res);
            runs.push(vec![[x0, y0], [x1, y0], [x1, y0 + res], [x0, y0 + res]]);
        }
    }
    if runs.is_empty() {
        return Err("no free pixels".into());
    }
    let shapes = runs.simplify_shape(FillRule::NonZero);
    let pts = |r: &Vec<[f64; 2]>| r.iter().map(|p| Point2::new(p[0], p[1])).collect::<Vec<_>>();
    let area = |shape: &Vec<Vec<[f64; 2]>>| {
        signed_area(&pts(&shape[0])).abs()
            - shape[1..].iter().map(|h| signed_area(&pts(h)).abs()).sum::<f64>()
    };
    let mut by_area: Vec<(f64, &Vec<Vec<[f64; 2]>>)> =
        shapes.iter().filter(|s| !s.is_empty()).map(|s| (area(s), s)).collect();
    by_area.sort_by(|a, b| b.0.total_cmp(&a.0));
    let Some(&(_, largest)) = by_area.first() else {
        return Err("no free component".into());
    };
    let world = World::new(pts(&largest[0]), largest[1..].iter().map(pts).collect())
        .map_err(|e| e.to_string())?;
    Ok((world, by_area[1..].iter().map(|(a, _)| *a).collect()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_largest_free_component_is_the_world_and_the_rest_is_reported() {
        // 0.1 m cells, origin (1, 2): rooms of 2, 1 and 3 cells, apart from each other.
        let rows = ["..#.", "####", "...#"];
        let free = |row: usize, col: usize| rows[row].as_bytes()[col] == b'.';
        let (world, dropped) = world_from_free_cells(4, 3, 0.1, (1.0, 2.0), free).unwrap();
        assert!((world.free_area() - 0.03).abs() < 1e-9, "{}", world.free_area());
        assert_eq!(dropped.len(), 2);
        assert!(
            (dropped[0] - 0.02).abs() < 1e-9 && (dropped[1] - 0.01).abs() < 1e-9,
            "{dropped:?}"
        );
        // The bottom row (row 2) is the largest room: y from 2.0 to 2.1, x from 1.0 to 1.3.
        assert!(world.outer.iter().all(|p| (p.y - 2.0).abs() < 1e-9 || (p.y - 2.1).abs() < 1e-9));
        assert!(world.outer.iter().any(|p| (p.x - 1.3).abs() < 1e-9));
        assert!(world_from_free_cells(2, 2, 0.1, (0.0, 0.0), |_, _| false).is_err());
    }
}
