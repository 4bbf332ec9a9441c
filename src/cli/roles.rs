//! The internal role subcommands (`lasso agent|target|fusion`): the supervisor launches
//! these; each opens its run, applies the real-time scheduling it was given and runs its
//! process loop. Also the other internal processes: the tests' rogue (`lasso rogue`) and
//! the peers of `lasso bench ipc` (`lasso bench-peer`).

use anyhow::Context;
use lasso_core::rt::{RtOptions, apply};
use lasso_core::scenario::Scenario;
use lasso_core::transport::RunContext;
use std::path::PathBuf;
use std::time::Duration;

/// Where a role process finds its run (internal; the supervisor passes these).
#[derive(clap::Args, Debug, Clone)]
pub struct RoleArgs {
    /// The run's directory (holds scenario.toml and the iceoryx2 root).
    #[arg(long, value_name = "DIR")]
    pub run_dir: PathBuf,
    /// The run id, 16 hex digits.
    #[arg(long, value_name = "HEX")]
    pub run_id: String,
    /// Spin budget of the hybrid wait, µs.
    #[arg(long, default_value_t = 50)]
    pub spin_us: u64,
    /// Real-time mode instead of lockstep.
    #[arg(long)]
    pub realtime: bool,
    /// Real time: hold the last command this long when commands stop, then fly straight, ms.
    #[arg(long, default_value_t = 500)]
    pub hold_ms: u64,
    /// Real time: spin window around an expected message, µs.
    #[arg(long, default_value_t = 1000)]
    pub rt_spin_us: u64,
    /// A replacement for a killed process: take the resume point from the supervisor
    /// instead of starting at tick 0.
    #[arg(long)]
    pub resume: bool,
    #[command(flatten)]
    pub sched: SchedArgs,
    /// The host this process runs on, in a run over hosts (its own iceoryx2 domain).
    #[arg(long, value_name = "H")]
    pub host: Option<u32>,
    /// Across computers: this computer's CLOCK_MONOTONIC minus the supervisor's, ns (the
    /// handshake's estimate); real time reads the Start's time on this clock.
    #[arg(long, value_name = "NS", default_value_t = 0, allow_negative_numbers = true)]
    pub clock_offset_ns: i64,
}

/// Real-time scheduling of the control processes (agents, target, fusion). Each option is
/// best effort: what the kernel refuses is a warning, and the process runs normally.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct SchedArgs {
    /// Run the control processes SCHED_FIFO at priority P (1–99). They then never
    /// yield-spin (sched_yield does not yield to lower priorities): they poll at most 20 µs
    /// and block.
    #[arg(long, value_name = "P", value_parser = clap::value_parser!(u8).range(1..=99))]
    pub rt_priority: Option<u8>,
    /// Pin the control processes to these CPUs: `1`, `0,1`, `0-1`.
    #[arg(long, value_name = "CPUS")]
    pub cpu_affinity: Option<String>,
    /// Lock the control processes' memory (mlockall) and pre-fault their stacks.
    #[arg(long)]
    pub mlock: bool,
}

impl SchedArgs {
    /// The options, with the CPU list parsed (a bad list names itself).
    pub fn options(&self) -> anyhow::Result<RtOptions> {
        let cpus = match &self.cpu_affinity {
            Some(text) => RtOptions::parse_cpus(text).map_err(anyhow::Error::msg)?,
            None => Vec::new(),
        };
        Ok(RtOptions { priority: self.rt_priority, cpus, lock_memory: self.mlock })
    }
}

/// A role's run context and scenario.
pub fn role_context(role: &RoleArgs) -> anyhow::Result<(RunContext, Scenario)> {
    let run_id = u64::from_str_radix(&role.run_id, 16).with_context(|| format!("run id {}", role.run_id))?;
    let scenario = Scenario::load(Some(&role.run_dir.join("scenario.toml")), &[])?;
    scenario.check_process_limit()?;
    let ctx = RunContext::for_host(run_id, &role.run_dir, role.host)?.with_clock_offset(role.clock_offset_ns);
    Ok((ctx, scenario))
}

/// Applies the role's scheduling; warns (once, on stderr) about what was refused. Returns
/// whether SCHED_FIFO is in force.
fn schedule(role: &RoleArgs, name: &str) -> anyhow::Result<bool> {
    let got = apply(&role.sched.options()?);
    for w in &got.warnings {
        eprintln!("warning: {name}: {w}");
    }
    Ok(got.fifo)
}

/// The kind of control process.
#[derive(Debug, Clone, Copy)]
pub enum Role {
    /// Agent `id`.
    Agent(u32),
    /// The target.
    Target,
    /// Fusion.
    Fusion,
}

