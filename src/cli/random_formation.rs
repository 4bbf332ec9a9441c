//! `lasso campaign --formation arc|line|wedge --agents-range A..B [--jitter-m J]`: a campaign
//! over random formations (issue 11 item 3), each run a generated formation of a random n
//! with every position jittered, drawn by [`lasso_core::formation::RandomFormation`].

use crate::cli::scenario::FormationArg;
use lasso_core::formation::{FormationKind, RandomFormation};
use lasso_core::scenario::ScenarioError;

/// The random-formation options of `lasso campaign`.
#[derive(clap::Args, Debug, Clone)]
pub struct RandomFormationArgs {
    /// Each run a generated formation of this shape (see `lasso scenario --formation`) in
    /// place of the scenario's agents, with n drawn from `--agents-range`.
    #[arg(long, value_enum, requires = "agents_range", conflicts_with = "vary")]
    pub formation: Option<FormationArg>,
    /// The range n is drawn from, uniformly, both ends included: `3..12` (or `3..=12`).
    #[arg(long, value_name = "A..B", requires = "formation")]
    pub agents_range: Option<String>,
    /// Move each agent by an offset uniform in [−J, J] m on each axis (a draw that brings two
    /// agents closer than limits.min_separation_m is drawn again).
    #[arg(long, value_name = "J", requires = "formation")]
    pub jitter_m: Option<f64>,
}

impl RandomFormationArgs {
    /// The random formation asked for, if any; a malformed range is bad input (exit code 2)
    /// naming `formation.agents_range`.
    pub fn spec(&self) -> Result<Option<RandomFormation>, ScenarioError> {
        let bad = |reason: String| ScenarioError::Invalid { key: "formation.agents_range".into(), reason };
        let (Some(kind), Some(range)) = (self.formation, self.agents_range.as_deref()) else {
            return Ok(None);
        };
        let (a, b) = range
            .split_once("..=")
            .or_else(|| range.split_once(".."))
            .ok_or_else(|| bad(format!("expected A..B, got `{range}`")))?;
        let parse = |x: &str| x.trim().parse::<usize>().map_err(|_| bad(format!("`{x}` is not a count")));
        let r = RandomFormation {
            kind: FormationKind::from(kind),
            agents_min: parse(a)?,
            agents_max: parse(b)?,
            jitter_m: self.jitter_m.unwrap_or(0.0),
        };
        r.check()?;
        Ok(Some(r))
    }
}
