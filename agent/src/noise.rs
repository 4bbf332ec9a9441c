//! Keyed, portable Gaussian noise for the lidar (SPEC §7, §12).
//!
//! Every range-noise draw is a pure function of its key (scenario seed, agent id, tick, beam
//! index), never a position in a stream, so a windowed scan and a brute-force scan of all
//! beams draw the same noise for the same beam, and a restarted agent draws what it would
//! have drawn.
//!
//! # How a key becomes a number
//!
//! 1. **Mixing.** The key is folded into a 64-bit word with the SplitMix64 finaliser
//!    (Steele, Lea & Flood 2014), one round per key word: `h = mix(seed + γ)`,
//!    `h = mix(h ^ (agent << 32 | beam) + γ)`, `h = mix(h ^ tick + γ)`. `mix` is a
//!    bijection of u64 and so is each round in its key word, so changing any one field
//!    always changes `h`. Integer arithmetic only: identical everywhere.
//! 2. **Gaussian.** z comes from `h` by the ziggurat method (Marsaglia & Tsang 2000, J.
//!    Stat. Softw. 5(8)), 256 layers of equal area under f(x) = exp(−x²/2), with tables
//!    committed as f64 bits (`scripts/ziggurat_tables.py`, mpmath at 60 digits; the tests
//!    check every layer's area and height). The low 8 bits of `h` pick the layer i, its
//!    top 52 bits a signed uniform u ∈ (−1, 1), u = (k + ½)·2⁻⁵¹ − 1 for k = h >> 12
//!    (exact, never ±1; disjoint bits, so layer and abscissa are independent, the defect
//!    Doornik 2005 found in the original, which took both from one word). x = u·xᵢ is
//!    returned when |x| < xᵢ₊₁, the part of the layer under the curve: 98.5 % of the keys,
//!    a table load, a product and a comparison. Otherwise the draw continues on further
//!    words of the key's own stream, `mix(h + k γ)` for k = 1, 2, … (still a pure function
//!    of the key): the wedge of layer i ≥ 1 accepts x when a uniform height in
//!    [f(xᵢ), f(xᵢ₊₁)] lies below exp(−x²/2), else draws a new (i, x) from the next word;
//!    the base layer's part beyond r = x₁ takes the tail by Marsaglia's (1964) method,
//!    a = −ln(u₁)/r, b = −ln(u₂) until 2b > a², z = ±(r + a). The method is exact: the
//!    accepted (x, y) are uniform under the curve, so z has the N(0, 1) law up to the
//!    52-bit resolution of the uniforms and the last bits of the tables and of `exp`/`ln`
//!    (an acceptance test errs only for heights within a few ulp of the curve).
//! 3. **Portability.** `exp` and `ln` here are our own (`portable_exp`, `portable_ln`),
//!    built from `+ − × ÷` only, like everything else in the draw; all are correctly
//!    rounded by IEEE 754, hence bit-identical on every conforming platform.
//!
//! Before issue 12's third throughput round, z was Φ⁻¹(u) by Wichura's AS 241 of one
//! uniform per key (two rational functions of degree 7 and a division per draw, a
//! logarithm in 15 % of them); the ziggurat draws the same law at about a third of the
//! cost. AS 241 remains here as the tests' reference quantile function.
//!
//! Why not `rand_distr::StandardNormal` (also a ziggurat): it draws from a stream, not a
//! key; its wedge and tail call `exp`/`ln` from the pure-Rust `libm` crate by default, but
//! from the platform's libm as soon as any crate in the graph enables
//! `rand_distr/std_math`; and rand only promises value stability within a patch series.
//! Box–Muller needs `ln`, `sin` and `cos` from the platform's libm, whose last bits differ
//! between glibc, musl, macOS and MSVC. The draw here needs nothing outside this file.

/// A standard-normal N(0, 1) value that depends only on its key (SPEC §7): the scenario
/// `seed`, the `agent_id`, the simulation `tick` and the lidar `beam` index.
///
/// Bit-identical on every platform and build (see the module docs for the construction).
/// Its magnitude never exceeds 12.3 (the tail's largest accepted value from uniforms
/// ≥ 2⁻⁵³).
pub fn keyed_standard_normal(seed: u64, agent_id: u32, tick: u64, beam: u32) -> f64 {
    KeyedNormal::new(seed).sample(agent_id, tick, beam)
}

/// [`keyed_standard_normal`] for one seed, its first mixing round done once (a scan draws
/// hundreds of values with the same seed). The same bits as [`keyed_standard_normal`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct KeyedNormal {
    /// The state after the seed's round, `mix(seed + γ)`.
    seeded: u64,
}

impl KeyedNormal {
    /// The generator of `seed`.
    pub fn new(seed: u64) -> KeyedNormal {
        KeyedNormal { seeded: mix64(seed.wrapping_add(GAMMA)) }
    }

    /// The value of key (seed, `agent_id`, `tick`, `beam`).
    #[inline]
    pub fn sample(&self, agent_id: u32, tick: u64, beam: u32) -> f64 {
        ziggurat(self.finish_key(agent_id, tick, beam))
    }

    /// The values of keys (seed, `agent_id`, `tick`, `first_beam + j`) into `out[j]`: the
    /// bits of [`KeyedNormal::sample`], key by key (the ziggurat's rare slow path is a
    /// call out of line, so the loop is the keys' hashes and the fast test).
    pub fn fill(&self, agent_id: u32, tick: u64, first_beam: u32, out: &mut [f64]) {
        for (j, o) in (first_beam..).zip(out.iter_mut()) {
            *o = ziggurat(self.finish_key(agent_id, tick, j));
        }
    }

    /// The key's uniform u ∈ (0, 1) (the top 52 bits of the key's word, never 0 or 1): the
    /// clutter's draws (issue 14), keyed as the range noise is.
    pub fn uniform(&self, agent_id: u32, tick: u64, key: u32) -> f64 {
        open_uniform(self.finish_key(agent_id, tick, key))
    }

