//! The structured solve of large formations (n ≥ [`BLOCKS_FROM`]) in eight blocks side by
//! side: the chain-with-braces cut into [`LANES`] blocks of consecutive agents, the blocks
//! factored at once, block b in lane b of every vector (module documentation of
//! [`super`]: the same banded QR of the row-normalised Aᵀ, in more pieces).
//!
//! # Why eight blocks
//!
//! The two-half factorisation (`lanes`) is held by its instructions per column, not by its
//! chain of dependent operations: at n = 1024 it was ≈ 30 % of a guidance step. With the
//! link block cut into eight pieces, each pass of the loop does one column of all eight,
//! and with the pieces interleaved in memory (entry k of column c of block b at
//! `band[c][k].0[b]`) one 64-byte load or store moves that entry of all eight: a machine
//! with AVX-512 runs each step of the loop in one instruction per operation for the eight
//! blocks, where the two halves took one for two. The forward substitution and the back
//! pass run in the same lanes (for two halves they did not pay: their loads from two
//! arrays into one register cost what the halved arithmetic saved; here the layout makes
//! every load one instruction).
//!
//! # The cuts
//!
//! Block b holds agents `start[b]` … `start[b + 1] − 1` (sizes differing by at most one).
//! Exactly three links cross each of the seven cuts, (e−2, e), (e−1, e), (e−1, e+1) for a
//! cut before agent e, as for the two halves. Every block is numbered forwards:
//! - the separators of its right cut touch its last rows: they continue its band, columns
//!   own … own + 2 of its window storage (as the halves keep theirs), updated by the same
//!   reflectors, and only the last few reach them;
//! - the separators of its left cut touch its first rows (agents e, e + 1): the block's
//!   reflectors fill them in over all its rows, so they are kept as dense columns beside
//!   the cone and the open end (`dense`, [sep₀, sep₁, sep₂, cone, open end] row by row),
//!   and each reflector updates all five.
//!
//! A block one agent short of the others gets one dummy agent in front: two unit columns on
//! two rows of their own (R_kk = −1, nothing else touched; their right sides are 0 and
//! their rows are dropped from U), so every lane runs the same loop. They are left out of
//! the rank test.
//!
//! The blocks' leftover rows (3 each, 24) and the 21 separators, cone and open end (23
//! columns) form the final dense stage, a 24 × 23 Householder QR, as the halves' 6 × 5.
//!
//! # Bits
//!
//! A lane vector is a plain `[f64; 8]` whose operations are written lane by lane (IEEE 754
//! operations, never fused), so the code is the same computation whatever it is compiled
//! for: the loops are compiled twice more, for AVX-512 and for AVX2, and the widest the CPU
//! has is taken at run time (`is_x86_feature_detected!`), with the same bits on every
//! machine (a test compares the AVX-512 build with the portable one where the CPU has
//! both). Against the two-half path the solution differs by rounding (another order of the
//! same factorisation); the property tests compare it with the SVD and with the halves.

use super::{
    BorderedSystem, DIAG, LEFTOVER, Lanes, REFINE_ABOVE, REFLECTOR, SEPARATORS, WINDOW, accept, apply_lanes,
    border_scales, dense_reflector, house_lanes, link_window, pair_dot, residual_norms,
};
use crate::guidance::solver::{RELATIVE_CUTOFF, SolveError};
use core::ops::{Add, Mul, Sub};

/// Blocks factored side by side: the lanes of a [`V`].
pub(super) const LANES: usize = 8;
/// Formations of at least this many agents take the eight blocks (at least 16 agents a
/// block); below, the two halves.
pub const BLOCKS_FROM: usize = 128;
/// Cuts between the blocks.
const CUTS: usize = LANES - 1;
/// Dense columns of a block: its left cut's three separators, the cone, the open end.
const DENSE: usize = SEPARATORS + 2;
/// Index of the cone and of the open end among the dense columns.
const CONE: usize = SEPARATORS;
const OPEN: usize = SEPARATORS + 1;
/// The final dense stage: every block's leftover rows; every cut's separators, the cone and
/// the open end.
const FIN_ROWS: usize = LANES * LEFTOVER;
const FIN_COLS: usize = CUTS * SEPARATORS + 2;

/// One f64 per block, lane b for block b: each operation lane by lane (compiled to one
/// packed instruction where the target has them).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
#[repr(C, align(64))]
struct V([f64; LANES]);

impl V {
    const ZERO: V = V([0.0; LANES]);

