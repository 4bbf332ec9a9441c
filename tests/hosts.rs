//! Hosts (issue 13): a lockstep run spread over per-agent hosts — each an iceoryx2 domain of
//! its own, joined by one zenoh link process per host — reproduces `lasso sim` bit for bit,
//! also when the links lose frames (recovered end to end) or a link is killed (restarted),
//! and leaves no link process, no host's shared memory and no run directory behind.

mod common;

use common::*;
use lasso_core::scenario::Scenario;
use lasso_core::transport::file_prefix;
use lasso_processes::faults::{FaultPlan, Kill, OnDeath, Victim};
use lasso_processes::hosts::Placement;
use lasso_processes::launch::{LaunchOptions, Mode, run_dir, run_swarm};
use lasso_world::Engine;
use std::time::Duration;

fn per_agent_matches_sim(s: &Scenario) {
    per_agent_with_faults_matches_sim(s, FaultPlan::default());
}

/// A lockstep run over per-agent hosts with `faults` equals `sim`: hash, outcome, contact
/// time and agent, steps, and no message rejected.
fn per_agent_with_faults_matches_sim(
    s: &Scenario,
    faults: FaultPlan,
) -> lasso_processes::launch::SwarmReport {
    let _one = serial();
    let sim = Engine::new(s, 0).run(|_| {});
    let place = Placement::parse("per-agent", s.n_agents()).unwrap();
    let opts = LaunchOptions { hosts: Some(place.clone()), faults, ..opts(Mode::Lockstep) };
    let report = run_swarm(s, &opts, &mut |_| {}).expect("the swarm runs over hosts");
    let run = &report.summary;
    assert_eq!(run.trajectory_hash, sim.trajectory_hash, "{}: hosts {run:?} vs sim {sim:?}", s.scenario.name);
    assert_eq!(run.outcome, sim.outcome);
    assert_eq!(run.t_contact_s, sim.t_contact_s);
    assert_eq!(run.contact_agent, sim.contact_agent);
    assert_eq!(run.steps, sim.steps);
    // Nothing that crossed a link was rejected.
    assert_eq!(run.rejected_messages, sim.rejected_messages);
    assert_eq!(report.link_pids.len(), place.hosts as usize, "one link per host");
    assert_eq!(report.latency.len(), s.n_agents(), "every remote agent's report crossed its link");
    assert_clean(&report);
    report
}

/// Every link drops every 29th frame it sends of the tick data (states, scans, commands,
/// truth): without the end-to-end recovery the run stalls at the first drop and ends
/// aborted ("lost on a link"); with it the supervisor asks again and the run equals sim.
fn dropping_links_are_recovered(s: &Scenario) {
    let faults = FaultPlan { link_drop_every: Some(29), ..FaultPlan::default() };
    let report = per_agent_with_faults_matches_sim(s, faults);
    assert!(report.resends > 0, "frames were dropped, so the supervisor asked again");
    assert!(report.summary.faults.is_empty(), "{:?}", report.summary.faults);
}

#[test]
fn links_that_drop_every_29th_frame_are_recovered_end_to_end_and_the_run_equals_sim() {
    dropping_links_are_recovered(&Scenario::default());
}

#[test]
fn links_that_drop_scans_commands_and_truth_are_recovered_and_the_lidar_run_equals_sim() {
    dropping_links_are_recovered(&scenario_file("thesis-lidar.toml"));
}

#[test]
fn a_link_killed_in_lockstep_is_restarted_the_swarm_waits_and_the_run_equals_sim() {
    let kill = Kill { victim: Victim::Link(2), at_s: 5.0 };
    let report = per_agent_with_faults_matches_sim(
        &Scenario::default(),
        FaultPlan { kills: vec![kill], ..FaultPlan::default() },
    );
    let [f] = &report.summary.faults[..] else { panic!("one fault: {:?}", report.summary.faults) };
    assert_eq!(
        (f.process.as_str(), f.detected_by.as_str(), f.cause.as_str()),
        ("link:2", "link", "scheduled")
    );
    assert_eq!(f.tick, 500);
    assert!(f.action.starts_with("restarted as pid"), "{}", f.action);
    assert!(f.recovered_after_ms.is_some(), "the swarm went on after the restart");
    assert!(!report.link_pids.contains(&f.pid), "host 2 runs the replacement link");
}

#[test]
fn per_agent_hosts_reproduce_sim_bit_for_bit_with_perfect_state() {
    per_agent_matches_sim(&Scenario::default());
}

