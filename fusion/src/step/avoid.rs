//! Fusion's obstacle avoidance (SPEC §13, issue 14 item 4): which avoidance rows enter at a
//! tick, and the prioritised solves that take them (`guidance/prioritised.rs`), while caging
//! and, for the end agents' grip law (SPEC §6), while gripping.
//!
//! Each row of `guidance/avoid.rs` is an equality A·U = Y that sets a rate (ẏ_io of an
//! agent's cone against the enlarged obstacle, d̈ of a chain link's clearance). Kept as a
//! constraint it is one-sided: the rate may be larger (an agent turning away faster, a link
//! opening), never smaller. In the rows' sign convention both read **A·U ≤ Y**. So a row
//! enters in two steps:
//!
//! 1. **Threat** (SPEC §13): the agent is on a collision course with the enlarged disc
//!    (y_io < 0 and V_r < 0) with its closest approach inside the horizon; the link closes
//!    on it (ḋ < 0) and would reach it within the horizon at its present rate.
//! 2. **Violation**: the solution without the row breaks the inequality. A threatened agent
//!    whose free command already turns it away as fast as the row asks keeps that command
//!    (and a link row, a second-order law towards the clearance, would otherwise pull a
//!    far link *towards* the obstacle).
//!
//! The rows that pass both enter the prioritised solve as equalities; rows that the new
//! solution violates enter too, for at most [`ACTIVE_SET_ROUNDS`] rounds (an active set that
//! only grows). The formation rows (below) enter **one-sided**
//! (`PrioritisedSystem::push_upper`: a row that the rows before it already satisfy is
//! passed over, and held as an equality only when the finished solution breaks it), the
//! most demanding first (right side over norm, most negative first). Held as equalities,
//! two formation rows of obstacles on the same side of X, nearly parallel, fought: the less
//! demanding one, met first, held X's miss of the other to its own rate, and the formation
//! went too slowly round the nearer obstacle (issue 14's 3-obstacle campaign: agent 4 into
//! an obstacle during the first hard turn, 5 of the 6 obstacle collisions; none with the
//! one-sided rows). Making the agent and link rows one-sided as well was tried and not
//! kept: the campaigns moved by a run or two either way (perfect state 91.0 against
//! 93.0 %, lidar 93.0 against 92.5 %), and `obstacle-field.toml` then grips by inner agent
//! 3 at 17.52 s instead of end agent 1 at 15.34 s. A tick where no row enters is solved
//! exactly as without obstacles, so a file without obstacles, or with none threatening,
//! keeps its trajectory to the bit.
//!
//! **The side.** An agent's row is the miss-distance form (`avoid.rs` §1b): the obstacle is
//! to pass on the side of the agent away from the formation's virtual point X, outside the
//! chain, rather than on whichever side the miss happens to be (near head-on a coin toss,
//! and for an end agent the inner side puts the obstacle across its rope link). That form
//! is regular at head-on, where the cone form's coefficients vanish. Every row's right side
//! is capped so that the row on its own asks at most `guidance.obstacle_max_accel_mps2`
//! (as the grip law's graze row is, `grip::saturate_graze`).
//!
//! **The formation** (`avoid.rs` §3, `guidance.obstacle_formation_horizon_s` > 0, off by
//! default): an obstacle nearer to X than the target's edge offers one row on X's miss,
//! widened by the formation's half-width, when it threatens the formation within that
//! horizon. It enters as the other rows do (threat, then violation) at level 2, beside the
//! open end; while one has entered, **the cone row of X waits**. Both rows set a_X: the
//! cone row steers X onto the target's cone, straight through an obstacle that lies on the
//! way, and the formation row steers X round it. Kept together at one level they are
//! solved in least squares, and X goes neither round nor on; with the cone row waiting the
//! swarm first gets round and the cone row takes over again when the row leaves (in the
//! 3-obstacle campaign of issue 14, contact went from 23.5 % with both rows to 47 % with
//! the cone row waiting, other settings equal). Every agent of a formation under such a row
//! carries the `AVOIDING` flag.
//!
//! **The closing row** (`avoid.rs` §4, `guidance.obstacle_closing_speed_mps` = V_c > 0, off
//! by default): X is to close on the target at least at V_c, V̇_r,X ≤ −K_c (V_r,X + V_c). It is
//! offered whenever V_r,X > −V_c (caging or gripping) in a world with obstacles while the
//! target lies outside the disc round X that holds the formation, and enters as
//! the others do (the solution without it breaks it), one-sided, last of level 2. The cone row
//! sets only the direction of X's relative velocity (SPEC §3–§5), and a swarm that braked round
//! obstacles kept the speed it had left: in issue 14's 3-obstacle campaign 7 of the 8 timeouts
//! trailed the target at its own speed (V_r,X from −0.1 to +1 m/s for the last 15 s); with
//! V_c = 4 m/s none timed out (93.0 → 96.5 % contact, perfect state). While gripping it acts
//! through the inner agents, whose caging controls the end agents' link rows follow (SPEC §6);
//! applied while caging only, 7 of the 8 timeouts remained (93.5 %), the formation slowing to
//! the target's speed after the grip started 80 m off. A world without obstacles never sees
//! it, so its hashes stay.
//!
//! **The distance floor** (`avoid.rs` §6, `guidance.obstacle_distance_k` = K₂ > 0, off by
//! default): an agent inside the enlarged disc is offered d̈ ≥ −K₁ ḋ − K₂ d on its distance
//! d to the disc's edge (K₁ = 2 √K₂), just before its agent row, and it enters as the agent
//! rows do (the solution without it breaks it), at level 1; its braces are released as for
//! an agent row. The agent row sets only the direction of the relative motion: a swarm
//! crawling beside an obstacle (issue 14's 3-obstacle campaign, `--seed 3`: 5 of the 7
//! obstacle collisions, every agent below 1–4 m/s) asked its capped turn of an agent whose
//! lateral coefficient V_i had nearly vanished and crept through the margin. With K₂ = 36
//! (the campaign bases) obstacle collisions on seeds 1–5 fell from 14 to 3 (perfect state)
//! and from 9 to 5 (lidar), contact 96.3 → 96.6 % and 96.0 → 96.4 % on average.
//!
//! **One-sided agent and link rows** (`guidance.obstacle_rows_one_sided = true`, false by
//! default): the agent, distance-floor and link rows enter level 1 one-sided
//! (`push_pair_upper`), the most demanding first, as the formation rows do. An agent's miss
//! rows (§1b) have no speed coefficient (the miss of a static obstacle does not change with
//! the speed along the heading), so two of them on one agent are the same direction, u_α:
//! held as equalities the first fixes u_α and the second is dropped as dependent, even when
//! it asks for more turn on the same side (issue 14's 3-obstacle campaign, `--seed 8`, run
//! 6204663063227959517: agent 1 head-on at 12 m/s into obstacle 3, commanded
//! u_α ≈ −0.1 rad/s from 4.5 s on, the turn an earlier obstacle's row asked, while obstacle
//! 3's row, dropped as dependent, asked −1.8 rad/s at the last ticks; 0.04 m inside the disc
//! at 5.28 s). One-sided, the most demanding is met and the less demanding one, already
//! satisfied, is passed over. Measured with the links' stopping gain
//! (`avoid.rs` §7, `guidance.obstacle_link_stop = 1`), the pair the campaign bases set:
//! issue 14's 3-obstacle campaign, seeds 1–8 (1600 runs), perfect state 1545 → 1567
//! contacts, obstacle collisions 5 → 2, divergences 38 → 18; lidar 1548 → 1560, 6 → 3,
//! 33 → 23. Alone, the one-sided rows give 1557 contacts and 5 obstacle collisions (perfect),
//! 1553 and 4 (lidar); the stopping gain alone 1552 and 3 (perfect), 1547 and 7 (lidar).
//!
//! **One side for obstacles the formation cannot pass between**
//! (`guidance.obstacle_formation_common_side = true`, false by default; `avoid.rs` §3b): the
//! formation rows of obstacles whose enlarged discs are nearer each other than the formation's
//! width take one side, the group's, instead of each its own. Each on its own side, two such
//! rows asked a_X in opposite directions and, one-sided and most demanding first, won on
//! alternate ticks: the swarm drove on between them (run 3024104289975408929, `--seed 8`: agent
//! 4 into obstacle 2 at 7.40 s; test
//! `obstacles_the_formation_cannot_pass_between_are_passed_on_one_side`). Measured (200 runs, 3
//! obstacles, contacts / obstacle collisions, without → with): perfect state seeds 1–8 1567 / 2
//! → 1582 / 2, lidar 1559 / 6 → 1585 / 0; held-out seeds 9–12 perfect 786 / 2 → 793 / 0, lidar
//! 768 / 2 → 791 / 0. The two perfect-state collisions left on seeds 1–8 are in the grip phase
//! (2126407748628490604, `--seed 8`, link (1, 2), the chain stretched while gripping, module
//! documentation below; 6684930540908748242, `--seed 2`, link (2, 3) at 20.83 s after the swarm
//! passed the target gripping, links (1, 2) and (2, 3) stretched to 20 and 23 m, a timeout
//! without the key): the chain lost while gripping, not the formation's side.
//!
//! **Tried and not kept: an acceleration guard.** A round of the active set whose solution
//! asked an agent for more than a_g (√((V_i u_α,i)² + u_V,i²)) was refused and the last
//! accepted round's solution stood. In issue 14's 3-obstacle campaign the last tick of several
//! divergences is a round that a newly entered row made square and nearly singular:
//! 3372629630858211625 (`--seed 3`, 17.51 s), the closing row entering beside a formation row,
//! from ≤ 40 m/s² to 3 · 10³; 439344803247237886 (`--seed 2`, 18.04 s), the closing row again,
//! from 22 to 546 m/s². Perfect state, seeds 1–8, 1600 runs (without it 1545 contacts, 5
//! obstacle collisions, 38 divergences): a_g 100 / 200 / 400 m/s² gave 1511 / 1543 / 1553
//! contacts, 30 / 18 / 10 obstacle collisions, 52 / 31 / 26 divergences; with the one-sided
//! rows and the stopping gain, a_g = 800 changed nothing (1567, 2, 18). Refusing a round
//! leaves the avoidance rows it entered unmet, and the agent drives on into the obstacle.
//! What is kept of it: when a round's solve fails, the last solved round's solution stands
//! (the free solution if none), not what the failed solve left behind.
//!
//! The levels, first to last: (1) the entered agent and link rows and the rigid links of
//! neighbours; (2) the entered formation rows (one-sided), the cone row (unless a formation
//! row has entered), the open end and the entered closing row (one-sided); (3) the braces,
//! except those of the agents an entered agent row touches.
//!
//! **Gripping**: the inner agents avoid through the caging system as while caging; each
//! end agent's 2 × 2 grip system (graze, keep the link to its neighbour) becomes a
//! prioritised one over its own two controls — its avoidance rows and the link first, the
//! graze row second — whenever its grip command violates one of its rows. The end agent
//! grazes the target again as soon as the obstacle no longer threatens.
//!
//! **The open-end floor** (`avoid.rs` §5, `guidance.grip_mouth_min_m` = r_min > 0, off by
//! default; only in a world with obstacles): each end agent's half of the row that keeps the
//! open end at least r_min wide enters that prioritised system, after the link and before
//! the graze row, when it threatens (the open end closing on r_min within the horizon and
//! sooner than the target's centre comes within r_min of its midpoint) and the grip command
//! breaks it. All 5 agent collisions of the 3-obstacle campaign's perfect-state base (with
//! the closing row) were end agents 1 and n meeting 20–35 m short of the target after the
//! formation braked for an obstacle while gripping; with r_min = 10 m (the target's
//! diameter in the campaign bases) none remained (96.5 → 98.5 %; r_min 6 / 8 / 12 / 15 m:
//! 99.0 / 98.5 / 98.5 / 98.5 %). The closing row's gate on the formation's disc then took
//! two of the three remaining divergences (99.5 %; lidar 99.0 → 98.5 %, one new divergence). A first gate without the comparison with the target's
//! approach (only the closing within the horizon) held the open end in ordinary approaches
//! too and gave 87–90 % for r_min ≥ 10 m (divergences of the 3-row grip system).
//!
//! **The rope link while gripping** (`guidance.grip_link_exact`, `guidance.grip_chain_stabilise`,
//! both false by default and in the campaign bases). While gripping no link row has position
//! or rate feedback (SPEC §5 switches the stabiliser off), so a rate V_r that one tick's solve
//! leaves on a chain link stays for good. Issue 14's 3-obstacle campaign, `--seed 8`, run
//! 2126407748628490604: all four agents braking at −45 m/s² reach the 0.1 m/s speed floor at
//! 8.71 s (caging), the floor clips u_V and link (1, 2) gets V_r = +0.8 m/s, which the caging
//! stabiliser brings to 0.49 m/s by the grip start at 9.17 s; then at the ticks where end
//! agent 1's grip law runs without an avoidance row (9.19, 9.22, 9.26, 9.32, 9.33, 9.37 s) its
//! bare solution asks 32–180 m/s², above a₀ = `grip_damping_above_mps2` = 10, and the damped
//! least squares meets the link row only in least squares (V̇_r,12 off by 9–47 m/s² a tick):
//! V_r,12 = 2.73 m/s at 9.41 s, then the link row holds V̇_r = 0 and V_r,12 = 1.757 m/s from 10 s
//! on; the link stretches from 10 to 32 m (link (2, 3), the inner agents' caging rows, shrinks
//! at 2.2 m/s) and sweeps into obstacle 3 at 15.59 s. `grip_link_exact` meets the link row
//! exactly in the damped solve and damps the graze alone (`grip.rs`); `grip_chain_stabilise`
//! keeps the stabiliser on the chain links while gripping. Alone each leaves the link to
//! stretch on that field (28 m, 3 m); together it stays within 0.95 m and the run ends in
//! contact. Measured (200 runs, 3 obstacles, contacts / obstacle collisions), without → with
//! both: perfect state seeds 1–8 1567 / 2 → 1565 / 1, lidar 1560 / 3 → 1563 / 1; held-out
//! seeds 9–12 perfect 786 / 2 → 781 / 2, lidar 771 / 5 → 773 / 4. The stabiliser alone:
//! 1567 / 3, 1563 / 1, 785 / 2, 773 / 5; the exact link alone (perfect, 1–8) 1556 / 2. Not
//! in the bases: contact drops in perfect state.

