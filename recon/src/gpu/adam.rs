//! Adam on the GPU (`adam.wgsl`): one step over the packed parameters and one over SH bands
//! 1–3, moments kept on the GPU beside the parameters, compacted when Gaussians are pruned.

use super::{storage, uniform, GpuError, GpuSplatter, Kernel};
use crate::adam::Adam;
use crate::cpu::PixelGrads;
use crate::gaussians::{Gaussians, Grads};

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct AdamUniform {
    lr: [[f32; 4]; 4],
    betas: [f32; 4],
    eps: [f32; 4],
    /// Floats to update (16 per Gaussian), then padding.
    count: [u32; 4],
}

/// Adam's state on the GPU for one parameter buffer: its hyper-parameters and the two
/// moments, in the buffer's layout of `row_floats` floats per Gaussian; the first `rows`
/// Gaussians' moments are valid.
pub(super) struct AdamGroup {
    hyper: wgpu::Buffer,
    m: wgpu::Buffer,
    v: wgpu::Buffer,
    rows: usize,
    row_floats: usize,
}

impl AdamGroup {
    pub(super) fn new(device: &wgpu::Device, label: &str, bytes: usize) -> AdamGroup {
        AdamGroup {
            hyper: uniform(
                device,
                &format!("adam hyper-parameters, {label}"),
                std::mem::size_of::<AdamUniform>(),
            ),
            m: storage(device, &format!("adam m, {label}"), bytes),
            v: storage(device, &format!("adam v, {label}"), bytes),
            rows: 0,
            row_floats: 0,
        }
    }

    /// Before a step over `n` Gaussians of `row_floats`: zeroes the moments of Gaussians
    /// added since the last step (all of them when the layout changed) and counts all `n`
    /// valid from then on.
    fn start_step(&mut self, encoder: &mut wgpu::CommandEncoder, n: usize, row_floats: usize) {
        let kept = if self.row_floats == row_floats {
            self.rows.min(n)
        } else {
            0
        };
        if n > kept {
            let row = (row_floats * 4) as u64;
            let (from, bytes) = (kept as u64 * row, (n - kept) as u64 * row);
            encoder.clear_buffer(&self.m, from, Some(bytes));
            encoder.clear_buffer(&self.v, from, Some(bytes));
        }
        self.rows = n;
        self.row_floats = row_floats;
    }
}

/// The Adam kernel and the moments of the two parameter buffers.
pub(super) struct GpuAdam {
    kernel: Kernel,
    pub(super) params: AdamGroup,
    pub(super) sh: AdamGroup,
}

impl GpuAdam {
    pub(super) fn new(device: &wgpu::Device, capacity: usize) -> GpuAdam {
        GpuAdam {
            kernel: Kernel::new(device, "adam", include_str!("adam.wgsl"), false),
            params: AdamGroup::new(device, "parameters", capacity * 64),
            sh: AdamGroup::new(device, "SH bands 1-3", 0),
        }
    }

    pub(super) fn buffers(&self) -> [&wgpu::Buffer; 4] {
        [&self.params.m, &self.params.v, &self.sh.m, &self.sh.v]
    }
}

