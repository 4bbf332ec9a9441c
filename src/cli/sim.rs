//! `lasso sim`: one engagement in this process, with its time histories (`--csv`) and its
//! recording (`--record`) if asked, and its summary.

use super::common::{ScenarioArgs, load, print_human};
use anyhow::Context;
use lasso_lab::csv::CsvWriter;
use lasso_world::Engine;
use std::io::Write;
use std::path::PathBuf;

// The flags of `lasso sim` (no doc comment: the subcommand's help is its variant's in main.rs).
#[derive(clap::Args, Debug)]
pub(crate) struct SimArgs {
    #[command(flatten)]
    pub(crate) scenario: ScenarioArgs,
    /// Print exactly one JSON object on stdout (everything else goes to stderr).
    #[arg(long)]
    pub(crate) json: bool,
    /// Write the time histories (the thesis's figures 9–17) to DIR/timeseries.csv.
    #[arg(long, value_name = "DIR")]
    pub(crate) csv: Option<PathBuf>,
    /// Record the run (flight recorder) to FILE; read it with `lasso report`/`export`.
    #[arg(long, value_name = "FILE")]
    pub(crate) record: Option<PathBuf>,
}

pub(crate) fn sim(
    args: &ScenarioArgs,
    json: bool,
    csv: Option<&PathBuf>,
    record: Option<&PathBuf>,
) -> anyhow::Result<()> {
    use lasso_lab::record::Recorder;
    let scenario = load(args)?;
    let engine = Engine::new(&scenario, 0);
    let mut recorder = match record {
        Some(p) => Some(
            Recorder::create(p, &scenario, "sim", 0)
                .with_context(|| format!("recording to {}", p.display()))?,
        ),
        None => None,
    };
    let mut rec_tick = |r: &lasso_world::TickRecord<'_>| {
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
            let tracked = lasso_lab::csv::tracked_obstacles(&scenario);
            let margin = scenario.guidance.obstacle_margin_m;
            let mut w =
                CsvWriter::with_tracks(std::io::BufWriter::new(file), scenario.n_agents(), &tracked, margin)?;
            // Fusion's obstacle tracks, one row per track and tick, with lidar and obstacles.
            let tracks_path = dir.join("tracks.csv");
            let mut tracks_out = if tracked.is_empty() {
                None
            } else {
                let f = std::fs::File::create(&tracks_path)
                    .with_context(|| format!("cannot create {}", tracks_path.display()))?;
                let mut b = std::io::BufWriter::new(f);
                writeln!(b, "{}", lasso_lab::csv::TRACKS_HEADER)?;
                Some(b)
            };
            let mut err = None;
            let summary = engine.run(|r| {
                rec_tick(r);
                if err.is_none() {
                    err = w.row(r).err();
                }
                if let (None, Some(b)) = (&err, tracks_out.as_mut()) {
                    err = lasso_lab::csv::track_rows(r, &tracked)
                        .iter()
                        .try_for_each(|l| writeln!(b, "{l}"))
                        .err();
                }
            });
            w.finish()?;
            if let Some(mut b) = tracks_out {
                b.flush()?;
                eprintln!("wrote {}", tracks_path.display());
            }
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
