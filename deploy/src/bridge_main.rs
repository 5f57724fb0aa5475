//! `fleet-bridge`: the robots' MQTT on the fleet's Zenoh network.
//!
//! ```text
//! fleet-bridge --config bridge.toml
//! fleet-bridge --users lab/mqtt-users.txt --zenoh-config lab/bridge.json5 --robots 0..4
//! fleet-bridge --print-config > bridge.toml
//! ```

use anyhow::{Context, Result, bail};
use clap::Parser;
use deploy::bridge::{BridgeCounters, BridgeSettings};
use deploy::bridge_config::{BridgeConfig, DEFAULT_FILE};
use deploy::mqtt::Users;
use protocol::RobotId;
use protocol::keys::KeySpace;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

#[derive(Debug, Parser)]
#[command(
    name = "fleet-bridge",
    version,
    about = "The robots' MQTT on the fleet's Zenoh network: an MQTT 3.1.1 and MQTT 5 server where robot n's login may publish only robot n's topics and read only its own path and control",
    after_help = "Every option has a key in the configuration file (--print-config shows them all, documented); an option given here overrides the file."
)]
struct Cli {
    /// The configuration file (TOML); without it, the built-in defaults.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Print the documented default configuration and exit.
    #[arg(long)]
    print_config: bool,
    /// Where MQTT clients connect, HOST:PORT (`mqtt.listen`).
    #[arg(long, value_name = "HOST:PORT")]
    mqtt_listen: Option<String>,
    /// The users file, `user:password` lines (`mqtt.users_file`).
    #[arg(long, value_name = "FILE")]
    users: Option<PathBuf>,
    /// The robots that may connect: `0..4`, `0..=3` or `0,2,5` (`fleet.robots`).
    #[arg(long, value_name = "IDS")]
    robots: Option<String>,
    /// Key-space root (`fleet.root`).
    #[arg(long)]
    root: Option<String>,
    /// MQTT over TLS: certificate chain, PEM (`mqtt.tls.certificate`; needs --tls-key).
    #[arg(long, value_name = "FILE", requires = "tls_key")]
    tls_certificate: Option<PathBuf>,
    /// MQTT over TLS: private key, PEM (`mqtt.tls.key`).
    #[arg(long, value_name = "FILE", requires = "tls_certificate")]
    tls_key: Option<PathBuf>,
    /// Zenoh endpoint to connect to (repeatable; `zenoh.connect`).
    #[arg(long = "connect", value_name = "ENDPOINT")]
    connect: Vec<String>,
    /// Zenoh endpoint to listen on (repeatable; `zenoh.listen`).
    #[arg(long = "listen", value_name = "ENDPOINT")]
    listen: Vec<String>,
    /// A Zenoh JSON5 configuration, e.g. a lab folder's bridge.json5 (`zenoh.config`).
    #[arg(long, value_name = "FILE")]
    zenoh_config: Option<PathBuf>,
    /// Turn Zenoh multicast scouting on (`zenoh.multicast`).
    #[arg(long, conflicts_with = "no_multicast")]
    multicast: bool,
    /// Keep Zenoh multicast scouting off whatever the file says.
    #[arg(long)]
    no_multicast: bool,
    /// Stop when standard input closes (for a parent process that may die).
    #[arg(long)]
    exit_on_stdin_close: bool,
}

fn settings(cfg: &BridgeConfig) -> Result<(BridgeSettings, KeySpace)> {
    let keys = KeySpace::new(&cfg.fleet.root).context("fleet.root")?;
    let robots: Vec<RobotId> = deploy::parse_ids(&cfg.fleet.robots)
        .map_err(|e| anyhow::anyhow!("fleet.robots: {e}"))?
        .into_iter()
        .map(RobotId)
        .collect();
    let path = &cfg.mqtt.users_file;
    let text = std::fs::read_to_string(path).with_context(|| {
        format!(
            "users file {}: cannot read it (give --users FILE; `fleet-deploy secure` writes mqtt-users.txt)",
            path.display()
        )
    })?;
    let users = Users::parse(&text).with_context(|| format!("users file {}", path.display()))?;
    if users.is_empty() {
        bail!("users file {}: no users (nobody could connect)", path.display());
    }
    warn_if_readable_by_others(path);
    let robots_with_login =
        robots.iter().filter(|r| users.password(&format!("robot-{r}")).is_some()).count();
    if robots_with_login == 0 {
        tracing::warn!(
            users = path.display().to_string(),
            "no robot of fleet.robots has a login in the users file"
        );
    }
    let settings = BridgeSettings {
        keys: keys.clone(),
        robots,
        users,
        max_packet_bytes: cfg.mqtt.max_packet_bytes,
        max_clients: cfg.mqtt.max_clients,
        connect_timeout: Duration::from_secs_f64(cfg.mqtt.connect_timeout_s),
        max_keep_alive: Duration::from_secs(u64::from(cfg.mqtt.max_keep_alive_s)),
        queue_per_client: cfg.mqtt.queue_per_client,
        queue_bytes_per_client: cfg.mqtt.queue_bytes_per_client,
    };
    Ok((settings, keys))
}

#[cfg(unix)]
fn warn_if_readable_by_others(path: &std::path::Path) {
    use std::os::unix::fs::PermissionsExt;
    if let Ok(m) = std::fs::metadata(path)
        && m.permissions().mode() & 0o077 != 0
    {
        tracing::warn!(file = %path.display(), "the users file is readable by other users of this machine: chmod 600 it");
    }
}

