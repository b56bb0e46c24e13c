//! The cell table fitted to measurements of A123 26650 LiFePO4 cells at 25 °C (the files of
//! designs/maps/measured/, described in its README), and the residuals of a table against them.
//!
//! The model it fits is the cell of MODEL.md "Battery" with its dynamics (4.24, 4.27 to 4.31):
//! U = OCV(SoC) + M h - v_rc - f(T) R0 I, one RC branch (R1 f(T), tau), a one-state hysteresis
//! (M, gamma) and the resistances' Arrhenius factor f(T) = exp(E (1/T - 1/T_ref)), T the cell's
//! measured surface temperature. Every sample is modelled from the one before with the states
//! carried exactly ([`model_voltages_v`]), so the fit is of the table the model then uses.
//!
//! Method (the numbers are the constants below):
//! 1. **Capacity** of the tested cells from the CC-CV charges: each starts at rest, empty, and
//!    ends full; its start SoC is where the dataset's OCV estimate (`ocv_plett`) meets the rest
//!    voltage before the charge, and its capacity is the Ah it charged over 1 - that SoC. The
//!    mean of the three is the capacity Q of every test (the OCV test's 2.591 Ah at C/30 is 4 %
//!    more than these cells hold).
//! 2. SoC of every sample by Coulomb counting over Q: the pulse and drive-cycle tests start full
//!    after a rest at 3.58-3.60 V (SoC 1); the CC-CV charges end full. Currents are scaled to the
//!    2.3 Ah ANR26650M1 by C-rate (I x 2.3 / Q), so resistances are the measured ones x Q / 2.3.
//! 3. **OCV and hysteresis** from the C/30 curves of the OCV test (IR-corrected): the half-gap
//!    G(SoC) is half the charge curve minus the discharge curve; M = m G, and the table's OCV is
//!    the discharge curve + m G, so that h = -1 (after a discharge) gives the discharge curve
//!    (made non-decreasing over SoC by a running maximum, which moves it by 0.1 mV at most).
//! 4. **Shape** from the pulse test (its C/1 discharge to SoC 0.5, the rest, the 20 A pulse
//!    train that warms the cell from 26 to 32 °C, the rest after): R0 for discharge and for
//!    charge, R1, tau, gamma, E and m, constant over SoC and current, by least squares over
//!    every sample of those steps (Levenberg-Marquardt from [`SHAPE_START`]).
//! 5. **Level** of the drive-cycle test's cell, from that test's part before its current
//!    profile (its C/1 discharge to SoC 0.5 and the rest after): R0 times the ratio of the
//!    voltage steps (U after - U before) / (I after - I before) at the end of the two tests' C/1
//!    discharges (same current, SoC and temperature, one sample apart), then R1 times the factor
//!    that best fits that discharge and rest (golden-section search). The profile itself is held
//!    out.
//! 6. The table: one resistance column (at the 20 A pulse current; R holds at every current),
//!    on the OCV test's SoC points; the dynamic columns and `r_arrhenius_k` constant over SoC.

use std::path::Path;

use crate::error::{Error, Result};
use crate::maps::{CellTable, Curve1};
use crate::model::battery;

/// Capacity of the design's ANR26650M1, Ah (the A123 specification sheet).
pub const TABLE_CAPACITY_AH: f64 = 2.3;
/// The measured current of the table's one resistance column, A of the tested cell: the pulse
/// test's 20 A; the table holds it x 2.3 / Q.
pub const COLUMN_MEASURED_A: f64 = 20.0;
/// Where the shape fit starts: R0 discharge and charge (Ω), R1 (Ω), tau (s), gamma (1/Ah),
/// E = E_a / R (K), m (the hysteresis' share of the half-gap). From the data README's first look
/// (10-11 mΩ steps, 14.7 mΩ after 10 s) and a hysteresis about half the C/30 gap.
pub const SHAPE_START: [f64; 7] = [0.0106, 0.0121, 0.0193, 33.3, 1.0, 3155.0, 0.5];
/// The Levenberg-Marquardt iterations at most, and the relative fall of the squared residual
/// below which it stops.
pub const LM_ITERATIONS: usize = 200;
pub const LM_TOLERANCE: f64 = 1e-12;
/// The bracket of the golden-section search for R1's level factor (step 5), and its width at
/// the end.
pub const LEVEL_BRACKET: (f64, f64) = (0.3, 3.0);
pub const LEVEL_TOLERANCE: f64 = 1e-7;

