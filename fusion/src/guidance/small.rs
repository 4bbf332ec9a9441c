//! The caging system's minimum-norm solve (SPEC §5) for small formations, 3 … [`SMALL_MAX`]
//! agents: [`super::structured::solve_structured`]'s unsplit path (one band, the 3 × 2
//! final stage) with every size a compile-time constant, on arrays on the stack.
//!
//! # Why
//!
//! At n = 4 (the thesis formation) the structured solve was about 40 % of a guidance step of
//! ≈ 1 µs (issue 12: ≤ 1 µs), and most of that was not arithmetic: the workspace's vectors
//! resized and cleared at every solve, bounds checks on every window, the link loop's
//! structural branches, runtime-sized loops of three to five trips. Here the agents' number
//! N is a const parameter (with the sizes derived from it, [`solve_fixed`]), so every loop
//! has a constant trip count and unrolls, every index into the arrays is provably in
//! bounds, and nothing touches the heap but the output vector (whose capacity stays).
//!
//! # The same bits
//!
//! Every floating-point operation is the one `solve_structured` performs on this path, in
//! the same order and parenthesisation (its `house4`, `house5`, `apply4_pair`,
//! `apply5_pair` are called as they are; the helpers below are its `apply4`, `apply5`,
//! `link_window`, `pair_norm2`, `pair_dot` written out again for fixed sizes; the steps are `link_norms`, the assembly, `Half::factor`,
//! `factor_final_of::<3, 2>`, `Half::overlaps`, `substitute`, `final_stage::<3, 2>`,
//! `Half::back`, `Half::finish_back` and `residual_norms`, each named where it is
//! mirrored), including the operations on zeros that can change a zero's sign (`s −=
//! border + 0.0`, empty sums from −0.0). The link rows are expected in the graph's order
//! (the chain, then the braces: `RigidGraph::chain_with_braces`), which puts link e into
//! band column 2e (chain) or 2(e − n + 1) + 1 (brace) directly.
//!
//! Anything off this path returns `false` and the caller runs `solve_structured`, which
//! computes the same thing again and reports what it finds: a non-finite value, a zero
//! row, links not in the expected order, the rank test failing, a first residual that asks
//! for the refinement step (above `REFINE_ABOVE` ‖Y‖), a residual check that fails. Those
//! are rare ticks, and on them the outcome is the general path's by construction. The
//! tests compare U's bits with `solve_structured`'s on random formations (caging and
//! gripping rows), and check that the small path is the one taken.

use super::rows::PairRow;
use super::solver::RELATIVE_CUTOFF;
use super::structured::{
    BorderedSystem, REFINE_ABOVE, accept, apply4_pair, apply5_pair, dense_reflector, five_pairs, house4,
    house5,
};

/// The largest formation solved here; larger ones take `solve_structured` (whose split
/// starts at 16 agents).
pub const SMALL_MAX: usize = 8;

/// Rows of a band column's window: rows c − 5 … c + 4 (as `structured`'s `WINDOW`).
const WINDOW: usize = 10;
/// Index of row c in column c's window.
const DIAG: usize = 5;
/// Entries of a reflector; the padding of every array.
const P: usize = 5;
/// Rows of the final stage (the band's leftover rows, `structured`'s `LEFTOVER`).
const LEFTOVER: usize = 3;

/// Solves the caging system for the minimum-norm U into `u` (2n entries) if 3 ≤ n ≤
/// [`SMALL_MAX`] and the system is on the fast path (module documentation); `false`
/// otherwise, with `u` unspecified: then the caller must run `solve_structured`.
pub fn solve_small(sys: &BorderedSystem, u: &mut Vec<f64>) -> bool {
    match sys.n_agents() {
        3 => solve_fixed::<3, 6, 3, 8, 16>(sys, u),
        4 => solve_fixed::<4, 8, 5, 10, 18>(sys, u),
        5 => solve_fixed::<5, 10, 7, 12, 20>(sys, u),
        6 => solve_fixed::<6, 12, 9, 14, 22>(sys, u),
        7 => solve_fixed::<7, 14, 11, 16, 24>(sys, u),
        8 => solve_fixed::<8, 16, 13, 18, 26>(sys, u),
        _ => false,
    }
}

