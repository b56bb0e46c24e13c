//! summary.json and the text a run prints: counts, timings, the best variant per objective,
//! and the reports (results.csv sorted, pareto.csv, the plots) shared by a run and a merge.

use super::*;

#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct CycleInfo {
    pub name: String,
    /// Normalised weight (share of the distance).
    pub weight: f64,
    pub distance_km: f64,
    pub steps: usize,
}

#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct Counts {
    /// Variants of this run's index range.
    pub enumerated: usize,
    /// Dropped by `[sweep.constraints]`, in all and per constraint.
    pub dropped_by_constraint: usize,
    pub dropped: BTreeMap<String, usize>,
    /// Variants simulated.
    pub run: usize,
    /// Rows of results.csv.
    pub rows: usize,
    /// Variants with unmet steps (off the front).
    pub with_unmet_steps: usize,
    /// Variants whose calibration did not reach the tolerance (0 without calibration).
    pub not_calibrated: usize,
    /// Variants that ran but fail a `[sweep.constraints]` limit on a result column (off the
    /// front), in all and per limit.
    #[serde(default)]
    pub failed_result_constraint: usize,
    #[serde(default)]
    pub failed: BTreeMap<String, usize>,
    pub on_front: usize,
}

#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct Timings {
    pub enumerate_s: f64,
    pub simulate_s: f64,
    pub report_s: f64,
    pub total_s: f64,
    /// Variant-cycle runs per second of simulate_s (calibration runs counted once).
    pub variant_cycles_per_s: f64,
    /// Batches found complete and skipped (resume).
    pub resumed_batches: usize,
}

#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct Best {
    /// "column:sense".
    pub objective: String,
    pub variant: usize,
    pub name: String,
    /// Null when not finite.
    pub value: Option<f64>,
}

/// The energy manager of a study's rows, as summary.json records it: the kind, and for the DP
/// (`dp` or `both`) its grid and terminal condition (None: the variant's window, its initial SoC).
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct ControllerInfo {
    /// "ecms", "dp" or "both".
    pub kind: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub soc_points: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub soc_grid: Option<[f64; 2]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub soc_target: Option<f64>,
}

impl ControllerInfo {
    /// The design's controller (the DP's options only where a DP runs).
    pub fn of(design: &Design) -> ControllerInfo {
        use crate::config::Controller;
        let c = &design.controller;
        let kind = match c.kind {
            Controller::Ecms => "ecms",
            Controller::Dp => "dp",
            Controller::Both => "both",
        };
        let dp = c.kind != Controller::Ecms;
        ControllerInfo {
            kind: kind.into(),
            soc_points: dp.then_some(c.dp.soc_points),
            soc_grid: c.dp.soc_range.filter(|_| dp).map(|(a, b)| [a, b]),
            soc_target: c.dp.soc_target.filter(|_| dp),
        }
    }
}

/// The procedure of a study's rows: "single", or "wltp" with its d_n.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct ProcedureInfo {
    pub kind: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dn_km: Option<f64>,
    /// The charge-sustaining level the WLTP procedure calibrates s at.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub soc_cs: Option<f64>,
}

impl ProcedureInfo {
    pub fn of(design: &Design) -> ProcedureInfo {
        let p = &design.settings.procedure;
        let wltp = p.kind == Kind::Wltp;
        ProcedureInfo {
            kind: if wltp { "wltp" } else { "single" }.into(),
            dn_km: wltp.then_some(p.dn_km),
            soc_cs: wltp.then_some(p.soc_cs),
        }
    }
}

/// summary.json.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct Summary {
    pub design: String,
    pub design_file: String,
    /// "grid", "random", "lhs" or "list" (the design's own variants).
    pub sampling: String,
    /// "K/N".
    pub shard: String,
    /// Variants in the study: all of the design's, or the first `limit`.
    pub variants_total: usize,
    /// Variants the design defines (before `limit`).
    #[serde(default)]
    pub variants_in_design: usize,
    /// This run's variant index range [start, end).
    pub range: [usize; 2],
    pub cycles: Vec<CycleInfo>,
    pub objectives: Vec<String>,
    /// Whether s was calibrated per variant: by `[sweep.calibrate]`, or by the WLTP procedure's
    /// charge-sustaining test.
    pub calibrate: bool,
    /// The energy manager (with the DP's grid and target).
    #[serde(default)]
    pub controller: ControllerInfo,
    /// The procedure (with the WLTP's d_n); its cycle is `cycles`' one, driven repeatedly.
    #[serde(default)]
    pub procedure: ProcedureInfo,
    /// The hevsweep version that wrote the rows.
    #[serde(default)]
    pub version: String,
    pub counts: Counts,
    pub backend: String,
    pub adapter: String,
    pub timings: Timings,
    pub best: Vec<Best>,
    /// The shard folders a merge read (empty for a run).
    pub merged_from: Vec<String>,
    /// The study's fingerprint (design, cycles, limit, objectives), the same for its shards and
    /// their merge; `merge` joins only folders that carry the same one.
    #[serde(default)]
    pub fingerprint: String,
    /// The results.csv columns of the swept parameters (shown with the front on stdout).
    #[serde(default)]
    pub swept: Vec<String>,
    /// The `[sweep.constraints]` limits on result columns the front respects.
    #[serde(default)]
    pub result_constraints: Vec<crate::sweep::ResultLimit>,
    /// FNV-1a of each output file written with this summary (results.csv, pareto.csv, the
    /// plots): `merge` checks them, so that a file left by another run is not taken for this one's.
    #[serde(default)]
    pub files: BTreeMap<String, String>,
}

