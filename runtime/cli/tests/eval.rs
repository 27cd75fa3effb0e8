//! `vantage eval`, `vantage export` and `vantage experiment` on small budgets: both pose
//! conditions, determinism, the report folder, exports that parse back to the same poses
//! and pixels, and a resumable experiment whose report is written from its rows.

use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use vantage_lab::episode::colmap::parse_images_txt;
use vantage_lab::eval::experiment::{self, ExperimentConfig, Row, SceneGroup};
use vantage_lab::eval::export::{self, ExportFormat};
use vantage_lab::eval::fit::MapBudget;
use vantage_lab::eval::{self as ev, AgentSpec, ColmapSettings, EvalAgent, EvalRun, EvalSettings};
use vantage_sim_bridge::sim::render::Gpu;
use vantage_sim_bridge::sim::SceneSource;

fn xdg() {
    vantage_testkit::xdg();
}

fn small(steps: u32, colmap: bool) -> EvalSettings {
    EvalSettings {
        width: 64,
        height: 64,
        steps,
        map: MapBudget {
            downsample: 2,
            iterations_per_step: 2,
            final_iterations: 40,
            capacity: 8_000,
            frames_every: 4,
        },
        scene_views: 3,
        coverage_points: 3_000,
        colmap: ColmapSettings {
            run: colmap,
            width: 128,
            max_frames: 30,
        },
        trace_every: 10,
        ..EvalSettings::default()
    }
}

fn onboard(spec: AgentSpec) -> EvalAgent {
    EvalAgent::Onboard { spec, greedy: None }
}

#[test]
fn eval_scores_three_ways_deterministically() {
    xdg();
    let gpu = Arc::new(Gpu::new().unwrap());
    let settings = small(40, true);
    let run = EvalRun {
        agent: onboard(AgentSpec::Random),
        scene: SceneSource::Procedural(0),
        seed: 3,
    };
    let tmp = tempfile::tempdir().unwrap();
    let a = ev::evaluate(gpu.clone(), &run, &settings, None).unwrap();
    ev::report::write(tmp.path(), &a).unwrap();
    let r = &a.result;
    assert_eq!(r.protocol, ev::PROTOCOL);
    assert!(
        r.frames_mapped >= 2,
        "mapped keyframes: {}",
        r.frames_mapped
    );
    assert!(
        r.completion > 0.0
            && r.completion <= r.completion_all_frames
            && r.completion_all_frames <= 1.0,
        "{} {}",
        r.completion,
        r.completion_all_frames
    );
    assert!(r.path_length_m > 0.0);
    // the trajectory hold-out: frames 7, 15, 23, 31, 39 of 41, none of them in the map
    let held = &a.capture.held_out_frames;
    assert_eq!(held, &vec![7, 15, 23, 31, 39]);
    let mapped: Vec<usize> = a.capture.mapped_with_index().map(|(i, _)| i).collect();
    assert!(mapped.iter().all(|i| !held.contains(i)), "{mapped:?}");
    let gt = &r.ground_truth;
    assert_eq!(gt.keyframes, r.frames_mapped);
    assert_eq!(gt.keyframes, mapped.len());
    // the loop's keyframes and every 4th frame, less the held-out ones
    let expected: Vec<usize> = (0..=40)
        .filter(|i| a.capture.keyframe_frames.contains(i) || i % 4 == 0)
        .filter(|i| !held.contains(i))
        .collect();
    assert_eq!(mapped, expected);
    assert_eq!(gt.trajectory.per_view.len(), 5);
    // the budget: a share per step from the first keyframe on, then the final refinement
    let first = mapped[0] as u32;
    assert_eq!(gt.iterations, 2 * (40 + 1 - first) + 40);
    // scene views: every pixel, and the observed ones
    assert_eq!(gt.scene.per_view.len(), 3);
    for v in &gt.scene.per_view {
        assert!((0.0..=1.0).contains(&v.observed_fraction), "{v:?}");
        assert_eq!(
            v.observed_psnr_db.is_some(),
            v.observed_fraction > 0.0,
            "{v:?}"
        );
    }
    #[cfg(feature = "rerun")]
    recorded_for_rerun(&a, tmp.path());
    let empty = a.scene_views.empty_map_scores().psnr_db;
    assert!(
        gt.scene.psnr_db >= empty - 0.5,
        "scene PSNR {} dB against the empty map's {empty} dB: no floaters",
        gt.scene.psnr_db
    );
    assert!(
        gt.keyframe_views_psnr_db > 18.0,
        "the map explains its own keyframes (an empty map: ~5 dB): {} dB",
        gt.keyframe_views_psnr_db
    );
    // the trace ends with the final score
    let last = r.trace.last().unwrap();
    assert_eq!((last.step, last.scene_psnr_db), (40, gt.scene.psnr_db));
    assert!(r.trace.len() >= 2);
    let c = r.colmap.as_ref().expect("COLMAP condition ran");
    assert_eq!(
        c.frames, 30,
        "the cap: mapped keyframes and evenly spaced frames"
    );
    assert!(c.registered <= c.frames);
    assert!((c.registration_rate - c.registered as f32 / c.frames as f32).abs() < 1e-6);
    assert_eq!(
        c.map.keyframes, c.mapped_registered,
        "unregistered keyframes are dropped"
    );
    assert!(c.mapped_registered <= r.frames_mapped);
    if c.registered >= 3 {
        assert!(
            c.centre_error_m < 0.5,
            "aligned COLMAP centres near the truth: {} m",
            c.centre_error_m
        );
    }
    // the same run again: the same numbers (timings aside). COLMAP 3.8's mapper is not
    // reproducible to the image, even single-threaded with its fixed seed (seen: 15 and 17
    // of these 30 frames registered by two identical runs), so its condition is compared
    // by what it was given.
    let mut b = ev::evaluate(gpu.clone(), &run, &settings, None)
        .unwrap()
        .result;
    b.seconds = r.seconds;
    assert_eq!(b.colmap.as_ref().map(|c| c.frames), Some(c.frames));
    let without_colmap = |mut x: ev::EvalResult| {
        x.colmap = None;
        x
    };
    assert_eq!(without_colmap(b), without_colmap(r.clone()));
    // the report folder
    let mut back: ev::EvalResult =
        serde_json::from_str(&std::fs::read_to_string(tmp.path().join("result.json")).unwrap())
            .unwrap();
    // serde_json reads a float back to within an ulp (no `float_roundtrip`): seconds aside
    assert!((back.seconds.capture_s - r.seconds.capture_s).abs() < 1e-9);
    back.seconds = r.seconds;
    assert_eq!(&back, r);
    for f in [
        "trajectory.png",
        "renders/gt_scene_00.png",
        "renders/colmap_scene_02.png",
        "renders/gt_trajectory_04.png",
    ] {
        assert!(tmp.path().join(f).exists(), "{f}");
    }
    // the map, as 3DGS tools read it, with every Gaussian the fit ended with
    let ply = std::fs::read(tmp.path().join("map.ply")).unwrap();
    let map = vantage_recon::ply::read(&ply, 1 << 20).unwrap();
    assert_eq!(map.len(), r.ground_truth.gaussians);

    // another agent and another start meet the same scene views
    let other = EvalRun {
        agent: EvalAgent::Coverage,
        scene: SceneSource::Procedural(0),
        seed: 4,
    };
    let o = ev::evaluate(gpu, &other, &small(16, false), None).unwrap();
    assert_eq!(o.scene_views.poses, a.scene_views.poses);
    assert_eq!(o.result.agent, "coverage");
    assert!(o.result.colmap.is_none());
}