use super::Fusion;
use crate::guidance::avoid::{
    AvoidParams, FormationMissRow, LinkFoot, ObstacleView, agent_distance_row, agent_miss_row, closing_row,
    formation_miss_row, formation_miss_row_on, link_obstacle_row, mouth_rows,
};
use crate::guidance::grip::{grip_rows_framed, saturate_graze};
use crate::guidance::prioritised::PrioritisedSystem;
use crate::guidance::rows::AgentFrame;
use crate::guidance::{AgentKin, CagingWorkspace, TargetView};
use lasso_core::Vec2;
use lasso_core::messages::command_flags;
use lasso_core::obstacle::Obstacle;
use lasso_core::scenario::Scenario;

/// Rounds of the active set: the rows the free solution violates, then those the new one
/// violates, at most this many times.
pub const ACTIVE_SET_ROUNDS: usize = 3;

/// w_o of the agent rows, m²: the miss is driven to b* = √(R̄_o² + w_o), beyond the threat's
/// boundary R̄_o (by 0.6 m for R̄_o = 3 m), so that a row leaves once it has done its work
/// instead of holding the miss on the boundary until the closest approach.
pub const MISS_REFERENCE_M2: f64 = 4.0;

/// The avoidance's configuration (scenario `[guidance]`, SPEC §13).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AvoidConfig {
    /// The rows' gains, margin and horizon.
    pub params: AvoidParams,
    /// The most acceleration one row may ask for on its own, m/s².
    pub max_accel_mps2: f64,
    /// The formation rows' look-ahead (`avoid.rs` §3), s; 0: no formation rows.
    pub formation_horizon_s: f64,
    /// K_f of the formation rows, 1/s.
    pub formation_k: f64,
    /// V_c of the closing row (`avoid.rs` §4), m/s; 0: no closing row.
    pub closing_speed_mps: f64,
    /// K_c of the closing row, 1/s.
    pub closing_k: f64,
    /// r_min of the open-end floor while gripping (`avoid.rs` §5), m; 0: none.
    pub mouth_min_m: f64,
    /// K₂ of the agents' distance floor (`avoid.rs` §6), 1/s² (K₁ = 2 √K₂); 0: none.
    pub distance_k: f64,
    /// c of the link rows' stopping gain (`avoid.rs` §7); 0: §2's fixed gain.
    pub link_stop: f64,
    /// Whether the agent, floor and link rows enter one-sided, most demanding first.
    pub rows_one_sided: bool,
    /// Whether formation rows of obstacles the formation cannot pass between take one side
    /// (`avoid.rs` §3b).
    pub formation_common_side: bool,
}

