//! `sim-fleet bench`: the exploration grid (worlds × agents × strategies × scan modes ×
//! seeds) on every core, with the files every later claim is quoted from.
//!
//! * `results.json` — `{ meta, reports: [Report…] }`, all runs in grid order;
//! * `summary.csv` — one row per world × agents × configuration (the strategy, with
//!   `+continuous` for continuous scans): how the runs ended (complete / nothing
//!   reachable / time limit, separate columns), then medians with min/max over the runs
//!   that ended on their own (time-limited runs are listed, not averaged in) of coverage,
//!   t90/t95/t97/t99 (each with how many runs reached it), scans and path at 95 % and at
//!   the end, scan time, planning p95 and overlap; worst false-free area, erased obstacles
//!   and total contacts over all runs (see [`summary_csv`]);
//! * `strategies.csv` — NBV / frontier ratios of t95, scans and path to 95 % per world ×
//!   agents, when both ran ([`strategy_ratios`]); `scan_modes.csv` likewise for the two
//!   scan modes;
//! * `coverage_<world>.png` — median coverage vs simulated time per agents × strategy;
//! * `speedup.png` — t(1 agent) / t(N agents) per world and strategy, timed at the highest
//!   coverage every run of that world and strategy reached.
//!
//! Runs are independent and deterministic, so the order the workers take them in does not
//! change any result.

use crate::fleet::{Report, RunConfig, ScanKind, Strategy, run};
use crate::worlds::WorldSpec;
use serde::Serialize;
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

/// What to run.
#[derive(Debug, Clone)]
pub struct BenchSpec {
    /// Worlds.
    pub worlds: Vec<WorldSpec>,
    /// Robot counts.
    pub agents: Vec<usize>,
    /// Seeds.
    pub seeds: Vec<u64>,
    /// Strategies.
    pub strategies: Vec<Strategy>,
    /// Scan modes.
    pub scan_modes: Vec<ScanKind>,
    /// Worker threads.
    pub jobs: usize,
    /// Simulated-time limit per run, seconds.
    pub max_sim_time_s: f64,
    /// Print a progress bar to stderr.
    pub progress: bool,
    /// A `[frontier]` table for the frontier runs (see [`RunConfig::frontier_file`]).
    pub frontier_file: Option<String>,
    /// The ranger's beam width, radians (see [`RunConfig::beam_width_rad`]).
    pub beam_width_rad: f64,
}

/// Bench-wide figures.
#[derive(Debug, Clone, Serialize)]
pub struct BenchMeta {
    /// Runs done.
    pub runs: usize,
    /// Worker threads.
    pub jobs: usize,
    /// Wall time of the whole grid, seconds.
    pub wall_s: f64,
    /// Simulated seconds of all runs.
    pub sim_s: f64,
    /// Simulated seconds per wall second of one worker (sum over runs of sim time / sum of
    /// their wall times).
    pub sim_speed_per_core: f64,
    /// Peak resident memory of the process, MiB (Linux `VmHWM`; 0 where unknown).
    pub peak_rss_mib: f64,
    /// Runs that could not start (message per run).
    pub errors: Vec<String>,
    /// The simulated ranger's beam width, degrees (0: a thin ray).
    pub beam_width_deg: f64,
}

/// All reports and the bench figures.
#[derive(Debug, Clone, Serialize)]
pub struct BenchResults {
    /// Bench-wide figures.
    pub meta: BenchMeta,
    /// One report per run, grid order.
    pub reports: Vec<Report>,
}

/// A run's report and wall seconds, or why it could not start.
type RunResult = Result<(Report, f64), String>;

/// (world, agents, configuration label: see [`config_label`]).
type ConfigKey = (String, usize, String);

/// A run's configuration as the summary names it: the strategy, with `+continuous` when
/// the robots scanned continuously.
pub fn config_label(r: &Report) -> String {
    if r.scan_mode == ScanKind::Stop.name() {
        r.strategy.clone()
    } else {
        format!("{}+{}", r.strategy, r.scan_mode)
    }
}

/// A plot line: label, world index, whether NBV, points.
type Line = (String, usize, bool, Vec<(f64, f64)>);

