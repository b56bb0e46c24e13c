//! Drive cycles: speed traces read from CSV, and the per-step view the backward model takes of them.
//!
//! A cycle is a list of samples (t_i, v_i, grade_i) as in MODEL.md "Time discretisation (backward
//! quasi-static)". Step i runs from sample i to sample i + 1; [`Cycle::step_inputs`] turns the
//! samples into the step mean speed, acceleration and grade that the model uses.
//!
//! Accepted file format (see also cycles/README.md):
//! - CSV text with one header row; `time_s` is required, plus exactly one of `speed_kmh` or
//!   `speed_mps` (km/h are divided by 3.6), and optionally `grade` (rise/run, zero when absent).
//!   Any other column is an error, so that a misspelt header cannot be dropped without notice.
//! - An optional `phase` column numbers the cycle's phases (whole numbers from 1, never falling,
//!   each one step up from the last: the WLTC's low, medium, high and extra-high phases are
//!   1 to 4). A sample belongs to the phase that ends with it; step i belongs to the phase of its
//!   end sample i + 1. A cycle without the column is one phase.
//! - Lines whose first non-blank character is `#` are comments, also before the header; blank
//!   lines are skipped; whitespace around names and values is trimmed.
//! - Times must be finite and strictly increasing (MODEL.md: dt > 0, not necessarily 1 s);
//!   speeds finite, >= 0 and at most 500 km/h; grades finite with |grade| <= 1; two samples at least.
//!
//! Every error is an [`Error::input`] naming the file and, where there is one, the 1-based line.

use std::path::Path;

use crate::error::{Error, Result};

/// Highest speed accepted in a trace, km/h. Anything faster is taken for a unit mistake.
const MAX_SPEED_KMH: f64 = 500.0;
/// Largest accepted |grade| (rise/run): a 45 degree slope.
const MAX_ABS_GRADE: f64 = 1.0;
/// Time steps outside [MIN_SOUND_DT_S, MAX_SOUND_DT_S] are run with a warning.
const MIN_SOUND_DT_S: f64 = 0.01;
const MAX_SOUND_DT_S: f64 = 1.0;

/// A drive cycle: sample times, speeds and grades, all of equal length (two samples at least).
#[derive(Clone, Debug, PartialEq)]
pub struct Cycle {
    pub name: String,
    pub time_s: Vec<f64>,
    pub speed_mps: Vec<f64>,
    pub grade: Vec<f64>,
    /// The phase number of each sample (from 1), or empty: the whole cycle is one phase.
    pub phase: Vec<u32>,
}

/// What one step of the backward model sees (MODEL.md "Time discretisation"): step i spans t_i -> t_{i+1};
/// v = (v_i + v_{i+1})/2, a = (v_{i+1} - v_i)/dt, grade = grade_i (the step's start value).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepInput {
    pub dt_s: f64,
    pub v_mps: f64,
    pub a_mps2: f64,
    pub grade: f64,
}

/// The unit of the speed column found in the header.
#[derive(Clone, Copy, PartialEq)]
enum SpeedUnit {
    Kmh,
    Mps,
}

/// Where each known column sits in a row.
struct Columns {
    count: usize,
    time: usize,
    speed: usize,
    unit: SpeedUnit,
    grade: Option<usize>,
    phase: Option<usize>,
}

impl Cycle {
    /// Reads and checks a CSV trace; the cycle's name is the file stem.
    pub fn load(path: &Path) -> Result<Cycle> {
        let bytes = crate::input::read_capped(path, crate::input::MAX_TABLE_BYTES)
            .map_err(|e| Error::input(path, format!("cannot read: {e}")))?;
        let text = match std::str::from_utf8(&bytes) {
            Ok(t) => t,
            Err(e) => {
                let line = 1 + bytes[..e.valid_up_to()]
                    .iter()
                    .filter(|&&b| b == b'\n')
                    .count();
                return Err(Error::input(
                    path,
                    format!(
                        "line {line}: not UTF-8 text (invalid byte at offset {})",
                        e.valid_up_to()
                    ),
                ));
            }
        };
        let mut cycle = parse_text(&path.display().to_string(), text)?;
        cycle.name = stem_of(path);
        for w in cycle.warnings() {
            crate::warn::emit(&format!("{}: {w}", path.display()));
        }
        Ok(cycle)
    }

