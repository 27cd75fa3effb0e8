//! Frontier exploration (Yamauchi 1997): an occupancy grid built from depth and pose, the
//! nearest reachable frontier (a known-free cell next to unknown space) as the goal, and a
//! path follower over the discrete primitives. The classic baseline, and the expert that
//! behaviour cloning imitates.
//!
//! Bounded per decision: the grid, the breadth-first search's queue and parent table are
//! allocated once in [`FrontierPolicy::new`]; a decision integrates a fixed subset of depth
//! pixels and runs one search over at most every cell of the grid.

use super::Policy;
use glam::{Quat, Vec3};
use vantage_policy::MAP_CHANNELS;
use vantage_sim_bridge::wire::{FrameView, PoseQuality, Primitive};

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FrontierConfig {
    /// Grid cell size, metres.
    pub cell_m: f32,
    /// The grid spans this many metres either side of the first pose.
    pub half_extent_m: f32,
    /// Camera height above the floor, metres (Habitat's agent: 1.5).
    pub camera_height_m: f32,
    /// Points between these heights above the floor are obstacles (the simulator's band).
    pub obstacle_min_m: f32,
    pub obstacle_max_m: f32,
    /// Depth beyond this is only free space up to the range, metres.
    pub max_range_m: f32,
    /// Every n-th pixel in x and y is integrated.
    pub pixel_stride: u32,
    /// But at most this many columns (and rows) of a frame: a frame wider than
    /// `pixel_stride × rays_across` is sampled more sparsely, so the planner costs the same
    /// and maps alike at 256² as at the 128² it is evaluated and trained at (the depth rays
    /// were most of a 256² decision: 0.57 ms of it at stride 4, 0.23 ms at 8).
    pub rays_across: u32,
    /// Cells within this distance of an obstacle are not traversable, metres.
    pub robot_radius_m: f32,
    /// Heading error below which the follower moves forward, degrees.
    pub turn_tolerance_deg: f32,
    /// The follower steers to the path cell this many cells ahead.
    pub lookahead_cells: u32,
    /// Frontiers nearer than this are skipped: turning resolves them, walking does not
    /// need them, metres.
    pub min_goal_m: f32,
    /// A goal pursued this many decisions without being resolved is given up (it may lie
    /// where depth never reaches, e.g. behind a thin obstacle).
    pub goal_patience: u32,
    /// Close-up views (0: off, the classic frontier explorer). From a few metres a room is
    /// all known after one turn on the spot, and frontier exploration has nothing left to
    /// do; a 3D map needs every surface seen from near. With this set, once no frontier is
    /// left the planner goes to the nearest place within this distance of a wall or
    /// obstacle cell that no frame has seen from within this distance, and turns to face
    /// it, metres.
    pub closeup_m: f32,
    /// Length of a forward step (the simulator's and Habitat's 0.25 m), metres.
    pub forward_m: f32,
    /// Angle of a turn (the simulator's and Habitat's 10°), degrees.
    pub turn_deg: f32,
    /// A forward step, and the line to the waypoint the follower steers to, keep this far
    /// from every obstacle cell's square, metres: the simulator stops the body 0.10–0.15 m
    /// from a face (its navigation grid's 5 cm cells dilate obstacles by the radius rounded
    /// up), so its worst case and 2 cm. The path's cells keep `robot_radius_m`, but a follower
    /// that cuts a corner towards a waypoint a few cells on, or starts from beside a wall,
    /// does not.
    pub clearance_m: f32,
}

impl Default for FrontierConfig {
    fn default() -> Self {
        FrontierConfig {
            cell_m: 0.1,
            half_extent_m: 15.0,
            camera_height_m: 1.5,
            obstacle_min_m: 0.15,
            obstacle_max_m: 1.9,
            max_range_m: 5.0,
            pixel_stride: 4,
            rays_across: 32,
            robot_radius_m: 0.2,
            turn_tolerance_deg: 15.0,
            lookahead_cells: 5,
            min_goal_m: 0.6,
            goal_patience: 40,
            closeup_m: 0.0,
            forward_m: 0.25,
            turn_deg: 10.0,
            clearance_m: 0.17,
        }
    }
}

impl FrontierConfig {
    /// The frontier planner with close-up views within the surface reward's 3 m.
    pub fn closeup() -> Self {
        FrontierConfig {
            closeup_m: 3.0,
            ..FrontierConfig::default()
        }
    }
}

const UNKNOWN: u8 = 0;
const FREE: u8 = 1;
const OCCUPIED: u8 = 2;
const NO_PARENT: u32 = u32::MAX;

