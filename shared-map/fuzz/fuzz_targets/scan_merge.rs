//! Arbitrary scans into local-region building and merge: no panics, and every region that
//! comes out (local or merged) passes `validate`.
#![no_main]

use libfuzzer_sys::fuzz_target;
use shared_map::scan::{BearingReadings, RangeReading, ScanConfig, ScanInput, local_region};
use shared_map::{MergeConfig, Pose2, SafeRegion, merge};

/// Reads scans from bytes: per scan a pose (3 × i16 → cm, mrad), a bearing count, then per
/// bearing a bearing offset and three samples (u16: 0 = out of range, 1 = fault, else mm).
fn scans(mut data: &[u8]) -> Vec<ScanInput> {
    let mut take = |n: usize| -> Option<&[u8]> {
        (data.len() >= n).then(|| {
            let (head, tail) = data.split_at(n);
            data = tail;
            head
        })
    };
    let mut out = Vec::new();
    while let Some(h) = take(7) {
        let i = |k: usize| f64::from(i16::from_le_bytes([h[k], h[k + 1]]));
        let pose = Pose2::new(i(0) / 100.0, i(2) / 100.0, i(4) / 1000.0);
        let count = usize::from(h[6] % 200) + 1;
        let mut bearings = Vec::new();
        let mut angle = 0.0;
        for _ in 0..count {
            let Some(b) = take(7) else { break };
            angle += f64::from(b[0]) * 0.002;
            let samples = (0..3)
                .map(|k| match u16::from_le_bytes([b[1 + 2 * k], b[2 + 2 * k]]) {
                    0 => RangeReading::OutOfRange,
                    1 => RangeReading::Fault,
                    mm => RangeReading::Range(f64::from(mm) / 1000.0),
                })
                .collect();
            bearings.push(BearingReadings { bearing_rad: angle, samples });
        }
        out.push(ScanInput { pose, range_min_m: 0.03, range_max_m: 2.0, bearings });
    }
    out
}

fuzz_target!(|data: &[u8]| {
    let cfg = ScanConfig::default();
    let mut global = SafeRegion::empty();
    for scan in scans(data).iter().take(6) {
        let Ok(local) = local_region(scan, &cfg) else { continue };
        local.region.validate().expect("local region valid");
        global = merge(&global, &local.region, &MergeConfig::default()).region;
        global.validate().expect("merged region valid");
    }
});
