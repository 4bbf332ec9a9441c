//! `lasso report`: the thesis's figures from a recording.

use super::common::PlotFormat;
use anyhow::Context;
use std::path::PathBuf;

// The flags of `lasso report` (no doc comment: the subcommand's help is its variant's in main.rs).
#[derive(clap::Args, Debug)]
pub(crate) struct ReportArgs {
    /// The recording.
    pub(crate) file: PathBuf,
    /// Where the figures go (default: `<recording without extension>-report/`).
    #[arg(long, value_name = "DIR")]
    pub(crate) out: Option<PathBuf>,
    /// Image format.
    #[arg(long, value_enum, default_value_t = PlotFormat::Png)]
    pub(crate) format: PlotFormat,
}

/// Reads a recording; a torn tail or an unfinished run is said on stderr.
pub(crate) fn open_recording(file: &std::path::Path) -> anyhow::Result<lasso_lab::record::Recording> {
    let rec = lasso_lab::record::read(file).with_context(|| format!("reading {}", file.display()))?;
    if let Some(note) = rec.note() {
        eprintln!("note: {}: {note}", file.display());
    }
    Ok(rec)
}

pub(crate) fn report(
    file: &std::path::Path,
    out: Option<&PathBuf>,
    format: PlotFormat,
) -> anyhow::Result<()> {
    let rec = open_recording(file)?;
    let dir = out.cloned().unwrap_or_else(|| {
        let stem = file.file_stem().map_or("recording".into(), |s| s.to_string_lossy().to_string());
        file.with_file_name(format!("{stem}-report"))
    });
    let w = lasso_lab::report::write_report(&rec, &dir, format.into())?;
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
