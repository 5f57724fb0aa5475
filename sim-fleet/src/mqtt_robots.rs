//! Virtual robots over MQTT (`--bus mqtt`): every simulated robot keeps one MQTT
//! connection to `fleet-bridge`, as the ESP32 is to, and talks the robot's side of the key
//! table on it: it publishes `robot/<n>/{scan,status,info}` at QoS 1 and its pose at QoS 0,
//! and subscribes to `robot/<n>/path` and `control` at QoS 1. It logs in as `robot-<n>`
//! with that user's password from the bridge's users file.
//!
//! Reconnecting is the robot's job: when the connection drops (the bridge restarts, the
//! WiFi goes) the robot connects again every half second, subscribes again (the bridge
//! keeps no sessions), and re-sends its newest scan and status, since a scan sent while
//! the connection went down may not have arrived (receivers drop a repeated scan by its
//! sequence number).

use anyhow::{Context, Result, bail};
use protocol::RobotId;
use protocol::keys::{KeySpace, Topic};
use rumqttc::{AsyncClient, Event, EventLoop, MqttOptions, Packet, QoS};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// Where the bridge is and how robots log in.
#[derive(Debug, Clone)]
pub struct MqttTarget {
    /// `HOST:PORT` of the bridge's MQTT listener.
    pub host: String,
    /// Its port.
    pub port: u16,
    /// The users file (`robot-<n>:<password>` lines).
    pub users: deploy::mqtt::Users,
}

impl MqttTarget {
    /// Parses `HOST:PORT` and reads the users file.
    pub fn new(address: &str, users_file: &std::path::Path) -> Result<Self> {
        let (host, port) = host_port("--bridge", address)?;
        if port == 0 {
            bail!("--bridge {address}: port 0 can be listened on, not connected to");
        }
        let text = std::fs::read_to_string(users_file)
            .with_context(|| format!("--mqtt-users {}", users_file.display()))?;
        let users = deploy::mqtt::Users::parse(&text)
            .with_context(|| format!("--mqtt-users {}", users_file.display()))?;
        Ok(Self { host, port, users })
    }
}

/// `HOST:PORT` (an IPv6 host in brackets) as host and port; `option` names it in errors.
pub fn host_port(option: &str, address: &str) -> Result<(String, u16)> {
    let Some((host, port)) = address.rsplit_once(':') else {
        bail!("{option} {address}: expected HOST:PORT, e.g. 127.0.0.1:1883");
    };
    let port: u16 = port
        .parse()
        .with_context(|| format!("{option} {address}: `{port}` is not a port (0..=65535)"))?;
    let host = host.trim_start_matches('[').trim_end_matches(']').to_string();
    if host.is_empty() {
        bail!("{option} {address}: no host");
    }
    Ok((host, port))
}

/// What the robots' connections have seen (for the run's figures).
#[derive(Debug, Default)]
pub struct MqttFigures {
    /// Connections made (the first one of each robot included).
    pub connects: AtomicU64,
    /// Connection losses.
    pub disconnects: AtomicU64,
    /// Publications handed to the client.
    pub published: AtomicU64,
    /// Publications not handed to the client: poses its queue had no room for, and
    /// everything while disconnected (the newest scan and status go out on reconnecting).
    pub not_queued: AtomicU64,
    /// Deliveries (paths, control) received.
    pub received: AtomicU64,
}

/// One robot's connection: what the simulation and the connection's task share.
#[derive(Debug)]
struct Link {
    robot: RobotId,
    client: AsyncClient,
    /// The newest scan and status (re-sent after a reconnect).
    latest: Mutex<Latest>,
    connected: AtomicBool,
    /// QoS 1 publications handed to the client, and acknowledgements received (the bridge
    /// acknowledges once the message is on Zenoh).
    requested: AtomicU64,
    acked: AtomicU64,
    acks_changed: tokio::sync::Notify,
    /// `robot/<n>/path` and `control`.
    subscriptions: [String; 2],
    /// `robot/<n>/scan` and `robot/<n>/status`.
    resent: [String; 2],
    /// Why the last connection attempt failed (for the message when none succeeds).
    last_error: Mutex<Option<String>>,
}

#[derive(Debug, Default)]
struct Latest {
    scan: Option<Vec<u8>>,
    status: Option<Vec<u8>>,
}

impl Link {
    fn settled(&self) -> bool {
        self.acked.load(Ordering::Relaxed) >= self.requested.load(Ordering::Relaxed)
            || !self.connected.load(Ordering::Relaxed)
    }

