//! The control service (new seeded episodes, views at poses), as evaluation and training
//! drive a simulator in another process: one conformance test, written once, run against
//! both bridges over `ipc` — the Rust `BridgeServer` (serving in a thread, as `vantage sim`
//! does) and the Python bridge (a child process, the path Habitat-Sim takes) — and the
//! evaluation and training that drive them.

use iceoryx2::prelude::*;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use vantage_lab::train::config::TrainConfig;
use vantage_lab::train::log::{read_history, UpdateLog};
use vantage_lab::train::{TrainSummary, Trainer};
use vantage_sim_bridge::control::{ControlError, SimControl};
use vantage_sim_bridge::node::subscriber;
use vantage_sim_bridge::server::{BridgeConfig, BridgeServer, BridgeStats, Mode};
use vantage_sim_bridge::sim::{SceneSource, SimConfig, Simulator};
use vantage_sim_bridge::wire::{open_frame_service, FrameHeader, FrameView, Pose, ServiceNames};
use vantage_testkit::{spawn_python_bridge, unique_prefix};

/// The first bridge answer may wait for a Python interpreter to start.
const FIRST: Duration = Duration::from_secs(60);
const NEXT: Duration = Duration::from_secs(10);

type Frames = iceoryx2::port::subscriber::Subscriber<ipc::Service, [u8], FrameHeader>;

