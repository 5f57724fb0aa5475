//! `fleet-deploy`: the fleet on a lab's network.
//!
//! ```text
//! fleet-deploy secure --robots 0..4 --router quic/192.168.1.10:7447 --out lab/
//! fleet-deploy router --config lab/router.json5
//! coordinator run --zenoh-config lab/coordinator.json5
//! agent --robot-id 0 --zenoh-config lab/agent-0.json5
//! ```

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use deploy::lab::{LabSpec, Link, router_endpoint, write_lab};
use protocol::keys::KeySpace;
use protocol::{CameraId, RobotId};
use std::path::PathBuf;

#[derive(Debug, Parser)]
#[command(
    name = "fleet-deploy",
    version,
    about = "The fleet on a lab's network: a secure Zenoh configuration (QUIC or TLS, user/password, access control per identity) and the router every process connects to"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Writes a lab folder: a CA, the router's certificate, one user and password per
    /// identity, the router's configuration (access control generated from the key table)
    /// and one client configuration per process. Secrets are written with mode 0600; never
    /// commit the folder.
    Secure(SecureArgs),
    /// Runs the fleet's Zenoh router from the `router.json5` that `secure` wrote.
    Router(RouterArgs),
}

#[derive(Debug, clap::Args)]
struct SecureArgs {
    /// The folder to write (created; refused when it holds files unless --force).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// The robots: `0..4` (0 to 3), `0..=3` or `0,2,5`. Each gets a robot and an agent identity.
    #[arg(long, value_name = "IDS")]
    robots: String,
    /// The cameras (camera-tracker identities), same forms as --robots, or `none`.
    #[arg(long, value_name = "IDS", default_value = "0")]
    cameras: String,
    /// Leave out the `simulator` identity (it may publish for every robot and camera): for a
    /// lab of real robots only.
    #[arg(long)]
    no_simulator: bool,
    /// Where every process reaches the router: `quic/HOST:PORT` (TLS 1.3 over UDP; HOST
    /// goes into the router's certificate), `tls/HOST:PORT` (TLS over TCP; see
    /// docs/security.md on Zenoh 1.10's TLS link), or `tcp/HOST:PORT` for user/password and
    /// access control without encryption.
    #[arg(long, value_name = "ENDPOINT", default_value = "quic/127.0.0.1:7447")]
    router: String,
    /// Where the router listens (default: the router's port on every interface).
    #[arg(long, value_name = "ENDPOINT")]
    listen: Option<String>,
    /// Another host name or address the router's certificate is valid for (repeatable).
    #[arg(long = "name", value_name = "HOST")]
    names: Vec<String>,
    /// Key-space root of the fleet.
    #[arg(long, default_value = "fleet")]
    root: String,
    /// How long the certificates are valid, in days.
    #[arg(long, default_value_t = 365, value_parser = clap::value_parser!(u32).range(1..=3650))]
    valid_days: u32,
    /// Overwrite the files of an existing folder (every identity gets new credentials).
    #[arg(long)]
    force: bool,
}

#[derive(Debug, clap::Args)]
struct RouterArgs {
    /// The router configuration (`router.json5` of a lab folder).
    #[arg(long, value_name = "FILE")]
    config: PathBuf,
    /// Stop when standard input closes (for a parent process that may die).
    #[arg(long)]
    exit_on_stdin_close: bool,
}

