//! The documented default configuration file is the code's default, key for key.
#![allow(clippy::unwrap_used)]

use serde::Deserialize;
use shared_map::nbv::NbvConfig;
use shared_map::{MergeConfig, ScanConfig};

#[derive(Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
struct File {
    scan: ScanConfig,
    merge: MergeConfig,
    nbv: NbvConfig,
}

const DEFAULT: &str = include_str!("../config/default.toml");

#[test]
fn default_file_parses_to_the_code_defaults() {
    let file: File = toml::from_str(DEFAULT).unwrap();
    assert_eq!(
        file,
        File {
            scan: ScanConfig::default(),
            merge: MergeConfig::default(),
            nbv: NbvConfig::default(),
        }
    );
}

#[test]
fn every_key_is_documented_in_the_default_file() {
    // Serialise the code defaults and find each key (set or commented out) in the file.
    let scan = toml::to_string(&ScanConfig {
        range_trust_m: Some(0.8),
        polyline: Some(Default::default()),
        ..ScanConfig::default()
    })
    .unwrap();
    let merge = toml::to_string(&MergeConfig::default()).unwrap();
    let nbv = toml::to_string(&NbvConfig::default()).unwrap();
    for line in scan.lines().chain(merge.lines()).chain(nbv.lines()) {
        let Some((key, _)) = line.split_once(" = ") else { continue };
        let documented = DEFAULT.lines().any(|l| {
            let l = l.trim_start_matches('#').trim();
            l.starts_with(&format!("{key} ="))
        });
        assert!(documented, "key `{key}` is not in config/default.toml");
    }
}

#[test]
fn unknown_keys_are_rejected() {
    let bad = DEFAULT.replace("max_gap_m = 0.15", "max_gap_m = 0.15\nmax_gapp_m = 1.0");
    let err = toml::from_str::<File>(&bad).unwrap_err();
    assert!(err.to_string().contains("max_gapp_m"), "{err}");
}
