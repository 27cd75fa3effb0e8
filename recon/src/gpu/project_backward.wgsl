// project backward: one thread per Gaussian; the chain from the splat's screen-space
// gradients (uv, conic, opacity, colour, depth) through the 2D covariance, the projection's
// Jacobian, the camera-space covariance, R·S, to the stored parameters. The same maths as
// `cpu/backward.rs::chain_to_parameters`, with the colour's SH (`sh.rs::colour_backward`).

@group(0) @binding(0) var<uniform> cam: Camera;
@group(0) @binding(1) var<storage, read> params: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> projected: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> tile_counts: array<u32>;
// 10 per splat: uv.x, uv.y, conic.a, conic.b, opacity, colour rgb, depth, conic.c
@group(0) @binding(4) var<storage, read> splat_grads: array<f32>;
// 4 × vec4 per Gaussian: (mean, opacity logit), (log-scale, _), (quaternion xyzw), (SH DC, _)
@group(0) @binding(5) var<storage, read_write> param_grads: array<vec4<f32>>;
// SH bands 1–3 and their gradients: 3 · sh_rest_count(degree) floats per Gaussian
@group(0) @binding(6) var<storage, read> sh_rest: array<f32>;
@group(0) @binding(7) var<storage, read_write> sh_rest_grads: array<f32>;