    /// Time steps the model takes but should not be trusted with: below 0.01 s (a unit mistake,
    /// or numerical noise of the step's acceleration) or above 1 s (coarse steps average the
    /// C-rate over the step, which changes the aging figures: 10 s steps on the WLTC give about
    /// 24 % more cycles to end of life than its own 1 s).
    pub fn warnings(&self) -> Vec<String> {
        let mut out = Vec::new();
        let dts: Vec<(f64, f64)> = self
            .time_s
            .windows(2)
            .map(|w| (w[1] - w[0], w[0]))
            .collect();
        let min = dts
            .iter()
            .copied()
            .fold((f64::INFINITY, 0.0), |a, b| if b.0 < a.0 { b } else { a });
        let max = dts
            .iter()
            .copied()
            .fold((0.0, 0.0), |a, b| if b.0 > a.0 { b } else { a });
        if min.0 < MIN_SOUND_DT_S {
            out.push(format!(
                "a time step of {:.2e} s (from t = {} s) is below {MIN_SOUND_DT_S} s: accelerations over it are numerical noise",
                min.0, min.1
            ));
        }
        if self.distance_m() <= 0.0 {
            out.push(
                "the cycle covers no distance: its per-distance figures (fuel_l_per_100km, elec_kwh_per_100km, km_to_eol) are undefined and written as NaN".into(),
            );
        }
        if max.0 > MAX_SOUND_DT_S + 1e-9 {
            out.push(format!(
                "a time step of {} s (from t = {} s) is above {MAX_SOUND_DT_S} s: coarse steps average the C-rate and change the aging figures (cycles and km to end of life)",
                max.0, max.1
            ));
        }
        out
    }

    /// Same rules as [`Cycle::load`] for text already in memory. Errors name `file_label`; the
    /// cycle's name is the stem of `file_label` read as a path ("a/b.csv" gives "b").
    pub fn parse(file_label: &str, text: &str) -> Result<Cycle> {
        let mut cycle = parse_text(file_label, text)?;
        cycle.name = stem_of(Path::new(file_label));
        Ok(cycle)
    }

    /// A flat trace for tests: `samples` samples `dt_s` apart from t = 0, all at `speed_mps`, grade 0.
    ///
    /// Panics unless `samples >= 2`, `dt_s` is finite and > 0 and `speed_mps` is finite and >= 0
    /// (the same invariants a loaded file must meet).
    pub fn constant(name: &str, dt_s: f64, samples: usize, speed_mps: f64) -> Cycle {
        assert!(
            samples >= 2,
            "Cycle::constant needs at least two samples, got {samples}"
        );
        assert!(
            dt_s.is_finite() && dt_s > 0.0,
            "Cycle::constant needs dt_s > 0, got {dt_s}"
        );
        assert!(
            speed_mps.is_finite() && speed_mps >= 0.0,
            "Cycle::constant needs a finite speed >= 0, got {speed_mps}"
        );
        Cycle {
            name: name.to_string(),
            time_s: (0..samples).map(|i| i as f64 * dt_s).collect(),
            speed_mps: vec![speed_mps; samples],
            grade: vec![0.0; samples],
            phase: Vec::new(),
        }
    }

    /// `n` copies back to back, named "<name>_x<n>". Copy j + 1 starts one first-step dt
    /// (t_1 - t_0) after the last sample of copy j, so the joint is an ordinary step.
    ///
    /// Panics if `n == 0` (a cycle cannot be empty).
    pub fn repeat(&self, n: usize) -> Cycle {
        assert!(n >= 1, "Cycle::repeat needs n >= 1");
        let t0 = self.time_s[0];
        let first_dt = self.time_s[1] - t0;
        let period = self.time_s[self.time_s.len() - 1] - t0 + first_dt;
        let len = self.time_s.len() * n;
        let mut time_s = Vec::with_capacity(len);
        let mut speed_mps = Vec::with_capacity(len);
        let mut grade = Vec::with_capacity(len);
        let mut phase = Vec::with_capacity(if self.phase.is_empty() { 0 } else { len });
        let n_phases = self.phase.last().copied().unwrap_or(1);
        for j in 0..n {
            let shift = j as f64 * period;
            time_s.extend(self.time_s.iter().map(|t| t + shift));
            speed_mps.extend_from_slice(&self.speed_mps);
            grade.extend_from_slice(&self.grade);
            phase.extend(self.phase.iter().map(|k| k + j as u32 * n_phases));
        }
        Cycle {
            name: format!("{}_x{n}", self.name),
            time_s,
            speed_mps,
            grade,
            phase,
        }
    }

