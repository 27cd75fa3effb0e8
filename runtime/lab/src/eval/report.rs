//! The evaluation's report folder: `result.json`, renders beside ground truth at every
//! held-out pose for each pose condition, and the top-down trajectory.

use super::{EvalError, Evaluated};
use std::path::Path;

fn report_err(e: impl std::fmt::Display) -> EvalError {
    EvalError::Report(e.to_string())
}

/// `[render | truth]`, each enlarged by nearest neighbour to at least 128 px high.
pub fn side_by_side(render: &[u8], truth: &[u8], w: u32, h: u32) -> (Vec<u8>, u32, u32) {
    let s = 128u32.div_ceil(h).max(1);
    let (ow, oh) = (2 * w * s + s, h * s);
    let mut img = vec![255u8; (ow * oh * 3) as usize];
    for y in 0..oh {
        for x in 0..ow {
            let (src, xx) = if x < w * s {
                (render, x / s)
            } else if x >= w * s + s {
                (truth, (x - w * s - s) / s)
            } else {
                continue;
            };
            let si = ((y / s) * w + xx) as usize * 3;
            let di = (y * ow + x) as usize * 3;
            img[di..di + 3].copy_from_slice(&src[si..si + 3]);
        }
    }
    (img, ow, oh)
}

pub fn write(dir: &Path, e: &Evaluated) -> Result<(), EvalError> {
    std::fs::create_dir_all(dir.join("renders")).map_err(super::io(dir))?;
    let (w, h) = e.held_out.map_size();
    let mut conditions = vec![("gt", &e.renders_gt)];
    if let Some(r) = &e.renders_colmap {
        conditions.push(("colmap", r));
    }
    for (name, renders) in conditions {
        for (i, (r, t)) in renders.iter().zip(&e.held_out.truth).enumerate() {
            let (img, ow, oh) = side_by_side(r, t, w, h);
            vantage_runtime::files::write_png_rgb(
                &dir.join(format!("renders/{name}_{i}.png")),
                &img,
                ow,
                oh,
            )
            .map_err(report_err)?;
        }
    }
    let keyframe_poses: Vec<_> = e
        .capture
        .keyframes
        .iter()
        .map(|k| k.header.world_from_camera)
        .collect();
    crate::plot::trajectory_png(
        &dir.join("trajectory.png"),
        &e.sim.free,
        &e.capture.trajectory,
        &keyframe_poses,
    )
    .map_err(report_err)?;
    vantage_runtime::files::write_atomic(&dir.join("map.ply"), &e.map_ply).map_err(report_err)?;
    let json = serde_json::to_string_pretty(&e.result).map_err(report_err)?;
    vantage_runtime::files::write_atomic(&dir.join("result.json"), json.as_bytes())
        .map_err(report_err)
}
