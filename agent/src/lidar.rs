//! The agent's planar lidar (SPEC §7): beams at azimuths −π + kΔ in the global frame that
//! return their nearest hit among discs — the target and the obstacles (SPEC §13, issue 14) —
//! with keyed Gaussian range noise, plus keyed false returns (clutter).
//!
//! [`scan`] / [`scan_world`] cast only the beams inside the tangent windows ±asin(R/ρ) of the
//! discs' lines of sight, so a scan costs what it hits; [`scan_all_beams`] /
//! [`scan_world_all_beams`] cast all N beams. Both run every beam through the same function
//! with the same keyed noise, so they give bit-identical points.
//!
//! **Obstacles.** A beam's range is the smallest root 0 < s ≤ max_range over every disc its
//! window reaches; the noise is the beam's own draw, so without obstacles every point is the
//! bits it was before issue 14 (the windows are the target's alone and each beam makes the
//! same operations). The period allocates nothing: the discs and their windows live in fixed
//! arrays on the stack (at most [`MAX_OBSTACLES`] + 1 discs), and the beams' directions in
//! a fixed per-thread table built once per azimuth step (`DirectionTable`).
//!
//! **Clutter** (`[sensing] clutter_per_scan`): after the beam points, `clutter_per_scan`
//! false returns at azimuth −π + 2π u₁ and range u₂ · max_range, u₁, u₂ the keyed uniforms of
//! keys (seed, agent, tick, [`CLUTTER_KEY`] + 2j) and (…, [`CLUTTER_KEY`] + 2j + 1) for
//! j = 0, 1, …: uniform over the lidar's field and range, a pure function of the key (a
//! restarted agent draws the same), and disjoint from every beam's key (beams are < 2¹¹).
//! A scan that is full ([`MAX_SCAN_POINTS`]) drops the rest and counts them.

use crate::noise::KeyedNormal;
#[cfg(test)]
use crate::noise::keyed_standard_normal;
use lasso_core::Vec2;
use lasso_core::messages::{LidarScan, MAX_SCAN_POINTS};
use lasso_core::obstacle::Obstacle;
use lasso_core::scenario::MAX_OBSTACLES;
use std::f64::consts::{FRAC_PI_2, PI, TAU};

/// The thesis lidar's azimuth step, degrees (SPEC §7: 1083 beams per revolution).
pub const THESIS_AZIMUTH_STEP_DEG: f64 = 0.332_409_9;
/// The thesis lidar's maximum range, m (SPEC §7).
pub const THESIS_MAX_RANGE_M: f64 = 210.0;
/// The default range noise σ for the lidar cases, m (SPEC §10).
pub const DEFAULT_RANGE_NOISE_M: f64 = 0.05;

/// Lidar parameters (SPEC §7). Radians inside; [`LidarConfig::from_degrees`] is the edge.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LidarConfig {
    /// Angle between neighbouring beams Δ, rad (> 0).
    pub azimuth_step_rad: f64,
    /// Longest range that returns a hit, m (> 0).
    pub max_range_m: f64,
    /// Standard deviation σ of the Gaussian range noise, m (≥ 0; 0 gives exact ranges).
    pub range_noise_m: f64,
    /// The scenario seed that keys every noise draw (SPEC §7, §12).
    pub seed: u64,
    /// False returns per scan (issue 14; ≤ [`MAX_SCAN_POINTS`]; 0: none).
    pub clutter_per_scan: u32,
}

/// The first key of the clutter draws (see the module docs); beam keys are below it.
pub const CLUTTER_KEY: u32 = 0x8000_0000;

/// Why a [`LidarConfig`] is unusable.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum LidarConfigError {
    /// The azimuth step is not a finite angle in (0, 2π].
    #[error("azimuth step {step_rad} rad is not in (0, 2π]")]
    BadAzimuthStep {
        /// The offending step, rad.
        step_rad: f64,
    },
    /// The step gives more beams than a [`LidarScan`] can hold.
    #[error("{n_beams} beams exceed the scan message's {MAX_SCAN_POINTS}")]
    TooManyBeams {
        /// floor(2π/Δ).
        n_beams: usize,
    },
    /// The maximum range is not finite and positive.
    #[error("maximum range {max_range_m} m is not finite and positive")]
    BadMaxRange {
        /// The offending range, m.
        max_range_m: f64,
    },
    /// The range noise σ is not finite and non-negative.
    #[error("range noise {range_noise_m} m is not finite and non-negative")]
    BadRangeNoise {
        /// The offending σ, m.
        range_noise_m: f64,
    },
    /// More clutter per scan than a [`LidarScan`] can hold.
    #[error("{clutter_per_scan} clutter returns per scan exceed the scan message's {MAX_SCAN_POINTS}")]
    TooMuchClutter {
        /// The offending count.
        clutter_per_scan: u32,
    },
}

impl LidarConfig {
    /// A validated configuration from an azimuth step in degrees (the unit of scenario
    /// files), the maximum range (m), the range noise σ (m) and the scenario seed.
    pub fn from_degrees(
        azimuth_step_deg: f64,
        max_range_m: f64,
        range_noise_m: f64,
        seed: u64,
    ) -> Result<Self, LidarConfigError> {
        let cfg = LidarConfig {
            azimuth_step_rad: azimuth_step_deg.to_radians(),
            max_range_m,
            range_noise_m,
            seed,
            clutter_per_scan: 0,
        };
        cfg.validate()?;
        Ok(cfg)
    }

    /// The thesis lidar (SPEC §7, §10): Δ = 0.3324099°, 210 m, σ = 0.05 m.
    pub fn thesis(seed: u64) -> Self {
        LidarConfig {
            azimuth_step_rad: THESIS_AZIMUTH_STEP_DEG.to_radians(),
            max_range_m: THESIS_MAX_RANGE_M,
            range_noise_m: DEFAULT_RANGE_NOISE_M,
            seed,
            clutter_per_scan: 0,
        }
    }

    /// Checks every field and returns the number of beams N = floor(2π/Δ).
    ///
    /// A relative slack of 1e-9 in the floor lets a step that divides 360° exactly give
    /// the intended count despite rounding of Δ in radians.
    pub fn validate(&self) -> Result<usize, LidarConfigError> {
        let step = self.azimuth_step_rad;
        if !(step.is_finite() && step > 0.0 && step <= TAU) {
            return Err(LidarConfigError::BadAzimuthStep { step_rad: step });
        }
        let n_beams = ((TAU / step) * (1.0 + 1e-9)).floor() as usize;
        if n_beams > MAX_SCAN_POINTS {
            return Err(LidarConfigError::TooManyBeams { n_beams });
        }
        if !(self.max_range_m.is_finite() && self.max_range_m > 0.0) {
            return Err(LidarConfigError::BadMaxRange { max_range_m: self.max_range_m });
        }
        if !(self.range_noise_m.is_finite() && self.range_noise_m >= 0.0) {
            return Err(LidarConfigError::BadRangeNoise { range_noise_m: self.range_noise_m });
        }
        if self.clutter_per_scan as usize > MAX_SCAN_POINTS {
            return Err(LidarConfigError::TooMuchClutter { clutter_per_scan: self.clutter_per_scan });
        }
        Ok(n_beams)
    }

    /// The global-frame azimuth of beam k, −π + kΔ, rad.
    pub fn azimuth_rad(&self, beam: u32) -> f64 {
        -PI + f64::from(beam) * self.azimuth_step_rad
    }
}

