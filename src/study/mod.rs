//! A study: every variant of a design (its sweep, or its own list) over one or more weighted
//! cycles, in batches, with resume, shards and merge, then the Pareto front and its reports.
//!
//! Output folder:
//! - `results.csv`: one row per variant and cycle (the `Outcome` columns, then `fuel_corr_g`,
//!   `calibrated`, `calib_iterations`, then one column per swept parameter that has none among
//!   those, named by its key), sorted by variant index; with several cycles each variant
//!   also has a row whose cycle is `weighted` (see [`weighted_outcome`]);
//! - `pareto.csv`: the front's rows (same columns), `pareto.svg` and `pareto.png`;
//! - with `format` Parquet (or both), `results.parquet` and `pareto.parquet` (the same columns,
//!   typed: `crate::columns`) instead of (or beside) the two CSV files;
//! - `report.html`: the front over all results and the front's table, one offline page;
//! - `summary.json`: counts, backend, timings, the best variant per objective.
//!
//! While a run is under way the folder holds `results.partial.csv` (the header, then each
//! finished batch appended and synced to disk) and `progress.json` (written atomically after each
//! append: how many batches and bytes of the partial file are complete). `resume` truncates the
//! partial file to the recorded length (a batch appended but not recorded is dropped and run
//! again) and goes on with the next batch, so no row is lost or doubled. The finished outputs are
//! written atomically from the partial file; then both run files are removed. A Parquet study
//! also writes results.parquet as its batches are recorded, row group by row group (a resumed
//! run starts it again from the recorded rows), renamed into place at the end.
//!
//! The report reads the partial file as a stream: results.csv is written as the rows pass, and
//! what stays in memory is each row's objective values and standing (a few tens of bytes) and
//! the rows the reports show (the front, the sampled cloud of report.html, the best variants).
//! A merge, and a partial file whose rows are out of variant order, hold the table in memory.
//!
//! Each row of the partial file ends with a checksum of its fields, checked when the file is
//! read back. The folder is locked for the run (`crate::outdir`); a finished run is not
//! replaced without `force`, and summary.json records the study's fingerprint and each
//! output's hash, which [`merge`] checks.
//!
//! Shards: shard k of n runs a contiguous index range of the study's variants (total = all
//! variants, or the first `limit`), balanced over the variants that pass the constraints
//! ([`Shard::balanced_range`]; an even index split above [`BALANCE_MAX`] variants). [`merge`] joins shard folders
//! into outputs byte-identical (results.csv, pareto.csv, the plots) to one unsharded run.

use std::collections::BTreeMap;
use std::fs::OpenOptions;
use std::io::{Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::columns::Format;
use crate::config::Kind;
use crate::cycle::Cycle;
use crate::design::Design;
use crate::error::{Error, Result};
use crate::params::Params;
use crate::pareto::{self, Objective, Sense};
use crate::plot;
use crate::procedure::{self, WltpFigures};
use crate::report;
use crate::results::{self, Outcome};
use crate::run::RunEnd;
use crate::simulator::Simulator;
use crate::sweep::{self, Calibrate, VariantSet};

mod checkpoint;
mod cycles;
mod html;
mod merge;
mod run;
mod shard;
mod summary;
mod table;

pub use crate::calibrate::*;
use checkpoint::*;
pub use checkpoint::{open_for_file, open_for_rows, OUTPUTS, STUDY_FILES, SUMMARY};
pub use cycles::*;
pub use merge::*;
pub use run::*;
pub use shard::*;
pub use summary::*;
pub use table::*;

/// The cycle name of the weighted combination rows.
pub const WEIGHTED: &str = "weighted";
pub const PARTIAL: &str = "results.partial.csv";
pub const PROGRESS: &str = "progress.json";

/// The simulator a study calls: every variant of the slice over one cycle, results in order.
pub type Simulate<'a> = dyn FnMut(&[Params], &Cycle) -> Result<Vec<RunEnd>> + 'a;
