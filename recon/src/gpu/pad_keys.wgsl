// pad keys: the sort runs over a power-of-two length; keys past the intersections sort last.

@group(0) @binding(0) var<storage, read> lengths: array<u32>;
@group(0) @binding(1) var<storage, read_write> keys: array<vec2<u32>>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if (i >= lengths[0] && i < lengths[1]) {
        keys[i] = vec2<u32>(0xffffffffu, 0xffffffffu);
    }
}