/// Σ v² of a pair row's coefficients and whether they and its right side are finite
/// (`structured::pair_norm2`).
#[inline(always)]
fn pair_norm2(p: &PairRow) -> (f64, bool) {
    let [a, b] = p.coef_i;
    let [c, d] = p.coef_j;
    let finite = a.is_finite() & b.is_finite() & c.is_finite() & d.is_finite() & p.rhs.is_finite();
    (a * a + b * b + c * c + d * d, finite)
}

/// The row `p` times U (`structured::pair_dot`).
#[inline(always)]
fn pair_dot<const C: usize>(p: &PairRow, u: &[f64; C]) -> f64 {
    p.coef_i[0] * u[2 * p.i]
        + p.coef_i[1] * u[2 * p.i + 1]
        + p.coef_j[0] * u[2 * p.j]
        + p.coef_j[1] * u[2 * p.j + 1]
}

/// `structured::apply5`: y ← (I + d u uᵀ) y on 5 entries starting at `at` of `v`.
#[inline(always)]
fn apply5<const K: usize>(u: &[f64; P], d: f64, v: &mut [f64; K], at: usize) {
    let y = &mut v[at..at + P];
    let tail = (u[1] * y[1] + u[2] * y[2]) + (u[3] * y[3] + u[4] * y[4]);
    let f = d * (u[0] * y[0] + tail);
    y.iter_mut().zip(u).for_each(|(yi, ui)| *yi += f * ui);
}

/// `structured::apply4`: [`apply5`] for a reflector whose last entry is zero.
#[inline(always)]
fn apply4<const K: usize>(u: &[f64; P], d: f64, v: &mut [f64; K], at: usize) {
    let y = &mut v[at..at + 4];
    let tail = (u[1] * y[1] + u[2] * y[2]) + u[3] * y[3];
    let f = d * (u[0] * y[0] + tail);
    y.iter_mut().zip(u).for_each(|(yi, ui)| *yi += f * ui);
}

/// `structured::link_window`: link (a, a + δ)'s column window, scaled by `inv`.
#[inline(always)]
fn link_window(chain: bool, lo: [f64; 2], hi: [f64; 2], inv: f64) -> [f64; WINDOW] {
    let (a0, a1, b0, b1) = (lo[0] * inv, lo[1] * inv, hi[0] * inv, hi[1] * inv);
    if chain {
        [0.0, 0.0, 0.0, 0.0, 0.0, a0, a1, b0, b1, 0.0]
    } else {
        [0.0, 0.0, 0.0, 0.0, a0, a1, 0.0, 0.0, b0, b1]
    }
}

