//! The splatting pipeline as WGSL compute kernels on wgpu, one stage a file with its host
//! code beside its kernels, as brush lays them out: [`forward`] (project, prefix sum, key
//! emission, tile ranges, rasterize), [`sort`] (the indirect bitonic sort), [`backward`]
//! (rasterize backward, project backward) and [`adam`]. Buffers are sized for a capacity
//! and reused; nothing is read back before the outputs. SH bands 1–3 live in buffers of
//! their own, sized for the degree of the first map that needs them (none at degree 0).
//! The device is injected ([`GpuSplatter::with_device`]): a process that also runs the
//! simulator hands both the same one.

mod adam;
mod backward;
mod forward;
mod sort;

use crate::cpu::TILE;
use glam::Vec3;
use thiserror::Error;

#[derive(Debug, Error)]
pub enum GpuError {
    #[error(transparent)]
    Open(#[from] vantage_gpu::GpuOpenError),
    #[error(transparent)]
    Limits(#[from] vantage_gpu::BelowLimits),
    #[error("GPU device: {0}")]
    Device(String),
    #[error("read-back: {0}")]
    Readback(String),
    #[error("{got} Gaussians exceed the capacity {capacity}")]
    Capacity { got: usize, capacity: usize },
    #[error(
        "{got} tile intersections exceed the {capacity} the splatter was built for; build it \
         with a larger max_intersections (about 16 per Gaussian) or hold fewer, smaller Gaussians"
    )]
    Intersections { got: usize, capacity: usize },
}

const COMMON: &str = include_str!("common.wgsl");

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub(super) struct CameraUniform {
    r: [[f32; 4]; 3],
    centre: [f32; 4],
    k: [f32; 4],
    size: [u32; 4],
    /// Gaussians, σ extent bits, alpha cut-off bits, SH degree.
    params: [u32; 4],
    background: [f32; 4],
}

/// One Gaussian's 16 floats as `params` and `param_grads` store them: mean.xyz, opacity
/// logit | log-scale.xyz, pad | quaternion | SH DC.rgb, pad.
pub(super) struct Packed {
    mean: Vec3,
    opacity_logit: f32,
    log_scale: Vec3,
    rotation: [f32; 4],
    sh_dc: Vec3,
}

impl Packed {
    pub(super) fn of(v: &[f32]) -> Packed {
        Packed {
            mean: Vec3::new(v[0], v[1], v[2]),
            opacity_logit: v[3],
            log_scale: Vec3::new(v[4], v[5], v[6]),
            rotation: [v[8], v[9], v[10], v[11]],
            sh_dc: Vec3::new(v[12], v[13], v[14]),
        }
    }
}

/// SH bands 1–3 as the GPU stores them (`stride` floats per Gaussian, coefficient k's RGB at
/// 3k) into the map's layout; `out` keeps its length, entries beyond the stride untouched.
pub(super) fn unpack_sh_rest(raw: &[f32], stride: usize, out: &mut [[Vec3; crate::sh::MAX_REST]]) {
    for (dst, src) in out.iter_mut().zip(raw.chunks_exact(stride)) {
        for (d, s) in dst.iter_mut().zip(src.chunks_exact(3)) {
            *d = Vec3::new(s[0], s[1], s[2]);
        }
    }
}

pub(super) struct Kernel {
    pub(super) pipeline: wgpu::ComputePipeline,
}

impl Kernel {
    pub(super) fn new(
        device: &wgpu::Device,
        name: &str,
        source: &str,
        with_common: bool,
    ) -> Kernel {
        let code = if with_common {
            // the reach margin is the CPU path's own constant, so the two bin alike
            let margin = crate::cpu::REACH_MARGIN;
            format!("{COMMON}\nconst REACH_MARGIN: f32 = {margin:e};\n{source}")
        } else {
            source.to_string()
        };
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some(name),
            source: wgpu::ShaderSource::Wgsl(code.into()),
        });
        let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some(name),
            layout: None,
            module: &module,
            entry_point: Some("main"),
            compilation_options: Default::default(),
            cache: None,
        });
        Kernel { pipeline }
    }

    pub(super) fn bind(&self, device: &wgpu::Device, buffers: &[&wgpu::Buffer]) -> wgpu::BindGroup {
        let entries: Vec<wgpu::BindGroupEntry> = buffers
            .iter()
            .enumerate()
            .map(|(i, b)| wgpu::BindGroupEntry {
                binding: i as u32,
                resource: b.as_entire_binding(),
            })
            .collect();
        device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: None,
            layout: &self.pipeline.get_bind_group_layout(0),
            entries: &entries,
        })
    }
}