struct Job {
    world: usize,
    agents: usize,
    strategy: Strategy,
    scan: ScanKind,
    seed: u64,
}

/// Runs the grid.
pub fn run_bench(spec: &BenchSpec) -> BenchResults {
    let mut jobs = Vec::new();
    for (w, _) in spec.worlds.iter().enumerate() {
        for &agents in &spec.agents {
            for &strategy in &spec.strategies {
                for &scan in &spec.scan_modes {
                    for &seed in &spec.seeds {
                        jobs.push(Job { world: w, agents, strategy, scan, seed });
                    }
                }
            }
        }
    }
    // Big worlds and few robots take longest: start them first so no core idles at the end.
    let mut order: Vec<usize> = (0..jobs.len()).collect();
    order.sort_by(|&a, &b| {
        let cost = |j: &Job| spec.worlds[j.world].world.free_area() / j.agents as f64;
        cost(&jobs[b]).total_cmp(&cost(&jobs[a]))
    });
    let next = AtomicUsize::new(0);
    let finished = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<RunResult>>> =
        Mutex::new((0..jobs.len()).map(|_| None).collect());
    let started = Instant::now();
    let workers = spec.jobs.clamp(1, jobs.len().max(1));
    std::thread::scope(|scope| {
        for _ in 0..workers {
            scope.spawn(|| {
                loop {
                    let k = next.fetch_add(1, Ordering::Relaxed);
                    let Some(&i) = order.get(k) else { break };
                    let job = &jobs[i];
                    let cfg = RunConfig {
                        agents: job.agents,
                        seed: job.seed,
                        strategy: job.strategy,
                        scan: job.scan,
                        max_sim_time_s: spec.max_sim_time_s,
                        frontier_file: spec.frontier_file.clone(),
                        beam_width_rad: spec.beam_width_rad,
                        ..RunConfig::default()
                    };
                    let t0 = Instant::now();
                    let outcome = run(&spec.worlds[job.world], &cfg)
                        .map(|o| (o.report, t0.elapsed().as_secs_f64()))
                        .map_err(|e| {
                            format!(
                                "{} · {} agents · {} · {} scan · seed {}: {e}",
                                spec.worlds[job.world].name,
                                job.agents,
                                job.strategy.name(),
                                job.scan.name(),
                                job.seed
                            )
                        });
                    if let Ok(mut r) = results.lock() {
                        r[i] = Some(outcome);
                    }
                    let done = finished.fetch_add(1, Ordering::Relaxed) + 1;
                    if spec.progress {
                        progress_bar(done, jobs.len(), started.elapsed().as_secs_f64());
                    }
                }
            });
        }
    });
    if spec.progress {
        eprintln!();
    }
    let wall_s = started.elapsed().as_secs_f64();
    let results = results.into_inner().unwrap_or_else(std::sync::PoisonError::into_inner);
    let (mut reports, mut errors, mut run_wall) = (Vec::new(), Vec::new(), 0.0);
    for r in results.into_iter().flatten() {
        match r {
            Ok((report, wall)) => {
                run_wall += wall;
                reports.push(report);
            }
            Err(e) => errors.push(e),
        }
    }
    let sim_s: f64 = reports.iter().map(|r| r.sim_time_s).sum();
    BenchResults {
        meta: BenchMeta {
            runs: reports.len(),
            jobs: workers,
            wall_s,
            sim_s,
            sim_speed_per_core: sim_s / run_wall.max(1e-9),
            peak_rss_mib: peak_rss_mib(),
            errors,
            beam_width_deg: spec.beam_width_rad.to_degrees(),
        },
        reports,
    }
}

fn progress_bar(done: usize, total: usize, elapsed_s: f64) {
    let width = 30;
    let filled = done * width / total.max(1);
    let eta = elapsed_s / done.max(1) as f64 * (total - done) as f64;
    let mut err = std::io::stderr().lock();
    // Best effort: a closed stderr must not stop the bench.
    let _ = write!(
        err,
        "\r[{}{}] {done}/{total} runs · {:.0} s elapsed · ~{:.0} s left ",
        "#".repeat(filled),
        "-".repeat(width - filled),
        elapsed_s,
        eta
    );
    let _ = err.flush();
}

