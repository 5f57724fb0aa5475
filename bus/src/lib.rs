//! The Zenoh edge shared by `agent`, `coordinator` and `sim-fleet`: one way to open a
//! session, one way to publish a message, one way to turn a sample into a checked
//! message or a counted rejection.
//!
//! Sessions are peers. With no endpoint given they listen on an OS-chosen loopback port
//! and find each other by multicast scouting (one laptop, nothing to start). Tests and
//! multi-process runs pass explicit `tcp/127.0.0.1:<port>` endpoints and `--no-multicast`
//! (multicast discovery can take seconds or fail to bind in CI); `--connect` to a router
//! joins a lab network.

use protocol::check::Check;
use protocol::codec::{self, DecodeError, WireMessage};
use protocol::keys::KeySpace;
use protocol::{RejectCount, RejectReason};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};

pub mod inbox;

pub use inbox::Inbox;
pub use zenoh;

/// Largest message Zenoh reassembles: the codec's limit plus room for Zenoh's own framing.
pub const MAX_REASSEMBLED_BYTES: usize = codec::MAX_MESSAGE_BYTES + 64 * 1024;

/// Zenoh connection options (flattened into every binary's command line).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct BusArgs {
    /// Endpoint to connect to (repeatable), e.g. `tcp/127.0.0.1:7447` or a router.
    #[arg(long = "connect", value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Endpoint to listen on (repeatable); default: an OS-chosen loopback TCP port.
    #[arg(long = "listen", value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Turn multicast scouting off (use explicit endpoints only).
    #[arg(long)]
    pub no_multicast: bool,
    /// A Zenoh JSON5 config file (e.g. one identity's file of a lab folder written by
    /// `fleet-deploy secure`); the options above are applied on top of it, and its `mode`
    /// is kept (peer when it names none).
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
    /// Key-space root: several fleets can share one network.
    #[arg(long, default_value = "fleet")]
    pub root: String,
}

/// Why the bus could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    /// Bad key-space root.
    #[error("invalid --root: {0}")]
    Root(#[from] protocol::IdError),
    /// Zenoh refused the configuration or could not open.
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// The `--zenoh-config` file is missing or not a Zenoh config.
    #[error("--zenoh-config {path}: {reason}")]
    ConfigFile {
        /// The file given.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// The `--zenoh-config` file is another identity's.
    #[error(
        "--zenoh-config {path}: it is `{user}`'s file, and this process runs as `{expected}`: give it {expected}.json5 of the lab folder"
    )]
    Identity {
        /// The file given.
        path: PathBuf,
        /// The user name in it.
        user: String,
        /// The identity this process is.
        expected: String,
    },
    /// A `--connect` or `--listen` endpoint that cannot work.
    #[error("{option} {endpoint}: {reason}")]
    Endpoint {
        /// `--connect` or `--listen`.
        option: &'static str,
        /// The endpoint given.
        endpoint: String,
        /// What is wrong with it, and the form that works.
        reason: String,
    },
}

/// Protocols whose address is `host:port`.
const HOST_PORT_PROTOCOLS: &[&str] = &["tcp", "udp", "tls", "quic", "ws"];

