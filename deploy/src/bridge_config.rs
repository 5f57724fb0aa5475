//! `fleet-bridge`'s configuration file (TOML). `config/bridge.toml` documents every key
//! with its default; a test checks that the file and [`BridgeConfig::default`] agree.

use serde::Deserialize;
use std::path::{Path, PathBuf};

/// The documented default file.
pub const DEFAULT_FILE: &str = include_str!("../config/bridge.toml");

/// The whole file.
#[derive(Debug, Clone, PartialEq, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct BridgeConfig {
    /// `[mqtt]`
    pub mqtt: MqttSection,
    /// `[fleet]`
    pub fleet: FleetSection,
    /// `[zenoh]`
    pub zenoh: ZenohSection,
}

/// `[mqtt]`: the MQTT server.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MqttSection {
    /// Listen address, `HOST:PORT`.
    pub listen: String,
    /// The users file.
    pub users_file: PathBuf,
    /// Largest packet accepted, bytes.
    pub max_packet_bytes: usize,
    /// Most clients at once.
    pub max_clients: usize,
    /// Seconds to finish TLS and send CONNECT.
    pub connect_timeout_s: f64,
    /// Longest keep-alive granted, seconds.
    pub max_keep_alive_s: u16,
    /// Deliveries queued per client.
    pub queue_per_client: usize,
    /// Payload bytes queued per client.
    pub queue_bytes_per_client: usize,
    /// `[mqtt.tls]`
    pub tls: TlsSection,
}

impl Default for MqttSection {
    fn default() -> Self {
        Self {
            listen: "0.0.0.0:1883".into(),
            users_file: PathBuf::from("mqtt-users.txt"),
            max_packet_bytes: protocol::codec::MAX_MESSAGE_BYTES + 4096,
            max_clients: 256,
            connect_timeout_s: 5.0,
            max_keep_alive_s: 60,
            queue_per_client: 32,
            queue_bytes_per_client: 4 * 1024 * 1024,
            tls: TlsSection::default(),
        }
    }
}

/// `[mqtt.tls]`: both empty for plain MQTT.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct TlsSection {
    /// Certificate chain, PEM.
    pub certificate: PathBuf,
    /// Private key, PEM.
    pub key: PathBuf,
}

/// `[fleet]`
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FleetSection {
    /// Key-space root.
    pub root: String,
    /// Robot ids (`0..4`, `0..=3`, `0,2,5`).
    pub robots: String,
}

impl Default for FleetSection {
    fn default() -> Self {
        Self { root: "fleet".into(), robots: "0..64".into() }
    }
}

/// `[zenoh]`
#[derive(Debug, Clone, PartialEq, Eq, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct ZenohSection {
    /// A Zenoh JSON5 file (empty: none).
    pub config: PathBuf,
    /// Endpoints to connect to.
    pub connect: Vec<String>,
    /// Endpoints to listen on.
    pub listen: Vec<String>,
    /// Multicast scouting.
    pub multicast: bool,
}

/// A configuration file that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// Unreadable.
    #[error("{path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// Not this TOML (unknown key, wrong type: the message names line and key).
    #[error("{path}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// TOML's message.
        message: String,
    },
    /// A value out of range.
    #[error("{path}: {message}")]
    Value {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
}

impl BridgeConfig {
    /// Parses `text` (named `path` in errors) and checks the ranges.
    pub fn parse(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let cfg: Self = toml::from_str(text)
            .map_err(|e| ConfigError::Parse { path: path.to_path_buf(), message: e.to_string() })?;
        cfg.check().map_err(|message| ConfigError::Value { path: path.to_path_buf(), message })?;
        Ok(cfg)
    }

    /// Reads a file; relative paths in it become relative to its folder.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| ConfigError::Read { path: path.to_path_buf(), source })?;
        let mut cfg = Self::parse(&text, path)?;
        let dir = path.parent().unwrap_or(Path::new("."));
        for p in [
            &mut cfg.mqtt.users_file,
            &mut cfg.mqtt.tls.certificate,
            &mut cfg.mqtt.tls.key,
            &mut cfg.zenoh.config,
        ] {
            if !p.as_os_str().is_empty() && p.is_relative() {
                *p = dir.join(&*p);
            }
        }
        Ok(cfg)
    }

    /// Range checks, each naming its key.
    pub fn check(&self) -> Result<(), String> {
        let m = &self.mqtt;
        if !(1024..=16 * 1024 * 1024).contains(&m.max_packet_bytes) {
            return Err(format!(
                "mqtt.max_packet_bytes = {}: expected 1024..=16777216",
                m.max_packet_bytes
            ));
        }
        if !(1..=100_000).contains(&m.max_clients) {
            return Err(format!("mqtt.max_clients = {}: expected 1..=100000", m.max_clients));
        }
        if !(m.connect_timeout_s.is_finite() && (0.1..=600.0).contains(&m.connect_timeout_s)) {
            return Err(format!(
                "mqtt.connect_timeout_s = {}: expected 0.1..=600",
                m.connect_timeout_s
            ));
        }
        if m.max_keep_alive_s == 0 {
            return Err("mqtt.max_keep_alive_s = 0: expected 1..=65535".into());
        }
        if !(1..=100_000).contains(&m.queue_per_client) {
            return Err(format!(
                "mqtt.queue_per_client = {}: expected 1..=100000",
                m.queue_per_client
            ));
        }
        if !(64 * 1024..=1024 * 1024 * 1024).contains(&m.queue_bytes_per_client) {
            return Err(format!(
                "mqtt.queue_bytes_per_client = {}: expected 65536..=1073741824",
                m.queue_bytes_per_client
            ));
        }
        let (c, k) = (m.tls.certificate.as_os_str().is_empty(), m.tls.key.as_os_str().is_empty());
        if c != k {
            return Err("mqtt.tls: give both certificate and key, or neither".into());
        }
        crate::parse_ids(&self.fleet.robots).map_err(|e| format!("fleet.robots: {e}"))?;
        protocol::keys::KeySpace::new(&self.fleet.root).map_err(|e| format!("fleet.root: {e}"))?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_documented_file_is_the_default() {
        let cfg = BridgeConfig::parse(DEFAULT_FILE, Path::new("bridge.toml")).unwrap();
        assert_eq!(cfg, BridgeConfig::default());
    }

    #[test]
    fn unknown_keys_and_bad_values_name_the_key() {
        let e = BridgeConfig::parse("[mqtt]\nlisten_port = 1\n", Path::new("b.toml")).unwrap_err();
        assert!(e.to_string().contains("listen_port"), "{e}");
        let e = BridgeConfig::parse("[mqtt]\nmax_clients = 0\n", Path::new("b.toml")).unwrap_err();
        assert!(e.to_string().contains("mqtt.max_clients"), "{e}");
        let e =
            BridgeConfig::parse("[fleet]\nrobots = \"4..1\"\n", Path::new("b.toml")).unwrap_err();
        assert!(e.to_string().contains("fleet.robots"), "{e}");
        let e =
            BridgeConfig::parse("[mqtt.tls]\nkey = \"k.pem\"\n", Path::new("b.toml")).unwrap_err();
        assert!(e.to_string().contains("both"), "{e}");
    }
}
