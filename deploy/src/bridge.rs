//! The MQTT front of `fleet-bridge`: an MQTT 3.1.1 and MQTT 5 server
//! ([`crate::mqtt_codec`]) whose every client is one identity of [`crate::mqtt`], with the
//! fleet's Zenoh session behind it.
//!
//! Why a front of its own and not `zenoh-plugin-mqtt`: the plugin forwards every client's
//! messages through one Zenoh session and keeps no trace of who logged in, so robot 1
//! could publish robot 0's scans or read robot 0's paths, and it grants subscriptions at
//! QoS 0 only. Here each connection knows its identity, and every packet is checked
//! against it before anything reaches Zenoh.
//!
//! Per connection: the CONNECT must come within `connect_timeout_s` and log in; a robot
//! that connects again (a reboot) replaces its older connection; a PUBLISH is checked
//! (topic against the identity, payload decoded and checked, the robot in the payload
//! against the topic), put on Zenoh, and only then acknowledged, so an acknowledged
//! message is on the fleet's network; each granted SUBSCRIBE is one Zenoh subscriber
//! whose samples are queued for the client (bounded: the oldest are dropped and counted
//! when a client does not read). Nothing a client sends can end the bridge: a bad packet
//! closes that connection and is counted.

use crate::mqtt::{
    MqttIdentity, RobotPublication, TopicRefusal, Users, publish_rule, subscribe_rule,
};
use crate::mqtt_codec::{Codec, Version};
use bytes::{Bytes, BytesMut};
use protocol::keys::{KeySpace, Topic};
use protocol::{
    NodeInfo, NodeRole, PoseEstimate, RobotId, RobotStatus, Scan, TargetAssignment, Telemetry,
};
use rumqttc::{
    ConnAck, ConnectReturnCode, Packet, PubAck, PubComp, PubRec, Publish, QoS, SubAck,
    SubscribeReasonCode, UnsubAck,
};
use std::collections::{BTreeMap, HashMap};
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt};
use tokio::sync::{oneshot, watch};

/// Most subscriptions one client holds (a robot needs two); also the most filters one
/// SUBSCRIBE may carry.
pub const MAX_SUBSCRIPTIONS_PER_CLIENT: usize = 16;

/// Longest filter granted (the fleet's topics are a few dozen bytes).
pub const MAX_FILTER_BYTES: usize = 256;

/// Largest CONNECT read before the login is checked: a robot's is well under 1 KiB, and a
/// stranger must not make the bridge hold megabytes per connection.
pub const MAX_CONNECT_BYTES: usize = 16 * 1024;

/// Connections not logged in yet, in all and from one address: a stranger opening
/// connections and sending nothing cannot take the places of robots that log in (they
/// come from other addresses, and log in within milliseconds).
pub const MAX_PENDING: usize = 64;
/// See [`MAX_PENDING`].
pub const MAX_PENDING_PER_ADDRESS: usize = 8;

/// Viewer connections at once (robots have one each; the viewer login is shared, and
/// must not take the robots' places).
pub const MAX_VIEWERS: usize = 16;

/// QoS 2 packet ids awaiting their PUBREL per connection (more: the oldest is forgotten).
const MAX_QOS2_IN_FLIGHT: usize = 64;

/// What the server needs to know.
#[derive(Debug)]
pub struct BridgeSettings {
    /// The fleet's key space (MQTT topic `t` is key `<root>/t`).
    pub keys: KeySpace,
    /// The robots that may connect.
    pub robots: Vec<RobotId>,
    /// The MQTT users.
    pub users: Users,
    /// Largest MQTT packet accepted, bytes.
    pub max_packet_bytes: usize,
    /// Most clients connected at once.
    pub max_clients: usize,
    /// Time a client has to send CONNECT (and finish the TLS handshake).
    pub connect_timeout: Duration,
    /// Longest keep-alive granted (also the one used when a client asks for none).
    pub max_keep_alive: Duration,
    /// Deliveries queued per client.
    pub queue_per_client: usize,
    /// Payload bytes queued per client.
    pub queue_bytes_per_client: usize,
}

/// The bridge's counters: what it forwarded and everything it refused, by reason.
#[derive(Debug, Default)]
pub struct BridgeCounters {
    connected: AtomicU64,
    forwarded: AtomicU64,
    forwarded_bytes: AtomicU64,
    delivered: AtomicU64,
    replaced: AtomicU64,
    refused: Mutex<BTreeMap<&'static str, u64>>,
}

impl BridgeCounters {
    /// Counts one refusal (or drop) of `reason`, returning how many there were so far.
    pub fn refuse(&self, reason: &'static str) -> u64 {
        self.refused
            .lock()
            .map(|mut m| {
                let n = m.entry(reason).or_insert(0);
                *n += 1;
                *n
            })
            .unwrap_or(0)
    }

