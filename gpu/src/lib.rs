//! The one headless wgpu device of a process. A process that runs the simulator and the
//! mapper (evaluation, training's PSNR term, the benchmarks) opens it once and hands it to
//! both, rather than each opening its own: one adapter choice, one set of limits, one
//! device's memory.
//!
//! The device asks for wgpu's default limits — what the splatting kernels need (eight
//! storage buffers per stage, 16×16 workgroups) — and, on an adapter that cannot give them
//! (a GL-only, downlevel device), for the downlevel defaults the simulator's renderer needs;
//! a user of the device checks it with [`Gpu::refuse_below`], which names the limit short.

use thiserror::Error;

#[derive(Debug, Error)]
pub enum GpuOpenError {
    #[error("no wgpu adapter found ({0}); on a machine without a GPU install Mesa's lavapipe: `apt-get install mesa-vulkan-drivers libvulkan1`")]
    NoAdapter(String),
    #[error("the wgpu device could not be created: {0}")]
    Device(String),
}

/// A device whose limits are below what a user needs, every short limit named.
#[derive(Debug, Error)]
#[error("the GPU device {device} is below what {user} needs: {}", short.join(", "))]
pub struct BelowLimits {
    pub device: String,
    pub user: &'static str,
    /// `name: has < needs`, per limit.
    pub short: Vec<String>,
}

/// One headless device and its queue (both cheap to clone: wgpu shares them by reference).
pub struct Gpu {
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub adapter_info: wgpu::AdapterInfo,
}

impl Gpu {
    /// The highest-performance adapter of Vulkan, Metal, DX12 or GL (lavapipe on a machine
    /// without a GPU), with wgpu's default limits where it has them.
    pub fn new() -> Result<Self, GpuOpenError> {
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
        .map_err(|e| GpuOpenError::NoAdapter(e.to_string()))?;
        let adapter_info = adapter.get_info();
        let wanted = wgpu::Limits::default();
        let limits = if wanted.check_limits(&adapter.limits()) {
            wanted
        } else {
            wgpu::Limits::downlevel_defaults()
        };
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("vantage"),
            required_features: wgpu::Features::empty(),
            required_limits: limits.using_resolution(adapter.limits()),
            ..Default::default()
        }))
        .map_err(|e| GpuOpenError::Device(e.to_string()))?;
        Ok(Gpu {
            device,
            queue,
            adapter_info,
        })
    }

    /// "llvmpipe (Cpu, Vulkan)" and the like, for logs and benchmark tables.
    pub fn describe(&self) -> String {
        format!(
            "{} ({:?}, {:?})",
            self.adapter_info.name, self.adapter_info.device_type, self.adapter_info.backend
        )
    }

    /// Refuses this device for `user` when any of its limits is below `required`.
    pub fn refuse_below(
        &self,
        required: &wgpu::Limits,
        user: &'static str,
    ) -> Result<(), BelowLimits> {
        refuse_below(&self.device.limits(), required, user, self.describe())
    }
}

/// [`Gpu::refuse_below`] on plain limits (what a test can build by hand).
pub fn refuse_below(
    has: &wgpu::Limits,
    required: &wgpu::Limits,
    user: &'static str,
    device: String,
) -> Result<(), BelowLimits> {
    let mut short = Vec::new();
    required.check_limits_with_fail_fn(has, false, |name, needs, got| {
        short.push(format!("{name}: has {got}, needs {needs}"))
    });
    if short.is_empty() {
        Ok(())
    } else {
        Err(BelowLimits {
            device,
            user,
            short,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_downlevel_device_is_refused_by_the_limit_it_lacks() {
        let e = refuse_below(
            &wgpu::Limits::downlevel_defaults(),
            &wgpu::Limits::default(),
            "the splatting kernels",
            "a GL device".into(),
        )
        .unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("max_storage_buffers_per_shader_stage: has 4, needs 8"),
            "{msg}"
        );
        assert!(
            msg.contains("a GL device") && msg.contains("splatting"),
            "{msg}"
        );
        // and a device with what is asked passes
        refuse_below(
            &wgpu::Limits::default(),
            &wgpu::Limits::default(),
            "x",
            String::new(),
        )
        .unwrap();
    }
}
