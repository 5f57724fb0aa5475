//! Where frames come from: a live camera (opened again with back-off when it fails), a
//! video file, or a folder of images in name order (unreadable files skipped).

use anyhow::{Context, Result, bail};
use camera_tracker::config::CameraConfig;
use opencv::core::Mat;
use opencv::prelude::*;
use opencv::{imgcodecs, videoio};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

/// File name endings read from an `--images` folder.
const IMAGE_EXTENSIONS: [&str; 10] =
    ["png", "jpg", "jpeg", "bmp", "tif", "tiff", "pgm", "ppm", "pbm", "webp"];

/// One frame.
#[derive(Debug)]
pub struct Frame {
    /// Frame number: an image's position in its folder (from 0), else frames delivered.
    pub index: u64,
    /// The image.
    pub image: Mat,
    /// Capture time, seconds since the Unix epoch (camera host clock).
    pub stamp_s: f64,
    /// File name, or `camera N` / the video's name.
    pub name: String,
}

/// What the source gave.
#[derive(Debug)]
pub enum Next {
    /// A frame.
    Frame(Frame),
    /// An input that is not a frame (a corrupt file), with why.
    Skipped(String),
    /// No more frames (end of folder or video, or asked to stop).
    End,
}

#[derive(Debug)]
enum Kind {
    Camera { device: i32, cap: Option<videoio::VideoCapture>, failures: u32, delay_s: f64 },
    Video { cap: videoio::VideoCapture, name: String },
    Images { files: Vec<PathBuf>, next: usize, fps: f64 },
}

/// A source of frames.
#[derive(Debug)]
pub struct FrameSource {
    kind: Kind,
    index: u64,
    start_s: f64,
    cfg: CameraConfig,
    stop: Arc<AtomicBool>,
}

fn now_s() -> f64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64())
}

/// Whether `path`'s name ends like an image `--images` would read.
pub fn is_image_file(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| IMAGE_EXTENSIONS.contains(&e.to_ascii_lowercase().as_str()))
}

/// The image files of `dir` in name order.
pub fn image_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let entries = std::fs::read_dir(dir).with_context(|| format!("--images {}", dir.display()))?;
    let mut files: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && is_image_file(p))
        .collect();
    files.sort();
    if files.is_empty() {
        bail!(
            "--images {}: no image files ({}) in the folder",
            dir.display(),
            IMAGE_EXTENSIONS.join(", ")
        );
    }
    Ok(files)
}

/// Reads one image file as grey; `Err` with why when it is not a readable image.
pub fn read_grey(path: &Path) -> std::result::Result<Mat, String> {
    match imgcodecs::imread(path, imgcodecs::IMREAD_GRAYSCALE) {
        Ok(m) if !m.empty() => Ok(m),
        Ok(_) => Err(format!("{}: not a readable image", path.display())),
        Err(e) => Err(format!("{}: {}", path.display(), e.message)),
    }
}

impl FrameSource {
    /// A live camera by device number.
    pub fn camera(device: i32, cfg: CameraConfig, stop: Arc<AtomicBool>) -> Self {
        let delay_s = cfg.retry_initial_s;
        Self {
            kind: Kind::Camera { device, cap: None, failures: 0, delay_s },
            index: 0,
            start_s: now_s(),
            cfg,
            stop,
        }
    }

    /// A video file.
    pub fn video(path: &Path, cfg: CameraConfig, stop: Arc<AtomicBool>) -> Result<Self> {
        if !path.is_file() {
            bail!("--video {}: no such file", path.display());
        }
        let cap = videoio::VideoCapture::from_file(path, videoio::CAP_ANY)
            .with_context(|| format!("--video {}", path.display()))?;
        if !cap.is_opened().unwrap_or(false) {
            bail!(
                "--video {}: OpenCV cannot decode it (not a video, or no codec for it)",
                path.display()
            );
        }
        let name = path.display().to_string();
        Ok(Self { kind: Kind::Video { cap, name }, index: 0, start_s: now_s(), cfg, stop })
    }

    /// A folder of images in name order.
    pub fn images(dir: &Path, cfg: CameraConfig, stop: Arc<AtomicBool>) -> Result<Self> {
        let files = image_files(dir)?;
        let fps = cfg.images_fps;
        Ok(Self {
            kind: Kind::Images { files, next: 0, fps },
            index: 0,
            start_s: now_s(),
            cfg,
            stop,
        })
    }

