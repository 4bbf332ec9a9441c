//! `lasso scenario`: print a scenario as TOML — the built-in one, a file with overrides, or
//! a generated formation (`--formation arc|line|wedge --agents N`, see
//! [`lasso_core::formation`]).

use super::common::ScenarioArgs;
use lasso_core::formation::{
    ARC_CENTRE_M, ARC_FROM_DEG, ARC_SPAN_DEG, Formation, FormationKind, FormationSpec, formation_agents,
};
use lasso_core::scenario::{Scenario, ScenarioError};

/// The shape of a generated formation.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum FormationArg {
    /// Evenly spaced on the thesis arc (radius 16 m round (20, 0), 130° to 230°).
    Arc,
    /// Evenly spaced on that arc's chord.
    Line,
    /// Evenly spaced on two straight arms through the arc's apex.
    Wedge,
}

impl From<FormationArg> for FormationKind {
    fn from(f: FormationArg) -> Self {
        match f {
            FormationArg::Arc => FormationKind::Arc,
            FormationArg::Line => FormationKind::Line,
            FormationArg::Wedge => FormationKind::Wedge,
        }
    }
}

/// `--formation` and its parameters.
#[derive(clap::Args, Debug, Clone)]
pub struct FormationArgs {
    /// Generate a formation of `--agents N` against the thesis's target instead of loading
    /// a file; prints only the keys that differ from the thesis scenario.
    #[arg(long, value_enum, conflicts_with = "scenario", requires = "agents")]
    pub formation: Option<FormationArg>,
    /// Number of agents of the generated formation (3 to 4096).
    #[arg(long, requires = "formation")]
    pub agents: Option<usize>,
    /// Radius of the arc the formation is drawn on, m (default 16; grown until neighbours
    /// are at least 2 × limits.min_separation_m apart).
    #[arg(long, requires = "formation")]
    pub radius_m: Option<f64>,
    /// Distance between neighbours, m; wins over the radius.
    #[arg(long, requires = "formation")]
    pub spacing_m: Option<f64>,
    /// Replace the scenario's obstacles by the random field of N that `lasso campaign
    /// --obstacles N` draws for a run whose seed is `scenario.seed` (set it with
    /// `--set scenario.seed=S`, S the run's `seed` in campaign.json).
    #[arg(long, value_name = "N", conflicts_with = "formation")]
    pub obstacles: Option<usize>,
    /// The radius of the `--obstacles` discs, m.
    #[arg(long, value_name = "R", default_value_t = 2.0, requires = "obstacles")]
    pub obstacle_radius_m: f64,
}

/// Prints the scenario `args` and `formation` describe.
pub fn print(args: &ScenarioArgs, formation: &FormationArgs) -> anyhow::Result<()> {
    let (Some(kind), Some(n)) = (formation.formation, formation.agents) else {
        let mut s = Scenario::load(args.scenario.as_deref(), &args.set)?;
        if let Some(count) = formation.obstacles {
            let field =
                lasso_core::obstacle_field::RandomObstacles { count, radius_m: formation.obstacle_radius_m };
            s = field.draw(&s, s.scenario.seed)?;
        }
        print!("{}", toml::to_string(&s)?);
        return Ok(());
    };
    let kind = FormationKind::from(kind);
    let (s, f) = generate(kind, n, formation, &args.set)?;
    if f.grown {
        eprintln!(
            "notice: radius grown to {:.3} m to keep neighbours {:.3} m apart (2 × limits.min_separation_m)",
            f.radius_m, f.spacing_m
        );
    }
    print!("{}", render(&s, &f, kind, &command_line(kind, n, formation, &args.set))?);
    Ok(())
}

/// The generated scenario: the thesis's with the formation's agents, `--set` applied.
fn generate(
    kind: FormationKind,
    n: usize,
    formation: &FormationArgs,
    set: &[String],
) -> Result<(Scenario, Formation), ScenarioError> {
    let (agent_sets, other_sets): (Vec<String>, Vec<String>) =
        set.iter().cloned().partition(|k| k.trim_start().starts_with("agents"));
    let mut s = Scenario::default();
    s.scenario.name = format!("{}-{n}", kind.name());
    s.apply_overrides(&other_sets)?;
    let mut spec = FormationSpec::new(kind, n);
    spec.radius_m = formation.radius_m;
    spec.spacing_m = formation.spacing_m;
    spec.min_separation_m = s.limits.min_separation_m;
    let f = formation_agents(&spec)?;
    s.agents = f.agents.clone();
    s.apply_overrides(&agent_sets)?;
    s.validate()?;
    Ok((s, f))
}

