//! The learned agent with the `planner_or_turn` action set: its first output is the frontier
//! planner's step, its others turn. A network that always takes the first output drives
//! exactly as the frontier explorer does; one that always turns never collides.

mod common;

use common::{frame_of, sim};
use vantage_policy::{ActionSet, Arch};
use vantage_runtime::agents::frontier::{FrontierConfig, FrontierPolicy};
use vantage_runtime::agents::learned::{Choice, LearnedPolicy};
use vantage_runtime::agents::Policy;
use vantage_sim_bridge::wire::{FrameView, Primitive};

/// A network whose policy head ignores its input and prefers output `action`.
fn always(action: usize) -> LearnedPolicy {
    let arch = Arch {
        actions: ActionSet::PlannerOrTurn,
        obs: vantage_policy::ObsSpec {
            width: 32,
            height: 32,
            depth: true,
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
fn taking_the_planner_output_drives_as_the_frontier_explorer_does() {
    for scene in [3u64, 8] {
        let (frontier, frontier_collisions) = drive(
            &mut FrontierPolicy::new(FrontierConfig::default()),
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
