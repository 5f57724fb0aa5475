//! ROS `map_server` maps (PGM image + YAML), the format most robotics maps are shared in.
//!
//! YAML keys read: `image` (path relative to the YAML file), `resolution` (m/pixel),
//! `origin` ([x, y, yaw] of the lower-left pixel; yaw must be 0), `negate`,
//! `occupied_thresh`, `free_thresh` (defaults 0.65 / 0.196 as in map_server). A pixel's
//! occupancy is `(255 − v) / 255` (`v / 255` when negated); below `free_thresh` it is free,
//! everything else (occupied or unknown) is obstacle. Image row 0 is the top (north) of
//! the map. Free pixels are merged row by row into runs, unioned into polygons, and the
//! largest free component becomes the world: its outline the outer wall, its holes islands.

use crate::raster;
use crate::worlds::WorldSpec;
use shared_map::World;
use std::path::{Path, PathBuf};

/// Why a map could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum RosMapError {
    /// File could not be read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// YAML key missing or malformed.
    #[error("map YAML: {0}")]
    Yaml(String),
    /// PGM malformed.
    #[error("PGM image: {0}")]
    Pgm(String),
    /// No free pixels, or the free space is not a valid world.
    #[error("map has no usable free space: {0}")]
    NoFreeSpace(String),
    /// Larger than an indoor area, or beyond the wire's coordinates.
    #[error("{0}")]
    Extent(String),
}

/// The YAML of a map_server map.
#[derive(Debug, Clone, PartialEq)]
pub struct MapYaml {
    /// Image path (relative to the YAML's folder when not absolute).
    pub image: String,
    /// Metres per pixel.
    pub resolution: f64,
    /// Lower-left pixel position, metres.
    pub origin: (f64, f64),
    /// Invert the image.
    pub negate: bool,
    /// Occupied above this occupancy (unused: not free is obstacle here).
    pub occupied_thresh: f64,
    /// Free below this occupancy.
    pub free_thresh: f64,
}

/// Parses the flat `key: value` YAML of map_server (comments allowed).
pub fn parse_yaml(text: &str) -> Result<MapYaml, RosMapError> {
    let mut get = std::collections::HashMap::new();
    for line in text.lines() {
        let line = line.split('#').next().unwrap_or("").trim();
        if let Some((k, v)) = line.split_once(':') {
            let key = k.trim().to_string();
            let value = v.trim().trim_matches(['"', '\'']).to_string();
            if get.insert(key.clone(), value).is_some() {
                return Err(RosMapError::Yaml(format!("key {key} appears twice")));
            }
        }
    }
    // map_server's `mode`: trinary (the default) and scale read free space the same way
    // (occupancy below free_thresh); raw stores occupancy values, which this loader does
    // not read.
    match get.get("mode").map(String::as_str) {
        None | Some("trinary" | "scale") => {}
        Some(other) => {
            return Err(RosMapError::Yaml(format!(
                "mode {other:?} is not supported (trinary or scale)"
            )));
        }
    }
    let num = |k: &str, default: Option<f64>| -> Result<f64, RosMapError> {
        match get.get(k) {
            Some(v) => {
                v.parse().map_err(|_| RosMapError::Yaml(format!("{k}: {v:?} is not a number")))
            }
            None => default.ok_or_else(|| RosMapError::Yaml(format!("missing key {k}"))),
        }
    };
    let image =
        get.get("image").cloned().ok_or_else(|| RosMapError::Yaml("missing key image".into()))?;
    let resolution = num("resolution", None)?;
    // Below a millimetre per pixel, or above a metre, it is not an indoor map (or the
    // unit is wrong).
    if !(resolution.is_finite() && (0.001..=1.0).contains(&resolution)) {
        return Err(RosMapError::Yaml(format!(
            "resolution {resolution} m/px is outside 0.001–1 m/px"
        )));
    }
    let origin = get.get("origin").ok_or_else(|| RosMapError::Yaml("missing key origin".into()))?;
    let parts: Vec<f64> = origin
        .trim_matches(['[', ']'])
        .split(',')
        .map(|v| v.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| RosMapError::Yaml(format!("origin {origin:?} is not [x, y, yaw]")))?;
    let [x, y, yaw] = parts.as_slice() else {
        return Err(RosMapError::Yaml(format!("origin {origin:?} is not [x, y, yaw]")));
    };
    if !parts.iter().all(|v| v.is_finite() && v.abs() < 1e4) {
        return Err(RosMapError::Yaml(format!(
            "origin {origin:?}: each value must be a finite number within ±10 km"
        )));
    }
    if yaw.abs() > 1e-9 {
        return Err(RosMapError::Yaml("rotated maps (origin yaw ≠ 0) are not supported".into()));
    }
    let (occupied_thresh, free_thresh) =
        (num("occupied_thresh", Some(0.65))?, num("free_thresh", Some(0.196))?);
    if !(0.0..=1.0).contains(&free_thresh)
        || !(0.0..=1.0).contains(&occupied_thresh)
        || free_thresh > occupied_thresh
    {
        return Err(RosMapError::Yaml(format!(
            "thresholds free_thresh {free_thresh} and occupied_thresh {occupied_thresh}: each in \
             [0, 1], free_thresh not above occupied_thresh"
        )));
    }
    let negate = num("negate", Some(0.0))?;
    if !(negate.abs() < 1e-9 || (negate - 1.0).abs() < 1e-9) {
        return Err(RosMapError::Yaml(format!("negate {negate}: 0 or 1")));
    }
    Ok(MapYaml {
        image,
        resolution,
        origin: (*x, *y),
        negate: negate.abs() >= 1e-9,
        occupied_thresh,
        free_thresh,
    })
}

