//! Fault injection (issue 5): which process the supervisor kills and when, what it does when
//! a process dies, and the report of every fault.
//!
//! A kill is `agent:ID@T`, `target@T` or `fusion@T`, T in simulated seconds. In lockstep it
//! lands in tick k = ⌈T / dt⌉, at one of two moments ([`KillPhase`]):
//! - `boundary` (default): once the supervisor holds the whole world of tick k (every state
//!   and the truth), so the victim is blocked waiting for its next input;
//! - `mid`: as soon as the first message of tick k arrives, while the swarm is still
//!   computing it: the victim may be anywhere, half its outputs sent.
//!
//! In real time the kill lands when the supervisor's clock passes T.

use lasso_core::scenario::Scenario;
use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};
use std::fmt;
use std::time::Duration;

pub use lasso_world::summary::FaultReport;

/// A process of the swarm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Victim {
    /// Agent id (1-based).
    Agent(u32),
    /// The target process.
    Target,
    /// The fusion process.
    Fusion,
}

impl fmt::Display for Victim {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Victim::Agent(i) => write!(f, "agent:{i}"),
            Victim::Target => write!(f, "target"),
            Victim::Fusion => write!(f, "fusion"),
        }
    }
}

/// One scheduled kill.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Kill {
    /// Who.
    pub victim: Victim,
    /// When, simulated s.
    pub at_s: f64,
}

/// When inside its tick a lockstep kill lands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum KillPhase {
    /// With the world of the tick complete: the victim waits for input.
    #[default]
    Boundary,
    /// At the tick's first message: the victim may be computing or publishing.
    Mid,
}

/// What the supervisor does when a process dies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum OnDeath {
    /// Respawn it; it resumes from its last published state (lockstep: bit-identical).
    #[default]
    Restart,
    /// Agents: drop it and re-plan with the survivors; fusion and target: restart.
    Degrade,
    /// End the run with outcome `aborted`.
    Abort,
}

impl OnDeath {
    /// The JSON name.
    pub fn name(self) -> &'static str {
        match self {
            OnDeath::Restart => "restart",
            OnDeath::Degrade => "degrade",
            OnDeath::Abort => "abort",
        }
    }
}

/// The fault plan of a run.
#[derive(Debug, Clone, PartialEq)]
pub struct FaultPlan {
    /// Kills, in any order.
    pub kills: Vec<Kill>,
    /// Lockstep: where in the tick.
    pub phase: KillPhase,
    /// What to do on a death.
    pub on_death: OnDeath,
    /// Restarts allowed per process before the run is aborted.
    pub max_restarts: u32,
    /// Wait before the first restart of a process; doubled for each further one.
    pub backoff: Duration,
}

impl Default for FaultPlan {
    fn default() -> Self {
        FaultPlan {
            kills: Vec::new(),
            phase: KillPhase::Boundary,
            on_death: OnDeath::Restart,
            max_restarts: 3,
            backoff: Duration::from_millis(10),
        }
    }
}

/// A `--kill` that cannot be carried out.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("--kill {spec}: {why}")]
pub struct KillSpecError {
    /// What was given.
    pub spec: String,
    /// What is wrong with it.
    pub why: String,
}

fn bad(spec: &str, why: impl Into<String>) -> KillSpecError {
    KillSpecError { spec: spec.to_string(), why: why.into() }
}

/// Parses `agent:3@5.2`, `target@8`, `fusion@8.0` (checked against a scenario by
/// [`check_kills`]).
pub fn parse_kill(spec: &str) -> Result<Kill, KillSpecError> {
    let Some((who, at)) = spec.split_once('@') else {
        return Err(bad(spec, "expected PROCESS@SECONDS, e.g. agent:3@5.2, fusion@8 or target@8"));
    };
    let at_s: f64 =
        at.trim().parse().map_err(|_| bad(spec, format!("time {at:?} is not a number of seconds")))?;
    if !at_s.is_finite() || at_s < 0.0 {
        return Err(bad(spec, format!("time {at_s} s must be finite and ≥ 0")));
    }
    let victim = match who.trim() {
        "fusion" => Victim::Fusion,
        "target" => Victim::Target,
        w => match w.strip_prefix("agent:") {
            Some(id) => Victim::Agent(
                id.parse().map_err(|_| bad(spec, format!("agent id {id:?} is not a positive integer")))?,
            ),
            None => {
                return Err(bad(spec, format!("unknown process {w:?}: agent:ID, target or fusion")));
            }
        },
    };
    Ok(Kill { victim, at_s })
}

