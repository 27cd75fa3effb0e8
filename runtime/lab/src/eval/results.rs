//! The experiment's Markdown report (`docs/results.md`), written from the results file
//! alone: the tables, the verdict sentences, the PSNR-against-steps plot and example
//! renders are all computed from the rows, so the report always says what the rows say.

use super::experiment::{run_folder, ExperimentConfig, Row};
use super::{AgentSpec, EvalError};
use std::collections::BTreeMap;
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

fn pm(v: &[f32], digits: usize) -> String {
    match mean_std(v) {
        Some((m, s)) => format!("{m:.digits$} ± {s:.digits$}"),
        None => "–".into(),
    }
}

fn label(agent: &str) -> String {
    agent
        .parse::<AgentSpec>()
        .map(|a| a.label())
        .unwrap_or_else(|_| agent.to_string())
}

fn gt_psnr(r: &Row) -> f32 {
    r.result.ground_truth.psnr_db
}

fn colmap_psnr(r: &Row) -> Option<f32> {
    r.result.colmap.as_ref().map(|c| c.map.psnr_db)
}

/// Paired differences `a − b` over the (scene, seed) pairs both agents ran.
struct Paired {
    mean: f32,
    /// Standard error of the mean difference (sample std / √n).
    se: f32,
    higher: usize,
    equal: usize,
    n: usize,
}

