//! Obstacle avoidance rows (SPEC §13): an agent against an obstacle, and a chain link
//! (i, i+1), which carries the rope, against an obstacle. Pure functions of one instant: no
//! allocation, no clock. The guidance uses the agent row in its miss-distance form (§1b)
//! and the link row (§2); `step/avoid.rs` decides when they enter, and `prioritised.rs`
//! solves them with the caging rows (the choice made from §3's options is argued there).
//!
//! Notation as in SPEC §2–§6. An obstacle o has centre p_o, constant velocity v_o (so
//! a_o = 0) and radius R_o, enlarged by the margin m: R̄_o = R_o + m. Coefficient pairs are
//! ordered (u_α, u_V), and for an agent with heading unit vector t = (cos α, sin α) and a
//! unit vector ν at angle θ_ν, a·ν = u_V cos(α − θ_ν) − V u_α sin(α − θ_ν)
//! = u_V (t·ν) + V u_α (t × ν) (SPEC §2 identity).
//!
//! # 1. Agent against obstacle
//!
//! The cone of SPEC §3 with O = agent i, T = obstacle o, R = R̄_o:
//! y_io = r² V_θ² / (V_θ² + V_r²) − R̄_o², with r, θ_io, V_r, V_θ of o seen from i.
//!
//! - **Threat**: y_io < 0 and V_r < 0 (a collision course with the enlarged disc). With
//!   V_r ≥ 0 the agent moves away and is no threat, whatever y_io.
//! - **Look-ahead**: |d + Δv t|² (d = p_o − p_i, Δv = v_o − v_i) is least at
//!   t_ca = −d·Δv / |Δv|² = −r V_r / (V_r² + V_θ²); the row enters only when t_ca ≤ the
//!   horizon T_h. Under the threat V_r < 0, so t_ca > 0.
//! - **Row**: ẏ_io = −K_o (y_io − w_o), w_o ≥ 0. The obstacle does not accelerate, so
//!   ẏ_io = −[∂y/∂V_θ a_i·e_θ + ∂y/∂V_r a_i·e_r] (SPEC §3: a_T − a_O), and the row is
//!   - coefficient of u_α,i: V_i [∂y/∂V_θ cos(α_i − θ_io) − ∂y/∂V_r sin(α_i − θ_io)],
//!   - coefficient of u_V,i: ∂y/∂V_θ sin(α_i − θ_io) + ∂y/∂V_r cos(α_i − θ_io),
//!   - right side: K_o (y_io − w_o),
//!
//!   that is A·U = −ẏ_io, SPEC §6's convention (the graze row with the obstacle in the
//!   target's place and no a_B term). The finite-difference test checks exactly this.
//! - **Degenerate**: V_r² + V_θ² = 0 (the agent moves with the obstacle) leaves y and t_ca
//!   undefined: [`AvoidError::NoRelativeVelocity`], never a NaN; so is r = 0
//!   ([`AvoidError::AtCentre`]).
//! - **Head-on** (V_θ → 0 while closing, the obstacle dead on the agent's path): y_io is
//!   least over the direction of the relative velocity there, so both partials vanish,
//!   ∂y/∂V_θ like V_θ and ∂y/∂V_r like V_θ², while the right side stays near −K_o R̄_o²:
//!   the demanded turn grows like 1/V_θ, exactly as the grip row's does (SPEC §6).
//!   |V_θ| / |V| ≤ [`HEAD_ON_RATIO`] is [`AvoidError::HeadOn`]. Near it the demand must be
//!   capped when wired (grip.rs's `saturate_graze` does this for the graze row), or the
//!   row taken on the signed miss distance b = r V_θ / |V| instead (y_io = b² − R̄_o², so
//!   ẏ = 2 b ḃ): ∂b/∂V_θ = r V_r² / |V|³ and ∂b/∂V_r = −r V_θ V_r / |V|³ do not vanish at
//!   V_θ = 0, and ḃ = −K (b − sign(b) √(R̄_o² + w_o)) picks a side. That is the same row
//!   divided by 2b; it is not built here.
//!
//! # 1b. The same row on the miss distance, with a side (what the guidance uses)
//!
//! y_io = b² − R̄_o² with b = r V_θ / |V| (|V|² = V_r² + V_θ²) the signed miss distance:
//! b = (d × Δv) / |Δv| with d = p_o − p_i, Δv = v_o − v_i, and the obstacle's position
//! relative to the agent at closest approach is −b n̂, n̂ = Δv / |Δv| turned by +90°. The
//! cone form drives |b| up on the side the miss already is; near head-on that side is a
//! coin toss, and for an agent of the chain the wrong side puts the obstacle across a rope
//! link. So the guidance chooses the side: the obstacle is to pass on the side of the agent
//! that a unit vector `outward` points to (away from the formation's virtual point X: the
//! obstacle then passes outside the chain), σ = −sign(n̂·outward), and asks for
//! σ ḃ = −K_o (σ b − b*) with b* = √(R̄_o² + w_o), the reference of §1 (y = w_o ⟺ |b| = b*).
//! w_o > 0 matters here: with b* = R̄_o the miss would only approach the threat's boundary,
//! and the row would stay in until the closest approach. b is constant along straight
//! motion, and by SPEC §2 with
//! a_T − a_O = −a_i
//!
//! ```text
//!   ∂b/∂V_θ = r V_r² / |V|³,   ∂b/∂V_r = −r V_θ V_r / |V|³,
//!   ḃ = −[∂b/∂V_θ a_i·e_θ + ∂b/∂V_r a_i·e_r],
//! ```
//!
//! so the row is §1's with b's partials in place of y's, times σ:
//! coefficient of u_α,i: σ V_i [∂b/∂V_θ cos(α_i − θ_io) − ∂b/∂V_r sin(α_i − θ_io)], of
//! u_V,i: σ [∂b/∂V_θ sin(α_i − θ_io) + ∂b/∂V_r cos(α_i − θ_io)], right side
//! K_o (σ b − b*): A·U = −σ ḃ. It enters on §1's threat (y_io < 0 ⟺ |b| < R̄_o, V_r < 0,
//! inside the horizon). At head-on (V_θ = 0) ∂b/∂V_θ = r / |V| does not vanish: the
//! degeneracy of §1 is gone, and no cap is needed there (the guidance caps every row's
//! demand anyway). Where the miss is on the chosen side already the row is §1's divided by
//! 2 |b|, up to the reference. The finite-difference test
//! checks −σ ḃ = A·U.
//!
//! # 2. Chain link against obstacle (the derivation SPEC §13 asks for)
//!
//! Agents i and j = i + 1. Let D = p_j − p_i, L = |D|, e = D / L, n = (−e_y, e_x) (so
//! e × n = 1), q = p_o − p_i, and the along-link coordinate s = e·q, μ = s / L. The foot of
//! the perpendicular from p_o lies strictly inside the segment when 0 < μ < 1; then the
//! distance to the segment is |h| with h = n·q = e × q = −(p_o − p_i) × e_ij (SPEC §13's form),
//! and the clearance is d = |h| − R̄_o = σ h − R̄_o with σ = sign h, constant while h ≠ 0.
//! ν = σ n is the unit normal of the link pointing at the obstacle.
//!
//! The link's bearing turns at ω = V_θ,ij / L with V_r,ij = e·Ḋ, V_θ,ij = n·Ḋ, Ḋ = v_j − v_i
//! (SPEC §2), so ė = ω n, ṅ = −ω e, and by SPEC §2
//! ω̇ = (n·(a_j − a_i) − 2 ω V_r,ij) / L (the open-end row's θ̈ of SPEC §5.3). With
//! q̇ = v_o − v_i and q̈ = −a_i (a_o = 0):
//!
//! ```text
//!   ḣ = ṅ·q + n·q̇ = −ω s + n·q̇
//!   ṡ = ė·q + e·q̇ = ω h + e·q̇
//!   ḧ = −ω̇ s − ω ṡ − ω e·q̇ + n·q̈
//!     = −μ n·(a_j − a_i) + 2 μ ω V_r,ij − ω² h − 2 ω e·q̇ − n·a_i
//!     = −n·[(1 − μ) a_i + μ a_j] + κ,     κ = 2 ω (μ V_r,ij − e·q̇) − ω² h.
//! ```
//!
//! The controls enter only through the acceleration of the link's point at the foot,
//! a_P = (1 − μ) a_i + μ a_j, along the normal, as one expects of a rigid segment. Then
//! ḋ = σ ḣ and d̈ = σ ḧ = −ν·a_P + σ κ. Asking for the second-order law of the open-end
//! row (SPEC §5.3), d̈ = −K₁ ḋ − K₂ (d − d_ref), with a reference clearance d_ref ≥ 0, gives
//! ν·a_P = σ κ + K₁ ḋ + K₂ (d − d_ref), a row that touches agents i and i + 1 only:
//!
//! - coefficient of u_α,i: (1 − μ) V_i (t_i × ν) = −(1 − μ) V_i sin(α_i − θ_ν);
//!   of u_V,i: (1 − μ) (t_i·ν) = (1 − μ) cos(α_i − θ_ν);
//! - coefficient of u_α,j: μ V_j (t_j × ν) = −μ V_j sin(α_j − θ_ν);
//!   of u_V,j: μ (t_j·ν) = μ cos(α_j − θ_ν);
//! - right side: σ κ + K₁ ḋ + K₂ (d − d_ref), with ḋ = σ (n·q̇ − ω s) and
//!   σ κ = 2 ω σ (μ V_r,ij − e·q̇) − ω² |h|.
//!
//! So A·U = σ κ − d̈ (the finite-difference test checks d̈ = σ κ − A·U). Right sides are
//! positive when the link is safe, as for the agent row. K₁ = 2 √K₂ is critically damped.
//!
//! - **Threat** (the link's analogue of §1's): closing, ḋ < 0, and the time to come down to
//!   d_ref at the present rate, (d − d_ref) / (−ḋ), inside the horizon (≤ 0 when already
//!   inside d_ref). A link opening (ḋ ≥ 0) is no threat.
//! - **Foot outside the segment** (μ ≤ 0 or μ ≥ 1): the nearest point of the link is the
//!   end agent i (μ ≤ 0) or j (μ ≥ 1), the clearance is that agent's point clearance
//!   |p_o − p_k| − R̄_o, and the link row becomes the agent row of §1 for that agent: the
//!   link function reports [`LinkFoot::AtAgent`] and emits no row of its own, and
//!   [`avoidance_rows`] leaves it to the agent's threat test. (At μ → 0 the link row is
//!   continuous with a second-order law on the point distance, ν·a_i = …, but an agent
//!   is guarded by its cone, which looks ahead, so one law per agent is kept.)
//! - **Degenerate**: L = 0 ([`AvoidError::DegenerateLink`]); h = 0 with the foot inside,
//!   the obstacle's centre on the rope, where ν is undefined ([`AvoidError::CentreOnLink`];
//!   the referee has already called a collision there).
//!
//! # 3. Priority (SPEC §13), and why the structured solve still applies
//!
//! Levels: (1) avoidance rows and the chain links (the rope cannot stretch, and a collision
//! ends the run); (2) the cone row and the open end; (3) the braces, which are virtual.
//! Caging has 2n − 1 rows for 2n unknowns, one degree of freedom to spare. One avoidance
//! row makes the system square and, generically, still exactly solvable: every row holds
//! and priority does not matter. From two on there are more rows than unknowns and the
//! lowest level must give. The two textbook answers:
//!
//! - **Null-space projection** (Siciliano & Slotine 1991): U₁ = A₁⁺ Y₁, N₁ = I − A₁⁺ A₁,
//!   U₂ = U₁ + (A₂ N₁)⁺ (Y₂ − A₂ U₁), and so on. For equality rows it gives the same
//!   answer as the prioritised (lexicographic) least squares: level 1 exactly, level 2 as
//!   well as level 1 allows, then level 3. Forming N₁ is a dense 2n × 2n matrix, O(n²)
//!   at least; done as the Householder QR of Aᵀ with its columns in priority order it is
//!   the same projection without N₁ (the trailing reflectors span the part of A₂ᵀ outside
//!   the range of A₁ᵀ), and a dependent lower row shows as a small |R_kk| in its own block.
//!   But the level-2 cone row is dense: placed before the braces it fills every brace
//!   column of the QR with a rank-one term, which an O(n) solve would have to carry as a
//!   low-rank correction: a new solver.
//! - **Weighted least squares** (rows scaled w₁ ≫ w₂ ≫ w₃) keeps the band exactly but only
//!   approaches the priority as the weight ratios grow, and squares their effect on the
//!   conditioning that SPEC §5 already has to manage (σ_min / σ_max ≈ 4e-4 unnormalised).
//!
//! (What was built, `prioritised.rs`: the Householder/Gram–Schmidt QR of Aᵀ in priority
//! order, dense, at the ticks a row has entered, with a small damping per new direction;
//! the braces of an agent whose agent row entered are released. The note below was the
//! plan before it.)
//!
//! The recommendation for wiring (the next step) was a prioritised least squares whose
//! lowest level is solved on a subset, **prioritise by release**: with k active avoidance
//! rows, release k − 1 braces (those touching the threatened agents or links first, then
//! the nearest), so that levels 1 and 2 plus the kept braces are again at most 2n rows, and
//! solve that by the existing minimum-norm solve; if levels 1 and 2 alone are rank-deficient
//! (an avoidance row against the cone row), release the open-end and then the cone row
//! before any avoidance row. Every kept row then holds exactly, a higher level never trades
//! against a lower one, and only virtual rows are given up, as the grip phase already does
//! with its end braces. It is not the lexicographic least squares of level 3 (that would
//! spread the error over all braces rather than drop some), which is acceptable for rows
//! that are virtual; a dense null-space projection (SVD, small n) is the oracle to test it
//! against, on levels 1 and 2.
//!
//! Two things the wiring must add that these pure rows do not decide: hysteresis on entry
//! and exit (a row that drives y_io up to w_o ≥ 0 ends its own threat, and without a band
//! the cone row turns the agent straight back, so rows would chatter at the step rate), and
//! the cap near head-on (§1).
//!
//! **Band.** An agent row touches the two columns of one agent, a link row the four of
//! agents i and i + 1: the columns a chain link (i, i + 1) already occupies. As columns of
//! Aᵀ sorted by their first agent among the link columns, each has its non-zeros in the
//! rows of at most two adjacent agents, so Aᵀ stays banded (bandwidth grows by the number of
//! rows sharing an agent, O(1)), the Householder QR keeps its O(n) cost and fill stays in
//! the band, and the border is still the cone and open-end rows. structured.rs hard-codes
//! today's pattern (two link columns per agent, column c in rows c − 1 … c + 4); it needs a
//! per-column row window (first row, length) instead of the fixed offsets to take them,
//! and a released brace simply leaves its column out. O(n) per step, plus O(1) per
//! avoidance row.
//! # 3. The formation against an obstacle (what lets a roped chain go round it whole)
//!
//! The rows of §1 and §2 keep each agent and each chain link off the disc, but they act only
//! inside the horizon, one agent or link at a time, and on the side each finds: a chain whose
//! path crosses an obstacle has to bend round it agent by agent, the braces give way, and the
//! formation folds or loses its speed (issue 14's campaigns: 73 of 200 runs timed out, 43
//! ended in agent collisions). A roped chain cannot let an obstacle through between two
//! agents, and one that enters the open end hits the chain from inside; so the formation has
//! to pass every obstacle on one side, whole. This row asks exactly that of the virtual point
//! X = Σ λ_i p_i (SPEC §4), early, as one rigid body.
//!
//! With d = p_o − X, Δv = v_o − v_X, Δv̂ = Δv / |Δv|, X's signed miss is b = (d × Δv) / |Δv|
//! (§1b with X for the agent). If the formation keeps its shape and its velocity, agent i at
//! X + δ_i misses by b_i = ((d − δ_i) × Δv) / |Δv| = b − δ_i × Δv̂. So every agent, and with
//! them every chain link (a segment between two of them), passes on side σ ∈ {+1, −1} at
//! least R̄_o from the centre exactly when σ b ≥ R̄_o + ρ_σ with
//! ρ_σ = max_i σ (δ_i × Δv̂) ≥ 0 (≥ 0 because Σ λ_i δ_i = 0): the formation's half-width
//! across its relative path on that side. The side is the one that asks the least,
//! σ = argmin (R̄_o + ρ_σ − σ b) (ties +1); as the row acts that side's deficit only falls,
//! so the choice does not flip back.
//!
//! - **Threat**: the deficit R̄_o + ρ_σ − σ b > 0 while X closes on the obstacle (V_r < 0)
//!   with its closest approach −r V_r / |V|² inside the formation's horizon. The caller also
//!   asks that the obstacle be nearer to X than the target's edge: the formation must get
//!   round what lies between it and the target, and near the target the agents' own rows
//!   keep them clear (a formation that encloses the target cannot pass an obstacle beside
//!   it whole).
//! - **Row**: σ ḃ = −K_f (σ b − b*), b* = √((R̄_o + ρ_σ)² + w_o) (§1's reference with the
//!   formation's width), as an inequality: the miss grows at least this fast. ρ_σ enters
//!   only the reference: the row sets X's rate, not the shape's. By SPEC §2 with
//!   a_T − a_O = −a_X and a_X = Σ λ_i a_i (SPEC §4),
//!
//!   ```text
//!     −σ ḃ = σ Σ_i λ_i [∂b/∂V_θ a_i·e_θ + ∂b/∂V_r a_i·e_r]
//!   ```
//!
//!   with e_r, e_θ and b's partials (§1b) of the obstacle seen from X. Agent i's coefficients
//!   are §1b's for agent i's own heading, times λ_i: of u_α,i
//!   σ λ_i V_i [∂b/∂V_θ cos(α_i − θ_Xo) − ∂b/∂V_r sin(α_i − θ_Xo)], of u_V,i
//!   σ λ_i [∂b/∂V_θ sin(α_i − θ_Xo) + ∂b/∂V_r cos(α_i − θ_Xo)]; right side K_f (σ b − b*).
//!   It is dense, like the cone row of X (SPEC §5.1), which it stands beside: the two set
//!   a_X along two directions, and the rigid links carry it to every agent. The
//!   finite-difference test checks −σ ḃ = A·U on X's true motion.
//!
//! # 3b. One side for obstacles the formation cannot pass between
//!
//! `guidance.obstacle_formation_common_side` (false by default, on in the campaign bases). Each
//! formation row of §3 picks the side that asks *it* the least. Two obstacles that lie on
//! either side of X's path then get opposite sides, σ_o = +1 and σ_p = −1: the rows ask σ_o ḃ_o
//! ≥ … and σ_p ḃ_p ≥ …, and while the two obstacles are seen from X along nearly the same
//! relative path (static obstacles: the same Δv̂), ḃ_o ≈ ḃ_p, so the two rows ask a_X in
//! opposite directions. One-sided and most demanding first (`step/avoid.rs`), the row met first
//! is the more demanding one, its solution breaks the other, and when the demands are close the
//! order swaps from tick to tick. Issue 14's 3-obstacle campaign, `--seed 8`, run
//! 3024104289975408929: obstacles 2 and 3 (centres 15.0 m apart, their enlarged discs' gap 9 m,
//! far less than the formation's width, ≈ 25 m) on either side of X's path; from 4.6 s the two
//! formation rows (right sides −31.4 and −27.1 at 6.00 s) win on alternate ticks, the solution
//! swings between u_α,1 = +3.3 and −4.1 rad/s, agent 4's u_α alternates between about +1.5 and
//! −1.1 rad/s, and over 4.6–6.6 s its heading turns by 37° only, nearly head-on into obstacle 2
//! at 7.5 m/s (V_r −7.3 m/s); from 6.65 s, 2.8 m from the enlarged disc, u_α,4 holds +1.0–1.6
//! rad/s, too late: 0.002 m inside the disc at 7.40 s.
//!
//! A formation of width W = ρ₊ + ρ₋ (across Δv̂, §3) passes between two discs of radii R̄_o
//! and R̄_p only through their gap across its path, and that gap is at most the gap between
//! the discs, g = |p_o − p_p| − R̄_o − R̄_p. So when g < W (W the larger of the two rows'
//! widths) no way between exists and the formation has to pass both on one side. The
//! members are the obstacles that §3 would consider (nearer to X than the target's edge)
//! and that X closes on within the formation's horizon (V_r < 0, −r V_r / |V|² ≤ T_f),
//! *whatever their deficit*; joining such pairs (transitively) gives groups, and a group
//! takes the one side σ_g that asks the least of its members together, the side whose
//! largest deficit is the smallest:
//!
//! ```text
//!   σ_g = argmin_σ max_{o ∈ g} (R̄_o + ρ_σ,o − σ b_o)      (ties +1, as §3's)
//! ```
//!
//! Every member short of its miss on σ_g (deficit on σ_g > 0: §3's threat on that side)
//! gets §3's row on side σ_g (coefficients times σ_g, right side K_f (σ_g b_o − b*_o) with
//! b*_o from ρ_σg,o); a member already clear on σ_g gets none. A member whose own side was
//! the other one still threatens: on σ_g its deficit is the larger of its two, so still
//! positive. As the rows act, σ_g b_o grows for the members (alike for obstacles seen from
//! X along nearly one Δv̂, as static ones are), so the deficits on σ_g fall and those on
//! −σ_g grow: the choice does not flip back (§3's argument, for the group's maximum). A member alone in its group keeps §3's row and side, so the key changes
//! nothing where no two obstacles that X closes on are nearer each other than the
//! formation's width.
//!
//! Why members regardless of their deficit: with only the threatening obstacles (a
//! positive deficit on their own side) as members, an obstacle that the formation is just clearing
//! enters and leaves the group from tick to tick, and with it the group's side (run
//! 9068444049632341199, `--seed 4`: obstacles 1, 2, 3 pairwise closer than the formation's
//! 25 m width; obstacle 2's deficit on its own side σ = −1 is 0.02–0.21 m on the ticks it
//! threatens; with it the group's largest deficits are 30.9 m (σ = +1) against 27.7 m
//! (σ = −1), without it 10.2 against 27.4 m, so the side swung tick by tick (2.96–3.03 s,
//! the solution's u_α,1 +0.8 / −1.1 rad/s) and agent 1 met obstacle 1 at 4.90 s). X's
//! closing within the horizon does not depend on the side, and a member clear on σ_g adds
//! no row, so the group and its side change only as X's relative path does.
//!
//! # 4. X closing on the target (what gives back the speed a detour cost)
//!
//! The cone row of X (SPEC §5.1) sets only the *direction* of X's relative velocity: it
//! drives y_X to w < 0, which SPEC §3 reads as a collision course only together with
//! V_r,X < 0. Its minimum-norm solution asks for no more speed than that direction needs.
//! In the empty world the agents start at twice the target's speed and never lose it; a
//! formation that has braked round obstacles (a link row against an obstacle broadside to
//! it is met by braking, and the rigid links carry that to every agent) keeps whatever
//! speed it has left, and y_X can sit at w with V_r,X ≈ 0 or > 0: X trailing the target
//! at its speed, or falling behind (issue 14's 3-obstacle campaign: 7 of the 8 timeouts
//! of the perfect-state base, the agents at 4.3–5.0 m/s against the target's 5 for the
//! last 15 s, V_r,X between −0.1 and +1.0 m/s). This row asks X to close at least at V_c:
//!
//! - **Threat**: V_r,X > −V_c, while the target lies outside the disc round X that holds
//!   the formation, r_X > R + max_i |p_i − X| (inside it the cage is closing round the
//!   target, and X on the target's centre has no line of sight: there the row asked X on
//!   through the centre, and two runs of the campaign diverged at r_X < 1 m with the open end
//!   torn to 60–170 m), while caging and while gripping. While gripping the end
//!   agents follow their own law (SPEC §6), so the row acts through the inner agents, which
//!   keep their caging controls, and the end agents' link rows to their neighbours carry it
//!   on. In the empty world X closes at 13–15 m/s up to contact (thesis-obstacles.toml,
//!   13.75 s), so a V_c of a few m/s never binds there.
//! - **Row**: V̇_r,X ≤ −K_c (V_r,X + V_c), one-sided. By SPEC §2 with O = X, T = B,
//!   V̇_r,X = V_θ,X² / r_X + (a_B − a_X)·e_r, a_X = Σ λ_i a_i (SPEC §4) and
//!   a_i·e_r = u_V,i cos(α_i − θ_X) − V_i u_α,i sin(α_i − θ_X) (SPEC §2 identity); the
//!   target's a_B·e_r = −a_B sin(β − θ_X). So with A·U = −a_X·e_r:
//!   - coefficient of u_α,i: λ_i V_i sin(α_i − θ_X);
//!   - coefficient of u_V,i: −λ_i cos(α_i − θ_X);
//!   - right side: −K_c (V_r,X + V_c) − V_θ,X² / r_X + a_B sin(β − θ_X),
//!
//!   and A·U ≤ rhs ⟺ V̇_r,X ≤ −K_c (V_r,X + V_c). The finite-difference test checks
//!   V̇_r,X = V_θ,X² / r_X + a_B·e_r + A·U on the true motion of the agents and the target.
//!   It is dense, as the cone row is, and it stands beside it at level 2: with the cone
//!   row it fixes a_X along e_r and, through ẏ_X, along e_θ, which the caging rows leave
//!   to the spare degree of freedom (2n − 1 rows for 2n unknowns, SPEC §5); every agent
//!   gets the same acceleration along the line of sight through the rigid links.
//!
//! # 5. The open end kept open while the target is still off (gripping among obstacles)
//!
//! From t_grip on each end agent grazes the target (SPEC §6) and the open end (1, n) closes
//! at a rate set by the end agents' turn, not by the range. A formation that brakes for an
//! obstacle while gripping (the rigid chain carries a link row's braking to every agent)
//! keeps closing its open end while the target is still 20–35 m off, and the end agents meet
//! short of it (issue 14's campaign: all 5 agent collisions of the perfect-state base were
//! agents 1 and n). A roped cage that closes before the target is in it has failed, so the
//! end agents are to keep the open end at least r_min wide while the target's centre is
//! farther than r_min from the open end's midpoint: a one-sided second-order row, the
//! link row's law (§2) on the open end's length, shared half and half by the two end agents
//! (each solves its own 2 × 2 system, SPEC §6, without the other's command).
//!
//! With D = p_n − p_1, r = |D|, e = D / r, V_r = e·(v_n − v_1), V_θ = e × (v_n − v_1),
//! SPEC §2 gives r̈ = V_θ² / r + e·(a_n − a_1). Asking r̈ ≥ −K₁ V_r − K₂ (r − r_min) of the
//! pair, each end agent takes half:
//!
//! ```text
//!   agent 1:   e·a_1 ≤ ½ (K₁ V_r + K₂ (r − r_min) + V_θ² / r)
//!   agent n:  −e·a_n ≤ ½ (K₁ V_r + K₂ (r − r_min) + V_θ² / r)
//! ```
//!
//! and the two together give the pair's law. With a_k·e = u_V,k cos(α_k − θ_1n)
//! − V_k u_α,k sin(α_k − θ_1n) (SPEC §2 identity): agent 1's coefficients are
//! (−V_1 sin(α_1 − θ_1n), cos(α_1 − θ_1n)), agent n's (V_n sin(α_n − θ_1n),
//! −cos(α_n − θ_1n)), both with the right side above. The finite-difference test checks
//! r̈ = V_θ² / r − (A_1·U_1 + A_n·U_n). **Threat**, as the link row's (§2): the target's
//! centre farther than r_min from the midpoint, and closing (V_r < 0) with
//! (r − r_min) / (−V_r) inside the horizon (≤ 0 once narrower than r_min), and sooner than
//! the target's centre comes within r_min of the midpoint at its present rate ρ̇ (the open
//! end may close as fast as the target comes in, not faster): (r − r_min)(−ρ̇) <
//! (ρ − r_min)(−V_r), ρ the distance; always when the target does not come in (ρ̇ ≥ 0) or
//! the open end is already narrower than r_min.
//!
//! # 6. The distance floor (what keeps a slow agent out of the margin)
//!
//! The agent row of §1b sets the *direction* of the agent's motion relative to the
//! obstacle, through the miss b; it has no term in the distance itself, and its threat
//! gate is the time to closest approach. A swarm that has braked to a crawl beside an
//! obstacle (issue 14's 3-obstacle campaign, `--seed 3`: 5 of 7 obstacle collisions in the
//! caging phase, every agent below 1–4 m/s) defeats both: at 0.2 m/s the closest approach
//! of an agent 1 m from the enlarged disc is 5 s or more off (outside the horizon), and
//! once the agent is inside R̄_o the miss |b| ≤ r < R̄_o < b* can never reach the
//! reference, so the row asks its cap of a turn that, at V_i → 0, is a turn rate of
//! tens of rad/s (the lateral coefficient is V_i times b's partials) and little motion:
//! the agent chatters in heading and creeps in; when the formation accelerates again it is
//! already past the margin. What is missing is a law on the distance, the point limit
//! (μ → 0) of the link row of §2. With q = p_o − p_i, ρ = |q|, ν = q / ρ (towards the
//! obstacle), the distance to the enlarged disc d = ρ − R̄_o, and V_r, V_θ of the obstacle
//! seen from the agent (SPEC §2, O = agent i, T = obstacle o, a_o = 0):
//!
//! ```text
//!   ḋ = V_r,   d̈ = V_θ² / ρ + ν·(a_o − a_i) = V_θ² / ρ − ν·a_i.
//! ```
//!
//! The link row's second-order law, as a floor, d̈ ≥ −K₁ ḋ − K₂ (d − d_ref) (K₁ = 2 √K₂,
//! critically damped, so that d never undershoots d_ref from a state that honours it),
//! reads
//!
//! ```text
//!   ν·a_i ≤ V_θ² / ρ + K₁ V_r + K₂ (d − d_ref),
//! ```
//!
//! with ν·a_i = u_V,i (t_i·ν) + V_i u_α,i (t_i × ν) (SPEC §2 identity): coefficient of
//! u_α,i V_i (t_i × ν) = −V_i sin(α_i − θ_io), of u_V,i t_i·ν = cos(α_i − θ_io); right
//! side V_θ² / ρ + K₁ V_r + K₂ (d − d_ref). So A·U = V_θ² / ρ − d̈ (the finite-difference
//! test checks d̈ = V_θ² / ρ − A·U). Unlike §1b's lateral coefficient the longitudinal
//! one does not vanish with V_i: a crawling agent that heads in is made to brake, one that
//! heads out to speed up, and one broadside to turn. d_ref = 0, the enlarged disc's edge.
//!
//! - **Threat**: the agent inside d_ref, i.e. inside the enlarged disc (d_ref = 0): the
//!   floor is the backstop for the margin, and outside it the agent row of §1b, which
//!   looks ahead and turns rather than brakes, does the avoiding alone. The caller takes it
//!   one-sided: it enters only when the command without it breaks the floor, and then
//!   beside the agent row, at level 1 (a far agent is never pulled towards the obstacle).
//!   The link row's gate (closing on d_ref within the horizon) was tried and not kept: the
//!   floor then binds on every approach, brakes the formation at the rigid links and
//!   releases braces (issue 14's 3-obstacle campaign, seeds 1–5: 52–57 % contact with
//!   K₂ = 1, 66–73 % with K₂ = 4, 86–93 % with K₂ = 36, against 93–99.5 % without the
//!   floor), and so was a band d < 0.3 m or 1 m beyond the enlarged disc (fewer contacts,
//!   no fewer collisions). K₂ is `guidance.obstacle_distance_k` (0, off, by default).
//! - **Not kept either**: dropping the agent row of §1b inside the enlarged disc, where its
//!   reference cannot be reached (seeds 1–5: 7–8 obstacle collisions against 3 with it).
//! - **Degenerate**: ρ = 0 ([`AvoidError::AtCentre`], a collision already).
//!
//! # 7. The link row's stopping gain (what keeps a link that enters fast out of the margin)
//!
//! The link row of §2 exists only while the foot of the perpendicular lies inside the
//! segment. A link that pivots about an end agent that has just passed an obstacle sweeps
//! onto it: its foot slides in from beyond the end (μ from > 1 down through 1) with the link
//! already near the enlarged disc and closing fast. Issue 14's 3-obstacle campaign, `--seed
//! 3`, run 6214589042339750664: the foot of link (3, 4) enters at 7.44 s with d = 0.47 m and
//! ḋ ≈ −3.6 m/s. The row then asks exactly its law, d̈ = −K₁ ḋ − K₂ d with K₂ = 1, K₁ = 2,
//! whose solution from there, e(t) = (e₀ + (ė₀ + ω e₀) t) e^(−ωt) (e = d − d_ref, ω = √K₂),
//! has its least value at t = ė₀ / (ė₀ + ω e₀) = 1.15 s, e = −0.99 m: the referee's collision
//! at 8.25 s, d = −1.00 m, to the centimetre. The law holds; its gain is too low for the state
//! it is entered in.
//!
//! The critically damped law never carries e below 0 from (e₀ > 0, ė₀ < 0) exactly when
//! ė₀ + ω e₀ ≥ 0 (then both terms of e(t) stay ≥ 0), that is ω ≥ −ė₀ / e₀. So the row takes
//!
//! ```text
//!   ω = max(√K₂, c (−ḋ) / (d − d_ref))   while closing outside d_ref (ḋ < 0, d > d_ref),
//!   ω = max(√K₂, √K₂,floor)              inside d_ref (d ≤ d_ref),
//!   ω = √K₂                               otherwise,
//!   right side  σ κ + 2 ω ḋ + ω² (d − d_ref)    (§2's with K₁ = 2 ω, K₂ = ω²),
//! ```
//!
//! re-evaluated every tick, with c = `guidance.obstacle_link_stop` (0 keeps §2's gains) and
//! K₂,floor the distance floor's gain (§6; inside the margin the link is held as firmly as
//! an agent). Where the stopping term is the larger, ë = −2ωė − ω² e = (2c − c²) ė²/e, so
//! r = ė/e obeys ṙ = (ë e − ė²)/e² = −(c − 1)² r². With c = 1, r and so ω stay constant: e
//! decays like e^(−ωt) and d reaches d_ref only asymptotically, the demanded relative
//! acceleration ė²/e being twice the constant deceleration that stops exactly at d_ref.
//! With c ≠ 1, r runs off to −∞ in a finite time T, e ∝ (T − t)^(1/(c−1)²) reaches d_ref
//! then, with a vanishing rate only for 1 < c < 2 and crossing it for c ≥ 2 (c = 2: ë = 0,
//! the link coasts into the margin). So c = 1 is the value the derivation gives (the
//! campaign: c = 1 / 1.5 / 2 with the one-sided rows, perfect state, seeds 1–8: 2 / 1 / 5
//! obstacle collisions, 1567 / 1563 / 1562 contacts; lidar c = 1 / 1.5: 3 / 4, 1560 / 1554). The coefficients are §2's, unchanged (the gain
//! enters only the right side), so §2's finite-difference test covers the row; the test of
//! this section integrates the law from random entry states and checks that with c = 1 it
//! never passes d_ref, and that with c = 2.5 it does. The cap of every row (`obstacle_max_accel_mps2`) still bounds the demand.

