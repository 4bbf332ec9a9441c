//! `lasso bench ipc`: in one run, the raw iceoryx2 floor on this machine (a two-process
//! round trip of a 32-byte header and of a 2 KiB sample, and a 1 + n lockstep tick with
//! 2 KiB replies, all with the same hybrid wait the swarm uses) and then the real pipeline
//! (the lockstep tick of `lasso run`, the real-time per-agent latency), each with its ratio
//! to the floor.
//!
//! **Across hosts** (`--hosts per-agent`, issue 13 item 5) the same run also measures:
//! - *the raw floor of the path* iceoryx2 → link → zenoh → link → iceoryx2, without lasso:
//!   one iceoryx2 domain per host ([`RunContext::for_host`]) and one `lasso link` process
//!   per host, started with arguments of the form `Placement::link_args` gives a run's
//!   links (host 0 listens on a free loopback port, the others connect; an allow list of
//!   the bench services that cross; local and remote wake-up roles). The coordinator, on
//!   host 0, stands for fusion and the supervisor; the echo is on host 1 (the round trips
//!   cross two links). The 1 + n tick runs twice: over the same two hosts (every worker on
//!   host 1: *the floor of the path*, which the goal is stated against), and with worker i
//!   where the placement puts agent i, so that it crosses as many links as the pipeline's
//!   tick does (per-agent: n + 1 link processes and n workers sharing the cores). A
//!   lockstep tick is at least one such fan-out and fan-in over the links (commands out,
//!   states back);
//! - *the pipeline across hosts*: `lasso run --hosts …` in lockstep (tick median and p99)
//!   and in real time (the agents' median p50 and worst p99);
//! - *the ratios* of issue 13's goals: the lockstep tick across hosts over the raw tick
//!   over two hosts (goal ≤ 2 on the median; the ratio to the placed tick beside it), and the real-time p99 across hosts over the
//!   one-host p99 of the same run (goal ≤ 2). They are benchmarks, not tests: the figures
//!   are noisy on a shared 2-core machine and are reported, never asserted.
//!
//! The first exchange of each kind is retried until it is answered (the peers, the zenoh
//! sessions and the links' discovery come up first) and is not timed; across hosts an
//! exchange with no answer within 1 s counts as lost (the carrier can drop), is reported
//! on stderr and is not timed.

use lasso_core::messages::{BenchReply, Header, LatencyReport, SUPERVISOR_ID, TARGET_ID};
use lasso_core::scenario::Scenario;
use lasso_core::transport::{
    Delivery, RunContext, TransportError, Waiter, Wakers, monotonic_ns, publisher, publisher_with, send,
    subscriber,
};
use lasso_processes::hosts::Placement;
use lasso_processes::launch::{LaunchOptions, Mode, new_run_id, remove_run_files, run_dir, run_swarm};
use serde::Serialize;
use std::path::Path;
use std::process::Child;
use std::time::Duration;

/// A tick value that tells a benchmark peer to exit.
pub const BENCH_STOP: u64 = u64::MAX;

/// Median and 99th percentile, µs.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Percentiles {
    /// Median, µs.
    pub p50_us: f64,
    /// 99th percentile, µs.
    pub p99_us: f64,
    /// Samples.
    pub count: usize,
}

impl Percentiles {
    fn of(mut v: Vec<f64>) -> Percentiles {
        v.sort_by(f64::total_cmp);
        let at = |p: f64| {
            if v.is_empty() {
                f64::NAN
            } else {
                v[((p * (v.len() - 1) as f64).round() as usize).min(v.len() - 1)]
            }
        };
        Percentiles { p50_us: at(0.5), p99_us: at(0.99), count: v.len() }
    }
}

