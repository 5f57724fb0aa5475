//! The baseline's parameters. Every key is documented in `config/default.toml`, whose
//! values are these defaults (a test keeps the two equal).
//!
//! The frontier choice uses `explore_lite`'s names and the values of the `explore.launch`
//! the package ships (`potential_scale` 3.0, `gain_scale` 1.0, `min_frontier_size`
//! 0.75 m; the node's compiled-in fallbacks are 1e-3, 1.0 and 0.5). The orientation term
//! (`orientation_scale`) is off there and has no key here: the robots are omnidirectional.

use serde::{Deserialize, Serialize};
use shared_map::ScanConfig;

/// Parameters of the frontier baseline. Robot values must match the NBV run it is compared
/// with; `sim-fleet` sets them, and scales the cell size and the frontier size with the
/// sensor range.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FrontierConfig {
    /// Weight of the path to a frontier in its cost (explore_lite `potential_scale`).
    pub potential_scale: f64,
    /// Weight of a frontier's size in its cost (explore_lite `gain_scale`).
    pub gain_scale: f64,
    /// Frontiers smaller than this are ignored, metres (explore_lite `min_frontier_size`).
    pub min_frontier_size: f64,
    /// Cell size, metres.
    pub resolution_m: f64,
    /// Cell borders lie at `origin_offset_m + k · resolution_m`, metres: walls built on
    /// round coordinates then fall inside cells instead of on their borders.
    pub origin_offset_m: f64,
    /// Log-odds added to a cell that holds a return (p = 0.7).
    pub hit_log_odds: f32,
    /// Log-odds added to a cell the scan saw through (p = 0.3: as strong as a hit).
    pub miss_log_odds: f32,
    /// Log-odds are clamped to ± this.
    pub clamp_log_odds: f32,
    /// A frontier's goal is the reachable standable cell nearest to it within this,
    /// metres; a frontier with none is out of reach for now.
    pub goal_search_m: f64,
    /// A frontier within this of one another robot pursues is left to it, metres.
    pub claim_radius_m: f64,
    /// A scan at a goal that made less than this newly known is "no progress": the goal's
    /// frontier is blacklisted, m².
    pub no_progress_m2: f64,
    /// A frontier whose point lies within this (along x and along y) of a blacklisted one
    /// is blacklisted too, metres (explore_lite: 5 cells of its 5 cm map).
    pub blacklist_tolerance_m: f64,
    /// A blacklist entry expires after this, doubled each time the same frontier fails
    /// again, seconds.
    pub blacklist_expiry_s: f64,
    /// Robot radius, metres.
    pub robot_radius_m: f64,
    /// Extra clearance from walls and unknown cells, metres.
    pub wall_margin_m: f64,
    /// Extra clearance between robots, metres.
    pub robot_margin_m: f64,
    /// A robot closer than its clearance to a wall may leave through cells within this
    /// distance of where it stands, metres.
    pub escape_m: f64,
    /// How scans become regions: the agents' `[scan]` table (shared-map). Set by the
    /// application, not read from this file: the grid must clear exactly what the safe
    /// region would claim.
    #[serde(skip)]
    pub scan: ScanConfig,
}

impl Default for FrontierConfig {
    fn default() -> Self {
        Self {
            potential_scale: 3.0,
            gain_scale: 1.0,
            min_frontier_size: 0.75,
            resolution_m: 0.025,
            origin_offset_m: 0.0093,
            hit_log_odds: 0.85,
            miss_log_odds: -0.85,
            clamp_log_odds: 3.5,
            goal_search_m: 1.5,
            claim_radius_m: 1.0,
            no_progress_m2: 0.02,
            blacklist_tolerance_m: 0.25,
            blacklist_expiry_s: 600.0,
            robot_radius_m: 0.08,
            wall_margin_m: 0.05,
            robot_margin_m: 0.05,
            escape_m: 0.3,
            scan: ScanConfig::default(),
        }
    }
}

