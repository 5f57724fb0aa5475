//! Robots over MQTT: `fleet-bridge` between virtual robots (`sim-fleet --bus mqtt`, one
//! MQTT connection per robot, as the ESP32 keeps) and the Zenoh fleet; Debian's
//! `mosquitto_sub` and `mosquitto_pub` as the outside MQTT clients.

use super::*;
use protocol::codec;
use protocol::keys::{KeySpace, Topic};
use protocol::{Control, RobotId, Scan};
use std::collections::BTreeMap;

/// The fleet's MQTT tools from Debian's `mosquitto-clients` (the test command installs it).
fn mosquitto(tool: &str) -> Command {
    let found = Command::new(tool).arg("--help").output().is_ok();
    assert!(found, "{tool} not found: apt-get install mosquitto-clients (scripts/test.sh does)");
    Command::new(tool)
}

/// A bridge started by the test: its MQTT port, Zenoh endpoint, users and process.
struct Bridge {
    mqtt_port: u16,
    zenoh: String,
    users: PathBuf,
    proc: Proc,
}

fn start_bridge(dir: &Path, root: &str, robots: &str) -> Bridge {
    let users = dir.join("mqtt-users.txt");
    std::fs::write(&users, "robot-0:pw-zero\nrobot-1:pw-one\nviewer:pw-view\n").unwrap();
    let (mqtt_port, zenoh_port) = (free_port(), free_port());
    let zenoh = format!("tcp/127.0.0.1:{zenoh_port}");
    let mut cmd = Command::new(bin("fleet-bridge"));
    cmd.args(["--mqtt-listen", &format!("127.0.0.1:{mqtt_port}"), "--robots", robots]);
    cmd.arg("--users").arg(&users);
    cmd.args(["--listen", &zenoh, "--no-multicast", "--root", root]);
    let proc = Proc::spawn("fleet-bridge", &mut cmd, dir);
    wait_for_port(mqtt_port);
    Bridge { mqtt_port, zenoh, users, proc }
}

/// Waits (at most 30 s) until something listens on loopback `port` (the bridge's MQTT).
fn wait_for_port(port: u16) {
    let since = Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(since.elapsed() < Duration::from_secs(30), "fleet-bridge did not come up");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// A valid scan of robot 0: one bearing with `samples`.
fn scan_of_robot_0(samples: Vec<protocol::RangeSample>) -> Scan {
    Scan {
        robot: RobotId(0),
        seq: 0,
        boot: 1,
        stamp: protocol::Timestamp { micros: 1_000_000 },
        pose: protocol::Pose2 { x_m: 1.0, y_m: 1.0, heading_rad: 0.0 },
        sensor: protocol::SensorParams { range_min_m: 0.03, range_max_m: 2.0 },
        bearings: vec![protocol::BearingSamples { bearing_rad: 0.0, samples }],
    }
}

/// Stops the bridge (SIGINT) and returns its last counters line as name → value.
fn stop_bridge(b: Bridge, dir: &Path) -> BTreeMap<String, u64> {
    signal(b.proc.child.id(), "INT");
    let (ok, _) = b.proc.finish(Duration::from_secs(20));
    let log = std::fs::read_to_string(dir.join("fleet-bridge.log")).unwrap();
    assert!(ok, "fleet-bridge did not stop cleanly:\n{log}");
    counters_of(&log)
}

fn counters_of(log: &str) -> BTreeMap<String, u64> {
    let line = log.lines().rev().find(|l| l.contains("bridge counters:")).unwrap_or_default();
    let pairs = line.split("bridge counters:").nth(1).unwrap_or_default();
    pairs
        .split_whitespace()
        .filter_map(|kv| kv.split_once('='))
        .filter_map(|(k, v)| Some((k.to_string(), v.parse().ok()?)))
        .collect()
}

/// `sim-fleet run --bus mqtt --processes` against an external bridge.
fn mqtt_sim(world: &str, root: &str, b: &Bridge, dir: &Path) -> Command {
    let mut cmd = Command::new(bin("sim-fleet"));
    cmd.args(["run", "--world", world, "--agents", "2", "--seed", "1"]);
    cmd.args(["--bus", "mqtt", "--processes", "--no-multicast", "--root", root]);
    cmd.args(["--bridge", &format!("127.0.0.1:{}", b.mqtt_port)]);
    cmd.arg("--mqtt-users").arg(&b.users);
    cmd.args(["--connect", &b.zenoh, "--listen", &format!("tcp/127.0.0.1:{}", free_port())]);
    cmd.args(["--max-sim-time", "40000", "--rerun", "off"]);
    cmd.arg("--bin-dir").arg(bin_dir()).arg("--log-dir").arg(dir.join("logs"));
    cmd.arg("--report").arg(dir.join("report.json"));
    cmd
}

/// The documented framing, read back from `mosquitto_sub -F '%t %x'` lines: topic
/// `robot/<n>/scan`, payload the fleet codec's frame of a `Scan` of robot n.
fn scans_seen(out: &str, keys: &KeySpace) -> BTreeMap<RobotId, usize> {
    let mut seen = BTreeMap::new();
    for line in out.lines().filter(|l| !l.trim().is_empty()) {
        let (topic, hex) = line.split_once(' ').unwrap_or_else(|| panic!("line {line:?}"));
        let bytes: Vec<u8> = (0..hex.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&hex[i..i + 2], 16).unwrap())
            .collect();
        let scan: Scan = codec::decode(&bytes).unwrap_or_else(|e| panic!("{topic}: {e}"));
        assert_eq!(keys.mqtt_topic(Topic::Scan(scan.robot)).as_deref(), Some(topic), "{line}");
        *seen.entry(scan.robot).or_insert(0) += 1;
    }
    seen
}

