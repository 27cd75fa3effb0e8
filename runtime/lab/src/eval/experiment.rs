//! `vantage experiment`: the study's Table 1, extended — every agent × scene × start seed
//! through [`super::evaluate`] at one set of budgets, each finished run appended to a JSONL
//! (so the matrix resumes where it stopped), then `docs/results.md` written from it.

use super::{evaluate, io, EvalAgent, EvalError, EvalResult, EvalRun, EvalSettings};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use vantage_sim_bridge::sim::render::Gpu;
use vantage_sim_bridge::sim::SceneSource;

/// Scenes reported together (e.g. the training scenes, the held-out ones, real rooms).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneGroup {
    pub name: String,
    /// `procedural:SEED` or a .glb/.gltf path.
    pub scenes: Vec<String>,
}

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExperimentConfig {
    /// `random`, `frontier`, `coverage`, or checkpoint folders (optionally `@greedy` /
    /// `@sampled`), in table order.
    pub agents: Vec<String>,
    pub groups: Vec<SceneGroup>,
    /// Start seeds (start poses and held-out poses; not retrained policies).
    pub seeds: Vec<u64>,
    /// Finished runs, one JSON object per line, appended.
    pub results: PathBuf,
    /// The Markdown report; its pictures go in a folder of the same stem beside it.
    pub report: PathBuf,
    /// Per-run report folders (renders, trajectories, COLMAP workspaces).
    pub runs_dir: PathBuf,
    /// Agent labels in the study's order, worst first (novelty, COLMAP + PSNR, SIFT
    /// matches): the report says whether our numbers keep it.
    pub study_ordering: Vec<String>,
    /// Example renders come from this scene at the first seed (empty: none).
    pub example_scene: String,
    pub settings: EvalSettings,
    /// The file it was loaded from (for the report's command line).
    #[serde(skip)]
    pub source: PathBuf,
}

impl vantage_runtime::layered::Settings for ExperimentConfig {
    fn moved() -> Vec<(String, String)> {
        let mut m = vantage_runtime::config::moved_reward_keys("settings.");
        m.extend(super::moved_v1_keys("settings."));
        m
    }
}

impl ExperimentConfig {
    pub fn load(path: &Path, overrides: &[String]) -> Result<Self, EvalError> {
        let mut c: ExperimentConfig = vantage_runtime::layered::load(None, Some(path), overrides)
            .map_err(|e| EvalError::Invalid(e.to_string()))?
            .config;
        c.source = path.to_path_buf();
        // an experiment file names where its outputs go, as `--out` does; a relative one
        // stays below the working directory (no `..`)
        for (key, p) in [
            ("results", &c.results),
            ("report", &c.report),
            ("runs_dir", &c.runs_dir),
        ] {
            let why = if p.as_os_str().is_empty() {
                Some("it is empty")
            } else if p.is_relative() {
                vantage_runtime::files::escapes(p)
            } else {
                None
            };
            if let Some(why) = why {
                return Err(EvalError::Invalid(format!(
                    "{}: {key} = {:?} is refused because {why}: a relative path in an experiment file is below the working directory and stays there (give an absolute path to write elsewhere)",
                    path.display(),
                    p.display()
                )));
            }
        }
        c.settings.validate()?;
        if c.agents.is_empty() || c.groups.iter().all(|g| g.scenes.is_empty()) || c.seeds.is_empty()
        {
            return Err(EvalError::Invalid(format!(
                "{}: the matrix is empty (agents, groups[].scenes and seeds all need entries)",
                path.display()
            )));
        }
        Ok(c)
    }

    /// The `--quick` matrix: the first seed, each group's first scene, 64 steps, 8 scene
    /// views, no COLMAP, its files under `out`.
    pub fn quick(&self, out: &Path) -> Self {
        let mut q = self.clone();
        q.seeds.truncate(1);
        for g in &mut q.groups {
            g.scenes.truncate(1);
        }
        q.settings.steps = 64;
        q.settings.scene_views = 8;
        q.settings.trace_every = 16;
        q.settings.colmap.run = false;
        q.results = out.join("results.jsonl");
        q.report = out.join("results.md");
        q.runs_dir = out.join("runs");
        q
    }

    /// A hash of the settings: rows measured at other budgets are not mixed in.
    pub fn fingerprint(&self) -> String {
        let text = toml::to_string(&self.settings).expect("settings serialise");
        format!(
            "{:016x}",
            vantage_policy::checkpoint::fnv1a64(text.as_bytes())
        )
    }

    /// Each listed agent's label and its [`EvalAgent::weights`] now: a row of a learned
    /// agent counts only if it was measured with these weights. An agent that does not
    /// parse or load maps to None (its rows then count only if they carry no weights).
    pub fn weights(&self) -> HashMap<String, Option<String>> {
        self.agents
            .iter()
            .filter_map(|a| a.parse::<EvalAgent>().ok())
            .map(|a| (a.label(), a.weights().ok().flatten()))
            .collect()
    }