/// Checks one endpoint's form, `PROTOCOL/ADDRESS`, and for IP protocols `HOST:PORT` with a
/// port (0 only to listen on: the OS picks one). Zenoh would accept some of these and
/// then fail late (a connect endpoint without a port retries forever in silence).
///
/// ```
/// use bus::check_endpoint;
/// assert!(check_endpoint("--connect", "tcp/127.0.0.1:7447").is_ok());
/// assert!(check_endpoint("--connect", "tcp/[::1]:7447").is_ok());
/// assert!(check_endpoint("--listen", "tcp/127.0.0.1:0").is_ok());
/// assert!(check_endpoint("--connect", "tcp/127.0.0.1").is_err());
/// assert!(check_endpoint("--connect", "tcp/127.0.0.1:0").is_err());
/// assert!(check_endpoint("--connect", "127.0.0.1:7447").is_err());
/// ```
pub fn check_endpoint(option: &'static str, endpoint: &str) -> Result<(), BusError> {
    let bad =
        |reason: String| BusError::Endpoint { option, endpoint: endpoint.to_string(), reason };
    // Zenoh endpoints may carry `?metadata` or `#config` after the address.
    let locator = endpoint.split(['?', '#']).next().unwrap_or_default();
    let Some((proto, addr)) = locator.split_once('/') else {
        return Err(bad("expected PROTOCOL/ADDRESS, e.g. tcp/127.0.0.1:7447".into()));
    };
    if proto.is_empty() || addr.is_empty() {
        return Err(bad("expected PROTOCOL/ADDRESS, e.g. tcp/127.0.0.1:7447".into()));
    }
    if HOST_PORT_PROTOCOLS.contains(&proto) {
        let Some((host, port)) = addr.rsplit_once(':') else {
            return Err(bad(format!(
                "no port: use {proto}/{addr}:7447 (or the port it listens on)"
            )));
        };
        let port: u16 =
            port.parse().map_err(|_| bad(format!("port `{port}` is not a number in 0..=65535")))?;
        if host.is_empty() || host == "[]" {
            return Err(bad(format!("no host: use {proto}/127.0.0.1:{port}")));
        }
        if port == 0 && option == "--connect" {
            return Err(bad("port 0 can be listened on, not connected to".into()));
        }
    }
    Ok(())
}

impl BusArgs {
    /// The key space.
    pub fn keys(&self) -> Result<KeySpace, BusError> {
        Ok(KeySpace::new(&self.root)?)
    }

    /// Checks everything that can be checked before a session opens: the root, every
    /// endpoint's form, and that the config file exists and is a Zenoh config. Each
    /// error names the option and the value.
    pub fn validate(&self) -> Result<(), BusError> {
        self.keys()?;
        for e in &self.connect {
            check_endpoint("--connect", e)?;
        }
        for e in &self.listen {
            check_endpoint("--listen", e)?;
        }
        self.zenoh_config().map(|_| ())
    }

    /// The Zenoh configuration these options describe.
    pub fn zenoh_config(&self) -> Result<zenoh::Config, BusError> {
        let z = |e: zenoh::Error| BusError::Zenoh(e.to_string());
        let mut config = match &self.zenoh_config {
            Some(path) => {
                let file = |reason: String| BusError::ConfigFile { path: path.clone(), reason };
                if !path.is_file() {
                    return Err(file(if path.exists() {
                        "not a file".into()
                    } else {
                        "no such file".into()
                    }));
                }
                zenoh::Config::from_file(path).map_err(|e| file(e.to_string()))?
            }
            None => zenoh::Config::default(),
        };
        let json = |v: &[String]| {
            format!("[{}]", v.iter().map(|e| format!("\"{e}\"")).collect::<Vec<_>>().join(","))
        };
        // Peer mode unless a config file chooses (a lab's secure files make every process
        // a client of the router).
        if self.zenoh_config.is_none() {
            config.insert_json5("mode", "\"peer\"").map_err(z)?;
        }
        if !self.connect.is_empty() {
            config.insert_json5("connect/endpoints", &json(&self.connect)).map_err(z)?;
        }
        let listen = if self.listen.is_empty() && self.zenoh_config.is_none() {
            vec!["tcp/127.0.0.1:0".to_string()]
        } else {
            self.listen.clone()
        };
        if !listen.is_empty() {
            config.insert_json5("listen/endpoints", &json(&listen)).map_err(z)?;
        }
        if self.no_multicast {
            config.insert_json5("scouting/multicast/enabled", "false").map_err(z)?;
        }
        // Zenoh reassembles fragmented messages up to 1 GiB by default: a peer could make
        // every process hold that much per message. Nothing larger than the codec's limit
        // is ever a fleet message, so nothing larger is reassembled (whatever a config
        // file says).
        config
            .insert_json5("transport/link/rx/max_message_size", &MAX_REASSEMBLED_BYTES.to_string())
            .map_err(z)?;
        Ok(config)
    }

