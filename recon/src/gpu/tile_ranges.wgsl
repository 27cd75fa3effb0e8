// tile ranges: the start and end of each tile's run in the sorted keys.

@group(0) @binding(0) var<storage, read> keys: array<vec2<u32>>;
@group(0) @binding(1) var<storage, read> total: array<u32>;
@group(0) @binding(2) var<storage, read_write> ranges: array<vec2<u32>>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    let n = total[0];
    if (i >= n) {
        return;
    }
    let tile = keys[i].x;
    if (i == 0u || keys[i - 1u].x != tile) {
        ranges[tile].x = i;
    }
    if (i == n - 1u || keys[i + 1u].x != tile) {
        ranges[tile].y = i + 1u;
    }
}