#[test]
fn bad_agents_and_settings_are_refused_by_name() {
    let e = "policies/no_such_policy".parse::<AgentSpec>().unwrap_err();
    assert!(e.to_string().contains("no_such_policy"), "{e}");
    let mut s = small(10, false);
    s.width = 63;
    let e = s.validate().unwrap_err().to_string();
    assert!(e.contains("63") && e.contains("downsample"), "{e}");
    let policy = "policies/novelty".parse::<AgentSpec>().unwrap();
    assert_eq!(policy.label(), "novelty");
}

fn parse_floats(line: &str) -> Vec<f32> {
    line.split_whitespace()
        .filter_map(|v| v.parse().ok())
        .collect()
}

#[test]
fn exports_parse_back_to_the_capture() {
    xdg();
    let settings = small(40, false);
    let run = EvalRun {
        agent: onboard(AgentSpec::Random),
        scene: SceneSource::Procedural(0),
        seed: 3,
    };
    let frames = ev::capture_keyframes(&run, &settings).unwrap();
    assert!(frames.len() >= 2, "{} keyframes", frames.len());
    let tmp = tempfile::tempdir().unwrap();

    // COLMAP text model
    let dir = tmp.path().join("colmap");
    export::export(&dir, &frames, ExportFormat::Colmap).unwrap();
    let sparse = dir.join("sparse/0");
    let (w, h, [fx, fy, cx, cy]) =
        export::parse_pinhole_camera(&std::fs::read_to_string(sparse.join("cameras.txt")).unwrap())
            .unwrap();
    assert_eq!((w, h), (64, 64));
    let images =
        parse_images_txt(&std::fs::read_to_string(sparse.join("images.txt")).unwrap()).unwrap();
    assert_eq!(images.len(), frames.len());
    for (img, f) in images.iter().zip(&frames) {
        let truth = f.header.world_from_camera;
        let got = img.model_from_camera;
        assert!(got.translation().distance(truth.translation()) < 1e-4);
        assert!(got.rotation().angle_between(truth.rotation()) < 1e-3);
        assert!(dir.join(format!("images/{:05}.png", img.index)).exists());
    }
    // points from depth reproject onto the pixel grid they came from (COLMAP: centres +0.5)
    let points = std::fs::read_to_string(sparse.join("points3D.txt")).unwrap();
    let first_frame = export::depth_points(&frames[0], 8).len();
    assert!(first_frame > 10);
    let pose = images[0].model_from_camera;
    let camera_from_world = pose.rotation().inverse();
    for line in points
        .lines()
        .filter(|l| !l.starts_with('#'))
        .take(first_frame)
    {
        let v = parse_floats(line);
        let p = glam::Vec3::new(v[1], v[2], v[3]);
        let pc = camera_from_world * (p - pose.translation());
        let (u, vv) = (fx * pc.x / pc.z + cx - 0.5, fy * pc.y / pc.z + cy - 0.5);
        for c in [u, vv] {
            assert!(
                (c / 8.0 - (c / 8.0).round()).abs() < 1e-2,
                "reprojects off the 8-pixel grid: {u}, {vv}"
            );
        }
    }

    // nerfstudio transforms.json
    let dir = tmp.path().join("ns");
    export::export(&dir, &frames, ExportFormat::Nerfstudio).unwrap();
    let t: export::Transforms =
        serde_json::from_str(&std::fs::read_to_string(dir.join("transforms.json")).unwrap())
            .unwrap();
    assert_eq!((t.w, t.h, t.frames.len()), (64, 64, frames.len()));
    assert!((t.camera_angle_x - 90f32.to_radians()).abs() < 1e-3);
    for (tf, f) in t.frames.iter().zip(&frames) {
        let back = export::from_nerfstudio(&tf.transform_matrix);
        let truth = f.header.world_from_camera;
        assert!(back.translation().distance(truth.translation()) < 1e-5);
        assert!(back.rotation().angle_between(truth.rotation()) < 1e-3);
        assert!(dir.join(&tf.file_path).exists());
    }
    assert!(
        export::export(&tmp.path().join("none"), &[], ExportFormat::Colmap)
            .unwrap_err()
            .to_string()
            .contains("no keyframes")
    );
}

