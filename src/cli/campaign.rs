//! `lasso campaign`: Monte Carlo in-process runs of one scenario over many seeds, or
//! (`lasso campaign faults`) multi-process runs with one random kill each, or
//! (`lasso campaign delay`) real-time runs over hosts for each delay of a radio.

use super::common::{
    OnDeathArg, PlotFormat, ScenarioArgs, launch_options, load, process_cpu_s, progress_bar,
};
use anyhow::Context;
use std::path::PathBuf;

// The flags of `lasso campaign` (no doc comment: the subcommand's help is its variant's in main.rs).
#[derive(clap::Args, Debug)]
pub(crate) struct CampaignArgs {
    /// `faults`: multi-process lockstep runs, each with one random kill, compared with
    /// the run without it (restart: same trajectory hash; degrade: contact rate).
    /// `delay`: real-time runs over hosts, every link a radio, for each of `--delays-ms`.
    /// Without it: Monte Carlo in-process runs.
    pub(crate) kind: Option<CampaignKind>,
    /// `campaign faults`: the policy under test (`restart` or `degrade`).
    #[arg(long, value_enum, default_value_t = OnDeathArg::Restart)]
    pub(crate) on_death: OnDeathArg,
    #[command(flatten)]
    pub(crate) scenario: ScenarioArgs,
    /// Number of runs.
    #[arg(long, default_value_t = 50)]
    pub(crate) runs: usize,
    /// Campaign seed; run i gets a seed derived from it and i.
    #[arg(long, default_value_t = 1)]
    pub(crate) seed: u64,
    /// Worker threads (default: the number of cores).
    #[arg(long)]
    pub(crate) jobs: Option<usize>,
    /// Print the report as one JSON object on stdout.
    #[arg(long)]
    pub(crate) json: bool,
    /// Write the across-run average NEES per tick (t_s, nees_avg) to FILE as CSV.
    #[arg(long, value_name = "FILE")]
    pub(crate) nees_csv: Option<PathBuf>,
    /// Vary a key per run: `target.lateral_accel_mps2=uniform(-1,1)`,
    /// `target.heading_deg=normal(180,20)`. Repeatable.
    #[arg(long = "vary", value_name = "KEY=DIST")]
    pub(crate) vary: Vec<String>,
    #[command(flatten)]
    pub(crate) random: super::random_formation::RandomFormationArgs,
    /// Each run a random field of N static obstacles (issue 14) in place of the scenario's,
    /// in the corridor between the swarm and where it meets the target, never on the
    /// target's path, keyed by the run's seed (`core/src/obstacle_field.rs`).
    #[arg(long, value_name = "N")]
    pub(crate) obstacles: Option<usize>,
    /// The radius of the `--obstacles` discs, m.
    #[arg(long, value_name = "R", default_value_t = 2.0, requires = "obstacles")]
    pub(crate) obstacle_radius_m: f64,
    /// Write DIR/campaign.json (the report and every run: seed, draws, outcome, contact
    /// time) and DIR/campaign.png (outcomes, contact-time histogram with p5/p50/p95,
    /// outcome against the first varied key). Without it the campaign writes nothing.
    #[arg(long, value_name = "DIR")]
    pub(crate) out: Option<PathBuf>,
    /// Format of the campaign plot.
    #[arg(long, value_enum, default_value_t = PlotFormat::Png)]
    pub(crate) format: PlotFormat,
    /// `campaign delay`: the links' one-way delays, ms, comma-separated.
    #[arg(long, value_name = "D,…", value_delimiter = ',', default_value = "0,10,30,100,200,300")]
    pub(crate) delays_ms: Vec<f64>,
    /// `campaign delay`: real-time runs per delay (run i has the same seed at every delay).
    #[arg(long, value_name = "N", default_value_t = 3)]
    pub(crate) runs_per_delay: usize,
    /// `campaign delay`: every link also drops each tick-data frame with probability P.
    #[arg(long, value_name = "P", default_value_t = 0.0)]
    pub(crate) link_loss: f64,
    /// `campaign delay`: the placement over hosts, as `lasso run --hosts` takes it.
    #[arg(long, value_name = "PLACEMENT", default_value = "per-agent")]
    pub(crate) hosts: String,
    /// `campaign delay`: an agent whose commands stop holds the last this long, then flies
    /// straight, ms.
    #[arg(long, default_value_t = 500)]
    pub(crate) hold_ms: u64,
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub(crate) enum CampaignKind {
    /// One random kill per run against the unkilled run.
    Faults,
    /// Real-time runs over hosts, every link a radio, for each delay of `--delays-ms`:
    /// contact rate and contact time against the delay.
    Delay,
}

/// `lasso campaign [faults]`.
pub(crate) fn run(a: &CampaignArgs) -> anyhow::Result<()> {
    match a.kind {
        Some(CampaignKind::Faults) => {
            fault_campaign(&a.scenario, a.on_death, a.runs, a.seed, a.json, a.out.as_ref())
        }
        Some(CampaignKind::Delay) => delay_campaign(a),
        None => campaign(
            &a.scenario,
            a.runs,
            a.seed,
            a.jobs,
            a.json,
            a.nees_csv.as_ref(),
            &a.vary,
            &a.random,
            a.obstacles.map(|count| lasso_core::obstacle_field::RandomObstacles {
                count,
                radius_m: a.obstacle_radius_m,
            }),
            a.out.as_ref().map(|d| (d, a.format)),
        ),
    }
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
    random: &super::random_formation::RandomFormationArgs,
    obstacles: Option<lasso_core::obstacle_field::RandomObstacles>,
    out: Option<(&PathBuf, PlotFormat)>,
) -> anyhow::Result<()> {
    use lasso_lab::campaign::{report, run_campaign_varied, run_campaign_with};
    let vars = vary.iter().map(|v| lasso_lab::vary::Variation::parse(v)).collect::<Result<Vec<_>, _>>()?;
    let mut scenario = load(args)?;
    let random = random.spec()?;
    let jobs = jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let bar = progress_bar(runs, "{bar:40} {pos}/{len} runs, {elapsed} elapsed, eta {eta}");
    let started = std::time::Instant::now();
    let cpu_started = process_cpu_s();
    let progress = |done: usize| bar.set_position(done as u64);
    if let Some(o) = obstacles {
        o.check()?;
    }
    let results = match (random, obstacles) {
        (Some(r), _) => {
            let results = run_campaign_with(&scenario, seed, runs, jobs, &progress, &|s| {
                let made = r.draw(s, s.scenario.seed)?;
                obstacles.map_or(Ok(made.clone()), |o| o.draw(&made, s.scenario.seed))
            });
            scenario.scenario.name = format!(
                "{} {}..={} agents, jitter {} m",
                r.kind.name(),
                r.agents_min,
                r.agents_max,
                r.jitter_m
            );
            results
        }
        (None, Some(o)) => run_campaign_with(&scenario, seed, runs, jobs, &progress, &|s| {
            let made = lasso_lab::vary::apply(s, &vars, s.scenario.seed)?;
            o.draw(&made, s.scenario.seed)
        }),
        (None, None) => run_campaign_varied(&scenario, &vars, seed, runs, jobs, &progress),
    };
    if let Some(o) = obstacles {
        scenario.scenario.name =
            format!("{}, {} random obstacles of {} m", scenario.scenario.name, o.count, o.radius_m);
    }
    let (wall_s, cpu_s) = (started.elapsed().as_secs_f64(), process_cpu_s() - cpu_started);
    bar.finish_and_clear();
    let rep = report(&scenario, seed, &results);
    if let Some(path) = nees_csv {
        let mut text = String::from("t_s,nees_avg\n");
        for (t, v) in lasso_lab::campaign::nees_series(&scenario, &results) {
            text.push_str(&format!("{t},{v}\n"));
        }
        std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))?;
    }
    if let Some((dir, format)) = out {
        let files = lasso_lab::report::campaign::write(dir, format.into(), &rep, &results, &vars, vary)?;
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
    if let Some(c) = rep.min_obstacle_clearance_m {
        println!(
            "obstacles       {} obstacle collisions; smallest clearance kept {:.3} m (median of the runs' {:.3} m)",
            rep.obstacle_collisions, c[0], c[1]
        );
    }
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

/// `lasso campaign faults`: one random kill per multi-process lockstep run (issue 5).
fn fault_campaign(
    args: &ScenarioArgs,
    on_death: OnDeathArg,
    runs: usize,
    seed: u64,
    json: bool,
    out: Option<&PathBuf>,
) -> anyhow::Result<()> {
    use lasso_processes::faults::OnDeath;
    use lasso_processes::launch::{Mode, install_interrupt_handler};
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
    let rep =
        lasso_lab::fault_campaign::run_fault_campaign(&scenario, &opts, policy, runs, seed, &mut |i, r| {
            bar.set_position(i as u64 + 1);
            bar.set_message(format!("{} {} → {}", r.kill, r.phase, r.outcome));
        })?;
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

/// `lasso campaign delay`: real-time runs over hosts with every link a radio, one delay
/// after another (`lasso_lab::delay_campaign`, module docs).
fn delay_campaign(a: &CampaignArgs) -> anyhow::Result<()> {
    use lasso_processes::faults::{FaultPlan, KillSpecError, check_hosts};
    use lasso_processes::launch::{Mode, install_interrupt_handler};
    let scenario = load(&a.scenario)?;
    scenario.check_process_limit()?;
    let placement = lasso_processes::hosts::Placement::parse(&a.hosts, scenario.n_agents())?;
    if placement.hosts < 2 {
        return Err(KillSpecError {
            spec: format!("--hosts {}", a.hosts),
            why: "the radio is the links': give two hosts or more".into(),
        }
        .into());
    }
    if a.delays_ms.is_empty() || a.runs_per_delay == 0 {
        return Err(KillSpecError {
            spec: "--delays-ms, --runs-per-delay".into(),
            why: "at least one delay and one run".into(),
        }
        .into());
    }
    for &d in &a.delays_ms {
        let plan = FaultPlan { link_delay_ms: d, link_loss: a.link_loss, ..FaultPlan::default() };
        check_hosts(&plan, Some(&placement), true, &scenario)?;
    }
    install_interrupt_handler();
    let mut opts =
        launch_options(Mode::RealTime { hold_ms: a.hold_ms, spin_us: 1000 }, 50, Default::default())?;
    opts.hosts = Some(placement);
    let plan = lasso_lab::delay_campaign::DelayPlan {
        delays_ms: a.delays_ms.clone(),
        runs_per_delay: a.runs_per_delay,
        link_loss: a.link_loss,
        seed: a.seed,
        placement: a.hosts.clone(),
        scenario_file: a.scenario.scenario.as_ref().map(|p| p.display().to_string()),
        set: a.scenario.set.clone(),
        hold_ms: a.hold_ms,
    };
    let total = plan.delays_ms.len() * plan.runs_per_delay;
    let bar = progress_bar(total, "{bar:40} {pos}/{len} runs, {elapsed}, eta {eta} {msg}");
    let started = std::time::Instant::now();
    let rep =
        lasso_lab::delay_campaign::run_delay_campaign(&scenario, &opts, &plan, &mut |done, total, r| {
            bar.set_position(done as u64);
            let t = r.t_contact_s.map_or(String::new(), |t| format!(" at {t:.2} s"));
            bar.set_message(format!("D = {} ms → {}{t}", r.delay_ms, r.outcome));
            if bar.is_hidden() {
                eprintln!("run {done}/{total}: D = {} ms, seed {} → {}{t}", r.delay_ms, r.seed, r.outcome);
            }
        });
    bar.finish_and_clear();
    if let Some(dir) = &a.out {
        for f in lasso_lab::delay_campaign::write(dir, a.format.into(), &rep)? {
            eprintln!("wrote {}", f.display());
        }
    }
    if a.json {
        println!("{}", serde_json::to_string(&rep)?);
        return Ok(());
    }
    let loss = if rep.link_loss > 0.0 { format!(", loss {}", rep.link_loss) } else { String::new() };
    println!(
        "scenario        {} over {} hosts ({}), real time{loss}; {} runs per delay, campaign seed {}, {:.0} s",
        rep.scenario,
        rep.hosts,
        rep.placement,
        rep.runs_per_delay,
        rep.campaign_seed,
        started.elapsed().as_secs_f64()
    );
    println!(
        "sim             {}{}",
        rep.sim_outcome,
        rep.sim_t_contact_s.map_or(String::new(), |t| format!(" at {t:.2} s"))
    );
    println!(
        "  {:>8}  {:>12}  {:>28}  {:>16}  outcomes",
        "delay ms", "contact rate", "contact time mean (min–max) s", "worst p99 ms"
    );
    let f = |v: Option<f64>, scale: f64| v.map_or("—".to_string(), |v| format!("{:.2}", v * scale));
    for r in &rep.rows {
        let outcomes: Vec<String> = r.outcomes.iter().map(|(k, v)| format!("{k} {v}")).collect();
        println!(
            "  {:>8}  {:>12}  {:>28}  {:>16}  {}",
            r.delay_ms,
            format!("{}/{} ({:.0} %)", r.contacts, r.runs, 100.0 * r.contact_rate),
            format!(
                "{} ({}–{})",
                f(r.t_contact_mean_s, 1.0),
                f(r.t_contact_min_s, 1.0),
                f(r.t_contact_max_s, 1.0)
            ),
            f(r.worst_agent_p99_us, 1e-3),
            outcomes.join(", ")
        );
    }
    for r in rep.results.iter().filter(|r| r.error.is_some()) {
        println!("  error at D = {} ms, run {}: {}", r.delay_ms, r.run, r.error.as_deref().unwrap_or(""));
    }
    if rep.interrupted {
        println!("interrupted: the table has the runs done so far");
    }
    Ok(())
}
