//! Formations of any size against the thesis's target: a pure function from a few
//! parameters to the agents of a scenario (no I/O). `lasso scenario --formation …` prints
//! what [`formation_scenario`] returns.
//!
//! Every formation lies on or inside the thesis's arc: the circle of radius R round
//! (20, 0) m from 130° to 230° (chain order, counter-clockwise), the arc the n3…n8 files
//! use, with its open end (agent 1 to agent n) facing the target (SPEC §10).
//!
//! - **arc**: n agents evenly spaced on that arc, neighbour distance 2 R sin(Δ/2) with
//!   Δ = 100° / (n − 1).
//! - **line**: n agents evenly spaced on the arc's chord, from its 130° end to its 230° end.
//! - **wedge**: n agents evenly spaced (by path length) along the two straight arms from the
//!   130° end to the arc's apex at 180° and on to the 230° end.
//!
//! The radius is 16 m (or `radius_m`) while that keeps neighbours at least
//! 2 × `min_separation_m` apart; otherwise it grows until they are. `spacing_m` sets the
//! neighbour distance instead, and wins over the radius.
//!
//! The thesis's own four agents (SPEC §10) are not an even arc: they lie on a circle of
//! radius 13.77 m round (15.75, 0) at 99.0°, 141.4°, 218.6° and 261.0°, with neighbour
//! distances 9.95, 17.2 and 9.95 m. So `arc` with n = 4 and neither a radius nor a spacing
//! given returns exactly the thesis's agents, and the generated family meets the thesis at
//! n = 4 (its contact time is the reference every other n is compared with).
//!
//! Line, and wedge arms with three or more agents, are collinear: a brace (i, i+2) along a
//! straight run is then the sum of its two chain links, so the caging system is
//! rank-deficient by construction (SPEC §5 rows depend only on the bearing of the link)
//! and the guidance holds course. They are here for campaigns that jitter positions.

use crate::scenario::{AgentSpec, MAX_SIM_AGENTS, Meta, Scenario, ScenarioError};

/// Centre of the thesis arc, m.
pub const ARC_CENTRE_M: [f64; 2] = [20.0, 0.0];
/// Bearing of agent 1 on the arc, degrees.
pub const ARC_FROM_DEG: f64 = 130.0;
/// Angle the arc spans from agent 1 to agent n, degrees.
pub const ARC_SPAN_DEG: f64 = 100.0;
/// The arc's radius unless neighbours would come closer than 2 × min_separation_m, m.
pub const DEFAULT_RADIUS_M: f64 = 16.0;

/// The shape the agents are placed on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FormationKind {
    /// Evenly spaced on the thesis arc.
    Arc,
    /// Evenly spaced on the arc's chord.
    Line,
    /// Evenly spaced on two straight arms through the arc's apex.
    Wedge,
}

impl FormationKind {
    /// The name used on the command line and in scenario names.
    pub fn name(self) -> &'static str {
        match self {
            FormationKind::Arc => "arc",
            FormationKind::Line => "line",
            FormationKind::Wedge => "wedge",
        }
    }
}

/// What to generate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FormationSpec {
    /// The shape.
    pub kind: FormationKind,
    /// Number of agents n, 3..=MAX_SIM_AGENTS.
    pub n_agents: usize,
    /// Radius of the arc the shape is drawn on, m (default 16 m; grown as needed).
    pub radius_m: Option<f64>,
    /// Neighbour distance, m; wins over the radius.
    pub spacing_m: Option<f64>,
    /// The scenario's collision distance, m: neighbours stay ≥ twice this apart unless
    /// `spacing_m` says otherwise.
    pub min_separation_m: f64,
    /// Initial speed of every agent, m/s.
    pub speed_mps: f64,
    /// Initial heading of every agent, degrees.
    pub heading_deg: f64,
}

impl FormationSpec {
    /// `kind` with n agents and the thesis's defaults (min_separation_m = 1 m, 10 m/s at 65°).
    pub fn new(kind: FormationKind, n_agents: usize) -> FormationSpec {
        let d = Scenario::default();
        FormationSpec {
            kind,
            n_agents,
            radius_m: None,
            spacing_m: None,
            min_separation_m: d.limits.min_separation_m,
            speed_mps: d.agents[0].speed_mps,
            heading_deg: d.agents[0].heading_deg,
        }
    }
}