/// Two virtual robots explore arena and then two-rooms to completion over MQTT through
/// one `fleet-bridge`; `mosquitto_sub` (MQTT 5), logged in as the viewer, sees every
/// robot's scans on `robot/<n>/scan`, each payload a whole `Scan` frame of that robot.
#[test]
fn virtual_robots_over_mqtt_explore_arena_and_two_rooms_and_mosquitto_sub_sees_their_scans() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    let dir = scratch("mqtt-explore");
    let root = "mqtt-explore/fleet";
    let keys = KeySpace::new(root).unwrap();
    let b = start_bridge(&dir, root, "0..2");
    let mut sub = mosquitto("mosquitto_sub");
    sub.args(["-h", "127.0.0.1", "-p", &b.mqtt_port.to_string(), "-u", "viewer", "-P", "pw-view"]);
    let every_scan = keys.mqtt_topic(Topic::Scan(RobotId(0))).unwrap().replace("/0/", "/+/");
    // An MQTT 5 client (the ESP32's `rust-mqtt` speaks MQTT 5 only); the robots speak 3.1.1.
    sub.args(["-V", "mqttv5", "-t", &every_scan, "-F", "%t %x", "-q", "1"]);
    // Its output to a file: a pipe nobody reads until the end would fill and stall it.
    let out_file = dir.join("mosquitto_sub.out");
    sub.stdout(std::fs::File::create(&out_file).unwrap()).stderr(Stdio::null());
    let viewer = Proc { name: "mosquitto_sub".into(), child: sub.spawn().unwrap() };
    std::thread::sleep(Duration::from_millis(500));
    let mut total_scans = 0;
    for world in ["arena", "two-rooms"] {
        let run = dir.join(world);
        std::fs::create_dir_all(&run).unwrap();
        let sim = Proc::spawn("sim-fleet", &mut mqtt_sim(world, root, &b, &run), &run);
        finish_sim(sim, &run);
        let r = report(&run.join("report.json"));
        assert_explored(&r);
        assert_eq!(r["bus"]["mqtt_connects"], 2, "{:#}", r["bus"]);
        assert_eq!(r["bus"]["mqtt_disconnects"], 0, "{:#}", r["bus"]);
        total_scans += r["scans"].as_u64().unwrap();
    }
    std::thread::sleep(Duration::from_millis(500));
    signal(viewer.child.id(), "INT");
    viewer.finish(Duration::from_secs(10));
    let out = std::fs::read_to_string(&out_file).unwrap();
    let seen = scans_seen(&out, &keys);
    assert_eq!(seen.keys().copied().collect::<Vec<_>>(), vec![RobotId(0), RobotId(1)], "{out}");
    // Every scan of both runs, and the re-sent ones of none (no reconnect happened).
    assert_eq!(seen.values().sum::<usize>() as u64, total_scans, "{seen:?}");
    let counters = stop_bridge(b, &dir);
    assert!(counters["forwarded"] > total_scans, "{counters:?}");
    assert!(counters["delivered"] >= total_scans, "{counters:?}");
    let refused: Vec<_> = counters.keys().filter(|k| k.starts_with("refused.")).collect();
    assert!(refused.is_empty(), "{counters:?}");
}

