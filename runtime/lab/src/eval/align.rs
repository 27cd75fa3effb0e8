//! Aligning an estimated trajectory (COLMAP's model, defined only up to a similarity) to
//! ground truth: `world_from_model`, a rotation, a uniform scale and a translation.
//!
//! The rotation is the average of the per-camera rotations `world_from_camera ·
//! camera_from_model` (well defined even when the cameras barely move, as when an agent
//! turns on the spot); scale and translation then follow from the camera centres by least
//! squares. With (almost) no baseline the scale is unobservable and left at 1: the aligned
//! centres coincide with the true one either way.

use glam::{Quat, Vec3};
use vantage_sim_bridge::wire::Pose;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Similarity {
    pub rotation: Quat,
    pub scale: f32,
    pub translation: Vec3,
}

impl Similarity {
    pub const IDENTITY: Similarity = Similarity {
        rotation: Quat::IDENTITY,
        scale: 1.0,
        translation: Vec3::ZERO,
    };

    pub fn apply_point(&self, p: Vec3) -> Vec3 {
        self.scale * (self.rotation * p) + self.translation
    }

    /// `world_from_camera` for a camera given as `model_from_camera`.
    pub fn apply_pose(&self, model_from_camera: &Pose) -> Pose {
        Pose::from_glam(
            self.apply_point(model_from_camera.translation()),
            (self.rotation * model_from_camera.rotation()).normalize(),
        )
    }
}

/// Camera centres spread below this (metres, RMS about their mean) give no scale.
const MIN_BASELINE: f32 = 1e-4;

/// The similarity taking `model` poses onto `world` poses (pairs in the same order).
/// `None` for no pairs.
pub fn align(model: &[Pose], world: &[Pose]) -> Option<Similarity> {
    assert_eq!(model.len(), world.len(), "pairs of poses");
    if model.is_empty() {
        return None;
    }
    // rotation: quaternion mean of world_from_model estimates, signs made consistent
    let mut sum = glam::Vec4::ZERO;
    let mut reference: Option<glam::Vec4> = None;
    for (m, w) in model.iter().zip(world) {
        let q: glam::Vec4 = (w.rotation() * m.rotation().inverse()).normalize().into();
        let r = *reference.get_or_insert(q);
        sum += if q.dot(r) < 0.0 { -q } else { q };
    }
    let rotation = Quat::from_vec4(sum).normalize();
    let n = model.len() as f32;
    let mean = |ps: &[Pose]| ps.iter().map(|p| p.translation()).sum::<Vec3>() / n;
    let (cm, cw) = (mean(model), mean(world));
    let (mut num, mut den) = (0.0f32, 0.0f32);
    for (m, w) in model.iter().zip(world) {
        let a = rotation * (m.translation() - cm);
        num += a.dot(w.translation() - cw);
        den += a.length_squared();
    }
    let scale = if (den / n).sqrt() > MIN_BASELINE && num > 0.0 {
        num / den
    } else {
        1.0
    };
    Some(Similarity {
        rotation,
        scale,
        translation: cw - scale * (rotation * cm),
    })
}

/// Mean camera-centre error (metres) and mean rotation error (degrees) of `estimate`
/// against `truth`.
pub fn pose_errors(estimate: &[Pose], truth: &[Pose]) -> (f32, f32) {
    if estimate.is_empty() {
        return (0.0, 0.0);
    }
    let n = estimate.len() as f32;
    let mut centre = 0.0;
    let mut angle = 0.0;
    for (e, t) in estimate.iter().zip(truth) {
        centre += e.translation().distance(t.translation());
        angle += e.rotation().angle_between(t.rotation()).to_degrees();
    }
    (centre / n, angle / n)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(x: f32, z: f32, yaw: f32) -> Pose {
        Pose::from_glam(Vec3::new(x, 1.5, z), Quat::from_rotation_y(yaw))
    }

    #[test]
    fn recovers_a_known_similarity() {
        let truth = [
            pose(0.0, 0.0, 0.0),
            pose(1.0, 0.2, 0.3),
            pose(0.5, 1.5, -1.0),
            pose(-0.7, 0.9, 2.0),
        ];
        let s = Similarity {
            rotation: Quat::from_euler(glam::EulerRot::XYZ, 0.4, -1.1, 0.3),
            scale: 0.37,
            translation: Vec3::new(2.0, -1.0, 0.5),
        };
        // model = s⁻¹(world)
        let inv_r = s.rotation.inverse();
        let model: Vec<Pose> = truth
            .iter()
            .map(|p| {
                Pose::from_glam(
                    inv_r * (p.translation() - s.translation) / s.scale,
                    inv_r * p.rotation(),
                )
            })
            .collect();
        let a = align(&model, &truth).unwrap();
        assert!((a.scale - s.scale).abs() < 1e-4, "{a:?}");
        assert!(a.rotation.angle_between(s.rotation) < 1e-4);
        let back: Vec<Pose> = model.iter().map(|m| a.apply_pose(m)).collect();
        let (c, r) = pose_errors(&back, &truth);
        assert!(c < 1e-4 && r < 1e-2, "{c} m, {r}°");
    }

    #[test]
    fn turning_on_the_spot_keeps_unit_scale() {
        let truth = [
            pose(1.0, 2.0, 0.0),
            pose(1.0, 2.0, 0.5),
            pose(1.0, 2.0, 1.0),
        ];
        let model: Vec<Pose> = truth
            .iter()
            .map(|p| Pose::from_glam(Vec3::new(5.0, 0.0, 0.0), p.rotation()))
            .collect();
        let a = align(&model, &truth).unwrap();
        assert_eq!(a.scale, 1.0);
        let back: Vec<Pose> = model.iter().map(|m| a.apply_pose(m)).collect();
        let (c, r) = pose_errors(&back, &truth);
        assert!(c < 1e-5 && r < 1e-2, "{c} m, {r}°");
        assert!(align(&[], &[]).is_none());
    }
}
