//! Exports of a capture so other reconstruction systems train on the same frames: a COLMAP
//! text model (`sparse/0/{cameras,images,points3D}.txt`, points from depth) and a
//! nerfstudio / Instant-NGP `transforms.json`, both beside `images/NNNNN.png`.
//!
//! Conventions: ours and COLMAP's camera axes are OpenCV's (x right, y down, z forward)
//! with pixel centres at integers for us and at +0.5 for COLMAP and nerfstudio; COLMAP
//! stores `camera_from_world`; nerfstudio stores `world_from_camera` with OpenGL camera
//! axes (x right, y up, z backward), i.e. our y and z axes negated.

use super::{io, EvalError};
use glam::{Mat4, Vec3};
use serde::{Deserialize, Serialize};
use std::path::Path;
use vantage_sim_bridge::wire::OwnedFrame;
use vantage_sim_bridge::wire::{Intrinsics, Pose};

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ExportFormat {
    Colmap,
    Nerfstudio,
}

fn write(path: &Path, bytes: &[u8]) -> Result<(), EvalError> {
    vantage_runtime::files::write_atomic(path, bytes)
        .map_err(|e| EvalError::Report(format!("{e:#}")))
}

fn write_images(dir: &Path, frames: &[OwnedFrame]) -> Result<(), EvalError> {
    std::fs::create_dir_all(dir.join("images")).map_err(io(dir))?;
    for (i, f) in frames.iter().enumerate() {
        let v = f.view();
        vantage_runtime::files::write_png_rgb(
            &dir.join(format!("images/{i:05}.png")),
            v.rgb,
            f.header.width,
            f.header.height,
        )
        .map_err(|e| EvalError::Report(format!("{e:#}")))?;
    }
    Ok(())
}

/// Every `stride`-th pixel with depth, back-projected to the world with its colour.
pub fn depth_points(frame: &OwnedFrame, stride: u32) -> Vec<(Vec3, [u8; 3])> {
    let v = frame.view();
    let h = frame.header;
    let Some(depth) = v.depth_mm else {
        return Vec::new();
    };
    let k = h.intrinsics;
    let pose = h.world_from_camera;
    let (r, t) = (pose.rotation(), pose.translation());
    let mut out = Vec::new();
    for y in (0..h.height).step_by(stride.max(1) as usize) {
        for x in (0..h.width).step_by(stride.max(1) as usize) {
            let i = (y * h.width + x) as usize;
            let d = depth[i] as f32 / 1000.0;
            if d <= 0.0 {
                continue;
            }
            let pc = Vec3::new(
                (x as f32 - k.cx) / k.fx * d,
                (y as f32 - k.cy) / k.fy * d,
                d,
            );
            out.push((
                r * pc + t,
                [v.rgb[3 * i], v.rgb[3 * i + 1], v.rgb[3 * i + 2]],
            ));
        }
    }
    out
}

/// A COLMAP text model of the capture with its true poses.
pub fn colmap(dir: &Path, frames: &[OwnedFrame], points_stride: u32) -> Result<(), EvalError> {
    let Some(first) = frames.first() else {
        return Err(EvalError::Invalid(
            "the capture has no keyframes: nothing to export (more --steps?)".into(),
        ));
    };
    write_images(dir, frames)?;
    let sparse = dir.join("sparse").join("0");
    std::fs::create_dir_all(&sparse).map_err(io(&sparse))?;
    let (w, h, k) = (
        first.header.width,
        first.header.height,
        first.header.intrinsics,
    );
    let cameras = format!(
        "# Camera list with one line of data per camera:\n#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n1 PINHOLE {w} {h} {} {} {} {}\n",
        k.fx,
        k.fy,
        k.cx + 0.5,
        k.cy + 0.5
    );
    write(&sparse.join("cameras.txt"), cameras.as_bytes())?;
    let mut images = String::from(
        "# Image list with two lines of data per image:\n#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n#   POINTS2D[] as (X, Y, POINT3D_ID)\n",
    );
    for (i, f) in frames.iter().enumerate() {
        let p = f.header.world_from_camera;
        let q = p.rotation().inverse();
        let t = -(q * p.translation());
        images.push_str(&format!(
            "{} {} {} {} {} {} {} {} 1 {i:05}.png\n\n",
            i + 1,
            q.w,
            q.x,
            q.y,
            q.z,
            t.x,
            t.y,
            t.z
        ));
    }
    write(&sparse.join("images.txt"), images.as_bytes())?;
    let mut points = String::from(
        "# 3D point list with one line of data per point:\n#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n",
    );
    let mut id = 1;
    for f in frames {
        for (p, c) in depth_points(f, points_stride) {
            points.push_str(&format!(
                "{id} {} {} {} {} {} {} 0\n",
                p.x, p.y, p.z, c[0], c[1], c[2]
            ));
            id += 1;
        }
    }
    write(&sparse.join("points3D.txt"), points.as_bytes())
}

/// nerfstudio's `transforms.json` (also read by Instant-NGP).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Transforms {
    pub camera_model: String,
    pub fl_x: f32,
    pub fl_y: f32,
    pub cx: f32,
    pub cy: f32,
    pub w: u32,
    pub h: u32,
    /// Instant-NGP's horizontal field of view, radians.
    pub camera_angle_x: f32,
    pub k1: f32,
    pub k2: f32,
    pub p1: f32,
    pub p2: f32,
    pub frames: Vec<TransformFrame>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TransformFrame {
    pub file_path: String,
    /// `world_from_camera`, OpenGL camera axes, row-major.
    pub transform_matrix: [[f32; 4]; 4],
}

