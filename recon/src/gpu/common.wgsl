// Shared declarations of the splatting kernels (prepended to each kernel's source).

struct Camera {
    // world_from_camera rotation, columns
    r0: vec4<f32>,
    r1: vec4<f32>,
    r2: vec4<f32>,
    centre: vec4<f32>,
    // fx, fy, cx, cy
    k: vec4<f32>,
    // width, height, tiles_x, tiles_y
    size: vec4<u32>,
    // gaussian count, sigma extent (bits), alpha_min (bits), SH degree
    params: vec4<u32>,
    background: vec4<f32>,
}

const TILE: u32 = 16u;
const ALPHA_MAX: f32 = 0.99;
const T_MIN: f32 = 1e-4;
const DILATION: f32 = 0.3;
const NEAR: f32 = 0.05;
const SH_C0: f32 = 0.2820948;
const TANGENT_MARGIN: f32 = 0.3;

// x/z and y/z clamped to the image's tangents plus the margin (cpu/project.rs,
// `clamped_tangents`); .zw is 1 where the tangent was inside, 0 where it was clamped.
fn clamped_tangents(k: vec4<f32>, size: vec4<u32>, p: vec3<f32>) -> vec4<f32> {
    let f = k.xy;
    let side = vec2<f32>(f32(size.x), f32(size.y));
    let margin = TANGENT_MARGIN * side / (2.0 * f);
    let lo = (vec2<f32>(-0.5) - k.zw) / f - margin;
    let hi = (side - vec2<f32>(0.5) - k.zw) / f + margin;
    let t = p.xy / p.z;
    let tc = clamp(t, lo, hi);
    return vec4<f32>(tc, select(vec2<f32>(0.0), vec2<f32>(1.0), tc == t));
}

// The tiles a splat's square (centre uv, half-side radius) touches: (x0, y0, x1, y1), inclusive.
fn tile_bounds(uv: vec2<f32>, radius: f32, size: vec4<u32>) -> vec4<u32> {
    let wf = f32(size.x);
    let hf = f32(size.y);
    let x0 = u32(max(uv.x - radius, 0.0) / f32(TILE));
    let y0 = u32(max(uv.y - radius, 0.0) / f32(TILE));
    let x1 = min(u32(min(uv.x + radius, wf - 1.0) / f32(TILE)), size.z - 1u);
    let y1 = min(u32(min(uv.y + radius, hf - 1.0) / f32(TILE)), size.w - 1u);
    return vec4<u32>(x0, y0, x1, y1);
}

// Spherical harmonics, the real basis of 3DGS (the same polynomials as `sh.rs`). Colour is
// 0.5 + Σ c_k Y_k(d), d the unit direction from the camera centre to the mean, world axes.
// Bands 1–3 live in their own buffer: 3 · sh_rest_count floats per Gaussian, coefficient k's
// RGB at 3k.
const SH_C1: f32 = 0.48860252;
const SH_C2: array<f32, 5> = array<f32, 5>(1.0925484, -1.0925484, 0.31539157, -1.0925484, 0.5462742);
const SH_C3: array<f32, 7> = array<f32, 7>(-0.5900436, 2.8906114, -0.4570458, 0.37317633, -0.4570458, 1.4453057, -0.5900436);

// Coefficients per channel beyond band 0 at a degree: 0, 3, 8, 15.
fn sh_rest_count(degree: u32) -> u32 {
    return (degree + 1u) * (degree + 1u) - 1u;
}

fn sh_basis(d: vec3<f32>) -> array<f32, 16> {
    let x = d.x; let y = d.y; let z = d.z;
    let xx = x * x; let yy = y * y; let zz = z * z;
    return array<f32, 16>(
        SH_C0,
        -SH_C1 * y, SH_C1 * z, -SH_C1 * x,
        SH_C2[0] * x * y, SH_C2[1] * y * z, SH_C2[2] * (2.0 * zz - xx - yy), SH_C2[3] * x * z,
        SH_C2[4] * (xx - yy),
        SH_C3[0] * y * (3.0 * xx - yy), SH_C3[1] * x * y * z, SH_C3[2] * y * (4.0 * zz - xx - yy),
        SH_C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy), SH_C3[4] * x * (4.0 * zz - xx - yy),
        SH_C3[5] * z * (xx - yy), SH_C3[6] * x * (xx - 3.0 * yy),
    );
}

// ∂Y_k/∂(x, y, z) with x, y, z independent.
fn sh_basis_gradient(d: vec3<f32>) -> array<vec3<f32>, 16> {
    let x = d.x; let y = d.y; let z = d.z;
    let xx = x * x; let yy = y * y; let zz = z * z;
    return array<vec3<f32>, 16>(
        vec3<f32>(0.0),
        vec3<f32>(0.0, -SH_C1, 0.0), vec3<f32>(0.0, 0.0, SH_C1), vec3<f32>(-SH_C1, 0.0, 0.0),
        SH_C2[0] * vec3<f32>(y, x, 0.0),
        SH_C2[1] * vec3<f32>(0.0, z, y),
        SH_C2[2] * vec3<f32>(-2.0 * x, -2.0 * y, 4.0 * z),
        SH_C2[3] * vec3<f32>(z, 0.0, x),
        SH_C2[4] * vec3<f32>(2.0 * x, -2.0 * y, 0.0),
        SH_C3[0] * vec3<f32>(6.0 * x * y, 3.0 * xx - 3.0 * yy, 0.0),
        SH_C3[1] * vec3<f32>(y * z, x * z, x * y),
        SH_C3[2] * vec3<f32>(-2.0 * x * y, 4.0 * zz - xx - 3.0 * yy, 8.0 * y * z),
        SH_C3[3] * vec3<f32>(-6.0 * x * z, -6.0 * y * z, 6.0 * zz - 3.0 * xx - 3.0 * yy),
        SH_C3[4] * vec3<f32>(4.0 * zz - 3.0 * xx - yy, -2.0 * x * y, 8.0 * x * z),
        SH_C3[5] * vec3<f32>(2.0 * x * z, -2.0 * y * z, xx - yy),
        SH_C3[6] * vec3<f32>(3.0 * xx - 3.0 * yy, -6.0 * x * y, 0.0),
    );
}