fn outer(a: vec3<f32>, b: vec3<f32>) -> mat3x3<f32> {
    return mat3x3<f32>(a * b.x, a * b.y, a * b.z);
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if (i >= cam.params.x) {
        return;
    }
    param_grads[4u * i] = vec4<f32>(0.0);
    param_grads[4u * i + 1u] = vec4<f32>(0.0);
    param_grads[4u * i + 2u] = vec4<f32>(0.0);
    param_grads[4u * i + 3u] = vec4<f32>(0.0);
    let rest = sh_rest_count(cam.params.w);
    let sh_base = 3u * rest * i;
    for (var k = 0u; k < 3u * rest; k = k + 1u) {
        sh_rest_grads[sh_base + k] = 0.0;
    }
    if (tile_counts[i] == 0u) {
        return;
    }
    let b = 10u * i;
    let g_uv = vec2<f32>(splat_grads[b], splat_grads[b + 1u]);
    let ga_c = splat_grads[b + 2u];
    let gb_c = splat_grads[b + 3u];
    let gc_c = splat_grads[b + 9u];
    let g_op = splat_grads[b + 4u];
    let g_col = vec3<f32>(splat_grads[b + 5u], splat_grads[b + 6u], splat_grads[b + 7u]);
    let g_dep = splat_grads[b + 8u];

    let p0 = params[4u * i];
    let dc = params[4u * i + 3u].xyz;
    let view = p0.xyz - cam.centre.xyz;
    let view_len = length(view);
    let dir = view / view_len;
    var raw_col = vec3<f32>(0.5) + dc * SH_C0;
    var sh_y = sh_basis(dir);
    for (var k = 0u; k < rest; k = k + 1u) {
        let o = sh_base + 3u * k;
        raw_col = raw_col + vec3<f32>(sh_rest[o], sh_rest[o + 1u], sh_rest[o + 2u]) * sh_y[k + 1u];
    }
    let g_raw = select(vec3<f32>(0.0), g_col, raw_col > vec3<f32>(0.0));
    let g_dc = g_raw * SH_C0;
    // through the view direction d = v / |v|: ∂d/∂v = (I − d dᵀ) / |v|
    var g_view = vec3<f32>(0.0);
    if (rest > 0u) {
        var sh_dy = sh_basis_gradient(dir);
        var g_dir = vec3<f32>(0.0);
        for (var k = 0u; k < rest; k = k + 1u) {
            let o = sh_base + 3u * k;
            let c = vec3<f32>(sh_rest[o], sh_rest[o + 1u], sh_rest[o + 2u]);
            let g_c = g_raw * sh_y[k + 1u];
            sh_rest_grads[o] = g_c.x;
            sh_rest_grads[o + 1u] = g_c.y;
            sh_rest_grads[o + 2u] = g_c.z;
            g_dir = g_dir + sh_dy[k + 1u] * dot(c, g_raw);
        }
        g_view = (g_dir - dir * dot(dir, g_dir)) / view_len;
    }
    let q1 = projected[3u * i + 1u];
    let opacity = q1.w;
    let g_logit = g_op * opacity * (1.0 - opacity);

    let rot = mat3x3<f32>(cam.r0.xyz, cam.r1.xyz, cam.r2.xyz);
    let w = transpose(rot);
    let p = w * (p0.xyz - cam.centre.xyz);
    let fx = cam.k.x; let fy = cam.k.y;
    let z = p.z; let z2 = z * z; let z3 = z2 * z;
    var g_p = vec3<f32>(fx / z * g_uv.x, fy / z * g_uv.y, -fx * p.x / z2 * g_uv.x - fy * p.y / z2 * g_uv.y + g_dep);

    // ∂L/∂Σ2 = −M G M on the 2×2 block, G the entrywise gradient of the conic M
    let a = q1.x; let bb = q1.y; let c = q1.z;
    let m2 = mat2x2<f32>(vec2<f32>(a, bb), vec2<f32>(bb, c));
    let gm = mat2x2<f32>(vec2<f32>(ga_c, 0.5 * gb_c), vec2<f32>(0.5 * gb_c, gc_c));
    let gs2 = (m2 * gm * m2) * -1.0;
    let g_a = gs2[0][0];
    let g_b = gs2[0][1] + gs2[1][0];
    let g_c = gs2[1][1];

    let s = exp(params[4u * i + 1u].xyz);
    let qraw = params[4u * i + 2u];
    let norm = length(qraw);
    let qn = qraw / norm;
    let x = qn.x; let y = qn.y; let zq = qn.z; let wq = qn.w;
    let r = mat3x3<f32>(
        vec3<f32>(1.0 - 2.0 * (y * y + zq * zq), 2.0 * (x * y + wq * zq), 2.0 * (x * zq - wq * y)),
        vec3<f32>(2.0 * (x * y - wq * zq), 1.0 - 2.0 * (x * x + zq * zq), 2.0 * (y * zq + wq * x)),
        vec3<f32>(2.0 * (x * zq + wq * y), 2.0 * (y * zq - wq * x), 1.0 - 2.0 * (x * x + y * y)),
    );
    let sm = mat3x3<f32>(vec3<f32>(s.x, 0.0, 0.0), vec3<f32>(0.0, s.y, 0.0), vec3<f32>(0.0, 0.0, s.z));
    let m = r * sm;
    let cov_c = w * (m * transpose(m)) * transpose(w);
    // J's third column is −f·t/z with t the clamped tangent (constant where clamped)
    let tg = clamped_tangents(cam.k, cam.size, p);
    let j0 = vec3<f32>(fx / z, 0.0, -fx * tg.x / z);
    let j1 = vec3<f32>(0.0, fy / z, -fy * tg.y / z);
    let g_cov_c = outer(j0, j0) * g_a + outer(j0, j1) * g_b + outer(j1, j1) * g_c;
    let dj0 = cov_c * j0 * (2.0 * g_a) + cov_c * j1 * g_b;
    let dj1 = cov_c * j0 * g_b + cov_c * j1 * (2.0 * g_c);
    g_p.x = g_p.x + dj0.z * (-fx / z2) * tg.z;
    g_p.y = g_p.y + dj1.z * (-fy / z2) * tg.w;
    g_p.z = g_p.z + dj0.x * (-fx / z2) + dj0.z * (fx * tg.x / z2 + tg.z * fx * p.x / z3) + dj1.y * (-fy / z2) + dj1.z * (fy * tg.y / z2 + tg.w * fy * p.y / z3);
    let g_mean = rot * g_p + g_view;

    let g_cov_w = transpose(w) * g_cov_c * w;
    let g_m = (g_cov_w + transpose(g_cov_w)) * m;
    let rt_gm = transpose(r) * g_m;
    let g_log_s = vec3<f32>(rt_gm[0][0] * s.x, rt_gm[1][1] * s.y, rt_gm[2][2] * s.z);
    let gr = g_m * sm;
    // G(row, col) = gr[col][row]
    let dw = 2.0 * (-zq * gr[1][0] + y * gr[2][0] + zq * gr[0][1] - x * gr[2][1] - y * gr[0][2] + x * gr[1][2]);
    let dx = 2.0 * (y * gr[1][0] + zq * gr[2][0] + y * gr[0][1] - 2.0 * x * gr[1][1] - wq * gr[2][1]
        + zq * gr[0][2] + wq * gr[1][2] - 2.0 * x * gr[2][2]);
    let dy = 2.0 * (-2.0 * y * gr[0][0] + x * gr[1][0] + wq * gr[2][0] + x * gr[0][1] + zq * gr[2][1]
        - wq * gr[0][2] + zq * gr[1][2] - 2.0 * y * gr[2][2]);
    let dz = 2.0 * (-2.0 * zq * gr[0][0] - wq * gr[1][0] + x * gr[2][0] + wq * gr[0][1] - 2.0 * zq * gr[1][1]
        + y * gr[2][1] + x * gr[0][2] + y * gr[1][2]);
    let dqn = vec4<f32>(dx, dy, dz, dw);
    let dq = (dqn - qn * dot(qn, dqn)) / norm;

    param_grads[4u * i] = vec4<f32>(g_mean, g_logit);
    param_grads[4u * i + 1u] = vec4<f32>(g_log_s, 0.0);
    param_grads[4u * i + 2u] = dq;
    param_grads[4u * i + 3u] = vec4<f32>(g_dc, 0.0);
}