    /// The steps of each phase, in order: `(phase number, steps)`; one phase of every step for a
    /// cycle without a `phase` column. Phases without a step (a phase of one sample that starts
    /// the cycle) are left out.
    pub fn phase_steps(&self) -> Vec<(u32, std::ops::Range<usize>)> {
        let n = self.steps();
        if self.phase.is_empty() {
            return vec![(1, 0..n)];
        }
        let mut out: Vec<(u32, std::ops::Range<usize>)> = Vec::new();
        for i in 0..n {
            let k = self.phase[i + 1];
            match out.last_mut() {
                Some((last, r)) if *last == k => r.end = i + 1,
                _ => out.push((k, i..i + 1)),
            }
        }
        out
    }

    /// The cycle cut into its phases, each a cycle of its own (named "<name>_p<k>") whose steps
    /// are the phase's steps: phase k runs from the last sample of phase k - 1 to its own last
    /// sample, so the phases' steps together are the cycle's.
    pub fn phases(&self) -> Vec<Cycle> {
        self.phase_steps()
            .into_iter()
            .map(|(k, r)| self.samples(r.start..r.end + 1, format!("{}_p{k}", self.name)))
            .collect()
    }

    /// The samples `r` (in range) as a cycle of their own named `name`, of one phase.
    pub fn samples(&self, r: std::ops::Range<usize>, name: String) -> Cycle {
        Cycle {
            name,
            time_s: self.time_s[r.clone()].to_vec(),
            speed_mps: self.speed_mps[r.clone()].to_vec(),
            grade: self.grade[r].to_vec(),
            phase: Vec::new(),
        }
    }

    /// Number of steps: one fewer than the samples.
    pub fn steps(&self) -> usize {
        self.time_s.len().saturating_sub(1)
    }

    /// The inputs of every step, in order (MODEL.md "Time discretisation").
    pub fn step_inputs(&self) -> Vec<StepInput> {
        (0..self.steps())
            .map(|i| {
                let dt_s = self.time_s[i + 1] - self.time_s[i];
                let (v0, v1) = (self.speed_mps[i], self.speed_mps[i + 1]);
                StepInput {
                    dt_s,
                    v_mps: 0.5 * (v0 + v1),
                    a_mps2: (v1 - v0) / dt_s,
                    grade: self.grade[i],
                }
            })
            .collect()
    }

    /// Time from the first to the last sample, s.
    pub fn duration_s(&self) -> f64 {
        match (self.time_s.first(), self.time_s.last()) {
            (Some(a), Some(b)) => b - a,
            _ => 0.0,
        }
    }

    /// Distance driven, m: the sum over steps of the step mean speed times dt (the trapezoid rule).
    pub fn distance_m(&self) -> f64 {
        self.step_inputs().iter().map(|s| s.v_mps * s.dt_s).sum()
    }

    /// Highest sampled speed, m/s.
    pub fn max_speed_mps(&self) -> f64 {
        self.speed_mps.iter().copied().fold(0.0, f64::max)
    }
}

/// Every *.csv in dir, sorted by file name, each loaded (first error returned).
pub fn load_dir(dir: &Path) -> Result<Vec<Cycle>> {
    let entries = std::fs::read_dir(dir)
        .map_err(|e| Error::input(dir, format!("cannot read directory: {e}")))?;
    let mut files = Vec::new();
    for entry in entries {
        let entry =
            entry.map_err(|e| Error::input(dir, format!("cannot read directory entry: {e}")))?;
        let path = entry.path();
        if path.extension().is_some_and(|x| x == "csv") && path.is_file() {
            files.push(path);
        }
    }
    files.sort_by(|a, b| a.file_name().cmp(&b.file_name()));
    files.iter().map(|p| Cycle::load(p)).collect()
}

