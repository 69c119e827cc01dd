// Deterministic gradient scatters: each value is added as a signed 64-bit
// fixed-point number (FIXED_FRAC_BITS fraction bits), in two u32 atomics
// (low word, then high word with the low word's carry) or in one u64
// atomic. Integer adds commute, so the sum is the same bits whatever order
// the invocations run in, where float atomicAdd rounds in scheduler order
// and training drifts apart run to run. 40 fraction bits resolve 9.1e-13
// (below an f32 of magnitude 1e-5's rounding) and leave sums of magnitude
// below 2^23; one add saturates at 2^22.
//
// The adds are common/fixed_add.wgsl (two u32 atomics, any adapter) and
// common/fixed_add64.wgsl (one u64 atomic, the same bits);
// fixed_resolve.wgsl turns the sums back into f32.
// CPU twins: src/gpu/scatter.rs (`fixed_encode`, `fixed_decode`).

// 2^FIXED_FRAC_BITS, FIXED_FRAC_BITS = 40 (powers of two: every scaling is exact)
const FIXED_UNITS: f32 = 1099511627776.0;
const FIXED_TWO32: f32 = 4294967296.0;
// Largest magnitude one add may carry (2^62 in fixed units): clamped, so a
// huge gradient saturates instead of wrapping into the sign bit.
const FIXED_MAX: f32 = 4611686018427387904.0;

// v as (low, high) words of a two's-complement 64-bit integer, rounded to
// nearest (ties to even) in magnitude so that rounding is unbiased.
fn fixed_encode(v: f32) -> vec2<u32> {
    let a = min(abs(v) * FIXED_UNITS, FIXED_MAX);
    var m = vec2<u32>(0u, 0u);
    if a < FIXED_TWO32 {
        // Below 2^32 an f32 has at most 24 bits, so round(a) < 2^32.
        m.x = u32(round(a));
    } else {
        // Above it a is a whole number; both parts are exact.
        let h = floor(a * (1.0 / FIXED_TWO32));
        m = vec2<u32>(u32(a - h * FIXED_TWO32), u32(h));
    }
    if v < 0.0 {
        m = vec2<u32>(~m.x + 1u, ~m.y + select(0u, 1u, m.x == 0u));
    }
    return m;
}

fn fixed_decode(w: vec2<u32>) -> f32 {
    var m = w;
    let negative = (w.y >> 31u) != 0u;
    if negative {
        m = vec2<u32>(~w.x + 1u, ~w.y + select(0u, 1u, w.x == 0u));
    }
    let mag = f32(m.y) * (FIXED_TWO32 / FIXED_UNITS) + f32(m.x) * (1.0 / FIXED_UNITS);
    return select(mag, -mag, negative);
}