/// Checks every kill against `scenario`: agent ids in 1..=n, times inside [0, t_max).
pub fn check_kills(kills: &[Kill], scenario: &Scenario) -> Result<(), KillSpecError> {
    let n = scenario.n_agents() as u32;
    let t_max = scenario.scenario.t_max_s;
    for k in kills {
        let spec = format!("{}@{}", k.victim, k.at_s);
        if let Victim::Agent(i) = k.victim
            && !(1..=n).contains(&i)
        {
            return Err(bad(&spec, format!("the scenario has agents 1..={n}")));
        }
        if k.at_s >= t_max {
            return Err(bad(&spec, format!("the run ends at t_max_s = {t_max} s")));
        }
    }
    Ok(())
}

/// `count` kills of processes drawn uniformly from the swarm's n + 2 (or from the agents
/// only), at times uniform in [`from_s`, `to_s`), from one seed.
pub fn random_kills(
    count: usize,
    seed: u64,
    n: usize,
    agents_only: bool,
    from_s: f64,
    to_s: f64,
) -> Vec<Kill> {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    let roles = if agents_only { n } else { n + 2 };
    (0..count)
        .map(|_| {
            let r = rng.random_range(0..roles);
            let victim = match r {
                r if r < n => Victim::Agent(r as u32 + 1),
                r if r == n => Victim::Target,
                _ => Victim::Fusion,
            };
            Kill { victim, at_s: rng.random_range(from_s..to_s.max(from_s + 1e-9)) }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kills_parse_and_name_what_is_wrong() {
        assert_eq!(parse_kill("agent:3@5.2").unwrap(), Kill { victim: Victim::Agent(3), at_s: 5.2 });
        assert_eq!(parse_kill("fusion@8").unwrap(), Kill { victim: Victim::Fusion, at_s: 8.0 });
        assert_eq!(parse_kill("target@0").unwrap(), Kill { victim: Victim::Target, at_s: 0.0 });
        for (spec, needle) in [
            ("agent:3", "PROCESS@SECONDS"),
            ("agent:x@1", "agent id"),
            ("agent:-1@1", "agent id"),
            ("robot@1", "unknown process"),
            ("fusion@soon", "not a number"),
            ("fusion@-1", "≥ 0"),
            ("fusion@NaN", "finite"),
            ("fusion@inf", "finite"),
        ] {
            let e = parse_kill(spec).unwrap_err().to_string();
            assert!(e.contains(needle), "{spec}: {e}");
        }
        let s = Scenario::default();
        let e = check_kills(&[parse_kill("agent:5@1").unwrap()], &s).unwrap_err().to_string();
        assert!(e.contains("agents 1..=4"), "{e}");
        let e = check_kills(&[parse_kill("agent:0@1").unwrap()], &s).unwrap_err().to_string();
        assert!(e.contains("agents 1..=4"), "{e}");
        let e = check_kills(&[parse_kill("fusion@1e6").unwrap()], &s).unwrap_err().to_string();
        assert!(e.contains("t_max_s"), "{e}");
        assert!(check_kills(&[parse_kill("agent:4@13").unwrap()], &s).is_ok());
    }

    #[test]
    fn random_kills_are_reproducible_and_in_range() {
        let a = random_kills(50, 7, 4, false, 0.5, 13.0);
        assert_eq!(a, random_kills(50, 7, 4, false, 0.5, 13.0));
        assert_ne!(a, random_kills(50, 8, 4, false, 0.5, 13.0));
        assert!(a.iter().all(|k| (0.5..13.0).contains(&k.at_s)));
        for v in [Victim::Agent(1), Victim::Agent(4), Victim::Target, Victim::Fusion] {
            assert!(a.iter().any(|k| k.victim == v), "{v} never drawn");
        }
        assert!(random_kills(50, 7, 4, true, 0.5, 13.0).iter().all(|k| matches!(k.victim, Victim::Agent(_))));
    }
}
