//! `sim-fleet`: run a simulated fleet on a built-in world and print the summary.
#![allow(clippy::print_stdout)]

use anyhow::{Context, bail};
use clap::{Parser, Subcommand};
use sim_fleet::fleet::{RunConfig, ScanKind, Strategy, run_with_view};
use sim_fleet::worlds;

#[derive(Debug, Parser)]
#[command(
    name = "sim-fleet",
    version,
    about = "Simulated fleet exploring a built-in world (robots, ranger and camera simulated; exploration logic real)"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum BusMode {
    Inproc,
    Zenoh,
    Mqtt,
}

/// Options of `--bus zenoh` runs.
#[derive(Debug, Clone, clap::Args)]
struct ZenohRun {
    #[command(flatten)]
    bus: bus::BusArgs,
    /// Where the `agent` and `coordinator` binaries are (default: next to this one).
    #[arg(long)]
    bin_dir: Option<std::path::PathBuf>,
    /// Children's logs (default: a temporary folder).
    #[arg(long)]
    log_dir: Option<std::path::PathBuf>,
    /// Coordinator `--state-dir` (snapshots to resume from).
    #[arg(long)]
    state_dir: Option<std::path::PathBuf>,
    /// Coordinator `--runs-dir` (default: the coordinator records nothing).
    #[arg(long)]
    runs_dir: Option<std::path::PathBuf>,
    /// Coordinator `--run-name`.
    #[arg(long)]
    run_name: Option<String>,
    /// Coordinator `--fresh`: set the `--state-dir` snapshots aside and start a new
    /// exploration (the test hook's restart still resumes).
    #[arg(long, requires = "state_dir")]
    fresh: bool,
    /// Test hook: drop this fraction of scan and path messages at random (seeded).
    #[arg(long, default_value_t = 0.0)]
    drop_fraction: f64,
    /// Test hook: send this fraction of scans and paths twice, the copy again right after
    /// that robot's next one (a replay; seeded; the fault fractions add up to at most 1).
    #[arg(long, default_value_t = 0.0, value_name = "FRACTION")]
    fault_duplicate: f64,
    /// Test hook: hold this fraction of scans and paths until the robot's next one has
    /// gone out (at most --fault-delay-s), so they arrive out of order.
    #[arg(long, default_value_t = 0.0, value_name = "FRACTION")]
    fault_reorder: f64,
    /// Test hook: delay this fraction of scans and paths by --fault-delay-s.
    #[arg(long, default_value_t = 0.0, value_name = "FRACTION")]
    fault_delay: f64,
    /// The fault hooks' delay, simulated seconds.
    #[arg(long, default_value_t = 2.0, value_name = "S")]
    fault_delay_s: f64,
    /// Test hook: kill the agent of robot R at simulated time T, or as soon after as its
    /// robot follows a path (`R@T`).
    #[arg(long, value_parser = parse_kill)]
    kill_agent: Option<(u16, f64)>,
    /// Test hook: kill the coordinator at simulated time T and start it again.
    #[arg(long)]
    restart_coordinator_at: Option<f64>,
    /// Test hook: the first coordinator aborts at an injected point of its snapshot or log
    /// writes, the N-th time it gets there (`snapshot-written:N`, `snapshot-renamed:N`,
    /// `log-written:N`), and is started again.
    #[arg(long, value_name = "POINT:N")]
    crash_coordinator_at: Option<String>,
    /// Longest wait for the coordinator per synchronisation, ms.
    #[arg(long, default_value_t = 3000)]
    sync_timeout_ms: u64,
    /// Longest wait for the coordinator and every robot's agent to come up, seconds (≥ 1).
    #[arg(long, default_value_t = 30, value_parser = clap::value_parser!(u64).range(1..=3600))]
    startup_wait_s: u64,
    /// Keep the children's logs (by default the temporary log folder is removed after a
    /// run that went well; `--log-dir` folders are always kept).
    #[arg(long)]
    keep_logs: bool,
    /// A lab folder written by `fleet-deploy secure`: the simulator connects to the lab's
    /// router as `simulator`, and with --processes the coordinator and every agent start
    /// with their own identity's file (TLS, user/password, the router's access control).
    /// The router must be running (`fleet-deploy router --config DIR/router.json5`).
    #[arg(long, value_name = "DIR")]
    secure: Option<std::path::PathBuf>,
    /// With `--bus mqtt`: an external `fleet-bridge` the robots connect to, HOST:PORT
    /// (needs --mqtt-users). Without it, the run starts its own bridge on --bridge-listen.
    #[arg(long, value_name = "HOST:PORT")]
    bridge: Option<String>,
    /// With `--bus mqtt` and no --bridge: where the bridge this run starts listens for
    /// MQTT (port 0: a free one).
    #[arg(
        long,
        value_name = "HOST:PORT",
        default_value = "127.0.0.1:0",
        conflicts_with = "bridge"
    )]
    bridge_listen: String,
    /// With `--bus mqtt`: the users file (`robot-<n>:<password>` lines) the robots log in
    /// with; by default the run writes a new one (mode 0600) into its log folder.
    #[arg(long, value_name = "FILE")]
    mqtt_users: Option<std::path::PathBuf>,
    /// Test hook (`--bus mqtt`, the run's own bridge): kill the bridge at simulated time T
    /// and start it again; the robots reconnect.
    #[arg(long, value_name = "T", conflicts_with = "bridge")]
    restart_bridge_at: Option<f64>,
}

