//! The swarm as processes over iceoryx2 (lockstep and real time): bit-identity with the
//! in-process engine, the process tree, clean-up, isolation, and death with the supervisor.
//! No test asserts a timing; waits are bounded by watchdogs.

mod common;
use common::{alive, assert_clean, exe, opts, scenario_file, serial, wait_until};
use lasso_core::scenario::Scenario;
use lasso_core::transport::file_prefix;
use lasso_processes::launch::{LaunchOptions, Mode, SwarmReport, run_dir, run_swarm};
use lasso_world::Engine;
use std::path::Path;
use std::time::Duration;

fn lockstep_matches_sim(s: &Scenario) {
    let _one = serial();
    let sim = Engine::new(s, 0).run(|_| {});
    let report = run_swarm(s, &opts(Mode::Lockstep), &mut |_| {}).expect("the swarm runs");
    let run = &report.summary;
    assert_eq!(
        run.trajectory_hash, sim.trajectory_hash,
        "{}: lockstep {run:?} vs sim {sim:?}",
        s.scenario.name
    );
    assert_eq!(run.outcome, sim.outcome);
    assert_eq!(run.t_contact_s, sim.t_contact_s);
    assert_eq!(run.steps, sim.steps);
    // Every agent measured state published → command received for every tick (issue 11).
    assert_eq!(report.latency.len(), s.n_agents(), "one latency report per agent");
    for (i, r) in report.latency.iter().enumerate() {
        assert_eq!(r.header.sender_id, i as u32 + 1);
        assert_eq!(r.realtime, 0);
        // The swarm runs up to LOCKSTEP_WINDOW ticks ahead of the referee's last tick.
        let ahead = lasso_core::transport::LOCKSTEP_WINDOW + 2;
        assert!(
            r.count + 1 >= run.steps && r.count <= run.steps + ahead,
            "agent {}: {} commands for {} ticks",
            i + 1,
            r.count,
            run.steps
        );
        assert!(r.p50_us > 0.0 && r.p90_us >= r.p50_us && r.p99_us >= r.p90_us && r.max_us >= r.p99_us);
        assert_eq!(u64::from(r.buckets.iter().sum::<u32>()), r.count, "every sample is in a bucket");
    }
    assert_clean(&report);
}

#[test]
fn lockstep_run_reproduces_sim_bit_for_bit_with_perfect_state() {
    lockstep_matches_sim(&Scenario::default());
}

#[test]
fn lockstep_run_reproduces_sim_bit_for_bit_with_lidar_and_ekf() {
    lockstep_matches_sim(&scenario_file("thesis-lidar.toml"));
}

#[test]
fn lockstep_run_with_obstacles_reproduces_sim_bit_for_bit() {
    // A static obstacle the engagement ends at and a moving one it never meets (SPEC §13).
    let mut s = Scenario::default();
    s.scenario.name = "obstacles".into();
    for (p, r, v) in [([40.0, 30.0], 3.0, [0.0, 0.0]), ([90.0, -40.0], 2.0, [0.0, 4.0])] {
        s.obstacles.push(lasso_core::scenario::ObstacleSpec { position_m: p, radius_m: r, velocity_mps: v });
    }
    s.validate().unwrap();
    lockstep_matches_sim(&s);
}

#[test]
fn lockstep_run_avoiding_a_field_of_obstacles_reproduces_sim_bit_for_bit() {
    // Five obstacles, two moving, that the guidance avoids (SPEC §13): every avoidance row's
    // solve runs in fusion's process as in sim.
    let s = common::scenario_file("obstacle-field.toml");
    let mut avoided = 0;
    Engine::new(&s, 0).run(|r| {
        avoided += usize::from(
            r.commands.iter().any(|c| c.flags & lasso_core::messages::command_flags::AVOIDING != 0),
        )
    });
    assert!(avoided > 0, "the guidance avoided nothing");
    lockstep_matches_sim(&s);
}

