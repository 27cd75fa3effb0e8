//! The 3DGS mapper (`vantage-recon`) as the loop's keyframe sink: keyframes from shared
//! memory become mapper keyframes (optionally downsampled), a fixed number of iterations
//! follows each, and idle time between keyframes optimises further (continuous schedule).

use crate::keyframes::consumer::KeyframeSink;
use glam::Mat3;
use vantage_recon::gaussians::Camera;
use vantage_recon::mapper::{Mapper, MapperConfig};
use vantage_sim_bridge::wire::{FrameHeader, FrameView, Intrinsics, KeyframeHeader, Pose};

/// The mapper's camera for a frame of the given size (intrinsics scaled by `1/factor`).
pub fn camera_of(pose: &Pose, k: &Intrinsics, width: u32, height: u32, factor: u32) -> Camera {
    let f = factor.max(1) as f32;
    Camera {
        rotation: Mat3::from_quat(pose.rotation()),
        centre: pose.translation(),
        fx: k.fx / f,
        fy: k.fy / f,
        // pixel centres at integers: x' = (x + 0.5)/f − 0.5
        cx: (k.cx + 0.5) / f - 0.5,
        cy: (k.cy + 0.5) / f - 0.5,
        width: width / factor.max(1),
        height: height / factor.max(1),
    }
}

pub fn camera_of_header(h: &FrameHeader, factor: u32) -> Camera {
    camera_of(
        &h.world_from_camera,
        &h.intrinsics,
        h.width,
        h.height,
        factor,
    )
}

/// Box-downsamples RGB8 and depth (metres; invalid pixels ignored) by an integer factor.
pub fn downsample(frame: &FrameView, factor: u32) -> (Vec<u8>, Option<Vec<f32>>) {
    let (w, h) = (frame.header.width as usize, frame.header.height as usize);
    let f = factor.max(1) as usize;
    let (ow, oh) = (w / f, h / f);
    let mut rgb = vec![0u8; ow * oh * 3];
    let mut depth = frame.depth_mm.map(|_| vec![0f32; ow * oh]);
    for y in 0..oh {
        for x in 0..ow {
            let mut c = [0u32; 3];
            let (mut ds, mut dn) = (0f32, 0u32);
            for yy in y * f..(y + 1) * f {
                for xx in x * f..(x + 1) * f {
                    let i = yy * w + xx;
                    for (k, ck) in c.iter_mut().enumerate() {
                        *ck += frame.rgb[i * 3 + k] as u32;
                    }
                    if let Some(d) = frame.depth_mm {
                        if d[i] > 0 {
                            ds += d[i] as f32 / 1000.0;
                            dn += 1;
                        }
                    }
                }
            }
            let o = y * ow + x;
            for (k, ck) in c.iter().enumerate() {
                rgb[o * 3 + k] = (ck / (f * f) as u32) as u8;
            }
            if let Some(d) = depth.as_mut() {
                d[o] = if dn > 0 { ds / dn as f32 } else { 0.0 };
            }
        }
    }
    (rgb, depth)
}

/// Inserts a frame into the 3DGS map as a keyframe seen from `world_from_camera` (its own
/// pose, or an estimate such as COLMAP's): box-downsampled by `factor`, with the camera's
/// intrinsics scaled to match. The one path every caller takes — the run's sink, the
/// evaluation's fit and training's PSNR term — so all three map the same frame alike.
pub fn insert_frame(
    mapper: &mut Mapper,
    frame: &FrameView,
    world_from_camera: &Pose,
    factor: u32,
) -> Camera {
    let h = frame.header;
    let camera = camera_of(world_from_camera, &h.intrinsics, h.width, h.height, factor);
    let (rgb, depth) = downsample(frame, factor);
    mapper.insert_keyframe(&rgb, depth.as_deref(), camera);
    camera
}

/// Keyframes into a [`Mapper`].
pub struct SplatMapperSink {
    pub mapper: Mapper,
    /// Keyframes are downsampled by this factor before mapping (the CPU mapper's cost grows
    /// with pixels).
    pub downsample: u32,
    pub iterations_per_keyframe: u32,
    /// Continuous schedule: each idle call optimises this long.
    pub idle_budget: std::time::Duration,
    /// Keyframe poses and cameras, for the report.
    pub cameras: Vec<Camera>,
}

impl SplatMapperSink {
    pub fn new(config: MapperConfig, downsample: u32) -> Self {
        SplatMapperSink {
            iterations_per_keyframe: config.iterations_per_keyframe,
            mapper: Mapper::new(config),
            downsample,
            idle_budget: std::time::Duration::from_millis(20),
            cameras: Vec::new(),
        }
    }
}

impl KeyframeSink for SplatMapperSink {
    fn name(&self) -> &'static str {
        "splat_mapper"
    }

    fn insert(&mut self, header: &KeyframeHeader, frame: &FrameView) {
        let camera = insert_frame(
            &mut self.mapper,
            frame,
            &header.frame.world_from_camera,
            self.downsample,
        );
        self.cameras.push(camera);
        self.mapper.iterate(self.iterations_per_keyframe);
    }

    fn idle(&mut self) {
        if !self.cameras.is_empty() {
            self.mapper.optimise_for(self.idle_budget);
        }
    }

    fn mapper(&mut self) -> Option<(&mut Mapper, u32)> {
        Some((&mut self.mapper, self.downsample))
    }

    fn as_any(&self) -> &dyn std::any::Any {
        self
    }
    fn as_any_mut(&mut self) -> &mut dyn std::any::Any {
        self
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use vantage_sim_bridge::wire::{frame_layout, FrameHeader};

    #[test]
    fn downsampling_averages_colour_and_valid_depth_and_scales_the_camera() {
        let (w, h) = (8u32, 4u32);
        let (len, off) = frame_layout(w, h, true);
        let mut payload = vec![0u8; len];
        for i in 0..(w * h) as usize {
            payload[i * 3] = (i % 8 * 10) as u8;
            let mm: u16 = if i % 2 == 0 { 2000 } else { 0 };
            payload[off as usize + 2 * i..off as usize + 2 * i + 2]
                .copy_from_slice(&mm.to_ne_bytes());
        }
        let header = FrameHeader::rgbd(
            w,
            h,
            Intrinsics::from_hfov(w, h, 90f32.to_radians()),
            Pose::IDENTITY,
        );
        let frame = FrameView::new(&header, &payload).unwrap();
        let (rgb, depth) = downsample(&frame, 2);
        assert_eq!(rgb.len(), 4 * 2 * 3);
        assert_eq!(rgb[0], 5, "mean of 0 and 10");
        assert_eq!(depth.unwrap(), vec![2.0; 8], "invalid samples ignored");
        let c = camera_of_header(&header, 2);
        assert_eq!((c.width, c.height), (4, 2));
        assert!(
            (c.cx - 1.5).abs() < 1e-6,
            "pixel centres stay at integers: {}",
            c.cx
        );
        assert!((c.fx - header.intrinsics.fx / 2.0).abs() < 1e-6);
    }
}