/// During a run: a client without the password, robot 1's login publishing a path for
/// robot 0 and a `control` Reset (a valid one), and a malformed scan. Each is refused and
/// counted by reason; nothing of it reaches Zenoh; the fleet completes.
#[test]
fn the_bridge_refuses_strangers_and_a_robot_speaking_for_another_and_the_fleet_goes_on() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    let dir = scratch("mqtt-hostile");
    let root = "mqtt-hostile/fleet";
    let keys = KeySpace::new(root).unwrap();
    let b = start_bridge(&dir, root, "0..2");
    // A Zenoh observer: no Reset and no path from the attacker may appear.
    let (rt, session) = test_session(&b.zenoh, root);
    let resets = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
    let forged_paths = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
    let _control = {
        let resets = resets.clone();
        rt.block_on(bus::subscribe(&session, &keys.key(Topic::Control), move |m| {
            if let Ok(Control::Reset) = codec::decode::<Control>(&m.payload) {
                resets.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            }
        }))
        .unwrap()
    };
    let _paths = {
        let forged = forged_paths.clone();
        rt.block_on(bus::subscribe(&session, &keys.key(Topic::RobotPath(RobotId(0))), move |m| {
            if m.payload == b"forged" {
                forged.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            }
        }))
        .unwrap()
    };
    let run = dir.join("run");
    std::fs::create_dir_all(&run).unwrap();
    let sim = Proc::spawn("sim-fleet", &mut mqtt_sim("two-rooms", root, &b, &run), &run);
    // Once the robots are connected and exploring.
    let since = Instant::now();
    loop {
        let log = std::fs::read_to_string(dir.join("fleet-bridge.log")).unwrap_or_default();
        if log.matches("MQTT client connected").count() >= 2 {
            break;
        }
        assert!(since.elapsed() < Duration::from_secs(60), "robots did not connect:\n{log}");
        std::thread::sleep(Duration::from_millis(100));
    }
    std::thread::sleep(Duration::from_millis(500));
    let reset = dir.join("reset.bin");
    std::fs::write(&reset, codec::encode(&Control::Reset).unwrap()).unwrap();
    let port = b.mqtt_port.to_string();
    let publish = |user: &str, password: &str, topic: &str, payload: &[&str]| {
        let mut cmd = mosquitto("mosquitto_pub");
        cmd.args(["-h", "127.0.0.1", "-p", &port, "-u", user, "-P", password, "-q", "1"]);
        cmd.args(["-i", "attacker", "-t", topic]).args(payload);
        cmd.output().unwrap()
    };
    let scan1 = keys.mqtt_topic(Topic::Scan(RobotId(1))).unwrap();
    let stranger = publish("robot-1", "guess", &scan1, &["-m", "x"]);
    assert!(!stranger.status.success(), "a wrong password was let in");
    let nobody = mosquitto("mosquitto_pub")
        .args(["-h", "127.0.0.1", "-p", &port, "-t", "control", "-m", "x"])
        .output()
        .unwrap();
    assert!(!nobody.status.success(), "a client without a login was let in");
    let path0 = keys.mqtt_topic(Topic::RobotPath(RobotId(0))).unwrap();
    let control = keys.mqtt_topic(Topic::Control).unwrap();
    for _ in 0..3 {
        publish("robot-1", "pw-one", &path0, &["-m", "forged"]);
        publish("robot-1", "pw-one", &control, &["-f", reset.to_str().unwrap()]);
        publish("robot-1", "pw-one", &scan1, &["-m", "not a scan"]);
    }
    finish_sim(sim, &run);
    let r = report(&run.join("report.json"));
    assert_explored(&r);
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(resets.load(std::sync::atomic::Ordering::Relaxed), 0, "a Reset got through");
    assert_eq!(
        forged_paths.load(std::sync::atomic::Ordering::Relaxed),
        0,
        "a forged path got through"
    );
    let counters = stop_bridge(b, &dir);
    assert_eq!(counters.get("refused.login").copied(), Some(2), "{counters:?}");
    assert_eq!(counters.get("refused.publish_other_robot").copied(), Some(3), "{counters:?}");
    assert_eq!(counters.get("refused.publish_not_allowed").copied(), Some(3), "{counters:?}");
    assert_eq!(counters.get("refused.malformed_payload").copied(), Some(3), "{counters:?}");
    // The attacker's logins as robot 1 pushed the virtual robot 1 off; it came back.
    assert!(r["bus"]["mqtt_connects"].as_u64().unwrap() >= 3, "{:#}", r["bus"]);
}

