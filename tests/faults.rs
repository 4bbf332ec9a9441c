//! Fault injection (issue 5): processes killed mid-run with SIGKILL by the supervisor, and
//! what the swarm does about it. Every test checks that nothing is left behind.

mod common;
use common::{assert_clean, scenario_file, serial};
use lasso_core::scenario::Scenario;
use lasso_processes::faults::{FaultPlan, Kill, KillPhase, OnDeath, Victim, random_kills};
use lasso_processes::launch::{LaunchOptions, Mode, run_swarm};
use lasso_world::Engine;

fn opts(mode: Mode, faults: FaultPlan) -> LaunchOptions {
    LaunchOptions { faults, ..common::opts(mode) }
}

fn kill(victim: Victim, at_s: f64, phase: KillPhase, on_death: OnDeath) -> FaultPlan {
    FaultPlan { kills: vec![Kill { victim, at_s }], phase, on_death, ..FaultPlan::default() }
}

/// Kills each agent, the target and fusion at a random tick (seeded, printed) and checks
/// the run ends bit-identical to the in-process engine's run without the kill.
fn restart_is_bit_identical(s: &Scenario, seed: u64) {
    let _one = serial();
    let reference = Engine::new(s, 0).run(|_| {});
    let end = reference.t_contact_s.expect("the reference run makes contact");
    let n = s.n_agents() as u32;
    let victims: Vec<Victim> = (1..=n).map(Victim::Agent).chain([Victim::Target, Victim::Fusion]).collect();
    // Random times (the seeded draws of --kill-random), one per victim.
    let times = random_kills(victims.len(), seed, n as usize, false, s.scenario.dt_s, end);
    for (i, (v, t)) in victims.into_iter().zip(times).enumerate() {
        let at_s = t.at_s;
        let phase = if i % 2 == 0 { KillPhase::Boundary } else { KillPhase::Mid };
        let report = run_swarm(s, &opts(Mode::Lockstep, kill(v, at_s, phase, OnDeath::Restart)), &mut |_| {})
            .expect("the swarm runs");
        let run = &report.summary;
        eprintln!(
            "{}: kill {v}@{at_s:.2} ({phase:?}) → {} {}",
            s.scenario.name, run.outcome, run.trajectory_hash
        );
        assert_eq!(run.faults.len(), 1, "{v}@{at_s}: {:?}", run.faults);
        let f = &run.faults[0];
        assert!(f.pid != 0 && f.action.starts_with("restarted"), "{v}@{at_s}: {f:?}");
        assert!(f.recovered_after_ms.is_some(), "{v}@{at_s}: {f:?}");
        assert_eq!(run.trajectory_hash, reference.trajectory_hash, "{v}@{at_s} ({phase:?}): {run:?}");
        assert_eq!(run.t_contact_s, reference.t_contact_s);
        assert_eq!(run.steps, reference.steps);
        assert!(run.rejected_messages.values().all(|&c| c == 0), "{:?}", run.rejected_messages);
        assert_clean(&report);
    }
}

#[test]
fn killing_any_process_with_restart_gives_the_unkilled_trajectory_perfect_state() {
    restart_is_bit_identical(&Scenario::default(), 11);
}

#[test]
fn killing_any_process_with_restart_gives_the_unkilled_trajectory_lidar_and_ekf() {
    restart_is_bit_identical(&scenario_file("thesis-lidar.toml"), 12);
}

#[test]
fn degrade_drops_a_killed_agent_and_the_survivors_still_grip() {
    let _one = serial();
    let s = scenario_file("n6.toml");
    let report = run_swarm(
        &s,
        &opts(Mode::Lockstep, kill(Victim::Agent(3), 4.0, KillPhase::Boundary, OnDeath::Degrade)),
        &mut |_| {},
    )
    .unwrap();
    let run = &report.summary;
    assert_eq!(run.outcome, "contact", "{run:?}");
    assert_ne!(run.contact_agent, Some(3), "the dead agent left the world");
    assert_eq!(run.contact_by_end_agent, Some(true), "{run:?}");
    assert_eq!(run.faults.len(), 1, "{:?}", run.faults);
    assert!(run.faults[0].action.contains("dropped from the formation"), "{:?}", run.faults);
    assert_clean(&report);
}

#[test]
fn degrade_with_the_brace_release_grips_after_agent_2_is_killed() {
    // n6 with agent 2 killed at 1.57 s (a run of `campaign faults --on-death degrade`): the
    // five survivors' SPEC system keeps the brace (1, 3) while agent 1 grips; its triangle
    // turns dependent and the inner agents' controls blow up. Released where the SPEC
    // system asks more than guidance.grip_brace_release_mps2 of an inner agent, it grips.
    let _one = serial();
    let outcome = |release: &str| {
        let mut s = scenario_file("n6.toml");
        s.apply_overrides(&[format!("guidance.grip_brace_release_mps2={release}")]).unwrap();
        let report = run_swarm(
            &s,
            &opts(Mode::Lockstep, kill(Victim::Agent(2), 1.57, KillPhase::Boundary, OnDeath::Degrade)),
            &mut |_| {},
        )
        .unwrap();
        assert_clean(&report);
        report.summary
    };
    // The tick the survivors re-plan from depends on when the supervisor sees the death
    // (tick 158 or 159 here), and the SPEC system diverges from one of them, not from both
    // (a suite run on 0a250f1 saw contact at 13.45 s without the release): so only the
    // released run's outcome is asserted; the SPEC run's is reported.
    let spec = outcome("1e300");
    let released = outcome("10");
    assert_eq!(released.outcome, "contact", "{released:?}\nwithout the release: {spec:?}");
    assert_eq!(released.contact_by_end_agent, Some(true), "{released:?}");
}

