// An f32 add as a compare-and-swap loop on its bits, for adapters without
// float atomics. The including kernel declares
// `cas_sums: array<atomic<u32>>`. Not deterministic: the adds round in the
// order they win.
fn cas_add(i: u32, v: f32) {
    var old = atomicLoad(&cas_sums[i]);
    loop {
        let r = atomicCompareExchangeWeak(&cas_sums[i], old, bitcast<u32>(bitcast<f32>(old) + v));
        if r.exchanged {
            break;
        }
        old = r.old_value;
    }
}
