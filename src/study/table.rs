//! results.csv's rows and table: the columns a study adds to `Outcome`, the swept columns, the
//! CSV form of rows and the header from the row types.

use super::*;
use crate::columns::{self, Format};
use std::collections::HashMap;

/// The columns results.csv adds to `Outcome`.
#[derive(Clone, Debug, Default, Serialize, PartialEq)]
pub struct Extra {
    /// Fuel corrected to delta SoC = 0 ([`fuel_corrected_g`]).
    pub fuel_corr_g: f64,
    /// With calibration: whether |delta_soc| reached the tolerance (empty without calibration).
    pub calibrated: Option<bool>,
    /// With calibration: simulations used (summed over cycles on a weighted row).
    pub calib_iterations: Option<u32>,
    /// The values of the swept parameters that have no column of their own in `Outcome`
    /// ([`axis_columns`]), in each key's unit: written after the other columns.
    #[serde(skip)]
    pub axes: Vec<f64>,
    /// With the WLTP procedure: its figures, written after `calib_iterations`.
    #[serde(skip)]
    pub wltp: Option<WltpFigures>,
    /// With `controller.kind = "both"`: the DP beside the row, written after the procedure's
    /// figures.
    #[serde(skip)]
    pub dp: Option<crate::dp::DpGap>,
}

/// The `Outcome` column of each design key that has one; a swept key without one gets a column
/// of its own, named by the key.
pub(super) const OUTCOME_PARAM_COLUMNS: &[&str] = &[
    "battery.n_series",
    "battery.n_parallel",
    "gearbox.front_final_drive_ratio",
    "machine.rear_final_drive_ratio",
    "ecms.s",
    "ecms.alpha_g_per_ah",
    "battery.soc_initial",
    "battery.cell_temp_c",
];

/// The results.csv column of each `OUTCOME_PARAM_COLUMNS` key, in the same order.
pub(super) const OUTCOME_PARAM_NAMES: &[&str] = &[
    "n_series",
    "n_parallel",
    "front_final_drive",
    "rear_final_drive",
    "s",
    "alpha_g_per_ah",
    "soc_initial",
    "cell_temp_c",
];

/// The results.csv column of every swept key, in axis order (empty for a variant list).
pub fn swept_columns(set: &VariantSet) -> Vec<String> {
    set.sweep()
        .map(|spec| {
            spec.axis_keys()
                .into_iter()
                .map(
                    |k| match OUTCOME_PARAM_COLUMNS.iter().position(|c| *c == k) {
                        Some(i) => OUTCOME_PARAM_NAMES[i].to_string(),
                        None => k.to_string(),
                    },
                )
                .collect()
        })
        .unwrap_or_default()
}

/// The swept keys that results.csv gives a column of their own (those outside
/// `OUTCOME_PARAM_COLUMNS`), in axis order.
pub fn axis_columns(set: &VariantSet) -> Vec<String> {
    set.sweep()
        .map(|spec| {
            spec.axis_keys()
                .into_iter()
                .filter(|k| !OUTCOME_PARAM_COLUMNS.contains(k))
                .map(str::to_string)
                .collect()
        })
        .unwrap_or_default()
}

/// results.csv's rows as text: the header and each row's fields.
#[derive(Clone, Debug, PartialEq)]
pub struct Table {
    pub header: csv::StringRecord,
    pub rows: Vec<csv::StringRecord>,
}

impl Table {
    /// Reads a CSV file with a header row.
    pub fn read(path: &Path) -> Result<Table> {
        let mut r = csv::ReaderBuilder::new()
            .from_path(path)
            .map_err(|e| Error::input(path, format!("cannot read: {e}")))?;
        let header = r
            .headers()
            .map_err(|e| Error::input(path, format!("not valid CSV: {e}")))?
            .clone();
        let mut rows = Vec::new();
        for rec in r.records() {
            let rec = rec.map_err(|e| Error::input(path, format!("not valid CSV: {e}")))?;
            rows.push(rec);
        }
        Ok(Table { header, rows })
    }

    /// A table from CSV bytes with a header row.
    pub fn from_csv(bytes: &[u8]) -> Result<Table> {
        let bad = |e: csv::Error| Error::Internal(format!("cannot read a results row back: {e}"));
        let mut r = csv::ReaderBuilder::new().from_reader(bytes);
        let header = r.headers().map_err(bad)?.clone();
        let rows = r
            .records()
            .collect::<std::result::Result<Vec<_>, _>>()
            .map_err(bad)?;
        Ok(Table { header, rows })
    }