/// [`solve_small`] for N agents: C = 2N unknowns, L = 2N − 3 links (the band's own
/// columns), B = L + 5 band columns with the padding, W = C + 10 rows of w with the padding
/// (5 in front, 5 behind). Stable Rust cannot derive array lengths from N, so they are
/// parameters, checked at compile time.
#[inline(never)]
fn solve_fixed<const N: usize, const C: usize, const L: usize, const B: usize, const W: usize>(
    sys: &BorderedSystem,
    out: &mut Vec<f64>,
) -> bool {
    const {
        assert!(N >= 3 && C == 2 * N && L == C - 3 && B == L + P && W == C + 2 * P);
    }
    let (Ok(cone), Ok(links)) =
        (<&[f64; C]>::try_from(&sys.cone[..]), <&[PairRow; L]>::try_from(&sys.links[..]))
    else {
        return false;
    };
    let tiny2 = f64::MIN_POSITIVE;
    // `link_norms` (its two-lane form has these bits lane by lane): Σ v², 1 / √(Σ v²), the
    // finite check; the cone's Σ v² in index order from 0.0.
    let mut ok = true;
    let mut inv = [0.0; L];
    for (p, iv) in links.iter().zip(&mut inv) {
        let (v, finite) = pair_norm2(p);
        ok &= finite & (v > tiny2);
        *iv = 1.0 / v.sqrt();
    }
    let (mut cone2, mut cone_finite) = (0.0, true);
    for v in cone {
        (cone2, cone_finite) = (cone2 + v * v, cone_finite & v.is_finite());
    }
    let o = &sys.open_end;
    let (open2, open_finite) = pair_norm2(o);
    ok &= cone_finite & sys.cone_rhs.is_finite() & (cone2 > tiny2) & open_finite & (open2 > tiny2);
    ok &= (o.i < N) & (o.j < N);
    // The assembly (`solve_structured`'s link loop, `link_window`): chain link e is band
    // column 2e, brace e (the (e − N + 1)-th) column 2(e − N + 1) + 1.
    let mut band = [[0.0; WINDOW]; B];
    let mut rhs = [0.0; C];
    for (e, (p, &iv)) in links.iter().zip(&inv).enumerate() {
        let chain = e < N - 1;
        let (first, c) = if chain { (e, 2 * e) } else { (e + 1 - N, 2 * (e + 1 - N) + 1) };
        let (i, j) = (p.i.min(p.j), p.i.max(p.j));
        ok &= (i == first) & (j == first + 2 - usize::from(chain));
        let (ci, cj) = if p.i < p.j { (p.coef_i, p.coef_j) } else { (p.coef_j, p.coef_i) };
        band[c] = link_window(chain, ci, cj, iv);
        rhs[c] = p.rhs * iv;
    }
    if !ok {
        return false;
    }
    let (cone_inv, open_inv) = (1.0 / cone2.sqrt(), 1.0 / open2.sqrt());
    rhs[L] = sys.cone_rhs * cone_inv;
    rhs[L + 1] = o.rhs * open_inv;
    // The border columns [cone, open end] row by row, 5 rows of padding.
    let mut border = [[0.0; 2]; W];
    for (b, v) in border.iter_mut().zip(cone) {
        *b = [v * cone_inv, 0.0];
    }
    for (agent, coef) in [(o.i, o.coef_i), (o.j, o.coef_j)] {
        border[2 * agent][1] += coef[0] * open_inv;
        border[2 * agent + 1][1] += coef[1] * open_inv;
    }
    // Stage 1 (`Half::factor`, column by column): reflector c from x (its rows c … c + 4),
    // applied to column c + 1 (the next x), to columns c + 2 … c + 3 (chain) or c + 4
    // (brace) and to the border.
    let mut refl = [[0.0; 2]; L];
    let mut inv_diag = [0.0; L];
    let (mut d_min, mut d_max) = (f64::INFINITY, 0.0f64);
    let mut x: [f64; P] = band[0][DIAG..].try_into().expect("5 entries");
    for c in 0..L {
        let chain = c.is_multiple_of(2);
        let (beta, u0, d) = if chain { house4(&x) } else { house5(&x) };
        band[c][DIAG] = beta;
        refl[c] = [u0, d];
        inv_diag[c] = u0 * d;
        (d_min, d_max) = (d_min.min(beta.abs()), d_max.max(beta.abs()));
        let u = [u0, x[1], x[2], x[3], x[4]];
        let col = &mut band[c + 1];
        if chain {
            apply4(&u, d, col, DIAG - 1);
        } else {
            apply5(&u, d, col, DIAG - 1);
        }
        x = [col[DIAG], col[DIAG + 1], col[DIAG + 2], col[DIAG + 3], col[DIAG + 4]];
        if chain {
            for k in 0..2 {
                apply4(&u, d, &mut band[c + 2 + k], DIAG - 2 - k);
            }
            apply4_pair(&u, d, five_pairs(&mut border, c));
        } else {
            for k in 0..3 {
                apply5(&u, d, &mut band[c + 2 + k], DIAG - 2 - k);
            }
            apply5_pair(&u, d, five_pairs(&mut border, c));
        }
    }
    // Stage 2 (`factor_final_of::<3, 2>`): the border's leftover rows, a dense 3 × 2 QR.
    let mut fin = [[0.0; LEFTOVER]; 2];
    for t in 0..LEFTOVER {
        [fin[0][t], fin[1][t]] = border[L + t];
    }
    let mut fin_refl = [[0.0; 2]; 2];
    let (mut f_min, mut f_max) = (f64::INFINITY, 0.0f64);
    for j in 0..2 {
        let (beta, u0, d) = dense_reflector(&fin[j][j..]);
        fin_refl[j] = [u0, d];
        fin[j][j] = beta;
        (f_min, f_max) = (f_min.min(beta.abs()), f_max.max(beta.abs()));
        if j == 0 {
            let [done, y] = &mut fin;
            let tail = &done[1..];
            let f = d * (u0 * y[0] + tail.iter().zip(&y[1..]).map(|(a, b)| a * b).sum::<f64>());
            y[0] += f * u0;
            y[1..].iter_mut().zip(tail).for_each(|(yi, ui)| *yi += f * ui);
        }
    }
    // The rank test on R's diagonal (the band's, then the final stage's, folded as there).
    let (d_min, d_max) = (f_min.min(d_min), f_max.max(d_max));
    if d_max.is_nan() || d_min.is_nan() || d_min <= RELATIVE_CUTOFF * d_max {
        return false;
    }
    // `Half::overlaps`: G_{c,k} = u_c[k..] · u_{c+k}[..5 − k], zero past the last column.
    let ur = |c: usize| -> [f64; P] {
        if c < L {
            let b = &band[c];
            [refl[c][0], b[DIAG + 1], b[DIAG + 2], b[DIAG + 3], b[DIAG + 4]]
        } else {
            [0.0; P]
        }
    };
    let mut overlap = [[0.0; 4]; L];
    for (c, g) in overlap.iter_mut().enumerate() {
        let (a, b1, b2, b3, b4) = (ur(c), ur(c + 1), ur(c + 2), ur(c + 3), ur(c + 4));
        *g = [
            (a[1] * b1[0] + a[2] * b1[1]) + (a[3] * b1[2] + a[4] * b1[3]),
            (a[2] * b2[0] + a[3] * b2[1]) + a[4] * b2[2],
            a[3] * b3[0] + a[4] * b3[1],
            a[4] * b4[0],
        ];
    }
    // `substitute`: Rᵀ z = rhs forward (`Half::forward`), the border's dot products with z
    // beside it, from −0.0.
    let mut w = [0.0; W];
    let mut z = [0.0; P];
    let mut s = [-0.0f64; 2];
    for k in 0..L {
        let col = &band[k];
        let acc = rhs[k] - (col[0] * z[0] + col[1] * z[1] + col[2] * z[2] + col[3] * z[3]) - col[4] * z[4];
        let zk = acc * inv_diag[k];
        w[P + k] = zk;
        z = [z[1], z[2], z[3], z[4], zk];
        s = [s[0] + border[k][0] * zk, s[1] + border[k][1] * zk];
    }
    // `final_stage::<3, 2>` unsplit: R₂ᵀ rows (the right half's border term is the literal
    // 0.0 there, kept: it turns a −0.0 into +0.0), then its reflectors on [z; 0].
    let mut zf = [0.0; LEFTOVER];
    for j in 0..2 {
        let mut t = rhs[L + j];
        t -= s[j] + 0.0;
        t -= (0..j).map(|i| fin[j][i] * zf[i]).sum::<f64>();
        zf[j] = t / fin[j][j];
    }
    for j in (0..2).rev() {
        let [u0, d] = fin_refl[j];
        let tail = &fin[j][j + 1..];
        let f = d * (u0 * zf[j] + tail.iter().zip(&zf[j + 1..]).map(|(a, b)| a * b).sum::<f64>());
        zf[j] += f * u0;
        zf[j + 1..].iter_mut().zip(tail).for_each(|(zi, ui)| *zi += f * ui);
    }
    w[P + L..P + L + LEFTOVER].copy_from_slice(&zf);
    // `Half::back`, reflectors in reverse order through their overlaps.
    let mut fm = [0.0; L];
    let mut fs = [0.0; 4];
    for c in (0..L).rev() {
        let b = &band[c];
        let [u0, d] = refl[c];
        let y = &w[P + c..P + c + P];
        let g = &overlap[c];
        let dot = (u0 * y[0] + b[DIAG + 1] * y[1])
            + (b[DIAG + 2] * y[2] + (b[DIAG + 3] * y[3] + b[DIAG + 4] * y[4]));
        let early = d * (dot + (g[1] * fs[1] + (g[2] * fs[2] + g[3] * fs[3])));
        let fc = early + (d * g[0]) * fs[0];
        fm[c] = fc;
        fs = [fc, fs[0], fs[1], fs[2]];
    }
    // `Half::finish_back`: w⁰ + Σ f_c u_c, rows c … c + 4 carried.
    let mut y: [f64; P] = w[P..2 * P].try_into().expect("5 entries");
    for c in 0..L {
        let (b, fc) = (&band[c], fm[c]);
        y[0] += fc * refl[c][0];
        y[1..].iter_mut().zip(&b[DIAG + 1..]).for_each(|(yi, ui)| *yi += fc * ui);
        w[P + c] = y[0];
        y = [y[1], y[2], y[3], y[4], w[P + c + P]];
    }
    w[P + L..P + L + P - 1].copy_from_slice(&y[..P - 1]);
    let u: &[f64; C] = w[P..P + C].try_into().expect("2n entries");
    // `residual_norms` (interleaved form): the links in graph order, the cone's dot product
    // in index order from −0.0 beside them, then the open end.
    let (mut res2, mut y2, mut dot) = (0.0, 0.0, -0.0);
    for (p, (a, b)) in links.iter().zip(cone.iter().zip(u)) {
        let res = p.rhs - pair_dot(p, u);
        (res2, y2) = (res2 + res * res, y2 + p.rhs * p.rhs);
        dot += a * b;
    }
    for (a, b) in cone[L..].iter().zip(&u[L..]) {
        dot += a * b;
    }
    let cone_res = sys.cone_rhs - dot;
    let open_res = o.rhs - pair_dot(o, u);
    let rhs2 = sys.cone_rhs * sys.cone_rhs + o.rhs * o.rhs;
    let (res2, y2) = (res2 + cone_res * cone_res + open_res * open_res, y2 + rhs2);
    if res2 > REFINE_ABOVE * REFINE_ABOVE * y2 {
        return false;
    }
    out.clear();
    out.extend_from_slice(u);
    accept(res2, y2, out).is_ok()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::guidance::rows::OpenEndGains;
    use crate::guidance::structured::{StructuredWorkspace, solve_structured};
    use crate::guidance::{AgentKin, CagingParams, CagingSystem, RigidGraph, SolveError, TargetView};
    use lasso_core::Vec2;
    use lasso_core::formation::{ARC_CENTRE_M, FormationKind, FormationSpec, formation_agents};
    use proptest::prelude::*;

    /// How the rows of a tick are made: caging (every link's stabiliser), gripping (none,
    /// or the chain's only: `guidance.grip_chain_stabilise`), and whether the cone row
    /// holds y_X (`guidance.grip_cone_hold_inside`).
    #[derive(Debug, Clone, Copy)]
    enum Rows {
        Caging,
        Gripping { chain_stabilise: bool, hold_cone: bool },
    }

    /// A generated arc of n agents bent into a zigzag (as `structured/tests.rs` makes
    /// them: every triangle well shaped), jittered, flying together against a random
    /// target; optionally with a straight run of three agents (rank-deficient).
    fn system(
        n: usize,
        v: &[(f64, f64, f64, f64)],
        t: (f64, f64, f64, f64, f64, f64),
        rows: Rows,
        straight: Option<f64>,
    ) -> CagingSystem {
        let arc = formation_agents(&FormationSpec::new(FormationKind::Arc, n)).unwrap();
        let (jitter, zig) = (0.1 * arc.spacing_m, 0.35 * arc.spacing_m);
        let centre = Vec2::from(ARC_CENTRE_M);
        let mut agents: Vec<AgentKin> = arc
            .agents
            .iter()
            .zip(v)
            .enumerate()
            .map(|(i, (a, &(dx, dy, speed, h)))| AgentKin {
                position: Vec2::from(a.position_m)
                    + (Vec2::from(a.position_m) - centre)
                        * (if i % 2 == 0 { zig } else { -zig } / arc.radius_m)
                    + Vec2::new(dx, dy) * jitter,
                speed_mps: speed,
                heading_rad: 1.1 + h,
            })
            .collect();
        if let Some(at) = straight {
            let i = ((n - 2) as f64 * at) as usize;
            agents[i + 1].position = (agents[i].position + agents[i + 2].position) * 0.5;
        }
        let (range, bearing, vb, beta, ab, radius) = t;
        let target = TargetView {
            position: Vec2::from_angle(bearing) * range,
            velocity: Vec2::from_angle(beta) * vb,
            lateral_accel_mps2: ab,
            radius_m: radius,
        };
        let graph = RigidGraph::chain_with_braces(n);
        let rest: Vec<f64> = graph
            .edges
            .iter()
            .map(|&(i, j)| 1.05 * (agents[j].position - agents[i].position).norm())
            .collect();
        let params = CagingParams {
            lambda: vec![1.0 / n as f64; n],
            w: -0.5 * radius * radius,
            k_cone: 1.0,
            open_end: OpenEndGains { k1: 1.0, k2: 0.25, desired_rad: -0.2, desired_rate_radps: 0.0 },
            link_kp: 1.0,
            link_kd: 2.0,
        };
        let mut sys = CagingSystem::default();
        sys.assemble_into(&agents, &target, &graph, &rest, &params, matches!(rows, Rows::Caging)).unwrap();
        if let Rows::Gripping { chain_stabilise, hold_cone } = rows {
            sys.assemble_from_frames(&target, &graph, &rest, &params, false, chain_stabilise).unwrap();
            if hold_cone {
                sys.hold_cone(&target);
            }
        }
        sys
    }

    fn rows() -> impl Strategy<Value = Rows> {
        prop_oneof![
            Just(Rows::Caging),
            (any::<bool>(), any::<bool>())
                .prop_map(|(chain_stabilise, hold_cone)| Rows::Gripping { chain_stabilise, hold_cone }),
        ]
    }

    /// U's bits from the general solve (or its error) and from the small one (or `None`
    /// where it declines).
    fn both(sys: &BorderedSystem) -> (Result<Vec<u64>, SolveError>, Option<Vec<u64>>) {
        let bits = |u: &[f64]| u.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        let mut u = Vec::new();
        let general = solve_structured(sys, &mut StructuredWorkspace::default(), &mut u).map(|()| bits(&u));
        let mut v = vec![7.0; 3];
        let small = solve_small(sys, &mut v).then(|| bits(&v));
        (general, small)
    }

    proptest! {
        #![proptest_config(ProptestConfig {
            cases: 400,
            rng_seed: proptest::test_runner::RngSeed::Fixed(4),
            ..ProptestConfig::default()
        })]

        /// On random formations of 3 … 8 agents, caging and gripping rows, the small path
        /// is taken wherever the general solve succeeds and gives its U to the bit; with a
        /// straight run of three agents both decline (rank-deficient).
        #[test]
        fn the_small_solve_gives_the_general_solve_s_bits(
            n in 3usize..=SMALL_MAX,
            v in proptest::collection::vec((-1.0f64..1.0, -1.0f64..1.0, 7.0f64..13.0, -0.25f64..0.25), SMALL_MAX),
            t in (150.0f64..400.0, 0.2f64..1.4, 1.0f64..8.0, -3.2f64..3.2, -1.0f64..1.0, 2.0f64..8.0),
            rows in rows(),
            straight in proptest::option::weighted(0.1, 0.0f64..1.0),
        ) {
            let sys = system(n, &v, t, rows, straight);
            let (general, small) = both(&sys.rows);
            if straight.is_some() {
                prop_assert!(matches!(general, Err(SolveError::RankDeficient { .. })), "n = {}", n);
                prop_assert_eq!(small, None);
            } else {
                let general = general.expect("a well-shaped formation solves");
                prop_assert_eq!(Some(general), small, "n = {}", n);
            }
        }
    }

    /// Systems off the path are declined, never solved wrongly: a link out of the graph's
    /// order, a non-finite entry, a zero row, a formation outside 3 … 8.
    #[test]
    fn the_small_solve_declines_what_it_does_not_take() {
        let v = [(0.3, -0.2, 10.0, 0.1); SMALL_MAX];
        let t = (250.0, 0.8, 4.0, 0.5, 0.2, 5.0);
        let sys = system(5, &v, t, Rows::Caging, None).rows;
        let mut u = Vec::new();
        assert!(solve_small(&sys, &mut u));
        // The same links in another order: the general solve takes them (its slots), the
        // small one declines.
        let mut swapped = sys.clone();
        swapped.links.swap(0, 5);
        assert!(!solve_small(&swapped, &mut u));
        assert!(solve_structured(&swapped, &mut StructuredWorkspace::default(), &mut u).is_ok());
        // A link's agents given in the other order are the same row: taken, the same bits.
        let mut flipped = sys.clone();
        let p = &mut flipped.links[2];
        (p.i, p.j, p.coef_i, p.coef_j) = (p.j, p.i, p.coef_j, p.coef_i);
        let (general, small) = both(&flipped);
        assert_eq!(Some(general.unwrap()), small);
        for bad in [f64::NAN, f64::INFINITY] {
            let mut s = sys.clone();
            s.links[3].coef_j[1] = bad;
            assert!(!solve_small(&s, &mut u));
            let mut s = sys.clone();
            s.cone[7] = bad;
            assert!(!solve_small(&s, &mut u));
            let mut s = sys.clone();
            s.open_end.rhs = bad;
            assert!(!solve_small(&s, &mut u));
        }
        let mut s = sys.clone();
        s.links[4].coef_i = [0.0; 2];
        s.links[4].coef_j = [0.0; 2];
        assert!(!solve_small(&s, &mut u));
        // Nine agents: the general solve's.
        let nine = system(9, &[(0.3, -0.2, 10.0, 0.1); 9], t, Rows::Caging, None).rows;
        assert_eq!(nine.n_agents(), 9);
        assert!(!solve_small(&nine, &mut u));
    }
}
