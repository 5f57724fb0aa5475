//! The key table: round trips, MQTT validity, and the workspace-wide rule that no key
//! expression is written outside `protocol/src/keys.rs`.
#![allow(clippy::unwrap_used)]

use protocol::keys::{CHUNKS, KeySpace, RobotTopic, Topic};
use protocol::{CameraId, MarkerId, RobotId};
use std::path::{Path, PathBuf};

fn every_topic() -> Vec<Topic> {
    Topic::all(RobotId(65535), CameraId(0), MarkerId(17)).to_vec()
}

#[test]
fn parse_inverts_key_for_every_topic_and_root() {
    for root in ["fleet", "lab1/fleet", "a.b-c_d"] {
        let keys = KeySpace::new(root).unwrap();
        for topic in every_topic() {
            let key = keys.key(topic);
            assert!(key.starts_with(root));
            assert_eq!(keys.parse(&key), Some(topic), "{key}");
        }
    }
}

#[test]
fn foreign_and_non_canonical_keys_do_not_parse() {
    let keys = KeySpace::default();
    for key in [
        "other/robot/1/scan",
        "fleet/robot/01/scan",
        "fleet/robot/-1/scan",
        "fleet/robot/70000/scan",
        "fleet/robot/1/unknown",
        "fleet/robot/1/scan/extra",
        "fleet/agent/1/scan",
        "fleet",
        "fleetx/control",
    ] {
        assert_eq!(keys.parse(key), None, "{key}");
    }
}

#[test]
fn bad_roots_are_rejected() {
    for root in ["", "a//b", "fleet/*", "fleet/**", "fl$eet", "a/#", "a+b", "x?"] {
        assert!(KeySpace::new(root).is_err(), "{root:?}");
    }
}

#[test]
fn concrete_keys_are_valid_mqtt_topics() {
    let keys = KeySpace::default();
    for topic in every_topic() {
        let key = keys.key(topic);
        assert!(!key.contains(['+', '#', '*', '$', '?']), "{key}");
        if let Some(t) = keys.mqtt_topic(topic) {
            assert_eq!(format!("{}/{t}", keys.root()), key);
            assert!(!t.starts_with('/') && !t.is_empty());
        }
    }
    assert!(keys.mqtt_topic(Topic::LocalMap(RobotId(1))).is_none(), "agent keys stay off MQTT");
}

#[test]
fn wildcards_match_the_concrete_keys() {
    let keys = KeySpace::default();
    let pattern = keys.all_robots(RobotTopic::Scan);
    assert_eq!(pattern, "fleet/robot/*/scan");
    assert_eq!(keys.all_marker_poses(), "fleet/camera/*/marker/*");
    assert_eq!(keys.everything(), "fleet/**");
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    // A folder that vanishes while we walk (a temporary one of another process) is
    // skipped; any other failure would silently shrink the search, so it is an error.
    let entries = match std::fs::read_dir(dir) {
        Ok(entries) => entries,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return,
        Err(e) => panic!("cannot list {}: {e}", dir.display()),
    };
    for entry in entries.flatten() {
        let path = entry.path();
        let name = entry.file_name();
        let name = name.to_string_lossy();
        if path.is_dir() {
            if !(name.starts_with('.') || name == "target") {
                rust_files(&path, out);
            }
        } else if name.ends_with(".rs") {
            out.push(path);
        }
    }
}

/// String literals of a Rust source, roughly (enough to find key expressions).
fn string_literals(src: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut chars = src.chars().peekable();
    while let Some(c) = chars.next() {
        match c {
            '/' if chars.peek() == Some(&'/') => {
                // comment: skip to end of line (doc tables may mention keys)
                for c in chars.by_ref() {
                    if c == '\n' {
                        break;
                    }
                }
            }
            '\'' => {
                // char literal or lifetime: skip a short char literal like '"'
                let mut look = chars.clone();
                if let (Some(a), Some(b)) = (look.next(), look.next())
                    && (b == '\'' || (a == '\\' && look.next() == Some('\'')))
                {
                    chars = look;
                }
            }
            '"' => {
                let mut lit = String::new();
                while let Some(c) = chars.next() {
                    match c {
                        '\\' => {
                            chars.next();
                        }
                        '"' => break,
                        c => lit.push(c),
                    }
                }
                out.push(lit);
            }
            _ => {}
        }
    }
    out
}

fn looks_like_key(lit: &str) -> bool {
    // Absolute file paths (`/proc/self/status`) are not key expressions.
    if lit.starts_with('/') {
        return false;
    }
    let parts: Vec<&str> = lit.split('/').collect();
    parts.len() >= 2 && parts.iter().any(|p| CHUNKS.contains(p))
}

#[test]
fn no_key_expression_outside_the_keys_module() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    let keys_rs = root.join("protocol/src/keys.rs");
    let this = root.join("protocol/tests/keys.rs");
    // Rerun entity paths (`world/map/solid`) are a namespace of their own with the same
    // one-file rule: they live only in viz's entity table.
    let entities_rs = root.join("viz/src/entities.rs");
    let mut files = Vec::new();
    rust_files(root, &mut files);
    assert!(files.len() > 5, "found only {} .rs files under {}", files.len(), root.display());
    let mut offenders = Vec::new();
    for file in files.iter().filter(|f| **f != keys_rs && **f != this && **f != entities_rs) {
        let src = std::fs::read_to_string(file).unwrap();
        for lit in string_literals(&src) {
            if looks_like_key(&lit) {
                offenders.push(format!("{}: {lit:?}", file.display()));
            }
        }
    }
    assert!(
        offenders.is_empty(),
        "key expressions outside protocol::keys:\n{}",
        offenders.join("\n")
    );
}

#[test]
fn the_key_finder_finds_keys() {
    let src = "let a = \"fleet/robot/1/scan\"; // \"robot/x\"\nlet b = '\"'; let c = \"x/y\";";
    let found: Vec<_> = string_literals(src).into_iter().filter(|l| looks_like_key(l)).collect();
    assert_eq!(found, ["fleet/robot/1/scan"]);
}