fn secure(args: &SecureArgs) -> Result<()> {
    let keys = KeySpace::new(&args.root).context("--root")?;
    let robots = deploy::parse_ids(&args.robots).map_err(|e| anyhow::anyhow!("--robots: {e}"))?;
    let cameras = if args.cameras == "none" {
        Vec::new()
    } else {
        deploy::parse_ids(&args.cameras).map_err(|e| anyhow::anyhow!("--cameras: {e}"))?
    };
    let Some((link, _, port)) = router_endpoint(&args.router) else {
        bail!(
            "--router {}: expected quic/HOST:PORT (or tls/…, tcp/…), e.g. quic/192.168.1.10:7447",
            args.router
        );
    };
    let proto = match link {
        Link::Tls => "tls",
        Link::Quic => "quic",
        Link::Tcp => "tcp",
    };
    let listen = args.listen.clone().unwrap_or_else(|| format!("{proto}/0.0.0.0:{port}"));
    if router_endpoint(&listen).is_none_or(|(l, _, _)| l != link) {
        bail!(
            "--listen {listen}: expected {proto}/HOST:PORT like --router, e.g. {proto}/0.0.0.0:{port}"
        );
    }
    if link == Link::Tls {
        tracing::warn!(
            "--router {}: Zenoh 1.10's TLS link drops now and then under load (docs/security.md); \
             quic/… encrypts the same way without it",
            args.router
        );
    }
    if link == Link::Tcp {
        tracing::warn!(
            "--router {}: plain TCP: user/password and access control hold, but anyone on the \
             network can read and change the traffic (use quic/… for encryption)",
            args.router
        );
    }
    let mut names = vec!["localhost".to_string(), "127.0.0.1".to_string()];
    names.extend(args.names.iter().cloned());
    let spec = LabSpec {
        keys,
        robots: robots.into_iter().map(RobotId).collect(),
        cameras: cameras.into_iter().map(CameraId).collect(),
        router: args.router.clone(),
        listen,
        names,
        valid_days: args.valid_days,
        simulator: !args.no_simulator,
    };
    let written = write_lab(&spec, &args.out, args.force)?;
    let dir = written.dir.display();
    tracing::info!(folder = %dir, identities = written.identities.len(), "lab folder written");
    let mut out = std::io::stdout().lock();
    use std::io::Write;
    writeln!(
        out,
        "wrote {dir} ({} identities); keep it out of version control",
        written.identities.len()
    )?;
    writeln!(
        out,
        "router (restart it after --force): fleet-deploy router --config {dir}/router.json5"
    )?;
    writeln!(
        out,
        "MQTT robots: fleet-bridge --zenoh-config {dir}/bridge.json5 --users {dir}/{} --robots {}",
        deploy::lab::MQTT_USERS,
        args.robots
    )?;
    writeln!(out, "by hand:")?;
    writeln!(out, "  coordinator run --zenoh-config {dir}/coordinator.json5")?;
    for r in &spec.robots {
        writeln!(out, "  agent --robot-id {r} --zenoh-config {dir}/agent-{r}.json5")?;
    }
    if spec.simulator {
        writeln!(out, "  sim-fleet run --bus zenoh --agents {} --secure {dir}", spec.robots.len())?;
        writeln!(out, "or the simulator starting coordinator and agents itself:")?;
        writeln!(
            out,
            "  sim-fleet run --bus zenoh --processes --agents {} --secure {dir}",
            spec.robots.len()
        )?;
    }
    Ok(())
}

async fn router(args: &RouterArgs) -> Result<()> {
    let path = &args.config;
    if !path.is_file() {
        bail!("--config {}: no such file (write one with `fleet-deploy secure`)", path.display());
    }
    let mut config = zenoh::Config::from_file(path).map_err(|e| {
        anyhow::anyhow!(
            "--config {}: {}",
            path.display(),
            bus::without_source_locations(&e.to_string())
        )
    })?;
    let mode = config.get_json("mode").unwrap_or_default();
    if mode.trim_matches('"') != "router" {
        bail!(
            "--config {}: mode is {mode}, not \"router\" (is this a client's file?)",
            path.display()
        );
    }
    // Whatever the file says: nothing larger than a fleet message is reassembled.
    config
        .insert_json5("transport/link/rx/max_message_size", &bus::MAX_REASSEMBLED_BYTES.to_string())
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let listen = config.get_json("listen/endpoints").unwrap_or_default();
    let acl = config.get_json("access_control/enabled").unwrap_or_default();
    // This command runs the secure router: say so loudly when the file is not secure.
    let get = |key: &str| config.get_json(key).unwrap_or_default();
    if acl != "true" {
        tracing::warn!("access control is off: every client may publish and subscribe anything");
    } else if get("access_control/default_permission").trim_matches('"') != "deny" {
        tracing::warn!("access control allows by default: what no rule names is allowed");
    }
    if get("transport/auth/usrpwd/dictionary_file") == "null" {
        tracing::warn!("no user/password dictionary: clients are not authenticated");
    }
    if listen.contains("tcp/") {
        tracing::warn!(
            listen,
            "a plain TCP listener: the traffic can be read and changed on the network"
        );
    }
    let session = zenoh::open(config).await.map_err(|e| {
        anyhow::anyhow!("opening the router: {}", bus::without_source_locations(&e.to_string()))
    })?;
    tracing::info!(zid = %session.zid(), listen, access_control = acl, "router up");
    let why = bus::shutdown_signal(args.exit_on_stdin_close).await;
    tracing::info!("{why}: stopping the router");
    session.close().await.map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(())
}

#[tokio::main]
async fn main() -> Result<()> {
    bus::init_logging();
    bus::exit_quietly_on_broken_pipe();
    let cli = Cli::parse();
    match &cli.command {
        Command::Secure(args) => secure(args),
        Command::Router(args) => router(args).await,
    }
}
