//! `lasso export`: a recording as CSV (the `sim --csv` schema, extended) or as MCAP.

use super::report::open_recording;
use std::path::PathBuf;

// The flags of `lasso export` (no doc comment: the subcommand's help is its variant's in main.rs).
#[derive(clap::Args, Debug)]
pub(crate) struct ExportArgs {
    /// The recording.
    pub(crate) file: PathBuf,
    /// Directory for timeseries.csv.
    #[arg(long, value_name = "DIR")]
    pub(crate) csv: Option<PathBuf>,
    /// MCAP file to write.
    #[arg(long, value_name = "FILE")]
    pub(crate) mcap: Option<PathBuf>,
}

pub(crate) fn export(
    file: &std::path::Path,
    csv: Option<&PathBuf>,
    mcap: Option<&PathBuf>,
) -> anyhow::Result<()> {
    anyhow::ensure!(csv.is_some() || mcap.is_some(), "nothing to do: give --csv DIR and/or --mcap FILE");
    let rec = open_recording(file)?;
    if let Some(dir) = csv {
        let path = lasso_lab::export::write_csv(&rec, dir)?;
        eprintln!("wrote {}", path.display());
    }
    if let Some(path) = mcap {
        lasso_lab::export::write_mcap(&rec, path)?;
        eprintln!("wrote {}", path.display());
    }
    Ok(())
}