/// What one scan did, for the caller's counters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ScanStats {
    /// Points written to the scan (= its `n_points`).
    pub n_points: usize,
    /// Beams that hit but whose noisy range left (0, max_range] and were dropped.
    pub n_dropped_by_noise: usize,
    /// Beams cast (the window, or all N for [`scan_all_beams`]).
    pub n_beams_cast: usize,
    /// Of `n_points`, the beams whose nearest hit was an obstacle.
    pub n_obstacle_hits: usize,
    /// Of `n_points`, the clutter returns written.
    pub n_clutter: usize,
    /// Points (hits or clutter) dropped because the scan was full.
    pub n_dropped_full: usize,
}

/// Why a scan is empty for a reason other than "nothing in view". The scan is still
/// written: `n_points` = 0.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum ScanError {
    /// The configuration is invalid.
    #[error("invalid lidar configuration: {0}")]
    Config(#[from] LidarConfigError),
    /// A position or the radius is NaN or infinite.
    #[error("non-finite agent position, target centre or radius")]
    NonFiniteInput,
    /// The radius is not positive.
    #[error("target radius {radius_m} m is not positive")]
    BadRadius {
        /// The offending radius, m.
        radius_m: f64,
    },
    /// More obstacles than [`MAX_OBSTACLES`].
    #[error("{n} obstacles exceed the lidar's {MAX_OBSTACLES}")]
    TooManyObstacles {
        /// The count given.
        n: usize,
    },
    /// The agent is on or inside the target circle: no beam starts outside it.
    #[error("agent is {distance_m} m from the centre, inside the {radius_m} m target")]
    AgentInsideTarget {
        /// |p_B − p|, m.
        distance_m: f64,
        /// R, m.
        radius_m: f64,
    },
}

/// Scans the target circle (centre `target_centre`, radius `radius_m`, m) from
/// `agent_pos` (m, global frame) at `tick`, with no obstacles: [`scan_world`] with none.
pub fn scan(
    cfg: &LidarConfig,
    agent_id: u32,
    tick: u64,
    agent_pos: Vec2,
    target_centre: Vec2,
    radius_m: f64,
    out: &mut LidarScan,
) -> Result<ScanStats, ScanError> {
    cast(cfg, agent_id, tick, agent_pos, Disc::new(target_centre, radius_m), &[], 0.0, true, out)
}

/// As [`scan`], but casts every one of the N beams: the reference the windowed scan is
/// tested against, and the cost it saves (see the benches).
pub fn scan_all_beams(
    cfg: &LidarConfig,
    agent_id: u32,
    tick: u64,
    agent_pos: Vec2,
    target_centre: Vec2,
    radius_m: f64,
    out: &mut LidarScan,
) -> Result<ScanStats, ScanError> {
    cast(cfg, agent_id, tick, agent_pos, Disc::new(target_centre, radius_m), &[], 0.0, false, out)
}

/// A disc the lidar can hit: a centre and a radius at the scan's instant, m.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Disc {
    /// Centre, m (global frame).
    pub centre: Vec2,
    /// Radius, m.
    pub radius_m: f64,
}

impl Disc {
    /// The disc of centre `centre` and radius `radius_m`.
    pub fn new(centre: Vec2, radius_m: f64) -> Disc {
        Disc { centre, radius_m }
    }
}

/// Scans the world from `agent_pos` (m, global frame) at `tick`: the target disc and the
/// obstacles at time `t_s` (SPEC §13: p_o(0) + v_o t), casting only the beams in the discs'
/// tangent windows (SPEC §7). Writes, in ascending beam index, the noisy nearest hit of each
/// beam relative to the agent (s̃·d, m), then the clutter (module docs), `n_points` and
/// `agent_position_m`; leaves `out.header` alone and zeroes the entries the previous
/// contents used beyond the new `n_points`.
///
/// Noise: s̃ = s + σ·[`keyed_standard_normal`]`(seed, agent_id, tick, k)` for beam k. A hit
/// is a root 0 < s ≤ max_range of the true range to the nearest disc; a noisy range outside
/// (0, max_range] is dropped (a real lidar reports nothing there) and counted in
/// [`ScanStats`]. An obstacle that is non-finite, has no positive radius or holds the agent
/// (it has collided: the referee ends the run) is not seen.
#[allow(clippy::too_many_arguments)]
pub fn scan_world(
    cfg: &LidarConfig,
    agent_id: u32,
    tick: u64,
    agent_pos: Vec2,
    target: Disc,
    obstacles: &[Obstacle],
    t_s: f64,
    out: &mut LidarScan,
) -> Result<ScanStats, ScanError> {
    cast(cfg, agent_id, tick, agent_pos, target, obstacles, t_s, true, out)
}

/// As [`scan_world`], but casts every one of the N beams against every disc (the reference).
#[allow(clippy::too_many_arguments)]
pub fn scan_world_all_beams(
    cfg: &LidarConfig,
    agent_id: u32,
    tick: u64,
    agent_pos: Vec2,
    target: Disc,
    obstacles: &[Obstacle],
    t_s: f64,
    out: &mut LidarScan,
) -> Result<ScanStats, ScanError> {
    cast(cfg, agent_id, tick, agent_pos, target, obstacles, t_s, false, out)
}

/// The most discs a scan sees: the target and [`MAX_OBSTACLES`].
const MAX_DISCS: usize = MAX_OBSTACLES + 1;

/// One disc as the beams see it: w = p − centre, c = |w|² − R² (> 0), and its beam ranges.
#[derive(Clone, Copy)]
struct Seen {
    w: Vec2,
    c: f64,
    ranges: [(u32, u32); 3],
}

impl Seen {
    const NONE: Seen = Seen { w: Vec2::ZERO, c: 1.0, ranges: [(1, 0); 3] };

    fn holds(&self, k: u32) -> bool {
        self.ranges.iter().any(|&(lo, hi)| lo <= k && k <= hi)
    }

    /// The nearest root 0 < s of s² + 2s d·w + |w|² − R² = 0, in the cancellation-free form
    /// s = c / (−b + √(b² − c)), b = d·w, c = |w|² − R² > 0 (both roots share a sign, and
    /// are positive only when b < 0); ∞ when the beam misses.
    #[inline]
    fn hit(&self, d: Vec2) -> f64 {
        let b = d.dot(self.w);
        let disc = b * b - self.c;
        if b >= 0.0 || disc < 0.0 {
            return f64::INFINITY;
        }
        self.c / (disc.sqrt() - b)
    }

    /// [`Seen::hit`] without a branch: the root is computed for every beam (NaN or a
    /// meaningless value for a miss) and ∞ selected for a miss, the same bits.
    #[inline]
    fn hit_unbranched(&self, d: Vec2) -> f64 {
        let b = d.dot(self.w);
        let disc = b * b - self.c;
        let root = self.c / (disc.sqrt() - b);
        if b >= 0.0 || disc < 0.0 { f64::INFINITY } else { root }
    }
}