    /// Reads a Parquet results file as the text its CSV has ([`columns::read_records`]).
    pub fn read_parquet(path: &Path) -> Result<Table> {
        let (header, rows, _) = columns::read_records(path, &result_kinds())?;
        Ok(Table { header, rows })
    }

    /// Writes the table (the rows of `only`, when given) into `dir` as `{stem}.csv`,
    /// `{stem}.parquet` or both, atomically; returns the files written.
    pub fn write_as(
        &self,
        dir: &Path,
        stem: &str,
        format: Format,
        only: Option<&[usize]>,
    ) -> Result<Vec<PathBuf>> {
        let mut written = Vec::new();
        if format.csv() {
            let path = dir.join(format!("{stem}.csv"));
            self.write(&path, only)?;
            written.push(path);
        }
        if format.parquet() {
            let path = dir.join(format!("{stem}.parquet"));
            let kinds = columns::kinds_for(&self.header, &result_kinds());
            match only {
                Some(idx) => columns::write(
                    &path,
                    &self.header,
                    &kinds,
                    idx.iter().map(|&k| &self.rows[k]),
                )?,
                None => columns::write(&path, &self.header, &kinds, &self.rows)?,
            }
            written.push(path);
        }
        Ok(written)
    }

    /// The table as one Arrow record batch, typed as its Parquet file is
    /// ([`result_kinds`]; a column no row field writes is a Float64).
    pub fn record_batch(&self) -> Result<arrow_array::RecordBatch> {
        self.record_batch_of(&result_kinds())
    }

    /// The table as one Arrow record batch with the columns typed by `fields`
    /// ([`columns::kinds_of`]).
    pub fn record_batch_of(
        &self,
        fields: &HashMap<String, columns::Kind>,
    ) -> Result<arrow_array::RecordBatch> {
        let kinds = columns::kinds_for(&self.header, fields);
        columns::record_batch(&self.header, &kinds, &self.rows)
    }

    /// Position of a column.
    pub fn col(&self, name: &str) -> Option<usize> {
        self.header.iter().position(|h| h == name)
    }

    pub(super) fn col_or_err(&self, name: &str, file: &Path) -> Result<usize> {
        self.col(name)
            .ok_or_else(|| Error::input(file, format!("no column {name}")))
    }

    /// Numbers of a column (NaN where a field is empty or not a number).
    pub fn numbers(&self, col: usize) -> Vec<f64> {
        self.rows
            .iter()
            .map(|r| r.get(col).and_then(|v| v.parse().ok()).unwrap_or(f64::NAN))
            .collect()
    }

    /// Writes the header and the rows (those of `only`, when given) atomically.
    pub fn write(&self, path: &Path, only: Option<&[usize]>) -> Result<()> {
        report::write_atomic(path, |w| {
            let mut c = csv::Writer::from_writer(w);
            c.write_record(&self.header)
                .map_err(std::io::Error::other)?;
            match only {
                Some(idx) => {
                    for &k in idx {
                        c.write_record(&self.rows[k])
                            .map_err(std::io::Error::other)?;
                    }
                }
                None => {
                    for r in &self.rows {
                        c.write_record(r).map_err(std::io::Error::other)?;
                    }
                }
            }
            c.flush()
        })
    }
}

pub(super) fn csv_bytes(rows: &[(Outcome, Extra)], header: bool) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    for (k, r) in rows.iter().enumerate() {
        let mut bytes = row_bytes(r, header && k == 0)?;
        // The axis columns, then the notes, go at the end of the row's (last) line.
        bytes.pop();
        for v in &r.1.axes {
            bytes.extend_from_slice(format!(",{v}").as_bytes());
        }
        let notes = row_notes(r)?;
        bytes.push(b',');
        if notes.contains([',', '"', '\n']) {
            bytes.extend_from_slice(format!("\"{}\"", notes.replace('"', "\"\"")).as_bytes());
        } else {
            bytes.extend_from_slice(notes.as_bytes());
        }
        bytes.push(b'\n');
        out.extend(bytes);
    }
    Ok(out)
}

