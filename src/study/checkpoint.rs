//! The checkpoint/resume protocol of a run: results.partial.csv (the header, then each finished
//! batch appended and synced, every row with its checksum) and progress.json (written atomically
//! after each append), the fingerprints that tie them to one study, and the refusals that keep a
//! finished or foreign run from being mixed with this one.

use super::*;

#[derive(Serialize, Deserialize)]
pub(super) struct Progress {
    pub(super) fingerprint: String,
    pub(super) batches_total: usize,
    pub(super) batches_done: usize,
    pub(super) partial_bytes: u64,
    pub(super) rows: usize,
    /// The backends (and adapters) that simulated the recorded batches, in order of first use.
    #[serde(default)]
    pub(super) backends: Vec<String>,
    #[serde(default)]
    pub(super) adapters: Vec<String>,
}

/// FNV-1a, 64 bits, as hex.
pub(super) fn fnv(text: &str) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in text.bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    format!("{h:016x}")
}

/// The fingerprint of a study: its design (parameters, sweep, maps, procedure and its d_n,
/// controller with the DP's grid and target), cycles and weights, `limit`, objectives and the
/// code version; the same for every shard of it. Every option that changes a row is in it, so
/// that no resume, "already finished" or merge can mix rows of two studies.
pub(super) fn study_fingerprint(
    design: &Design,
    cycles: &[StudyCycle],
    limit: Option<usize>,
    objectives: &[Objective],
) -> String {
    let mut s = format!(
        "{}|{:?}|{:?}|{:?}|{:?}|{:?}|",
        design.name, design.base, design.sweep, design.variants, design.powertrain, limit,
    );
    s.push_str(&format!("{:?}|{}|", design.settings, design.s_price));
    s.push_str(&format!(
        "{}|{:?}|",
        env!("CARGO_PKG_VERSION"),
        ControllerInfo::of(design)
    ));
    for o in objectives {
        s.push_str(&o.spec());
    }
    for c in cycles {
        s.push_str(&format!(
            "|{}:{}:{:?}:{:?}:{:?}:{:?}",
            c.cycle.name, c.weight, c.cycle.time_s, c.cycle.speed_mps, c.cycle.grade, c.cycle.phase
        ));
    }
    fnv(&s)
}

/// The fingerprint of one run of a study: the study's, its shard and its batch size (what the
/// recorded batches of an unfinished run depend on).
pub(super) fn run_fingerprint(study: &str, opts: &StudyOptions) -> String {
    fnv(&format!("{study}|{}|{}", opts.shard, opts.batch_size))
}