    /// The user name the `--zenoh-config` file authenticates with, if it names one.
    pub fn username(&self) -> Result<Option<String>, BusError> {
        if self.zenoh_config.is_none() {
            return Ok(None);
        }
        let user = self.zenoh_config()?.get_json("transport/auth/usrpwd/user").unwrap_or_default();
        let user = user.trim_matches('"');
        Ok((!user.is_empty() && user != "null").then(|| user.to_string()))
    }

    /// Refuses another identity's file: a process started with it would be refused every
    /// key by the router's access control and look alive while doing nothing.
    pub fn check_identity(&self, expected: &str) -> Result<(), BusError> {
        match (self.username()?, &self.zenoh_config) {
            (Some(user), Some(path)) if user != expected => {
                Err(BusError::Identity { path: path.clone(), user, expected: expected.to_string() })
            }
            _ => Ok(()),
        }
    }

    /// Opens the session (after [`BusArgs::validate`]), logging what it listens on and
    /// connects to.
    pub async fn open(&self) -> Result<zenoh::Session, BusError> {
        self.validate()?;
        let config = self.zenoh_config()?;
        tracing::debug!(connect = ?self.connect, listen = ?self.listen, "opening the Zenoh session");
        zenoh::open(config).await.map_err(|e| {
            let why = without_source_locations(&e.to_string());
            if self.listen.is_empty() {
                BusError::Zenoh(why)
            } else {
                // The usual cause: the port is taken (another process listens on it).
                BusError::Zenoh(format!("{why} (listening on {})", self.listen.join(", ")))
            }
        })
    }

    /// A one-line description of where the session looks for peers, for messages about
    /// peers that do not show up.
    pub fn describe_peers(&self) -> String {
        if let (Some(file), true) = (&self.zenoh_config, self.connect.is_empty()) {
            return format!(
                "the network of --zenoh-config {} (for a lab's identity file: is its router up, \
                 and is --root the root the lab was written for? its access control grants \
                 nothing under any other)",
                file.display()
            );
        }
        let scouting =
            if self.no_multicast { "multicast scouting off" } else { "multicast scouting" };
        if self.connect.is_empty() {
            format!("no --connect endpoint, {scouting}")
        } else {
            format!("connecting to {}, {scouting}", self.connect.join(", "))
        }
    }
}

/// A Zenoh error message without the ` at /…/file.rs:NN.` locations it appends (the
/// build machine's paths say nothing to a user).
///
/// ```
/// let e = "listener failed: [busy at /root/.cargo/x/tcp.rs:61.] at /root/y/unicast.rs:338.";
/// assert_eq!(bus::without_source_locations(e), "listener failed: [busy]");
/// ```
pub fn without_source_locations(message: &str) -> String {
    let mut out = String::with_capacity(message.len());
    let mut rest = message;
    while let Some(i) = rest.find(" at /") {
        out.push_str(&rest[..i]);
        let tail = &rest[i + 4..];
        // The location ends after `.rs:<digits>` and an optional `.`.
        match tail.find(".rs:") {
            Some(j) => {
                let after = &tail[j + 4..];
                let digits = after.bytes().take_while(u8::is_ascii_digit).count();
                let mut end = j + 4 + digits;
                if tail[end..].starts_with('.') {
                    end += 1;
                }
                rest = &tail[end..];
            }
            None => {
                out.push_str(&rest[i..]);
                rest = "";
            }
        }
    }
    out.push_str(rest);
    out.trim_end().to_string()
}

/// Logs to stderr, `RUST_LOG` style filter (default `info`).
pub fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,zenoh=warn"));
    // Colour codes only on a terminal: redirected to a log file they are noise.
    let ansi = std::io::IsTerminal::is_terminal(&std::io::stderr());
    // A log line that cannot be written (a full disk under a redirected stderr) is lost;
    // reporting it would `eprintln!` to the same full stderr, which panics: a full disk
    // ended the coordinator with exit status 101.
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(ansi)
        .log_internal_errors(false)
        .try_init();
}

/// A rejected input.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{reason:?}: {detail}")]
pub struct Rejected {
    /// Counted reason.
    pub reason: RejectReason,
    /// For the log.
    pub detail: String,
}

