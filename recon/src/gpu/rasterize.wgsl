// rasterize: one workgroup per 16×16 tile, one thread per pixel, front to back over the
// tile's depth-sorted splats with 3DGS's clamps and early stop. Outputs colour + alpha,
// (depth, final T, last contributor) per pixel.

// bindings 0–3: tile_lists.wgsl
@group(0) @binding(4) var<storage, read_write> colour: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read_write> extra: array<vec4<f32>>;

@compute @workgroup_size(16, 16)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let x = wid.x * TILE + lid.x;
    let y = wid.y * TILE + lid.y;
    if (x >= cam.size.x || y >= cam.size.y) {
        return;
    }
    let tile = wid.y * cam.size.z + wid.x;
    let range = ranges[tile];
    let alpha_min = bitcast<f32>(cam.params.z);
    var t = 1.0;
    var c = vec3<f32>(0.0);
    var d = 0.0;
    var last = 0u;
    for (var k = range.x; k < range.y; k = k + 1u) {
        let j = values[k];
        let q0 = projected[3u * j];
        let q1 = projected[3u * j + 1u];
        let dx = f32(x) - q0.x;
        let dy = f32(y) - q0.y;
        let power = -0.5 * (q1.x * dx * dx + q1.z * dy * dy) - q1.y * dx * dy;
        if (power > 0.0) {
            continue;
        }
        let alpha = min(q1.w * exp(power), ALPHA_MAX);
        if (alpha < alpha_min) {
            continue;
        }
        let next = t * (1.0 - alpha);
        if (next < T_MIN) {
            break;
        }
        c = c + projected[3u * j + 2u].xyz * (alpha * t);
        d = d + q0.z * alpha * t;
        t = next;
        last = k - range.x + 1u;
    }
    let i = y * cam.size.x + x;
    colour[i] = vec4<f32>(c + cam.background.xyz * t, 1.0 - t);
    extra[i] = vec4<f32>(d, t, f32(last), 0.0);
}
