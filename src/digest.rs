//! FNV-1a, 64 bits: the one hash of file contents and fingerprints. Its
//! algorithm is fixed (std's `DefaultHasher` is not, across Rust
//! releases), so the same bytes give the same digest on every build and
//! machine, and a toolchain update redoes no stage.

pub fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| (h ^ b as u64).wrapping_mul(0x0100_0000_01b3))
}

/// The digest as 16 hex digits.
pub fn hex(bytes: &[u8]) -> String {
    format!("{:016x}", fnv1a(bytes))
}

#[cfg(test)]
mod tests {
    #[test]
    fn known_values() {
        // The published FNV-1a 64 test vectors.
        assert_eq!(super::fnv1a(b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(super::fnv1a(b"a"), 0xaf63_dc4c_8601_ec8c);
        assert_eq!(super::hex(b"foobar"), "85944171f73967e8");
    }
}
