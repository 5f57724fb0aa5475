//! The final map as GeoJSON in map metres, so any GIS tool (shapely, QGIS) can check it:
//! one `Polygon` feature per safe-region piece (outer ring, then holes; rings closed) with
//! `kind = "safe_region"`, and one `LineString` per run of equally labelled boundary edges
//! with `kind = "solid"` or `"free"`.

use serde_json::{Value, json};
use shared_map::{Point2, SafeRegion};

fn closed(points: &[Point2]) -> Vec<[f64; 2]> {
    let mut ring: Vec<[f64; 2]> = points.iter().map(|p| [p.x, p.y]).collect();
    if let Some(&first) = ring.first() {
        ring.push(first);
    }
    ring
}

/// GeoJSON `FeatureCollection` of `region`.
pub fn map_geojson(region: &SafeRegion) -> Value {
    let mut features = Vec::new();
    for poly in region.polygons() {
        let rings: Vec<Vec<[f64; 2]>> = poly.rings().map(|r| closed(r.vertices())).collect();
        features.push(json!({
            "type": "Feature",
            "properties": { "kind": "safe_region", "area_m2": poly.area() },
            "geometry": { "type": "Polygon", "coordinates": rings },
        }));
        for ring in poly.rings() {
            let (v, labels) = (ring.vertices(), ring.labels());
            let n = v.len();
            // Start a run where the label changes (or anywhere for a uniform ring).
            let start = (0..n)
                .find(|&i| labels[i].is_solid() != labels[(i + n - 1) % n].is_solid())
                .unwrap_or(0);
            let mut line = vec![[v[start].x, v[start].y]];
            for k in 0..n {
                let i = (start + k) % n;
                let j = (i + 1) % n;
                line.push([v[j].x, v[j].y]);
                let last = k + 1 == n || labels[j].is_solid() != labels[i].is_solid();
                if last {
                    let kind = if labels[i].is_solid() { "solid" } else { "free" };
                    features.push(json!({
                        "type": "Feature",
                        "properties": { "kind": kind },
                        "geometry": { "type": "LineString", "coordinates": std::mem::take(&mut line) },
                    }));
                    line.push([v[j].x, v[j].y]);
                }
            }
        }
    }
    json!({ "type": "FeatureCollection", "features": features })
}
