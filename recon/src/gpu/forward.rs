//! The forward pass: `project.wgsl` (per Gaussian: 2D conic, depth, tile count, colour from
//! SH), `prefix_sum.wgsl` (one workgroup: offsets of each Gaussian's intersections),
//! `emit_keys.wgsl` (a (tile, depth) key per intersection), the sort ([`super::sort`]),
//! `tile_ranges.wgsl` (each tile's run of sorted keys) and `rasterize.wgsl` (one 16×16
//! workgroup per tile, front to back). One submission; the outputs and the intersection count
//! come back together.

use super::{storage, CameraUniform, GpuError, GpuSplatter, Kernel};
use crate::cpu::{Cutoffs, Rendered, TILE};
use crate::gaussians::{Camera, Gaussians};
use glam::Vec3;

/// The forward kernels and their buffers.
pub(super) struct Forward {
    project: Kernel,
    pub(super) scan: Kernel,
    emit: Kernel,
    ranges_k: Kernel,
    raster: Kernel,
    /// Per Gaussian: the projected splat (12 floats) and its tile count and offset.
    pub(super) projected: wgpu::Buffer,
    pub(super) counts: wgpu::Buffer,
    pub(super) offsets: wgpu::Buffer,
    /// The intersection count, written by the prefix sum.
    pub(super) total: wgpu::Buffer,
    /// Per tile: its [start, end) in the sorted keys.
    pub(super) ranges: wgpu::Buffer,
    /// Per pixel: RGB + alpha, and depth, final transmittance, last contributor.
    pub(super) colour: wgpu::Buffer,
    pub(super) extra: wgpu::Buffer,
}

impl Forward {
    pub(super) fn new(
        device: &wgpu::Device,
        capacity: usize,
        tiles: usize,
        max_pixels: usize,
    ) -> Forward {
        Forward {
            project: Kernel::new(device, "project", include_str!("project.wgsl"), true),
            scan: Kernel::new(device, "prefix_sum", include_str!("prefix_sum.wgsl"), true),
            emit: Kernel::new(device, "emit_keys", include_str!("emit_keys.wgsl"), true),
            ranges_k: Kernel::new(
                device,
                "tile_ranges",
                include_str!("tile_ranges.wgsl"),
                true,
            ),
            raster: Kernel::new(
                device,
                "rasterize",
                concat!(
                    include_str!("tile_lists.wgsl"),
                    include_str!("rasterize.wgsl")
                ),
                true,
            ),
            projected: storage(device, "projected", capacity * 48),
            counts: storage(device, "tile counts", capacity * 4),
            offsets: storage(device, "offsets", capacity * 4),
            total: storage(device, "total", 16),
            ranges: storage(device, "ranges", tiles * 8),
            colour: storage(device, "colour", max_pixels * 16),
            extra: storage(device, "extra", max_pixels * 16),
        }
    }

    pub(super) fn buffers(&self) -> [&wgpu::Buffer; 7] {
        [
            &self.projected,
            &self.counts,
            &self.offsets,
            &self.total,
            &self.ranges,
            &self.colour,
            &self.extra,
        ]
    }
}