use super::rows::{AgentFrame, LinkStabiliser, link_row_frames};
use lasso_core::Vec2;
use lasso_core::cone::{Cone, ConeError};
use lasso_core::kinematics::{LineOfSight, RelativeState, weighted_sum};
use lasso_core::obstacle::Obstacle;
use thiserror::Error;

/// An obstacle as the guidance sees it at one instant: the scenario's truth in perfect-state
/// mode, a track otherwise.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObstacleView {
    /// Centre, m.
    pub position: Vec2,
    /// Constant velocity, m/s.
    pub velocity: Vec2,
    /// Radius R_o, m (a track's uncertainty can be added here by the caller).
    pub radius_m: f64,
}

impl ObstacleView {
    /// The scenario obstacle `o` at time `t_s` (SPEC §13: p_o(t) = p_o(0) + v_o t).
    pub fn at(o: &Obstacle, t_s: f64) -> ObstacleView {
        ObstacleView { position: o.centre_at(t_s), velocity: o.velocity_mps, radius_m: o.radius_m }
    }
}

/// Gains, references and the look-ahead of the avoidance rows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AvoidParams {
    /// m, the clearance kept beyond R_o: R̄_o = R_o + m, metres (`[guidance] obstacle_margin_m`).
    pub margin_m: f64,
    /// K_o of the agent row, 1/s.
    pub k_agent: f64,
    /// w_o ≥ 0, the agent row's reference for y_io, m².
    pub w_agent_m2: f64,
    /// K₁ of the link row, 1/s.
    pub k1_link: f64,
    /// K₂ of the link row, 1/s².
    pub k2_link: f64,
    /// d_ref ≥ 0, the link row's reference clearance beyond R̄_o, m.
    pub link_clearance_ref_m: f64,
    /// The look-ahead horizon T_h, s.
    pub horizon_s: f64,
}