/// The columns of the row types (`Outcome`, `Extra`, the procedure's figures, the DP's), as
/// CSV: the values' line, after the header's with `header`.
fn row_bytes(r: &(Outcome, Extra), header: bool) -> Result<Vec<u8>> {
    let fmt = |e: csv::Error| Error::Internal(format!("cannot format a results row: {e}"));
    let mut w = csv::WriterBuilder::new()
        .has_headers(header)
        .from_writer(Vec::new());
    match (&r.1.wltp, &r.1.dp) {
        (Some(f), Some(g)) => w.serialize((&r.0, &r.1, f, g)).map_err(fmt)?,
        (Some(f), None) => w.serialize((&r.0, &r.1, f)).map_err(fmt)?,
        (None, Some(g)) => w.serialize((&r.0, &r.1, g)).map_err(fmt)?,
        (None, None) => w.serialize((&r.0, &r.1)).map_err(fmt)?,
    }
    w.into_inner()
        .map_err(|e| Error::Internal(format!("cannot format a results row: {e}")))
}

/// The `notes` column: why each NaN or infinite number of a row is so, one clause per reason
/// ("eaer_km NaN: ...; cycles_to_eol inf, km_to_eol inf: ..."); empty when every number is
/// finite.
pub fn row_notes(r: &(Outcome, Extra)) -> Result<String> {
    let bytes = row_bytes(r, true)?;
    let mut rd = csv::ReaderBuilder::new()
        .has_headers(true)
        .from_reader(&bytes[..]);
    let names = rd
        .headers()
        .map_err(|e| Error::Internal(format!("cannot read a results row back: {e}")))?
        .clone();
    let Some(Ok(values)) = rd.records().next() else {
        return Ok(String::new());
    };
    let (o, x) = r;
    let mut reasons: Vec<(&'static str, Vec<String>)> = Vec::new();
    for (name, v) in names.iter().zip(values.iter()) {
        let Ok(num) = v.parse::<f64>() else { continue };
        if num.is_finite() {
            continue;
        }
        let why = not_finite_reason(name, num, o, x);
        let item = format!("{name} {v}");
        match reasons.iter_mut().find(|(w, _)| *w == why) {
            Some((_, items)) => items.push(item),
            None => reasons.push((why, vec![item])),
        }
    }
    Ok(reasons
        .iter()
        .map(|(why, items)| format!("{}: {why}", items.join(" and ")))
        .collect::<Vec<_>>()
        .join("; "))
}

/// Why column `name` of a row is `v` (NaN or infinite).
fn not_finite_reason(name: &str, v: f64, o: &Outcome, x: &Extra) -> &'static str {
    let positive = |x: f64| x > 0.0;
    let no_distance = !positive(o.distance_km);
    let f = x.wltp.as_ref();
    match name {
        "cycles_to_eol" | "km_to_eol" if v.is_infinite() => {
            "the cells moved no charge on the cycle, so cycling does not age them"
        }
        "years_to_eol" | "km_to_eol_use" | "years_to_eol_sum" | "years_to_eol_shared"
            if v.is_infinite() =>
        {
            "the daily use ages the cells neither by cycling nor by calendar"
        }
        "eaer_km" if f.is_some_and(|f| !positive(f.r_cdc_km)) => {
            "the charge-depleting test covered no distance"
        }
        "uf_use" if f.is_some_and(|f| !positive(f.co2_cs_g_per_km)) => {
            "the charge-sustaining test burnt no fuel, so the share of km driven as on electricity is undefined"
        }
        "eaer_km" if f.is_some_and(|f| !positive(f.co2_cs_g_per_km)) => {
            "the charge-sustaining test burnt no fuel, so the CO2 ratio that defines EAER is undefined"
        }
        "dp_gap_pct" if x.dp.is_some_and(|g| g.fuel_dp_g == 0.0) => {
            "the DP burnt no fuel, so a gap relative to its fuel is undefined"
        }
        _ if no_distance => "the cycle covers no distance, so per-distance figures are undefined",
        _ => "the model gave no defined value for this variant (an extreme parameter in the design?)",
    }
}

/// The header line of results.csv (with its line end): the columns of the row types (`Outcome`,
/// `Extra`, and the procedure's figures or the DP's columns where the design has them), then the
/// axis columns and `notes` ([`row_notes`]).
pub(super) fn header_line(design: &Design, axis_cols: &[String]) -> Result<Vec<u8>> {
    let wltp = design.settings.procedure.kind == Kind::Wltp;
    let extra = Extra {
        wltp: wltp.then(WltpFigures::default),
        dp: (design.controller.kind == crate::config::Controller::Both)
            .then(crate::dp::DpGap::default),
        ..Extra::default()
    };
    let bytes = csv_bytes(&[(Outcome::default(), extra)], true)?;
    let n = bytes
        .iter()
        .position(|&b| b == b'\n')
        .unwrap_or(bytes.len());
    let mut line = bytes[..n].to_vec();
    for c in axis_cols {
        line.push(b',');
        line.extend_from_slice(c.as_bytes());
    }
    line.push(b',');
    line.extend_from_slice(NOTES.as_bytes());
    line.push(b'\n');
    Ok(line)
}