/// The figures for one swarm size.
#[derive(Debug, Clone, Serialize)]
pub struct IpcBench {
    /// n.
    pub n_agents: usize,
    /// Raw two-process round trip of a 32-byte header.
    pub raw_round_trip: Percentiles,
    /// Raw two-process round trip of a 2 KiB sample (the tick-sized one).
    pub raw_round_trip_2k: Percentiles,
    /// Raw 1 + n lockstep tick (the floor of the pipeline's tick).
    pub raw_lockstep_tick: Percentiles,
    /// `lasso run` lockstep tick.
    pub pipeline_lockstep_tick: Percentiles,
    /// Pipeline tick over the raw tick: (median ratio, p99 ratio).
    pub lockstep_ratio: [f64; 2],
    /// Real time: the median of the agents' p50 and the worst agent's p99, µs.
    pub realtime_latency: Percentiles,
    /// Real-time latency over the raw round trip: (median ratio, p99 ratio).
    pub realtime_ratio: [f64; 2],
    /// The same across hosts (`--hosts`), measured in the same run; `None` without.
    pub hosts: Option<HostsBench>,
}

/// The figures across hosts (`lasso bench ipc --hosts …`), beside the one-host ones of the
/// same run.
#[derive(Debug, Clone, Serialize)]
pub struct HostsBench {
    /// The placement as given (`per-agent`).
    pub placement: String,
    /// Hosts, each one iceoryx2 domain and one link process.
    pub hosts: u32,
    /// Raw round trip of a 32-byte header, host 0 → link → zenoh → link → host 1 and back
    /// (two hosts, two links).
    pub raw_round_trip: Percentiles,
    /// The same with a 2 KiB sample.
    pub raw_round_trip_2k: Percentiles,
    /// Raw 1 + n tick, 2 KiB replies, over the same two hosts (every worker on host 1):
    /// the floor of the path, which issue 13's lockstep goal is stated against.
    pub raw_lockstep_tick: Percentiles,
    /// Raw 1 + n tick over the placement's hosts (worker i where agent i runs: as many
    /// links as the pipeline's run); equal to `raw_lockstep_tick` on two hosts.
    pub raw_lockstep_tick_placed: Percentiles,
    /// `lasso run --hosts …` lockstep tick.
    pub pipeline_lockstep_tick: Percentiles,
    /// Pipeline tick across hosts over the raw tick over two hosts: (median, p99).
    pub lockstep_ratio: [f64; 2],
    /// Pipeline tick across hosts over the raw tick over the placement's hosts.
    pub lockstep_ratio_placed: [f64; 2],
    /// Real time across hosts: the agents' median p50 and the worst agent's p99, µs.
    pub realtime_latency: Percentiles,
    /// Real-time latency across hosts over the one-host latency of the same run: (median, p99).
    pub realtime_ratio_to_one_host: [f64; 2],
    /// Issue 13's goal: the median lockstep tick across hosts ≤ 2 × the raw tick over two
    /// hosts (`lockstep_ratio`).
    pub lockstep_goal_met: bool,
    /// Issue 13's goal: the worst agent's real-time p99 across hosts ≤ 2 × the one-host p99.
    pub realtime_goal_met: bool,
    /// Times the lockstep run across hosts asked again for what a link may have lost.
    pub link_resends: u64,
}

/// The raw floor of one layout (the round trips only where asked for).
#[derive(Debug, Clone, Copy)]
struct RawFloor {
    round_trips: Option<[Percentiles; 2]>,
    lockstep_tick: Percentiles,
}

/// The coordinator's wake-up role (it stands for fusion and the supervisor, on host 0).
const COORDINATOR: &str = "bench/coordinator";
/// The echo's wake-up role.
const ECHO: &str = "bench/echo";

fn worker_role(i: usize) -> String {
    format!("bench/worker/{i}")
}

/// How long the first exchange of each kind may take to come back (across hosts: the
/// zenoh sessions connect and the links discover every service first).
const READY_PATIENCE: Duration = Duration::from_secs(20);

/// Exchanges that may be lost (no answer within 1 s) before a measurement fails.
const MAX_LOST: usize = 10;