/// Why an avoidance row could not be formed (SPEC §11: detected, never a NaN).
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum AvoidError {
    /// The agent moves with the obstacle: V_r² + V_θ² = 0, the cone and the time to
    /// closest approach are undefined.
    #[error("no relative velocity between agent and obstacle (|V| = {speed_mps:e} m/s)")]
    NoRelativeVelocity {
        /// The relative speed, m/s.
        speed_mps: f64,
    },
    /// Closing straight at the obstacle's centre (|V_θ| / |V| at or below [`HEAD_ON_RATIO`]):
    /// y is least there over the direction of the relative velocity, so the row's
    /// coefficients vanish like V_θ while its right side stays near −K_o R̄_o².
    #[error("closing head-on at the obstacle's centre (|V_θ| / |V| = {ratio:e})")]
    HeadOn {
        /// |V_θ| / |V|.
        ratio: f64,
    },
    /// The agent sits on the obstacle's centre: no line of sight.
    #[error("agent at the obstacle's centre")]
    AtCentre,
    /// The link's two agents coincide.
    #[error("chain link of zero length")]
    DegenerateLink,
    /// The obstacle's centre lies on the link: the link's normal toward it is undefined.
    #[error("obstacle centre on the chain link")]
    CentreOnLink,
    /// A non-finite input.
    #[error("non-finite input to an avoidance row")]
    NonFinite,
}

