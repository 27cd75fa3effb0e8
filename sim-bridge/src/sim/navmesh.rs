//! The walkable free space of a scene as a 2-D grid over the floor (x, z), and the agent's
//! collision test against it. Habitat-Sim uses a navmesh; a grid at 5 cm gives the same
//! behaviour for a cylinder agent of radius 0.1 m on a flat floor.

use super::scene::Scene;
use glam::{Vec2, Vec3};
use rand::Rng;

/// Grid cell size, metres.
pub const CELL_M: f32 = 0.05;
/// Obstacles are what the scene holds between these heights above the floor.
const OBSTACLE_MIN_M: f32 = 0.15;
const OBSTACLE_MAX_M: f32 = 1.9;

#[derive(Debug, Clone)]
pub struct FreeSpace {
    /// World x, z of the corner of cell (0, 0).
    pub origin: Vec2,
    pub cols: usize,
    pub rows: usize,
    /// `true` where the agent's centre may be (obstacles already dilated by its radius), and
    /// connected to the largest walkable region.
    pub free: Vec<bool>,
    pub floor_y: f32,
}

impl FreeSpace {
    /// Builds the map for an agent of `radius_m`.
    pub fn build(scene: &Scene, radius_m: f32) -> Self {
        let b = scene.bounds();
        let origin = Vec2::new(b.min.x, b.min.z) - Vec2::splat(CELL_M);
        let cols = ((b.size().x / CELL_M).ceil() as usize + 2).max(1);
        let rows = ((b.size().z / CELL_M).ceil() as usize + 2).max(1);
        let mut floor = vec![false; cols * rows];
        let mut blocked = vec![false; cols * rows];
        let fy = scene.floor_y;
        for t in 0..scene.triangle_count() {
            let tri = scene.triangle(t);
            let ymin = tri.iter().map(|p| p.y).fold(f32::INFINITY, f32::min);
            let ymax = tri.iter().map(|p| p.y).fold(f32::NEG_INFINITY, f32::max);
            let n = (tri[1] - tri[0]).cross(tri[2] - tri[0]).normalize_or_zero();
            let is_floor = n.y.abs() > 0.9 && (ymax - fy).abs() < 0.1 && (ymin - fy).abs() < 0.1;
            let is_obstacle = ymax > fy + OBSTACLE_MIN_M && ymin < fy + OBSTACLE_MAX_M;
            if !is_floor && !is_obstacle {
                continue;
            }
            let target = if is_floor { &mut floor } else { &mut blocked };
            rasterize_xz(tri, origin, cols, rows, target);
        }
        // dilate obstacles by the agent's radius
        let r = (radius_m / CELL_M).ceil() as isize;
        let mut dilated = blocked.clone();
        for row in 0..rows as isize {
            for col in 0..cols as isize {
                if !blocked[row as usize * cols + col as usize] {
                    continue;
                }
                for dr in -r..=r {
                    for dc in -r..=r {
                        if (dr * dr + dc * dc) as f32 * CELL_M * CELL_M > radius_m * radius_m + 1e-6
                        {
                            continue;
                        }
                        let (rr, cc) = (row + dr, col + dc);
                        if rr >= 0 && cc >= 0 && (rr as usize) < rows && (cc as usize) < cols {
                            dilated[rr as usize * cols + cc as usize] = true;
                        }
                    }
                }
            }
        }
        let walkable: Vec<bool> = (0..cols * rows).map(|i| floor[i] && !dilated[i]).collect();
        let free = largest_component(&walkable, cols, rows);
        FreeSpace {
            origin,
            cols,
            rows,
            free,
            floor_y: fy,
        }
    }

    pub fn cell_of(&self, x: f32, z: f32) -> Option<(usize, usize)> {
        let c = ((x - self.origin.x) / CELL_M).floor();
        let r = ((z - self.origin.y) / CELL_M).floor();
        (c >= 0.0 && r >= 0.0 && (c as usize) < self.cols && (r as usize) < self.rows)
            .then_some((r as usize, c as usize))
    }

    pub fn is_free(&self, x: f32, z: f32) -> bool {
        self.cell_of(x, z)
            .map(|(r, c)| self.free[r * self.cols + c])
            .unwrap_or(false)
    }

    pub fn cell_centre(&self, row: usize, col: usize) -> Vec2 {
        self.origin + Vec2::new((col as f32 + 0.5) * CELL_M, (row as f32 + 0.5) * CELL_M)
    }

    pub fn free_area_m2(&self) -> f32 {
        self.free.iter().filter(|&&f| f).count() as f32 * CELL_M * CELL_M
    }

    /// A uniformly random free position (cell centre).
    pub fn sample_free<R: Rng>(&self, rng: &mut R) -> Option<Vec2> {
        let cells: Vec<usize> = (0..self.free.len()).filter(|&i| self.free[i]).collect();
        if cells.is_empty() {
            return None;
        }
        let i = cells[rng.random_range(0..cells.len())];
        Some(self.cell_centre(i / self.cols, i % self.cols))
    }