    /// How many of `reason` so far.
    pub fn refused(&self, reason: &str) -> u64 {
        self.refused.lock().map(|m| m.get(reason).copied().unwrap_or(0)).unwrap_or(0)
    }

    /// Publications forwarded to Zenoh.
    pub fn forwarded(&self) -> u64 {
        self.forwarded.load(Ordering::Relaxed)
    }

    /// Samples delivered to MQTT clients.
    pub fn delivered(&self) -> u64 {
        self.delivered.load(Ordering::Relaxed)
    }

    /// Successful logins.
    pub fn connected(&self) -> u64 {
        self.connected.load(Ordering::Relaxed)
    }

    /// One line, `name=value` pairs: what the bridge logs every 30 s and at the end.
    pub fn summary(&self) -> String {
        let mut line = format!(
            "connected={} replaced={} forwarded={} forwarded_bytes={} delivered={}",
            self.connected(),
            self.replaced.load(Ordering::Relaxed),
            self.forwarded(),
            self.forwarded_bytes.load(Ordering::Relaxed),
            self.delivered()
        );
        if let Ok(m) = self.refused.lock() {
            for (reason, n) in m.iter() {
                line.push_str(&format!(" refused.{reason}={n}"));
            }
        }
        line
    }
}

/// Logs a refusal: the first 20 of each reason, then every 1000th (a flood of bad
/// packets must not become a flood of log lines).
fn log_refusal(n: u64, reason: &'static str, peer: SocketAddr, who: &str, detail: &str) {
    if n <= 20 || n.is_multiple_of(1000) {
        tracing::warn!(%peer, client = who, reason, count = n, "refused: {detail}");
    }
}

/// The server's shared state.
struct Ctx {
    settings: BridgeSettings,
    session: zenoh::Session,
    counters: Arc<BridgeCounters>,
    /// Connected robots: connection number and the sender that closes it.
    robots: Mutex<HashMap<RobotId, (u64, oneshot::Sender<()>)>>,
    next_conn: AtomicU64,
    /// Logged-in clients, and the viewers among them.
    active: AtomicUsize,
    viewers: AtomicUsize,
    /// Connections not logged in yet, by address.
    pending: Mutex<HashMap<std::net::IpAddr, usize>>,
    bus: bus::Counters,
}

/// A place among the connections not logged in yet, given back when dropped.
struct PendingSlot {
    ctx: Arc<Ctx>,
    ip: std::net::IpAddr,
}

impl PendingSlot {
    fn take(ctx: &Arc<Ctx>, ip: std::net::IpAddr) -> Option<Self> {
        let mut p = ctx.pending.lock().ok()?;
        let total: usize = p.values().sum();
        let here = p.get(&ip).copied().unwrap_or(0);
        if total >= MAX_PENDING || here >= MAX_PENDING_PER_ADDRESS {
            return None;
        }
        p.insert(ip, here + 1);
        Some(Self { ctx: ctx.clone(), ip })
    }
}

impl Drop for PendingSlot {
    fn drop(&mut self) {
        if let Ok(mut p) = self.ctx.pending.lock()
            && let Some(n) = p.get_mut(&self.ip)
        {
            *n -= 1;
            if *n == 0 {
                p.remove(&self.ip);
            }
        }
    }
}

/// A logged-in client's place, given back when dropped.
struct ActiveSlot(Arc<Ctx>, bool);

impl ActiveSlot {
    fn take(ctx: &Arc<Ctx>, viewer: bool) -> Option<Self> {
        let before = ctx.active.fetch_add(1, Ordering::Relaxed);
        if before >= ctx.settings.max_clients {
            ctx.active.fetch_sub(1, Ordering::Relaxed);
            return None;
        }
        if viewer && ctx.viewers.fetch_add(1, Ordering::Relaxed) >= MAX_VIEWERS {
            ctx.viewers.fetch_sub(1, Ordering::Relaxed);
            ctx.active.fetch_sub(1, Ordering::Relaxed);
            return None;
        }
        Some(Self(ctx.clone(), viewer))
    }
}

impl Drop for ActiveSlot {
    fn drop(&mut self) {
        self.0.active.fetch_sub(1, Ordering::Relaxed);
        if self.1 {
            self.0.viewers.fetch_sub(1, Ordering::Relaxed);
        }
    }
}