/// `sim-fleet run` options.
#[derive(Debug, clap::Args)]
struct RunArgs {
    /// Built-in world (see `sim-fleet worlds`).
    #[arg(long, default_value = "two-rooms", conflicts_with = "world_file")]
    world: String,
    /// A world file instead: TOML (documented in `sim-fleet/worlds/example.toml`) or a ROS
    /// map_server map (`.yaml` next to its PGM image).
    #[arg(long)]
    world_file: Option<std::path::PathBuf>,
    /// Number of robots.
    #[arg(long, default_value_t = 2)]
    agents: usize,
    /// Seed of every random choice: same seed, same run in process (over Zenoh the
    /// processes' timing makes runs differ).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Simulated-time limit, seconds.
    #[arg(long, default_value_t = 86_400.0)]
    max_sim_time: f64,
    /// Write the full report as JSON to this file.
    #[arg(long)]
    report: Option<std::path::PathBuf>,
    /// Print a progress line per scan.
    #[arg(long)]
    progress: bool,
    /// Print a heartbeat line to stderr every this many seconds of wall time (0: never).
    #[arg(long, default_value_t = 10.0)]
    heartbeat_s: f64,
    /// Start pose `x,y,theta` (metres, radians); repeat once per robot.
    #[arg(long = "start", value_parser = parse_pose, allow_hyphen_values = true)]
    starts: Vec<shared_map::Pose2>,
    /// Robot radius override, metres.
    #[arg(long)]
    robot_radius_m: Option<f64>,
    /// Ranger maximum range override, metres.
    #[arg(long)]
    range_max_m: Option<f64>,
    /// Width of the simulated ranger's beam, degrees: a reading returns the surface on the
    /// beam's centre line or a nearer object elsewhere in the cone. 0 is a thin ray, which
    /// passes poles narrower than the gap between two bearings (3 cm beyond 0.86 m at 2°);
    /// 2 (the bearing spacing) covers the whole turn, so no pole is passed.
    #[arg(long, default_value_t = 0.0)]
    beam_width_deg: f64,
    /// Write the final map as GeoJSON (map metres) to this file.
    #[arg(long)]
    map_out: Option<std::path::PathBuf>,
    /// Exploration strategy: `nbv` (next-best-view on the safe region) or `frontier`
    /// (nearest frontier on an occupancy grid, the explore_lite-style baseline).
    #[arg(long, default_value = "nbv")]
    strategy: Strategy,
    /// With `--strategy frontier`: a TOML file with a `[frontier]` table (explore_lite's
    /// `potential_scale`, `gain_scale`, `min_frontier_size`, the grid's keys; documented in
    /// frontier/config/default.toml). The keys it sets replace the values scaled to the
    /// sensor; the rest stay.
    #[arg(long, value_name = "FILE")]
    frontier_config: Option<std::path::PathBuf>,
    /// How the robots scan: `stop` (turn to each bearing, stop, sample: the seed's scan) or
    /// `continuous` (turn at a constant rate with the ranger running, then re-take the
    /// bearings whose readings disagree).
    #[arg(long, default_value = "stop")]
    scan_mode: ScanKind,
    /// Wheel-speed noise of the simulated motors (σ as a fraction of the command).
    #[arg(long, default_value_t = 0.03)]
    wheel_noise: f64,
    /// Rerun view: `spawn` (start a viewer), `connect[=URL]` (a running one),
    /// `save=FILE.rrd`, or `off`.
    #[arg(long, default_value = "off")]
    rerun: viz::RerunSink,
    /// How robots reach the exploration logic: `inproc` (agent and coordinator logic in
    /// this process), `zenoh` (robots publish on the fleet's Zenoh keys; agents and a
    /// coordinator must be running, or use `--processes`) or `mqtt` (as `zenoh`, but each
    /// robot talks MQTT to a `fleet-bridge`, as the ESP32 does).
    #[arg(long, default_value = "inproc")]
    bus: BusMode,
    /// With `--bus zenoh`: start the coordinator and one agent per robot as child
    /// processes on this machine.
    #[arg(long)]
    processes: bool,
    #[command(flatten)]
    zenoh: ZenohRun,
}

/// What the summary's terms mean (shown under `sim-fleet run --help`).
const SUMMARY_TERMS: &str = "\
Summary terms:
  done           why the run ended: complete (no view adds area; the free edge left, if any,
                 was looked at and cannot be resolved), nothing_reachable (free edge is left
                 that no robot can reach a view of), time_limit (--max-sim-time), interrupted
  free edge      map boundary that is not a seen wall: unexplored frontier, metres
  coverage       share of the world's free area (reachable from the starts) inside the map
  false-free     map area more than 5 cm inside obstacles (the map calls a wall free), m²
  obstacles erased  free-standing obstacles whose deepest point is inside the map
  wall lost      metres of wall with an obstacle point inside the map further than 5 cm from
                 its boundary (an erased pole, a way through a thin wall)
  t90, t99       simulated time until 90 % / 99 % coverage
  overlap        the areas each robot saw, summed, over what they saw together, minus 1
  planning       coordinator decision time, median (p50) and 95th percentile (p95), ms
Exit status: 0 when the run ended (complete, nothing reachable or time limit) and its
figures are valid; 1 on an error (including a broken run: a coordinator or agent that
exited, a stale final map); 130 / 143 when interrupted by SIGINT / SIGTERM (a partial
summary is printed first).";

