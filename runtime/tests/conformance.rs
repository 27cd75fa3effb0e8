//! Contracts every implementation keeps, each written once and run over all of them (as
//! iceoryx2's conformance suites are): every per-step scorer, every agent, every keyframe
//! sink. A new scorer, agent or sink joins by being added to `scorers()`, `agents()` or
//! `sinks()`. (That no tick allocates, for every agent and scorer, is `alloc_free_tick.rs`:
//! it needs its own counting allocator.)

mod common;

use common::{frame_of, sim, FakeCamera};
use iceoryx2::prelude::*;
use std::sync::{Arc, Barrier};
use vantage_policy::{ActionSet, Arch};
use vantage_recon::mapper::MapperConfig;
use vantage_runtime::agents::learned::{Choice, LearnedPolicy};
use vantage_runtime::agents::{AgentOptions, AgentSpec, Policy};
use vantage_runtime::clock::SimClock;
use vantage_runtime::config::RewardConfig;
use vantage_runtime::keyframes::consumer::{KeyframeSink, MapperThread, PoseLog};
use vantage_runtime::keyframes::splat::SplatMapperSink;
use vantage_runtime::onboard::{LoopSettings, OnboardLoop};
use vantage_runtime::reward::sift::SiftBackend;
use vantage_runtime::reward::{Score, Scorer};
use vantage_sim_bridge::sim::agent::camera_pose;
use vantage_sim_bridge::wire::*;
use vantage_testkit::unique_prefix;

/// Every per-step scorer: each term alone, and a weighted, normalised mix of all of them;
/// the SIFT ones with each SIFT engine.
fn scorers() -> Vec<(String, Box<dyn Scorer>)> {
    let mut out = Vec::new();
    for engine in [SiftBackend::OpenCv, SiftBackend::Native] {
        for mix in [
            "sift_keyframe",
            "sift_matches",
            "novelty",
            "progress",
            "surface",
            "sift_keyframe+0.5*novelty+sift_matches+progress+surface",
        ] {
            if engine == SiftBackend::Native && !mix.contains("sift") {
                continue;
            }
            let mut config = RewardConfig {
                mix: mix.to_string(),
                episode_steps: if mix.contains('+') { 128 } else { 0 },
                ..RewardConfig::default()
            };
            config.sift.engine = engine;
            let label = if mix.contains("sift") {
                format!("{mix} ({engine} SIFT)")
            } else {
                mix.to_string()
            };
            out.push((label, config.make_scorer().unwrap()));
        }
    }
    out
}

/// Every agent, with the same seed: random, scripted, frontier, and a learned network
/// (untrained weights, greedy) with each action set (the planner's with the seen channel, the
/// goal sectors' with the map too).
fn agents() -> Vec<(&'static str, Box<dyn Policy>)> {
    let o = AgentOptions {
        seed: 5,
        ..AgentOptions::default()
    };
    let learned = |actions, seen| -> Box<dyn Policy> {
        let goal_sector = actions == ActionSet::GoalSector;
        let mut arch = Arch {
            actions,
            decide_every: if goal_sector { 4 } else { 1 },
            ..Arch::default()
        };
        arch.obs.seen = seen;
        arch.obs.map = goal_sector;
        let params = vantage_policy::init::initial_values(&arch, 3);
        Box::new(LearnedPolicy::new(arch, params, Choice::Greedy, 5).unwrap())
    };
    vec![
        ("random", AgentSpec::Random.make(&o).unwrap()),
        ("scripted", AgentSpec::Scripted.make(&o).unwrap()),
        ("frontier", AgentSpec::Frontier.make(&o).unwrap()),
        ("closeup", AgentSpec::Closeup.make(&o).unwrap()),
        ("learned", learned(ActionSet::Motions, false)),
        (
            "learned planner_or_turn, seen channel",
            learned(ActionSet::PlannerOrTurn, true),
        ),
        (
            "learned goal_sector every 4 frames, seen and map channels",
            learned(ActionSet::GoalSector, true),
        ),
    ]
}

/// Frames of procedural room `scene` along a seeded walk (a turn or a step each), in
/// episode `episode`, sequence numbers from `first`.
fn walk(scene: u64, episode: u64, first: u64, n: usize) -> Vec<(FrameHeader, Vec<u8>)> {
    let s = sim(scene, scene, 64);
    let k = s.config.intrinsics();
    let start = s.observe().unwrap().world_from_camera.translation();
    (0..n)
        .map(|i| {
            let yaw = s.agent.yaw_rad + (i as f32) * 15f32.to_radians();
            let along = glam::Vec3::new(yaw.sin(), 0.0, -yaw.cos()) * 0.05 * i as f32;
            let obs = s.render_at(&camera_pose(start + along, yaw)).unwrap();
            let (mut h, p) = frame_of(&obs, k, 64, 64, first + i as u64);
            h.episode_id = episode;
            (h, p)
        })
        .collect()
}

fn score_all(scorer: &mut dyn Scorer, frames: &[(FrameHeader, Vec<u8>)]) -> Vec<Score> {
    frames
        .iter()
        .map(|(h, p)| scorer.score(&FrameView::new(h, p).unwrap()).unwrap())
        .collect()
}