/// The data files, by name in the data folder.
pub const OCV_FILE: &str = "a123_m1b_ocv_25c.csv";
pub const CCCV_FILES: [&str; 3] = [
    "a123_m1b_cccv_1c_25c.csv",
    "a123_m1b_cccv_2c_25c.csv",
    "a123_m1b_cccv_4c_25c.csv",
];
pub const PULSE_FILE: &str = "a123_m1b_pulses_25c.csv";
pub const UDDS_FILE: &str = "a123_m1b_udds_25c.csv";

/// One measured sample, in the table's units: SoC, current (A of the 2.3 Ah cell, > 0
/// discharges, the model's sign), terminal voltage (V), cell temperature (K), and time since its
/// test step began (s).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sample {
    pub step: u32,
    pub t_in_step_s: f64,
    /// Time since the previous sample (0 for the first).
    pub dt_s: f64,
    pub soc: f64,
    pub i_a: f64,
    pub u_v: f64,
    pub temp_k: f64,
}

/// Where a test's SoC is anchored (step 2 of the method).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Anchor {
    /// Full (SoC 1) at the first sample.
    FullAtStart,
    /// Full at the last sample.
    FullAtEnd,
}

/// One row of a measured time series as in the file: time (s), step, current (A, > 0 charges),
/// terminal voltage (V), net charge in (chg_ah - dis_ah, Ah), surface temperature (°C).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Row {
    pub time_s: f64,
    pub step: u32,
    pub current_a: f64,
    pub voltage_v: f64,
    pub net_ah: f64,
    pub temp_c: f64,
}

/// The header index of each named column, or an error naming the file.
fn columns(path: &Path, header: &csv::StringRecord, names: &[&str]) -> Result<Vec<usize>> {
    names
        .iter()
        .map(|n| {
            header
                .iter()
                .position(|h| h == *n)
                .ok_or_else(|| Error::input(path, format!("line 1: no column '{n}' in the header")))
        })
        .collect()
}

fn number(path: &Path, line: usize, name: &str, cell: &str) -> Result<f64> {
    cell.trim()
        .parse::<f64>()
        .ok()
        .filter(|v| v.is_finite())
        .ok_or_else(|| {
            Error::input(
                path,
                format!("line {line}: {name} '{cell}' is not a finite number"),
            )
        })
}

fn records(path: &Path) -> Result<(csv::StringRecord, Vec<csv::StringRecord>)> {
    let mut reader = csv::Reader::from_path(path)
        .map_err(|e| Error::input(path, format!("cannot read the file: {e}")))?;
    let header = reader
        .headers()
        .map_err(|e| Error::input(path, format!("line 1: {e}")))?
        .clone();
    let mut rows = Vec::new();
    for (k, r) in reader.records().enumerate() {
        rows.push(r.map_err(|e| Error::input(path, format!("line {}: {e}", k + 2)))?);
    }
    if rows.is_empty() {
        return Err(Error::input(path, "no data rows"));
    }
    Ok((header, rows))
}

/// Reads a time series (columns time_s, step, current_a positive = charge, voltage_v, chg_ah,
/// dis_ah, temp_c) as it is in the file.
pub fn read_rows(path: &Path) -> Result<Vec<Row>> {
    let (header, rows) = records(path)?;
    let names = [
        "time_s",
        "step",
        "current_a",
        "voltage_v",
        "chg_ah",
        "dis_ah",
        "temp_c",
    ];
    let col = columns(path, &header, &names)?;
    let mut out = Vec::with_capacity(rows.len());
    for (k, r) in rows.iter().enumerate() {
        let mut v = [0.0; 7];
        for (j, name) in names.iter().enumerate() {
            v[j] = number(path, k + 2, name, r.get(col[j]).unwrap_or(""))?;
        }
        out.push(Row {
            time_s: v[0],
            step: v[1] as u32,
            current_a: v[2],
            voltage_v: v[3],
            net_ah: v[4] - v[5],
            temp_c: v[6],
        });
    }
    Ok(out)
}

