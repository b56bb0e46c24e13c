//! The figures of the tool commands `uf`, `aging` and `cell`, with their inputs checked: the
//! CLI prints them, the Python package returns them.

use serde::Serialize;

use crate::design::Design;
use crate::error::{Error, Result};
use crate::model::{aging, battery};
use crate::params::KELVIN_OFFSET;

/// The WLTP utility factor at `km` (Sub-Annex 8 Appendix 5) with normalisation distance `dn_km`.
pub fn utility_factor(km: f64, dn_km: f64) -> Result<f64> {
    if !(km.is_finite() && km >= 0.0) {
        return Err(Error::Usage(format!(
            "--km must be a distance >= 0, got {km}"
        )));
    }
    if !(dn_km.is_finite() && dn_km > 0.0) {
        return Err(Error::Usage(format!("--dn-km must be > 0, got {dn_km}")));
    }
    Ok(crate::procedure::utility_factor(km, dn_km))
}

/// The aging law's figures for one cell at a constant C-rate and temperature.
#[derive(Clone, Debug, Serialize)]
pub struct AgingFigures {
    pub c_rate: f64,
    pub temp_c: f64,
    pub c_nom: f64,
    pub t_nom_c: f64,
    pub capacity_ah: f64,
    pub eol_pct: f64,
    /// Wang et al.'s pre-exponential factor B(c).
    pub b_factor: f64,
    /// Ah throughput to end of life.
    pub gamma_ah: f64,
    /// The severity factor against the nominal C-rate and temperature.
    pub severity: f64,
    /// The directions the throughput counts (`aging.throughput_directions`): 2, charge moved
    /// both ways; 1, the charge drawn only.
    pub throughput_directions: f64,
    /// Equivalent full cycles to end of life: Gamma over the charge one cycle moves, twice the
    /// capacity with both directions counted, once with one.
    pub equivalent_full_cycles: f64,
    /// Inputs outside the law's fitted ranges (an extrapolation), one sentence each.
    #[serde(skip)]
    pub warnings: Vec<String>,
}

/// [`AgingFigures`] of the inputs, checked (each named by its CLI flag).
pub fn aging_figures(
    c_rate: f64,
    temp_c: f64,
    c_nom: f64,
    t_nom_c: f64,
    capacity_ah: f64,
    eol_pct: f64,
    throughput_directions: f64,
) -> Result<AgingFigures> {
    let bad = |m: String| Err(Error::Usage(m));
    if throughput_directions != 1.0 && throughput_directions != 2.0 {
        return bad(format!(
            "--throughput-directions must be 1 (the charge drawn) or 2 (both directions), got {throughput_directions}"
        ));
    }
    for (name, v) in [
        ("--c-rate", c_rate),
        ("--c-nom", c_nom),
        ("--capacity-ah", capacity_ah),
        ("--eol-pct", eol_pct),
    ] {
        if !(v.is_finite() && v > 0.0) {
            return bad(format!("{name} must be a number > 0, got {v}"));
        }
    }
    for (name, v) in [("--temp-c", temp_c), ("--t-nom-c", t_nom_c)] {
        if !(v.is_finite() && v > -73.0 && v < 126.0) {
            return bad(format!("{name} must be between -73 and 126 °C, got {v}"));
        }
    }
    if eol_pct >= 100.0 {
        return bad(format!("--eol-pct must be below 100, got {eol_pct}"));
    }
    let mut warnings = Vec::new();
    let (lo, hi) = aging::FIT_C_RATE;
    for (name, v) in [("--c-rate", c_rate), ("--c-nom", c_nom)] {
        if !(lo..=hi).contains(&v) {
            warnings.push(format!("{name} {v} is outside {lo} to {hi} C, the C-rates Wang et al. fitted: B(c) is held at its value at {} C", if v < lo { lo } else { hi }));
        }
    }
    let (lo, hi) = aging::FIT_TEMP_C;
    for (name, v) in [("--temp-c", temp_c), ("--t-nom-c", t_nom_c)] {
        if !(lo..=hi).contains(&v) {
            warnings.push(format!("{name} {v} is outside {lo} to {hi} °C, the temperatures the law was fitted to: the result is an extrapolation"));
        }
    }
    let t = temp_c + KELVIN_OFFSET;
    let tn = t_nom_c + KELVIN_OFFSET;
    let gamma_ah = aging::gamma_ah(c_rate, t, eol_pct);
    Ok(AgingFigures {
        c_rate,
        temp_c,
        c_nom,
        t_nom_c,
        capacity_ah,
        eol_pct,
        b_factor: aging::b_factor(c_rate),
        gamma_ah,
        severity: aging::severity(c_rate, t, c_nom, tn),
        throughput_directions,
        equivalent_full_cycles: gamma_ah / (throughput_directions * capacity_ah),
        warnings,
    })
}

