//! The trajectory hash (SPEC §12): a 64-bit hash over the bits of every f64 in a fixed
//! order, printed as 16 lower-case hex digits.
//!
//! The hash: four lanes, lane j starting from h_j = mix(0xcbf29ce484222325 + j) (FNV's
//! offset basis). The k-th f64 v fed (k = 0, 1, …), with w its IEEE 754 bits as an
//! unsigned 64-bit integer (`f64::to_bits`, the same on every platform), goes to lane
//! j = k mod 4: h_j = mix(h_j XOR w). The value after K words is
//! mix(mix(mix(mix(mix(K) XOR h_0) XOR h_1) XOR h_2) XOR h_3). mix is the SplitMix64 output
//! finaliser (Steele, Lea & Flood 2014; also the lidar noise's mixer):
//! z ← (z XOR z >> 30) × 0xbf58476d1ce4e5b9, z ← (z XOR z >> 27) × 0x94d049bb133111eb,
//! z ← z XOR z >> 31 (products mod 2⁶⁴). mix is a bijection, so changing any one value
//! changes its lane and then the value (each step of the final chain is a bijection in the
//! lane it takes), and its full avalanche lets no two changes cancel by structure.
//!
//! Until issue 12 this was FNV-1a over the values' bytes (eight dependent multiplies per
//! f64), then one lane, whose chain of two dependent multiplies per f64 was still a third
//! of the referee's time; four independent lanes let the CPU overlap four chains. It is not
//! cryptographic; it only has to change when any bit of the trajectory does, and be the
//! same on every build of lasso.

/// An incremental trajectory hasher.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TrajectoryHash {
    /// The lanes, rotated so that `lanes[0]` is lane `count mod 4`.
    lanes: [u64; 4],
    /// Words fed so far.
    count: u64,
}

const OFFSET: u64 = 0xcbf2_9ce4_8422_2325;

/// The SplitMix64 output finaliser: a bijection of u64 with full avalanche.
fn mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

impl Default for TrajectoryHash {
    fn default() -> Self {
        TrajectoryHash { lanes: [0, 1, 2, 3].map(|j| mix(OFFSET + j)), count: 0 }
    }
}

impl TrajectoryHash {
    /// A fresh hasher.
    pub fn new() -> Self {
        Self::default()
    }

    /// Feeds one f64 as its 64-bit IEEE 754 pattern.
    #[inline]
    pub fn f64(&mut self, v: f64) {
        let [a, b, c, d] = self.lanes;
        // Lane `count mod 4` takes the word and moves to the back: the next word's lane is
        // then at the front (a rotation of registers, not an indexed store).
        self.lanes = [b, c, d, mix(a ^ v.to_bits())];
        self.count += 1;
    }

    /// Feeds f64s in order.
    #[inline]
    pub fn f64s(&mut self, vs: &[f64]) {
        for &v in vs {
            self.f64(v);
        }
    }

    /// The hash value.
    pub fn value(&self) -> u64 {
        // Undo the rotation: lane j sits at position (j − count) mod 4.
        let k = (self.count % 4) as usize;
        (0..4).fold(mix(self.count), |h, j| mix(h ^ self.lanes[(j + 4 - k) % 4]))
    }

    /// The hash as 16 hex digits.
    pub fn hex(&self) -> String {
        format!("{:016x}", self.value())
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

    /// The definition of the module docs, lane by lane with an index.
    fn reference(vs: &[f64]) -> u64 {
        let mut lanes = [0, 1, 2, 3].map(|j| mix(OFFSET + j));
        for (k, v) in vs.iter().enumerate() {
            lanes[k % 4] = mix(lanes[k % 4] ^ v.to_bits());
        }
        lanes.iter().fold(mix(vs.len() as u64), |h, l| mix(h ^ l))
    }

    #[test]
    fn the_rotated_lanes_give_the_documented_hash_for_every_length() {
        let vs: Vec<f64> = (0..23).map(|k| f64::from(k) * 0.37 - 2.0).collect();
        for n in 0..vs.len() {
            assert_eq!(hash(&vs[..n]), reference(&vs[..n]), "{n} values");
            // Fed one at a time or as one slice: the same.
            let mut h = TrajectoryHash::new();
            vs[..n].iter().for_each(|&v| h.f64(v));
            assert_eq!(h.value(), reference(&vs[..n]));
        }
        assert_eq!(TrajectoryHash::new().hex(), format!("{:016x}", reference(&[])));
    }

    #[test]
    fn appending_zeros_changes_the_hash() {
        // The word count enters the value: a trailing +0.0 (bits 0) is not invisible.
        assert_ne!(hash(&[1.0]), hash(&[1.0, 0.0]));
        assert_ne!(hash(&[]), hash(&[0.0]));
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
