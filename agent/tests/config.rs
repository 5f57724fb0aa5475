//! The documented default file is the code's default, key for key.
#![allow(clippy::unwrap_used)]

use agent::{AgentConfig, AgentFile};

const DEFAULT: &str = include_str!("../config/default.toml");

#[test]
fn default_file_is_the_code_default_and_documents_every_key() {
    assert_eq!(AgentFile::parse(DEFAULT).unwrap(), AgentConfig::default());
    let keys = toml::to_string(&AgentConfig::default()).unwrap();
    for line in keys.lines() {
        let Some((key, _)) = line.split_once(" = ") else { continue };
        assert!(DEFAULT.lines().any(|l| l.starts_with(&format!("{key} ="))), "{key} undocumented");
    }
    let err = AgentFile::parse("[agent]\nmax_sped_m_s = 1.0\n").unwrap_err();
    assert!(err.to_string().contains("max_sped_m_s"), "{err}");
    let trust = AgentFile::parse("[scan]\nrange_trust_m = 0.8\n").unwrap();
    assert_eq!(trust.scan.range_trust_m, Some(0.8));
}

#[test]
fn values_out_of_range_are_refused_at_load_naming_the_key() {
    for (text, key) in [
        ("[agent]\nstats_period_s = 0.0\n", "stats_period_s"),
        ("[agent]\nmax_speed_m_s = -1.0\n", "max_speed_m_s"),
        ("[agent]\nsensor_range_max_m = nan\n", "sensor_range_max_m"),
        ("[scan]\nfree_curve_step_rad = 0.0\n", "free_curve_step_rad"),
    ] {
        let err = AgentFile::parse(text).unwrap_err().to_string();
        assert!(err.contains(key) && err.contains("must"), "{err}");
    }
}

#[test]
fn a_negative_robot_id_is_a_bad_value_not_an_unknown_option() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_agent"))
        .args(["--robot-id", "-1"])
        .env("RUST_BACKTRACE", "0")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("invalid value '-1'") && err.contains("--robot-id"), "{err}");
}
