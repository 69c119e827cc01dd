// out[i] = a * i + b for i < n: the smallest kernel, used to test dispatch
// folding past 65535 workgroups and chunked bindings. Host and CPU
// reference: src/gpu/iota.rs.
#import dispatch

struct Params {
    n: u32,
    a: u32,
    b: u32,
    base: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read_write> out: array<u32>;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let i = workgroup_linear(wid, nwg) * 64u + li;
    if i >= params.n {
        return;
    }
    out[i] = params.a * (params.base + i) + params.b;
}