/// The bridge is killed (`kill -9`) and started again mid-run: both virtual robots
/// reconnect, re-send their newest scan and status, and the run completes.
#[test]
fn the_bridge_restarts_mid_run_and_both_robots_reconnect_and_finish() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    let dir = scratch("mqtt-restart");
    let mut cmd = Command::new(bin("sim-fleet"));
    cmd.args(["run", "--world", "two-rooms", "--agents", "2", "--seed", "2"]);
    cmd.args(["--bus", "mqtt", "--processes", "--no-multicast", "--root", "mqtt-restart/fleet"]);
    cmd.args(["--listen", &format!("tcp/127.0.0.1:{}", free_port())]);
    cmd.args(["--restart-bridge-at", "800", "--max-sim-time", "40000", "--rerun", "off"]);
    cmd.arg("--bin-dir").arg(bin_dir()).arg("--log-dir").arg(dir.join("logs"));
    cmd.arg("--report").arg(dir.join("report.json"));
    let sim = Proc::spawn("sim-fleet", &mut cmd, &dir);
    finish_sim(sim, &dir);
    let r = report(&dir.join("report.json"));
    assert_explored(&r);
    assert_eq!(r["bus"]["mqtt_disconnects"], 2, "{:#}", r["bus"]);
    assert_eq!(r["bus"]["mqtt_connects"], 4, "{:#}", r["bus"]);
    let log = std::fs::read_to_string(dir.join("logs").join("fleet-bridge.log")).unwrap();
    assert_eq!(log.matches("fleet-bridge up").count(), 2, "{log}");
    // The restarted bridge served both robots and forwarded their traffic.
    let after = log.rsplit("fleet-bridge up").next().unwrap();
    assert_eq!(after.matches("MQTT client connected").count(), 2, "{after}");
    assert!(counters_of(after)["forwarded"] > 0, "{after}");
}