/// A test's rows as samples in the table's units (step 2 of the method): SoC by Coulomb
/// counting over `capacity_ah` from the anchor, currents x 2.3 / `capacity_ah` in the model's
/// sign.
pub fn samples(rows: &[Row], anchor: Anchor, capacity_ah: f64) -> Vec<Sample> {
    let net0 = match anchor {
        Anchor::FullAtStart => rows[0].net_ah,
        Anchor::FullAtEnd => rows[rows.len() - 1].net_ah,
    };
    let scale = TABLE_CAPACITY_AH / capacity_ah;
    let mut out = Vec::with_capacity(rows.len());
    let mut step_start = (u32::MAX, rows[0].time_s);
    let mut t_prev = rows[0].time_s;
    for r in rows {
        if r.step != step_start.0 {
            step_start = (r.step, r.time_s);
        }
        out.push(Sample {
            step: r.step,
            t_in_step_s: r.time_s - step_start.1,
            dt_s: r.time_s - t_prev,
            soc: 1.0 + (r.net_ah - net0) / capacity_ah,
            i_a: -r.current_a * scale,
            u_v: r.voltage_v,
            temp_k: r.temp_c + 273.15,
        });
        t_prev = r.time_s;
    }
    out
}

/// The OCV test's curves over SoC (V): the IR-corrected C/30 discharge and charge curves and the
/// dataset's OCV estimate.
#[derive(Clone, Debug, PartialEq)]
pub struct OcvCurves {
    pub discharge: Curve1,
    pub charge: Curve1,
    pub estimate: Curve1,
}

/// Reads the OCV test's curves (columns soc, v_dis_C30_IRcorr, v_chg_C30_IRcorr, ocv_plett).
pub fn read_ocv(path: &Path) -> Result<OcvCurves> {
    let (header, rows) = records(path)?;
    let names = ["soc", "v_dis_C30_IRcorr", "v_chg_C30_IRcorr", "ocv_plett"];
    let col = columns(path, &header, &names)?;
    let mut v: [Vec<f64>; 4] = Default::default();
    for (k, r) in rows.iter().enumerate() {
        for j in 0..4 {
            v[j].push(number(path, k + 2, names[j], r.get(col[j]).unwrap_or(""))?);
        }
    }
    let curve =
        |y: &Vec<f64>| Curve1::new(v[0].clone(), y.clone()).map_err(|e| Error::input(path, e));
    Ok(OcvCurves {
        discharge: curve(&v[1])?,
        charge: curve(&v[2])?,
        estimate: curve(&v[3])?,
    })
}

/// The least SoC where a rising curve reaches `v` (linear between points; its first point where
/// `v` is below the curve, its last where above).
fn soc_where(c: &Curve1, v: f64) -> f64 {
    if v <= c.y[0] {
        return c.x[0];
    }
    for k in 1..c.x.len() {
        if c.y[k] >= v {
            let t = (v - c.y[k - 1]) / (c.y[k] - c.y[k - 1]);
            return c.x[k - 1] + t * (c.x[k] - c.x[k - 1]);
        }
    }
    c.x[c.x.len() - 1]
}

/// The capacity of one CC-CV charge (step 1 of the method): (the Ah it charged, its start SoC).
pub fn charge_capacity(rows: &[Row], ocv: &OcvCurves) -> (f64, f64) {
    let charged = rows[rows.len() - 1].net_ah - rows[0].net_ah;
    (charged, soc_where(&ocv.estimate, rows[0].voltage_v))
}

/// The measurements, read once, with the capacity they are counted over.
pub struct Data {
    pub ocv: OcvCurves,
    /// Q, Ah (step 1).
    pub capacity_ah: f64,
    pub cccv: Vec<Vec<Sample>>,
    pub pulses: Vec<Sample>,
    pub udds: Vec<Sample>,
}

/// Reads the data files from `dir` and counts their SoC over the capacity of step 1.
pub fn read_data(dir: &Path) -> Result<Data> {
    let ocv = read_ocv(&dir.join(OCV_FILE))?;
    let cccv_rows: Vec<Vec<Row>> = CCCV_FILES
        .iter()
        .map(|f| read_rows(&dir.join(f)))
        .collect::<Result<_>>()?;
    let mut q = 0.0;
    for (rows, f) in cccv_rows.iter().zip(CCCV_FILES) {
        let (charged, soc0) = charge_capacity(rows, &ocv);
        if !(charged > 0.0 && soc0 < 0.5) {
            return Err(Error::input(
                dir.join(f),
                format!("a CC-CV charge from empty should charge > 0 Ah from a start SoC below 0.5: {charged} Ah from SoC {soc0}"),
            ));
        }
        q += charged / (1.0 - soc0);
    }
    let capacity_ah = q / CCCV_FILES.len() as f64;
    let pulses = read_rows(&dir.join(PULSE_FILE))?;
    let udds = read_rows(&dir.join(UDDS_FILE))?;
    Ok(Data {
        cccv: cccv_rows
            .iter()
            .map(|r| samples(r, Anchor::FullAtEnd, capacity_ah))
            .collect(),
        pulses: samples(&pulses, Anchor::FullAtStart, capacity_ah),
        udds: samples(&udds, Anchor::FullAtStart, capacity_ah),
        ocv,
        capacity_ah,
    })
}

