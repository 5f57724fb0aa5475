//! Taking one 360° scan with a single-beam ranger on a robot that turns on the spot.
//!
//! **Stop and sample** ([`ScanMode::StopAndSample`], the seed's scan): turn to each of
//! the `bearings` evenly spaced bearings in turn (P control on the heading error, position
//! control off), hold still, take `samples_per_bearing` readings, move on. Every reading is
//! exactly at its bearing, but the robot spends most of the scan turning and settling:
//! ~210–230 s for 180 bearings × 5 readings at 100 ms.
//!
//! **Continuous** ([`ScanMode::Continuous`]): turn at a constant rate with the ranger
//! running back to back at its timing budget. Each reading is tagged with the angle turned
//! through since the scan started — integrated from the heading estimate (the gyro on the
//! ESP32) — at the middle of its measurement, i.e. the mean of the angles when it was asked
//! for and when it arrived, and lands in the nearest bearing's bin.
//!
//! How many readings a bin needs depends on its range: the ranger's noise grows with range
//! (σ ≈ 3 % to 1.2 m, 5 % at 2 m), and the map pulls a wall back by `3σ/√n` beyond its
//! 5 cm tolerance, so a near wall is as safe from 2 readings as from 5 while a far one
//! needs all 5 ([`ContinuousScan::samples_by_range`]; an out-of-range reading needs 2, to
//! be confirmed). The turn *dwells*: its rate is set from the last reading's range, the
//! measured ranger period and `dwell_margin`, so each bin collects what its range needs.
//! After the turn, the bins that got fewer readings than their range needs, or whose
//! readings disagree (a hit and an out-of-range, or two ranges further apart than the noise
//! explains: the beam crossed an edge), are visited again stop-and-sample, and their
//! stopped readings added. A bin whose readings agree becomes one bearing at its nominal
//! angle plus the mean offset of its readings' tags, so nothing is placed at an angle it
//! was not measured at. Readings that disagree are never averaged: the stopped ones make
//! one bearing at the nominal angle, and each reading from the turn that saw something
//! *nearer* than they did keeps its own bearing at its own angle. A near reading among far
//! ones may be a table leg narrower than the bin; averaging it away, or replacing it by
//! readings that missed the leg, would erase the obstacle from the map. A reading that saw
//! *further* (past an edge) is dropped: that only forgoes free space, never claims it.
//!
//! ```text
//!   bins:      |  0  |  1  |  2  |  3  | …      one bin per bearing (2° for 180)
//!   readings:   ·  ·  ·  ·  · · · · · · ·    2 per bin near, 5 far (the turn dwells)
//!   repeat:                 ▲ bin 2 disagrees: turn back, stop, 5 more readings
//! ```

use crate::kinematics::{BodyVelocity, WheelSpeeds, body_to_wheels, saturate};
use crate::robot::{Inputs, RobotConfig};
use crate::trig::wrap;
use alloc::vec;
use alloc::vec::Vec;
use core::f32::consts::TAU;
use protocol::{BearingSamples, Pose2, RangeSample, Timestamp};

/// How a scan samples its bearings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ScanMode {
    /// Turn to each bearing, stop, take `samples_per_bearing` readings (the seed's scan).
    StopAndSample,
    /// Turn at a constant rate with the ranger running; repeat bearings that disagree.
    Continuous(ContinuousScan),
}

/// Continuous-scan settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContinuousScan {
    /// Readings a bearing needs, by range: `(up to this range in metres, readings)`,
    /// ranges rising; beyond the last entry, the robot's `samples_per_bearing`. The
    /// defaults keep the VL53L0X's `3σ/√n` (σ = 3 % of the range to 1.2 m) within the
    /// map's 5 cm tolerance, as five readings do up to 1.24 m: n readings suffice to
    /// `0.05·√n / 0.09` m (0.786, 0.962, 1.111 m for 2, 3, 4).
    pub samples_by_range: [(f32, u8); 3],
    /// Readings an out-of-range (or too-near) bearing needs: agreeing twice confirms it.
    pub samples_open: u8,
    /// The turn is slowed by this factor over the readings wanted, so timing jitter does
    /// not leave bins short.
    pub dwell_margin: f32,
    /// Two ranges of one bearing further apart than this (plus `repeat_spread_frac` of
    /// their mean) disagree, metres.
    pub repeat_spread_m: f32,
    /// The part of the spread allowed per metre of range (the ranger's noise grows with
    /// range: σ ≈ 3 % at 1.2 m, 5 % at 2 m).
    pub repeat_spread_frac: f32,
}