fn stem_of(path: &Path) -> String {
    path.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// The shared parser behind `load` and `parse`; `file` labels every error.
fn parse_text(file: &str, text: &str) -> Result<Cycle> {
    let err = |line: u64, msg: String| line_error(file, line, msg);
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);

    let last_file_line = check_text_lines(file, text)?.max(1);
    let rows =
        crate::csvtext::rows(text).map_err(|(line, e)| err(line, format!("not valid CSV: {e}")))?;
    let mut records = rows.iter();

    let Some(header) = records.next() else {
        return Err(err(
            last_file_line,
            "no header row: missing columns time_s and speed_kmh or speed_mps".to_string(),
        ));
    };
    let cols = read_header(&header.cells).map_err(|m| err(header.line, m))?;

    let mut time_s: Vec<f64> = Vec::new();
    let mut speed_mps: Vec<f64> = Vec::new();
    let mut grade: Vec<f64> = Vec::new();
    let mut phase: Vec<u32> = Vec::new();
    let mut last_line = header.line;
    for row in records {
        last_line = row.line;
        let sample = parse_sample(file, header, &cols, row, time_s.last(), phase.last())?;
        if let Some(k) = sample.phase {
            phase.push(k);
        }
        time_s.push(sample.t);
        speed_mps.push(sample.v);
        grade.push(sample.g);
    }

    if time_s.len() < 2 {
        return Err(err(
            last_line,
            format!(
                "fewer than two samples ({} found), no step to simulate",
                time_s.len()
            ),
        ));
    }
    Ok(Cycle {
        name: String::new(),
        time_s,
        speed_mps,
        grade,
        phase,
    })
}

/// An error of a cycle file at a line.
fn line_error(file: &str, line: u64, msg: String) -> Error {
    Error::input(file, format!("line {line}: {msg}"))
}

/// Refuses control characters (this is not a text table at all); the number of lines.
fn check_text_lines(file: &str, text: &str) -> Result<u64> {
    // Control characters mean this is not a text table at all.
    let mut line_count = 0u64;
    for (idx, line) in text.lines().enumerate() {
        let line_no = idx as u64 + 1;
        line_count = line_no;
        if let Some(c) = line
            .chars()
            .find(|c| c.is_control() && *c != '\t' && *c != '\r')
        {
            return Err(line_error(
                file,
                line_no,
                format!(
                    "binary data, not CSV text (control character U+{:04X})",
                    c as u32
                ),
            ));
        }
    }
    Ok(line_count)
}

/// One checked sample of a cycle file: time (s), speed (m/s), grade and phase.
struct Sample {
    t: f64,
    v: f64,
    g: f64,
    phase: Option<u32>,
}

/// A data row as a sample, checked against the previous sample's time and phase.
fn parse_sample(
    file: &str,
    header: &crate::csvtext::Row,
    cols: &Columns,
    row: &crate::csvtext::Row,
    prev_time: Option<&f64>,
    prev_phase: Option<&u32>,
) -> Result<Sample> {
    let err = |line: u64, msg: String| line_error(file, line, msg);
    let (line, record) = (row.line, &row.cells);
    if record.len() != cols.count {
        return Err(err(
            line,
            format!(
                "expected {} fields as in the header, found {}",
                cols.count,
                record.len()
            ),
        ));
    }
    let number = |idx: usize| -> Result<f64> {
        let raw = &record[idx];
        raw.parse::<f64>().map_err(|_| {
            err(
                line,
                format!(
                    "non-numeric value \"{}\" in column {}",
                    crate::input::shown(raw),
                    &header.cells[idx]
                ),
            )
        })
    };

    let t = number(cols.time)?;
    if !t.is_finite() {
        return Err(err(line, format!("time_s {t} is not finite")));
    }
    if let Some(&prev) = prev_time {
        if t <= prev {
            return Err(err(
                line,
                format!("time_s {t} is not strictly increasing (previous sample at {prev})"),
            ));
        }
    }

    let v = check_speed(file, line, number(cols.speed)?, cols.unit)?;

    let g = match cols.grade {
        Some(idx) => number(idx)?,
        None => 0.0,
    };
    if !g.is_finite() {
        return Err(err(line, format!("grade {g} is not finite")));
    }
    if g.abs() > MAX_ABS_GRADE {
        return Err(err(
            line,
            format!("grade {g} exceeds |grade| <= {MAX_ABS_GRADE}"),
        ));
    }

    let phase = match cols.phase {
        Some(idx) => Some(check_phase(file, line, &record[idx], prev_phase)?),
        None => None,
    };
    Ok(Sample { t, v, g, phase })
}

