//! `lasso`: launch a swarm that cages and grips a moving target, and measure it.
//!
//! A dispatcher: parse the command line and hand each subcommand to its module under
//! [`cli`], which loads the scenario, calls the world, the processes or the lab, and prints.

use clap::{Parser, Subcommand};
use lasso_core::scenario::ScenarioError;
use std::process::ExitCode;

mod cli;

use cli::common::ScenarioArgs;
use cli::roles::RoleArgs;

/// Counts heap allocations, so the control processes can report their periods' (issue 10).
#[global_allocator]
static ALLOCATOR: lasso_core::alloc_count::CountingAllocator = lasso_core::alloc_count::CountingAllocator;

/// n mobile agents cage and then grip a moving circular target: collision-cone guidance
/// solved with the pseudoinverse, for any number of agents.
#[derive(Parser, Debug)]
#[command(name = "lasso", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Launch the swarm as processes over iceoryx2 shared memory — one per agent, one for
    /// the target, one for fusion — run the engagement, and print its summary.
    Run(cli::run::RunArgs),
    /// Internal: run agent ID of a run (the supervisor launches these; documented for people
    /// who launch roles by hand).
    Agent(cli::roles::AgentArgs),
    /// Internal: run the target process of a run.
    Target(RoleArgs),
    /// Internal: run the fusion process of a run.
    Fusion(RoleArgs),
    /// Benchmarks. `lasso bench ipc` measures the raw iceoryx2 floor on this machine and
    /// the pipeline against it, in one run; `lasso bench guidance` one guidance step with
    /// the structured solver and the SVD over random formations.
    Bench(cli::bench::BenchArgs),
    /// Internal (tests): a rogue that publishes every kind of bad message into a run.
    Rogue(RoleArgs),
    /// Internal: the link of one host of a run over hosts (`run --hosts`): relays the
    /// run's services between this host's iceoryx2 domain and the others over zenoh.
    Link(cli::roles::LinkArgs),
    /// The second computer of a run across two: connect to the first's `lasso run --listen
    /// … --remote-agent-ids …`, shake hands (same build, the run's scenario and mode, the
    /// clock's offset), run these agents and their link, and exit once the run is over.
    Host(cli::roles::HostArgs),
    /// Internal: a peer of `lasso bench ipc`.
    BenchPeer(cli::roles::BenchPeerArgs),
    /// Remove what crashed runs left behind: run directories whose supervisor is gone, and
    /// their shared-memory files.
    Clean,
    /// Run one engagement in this process (the agent, target and fusion step functions
    /// wired with plain calls) and print its summary.
    Sim(cli::sim::SimArgs),
    /// Run one scenario over many seeds in parallel (in-process) and report the contact rate,
    /// the contact-time spread and, with lidar, the EKF's NEES consistency (SPEC §9).
    Campaign(cli::campaign::CampaignArgs),
    /// Draw the thesis's figures from a recording (`sim --record`, `run`): trajectories,
    /// y_X, headings, speeds, accelerations, links, open end, r/θ/V_r/V_θ of X, lidar and
    /// estimate vs truth (lidar runs), latency histograms (real-time runs).
    Report(cli::report::ReportArgs),
    /// Export a recording: `--csv DIR` writes DIR/timeseries.csv (the `sim --csv` columns,
    /// then more); `--mcap FILE` writes JSON channels with JSON schemas (Foxglove reads it).
    Export(cli::export::ExportArgs),
    /// Print a scenario (the built-in one by default) as TOML, all keys with their values;
    /// or generate one: `--formation arc|line|wedge --agents N [--radius-m R] [--spacing-m S]`.
    Scenario {
        #[command(flatten)]
        scenario: ScenarioArgs,
        #[command(flatten)]
        formation: cli::scenario::FormationArgs,
    },
}

fn main() -> ExitCode {
    use cli::roles::{Role, run_role};
    lasso_core::transport::quiet_logs();
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Run(a) => cli::run::run(
            &a.scenario,
            a.mode,
            a.json,
            a.spin_us,
            a.hold_ms,
            a.rt_spin_us,
            &a.faults,
            &a.record,
            &a.sched,
            a.hosts.as_deref(),
            a.listen.as_deref().map(|l| (l, a.remote_agent_ids.as_slice())),
        ),
        Command::Agent(a) => run_role(&a.role, Role::Agent(a.id)),
        Command::Target(role) => run_role(role, Role::Target),
        Command::Fusion(role) => run_role(role, Role::Fusion),
        Command::Rogue(role) => cli::roles::rogue(role),
        Command::BenchPeer(a) => cli::roles::bench_peer(a),
        Command::Link(a) => cli::roles::link(a),
        Command::Host(a) => cli::roles::host(a),
        Command::Bench(a) => cli::bench::run(a),
        Command::Clean => cli::clean::clean(),
        Command::Sim(a) => cli::sim::sim(&a.scenario, a.json, a.csv.as_ref(), a.record.as_ref()),
        Command::Campaign(a) => cli::campaign::run(a),
        Command::Report(a) => cli::report::report(&a.file, a.out.as_ref(), a.format),
        Command::Export(a) => cli::export::export(&a.file, a.csv.as_ref(), a.mcap.as_ref()),
        Command::Scenario { scenario, formation } => cli::scenario::print(scenario, formation),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            let bad_input = e.downcast_ref::<ScenarioError>().is_some()
                || e.downcast_ref::<lasso_processes::faults::KillSpecError>().is_some()
                || e.downcast_ref::<lasso_processes::hosts::HostsError>().is_some();
            if bad_input { ExitCode::from(2) } else { ExitCode::FAILURE }
        }
    }
}