impl Default for ContinuousScan {
    fn default() -> Self {
        Self {
            samples_by_range: [(0.78, 2), (0.96, 3), (1.11, 4)],
            samples_open: 2,
            dwell_margin: 1.2,
            repeat_spread_m: 0.03,
            repeat_spread_frac: 0.15,
        }
    }
}

/// The readings that landed in one bearing's bin.
#[derive(Debug, Clone, PartialEq, Default)]
struct Bin {
    /// Readings from the turn, each with its offset from the bin's nominal bearing, radians.
    turning: Vec<(RangeSample, f32)>,
    /// Readings taken stopped at the nominal bearing, each with the heading error it was
    /// taken at (within the heading tolerance), radians.
    stopped: Vec<(RangeSample, f32)>,
}

impl Bin {
    /// Every reading, stopped ones first.
    fn samples(&self) -> Vec<RangeSample> {
        self.stopped.iter().chain(&self.turning).map(|r| r.0).collect()
    }
}

/// Bearings closer than this are one direction (a turn that stalled), radians (0.05°).
const SAME_DIRECTION_RAD: f32 = 8.7e-4;

/// The continuous turn.
#[derive(Debug, Clone, PartialEq)]
struct Sweep {
    settings: ContinuousScan,
    /// Angle turned since the scan started (unwrapped), radians.
    turned_rad: f32,
    last_heading_rad: Option<f32>,
    /// The reading in flight: angle turned and time when it was asked for.
    requested: Option<(f32, Timestamp)>,
    /// Measured time from asking to answer, seconds.
    period_s: f32,
    /// Readings the last reading's range wants per bin.
    wanted: u8,
}

#[derive(Debug, Clone, PartialEq)]
enum Stage {
    Sweep(Sweep),
    /// Stop-and-sample over `visit` (every bin, or the ones to repeat).
    Visit {
        visit: Vec<u16>,
        next: usize,
        samples: Vec<(RangeSample, f32)>,
    },
}

/// What one tick of a scan asks for.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum ScanStep {
    /// Keep going: these wheel speeds, and whether to ask the ranger for a reading.
    Drive { wheels: WheelSpeeds, request_sample: bool },
    /// The scan is complete: its start and its bearings, in bearing order.
    Done { stamp: Timestamp, pose: Pose2, bearings: Vec<BearingSamples> },
    /// The scan cannot go on (the ranger stopped answering, or the robot does not turn).
    Failed(&'static str),
}

/// A scan being taken.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct ScanInProgress {
    start: Option<(Timestamp, Pose2)>,
    bins: Vec<Bin>,
    stage: Stage,
    /// How disagreement is judged (the continuous settings, or their defaults).
    settings: ContinuousScan,
    /// The last time the scan made progress (a reading kept, a bearing done).
    progress_at: Option<Timestamp>,
    /// The turn is cut short after this long, seconds (three times its expected time).
    sweep_budget_s: f32,
}

/// A reading asked for and not answered after this many ranger periods is given up.
const LOST_AFTER_PERIODS: f32 = 10.0;
/// A stopped bearing that gets no reading (or that the robot cannot turn to) for this
/// long fails the scan, seconds.
const STALLED_AFTER_S: f32 = 20.0;
/// Readings one bin keeps from the turn (a turn that stalls would pile them up).
const MAX_TURNING_READINGS: usize = 32;

