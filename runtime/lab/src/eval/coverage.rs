//! The evaluation's upper bound: a privileged coverage planner that knows the scene's free
//! space (no robot does). It tours viewpoints laid over every room — the best-cleared free
//! cell of each `site_spacing_m` square — nearest first by path length, turns a full circle
//! at each, and walks between them on paths that keep clear of walls. It acts through the
//! same primitives, collisions and step budget as every other agent, so the table shows
//! where an agent sits between it and random.
//!
//! Allocation-free per decision: the grids, the heap and the path fields are sized in
//! [`CoveragePolicy::new`]; a new goal costs two Dijkstra passes over the free cells.

use glam::{Quat, Vec2, Vec3};
use std::cmp::Reverse;
use std::collections::BinaryHeap;
use vantage_runtime::agents::frontier::{heading_error, turn_towards};
use vantage_runtime::agents::Policy;
use vantage_sim_bridge::sim::agent::AgentConfig;
use vantage_sim_bridge::sim::navmesh::{FreeSpace, CELL_M};
use vantage_sim_bridge::wire::{FrameView, PoseQuality, Primitive};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CoverageConfig {
    /// One viewpoint per square of this side (where the square has free floor), metres.
    pub site_spacing_m: f32,
    /// Paths pay extra for passing nearer than this to an obstacle (beyond the agent's
    /// radius, which the free space already keeps), metres.
    pub comfort_m: f32,
    /// A viewpoint is reached within this distance, metres.
    pub reach_m: f32,
    /// The follower steers to the path cell this far ahead, metres.
    pub lookahead_m: f32,
}

impl Default for CoverageConfig {
    fn default() -> Self {
        CoverageConfig {
            site_spacing_m: 1.75,
            comfort_m: 0.3,
            reach_m: 0.2,
            lookahead_m: 0.4,
        }
    }
}

const FAR: u32 = u32::MAX;

pub struct CoveragePolicy {
    config: CoverageConfig,
    free: FreeSpace,
    /// Per cell: extra path cost for being near an obstacle.
    penalty: Vec<u32>,
    /// Viewpoint cells, and which were visited this episode.
    sites: Vec<usize>,
    visited: Vec<bool>,
    goal: Option<usize>,
    /// Path cost from each cell to the goal (descended to follow the path).
    to_goal: Vec<u32>,
    scratch: Vec<u32>,
    heap: BinaryHeap<Reverse<(u32, u32)>>,
    turns_per_circle: u32,
    turns_left: u32,
    /// Turns still to make after a collision.
    recovery: u32,
    turn_step_rad: f32,
    episode: u64,
}

impl CoveragePolicy {
    /// The planner for a scene's free space and the agent's motion.
    pub fn new(free: &FreeSpace, agent: &AgentConfig, config: CoverageConfig) -> Self {
        let n = free.cols * free.rows;
        let clearance = clearance_cells(free);
        let comfort = (config.comfort_m / CELL_M).ceil() as u32;
        let penalty = clearance
            .iter()
            .map(|&c| comfort.saturating_sub(c) * 4)
            .collect();
        let sites = viewpoints(free, &clearance, config.site_spacing_m);
        CoveragePolicy {
            config,
            visited: vec![false; sites.len()],
            sites,
            free: free.clone(),
            penalty,
            goal: None,
            to_goal: vec![FAR; n],
            scratch: vec![FAR; n],
            heap: BinaryHeap::with_capacity(8 * n),
            turns_per_circle: (std::f32::consts::TAU / agent.turn_step_rad).round() as u32,
            turns_left: 0,
            recovery: 0,
            turn_step_rad: agent.turn_step_rad,
            episode: u64::MAX,
        }
    }

    /// The viewpoints' floor positions (world x, z), in no particular order.
    pub fn sites(&self) -> Vec<Vec2> {
        self.sites
            .iter()
            .map(|&i| {
                self.free
                    .cell_centre(i / self.free.cols, i % self.free.cols)
            })
            .collect()
    }