impl AvoidConfig {
    /// From the scenario, `None` when `guidance.avoid_obstacles` is false or there are no
    /// obstacles.
    pub fn from_scenario(s: &Scenario) -> Option<AvoidConfig> {
        let g = &s.guidance;
        (g.avoid_obstacles && !s.obstacles.is_empty()).then(|| AvoidConfig {
            params: AvoidParams {
                margin_m: g.obstacle_margin_m,
                k_agent: g.obstacle_k,
                w_agent_m2: MISS_REFERENCE_M2,
                k1_link: 2.0 * g.obstacle_link_k.sqrt(),
                k2_link: g.obstacle_link_k,
                link_clearance_ref_m: 0.0,
                horizon_s: g.obstacle_horizon_s,
            },
            max_accel_mps2: g.obstacle_max_accel_mps2,
            formation_horizon_s: g.obstacle_formation_horizon_s,
            formation_k: g.obstacle_formation_k,
            closing_speed_mps: g.obstacle_closing_speed_mps,
            closing_k: g.obstacle_closing_k,
            mouth_min_m: g.grip_mouth_min_m,
            distance_k: g.obstacle_distance_k,
            link_stop: g.obstacle_link_stop,
            rows_one_sided: g.obstacle_rows_one_sided,
            formation_common_side: g.obstacle_formation_common_side,
        })
    }
}