/// Peak resident set size of this process, MiB (0 where `/proc` is unavailable).
pub fn peak_rss_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1).and_then(|kb| kb.parse::<f64>().ok()))
        })
        .map_or(0.0, |kb| kb / 1024.0)
}

/// Median, min and max (`None` for no values).
pub fn spread(values: &mut [f64]) -> Option<(f64, f64, f64)> {
    if values.is_empty() {
        return None;
    }
    values.sort_by(f64::total_cmp);
    let n = values.len();
    let median = if n % 2 == 1 { values[n / 2] } else { 0.5 * (values[n / 2 - 1] + values[n / 2]) };
    Some((median, values[0], values[n - 1]))
}

/// One configuration's runs.
fn groups(reports: &[Report]) -> Vec<(ConfigKey, Vec<&Report>)> {
    let mut out: Vec<(ConfigKey, Vec<&Report>)> = Vec::new();
    for r in reports {
        let key = (r.world.clone(), r.agents, config_label(r));
        match out.iter_mut().find(|(k, _)| *k == key) {
            Some((_, v)) => v.push(r),
            None => out.push((key, vec![r])),
        }
    }
    out
}

/// Coverage levels the summary times.
pub const LEVELS: [f64; 4] = [0.90, 0.95, 0.97, 0.99];

/// The first point of a run's coverage curve at or above `level`.
pub fn first_at(r: &Report, level: f64) -> Option<&crate::fleet::CurvePoint> {
    r.coverage_curve.iter().find(|c| c.coverage >= level)
}

/// Runs that ended on their own (`complete` or `nothing_reachable`): the medians are taken
/// over these; time-limited runs are listed instead, so a 24 h time-out never passes for a
/// coverage figure.
fn ended<'a>(runs: &[&'a Report]) -> Vec<&'a Report> {
    runs.iter().copied().filter(|r| r.done_reason != "time_limit").collect()
}

/// `a / b` to three decimals, `—` when either is missing or `b` is not positive.
fn ratio(a: Option<f64>, b: Option<f64>) -> String {
    match (a, b) {
        (Some(a), Some(b)) if b > 0.0 => format!("{:.3}", a / b),
        _ => "—".to_string(),
    }
}

/// `complete/runs` of a group.
fn completions(runs: &[&Report]) -> String {
    let done = runs.iter().filter(|r| r.done_reason == "complete").count();
    format!("{done}/{}", runs.len())
}

/// `median,min,max` of `f` over `runs` (three empty fields when none has a value).
fn spread_col(runs: &[&Report], f: &dyn Fn(&Report) -> Option<f64>) -> String {
    let mut v: Vec<f64> = runs.iter().filter_map(|r| f(r)).collect();
    spread(&mut v).map_or(",,".to_string(), |(m, lo, hi)| format!("{m:.4},{lo:.4},{hi:.4}"))
}