impl ZenohRun {
    /// The fault hooks' settings.
    fn faults(&self) -> sim_fleet::faults::FaultConfig {
        sim_fleet::faults::FaultConfig {
            duplicate: self.fault_duplicate,
            reorder: self.fault_reorder,
            delay: self.fault_delay,
            delay_s: self.fault_delay_s,
        }
    }
}

fn parse_kill(s: &str) -> Result<(u16, f64), String> {
    let (r, t) = s.split_once('@').ok_or("expected ROBOT@SECONDS, e.g. 1@300")?;
    let r = r.parse().map_err(|_| format!("bad robot id `{r}`"))?;
    let t: f64 = t.parse().map_err(|_| format!("bad time `{t}`"))?;
    Ok((r, t))
}

#[derive(Debug, Subcommand)]
enum Command {
    /// List the built-in worlds with their free area.
    Worlds,
    /// Print a built-in world as a world file (TOML; see `sim-fleet/worlds/example.toml`).
    ExportWorld {
        /// Built-in world name.
        name: String,
    },
    /// Explore one world until done (or the time limit) and print the summary.
    // Negative numbers are values (`--start -1,2,0` on a ROS map with a negative origin).
    #[command(allow_negative_numbers = true, after_help = SUMMARY_TERMS)]
    Run(Box<RunArgs>),
    /// Run the grid worlds × agents × strategies × scan modes × seeds on every core; write
    /// results.json, summary.csv and PNG plots to --out.
    Bench(BenchArgs),
}

/// `sim-fleet bench` options.
#[derive(Debug, clap::Args)]
struct BenchArgs {
    /// Comma-separated built-in worlds, or `all`.
    #[arg(long, default_value = "all")]
    worlds: String,
    /// Comma-separated robot counts.
    #[arg(long, default_value = "1,2,4", value_delimiter = ',')]
    agents: Vec<usize>,
    /// Number of seeds per configuration (seeds 1..=K).
    #[arg(long, default_value_t = 5)]
    seeds: u64,
    /// Comma-separated strategies (`nbv`, `frontier`).
    #[arg(long, default_value = "nbv,frontier", value_delimiter = ',')]
    strategy: Vec<Strategy>,
    /// A `[frontier]` table for the frontier runs (as `sim-fleet run --frontier-config`).
    #[arg(long, value_name = "FILE")]
    frontier_config: Option<std::path::PathBuf>,
    /// Comma-separated scan modes (`stop`, `continuous`); with both, the summary ends
    /// with the continuous/stop ratios of scan time and t99.
    #[arg(long, default_value = "stop", value_delimiter = ',')]
    scan_modes: Vec<ScanKind>,
    /// Output directory (created).
    #[arg(long, default_value = "bench-out")]
    out: std::path::PathBuf,
    /// Worker threads (default: every core).
    #[arg(long)]
    jobs: Option<usize>,
    /// Simulated-time limit per run, seconds.
    #[arg(long, default_value_t = 86_400.0)]
    max_sim_time: f64,
    /// Width of the simulated ranger's beam, degrees (as `sim-fleet run --beam-width-deg`).
    #[arg(long, default_value_t = 0.0)]
    beam_width_deg: f64,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

fn main() -> std::process::ExitCode {
    bus::exit_quietly_on_broken_pipe();
    match run_cli() {
        Ok(code) => code,
        Err(e) => {
            if let Some(i) = e.downcast_ref::<sim_fleet::bus_run::Interrupted>() {
                eprintln!("{i}");
                return exit_code(sim_fleet::bus_run::interrupted_exit_code(i.0));
            }
            eprintln!("error: {}", bus::error_line(e.as_ref()));
            std::process::ExitCode::FAILURE
        }
    }
}

fn exit_code(code: i32) -> std::process::ExitCode {
    std::process::ExitCode::from(u8::try_from(code).unwrap_or(1))
}

fn run_cli() -> anyhow::Result<std::process::ExitCode> {
    match Cli::parse().command {
        Command::Worlds => {
            for w in worlds::builtin() {
                println!("{:18} {:6.2} m²  {}", w.name, w.world.free_area(), w.description);
            }
        }
        Command::Bench(a) => bench(a)?,
        Command::ExportWorld { name } => {
            let Some(spec) = worlds::by_name(&name) else { bail!("unknown world {name:?}") };
            print!("{}", sim_fleet::world_file::export(&spec));
        }
        Command::Run(args) => return run(*args),
    }
    Ok(std::process::ExitCode::SUCCESS)
}

/// Options that only mean something over Zenoh, or with `--processes`, given where they
/// would be ignored.
fn check_mode_options(a: &RunArgs) -> anyhow::Result<()> {
    let z = &a.zenoh;
    let zenoh_only: [(&str, bool); 14] = [
        ("--secure", z.secure.is_some()),
        ("--sync-timeout-ms", z.sync_timeout_ms != 3000),
        ("--processes", a.processes),
        ("--drop-fraction", z.drop_fraction != 0.0),
        ("--fault-duplicate", z.fault_duplicate != 0.0),
        ("--fault-reorder", z.fault_reorder != 0.0),
        ("--fault-delay", z.fault_delay != 0.0),
        ("--fault-delay-s", (z.fault_delay_s - 2.0).abs() > 1e-9),
        ("--connect", !z.bus.connect.is_empty()),
        ("--listen", !z.bus.listen.is_empty()),
        ("--zenoh-config", z.bus.zenoh_config.is_some()),
        ("--no-multicast", z.bus.no_multicast),
        ("--root", z.bus.root != "fleet"),
        ("--startup-wait-s", z.startup_wait_s != 30),
    ];
    let mqtt_only = [
        ("--bridge", z.bridge.is_some()),
        ("--bridge-listen", z.bridge_listen != "127.0.0.1:0"),
        ("--mqtt-users", z.mqtt_users.is_some()),
        ("--restart-bridge-at", z.restart_bridge_at.is_some()),
    ];
    if a.bus != BusMode::Mqtt
        && let Some((flag, _)) = mqtt_only.iter().find(|(_, set)| *set)
    {
        bail!("{flag} applies to --bus mqtt only: add --bus mqtt, or leave {flag} out");
    }
    if let Some(t) = z.restart_bridge_at
        && !(t.is_finite() && t >= 0.0)
    {
        bail!("--restart-bridge-at {t}: expected a simulated time in seconds, ≥ 0");
    }
    if a.bus == BusMode::Inproc
        && let Some((flag, _)) = zenoh_only.iter().find(|(_, set)| *set)
    {
        bail!(
            "{flag} applies to --bus zenoh only (this run is in process): add --bus zenoh, or leave {flag} out"
        );
    }
    let processes_only: [(&str, bool); 10] = [
        ("--fresh", z.fresh),
        ("--kill-agent", z.kill_agent.is_some()),
        ("--restart-coordinator-at", z.restart_coordinator_at.is_some()),
        ("--crash-coordinator-at", z.crash_coordinator_at.is_some()),
        ("--state-dir", z.state_dir.is_some()),
        ("--runs-dir", z.runs_dir.is_some()),
        ("--run-name", z.run_name.is_some()),
        ("--bin-dir", z.bin_dir.is_some()),
        ("--log-dir", z.log_dir.is_some()),
        ("--keep-logs", z.keep_logs),
    ];
    if !a.processes
        && let Some((flag, _)) = processes_only.iter().find(|(_, set)| *set)
    {
        bail!(
            "{flag} applies only with --bus zenoh --processes (it acts on the coordinator and \
             agents this simulator starts): add them, or leave {flag} out"
        );
    }
    if z.secure.is_some()
        && let Some((flag, _)) = [
            ("--connect", !z.bus.connect.is_empty()),
            ("--listen", !z.bus.listen.is_empty()),
            ("--zenoh-config", z.bus.zenoh_config.is_some()),
        ]
        .iter()
        .find(|(_, set)| *set)
    {
        bail!(
            "{flag} and --secure do not go together: the lab folder's files say where the router \
             is and who each process is"
        );
    }
    if a.strategy != Strategy::Nbv && a.bus != BusMode::Inproc {
        bail!("--bus zenoh runs the NBV strategy only (the frontier baseline runs in process)");
    }
    Ok(())
}

/// Fails unless `path` can be written: its folder exists and takes a file, and it is not
/// a folder itself. Checked before the run, so a long run is not lost at the end.
fn check_output_file(path: &std::path::Path, option: &str) -> anyhow::Result<()> {
    if path.is_dir() {
        bail!("{option} {}: is a folder; give a file name", path.display());
    }
    let parent = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => std::path::PathBuf::from("."),
    };
    if !parent.is_dir() {
        bail!("{option} {}: the folder {} does not exist", path.display(), parent.display());
    }
    let probe = parent.join(format!(".fleet-write-test-{}", std::process::id()));
    std::fs::write(&probe, b"").with_context(|| {
        format!("{option} {}: cannot write in {}", path.display(), parent.display())
    })?;
    let _ = std::fs::remove_file(&probe);
    Ok(())
}

