//! `fleet-deploy` as a lab user runs it: what it writes, and how it refuses bad input.
//!
//! Being an integration test of this package also makes `cargo test --workspace` build the
//! `fleet-deploy` binary, which the system tests (`tests/tests/system.rs`) start.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn fleet_deploy(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_fleet-deploy"))
        .args(args)
        .env("RUST_BACKTRACE", "0")
        .env_remove("RUST_LOG")
        .output()
        .unwrap()
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("fleet-deploy-cli-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn text(out: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr))
}

/// Fails with a message that names `flag` and says what was expected; no panic, no backtrace.
fn refused(args: &[&str], flag: &str, expected: &str) {
    let out = fleet_deploy(args);
    let all = text(&out);
    // 1: refused by fleet-deploy; 2: refused by the argument parser.
    assert!(matches!(out.status.code(), Some(1 | 2)), "{args:?} ended {:?}: {all}", out.status);
    assert!(all.contains(flag) && all.contains(expected), "{args:?}: {all}");
    assert!(!all.contains("panicked") && !all.contains("RUST_BACKTRACE"), "{args:?}: {all}");
}

#[test]
fn help_names_both_commands() {
    let out = fleet_deploy(&["--help"]);
    assert!(out.status.success());
    let help = text(&out);
    assert!(help.contains("secure") && help.contains("router"), "{help}");
}

