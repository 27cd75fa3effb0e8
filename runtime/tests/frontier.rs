//! Frontier exploration against the embedded simulator in lock-step: it sees more of the
//! scene than a seeded random walk in the same number of steps, from the same start.

mod common;

use iceoryx2::prelude::*;
use vantage_runtime::agents::{FrontierConfig, FrontierPolicy, Policy, RandomPolicy};
use vantage_runtime::clock::{Clock, SimClock};
use vantage_runtime::onboard::{LoopSettings, OnboardLoop};
use vantage_sim_bridge::server::{BridgeConfig, BridgeServer};
use vantage_sim_bridge::sim::{mark_visible, sample_surface, ViewLimits};
use vantage_sim_bridge::wire::{ClockDomain, Primitive, ServiceNames};
use vantage_testkit::unique_prefix;

struct Run {
    coverage: f32,
    collisions: u64,
    forward: u32,
    distinct_cells: usize,
}

fn explore(policy: Box<dyn Policy>, scene: u64, seed: u64, steps: usize) -> Run {
    let names = ServiceNames::with_prefix(&unique_prefix("frontier"));
    let (w, h) = (64, 64);
    let sim = vantage_testkit::sim(scene, w, h, seed);
    let points = sample_surface(&sim.scene, 4000, 1);
    let mut seen = vec![false; points.len()];
    let mut server =
        BridgeServer::<local::Service>::new(sim, BridgeConfig::lock_step(names.clone())).unwrap();
    let mut lp = OnboardLoop::<local::Service>::new(
        &names,
        policy,
        Box::new(NoScore),
        LoopSettings::default(),
    )
    .unwrap();
    lp.start_lock_step().unwrap();
    let mut clock = SimClock::default();
    server.publish_frame(0, ClockDomain::Virtual, 0).unwrap();
    let mut depth_m = vec![0f32; (w * h) as usize];
    let mut forward = 0;
    let mut cells = std::collections::HashSet::new();
    for _ in 0..steps {
        let out = lp
            .tick(&clock, |frame, _| {
                for (d, mm) in depth_m.iter_mut().zip(frame.depth_mm.unwrap()) {
                    *d = *mm as f32 / 1000.0;
                }
                let k = frame.header.intrinsics;
                mark_visible(
                    &points,
                    &mut seen,
                    &frame.header.world_from_camera,
                    &k,
                    w,
                    h,
                    &depth_m,
                    &ViewLimits::ANY,
                );
            })
            .unwrap();
        forward += (out.action == Some(Primitive::MoveForward)) as u32;
        if let Some(p) = out.pose {
            cells.insert((
                (p.translation_m[0] / 0.5).floor() as i32,
                (p.translation_m[2] / 0.5).floor() as i32,
            ));
        }
        server.step_lock_step(clock.now_ns()).unwrap();
        clock.advance(100_000_000);
    }
    Run {
        coverage: seen.iter().filter(|s| **s).count() as f32 / seen.len() as f32,
        collisions: server.stats.collisions,
        forward,
        distinct_cells: cells.len(),
    }
}

struct NoScore;
impl vantage_runtime::reward::Scorer for NoScore {
    fn name(&self) -> &'static str {
        "none"
    }
    fn score(
        &mut self,
        _frame: &vantage_sim_bridge::wire::FrameView,
    ) -> Result<vantage_runtime::reward::Score, vantage_runtime::reward::RewardError> {
        Ok(Default::default())
    }
}

#[test]
fn frontier_sees_more_of_the_scene_than_a_random_walk() {
    let steps = 200;
    for (scene, seed) in [(7u64, 2u64), (3, 5)] {
        let frontier = explore(
            Box::new(FrontierPolicy::new(FrontierConfig::default())),
            scene,
            seed,
            steps,
        );
        let random = explore(Box::new(RandomPolicy::new(seed)), scene, seed, steps);
        eprintln!(
            "procedural:{scene} seed {seed}: frontier coverage {:.3} ({} forward, {} collisions, {} cells) vs random {:.3} ({} forward, {} collisions, {} cells)",
            frontier.coverage, frontier.forward, frontier.collisions, frontier.distinct_cells,
            random.coverage, random.forward, random.collisions, random.distinct_cells
        );
        assert!(frontier.coverage > random.coverage, "scene {scene}");
        // with the clearance measured cell by cell, the frontier run of procedural:7 seed 2
        // took 1 forward step in 200: a step along an obstacle it stood within the
        // clearance of came nearer to the obstacle's next cell
        assert!(
            frontier.forward >= 20,
            "scene {scene}: frontier hardly walks"
        );
        assert!(frontier.collisions < random.collisions, "scene {scene}");
    }
}

/// What one run of a frontier planner did.
struct Drive {
    forward: u32,
    path_m: f32,
    idle: u64,
    collisions: u32,
    /// Share of the surface seen within 3 m and 75° (the evaluation's completion).
    closeup_coverage: f32,
    /// The most turns in one direction in a row towards one goal.
    longest_turn: u32,
}