impl GpuSplatter {
    /// Backward of the last render, then one Adam step on the GPU on the parameters it
    /// rendered (moments kept on the GPU), then the updated parameters read back into `g`
    /// (the map's CPU copy, which insertion, pruning and the divergence guard work on).
    /// `grads`, when given, also receives the gradients (densification statistics).
    pub fn backward_adam(
        &mut self,
        dl: &PixelGrads,
        adam: &mut Adam,
        g: &mut Gaussians,
        grads: Option<&mut Grads>,
    ) -> Result<(), GpuError> {
        let n = self.last.0;
        if n != g.len() {
            return Err(GpuError::Device(format!(
                "the last render had {n} Gaussians, the map {}",
                g.len()
            )));
        }
        if adam.steps() == 0 {
            // a fresh optimiser (a new map on this splatter): no moments carry over
            self.adam.params.rows = 0;
            self.adam.sh.rows = 0;
        }
        let (c1, c2) = adam.advance();
        let lr = adam.lr;
        let uniform = AdamUniform {
            lr: [
                [lr.means, lr.means, lr.means, lr.opacity_logits],
                [lr.log_scales, lr.log_scales, lr.log_scales, 0.0],
                [lr.rotations; 4],
                [lr.sh_dc, lr.sh_dc, lr.sh_dc, 0.0],
            ],
            betas: [adam.beta1, adam.beta2, c1, c2],
            eps: [adam.eps, 0.0, 0.0, 0.0],
            count: [(n * 16) as u32, 0, 0, 0],
        };
        self.queue
            .write_buffer(&self.adam.params.hyper, 0, bytemuck::bytes_of(&uniform));
        let stride = self.last_sh_stride;
        if stride > 0 {
            let sh_uniform = AdamUniform {
                lr: [[lr.sh_rest; 4]; 4],
                count: [(n * stride) as u32, 0, 0, 0],
                ..uniform
            };
            self.queue
                .write_buffer(&self.adam.sh.hyper, 0, bytemuck::bytes_of(&sh_uniform));
        }
        let mut encoder = self.record_backward(dl);
        self.adam.params.start_step(&mut encoder, n, 16);
        self.record_adam(
            &mut encoder,
            &self.adam.params,
            &self.params,
            &self.backward_pass.param_grads,
            n,
        );
        if stride > 0 {
            // moments of another stride (a map of another degree) are not this map's
            self.adam.sh.start_step(&mut encoder, n, stride);
            self.record_adam(
                &mut encoder,
                &self.adam.sh,
                &self.sh_rest,
                &self.sh_rest_grads,
                n,
            );
        }
        self.queue.submit([encoder.finish()]);
        if let Some(grads) = grads {
            self.read_grads(grads)?;
        }
        self.read_fields(&self.params, &self.sh_rest, n, stride, &mut g.params)
    }

    /// One Adam dispatch over the first `n` Gaussians of `params` (layout `group.row_floats`).
    fn record_adam(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        group: &AdamGroup,
        params: &wgpu::Buffer,
        grads: &wgpu::Buffer,
        n: usize,
    ) {
        let bg = self.adam.kernel.bind(
            &self.device,
            &[&group.hyper, params, grads, &group.m, &group.v],
        );
        let mut pass = encoder.begin_compute_pass(&Default::default());
        pass.set_pipeline(&self.adam.kernel.pipeline);
        pass.set_bind_group(0, &bg, &[]);
        let floats = (n * group.row_floats) as u32;
        pass.dispatch_workgroups(floats.div_ceil(256).max(1), 1, 1);
    }

    /// Compacts a group's moments to the Gaussians kept; returns how many rows remain valid.
    fn compact_moments(&self, group: &AdamGroup, keep: &[bool]) -> Result<usize, GpuError> {
        let len = group.rows.min(keep.len());
        let row = group.row_floats * 4;
        if len == 0 || row == 0 {
            return Ok(0);
        }
        let mut kept = 0;
        for buffer in [&group.m, &group.v] {
            let raw = self.read(buffer, len * row)?;
            let packed: Vec<u8> = raw
                .chunks_exact(row)
                .zip(keep)
                .filter(|(_, k)| **k)
                .flat_map(|(c, _)| c.iter().copied())
                .collect();
            kept = packed.len() / row;
            if !packed.is_empty() {
                self.queue.write_buffer(buffer, 0, &packed);
            }
        }
        Ok(kept)
    }

    /// Adam's moments follow the Gaussians kept (same `keep` as [`Gaussians::retain`]).
    pub fn retain_moments(&mut self, keep: &[bool]) -> Result<(), GpuError> {
        self.adam.params.rows = self.compact_moments(&self.adam.params, keep)?;
        self.adam.sh.rows = self.compact_moments(&self.adam.sh, keep)?;
        Ok(())
    }
}