/// Serves MQTT clients from `listener` until `stop` turns true; `tls` wraps every
/// connection when given.
pub async fn serve(
    listener: tokio::net::TcpListener,
    tls: Option<tokio_rustls::TlsAcceptor>,
    session: zenoh::Session,
    settings: BridgeSettings,
    counters: Arc<BridgeCounters>,
    mut stop: watch::Receiver<bool>,
) {
    let ctx = Arc::new(Ctx {
        settings,
        session,
        counters,
        robots: Mutex::new(HashMap::new()),
        next_conn: AtomicU64::new(1),
        active: AtomicUsize::new(0),
        viewers: AtomicUsize::new(0),
        pending: Mutex::new(HashMap::new()),
        bus: bus::Counters::default(),
    });
    let mut tick = tokio::time::interval(Duration::from_secs(30));
    tick.tick().await;
    let mut last_summary = String::new();
    loop {
        tokio::select! {
            _ = stop.changed() => break,
            _ = tick.tick() => {
                let now = ctx.counters.summary();
                if now != last_summary {
                    tracing::info!("bridge counters: {now}");
                    last_summary = now;
                }
            }
            accepted = listener.accept() => {
                let (stream, peer) = match accepted {
                    Ok(a) => a,
                    Err(e) => {
                        // Out of file descriptors and the like: wait, never spin or exit.
                        tracing::warn!("accepting an MQTT connection failed: {e}");
                        tokio::time::sleep(Duration::from_millis(100)).await;
                        continue;
                    }
                };
                let Some(slot) = PendingSlot::take(&ctx, peer.ip()) else {
                    let n = ctx.counters.refuse("too_many_pending");
                    log_refusal(n, "too_many_pending", peer, "-", "too many connections that have not logged in (from this address, or in all)");
                    drop(stream);
                    continue;
                };
                let _ = stream.set_nodelay(true);
                let (ctx, tls, stop) = (ctx.clone(), tls.clone(), stop.clone());
                tokio::spawn(async move {
                    match tls {
                        None => client(stream, peer, &ctx, stop, slot).await,
                        Some(acceptor) => {
                            match tokio::time::timeout(ctx.settings.connect_timeout, acceptor.accept(stream)).await {
                                Ok(Ok(s)) => client(s, peer, &ctx, stop, slot).await,
                                Ok(Err(e)) => {
                                    let n = ctx.counters.refuse("tls_handshake");
                                    log_refusal(n, "tls_handshake", peer, "-", &e.to_string());
                                }
                                Err(_) => {
                                    let n = ctx.counters.refuse("connect_timeout");
                                    log_refusal(n, "connect_timeout", peer, "-", "no TLS handshake in time");
                                }
                            }
                        }
                    }
                });
            }
        }
    }
    tracing::info!("bridge counters: {}", ctx.counters.summary());
}

/// Why reading a packet ended.
enum ReadEnd {
    Closed,
    Io(std::io::Error),
    Protocol(String),
    /// A CONNECT of an MQTT version the bridge does not speak (its protocol level).
    Level(u8),
}

impl std::fmt::Display for ReadEnd {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Closed => f.write_str("connection closed"),
            Self::Io(e) => write!(f, "{e}"),
            Self::Protocol(e) => write!(f, "malformed MQTT: {e}"),
            Self::Level(l) => write!(f, "MQTT protocol level {l}"),
        }
    }
}

/// The protocol level of a CONNECT at the start of `buf` (`None` until enough has
/// arrived, or when it is not a CONNECT): after the fixed header come the protocol name
/// (`MQTT`; `MQIsdp` for 3.1) and the level (4: 3.1.1, 5: MQTT 5, 3: MQTT 3.1).
fn connect_protocol_level(buf: &[u8]) -> Option<u8> {
    if buf.first()? >> 4 != 1 {
        return None;
    }
    // Remaining length: 1 to 4 bytes, 7 bits each, the high bit saying "more".
    let mut i = 1;
    while *buf.get(i)? & 0x80 != 0 {
        i += 1;
        if i > 4 {
            return None;
        }
    }
    let name_len = usize::from(u16::from_be_bytes([*buf.get(i + 1)?, *buf.get(i + 2)?]));
    buf.get(i + 3 + name_len).copied()
}

/// Reads the next packet. Cancel-safe: everything read stays in `buf`.
async fn read_packet<R: AsyncRead + Unpin>(
    rd: &mut R,
    buf: &mut BytesMut,
    max: usize,
    codec: &Codec,
) -> Result<Packet, ReadEnd> {
    loop {
        match codec.read(buf, max) {
            Ok(Some(p)) => return Ok(p),
            Ok(None) => {}
            Err(e) => return Err(ReadEnd::Protocol(e)),
        }
        read_more(rd, buf).await?;
    }
}