pub struct FrontierPolicy {
    pub config: FrontierConfig,
    side: usize,
    cells: Vec<u8>,
    /// Obstacle cells within the robot radius of each cell (traversable when 0).
    blocked: Vec<u16>,
    parent: Vec<u32>,
    stamp: Vec<u32>,
    generation: u32,
    queue: Vec<u32>,
    inflate: i32,
    /// World (x, z) of the grid's corner cell 0; set on the first frame of an episode.
    origin: Option<(f32, f32)>,
    episode: u64,
    goal: Option<u32>,
    goal_age: u32,
    /// Turns still to make after a collision before moving forward again.
    recovery_turns: u32,
    /// The last turn asked for, and the goal it turns to (None: to a sector or a surface).
    last_turn: Option<(Primitive, Option<u32>)>,
    /// Cells given up as goals (1) for this episode.
    given_up: Vec<u8>,
    /// Close-up views: occupied cells seen from within `closeup_m` (or given up) are 1.
    close_seen: Vec<u8>,
    /// Close-up views: per cell, the occupied cells within its disk not yet close-seen (a
    /// cell with a count is a place to look from).
    wanted: Vec<u16>,
    /// Cell offsets of the close-up disk.
    disk: Vec<(i32, i32)>,
    /// The surface cell being turned to, and for how many decisions.
    facing: Option<(u32, u32)>,
    /// A detour around a graze: the turns still to make before its step (positive: left).
    detour: Option<i32>,
    /// Decisions taken without any reachable frontier (exploration is complete or stuck).
    pub idle_decisions: u64,
    /// Where a caller wants the next goal (a learned goal policy); None: the nearest.
    sector: Option<Sector>,
    /// World (x, z) and heading (unit x, z) of the last forward step asked for: a collision
    /// is placed where that step was cut short, not blindly ahead.
    stepped_from: Option<((f32, f32), (f32, f32))>,
}

/// A range of world bearings from the agent, for a goal: yaw (the agent's convention, 0
/// along −z, positive left) within `half_width` of `centre`, radians.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sector {
    pub centre: f32,
    pub half_width: f32,
}

impl Sector {
    /// One of three 120° sectors relative to a heading: 0 ahead (±60°), 1 left, 2 right.
    pub fn of_choice(heading_yaw: f32, choice: usize) -> Sector {
        let third = std::f32::consts::TAU / 3.0;
        let offset = match choice {
            0 => 0.0,
            1 => third,
            _ => -third,
        };
        Sector {
            centre: heading_yaw + offset,
            half_width: third / 2.0,
        }
    }

    /// Whether the direction `(dx, dz)` lies in the sector.
    pub fn holds(&self, dx: f32, dz: f32) -> bool {
        wrap_angle(yaw_of(dx, dz) - self.centre).abs() <= self.half_width
    }
}

impl FrontierPolicy {
    pub fn new(config: FrontierConfig) -> Self {
        let side = ((2.0 * config.half_extent_m / config.cell_m).ceil() as usize).max(8);
        let n = side * side;
        FrontierPolicy {
            config,
            side,
            cells: vec![UNKNOWN; n],
            blocked: vec![0; n],
            parent: vec![NO_PARENT; n],
            stamp: vec![0; n],
            generation: 0,
            queue: Vec::with_capacity(n),
            inflate: (config.robot_radius_m / config.cell_m).ceil() as i32,
            origin: None,
            episode: u64::MAX,
            goal: None,
            goal_age: 0,
            recovery_turns: 0,
            last_turn: None,
            given_up: vec![0; n],
            close_seen: vec![0; if config.closeup_m > 0.0 { n } else { 0 }],
            wanted: vec![0; if config.closeup_m > 0.0 { n } else { 0 }],
            disk: disk(config.closeup_m * 0.8 / config.cell_m),
            facing: None,
            detour: None,
            idle_decisions: 0,
            sector: None,
            stepped_from: None,
        }
    }

    /// The goal being pursued, world (x, z) of its cell's centre.
    pub fn goal_xz(&self) -> Option<(f32, f32)> {
        self.goal.map(|g| self.centre(g as usize))
    }

    /// Whether the last step asked for was a turn towards the goal in hand (not yet facing
    /// it): a new sector chosen now would be taken relative to a heading on its way round.
    pub fn turning_to_goal(&self) -> bool {
        // `decide` keeps where a forward step started, and None for a turn
        self.goal.is_some() && self.stepped_from.is_none()
    }

    /// Restricts the next goals to `sector` (None: the nearest anywhere), as seen from the
    /// camera of `frame`. A goal being pursued outside the new sector is dropped. A sector
    /// with no goal left falls back to the nearest one anywhere.
    pub fn set_sector(&mut self, sector: Option<Sector>, frame: &FrameView) {
        self.sector = sector;
        let (Some(s), Some(g)) = (sector, self.goal) else {
            return;
        };
        if frame.header.episode_id != self.episode {
            return;
        }
        let t = frame.header.world_from_camera.translation_m;
        let (x, z) = self.centre(g as usize);
        if !s.holds(x - t[0], z - t[2]) {
            self.goal = None;
            self.goal_age = 0;
        }
    }

