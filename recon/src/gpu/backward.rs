//! The backward pass of the last render: `rasterize_backward.wgsl` (per tile, back to
//! front, per-splat sums in shared memory, one compare-and-swap accumulation per splat and
//! tile) and `project_backward.wgsl` (per Gaussian, to the stored parameters and SH bands).

use super::{storage, GpuError, GpuSplatter, Kernel};
use crate::cpu::{PixelGrads, TILE};
use crate::gaussians::Grads;

/// The backward kernels and their buffers.
pub(super) struct Backward {
    raster_bw: Kernel,
    project_bw: Kernel,
    /// ∂L/∂(colour, depth) per pixel, as the host hands it in.
    dl_dpixel: wgpu::Buffer,
    /// Per splat: ∂L/∂(2D mean, conic, colour, opacity, depth), accumulated over tiles.
    splat_grads: wgpu::Buffer,
    /// Per Gaussian: ∂L/∂ its 16 stored floats.
    pub(super) param_grads: wgpu::Buffer,
}

impl Backward {
    pub(super) fn new(device: &wgpu::Device, capacity: usize, max_pixels: usize) -> Backward {
        Backward {
            raster_bw: Kernel::new(
                device,
                "rasterize_backward",
                concat!(
                    include_str!("tile_lists.wgsl"),
                    include_str!("rasterize_backward.wgsl")
                ),
                true,
            ),
            project_bw: Kernel::new(
                device,
                "project_backward",
                include_str!("project_backward.wgsl"),
                true,
            ),
            dl_dpixel: storage(device, "dL/dpixel", max_pixels * 16),
            splat_grads: storage(device, "splat gradients", capacity * 40),
            param_grads: storage(device, "parameter gradients", capacity * 64),
        }
    }

    pub(super) fn buffers(&self) -> [&wgpu::Buffer; 3] {
        [&self.dl_dpixel, &self.splat_grads, &self.param_grads]
    }
}

impl GpuSplatter {
    /// Records the backward pass of the last render into a new encoder.
    pub(super) fn record_backward(&mut self, dl: &PixelGrads) -> wgpu::CommandEncoder {
        let (n, w, h) = self.last;
        let pixels = (w * h) as usize;
        let (tx, ty) = (w.div_ceil(TILE), h.div_ceil(TILE));
        let packed: Vec<f32> = dl
            .colour
            .iter()
            .zip(&dl.depth)
            .flat_map(|(c, d)| [c.x, c.y, c.z, *d])
            .collect();
        self.queue.write_buffer(
            &self.backward_pass.dl_dpixel,
            0,
            bytemuck::cast_slice(&packed[..pixels * 4]),
        );
        let dev = &self.device;
        let mut encoder = dev.create_command_encoder(&Default::default());
        encoder.clear_buffer(&self.backward_pass.splat_grads, 0, None);
        let bg_raster = self.backward_pass.raster_bw.bind(
            dev,
            &[
                &self.camera,
                &self.forward.projected,
                &self.sorter.values,
                &self.forward.ranges,
                &self.forward.extra,
                &self.backward_pass.dl_dpixel,
                &self.backward_pass.splat_grads,
            ],
        );
        let bg_project = self.backward_pass.project_bw.bind(
            dev,
            &[
                &self.camera,
                &self.params,
                &self.forward.projected,
                &self.forward.counts,
                &self.backward_pass.splat_grads,
                &self.backward_pass.param_grads,
                &self.sh_rest,
                &self.sh_rest_grads,
            ],
        );
        {
            let mut pass = encoder.begin_compute_pass(&Default::default());
            pass.set_pipeline(&self.backward_pass.raster_bw.pipeline);
            pass.set_bind_group(0, &bg_raster, &[]);
            pass.dispatch_workgroups(tx, ty, 1);
            pass.set_pipeline(&self.backward_pass.project_bw.pipeline);
            pass.set_bind_group(0, &bg_project, &[]);
            pass.dispatch_workgroups((n as u32).div_ceil(64).max(1), 1, 1);
        }
        encoder
    }

    /// Gradients of the last render with respect to every stored parameter, given
    /// `∂L/∂(colour, depth)` per pixel; written into `grads` (resized to the Gaussians).
    pub fn backward(&mut self, dl: &PixelGrads, grads: &mut Grads) -> Result<(), GpuError> {
        let encoder = self.record_backward(dl);
        self.queue.submit([encoder.finish()]);
        self.read_grads(grads)
    }

    /// The last backward's gradients, unpacked.
    pub(super) fn read_grads(&self, grads: &mut Grads) -> Result<(), GpuError> {
        let n = self.last.0;
        grads.clear(n);
        let (params, sh) = (&self.backward_pass.param_grads, &self.sh_rest_grads);
        self.read_fields(params, sh, n, self.last_sh_stride, grads)
    }
}
