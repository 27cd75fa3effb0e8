// sort: one bitonic compare-exchange pass (j, k) over a power-of-two key array, keys
// compared lexicographically (tile, then depth bits). Every pass for the largest sort is
// recorded once; `sort_args` gives the ones this frame needs their workgroups (indirect).

struct Pass {
    j: u32,
    k: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> pass_: Pass;
@group(0) @binding(1) var<storage, read_write> keys: array<vec2<u32>>;
@group(0) @binding(2) var<storage, read_write> values: array<u32>;
// [intersections, sort length, key capacity, raw count]
@group(0) @binding(3) var<storage, read> lengths: array<u32>;

fn less(a: vec2<u32>, b: vec2<u32>) -> bool {
    return a.x < b.x || (a.x == b.x && a.y < b.y);
}

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if (i >= lengths[1]) {
        return;
    }
    let l = i ^ pass_.j;
    if (l <= i) {
        return;
    }
    let a = keys[i];
    let b = keys[l];
    let ascending = (i & pass_.k) == 0u;
    let swap = select(less(a, b), less(b, a), ascending);
    if (swap) {
        keys[i] = b;
        keys[l] = a;
        let v = values[i];
        values[i] = values[l];
        values[l] = v;
    }
}