/// FNV-1a of a file's bytes, as hex.
pub(super) fn file_hash(path: &Path) -> Result<String> {
    if !std::fs::metadata(path).is_ok_and(|m| m.is_file()) {
        return Err(Error::input(path, "is missing or not a regular file"));
    }
    let cannot = |e: std::io::Error| Error::input(path, format!("cannot read: {e}"));
    // Read in blocks: a results file of a million rows is half a gigabyte.
    let mut f = std::fs::File::open(path).map_err(cannot)?;
    let mut buf = vec![0u8; 1 << 16];
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    loop {
        let n = std::io::Read::read(&mut f, &mut buf).map_err(cannot)?;
        if n == 0 {
            break;
        }
        for &b in &buf[..n] {
            h ^= b as u64;
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    Ok(format!("{h:016x}"))
}

/// The finished outputs a study can have (its tables as CSV, Parquet or both); those a run
/// writes are recorded with their hashes in summary.json.
pub const OUTPUTS: [&str; 7] = [
    "results.csv",
    "pareto.csv",
    "results.parquet",
    "pareto.parquet",
    "pareto.svg",
    "pareto.png",
    "report.html",
];
/// summary.json, written last.
pub const SUMMARY: &str = "summary.json";

/// The last column of results.partial.csv: FNV-1a of the row's other fields.
pub(super) const CHECKSUM_COL: &str = "row_checksum";

pub(super) fn row_checksum<'a>(fields: impl Iterator<Item = &'a str>) -> String {
    let mut text = String::new();
    for f in fields {
        text.push_str(f);
        text.push('\u{1f}');
    }
    fnv(&text)
}

/// Rows of results.csv (no header) with their checksum appended as a last field.
pub(super) fn with_checksums(bytes: &[u8]) -> Result<Vec<u8>> {
    let fmt = |e: csv::Error| Error::Internal(format!("cannot format a results row: {e}"));
    let mut r = csv::ReaderBuilder::new()
        .has_headers(false)
        .from_reader(bytes);
    let mut w = csv::WriterBuilder::new().from_writer(Vec::new());
    for rec in r.records() {
        let mut rec = rec.map_err(fmt)?;
        let sum = row_checksum(rec.iter());
        rec.push_field(&sum);
        w.write_record(&rec).map_err(fmt)?;
    }
    w.into_inner()
        .map_err(|e| Error::Internal(format!("cannot format a results row: {e}")))
}

/// A CSV reader of results.partial.csv.
pub(super) fn partial_reader(path: &Path) -> Result<csv::Reader<std::fs::File>> {
    csv::ReaderBuilder::new()
        .from_path(path)
        .map_err(|e| Error::input(path, format!("cannot read: {e}")))
}

/// The partial file's header ends with the checksum column.
pub(super) fn check_partial_header(path: &Path, header: &csv::StringRecord) -> Result<()> {
    if header.iter().next_back() != Some(CHECKSUM_COL) {
        return Err(Error::input(
            path,
            format!("has no {CHECKSUM_COL} column: it was not written by this run; remove it and {PROGRESS} to start over"),
        ));
    }
    Ok(())
}

/// Data row `k` of the partial file has its `n` fields and their checksum.
pub(super) fn check_partial_row(
    path: &Path,
    k: usize,
    n: usize,
    row: &csv::StringRecord,
) -> Result<()> {
    let ok = row.len() == n + 1 && row.get(n) == Some(row_checksum(row.iter().take(n)).as_str());
    if !ok {
        return Err(Error::input(
            path,
            format!(
                "data row {} (line {}) fails its checksum: the file was changed after this run wrote it; restore it, or remove it and {PROGRESS} to start over",
                k + 1,
                k + 2
            ),
        ));
    }
    Ok(())
}

/// The partial file holds another number of rows than progress.json records.
pub(super) fn recorded_rows_mismatch(path: &Path, found: usize, recorded: usize) -> Error {
    Error::input(
        path,
        format!(
            "holds {found} rows where {recorded} were recorded: remove it and {PROGRESS} to start over"
        ),
    )
}

/// results.partial.csv as results.csv's table: every row's checksum checked, then dropped.
pub(super) fn read_partial(path: &Path) -> Result<Table> {
    let mut t = Table::read(path)?;
    check_partial_header(path, &t.header)?;
    let n = t.header.len() - 1;
    t.header.truncate(n);
    for (k, row) in t.rows.iter_mut().enumerate() {
        check_partial_row(path, k, n, row)?;
        row.truncate(n);
    }
    Ok(t)
}

/// A finished study in `dir` with this fingerprint, shard and range, if there is one.
pub(super) fn finished_same(
    dir: &Path,
    fp: &str,
    shard: Shard,
    range: &std::ops::Range<usize>,
) -> Option<Summary> {
    intact_summary(dir).filter(|s| {
        s.fingerprint == fp && s.shard == shard.to_string() && s.range == [range.start, range.end]
    })
}

pub(super) fn io_err(path: &Path) -> impl Fn(std::io::Error) -> Error + '_ {
    move |e| Error::output(path, e.to_string())
}

/// results.parquet as a run writes it: each recorded batch's rows go to the file in chunks of
/// `columns::WRITE_CHUNK_ROWS` and row groups of `columns::ROW_GROUP_ROWS`, so that it holds at
/// most a chunk and a row group however many rows the study has (renamed into place by the
/// report, `RunParquet::finish`).
pub(super) struct RunParquet {
    sink: crate::columns::ParquetSink,
    chunk: Vec<csv::StringRecord>,
}

impl RunParquet {
    fn create(path: &Path, header: &csv::StringRecord) -> Result<RunParquet> {
        let kinds = crate::columns::kinds_for(header, &result_kinds());
        let sink = crate::columns::ParquetSink::create(
            path,
            header,
            &kinds,
            crate::columns::ROW_GROUP_ROWS,
        )?;
        Ok(RunParquet {
            sink,
            chunk: Vec::with_capacity(crate::columns::WRITE_CHUNK_ROWS),
        })
    }