    #[inline]
    fn finish_key(&self, agent_id: u32, tick: u64, beam: u32) -> u64 {
        let agent_beam = (u64::from(agent_id) << 32) | u64::from(beam);
        let h = mix64((self.seeded ^ agent_beam).wrapping_add(GAMMA));
        mix64((h ^ tick).wrapping_add(GAMMA))
    }
}

/// The Weyl increment of SplitMix64 (2⁶⁴/φ, odd).
const GAMMA: u64 = 0x9e37_79b9_7f4a_7c15;

/// The SplitMix64 output finaliser: a bijection of u64 with full avalanche.
#[inline]
fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// The key's word `h` (step 1 of the module docs), for the tests.
#[cfg(test)]
fn keyed_word(seed: u64, agent_id: u32, tick: u64, beam: u32) -> u64 {
    let agent_beam = (u64::from(agent_id) << 32) | u64::from(beam);
    let mut h = mix64(seed.wrapping_add(GAMMA));
    h = mix64((h ^ agent_beam).wrapping_add(GAMMA));
    mix64((h ^ tick).wrapping_add(GAMMA))
}

/// (k + ½)·2⁻⁵² for the top 52 bits k of `h`: u ∈ [2⁻⁵³, 1 − 2⁻⁵³], an odd multiple of
/// 2⁻⁵³. k < 2⁵², so k + ½ and the product are exact in f64. (With 53 bits, k + ½ would
/// round, and k = 2⁵³ − 1 would give u = 1.)
#[inline]
fn open_uniform(h: u64) -> f64 {
    ((h >> 12) as f64 + 0.5) * (1.0 / (1u64 << 52) as f64)
}

/// (k + ½)·2⁻⁵¹ − 1 for the top 52 bits k of `h`: u ∈ (−1, 1), symmetric (k and
/// 2⁵² − 1 − k give ∓u), a multiple of 2⁻⁵² below 1 in magnitude and so exact.
#[inline]
fn signed_uniform(h: u64) -> f64 {
    ((h >> 12) as f64 + 0.5) * (1.0 / (1u64 << 51) as f64) - 1.0
}