fn transport_err(what: &str, e: impl std::fmt::Display) -> TransportError {
    TransportError { what: what.into(), detail: e.to_string() }
}

fn spawn_peer(
    exe: &Path,
    ctx: &RunContext,
    spin: Duration,
    role: &str,
    id: usize,
    host: Option<u32>,
) -> Result<Child, TransportError> {
    let mut args = vec![
        "bench-peer".to_string(),
        "--run-dir".into(),
        ctx.run_dir.display().to_string(),
        "--run-id".into(),
        format!("{:016x}", ctx.run_id),
        "--spin-us".into(),
        spin.as_micros().to_string(),
        "--role".into(),
        role.into(),
        "--id".into(),
        id.to_string(),
    ];
    if let Some(h) = host {
        args.extend(["--host".into(), h.to_string()]);
    }
    lasso_processes::children::spawn(exe, &args).map_err(|e| transport_err("spawning a bench peer", e))
}

/// The arguments of host `h`'s `lasso link` in the raw bench across hosts, in the form
/// `Placement::link_args` gives a run's links: host 0 listens on `port`, the others connect;
/// the allow list is every bench service with a participant on `h` and one on another
/// host; the roles on `h` are local (woken when frames arrive), the others remote (the link
/// listens to their wake-ups). The coordinator is on host 0, the echo on `echo_host`,
/// worker i on `workers[i − 1]`.
fn bench_link_args(ctx: &RunContext, h: u32, echo_host: u32, workers: &[u32], port: u16) -> Vec<String> {
    let mut uses: Vec<(String, Vec<u32>)> = ["bench/ping", "bench/pong", "bench/ping2k", "bench/pong2k"]
        .iter()
        .map(|p| (p.to_string(), vec![0, echo_host]))
        .collect();
    uses.push(("bench/tick".into(), std::iter::once(0).chain(workers.iter().copied()).collect()));
    for (i, &w) in workers.iter().enumerate() {
        uses.push((format!("bench/reply/{}", i + 1), vec![0, w]));
    }
    let mut roles = vec![(COORDINATOR.to_string(), 0), (ECHO.to_string(), echo_host)];
    roles.extend(workers.iter().enumerate().map(|(i, &w)| (worker_role(i + 1), w)));
    let mut args = vec![
        "link".to_string(),
        "--run-dir".into(),
        ctx.run_dir.display().to_string(),
        "--run-id".into(),
        format!("{:016x}", ctx.run_id),
        "--host".into(),
        h.to_string(),
        if h == 0 { "--listen" } else { "--connect" }.into(),
        format!("tcp/127.0.0.1:{port}"),
    ];
    for (path, hosts) in uses {
        if hosts.contains(&h) && hosts.iter().any(|&o| o != h) {
            args.extend(["--service".into(), path]);
        }
    }
    for (role, on) in roles {
        args.extend([if on == h { "--local-role" } else { "--remote-role" }.into(), role]);
    }
    args
}