// The steps of the test programs (the data README): CC-CV charges: 2 = CC, 3 = CV; pulse test:
// 3 = C/1 discharge, 4 = rest, 5 = 20 A discharge pulses, 6 = 20 A charge pulses, 8 = rest;
// drive-cycle test: 3 = C/1 discharge, 4 = rest, 5 = the current profile (6 its rests).
const CC_STEP: u32 = 2;
const CV_STEP: u32 = 3;
const C1_STEP: u32 = 3;
const REST_STEP: u32 = 4;
const DISCHARGE_PULSE_STEP: u32 = 5;
const CHARGE_PULSE_STEP: u32 = 6;
const FINAL_REST_STEP: u32 = 8;
const PROFILE_STEP: u32 = 5;
const PROFILE_REST_STEP: u32 = 6;

/// The pulse test's steps the shape is fitted on (step 4 of the method).
pub const SHAPE_STEPS: [u32; 5] = [
    C1_STEP,
    REST_STEP,
    DISCHARGE_PULSE_STEP,
    CHARGE_PULSE_STEP,
    FINAL_REST_STEP,
];
/// The drive-cycle test's steps its level is fitted on (step 5).
pub const LEVEL_STEPS: [u32; 2] = [C1_STEP, REST_STEP];

/// The cell's parameters, constant over SoC and current (steps 4 and 5 of the method).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CellParams {
    pub r0_discharge_ohm: f64,
    pub r0_charge_ohm: f64,
    pub r1_ohm: f64,
    pub tau_s: f64,
    pub gamma_per_ah: f64,
    /// E_a / R of R0 and R1 (K).
    pub arrhenius_k: f64,
    /// m: M = m x the half-gap of the C/30 curves.
    pub hyst_share: f64,
}

impl CellParams {
    fn from_array(v: [f64; 7]) -> CellParams {
        CellParams {
            r0_discharge_ohm: v[0],
            r0_charge_ohm: v[1],
            r1_ohm: v[2],
            tau_s: v[3],
            gamma_per_ah: v[4],
            arrhenius_k: v[5],
            hyst_share: v[6],
        }
    }
}

/// The table of `p` (step 6 of the method) for a cell whose current scale is 2.3 / `capacity_ah`.
pub fn table_of(p: &CellParams, ocv: &OcvCurves, capacity_ah: f64) -> Result<CellTable> {
    let x = ocv.discharge.x.clone();
    let n = x.len();
    let half: Vec<f64> = (0..n)
        .map(|k| (0.5 * (ocv.charge.y[k] - ocv.discharge.y[k])).max(0.0))
        .collect();
    let m: Vec<f64> = half.iter().map(|g| p.hyst_share * g).collect();
    // The OCV may not fall with the SoC (the loader's rule): where the half-gap falls faster
    // than the discharge curve rises (by 0.1 mV near SoC 0.83), the running maximum.
    let mut u: Vec<f64> = (0..n).map(|k| ocv.discharge.y[k] + m[k]).collect();
    for k in 1..n {
        u[k] = u[k].max(u[k - 1]);
    }
    let curve = |y: Vec<f64>| Curve1::new(x.clone(), y).map_err(Error::Usage);
    let flat = |v: f64| curve(vec![v; n]);
    let current = COLUMN_MEASURED_A * TABLE_CAPACITY_AH / capacity_ah;
    CellTable::with_dynamics(
        curve(u)?,
        vec![current],
        vec![flat(p.r0_charge_ohm)?],
        vec![flat(p.r0_discharge_ohm)?],
        flat(p.r1_ohm)?,
        flat(p.tau_s)?,
        curve(m)?,
        flat(p.gamma_per_ah)?,
    )?
    .with_arrhenius(flat(p.arrhenius_k)?)
}

/// Model minus measured voltage (V) at the samples of `steps` of a test run through `table`.
fn errors(
    table: &CellTable,
    samples: &[Sample],
    anchor: Anchor,
    steps: &[u32],
    out: &mut Vec<f64>,
) {
    let v = model_voltages_v(table, samples, anchor);
    for (s, u) in samples.iter().zip(v) {
        if steps.contains(&s.step) {
            out.push(u - s.u_v);
        }
    }
}