async fn read_more<R: AsyncRead + Unpin>(rd: &mut R, buf: &mut BytesMut) -> Result<(), ReadEnd> {
    if buf.capacity() - buf.len() < 4096 {
        buf.reserve(4096);
    }
    match rd.read_buf(buf).await {
        Ok(0) => Err(ReadEnd::Closed),
        Ok(_) => Ok(()),
        Err(e) => Err(ReadEnd::Io(e)),
    }
}

/// Reads the CONNECT: its protocol level picks the codec (MQTT 3.1.1 or 5), and a client
/// of another version is told so as soon as the level byte is in, not handed a parse
/// error about bytes it never meant.
async fn read_connect<R: AsyncRead + Unpin>(
    rd: &mut R,
    buf: &mut BytesMut,
    max: usize,
) -> Result<(Codec, Packet), ReadEnd> {
    loop {
        if let Some(level) = connect_protocol_level(buf) {
            let Some(version) = Version::of_level(level) else { return Err(ReadEnd::Level(level)) };
            let codec = Codec::new(version);
            return read_packet(rd, buf, max, &codec).await.map(|p| (codec, p));
        }
        // Not a CONNECT at all: the 3.1.1 reader says what it is.
        if buf.first().is_some_and(|b| b >> 4 != 1) {
            let codec = Codec::new(Version::V311);
            return read_packet(rd, buf, max, &codec).await.map(|p| (codec, p));
        }
        read_more(rd, buf).await?;
    }
}

async fn send<W: AsyncWrite + Unpin>(
    wr: &mut W,
    codec: &Codec,
    packet: &Packet,
) -> std::io::Result<()> {
    let out =
        codec.write(packet).map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidData, e))?;
    wr.write_all(&out).await?;
    wr.flush().await
}

/// [`send`], giving up after `limit`: a client that takes nothing from its socket for as
/// long as it may stay silent is as gone as one that sends nothing (and must not hold its
/// connection, its subscriptions and a takeover up).
async fn send_within<W: AsyncWrite + Unpin>(
    wr: &mut W,
    codec: &Codec,
    packet: &Packet,
    limit: Duration,
) -> std::io::Result<()> {
    tokio::time::timeout(limit, send(wr, codec, packet))
        .await
        .unwrap_or_else(|_| Err(std::io::Error::new(std::io::ErrorKind::TimedOut, "write stalled")))
}

/// A packet's type, for logs (never its contents: a CONNECT carries a password).
fn packet_name(p: &Packet) -> &'static str {
    match p {
        Packet::Connect(_) => "CONNECT",
        Packet::ConnAck(_) => "CONNACK",
        Packet::Publish(_) => "PUBLISH",
        Packet::PubAck(_) => "PUBACK",
        Packet::PubRec(_) => "PUBREC",
        Packet::PubRel(_) => "PUBREL",
        Packet::PubComp(_) => "PUBCOMP",
        Packet::Subscribe(_) => "SUBSCRIBE",
        Packet::SubAck(_) => "SUBACK",
        Packet::Unsubscribe(_) => "UNSUBSCRIBE",
        Packet::UnsubAck(_) => "UNSUBACK",
        Packet::PingReq => "PINGREQ",
        Packet::PingResp => "PINGRESP",
        Packet::Disconnect => "DISCONNECT",
    }
}

/// At most 64 characters of a client-chosen string, for logs.
fn short(s: &str) -> String {
    if s.chars().count() <= 64 {
        s.to_string()
    } else {
        format!("{}…", s.chars().take(64).collect::<String>())
    }
}

/// One queued delivery to a client.
#[derive(Debug)]
struct Delivery {
    topic: String,
    payload: Bytes,
    qos: QoS,
    /// A newer delivery on the same topic replaces this one while it waits (a robot's
    /// path: the agent re-sends it on every status until acknowledged, and only the
    /// newest plan matters).
    latest_wins: bool,
}

/// A client's deliveries waiting to be written, bounded.
#[derive(Debug)]
struct Outbox {
    items: Mutex<(std::collections::VecDeque<Delivery>, usize)>,
    ready: tokio::sync::Notify,
    capacity: usize,
    capacity_bytes: usize,
}

impl Outbox {
    fn new(capacity: usize, capacity_bytes: usize) -> Self {
        Self {
            items: Mutex::default(),
            ready: tokio::sync::Notify::new(),
            capacity: capacity.max(1),
            capacity_bytes: capacity_bytes.max(1),
        }
    }

    /// Queues `d`; `false` when the queue is full (in deliveries or payload bytes) and `d`
    /// was dropped.
    fn push(&self, d: Delivery) -> bool {
        let Ok(mut guard) = self.items.lock() else { return false };
        let (items, bytes) = &mut *guard;
        let n = d.payload.len();
        if d.latest_wins
            && let Some(waiting) = items.iter_mut().find(|w| w.latest_wins && w.topic == d.topic)
        {
            let after = *bytes - waiting.payload.len() + n;
            if after > self.capacity_bytes {
                return false;
            }
            *bytes = after;
            *waiting = d;
        } else if items.len() >= self.capacity || *bytes + n > self.capacity_bytes {
            return false;
        } else {
            *bytes += n;
            items.push_back(d);
        }
        drop(guard);
        self.ready.notify_one();
        true
    }

