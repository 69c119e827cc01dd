// Second half of the blocked prefix sum: adds each block's scanned offset to
// its 1024 words. Host and CPU reference: src/gpu/scan.rs.
#import dispatch

struct Params {
    n: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read_write> data: array<u32>;
@group(0) @binding(2) var<storage, read> block_offsets: array<u32>;

@compute @workgroup_size(256, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let i = workgroup_linear(wid, nwg) * 256u + li;
    if i >= params.n {
        return;
    }
    data[i] += block_offsets[i / 1024u];
}