    /// A new session: subscribe again, and re-send the newest scan and status (what the
    /// old session had in flight is gone with it).
    fn connected_again(&self, first: bool) {
        self.acked.store(self.requested.load(Ordering::Relaxed), Ordering::Relaxed);
        self.acks_changed.notify_waiters();
        // Subscribed before anything else is queued: nothing is published while
        // disconnected, so the client's queue has room.
        for t in &self.subscriptions {
            if let Err(e) = self.client.try_subscribe(t.clone(), QoS::AtLeastOnce) {
                tracing::warn!(robot = %self.robot, "subscribing to {t}: {e}");
            }
        }
        self.connected.store(true, Ordering::Relaxed);
        if first {
            return;
        }
        tracing::info!(robot = %self.robot, "reconnected to the bridge: re-sending the newest scan and status");
        let (scan, status) =
            self.latest.lock().map(|l| (l.scan.clone(), l.status.clone())).unwrap_or_default();
        for (t, p) in self.resent.iter().zip([scan, status]) {
            if let Some(p) = p
                && self.client.try_publish(t.clone(), QoS::AtLeastOnce, false, p).is_ok()
            {
                self.requested.fetch_add(1, Ordering::Relaxed);
            }
        }
    }
}

/// Every robot's MQTT connection.
#[derive(Debug)]
pub struct MqttRobots {
    links: Vec<Arc<Link>>,
    tasks: Vec<tokio::task::JoinHandle<()>>,
    keys: KeySpace,
    /// What the connections did.
    pub figures: Arc<MqttFigures>,
}

impl Drop for MqttRobots {
    fn drop(&mut self) {
        for t in &self.tasks {
            t.abort();
        }
    }
}

/// Largest packet either way: the fleet's largest message and its topic.
const MAX_PACKET_BYTES: usize = protocol::codec::MAX_MESSAGE_BYTES + 4096;

/// Drives one connection for ever: connects (again), hands deliveries to `inbound`, counts
/// acknowledgements.
async fn drive(
    link: Arc<Link>,
    mut eventloop: EventLoop,
    figures: Arc<MqttFigures>,
    inbound: std::sync::mpsc::Sender<bus::Inbound>,
    root: String,
) {
    let robot = link.robot;
    let mut first = true;
    loop {
        match eventloop.poll().await {
            Ok(Event::Incoming(Packet::ConnAck(ack))) => {
                if ack.code != rumqttc::ConnectReturnCode::Success {
                    tracing::warn!(robot = %robot, code = ?ack.code, "the bridge refused the login");
                    if let Ok(mut e) = link.last_error.lock() {
                        *e = Some(format!("the bridge refused the login: {:?}", ack.code));
                    }
                    tokio::time::sleep(Duration::from_millis(500)).await;
                    continue;
                }
                figures.connects.fetch_add(1, Ordering::Relaxed);
                link.connected_again(first);
                first = false;
            }
            Ok(Event::Incoming(Packet::Publish(p))) => {
                figures.received.fetch_add(1, Ordering::Relaxed);
                let _ = inbound.send(bus::Inbound {
                    key: format!("{root}/{}", p.topic),
                    payload: p.payload.to_vec(),
                    oversized: None,
                });
            }
            Ok(Event::Incoming(Packet::PubAck(_))) => {
                link.acked.fetch_add(1, Ordering::Relaxed);
                link.acks_changed.notify_waiters();
            }
            Ok(Event::Incoming(Packet::SubAck(s))) => {
                if s.return_codes.contains(&rumqttc::SubscribeReasonCode::Failure) {
                    tracing::warn!(robot = %robot, "the bridge refused a subscription");
                }
            }
            Ok(_) => {}
            Err(e) => {
                if let Ok(mut last) = link.last_error.lock() {
                    *last = Some(e.to_string());
                }
                if link.connected.swap(false, Ordering::Relaxed) {
                    figures.disconnects.fetch_add(1, Ordering::Relaxed);
                    tracing::info!(robot = %robot, "lost the bridge: {e}; connecting again");
                } else {
                    tracing::debug!(robot = %robot, "no bridge yet: {e}");
                }
                link.acks_changed.notify_waiters();
                tokio::time::sleep(Duration::from_millis(500)).await;
            }
        }
    }
}

