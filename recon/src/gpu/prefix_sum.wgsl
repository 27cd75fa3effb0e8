// prefix sum: exclusive scan of the tile counts in one workgroup of 256 threads (each scans a
// contiguous chunk serially, then the 256 chunk totals are scanned in shared memory); the
// total goes to `total[0]`. Control flow around the barriers is uniform.

@group(0) @binding(0) var<uniform> cam: Camera;
@group(0) @binding(1) var<storage, read> counts: array<u32>;
@group(0) @binding(2) var<storage, read_write> offsets: array<u32>;
@group(0) @binding(3) var<storage, read_write> total: array<u32>;

var<workgroup> sums: array<u32, 256>;

@compute @workgroup_size(256)
fn main(@builtin(local_invocation_index) t: u32) {
    let n = cam.params.x;
    let chunk = (n + 255u) / 256u;
    let start = min(t * chunk, n);
    let end = min(start + chunk, n);
    var s = 0u;
    for (var i = start; i < end; i = i + 1u) {
        s = s + counts[i];
    }
    sums[t] = s;
    workgroupBarrier();
    // Hillis–Steele inclusive scan over the chunk totals
    for (var d = 1u; d < 256u; d = d * 2u) {
        var v = sums[t];
        if (t >= d) {
            v = v + sums[t - d];
        }
        workgroupBarrier();
        sums[t] = v;
        workgroupBarrier();
    }
    var running = 0u;
    if (t > 0u) {
        running = sums[t - 1u];
    }
    for (var i = start; i < end; i = i + 1u) {
        offsets[i] = running;
        running = running + counts[i];
    }
    if (t == 255u) {
        total[0] = sums[255];
    }
}