/// The ziggurat's tables (module docs, step 2), as printed by `scripts/ziggurat_tables.py`:
/// `X[i]` the right edge of layer i (`X[0]` = v / f(r), `X[1]` = r, …, `X[256]` = 0), `F[i]`
/// = f(`X[i]`) for i ≥ 1 and `F[0]` = f(r) (layer i ≥ 1 spans heights [`F[i]`, `F[i + 1]`],
/// the base layer [0, f(r)]).
#[rustfmt::skip]
mod zig {
    // r = 3.6541528853610087716, v = 0.0049286732339746553474
    pub(super) const R: f64 = f64::from_bits(0x400d3bb48209ad33);
    /// The layers' common area (the tests check the tables against it).
    #[cfg(test)]
    pub(super) const V: f64 = f64::from_bits(0x3f743016a5a43732);
    pub(super) const X: [u64; 257] = [
        0x400f493b7815d982, 0x400d3bb48209ad33, 0x400b981f3878fdb0, 0x400a8fdc78947759,
        0x4009cbee014057aa, 0x40092ee0946f4496, 0x4008ab0fbfaa7c14, 0x400839030529f233,
        0x4007d42df4d6ce8b, 0x4007799556090672, 0x40072728f05f7a33, 0x4006db6b8d09e231,
        0x40069540be9fe5c2, 0x400653ce7b006aea, 0x40061669cf861e4b, 0x4005dc8a243ad0fe,
        0x4005a5c08b718dd9, 0x400571b1a94ae41c, 0x40054011523a7e43, 0x4005109f53e9ac42,
        0x4004e3250dcd8903, 0x4004b7739d6b5a28, 0x40048d62759c43bd, 0x400464ce44a73a16,
        0x40043d9815545e94, 0x400417a49cb9e5db, 0x4003f2dbaa60f475, 0x4003cf27b31704a6,
        0x4003ac7570ae88fa, 0x40038ab39256410a, 0x400369d27a33a840, 0x400349c405ae12a3,
        0x40032a7b5e68a4a3, 0x40030becd256aeee, 0x4002ee0db1a978f5, 0x4002d0d43196db97,
        0x4002b437532a0a53, 0x4002982ecd770e78, 0x40027cb2faa8592e, 0x400261bcc77658e0,
        0x40024745a4ac9c24, 0x40022d477a6fd3ef, 0x400213bc9d04cc82, 0x4001fa9fc2e2d901,
        0x4001e1ebfbe4ae39, 0x4001c99ca971a695, 0x4001b1ad777f2f8f, 0x40019a1a564eebad,
        0x400182df74d21262, 0x40016bf93b9deef5, 0x4001556448602e3d, 0x40013f1d69c4096f,
        0x400129219bbb5d37, 0x4001136e04207043, 0x4000fdffefa69fb8, 0x4000e8d4cf116594,
        0x4000d3ea34aa3d32, 0x4000bf3dd1eed449, 0x4000aacd7571c0c5, 0x4000969708e8a255,
        0x400082988f632e18, 0x40006ed023a72669, 0x40005b3bf6adb37e, 0x400047da4e3ef5c7,
        0x400034a983a902ab, 0x400021a8028fc947, 0x40000ed447d3a075, 0x3ffff859c118f60b,
        0x3fffd360d22fe785, 0x3fffaebb187122bf, 0x3fff8a6604899782, 0x3fff665f20c90168,
        0x3fff42a40fb74d6d, 0x3fff1f328ac25321, 0x3ffefc086101eca9, 0x3ffed9237610a73a,
        0x3ffeb681c0f76f08, 0x3ffe94214b2abf09, 0x3ffe72002f97fe23, 0x3ffe501c99c1d186,
        0x3ffe2e74c4ea46f3, 0x3ffe0d06fb49d219, 0x3ffdebd195522e34, 0x3ffdcad2f8fc490c,
        0x3ffdaa0999206e6e, 0x3ffd8973f4d7fba4, 0x3ffd691096e7f123, 0x3ffd48de1533c647,
        0x3ffd28db1037ef20, 0x3ffd0906328b8f6e, 0x3ffce95e3068e037, 0x3ffcc9e1c73bd690,
        0x3ffcaa8fbd36a2ab, 0x3ffc8b66e0eba617, 0x3ffc6c6608ec8705, 0x3ffc4d8c136e0d1d,
        0x3ffc2ed7e5f07a2d, 0x3ffc10486cec16a0, 0x3ffbf1dc9b81ae82, 0x3ffbd3936b2ec0a2,
        0x3ffbb56bdb85256e, 0x3ffb9764f1e5f73d, 0x3ffb797db93f8928, 0x3ffb5bb541ce3d04,
        0x3ffb3e0aa0e00c01, 0x3ffb207cf09a985c, 0x3ffb030b4fc3a11b, 0x3ffae5b4e18bb338,
        0x3ffac878cd5af5cf, 0x3ffaab563e9ff10a, 0x3ffa8e4c64a0313f, 0x3ffa715a724aa9a7,
        0x3ffa547f9e0bbb8b, 0x3ffa37bb21a2c85e, 0x3ffa1b0c39f93696, 0x3ff9fe7226fad24d,
        0x3ff9e1ec2b6f7414, 0x3ff9c5798cd5d92e, 0x3ff9a919933f99c1, 0x3ff98ccb892e2a33,
        0x3ff9708ebb70d5ef, 0x3ff954627903a28b, 0x3ff9384612ef0afe, 0x3ff91c38dc288349,
        0x3ff9003a2973b591, 0x3ff8e44951446a28, 0x3ff8c865aba10c9d, 0x3ff8ac8e9205c044,
        0x3ff890c35f47f72e, 0x3ff875036f7a7ec7, 0x3ff8594e1fd1f5be, 0x3ff83da2ce899f16,
        0x3ff82200dac88677, 0x3ff80667a486ea1f, 0x3ff7ead68c73dee7, 0x3ff7cf4cf3db22fc,
        0x3ff7b3ca3c8b140a, 0x3ff7984dc8babd94, 0x3ff77cd6faeff44a, 0x3ff7616535e57320,
        0x3ff745f7dc70eedd, 0x3ff72a8e516914c7, 0x3ff70f27f78b68ec, 0x3ff6f3c43161f856,
        0x3ff6d8626128d354, 0x3ff6bd01e8b343bd, 0x3ff6a1a22950b2b3, 0x3ff6864283b13139,
        0x3ff66ae257c99674, 0x3ff64f8104b7260d, 0x3ff6341de8a2b0a4, 0x3ff618b860a31fc5,
        0x3ff5fd4fc89f5e39, 0x3ff5e1e37b2f8cd4, 0x3ff5c672d17d733f, 0x3ff5aafd23241b5a,
        0x3ff58f81c60e8515, 0x3ff574000e555f79, 0x3ff558774e1bb2c9, 0x3ff53ce6d56a6650,
        0x3ff5214df20a8b5c, 0x3ff505abef5e5563, 0x3ff4ea001638a606, 0x3ff4ce49acb311dd,
        0x3ff4b287f602415e, 0x3ff496ba32488f30, 0x3ff47adf9e66c338, 0x3ff45ef773cac75e,
        0x3ff44300e83c30a6, 0x3ff426fb2da6745f, 0x3ff40ae571e09e76, 0x3ff3eebede725a85,
        0x3ff3d28698561de3, 0x3ff3b63bbfb83d06, 0x3ff399dd6fb2b267, 0x3ff37d6abe05586c,
        0x3ff360e2baca52d7, 0x3ff3444470265ea4, 0x3ff3278ee1f4b933, 0x3ff30ac10d6e48da,
        0x3ff2edd9e8cba990, 0x3ff2d0d862e1b855, 0x3ff2b3bb62b82edb, 0x3ff29681c719d71d,
        0x3ff2792a661dd381, 0x3ff25bb40ca96bfe, 0x3ff23e1d7de9c322, 0x3ff2206572c4c6ec,
        0x3ff2028a9940a0a3, 0x3ff1e48b93e0d431, 0x3ff1c666f8f82acf, 0x3ff1a81b51ee6d8b,
        0x3ff189a71a78da37, 0x3ff16b08bfc42020, 0x3ff14c3e9f8e9143, 0x3ff12d4707310fc1,
        0x3ff10e20329515f1, 0x3ff0eec84b16086f, 0x3ff0cf3d664bcc83, 0x3ff0af7d84bc6116,
        0x3ff08f869071f40f, 0x3ff06f565b72a014, 0x3ff04eea9e16a5ff, 0x3ff02e40f5398f9d,
        0x3ff00d56e04234ee, 0x3fefd8537dfa2eb1, 0x3fef956d9e87d7b2, 0x3fef51f654d8f68c,
        0x3fef0de784f0622a, 0x3feec93abdf982d2, 0x3fee83e9337a6f04, 0x3fee3debb5d2ee02,
        0x3fedf73aa9f17656, 0x3fedafce0023b8c8, 0x3fed679d29e41f14, 0x3fed1e9f0e80b74b,
        0x3fecd4c9fe72268f, 0x3fec8a13a5323b66, 0x3fec3e70f9594ef8, 0x3febf1d62abf8239,
        0x3feba4368e529f40, 0x3feb558487427a2f, 0x3feb05b16d136ca2, 0x3feab4ad6e101636,
        0x3fea62676d77cd5f, 0x3fea0eccdca4a731, 0x3fe9b9c98e38c54d, 0x3fe96347822c1ef0,
        0x3fe90b2ea94ecf9e, 0x3fe8b1649e7b769f, 0x3fe855cc53430a7d, 0x3fe7f845ad46f549,
        0x3fe798ad10b32a7e, 0x3fe736dad346f8ad, 0x3fe6d2a292000576, 0x3fe66bd261a37c44,
        0x3fe60231cfd97ef1, 0x3fe59580a707ce9c, 0x3fe52575621ad379, 0x3fe4b1bb363dfead,
        0x3fe439ef8dff9b5a, 0x3fe3bd9ec1a2b134, 0x3fe33c3fc05791fa, 0x3fe2b52e3863d885,
        0x3fe227a28f7a1afa, 0x3fe192a69741367d, 0x3fe0f5053b025d4a, 0x3fe04d32278ebbb4,
        0x3fdf32482d4cd5d0, 0x3fddac2f5a747281, 0x3fdc004d2f386207, 0x3fda230c2e4cd0cb,
        0x3fd801fce82fa71a, 0x3fd57cb938443b71, 0x3fd250af3c2c5bc6, 0x3fcb8d0be3fdf702,
        0x0000000000000000,
    ];
    pub(super) const F: [u64; 257] = [
        0x3f54a605b6b9f70d, 0x3f54a605b6b9f70d, 0x3f655f9f43c1b070, 0x3f708a1f03b0b205,
        0x3f769ea8d90cb864, 0x3f7ce160f8ec683c, 0x3f81a59229952f95, 0x3f84eb96421acfe7,
        0x3f8841040d8da47e, 0x3f8ba48d274f8fb3, 0x3f8f152a4f72dd53, 0x3f9149033460301a,
        0x3f930d388dab5e1a, 0x3f94d6eaf2fbb067, 0x3f96a5daf40bbf87, 0x3f9879d1b600c10b,
        0x3f9a529f4e22ebf4, 0x3f9c301983cd0912, 0x3f9e121adb828c69, 0x3f9ff881d718a5b5,
        0x3fa0f1982e968009, 0x3fa1e9059f1f6ab6, 0x3fa2e27ce83df495, 0x3fa3ddf2ce98eec7,
        0x3fa4db5d0e11275c, 0x3fa5dab23cf2add1, 0x3fa6dbe9b398d062, 0x3fa7defb77af271c,
        0x3fa8e3e02a68b5a9, 0x3fa9ea90f9295561, 0x3faaf30790385f6f, 0x3fabfd3e0f282a2c,
        0x3fad092efeadf162, 0x3fae16d547b25185, 0x3faf262c2b6c6e33, 0x3fb01b979e30e496,
        0x3fb0a4ed2c159622, 0x3fb12f14d0f2179d, 0x3fb1ba0cbe97897e, 0x3fb245d344dd0d8f,
        0x3fb2d266cf9b310d, 0x3fb35fc5e4d93e69, 0x3fb3edef23269a81, 0x3fb47ce1401b2212,
        0x3fb50c9b06fa2bab, 0x3fb59d1b5774669d, 0x3fb62e6124854d10, 0x3fb6c06b73694a46,
        0x3fb753395aaa116d, 0x3fb7e6ca013eefcc, 0x3fb87b1c9dbf2846, 0x3fb9103075a4a09f,
        0x3fb9a604dc9d5b0b, 0x3fba3c9933ea627b, 0x3fbad3ece9caf627, 0x3fbb6bff78f2e228,
        0x3fbc04d0680b100a, 0x3fbc9e5f493b7404, 0x3fbd38abb9bd91dc, 0x3fbdd3b56176e88b,
        0x3fbe6f7bf29aa546, 0x3fbf0bff29520e16, 0x3fbfa93ecb6b222b, 0x3fc0239d54067d29,
        0x3fc072f94bb8bf84, 0x3fc0c2b33d5209b9, 0x3fc112cb1da26eb8, 0x3fc16340e5a82d62,
        0x3fc1b41492757d42, 0x3fc2054625183c34, 0x3fc256d5a2835eb6, 0x3fc2a8c3137a071b,
        0x3fc2fb0e847c2a65, 0x3fc34db805b4ab89, 0x3fc3a0bfaae8d7ee, 0x3fc3f4258b6931af,
        0x3fc447e9c20375d6, 0x3fc49c0c6cf5ce30, 0x3fc4f08dade31fc6, 0x3fc5456da9c8683b,
        0x3fc59aac88f31d74, 0x3fc5f04a76f88400, 0x3fc64647a2adf1a4, 0x3fc69ca43e21f261,
        0x3fc6f3607e964719, 0x3fc74a7c9c7ab5a8, 0x3fc7a1f8d368a323, 0x3fc7f9d5621f7174,
        0x3fc852128a819a38, 0x3fc8aab09192815a, 0x3fc903afbf74fa68, 0x3fc95d105f6a7c27,
        0x3fc9b6d2bfd2fe5a, 0x3fca10f7322d7e3c, 0x3fca6b7e0b19267c, 0x3fcac667a2571805,
        0x3fcb21b452ccd13a, 0x3fcb7d647a8731ab, 0x3fcbd9787abe18a2, 0x3fcc35f0b7d89d46,
        0x3fcc92cd9971df52, 0x3fccf00f8a5e6fca, 0x3fcd4db6f8b2514c, 0x3fcdabc455c79006,
        0x3fce0a3816457181, 0x3fce6912b2283cd9, 0x3fcec854a4c99c3e, 0x3fcf27fe6ce998cc,
        0x3fcf88108cb8322f, 0x3fcfe88b89df93bc, 0x3fd024b7f6c7747a, 0x3fd0555f2242e9d4,
        0x3fd0863b8f904331, 0x3fd0b74d88b242d4, 0x3fd0e895598709bd, 0x3fd11a134fcf241d,
        0x3fd14bc7bb34ee63, 0x3fd17db2ed5454e5, 0x3fd1afd539c2f04c, 0x3fd1e22ef6188113,
        0x3fd214c079f7cc9c, 0x3fd2478a1f17de86, 0x3fd27a8c414db11b, 0x3fd2adc73e963fda,
        0x3fd2e13b77210764, 0x3fd314e94d5af62d, 0x3fd348d125f9d19c, 0x3fd37cf368081376,
        0x3fd3b1507cf143ac, 0x3fd3e5e8d08ed2d8, 0x3fd41abcd1357a18, 0x3fd44fccefc324fc,
        0x3fd485199fad6ad4, 0x3fd4baa357109ca2, 0x3fd4f06a8ebf6d91, 0x3fd5266fc2533bea,
        0x3fd55cb3703d00fd, 0x3fd5933619d6eebc, 0x3fd5c9f84376c241, 0x3fd600fa7480d2c6,
        0x3fd6383d377be513, 0x3fd66fc11a25cbdf, 0x3fd6a786ad88de1e, 0x3fd6df8e86124ca6,
        0x3fd717d93ba96148, 0x3fd7506769c7b1e8, 0x3fd78939af9252e6, 0x3fd7c250aff414ac,
        0x3fd7fbad11b8d90d, 0x3fd8354f7faa0dd5, 0x3fd86f38a8ac5ab2, 0x3fd8a9693fde9185,
        0x3fd8e3e1fcb9f113, 0x3fd91ea39b33cb13, 0x3fd959aedbe09f8f, 0x3fd995048418c0c3,
        0x3fd9d0a55e1e93dc, 0x3fda0c923946843b, 0x3fda48cbea20c04b, 0x3fda85534aa4d87d,
        0x3fdac2293a5f5a9a, 0x3fdaff4e9ea18550, 0x3fdb3cc462b331c8, 0x3fdb7a8b78071319,
        0x3fdbb8a4d6716d8f, 0x3fdbf7117c616a14, 0x3fdc35d26f1d2cb5, 0x3fdc74e8bb00d7c3,
        0x3fdcb45573c0a843, 0x3fdcf419b4ae5b69, 0x3fdd3436a102107b, 0x3fdd74ad6426de2d,
        0x3fddb57f320b56ab, 0x3fddf6ad47763a03, 0x3fde3838ea5f9b7e, 0x3fde7a236a4ec3bf,
        0x3fdebc6e20bd1f4f, 0x3fdeff1a717e8f8e, 0x3fdf4229cb2f7aec, 0x3fdf859da7a900c4,
        0x3fdfc9778c7bbd9b, 0x3fe006dc85b8cac2, 0x3fe02931e18b8228, 0x3fe04bbcafa63f2b,
        0x3fe06e7dccf03c33, 0x3fe091761d995d7d, 0x3fe0b4a68d70d9ab, 0x3fe0d8101041429c,
        0x3fe0fbb3a232590f, 0x3fe11f9248311f34, 0x3fe143ad105ea998, 0x3fe16805128639d6,
        0x3fe18c9b709b3c4d, 0x3fe1b171573fd10e, 0x3fe1d687fe549966, 0x3fe1fbe0a992961d,
        0x3fe2217ca92ff7ee, 0x3fe2475d5a90db80, 0x3fe26d84290504e9, 0x3fe293f28e93cd11,
        0x3fe2baaa14d79545, 0x3fe2e1ac55ea3bea, 0x3fe308fafd6438eb, 0x3fe33097c9703a32,
        0x3fe358848bf550e6, 0x3fe380c32bda00d2, 0x3fe3a955a662cd0b, 0x3fe3d23e10af31a1,
        0x3fe3fb7e99585b7f, 0x3fe425198a355fe0, 0x3fe44f114a493676, 0x3fe479685fdf500f,
        0x3fe4a42172dc5276, 0x3fe4cf3f4f494ebe, 0x3fe4fac4e820b665, 0x3fe526b55a656cd3,
        0x3fe55313f08d9e44, 0x3fe57fe4264c8d8c, 0x3fe5ad29acc85c85, 0x3fe5dae86f4aff66,
        0x3fe6092498802661, 0x3fe637e298550c15, 0x3fe667272a92e320, 0x3fe696f75e513b26,
        0x3fe6c7589e635a86, 0x3fe6f850baea7aeb, 0x3fe729e5f43f6d0e, 0x3fe75c1f0770d852,
        0x3fe78f033ca0b0d2, 0x3fe7c29a779c6855, 0x3fe7f6ed4b20e2c8, 0x3fe82c050f56cf6b,
        0x3fe861ebfc37bca8, 0x3fe898ad48badefe, 0x3fe8d0554fe60aa4, 0x3fe908f1bd31714b,
        0x3fe94291c21b7a43, 0x3fe97d4657617abe, 0x3fe9b9228d24067e, 0x3fe9f63bee651fd5,
        0x3fea34aafdf5af0c, 0x3fea748bd550c9de, 0x3feab5fef17a2502, 0x3feaf92a3f6ce8a0,
        0x3feb3e3a8234dd0e, 0x3feb85653a8ff54f, 0x3febceeb4ee1dc7f, 0x3fec1b1cd9eebae7,
        0x3fec6a5ecea9787c, 0x3fecbd33a8a72de8, 0x3fed144978a119d9, 0x3fed70920657bcef,
        0x3fedd36fa704de92, 0x3fee3f11e027f074, 0x3feeb7545b6ca912, 0x3fef446ac979f084,
        0x3ff0000000000000,
    ];
}