/// The CSV summary: header + one row per world × agents × configuration.
///
/// How runs ended comes first, in separate columns (`complete`, `nothing_reachable`,
/// `time_limit`). Every median (with min and max) is over the runs that ended on their own;
/// time-limited runs are listed in the last column (`seed:coverage@time`). Times to 90, 95,
/// 97 and 99 % coverage each come with how many of those runs reached the level; scans and
/// path length at 95 % and at the end; safety figures (false-free, erased obstacles,
/// contacts) are over all runs.
pub fn summary_csv(reports: &[Report]) -> String {
    let mut csv = String::from(
        "world,agents,strategy,runs,complete,nothing_reachable,time_limit,coverage_median,coverage_min,coverage_max,",
    );
    for level in LEVELS {
        let l = (level * 100.0).round();
        let _ = write!(csv, "t{l}_s_median,t{l}_s_min,t{l}_s_max,t{l}_reached,");
    }
    csv.push_str(
        "scans_at_95_median,scans_at_95_min,scans_at_95_max,\
         path_m_at_95_median,path_m_at_95_min,path_m_at_95_max,\
         scans_median,scans_min,scans_max,\
         path_m_median,path_m_min,path_m_max,\
         scan_time_s_median,scan_time_s_min,scan_time_s_max,\
         planning_p95_ms_median,planning_p95_ms_min,planning_p95_ms_max,\
         overlap_median,overlap_min,overlap_max,\
         false_free_m2_max,obstacles_erased_max,lost_wall_m_max,collisions_wall,collisions_robot,\
         time_limited\n",
    );
    for ((world, agents, strategy), runs) in groups(reports) {
        let count = |reason: &str| runs.iter().filter(|r| r.done_reason == reason).count();
        let counted = ended(&runs);
        let _ = write!(
            csv,
            "{world},{agents},{strategy},{},{},{},{},{},",
            runs.len(),
            count("complete"),
            count("nothing_reachable"),
            count("time_limit"),
            spread_col(&counted, &|r| Some(r.coverage)),
        );
        for level in LEVELS {
            let reached = counted.iter().filter(|r| first_at(r, level).is_some()).count();
            let _ = write!(
                csv,
                "{},{reached},",
                spread_col(&counted, &|r| first_at(r, level).map(|c| c.t_s))
            );
        }
        let limited: Vec<String> = runs
            .iter()
            .filter(|r| r.done_reason == "time_limit")
            .map(|r| format!("{}:{:.4}@{:.0}s", r.seed, r.coverage, r.sim_time_s))
            .collect();
        let _ = writeln!(
            csv,
            "{},{},{},{},{},{},{},{:.4},{},{:.2},{},{},{}",
            spread_col(&counted, &|r| first_at(r, 0.95).map(|c| c.scans as f64)),
            spread_col(&counted, &|r| first_at(r, 0.95).map(|c| c.path_m)),
            spread_col(&counted, &|r| Some(r.scans as f64)),
            spread_col(&counted, &|r| Some(r.path_length_m)),
            spread_col(&counted, &|r| r.scan_time_s),
            spread_col(&counted, &|r| Some(r.planning_ms.p95)),
            spread_col(&counted, &|r| Some(r.overlap_ratio)),
            runs.iter().map(|r| r.false_free_m2).fold(0.0, f64::max),
            runs.iter().map(|r| r.obstacles_erased).max().unwrap_or(0),
            runs.iter().map(|r| r.lost_wall_m).fold(0.0, f64::max),
            runs.iter().map(|r| r.collisions.wall).sum::<usize>(),
            runs.iter().map(|r| r.collisions.robot).sum::<usize>(),
            limited.join(";"),
        );
    }
    csv
}

/// NBV against the frontier baseline, per world × agents where both ran (stop scans):
/// the ratios of the medians (NBV / frontier; below 1 NBV needs less) of t95 and of scans
/// and path to 95 %, with both sides' completions and median coverage, so that a faster
/// strategy that maps less shows. Medians over the runs that ended on their own. Empty when
/// the bench ran one strategy.
pub fn strategy_ratios(reports: &[Report]) -> String {
    let median = |runs: &[&Report], f: &dyn Fn(&Report) -> Option<f64>| {
        let mut v: Vec<f64> = ended(runs).iter().filter_map(|r| f(r)).collect();
        spread(&mut v).map(|s| s.0)
    };
    let mut out = String::new();
    let groups = groups(reports);
    for ((world, agents, label), nbv) in &groups {
        if label != Strategy::Nbv.name() {
            continue;
        }
        let Some((_, fr)) = groups
            .iter()
            .find(|((w, a, l), _)| w == world && a == agents && l == Strategy::Frontier.name())
        else {
            continue;
        };
        if out.is_empty() {
            out.push_str(
                "strategies (nbv / frontier): world,agents,t95_ratio,scans_at_95_ratio,\
                 path_at_95_ratio,complete_nbv,complete_frontier,coverage_nbv,coverage_frontier,\
                 t95_reached_nbv,t95_reached_frontier\n",
            );
        }
        let t95 = |r: &Report| first_at(r, 0.95).map(|c| c.t_s);
        let s95 = |r: &Report| first_at(r, 0.95).map(|c| c.scans as f64);
        let p95 = |r: &Report| first_at(r, 0.95).map(|c| c.path_m);
        let reached = |runs: &[&Report]| {
            format!(
                "{}/{}",
                ended(runs).iter().filter(|r| first_at(r, 0.95).is_some()).count(),
                runs.len()
            )
        };
        let _ = writeln!(
            out,
            "{world},{agents},{},{},{},{},{},{:.4},{:.4},{},{}",
            ratio(median(nbv, &t95), median(fr, &t95)),
            ratio(median(nbv, &s95), median(fr, &s95)),
            ratio(median(nbv, &p95), median(fr, &p95)),
            completions(nbv),
            completions(fr),
            median(nbv, &|r| Some(r.coverage)).unwrap_or(0.0),
            median(fr, &|r| Some(r.coverage)).unwrap_or(0.0),
            reached(nbv),
            reached(fr),
        );
    }
    out
}