/// Writes rows as results.csv (header from the row type, atomically).
pub fn write_rows(path: &Path, design: &Design, rows: &[(Outcome, Extra)]) -> Result<()> {
    let set = VariantSet::from_design(design)?;
    let mut bytes = header_line(design, &axis_columns(&set))?;
    bytes.extend(csv_bytes(rows, false)?);
    report::write_atomic(path, |w| w.write_all(&bytes))
}

/// The rows of a study (or of a `run` under the WLTP procedure) as results.csv's table: the
/// header from the row types, each cell the CSV's text.
pub fn rows_table(design: &Design, rows: &[(Outcome, Extra)]) -> Result<Table> {
    let set = VariantSet::from_design(design)?;
    let mut bytes = header_line(design, &axis_columns(&set))?;
    bytes.extend(csv_bytes(rows, false)?);
    Table::from_csv(&bytes)
}

/// Serialisable rows as a table of their CSV text (the header of no rows is `empty`'s).
pub fn serialized_table<T: Serialize>(rows: &[T], empty: T) -> Result<Table> {
    let fmt = |e: csv::Error| Error::Internal(format!("cannot format a results row: {e}"));
    let mut w = csv::Writer::from_writer(Vec::new());
    if rows.is_empty() {
        w.serialize(&empty).map_err(fmt)?;
    }
    for r in rows {
        w.serialize(r).map_err(fmt)?;
    }
    let bytes = w
        .into_inner()
        .map_err(|e| Error::Internal(format!("cannot format a results row: {e}")))?;
    let mut table = Table::from_csv(&bytes)?;
    if rows.is_empty() {
        table.rows.clear();
    }
    Ok(table)
}

/// `Outcome` rows (a run without a study's columns) as results.csv's table.
pub fn outcomes_table(rows: &[Outcome]) -> Result<Table> {
    serialized_table(rows, Outcome::default())
}

/// Writes rows into `dir` as results.csv, results.parquet or both; returns the files written.
pub fn write_rows_as(
    dir: &Path,
    design: &Design,
    rows: &[(Outcome, Extra)],
    format: Format,
) -> Result<Vec<PathBuf>> {
    let mut written = Vec::new();
    if format.csv() {
        let path = dir.join("results.csv");
        write_rows(&path, design, rows)?;
        written.push(path);
    }
    if format.parquet() {
        written.extend(rows_table(design, rows)?.write_as(
            dir,
            "results",
            Format::Parquet,
            None,
        )?);
    }
    Ok(written)
}

/// Writes `Outcome` rows (a run without a study's columns) into `dir` as results.csv,
/// results.parquet or both; returns the files written.
pub fn write_outcomes_as(dir: &Path, rows: &[Outcome], format: Format) -> Result<Vec<PathBuf>> {
    let mut written = Vec::new();
    if format.csv() {
        let path = dir.join("results.csv");
        report::write_csv(&path, rows)?;
        written.push(path);
    }
    if format.parquet() {
        written.extend(outcomes_table(rows)?.write_as(dir, "results", Format::Parquet, None)?);
    }
    Ok(written)
}

/// The type of every results column that a row field writes: `Outcome`'s, the study's
/// (`Extra`), the WLTP procedure's figures and the DP's columns (a swept parameter's own
/// column is a Float64, [`columns::Kind::Axis`]).
pub fn result_kinds() -> HashMap<String, columns::Kind> {
    let extra = Extra {
        calibrated: Some(false),
        calib_iterations: Some(0),
        ..Extra::default()
    };
    let mut kinds = columns::kinds_of(&[
        &Outcome::default(),
        &extra,
        &WltpFigures::default(),
        &crate::dp::DpGap::default(),
    ]);
    // The last column, written after the row's fields ([`row_notes`]): text.
    kinds.insert(NOTES.into(), columns::Kind::Str);
    kinds
}

/// The name of the `notes` column ([`row_notes`]).
pub const NOTES: &str = "notes";

/// The outputs of a finished study in `dir`: those its summary records and those present.
pub(super) fn recorded_outputs<'a>(
    dir: &'a Path,
    files: &'a BTreeMap<String, String>,
) -> impl Iterator<Item = &'static str> + 'a {
    OUTPUTS
        .iter()
        .copied()
        .filter(move |f| files.contains_key(*f) || dir.join(f).exists())
}