/// The layers' right edges, `zig::X` as f64.
const ZX: [f64; 257] = f64_table(zig::X);
/// The layers' heights, `zig::F` as f64.
const ZF: [f64; 257] = f64_table(zig::F);

const fn f64_table(bits: [u64; 257]) -> [f64; 257] {
    let mut out = [0.0; 257];
    let mut i = 0;
    while i < 257 {
        out[i] = f64::from_bits(bits[i]);
        i += 1;
    }
    out
}

/// The N(0, 1) value of a key's word `h` (module docs, step 2): the fast path inline, the
/// rest out of line.
#[inline(always)]
fn ziggurat(h: u64) -> f64 {
    let i = (h & 0xff) as usize;
    let x = signed_uniform(h) * ZX[i];
    if x.abs() < ZX[i + 1] {
        return x;
    }
    ziggurat_slow::<true>(h, i, x)
}

/// The wedges and the tail of [`ziggurat`], from the word `h` whose layer `i` and abscissa
/// `x` missed the fast test. `EXACT = false` accepts every wedge point (a wrong sampler,
/// for the tests to show that they catch one).
#[cold]
#[inline(never)]
fn ziggurat_slow<const EXACT: bool>(h: u64, mut i: usize, mut x: f64) -> f64 {
    let mut words = KeyStream(h);
    loop {
        if i == 0 {
            return tail(x < 0.0, &mut words);
        }
        // A uniform height in the layer, [F[i], F[i + 1]].
        let y = ZF[i] + (ZF[i + 1] - ZF[i]) * open_uniform(words.next());
        if !EXACT || y < portable_exp(-0.5 * x * x) {
            return x;
        }
        let w = words.next();
        i = (w & 0xff) as usize;
        x = signed_uniform(w) * ZX[i];
        if x.abs() < ZX[i + 1] {
            return x;
        }
    }
}

