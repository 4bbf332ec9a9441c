//! The seed of each run: a campaign derives the seed of run i from its own seed and i
//! (SplitMix64 of the pair), so a campaign is reproducible and its runs independent.

/// The seed of run `index` of a campaign seeded with `campaign_seed`: 63 bits, so that it
/// can be written to a scenario file (TOML integers are signed 64-bit).
pub fn run_seed(campaign_seed: u64, index: u64) -> u64 {
    mix(campaign_seed, index) >> 1
}

/// SplitMix64 of the pair.
fn mix(campaign_seed: u64, index: u64) -> u64 {
    let mut z = campaign_seed ^ index.wrapping_mul(0x9e37_79b9_7f4a_7c15).wrapping_add(0x632b_e59b_d9b4_e019);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn run_seeds_differ_and_repeat() {
        assert_ne!(run_seed(1, 0), run_seed(1, 1));
        assert_ne!(run_seed(1, 0), run_seed(2, 0));
        assert_eq!(run_seed(7, 3), run_seed(7, 3));
    }
}