/// Continuous against stop-and-sample scans, per world × agents × strategy that ran both:
/// the ratios of the medians of scan time and of t99 (below 1: continuous is faster), and
/// both configurations' completions, median coverage and worst false-free area, so a
/// faster scan that maps worse shows. Empty when the bench ran one scan mode.
pub fn scan_mode_ratios(reports: &[Report]) -> String {
    let median = |runs: &[&Report], f: &dyn Fn(&Report) -> Option<f64>| {
        let mut v: Vec<f64> = runs.iter().filter_map(|r| f(r)).collect();
        spread(&mut v).map(|s| s.0)
    };
    let mut out = String::new();
    let groups = groups(reports);
    for ((world, agents, label), stop) in &groups {
        if label.contains('+') {
            continue;
        }
        let want = format!("{label}+{}", ScanKind::Continuous.name());
        let Some((_, cont)) =
            groups.iter().find(|((w, a, l), _)| w == world && a == agents && *l == want)
        else {
            continue;
        };
        if out.is_empty() {
            out.push_str(
                "scan modes (continuous / stop): world,agents,strategy,scan_time_ratio,t99_ratio,\
                 complete_stop,complete_continuous,coverage_stop,coverage_continuous,\
                 false_free_m2_max_stop,false_free_m2_max_continuous\n",
            );
        }
        let ff = |runs: &[&Report]| runs.iter().map(|r| r.false_free_m2).fold(0.0, f64::max);
        let cov = |runs: &[&Report]| median(runs, &|r| Some(r.coverage)).unwrap_or(0.0);
        let _ = writeln!(
            out,
            "{world},{agents},{label},{},{},{},{},{:.4},{:.4},{:.4},{:.4}",
            ratio(median(cont, &|r| r.scan_time_s), median(stop, &|r| r.scan_time_s)),
            ratio(median(cont, &|r| r.t99_s), median(stop, &|r| r.t99_s)),
            completions(stop),
            completions(cont),
            cov(stop),
            cov(cont),
            ff(stop),
            ff(cont),
        );
    }
    out
}

/// Coverage of a run at time `t` (step function of its curve).
fn coverage_at(r: &Report, t: f64) -> f64 {
    r.coverage_curve.iter().take_while(|c| c.t_s <= t).last().map_or(0.0, |c| c.coverage)
}

/// Writes `results.json`, `summary.csv` and the plots into `dir`. Plot failures (no font)
/// are returned as warnings: the data files are what matters.
pub fn write_outputs(results: &BenchResults, dir: &Path) -> anyhow::Result<Vec<String>> {
    use anyhow::Context as _;
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let write = |name: &str, text: &str| -> anyhow::Result<PathBuf> {
        let p = dir.join(name);
        std::fs::write(&p, text).with_context(|| format!("writing {}", p.display()))?;
        Ok(p)
    };
    write("results.json", &serde_json::to_string(results).context("serialising results")?)?;
    write("summary.csv", &summary_csv(&results.reports))?;
    let strategies = strategy_ratios(&results.reports);
    if !strategies.is_empty() {
        write("strategies.csv", strategies.split_once(": ").map_or(&strategies[..], |s| s.1))?;
    }
    let modes = scan_mode_ratios(&results.reports);
    if !modes.is_empty() {
        write("scan_modes.csv", modes.split_once(": ").map_or(&modes[..], |s| s.1))?;
    }
    let mut warnings = Vec::new();
    if let Err(e) = plots(&results.reports, dir) {
        warnings.push(format!("plots not written: {e}"));
    }
    Ok(warnings)
}

