//! The trajectory hash (SPEC §12): a 64-bit hash over the bits of every f64 in a fixed
//! order, printed as 16 lower-case hex digits.
//!
//! The hash: start from h = 0xcbf29ce484222325 (FNV's offset basis); for each f64 v, with
//! w its IEEE 754 bits as an unsigned 64-bit integer (`f64::to_bits`, the same on every
//! platform), h = mix(h XOR w), where mix is the SplitMix64 output finaliser (Steele, Lea &
//! Flood 2014; also the lidar noise's mixer):
//! z ← (z XOR z >> 30) × 0xbf58476d1ce4e5b9, z ← (z XOR z >> 27) × 0x94d049bb133111eb,
//! z ← z XOR z >> 31 (products mod 2⁶⁴). mix is a bijection, so changing any one value
//! always changes h, and its full avalanche lets no two changes cancel by structure.
//!
//! Until issue 12 this was FNV-1a over the values' bytes: eight dependent multiplies per
//! f64 made it a fifth of the referee's time. A word at a time costs a quarter of that. It
//! is not cryptographic; it only has to change when any bit of the trajectory does, and be
//! the same on every build of lasso.

/// An incremental trajectory hasher.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TrajectoryHash(u64);

const OFFSET: u64 = 0xcbf2_9ce4_8422_2325;

/// The SplitMix64 output finaliser: a bijection of u64 with full avalanche.
fn mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

impl Default for TrajectoryHash {
    fn default() -> Self {
        TrajectoryHash(OFFSET)
    }
}

impl TrajectoryHash {
    /// A fresh hasher.
    pub fn new() -> Self {
        Self::default()
    }

    /// Feeds one f64 as its 64-bit IEEE 754 pattern.
    pub fn f64(&mut self, v: f64) {
        self.0 = mix(self.0 ^ v.to_bits());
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

    fn hash(vs: &[f64]) -> u64 {
        let mut h = TrajectoryHash::new();
        h.f64s(vs);
        h.value()
    }

    #[test]
    fn the_hash_of_nothing_is_the_offset_and_one_value_is_one_mix() {
        assert_eq!(hash(&[]), OFFSET);
        assert_eq!(hash(&[1.5]), mix(OFFSET ^ 1.5f64.to_bits()));
        assert_eq!(TrajectoryHash::new().hex(), "cbf29ce484222325");
    }

    #[test]
    fn every_bit_of_every_value_changes_the_hash() {
        let base = [1.0, -2.5, 3.25e-7, 150.0];
        let h0 = hash(&base);
        for i in 0..base.len() {
            for bit in 0..64 {
                let mut v = base;
                v[i] = f64::from_bits(v[i].to_bits() ^ (1 << bit));
                assert_ne!(hash(&v), h0, "value {i}, bit {bit}");
            }
        }
    }

    #[test]
    fn two_sign_flips_or_a_swap_do_not_cancel() {
        let h0 = hash(&[1.0, 2.0, 3.0]);
        assert_ne!(hash(&[-1.0, -2.0, 3.0]), h0);
        assert_ne!(hash(&[2.0, 1.0, 3.0]), h0);
        assert_eq!(hash(&[1.0, 2.0, 3.0]), h0);
    }
}