/// A row's speed in the file's `speed_unit`, checked (finite, not negative, not above
/// `MAX_SPEED_KMH`), in m/s.
fn check_speed(file: &str, line: u64, raw_speed: f64, speed_unit: SpeedUnit) -> Result<f64> {
    let err = |line: u64, msg: String| line_error(file, line, msg);
    let unit = match speed_unit {
        SpeedUnit::Kmh => "km/h",
        SpeedUnit::Mps => "m/s",
    };
    if raw_speed.is_nan() {
        return Err(err(line, "speed is NaN".to_string()));
    }
    if raw_speed.is_infinite() {
        return Err(err(line, format!("speed {raw_speed} is not finite")));
    }
    if raw_speed < 0.0 {
        return Err(err(line, format!("negative speed {raw_speed} {unit}")));
    }
    // Compare in the file's own unit so that exactly 500 km/h is not lost to rounding.
    let (v, kmh) = match speed_unit {
        SpeedUnit::Kmh => (raw_speed / 3.6, raw_speed),
        SpeedUnit::Mps => (raw_speed, raw_speed * 3.6),
    };
    if kmh > MAX_SPEED_KMH {
        return Err(err(
            line,
            format!("speed {raw_speed} {unit} is above {MAX_SPEED_KMH} km/h"),
        ));
    }
    Ok(v)
}

/// A row's phase `raw`: a whole number >= 1 that starts at 1 and goes up one at a time.
fn check_phase(file: &str, line: u64, raw: &str, prev_phase: Option<&u32>) -> Result<u32> {
    let err = |line: u64, msg: String| line_error(file, line, msg);
    let k: u32 = raw.parse().ok().filter(|k| *k >= 1).ok_or_else(|| {
        err(
            line,
            format!(
                "phase \"{}\" is not a whole number >= 1",
                crate::input::shown(raw)
            ),
        )
    })?;
    let expected = match prev_phase {
        None => k == 1,
        Some(&prev) => k == prev || k == prev + 1,
    };
    if !expected {
        return Err(err(
            line,
            format!(
                "phase {k} out of order (phases start at 1 and go up one at a time; previous {})",
                prev_phase.copied().unwrap_or(0)
            ),
        ));
    }
    Ok(k)
}