    /// A random free position with at least `clearance_m` of free space around it (so a start
    /// pose does not face an obstacle at arm's length); falls back to any free position.
    pub fn sample_clear<R: Rng>(&self, rng: &mut R, clearance_m: f32) -> Option<Vec2> {
        let r = (clearance_m / CELL_M).ceil() as isize;
        let clear = |i: usize| {
            let (row, col) = ((i / self.cols) as isize, (i % self.cols) as isize);
            (-r..=r).all(|dr| {
                (-r..=r).all(|dc| {
                    let (rr, cc) = (row + dr, col + dc);
                    dr * dr + dc * dc > r * r
                        || (rr >= 0
                            && cc >= 0
                            && (rr as usize) < self.rows
                            && (cc as usize) < self.cols
                            && self.free[rr as usize * self.cols + cc as usize])
                })
            })
        };
        let cells: Vec<usize> = (0..self.free.len())
            .filter(|&i| self.free[i] && clear(i))
            .collect();
        if cells.is_empty() {
            return self.sample_free(rng);
        }
        let i = cells[rng.random_range(0..cells.len())];
        Some(self.cell_centre(i / self.cols, i % self.cols))
    }

    /// Whether every free cell can reach every other (4-connectivity).
    pub fn is_connected(&self) -> bool {
        let comp = largest_component(&self.free, self.cols, self.rows);
        comp == self.free
    }

    /// Moves from `from` towards `to` in 1 cm sub-steps; when blocked, slides along the free
    /// axis (x or z) as Habitat-Sim's navmesh does. Returns the reached position and whether
    /// the motion was blocked.
    pub fn slide(&self, from: Vec2, to: Vec2) -> (Vec2, bool) {
        let delta = to - from;
        let steps = ((delta.length() / 0.01).ceil() as usize).max(1);
        let step = delta / steps as f32;
        let mut p = from;
        let mut collided = false;
        for _ in 0..steps {
            let full = p + step;
            if self.is_free(full.x, full.y) {
                p = full;
                continue;
            }
            collided = true;
            let along_x = p + Vec2::new(step.x, 0.0);
            let along_z = p + Vec2::new(0.0, step.y);
            let x_ok = step.x != 0.0 && self.is_free(along_x.x, along_x.y);
            let z_ok = step.y != 0.0 && self.is_free(along_z.x, along_z.y);
            match (x_ok, z_ok) {
                (true, true) if step.x.abs() >= step.y.abs() => p = along_x,
                (true, true) => p = along_z,
                (true, false) => p = along_x,
                (false, true) => p = along_z,
                (false, false) => break,
            }
        }
        (p, collided)
    }
}

/// Marks the cells whose centres lie inside the triangle's footprint on the floor plane,
/// plus the cells its edges pass through (so thin walls seen edge-on still block).
fn rasterize_xz(tri: [Vec3; 3], origin: Vec2, cols: usize, rows: usize, grid: &mut [bool]) {
    let p: Vec<Vec2> = tri.iter().map(|v| Vec2::new(v.x, v.z)).collect();
    let lo = p[0].min(p[1]).min(p[2]);
    let hi = p[0].max(p[1]).max(p[2]);
    let c0 = (((lo.x - origin.x) / CELL_M).floor().max(0.0)) as usize;
    let r0 = (((lo.y - origin.y) / CELL_M).floor().max(0.0)) as usize;
    let c1 = ((((hi.x - origin.x) / CELL_M).floor()) as usize).min(cols - 1);
    let r1 = ((((hi.y - origin.y) / CELL_M).floor()) as usize).min(rows - 1);
    let edge = |a: Vec2, b: Vec2, q: Vec2| (b - a).perp_dot(q - a);
    let area = edge(p[0], p[1], p[2]);
    for r in r0..=r1 {
        for c in c0..=c1 {
            let q = origin + Vec2::new((c as f32 + 0.5) * CELL_M, (r as f32 + 0.5) * CELL_M);
            let inside = if area.abs() > 1e-9 {
                let (e0, e1, e2) = (
                    edge(p[0], p[1], q),
                    edge(p[1], p[2], q),
                    edge(p[2], p[0], q),
                );
                (e0 >= 0.0 && e1 >= 0.0 && e2 >= 0.0) || (e0 <= 0.0 && e1 <= 0.0 && e2 <= 0.0)
            } else {
                false
            };
            if inside {
                grid[r * cols + c] = true;
            }
        }
    }
    // edges, sampled at half a cell
    for k in 0..3 {
        let (a, b) = (p[k], p[(k + 1) % 3]);
        let n = ((b - a).length() / (CELL_M * 0.5)).ceil() as usize + 1;
        for s in 0..=n {
            let q = a + (b - a) * (s as f32 / n as f32);
            let c = ((q.x - origin.x) / CELL_M).floor();
            let r = ((q.y - origin.y) / CELL_M).floor();
            if c >= 0.0 && r >= 0.0 && (c as usize) < cols && (r as usize) < rows {
                grid[r as usize * cols + c as usize] = true;
            }
        }
    }
}

/// Keeps only the largest 4-connected region of `true` cells.
fn largest_component(cells: &[bool], cols: usize, rows: usize) -> Vec<bool> {
    let mut label = vec![0u32; cells.len()];
    let mut best = (0u32, 0usize);
    let mut next = 0u32;
    let mut stack = Vec::new();
    for start in 0..cells.len() {
        if !cells[start] || label[start] != 0 {
            continue;
        }
        next += 1;
        let mut size = 0;
        label[start] = next;
        stack.push(start);
        while let Some(i) = stack.pop() {
            size += 1;
            let (r, c) = (i / cols, i % cols);
            let mut visit = |j: usize| {
                if cells[j] && label[j] == 0 {
                    label[j] = next;
                    stack.push(j);
                }
            };
            if c > 0 {
                visit(i - 1);
            }
            if c + 1 < cols {
                visit(i + 1);
            }
            if r > 0 {
                visit(i - cols);
            }
            if r + 1 < rows {
                visit(i + cols);
            }
        }
        if size > best.1 {
            best = (next, size);
        }
    }
    label.iter().map(|&l| l != 0 && l == best.0).collect()
}