    /// Whether `row` is a result of this matrix as it stands: these settings, this
    /// protocol and, for a learned agent, the weights in `weights` ([`Self::weights`]).
    pub fn is_current(
        &self,
        row: &Row,
        fingerprint: &str,
        weights: &HashMap<String, Option<String>>,
    ) -> bool {
        row.fingerprint == fingerprint
            && row.result.protocol == super::PROTOCOL
            && weights
                .get(&row.result.agent)
                .is_none_or(|w| *w == row.result.policy_weights)
    }

    /// Every (seed, group, scene, agent) in run order: a seed's whole matrix before the next
    /// seed, so a partial run compares every agent on the same ground.
    pub fn cells(&self) -> Vec<Cell> {
        let mut out = Vec::new();
        for &seed in &self.seeds {
            for g in &self.groups {
                for scene in &g.scenes {
                    for agent in &self.agents {
                        out.push(Cell {
                            group: g.name.clone(),
                            scene: scene.clone(),
                            agent: agent.clone(),
                            seed,
                        });
                    }
                }
            }
        }
        out
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct Cell {
    pub group: String,
    pub scene: String,
    pub agent: String,
    pub seed: u64,
}

/// One line of the results file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Row {
    pub group: String,
    pub fingerprint: String,
    #[serde(flatten)]
    pub result: EvalResult,
}

/// A scene path missing here is looked up in the source tree (as checkpoints are).
fn resolve_scene(scene: &str) -> Result<SceneSource, EvalError> {
    let source: SceneSource = scene.parse()?;
    Ok(match source {
        SceneSource::File(p) => {
            let p = vantage_runtime::agents::learned::resolve_checkpoint(&p);
            if !p.exists() {
                return Err(EvalError::Invalid(format!(
                    "scene {scene:?}: no such file (paths are relative to the current folder or the source tree)"
                )));
            }
            SceneSource::File(p)
        }
        s => s,
    })
}

fn slug(s: &str) -> String {
    let name = Path::new(s)
        .file_stem()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| s.to_string());
    name.chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '-' })
        .collect()
}

/// The rows in `path`; a torn last line (a crash mid-append) is dropped and the file
/// rewritten without it.
pub fn read_rows(path: &Path) -> Result<Vec<Row>, EvalError> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(io(path)(e)),
    };
    let mut rows = Vec::new();
    let lines: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
    for (i, line) in lines.iter().enumerate() {
        match serde_json::from_str::<Row>(line) {
            Ok(r) => rows.push(r),
            Err(_) if is_retired(line) => {
                return Err(EvalError::Invalid(format!(
                    "{} line {}: a row of the retired evaluation protocol 1 (no `protocol` field); protocol 2 rows go in a results file of their own (docs/results/retired/ keeps the old table)",
                    path.display(),
                    i + 1
                )))
            }
            Err(e) if i + 1 == lines.len() => {
                tracing::warn!("{}: dropping a torn last line ({e})", path.display());
                let mut keep = String::new();
                for l in &lines[..i] {
                    keep.push_str(l);
                    keep.push('\n');
                }
                vantage_runtime::files::write_atomic(path, keep.as_bytes())
                    .map_err(|e| EvalError::Report(format!("{e:#}")))?;
            }
            Err(e) => {
                return Err(EvalError::Invalid(format!(
                    "{} line {}: {e}; fix or remove the line",
                    path.display(),
                    i + 1
                )))
            }
        }
    }
    Ok(rows)
}

/// A complete JSON object without the `protocol` field: protocol 1 wrote those.
fn is_retired(line: &str) -> bool {
    serde_json::from_str::<serde_json::Value>(line)
        .is_ok_and(|v| v.is_object() && v.get("protocol").is_none())
}

fn append_row(path: &Path, row: &Row) -> Result<(), EvalError> {
    if let Some(dir) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(io(dir))?;
    }
    let mut line = serde_json::to_string(row).map_err(|e| EvalError::Report(e.to_string()))?;
    line.push('\n');
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(io(path))?;
    // one write of the whole line, then fsync: a crash leaves at most a torn last line
    f.write_all(line.as_bytes()).map_err(io(path))?;
    f.sync_data().map_err(io(path))
}

#[derive(Debug, Clone, Serialize)]
pub struct ExperimentSummary {
    pub cells: usize,
    pub already_done: usize,
    pub ran: usize,
    pub interrupted: bool,
    pub seconds: f64,
}

/// `runs_dir/<agent>/<scene>-s<seed>`; an agent label that would leave `runs_dir` is refused.
fn run_dir(config: &ExperimentConfig, cell: &Cell, label: &str) -> Result<PathBuf, EvalError> {
    let name = Path::new(label).join(format!("{}-s{}", slug(&cell.scene), cell.seed));
    vantage_runtime::files::inside(&config.runs_dir, name)
        .map_err(|e| EvalError::Invalid(format!("agent {:?}: {e}", cell.agent)))
}

/// Which share of the cells a process runs: cell `i` belongs to worker `i % count`.
/// Workers on the same results file split the matrix between processes (one per core).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Worker {
    pub index: usize,
    pub count: usize,
}