/// The reason a decode error is counted under.
pub fn reason_of(e: &DecodeError) -> RejectReason {
    match e {
        DecodeError::Oversized { .. } => RejectReason::Oversized,
        DecodeError::UnsupportedVersion { .. } => RejectReason::WrongVersion,
        DecodeError::WrongKind { .. } => RejectReason::WrongKind,
        _ => RejectReason::Undecodable,
    }
}

/// Decodes and checks a payload as `M`.
pub fn decode<M: WireMessage + Check>(payload: &[u8]) -> Result<M, Rejected> {
    let msg: M = codec::decode(payload)
        .map_err(|e| Rejected { reason: reason_of(&e), detail: e.to_string() })?;
    msg.check().map_err(|e| Rejected { reason: RejectReason::Invalid, detail: e.to_string() })?;
    Ok(msg)
}

/// Traffic and rejection counters of one node (shared between its tasks).
#[derive(Debug, Default)]
pub struct Counters {
    accepted: AtomicU64,
    bytes_in: AtomicU64,
    published: AtomicU64,
    bytes_out: AtomicU64,
    publish_failed: AtomicU64,
    rejected: Mutex<BTreeMap<RejectReason, u64>>,
}

impl Counters {
    /// An accepted input of `bytes`.
    pub fn accepted(&self, bytes: usize) {
        self.accepted.fetch_add(1, Ordering::Relaxed);
        self.bytes_in.fetch_add(bytes as u64, Ordering::Relaxed);
    }

    /// A publication of `bytes`.
    pub fn published(&self, bytes: usize) {
        self.published.fetch_add(1, Ordering::Relaxed);
        self.bytes_out.fetch_add(bytes as u64, Ordering::Relaxed);
    }

    /// A publication that failed (counted and logged; the caller retries or moves on,
    /// never ends the process).
    pub fn publish_failed(&self, key: &str, error: &dyn std::fmt::Display) {
        self.publish_failed.fetch_add(1, Ordering::Relaxed);
        tracing::warn!(key, "publication failed: {error}");
    }

    /// Publications that failed since start.
    pub fn publish_failures(&self) -> u64 {
        self.publish_failed.load(Ordering::Relaxed)
    }

    /// A rejection: counted and logged with the key.
    pub fn reject(&self, key: &str, rejected: &Rejected) {
        self.reject_counted(key, rejected);
    }

    /// [`reject`](Self::reject), returning how many of its reason there were so far.
    pub fn reject_counted(&self, key: &str, rejected: &Rejected) -> u64 {
        let n = match self.rejected.lock() {
            Ok(mut map) => {
                let n = map.entry(rejected.reason).or_insert(0);
                *n += 1;
                *n
            }
            Err(_) => 0,
        };
        // Every rejection is counted; the log names the first ones of each reason and then
        // every 1000th, so a flood cannot turn into a flood of log lines.
        if n <= 20 || n.is_multiple_of(1000) {
            tracing::warn!(key, reason = ?rejected.reason, count = n, "dropped input: {}", rejected.detail);
        }
        n
    }

    /// (accepted, bytes in, published, bytes out).
    pub fn traffic(&self) -> (u64, u64, u64, u64) {
        (
            self.accepted.load(Ordering::Relaxed),
            self.bytes_in.load(Ordering::Relaxed),
            self.published.load(Ordering::Relaxed),
            self.bytes_out.load(Ordering::Relaxed),
        )
    }

    /// Rejections so far, by reason.
    pub fn rejections(&self) -> Vec<RejectCount> {
        self.rejected
            .lock()
            .map(|m| m.iter().map(|(&reason, &count)| RejectCount { reason, count }).collect())
            .unwrap_or_default()
    }

    /// Total rejections.
    pub fn rejected_total(&self) -> u64 {
        self.rejections().iter().map(|r| r.count).sum()
    }
}

/// Encodes and publishes `msg` on `key` (reliable, blocking on congestion: scans, maps and
/// paths must not be dropped by a full queue). Returns the payload size.
pub async fn put<M: WireMessage>(
    session: &zenoh::Session,
    key: &str,
    msg: &M,
    counters: &Counters,
) -> Result<usize, BusError> {
    put_with(session, key, msg, counters, zenoh::qos::CongestionControl::Block).await
}