/// A generated formation and the geometry it was drawn with.
#[derive(Debug, Clone, PartialEq)]
pub struct Formation {
    /// The agents in chain order.
    pub agents: Vec<AgentSpec>,
    /// Radius of the arc the shape was drawn on, m.
    pub radius_m: f64,
    /// Distance between chain neighbours, m (the thesis's smallest one for its own four).
    pub spacing_m: f64,
    /// Whether the radius was grown past 16 m (or `radius_m`) to keep neighbours apart.
    pub grown: bool,
    /// Whether this is the thesis's own formation (arc, n = 4, defaults).
    pub thesis: bool,
}

fn invalid(key: &str, reason: String) -> ScenarioError {
    ScenarioError::Invalid { key: key.into(), reason }
}

/// Neighbour distance of `kind` drawn on an arc of radius 1 with n agents.
fn unit_spacing(kind: FormationKind, n: usize) -> f64 {
    let span = ARC_SPAN_DEG.to_radians();
    let gaps = (n - 1) as f64;
    match kind {
        FormationKind::Arc => 2.0 * (span / (2.0 * gaps)).sin(),
        FormationKind::Line => 2.0 * (span / 2.0).sin() / gaps,
        // Two arms, each the chord of half the span, meeting at the apex at an angle of
        // π − span/2 (inscribed angle). Odd n: an agent at the apex, (n − 1)/2 gaps per arm;
        // even n: n/2 agents per arm, the two nearest the apex one spacing apart across it.
        FormationKind::Wedge => {
            let arm = 2.0 * (span / 4.0).sin();
            if n % 2 == 1 {
                arm / (gaps / 2.0)
            } else {
                arm / ((n / 2 - 1) as f64 + 1.0 / (2.0 * ((std::f64::consts::PI - span / 2.0) / 2.0).sin()))
            }
        }
    }
}

/// The agents of `spec`.
pub fn formation_agents(spec: &FormationSpec) -> Result<Formation, ScenarioError> {
    let n = spec.n_agents;
    if !(3..=MAX_SIM_AGENTS).contains(&n) {
        return Err(invalid("formation.agents", format!("must lie in 3..={MAX_SIM_AGENTS}, got {n}")));
    }
    for (key, v) in [("formation.radius_m", spec.radius_m), ("formation.spacing_m", spec.spacing_m)] {
        if let Some(v) = v
            && !(v.is_finite() && v > 0.0)
        {
            return Err(invalid(key, format!("must be finite and > 0, got {v}")));
        }
    }
    if !(spec.min_separation_m.is_finite() && spec.min_separation_m >= 0.0) {
        return Err(invalid(
            "limits.min_separation_m",
            format!("must be ≥ 0, got {}", spec.min_separation_m),
        ));
    }
    let agent =
        |p: [f64; 2]| AgentSpec { position_m: p, speed_mps: spec.speed_mps, heading_deg: spec.heading_deg };
    if spec.kind == FormationKind::Arc && n == 4 && spec.radius_m.is_none() && spec.spacing_m.is_none() {
        let thesis = Scenario::default();
        let p = |i: usize| crate::Vec2::from(thesis.agents[i].position_m);
        let spacing = (1..4).map(|i| (p(i) - p(i - 1)).norm()).fold(f64::INFINITY, f64::min);
        return Ok(Formation {
            agents: thesis.agents.iter().map(|a| agent(a.position_m)).collect(),
            radius_m: DEFAULT_RADIUS_M,
            spacing_m: spacing,
            grown: false,
            thesis: true,
        });
    }
    let unit = unit_spacing(spec.kind, n);
    let (radius, grown) = match spec.spacing_m {
        Some(s) => (s / unit, false),
        None => {
            let asked = spec.radius_m.unwrap_or(DEFAULT_RADIUS_M);
            let needed = 2.0 * spec.min_separation_m / unit;
            if asked * unit < 2.0 * spec.min_separation_m { (needed, true) } else { (asked, false) }
        }
    };
    let on_arc = |deg: f64| {
        let a = deg.to_radians();
        [ARC_CENTRE_M[0] + radius * a.cos(), ARC_CENTRE_M[1] + radius * a.sin()]
    };
    let lerp = |p: [f64; 2], q: [f64; 2], t: f64| [p[0] + (q[0] - p[0]) * t, p[1] + (q[1] - p[1]) * t];
    let (first, apex, last) = (
        on_arc(ARC_FROM_DEG),
        on_arc(ARC_FROM_DEG + ARC_SPAN_DEG / 2.0),
        on_arc(ARC_FROM_DEG + ARC_SPAN_DEG),
    );
    let gaps = (n - 1) as f64;
    // Wedge: agent i's distance from its arm's outer end, as a fraction of the arm.
    let arm_m = 2.0 * radius * (ARC_SPAN_DEG.to_radians() / 4.0).sin();
    let along = |k: usize| k as f64 * radius * unit / arm_m;
    let agents = (0..n)
        .map(|i| {
            let t = i as f64 / gaps;
            agent(match spec.kind {
                FormationKind::Arc => on_arc(ARC_FROM_DEG + ARC_SPAN_DEG * t),
                FormationKind::Line => lerp(first, last, t),
                FormationKind::Wedge if 2 * i + 1 < n => lerp(first, apex, along(i)),
                FormationKind::Wedge if 2 * i + 1 == n => apex,
                FormationKind::Wedge => lerp(last, apex, along(n - 1 - i)),
            })
        })
        .collect();
    Ok(Formation { agents, radius_m: radius, spacing_m: radius * unit, grown, thesis: false })
}