/// The shape fit's free values: the logarithms of R0 (both), R1, tau and gamma (kept > 0), E
/// in kK, m.
fn to_free(p: &[f64; 7]) -> [f64; 7] {
    [
        p[0].ln(),
        p[1].ln(),
        p[2].ln(),
        p[3].ln(),
        p[4].ln(),
        p[5] / 1000.0,
        p[6],
    ]
}

fn from_free(z: &[f64; 7]) -> [f64; 7] {
    [
        z[0].exp(),
        z[1].exp(),
        z[2].exp(),
        z[3].exp(),
        z[4].exp(),
        z[5] * 1000.0,
        z[6],
    ]
}

/// Solves the symmetric positive definite system `a x = b` (n x n, row-major) by Cholesky;
/// None where it is not positive definite.
fn solve_spd(a: &[f64], b: &[f64], n: usize) -> Option<Vec<f64>> {
    let mut l = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..=i {
            let mut s = a[i * n + j];
            for k in 0..j {
                s -= l[i * n + k] * l[j * n + k];
            }
            if i == j {
                if s.is_nan() || s <= 0.0 {
                    return None;
                }
                l[i * n + i] = s.sqrt();
            } else {
                l[i * n + j] = s / l[j * n + j];
            }
        }
    }
    let mut y = vec![0.0; n];
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= l[i * n + k] * y[k];
        }
        y[i] = s / l[i * n + i];
    }
    let mut x = vec![0.0; n];
    for i in (0..n).rev() {
        let mut s = y[i];
        for k in i + 1..n {
            s -= l[k * n + i] * x[k];
        }
        x[i] = s / l[i * n + i];
    }
    Some(x)
}

