//! Edge labels: what is known about the space beyond a boundary edge.

use serde::{Deserialize, Serialize};

/// Label of one boundary edge of a safe region.
///
/// The safe region is known to be free of obstacles. Its boundary is of two kinds
/// (González-Baños & Latombe 2002): **solid** edges are walls the sensor saw; **free**
/// edges are where nothing was seen but the visibility conditions fail beyond them, so the
/// space past them is unexplored. Exploration is about pushing free edges outward until
/// none are left.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum EdgeLabel {
    /// A wall: how often and how confidently it was seen.
    Solid {
        /// Number of scans that saw this wall (saturating).
        observations: u16,
        /// Standard deviation of the wall's placement, millimetres (≥ 1, saturating).
        sigma_mm: u16,
    },
    /// Unexplored boundary.
    Free,
}

impl EdgeLabel {
    /// A wall seen once, placed with standard deviation `sigma_m`.
    ///
    /// ```
    /// use shared_map::EdgeLabel;
    /// assert_eq!(EdgeLabel::solid(0.0123), EdgeLabel::Solid { observations: 1, sigma_mm: 13 });
    /// ```
    pub fn solid(sigma_m: f64) -> Self {
        // Rounded up, at least 1 mm, saturating: a conservative integer.
        #[expect(
            clippy::cast_possible_truncation,
            clippy::cast_sign_loss,
            reason = "clamped to the u16 range before the cast"
        )]
        let sigma_mm = (sigma_m * 1000.0).ceil().clamp(1.0, f64::from(u16::MAX)) as u16;
        Self::Solid { observations: 1, sigma_mm }
    }

    /// Placement σ in metres for solid edges.
    pub fn sigma_m(self) -> Option<f64> {
        match self {
            Self::Solid { sigma_mm, .. } => Some(f64::from(sigma_mm) / 1000.0),
            Self::Free => None,
        }
    }

    /// `true` for solid edges.
    pub fn is_solid(self) -> bool {
        matches!(self, Self::Solid { .. })
    }

    /// `true` for free edges.
    pub fn is_free(self) -> bool {
        matches!(self, Self::Free)
    }
}
