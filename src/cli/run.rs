//! `lasso run`: the swarm as processes, its summary, and what each process measured of its
//! own timing (per-agent latency in both modes; in real time the deadline misses of every
//! agent, of fusion's cycles and of the target's periods, with the worst lateness).

use crate::{FaultArgs, RunMode, RunRecordArgs, ScenarioArgs, launch_options, load, print_human};
use lasso_core::messages::{FUSION_ID, LatencyReport, TARGET_ID};
use lasso_processes::launch::SwarmReport;
use serde_json::{Value, json};

/// The process a report came from, as `--kill` names it: `agent:3`, `target`, `fusion`.
fn process(r: &LatencyReport) -> String {
    match r.header.sender_id {
        TARGET_ID => "target".into(),
        FUSION_ID => "fusion".into(),
        i => format!("agent:{i}"),
    }
}

fn is_agent(r: &LatencyReport) -> bool {
    r.header.sender_id < TARGET_ID
}

/// A number, or null where it was not measured (NaN).
fn num(v: f64) -> Value {
    if v.is_finite() { v.into() } else { Value::Null }
}

fn allocations(r: &LatencyReport) -> Value {
    if r.hot_path_allocations == u64::MAX { Value::Null } else { r.hot_path_allocations.into() }
}

/// The JSON fields of the reports: `latency_us` keyed by agent id (in lockstep the
/// real-time-only fields are null), `fusion_latency_us`, `deadline_misses` (the total) and
/// `deadlines` and `hot_path_allocations` per process.
fn report_json(v: &mut Value, report: &SwarmReport) {
    let mut lat = serde_json::Map::new();
    let mut deadlines = serde_json::Map::new();
    let mut allocs = serde_json::Map::new();
    for r in &report.latency {
        let rt = r.realtime == 1;
        let rt_only = |x: Value| if rt { x } else { Value::Null };
        let entry = json!({
            "p50": r.p50_us, "p90": r.p90_us, "p99": r.p99_us, "max": r.max_us, "count": r.count,
            "hop_p50": rt_only(num(r.hop_p50_us)), "hop_p99": rt_only(num(r.hop_p99_us)),
            "deadline_misses": rt_only(r.deadline_misses.into()),
            "held_ticks": rt_only(r.held_ticks.into()),
            "straight_ticks": rt_only(r.straight_ticks.into()),
            "worst_late_us": rt_only(r.worst_late_us.into()),
        });
        if is_agent(r) {
            lat.insert(r.header.sender_id.to_string(), entry);
        } else if r.header.sender_id == FUSION_ID {
            v["fusion_latency_us"] = json!({
                "p50": r.p50_us, "p90": r.p90_us, "p99": r.p99_us, "max": r.max_us, "cycles": r.count,
            });
        }
        if rt {
            deadlines
                .insert(process(r), json!({"misses": r.deadline_misses, "worst_late_us": r.worst_late_us}));
            allocs.insert(process(r), allocations(r));
        }
    }
    v["latency_us"] = lat.into();
    if !deadlines.is_empty() {
        v["deadline_misses"] = report.latency.iter().map(|r| r.deadline_misses).sum::<u64>().into();
        v["deadlines"] = deadlines.into();
        v["hot_path_allocations"] = allocs.into();
    }
}