/// One threatening row as an inequality A·U ≤ `rhs` over agents `i` and `j` (j = i and a
/// zero `coef_j` for an agent row).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Candidate {
    i: usize,
    j: usize,
    coef_i: [f64; 2],
    coef_j: [f64; 2],
    rhs: f64,
    active: bool,
}

impl Candidate {
    fn lhs(&self, u: &[f64]) -> f64 {
        let pair = |k: usize, c: [f64; 2]| c[0] * u[2 * k] + c[1] * u[2 * k + 1];
        pair(self.i, self.coef_i) + if self.j == self.i { 0.0 } else { pair(self.j, self.coef_j) }
    }

    fn touches(&self, k: usize) -> bool {
        self.i == k || self.j == k
    }
}

/// The avoidance's buffers, reused from tick to tick (scratch: nothing carries over).
#[derive(Debug, Clone, Default)]
pub struct AvoidWorkspace {
    /// The obstacles as the guidance sees them at this tick.
    pub views: Vec<ObstacleView>,
    frames: Vec<AgentFrame>,
    candidates: Vec<Candidate>,
    system: PrioritisedSystem,
    u: Vec<f64>,
    /// The threatening formation rows (`avoid.rs` §3): 2 n coefficients each, row after row.
    formation_coef: Vec<f64>,
    /// Their right sides and whether each has entered.
    formation: Vec<(f64, bool)>,
    /// The entered formation rows in the order they are pushed.
    order: Vec<usize>,
    /// The closing row (`avoid.rs` §4) when it threatens: 2 n coefficients.
    closing_coef: Vec<f64>,
    /// Its right side and whether it has entered.
    closing: Option<(f64, bool)>,
    /// The last round's solution that solved (module documentation, end of "Tried and not
    /// kept").
    best: Vec<f64>,
    /// Whether this tick's agent, floor and link rows enter one-sided.
    one_sided: bool,
    /// With `formation_common_side`: the members (`avoid.rs` §3b), each an obstacle (index
    /// into `views`) and its formation row on its own side.
    formation_rows: Vec<(usize, FormationMissRow)>,
    /// The members' group labels (§3b).
    groups: Vec<usize>,
    /// The entered level-1 rows in the order they are pushed when one-sided.
    level1: Vec<usize>,
}