/// Runs one control process to its end.
pub fn run_role(role: &RoleArgs, which: Role) -> anyhow::Result<()> {
    let (ctx, s) = role_context(role)?;
    let spin = Duration::from_micros(role.spin_us);
    let rt_spin = Duration::from_micros(role.rt_spin_us);
    match which {
        Role::Agent(id) => {
            let fifo = schedule(role, &format!("agent {id}"))?;
            if role.realtime {
                let rt = lasso_agent::process::RealTime {
                    hold_s: role.hold_ms as f64 / 1000.0,
                    spin_after_send: rt_spin,
                };
                lasso_agent::process::run_realtime(&ctx, &s, id, spin, rt, role.resume, fifo)?;
            } else {
                lasso_agent::process::run_lockstep(&ctx, &s, id, spin, role.resume)?;
            }
        }
        Role::Target => {
            let fifo = schedule(role, "target")?;
            if role.realtime {
                lasso_target::process::run_realtime(&ctx, &s, spin, role.resume, fifo)?;
            } else {
                lasso_target::process::run_lockstep(&ctx, &s, spin, role.resume)?;
            }
        }
        Role::Fusion => {
            let fifo = schedule(role, "fusion")?;
            if role.realtime {
                lasso_fusion::process::run_realtime(&ctx, &s, spin, rt_spin, role.resume, fifo)?;
            } else {
                lasso_fusion::process::run_lockstep(&ctx, &s, spin, role.resume)?;
            }
        }
    }
    Ok(())
}

// The flags of `lasso agent` (no doc comment: the subcommand's help is its variant's in main.rs).
#[derive(clap::Args, Debug)]
pub(crate) struct AgentArgs {
    #[command(flatten)]
    pub(crate) role: RoleArgs,
    /// Agent id, 1-based.
    #[arg(long)]
    pub(crate) id: u32,
}

// The flags of `lasso bench-peer` (no doc comment: the subcommand's help is its variant's in main.rs).
#[derive(clap::Args, Debug)]
pub(crate) struct BenchPeerArgs {
    #[command(flatten)]
    pub(crate) role: RoleArgs,
    /// `echo` or `worker`.
    #[arg(long = "role")]
    pub(crate) kind: String,
    /// Worker id.
    #[arg(long, default_value_t = 0)]
    pub(crate) id: usize,
}

/// `lasso rogue`: publishes every kind of bad message into the run.
pub fn rogue(role: &RoleArgs) -> anyhow::Result<()> {
    let (ctx, s) = role_context(role)?;
    let lidar = s.sensing.mode == lasso_core::scenario::SensingMode::Lidar;
    lasso_processes::rogue::run_rogue(&ctx, s.n_agents(), lidar, 20)?;
    Ok(())
}

/// `lasso bench-peer`: an echo or a worker of `lasso bench ipc`.
pub fn bench_peer(a: &BenchPeerArgs) -> anyhow::Result<()> {
    let role = &a.role;
    let run_id = u64::from_str_radix(&role.run_id, 16).with_context(|| format!("run id {}", role.run_id))?;
    let ctx = RunContext::for_host(run_id, &role.run_dir, role.host)?;
    lasso_lab::bench_ipc::run_peer(&ctx, &a.kind, a.id, Duration::from_micros(role.spin_us))?;
    Ok(())
}

/// Where a host's link finds its run and what it relays (the supervisor passes these).
#[derive(clap::Args, Debug, Clone)]
pub struct LinkArgs {
    /// The run's directory.
    #[arg(long, value_name = "DIR")]
    pub run_dir: PathBuf,
    /// The run id, 16 hex digits.
    #[arg(long, value_name = "HEX")]
    pub run_id: String,
    /// The host whose domain this link joins to the others.
    #[arg(long, value_name = "H")]
    pub host: u32,
    /// Zenoh endpoints to listen on (`tcp/127.0.0.1:7447`).
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Zenoh endpoints to connect to.
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// A service path to relay (`agent/3/state`); the allow list. Repeatable.
    #[arg(long = "service", value_name = "PATH")]
    pub services: Vec<String>,
    /// A role on this host, woken when frames arrive. Repeatable.
    #[arg(long = "local-role", value_name = "ROLE")]
    pub local_roles: Vec<String>,
    /// A role on another host: the link listens to its wake-up event here. Repeatable.
    #[arg(long = "remote-role", value_name = "ROLE")]
    pub remote_roles: Vec<String>,
    /// Tests: drop every K-th frame this link sends on each tick-data channel (states,
    /// scans, commands, truth), as a lossy carrier would.
    #[arg(long, value_name = "K", hide = true)]
    pub drop_every: Option<u64>,
    /// The radio: hold every tick-data frame this link sends for D ms.
    #[arg(long, value_name = "D", default_value_t = 0.0)]
    pub delay_ms: f64,
    /// The radio: drop every tick-data frame this link sends with probability P.
    #[arg(long, value_name = "P", default_value_t = 0.0)]
    pub loss: f64,
    /// The seed of the radio's loss draws (the run's).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

static LINK_STOP: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);
/// Set by SIGUSR1 (the supervisor's `--partition` begins), cleared by SIGUSR2 (it ends).
static LINK_CUT: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

