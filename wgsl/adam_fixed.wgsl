// Adam from the sums of a fixed-point scatter (common/fixed_point.wgsl),
// decoded here rather than by a separate fixed_resolve pass over the whole
// buffer: on lavapipe that pass cost as much as the hash table's scatter
// saves by skipping it. The update: common/adam.wgsl. Host and CPU
// reference: src/nn/adam.rs.
#import dispatch
#import fixed_point
#import adam

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read_write> values: array<vec4<f32>>;
// low and high words per value, as many values as `values` holds (padding
// included): two values per vec4
@group(0) @binding(2) var<storage, read> sums: array<vec4<u32>>;
@group(0) @binding(3) var<storage, read_write> m: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read_write> v: array<vec4<f32>>;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let i = workgroup_linear(wid, nwg) * 64u + li;
    if 4u * i >= params.n {
        return;
    }
    let a = sums[2u * i];
    let b = sums[2u * i + 1u];
    let g = vec4<f32>(fixed_decode(a.xy), fixed_decode(a.zw), fixed_decode(b.xy), fixed_decode(b.zw));
    adam_apply(i, g);
}