    #[inline(always)]
    fn splat(v: f64) -> V {
        V([v; LANES])
    }
    #[inline(always)]
    fn each(self, f: impl Fn(f64) -> f64) -> V {
        V(core::array::from_fn(|k| f(self.0[k])))
    }
    #[inline(always)]
    fn each2(self, o: V, f: impl Fn(f64, f64) -> f64) -> V {
        V(core::array::from_fn(|k| f(self.0[k], o.0[k])))
    }
}

impl Lanes for V {
    #[inline(always)]
    fn sqrt(self) -> V {
        self.each(f64::sqrt)
    }
    /// −self where `x` ≥ 0 (false for a NaN), self elsewhere: `house5`'s β.
    #[inline(always)]
    fn negated_where_nonneg(self, x: V) -> V {
        self.each2(x, |v, x| if x >= 0.0 { -v } else { v })
    }
    /// 1 / self where self ≠ 0 (true for a NaN), 0 elsewhere: `house5`'s d.
    #[inline(always)]
    fn recip_or_zero(self) -> V {
        self.each(|v| if v != 0.0 { 1.0 / v } else { 0.0 })
    }
}

impl Add for V {
    type Output = V;
    #[inline(always)]
    fn add(self, o: V) -> V {
        self.each2(o, |a, b| a + b)
    }
}
impl Sub for V {
    type Output = V;
    #[inline(always)]
    fn sub(self, o: V) -> V {
        self.each2(o, |a, b| a - b)
    }
}
impl Mul for V {
    type Output = V;
    #[inline(always)]
    fn mul(self, o: V) -> V {
        self.each2(o, |a, b| a * b)
    }
}

/// The buffers of the eight-block solve, reused from step to step.
#[derive(Debug, Clone, Default)]
pub(super) struct Blocks {
    /// A, agents per block with the dummy (the largest block's size).
    agents: usize,
    /// 2A − 3, the link columns of a block.
    own: usize,
    /// First agent of each block; `start[LANES]` = n.
    start: [usize; LANES + 1],
    /// Dummy agents in front of each block (0 or 1).
    pad: [usize; LANES],
    /// Each agent's block and local (padded) index.
    place: Vec<(u32, u32)>,
    /// The blocks' columns as windows of rows c − 5 … c + 4 (as `Half::band`): own links,
    /// the right cut's three separators, 5 zero columns.
    band: Vec<[V; WINDOW]>,
    /// (u₀, d) of each reflector.
    refl: Vec<[V; 2]>,
    /// 1 / R_kk.
    inv_diag: Vec<V>,
    /// The dense columns, each over 2A rows + 5 of padding.
    dense: [Vec<V>; DENSE],
    /// G_{c,k} (`Half::overlap`).
    overlap: Vec<[V; 4]>,
    /// The multipliers of the back pass.
    f: Vec<V>,
    /// 5 zeros, z and the leftover rows (then U's rows of each block), 5 zeros.
    w: Vec<V>,
    /// Normalised right sides of the own columns (0 for the dummies).
    rhs: Vec<V>,
    /// Normalised right sides of the final stage's columns.
    fin_rhs: [f64; FIN_COLS],
    /// The dense columns times z over the own rows (the forward substitution's by-product).
    dense_dot: [V; DENSE],
    /// The final stage, column by column; after its QR, R₂ and the reflectors' tails.
    fin: [[f64; FIN_ROWS]; FIN_COLS],
    fin_refl: [[f64; 2]; FIN_COLS],
    /// The slot of each link (graph order): c · LANES + b for own column c of block b,
    /// then `own · LANES + 3 t + s` for separator s of cut t.
    slot: Vec<usize>,
    /// Which link holds each slot (`usize::MAX`: none yet; `DUMMY`: a dummy column).
    owner: Vec<usize>,
    /// A refinement's correction, 2n.
    corr: Vec<f64>,
    /// Take the portable loops even where the CPU has wider vectors (tests).
    pub(super) portable: bool,
}

/// `Blocks::owner` of a dummy column's slot.
const DUMMY: usize = usize::MAX - 1;

