//! The evaluation's report folder: `result.json`, `map.ply`, the top-down trajectory, and
//! per pose condition the scene views as map | truth | observed mask and the first
//! trajectory hold-out views as map | truth.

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

/// `[render | truth | mask]` (the mask white where observed), enlarged like
/// [`side_by_side`].
pub fn triptych(render: &[u8], truth: &[u8], mask: &[bool], w: u32, h: u32) -> (Vec<u8>, u32, u32) {
    let m: Vec<u8> = mask
        .iter()
        .flat_map(|&o| [if o { 255 } else { 0 }; 3])
        .collect();
    let (pair, pw, ph) = side_by_side(render, truth, w, h);
    let (mask_img, mw, _) = side_by_side(&m, &m, w, h);
    let s = ph / h;
    let mask_w = (mw - s) / 2;
    let ow = pw + s + mask_w;
    let mut img = vec![255u8; (ow * ph * 3) as usize];
    for y in 0..ph {
        let row = |img: &[u8], iw: u32, x0: u32, n: u32| {
            let i = ((y * iw + x0) * 3) as usize;
            img[i..i + (n * 3) as usize].to_vec()
        };
        let d = (y * ow * 3) as usize;
        img[d..d + (pw * 3) as usize].copy_from_slice(&row(&pair, pw, 0, pw));
        let d2 = d + ((pw + s) * 3) as usize;
        img[d2..d2 + (mask_w * 3) as usize].copy_from_slice(&row(&mask_img, mw, 0, mask_w));
    }
    (img, ow, ph)
}

/// Trajectory hold-out views written per condition (the scene views are written in full).
const TRAJECTORY_PICTURES: usize = 8;

pub fn write(dir: &Path, e: &Evaluated) -> Result<(), EvalError> {
    std::fs::create_dir_all(dir.join("renders")).map_err(super::io(dir))?;
    let (w, h) = e.scene_views.map_size();
    let mut conditions = vec![("gt", &e.renders_gt)];
    if let Some(r) = &e.renders_colmap {
        conditions.push(("colmap", r));
    }
    let png = |name: String, (img, ow, oh): (Vec<u8>, u32, u32)| {
        vantage_runtime::files::write_png_rgb(&dir.join("renders").join(name), &img, ow, oh)
            .map_err(report_err)
    };
    for (name, r) in conditions {
        for (i, ((render, truth), mask)) in r
            .scene
            .iter()
            .zip(&e.scene_views.truth)
            .zip(&r.observed)
            .enumerate()
        {
            png(
                format!("{name}_scene_{i:02}.png"),
                triptych(render, truth, mask, w, h),
            )?;
        }
        for (i, (render, truth)) in r
            .trajectory
            .iter()
            .zip(&e.trajectory_views.truth)
            .take(TRAJECTORY_PICTURES)
            .enumerate()
        {
            png(
                format!("{name}_trajectory_{i:02}.png"),
                side_by_side(render, truth, w, h),
            )?;
        }
    }
    let keyframe_poses: Vec<_> = e
        .capture
        .mapped_with_index()
        .map(|(_, k)| k.header.world_from_camera)
        .collect();
    crate::plot::trajectory_png(
        &dir.join("trajectory.png"),
        &e.sim.free,
        &e.capture.trajectory,
        &keyframe_poses,
        &e.capture.collision_frames,
    )
    .map_err(report_err)?;
    vantage_runtime::files::write_atomic(&dir.join("map.ply"), &e.map_ply).map_err(report_err)?;
    let json = serde_json::to_string_pretty(&e.result).map_err(report_err)?;
    vantage_runtime::files::write_atomic(&dir.join("result.json"), json.as_bytes())
        .map_err(report_err)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_triptych_shows_the_mask_beside_the_pair() {
        // 2×1 views: render red, truth green, mask (observed, not)
        let (render, truth) = ([255u8, 0, 0, 255, 0, 0], [0u8, 255, 0, 0, 255, 0]);
        let (img, w, h) = triptych(&render, &truth, &[true, false], 2, 1);
        let s = 128; // enlarged to 128 px high
        assert_eq!(h, s);
        assert_eq!(w, 2 * 2 * s + s + s + 2 * s);
        let px = |x: u32| &img[(x * 3) as usize..(x * 3 + 3) as usize];
        assert_eq!(px(0), [255, 0, 0]);
        assert_eq!(px(2 * s + s), [0, 255, 0]);
        let mask0 = 2 * 2 * s + s + s;
        assert_eq!(px(mask0), [255, 255, 255]);
        assert_eq!(px(mask0 + s), [0, 0, 0]);
    }
}
