//! The multi-process swarm: the supervisor spawns n agent processes, one target and one
//! fusion process (the same `lasso` binary, internal subcommands), waits until every port
//! is connected, then referees the run from the messages it receives — with the same
//! [`Referee`](lasso_world::referee::Referee) the in-process engine uses, in the same order, so lockstep reproduces
//! `lasso sim` bit for bit. At the end it stops and reaps every child and removes the run's
//! directory and every shared-memory file with the run's prefix.

use crate::children::{io_err, spawn, wake_roles};
use lasso_core::messages::{Control, ControlKind, LatencyReport};
use lasso_core::scenario::Scenario;
use lasso_core::transport::{self, RunContext, file_prefix, monotonic_ns, names, publisher, send};
use lasso_world::{RunSummary, TickRecord};
use std::path::{Path, PathBuf};
use std::process::Child;
use std::time::{Duration, Instant};

pub use crate::children::{LaunchError, LaunchOptions, Mode, install_interrupt_handler};

/// What a multi-process run reports besides the summary.
#[derive(Debug, Clone)]
pub struct SwarmReport {
    /// The run summary (same fields as `lasso sim`).
    pub summary: RunSummary,
    /// The run id.
    pub run_id: u64,
    /// The children's PIDs: agents 1..=n, then target, then fusion (0: on a remote host).
    pub child_pids: Vec<u32>,
    /// Lockstep: median and 99th percentile of the wall time per tick, µs.
    pub tick_us_p50_p99: Option<[f64; 2]>,
    /// Real time: every agent's latency report, id order.
    pub latency: Vec<LatencyReport>,
    /// The hosts' link processes' PIDs, host order (empty on one host); a restarted link's
    /// replacement.
    pub link_pids: Vec<u32>,
    /// Lockstep over hosts: how many times the supervisor asked again for what a link may
    /// have lost (see `crate::hosts`).
    pub resends: u64,
    /// Across computers: the remote host's clock offset, estimated in the handshake.
    pub clock: Option<crate::remote::ClockOffset>,
}

/// A fresh run id: the monotonic clock and the PID, mixed.
pub fn new_run_id() -> u64 {
    lasso_world::seed::run_seed(monotonic_ns(), u64::from(std::process::id())) << 1 | 1
}

/// The directory of run `run_id`.
pub fn run_dir(run_id: u64) -> PathBuf {
    std::env::temp_dir().join(format!("lasso-{run_id:016x}"))
}