/// Where plot text comes from (Debian `fonts-dejavu-core`), overridable by `FLEET_FONT`.
const FONT_PATHS: [&str; 2] =
    ["/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf", "/usr/share/fonts/TTF/DejaVuSans.ttf"];

fn load_font() -> anyhow::Result<()> {
    static LOADED: std::sync::OnceLock<Result<(), String>> = std::sync::OnceLock::new();
    LOADED
        .get_or_init(|| {
            let candidates: Vec<String> = std::env::var("FLEET_FONT")
                .ok()
                .into_iter()
                .chain(FONT_PATHS.iter().map(|s| (*s).to_string()))
                .collect();
            let bytes = candidates.iter().find_map(|p| std::fs::read(p).ok()).ok_or_else(|| {
                format!(
                    "no TTF font found (tried {}; install fonts-dejavu-core or set FLEET_FONT)",
                    candidates.join(", ")
                )
            })?;
            // The plotting library keeps fonts for the whole process.
            let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
            plotters::style::register_font("sans-serif", plotters::style::FontStyle::Normal, bytes)
                .map_err(|_| "font file is not a valid TrueType font".to_string())
        })
        .clone()
        .map_err(|e| anyhow::anyhow!(e))
}

type DynError = Box<dyn std::error::Error>;

fn plots(reports: &[Report], dir: &Path) -> anyhow::Result<()> {
    load_font()?;
    let mut worlds: Vec<&str> = Vec::new();
    for r in reports {
        if !worlds.contains(&r.world.as_str()) {
            worlds.push(&r.world);
        }
    }
    for world in &worlds {
        let path = dir.join(format!("coverage_{world}.png"));
        coverage_plot(reports, world, &path)
            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    }
    let path = dir.join("speedup.png");
    speedup_plot(reports, &worlds, &path).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
}

const COLOURS: [plotters::style::RGBColor; 8] = [
    plotters::style::RGBColor(31, 119, 180),
    plotters::style::RGBColor(255, 127, 14),
    plotters::style::RGBColor(44, 160, 44),
    plotters::style::RGBColor(214, 39, 40),
    plotters::style::RGBColor(148, 103, 189),
    plotters::style::RGBColor(140, 86, 75),
    plotters::style::RGBColor(227, 119, 194),
    plotters::style::RGBColor(127, 127, 127),
];

fn coverage_plot(reports: &[Report], world: &str, path: &Path) -> Result<(), DynError> {
    use plotters::prelude::*;
    let configs: Vec<_> = groups(reports).into_iter().filter(|(k, _)| k.0 == world).collect();
    let t_max =
        configs.iter().flat_map(|(_, runs)| runs.iter().map(|r| r.sim_time_s)).fold(1.0, f64::max);
    let root = BitMapBackend::new(path, (1000, 640)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(format!("{world}: median coverage vs simulated time"), ("sans-serif", 24))
        .margin(14)
        .x_label_area_size(44)
        .y_label_area_size(56)
        .build_cartesian_2d(0.0..t_max / 60.0, 0.0..100.0)?;
    chart
        .configure_mesh()
        .x_desc("simulated time, min")
        .y_desc("coverage, %")
        .label_style(("sans-serif", 15))
        .draw()?;
    for (i, ((_, agents, strategy), runs)) in configs.iter().enumerate() {
        let colour = COLOURS[i % COLOURS.len()];
        let style = if strategy.starts_with("nbv") {
            ShapeStyle::from(&colour).stroke_width(3)
        } else {
            ShapeStyle::from(&colour).stroke_width(1)
        };
        let points: Vec<(f64, f64)> = (0..=400)
            .map(|k| {
                let t = t_max * f64::from(k) / 400.0;
                let mut v: Vec<f64> = runs.iter().map(|r| coverage_at(r, t)).collect();
                (t / 60.0, spread(&mut v).map_or(0.0, |s| s.0) * 100.0)
            })
            .collect();
        chart
            .draw_series(LineSeries::new(points, style))?
            .label(format!("{strategy}, {agents} agent{}", if *agents == 1 { "" } else { "s" }))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 15))
        .draw()?;
    root.present()?;
    Ok(())
}

