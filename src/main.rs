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
struct ScenarioArgs {
    /// Scenario file (TOML). Without it, the built-in thesis scenario (its chapter 4.1).
    #[arg(long, value_name = "FILE")]
    scenario: Option<PathBuf>,
    /// Override one key, e.g. `--set guidance.k_cone=2` or `--set agents.2.speed_mps=12`
    /// (agents 1-based). Repeatable; applied in order after the file.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
}

#[derive(Subcommand, Debug)]
enum Command {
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
    },
    /// Print a scenario (the built-in one by default) as TOML, all keys with their values.
    Scenario {
        #[command(flatten)]
        scenario: ScenarioArgs,
    },
}

fn load(args: &ScenarioArgs) -> Result<Scenario, ScenarioError> {
    Scenario::load(args.scenario.as_deref(), &args.set)
}

fn print_human(s: &RunSummary) {
    println!("scenario        {} (seed {})", s.scenario, s.seed);
    match (s.t_contact_s, s.contact_agent) {
        (Some(t), Some(a)) => println!(
            "outcome         contact at {t:.2} s by agent {a} ({}; target {})",
            if s.contact_by_end_agent == Some(true) {
                "an end agent"
            } else {
                "not an end agent"
            },
            if s.target_caged_at_contact == Some(true) {
                "caged"
            } else {
                "not caged"
            }
        ),
        _ => println!(
            "outcome         {} at {:.2} s{}",
            s.outcome,
            s.t_end_s,
            s.outcome_detail
                .as_deref()
                .map(|d| format!(" ({d})"))
                .unwrap_or_default()
        ),
    }
    let fmt_y = |y: Option<f64>| y.map_or("undefined".to_string(), |y| format!("{y:.3} m²"));
    println!(
        "y_X             {} → {}",
        fmt_y(s.y_x_initial),
        fmt_y(s.y_x_final)
    );
    println!("open end        {:.2}° at the end", s.open_end_final_deg);
    println!(
        "link drift      {:.4} m (largest, chain, while caging)",
        s.max_link_drift_m
    );
    println!(
        "max accel       {:.3} m/s²; limit hits {}; degenerate steps {}",
        s.max_accel_mps2, s.limit_hits, s.degenerate_steps
    );
    println!("steps           {} in {:.3} s wall", s.steps, s.wall_s);
    println!("trajectory hash {}", s.trajectory_hash);
}

fn sim(args: &ScenarioArgs, json: bool, csv: Option<&PathBuf>) -> anyhow::Result<()> {
    let scenario = load(args)?;
    let engine = Engine::new(&scenario, 0);
    let summary = match csv {
        None => engine.run(|_| {}),
        Some(dir) => {
            std::fs::create_dir_all(dir)
                .with_context(|| format!("cannot create {}", dir.display()))?;
            let path = dir.join("timeseries.csv");
            let file = std::fs::File::create(&path)
                .with_context(|| format!("cannot create {}", path.display()))?;
            let mut w = CsvWriter::new(std::io::BufWriter::new(file), scenario.n_agents())?;
            let mut err = None;
            let summary = engine.run(|r| {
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
    if json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        print_human(&summary);
    }
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Sim {
            scenario,
            json,
            csv,
        } => sim(scenario, *json, csv.as_ref()),
        Command::Scenario { scenario } => {
            load(scenario).map_err(anyhow::Error::from).and_then(|s| {
                print!("{}", toml::to_string(&s)?);
                Ok(())
            })
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            if e.downcast_ref::<ScenarioError>().is_some() {
                ExitCode::from(2)
            } else {
                ExitCode::FAILURE
            }
        }
    }
}