#[test]
fn per_agent_hosts_reproduce_sim_bit_for_bit_with_lidar_scans_crossing_the_links() {
    per_agent_matches_sim(&scenario_file("thesis-lidar.toml"));
}

#[test]
fn per_agent_hosts_reproduce_sim_bit_for_bit_for_six_agents() {
    per_agent_matches_sim(&scenario_file("n6.toml"));
}

/// A real-time run over per-agent hosts in which host `host`'s link closes its zenoh session
/// from `from_s` to `to_s`, under `policy`: it ends in contact with the one fault reported
/// (`link:H`, cause `partition`, detected by the link, at its tick), and nothing is left.
fn real_time_partition(
    host: u32,
    from_s: f64,
    to_s: f64,
    policy: OnDeath,
) -> lasso_processes::launch::SwarmReport {
    let _one = serial();
    let s = Scenario::default();
    let place = Placement::parse("per-agent", s.n_agents()).unwrap();
    let cut = lasso_processes::faults::Partition { host, from_s, to_s };
    let faults = FaultPlan { partitions: vec![cut], on_death: policy, ..FaultPlan::default() };
    let opts =
        LaunchOptions { hosts: Some(place), faults, ..opts(Mode::RealTime { hold_ms: 500, spin_us: 1000 }) };
    let report = run_swarm(&s, &opts, &mut |_| {}).expect("the swarm runs in real time over hosts");
    let run = &report.summary;
    assert_eq!(run.outcome, "contact", "{run:?}");
    let [f] = &run.faults[..] else { panic!("one fault: {:?}", run.faults) };
    assert_eq!(
        (f.process.as_str(), f.cause.as_str(), f.detected_by.as_str()),
        (format!("link:{host}").as_str(), "partition", "link")
    );
    assert_eq!(f.tick, (from_s / s.scenario.dt_s).round() as u64);
    // Detection and the time cut off are measured and printed, never asserted.
    eprintln!(
        "partition of host {host} ({from_s}-{to_s} s, {}): detected after {:.1} ms, recovered after {:?} ms; {}",
        policy.name(),
        f.detected_after_ms,
        f.recovered_after_ms,
        f.action
    );
    assert_clean(&report);
    report
}

#[test]
fn a_real_time_partition_of_one_agents_host_for_a_second_ends_in_contact_with_the_fault_reported() {
    // One second, 3-4 s: cut off for two (3-5 s), agent 2 rejoined 2.5-2.6 s after the cut at
    // a tick set by the machine's timing, and the outcome moved with it (`lasso run --mode
    // realtime --hosts per-agent --partition 2@3-5`, stop 23: contact at 14.06-14.38 s, once by
    // inner agent 3, and in one CI run end agents 1 and 4 meeting at 13.89 s); for one second,
    // five runs: contact by agent 4 at 13.83-13.99 s. The test is of the fault's detection,
    // report and rejoin, not of how large a disturbance the law survives.
    let report = real_time_partition(2, 3.0, 4.0, OnDeath::Restart);
    let f = &report.summary.faults[0];
    assert!(f.recovered_after_ms.is_some(), "agent 2 rejoined: {f:?}");
    assert!(f.action.contains("rejoined"), "{f:?}");
    // Cut off, agent 2 held its last command and then flew straight; the others did not.
    let agent = |id: u32| report.latency.iter().find(|r| r.header.sender_id == id).expect("its report");
    assert!(agent(2).straight_ticks > 0, "agent 2 flew straight while cut off");
    assert_eq!(agent(1).straight_ticks, 0);
}

#[test]
fn under_degrade_a_real_time_partition_drops_the_cut_off_agent_and_the_survivors_grip() {
    // Agent 3 at 4 s, as the lockstep degrade test kills it (agent 2 at 3 s diverges in real
    // time under degrade with one host too: `run --mode realtime --kill agent:2@3 --on-death degrade`).
    let report = real_time_partition(3, 4.0, 6.0, OnDeath::Degrade);
    let f = &report.summary.faults[0];
    assert!(f.action.starts_with("agent 3: dropped from the formation"), "{f:?}");
    assert!(f.action.contains("the agents stay out"), "the link came back and agent 3 stayed out: {f:?}");
    assert_ne!(report.summary.contact_agent, Some(3), "a dropped agent does not grip");
}