#[test]
fn lockstep_run_reproduces_sim_bit_for_bit_for_three_and_six_agents() {
    lockstep_matches_sim(&scenario_file("n3.toml"));
    lockstep_matches_sim(&scenario_file("n6.toml"));
}

/// The children of this process (every thread's), read from /proc.
fn my_children() -> Vec<u32> {
    let mut out = Vec::new();
    if let Ok(tasks) = std::fs::read_dir("/proc/self/task") {
        for t in tasks.flatten() {
            if let Ok(c) = std::fs::read_to_string(t.path().join("children")) {
                out.extend(c.split_whitespace().filter_map(|p| p.parse::<u32>().ok()));
            }
        }
    }
    out
}

fn cmdline(pid: u32) -> Vec<String> {
    std::fs::read(format!("/proc/{pid}/cmdline"))
        .map(|b| {
            b.split(|&c| c == 0)
                .filter(|a| !a.is_empty())
                .map(|a| String::from_utf8_lossy(a).into_owned())
                .collect()
        })
        .unwrap_or_default()
}

#[test]
fn during_a_run_the_children_are_n_agents_a_target_and_a_fusion_process() {
    let _one = serial();
    let s = Scenario::default();
    let mut seen: Option<Vec<(u32, Vec<String>)>> = None;
    let before = my_children();
    let report = run_swarm(&s, &opts(Mode::Lockstep), &mut |r| {
        if r.tick == 100 {
            seen = Some(
                my_children().into_iter().filter(|p| !before.contains(p)).map(|p| (p, cmdline(p))).collect(),
            );
        }
    })
    .unwrap();
    let seen = seen.expect("the run reached tick 100");
    let run_id = format!("{:016x}", report.run_id);
    let of_run: Vec<&(u32, Vec<String>)> = seen.iter().filter(|(_, c)| c.contains(&run_id)).collect();
    let role = |name: &str| of_run.iter().filter(|(_, c)| c.get(1).is_some_and(|r| r == name)).count();
    assert_eq!(role("agent"), 4, "{seen:?}");
    assert_eq!(role("target"), 1, "{seen:?}");
    assert_eq!(role("fusion"), 1, "{seen:?}");
    let mut pids: Vec<u32> = of_run.iter().map(|(p, _)| *p).collect();
    let mut reported = report.child_pids.clone();
    pids.sort_unstable();
    reported.sort_unstable();
    assert_eq!(pids, reported);
    assert_clean(&report);
}

#[test]
fn two_runs_in_parallel_do_not_interfere() {
    let n5 = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/n5.toml");
    let start = |extra: &[&std::ffi::OsStr]| {
        std::process::Command::new(exe())
            .args(["run", "--json", "--no-record"])
            .args(extra)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap()
    };
    // Both supervisors run at once, each its own process.
    let (a, b) = (start(&[]), start(&["--scenario".as_ref(), n5.as_os_str()]));
    let (a, b) = (a.wait_with_output().unwrap(), b.wait_with_output().unwrap());
    let json = |o: &std::process::Output| -> serde_json::Value {
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        serde_json::from_slice(&o.stdout).unwrap()
    };
    let (ja, jb) = (json(&a), json(&b));
    assert_ne!(ja["run_id"], jb["run_id"]);
    let sim_a = Engine::new(&Scenario::default(), 0).run(|_| {});
    let sim_b = Engine::new(&scenario_file("n5.toml"), 0).run(|_| {});
    assert_eq!(ja["trajectory_hash"].as_str(), Some(sim_a.trajectory_hash.as_str()), "{ja}");
    assert_eq!(jb["trajectory_hash"].as_str(), Some(sim_b.trajectory_hash.as_str()), "{jb}");
    for j in [&ja, &jb] {
        let run_id = u64::from_str_radix(j["run_id"].as_str().unwrap(), 16).unwrap();
        let child_pids =
            j["child_pids"].as_array().unwrap().iter().map(|p| p.as_u64().unwrap() as u32).collect();
        let summary = sim_a.clone();
        assert_clean(&SwarmReport {
            summary,
            run_id,
            child_pids,
            tick_us_p50_p99: None,
            latency: Vec::new(),
            link_pids: Vec::new(),
            resends: 0,
            clock: None,
        });
    }
}

