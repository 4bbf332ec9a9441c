//! `lasso run`: the swarm as processes, its summary, and what each process measured of its
//! own timing (per-agent latency in both modes; in real time the deadline misses of every
//! agent, of fusion's cycles and of the target's periods, with the worst lateness).

use super::common::{OnDeathArg, ScenarioArgs, launch_options, load, print_human};
use lasso_core::messages::{FUSION_ID, LatencyReport, TARGET_ID};
use lasso_core::scenario::Scenario;
use lasso_processes::launch::SwarmReport;
use serde_json::{Value, json};
use std::path::PathBuf;

// The flags of `lasso run` (no doc comment: the subcommand's help is its variant's in main.rs).
#[derive(clap::Args, Debug)]
pub(crate) struct RunArgs {
    #[command(flatten)]
    pub(crate) scenario: ScenarioArgs,
    /// How the processes keep time.
    #[arg(long, value_enum, default_value_t = RunMode::Lockstep)]
    pub(crate) mode: RunMode,
    /// Print exactly one JSON object on stdout.
    #[arg(long)]
    pub(crate) json: bool,
    /// Spin budget of the hybrid wait before blocking on an event, µs (0: block at once).
    #[arg(long, default_value_t = 50)]
    pub(crate) spin_us: u64,
    /// Real time: an agent whose commands stop holds the last one this long, then flies
    /// straight, ms.
    #[arg(long, default_value_t = 500)]
    pub(crate) hold_ms: u64,
    /// Real time: spin window around an expected message, µs (agents after sending their
    /// state, fusion around each period boundary). 0 blocks at once.
    #[arg(long, default_value_t = 1000)]
    pub(crate) rt_spin_us: u64,
    #[command(flatten)]
    pub(crate) faults: FaultArgs,
    #[command(flatten)]
    pub(crate) record: RunRecordArgs,
    #[command(flatten)]
    pub(crate) sched: super::roles::SchedArgs,
    /// Spread the processes over hosts, each an iceoryx2 domain of its own joined by one
    /// link process (zenoh on loopback): `per-agent` (fusion, target, supervisor on host 0,
    /// agent i on host i) or groups `"fusion,target | agent:1,agent:2 | agent:3,agent:4"`
    /// (host 0 first; the supervisor is always on host 0). Default: one host, no link.
    /// Lockstep or real time; `--kill link:H@T` kills host H's link, `--partition` cuts it.
    #[arg(long, value_name = "SPEC")]
    pub(crate) hosts: Option<String>,
    /// Two computers: host 0's link listens on this zenoh endpoint (`tcp/0.0.0.0:7447`) for
    /// a `lasso host --connect tcp/ADDR:7447 --agent-ids …` on the other computer, which runs
    /// the agents of --remote-agent-ids as host 1; the run starts once it has shaken hands.
    #[arg(long, value_name = "ENDPOINT", requires = "remote_agent_ids")]
    pub(crate) listen: Option<String>,
    /// Two computers: the agents the other computer runs (`3,4`); needs --listen.
    #[arg(long, value_name = "IDS", value_delimiter = ',', requires = "listen")]
    pub(crate) remote_agent_ids: Vec<u32>,
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub(crate) enum RunMode {
    /// Deterministic tick protocol; bit-identical to `lasso sim`.
    Lockstep,
    /// Each process on its own period of the monotonic clock (physics at dt, lidar at its
    /// rate, fusion on arrival); reports per-agent latency.
    Realtime,
}

/// Fault injection of `lasso run` (issue 5).
#[derive(clap::Args, Debug, Clone)]
pub(crate) struct FaultArgs {
    /// Kill a process with SIGKILL at simulated time T: `agent:3@5.2`, `fusion@8`,
    /// `target@8`. Repeatable. Lockstep: in the tick T falls in (see --kill-phase).
    #[arg(long = "kill", value_name = "PROC@T")]
    pub(crate) kill: Vec<String>,
    /// Also kill N processes drawn at random (agents, target, fusion) at random times
    /// before t_grip.
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub(crate) kill_random: usize,
    /// Seed of --kill-random.
    #[arg(long, default_value_t = 1)]
    pub(crate) kill_seed: u64,
    /// Lockstep: `boundary` kills once the tick's world is complete (the victim waits for
    /// input); `mid` as soon as the tick's first message arrives (it may be computing or
    /// half-way through publishing).
    #[arg(long, value_enum, default_value_t = KillPhaseArg::Boundary)]
    pub(crate) kill_phase: KillPhaseArg,
    /// When a process dies: `restart` it from its last published state (lockstep:
    /// bit-identical trajectory), `degrade` (agents leave the formation; fusion and target
    /// are restarted), or `abort` the run (outcome `aborted`, still fully reported).
    #[arg(long, value_enum, default_value_t = OnDeathArg::Restart)]
    pub(crate) on_death: OnDeathArg,
    /// Restarts allowed per process before the run is aborted.
    #[arg(long, default_value_t = 3)]
    pub(crate) max_restarts: u32,
    /// Wait before the first restart of a process, ms; doubled for each further one.
    #[arg(long, default_value_t = 10)]
    pub(crate) backoff_ms: u64,
    /// Real time over hosts: host H's link closes its zenoh session from T1 to T2
    /// (simulated s on the run's clock) and opens a new one after: `2@3-5`. Repeatable.
    #[arg(long = "partition", value_name = "H@T1-T2")]
    pub(crate) partition: Vec<String>,
    /// Tests over hosts: every link drops every K-th frame it sends on each tick-data
    /// channel (lockstep recovers them).
    #[arg(long, value_name = "K", hide = true)]
    pub(crate) link_drop_every: Option<u64>,
    /// Real time over hosts, a radio: every link holds each frame of the tick data (states,
    /// scans, commands, truth) it sends for D ms, one way. Never control or reports.
    #[arg(long, value_name = "D", default_value_t = 0.0)]
    pub(crate) link_delay_ms: f64,
    /// Real time over hosts, a radio: every link drops each tick-data frame it sends with
    /// probability P in [0, 1), drawn from the scenario's seed (reproducible).
    #[arg(long, value_name = "P", default_value_t = 0.0)]
    pub(crate) link_loss: f64,
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub(crate) enum KillPhaseArg {
    /// When the tick's world is complete.
    Boundary,
    /// At the tick's first message.
    Mid,
}

impl FaultArgs {
    /// The fault plan for `scenario`; a malformed or impossible kill is an error naming it.
    pub(crate) fn plan(
        &self,
        scenario: &Scenario,
    ) -> Result<lasso_processes::faults::FaultPlan, lasso_processes::faults::KillSpecError> {
        use lasso_processes::faults::{
            FaultPlan, KillPhase, check_kills, parse_kill, parse_partition, random_kills,
        };
        let mut kills = self.kill.iter().map(|k| parse_kill(k)).collect::<Result<Vec<_>, _>>()?;
        let dt = scenario.scenario.dt_s;
        kills.extend(random_kills(
            self.kill_random,
            self.kill_seed,
            scenario.n_agents(),
            false,
            dt,
            scenario.guidance.t_grip_s.max(2.0 * dt),
        ));
        check_kills(&kills, scenario)?;
        Ok(FaultPlan {
            kills,
            phase: match self.kill_phase {
                KillPhaseArg::Boundary => KillPhase::Boundary,
                KillPhaseArg::Mid => KillPhase::Mid,
            },
            on_death: self.on_death.into(),
            max_restarts: self.max_restarts,
            backoff: std::time::Duration::from_millis(self.backoff_ms),
            partitions: self.partition.iter().map(|p| parse_partition(p)).collect::<Result<_, _>>()?,
            link_drop_every: self.link_drop_every,
            link_delay_ms: self.link_delay_ms,
            link_loss: self.link_loss,
        })
    }
}

/// The flight recorder of `lasso run`.
#[derive(clap::Args, Debug, Clone)]
pub(crate) struct RunRecordArgs {
    /// Do not record the run (by default it is recorded to DIR/<run id>/recording.lasso).
    #[arg(long)]
    pub(crate) no_record: bool,
    /// Where recordings go.
    #[arg(long, value_name = "DIR", default_value = "runs")]
    pub(crate) record_dir: PathBuf,
}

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
fn report_json(v: &mut Value, report: &SwarmReport, period_us: f64) {
    let mut lat = serde_json::Map::new();
    let mut deadlines = serde_json::Map::new();
    let mut allocs = serde_json::Map::new();
    let stalls = lasso_core::latency::machine_stalls(&report.latency, period_us);
    for (k, r) in report.latency.iter().enumerate() {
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
            deadlines.insert(
                process(r),
                json!({"misses": r.deadline_misses, "misses_in_machine_stalls": stalls.misses_in_stalls[k],
                       "worst_late_us": r.worst_late_us}),
            );
            allocs.insert(process(r), allocations(r));
        }
    }
    v["latency_us"] = lat.into();
    if !deadlines.is_empty() {
        v["deadline_misses"] = report.latency.iter().map(|r| r.deadline_misses).sum::<u64>().into();
        v["deadlines"] = deadlines.into();
        v["machine_stalls"] = json!({
            "windows": stalls.windows, "window_ticks": stalls.window_ticks,
            "misses_in_stalls": stalls.misses_in_stalls.iter().sum::<u64>(),
        });
        v["hot_path_allocations"] = allocs.into();
    }
}

/// The human table of the reports.
fn report_table(report: &SwarmReport, period_us: f64) {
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
        let stalls = lasso_core::latency::machine_stalls(&report.latency, period_us);
        let total: u64 = report.latency.iter().map(|r| r.deadline_misses).sum();
        if stalls.windows > 0 {
            println!(
                "machine stalls  {} of the {total} misses fell in {} windows of {} ticks where every agent and the target \
                 were late together: the machine, not lasso, stopped (see `machine`, hypervisor steal)",
                stalls.misses_in_stalls.iter().sum::<u64>(),
                stalls.windows,
                stalls.window_ticks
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
    hosts: Option<&str>,
    remote: Option<(&str, &[u32])>,
) -> anyhow::Result<()> {
    use lasso_processes::launch::{Mode, install_interrupt_handler, run_swarm};
    let scenario = load(args)?;
    scenario.check_process_limit()?;
    let plan = faults.plan(&scenario)?;
    let placement = match (hosts, remote) {
        (Some(_), Some(_)) => {
            return Err(lasso_processes::hosts::HostsError::Options(
                "--hosts and --listen/--remote-agent-ids do not go together (two computers are two hosts)"
                    .into(),
            )
            .into());
        }
        (_, Some((listen, ids))) => {
            Some(lasso_processes::hosts::Placement::remote(scenario.n_agents(), ids, listen)?)
        }
        (h, None) => h
            .map(|h| lasso_processes::hosts::Placement::parse(h, scenario.n_agents()))
            .transpose()?
            .filter(|p| p.hosts > 1),
    };
    if let Some(p) = placement.as_ref().filter(|p| p.remote.is_some()) {
        lasso_processes::remote::check_faults(&plan, p)?;
    }
    lasso_processes::faults::check_hosts(
        &plan,
        placement.as_ref(),
        !matches!(mode, RunMode::Lockstep),
        &scenario,
    )?;
    install_interrupt_handler();
    let mode_opt = match mode {
        RunMode::Lockstep => Mode::Lockstep,
        RunMode::Realtime => Mode::RealTime { hold_ms, spin_us: rt_spin_us },
    };
    let mut opts = launch_options(mode_opt, spin_us, plan)?;
    opts.sched = sched.options()?;
    opts.hosts = placement.clone();
    let source = if matches!(mode, RunMode::Lockstep) { "run lockstep" } else { "run realtime" };
    let mut recorder = (!record.no_record)
        .then(|| lasso_lab::record::RunRecorder::new(&record.record_dir, &scenario, source));
    let before = lasso_core::machine::cpu_times();
    let report = run_swarm(&scenario, &opts, &mut |r| recorder.iter_mut().for_each(|rec| rec.tick(r)))?;
    let machine = Machine::since(before);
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
        report_json(&mut v, &report, scenario.scenario.dt_s * 1e6);
        v["run_id"] = format!("{:016x}", report.run_id).into();
        v["child_pids"] = report.child_pids.clone().into();
        if let Some([p50, p99]) = report.tick_us_p50_p99 {
            v["tick_us"] = json!({"p50": p50, "p99": p99});
        }
        v["hosts"] = placement.as_ref().map_or(1, |p| p.hosts).into();
        if let Some(c) = report.clock {
            v["hosts_clock_offset_us"] = c.offset_us.into();
            v["hosts_clock_rtt_us"] = c.rtt_us.into();
        }
        if placement.is_some() {
            v["link_resends"] = report.resends.into();
            v["link"] = json!({"delay_ms": faults.link_delay_ms, "loss": faults.link_loss});
        }
        v["machine"] = machine.json();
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
    if let Some(p) = &placement {
        println!(
            "hosts           {} (one iceoryx2 domain and one zenoh link each; supervisor on host 0); {} resends",
            p.hosts, report.resends
        );
    }
    if let Some(c) = report.clock {
        println!(
            "remote clock    offset {:+.1} µs (host 1 − host 0, NTP-style; its round trip {:.1} µs)",
            c.offset_us, c.rtt_us
        );
    }
    if let Some([p50, p99]) = report.tick_us_p50_p99 {
        println!("lockstep tick   median {p50:.1} µs, p99 {p99:.1} µs");
    }
    report_table(&report, scenario.scenario.dt_s * 1e6);
    println!("{}", machine.line());
    Ok(())
}

/// What the machine did during the run (`lasso_core::machine`): the hypervisor's steal time
/// over the run, summed over the CPUs, and the load average at its end. A deadline miss in
/// every process at once, during which steal grew, is the machine's.
struct Machine {
    steal_ms: Option<f64>,
    load_1m: Option<f64>,
}

impl Machine {
    fn since(before: Option<lasso_core::machine::CpuTimes>) -> Machine {
        let after = lasso_core::machine::cpu_times();
        let steal_ms = before.zip(after).map(|(b, a)| a.steal_ns.saturating_sub(b.steal_ns) as f64 / 1e6);
        Machine { steal_ms, load_1m: lasso_core::machine::load_average_1m() }
    }

    fn json(&self) -> Value {
        json!({"steal_ms": self.steal_ms, "load_average_1m": self.load_1m})
    }

    fn line(&self) -> String {
        let f = |v: Option<f64>, d: usize| v.map_or("—".to_string(), |v| format!("{v:.d$}"));
        format!(
            "machine         steal {} ms during the run (time the hypervisor ran other guests), load average {}",
            f(self.steal_ms, 0),
            f(self.load_1m, 2)
        )
    }
}