impl From<ConeError> for AvoidError {
    fn from(e: ConeError) -> Self {
        match e {
            ConeError::NoRelativeVelocity { speed_mps } => AvoidError::NoRelativeVelocity { speed_mps },
            ConeError::NonFinite => AvoidError::NonFinite,
        }
    }
}

/// |V_θ| / |V| at or below which a closing agent is head-on ([`AvoidError::HeadOn`]); the
/// grip law's singular ratio (SPEC §6), for the same reason.
pub const HEAD_ON_RATIO: f64 = super::grip::GRIP_SINGULAR_RATIO;

/// The agent-against-obstacle row (§1 of the module docs) with the geometry it came from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AgentObstacleRow {
    /// Coefficients (u_α, u_V) of the agent.
    pub coef: [f64; 2],
    /// Right side K_o (y_io − w_o); A·U = −ẏ_io.
    pub rhs: f64,
    /// y_io against the enlarged disc, m².
    pub y_m2: f64,
    /// V_r of the obstacle seen from the agent, m/s.
    pub v_r_mps: f64,
    /// Time to closest approach −r V_r / (V_r² + V_θ²), s (negative: it is behind).
    pub time_to_closest_s: f64,
}

impl AgentObstacleRow {
    /// The threat (y_io < 0 and V_r < 0) inside the look-ahead horizon.
    pub fn threatens(&self, horizon_s: f64) -> bool {
        self.y_m2 < 0.0 && self.v_r_mps < 0.0 && self.time_to_closest_s <= horizon_s
    }
}

