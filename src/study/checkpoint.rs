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

/// The fingerprint of a study: its design (parameters, sweep, maps, procedure), cycles and
/// weights, `limit` and objectives; the same for every shard of it.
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
    let bytes = std::fs::read(path).map_err(|e| Error::input(path, format!("cannot read: {e}")))?;
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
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
    let fmt = |e: csv::Error| Error::Usage(format!("cannot format a results row: {e}"));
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
        .map_err(|e| Error::Usage(format!("cannot format a results row: {e}")))
}

/// results.partial.csv as results.csv's table: every row's checksum checked, then dropped.
pub(super) fn read_partial(path: &Path) -> Result<Table> {
    let mut t = Table::read(path)?;
    if t.header.iter().next_back() != Some(CHECKSUM_COL) {
        return Err(Error::input(
            path,
            format!("has no {CHECKSUM_COL} column: it was not written by this run; remove it and {PROGRESS} to start over"),
        ));
    }
    let n = t.header.len() - 1;
    t.header.truncate(n);
    for (k, row) in t.rows.iter_mut().enumerate() {
        let ok =
            row.len() == n + 1 && row.get(n) == Some(row_checksum(row.iter().take(n)).as_str());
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
    let bytes =
        crate::input::read_capped(&dir.join(SUMMARY), crate::input::MAX_RECORD_BYTES).ok()?;
    let s: Summary = serde_json::from_slice(&bytes).ok()?;
    let intact = recorded_outputs(dir, &s.files).all(|f| {
        s.files
            .get(f)
            .is_some_and(|h| file_hash(&dir.join(f)).ok().as_deref() == Some(h))
    });
    (s.fingerprint == fp
        && s.shard == shard.to_string()
        && s.range == [range.start, range.end]
        && intact)
        .then_some(s)
}

pub(super) fn io_err(path: &Path) -> impl Fn(std::io::Error) -> Error + '_ {
    move |e| Error::output(path, e.to_string())
}

/// An open run in the output folder: its lock, its partial file (positioned after the last
/// recorded batch) and its progress record.
pub(super) struct Checkpoint {
    _lock: crate::outdir::Lock,
    partial: PathBuf,
    progress_path: PathBuf,
    pub(super) state: Progress,
    file: Option<std::fs::File>,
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
                    return Ok(Opened::Finished(Box::new(StudyReport { summary, text })));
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
        if opts.force {
            // Start over: nothing of an earlier run stays beside this one's files.
            for f in OUTPUTS.iter().chain([&SUMMARY, &PARTIAL, &PROGRESS]) {
                let path = opts.out.join(f);
                if path.exists() {
                    std::fs::remove_file(&path).map_err(io_err(&path))?;
                }
            }
        }

        let mut state = if progress_path.exists() {
            if !opts.resume {
                return Err(Error::Usage(format!(
                "{} holds an unfinished run ({PROGRESS}): add --resume to continue it, or --force to start over (or choose another output folder)",
                opts.out.display()
            )));
            }
            let bytes = crate::input::read_capped(&progress_path, crate::input::MAX_RECORD_BYTES)
                .map_err(|e| Error::input(&progress_path, format!("cannot read: {e}")))?;
            let pr: Progress = serde_json::from_slice(&bytes)
                .map_err(|e| Error::input(&progress_path, format!("not a progress record: {e}")))?;
            if pr.fingerprint != fp
                || pr.batches_total != n_batches
                || pr.batches_done > pr.batches_total
            {
                return Err(Error::input(
                &progress_path,
                "belongs to a different study (design, cycles, shard, limit, objectives or batch size changed): continue it with its own command, or start over with --force, or use another output folder",
            ));
            }
            let len = std::fs::metadata(&partial)
                .map_err(|e| Error::input(&partial, format!("cannot resume: {e}")))?
                .len();
            if len < pr.partial_bytes {
                return Err(Error::input(
                &partial,
                format!(
                    "is shorter ({len} bytes) than its progress record ({} bytes): start over with --force",
                    pr.partial_bytes
                ),
            ));
            }
            pr
        } else {
            let mut header = header()?;
            header.pop();
            header.extend_from_slice(format!(",{CHECKSUM_COL}\n").as_bytes());
            let mut f = std::fs::File::create(&partial).map_err(io_err(&partial))?;
            f.write_all(&header).map_err(io_err(&partial))?;
            f.sync_all().map_err(io_err(&partial))?;
            let pr = Progress {
                fingerprint: fp,
                batches_total: n_batches,
                batches_done: 0,
                partial_bytes: header.len() as u64,
                rows: 0,
                backends: Vec::new(),
                adapters: Vec::new(),
            };
            write_progress(&progress_path, &pr)?;
            pr
        };
        if !state.backends.contains(&opts.backend) {
            if !state.backends.is_empty() {
                eprintln!(
                "warning: {}: this run was begun on {} and goes on on {}: summary.json records both",
                opts.out.display(),
                state.backends.join(", "),
                opts.backend
            );
            }
            state.backends.push(opts.backend.clone());
        }
        if !opts.adapter.is_empty() && !state.adapters.contains(&opts.adapter) {
            state.adapters.push(opts.adapter.clone());
        }
        let mut file = OpenOptions::new()
            .write(true)
            .open(&partial)
            .map_err(io_err(&partial))?;
        // Drop whatever a killed run appended after its last recorded batch.
        file.set_len(state.partial_bytes)
            .map_err(io_err(&partial))?;
        file.seek(SeekFrom::End(0)).map_err(io_err(&partial))?;
        let resumed = state.batches_done;
        Ok(Opened::Run(Checkpoint {
            _lock: lock,
            partial,
            progress_path,
            state,
            file: Some(file),
            resumed,
        }))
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
        write_progress(&self.progress_path, &self.state)
    }

    /// The recorded rows as results.csv's table (every checksum and the row count checked).
    pub(super) fn read_back(&mut self) -> Result<Table> {
        drop(self.file.take());
        let partial = &self.partial;
        let table = read_partial(partial)?;
        if table.rows.len() != self.state.rows {
            return Err(Error::input(
                partial,
                format!(
                    "holds {} rows where {} were recorded: remove it and {PROGRESS} to start over",
                    table.rows.len(),
                    self.state.rows
                ),
            ));
        }
        Ok(table)
    }

    /// Removes the run files once the finished outputs are written.
    pub(super) fn remove(self) -> Result<()> {
        for f in [&self.partial, &self.progress_path] {
            std::fs::remove_file(f).map_err(io_err(f))?;
        }
        Ok(())
    }
}

pub(super) fn write_progress(path: &Path, pr: &Progress) -> Result<()> {
    let text = serde_json::to_string_pretty(pr).map_err(|e| Error::output(path, e.to_string()))?;
    report::write_atomic(path, |w| w.write_all(text.as_bytes()))
}