/// Publishes a message where only the latest matters (counters, the whole global map):
/// a congested receiver misses it instead of stalling the publisher (a slow viewer must
/// never hold up the coordinator).
pub async fn put_latest<M: WireMessage>(
    session: &zenoh::Session,
    key: &str,
    msg: &M,
    counters: &Counters,
) -> Result<usize, BusError> {
    put_with(session, key, msg, counters, zenoh::qos::CongestionControl::Drop).await
}

/// How a publication treats a congested receiver.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Delivery {
    /// Wait for room (Zenoh closes a link that stays full for 5 s). A subscriber that never
    /// reads stalls the publisher that long: only for test harnesses such as the
    /// simulator's robots.
    Reliable,
    /// Drop for that receiver if its link stays full for a millisecond (congestion is per
    /// link: a healthy receiver still gets it). What the fleet's processes publish: a
    /// subscriber that never reads can never stall them; targets and paths are re-sent
    /// until acknowledged, maps and counters superseded, and a local map that never came
    /// is planned around after the coordinator's scan wait.
    Droppable,
}

/// Publishes already encoded `bytes` on `key`. A failure is counted and logged, never
/// returned: no publication may end a long-running process. Returns whether it went out.
pub async fn publish_bytes(
    session: &zenoh::Session,
    key: &str,
    bytes: Vec<u8>,
    counters: &Counters,
    delivery: Delivery,
) -> bool {
    let n = bytes.len();
    let congestion = match delivery {
        Delivery::Reliable => zenoh::qos::CongestionControl::Block,
        Delivery::Droppable => zenoh::qos::CongestionControl::Drop,
    };
    match session.put(key, bytes).congestion_control(congestion).await {
        Ok(()) => {
            counters.published(n);
            true
        }
        Err(e) => {
            counters.publish_failed(key, &e);
            false
        }
    }
}

/// Encodes and publishes `msg` (see [`publish_bytes`]); an encoding failure (a message
/// over the codec's size limit) is counted the same way.
pub async fn publish<M: WireMessage>(
    session: &zenoh::Session,
    key: &str,
    msg: &M,
    counters: &Counters,
    delivery: Delivery,
) -> bool {
    match codec::encode(msg) {
        Ok(bytes) => publish_bytes(session, key, bytes, counters, delivery).await,
        Err(e) => {
            counters.publish_failed(key, &e);
            false
        }
    }
}