/// The agent row of agent frame `f` against obstacle `o` (SPEC §13), whether or not it
/// threatens; [`AgentObstacleRow::threatens`] gates it.
pub fn agent_obstacle_row(
    f: &AgentFrame,
    o: &ObstacleView,
    params: &AvoidParams,
) -> Result<AgentObstacleRow, AvoidError> {
    let enlarged = o.radius_m + params.margin_m;
    let rel = RelativeState::between(f.position, f.velocity, o.position, o.velocity);
    if !rel.is_finite() || !enlarged.is_finite() || !f.speed_mps.is_finite() {
        return Err(AvoidError::NonFinite);
    }
    if rel.r_m == 0.0 {
        return Err(AvoidError::AtCentre);
    }
    let cone = Cone::evaluate(&rel, enlarged)?;
    let v2 = rel.v_r_mps * rel.v_r_mps + rel.v_theta_mps * rel.v_theta_mps;
    let ratio = rel.v_theta_mps.abs() / v2.sqrt();
    if rel.v_r_mps < 0.0 && ratio <= HEAD_ON_RATIO {
        return Err(AvoidError::HeadOn { ratio });
    }
    let e_r = (o.position - f.position) * (1.0 / rel.r_m);
    let (c, s) = f.phi(e_r);
    let lateral = cone.dy_dvtheta * c - cone.dy_dvr * s;
    let longitudinal = cone.dy_dvtheta * s + cone.dy_dvr * c;
    Ok(AgentObstacleRow {
        coef: [f.speed_mps * lateral, longitudinal],
        rhs: params.k_agent * (cone.y_m2 - params.w_agent_m2),
        y_m2: cone.y_m2,
        v_r_mps: rel.v_r_mps,
        time_to_closest_s: -rel.r_m * rel.v_r_mps / v2,
    })
}