#[test]
fn every_scorer_scores_textureless_frames_zero_without_error() {
    let s = sim(7, 1, 64);
    let k = s.config.intrinsics();
    let mut obs = s.observe().unwrap();
    for (name, mut scorer) in scorers() {
        for value in [0u8, 255, 128] {
            scorer.reset();
            obs.rgb.fill(value);
            for i in 0..4u64 {
                let (h, p) = frame_of(&obs, k, 64, 64, i + 1);
                let score = scorer.score(&FrameView::new(&h, &p).unwrap());
                let score = score.unwrap_or_else(|e| panic!("{name} on value {value}: {e}"));
                assert!(!score.keyframe, "{name}: a flat frame is no keyframe");
                assert!(score.reward.is_finite(), "{name}: {score:?}");
                // the first frame of an episode may be novel (nothing is stored yet); the
                // same flat view again earns nothing, from any scorer
                if i > 0 {
                    assert_eq!(score.reward, 0.0, "{name}, value {value}, frame {i}");
                }
            }
        }
    }
}

#[test]
fn every_scorer_forgets_the_episode_on_reset() {
    // two copies of each scorer see different first episodes (other rooms, other walks),
    // are reset, then see the same second episode: their scores must agree exactly
    let a = walk(3, 1, 1, 12);
    let b = walk(5, 1, 1, 12);
    let second = walk(7, 2, 13, 12);
    for ((name, mut x), (_, mut y)) in scorers().into_iter().zip(scorers()) {
        score_all(x.as_mut(), &a);
        score_all(y.as_mut(), &b);
        x.reset();
        y.reset();
        let (sx, sy) = (
            score_all(x.as_mut(), &second),
            score_all(y.as_mut(), &second),
        );
        assert_eq!(sx, sy, "{name} still remembers the first episode");
        // and the second episode is scored as a fresh scorer scores it
        let (_, mut fresh) = scorers().into_iter().find(|(n, _)| *n == name).unwrap();
        assert_eq!(score_all(fresh.as_mut(), &second), sx, "{name}");
    }
}

#[test]
fn every_agent_forgets_the_episode_at_an_episode_change() {
    // agents see an episode change in the frames themselves (a new episode id): two copies
    // fed different first episodes decide alike in the second
    let a = walk(3, 1, 1, 16);
    let b = walk(5, 1, 1, 16);
    let second = walk(7, 2, 17, 16);
    let decide = |agent: &mut dyn Policy, frames: &[(FrameHeader, Vec<u8>)]| -> Vec<Primitive> {
        frames
            .iter()
            .map(|(h, p)| agent.decide(&FrameView::new(h, p).unwrap(), false))
            .collect()
    };
    for ((name, mut x), (_, mut y)) in agents().into_iter().zip(agents()) {
        let first_x = decide(x.as_mut(), &a);
        decide(y.as_mut(), &b);
        let (dx, dy) = (decide(x.as_mut(), &second), decide(y.as_mut(), &second));
        assert_eq!(dx, dy, "{name} carries the first episode into the second");
        assert_eq!(first_x.len(), 16);
    }
}

/// A sink that blocks on its first keyframe until the test releases it: the harshest
/// consumer a loop can have.
struct Blocked {
    gate: Arc<Barrier>,
    waited: bool,
}

impl KeyframeSink for Blocked {
    fn name(&self) -> &'static str {
        "blocked"
    }
    fn insert(&mut self, _: &KeyframeHeader, _: &FrameView) {
        if !self.waited {
            self.waited = true;
            self.gate.wait();
        }
    }
    fn as_any(&self) -> &dyn std::any::Any {
        self
    }
    fn as_any_mut(&mut self) -> &mut dyn std::any::Any {
        self
    }
}

/// Every keyframe sink of the runtime, and one that blocks.
fn sinks(gate: &Arc<Barrier>) -> Vec<Box<dyn KeyframeSink>> {
    let map = MapperConfig {
        capacity: 2_000,
        iterations_per_keyframe: 1,
        ..MapperConfig::default()
    };
    vec![
        Box::new(PoseLog::default()),
        Box::new(SplatMapperSink::new(map, 1)),
        Box::new(Blocked {
            gate: gate.clone(),
            waited: false,
        }),
    ]
}

#[test]
fn every_keyframe_sink_takes_a_burst_of_1000_without_blocking_the_loop() {
    const BURST: u64 = 1000;
    const BUFFER: usize = 8;
    let gate = Arc::new(Barrier::new(2));
    for sink in sinks(&gate) {
        let name = sink.name();
        let blocking = name == "blocked";
        let names = ServiceNames::with_prefix(&unique_prefix("sink-burst"));
        let mapper = MapperThread::spawn::<local::Service>(&names, BUFFER, sink).unwrap();
        let mut lp = OnboardLoop::<local::Service>::new(
            &names,
            Box::new(vantage_runtime::agents::RandomPolicy::new(1)),
            Box::new(common::EveryFrame),
            LoopSettings::default(),
        )
        .unwrap();
        lp.start_lock_step().unwrap();
        let mut cam = FakeCamera::<local::Service>::new(&names, 32, 32);
        let clock = SimClock::default();
        for i in 0..BURST {
            cam.publish(cam.header(i, i as f32 * 0.01));
            // a tick returns whatever the sink does (the blocked one holds its thread
            // until every tick below is done)
            lp.tick(&clock, |_, _| {}).unwrap();
        }
        assert_eq!(lp.counters.keyframes, BURST, "{name}");
        assert_eq!(lp.counters.keyframe_publish_failures, 0, "{name}");
        if blocking {
            gate.wait(); // the loop finished its burst while the sink was stuck
        }
        let (stats, _) = mapper.finish().unwrap();
        assert_eq!(
            stats.received + stats.dropped,
            BURST,
            "{name}: every keyframe is either taken or counted as dropped: {stats:?}"
        );
        assert_eq!(stats.rejected, 0, "{name}");
        if blocking {
            // stuck on the first, it then finds only the newest BUFFER queued
            assert!(stats.dropped >= BURST - BUFFER as u64 - 1, "{stats:?}");
        }
    }
}