impl ScanInProgress {
    /// A scan that starts on the next tick (its pose and time are that tick's).
    pub(crate) fn new(cfg: &RobotConfig) -> Self {
        let n = cfg.bearings.max(1);
        let settings = match cfg.scan_mode {
            ScanMode::Continuous(c) => c,
            ScanMode::StopAndSample => ContinuousScan::default(),
        };
        let sweep_budget_s = 3.0
            * f32::from(n)
            * f32::from(cfg.samples_per_bearing.max(1))
            * settings.dwell_margin.max(1.0)
            * cfg.ranger_period_s;
        let stage = match cfg.scan_mode {
            ScanMode::StopAndSample => {
                Stage::Visit { visit: (0..n).collect(), next: 0, samples: Vec::new() }
            }
            ScanMode::Continuous(settings) => Stage::Sweep(Sweep {
                settings,
                turned_rad: 0.0,
                last_heading_rad: None,
                requested: None,
                period_s: cfg.ranger_period_s,
                wanted: cfg.samples_per_bearing,
            }),
        };
        Self {
            start: None,
            bins: vec![Bin::default(); usize::from(n)],
            stage,
            settings,
            progress_at: None,
            sweep_budget_s,
        }
    }

    /// One control tick.
    pub(crate) fn step(&mut self, cfg: &RobotConfig, inp: &Inputs) -> ScanStep {
        let (stamp, pose) = *self.start.get_or_insert((inp.now, inp.pose));
        let n = u16::try_from(self.bins.len()).unwrap_or(u16::MAX);
        let step_rad = TAU / f32::from(n);
        let still = ScanStep::Drive { wheels: WheelSpeeds::default(), request_sample: false };
        let since = |t: Timestamp| inp.now.micros.saturating_sub(t.micros) as f32 * 1e-6;
        let progress_at = *self.progress_at.get_or_insert(inp.now);
        match &mut self.stage {
            Stage::Visit { visit, next, samples } => {
                let Some(&bin) = visit.get(*next) else {
                    return self.done(stamp, pose, step_rad);
                };
                if since(progress_at) > STALLED_AFTER_S {
                    return ScanStep::Failed(
                        "scan stalled: no reading, or no turn to the bearing, for 20 s",
                    );
                }
                let target = pose.heading_rad + f32::from(bin) * step_rad;
                let error = wrap(target - inp.pose.heading_rad);
                if error.abs() > cfg.heading_tolerance_rad {
                    // Turning on the spot: position control is off, only ω.
                    let omega = (cfg.turn_gain_per_s * error)
                        .clamp(-cfg.max_turn_rad_s, cfg.max_turn_rad_s);
                    return ScanStep::Drive { wheels: turn(cfg, omega), request_sample: false };
                }
                if let Some(s) = inp.range {
                    // Where the robot actually pointed, not where it was meant to.
                    samples.push((s, -error));
                    self.progress_at = Some(inp.now);
                }
                if samples.len() < usize::from(cfg.samples_per_bearing) {
                    return ScanStep::Drive {
                        wheels: WheelSpeeds::default(),
                        request_sample: true,
                    };
                }
                self.bins[usize::from(bin)].stopped = core::mem::take(samples);
                self.progress_at = Some(inp.now);
                *next += 1;
                if *next < visit.len() { still } else { self.done(stamp, pose, step_rad) }
            }
            Stage::Sweep(sweep) => {
                // A heading estimate that is not a number says nothing about the turn.
                let h = inp.pose.heading_rad;
                if h.is_finite() {
                    let last = sweep.last_heading_rad.replace(h).unwrap_or(h);
                    sweep.turned_rad += wrap(h - last);
                }
                if let Some((at_rad, at)) = sweep.requested {
                    let waited_s = inp.now.micros.saturating_sub(at.micros) as f32 * 1e-6;
                    if let Some(s) = inp.range {
                        sweep.requested = None;
                        let (bin, offset) = bin_of(0.5 * (at_rad + sweep.turned_rad), step_rad, n);
                        if self.bins[bin].turning.len() < MAX_TURNING_READINGS {
                            self.bins[bin].turning.push((s, offset));
                        }
                        sweep.wanted = wanted_for(s, &sweep.settings, cfg);
                        if waited_s > 0.0 {
                            sweep.period_s = (0.8 * sweep.period_s + 0.2 * waited_s)
                                .clamp(0.5 * cfg.ranger_period_s, 3.0 * cfg.ranger_period_s);
                        }
                    } else if waited_s > LOST_AFTER_PERIODS * cfg.ranger_period_s {
                        sweep.requested = None;
                    }
                }
                // A turn that does not come round (wheels blocked, a motor wired backwards)
                // ends on its time budget; the bearings it missed are then visited stopped.
                let turned_all = sweep.turned_rad >= TAU || since(stamp) > self.sweep_budget_s;
                if turned_all && sweep.requested.is_none() {
                    let settings = sweep.settings;
                    self.progress_at = Some(inp.now);
                    let repeats: Vec<u16> = (0..n)
                        .filter(|&i| {
                            let samples = self.bins[usize::from(i)].samples();
                            too_few(&samples, &settings, cfg) || disagree(&samples, &settings)
                        })
                        .collect();
                    if repeats.is_empty() {
                        return self.done(stamp, pose, step_rad);
                    }
                    self.stage = Stage::Visit { visit: repeats, next: 0, samples: Vec::new() };
                    return still;
                }
                let per_bin_s = f32::from(sweep.wanted.max(1))
                    * sweep.settings.dwell_margin.max(1.0)
                    * sweep.period_s;
                let omega = (step_rad / per_bin_s).min(cfg.max_turn_rad_s);
                // The last reading of the turn may still be in flight: keep turning for
                // it, but ask for no more.
                let request_sample = !turned_all && sweep.requested.is_none();
                if request_sample {
                    sweep.requested = Some((sweep.turned_rad, inp.now));
                }
                ScanStep::Drive { wheels: turn(cfg, omega), request_sample }
            }
        }
    }