/// A benchmark peer: `echo` answers every ping on `bench/ping` with the same header on
/// `bench/pong`, and every 2 KiB ping on `bench/ping2k` with the same sample on
/// `bench/pong2k`; `worker` answers every tick on `bench/tick` with a 2 KiB reply.
pub fn run_peer(ctx: &RunContext, role: &str, id: usize, spin: Duration) -> Result<(), TransportError> {
    let node = ctx.node(&format!("bench-{role}-{id}"))?;
    let me = if role == "echo" { ECHO.to_string() } else { worker_role(id) };
    let waiter = Waiter::new(&node, ctx, &me, spin)?;
    let wakers = Wakers::new(&node, ctx, &[COORDINATOR.to_string()])?;
    if role == "echo" {
        let ping = subscriber::<Header>(&node, ctx, "bench/ping")?;
        let ping2k = subscriber::<BenchReply>(&node, ctx, "bench/ping2k")?;
        let pong = publisher::<Header>(&node, ctx, "bench/pong")?;
        let pong2k = publisher::<BenchReply>(&node, ctx, "bench/pong2k")?;
        loop {
            let got = waiter
                .wait(Duration::from_secs(30), || {
                    if let Ok(Some(s)) = ping.receive() {
                        return Some(Err(*s));
                    }
                    ping2k.receive().ok().flatten().map(|s| Ok(*s))
                })
                .ok_or_else(|| TransportError::timed_out("peer"))?;
            match got {
                Err(h) if h.tick == BENCH_STOP => return Ok(()),
                Err(h) => send(&pong, h)?,
                Ok(big) => send(&pong2k, big)?,
            }
            wakers.wake();
        }
    }
    let sub = subscriber::<Header>(&node, ctx, "bench/tick")?;
    let reply = publisher::<BenchReply>(&node, ctx, &format!("bench/reply/{id}"))?;
    loop {
        let h = waiter
            .wait(Duration::from_secs(30), || sub.receive().ok().flatten().map(|s| *s))
            .ok_or_else(|| TransportError::timed_out("peer"))?;
        if h.tick == BENCH_STOP {
            return Ok(());
        }
        send(
            &reply,
            BenchReply {
                header: Header::new(id as u32, ctx.run_id, h.tick, monotonic_ns()),
                data: [h.tick; 250],
            },
        )?;
        wakers.wake();
    }
}

/// `samples` exchanges by `once(seq, timeout)` (send with sequence `seq`, wait up to
/// `timeout` for its answer: whether it came), each timed. Exchanges are retried until the
/// first answer comes (the peers and, across hosts, the links and their discovery are not
/// ready before; nothing before it is timed). An exchange with no answer within 1 s is lost
/// (across hosts the carrier can drop), not timed; more than [`MAX_LOST`] fail.
fn measure(
    seq: &mut u64,
    samples: usize,
    what: &str,
    mut once: impl FnMut(u64, Duration) -> Result<bool, TransportError>,
) -> Result<Percentiles, TransportError> {
    let start = std::time::Instant::now();
    loop {
        *seq += 1;
        if once(*seq, Duration::from_millis(20))? {
            break;
        }
        if start.elapsed() > READY_PATIENCE {
            return Err(TransportError::timed_out(format!("{what}: no answer within {READY_PATIENCE:?}")));
        }
    }
    let mut v = Vec::with_capacity(samples);
    let mut lost = 0;
    while v.len() < samples {
        *seq += 1;
        let t0 = monotonic_ns();
        if once(*seq, Duration::from_secs(1))? {
            v.push((monotonic_ns() - t0) as f64 / 1e3);
        } else {
            lost += 1;
            if lost > MAX_LOST {
                return Err(TransportError::timed_out(format!("{what}: {lost} exchanges without an answer")));
            }
        }
    }
    if lost > 0 {
        eprintln!("warning: {what}: {lost} exchanges had no answer within 1 s (not timed)");
    }
    Ok(Percentiles::of(v))
}

