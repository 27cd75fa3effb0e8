// The tile walk's inputs, the same bindings in the rasterizer and its backward pass: the
// camera, the projected splats, the depth-sorted splat ids and each tile's range of them.

@group(0) @binding(0) var<uniform> cam: Camera;
@group(0) @binding(1) var<storage, read> projected: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> values: array<u32>;
@group(0) @binding(3) var<storage, read> ranges: array<vec2<u32>>;