/// What a finished study or merge returns: its summary and the text table for stdout.
#[derive(Clone, Debug)]
pub struct StudyReport {
    pub summary: Summary,
    pub text: String,
}

/// Where [`finish`] reads a study's rows from: a table in memory (a merge), or the recorded
/// partial file of a run, read as a stream (`rows`: how many its progress record counts).
pub(super) enum Source<'a> {
    Memory(&'a Table),
    Partial { path: &'a Path, rows: usize },
}

/// A reader of the partial file past its header, and the number of fields of a row without
/// its checksum (the header checked).
fn open_partial(path: &Path) -> Result<(csv::Reader<std::fs::File>, csv::StringRecord)> {
    let mut r = partial_reader(path)?;
    let mut header = r
        .headers()
        .map_err(|e| Error::input(path, format!("not valid CSV: {e}")))?
        .clone();
    check_partial_header(path, &header)?;
    header.truncate(header.len() - 1);
    Ok((r, header))
}

impl Source<'_> {
    fn header(&self) -> Result<csv::StringRecord> {
        match self {
            Source::Memory(t) => Ok(t.header.clone()),
            Source::Partial { path, .. } => Ok(open_partial(path)?.1),
        }
    }

    /// Calls `f` with each row and its index, in the order stored (a partial file's checksums
    /// checked and dropped, and its row count against the recorded one).
    pub(super) fn each(
        &self,
        f: &mut dyn FnMut(usize, &csv::StringRecord) -> Result<()>,
    ) -> Result<()> {
        match self {
            Source::Memory(t) => {
                for (k, r) in t.rows.iter().enumerate() {
                    f(k, r)?;
                }
                Ok(())
            }
            Source::Partial { path, rows } => {
                let (mut r, header) = open_partial(path)?;
                let n = header.len();
                let mut rec = csv::StringRecord::new();
                let mut k = 0usize;
                while r
                    .read_record(&mut rec)
                    .map_err(|e| Error::input(path, format!("not valid CSV: {e}")))?
                {
                    check_partial_row(path, k, n, &rec)?;
                    rec.truncate(n);
                    f(k, &rec)?;
                    k += 1;
                }
                if k != *rows {
                    return Err(recorded_rows_mismatch(path, k, *rows));
                }
                Ok(())
            }
        }
    }
}

/// What one pass over the rows keeps of each: its objective values and where it stands (the
/// rest of a row is written out as it passes, and read again only for the rows the reports
/// show).
#[derive(Default)]
struct Scan {
    rows: usize,
    /// Rows that stand for a variant: its weighted row with several cycles, else its row.
    primary: usize,
    not_calibrated: usize,
    /// Primary rows that count (no unmet steps, calibrated, every result limit held).
    cands: Vec<usize>,
    /// Primary rows with unmet steps or a failed calibration, then those failing a limit.
    unmet_or_uncalibrated: Vec<usize>,
    failed_limit: Vec<usize>,
    failed: BTreeMap<String, usize>,
    /// Objective values of every row, by objective.
    values: Vec<Vec<f64>>,
    /// Per `OUTCOME_PARAM_NAMES` column: its first text among `cands`, and whether another
    /// differs from it.
    first_param: Vec<Option<String>>,
    varying: Vec<bool>,
    /// False when a row's variant index is below the one before it.
    sorted: bool,
}

/// The column positions a scan reads.
struct ScanColumns {
    variant: usize,
    cycle: usize,
    unmet: usize,
    calibrated: usize,
    limits: Vec<usize>,
    objectives: Vec<usize>,
    params: Vec<Option<usize>>,
}