/// The human table of the reports.
fn report_table(report: &SwarmReport) {
    let agents: Vec<&LatencyReport> = report.latency.iter().filter(|r| is_agent(r)).collect();
    let realtime = report.latency.iter().any(|r| r.realtime == 1);
    if !agents.is_empty() && !realtime {
        println!("latency, µs     (state published → its command at the agent, lockstep)");
        println!("  agent      p50      p90      p99      max   count");
        for r in &agents {
            println!(
                "  {:>5} {:>8.0} {:>8.0} {:>8.0} {:>8.0} {:>7}",
                r.header.sender_id, r.p50_us, r.p90_us, r.p99_us, r.max_us, r.count
            );
        }
    }
    if realtime {
        println!("latency, µs     (input stamp → command at the agent; hop = fusion → agent)");
        println!("  agent      p50      p90      p99      max   count  hop p50  hop p99  misses  worst late");
        for r in &agents {
            println!(
                "  {:>5} {:>8.0} {:>8.0} {:>8.0} {:>8.0} {:>7} {:>8.0} {:>8.0} {:>7} {:>8.0} µs",
                r.header.sender_id,
                r.p50_us,
                r.p90_us,
                r.p99_us,
                r.max_us,
                r.count,
                r.hop_p50_us,
                r.hop_p99_us,
                r.deadline_misses,
                r.worst_late_us
            );
        }
        for r in report.latency.iter().filter(|r| !is_agent(r)) {
            let what = if r.header.sender_id == FUSION_ID {
                format!(
                    "{} cycles, newest input → commands out p50 {:.0} µs, p99 {:.0} µs, max {:.0} µs",
                    r.count, r.p50_us, r.p99_us, r.max_us
                )
            } else {
                "periods".to_string()
            };
            println!(
                "  {:<7} {what}; {} misses, worst late {:.0} µs",
                process(r),
                r.deadline_misses,
                r.worst_late_us
            );
        }
        let counted: Vec<String> = report
            .latency
            .iter()
            .filter(|r| r.hot_path_allocations != u64::MAX)
            .map(|r| format!("{} {}", process(r), r.hot_path_allocations))
            .collect();
        if !counted.is_empty() {
            println!("hot-path allocs {}", counted.join(", "));
        }
    }
}

/// `lasso run`.
#[allow(clippy::too_many_arguments)] // the flags of `lasso run`, passed through
pub fn run(
    args: &ScenarioArgs,
    mode: RunMode,
    json: bool,
    spin_us: u64,
    hold_ms: u64,
    rt_spin_us: u64,
    faults: &FaultArgs,
    record: &RunRecordArgs,
    sched: &super::roles::SchedArgs,
) -> anyhow::Result<()> {
    use lasso_processes::launch::{Mode, install_interrupt_handler, run_swarm};
    let scenario = load(args)?;
    scenario.check_process_limit()?;
    let plan = faults.plan(&scenario)?;
    install_interrupt_handler();
    let mode_opt = match mode {
        RunMode::Lockstep => Mode::Lockstep,
        RunMode::Realtime => Mode::RealTime { hold_ms, spin_us: rt_spin_us },
    };
    let mut opts = launch_options(mode_opt, spin_us, plan)?;
    opts.sched = sched.options()?;
    let source = if matches!(mode, RunMode::Lockstep) { "run lockstep" } else { "run realtime" };
    let mut recorder = (!record.no_record)
        .then(|| lasso_lab::record::RunRecorder::new(&record.record_dir, &scenario, source));
    let report = run_swarm(&scenario, &opts, &mut |r| recorder.iter_mut().for_each(|rec| rec.tick(r)))?;
    if let Some(path) = recorder.map(|r| r.finish(&report.summary, &report.latency)).transpose()?.flatten() {
        eprintln!("recorded {}", path.display());
    }
    if json {
        let mut v = serde_json::to_value(&report.summary)?;
        v["mode"] = match mode {
            RunMode::Lockstep => "lockstep",
            RunMode::Realtime => "realtime",
        }
        .into();
        report_json(&mut v, &report);
        v["run_id"] = format!("{:016x}", report.run_id).into();
        v["child_pids"] = report.child_pids.clone().into();
        if let Some([p50, p99]) = report.tick_us_p50_p99 {
            v["tick_us"] = json!({"p50": p50, "p99": p99});
        }
        println!("{v}");
        return Ok(());
    }
    print_human(&report.summary);
    for f in &report.summary.faults {
        let timing = if f.pid == 0 {
            String::new()
        } else {
            format!(
                ", detected after {:.1} ms ({}), recovered after {}",
                f.detected_after_ms,
                f.detected_by,
                f.recovered_after_ms.map_or("—".to_string(), |r| format!("{r:.0} ms"))
            )
        };
        println!(
            "fault           {} at {:.2} s (tick {}, {}){timing}: {}",
            f.process, f.at_s, f.tick, f.cause, f.action
        );
    }
    println!(
        "processes       {} agents + target + fusion (pids {:?})",
        scenario.n_agents(),
        report.child_pids
    );
    if let Some([p50, p99]) = report.tick_us_p50_p99 {
        println!("lockstep tick   median {p50:.1} µs, p99 {p99:.1} µs");
    }
    report_table(&report);
    Ok(())
}