const OPENCV_FROM_OPENGL: Mat4 = Mat4::from_cols_array(&[
    1.0, 0.0, 0.0, 0.0, //
    0.0, -1.0, 0.0, 0.0, //
    0.0, 0.0, -1.0, 0.0, //
    0.0, 0.0, 0.0, 1.0,
]);

/// Our `world_from_camera` as nerfstudio's row-major OpenGL-camera matrix.
pub fn to_nerfstudio(pose: &Pose) -> [[f32; 4]; 4] {
    let m =
        Mat4::from_rotation_translation(pose.rotation(), pose.translation()) * OPENCV_FROM_OPENGL;
    let c = m.to_cols_array_2d();
    std::array::from_fn(|r| std::array::from_fn(|col| c[col][r]))
}

/// The inverse of [`to_nerfstudio`].
pub fn from_nerfstudio(m: &[[f32; 4]; 4]) -> Pose {
    let cols: [[f32; 4]; 4] = std::array::from_fn(|c| std::array::from_fn(|r| m[r][c]));
    let opencv = Mat4::from_cols_array_2d(&cols) * OPENCV_FROM_OPENGL;
    let (_, r, t) = opencv.to_scale_rotation_translation();
    Pose::from_glam(t, r)
}

pub fn transforms(frames: &[OwnedFrame]) -> Result<Transforms, EvalError> {
    let Some(first) = frames.first() else {
        return Err(EvalError::Invalid(
            "the capture has no keyframes: nothing to export (more --steps?)".into(),
        ));
    };
    let (w, h) = (first.header.width, first.header.height);
    let k: Intrinsics = first.header.intrinsics;
    Ok(Transforms {
        camera_model: "OPENCV".into(),
        fl_x: k.fx,
        fl_y: k.fy,
        cx: k.cx + 0.5,
        cy: k.cy + 0.5,
        w,
        h,
        camera_angle_x: 2.0 * (w as f32 / (2.0 * k.fx)).atan(),
        k1: 0.0,
        k2: 0.0,
        p1: 0.0,
        p2: 0.0,
        frames: frames
            .iter()
            .enumerate()
            .map(|(i, f)| TransformFrame {
                file_path: format!("images/{i:05}.png"),
                transform_matrix: to_nerfstudio(&f.header.world_from_camera),
            })
            .collect(),
    })
}

pub fn nerfstudio(dir: &Path, frames: &[OwnedFrame]) -> Result<(), EvalError> {
    let t = transforms(frames)?;
    write_images(dir, frames)?;
    let json = serde_json::to_string_pretty(&t).map_err(|e| EvalError::Report(e.to_string()))?;
    write(&dir.join("transforms.json"), json.as_bytes())
}

pub fn export(dir: &Path, frames: &[OwnedFrame], format: ExportFormat) -> Result<(), EvalError> {
    match format {
        ExportFormat::Colmap => colmap(dir, frames, 8),
        ExportFormat::Nerfstudio => nerfstudio(dir, frames),
    }
}

/// Parses a COLMAP `cameras.txt` with one PINHOLE camera: (width, height, fx, fy, cx, cy).
pub fn parse_pinhole_camera(text: &str) -> Result<(u32, u32, [f32; 4]), EvalError> {
    let line = text
        .lines()
        .find(|l| !l.starts_with('#') && !l.trim().is_empty())
        .ok_or_else(|| EvalError::Invalid("cameras.txt: no camera".into()))?;
    let f: Vec<&str> = line.split_whitespace().collect();
    let bad = || EvalError::Invalid(format!("cameras.txt: not a PINHOLE camera line: {line:?}"));
    if f.len() != 8 || f[1] != "PINHOLE" {
        return Err(bad());
    }
    let n = |i: usize| f[i].parse::<f32>().map_err(|_| bad());
    Ok((
        f[2].parse().map_err(|_| bad())?,
        f[3].parse().map_err(|_| bad())?,
        [n(4)?, n(5)?, n(6)?, n(7)?],
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Quat;

    #[test]
    fn nerfstudio_axes_on_a_hand_made_pose() {
        // camera at (1, 2, 3) looking along world +x: OpenCV z forward = world +x,
        // y down = world −y, so x right = y × z = world +z
        let r = Quat::from_mat3(&glam::Mat3::from_cols(
            Vec3::new(0.0, 0.0, 1.0),
            Vec3::new(0.0, -1.0, 0.0),
            Vec3::new(1.0, 0.0, 0.0),
        ));
        let pose = Pose::from_glam(Vec3::new(1.0, 2.0, 3.0), r);
        let m = to_nerfstudio(&pose);
        // OpenGL: x right (world +z), y up (world +y), z backward (world −x)
        let col = |c: usize| Vec3::new(m[0][c], m[1][c], m[2][c]);
        assert!(col(0).distance(Vec3::new(0.0, 0.0, 1.0)) < 1e-6);
        assert!(col(1).distance(Vec3::new(0.0, 1.0, 0.0)) < 1e-6);
        assert!(col(2).distance(Vec3::new(-1.0, 0.0, 0.0)) < 1e-6);
        assert_eq!([m[0][3], m[1][3], m[2][3]], [1.0, 2.0, 3.0]);
        assert_eq!(m[3], [0.0, 0.0, 0.0, 1.0]);
        let back = from_nerfstudio(&m);
        assert!(back.rotation().dot(pose.rotation()).abs() > 1.0 - 1e-6);
        assert!(back.translation().distance(pose.translation()) < 1e-6);
    }
}
