//! Helpers shared by the protocol's integration tests.

use proptest::prelude::ProptestConfig;

/// Proptest with a fixed seed (`default_seed` unless `FLEET_PROPTEST_SEED` is set), so
/// every run (and CI) tests the same cases; set the variable to explore others.
pub fn proptest_config(cases: u32, default_seed: u64) -> ProptestConfig {
    let seed = std::env::var("FLEET_PROPTEST_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(default_seed);
    ProptestConfig {
        cases,
        rng_seed: proptest::test_runner::RngSeed::Fixed(seed),
        ..ProptestConfig::default()
    }
}
