//! End-to-end: the built-in thesis scenario (its chapter 4.1, SPEC §10) and the scenario
//! files in `scenarios/`, run by the in-process engine.

mod common;
use common::scenario_file;
use lasso_core::scenario::Scenario;
use lasso_world::{Engine, RunSummary};

fn run(s: &Scenario) -> RunSummary {
    Engine::new(s, 0).run(|_| {})
}

#[test]
fn thesis_initial_state_matches_the_geometry_reported_by_the_thesis() {
    let s = run(&Scenario::default());
    assert!((s.r_x_initial_m - 205.66).abs() < 0.01, "r_X(0) = {}", s.r_x_initial_m);
    assert!((s.v_r_x_initial_mps + 12.922).abs() < 0.002, "V_r,X(0) = {}", s.v_r_x_initial_mps);
    assert!(s.y_x_initial.unwrap() > 0.0);
}

#[test]
fn thesis_engagement_grips_near_the_reported_time_with_the_open_end_turned_and_links_held() {
    let scenario = Scenario::default();
    let w = scenario.guidance.w;
    let mut worst_after_10s: f64 = 0.0;
    let mut open_end_deg = f64::NAN;
    let summary = Engine::new(&scenario, 0).run(|r| {
        if r.t_s >= 10.0 {
            worst_after_10s = worst_after_10s.max((r.diag.y_x_m2().unwrap() - w).abs());
        }
        open_end_deg = r.diag.theta_1n_rad().to_degrees();
    });
    assert_eq!(summary.outcome, "contact", "{summary:?}");
    let agent = summary.contact_agent.unwrap();
    assert!(agent == 1 || agent == 4, "contact by agent {agent}");
    assert_eq!(summary.contact_by_end_agent, Some(true));
    let t = summary.t_contact_s.unwrap();
    assert!((t - 13.83).abs() <= 0.5, "contact at {t} s");
    assert!(worst_after_10s < 0.5, "|y_X − w| reached {worst_after_10s} after 10 s");
    assert!((open_end_deg + 10.0).abs() < 1.0, "open end {open_end_deg}° at contact");
    assert!((summary.open_end_final_deg + 10.0).abs() < 1.0);
    assert!(summary.max_link_drift_m < 0.01, "drift {} m", summary.max_link_drift_m);
    assert_eq!(summary.degenerate_steps, 0);
    assert_eq!(summary.limit_hits, 0, "the default limits must leave the thesis case unchanged");
}

#[test]
fn without_the_link_stabiliser_the_links_drift_more() {
    let mut s = Scenario::default();
    let with = run(&s).max_link_drift_m;
    s.apply_overrides(&["guidance.link_kp=0".into(), "guidance.link_kd=0".into()]).unwrap();
    let without = run(&s);
    assert_eq!(without.outcome, "contact");
    assert!(without.max_link_drift_m > 3.0 * with, "with {with} m, without {} m", without.max_link_drift_m);
}

#[test]
fn shipped_thesis_file_is_the_built_in_default() {
    assert_eq!(scenario_file("thesis.toml"), Scenario::default());
}

#[test]
fn formations_of_three_five_six_and_eight_agents_reach_contact_without_collisions() {
    for (file, n) in [("n3.toml", 3), ("n5.toml", 5), ("n6.toml", 6), ("n8.toml", 8)] {
        let s = run(&scenario_file(file));
        assert_eq!(s.n_agents, n);
        assert_eq!(s.outcome, "contact", "{file}: {s:?}");
        assert!(s.t_contact_s.unwrap() < 20.0, "{file}: {s:?}");
    }
}

