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
    // gaussian count, sigma extent (bits), alpha_min (bits), _
    params: vec4<u32>,
    background: vec4<f32>,
}

const TILE: u32 = 16u;
const ALPHA_MAX: f32 = 0.99;
const T_MIN: f32 = 1e-4;
const DILATION: f32 = 0.3;
const NEAR: f32 = 0.05;
const SH_C0: f32 = 0.2820948;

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
