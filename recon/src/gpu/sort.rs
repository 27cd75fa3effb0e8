//! Sorting the tile intersections on the GPU: `sort_args.wgsl` turns the intersection count
//! (written by the prefix sum) into the workgroup counts of the bitonic passes this frame
//! needs, the key padding and the tile ranges — all dispatched indirectly, nothing read
//! back; `pad_keys.wgsl` fills the keys up to the sort's power of two; `sort.wgsl` is one
//! bitonic compare-exchange pass, every pass of the largest sort recorded once.

use super::{storage, Kernel};
use wgpu::util::DeviceExt;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct PassUniform {
    j: u32,
    k: u32,
    _pad: [u32; 2],
}

/// The sort's kernels and buffers, for up to `max_intersections` keys.
pub(super) struct Sorter {
    sort: Kernel,
    sort_args: Kernel,
    pad_keys: Kernel,
    /// (tile, depth bits) keys and their splat indices, at the sort's power-of-two length.
    pub(super) keys: wgpu::Buffer,
    pub(super) values: wgpu::Buffer,
    /// `k` of every bitonic pass of the largest sort, and one uniform (j, k) per pass.
    pass_k: wgpu::Buffer,
    pass_uniforms: Vec<wgpu::Buffer>,
    /// One bind group per pass (fixed buffers: made once).
    groups: Vec<wgpu::BindGroup>,
    /// Indirect workgroup counts: 3 per pass, then padding, then tile ranges.
    pub(super) indirect: wgpu::Buffer,
    /// [intersections, sort length, key capacity, raw count], written on the GPU.
    pub(super) lengths: wgpu::Buffer,
}

impl Sorter {
    pub(super) fn new(device: &wgpu::Device, max_intersections: usize) -> Sorter {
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
        let pass_uniforms: Vec<wgpu::Buffer> = passes
            .iter()
            .map(|p| {
                device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                    label: Some("sort pass"),
                    contents: bytemuck::bytes_of(p),
                    usage: wgpu::BufferUsages::UNIFORM,
                })
            })
            .collect();
        let sort = Kernel::new(device, "sort", include_str!("sort.wgsl"), false);
        let keys = storage(device, "keys", sort_len * 8);
        let values = storage(device, "values", sort_len * 4);
        let lengths = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("lengths"),
            contents: bytemuck::cast_slice(&[0u32, 0, sort_len as u32, 0]),
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
        });
        let groups = pass_uniforms
            .iter()
            .map(|u| sort.bind(device, &[u, &keys, &values, &lengths]))
            .collect();
        Sorter {
            sort_args: Kernel::new(device, "sort_args", include_str!("sort_args.wgsl"), false),
            pad_keys: Kernel::new(device, "pad_keys", include_str!("pad_keys.wgsl"), false),
            sort,
            keys,
            values,
            pass_k: device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("sort pass k"),
                contents: bytemuck::cast_slice(&pass_k),
                usage: wgpu::BufferUsages::STORAGE,
            }),
            indirect: device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("indirect dispatch"),
                size: ((passes.len() + 2) * 12) as u64,
                usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::INDIRECT,
                mapped_at_creation: false,
            }),
            pass_uniforms,
            groups,
            lengths,
        }
    }

    fn passes(&self) -> u64 {
        self.pass_uniforms.len() as u64
    }

    /// The indirect offset of the tile-ranges dispatch.
    pub(super) fn ranges_offset(&self) -> u64 {
        self.passes() * 12 + 12
    }

    /// The workgroup counts from the intersection count in `total[0]`.
    pub(super) fn bind_args(&self, device: &wgpu::Device, total: &wgpu::Buffer) -> wgpu::BindGroup {
        self.sort_args.bind(
            device,
            &[total, &self.pass_k, &self.indirect, &self.lengths],
        )
    }

    /// Records the arguments' pass (before the keys are emitted).
    pub(super) fn record_args(&self, pass: &mut wgpu::ComputePass, args: &wgpu::BindGroup) {
        pass.set_pipeline(&self.sort_args.pipeline);
        pass.set_bind_group(0, args, &[]);
        pass.dispatch_workgroups((self.passes() as u32).div_ceil(64).max(1), 1, 1);
    }

    /// Records the padding and every bitonic pass (after the keys are emitted).
    pub(super) fn record_sort(&self, device: &wgpu::Device, pass: &mut wgpu::ComputePass) {
        let pad = self.pad_keys.bind(device, &[&self.lengths, &self.keys]);
        pass.set_pipeline(&self.pad_keys.pipeline);
        pass.set_bind_group(0, &pad, &[]);
        pass.dispatch_workgroups_indirect(&self.indirect, self.passes() * 12);
        pass.set_pipeline(&self.sort.pipeline);
        for (p, bg) in self.groups.iter().enumerate() {
            pass.set_bind_group(0, bg, &[]);
            pass.dispatch_workgroups_indirect(&self.indirect, p as u64 * 12);
        }
    }

    pub(super) fn buffers(&self) -> [&wgpu::Buffer; 4] {
        [&self.keys, &self.values, &self.indirect, &self.lengths]
    }
}