/// The normal's tail beyond r (Marsaglia 1964): a = −ln(u₁)/r, b = −ln(u₂) until 2b > a²,
/// then ±(r + a). Accepts with probability 0.92 per try.
fn tail(negative: bool, words: &mut KeyStream) -> f64 {
    loop {
        let a = -portable_ln(open_uniform(words.next())) / zig::R;
        let b = -portable_ln(open_uniform(words.next()));
        if b + b > a * a {
            let z = zig::R + a;
            return if negative { -z } else { z };
        }
    }
}

/// The further words of one key, `mix(h + k γ)` for k = 1, 2, … (SplitMix64 from the state
/// `h`): a pure function of the key, however many words a draw needs.
struct KeyStream(u64);

impl KeyStream {
    #[inline]
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(GAMMA);
        mix64(self.0)
    }
}

/// ln 2 split so that `e · LN2_HI` is exact for |e| < 2¹¹ (fdlibm's split, given as bits).
const LN2_HI: f64 = f64::from_bits(0x3fe6_2e42_fee0_0000);
const LN2_LO: f64 = f64::from_bits(0x3dea_39ef_3579_3c76);

/// e^t for t ∈ [−700, 0], from IEEE basic operations only (so bit-identical everywhere,
/// unlike `f64::exp`). t = k ln 2 + s with k = ⌈t/ln 2 − ½⌉, |s| ≤ ½ ln 2 + 2⁻⁴⁰ (ln 2
/// split as in `portable_ln`, k ln 2_hi exact); e^s by its Taylor series to s¹³ in Horner form
/// (truncation below 3e-18 relative), times 2ᵏ by its bits. Accurate to a few ulp; the
/// ziggurat's wedges pass t ∈ [−6.7, 0].
fn portable_exp(t: f64) -> f64 {
    let k = (t * std::f64::consts::LOG2_E - 0.5) as i64; // truncation: ⌈·⌉ for t ≤ 0
    let kf = k as f64;
    let s = (t - kf * LN2_HI) - kf * LN2_LO;
    // 1 + s(1 + s/2(1 + s/3(… (1 + s/13)))), with the reciprocals 1/n as constants.
    const RECIPROCALS: [f64; 14] = {
        let mut r = [0.0; 14];
        let mut n = 1;
        while n < 14 {
            r[n] = 1.0 / n as f64;
            n += 1;
        }
        r
    };
    let mut series = 1.0;
    for n in (1..14).rev() {
        series = 1.0 + series * s * RECIPROCALS[n];
    }
    series * f64::from_bits(((1023 + k) as u64) << 52)
}