impl Blocks {
    /// Sizes the blocks for n agents and clears what the assembly does not write.
    fn reset(&mut self, n: usize) {
        let (q, r) = (n / LANES, n % LANES);
        let agents = q + usize::from(r > 0);
        let own = 2 * agents - 3;
        (self.agents, self.own) = (agents, own);
        self.place.clear();
        for b in 0..LANES {
            let size = q + usize::from(b < r);
            self.start[b + 1] = self.start[b] + size;
            self.pad[b] = agents - size;
            self.place.extend((0..size).map(|l| (b as u32, (l + self.pad[b]) as u32)));
        }
        self.band.resize(own + SEPARATORS + REFLECTOR, [V::ZERO; WINDOW]);
        self.band[own..].fill([V::ZERO; WINDOW]);
        self.refl.resize(own, [V::ZERO; 2]);
        self.inv_diag.resize(own, V::ZERO);
        self.overlap.resize(own, [V::ZERO; 4]);
        self.f.resize(own + REFLECTOR, V::ZERO);
        for col in &mut self.dense {
            col.clear();
            col.resize(2 * agents + REFLECTOR, V::ZERO);
        }
        self.w.clear();
        self.w.resize(REFLECTOR + 2 * agents + REFLECTOR, V::ZERO);
        self.rhs.resize(own, V::ZERO);
    }

    /// Block of `agent` and its row pair in the block's local (padded) numbering.
    #[inline]
    fn locate(&self, agent: usize) -> (usize, usize) {
        let (b, l) = self.place[agent];
        (b as usize, l as usize)
    }
}

/// [`super::solve_structured`] for n ≥ [`BLOCKS_FROM`], after its first checks: the link
/// rows' `norm2` and `inv` (graph order), whether they are all finite, the cone's Σ v².
pub(super) fn solve(
    sys: &BorderedSystem,
    bl: &mut Blocks,
    norm2: &[f64],
    inv: &[f64],
    links_finite: bool,
    cone2: f64,
    u: &mut Vec<f64>,
) -> Result<(), SolveError> {
    let n = sys.n_agents();
    let links = sys.links.len();
    let rows = links + 2;
    let fail =
        |sys: &BorderedSystem, e: SolveError| Err(if sys.all_finite() { e } else { SolveError::NonFinite });
    bl.reset(n);
    let own = bl.own;
    bl.slot.clear();
    bl.slot.resize(links, usize::MAX);
    // The links in `RigidGraph::chain_with_braces`'s order (every link where that order puts
    // it, checked as it is read) take one pass; any other order, or a link that is not
    // banded or has a zero row, the general assignment, which reports the first bad link.
    if !(ordered_separators(sys, bl, norm2, inv) && own_columns::<true>(sys, bl, norm2, inv)) {
        assign_slots(sys, bl, norm2, inv).or_else(|e| fail(sys, e))?;
        own_columns::<false>(sys, bl, norm2, inv);
    }
    let (cone_inv, open_inv) = border_scales(sys, links_finite, cone2)?;
    bl.fin_rhs[FIN_COLS - 2] = sys.cone_rhs * cone_inv;
    bl.fin_rhs[FIN_COLS - 1] = sys.open_end.rhs * open_inv;
    // The cone's column row by row, all eight lanes at once (a dummy's rows 0).
    let (start, pad) = (bl.start, bl.pad);
    for (r, row) in bl.dense[CONE][..2 * bl.agents].iter_mut().enumerate() {
        *row = V(core::array::from_fn(|b| {
            if r < 2 * pad[b] { 0.0 } else { sys.cone[2 * start[b] + r - 2 * pad[b]] * cone_inv }
        }));
    }
    let o = &sys.open_end;
    for (agent, coef) in [(o.i, o.coef_i), (o.j, o.coef_j)] {
        let (b, l) = bl.locate(agent);
        bl.dense[OPEN][2 * l].0[b] += coef[0] * open_inv;
        bl.dense[OPEN][2 * l + 1].0[b] += coef[1] * open_inv;
    }
    factor(bl);
    // The final stage: the blocks' leftover rows of the separators, cone and open end.
    bl.fin = [[0.0; FIN_ROWS]; FIN_COLS];
    for b in 0..LANES {
        for k in 0..LEFTOVER {
            let row = LEFTOVER * b + k;
            for s in 0..SEPARATORS {
                if b < CUTS {
                    bl.fin[SEPARATORS * b + s][row] = bl.band[own + s][DIAG + k - s].0[b];
                }
                if b > 0 {
                    bl.fin[SEPARATORS * (b - 1) + s][row] = bl.dense[s][own + k].0[b];
                }
            }
            bl.fin[FIN_COLS - 2][row] = bl.dense[CONE][own + k].0[b];
            bl.fin[FIN_COLS - 1][row] = bl.dense[OPEN][own + k].0[b];
        }
    }
    let (f_min, f_max) = final_qr(&mut bl.fin, &mut bl.fin_refl);
    // Rank test on R's diagonal, the dummies (columns 0 and 1 of a short block) left out:
    // the extremes of columns 2 … own − 1 lane by lane, then those of columns 0 and 1.
    let (pad, band) = (bl.pad, &bl.band[..own]);
    let (lo, hi) = band[2..].iter().fold((V::splat(f_min), V::splat(f_max)), |(lo, hi), col| {
        let d = col[DIAG].each(f64::abs);
        (lo.each2(d, f64::min), hi.each2(d, f64::max))
    });
    let early = (0..2).flat_map(|c| (0..LANES).filter(move |&b| c >= 2 * pad[b]).map(move |b| (c, b)));
    let (mut d_min, mut d_max) =
        (lo.0.iter().fold(f64::INFINITY, |a, &b| a.min(b)), hi.0.iter().fold(0.0f64, |a, &b| a.max(b)));
    for (c, b) in early.clone() {
        let d = band[c][DIAG].0[b].abs();
        (d_min, d_max) = (d_min.min(d), d_max.max(d));
    }
    if d_max.is_nan() || d_min.is_nan() {
        return Err(SolveError::NonFinite);
    }
    let cutoff = RELATIVE_CUTOFF * d_max;
    if d_min <= cutoff {
        let above = |d: f64| usize::from(d.abs() > cutoff);
        let rank = band[2..].iter().flat_map(|col| col[DIAG].0).map(above).sum::<usize>()
            + early.map(|(c, b)| above(band[c][DIAG].0[b])).sum::<usize>()
            + (0..FIN_COLS).map(|j| above(bl.fin[j][j])).sum::<usize>();
        return Err(SolveError::RankDeficient { rank, rows, sigma_ratio: d_min / d_max });
    }
    substitute(bl);
    gather(bl, u);
    let (mut res2, y2) = residual_norms(sys, u, false);
    // Iterative refinement with the same factors, as the halves do.
    if res2 > REFINE_ABOVE * REFINE_ABOVE * y2 {
        for ((p, &slot), &inv) in sys.links.iter().zip(&bl.slot).zip(inv) {
            let r = (p.rhs - pair_dot(p, u)) * inv;
            if slot < own * LANES {
                bl.rhs[slot / LANES].0[slot % LANES] = r;
            } else {
                bl.fin_rhs[slot - own * LANES] = r;
            }
        }
        let cone = sys.cone_rhs - sys.cone.iter().zip(u.iter()).map(|(a, b)| a * b).sum::<f64>();
        bl.fin_rhs[FIN_COLS - 2] = cone * cone_inv;
        bl.fin_rhs[FIN_COLS - 1] = (sys.open_end.rhs - pair_dot(&sys.open_end, u)) * open_inv;
        substitute(bl);
        let mut corr = std::mem::take(&mut bl.corr);
        gather(bl, &mut corr);
        u.iter_mut().zip(&corr).for_each(|(ui, di)| *ui += di);
        bl.corr = corr;
        res2 = residual_norms(sys, u, false).0;
    }
    accept(res2, y2, u)
}

