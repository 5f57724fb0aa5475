//! `sim-fleet bench`: the exploration grid (worlds × agents × strategies × scan modes ×
//! seeds) on every core, with the files every later claim is quoted from.
//!
//! * `results.json` — `{ meta, reports: [Report…] }`, all runs in grid order;
//! * `summary.csv` — one row per world × agents × configuration (the strategy, with
//!   `+continuous` for continuous scans): runs, completions, and median with min/max of
//!   coverage, t99, scans, scan time, path length, planning p95, plus worst false-free
//!   area and total collisions;
//! * `coverage_<world>.png` — median coverage vs simulated time per agents × strategy;
//! * `speedup.png` — t99(1 agent) / t99(N agents) per world and strategy.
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

/// The CSV summary (header + one row per world × agents × strategy).
pub fn summary_csv(reports: &[Report]) -> String {
    let mut csv = String::from(
        "world,agents,strategy,runs,complete,\
         coverage_median,coverage_min,coverage_max,\
         t99_s_median,t99_s_min,t99_s_max,t99_reached,\
         scans_median,scans_min,scans_max,\
         scan_time_s_median,scan_time_s_min,scan_time_s_max,\
         path_m_median,path_m_min,path_m_max,\
         planning_p95_ms_median,planning_p95_ms_min,planning_p95_ms_max,\
         overlap_median,overlap_min,overlap_max,\
         false_free_m2_max,obstacles_erased_max,collisions_wall,collisions_robot\n",
    );
    for ((world, agents, strategy), runs) in groups(reports) {
        let col = |f: &dyn Fn(&Report) -> Option<f64>| {
            let mut v: Vec<f64> = runs.iter().filter_map(|r| f(r)).collect();
            spread(&mut v).map_or(",,".to_string(), |(m, lo, hi)| format!("{m:.4},{lo:.4},{hi:.4}"))
        };
        let complete = runs.iter().filter(|r| r.done_reason == "complete").count();
        let reached = runs.iter().filter(|r| r.t99_s.is_some()).count();
        let ff = runs.iter().map(|r| r.false_free_m2).fold(0.0, f64::max);
        let erased = runs.iter().map(|r| r.obstacles_erased).max().unwrap_or(0);
        let wall: usize = runs.iter().map(|r| r.collisions.wall).sum();
        let robot: usize = runs.iter().map(|r| r.collisions.robot).sum();
        let _ = writeln!(
            csv,
            "{world},{agents},{strategy},{},{complete},{},{},{reached},{},{},{},{},{},{ff:.4},{erased},{wall},{robot}",
            runs.len(),
            col(&|r| Some(r.coverage)),
            col(&|r| r.t99_s),
            col(&|r| Some(r.scans as f64)),
            col(&|r| r.scan_time_s),
            col(&|r| Some(r.path_length_m)),
            col(&|r| Some(r.planning_ms.p95)),
            col(&|r| Some(r.overlap_ratio)),
        );
    }
    csv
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
    let ratio = |a: Option<f64>, b: Option<f64>| match (a, b) {
        (Some(a), Some(b)) if b > 0.0 => format!("{:.3}", a / b),
        _ => "—".to_string(),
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
        let complete = |runs: &[&Report]| {
            let done = runs.iter().filter(|r| r.done_reason == "complete").count();
            format!("{done}/{}", runs.len())
        };
        let ff = |runs: &[&Report]| runs.iter().map(|r| r.false_free_m2).fold(0.0, f64::max);
        let cov = |runs: &[&Report]| median(runs, &|r| Some(r.coverage)).unwrap_or(0.0);
        let _ = writeln!(
            out,
            "{world},{agents},{label},{},{},{},{},{:.4},{:.4},{:.4},{:.4}",
            ratio(median(cont, &|r| r.scan_time_s), median(stop, &|r| r.scan_time_s)),
            ratio(median(cont, &|r| r.t99_s), median(stop, &|r| r.t99_s)),
            complete(stop),
            complete(cont),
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

fn speedup_plot(reports: &[Report], worlds: &[&str], path: &Path) -> Result<(), DynError> {
    use plotters::prelude::*;
    let median_t99 = |world: &str, agents: usize, strategy: &str| {
        let mut v: Vec<f64> = reports
            .iter()
            .filter(|r| r.world == world && r.agents == agents && config_label(r) == strategy)
            .filter_map(|r| r.t99_s)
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
            let Some(base) = median_t99(world, 1, strategy) else { continue };
            let pts: Vec<(f64, f64)> = agents
                .iter()
                .filter_map(|&n| median_t99(world, n, strategy).map(|t| (n as f64, base / t)))
                .collect();
            lines.push((format!("{world} {strategy}"), wi, strategy.starts_with("nbv"), pts));
        }
    }
    let n_max = agents.last().copied().unwrap_or(1).max(2) as f64;
    let y_max = lines.iter().flat_map(|l| l.3.iter().map(|p| p.1)).fold(n_max, f64::max);
    let root = BitMapBackend::new(path, (1000, 640)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption("speed-up t99(1 agent) / t99(N agents), medians", ("sans-serif", 24))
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
