// sort arguments: sizes the bitonic sort from the GPU-side intersection count, so nothing is
// read back between projection and rasterisation. Passes (j, k) are recorded once for the
// largest sort; each gets its workgroup count here (0 when its k exceeds this frame's
// power-of-two length), then the padding and tile-range dispatches.
// lengths: [intersections (clamped to the key buffer), sort length, key capacity, raw count]

@group(0) @binding(0) var<storage, read> total: array<u32>;
@group(0) @binding(1) var<storage, read> pass_k: array<u32>;
@group(0) @binding(2) var<storage, read_write> args: array<u32>;
@group(0) @binding(3) var<storage, read_write> lengths: array<u32>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let passes = arrayLength(&pass_k);
    let n = min(total[0], lengths[2]);
    var len = 1u;
    while (len < n) {
        len = len * 2u;
    }
    let groups = (len + 255u) / 256u;
    let i = gid.x;
    if (i < passes) {
        args[3u * i] = select(0u, groups, pass_k[i] <= len);
        args[3u * i + 1u] = 1u;
        args[3u * i + 2u] = 1u;
    }
    if (i == 0u) {
        // padding over [n, len)
        args[3u * passes] = groups;
        args[3u * passes + 1u] = 1u;
        args[3u * passes + 2u] = 1u;
        // tile ranges over [0, n)
        args[3u * passes + 3u] = max((n + 255u) / 256u, 1u);
        args[3u * passes + 4u] = 1u;
        args[3u * passes + 5u] = 1u;
        lengths[0] = n;
        lengths[1] = len;
        lengths[3] = total[0];
    }
}