/// Link `e` (over agents i < j) as separator s of the cut after block `bi`: its band part
/// (agent i's rows) in block bi's column own + s, its part in block bi + 1 (agent j's
/// rows, local index lj) in that block's dense column s.
fn put_separator(
    sys: &BorderedSystem,
    bl: &mut Blocks,
    inv: &[f64],
    e: usize,
    bi: usize,
    s: usize,
    lj: usize,
) {
    let p = &sys.links[e];
    let (ci, cj) = if p.i < p.j { (p.coef_i, p.coef_j) } else { (p.coef_j, p.coef_i) };
    let (inv, c) = (inv[e], bl.own + s);
    let delta = 1 + c % 2;
    for (v, x) in bl.band[c].iter_mut().zip(link_window(delta, ci, [0.0; 2], inv)) {
        v.0[bi] = x;
    }
    bl.dense[s][2 * lj].0[bi + 1] = cj[0] * inv;
    bl.dense[s][2 * lj + 1].0[bi + 1] = cj[1] * inv;
    bl.fin_rhs[SEPARATORS * bi + s] = p.rhs * inv;
    bl.slot[e] = bl.own * LANES + SEPARATORS * bi + s;
}

/// The separators placed where the graph order puts them (the three links across the cut
/// before agent E are (E−2, E), (E−1, E), (E−1, E+1): links n − 1 + E − 2, E − 1 and
/// n − 1 + E − 1); false if a link is not there or has a zero row.
fn ordered_separators(sys: &BorderedSystem, bl: &mut Blocks, norm2: &[f64], inv: &[f64]) -> bool {
    let n = sys.n_agents();
    for t in 0..CUTS {
        let e0 = bl.start[t + 1];
        let lj = bl.pad[t + 1];
        for (s, (i, j, e)) in
            [(e0 - 2, e0, n - 1 + e0 - 2), (e0 - 1, e0, e0 - 1), (e0 - 1, e0 + 1, n - 1 + e0 - 1)]
                .into_iter()
                .enumerate()
        {
            let p = &sys.links[e];
            if (p.i.min(p.j), p.i.max(p.j)) != (i, j) || norm2[e] <= f64::MIN_POSITIVE {
                return false;
            }
            put_separator(sys, bl, inv, e, t, s, lj + j - e0);
        }
    }
    true
}

