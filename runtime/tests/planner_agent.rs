//! The learned agent with the `planner_or_turn` action set: its first output is the step of
//! the frontier planner with close-up views, its others turn. A network that always takes
//! the first output drives exactly as the `closeup` agent does; one that always turns never
//! collides.

mod common;

use common::{frame_of, sim};
use vantage_policy::{ActionSet, Arch};
use vantage_runtime::agents::frontier::{FrontierConfig, FrontierPolicy};
use vantage_runtime::agents::learned::{Choice, LearnedPolicy};
use vantage_runtime::agents::Policy;
use vantage_sim_bridge::wire::{FrameHeader, FrameView, Primitive};

/// A network whose policy head ignores its input and prefers output `action`.
fn always(action: usize) -> LearnedPolicy {
    let arch = Arch {
        actions: ActionSet::PlannerOrTurn,
        obs: vantage_policy::ObsSpec {
            width: 32,
            height: 32,
            depth: true,
            seen: false,
            episode_steps: 96,
        },
        ..Arch::default()
    };
    let mut params = vantage_policy::init::initial_values(&arch, 2);
    for (shape, p) in arch.params().iter().zip(params.iter_mut()) {
        match shape.name.as_str() {
            "policy.weight" => p.fill(0.0),
            "policy.bias" => p[action] = 10.0,
            _ => {}
        }
    }
    LearnedPolicy::new(arch, params, Choice::Greedy, 1).unwrap()
}

/// The primitives an agent takes over `steps` closed-loop steps in procedural room `scene`,
/// and the collisions.
fn drive(agent: &mut dyn Policy, scene: u64, steps: usize) -> (Vec<Primitive>, u32) {
    let mut s = sim(scene, 3, 64);
    let k = s.config.intrinsics();
    let (mut taken, mut collisions, mut collided) = (Vec::new(), 0, false);
    for i in 0..steps {
        let obs = s.observe().unwrap();
        let (h, p) = frame_of(&obs, k, 64, 64, i as u64 + 1);
        let primitive = agent.decide(&FrameView::new(&h, &p).unwrap(), collided);
        collided = s.step(primitive).collided;
        collisions += collided as u32;
        taken.push(primitive);
    }
    (taken, collisions)
}

#[test]
fn taking_the_planner_output_drives_as_the_closeup_agent_does() {
    for scene in [3u64, 8] {
        let (frontier, frontier_collisions) = drive(
            &mut FrontierPolicy::new(FrontierConfig::closeup()),
            scene,
            96,
        );
        let (learned, learned_collisions) = drive(&mut always(0), scene, 96);
        let forward = frontier
            .iter()
            .filter(|&&p| p == Primitive::MoveForward)
            .count();
        // the comparison means something only if the explorer walks, not only turns
        assert!(
            forward >= 5,
            "procedural:{scene}: the explorer walks ({forward} steps)"
        );
        assert_eq!(learned, frontier, "procedural:{scene}");
        assert_eq!(learned_collisions, frontier_collisions);
    }
}

#[test]
fn taking_the_turn_outputs_never_moves_or_collides() {
    let (left, collisions) = drive(&mut always(1), 3, 40);
    assert!(left.iter().all(|&p| p == Primitive::TurnLeft));
    assert_eq!(collisions, 0);
    let (right, _) = drive(&mut always(2), 3, 40);
    assert!(right.iter().all(|&p| p == Primitive::TurnRight));
}

/// The seen channel of the network's input after deciding on `frame`.
fn seen_channel(agent: &mut LearnedPolicy, frame: &(FrameHeader, Vec<u8>)) -> Vec<f32> {
    agent.decide(&FrameView::new(&frame.0, &frame.1).unwrap(), false);
    let spec = agent.arch().obs;
    let plane = (spec.width * spec.height) as usize;
    let obs = agent.observation();
    obs[obs.len() - plane..].to_vec()
}

#[test]
fn the_seen_channel_remembers_what_the_episode_looked_at() {
    let mut agent = always(1);
    let arch = Arch {
        obs: vantage_policy::ObsSpec {
            seen: true,
            ..agent.arch().obs
        },
        ..agent.arch().clone()
    };
    assert_eq!(arch.obs.channels(), 5);
    let params = vantage_policy::init::initial_values(&arch, 2);
    agent = LearnedPolicy::new(arch, params, Choice::Greedy, 1).unwrap();
    let s = sim(7, 2, 64);
    let k = s.config.intrinsics();
    let start = s.observe().unwrap();
    let behind = s
        .render_at(&vantage_sim_bridge::sim::agent::camera_pose(
            start.world_from_camera.translation(),
            std::f32::consts::PI
                + vantage_runtime::agents::frontier::yaw_of(
                    (start.world_from_camera.rotation() * glam::Vec3::Z).x,
                    (start.world_from_camera.rotation() * glam::Vec3::Z).z,
                ),
        ))
        .unwrap();
    let mean = |v: &[f32]| v.iter().sum::<f32>() / v.len() as f32;
    let frame = |o, seq, episode| {
        let (mut h, p) = frame_of(o, k, 64, 64, seq);
        h.episode_id = episode;
        (h, p)
    };
    let first = seen_channel(&mut agent, &frame(&start, 1, 1));
    let again = seen_channel(&mut agent, &frame(&start, 2, 1));
    let turned = seen_channel(&mut agent, &frame(&behind, 3, 1));
    let next_episode = seen_channel(&mut agent, &frame(&start, 4, 2));
    println!(
        "seen: first {:.2}, again {:.2}, turned around {:.2}, next episode {:.2}",
        mean(&first),
        mean(&again),
        mean(&turned),
        mean(&next_episode)
    );
    assert!(again.iter().all(|&x| x == 1.0), "the same view is all seen");
    assert!(mean(&first) < 0.6, "a first view is mostly new: {first:?}");
    assert!(mean(&turned) < 0.6, "the view behind is mostly new");
    assert_eq!(
        first, next_episode,
        "a new episode starts with nothing seen"
    );
}
