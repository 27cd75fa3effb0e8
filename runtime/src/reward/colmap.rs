//! `colmap`, the study's proxy reward: at episode end, how many of the episode's images
//! COLMAP registers (Debian package `colmap`): `feature_extractor` (CPU SIFT, one pinhole
//! camera with our intrinsics), `sequential_matcher`, `mapper`, in a temporary workspace,
//! every step under a timeout. Normalised: registered / captured.

use super::episode::{EpisodeCapture, EpisodeReward, EpisodeScore};
use super::RewardError;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

pub struct ColmapReward {
    /// The `colmap` executable (default: found on `PATH`).
    pub binary: PathBuf,
    /// Limit for each COLMAP step.
    pub timeout: Duration,
    /// Keeps each run's workspace under this folder (`run-N/`) instead of a temporary
    /// directory, for inspection.
    pub keep_workspace: Option<PathBuf>,
    /// Threads for each COLMAP step. 1 (the default) makes the registration count
    /// reproducible: COLMAP's multi-threaded RANSAC and bundle adjustment are not.
    pub threads: u32,
    /// Runs so far (numbers the kept workspaces).
    pub runs: u32,
}

impl Default for ColmapReward {
    fn default() -> Self {
        ColmapReward {
            binary: PathBuf::from("colmap"),
            timeout: Duration::from_secs(300),
            keep_workspace: None,
            threads: 1,
            runs: 0,
        }
    }
}

/// The mapper exits with an error when no image pair can start a model: that is a valid
/// outcome (nothing registers), not a failure of the reward.
fn no_model(log: &Path) -> bool {
    std::fs::read_to_string(log)
        .map(|t| t.contains("No good initial image pair found"))
        .unwrap_or(false)
}

fn colmap_error(msg: impl Into<String>) -> RewardError {
    RewardError::Colmap(msg.into())
}

impl ColmapReward {
    fn run(&self, step: &str, args: &[&str], log: &Path) -> Result<(), RewardError> {
        let log_file = std::fs::File::create(log)
            .map_err(|e| colmap_error(format!("creating {}: {e}", log.display())))?;
        let mut child = Command::new(&self.binary)
            .arg(step)
            .args(args)
            .env("QT_QPA_PLATFORM", "offscreen")
            .stdout(Stdio::from(log_file.try_clone().map_err(|e| colmap_error(e.to_string()))?))
            .stderr(Stdio::from(log_file))
            .spawn()
            .map_err(|e| {
                if e.kind() == std::io::ErrorKind::NotFound {
                    colmap_error(format!(
                        "`{}` not found: install the Debian package `colmap` (scripts/install-deps does: apt-get install colmap)",
                        self.binary.display()
                    ))
                } else {
                    colmap_error(format!("starting `{} {step}`: {e}", self.binary.display()))
                }
            })?;
        let deadline = Instant::now() + self.timeout;
        loop {
            match child.try_wait() {
                Ok(Some(status)) if status.success() => return Ok(()),
                Ok(Some(_)) if step == "mapper" && no_model(log) => return Ok(()),
                Ok(Some(status)) => {
                    let tail = std::fs::read_to_string(log).unwrap_or_default();
                    let tail: String = tail.lines().rev().take(5).collect::<Vec<_>>().join(" | ");
                    return Err(colmap_error(format!(
                        "`colmap {step}` failed ({status}): {tail}"
                    )));
                }
                Ok(None) if Instant::now() > deadline => {
                    let _ = child.kill();
                    let _ = child.wait();
                    return Err(colmap_error(format!(
                        "`colmap {step}` took longer than {:?}; raise the timeout or capture fewer images",
                        self.timeout
                    )));
                }
                Ok(None) => std::thread::sleep(Duration::from_millis(20)),
                Err(e) => return Err(colmap_error(format!("waiting for colmap: {e}"))),
            }
        }
    }