/// The raw floor: one host (`place` `None`: every process in one iceoryx2 domain) or across
/// the hosts of `place` (each its own domain and link process, as `lasso run --hosts`
/// makes them): the coordinator on host 0, the echo on host 1, worker i on agent i's host.
fn raw(
    exe: &Path,
    n: usize,
    samples: usize,
    spin: Duration,
    place: Option<&Placement>,
    round_trips: bool,
) -> Result<RawFloor, TransportError> {
    let run_id = new_run_id();
    let dir = run_dir(run_id);
    let ctxs: Vec<RunContext> = match place {
        None => vec![RunContext::new(run_id, &dir)?],
        Some(p) => {
            (0..p.hosts).map(|h| RunContext::for_host(run_id, &dir, Some(h))).collect::<Result<_, _>>()?
        }
    };
    let echo_host = u32::from(place.is_some());
    let workers: Vec<u32> = (1..=n).map(|i| place.map_or(0, |p| p.agents[i - 1])).collect();
    let host_arg = |h: u32| place.map(|_| h);
    let mut children = Vec::new();
    let mut links = Vec::new();
    let result = (|| {
        if place.is_some() {
            let port =
                lasso_processes::hosts::free_port().map_err(|e| transport_err("a loopback port", e))?;
            for h in 0..ctxs.len() as u32 {
                let args = bench_link_args(&ctxs[0], h, echo_host, &workers, port);
                links.push(
                    lasso_processes::children::spawn(exe, &args)
                        .map_err(|e| transport_err("spawning a bench link", e))?,
                );
            }
        }
        children.push(spawn_peer(exe, &ctxs[echo_host as usize], spin, "echo", 0, host_arg(echo_host))?);
        for (i, &w) in workers.iter().enumerate() {
            children.push(spawn_peer(exe, &ctxs[w as usize], spin, "worker", i + 1, host_arg(w))?);
        }
        let ctx = &ctxs[0];
        let node = ctx.node("bench-coordinator")?;
        // Across hosts a link that died must not stall the coordinator (a lossless publisher
        // would wait on its reader); on one host the raw path is the pipeline's, lossless.
        let delivery = if place.is_some() { Delivery::NeverBlock } else { Delivery::Lossless };
        let ping = publisher_with::<Header>(&node, ctx, "bench/ping", delivery)?;
        let pong = subscriber::<Header>(&node, ctx, "bench/pong")?;
        let ping2k = publisher_with::<BenchReply>(&node, ctx, "bench/ping2k", delivery)?;
        let pong2k = subscriber::<BenchReply>(&node, ctx, "bench/pong2k")?;
        let tick = publisher_with::<Header>(&node, ctx, "bench/tick", delivery)?;
        let replies = (1..=n)
            .map(|i| subscriber::<BenchReply>(&node, ctx, &format!("bench/reply/{i}")))
            .collect::<Result<Vec<_>, _>>()?;
        let waiter = Waiter::new(&node, ctx, COORDINATOR, spin)?;
        let echo_wake = Wakers::new(&node, ctx, &[ECHO.to_string()])?;
        let worker_wake = Wakers::new(&node, ctx, &(1..=n).map(worker_role).collect::<Vec<_>>())?;
        let mut seq = 0u64;
        let mut round_trip = || {
            measure(&mut seq, samples, "round trip", |k, timeout| {
                send(&ping, Header::new(SUPERVISOR_ID, run_id, k, monotonic_ns()))?;
                echo_wake.wake();
                Ok(waiter
                    .wait(timeout, || pong.receive().ok().flatten().filter(|h| h.tick == k).map(|_| ()))
                    .is_some())
            })
        };
        let small = if round_trips { Some(round_trip()?) } else { None };
        let mut round_trip_2k = || {
            measure(&mut seq, samples, "2 KiB round trip", |k, timeout| {
                let header = Header::new(SUPERVISOR_ID, run_id, k, monotonic_ns());
                send(&ping2k, BenchReply { header, data: [k; 250] })?;
                echo_wake.wake();
                Ok(waiter
                    .wait(timeout, || {
                        pong2k.receive().ok().flatten().filter(|s| s.header.tick == k).map(|_| ())
                    })
                    .is_some())
            })
        };
        let big = if round_trips { Some(round_trip_2k()?) } else { None };
        let mut got = vec![false; n];
        let lockstep_tick = measure(&mut seq, samples, "1 + n tick", |k, timeout| {
            send(&tick, Header::new(SUPERVISOR_ID, run_id, k, monotonic_ns()))?;
            worker_wake.wake();
            got.iter_mut().for_each(|g| *g = false);
            Ok(waiter
                .wait(timeout, || {
                    for (i, r) in replies.iter().enumerate() {
                        while let Ok(Some(s)) = r.receive() {
                            if s.header.tick == k {
                                got[i] = true;
                            }
                        }
                    }
                    got.iter().all(|g| *g).then_some(())
                })
                .is_some())
        })?;
        let stop = Header::new(SUPERVISOR_ID, run_id, BENCH_STOP, 0);
        send(&ping, stop)?;
        send(&tick, stop)?;
        echo_wake.wake();
        worker_wake.wake();
        Ok(RawFloor { round_trips: small.zip(big).map(|(a, b)| [a, b]), lockstep_tick })
    })();
    // The peers first (their Stop crosses the links), then the links.
    for c in &mut children {
        let deadline = std::time::Instant::now() + Duration::from_secs(3);
        while c.try_wait().ok().flatten().is_none() && std::time::Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(2));
        }
        let _ = c.kill();
        let _ = c.wait();
    }
    for l in &links {
        let _ = nix::sys::signal::kill(
            nix::unistd::Pid::from_raw(l.id() as i32),
            nix::sys::signal::Signal::SIGTERM,
        );
    }
    for l in &mut links {
        let deadline = std::time::Instant::now() + Duration::from_secs(5);
        while l.try_wait().ok().flatten().is_none() && std::time::Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(2));
        }
        let _ = l.kill();
        let _ = l.wait();
    }
    for ctx in &ctxs {
        lasso_core::transport::clean_dead_nodes(ctx);
    }
    drop(ctxs);
    remove_run_files(run_id, &dir);
    result
}