    pub(super) fn push(&mut self, row: csv::StringRecord) -> Result<()> {
        self.chunk.push(row);
        if self.chunk.len() == crate::columns::WRITE_CHUNK_ROWS {
            self.sink.push(self.chunk.iter())?;
            self.chunk.clear();
        }
        Ok(())
    }

    /// The last rows, the footer, and the file renamed into place.
    pub(super) fn finish(mut self) -> Result<()> {
        self.sink.push(self.chunk.iter())?;
        self.sink.finish()?;
        Ok(())
    }
}

/// An open run in the output folder: its lock, its partial file (positioned after the last
/// recorded batch), its progress record and, for a Parquet study, results.parquet as it grows.
pub(super) struct Checkpoint {
    _lock: crate::outdir::Lock,
    partial: PathBuf,
    progress_path: PathBuf,
    pub(super) state: Progress,
    file: Option<std::fs::File>,
    parquet: Option<Box<RunParquet>>,
    /// Batches recorded before this run (resumed).
    pub(super) resumed: usize,
}

/// What opening the output folder found.
pub(super) enum Opened {
    /// `resume` of a run that is already finished: its report.
    Finished(Box<StudyReport>),
    Run(Checkpoint),
}

impl Checkpoint {
    /// Opens `opts.out` for a run of the study `study_fp` over `range` in `n_batches` batches:
    /// refuses a finished run (unless `force`, or `resume` of this very run) and an unfinished
    /// one (unless `resume` of the same run, or `force`), else creates the partial file with
    /// `header` (results.csv's header line) or goes on after its last recorded batch.
    pub(super) fn open(
        opts: &StudyOptions,
        study_fp: &str,
        range: &std::ops::Range<usize>,
        n_batches: usize,
        header: &dyn Fn() -> Result<Vec<u8>>,
    ) -> Result<Opened> {
        if opts.resume && opts.force {
            return Err(Error::Usage(
                "--resume continues a run, --force starts it over: give one of them".into(),
            ));
        }
        let lock = crate::outdir::open(&opts.out)?;
        let partial = opts.out.join(PARTIAL);
        let progress_path = opts.out.join(PROGRESS);
        let fp = run_fingerprint(study_fp, opts);
        complete_cleanup(&opts.out)?;

        if let Some(done) = Self::refuse_finished(opts, study_fp, range, &progress_path)? {
            return Ok(done);
        }
        if opts.force {
            Self::start_over(opts)?;
        }

        let mut state = if progress_path.exists() {
            Self::resume_state(opts, &partial, &progress_path, &fp, n_batches, header)?
        } else {
            Self::begin_partial(&partial, &progress_path, fp, n_batches, header)?
        };
        Self::note_backend(opts, &mut state);
        let mut file = OpenOptions::new()
            .write(true)
            .open(&partial)
            .map_err(io_err(&partial))?;
        // Drop whatever a killed run appended after its last recorded batch.
        file.set_len(state.partial_bytes)
            .map_err(io_err(&partial))?;
        file.seek(SeekFrom::End(0)).map_err(io_err(&partial))?;
        let resumed = state.batches_done;
        let parquet = Self::resumed_parquet(opts, &partial, &state, header)?;
        Ok(Opened::Run(Checkpoint {
            _lock: lock,
            partial,
            progress_path,
            state,
            file: Some(file),
            parquet,
            resumed,
        }))
    }

    /// Refuses the outputs of a finished run in `opts.out` (without `force`), except that
    /// `resume` of this very run returns its report.
    fn refuse_finished(
        opts: &StudyOptions,
        study_fp: &str,
        range: &std::ops::Range<usize>,
        progress_path: &Path,
    ) -> Result<Option<Opened>> {
        let finished: Vec<&str> = OUTPUTS
            .iter()
            .chain([&SUMMARY])
            .copied()
            .filter(|f| opts.out.join(f).exists())
            .collect();
        if !progress_path.exists() && !finished.is_empty() && !opts.force {
            if opts.resume {
                if let Some(summary) = finished_same(&opts.out, study_fp, opts.shard, range) {
                    let text = format!(
                    "{}: this run is already finished (same study fingerprint {study_fp}, shard {}): nothing to do, its outputs are kept\n",
                    opts.out.display(),
                    opts.shard
                );
                    return Ok(Some(Opened::Finished(Box::new(StudyReport {
                        summary,
                        text,
                    }))));
                }
            }
            return Err(Error::Usage(format!(
            "{} holds the outputs of a finished run ({}){}: add --force to replace them, or choose another output folder",
            opts.out.display(),
            finished.join(", "),
            if opts.resume {
                " of another study, shard or fingerprint, or changed since"
            } else {
                ""
            }
        )));
        }
        Ok(None)
    }