/// Like [`check_output_file`] for a folder the run writes into (created if missing).
fn check_output_dir(dir: &std::path::Path, option: &str) -> anyhow::Result<()> {
    bus::check_writable_dir(dir, option).map_err(anyhow::Error::msg)
}

/// Whether two paths name one file (by their absolute form: the files need not exist).
fn same_file(a: &std::path::Path, b: &std::path::Path) -> bool {
    let abs = |p: &std::path::Path| std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf());
    abs(a) == abs(b)
}

/// Everything about a run's options that can be checked before it starts.
/// `--beam-width-deg`, for `run` and `bench` alike.
fn check_beam_width(deg: f64) -> anyhow::Result<()> {
    if !(0.0..=30.0).contains(&deg) {
        bail!("--beam-width-deg must be in [0, 30] degrees, got {deg}");
    }
    Ok(())
}

/// The most robots one run takes (the scale runs of issue 15 use 64).
const MAX_AGENTS: usize = 64;

fn validate(a: &RunArgs) -> anyhow::Result<()> {
    check_mode_options(a)?;
    if a.agents == 0 || a.agents > MAX_AGENTS {
        bail!("--agents must be between 1 and {MAX_AGENTS}, got {}", a.agents);
    }
    if !(0.0..0.5).contains(&a.wheel_noise) {
        bail!("--wheel-noise must be a fraction in [0, 0.5), got {}", a.wheel_noise);
    }
    if !(a.max_sim_time.is_finite() && a.max_sim_time > 0.0) {
        bail!("--max-sim-time must be a positive number of seconds, got {}", a.max_sim_time);
    }
    if !(a.heartbeat_s.is_finite() && a.heartbeat_s >= 0.0) {
        bail!("--heartbeat-s must be 0 (off) or a positive number of seconds");
    }
    if let Some(r) = a.robot_radius_m
        && !(r > 0.01 && r < 2.0)
    {
        bail!("--robot-radius-m must be in (0.01, 2) m, got {r}");
    }
    if let Some(r) = a.range_max_m
        && !(r > 0.1 && r < 60.0)
    {
        bail!("--range-max-m must be in (0.1, 60) m, got {r}");
    }
    check_beam_width(a.beam_width_deg)?;
    if !(0.0..1.0).contains(&a.zenoh.drop_fraction) {
        bail!("--drop-fraction must be in [0, 1), got {}", a.zenoh.drop_fraction);
    }
    a.zenoh.faults().validate().map_err(|e| anyhow::anyhow!(e))?;
    if let Some(p) = &a.report {
        check_output_file(p, "--report")?;
    }
    if let Some(p) = &a.map_out {
        check_output_file(p, "--map-out")?;
    }
    if let viz::RerunSink::Save(p) = &a.rerun {
        check_output_file(p, "--rerun save=")?;
    }
    if a.bus != BusMode::Inproc {
        a.zenoh.bus.validate()?;
    }
    let z = &a.zenoh;
    for (dir, option) in
        [(&z.state_dir, "--state-dir"), (&z.runs_dir, "--runs-dir"), (&z.log_dir, "--log-dir")]
    {
        if let Some(d) = dir {
            check_output_dir(d, option)?;
        }
    }
    if let Some((robot, at)) = z.kill_agent {
        if usize::from(robot) >= a.agents {
            bail!(
                "--kill-agent {robot}@{at}: there is no robot {robot} (robots 0..{})",
                a.agents - 1
            );
        }
        if !(at.is_finite() && at >= 0.0 && at < a.max_sim_time) {
            bail!(
                "--kill-agent {robot}@{at}: the time must be in [0, --max-sim-time {}) s",
                a.max_sim_time
            );
        }
    }
    if let Some(at) = z.restart_coordinator_at
        && !(at.is_finite() && at >= 0.0 && at < a.max_sim_time)
    {
        bail!("--restart-coordinator-at {at}: must be in [0, --max-sim-time {}) s", a.max_sim_time);
    }
    if let Some(hook) = &z.crash_coordinator_at {
        let known = ["snapshot-written", "snapshot-renamed", "log-written"];
        let valid = hook.split_once(':').is_some_and(|(point, n)| {
            known.contains(&point) && n.parse::<u32>().is_ok_and(|n| n >= 1)
        });
        if !valid {
            bail!("--crash-coordinator-at {hook}: expected POINT:N, POINT one of {known:?}, N ≥ 1");
        }
        if z.state_dir.is_none() {
            bail!(
                "--crash-coordinator-at needs --state-dir (the restarted coordinator resumes from it)"
            );
        }
    }
    if z.sync_timeout_ms == 0 {
        bail!("--sync-timeout-ms must be at least 1");
    }
    // Two outputs into one file: the second would overwrite the first.
    let rrd = match &a.rerun {
        viz::RerunSink::Save(p) => Some(p),
        _ => None,
    };
    let outputs = [
        ("--report", a.report.as_ref()),
        ("--map-out", a.map_out.as_ref()),
        ("--rerun save=", rrd),
    ];
    for (i, (x, px)) in outputs.iter().enumerate() {
        for (y, py) in &outputs[i + 1..] {
            if let (Some(px), Some(py)) = (px, py)
                && same_file(px, py)
            {
                bail!("{x} and {y} name the same file {}: give each its own", px.display());
            }
        }
    }
    if let Some(n) = &z.run_name
        && protocol::RunName::new(n).is_err()
    {
        bail!("--run-name `{n}`: use letters, digits, `-`, `_`, `.` (at most 64)");
    }
    Ok(())
}