/// Scratch compares equal (see `CagingWorkspace`).
impl PartialEq for AvoidWorkspace {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

/// The obstacles of `obstacles` at `t_s` into `views` (perfect state: the truth, SPEC §13).
pub fn views_at(obstacles: &[Obstacle], t_s: f64, views: &mut Vec<ObstacleView>) {
    views.clear();
    views.extend(obstacles.iter().map(|o| ObstacleView::at(o, t_s)));
}

/// `rhs` capped so that a row whose coefficients have norm `norm_accel` in acceleration
/// space asks at most `max_accel` on its own.
fn cap(rhs: f64, norm_accel: f64, max_accel: f64) -> f64 {
    let limit = max_accel * norm_accel;
    if norm_accel.is_finite() && rhs.abs() > limit { limit.copysign(rhs) } else { rhs }
}

/// The norm in acceleration space of a row's coefficients on the agents of `frames`
/// (coefficients in (u_α, u_v) per agent: u_α's scaled by 1 / V_i), what [`cap`] takes.
fn accel_norm(coef: &[f64], frames: &[AgentFrame]) -> f64 {
    coef.chunks_exact(2).zip(frames).map(|(c, f)| (c[0] / f.speed_mps).hypot(c[1])).fold(0.0, f64::hypot)
}

/// A row on agent `i` alone (coefficients `coef` on its (u_α, u_v)), capped as every row is.
fn single_agent_candidate(i: usize, f: &AgentFrame, coef: [f64; 2], rhs: f64, max_accel: f64) -> Candidate {
    let rhs = cap(rhs, accel_norm(&coef, std::slice::from_ref(f)), max_accel);
    Candidate { i, j: i, coef_i: coef, coef_j: [0.0; 2], rhs, active: false }
}

impl AvoidWorkspace {
    /// The threatening rows at this instant into `self.candidates`; `x` is the formation's
    /// virtual point (an agent's obstacle is to pass on the side away from it).
    fn gather(
        &mut self,
        agents: &[AgentKin],
        x: Vec2,
        lambda: &[f64],
        target: &TargetView,
        cfg: &AvoidConfig,
    ) {
        self.frames.clear();
        self.frames.extend(agents.iter().map(AgentFrame::of));
        self.candidates.clear();
        self.formation.clear();
        self.closing = None;
        let (max, params) = (cfg.max_accel_mps2, &cfg.params);
        let n = agents.len();
        // The closing row only while the target is outside the disc round X that holds the
        // formation (`avoid.rs` §4): inside it the grip closes the cage.
        let reach = self.frames.iter().map(|f| (f.position - x).norm()).fold(0.0, f64::max);
        if cfg.closing_speed_mps > 0.0 && (target.position - x).norm() > target.radius_m + reach {
            self.closing_coef.resize(2 * n, 0.0);
            if let Ok(row) = closing_row(
                &self.frames,
                lambda,
                target,
                cfg.closing_speed_mps,
                cfg.closing_k,
                &mut self.closing_coef,
            ) && row.threatens()
            {
                // Capped as every row is: the row alone asks at most `max` of X.
                let rhs = cap(row.rhs, accel_norm(&self.closing_coef, &self.frames), max);
                if rhs.is_finite() {
                    self.closing = Some((rhs, false));
                }
            }
        }
        let target_edge_m = (target.position - x).norm() - target.radius_m;
        self.formation_rows.clear();
        if cfg.formation_common_side {
            self.common_side_rows(lambda, x, target_edge_m, cfg);
        } else if cfg.formation_horizon_s > 0.0 {
            for index in 0..self.views.len() {
                let o = self.views[index];
                if (o.position - x).norm() < target_edge_m {
                    self.push_formation_row(lambda, &o, cfg, None, |row| {
                        row.threatens(cfg.formation_horizon_s)
                    });
                }
            }
        }
        for o in self.views.iter() {
            for (i, f) in self.frames.iter().enumerate() {
                let away = f.position - x;
                let outward = if away.norm() > 0.0 { away * (1.0 / away.norm()) } else { Vec2::ZERO };
                // The distance floor (`avoid.rs` §6), beside the agent row.
                if cfg.distance_k > 0.0
                    && let Ok(row) =
                        agent_distance_row(f, o, params, 2.0 * cfg.distance_k.sqrt(), cfg.distance_k)
                    && row.threatens(params.link_clearance_ref_m)
                {
                    offer(&mut self.candidates, single_agent_candidate(i, f, row.coef, row.rhs, max));
                }
                // Moving with the obstacle (no approach), at its centre (the referee has
                // called the collision), non-finite: no row.
                let Ok(row) = agent_miss_row(f, o, params, outward) else { continue };
                if !row.threatens(params.horizon_s) {
                    continue;
                }
                offer(&mut self.candidates, single_agent_candidate(i, f, row.coef, row.rhs, max));
            }
            for (i, w) in self.frames.windows(2).enumerate() {
                // A foot outside the link is its end agent's (§2), the centre on the rope a
                // collision already: no row.
                let Ok(LinkFoot::Inside(row)) = link_obstacle_row(&w[0], &w[1], o, params) else { continue };
                if !row.threatens(params.link_clearance_ref_m, params.horizon_s) {
                    continue;
                }
                let coef = [row.coef_i[0], row.coef_i[1], row.coef_j[0], row.coef_j[1]];
                let norm = accel_norm(&coef, w);
                // The stopping gain (`avoid.rs` §7), when configured.
                let rhs = if cfg.link_stop > 0.0 {
                    row.stop_rhs(params.k2_link, cfg.link_stop, cfg.distance_k, params.link_clearance_ref_m)
                } else {
                    row.rhs
                };
                offer(
                    &mut self.candidates,
                    Candidate {
                        i,
                        j: i + 1,
                        coef_i: row.coef_i,
                        coef_j: row.coef_j,
                        rhs: cap(rhs, norm, max),
                        active: false,
                    },
                );
            }
        }
    }
}

impl AvoidWorkspace {
    /// The formation rows with `guidance.obstacle_formation_common_side` (`avoid.rs` §3b):
    /// every obstacle nearer to X than the target's edge (`target_edge_m`) that X closes on
    /// within the formation's horizon is a member; members that the formation cannot pass
    /// between (the gap between their enlarged discs narrower than its width across its
    /// path) are joined, pair by pair, into groups; a group of two or more takes the side
    /// whose largest deficit is the least (ties +1), and each of its members short of its
    /// miss on that side gets §3's row on that side. A member alone keeps §3's row: its own
    /// side, when it threatens.
    fn common_side_rows(&mut self, lambda: &[f64], x: Vec2, target_edge_m: f64, cfg: &AvoidConfig) {
        let (params, horizon) = (&cfg.params, cfg.formation_horizon_s);
        let n = self.frames.len();
        if horizon <= 0.0 {
            return;
        }
        // The members, their rows on their own sides (coefficients formed again below).
        self.formation_coef.resize(2 * n, 0.0);
        for (index, o) in self.views.iter().enumerate() {
            if (o.position - x).norm() < target_edge_m
                && let Ok(row) = formation_miss_row(
                    &self.frames,
                    lambda,
                    o,
                    params,
                    cfg.formation_k,
                    &mut self.formation_coef[..2 * n],
                )
                && row.v_r_mps < 0.0
                && row.time_to_closest_s <= horizon
            {
                self.formation_rows.push((index, row));
            }
        }
        let count = self.formation_rows.len();
        // Group labels: each member starts in its own group; joining relabels (a handful).
        self.groups.clear();
        self.groups.extend(0..count);
        for a in 0..count {
            for b in a + 1..count {
                let (oa, ra) = &self.formation_rows[a];
                let (ob, rb) = &self.formation_rows[b];
                let (va, vb) = (&self.views[*oa], &self.views[*ob]);
                let gap = (va.position - vb.position).norm()
                    - (va.radius_m + params.margin_m)
                    - (vb.radius_m + params.margin_m);
                if gap < ra.width_m.max(rb.width_m) {
                    let (from, to) = (self.groups[b], self.groups[a]);
                    if from != to {
                        self.groups.iter_mut().filter(|g| **g == from).for_each(|g| *g = to);
                    }
                }
            }
        }
        self.formation_coef.clear();
        for k in 0..count {
            let group = self.groups[k];
            let (mut size, mut worst) = (0usize, [f64::NEG_INFINITY; 2]);
            for (g, (_, row)) in self.groups.iter().zip(&self.formation_rows) {
                if *g == group {
                    size += 1;
                    worst = [worst[0].max(row.deficits_m[0]), worst[1].max(row.deficits_m[1])];
                }
            }
            let (index, own) = self.formation_rows[k];
            let sigma = if size < 2 {
                own.sigma
            } else if worst[0] <= worst[1] {
                1.0
            } else {
                -1.0
            };
            // Short of its miss on that side (§3's threat, the closing already checked).
            if own.deficits_m[if sigma > 0.0 { 0 } else { 1 }] <= 0.0 {
                continue;
            }
            let o = self.views[index];
            self.push_formation_row(lambda, &o, cfg, Some(sigma), |_| true);
        }
    }

