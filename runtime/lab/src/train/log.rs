//! The training log: one JSON line and one CSV row per update (`log.jsonl`, `log.csv`),
//! truncated to the last checkpoint on resume, and the learning curves as a PNG.

use super::{io, RunState, TrainError};
use crate::episode::terms::EpisodeTerms;
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};
use vantage_policy::ppo::UpdateStats;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct UpdateLog {
    pub update: u64,
    pub steps: u64,
    pub episodes: u64,
    pub mean_return: f32,
    pub std_return: f32,
    pub collisions_per_episode: f32,
    /// The PPO update's own statistics, as fields of the record.
    #[serde(flatten)]
    pub ppo: UpdateStats,
    /// Mean COLMAP registrations / PSNR over the update's episodes, when evaluated.
    pub colmap_registered: Option<f32>,
    pub psnr_db: Option<f32>,
    /// The empty map's PSNR at the same poses, the floor `psnr_db` is read against.
    pub psnr_empty_db: Option<f32>,
    /// Wall-clock: the only fields that differ between identical runs.
    pub steps_per_s: f64,
    pub update_seconds: f64,
    /// Of which the PPO optimisation (the rest is the rollout).
    pub ppo_seconds: f64,
}

/// Wall-clock of one update.
#[derive(Debug, Clone, Copy)]
pub struct Timing {
    /// Frames the update's episodes ran.
    pub frames: usize,
    /// Rollout and optimisation, seconds.
    pub seconds: f64,
    pub ppo_seconds: f64,
}

pub use vantage_policy::ppo::mean_std;

fn mean_of(x: impl Iterator<Item = Option<f32>>) -> Option<f32> {
    let v: Vec<f32> = x.flatten().collect();
    (!v.is_empty()).then(|| v.iter().sum::<f32>() / v.len() as f32)
}

impl UpdateLog {
    pub fn new(
        state: &RunState,
        returns: &[f32],
        terms: &[EpisodeTerms],
        collisions: &[u32],
        s: &UpdateStats,
        timing: Timing,
    ) -> Self {
        let Timing {
            frames,
            seconds,
            ppo_seconds,
        } = timing;
        let (mean_return, std_return) = mean_std(returns);
        UpdateLog {
            update: state.update,
            steps: state.steps,
            episodes: state.episodes,
            mean_return,
            std_return,
            collisions_per_episode: collisions.iter().sum::<u32>() as f32
                / collisions.len().max(1) as f32,
            ppo: *s,
            colmap_registered: mean_of(terms.iter().map(|t| t.colmap_registered)),
            psnr_db: mean_of(terms.iter().map(|t| t.psnr_db)),
            psnr_empty_db: mean_of(terms.iter().map(|t| t.psnr_empty_db)),
            steps_per_s: frames as f64 / seconds.max(1e-9),
            update_seconds: seconds,
            ppo_seconds,
        }
    }

    /// The same record without its wall-clock fields (what a resumed run must reproduce).
    pub fn without_timing(&self) -> Self {
        UpdateLog {
            steps_per_s: 0.0,
            update_seconds: 0.0,
            ppo_seconds: 0.0,
            ..self.clone()
        }
    }

    const CSV_HEADER: &'static str = "update,steps,episodes,mean_return,std_return,collisions_per_episode,policy_loss,value_loss,entropy,approx_kl,clip_fraction,explained_variance,grad_norm,learning_rate,colmap_registered,psnr_db,psnr_empty_db,steps_per_s,update_seconds,ppo_seconds";

    fn csv(&self) -> String {
        let o = |v: Option<f32>| v.map(|x| x.to_string()).unwrap_or_default();
        format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{:.2},{:.3},{:.3}",
            self.update,
            self.steps,
            self.episodes,
            self.mean_return,
            self.std_return,
            self.collisions_per_episode,
            self.ppo.policy_loss,
            self.ppo.value_loss,
            self.ppo.entropy,
            self.ppo.approx_kl,
            self.ppo.clip_fraction,
            self.ppo.explained_variance,
            self.ppo.grad_norm,
            self.ppo.learning_rate,
            o(self.colmap_registered),
            o(self.psnr_db),
            o(self.psnr_empty_db),
            self.steps_per_s,
            self.update_seconds,
            self.ppo_seconds
        )
    }
}

pub struct LogWriter {
    jsonl: PathBuf,
    csv: PathBuf,
    lines: usize,
}

/// Keeps the first `n` lines of a text file (missing file: nothing to keep).
fn truncate_lines(path: &Path, n: usize) -> Result<(), TrainError> {
    let Ok(text) = std::fs::read_to_string(path) else {
        return Ok(());
    };
    let kept: String = text.lines().take(n).map(|l| format!("{l}\n")).collect();
    vantage_policy::checkpoint::write_atomic(path, kept.as_bytes())?;
    Ok(())
}