/// The agents' latency of a real-time run: the median of their p50s, the worst p99.
fn agents_latency(rt: &lasso_processes::launch::SwarmReport) -> Percentiles {
    let agents: Vec<&LatencyReport> = rt.latency.iter().filter(|r| r.header.sender_id < TARGET_ID).collect();
    let mut p50s: Vec<f64> = agents.iter().map(|r| r.p50_us).collect();
    p50s.sort_by(f64::total_cmp);
    Percentiles {
        p50_us: p50s.get(p50s.len() / 2).copied().unwrap_or(f64::NAN),
        p99_us: agents.iter().map(|r| r.p99_us).fold(f64::NAN, f64::max),
        count: agents.iter().map(|r| r.count as usize).sum(),
    }
}

/// The pipeline on `place` (`None`: one host): a whole lockstep run's tick, and the agents'
/// latency over the first `rt_seconds` s of the engagement in real time; and the lockstep
/// run's resends.
fn pipeline(
    exe: &Path,
    scenario: &Scenario,
    spin: Duration,
    rt_spin_us: u64,
    rt_seconds: f64,
    place: Option<&Placement>,
) -> Result<(Percentiles, Percentiles, u64), String> {
    let opts = |mode| LaunchOptions {
        mode,
        spin,
        exe: exe.to_path_buf(),
        patience: Duration::from_secs(30),
        rogue: false,
        faults: Default::default(),
        sched: Default::default(),
        hosts: place.cloned(),
    };
    let lock = run_swarm(scenario, &opts(Mode::Lockstep), &mut |_| {}).map_err(|e| e.to_string())?;
    let [p50, p99] = lock.tick_us_p50_p99.unwrap_or([f64::NAN; 2]);
    let ticks = Percentiles { p50_us: p50, p99_us: p99, count: lock.summary.steps as usize };
    let mut short = scenario.clone();
    short.scenario.t_max_s = short.scenario.t_max_s.min(rt_seconds);
    let rt = run_swarm(&short, &opts(Mode::RealTime { hold_ms: 500, spin_us: rt_spin_us }), &mut |_| {})
        .map_err(|e| e.to_string())?;
    Ok((ticks, agents_latency(&rt), lock.resends))
}