/// ln x for a positive normal x, from IEEE basic operations only (so bit-identical on every
/// platform, unlike `f64::ln`, which calls the platform's libm). x = m·2ᵉ with
/// m ∈ [√½, √2); ln m = 2 atanh t, t = (m − 1)/(m + 1), |t| ≤ 0.172, by its odd series to
/// t²³ (truncation below 1e-18 relative). Accurate to a few ulp; callers here pass
/// x ∈ [2⁻⁵³, 1).
fn portable_ln(x: f64) -> f64 {
    let bits = x.to_bits();
    let mut e = ((bits >> 52) & 0x7ff) as i64 - 1023;
    let mut m = f64::from_bits((bits & 0x000f_ffff_ffff_ffff) | 0x3ff0_0000_0000_0000);
    if m > std::f64::consts::SQRT_2 {
        m *= 0.5; // exact
        e += 1;
    }
    let t = (m - 1.0) / (m + 1.0);
    let s = t * t;
    // 1 + s/3 + s²/5 + … + s¹¹/23
    let mut series = 0.0;
    for k in (0..12).rev() {
        series = series * s + 1.0 / f64::from(2 * k + 1);
    }
    let ef = e as f64;
    ef * LN2_HI + (2.0 * t * series + ef * LN2_LO)
}

#[cfg(test)]
mod as241;

#[cfg(test)]
mod tests {
    use super::as241::inverse_normal_cdf;
    use super::*;

    /// The exact sampler (`EXACT`) or the wrong one that accepts every wedge point, from a
    /// key's word: [`ziggurat`] with the slow path's variant chosen.
    fn draw<const EXACT: bool>(h: u64) -> f64 {
        let i = (h & 0xff) as usize;
        let x = signed_uniform(h) * ZX[i];
        if x.abs() < ZX[i + 1] { x } else { ziggurat_slow::<EXACT>(h, i, x) }
    }

    /// Pearson's χ² of `n` keys' values over 256 bins of probability 1/256 each, whose
    /// edges are AS 241's quantiles Φ⁻¹(k/256).
    fn chi_square_256(n: u64, sampler: impl Fn(u64) -> f64) -> f64 {
        let edges: Vec<f64> = (1..256).map(|k| inverse_normal_cdf(f64::from(k) / 256.0)).collect();
        let mut counts = [0u64; 256];
        for k in 0..n {
            let z = sampler(keyed_word(77, (k % 4) as u32 + 1, k / 1083, (k % 1083) as u32));
            counts[edges.partition_point(|&e| e <= z)] += 1;
        }
        let expected = n as f64 / 256.0;
        counts.iter().map(|&c| (c as f64 - expected).powi(2) / expected).sum()
    }

    /// Φ(z) by bisection of AS 241's Φ⁻¹ (monotone, relative error 1e-16) to 1e-15.
    fn normal_cdf(z: f64) -> f64 {
        let (mut lo, mut hi) = (0.0f64, 1.0f64);
        while hi - lo > 1e-15 {
            let mid = 0.5 * (lo + hi);
            if inverse_normal_cdf(mid) < z { lo = mid } else { hi = mid }
        }
        0.5 * (lo + hi)
    }