fn command_line(kind: FormationKind, n: usize, f: &FormationArgs, set: &[String]) -> String {
    let mut c = format!("lasso scenario --formation {} --agents {n}", kind.name());
    if let Some(r) = f.radius_m {
        c += &format!(" --radius-m {r}");
    }
    if let Some(s) = f.spacing_m {
        c += &format!(" --spacing-m {s}");
    }
    for s in set {
        c += &format!(" --set {s}");
    }
    c
}

/// The scenario as TOML with only the keys that differ from the thesis scenario, the agents
/// in full, under a comment saying what made it.
fn render(s: &Scenario, f: &Formation, kind: FormationKind, command: &str) -> anyhow::Result<String> {
    let mut out = format!("# Made by: {command}\n");
    let n = s.n_agents();
    if f.thesis {
        out += "# The thesis's own four agents (SPEC §10), which `--formation arc --agents 4` returns.\n";
    } else {
        let shape = match kind {
            FormationKind::Arc => "on an arc",
            FormationKind::Line => "on the chord of an arc",
            FormationKind::Wedge => "on a wedge through the apex of an arc",
        };
        out += &format!(
            "# {n} agents {shape} of radius {:.3} m round ({}, {}), from {}° to {}° (chain order),\n\
             # {:.3} m between neighbours.\n",
            f.radius_m,
            ARC_CENTRE_M[0],
            ARC_CENTRE_M[1],
            ARC_FROM_DEG,
            ARC_FROM_DEG + ARC_SPAN_DEG,
            f.spacing_m
        );
    }
    out += "# Against the thesis's target (SPEC §10); every key not given takes the thesis value.\n";
    let mine = toml::Value::try_from(s)?;
    let base = toml::Value::try_from(Scenario::default())?;
    let (Some(mine), Some(base)) = (mine.as_table(), base.as_table()) else {
        anyhow::bail!("a scenario did not serialise to a table");
    };
    for (section, value) in mine {
        if section == "agents" {
            continue;
        }
        let (Some(table), Some(default)) = (value.as_table(), base.get(section).and_then(|v| v.as_table()))
        else {
            continue;
        };
        let changed: toml::Table = table
            .iter()
            .filter(|(k, v)| default.get(*k) != Some(v))
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        if !changed.is_empty() {
            out += &format!("[{section}]\n{}\n", toml::to_string(&changed)?);
        }
    }
    let thesis = &Scenario::default().agents[0];
    for a in &s.agents {
        out += &format!("[[agents]]\nposition_m = [{:?}, {:?}]\n", a.position_m[0], a.position_m[1]);
        if a.speed_mps != thesis.speed_mps {
            out += &format!("speed_mps = {:?}\n", a.speed_mps);
        }
        if a.heading_deg != thesis.heading_deg {
            out += &format!("heading_deg = {:?}\n", a.heading_deg);
        }
        out += "\n";
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args() -> FormationArgs {
        FormationArgs {
            formation: Some(FormationArg::Arc),
            agents: Some(6),
            radius_m: None,
            spacing_m: None,
            obstacles: None,
            obstacle_radius_m: 2.0,
        }
    }

    #[test]
    fn the_printed_formation_reads_back_as_the_generated_scenario() {
        for (kind, n) in [(FormationKind::Arc, 6), (FormationKind::Arc, 4), (FormationKind::Wedge, 40)] {
            let f = FormationArgs { agents: Some(n), ..args() };
            let set = vec!["guidance.k_cone=2".to_string(), "agents.2.speed_mps=11".to_string()];
            let (s, form) = generate(kind, n, &f, &set).unwrap();
            assert_eq!(s.agents[1].speed_mps, 11.0);
            let text = render(&s, &form, kind, "x").unwrap();
            assert_eq!(Scenario::from_toml_str(&text, "printed").unwrap(), s, "{text}");
        }
    }

    #[test]
    fn a_larger_separation_grows_the_radius() {
        let set = vec!["limits.min_separation_m=3".to_string()];
        let (s, f) = generate(FormationKind::Arc, 16, &args(), &set).unwrap();
        assert!(f.grown && (f.spacing_m - 6.0).abs() < 1e-9);
        assert_eq!(s.limits.min_separation_m, 3.0);
    }
}
