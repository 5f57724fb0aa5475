//! The lab folder `fleet-deploy secure` writes, and the committed examples in
//! `deploy/zenoh/` (what a lab's router and clients look like, without secrets).

use super::{LabSpec, json5, write_lab};
use protocol::access::Role;
use protocol::keys::KeySpace;
use protocol::{CameraId, RobotId};
use std::path::{Path, PathBuf};

fn spec(router: &str) -> LabSpec {
    LabSpec {
        keys: KeySpace::default(),
        robots: vec![RobotId(0), RobotId(1)],
        cameras: vec![CameraId(0)],
        router: router.into(),
        listen: router.replace("192.168.1.10", "0.0.0.0"),
        names: vec!["localhost".into(), "127.0.0.1".into()],
        valid_days: 365,
        simulator: true,
    }
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("fleet-deploy-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// JSON of a generated JSON5 file (its `//` header cut off).
fn json_of(text: &str) -> serde_json::Value {
    serde_json::from_str(&text[text.find('{').unwrap()..]).unwrap()
}

fn example(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("zenoh").join(name)
}

/// The examples in `deploy/zenoh/` are what `secure` writes for robots 0–1 and camera 0
/// with the router at `quic/192.168.1.10:7447` and the folder at `/path/to/lab` (passwords
/// shown as `<generated>`), and Zenoh takes both as they are.
#[test]
fn the_committed_examples_are_what_secure_writes_and_zenoh_takes_them() {
    let spec = spec("quic/192.168.1.10:7447");
    let dir = Path::new("/path/to/lab");
    if std::env::var_os("FLEET_BLESS").is_some() {
        let note = "Example only: two robots, one camera, the router at 192.168.1.10, a placeholder\n\
                    folder. Write a lab's own files with `fleet-deploy secure` (docs/security.md).\n\
                    Checked against the generator by the deploy crate's tests (FLEET_BLESS=1 rewrites it).";
        let router =
            json5(&format!("The router's Zenoh configuration.\n{note}"), &spec.router_config(dir));
        std::fs::write(example("router.example.json5"), router).unwrap();
        let client = spec.client_config(
            "<generated: ca.pem in base64>",
            Role::Robot(RobotId(1)),
            "<generated>",
        );
        let client =
            json5(&format!("One identity's Zenoh configuration (robot-1).\n{note}"), &client);
        std::fs::write(example("robot-1.example.json5"), client).unwrap();
    }
    let router = std::fs::read_to_string(example("router.example.json5")).unwrap();
    assert_eq!(
        json_of(&router),
        spec.router_config(dir),
        "regenerate deploy/zenoh/router.example.json5"
    );
    let client = std::fs::read_to_string(example("robot-1.example.json5")).unwrap();
    assert_eq!(
        json_of(&client),
        spec.client_config("<generated: ca.pem in base64>", Role::Robot(RobotId(1)), "<generated>"),
        "regenerate deploy/zenoh/robot-1.example.json5"
    );
    for file in ["router.example.json5", "robot-1.example.json5"] {
        zenoh::Config::from_file(example(file)).unwrap_or_else(|e| panic!("{file}: {e}"));
    }
    assert!(router.contains("\"default_permission\": \"deny\""));
}

#[test]
fn a_lab_folder_holds_one_identity_per_process_with_its_secrets_private() {
    let dir = scratch("folder");
    let written = write_lab(&spec("quic/127.0.0.1:7447"), &dir, false).unwrap();
    let users: Vec<String> = written.identities.iter().map(|(r, _)| r.username()).collect();
    assert_eq!(
        users,
        [
            "robot-0",
            "robot-1",
            "agent-0",
            "agent-1",
            "coordinator",
            "camera-0",
            "simulator",
            "operator",
            "bridge"
        ]
    );
    let dictionary = std::fs::read_to_string(dir.join("users.txt")).unwrap();
    let mut passwords = std::collections::BTreeSet::new();
    for (role, file) in &written.identities {
        let config = json_of(&std::fs::read_to_string(file).unwrap());
        let auth = &config["transport"]["auth"]["usrpwd"];
        assert_eq!(auth["user"], role.username().as_str());
        let pw = auth["password"].as_str().unwrap();
        assert_eq!(pw.len(), 32, "128 bits as hex");
        assert!(dictionary.contains(&format!("{}:{pw}\n", role.username())));
        passwords.insert(pw.to_string());
        zenoh::Config::from_file(file).unwrap();
    }
    assert_eq!(passwords.len(), written.identities.len(), "every identity has its own password");
    // Each identity's file carries the lab's CA: copied alone to a robot's computer it works.
    let ca = std::fs::read_to_string(dir.join("ca.pem")).unwrap();
    let robot0 = json_of(&std::fs::read_to_string(dir.join("robot-0.json5")).unwrap());
    assert_eq!(
        robot0["transport"]["link"]["tls"]["root_ca_certificate_base64"],
        super::base64(&ca).as_str()
    );
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = |f: &str| std::fs::metadata(dir.join(f)).unwrap().permissions().mode() & 0o777;
        for secret in [
            "router.key",
            "users.txt",
            "robot-0.json5",
            "operator.json5",
            "router.json5",
            "bridge.json5",
            super::MQTT_USERS,
        ] {
            assert_eq!(mode(secret), 0o600, "{secret}");
        }
        assert_eq!(mode("ca.pem"), 0o644);
        assert_eq!(mode(""), 0o700, "the folder");
    }
    zenoh::Config::from_file(dir.join("router.json5")).unwrap();
    for pem in ["ca.pem", "router.pem", "router.key"] {
        assert!(std::fs::read_to_string(dir.join(pem)).unwrap().starts_with("-----BEGIN"), "{pem}");
    }
    // A second lab in the same folder is refused; --force writes new credentials.
    let again = write_lab(&spec("quic/127.0.0.1:7447"), &dir, false).unwrap_err();
    assert!(again.to_string().contains("not empty"), "{again}");
    write_lab(&spec("quic/127.0.0.1:7447"), &dir, true).unwrap();
    assert_ne!(std::fs::read_to_string(dir.join("users.txt")).unwrap(), dictionary);
    // --force with other robots: the identities left out are gone, not left working.
    let mut other = spec("quic/127.0.0.1:7447");
    other.robots = vec![RobotId(5)];
    other.simulator = false;
    write_lab(&other, &dir, true).unwrap();
    assert!(!dir.join("robot-0.json5").exists() && !dir.join("simulator.json5").exists());
    assert!(dir.join("robot-5.json5").exists());
    let _ = std::fs::remove_dir_all(&dir);
    // --force never clears a folder it did not write.
    let foreign = scratch("foreign");
    std::fs::create_dir_all(&foreign).unwrap();
    std::fs::write(foreign.join("notes.txt"), "mine").unwrap();
    let e = write_lab(&spec("quic/127.0.0.1:7447"), &foreign, true).unwrap_err();
    assert!(e.to_string().contains("not written by fleet-deploy"), "{e}");
    assert!(foreign.join("notes.txt").exists());
    let _ = std::fs::remove_dir_all(&foreign);
}

#[cfg(unix)]
#[test]
fn a_symlink_planted_in_a_lab_folder_is_replaced_not_written_through() {
    let dir = scratch("symlink");
    write_lab(&spec("quic/127.0.0.1:7447"), &dir, false).unwrap();
    let victim = scratch("symlink-victim");
    std::fs::create_dir_all(&victim).unwrap();
    std::fs::write(victim.join("victim.txt"), "untouched").unwrap();
    std::fs::remove_file(dir.join("users.txt")).unwrap();
    std::os::unix::fs::symlink(victim.join("victim.txt"), dir.join("users.txt")).unwrap();
    write_lab(&spec("quic/127.0.0.1:7447"), &dir, true).unwrap();
    assert_eq!(std::fs::read_to_string(victim.join("victim.txt")).unwrap(), "untouched");
    assert!(!std::fs::symlink_metadata(dir.join("users.txt")).unwrap().file_type().is_symlink());
    let _ = std::fs::remove_dir_all(&dir);
    let _ = std::fs::remove_dir_all(&victim);
}

#[test]
fn a_tcp_lab_has_no_certificates_and_bad_routers_are_named() {
    let dir = scratch("tcp");
    write_lab(&spec("tcp/127.0.0.1:7447"), &dir, false).unwrap();
    assert!(!dir.join("ca.pem").exists());
    let router = json_of(&std::fs::read_to_string(dir.join("router.json5")).unwrap());
    assert!(router["transport"]["link"].get("tls").is_none());
    assert_eq!(router["access_control"]["enabled"], true);
    let _ = std::fs::remove_dir_all(&dir);
    for bad in
        ["udp/127.0.0.1:7447", "tls/127.0.0.1", "tls/:7447", "127.0.0.1:7447", "quic/[::1]:7447"]
    {
        let e = write_lab(&spec(bad), &scratch("bad"), false).unwrap_err();
        assert!(e.to_string().contains(bad), "{e}");
    }
    let mut none = spec("quic/127.0.0.1:7447");
    none.robots.clear();
    assert!(
        write_lab(&none, &scratch("none"), false).unwrap_err().to_string().contains("--robots")
    );
}
