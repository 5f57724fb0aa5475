//! `camera-tracker`: ArUco markers seen by a ceiling camera → each robot's planar pose,
//! published by marker id over Zenoh; plus calibration, marker printing, custom
//! dictionaries, synthetic test frames and a benchmark. See `camera-tracker --help`.

mod cli {
    pub mod args;
    pub mod source;
    pub mod tools;
    pub mod track;
}

use clap::{Parser, Subcommand};

#[derive(Debug, Parser)]
#[command(
    name = "camera-tracker",
    version,
    about = "fleet's camera tracker: ArUco markers on the robots, seen by a ceiling camera, \
             published as planar poses by marker id",
    after_help = "Try it without a camera:\n  camera-tracker synth --out /tmp/frames\n  \
                  camera-tracker track --images /tmp/frames --calibration /tmp/frames/calibration.yaml \
                  --no-publish --out /tmp/poses.jsonl"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Detect markers in frames and publish each robot's pose.
    Track(Box<cli::track::TrackArgs>),
    /// Chessboard calibration: writes the camera's intrinsics (OpenCV FileStorage YAML).
    Calibrate(cli::tools::CalibrateArgs),
    /// Write printable marker images.
    Markers(cli::tools::MarkersArgs),
    /// Generate a custom dictionary with a large inter-marker distance.
    Dictionary(cli::tools::DictionaryArgs),
    /// Render synthetic frames of robots driving circles, with calibration and truth.
    Synth(cli::tools::SynthArgs),
    /// Frames per second of detection + tracking on synthetic frames.
    Bench(cli::tools::BenchArgs),
}

fn main() -> std::process::ExitCode {
    bus::init_logging();
    bus::exit_quietly_on_broken_pipe();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Track(args) => {
            match tokio::runtime::Builder::new_multi_thread().worker_threads(1).enable_all().build()
            {
                Ok(rt) => rt.block_on(cli::track::run(*args)),
                Err(e) => Err(anyhow::anyhow!("starting the async runtime: {e}")),
            }
        }
        Command::Calibrate(a) => cli::tools::calibrate(&a),
        Command::Markers(a) => cli::tools::markers(&a),
        Command::Dictionary(a) => cli::tools::custom_dictionary(&a),
        Command::Synth(a) => cli::tools::synth(&a),
        Command::Bench(a) => cli::tools::bench(&a),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("{}", bus::error_line(e.as_ref()));
            std::process::ExitCode::FAILURE
        }
    }
}
