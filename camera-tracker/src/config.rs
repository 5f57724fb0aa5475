//! The tracker's config file (every key documented in `config/default.toml`).

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// The whole file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct TrackerConfig {
    /// Dictionary and marker size.
    pub markers: MarkerConfig,
    /// Marker id → robot id (as strings in TOML).
    pub robots: BTreeMap<u16, u16>,
    /// Where the marker plane comes from.
    pub plane: PlaneConfig,
    /// Frame sources.
    pub camera: CameraConfig,
}

/// `[markers]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MarkerConfig {
    /// OpenCV dictionary name or custom dictionary file.
    pub dictionary: String,
    /// Printed side of the marker's black square, metres.
    pub length_m: f64,
    /// Largest relative error of the marker's side in the plane.
    pub max_side_error: f64,
    /// Largest reprojection error of a detection, pixels.
    pub max_reprojection_px: f64,
    /// Largest distance of a robot marker's own centre from the plane, metres.
    pub max_plane_offset_m: f64,
    /// Printed side of the `--origin-marker`'s black square, metres (0: `length_m`).
    pub origin_length_m: f64,
}

impl MarkerConfig {
    /// The origin marker's side, metres.
    pub fn origin_side_m(&self) -> f64 {
        if self.origin_length_m > 0.0 { self.origin_length_m } else { self.length_m }
    }
}

impl Default for MarkerConfig {
    fn default() -> Self {
        Self {
            dictionary: "DICT_4X4_50".to_owned(),
            length_m: 0.1,
            max_side_error: 0.15,
            max_reprojection_px: 4.0,
            max_plane_offset_m: 0.04,
            origin_length_m: 0.0,
        }
    }
}

/// How the marker plane is found.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PlaneMode {
    /// From the markers' 3-D poses.
    Fit,
    /// From `normal_camera` and `distance_m`.
    Fixed,
}

/// `[plane]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlaneConfig {
    /// Fit or fixed.
    pub mode: PlaneMode,
    /// Marker poses the fit uses.
    pub window: usize,
    /// Spread at which the fit by points takes over, metres.
    pub min_spread_m: f64,
    /// Fixed plane's normal, camera coordinates.
    pub normal_camera: [f64; 3],
    /// Fixed plane's distance from the camera, metres.
    pub distance_m: f64,
}

impl Default for PlaneConfig {
    fn default() -> Self {
        Self {
            mode: PlaneMode::Fit,
            window: 256,
            min_spread_m: 0.05,
            normal_camera: [0.0, 0.0, -1.0],
            distance_m: 1.5,
        }
    }
}

/// `[camera]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraConfig {
    /// First retry delay, seconds.
    pub retry_initial_s: f64,
    /// Longest retry delay, seconds.
    pub retry_max_s: f64,
    /// Failed openings in a row before giving up (0 = never).
    pub retry_attempts: u32,
    /// Frame rate assumed for image folders.
    pub images_fps: f64,
    /// The camera's grey-level encoding exponent (2.2: sRGB webcams; 1.0: linear).
    pub gamma: f64,
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            retry_initial_s: 0.5,
            retry_max_s: 8.0,
            retry_attempts: 0,
            images_fps: 30.0,
            gamma: 2.2,
        }
    }
}

/// Why a config is unusable.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// Not TOML, an unknown key or a wrong type.
    #[error("{0}")]
    Toml(#[from] toml::de::Error),
    /// A value out of its range.
    #[error("{0}")]
    Invalid(String),
}

