// rasterize backward: one workgroup per 16×16 tile, one thread per pixel. The workgroup walks
// the tile's list back to front in lock step (a uniform loop bound: the deepest last
// contributor of the tile), each thread computes its pixel's gradient for the splat, the 256
// contributions are summed in shared memory, and one thread adds the sum to the splat's
// global gradient with a compare-and-swap loop on u32 bit patterns (no float atomics).
// Threads outside the image contribute zeros but take every barrier.

// bindings 0–3: tile_lists.wgsl
// forward outputs: (depth, final T, last, _)
@group(0) @binding(4) var<storage, read> extra: array<vec4<f32>>;
// ∂L/∂(colour rgb, depth) per pixel
@group(0) @binding(5) var<storage, read> dl_dpixel: array<vec4<f32>>;
// 10 per splat: uv (2), conic (3), opacity, colour (3), depth
@group(0) @binding(6) var<storage, read_write> splat_grads: array<atomic<u32>>;

const G: u32 = 10u;
var<workgroup> red: array<f32, 2560>;
var<workgroup> deepest: atomic<u32>;
var<workgroup> deepest_plain: u32;

fn add_f32(i: u32, v: f32) {
    if (v == 0.0) {
        return;
    }
    var old = atomicLoad(&splat_grads[i]);
    loop {
        let r = atomicCompareExchangeWeak(&splat_grads[i], old, bitcast<u32>(bitcast<f32>(old) + v));
        if (r.exchanged) {
            break;
        }
        old = r.old_value;
    }
}

@compute @workgroup_size(16, 16)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>,
        @builtin(local_invocation_index) t: u32) {
    let x = wid.x * TILE + lid.x;
    let y = wid.y * TILE + lid.y;
    let inside = x < cam.size.x && y < cam.size.y;
    let tile = wid.y * cam.size.z + wid.x;
    let range = ranges[tile];
    let alpha_min = bitcast<f32>(cam.params.z);
    var last = 0u;
    var final_t = 1.0;
    var dc = vec3<f32>(0.0);
    var dd = 0.0;
    if (inside) {
        let i = y * cam.size.x + x;
        let e = extra[i];
        final_t = e.y;
        last = u32(e.z);
        let g = dl_dpixel[i];
        dc = g.xyz;
        dd = g.w;
    }
    if (t == 0u) {
        atomicStore(&deepest, 0u);
    }
    workgroupBarrier();
    atomicMax(&deepest, last);
    workgroupBarrier();
    if (t == 0u) {
        deepest_plain = atomicLoad(&deepest);
    }
    let n = workgroupUniformLoad(&deepest_plain);
    var tr = final_t;
    var accum_c = vec3<f32>(0.0);
    var accum_d = 0.0;
    var last_alpha = 0.0;
    var last_colour = vec3<f32>(0.0);
    var last_depth = 0.0;
    let bg_dot = dot(cam.background.xyz, dc);
    for (var kk = 0u; kk < n; kk = kk + 1u) {
        let k = n - 1u - kk;
        let j = values[range.x + k];
        var g = array<f32, 10>(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
        if (k < last) {
            let q0 = projected[3u * j];
            let q1 = projected[3u * j + 1u];
            let col = projected[3u * j + 2u].xyz;
            let dx = f32(x) - q0.x;
            let dy = f32(y) - q0.y;
            let power = -0.5 * (q1.x * dx * dx + q1.z * dy * dy) - q1.y * dx * dy;
            let gauss = exp(power);
            let raw = q1.w * gauss;
            let alpha = min(raw, ALPHA_MAX);
            if (power <= 0.0 && alpha >= alpha_min) {
                tr = tr / (1.0 - alpha);
                let weight = alpha * tr;
                g[5] = dc.x * weight;
                g[6] = dc.y * weight;
                g[7] = dc.z * weight;
                g[8] = dd * weight;
                accum_c = last_colour * last_alpha + accum_c * (1.0 - last_alpha);
                accum_d = last_depth * last_alpha + accum_d * (1.0 - last_alpha);
                last_alpha = alpha;
                last_colour = col;
                last_depth = q0.z;
                var dl_dalpha = (dot(col - accum_c, dc) + (q0.z - accum_d) * dd) * tr;
                dl_dalpha = dl_dalpha - final_t / (1.0 - alpha) * bg_dot;
                if (raw <= ALPHA_MAX) {
                    g[4] = gauss * dl_dalpha;
                    let dl_dp = q1.w * gauss * dl_dalpha;
                    g[2] = dl_dp * (-0.5 * dx * dx);
                    g[3] = dl_dp * (-dx * dy);
                    g[9] = dl_dp * (-0.5 * dy * dy);
                    g[0] = dl_dp * (q1.x * dx + q1.y * dy);
                    g[1] = dl_dp * (q1.y * dx + q1.z * dy);
                }
            }
        }
        for (var c = 0u; c < G; c = c + 1u) {
            red[c * 256u + t] = g[c];
        }
        workgroupBarrier();
        for (var s = 128u; s > 0u; s = s / 2u) {
            if (t < s) {
                for (var c = 0u; c < G; c = c + 1u) {
                    red[c * 256u + t] = red[c * 256u + t] + red[c * 256u + t + s];
                }
            }
            workgroupBarrier();
        }
        if (t < G) {
            // layout: uv.x, uv.y, conic.a, conic.b, opacity, colour rgb, depth, conic.c
            add_f32(j * G + t, red[t * 256u]);
        }
        workgroupBarrier();
    }
}
