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

pub use zenoh;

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
    /// A Zenoh JSON5 config file; the options above are applied on top of it.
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
}

impl BusArgs {
    /// The key space.
    pub fn keys(&self) -> Result<KeySpace, BusError> {
        Ok(KeySpace::new(&self.root)?)
    }

    /// The Zenoh configuration these options describe.
    pub fn zenoh_config(&self) -> Result<zenoh::Config, BusError> {
        let z = |e: zenoh::Error| BusError::Zenoh(e.to_string());
        let mut config = match &self.zenoh_config {
            Some(path) => zenoh::Config::from_file(path).map_err(z)?,
            None => zenoh::Config::default(),
        };
        let json = |v: &[String]| {
            format!("[{}]", v.iter().map(|e| format!("\"{e}\"")).collect::<Vec<_>>().join(","))
        };
        config.insert_json5("mode", "\"peer\"").map_err(z)?;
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
        Ok(config)
    }

    /// Opens the session.
    pub async fn open(&self) -> Result<zenoh::Session, BusError> {
        let config = self.zenoh_config()?;
        zenoh::open(config).await.map_err(|e| BusError::Zenoh(e.to_string()))
    }
}

/// Logs to stderr, `RUST_LOG` style filter (default `info`).
pub fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,zenoh=warn"));
    let _ =
        tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).try_init();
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

    /// A rejection: counted and logged with the key.
    pub fn reject(&self, key: &str, rejected: &Rejected) {
        tracing::warn!(key, reason = ?rejected.reason, "dropped input: {}", rejected.detail);
        if let Ok(mut map) = self.rejected.lock() {
            *map.entry(rejected.reason).or_insert(0) += 1;
        }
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
    /// Payload.
    pub payload: Vec<u8>,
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
            deliver(Inbound {
                key: sample.key_expr().as_str().to_string(),
                payload: sample.payload().to_bytes().to_vec(),
            });
        })
        .await
        .map_err(|e| BusError::Zenoh(e.to_string()))
}