    fn take(&self) -> Vec<Delivery> {
        self.items
            .lock()
            .map(|mut g| {
                g.1 = 0;
                g.0.drain(..).collect()
            })
            .unwrap_or_default()
    }
}

/// A granted subscription: its filter and the Zenoh subscriber behind it.
struct Subscription {
    filter: String,
    qos: QoS,
    _subscriber: zenoh::pubsub::Subscriber<()>,
}

async fn client<S: AsyncRead + AsyncWrite + Unpin + Send>(
    stream: S,
    peer: SocketAddr,
    ctx: &Arc<Ctx>,
    mut stop: watch::Receiver<bool>,
    pending: PendingSlot,
) {
    let (mut rd, mut wr) = tokio::io::split(stream);
    let mut buf = BytesMut::with_capacity(1024);
    let max = ctx.settings.max_packet_bytes;
    let counters = &ctx.counters;
    let refuse = |reason: &'static str, who: &str, detail: &str| {
        let n = counters.refuse(reason);
        log_refusal(n, reason, peer, who, detail);
    };

    let first = tokio::time::timeout(
        ctx.settings.connect_timeout,
        read_connect(&mut rd, &mut buf, max.min(MAX_CONNECT_BYTES)),
    )
    .await;
    let (codec, connect) = match first {
        Err(_) => return refuse("connect_timeout", "-", "no CONNECT in time"),
        Ok(Err(ReadEnd::Level(level))) => {
            let refused = ConnAck::new(ConnectReturnCode::RefusedProtocolVersion, false);
            let _ = send(&mut wr, &Codec::new(Version::V311), &Packet::ConnAck(refused)).await;
            return refuse(
                "protocol_version",
                "-",
                &format!(
                    "MQTT protocol level {level}: this bridge speaks MQTT 3.1.1 (level 4) and MQTT 5 (level 5)"
                ),
            );
        }
        Ok(Err(ReadEnd::Protocol(e))) => {
            return refuse("malformed", "-", &format!("before CONNECT: {e}"));
        }
        Ok(Err(e)) => {
            tracing::debug!(%peer, "connection ended before CONNECT: {e}");
            return;
        }
        Ok(Ok((codec, Packet::Connect(c)))) => (codec, c),
        Ok(Ok((_, other))) => {
            return refuse(
                "malformed",
                "-",
                &format!("first packet is {}, not CONNECT", packet_name(&other)),
            );
        }
    };
    let login = connect.login.as_ref().map(|l| (l.username.as_str(), l.password.as_str()));
    let identity = match ctx.settings.users.authenticate(login, &ctx.settings.robots) {
        Ok(i) => i,
        Err(why) => {
            let code = match why {
                crate::mqtt::ConnectRefusal::BadCredentials(_)
                | crate::mqtt::ConnectRefusal::NoLogin => ConnectReturnCode::BadUserNamePassword,
                _ => ConnectReturnCode::NotAuthorized,
            };
            let _ = send(&mut wr, &codec, &Packet::ConnAck(ConnAck::new(code, false))).await;
            return refuse("login", &short(&connect.client_id), &why.to_string());
        }
    };
    drop(pending);
    let Some(_active) = ActiveSlot::take(ctx, identity == MqttIdentity::Viewer) else {
        let busy = ConnAck::new(ConnectReturnCode::ServiceUnavailable, false);
        let _ = send(&mut wr, &codec, &Packet::ConnAck(busy)).await;
        return refuse(
            "too_many_clients",
            &identity.to_string(),
            "the bridge serves max_clients (or 16 viewers) already",
        );
    };
    let who = identity.to_string();
    let conn = ctx.next_conn.fetch_add(1, Ordering::Relaxed);
    let (kick_tx, mut kick_rx) = oneshot::channel();
    if let MqttIdentity::Robot(r) = identity {
        let old = ctx.robots.lock().ok().and_then(|mut m| m.insert(r, (conn, kick_tx)));
        if let Some((_, kick)) = old {
            tracing::info!(%peer, client = who, "the robot connected again: closing its older connection");
            counters.replaced.fetch_add(1, Ordering::Relaxed);
            let _ = kick.send(());
        }
    }
    if send(&mut wr, &codec, &Packet::ConnAck(ConnAck::new(ConnectReturnCode::Success, false)))
        .await
        .is_err()
    {
        return;
    }
    counters.connected.fetch_add(1, Ordering::Relaxed);
    let keep_alive = match connect.keep_alive {
        0 => ctx.settings.max_keep_alive,
        s => Duration::from_secs(u64::from(s)).min(ctx.settings.max_keep_alive),
    };
    // MQTT: the server may close a connection silent for one and a half keep-alives.
    let idle = keep_alive + keep_alive / 2;
    tracing::info!(%peer, client = who, client_id = short(&connect.client_id), keep_alive_s = keep_alive.as_secs(), "MQTT client connected");
    if connect.last_will.is_some() {
        tracing::info!(client = who, "its last will is ignored (robots report through status)");
    }

    let outbox =
        Arc::new(Outbox::new(ctx.settings.queue_per_client, ctx.settings.queue_bytes_per_client));
    let mut qos2_waiting: std::collections::VecDeque<u16> = std::collections::VecDeque::new();
    let mut subscriptions: Vec<Subscription> = Vec::new();
    let mut next_pkid: u16 = 0;
    let mut deadline = tokio::time::Instant::now() + idle;
    let why = loop {
        tokio::select! {
            read = read_packet(&mut rd, &mut buf, max, &codec) => {
                deadline = tokio::time::Instant::now() + idle;
                let packet = match read {
                    Ok(p) => p,
                    Err(ReadEnd::Closed) => break "closed by the client".to_string(),
                    Err(ReadEnd::Protocol(e)) => {
                        refuse("malformed", &who, &e.to_string());
                        break format!("malformed packet: {e}");
                    }
                    Err(e) => break e.to_string(),
                };
                let session = Session { identity, who: &who, peer, outbox: &outbox };
                match handle(packet, &session, ctx, &mut subscriptions, &mut qos2_waiting).await {
                    Ok(Some(reply)) => {
                        if let Err(e) = send_within(&mut wr, &codec, &reply, idle).await {
                            if e.kind() == std::io::ErrorKind::TimedOut {
                                refuse("write_stalled", &who, "the client takes nothing from its socket");
                            }
                            break e.to_string();
                        }
                    }
                    Ok(None) => {}
                    Err(end) => break end,
                }
            }
            () = outbox.ready.notified() => {
                let mut failed = None;
                for d in outbox.take() {
                    let mut p = Publish::new(d.topic, d.qos, d.payload.to_vec());
                    if d.qos != QoS::AtMostOnce {
                        next_pkid = next_pkid.checked_add(1).unwrap_or(1);
                        p.pkid = next_pkid;
                    }
                    if let Err(e) = send_within(&mut wr, &codec, &Packet::Publish(p), idle).await {
                        if e.kind() == std::io::ErrorKind::TimedOut {
                            refuse("write_stalled", &who, "the client takes nothing from its socket");
                        }
                        failed = Some(e.to_string());
                        break;
                    }
                    counters.delivered.fetch_add(1, Ordering::Relaxed);
                }
                if let Some(e) = failed {
                    break e;
                }
            }
            _ = &mut kick_rx => break "replaced by a newer connection of the same robot".to_string(),
            () = tokio::time::sleep_until(deadline) => {
                refuse("keep_alive_expired", &who, "nothing received for 1.5 keep-alive periods");
                break "keep-alive expired".to_string();
            }
            _ = stop.changed() => break "the bridge stops".to_string(),
        }
    };
    drop(subscriptions);
    if let MqttIdentity::Robot(r) = identity
        && let Ok(mut m) = ctx.robots.lock()
        && m.get(&r).is_some_and(|(c, _)| *c == conn)
    {
        m.remove(&r);
    }
    tracing::info!(%peer, client = who, "MQTT client disconnected: {why}");
}