/// The world to explore and the robot radius its file sets (if any).
fn load_world(a: &RunArgs) -> anyhow::Result<(worlds::WorldSpec, Option<f64>)> {
    let Some(path) = &a.world_file else {
        let Some(spec) = worlds::by_name(&a.world) else {
            let names: Vec<String> = worlds::builtin().into_iter().map(|w| w.name).collect();
            bail!("unknown world {:?}; built-in worlds: {}", a.world, names.join(", "));
        };
        return Ok((spec, None));
    };
    let ext = path.extension().map(|e| e.to_string_lossy().to_ascii_lowercase());
    match ext.as_deref() {
        Some("yaml" | "yml") => {
            let started = std::time::Instant::now();
            let (spec, notes) = sim_fleet::ros_map::load_with_notes(path, |pgm| {
                if pgm.width * pgm.height >= 250_000 {
                    eprintln!(
                        "loading ROS map {} ({}×{} px): turning the image into a world…",
                        path.display(),
                        pgm.width,
                        pgm.height
                    );
                }
            })
            .with_context(|| format!("loading ROS map {}", path.display()))?;
            if notes.width_px * notes.height_px >= 250_000 {
                eprintln!("loaded in {:.1} s", started.elapsed().as_secs_f64());
            }
            if let Some(w) = notes.dropped_warning(spec.world.free_area()) {
                eprintln!("warning: {w}");
            }
            Ok((spec, None))
        }
        Some("pgm" | "png" | "jpg" | "jpeg" | "bmp") => {
            // The image alone has no resolution or origin.
            let yaml = path.with_extension("yaml");
            bail!(
                "{} is a map image: give the ROS map_server `.yaml` that names it{}",
                path.display(),
                if yaml.exists() {
                    format!(" (`--world-file {}`)", yaml.display())
                } else {
                    String::new()
                }
            );
        }
        _ => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?;
            let stem =
                path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
            let loaded = sim_fleet::world_file::parse(&text, &stem)
                .with_context(|| format!("loading {}", path.display()))?;
            Ok((loaded.spec, loaded.robot_radius_m))
        }
    }
}