    /// Images registered in the largest model under `sparse/`.
    fn registered(&self, sparse: &Path, work: &Path) -> Result<usize, RewardError> {
        let Ok(entries) = std::fs::read_dir(sparse) else {
            return Ok(0);
        };
        let mut best = 0;
        for (i, entry) in entries.flatten().enumerate() {
            let model = entry.path();
            if !model.join("images.bin").exists() {
                continue;
            }
            let txt = work.join(format!("model_txt_{i}"));
            std::fs::create_dir_all(&txt).map_err(|e| colmap_error(e.to_string()))?;
            self.run(
                "model_converter",
                &[
                    "--input_path",
                    &model.to_string_lossy(),
                    "--output_path",
                    &txt.to_string_lossy(),
                    "--output_type",
                    "TXT",
                ],
                &work.join("model_converter.log"),
            )?;
            let images = std::fs::read_to_string(txt.join("images.txt"))
                .map_err(|e| colmap_error(format!("reading images.txt: {e}")))?;
            // two lines per image (pose, then 2D points), after the comment header
            let lines = images.lines().filter(|l| !l.starts_with('#')).count();
            best = best.max(lines.div_ceil(2));
        }
        Ok(best)
    }

    /// Runs the pipeline in `work` and returns the images registered.
    pub fn register(&self, episode: &EpisodeCapture, work: &Path) -> Result<usize, RewardError> {
        let images = work.join("images");
        std::fs::create_dir_all(&images).map_err(|e| colmap_error(e.to_string()))?;
        for (i, f) in episode.frames.iter().enumerate() {
            let mut png = Vec::new();
            image::ImageEncoder::write_image(
                image::codecs::png::PngEncoder::new(&mut png),
                &f.rgb,
                episode.width,
                episode.height,
                image::ExtendedColorType::Rgb8,
            )
            .map_err(|e| colmap_error(format!("encoding image {i}: {e}")))?;
            std::fs::write(images.join(format!("{i:05}.png")), png)
                .map_err(|e| colmap_error(e.to_string()))?;
        }
        let db = work.join("database.db");
        let (db, images_s) = (db.to_string_lossy(), images.to_string_lossy());
        let k = episode.intrinsics;
        // COLMAP's pixel centres are at +0.5, ours (OpenCV) at integers
        let params = format!("{},{},{},{}", k.fx, k.fy, k.cx + 0.5, k.cy + 0.5);
        let threads = self.threads.max(1).to_string();
        self.run(
            "feature_extractor",
            &[
                "--database_path",
                &db,
                "--image_path",
                &images_s,
                "--ImageReader.single_camera",
                "1",
                "--ImageReader.camera_model",
                "PINHOLE",
                "--ImageReader.camera_params",
                &params,
                "--SiftExtraction.use_gpu",
                "0",
                "--SiftExtraction.num_threads",
                &threads,
            ],
            &work.join("feature_extractor.log"),
        )?;
        self.run(
            "sequential_matcher",
            &[
                "--database_path",
                &db,
                "--SiftMatching.use_gpu",
                "0",
                "--SiftMatching.num_threads",
                &threads,
            ],
            &work.join("sequential_matcher.log"),
        )?;
        let sparse = work.join("sparse");
        std::fs::create_dir_all(&sparse).map_err(|e| colmap_error(e.to_string()))?;
        self.run(
            "mapper",
            &[
                "--database_path",
                &db,
                "--image_path",
                &images_s,
                "--output_path",
                &sparse.to_string_lossy(),
                "--Mapper.ba_refine_principal_point",
                "0",
                "--Mapper.num_threads",
                &threads,
            ],
            &work.join("mapper.log"),
        )?;
        self.registered(&sparse, work)
    }
}

impl EpisodeReward for ColmapReward {
    fn name(&self) -> &'static str {
        "colmap"
    }

    fn evaluate(&mut self, episode: &EpisodeCapture) -> Result<EpisodeScore, RewardError> {
        if episode.frames.is_empty() {
            return Ok(EpisodeScore {
                raw: 0.0,
                normalised: 0.0,
            });
        }
        self.runs += 1;
        let registered = match &self.keep_workspace {
            Some(dir) => self.register(episode, &dir.join(format!("run-{}", self.runs)))?,
            None => {
                let tmp = tempfile::tempdir().map_err(|e| colmap_error(e.to_string()))?;
                self.register(episode, tmp.path())?
            }
        };
        Ok(EpisodeScore {
            raw: registered as f32,
            normalised: registered as f32 / episode.frames.len() as f32,
        })
    }
}
