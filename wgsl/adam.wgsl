// Adam from f32 gradients (the update: common/adam.wgsl). Host and CPU
// reference: src/nn/adam.rs.
#import dispatch
#import adam

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read_write> values: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> grads: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read_write> m: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read_write> v: array<vec4<f32>>;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let i = workgroup_linear(wid, nwg) * 64u + li;
    if 4u * i >= params.n {
        return;
    }
    adam_apply(i, grads[i]);
}