/// Answers one packet of a logged-in client; `Err` closes the connection with a reason.
/// Who a connection is, for the packets it sends.
struct Session<'a> {
    identity: MqttIdentity,
    who: &'a str,
    peer: SocketAddr,
    outbox: &'a Arc<Outbox>,
}

async fn handle(
    packet: Packet,
    session: &Session<'_>,
    ctx: &Arc<Ctx>,
    subscriptions: &mut Vec<Subscription>,
    qos2_waiting: &mut std::collections::VecDeque<u16>,
) -> Result<Option<Packet>, String> {
    let Session { identity, who, peer, outbox } = *session;
    let counters = &ctx.counters;
    let refuse = |reason: &'static str, detail: &str| {
        let n = counters.refuse(reason);
        log_refusal(n, reason, peer, who, detail);
    };
    match packet {
        Packet::Publish(p) => {
            // QoS 2 is exactly once: a re-sent PUBLISH whose PUBREL has not come is
            // acknowledged again, not forwarded again.
            let repeat = p.qos == QoS::ExactlyOnce && qos2_waiting.contains(&p.pkid);
            if !repeat {
                forward(&p, identity, ctx, &refuse).await;
            }
            if p.qos == QoS::ExactlyOnce && !repeat {
                if qos2_waiting.len() >= MAX_QOS2_IN_FLIGHT {
                    qos2_waiting.pop_front();
                }
                qos2_waiting.push_back(p.pkid);
            }
            // MQTT 3.1.1 cannot refuse a PUBLISH: a refused one is acknowledged too (so the
            // client does not re-send it for ever), dropped and counted.
            Ok(match p.qos {
                QoS::AtMostOnce => None,
                QoS::AtLeastOnce => Some(Packet::PubAck(PubAck::new(p.pkid))),
                QoS::ExactlyOnce => Some(Packet::PubRec(PubRec::new(p.pkid))),
            })
        }
        Packet::PubRel(r) => {
            qos2_waiting.retain(|&id| id != r.pkid);
            Ok(Some(Packet::PubComp(PubComp::new(r.pkid))))
        }
        // Acknowledgements of our deliveries (QoS 1 at most: nothing to complete).
        Packet::PubAck(_) | Packet::PubRec(_) | Packet::PubComp(_) => Ok(None),
        Packet::Subscribe(s) => {
            let mut codes = Vec::with_capacity(s.filters.len());
            for (i, f) in s.filters.iter().enumerate() {
                // More filters than a client may hold are refused unread: each granted one
                // is a Zenoh subscription.
                if i >= MAX_SUBSCRIPTIONS_PER_CLIENT {
                    if i == MAX_SUBSCRIPTIONS_PER_CLIENT {
                        let n = s.filters.len();
                        refuse("subscribe_too_many", &format!("{n} filters in one SUBSCRIBE"));
                    }
                    codes.push(SubscribeReasonCode::Failure);
                    continue;
                }
                codes.push(subscribe(f, identity, ctx, outbox, subscriptions, &refuse).await);
            }
            Ok(Some(Packet::SubAck(SubAck::new(s.pkid, codes))))
        }
        Packet::Unsubscribe(u) => {
            subscriptions.retain(|s| !u.topics.contains(&s.filter));
            Ok(Some(Packet::UnsubAck(UnsubAck::new(u.pkid))))
        }
        Packet::PingReq => Ok(Some(Packet::PingResp)),
        Packet::Disconnect => Err("DISCONNECT".into()),
        other => {
            // The packet's name only: a second CONNECT carries a password.
            refuse("malformed", &format!("unexpected {}", packet_name(&other)));
            Err("a packet a client never sends".into())
        }
    }
}