/// Runs `scenario` as a swarm of processes; `observe` sees every tick as the engine's does.
pub fn run_swarm(
    scenario: &Scenario,
    opts: &LaunchOptions,
    observe: &mut dyn FnMut(&TickRecord<'_>),
) -> Result<SwarmReport, LaunchError> {
    let run_id = new_run_id();
    let dir = run_dir(run_id);
    std::fs::create_dir_all(&dir).map_err(io_err(format!("creating {}", dir.display())))?;
    // First thing in the directory: who owns it (`lasso clean` leaves live owners' runs).
    let pid_written = std::fs::write(dir.join("supervisor.pid"), std::process::id().to_string())
        .map_err(io_err("writing supervisor.pid"));
    let result = pid_written.and_then(|()| run_in(scenario, opts, run_id, &dir, observe));
    remove_run_files(run_id, &dir);
    result
}

/// Removes the run's directory and every file in /dev/shm with the run's prefix.
pub fn remove_run_files(run_id: u64, dir: &Path) {
    remove_files(&file_prefix(run_id), dir);
}

/// Removes `dir` and every file in /dev/shm whose name starts with `prefix`.
pub fn remove_files(prefix: &str, dir: &Path) {
    let _ = std::fs::remove_dir_all(dir);
    if let Ok(entries) = std::fs::read_dir("/dev/shm") {
        for e in entries.flatten() {
            if e.file_name().to_string_lossy().starts_with(prefix) {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
}

/// The arguments every role process of run `run_id` gets: its run, the spin and the mode.
pub fn role_args(role: &str, dir: &Path, run_id: u64, spin: Duration, mode: Mode) -> Vec<String> {
    let mut v = vec![
        role.to_string(),
        "--run-dir".into(),
        dir.display().to_string(),
        "--run-id".into(),
        format!("{run_id:016x}"),
        "--spin-us".into(),
        spin.as_micros().to_string(),
    ];
    if let Mode::RealTime { hold_ms, spin_us } = mode {
        v.extend([
            "--realtime".into(),
            "--hold-ms".into(),
            hold_ms.to_string(),
            "--rt-spin-us".into(),
            spin_us.to_string(),
        ]);
    }
    v
}

/// What an agent process is told besides its run and id.
#[derive(Debug, Clone)]
pub struct AgentOptions {
    /// Spin budget of the hybrid wait.
    pub spin: Duration,
    /// Lockstep or real time.
    pub mode: Mode,
    /// Real-time scheduling.
    pub sched: lasso_core::rt::RtOptions,
}

/// The arguments of agent `id` (on `host`, in a run over hosts).
pub fn agent_args(dir: &Path, run_id: u64, opts: &AgentOptions, id: u32, host: Option<u32>) -> Vec<String> {
    let mut a = role_args("agent", dir, run_id, opts.spin, opts.mode);
    a.extend(["--id".into(), id.to_string()]);
    a.extend(opts.sched.to_args());
    if let Some(h) = host {
        a.extend(["--host".into(), h.to_string()]);
    }
    a
}

fn run_in(
    scenario: &Scenario,
    opts: &LaunchOptions,
    run_id: u64,
    dir: &Path,
    observe: &mut dyn FnMut(&TickRecord<'_>),
) -> Result<SwarmReport, LaunchError> {
    let text = toml::to_string(scenario).map_err(|e| LaunchError::Io {
        what: "serialising the scenario".into(),
        source: std::io::Error::other(e.to_string()),
    })?;
    let scenario_path = dir.join("scenario.toml");
    std::fs::write(&scenario_path, &text).map_err(io_err(format!("writing {}", scenario_path.display())))?;
    let hosts = opts.hosts.as_ref();
    let ctx = RunContext::for_host(run_id, dir, hosts.map(|_| 0))?;
    let n = scenario.n_agents();
    let common = |role: &str| role_args(role, dir, run_id, opts.spin, opts.mode);
    let mut children: Vec<Option<Child>> = Vec::new();
    let agent_opts = AgentOptions { spin: opts.spin, mode: opts.mode, sched: opts.sched.clone() };
    // Agents 1..=n, target, fusion (and the rogue): the arguments a replacement gets too.
    let mut args: Vec<Vec<String>> = (1..=n as u32)
        .map(|i| agent_args(dir, run_id, &agent_opts, i, hosts.map(|p| p.agents[i as usize - 1])))
        .collect();
    for role in ["target", "fusion"] {
        let mut a = common(role);
        a.extend(opts.sched.to_args());
        args.push(a);
    }
    if opts.rogue {
        args.push(common("rogue"));
    }
    if let Some(place) = hosts {
        for (i, a) in args.iter_mut().enumerate().take(n + 2).skip(n) {
            a.extend(["--host".into(), place.host_of_child(i).to_string()]);
        }
    }
    let mut remote: Option<crate::remote::Session> = None;
    let mut links: Vec<Child> = Vec::new();
    let mut link_args: Vec<Vec<String>> = Vec::new();
    let outcome = (|| {
        if let Some(place) = hosts {
            // The links first: host 0's listens, the others connect to it.
            let port = crate::hosts::free_port()?;
            let lidar = scenario.sensing.mode == lasso_core::scenario::SensingMode::Lidar;
            for h in place.local_hosts() {
                let mut a = vec![
                    "link".to_string(),
                    "--run-dir".into(),
                    dir.display().to_string(),
                    "--run-id".into(),
                    format!("{run_id:016x}"),
                ];
                let realtime = opts.mode != Mode::Lockstep;
                a.extend(match &place.remote {
                    Some(listen) => place.link_args_at(h, lidar, realtime, listen),
                    None => place.link_args(h, lidar, realtime, port),
                });
                if let Some(k) = opts.faults.link_drop_every {
                    a.extend(["--drop-every".into(), k.to_string()]);
                }
                if opts.faults.link_delay_ms > 0.0 {
                    a.extend(["--delay-ms".into(), opts.faults.link_delay_ms.to_string()]);
                }
                if opts.faults.link_loss > 0.0 {
                    a.extend(["--loss".into(), opts.faults.link_loss.to_string()]);
                    a.extend(["--seed".into(), scenario.scenario.seed.to_string()]);
                }
                links.push(spawn(&opts.exe, &a)?);
                link_args.push(a);
            }
        }
        for (i, a) in args.iter().enumerate() {
            let elsewhere = hosts.is_some_and(|p| p.remote.is_some() && i < n + 2 && p.host_of_child(i) != 0);
            children.push(if elsewhere { None } else { Some(spawn(&opts.exe, a)?) });
        }
        if let Some(place) = hosts.filter(|p| p.remote.is_some()) {
            remote = Some(crate::remote::Session::offer(scenario, opts, place, &ctx, &text, &mut links)?);
        }
        let node = ctx.node("supervisor")?;
        crate::supervise::referee_run(
            scenario,
            opts,
            &ctx,
            &node,
            &mut children,
            &mut links,
            args.clone(),
            link_args.clone(),
            remote.as_mut(),
            observe,
        )
    })();
    let clock = remote.as_ref().map(|r| r.clock);
    if let Some(r) = remote.take() {
        r.bye();
    }
    let child_pids: Vec<u32> = children.iter().take(n + 2).map(|c| c.as_ref().map_or(0, Child::id)).collect();
    let link_pids: Vec<u32> = links.iter().map(|c| c.id()).collect();
    if let Some(place) = hosts {
        stop_links(place, &ctx, &mut links);
    }
    shutdown(&ctx, &mut children, n);
    if let Some(place) = hosts {
        for h in place.local_hosts().into_iter().skip(1) {
            if let Ok(c) = RunContext::for_host(run_id, dir, Some(h)) {
                transport::clean_dead_nodes(&c);
            }
        }
    }
    let (summary, tick_us, latency, resends) = outcome?;
    Ok(SwarmReport {
        summary,
        run_id,
        child_pids,
        tick_us_p50_p99: tick_us,
        latency,
        link_pids,
        resends,
        clock,
    })
}

/// Stops the hosts' links once the Stop has crossed them: Stop again (history keeps it),
/// 100 ms for it to reach every host, then SIGTERM (a link drops its ports and closes its
/// zenoh session), reaped within 5 s or killed. A remote agent waits for its reports'
/// readers to go, which on its host is the link.
fn stop_links(place: &crate::hosts::Placement, ctx: &RunContext, links: &mut [Child]) {
    if let Ok(node) = ctx.node("supervisor-stop-links")
        && let Ok(p) = publisher::<Control>(&node, ctx, names::CONTROL)
    {
        let _ = send(&p, Control::new(ControlKind::Stop, ctx.run_id, 0, monotonic_ns()));
        if let Ok(w) = transport::Wakers::new(&node, ctx, &wake_roles(place.agents.len())) {
            w.wake();
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    for l in links.iter() {
        let _ = nix::sys::signal::kill(
            nix::unistd::Pid::from_raw(l.id() as i32),
            nix::sys::signal::Signal::SIGTERM,
        );
    }
    let mut links: Vec<&mut Child> = links.iter_mut().collect();
    reap_within(&mut links, Instant::now() + Duration::from_secs(5), "link", "SIGTERM");
}

/// Waits for every process of `procs` until `deadline`; kills and reaps the rest, with a
/// warning naming each (`what`, and the request it ignored, `after`).
pub(crate) fn reap_within(procs: &mut [&mut Child], deadline: Instant, what: &str, after: &str) {
    for c in procs.iter_mut() {
        loop {
            match c.try_wait() {
                Ok(Some(_)) => break,
                Ok(None) if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(2)),
                _ => {
                    eprintln!("warning: {what} {} did not exit within 5 s of {after}; killed", c.id());
                    let _ = c.kill();
                    let _ = c.wait();
                    break;
                }
            }
        }
    }
}

/// Sends Stop, waits for every child (5 s), kills what is left, reaps, cleans dead nodes.
/// The Stop publisher lives until the children are gone: a sample whose publisher has been
/// dropped can no longer be received.
fn shutdown(ctx: &RunContext, children: &mut [Option<Child>], n: usize) {
    let stop_node = ctx.node("supervisor-stop").ok();
    let stop_pub = stop_node.as_ref().and_then(|node| publisher::<Control>(node, ctx, names::CONTROL).ok());
    if let (Some(node), Some(p)) = (&stop_node, &stop_pub) {
        let stop = Control::new(ControlKind::Stop, ctx.run_id, 0, monotonic_ns());
        let _ = send(p, stop);
        let mut roles = wake_roles(n);
        roles.push("rogue".into());
        if let Ok(w) = transport::Wakers::new(node, ctx, &roles) {
            w.wake();
        }
    }
    let mut local: Vec<&mut Child> = children.iter_mut().flatten().collect();
    reap_within(&mut local, Instant::now() + Duration::from_secs(5), "child", "Stop");
    drop(stop_pub);
    drop(stop_node);
    transport::clean_dead_nodes(ctx);
}