#[test]
fn experiment_smoke_resumes_and_reports() {
    xdg();
    let tmp = tempfile::tempdir().unwrap();
    let config = ExperimentConfig {
        agents: vec![
            "random".into(),
            "frontier".into(),
            "coverage".into(),
            "policies/novelty@greedy".into(),
        ],
        groups: vec![
            SceneGroup {
                name: "seen".into(),
                scenes: vec!["procedural:0".into()],
            },
            SceneGroup {
                name: "unseen".into(),
                scenes: vec!["procedural:100".into()],
            },
        ],
        seeds: vec![0],
        results: tmp.path().join("table1.jsonl"),
        report: tmp.path().join("docs/results.md"),
        runs_dir: tmp.path().join("runs"),
        study_ordering: vec!["random".into(), "novelty@greedy".into()],
        example_scene: "procedural:100".into(),
        settings: small(12, true),
        source: Default::default(),
    };
    // the command itself, on a TOML as a user writes it
    let toml_path = tmp.path().join("smoke.toml");
    std::fs::write(&toml_path, toml::to_string(&config).unwrap()).unwrap();
    let out = vantage_testkit::run_ok(
        std::process::Command::new(env!("CARGO_BIN_EXE_vantage"))
            .args(["experiment", "--config"])
            .arg(&toml_path)
            .env("RUST_LOG", "warn"),
        "vantage experiment",
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("\"ran\": 8"), "{stdout}");
    let bar = indicatif::ProgressBar::hidden();
    let rows = experiment::read_rows(&config.results).unwrap();
    assert_eq!(rows.len(), 8);
    assert!(rows.iter().all(|r| r.result.colmap.is_some()));
    let md = std::fs::read_to_string(&config.report).unwrap();
    for needle in [
        "| random |",
        "| frontier |",
        "| coverage |",
        "| novelty@greedy |",
        "**scene PSNR**",
        "**scene PSNR (observed px)**",
        "**trajectory hold-out PSNR**",
        "| seen | unseen | all | n |",
        "## Table 1 — COLMAP poses",
        "COLMAP registered frames",
        "completion (keyframes)",
        "frontier − random:",
        "The study's ordering (random < novelty@greedy)",
        "Instant-NGP",
    ] {
        assert!(md.contains(needle), "report lacks {needle:?}:\n{md}");
    }
    assert!(md.contains("(8 of 8 runs at these settings;"), "{md}");
    // rows of an agent the matrix no longer lists are counted apart, not as its runs
    let mut fewer = config.clone();
    fewer.agents.retain(|a| a != "random");
    let md = vantage_lab::eval::results::render(&fewer, &rows, "results");
    assert!(
        md.contains("(6 of 6 runs at these settings; 2 more rows in the file are of runs this matrix does not list;"),
        "{md}"
    );
    let assets = tmp.path().join("docs/results");
    assert!(assets.join("psnr_vs_steps.png").exists());
    assert!(assets.join("examples/frontier_gt.png").exists());

    // a second run finds everything done; a torn last line is dropped, then re-run
    let s = experiment::run(&config, &AtomicBool::new(false), &bar).unwrap();
    assert_eq!((s.ran, s.already_done), (0, 8));
    let mut text = std::fs::read_to_string(&config.results).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    let torn = format!(
        "{}\n{}",
        lines[..7].join("\n"),
        &lines[7][..lines[7].len() / 2]
    );
    std::fs::write(&config.results, &torn).unwrap();
    let s = experiment::run(&config, &AtomicBool::new(false), &bar).unwrap();
    assert_eq!((s.ran, s.already_done), (1, 7));
    text = std::fs::read_to_string(&config.results).unwrap();
    assert_eq!(text.lines().count(), 8);
    // a learned agent's rows carry its weights; rows of weights since retrained are left
    // out of the report and run again, not taken for the current policy's
    let rows = experiment::read_rows(&config.results).unwrap();
    let learned: Vec<&Row> = rows
        .iter()
        .filter(|r| r.result.agent == "novelty@greedy")
        .collect();
    assert_eq!(learned.len(), 2);
    let now = config.weights()["novelty@greedy"].clone().unwrap();
    assert!(learned
        .iter()
        .all(|r| r.result.policy_weights.as_deref() == Some(now.as_str())));
    assert!(rows
        .iter()
        .filter(|r| r.result.agent != "novelty@greedy")
        .all(|r| r.result.policy_weights.is_none()));
    let retrained: String = text
        .lines()
        .map(|l| {
            l.replace(
                &format!("\"policy_weights\":\"{now}\""),
                "\"policy_weights\":\"0123456789abcdef\"",
            ) + "\n"
        })
        .collect();
    std::fs::write(&config.results, &retrained).unwrap();
    let rows = experiment::read_rows(&config.results).unwrap();
    let md = vantage_lab::eval::results::render(&config, &rows, "results");
    assert!(
        md.contains("(6 of 8 runs at these settings; 2 rows measured with a policy's earlier weights are left out;"),
        "{md}"
    );
    let s = experiment::run(&config, &AtomicBool::new(false), &bar).unwrap();
    assert_eq!((s.ran, s.already_done), (2, 6));
    let rows = experiment::read_rows(&config.results).unwrap();
    assert_eq!(rows.len(), 10);
    let md = vantage_lab::eval::results::render(&config, &rows, "results");
    assert!(md.contains("(8 of 8 runs at these settings; 2 rows measured with a policy's earlier weights are left out;"), "{md}");
    // a row of the retired protocol is refused by name, not mixed in
    let old = tmp.path().join("v1.jsonl");
    std::fs::write(
        &old,
        "{\"group\":\"seen\",\"fingerprint\":\"x\",\"agent\":\"random\"}\n{}\n",
    )
    .unwrap();
    let e = experiment::read_rows(&old).unwrap_err().to_string();
    assert!(e.contains("retired evaluation protocol 1"), "{e}");
    // other budgets are other rows: nothing is mixed in
    let mut other = config.clone();
    other.settings.steps = 10;
    assert_ne!(other.fingerprint(), config.fingerprint());
}