/// The radio: a real-time per-agent-hosts run whose links hold every tick-data frame for
/// 20 ms ends in contact, reports the settings, and the hop from fusion to every agent took
/// at least the delay (a floor the link imposes, not a timing of the machine).
#[test]
fn a_real_time_run_over_a_radio_with_20_ms_delay_ends_in_contact_and_reports_the_delay() {
    let _one = serial();
    let out = std::process::Command::new(exe())
        .args(["run", "--no-record", "--json", "--mode", "realtime", "--hosts", "per-agent"])
        .args(["--link-delay-ms", "20"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["outcome"], "contact", "{v}");
    assert_eq!(v["link"]["delay_ms"], 20.0);
    assert_eq!(v["link"]["loss"], 0.0);
    let lat = v["latency_us"].as_object().expect("per-agent latency");
    assert_eq!(lat.len(), 4);
    for (id, l) in lat {
        let hop = l["hop_p50"].as_f64().unwrap();
        assert!(hop >= 20_000.0, "agent {id}: fusion's command crossed in {hop} µs, under the 20 ms delay");
    }
    assert!(err.contains("delayed"), "the links held frames: {err}");
    let run_id = u64::from_str_radix(v["run_id"].as_str().unwrap(), 16).unwrap();
    for pid in v["child_pids"].as_array().unwrap() {
        assert!(!alive(pid.as_u64().unwrap() as u32), "child {pid} outlived the run");
    }
    assert!(shm_files(&file_prefix(run_id)).is_empty(), "shared memory left behind");
    assert!(!run_dir(run_id).exists(), "run directory left behind");
}

#[test]
fn a_malformed_hosts_spec_is_bad_input_naming_it() {
    for (spec, names) in [("fusion,target | agent:9", "agent 9"), ("fusion | agent:1,drone", "drone")] {
        let out =
            std::process::Command::new(exe()).args(["run", "--no-record", "--hosts", spec]).output().unwrap();
        assert_eq!(out.status.code(), Some(2), "{spec}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(names), "{spec}: {err}");
    }
    // Faults that need hosts, or other hosts than the run has, or real time.
    for (args, names) in [
        (&["--hosts", "per-agent", "--kill", "link:5@1"][..], "hosts 0..=4"),
        (&["--kill", "link:1@1"][..], "no hosts"),
        (&["--hosts", "per-agent", "--kill", "agent:2@1"][..], "host 2"),
        (&["--hosts", "per-agent", "--partition", "2@1-3"][..], "real time"),
        (&["--hosts", "per-agent", "--mode", "realtime", "--partition", "0@1-3"][..], "host 0"),
        (&["--hosts", "per-agent", "--mode", "realtime", "--partition", "2@3-1"][..], "end after"),
    ] {
        let out = std::process::Command::new(exe()).args(["run", "--no-record"]).args(args).output().unwrap();
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(names), "{args:?}: {err}");
    }
}

#[test]
fn sigkilling_a_supervisor_over_hosts_takes_its_links_with_it_and_clean_removes_every_host() {
    let mut sup = std::process::Command::new(exe())
        .args([
            "run",
            "--hosts",
            "fusion,target | agent:1,agent:2 | agent:3,agent:4",
            "--json",
            "--no-record",
        ])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let sup_pid = sup.id();
    // 3 links, 4 agents, target, fusion.
    wait_until("the swarm starts", Duration::from_secs(30), || children(sup_pid).len() == 9);
    let kids = children(sup_pid);
    let cmd = |pid: u32| -> Vec<String> {
        std::fs::read(format!("/proc/{pid}/cmdline"))
            .map(|b| b.split(|&c| c == 0).map(|a| String::from_utf8_lossy(a).to_string()).collect())
            .unwrap_or_default()
    };
    let args = cmd(kids[0]);
    assert_eq!(args.get(1).map(String::as_str), Some("link"), "the links start first: {args:?}");
    let run_id = args.iter().position(|a| a == "--run-id").and_then(|i| args.get(i + 1).cloned()).unwrap();
    let id = u64::from_str_radix(&run_id, 16).unwrap();
    // Wait for every host's domain, then kill the supervisor in the middle of the run.
    wait_until("every host's shared memory", Duration::from_secs(30), || {
        (0..3).all(|h| !shm_files(&lasso_core::transport::host_file_prefix(id, h)).is_empty())
    });
    sup.kill().unwrap();
    sup.wait().unwrap();
    wait_until("every child and link dies with the supervisor", Duration::from_secs(10), || {
        kids.iter().all(|&p| !alive(p))
    });
    let out = std::process::Command::new(exe()).arg("clean").output().unwrap();
    assert!(out.status.success());
    assert!(!run_dir(id).exists(), "lasso clean left the run directory");
    let left = shm_files(&file_prefix(id));
    assert!(left.is_empty(), "lasso clean left a host's shared memory: {left:?}");
}

#[test]
fn a_link_that_dies_under_policy_abort_ends_the_run_aborted_naming_it_and_leaves_nothing_behind() {
    let _one = serial();
    let s = Scenario::default();
    let place = Placement::parse("per-agent", s.n_agents()).unwrap();
    let faults = FaultPlan { on_death: OnDeath::Abort, ..FaultPlan::default() };
    let opts = LaunchOptions { hosts: Some(place), faults, ..opts(Mode::Lockstep) };
    let me = std::process::id();
    let mut killed = None;
    let report = run_swarm(&s, &opts, &mut |r| {
        if r.tick == 300 && killed.is_none() {
            // Host 2's link, found among this (supervising) process's children: those of
            // every thread (the test's own thread spawned them).
            let kids: Vec<u32> = std::fs::read_dir(format!("/proc/{me}/task"))
                .map(|d| {
                    d.flatten().flat_map(|t| children_of_task(me, &t.file_name().to_string_lossy())).collect()
                })
                .unwrap_or_default();
            let link = kids.into_iter().find(|&p| {
                let args = std::fs::read(format!("/proc/{p}/cmdline")).unwrap_or_default();
                let args: Vec<&[u8]> = args.split(|&c| c == 0).collect();
                args.get(1) == Some(&&b"link"[..])
                    && args.windows(2).any(|w| w[0] == b"--host" && w[1] == b"2")
            });
            if let Some(pid) = link {
                let _ = nix::sys::signal::kill(
                    nix::unistd::Pid::from_raw(pid as i32),
                    nix::sys::signal::Signal::SIGKILL,
                );
                killed = Some(pid);
            }
        }
    })
    .expect("the run ends with an outcome, not an error");
    assert!(killed.is_some(), "host 2's link was found");
    assert_eq!(report.summary.outcome, "aborted");
    let detail = report.summary.outcome_detail.clone().unwrap_or_default();
    assert!(detail.contains("link:2 exited"), "{detail}");
    let f = &report.summary.faults[0];
    assert_eq!(
        (f.process.as_str(), f.cause.as_str(), f.detected_by.as_str()),
        ("link:2", "unexpected", "link")
    );
    assert_clean(&report);
}

/// The children of thread `task` of process `pid`.
fn children_of_task(pid: u32, task: &str) -> Vec<u32> {
    std::fs::read_to_string(format!("/proc/{pid}/task/{task}/children"))
        .map(|c| c.split_whitespace().filter_map(|p| p.parse().ok()).collect())
        .unwrap_or_default()
}

#[test]
fn lasso_clean_kills_a_stale_runs_leftover_link_and_removes_its_hosts_files() {
    // A run whose supervisor is gone (its pid is a reaped child's) with host 1's link still
    // up: started here, so no parent-death signal takes it down.
    let id = lasso_processes::launch::new_run_id();
    let dir = run_dir(id);
    std::fs::create_dir_all(&dir).unwrap();
    let mut gone = std::process::Command::new("true").spawn().unwrap();
    let dead_pid = gone.id();
    gone.wait().unwrap();
    std::fs::write(dir.join("supervisor.pid"), dead_pid.to_string()).unwrap();
    let hex = format!("{id:016x}");
    let mut link = std::process::Command::new(exe())
        .args(["link", "--run-dir", &dir.display().to_string(), "--run-id", &hex, "--host", "1"])
        .args(["--listen", "tcp/127.0.0.1:0", "--service", "agent/1/state", "--local-role", "agent/1"])
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let host1 = lasso_core::transport::host_file_prefix(id, 1);
    wait_until("the link's shared memory", Duration::from_secs(30), || !shm_files(&host1).is_empty());
    let out = std::process::Command::new(exe()).arg("clean").output().unwrap();
    assert!(out.status.success());
    wait_until("lasso clean kills the leftover link", Duration::from_secs(10), || {
        link.try_wait().ok().flatten().is_some()
    });
    assert!(!dir.exists(), "lasso clean left the run directory");
    let left = shm_files(&file_prefix(id));
    assert!(left.is_empty(), "lasso clean left host 1's shared memory: {left:?}");
}

/// Every number of a JSON value, with its path.
fn numbers(v: &serde_json::Value, path: String, out: &mut Vec<(String, f64)>) {
    match v {
        serde_json::Value::Number(n) => out.push((path, n.as_f64().unwrap_or(f64::NAN))),
        serde_json::Value::Object(m) => m.iter().for_each(|(k, v)| numbers(v, format!("{path}.{k}"), out)),
        serde_json::Value::Array(a) => {
            a.iter().enumerate().for_each(|(i, v)| numbers(v, format!("{path}[{i}]"), out))
        }
        _ => {}
    }
}

/// A smoke test of `lasso bench ipc --hosts per-agent` with tiny counts: it runs, prints
/// one JSON object with every figure across hosts beside the one-host ones, and every
/// figure is a finite positive number (no timing is asserted: the goals are benchmarks).
#[test]
fn bench_ipc_across_per_agent_hosts_runs_with_tiny_counts_and_prints_finite_figures() {
    let _one = serial();
    let out = std::process::Command::new(exe())
        .args(["bench", "ipc", "--hosts", "per-agent", "--agents", "4", "--samples", "20"])
        .args(["--rt-seconds", "1", "--json"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("stdout is one JSON object");
    let size = &v["sizes"][0];
    assert_eq!(size["n_agents"], 4);
    let h = &size["hosts"];
    assert_eq!((h["placement"].as_str(), h["hosts"].as_u64()), (Some("per-agent"), Some(5)));
    for key in [
        "raw_round_trip",
        "raw_round_trip_2k",
        "raw_lockstep_tick",
        "raw_lockstep_tick_placed",
        "pipeline_lockstep_tick",
        "realtime_latency",
    ] {
        assert!(h[key]["count"].as_u64().is_some_and(|c| c >= 20), "{key}: {}", h[key]);
    }
    for key in ["lockstep_goal_met", "realtime_goal_met"] {
        assert!(h[key].is_boolean(), "{key}");
    }
    let mut all = Vec::new();
    numbers(size, "sizes[0]".into(), &mut all);
    assert!(all.len() > 40, "{all:?}");
    for (path, x) in all {
        assert!(x.is_finite() && x >= 0.0, "{path} = {x}");
        assert!(x > 0.0 || path.ends_with("link_resends"), "{path} = {x}");
    }
}

/// A tiny delay campaign (2 delays × 1 real-time run over per-agent hosts, 2 s of the
/// engagement) writes its JSON — a row per delay, every run with its seed and the command
/// that replays it — and its plot, under a temp directory it removes.
#[test]
fn a_tiny_delay_campaign_writes_its_json_and_plot_with_every_runs_seed() {
    let _one = serial();
    let dir = TempDir::new("delay-campaign");
    let out = std::process::Command::new(exe())
        .args(["campaign", "delay", "--delays-ms", "0,50", "--runs-per-delay", "1", "--seed", "7"])
        .args(["--set", "scenario.t_max_s=2", "--out"])
        .arg(&dir.0)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("delay ms") && text.contains("contact rate"), "{text}");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.0.join("delay.json")).unwrap()).unwrap();
    assert_eq!(v["delays_ms"], serde_json::json!([0.0, 50.0]));
    let rows = v["rows"].as_array().unwrap();
    assert_eq!(rows.iter().map(|r| r["delay_ms"].as_f64().unwrap()).collect::<Vec<_>>(), [0.0, 50.0]);
    assert!(rows.iter().all(|r| r["runs"] == 1));
    let results = v["results"].as_array().unwrap();
    assert_eq!(results.len(), 2);
    let seed = lasso_world::seed::run_seed(7, 0);
    for r in results {
        assert_eq!(r["seed"].as_u64(), Some(seed), "run 0 has the same seed at every delay");
        assert!(r["error"].is_null(), "{r}");
        let replay = r["replay"].as_str().unwrap();
        assert!(replay.contains(&format!("--set scenario.seed={seed}")), "{replay}");
        let d = r["delay_ms"].as_f64().unwrap();
        assert!(replay.contains(&format!("--link-delay-ms {d}")), "{replay}");
        assert!(r["worst_agent_p99_us"].as_f64().is_some_and(|p| p.is_finite() && p > 0.0), "{r}");
    }
    let png = std::fs::read(dir.0.join("delay.png")).unwrap();
    assert!(png.len() > 1000 && png.starts_with(b"\x89PNG"), "a PNG image");
    drop(dir);
    assert!(!std::env::temp_dir().join(format!("lasso-test-delay-campaign-{}", std::process::id())).exists());
}
