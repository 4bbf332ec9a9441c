//! What several subcommands share: where the scenario comes from, the fault policy and the
//! plot format of the command line, the options of a multi-process run launched by this
//! binary, the human summary of a run, progress bars and the process's CPU clock.

use anyhow::Context;
use lasso_core::scenario::{Scenario, ScenarioError};
use lasso_world::RunSummary;
use std::path::PathBuf;

/// Where the scenario comes from.
#[derive(clap::Args, Debug, Clone)]
pub(crate) struct ScenarioArgs {
    /// Scenario file (TOML). Without it, the built-in thesis scenario (its chapter 4.1).
    #[arg(long, value_name = "FILE")]
    pub(crate) scenario: Option<PathBuf>,
    /// Override one key, e.g. `--set guidance.k_cone=2` or `--set agents.2.speed_mps=12`
    /// (agents 1-based). Repeatable; applied in order after the file.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub(crate) set: Vec<String>,
}

pub(crate) fn load(args: &ScenarioArgs) -> Result<Scenario, ScenarioError> {
    Scenario::load(args.scenario.as_deref(), &args.set)
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub(crate) enum OnDeathArg {
    /// Respawn; resume from the last published state.
    Restart,
    /// Drop a dead agent and re-plan with the survivors.
    Degrade,
    /// End the run with outcome `aborted`.
    Abort,
}

impl From<OnDeathArg> for lasso_processes::faults::OnDeath {
    fn from(a: OnDeathArg) -> Self {
        use lasso_processes::faults::OnDeath;
        match a {
            OnDeathArg::Restart => OnDeath::Restart,
            OnDeathArg::Degrade => OnDeath::Degrade,
            OnDeathArg::Abort => OnDeath::Abort,
        }
    }
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub(crate) enum PlotFormat {
    /// Raster images.
    Png,
    /// Vector images.
    Svg,
}

impl From<PlotFormat> for lasso_lab::report::Format {
    fn from(f: PlotFormat) -> Self {
        match f {
            PlotFormat::Png => Self::Png,
            PlotFormat::Svg => Self::Svg,
        }
    }
}

/// The options of a multi-process run launched by this binary.
pub(crate) fn launch_options(
    mode: lasso_processes::launch::Mode,
    spin_us: u64,
    faults: lasso_processes::faults::FaultPlan,
) -> anyhow::Result<lasso_processes::launch::LaunchOptions> {
    Ok(lasso_processes::launch::LaunchOptions {
        mode,
        spin: std::time::Duration::from_micros(spin_us),
        exe: std::env::current_exe().context("locating the lasso binary")?,
        patience: std::time::Duration::from_secs(20),
        rogue: false,
        faults,
        sched: Default::default(),
        hosts: None,
    })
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
    if let Some(c) = s.min_obstacle_clearance_m {
        println!(
            "obstacles       {c:.3} m the smallest clearance (agents and chain links to the discs' edges)"
        );
    }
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

/// A progress bar of `len` runs on a terminal; hidden when stderr is a pipe or a file.
pub(crate) fn progress_bar(len: usize, template: &str) -> indicatif::ProgressBar {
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

/// CPU time of this process so far (every thread), s; 0 if the clock cannot be read.
pub(crate) fn process_cpu_s() -> f64 {
    nix::time::clock_gettime(nix::time::ClockId::CLOCK_PROCESS_CPUTIME_ID)
        .map_or(0.0, |t| t.tv_sec() as f64 + 1e-9 * t.tv_nsec() as f64)
}
