//! A lab's secure deployment folder: one router, one identity per process.
//!
//! `fleet-deploy secure` writes, into a new folder:
//!
//! | file | what | who needs it |
//! |---|---|---|
//! | `ca.pem` | the lab's certificate authority (self-signed; QUIC and TLS labs) | nobody else: each identity's file carries it inline |
//! | `router.pem`, `router.key` | the router's certificate (signed by the CA) and key (QUIC and TLS labs) | the router only |
//! | `users.txt` | every identity's `user:password` | the router only |
//! | `router.json5` | the router's Zenoh configuration: TLS listener, user/password, access control | the router |
//! | `<identity>.json5` | one client configuration per identity (`robot-3`, `agent-3`, `coordinator`, …): the router's endpoint, the CA inline, its own user and password; self-contained | that process (`--zenoh-config`) |
//!
//! Every process is a Zenoh *client* of the router: it links to nothing else, so the
//! router's access control sees every message (in peer mode each process would need the
//! whole policy, and a peer cannot tell who sent what it only relayed). Multicast and gossip
//! scouting are off everywhere. The folder is 0700, the files holding secrets (`router.key`,
//! `users.txt`, `router.json5`, the identity files) 0600, the certificates 0644, whatever the
//! umask; every file is written new (a planted symlink is replaced, not followed). The CA's
//! private key is not kept: to add a robot, generate the folder again (`--force`: every
//! identity gets new credentials, left-out identities' files are removed, and the router
//! must be restarted).
//!
//! Passwords are 128 random bits from the operating system (never from a seed: they are
//! secrets, not simulation choices); Zenoh's user/password exchange sends only an HMAC of
//! the password over a nonce, and QUIC or TLS encrypts everything on top.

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
    /// Whether the lab has a `simulator` identity (it may publish for every robot and
    /// camera: leave it out of a lab of real robots only).
    pub simulator: bool,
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
    /// More robots than one lab takes.
    #[error("{0} robots: a lab takes at most 1024 (--robots)")]
    TooManyRobots(usize),
    /// Zenoh cannot check a certificate against an IPv6 literal.
    #[error(
        "--router {0}: Zenoh cannot check the router's certificate against an IPv6 address; give the router a host name (e.g. quic/lab-router.local:7447, and --name if clients use others)"
    )]
    Ipv6Literal(String),
    /// `--force` on a folder `secure` did not write.
    #[error(
        "{0} was not written by fleet-deploy secure (no .fleet-lab in it): --force replaces only a lab folder; give a new folder"
    )]
    NotALab(PathBuf),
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
        if self.simulator {
            roles.push(Role::Simulator);
        }
        roles.push(Role::Operator);
        roles.push(Role::Bridge);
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

    /// The Zenoh configuration of one identity: a client of the router. The lab's CA is
    /// inside (`ca_base64`: `ca.pem` in base64), so the file alone is all a robot's
    /// computer needs.
    pub fn client_config(&self, ca_base64: &str, role: Role, password: &str) -> Value {
        let mut link = json!({ "rx": { "max_message_size": MAX_MESSAGE_BYTES } });
        if self.link() != Link::Tcp {
            link["tls"] = json!({ "root_ca_certificate_base64": ca_base64 });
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
pub fn new_password() -> Result<String, LabError> {
    password()
}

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

/// Writes a new file with an explicit mode (0600 for secrets, 0644 otherwise), whatever the
/// umask. What was at the path before is removed first, never opened: a symlink or a file
/// someone else planted in the folder is not written through or kept.
fn write(path: &Path, text: &str, secret: bool) -> Result<(), LabError> {
    let io = |source| LabError::Io { path: path.to_path_buf(), source };
    match std::fs::remove_file(path) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => return Err(io(e)),
        _ => {}
    }
    let mut options = std::fs::OpenOptions::new();
    options.write(true).create_new(true);
    #[cfg(unix)]
    std::os::unix::fs::OpenOptionsExt::mode(&mut options, if secret { 0o600 } else { 0o644 });
    let mut f = options.open(path).map_err(io)?;
    std::io::Write::write_all(&mut f, text.as_bytes()).map_err(io)?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = if secret { 0o600 } else { 0o644 };
        std::fs::set_permissions(path, std::fs::Permissions::from_mode(mode)).map_err(io)?;
    }
    Ok(())
}

/// Writes a secret file (mode 0600, anything at the path before removed first).
pub fn write_secret(path: &Path, text: &str) -> Result<(), LabError> {
    write(path, text, true)
}