/// Each link's slot for links in any order (`Blocks::slot`, `Blocks::owner`), checked to be
/// free; the separators placed. The first link that is not banded (or in a slot already
/// taken) or has a zero row is the error, in link order, as the halves report it.
fn assign_slots(sys: &BorderedSystem, bl: &mut Blocks, norm2: &[f64], inv: &[f64]) -> Result<(), SolveError> {
    let (n, own) = (sys.n_agents(), bl.own);
    bl.owner.clear();
    bl.owner.resize(own * LANES + CUTS * SEPARATORS, usize::MAX);
    // The dummies: columns 0 and 1 of a short block.
    for b in 0..LANES {
        for c in 0..2 * bl.pad[b] {
            bl.owner[c * LANES + b] = DUMMY;
        }
    }
    // The separators placed by a failed ordered pass are placed again below.
    for (e, p) in sys.links.iter().enumerate() {
        let (i, j) = (p.i.min(p.j), p.i.max(p.j));
        let delta = j - i;
        if j >= n || !(delta == 1 || delta == 2) {
            return Err(SolveError::NotBanded { row: 1 + e });
        }
        if norm2[e] <= f64::MIN_POSITIVE {
            return Err(SolveError::ZeroRow { row: 1 + e });
        }
        let ((bi, li), (bj, lj)) = (bl.locate(i), bl.locate(j));
        let c = 2 * li + delta - 1;
        let slot = if bi == bj {
            c * LANES + bi
        } else {
            if bj != bi + 1 || c < own || c >= own + SEPARATORS {
                return Err(SolveError::NotBanded { row: 1 + e });
            }
            own * LANES + SEPARATORS * bi + (c - own)
        };
        if bl.owner[slot] != usize::MAX {
            return Err(SolveError::NotBanded { row: 1 + e });
        }
        bl.owner[slot] = e;
        if bi != bj {
            put_separator(sys, bl, inv, e, bi, c - own, lj);
        } else {
            bl.slot[e] = slot;
        }
    }
    Ok(())
}

/// The own columns' windows (`link_window`, as the halves') and right sides, all eight
/// lanes of an entry built aside and stored at once (one 64-byte store each, where a lane
/// at a time made eight partial writes of every line of the band). The link of column c
/// in block b: with `ORDERED`, where the graph order puts it (the chain link or the brace
/// of agent start[b] + c/2 − pad[b], links i and n − 1 + i), checked — false at the first
/// that is not there or has a zero row; otherwise from `Blocks::owner` (every slot taken:
/// 2n − 3 links in slots of their own, and 2n − 3 slots).
#[inline(always)]
fn own_columns<const ORDERED: bool>(
    sys: &BorderedSystem,
    bl: &mut Blocks,
    norm2: &[f64],
    inv: &[f64],
) -> bool {
    let n = sys.n_agents();
    for c in 0..bl.own {
        // The column's parity is its links' kind in every lane (c = 2 l + δ − 1): a chain
        // link's rows 2l … 2l + 3 at window entries DIAG … DIAG + 3, a brace's rows 2l,
        // 2l + 1 and 2l + 4, 2l + 5 at DIAG − 1, DIAG and DIAG + 3, DIAG + 4
        // (`link_window`'s non-zeros, the same values).
        let delta = 1 + c % 2;
        let at = if delta == 1 {
            [DIAG, DIAG + 1, DIAG + 2, DIAG + 3]
        } else {
            [DIAG - 1, DIAG, DIAG + 3, DIAG + 4]
        };
        // The window cleared whole, then each lane's entries stored into it in place (a
        // window built aside and loaded whole would wait on eight narrow stores per entry).
        let col = &mut bl.band[c];
        *col = [V::ZERO; WINDOW];
        for b in 0..LANES {
            let e = if !ORDERED {
                bl.owner[c * LANES + b]
            } else if c < 2 * bl.pad[b] {
                DUMMY
            } else {
                let i = bl.start[b] + c / 2 - bl.pad[b];
                let e = if delta == 1 { i } else { n - 1 + i };
                let p = &sys.links[e];
                if (p.i.min(p.j), p.i.max(p.j)) != (i, i + delta) || norm2[e] <= f64::MIN_POSITIVE {
                    return false;
                }
                bl.slot[e] = c * LANES + b;
                e
            };
            if e == DUMMY {
                col[DIAG].0[b] = 1.0;
                bl.rhs[c].0[b] = 0.0;
                continue;
            }
            let p = &sys.links[e];
            let (ci, cj) = if p.i < p.j { (p.coef_i, p.coef_j) } else { (p.coef_j, p.coef_i) };
            let inv = inv[e];
            for (&k, x) in at.iter().zip([ci[0], ci[1], cj[0], cj[1]]) {
                col[k].0[b] = x * inv;
            }
            bl.rhs[c].0[b] = p.rhs * inv;
        }
    }
    true
}

