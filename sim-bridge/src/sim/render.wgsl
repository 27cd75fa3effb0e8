// Textured triangle rasterizer of the embedded simulator. Untextured surfaces get seeded
// procedural detail (value-noise fbm over world position, optionally tiles or courses)
// multiplied by their base colour, so SIFT and a splatting mapper have something to hold on to.

struct Camera {
    clip_from_world: mat4x4<f32>,
    camera_from_world: mat4x4<f32>,
    // xyz: direction towards the light (world), w: scene seed
    light: vec4<f32>,
};

struct Material {
    colour: vec4<f32>,
    texture: i32,
    detail: u32,
    seed: u32,
    pad: u32,
};

@group(0) @binding(0) var<uniform> cam: Camera;
@group(0) @binding(1) var<storage, read> materials: array<Material>;
@group(0) @binding(2) var tex: texture_2d_array<f32>;
@group(0) @binding(3) var samp: sampler;

struct VsOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) world: vec3<f32>,
    @location(1) uv: vec2<f32>,
    @location(2) @interpolate(flat) material: u32,
    @location(3) depth: f32,
};

@vertex
fn vs_main(@location(0) pos: vec3<f32>, @location(1) uv: vec2<f32>, @location(2) material: u32) -> VsOut {
    var out: VsOut;
    let p = vec4<f32>(pos, 1.0);
    out.clip = cam.clip_from_world * p;
    out.world = pos;
    out.uv = uv;
    out.material = material;
    out.depth = (cam.camera_from_world * p).z;
    return out;
}

fn hash(x: u32) -> u32 {
    var h = x * 747796405u + 2891336453u;
    h = ((h >> ((h >> 28u) + 4u)) ^ h) * 277803737u;
    return (h >> 22u) ^ h;
}

fn lattice(c: vec3<i32>, seed: u32) -> f32 {
    let h = hash(bitcast<u32>(c.x) ^ hash(bitcast<u32>(c.y) ^ hash(bitcast<u32>(c.z) ^ seed)));
    return f32(h & 0xffffu) / 65535.0;
}

fn value_noise(p: vec3<f32>, seed: u32) -> f32 {
    let i = vec3<i32>(floor(p));
    let f = fract(p);
    let u = f * f * (3.0 - 2.0 * f);
    let a = mix(lattice(i, seed), lattice(i + vec3<i32>(1, 0, 0), seed), u.x);
    let b = mix(lattice(i + vec3<i32>(0, 1, 0), seed), lattice(i + vec3<i32>(1, 1, 0), seed), u.x);
    let c = mix(lattice(i + vec3<i32>(0, 0, 1), seed), lattice(i + vec3<i32>(1, 0, 1), seed), u.x);
    let d = mix(lattice(i + vec3<i32>(0, 1, 1), seed), lattice(i + vec3<i32>(1, 1, 1), seed), u.x);
    return mix(mix(a, b, u.y), mix(c, d, u.y), u.z);
}

// five octaves, 1.5 to 24 cycles per metre, amplitude 0.85 per octave, normalised to [0, 1].
// An octave finer than the pixel fades to its mean, from half a cycle per pixel footprint `fw`
// (metres; Nyquist) to fully at one cycle: nearer what a camera integrating light over the
// pixel sees, where a point sample aliases (and no two views of the surface agree). Fading
// from a quarter cycle filters more but leaves 64² frames too little for SIFT to hold on to.
fn fbm(p: vec3<f32>, seed: u32, fw: f32) -> f32 {
    var sum = 0.0;
    var amp = 0.5;
    var freq = 1.5;
    var norm = 0.0;
    for (var k = 0u; k < 5u; k = k + 1u) {
        let fade = clamp(2.0 - 2.0 * freq * fw, 0.0, 1.0);
        sum = sum + amp * mix(0.5, value_noise(p * freq, seed + k * 1013u), fade);
        norm = norm + amp;
        amp = amp * 0.85;
        freq = freq * 2.0;
    }
    return sum / norm;
}

// ∫₀^y of a pulse train of width b at every integer (the pulses start at integers).
fn pulses_integral(y: f32, b: f32) -> f32 {
    return floor(y) * b + min(fract(y), b);
}

// Lines of half-width `width` round every integer of x, box-filtered over the pixel's
// footprint `fw` (in units of x): the share of the pixel the line covers.
fn line(x: f32, width: f32, fw: f32) -> f32 {
    if (fw < 1e-4) {
        let f = fract(x);
        return select(0.0, 1.0, f < width || f > 1.0 - width);
    }
    let y = x + width;
    let b = 2.0 * width;
    return clamp((pulses_integral(y + 0.5 * fw, b) - pulses_integral(y - 0.5 * fw, b)) / fw, 0.0, 1.0);
}

struct FsOut {
    @location(0) colour: vec4<f32>,
    @location(1) depth: f32,
};

@fragment
fn fs_main(in: VsOut) -> FsOut {
    let m = materials[in.material];
    // sampled in uniform control flow; used only when the material has a texture
    let texel = textureSample(tex, samp, in.uv, max(m.texture, 0));
    let dx = dpdx(in.world);
    let dy = dpdy(in.world);
    let n = normalize(cross(dx, dy));
    // the pixel's footprint on the surface (metres), and per detail coordinate
    let fw = max(length(dx), length(dy));
    let fw_x = fwidth(in.world.x);
    let fw_y = fwidth(in.world.y);
    let fw_z = fwidth(in.world.z);
    let fw_xz = fwidth(in.world.x + in.world.z);
    let shade = 0.7 + 0.3 * abs(dot(n, normalize(cam.light.xyz)));
    let seed = m.seed ^ bitcast<u32>(i32(cam.light.w));
    // blobs with soft edges from the seeded fbm
    let d = smoothstep(0.35, 0.65, fbm(in.world, seed, fw));
    var albedo: vec3<f32>;
    if (m.texture >= 0) {
        // textures of scanned objects are low-resolution: add milder detail on top (0.6..1.4)
        albedo = clamp(m.colour.rgb * texel.rgb * (0.6 + 0.8 * d), vec3<f32>(0.0), vec3<f32>(1.0));
    } else {
        // untextured: 0.25..1.75 times the base colour
        var k = 0.25 + 1.5 * d;
        if (m.detail == 1u) {
            k = k * (1.0 - 0.6 * max(line(in.world.x * 2.0, 0.02, 2.0 * fw_x), line(in.world.z * 2.0, 0.02, 2.0 * fw_z)));
        } else if (m.detail == 2u) {
            let row = floor(in.world.y * 4.0);
            let off = select(0.0, 0.5, (i32(row) & 1) == 1);
            let horiz = in.world.x + in.world.z;
            k = k * (1.0 - 0.5 * max(line(in.world.y * 4.0, 0.03, 4.0 * fw_y), line(horiz * 2.0 + off, 0.02, 2.0 * fw_xz)));
        }
        albedo = clamp(max(m.colour.rgb, vec3<f32>(0.08)) * k, vec3<f32>(0.0), vec3<f32>(1.0));
    }
    var out: FsOut;
    out.colour = vec4<f32>(albedo * shade, 1.0);
    out.depth = in.depth;
    return out;
}