/// The agent row in its miss-distance form with a chosen side (§1b of the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AgentMissRow {
    /// Coefficients (u_α, u_V) of the agent.
    pub coef: [f64; 2],
    /// Right side K_o (σ b − b*), b* = √(R̄_o² + w_o); A·U = −σ ḃ.
    pub rhs: f64,
    /// σ b: the miss distance on the chosen side, m (negative: the obstacle passes on the
    /// other side).
    pub miss_m: f64,
    /// y_io = b² − R̄_o² against the enlarged disc, m² (SPEC §3).
    pub y_m2: f64,
    /// V_r of the obstacle seen from the agent, m/s.
    pub v_r_mps: f64,
    /// Time to closest approach −r V_r / (V_r² + V_θ²), s.
    pub time_to_closest_s: f64,
}

impl AgentMissRow {
    /// SPEC §13's threat (y_io < 0 and V_r < 0) inside the look-ahead horizon.
    pub fn threatens(&self, horizon_s: f64) -> bool {
        self.y_m2 < 0.0 && self.v_r_mps < 0.0 && self.time_to_closest_s <= horizon_s
    }
}

/// The miss geometry of a point at `p` moving with `v` against obstacle `o` (§1b): what the
/// agent rows and the formation rows share.
struct Miss {
    /// R̄_o, m.
    enlarged: f64,
    r: f64,
    v_r: f64,
    v2: f64,
    /// |Δv|, m/s.
    speed: f64,
    /// The signed miss b = r V_θ / |V|, m.
    b: f64,
    /// ∂b/∂V_θ and ∂b/∂V_r.
    db_dvt: f64,
    db_dvr: f64,
}

impl Miss {
    fn of(p: Vec2, v: Vec2, o: &ObstacleView, params: &AvoidParams) -> Result<Miss, AvoidError> {
        let enlarged = o.radius_m + params.margin_m;
        let rel = RelativeState::between(p, v, o.position, o.velocity);
        if !rel.is_finite() || !enlarged.is_finite() {
            return Err(AvoidError::NonFinite);
        }
        if rel.r_m == 0.0 {
            return Err(AvoidError::AtCentre);
        }
        let (v_r, v_t, r) = (rel.v_r_mps, rel.v_theta_mps, rel.r_m);
        let v2 = v_r * v_r + v_t * v_t;
        if v2 == 0.0 {
            return Err(AvoidError::NoRelativeVelocity { speed_mps: 0.0 });
        }
        let speed = v2.sqrt();
        let inv3 = 1.0 / (v2 * speed);
        Ok(Miss {
            enlarged,
            r,
            v_r,
            v2,
            speed,
            b: r * v_t / speed,
            db_dvt: r * v_r * v_r * inv3,
            db_dvr: -r * v_t * v_r * inv3,
        })
    }
}

/// The agent row of frame `f` against obstacle `o` on the signed miss distance, the obstacle
/// to pass on the side of the agent that `outward` points to (§1b), whether or not it
/// threatens. Regular at head-on (V_θ = 0), where the cone form's coefficients vanish.
pub fn agent_miss_row(
    f: &AgentFrame,
    o: &ObstacleView,
    params: &AvoidParams,
    outward: Vec2,
) -> Result<AgentMissRow, AvoidError> {
    if !f.speed_mps.is_finite() || !outward.is_finite() {
        return Err(AvoidError::NonFinite);
    }
    let Miss { enlarged, r, v_r, v2, speed, b, db_dvt, db_dvr } =
        Miss::of(f.position, f.velocity, o, params)?;
    // The obstacle's position at closest approach is −b n̂ with n̂ = Δv̂ turned by +90°, so it
    // passes on `outward`'s side when σ b > 0 with σ = −sign(n̂·outward) (+1 on a tie).
    let dv = o.velocity - f.velocity;
    let n_hat = Vec2::new(-dv.y, dv.x) * (1.0 / speed);
    let sigma = if n_hat.dot(outward) > 0.0 { -1.0 } else { 1.0 };
    let e_r = (o.position - f.position) * (1.0 / r);
    let (c, s) = f.phi(e_r);
    let lateral = db_dvt * c - db_dvr * s;
    let longitudinal = db_dvt * s + db_dvr * c;
    Ok(AgentMissRow {
        coef: [sigma * f.speed_mps * lateral, sigma * longitudinal],
        rhs: params.k_agent * (sigma * b - (enlarged * enlarged + params.w_agent_m2).sqrt()),
        miss_m: sigma * b,
        y_m2: b * b - enlarged * enlarged,
        v_r_mps: v_r,
        time_to_closest_s: -r * v_r / v2,
    })
}

/// The distance floor of an agent against an obstacle (§6 of the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AgentDistanceRow {
    /// Coefficients (u_α, u_V) of the agent.
    pub coef: [f64; 2],
    /// Right side V_θ² / ρ + K₁ V_r + K₂ (d − d_ref); A·U = V_θ² / ρ − d̈, kept as A·U ≤ rhs.
    pub rhs: f64,
    /// d = ρ − R̄_o, m.
    pub distance_m: f64,
    /// ḋ = V_r, m/s.
    pub distance_rate_mps: f64,
    /// V_θ² / ρ, the part of d̈ the controls do not set, m/s².
    pub drift_mps2: f64,
}

impl AgentDistanceRow {
    /// Inside d_ref (§6: the floor is the backstop inside the margin; outside it the agent
    /// row looks ahead).
    pub fn threatens(&self, ref_m: f64) -> bool {
        self.distance_m < ref_m
    }
}

/// The distance floor of frame `f` against obstacle `o` (§6), with gains K₁, K₂ and the
/// reference d_ref, whether or not it threatens.
pub fn agent_distance_row(
    f: &AgentFrame,
    o: &ObstacleView,
    params: &AvoidParams,
    k1: f64,
    k2: f64,
) -> Result<AgentDistanceRow, AvoidError> {
    let enlarged = o.radius_m + params.margin_m;
    let rel = RelativeState::between(f.position, f.velocity, o.position, o.velocity);
    if !rel.is_finite() || !enlarged.is_finite() || !f.speed_mps.is_finite() || !(k1 + k2).is_finite() {
        return Err(AvoidError::NonFinite);
    }
    if rel.r_m == 0.0 {
        return Err(AvoidError::AtCentre);
    }
    let nu = (o.position - f.position) * (1.0 / rel.r_m);
    let distance = rel.r_m - enlarged;
    let drift = rel.v_theta_mps * rel.v_theta_mps / rel.r_m;
    Ok(AgentDistanceRow {
        coef: [f.speed_mps * f.tangent.cross(nu), f.tangent.dot(nu)],
        rhs: drift + k1 * rel.v_r_mps + k2 * (distance - params.link_clearance_ref_m),
        distance_m: distance,
        distance_rate_mps: rel.v_r_mps,
        drift_mps2: drift,
    })
}

/// The formation's row against an obstacle (§3 of the module docs), its coefficients written
/// to a slice of 2n.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FormationMissRow {
    /// Right side K_f (σ b − b*); A·U = −σ ḃ.
    pub rhs: f64,
    /// σ: the side the obstacle is to pass X on (+1: b > 0).
    pub sigma: f64,
    /// σ b, m.
    pub miss_m: f64,
    /// R̄_o + ρ_σ: the miss that keeps every agent of the formation off the enlarged disc, m.
    pub needed_m: f64,
    /// V_r of the obstacle seen from X, m/s.
    pub v_r_mps: f64,
    /// Time to X's closest approach, s.
    pub time_to_closest_s: f64,
    /// r from X to the obstacle's centre, m.
    pub r_m: f64,
    /// The deficits R̄_o + ρ_σ − σ b on either side, [σ = +1, σ = −1], m (§3b).
    pub deficits_m: [f64; 2],
    /// ρ₊ + ρ₋: the formation's width across its path relative to the obstacle, m (§3b).
    pub width_m: f64,
}

impl FormationMissRow {
    /// The formation's threat (§3): short of the needed miss, closing, inside `horizon_s`.
    pub fn threatens(&self, horizon_s: f64) -> bool {
        self.miss_m < self.needed_m && self.v_r_mps < 0.0 && self.time_to_closest_s <= horizon_s
    }
}

