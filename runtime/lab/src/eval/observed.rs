//! Which pixels of a view show surface a keyframe saw: the evaluation's observed mask
//! (completeness apart from fidelity) and the quality benchmark's capture ceiling.

use glam::Vec3;
use vantage_runtime::keyframes::splat::camera_of;
use vantage_sim_bridge::sim::Observation;
use vantage_sim_bridge::wire::Intrinsics;

/// What the nearest keyframe that saw world point `x` recorded there (its pixel's colour), or
/// None when none saw it. A keyframe saw `x` when it lies in its image, in front of it, within
/// 5 cm + 2 % of its depth there, and (when the surface normal `n` is known) on the side the
/// keyframe looks at — a wall is 10 cm thick, so without the side test its far face would
/// count as seen by a keyframe that saw the near one.
pub fn seen_by(
    x: Vec3,
    n: Option<Vec3>,
    keyframes: &[Observation],
    k: &Intrinsics,
    w: u32,
    h: u32,
) -> Option<[u8; 3]> {
    let mut nearest: Option<(f32, [u8; 3])> = None;
    for kf in keyframes {
        let pose = &kf.world_from_camera;
        if n.is_some_and(|n| n.dot(pose.translation() - x) <= 0.0) {
            continue;
        }
        let p = pose.rotation().inverse() * (x - pose.translation());
        if p.z <= 0.05 {
            continue;
        }
        let (u, v) = (k.fx * p.x / p.z + k.cx, k.fy * p.y / p.z + k.cy);
        if u < -0.5 || v < -0.5 || u > w as f32 - 0.5 || v > h as f32 - 0.5 {
            continue;
        }
        let (ui, vi) = ((u + 0.5) as u32, (v + 0.5) as u32);
        let i = (vi.min(h - 1) * w + ui.min(w - 1)) as usize;
        let d = kf.depth_m[i];
        if d > 0.0 && (d - p.z).abs() < 0.05 + 0.02 * p.z && nearest.is_none_or(|(z, _)| p.z < z) {
            let c = &kf.rgb[i * 3..i * 3 + 3];
            nearest = Some((p.z, [c[0], c[1], c[2]]));
        }
    }
    nearest.map(|(_, c)| c)
}

/// The observed pixels of a view from its true depth: for each, what the nearest keyframe
/// that saw its surface point recorded (None: unobserved).
pub fn observed(
    view: &Observation,
    keyframes: &[Observation],
    k: &Intrinsics,
    w: u32,
    h: u32,
) -> Vec<Option<[u8; 3]>> {
    let cam = camera_of(&view.world_from_camera, k, w, h, 1);
    (0..(w * h) as usize)
        .map(|i| {
            let (x, y) = (i as u32 % w, i as u32 / w);
            let p = cam.back_project(&view.depth_m, x, y)?;
            let n = cam
                .surface_normal(&view.depth_m, x, y)
                .map(|n| cam.rotation * n);
            seen_by(cam.centre + cam.rotation * p, n, keyframes, k, w, h)
        })
        .collect()
}

/// A mask at `1/factor` of the size: a coarse pixel is observed when at least half of its
/// `factor × factor` pixels are.
pub fn downsample_mask(observed: &[bool], width: u32, height: u32, factor: u32) -> Vec<bool> {
    let f = factor.max(1);
    let (w, h) = (width / f, height / f);
    let mut out = Vec::with_capacity((w * h) as usize);
    for y in 0..h {
        for x in 0..w {
            let mut n = 0;
            for dy in 0..f {
                for dx in 0..f {
                    n += observed[((y * f + dy) * width + x * f + dx) as usize] as u32;
                }
            }
            out.push(2 * n >= f * f);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use vantage_sim_bridge::sim::agent::camera_pose;

    fn facing_wall(position: Vec3, yaw: f32, depth: f32) -> Observation {
        Observation {
            world_from_camera: camera_pose(position, yaw),
            rgb: vec![0; 16 * 16 * 3],
            depth_m: vec![depth; 16 * 16],
        }
    }

    #[test]
    fn the_far_face_of_a_wall_is_not_observed_by_a_keyframe_that_saw_the_near_one() {
        let k = Intrinsics {
            fx: 16.0,
            fy: 16.0,
            cx: 7.5,
            cy: 7.5,
        };
        // a 10 cm wall between z = −2 and −2.1; the keyframe 4 m in front of its near face
        let keyframe = facing_wall(Vec3::new(0.0, 1.5, 2.0), 0.0, 4.0);
        // the same side: every pixel observed
        let beside = facing_wall(Vec3::new(0.1, 1.5, 1.0), 0.0, 3.0);
        let mask = observed(&beside, std::slice::from_ref(&keyframe), &k, 16, 16);
        assert!(mask.iter().all(|m| m.is_some()), "the near face was seen");
        // what was recorded comes from the nearest keyframe that saw it
        let mut nearer = facing_wall(Vec3::new(0.0, 1.5, 0.0), 0.0, 2.0);
        nearer.rgb.fill(200);
        let seen = observed(&beside, &[keyframe.clone(), nearer], &k, 16, 16);
        // the centre is in both keyframes' images, the corners only in the farther one's
        assert_eq!(seen[8 * 16 + 8], Some([200; 3]));
        assert_eq!(seen[0], Some([0; 3]));
        // behind the wall, facing its far face 2 m away: within the depth tolerance of the
        // near face (0.1 m < 5 cm + 2 % of 4.1 m), so only the side test refuses it; the
        // border pixels have no normal and keep the depth test alone
        let behind = facing_wall(Vec3::new(0.0, 1.5, -4.1), std::f32::consts::PI, 2.0);
        let mask = observed(&behind, std::slice::from_ref(&keyframe), &k, 16, 16);
        let inner = (1..15)
            .flat_map(|y| (1..15).map(move |x| y * 16 + x))
            .filter(|&i| mask[i].is_some())
            .count();
        assert_eq!(inner, 0, "the far face was never seen");
    }

    #[test]
    fn a_coarse_pixel_is_observed_when_half_its_pixels_are() {
        // 4×2 → 2×1 at factor 2: the left block has 2 of 4 observed, the right 1 of 4
        let m = [true, false, true, false, true, false, false, false];
        assert_eq!(downsample_mask(&m, 4, 2, 2), vec![true, false]);
    }
}