fn plural(n: usize, one: &str, many: &str) -> String {
    format!("{n} {}", if n == 1 { one } else { many })
}

/// Reads a `--frontier-config` file and checks it before any run starts (a typo in a key
/// fails here, naming the key and the file, not in the middle of a bench).
fn frontier_file(
    path: Option<&std::path::Path>,
    strategies: &[Strategy],
) -> anyhow::Result<Option<String>> {
    let Some(path) = path else { return Ok(None) };
    if !strategies.contains(&Strategy::Frontier) {
        bail!("--frontier-config tunes the frontier baseline: give --strategy frontier as well");
    }
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("--frontier-config: cannot read {}", path.display()))?;
    // Against the built-in sensors' scaled values: the arena's 0.8 m (2 cm cells) and 2 m.
    for range_max_m in [0.8, 2.0] {
        let base =
            coordinator::core::CoordinatorConfig::for_sensor(Strategy::Frontier, range_max_m, None)
                .map_err(|e| anyhow::anyhow!("{}", e))?;
        base.frontier
            .with_file(&text)
            .map_err(|e| anyhow::anyhow!("--frontier-config {}: {e}", path.display()))?;
    }
    Ok(Some(text))
}

/// Rounds values that print as zero to zero (no "-0.00").
fn z(x: f64, decimals: i32) -> f64 {
    if x.abs() < 0.5 * 10f64.powi(-decimals) { 0.0 } else { x }
}

/// Says so before a big world's slow setup (the size limits are checked at load).
fn check_world_size(spec: &worlds::WorldSpec) {
    let (lo, hi) = sim_fleet::world_file::bounds(&spec.world);
    let (w, h) = (hi.x - lo.x, hi.y - lo.y);
    if w * h > 40_000.0 {
        eprintln!("preparing a large world ({w:.0} × {h:.0} m): setting up takes a while…");
    }
}

fn run(a: RunArgs) -> anyhow::Result<std::process::ExitCode> {
    validate(&a)?;
    let (spec, file_radius) = load_world(&a)?;
    check_world_size(&spec);
    let cfg = RunConfig {
        agents: a.agents,
        seed: a.seed,
        max_sim_time_s: a.max_sim_time,
        progress: a.progress,
        heartbeat_s: a.heartbeat_s,
        starts: (!a.starts.is_empty()).then(|| a.starts.clone()),
        robot_radius_m: a.robot_radius_m.or(file_radius),
        range_max_m: a.range_max_m,
        beam_width_rad: a.beam_width_deg.to_radians(),
        strategy: a.strategy,
        scan: a.scan_mode,
        wheel_noise_frac: a.wheel_noise,
        frontier_file: frontier_file(a.frontier_config.as_deref(), &[a.strategy])?,
        ..RunConfig::default()
    };
    // The header first: a long run shows what it is running from the start.
    println!(
        "world {} · {} · seed {} · strategy {} · {}",
        spec.name,
        plural(cfg.agents, "robot", "robots"),
        cfg.seed,
        a.strategy.name(),
        match (a.bus, a.processes) {
            (BusMode::Inproc, _) => "in process",
            (BusMode::Zenoh, false) => "over Zenoh",
            (BusMode::Zenoh, true) => "over Zenoh, coordinator and agents as child processes",
            (BusMode::Mqtt, false) => "robots over MQTT",
            (BusMode::Mqtt, true) =>
                "robots over MQTT, bridge, coordinator and agents as child processes",
        }
    );
    let started = std::time::Instant::now();
    let view = viz::Viewer::open("fleet-sim", &a.rerun)
        .with_context(|| format!("opening the Rerun view ({})", a.rerun))?;
    let mut bus_figures = None;
    let outcome = match a.bus {
        BusMode::Inproc => run_with_view(&spec, &cfg, &view)?,
        BusMode::Zenoh | BusMode::Mqtt => {
            bus::init_logging();
            let z = a.zenoh;
            let faults = z.faults();
            let mqtt = (a.bus == BusMode::Mqtt).then(|| sim_fleet::bus_run::MqttRun {
                bridge: z.bridge.clone(),
                listen: z.bridge_listen.clone(),
                users: z.mqtt_users.clone(),
            });
            let opts = sim_fleet::bus_run::BusOptions {
                bus: z.bus,
                processes: a.processes,
                bin_dir: z.bin_dir,
                log_dir: z.log_dir,
                drop_fraction: z.drop_fraction,
                faults,
                state_dir: z.state_dir,
                runs_dir: z.runs_dir,
                run_name: z.run_name,
                kill_agent: z.kill_agent.map(|(robot, at)| (protocol::RobotId(robot), at)),
                restart_coordinator_at: z.restart_coordinator_at,
                crash_coordinator_at: z.crash_coordinator_at.clone(),
                sync_timeout_ms: z.sync_timeout_ms,
                startup_wait_s: z.startup_wait_s,
                keep_logs: z.keep_logs,
                fresh: z.fresh,
                secure: z.secure,
                mqtt,
                restart_bridge_at: z.restart_bridge_at,
            };
            let out = sim_fleet::bus_run::run_on_bus(&spec, &cfg, &opts, &view)?;
            bus_figures = Some(out.figures);
            out.outcome
        }
    };
    view.flush();
    if view.errors() > 0 {
        eprintln!(
            "warning: {} Rerun log calls failed (first: {})",
            view.errors(),
            view.first_error().unwrap_or_default()
        );
    }
    print_summary(&outcome.report, bus_figures.as_ref(), started.elapsed().as_secs_f64());
    if let Some(path) = &a.map_out {
        let json = serde_json::to_string(&sim_fleet::geojson::map_geojson(&outcome.map))
            .context("serialising the map")?;
        std::fs::write(path, json).with_context(|| format!("writing {}", path.display()))?;
        println!("map: {}", path.display());
    }
    if let viz::RerunSink::Save(path) = &a.rerun {
        println!("recording: {} (open with `rerun {}`)", path.display(), path.display());
    }
    if let Some(path) = &a.report {
        let mut value = serde_json::to_value(&outcome.report).context("serialising the report")?;
        if let (Some(f), Some(obj)) = (&bus_figures, value.as_object_mut()) {
            obj.insert("bus".into(), serde_json::to_value(f)?);
        }
        let json = serde_json::to_string_pretty(&value).context("serialising the report")?;
        std::fs::write(path, json).with_context(|| format!("writing {}", path.display()))?;
        println!("report: {}", path.display());
    }
    let Some(f) = &bus_figures else { return Ok(std::process::ExitCode::SUCCESS) };
    if let Some(dir) = &f.log_dir {
        println!("logs: {}", dir.display());
    }
    if let Some(sig) = &f.interrupted {
        eprintln!("interrupted by {sig}: the figures above are of the run so far");
        return Ok(exit_code(sim_fleet::bus_run::interrupted_exit_code(sig)));
    }
    // A run scored on a map older than the coordinator's is not a result.
    if let Some((held, latest)) = f.stale_final_map {
        bail!(
            "the figures above describe global map v{held}, the coordinator ended at v{latest} ({} maps failed validation): not a valid result",
            f.invalid_maps
        );
    }
    if !f.children_exited.is_empty() {
        bail!(
            "processes of the fleet exited during the run ({}): the figures above are of a broken run{}",
            f.children_exited.join("; "),
            f.log_dir
                .as_ref()
                .map_or(String::new(), |d| format!("; their logs are in {}", d.display()))
        );
    }
    Ok(std::process::ExitCode::SUCCESS)
}