    fn done(&mut self, stamp: Timestamp, pose: Pose2, step_rad: f32) -> ScanStep {
        let disagreement = self.settings;
        let mut bearings: Vec<BearingSamples> = Vec::with_capacity(self.bins.len());
        for (bin, i) in core::mem::take(&mut self.bins).into_iter().zip(0u16..) {
            push_bearings(&mut bearings, &bin, f32::from(i) * step_rad, &disagreement);
        }
        ScanStep::Done { stamp, pose, bearings: merge_same_directions(bearings, &disagreement) }
    }
}

/// One bin's bearings (see the module docs): one when its readings agree, else the stopped
/// readings at their angle and each nearer reading from the turn at its own.
fn push_bearings(out: &mut Vec<BearingSamples>, bin: &Bin, nominal_rad: f32, c: &ContinuousScan) {
    let every: Vec<(RangeSample, f32)> = bin.stopped.iter().chain(&bin.turning).copied().collect();
    if every.is_empty() {
        return;
    }
    let all: Vec<RangeSample> = every.iter().map(|r| r.0).collect();
    #[expect(clippy::cast_precision_loss, reason = "a handful of readings")]
    let mean_offset =
        |r: &[(RangeSample, f32)]| r.iter().map(|x| x.1).sum::<f32>() / r.len() as f32;
    if bin.turning.is_empty() || !disagree(&all, c) {
        out.push(BearingSamples { bearing_rad: nominal_rad + mean_offset(&every), samples: all });
        return;
    }
    let stopped_offset = if bin.stopped.is_empty() { 0.0 } else { mean_offset(&bin.stopped) };
    let stopped: Vec<RangeSample> = bin.stopped.iter().map(|r| r.0).collect();
    let reference = nearest_agreed_mm(&stopped, c);
    let mut parts: Vec<(f32, Vec<RangeSample>)> = Vec::new();
    if !stopped.is_empty() {
        parts.push((stopped_offset, stopped));
    }
    for &(s, offset) in &bin.turning {
        let nearer = match (s, reference) {
            (RangeSample::Fault, _) | (_, None) => true,
            (RangeSample::OutOfRange, Some(_)) => false,
            (RangeSample::Mm(mm), Some(reference)) => mm < reference,
        };
        if !nearer {
            continue;
        }
        // Never into the stopped readings' average: a direction of its own, moved off
        // theirs by at most 0.05° if it is that close.
        let apart = offset - stopped_offset;
        let offset = if apart.abs() >= SAME_DIRECTION_RAD {
            offset
        } else {
            stopped_offset + SAME_DIRECTION_RAD.copysign(apart)
        };
        parts.push((offset, vec![s]));
    }
    parts.sort_by(|a, b| a.0.total_cmp(&b.0));
    out.extend(
        parts
            .into_iter()
            .map(|(offset, samples)| BearingSamples { bearing_rad: nominal_rad + offset, samples }),
    );
}

