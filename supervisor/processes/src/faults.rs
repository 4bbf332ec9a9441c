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
    /// Host H's link process (runs over hosts, issue 13).
    Link(u32),
}

impl fmt::Display for Victim {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Victim::Agent(i) => write!(f, "agent:{i}"),
            Victim::Target => write!(f, "target"),
            Victim::Fusion => write!(f, "fusion"),
            Victim::Link(h) => write!(f, "link:{h}"),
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
    /// Real time over hosts: host H's link closes its zenoh session from T1 to T2.
    pub partitions: Vec<Partition>,
    /// Tests: every link drops every k-th frame it sends on each tick-data channel.
    pub link_drop_every: Option<u64>,
    /// Real time over hosts, the radio: every link holds each tick-data frame it sends this
    /// long, ms (`--link-delay-ms`).
    pub link_delay_ms: f64,
    /// Real time over hosts, the radio: every link drops each tick-data frame it sends with
    /// this probability, drawn from the run's seed (`--link-loss`).
    pub link_loss: f64,
}

/// `--partition H@T1-T2`: host H's link closes its zenoh session at T1 (simulated s, on the
/// real-time clock) and opens a new one at T2.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Partition {
    /// The host cut off.
    pub host: u32,
    /// From, s.
    pub from_s: f64,
    /// Until, s.
    pub to_s: f64,
}

/// Parses `2@3-5` (host 2 from 3 s to 5 s); the host is checked against the placement by
/// the caller.
pub fn parse_partition(spec: &str) -> Result<Partition, KillSpecError> {
    let bad = |why: String| KillSpecError { spec: format!("--partition {spec}"), why };
    let (h, span) = spec.split_once('@').ok_or_else(|| bad("expected HOST@T1-T2, e.g. 2@3-5".into()))?;
    let host: u32 = h.trim().parse().map_err(|_| bad(format!("host {h:?} is not a host number")))?;
    let (a, b) = span.split_once('-').ok_or_else(|| bad("expected HOST@T1-T2, e.g. 2@3-5".into()))?;
    let num = |t: &str| -> Result<f64, KillSpecError> {
        let v: f64 = t.trim().parse().map_err(|_| bad(format!("time {t:?} is not a number of seconds")))?;
        if v.is_finite() && v >= 0.0 {
            Ok(v)
        } else {
            Err(bad(format!("time {v} s must be finite and ≥ 0")))
        }
    };
    let (from_s, to_s) = (num(a)?, num(b)?);
    if to_s <= from_s {
        return Err(bad(format!("the partition must end after it begins ({from_s} s to {to_s} s)")));
    }
    if host == 0 {
        return Err(bad("host 0 is the supervisor's: partition another host".into()));
    }
    Ok(Partition { host, from_s, to_s })
}