#[test]
fn secure_writes_a_lab_and_says_how_to_start_it() {
    let dir = scratch("ok");
    let out = fleet_deploy(&["secure", "--robots", "0..2", "--out", dir.to_str().unwrap()]);
    let all = text(&out);
    assert!(out.status.success(), "{all}");
    for file in ["router.json5", "coordinator.json5", "agent-0.json5", "robot-1.json5", "ca.pem"] {
        assert!(dir.join(file).is_file(), "{file} missing: {all}");
    }
    assert!(!dir.join("agent-2.json5").exists(), "0..2 is robots 0 and 1");
    let router = format!("fleet-deploy router --config {}/router.json5", dir.display());
    assert!(all.contains(&router), "{all}");
    // A second run would replace every password: refused without --force.
    let again = fleet_deploy(&["secure", "--robots", "0..2", "--out", dir.to_str().unwrap()]);
    assert!(!again.status.success(), "{}", text(&again));
    assert!(text(&again).contains("--force"), "{}", text(&again));
    let forced =
        fleet_deploy(&["secure", "--robots", "0..1", "--out", dir.to_str().unwrap(), "--force"]);
    assert!(forced.status.success(), "{}", text(&forced));
    assert!(!dir.join("agent-1.json5").exists(), "--force keeps a left-out identity");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn secure_refuses_bad_input_with_the_flag_named() {
    let dir = scratch("bad");
    let out = dir.to_str().unwrap();
    refused(&["secure", "--robots", "two", "--out", out], "--robots", "");
    refused(&["secure", "--robots", "0..2", "--cameras", "x", "--out", out], "--cameras", "");
    refused(
        &["secure", "--robots", "0..2", "--router", "192.168.1.10:7447", "--out", out],
        "--router",
        "quic/HOST:PORT",
    );
    refused(
        &["secure", "--robots", "0..2", "--listen", "tcp/0.0.0.0:7447", "--out", out],
        "--listen",
        "quic/",
    );
    refused(
        &["secure", "--robots", "0..2", "--router", "quic/[::1]:7447", "--out", out],
        "--router",
        "host name",
    );
    refused(&["secure", "--robots", "0..2", "--root", "a/*", "--out", out], "--root", "");
    refused(&["secure", "--robots", "0..2", "--valid-days", "0", "--out", out], "--valid-days", "");
    assert!(!dir.exists(), "a refused run wrote {}", dir.display());
    // A folder that is not a lab folder is never overwritten, not even with --force.
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("notes.txt"), "mine").unwrap();
    let forced = fleet_deploy(&["secure", "--robots", "0..1", "--out", out, "--force"]);
    assert!(!forced.status.success(), "{}", text(&forced));
    assert_eq!(std::fs::read_to_string(dir.join("notes.txt")).unwrap(), "mine");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn router_refuses_a_missing_or_client_config() {
    refused(&["router", "--config", "/nonexistent/router.json5"], "--config", "no such file");
    let dir = scratch("router");
    let out = fleet_deploy(&["secure", "--robots", "0", "--out", dir.to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out));
    let client = dir.join("agent-0.json5");
    refused(&["router", "--config", path(&client)], "--config", "not \"router\"");
    std::fs::remove_dir_all(&dir).unwrap();
}

fn path(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn fleet_bridge(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_fleet-bridge"))
        .args(args)
        .env("RUST_BACKTRACE", "0")
        .env_remove("RUST_LOG")
        .output()
        .unwrap()
}

/// Fails (exit 1 or 2) with a message containing every one of `expected`; no panic.
fn bridge_refused(args: &[&str], expected: &[&str]) {
    let out = fleet_bridge(args);
    let all = text(&out);
    assert!(matches!(out.status.code(), Some(1 | 2)), "{args:?} ended {:?}: {all}", out.status);
    for e in expected {
        assert!(all.contains(e), "{args:?}: no `{e}` in: {all}");
    }
    assert!(!all.contains("panicked") && !all.contains("RUST_BACKTRACE"), "{args:?}: {all}");
}

#[test]
fn the_bridge_prints_its_documented_config_and_starts_from_it() {
    let out = fleet_bridge(&["--print-config"]);
    assert!(out.status.success(), "{}", text(&out));
    let printed = String::from_utf8(out.stdout).unwrap();
    assert_eq!(printed, deploy::bridge_config::DEFAULT_FILE);
    let help = text(&fleet_bridge(&["--help"]));
    for flag in ["--config", "--users", "--mqtt-listen", "--robots", "--zenoh-config", "--tls-key"]
    {
        assert!(help.contains(flag), "{flag}: {help}");
    }
}

#[test]
fn the_bridge_refuses_bad_files_and_values_naming_them() {
    let dir = scratch("bridge");
    std::fs::create_dir_all(&dir).unwrap();
    let missing = dir.join("nope.txt");
    bridge_refused(&["--users", path(&missing)], &["users file", "nope.txt", "cannot read"]);
    let bad_users = dir.join("bad-users.txt");
    std::fs::write(&bad_users, "robot-0:pw\nrobot-1\n").unwrap();
    bridge_refused(&["--users", path(&bad_users)], &["bad-users.txt", "line 2", "user:password"]);
    let empty = dir.join("empty.txt");
    std::fs::write(&empty, "# nobody\n").unwrap();
    bridge_refused(&["--users", path(&empty)], &["no users"]);
    let cfg = dir.join("bridge.toml");
    std::fs::write(&cfg, "[mqtt]\nport = 1883\n").unwrap();
    bridge_refused(&["--config", path(&cfg)], &["bridge.toml", "port"]);
    std::fs::write(&cfg, "[mqtt]\nqueue_per_client = 0\n").unwrap();
    bridge_refused(&["--config", path(&cfg)], &["mqtt.queue_per_client"]);
    bridge_refused(&["--config", path(&missing)], &["nope.txt"]);
    let users = dir.join("users.txt");
    std::fs::write(&users, "robot-0:pw\n").unwrap();
    bridge_refused(&["--users", path(&users), "--robots", "3..1"], &["fleet.robots", "3..1"]);
    bridge_refused(&["--users", path(&users), "--root", "a//b"], &["fleet.root"]);
    bridge_refused(
        &["--users", path(&users), "--connect", "tcp/127.0.0.1"],
        &["--connect", "port"],
    );
    bridge_refused(&["--users", path(&users), "--tls-certificate", "c.pem"], &["--tls-key"]);
    let no_cert = ["--users", path(&users), "--tls-certificate", "none.pem", "--tls-key", "k.pem"];
    bridge_refused(&no_cert, &["mqtt.tls.certificate", "none.pem"]);
    // The MQTT port taken (by a listener of this test).
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = format!("127.0.0.1:{}", taken.local_addr().unwrap().port());
    bridge_refused(&["--users", path(&users), "--mqtt-listen", &port], &["mqtt.listen", &port]);
    // A lab's file of another identity.
    let lab = scratch("bridge-lab");
    let out = fleet_deploy(&[
        "secure",
        "--robots",
        "0..1",
        "--router",
        "tcp/127.0.0.1:7447",
        "--out",
        path(&lab),
    ]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(text(&out).contains("fleet-bridge --zenoh-config"), "{}", text(&out));
    let mqtt_users = lab.join(deploy::lab::MQTT_USERS);
    let logins = std::fs::read_to_string(&mqtt_users).unwrap();
    assert!(logins.contains("robot-0:") && logins.contains("viewer:"), "{logins}");
    let robot_file = lab.join("robot-0.json5");
    let wrong = ["--users", path(&mqtt_users), "--zenoh-config", path(&robot_file)];
    bridge_refused(&wrong, &["robot-0", "bridge"]);
    assert!(lab.join("bridge.json5").is_file());
}