    /// Frames delivered so far.
    pub fn frames_read(&self) -> u64 {
        self.index
    }

    /// Images in the folder (`None` for cameras and videos).
    pub fn len_hint(&self) -> Option<usize> {
        match &self.kind {
            Kind::Images { files, .. } => Some(files.len()),
            _ => None,
        }
    }

    /// A delivered frame; `index` is its number in the source (an image's position in the
    /// folder, so the numbers match the files whatever was skipped).
    fn frame(&mut self, index: u64, image: Mat, stamp_s: f64, name: String) -> Next {
        self.index += 1;
        Next::Frame(Frame { index, image, stamp_s, name })
    }

    /// Sleeps `s` seconds unless asked to stop; `false` when asked to stop.
    fn pause(&self, s: f64) -> bool {
        let until = std::time::Instant::now() + Duration::from_secs_f64(s);
        while std::time::Instant::now() < until {
            if self.stop.load(Ordering::Relaxed) {
                return false;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        !self.stop.load(Ordering::Relaxed)
    }

    /// The next frame (blocking; a live camera waits and retries until it delivers).
    pub fn next(&mut self) -> Result<Next> {
        if self.stop.load(Ordering::Relaxed) {
            return Ok(Next::End);
        }
        match &mut self.kind {
            Kind::Images { files, next, fps } => {
                let Some(path) = files.get(*next).cloned() else { return Ok(Next::End) };
                let file_index = u64::try_from(*next).unwrap_or(u64::MAX);
                *next += 1;
                #[expect(clippy::cast_precision_loss, reason = "frame counts")]
                let stamp_s = self.start_s + file_index as f64 / *fps;
                match read_grey(&path) {
                    Ok(image) => {
                        let name = path
                            .file_name()
                            .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
                        Ok(self.frame(file_index, image, stamp_s, name))
                    }
                    Err(why) => Ok(Next::Skipped(why)),
                }
            }
            Kind::Video { cap, name } => {
                let mut image = Mat::default();
                if !cap.read(&mut image).unwrap_or(false) || image.empty() {
                    return Ok(Next::End);
                }
                let pos_ms = cap.get(videoio::CAP_PROP_POS_MSEC).unwrap_or(0.0);
                let name = name.clone();
                let stamp_s = self.start_s + pos_ms / 1000.0;
                Ok(self.frame(self.index, image, stamp_s, name))
            }
            Kind::Camera { .. } => self.next_from_camera(),
        }
    }

    fn next_from_camera(&mut self) -> Result<Next> {
        loop {
            let (retry_initial_s, retry_max_s, attempts) =
                (self.cfg.retry_initial_s, self.cfg.retry_max_s, self.cfg.retry_attempts);
            let Kind::Camera { device, cap, failures, delay_s } = &mut self.kind else {
                return Ok(Next::End);
            };
            let device = *device;
            if cap.is_none() {
                *cap = videoio::VideoCapture::new(device, videoio::CAP_ANY)
                    .ok()
                    .filter(|c| c.is_opened().unwrap_or(false));
            }
            let why = match cap.as_mut() {
                None => "camera not available",
                Some(c) => {
                    let mut image = Mat::default();
                    if c.read(&mut image).unwrap_or(false) && !image.empty() {
                        // Only a delivered frame ends a run of failures: a device that opens
                        // but never delivers (a UVC metadata node) is retried with back-off.
                        if *failures > 0 {
                            tracing::info!(camera = device, "the camera delivers frames again");
                        }
                        *failures = 0;
                        *delay_s = retry_initial_s;
                        return Ok(self.frame(
                            self.index,
                            image,
                            now_s(),
                            format!("camera {device}"),
                        ));
                    }
                    *cap = None;
                    "the camera opened but delivered no frame"
                }
            };
            *failures += 1;
            if attempts > 0 && *failures >= attempts {
                bail!("--camera {device}: cannot be opened ({failures} attempts in a row): {why}");
            }
            let wait = *delay_s;
            *delay_s = (*delay_s * 2.0).min(retry_max_s);
            tracing::warn!(camera = device, attempt = *failures, "{why}; retrying in {wait:.1} s");
            if !self.pause(wait) {
                return Ok(Next::End);
            }
        }
    }
}