/// Standard base64 with padding (how Zenoh takes an inline certificate).
///
/// ```
/// assert_eq!(deploy::lab::base64("fleet"), "ZmxlZXQ=");
/// assert_eq!(deploy::lab::base64(""), "");
/// ```
pub fn base64(text: &str) -> String {
    const ALPHABET: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::new();
    for chunk in text.as_bytes().chunks(3) {
        let b = [chunk[0], *chunk.get(1).unwrap_or(&0), *chunk.get(2).unwrap_or(&0)];
        let n = (u32::from(b[0]) << 16) | (u32::from(b[1]) << 8) | u32::from(b[2]);
        for i in 0..4 {
            if i <= chunk.len() {
                out.push(char::from(ALPHABET[((n >> (18 - 6 * i)) & 63) as usize]));
            } else {
                out.push('=');
            }
        }
    }
    out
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
    if host.contains(':') {
        return Err(LabError::Ipv6Literal(spec.router.clone()));
    }
    if spec.robots.is_empty() {
        return Err(LabError::NoRobots);
    }
    if spec.robots.len() > MAX_ROBOTS {
        return Err(LabError::TooManyRobots(spec.robots.len()));
    }
    let io = |source| LabError::Io { path: dir.to_path_buf(), source };
    if std::fs::read_dir(dir).is_ok_and(|mut d| d.next().is_some()) {
        if !force {
            return Err(LabError::NotEmpty(dir.to_path_buf()));
        }
        if !dir.join(MARKER).is_file() {
            return Err(LabError::NotALab(dir.to_path_buf()));
        }
        remove_lab_files(dir)?;
    }
    std::fs::create_dir_all(dir).map_err(io)?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(dir, std::fs::Permissions::from_mode(0o700)).map_err(io)?;
    }
    let dir = std::fs::canonicalize(dir).map_err(io)?;
    write(
        &dir.join(MARKER),
        "written by fleet-deploy secure; --force may replace this folder\n",
        false,
    )?;
    let mut ca_base64 = String::new();
    if link != Link::Tcp {
        let (ca, router_cert, router_key) = certificates(spec, host)?;
        write(&dir.join("ca.pem"), &ca, false)?;
        write(&dir.join("router.pem"), &router_cert, false)?;
        write(&dir.join("router.key"), &router_key, true)?;
        ca_base64 = base64(&ca);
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
             Secret: it holds this identity's password (and the lab's CA, so it works on its own\n\
             on any computer). Give it to the one process that runs as {user}:\n\
             `--zenoh-config {user}.json5`.",
        );
        write(&path, &json5(&header, &spec.client_config(&ca_base64, role, &pw)), true)?;
        identities.push((role, path));
    }
    write(&dir.join("users.txt"), &users, true)?;
    // The MQTT logins `fleet-bridge --users` checks: one per robot (flashed into that
    // robot), and one read-only viewer.
    let mut mqtt_users = String::from(
        "# MQTT logins of fleet-bridge (generated by fleet-deploy secure): robot-<n> goes into\n\
         # robot n's firmware configuration, viewer is read-only (mosquitto_sub). Secret.\n",
    );
    for r in &spec.robots {
        mqtt_users.push_str(&format!("robot-{r}:{}\n", password()?));
    }
    mqtt_users.push_str(&format!("viewer:{}\n", password()?));
    write(&dir.join(MQTT_USERS), &mqtt_users, true)?;
    let header = "Zenoh router configuration of the fleet (generated by fleet-deploy secure).\n\
                  Run it with `fleet-deploy router --config router.json5`. It names router.key,\n\
                  router.pem and users.txt of this folder by absolute path. Access control: every\n\
                  identity may do what protocol::access grants it and nothing else.";
    write(&dir.join("router.json5"), &json5(header, &spec.router_config(&dir)), true)?;
    Ok(Written { dir, identities })
}

/// The MQTT logins of the lab's robots (`fleet-bridge --users`).
pub const MQTT_USERS: &str = "mqtt-users.txt";

/// The file that marks a folder as a lab folder (so `--force` never clears anything else).
const MARKER: &str = ".fleet-lab";

/// Most robots in one lab (each has two identities).
pub const MAX_ROBOTS: usize = 1024;

/// Removes what an earlier `secure` wrote: certificates, the dictionary, the router's file
/// and every identity's file (a robot left out this time must not keep working files).
fn remove_lab_files(dir: &Path) -> Result<(), LabError> {
    let io = |source| LabError::Io { path: dir.to_path_buf(), source };
    for entry in std::fs::read_dir(dir).map_err(io)? {
        let path = entry.map_err(io)?.path();
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or_default();
        let ours = matches!(
            name,
            "ca.pem"
                | "router.pem"
                | "router.key"
                | "users.txt"
                | "router.json5"
                | MQTT_USERS
                | MARKER
        ) || name.strip_suffix(".json5").and_then(Role::from_username).is_some();
        if ours {
            std::fs::remove_file(&path)
                .map_err(|source| LabError::Io { path: path.clone(), source })?;
        }
    }
    Ok(())
}

#[cfg(test)]
#[path = "lab_tests.rs"]
mod tests;
