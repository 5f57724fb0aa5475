//! `coordinator`: the fleet coordinator as a Zenoh process, and the replay of its logs.
//!
//! `coordinator run` subscribes to everything under the key-space root in one ordered
//! stream (so the run log holds exactly the order things were handled in), watches agent
//! liveliness, merges local maps, plans, publishes targets, the versioned global map (also
//! served by a queryable for late joiners) and its counters. `--state-dir` keeps a snapshot
//! to resume from; `--runs-dir` keeps an append-only log of every run.
//!
//! `coordinator replay runs/<name>` rebuilds the coordinator's whole state from a log without
//! robots and checks it against what was published and the digests recorded at each snapshot.

mod runtime;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use coordinator::{CoordinatorConfig, Strategy};
use std::path::PathBuf;

#[derive(Debug, Parser)]
#[command(
    version,
    about = "fleet coordinator: merges local maps, assigns next-best-view targets, records runs"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// Robot and sensor parameters both subcommands need.
#[derive(Debug, Clone, clap::Args)]
struct FleetParams {
    /// Ranger maximum range of the fleet's robots, metres (VL53L0X: 2). Default: the
    /// snapshot's when resuming, else what the robots announce on `robot/<n>/info` (the
    /// coordinator waits for the first announcement); replay: the recorded one, else 2.
    #[arg(long)]
    range_max_m: Option<f64>,
    /// Robot radius, metres. Default as for `--range-max-m` (replay: 0.08).
    #[arg(long)]
    robot_radius_m: Option<f64>,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Coordinate a fleet over Zenoh until interrupted.
    #[command(allow_negative_numbers = true)]
    Run(runtime::RunArgs),
    /// Rebuild the global map of a recorded run and compare it with the recorded one.
    Replay {
        /// The run folder (`runs/<name>`) or its `messages.log`.
        dir: PathBuf,
        /// Key-space root the run used.
        #[arg(long, default_value = "fleet")]
        root: String,
        #[command(flatten)]
        params: FleetParams,
        /// Write the rebuilt map as JSON (safe region, map metres) to this file.
        #[arg(long)]
        map_out: Option<PathBuf>,
    },
}

fn main() -> std::process::ExitCode {
    bus::init_logging();
    bus::exit_quietly_on_broken_pipe();
    match run(Cli::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("{}", bus::error_line(e.as_ref()));
            std::process::ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Run(args) => {
            let rt = tokio::runtime::Builder::new_multi_thread()
                .worker_threads(2)
                .enable_all()
                .build()
                .context("starting the async runtime")?;
            rt.block_on(runtime::run(args))
        }
        Command::Replay { dir, root, params, map_out } => {
            let keys = protocol::keys::KeySpace::new(&root).context("--root")?;
            // The settings the run was made with, unless overridden.
            let recorded = coordinator::record::recorded_info(&dir, &keys);
            let range = params
                .range_max_m
                .or(recorded.as_ref().map(|i| protocol::NodeInfo::metres(i.sensor.range_max_m)))
                .unwrap_or(2.0);
            let radius = params.robot_radius_m.or(recorded
                .as_ref()
                .map(|i| protocol::NodeInfo::metres(i.robot_radius_m))
                .filter(|&r| r > 0.0));
            let cfg = CoordinatorConfig::for_sensor(Strategy::Nbv, range, radius)?;
            let replay = coordinator::record::replay(&dir, &keys, cfg)?;
            // (No "-0.0000": an empty map's area rounds to zero.)
            let area = if replay.map.area().abs() < 5e-5 { 0.0 } else { replay.map.area() };
            if replay.records > 0 && replay.merged == 0 && replay.recorded_area_m2.is_none() {
                anyhow::bail!(
                    "{} holds {} records, none a local or global map of root `{root}`: was the \
                     run recorded under another --root?",
                    dir.display(),
                    replay.records
                );
            }
            #[allow(clippy::print_stdout)]
            {
                println!("records:      {}", replay.records);
                println!("merged:       {} local maps, {} resets", replay.merged, replay.resets);
                println!("rebuilt area: {area:.4} m²");
                match replay.recorded_area_m2 {
                    Some(rec) => println!(
                        "recorded:     {:.4} m² (difference {:.4} %)",
                        rec + 0.0,
                        100.0 * (area - rec).abs() / rec.abs().max(1e-3)
                    ),
                    None => println!("recorded:     no global map in the log"),
                }
                println!(
                    "plans:        {} published, {} plan ids reused",
                    replay.plans, replay.reused_plan_ids
                );
                match (replay.exact, replay.lineage_broken) {
                    (Some(true), _) => println!("exact:        yes (every vertex and label)"),
                    (Some(false), true) => println!(
                        "exact:        no (the log cannot rebuild the state alone, see \
                         `lineage`: the area is compared)"
                    ),
                    (Some(false), false) => println!("exact:        no"),
                    (None, _) => {}
                }
                println!(
                    "state:        {} changes; {} of {} snapshot checkpoints matched (map, \
                     assignments, view memory, plan ids, counters){}",
                    replay.changes,
                    replay.checkpoints_matched,
                    replay.checkpoints,
                    if replay.checkpoints == 0 { "; no journal (older build)" } else { "" }
                );
                println!("coordinators: {} process(es) recorded this run", replay.coordinator_runs);
                if replay.lineage_broken {
                    println!(
                        "lineage:      broken (a log write failed, or a resume did not say \
                         where it stood): later checkpoints not compared"
                    );
                }
                if replay.skipped_records > 0 {
                    println!(
                        "skipped:      {} damaged stretch(es) of the log (checksum failed)",
                        replay.skipped_records
                    );
                }
                if replay.torn_tail_bytes > 0 {
                    println!(
                        "torn tail:    {} bytes after the last complete record (crash)",
                        replay.torn_tail_bytes
                    );
                }
            }
            if let Some(path) = map_out {
                std::fs::write(&path, serde_json::to_string(&replay.map)?)
                    .with_context(|| format!("writing {}", path.display()))?;
            }
            if replay.reused_plan_ids > 0 {
                anyhow::bail!(
                    "{} plan ids were published twice for different plans: robots drop the \
                     second as a duplicate",
                    replay.reused_plan_ids
                );
            }
            // A check that does not hold is a failure, not a report. The same changes in
            // the same order make the same state, across restarts too (a resumed
            // coordinator re-applies what its snapshot missed).
            if replay.checkpoints_matched < replay.checkpoints {
                anyhow::bail!(
                    "{} of {} snapshot checkpoints differ from the rebuilt state: the log does \
                     not replay to what the coordinator held",
                    replay.checkpoints - replay.checkpoints_matched,
                    replay.checkpoints
                );
            }
            if replay.exact == Some(false) && !replay.lineage_broken {
                anyhow::bail!(
                    "the rebuilt map differs from the last published one (area {area:.4} m² vs \
                     {:.4} m²): the log does not replay to what was published",
                    replay.recorded_area_m2.unwrap_or(0.0)
                );
            }
            if let Some(rec) = replay.recorded_area_m2
                && (area - rec).abs() > (1e-3 * rec.abs()).max(1e-3)
            {
                anyhow::bail!(
                    "the rebuilt map ({area:.4} m²) differs from the recorded one ({rec:.4} m²) by \
                     more than 0.1 %: the log does not replay to what was published"
                );
            }
            Ok(())
        }
    }
}