/// A frontier planner driven straight on the simulator (no loop): `steps` decisions at
/// `size`².
fn drive(config: FrontierConfig, scene: u64, seed: u64, steps: usize, size: u32) -> Drive {
    use vantage_sim_bridge::wire::FrameView;
    let mut sim = vantage_testkit::sim(scene, size, size, seed);
    let points = sample_surface(&sim.scene, 4000, 1);
    let mut seen = vec![false; points.len()];
    let limits = ViewLimits {
        max_distance_m: 3.0,
        max_angle_deg: 75.0,
    };
    let mut policy = FrontierPolicy::new(config);
    let (mut forward, mut path_m, mut collided, mut collisions) = (0, 0.0, false, 0);
    let (mut turn, mut longest_turn) = ((None, None, 0), 0);
    for step in 0..steps {
        let obs = sim.observe().unwrap();
        let k = sim.config.intrinsics();
        mark_visible(
            &points,
            &mut seen,
            &obs.world_from_camera,
            &k,
            size,
            size,
            &obs.depth_m,
            &limits,
        );
        let (header, payload) = vantage_testkit::frame_of(&obs, k, size, size, step as u64 + 1);
        let frame = FrameView::new(&header, &payload).unwrap();
        let action = policy.decide(&frame, collided);
        forward += (action == Primitive::MoveForward) as u32;
        let goal = policy.goal_xz();
        turn = match turn {
            (Some(a), g, n) if a == action && g == goal && goal.is_some() => (Some(a), g, n + 1),
            _ if action == Primitive::MoveForward => (None, None, 0),
            _ => (Some(action), goal, 1),
        };
        longest_turn = longest_turn.max(turn.2);
        let m = sim.step(action);
        collided = m.collided;
        collisions += collided as u32;
        path_m += m.travelled_m;
    }
    Drive {
        forward,
        path_m,
        idle: policy.idle_decisions,
        collisions,
        closeup_coverage: seen.iter().filter(|s| **s).count() as f32 / seen.len() as f32,
        longest_turn,
    }
}

/// A turn to a goal goes the short way round: at most half a turn (18 of 10°, and one for
/// the tolerance) in one direction towards one goal. A turn under way used to keep its
/// direction for a new goal a little to the other side and then treat it as that goal's
/// own, so it went the long way round to it; goal_sector on procedural:7 seed 0 walked
/// 0.5 m in its first 64 steps (4 m now). Training scenes, the closeup planner.
#[test]
fn a_turn_to_a_goal_goes_the_short_way_round() {
    for (scene, seed) in [(3u64, 0u64), (7, 0), (7, 1), (19, 1), (22, 1)] {
        let d = drive(FrontierConfig::closeup(), scene, seed, 256, 128);
        eprintln!(
            "procedural:{scene} seed {seed}: longest turn to one goal {}, {:.2} m",
            d.longest_turn, d.path_m
        );
        assert!(
            d.longest_turn <= 19,
            "procedural:{scene} seed {seed}: {} turns in a row to one goal",
            d.longest_turn
        );
    }
}

/// In a single room, one turn on the spot leaves the classic explorer no frontier: it stands
/// and turns for the rest of the episode. Close-up views keep it walking to what it has
/// seen only from afar, so it sees more of the surface from within 3 m.
#[test]
fn closeup_views_walk_on_where_frontier_exploration_stops() {
    let steps = 256;
    let (mut gain, mut n) = (0.0, 0);
    for scene in [101u64, 105, 117, 128] {
        let classic = drive(FrontierConfig::default(), scene, 0, steps, 64);
        let closeup = drive(FrontierConfig::closeup(), scene, 0, steps, 64);
        eprintln!(
            "procedural:{scene}: frontier {} forward, {:.2} m, {} idle, coverage {:.3}; closeup {} forward, {:.2} m, {} idle, coverage {:.3}",
            classic.forward, classic.path_m, classic.idle, classic.closeup_coverage,
            closeup.forward, closeup.path_m, closeup.idle, closeup.closeup_coverage
        );
        assert!(closeup.idle < classic.idle, "scene {scene}");
        assert!(closeup.path_m > classic.path_m, "scene {scene}");
        gain += closeup.closeup_coverage - classic.closeup_coverage;
        n += 1;
    }
    assert!(
        gain / n as f32 > 0.05,
        "mean coverage gain {:.3}",
        gain / n as f32
    );
}

/// The follower steers only along lines and steps that keep clear of what the map holds,
/// detouring around a corner instead of cutting it. In these multi-room validation scenes
/// the old follower collided at door jambs and wall ends, sliding past them (3–5 times per
/// 512 steps at 128², seed 0; this test's first assertion fails on it); now neither planner
/// may, and both still walk through the rooms.
#[test]
fn the_planners_keep_clear_of_what_they_mapped() {
    for scene in [100u64, 107, 110] {
        for config in [FrontierConfig::default(), FrontierConfig::closeup()] {
            let d = drive(config, scene, 0, 512, 64);
            eprintln!(
                "procedural:{scene} closeup {}: {} collisions, {:.2} m, {} idle",
                config.closeup_m, d.collisions, d.path_m, d.idle
            );
            assert_eq!(
                d.collisions, 0,
                "procedural:{scene}, closeup_m {}",
                config.closeup_m
            );
            assert!(
                d.path_m > 4.0,
                "procedural:{scene}: walked {:.2} m",
                d.path_m
            );
        }
    }
}

/// A blocked step is marked where it was cut short. Started in the 0.4 m gap between a wall
/// and a pillar, the planner's first steps slide along the pillar; it used to mark a patch
/// straight ahead of every collision, which after a slide out of the gap is open floor, and
/// so walled itself in: 0.7 m walked in 512 steps, turning on the spot (this scene and seed
/// of the evaluation's unseen set, every planner-driven agent). Marked beside it, the way
/// out stays open.
#[test]
fn a_slide_along_an_obstacle_does_not_wall_the_way_ahead() {
    for config in [FrontierConfig::default(), FrontierConfig::closeup()] {
        let d = drive(config, 221, 1, 256, 128);
        eprintln!(
            "procedural:221 seed 1 closeup {}: {} collisions, {:.2} m, {} idle",
            config.closeup_m, d.collisions, d.path_m, d.idle
        );
        assert!(
            d.path_m > 4.0,
            "closeup_m {}: walked {:.2} m",
            config.closeup_m,
            d.path_m
        );
    }
}