    #[test]
    fn the_seeded_generator_gives_the_bits_of_the_three_round_key() {
        for k in 0..5000u64 {
            let (seed, agent, tick, beam) =
                (k.wrapping_mul(0x9e37_79b9), (k % 7) as u32, k / 5, (k % 1083) as u32);
            let direct = ziggurat(keyed_word(seed, agent, tick, beam));
            assert_eq!(KeyedNormal::new(seed).sample(agent, tick, beam).to_bits(), direct.to_bits());
        }
    }

    #[test]
    fn fill_gives_the_bits_of_sample_for_every_beam_of_a_run_of_keys() {
        let g = KeyedNormal::new(2026);
        let mut out = vec![0.0; 209];
        let (mut slow, mut tails) = (0, 0);
        for tick in 0..40u64 {
            g.fill(3, tick, 100, &mut out);
            for (j, v) in out.iter().enumerate() {
                let beam = 100 + j as u32;
                assert_eq!(v.to_bits(), g.sample(3, tick, beam).to_bits(), "tick {tick} beam {j}");
                // The draws that left the fast path (a wedge or the tail) are among them.
                let h = g.finish_key(3, tick, beam);
                slow += usize::from(
                    (signed_uniform(h) * ZX[(h & 0xff) as usize]).abs() >= ZX[(h & 0xff) as usize + 1],
                );
                tails += usize::from(v.abs() > zig::R);
            }
        }
        assert!(slow > 0 && tails > 0, "{slow} {tails}");
    }

    #[test]
    fn the_same_key_gives_the_same_bits() {
        for k in 0..1000u64 {
            let a = keyed_standard_normal(42, 3, k, (k % 1083) as u32);
            let b = keyed_standard_normal(42, 3, k, (k % 1083) as u32);
            assert_eq!(a.to_bits(), b.to_bits());
        }
    }

    #[test]
    fn a_change_in_any_key_field_changes_the_value() {
        for k in 0..2000u64 {
            let (seed, agent, tick, beam) = (k.wrapping_mul(7919), (k % 5) as u32, k / 3, (k % 1083) as u32);
            let base = keyed_standard_normal(seed, agent, tick, beam);
            assert_ne!(base, keyed_standard_normal(seed ^ 1, agent, tick, beam));
            assert_ne!(base, keyed_standard_normal(seed, agent + 1, tick, beam));
            assert_ne!(base, keyed_standard_normal(seed, agent, tick + 1, beam));
            assert_ne!(base, keyed_standard_normal(seed, agent, tick, beam + 1));
        }
    }

    #[test]
    fn values_over_100k_keys_have_zero_mean_unit_variance_and_normal_tails() {
        let n = 100_000u64;
        let (mut sum, mut sum_sq, mut sum_3, mut sum_4, mut beyond_2) = (0.0, 0.0, 0.0, 0.0, 0u64);
        for k in 0..n {
            let z = keyed_standard_normal(2026, (k % 4) as u32 + 1, k / 1083, (k % 1083) as u32);
            assert!(z.is_finite() && z.abs() < 12.3);
            sum += z;
            sum_sq += z * z;
            sum_3 += z * z * z;
            sum_4 += z * z * z * z;
            beyond_2 += u64::from(z.abs() > 2.0);
        }
        let nf = n as f64;
        let mean = sum / nf;
        let var = sum_sq / nf - mean * mean;
        // Standard errors: mean 1/√n = 0.0032; variance √(2/n) = 0.0045; E z³ = 0 with
        // s.e. √(15/n) = 0.012; E z⁴ = 3 with s.e. √(96/n) = 0.031; P(|z| > 2) = 0.0455
        // with s.e. 0.00066. Bounds at ~5 s.e.
        assert!(mean.abs() < 0.016, "mean {mean}");
        assert!((var - 1.0).abs() < 0.023, "variance {var}");
        assert!((sum_3 / nf).abs() < 0.061, "third moment {}", sum_3 / nf);
        assert!((sum_4 / nf - 3.0).abs() < 0.16, "fourth moment {}", sum_4 / nf);
        assert!((beyond_2 as f64 / nf - 0.0455).abs() < 0.0033, "tail {beyond_2}");
    }

    #[test]
    fn chi_square_over_eight_million_keys_accepts_the_sampler_and_rejects_a_wrong_wedge() {
        // 2²³ keys in 256 equiprobable bins: under N(0, 1), χ² has 255 degrees of freedom,
        // mean 255 and standard deviation √510 = 22.6; P(χ² > 390) ≈ 1e-8 (6 s.d.).
        let n = 1 << 23;
        let exact = chi_square_256(n, draw::<true>);
        assert!(exact < 390.0, "the ziggurat: χ² = {exact}");
        // A sampler that skips the wedge test (accepting the 0.7 % of points above the
        // curve) is not N(0, 1), and the same test says so (its χ² grows with n: 379 at
        // 2²¹ keys).
        let wrong = chi_square_256(n, draw::<false>);
        assert!(wrong > 600.0, "a wrong wedge: χ² = {wrong}");
    }

    #[test]
    fn kolmogorov_smirnov_over_200k_keys_accepts_the_law() {
        let n = 200_000u64;
        let mut z: Vec<f64> = (0..n)
            .map(|k| keyed_standard_normal(9, (k % 8) as u32, k / 1083 + 5, (k % 1083) as u32))
            .collect();
        z.sort_by(f64::total_cmp);
        let nf = n as f64;
        let d = z
            .iter()
            .enumerate()
            .map(|(k, &zk)| {
                let p = normal_cdf(zk);
                (p - k as f64 / nf).max((k + 1) as f64 / nf - p)
            })
            .fold(0.0, f64::max);
        // √n D is Kolmogorov-distributed under the law: P(√n D > 1.95) = 0.001.
        assert!(d * nf.sqrt() < 1.95, "√n D = {}", d * nf.sqrt());
    }