    /// `force`: removes an earlier run's outputs and run files (an unfinished run's only with
    /// `discard_unfinished`).
    fn start_over(opts: &StudyOptions) -> Result<()> {
        refuse_unfinished(&opts.out, opts.discard_unfinished, "--force")?;
        // Start over: nothing of an earlier run stays beside this one's files (summary.json
        // first, so that a kill here never leaves a summary beside files it does not record).
        for f in [&SUMMARY]
            .into_iter()
            .chain(OUTPUTS.iter())
            .chain([&PARTIAL, &PROGRESS])
        {
            let path = opts.out.join(f);
            if path.exists() {
                std::fs::remove_file(&path).map_err(io_err(&path))?;
            }
        }
        Ok(())
    }

    /// The progress record of the unfinished run to resume, checked against this run and its
    /// partial file (refused without `resume`).
    fn resume_state(
        opts: &StudyOptions,
        partial: &Path,
        progress_path: &Path,
        fp: &str,
        n_batches: usize,
        header: &dyn Fn() -> Result<Vec<u8>>,
    ) -> Result<Progress> {
        if !opts.resume {
            return Err(Error::Usage(format!(
                "{} holds an unfinished run ({PROGRESS}): add --resume to continue it, or --force --discard-unfinished to start over (or choose another output folder)",
                opts.out.display()
            )));
        }
        let bytes = crate::input::read_capped(progress_path, crate::input::MAX_RECORD_BYTES)
            .map_err(|e| Error::input(progress_path, format!("cannot read: {e}")))?;
        let pr: Progress = serde_json::from_slice(&bytes)
            .map_err(|e| Error::input(progress_path, format!("not a progress record: {e}")))?;
        if pr.fingerprint != fp
            || pr.batches_total != n_batches
            || pr.batches_done > pr.batches_total
        {
            return Err(Error::input(
                progress_path,
                "belongs to a different study (design, cycles, controller, procedure, shard, limit, objectives, batch size or hevsweep version changed): continue it with its own command, or start over with --force --discard-unfinished, or use another output folder",
            ));
        }
        // Before anything is simulated: the recorded rows have this run's columns and
        // every checksum holds.
        if partial.exists() {
            check_recorded(partial, &pr, &header()?)?;
        }
        let len = std::fs::metadata(partial)
            .map_err(|e| {
                Error::input(
                    partial,
                    format!(
                        "cannot resume: {e}: the recorded batches are gone; start over with --force --discard-unfinished (or use another output folder)"
                    ),
                )
            })?
            .len();
        if len < pr.partial_bytes {
            return Err(Error::input(
                partial,
                format!(
                    "is shorter ({len} bytes) than its progress record ({} bytes): start over with --force --discard-unfinished",
                    pr.partial_bytes
                ),
            ));
        }
        Ok(pr)
    }

    /// A new run: the partial file with `header` and its checksum column, synced, and its
    /// first progress record.
    fn begin_partial(
        partial: &Path,
        progress_path: &Path,
        fp: String,
        n_batches: usize,
        header: &dyn Fn() -> Result<Vec<u8>>,
    ) -> Result<Progress> {
        let mut header = header()?;
        header.pop();
        header.extend_from_slice(format!(",{CHECKSUM_COL}\n").as_bytes());
        let mut f = std::fs::File::create(partial).map_err(io_err(partial))?;
        f.write_all(&header).map_err(io_err(partial))?;
        f.sync_all().map_err(io_err(partial))?;
        let pr = Progress {
            fingerprint: fp,
            batches_total: n_batches,
            batches_done: 0,
            partial_bytes: header.len() as u64,
            rows: 0,
            backends: Vec::new(),
            adapters: Vec::new(),
        };
        write_progress(progress_path, &pr)?;
        Ok(pr)
    }