    /// The grid around the camera of `frame`, turned to its heading, into `planes`
    /// ([`MAP_CHANNELS`] planes of `width × height` cells of `cell_m` metres, channel-major):
    /// row 0 lies ahead, the camera at the centre, column 0 to its left. Each cell is the
    /// share of 3 × 3 samples in it that hit obstacles, known floor and surface still to
    /// see from near. All zero before this episode's first frame is integrated. No allocation.
    pub fn egocentric_map(
        &self,
        frame: &FrameView,
        cell_m: f32,
        width: usize,
        height: usize,
        planes: &mut [f32],
    ) {
        debug_assert_eq!(planes.len(), MAP_CHANNELS * width * height);
        planes.fill(0.0);
        if frame.header.episode_id != self.episode || self.origin.is_none() {
            return;
        }
        let pose = frame.header.world_from_camera;
        let rotation = Quat::from_array(pose.rotation_xyzw);
        let t = Vec3::from_array(pose.translation_m);
        let ahead = (rotation * Vec3::Z).with_y(0.0).normalize_or_zero();
        let right = (rotation * Vec3::X).with_y(0.0).normalize_or_zero();
        let plane = width * height;
        let sample = 1.0 / 9.0;
        for row in 0..height {
            for col in 0..width {
                let (mut obstacle, mut free, mut wanted) = (0.0f32, 0.0f32, 0.0f32);
                for sy in 0..3 {
                    for sx in 0..3 {
                        let a =
                            (height as f32 / 2.0 - row as f32 - (sy as f32 + 0.5) / 3.0) * cell_m;
                        let r =
                            (col as f32 - width as f32 / 2.0 + (sx as f32 + 0.5) / 3.0) * cell_m;
                        let p = t + ahead * a + right * r;
                        let Some((gr, gc)) = self.cell(p.x, p.z) else {
                            continue;
                        };
                        let i = self.index(gr, gc);
                        match self.cells[i] {
                            OCCUPIED => {
                                obstacle += sample;
                                if self.close_seen.get(i) == Some(&0) {
                                    wanted += sample;
                                }
                            }
                            FREE => free += sample,
                            _ => {}
                        }
                    }
                }
                let i = row * width + col;
                planes[i] = obstacle;
                planes[plane + i] = free;
                planes[2 * plane + i] = wanted;
            }
        }
    }

    fn closeup(&self) -> bool {
        !self.wanted.is_empty()
    }

    /// Adds `delta` to the wanted count of every cell within the close-up disk of `(r, c)`.
    fn want_around(&mut self, r: i32, c: i32, delta: i16) {
        for k in 0..self.disk.len() {
            let (dr, dc) = self.disk[k];
            if self.inside(r + dr, c + dc) {
                let j = self.index(r + dr, c + dc);
                self.wanted[j] = self.wanted[j].saturating_add_signed(delta);
            }
        }
    }

    /// A surface cell was seen from near (or given up): no longer a reason to go there.
    fn close_see(&mut self, r: i32, c: i32) {
        let i = self.index(r, c);
        if self.close_seen[i] != 0 {
            return;
        }
        self.close_seen[i] = 1;
        if self.cells[i] == OCCUPIED {
            self.want_around(r, c, -1);
        }
    }

    /// The nearest occupied, not close-seen cell within the close-up disk of `(r, c)`.
    fn nearest_wanted_surface(&self, r: i32, c: i32) -> Option<usize> {
        self.disk
            .iter()
            .filter(|(dr, dc)| self.inside(r + dr, c + dc))
            .map(|(dr, dc)| (dr * dr + dc * dc, self.index(r + dr, c + dc)))
            .filter(|&(_, j)| self.cells[j] == OCCUPIED && self.close_seen[j] == 0)
            .min_by_key(|&(d2, _)| d2)
            .map(|(_, j)| j)
    }

    /// Fraction of the grid known (free or occupied): how much has been explored.
    pub fn known_cells(&self) -> usize {
        self.cells.iter().filter(|&&c| c != UNKNOWN).count()
    }

    /// The grid around the robot as text (`#` obstacle, `+` inflated, `.` free, ` ` unknown,
    /// `R` robot, `G` goal), for debugging and docs.
    pub fn ascii(&self, x: f32, z: f32, radius_cells: i32) -> String {
        let Some((r0, c0)) = self.cell(x, z) else {
            return String::new();
        };
        let mut s = String::new();
        for r in r0 - radius_cells..=r0 + radius_cells {
            for c in c0 - radius_cells..=c0 + radius_cells {
                let ch = if !self.inside(r, c) {
                    '~'
                } else if (r, c) == (r0, c0) {
                    'R'
                } else {
                    let i = self.index(r, c);
                    if self.goal == Some(i as u32) {
                        'G'
                    } else {
                        match (self.cells[i], self.blocked[i] > 0) {
                            (OCCUPIED, _) => '#',
                            (FREE, true) => '+',
                            (FREE, false) => '.',
                            _ => ' ',
                        }
                    }
                };
                s.push(ch);
            }
            s.push('\n');
        }
        s
    }

    fn clear(&mut self) {
        self.cells.fill(UNKNOWN);
        self.blocked.fill(0);
        self.given_up.fill(0);
        self.close_seen.fill(0);
        self.wanted.fill(0);
        self.facing = None;
        self.origin = None;
        self.goal = None;
        self.detour = None;
        self.stepped_from = None;
        self.last_turn = None;
        self.recovery_turns = 0;
        self.goal_age = 0;
    }