/// The splatting pipeline for up to `capacity` Gaussians at up to `max_width × max_height`.
pub struct GpuSplatter {
    device: wgpu::Device,
    queue: wgpu::Queue,
    pub adapter: String,
    capacity: usize,
    max_pixels: usize,
    max_intersections: usize,
    /// The camera and frame of the render (shared by every kernel).
    camera: wgpu::Buffer,
    /// Every Gaussian's 16 packed floats ([`Packed`]).
    params: wgpu::Buffer,
    /// SH bands 1–3 and their gradients, `sh_stride` floats per Gaussian at capacity.
    sh_rest: wgpu::Buffer,
    sh_rest_grads: wgpu::Buffer,
    sh_stride: usize,
    forward: forward::Forward,
    sorter: sort::Sorter,
    backward_pass: backward::Backward,
    adam: adam::GpuAdam,
    readback: wgpu::Buffer,
    /// Gaussians, pixels and SH floats per Gaussian of the last render (what `backward`
    /// differentiates).
    last: (usize, u32, u32),
    last_sh_stride: usize,
}

/// A uniform buffer of `size` bytes the host writes each use.
pub(super) fn uniform(device: &wgpu::Device, label: &str, size: usize) -> wgpu::Buffer {
    device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size: size as u64,
        usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    })
}

fn readback_buffer(device: &wgpu::Device, size: usize) -> wgpu::Buffer {
    device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("readback"),
        size: size.max(16) as u64,
        usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    })
}

pub(super) fn storage(device: &wgpu::Device, label: &str, size: usize) -> wgpu::Buffer {
    device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size: size.max(16) as u64,
        usage: wgpu::BufferUsages::STORAGE
            | wgpu::BufferUsages::COPY_DST
            | wgpu::BufferUsages::COPY_SRC,
        mapped_at_creation: false,
    })
}

/// What the kernels need of a device: wgpu's default limits (eight storage buffers per
/// stage for the project-backward kernel, 256-invocation workgroups for rasterize).
pub fn required_limits() -> wgpu::Limits {
    wgpu::Limits::default()
}

impl GpuSplatter {
    /// On a device of its own (a program that renders nothing else).
    pub fn new(
        capacity: usize,
        max_width: u32,
        max_height: u32,
        max_intersections: usize,
    ) -> Result<Self, GpuError> {
        let gpu = vantage_gpu::Gpu::new()?;
        Self::with_device(&gpu, capacity, max_width, max_height, max_intersections)
    }

    /// On the process's shared device (the one the simulator renders with); refused, naming
    /// the limit, when the device is below what the kernels need ([`required_limits`]).
    pub fn with_device(
        gpu: &vantage_gpu::Gpu,
        capacity: usize,
        max_width: u32,
        max_height: u32,
        max_intersections: usize,
    ) -> Result<Self, GpuError> {
        gpu.refuse_below(&required_limits(), "the 3DGS kernels")?;
        let device = &gpu.device;
        let max_pixels = (max_width * max_height) as usize;
        let tiles = (max_width.div_ceil(TILE) * max_height.div_ceil(TILE)) as usize;
        Ok(GpuSplatter {
            camera: uniform(device, "camera", std::mem::size_of::<CameraUniform>()),
            params: storage(device, "params", capacity * 64),
            sh_rest: storage(device, "SH bands 1-3", 0),
            sh_rest_grads: storage(device, "SH bands 1-3 gradients", 0),
            sh_stride: 0,
            forward: forward::Forward::new(device, capacity, tiles, max_pixels),
            sorter: sort::Sorter::new(device, max_intersections),
            backward_pass: backward::Backward::new(device, capacity, max_pixels),
            adam: adam::GpuAdam::new(device, capacity),
            readback: readback_buffer(device, (max_pixels * 16).max(capacity * 64)),
            last: (0, 0, 0),
            last_sh_stride: 0,
            adapter: gpu.describe(),
            capacity,
            max_pixels,
            max_intersections,
            device: gpu.device.clone(),
            queue: gpu.queue.clone(),
        })
    }