/// Runs every measurement for a swarm of `n` agents: on one host, and (`hosts`, a
/// `--hosts` placement other than `one`) across hosts, in the same run. The real-time runs
/// last `rt_seconds` s of the engagement (at most the scenario's).
pub fn bench(
    exe: &Path,
    n: usize,
    samples: usize,
    spin: Duration,
    rt_spin_us: u64,
    rt_seconds: f64,
    hosts: Option<&str>,
) -> Result<IpcBench, String> {
    let place =
        hosts.map(|h| Placement::parse(h, n)).transpose().map_err(|e| e.to_string())?.filter(|p| p.hosts > 1);
    let one = raw(exe, n, samples, spin, None, true).map_err(|e| e.to_string())?;
    // Across hosts: the path's floor over two hosts (fusion and the target's host 0, every
    // agent's host 1), and the tick over the placement's own hosts.
    let two = Placement::parse(
        &format!("fusion,target | {}", (1..=n).map(|i| format!("agent:{i}")).collect::<Vec<_>>().join(",")),
        n,
    )
    .map_err(|e| e.to_string())?;
    let across = match &place {
        None => None,
        Some(p) => {
            let floor = raw(exe, n, samples, spin, Some(&two), true).map_err(|e| e.to_string())?;
            let placed = if p.hosts == 2 && p.agents == two.agents {
                floor.lockstep_tick
            } else {
                raw(exe, n, samples, spin, Some(p), false).map_err(|e| e.to_string())?.lockstep_tick
            };
            Some((floor, placed))
        }
    };
    let scenario = if n == 4 { Scenario::default() } else { Scenario::arc(n) };
    let (pipeline_tick, realtime, _) = pipeline(exe, &scenario, spin, rt_spin_us, rt_seconds, None)?;
    let hosts = match (place, across) {
        (Some(p), Some((floor, placed))) => {
            let (tick, rt, resends) = pipeline(exe, &scenario, spin, rt_spin_us, rt_seconds, Some(&p))?;
            let ratio = |f: &Percentiles| [tick.p50_us / f.p50_us, tick.p99_us / f.p99_us];
            let lockstep_ratio = ratio(&floor.lockstep_tick);
            let realtime_ratio_to_one_host = [rt.p50_us / realtime.p50_us, rt.p99_us / realtime.p99_us];
            let [rtt, rtt_2k] = floor.round_trips.ok_or("the round trips across hosts were not measured")?;
            Some(HostsBench {
                placement: hosts.unwrap_or_default().to_string(),
                hosts: p.hosts,
                raw_round_trip: rtt,
                raw_round_trip_2k: rtt_2k,
                raw_lockstep_tick: floor.lockstep_tick,
                raw_lockstep_tick_placed: placed,
                pipeline_lockstep_tick: tick,
                lockstep_ratio,
                lockstep_ratio_placed: ratio(&placed),
                realtime_latency: rt,
                realtime_ratio_to_one_host,
                lockstep_goal_met: lockstep_ratio[0] <= 2.0,
                realtime_goal_met: realtime_ratio_to_one_host[1] <= 2.0,
                link_resends: resends,
            })
        }
        _ => None,
    };
    let [rtt, rtt_2k] = one.round_trips.ok_or("the round trips were not measured")?;
    Ok(IpcBench {
        n_agents: n,
        lockstep_ratio: [
            pipeline_tick.p50_us / one.lockstep_tick.p50_us,
            pipeline_tick.p99_us / one.lockstep_tick.p99_us,
        ],
        realtime_ratio: [realtime.p50_us / rtt.p50_us, realtime.p99_us / rtt.p99_us],
        raw_round_trip: rtt,
        raw_round_trip_2k: rtt_2k,
        raw_lockstep_tick: one.lockstep_tick,
        pipeline_lockstep_tick: pipeline_tick,
        realtime_latency: realtime,
        hosts,
    })
}