/// Each block's rows of w (its part of U) into U's order.
fn gather(bl: &Blocks, out: &mut Vec<f64>) {
    let n = bl.start[LANES];
    out.clear();
    out.resize(2 * n, 0.0);
    for b in 0..LANES {
        let (first, pad) = (2 * bl.start[b], 2 * bl.pad[b]);
        let len = 2 * bl.start[b + 1] - first;
        for (o, v) in out[first..first + len].iter_mut().zip(&bl.w[REFLECTOR + pad..REFLECTOR + pad + len]) {
            *o = v.0[b];
        }
    }
}

/// w = Q R⁻ᵀ rhs: the forward substitution in the lanes, the final stage, the back pass in
/// the lanes.
fn substitute(bl: &mut Blocks) {
    forward(bl);
    let z = final_stage(bl);
    let own = bl.own;
    for b in 0..LANES {
        for k in 0..LEFTOVER {
            bl.w[REFLECTOR + own + k].0[b] = z[LEFTOVER * b + k];
        }
    }
    back(bl);
}

/// The last row that column j of the final stage can have a non-zero in, from the
/// reflectors' point of view: separator s of cut t lives in the leftover rows of blocks t
/// and t + 1, rows 3t … 3t + 5, and stays there (the reflectors before it act on rows up to
/// 3t + 5 at most: those of cut t − 1 reach 3t + 2, those of cut t itself 3t + 5); the cone
/// and the open end are dense.
#[inline(always)]
fn final_last_row(j: usize) -> usize {
    if j < CUTS * SEPARATORS { LEFTOVER * (j / SEPARATORS) + 2 * LEFTOVER - 1 } else { FIN_ROWS - 1 }
}

/// The columns a reflector of column j reaches: its own cut's later separators and the
/// next cut's (which start in row 3t + 3, inside its rows), then the cone and the open end;
/// a cut two on starts below its last row.
#[inline(always)]
fn final_reach(j: usize) -> impl Iterator<Item = usize> {
    let seps = if j < CUTS * SEPARATORS {
        j + 1..(SEPARATORS * (j / SEPARATORS + 2)).min(CUTS * SEPARATORS)
    } else {
        0..0
    };
    seps.chain((CUTS * SEPARATORS..FIN_COLS).filter(move |&k| k > j))
}

/// Householder QR of the final stage (`super::householder_qr`'s steps), each reflector on
/// its rows j … [`final_last_row`] and the columns of [`final_reach`] only: the separators
/// make the 24 × 23 matrix a band with two dense columns, and the skipped entries are zeros
/// (a dense QR of it was ≈ 4 % of the step at n = 1024). Returns the extremes of |R_kk|.
fn final_qr(fin: &mut [[f64; FIN_ROWS]; FIN_COLS], fin_refl: &mut [[f64; 2]; FIN_COLS]) -> (f64, f64) {
    let (mut d_min, mut d_max) = (f64::INFINITY, 0.0f64);
    for j in 0..FIN_COLS {
        let last = final_last_row(j);
        let (beta, u0, d) = dense_reflector(&fin[j][j..=last]);
        fin_refl[j] = [u0, d];
        fin[j][j] = beta;
        (d_min, d_max) = (d_min.min(beta.abs()), d_max.max(beta.abs()));
        let tail: [f64; 2 * LEFTOVER] =
            core::array::from_fn(|k| if j + 1 + k <= last { fin[j][j + 1 + k] } else { 0.0 });
        for k in final_reach(j) {
            let y = &mut fin[k];
            let width = last - j;
            let dot = tail[..width].iter().zip(&y[j + 1..=last]).map(|(a, b)| a * b).sum::<f64>();
            let f = d * (u0 * y[j] + dot);
            y[j] += f * u0;
            y[j + 1..=last].iter_mut().zip(&tail[..width]).for_each(|(yi, ui)| *yi += f * ui);
        }
    }
    (d_min, d_max)
}

