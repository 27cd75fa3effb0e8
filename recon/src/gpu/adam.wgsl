// adam: one Adam step on the parameters where they live (the packed 16-float layout of
// `params`: mean.xyz, opacity logit | log-scale.xyz, pad | quaternion | SH DC.rgb, pad), with a
// learning rate per lane (0 for the pads). Moments `m`, `v` have the same layout; entries of
// Gaussians added since the last step are zeroed by the host first.

struct Hyper {
    lr: array<vec4<f32>, 4>,
    // beta1, beta2, 1 - beta1^t, 1 - beta2^t
    betas: vec4<f32>,
    // epsilon, unused × 3
    eps: vec4<f32>,
    // floats to update (16 per Gaussian), unused × 3
    count: vec4<u32>,
}

@group(0) @binding(0) var<uniform> h: Hyper;
@group(0) @binding(1) var<storage, read_write> params: array<f32>;
@group(0) @binding(2) var<storage, read> grads: array<f32>;
@group(0) @binding(3) var<storage, read_write> m: array<f32>;
@group(0) @binding(4) var<storage, read_write> v: array<f32>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let e = gid.x;
    if (e >= h.count.x) {
        return;
    }
    let lane = e % 16u;
    let lr = h.lr[lane / 4u][lane % 4u];
    if (lr == 0.0) {
        return;
    }
    let g = grads[e];
    let mi = h.betas.x * m[e] + (1.0 - h.betas.x) * g;
    let vi = h.betas.y * v[e] + (1.0 - h.betas.y) * g * g;
    m[e] = mi;
    v[e] = vi;
    params[e] = params[e] - lr * (mi / h.betas.z) / (sqrt(vi / h.betas.w) + h.eps.x);
}
