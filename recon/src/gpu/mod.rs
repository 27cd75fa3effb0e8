//! The forward splatting pipeline as WGSL compute kernels on wgpu, one file each: project,
//! prefix sum (one workgroup), key emission, bitonic sort, tile ranges, rasterize (one
//! 16×16 workgroup per tile). Buffers are sized for a capacity and reused. Nothing is read
//! back before the outputs: `sort_args` turns the GPU-side intersection count into the
//! workgroup counts of the sort passes (recorded once for the largest sort), the key padding
//! and the tile ranges, all dispatched indirectly; the count comes back with the outputs.
//! Backward: rasterize backward (per tile, back to front, per-splat sums in shared memory,
//! one compare-and-swap accumulation per splat and tile) and project backward (per Gaussian,
//! to the stored parameters). SH bands 1–3 live in buffers of their own, sized for the
//! degree of the first map that needs them (none at degree 0).

use crate::adam::Adam;
use crate::cpu::{Cutoffs, PixelGrads, Rendered, TILE};
use crate::gaussians::Grads;
use crate::gaussians::{Camera, Gaussians};
use glam::Vec3;
use thiserror::Error;
use wgpu::util::DeviceExt;

#[derive(Debug, Error)]
pub enum GpuError {
    #[error("no GPU adapter (install mesa-vulkan-drivers for the CPU fallback, lavapipe): {0}")]
    NoAdapter(String),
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
struct CameraUniform {
    r: [[f32; 4]; 3],
    centre: [f32; 4],
    k: [f32; 4],
    size: [u32; 4],
    params: [u32; 4],
    background: [f32; 4],
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct AdamUniform {
    lr: [[f32; 4]; 4],
    betas: [f32; 4],
    eps: [f32; 4],
    /// Floats to update (16 per Gaussian), then padding.
    count: [u32; 4],
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct PassUniform {
    j: u32,
    k: u32,
    _pad: [u32; 2],
}

/// One Gaussian's 16 floats as `params` and `param_grads` store them: mean.xyz, opacity
/// logit | log-scale.xyz, pad | quaternion | SH DC.rgb, pad.
struct Packed {
    mean: Vec3,
    opacity_logit: f32,
    log_scale: Vec3,
    rotation: [f32; 4],
    sh_dc: Vec3,
}

impl Packed {
    fn of(v: &[f32]) -> Packed {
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
fn unpack_sh_rest(raw: &[f32], stride: usize, out: &mut [[Vec3; crate::sh::MAX_REST]]) {
    for (dst, src) in out.iter_mut().zip(raw.chunks_exact(stride)) {
        for (d, s) in dst.iter_mut().zip(src.chunks_exact(3)) {
            *d = Vec3::new(s[0], s[1], s[2]);
        }
    }
}

struct Kernel {
    pipeline: wgpu::ComputePipeline,
}

impl Kernel {
    fn new(device: &wgpu::Device, name: &str, source: &str, with_common: bool) -> Kernel {
        let code = if with_common {
            format!("{COMMON}\n{source}")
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

    fn bind(&self, device: &wgpu::Device, buffers: &[&wgpu::Buffer]) -> wgpu::BindGroup {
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

/// The forward pipeline for up to `capacity` Gaussians at up to `max_width × max_height`.
pub struct GpuSplatter {
    device: wgpu::Device,
    queue: wgpu::Queue,
    pub adapter: String,
    capacity: usize,
    max_pixels: usize,
    max_intersections: usize,
    project: Kernel,
    scan: Kernel,
    emit: Kernel,
    sort: Kernel,
    sort_args: Kernel,
    pad_keys: Kernel,
    adam: Kernel,
    /// Adam over the packed 16-float parameters, and over SH bands 1–3.
    adam_params: AdamGroup,
    adam_sh: AdamGroup,
    /// SH bands 1–3 and their gradients, `sh_stride` floats per Gaussian at capacity.
    sh_rest: wgpu::Buffer,
    sh_rest_grads: wgpu::Buffer,
    sh_stride: usize,
    ranges_k: Kernel,
    raster: Kernel,
    raster_bw: Kernel,
    project_bw: Kernel,
    camera: wgpu::Buffer,
    dl_dpixel: wgpu::Buffer,
    splat_grads: wgpu::Buffer,
    param_grads: wgpu::Buffer,
    /// Gaussians, pixels and SH floats per Gaussian of the last render (what `backward`
    /// differentiates).
    last: (usize, u32, u32),
    last_sh_stride: usize,
    params: wgpu::Buffer,
    projected: wgpu::Buffer,
    counts: wgpu::Buffer,
    offsets: wgpu::Buffer,
    total: wgpu::Buffer,
    keys: wgpu::Buffer,
    values: wgpu::Buffer,
    ranges: wgpu::Buffer,
    colour: wgpu::Buffer,
    extra: wgpu::Buffer,
    readback: wgpu::Buffer,
    /// `k` of every bitonic pass of the largest sort, and one uniform (j, k) per pass.
    pass_k: wgpu::Buffer,
    pass_uniforms: Vec<wgpu::Buffer>,
    /// One bind group per sort pass (fixed buffers: made once).
    sort_groups: Vec<wgpu::BindGroup>,
    /// Indirect workgroup counts: 3 per sort pass, then padding, then tile ranges.
    indirect: wgpu::Buffer,
    /// [intersections, sort length, key capacity, raw count], written on the GPU.
    lengths: wgpu::Buffer,
}

/// A uniform buffer of `size` bytes the host writes each use.
fn uniform(device: &wgpu::Device, label: &str, size: usize) -> wgpu::Buffer {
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

/// Adam's state on the GPU for one parameter buffer: its hyper-parameters and the two
/// moments, in the buffer's layout of `row_floats` floats per Gaussian; the first `rows`
/// Gaussians' moments are valid.
struct AdamGroup {
    hyper: wgpu::Buffer,
    m: wgpu::Buffer,
    v: wgpu::Buffer,
    rows: usize,
    row_floats: usize,
}

impl AdamGroup {
    fn new(device: &wgpu::Device, label: &str, bytes: usize) -> AdamGroup {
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

fn storage(device: &wgpu::Device, label: &str, size: usize) -> wgpu::Buffer {
    device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size: size.max(16) as u64,
        usage: wgpu::BufferUsages::STORAGE
            | wgpu::BufferUsages::COPY_DST
            | wgpu::BufferUsages::COPY_SRC,
        mapped_at_creation: false,
    })
}

impl GpuSplatter {
    pub fn new(
        capacity: usize,
        max_width: u32,
        max_height: u32,
        max_intersections: usize,
    ) -> Result<Self, GpuError> {
        let instance = wgpu::Instance::new(wgpu::InstanceDescriptor {
            backends: wgpu::Backends::VULKAN
                | wgpu::Backends::METAL
                | wgpu::Backends::DX12
                | wgpu::Backends::GL,
            ..wgpu::InstanceDescriptor::new_without_display_handle()
        });
        let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
            power_preference: wgpu::PowerPreference::HighPerformance,
            force_fallback_adapter: false,
            compatible_surface: None,
            apply_limit_buckets: false,
        }))
        .map_err(|e| GpuError::NoAdapter(e.to_string()))?;
        let info = adapter.get_info();
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("vantage-recon"),
            required_features: wgpu::Features::empty(),
            required_limits: wgpu::Limits::default().using_resolution(adapter.limits()),
            ..Default::default()
        }))
        .map_err(|e| GpuError::Device(e.to_string()))?;
        let max_pixels = (max_width * max_height) as usize;
        let tiles = (max_width.div_ceil(TILE) * max_height.div_ceil(TILE)) as usize;
        let sort_len = max_intersections.next_power_of_two().max(2);
        let mut passes = Vec::new();
        let mut k = 2;
        while k <= sort_len {
            let mut j = k / 2;
            while j > 0 {
                passes.push(PassUniform {
                    j: j as u32,
                    k: k as u32,
                    _pad: [0; 2],
                });
                j /= 2;
            }
            k *= 2;
        }
        let pass_k: Vec<u32> = passes.iter().map(|p| p.k).collect();
        let pass_uniforms = passes
            .iter()
            .map(|p| {
                device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                    label: Some("sort pass"),
                    contents: bytemuck::bytes_of(p),
                    usage: wgpu::BufferUsages::UNIFORM,
                })
            })
            .collect();
        let indirect = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("indirect dispatch"),
            size: ((passes.len() + 2) * 12) as u64,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::INDIRECT,
            mapped_at_creation: false,
        });
        let lengths = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("lengths"),
            contents: bytemuck::cast_slice(&[0u32, 0, sort_len as u32, 0]),
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
        });
        let pass_k = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("sort pass k"),
            contents: bytemuck::cast_slice(&pass_k),
            usage: wgpu::BufferUsages::STORAGE,
        });
        let mut splatter = GpuSplatter {
            adam: Kernel::new(&device, "adam", include_str!("adam.wgsl"), false),
            adam_params: AdamGroup::new(&device, "parameters", capacity * 64),
            adam_sh: AdamGroup::new(&device, "SH bands 1-3", 0),
            sh_rest: storage(&device, "SH bands 1-3", 0),
            sh_rest_grads: storage(&device, "SH bands 1-3 gradients", 0),
            sh_stride: 0,
            last_sh_stride: 0,
            sort_groups: Vec::new(),
            pass_k,
            pass_uniforms,
            indirect,
            lengths,
            sort_args: Kernel::new(&device, "sort_args", include_str!("sort_args.wgsl"), false),
            pad_keys: Kernel::new(&device, "pad_keys", include_str!("pad_keys.wgsl"), false),
            project: Kernel::new(&device, "project", include_str!("project.wgsl"), true),
            scan: Kernel::new(&device, "prefix_sum", include_str!("prefix_sum.wgsl"), true),
            emit: Kernel::new(&device, "emit_keys", include_str!("emit_keys.wgsl"), true),
            sort: Kernel::new(&device, "sort", include_str!("sort.wgsl"), false),
            ranges_k: Kernel::new(
                &device,
                "tile_ranges",
                include_str!("tile_ranges.wgsl"),
                true,
            ),
            raster: Kernel::new(&device, "rasterize", include_str!("rasterize.wgsl"), true),
            raster_bw: Kernel::new(
                &device,
                "rasterize_backward",
                include_str!("rasterize_backward.wgsl"),
                true,
            ),
            project_bw: Kernel::new(
                &device,
                "project_backward",
                include_str!("project_backward.wgsl"),
                true,
            ),
            dl_dpixel: storage(&device, "dL/dpixel", max_pixels * 16),
            splat_grads: storage(&device, "splat gradients", capacity * 40),
            param_grads: storage(&device, "parameter gradients", capacity * 64),
            last: (0, 0, 0),
            camera: uniform(&device, "camera", std::mem::size_of::<CameraUniform>()),
            params: storage(&device, "params", capacity * 64),
            projected: storage(&device, "projected", capacity * 48),
            counts: storage(&device, "tile counts", capacity * 4),
            offsets: storage(&device, "offsets", capacity * 4),
            total: storage(&device, "total", 16),
            keys: storage(&device, "keys", sort_len * 8),
            values: storage(&device, "values", sort_len * 4),
            ranges: storage(&device, "ranges", tiles * 8),
            colour: storage(&device, "colour", max_pixels * 16),
            extra: storage(&device, "extra", max_pixels * 16),
            readback: readback_buffer(&device, (max_pixels * 16).max(capacity * 64)),
            adapter: format!("{} ({:?}, {:?})", info.name, info.device_type, info.backend),
            capacity,
            max_pixels,
            max_intersections,
            device,
            queue,
        };
        splatter.sort_groups = splatter
            .pass_uniforms
            .iter()
            .map(|u| {
                splatter.sort.bind(
                    &splatter.device,
                    &[u, &splatter.keys, &splatter.values, &splatter.lengths],
                )
            })
            .collect();
        Ok(splatter)
    }

    /// Bytes of the GPU buffers this splatter holds.
    pub fn buffer_bytes(&self) -> u64 {
        [
            &self.params,
            &self.projected,
            &self.counts,
            &self.offsets,
            &self.total,
            &self.keys,
            &self.values,
            &self.ranges,
            &self.colour,
            &self.extra,
            &self.readback,
            &self.indirect,
            &self.lengths,
            &self.adam_params.m,
            &self.adam_params.v,
            &self.adam_sh.m,
            &self.adam_sh.v,
            &self.sh_rest,
            &self.sh_rest_grads,
        ]
        .iter()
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
        self.adam_sh = AdamGroup::new(dev, "SH bands 1-3", bytes);
        self.sh_stride = stride;
        if (self.readback.size() as usize) < bytes {
            self.readback = readback_buffer(dev, bytes);
        }
    }

    fn read(&self, buffer: &wgpu::Buffer, bytes: usize) -> Result<Vec<u8>, GpuError> {
        let mut encoder = self.device.create_command_encoder(&Default::default());
        encoder.copy_buffer_to_buffer(buffer, 0, &self.readback, 0, bytes as u64);
        self.queue.submit([encoder.finish()]);
        self.readback
            .slice(..bytes as u64)
            .map_async(wgpu::MapMode::Read, |_| {});
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| GpuError::Readback(e.to_string()))?;
        let data = self
            .readback
            .slice(..bytes as u64)
            .get_mapped_range()
            .map_err(|e| GpuError::Readback(format!("{e:?}")))?
            .to_vec();
        self.readback.unmap();
        Ok(data)
    }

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
        encoder.clear_buffer(&self.ranges, 0, None);
        let bg_project = self.project.bind(
            dev,
            &[
                &self.camera,
                &self.params,
                &self.projected,
                &self.counts,
                &self.sh_rest,
            ],
        );
        let bg_scan = self.scan.bind(
            dev,
            &[&self.camera, &self.counts, &self.offsets, &self.total],
        );
        let bg_args = self.sort_args.bind(
            dev,
            &[&self.total, &self.pass_k, &self.indirect, &self.lengths],
        );
        let bg_emit = self.emit.bind(
            dev,
            &[
                &self.camera,
                &self.projected,
                &self.counts,
                &self.offsets,
                &self.keys,
                &self.values,
            ],
        );
        let bg_pad = self.pad_keys.bind(dev, &[&self.lengths, &self.keys]);
        // tile ranges read the clamped intersection count, lengths[0]
        let bg_ranges = self
            .ranges_k
            .bind(dev, &[&self.keys, &self.lengths, &self.ranges]);
        let bg_raster = self.raster.bind(
            dev,
            &[
                &self.camera,
                &self.projected,
                &self.values,
                &self.ranges,
                &self.colour,
                &self.extra,
            ],
        );
        let passes = self.pass_uniforms.len() as u64;
        {
            let mut pass = encoder.begin_compute_pass(&Default::default());
            pass.set_pipeline(&self.project.pipeline);
            pass.set_bind_group(0, &bg_project, &[]);
            pass.dispatch_workgroups((n as u32).div_ceil(64).max(1), 1, 1);
            pass.set_pipeline(&self.scan.pipeline);
            pass.set_bind_group(0, &bg_scan, &[]);
            pass.dispatch_workgroups(1, 1, 1);
            pass.set_pipeline(&self.sort_args.pipeline);
            pass.set_bind_group(0, &bg_args, &[]);
            pass.dispatch_workgroups((passes as u32).div_ceil(64).max(1), 1, 1);
            pass.set_pipeline(&self.emit.pipeline);
            pass.set_bind_group(0, &bg_emit, &[]);
            pass.dispatch_workgroups((n as u32).div_ceil(64).max(1), 1, 1);
            pass.set_pipeline(&self.pad_keys.pipeline);
            pass.set_bind_group(0, &bg_pad, &[]);
            pass.dispatch_workgroups_indirect(&self.indirect, passes * 12);
            pass.set_pipeline(&self.sort.pipeline);
            for (p, bg) in self.sort_groups.iter().enumerate() {
                pass.set_bind_group(0, bg, &[]);
                pass.dispatch_workgroups_indirect(&self.indirect, p as u64 * 12);
            }
            pass.set_pipeline(&self.ranges_k.pipeline);
            pass.set_bind_group(0, &bg_ranges, &[]);
            pass.dispatch_workgroups_indirect(&self.indirect, passes * 12 + 12);
            pass.set_pipeline(&self.raster.pipeline);
            pass.set_bind_group(0, &bg_raster, &[]);
            pass.dispatch_workgroups(tx, ty, 1);
        }
        self.queue.submit([encoder.finish()]);
        let lengths: Vec<u32> = bytemuck::cast_slice(&self.read(&self.lengths, 16)?).to_vec();
        let total = lengths[3] as usize;
        if total > self.max_intersections {
            return Err(GpuError::Intersections {
                got: total,
                capacity: self.max_intersections,
            });
        }
        let colour: Vec<f32> =
            bytemuck::cast_slice(&self.read(&self.colour, pixels * 16)?).to_vec();
        let extra: Vec<f32> = bytemuck::cast_slice(&self.read(&self.extra, pixels * 16)?).to_vec();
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

    /// Records the backward pass of the last render into a new encoder.
    fn record_backward(&mut self, dl: &PixelGrads) -> wgpu::CommandEncoder {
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
            &self.dl_dpixel,
            0,
            bytemuck::cast_slice(&packed[..pixels * 4]),
        );
        let dev = &self.device;
        let mut encoder = dev.create_command_encoder(&Default::default());
        encoder.clear_buffer(&self.splat_grads, 0, None);
        let bg_raster = self.raster_bw.bind(
            dev,
            &[
                &self.camera,
                &self.projected,
                &self.values,
                &self.ranges,
                &self.extra,
                &self.dl_dpixel,
                &self.splat_grads,
            ],
        );
        let bg_project = self.project_bw.bind(
            dev,
            &[
                &self.camera,
                &self.params,
                &self.projected,
                &self.counts,
                &self.splat_grads,
                &self.param_grads,
                &self.sh_rest,
                &self.sh_rest_grads,
            ],
        );
        {
            let mut pass = encoder.begin_compute_pass(&Default::default());
            pass.set_pipeline(&self.raster_bw.pipeline);
            pass.set_bind_group(0, &bg_raster, &[]);
            pass.dispatch_workgroups(tx, ty, 1);
            pass.set_pipeline(&self.project_bw.pipeline);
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
    fn read_grads(&self, grads: &mut Grads) -> Result<(), GpuError> {
        let n = self.last.0;
        let raw: Vec<f32> =
            bytemuck::cast_slice(&self.read(&self.param_grads, (n * 64).max(16))?).to_vec();
        grads.clear(n);
        for (i, v) in raw.chunks_exact(16).take(n).enumerate() {
            let p = Packed::of(v);
            grads.means[i] = p.mean;
            grads.opacity_logits[i] = p.opacity_logit;
            grads.log_scales[i] = p.log_scale;
            grads.rotations[i] = p.rotation;
            grads.sh_dc[i] = p.sh_dc;
        }
        let stride = self.last_sh_stride;
        if stride > 0 && n > 0 {
            let raw: Vec<f32> =
                bytemuck::cast_slice(&self.read(&self.sh_rest_grads, n * stride * 4)?).to_vec();
            unpack_sh_rest(&raw, stride, &mut grads.sh_rest);
        }
        Ok(())
    }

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
            self.adam_params.rows = 0;
            self.adam_sh.rows = 0;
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
            .write_buffer(&self.adam_params.hyper, 0, bytemuck::bytes_of(&uniform));
        let stride = self.last_sh_stride;
        if stride > 0 {
            let sh_uniform = AdamUniform {
                lr: [[lr.sh_rest; 4]; 4],
                count: [(n * stride) as u32, 0, 0, 0],
                ..uniform
            };
            self.queue
                .write_buffer(&self.adam_sh.hyper, 0, bytemuck::bytes_of(&sh_uniform));
        }
        let mut encoder = self.record_backward(dl);
        self.adam_params.start_step(&mut encoder, n, 16);
        self.record_adam(
            &mut encoder,
            &self.adam_params,
            &self.params,
            &self.param_grads,
            n,
        );
        if stride > 0 {
            // moments of another stride (a map of another degree) are not this map's
            self.adam_sh.start_step(&mut encoder, n, stride);
            self.record_adam(
                &mut encoder,
                &self.adam_sh,
                &self.sh_rest,
                &self.sh_rest_grads,
                n,
            );
        }
        self.queue.submit([encoder.finish()]);
        if let Some(grads) = grads {
            self.read_grads(grads)?;
        }
        let raw: Vec<f32> =
            bytemuck::cast_slice(&self.read(&self.params, (n * 64).max(16))?).to_vec();
        for (i, v) in raw.chunks_exact(16).take(n).enumerate() {
            let p = Packed::of(v);
            g.means[i] = p.mean;
            g.opacity_logits[i] = p.opacity_logit;
            g.log_scales[i] = p.log_scale;
            g.rotations[i] = p.rotation;
            g.sh_dc[i] = p.sh_dc;
        }
        if stride > 0 && n > 0 {
            let raw: Vec<f32> =
                bytemuck::cast_slice(&self.read(&self.sh_rest, n * stride * 4)?).to_vec();
            unpack_sh_rest(&raw, stride, &mut g.sh_rest);
        }
        Ok(())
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
        let bg = self.adam.bind(
            &self.device,
            &[&group.hyper, params, grads, &group.m, &group.v],
        );
        let mut pass = encoder.begin_compute_pass(&Default::default());
        pass.set_pipeline(&self.adam.pipeline);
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
        self.adam_params.rows = self.compact_moments(&self.adam_params, keep)?;
        self.adam_sh.rows = self.compact_moments(&self.adam_sh, keep)?;
        Ok(())
    }
}
