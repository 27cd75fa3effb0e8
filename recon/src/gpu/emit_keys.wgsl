// key emission: each splat writes (tile, depth bits) keys and its index for every tile it
// touches, at its scanned offset. Positive floats order like their bit patterns.

@group(0) @binding(0) var<uniform> cam: Camera;
@group(0) @binding(1) var<storage, read> projected: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> counts: array<u32>;
@group(0) @binding(3) var<storage, read> offsets: array<u32>;
@group(0) @binding(4) var<storage, read_write> keys: array<vec2<u32>>;
@group(0) @binding(5) var<storage, read_write> values: array<u32>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if (i >= cam.params.x || counts[i] == 0u) {
        return;
    }
    let q = projected[3u * i];
    let uv = q.xy;
    let radius = q.w;
    let tb = tile_bounds(uv, radius, cam.size);
    var o = offsets[i];
    for (var y = tb.y; y <= tb.w; y = y + 1u) {
        for (var x = tb.x; x <= tb.z; x = x + 1u) {
            // past the key buffer the frame is refused after read-back (count > capacity)
            if (o < arrayLength(&values)) {
                keys[o] = vec2<u32>(y * cam.size.z + x, bitcast<u32>(q.z));
                values[o] = i;
            }
            o = o + 1u;
        }
    }
}