    /// Forms §3's formation row of obstacle `o` (on side `side`, or the side that asks it the
    /// least for `None`) in the next slot of `formation_coef`, and keeps it when `keep`
    /// accepts it, capped as every row is (the row alone asks at most `max_accel_mps2` of X),
    /// if its right side is finite.
    fn push_formation_row(
        &mut self,
        lambda: &[f64],
        o: &ObstacleView,
        cfg: &AvoidConfig,
        side: Option<f64>,
        keep: impl Fn(&FormationMissRow) -> bool,
    ) {
        let n = self.frames.len();
        let at = self.formation.len();
        self.formation_coef.resize(2 * n * (at + 1), 0.0);
        let coef = &mut self.formation_coef[2 * n * at..];
        if let Ok(row) =
            formation_miss_row_on(&self.frames, lambda, o, &cfg.params, cfg.formation_k, side, coef)
            && keep(&row)
        {
            let rhs = cap(row.rhs, accel_norm(coef, &self.frames), cfg.max_accel_mps2);
            if rhs.is_finite() {
                self.formation.push((rhs, false));
            }
        }
        self.formation_coef.truncate(2 * n * self.formation.len());
    }
}

fn offer(candidates: &mut Vec<Candidate>, c: Candidate) {
    if c.coef_i.iter().chain(&c.coef_j).chain([&c.rhs]).all(|v| v.is_finite()) {
        candidates.push(c);
    }
}

/// The one-sided rows `entered` in the order they are pushed into the prioritised solve:
/// the most demanding first, by `demand` = right side over the row's norm, most negative
/// first (module documentation). A stable sort: ties keep the rows' own order.
fn most_demanding_first(
    order: &mut Vec<usize>,
    entered: impl Iterator<Item = usize>,
    demand: impl Fn(usize) -> f64,
) {
    order.clear();
    order.extend(entered);
    order.sort_by(|&a, &b| demand(a).total_cmp(&demand(b)));
}

/// Marks the candidates, formation rows and the closing row that `u` violates; returns
/// whether any was newly marked.
fn mark_violated(
    candidates: &mut [Candidate],
    formation: &mut [(f64, bool)],
    coef: &[f64],
    closing: &mut Option<(f64, bool)>,
    closing_coef: &[f64],
    u: &[f64],
) -> bool {
    let mut any = false;
    if let Some((rhs, active)) = closing
        && !*active
        && closing_coef.iter().zip(u).map(|(a, b)| a * b).sum::<f64>() > *rhs
    {
        *active = true;
        any = true;
    }
    for c in candidates.iter_mut().filter(|c| !c.active) {
        if c.lhs(u) > c.rhs {
            c.active = true;
            any = true;
        }
    }
    for (row, (rhs, active)) in coef.chunks_exact(u.len()).zip(formation.iter_mut()) {
        if !*active && row.iter().zip(u).map(|(a, b)| a * b).sum::<f64>() > *rhs {
            *active = true;
            any = true;
        }
    }
    any
}

impl Fusion {
    /// The obstacles as the guidance sees them at `tick`: the scenario's truth in
    /// perfect-state mode, the estimator's tracks with lidar (SPEC §13).
    pub(super) fn update_obstacle_views(&mut self, tick: u64) {
        if self.cfg.avoid.is_none() {
            return;
        }
        let ws = &mut self.avoid;
        match self.cfg.mode {
            lasso_core::scenario::SensingMode::Perfect => {
                views_at(&self.cfg.obstacles, tick as f64 * self.cfg.dt_s, &mut ws.views)
            }
            lasso_core::scenario::SensingMode::Lidar => {
                ws.views.clear();
                ws.views.extend_from_slice(self.estimator.obstacle_views());
            }
        }
    }