/// The thesis scenario (SPEC §10) with the agents of `spec`, named `<kind>-<n>`, validated.
pub fn formation_scenario(spec: &FormationSpec) -> Result<(Scenario, Formation), ScenarioError> {
    let f = formation_agents(spec)?;
    let mut s = Scenario {
        scenario: Meta { name: format!("{}-{}", spec.kind.name(), spec.n_agents), ..Meta::default() },
        agents: f.agents.clone(),
        ..Scenario::default()
    };
    s.limits.min_separation_m = spec.min_separation_m;
    s.validate()?;
    Ok((s, f))
}

/// Draws per scenario a random formation may take before it gives up (a jitter that brings
/// two agents closer than `limits.min_separation_m` is drawn again).
pub const RANDOM_FORMATION_ATTEMPTS: u64 = 64;

/// A random formation for campaigns (`lasso campaign --formation arc --agents-range A..B
/// --jitter-m J`): n uniform in `agents_min..=agents_max`, the `kind` formation of n agents
/// (as [`formation_agents`] draws it, with the base scenario's speed, heading and collision
/// distance), and each agent's position moved by an offset uniform in [−J, J] on each axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RandomFormation {
    /// The shape.
    pub kind: FormationKind,
    /// Smallest n (≥ 3).
    pub agents_min: usize,
    /// Largest n (included).
    pub agents_max: usize,
    /// Half-width J of the uniform jitter on each coordinate, m (≥ 0).
    pub jitter_m: f64,
}

