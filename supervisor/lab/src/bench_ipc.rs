//! `lasso bench ipc`: in one run, the raw iceoryx2 floor on this machine (a two-process
//! round trip, and a 1 + n lockstep tick with 2 KiB replies, both with the same hybrid
//! wait the swarm uses) and then the real pipeline (the lockstep tick of `lasso run`, the
//! real-time per-agent latency), each with its ratio to the floor.

use lasso_core::messages::{BenchReply, Header, SUPERVISOR_ID};
use lasso_core::scenario::Scenario;
use lasso_core::transport::{
    RunContext, TransportError, Waiter, Wakers, connections, event_listeners, monotonic_ns, publisher, send,
    subscriber,
};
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
    /// Raw two-process round trip.
    pub raw_round_trip: Percentiles,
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
}

fn spawn_peer(
    exe: &Path,
    ctx: &RunContext,
    spin: Duration,
    role: &str,
    id: usize,
) -> Result<Child, TransportError> {
    let args = [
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
    lasso_processes::children::spawn(exe, &args)
        .map_err(|e| TransportError { what: "spawning a bench peer".into(), detail: e.to_string() })
}

/// A benchmark peer: `echo` answers every ping on `bench/ping` with the same header on
/// `bench/pong`; `worker` answers every tick on `bench/tick` with a 2 KiB reply.
pub fn run_peer(ctx: &RunContext, role: &str, id: usize, spin: Duration) -> Result<(), TransportError> {
    let node = ctx.node(&format!("bench-{role}-{id}"))?;
    let (sub_path, pub_path, me) = match role {
        "echo" => ("bench/ping".to_string(), "bench/pong".to_string(), "bench/echo".to_string()),
        _ => ("bench/tick".to_string(), format!("bench/reply/{id}"), format!("bench/worker/{id}")),
    };
    let sub = subscriber::<Header>(&node, ctx, &sub_path)?;
    let waiter = Waiter::new(&node, ctx, &me, spin)?;
    let wakers = Wakers::new(&node, ctx, &["bench/coordinator".to_string()])?;
    let echo = (role == "echo").then(|| publisher::<Header>(&node, ctx, &pub_path)).transpose()?;
    let reply = (role != "echo").then(|| publisher::<BenchReply>(&node, ctx, &pub_path)).transpose()?;
    loop {
        let h = waiter
            .wait(Duration::from_secs(30), || sub.receive().ok().flatten().map(|s| *s))
            .ok_or_else(|| TransportError::timed_out("peer"))?;
        if h.tick == BENCH_STOP {
            return Ok(());
        }
        if let Some(p) = &echo {
            send(p, h)?;
        }
        if let Some(p) = &reply {
            send(
                p,
                BenchReply {
                    header: Header::new(id as u32, ctx.run_id, h.tick, monotonic_ns()),
                    data: [h.tick; 250],
                },
            )?;
        }
        wakers.wake();
    }
}

fn raw(
    exe: &Path,
    n: usize,
    samples: usize,
    spin: Duration,
) -> Result<(Percentiles, Percentiles), TransportError> {
    let run_id = new_run_id();
    let dir = run_dir(run_id);
    let ctx = RunContext::new(run_id, &dir)?;
    let mut children = Vec::new();
    let result = (|| {
        children.push(spawn_peer(exe, &ctx, spin, "echo", 0)?);
        for i in 1..=n {
            children.push(spawn_peer(exe, &ctx, spin, "worker", i)?);
        }
        let node = ctx.node("bench-coordinator")?;
        let ping = publisher::<Header>(&node, &ctx, "bench/ping")?;
        let pong = subscriber::<Header>(&node, &ctx, "bench/pong")?;
        let tick = publisher::<Header>(&node, &ctx, "bench/tick")?;
        let replies = (1..=n)
            .map(|i| subscriber::<BenchReply>(&node, &ctx, &format!("bench/reply/{i}")))
            .collect::<Result<Vec<_>, _>>()?;
        let waiter = Waiter::new(&node, &ctx, "bench/coordinator", spin)?;
        let echo_wake = Wakers::new(&node, &ctx, &["bench/echo".to_string()])?;
        let workers: Vec<String> = (1..=n).map(|i| format!("bench/worker/{i}")).collect();
        let worker_wake = Wakers::new(&node, &ctx, &workers)?;
        // Handshake: every port and listener connected.
        let ready = waiter.wait(Duration::from_secs(20), || {
            let ok = connections::<Header>(&node, &ctx, "bench/ping").is_ok_and(|c| c.1 >= 1)
                && connections::<Header>(&node, &ctx, "bench/pong").is_ok_and(|c| c.0 >= 1)
                && connections::<Header>(&node, &ctx, "bench/tick").is_ok_and(|c| c.1 >= n)
                && (1..=n).all(|i| {
                    connections::<BenchReply>(&node, &ctx, &format!("bench/reply/{i}"))
                        .is_ok_and(|c| c.0 >= 1)
                })
                && event_listeners(&node, &ctx, "bench/echo").is_ok_and(|l| l >= 1)
                && workers.iter().all(|w| event_listeners(&node, &ctx, w).is_ok_and(|l| l >= 1));
            if !ok {
                std::thread::sleep(Duration::from_millis(2));
            }
            ok.then_some(())
        });
        ready.ok_or_else(|| TransportError::timed_out("bench peers did not connect"))?;
        let mut rtt = Vec::with_capacity(samples);
        for k in 0..samples as u64 {
            let t0 = monotonic_ns();
            send(&ping, Header::new(SUPERVISOR_ID, run_id, k, t0))?;
            echo_wake.wake();
            waiter
                .wait(Duration::from_secs(5), || {
                    pong.receive().ok().flatten().filter(|h| h.tick == k).map(|_| ())
                })
                .ok_or_else(|| TransportError::timed_out("pong"))?;
            rtt.push((monotonic_ns() - t0) as f64 / 1e3);
        }
        let mut ticks = Vec::with_capacity(samples);
        let mut got = vec![false; n];
        for k in 0..samples as u64 {
            let t0 = monotonic_ns();
            send(&tick, Header::new(SUPERVISOR_ID, run_id, k, t0))?;
            worker_wake.wake();
            got.iter_mut().for_each(|g| *g = false);
            waiter
                .wait(Duration::from_secs(5), || {
                    for (i, r) in replies.iter().enumerate() {
                        while let Ok(Some(s)) = r.receive() {
                            if s.header.tick == k {
                                got[i] = true;
                            }
                        }
                    }
                    got.iter().all(|g| *g).then_some(())
                })
                .ok_or_else(|| TransportError::timed_out("replies"))?;
            ticks.push((monotonic_ns() - t0) as f64 / 1e3);
        }
        let stop = Header::new(SUPERVISOR_ID, run_id, BENCH_STOP, 0);
        send(&ping, stop)?;
        send(&tick, stop)?;
        echo_wake.wake();
        worker_wake.wake();
        Ok((Percentiles::of(rtt), Percentiles::of(ticks)))
    })();
    for c in &mut children {
        let deadline = std::time::Instant::now() + Duration::from_secs(3);
        while c.try_wait().ok().flatten().is_none() && std::time::Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(2));
        }
        let _ = c.kill();
        let _ = c.wait();
    }
    lasso_core::transport::clean_dead_nodes(&ctx);
    drop(ctx);
    remove_run_files(run_id, &dir);
    result
}