/// How far the stopped readings saw, less what their noise allows, millimetres: a reading
/// from the turn below this saw something nearer. `u16::MAX` when they saw nothing in
/// range (anything the turn hit is nearer); `None` without stopped readings.
fn nearest_agreed_mm(stopped: &[RangeSample], c: &ContinuousScan) -> Option<u16> {
    if stopped.is_empty() {
        return None;
    }
    let Some(nearest) = stopped
        .iter()
        .filter_map(|s| if let RangeSample::Mm(mm) = *s { Some(mm) } else { None })
        .min()
    else {
        return Some(u16::MAX);
    };
    let nearest_m = f32::from(nearest) / 1000.0;
    let allowance_m = c.repeat_spread_m + c.repeat_spread_frac * nearest_m;
    #[expect(
        clippy::cast_possible_truncation,
        clippy::cast_sign_loss,
        reason = "clamped to 0..=65 535 mm first"
    )]
    let reference = ((nearest_m - allowance_m) * 1000.0).clamp(0.0, 65_535.0) as u16;
    Some(reference)
}

/// Bearings in counter-clockwise order with those closer than [`SAME_DIRECTION_RAD`]
/// (around the turn too) joined: a turn that stalled measured one direction several times,
/// and the map takes each direction once.
fn merge_same_directions(
    mut bearings: Vec<BearingSamples>,
    c: &ContinuousScan,
) -> Vec<BearingSamples> {
    for b in &mut bearings {
        if b.bearing_rad < 0.0 {
            b.bearing_rad += TAU;
        }
    }
    bearings.sort_by(|a, b| a.bearing_rad.total_cmp(&b.bearing_rad));
    let mut out: Vec<BearingSamples> = Vec::with_capacity(bearings.len());
    for mut b in bearings {
        match out.last_mut() {
            Some(last) if b.bearing_rad - last.bearing_rad < SAME_DIRECTION_RAD => {
                let mut joined = last.samples.clone();
                joined.extend(b.samples.iter().copied());
                if disagree(&joined, c) {
                    // Not one direction's readings after all: keep them apart.
                    b.bearing_rad = last.bearing_rad + SAME_DIRECTION_RAD;
                    out.push(b);
                } else {
                    last.samples = joined;
                }
            }
            _ => out.push(b),
        }
    }
    if out.len() > 1
        && let (Some(first), Some(last)) = (out.first(), out.last())
        && first.bearing_rad + TAU - last.bearing_rad < SAME_DIRECTION_RAD
        && !disagree(&[first.samples.as_slice(), last.samples.as_slice()].concat(), c)
    {
        let first = out.remove(0);
        if let Some(last) = out.last_mut() {
            last.samples.extend(first.samples);
        }
    }
    out
}

/// The wheel speeds of a turn on the spot at `omega_rad_s`.
fn turn(cfg: &RobotConfig, omega_rad_s: f32) -> WheelSpeeds {
    let w = body_to_wheels(&cfg.geometry, BodyVelocity { omega_rad_s, ..BodyVelocity::default() });
    saturate(w, cfg.geometry.max_wheel_speed_rad_s).0
}

/// The bin of an angle turned through (any number of turns) and its offset from the bin's
/// nominal bearing, radians.
fn bin_of(turned_rad: f32, step_rad: f32, n: u16) -> (usize, f32) {
    let a = wrap(turned_rad);
    let x = a / step_rad;
    #[expect(clippy::cast_possible_truncation, reason = "|x| ≤ n/2 + 1, far inside i32")]
    let k = if x >= 0.0 { (x + 0.5) as i32 } else { (x - 0.5) as i32 };
    #[expect(clippy::cast_precision_loss, reason = "|k| ≤ 32 768")]
    let offset = wrap(a - k as f32 * step_rad);
    let bin = usize::try_from(k.rem_euclid(i32::from(n))).unwrap_or(0);
    (bin, offset)
}