    /// Path costs from `from` over the free cells into `out` (Dijkstra; 10 per straight
    /// step, 14 per diagonal, plus the cell's penalty).
    fn costs_from(&mut self, from: usize, out_is_goal: bool) {
        let out = if out_is_goal {
            &mut self.to_goal
        } else {
            &mut self.scratch
        };
        out.fill(FAR);
        self.heap.clear();
        out[from] = 0;
        self.heap.push(Reverse((0, from as u32)));
        let (cols, rows) = (self.free.cols as i64, self.free.rows as i64);
        while let Some(Reverse((d, i))) = self.heap.pop() {
            let i = i as usize;
            if d > out[i] {
                continue;
            }
            let (r, c) = ((i as i64) / cols, (i as i64) % cols);
            for (dr, dc, step) in NEIGHBOURS {
                let (nr, nc) = (r + dr, c + dc);
                if nr < 0 || nc < 0 || nr >= rows || nc >= cols {
                    continue;
                }
                let j = (nr * cols + nc) as usize;
                if !self.free.free[j] {
                    continue;
                }
                let nd = d + step + self.penalty[j];
                if nd < out[j] {
                    out[j] = nd;
                    self.heap.push(Reverse((nd, j as u32)));
                }
            }
        }
    }

    /// The nearest unvisited reachable viewpoint by path cost (starting the tour again
    /// once all are visited).
    fn next_goal(&mut self, at: usize) -> Option<usize> {
        self.costs_from(at, false);
        let pick = |s: &Self| {
            (0..s.sites.len())
                .filter(|&k| !s.visited[k] && s.scratch[s.sites[k]] != FAR)
                .min_by_key(|&k| s.scratch[s.sites[k]])
        };
        let k = match pick(self) {
            Some(k) => k,
            None => {
                self.visited.fill(false);
                let here = self.sites.iter().position(|&s| s == at);
                if let Some(h) = here {
                    self.visited[h] = true;
                }
                pick(self)?
            }
        };
        self.costs_from(self.sites[k], true);
        Some(k)
    }

    /// The path cell `lookahead_m` ahead of `at` towards the goal.
    fn waypoint(&self, at: usize) -> usize {
        let cols = self.free.cols as i64;
        let rows = self.free.rows as i64;
        let mut i = at;
        for _ in 0..(self.config.lookahead_m / CELL_M).round() as usize {
            let (r, c) = ((i as i64) / cols, (i as i64) % cols);
            let mut best = i;
            for (dr, dc, _) in NEIGHBOURS {
                let (nr, nc) = (r + dr, c + dc);
                if nr < 0 || nc < 0 || nr >= rows || nc >= cols {
                    continue;
                }
                let j = (nr * cols + nc) as usize;
                if self.to_goal[j] < self.to_goal[best] {
                    best = j;
                }
            }
            if best == i {
                break;
            }
            i = best;
        }
        i
    }
}

const NEIGHBOURS: [(i64, i64, u32); 8] = [
    (0, 1, 10),
    (1, 0, 10),
    (0, -1, 10),
    (-1, 0, 10),
    (1, 1, 14),
    (1, -1, 14),
    (-1, 1, 14),
    (-1, -1, 14),
];

/// Per cell, the chessboard distance in cells to the nearest cell that is not free (0 for
/// those), by a two-pass sweep.
fn clearance_cells(free: &FreeSpace) -> Vec<u32> {
    let (cols, rows) = (free.cols, free.rows);
    let mut d: Vec<u32> = free
        .free
        .iter()
        .map(|&f| if f { u32::MAX / 2 } else { 0 })
        .collect();
    for r in 0..rows {
        for c in 0..cols {
            let i = r * cols + c;
            if r == 0 || c == 0 || r + 1 == rows || c + 1 == cols {
                d[i] = d[i].min(1);
            }
            if r > 0 {
                d[i] = d[i].min(d[i - cols] + 1);
                if c > 0 {
                    d[i] = d[i].min(d[i - cols - 1] + 1);
                }
                if c + 1 < cols {
                    d[i] = d[i].min(d[i - cols + 1] + 1);
                }
            }
            if c > 0 {
                d[i] = d[i].min(d[i - 1] + 1);
            }
        }
    }
    for r in (0..rows).rev() {
        for c in (0..cols).rev() {
            let i = r * cols + c;
            if r + 1 < rows {
                d[i] = d[i].min(d[i + cols] + 1);
                if c + 1 < cols {
                    d[i] = d[i].min(d[i + cols + 1] + 1);
                }
                if c > 0 {
                    d[i] = d[i].min(d[i + cols - 1] + 1);
                }
            }
            if c + 1 < cols {
                d[i] = d[i].min(d[i + 1] + 1);
            }
        }
    }
    d
}