fn print_summary(
    r: &sim_fleet::fleet::Report,
    bus_figures: Option<&sim_fleet::bus_run::BusFigures>,
    wall: f64,
) {
    let why = match r.done_reason.as_str() {
        "complete" if r.free_edge_m >= 0.005 => format!(
            "complete: no view adds area ({:.2} m of free edge left that robots looked at and cannot resolve)",
            r.free_edge_m
        ),
        "complete" => "complete: no view adds area, no free edge left".to_string(),
        "nothing_reachable" => format!(
            "nothing reachable: {:.2} m of free edge left that no robot can reach a view of",
            r.free_edge_m
        ),
        "time_limit" if r.scans == 0 => {
            "time limit before the first scan ended: nothing explored".to_string()
        }
        "time_limit" => {
            format!("time limit: {:.2} m of free edge still to explore", z(r.free_edge_m, 2))
        }
        "interrupted" => format!(
            "interrupted: {:.2} m of free edge still to explore (the figures are of the run so far)",
            z(r.free_edge_m, 2)
        ),
        other => format!("{other} ({:.2} m of free edge left)", z(r.free_edge_m, 2)),
    };
    println!(
        "done: {why}, after {:.0} s simulated ({:.1} s wall, {:.0}× real time)",
        r.sim_time_s,
        wall,
        r.sim_time_s / wall.max(1e-9)
    );
    println!(
        "coverage {:.2} % of {:.2} m², false-free {:.4} m², obstacles erased {}, wall lost {:.2} m, t90 {}, t99 {}",
        z(r.coverage * 100.0, 2),
        r.free_area_m2,
        z(r.false_free_m2, 4),
        r.obstacles_erased,
        z(r.lost_wall_m, 2),
        fmt_t(r.t90_s),
        fmt_t(r.t99_s)
    );
    println!(
        "scans {} ({} unproductive), path {:.1} m, overlap {:.2}, collisions wall {} robot {}, planning p50 {:.1} ms p95 {:.1} ms{}",
        r.scans,
        r.unproductive_views,
        z(r.path_length_m, 1),
        z(r.overlap_ratio, 2),
        r.collisions.wall,
        r.collisions.robot,
        r.planning_ms.p50,
        r.planning_ms.p95,
        if r.merge_ms.max > 0.0 {
            format!(", merge p50 {:.1} ms p95 {:.1} ms", r.merge_ms.p50, r.merge_ms.p95)
        } else {
            String::new()
        }
    );
    for p in &r.per_robot {
        println!(
            "  robot {}: {}, {:.1} m",
            p.id,
            plural(p.scans, "scan", "scans"),
            z(p.path_length_m, 1)
        );
    }
    let Some(f) = bus_figures else { return };
    println!(
        "bus: {:.0} messages/m², {:.0} bytes/m² (sim {} / coordinator {} / agents {} messages; {} / {} / {} kB), map gaps {}, decision p50 {:.1} ms p95 {:.1} ms, sync timeouts {}, dropped scans {} paths {}",
        f.messages_per_m2,
        f.bytes_per_m2,
        f.sim_messages,
        f.coordinator_messages,
        f.agent_messages,
        f.sim_bytes / 1000,
        f.coordinator_bytes / 1000,
        f.agent_bytes / 1000,
        f.map_gaps,
        f.decision_ms_p50,
        f.decision_ms_p95,
        f.sync_timeouts,
        f.dropped_scans,
        f.dropped_paths
    );
    if let Some(x) = &f.faults {
        println!(
            "faults: scans {} duplicated / {} reordered / {} delayed, paths {} / {} / {}; stale paths refused {}, driven {}",
            x.scans.duplicated,
            x.scans.reordered,
            x.scans.delayed,
            x.paths.duplicated,
            x.paths.reordered,
            x.paths.delayed,
            x.stale_paths_refused,
            x.stale_paths_driven
        );
    }
    if let Some(bridge) = &f.mqtt_bridge {
        println!(
            "mqtt: bridge {bridge}, robots' connections {} (lost {}), ticks whose messages were not acknowledged in time {}",
            f.mqtt_connects, f.mqtt_disconnects, f.mqtt_settle_timeouts
        );
    }
    if !f.coordinator_rejected.is_empty() || !f.agent_rejected.is_empty() {
        println!(
            "rejected: coordinator {:?}, agents {:?}",
            f.coordinator_rejected, f.agent_rejected
        );
    }
}