#[cfg(not(unix))]
fn warn_if_readable_by_others(_: &std::path::Path) {}

fn tls_acceptor(cfg: &BridgeConfig) -> Result<Option<tokio_rustls::TlsAcceptor>> {
    use rustls_pki_types::pem::PemObject;
    use rustls_pki_types::{CertificateDer, PrivateKeyDer};
    let tls = &cfg.mqtt.tls;
    if tls.certificate.as_os_str().is_empty() {
        return Ok(None);
    }
    let certs: Vec<CertificateDer<'static>> = CertificateDer::pem_file_iter(&tls.certificate)
        .and_then(Iterator::collect)
        .map_err(|e| anyhow::anyhow!("mqtt.tls.certificate {}: {e}", tls.certificate.display()))?;
    if certs.is_empty() {
        bail!("mqtt.tls.certificate {}: no certificate in it", tls.certificate.display());
    }
    let key = PrivateKeyDer::from_pem_file(&tls.key)
        .map_err(|e| anyhow::anyhow!("mqtt.tls.key {}: {e}", tls.key.display()))?;
    let provider = Arc::new(rustls::crypto::aws_lc_rs::default_provider());
    let config = rustls::ServerConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .context("TLS versions")?
        .with_no_client_auth()
        .with_single_cert(certs, key)
        .map_err(|e| anyhow::anyhow!("mqtt.tls: the key does not fit the certificate: {e}"))?;
    Ok(Some(tokio_rustls::TlsAcceptor::from(Arc::new(config))))
}

async fn run(cli: Cli) -> Result<()> {
    let mut cfg = match &cli.config {
        Some(path) => BridgeConfig::load(path)?,
        None => BridgeConfig::default(),
    };
    if let Some(v) = cli.mqtt_listen {
        cfg.mqtt.listen = v;
    }
    if let Some(v) = cli.users {
        cfg.mqtt.users_file = v;
    }
    if let Some(v) = cli.robots {
        cfg.fleet.robots = v;
    }
    if let Some(v) = cli.root {
        cfg.fleet.root = v;
    }
    if let (Some(c), Some(k)) = (cli.tls_certificate, cli.tls_key) {
        cfg.mqtt.tls.certificate = c;
        cfg.mqtt.tls.key = k;
    }
    if !cli.connect.is_empty() {
        cfg.zenoh.connect = cli.connect;
    }
    if !cli.listen.is_empty() {
        cfg.zenoh.listen = cli.listen;
    }
    if let Some(v) = cli.zenoh_config {
        cfg.zenoh.config = v;
    }
    cfg.zenoh.multicast = (cfg.zenoh.multicast || cli.multicast) && !cli.no_multicast;
    cfg.check().map_err(|e| anyhow::anyhow!("{e}"))?;

    let (settings, keys) = settings(&cfg)?;
    let tls = tls_acceptor(&cfg)?;
    let bus_args = bus::BusArgs {
        connect: cfg.zenoh.connect.clone(),
        listen: cfg.zenoh.listen.clone(),
        no_multicast: !cfg.zenoh.multicast,
        zenoh_config: (!cfg.zenoh.config.as_os_str().is_empty()).then(|| cfg.zenoh.config.clone()),
        root: cfg.fleet.root.clone(),
    };
    bus_args.validate()?;
    // A lab's file of another identity would be refused every key by the router.
    bus_args.check_identity(&protocol::access::Role::Bridge.username())?;
    let listener = tokio::net::TcpListener::bind(&cfg.mqtt.listen).await.with_context(|| {
        format!(
            "mqtt.listen {}: cannot listen there (another MQTT broker on the port?)",
            cfg.mqtt.listen
        )
    })?;
    let session = bus_args.open().await.context("opening the bridge's Zenoh session")?;
    let local = listener.local_addr().map_or_else(|_| cfg.mqtt.listen.clone(), |a| a.to_string());
    if tls.is_none() {
        tracing::warn!(
            "plain MQTT: passwords and payloads cross the network readable (set mqtt.tls for TLS)"
        );
    }
    tracing::info!(
        mqtt = local,
        tls = tls.is_some(),
        root = keys.root(),
        robots = settings.robots.len(),
        users = settings.users.len(),
        zid = %session.zid(),
        "fleet-bridge up"
    );
    let counters = Arc::new(BridgeCounters::default());
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let server = tokio::spawn(deploy::bridge::serve(
        listener,
        tls,
        session.clone(),
        settings,
        counters.clone(),
        stop_rx,
    ));
    let why = bus::shutdown_signal(cli.exit_on_stdin_close).await;
    tracing::info!("{why}: stopping the bridge");
    let _ = stop_tx.send(true);
    let _ = tokio::time::timeout(Duration::from_secs(3), server).await;
    let _ = tokio::time::timeout(Duration::from_secs(3), session.close()).await;
    Ok(())
}

#[tokio::main]
async fn main() -> Result<()> {
    bus::init_logging();
    bus::exit_quietly_on_broken_pipe();
    let cli = Cli::parse();
    if cli.print_config {
        use std::io::Write;
        std::io::stdout().lock().write_all(DEFAULT_FILE.as_bytes())?;
        return Ok(());
    }
    run(cli).await
}