impl LogWriter {
    /// Opens the logs of `dir`, cut to `lines` updates (the last checkpoint's).
    pub fn open(dir: &Path, lines: usize) -> Result<Self, TrainError> {
        let w = LogWriter {
            jsonl: dir.join("log.jsonl"),
            csv: dir.join("log.csv"),
            lines,
        };
        truncate_lines(&w.jsonl, lines)?;
        truncate_lines(&w.csv, lines + 1)?;
        if lines == 0 {
            vantage_policy::checkpoint::write_atomic(
                &w.csv,
                format!("{}\n", UpdateLog::CSV_HEADER).as_bytes(),
            )?;
            vantage_policy::checkpoint::write_atomic(&w.jsonl, b"")?;
        }
        Ok(w)
    }

    pub fn lines(&self) -> usize {
        self.lines
    }

    pub fn append(&mut self, entry: &UpdateLog) -> Result<(), TrainError> {
        for (path, line) in [
            (
                &self.jsonl,
                serde_json::to_string(entry).expect("log serialises"),
            ),
            (&self.csv, entry.csv()),
        ] {
            let mut f = std::fs::OpenOptions::new()
                .append(true)
                .create(true)
                .open(path)
                .map_err(io(path))?;
            writeln!(f, "{line}").map_err(io(path))?;
        }
        self.lines += 1;
        Ok(())
    }
}

pub fn read_history(path: &Path) -> Result<Vec<UpdateLog>, TrainError> {
    let Ok(text) = std::fs::read_to_string(path) else {
        return Ok(Vec::new());
    };
    text.lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            serde_json::from_str(l).map_err(|e| TrainError::Run(format!("{}: {e}", path.display())))
        })
        .collect()
}

/// The update log of run folder `dir`; an error when it has none (not a run folder).
pub fn read_run(dir: &Path) -> Result<Vec<UpdateLog>, TrainError> {
    let history = read_history(&dir.join("log.jsonl"))?;
    if history.is_empty() {
        return Err(TrainError::Run(format!(
            "{}: no log.jsonl entries (is it a run folder?)",
            dir.display()
        )));
    }
    Ok(history)
}

/// (title, y axis with its unit, value)
type Metric = (&'static str, &'static str, fn(&UpdateLog) -> f32);

/// The curves a run is read by, in panel order.
const METRICS: [Metric; 6] = [
    ("mean return", "return per episode step", |h| h.mean_return),
    ("entropy", "entropy (nats)", |h| h.ppo.entropy),
    ("approx KL", "KL divergence (nats)", |h| h.ppo.approx_kl),
    (
        "explained variance",
        "explained variance (1 = perfect)",
        |h| h.ppo.explained_variance,
    ),
    ("policy loss", "clipped surrogate loss", |h| {
        h.ppo.policy_loss
    }),
    ("value loss", "value loss (return²)", |h| h.ppo.value_loss),
];

const STEPS: &str = "environment steps";

fn points(history: &[UpdateLog], get: fn(&UpdateLog) -> f32) -> Vec<(f64, f64)> {
    history
        .iter()
        .map(|h| (h.steps as f64, get(h) as f64))
        .filter(|p| p.1.is_finite())
        .collect()
}

/// Six panels over steps: mean return, entropy, approx KL, explained variance, policy loss,
/// value loss; each titled.
pub fn plot_curves(path: &Path, history: &[UpdateLog]) -> Result<(), TrainError> {
    use crate::chart::{Axis, Panel};
    let panels: Vec<Panel> = METRICS
        .iter()
        .map(|&(title, unit, get)| {
            Panel::new(title, Axis::linear(STEPS), Axis::linear(unit))
                .line(title, points(history, get))
        })
        .collect();
    crate::chart::multi_png(path, &panels, 3)
        .map_err(|e| TrainError::Run(format!("{}: {e}", path.display())))
}

/// Overlays runs (labelled by folder name): mean return, entropy, approx KL, explained
/// variance against steps — for comparisons such as BC vs none, or entropy 0 vs 0.01.
pub fn compare_runs(path: &Path, runs: &[PathBuf]) -> Result<(), TrainError> {
    let metrics = &METRICS[..4];
    let mut histories = Vec::new();
    for r in runs {
        let label = r
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| r.display().to_string());
        histories.push((label, read_run(r)?));
    }
    let panels: Vec<crate::chart::Panel> = metrics
        .iter()
        .map(|&(title, unit, get)| crate::chart::Panel {
            title: title.to_string(),
            x: crate::chart::Axis::linear(STEPS),
            y: crate::chart::Axis::linear(unit),
            lines: histories
                .iter()
                .map(|(label, h)| (label.clone(), points(h, get)))
                .collect(),
        })
        .collect();
    crate::chart::multi_png(path, &panels, 2)
        .map_err(|e| TrainError::Run(format!("{}: {e}", path.display())))
}