    /// After a blocked step, marks the obstacle the depth did not show (too low, too thin, a
    /// corner at the edge of the view) where it stopped the body: along the part of the
    /// step that was not travelled. A step the simulator slid along a wall mostly moved;
    /// what blocked it lies to the side, and the way ahead stays open (marking it ahead
    /// walled a robot in after a slide out of a narrow gap). Returns whether the step was
    /// mostly lost (then the robot turns before trying forward again).
    fn mark_collision(&mut self, t: Vec3, forward: Vec3) -> bool {
        let ahead = forward.with_y(0.0).normalize_or_zero();
        let (blocked, lost) = match self.stepped_from {
            Some(((x0, z0), (ax, az))) => {
                let wanted = Vec3::new(ax, 0.0, az) * self.config.forward_m;
                let moved = Vec3::new(t.x - x0, 0.0, t.z - z0);
                let missing = wanted - moved;
                let lost = missing.length() > 0.5 * self.config.forward_m;
                (missing.try_normalize().unwrap_or(ahead), lost)
            }
            None => (ahead, true),
        };
        let side = Vec3::new(-blocked.z, 0.0, blocked.x);
        for along in [0.15f32, 0.25] {
            for across in [-0.1f32, 0.0, 0.1] {
                let p = t + blocked * along + side * across;
                if let Some((r, c)) = self.cell(p.x, p.z) {
                    self.mark_occupied(r, c);
                }
            }
        }
        lost
    }

    fn cell(&self, x: f32, z: f32) -> Option<(i32, i32)> {
        let (ox, oz) = self.origin?;
        let c = ((x - ox) / self.config.cell_m).floor() as i32;
        let r = ((z - oz) / self.config.cell_m).floor() as i32;
        self.inside(r, c).then_some((r, c))
    }

    fn inside(&self, r: i32, c: i32) -> bool {
        r >= 0 && c >= 0 && (r as usize) < self.side && (c as usize) < self.side
    }

    fn index(&self, r: i32, c: i32) -> usize {
        r as usize * self.side + c as usize
    }

    fn mark_occupied(&mut self, r: i32, c: i32) {
        let i = self.index(r, c);
        if self.cells[i] == OCCUPIED {
            return;
        }
        self.cells[i] = OCCUPIED;
        if self.closeup() && self.close_seen[i] == 0 {
            self.want_around(r, c, 1);
        }
        let k = self.inflate;
        for dr in -k..=k {
            for dc in -k..=k {
                if dr * dr + dc * dc <= k * k && self.inside(r + dr, c + dc) {
                    let j = self.index(r + dr, c + dc);
                    self.blocked[j] = self.blocked[j].saturating_add(1);
                }
            }
        }
    }

    /// Marks free cells along the grid line from `a` to `b` (exclusive of `b`).
    fn trace_free(&mut self, a: (i32, i32), b: (i32, i32)) {
        let (mut r, mut c) = a;
        let (dr, dc) = ((b.0 - r).abs(), (b.1 - c).abs());
        let (sr, sc) = (if b.0 > r { 1 } else { -1 }, if b.1 > c { 1 } else { -1 });
        let mut err = dc - dr;
        while (r, c) != b {
            let i = self.index(r, c);
            if self.cells[i] == UNKNOWN {
                self.cells[i] = FREE;
            }
            let e2 = 2 * err;
            if e2 > -dr {
                err -= dr;
                c += sc;
            }
            if e2 < dc {
                err += dc;
                r += sr;
            }
        }
    }

    fn integrate(&mut self, frame: &FrameView) {
        let Some(depth) = frame.depth_mm else { return };
        let h = frame.header;
        let pose = h.world_from_camera;
        let rotation = Quat::from_array(pose.rotation_xyzw);
        let t = Vec3::from_array(pose.translation_m);
        if self.origin.is_none() {
            let half = self.config.half_extent_m;
            self.origin = Some((t.x - half, t.z - half));
        }
        let Some(start) = self.cell(t.x, t.z) else {
            return;
        };
        let floor_y = t.y - self.config.camera_height_m;
        let k = h.intrinsics;
        let (w, ht) = (h.width as usize, h.height as usize);
        let across = self.config.rays_across.max(1) as usize;
        let stride = (self.config.pixel_stride.max(1) as usize).max(w.max(ht) / across);
        for v in (stride / 2..ht).step_by(stride) {
            for u in (stride / 2..w).step_by(stride) {
                let mm = depth[v * w + u];
                if mm == 0 {
                    continue;
                }
                let d = mm as f32 / 1000.0;
                let p_camera = Vec3::new(
                    (u as f32 - k.cx) / k.fx * d,
                    (v as f32 - k.cy) / k.fy * d,
                    d,
                );
                let ray = rotation * p_camera;
                let horizontal = (ray.x * ray.x + ray.z * ray.z).sqrt();
                let (end, hit) = if horizontal > self.config.max_range_m {
                    let s = self.config.max_range_m / horizontal;
                    (t + ray * s, false)
                } else {
                    (t + ray, true)
                };
                let Some(end_cell) = self.cell(end.x, end.z) else {
                    continue;
                };
                self.trace_free(start, end_cell);
                let height = end.y - floor_y;
                if hit
                    && height >= self.config.obstacle_min_m
                    && height <= self.config.obstacle_max_m
                {
                    self.mark_occupied(end_cell.0, end_cell.1);
                    if self.closeup() && horizontal <= self.config.closeup_m {
                        self.close_see(end_cell.0, end_cell.1);
                    }
                } else {
                    let i = self.index(end_cell.0, end_cell.1);
                    if self.cells[i] == UNKNOWN {
                        self.cells[i] = FREE;
                    }
                }
            }
        }
        // the robot stands on free floor
        let i = self.index(start.0, start.1);
        if self.cells[i] == UNKNOWN {
            self.cells[i] = FREE;
        }
    }