/// The disc's beam ranges: its window, or all beams for the brute-force reference; none
/// when it lies beyond max range.
fn ranges_of(
    w: Vec2,
    distance_m: f64,
    radius_m: f64,
    cfg: &LidarConfig,
    n_beams: usize,
    windowed: bool,
) -> [(u32, u32); 3] {
    if !windowed {
        [(0, n_beams as u32 - 1), (1, 0), (1, 0)]
    } else if distance_m - radius_m <= cfg.max_range_m {
        window(w, distance_m, radius_m, cfg.azimuth_step_rad, n_beams)
    } else {
        [(1, 0); 3]
    }
}

/// Casts the beams of the discs' ranges, in ascending order, through the one per-beam
/// function both scans share, then adds the clutter.
#[allow(clippy::too_many_arguments)]
fn cast(
    cfg: &LidarConfig,
    agent_id: u32,
    tick: u64,
    agent_pos: Vec2,
    target: Disc,
    obstacles: &[Obstacle],
    t_s: f64,
    windowed: bool,
    out: &mut LidarScan,
) -> Result<ScanStats, ScanError> {
    let old_n = begin(out, agent_pos);
    let result = prepare(cfg, agent_pos, target.centre, target.radius_m).and_then(|geo| {
        if obstacles.len() > MAX_OBSTACLES {
            return Err(ScanError::TooManyObstacles { n: obstacles.len() });
        }
        let mut acc = Accumulator::default();
        let noise = KeyedNormal::new(cfg.seed);
        let target_seen = Seen {
            w: geo.agent_from_centre,
            c: geo.c,
            ranges: ranges_of(
                geo.agent_from_centre,
                geo.distance_m,
                target.radius_m,
                cfg,
                geo.n_beams,
                windowed,
            ),
        };
        if obstacles.is_empty() {
            // Exactly the target's windows and each beam's root: the points of a world
            // without obstacles (and the bits of every scan before issue 14).
            // The window's noise is drawn a block at a time (`KeyedNormal::fill`, the bits
            // of one draw per beam), before its beams are cast.
            // The block's directions (a chain of rotations) and its roots (a square root and
            // a division each, independent) are passes of their own, so the roots overlap
            // instead of waiting on the chain: the bits of `Seen::hit` beam by beam.
            // The directions are the thread's table of them (`with_directions`).
            let mut z = [0.0f64; NOISE_BLOCK];
            let mut hits = [0.0f64; NOISE_BLOCK];
            with_directions(cfg, geo.n_beams, |directions| {
                for (lo, hi) in target_seen.ranges {
                    let mut k0 = lo;
                    while k0 <= hi {
                        let m = ((hi - k0) as usize + 1).min(NOISE_BLOCK);
                        noise.fill(agent_id, tick, k0, &mut z[..m]);
                        let dirs = &directions[k0 as usize..k0 as usize + m];
                        for (d, s) in dirs.iter().zip(&mut hits[..m]) {
                            *s = target_seen.hit_unbranched(*d);
                        }
                        for ((&zk, &d), &s) in z[..m].iter().zip(dirs).zip(&hits[..m]) {
                            acc.cast_with(cfg, zk, d, s, false, out);
                        }
                        k0 += m as u32;
                    }
                }
            });
        } else {
            let ctx = Cast { cfg, noise: &noise, agent_id, tick, agent_pos, n_beams: geo.n_beams, windowed };
            with_directions(cfg, geo.n_beams, |directions| {
                cast_among_obstacles(&ctx, target_seen, obstacles, t_s, directions, &mut acc, out);
            });
        }
        acc.clutter(cfg, &noise, agent_id, tick, out);
        Ok(acc.stats)
    });
    finish(out, old_n, result)
}

/// What every beam of one scan shares.
struct Cast<'a> {
    cfg: &'a LidarConfig,
    noise: &'a KeyedNormal,
    agent_id: u32,
    tick: u64,
    agent_pos: Vec2,
    n_beams: usize,
    windowed: bool,
}

/// The beams of a world with obstacles: the union of every disc's window, each beam's
/// nearest hit among the discs whose window holds it. Kept out of [`cast`] so that its
/// stack arrays are no part of the obstacle-free scan's frame.
#[inline(never)]
fn cast_among_obstacles(
    ctx: &Cast<'_>,
    target: Seen,
    obstacles: &[Obstacle],
    t_s: f64,
    directions: &[Vec2],
    acc: &mut Accumulator,
    out: &mut LidarScan,
) {
    let cfg = ctx.cfg;
    let mut seen = [Seen::NONE; MAX_DISCS];
    seen[0] = target;
    let mut n_seen = 1;
    for o in obstacles {
        let centre = o.centre_at(t_s);
        let w = ctx.agent_pos - centre;
        let c = w.norm_sq() - o.radius_m * o.radius_m;
        let distance_m = w.norm();
        if !(centre.is_finite() && o.radius_m > 0.0 && c > 0.0 && distance_m.is_finite()) {
            continue;
        }
        let ranges = ranges_of(w, distance_m, o.radius_m, cfg, ctx.n_beams, ctx.windowed);
        if ranges.iter().any(|&(lo, hi)| lo <= hi) {
            seen[n_seen] = Seen { w, c, ranges };
            n_seen += 1;
        }
    }
    let seen = &seen[..n_seen];
    // The union of every window, as disjoint ascending ranges.
    let mut all = [(1u32, 0u32); 3 * MAX_DISCS];
    let mut n_all = 0;
    for r in seen.iter().flat_map(|s| s.ranges) {
        if r.0 <= r.1 {
            all[n_all] = r;
            n_all += 1;
        }
    }
    let all = &mut all[..n_all];
    all.sort_unstable();
    let mut next = 0u32; // the first beam not cast yet
    for &(lo, hi) in all.iter() {
        for k in lo.max(next)..=hi {
            let d = directions[k as usize];
            let mut s = f64::INFINITY;
            let mut obstacle = false;
            for (i, disc) in seen.iter().enumerate() {
                if disc.holds(k) {
                    let h = disc.hit(d);
                    if h < s {
                        s = h;
                        obstacle = i > 0;
                    }
                }
            }
            acc.cast(cfg, ctx.noise, ctx.agent_id, ctx.tick, k, d, s, obstacle, out);
        }
        next = next.max(hi + 1);
    }
}

/// The direction of every beam of one azimuth step: [`Beams::direction`]`(k)` for
/// k < `n`, built once per thread and step (issue 12, sixth round).
///
/// A scan used to rotate its directions from a `sin_cos` anchor every [`BLOCK`] beams: up
/// to 31 rotations of four products and two sums in one chain before the window's first
/// beam, then one per beam, and a `sin_cos` for Δ's rotation itself. The directions are a
/// pure function of (Δ, k) ([`Beams`]: the same bits in any order of k), so a table made by
/// [`Beams::direction`] holds exactly the bits every scan computed, and a scan reads its
/// window's directions from it. The table lives in the thread's own storage, a fixed array
/// of [`MAX_SCAN_POINTS`] (the most beams a valid configuration has), so no scan allocates;
/// a scan with another Δ than the last rebuilds it (every agent of a scenario shares one Δ).
struct DirectionTable {
    /// `azimuth_step_rad`'s bits (0 before the first build: no valid Δ is +0.0).
    step_bits: u64,
    /// Beams N of that Δ.
    n: usize,
    directions: [Vec2; MAX_SCAN_POINTS],
}

thread_local! {
    static DIRECTIONS: std::cell::RefCell<DirectionTable> = const {
        std::cell::RefCell::new(DirectionTable { step_bits: 0, n: 0, directions: [Vec2::ZERO; MAX_SCAN_POINTS] })
    };
}