/// Readings a bearing at the range of `s` needs.
fn wanted_for(s: RangeSample, c: &ContinuousScan, cfg: &RobotConfig) -> u8 {
    match s {
        RangeSample::Mm(mm) => wanted_at(f32::from(mm) / 1000.0, c, cfg),
        RangeSample::OutOfRange | RangeSample::Fault => c.samples_open,
    }
}

fn wanted_at(range_m: f32, c: &ContinuousScan, cfg: &RobotConfig) -> u8 {
    c.samples_by_range
        .iter()
        .find(|(up_to, _)| range_m <= *up_to)
        .map_or(cfg.samples_per_bearing, |&(_, n)| n)
        .min(cfg.samples_per_bearing)
}

/// Too few readings for their range (for open space or faults: to confirm them).
fn too_few(samples: &[RangeSample], c: &ContinuousScan, cfg: &RobotConfig) -> bool {
    let ranges: Vec<u16> = samples
        .iter()
        .filter_map(|s| if let RangeSample::Mm(mm) = *s { Some(mm) } else { None })
        .collect();
    if ranges.is_empty() {
        return samples.len() < usize::from(c.samples_open.max(1));
    }
    #[expect(clippy::cast_precision_loss, reason = "millimetre sums of a few readings")]
    let mean_m = ranges.iter().map(|&mm| f32::from(mm)).sum::<f32>() / ranges.len() as f32 / 1000.0;
    samples.len() < usize::from(wanted_at(mean_m, c, cfg))
}

/// Readings that cannot be one direction's: two kinds among hit, out of range and fault,
/// or two ranges further apart than the ranger's noise explains.
fn disagree(samples: &[RangeSample], c: &ContinuousScan) -> bool {
    let (mut lo, mut hi, mut sum) = (u16::MAX, 0u16, 0u32);
    let (mut ranges, mut open, mut faults) = (0u32, 0u32, 0u32);
    for s in samples {
        match *s {
            RangeSample::Mm(mm) => {
                lo = lo.min(mm);
                hi = hi.max(mm);
                sum += u32::from(mm);
                ranges += 1;
            }
            RangeSample::OutOfRange => open += 1,
            RangeSample::Fault => faults += 1,
        }
    }
    if [ranges, open, faults].iter().filter(|&&k| k > 0).count() > 1 {
        return true;
    }
    if ranges < 2 {
        return false;
    }
    #[expect(clippy::cast_precision_loss, reason = "millimetre sums of a few readings")]
    let mean_m = sum as f32 / ranges as f32 / 1000.0;
    let spread_m = f32::from(hi - lo) / 1000.0;
    spread_m > c.repeat_spread_m + c.repeat_spread_frac * mean_m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn angles_land_in_the_nearest_bin_across_the_wrap() {
        let step = TAU / 180.0;
        assert_eq!(bin_of(0.2 * step, step, 180).0, 0);
        assert_eq!(bin_of(0.6 * step, step, 180).0, 1);
        let (bin, offset) = bin_of(TAU - 0.3 * step, step, 180);
        assert_eq!(bin, 0);
        assert!((offset + 0.3 * step).abs() < 1e-4, "{offset}");
        assert_eq!(bin_of(TAU + 3.0 * step, step, 180).0, 3);
        assert_eq!(bin_of(-step, step, 180).0, 179);
    }

    fn needs_repeat(samples: &[RangeSample], c: &ContinuousScan, cfg: &RobotConfig) -> bool {
        too_few(samples, c, cfg) || disagree(samples, c)
    }

    #[test]
    fn too_few_or_disagreeing_readings_are_repeated() {
        let (c, cfg) = (ContinuousScan::default(), RobotConfig::default());
        let mm = RangeSample::Mm;
        assert!(needs_repeat(&[mm(600)], &c, &cfg), "too few");
        assert!(!needs_repeat(&[mm(600), mm(630)], &c, &cfg), "near: two agree");
        assert!(needs_repeat(&[mm(1500), mm(1520)], &c, &cfg), "far: two are too few");
        assert!(!needs_repeat(&[mm(1500); 5], &c, &cfg), "far: five");
        assert!(needs_repeat(&[mm(600), mm(900)], &c, &cfg), "an edge between them");
        assert!(needs_repeat(&[mm(600), RangeSample::OutOfRange], &c, &cfg), "hit and miss");
        assert!(!needs_repeat(&[RangeSample::OutOfRange; 2], &c, &cfg), "open space agrees");
        assert!(needs_repeat(&[RangeSample::OutOfRange], &c, &cfg), "open space, once");
        assert!(needs_repeat(&[RangeSample::OutOfRange, RangeSample::Fault], &c, &cfg));
        assert!(needs_repeat(&[mm(600), RangeSample::Fault], &c, &cfg), "fault and hit");
        assert_eq!(wanted_at(0.5, &c, &cfg), 2);
        assert_eq!(wanted_at(1.0, &c, &cfg), 4);
        assert_eq!(wanted_at(1.9, &c, &cfg), 5);
    }
}