    /// A goal: a frontier, or (with close-up views, when `looking`) a place to look from.
    fn is_goal(&self, i: usize, looking: bool) -> bool {
        if looking {
            self.cells[i] == FREE
                && self.blocked[i] == 0
                && self.given_up[i] == 0
                && self.wanted[i] > 0
        } else {
            self.is_frontier(i)
        }
    }

    fn is_frontier(&self, i: usize) -> bool {
        if self.cells[i] != FREE || self.blocked[i] > 0 || self.given_up[i] != 0 {
            return false;
        }
        let (r, c) = ((i / self.side) as i32, (i % self.side) as i32);
        [(0, 1), (1, 0), (0, -1), (-1, 0)].iter().any(|(dr, dc)| {
            self.inside(r + dr, c + dc) && self.cells[self.index(r + dr, c + dc)] == UNKNOWN
        })
    }

    /// Breadth-first search over traversable cells from `start`; returns the goal: the
    /// previous goal while it is still a reachable frontier (no dithering between equally
    /// near ones), else the nearest frontier at least a cell away.
    fn search(&mut self, start: usize, looking: bool, sector: Option<Sector>) -> Option<usize> {
        self.generation = self.generation.wrapping_add(1);
        if self.generation == 0 {
            self.stamp.fill(0);
            self.generation = 1;
        }
        let generation = self.generation;
        self.queue.clear();
        self.queue.push(start as u32);
        self.stamp[start] = generation;
        self.parent[start] = NO_PARENT;
        let mut head = 0;
        let mut nearest = None;
        let (sr, sc) = ((start / self.side) as i64, (start % self.side) as i64);
        let min_goal = (self.config.min_goal_m / self.config.cell_m) as i64;
        // a start within the robot radius of an obstacle (after a slide along a wall, or a
        // collision's marks) may leave through inflated cells near it; a free start may not,
        // or the shortest path hugs corners the body cannot pass
        let escape2 = if self.blocked[start] > 0 {
            (self.inflate as i64 + 1).pow(2)
        } else {
            -1
        };
        let far_enough = |i: usize| {
            let (r, c) = ((i / self.side) as i64, (i % self.side) as i64);
            (r - sr).pow(2) + (c - sc).pow(2) >= min_goal * min_goal
        };
        let in_sector = |i: usize| {
            sector.is_none_or(|s| {
                let (r, c) = ((i / self.side) as i64, (i % self.side) as i64);
                // the grid's rows run along +z, its columns along +x
                s.holds((c - sc) as f32, (r - sr) as f32)
            })
        };
        let previous = self
            .goal
            .map(|g| g as usize)
            .filter(|&g| self.is_goal(g, looking));
        let mut previous_reached = false;
        while head < self.queue.len() {
            let i = self.queue[head] as usize;
            head += 1;
            if far_enough(i) && self.is_goal(i, looking) && in_sector(i) {
                if nearest.is_none() {
                    nearest = Some(i);
                }
                if Some(i) == previous {
                    previous_reached = true;
                    break;
                }
                if previous.is_none() {
                    break;
                }
            }
            let (r, c) = ((i / self.side) as i32, (i % self.side) as i32);
            for (dr, dc) in [
                (0, 1),
                (1, 0),
                (0, -1),
                (-1, 0),
                (1, 1),
                (1, -1),
                (-1, 1),
                (-1, -1),
            ] {
                let (nr, nc) = (r + dr, c + dc);
                if !self.inside(nr, nc) {
                    continue;
                }
                let j = self.index(nr, nc);
                // near the start, inflated cells are passable: the way out of a tight spot
                let escape = (nr as i64 - sr).pow(2) + (nc as i64 - sc).pow(2) <= escape2;
                if self.stamp[j] == generation
                    || self.cells[j] != FREE
                    || (self.blocked[j] > 0 && !escape)
                {
                    continue;
                }
                self.stamp[j] = generation;
                self.parent[j] = i as u32;
                self.queue.push(j as u32);
            }
        }
        if previous_reached {
            previous
        } else {
            nearest
        }
    }