/// Finds the known columns in the header row; the message names any missing or unknown column.
fn read_header(header: &[String]) -> std::result::Result<Columns, String> {
    let (mut time, mut kmh, mut mps, mut grade, mut phase) = (None, None, None, None, None);
    for (idx, name) in header.iter().enumerate() {
        let slot = match name.as_str() {
            "time_s" => &mut time,
            "speed_kmh" => &mut kmh,
            "speed_mps" => &mut mps,
            "grade" => &mut grade,
            "phase" => &mut phase,
            other => {
                return Err(format!(
                "unknown column \"{}\" (accepted: time_s, speed_kmh or speed_mps, grade, phase)",
                crate::input::shown(other)
            ))
            }
        };
        if slot.is_some() {
            return Err(format!("duplicate column \"{name}\""));
        }
        *slot = Some(idx);
    }
    let time = time.ok_or_else(|| "missing column time_s".to_string())?;
    let (speed, unit) = match (kmh, mps) {
        (Some(i), None) => (i, SpeedUnit::Kmh),
        (None, Some(i)) => (i, SpeedUnit::Mps),
        (Some(_), Some(_)) => {
            return Err("both speed_kmh and speed_mps given; keep exactly one".to_string())
        }
        (None, None) => return Err("missing column speed_kmh or speed_mps".to_string()),
    };
    Ok(Columns {
        count: header.len(),
        time,
        speed,
        unit,
        grade,
        phase,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const TOL: f64 = 1e-12;

    /// Parses `text` expecting an error; checks the message names the label, the line and the problem.
    fn rejects(text: &str, line: u64, word: &str) {
        let label = "bad_trace.csv";
        let msg = match Cycle::parse(label, text) {
            Ok(c) => panic!("accepted a bad trace: {c:?}"),
            Err(e) => e.to_string(),
        };
        assert!(msg.contains(label), "no file label in: {msg}");
        assert!(
            msg.contains(&format!("line {line}:")),
            "no 'line {line}:' in: {msg}"
        );
        assert!(msg.contains(word), "no '{word}' in: {msg}");
    }

    fn shipped(name: &str) -> std::path::PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("cycles")
            .join(name)
    }

    #[test]
    fn kmh_is_divided_by_3_6() {
        let c = Cycle::parse("k.csv", "time_s,speed_kmh\n0,36\n1,72\n2,0\n").unwrap();
        assert_eq!(c.speed_mps, vec![10.0, 20.0, 0.0]);
        assert_eq!(c.grade, vec![0.0; 3]);
        assert_eq!(c.name, "k");
        let m = Cycle::parse("m.csv", "time_s,speed_mps\n0,36\n1,72\n").unwrap();
        assert_eq!(m.speed_mps, vec![36.0, 72.0]);
    }

    #[test]
    fn columns_in_any_order_with_comments_blanks_and_whitespace() {
        let text = "# made by hand\n\n  # indented comment\n grade , speed_mps , time_s \n\
                    0.01, 1.5, 0\n\n# mid comment\n  -0.02 ,2.5,  0.5  \r\n";
        let c = Cycle::parse("dir/x.csv", text).unwrap();
        assert_eq!(c.name, "x");
        assert_eq!(c.time_s, vec![0.0, 0.5]);
        assert_eq!(c.speed_mps, vec![1.5, 2.5]);
        assert_eq!(c.grade, vec![0.01, -0.02]);
    }

    #[test]
    fn step_inputs_by_hand() {
        // Samples (t, v, grade): (0, 0, 0.1), (2, 4, 0.2), (3, 1, 0.3), speeds in m/s.
        // Step 0: dt = 2 - 0 = 2; v = (0 + 4)/2 = 2; a = (4 - 0)/2 = 2; grade = 0.1 (start value).
        // Step 1: dt = 3 - 2 = 1; v = (4 + 1)/2 = 2.5; a = (1 - 4)/1 = -3; grade = 0.2.
        // The last sample's grade (0.3) starts no step and is not used.
        let c = Cycle::parse(
            "h.csv",
            "time_s,speed_mps,grade\n0,0,0.1\n2,4,0.2\n3,1,0.3\n",
        )
        .unwrap();
        assert_eq!(c.steps(), 2);
        let s = c.step_inputs();
        assert_eq!(
            s,
            vec![
                StepInput {
                    dt_s: 2.0,
                    v_mps: 2.0,
                    a_mps2: 2.0,
                    grade: 0.1
                },
                StepInput {
                    dt_s: 1.0,
                    v_mps: 2.5,
                    a_mps2: -3.0,
                    grade: 0.2
                },
            ]
        );
        assert_eq!(c.duration_s(), 3.0);
        assert_eq!(c.max_speed_mps(), 4.0);
    }

    #[test]
    fn distance_of_hand_made_trace() {
        // (t, v): (0, 0), (1, 2), (3, 2), (4, 0).
        // Steps: 1 s at 1 m/s = 1 m; 2 s at 2 m/s = 4 m; 1 s at 1 m/s = 1 m; total 6 m.
        let c = Cycle::parse("d.csv", "time_s,speed_mps\n0,0\n1,2\n3,2\n4,0\n").unwrap();
        assert!((c.distance_m() - 6.0).abs() < TOL, "{}", c.distance_m());
        // The same trace in km/h (x 3.6) gives the same metres.
        let k = Cycle::parse("d.csv", "time_s,speed_kmh\n0,0\n1,7.2\n3,7.2\n4,0\n").unwrap();
        assert!((k.distance_m() - 6.0).abs() < 1e-9, "{}", k.distance_m());
    }

    #[test]
    fn constant_trace() {
        let c = Cycle::constant("flat", 0.5, 5, 10.0);
        assert_eq!(c.name, "flat");
        assert_eq!(c.time_s, vec![0.0, 0.5, 1.0, 1.5, 2.0]);
        assert_eq!(c.speed_mps, vec![10.0; 5]);
        assert_eq!(c.grade, vec![0.0; 5]);
        assert_eq!(c.steps(), 4);
        assert!((c.distance_m() - 20.0).abs() < TOL);
        assert!(c
            .step_inputs()
            .iter()
            .all(|s| s.a_mps2 == 0.0 && s.v_mps == 10.0));
    }

    #[test]
    fn repeat_small_trace() {
        // (t, v): (10, 0), (12, 3), (13, 0): first dt = 2, so copies are 13 - 10 + 2 = 5 s apart.
        let c = Cycle::parse(
            "r.csv",
            "time_s,speed_mps,grade\n10,0,0\n12,3,0.05\n13,0,0\n",
        )
        .unwrap();
        let one = c.distance_m(); // 2 s at 1.5 + 1 s at 1.5 = 4.5 m
        assert!((one - 4.5).abs() < TOL);
        let r = c.repeat(3);
        assert_eq!(r.name, "r_x3");
        assert_eq!(
            r.time_s,
            vec![10.0, 12.0, 13.0, 15.0, 17.0, 18.0, 20.0, 22.0, 23.0]
        );
        assert_eq!(
            r.speed_mps,
            vec![0.0, 3.0, 0.0, 0.0, 3.0, 0.0, 0.0, 3.0, 0.0]
        );
        assert_eq!(
            r.grade,
            vec![0.0, 0.05, 0.0, 0.0, 0.05, 0.0, 0.0, 0.05, 0.0]
        );
        assert_eq!(r.steps(), 8);
        // The joints are standstill steps of 2 s, so the distance is exactly three times one copy.
        assert!((r.distance_m() - 3.0 * one).abs() < TOL);
        assert_eq!(r.duration_s(), 13.0);
        assert_eq!(c.repeat(1).time_s, c.time_s);
        assert_eq!(c.repeat(1).name, "r_x1");
    }

    #[test]
    fn rejects_wrong_field_count() {
        rejects("time_s,speed_kmh\n0,0\n1,2,3\n", 3, "fields");
        rejects("time_s,speed_kmh\n0,0\n1\n", 3, "fields");
    }

    #[test]
    fn rejects_binary_data() {
        rejects(
            "time_s,speed_kmh\n0,0\n\u{0}\u{1}\u{7f}\u{3}\n",
            3,
            "binary",
        );
    }

    #[test]
    fn rejects_missing_columns() {
        rejects("speed_kmh\n0\n1\n", 1, "missing column time_s");
        rejects(
            "time_s,grade\n0,0\n1,0\n",
            1,
            "missing column speed_kmh or speed_mps",
        );
        rejects("# only a comment\n\n", 2, "missing columns");
        rejects("", 1, "missing columns");
    }

    #[test]
    fn rejects_unknown_duplicate_and_double_speed_columns() {
        rejects(
            "# c\ntime_s,speed_kmh,grdae\n0,0,0\n1,1,0\n",
            2,
            "unknown column \"grdae\"",
        );
        rejects(
            "time_s,speed_kmh,time_s\n0,0,0\n1,1,1\n",
            1,
            "duplicate column \"time_s\"",
        );
        rejects(
            "time_s,speed_kmh,speed_mps\n0,0,0\n1,1,1\n",
            1,
            "both speed_kmh and speed_mps",
        );
    }

    #[test]
    fn rejects_non_numeric_values() {
        rejects(
            "time_s,speed_kmh\n0,0\n1,fast\n",
            3,
            "non-numeric value \"fast\"",
        );
        rejects(
            "time_s,speed_kmh\n0,0\n\n1s,3\n",
            4,
            "non-numeric value \"1s\"",
        );
        rejects(
            "time_s,speed_kmh,grade\n0,0,\n1,3,0\n",
            2,
            "non-numeric value \"\"",
        );
    }

    #[test]
    fn rejects_time_not_increasing() {
        rejects(
            "time_s,speed_kmh\n0,0\n1,1\n1,2\n",
            4,
            "not strictly increasing",
        );
        rejects(
            "time_s,speed_kmh\n0,0\n2,1\n1,2\n",
            4,
            "not strictly increasing",
        );
    }

    #[test]
    fn rejects_non_finite_time() {
        rejects(
            "time_s,speed_kmh\n0,0\ninf,1\n",
            3,
            "time_s inf is not finite",
        );
        rejects("time_s,speed_kmh\nNaN,0\n1,1\n", 2, "not finite");
    }

    #[test]
    fn rejects_bad_speeds() {
        rejects("time_s,speed_kmh\n0,0\n1,NaN\n", 3, "NaN");
        rejects("time_s,speed_mps\n0,0\n1,inf\n", 3, "not finite");
        rejects("time_s,speed_kmh\n0,0\n1,-0.5\n", 3, "negative speed");
        rejects("time_s,speed_kmh\n0,0\n1,500.1\n", 3, "above 500 km/h");
        // 139 m/s is 500.4 km/h.
        rejects("time_s,speed_mps\n0,0\n1,139\n", 3, "above 500 km/h");
        // The limit itself is accepted.
        assert!(Cycle::parse("ok.csv", "time_s,speed_kmh\n0,0\n1,500\n").is_ok());
    }

    #[test]
    fn rejects_bad_grades() {
        rejects(
            "time_s,speed_kmh,grade\n0,0,0\n1,1,inf\n",
            3,
            "grade inf is not finite",
        );
        rejects("time_s,speed_kmh,grade\n0,0,NaN\n1,1,0\n", 2, "not finite");
        rejects(
            "time_s,speed_kmh,grade\n0,0,0\n1,1,-1.5\n",
            3,
            "|grade| <= 1",
        );
        assert!(Cycle::parse("ok.csv", "time_s,speed_kmh,grade\n0,0,-1\n1,1,1\n").is_ok());
    }

    #[test]
    fn rejects_fewer_than_two_samples() {
        rejects("time_s,speed_kmh\n0,0\n", 2, "fewer than two samples");
        rejects("time_s,speed_kmh\n# none\n", 1, "fewer than two samples");
    }

    #[test]
    fn load_rejects_non_utf8_and_unreadable_files() {
        let dir = std::env::temp_dir().join(format!("cycle_test_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let bad = dir.join("latin1.csv");
        std::fs::write(&bad, b"time_s,speed_kmh\n0,0\n1,\xe9\n").unwrap();
        let msg = Cycle::load(&bad).unwrap_err().to_string();
        assert!(msg.contains("latin1.csv"), "{msg}");
        assert!(msg.contains("line 3:"), "{msg}");
        assert!(msg.contains("not UTF-8"), "{msg}");

        // A directory cannot be read as a file; neither can a path that does not exist.
        let missing = dir.join("no_such_cycle.csv");
        let msg = Cycle::load(&missing).unwrap_err().to_string();
        assert!(
            msg.contains("no_such_cycle.csv") && msg.contains("cannot read"),
            "{msg}"
        );
        let msg = Cycle::load(&dir).unwrap_err().to_string();
        assert!(msg.contains("cannot read"), "{msg}");

        // load_dir returns the first file's error, by file name.
        std::fs::write(dir.join("a_good.csv"), "time_s,speed_mps\n0,0\n1,1\n").unwrap();
        let msg = load_dir(&dir).unwrap_err().to_string();
        assert!(msg.contains("latin1.csv"), "{msg}");
        std::fs::remove_dir_all(&dir).unwrap();
        let msg = load_dir(&dir).unwrap_err().to_string();
        assert!(msg.contains("cannot read directory"), "{msg}");
    }

    #[test]
    fn load_shipped_wltc_class3b() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/cycles/wltc_class3b.csv");
        let c = Cycle::load(Path::new(path)).unwrap();
        assert_eq!(c.name, "wltc_class3b");
        assert_eq!(c.time_s.len(), 1801);
        assert_eq!(c.steps(), 1800);
        assert_eq!(c.duration_s(), 1800.0);
        let km = c.distance_m() / 1000.0;
        assert!((km - 23.27).abs() < 0.01, "{km} km");
        let vmax_kmh = c.max_speed_mps() * 3.6;
        assert!((vmax_kmh - 131.3).abs() < 1e-9, "{vmax_kmh} km/h");
    }

    #[test]
    fn load_dir_finds_the_seven_shipped_cycles() {
        let cycles = load_dir(&shipped("")).unwrap();
        let names: Vec<&str> = cycles.iter().map(|c| c.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "hwfet",
                "nedc",
                "udds",
                "wltc_class1",
                "wltc_class2",
                "wltc_class3a",
                "wltc_class3b"
            ]
        );
        for c in &cycles {
            assert!(c.steps() > 700 && c.distance_m() > 8000.0, "{}", c.name);
        }
    }

    /// Prints the table figures of cycles/README.md (run with --nocapture to see them).
    #[test]
    fn shipped_cycle_summary() {
        for c in load_dir(&shipped("")).unwrap() {
            println!(
                "| {} | {} s | {:.3} km | {:.1} km/h |",
                c.name,
                c.duration_s(),
                c.distance_m() / 1000.0,
                c.max_speed_mps() * 3.6
            );
            assert!(c.step_inputs().iter().all(|s| s.dt_s > 0.0));
        }
    }
}