    /// Bytes of the GPU buffers this splatter holds.
    pub fn buffer_bytes(&self) -> u64 {
        let own = [
            &self.camera,
            &self.params,
            &self.sh_rest,
            &self.sh_rest_grads,
            &self.readback,
        ];
        own.into_iter()
            .chain(self.forward.buffers())
            .chain(self.sorter.buffers())
            .chain(self.backward_pass.buffers())
            .chain(self.adam.buffers())
            .map(|b| b.size())
            .sum()
    }

    /// Buffers for SH bands 1–3 at `stride` floats per Gaussian (made once, when a map of a
    /// higher degree than any before is first rendered).
    fn ensure_sh_buffers(&mut self, stride: usize) {
        if stride <= self.sh_stride {
            return;
        }
        let bytes = self.capacity * stride * 4;
        let dev = &self.device;
        self.sh_rest = storage(dev, "SH bands 1-3", bytes);
        self.sh_rest_grads = storage(dev, "SH bands 1-3 gradients", bytes);
        self.adam.sh = adam::AdamGroup::new(dev, "SH bands 1-3", bytes);
        self.sh_stride = stride;
        if (self.readback.size() as usize) < bytes {
            self.readback = readback_buffer(dev, bytes);
        }
    }

    fn read(&self, buffer: &wgpu::Buffer, bytes: usize) -> Result<Vec<u8>, GpuError> {
        read_into(&self.device, &self.queue, &self.readback, buffer, bytes)
    }

    /// Reads `n` Gaussians' packed floats from `packed` (and `stride` SH floats each from
    /// `sh`) into `f`: a map's parameters or their gradients, one layout on both sides.
    fn read_fields(
        &self,
        packed: &wgpu::Buffer,
        sh: &wgpu::Buffer,
        n: usize,
        stride: usize,
        f: &mut crate::gaussians::Params,
    ) -> Result<(), GpuError> {
        let raw: Vec<f32> = bytemuck::cast_slice(&self.read(packed, (n * 64).max(16))?).to_vec();
        for (i, v) in raw.chunks_exact(16).take(n).enumerate() {
            let p = Packed::of(v);
            f.means[i] = p.mean;
            f.opacity_logits[i] = p.opacity_logit;
            f.log_scales[i] = p.log_scale;
            f.rotations[i] = p.rotation;
            f.sh_dc[i] = p.sh_dc;
        }
        if stride > 0 && n > 0 {
            let raw: Vec<f32> = bytemuck::cast_slice(&self.read(sh, n * stride * 4)?).to_vec();
            unpack_sh_rest(&raw, stride, &mut f.sh_rest);
        }
        Ok(())
    }
}

/// Copies the first `bytes` of `buffer` back through `readback` and waits for them.
fn read_into(
    device: &wgpu::Device,
    queue: &wgpu::Queue,
    readback: &wgpu::Buffer,
    buffer: &wgpu::Buffer,
    bytes: usize,
) -> Result<Vec<u8>, GpuError> {
    let mut encoder = device.create_command_encoder(&Default::default());
    encoder.copy_buffer_to_buffer(buffer, 0, readback, 0, bytes as u64);
    queue.submit([encoder.finish()]);
    readback
        .slice(..bytes as u64)
        .map_async(wgpu::MapMode::Read, |_| {});
    device
        .poll(wgpu::PollType::wait_indefinitely())
        .map_err(|e| GpuError::Readback(e.to_string()))?;
    let data = readback
        .slice(..bytes as u64)
        .get_mapped_range()
        .map_err(|e| GpuError::Readback(format!("{e:?}")))?
        .to_vec();
    readback.unmap();
    Ok(data)
}

/// A kernel test's read-back: the first `bytes` of `buffer`.
#[cfg(test)]
fn read_buffer(
    gpu: &vantage_gpu::Gpu,
    buffer: &wgpu::Buffer,
    bytes: usize,
) -> Result<Vec<u8>, GpuError> {
    let readback = readback_buffer(&gpu.device, bytes);
    read_into(&gpu.device, &gpu.queue, &readback, buffer, bytes)
}