/// One viewpoint per `spacing_m` square with free floor: its best-cleared free cell.
fn viewpoints(free: &FreeSpace, clearance: &[u32], spacing_m: f32) -> Vec<usize> {
    let block = ((spacing_m / CELL_M).round() as usize).max(1);
    let mut sites = Vec::new();
    for br in (0..free.rows).step_by(block) {
        for bc in (0..free.cols).step_by(block) {
            let mut best: Option<usize> = None;
            for r in br..(br + block).min(free.rows) {
                for c in bc..(bc + block).min(free.cols) {
                    let i = r * free.cols + c;
                    if free.free[i] && best.is_none_or(|b| clearance[i] > clearance[b]) {
                        best = Some(i);
                    }
                }
            }
            sites.extend(best);
        }
    }
    sites
}

impl Policy for CoveragePolicy {
    fn name(&self) -> &'static str {
        "coverage"
    }

    fn decide(&mut self, frame: &FrameView, collided: bool) -> Primitive {
        if frame.pose_quality() == PoseQuality::Invalid {
            return Primitive::TurnLeft;
        }
        if frame.header.episode_id != self.episode {
            self.episode = frame.header.episode_id;
            self.visited.fill(false);
            self.goal = None;
            // a full circle where it starts
            self.turns_left = self.turns_per_circle;
            self.recovery = 0;
        }
        if self.turns_left > 0 {
            self.turns_left -= 1;
            return Primitive::TurnLeft;
        }
        let pose = frame.header.world_from_camera;
        let t = Vec3::from_array(pose.translation_m);
        let forward = Quat::from_array(pose.rotation_xyzw) * Vec3::Z;
        let Some((r, c)) = self.free.cell_of(t.x, t.z) else {
            return Primitive::TurnLeft;
        };
        let at = r * self.free.cols + c;
        if collided {
            self.recovery = 2;
        }
        let goal = match self.goal {
            Some(g) => g,
            None => match self.next_goal(at) {
                Some(g) => {
                    self.goal = Some(g);
                    g
                }
                None => return Primitive::TurnLeft,
            },
        };
        let site = self.free.cell_centre(
            self.sites[goal] / self.free.cols,
            self.sites[goal] % self.free.cols,
        );
        if site.distance(Vec2::new(t.x, t.z)) <= self.config.reach_m || self.to_goal[at] == FAR {
            self.visited[goal] = true;
            self.goal = None;
            self.turns_left = self.turns_per_circle - 1;
            return Primitive::TurnLeft;
        }
        let w = self.waypoint(at);
        let target = self
            .free
            .cell_centre(w / self.free.cols, w % self.free.cols);
        let error = heading_error(t, forward, target.x, target.y);
        if self.recovery > 0 {
            self.recovery -= 1;
            return turn_towards(error);
        }
        let tolerance = 0.6 * self.turn_step_rad;
        if error > tolerance {
            Primitive::TurnLeft
        } else if error < -tolerance {
            Primitive::TurnRight
        } else {
            Primitive::MoveForward
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use vantage_sim_bridge::sim::{SceneSource, SimConfig, Simulator};

    #[test]
    fn viewpoints_cover_every_room_and_stand_clear_of_walls() {
        let sim = Simulator::new(&SceneSource::Procedural(3), SimConfig::sized(16, 16), 0).unwrap();
        let p = CoveragePolicy::new(&sim.free, &sim.config.agent, CoverageConfig::default());
        let sites = p.sites();
        assert!(!sites.is_empty());
        for s in &sites {
            assert!(sim.free.is_free(s.x, s.y), "{s:?} is not free");
        }
        // every free cell lies within a square's diagonal of some viewpoint
        let reach = CoverageConfig::default().site_spacing_m * std::f32::consts::SQRT_2;
        for (i, _) in sim.free.free.iter().enumerate().filter(|(_, &f)| f) {
            let c = sim.free.cell_centre(i / sim.free.cols, i % sim.free.cols);
            assert!(
                sites.iter().any(|s| s.distance(c) <= reach + CELL_M),
                "{c:?} has no viewpoint near it"
            );
        }
    }
}