    /// Adds this run's backend and adapter to the record (a warning when the backend changes).
    fn note_backend(opts: &StudyOptions, state: &mut Progress) {
        if !state.backends.contains(&opts.backend) {
            if !state.backends.is_empty() {
                crate::warn::emit(&format!(
                    "{}: this run was begun on {} and goes on on {}: summary.json records both",
                    opts.out.display(),
                    state.backends.join(", "),
                    opts.backend
                ));
            }
            state.backends.push(opts.backend.clone());
        }
        if !opts.adapter.is_empty() && !state.adapters.contains(&opts.adapter) {
            state.adapters.push(opts.adapter.clone());
        }
    }

    /// A Parquet study's results.parquet, begun again from the recorded rows (none for CSV).
    fn resumed_parquet(
        opts: &StudyOptions,
        partial: &Path,
        state: &Progress,
        header: &dyn Fn() -> Result<Vec<u8>>,
    ) -> Result<Option<Box<RunParquet>>> {
        // A resumed run's results.parquet starts again from the recorded rows.
        Ok(match opts.format.parquet() {
            false => None,
            true => {
                let header = csv::ReaderBuilder::new()
                    .from_reader(&header()?[..])
                    .headers()
                    .map_err(|e| Error::Internal(format!("the results header: {e}")))?
                    .clone();
                let mut p = RunParquet::create(&opts.out.join("results.parquet"), &header)?;
                let recorded = Source::Partial {
                    path: partial,
                    rows: state.rows,
                };
                recorded.each(&mut |_, r| p.push(r.clone()))?;
                Some(Box::new(p))
            }
        })
    }

    /// Appends batch `batch`'s rows (results.csv lines without header) with their checksums,
    /// syncs them and records them in progress.json.
    pub(super) fn record(&mut self, batch: usize, rows_csv: &[u8], rows: usize) -> Result<()> {
        let bytes = with_checksums(rows_csv)?;
        let partial = &self.partial;
        if let Some(file) = self.file.as_mut() {
            file.write_all(&bytes).map_err(io_err(partial))?;
            file.sync_data().map_err(io_err(partial))?;
        }
        self.state.batches_done = batch + 1;
        self.state.partial_bytes += bytes.len() as u64;
        self.state.rows += rows;
        write_progress(&self.progress_path, &self.state)?;
        if let Some(p) = self.parquet.as_mut() {
            let mut r = csv::ReaderBuilder::new()
                .has_headers(false)
                .from_reader(rows_csv);
            for rec in r.records() {
                let rec = rec.map_err(|e| Error::Internal(format!("a results row: {e}")))?;
                p.push(rec)?;
            }
        }
        Ok(())
    }

    /// The recorded rows: the partial file (closed) and how many rows progress.json counts
    /// (the study's report reads it as a stream, `summary::Source::Partial`).
    /// With it, results.parquet as the run wrote it (for a Parquet study).
    pub(super) fn recorded(&mut self) -> (&Path, usize, Option<RunParquet>) {
        drop(self.file.take());
        (
            &self.partial,
            self.state.rows,
            self.parquet.take().map(|p| *p),
        )
    }

    /// Removes the run files once the finished outputs and summary.json are written:
    /// progress.json first (a folder with an intact summary.json and no progress record is
    /// finished, whatever partial file is left), then the partial file. A kill between the
    /// two, or before either, leaves a folder that [`complete_cleanup`] finishes.
    pub(super) fn remove(self) -> Result<()> {
        for f in [&self.progress_path, &self.partial] {
            report::fault_point(&format!("remove {}", f.display()));
            std::fs::remove_file(f).map_err(io_err(f))?;
        }
        Ok(())
    }
}

pub(super) fn write_progress(path: &Path, pr: &Progress) -> Result<()> {
    let text = serde_json::to_string_pretty(pr).map_err(|e| Error::output(path, e.to_string()))?;
    report::write_atomic(path, |w| w.write_all(text.as_bytes()))
}

/// The summary.json of `dir` when it records every output with the hash it has now (a finished
/// study's, whatever run files are beside it).
pub(super) fn intact_summary(dir: &Path) -> Option<Summary> {
    let bytes =
        crate::input::read_capped(&dir.join(SUMMARY), crate::input::MAX_RECORD_BYTES).ok()?;
    let s: Summary = serde_json::from_slice(&bytes).ok()?;
    let intact = recorded_outputs(dir, &s.files).all(|f| {
        s.files
            .get(f)
            .is_some_and(|h| file_hash(&dir.join(f)).ok().as_deref() == Some(h))
    });
    intact.then_some(s)
}