impl Worker {
    pub const ALONE: Worker = Worker { index: 0, count: 1 };
}

impl std::str::FromStr for Worker {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || format!("worker {s:?}: expected K/N with 0 ≤ K < N, e.g. 0/2");
        let (k, n) = s.split_once('/').ok_or_else(bad)?;
        let (index, count) = (
            k.trim().parse().map_err(|_| bad())?,
            n.trim().parse().map_err(|_| bad())?,
        );
        if count == 0 || index >= count {
            return Err(bad());
        }
        Ok(Worker { index, count })
    }
}

/// Runs the cells not yet in the results file (stopping between runs when `stop` is set).
/// The report is the caller's: [`super::results::write`] from [`read_rows`].
pub fn run(
    config: &ExperimentConfig,
    stop: &AtomicBool,
    progress: &indicatif::ProgressBar,
) -> Result<ExperimentSummary, EvalError> {
    run_worker(config, Worker::ALONE, stop, progress)
}

/// [`run`] for one worker's share of the cells. The results file is read again before
/// each cell, so a cell another process finished meanwhile is skipped.
pub fn run_worker(
    config: &ExperimentConfig,
    worker: Worker,
    stop: &AtomicBool,
    progress: &indicatif::ProgressBar,
) -> Result<ExperimentSummary, EvalError> {
    let t0 = std::time::Instant::now();
    let fingerprint = config.fingerprint();
    let rows = read_rows(&config.results)?;
    let cells = config.cells();
    // check every agent and scene before hours of running
    let agents: Vec<EvalAgent> = config
        .agents
        .iter()
        .map(|a| a.parse())
        .collect::<Result<_, _>>()?;
    for g in &config.groups {
        for s in &g.scenes {
            resolve_scene(s)?;
        }
    }
    let weights = config.weights();
    let done = |rows: &[Row], cell: &Cell, label: &str| {
        let scene = resolve_scene(&cell.scene)
            .map(|s| s.to_string())
            .unwrap_or_default();
        rows.iter().any(|r| {
            config.is_current(r, &fingerprint, &weights)
                && r.result.agent == label
                && r.result.scene == scene
                && r.result.seed == cell.seed
        })
    };
    let label_of = |agent: &str| {
        let i = config
            .agents
            .iter()
            .position(|a| a == agent)
            .expect("listed");
        agents[i].label()
    };
    let mine: Vec<&Cell> = cells
        .iter()
        .enumerate()
        .filter(|(i, _)| i % worker.count == worker.index)
        .map(|(_, c)| c)
        .collect();
    let todo: Vec<&Cell> = mine
        .iter()
        .copied()
        .filter(|c| !done(&rows, c, &label_of(&c.agent)))
        .collect();
    let already_done = mine.len() - todo.len();
    progress.set_length(mine.len() as u64);
    progress.set_position(already_done as u64);
    let gpu = Arc::new(Gpu::new()?);
    let mut ran = 0;
    let mut interrupted = false;
    for cell in todo {
        if stop.load(Ordering::Relaxed) {
            interrupted = true;
            break;
        }
        let agent: EvalAgent = cell.agent.parse()?;
        let label = agent.label();
        if worker.count > 1 && done(&read_rows(&config.results)?, cell, &label) {
            progress.inc(1);
            continue;
        }
        progress.set_message(format!("{label} on {} (seed {})", cell.scene, cell.seed));
        let run = EvalRun {
            agent,
            scene: resolve_scene(&cell.scene)?,
            seed: cell.seed,
        };
        let dir = run_dir(config, cell, &label)?;
        let workspace = dir.join("colmap");
        if workspace.exists() {
            std::fs::remove_dir_all(&workspace).map_err(io(&workspace))?;
        }
        let e = evaluate(gpu.clone(), &run, &config.settings, Some(&workspace))?;
        super::report::write(&dir, &e)?;
        // the COLMAP workspace (database, models) is large; the run's report keeps the rest
        let _ = std::fs::remove_dir_all(&workspace);
        append_row(
            &config.results,
            &Row {
                group: cell.group.clone(),
                fingerprint: fingerprint.clone(),
                result: e.result,
            },
        )?;
        ran += 1;
        progress.inc(1);
    }
    Ok(ExperimentSummary {
        cells: mine.len(),
        already_done,
        ran,
        interrupted,
        seconds: t0.elapsed().as_secs_f64(),
    })
}

/// The per-run report folder of `agent` on `scene` at `seed` (for example renders).
pub fn run_folder(
    config: &ExperimentConfig,
    agent: &str,
    scene: &str,
    seed: u64,
) -> Result<PathBuf, EvalError> {
    let label = agent
        .parse::<EvalAgent>()
        .map(|a| a.label())
        .unwrap_or_else(|_| agent.to_string());
    run_dir(
        config,
        &Cell {
            group: String::new(),
            scene: scene.to_string(),
            agent: agent.to_string(),
            seed,
        },
        &label,
    )
}