/// The formation row of `frames` with weights `lambda` against `o` (§3) with gain
/// `k_formation` (K_f, 1/s), whether or not it threatens; `coef` (length 2 n) receives the
/// coefficients (u_α,1, u_V,1, …). `params` gives the margin and w_o.
pub fn formation_miss_row(
    frames: &[AgentFrame],
    lambda: &[f64],
    o: &ObstacleView,
    params: &AvoidParams,
    k_formation: f64,
    coef: &mut [f64],
) -> Result<FormationMissRow, AvoidError> {
    formation_miss_row_on(frames, lambda, o, params, k_formation, None, coef)
}

/// [`formation_miss_row`] on the side `side` (σ = ±1, §3b) instead of the side that asks
/// the least (`None`).
pub fn formation_miss_row_on(
    frames: &[AgentFrame],
    lambda: &[f64],
    o: &ObstacleView,
    params: &AvoidParams,
    k_formation: f64,
    side: Option<f64>,
    coef: &mut [f64],
) -> Result<FormationMissRow, AvoidError> {
    debug_assert!(frames.len() == lambda.len() && coef.len() == 2 * frames.len());
    let x = weighted_sum(lambda, frames.iter().map(|f| f.position));
    let v_x = weighted_sum(lambda, frames.iter().map(|f| f.velocity));
    let Miss { enlarged, r, v_r, v2, speed, b, db_dvt, db_dvr } = Miss::of(x, v_x, o, params)?;
    let dv_hat = (o.velocity - v_x) * (1.0 / speed);
    // ρ₊ and ρ₋: the largest δ_i × Δv̂ on either side.
    let (mut plus, mut minus) = (0.0f64, 0.0f64);
    for f in frames {
        let w = (f.position - x).cross(dv_hat);
        plus = plus.max(w);
        minus = minus.max(-w);
    }
    let deficits_m = [enlarged + plus - b, enlarged + minus + b];
    let (sigma, rho) = match side {
        Some(s) if s > 0.0 => (1.0, plus),
        Some(_) => (-1.0, minus),
        None if deficits_m[0] <= deficits_m[1] => (1.0, plus),
        None => (-1.0, minus),
    };
    let needed = enlarged + rho;
    let e_r = (o.position - x) * (1.0 / r);
    for ((f, &l), c) in frames.iter().zip(lambda).zip(coef.chunks_exact_mut(2)) {
        let (cs, sn) = f.phi(e_r);
        c[0] = sigma * l * f.speed_mps * (db_dvt * cs - db_dvr * sn);
        c[1] = sigma * l * (db_dvt * sn + db_dvr * cs);
    }
    if !coef.iter().all(|c| c.is_finite()) {
        return Err(AvoidError::NonFinite);
    }
    Ok(FormationMissRow {
        rhs: k_formation * (sigma * b - (needed * needed + params.w_agent_m2).sqrt()),
        sigma,
        miss_m: sigma * b,
        needed_m: needed,
        v_r_mps: v_r,
        time_to_closest_s: -r * v_r / v2,
        r_m: r,
        deficits_m,
        width_m: plus + minus,
    })
}

/// The closing row of X on the target (§4 of the module docs), its coefficients written to
/// a slice of 2n.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClosingRow {
    /// Right side −K_c (V_r,X + V_c) − V_θ,X² / r_X − a_B·e_r; A·U = −a_X·e_r.
    pub rhs: f64,
    /// V_r,X, m/s.
    pub v_r_mps: f64,
    /// V_c, m/s.
    pub closing_speed_mps: f64,
}

impl ClosingRow {
    /// X closes on the target more slowly than V_c.
    pub fn threatens(&self) -> bool {
        self.v_r_mps > -self.closing_speed_mps
    }
}

/// The closing row (§4) of `frames` with weights `lambda` on the target `target`, with
/// V_c = `closing_speed_mps` and K_c = `k_closing` (1/s), whether or not it threatens;
/// `coef` (length 2 n) receives the coefficients (u_α,1, u_V,1, …).
pub fn closing_row(
    frames: &[AgentFrame],
    lambda: &[f64],
    target: &super::TargetView,
    closing_speed_mps: f64,
    k_closing: f64,
    coef: &mut [f64],
) -> Result<ClosingRow, AvoidError> {
    debug_assert!(frames.len() == lambda.len() && coef.len() == 2 * frames.len());
    let x = weighted_sum(lambda, frames.iter().map(|f| f.position));
    let v_x = weighted_sum(lambda, frames.iter().map(|f| f.velocity));
    let los = LineOfSight::between(x, v_x, target.position, target.velocity);
    if los.r_m == 0.0 {
        return Err(AvoidError::AtCentre);
    }
    let (r, e_r, v_r, v_t) = (los.r_m, los.e_r, los.v_r_mps, los.v_theta_mps);
    // a_B·e_r: a_B normal to the target's velocity, to its left (SPEC §1).
    let speed_b = target.velocity.norm();
    let a_b_r = if speed_b > 0.0 {
        let n_b = Vec2::new(-target.velocity.y, target.velocity.x) * (1.0 / speed_b);
        target.lateral_accel_mps2 * n_b.dot(e_r)
    } else {
        0.0
    };
    for ((f, &l), c) in frames.iter().zip(lambda).zip(coef.chunks_exact_mut(2)) {
        let (cs, sn) = f.phi(e_r);
        c[0] = l * f.speed_mps * sn;
        c[1] = -l * cs;
    }
    let rhs = -k_closing * (v_r + closing_speed_mps) - v_t * v_t / r - a_b_r;
    if !rhs.is_finite() || !coef.iter().all(|c| c.is_finite()) {
        return Err(AvoidError::NonFinite);
    }
    Ok(ClosingRow { rhs, v_r_mps: v_r, closing_speed_mps })
}

/// The open-end floor rows (§5 of the module docs): one per end agent.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MouthRows {
    /// Coefficients (u_α, u_V) of agent 1.
    pub coef_first: [f64; 2],
    /// Coefficients (u_α, u_V) of agent n.
    pub coef_last: [f64; 2],
    /// The right side of each, ½ (K₁ V_r + K₂ (r − r_min) + V_θ² / r), m/s².
    pub rhs: f64,
    /// The open end's length r, m.
    pub length_m: f64,
    /// V_r of the pair, m/s.
    pub rate_mps: f64,
    /// The target's centre to the open end's midpoint, m.
    pub target_to_mouth_m: f64,
    /// The rate of that distance, m/s (< 0: the target comes in).
    pub target_to_mouth_rate_mps: f64,
}

impl MouthRows {
    /// The target's centre farther than `min_m` from the midpoint, and the open end closing
    /// on `min_m` within `horizon_s` at its present rate, and sooner than the target comes
    /// within `min_m` of the midpoint at its present rate.
    pub fn threatens(&self, min_m: f64, horizon_s: f64) -> bool {
        let (gap, approach) = (self.length_m - min_m, self.target_to_mouth_m - min_m);
        approach > 0.0
            && self.rate_mps < 0.0
            && gap <= -self.rate_mps * horizon_s
            && (gap < 0.0
                || self.target_to_mouth_rate_mps >= 0.0
                || gap * -self.target_to_mouth_rate_mps < approach * -self.rate_mps)
    }
}

/// The open-end floor rows (§5) of end agents `first` (1) and `last` (n) with floor `min_m`,
/// gains `k1` (1/s) and `k2` (1/s²), against the target's centre `target`.
pub fn mouth_rows(
    first: &AgentFrame,
    last: &AgentFrame,
    target: &super::TargetView,
    min_m: f64,
    k1: f64,
    k2: f64,
) -> Result<MouthRows, AvoidError> {
    let los = LineOfSight::between(first.position, first.velocity, last.position, last.velocity);
    if los.r_m == 0.0 {
        return Err(AvoidError::DegenerateLink);
    }
    // The chain link's second-order row (SPEC §5, `rows::link_row_frames`) on the pair
    // (1, n) with rest length r_min: A·U = r̈'s demand −K₁ ṙ − K₂ (r − r_min). The floor is
    // that row as an upper bound on its negation, halved between the two end agents.
    let stab = LinkStabiliser { kp: k2, kd: k1, rest_length_m: min_m };
    let link = link_row_frames(&[*first, *last], 0, 1, Some(stab));
    let mid = first.position + (last.position - first.position) * 0.5;
    let to_b = target.position - mid;
    let rows = MouthRows {
        coef_first: [-link.coef_i[0], -link.coef_i[1]],
        coef_last: [-link.coef_j[0], -link.coef_j[1]],
        rhs: -0.5 * link.rhs,
        length_m: los.r_m,
        rate_mps: los.v_r_mps,
        target_to_mouth_m: to_b.norm(),
        target_to_mouth_rate_mps: if to_b.norm() > 0.0 {
            (target.velocity - (first.velocity + last.velocity) * 0.5).dot(to_b * (1.0 / to_b.norm()))
        } else {
            0.0
        },
    };
    let finite = rows.coef_first.iter().chain(&rows.coef_last).chain([&rows.rhs]).all(|v| v.is_finite());
    if finite { Ok(rows) } else { Err(AvoidError::NonFinite) }
}

