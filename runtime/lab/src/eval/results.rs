//! The experiment's Markdown report (`docs/results.md`), written from the results file
//! alone: every table, verdict, plot and example render is computed from the rows, so the
//! report always says what the rows say.

use super::experiment::{run_folder, ExperimentConfig, Row};
use super::{EvalAgent, EvalError};
use std::collections::{BTreeMap, HashMap};
use std::fmt::Write;
use std::path::Path;

/// Mean and sample standard deviation (0 for one value).
pub fn mean_std(v: &[f32]) -> Option<(f32, f32)> {
    if v.is_empty() {
        return None;
    }
    let n = v.len() as f32;
    let m = v.iter().sum::<f32>() / n;
    let var = if v.len() > 1 {
        v.iter().map(|x| (x - m).powi(2)).sum::<f32>() / (n - 1.0)
    } else {
        0.0
    };
    Some((m, var.sqrt()))
}

/// `mean ± standard error of the mean`.
fn pm(v: &[f32], digits: usize) -> String {
    match mean_std(v) {
        Some((m, s)) => format!("{m:.digits$} ± {:.digits$}", s / (v.len() as f32).sqrt()),
        None => "–".into(),
    }
}

fn label(agent: &str) -> String {
    agent
        .parse::<EvalAgent>()
        .map(|a| a.label())
        .unwrap_or_else(|_| agent.to_string())
}

/// A score of a row (None where the row has none, e.g. no COLMAP condition).
pub type Metric = fn(&Row) -> Option<f32>;

/// The scores Table 1 reports, per pose condition.
pub fn metrics() -> Vec<(&'static str, &'static str, Metric)> {
    vec![
        ("ground-truth poses", "scene PSNR", |r| {
            Some(r.result.ground_truth.scene.psnr_db)
        }),
        ("ground-truth poses", "scene PSNR (observed px)", |r| {
            r.result.ground_truth.scene.observed_psnr_db
        }),
        ("ground-truth poses", "scene SSIM", |r| {
            Some(r.result.ground_truth.scene.ssim)
        }),
        ("ground-truth poses", "trajectory hold-out PSNR", |r| {
            Some(r.result.ground_truth.trajectory.psnr_db)
        }),
        ("COLMAP poses", "scene PSNR", |r| {
            r.result.colmap.as_ref().map(|c| c.map.scene.psnr_db)
        }),
        ("COLMAP poses", "scene PSNR (observed px)", |r| {
            r.result
                .colmap
                .as_ref()
                .and_then(|c| c.map.scene.observed_psnr_db)
        }),
        ("COLMAP poses", "trajectory hold-out PSNR", |r| {
            r.result.colmap.as_ref().map(|c| c.map.trajectory.psnr_db)
        }),
    ]
}

/// Paired differences `a − b` over the (scene, seed) pairs both agents ran.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Paired {
    pub mean: f32,
    /// Standard error of the mean difference (sample std / √n).
    pub se: f32,
    pub higher: usize,
    pub equal: usize,
    pub n: usize,
}

impl Paired {
    /// The difference in standard errors (0 when the error is 0 and the mean is too).
    pub fn z(&self) -> f32 {
        if self.se > 0.0 {
            self.mean / self.se
        } else if self.mean == 0.0 {
            0.0
        } else {
            f32::INFINITY.copysign(self.mean)
        }
    }
}

pub fn paired(rows: &[&Row], a: &str, b: &str, f: Metric) -> Option<Paired> {
    let mut diffs = Vec::new();
    for ra in rows.iter().filter(|r| r.result.agent == a) {
        if let Some(rb) = rows.iter().find(|r| {
            r.result.agent == b
                && r.result.scene == ra.result.scene
                && r.result.seed == ra.result.seed
        }) {
            if let (Some(x), Some(y)) = (f(ra), f(rb)) {
                diffs.push(x - y);
            }
        }
    }
    let (mean, std) = mean_std(&diffs)?;
    Some(Paired {
        mean,
        se: std / (diffs.len() as f32).sqrt(),
        higher: diffs.iter().filter(|&&d| d > 1e-3).count(),
        equal: diffs.iter().filter(|&&d| d.abs() <= 1e-3).count(),
        n: diffs.len(),
    })
}