/// The progress record of `dir`, if it has one that reads.
fn read_progress(dir: &Path) -> Option<Progress> {
    let bytes =
        crate::input::read_capped(&dir.join(PROGRESS), crate::input::MAX_RECORD_BYTES).ok()?;
    serde_json::from_slice(&bytes).ok()
}

/// Whether `dir` holds a finished study whose final clean-up was cut short: an intact
/// summary.json beside a progress record of every batch (the run files are then leftovers).
pub(super) fn cleanup_pending(dir: &Path) -> bool {
    intact_summary(dir).is_some()
        && read_progress(dir).is_some_and(|p| p.batches_done == p.batches_total)
}

/// Finishes the clean-up a killed run left (call it holding the folder's lock): the run files
/// beside a finished study's intact outputs go, progress.json first (`Checkpoint::remove`'s
/// order).
pub(super) fn complete_cleanup(dir: &Path) -> Result<()> {
    let progress = dir.join(PROGRESS);
    let partial = dir.join(PARTIAL);
    if progress.exists() {
        if !cleanup_pending(dir) {
            return Ok(());
        }
        std::fs::remove_file(&progress).map_err(io_err(&progress))?;
    }
    if partial.exists() && intact_summary(dir).is_some() {
        std::fs::remove_file(&partial).map_err(io_err(&partial))?;
    }
    Ok(())
}

/// Refuses to discard an interrupted run in `dir` (its progress record and recorded batches)
/// unless `discard` says so: `flag` replaces a folder, and an interrupted run is not replaced
/// by mistake.
pub(super) fn refuse_unfinished(dir: &Path, discard: bool, flag: &str) -> Result<()> {
    let progress = dir.join(PROGRESS);
    if discard || !progress.exists() || cleanup_pending(dir) {
        return Ok(());
    }
    let how_far = read_progress(dir)
        .map(|p| format!("{} of {} batches recorded", p.batches_done, p.batches_total))
        .unwrap_or_else(|| "its progress record does not read".into());
    Err(Error::Usage(format!(
        "{} holds an interrupted sweep ({PROGRESS}: {how_far}): {flag} would discard it; continue it with sweep --resume, or add --discard-unfinished to drop its batches, or choose another output folder",
        dir.display()
    )))
}

/// The recorded part of a partial file checked against this run before a resume simulates
/// anything: its header is `header` (this run's columns) with the checksum column, it holds the
/// recorded number of rows, and every row's checksum holds.
fn check_recorded(partial: &Path, pr: &Progress, header: &[u8]) -> Result<()> {
    use std::io::Read;
    let mut bytes = Vec::new();
    std::fs::File::open(partial)
        .map_err(io_err(partial))?
        .take(pr.partial_bytes)
        .read_to_end(&mut bytes)
        .map_err(io_err(partial))?;
    let mut want = header.to_vec();
    while want.last() == Some(&b'\n') {
        want.pop();
    }
    want.extend_from_slice(format!(",{CHECKSUM_COL}\n").as_bytes());
    if !bytes.starts_with(&want) {
        let cols = |b: &[u8]| {
            let line = b.split(|&c| c == b'\n').next().unwrap_or(b"");
            line.split(|&c| c == b',').count()
        };
        return Err(Error::input(
            partial,
            format!(
                "its columns ({} of them) are not this run's ({}): it was recorded by another command (another controller or procedure?); continue it with its own command, or start over with --force --discard-unfinished",
                cols(&bytes),
                cols(&want)
            ),
        ));
    }
    let mut r = csv::ReaderBuilder::new()
        .has_headers(true)
        .from_reader(&bytes[..]);
    let mut n = 0usize;
    for (k, rec) in r.records().enumerate() {
        let ok = rec.ok().is_some_and(|row| {
            let w = row.len();
            w >= 1 && row.get(w - 1) == Some(row_checksum(row.iter().take(w - 1)).as_str())
        });
        if !ok {
            return Err(Error::input(
                partial,
                format!(
                    "data row {} (line {}) fails its checksum: the file was changed after this run wrote it; restore it, or start over with --force --discard-unfinished",
                    k + 1,
                    k + 2
                ),
            ));
        }
        n += 1;
    }
    if n != pr.rows {
        return Err(Error::input(
            partial,
            format!(
                "holds {n} recorded rows where {PROGRESS} records {}: start over with --force --discard-unfinished",
                pr.rows
            ),
        ));
    }
    Ok(())
}