/// The most one-second steps a constant-current cell run takes.
pub const CELL_MAX_STEPS: usize = 10_000_000;

/// One cell of the design's first variant under constant current from rest, in 1 s steps, at
/// the design's `battery.cell_temp_c` (`battery::constant_current_run`), the C-rate checked.
pub fn cell_run(design: &Design, c_rate: f64, charge: bool) -> Result<battery::CellRun> {
    if !(c_rate.is_finite() && c_rate > 0.0) {
        return Err(Error::Usage(format!(
            "--c-rate must be a number > 0, got {c_rate}"
        )));
    }
    // The run's steps, bounded before it starts: at most the whole charge at this current, one
    // step per second (with three arrays of them in memory).
    let steps = 3600.0 / c_rate;
    if steps > CELL_MAX_STEPS as f64 {
        return Err(Error::Usage(format!(
            "--c-rate {c_rate}: a run would take up to about {steps:.3e} one-second steps (the whole charge at {c_rate} C), more than the cap of {CELL_MAX_STEPS} (about {}, {:.1} days of constant current); give a C-rate of at least {:.2e}",
            crate::memory::human(steps * 24.0),
            steps / 86_400.0,
            3600.0 / CELL_MAX_STEPS as f64
        )));
    }
    let p = design.variants[0].params;
    Ok(battery::constant_current_run(
        &design.powertrain.cell,
        p.cell_capacity_ah,
        p.cell_v_min,
        p.cell_v_max,
        c_rate,
        charge,
        1.0,
        p.cell_temp_k,
    ))
}

/// A cell run as `hevsweep cell --json` writes it: `c_rate`, `current_a`, the per-step `soc`,
/// `voltage_v` and `ah`, `total_ah` and `stop_reason`.
pub fn cell_json(c_rate: f64, run: &battery::CellRun) -> serde_json::Value {
    serde_json::json!({
        "c_rate": c_rate,
        "current_a": run.current_a,
        "soc": run.soc,
        "voltage_v": run.voltage_v,
        "ah": run.ah,
        "total_ah": run.total_ah,
        "stop_reason": run.stop_reason.label(),
    })
}

/// The cell temperatures a current profile may give (°C, inclusive).
pub const PROFILE_TEMP_RANGE_C: (f64, f64) = (-60.0, 100.0);

/// A current profile read from a CSV file ([`read_current_profile`]).
#[derive(Clone, Debug, PartialEq)]
pub struct CurrentProfile {
    /// Time of each row (s, strictly increasing).
    pub time_s: Vec<f64>,
    /// Current of each row (A, positive = charge, as in the measured data).
    pub current_a: Vec<f64>,
    /// The cell's temperature at each row (°C), where the file has a `temp_c` column.
    pub temp_c: Option<Vec<f64>>,
}

