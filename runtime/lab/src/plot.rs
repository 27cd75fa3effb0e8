//! Top-down trajectory plot: free space in grey, the path in blue, keyframes in red, and
//! an orange ring where a step was blocked (so a collision count can be traced to a place).

use anyhow::Result;
use std::path::Path;
use vantage_sim_bridge::sim::navmesh::FreeSpace;
use vantage_sim_bridge::wire::Pose;

pub fn trajectory_png(
    path: &Path,
    free: &FreeSpace,
    trajectory: &[Pose],
    keyframes: &[Pose],
    collision_frames: &[usize],
) -> Result<()> {
    let scale = 4usize; // pixels per 5 cm cell
    let (w, h) = (free.cols * scale, free.rows * scale);
    let mut rgb = vec![255u8; w * h * 3];
    for r in 0..free.rows {
        for c in 0..free.cols {
            let v = if free.free[r * free.cols + c] {
                225
            } else {
                90
            };
            for y in r * scale..(r + 1) * scale {
                for x in c * scale..(c + 1) * scale {
                    rgb[3 * (y * w + x)..3 * (y * w + x) + 3].fill(v);
                }
            }
        }
    }
    // `inner` > 0 leaves a hole: a ring
    let mut dot = |p: &Pose, colour: [u8; 3], radius: isize, inner: isize| {
        let t = p.translation();
        let x = ((t.x - free.origin.x) / vantage_sim_bridge::sim::navmesh::CELL_M * scale as f32)
            as isize;
        let y = ((t.z - free.origin.y) / vantage_sim_bridge::sim::navmesh::CELL_M * scale as f32)
            as isize;
        for dy in -radius..=radius {
            for dx in -radius..=radius {
                let (px, py) = (x + dx, y + dy);
                if px >= 0
                    && py >= 0
                    && (px as usize) < w
                    && (py as usize) < h
                    && dx * dx + dy * dy <= radius * radius
                    && dx * dx + dy * dy >= inner * inner
                {
                    let i = 3 * (py as usize * w + px as usize);
                    rgb[i..i + 3].copy_from_slice(&colour);
                }
            }
        }
    };
    for p in trajectory {
        dot(p, [40, 90, 220], 2, 0);
    }
    for p in keyframes {
        dot(p, [220, 30, 30], 5, 0);
    }
    for p in collision_frames.iter().filter_map(|&i| trajectory.get(i)) {
        dot(p, [245, 140, 0], 10, 7);
    }
    Ok(vantage_runtime::files::write_png_rgb(
        path, &rgb, w as u32, h as u32,
    )?)
}