/// The final stage's rows of Rᵀ z = rhs (each column's R entries in the blocks' own rows,
/// then R₂ᵀ), then its reflectors on [z; 0]; returns the blocks' leftover rows.
fn final_stage(bl: &Blocks) -> [f64; FIN_ROWS] {
    let own = bl.own;
    let mut z = [0.0; FIN_ROWS];
    for j in 0..FIN_COLS {
        let mut s = bl.fin_rhs[j];
        if j < CUTS * SEPARATORS {
            // Separator s of cut t: block t's band column (its window's rows above the
            // leftover ones), block t + 1's dense column s.
            let (t, sep) = (j / SEPARATORS, j % SEPARATORS);
            let c = own + sep;
            let band: f64 = (0..DIAG - sep).map(|i| bl.band[c][i].0[t] * bl.w[c + i].0[t]).sum();
            s -= band + bl.dense_dot[sep].0[t + 1];
        } else {
            let d = if j == FIN_COLS - 2 { CONE } else { OPEN };
            s -= bl.dense_dot[d].0.iter().sum::<f64>();
        }
        s -= (0..j).map(|i| bl.fin[j][i] * z[i]).sum::<f64>();
        z[j] = s / bl.fin[j][j];
    }
    for j in (0..FIN_COLS).rev() {
        let [u0, d] = bl.fin_refl[j];
        let last = final_last_row(j);
        let tail = &bl.fin[j][j + 1..=last];
        let f = d * (u0 * z[j] + tail.iter().zip(&z[j + 1..=last]).map(|(a, b)| a * b).sum::<f64>());
        z[j] += f * u0;
        z[j + 1..=last].iter_mut().zip(tail).for_each(|(zi, ui)| *zi += f * ui);
    }
    z
}

/// Runs `$body` (a function of `&mut Blocks`) compiled for the widest vectors the CPU has:
/// AVX-512, AVX2, or the baseline (and the baseline when `portable`).
macro_rules! widest {
    ($name:ident, $body:ident) => {
        fn $name(bl: &mut Blocks) {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f")]
                fn avx512(bl: &mut Blocks) {
                    $body(bl)
                }
                #[target_feature(enable = "avx2")]
                fn avx2(bl: &mut Blocks) {
                    $body(bl)
                }
                if !bl.portable {
                    if std::arch::is_x86_feature_detected!("avx512f") {
                        // SAFETY: the CPU has AVX-512F (checked just above), the only
                        // precondition of a function compiled for it.
                        return unsafe { avx512(bl) };
                    }
                    if std::arch::is_x86_feature_detected!("avx2") {
                        // SAFETY: the CPU has AVX2 (checked just above).
                        return unsafe { avx2(bl) };
                    }
                }
            }
            $body(bl)
        }
    };
}

widest!(factor, factor_body);
widest!(forward, forward_body);
widest!(back, back_body);

/// Column c of every block (`Half::reflect`, `Half::next`, `Half::rest` lane by lane, the
/// five dense columns for the border pair): returns column c + 1's rows c + 1 … c + 5.
#[inline(always)]
fn step<const FIVE: bool>(bl: &mut Blocks, c: usize, x: [V; 5]) -> [V; 5] {
    let (beta, u0, d) = house_lanes::<V, FIVE>(&x);
    bl.refl[c] = [u0, d];
    bl.inv_diag[c] = u0 * d;
    let u = [u0, x[1], x[2], x[3], x[4]];
    let cols: &mut [[V; WINDOW]; REFLECTOR] = (&mut bl.band[c..c + REFLECTOR]).try_into().expect("5 columns");
    cols[0][DIAG] = beta;
    let touched = if FIVE { 5 } else { 4 };
    let y = apply_lanes::<V, FIVE>(&u, d, core::array::from_fn(|k| cols[1][DIAG - 1 + k]));
    cols[1][DIAG - 1..DIAG - 1 + touched].copy_from_slice(&y[..touched]);
    let next = [y[1], y[2], y[3], y[4], cols[1][DIAG + 4]];
    for k in 0..if FIVE { 3 } else { 2 } {
        let top = DIAG - 2 - k;
        let col = &mut cols[2 + k];
        let y = apply_lanes::<V, FIVE>(&u, d, core::array::from_fn(|i| col[top + i]));
        col[top..top + touched].copy_from_slice(&y[..touched]);
    }
    for col in &mut bl.dense {
        let rows: &mut [V; REFLECTOR] = (&mut col[c..c + REFLECTOR]).try_into().expect("5 rows");
        let y = apply_lanes::<V, FIVE>(&u, d, *rows);
        rows[..touched].copy_from_slice(&y[..touched]);
    }
    next
}