fn paired(rows: &[&Row], a: &str, b: &str, f: impl Fn(&Row) -> Option<f32>) -> Option<Paired> {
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

pub fn render(config: &ExperimentConfig, rows: &[Row], assets: &str) -> String {
    let rows = current(config, rows);
    let fp = config.fingerprint();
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
    let cells = config.cells().len();
    let _ = writeln!(
        md,
        "# Results: the study's Table 1, reproduced and extended\n"
    );
    let _ = writeln!(
        md,
        "Written by `vantage experiment` from `{}` ({} of {} runs at these settings). Protocol: `design.md` (evaluation protocol); each run is `vantage eval` on one agent, scene and start seed.\n",
        config.results.display(),
        rows.len(),
        cells
    );
    let _ = writeln!(md, "**Budgets.** {}×{} frames, {} control steps per run, keyframes chosen by the loop's SIFT keyframe selection (the same for every agent); the 3DGS map gets {} optimisation steps in all ({} after each keyframe while they last, the rest at the end) at 1/{} of the frame size ({}×{}), capacity {} Gaussians; {} held-out poses per scene and seed (free positions, random yaw, ≥ {} m from the start), PSNR (capped at 60 dB) and SSIM (luma, 8×8 windows) at the map's size; coverage from {} surface samples. Seeds: {:?}. Settings fingerprint `{fp}`.\n",
        s.width, s.height, s.steps, s.map.iterations, s.map.iterations_per_keyframe, s.map.downsample,
        s.width / s.map.downsample.max(1), s.height / s.map.downsample.max(1), s.map.capacity,
        s.held_out_poses, s.held_out_min_distance_m, s.coverage_points, config.seeds);
    for g in &config.groups {
        let _ = writeln!(md, "- **{}**: {}", g.name, g.scenes.join(", "));
    }
    let _ = writeln!(md);

    // Table 1, both pose conditions
    type Metric = fn(&Row) -> Option<f32>;
    let conditions: [(&str, (Metric, Metric)); 2] = [
        (
            "Ground-truth poses (our onboard pipeline)",
            (
                |r| Some(r.result.ground_truth.psnr_db),
                |r| Some(r.result.ground_truth.ssim),
            ),
        ),
        (
            "COLMAP poses (the study's pipeline: unregistered keyframes lost)",
            (colmap_psnr, |r| {
                r.result.colmap.as_ref().map(|c| c.map.ssim)
            }),
        ),
    ];
    for (title, f) in conditions {
        let _ = writeln!(md, "## Table 1 — held-out PSNR (dB) / SSIM, {title}\n");
        let mut head = String::from("| agent |");
        let mut rule = String::from("|---|");
        for g in &groups {
            let _ = write!(head, " {g} PSNR | {g} SSIM |");
            rule.push_str("---|---|");
        }
        head.push_str(" all PSNR | n |");
        rule.push_str("---|---|");
        let _ = writeln!(md, "{head}\n{rule}");
        for a in &agents {
            let mut line = format!("| {a} |");
            for g in &groups {
                let rs = of(a, Some(g));
                let p: Vec<f32> = rs.iter().filter_map(|r| f.0(r)).collect();
                let q: Vec<f32> = rs.iter().filter_map(|r| f.1(r)).collect();
                let _ = write!(line, " {} | {} |", pm(&p, 2), pm(&q, 3));
            }
            let all: Vec<f32> = of(a, None).iter().filter_map(|r| f.0(r)).collect();
            let _ = write!(line, " {} | {} |", pm(&all, 2), all.len());
            let _ = writeln!(md, "{line}");
        }
        let _ = writeln!(md);
    }

    let _ = writeln!(md, "## Capture and registration (all scenes)\n");
    let _ = writeln!(md, "| agent | keyframes | coverage (keyframes) | coverage (all frames) | path (m) | collisions | map PSNR at its keyframes (dB) | COLMAP registration rate | aligned pose error (m / °) |");
    let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|");
    for a in &agents {
        let rs = of(a, None);
        let v = |f: &dyn Fn(&Row) -> f32| rs.iter().map(|r| f(r)).collect::<Vec<f32>>();
        let reg: Vec<f32> = rs
            .iter()
            .filter_map(|r| r.result.colmap.as_ref().map(|c| c.registration_rate))
            .collect();
        // pose errors only where COLMAP registered something
        let registered = |f: fn(&super::ColmapResult) -> f32| -> Vec<f32> {
            rs.iter()
                .filter_map(|r| r.result.colmap.as_ref().filter(|c| c.registered > 0).map(f))
                .collect()
        };
        let ce = registered(|c| c.centre_error_m);
        let re = registered(|c| c.rotation_error_deg);
        let _ = writeln!(
            md,
            "| {a} | {} | {} | {} | {} | {} | {} | {} | {} / {} |",
            pm(&v(&|r| r.result.keyframes as f32), 1),
            pm(&v(&|r| r.result.coverage), 3),
            pm(&v(&|r| r.result.coverage_all_frames), 3),
            pm(&v(&|r| r.result.path_length_m), 1),
            pm(&v(&|r| r.result.collisions as f32), 1),
            pm(&v(&|r| r.result.ground_truth.keyframe_views_psnr_db), 2),
            pm(&reg, 3),
            pm(&ce, 3),
            pm(&re, 2),
        );
    }
    let _ = writeln!(md);

    // the verdict, from the numbers
    let _ = writeln!(md, "## What the numbers say\n");
    let mean_of = |a: &str, f: &dyn Fn(&Row) -> Option<f32>| {
        mean_std(&of(a, None).iter().filter_map(|r| f(r)).collect::<Vec<_>>()).map(|m| m.0)
    };
    for (cond, f) in [
        (
            "ground-truth poses",
            &(|r: &Row| Some(gt_psnr(r))) as &dyn Fn(&Row) -> Option<f32>,
        ),
        ("COLMAP poses", &colmap_psnr),
    ] {
        let mut ranked: Vec<(String, f32)> = agents
            .iter()
            .filter_map(|a| mean_of(a, f).map(|m| (a.clone(), m)))
            .collect();
        ranked.sort_by(|x, y| y.1.total_cmp(&x.1));
        let Some((best, best_m)) = ranked.first().cloned() else {
            let _ = writeln!(md, "- {cond}: no runs yet.");
            continue;
        };
        let order = ranked
            .iter()
            .map(|(a, m)| format!("{a} {m:.2}"))
            .collect::<Vec<_>>()
            .join(" > ");
        let _ = writeln!(md, "- **{cond}**: the best agent is **{best}** ({best_m:.2} dB mean held-out PSNR over all scenes and seeds). Order: {order}.");
        for base in ["frontier", "random"] {
            if base == best {
                continue;
            }
            if let Some(p) = paired(&rows, &best, base, f) {
                let _ = writeln!(
                    md,
                    "  - {best} vs {base}: {:+.2} ± {:.2} dB (mean paired difference ± its standard error) over {} runs on the same scene and start; higher in {}, equal in {}, lower in {}.",
                    p.mean, p.se, p.n, p.higher, p.equal, p.n - p.higher - p.equal
                );
            }
        }
        if config.study_ordering.len() >= 2 {
            let means: Vec<Option<f32>> = config
                .study_ordering
                .iter()
                .map(|a| mean_of(a, f))
                .collect();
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
                    "  - The study's ordering ({}) {} here: {chain} dB.",
                    config.study_ordering.join(" < "),
                    if holds {
                        "**holds**"
                    } else {
                        "**does not hold**"
                    }
                );
            }
        }
    }
    let _ = writeln!(
        md,
        "\nA paired difference within about two standard errors of zero is not distinguishable from the run-to-run noise at this number of runs.\n"
    );
    let _ = writeln!(
        md,
        "![held-out PSNR against steps]({assets}/psnr_vs_steps.png)\n"
    );
    let _ = writeln!(md, "Held-out PSNR of the ground-truth-pose map while the capture runs (mean over all runs; the last point is after the remaining iterations), and keyframes so far.\n");

    if let Some(scene) = Some(&config.example_scene).filter(|s| !s.is_empty()) {
        let seed = config.seeds[0];
        let _ = writeln!(md, "## Example renders: {scene}, seed {seed}\n");
        let _ = writeln!(md, "Each image: the map's render (left) beside ground truth (right) at held-out pose 0; the trajectory (keyframes red).\n");
        let _ = writeln!(
            md,
            "| agent | ground-truth poses | COLMAP poses | trajectory |\n|---|---|---|---|"
        );
        for a in &agents {
            let _ = writeln!(
                md,
                "| {a} | ![]({assets}/examples/{a}_gt.png) | ![]({assets}/examples/{a}_colmap.png) | ![]({assets}/examples/{a}_trajectory.png) |"
            );
        }
        let _ = writeln!(md);
    }
    let _ = writeln!(md, "## Not reproduced\n\nThe study's Instant-NGP column is not reproduced here (no NeRF trainer in this project). `vantage export --format nerfstudio` (or `--format colmap`) writes any agent's capture with its poses, so nerfstudio or Instant-NGP can train on exactly the frames our 3DGS mapper saw.");
    md
}

