// project: one thread per Gaussian. 3D covariance → 2D conic, near-plane and frustum culling,
// opacity-aware radius, and the number of 16×16 tiles the splat touches (0 when culled).

@group(0) @binding(0) var<uniform> cam: Camera;
// 4 × vec4 per Gaussian: (mean, opacity logit), (log-scale, _), (quaternion xyzw), (SH DC, _)
@group(0) @binding(1) var<storage, read> params: array<vec4<f32>>;
// 3 × vec4 per Gaussian: (u, v, depth, radius), (conic a, b, c, opacity), (colour, _)
@group(0) @binding(2) var<storage, read_write> projected: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read_write> tile_counts: array<u32>;
// SH bands 1–3: 3 · sh_rest_count(degree) floats per Gaussian (common.wgsl)
@group(0) @binding(4) var<storage, read> sh_rest: array<f32>;

fn quat_to_mat(q: vec4<f32>) -> mat3x3<f32> {
    let n = normalize(q);
    let x = n.x; let y = n.y; let z = n.z; let w = n.w;
    return mat3x3<f32>(
        vec3<f32>(1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z), 2.0 * (x * z - w * y)),
        vec3<f32>(2.0 * (x * y - w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z + w * x)),
        vec3<f32>(2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)),
    );
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if (i >= cam.params.x) {
        return;
    }
    tile_counts[i] = 0u;
    let p0 = params[4u * i];
    let mean = p0.xyz;
    let rot = mat3x3<f32>(cam.r0.xyz, cam.r1.xyz, cam.r2.xyz);
    let w = transpose(rot);
    let p = w * (mean - cam.centre.xyz);
    if (p.z < NEAR) {
        return;
    }
    let s = exp(params[4u * i + 1u].xyz);
    let r = quat_to_mat(params[4u * i + 2u]);
    let m = r * mat3x3<f32>(vec3<f32>(s.x, 0.0, 0.0), vec3<f32>(0.0, s.y, 0.0), vec3<f32>(0.0, 0.0, s.z));
    let cov_w = m * transpose(m);
    let cov_c = w * cov_w * transpose(w);
    let fx = cam.k.x; let fy = cam.k.y;
    let tg = clamped_tangents(cam.k, cam.size, p);
    let j0 = vec3<f32>(fx / p.z, 0.0, -fx * tg.x / p.z);
    let j1 = vec3<f32>(0.0, fy / p.z, -fy * tg.y / p.z);
    let t0 = cov_c * j0;
    let t1 = cov_c * j1;
    let a = dot(j0, t0) + DILATION;
    let b = dot(j0, t1);
    let c = dot(j1, t1) + DILATION;
    let det = a * c - b * b;
    if (det <= 0.0) {
        return;
    }
    let conic = vec3<f32>(c / det, -b / det, a / det);
    let mid = 0.5 * (a + c);
    let lambda = mid + sqrt(max(mid * mid - det, 0.1));
    let opacity = 1.0 / (1.0 + exp(-p0.w));
    // opacity-aware extent (`Cutoffs::extent`): a faint splat reaches fewer σ before its
    // alpha falls below the cut-off, so it lands in fewer tiles' lists
    var extent = bitcast<f32>(cam.params.y);
    let alpha_min = bitcast<f32>(cam.params.z);
    if (alpha_min > 0.0) {
        let reach = 2.0 * log(opacity / alpha_min) + REACH_MARGIN;
        if (!(reach >= 0.0)) {
            return;
        }
        extent = min(extent, sqrt(reach));
    }
    let radius = ceil(extent * sqrt(lambda));
    let uv = vec2<f32>(fx * p.x / p.z + cam.k.z, fy * p.y / p.z + cam.k.w);
    let wf = f32(cam.size.x);
    let hf = f32(cam.size.y);
    if (uv.x + radius < 0.0 || uv.y + radius < 0.0 || uv.x - radius > wf - 1.0 || uv.y - radius > hf - 1.0) {
        return;
    }
    let tb = tile_bounds(uv, radius, cam.size);
    var raw = vec3<f32>(0.5) + params[4u * i + 3u].xyz * SH_C0;
    let rest = sh_rest_count(cam.params.w);
    if (rest > 0u) {
        // p.z ≥ NEAR, so the mean is away from the camera centre
        var y = sh_basis(normalize(mean - cam.centre.xyz));
        let base = 3u * rest * i;
        for (var k = 0u; k < rest; k = k + 1u) {
            let o = base + 3u * k;
            raw = raw + vec3<f32>(sh_rest[o], sh_rest[o + 1u], sh_rest[o + 2u]) * y[k + 1u];
        }
    }
    let colour = max(raw, vec3<f32>(0.0));
    projected[3u * i] = vec4<f32>(uv, p.z, radius);
    projected[3u * i + 1u] = vec4<f32>(conic, opacity);
    projected[3u * i + 2u] = vec4<f32>(colour, 0.0);
    tile_counts[i] = (tb.z - tb.x + 1u) * (tb.w - tb.y + 1u);
}
