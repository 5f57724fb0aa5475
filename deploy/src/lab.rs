//! A lab's secure deployment folder: one router, one identity per process.
//!
//! `fleet-deploy secure` writes, into a new folder:
//!
//! | file | what | who needs it |
//! |---|---|---|
//! | `ca.pem` | the lab's certificate authority (self-signed; QUIC and TLS labs) | every process (verifies the router) |
//! | `router.pem`, `router.key` | the router's certificate (signed by the CA) and key (QUIC and TLS labs) | the router only |
//! | `users.txt` | every identity's `user:password` | the router only |
//! | `router.json5` | the router's Zenoh configuration: TLS listener, user/password, access control | the router |
//! | `<identity>.json5` | one client configuration per identity (`robot-3`, `agent-3`, `coordinator`, …): TLS to the router, its own user and password | that process (`--zenoh-config`) |
//!
//! Every process is a Zenoh *client* of the router: it links to nothing else, so the
//! router's access control sees every message (in peer mode each process would need the
//! whole policy, and a peer cannot tell who sent what it only relayed). Multicast and gossip
//! scouting are off everywhere. The files holding secrets (`router.key`, `users.txt`, the
//! identity files) are written with mode 0600. The CA's private key is not kept: to add a
//! robot, generate the folder again (every identity gets new credentials).
//!
//! Passwords are 128 random bits from the operating system (never from a seed: they are
//! secrets, not simulation choices); Zenoh's user/password exchange sends only an HMAC of
//! the password over a nonce, and TLS encrypts everything on top.

use crate::acl::access_control;
use protocol::access::Role;
use protocol::keys::KeySpace;
use protocol::{CameraId, RobotId};
use rand::TryRngCore;
use serde_json::{Value, json};
use std::path::{Path, PathBuf};

/// Largest message the router reassembles: what every fleet process accepts.
const MAX_MESSAGE_BYTES: usize = bus::MAX_REASSEMBLED_BYTES;

/// What a lab is made of.
#[derive(Debug, Clone)]
pub struct LabSpec {
    /// The key space (its root).
    pub keys: KeySpace,
    /// The robots (each gets a robot and an agent identity).
    pub robots: Vec<RobotId>,
    /// The cameras (each gets a camera-tracker identity).
    pub cameras: Vec<CameraId>,
    /// The endpoint clients connect to, `quic/HOST:PORT`, `tls/HOST:PORT` or `tcp/HOST:PORT`.
    pub router: String,
    /// The endpoint the router listens on (default: the router endpoint's port on every
    /// interface).
    pub listen: String,
    /// Host names and addresses the router's certificate is valid for (the router
    /// endpoint's host is always one of them).
    pub names: Vec<String>,
    /// How long the certificates are valid, in days.
    pub valid_days: u32,
}

/// Why a lab folder could not be written.
#[derive(Debug, thiserror::Error)]
pub enum LabError {
    /// A bad router endpoint.
    #[error("--router {0}: expected quic/HOST:PORT (or tls/…, tcp/…), e.g. quic/192.168.1.10:7447")]
    Router(String),
    /// The folder exists and is not empty.
    #[error(
        "{0} exists and is not empty: give a new folder (or --force to overwrite the files it holds)"
    )]
    NotEmpty(PathBuf),
    /// Nothing to deploy.
    #[error("no robots: give --robots, e.g. --robots 0..4")]
    NoRobots,
    /// A file could not be written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// Certificate generation failed.
    #[error("generating the certificates: {0}")]
    Certificate(#[from] rcgen::Error),
    /// The operating system's random source failed.
    #[error("the operating system's random source failed: {0}")]
    Random(String),
}

/// How the processes reach the router.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Link {
    /// TLS over TCP: the router proves who it is with the lab's certificate, and the
    /// traffic is encrypted (Zenoh 1.10's TLS link drops now and then under load: see
    /// `docs/security.md`).
    Tls,
    /// QUIC (TLS 1.3 over UDP), with the same certificates: the default.
    Quic,
    /// Plain TCP: user/password and access control still hold, the traffic is readable on
    /// the network (see the note on Zenoh's TLS link in `docs/security.md`).
    Tcp,
}