#[test]
fn the_same_scenario_gives_the_same_trajectory_hash_and_a_1e9_change_does_not() {
    let s = Scenario::default();
    let (a, b) = (run(&s), run(&s));
    assert_eq!(a.trajectory_hash, b.trajectory_hash);
    assert_eq!(a.t_contact_s, b.t_contact_s);
    let mut moved = s.clone();
    moved.agents[1].position_m[0] += 1e-9;
    assert_ne!(run(&moved).trajectory_hash, a.trajectory_hash);
    let mut gain = s.clone();
    gain.guidance.k_cone += 1e-9;
    assert_ne!(run(&gain).trajectory_hash, a.trajectory_hash);
}

#[test]
fn well_posed_engagements_with_the_default_grip_extension_are_the_bare_law_to_the_bit() {
    // The grip extension (damping and graze cap) engages only where the bare SPEC §6 law
    // fails; n = 3 is the tightest shipped geometry (row-angle sine down to 0.08), where the
    // old angle-only damping moved contact from 13.33 to 14.10 s.
    for file in ["n3.toml", "n5.toml", "thesis.toml", "thesis-lidar.toml"] {
        let s = scenario_file(file);
        let mut bare = s.clone();
        bare.apply_overrides(&["guidance.grip_damping=0".into()]).unwrap();
        bare.validate().unwrap();
        let (a, b) = (run(&s), run(&bare));
        assert_eq!(a.outcome, "contact", "{file}: {a:?}");
        assert_eq!(a.trajectory_hash, b.trajectory_hash, "{file}");
        assert_eq!(a.t_contact_s, b.t_contact_s, "{file}");
    }
    // And the comparison can fail: the old angle-only band changes n = 3.
    let mut old = scenario_file("n3.toml");
    old.apply_overrides(&[
        "guidance.grip_damping_below=0.3".into(),
        "guidance.grip_damping_above_mps2=50".into(),
    ])
    .unwrap();
    let mut bare = old.clone();
    bare.apply_overrides(&["guidance.grip_damping=0".into()]).unwrap();
    assert_ne!(run(&old).trajectory_hash, run(&bare).trajectory_hash);
}

#[test]
fn a_target_running_away_ends_in_timeout_not_a_crash() {
    let mut s = Scenario::default();
    s.apply_overrides(&[
        "target.heading_deg=45".into(),
        "target.speed_mps=30".into(),
        "target.lateral_accel_mps2=0".into(),
        "scenario.t_max_s=5".into(),
    ])
    .unwrap();
    s.validate().unwrap();
    let r = run(&s);
    assert!(matches!(r.outcome.as_str(), "timeout" | "diverged"), "{r:?}");
    assert_eq!(r.t_contact_s, None);
}

#[test]
fn well_posed_engagements_never_release_the_end_braces() {
    // The brace release (issue 11 item 3) engages only where the SPEC system fails: every
    // shipped scenario runs the SPEC law of §5/§6 to the bit (two runs of this build).
    for f in ["thesis.toml", "thesis-lidar.toml", "n3.toml", "n5.toml", "n6.toml", "n8.toml"] {
        let s = scenario_file(f);
        let mut spec = s.clone();
        spec.apply_overrides(&["guidance.grip_brace_release_mps2=1e300".into()]).unwrap();
        let (a, b) = (run(&s), run(&spec));
        assert_eq!(a.outcome, "contact", "{f}");
        assert_eq!(a.trajectory_hash, b.trajectory_hash, "{f}");
    }
}

#[test]
fn released_end_braces_are_solved_with_the_structured_default_too() {
    // grip_end_braces = false leaves 2n − 5 link rows, which the banded solve does not
    // take; the caging solve goes through the SVD then, so both solvers agree.
    let mut s = Scenario::default();
    s.apply_overrides(&["guidance.grip_end_braces=false".into()]).unwrap();
    let structured = run(&s);
    s.apply_overrides(&["guidance.solver=\"svd\"".into()]).unwrap();
    let svd = run(&s);
    assert_eq!(structured.outcome, "contact", "{structured:?}");
    assert_eq!(structured.degenerate_steps, 0, "{structured:?}");
    assert_eq!(structured.t_contact_s, svd.t_contact_s);
}