/// Runs `f` on the directions of beams 0..`n_beams` of `cfg`'s Δ (`n_beams` its
/// [`LidarConfig::validate`] count, ≤ [`MAX_SCAN_POINTS`]), from the thread's table
/// ([`DirectionTable`]), built first if it holds another Δ.
fn with_directions<T>(cfg: &LidarConfig, n_beams: usize, f: impl FnOnce(&[Vec2]) -> T) -> T {
    DIRECTIONS.with_borrow_mut(|table| {
        let bits = cfg.azimuth_step_rad.to_bits();
        if table.step_bits != bits || table.n != n_beams {
            let mut beams = Beams::new(cfg);
            for (k, d) in (0..n_beams as u32).zip(table.directions.iter_mut()) {
                *d = beams.direction(k);
            }
            (table.step_bits, table.n) = (bits, n_beams);
        }
        f(&table.directions[..n_beams])
    })
}

/// Beams whose noise one call of `KeyedNormal::fill` draws in the obstacle-free scan.
const NOISE_BLOCK: usize = 64;

/// Beams per block of [`Beams`]: the direction of a block's first beam comes from `sin_cos`,
/// the others from rotating it by Δ.
const BLOCK: u32 = 32;

/// The unit direction of every beam, a pure function of the beam index k (so the windowed
/// and the brute-force scan see the same bits for the same beam), at the cost of one
/// `sin_cos` per block of [`BLOCK`] beams instead of one per beam. Scans read these bits
/// from the thread's `DirectionTable`, which this builds.
///
/// Beam k = 32 b + m points along (cos, sin)(−π + 32 b Δ) rotated m times by Δ, one exact
/// angle-addition product at a time: (c, s) ← (c cos Δ − s sin Δ, s cos Δ + c sin Δ). At
/// most 31 rotations, each within about an ulp, put the direction within 1e-14 rad of
/// −π + kΔ (2e-12 m at 210 m), far below any lidar's resolution. Rust never contracts
/// these products into fused multiply–adds, so the bits are the same on every platform
/// whose `sin_cos` agrees.
struct Beams {
    step: Vec2,
    azimuth_step_rad: f64,
    /// The last beam returned and its direction.
    last: Option<(u32, Vec2)>,
}

impl Beams {
    fn new(cfg: &LidarConfig) -> Beams {
        Beams {
            step: Vec2::from_angle(cfg.azimuth_step_rad),
            azimuth_step_rad: cfg.azimuth_step_rad,
            last: None,
        }
    }

    /// The direction of beam `k`. Cheapest when called with ascending k.
    fn direction(&mut self, k: u32) -> Vec2 {
        let anchor = k - k % BLOCK;
        let (mut m, mut d) = match self.last {
            Some((j, d)) if j < k && j >= anchor => (j, d),
            _ => (anchor, Vec2::from_angle(-PI + f64::from(anchor) * self.azimuth_step_rad)),
        };
        while m < k {
            d = Vec2::new(d.x * self.step.x - d.y * self.step.y, d.y * self.step.x + d.x * self.step.y);
            m += 1;
        }
        self.last = Some((k, d));
        d
    }
}

/// The per-scan geometry every beam shares.
struct Geometry {
    /// w = p − p_B, m.
    agent_from_centre: Vec2,
    /// |w|² − R², m² (> 0: the agent is outside).
    c: f64,
    /// |w|, m.
    distance_m: f64,
    n_beams: usize,
}

fn begin(out: &mut LidarScan, agent_pos: Vec2) -> usize {
    let old_n = (out.n_points as usize).min(MAX_SCAN_POINTS);
    out.n_points = 0;
    if agent_pos.is_finite() {
        out.agent_position_m = agent_pos.to_array();
    }
    old_n
}

fn finish(
    out: &mut LidarScan,
    old_n: usize,
    result: Result<ScanStats, ScanError>,
) -> Result<ScanStats, ScanError> {
    let n = out.n_points as usize;
    if n < old_n {
        out.points_m[n..old_n].fill([0.0; 2]);
    }
    result
}

fn prepare(
    cfg: &LidarConfig,
    agent_pos: Vec2,
    target_centre: Vec2,
    radius_m: f64,
) -> Result<Geometry, ScanError> {
    let n_beams = cfg.validate()?;
    if !(agent_pos.is_finite() && target_centre.is_finite() && radius_m.is_finite()) {
        return Err(ScanError::NonFiniteInput);
    }
    if radius_m <= 0.0 {
        return Err(ScanError::BadRadius { radius_m });
    }
    let w = agent_pos - target_centre;
    let distance_m = w.norm();
    let c = w.norm_sq() - radius_m * radius_m;
    if !(c > 0.0 && distance_m.is_finite()) {
        return Err(ScanError::AgentInsideTarget { distance_m, radius_m });
    }
    Ok(Geometry { agent_from_centre: w, c, distance_m, n_beams })
}

/// The beam index ranges (inclusive, ascending, disjoint) that can hit: azimuths within
/// asin(R/ρ) of the line of sight ψ, widened by one beam on each side against rounding.
///
/// Beam k covers the azimuth −π + kΔ; the window [ψ − α, ψ + α] may cross ±π, so it is
/// tried shifted by −2π, 0 and +2π (in that order, which is ascending k). The ranges are
/// at least N − π/Δ − 4 beams apart, so they never overlap.
///
/// ψ and α come from [`coarse_atan2`] (issue 12, seventh round: libm's `atan2` and `asin`
/// were 1.7 % of a thesis-lidar campaign's profile for these two angles a scan), within
/// 2e-5 rad of the exact angles, α as atan(R / √(ρ² − R²)) (sin α = R/ρ, cos α = √(ρ² − R²)/ρ).
/// That is below 0.004 of a beam (Δ ≥ 2π / `MAX_SCAN_POINTS` = 5.8e-3 rad), and an
/// error δ < 1 − 1e-12 beam in the window's ends cannot drop a beam that hits: the first
/// beam that can hit, k ≥ (ψ − α + π)/Δ − 1e-12 (the directions' own error), lies above
/// ⌊(ψ − α + π)/Δ + δ⌋ − 1, and likewise at the upper end. So every beam that hits is cast,
/// with its own direction, root and keyed draw: the scan's points have the bits they have
/// with libm's angles (test `the_coarse_window_holds_every_beam_that_hits_and_is_libm_s_to_a_beam`;
/// the windowed and brute-force scans still agree bit for bit). Only where an end lies
/// within 0.004 beam of an integer may the window differ from libm's by one beam that
/// misses (`ScanStats::n_beams_cast`).
fn window(
    agent_from_centre: Vec2,
    distance_m: f64,
    radius_m: f64,
    step: f64,
    n_beams: usize,
) -> [(u32, u32); 3] {
    let toward = -agent_from_centre;
    let los = coarse_atan2(toward.y, toward.x);
    // √(ρ² − R²) ≥ 0 (the agent is outside the disc; rounding may give 0: α = π/2).
    let tangent_m = ((distance_m - radius_m) * (distance_m + radius_m)).max(0.0).sqrt();
    let half = coarse_atan2(radius_m, tangent_m);
    window_from(los, half, step, n_beams)
}