fn scene_psnr(r: &Row) -> Option<f32> {
    Some(r.result.ground_truth.scene.psnr_db)
}

pub fn render(config: &ExperimentConfig, rows: &[Row], assets: &str) -> String {
    let all = rows;
    let fp = config.fingerprint();
    let weights = config.weights();
    let rows = current(config, rows, &weights);
    // rows of a policy since retrained stay in the file, out of the tables
    let stale = all
        .iter()
        .filter(|r| {
            r.fingerprint == fp
                && r.result.protocol == super::PROTOCOL
                && !config.is_current(r, &fp, &weights)
        })
        .count();
    let agents: Vec<String> = config.agents.iter().map(|a| label(a)).collect();
    let groups: Vec<&str> = config.groups.iter().map(|g| g.name.as_str()).collect();
    let of = |agent: &str, group: Option<&str>| -> Vec<&Row> {
        rows.iter()
            .copied()
            .filter(|r| r.result.agent == agent && group.is_none_or(|g| r.group == g))
            .collect()
    };
    let s = &config.settings;
    let mut md = String::new();
    let cells = config.cells();
    let done = rows
        .iter()
        .filter(|r| {
            cells.iter().any(|c| {
                label(&c.agent) == r.result.agent
                    && c.scene == r.result.scene
                    && c.seed == r.result.seed
            })
        })
        .count();
    // rows of agents or scenes this matrix no longer lists stay in the file, out of the tables
    let others = match rows.len() - done {
        0 => String::new(),
        n => format!("; {n} more rows in the file are of runs this matrix does not list"),
    };
    let others = match stale {
        0 => others,
        n => format!("{others}; {n} rows measured with a policy's earlier weights are left out"),
    };
    let cpu_s: f64 = rows
        .iter()
        .map(|r| r.result.seconds.capture_s + r.result.seconds.map_s + r.result.seconds.colmap_s)
        .sum();
    let _ = writeln!(md, "# Results: evaluation v2\n");
    let _ = writeln!(
        md,
        "Written by `vantage experiment --config {}` from `{}` ({} of {} runs at these settings{others}; about {:.2} CPU-hours: the wall times of every run at these settings summed, one run per core). Protocol: `docs/design.md` (evaluation v2); each run is `vantage eval` on one agent, scene and start seed.\n",
        config.source.display(),
        config.results.display(),
        done,
        cells.len(),
        cpu_s / 3600.0,
    );
    let (mw, mh) = (
        s.width / s.map.downsample.max(1),
        s.height / s.map.downsample.max(1),
    );
    let input = match s.map.frames_every {
        0 => "the loop's keyframes alone".to_string(),
        1 => "every frame (the keyframes among them)".to_string(),
        n => format!(
            "the loop's keyframes and every {} frame",
            ordinal(n as usize)
        ),
    };
    let _ = writeln!(md, "**Budgets.** {}×{} frames, {} control steps per run (0.25 m / 10° primitives), keyframes chosen by the loop's SIFT keyframe selection (the same for every agent). The 3DGS map is given {input} but the held-out ones. The map ({mw}×{mh}, capacity {}) gets {} optimisation steps after every control step once it has a frame, then {} uniform steps at the end. Every {} frame of the capture is held out of mapping (*trajectory hold-out*). {} *scene views* per scene (seeded navigable poses, the same for every agent and seed) are scored over all pixels and over the pixels a mapped frame observed. *Completion*: the share of {} surface samples a mapped frame saw within {} m and {}° of square-on. PSNR is capped at 60 dB; SSIM on luma. Seeds: {:?}. Settings fingerprint `{fp}`. Values are mean ± standard error over runs.\n",
        s.width, s.height, s.steps, s.map.capacity, s.map.iterations_per_step, s.map.final_iterations,
        ordinal(s.hold_out_every as usize), s.scene_views, s.coverage_points, s.completion.max_distance_m,
        s.completion.max_angle_deg, config.seeds);
    for g in &config.groups {
        let _ = writeln!(md, "- **{}**: {}", g.name, g.scenes.join(", "));
    }
    let _ = writeln!(md);

    // Table 1, per score and pose condition
    let mut last_condition = "";
    for (condition, name, f) in metrics() {
        let any = rows.iter().any(|r| f(r).is_some());
        if !any {
            continue;
        }
        if condition != last_condition {
            let _ = writeln!(md, "## Table 1 — {condition}\n");
            last_condition = condition;
        }
        let _ = writeln!(md, "**{name}**\n");
        let mut head = String::from("| agent |");
        let mut rule = String::from("|---|");
        for g in &groups {
            let _ = write!(head, " {g} |");
            rule.push_str("---|");
        }
        head.push_str(" all | n |");
        rule.push_str("---|---|");
        let _ = writeln!(md, "{head}\n{rule}");
        let digits = if name.contains("SSIM") { 3 } else { 2 };
        for a in &agents {
            let mut line = format!("| {a} |");
            for g in &groups {
                let v: Vec<f32> = of(a, Some(g)).iter().filter_map(|r| f(r)).collect();
                let _ = write!(line, " {} |", pm(&v, digits));
            }
            let all: Vec<f32> = of(a, None).iter().filter_map(|r| f(r)).collect();
            let _ = writeln!(md, "{line} {} | {} |", pm(&all, digits), all.len());
        }
        let _ = writeln!(md);
    }

    let _ = writeln!(md, "## Completion, capture and registration (all scenes)\n");
    let _ = writeln!(md, "| agent | completion (keyframes) | completion (any frame) | observed share of scene views | frames mapped | path (m) | collisions | map PSNR at its frames (dB) | COLMAP registered frames | COLMAP: mapped frames registered | aligned pose error (m / °) |");
    let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|---|---|");
    for a in &agents {
        let rs = of(a, None);
        let v = |f: &dyn Fn(&Row) -> f32| rs.iter().map(|r| f(r)).collect::<Vec<f32>>();
        let colmap = |f: &dyn Fn(&super::ColmapResult) -> f32| -> Vec<f32> {
            rs.iter()
                .filter_map(|r| r.result.colmap.as_ref().map(f))
                .collect()
        };
        let registered = |f: fn(&super::ColmapResult) -> f32| -> Vec<f32> {
            rs.iter()
                .filter_map(|r| r.result.colmap.as_ref().filter(|c| c.registered > 0).map(f))
                .collect()
        };
        let _ = writeln!(
            md,
            "| {a} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} / {} |",
            pm(&v(&|r| r.result.completion), 3),
            pm(&v(&|r| r.result.completion_all_frames), 3),
            pm(&v(&|r| r.result.ground_truth.scene.observed_fraction), 3),
            pm(&v(&|r| r.result.frames_mapped as f32), 1),
            pm(&v(&|r| r.result.path_length_m), 1),
            pm(&v(&|r| r.result.collisions as f32), 1),
            pm(&v(&|r| r.result.ground_truth.keyframe_views_psnr_db), 2),
            pm(&colmap(&|c| c.registration_rate), 3),
            pm(
                &rs.iter()
                    .filter_map(|r| {
                        r.result.colmap.as_ref().map(|c| {
                            c.mapped_registered as f32 / r.result.frames_mapped.max(1) as f32
                        })
                    })
                    .collect::<Vec<_>>(),
                3
            ),
            pm(&registered(|c| c.centre_error_m), 3),
            pm(&registered(|c| c.rotation_error_deg), 2),
        );
    }
    let _ = writeln!(md);
    let medians: Vec<String> = agents
        .iter()
        .filter_map(|a| {
            let mut v: Vec<f32> = of(a, None)
                .iter()
                .filter_map(|r| r.result.colmap.as_ref().map(|c| c.registration_rate))
                .collect();
            if v.is_empty() {
                return None;
            }
            v.sort_by(f32::total_cmp);
            // an even count's median is its middle pair's mean
            let m = v.len() / 2;
            let median = if v.len() % 2 == 1 {
                v[m]
            } else {
                (v[m - 1] + v[m]) / 2.0
            };
            Some(format!("{a} {median:.2} (n = {})", v.len()))
        })
        .collect();
    if !medians.is_empty() {
        let _ = writeln!(
            md,
            "Median COLMAP registration rate per agent: {}.\n",
            medians.join(", ")
        );
    }

    // the verdicts, from the numbers
    let _ = writeln!(md, "## Paired verdicts\n");
    let _ = writeln!(md, "Each line: mean paired difference ± its standard error over the runs both agents made on the same scene and start seed, and that difference in standard errors; **separated** when it exceeds 3.\n");
    let bounds = ["coverage", "frontier", "random"];
    for (condition, name, f) in metrics().into_iter().filter(|(c, n, _)| {
        *c == "ground-truth poses" && (*n == "scene PSNR" || *n == "trajectory hold-out PSNR")
    }) {
        let _ = writeln!(md, "**{name}, {condition}**\n");
        for a in &agents {
            for b in bounds.iter().filter(|b| agents.iter().any(|x| x == *b)) {
                if a == b || bounds.iter().position(|x| x == a) > bounds.iter().position(|x| x == b)
                {
                    continue;
                }
                if let Some(p) = paired(&rows, a, b, f) {
                    let z = p.z();
                    let _ = writeln!(
                        md,
                        "- {a} − {b}: {:+.2} ± {:.2} dB ({z:+.1} SE{}), higher in {} of {} runs",
                        p.mean,
                        p.se,
                        if z.abs() > 3.0 { ", **separated**" } else { "" },
                        p.higher,
                        p.n
                    );
                }
            }
        }
        let _ = writeln!(md);
    }
    for (a, b) in agents
        .iter()
        .filter(|a| *a != "frontier")
        .map(|a| (a.as_str(), "frontier"))
        .chain([("frontier", "random")])
    {
        if let Some(p) = paired(&rows, a, b, |r| Some(r.result.completion)) {
            let _ = writeln!(
                md,
                "Completion, {a} − {b}: {:+.3} ± {:.3} ({:+.1} SE).\n",
                p.mean,
                p.se,
                p.z()
            );
        }
    }

    let mean_of = |a: &str| {
        let v: Vec<f32> = of(a, None).iter().filter_map(|r| scene_psnr(r)).collect();
        mean_std(&v).map(|m| m.0)
    };
    if config.study_ordering.len() >= 2 {
        let means: Vec<Option<f32>> = config.study_ordering.iter().map(|a| mean_of(a)).collect();
        if means.iter().all(Option::is_some) {
            let m: Vec<f32> = means.into_iter().flatten().collect();
            let holds = m.windows(2).all(|w| w[0] < w[1]);
            let mut chain = format!("{} {:.2}", config.study_ordering[0], m[0]);
            for (a, w) in config.study_ordering[1..].iter().zip(m.windows(2)) {
                let rel = if w[0] < w[1] {
                    "<"
                } else if w[0] > w[1] {
                    ">"
                } else {
                    "="
                };
                chain.push_str(&format!(" {rel} {a} {:.2}", w[1]));
            }
            let _ = writeln!(
                md,
                "The study's ordering ({}) {} on the scene PSNR: {chain} dB.\n",
                config.study_ordering.join(" < "),
                if holds {
                    "**holds**"
                } else {
                    "**does not hold**"
                }
            );
        }
    }

    // where each agent sits between the bounds
    if let (Some(lo), Some(hi)) = (mean_of("random"), mean_of("coverage")) {
        if hi > lo {
            let _ = writeln!(md, "## Between the bounds\n");
            let _ = writeln!(md, "Scene PSNR (ground-truth poses) placed between random (0 %) and the coverage upper bound (100 %):\n");
            for a in &agents {
                if let Some(m) = mean_of(a) {
                    let _ = writeln!(
                        md,
                        "- {a}: {m:.2} dB, {:.0} %",
                        100.0 * (m - lo) / (hi - lo)
                    );
                }
            }
            let _ = writeln!(md);
        }
    }

    let _ = writeln!(
        md,
        "![scene-view PSNR against steps]({assets}/psnr_vs_steps.png)\n"
    );
    let _ = writeln!(md, "Scene-view PSNR of the ground-truth-pose map while the capture runs (mean over all runs; the last point is after the final refinement), and keyframes mapped so far.\n");

    // per scene
    let _ = writeln!(md, "## Per scene: scene PSNR, ground-truth poses\n");
    let mut scenes: Vec<&str> = Vec::new();
    for r in &rows {
        if !scenes.contains(&r.result.scene.as_str()) {
            scenes.push(&r.result.scene);
        }
    }
    let mut head = String::from("| scene |");
    let mut rule = String::from("|---|");
    for a in &agents {
        let _ = write!(head, " {a} |");
        rule.push_str("---|");
    }
    let _ = writeln!(md, "{head}\n{rule}");
    for sc in &scenes {
        let mut line = format!("| {sc} |");
        for a in &agents {
            let v: Vec<f32> = of(a, None)
                .iter()
                .filter(|r| r.result.scene == *sc)
                .filter_map(|r| scene_psnr(r))
                .collect();
            let _ = write!(line, " {} |", pm(&v, 2));
        }
        let _ = writeln!(md, "{line}");
    }
    let _ = writeln!(md);

    if let Some(scene) = Some(&config.example_scene).filter(|s| !s.is_empty()) {
        let seed = config.seeds[0];
        let _ = writeln!(md, "## Example renders: {scene}, seed {seed}\n");
        let _ = writeln!(md, "Scene view 0 at the map's size (enlarged): the map's render | ground truth | observed mask (white: a mapped keyframe saw that surface); and the trajectory (mapped keyframes red).\n");
        let colmap = rows.iter().any(|r| r.result.colmap.is_some());
        let _ = writeln!(
            md,
            "| agent | ground-truth poses |{} trajectory |\n|---|---|{}---|",
            if colmap { " COLMAP poses |" } else { "" },
            if colmap { "---|" } else { "" }
        );
        for a in &agents {
            let c = if colmap {
                format!(" ![]({assets}/examples/{a}_colmap.png) |")
            } else {
                String::new()
            };
            let _ = writeln!(
                md,
                "| {a} | ![]({assets}/examples/{a}_gt.png) |{c} ![]({assets}/examples/{a}_trajectory.png) |"
            );
        }
        let _ = writeln!(md);
    }
    let _ = writeln!(md, "## Not reproduced\n\nThe study's Instant-NGP column is not reproduced here (no NeRF trainer in this project). `vantage export --format nerfstudio` (or `--format colmap`) writes any agent's capture with its poses, so nerfstudio or Instant-NGP can train on exactly the frames our 3DGS mapper saw.");
    md
}