#[test]
fn abort_ends_the_run_as_aborted_and_still_reports_everything() {
    let _one = serial();
    let s = Scenario::default();
    let report = run_swarm(
        &s,
        &opts(Mode::Lockstep, kill(Victim::Fusion, 3.0, KillPhase::Boundary, OnDeath::Abort)),
        &mut |_| {},
    )
    .unwrap();
    let run = &report.summary;
    assert_eq!(run.outcome, "aborted", "{run:?}");
    assert!(run.outcome_detail.as_deref().is_some_and(|d| d.contains("fusion")), "{run:?}");
    // Everything up to the kill was refereed and reported.
    assert!(run.steps >= 299 && run.steps <= 300 + 5, "{}", run.steps);
    assert_eq!(run.faults.len(), 1);
    assert_eq!(run.faults[0].action, "run aborted");
    assert_clean(&report);
}

#[test]
fn a_kill_after_the_end_is_reported_as_not_delivered() {
    let _one = serial();
    let s = Scenario::default();
    let report = run_swarm(
        &s,
        &opts(Mode::Lockstep, kill(Victim::Agent(2), 30.0, KillPhase::Boundary, OnDeath::Restart)),
        &mut |_| {},
    )
    .unwrap();
    let run = &report.summary;
    assert_eq!(run.outcome, "contact");
    assert_eq!(run.faults.len(), 1);
    assert!(run.faults[0].action.starts_with("not delivered"), "{:?}", run.faults);
    assert_clean(&report);
}

#[test]
fn real_time_kills_are_detected_and_the_run_completes() {
    let _one = serial();
    let s = Scenario::default();
    let plan = FaultPlan {
        kills: vec![
            Kill { victim: Victim::Agent(2), at_s: 3.0 },
            Kill { victim: Victim::Fusion, at_s: 6.0 },
            Kill { victim: Victim::Target, at_s: 9.0 },
        ],
        ..FaultPlan::default()
    };
    let report =
        run_swarm(&s, &opts(Mode::RealTime { hold_ms: 500, spin_us: 1000 }, plan), &mut |_| {}).unwrap();
    let run = &report.summary;
    assert!(["contact", "timeout"].contains(&run.outcome.as_str()), "{run:?}");
    assert_eq!(run.faults.len(), 3, "{:?}", run.faults);
    for f in &run.faults {
        // Detection time is measured and printed, never asserted (the machine is noisy).
        eprintln!(
            "real time: {} detected after {:.1} ms, recovered after {:?} ms",
            f.process, f.detected_after_ms, f.recovered_after_ms
        );
        assert!(f.action.starts_with("restarted"), "{f:?}");
        assert!(f.detected_after_ms.is_finite());
    }
    // Every agent, the target and fusion (replacements too) report their timing.
    assert_eq!(report.latency.len(), s.n_agents() + 2, "every process reports its timing");
    assert_clean(&report);
}

#[test]
fn a_fusion_restart_after_a_range_gated_grip_start_keeps_the_trajectory() {
    // `guidance.grip_range_m` latches the gripping phase on geometry, not on the tick alone:
    // a restarted fusion must resume it from its checkpoint. A 3-obstacle campaign field on
    // `thesis-obstacles.toml` (formation rows, line-of-sight open end, 80 m grip range).
    let _one = serial();
    let field = lasso_core::obstacle_field::RandomObstacles { count: 3, radius_m: 2.0 };
    let s = field.draw(&scenario_file("thesis-obstacles.toml"), 6_171_588_188_964_279_465).unwrap();
    let mut grip_from = None;
    let reference = Engine::new(&s, 0).run(|r| {
        if grip_from.is_none() && r.phase == lasso_core::messages::Phase::Gripping {
            grip_from = Some(r.t_s);
        }
    });
    let (grip_from, end) = (grip_from.unwrap(), reference.t_contact_s.expect("the reference grips"));
    assert!(grip_from > s.guidance.t_grip_s, "the range, not the clock, started the grip at {grip_from} s");
    let at_s = (grip_from + end) / 2.0;
    let report = run_swarm(
        &s,
        &opts(Mode::Lockstep, kill(Victim::Fusion, at_s, KillPhase::Mid, OnDeath::Restart)),
        &mut |_| {},
    )
    .expect("the swarm runs");
    let run = &report.summary;
    assert_eq!(run.faults.len(), 1, "{:?}", run.faults);
    assert!(run.faults[0].action.starts_with("restarted"), "{:?}", run.faults[0]);
    assert_eq!(run.trajectory_hash, reference.trajectory_hash, "fusion@{at_s}: {run:?}");
    assert_eq!(run.t_contact_s, reference.t_contact_s);
    assert_clean(&report);
}