/// atan(z) for 0 ≤ z ≤ 1 within 1.2e-5 rad: Abramowitz & Stegun 4.4.49 (Hastings), the odd
/// polynomial of degree 9 whose error they bound by 1e-5 (1.15e-5 with its coefficients
/// rounded to seven places, measured on 2·10⁶ points).
#[inline]
fn coarse_atan_unit(z: f64) -> f64 {
    let t = z * z;
    z * (0.999_866_0 + t * (-0.330_299_5 + t * (0.180_141_0 + t * (-0.085_133_0 + t * 0.020_835_1))))
}

/// atan2(y, x) in [−π, π] within 2e-5 rad for finite (x, y) ≠ (0, 0) (by octant: the
/// quotient of the smaller by the larger magnitude, [`coarse_atan_unit`], then π/2 − a, π − a
/// and the sign; −0.0 counts as positive, so ψ = π where libm gives −π: the window's
/// shifts by ±2π make that the same beams).
#[inline]
fn coarse_atan2(y: f64, x: f64) -> f64 {
    let (ax, ay) = (x.abs(), y.abs());
    let a = if ay <= ax { coarse_atan_unit(ay / ax) } else { FRAC_PI_2 - coarse_atan_unit(ax / ay) };
    let a = if x < 0.0 { PI - a } else { a };
    if y < 0.0 { -a } else { a }
}

/// [`window`]'s ranges from the line of sight ψ (`los`) and the half-width α (`half`).
fn window_from(los: f64, half: f64, step: f64, n_beams: usize) -> [(u32, u32); 3] {
    let last = n_beams as f64 - 1.0;
    let mut ranges = [(1, 0); 3]; // (1, 0) is an empty range
    for (slot, shift) in ranges.iter_mut().zip([-TAU, 0.0, TAU]) {
        let lo = ((los - half + PI + shift) / step).floor() - 1.0;
        let hi = ((los + half + PI + shift) / step).ceil() + 1.0;
        let (lo, hi) = (lo.max(0.0), hi.min(last));
        if lo <= hi {
            *slot = (lo as u32, hi as u32);
        }
    }
    ranges
}

#[derive(Default)]
struct Accumulator {
    stats: ScanStats,
}

impl Accumulator {
    /// Beam k, whose true range to its nearest disc is `s` (∞: a miss), appends its point
    /// if it hits within max range.
    #[allow(clippy::too_many_arguments)]
    #[inline]
    fn cast(
        &mut self,
        cfg: &LidarConfig,
        noise: &KeyedNormal,
        agent_id: u32,
        tick: u64,
        k: u32,
        d: Vec2,
        s: f64,
        obstacle: bool,
        out: &mut LidarScan,
    ) {
        self.stats.n_beams_cast += 1;
        if s > cfg.max_range_m {
            return;
        }
        self.land(cfg, noise.sample(agent_id, tick, k), d, s, obstacle, out);
    }

    /// [`Accumulator::cast`] with the beam's keyed standard-normal draw `z` already made.
    #[inline]
    fn cast_with(&mut self, cfg: &LidarConfig, z: f64, d: Vec2, s: f64, obstacle: bool, out: &mut LidarScan) {
        self.stats.n_beams_cast += 1;
        if s > cfg.max_range_m {
            return;
        }
        self.land(cfg, z, d, s, obstacle, out);
    }

    /// A beam that hits at true range `s` with draw `z`: its noisy point, or a drop.
    #[inline]
    fn land(&mut self, cfg: &LidarConfig, z: f64, d: Vec2, s: f64, obstacle: bool, out: &mut LidarScan) {
        let noisy = s + cfg.range_noise_m * z;
        if !(noisy > 0.0 && noisy <= cfg.max_range_m) {
            self.stats.n_dropped_by_noise += 1;
        } else if self.push(d * noisy, out) {
            self.stats.n_obstacle_hits += usize::from(obstacle);
        }
    }

    /// Appends `p` if the scan has room; counts it dropped otherwise.
    #[inline]
    fn push(&mut self, p: Vec2, out: &mut LidarScan) -> bool {
        let n = self.stats.n_points;
        if n < MAX_SCAN_POINTS {
            out.points_m[n] = p.to_array();
            self.stats.n_points = n + 1;
            out.n_points = (n + 1) as u32;
            true
        } else {
            self.stats.n_dropped_full += 1;
            false
        }
    }