    /// Gathers the rows that threaten at this tick (module documentation); returns whether
    /// there is any. `x` is the formation's virtual point.
    pub(super) fn avoid_threats(
        avoid: &mut AvoidWorkspace,
        cfg: &AvoidConfig,
        agents: &[AgentKin],
        x: Vec2,
        lambda: &[f64],
        target: &TargetView,
    ) -> bool {
        avoid.candidates.clear();
        avoid.formation.clear();
        avoid.closing = None;
        let n = agents.len();
        if avoid.views.is_empty() || n > crate::guidance::prioritised::AVOID_MAX_AGENTS {
            return false;
        }
        // Room for every row that could enter (each obstacle against every agent and chain
        // link) and the caging rows, so that no tick allocates once the first has run.
        let most = avoid.views.len() * (2 * n - 1);
        avoid.candidates.reserve(most.saturating_sub(avoid.candidates.len()));
        avoid.system.reserve(most + avoid.views.len() + 2 * n, 2 * n);
        avoid.formation_coef.reserve((2 * n * avoid.views.len()).saturating_sub(avoid.formation_coef.len()));
        avoid.order.reserve(avoid.views.len().saturating_sub(avoid.order.len()));
        avoid.closing_coef.reserve((2 * n).saturating_sub(avoid.closing_coef.len()));
        avoid.best.reserve((2 * n).saturating_sub(avoid.best.len()));
        avoid.one_sided = cfg.rows_one_sided;
        avoid.level1.reserve(most.saturating_sub(avoid.level1.len()));
        avoid.formation_rows.reserve(avoid.views.len().saturating_sub(avoid.formation_rows.len()));
        avoid.groups.reserve(avoid.views.len().saturating_sub(avoid.groups.len()));
        avoid.gather(agents, x, lambda, target, cfg);
        !(avoid.candidates.is_empty() && avoid.formation.is_empty() && avoid.closing.is_none())
    }

    /// The caging solution in `caging.u` (`free_ok`: whether it was solved) made to respect
    /// the threatening rows ([`Fusion::avoid_threats`]) that it violates. With `force` the
    /// prioritised solve runs even if none is violated (the gripping phase's stand-in for
    /// the brace release, see `Fusion::guide`). Returns whether it ran; then `caging.u`
    /// holds the prioritised solution and the agents an entered row touches are flagged.
    pub(super) fn avoid_caging(
        avoid: &mut AvoidWorkspace,
        n: usize,
        caging: &mut CagingWorkspace,
        free_ok: bool,
        force: bool,
        flags: &mut [u32],
    ) -> bool {
        if avoid.candidates.is_empty() && avoid.formation.is_empty() && avoid.closing.is_none() {
            return false;
        }
        if free_ok {
            if !mark_violated(
                &mut avoid.candidates,
                &mut avoid.formation,
                &avoid.formation_coef,
                &mut avoid.closing,
                &avoid.closing_coef,
                &caging.u,
            ) && !force
            {
                return false;
            }
        } else {
            avoid.candidates.iter_mut().for_each(|c| c.active = true);
            avoid.formation.iter_mut().for_each(|f| f.1 = true);
            if let Some(c) = avoid.closing.as_mut() {
                c.1 = true;
            }
        }
        let rows = &caging.system.rows;
        if rows.n_agents() != n {
            return false;
        }
        let mut solved = false;
        for _ in 0..ACTIVE_SET_ROUNDS {
            let sys = &mut avoid.system;
            sys.begin(2 * n);
            // Level 1: the avoidance rows that entered, and the chain links.
            if avoid.one_sided {
                // One-sided, the most demanding first (right side over norm, most negative
                // first), as the formation rows (module documentation).
                let candidates = &avoid.candidates;
                most_demanding_first(
                    &mut avoid.level1,
                    (0..candidates.len()).filter(|&k| candidates[k].active),
                    |k| {
                        let c = &candidates[k];
                        c.rhs / c.coef_i.iter().chain(&c.coef_j).map(|v| v * v).sum::<f64>().sqrt()
                    },
                );
                for &k in &avoid.level1 {
                    let c = &avoid.candidates[k];
                    sys.push_pair_upper(c.i, c.coef_i, c.j, c.coef_j, c.rhs);
                }
            } else {
                for c in avoid.candidates.iter().filter(|c| c.active) {
                    sys.push_pair(c.i, c.coef_i, c.j, c.coef_j, c.rhs);
                }
            }
            for p in rows.links.iter().filter(|p| p.i.abs_diff(p.j) == 1) {
                sys.push_pair(p.i, p.coef_i, p.j, p.coef_j, p.rhs);
            }
            // Level 2: the formation rows that entered, the cone row and the open end.
            // One-sided, the most demanding first (module documentation).
            let (formation, formation_coef) = (&avoid.formation, &avoid.formation_coef);
            most_demanding_first(&mut avoid.order, (0..formation.len()).filter(|&k| formation[k].1), |k| {
                let row = &formation_coef[2 * n * k..2 * n * (k + 1)];
                formation[k].0 / row.iter().map(|v| v * v).sum::<f64>().sqrt()
            });
            for &k in &avoid.order {
                sys.push_upper(avoid.formation[k].0)
                    .copy_from_slice(&avoid.formation_coef[2 * n * k..2 * n * (k + 1)]);
            }
            // The cone row waits while a formation row has entered (module documentation).
            if !avoid.formation.iter().any(|f| f.1) {
                sys.push(rows.cone_rhs).copy_from_slice(&rows.cone);
            }
            let o = &rows.open_end;
            sys.push_pair(o.i, o.coef_i, o.j, o.coef_j, o.rhs);
            // The closing row (`avoid.rs` §4), one-sided, last of level 2: it takes the
            // degree of freedom the rows above leave.
            if let Some((rhs, true)) = avoid.closing {
                sys.push_upper(rhs).copy_from_slice(&avoid.closing_coef);
            }
            // Level 3: the braces, except those of the agents an entered agent row touches: they
            // are released (virtual rows, as the grip phase releases its end braces), so
            // that the avoiding agent can give way without moving the whole rigid formation.
            let touched = |p: &crate::guidance::rows::PairRow| {
                avoid.candidates.iter().any(|c| c.active && c.i == c.j && (c.touches(p.i) || c.touches(p.j)))
            };
            for p in rows.links.iter().filter(|p| p.i.abs_diff(p.j) != 1 && !touched(p)) {
                sys.push_pair(p.i, p.coef_i, p.j, p.coef_j, p.rhs);
            }
            if sys.solve(&mut avoid.u).is_err() {
                break;
            }
            solved = true;
            avoid.best.clear();
            avoid.best.extend_from_slice(&avoid.u);
            if !mark_violated(
                &mut avoid.candidates,
                &mut avoid.formation,
                &avoid.formation_coef,
                &mut avoid.closing,
                &avoid.closing_coef,
                &avoid.u,
            ) {
                break;
            }
        }
        if !solved {
            return false;
        }
        caging.u.clear();
        caging.u.extend_from_slice(&avoid.best);
        for c in avoid.candidates.iter().filter(|c| c.active) {
            flags[c.i] |= command_flags::AVOIDING;
            flags[c.j] |= command_flags::AVOIDING;
        }
        if avoid.formation.iter().any(|f| f.1) || matches!(avoid.closing, Some((_, true))) {
            flags.iter_mut().for_each(|f| *f |= command_flags::AVOIDING);
        }
        true
    }