impl Default for FaultPlan {
    fn default() -> Self {
        FaultPlan {
            kills: Vec::new(),
            phase: KillPhase::Boundary,
            on_death: OnDeath::Restart,
            max_restarts: 3,
            backoff: Duration::from_millis(10),
            partitions: Vec::new(),
            link_drop_every: None,
            link_delay_ms: 0.0,
            link_loss: 0.0,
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
        w if w.starts_with("link:") => Victim::Link(
            w["link:".len()..]
                .parse()
                .map_err(|_| bad(spec, format!("host {w:?} is not link:H, H a host number")))?,
        ),
        w => match w.strip_prefix("agent:") {
            Some(id) => Victim::Agent(
                id.parse().map_err(|_| bad(spec, format!("agent id {id:?} is not a positive integer")))?,
            ),
            None => {
                return Err(bad(spec, format!("unknown process {w:?}: agent:ID, target, fusion or link:H")));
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

/// Checks what needs hosts against the run's placement (`None`: one host): a `link:H` kill
/// and a partition name an existing host; a partition runs in real time (in lockstep the
/// swarm would only wait: kill the link instead) inside the run; a dropping link needs
/// hosts; over hosts, only processes on host 0 can be killed (a replacement elsewhere would
/// need its resume point relayed across the link, which is not built).
pub fn check_hosts(
    plan: &FaultPlan,
    place: Option<&crate::hosts::Placement>,
    realtime: bool,
    scenario: &Scenario,
) -> Result<(), KillSpecError> {
    let hosts = place.map(|p| p.hosts);
    let exists = |spec: String, h: u32| match hosts {
        None => Err(KillSpecError { spec, why: "there are no hosts: give --hosts".into() }),
        Some(n) if h >= n => Err(KillSpecError { spec, why: format!("the run has hosts 0..={}", n - 1) }),
        Some(_) => Ok(()),
    };
    for k in &plan.kills {
        let spec = format!("--kill {}@{}", k.victim, k.at_s);
        let host = |p: crate::hosts::Proc| place.map_or(0, |pl| pl.host_of(p));
        let on = match k.victim {
            Victim::Link(h) => {
                exists(spec.clone(), h)?;
                0
            }
            Victim::Agent(i) if place.is_some_and(|p| i as usize <= p.agents.len()) => {
                host(crate::hosts::Proc::Agent(i))
            }
            Victim::Agent(_) => 0,
            Victim::Target => host(crate::hosts::Proc::Target),
            Victim::Fusion => host(crate::hosts::Proc::Fusion),
        };
        if on != 0 {
            return Err(KillSpecError {
                spec,
                why: format!(
                    "it runs on host {on}: over hosts only host 0's processes and the links can be killed"
                ),
            });
        }
    }
    for p in &plan.partitions {
        let spec = format!("--partition {}@{}-{}", p.host, p.from_s, p.to_s);
        exists(spec.clone(), p.host)?;
        if !realtime {
            return Err(KillSpecError {
                spec,
                why: "a partition runs in real time (in lockstep the swarm waits: use --kill link:H)".into(),
            });
        }
        if p.from_s >= scenario.scenario.t_max_s {
            return Err(KillSpecError {
                spec,
                why: format!("the run ends at t_max_s = {} s", scenario.scenario.t_max_s),
            });
        }
    }
    if plan.link_drop_every.is_some() && hosts.is_none() {
        return Err(KillSpecError {
            spec: "--link-drop-every".into(),
            why: "there are no hosts: give --hosts".into(),
        });
    }
    for (name, v, ok, range) in [
        (
            "--link-delay-ms",
            plan.link_delay_ms,
            plan.link_delay_ms.is_finite() && plan.link_delay_ms >= 0.0,
            "finite and ≥ 0",
        ),
        ("--link-loss", plan.link_loss, (0.0..1.0).contains(&plan.link_loss), "in [0, 1)"),
    ] {
        let spec = format!("{name} {v}");
        if !ok {
            return Err(KillSpecError { spec, why: format!("it must be {range}") });
        }
        if v != 0.0 && hosts.is_none() {
            return Err(KillSpecError { spec, why: "the radio is the links': give --hosts".into() });
        }
        if v != 0.0 && !realtime {
            return Err(KillSpecError {
                spec,
                why: "the radio runs in real time: give --mode realtime (lockstep waits for every frame)"
                    .into(),
            });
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
        assert_eq!(parse_kill("link:2@5").unwrap(), Kill { victim: Victim::Link(2), at_s: 5.0 });
        assert!(parse_kill("link:x@5").unwrap_err().to_string().contains("link:H"));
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
    fn partitions_parse_and_name_what_is_wrong() {
        assert_eq!(parse_partition("2@3-5").unwrap(), Partition { host: 2, from_s: 3.0, to_s: 5.0 });
        for (spec, needle) in [
            ("2", "HOST@T1-T2"),
            ("2@3", "HOST@T1-T2"),
            ("x@3-5", "host"),
            ("2@5-3", "end after"),
            ("0@1-2", "host 0"),
            ("2@a-3", "not a number"),
        ] {
            let e = parse_partition(spec).unwrap_err().to_string();
            assert!(e.contains(needle), "{spec}: {e}");
        }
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