    /// The farthest path cell at most `lookahead` steps from the start towards `goal` that
    /// can be steered to from `from`: the line to it, or the forward step towards it when
    /// it is nearer than a step, keeps clearance (pure pursuit that does not cut corners).
    /// The first path cell when none can.
    fn waypoint(&self, goal: usize, from: (f32, f32)) -> usize {
        let mut length = 0usize;
        let mut i = goal;
        while self.parent[i] != NO_PARENT {
            i = self.parent[i] as usize;
            length += 1;
        }
        let keep = length.saturating_sub(self.config.lookahead_cells as usize);
        let mut w = goal;
        for _ in 0..keep {
            w = self.parent[w] as usize;
        }
        // from the lookahead cell back towards the start: the first clear one is the farthest
        loop {
            let next = self.parent[w];
            if next == NO_PARENT || self.parent[next as usize] == NO_PARENT {
                return w;
            }
            let (x, z) = self.centre(w);
            let (dx, dz) = (x - from.0, z - from.1);
            let d = (dx * dx + dz * dz).sqrt().max(1e-6);
            let reach = d.max(self.config.forward_m) / d;
            if self.clear_line(from, (from.0 + dx * reach, from.1 + dz * reach)) {
                return w;
            }
            w = next as usize;
        }
    }

    /// Turns (positive: left) to the heading nearest the waypoint, `error` away, whose
    /// forward step keeps clearance, within 60° of it; None when there is none.
    fn detour_turns(&self, t: Vec3, forward: Vec3, error: f32) -> Option<i32> {
        let turn = self.config.turn_deg.to_radians();
        let yaw = yaw_of(forward.x, forward.z);
        let reach = (std::f32::consts::FRAC_PI_3 / turn).floor() as i32 + 1;
        let mut candidates: [(f32, i32); 32] = [(f32::INFINITY, 0); 32];
        let mut count = 0;
        for n in -2 * reach..=2 * reach {
            let off = (n as f32 * turn - error).abs();
            if n != 0 && off <= std::f32::consts::FRAC_PI_3 && count < candidates.len() {
                candidates[count] = (off, n);
                count += 1;
            }
        }
        candidates[..count]
            .sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.abs().cmp(&b.1.abs())));
        candidates[..count].iter().map(|&(_, n)| n).find(|&n| {
            let y = yaw + n as f32 * turn;
            let (dx, dz) = (-y.sin(), -y.cos());
            let step = self.config.forward_m;
            self.clear_line((t.x, t.z), (t.x + dx * step, t.z + dz * step))
        })
    }

    /// One decision of a detour: a turn towards its heading, or the step once there.
    fn detour_step(&mut self) -> Primitive {
        self.last_turn = None;
        match self.detour {
            Some(n) if n > 0 => {
                self.detour = Some(n - 1);
                Primitive::TurnLeft
            }
            Some(n) if n < 0 => {
                self.detour = Some(n + 1);
                Primitive::TurnRight
            }
            _ => {
                self.detour = None;
                Primitive::MoveForward
            }
        }
    }

    /// Whether every point of the segment keeps `clearance_m` from every obstacle cell,
    /// taken as its whole square (the surface lies somewhere inside it), or at least does
    /// not come nearer to the obstacles than the start is to the nearest of them; checked
    /// every half cell. A robot that stands within the clearance (started or slid beside a
    /// wall) may so walk along the wall or away from it, not towards it; measured cell by
    /// cell, a step along the wall came nearer to the wall's next cell and was refused
    /// (frontier on procedural:7 seed 2 took 1 forward step in 200).
    fn clear_line(&self, (x0, z0): (f32, f32), (x1, z1): (f32, f32)) -> bool {
        let cell = self.config.cell_m;
        let clearance = self.config.clearance_m;
        let k = (clearance / cell).ceil() as i32 + 1;
        let length = ((x1 - x0).powi(2) + (z1 - z0).powi(2)).sqrt();
        let samples = (length / (0.5 * cell)).ceil().max(1.0) as usize;
        // the least squared distance a point may come to an obstacle: the clearance's, or
        // the start's own where it stands nearer
        let Some(start) = self.nearest_obstacle2((x0, z0), k) else {
            return false;
        };
        let allowed = (clearance * clearance).min(start - 1e-6);
        for s in 0..=samples {
            let f = s as f32 / samples as f32;
            match self.nearest_obstacle2((x0 + f * (x1 - x0), z0 + f * (z1 - z0)), k) {
                Some(d) if d >= allowed => {}
                _ => return false,
            }
        }
        true
    }

    /// The squared distance from `(x, z)` to the nearest obstacle cell's square within `k`
    /// cells (infinite with none); None off the grid.
    fn nearest_obstacle2(&self, (x, z): (f32, f32), k: i32) -> Option<f32> {
        let (ox, oz) = self.origin?;
        let cell = self.config.cell_m;
        let (r, c) = self.cell(x, z)?;
        let mut nearest = f32::INFINITY;
        for dr in -k..=k {
            for dc in -k..=k {
                let (rr, cc) = (r + dr, c + dc);
                if !self.inside(rr, cc) || self.cells[self.index(rr, cc)] != OCCUPIED {
                    continue;
                }
                let (cx, cz) = (ox + (cc as f32 + 0.5) * cell, oz + (rr as f32 + 0.5) * cell);
                let dx = ((x - cx).abs() - 0.5 * cell).max(0.0);
                let dz = ((z - cz).abs() - 0.5 * cell).max(0.0);
                nearest = nearest.min(dx * dx + dz * dz);
            }
        }
        Some(nearest)
    }

    fn centre(&self, i: usize) -> (f32, f32) {
        let (ox, oz) = self.origin.unwrap_or((0.0, 0.0));
        let (r, c) = (i / self.side, i % self.side);
        (
            ox + (c as f32 + 0.5) * self.config.cell_m,
            oz + (r as f32 + 0.5) * self.config.cell_m,
        )
    }
}