#[cfg(test)]
mod bearing_tests {
    use super::*;

    #[test]
    fn a_near_reading_among_far_ones_keeps_its_own_bearing() {
        let c = ContinuousScan::default();
        let mm = RangeSample::Mm;
        // The turn saw a table leg (600 mm) once in a bin of wall (1500 mm); the stopped
        // readings at the nominal bearing missed it.
        // A reading that saw past an edge (2400 mm), or nothing (out of range), or the
        // same wall (1500 mm) is dropped; nearer ones and too-near ones are kept.
        let bin = Bin {
            turning: vec![
                (mm(1100), -0.015),
                (mm(2400), -0.012),
                (mm(1500), -0.005),
                (mm(600), 0.004),
                (RangeSample::OutOfRange, 0.01),
                (RangeSample::Fault, 0.015),
            ],
            stopped: vec![(mm(1502), 0.0); 5],
        };
        let mut out = Vec::new();
        push_bearings(&mut out, &bin, 1.0, &c);
        let angles: Vec<f32> = out.iter().map(|b| b.bearing_rad - 1.0).collect();
        assert_eq!(out.len(), 4, "{out:?}");
        let singles: Vec<_> =
            out.iter().filter(|b| b.samples.len() == 1).map(|b| b.samples[0]).collect();
        assert_eq!(singles, [mm(1100), mm(600), RangeSample::Fault], "{out:?}");
        assert!(angles.windows(2).all(|w| w[1] > w[0]), "{angles:?}");
        let leg = out.iter().find(|b| b.samples == [mm(600)]).unwrap();
        assert!((leg.bearing_rad - 1.004).abs() < 1e-6);
        // Agreeing readings are one bearing at their mean angle.
        let agree = Bin { turning: vec![(mm(1500), -0.01), (mm(1520), 0.01)], stopped: vec![] };
        let mut out = Vec::new();
        push_bearings(&mut out, &agree, 1.0, &c);
        assert_eq!(out.len(), 1);
        assert!((out[0].bearing_rad - 1.0).abs() < 1e-6);
    }

    #[test]
    fn a_stalled_turn_gives_each_direction_once() {
        let b = |a: f32| BearingSamples { bearing_rad: a, samples: vec![RangeSample::Mm(900)] };
        let out = merge_same_directions(
            vec![b(0.0002), b(0.5), b(0.5002), b(TAU - 0.0003)],
            &ContinuousScan::default(),
        );
        let angles: Vec<f32> = out.iter().map(|b| b.bearing_rad).collect();
        assert_eq!(out.len(), 2, "{angles:?}: across the turn's end too");
        assert_eq!(out.iter().map(|b| b.samples.len()).sum::<usize>(), 4);
        // Readings of one direction that disagree stay apart.
        let far = BearingSamples { bearing_rad: 0.5001, samples: vec![RangeSample::Mm(1500)] };
        let out = merge_same_directions(vec![b(0.5), far], &ContinuousScan::default());
        assert_eq!(out.len(), 2, "{out:?}");
        assert!(out[1].bearing_rad > out[0].bearing_rad);
    }
}
