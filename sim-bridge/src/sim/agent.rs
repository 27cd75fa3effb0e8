//! A Habitat-style agent: a cylinder on the floor with a camera at a fixed height, moved by
//! discrete primitives with sliding collision.

use super::navmesh::FreeSpace;
use crate::wire::{Pose, Primitive};
use glam::{Mat3, Quat, Vec2, Vec3};

/// Habitat-Sim's defaults.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AgentConfig {
    pub camera_height_m: f32,
    pub radius_m: f32,
    pub forward_step_m: f32,
    pub turn_step_rad: f32,
}

impl Default for AgentConfig {
    fn default() -> Self {
        AgentConfig {
            camera_height_m: 1.5,
            radius_m: 0.1,
            forward_step_m: 0.25,
            turn_step_rad: 10f32.to_radians(),
        }
    }
}

/// Position on the floor plane (world x, z) and heading. Yaw 0 looks along world −z;
/// positive yaw turns left (counter-clockwise seen from above).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AgentState {
    pub position_xz: Vec2,
    pub yaw_rad: f32,
}

impl AgentState {
    /// Unit heading on the floor plane, as world (x, z).
    pub fn forward_xz(&self) -> Vec2 {
        Vec2::new(-self.yaw_rad.sin(), -self.yaw_rad.cos())
    }

    /// `world_from_camera` with OpenCV camera axes: x right, y down, z forward.
    pub fn world_from_camera(&self, floor_y: f32, config: &AgentConfig) -> Pose {
        camera_pose(
            Vec3::new(
                self.position_xz.x,
                floor_y + config.camera_height_m,
                self.position_xz.y,
            ),
            self.yaw_rad,
        )
    }
}

/// A level camera at `position` looking along yaw (0 = world −z, positive = left).
pub fn camera_pose(position: Vec3, yaw_rad: f32) -> Pose {
    let forward = Vec3::new(-yaw_rad.sin(), 0.0, -yaw_rad.cos());
    let down = Vec3::NEG_Y;
    let right = down.cross(forward); // right-handed: right × down = forward
    let rotation = Quat::from_mat3(&Mat3::from_cols(right, down, forward)).normalize();
    Pose::from_glam(position, rotation)
}

/// Result of one primitive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Motion {
    pub collided: bool,
    /// Distance actually travelled on the floor, metres.
    pub travelled_m: f32,
}

/// Applies a primitive, scaled by `fraction` (1.0 for a whole lock-step primitive; a
/// real-time run applies it in slices).
pub fn apply(
    state: &mut AgentState,
    primitive: Primitive,
    fraction: f32,
    config: &AgentConfig,
    free: &FreeSpace,
) -> Motion {
    match primitive {
        Primitive::MoveForward => {
            let target = state.position_xz + state.forward_xz() * config.forward_step_m * fraction;
            let (reached, collided) = free.slide(state.position_xz, target);
            let travelled_m = (reached - state.position_xz).length();
            state.position_xz = reached;
            Motion {
                collided,
                travelled_m,
            }
        }
        Primitive::TurnLeft | Primitive::TurnRight => {
            let sign = if primitive == Primitive::TurnLeft {
                1.0
            } else {
                -1.0
            };
            state.yaw_rad = wrap_angle(state.yaw_rad + sign * config.turn_step_rad * fraction);
            Motion {
                collided: false,
                travelled_m: 0.0,
            }
        }
        Primitive::Stop => Motion {
            collided: false,
            travelled_m: 0.0,
        },
    }
}

/// Wraps to (−π, π].
pub fn wrap_angle(a: f32) -> f32 {
    let two_pi = std::f32::consts::TAU;
    let mut a = a % two_pi;
    if a <= -std::f32::consts::PI {
        a += two_pi;
    } else if a > std::f32::consts::PI {
        a -= two_pi;
    }
    a
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn camera_axes_follow_opencv_and_yaw() {
        let pose = camera_pose(Vec3::new(1.0, 1.5, 2.0), 0.0);
        let r = pose.rotation();
        assert!(
            (r * Vec3::Z - Vec3::NEG_Z).length() < 1e-6,
            "z forward looks along world -z"
        );
        assert!((r * Vec3::Y - Vec3::NEG_Y).length() < 1e-6, "y down");
        assert!((r * Vec3::X - Vec3::X).length() < 1e-6, "x right");
        let left = camera_pose(Vec3::ZERO, std::f32::consts::FRAC_PI_2).rotation();
        assert!(
            (left * Vec3::Z - Vec3::NEG_X).length() < 1e-6,
            "a left turn of 90° looks along -x"
        );
        assert!(pose.validate().is_ok());
    }

    #[test]
    fn wrap_angle_stays_in_range() {
        for k in -20..20 {
            let a = wrap_angle(k as f32 * 1.3);
            assert!(a > -std::f32::consts::PI - 1e-6 && a <= std::f32::consts::PI + 1e-6);
        }
    }
}