extern "C" fn on_sigterm(_: i32) {
    LINK_STOP.store(true, std::sync::atomic::Ordering::SeqCst);
}

extern "C" fn on_sigusr1(_: i32) {
    LINK_CUT.store(true, std::sync::atomic::Ordering::SeqCst);
}

extern "C" fn on_sigusr2(_: i32) {
    LINK_CUT.store(false, std::sync::atomic::Ordering::SeqCst);
}

/// `lasso link`: one host's link, until SIGTERM (or its supervisor dies).
pub fn link(a: &LinkArgs) -> anyhow::Result<()> {
    use nix::sys::signal::{SaFlags, SigAction, SigHandler, SigSet, Signal, sigaction};
    let action = SigAction::new(SigHandler::Handler(on_sigterm), SaFlags::empty(), SigSet::empty());
    // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
    unsafe { sigaction(Signal::SIGTERM, &action) }.context("installing the SIGTERM handler")?;
    for (sig, handler) in [(Signal::SIGUSR1, on_sigusr1 as extern "C" fn(i32)), (Signal::SIGUSR2, on_sigusr2)]
    {
        let action = SigAction::new(SigHandler::Handler(handler), SaFlags::empty(), SigSet::empty());
        // SAFETY: as above, the handlers only store to an atomic.
        unsafe { sigaction(sig, &action) }.context("installing the partition handlers")?;
    }
    let run_id = u64::from_str_radix(&a.run_id, 16).with_context(|| format!("run id {}", a.run_id))?;
    let ctx = RunContext::for_host(run_id, &a.run_dir, Some(a.host))?;
    let plan = lasso_link::LinkPlan {
        host: a.host,
        listen: a.listen.clone(),
        connect: a.connect.clone(),
        services: a.services.clone(),
        local_roles: a.local_roles.clone(),
        remote_roles: a.remote_roles.clone(),
        faults: lasso_link::Faults {
            drop_every: a.drop_every,
            delay: std::time::Duration::try_from_secs_f64(a.delay_ms / 1e3)
                .with_context(|| format!("--delay-ms {}", a.delay_ms))?,
            loss: a.loss,
            seed: a.seed,
        },
    };
    let stats = lasso_link::run_link(&ctx, &plan, &LINK_STOP, &LINK_CUT)?;
    if stats.dropped > 0 || stats.partitions > 0 || stats.delayed > 0 {
        eprintln!(
            "link:{}: dropped {} frames on purpose, delayed {}, {} partitions, {} cycles",
            a.host, stats.dropped, stats.delayed, stats.partitions, stats.cycles
        );
    }
    Ok(())
}

// The flags of `lasso host` (no doc comment: the subcommand's help is its variant's in main.rs).
#[derive(clap::Args, Debug, Clone)]
pub(crate) struct HostArgs {
    /// The first computer's zenoh endpoint, as its `lasso run --listen` (`tcp/192.168.1.2:7447`).
    #[arg(long, value_name = "ENDPOINT")]
    pub(crate) connect: String,
    /// The agents this computer runs, as the first's `--remote-agent-ids` (`3,4`).
    #[arg(long, value_name = "IDS", value_delimiter = ',', required = true)]
    pub(crate) agent_ids: Vec<u32>,
    /// Seconds to wait for the run's offer, and that the supervisor may be silent in a run
    /// before this host stops everything and fails.
    #[arg(long, value_name = "S", default_value_t = 30.0)]
    pub(crate) patience: f64,
    /// Tests: claim this build id instead of the executable's.
    #[arg(long, value_name = "ID", hide = true)]
    pub(crate) pretend_build: Option<String>,
}

/// `lasso host`: the second computer's side of a run across two (`lasso_processes::remote`).
pub(crate) fn host(a: &HostArgs) -> anyhow::Result<()> {
    let patience = std::time::Duration::try_from_secs_f64(a.patience)
        .with_context(|| format!("--patience {}", a.patience))?;
    let opts = lasso_processes::remote::HostOptions {
        connect: a.connect.clone(),
        agent_ids: a.agent_ids.clone(),
        patience,
        exe: std::env::current_exe().context("locating the lasso binary")?,
        build: a.pretend_build.clone(),
    };
    lasso_processes::launch::install_interrupt_handler();
    let r = lasso_processes::remote::serve(&opts)?;
    eprintln!(
        "host 1: run {:016x} over; agents {:?} {}; clock offset {:+.1} µs",
        r.run_id,
        a.agent_ids,
        if r.agents_ok { "exited cleanly" } else { "had to be stopped" },
        r.clock_offset_ns as f64 / 1e3
    );
    Ok(())
}