/// Checks one PUBLISH and puts it on Zenoh (or counts why not).
async fn forward(
    p: &Publish,
    identity: MqttIdentity,
    ctx: &Arc<Ctx>,
    refuse: &impl Fn(&'static str, &str),
) {
    let kind = match publish_rule(&ctx.settings.keys, identity, &p.topic) {
        Ok(k) => k,
        Err(why) => {
            let reason = match why {
                TopicRefusal::OtherRobot { .. } => "publish_other_robot",
                TopicRefusal::Unknown(_) => "publish_unknown_topic",
                _ => "publish_not_allowed",
            };
            return refuse(reason, &format!("PUBLISH on `{}`: {why}", p.topic));
        }
    };
    let MqttIdentity::Robot(own) = identity else { return };
    if let Err(why) = check_payload(kind, own, &p.payload) {
        return refuse("malformed_payload", &format!("PUBLISH on `{}`: {why}", p.topic));
    }
    let key = format!("{}/{}", ctx.settings.keys.root(), p.topic);
    let delivery =
        if kind.latest_wins() { bus::Delivery::Droppable } else { bus::Delivery::Reliable };
    let n = p.payload.len();
    if bus::publish_bytes(&ctx.session, &key, p.payload.to_vec(), &ctx.bus, delivery).await {
        ctx.counters.forwarded.fetch_add(1, Ordering::Relaxed);
        ctx.counters.forwarded_bytes.fetch_add(n as u64, Ordering::Relaxed);
    } else {
        refuse("zenoh_put_failed", &format!("put on {key} failed"));
    }
}

/// Decodes and checks a robot's payload, and that it is about the robot whose topic it
/// came on.
pub fn check_payload(kind: RobotPublication, own: RobotId, payload: &[u8]) -> Result<(), String> {
    let robot = match kind {
        RobotPublication::Scan => bus::decode::<Scan>(payload).map(|m| Some(m.robot)),
        RobotPublication::Pose => bus::decode::<PoseEstimate>(payload).map(|m| Some(m.robot)),
        RobotPublication::Status => bus::decode::<RobotStatus>(payload).map(|m| Some(m.robot)),
        RobotPublication::Telemetry => bus::decode::<Telemetry>(payload).map(|m| Some(m.robot)),
        RobotPublication::Info => bus::decode::<NodeInfo>(payload).map(|m| match m.node {
            NodeRole::Robot(r) => Some(r),
            _ => None,
        }),
    }
    .map_err(|r| format!("{:?}: {}", r.reason, r.detail))?;
    match robot {
        Some(r) if r == own => Ok(()),
        Some(r) => Err(format!("a {} of robot {r} on robot {own}'s topic", kind.name())),
        None => Err(format!("a {} that is not a robot's", kind.name())),
    }
}

/// Grants (a Zenoh subscriber feeding the client's queue) or refuses one filter.
async fn subscribe(
    f: &rumqttc::SubscribeFilter,
    identity: MqttIdentity,
    ctx: &Arc<Ctx>,
    outbox: &Arc<Outbox>,
    subscriptions: &mut Vec<Subscription>,
    refuse: &impl Fn(&'static str, &str),
) -> SubscribeReasonCode {
    if f.path.len() > MAX_FILTER_BYTES {
        refuse("subscribe_not_allowed", &format!("SUBSCRIBE of a {}-byte filter", f.path.len()));
        return SubscribeReasonCode::Failure;
    }
    let key_expr = match subscribe_rule(&ctx.settings.keys, identity, &f.path) {
        Ok(k) => k,
        Err(why) => {
            refuse("subscribe_not_allowed", &format!("SUBSCRIBE `{}`: {why}", f.path));
            return SubscribeReasonCode::Failure;
        }
    };
    // A filter held already stays as it is (declaring it again would cost a Zenoh
    // subscription round for nothing; its QoS is the first one's).
    if let Some(held) = subscriptions.iter().find(|s| s.filter == f.path) {
        return SubscribeReasonCode::Success(held.qos);
    }
    if subscriptions.len() >= MAX_SUBSCRIPTIONS_PER_CLIENT {
        refuse(
            "subscribe_too_many",
            &format!(
                "SUBSCRIBE `{}`: more than {MAX_SUBSCRIPTIONS_PER_CLIENT} subscriptions",
                f.path
            ),
        );
        return SubscribeReasonCode::Failure;
    }
    let qos = if f.qos == QoS::AtMostOnce { QoS::AtMostOnce } else { QoS::AtLeastOnce };
    let prefix = ctx.settings.keys.root().len() + 1;
    let (outbox, counters, keys) =
        (outbox.clone(), ctx.counters.clone(), ctx.settings.keys.clone());
    let robot = match identity {
        MqttIdentity::Robot(r) => Some(r),
        MqttIdentity::Viewer => None,
    };
    let sub = ctx
        .session
        .declare_subscriber(key_expr.clone())
        .callback(move |sample| {
            let key = sample.key_expr().as_str();
            let payload = sample.payload().to_bytes();
            if payload.len() > protocol::codec::MAX_MESSAGE_BYTES {
                counters.refuse("delivery_oversized");
                return;
            }
            // A robot is a small computer: it gets only what it can use.
            if let Some(own) = robot
                && !deliverable_to_robot(&keys, own, key, &payload)
            {
                counters.refuse("delivery_invalid");
                return;
            }
            let d = Delivery {
                topic: key[prefix..].to_string(),
                payload: Bytes::from(payload.into_owned()),
                qos,
                latest_wins: robot.is_some()
                    && matches!(keys.parse(key), Some(Topic::RobotPath(_))),
            };
            if !outbox.push(d) {
                counters.refuse("delivery_queue_full");
            }
        })
        .await;
    match sub {
        Ok(s) => {
            tracing::debug!(client = %identity, filter = f.path, key_expr, "subscribed");
            subscriptions.push(Subscription { filter: f.path.clone(), qos, _subscriber: s });
            SubscribeReasonCode::Success(qos)
        }
        Err(e) => {
            refuse("zenoh_subscribe_failed", &format!("SUBSCRIBE `{}`: {e}", f.path));
            SubscribeReasonCode::Failure
        }
    }
}

/// A path for this robot, or a `control` that decodes.
fn deliverable_to_robot(keys: &KeySpace, own: RobotId, key: &str, payload: &[u8]) -> bool {
    match keys.parse(key) {
        Some(Topic::RobotPath(r)) => {
            r == own && bus::decode::<TargetAssignment>(payload).is_ok_and(|a| a.robot == own)
        }
        Some(Topic::Control) => bus::decode::<protocol::Control>(payload).is_ok(),
        _ => false,
    }
}