fn bench(a: BenchArgs) -> anyhow::Result<()> {
    let BenchArgs {
        worlds,
        agents,
        seeds,
        strategy: strategies,
        frontier_config,
        scan_modes,
        out,
        jobs,
        max_sim_time,
        beam_width_deg,
        quiet,
    } = a;
    let frontier_file = frontier_file(frontier_config.as_deref(), &strategies)?;
    let (worlds, out) = (worlds.as_str(), out.as_path());
    let all = worlds::builtin();
    let worlds: Vec<_> = if worlds == "all" {
        all
    } else {
        worlds
            .split(',')
            .map(|name| {
                worlds::by_name(name.trim()).ok_or_else(|| {
                    let names: Vec<&str> = all.iter().map(|w| w.name.as_str()).collect();
                    anyhow::anyhow!("unknown world {name:?}; built-in worlds: {}", names.join(", "))
                })
            })
            .collect::<anyhow::Result<_>>()?
    };
    if let Some(&bad) = agents.iter().find(|&&n| n == 0 || n > MAX_AGENTS) {
        bail!("--agents values must be between 1 and {MAX_AGENTS}, got {bad}");
    }
    if seeds == 0 || strategies.is_empty() || agents.is_empty() || scan_modes.is_empty() {
        bail!("--seeds, --agents, --strategy and --scan-modes must each give at least one value");
    }
    if !(max_sim_time.is_finite() && max_sim_time > 0.0) {
        bail!("--max-sim-time must be a positive number of seconds");
    }
    check_beam_width(beam_width_deg)?;
    // Found now, not after hours of runs.
    check_output_dir(out, "--out")?;
    if let Some(0) = jobs {
        bail!("--jobs must be at least 1");
    }
    let jobs = jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let spec = sim_fleet::bench::BenchSpec {
        worlds,
        agents,
        seeds: (1..=seeds).collect(),
        strategies,
        scan_modes,
        jobs,
        max_sim_time_s: max_sim_time,
        progress: !quiet,
        frontier_file,
        beam_width_rad: beam_width_deg.to_radians(),
    };
    let results = sim_fleet::bench::run_bench(&spec);
    for w in sim_fleet::bench::write_outputs(&results, out)? {
        eprintln!("warning: {w}");
    }
    for e in &results.meta.errors {
        eprintln!("error: {e}");
    }
    let m = &results.meta;
    println!(
        "{} runs on {} workers in {:.1} s wall; {:.0} s simulated; {:.0} simulated s per wall s per core; peak RSS {:.1} MiB",
        m.runs, m.jobs, m.wall_s, m.sim_s, m.sim_speed_per_core, m.peak_rss_mib
    );
    print!("{}", sim_fleet::bench::summary_csv(&results.reports));
    print!("{}", sim_fleet::bench::scan_mode_ratios(&results.reports));
    print!("{}", sim_fleet::bench::strategy_ratios(&results.reports));
    println!("written: {}/{{results.json, summary.csv, *.png}}", out.display());
    if !m.errors.is_empty() {
        bail!("{} runs could not start", m.errors.len());
    }
    Ok(())
}

fn parse_pose(s: &str) -> Result<shared_map::Pose2, String> {
    let parts: Vec<&str> = s.split(',').collect();
    let [x, y, theta] = parts.as_slice() else {
        return Err(format!("expected x,y,theta (three numbers), got {s:?}"));
    };
    let num = |v: &str| v.trim().parse::<f64>().map_err(|e| format!("{v:?} is not a number: {e}"));
    let (x, y, theta) = (num(x)?, num(y)?, num(theta)?);
    if !(x.is_finite() && y.is_finite() && theta.is_finite()) {
        return Err("start pose must be finite".to_string());
    }
    if theta.abs() > 1e3 {
        return Err(format!("theta {theta} rad is not a heading (give it within ±π)"));
    }
    Ok(shared_map::Pose2::new(x, y, shared_map::geom::wrap_tau(theta)))
}

fn fmt_t(t: Option<f64>) -> String {
    t.map_or_else(|| "—".to_string(), |t| format!("{t:.0} s"))
}