/// Levenberg-Marquardt on `residuals` (of the free values) from `z0`, the Jacobian by forward
/// differences: the free values at the least sum of squares found.
fn levenberg_marquardt(
    residuals: &dyn Fn(&[f64; 7]) -> Option<Vec<f64>>,
    z0: [f64; 7],
) -> [f64; 7] {
    let cost = |r: &[f64]| r.iter().map(|e| e * e).sum::<f64>();
    let mut z = z0;
    let Some(mut r) = residuals(&z) else {
        return z;
    };
    let mut c = cost(&r);
    let mut lambda = 1e-3;
    for _ in 0..LM_ITERATIONS {
        let m = r.len();
        let mut jac = vec![0.0; 7 * m];
        for j in 0..7 {
            let h = 1e-6 * z[j].abs().max(1.0);
            let mut zj = z;
            zj[j] += h;
            let Some(rj) = residuals(&zj) else {
                return z;
            };
            for i in 0..m {
                jac[j * m + i] = (rj[i] - r[i]) / h;
            }
        }
        let mut jtj = vec![0.0; 49];
        let mut jtr = [0.0; 7];
        for a in 0..7 {
            for b in 0..=a {
                let s: f64 = (0..m).map(|i| jac[a * m + i] * jac[b * m + i]).sum();
                jtj[a * 7 + b] = s;
                jtj[b * 7 + a] = s;
            }
            jtr[a] = (0..m).map(|i| jac[a * m + i] * r[i]).sum();
        }
        let mut improved = false;
        for _ in 0..30 {
            let mut a = jtj.clone();
            for d in 0..7 {
                a[d * 7 + d] += lambda * jtj[d * 7 + d].max(1e-30);
            }
            let neg: Vec<f64> = jtr.iter().map(|v| -v).collect();
            if let Some(step) = solve_spd(&a, &neg, 7) {
                let mut zn = z;
                for d in 0..7 {
                    zn[d] += step[d];
                }
                if let Some(rn) = residuals(&zn) {
                    let cn = cost(&rn);
                    if cn < c {
                        let fall = (c - cn) / c;
                        (z, r, c) = (zn, rn, cn);
                        lambda = (lambda * 0.3).max(1e-12);
                        improved = true;
                        if fall < LM_TOLERANCE {
                            return z;
                        }
                        break;
                    }
                }
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    z
}

/// The minimum of `f` over [a, b] by golden-section search, to [`LEVEL_TOLERANCE`].
fn golden_section(f: &dyn Fn(f64) -> f64, (mut a, mut b): (f64, f64)) -> f64 {
    let g = 0.5 * (5f64.sqrt() - 1.0);
    let (mut c, mut d) = (b - g * (b - a), a + g * (b - a));
    let (mut fc, mut fd) = (f(c), f(d));
    while b - a > LEVEL_TOLERANCE {
        if fc < fd {
            (b, d, fd) = (d, c, fc);
            c = b - g * (b - a);
            fc = f(c);
        } else {
            (a, c, fc) = (c, d, fd);
            d = a + g * (b - a);
            fd = f(d);
        }
    }
    0.5 * (a + b)
}

/// The step resistance at the end of a test's C/1 discharge (Ω): (U after - U before) / (I
/// after - I before) over the first sample of the rest (step 5 of the method).
pub fn end_of_discharge_step_ohm(samples: &[Sample]) -> Option<f64> {
    let k = (1..samples.len())
        .find(|&k| samples[k - 1].step == C1_STEP && samples[k].step == REST_STEP)?;
    let (a, b) = (&samples[k - 1], &samples[k]);
    Some(-(b.u_v - a.u_v) / (b.i_a - a.i_a))
}

/// What the fit found (steps 1, 4 and 5 of the method).
#[derive(Clone, Debug, PartialEq)]
pub struct Fit {
    pub table: CellTable,
    /// The parameters of the table (the drive-cycle test's cell).
    pub params: CellParams,
    /// The pulse test's cell (the shape, step 4).
    pub shape: CellParams,
    /// RMS (mV) of the shape over the pulse test's steps [`SHAPE_STEPS`].
    pub shape_rms_mv: f64,
    /// Q, Ah (step 1).
    pub capacity_ah: f64,
    /// The level factors of R0 and R1 (step 5).
    pub level: (f64, f64),
}

/// The fitted table (the method of the module doc).
pub fn fit(data: &Data) -> Result<Fit> {
    let q = data.capacity_ah;
    let shape_errors = |v: &[f64; 7]| -> Option<Vec<f64>> {
        let t = table_of(&CellParams::from_array(*v), &data.ocv, q).ok()?;
        let mut e = Vec::new();
        errors(&t, &data.pulses, Anchor::FullAtStart, &SHAPE_STEPS, &mut e);
        Some(e)
    };
    let z = levenberg_marquardt(&|z| shape_errors(&from_free(z)), to_free(&SHAPE_START));
    let shape = CellParams::from_array(from_free(&z));
    let rms = |e: &[f64]| 1000.0 * (e.iter().map(|e| e * e).sum::<f64>() / e.len() as f64).sqrt();
    let shape_rms_mv = rms(&shape_errors(&from_free(&z)).unwrap_or_default());
    let step = |s: &[Sample], name: &str| {
        end_of_discharge_step_ohm(s).ok_or_else(|| {
            Error::Usage(format!(
                "the {name} has no C/1 discharge (step 3) followed by a rest (step 4)"
            ))
        })
    };
    let k0 = step(&data.udds, UDDS_FILE)? / step(&data.pulses, PULSE_FILE)?;
    let with_r1 = |k1: f64| CellParams {
        r0_discharge_ohm: shape.r0_discharge_ohm * k0,
        r0_charge_ohm: shape.r0_charge_ohm * k0,
        r1_ohm: shape.r1_ohm * k1,
        ..shape
    };
    let level_cost = |k1: f64| -> f64 {
        let Ok(t) = table_of(&with_r1(k1), &data.ocv, q) else {
            return f64::INFINITY;
        };
        let mut e = Vec::new();
        errors(&t, &data.udds, Anchor::FullAtStart, &LEVEL_STEPS, &mut e);
        e.iter().map(|e| e * e).sum()
    };
    let k1 = golden_section(&level_cost, LEVEL_BRACKET);
    let params = with_r1(k1);
    Ok(Fit {
        table: table_of(&params, &data.ocv, q)?,
        params,
        shape,
        shape_rms_mv,
        capacity_ah: q,
        level: (k0, k1),
    })
}

/// The model's terminal voltage of one cell of `table` at `soc` and current `i_a` (> 0
/// discharges) at rest (no RC voltage, h = 0): the branch of the current's sign, the segment of
/// |I| (4.24 over current).
pub fn cell_voltage_v(table: &CellTable, soc: f64, i_a: f64) -> f64 {
    let (_, dis, chg) = battery::pack_branches(table, soc, 1.0, 1.0);
    let b = if i_a < 0.0 { &chg } else { &dis };
    battery::branch_voltage_v(b, b.segment_of_current(i_a.abs()), i_a)
}

/// The hysteresis state a test starts in: +1 where it starts full after a charge, -1 where it
/// starts empty after a discharge (step 2 of the method).
fn start_hyst(anchor: Anchor) -> f64 {
    match anchor {
        Anchor::FullAtStart => 1.0,
        Anchor::FullAtEnd => -1.0,
    }
}

/// The model's terminal voltage at every sample of a test (MODEL.md 4.27 to 4.29), the states
/// carried from sample to sample exactly: over the interval before sample k the previous
/// sample's current is held, at the SoC and temperature of the interval's start; sample k's
/// voltage is the instantaneous one under its own current at its own temperature (4.31). The
/// RC branch starts at rest, the hysteresis at [`start_hyst`]. For a table without dynamics it
/// is [`cell_voltage_v`] at every sample.
pub fn model_voltages_v(table: &CellTable, samples: &[Sample], anchor: Anchor) -> Vec<f64> {
    let mut state = battery::CellState {
        v_rc_v: 0.0,
        hyst: start_hyst(anchor),
    };
    let mut out = Vec::with_capacity(samples.len());
    for (k, s) in samples.iter().enumerate() {
        if k > 0 && s.dt_s > 0.0 {
            let p = &samples[k - 1];
            let d = table.dynamics_at_temp(p.soc, s.dt_s, p.temp_k);
            state = battery::cell_state_after(&d, &state, p.i_a, s.dt_s);
        }
        let d = table.dynamics_at_temp(s.soc, 0.0, s.temp_k);
        out.push(battery::cell_voltage_v(
            table, s.soc, d.hyst_v, d.r_scale, &state, s.i_a,
        ));
    }
    out
}

/// A sample with the model's terminal voltage there (V).
type Modelled = (Sample, f64);

/// A test's samples with the model's voltage beside each (the whole test run through
/// [`model_voltages_v`], so that the states carry over the steps the residuals leave out).
fn with_model(table: &CellTable, samples: &[Sample], anchor: Anchor) -> Vec<Modelled> {
    samples
        .iter()
        .copied()
        .zip(model_voltages_v(table, samples, anchor))
        .collect()
}

/// Whether a residual row's samples were fitted, only read for a ratio, or held out.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Role {
    Fitted,
    NotFitted,
    HeldOut,
}

impl Role {
    pub fn label(self) -> &'static str {
        match self {
            Role::Fitted => "fitted",
            Role::NotFitted => "not fitted",
            Role::HeldOut => "held out",
        }
    }
}

/// The residual of the model against one test: model minus measured terminal voltage.
#[derive(Clone, Debug, PartialEq)]
pub struct Residual {
    pub test: String,
    pub role: Role,
    pub samples: usize,
    pub rms_mv: f64,
    /// The residual of largest magnitude, with its sign.
    pub worst_mv: f64,
    pub mean_mv: f64,
}

fn residual(test: String, role: Role, samples: &[Modelled]) -> Residual {
    let (mut sum, mut sq, mut worst) = (0.0, 0.0, 0.0f64);
    for (s, u) in samples {
        let e = u - s.u_v;
        sum += e;
        sq += e * e;
        if e.abs() > worst.abs() {
            worst = e;
        }
    }
    let n = samples.len().max(1) as f64;
    Residual {
        test,
        role,
        samples: samples.len(),
        rms_mv: 1000.0 * (sq / n).sqrt(),
        worst_mv: 1000.0 * worst,
        mean_mv: 1000.0 * sum / n,
    }
}

/// What `gen-maps` reports of a fit: the fit's values, the residuals per test and the held-out
/// profile's losses.
#[derive(Clone, Debug, PartialEq)]
pub struct Report {
    pub fit: Fit,
    pub residuals: Vec<Residual>,
    /// (measured, model), [`profile_loss_wh`].
    pub profile_loss_wh: (f64, f64),
    /// The same over the profile's charge samples only (its regeneration pulses), (measured,
    /// model), [`profile_charge_loss_wh`].
    pub profile_charge_loss_wh: (f64, f64),
}

/// The residuals of `table` against every test under current (samples at rest are left out,
/// but for the rests inside the held-out profile).
pub fn residuals(table: &CellTable, data: &Data) -> Vec<Residual> {
    let under = |v: &[Modelled], step: u32| -> Vec<Modelled> {
        v.iter()
            .filter(|(s, _)| s.step == step && s.i_a != 0.0)
            .copied()
            .collect()
    };
    let cccv: Vec<Vec<Modelled>> = data
        .cccv
        .iter()
        .map(|t| with_model(table, t, Anchor::FullAtEnd))
        .collect();
    let pulses = with_model(table, &data.pulses, Anchor::FullAtStart);
    let udds = with_model(table, &data.udds, Anchor::FullAtStart);
    let mut rows: Vec<(String, Role, Vec<Modelled>)> = Vec::new();
    for (phase, step) in [("CC", CC_STEP), ("CV", CV_STEP)] {
        for (test, c) in cccv.iter().zip(["1 C", "2 C", "4 C"]) {
            rows.push((
                format!("CC-CV {c}: {phase} phase"),
                Role::NotFitted,
                under(test, step),
            ));
        }
    }
    let series: [(&str, Role, &[Modelled], u32); 6] = [
        ("pulse test: C/1 discharge", Role::Fitted, &pulses, C1_STEP),
        (
            "pulse test: 20 A discharge pulses",
            Role::Fitted,
            &pulses,
            DISCHARGE_PULSE_STEP,
        ),
        (
            "pulse test: 20 A charge pulses",
            Role::Fitted,
            &pulses,
            CHARGE_PULSE_STEP,
        ),
        (
            "drive-cycle test: C/1 discharge",
            Role::Fitted,
            &udds,
            C1_STEP,
        ),
        (
            "drive-cycle test: current profile",
            Role::HeldOut,
            &udds,
            PROFILE_STEP,
        ),
        (
            "drive-cycle test: current profile, rests between",
            Role::HeldOut,
            &udds,
            PROFILE_REST_STEP,
        ),
    ];
    for (k, (name, role, v, step)) in series.into_iter().enumerate() {
        // The profile and its rests whole, at every current (k 4 and 5).
        let keep: Vec<Modelled> = if k >= 4 {
            v.iter().filter(|(s, _)| s.step == step).copied().collect()
        } else {
            under(v, step)
        };
        rows.push((name.to_string(), role, keep));
    }
    rows.into_iter()
        .map(|(name, role, v)| residual(name, role, &v))
        .collect()
}

/// The energy lost in the cell over the drive-cycle test's current profile (Wh, of the 2.3 Ah
/// cell): sum of (OCV - U) I dt with the OCV the C/30 discharge curve (the cell after a
/// discharge), for the measured terminal voltage and for the model's, as (measured, model).
/// What the powertrain model spends in the pack is the second; its difference to the first is
/// the loss the model gets wrong.
pub fn profile_loss_wh(table: &CellTable, data: &Data) -> (f64, f64) {
    profile_loss_where(table, data, |_| true)
}

/// [`profile_loss_wh`] over the profile's charge samples only (I < 0: its regeneration
/// pulses), (measured, model).
pub fn profile_charge_loss_wh(table: &CellTable, data: &Data) -> (f64, f64) {
    profile_loss_where(table, data, |i| i < 0.0)
}

/// The losses of [`profile_loss_wh`] over the samples whose current passes `keep`, the model's
/// voltage that of the whole test run sample by sample ([`model_voltages_v`]).
fn profile_loss_where(table: &CellTable, data: &Data, keep: impl Fn(f64) -> bool) -> (f64, f64) {
    let (mut measured, mut model) = (0.0, 0.0);
    let udds = with_model(table, &data.udds, Anchor::FullAtStart);
    for (s, u) in udds
        .iter()
        .filter(|(s, _)| s.step == PROFILE_STEP && keep(s.i_a))
    {
        let ocv = data.ocv.discharge.eval(s.soc);
        measured += (ocv - s.u_v) * s.i_a * s.dt_s;
        model += (ocv - u) * s.i_a * s.dt_s;
    }
    (measured / 3600.0, model / 3600.0)
}

/// The residuals as a Markdown table.
pub fn residual_table(rows: &[Residual]) -> String {
    let mut s = String::from(
        "| test | role | samples | RMS (mV) | worst (mV) | mean (mV) |\n| --- | --- | ---: | ---: | ---: | ---: |\n",
    );
    for r in rows {
        s.push_str(&format!(
            "| {} | {} | {} | {:.1} | {:+.1} | {:+.1} |\n",
            r.test,
            r.role.label(),
            r.samples,
            r.rms_mv,
            r.worst_mv,
            r.mean_mv
        ));
    }
    s
}