/// A current profile read from a CSV file: the `time_s` column (s, strictly increasing), the
/// `current_a` column (A, positive = charge, as in the measured data) and optionally the cell
/// temperature `temp_c` (°C, within [`PROFILE_TEMP_RANGE_C`]); other columns are ignored. At
/// least 2 rows.
pub fn read_current_profile(path: &std::path::Path) -> Result<CurrentProfile> {
    let bytes = crate::input::read_capped(path, crate::input::MAX_TABLE_BYTES)
        .map_err(|e| Error::input(path, format!("cannot read the file: {e}")))?;
    let text = std::str::from_utf8(&bytes)
        .map_err(|e| Error::input(path, format!("not UTF-8 text: {e}")))?;
    let rows = crate::csvtext::rows(text)
        .map_err(|(line, e)| Error::input(path, format!("line {line}: malformed CSV: {e}")))?;
    let Some(header) = rows.first() else {
        return Err(Error::input(path, "empty: no header row"));
    };
    let column = |name: &str| {
        header.cells.iter().position(|c| c == name).ok_or_else(|| {
            Error::input(
                path,
                format!(
                    "line {}: no column '{name}' in the header (it needs time_s and current_a)",
                    header.line
                ),
            )
        })
    };
    let (ct, ci) = (column("time_s")?, column("current_a")?);
    let c_temp = column("temp_c").ok();
    let (mut t, mut i, mut temp) = (Vec::new(), Vec::new(), Vec::new());
    for row in &rows[1..] {
        let value = |col: usize, name: &str| -> Result<f64> {
            let cell = row.cells.get(col).map(String::as_str).unwrap_or("");
            cell.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| {
                    Error::input(
                        path,
                        format!(
                            "line {}, column {} ({name}): '{}' is not a finite number",
                            row.line,
                            col + 1,
                            crate::input::shown(cell)
                        ),
                    )
                })
        };
        let (tk, ik) = (value(ct, "time_s")?, value(ci, "current_a")?);
        if let Some(&prev) = t.last() {
            if tk <= prev {
                return Err(Error::input(
                    path,
                    format!(
                        "line {}, column {} (time_s): {tk} s does not follow {prev} s: the times must increase",
                        row.line,
                        ct + 1
                    ),
                ));
            }
        }
        if let Some(c) = c_temp {
            let v = value(c, "temp_c")?;
            let (lo, hi) = PROFILE_TEMP_RANGE_C;
            if !(lo..=hi).contains(&v) {
                return Err(Error::input(
                    path,
                    format!(
                        "line {}, column {} (temp_c): {v} °C is outside {lo} to {hi} °C",
                        row.line,
                        c + 1
                    ),
                ));
            }
            temp.push(v);
        }
        t.push(tk);
        i.push(ik);
    }
    if t.len() < 2 {
        return Err(Error::input(
            path,
            format!(
                "the profile needs at least 2 rows (one interval), the file has {}",
                t.len()
            ),
        ));
    }
    Ok(CurrentProfile {
        time_s: t,
        current_a: i,
        temp_c: c_temp.map(|_| temp),
    })
}

/// One cell of the design's first variant through the current profile in `path`
/// ([`read_current_profile`]; `battery::profile_run`), from `soc_initial` (default the design's
/// `battery.soc_initial`) at rest, at the profile's `temp_c` where it has one, else at the
/// design's `battery.cell_temp_c` (the resistances' temperature, 4.31).
pub fn cell_profile(
    design: &Design,
    path: &std::path::Path,
    soc_initial: Option<f64>,
) -> Result<battery::ProfileRun> {
    let p = design.variants[0].params;
    let soc0 = soc_initial.unwrap_or(p.soc_initial);
    if !(0.0..=1.0).contains(&soc0) {
        return Err(Error::Usage(format!(
            "--soc-initial must be between 0 and 1, got {soc0}"
        )));
    }
    let profile = read_current_profile(path)?;
    // The file's sign (positive = charge) to the model's (positive = discharge).
    let i_model: Vec<f64> = profile.current_a.iter().map(|i| -i).collect();
    let temp_k: Vec<f64> = match &profile.temp_c {
        Some(c) => c.iter().map(|c| c + 273.15).collect(),
        None => vec![p.cell_temp_k; profile.time_s.len()],
    };
    Ok(battery::profile_run(
        &design.powertrain.cell,
        p.cell_capacity_ah,
        p.cell_v_min,
        p.cell_v_max,
        soc0,
        &profile.time_s,
        &i_model,
        &temp_k,
    ))
}

/// A profile run as `hevsweep cell --profile --json` writes it: arrays `time_s`, `voltage_v`,
/// `soc`, and `stop_reason`.
pub fn cell_profile_json(run: &battery::ProfileRun) -> serde_json::Value {
    serde_json::json!({
        "time_s": run.time_s,
        "voltage_v": run.voltage_v,
        "soc": run.soc,
        "stop_reason": run.stop_reason.label(),
    })
}
