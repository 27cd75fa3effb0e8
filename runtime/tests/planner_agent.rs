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

/// A greedy network of `arch` whose policy head ignores its input and prefers `action`.
fn preferring(arch: Arch, action: usize) -> LearnedPolicy {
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

/// A `planner_or_turn` network that prefers output `action`.
fn always(action: usize) -> LearnedPolicy {
    let arch = Arch {
        actions: ActionSet::PlannerOrTurn,
        obs: vantage_policy::ObsSpec {
            width: 32,
            height: 32,
            depth: true,
            seen: false,
            map: false,
            episode_steps: 96,
        },
        ..Arch::default()
    };
    preferring(arch, action)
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
            map: false,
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

/// A `goal_sector` network with the map channels, deciding every `every` frames, whose
/// policy head ignores its input and prefers sector `action` (0 ahead, 1 left, 2 right).
fn sector_agent(action: usize, every: u32) -> LearnedPolicy {
    let arch = Arch {
        actions: ActionSet::GoalSector,
        decide_every: every,
        obs: vantage_policy::ObsSpec {
            width: 32,
            height: 32,
            depth: true,
            seen: true,
            map: true,
            episode_steps: 96,
        },
        ..Arch::default()
    };
    assert_eq!(arch.obs.channels(), 8);
    preferring(arch, action)
}

#[test]
fn a_goal_sector_network_decides_every_k_frames_or_after_the_turn_and_its_sector_steers() {
    let (mut s, steps) = (sim(3, 3, 64), 96);
    let k = s.config.intrinsics();
    let mut agent = sector_agent(1, 8);
    let (mut decided_at, mut collided) = (Vec::new(), false);
    for i in 0..steps {
        let obs = s.observe().unwrap();
        let (h, p) = frame_of(&obs, k, 64, 64, i as u64 + 1);
        let primitive = agent.decide(&FrameView::new(&h, &p).unwrap(), collided);
        if agent.take_decision().is_some() {
            decided_at.push(i);
        }
        collided = s.step(primitive).collided;
    }
    // the first frame decides; then every 8 frames, or up to 3 × 8 while the planner is
    // still turning to the last decision's goal (always "left" keeps it turning)
    let gaps: Vec<usize> = decided_at.windows(2).map(|w| w[1] - w[0]).collect();
    println!("decisions at {decided_at:?}");
    assert_eq!(decided_at[0], 0);
    assert!(
        gaps.iter().all(|g| (8..=24).contains(g)),
        "a decision every 8 to 24 frames: {gaps:?}"
    );
    assert!(
        gaps.iter().any(|&g| g > 8),
        "no decision waited for a turn: {gaps:?}"
    );
    // always ahead walks; always left (or right) of wherever it faces turns on the spot
    let mut paths = Vec::new();
    for action in 0..3 {
        let (taken, collisions) = drive(&mut sector_agent(action, 8), 3, steps);
        let count = |q| taken.iter().filter(|&&p| p == q).count();
        let (forward, left) = (count(Primitive::MoveForward), count(Primitive::TurnLeft));
        println!("sector {action}: {forward} forward, {left} left, {collisions} collisions");
        assert_eq!(collisions, 0, "sector {action}: the planner keeps clear");
        paths.push((forward, left, count(Primitive::TurnRight)));
    }
    assert!(paths[0].0 >= 10, "ahead: the planner walks");
    assert!(
        paths[1].1 > paths[1].2 && paths[2].2 > paths[2].1,
        "left turns left, right right"
    );
}

#[test]
fn a_chosen_sector_holds_the_goal_or_the_planner_turns_to_it() {
    use vantage_runtime::agents::frontier::{yaw_of, Sector};
    let mut s = sim(7, 2, 64);
    let k = s.config.intrinsics();
    let obs = s.observe().unwrap();
    let forward = obs.world_from_camera.rotation() * glam::Vec3::Z;
    let at = obs.world_from_camera.translation();
    let heading = yaw_of(forward.x, forward.z);
    let (h, p) = frame_of(&obs, k, 64, 64, 1);
    let frame = FrameView::new(&h, &p).unwrap();
    // from the first view only what lies ahead is known: ahead has a goal; left and right
    // have none yet, so the planner turns to them
    let mut planners = Vec::new();
    for (choice, expected) in [
        (0, None),
        (1, Some(Primitive::TurnLeft)),
        (2, Some(Primitive::TurnRight)),
    ] {
        let mut planner = FrontierPolicy::new(FrontierConfig::closeup());
        let sector = Sector::of_choice(heading, choice);
        planner.set_sector(Some(sector), &frame);
        let primitive = planner.decide(&frame, false);
        println!(
            "sector {choice}: {primitive:?}, goal {:?}",
            planner.goal_xz()
        );
        match expected {
            None => {
                let (x, z) = planner
                    .goal_xz()
                    .expect("a first view leaves frontiers ahead");
                assert!(sector.holds(x - at.x, z - at.z), "the goal lies ahead");
            }
            Some(turn) => {
                assert_eq!(primitive, turn, "sector {choice}: turns to face it");
                assert_eq!(planner.goal_xz(), None);
            }
        }
        planners.push((planner, sector));
    }
    // the left one, turning to its sector (world-fixed since the decision), finds a goal
    // there (facing it with none left, it may take the nearest elsewhere)
    let (planner, sector) = &mut planners[1];
    let (mut on_the_left, mut primitive) = (0, Primitive::TurnLeft);
    for seq in 2..22 {
        s.step(primitive);
        let obs = s.observe().unwrap();
        let (h, p) = frame_of(&obs, k, 64, 64, seq);
        primitive = planner.decide(&FrameView::new(&h, &p).unwrap(), false);
        let at = obs.world_from_camera.translation();
        if let Some((x, z)) = planner.goal_xz() {
            on_the_left += sector.holds(x - at.x, z - at.z) as u32;
        }
    }
    assert!(on_the_left > 0, "turned left, a goal on the left");
}

#[test]
fn the_map_channels_turn_with_the_agent() {
    use vantage_policy::MAP_CELL_M;
    use vantage_policy::MAP_CHANNELS;
    use vantage_runtime::agents::frontier::yaw_of;
    let s = sim(7, 2, 64);
    let k = s.config.intrinsics();
    let start = s.observe().unwrap();
    let forward = start.world_from_camera.rotation() * glam::Vec3::Z;
    let behind = s
        .render_at(&vantage_sim_bridge::sim::agent::camera_pose(
            start.world_from_camera.translation(),
            std::f32::consts::PI + yaw_of(forward.x, forward.z),
        ))
        .unwrap();
    let mut planner = FrontierPolicy::new(FrontierConfig::closeup());
    let (side, plane) = (32usize, 32 * 32);
    let mut map = vec![0f32; MAP_CHANNELS * plane];
    let (h, p) = frame_of(&start, k, 64, 64, 1);
    let first = FrameView::new(&h, &p).unwrap();
    planner.egocentric_map(&first, MAP_CELL_M, side, side, &mut map);
    assert!(
        map.iter().all(|&v| v == 0.0),
        "nothing known before the first frame"
    );
    planner.decide(&first, false);
    // the known floor's mass in the half ahead (rows 0..16) and the half behind
    let halves = |map: &[f32]| {
        let free = &map[plane..2 * plane];
        (
            free[..plane / 2].iter().sum::<f32>(),
            free[plane / 2..].iter().sum::<f32>(),
        )
    };
    planner.egocentric_map(&first, MAP_CELL_M, side, side, &mut map);
    let (ahead, back) = halves(&map);
    let obstacles: f32 = map[..plane].iter().sum();
    let wanted: f32 = map[2 * plane..].iter().sum();
    println!("facing the first view: floor ahead {ahead:.1}, behind {back:.1}, obstacles {obstacles:.1}, unseen surface {wanted:.1}");
    assert!(
        ahead > 4.0 * back.max(1.0),
        "what the camera saw lies ahead"
    );
    assert!(obstacles > 1.0 && wanted > 0.0 && wanted <= obstacles);
    // the same grid from the pose turned around: the known floor is now behind
    let (h, p) = frame_of(&behind, k, 64, 64, 2);
    let turned = FrameView::new(&h, &p).unwrap();
    planner.egocentric_map(&turned, MAP_CELL_M, side, side, &mut map);
    let (ahead_turned, back_turned) = halves(&map);
    println!("turned around: floor ahead {ahead_turned:.1}, behind {back_turned:.1}");
    assert!(
        (back_turned - ahead).abs() < 0.1 * ahead && (ahead_turned - back).abs() <= 0.1 * ahead
    );
}