impl TrackerConfig {
    /// Parses and checks a config file's text.
    pub fn from_toml(text: &str) -> Result<Self, ConfigError> {
        let cfg: Self = toml::from_str(text)?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Checks every value's range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |what: &str| Err(ConfigError::Invalid(what.to_owned()));
        let m = &self.markers;
        if !(m.length_m.is_finite() && m.length_m > 0.0 && m.length_m <= 2.0) {
            return bad("markers.length_m must be in (0, 2] metres");
        }
        if !(m.max_side_error.is_finite() && m.max_side_error > 0.0 && m.max_side_error < 1.0) {
            return bad("markers.max_side_error must be in (0, 1)");
        }
        if !(m.max_reprojection_px.is_finite() && m.max_reprojection_px > 0.0) {
            return bad("markers.max_reprojection_px must be positive");
        }
        if !(m.max_plane_offset_m.is_finite() && m.max_plane_offset_m > 0.0) {
            return bad("markers.max_plane_offset_m must be positive");
        }
        if !(m.origin_length_m.is_finite() && (0.0..=2.0).contains(&m.origin_length_m)) {
            return bad("markers.origin_length_m must be in [0, 2] metres (0: length_m)");
        }
        let p = &self.plane;
        if p.window < 3 || p.window > 4096 {
            return bad("plane.window must be in 3..=4096");
        }
        if !(p.min_spread_m.is_finite() && p.min_spread_m >= 0.0) {
            return bad("plane.min_spread_m must be zero or positive");
        }
        if p.mode == PlaneMode::Fixed {
            let n = p.normal_camera;
            let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
            if !(len.is_finite() && len > 1e-9) {
                return bad("plane.normal_camera must be a non-zero vector");
            }
            // The optical axis has to meet the plane in front of the camera.
            if n[2].abs() < 0.5 * len {
                return bad(
                    "plane.normal_camera must be within 60° of the optical axis (z): the camera \
                     looks at the plane it tracks",
                );
            }
            if !(p.distance_m.is_finite() && p.distance_m > 0.0) {
                return bad("plane.distance_m must be positive");
            }
        }
        let c = &self.camera;
        let retry_ok = c.retry_initial_s.is_finite()
            && c.retry_initial_s > 0.0
            && c.retry_max_s.is_finite()
            && c.retry_max_s >= c.retry_initial_s
            && c.retry_max_s <= 3600.0;
        if !retry_ok {
            return bad(
                "camera.retry_initial_s must be positive and at most camera.retry_max_s, which \
                 must be at most 3600 s",
            );
        }
        if !(c.images_fps.is_finite() && (0.01..=10_000.0).contains(&c.images_fps)) {
            return bad("camera.images_fps must be in 0.01..=10000");
        }
        if !(c.gamma.is_finite() && (0.5..=3.0).contains(&c.gamma)) {
            return bad("camera.gamma must be in [0.5, 3]");
        }
        Ok(())
    }

    /// The robot wearing `marker`, or `None` when the marker is not the fleet's.
    pub fn robot_of(&self, marker: u16) -> Option<u16> {
        if self.robots.is_empty() { Some(marker) } else { self.robots.get(&marker).copied() }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DEFAULT: &str = include_str!("../config/default.toml");

    #[test]
    fn the_documented_defaults_are_the_code_defaults() {
        let parsed = TrackerConfig::from_toml(DEFAULT).unwrap();
        assert_eq!(parsed, TrackerConfig::default());
        // Every key the code has is written in the file (a key added to the code but not
        // documented would parse to the same default and pass the line above).
        let documented: toml::Table = toml::from_str(DEFAULT).unwrap();
        let code: toml::Table =
            toml::from_str(&toml::to_string(&TrackerConfig::default()).unwrap()).unwrap();
        for (table, keys) in &code {
            let doc = documented.get(table).and_then(toml::Value::as_table);
            for key in keys.as_table().into_iter().flat_map(|t| t.keys()) {
                assert!(
                    doc.is_some_and(|d| d.contains_key(key)),
                    "{table}.{key} is not in default.toml"
                );
            }
        }
    }

    #[test]
    fn unknown_keys_and_bad_values_are_refused_with_their_name() {
        let e = TrackerConfig::from_toml("[markers]\nlenght_m = 0.1\n").unwrap_err();
        assert!(e.to_string().contains("lenght_m"), "{e}");
        let e = TrackerConfig::from_toml("[markers]\nlength_m = -1.0\n").unwrap_err();
        assert!(e.to_string().contains("markers.length_m"), "{e}");
        let e = TrackerConfig::from_toml(
            "[plane]\nmode = \"fixed\"\nnormal_camera = [0.0, 0.0, 0.0]\n",
        )
        .unwrap_err();
        assert!(e.to_string().contains("normal_camera"), "{e}");
        let e = TrackerConfig::from_toml("[plane]\nmode = \"guess\"\n").unwrap_err();
        assert!(e.to_string().contains("guess"), "{e}");
        let e = TrackerConfig::from_toml("[camera]\nimages_fps = 0.0\n").unwrap_err();
        assert!(e.to_string().contains("images_fps"), "{e}");
    }

    #[test]
    fn the_robot_table_maps_markers_and_leaves_out_strangers() {
        let cfg = TrackerConfig::from_toml("[robots]\n3 = 0\n7 = 1\n").unwrap();
        assert_eq!(cfg.robot_of(3), Some(0));
        assert_eq!(cfg.robot_of(7), Some(1));
        assert_eq!(cfg.robot_of(0), None);
        assert_eq!(TrackerConfig::default().robot_of(5), Some(5));
    }
}