/// One row of the real-time options table: the options, and what a short real-time run of
/// the thesis measured with them, idle or under a CPU load.
#[derive(Debug, Clone, Serialize)]
pub struct RtOptionRow {
    /// The options as on the command line (`default`, `--rt-priority 10`, …).
    pub options: String,
    /// CPU-bound load threads running beside the swarm.
    pub load_jobs: usize,
    /// The agents' median p50 latency, µs.
    pub p50_us: f64,
    /// The worst agent's p99, µs.
    pub p99_us: f64,
    /// The worst agent's maximum, µs.
    pub max_us: f64,
    /// Deadline misses of every agent, fusion and the target.
    pub misses: u64,
    /// The worst lateness of any process's period, µs.
    pub worst_late_us: f64,
}

/// The variants of the options table.
pub fn rt_variants() -> Vec<(String, lasso_core::rt::RtOptions)> {
    use lasso_core::rt::RtOptions;
    vec![
        ("default".into(), RtOptions::default()),
        ("--rt-priority 10".into(), RtOptions { priority: Some(10), ..RtOptions::default() }),
        ("--cpu-affinity 1".into(), RtOptions { cpus: vec![1], ..RtOptions::default() }),
        ("--mlock".into(), RtOptions { lock_memory: true, ..RtOptions::default() }),
        (
            "--rt-priority 10 --mlock".into(),
            RtOptions { priority: Some(10), lock_memory: true, ..RtOptions::default() },
        ),
    ]
}

/// Busy threads at the normal policy until `stop` is set: the "two-job CPU load".
fn cpu_load(
    jobs: usize,
    stop: &std::sync::Arc<std::sync::atomic::AtomicBool>,
) -> Vec<std::thread::JoinHandle<()>> {
    (0..jobs)
        .map(|_| {
            let stop = stop.clone();
            std::thread::spawn(move || {
                let mut x = 1u64;
                while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                    for _ in 0..10_000 {
                        x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
                    }
                }
            })
        })
        .collect()
}

/// Runs the thesis in real time for `seconds` with each of [`rt_variants`], idle and with
/// each of `loads` load threads, and reports p50, p99, max and misses per row.
pub fn bench_rt_options(
    exe: &Path,
    spin: Duration,
    rt_spin_us: u64,
    seconds: f64,
    loads: &[usize],
) -> Result<Vec<RtOptionRow>, String> {
    let mut scenario = Scenario::default();
    scenario.scenario.t_max_s = scenario.scenario.t_max_s.min(seconds);
    let mut rows = Vec::new();
    for &jobs in loads {
        for (name, sched) in rt_variants() {
            let opts = LaunchOptions {
                mode: Mode::RealTime { hold_ms: 500, spin_us: rt_spin_us },
                spin,
                exe: exe.to_path_buf(),
                patience: Duration::from_secs(30),
                rogue: false,
                faults: Default::default(),
                sched,
                hosts: None,
            };
            let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
            let load = cpu_load(jobs, &stop);
            let rt = run_swarm(&scenario, &opts, &mut |_| {});
            stop.store(true, std::sync::atomic::Ordering::Relaxed);
            load.into_iter().for_each(|h| drop(h.join()));
            let rt = rt.map_err(|e| e.to_string())?;
            let agents: Vec<&lasso_core::messages::LatencyReport> =
                rt.latency.iter().filter(|r| r.header.sender_id < lasso_core::messages::TARGET_ID).collect();
            let mut p50s: Vec<f64> = agents.iter().map(|r| r.p50_us).collect();
            p50s.sort_by(f64::total_cmp);
            rows.push(RtOptionRow {
                options: name,
                load_jobs: jobs,
                p50_us: p50s.get(p50s.len() / 2).copied().unwrap_or(f64::NAN),
                p99_us: agents.iter().map(|r| r.p99_us).fold(f64::NAN, f64::max),
                max_us: agents.iter().map(|r| r.max_us).fold(f64::NAN, f64::max),
                misses: rt.latency.iter().map(|r| r.deadline_misses).sum(),
                worst_late_us: rt.latency.iter().map(|r| r.worst_late_us).fold(0.0, f64::max),
            });
        }
    }
    Ok(rows)
}