/// A decoded grey image: width, height, maxval, row-major values (row 0 on top).
#[derive(Debug, Clone, PartialEq)]
pub struct Pgm {
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// Largest value.
    pub maxval: u32,
    /// Values, row 0 first.
    pub pixels: Vec<u32>,
}

/// Decodes a binary (P5) or ASCII (P2) PGM.
pub fn parse_pgm(bytes: &[u8]) -> Result<Pgm, RosMapError> {
    let mut pos = 0;
    let mut token = || -> Option<String> {
        loop {
            while pos < bytes.len() && bytes[pos].is_ascii_whitespace() {
                pos += 1;
            }
            if pos < bytes.len() && bytes[pos] == b'#' {
                while pos < bytes.len() && bytes[pos] != b'\n' {
                    pos += 1;
                }
                continue;
            }
            break;
        }
        let start = pos;
        while pos < bytes.len() && !bytes[pos].is_ascii_whitespace() {
            pos += 1;
        }
        (pos > start).then(|| String::from_utf8_lossy(&bytes[start..pos]).into_owned())
    };
    let magic = token().ok_or_else(|| RosMapError::Pgm("empty file".into()))?;
    let mut header = || -> Result<u32, RosMapError> {
        let t = token().ok_or_else(|| RosMapError::Pgm("truncated header".into()))?;
        t.parse().map_err(|_| RosMapError::Pgm(format!("{t:?} is not a number")))
    };
    let (width, height, maxval) = (header()? as usize, header()? as usize, header()?);
    if width == 0 || height == 0 || width * height > 50_000_000 || maxval == 0 || maxval > 65_535 {
        return Err(RosMapError::Pgm(format!(
            "unsupported size {width}×{height} or maxval {maxval}"
        )));
    }
    let n = width * height;
    let pixels = match magic.as_str() {
        "P5" => {
            let data = &bytes[(pos + 1).min(bytes.len())..];
            let wide = maxval > 255;
            let need = if wide { 2 * n } else { n };
            if data.len() < need {
                return Err(RosMapError::Pgm(format!(
                    "{} bytes of pixel data, {need} needed",
                    data.len()
                )));
            }
            if wide {
                data.chunks(2)
                    .take(n)
                    .map(|c| u32::from(u16::from_be_bytes([c[0], c[1]])))
                    .collect()
            } else {
                data[..n].iter().map(|&b| u32::from(b)).collect()
            }
        }
        "P2" => {
            let mut px = Vec::with_capacity(n);
            for _ in 0..n {
                px.push(header()?);
            }
            px
        }
        other => {
            return Err(RosMapError::Pgm(format!(
                "unsupported format {other:?} (P5 or P2 expected)"
            )));
        }
    };
    Ok(Pgm { width, height, maxval, pixels })
}