/// The factorisation of every block's own columns (chain links even, braces odd; own is
/// odd), then the reflectors' overlaps (`Half::overlaps`).
#[inline(always)]
fn factor_body(bl: &mut Blocks) {
    let own = bl.own;
    let mut x: [V; 5] = bl.band[0][DIAG..].try_into().expect("5 entries");
    for c in (0..own - 1).step_by(2) {
        x = step::<false>(bl, c, x);
        x = step::<true>(bl, c + 1, x);
    }
    step::<false>(bl, own - 1, x);
    let u = |bl: &Blocks, c: usize| -> [V; REFLECTOR] {
        if c < own {
            let b = &bl.band[c];
            [bl.refl[c][0], b[DIAG + 1], b[DIAG + 2], b[DIAG + 3], b[DIAG + 4]]
        } else {
            [V::ZERO; REFLECTOR]
        }
    };
    let mut w = [u(bl, 0), u(bl, 1), u(bl, 2), u(bl, 3), u(bl, 4)];
    for c in 0..own {
        let a = &w[0];
        bl.overlap[c] = [
            (a[1] * w[1][0] + a[2] * w[1][1]) + (a[3] * w[1][2] + a[4] * w[1][3]),
            (a[2] * w[2][0] + a[3] * w[2][1]) + a[4] * w[2][2],
            a[3] * w[3][0] + a[4] * w[3][1],
            a[4] * w[4][0],
        ];
        w = [w[1], w[2], w[3], w[4], u(bl, c + 5)];
    }
}

/// Rᵀ z = rhs on every block's own columns (`Half::forward` lane by lane), z into w, and
/// the dense columns' dot products with z over those rows (each summed in row order).
#[inline(always)]
fn forward_body(bl: &mut Blocks) {
    let mut prev = [V::ZERO; 5];
    let mut dots = [V::splat(-0.0); DENSE];
    for k in 0..bl.own {
        let col = &bl.band[k];
        let acc = bl.rhs[k]
            - (col[0] * prev[0] + col[1] * prev[1] + col[2] * prev[2] + col[3] * prev[3])
            - col[4] * prev[4];
        let z = acc * bl.inv_diag[k];
        bl.w[REFLECTOR + k] = z;
        for (dot, col) in dots.iter_mut().zip(&bl.dense) {
            *dot = *dot + col[k] * z;
        }
        prev = [prev[1], prev[2], prev[3], prev[4], z];
    }
    bl.dense_dot = dots;
}

/// The reflectors in reverse order on w (`Half::back`, then `Half::finish_back`, lane by
/// lane).
#[inline(always)]
fn back_body(bl: &mut Blocks) {
    let own = bl.own;
    let mut fs = [V::ZERO; 4];
    for c in (0..own).rev() {
        let b = &bl.band[c];
        let [u0, d] = bl.refl[c];
        let y: &[V; 5] = bl.w[REFLECTOR + c..REFLECTOR + c + 5].try_into().expect("5 entries");
        let g = &bl.overlap[c];
        let dot = (u0 * y[0] + b[DIAG + 1] * y[1])
            + (b[DIAG + 2] * y[2] + (b[DIAG + 3] * y[3] + b[DIAG + 4] * y[4]));
        let early = d * (dot + (g[1] * fs[1] + (g[2] * fs[2] + g[3] * fs[3])));
        let fc = early + (d * g[0]) * fs[0];
        bl.f[c] = fc;
        fs = [fc, fs[0], fs[1], fs[2]];
    }
    let w = &mut bl.w[REFLECTOR..REFLECTOR + own + REFLECTOR];
    let mut y: [V; REFLECTOR] = w[..REFLECTOR].try_into().expect("5 entries");
    for c in 0..own {
        let (b, fc) = (&bl.band[c], bl.f[c]);
        y[0] = y[0] + fc * bl.refl[c][0];
        for k in 1..REFLECTOR {
            y[k] = y[k] + fc * b[DIAG + k];
        }
        w[c] = y[0];
        y = [y[1], y[2], y[3], y[4], w[c + REFLECTOR]];
    }
    w[own..own + REFLECTOR - 1].copy_from_slice(&y[..REFLECTOR - 1]);
}