#[cfg(test)]
mod tests {
    use super::super::read_buffer;
    use super::*;
    use rand::{Rng, SeedableRng};

    /// Sorts `keys` (with their indices as values) on the GPU as a frame does, from a count
    /// in `total`; returns the sorted keys and values of the first `keys.len()`.
    fn gpu_sort(
        gpu: &vantage_gpu::Gpu,
        keys: &[[u32; 2]],
        capacity: usize,
    ) -> (Vec<[u32; 2]>, Vec<u32>) {
        let (device, queue) = (&gpu.device, &gpu.queue);
        let sorter = Sorter::new(device, capacity);
        let n = keys.len();
        queue.write_buffer(&sorter.keys, 0, bytemuck::cast_slice(keys));
        let values: Vec<u32> = (0..n as u32).collect();
        queue.write_buffer(&sorter.values, 0, bytemuck::cast_slice(&values));
        let total = storage(device, "total", 16);
        queue.write_buffer(&total, 0, bytemuck::cast_slice(&[n as u32, 0, 0, 0]));
        let args = sorter.bind_args(device, &total);
        let mut encoder = device.create_command_encoder(&Default::default());
        {
            let mut pass = encoder.begin_compute_pass(&Default::default());
            sorter.record_args(&mut pass, &args);
            sorter.record_sort(device, &mut pass);
        }
        queue.submit([encoder.finish()]);
        let k: Vec<[u32; 2]> =
            bytemuck::cast_slice(&read_buffer(gpu, &sorter.keys, n * 8).unwrap()).to_vec();
        let v: Vec<u32> =
            bytemuck::cast_slice(&read_buffer(gpu, &sorter.values, n * 4).unwrap()).to_vec();
        (k, v)
    }

    #[test]
    fn the_bitonic_sort_orders_keys_and_carries_their_values() {
        std::env::set_var("XDG_RUNTIME_DIR", std::env::temp_dir());
        let gpu = vantage_gpu::Gpu::new().unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        // lengths not a power of two, below and at the capacity; many equal tiles
        for (n, capacity) in [(1usize, 16usize), (37, 64), (1000, 1024), (3000, 4096)] {
            let keys: Vec<[u32; 2]> = (0..n)
                .map(|_| [rng.random_range(0..40), rng.random::<u32>() >> 1])
                .collect();
            let (sorted, values) = gpu_sort(&gpu, &keys, capacity);
            let mut expected = keys.clone();
            expected.sort();
            assert_eq!(sorted, expected, "n = {n}");
            // each value still names its key
            for (k, v) in sorted.iter().zip(&values) {
                assert_eq!(keys[*v as usize], *k, "n = {n}");
            }
        }
    }
}