impl GpuSplatter {
    pub fn render(
        &mut self,
        g: &Gaussians,
        cam: &Camera,
        cutoffs: &Cutoffs,
        background: Vec3,
        out: &mut Rendered,
    ) -> Result<(), GpuError> {
        let n = g.len();
        if n > self.capacity {
            return Err(GpuError::Capacity {
                got: n,
                capacity: self.capacity,
            });
        }
        let pixels = (cam.width * cam.height) as usize;
        assert!(
            pixels <= self.max_pixels,
            "frame larger than the splatter was built for"
        );
        let (tx, ty) = (cam.width.div_ceil(TILE), cam.height.div_ceil(TILE));
        let r = cam.rotation;
        let uniform = CameraUniform {
            r: [
                r.x_axis.extend(0.0).to_array(),
                r.y_axis.extend(0.0).to_array(),
                r.z_axis.extend(0.0).to_array(),
            ],
            centre: cam.centre.extend(0.0).to_array(),
            k: [cam.fx, cam.fy, cam.cx, cam.cy],
            size: [cam.width, cam.height, tx, ty],
            params: [
                n as u32,
                cutoffs.sigma_extent.to_bits(),
                cutoffs.alpha_min.to_bits(),
                g.sh_degree.get(),
            ],
            background: background.extend(0.0).to_array(),
        };
        self.queue
            .write_buffer(&self.camera, 0, bytemuck::bytes_of(&uniform));
        let mut packed = Vec::with_capacity(n * 16);
        for i in 0..n {
            let (m, s, q, c) = (g.means[i], g.log_scales[i], g.rotations[i], g.sh_dc[i]);
            packed.extend_from_slice(&[
                m.x,
                m.y,
                m.z,
                g.opacity_logits[i],
                s.x,
                s.y,
                s.z,
                0.0,
                q[0],
                q[1],
                q[2],
                q[3],
                c.x,
                c.y,
                c.z,
                0.0,
            ]);
        }
        if n > 0 {
            self.queue
                .write_buffer(&self.params, 0, bytemuck::cast_slice(&packed));
        }
        let rest = g.sh_degree.rest();
        let sh_stride = 3 * rest;
        self.ensure_sh_buffers(sh_stride);
        if n > 0 && rest > 0 {
            let flat: Vec<f32> = g
                .sh_rest
                .iter()
                .flat_map(|c| c[..rest].iter().flat_map(|v| v.to_array()))
                .collect();
            self.queue
                .write_buffer(&self.sh_rest, 0, bytemuck::cast_slice(&flat));
        }
        let dev = &self.device;
        let mut encoder = dev.create_command_encoder(&Default::default());
        encoder.clear_buffer(&self.forward.ranges, 0, None);
        let bg_project = self.forward.project.bind(
            dev,
            &[
                &self.camera,
                &self.params,
                &self.forward.projected,
                &self.forward.counts,
                &self.sh_rest,
            ],
        );
        let bg_scan = self.forward.scan.bind(
            dev,
            &[
                &self.camera,
                &self.forward.counts,
                &self.forward.offsets,
                &self.forward.total,
            ],
        );
        let bg_args = self.sorter.bind_args(dev, &self.forward.total);
        let bg_emit = self.forward.emit.bind(
            dev,
            &[
                &self.camera,
                &self.forward.projected,
                &self.forward.counts,
                &self.forward.offsets,
                &self.sorter.keys,
                &self.sorter.values,
            ],
        );
        // tile ranges read the clamped intersection count, lengths[0]
        let bg_ranges = self.forward.ranges_k.bind(
            dev,
            &[
                &self.sorter.keys,
                &self.sorter.lengths,
                &self.forward.ranges,
            ],
        );
        let bg_raster = self.forward.raster.bind(
            dev,
            &[
                &self.camera,
                &self.forward.projected,
                &self.sorter.values,
                &self.forward.ranges,
                &self.forward.colour,
                &self.forward.extra,
            ],
        );
        {
            let mut pass = encoder.begin_compute_pass(&Default::default());
            pass.set_pipeline(&self.forward.project.pipeline);
            pass.set_bind_group(0, &bg_project, &[]);
            pass.dispatch_workgroups((n as u32).div_ceil(64).max(1), 1, 1);
            pass.set_pipeline(&self.forward.scan.pipeline);
            pass.set_bind_group(0, &bg_scan, &[]);
            pass.dispatch_workgroups(1, 1, 1);
            self.sorter.record_args(&mut pass, &bg_args);
            pass.set_pipeline(&self.forward.emit.pipeline);
            pass.set_bind_group(0, &bg_emit, &[]);
            pass.dispatch_workgroups((n as u32).div_ceil(64).max(1), 1, 1);
            self.sorter.record_sort(dev, &mut pass);
            pass.set_pipeline(&self.forward.ranges_k.pipeline);
            pass.set_bind_group(0, &bg_ranges, &[]);
            pass.dispatch_workgroups_indirect(&self.sorter.indirect, self.sorter.ranges_offset());
            pass.set_pipeline(&self.forward.raster.pipeline);
            pass.set_bind_group(0, &bg_raster, &[]);
            pass.dispatch_workgroups(tx, ty, 1);
        }
        self.queue.submit([encoder.finish()]);
        let lengths: Vec<u32> =
            bytemuck::cast_slice(&self.read(&self.sorter.lengths, 16)?).to_vec();
        let total = lengths[3] as usize;
        if total > self.max_intersections {
            return Err(GpuError::Intersections {
                got: total,
                capacity: self.max_intersections,
            });
        }
        let colour: Vec<f32> =
            bytemuck::cast_slice(&self.read(&self.forward.colour, pixels * 16)?).to_vec();
        let extra: Vec<f32> =
            bytemuck::cast_slice(&self.read(&self.forward.extra, pixels * 16)?).to_vec();
        out.width = cam.width;
        out.height = cam.height;
        out.colour = colour
            .chunks_exact(4)
            .map(|c| Vec3::new(c[0], c[1], c[2]))
            .collect();
        out.alpha = colour.chunks_exact(4).map(|c| c[3]).collect();
        out.depth = extra.chunks_exact(4).map(|e| e[0]).collect();
        out.final_t = extra.chunks_exact(4).map(|e| e[1]).collect();
        out.last = extra.chunks_exact(4).map(|e| e[2] as u32).collect();
        self.last = (n, cam.width, cam.height);
        self.last_sh_stride = sh_stride;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::super::read_buffer;
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn the_prefix_sum_is_an_exclusive_scan_with_the_total() {
        std::env::set_var("XDG_RUNTIME_DIR", std::env::temp_dir());
        let gpu = vantage_gpu::Gpu::new().unwrap();
        let (device, queue) = (&gpu.device, &gpu.queue);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        // fewer Gaussians than threads, a multiple of 256, and uneven chunks
        for n in [1usize, 200, 256, 1000, 70_001] {
            let f = Forward::new(device, n, 1, 1);
            let counts: Vec<u32> = (0..n).map(|_| rng.random_range(0..20)).collect();
            queue.write_buffer(&f.counts, 0, bytemuck::cast_slice(&counts));
            let mut cam: CameraUniform = bytemuck::Zeroable::zeroed();
            cam.params[0] = n as u32;
            let camera =
                super::super::uniform(device, "camera", std::mem::size_of::<CameraUniform>());
            queue.write_buffer(&camera, 0, bytemuck::bytes_of(&cam));
            let bg = f
                .scan
                .bind(device, &[&camera, &f.counts, &f.offsets, &f.total]);
            let mut encoder = device.create_command_encoder(&Default::default());
            {
                let mut pass = encoder.begin_compute_pass(&Default::default());
                pass.set_pipeline(&f.scan.pipeline);
                pass.set_bind_group(0, &bg, &[]);
                pass.dispatch_workgroups(1, 1, 1);
            }
            queue.submit([encoder.finish()]);
            let offsets: Vec<u32> =
                bytemuck::cast_slice(&read_buffer(&gpu, &f.offsets, n * 4).unwrap()).to_vec();
            let total: Vec<u32> =
                bytemuck::cast_slice(&read_buffer(&gpu, &f.total, 16).unwrap()).to_vec();
            let mut running = 0;
            for (i, c) in counts.iter().enumerate() {
                assert_eq!(offsets[i], running, "n = {n}, offset {i}");
                running += c;
            }
            assert_eq!(total[0], running, "n = {n}: the total");
        }
    }
}