/// The link, host and port of a `quic/`, `tls/` or `tcp/HOST:PORT` endpoint.
///
/// ```
/// use deploy::lab::{Link, router_endpoint};
/// assert_eq!(router_endpoint("tls/127.0.0.1:7447"), Some((Link::Tls, "127.0.0.1", 7447)));
/// assert_eq!(router_endpoint("tls/[::1]:7447"), Some((Link::Tls, "::1", 7447)));
/// assert_eq!(router_endpoint("tcp/lab-pc:7447"), Some((Link::Tcp, "lab-pc", 7447)));
/// assert_eq!(router_endpoint("quic/lab-pc:7447"), Some((Link::Quic, "lab-pc", 7447)));
/// assert_eq!(router_endpoint("udp/127.0.0.1:7447"), None);
/// assert_eq!(router_endpoint("tls/127.0.0.1:0"), None);
/// ```
pub fn router_endpoint(endpoint: &str) -> Option<(Link, &str, u16)> {
    let (link, addr) = if let Some(a) = endpoint.strip_prefix("tls/") {
        (Link::Tls, a)
    } else if let Some(a) = endpoint.strip_prefix("quic/") {
        (Link::Quic, a)
    } else {
        (Link::Tcp, endpoint.strip_prefix("tcp/")?)
    };
    let (host, port) = addr.rsplit_once(':')?;
    let port: u16 = port.parse().ok().filter(|&p| p != 0)?;
    let host = host.strip_prefix('[').and_then(|h| h.strip_suffix(']')).unwrap_or(host);
    (!host.is_empty()).then_some((link, host, port))
}

impl LabSpec {
    /// Every identity of the lab, in a stable order.
    pub fn roles(&self) -> Vec<Role> {
        let mut roles: Vec<Role> = self.robots.iter().map(|&r| Role::Robot(r)).collect();
        roles.extend(self.robots.iter().map(|&r| Role::Agent(r)));
        roles.push(Role::Coordinator);
        roles.extend(self.cameras.iter().map(|&c| Role::Camera(c)));
        roles.push(Role::Simulator);
        roles.push(Role::Operator);
        roles
    }

    /// How the processes reach the router.
    pub fn link(&self) -> Link {
        router_endpoint(&self.router).map_or(Link::Tls, |(link, _, _)| link)
    }

    /// The router's Zenoh configuration, with the files it names in `dir`.
    pub fn router_config(&self, dir: &Path) -> Value {
        let file = |name: &str| dir.join(name).display().to_string();
        let mut link = json!({ "rx": { "max_message_size": MAX_MESSAGE_BYTES } });
        if self.link() != Link::Tcp {
            link["tls"] = json!({
                "listen_private_key": file("router.key"),
                "listen_certificate": file("router.pem"),
            });
        }
        json!({
            "mode": "router",
            "listen": { "endpoints": [self.listen] },
            "connect": { "endpoints": [] },
            "scouting": { "multicast": { "enabled": false }, "gossip": { "enabled": false } },
            "adminspace": { "enabled": false },
            "transport": {
                "link": link,
                "auth": { "usrpwd": { "dictionary_file": file("users.txt") } },
            },
            "access_control": access_control(&self.keys, &self.roles()),
        })
    }

    /// The Zenoh configuration of one identity: a client of the router.
    pub fn client_config(&self, dir: &Path, role: Role, password: &str) -> Value {
        let mut link = json!({ "rx": { "max_message_size": MAX_MESSAGE_BYTES } });
        if self.link() != Link::Tcp {
            link["tls"] =
                json!({ "root_ca_certificate": dir.join("ca.pem").display().to_string() });
        }
        json!({
            "mode": "client",
            "connect": { "endpoints": [self.router] },
            "listen": { "endpoints": [] },
            "scouting": { "multicast": { "enabled": false }, "gossip": { "enabled": false } },
            "transport": {
                "link": link,
                "auth": { "usrpwd": { "user": role.username(), "password": password } },
            },
        })
    }
}

/// A fresh password: 128 bits from the operating system, as 32 hex digits.
fn password() -> Result<String, LabError> {
    let mut bytes = [0u8; 16];
    rand::rngs::OsRng.try_fill_bytes(&mut bytes).map_err(|e| LabError::Random(e.to_string()))?;
    Ok(bytes.iter().map(|b| format!("{b:02x}")).collect())
}