/// The world of an occupancy image: the largest free component.
pub fn world_from_grid(pgm: &Pgm, yaml: &MapYaml) -> Result<World, RosMapError> {
    world_and_dropped(pgm, yaml).map(|(w, _)| w)
}

/// [`world_from_grid`], and the areas of the free components left out (m², largest
/// first): a map of two rooms without a door between them explores one.
pub fn world_and_dropped(pgm: &Pgm, yaml: &MapYaml) -> Result<(World, Vec<f64>), RosMapError> {
    raster::world_from_free_cells(
        pgm.width,
        pgm.height,
        yaml.resolution,
        yaml.origin,
        |row, col| {
            let v = f64::from(pgm.pixels[row * pgm.width + col]) / f64::from(pgm.maxval);
            let occupancy = if yaml.negate { v } else { 1.0 - v };
            occupancy < yaml.free_thresh
        },
    )
    .map_err(RosMapError::NoFreeSpace)
}

/// What loading a map found that a user should hear about.
#[derive(Debug, Clone, Default)]
pub struct LoadNotes {
    /// Image size, pixels.
    pub width_px: usize,
    /// See `width_px`.
    pub height_px: usize,
    /// Free components left out (not connected to the largest), m², largest first.
    pub dropped_m2: Vec<f64>,
}

impl LoadNotes {
    /// The warning about dropped regions, if any are big enough to matter (above 0.5 m²).
    pub fn dropped_warning(&self, world_m2: f64) -> Option<String> {
        let big: Vec<f64> = self.dropped_m2.iter().copied().filter(|&a| a >= 0.5).collect();
        if big.is_empty() {
            return None;
        }
        let total: f64 = big.iter().sum();
        let regions = if big.len() == 1 {
            format!("1 free region not connected to the largest one ({total:.1} m²)")
        } else {
            format!(
                "{} free regions not connected to the largest one ({total:.1} m² in all, largest {:.1} m²)",
                big.len(),
                big[0]
            )
        };
        Some(format!(
            "the map has {regions}: only the largest ({world_m2:.1} m²) is explored (robots \
             cannot reach the others; open a door in the image to include them)"
        ))
    }
}

/// Loads `file.yaml` and its image as a world (robots at the clearest points).
pub fn load(yaml_path: &Path) -> Result<WorldSpec, RosMapError> {
    load_with_notes(yaml_path, |_| {}).map(|(spec, _)| spec)
}

/// [`load`], telling `on_image` the image size before the (slow, for big images)
/// conversion, and returning what a user should hear about.
pub fn load_with_notes(
    yaml_path: &Path,
    on_image: impl FnOnce(&Pgm),
) -> Result<(WorldSpec, LoadNotes), RosMapError> {
    let read = |p: &Path| {
        std::fs::read(p).map_err(|source| RosMapError::Io { path: p.to_path_buf(), source })
    };
    let yaml = parse_yaml(&String::from_utf8_lossy(&read(yaml_path)?))?;
    let image = Path::new(&yaml.image);
    let image = if image.is_absolute() {
        image.to_path_buf()
    } else {
        yaml_path.parent().unwrap_or(Path::new(".")).join(image)
    };
    let pgm = parse_pgm(&read(&image)?)?;
    on_image(&pgm);
    let (world, dropped_m2) = world_and_dropped(&pgm, &yaml)?;
    crate::world_file::check_extent(&world).map_err(RosMapError::Extent)?;
    let starts = crate::world_file::clearest_points(&world, 4);
    let name = yaml_path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let notes = LoadNotes { width_px: pgm.width, height_px: pgm.height, dropped_m2 };
    let spec = WorldSpec {
        name,
        description: format!("ROS map {}", yaml_path.display()),
        world,
        starts,
        range_max_m: 2.0,
    };
    Ok((spec, notes))
}