/// The committed matrices load (every agent and scene resolves), and `--quick` runs the
/// evaluation matrix's pipeline end to end in minutes: what CI runs of it, split over two
/// workers on one results file as a user runs it on two cores, then the report rewritten
/// from every row.
#[test]
fn the_committed_matrices_load_and_the_quick_matrix_runs() {
    xdg();
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    for file in ["experiments/v2.toml", "experiments/validation.toml"] {
        let c = ExperimentConfig::load(&root.join(file), &[]).unwrap();
        assert!(c.seeds.len() >= 3, "{file}");
    }
    let tmp = tempfile::tempdir().unwrap();
    let experiment = |extra: &[&str]| {
        let mut c = std::process::Command::new(env!("CARGO_BIN_EXE_vantage"));
        c.current_dir(&root)
            .args(["experiment", "--config", "experiments/v2.toml", "--quick"])
            .args(extra)
            .arg("--quick-out")
            .arg(tmp.path())
            .env("RUST_LOG", "warn");
        c
    };
    let workers: Vec<_> = ["0/2", "1/2"]
        .iter()
        .map(|w| {
            let child = experiment(&["--worker", w])
                .stdout(std::process::Stdio::piped())
                .stderr(std::process::Stdio::piped())
                .spawn()
                .expect("spawning vantage experiment");
            (w, child)
        })
        .collect();
    for (w, child) in workers {
        let out = child.wait_with_output().unwrap();
        assert!(
            out.status.success(),
            "worker {w}: {}\n{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    }
    vantage_testkit::run_ok(
        &mut experiment(&["--report-only"]),
        "vantage experiment --report-only",
    );
    let rows = experiment::read_rows(&tmp.path().join("results.jsonl")).unwrap();
    // every agent on the first scene of each of the four groups, each run once
    assert_eq!(rows.len(), 10 * 4);
    let cells: std::collections::BTreeSet<_> = rows
        .iter()
        .map(|r| (r.result.agent.clone(), r.result.scene.clone()))
        .collect();
    assert_eq!(cells.len(), 10 * 4, "no cell run by both workers");
    assert!(rows
        .iter()
        .all(|r| r.result.steps == 64 && r.result.colmap.is_none()));
    let md = std::fs::read_to_string(tmp.path().join("results.md")).unwrap();
    assert!(md.contains("| coverage |"), "{md}");
}

/// A relative path in an experiment file cannot climb out of the working directory with
/// `..`: refused, naming the key (an absolute one is the user's explicit choice, as `--out`).
#[test]
fn an_experiment_whose_paths_leave_the_working_directory_is_refused() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let v2 = root.join("experiments/v2.toml");
    for (set, key, why) in [
        ("results=\"\"", "results", "empty"),
        ("report=\"../../outside.md\"", "report", "`..`"),
        ("runs_dir=\"runs/../../../x\"", "runs_dir", "`..`"),
    ] {
        let e = ExperimentConfig::load(&v2, &[set.to_string()])
            .unwrap_err()
            .to_string();
        assert!(e.contains(key) && e.contains(why), "{set}: {e}");
    }
}

/// `vantage eval --rerun`: the scored run reads back with Rerun's Python SDK — every scene
/// view as an image with its PSNR, the mapped frames, the path and the fitted map.
#[cfg(feature = "rerun")]
fn recorded_for_rerun(e: &ev::Evaluated, dir: &std::path::Path) {
    let rrd = dir.join("eval.rrd");
    let args = vantage_record::RecordArgs {
        rerun: Some(rrd.clone()),
        ..Default::default()
    };
    let recording = args.open("eval").unwrap().expect("a recording");
    ev::record::log(&recording, e);
    drop(recording);
    const READ: &str = r#"
import json, sys
from rerun.experimental import RrdReader
store = RrdReader(sys.argv[1]).stream().collect()
views = store.reader(index="scene_view").to_arrow_table()
steps = store.reader(index="step").to_arrow_table()
def n(t, col):
    return sum(v is not None for v in t.column(col).to_pylist()) if col in t.column_names else 0
print(json.dumps({
    "views": n(views, "/eval/scene_view:Image:buffer"),
    "psnr": n(views, "/eval/view_psnr_db:Scalars:scalars"),
    "columns": steps.column_names,
}))
"#;
    let out = vantage_testkit::run_ok(
        std::process::Command::new(vantage_testkit::python())
            .args(["-c", READ])
            .arg(&rrd),
        "reading the eval recording (rerun-sdk in the venv: scripts/install-deps)",
    );
    let got: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let views = e.result.ground_truth.scene.per_view.len() as u64;
    assert_eq!(got["views"].as_u64(), Some(views), "{got}");
    assert_eq!(got["psnr"].as_u64(), Some(views), "{got}");
    let columns = got["columns"].to_string();
    for entity in [
        "/world/trajectory:LineStrips3D",
        "/world/map:GaussianSplats3D",
        "/eval/scene_psnr_db:Scalars",
    ] {
        assert!(columns.contains(entity), "{entity} in {columns}");
    }
    assert!(
        columns.contains("/world/keyframes/") || columns.contains("/world/mapped/"),
        "the mapped frames are cameras: {columns}"
    );
}
