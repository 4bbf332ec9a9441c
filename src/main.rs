//! `lasso`: launch a swarm that cages and grips a moving target, and measure it.
//!
//! A thin shell: parse the command line, load the scenario, call the engine, print.

use anyhow::Context;
use clap::{Parser, Subcommand};
use lasso_core::scenario::{Scenario, ScenarioError};
use lasso_supervisor::csv::CsvWriter;
use lasso_supervisor::{Engine, RunSummary};
use std::path::PathBuf;
use std::process::ExitCode;

mod cli;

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

/// Where the scenario comes from.
#[derive(clap::Args, Debug, Clone)]
pub(crate) struct ScenarioArgs {
    /// Scenario file (TOML). Without it, the built-in thesis scenario (its chapter 4.1).
    #[arg(long, value_name = "FILE")]
    scenario: Option<PathBuf>,
    /// Override one key, e.g. `--set guidance.k_cone=2` or `--set agents.2.speed_mps=12`
    /// (agents 1-based). Repeatable; applied in order after the file.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
}

/// Fault injection of `lasso run` (issue 5).
#[derive(clap::Args, Debug, Clone)]
pub(crate) struct FaultArgs {
    /// Kill a process with SIGKILL at simulated time T: `agent:3@5.2`, `fusion@8`,
    /// `target@8`. Repeatable. Lockstep: in the tick T falls in (see --kill-phase).
    #[arg(long = "kill", value_name = "PROC@T")]
    kill: Vec<String>,
    /// Also kill N processes drawn at random (agents, target, fusion) at random times
    /// before t_grip.
    #[arg(long, value_name = "N", default_value_t = 0)]
    kill_random: usize,
    /// Seed of --kill-random.
    #[arg(long, default_value_t = 1)]
    kill_seed: u64,
    /// Lockstep: `boundary` kills once the tick's world is complete (the victim waits for
    /// input); `mid` as soon as the tick's first message arrives (it may be computing or
    /// half-way through publishing).
    #[arg(long, value_enum, default_value_t = KillPhaseArg::Boundary)]
    kill_phase: KillPhaseArg,
    /// When a process dies: `restart` it from its last published state (lockstep:
    /// bit-identical trajectory), `degrade` (agents leave the formation; fusion and target
    /// are restarted), or `abort` the run (outcome `aborted`, still fully reported).
    #[arg(long, value_enum, default_value_t = OnDeathArg::Restart)]
    on_death: OnDeathArg,
    /// Restarts allowed per process before the run is aborted.
    #[arg(long, default_value_t = 3)]
    max_restarts: u32,
    /// Wait before the first restart of a process, ms; doubled for each further one.
    #[arg(long, default_value_t = 10)]
    backoff_ms: u64,
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum KillPhaseArg {
    /// When the tick's world is complete.
    Boundary,
    /// At the tick's first message.
    Mid,
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum OnDeathArg {
    /// Respawn; resume from the last published state.
    Restart,
    /// Drop a dead agent and re-plan with the survivors.
    Degrade,
    /// End the run with outcome `aborted`.
    Abort,
}

impl FaultArgs {
    /// The fault plan for `scenario`; a malformed or impossible kill is an error naming it.
    pub(crate) fn plan(
        &self,
        scenario: &Scenario,
    ) -> Result<lasso_supervisor::faults::FaultPlan, lasso_supervisor::faults::KillSpecError> {
        use lasso_supervisor::faults::{FaultPlan, KillPhase, check_kills, parse_kill, random_kills};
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

impl From<OnDeathArg> for lasso_supervisor::faults::OnDeath {
    fn from(a: OnDeathArg) -> Self {
        use lasso_supervisor::faults::OnDeath;
        match a {
            OnDeathArg::Restart => OnDeath::Restart,
            OnDeathArg::Degrade => OnDeath::Degrade,
            OnDeathArg::Abort => OnDeath::Abort,
        }
    }
}

/// The options of a multi-process run launched by this binary.
pub(crate) fn launch_options(
    mode: lasso_supervisor::launch::Mode,
    spin_us: u64,
    faults: lasso_supervisor::faults::FaultPlan,
) -> anyhow::Result<lasso_supervisor::launch::LaunchOptions> {
    Ok(lasso_supervisor::launch::LaunchOptions {
        mode,
        spin: std::time::Duration::from_micros(spin_us),
        exe: std::env::current_exe().context("locating the lasso binary")?,
        patience: std::time::Duration::from_secs(20),
        rogue: false,
        faults,
        sched: Default::default(),
    })
}

/// A progress bar of `len` runs on a terminal; hidden when stderr is a pipe or a file.
fn progress_bar(len: usize, template: &str) -> indicatif::ProgressBar {
    use std::io::IsTerminal;
    let bar = if std::io::stderr().is_terminal() {
        indicatif::ProgressBar::new(len as u64)
    } else {
        indicatif::ProgressBar::hidden()
    };
    if let Ok(style) = indicatif::ProgressStyle::with_template(template) {
        bar.set_style(style);
    }
    bar
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum CampaignKind {
    /// One random kill per run against the unkilled run.
    Faults,
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub(crate) enum RunMode {
    /// Deterministic tick protocol; bit-identical to `lasso sim`.
    Lockstep,
    /// Each process on its own period of the monotonic clock (physics at dt, lidar at its
    /// rate, fusion on arrival); reports per-agent latency.
    Realtime,
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum PlotFormat {
    /// Raster images.
    Png,
    /// Vector images.
    Svg,
}

impl From<PlotFormat> for lasso_supervisor::report::Format {
    fn from(f: PlotFormat) -> Self {
        match f {
            PlotFormat::Png => Self::Png,
            PlotFormat::Svg => Self::Svg,
        }
    }
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum BenchWhat {
    /// iceoryx2 floor vs the pipeline: round trip, lockstep tick, real-time latency.
    Ipc,
    /// One guidance step, structured solver against the SVD, over random formations.
    Guidance,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Launch the swarm as processes over iceoryx2 shared memory — one per agent, one for
    /// the target, one for fusion — run the engagement, and print its summary.
    Run {
        #[command(flatten)]
        scenario: ScenarioArgs,
        /// How the processes keep time.
        #[arg(long, value_enum, default_value_t = RunMode::Lockstep)]
        mode: RunMode,
        /// Print exactly one JSON object on stdout.
        #[arg(long)]
        json: bool,
        /// Spin budget of the hybrid wait before blocking on an event, µs (0: block at once).
        #[arg(long, default_value_t = 50)]
        spin_us: u64,
        /// Real time: an agent whose commands stop holds the last one this long, then flies
        /// straight, ms.
        #[arg(long, default_value_t = 500)]
        hold_ms: u64,
        /// Real time: spin window around an expected message, µs (agents after sending their
        /// state, fusion around each period boundary). 0 blocks at once.
        #[arg(long, default_value_t = 1000)]
        rt_spin_us: u64,
        #[command(flatten)]
        faults: FaultArgs,
        #[command(flatten)]
        record: RunRecordArgs,
        #[command(flatten)]
        sched: cli::roles::SchedArgs,
    },
    /// Internal: run agent ID of a run (the supervisor launches these; documented for people
    /// who launch roles by hand).
    Agent {
        #[command(flatten)]
        role: RoleArgs,
        /// Agent id, 1-based.
        #[arg(long)]
        id: u32,
    },
    /// Internal: run the target process of a run.
    Target {
        #[command(flatten)]
        role: RoleArgs,
    },
    /// Internal: run the fusion process of a run.
    Fusion {
        #[command(flatten)]
        role: RoleArgs,
    },
    /// Benchmarks. `lasso bench ipc` measures the raw iceoryx2 floor on this machine and
    /// the pipeline against it, in one run; `lasso bench guidance` one guidance step with
    /// the structured solver and the SVD over random formations.
    Bench {
        /// What to benchmark: `ipc` or `guidance`.
        what: BenchWhat,
        /// Swarm sizes (repeatable).
        #[arg(long = "agents", num_args = 1.., default_values_t = vec![4usize, 16])]
        agents: Vec<usize>,
        /// Samples of each raw measurement.
        #[arg(long, default_value_t = 5000)]
        samples: usize,
        /// Spin budget of the hybrid wait, µs.
        #[arg(long, default_value_t = 50)]
        spin_us: u64,
        /// Real time: spin window, µs.
        #[arg(long, default_value_t = 1000)]
        rt_spin_us: u64,
        /// Also run the real-time options table (n = 4 thesis, each of default,
        /// --rt-priority 10, --cpu-affinity 1, --mlock and --rt-priority 10 --mlock), idle
        /// and beside --load busy threads: p50, p99, max, misses per row.
        #[arg(long)]
        rt_options: bool,
        /// Busy threads beside the swarm in the loaded half of the options table.
        #[arg(long, default_value_t = 2)]
        load: usize,
        /// Length of each real-time run of the options table, s of the engagement.
        #[arg(long, default_value_t = 5.0)]
        rt_seconds: f64,
        /// Print one JSON object on stdout: {"sizes": [...], "rt_options": [...] | null}.
        #[arg(long)]
        json: bool,
    },
    /// Internal (tests): a rogue that publishes every kind of bad message into a run.
    Rogue {
        #[command(flatten)]
        role: RoleArgs,
    },
    /// Internal: a peer of `lasso bench ipc`.
    BenchPeer {
        #[command(flatten)]
        role: RoleArgs,
        /// `echo` or `worker`.
        #[arg(long = "role")]
        kind: String,
        /// Worker id.
        #[arg(long, default_value_t = 0)]
        id: usize,
    },
    /// Remove what crashed runs left behind: run directories whose supervisor is gone, and
    /// their shared-memory files.
    Clean,
    /// Run one engagement in this process (the agent, target and fusion step functions
    /// wired with plain calls) and print its summary.
    Sim {
        #[command(flatten)]
        scenario: ScenarioArgs,
        /// Print exactly one JSON object on stdout (everything else goes to stderr).
        #[arg(long)]
        json: bool,
        /// Write the time histories (the thesis's figures 9–17) to DIR/timeseries.csv.
        #[arg(long, value_name = "DIR")]
        csv: Option<PathBuf>,
        /// Record the run (flight recorder) to FILE; read it with `lasso report`/`export`.
        #[arg(long, value_name = "FILE")]
        record: Option<PathBuf>,
    },
    /// Run one scenario over many seeds in parallel (in-process) and report the contact rate,
    /// the contact-time spread and, with lidar, the EKF's NEES consistency (SPEC §9).
    Campaign {
        /// `faults`: multi-process lockstep runs, each with one random kill, compared with
        /// the run without it (restart: same trajectory hash; degrade: contact rate).
        /// Without it: Monte Carlo in-process runs.
        kind: Option<CampaignKind>,
        /// `campaign faults`: the policy under test (`restart` or `degrade`).
        #[arg(long, value_enum, default_value_t = OnDeathArg::Restart)]
        on_death: OnDeathArg,
        #[command(flatten)]
        scenario: ScenarioArgs,
        /// Number of runs.
        #[arg(long, default_value_t = 50)]
        runs: usize,
        /// Campaign seed; run i gets a seed derived from it and i.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Worker threads (default: the number of cores).
        #[arg(long)]
        jobs: Option<usize>,
        /// Print the report as one JSON object on stdout.
        #[arg(long)]
        json: bool,
        /// Write the across-run average NEES per tick (t_s, nees_avg) to FILE as CSV.
        #[arg(long, value_name = "FILE")]
        nees_csv: Option<PathBuf>,
        /// Vary a key per run: `target.lateral_accel_mps2=uniform(-1,1)`,
        /// `target.heading_deg=normal(180,20)`. Repeatable.
        #[arg(long = "vary", value_name = "KEY=DIST")]
        vary: Vec<String>,
        #[command(flatten)]
        random: cli::random_formation::RandomFormationArgs,
        /// Write DIR/campaign.json (the report and every run: seed, draws, outcome, contact
        /// time) and DIR/campaign.png (outcomes, contact-time histogram with p5/p50/p95,
        /// outcome against the first varied key). Without it the campaign writes nothing.
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
        /// Format of the campaign plot.
        #[arg(long, value_enum, default_value_t = PlotFormat::Png)]
        format: PlotFormat,
    },
    /// Draw the thesis's figures from a recording (`sim --record`, `run`): trajectories,
    /// y_X, headings, speeds, accelerations, links, open end, r/θ/V_r/V_θ of X, lidar and
    /// estimate vs truth (lidar runs), latency histograms (real-time runs).
    Report {
        /// The recording.
        file: PathBuf,
        /// Where the figures go (default: `<recording without extension>-report/`).
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
        /// Image format.
        #[arg(long, value_enum, default_value_t = PlotFormat::Png)]
        format: PlotFormat,
    },
    /// Export a recording: `--csv DIR` writes DIR/timeseries.csv (the `sim --csv` columns,
    /// then more); `--mcap FILE` writes JSON channels with JSON schemas (Foxglove reads it).
    Export {
        /// The recording.
        file: PathBuf,
        /// Directory for timeseries.csv.
        #[arg(long, value_name = "DIR")]
        csv: Option<PathBuf>,
        /// MCAP file to write.
        #[arg(long, value_name = "FILE")]
        mcap: Option<PathBuf>,
    },
    /// Print a scenario (the built-in one by default) as TOML, all keys with their values;
    /// or generate one: `--formation arc|line|wedge --agents N [--radius-m R] [--spacing-m S]`.
    Scenario {
        #[command(flatten)]
        scenario: ScenarioArgs,
        #[command(flatten)]
        formation: cli::scenario::FormationArgs,
    },
}

pub(crate) fn load(args: &ScenarioArgs) -> Result<Scenario, ScenarioError> {
    Scenario::load(args.scenario.as_deref(), &args.set)
}

pub(crate) fn print_human(s: &RunSummary) {
    println!("scenario        {} (seed {})", s.scenario, s.seed);
    match (s.t_contact_s, s.contact_agent) {
        (Some(t), Some(a)) => println!(
            "outcome         contact at {t:.2} s by agent {a} ({}; target {})",
            if s.contact_by_end_agent == Some(true) { "an end agent" } else { "not an end agent" },
            if s.target_caged_at_contact == Some(true) { "caged" } else { "not caged" }
        ),
        _ => println!(
            "outcome         {} at {:.2} s{}",
            s.outcome,
            s.t_end_s,
            s.outcome_detail.as_deref().map(|d| format!(" ({d})")).unwrap_or_default()
        ),
    }
    let fmt_y = |y: Option<f64>| y.map_or("undefined".to_string(), |y| format!("{y:.3} m²"));
    println!("y_X             {} → {}", fmt_y(s.y_x_initial), fmt_y(s.y_x_final));
    println!("open end        {:.2}° at the end", s.open_end_final_deg);
    println!("link drift      {:.4} m (largest, chain, while caging)", s.max_link_drift_m);
    println!(
        "max accel       {:.3} m/s²; limit hits {}; degenerate steps {}",
        s.max_accel_mps2, s.limit_hits, s.degenerate_steps
    );
    if let (Some(f), Some(m)) = (s.fixes, s.missed_fixes) {
        println!("lidar           {f} fixes, {m} missed; holding course {} steps", s.hold_course_steps);
    }
    if let (Some(r), Some(b), Some(vr), Some(vt), Some(n)) =
        (s.rmse_range_m, s.rmse_bearing_deg, s.rmse_v_r_mps, s.rmse_v_theta_mps, s.nees_mean)
    {
        println!("estimate RMSE   r {r:.4} m, θ {b:.4}°, V_r {vr:.4} m/s, V_θ {vt:.4} m/s; mean NEES {n:.2}");
    }
    println!("steps           {} in {:.3} s wall", s.steps, s.wall_s);
    println!("trajectory hash {}", s.trajectory_hash);
}

fn sim(
    args: &ScenarioArgs,
    json: bool,
    csv: Option<&PathBuf>,
    record: Option<&PathBuf>,
) -> anyhow::Result<()> {
    use lasso_supervisor::record::Recorder;
    let scenario = load(args)?;
    let engine = Engine::new(&scenario, 0);
    let mut recorder = match record {
        Some(p) => Some(
            Recorder::create(p, &scenario, "sim", 0)
                .with_context(|| format!("recording to {}", p.display()))?,
        ),
        None => None,
    };
    let mut rec_tick = |r: &lasso_supervisor::TickRecord<'_>| {
        if let Some(rec) = &mut recorder {
            rec.tick(r);
        }
    };
    let summary = match csv {
        None => engine.run(&mut rec_tick),
        Some(dir) => {
            std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
            let path = dir.join("timeseries.csv");
            let file =
                std::fs::File::create(&path).with_context(|| format!("cannot create {}", path.display()))?;
            let mut w = CsvWriter::new(std::io::BufWriter::new(file), scenario.n_agents())?;
            let mut err = None;
            let summary = engine.run(|r| {
                rec_tick(r);
                if err.is_none() {
                    err = w.row(r).err();
                }
            });
            w.finish()?;
            if let Some(e) = err {
                return Err(e).with_context(|| format!("writing {}", path.display()));
            }
            eprintln!("wrote {}", path.display());
            summary
        }
    };
    if let Some(mut rec) = recorder {
        rec.summary(&summary)?;
        let path = rec.path().to_path_buf();
        let (frames, bytes) = rec.finish().with_context(|| format!("recording to {}", path.display()))?;
        eprintln!("recorded {} ({frames} frames, {bytes} bytes)", path.display());
    }
    if json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        print_human(&summary);
    }
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn campaign(
    args: &ScenarioArgs,
    runs: usize,
    seed: u64,
    jobs: Option<usize>,
    json: bool,
    nees_csv: Option<&PathBuf>,
    vary: &[String],
    random: &cli::random_formation::RandomFormationArgs,
    out: Option<(&PathBuf, PlotFormat)>,
) -> anyhow::Result<()> {
    use lasso_supervisor::campaign::{report, run_campaign_varied, run_campaign_with};
    let vars =
        vary.iter().map(|v| lasso_supervisor::vary::Variation::parse(v)).collect::<Result<Vec<_>, _>>()?;
    let mut scenario = load(args)?;
    let random = random.spec()?;
    let jobs = jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let bar = progress_bar(runs, "{bar:40} {pos}/{len} runs, {elapsed} elapsed, eta {eta}");
    let started = std::time::Instant::now();
    let cpu_started = process_cpu_s();
    let progress = |done: usize| bar.set_position(done as u64);
    let results = match random {
        Some(r) => {
            let results =
                run_campaign_with(&scenario, seed, runs, jobs, &progress, &|s| r.draw(s, s.scenario.seed));
            scenario.scenario.name = format!(
                "{} {}..={} agents, jitter {} m",
                r.kind.name(),
                r.agents_min,
                r.agents_max,
                r.jitter_m
            );
            results
        }
        None => run_campaign_varied(&scenario, &vars, seed, runs, jobs, &progress),
    };
    let (wall_s, cpu_s) = (started.elapsed().as_secs_f64(), process_cpu_s() - cpu_started);
    bar.finish_and_clear();
    let rep = report(&scenario, seed, &results);
    if let Some(path) = nees_csv {
        let mut text = String::from("t_s,nees_avg\n");
        for (t, v) in lasso_supervisor::campaign::nees_series(&scenario, &results) {
            text.push_str(&format!("{t},{v}\n"));
        }
        std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))?;
    }
    if let Some((dir, format)) = out {
        let files =
            lasso_supervisor::report::campaign::write(dir, format.into(), &rep, &results, &vars, vary)?;
        for f in files {
            eprintln!("wrote {}", f.display());
        }
    }
    if json {
        println!("{}", serde_json::to_string(&rep)?);
        return Ok(());
    }
    println!("scenario        {} ({} runs, campaign seed {}, {:.1} s)", rep.scenario, rep.runs, seed, wall_s);
    // Wall time per run is what a user waits; CPU time per run is what the engagement costs,
    // and the only figure that does not depend on what else the machine is running.
    let per_run = |t: f64| 1e3 * t / rep.runs.max(1) as f64;
    println!(
        "time            {wall_s:.2} s wall on {jobs} job(s), {cpu_s:.2} s CPU: {:.2} ms CPU per run ({:.0} runs per CPU-second), {:.2} ms wall per run and job",
        per_run(cpu_s),
        rep.runs as f64 / cpu_s.max(f64::MIN_POSITIVE),
        per_run(wall_s) * jobs as f64
    );
    println!(
        "contact rate    {:.1} % ({} of {}; {} by an end agent)",
        100.0 * rep.contact_rate,
        rep.contacts,
        rep.runs,
        rep.contacts_by_end_agent
    );
    if let (Some(m), Some(p)) = (rep.t_contact_mean_s, rep.t_contact_p5_p50_p95_s) {
        println!(
            "contact time    mean {m:.3} s, std {:.3} s, p5 {:.2} / p50 {:.2} / p95 {:.2} s",
            rep.t_contact_std_s.unwrap_or(0.0),
            p[0],
            p[1],
            p[2]
        );
    }
    let outcomes: Vec<String> = rep.outcomes.iter().map(|(k, v)| format!("{k} {v}")).collect();
    println!("outcomes        {}", outcomes.join(", "));
    if let (Some(f), Some(b), Some(t), Some(a)) =
        (rep.nees_in_band_fraction, rep.nees_band, rep.nees_ticks, rep.nees_average)
    {
        println!(
            "NEES            {:.1} % of {t} ticks in [{:.2}, {:.2}]; average {a:.3} (4 is consistent)",
            100.0 * f,
            b[0],
            b[1]
        );
    }
    Ok(())
}

/// CPU time of this process so far (every thread), s; 0 if the clock cannot be read.
fn process_cpu_s() -> f64 {
    nix::time::clock_gettime(nix::time::ClockId::CLOCK_PROCESS_CPUTIME_ID)
        .map_or(0.0, |t| t.tv_sec() as f64 + 1e-9 * t.tv_nsec() as f64)
}

/// Reads a recording; a torn tail or an unfinished run is said on stderr.
fn open_recording(file: &std::path::Path) -> anyhow::Result<lasso_supervisor::record::Recording> {
    let rec = lasso_supervisor::record::read(file).with_context(|| format!("reading {}", file.display()))?;
    if let Some(note) = rec.note() {
        eprintln!("note: {}: {note}", file.display());
    }
    Ok(rec)
}

fn report(file: &std::path::Path, out: Option<&PathBuf>, format: PlotFormat) -> anyhow::Result<()> {
    let rec = open_recording(file)?;
    let dir = out.cloned().unwrap_or_else(|| {
        let stem = file.file_stem().map_or("recording".into(), |s| s.to_string_lossy().to_string());
        file.with_file_name(format!("{stem}-report"))
    });
    let w = lasso_supervisor::report::write_report(&rec, &dir, format.into())?;
    println!(
        "{} ticks, {} frames, {} bytes; figures in {}",
        rec.ticks.len(),
        rec.frames,
        rec.bytes,
        dir.display()
    );
    for (path, what) in &w.figures {
        println!(
            "  {:<24} {what}",
            path.file_name().map_or(String::new(), |n| n.to_string_lossy().to_string())
        );
    }
    for (name, why) in &w.omitted {
        println!("  {name:<24} {why}");
    }
    Ok(())
}

fn export(file: &std::path::Path, csv: Option<&PathBuf>, mcap: Option<&PathBuf>) -> anyhow::Result<()> {
    anyhow::ensure!(csv.is_some() || mcap.is_some(), "nothing to do: give --csv DIR and/or --mcap FILE");
    let rec = open_recording(file)?;
    if let Some(dir) = csv {
        let path = lasso_supervisor::export::write_csv(&rec, dir)?;
        eprintln!("wrote {}", path.display());
    }
    if let Some(path) = mcap {
        lasso_supervisor::export::write_mcap(&rec, path)?;
        eprintln!("wrote {}", path.display());
    }
    Ok(())
}

/// `lasso campaign faults`: one random kill per multi-process lockstep run (issue 5).
fn fault_campaign(
    args: &ScenarioArgs,
    on_death: OnDeathArg,
    runs: usize,
    seed: u64,
    json: bool,
    out: Option<&PathBuf>,
) -> anyhow::Result<()> {
    use lasso_supervisor::faults::OnDeath;
    use lasso_supervisor::launch::{Mode, install_interrupt_handler};
    let scenario = load(args)?;
    scenario.check_process_limit()?;
    let policy = OnDeath::from(on_death);
    if policy == OnDeath::Abort {
        anyhow::bail!("campaign faults tests restart or degrade, not abort");
    }
    install_interrupt_handler();
    let opts = launch_options(Mode::Lockstep, 50, Default::default())?;
    let bar = progress_bar(runs, "{bar:40} {pos}/{len} runs, {elapsed}, eta {eta} {msg}");
    let started = std::time::Instant::now();
    let rep = lasso_supervisor::fault_campaign::run_fault_campaign(
        &scenario,
        &opts,
        policy,
        runs,
        seed,
        &mut |i, r| {
            bar.set_position(i as u64 + 1);
            bar.set_message(format!("{} {} → {}", r.kill, r.phase, r.outcome));
        },
    )?;
    bar.finish_and_clear();
    if let Some(dir) = out {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let path = dir.join("faults.json");
        std::fs::write(&path, serde_json::to_string_pretty(&rep)?)
            .with_context(|| format!("cannot write {}", path.display()))?;
        eprintln!("wrote {}", path.display());
    }
    if json {
        println!("{}", serde_json::to_string(&rep)?);
        return Ok(());
    }
    println!(
        "scenario        {} ({} runs, one kill each, policy {}, seed {seed}, {:.1} s)",
        rep.scenario,
        rep.runs,
        rep.policy,
        started.elapsed().as_secs_f64()
    );
    println!("reference       hash {}, contact at {:?} s", rep.reference_hash, rep.reference_t_contact_s);
    println!("identical       {} of {} runs end with the reference hash", rep.identical, rep.runs);
    println!(
        "contact         {} of {} runs ({:.1} %)",
        rep.contacts,
        rep.runs,
        100.0 * rep.contacts as f64 / rep.runs.max(1) as f64
    );
    let outcomes: Vec<String> = rep.outcomes.iter().map(|(k, v)| format!("{k} {v}")).collect();
    println!("outcomes        {}", outcomes.join(", "));
    let [d50, dmax] = rep.detected_ms_p50_max;
    let [r50, rmax] = rep.recovered_ms_p50_max;
    println!("detected after  median {d50:.1} ms, max {dmax:.1} ms");
    println!("recovered after median {r50:.0} ms, max {rmax:.0} ms");
    for r in
        rep.results.iter().filter(|r| policy == OnDeath::Restart && !r.identical || r.outcome != "contact")
    {
        println!("  run {:3}  {:16} {:8} → {} ({})", r.run, r.kill, r.phase, r.outcome, r.trajectory_hash);
    }
    Ok(())
}

fn clean() -> anyhow::Result<()> {
    let mut removed = 0;
    for e in std::fs::read_dir(std::env::temp_dir())?.flatten() {
        let name = e.file_name().to_string_lossy().to_string();
        let Some(hex) = name.strip_prefix("lasso-") else { continue };
        let Ok(run_id) = u64::from_str_radix(hex, 16) else { continue };
        let pid = std::fs::read_to_string(e.path().join("supervisor.pid"))
            .ok()
            .and_then(|p| p.trim().parse::<i32>().ok());
        // A directory without an owner yet may be a run that is starting: leave it a minute.
        let young = e
            .metadata()
            .and_then(|m| m.modified())
            .ok()
            .and_then(|t| t.elapsed().ok())
            .is_some_and(|age| age < std::time::Duration::from_secs(60));
        let alive = match pid {
            Some(p) => nix::sys::signal::kill(nix::unistd::Pid::from_raw(p), None).is_ok(),
            None => young,
        };
        if !alive {
            lasso_supervisor::launch::remove_run_files(run_id, &e.path());
            removed += 1;
        }
    }
    eprintln!("removed {removed} stale run(s)");
    Ok(())
}

fn main() -> ExitCode {
    lasso_core::transport::quiet_logs();
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Run { scenario, mode, json, spin_us, hold_ms, rt_spin_us, faults, record, sched } => {
            cli::run::run(scenario, *mode, *json, *spin_us, *hold_ms, *rt_spin_us, faults, record, sched)
        }
        Command::Agent { role, id } => cli::roles::run_role(role, cli::roles::Role::Agent(*id)),
        Command::Target { role } => cli::roles::run_role(role, cli::roles::Role::Target),
        Command::Fusion { role } => cli::roles::run_role(role, cli::roles::Role::Fusion),
        Command::Clean => clean(),
        Command::Rogue { role } => cli::roles::role_context(role).and_then(|(ctx, s)| {
            let lidar = s.sensing.mode == lasso_core::scenario::SensingMode::Lidar;
            lasso_supervisor::rogue::run_rogue(&ctx, s.n_agents(), lidar, 20)?;
            Ok(())
        }),
        Command::Bench {
            what: BenchWhat::Ipc,
            agents,
            samples,
            spin_us,
            rt_spin_us,
            rt_options,
            load,
            rt_seconds,
            json,
        } => {
            let table = rt_options.then_some((*load, *rt_seconds));
            cli::bench_ipc::bench_ipc(agents, *samples, *spin_us, *rt_spin_us, table, *json)
        }
        Command::Bench { what: BenchWhat::Guidance, agents, json, .. } => {
            cli::bench_guidance::run(agents, *json)
        }
        Command::BenchPeer { role, kind, id } => (|| {
            let run_id =
                u64::from_str_radix(&role.run_id, 16).with_context(|| format!("run id {}", role.run_id))?;
            let ctx = lasso_core::transport::RunContext::new(run_id, &role.run_dir)?;
            lasso_supervisor::bench_ipc::run_peer(
                &ctx,
                kind,
                *id,
                std::time::Duration::from_micros(role.spin_us),
            )?;
            Ok(())
        })(),
        Command::Sim { scenario, json, csv, record } => sim(scenario, *json, csv.as_ref(), record.as_ref()),
        Command::Campaign {
            kind: Some(CampaignKind::Faults),
            on_death,
            scenario,
            runs,
            seed,
            json,
            out,
            ..
        } => fault_campaign(scenario, *on_death, *runs, *seed, *json, out.as_ref()),
        Command::Campaign {
            kind: None,
            scenario,
            runs,
            seed,
            jobs,
            json,
            nees_csv,
            vary,
            random,
            out,
            format,
            ..
        } => campaign(
            scenario,
            *runs,
            *seed,
            *jobs,
            *json,
            nees_csv.as_ref(),
            vary,
            random,
            out.as_ref().map(|d| (d, *format)),
        ),
        Command::Report { file, out, format } => report(file, out.as_ref(), *format),
        Command::Export { file, csv, mcap } => export(file, csv.as_ref(), mcap.as_ref()),
        Command::Scenario { scenario, formation } => cli::scenario::print(scenario, formation),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            let bad_input = e.downcast_ref::<ScenarioError>().is_some()
                || e.downcast_ref::<lasso_supervisor::faults::KillSpecError>().is_some();
            if bad_input { ExitCode::from(2) } else { ExitCode::FAILURE }
        }
    }
}