#[test]
fn sigkilling_the_supervisor_takes_its_children_with_it_and_clean_removes_the_rest() {
    // A real-time run lasts as long as the engagement: long enough to kill mid-run.
    let mut sup = std::process::Command::new(exe())
        .args(["run", "--mode", "realtime", "--json", "--no-record"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let sup_pid = sup.id();
    let children = |pid: u32| -> Vec<u32> {
        std::fs::read_to_string(format!("/proc/{pid}/task/{pid}/children"))
            .map(|c| c.split_whitespace().filter_map(|p| p.parse().ok()).collect())
            .unwrap_or_default()
    };
    wait_until("the swarm starts", Duration::from_secs(30), || children(sup_pid).len() == 6);
    let kids = children(sup_pid);
    let run_id = cmdline(kids[0])
        .iter()
        .position(|a| a == "--run-id")
        .and_then(|i| cmdline(kids[0]).get(i + 1).cloned());
    sup.kill().unwrap();
    sup.wait().unwrap();
    wait_until("every child dies with the supervisor", Duration::from_secs(10), || {
        kids.iter().all(|&p| !alive(p))
    });
    // The run's files stay behind after a SIGKILL; `lasso clean` removes them.
    let out = std::process::Command::new(exe()).arg("clean").output().unwrap();
    assert!(out.status.success());
    if let Some(hex) = run_id {
        let id = u64::from_str_radix(&hex, 16).unwrap();
        assert!(!run_dir(id).exists(), "lasso clean left the run directory");
        let prefix = file_prefix(id);
        let left = std::fs::read_dir("/dev/shm")
            .unwrap()
            .flatten()
            .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
            .count();
        assert_eq!(left, 0, "lasso clean left shared memory");
    } else {
        panic!("could not read the run id of the children");
    }
}

#[test]
fn real_time_runs_reach_contact_and_report_every_agents_latency() {
    let _one = serial();
    for s in [Scenario::default(), scenario_file("thesis-lidar.toml")] {
        let report =
            run_swarm(&s, &opts(Mode::RealTime { hold_ms: 500, spin_us: 1000 }), &mut |_| {}).unwrap();
        assert_eq!(report.summary.outcome, "contact", "{}: {:?}", s.scenario.name, report.summary);
        // Every agent, then the target, then fusion.
        let senders: Vec<u32> = report.latency.iter().map(|r| r.header.sender_id).collect();
        let mut want: Vec<u32> = (1..=s.n_agents() as u32).collect();
        want.extend([lasso_core::messages::TARGET_ID, lasso_core::messages::FUSION_ID]);
        assert_eq!(senders, want);
        let n = s.n_agents();
        let (agents, others) = report.latency.split_at(n);
        assert!(agents.iter().all(|r| r.count > 100 && r.p50_us > 0.0 && r.p99_us >= r.p50_us));
        assert!(others[1].count > 100, "fusion measured its cycles");
        for r in &report.latency {
            assert_eq!(r.realtime, 1);
            assert_eq!(u64::from(r.buckets.iter().sum::<u32>()), r.count, "every sample is in a bucket");
            assert!(r.windows > 0 && r.window_late_us[..r.windows as usize].iter().any(|&v| v > 0.0));
            assert_ne!(r.hot_path_allocations, u64::MAX, "the binary counts allocations");
            let per_window: u64 = r.window_misses.iter().map(|&m| u64::from(m)).sum();
            assert_eq!(per_window, r.deadline_misses, "every miss is in its window");
        }
        let stalls = lasso_core::latency::machine_stalls(&report.latency, s.scenario.dt_s * 1e6);
        for (r, in_stalls) in report.latency.iter().zip(&stalls.misses_in_stalls) {
            assert!(*in_stalls <= r.deadline_misses, "{stalls:?}");
        }
        assert_eq!(*stalls.misses_in_stalls.last().unwrap(), 0, "fusion is never part of a machine stall");
        // The counts are printed, not asserted: besides lasso's own (none in the agents'
        // and target's periods, see tests/hot_path.rs), iceoryx2 0.10 allocates in its error
        // path when a wake-up cannot be delivered because the reader's socket is full, which
        // a loaded machine can cause at any time.
        let counts: Vec<u64> = report.latency.iter().map(|r| r.hot_path_allocations).collect();
        eprintln!("{}: allocations in the periods (agents…, target, fusion): {counts:?}", s.scenario.name);
        assert_clean(&report);
    }
}

#[test]
fn lasso_run_json_has_every_agents_lockstep_latency() {
    let out = std::process::Command::new(exe()).args(["run", "--no-record", "--json"]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["mode"], "lockstep");
    for id in 1..=4 {
        let a = &v["latency_us"][id.to_string()];
        for key in ["p50", "p90", "p99", "max", "count"] {
            assert!(a[key].as_f64().is_some_and(|x| x > 0.0), "agent {id}: {key} in {a}");
        }
        for key in ["hop_p50", "hop_p99", "deadline_misses", "held_ticks", "straight_ticks"] {
            assert!(a[key].is_null(), "agent {id}: {key} is real-time only: {a}");
        }
    }
    let human = std::process::Command::new(exe()).args(["run", "--no-record"]).output().unwrap();
    let text = String::from_utf8_lossy(&human.stdout);
    assert!(text.contains("latency, µs") && text.contains("  agent      p50"), "{text}");
}

#[test]
fn a_rogue_publishing_every_kind_of_bad_message_is_rejected_and_changes_nothing() {
    let _one = serial();
    let s = scenario_file("thesis-lidar.toml");
    let sim = Engine::new(&s, 0).run(|_| {});
    let report = run_swarm(&s, &LaunchOptions { rogue: true, ..opts(Mode::Lockstep) }, &mut |_| {}).unwrap();
    let r = &report.summary;
    eprintln!("rejected_messages: {:?}", r.rejected_messages);
    for (reason, count) in &r.rejected_messages {
        assert!(*count > 0, "no {reason} rejection counted: {:?}", r.rejected_messages);
    }
    assert_eq!(r.rejected_messages.len(), 6);
    assert_eq!(r.trajectory_hash, sim.trajectory_hash, "the rogue changed the run: {r:?}");
    assert_eq!(r.t_contact_s, sim.t_contact_s);
    assert_clean(&report);
}

/// Known limitation, kept as a runnable check (`cargo test --release --test swarm -- --ignored`):
/// two swarms supervised from two threads of one process.
#[test]
#[ignore = "slow; a check for the stall described at IN_PROCESS in tests/common"]
fn two_in_process_supervisors_in_parallel() {
    let a = Scenario::default();
    let b = scenario_file("n5.toml");
    for _ in 0..5 {
        let (ra, rb) = std::thread::scope(|sc| {
            let ha = sc.spawn(|| run_swarm(&a, &opts(Mode::Lockstep), &mut |_| {}).unwrap());
            let hb = sc.spawn(|| run_swarm(&b, &opts(Mode::Lockstep), &mut |_| {}).unwrap());
            (ha.join().unwrap(), hb.join().unwrap())
        });
        assert_eq!(
            ra.summary.trajectory_hash,
            Engine::new(&a, 0).run(|_| {}).trajectory_hash,
            "{:?}",
            ra.summary
        );
        assert_eq!(
            rb.summary.trajectory_hash,
            Engine::new(&b, 0).run(|_| {}).trajectory_hash,
            "{:?}",
            rb.summary
        );
    }
}

#[test]
fn lockstep_run_of_a_generated_thirty_two_agent_arc_reproduces_sim() {
    let spec = lasso_core::formation::FormationSpec::new(lasso_core::formation::FormationKind::Arc, 32);
    let (s, _) = lasso_core::formation::formation_scenario(&spec).unwrap();
    lockstep_matches_sim(&s);
}