/// A parameter out of its range, named.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("invalid frontier parameter: {0}")]
pub struct ConfigError(pub &'static str);

/// Why a `[frontier]` file cannot be applied.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FileError {
    /// Not TOML, or a key of the wrong type or unknown (the message names it).
    #[error("{0}")]
    Parse(String),
    /// No `[frontier]` table.
    #[error("no [frontier] table (see frontier/config/default.toml)")]
    NoTable,
    /// A table other than `[frontier]`.
    #[error("unknown table `{0}` (only [frontier] is read)")]
    UnknownTable(String),
    /// A value out of its range.
    #[error(transparent)]
    Invalid(#[from] ConfigError),
}

impl FrontierConfig {
    /// These values with a `[frontier]` table applied over them: the keys the file names
    /// (any subset of `config/default.toml`'s) replace these, the rest stay (so values an
    /// application scaled to its sensor stay unless the file sets them). Unknown keys and
    /// values out of range are errors naming them.
    ///
    /// ```
    /// use frontier::FrontierConfig;
    /// let scaled = FrontierConfig { resolution_m: 0.02, ..FrontierConfig::default() };
    /// let cfg = scaled.with_file("[frontier]\npotential_scale = 0.001\n").unwrap();
    /// assert_eq!((cfg.potential_scale, cfg.resolution_m), (0.001, 0.02));
    /// let err = scaled.with_file("[frontier]\npotential_scal = 1.0\n").unwrap_err();
    /// assert!(err.to_string().contains("potential_scal"), "{err}");
    /// ```
    pub fn with_file(&self, text: &str) -> Result<Self, FileError> {
        let file: toml::Table =
            text.parse().map_err(|e: toml::de::Error| FileError::Parse(e.to_string()))?;
        if let Some(other) = file.keys().find(|k| *k != "frontier") {
            return Err(FileError::UnknownTable(other.clone()));
        }
        let Some(toml::Value::Table(over)) = file.get("frontier") else {
            return Err(FileError::NoTable);
        };
        let mut base = match toml::Value::try_from(self) {
            Ok(toml::Value::Table(t)) => t,
            _ => return Err(FileError::Parse("cannot represent the current values".into())),
        };
        for (k, v) in over {
            base.insert(k.clone(), v.clone());
        }
        let mut cfg: Self = toml::Value::Table(base)
            .try_into()
            .map_err(|e: toml::de::Error| FileError::Parse(format!("[frontier]: {e}")))?;
        cfg.scan = self.scan.clone();
        cfg.validate()?;
        Ok(cfg)
    }

    /// How far a standing robot's centre keeps from walls and unknown cells, metres.
    pub fn clearance_m(&self) -> f64 {
        self.robot_radius_m + self.wall_margin_m
    }

    /// Checks every value (a bad file is an error at load, never a panic or a hang later).
    pub fn validate(&self) -> Result<(), ConfigError> {
        let within = |v: f64, lo: f64, hi: f64| v.is_finite() && v >= lo && v <= hi;
        let checks: [(bool, &'static str); 16] = [
            (within(self.potential_scale, 0.0, 1e6), "potential_scale must be in [0, 1e6]"),
            (within(self.gain_scale, 0.0, 1e6), "gain_scale must be in [0, 1e6]"),
            (within(self.min_frontier_size, 0.0, 100.0), "min_frontier_size must be in [0, 100] m"),
            (within(self.resolution_m, 0.005, 0.2), "resolution_m must be in [0.005, 0.2] m"),
            (
                self.origin_offset_m.is_finite()
                    && self.origin_offset_m >= 0.0
                    && self.origin_offset_m < self.resolution_m,
                "origin_offset_m must be in [0, resolution_m)",
            ),
            (
                self.hit_log_odds.is_finite() && self.hit_log_odds > 0.0,
                "hit_log_odds must be positive",
            ),
            (
                self.miss_log_odds.is_finite() && self.miss_log_odds < 0.0,
                "miss_log_odds must be negative",
            ),
            (
                self.clamp_log_odds.is_finite()
                    && self.clamp_log_odds >= self.hit_log_odds
                    && self.clamp_log_odds >= -self.miss_log_odds,
                "clamp_log_odds must be at least hit_log_odds and -miss_log_odds",
            ),
            (within(self.goal_search_m, 0.01, 10.0), "goal_search_m must be in [0.01, 10] m"),
            (within(self.claim_radius_m, 0.0, 100.0), "claim_radius_m must be in [0, 100] m"),
            (within(self.no_progress_m2, 0.0, 100.0), "no_progress_m2 must be in [0, 100] m²"),
            (
                within(self.blacklist_tolerance_m, 0.0, 100.0),
                "blacklist_tolerance_m must be in [0, 100] m",
            ),
            (within(self.blacklist_expiry_s, 0.0, 1e9), "blacklist_expiry_s must be in [0, 1e9] s"),
            (within(self.robot_radius_m, 0.01, 2.0), "robot_radius_m must be in [0.01, 2] m"),
            (
                within(self.wall_margin_m, 0.0, 1.0) && within(self.robot_margin_m, 0.0, 1.0),
                "wall_margin_m and robot_margin_m must be in [0, 1] m",
            ),
            (within(self.escape_m, 0.0, 10.0), "escape_m must be in [0, 10] m"),
        ];
        match checks.iter().find(|(ok, _)| !ok) {
            Some((_, why)) => Err(ConfigError(why)),
            None => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DEFAULT: &str = include_str!("../config/default.toml");

    #[derive(Debug, Deserialize, PartialEq)]
    #[serde(deny_unknown_fields)]
    struct File {
        frontier: FrontierConfig,
    }

    #[test]
    fn the_default_file_is_the_code_default_and_documents_every_key() {
        let file: File = toml::from_str(DEFAULT).unwrap();
        assert_eq!(file.frontier, FrontierConfig::default());
        let keys = toml::to_string(&FrontierConfig::default()).unwrap();
        for line in keys.lines() {
            let Some((key, _)) = line.split_once(" = ") else { continue };
            let documented = DEFAULT.lines().any(|l| l.trim().starts_with(&format!("{key} =")));
            assert!(documented, "key `{key}` is not in config/default.toml");
        }
        FrontierConfig::default().validate().unwrap();
    }

    #[test]
    fn unknown_keys_and_bad_values_are_named() {
        let bad = DEFAULT.replace("gain_scale = 1.0", "gain_scale = 1.0\ngain_scal = 2.0");
        let err = toml::from_str::<File>(&bad).unwrap_err().to_string();
        assert!(err.contains("gain_scal"), "{err}");
        let cfg = FrontierConfig { origin_offset_m: 0.03, ..FrontierConfig::default() };
        assert!(cfg.validate().unwrap_err().0.contains("origin_offset_m"));
        let cfg = FrontierConfig { miss_log_odds: 0.4, ..FrontierConfig::default() };
        assert!(cfg.validate().unwrap_err().0.contains("miss_log_odds"));
        let cfg = FrontierConfig { resolution_m: f64::NAN, ..FrontierConfig::default() };
        assert!(cfg.validate().unwrap_err().0.contains("resolution_m"));
        // Files applied over values: other tables, no table, bad values are named.
        let base = FrontierConfig::default();
        assert_eq!(
            base.with_file("[nbv]\nrange_max_m = 2.0\n"),
            Err(FileError::UnknownTable("nbv".into()))
        );
        assert_eq!(base.with_file("# empty\n"), Err(FileError::NoTable));
        let err = base.with_file("[frontier]\ngoal_search_m = 1000.0\n").unwrap_err();
        assert!(err.to_string().contains("goal_search_m"), "{err}");
        let err = base.with_file("[frontier]\ngain_scale = \"big\"\n").unwrap_err();
        assert!(err.to_string().contains("gain_scale"), "{err}");
        // The whole default file applied over scaled values gives the defaults.
        let scaled = FrontierConfig { resolution_m: 0.02, ..FrontierConfig::default() };
        assert_eq!(scaled.with_file(DEFAULT).unwrap(), FrontierConfig::default());
    }
}