/// The frame with `sequence` from the frame service (header and colour bytes).
fn frame(frames: &Frames, sequence: u64) -> (FrameHeader, Vec<u8>) {
    let deadline = Instant::now() + NEXT;
    while Instant::now() < deadline {
        while let Some(s) = frames.receive().unwrap() {
            if s.user_header().sequence == sequence {
                let view = FrameView::new(s.user_header(), s.payload()).unwrap();
                return (*s.user_header(), view.rgb.to_vec());
            }
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    panic!("frame {sequence} never arrived");
}

/// Procedural room 3 at `w × h`.
fn small_sim(w: u32, h: u32) -> Simulator {
    let config = SimConfig::sized(w, h);
    Simulator::new(&SceneSource::Procedural(3), config, 0).unwrap()
}

/// The Rust `BridgeServer` serving room 3 at 64×48 in lock-step over `ipc` in a thread, as
/// `vantage sim` does; stopped (and its counters returned) by [`RustBridge::stop`] or on drop.
struct RustBridge {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<BridgeStats>>,
}

impl RustBridge {
    fn serve(prefix: &str) -> RustBridge {
        Self::serve_in(prefix, Mode::LockStep)
    }

    fn serve_in(prefix: &str, mode: Mode) -> RustBridge {
        let stop = Arc::new(AtomicBool::new(false));
        let (names, flag) = (ServiceNames::with_prefix(prefix), stop.clone());
        let thread = std::thread::spawn(move || {
            let config = BridgeConfig {
                mode,
                ..BridgeConfig::lock_step(names)
            };
            let mut server = BridgeServer::<ipc::Service>::new(small_sim(64, 48), config).unwrap();
            server.serve(&flag).unwrap();
            server.stats
        });
        RustBridge {
            stop,
            thread: Some(thread),
        }
    }

    fn stop(mut self) -> BridgeStats {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.take().unwrap().join().unwrap()
    }
}

impl Drop for RustBridge {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The Python bridge (the stand-in room) serving `prefix` in lock-step at `w × h` for at most
/// `max_seconds`, as a child process killed on drop.
fn python_lock_step(
    prefix: &str,
    (w, h): (u32, u32),
    max_seconds: u32,
) -> vantage_testkit::ChildGuard {
    let (w, h, max) = (w.to_string(), h.to_string(), max_seconds.to_string());
    let args = [
        "--lock-step",
        "--width",
        &w,
        "--height",
        &h,
        "--max-seconds",
        &max,
    ];
    spawn_python_bridge(prefix, &args)
}

fn conformance(prefix: &str, bridge: &str) {
    let names = ServiceNames::with_prefix(prefix);
    let node = NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .unwrap();
    let frames: Frames = subscriber(&open_frame_service(&node, &names.frames).unwrap()).unwrap();
    let mut control = SimControl::<ipc::Service>::new(&names).unwrap();

    // a new episode: its first frame answers no action and carries the new episode id
    let a = control.new_episode(3, FIRST).unwrap();
    let (first, _) = frame(&frames, a.first_frame);
    assert_eq!(
        (first.episode_id, first.answers_action),
        (a.episode_id, 0),
        "{bridge}"
    );
    // the same seed starts at the same pose, another seed elsewhere
    let b = control.new_episode(3, NEXT).unwrap();
    assert_eq!(b.episode_id, a.episode_id + 1, "{bridge}");
    let (second, _) = frame(&frames, b.first_frame);
    assert_eq!(
        second.world_from_camera, first.world_from_camera,
        "{bridge}"
    );
    let c = control.new_episode(4, NEXT).unwrap();
    let (third, third_rgb) = frame(&frames, c.first_frame);
    assert_ne!(third.world_from_camera, first.world_from_camera, "{bridge}");

    // the view at the agent's pose is its frame; nothing moves, no frame is published
    let view = control.render_at(third.world_from_camera, NEXT).unwrap();
    assert_eq!(
        view.header.world_from_camera, third.world_from_camera,
        "{bridge}"
    );
    assert_eq!(view.header.episode_id, c.episode_id, "{bridge}");
    let same = view
        .rgb
        .iter()
        .zip(&third_rgb)
        .filter(|(x, y)| x == y)
        .count();
    // the Python side renders from the f32 pose on the wire, its own frame from f64
    assert!(
        same as f64 >= 0.99 * third_rgb.len() as f64,
        "{bridge}: {same} of {} colour bytes agree",
        third_rgb.len()
    );
    assert!(view
        .depth_m
        .as_ref()
        .is_some_and(|d| d.iter().any(|&m| m > 0.0)));
    let turned = Pose::from_glam(
        third.world_from_camera.translation(),
        glam::Quat::from_rotation_y(1.2) * third.world_from_camera.rotation(),
    );
    let other = control.render_at(turned, NEXT).unwrap();
    assert_ne!(other.rgb, view.rgb, "{bridge}: another pose, another view");

    // views at seeded navigable poses: on the floor at camera height, the same seed the
    // same pose, the view what a camera there sees; the agent stays where it was
    let a = control.render_at_navigable(21, NEXT).unwrap();
    let b = control.render_at_navigable(21, NEXT).unwrap();
    let c2 = control.render_at_navigable(22, NEXT).unwrap();
    let (pa, pc) = (a.header.world_from_camera, c2.header.world_from_camera);
    assert_eq!(pa, b.header.world_from_camera, "{bridge}");
    assert_ne!(pa, pc, "{bridge}");
    for p in [pa, pc] {
        let height = p.translation_m[1] - third.world_from_camera.translation_m[1];
        assert!(
            height.abs() < 1e-4,
            "{bridge}: {p:?} is not at camera height"
        );
    }
    let there = control.render_at(pa, NEXT).unwrap();
    let agree = there.rgb.iter().zip(&a.rgb).filter(|(x, y)| x == y).count();
    assert!(
        agree as f64 >= 0.99 * a.rgb.len() as f64,
        "{bridge}: {agree} of {} colour bytes agree",
        a.rgb.len()
    );
    let again = control.render_at(third.world_from_camera, NEXT).unwrap();
    assert_eq!(again.rgb, view.rgb, "{bridge}: the agent did not move");
    // held-out views away from the start (the farthest draw where none is far enough)
    let held = control
        .held_out_views(3, 5, &third.world_from_camera, 1.0, NEXT)
        .unwrap();
    assert_eq!(held.len(), 3);
    for v in &held {
        let (p, s) = (v.header.world_from_camera, third.world_from_camera);
        let d = glam::Vec2::new(
            p.translation_m[0] - s.translation_m[0],
            p.translation_m[2] - s.translation_m[2],
        )
        .length();
        assert!(
            d >= 1.0,
            "{bridge}: a held-out view {d:.2} m from the start"
        );
    }
    assert!(
        frames.receive().unwrap().is_none(),
        "{bridge}: views go on the view service only"
    );

    // a bad pose is refused with the reason, and the bridge keeps serving
    let mut bad = third.world_from_camera;
    bad.rotation_xyzw = [0.0, 0.0, 0.0, 2.0];
    match control.render_at(bad, NEXT) {
        Err(ControlError::Refused { reason, .. }) => {
            assert!(reason.contains("unit quaternion"), "{bridge}: {reason}")
        }
        other => panic!("{bridge}: a non-unit quaternion was not refused: {other:?}"),
    }
    let d = control.new_episode(3, NEXT).unwrap();
    assert_eq!(d.episode_id, c.episode_id + 1, "{bridge}");
}

#[test]
fn the_rust_bridge_server_answers_control_requests() {
    let prefix = unique_prefix("control-rust");
    let server = RustBridge::serve(&prefix);
    conformance(&prefix, "rust");
    let stats = server.stop();
    // 4 episodes, 4 views at poses, 3 at navigable ones, 3 held-out draws (in room 3 each
    // first draw is over 1 m from the start)
    assert_eq!((stats.control, stats.control_refused), (14, 1), "{stats:?}");
}

#[test]
fn the_python_bridge_answers_control_requests() {
    let prefix = unique_prefix("control-python");
    let _bridge = python_lock_step(&prefix, (64, 48), 120);
    conformance(&prefix, "python");
}

/// A real-time bridge stamps a new episode's first frame (and views) with the monotonic
/// clock, as its other frames, so a live loop never sees a virtual-clock frame.
#[test]
fn a_real_time_bridge_stamps_new_episodes_with_the_monotonic_clock() {
    use vantage_sim_bridge::wire::{monotonic_ns, ClockDomain};
    let names = ServiceNames::with_prefix(&unique_prefix("control-real-time"));
    let mut server = BridgeServer::<local::Service>::new(
        small_sim(32, 24),
        BridgeConfig {
            names: names.clone(),
            mode: Mode::real_time_default(),
            with_depth: false,
        },
    )
    .unwrap();
    let node = NodeBuilder::new().create::<local::Service>().unwrap();
    let frames = subscriber(&open_frame_service(&node, &names.frames).unwrap()).unwrap();
    let views = subscriber(&open_frame_service(&node, &names.views).unwrap()).unwrap();
    server.new_episode(None, 3, monotonic_ns()).unwrap();
    let first = frames
        .receive()
        .unwrap()
        .expect("the episode's first frame");
    assert_eq!(
        first.user_header().clock_domain,
        ClockDomain::Monotonic as u32
    );
    server
        .publish_view(server.sim.pose(), monotonic_ns())
        .unwrap();
    let view = views.receive().unwrap().expect("the view");
    assert_eq!(
        view.user_header().clock_domain,
        ClockDomain::Monotonic as u32
    );
}

/// `vantage eval --external`: the loop captures through a bridge in another process and the
/// map is scored on its trajectory hold-out and on scene views the bridge draws at
/// navigable poses, for both bridges.
fn evaluates_against(prefix: &str, bridge: &str, (width, height): (u32, u32)) {
    use vantage_lab::eval::external::{evaluate_external, Timeouts};
    use vantage_lab::eval::{AgentSpec, ColmapSettings, EvalAgent, EvalRun, EvalSettings};
    let settings = EvalSettings {
        width,
        height,
        steps: 16,
        scene_views: 4,
        colmap: ColmapSettings {
            run: false,
            ..Default::default()
        },
        trace_every: 0,
        map: vantage_lab::eval::fit::MapBudget {
            iterations_per_step: 2,
            final_iterations: 30,
            ..Default::default()
        },
        ..EvalSettings::default()
    };
    let run = EvalRun {
        agent: EvalAgent::Onboard {
            spec: AgentSpec::Random,
            greedy: None,
        },
        scene: SceneSource::Procedural(3),
        seed: 5,
    };
    let r = evaluate_external(prefix, &run, &settings, Timeouts::default()).unwrap();
    assert_eq!(r.frames, 17, "{bridge}: the start frame and one per step");
    assert!(r.keyframes >= 1, "{bridge}: {r:?}");
    assert_eq!(r.scene.per_view.len(), 4, "{bridge}");
    assert_eq!(
        r.trajectory.per_view.len(),
        2,
        "{bridge}: frames 7 and 15 of 17 held out"
    );
    // 16 random steps see little of the scene views: the map must at least not paint
    // floaters into them (it scores within 0.5 dB of an empty map, or better)
    assert!(
        r.scene.psnr_db.is_finite() && r.scene.psnr_db >= r.empty_map_psnr_db - 0.5,
        "{bridge}: {r:?}"
    );
    // the same seed gives the same capture (lock-step, seeded agent and start)
    let again = evaluate_external(prefix, &run, &settings, Timeouts::default()).unwrap();
    assert_eq!(
        (again.keyframes, again.path_length_m, again.scene.psnr_db),
        (r.keyframes, r.path_length_m, r.scene.psnr_db),
        "{bridge}"
    );
    eprintln!("{bridge}: {r:?}");
}

#[test]
fn eval_runs_against_the_rust_bridge_server() {
    let prefix = unique_prefix("eval-external-rust");
    let server = RustBridge::serve(&prefix);
    evaluates_against(&prefix, "rust", (64, 48));
    eprintln!("server: {:?}", server.stop());
}

#[test]
fn eval_runs_against_the_python_bridge() {
    // the stand-in room's stripes give SIFT too little at 64×48 for a keyframe
    let prefix = unique_prefix("eval-external-python");
    let _bridge = python_lock_step(&prefix, (128, 96), 300);
    evaluates_against(&prefix, "python", (128, 96));
}

/// `vantage train --external`: a tiny run (one environment, two updates of 16 steps) on room
/// 3, embedded or against a bridge serving `prefix`.
fn tiny_training(prefix: Option<&str>, reward: &str, (width, height): (u32, u32)) -> TrainConfig {
    let mut c = TrainConfig {
        scenes: "procedural:3".into(),
        steps: 32,
        envs: 1,
        episode_steps: 16,
        width,
        height,
        seed: 7,
        checkpoint_every: 1,
        ..TrainConfig::default()
    };
    c.reward.mix = reward.into();
    c.net.obs_width = 16;
    c.net.obs_height = 16;
    c.ppo.minibatches = 2;
    c.external.prefixes = prefix.map(String::from).into_iter().collect();
    c
}

/// Opens and runs a training; its summary, or the error as the user reads it.
fn try_train(c: TrainConfig, out: &std::path::Path) -> Result<TrainSummary, String> {
    let mut t = Trainer::open(c, out, None, false).map_err(|e| e.to_string())?;
    t.run(&AtomicBool::new(false), &indicatif::ProgressBar::hidden())
        .map_err(|e| e.to_string())
}

fn train(c: TrainConfig, out: &std::path::Path) -> Vec<UpdateLog> {
    let summary = try_train(c, out).unwrap();
    assert_eq!((summary.updates, summary.steps), (2, 32), "{summary:?}");
    read_history(&out.join("log.jsonl"))
        .unwrap()
        .iter()
        .map(|h| h.without_timing())
        .collect()
}

#[test]
fn training_against_the_rust_bridge_matches_embedded_training() {
    let prefix = unique_prefix("train-external-rust");
    let server = RustBridge::serve(&prefix);
    let reward = "sift_keyframe+0.5*novelty";
    let (embedded, external) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let want = train(tiny_training(None, reward, (64, 48)), embedded.path());
    let got = train(
        tiny_training(Some(&prefix), reward, (64, 48)),
        external.path(),
    );
    // the same seeded starts, frames, samples and rewards, so the same updates: the loop and
    // the trainer cannot tell a bridge in another process from the embedded simulator
    assert_eq!(got, want);
    eprintln!("embedded and external: {want:?}");
    assert!(want.iter().all(|u| u.mean_return != 0.0), "{want:?}");
    let weights = |d: &tempfile::TempDir| std::fs::read(d.path().join("policy.safetensors"));
    assert!(weights(&embedded).unwrap() == weights(&external).unwrap());
    let meta = std::fs::read_to_string(external.path().join("policy.json")).unwrap();
    assert!(meta.contains(&format!("external:{prefix}")), "{meta}");
    let stats = server.stop();
    // two episodes, each reset through the control service, 16 decisions and the stop
    assert_eq!((stats.control, stats.control_refused), (2, 0), "{stats:?}");
    assert_eq!(stats.actions, 2 * 17, "{stats:?}");
}

#[test]
fn training_against_the_python_bridge_scores_psnr_on_its_views() {
    let prefix = unique_prefix("train-external-python");
    let _bridge = python_lock_step(&prefix, (128, 96), 300);
    let mut c = tiny_training(Some(&prefix), "sift_keyframe+psnr", (128, 96));
    c.episode_rewards.psnr_every = 1;
    c.episode_rewards.mapper_final_iterations = 30;
    c.bc.episodes = 1;
    c.bc.epochs = 1;
    let out = tempfile::tempdir().unwrap();
    let log = train(c, out.path());
    for u in &log {
        let db = u.psnr_db.expect("the psnr term ran on every update");
        let empty = u.psnr_empty_db.expect("and scored the empty map");
        // held-out poses are drawn ≥ 1 m from the start, so a 16-step capture may not have
        // seen them: the map must at least paint no floaters there (splats left where
        // nothing was seen score below the empty map's background)
        assert!(empty > 0.0 && db >= empty - 0.5, "{u:?}");
    }
    // behaviour cloning recorded the frontier explorer through the same bridge
    let bc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.path().join("bc.json")).unwrap())
            .unwrap();
    assert_eq!(bc["samples"], 16, "{bc}");
    eprintln!("python: {log:?}");
}

#[test]
fn training_without_a_bridge_names_the_service_and_the_commands() {
    let prefix = unique_prefix("train-external-nobody");
    let mut c = tiny_training(Some(&prefix), "progress", (64, 48));
    c.external.first_timeout_s = 0.3;
    let out = tempfile::tempdir().unwrap();
    let e = try_train(c, out.path()).unwrap_err();
    assert!(
        e.contains(&prefix) && e.contains("vantage sim") && e.contains("vantage_bridge"),
        "{e}"
    );
    assert!(
        !out.path().join("state.json").exists(),
        "no update, no checkpoint"
    );
    eprintln!("{e}");
}

#[test]
fn training_refuses_a_real_time_bridge() {
    let prefix = unique_prefix("train-external-live");
    let server = RustBridge::serve_in(&prefix, Mode::real_time_default());
    let out = tempfile::tempdir().unwrap();
    let c = tiny_training(Some(&prefix), "progress", (64, 48));
    let e = try_train(c, out.path()).unwrap_err();
    server.stop();
    assert!(
        e.contains("real time") && e.contains("--mode lock-step"),
        "{e}"
    );
}
