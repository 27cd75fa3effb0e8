//! Offscreen wgpu rasterizer: scene → RGB8 + linear depth (metres along the camera z axis)
//! at any pose. Runs on any adapter; without a GPU, Mesa's lavapipe gives one on the CPU.

use super::scene::{Scene, TEXTURE_SIZE};
use crate::wire::{Intrinsics, Pose};
use bytemuck::{Pod, Zeroable};
use glam::{Mat4, Vec4};
use thiserror::Error;

/// Near and far clip planes, metres.
pub const NEAR_M: f32 = 0.05;
pub const FAR_M: f32 = 100.0;

#[derive(Debug, Error)]
pub enum RenderError {
    #[error(transparent)]
    Open(#[from] vantage_gpu::GpuOpenError),
    #[error("reading the frame back from the GPU failed: {0}")]
    Readback(String),
    #[error("output buffers have the wrong size: rgb needs {rgb} bytes and depth {depth} values")]
    OutputSize { rgb: usize, depth: usize },
    #[error("image size {width}x{height} is not supported (1..=4096 each)")]
    Size { width: u32, height: u32 },
}

/// The process's one headless device (`vantage-gpu`); renderers and the mapper share it.
pub use vantage_gpu::{Gpu, GpuOpenError};

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Vertex {
    position: [f32; 3],
    uv: [f32; 2],
    material: u32,
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct GpuMaterial {
    colour: [f32; 4],
    texture: i32,
    detail: u32,
    seed: u32,
    pad: u32,
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct CameraUniform {
    clip_from_world: [[f32; 4]; 4],
    camera_from_world: [[f32; 4]; 4],
    light: [f32; 4],
}

/// `clip_from_camera` for an OpenCV pinhole camera (x right, y down, z forward) with wgpu's
/// clip conventions (NDC y up, depth 0..1). Pixel centres sit at integer OpenCV coordinates,
/// i.e. framebuffer coordinate `u + 0.5`.
pub fn clip_from_camera(k: &Intrinsics, width: u32, height: u32) -> Mat4 {
    let (w, h) = (width as f32, height as f32);
    let (cx, cy) = (k.cx + 0.5, k.cy + 0.5);
    let a = FAR_M / (FAR_M - NEAR_M);
    Mat4::from_cols(
        Vec4::new(2.0 * k.fx / w, 0.0, 0.0, 0.0),
        Vec4::new(0.0, -2.0 * k.fy / h, 0.0, 0.0),
        Vec4::new(2.0 * cx / w - 1.0, 1.0 - 2.0 * cy / h, a, 1.0),
        Vec4::new(0.0, 0.0, -a * NEAR_M, 0.0),
    )
}

pub fn world_from_camera_matrix(pose: &Pose) -> Mat4 {
    Mat4::from_rotation_translation(pose.rotation(), pose.translation())
}

struct Readback {
    buffer: wgpu::Buffer,
    padded_row: u32,
}

impl Readback {
    /// Visits the rows of the mapped buffer (without their padding to 256 bytes), then unmaps.
    fn for_each_row(
        &self,
        height: u32,
        mut f: impl FnMut(usize, &[u8]),
    ) -> Result<(), RenderError> {
        {
            let data = self
                .buffer
                .get_mapped_range(..)
                .map_err(|e| RenderError::Readback(format!("{e:?}")))?;
            for (y, row) in data
                .chunks(self.padded_row as usize)
                .take(height as usize)
                .enumerate()
            {
                f(y, row);
            }
        }
        self.buffer.unmap();
        Ok(())
    }
}

/// A renderer of one scene at one image size. Buffers are allocated once; `render` reuses them.
pub struct Renderer {
    gpu: std::sync::Arc<Gpu>,
    pipeline: wgpu::RenderPipeline,
    bind_group: wgpu::BindGroup,
    vertices: wgpu::Buffer,
    indices: wgpu::Buffer,
    index_count: u32,
    uniform: wgpu::Buffer,
    colour: wgpu::Texture,
    depth_linear: wgpu::Texture,
    depth: wgpu::Texture,
    colour_readback: Readback,
    depth_readback: Readback,
    pub width: u32,
    pub height: u32,
    scene_seed: u32,
}

const COLOUR_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;
const DEPTH_LINEAR_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::R32Float;

impl Renderer {
    /// The device it renders on (to hand to the mapper: one device per process).
    pub fn gpu(&self) -> &std::sync::Arc<Gpu> {
        &self.gpu
    }

    pub fn new(
        gpu: std::sync::Arc<Gpu>,
        scene: &Scene,
        width: u32,
        height: u32,
        scene_seed: u32,
    ) -> Result<Self, RenderError> {
        if width == 0 || height == 0 || width > 4096 || height > 4096 {
            return Err(RenderError::Size { width, height });
        }
        let device = &gpu.device;
        use wgpu::util::DeviceExt;
        let verts: Vec<Vertex> = (0..scene.positions.len())
            .map(|i| Vertex {
                position: scene.positions[i].to_array(),
                uv: scene.uvs[i].to_array(),
                material: scene.material_of_vertex[i],
            })
            .collect();
        let vertices = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("scene vertices"),
            contents: bytemuck::cast_slice(&verts),
            usage: wgpu::BufferUsages::VERTEX,
        });
        let indices = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("scene indices"),
            contents: bytemuck::cast_slice(&scene.indices),
            usage: wgpu::BufferUsages::INDEX,
        });
        let mats: Vec<GpuMaterial> = scene
            .materials
            .iter()
            .map(|m| GpuMaterial {
                colour: m.base_colour,
                texture: m.texture.map(|t| t as i32).unwrap_or(-1),
                detail: m.detail as u32,
                seed: m.detail_seed,
                pad: 0,
            })
            .collect();
        let materials = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("materials"),
            contents: bytemuck::cast_slice(&mats),
            usage: wgpu::BufferUsages::STORAGE,
        });
        let uniform = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("camera"),
            size: std::mem::size_of::<CameraUniform>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });

        let layers = scene.textures.len().max(1) as u32;
        let texture = device.create_texture(&wgpu::TextureDescriptor {
            label: Some("scene textures"),
            size: wgpu::Extent3d {
                width: TEXTURE_SIZE,
                height: TEXTURE_SIZE,
                depth_or_array_layers: layers.max(2), // a 1-layer texture would get a 2-D view
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: wgpu::TextureFormat::Rgba8Unorm,
            usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
            view_formats: &[],
        });
        for (layer, t) in scene.textures.iter().enumerate() {
            gpu.queue.write_texture(
                wgpu::TexelCopyTextureInfo {
                    texture: &texture,
                    mip_level: 0,
                    origin: wgpu::Origin3d {
                        x: 0,
                        y: 0,
                        z: layer as u32,
                    },
                    aspect: wgpu::TextureAspect::All,
                },
                &t.rgba,
                wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(4 * TEXTURE_SIZE),
                    rows_per_image: Some(TEXTURE_SIZE),
                },
                wgpu::Extent3d {
                    width: TEXTURE_SIZE,
                    height: TEXTURE_SIZE,
                    depth_or_array_layers: 1,
                },
            );
        }
        let texture_view = texture.create_view(&wgpu::TextureViewDescriptor {
            dimension: Some(wgpu::TextureViewDimension::D2Array),
            ..Default::default()
        });
        let sampler = device.create_sampler(&wgpu::SamplerDescriptor {
            address_mode_u: wgpu::AddressMode::Repeat,
            address_mode_v: wgpu::AddressMode::Repeat,
            mag_filter: wgpu::FilterMode::Linear,
            min_filter: wgpu::FilterMode::Linear,
            ..Default::default()
        });

        let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("render.wgsl"),
            source: wgpu::ShaderSource::Wgsl(include_str!("render.wgsl").into()),
        });
        let entry = |binding, visibility, ty| wgpu::BindGroupLayoutEntry {
            binding,
            visibility,
            ty,
            count: None,
        };
        let buffer = |ty| wgpu::BindingType::Buffer {
            ty,
            has_dynamic_offset: false,
            min_binding_size: None,
        };
        let (both, fragment) = (
            wgpu::ShaderStages::VERTEX_FRAGMENT,
            wgpu::ShaderStages::FRAGMENT,
        );
        let bgl = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("scene"),
            entries: &[
                entry(0, both, buffer(wgpu::BufferBindingType::Uniform)),
                entry(
                    1,
                    fragment,
                    buffer(wgpu::BufferBindingType::Storage { read_only: true }),
                ),
                entry(
                    2,
                    fragment,
                    wgpu::BindingType::Texture {
                        sample_type: wgpu::TextureSampleType::Float { filterable: true },
                        view_dimension: wgpu::TextureViewDimension::D2Array,
                        multisampled: false,
                    },
                ),
                entry(
                    3,
                    fragment,
                    wgpu::BindingType::Sampler(wgpu::SamplerBindingType::Filtering),
                ),
            ],
        });
        let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("scene"),
            layout: &bgl,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: uniform.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: materials.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 2,
                    resource: wgpu::BindingResource::TextureView(&texture_view),
                },
                wgpu::BindGroupEntry {
                    binding: 3,
                    resource: wgpu::BindingResource::Sampler(&sampler),
                },
            ],
        });
        let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("scene"),
            bind_group_layouts: &[Some(&bgl)],
            immediate_size: 0,
        });
        let pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("scene"),
            layout: Some(&layout),
            vertex: wgpu::VertexState {
                module: &shader,
                entry_point: Some("vs_main"),
                compilation_options: Default::default(),
                buffers: &[Some(wgpu::VertexBufferLayout {
                    array_stride: std::mem::size_of::<Vertex>() as u64,
                    step_mode: wgpu::VertexStepMode::Vertex,
                    attributes: &wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x2, 2 => Uint32],
                })],
            },
            primitive: wgpu::PrimitiveState {
                topology: wgpu::PrimitiveTopology::TriangleList,
                cull_mode: None,
                ..Default::default()
            },
            depth_stencil: Some(wgpu::DepthStencilState {
                format: wgpu::TextureFormat::Depth32Float,
                depth_write_enabled: Some(true),
                depth_compare: Some(wgpu::CompareFunction::Less),
                stencil: Default::default(),
                bias: Default::default(),
            }),
            multisample: Default::default(),
            fragment: Some(wgpu::FragmentState {
                module: &shader,
                entry_point: Some("fs_main"),
                compilation_options: Default::default(),
                targets: &[
                    Some(COLOUR_FORMAT.into()),
                    Some(DEPTH_LINEAR_FORMAT.into()),
                ],
            }),
            multiview_mask: None,
            cache: None,
        });

        let target = |format, label| {
            device.create_texture(&wgpu::TextureDescriptor {
                label: Some(label),
                size: wgpu::Extent3d {
                    width,
                    height,
                    depth_or_array_layers: 1,
                },
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format,
                usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
                view_formats: &[],
            })
        };
        let colour = target(COLOUR_FORMAT, "colour");
        let depth_linear = target(DEPTH_LINEAR_FORMAT, "depth (linear)");
        let depth = target(wgpu::TextureFormat::Depth32Float, "depth buffer");
        let readback = |label| {
            let padded_row = (4 * width).next_multiple_of(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT);
            Readback {
                buffer: device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some(label),
                    size: padded_row as u64 * height as u64,
                    usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                    mapped_at_creation: false,
                }),
                padded_row,
            }
        };
        let colour_readback = readback("colour readback");
        let depth_readback = readback("depth readback");
        Ok(Renderer {
            gpu,
            pipeline,
            bind_group,
            vertices,
            indices,
            index_count: scene.indices.len() as u32,
            uniform,
            colour,
            depth_linear,
            depth,
            colour_readback,
            depth_readback,
            width,
            height,
            scene_seed,
        })
    }

    pub fn adapter(&self) -> String {
        self.gpu.describe()
    }

    /// Renders at `world_from_camera` into `rgb` (`w*h*3` bytes) and `depth_m` (`w*h`, metres
    /// along the optical axis, 0 where nothing was hit).
    pub fn render(
        &self,
        world_from_camera: &Pose,
        intrinsics: &Intrinsics,
        rgb: &mut [u8],
        depth_m: &mut [f32],
    ) -> Result<(), RenderError> {
        let pixels = (self.width * self.height) as usize;
        if rgb.len() != pixels * 3 || depth_m.len() != pixels {
            return Err(RenderError::OutputSize {
                rgb: pixels * 3,
                depth: pixels,
            });
        }
        let world_from_camera = world_from_camera_matrix(world_from_camera);
        let camera_from_world = world_from_camera.inverse();
        let clip_from_world =
            clip_from_camera(intrinsics, self.width, self.height) * camera_from_world;
        let uniform = CameraUniform {
            clip_from_world: clip_from_world.to_cols_array_2d(),
            camera_from_world: camera_from_world.to_cols_array_2d(),
            light: [0.3, 1.0, 0.5, self.scene_seed as f32],
        };
        let queue = &self.gpu.queue;
        queue.write_buffer(&self.uniform, 0, bytemuck::bytes_of(&uniform));
        let colour_view = self.colour.create_view(&Default::default());
        let depth_linear_view = self.depth_linear.create_view(&Default::default());
        let depth_view = self.depth.create_view(&Default::default());
        let mut encoder = self.gpu.device.create_command_encoder(&Default::default());
        {
            let clear = |c: wgpu::Color| wgpu::Operations {
                load: wgpu::LoadOp::Clear(c),
                store: wgpu::StoreOp::Store,
            };
            let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("scene"),
                color_attachments: &[
                    Some(wgpu::RenderPassColorAttachment {
                        view: &colour_view,
                        depth_slice: None,
                        resolve_target: None,
                        ops: clear(wgpu::Color::BLACK),
                    }),
                    Some(wgpu::RenderPassColorAttachment {
                        view: &depth_linear_view,
                        depth_slice: None,
                        resolve_target: None,
                        ops: clear(wgpu::Color::TRANSPARENT),
                    }),
                ],
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                    view: &depth_view,
                    depth_ops: Some(wgpu::Operations {
                        load: wgpu::LoadOp::Clear(1.0),
                        store: wgpu::StoreOp::Discard,
                    }),
                    stencil_ops: None,
                }),
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            pass.set_pipeline(&self.pipeline);
            pass.set_bind_group(0, &self.bind_group, &[]);
            pass.set_vertex_buffer(0, self.vertices.slice(..));
            pass.set_index_buffer(self.indices.slice(..), wgpu::IndexFormat::Uint32);
            pass.draw_indexed(0..self.index_count, 0, 0..1);
        }
        for (texture, rb) in [
            (&self.colour, &self.colour_readback),
            (&self.depth_linear, &self.depth_readback),
        ] {
            encoder.copy_texture_to_buffer(
                texture.as_image_copy(),
                wgpu::TexelCopyBufferInfo {
                    buffer: &rb.buffer,
                    layout: wgpu::TexelCopyBufferLayout {
                        offset: 0,
                        bytes_per_row: Some(rb.padded_row),
                        rows_per_image: Some(self.height),
                    },
                },
                wgpu::Extent3d {
                    width: self.width,
                    height: self.height,
                    depth_or_array_layers: 1,
                },
            );
        }
        queue.submit([encoder.finish()]);
        for rb in [&self.colour_readback, &self.depth_readback] {
            rb.buffer.slice(..).map_async(wgpu::MapMode::Read, |_| {});
        }
        self.gpu
            .device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| RenderError::Readback(e.to_string()))?;
        let w = self.width as usize;
        self.colour_readback.for_each_row(self.height, |y, row| {
            for x in 0..w {
                rgb[3 * (y * w + x)..3 * (y * w + x) + 3].copy_from_slice(&row[4 * x..4 * x + 3]);
            }
        })?;
        self.depth_readback.for_each_row(self.height, |y, row| {
            let src: &[f32] = bytemuck::cast_slice(&row[..4 * w]);
            depth_m[y * w..(y + 1) * w].copy_from_slice(src);
        })?;
        Ok(())
    }
}
