//! End-to-end latency of a robot's scan over MQTT: from the robot's `publish` (rumqttc, QoS
//! 1, as the virtual robots and the ESP32 send) through `fleet-bridge` (checks, decodes,
//! puts on Zenoh) to a second Zenoh session over loopback TCP that stands for the
//! coordinator. Prints p50 / p95 / max per robot count. `cargo bench -p fleet-deploy
//! --bench mqtt_latency` (a release build).
//!
//! Each robot sends a full scan (180 bearings × 5 samples, ~2 kB, as the stop-and-sample
//! scan does) every 50 ms; the stamp of the send is the scan's `stamp`, read back on
//! arrival. Both ends are in this process, so one clock measures both.
#![allow(
    clippy::unwrap_used,
    clippy::print_stdout,
    clippy::cast_possible_truncation,
    clippy::cast_sign_loss,
    clippy::cast_precision_loss
)]

use deploy::bridge::{BridgeCounters, BridgeSettings, serve};
use deploy::mqtt::Users;
use protocol::keys::{KeySpace, Topic};
use protocol::{BearingSamples, Pose2, RangeSample, RobotId, Scan, SensorParams, Timestamp};
use rumqttc::{AsyncClient, MqttOptions, QoS};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

const SCANS_PER_ROBOT: usize = 400;

fn scan(robot: RobotId, seq: u32, sent_us: u64) -> Scan {
    Scan {
        robot,
        seq,
        boot: 1,
        stamp: Timestamp { micros: sent_us },
        pose: Pose2 { x_m: 1.0, y_m: 2.0, heading_rad: 0.5 },
        sensor: SensorParams { range_min_m: 0.03, range_max_m: 2.0 },
        bearings: (0..180u16)
            .map(|i| BearingSamples {
                bearing_rad: f32::from(i) * std::f32::consts::TAU / 180.0,
                samples: vec![RangeSample::Mm(800 + i); 5],
            })
            .collect(),
    }
}

async fn run(robots: u16) -> (Vec<f64>, usize) {
    let keys = KeySpace::default();
    let zport = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let bridge_bus = bus::BusArgs {
        listen: vec![format!("tcp/127.0.0.1:{zport}")],
        no_multicast: true,
        root: keys.root().to_string(),
        ..bus::BusArgs::default()
    };
    let bridge_session = bridge_bus.open().await.unwrap();
    let coordinator_bus = bus::BusArgs {
        connect: vec![format!("tcp/127.0.0.1:{zport}")],
        no_multicast: true,
        root: keys.root().to_string(),
        ..bus::BusArgs::default()
    };
    let coordinator = coordinator_bus.open().await.unwrap();
    let start = Instant::now();
    let latencies = Arc::new(Mutex::new(Vec::new()));
    let _sub = {
        let latencies = latencies.clone();
        bus::subscribe(&coordinator, &keys.all_robots(protocol::keys::RobotTopic::Scan), move |m| {
            let now = start.elapsed().as_micros() as u64;
            if let Ok(s) = bus::decode::<Scan>(&m.payload) {
                latencies.lock().unwrap().push((now - s.stamp.micros) as f64 / 1000.0);
            }
        })
        .await
        .unwrap()
    };
    let mut text = String::new();
    for r in 0..robots {
        text.push_str(&format!("robot-{r}:pw{r}\n"));
    }
    let settings = BridgeSettings {
        keys: keys.clone(),
        robots: (0..robots).map(RobotId).collect(),
        users: Users::parse(&text).unwrap(),
        max_packet_bytes: 2 * 1024 * 1024 + 4096,
        max_clients: 256,
        connect_timeout: Duration::from_secs(5),
        max_keep_alive: Duration::from_secs(60),
        queue_per_client: 32,
        queue_bytes_per_client: 4 * 1024 * 1024,
    };
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let mqtt_port = listener.local_addr().unwrap().port();
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let server = tokio::spawn(serve(
        listener,
        None,
        bridge_session.clone(),
        settings,
        Arc::new(BridgeCounters::default()),
        stop_rx,
    ));
    // Let the two sessions find each other before the clock starts.
    tokio::time::sleep(Duration::from_millis(500)).await;
    let mut senders = Vec::new();
    for r in 0..robots {
        let id = RobotId(r);
        let topic = keys.mqtt_topic(Topic::Scan(id)).unwrap();
        let mut opts = MqttOptions::new(format!("bench-{r}"), "127.0.0.1", mqtt_port);
        opts.set_credentials(format!("robot-{r}"), format!("pw{r}"));
        opts.set_max_packet_size(1 << 21, 1 << 21);
        let (client, mut eventloop) = AsyncClient::new(opts, 64);
        let mut net = eventloop.network_options();
        net.set_tcp_nodelay(true);
        eventloop.set_network_options(net);
        tokio::spawn(async move { while eventloop.poll().await.is_ok() {} });
        senders.push(tokio::spawn(async move {
            tokio::time::sleep(Duration::from_millis(200)).await;
            let mut tick = tokio::time::interval(Duration::from_millis(50));
            for seq in 0..SCANS_PER_ROBOT as u32 {
                tick.tick().await;
                let now = start.elapsed().as_micros() as u64;
                let bytes = protocol::codec::encode(&scan(id, seq, now)).unwrap();
                client.publish(topic.clone(), QoS::AtLeastOnce, false, bytes).await.unwrap();
            }
        }));
    }
    for s in senders {
        s.await.unwrap();
    }
    tokio::time::sleep(Duration::from_millis(500)).await;
    let _ = stop_tx.send(true);
    let _ = server.await;
    let mut l = latencies.lock().unwrap().clone();
    l.sort_by(f64::total_cmp);
    let size = protocol::codec::encode(&scan(RobotId(0), 0, 0)).unwrap().len();
    (l, size)
}

fn main() {
    let rt =
        tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    println!(
        "scan over MQTT → fleet-bridge → Zenoh (loopback TCP), QoS 1, one scan per robot every 50 ms"
    );
    println!("robots | scans received | payload | p50 ms | p95 ms | max ms");
    for robots in [1u16, 2, 8] {
        let (l, size) = rt.block_on(run(robots));
        // Nearest rank: the value below which the fraction `f` of the latencies lie.
        let q = |f: f64| l[((l.len() - 1) as f64 * f).round() as usize];
        println!(
            "{robots:>6} | {:>5} of {:>5} | {size} B | {:.2} | {:.2} | {:.2}",
            l.len(),
            SCANS_PER_ROBOT * usize::from(robots),
            q(0.5),
            q(0.95),
            q(1.0)
        );
    }
}