/// The CA and the router's certificate and key, as PEM: `(ca, router certificate, router key)`.
fn certificates(spec: &LabSpec, host: &str) -> Result<(String, String, String), LabError> {
    use rcgen::{
        BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer,
        KeyPair, KeyUsagePurpose,
    };
    let now = time::OffsetDateTime::now_utc();
    let not_before = now - time::Duration::days(1);
    let not_after = now + time::Duration::days(i64::from(spec.valid_days));
    let mut ca = CertificateParams::new(Vec::<String>::new())?;
    ca.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
    ca.distinguished_name.push(DnType::CommonName, format!("fleet lab CA ({})", spec.keys.root()));
    ca.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
    (ca.not_before, ca.not_after) = (not_before, not_after);
    let ca_key = KeyPair::generate()?;
    let ca_cert = ca.self_signed(&ca_key)?;
    let mut names = vec![host.to_string()];
    names.extend(spec.names.iter().filter(|n| n.as_str() != host).cloned());
    let mut leaf = CertificateParams::new(names)?;
    leaf.distinguished_name.push(DnType::CommonName, "fleet router");
    leaf.key_usages = vec![KeyUsagePurpose::DigitalSignature, KeyUsagePurpose::KeyEncipherment];
    leaf.extended_key_usages = vec![ExtendedKeyUsagePurpose::ServerAuth];
    leaf.use_authority_key_identifier_extension = true;
    (leaf.not_before, leaf.not_after) = (not_before, not_after);
    let leaf_key = KeyPair::generate()?;
    let leaf_cert = leaf.signed_by(&leaf_key, &Issuer::new(ca, ca_key))?;
    Ok((ca_cert.pem(), leaf_cert.pem(), leaf_key.serialize_pem()))
}

/// What [`write_lab`] wrote.
#[derive(Debug, Clone)]
pub struct Written {
    /// The folder (absolute).
    pub dir: PathBuf,
    /// The identities, each with its configuration file.
    pub identities: Vec<(Role, PathBuf)>,
}

fn write(path: &Path, text: &str, secret: bool) -> Result<(), LabError> {
    let io = |source| LabError::Io { path: path.to_path_buf(), source };
    let mut options = std::fs::OpenOptions::new();
    options.write(true).create(true).truncate(true);
    #[cfg(unix)]
    if secret {
        std::os::unix::fs::OpenOptionsExt::mode(&mut options, 0o600);
    }
    let mut f = options.open(path).map_err(io)?;
    std::io::Write::write_all(&mut f, text.as_bytes()).map_err(io)?;
    // A file that existed before (--force) keeps its mode: tighten it.
    #[cfg(unix)]
    if secret {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o600)).map_err(io)?;
    }
    Ok(())
}

/// A configuration as JSON5 text: `header` as `//` comments, then the value.
pub fn json5(header: &str, value: &Value) -> String {
    let body = serde_json::to_string_pretty(value).unwrap_or_default();
    let comments: String = header.lines().map(|l| format!("// {l}\n")).collect();
    format!("{comments}{body}\n")
}

/// Writes the lab folder `dir` (created; refused when it holds files, unless `force`).
pub fn write_lab(spec: &LabSpec, dir: &Path, force: bool) -> Result<Written, LabError> {
    let (link, host, _) =
        router_endpoint(&spec.router).ok_or_else(|| LabError::Router(spec.router.clone()))?;
    if spec.robots.is_empty() {
        return Err(LabError::NoRobots);
    }
    let io = |source| LabError::Io { path: dir.to_path_buf(), source };
    if !force && std::fs::read_dir(dir).is_ok_and(|mut d| d.next().is_some()) {
        return Err(LabError::NotEmpty(dir.to_path_buf()));
    }
    std::fs::create_dir_all(dir).map_err(io)?;
    let dir = std::fs::canonicalize(dir).map_err(io)?;
    if link != Link::Tcp {
        let (ca, router_cert, router_key) = certificates(spec, host)?;
        write(&dir.join("ca.pem"), &ca, false)?;
        write(&dir.join("router.pem"), &router_cert, false)?;
        write(&dir.join("router.key"), &router_key, true)?;
    }
    let mut users = String::new();
    let mut identities = Vec::new();
    for role in spec.roles() {
        let user = role.username();
        let pw = password()?;
        users.push_str(&format!("{user}:{pw}\n"));
        let path = dir.join(format!("{user}.json5"));
        let header = format!(
            "Zenoh client configuration of `{user}` (generated by fleet-deploy secure).\n\
             Secret: it holds this identity's password. Give it to the one process that runs as\n\
             {user}: `--zenoh-config {}`.",
            path.display()
        );
        write(&path, &json5(&header, &spec.client_config(&dir, role, &pw)), true)?;
        identities.push((role, path));
    }
    write(&dir.join("users.txt"), &users, true)?;
    let header = "Zenoh router configuration of the fleet (generated by fleet-deploy secure).\n\
                  Run it with `fleet-deploy router --config router.json5`. Access control: every\n\
                  identity may do what protocol::access grants it and nothing else.";
    write(&dir.join("router.json5"), &json5(header, &spec.router_config(&dir)), false)?;
    Ok(Written { dir, identities })
}

#[cfg(test)]
#[path = "lab_tests.rs"]
mod tests;