impl FrontierPolicy {
    /// Close-up views: a turn towards the nearest surface cell in range not yet seen from
    /// near, or None when there is none (or it stays unseen facing it: occluded, given up).
    fn face_unseen(&mut self, r: i32, c: i32, t: Vec3, forward: Vec3) -> Option<Primitive> {
        let target = self.nearest_wanted_surface(r, c)?;
        let age = match self.facing {
            Some((f, age)) if f as usize == target => age + 1,
            _ => 0,
        };
        let (tr, tc) = ((target / self.side) as i32, (target % self.side) as i32);
        let (wx, wz) = self.centre(target);
        let error = heading_error(t, forward, wx, wz);
        // in view since the last frame and still unseen (occluded, between depth samples,
        // or marked by a collision rather than seen), or a half turn did not bring it in
        // view: give it up
        if age > 24 || (age > 0 && error.abs() < 30f32.to_radians()) {
            self.close_see(tr, tc);
            self.facing = None;
            return self.face_unseen(r, c, t, forward);
        }
        self.facing = Some((target as u32, age));
        let turn = turn_towards(error);
        self.last_turn = Some((turn, None));
        Some(turn)
    }
}

/// Grid offsets within `radius` cells (the centre included).
fn disk(radius: f32) -> Vec<(i32, i32)> {
    let k = radius.floor() as i32;
    let mut out = Vec::new();
    for dr in -k..=k {
        for dc in -k..=k {
            if ((dr * dr + dc * dc) as f32) <= radius * radius {
                out.push((dr, dc));
            }
        }
    }
    out
}

/// Yaw of a horizontal direction, the agent's convention: 0 along −z, positive turns left.
pub fn yaw_of(x: f32, z: f32) -> f32 {
    (-x).atan2(-z)
}

/// The signed turn, in [−π, π), from a camera looking along `forward` to world `target`
/// seen from `at` (positive: turn left).
pub fn heading_error(at: Vec3, forward: Vec3, target_x: f32, target_z: f32) -> f32 {
    let error = yaw_of(target_x - at.x, target_z - at.z) - yaw_of(forward.x, forward.z);
    wrap_angle(error)
}

/// The turn that reduces a [`heading_error`]: left for a target to the left (or ahead).
pub fn turn_towards(error: f32) -> Primitive {
    if error >= 0.0 {
        Primitive::TurnLeft
    } else {
        Primitive::TurnRight
    }
}

/// An angle wrapped into [−π, π), radians.
pub fn wrap_angle(a: f32) -> f32 {
    (a + std::f32::consts::PI).rem_euclid(std::f32::consts::TAU) - std::f32::consts::PI
}

impl Policy for FrontierPolicy {
    fn name(&self) -> &'static str {
        "frontier"
    }

    fn top_down(&self, out: &mut super::TopDown) -> bool {
        let Some(origin) = self.origin else {
            return false;
        };
        let n = self.side * self.side;
        if out.rgb.capacity() < 3 * n {
            return false;
        }
        out.side = self.side as u32;
        out.cell_m = self.config.cell_m;
        out.origin = origin;
        out.rgb.clear();
        for i in 0..n {
            let colour = match self.cells[i] {
                _ if self.goal == Some(i as u32) => [230, 40, 40],
                // close_seen is empty for the classic frontier (closeup_m 0)
                OCCUPIED if self.close_seen.get(i).is_some_and(|&c| c != 0) => [30, 150, 60],
                OCCUPIED => [0, 0, 0],
                FREE => [205, 205, 205],
                _ => [70, 70, 70],
            };
            out.rgb.extend_from_slice(&colour);
        }
        true
    }

    fn decide(&mut self, frame: &FrameView, collided: bool) -> Primitive {
        let choice = self.choose(frame, collided);
        let pose = frame.header.world_from_camera;
        let forward = Quat::from_array(pose.rotation_xyzw) * Vec3::Z;
        tracing::trace!(
            step = frame.header.sequence,
            at = ?(pose.translation_m[0], pose.translation_m[2]),
            yaw = yaw_of(forward.x, forward.z).to_degrees(),
            goal = ?self.goal.map(|g| self.centre(g as usize)),
            sector = ?self.sector.map(|s| s.centre.to_degrees()),
            detour = ?self.detour,
            given_up = self.given_up.iter().filter(|&&g| g != 0).count(),
            ?choice,
            "planner"
        );
        let ahead = forward.with_y(0.0).normalize_or_zero();
        self.stepped_from = (choice == Primitive::MoveForward).then_some((
            (pose.translation_m[0], pose.translation_m[2]),
            (ahead.x, ahead.z),
        ));
        choice
    }
}