impl ScanColumns {
    fn of(
        header: &csv::StringRecord,
        summary: &Summary,
        objectives: &[Objective],
        file: &Path,
    ) -> Result<ScanColumns> {
        let table = Table {
            header: header.clone(),
            rows: Vec::new(),
        };
        let limits = summary
            .result_constraints
            .iter()
            .map(|r| {
                table.col(&r.column).ok_or_else(|| {
                    Error::input(
                        file,
                        format!("{}: column {} is not in results.csv", r.key(), r.column),
                    )
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let objectives = objectives
            .iter()
            .map(|o| {
                table.col(&o.column).ok_or_else(|| {
                    Error::input(
                        file,
                        format!("objective column {} is not in results.csv", o.column),
                    )
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(ScanColumns {
            variant: table.col_or_err("variant", file)?,
            cycle: table.col_or_err("cycle", file)?,
            unmet: table.col_or_err("unmet_steps", file)?,
            calibrated: table.col_or_err("calibrated", file)?,
            limits,
            objectives,
            params: OUTCOME_PARAM_NAMES.iter().map(|p| table.col(p)).collect(),
        })
    }
}

/// A cell as a number (NaN where it is empty or not a number), as `Table::numbers` reads it.
fn number(r: &csv::StringRecord, col: usize) -> f64 {
    r.get(col).and_then(|v| v.parse().ok()).unwrap_or(f64::NAN)
}

impl Scan {
    fn new(c: &ScanColumns) -> Scan {
        Scan {
            values: vec![Vec::new(); c.objectives.len()],
            first_param: vec![None; c.params.len()],
            varying: vec![false; c.params.len()],
            sorted: true,
            ..Scan::default()
        }
    }

    /// Takes row `k` in: its objective values, and, for a primary row, where it stands.
    fn take(
        &mut self,
        k: usize,
        r: &csv::StringRecord,
        c: &ScanColumns,
        summary: &Summary,
        last: &mut Option<usize>,
    ) {
        let v = r.get(c.variant).and_then(|v| v.parse::<usize>().ok());
        if v < *last {
            self.sorted = false;
        }
        *last = v;
        self.rows += 1;
        for (vals, &col) in self.values.iter_mut().zip(&c.objectives) {
            vals.push(number(r, col));
        }
        let multi = summary.cycles.len() > 1;
        if multi && r.get(c.cycle) != Some(WEIGHTED) {
            return;
        }
        self.primary += 1;
        let uncalibrated = r.get(c.calibrated) == Some("false");
        if uncalibrated {
            self.not_calibrated += 1;
        }
        if number(r, c.unmet) != 0.0 || uncalibrated {
            self.unmet_or_uncalibrated.push(k);
            return;
        }
        let fail = summary
            .result_constraints
            .iter()
            .zip(&c.limits)
            .find(|(lim, &col)| !lim.holds(number(r, col)));
        if let Some((lim, _)) = fail {
            *self.failed.entry(lim.spec()).or_default() += 1;
            self.failed_limit.push(k);
            return;
        }
        self.cands.push(k);
        for (j, col) in c.params.iter().enumerate() {
            let Some(col) = *col else { continue };
            let text = r.get(col).unwrap_or("");
            match &self.first_param[j] {
                None => self.first_param[j] = Some(text.to_string()),
                Some(first) if first != text => self.varying[j] = true,
                Some(_) => {}
            }
        }
    }
}

/// The marker error of a scan that met rows out of variant order (the partial file is then
/// read whole and sorted).
const UNSORTED: &str = "rows out of variant order";

/// Streams the rows into results.csv and results.parquet (as `format` asks: the CSV renamed
/// into place once whole, the Parquet file in row groups as the rows pass) and scans them.
fn write_results(
    out: &Path,
    source: &Source,
    header: &csv::StringRecord,
    c: &ScanColumns,
    summary: &Summary,
    format: Format,
    written: Option<RunParquet>,
) -> Result<Scan> {
    let results_path = out.join("results.csv");
    // results.parquet: as the run wrote it (rows in the order they pass here, checked), or
    // written now as the rows pass.
    let (mut sink, written) = match (format.parquet(), written) {
        (false, _) => (None, None),
        (true, Some(w)) => (None, Some(w)),
        (true, None) => (
            Some(crate::columns::ParquetSink::create(
                &out.join("results.parquet"),
                header,
                &crate::columns::kinds_for(header, &result_kinds()),
                crate::columns::ROW_GROUP_ROWS,
            )?),
            None,
        ),
    };
    let mut scan = Scan::new(c);
    let mut pass = |csv_out: Option<&mut csv::Writer<&mut dyn Write>>| -> Result<()> {
        let mut csv_out = csv_out;
        let mut chunk: Vec<csv::StringRecord> = Vec::new();
        let mut last = None;
        source.each(&mut |k, r| {
            if r.get(c.variant)
                .and_then(|v| v.parse::<usize>().ok())
                .is_none()
            {
                return Err(Error::input(
                    &results_path,
                    format!("a row has no valid variant index: {r:?}"),
                ));
            }
            scan.take(k, r, c, summary, &mut last);
            if !scan.sorted {
                return Err(Error::Usage(UNSORTED.into()));
            }
            if let Some(w) = csv_out.as_mut() {
                w.write_record(r)
                    .map_err(|e| Error::output(&results_path, e.to_string()))?;
            }
            if let Some(s) = sink.as_mut() {
                chunk.push(r.clone());
                if chunk.len() == crate::columns::WRITE_CHUNK_ROWS {
                    s.push(chunk.iter())?;
                    chunk.clear();
                }
            }
            Ok(())
        })?;
        if let Some(s) = sink.as_mut() {
            s.push(chunk.iter())?;
        }
        Ok(())
    };
    if format.csv() {
        let mut failure = None;
        let written = report::write_atomic(&results_path, |w| {
            let mut cw = csv::Writer::from_writer(w);
            cw.write_record(header).map_err(std::io::Error::other)?;
            if let Err(e) = pass(Some(&mut cw)) {
                failure = Some(e);
                return Err(std::io::Error::other("the rows could not be written"));
            }
            cw.flush()
        });
        if let Some(e) = failure {
            return Err(e);
        }
        written?;
    } else {
        pass(None)?;
    }
    if let Some(s) = sink {
        s.finish()?;
    }
    if let Some(w) = written {
        w.finish()?;
    }
    Ok(scan)
}

/// Writes results and pareto (as `format`: CSV, Parquet or both), the plots, report.html and
/// summary.json from the rows of `source` in variant order (a partial file out of order is read
/// whole and sorted), and returns the stdout text. Also fills the summary's counts, best
/// variants and timings. A partial file is read as a stream: what stays in memory is each
/// row's objective values and standing, and the rows the reports show. `written`: the
/// results.parquet a run wrote as its batches were recorded (used when its rows are in order).
#[allow(clippy::too_many_arguments)]
pub(super) fn finish(
    out: &Path,
    source: Source,
    written: Option<RunParquet>,
    objectives: &[Objective],
    summary: &mut Summary,
    t_rep: Instant,
    t0: Instant,
    format: Format,
) -> Result<String> {
    let results_path = out.join("results.csv");
    let header = source.header()?;
    let c = ScanColumns::of(&header, summary, objectives, &results_path)?;
    // From here on a kill leaves the run files beside some of the outputs: resume writes them
    // all again, and a summary.json is written only after every output it records.
    report::arm_fault_points();
    report::fault_point("before results.csv");
    match write_results(out, &source, &header, &c, summary, format, written) {
        Err(Error::Usage(m)) if m == UNSORTED => {
            let Source::Partial { path, rows } = source else {
                return Err(Error::Usage(format!("results table: {UNSORTED}")));
            };
            let mut table = read_partial(path)?;
            if table.rows.len() != rows {
                return Err(recorded_rows_mismatch(path, table.rows.len(), rows));
            }
            let vcol = c.variant;
            table
                .rows
                .sort_by_key(|r| r.get(vcol).and_then(|v| v.parse::<usize>().ok()));
            let sorted = Source::Memory(&table);
            let scan = write_results(out, &sorted, &header, &c, summary, format, None)?;
            report_rows(
                out,
                &sorted,
                header,
                scan,
                objectives,
                summary,
                (t_rep, t0),
                format,
            )
        }
        r => report_rows(
            out,
            &source,
            header,
            r?,
            objectives,
            summary,
            (t_rep, t0),
            format,
        ),
    }
}

/// [`finish`] on a table in memory: its rows sorted by variant first.
pub(super) fn finish_table(
    out: &Path,
    mut table: Table,
    objectives: &[Objective],
    summary: &mut Summary,
    t_rep: Instant,
    t0: Instant,
    format: Format,
) -> Result<String> {
    let results_path = out.join("results.csv");
    let vcol = table.col_or_err("variant", &results_path)?;
    let key = |r: &csv::StringRecord| r.get(vcol).and_then(|v| v.parse::<usize>().ok());
    if let Some(bad) = table.rows.iter().find(|r| key(r).is_none()) {
        return Err(Error::input(
            &results_path,
            format!("a row has no valid variant index: {bad:?}"),
        ));
    }
    table.rows.sort_by_key(|r| key(r).unwrap_or(usize::MAX));
    finish(
        out,
        Source::Memory(&table),
        None,
        objectives,
        summary,
        t_rep,
        t0,
        format,
    )
}

/// The reports after results: the front, pareto (as `format`), the plots, report.html, the
/// counts, the best variants and summary.json; the stdout text.
#[allow(clippy::too_many_arguments)]
fn report_rows(
    out: &Path,
    source: &Source,
    header: csv::StringRecord,
    scan: Scan,
    objectives: &[Objective],
    summary: &mut Summary,
    (t_rep, t0): (Instant, Instant),
    format: Format,
) -> Result<String> {
    let Scan {
        rows,
        primary,
        not_calibrated,
        cands,
        unmet_or_uncalibrated,
        failed_limit,
        failed,
        values,
        varying,
        ..
    } = scan;
    summary.counts.with_unmet_steps = unmet_or_uncalibrated.len();
    summary.counts.failed_result_constraint = failed.values().sum();
    summary.counts.failed = failed;
    let mut excluded = unmet_or_uncalibrated;
    excluded.extend(failed_limit);
    let (front, best) = front_and_best(objectives, &values, &cands);

    // The rows the reports show, read again (a stream: only these are held).
    let samples = Samples::of(&front, &cands, &excluded);
    let shown = ShownRows::read(source, header, &front, &samples, &best)?;
    let table = &shown.table;
    table.write_as(out, "pareto", format, Some(&shown.front))?;

    // Plots: first objective across, second up.
    let chart = pareto_chart(
        summary,
        objectives,
        &values,
        primary,
        (&cands, &excluded, &front),
    );
    write_plots(out, &chart)?;
    write_report_html(
        out,
        &shown,
        &chart,
        objectives,
        &summary.swept,
        &varying,
        &samples,
    )?;

    // Counts and the best variant per objective.
    record_counts_and_best(
        out,
        summary,
        &shown,
        objectives,
        &values,
        &best,
        (rows, primary, not_calibrated, front.len()),
    )?;
    summary.timings.report_s = t_rep.elapsed().as_secs_f64();
    summary.timings.total_s = t0.elapsed().as_secs_f64();
    write_summary_json(out, summary)?;
    Ok(summary_text(summary, table, &shown.front, objectives))
}

/// The front among the rows that count (`cands`), and the best of them per objective.
fn front_and_best(
    objectives: &[Objective],
    values: &[Vec<f64>],
    cands: &[usize],
) -> (Vec<usize>, Vec<Option<usize>>) {
    let senses: Vec<Sense> = objectives.iter().map(|o| o.sense).collect();
    let cand_values: Vec<Vec<f64>> = values
        .iter()
        .map(|v| cands.iter().map(|&k| v[k]).collect())
        .collect();
    let front: Vec<usize> = pareto::front(&cand_values, &senses)
        .into_iter()
        .map(|j| cands[j])
        .collect();
    // The best row per objective among those that count.
    let best: Vec<Option<usize>> = objectives
        .iter()
        .zip(values)
        .map(|(o, v)| {
            let mut best: Option<usize> = None;
            for &k in cands {
                if v[k].is_nan() {
                    continue;
                }
                if best.is_none_or(|b| o.better(v[k], v[b])) {
                    best = Some(k);
                }
            }
            best
        })
        .collect();
    (front, best)
}

/// The rows report.html samples: the cloud (the rows that count, off the front) and the
/// excluded rows, each with its total.
struct Samples {
    cloud_shown: Vec<usize>,
    cloud_total: usize,
    excluded_shown: Vec<usize>,
    excluded_total: usize,
}

impl Samples {
    /// The samples of the rows that count (`cands`) off the `front`, and of the `excluded`.
    fn of(front: &[usize], cands: &[usize], excluded: &[usize]) -> Samples {
        let on_front: std::collections::HashSet<usize> = front.iter().copied().collect();
        let cloud: Vec<usize> = cands
            .iter()
            .copied()
            .filter(|k| !on_front.contains(k))
            .collect();
        Samples {
            cloud_shown: html::sampled(&cloud),
            cloud_total: cloud.len(),
            excluded_shown: html::sampled(excluded),
            excluded_total: excluded.len(),
        }
    }
}

/// The rows the reports show, in row order, with the scan row index of each and the table
/// rows of the front.
struct ShownRows {
    table: Table,
    shown: Vec<usize>,
    front: Vec<usize>,
}

impl ShownRows {
    /// Reads the rows of the front, the samples and `best` from `source` (a stream: only these
    /// are held).
    fn read(
        source: &Source,
        header: csv::StringRecord,
        front: &[usize],
        samples: &Samples,
        best: &[Option<usize>],
    ) -> Result<ShownRows> {
        let mut shown: Vec<usize> = front
            .iter()
            .chain(&samples.cloud_shown)
            .chain(&samples.excluded_shown)
            .copied()
            .chain(best.iter().flatten().copied())
            .collect();
        shown.sort_unstable();
        shown.dedup();
        let mut table = Table {
            header,
            rows: Vec::with_capacity(shown.len()),
        };
        let mut next = 0usize;
        source.each(&mut |k, r| {
            if shown.get(next) == Some(&k) {
                table.rows.push(r.clone());
                next += 1;
            }
            Ok(())
        })?;
        let mut rows = ShownRows {
            table,
            shown,
            front: Vec::new(),
        };
        rows.front = rows.rows_of(front);
        Ok(rows)
    }

    /// The table row of scan row `k` (0 when it is not shown).
    fn at(&self, k: &usize) -> usize {
        self.shown.binary_search(k).unwrap_or(0)
    }

    /// The table rows of the scan rows `idx`.
    fn rows_of(&self, idx: &[usize]) -> Vec<usize> {
        idx.iter().map(|k| self.at(k)).collect()
    }
}

/// The chart of pareto.svg and pareto.png over the rows that count, the excluded rows and the
/// front: first objective across, second up, a third as the front's colour.
fn pareto_chart(
    summary: &Summary,
    objectives: &[Objective],
    values: &[Vec<f64>],
    primary: usize,
    (cands, excluded, front): (&[usize], &[usize], &[usize]),
) -> plot::Chart {
    let pts = |rows: &[usize]| -> Vec<(f64, f64)> {
        rows.iter().map(|&k| (values[0][k], values[1][k])).collect()
    };
    let dropped = summary.counts.dropped_by_constraint;
    let multi = summary.cycles.len() > 1;
    let cycles_txt = if multi {
        summary
            .cycles
            .iter()
            .map(|c| format!("{} {:.0}%", c.name, c.weight * 100.0))
            .collect::<Vec<_>>()
            .join(" + ")
    } else {
        summary
            .cycles
            .first()
            .map(|c| c.name.clone())
            .unwrap_or_default()
    };
    plot::Chart {
        title: format!("{}: Pareto front", summary.design),
        subtitle: format!(
            "{} | {} variants run{}, {} dropped by constraints | backend {}",
            cycles_txt,
            primary,
            if summary.variants_total < summary.variants_in_design {
                format!(
                    " (limit: first {} of {})",
                    summary.variants_total, summary.variants_in_design
                )
            } else {
                String::new()
            },
            dropped,
            summary.backend
        ),
        x_label: objectives[0].label().to_string(),
        y_label: objectives[1].label().to_string(),
        cloud: pts(cands),
        excluded: pts(excluded),
        front: pts(front),
        join_front: objectives.len() == 2,
        front_label: if objectives.len() == 2 {
            "Pareto front".to_string()
        } else {
            format!("front, 3 objectives (+ {})", objectives[2].column)
        },
        // Three objectives: the third as the front points' colour.
        color: objectives.get(2).map(|o| plot::ColorScale {
            label: format!("{} ({})", o.label(), o.spec()),
            front: front.iter().map(|&k| values[2][k]).collect(),
        }),
    }
}

/// Writes pareto.svg and pareto.png of `chart` into `out`.
fn write_plots(out: &Path, chart: &plot::Chart) -> Result<()> {
    let svg = plot::svg(chart);
    report::write_atomic(&out.join("pareto.svg"), |w| w.write_all(svg.as_bytes()))?;
    let png = plot::png(chart).map_err(|e| Error::output(out.join("pareto.png"), e))?;
    report::write_atomic(&out.join("pareto.png"), |w| w.write_all(&png))?;
    Ok(())
}

/// Writes report.html: the front, the samples and the parameters that vary (`varying`, per
/// `OUTCOME_PARAM_NAMES` column), under `chart`'s title.
fn write_report_html(
    out: &Path,
    shown: &ShownRows,
    chart: &plot::Chart,
    objectives: &[Objective],
    swept: &[String],
    varying: &[bool],
    samples: &Samples,
) -> Result<()> {
    let varying: Vec<&str> = OUTCOME_PARAM_NAMES
        .iter()
        .zip(varying)
        .filter(|(_, &v)| v)
        .map(|(p, _)| *p)
        .collect();
    let view = html::View {
        table: &shown.table,
        cloud: &shown.rows_of(&samples.cloud_shown),
        cloud_total: samples.cloud_total,
        excluded: &shown.rows_of(&samples.excluded_shown),
        excluded_total: samples.excluded_total,
        front: &shown.front,
        varying: &varying,
        objectives,
        swept,
        title: &chart.title,
        subtitle: &chart.subtitle,
    };
    report::write_atomic(&out.join("report.html"), |w| {
        w.write_all(html::report(&view).as_bytes())
    })
}

/// Fills the summary's counts (`counts`: rows, primary rows, not calibrated, on the front) and
/// its best variant per objective.
fn record_counts_and_best(
    out: &Path,
    summary: &mut Summary,
    shown: &ShownRows,
    objectives: &[Objective],
    values: &[Vec<f64>],
    best: &[Option<usize>],
    (rows, primary, not_calibrated, on_front): (usize, usize, usize, usize),
) -> Result<()> {
    let table = &shown.table;
    let results_path = out.join("results.csv");
    let ncol = table.col_or_err("name", &results_path)?;
    let vcol = table.col_or_err("variant", &results_path)?;
    summary.counts.run = primary;
    summary.counts.rows = rows;
    summary.counts.not_calibrated = not_calibrated;
    summary.counts.on_front = on_front;
    summary.best = objectives
        .iter()
        .zip(values)
        .zip(best)
        .filter_map(|((o, v), b)| {
            let k = (*b)?;
            let r = &table.rows[shown.at(&k)];
            Some(Best {
                objective: o.spec(),
                variant: r.get(vcol).and_then(|x| x.parse().ok()).unwrap_or(0),
                name: r.get(ncol).unwrap_or("").to_string(),
                value: Some(v[k]).filter(|x| x.is_finite()),
            })
        })
        .collect();
    Ok(())
}

/// Records the hash of each output in `out`, then writes summary.json there.
fn write_summary_json(out: &Path, summary: &mut Summary) -> Result<()> {
    summary.files = OUTPUTS
        .iter()
        .filter(|f| out.join(f).exists())
        .map(|f| Ok((f.to_string(), file_hash(&out.join(f))?)))
        .collect::<Result<_>>()?;
    let json = serde_json::to_string_pretty(&*summary)
        .map_err(|e| Error::output(out.join("summary.json"), e.to_string()))?;
    report::fault_point("before summary.json");
    report::write_atomic(&out.join("summary.json"), |w| {
        w.write_all(json.as_bytes())?;
        w.write_all(b"\n")
    })?;
    Ok(())
}

/// The digits after the point of a front-table number: 1 from 100 up, else 3.
fn base_digits(x: f64) -> usize {
    if x.abs() >= 100.0 {
        1
    } else {
        3
    }
}

/// The short stdout report: counts, then the front's rows (at most 20, best first objective
/// first) with the parameter columns that vary along the front and the objective columns.
pub fn summary_text(
    summary: &Summary,
    table: &Table,
    front: &[usize],
    objectives: &[Objective],
) -> String {
    use std::fmt::Write;
    let mut t = counts_text(summary);
    let cols = front_columns(summary, table, front, objectives);
    if front.is_empty() {
        let _ = writeln!(t, "the front is empty");
        return t;
    }
    let order = front_order(table, front, objectives);
    let _ = writeln!(
        t,
        "front ({}), by {}:",
        summary.objectives.join(", "),
        objectives[0].column
    );
    let width = |n: &str| n.len().max(10);
    for (n, _) in &cols {
        let _ = write!(t, "{:>w$} ", n, w = width(n));
    }
    t.push('\n');
    let shown_rows: Vec<usize> = order.iter().take(20).copied().collect();
    let extra = extra_digits(table, &cols, &shown_rows);
    for &r in &shown_rows {
        for (c, (n, k)) in cols.iter().enumerate() {
            let raw = table.rows[r].get(*k).unwrap_or("");
            let shown = match raw.parse::<f64>() {
                Ok(x) if n != "variant" && x.is_finite() && x.fract() != 0.0 => {
                    let digits = base_digits(x) + extra[c];
                    format!("{x:.digits$}")
                }
                // Whole numbers as integers ("96", not "96.0").
                Ok(x) if x.is_finite() && x.abs() < 1e15 => format!("{}", x as i64),
                _ => raw.to_string(),
            };
            let _ = write!(t, "{:>w$} ", shown, w = width(n));
        }
        t.push('\n');
    }
    if order.len() > 20 {
        let _ = writeln!(t, "... {} more on the front (pareto.csv)", order.len() - 20);
    }
    t
}

/// The first two lines of [`summary_text`]: the counts, then the backend and the timings.
fn counts_text(summary: &Summary) -> String {
    use std::fmt::Write;
    let c = &summary.counts;
    let mut t = String::new();
    let _ = writeln!(
        t,
        "{}: {} variant(s) enumerated, {} dropped by constraints{}, {} run, {} with unmet steps{}{}, {} on the front",
        summary.design,
        c.enumerated,
        c.dropped_by_constraint,
        if c.dropped.is_empty() {
            String::new()
        } else {
            format!(
                " ({})",
                c.dropped
                    .iter()
                    .map(|(k, v)| format!("{k}: {v}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        },
        c.run,
        c.with_unmet_steps,
        if summary.calibrate {
            format!(", {} not calibrated", c.not_calibrated)
        } else {
            String::new()
        },
        if summary.result_constraints.is_empty() {
            String::new()
        } else {
            format!(
                ", {} off the front by result constraints ({})",
                c.failed_result_constraint,
                summary
                    .result_constraints
                    .iter()
                    .map(|r| format!("{}: {}", r.spec(), c.failed.get(&r.spec()).unwrap_or(&0)))
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        },
        c.on_front
    );
    let _ = writeln!(
        t,
        "backend {}{} | simulate {:.1} s ({:.1} variant-cycles/s) | total {:.1} s",
        summary.backend,
        if summary.adapter.is_empty() {
            String::new()
        } else {
            format!(" ({})", summary.adapter)
        },
        summary.timings.simulate_s,
        summary.timings.variant_cycles_per_s,
        summary.timings.total_s
    );
    t
}

/// The columns of the front's table, each with its position: the variant, the parameters
/// shown, then the objectives.
fn front_columns(
    summary: &Summary,
    table: &Table,
    front: &[usize],
    objectives: &[Objective],
) -> Vec<(String, usize)> {
    let params: Vec<&str> = OUTCOME_PARAM_NAMES
        .iter()
        .copied()
        .chain(["mass_kg"])
        .collect();
    let mut cols: Vec<(String, usize)> =
        vec![("variant".into(), table.col("variant").unwrap_or(0))];
    // A sweep shows its swept parameters (and a calibrated s); a variant list the parameters
    // that vary along the front.
    let swept: Vec<&str> = summary.swept.iter().map(String::as_str).collect();
    let shown: Vec<&str> = if swept.is_empty() {
        params
    } else {
        let mut v = swept.clone();
        let calibrated = table
            .col("calibrated")
            .is_some_and(|k| front.iter().any(|&r| table.rows[r].get(k) == Some("true")));
        if calibrated && !v.contains(&"s") {
            v.push("s");
        }
        v
    };
    for p in shown {
        if let Some(k) = table.col(p) {
            let first = front.first().and_then(|&r| table.rows[r].get(k));
            let varies = front.iter().any(|&r| table.rows[r].get(k) != first);
            if varies || !swept.is_empty() {
                cols.push((p.to_string(), k));
            }
        }
    }
    for o in objectives {
        if let Some(k) = table.col(&o.column) {
            if !cols.iter().any(|(n, _)| n == &o.column) {
                cols.push((o.column.clone(), k));
            }
        }
    }
    cols
}

/// The front's rows, best first objective first.
fn front_order(table: &Table, front: &[usize], objectives: &[Objective]) -> Vec<usize> {
    let first = table.col(&objectives[0].column);
    let mut order = front.to_vec();
    if let Some(fc) = first {
        let v = |r: usize| {
            table.rows[r]
                .get(fc)
                .and_then(|x| x.parse::<f64>().ok())
                .unwrap_or(f64::NAN)
        };
        order.sort_by(|&a, &b| {
            let (x, y) = (v(a), v(b));
            match objectives[0].sense {
                Sense::Min => x.total_cmp(&y),
                Sense::Max => y.total_cmp(&x),
            }
        });
    }
    order
}

/// Per column, the extra digits that keep different values of the shown rows apart (two
/// variants at 957.62 and 957.58 are not both "957.6").
fn extra_digits(table: &Table, cols: &[(String, usize)], shown_rows: &[usize]) -> Vec<usize> {
    cols.iter()
        .map(|(_, k)| {
            let vals: Vec<f64> = shown_rows
                .iter()
                .filter_map(|&r| table.rows[r].get(*k).and_then(|v| v.parse::<f64>().ok()))
                .filter(|x| x.is_finite())
                .collect();
            let distinct = |f: &dyn Fn(f64) -> String| {
                let mut a: Vec<String> = vals.iter().map(|&x| f(x)).collect();
                a.sort();
                a.dedup();
                a.len()
            };
            // Values apart in their first six significant digits are kept apart (a calibrated s
            // that differs in the ninth is not).
            let want = distinct(&|x| format!("{x:.5e}"));
            (0..=3)
                .find(|&e| distinct(&|x| format!("{x:.p$}", p = base_digits(x) + e)) >= want)
                .unwrap_or(3)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn study_summary() -> Summary {
        Summary {
            design: "streamed".into(),
            cycles: vec![CycleInfo {
                name: "c".into(),
                weight: 1.0,
                distance_km: 1.0,
                steps: 2,
            }],
            ..Summary::default()
        }
    }

    /// Rows as a study records them (header, then rows with checksums), in the order given.
    fn partial(dir: &Path, rows: &[(usize, f64, f64, u32)]) -> Table {
        let mut csv_text = String::from(
            "variant,name,cycle,n_series,fuel_g,cycles_to_eol,unmet_steps,calibrated,notes\n",
        );
        for (v, fuel, life, unmet) in rows {
            csv_text.push_str(&format!(
                "{v},v{v},c,{},{fuel},{life},{unmet},,\n",
                96 + v % 3
            ));
        }
        let table = Table::from_csv(csv_text.as_bytes()).unwrap();
        let (head, body) = csv_text.split_once('\n').unwrap();
        let mut bytes = format!("{head},{CHECKSUM_COL}\n").into_bytes();
        bytes.extend(with_checksums(body.as_bytes()).unwrap());
        std::fs::write(dir.join(PARTIAL), bytes).unwrap();
        table
    }

    fn outputs(dir: &Path) -> Vec<(String, Vec<u8>)> {
        [
            "results.csv",
            "results.parquet",
            "pareto.csv",
            "pareto.parquet",
            "pareto.svg",
            "report.html",
        ]
        .iter()
        .map(|f| (f.to_string(), std::fs::read(dir.join(f)).unwrap()))
        .collect()
    }

    /// The run's streamed report and the in-memory one (a merge's) write the same files, the
    /// stream in order and out of order (read whole and sorted then); the stream also refuses a
    /// partial file whose rows are not the recorded count.
    #[test]
    fn streamed_and_in_memory_reports_are_the_same_bytes() {
        let rows: Vec<(usize, f64, f64, u32)> = (0..40)
            .map(|v| {
                (
                    v,
                    100.0 + ((v * 7) % 13) as f64,
                    1000.0 + ((v * 5) % 11) as f64 * 10.0,
                    u32::from(v % 9 == 4),
                )
            })
            .collect();
        let mut shuffled = rows.clone();
        shuffled.swap(3, 30);
        let objectives = vec![
            Objective::parse("fuel_g:min").unwrap(),
            Objective::parse("cycles_to_eol:max").unwrap(),
        ];
        let run = |order: &[(usize, f64, f64, u32)], streamed: bool| {
            let dir = tempfile::tempdir().unwrap();
            let table = partial(dir.path(), order);
            let mut summary = study_summary();
            let text = if streamed {
                let path = dir.path().join(PARTIAL);
                let source = Source::Partial {
                    path: &path,
                    rows: order.len(),
                };
                finish(
                    dir.path(),
                    source,
                    None,
                    &objectives,
                    &mut summary,
                    Instant::now(),
                    Instant::now(),
                    Format::Both,
                )
                .unwrap()
            } else {
                finish_table(
                    dir.path(),
                    table,
                    &objectives,
                    &mut summary,
                    Instant::now(),
                    Instant::now(),
                    Format::Both,
                )
                .unwrap()
            };
            (
                outputs(dir.path()),
                summary.counts.clone(),
                summary.best.clone(),
                text.lines().skip(2).collect::<Vec<_>>().join("\n"),
            )
        };
        let memory = run(&rows, false);
        assert_eq!(memory.1.rows, 40);
        assert_eq!(memory.1.with_unmet_steps, 4);
        assert!(memory.1.on_front >= 1);
        assert_eq!(run(&rows, true), memory);
        assert_eq!(run(&shuffled, true), memory);

        let dir = tempfile::tempdir().unwrap();
        partial(dir.path(), &rows);
        let path = dir.path().join(PARTIAL);
        let mut summary = study_summary();
        let err = finish(
            dir.path(),
            Source::Partial {
                path: &path,
                rows: 41,
            },
            None,
            &objectives,
            &mut summary,
            Instant::now(),
            Instant::now(),
            Format::Both,
        )
        .unwrap_err();
        assert!(
            err.to_string()
                .contains("holds 40 rows where 41 were recorded"),
            "{err}"
        );
        assert!(
            !dir.path().join("results.csv").exists()
                && !dir.path().join("results.parquet").exists()
        );
    }
}