/// The files of a study in its folder: the outputs, summary.json and the run files.
pub const STUDY_FILES: [&str; 7] = [
    OUTPUTS[0], OUTPUTS[1], OUTPUTS[2], OUTPUTS[3], SUMMARY, PARTIAL, PROGRESS,
];

/// Opens `dir` for a command that writes plain rows there (`run` of a design without a
/// `[sweep]`): its lock, after refusing a folder that holds a study (a finished one without
/// `force`, an interrupted one without `discard_unfinished` too). With them the study's files
/// go first, summary.json first, so that no summary is left beside rows it does not record.
pub fn open_for_rows(
    dir: &Path,
    force: bool,
    discard_unfinished: bool,
) -> Result<crate::outdir::Lock> {
    let lock = crate::outdir::open(dir)?;
    complete_cleanup(dir)?;
    let there: Vec<&str> = [SUMMARY, PROGRESS, PARTIAL]
        .into_iter()
        .filter(|f| dir.join(f).exists())
        .collect();
    if there.is_empty() {
        return Ok(lock);
    }
    refuse_unfinished(dir, discard_unfinished, "run --force")?;
    if !force {
        return Err(Error::Usage(format!(
            "{} holds a study ({}): run would replace its results.csv; add --force to replace the study, or choose another output folder",
            dir.display(),
            there.join(", ")
        )));
    }
    for f in [&SUMMARY]
        .into_iter()
        .chain(OUTPUTS.iter())
        .chain([&PARTIAL, &PROGRESS])
    {
        let path = dir.join(f);
        if path.exists() {
            std::fs::remove_file(&path).map_err(io_err(&path))?;
        }
    }
    Ok(lock)
}

/// Opens the folder of a single output file (`trace --out FILE`) for writing `file`: the
/// folder's lock (a sweep running there is refused), and refusals of what `file` must not
/// replace: never an input of the command (`inputs`), a file that reads as a design (TOML), a
/// study's run files, or anything but a regular file; without `force`, no study's output and
/// no existing file whose first line does not start with `header` (an earlier output of the
/// same kind).
pub fn open_for_file(
    file: &Path,
    inputs: &[&Path],
    header: &str,
    force: bool,
) -> Result<crate::outdir::Lock> {
    let dir = match file.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let lock = crate::outdir::open(&dir)?;
    let name = file
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let study_here = dir.join(SUMMARY).exists() || dir.join(PROGRESS).exists();
    if study_here && STUDY_FILES.contains(&name.as_str()) {
        let finished = !dir.join(PROGRESS).exists();
        if !finished || !force || name == PARTIAL || name == PROGRESS {
            return Err(Error::output(
                file,
                format!(
                    "belongs to the {} study in {}: it is not replaced{}; choose another output file",
                    if finished { "finished" } else { "interrupted" },
                    dir.display(),
                    if finished && name != PARTIAL && name != PROGRESS { " without --force" } else { "" }
                ),
            ));
        }
    }
    if std::fs::symlink_metadata(file).is_err() {
        return Ok(lock);
    }
    report::replaceable(file)?;
    let canon = file.canonicalize().ok();
    if inputs
        .iter()
        .any(|i| i.canonicalize().ok().is_some_and(|c| Some(c) == canon))
    {
        return Err(Error::output(
            file,
            "is an input of this command: it is never replaced by its output; choose another output file",
        ));
    }
    let head = crate::input::read_capped(file, crate::input::MAX_DESIGN_BYTES)
        .ok()
        .and_then(|b| String::from_utf8(b).ok());
    if head
        .as_deref()
        .is_some_and(|t| t.parse::<toml::Table>().is_ok_and(|t| !t.is_empty()))
    {
        return Err(Error::output(
            file,
            "reads as a design file (TOML): it is never replaced by an output; choose another output file",
        ));
    }
    let first_line = std::fs::File::open(file).ok().and_then(|f| {
        use std::io::{BufRead, Read};
        let mut line = String::new();
        std::io::BufReader::new(f)
            .take(1 << 16)
            .read_line(&mut line)
            .ok()
            .map(|_| line.trim_end().to_string())
    });
    if !force && !first_line.is_some_and(|l| l.starts_with(header)) {
        return Err(Error::output(
            file,
            "exists and is not an earlier output of this command: add --force to replace it, or choose another output file",
        ));
    }
    Ok(lock)
}
