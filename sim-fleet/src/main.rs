//! `sim-fleet`: run a simulated fleet on a built-in world and print the summary.
#![allow(clippy::print_stdout)]

use anyhow::{Context, bail};
use clap::{Parser, Subcommand};
use sim_fleet::fleet::{RunConfig, Strategy, run_with_view};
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
    /// Test hook: drop this fraction of scan and path messages at random (seeded).
    #[arg(long, default_value_t = 0.0)]
    drop_fraction: f64,
    /// Test hook: kill the agent of robot R at simulated time T, or as soon after as its
    /// robot follows a path (`R@T`).
    #[arg(long, value_parser = parse_kill)]
    kill_agent: Option<(u16, f64)>,
    /// Test hook: kill the coordinator at simulated time T and start it again.
    #[arg(long)]
    restart_coordinator_at: Option<f64>,
    /// Longest wait for the coordinator per synchronisation, ms.
    #[arg(long, default_value_t = 3000)]
    sync_timeout_ms: u64,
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
    #[command(allow_negative_numbers = true)]
    Run {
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
        /// Seed of every random choice: same seed, same run.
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
        /// Start pose `x,y,theta` (metres, radians); repeat once per robot.
        #[arg(long = "start", value_parser = parse_pose, allow_hyphen_values = true)]
        starts: Vec<shared_map::Pose2>,
        /// Robot radius override, metres.
        #[arg(long)]
        robot_radius_m: Option<f64>,
        /// Ranger maximum range override, metres.
        #[arg(long)]
        range_max_m: Option<f64>,
        /// Write the final map as GeoJSON (map metres) to this file.
        #[arg(long)]
        map_out: Option<std::path::PathBuf>,
        /// Exploration strategy: `nbv` (next-best-view on the safe region) or `frontier`
        /// (nearest frontier on an occupancy grid, the explore_lite-style baseline).
        #[arg(long, default_value = "nbv")]
        strategy: Strategy,
        /// Wheel-speed noise of the simulated motors (σ as a fraction of the command).
        #[arg(long, default_value_t = 0.03)]
        wheel_noise: f64,
        /// Rerun view: `spawn` (start a viewer), `connect[=URL]` (a running one),
        /// `save=FILE.rrd`, or `off`. Default: saved next to `--report` (FILE.rrd), else off.
        #[arg(long)]
        rerun: Option<viz::RerunSink>,
        /// How robots reach the exploration logic: `inproc` (agent and coordinator logic in
        /// this process) or `zenoh` (robots publish on the fleet's Zenoh keys; agents and a
        /// coordinator must be running, or use `--processes`).
        #[arg(long, default_value = "inproc")]
        bus: BusMode,
        /// With `--bus zenoh`: start the coordinator and one agent per robot as child
        /// processes on this machine.
        #[arg(long)]
        processes: bool,
        #[command(flatten)]
        zenoh: Box<ZenohRun>,
    },
    /// Run the grid worlds × agents × strategies × seeds on every core; write
    /// results.json, summary.csv and PNG plots to --out.
    Bench {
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
        /// Output directory (created).
        #[arg(long, default_value = "bench-out")]
        out: std::path::PathBuf,
        /// Worker threads (default: every core).
        #[arg(long)]
        jobs: Option<usize>,
        /// Simulated-time limit per run, seconds.
        #[arg(long, default_value_t = 86_400.0)]
        max_sim_time: f64,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
    },
}