/// The coverage level a world × configuration's speed-up is timed at: the highest that
/// every run of it (all robot counts, time-limited runs left out) reached, so each median
/// is over all of its runs and no group drops out for missing a fixed 99 %.
fn common_level(reports: &[Report], world: &str, strategy: &str) -> Option<f64> {
    reports
        .iter()
        .filter(|r| {
            r.world == world && config_label(r) == strategy && r.done_reason != "time_limit"
        })
        .map(|r| r.coverage_curve.iter().map(|c| c.coverage).fold(0.0, f64::max))
        .min_by(f64::total_cmp)
}

fn speedup_plot(reports: &[Report], worlds: &[&str], path: &Path) -> Result<(), DynError> {
    use plotters::prelude::*;
    let median_t = |world: &str, agents: usize, strategy: &str, level: f64| {
        let mut v: Vec<f64> = reports
            .iter()
            .filter(|r| r.world == world && r.agents == agents && config_label(r) == strategy)
            .filter(|r| r.done_reason != "time_limit")
            .filter_map(|r| first_at(r, level).map(|c| c.t_s))
            .collect();
        spread(&mut v).map(|s| s.0)
    };
    let mut agents: Vec<usize> = reports.iter().map(|r| r.agents).collect();
    agents.sort_unstable();
    agents.dedup();
    let mut strategies: Vec<String> = reports.iter().map(config_label).collect();
    strategies.sort_unstable();
    strategies.dedup();
    let mut lines: Vec<Line> = Vec::new();
    for (wi, world) in worlds.iter().enumerate() {
        for strategy in &strategies {
            let Some(level) = common_level(reports, world, strategy) else { continue };
            let Some(base) = median_t(world, 1, strategy, level) else { continue };
            let pts: Vec<(f64, f64)> = agents
                .iter()
                .filter_map(|&n| median_t(world, n, strategy, level).map(|t| (n as f64, base / t)))
                .collect();
            let label = format!("{world} {strategy} (t at {:.1} %)", level * 100.0);
            lines.push((label, wi, strategy.starts_with("nbv"), pts));
        }
    }
    let n_max = agents.last().copied().unwrap_or(1).max(2) as f64;
    let y_max = lines.iter().flat_map(|l| l.3.iter().map(|p| p.1)).fold(n_max, f64::max);
    let root = BitMapBackend::new(path, (1000, 640)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "speed-up t(1 agent) / t(N agents), medians, at the coverage every run reached",
            ("sans-serif", 22),
        )
        .margin(14)
        .x_label_area_size(44)
        .y_label_area_size(56)
        .build_cartesian_2d(0.8..n_max + 0.2, 0.0..y_max * 1.05)?;
    chart
        .configure_mesh()
        .x_desc("agents")
        .y_desc("speed-up")
        .label_style(("sans-serif", 15))
        .draw()?;
    chart
        .draw_series(LineSeries::new(vec![(1.0, 1.0), (n_max, n_max)], BLACK.mix(0.3)))?
        .label("linear")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.mix(0.3)));
    for (label, wi, nbv, pts) in lines {
        let colour = COLOURS[wi % COLOURS.len()];
        let style = if nbv {
            ShapeStyle::from(&colour).stroke_width(3)
        } else {
            ShapeStyle::from(&colour).stroke_width(1)
        };
        chart
            .draw_series(LineSeries::new(pts.clone(), style))?
            .label(label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
        chart.draw_series(pts.iter().map(|&p| Circle::new(p, 3, style.filled())))?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 13))
        .draw()?;
    root.present()?;
    Ok(())
}
