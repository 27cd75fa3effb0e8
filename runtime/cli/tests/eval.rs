//! `vantage eval`, `vantage export` and `vantage experiment` on small budgets: both pose
//! conditions, determinism, the report folder, exports that parse back to the same poses
//! and pixels, and a resumable experiment whose report is written from its rows.

use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use vantage_lab::episode::colmap::parse_images_txt;
use vantage_lab::eval::experiment::{self, ExperimentConfig, SceneGroup};
use vantage_lab::eval::export::{self, ExportFormat};
use vantage_lab::eval::fit::MapBudget;
use vantage_lab::eval::{self as ev, AgentSpec, EvalRun, EvalSettings};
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
            iterations: 60,
            iterations_per_keyframe: 5,
            capacity: 8_000,
        },
        held_out_poses: 3,
        coverage_points: 3_000,
        colmap,
        trace_every: 10,
        ..EvalSettings::default()
    }
}

#[test]
fn eval_scores_both_pose_conditions_deterministically() {
    xdg();
    let gpu = Arc::new(Gpu::new().unwrap());
    let settings = small(40, true);
    let run = EvalRun {
        agent: AgentSpec::Random,
        scene: SceneSource::Procedural(0),
        seed: 3,
    };
    let tmp = tempfile::tempdir().unwrap();
    let a = ev::evaluate(gpu.clone(), &run, &settings, None).unwrap();
    ev::report::write(tmp.path(), &a).unwrap();
    let r = &a.result;
    assert!(r.keyframes >= 2, "keyframes: {}", r.keyframes);
    assert!(
        r.coverage > 0.0 && r.coverage <= r.coverage_all_frames && r.coverage_all_frames <= 1.0
    );
    assert!(r.path_length_m > 0.0);
    let gt = &r.ground_truth;
    assert_eq!(
        gt.iterations, 60,
        "the whole budget, whatever the keyframe count"
    );
    assert_eq!(gt.keyframes, r.keyframes);
    assert_eq!(gt.psnr_per_view_db.len(), 3);
    // 40 random steps see nothing of what the held-out poses (>= 1 m from the start) see:
    // measured, the map scores there exactly what an empty map scores (5.08 dB). What it
    // must not do is paint floaters into views it never saw (0.5 dB below the empty map);
    // that it fits what it did see is the keyframe-view bar below.
    let empty = a.held_out.empty_map_scores().psnr_db;
    assert!(
        gt.psnr_db >= empty - 0.5,
        "held-out PSNR {} dB against the empty map's {empty} dB",
        gt.psnr_db
    );
    assert!(
        gt.keyframe_views_psnr_db > 18.0,
        "the map explains its own keyframes (an empty map: ~5 dB): {} dB",
        gt.keyframe_views_psnr_db
    );
    // the trace ends with the final score
    let last = r.trace.last().unwrap();
    assert_eq!((last.step, last.psnr_db), (40, gt.psnr_db));
    assert!(r.trace.len() >= 2);
    let c = r.colmap.as_ref().expect("COLMAP condition ran");
    assert!(c.registered <= r.keyframes);
    assert!((c.registration_rate - c.registered as f32 / r.keyframes as f32).abs() < 1e-6);
    assert_eq!(
        c.map.keyframes, c.registered,
        "unregistered keyframes are dropped"
    );
    if c.registered >= 3 {
        assert!(
            c.centre_error_m < 0.5,
            "aligned COLMAP centres near the truth: {} m",
            c.centre_error_m
        );
    }
    // the same run again: the same numbers (timings aside)
    let mut b = ev::evaluate(gpu, &run, &settings, None).unwrap().result;
    b.seconds = r.seconds;
    assert_eq!(&b, r);
    // the report folder
    let back: ev::EvalResult =
        serde_json::from_str(&std::fs::read_to_string(tmp.path().join("result.json")).unwrap())
            .unwrap();
    assert_eq!(&back, r);
    for f in ["trajectory.png", "renders/gt_0.png", "renders/colmap_2.png"] {
        assert!(tmp.path().join(f).exists(), "{f}");
    }
    // the map, as 3DGS tools read it, with every Gaussian the fit ended with
    let ply = std::fs::read(tmp.path().join("map.ply")).unwrap();
    let map = vantage_recon::ply::read(&ply, 1 << 20).unwrap();
    assert_eq!(map.len(), r.ground_truth.gaussians);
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
        agent: AgentSpec::Random,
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
            "policies/novelty".into(),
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
        study_ordering: vec!["random".into(), "novelty".into()],
        example_scene: "procedural:100".into(),
        settings: small(12, true),
    };
    // the command itself, on a TOML as a user writes it
    let toml_path = tmp.path().join("smoke.toml");
    std::fs::write(&toml_path, toml::to_string(&config).unwrap()).unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_vantage"))
        .args(["experiment", "--config"])
        .arg(&toml_path)
        .env("RUST_LOG", "warn")
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("\"ran\": 6"), "{stdout}");
    let bar = indicatif::ProgressBar::hidden();
    let rows = experiment::read_rows(&config.results).unwrap();
    assert_eq!(rows.len(), 6);
    assert!(rows.iter().all(|r| r.result.colmap.is_some()));
    let md = std::fs::read_to_string(&config.report).unwrap();
    for needle in [
        "| random |",
        "| frontier |",
        "| novelty |",
        "seen PSNR",
        "unseen PSNR",
        "registration rate",
        "The study's ordering (random < novelty)",
        "Instant-NGP",
    ] {
        assert!(md.contains(needle), "report lacks {needle:?}:\n{md}");
    }
    let assets = tmp.path().join("docs/results");
    assert!(assets.join("psnr_vs_steps.png").exists());
    assert!(assets.join("examples/frontier_gt.png").exists());

    // a second run finds everything done; a torn last line is dropped, then re-run
    let s = experiment::run(&config, &AtomicBool::new(false), &bar).unwrap();
    assert_eq!((s.ran, s.already_done), (0, 6));
    let mut text = std::fs::read_to_string(&config.results).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    let torn = format!(
        "{}\n{}",
        lines[..5].join("\n"),
        &lines[5][..lines[5].len() / 2]
    );
    std::fs::write(&config.results, &torn).unwrap();
    let s = experiment::run(&config, &AtomicBool::new(false), &bar).unwrap();
    assert_eq!((s.ran, s.already_done), (1, 5));
    text = std::fs::read_to_string(&config.results).unwrap();
    assert_eq!(text.lines().count(), 6);
    // other budgets are other rows: nothing is mixed in
    let mut other = config.clone();
    other.settings.steps = 10;
    assert_ne!(other.fingerprint(), config.fingerprint());
}