impl FrontierPolicy {
    /// One decision (see [`Policy::decide`]); `decide` remembers the step it asks for.
    fn choose(&mut self, frame: &FrameView, collided: bool) -> Primitive {
        if frame.pose_quality() == PoseQuality::Invalid {
            return Primitive::TurnLeft;
        }
        if frame.header.episode_id != self.episode {
            self.episode = frame.header.episode_id;
            self.clear();
        }
        self.integrate(frame);
        let pose = frame.header.world_from_camera;
        let rotation = Quat::from_array(pose.rotation_xyzw);
        let t = Vec3::from_array(pose.translation_m);
        let forward = rotation * Vec3::Z;
        if collided {
            if self.mark_collision(t, forward) {
                self.recovery_turns = 3;
            }
            self.goal = None;
            self.detour = None;
        }
        let Some((r, c)) = self.cell(t.x, t.z) else {
            return Primitive::TurnLeft;
        };
        let start = self.index(r, c);
        // a chosen sector first: its nearest frontier, else its nearest place to look from,
        // else turn to face it (what lies there is unknown, or known and done); facing it
        // and still nothing, the nearest goal anywhere
        let mut goal = None;
        if let Some(s) = self.sector {
            goal = self
                .search(start, false, Some(s))
                .or_else(|| self.closeup().then(|| self.search(start, true, Some(s)))?);
            if goal.is_none() {
                let off = wrap_angle(s.centre - yaw_of(forward.x, forward.z));
                if off.abs() > self.config.turn_tolerance_deg.to_radians() {
                    self.goal = None;
                    let turn = if off > 0.0 {
                        Primitive::TurnLeft
                    } else {
                        Primitive::TurnRight
                    };
                    self.last_turn = Some((turn, None));
                    return turn;
                }
                // faced and empty: the nearest goal anywhere until the next sector. Kept, a
                // turn to a goal (or an unseen surface) elsewhere left the sector's
                // tolerance and the next decision turned back to it: the goal_sector agent
                // turned left and right on the spot for its first 8 frames (procedural:7,
                // seed 0)
                self.sector = None;
            }
        }
        if goal.is_none() {
            goal = self.search(start, false, None);
        }
        if goal.is_none() && self.closeup() {
            // no frontier left: close-up views. First face what is unseen from here.
            if let Some(turn) = self.face_unseen(r, c, t, forward) {
                return turn;
            }
            goal = self.search(start, true, None);
        }
        let Some(goal) = goal else {
            self.goal = None;
            self.idle_decisions += 1;
            return Primitive::TurnLeft;
        };
        let same_goal = self.goal == Some(goal as u32);
        if same_goal {
            self.goal_age += 1;
            if self.goal_age > self.config.goal_patience {
                self.given_up[goal] = 1;
                self.goal_age = 0;
            }
        } else {
            self.goal_age = 0;
        }
        self.goal = Some(goal as u32);
        let (wx, wz) = self.centre(self.waypoint(goal, (t.x, t.z)));
        let error = heading_error(t, forward, wx, wz);
        let tolerance = self.config.turn_tolerance_deg.to_radians();
        let ahead = forward.with_y(0.0).normalize_or_zero() * self.config.forward_m;
        let step_clear = self.clear_line((t.x, t.z), (t.x + ahead.x, t.z + ahead.z));
        match self.detour {
            // the detour's step, unless a frame since shows it blocked
            Some(0) if !step_clear => self.detour = None,
            Some(_) => return self.detour_step(),
            None => {}
        }
        if self.recovery_turns > 0 {
            self.recovery_turns -= 1;
            return turn_towards(error);
        }
        let choice = if error > tolerance {
            Primitive::TurnLeft
        } else if error < -tolerance {
            Primitive::TurnRight
        } else if !step_clear {
            // the step would graze an obstacle the map holds: turn to the nearest heading
            // within 60° of the waypoint whose step is clear, and take it; with none, the
            // way is too tight for the body and the goal is given up
            match self.detour_turns(t, forward, error) {
                Some(n) => {
                    self.detour = Some(n);
                    return self.detour_step();
                }
                None => {
                    self.given_up[goal] = 1;
                    self.goal = None;
                    turn_towards(error)
                }
            }
        } else {
            Primitive::MoveForward
        };
        // no left-right dithering while the goal's waypoint shifts under a turning camera:
        // a turn keeps its direction for the goal it was chosen for; a new goal is turned to
        // the short way. Kept for a new goal too, a turn went the long way round to one 80°
        // on the other side (28 turns instead of 8, procedural:203 seed 1); kept for one
        // within 45°, it then counted as that goal's own and went the long way round as well
        // (33 turns in a row: `a_turn_to_a_goal_goes_the_short_way_round`)
        let keep = self.last_turn.is_some_and(|(_, g)| g == Some(goal as u32));
        let choice = match (self.last_turn, choice) {
            (Some((Primitive::TurnLeft, _)), Primitive::TurnRight) if keep => Primitive::TurnLeft,
            (Some((Primitive::TurnRight, _)), Primitive::TurnLeft) if keep => Primitive::TurnRight,
            _ => choice,
        };
        self.last_turn = (choice != Primitive::MoveForward).then_some((choice, Some(goal as u32)));
        choice
    }
}