/// The rows at the config's settings, the first of any (agent, scene, seed) repeated.
fn current<'a>(config: &ExperimentConfig, rows: &'a [Row]) -> Vec<&'a Row> {
    let fp = config.fingerprint();
    let mut seen = std::collections::HashSet::new();
    rows.iter()
        .filter(|r| r.fingerprint == fp)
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
    let current = current(config, rows);
    let agents: Vec<String> = config.agents.iter().map(|a| label(a)).collect();
    let panel = |title: &str, f: &dyn Fn(&super::capture::TracePoint) -> f32| crate::chart::Panel {
        title: title.into(),
        lines: agents
            .iter()
            .map(|a| (a.clone(), series_by_step(&current, a, f)))
            .collect(),
    };
    crate::chart::multi_png(
        &assets.join("psnr_vs_steps.png"),
        &[
            panel("held-out psnr db vs steps", &|p| p.psnr_db),
            panel("keyframes vs steps", &|p| p.keyframes as f32),
        ],
        2,
    )
    .map_err(|e| EvalError::Report(format!("{e:#}")))?;
    if let Some(scene) = Some(&config.example_scene).filter(|s| !s.is_empty()) {
        for (agent, l) in config.agents.iter().zip(&agents) {
            let from = run_folder(config, agent, scene, config.seeds[0]);
            for (src, dst) in [
                ("renders/gt_0.png", "gt"),
                ("renders/colmap_0.png", "colmap"),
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