impl MqttRobots {
    /// Starts one connection per robot; paths and `control` arrive on `inbound` as
    /// Zenoh-keyed samples (`<root>/<topic>`), as they would from a Zenoh subscription.
    pub fn start(
        target: &MqttTarget,
        robots: &[RobotId],
        keys: &KeySpace,
        inbound: &std::sync::mpsc::Sender<bus::Inbound>,
    ) -> Result<Self> {
        let figures = Arc::new(MqttFigures::default());
        let (mut links, mut tasks) = (Vec::new(), Vec::new());
        for &robot in robots {
            let user = format!("robot-{robot}");
            let Some(password) = target.users.password(&user) else {
                bail!("--mqtt-users: no line for `{user}` (robot {robot} could not log in)");
            };
            let mut opts =
                MqttOptions::new(format!("{user}-sim"), target.host.clone(), target.port);
            opts.set_credentials(user.clone(), password.to_string());
            opts.set_keep_alive(Duration::from_secs(5));
            opts.set_clean_session(true);
            opts.set_max_packet_size(MAX_PACKET_BYTES, MAX_PACKET_BYTES);
            let (client, mut eventloop) = AsyncClient::new(opts, 256);
            // Small messages, answered at once: Nagle's wait for the peer's delayed ACK
            // would add ~40 ms to every acknowledged publication.
            let mut net = eventloop.network_options();
            net.set_tcp_nodelay(true);
            net.set_connection_timeout(2);
            eventloop.set_network_options(net);
            let link = Arc::new(Link {
                robot,
                client,
                latest: Mutex::default(),
                connected: AtomicBool::new(false),
                requested: AtomicU64::new(0),
                acked: AtomicU64::new(0),
                acks_changed: tokio::sync::Notify::new(),
                subscriptions: [
                    mqtt_topic(keys, Topic::RobotPath(robot))?,
                    mqtt_topic(keys, Topic::Control)?,
                ],
                resent: [
                    mqtt_topic(keys, Topic::Scan(robot))?,
                    mqtt_topic(keys, Topic::RobotStatus(robot))?,
                ],
                last_error: Mutex::new(None),
            });
            tasks.push(tokio::spawn(drive(
                link.clone(),
                eventloop,
                figures.clone(),
                inbound.clone(),
                keys.root().to_string(),
            )));
            links.push(link);
        }
        Ok(Self { links, tasks, keys: keys.clone(), figures })
    }

    /// The robots not connected, each with why its last attempt failed.
    pub fn not_connected(&self) -> Vec<String> {
        self.links
            .iter()
            .filter(|l| !l.connected.load(Ordering::Relaxed))
            .map(|l| {
                let why = l.last_error.lock().ok().and_then(|e| e.clone());
                format!("robot {}: {}", l.robot, why.unwrap_or_else(|| "no answer yet".into()))
            })
            .collect()
    }

    /// Whether every robot is connected.
    pub fn all_connected(&self) -> bool {
        self.links.iter().all(|l| l.connected.load(Ordering::Relaxed))
    }

    /// Publishes robot `index`'s message on its topic: scans, statuses and announcements
    /// at QoS 1 (waiting for room in the client's queue), poses at QoS 0 (dropped when the
    /// queue is full: only the newest matters).
    pub async fn publish(&self, index: usize, topic: Topic, payload: Vec<u8>) -> Result<()> {
        let Some(link) = self.links.get(index) else {
            bail!("no MQTT link for robot index {index}")
        };
        debug_assert_eq!(topic.robot(), Some(link.robot));
        let name = mqtt_topic(&self.keys, topic)?;
        if let Ok(mut l) = link.latest.lock() {
            match topic {
                Topic::Scan(_) => l.scan = Some(payload.clone()),
                Topic::RobotStatus(_) => l.status = Some(payload.clone()),
                _ => {}
            }
        }
        // Disconnected, a robot keeps only its newest scan and status (sent when it is
        // connected again): queued in the client, the rest would fill its queue, and a new
        // session drops whatever the old one held anyway.
        if !link.connected.load(Ordering::Relaxed) {
            self.figures.not_queued.fetch_add(1, Ordering::Relaxed);
            return Ok(());
        }
        self.figures.published.fetch_add(1, Ordering::Relaxed);
        if let Topic::RobotPose(_) | Topic::Telemetry(_) = topic {
            if link.client.try_publish(name, QoS::AtMostOnce, false, payload).is_err() {
                self.figures.not_queued.fetch_add(1, Ordering::Relaxed);
            }
            return Ok(());
        }
        link.requested.fetch_add(1, Ordering::Relaxed);
        link.client
            .publish(name, QoS::AtLeastOnce, false, payload)
            .await
            .map_err(|e| anyhow::anyhow!("robot {}: MQTT client: {e}", link.robot))
    }

    /// Waits until every connected robot's QoS 1 publications are acknowledged (so they
    /// are on Zenoh, as a Zenoh `put` would be when it returns), at most `timeout`.
    /// Returns whether they all were. The simulated clock runs far faster than a robot's:
    /// without this, robots would queue minutes of simulated traffic in their clients and
    /// flood the fleet with it in bursts.
    pub async fn settle(&self, timeout: Duration) -> bool {
        let until = tokio::time::Instant::now() + timeout;
        for link in &self.links {
            loop {
                let changed = link.acks_changed.notified();
                if link.settled() {
                    break;
                }
                if tokio::time::timeout_at(until, changed).await.is_err() {
                    return false;
                }
            }
        }
        true
    }
}

fn mqtt_topic(keys: &KeySpace, topic: Topic) -> Result<String> {
    keys.mqtt_topic(topic).with_context(|| format!("{topic:?} is not an MQTT topic"))
}