/// Runs every measurement for a swarm of `n` agents.
pub fn bench(
    exe: &Path,
    n: usize,
    samples: usize,
    spin: Duration,
    rt_spin_us: u64,
) -> Result<IpcBench, String> {
    let (rtt, floor) = raw(exe, n, samples, spin).map_err(|e| e.to_string())?;
    let scenario = if n == 4 { Scenario::default() } else { Scenario::arc(n) };
    let opts = |mode| LaunchOptions {
        mode,
        spin,
        exe: exe.to_path_buf(),
        patience: Duration::from_secs(30),
        rogue: false,
        faults: Default::default(),
        sched: Default::default(),
        hosts: None,
    };
    let lock = run_swarm(&scenario, &opts(Mode::Lockstep), &mut |_| {}).map_err(|e| e.to_string())?;
    let [p50, p99] = lock.tick_us_p50_p99.unwrap_or([f64::NAN; 2]);
    let pipeline = Percentiles { p50_us: p50, p99_us: p99, count: lock.summary.steps as usize };
    let mut short = scenario.clone();
    short.scenario.t_max_s = short.scenario.t_max_s.min(5.0);
    let rt = run_swarm(&short, &opts(Mode::RealTime { hold_ms: 500, spin_us: rt_spin_us }), &mut |_| {})
        .map_err(|e| e.to_string())?;
    let mut p50s: Vec<f64> = rt.latency.iter().map(|r| r.p50_us).collect();
    p50s.sort_by(f64::total_cmp);
    let realtime = Percentiles {
        p50_us: p50s.get(p50s.len() / 2).copied().unwrap_or(f64::NAN),
        p99_us: rt.latency.iter().map(|r| r.p99_us).fold(f64::NAN, f64::max),
        count: rt.latency.iter().map(|r| r.count as usize).sum(),
    };
    Ok(IpcBench {
        n_agents: n,
        lockstep_ratio: [pipeline.p50_us / floor.p50_us, pipeline.p99_us / floor.p99_us],
        realtime_ratio: [realtime.p50_us / rtt.p50_us, realtime.p99_us / rtt.p99_us],
        raw_round_trip: rtt,
        raw_lockstep_tick: floor,
        pipeline_lockstep_tick: pipeline,
        realtime_latency: realtime,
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