fn main() -> anyhow::Result<()> {
    match Cli::parse().command {
        Command::Worlds => {
            for w in worlds::builtin() {
                println!("{:18} {:6.2} m²  {}", w.name, w.world.free_area(), w.description);
            }
        }
        Command::Bench { worlds, agents, seeds, strategy, out, jobs, max_sim_time, quiet } => {
            bench(&worlds, agents, seeds, strategy, &out, jobs, max_sim_time, quiet)?;
        }
        Command::ExportWorld { name } => {
            let Some(spec) = worlds::by_name(&name) else { bail!("unknown world {name:?}") };
            print!("{}", sim_fleet::world_file::export(&spec));
        }
        Command::Run {
            world,
            world_file,
            agents,
            seed,
            max_sim_time,
            report,
            progress,
            starts,
            robot_radius_m,
            range_max_m,
            map_out,
            strategy,
            wheel_noise,
            rerun,
            bus,
            processes,
            zenoh,
        } => {
            let (spec, file_radius) = match &world_file {
                Some(path) if path.extension().is_some_and(|e| e == "yaml" || e == "yml") => {
                    let spec = sim_fleet::ros_map::load(path)
                        .with_context(|| format!("loading ROS map {}", path.display()))?;
                    (spec, None)
                }
                Some(path)
                    if path.extension().is_some_and(|e| {
                        ["pgm", "png", "jpg", "jpeg", "bmp"]
                            .iter()
                            .any(|x| e.eq_ignore_ascii_case(x))
                    }) =>
                {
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
                Some(path) => {
                    let text = std::fs::read_to_string(path)
                        .with_context(|| format!("reading {}", path.display()))?;
                    let stem = path
                        .file_stem()
                        .map(|s| s.to_string_lossy().into_owned())
                        .unwrap_or_default();
                    let loaded = sim_fleet::world_file::parse(&text, &stem)
                        .with_context(|| format!("loading {}", path.display()))?;
                    (loaded.spec, loaded.robot_radius_m)
                }
                None => {
                    let Some(spec) = worlds::by_name(&world) else {
                        let names: Vec<String> =
                            worlds::builtin().into_iter().map(|w| w.name).collect();
                        bail!("unknown world {world:?}; built-in worlds: {}", names.join(", "));
                    };
                    (spec, None)
                }
            };
            let robot_radius_m = robot_radius_m.or(file_radius);
            if agents == 0 || agents > 32 {
                bail!("--agents must be between 1 and 32, got {agents}");
            }
            if !(0.0..0.5).contains(&wheel_noise) {
                bail!("--wheel-noise must be a fraction in [0, 0.5), got {wheel_noise}");
            }
            if !(max_sim_time.is_finite() && max_sim_time > 0.0) {
                bail!("--max-sim-time must be a positive number of seconds");
            }
            let started = std::time::Instant::now();
            let cfg = RunConfig {
                agents,
                seed,
                max_sim_time_s: max_sim_time,
                progress,
                starts: (!starts.is_empty()).then_some(starts),
                robot_radius_m,
                range_max_m,
                strategy,
                wheel_noise_frac: wheel_noise,
                ..RunConfig::default()
            };
            let sink = rerun.unwrap_or_else(|| {
                report
                    .as_ref()
                    .map_or(viz::RerunSink::Off, |p| viz::RerunSink::Save(p.with_extension("rrd")))
            });
            let view = viz::Viewer::open("fleet-sim", &sink)
                .with_context(|| format!("opening the Rerun view ({sink})"))?;
            let mut bus_figures = None;
            let outcome = match bus {
                BusMode::Inproc => {
                    if processes {
                        bail!("--processes needs --bus zenoh");
                    }
                    run_with_view(&spec, &cfg, &view)?
                }
                BusMode::Zenoh => {
                    bus::init_logging();
                    if !(0.0..1.0).contains(&zenoh.drop_fraction) {
                        bail!("--drop-fraction must be in [0, 1)");
                    }
                    let z = *zenoh;
                    let opts = sim_fleet::bus_run::BusOptions {
                        bus: z.bus,
                        processes,
                        bin_dir: z.bin_dir,
                        log_dir: z.log_dir,
                        drop_fraction: z.drop_fraction,
                        state_dir: z.state_dir,
                        runs_dir: z.runs_dir,
                        run_name: z.run_name,
                        kill_agent: z.kill_agent,
                        restart_coordinator_at: z.restart_coordinator_at,
                        sync_timeout_ms: z.sync_timeout_ms,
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
            let r = &outcome.report;
            let wall = started.elapsed().as_secs_f64();
            println!(
                "world {} · {} robots · seed {} · strategy {}",
                r.world, r.agents, r.seed, r.strategy
            );
            println!(
                "done: {} (free edge left {:.2} m) after {:.0} s simulated ({:.1} s wall, {:.0}× real time)",
                r.done_reason,
                r.free_edge_m,
                r.sim_time_s,
                wall,
                r.sim_time_s / wall.max(1e-9)
            );
            println!(
                "coverage {:.2} % of {:.2} m², false-free {:.4} m², obstacles erased {}, t90 {}, t99 {}",
                r.coverage * 100.0,
                r.free_area_m2,
                r.false_free_m2,
                r.obstacles_erased,
                fmt_t(r.t90_s),
                fmt_t(r.t99_s)
            );
            println!(
                "scans {}, path {:.1} m, overlap {:.2}, collisions wall {} robot {}, planning p50 {:.1} ms p95 {:.1} ms",
                r.scans,
                r.path_length_m,
                r.overlap_ratio,
                r.collisions.wall,
                r.collisions.robot,
                r.planning_ms.p50,
                r.planning_ms.p95
            );
            for p in &r.per_robot {
                println!("  robot {}: {} scans, {:.1} m", p.id, p.scans, p.path_length_m);
            }
            if let Some(path) = map_out {
                let json = serde_json::to_string(&sim_fleet::geojson::map_geojson(&outcome.map))
                    .context("serialising the map")?;
                std::fs::write(&path, json)
                    .with_context(|| format!("writing {}", path.display()))?;
                println!("map: {}", path.display());
            }
            if let viz::RerunSink::Save(path) = &sink {
                println!("recording: {} (open with `rerun {}`)", path.display(), path.display());
            }
            if let Some(f) = &bus_figures {
                println!(
                    "bus: {:.0} messages/m², {:.0} bytes/m² (sim {} / coordinator {} / agents {} messages), decision p50 {:.1} ms p95 {:.1} ms, sync timeouts {}, dropped scans {} paths {}",
                    f.messages_per_m2,
                    f.bytes_per_m2,
                    f.sim_messages,
                    f.coordinator_messages,
                    f.agent_messages,
                    f.decision_ms_p50,
                    f.decision_ms_p95,
                    f.sync_timeouts,
                    f.dropped_scans,
                    f.dropped_paths
                );
                if !f.coordinator_rejected.is_empty() || !f.agent_rejected.is_empty() {
                    println!(
                        "rejected: coordinator {:?}, agents {:?}",
                        f.coordinator_rejected, f.agent_rejected
                    );
                }
            }
            if let Some(path) = report {
                let mut value = serde_json::to_value(r).context("serialising the report")?;
                if let (Some(f), Some(obj)) = (&bus_figures, value.as_object_mut()) {
                    obj.insert("bus".into(), serde_json::to_value(f)?);
                }
                let json =
                    serde_json::to_string_pretty(&value).context("serialising the report")?;
                std::fs::write(&path, json)
                    .with_context(|| format!("writing {}", path.display()))?;
                println!("report: {}", path.display());
            }
            // A run scored on a map older than the coordinator's is not a result.
            if let Some((held, latest)) = bus_figures.as_ref().and_then(|f| f.stale_final_map) {
                bail!(
                    "the figures above describe global map v{held}, the coordinator ended at v{latest} ({} maps failed validation): not a valid result",
                    bus_figures.as_ref().map_or(0, |f| f.invalid_maps)
                );
            }
        }
    }
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn bench(
    worlds: &str,
    agents: Vec<usize>,
    seeds: u64,
    strategies: Vec<Strategy>,
    out: &std::path::Path,
    jobs: Option<usize>,
    max_sim_time: f64,
    quiet: bool,
) -> anyhow::Result<()> {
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
    if let Some(&bad) = agents.iter().find(|&&n| n == 0 || n > 32) {
        bail!("--agents values must be between 1 and 32, got {bad}");
    }
    if seeds == 0 || strategies.is_empty() || agents.is_empty() {
        bail!("--seeds, --agents and --strategy must each give at least one value");
    }
    if !(max_sim_time.is_finite() && max_sim_time > 0.0) {
        bail!("--max-sim-time must be a positive number of seconds");
    }
    let jobs = jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let spec = sim_fleet::bench::BenchSpec {
        worlds,
        agents,
        seeds: (1..=seeds).collect(),
        strategies,
        jobs,
        max_sim_time_s: max_sim_time,
        progress: !quiet,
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
    Ok(shared_map::Pose2::new(x, y, theta))
}

fn fmt_t(t: Option<f64>) -> String {
    t.map_or_else(|| "—".to_string(), |t| format!("{t:.0} s"))
}