    /// End agent `k`'s grip command `uk` (its neighbour `m` with caging controls `u_m`)
    /// made to respect its avoidance rows (module documentation); `None` when none is
    /// violated (or none can be formed), so the grip law stands. `frames` are the ones the
    /// grip law was given, so its rows here are the very rows `uk` solved.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn avoid_grip(
        avoid: &mut AvoidWorkspace,
        cfg: &AvoidConfig,
        grip: &crate::guidance::GripParams,
        agents: &[AgentKin],
        frames: Option<&[AgentFrame]>,
        view: &TargetView,
        k: usize,
        m: usize,
        u_m: [f64; 2],
        uk: Option<[f64; 2]>,
        stab: Option<crate::guidance::rows::LinkStabiliser>,
    ) -> Option<[f64; 2]> {
        // The rows touching k, with the neighbour's controls on the right side.
        let moved = |c: &Candidate| {
            let (own, other, oc) =
                if c.i == k { (c.coef_i, c.j, c.coef_j) } else { (c.coef_j, c.i, c.coef_i) };
            let rhs = if other == k { c.rhs } else { c.rhs - (oc[0] * u_m[0] + oc[1] * u_m[1]) };
            (own, rhs)
        };
        let violated = |c: &Candidate| {
            let (own, rhs) = moved(c);
            uk.is_none_or(|u| own[0] * u[0] + own[1] * u[1] > rhs)
        };
        let mut any = false;
        for c in avoid.candidates.iter_mut() {
            c.active = c.touches(k) && violated(c);
            any |= c.active;
        }
        // The open-end floor (`avoid.rs` §5): k's half, when it threatens and `uk` breaks it.
        let n = agents.len();
        let mouth = (cfg.mouth_min_m > 0.0 && n >= 3)
            .then(|| {
                let (first, last) = (AgentFrame::of(&agents[0]), AgentFrame::of(&agents[n - 1]));
                let p = &cfg.params;
                mouth_rows(&first, &last, view, cfg.mouth_min_m, p.k1_link, p.k2_link).ok()
            })
            .flatten()
            .filter(|m| m.threatens(cfg.mouth_min_m, cfg.params.horizon_s))
            .map(|m| (if k == 0 { m.coef_first } else { m.coef_last }, m.rhs))
            .filter(|(c, rhs)| uk.is_none_or(|u| c[0] * u[0] + c[1] * u[1] > *rhs));
        if !any && mouth.is_none() {
            return None;
        }
        let (rows, y) = grip_rows_framed(agents, frames, view, k, m, u_m, grip, stab).ok()?;
        let speed = agents[k].speed_mps;
        let sys = &mut avoid.system;
        sys.begin(2);
        for c in avoid.candidates.iter().filter(|c| c.active) {
            let (own, rhs) = moved(c);
            sys.push_pair(0, own, 0, [0.0; 2], rhs);
        }
        sys.push_pair(0, rows[1], 0, [0.0; 2], y[1]);
        if let Some((coef, rhs)) = mouth {
            sys.push_pair(0, coef, 0, [0.0; 2], rhs);
        }
        let graze = saturate_graze(rows[0], y[0], speed, grip.max_graze_accel_mps2);
        sys.push_pair(0, rows[0], 0, [0.0; 2], graze);
        sys.solve(&mut avoid.u).ok()?;
        Some([avoid.u[0], avoid.u[1]])
    }
}