async fn put_with<M: WireMessage>(
    session: &zenoh::Session,
    key: &str,
    msg: &M,
    counters: &Counters,
    congestion: zenoh::qos::CongestionControl,
) -> Result<usize, BusError> {
    let bytes = codec::encode(msg).map_err(|e| BusError::Zenoh(e.to_string()))?;
    let n = bytes.len();
    session
        .put(key, bytes)
        .congestion_control(congestion)
        .await
        .map_err(|e| BusError::Zenoh(e.to_string()))?;
    counters.published(n);
    Ok(n)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn another_identitys_config_file_is_refused_and_a_plain_one_names_nobody() {
        let dir = std::env::temp_dir().join(format!("fleet-bus-identity-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("robot-1.json5");
        std::fs::write(
            &file,
            r#"{ mode: "client", transport: { auth: { usrpwd: { user: "robot-1", password: "x" } } } }"#,
        )
        .unwrap();
        let args = BusArgs { zenoh_config: Some(file.clone()), ..BusArgs::default() };
        assert_eq!(args.username().unwrap().as_deref(), Some("robot-1"));
        assert!(args.check_identity("robot-1").is_ok());
        let e = args.check_identity("agent-0").unwrap_err().to_string();
        assert!(e.contains("`robot-1`'s file") && e.contains("agent-0.json5"), "{e}");
        let plain = dir.join("plain.json5");
        std::fs::write(&plain, "{ scouting: { gossip: { enabled: false } } }").unwrap();
        let args = BusArgs { zenoh_config: Some(plain), ..BusArgs::default() };
        assert_eq!(args.username().unwrap(), None);
        assert!(args.check_identity("agent-0").is_ok());
        assert!(BusArgs::default().check_identity("agent-0").is_ok());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn garbage_is_counted_by_reason() {
        let c = Counters::default();
        let r = decode::<protocol::Scan>(b"hello").unwrap_err();
        assert_eq!(r.reason, RejectReason::Undecodable);
        c.reject(&KeySpace::default().key(protocol::keys::Topic::Scan(protocol::RobotId(1))), &r);
        let mut wrong = codec::encode(&protocol::Control::Pause).unwrap_or_default();
        let r = decode::<protocol::Scan>(&wrong).unwrap_err();
        assert_eq!(r.reason, RejectReason::WrongKind);
        wrong[1] = 99;
        assert_eq!(
            decode::<protocol::Control>(&wrong).unwrap_err().reason,
            RejectReason::WrongVersion
        );
        assert_eq!(c.rejected_total(), 1);
    }

    #[test]
    fn default_config_is_a_loopback_peer() {
        let args = BusArgs { no_multicast: true, root: "fleet".into(), ..BusArgs::default() };
        let config = args.zenoh_config().unwrap_or_else(|e| panic!("{e}"));
        let text = format!("{config}");
        assert!(text.contains("127.0.0.1"), "{text}");
    }
}

/// A received sample: its key and payload bytes.
#[derive(Debug, Clone)]
pub struct Inbound {
    /// Concrete key.
    pub key: String,
    /// Payload (empty when `oversized`).
    pub payload: Vec<u8>,
    /// Set to the payload's length when it exceeded the codec's limit: such a payload is
    /// never copied out of Zenoh.
    pub oversized: Option<usize>,
}

impl Inbound {
    /// Decodes and checks the payload as `M` (an oversized one is rejected as such).
    pub fn decode<M: WireMessage + Check>(&self) -> Result<M, Rejected> {
        if let Some(len) = self.oversized {
            return Err(Rejected {
                reason: RejectReason::Oversized,
                detail: format!(
                    "payload of {len} bytes exceeds the {}-byte limit",
                    codec::MAX_MESSAGE_BYTES
                ),
            });
        }
        decode(&self.payload)
    }

    /// Bytes the sample occupied on the wire.
    pub fn len(&self) -> usize {
        self.oversized.unwrap_or(self.payload.len())
    }

    /// Whether the payload is empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// What [`serve_latest`] serves: one message, or its parts in order. Zenoh's bytes are
/// shared, not copied, by every answer.
pub type Served = std::sync::Arc<Mutex<Vec<zenoh::bytes::ZBytes>>>;

/// Serves the payloads held in `latest` to every query on `key_expr`, until the session
/// closes. The holder replaces them as it goes; a query gets whatever is held when it
/// arrives (nothing while it is empty).
pub async fn serve_latest(
    session: &zenoh::Session,
    key_expr: &str,
    latest: Served,
) -> Result<(), BusError> {
    let queryable = session
        .declare_queryable(key_expr.to_string())
        .await
        .map_err(|e| BusError::Zenoh(e.to_string()))?;
    tokio::spawn(async move {
        while let Ok(query) = queryable.recv_async().await {
            let payloads = latest.lock().map(|b| b.clone()).unwrap_or_default();
            let key = query.key_expr().clone();
            // One query at a time, each answer sharing the held bytes.
            for bytes in payloads {
                if let Err(e) = query.reply(key.clone(), bytes).await {
                    tracing::warn!(key = %key, "query reply failed: {e}");
                    break;
                }
            }
        }
    });
    Ok(())
}

/// Asks `key_expr` and returns every reply's payload in arrival order, waiting at most
/// `timeout`. Replies are not consolidated: a message served in parts comes as several
/// replies on one key, and Zenoh's default would keep only the last of them. Replies over
/// one message's limit are not copied, and copying stops once the replies add up to the
/// largest message sent in parts (whoever else answers cannot make us hold more).
pub async fn get_all(
    session: &zenoh::Session,
    key_expr: &str,
    timeout: std::time::Duration,
) -> Result<Vec<Vec<u8>>, BusError> {
    let replies = session
        .get(key_expr.to_string())
        .consolidation(zenoh::query::ConsolidationMode::None)
        .timeout(timeout)
        .await
        .map_err(|e| BusError::Zenoh(e.to_string()))?;
    let mut payloads = Vec::new();
    let mut held = 0usize;
    while let Ok(reply) = replies.recv_async().await {
        let Ok(sample) = reply.result() else { continue };
        let len = sample.payload().len();
        if !(codec::HEADER_LEN..=codec::MAX_MESSAGE_BYTES).contains(&len) {
            continue;
        }
        // (Each reply also costs its bookkeeping: many tiny ones count too.)
        held += len + 64;
        if held > codec::MAX_ASSEMBLED_BYTES + codec::MAX_MESSAGE_BYTES {
            break;
        }
        payloads.push(sample.payload().to_bytes().to_vec());
    }
    Ok(payloads)
}

/// Subscribes to `key_expr` with a callback that hands each sample to `deliver`
/// (typically the sender of an unbounded channel). Callbacks never block Zenoh's network
/// threads, and several subscriptions feeding one channel keep their arrival order. Keep
/// the returned handle: dropping it ends the subscription.
pub async fn subscribe<F>(
    session: &zenoh::Session,
    key_expr: &str,
    deliver: F,
) -> Result<zenoh::pubsub::Subscriber<()>, BusError>
where
    F: Fn(Inbound) + Send + Sync + 'static,
{
    session
        .declare_subscriber(key_expr.to_string())
        .callback(move |sample| {
            let len = sample.payload().len();
            let key = sample.key_expr().as_str().to_string();
            deliver(if len > codec::MAX_MESSAGE_BYTES {
                Inbound { key, payload: Vec::new(), oversized: Some(len) }
            } else {
                Inbound { key, payload: sample.payload().to_bytes().to_vec(), oversized: None }
            });
        })
        .await
        .map_err(|e| BusError::Zenoh(e.to_string()))
}

/// Subscribes to `key_expr` into a bounded [`Inbox`], filed by key: `wrap` turns a sample
/// into the queue's item (or `None` to drop it uncounted, e.g. a key outside the table),
/// and every input the queue drops to make room is counted as
/// [`RejectReason::Overflow`].
pub async fn subscribe_into<T, F>(
    session: &zenoh::Session,
    key_expr: &str,
    inbox: &std::sync::Arc<Inbox<T>>,
    counters: &std::sync::Arc<Counters>,
    wrap: F,
) -> Result<zenoh::pubsub::Subscriber<()>, BusError>
where
    T: Send + 'static,
    F: Fn(Inbound) -> Option<T> + Send + Sync + 'static,
{
    let (inbox, counters) = (inbox.clone(), counters.clone());
    subscribe(session, key_expr, move |m| {
        let (source, len) = (m.key.clone(), m.len());
        let Some(item) = wrap(m) else { return };
        for (key, _) in inbox.push(&source, item, len) {
            counters.reject(
                &key,
                &Rejected {
                    reason: RejectReason::Overflow,
                    detail: "input queue of this key full: its oldest input dropped".into(),
                },
            );
        }
    })
    .await
}

/// Resolves when the process should leave: Ctrl-C (SIGINT), SIGTERM, or — with
/// `watch_stdin` — standard input closing. A parent that starts a fleet process with a
/// pipe as its standard input (as `sim-fleet --processes` does) thereby takes it along
/// when it dies, however it dies (a `kill -9` included). Create it once and poll the same
/// future in a loop (`std::pin::pin!`): each call starts a watcher. Returns what happened,
/// for the log.
pub async fn shutdown_signal(watch_stdin: bool) -> &'static str {
    let stdin_closed = async {
        if !watch_stdin {
            return std::future::pending::<()>().await;
        }
        let (tx, rx) = tokio::sync::oneshot::channel();
        // A thread, not tokio's stdin: a blocking read that ends with the process.
        let spawned = std::thread::Builder::new().name("stdin-watch".into()).spawn(move || {
            let mut buf = [0u8; 256];
            let mut stdin = std::io::stdin();
            while matches!(std::io::Read::read(&mut stdin, &mut buf), Ok(n) if n > 0) {}
            let _ = tx.send(());
        });
        if spawned.is_err() {
            return std::future::pending::<()>().await;
        }
        let _ = rx.await;
    };
    let terminated = async {
        #[cfg(unix)]
        if let Ok(mut term) =
            tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        {
            term.recv().await;
            return;
        }
        std::future::pending::<()>().await;
    };
    tokio::select! {
        _ = tokio::signal::ctrl_c() => "interrupted (SIGINT)",
        () = terminated => "terminated (SIGTERM)",
        () = stdin_closed => "standard input closed (the parent process is gone)",
    }
}

/// An error and its causes on one line, each cause once (a context that already quotes
/// its cause does not get it repeated): what the fleet's binaries print on failure.
///
/// ```
/// let e = std::io::Error::other("disk full");
/// assert_eq!(bus::error_line(&e), "disk full");
/// ```
pub fn error_line(e: &(dyn std::error::Error + 'static)) -> String {
    let mut parts: Vec<String> = Vec::new();
    let mut next = Some(e);
    while let Some(cause) = next {
        let text = cause.to_string();
        if !parts.iter().any(|p| p.contains(&text)) {
            parts.push(text);
        }
        next = cause.source();
    }
    parts.join(": ")
}

/// A fresh run id for a node's announcements: the wall clock's nanoseconds mixed with
/// the process id (two nodes started in one nanosecond on one machine still differ).
pub fn new_run_id() -> u64 {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos());
    #[expect(
        clippy::cast_possible_truncation,
        reason = "the low 64 bits of the clock's nanoseconds are the point"
    )]
    let low = nanos as u64;
    low ^ (u64::from(std::process::id()) << 40)
}

/// Fails unless `dir` exists (or can be created) and a file can be written in it, the
/// message naming `option`: a state, runs or output folder that does not work is found
/// before the run, not during or after it.
pub fn check_writable_dir(dir: &std::path::Path, option: &str) -> Result<(), String> {
    std::fs::create_dir_all(dir)
        .map_err(|e| format!("{option} {}: cannot create the folder: {e}", dir.display()))?;
    let probe = dir.join(format!(".fleet-write-test-{}", std::process::id()));
    std::fs::write(&probe, b"")
        .map_err(|e| format!("{option} {}: cannot write in the folder: {e}", dir.display()))?;
    let _ = std::fs::remove_file(&probe);
    Ok(())
}

/// Makes a closed standard output (`sim-fleet run | head -2`) end the process quietly
/// with the shell's status for SIGPIPE (141), as command-line tools do, instead of a
/// panic message: Rust ignores SIGPIPE, so `println!` panics on a broken pipe.
pub fn exit_quietly_on_broken_pipe() {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let message = info
            .payload()
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| info.payload().downcast_ref::<&str>().copied())
            .unwrap_or_default();
        if message.contains("failed printing to stdout") {
            if message.contains("Broken pipe") {
                std::process::exit(141);
            }
            // A full disk, a closed file: a clear error, not a panic.
            eprintln!("error: cannot write the output: {message}");
            std::process::exit(1);
        }
        default(info);
    }));
}

#[cfg(test)]
mod error_line_tests {
    use super::*;

    /// An error whose message quotes its cause (as `anyhow`'s contexts often do).
    #[derive(Debug)]
    struct Reading(std::io::Error);

    impl std::fmt::Display for Reading {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            write!(f, "reading map.yaml: {}", self.0)
        }
    }

    impl std::error::Error for Reading {
        fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
            Some(&self.0)
        }
    }

    #[test]
    fn an_unwritable_folder_is_found_naming_the_option() {
        let file = std::env::temp_dir().join(format!("fleet-not-a-dir-{}", std::process::id()));
        std::fs::write(&file, b"x").unwrap_or_else(|e| panic!("{e}"));
        let err = check_writable_dir(&file, "--state-dir").unwrap_err();
        assert!(err.contains("--state-dir") && err.contains("cannot create"), "{err}");
        let _ = std::fs::remove_file(&file);
    }

    #[test]
    fn each_cause_is_printed_once() {
        let e = Reading(std::io::Error::other("disk full"));
        assert_eq!(error_line(&e), "reading map.yaml: disk full");
    }
}