/// `deploy/systemd/`'s units start our binaries with options those binaries have (a unit
/// naming a flag that was renamed fails only on the lab's machine, at boot).
#[test]
fn the_systemd_units_name_options_the_binaries_have() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/systemd");
    let mut units = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        let text = std::fs::read_to_string(&path).unwrap();
        let exec = text
            .lines()
            .find_map(|l| l.strip_prefix("ExecStart="))
            .unwrap_or_else(|| panic!("{}: no ExecStart", path.display()));
        let words: Vec<&str> = exec.split_whitespace().collect();
        let name = Path::new(words[0]).file_name().unwrap().to_str().unwrap();
        let mut help = Command::new(bin(name));
        // A subcommand (`coordinator run`, `fleet-deploy router`) has its own options.
        if let Some(sub) = words.get(1).filter(|w| !w.starts_with('-')) {
            help.arg(sub);
        }
        let out = help.arg("--help").output().unwrap();
        assert!(out.status.success(), "{}: {name} --help failed", path.display());
        let help = String::from_utf8_lossy(&out.stdout).to_string();
        for flag in words.iter().filter(|w| w.starts_with("--")) {
            assert!(
                help.contains(&format!("{flag} ")) || help.contains(&format!("{flag}\n")),
                "{}: {name} has no {flag}",
                path.display()
            );
        }
        units += 1;
    }
    assert_eq!(units, 4, "router, bridge, coordinator, agent@");
}

/// MQTT over TLS with the lab's certificates: a robot's scan goes in over TLS and a
/// viewer reads it back over TLS, both trusting only the lab's CA; a plain MQTT client on
/// the TLS port gets nowhere (counted).
#[test]
fn mqtt_over_tls_with_the_labs_certificate_carries_a_scan() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    let dir = scratch("mqtt-tls");
    let lab = dir.join("lab");
    let out = Command::new(bin("fleet-deploy"))
        .args(["secure", "--robots", "0..1", "--router", "quic/127.0.0.1:7449", "--out"])
        .arg(&lab)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let logins = std::fs::read_to_string(lab.join("mqtt-users.txt")).unwrap();
    let password = |user: &str| {
        logins
            .lines()
            .find_map(|l| l.strip_prefix(&format!("{user}:")))
            .unwrap_or_else(|| panic!("no {user} in {logins}"))
            .to_string()
    };
    let port = free_port();
    let mut cmd = Command::new(bin("fleet-bridge"));
    cmd.args(["--mqtt-listen", &format!("127.0.0.1:{port}"), "--robots", "0"]);
    cmd.arg("--users").arg(lab.join("mqtt-users.txt"));
    cmd.arg("--tls-certificate").arg(lab.join("router.pem"));
    cmd.arg("--tls-key").arg(lab.join("router.key"));
    cmd.args(["--no-multicast", "--root", "mqtt-tls/fleet"]);
    let bridge = Proc::spawn("fleet-bridge", &mut cmd, &dir);
    wait_for_port(port);
    let keys = KeySpace::new("mqtt-tls/fleet").unwrap();
    let topic = keys.mqtt_topic(Topic::Scan(RobotId(0))).unwrap();
    let tls = |cmd: &mut Command, user: &str| {
        cmd.args(["-h", "localhost", "-p", &port.to_string(), "--cafile"]).arg(lab.join("ca.pem"));
        cmd.args(["-u", user, "-P", &password(user), "-q", "1", "-t", &topic]);
    };
    let mut sub = mosquitto("mosquitto_sub");
    tls(&mut sub, "viewer");
    sub.args(["-C", "1", "-W", "20", "-F", "%x"]);
    let viewer = Proc::spawn("mosquitto_sub", &mut sub, &dir);
    std::thread::sleep(Duration::from_millis(700));
    let scan = scan_of_robot_0(vec![protocol::RangeSample::Mm(500)]);
    let file = dir.join("scan.bin");
    std::fs::write(&file, codec::encode(&scan).unwrap()).unwrap();
    let mut publish = mosquitto("mosquitto_pub");
    tls(&mut publish, "robot-0");
    let sent = publish.arg("-f").arg(&file).output().unwrap();
    assert!(sent.status.success(), "{}", String::from_utf8_lossy(&sent.stderr));
    let (ok, out) = viewer.finish(Duration::from_secs(30));
    assert!(ok, "mosquitto_sub saw nothing over TLS: {out}");
    let got: Vec<u8> = (0..out.trim().len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&out.trim()[i..i + 2], 16).unwrap())
        .collect();
    assert_eq!(codec::decode::<Scan>(&got).unwrap(), scan);
    // Plain MQTT on the TLS port: no session.
    let plain = mosquitto("mosquitto_pub")
        .args([
            "-h",
            "127.0.0.1",
            "-p",
            &port.to_string(),
            "-u",
            "robot-0",
            "-P",
            "x",
            "-t",
            &topic,
            "-m",
            "x",
        ])
        .output()
        .unwrap();
    assert!(!plain.status.success(), "plain MQTT was served on the TLS port");
    let b = Bridge {
        mqtt_port: port,
        zenoh: String::new(),
        users: lab.join("mqtt-users.txt"),
        proc: bridge,
    };
    let counters = stop_bridge(b, &dir);
    assert_eq!(counters.get("forwarded").copied(), Some(1), "{counters:?}");
    // The plain client, and this test's readiness probe (a bare TCP connection).
    assert_eq!(counters.get("refused.tls_handshake").copied(), Some(2), "{counters:?}");
}

