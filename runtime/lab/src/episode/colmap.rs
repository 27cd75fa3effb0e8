//! `colmap`, the study's proxy reward: at episode end, how many of the episode's images
//! COLMAP registers (Debian package `colmap`): `feature_extractor` (CPU SIFT, one pinhole
//! camera with our intrinsics), `sequential_matcher`, `mapper`, in a temporary workspace,
//! every step under a timeout. Normalised: registered / captured.

use super::reward::{EpisodeCapture, EpisodeReward, EpisodeScore};
use super::EpisodeError;
use glam::{Quat, Vec3};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use vantage_sim_bridge::wire::Pose;

/// One image of a COLMAP model: which captured frame (by its file name `NNNNN.png`) and
/// the pose COLMAP estimated, in the model's own (arbitrary similarity) frame. COLMAP's
/// camera axes are OpenCV's, like ours.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RegisteredImage {
    pub index: usize,
    pub model_from_camera: Pose,
}

/// Parses a COLMAP `images.txt`: per image a line `ID QW QX QY QZ TX TY TZ CAMERA_ID NAME`
/// (camera from model) followed by a line of 2D points. Sorted by frame index.
pub fn parse_images_txt(text: &str) -> Result<Vec<RegisteredImage>, EpisodeError> {
    let mut out = Vec::new();
    let mut lines = text.lines().filter(|l| !l.starts_with('#'));
    while let Some(line) = lines.next() {
        if line.trim().is_empty() {
            continue;
        }
        let f: Vec<&str> = line.split_whitespace().collect();
        let bad = || colmap_error(format!("images.txt: malformed image line {line:?}"));
        if f.len() < 10 {
            return Err(bad());
        }
        let n: Vec<f32> = f[1..8]
            .iter()
            .map(|v| v.parse::<f32>())
            .collect::<Result<_, _>>()
            .map_err(|_| bad())?;
        let index = f[9]
            .trim_end_matches(".png")
            .parse::<usize>()
            .map_err(|_| bad())?;
        // checked before normalising (a zero quaternion has no rotation, and glam's debug
        // assertions, which the Rerun SDK turns on, refuse to normalise it)
        let q = Quat::from_xyzw(n[1], n[2], n[3], n[0]);
        let len = q.length();
        if !len.is_finite() || len < 1e-6 {
            return Err(colmap_error(format!(
                "images.txt: image line {line:?} has no valid pose: a zero or non-finite rotation quaternion"
            )));
        }
        let camera_from_model = q / len;
        let t = Vec3::new(n[4], n[5], n[6]);
        let model_from_camera = camera_from_model.inverse();
        let pose = Pose::from_glam(-(model_from_camera * t), model_from_camera);
        pose.validate().map_err(|e| {
            colmap_error(format!(
                "images.txt: image line {line:?} has no valid pose: {e}"
            ))
        })?;
        out.push(RegisteredImage {
            index,
            model_from_camera: pose,
        });
        // the image's 2D points line
        lines.next();
    }
    out.sort_by_key(|r| r.index);
    Ok(out)
}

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
        .map(|t| {
            t.contains("No good initial image pair found")
                || t.contains("No images with matches found")
        })
        .unwrap_or(false)
}

fn colmap_error(msg: impl Into<String>) -> EpisodeError {
    EpisodeError::Colmap(msg.into())
}

impl ColmapReward {
    fn run(&self, step: &str, args: &[&str], log: &Path) -> Result<(), EpisodeError> {
        let log_file = std::fs::File::create(log)
            .map_err(|e| colmap_error(format!("creating {}: {e}", log.display())))?;
        let mut child = Command::new(&self.binary)
            .arg(step)
            .args(args)
            .env("QT_QPA_PLATFORM", "offscreen")
            // glog would leave a log file per run in the system temp folder: its lines go to
            // stderr, so into this step's log in the run's own folder
            .env("GLOG_logtostderr", "1")
            .env("GLOG_log_dir", log.parent().unwrap_or(Path::new(".")))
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

    /// The largest model under `sparse/` (most images registered), if any.
    fn largest_model(
        &self,
        sparse: &Path,
        work: &Path,
    ) -> Result<Vec<RegisteredImage>, EpisodeError> {
        let Ok(entries) = std::fs::read_dir(sparse) else {
            return Ok(Vec::new());
        };
        let mut best = Vec::new();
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
            let parsed = parse_images_txt(&images)?;
            if parsed.len() > best.len() {
                best = parsed;
            }
        }
        Ok(best)
    }

    /// Runs the pipeline in `work` and returns the images registered.
    pub fn register(&self, episode: &EpisodeCapture, work: &Path) -> Result<usize, EpisodeError> {
        Ok(self.reconstruct(episode, work)?.len())
    }

    /// Runs the pipeline in `work` and returns the largest model's images with their
    /// COLMAP poses (empty when nothing registers).
    pub fn reconstruct(
        &self,
        episode: &EpisodeCapture,
        work: &Path,
    ) -> Result<Vec<RegisteredImage>, EpisodeError> {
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
        self.largest_model(&sparse, work)
    }
}

impl EpisodeReward for ColmapReward {
    fn name(&self) -> &'static str {
        "colmap"
    }

    fn evaluate(&mut self, episode: &EpisodeCapture) -> Result<EpisodeScore, EpisodeError> {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn images_txt_gives_model_from_camera_by_frame_index() {
        // image 00003.png: camera_from_model = 90° about y, t = (1, 0, 0); an image with no
        // 2D points (empty line) and one with points
        let text = "# Image list\n# comment\n\
            2 0.7071068 0 0.7071068 0 1 0 0 1 00003.png\n\
            \n\
            1 1 0 0 0 0 0 2 1 00000.png\n\
            10.5 20.5 -1 11.0 3.0 7\n";
        let images = parse_images_txt(text).unwrap();
        assert_eq!(
            images.iter().map(|i| i.index).collect::<Vec<_>>(),
            vec![0, 3]
        );
        // identity rotation, t = (0,0,2): the camera sits at (0,0,-2) in the model
        let c0 = images[0].model_from_camera.translation();
        assert!(c0.distance(Vec3::new(0.0, 0.0, -2.0)) < 1e-6, "{c0}");
        // camera_from_model maps the centre to the origin of the camera
        let m = images[1].model_from_camera;
        let camera_from_model = m.rotation().inverse();
        let back = camera_from_model * m.translation() + Vec3::new(1.0, 0.0, 0.0);
        assert!(back.length() < 1e-5, "{back}");
        // a zero quaternion has no rotation (a property of tests/tests/fuzz.rs)
        let e = parse_images_txt("1 0 0 0 0 0 0 0 1 00003.png\n\n").unwrap_err();
        assert!(e.to_string().contains("no valid pose"), "{e}");
        assert!(parse_images_txt("1 1 0 0 0 0 0 x 1 a.png\n")
            .unwrap_err()
            .to_string()
            .contains("malformed"));
    }
}
