//! The trajectory hash (SPEC §12): FNV-1a, 64-bit, over the little-endian bytes of every
//! f64 in a fixed order, printed as 16 lower-case hex digits.
//!
//! FNV-1a 64: start from the offset basis 0xcbf29ce484222325; for every byte b,
//! h = (h XOR b) × 0x100000001b3 (mod 2⁶⁴). It is not cryptographic; it only has to change
//! when any bit of the trajectory does, and be the same on every build of lasso.

/// An incremental FNV-1a 64-bit hasher.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TrajectoryHash(u64);

const FNV_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
const FNV_PRIME: u64 = 0x0000_0100_0000_01b3;

impl Default for TrajectoryHash {
    fn default() -> Self {
        TrajectoryHash(FNV_OFFSET)
    }
}

impl TrajectoryHash {
    /// A fresh hasher.
    pub fn new() -> Self {
        Self::default()
    }

    /// Feeds raw bytes.
    pub fn bytes(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 ^= u64::from(b);
            self.0 = self.0.wrapping_mul(FNV_PRIME);
        }
    }

    /// Feeds one f64 as its 8 little-endian bytes.
    pub fn f64(&mut self, v: f64) {
        self.bytes(&v.to_le_bytes());
    }

    /// Feeds f64s in order.
    pub fn f64s(&mut self, vs: &[f64]) {
        for &v in vs {
            self.f64(v);
        }
    }

    /// The hash value.
    pub fn value(&self) -> u64 {
        self.0
    }

    /// The hash as 16 hex digits.
    pub fn hex(&self) -> String {
        format!("{:016x}", self.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fnv1a_matches_the_published_test_vectors() {
        let mut h = TrajectoryHash::new();
        assert_eq!(h.value(), 0xcbf29ce484222325);
        h.bytes(b"a");
        assert_eq!(h.value(), 0xaf63dc4c8601ec8c);
        let mut h = TrajectoryHash::new();
        h.bytes(b"foobar");
        assert_eq!(h.value(), 0x85944171f73967e8);
    }

    #[test]
    fn one_bit_of_one_f64_changes_the_hash() {
        let mut a = TrajectoryHash::new();
        let mut b = TrajectoryHash::new();
        a.f64s(&[1.0, 2.0]);
        b.f64s(&[1.0, f64::from_bits(2f64.to_bits() + 1)]);
        assert_ne!(a.hex(), b.hex());
        assert_eq!(a.hex().len(), 16);
    }
}