/// One raw MQTT packet's bytes.
fn packet(p: &rumqttc::Packet) -> Vec<u8> {
    let mut out = bytes::BytesMut::new();
    p.write(&mut out, usize::MAX).unwrap();
    out.to_vec()
}

fn connect_packet(user: &str, password: &str, keep_alive_s: u16) -> Vec<u8> {
    let mut c = rumqttc::Connect::new(format!("raw-{user}"));
    c.keep_alive = keep_alive_s;
    c.set_login(user, password);
    packet(&rumqttc::Packet::Connect(c))
}

/// What the network-edge review found, each a regression test: idle connections from one
/// address cannot keep robots out, a viewer that stops reading is disconnected instead of
/// holding its connection and queue, a second CONNECT does not put its password in the
/// log, and one SUBSCRIBE with thousands of copies of a filter costs one subscription.
#[test]
fn strangers_idle_connections_a_stalled_viewer_and_subscribe_floods_do_not_hold_the_bridge() {
    use std::io::{Read, Write};
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    let dir = scratch("mqtt-edge");
    let root = "mqtt-edge/fleet";
    let keys = KeySpace::new(root).unwrap();
    let b = start_bridge(&dir, root, "0..2");
    let addr = std::net::SocketAddr::from(([127, 0, 0, 1], b.mqtt_port));
    let port = b.mqtt_port.to_string();
    // 1. A hundred idle connections from 127.0.0.2: eight wait for their CONNECT, the rest
    //    are refused at once, and a robot (from 127.0.0.1) still gets in.
    let strangers: Vec<std::net::TcpStream> =
        (0..100).filter_map(|_| from_second_address(b.mqtt_port)).collect();
    assert_eq!(strangers.len(), 100, "could not open connections from 127.0.0.2");
    std::thread::sleep(Duration::from_millis(300));
    let telemetry = keys.mqtt_topic(Topic::Telemetry(RobotId(0))).unwrap();
    let honest = mosquitto("mosquitto_pub")
        .args(["-h", "127.0.0.1", "-p", &port, "-u", "robot-0", "-P", "pw-zero", "-q", "1"])
        .args(["-t", &telemetry, "-m", "x"])
        .output()
        .unwrap();
    assert!(honest.status.success(), "{}", String::from_utf8_lossy(&honest.stderr));
    drop(strangers);
    // 2. A second CONNECT on a logged-in connection: closed, its password not logged.
    let mut s = std::net::TcpStream::connect(addr).unwrap();
    s.write_all(&connect_packet("robot-1", "pw-one", 30)).unwrap();
    let mut ack = [0u8; 4];
    s.read_exact(&mut ack).unwrap();
    assert_eq!(ack, [0x20, 0x02, 0x00, 0x00], "CONNACK accepted");
    s.write_all(&connect_packet("robot-0", "second-secret", 30)).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    assert_eq!(s.read(&mut ack).unwrap_or(0), 0, "a second CONNECT must close the connection");
    // 3. One SUBSCRIBE carrying a filter 5000 times: answered at once, one subscription.
    let mut v = std::net::TcpStream::connect(addr).unwrap();
    v.write_all(&connect_packet("viewer", "pw-view", 30)).unwrap();
    v.read_exact(&mut ack).unwrap();
    let scans = keys.mqtt_topic(Topic::Scan(RobotId(0))).unwrap();
    let mut sub = rumqttc::Subscribe::new(scans.clone(), rumqttc::QoS::AtLeastOnce);
    sub.pkid = 1;
    for _ in 1..5000 {
        sub.filters.push(rumqttc::SubscribeFilter::new(scans.clone(), rumqttc::QoS::AtLeastOnce));
    }
    let asked = Instant::now();
    v.write_all(&packet(&rumqttc::Packet::Subscribe(sub))).unwrap();
    let mut suback = vec![0u8; 4 + 2 + 5000];
    v.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    v.read_exact(&mut suback[..5]).unwrap();
    assert!(asked.elapsed() < Duration::from_secs(2), "SUBACK took {:?}", asked.elapsed());
    drop(v);
    // 4. A viewer that stops reading while robot 0 sends big scans: disconnected within
    //    about 1.5 keep-alives (2 s), its queue bounded.
    let stalled = std::net::TcpStream::connect(addr).unwrap();
    let sock = socket2_small_buffer(&stalled);
    let mut stalled = sock;
    stalled.write_all(&connect_packet("viewer", "pw-view", 2)).unwrap();
    stalled.read_exact(&mut ack).unwrap();
    let mut sub = rumqttc::Subscribe::new(scans.clone(), rumqttc::QoS::AtLeastOnce);
    sub.pkid = 1;
    stalled.write_all(&packet(&rumqttc::Packet::Subscribe(sub))).unwrap();
    std::thread::sleep(Duration::from_millis(300));
    let big = scan_of_robot_0(vec![protocol::RangeSample::OutOfRange; 1_500_000]);
    let file = dir.join("big.bin");
    std::fs::write(&file, codec::encode(&big).unwrap()).unwrap();
    for _ in 0..12 {
        let sent = mosquitto("mosquitto_pub")
            .args(["-h", "127.0.0.1", "-p", &port, "-u", "robot-0", "-P", "pw-zero", "-q", "1"])
            .args(["-t", &scans, "-f"])
            .arg(&file)
            .output()
            .unwrap();
        assert!(sent.status.success(), "{}", String::from_utf8_lossy(&sent.stderr));
    }
    std::thread::sleep(Duration::from_secs(5));
    let counters = stop_bridge(b, &dir);
    let log = std::fs::read_to_string(dir.join("fleet-bridge.log")).unwrap();
    assert!(!log.contains("second-secret"), "a password in the log");
    assert!(counters["refused.too_many_pending"] >= 92, "{counters:?}");
    let closed = ["refused.write_stalled", "refused.keep_alive_expired"]
        .iter()
        .map(|k| counters.get(*k).copied().unwrap_or(0))
        .sum::<u64>();
    assert!(closed >= 1, "the stalled viewer was not disconnected: {counters:?}");
    assert_eq!(counters.get("refused.subscribe_too_many").copied(), Some(1), "{counters:?}");
}

/// A connection to the bridge from 127.0.0.2 (another loopback address: another peer).
fn from_second_address(port: u16) -> Option<std::net::TcpStream> {
    let socket = socket2::Socket::new(socket2::Domain::IPV4, socket2::Type::STREAM, None).ok()?;
    socket.bind(&std::net::SocketAddr::from(([127, 0, 0, 2], 0)).into()).ok()?;
    socket.connect(&std::net::SocketAddr::from(([127, 0, 0, 1], port)).into()).ok()?;
    Some(socket.into())
}

/// The same stream with a 4 KiB receive buffer, so that not reading fills it quickly.
fn socket2_small_buffer(s: &std::net::TcpStream) -> std::net::TcpStream {
    let socket = socket2::SockRef::from(s);
    socket.set_recv_buffer_size(4096).unwrap();
    s.try_clone().unwrap()
}