    /// The scan's false returns (module docs).
    fn clutter(
        &mut self,
        cfg: &LidarConfig,
        noise: &KeyedNormal,
        agent_id: u32,
        tick: u64,
        out: &mut LidarScan,
    ) {
        for j in 0..cfg.clutter_per_scan {
            let u_azimuth = noise.uniform(agent_id, tick, CLUTTER_KEY + 2 * j);
            let u_range = noise.uniform(agent_id, tick, CLUTTER_KEY + 2 * j + 1);
            let p = Vec2::from_angle(-PI + TAU * u_azimuth) * (u_range * cfg.max_range_m);
            if self.push(p, out) {
                self.stats.n_clutter += 1;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const R: f64 = 5.0;

    fn exact() -> LidarConfig {
        LidarConfig { range_noise_m: 0.0, ..LidarConfig::thesis(7) }
    }

    /// The beam index a point relative to the agent lies on.
    fn beam_of(cfg: &LidarConfig, p: [f64; 2]) -> u32 {
        let k = ((Vec2::from(p).angle() + PI) / cfg.azimuth_step_rad).round() as u32;
        k % cfg.validate().unwrap() as u32
    }

    fn both(cfg: &LidarConfig, agent: Vec2, centre: Vec2, r: f64) -> (LidarScan, LidarScan) {
        let (mut a, mut b) = (LidarScan::default(), LidarScan::default());
        let sa = scan(cfg, 2, 17, agent, centre, r, &mut a).unwrap();
        let sb = scan_all_beams(cfg, 2, 17, agent, centre, r, &mut b).unwrap();
        assert_eq!(sa.n_points, sb.n_points);
        assert_eq!(sa.n_dropped_by_noise, sb.n_dropped_by_noise);
        // The windowed scan casts the tangent window 2α/Δ, plus rounding out and one beam
        // of margin on each side (at most 5 beams), not all N.
        let half = (r / (centre - agent).norm()).asin();
        let in_view = (centre - agent).norm() - r <= cfg.max_range_m;
        let window = if in_view { (2.0 * half / cfg.azimuth_step_rad) as usize + 6 } else { 0 };
        assert!(sa.n_beams_cast <= window, "{sa:?} vs window {window}");
        assert_eq!(sb.n_beams_cast, 1083);
        (a, b)
    }

    fn assert_bit_identical(a: &LidarScan, b: &LidarScan) {
        assert_eq!(a.n_points, b.n_points);
        assert_eq!(a.agent_position_m, b.agent_position_m);
        for (p, q) in a.points().iter().zip(b.points()) {
            assert_eq!(p[0].to_bits(), q[0].to_bits());
            assert_eq!(p[1].to_bits(), q[1].to_bits());
        }
    }

    #[test]
    fn beam_directions_are_unit_vectors_within_1e_13_rad_of_their_azimuth_in_any_order() {
        let cfg = LidarConfig::thesis(0);
        let mut ascending = Beams::new(&cfg);
        let fresh = |k: u32| Beams::new(&cfg).direction(k);
        for k in 0..1083 {
            let d = ascending.direction(k);
            assert_eq!(d, fresh(k), "beam {k}: the direction depends on k alone");
            let want = Vec2::from_angle(cfg.azimuth_rad(k));
            assert!(d.cross(want).abs() < 1e-13 && (d.norm() - 1.0).abs() < 1e-14, "beam {k}: {d:?}");
        }
        // Going back, or skipping ahead, gives the same bits.
        assert_eq!(ascending.direction(5), fresh(5));
        assert_eq!(ascending.direction(700), fresh(700));
    }

    #[test]
    fn the_thread_s_direction_table_holds_the_bits_of_beams_direction_for_every_step() {
        // Built for one Δ, rebuilt for another and back: every entry is the rotation's bits.
        let one_degree = LidarConfig::from_degrees(1.0, 210.0, 0.0, 0).unwrap();
        for cfg in [LidarConfig::thesis(0), one_degree, LidarConfig::thesis(9)] {
            let n = cfg.validate().unwrap();
            let fresh = |k: u32| Beams::new(&cfg).direction(k);
            with_directions(&cfg, n, |dirs| {
                assert_eq!(dirs.len(), n);
                for (k, d) in (0..).zip(dirs) {
                    let want = fresh(k);
                    assert_eq!(
                        (d.x.to_bits(), d.y.to_bits()),
                        (want.x.to_bits(), want.y.to_bits()),
                        "beam {k}"
                    );
                }
            });
        }
    }

    /// The window as it was made with libm's angles (the reference of [`window`]).
    fn libm_window(w: Vec2, distance_m: f64, radius_m: f64, step: f64, n_beams: usize) -> [(u32, u32); 3] {
        window_from((-w).angle(), (radius_m / distance_m).min(1.0).asin(), step, n_beams)
    }

    #[test]
    fn the_coarse_atan2_is_within_2e_5_rad_of_libm_s_on_every_octant_and_axis() {
        let mut worst: f64 = 0.0;
        let mut dirs: Vec<(f64, f64)> = (0..200_000)
            .map(|k| {
                let a = -PI + TAU * f64::from(k) / 200_000.0;
                (a.sin(), a.cos())
            })
            .collect();
        dirs.extend([
            (0.0, 1.0),
            (1.0, 0.0),
            (0.0, -1.0),
            (-1.0, 0.0),
            (-0.0, 1.0),
            (1.0, 1.0),
            (-1.0, -1.0),
        ]);
        dirs.extend([(1e-300, 1.0), (1.0, 1e-300), (3.0e8, -2.0e8), (-7e-8, 5e-8)]);
        for (y, x) in dirs {
            let (got, want) = (coarse_atan2(y, x), y.atan2(x));
            assert!((-PI..=PI).contains(&got), "({y}, {x}): {got}");
            // Modulo 2π: ψ = π and −π are the same line of sight (−0.0 behind the agent).
            let d = (got - want).abs();
            worst = worst.max(d.min((d - TAU).abs()));
        }
        assert!(worst <= 2e-5, "{worst}");
    }

    #[test]
    fn the_coarse_window_holds_every_beam_that_hits_and_is_libm_s_to_a_beam() {
        let one_degree = LidarConfig::from_degrees(1.0, 210.0, 0.0, 0).unwrap();
        let (mut differing, mut cases) = (0, 0);
        for cfg in [exact(), one_degree] {
            let n = cfg.validate().unwrap();
            let step = cfg.azimuth_step_rad;
            with_directions(&cfg, n, |dirs| {
                for gap in [1e-12, 1e-9, 1e-6, 1e-3, 0.1, 1.0, 7.3, 40.0, 150.0, 204.9] {
                    // Lines of sight all round, the seam at ±π and the axes included.
                    for j in 0..=720 {
                        let bearing = -PI + TAU * f64::from(j) / 720.0 + 1e-3 * f64::from(j % 7);
                        let rho = R + gap;
                        let w = Vec2::from_angle(bearing) * rho;
                        let (distance_m, c) = (w.norm(), w.norm_sq() - R * R);
                        if c <= 0.0 {
                            continue;
                        }
                        let got = window(w, distance_m, R, step, n);
                        let want = libm_window(w, distance_m, R, step, n);
                        cases += 1;
                        // Every beam that hits is inside a range.
                        let seen = Seen { w, c, ranges: got };
                        for (k, d) in (0u32..).zip(dirs) {
                            if seen.hit(*d).is_finite() {
                                assert!(
                                    seen.holds(k),
                                    "gap {gap}, bearing {bearing}: beam {k} hits, {got:?}"
                                );
                            }
                        }
                        // Libm's window to a beam at each end (the same ranges but for a
                        // beam that misses).
                        let beams = |r: [(u32, u32); 3]| -> Vec<u32> {
                            r.iter().filter(|(lo, hi)| lo <= hi).flat_map(|&(lo, hi)| [lo, hi]).collect()
                        };
                        let (g, h) = (beams(got), beams(want));
                        if g != h {
                            differing += 1;
                            assert_eq!(g.len(), h.len(), "gap {gap}, bearing {bearing}: {got:?} {want:?}");
                            for (a, b) in g.iter().zip(&h) {
                                assert!(
                                    a.abs_diff(*b) <= 1,
                                    "gap {gap}, bearing {bearing}: {got:?} {want:?}"
                                );
                            }
                        }
                    }
                }
            });
        }
        // An end moves only when it lies within about 0.004 beam of an integer.
        assert!(differing * 50 < cases, "{differing} of {cases}");
    }

    #[test]
    fn the_unbranched_root_has_the_bits_of_the_branched_one_for_hits_and_misses() {
        let cfg = LidarConfig::thesis(3);
        let mut beams = Beams::new(&cfg);
        let (mut hits, mut misses) = (0, 0);
        for (w, radius) in
            [(Vec2::new(12.0, -3.0), 5.0), (Vec2::new(-40.0, 20.0), 2.5), (Vec2::new(0.3, 6.1), 6.0)]
        {
            let seen = Seen { w, c: w.norm_sq() - radius * radius, ranges: [(0, 1082), (1, 0), (1, 0)] };
            for k in 0..1083 {
                let d = beams.direction(k);
                let (a, b) = (seen.hit(d), seen.hit_unbranched(d));
                assert_eq!(a.to_bits(), b.to_bits(), "beam {k}");
                hits += usize::from(a.is_finite());
                misses += usize::from(a.is_infinite());
            }
        }
        assert!(hits > 0 && misses > 0);
    }

    #[test]
    fn the_thesis_step_gives_1083_beams() {
        assert_eq!(LidarConfig::thesis(0).validate(), Ok(1083));
        let cfg = LidarConfig::from_degrees(1.0, 210.0, 0.0, 0).unwrap();
        assert_eq!(cfg.validate(), Ok(360));
        assert!(LidarConfig::from_degrees(0.1, 210.0, 0.0, 0).is_err());
        assert!(LidarConfig::from_degrees(1.0, 210.0, -0.1, 0).is_err());
    }

    proptest! {
        #[test]
        fn windowed_and_brute_force_scans_give_bit_identical_points(
            ax in -300.0..300.0f64, ay in -300.0..300.0f64,
            // Half the cases put the line of sight within 0.2 rad of the ±π seam.
            los in prop_oneof![-PI..PI, (PI - 0.2)..(PI + 0.2)],
            gap in 0.001..230.0f64, r in 1.0..10.0f64,
            sigma in prop_oneof![Just(0.0), 0.0..0.3f64],
            seed in any::<u64>(),
        ) {
            let cfg = LidarConfig { range_noise_m: sigma, ..LidarConfig::thesis(seed) };
            let agent = Vec2::new(ax, ay);
            let centre = agent + Vec2::from_angle(los) * (r + gap);
            let (a, b) = both(&cfg, agent, centre, r);
            assert_bit_identical(&a, &b);
        }

        #[test]
        fn with_zero_noise_every_point_lies_on_the_circle(
            los in -PI..PI, gap in 0.001..205.0f64, r in 1.0..10.0f64,
        ) {
            let agent = Vec2::new(13.6, 13.6);
            let centre = agent + Vec2::from_angle(los) * (r + gap);
            let mut out = LidarScan::default();
            let stats = scan(&exact(), 1, 0, agent, centre, r, &mut out).unwrap();
            prop_assert_eq!(stats.n_points, out.n_points as usize);
            prop_assert!(out.n_points > 0 || 2.0 * (r / (r + gap)).asin() < 2.0 * exact().azimuth_step_rad);
            for p in out.points() {
                let on_circle = (agent + Vec2::from(*p) - centre).norm();
                prop_assert!((on_circle - r).abs() < 1e-9, "{} vs {}", on_circle, r);
            }
        }
    }

    #[test]
    fn a_window_across_the_seam_gives_ascending_beams_from_both_ends() {
        let cfg = LidarConfig::thesis(3);
        // The target straight along −x: the window straddles azimuth ±π.
        let (a, b) = both(&cfg, Vec2::ZERO, Vec2::new(-20.0, 0.0), R);
        assert_bit_identical(&a, &b);
        let beams: Vec<u32> = a.points().iter().map(|p| beam_of(&cfg, *p)).collect();
        assert!(beams.windows(2).all(|w| w[0] < w[1]), "{beams:?}");
        assert!(beams[0] < 50 && beams[beams.len() - 1] > 1030, "{beams:?}");
    }

    #[test]
    fn the_noise_on_each_point_is_the_keyed_draw_of_its_beam() {
        let cfg = LidarConfig { range_noise_m: 0.2, ..LidarConfig::thesis(99) };
        let (agent, centre) = (Vec2::new(1.0, -2.0), Vec2::new(40.0, 25.0));
        let (mut noisy, mut clean) = (LidarScan::default(), LidarScan::default());
        scan(&cfg, 4, 123, agent, centre, R, &mut noisy).unwrap();
        scan(&exact(), 4, 123, agent, centre, R, &mut clean).unwrap();
        assert_eq!(noisy.n_points, clean.n_points);
        for (p, q) in noisy.points().iter().zip(clean.points()) {
            let k = beam_of(&cfg, *q);
            let expected = 0.2 * keyed_standard_normal(99, 4, 123, k);
            let got = Vec2::from(*p).norm() - Vec2::from(*q).norm();
            assert!((got - expected).abs() < 1e-9, "beam {k}: {got} vs {expected}");
        }
    }

    #[test]
    fn a_target_beyond_max_range_gives_zero_points() {
        let mut out = LidarScan::default();
        let far = Vec2::new(THESIS_MAX_RANGE_M + R + 0.5, 0.0);
        let stats = scan(&exact(), 1, 0, Vec2::ZERO, far, R, &mut out).unwrap();
        assert_eq!((stats.n_points, out.n_points), (0, 0));
        let stats = scan_all_beams(&exact(), 1, 0, Vec2::ZERO, far, R, &mut out).unwrap();
        assert_eq!(stats.n_points, 0);
        // Just inside max range the nearest beam still returns.
        let near = Vec2::new(THESIS_MAX_RANGE_M + R - 0.5, 0.0);
        assert!(scan(&exact(), 1, 0, Vec2::ZERO, near, R, &mut out).unwrap().n_points > 0);
    }

    #[test]
    fn points_near_contact_approach_half_of_the_beams() {
        let mut out = LidarScan::default();
        let mut previous = 0;
        for gap in [1.0, 0.1, 1e-3, 1e-6] {
            let centre = Vec2::new(R + gap, 0.3);
            let stats = scan(&exact(), 1, 0, Vec2::new(0.0, 0.3), centre, R, &mut out).unwrap();
            // A window narrower than π holds at most floor(π/Δ) + 1 = 542 beams.
            assert!(stats.n_points >= previous && stats.n_points <= 542, "{stats:?}");
            previous = stats.n_points;
        }
        assert!(previous >= 535, "{previous}");
    }

    #[test]
    fn an_agent_inside_the_target_or_a_non_finite_input_gives_an_empty_scan() {
        let mut out = LidarScan::default();
        scan(&exact(), 1, 0, Vec2::ZERO, Vec2::new(20.0, 0.0), R, &mut out).unwrap();
        assert!(out.n_points > 0);
        let inside = scan(&exact(), 1, 0, Vec2::ZERO, Vec2::new(3.0, 0.0), R, &mut out);
        assert!(matches!(inside, Err(ScanError::AgentInsideTarget { .. })));
        assert_eq!(out.n_points, 0);
        assert!(out.points_m.iter().all(|p| *p == [0.0; 2]), "stale points zeroed");
        let nan = Vec2::new(f64::NAN, 0.0);
        let r = scan_all_beams(&exact(), 1, 0, nan, Vec2::new(20.0, 0.0), R, &mut out);
        assert_eq!(r, Err(ScanError::NonFiniteInput));
        let bad = LidarConfig { azimuth_step_rad: 0.0, ..exact() };
        let r = scan(&bad, 1, 0, Vec2::ZERO, Vec2::new(20.0, 0.0), R, &mut out);
        assert!(matches!(r, Err(ScanError::Config(_))));
        assert_eq!(out.n_points, 0);
    }

    #[test]
    fn the_same_inputs_give_the_same_bits() {
        let cfg = LidarConfig::thesis(5);
        let (mut a, mut b) = (LidarScan::default(), LidarScan::default());
        scan(&cfg, 3, 400, Vec2::new(13.6, 13.6), Vec2::new(150.0, 150.0), R, &mut a).unwrap();
        scan(&cfg, 3, 400, Vec2::new(13.6, 13.6), Vec2::new(150.0, 150.0), R, &mut b).unwrap();
        assert!(a.n_points > 0);
        assert_bit_identical(&a, &b);
        // A different tick draws different noise.
        scan(&cfg, 3, 401, Vec2::new(13.6, 13.6), Vec2::new(150.0, 150.0), R, &mut b).unwrap();
        assert_ne!(a.points()[0], b.points()[0]);
    }

    fn obstacle(x: f64, y: f64, r: f64) -> Obstacle {
        Obstacle { position_m: Vec2::new(x, y), velocity_mps: Vec2::ZERO, radius_m: r }
    }

    #[test]
    fn a_ray_returns_the_nearer_of_target_and_obstacle() {
        let cfg = exact();
        let agent = Vec2::ZERO;
        let target = Disc::new(Vec2::new(60.0, 0.0), R);
        // An obstacle of radius 2 halfway along the line of sight hides the target's middle.
        let obstacles = [obstacle(30.0, 0.0, 2.0)];
        let mut out = LidarScan::default();
        let stats = scan_world(&cfg, 1, 0, agent, target, &obstacles, 0.0, &mut out).unwrap();
        let (mut on_obstacle, mut on_target) = (0, 0);
        for p in out.points() {
            let q = agent + Vec2::from(*p);
            let d_o = (q - Vec2::new(30.0, 0.0)).norm() - 2.0;
            let d_t = (q - target.centre).norm() - R;
            if d_o.abs() < 1e-9 {
                on_obstacle += 1;
                // The obstacle's side faces the agent: nearer than the target along the beam.
                assert!(q.x < 30.0, "{q:?}");
            } else {
                assert!(d_t.abs() < 1e-9, "{q:?} is on neither disc");
                // A target point is never behind the obstacle: its beam misses the obstacle.
                let d = Vec2::from(*p) * (1.0 / Vec2::from(*p).norm());
                assert!(d.y.abs() > 2.0 / 30.0 - 1e-9, "{q:?}");
                on_target += 1;
            }
        }
        assert!(on_obstacle > 5 && on_target > 5, "{on_obstacle} / {on_target}");
        assert_eq!(stats.n_obstacle_hits, on_obstacle);
        // Moved out of the way at t = 10 s (velocity 3 m/s along y), it hides nothing.
        let moving = [Obstacle { velocity_mps: Vec2::new(0.0, 3.0), ..obstacles[0] }];
        let s2 = scan_world(&cfg, 1, 0, agent, target, &moving, 10.0, &mut out).unwrap();
        let alone = scan(&cfg, 1, 0, agent, target.centre, R, &mut LidarScan::default()).unwrap();
        assert!(s2.n_obstacle_hits > 0, "still seen, at (30, 30)");
        assert_eq!(s2.n_points - s2.n_obstacle_hits, alone.n_points);
    }

    #[test]
    fn an_obstacle_that_is_not_seen_leaves_the_points_of_the_empty_world_bit_for_bit() {
        let cfg = LidarConfig::thesis(11);
        let (agent, centre) = (Vec2::new(1.0, -2.0), Vec2::new(40.0, 25.0));
        let (mut a, mut b) = (LidarScan::default(), LidarScan::default());
        scan(&cfg, 3, 80, agent, centre, R, &mut a).unwrap();
        // Beyond max range (and one behind the agent, off every target beam).
        let obstacles = [obstacle(500.0, 0.0, 3.0), obstacle(-30.0, -30.0, 3.0)];
        let stats = scan_world(&cfg, 3, 80, agent, Disc::new(centre, R), &obstacles, 0.0, &mut b).unwrap();
        assert_eq!(stats.n_obstacle_hits, stats.n_points - a.n_points as usize);
        let target_points: Vec<[f64; 2]> = b
            .points()
            .iter()
            .copied()
            .filter(|p| (agent + Vec2::from(*p) - centre).norm() < R + 1.0)
            .collect();
        assert_eq!(target_points.len(), a.n_points as usize);
        for (p, q) in a.points().iter().zip(&target_points) {
            assert_eq!(p[0].to_bits(), q[0].to_bits());
            assert_eq!(p[1].to_bits(), q[1].to_bits());
        }
    }

    #[test]
    fn clutter_is_counted_bounded_and_keyed() {
        let cfg = LidarConfig { clutter_per_scan: 50, ..LidarConfig::thesis(21) };
        let (agent, centre) = (Vec2::new(3.0, 4.0), Vec2::new(80.0, 10.0));
        let run = |tick: u64, id: u32, seed: u64| {
            let mut out = LidarScan::default();
            let c = LidarConfig { seed, ..cfg };
            let stats = scan_world(&c, id, tick, agent, Disc::new(centre, R), &[], 0.0, &mut out).unwrap();
            (stats, out)
        };
        let (stats, a) = run(40, 2, 21);
        let plain =
            scan(&LidarConfig::thesis(21), 2, 40, agent, centre, R, &mut LidarScan::default()).unwrap();
        assert_eq!(stats.n_clutter, 50);
        assert_eq!(stats.n_points, plain.n_points + 50);
        let clutter = &a.points()[plain.n_points..];
        for p in clutter {
            let r = Vec2::from(*p).norm();
            assert!(r > 0.0 && r <= cfg.max_range_m, "{r}");
        }
        // Spread over the field: every quadrant and both halves of the range get some.
        let quadrants = |s: &[[f64; 2]]| {
            let mut q = [0; 4];
            for p in s {
                q[usize::from(p[0] < 0.0) + 2 * usize::from(p[1] < 0.0)] += 1;
            }
            q
        };
        assert!(quadrants(clutter).iter().all(|&n| n >= 4), "{:?}", quadrants(clutter));
        let far = clutter.iter().filter(|p| Vec2::from(**p).norm() > 105.0).count();
        assert!((10..=40).contains(&far), "{far}");
        // Same key, same bits; another tick, agent or seed, other points.
        let (_, again) = run(40, 2, 21);
        assert_eq!(a.points(), again.points());
        for (tick, id, seed) in [(41, 2, 21), (40, 3, 21), (40, 2, 22)] {
            let (_, other) = run(tick, id, seed);
            let other_clutter = &other.points()[other.n_points as usize - 50..];
            assert!(clutter.iter().zip(other_clutter).all(|(p, q)| p != q), "{tick} {id} {seed}");
        }
        // A full scan drops the rest and counts them.
        let near = LidarConfig { clutter_per_scan: 1083, range_noise_m: 0.0, ..cfg };
        let mut out = LidarScan::default();
        let s = scan_world(
            &near,
            1,
            0,
            Vec2::new(0.0, 0.3),
            Disc::new(Vec2::new(R + 1e-6, 0.3), R),
            &[],
            0.0,
            &mut out,
        )
        .unwrap();
        assert_eq!(s.n_points, MAX_SCAN_POINTS);
        assert_eq!(s.n_clutter + s.n_dropped_full, 1083);
        assert!(LidarConfig { clutter_per_scan: 1084, ..cfg }.validate().is_err());
    }

    proptest! {
        #[test]
        fn windowed_and_brute_force_world_scans_give_bit_identical_points(
            ax in -100.0..100.0f64, ay in -100.0..100.0f64,
            los in -PI..PI, gap in 1.0..150.0f64,
            obstacles in proptest::collection::vec((-PI..PI, 3.0..160.0f64, 0.5..6.0f64), 0..5),
            seed in any::<u64>(),
        ) {
            let cfg = LidarConfig { clutter_per_scan: 7, ..LidarConfig::thesis(seed) };
            let agent = Vec2::new(ax, ay);
            let centre = agent + Vec2::from_angle(los) * (R + gap);
            let obstacles: Vec<Obstacle> = obstacles
                .iter()
                .map(|&(a, d, r)| {
                    let c = agent + Vec2::from_angle(a) * (d + r);
                    Obstacle { position_m: c, velocity_mps: Vec2::ZERO, radius_m: r }
                })
                .collect();
            let (mut a, mut b) = (LidarScan::default(), LidarScan::default());
            let target = Disc::new(centre, R);
            let sa = scan_world(&cfg, 2, 9, agent, target, &obstacles, 0.0, &mut a);
            let sb = scan_world_all_beams(&cfg, 2, 9, agent, target, &obstacles, 0.0, &mut b);
            prop_assert_eq!(sa.map(|s| (s.n_points, s.n_obstacle_hits)), sb.map(|s| (s.n_points, s.n_obstacle_hits)));
            assert_bit_identical(&a, &b);
        }
    }
}
