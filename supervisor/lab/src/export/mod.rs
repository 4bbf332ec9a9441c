//! `lasso export`: a recording as CSV (the `sim --csv` schema, extended) or as MCAP with
//! JSON channels (which Foxglove and other MCAP readers open).

mod csv;
pub mod mcap;

pub use self::csv::{extended_header, write_csv};
pub use self::mcap::write_mcap;

/// Why an export failed.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// The recording's scenario does not parse.
    #[error("the recording's scenario: {0}")]
    Scenario(#[from] lasso_core::scenario::ScenarioError),
    /// Writing failed.
    #[error("writing {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// The MCAP writer failed.
    #[error("writing {path}: {message}")]
    Mcap {
        /// The file.
        path: String,
        /// What the writer said.
        message: String,
    },
}