/// The chain-link-against-obstacle row (§2 of the module docs) with its geometry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkObstacleRow {
    /// Coefficients (u_α, u_V) of the link's first agent i.
    pub coef_i: [f64; 2],
    /// Coefficients (u_α, u_V) of the link's second agent i + 1.
    pub coef_j: [f64; 2],
    /// Right side σ κ + K₁ ḋ + K₂ (d − d_ref); A·U = σ κ − d̈.
    pub rhs: f64,
    /// The clearance d = |h| − R̄_o, m.
    pub clearance_m: f64,
    /// ḋ, m/s.
    pub clearance_rate_mps: f64,
    /// σ κ, the part of d̈ the controls do not set, m/s².
    pub drift_mps2: f64,
    /// μ, where the foot of the perpendicular lies along the link, in (0, 1).
    pub foot_fraction: f64,
}

/// ω of the link row's stopping gain (§7): `k2` is §2's K₂, `stop` the factor c (0: §2's
/// gain), `k2_inside` the gain inside d_ref (the distance floor's), `e` = d − d_ref and
/// `e_rate` = ḋ.
pub fn link_stop_omega(k2: f64, stop: f64, k2_inside: f64, e: f64, e_rate: f64) -> f64 {
    let base = k2.sqrt();
    if stop <= 0.0 {
        base
    } else if e <= 0.0 {
        base.max(k2_inside.sqrt())
    } else if e_rate < 0.0 {
        base.max(stop * (-e_rate) / e)
    } else {
        base
    }
}

impl LinkObstacleRow {
    /// The right side with the stopping gain of §7 (`stop` = c > 0; see [`link_stop_omega`]):
    /// σ κ + 2 ω ḋ + ω² (d − d_ref).
    pub fn stop_rhs(&self, k2: f64, stop: f64, k2_inside: f64, clearance_ref_m: f64) -> f64 {
        let e = self.clearance_m - clearance_ref_m;
        let w = link_stop_omega(k2, stop, k2_inside, e, self.clearance_rate_mps);
        self.drift_mps2 + 2.0 * w * self.clearance_rate_mps + w * w * e
    }

    /// Closing (ḋ < 0) with (d − d_ref) / (−ḋ) inside the horizon.
    pub fn threatens(&self, clearance_ref_m: f64, horizon_s: f64) -> bool {
        self.clearance_rate_mps < 0.0
            && self.clearance_m - clearance_ref_m <= -self.clearance_rate_mps * horizon_s
    }
}

/// Which end of a link, when the foot of the perpendicular falls outside it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkEnd {
    /// Agent i (μ ≤ 0).
    First,
    /// Agent i + 1 (μ ≥ 1).
    Second,
}

/// Where the link's nearest point to the obstacle lies.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LinkFoot {
    /// Strictly inside the segment: the link row.
    Inside(LinkObstacleRow),
    /// At an end agent: its clearance is that agent's, and the agent row applies.
    AtAgent(LinkEnd),
}

/// The link row of the chain link from frame `fi` to frame `fj` against obstacle `o`
/// (SPEC §13), whether or not it threatens; [`LinkObstacleRow::threatens`] gates it.
pub fn link_obstacle_row(
    fi: &AgentFrame,
    fj: &AgentFrame,
    o: &ObstacleView,
    params: &AvoidParams,
) -> Result<LinkFoot, AvoidError> {
    let enlarged = o.radius_m + params.margin_m;
    let dp = fj.position - fi.position;
    let q = o.position - fi.position;
    let finite = dp.is_finite()
        && q.is_finite()
        && enlarged.is_finite()
        && fi.velocity.is_finite()
        && fj.velocity.is_finite()
        && o.velocity.is_finite();
    if !finite {
        return Err(AvoidError::NonFinite);
    }
    let len = dp.norm();
    if len == 0.0 {
        return Err(AvoidError::DegenerateLink);
    }
    let e = dp * (1.0 / len);
    let n = Vec2::new(-e.y, e.x);
    let s = e.dot(q);
    let mu = s / len;
    if mu <= 0.0 {
        return Ok(LinkFoot::AtAgent(LinkEnd::First));
    }
    if mu >= 1.0 {
        return Ok(LinkFoot::AtAgent(LinkEnd::Second));
    }
    let h = n.dot(q);
    if h.abs() <= f64::EPSILON * len {
        return Err(AvoidError::CentreOnLink);
    }
    let sigma = h.signum();
    let nu = n * sigma;
    let dv = fj.velocity - fi.velocity;
    let (v_r, v_t) = (e.dot(dv), n.dot(dv));
    let omega = v_t / len;
    let q_dot = o.velocity - fi.velocity;
    let clearance = h.abs() - enlarged;
    let clearance_rate = sigma * (n.dot(q_dot) - omega * s);
    let drift = 2.0 * omega * sigma * (mu * v_r - e.dot(q_dot)) - omega * omega * h.abs();
    let normal = |f: &AgentFrame, weight: f64| {
        [weight * f.speed_mps * f.tangent.cross(nu), weight * f.tangent.dot(nu)]
    };
    Ok(LinkFoot::Inside(LinkObstacleRow {
        coef_i: normal(fi, 1.0 - mu),
        coef_j: normal(fj, mu),
        rhs: drift
            + params.k1_link * clearance_rate
            + params.k2_link * (clearance - params.link_clearance_ref_m),
        clearance_m: clearance,
        clearance_rate_mps: clearance_rate,
        drift_mps2: drift,
        foot_fraction: mu,
    }))
}

/// One avoidance row that has entered, with the 0-based indices it touches.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum AvoidRow {
    /// Agent `agent` against obstacle `obstacle`: touches that agent's two columns.
    Agent {
        /// 0-based agent index.
        agent: usize,
        /// 0-based obstacle index.
        obstacle: usize,
        /// The row.
        row: AgentObstacleRow,
    },
    /// The chain link (`first`, `first` + 1) against obstacle `obstacle`: touches those
    /// two agents' four columns.
    Link {
        /// 0-based index of the link's first agent.
        first: usize,
        /// 0-based obstacle index.
        obstacle: usize,
        /// The row.
        row: LinkObstacleRow,
    },
}

/// What could not be formed, and where (the caller drops that row and counts it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AvoidFailure {
    /// 0-based agent index (for a link, its first agent).
    pub agent: usize,
    /// Whether it was the chain link starting at `agent`.
    pub link: bool,
    /// 0-based obstacle index.
    pub obstacle: usize,
    /// Why.
    pub error: AvoidError,
}

/// Every avoidance row that enters at this instant (SPEC §13): for each obstacle in order,
/// the threatening agents in index order, then the threatening chain links whose foot lies
/// inside. A free field yields nothing. Lazy and allocation-free.
pub fn avoidance_rows<'a>(
    frames: &'a [AgentFrame],
    obstacles: &'a [ObstacleView],
    params: &'a AvoidParams,
) -> impl Iterator<Item = Result<AvoidRow, AvoidFailure>> + 'a {
    obstacles.iter().enumerate().flat_map(move |(k, o)| {
        let fail = move |agent: usize, link: bool, error: AvoidError| AvoidFailure {
            agent,
            link,
            obstacle: k,
            error,
        };
        let agents =
            frames.iter().enumerate().filter_map(move |(i, f)| match agent_obstacle_row(f, o, params) {
                Ok(row) if row.threatens(params.horizon_s) => {
                    Some(Ok(AvoidRow::Agent { agent: i, obstacle: k, row }))
                }
                Ok(_) => None,
                Err(error) => Some(Err(fail(i, false, error))),
            });
        let links = frames.windows(2).enumerate().filter_map(move |(i, w)| {
            match link_obstacle_row(&w[0], &w[1], o, params) {
                Ok(LinkFoot::Inside(row)) if row.threatens(params.link_clearance_ref_m, params.horizon_s) => {
                    Some(Ok(AvoidRow::Link { first: i, obstacle: k, row }))
                }
                Ok(_) => None,
                Err(error) => Some(Err(fail(i, true, error))),
            }
        });
        agents.chain(links)
    })
}

#[cfg(test)]
mod tests;