/// A uniform draw in [0, 1) keyed by (seed, key): SplitMix64 of the pair, 53 bits.
pub(crate) fn keyed_unit(seed: u64, key: u64) -> f64 {
    let mut z = seed ^ key.wrapping_mul(0x9e37_79b9_7f4a_7c15).wrapping_add(0x632b_e59b_d9b4_e019);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^= z >> 31;
    (z >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

impl RandomFormation {
    /// Checks the parameters: 3 ≤ agents_min ≤ agents_max ≤ MAX_SIM_AGENTS, J finite ≥ 0.
    pub fn check(&self) -> Result<(), ScenarioError> {
        if !(3 <= self.agents_min && self.agents_min <= self.agents_max && self.agents_max <= MAX_SIM_AGENTS)
        {
            return Err(invalid(
                "formation.agents_range",
                format!(
                    "must satisfy 3 ≤ A ≤ B ≤ {MAX_SIM_AGENTS}, got {}..{}",
                    self.agents_min, self.agents_max
                ),
            ));
        }
        if !(self.jitter_m.is_finite() && self.jitter_m >= 0.0) {
            return Err(invalid(
                "formation.jitter_m",
                format!("must be finite and ≥ 0, got {}", self.jitter_m),
            ));
        }
        Ok(())
    }

    /// `base` with the random formation of `seed` in place of its agents, named
    /// `<kind>-<n>`, validated by [`Scenario::validate`]. Every draw is keyed by the seed
    /// (n, then each coordinate of each attempt), so a campaign is reproducible. A jitter
    /// the validator rejects is drawn again, up to [`RANDOM_FORMATION_ATTEMPTS`] times;
    /// then the last error is returned.
    pub fn draw(&self, base: &Scenario, seed: u64) -> Result<Scenario, ScenarioError> {
        self.check()?;
        let span = (self.agents_max - self.agents_min + 1) as f64;
        let n =
            self.agents_min + ((keyed_unit(seed, 0) * span) as usize).min(self.agents_max - self.agents_min);
        let first = base.agents.first().cloned().unwrap_or_else(|| Scenario::default().agents[0].clone());
        let spec = FormationSpec {
            min_separation_m: base.limits.min_separation_m,
            speed_mps: first.speed_mps,
            heading_deg: first.heading_deg,
            ..FormationSpec::new(self.kind, n)
        };
        let f = formation_agents(&spec)?;
        let mut s = base.clone();
        s.scenario.name = format!("{}-{n}", self.kind.name());
        let mut last = None;
        for attempt in 0..RANDOM_FORMATION_ATTEMPTS {
            s.agents = f.agents.clone();
            for (i, a) in s.agents.iter_mut().enumerate() {
                for (c, x) in a.position_m.iter_mut().enumerate() {
                    let key = 1 + 2 * (attempt * n as u64 + i as u64) + c as u64;
                    *x += self.jitter_m * (2.0 * keyed_unit(seed, key) - 1.0);
                }
            }
            match s.validate() {
                Ok(()) => return Ok(s),
                Err(e) => last = Some(e),
            }
        }
        Err(last.unwrap_or_else(|| invalid("formation.jitter_m", "no valid draw".into())))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Vec2;

    fn neighbour_distances(a: &[AgentSpec]) -> Vec<f64> {
        a.windows(2).map(|w| (Vec2::from(w[1].position_m) - Vec2::from(w[0].position_m)).norm()).collect()
    }

    #[test]
    fn arc_four_is_the_thesis_formation() {
        let (s, f) = formation_scenario(&FormationSpec::new(FormationKind::Arc, 4)).unwrap();
        assert!(f.thesis);
        assert_eq!(s.agents, Scenario::default().agents);
        assert_eq!(Scenario { scenario: Scenario::default().scenario, ..s }, Scenario::default());
    }

    #[test]
    fn arcs_with_the_default_radius_match_the_n_files_geometry() {
        // n5.toml's first agent, printed to 2 decimals: (9.72, 12.26).
        let f = formation_agents(&FormationSpec::new(FormationKind::Arc, 5)).unwrap();
        assert_eq!(f.radius_m, 16.0);
        let p = f.agents[0].position_m;
        assert!((p[0] - 9.72).abs() < 5e-3 && (p[1] - 12.26).abs() < 5e-3, "{p:?}");
        for a in &f.agents {
            let r = (Vec2::from(a.position_m) - Vec2::from(ARC_CENTRE_M)).norm();
            assert!((r - 16.0).abs() < 1e-9);
        }
    }

    #[test]
    fn every_kind_and_size_is_valid_and_keeps_neighbours_twice_the_separation_apart() {
        for kind in [FormationKind::Arc, FormationKind::Line, FormationKind::Wedge] {
            for n in [3usize, 4, 5, 8, 15, 16, 64, 257, 1024] {
                let spec = FormationSpec::new(kind, n);
                let (s, f) = formation_scenario(&spec).unwrap_or_else(|e| panic!("{kind:?} n = {n}: {e}"));
                assert_eq!(s.n_agents(), n);
                let d = neighbour_distances(&s.agents);
                let min = d.iter().copied().fold(f64::INFINITY, f64::min);
                assert!(min >= 2.0 * spec.min_separation_m - 1e-9, "{kind:?} n = {n}: {min}");
                if !f.thesis {
                    // Evenly spaced, at the spacing reported; grown exactly to the bound.
                    assert!(
                        d.iter().all(|x| (x - f.spacing_m).abs() < 1e-9 * f.spacing_m),
                        "{kind:?} n = {n}"
                    );
                    assert!(f.radius_m >= DEFAULT_RADIUS_M - 1e-12);
                    if f.grown {
                        assert!((f.spacing_m - 2.0 * spec.min_separation_m).abs() < 1e-9);
                    }
                }
            }
        }
    }

    #[test]
    fn the_spacing_wins_over_the_radius_and_a_small_radius_grows() {
        let mut spec = FormationSpec::new(FormationKind::Arc, 32);
        spec.radius_m = Some(3.0);
        let f = formation_agents(&spec).unwrap();
        assert!(f.grown && (f.spacing_m - 2.0).abs() < 1e-9);
        spec.spacing_m = Some(5.0);
        let f = formation_agents(&spec).unwrap();
        assert!(!f.grown);
        assert!(neighbour_distances(&f.agents).iter().all(|d| (d - 5.0).abs() < 1e-9));
        spec.radius_m = None;
        spec.kind = FormationKind::Wedge;
        let f = formation_agents(&spec).unwrap();
        assert!(neighbour_distances(&f.agents).iter().all(|d| (d - 5.0).abs() < 1e-9));
    }

    #[test]
    fn bad_parameters_are_named() {
        for (spec, key) in [
            (FormationSpec::new(FormationKind::Arc, 2), "formation.agents"),
            (FormationSpec::new(FormationKind::Line, MAX_SIM_AGENTS + 1), "formation.agents"),
            (
                FormationSpec { radius_m: Some(-1.0), ..FormationSpec::new(FormationKind::Arc, 5) },
                "formation.radius_m",
            ),
            (
                FormationSpec { spacing_m: Some(f64::NAN), ..FormationSpec::new(FormationKind::Arc, 5) },
                "formation.spacing_m",
            ),
        ] {
            let e = formation_agents(&spec).unwrap_err().to_string();
            assert!(e.contains(key), "{e}");
        }
        // A spacing under the collision distance is the scenario's own error.
        let spec = FormationSpec { spacing_m: Some(0.5), ..FormationSpec::new(FormationKind::Arc, 40) };
        let e = formation_scenario(&spec).unwrap_err().to_string();
        assert!(e.contains("min_separation_m"), "{e}");
    }

    #[test]
    fn random_formations_are_valid_reproducible_within_range_and_jittered_by_at_most_j() {
        let r = RandomFormation { kind: FormationKind::Arc, agents_min: 3, agents_max: 12, jitter_m: 0.5 };
        let base = Scenario::default();
        let mut sizes = std::collections::BTreeSet::new();
        for seed in 0..200u64 {
            let s = r.draw(&base, seed).unwrap();
            assert_eq!(s, r.draw(&base, seed).unwrap(), "seed {seed}");
            let n = s.n_agents();
            assert!((3..=12).contains(&n));
            sizes.insert(n);
            let even = formation_agents(&FormationSpec::new(FormationKind::Arc, n)).unwrap();
            let moved: Vec<f64> = s
                .agents
                .iter()
                .zip(&even.agents)
                .flat_map(|(a, b)| [a.position_m[0] - b.position_m[0], a.position_m[1] - b.position_m[1]])
                .collect();
            assert!(moved.iter().all(|d| d.abs() <= 0.5), "seed {seed}");
            assert!(moved.iter().any(|d| d.abs() > 1e-3), "seed {seed}: not jittered");
        }
        assert_eq!(sizes.len(), 10, "every n of 3..=12 is drawn: {sizes:?}");
        assert_ne!(r.draw(&base, 1).unwrap().agents, r.draw(&base, 2).unwrap().agents);
    }

    #[test]
    fn random_formation_parameters_are_checked() {
        let ok = RandomFormation { kind: FormationKind::Arc, agents_min: 3, agents_max: 12, jitter_m: 0.5 };
        for (bad, key) in [
            (RandomFormation { agents_min: 2, ..ok }, "formation.agents_range"),
            (RandomFormation { agents_min: 9, agents_max: 8, ..ok }, "formation.agents_range"),
            (RandomFormation { jitter_m: -1.0, ..ok }, "formation.jitter_m"),
            (RandomFormation { jitter_m: f64::NAN, ..ok }, "formation.jitter_m"),
        ] {
            let e = bad.draw(&Scenario::default(), 1).unwrap_err().to_string();
            assert!(e.contains(key), "{e}");
        }
        // A jitter far beyond the spacing still yields valid scenarios or a named error.
        let wild = RandomFormation { jitter_m: 50.0, ..ok };
        for seed in 0..20 {
            if let Ok(s) = wild.draw(&Scenario::default(), seed) {
                s.validate().unwrap();
            }
        }
    }
}