    #[test]
    fn the_far_tail_has_the_normal_mass_beyond_r_and_4_and_5() {
        // P(|z| > r = 3.654) = 2.583e-4, P(|z| > 4) = 6.334e-5, P(|z| > 5) = 5.733e-7 (the
        // first from the base layer's tail draw alone). Over 2²² keys: 1083, 266 and 2.4
        // expected; bounds at 5 Poisson s.d., and at least one beyond 4.5 (28.5 expected).
        let n = 1u64 << 22;
        let (mut r, mut four, mut four_half, mut five) = (0u64, 0u64, 0u64, 0u64);
        for k in 0..n {
            let z = keyed_standard_normal(31, (k % 4) as u32, k / 1083, (k % 1083) as u32).abs();
            r += u64::from(z > zig::R);
            four += u64::from(z > 4.0);
            four_half += u64::from(z > 4.5);
            five += u64::from(z > 5.0);
        }
        let nf = n as f64;
        let within = |count: u64, p: f64| (count as f64 - nf * p).abs() < 5.0 * (nf * p).sqrt();
        assert!(within(r, 2.583e-4), "beyond r: {r}");
        assert!(within(four, 6.334e-5), "beyond 4: {four}");
        assert!(four_half > 0 && five <= 12, "beyond 4.5: {four_half}, beyond 5: {five}");
    }

    #[test]
    fn the_tables_are_layers_of_equal_area_under_the_curve() {
        let f = |x: f64| (-0.5 * x * x).exp();
        let v = zig::V;
        assert_eq!(ZX[1], zig::R);
        assert_eq!((ZX[256], ZF[256]), (0.0, 1.0));
        // The base layer: a rectangle of width v / f(r) and height f(r), whose part beyond r
        // has the tail's area ∫_r^∞ f (Simpson's rule on [r, r + 12], 1e-12 accurate).
        // f(x) in f64 carries the rounding of x²/2 (relative (1 + x²/2) ε or so).
        let close = |a: f64, x: f64| (a - f(x)).abs() <= 2.0 * f64::EPSILON * (1.0 + 0.5 * x * x) * a;
        assert!(close(ZF[0], zig::R));
        assert!((ZX[0] * ZF[0] - v).abs() <= 1e-15 * v);
        let (a, b, m) = (zig::R, zig::R + 12.0, 20_000);
        let h = (b - a) / f64::from(m);
        let simpson: f64 = (0..=m)
            .map(|j| {
                let w = if j == 0 || j == m {
                    1.0
                } else if j % 2 == 1 {
                    4.0
                } else {
                    2.0
                };
                w * f(a + f64::from(j) * h)
            })
            .sum::<f64>()
            * h
            / 3.0;
        assert!(((ZX[0] - zig::R) * ZF[0] - simpson).abs() <= 1e-12 * simpson);
        for i in 1..256 {
            assert!(ZX[i + 1] < ZX[i], "layer {i}");
            assert!(close(ZF[i], ZX[i]), "layer {i}");
            // Layer i: [0, x_i] × [f(x_i), f(x_{i+1})], of area v.
            let area = ZX[i] * (ZF[i + 1] - ZF[i]);
            assert!((area - v).abs() <= 1e-12 * v, "layer {i}: {area} vs {v}");
        }
    }

    #[test]
    #[allow(clippy::excessive_precision)] // reference digits as mpmath printed them
    fn inverse_cdf_matches_high_precision_quantiles_in_all_three_regions() {
        // The tests' reference, AS 241. Reference values from mpmath at 30 digits:
        // √2 erfinv(2p − 1).
        let cases = [
            (0.3, -0.524_400_512_708_040_784),
            (0.975, 1.959_963_984_540_054_236),
            (0.02, -2.053_748_910_631_823_053),
            (0.001, -3.090_232_306_167_813_542),
            (1e-10, -6.361_340_902_404_056_205),
            (1e-12, -7.034_483_825_301_131_930),
            (1e-16, -8.222_082_216_130_435_615),
        ];
        for (p, z) in cases {
            let got = inverse_normal_cdf(p);
            assert!((got - z).abs() <= 4e-15 * z.abs(), "p {p}: {got} vs {z}");
        }
        assert_eq!(inverse_normal_cdf(0.5), 0.0);
    }

    #[test]
    fn portable_ln_agrees_with_the_platform_ln_to_a_few_ulp() {
        let mut x = 2f64.powi(-54);
        while x < 1.0 {
            let (ours, std) = (portable_ln(x), x.ln());
            assert!((ours - std).abs() <= 4.0 * f64::EPSILON * std.abs().max(1.0), "x {x}");
            x *= 1.013_7;
        }
    }

    #[test]
    fn portable_exp_agrees_with_the_platform_exp_to_a_few_ulp() {
        let mut t = 0.0;
        while t > -40.0 {
            let (ours, std) = (portable_exp(t), t.exp());
            assert!((ours - std).abs() <= 4.0 * f64::EPSILON * std, "t {t}: {ours} vs {std}");
            t -= 0.001_37;
        }
        assert_eq!(portable_exp(0.0), 1.0);
    }

    #[test]
    fn keyed_uniforms_are_strictly_inside_their_intervals() {
        for k in 0..10_000u64 {
            let h = keyed_word(k, 1, k, 7);
            let (u, s) = (open_uniform(h), signed_uniform(h));
            assert!(u > 0.0 && u < 1.0 && s > -1.0 && s < 1.0);
        }
        // The extreme words map to the extreme odd multiples of 2⁻⁵³ (of 2⁻⁵² for the
        // signed one), not to 0 or ±1, and the signed uniform is symmetric.
        assert_eq!(open_uniform(u64::MAX), 1.0 - 2f64.powi(-53));
        assert_eq!(open_uniform(0), 2f64.powi(-53));
        assert_eq!(signed_uniform(u64::MAX), 1.0 - 2f64.powi(-52));
        assert_eq!(signed_uniform(0), -(1.0 - 2f64.powi(-52)));
        for k in [0u64, 1, 12345, (1 << 52) - 1] {
            assert_eq!(signed_uniform(k << 12), -signed_uniform(((1 << 52) - 1 - k) << 12));
        }
    }
}