/// The rows at the config's settings and protocol, the first of any (agent, scene, seed)
/// repeated.
fn current<'a>(
    config: &ExperimentConfig,
    rows: &'a [Row],
    weights: &HashMap<String, Option<String>>,
) -> Vec<&'a Row> {
    let fp = config.fingerprint();
    let mut seen = std::collections::HashSet::new();
    rows.iter()
        .filter(|r| config.is_current(r, &fp, weights))
        .filter(|r| {
            seen.insert((
                r.result.agent.clone(),
                r.result.scene.clone(),
                r.result.seed,
            ))
        })
        .collect()
}

fn series_by_step(
    rows: &[&Row],
    agent: &str,
    f: impl Fn(&super::capture::TracePoint) -> f32,
) -> Vec<(f64, f64)> {
    let mut by: BTreeMap<u32, Vec<f32>> = BTreeMap::new();
    for r in rows.iter().filter(|r| r.result.agent == agent) {
        for p in &r.result.trace {
            by.entry(p.step).or_default().push(f(p));
        }
    }
    by.into_iter()
        .map(|(s, v)| (s as f64, (v.iter().sum::<f32>() / v.len() as f32) as f64))
        .collect()
}

/// Writes the report and its pictures (plot; example renders copied from the run folders).
pub fn write(config: &ExperimentConfig, rows: &[Row]) -> Result<(), EvalError> {
    let report = &config.report;
    let stem = report
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "results".into());
    let dir = report
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let assets = dir.join(&stem);
    std::fs::create_dir_all(assets.join("examples")).map_err(super::io(&assets))?;
    let current = current(config, rows, &config.weights());
    let agents: Vec<String> = config.agents.iter().map(|a| label(a)).collect();
    let panel = |title: &str, unit: &str, f: &dyn Fn(&super::capture::TracePoint) -> f32| {
        crate::chart::Panel {
            title: title.into(),
            x: crate::chart::Axis::linear("agent steps"),
            y: crate::chart::Axis::linear(unit),
            lines: agents
                .iter()
                .map(|a| (a.clone(), series_by_step(&current, a, f)))
                .collect(),
        }
    };
    crate::chart::multi_png(
        &assets.join("psnr_vs_steps.png"),
        &[
            panel("scene PSNR", "PSNR (dB)", &|p| p.scene_psnr_db),
            panel("keyframes", "keyframes", &|p| p.keyframes as f32),
        ],
        2,
    )
    .map_err(|e| EvalError::Report(format!("{e:#}")))?;
    if let Some(scene) = Some(&config.example_scene).filter(|s| !s.is_empty()) {
        for (agent, l) in config.agents.iter().zip(&agents) {
            let from = run_folder(config, agent, scene, config.seeds[0])?;
            for (src, dst) in [
                ("renders/gt_scene_00.png", "gt"),
                ("renders/colmap_scene_00.png", "colmap"),
                ("trajectory.png", "trajectory"),
            ] {
                let s = from.join(src);
                if s.exists() {
                    let bytes = std::fs::read(&s).map_err(super::io(&s))?;
                    vantage_runtime::files::write_atomic(
                        &assets.join(format!("examples/{l}_{dst}.png")),
                        &bytes,
                    )
                    .map_err(|e| EvalError::Report(format!("{e:#}")))?;
                }
            }
        }
    }
    let md = render(config, rows, &stem);
    vantage_runtime::files::write_atomic(report, md.as_bytes())
        .map_err(|e| EvalError::Report(format!("{e:#}")))
}

/// `n` as an English ordinal: 1st, 2nd, 3rd, 4th, …, 11th–13th, 21st.
fn ordinal(n: usize) -> String {
    let suffix = match (n % 10, n % 100) {
        (_, 11..=13) => "th",
        (1, _) => "st",
        (2, _) => "nd",
        (3, _) => "rd",
        _ => "th",
    };
    format!("{n}{suffix}")
}

#[cfg(test)]
mod tests {
    #[test]
    fn ordinals_read_as_english() {
        let got: Vec<String> = [1, 2, 3, 4, 8, 11, 12, 13, 21, 22, 103, 111]
            .into_iter()
            .map(super::ordinal)
            .collect();
        assert_eq!(
            got,
            [
                "1st", "2nd", "3rd", "4th", "8th", "11th", "12th", "13th", "21st", "22nd", "103rd",
                "111th"
            ]
        );
    }
}
