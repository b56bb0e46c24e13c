//! A study: every variant of a design (its sweep, or its own list) over one or more weighted
//! cycles, in batches, with resume, shards and merge, then the Pareto front and its reports.
//!
//! Output folder:
//! - `results.csv`: one row per variant and cycle (the `Outcome` columns, then `fuel_corr_g`,
//!   `calibrated`, `calib_iterations`, then one column per swept parameter that has none among
//!   those, named by its key), sorted by variant index; with several cycles each variant
//!   also has a row whose cycle is `weighted` (see [`weighted_outcome`]);
//! - `pareto.csv`: the front's rows (same columns), `pareto.svg` and `pareto.png`;
//! - `summary.json`: counts, backend, timings, the best variant per objective.
//!
//! While a run is under way the folder holds `results.partial.csv` (the header, then each
//! finished batch appended and synced to disk) and `progress.json` (written atomically after each
//! append: how many batches and bytes of the partial file are complete). `resume` truncates the
//! partial file to the recorded length (a batch appended but not recorded is dropped and run
//! again) and goes on with the next batch, so no row is lost or doubled. The finished outputs are
//! written atomically from the partial file; then both run files are removed.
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

use crate::cycle::Cycle;
use crate::design::Design;
use crate::ecms::{Accum, State};
use crate::error::{Error, Result};
use crate::maps::Curve1;
use crate::model::Powertrain;
use crate::params::Params;
use crate::pareto::{self, Objective, Sense};
use crate::plot;
use crate::procedure::{self, Kind, WltpFigures};
use crate::report;
use crate::results::{self, Outcome};
use crate::run::RunEnd;
use crate::simulator::Simulator;
use crate::sweep::{self, Calibrate, VariantSet};

/// The cycle name of the weighted combination rows.
pub const WEIGHTED: &str = "weighted";
const PARTIAL: &str = "results.partial.csv";
const PROGRESS: &str = "progress.json";

/// The simulator a study calls: every variant of the slice over one cycle, results in order.
pub type Simulate<'a> = dyn FnMut(&[Params], &Cycle) -> Result<Vec<RunEnd>> + 'a;

// ---------------------------------------------------------------------------------------------
// Shards
// ---------------------------------------------------------------------------------------------

/// Shard `index` of `count` (0-based).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

impl Default for Shard {
    fn default() -> Self {
        Shard { index: 0, count: 1 }
    }
}

impl Shard {
    /// "K/N" (0 <= K < N), "env" (K and N from the environment) or "env/N" (K from it):
    /// K = SLURM_ARRAY_TASK_ID - SLURM_ARRAY_TASK_MIN (0 when unset), else JOB_COMPLETION_INDEX
    /// (Kubernetes Indexed Job); N = SLURM_ARRAY_TASK_COUNT, else HEVSWEEP_SHARD_COUNT.
    pub fn parse(s: &str) -> Result<Shard> {
        Shard::parse_with(s, &|k| std::env::var(k).ok())
    }

    /// [`Shard::parse`] with the environment given as a lookup (for tests).
    pub fn parse_with(s: &str, env: &dyn Fn(&str) -> Option<String>) -> Result<Shard> {
        let usage = |m: String| Error::Usage(format!("--shard {s}: {m}"));
        let num = |name: &str, v: &str| -> Result<usize> {
            v.trim()
                .parse::<usize>()
                .map_err(|_| usage(format!("{name} must be a whole number >= 0, got \"{v}\"")))
        };
        let (k_txt, n_txt) = match s.split_once('/') {
            Some((k, n)) => (k.trim(), Some(n.trim())),
            None => (s.trim(), None),
        };
        let index = if k_txt == "env" {
            if let Some(id) = env("SLURM_ARRAY_TASK_ID") {
                let id = num("SLURM_ARRAY_TASK_ID", &id)?;
                let min = match env("SLURM_ARRAY_TASK_MIN") {
                    Some(m) => num("SLURM_ARRAY_TASK_MIN", &m)?,
                    None => 0,
                };
                id.checked_sub(min).ok_or_else(|| {
                    usage("SLURM_ARRAY_TASK_ID is below SLURM_ARRAY_TASK_MIN".into())
                })?
            } else if let Some(id) = env("JOB_COMPLETION_INDEX") {
                num("JOB_COMPLETION_INDEX", &id)?
            } else {
                return Err(usage(
                    "neither SLURM_ARRAY_TASK_ID nor JOB_COMPLETION_INDEX is set".into(),
                ));
            }
        } else {
            num("the shard index", k_txt)?
        };
        let count = match n_txt {
            Some(n) => num("the shard count", n)?,
            None if k_txt == "env" => {
                if let Some(n) = env("SLURM_ARRAY_TASK_COUNT") {
                    num("SLURM_ARRAY_TASK_COUNT", &n)?
                } else if let Some(n) = env("HEVSWEEP_SHARD_COUNT") {
                    num("HEVSWEEP_SHARD_COUNT", &n)?
                } else {
                    return Err(usage(
                        "no shard count: set SLURM_ARRAY_TASK_COUNT or HEVSWEEP_SHARD_COUNT, or write env/N".into(),
                    ));
                }
            }
            None => return Err(usage("expected K/N, env or env/N".into())),
        };
        if count == 0 {
            return Err(usage("the shard count must be >= 1".into()));
        }
        if index >= count {
            return Err(usage(format!(
                "shard index {index} must be below the count {count} (shards are numbered from 0)"
            )));
        }
        Ok(Shard { index, count })
    }

    /// This shard's contiguous part of 0..total.
    pub fn range(&self, total: usize) -> std::ops::Range<usize> {
        let at = |k: usize| ((k as u128 * total as u128) / self.count as u128) as usize;
        at(self.index)..at(self.index + 1)
    }

    /// This shard's contiguous part of 0..total, cut so that every shard gets the same number
    /// (within one) of the indices where `runs` holds: with K of them, shard k starts at the
    /// index of the (k K / n)-th (0-based; shard 0 at 0) and ends where shard k + 1 starts
    /// (the last at total). Two passes of `runs` over 0..total.
    pub fn balanced_range(
        &self,
        total: usize,
        runs: &dyn Fn(usize) -> bool,
    ) -> std::ops::Range<usize> {
        let kept = (0..total).filter(|&i| runs(i)).count();
        let cut = |k: usize| ((k as u128 * kept as u128) / self.count as u128) as usize;
        let (lo, hi) = (cut(self.index), cut(self.index + 1));
        let mut start = if self.index == 0 { Some(0) } else { None };
        let mut end = if self.index + 1 == self.count {
            Some(total)
        } else {
            None
        };
        let mut seen = 0usize;
        for i in 0..total {
            if start.is_some() && end.is_some() {
                break;
            }
            if runs(i) {
                if start.is_none() && seen == lo {
                    start = Some(i);
                }
                if end.is_none() && seen == hi {
                    end = Some(i);
                }
                seen += 1;
            }
        }
        let start = start.unwrap_or(total);
        start..end.unwrap_or(total).max(start)
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

impl std::str::FromStr for Shard {
    type Err = Error;
    fn from_str(s: &str) -> Result<Shard> {
        Shard::parse(s)
    }
}

// ---------------------------------------------------------------------------------------------
// Cycles and weights
// ---------------------------------------------------------------------------------------------

/// A cycle of the study with its weight (a share of the distance driven, before normalising).
#[derive(Clone, Debug)]
pub struct StudyCycle {
    pub cycle: Cycle,
    pub weight: f64,
}

/// The cycles of a study: those given (with `weights`, one per cycle, or none for equal
/// weights), else the design's `[[sweep.cycles]]`, else the design's own cycle.
pub fn study_cycles(
    design: &Design,
    given: &[PathBuf],
    weights: &[f64],
) -> Result<Vec<StudyCycle>> {
    if !given.is_empty() {
        if !weights.is_empty() && weights.len() != given.len() {
            return Err(Error::Usage(format!(
                "--weight given {} time(s) for {} --cycle(s): give one per cycle or none",
                weights.len(),
                given.len()
            )));
        }
        let mut out = Vec::with_capacity(given.len());
        for (k, path) in given.iter().enumerate() {
            let weight = weights.get(k).copied().unwrap_or(1.0);
            if !(weight.is_finite() && weight > 0.0) {
                return Err(Error::Usage(format!(
                    "--weight {weight}: must be a number > 0"
                )));
            }
            out.push(StudyCycle {
                cycle: Cycle::load(path)?,
                weight,
            });
        }
        return Ok(out);
    }
    if !weights.is_empty() {
        return Err(Error::Usage("--weight needs --cycle".into()));
    }
    let specs = sweep::cycle_specs(design)?;
    if !specs.is_empty() {
        return specs
            .iter()
            .enumerate()
            .map(|(k, c)| {
                Ok(StudyCycle {
                    cycle: design.load_cycle(&format!("sweep.cycles[{k}].file"), &c.file)?,
                    weight: c.weight,
                })
            })
            .collect();
    }
    match &design.cycle {
        Some(c) => Ok(vec![StudyCycle {
            cycle: design.load_cycle("cycle", c)?,
            weight: 1.0,
        }]),
        None => Err(Error::input(
            &design.path,
            "the design names no cycle: add cycle = \"...\" or [[sweep.cycles]], or give --cycle",
        )),
    }
}

/// Distance shares turned into per-repetition shares: x_c = (w_c / d_c) / sum_k (w_k / d_k),
/// with w normalised. One "weighted cycle" drives x_c repetitions of cycle c (sum x_c = 1), so
/// that cycle c covers the share w_c of its distance D = sum_c x_c d_c = 1 / sum_c (w_c / d_c).
pub fn repetition_shares(weights: &[f64], distances_km: &[f64]) -> Vec<f64> {
    let wsum: f64 = weights.iter().sum();
    let inv: Vec<f64> = weights
        .iter()
        .zip(distances_km)
        .map(|(w, d)| w / wsum / d)
        .collect();
    let total: f64 = inv.iter().sum();
    inv.iter().map(|v| v / total).collect()
}

/// The weighted combination of one variant's per-cycle rows (same order as `weights`).
///
/// Weights are shares of the distance driven (normalised to sum 1), as in a city/highway mix.
/// With x_c the repetition shares of [`repetition_shares`], one weighted cycle is x_c
/// repetitions of each cycle c, of distance D = sum x_c d_c. Then:
/// - totals per weighted cycle (fuel_g, elec_kwh, wheel, regen and brake energies, Ah and
///   effective Ah, delta_soc, fuel_corr_g): sum_c x_c q_c;
/// - per distance: fuel_l_per_100km = sum_c w_c fuel_l_per_100km_c (likewise elec_kwh_per_100km);
/// - aging: the effective throughput per km is sum_c w_c A_eff,c / d_c, so
///   km_to_eol = 1 / sum_c (w_c / km_to_eol_c) (weighted harmonic mean) and
///   cycles_to_eol = km_to_eol / D = 1 / sum_c (x_c / cycles_to_eol_c);
/// - distance_km = D; peak_c_rate the largest; unmet_steps and engine_starts the totals over one
///   pass of every cycle (so that any unmet step keeps the variant off the front);
/// - s: sum_c w_c s_c (the calibrated values differ per cycle); soc_final = soc_initial + delta_soc.
pub fn weighted_outcome(rows: &[Outcome], weights: &[f64]) -> Outcome {
    assert!(!rows.is_empty() && rows.len() == weights.len());
    let wsum: f64 = weights.iter().sum();
    let w: Vec<f64> = weights.iter().map(|x| x / wsum).collect();
    let d: Vec<f64> = rows.iter().map(|r| r.distance_km).collect();
    let x = repetition_shares(&w, &d);
    let by_x =
        |f: &dyn Fn(&Outcome) -> f64| rows.iter().zip(&x).map(|(r, x)| x * f(r)).sum::<f64>();
    let by_w =
        |f: &dyn Fn(&Outcome) -> f64| rows.iter().zip(&w).map(|(r, w)| w * f(r)).sum::<f64>();
    let harmonic = |f: &dyn Fn(&Outcome) -> f64, shares: &[f64]| {
        let s: f64 = rows.iter().zip(shares).map(|(r, a)| a / f(r)).sum();
        1.0 / s
    };
    let mut o = rows[0].clone();
    o.cycle = WEIGHTED.to_string();
    o.s = by_w(&|r| r.s);
    o.fuel_g = by_x(&|r| r.fuel_g);
    o.fuel_l_per_100km = by_w(&|r| r.fuel_l_per_100km);
    o.elec_kwh = by_x(&|r| r.elec_kwh);
    o.elec_kwh_per_100km = by_w(&|r| r.elec_kwh_per_100km);
    o.delta_soc = by_x(&|r| r.delta_soc);
    o.soc_final = o.soc_initial + o.delta_soc;
    o.wheel_pos_kwh = by_x(&|r| r.wheel_pos_kwh);
    o.wheel_neg_kwh = by_x(&|r| r.wheel_neg_kwh);
    o.regen_kwh = by_x(&|r| r.regen_kwh);
    o.brake_kwh = by_x(&|r| r.brake_kwh);
    o.ah_cell = by_x(&|r| r.ah_cell);
    o.ah_eff_cell = by_x(&|r| r.ah_eff_cell);
    o.cycles_to_eol = harmonic(&|r| r.cycles_to_eol, &x);
    o.km_to_eol = harmonic(&|r| r.km_to_eol, &w);
    o.peak_c_rate = rows.iter().map(|r| r.peak_c_rate).fold(0.0, f64::max);
    o.unmet_steps = rows.iter().map(|r| r.unmet_steps).sum();
    o.engine_starts = rows.iter().map(|r| r.engine_starts).sum();
    o.distance_km = x.iter().zip(&d).map(|(x, d)| x * d).sum();
    o
}

// ---------------------------------------------------------------------------------------------
// Charge-sustaining correction and calibration of s
// ---------------------------------------------------------------------------------------------

/// Mean of a piecewise-linear curve over [a, b] (either order; the value at a when a = b).
pub fn curve_mean(c: &Curve1, a: f64, b: f64) -> f64 {
    let (lo, hi) = if a <= b { (a, b) } else { (b, a) };
    if hi - lo <= 1e-12 {
        return c.eval(lo);
    }
    let mut xs = vec![lo];
    xs.extend(c.x.iter().copied().filter(|x| *x > lo && *x < hi));
    xs.push(hi);
    let area: f64 = xs
        .windows(2)
        .map(|w| 0.5 * (c.eval(w[0]) + c.eval(w[1])) * (w[1] - w[0]))
        .sum();
    area / (hi - lo)
}

/// Fuel corrected to delta SoC = 0 (g).
///
/// The charge the run took from the pack, -delta_soc Q_p (Ah), carries the chemical energy
/// E = -delta_soc Q_p 3600 n_s U_oc (J), with U_oc the mean cell OCV between the initial and final
/// SoC. It is priced in fuel at a declared equivalence factor s (the ECMS's marginal exchange
/// rate between chemical energy and fuel, the same for every variant of a study):
/// fuel_corr = fuel + s E / Q_lhv (Q_lhv in J/g). A run
/// that ended with less charge gets fuel added, one that ended with more gets fuel taken off.
pub fn fuel_corrected_g(
    fuel_g: f64,
    delta_soc: f64,
    q_pack_ah: f64,
    n_series: f64,
    mean_cell_ocv_v: f64,
    s: f64,
    lhv_j_per_g: f64,
) -> f64 {
    let e_j = -delta_soc * q_pack_ah * 3600.0 * n_series * mean_cell_ocv_v;
    fuel_g + s * e_j / lhv_j_per_g
}

/// [`fuel_corrected_g`] for a variant's run, at the declared price `s_price` (the design's
/// `ecms.s_price`): one price for every variant, so that runs made at different s compare.
pub fn fuel_corrected_for(pt: &Powertrain, p: &Params, o: &Outcome, s_price: f64) -> f64 {
    let ocv = curve_mean(&pt.cell.ocv_v, o.soc_initial, o.soc_final);
    fuel_corrected_g(
        o.fuel_g,
        o.delta_soc,
        p.pack_capacity_ah(),
        p.n_series,
        ocv,
        s_price,
        p.fuel_lhv_j_per_g,
    )
}

/// The DP beside an ECMS run of the same variant (D.5): the ECMS's fuel corrected from its own
/// final SoC to the DP's, at the declared price, against the DP's fuel.
pub fn dp_gap(
    pt: &Powertrain,
    p: &Params,
    ecms: &RunEnd,
    dp: &RunEnd,
    s_price: f64,
) -> crate::dp::DpGap {
    let (a, b) = (ecms.state.soc, dp.state.soc);
    let ocv = curve_mean(&pt.cell.ocv_v, a.min(b), a.max(b));
    let ecms_at_dp = fuel_corrected_g(
        ecms.acc.fuel_g,
        a - b,
        p.pack_capacity_ah(),
        p.n_series,
        ocv,
        s_price,
        p.fuel_lhv_j_per_g,
    );
    let f = dp.acc.fuel_g;
    crate::dp::DpGap {
        fuel_dp_g: f,
        soc_final_dp: b,
        dp_gap_pct: if f > 0.0 {
            100.0 * (ecms_at_dp - f) / f
        } else {
            f64::NAN
        },
    }
}

/// One variant's calibrated run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Calibrated {
    /// The equivalence factor whose run is reported.
    pub s: f64,
    pub end: RunEnd,
    /// Simulations of this variant, the two bracket ends included.
    pub iterations: u32,
    /// |delta_soc| <= tolerance was reached. False when [s_low, s_high] holds no sign change of
    /// delta_soc, when max_iter ran out, or when delta_soc jumps across zero (the bracket closed
    /// without a point inside the tolerance); the run closest to delta_soc = 0 is reported then.
    pub calibrated: bool,
}

fn check_len(ends: &[RunEnd], n: usize) -> Result<()> {
    if ends.len() != n {
        return Err(Error::Usage(format!(
            "the simulator returned {} results for {n} variants",
            ends.len()
        )));
    }
    Ok(())
}

/// Finds, for every variant together, the s in [s_low, s_high] with |delta_soc(s)| within the
/// tolerance. delta_soc rises with s (a dearer electricity makes the ECMS spare the battery), but
/// only a sign change between the bracket ends is assumed. The search is regula falsi with the
/// Illinois modification, falling back to bisection when the bracket stops halving. Every round
/// simulates all variants still searching in one call of `sim` (the first round both bracket
/// ends, 2n variants).
pub fn calibrate(
    variants: &[Params],
    cal: &Calibrate,
    sim: &mut dyn FnMut(&[Params]) -> Result<Vec<RunEnd>>,
) -> Result<Vec<Calibrated>> {
    struct Search {
        a: f64,
        ga: f64,
        b: f64,
        gb: f64,
        side: i8,
        mark: f64,
        since_mark: u32,
        best: Calibrated,
        best_abs: f64,
        done: bool,
    }
    let n = variants.len();
    let with_s = |p: &Params, s: f64| {
        let mut q = *p;
        q.s = s;
        q
    };
    let dsoc = |p: &Params, e: &RunEnd| e.state.soc - p.soc_initial;
    let tol = cal.tolerance_delta_soc;

    let mut first = Vec::with_capacity(2 * n);
    for p in variants {
        first.push(with_s(p, cal.s_low));
        first.push(with_s(p, cal.s_high));
    }
    let ends = if n == 0 { Vec::new() } else { sim(&first)? };
    check_len(&ends, 2 * n)?;
    let mut st: Vec<Search> = Vec::with_capacity(n);
    for (k, p) in variants.iter().enumerate() {
        let (el, eh) = (ends[2 * k], ends[2 * k + 1]);
        let (fl, fh) = (dsoc(p, &el), dsoc(p, &eh));
        let low_best = fl.abs() <= fh.abs();
        let best = Calibrated {
            s: if low_best { cal.s_low } else { cal.s_high },
            end: if low_best { el } else { eh },
            iterations: 2,
            calibrated: fl.abs().min(fh.abs()) <= tol,
        };
        let done = best.calibrated || fl.signum() == fh.signum() || fl.is_nan() || fh.is_nan();
        st.push(Search {
            a: cal.s_low,
            ga: fl,
            b: cal.s_high,
            gb: fh,
            side: 0,
            mark: cal.s_high - cal.s_low,
            since_mark: 0,
            best,
            best_abs: fl.abs().min(fh.abs()),
            done: done || cal.max_iter <= 2,
        });
    }
    loop {
        let active: Vec<usize> = (0..n).filter(|&k| !st[k].done).collect();
        if active.is_empty() {
            break;
        }
        let trial: Vec<f64> = active
            .iter()
            .map(|&k| {
                let s = &st[k];
                let secant = s.b - s.gb * (s.b - s.a) / (s.gb - s.ga);
                let (lo, hi) = (s.a.min(s.b), s.a.max(s.b));
                if s.since_mark >= 3 || !(secant > lo && secant < hi) {
                    0.5 * (s.a + s.b)
                } else {
                    secant
                }
            })
            .collect();
        let ps: Vec<Params> = active
            .iter()
            .zip(&trial)
            .map(|(&k, &s)| with_s(&variants[k], s))
            .collect();
        let ends = sim(&ps)?;
        check_len(&ends, ps.len())?;
        for ((&k, &c), end) in active.iter().zip(&trial).zip(&ends) {
            let p = &variants[k];
            let s = &mut st[k];
            let fc = dsoc(p, end);
            s.best.iterations += 1;
            if fc.abs() < s.best_abs || fc.abs() <= tol {
                s.best_abs = fc.abs();
                s.best.s = c;
                s.best.end = *end;
            }
            if fc.abs() <= tol {
                s.best.calibrated = true;
                s.done = true;
                continue;
            }
            // Illinois: replace the end with the same sign; halve the kept end's value when it
            // was kept twice in a row.
            if fc.signum() == s.gb.signum() {
                s.b = c;
                s.gb = fc;
                if s.side == -1 {
                    s.ga *= 0.5;
                }
                s.side = -1;
            } else {
                s.a = c;
                s.ga = fc;
                if s.side == 1 {
                    s.gb *= 0.5;
                }
                s.side = 1;
            }
            let width = (s.b - s.a).abs();
            if width <= 0.5 * s.mark {
                s.mark = width;
                s.since_mark = 0;
            } else {
                s.since_mark += 1;
            }
            if s.best.iterations >= cal.max_iter || width <= 1e-9 * s.a.abs().max(1.0) {
                s.done = true;
            }
        }
    }
    Ok(st.into_iter().map(|s| s.best).collect())
}

// ---------------------------------------------------------------------------------------------
// Rows and tables
// ---------------------------------------------------------------------------------------------

/// The columns results.csv adds to `Outcome`.
#[derive(Clone, Debug, Serialize, PartialEq)]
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
const OUTCOME_PARAM_COLUMNS: &[&str] = &[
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
const OUTCOME_PARAM_NAMES: &[&str] = &[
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

    /// Position of a column.
    pub fn col(&self, name: &str) -> Option<usize> {
        self.header.iter().position(|h| h == name)
    }

    fn col_or_err(&self, name: &str, file: &Path) -> Result<usize> {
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

fn csv_bytes(rows: &[(Outcome, Extra)], header: bool) -> Result<Vec<u8>> {
    let fmt = |e: csv::Error| Error::Usage(format!("cannot format a results row: {e}"));
    let mut out = Vec::new();
    for (k, r) in rows.iter().enumerate() {
        let mut w = csv::WriterBuilder::new()
            .has_headers(header && k == 0)
            .from_writer(Vec::new());
        match (&r.1.wltp, &r.1.dp) {
            (Some(f), Some(g)) => w.serialize((&r.0, &r.1, f, g)).map_err(fmt)?,
            (Some(f), None) => w.serialize((&r.0, &r.1, f)).map_err(fmt)?,
            (None, Some(g)) => w.serialize((&r.0, &r.1, g)).map_err(fmt)?,
            (None, None) => w.serialize((&r.0, &r.1)).map_err(fmt)?,
        }
        let mut bytes = w
            .into_inner()
            .map_err(|e| Error::Usage(format!("cannot format a results row: {e}")))?;
        if !r.1.axes.is_empty() {
            // The axis columns go at the end of the row's (last) line.
            bytes.pop();
            for v in &r.1.axes {
                bytes.extend_from_slice(format!(",{v}").as_bytes());
            }
            bytes.push(b'\n');
        }
        out.extend(bytes);
    }
    Ok(out)
}

/// The header line of results.csv (with its line end), from a placeholder row, then the axis
/// columns.
fn header_line(design: &Design, axis_cols: &[String]) -> Result<Vec<u8>> {
    let wltp = design.settings.procedure.kind == Kind::Wltp;
    let end = RunEnd {
        acc: Accum::default(),
        state: State::initial(&design.base),
    };
    let o = results::outcome(0, "", "", 0.0, &design.powertrain, &design.base, &end);
    let extra = Extra {
        fuel_corr_g: 0.0,
        calibrated: None,
        calib_iterations: None,
        axes: Vec::new(),
        wltp: wltp.then(WltpFigures::default),
        dp: (design.controller.kind == crate::dp::Controller::Both).then(crate::dp::DpGap::default),
    };
    let bytes = csv_bytes(&[(o, extra)], true)?;
    let n = bytes
        .iter()
        .position(|&b| b == b'\n')
        .unwrap_or(bytes.len());
    let mut line = bytes[..n].to_vec();
    for c in axis_cols {
        line.push(b',');
        line.extend_from_slice(c.as_bytes());
    }
    line.push(b'\n');
    Ok(line)
}

// ---------------------------------------------------------------------------------------------
// Summary
// ---------------------------------------------------------------------------------------------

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
    pub calibrate: bool,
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

// ---------------------------------------------------------------------------------------------
// Running a study
// ---------------------------------------------------------------------------------------------

/// How a study runs.
#[derive(Clone, Debug)]
pub struct StudyOptions {
    pub out: PathBuf,
    pub shard: Shard,
    /// Only the first `limit` variants of the design (before sharding).
    pub limit: Option<usize>,
    /// Continue an interrupted run in `out`.
    pub resume: bool,
    /// Variants per batch: the unit of resume (each finished batch is recorded on disk).
    pub batch_size: usize,
    /// Variants per call of the simulator (the device batch): consecutive batches are simulated
    /// together up to this many variants, then recorded one by one. At most `batch_size` per
    /// call when smaller.
    pub device_batch: usize,
    /// Replace a finished study (or discard an unfinished run) in `out` instead of refusing.
    pub force: bool,
    /// No progress bar (it is also off when stderr is not a terminal).
    pub quiet: bool,
    /// Recorded in summary.json.
    pub backend: String,
    pub adapter: String,
    /// Overrides `[sweep.pareto] objectives`.
    pub objectives: Option<Vec<Objective>>,
}

impl StudyOptions {
    pub fn new(out: impl Into<PathBuf>) -> StudyOptions {
        StudyOptions {
            out: out.into(),
            shard: Shard::default(),
            limit: None,
            resume: false,
            batch_size: 512,
            device_batch: 0,
            force: false,
            quiet: false,
            backend: "cpu".into(),
            adapter: String::new(),
            objectives: None,
        }
    }
}

#[derive(Serialize, Deserialize)]
struct Progress {
    fingerprint: String,
    batches_total: usize,
    batches_done: usize,
    partial_bytes: u64,
    rows: usize,
    /// The backends (and adapters) that simulated the recorded batches, in order of first use.
    #[serde(default)]
    backends: Vec<String>,
    #[serde(default)]
    adapters: Vec<String>,
}

/// FNV-1a, 64 bits, as hex.
fn fnv(text: &str) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in text.bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    format!("{h:016x}")
}

/// The fingerprint of a study: its design (parameters, sweep, maps, procedure), cycles and
/// weights, `limit` and objectives; the same for every shard of it.
fn study_fingerprint(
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
fn run_fingerprint(study: &str, opts: &StudyOptions) -> String {
    fnv(&format!("{study}|{}|{}", opts.shard, opts.batch_size))
}

/// FNV-1a of a file's bytes, as hex.
fn file_hash(path: &Path) -> Result<String> {
    let bytes = std::fs::read(path).map_err(|e| Error::input(path, format!("cannot read: {e}")))?;
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    Ok(format!("{h:016x}"))
}

/// The finished outputs of a study, each recorded with its hash in summary.json.
pub const OUTPUTS: [&str; 4] = ["results.csv", "pareto.csv", "pareto.svg", "pareto.png"];
/// summary.json, written last.
pub const SUMMARY: &str = "summary.json";

/// The last column of results.partial.csv: FNV-1a of the row's other fields.
const CHECKSUM_COL: &str = "row_checksum";

fn row_checksum<'a>(fields: impl Iterator<Item = &'a str>) -> String {
    let mut text = String::new();
    for f in fields {
        text.push_str(f);
        text.push('\u{1f}');
    }
    fnv(&text)
}

/// Rows of results.csv (no header) with their checksum appended as a last field.
fn with_checksums(bytes: &[u8]) -> Result<Vec<u8>> {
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
fn read_partial(path: &Path) -> Result<Table> {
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
fn finished_same(
    dir: &Path,
    fp: &str,
    shard: Shard,
    range: &std::ops::Range<usize>,
) -> Option<Summary> {
    let text = std::fs::read_to_string(dir.join(SUMMARY)).ok()?;
    let s: Summary = serde_json::from_str(&text).ok()?;
    let intact = OUTPUTS.iter().all(|f| {
        s.files
            .get(*f)
            .is_some_and(|h| file_hash(&dir.join(f)).ok().as_deref() == Some(h))
    });
    (s.fingerprint == fp
        && s.shard == shard.to_string()
        && s.range == [range.start, range.end]
        && intact)
        .then_some(s)
}

fn io_err(path: &Path) -> impl Fn(std::io::Error) -> Error + '_ {
    move |e| Error::output(path, e.to_string())
}

/// Shards of studies up to this many variants are balanced over the variants that pass the
/// constraints ([`Shard::balanced_range`]); larger ones split the index range evenly.
pub const BALANCE_MAX: usize = 10_000_000;

/// The most variants one run (one shard) takes: its report holds every row in memory.
pub const MAX_RUN_VARIANTS: usize = 20_000_000;
/// Enumeration shows progress from this many variants on.
const ENUMERATE_PROGRESS_FROM: usize = 200_000;

/// The refusal of a run too large to finish, with the estimate that says why.
fn too_many(design: &Design, shard: Shard, n: usize, n_cycles: usize) -> Error {
    // About 1 kB per results row in memory, and the CPU path's 250 variant-cycles/s on 2 cores
    // on the WLTC (docs/SCALING.md "Sizes and timings").
    let rows = n as f64 * (n_cycles + usize::from(n_cycles > 1)) as f64;
    let gb = rows * 1e3 / 1e9;
    let days = n as f64 * n_cycles as f64 / 250.0 / 86_400.0;
    let shards = n.div_ceil(MAX_RUN_VARIANTS);
    Error::input(
        &design.path,
        format!(
            "this run (shard {shard}) holds {n} variants, more than the {MAX_RUN_VARIANTS} one run takes: its report alone would hold about {gb:.0} GB in memory, and at about 250 variant-cycles/s (the CPU path on 2 cores) it would simulate for about {days:.0} days; split it into {shards} or more shards (--shard K/N), take a preview with --limit, or sample it (sampling = \"random\" or \"lhs\")"
        ),
    )
}

/// Runs a study into `opts.out` and writes its reports (see the module doc). `simulate` runs a
/// batch of variants over one cycle: the CPU path, the GPU path, or a test double.
pub fn run_study(
    design: &Design,
    cycles: &[StudyCycle],
    opts: &StudyOptions,
    simulate: &mut Simulate,
) -> Result<StudyReport> {
    run_study_with_dp(design, cycles, opts, simulate, None)
}

/// [`run_study`] on a [`Simulator`]: its path and controller (`Both`: the DP of each batch
/// on the same path beside the ECMS rows). summary.json records the simulator's backend and
/// adapter; `opts.device_batch` 0 takes the simulator's ([`Simulator::device_batch`]).
pub fn run_on(
    design: &Design,
    cycles: &[StudyCycle],
    opts: &StudyOptions,
    sim: &Simulator,
) -> Result<StudyReport> {
    let mut opts = opts.clone();
    opts.backend = sim.backend_name().into();
    opts.adapter = sim.describe();
    if opts.device_batch == 0 {
        let steps = cycles.iter().map(|c| c.cycle.steps()).max().unwrap_or(1);
        opts.device_batch = sim.device_batch(steps);
    }
    let mut segment = sim.segment(&design.powertrain);
    let mut beside = sim.beside(&design.powertrain);
    let dp_half = beside.as_mut().map(|f| f as &mut Simulate);
    run_study_with_dp(design, cycles, &opts, &mut segment, dp_half)
}

/// [`run_study`] with the simulator of the DP beside the ECMS rows (`controller.kind = "both"`):
/// `dp_simulate` runs the DP of a batch (the GPU path's `Gpu::run_dp`); None: `dp::run_batch`.
pub fn run_study_with_dp(
    design: &Design,
    cycles: &[StudyCycle],
    opts: &StudyOptions,
    simulate: &mut Simulate,
    mut dp_simulate: Option<&mut Simulate>,
) -> Result<StudyReport> {
    let t0 = Instant::now();
    if opts.batch_size == 0 {
        return Err(Error::Usage("the batch size must be >= 1".into()));
    }
    if opts.limit == Some(0) {
        return Err(Error::Usage("--limit must be >= 1".into()));
    }
    if cycles.is_empty() {
        return Err(Error::Usage("a study needs at least one cycle".into()));
    }
    for (k, c) in cycles.iter().enumerate() {
        if cycles[..k].iter().any(|o| o.cycle.name == c.cycle.name) || c.cycle.name == WEIGHTED {
            return Err(Error::Usage(format!(
                "cycle name \"{}\" is used twice or reserved: give each cycle file its own name",
                c.cycle.name
            )));
        }
        if !(c.weight.is_finite() && c.weight > 0.0) {
            return Err(Error::Usage(format!(
                "cycle {}: weight {} must be > 0",
                c.cycle.name, c.weight
            )));
        }
        let d = c.cycle.distance_m();
        if cycles.len() > 1 && (d.is_nan() || d <= 0.0) {
            return Err(Error::Usage(format!(
                "cycle {} covers no distance: weights are distance shares, so it cannot be weighted",
                c.cycle.name
            )));
        }
    }
    let set = VariantSet::from_design(design)?;
    let spec = set.sweep();
    if design.controller.kind == crate::dp::Controller::Both
        && (cycles.len() != 1 || design.settings.procedure.kind == Kind::Wltp)
    {
        return Err(Error::input(
            &design.path,
            "controller.kind = \"both\" compares the ECMS with the DP on one charge-sustaining cycle: give one cycle and procedure single",
        ));
    }
    if design.settings.procedure.kind == Kind::Wltp {
        if cycles.len() != 1 {
            return Err(Error::Usage(format!(
                "the wltp procedure repeats one cycle, {} were given",
                cycles.len()
            )));
        }
        if spec.is_some_and(|s| s.calibrate.is_some()) {
            return Err(Error::input(
                &design.path,
                "[sweep.calibrate] and procedure wltp: the procedure calibrates s itself (procedure.s_low, procedure.s_high, procedure.cs_tolerance_delta_soc); remove [sweep.calibrate]",
            ));
        }
    }
    let objectives = opts
        .objectives
        .clone()
        .or_else(|| spec.and_then(|s| s.objectives.clone()))
        .unwrap_or_else(Objective::default_pair);
    if !(2..=3).contains(&objectives.len()) {
        return Err(Error::Usage(format!(
            "a front needs 2 or 3 objectives, got {}",
            objectives.len()
        )));
    }
    for (k, o) in objectives.iter().enumerate() {
        if objectives[..k].iter().any(|x| x.column == o.column) {
            return Err(Error::Usage(format!(
                "objective {} is named twice",
                o.column
            )));
        }
    }
    let cal = spec.and_then(|s| s.calibrate);
    let total = set.len().min(opts.limit.unwrap_or(usize::MAX));
    let range = match spec {
        Some(sp) if opts.shard.count > 1 && total <= BALANCE_MAX => {
            opts.shard.balanced_range(total, &|i| {
                sp.constraints
                    .check(&design.powertrain, &set.params(i))
                    .is_none()
            })
        }
        _ => opts.shard.range(total),
    };

    if range.len() > MAX_RUN_VARIANTS {
        return Err(too_many(design, opts.shard, range.len(), cycles.len()));
    }
    // Enumerate this run's variants: validate each, drop those failing a constraint.
    let mut kept: Vec<usize> = Vec::new();
    let mut dropped: BTreeMap<String, usize> = BTreeMap::new();
    let show = !opts.quiet && range.len() >= ENUMERATE_PROGRESS_FROM;
    let mut bar =
        crate::progress::Progress::new("enumerate", "variants", range.len() as u64, 0, !show);
    for i in range.clone() {
        if (i - range.start) % 4096 == 4095 {
            bar.inc(4096);
        }
        let p = set.params(i);
        p.validate().map_err(|e| {
            Error::input(&design.path, format!("variant {i} ({}): {e}", set.name(i)))
        })?;
        match spec.and_then(|s| s.constraints.check(&design.powertrain, &p)) {
            Some(why) => *dropped.entry(why.to_string()).or_default() += 1,
            None => kept.push(i),
        }
    }
    bar.finish();
    let t_enum = t0.elapsed().as_secs_f64();

    if opts.resume && opts.force {
        return Err(Error::Usage(
            "--resume continues a run, --force starts it over: give one of them".into(),
        ));
    }
    let _lock = crate::outdir::open(&opts.out)?;
    let partial = opts.out.join(PARTIAL);
    let progress_path = opts.out.join(PROGRESS);
    let study_fp = study_fingerprint(design, cycles, opts.limit, &objectives);
    let fp = run_fingerprint(&study_fp, opts);
    let batches: Vec<&[usize]> = kept.chunks(opts.batch_size).collect();

    let finished: Vec<&str> = OUTPUTS
        .iter()
        .chain([&SUMMARY])
        .copied()
        .filter(|f| opts.out.join(f).exists())
        .collect();
    if !progress_path.exists() && !finished.is_empty() && !opts.force {
        if opts.resume {
            if let Some(summary) = finished_same(&opts.out, &study_fp, opts.shard, &range) {
                let text = format!(
                    "{}: this run is already finished (same study fingerprint {study_fp}, shard {}): nothing to do, its outputs are kept\n",
                    opts.out.display(),
                    opts.shard
                );
                return Ok(StudyReport { summary, text });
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
        let text = std::fs::read_to_string(&progress_path)
            .map_err(|e| Error::input(&progress_path, format!("cannot read: {e}")))?;
        let pr: Progress = serde_json::from_str(&text)
            .map_err(|e| Error::input(&progress_path, format!("not a progress record: {e}")))?;
        if pr.fingerprint != fp
            || pr.batches_total != batches.len()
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
        let mut header = header_line(design, &axis_columns(&set))?;
        header.pop();
        header.extend_from_slice(format!(",{CHECKSUM_COL}\n").as_bytes());
        let mut f = std::fs::File::create(&partial).map_err(io_err(&partial))?;
        f.write_all(&header).map_err(io_err(&partial))?;
        f.sync_all().map_err(io_err(&partial))?;
        let pr = Progress {
            fingerprint: fp,
            batches_total: batches.len(),
            batches_done: 0,
            partial_bytes: header.len() as u64,
            rows: 0,
            backends: Vec::new(),
            adapters: Vec::new(),
        };
        write_progress(&progress_path, &pr)?;
        pr
    };
    let resumed = state.batches_done;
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

    let done_variants: usize = batches[..state.batches_done].iter().map(|b| b.len()).sum();
    let mut bar = crate::progress::Progress::new(
        "simulate",
        "variants",
        kept.len() as u64,
        done_variants as u64,
        opts.quiet,
    );
    let t_sim = Instant::now();
    let mut runs = 0usize;
    // Rows per variant: one per cycle and a weighted one with several cycles; the procedure's one.
    let per_variant = if design.settings.procedure.kind == Kind::Wltp {
        1
    } else {
        cycles.len() + usize::from(cycles.len() > 1)
    };
    let group = opts.device_batch.max(opts.batch_size);
    let mut b = state.batches_done;
    while b < batches.len() {
        // Consecutive batches up to `group` variants go to the simulator in one call.
        let mut e = b + 1;
        let mut n = batches[b].len();
        while e < batches.len() && n + batches[e].len() <= group {
            n += batches[e].len();
            e += 1;
        }
        let idx: Vec<usize> = batches[b..e].concat();
        let rows = simulate_batch(
            design,
            &set,
            &idx,
            cycles,
            cal.as_ref(),
            simulate,
            dp_simulate.as_deref_mut(),
        )?;
        if rows.len() != idx.len() * per_variant {
            return Err(Error::Usage(format!(
                "the simulation returned {} rows for {} variants",
                rows.len(),
                idx.len()
            )));
        }
        runs += idx.len() * cycles.len();
        let mut at = 0;
        for (j, chunk) in batches.iter().enumerate().take(e).skip(b) {
            let mine = &rows[at..at + chunk.len() * per_variant];
            at += mine.len();
            let bytes = with_checksums(&csv_bytes(mine, false)?)?;
            file.write_all(&bytes).map_err(io_err(&partial))?;
            file.sync_data().map_err(io_err(&partial))?;
            state.batches_done = j + 1;
            state.partial_bytes += bytes.len() as u64;
            state.rows += mine.len();
            write_progress(&progress_path, &state)?;
            bar.inc(chunk.len() as u64);
        }
        b = e;
    }
    bar.finish();
    drop(file);
    let sim_s = t_sim.elapsed().as_secs_f64();

    let t_rep = Instant::now();
    let table = read_partial(&partial)?;
    if table.rows.len() != state.rows {
        return Err(Error::input(
            &partial,
            format!(
                "holds {} rows where {} were recorded: remove it and {PROGRESS} to start over",
                table.rows.len(),
                state.rows
            ),
        ));
    }
    let wsum: f64 = cycles.iter().map(|c| c.weight).sum();
    let mut summary = Summary {
        design: design.name.clone(),
        design_file: design.path.display().to_string(),
        sampling: match spec.map(|s| s.sampling) {
            None => "list".into(),
            Some(sweep::Sampling::Grid) => "grid".into(),
            Some(sweep::Sampling::Random { .. }) => "random".into(),
            Some(sweep::Sampling::Lhs { .. }) => "lhs".into(),
        },
        shard: opts.shard.to_string(),
        variants_total: total,
        variants_in_design: set.len(),
        range: [range.start, range.end],
        cycles: cycles
            .iter()
            .map(|c| CycleInfo {
                name: c.cycle.name.clone(),
                weight: c.weight / wsum,
                distance_km: c.cycle.distance_m() / 1000.0,
                steps: c.cycle.steps(),
            })
            .collect(),
        objectives: objectives.iter().map(|o| o.spec()).collect(),
        calibrate: cal.is_some(),
        counts: Counts {
            enumerated: range.len(),
            dropped_by_constraint: dropped.values().sum(),
            dropped,
            ..Counts::default()
        },
        backend: state.backends.join(", "),
        adapter: state.adapters.join(", "),
        fingerprint: study_fp,
        swept: swept_columns(&set),
        timings: Timings {
            enumerate_s: t_enum,
            simulate_s: sim_s,
            variant_cycles_per_s: if sim_s > 0.0 {
                runs as f64 / sim_s
            } else {
                0.0
            },
            resumed_batches: resumed,
            ..Timings::default()
        },
        ..Summary::default()
    };
    let text = finish(&opts.out, table, &objectives, &mut summary, t_rep, t0)?;
    for f in [&partial, &progress_path] {
        std::fs::remove_file(f).map_err(io_err(f))?;
    }
    Ok(StudyReport { summary, text })
}

fn write_progress(path: &Path, pr: &Progress) -> Result<()> {
    let text = serde_json::to_string_pretty(pr).map_err(|e| Error::output(path, e.to_string()))?;
    report::write_atomic(path, |w| w.write_all(text.as_bytes()))
}

/// A variant's run on one cycle: the parameters it ran with (calibrated s), its end, and with
/// calibration (calibrated, iterations).
type CycleRun = (Params, RunEnd, Option<(bool, u32)>);

/// One batch over every cycle: each variant's cycle rows, then its weighted row (several cycles).
fn simulate_batch(
    design: &Design,
    set: &VariantSet,
    idx: &[usize],
    cycles: &[StudyCycle],
    cal: Option<&Calibrate>,
    simulate: &mut Simulate,
    mut dp_simulate: Option<&mut Simulate>,
) -> Result<Vec<(Outcome, Extra)>> {
    let pt = &design.powertrain;
    let params: Vec<Params> = idx.iter().map(|&i| set.params(i)).collect();
    let names: Vec<String> = idx.iter().map(|&i| set.name(i)).collect();
    let axis_cols = axis_columns(set);
    let axes_of = |p: &Params| -> Vec<f64> {
        axis_cols
            .iter()
            .map(|k| p.get(k).unwrap_or(f64::NAN))
            .collect()
    };
    if design.settings.procedure.kind == Kind::Wltp {
        let c = &cycles[0].cycle;
        let d = c.distance_m();
        let runs = procedure::run(&params, c, &design.settings.procedure, simulate)?;
        return Ok(runs
            .iter()
            .enumerate()
            .map(|(k, r)| {
                let o = results::outcome(idx[k], &names[k], &c.name, d, pt, &r.params, &r.cs);
                let f = procedure::figures(pt, r, &design.settings, design.s_price, d);
                let extra = Extra {
                    fuel_corr_g: fuel_corrected_for(pt, &r.params, &o, design.s_price),
                    calibrated: Some(r.calibrated),
                    calib_iterations: Some(r.iterations),
                    axes: axes_of(&r.params),
                    wltp: Some(f),
                    dp: None,
                };
                (o, extra)
            })
            .collect());
    }
    // per_cycle[c][k]: variant k's row on cycle c.
    let mut per_cycle: Vec<Vec<(Outcome, Extra)>> = Vec::with_capacity(cycles.len());
    for sc in cycles {
        let c = &sc.cycle;
        let d = c.distance_m();
        let runs: Vec<CycleRun> = match cal {
            Some(cal) => calibrate(&params, cal, &mut |ps| simulate(ps, c))?
                .into_iter()
                .zip(&params)
                .map(|(r, p)| {
                    let mut q = *p;
                    q.s = r.s;
                    (q, r.end, Some((r.calibrated, r.iterations)))
                })
                .collect(),
            None => {
                let ends = simulate(&params, c)?;
                check_len(&ends, params.len())?;
                params
                    .iter()
                    .zip(ends)
                    .map(|(p, e)| (*p, e, None))
                    .collect()
            }
        };
        // `controller.kind = "both"`: the DP of the same variants (`dp_simulate`, else the CPU
        // path).
        let dp_ends = if design.controller.kind == crate::dp::Controller::Both {
            let ends = match dp_simulate.as_deref_mut() {
                Some(f) => f(&params, c)?,
                None => crate::dp::run_batch(pt, &params, c, &design.controller.dp),
            };
            check_len(&ends, params.len())?;
            Some(ends)
        } else {
            None
        };
        let rows = runs
            .iter()
            .enumerate()
            .map(|(k, (p, end, calib))| {
                let o = results::outcome(idx[k], &names[k], &c.name, d, pt, p, end);
                let extra = Extra {
                    fuel_corr_g: fuel_corrected_for(pt, p, &o, design.s_price),
                    calibrated: calib.map(|x| x.0),
                    calib_iterations: calib.map(|x| x.1),
                    axes: axes_of(p),
                    wltp: None,
                    dp: dp_ends
                        .as_ref()
                        .map(|e| dp_gap(pt, p, end, &e[k], design.s_price)),
                };
                (o, extra)
            })
            .collect();
        per_cycle.push(rows);
    }
    let weights: Vec<f64> = cycles.iter().map(|c| c.weight).collect();
    let mut out = Vec::with_capacity(idx.len() * (cycles.len() + 1));
    for k in 0..idx.len() {
        let mine: Vec<&(Outcome, Extra)> = per_cycle.iter().map(|rows| &rows[k]).collect();
        out.extend(mine.iter().map(|r| (*r).clone()));
        if cycles.len() > 1 {
            let outcomes: Vec<Outcome> = mine.iter().map(|r| r.0.clone()).collect();
            let o = weighted_outcome(&outcomes, &weights);
            let x = repetition_shares(
                &weights,
                &outcomes.iter().map(|r| r.distance_km).collect::<Vec<_>>(),
            );
            let extra = Extra {
                fuel_corr_g: mine.iter().zip(&x).map(|(r, x)| x * r.1.fuel_corr_g).sum(),
                calibrated: cal.map(|_| mine.iter().all(|r| r.1.calibrated == Some(true))),
                calib_iterations: cal
                    .map(|_| mine.iter().filter_map(|r| r.1.calib_iterations).sum()),
                axes: mine[0].1.axes.clone(),
                wltp: None,
                dp: None,
            };
            out.push((o, extra));
        }
    }
    Ok(out)
}

// ---------------------------------------------------------------------------------------------
// Reports (shared by a run and a merge)
// ---------------------------------------------------------------------------------------------

/// Sorts the table by variant, writes results.csv, pareto.csv, the plots and summary.json, and
/// returns the stdout text. Also fills the summary's counts, best variants and timings.
fn finish(
    out: &Path,
    mut table: Table,
    objectives: &[Objective],
    summary: &mut Summary,
    t_rep: Instant,
    t0: Instant,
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
    table.write(&results_path, None)?;

    // The rows that stand for a variant: its weighted row with several cycles, else its row.
    let ccol = table.col_or_err("cycle", &results_path)?;
    let multi = summary.cycles.len() > 1;
    let primary: Vec<usize> = (0..table.rows.len())
        .filter(|&k| !multi || table.rows[k].get(ccol) == Some(WEIGHTED))
        .collect();
    let unmet_col = table.col_or_err("unmet_steps", &results_path)?;
    let unmet = table.numbers(unmet_col);
    let cal_col = table.col_or_err("calibrated", &results_path)?;
    // Off the front: rows with unmet steps, and rows whose calibration of s failed (their SoC
    // change is not the one the study compares at).
    let (cands, excluded): (Vec<usize>, Vec<usize>) = primary
        .iter()
        .partition(|&&k| unmet[k] == 0.0 && table.rows[k].get(cal_col) != Some("false"));
    let mut values: Vec<Vec<f64>> = Vec::with_capacity(objectives.len());
    for o in objectives {
        let col = table.col(&o.column).ok_or_else(|| {
            Error::input(
                &results_path,
                format!("objective column {} is not in results.csv", o.column),
            )
        })?;
        values.push(table.numbers(col));
    }
    let senses: Vec<Sense> = objectives.iter().map(|o| o.sense).collect();
    let cand_values: Vec<Vec<f64>> = values
        .iter()
        .map(|v| cands.iter().map(|&k| v[k]).collect())
        .collect();
    let front: Vec<usize> = pareto::front(&cand_values, &senses)
        .into_iter()
        .map(|j| cands[j])
        .collect();
    table.write(&out.join("pareto.csv"), Some(&front))?;

    // Plots: first objective across, second up.
    let pts = |rows: &[usize]| -> Vec<(f64, f64)> {
        rows.iter().map(|&k| (values[0][k], values[1][k])).collect()
    };
    let dropped = summary.counts.dropped_by_constraint;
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
    let chart = plot::Chart {
        title: format!("{}: Pareto front", summary.design),
        subtitle: format!(
            "{} | {} variants run{}, {} dropped by constraints | backend {}",
            cycles_txt,
            primary.len(),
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
        cloud: pts(&cands),
        excluded: pts(&excluded),
        front: pts(&front),
        join_front: objectives.len() == 2,
        front_label: if objectives.len() == 2 {
            "Pareto front".to_string()
        } else {
            format!("front over 3 objectives (+ {})", objectives[2].column)
        },
    };
    let svg = plot::svg(&chart);
    report::write_atomic(&out.join("pareto.svg"), |w| w.write_all(svg.as_bytes()))?;
    let png = plot::png(&chart).map_err(|e| Error::output(out.join("pareto.png"), e))?;
    report::write_atomic(&out.join("pareto.png"), |w| w.write_all(&png))?;

    // Counts and the best variant per objective.
    let ncol = table.col_or_err("name", &results_path)?;
    summary.counts.run = primary.len();
    summary.counts.rows = table.rows.len();
    summary.counts.with_unmet_steps = excluded.len();
    summary.counts.not_calibrated = primary
        .iter()
        .filter(|&&k| table.rows[k].get(cal_col) == Some("false"))
        .count();
    summary.counts.on_front = front.len();
    summary.best = objectives
        .iter()
        .zip(&values)
        .filter_map(|(o, v)| {
            let mut best: Option<usize> = None;
            for &k in &cands {
                if v[k].is_nan() {
                    continue;
                }
                if best.is_none_or(|b| o.better(v[k], v[b])) {
                    best = Some(k);
                }
            }
            best.map(|k| Best {
                objective: o.spec(),
                variant: key(&table.rows[k]).unwrap_or(0),
                name: table.rows[k].get(ncol).unwrap_or("").to_string(),
                value: Some(v[k]).filter(|x| x.is_finite()),
            })
        })
        .collect();
    summary.timings.report_s = t_rep.elapsed().as_secs_f64();
    summary.timings.total_s = t0.elapsed().as_secs_f64();
    summary.files = OUTPUTS
        .iter()
        .map(|f| Ok((f.to_string(), file_hash(&out.join(f))?)))
        .collect::<Result<_>>()?;
    let json = serde_json::to_string_pretty(&*summary)
        .map_err(|e| Error::output(out.join("summary.json"), e.to_string()))?;
    report::write_atomic(&out.join("summary.json"), |w| {
        w.write_all(json.as_bytes())?;
        w.write_all(b"\n")
    })?;
    Ok(summary_text(summary, &table, &front, objectives))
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
    let c = &summary.counts;
    let mut t = String::new();
    let _ = writeln!(
        t,
        "{}: {} variant(s) enumerated, {} dropped by constraints{}, {} run, {} with unmet steps{}, {} on the front",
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
    if front.is_empty() {
        let _ = writeln!(t, "the front is empty");
        return t;
    }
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
    for &r in order.iter().take(20) {
        for (n, k) in &cols {
            let raw = table.rows[r].get(*k).unwrap_or("");
            let shown = match raw.parse::<f64>() {
                Ok(x) if n != "variant" && x.is_finite() && x.fract() != 0.0 => {
                    let digits = if x.abs() >= 100.0 { 1 } else { 3 };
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

// ---------------------------------------------------------------------------------------------
// Merge
// ---------------------------------------------------------------------------------------------

/// Joins the outputs of shard runs (each folder with results.csv and summary.json) into `out`:
/// results.csv, pareto.csv, the plots and summary.json as one unsharded run writes them. The
/// shards must come from the same study and together cover its variants exactly once.
pub fn merge(dirs: &[PathBuf], out: &Path) -> Result<StudyReport> {
    merge_into(dirs, out, false)
}

/// [`merge`]; `force`: write into a non-empty `out` (never into one of the shard folders).
pub fn merge_into(dirs: &[PathBuf], out: &Path, force: bool) -> Result<StudyReport> {
    let t0 = Instant::now();
    if dirs.is_empty() {
        return Err(Error::Usage("merge needs at least one shard folder".into()));
    }
    if let Ok(o) = out.canonicalize() {
        for d in dirs {
            if d.canonicalize().is_ok_and(|c| c == o) {
                return Err(Error::Usage(format!(
                    "--out {} is one of the shard folders to merge: write the merge to a folder of its own",
                    out.display()
                )));
            }
        }
        let used = std::fs::read_dir(out)
            .map_err(|e| Error::output(out, e.to_string()))?
            .next()
            .is_some();
        if used && !force {
            return Err(Error::Usage(format!(
                "--out {} is not empty: merge into a new or empty folder, or add --force to replace its outputs",
                out.display()
            )));
        }
    }
    // Each shard folder locked while it is read, so that a run still writing there is noticed.
    let mut locks = Vec::with_capacity(dirs.len());
    let mut parts: Vec<(Summary, Table, PathBuf)> = Vec::with_capacity(dirs.len());
    for d in dirs {
        if !d.is_dir() {
            return Err(Error::input(d, "not a folder"));
        }
        // A folder given twice is locked once (the coverage check reports the overlap).
        let canon = d.canonicalize().unwrap_or_else(|_| d.clone());
        if !locks.iter().any(|(c, _)| *c == canon) {
            locks.push((canon, crate::outdir::Lock::acquire(d)?));
        }
        if d.join(PROGRESS).exists() {
            return Err(Error::input(
                d.join(PROGRESS),
                format!(
                    "{} holds an unfinished run: finish it (sweep ... --resume) before merging",
                    d.display()
                ),
            ));
        }
        let sp = d.join(SUMMARY);
        let text = crate::input::read_text(&sp, crate::input::MAX_RECORD_BYTES).map_err(|e| {
            Error::input(
                &sp,
                format!("cannot read (is {} a finished shard?): {e}", d.display()),
            )
        })?;
        let s: Summary = serde_json::from_str(&text)
            .map_err(|e| Error::input(&sp, format!("not a study summary: {e}")))?;
        if s.fingerprint.is_empty() {
            return Err(Error::input(
                &sp,
                "carries no study fingerprint (written by an older hevsweep): rerun the shard",
            ));
        }
        for f in OUTPUTS {
            let got = file_hash(&d.join(f))?;
            if s.files.get(f) != Some(&got) {
                return Err(Error::input(
                    d.join(f),
                    format!(
                        "is not the file that {} recorded (another run wrote it, or it was changed): rerun the shard with --force",
                        sp.display()
                    ),
                ));
            }
        }
        let table = Table::read(&d.join("results.csv"))?;
        parts.push((s, table, d.clone()));
    }
    parts.sort_by_key(|p| p.0.range[0]);
    let (first, first_table, first_dir) = &parts[0];
    let same = |s: &Summary| {
        s.fingerprint == first.fingerprint
            && s.design == first.design
            && s.sampling == first.sampling
            && s.variants_total == first.variants_total
            && s.variants_in_design == first.variants_in_design
            && s.cycles == first.cycles
            && s.objectives == first.objectives
            && s.calibrate == first.calibrate
    };
    for (s, t, d) in &parts[1..] {
        if !same(s) {
            return Err(Error::input(
                d.join("summary.json"),
                format!(
                    "comes from a different study than {} (its fingerprint differs: design, sampling, variant count, cycles, objectives or calibration)",
                    first_dir.display()
                ),
            ));
        }
        if t.header != first_table.header {
            return Err(Error::input(
                d.join("results.csv"),
                format!(
                    "its columns differ from {}",
                    first_dir.join("results.csv").display()
                ),
            ));
        }
    }
    let mut at = 0usize;
    for (s, _, d) in &parts {
        if s.range[0] != at {
            let msg = if s.range[0] > at {
                format!(
                    "no shard covers variants {at}..{} (shard folders given: {})",
                    s.range[0],
                    dirs.len()
                )
            } else {
                format!(
                    "its variants {}..{} overlap another shard's",
                    s.range[0], s.range[1]
                )
            };
            return Err(Error::input(d.join("summary.json"), msg));
        }
        at = s.range[1];
    }
    if at != first.variants_total {
        return Err(Error::Usage(format!(
            "the shards cover variants 0..{at} of {}: shard(s) missing",
            first.variants_total
        )));
    }
    let objectives: Vec<Objective> = first
        .objectives
        .iter()
        .map(|o| Objective::parse(o))
        .collect::<std::result::Result<_, _>>()
        .map_err(|e| Error::input(first_dir.join("summary.json"), e))?;

    let mut summary = Summary {
        design: first.design.clone(),
        design_file: first.design_file.clone(),
        sampling: first.sampling.clone(),
        shard: Shard::default().to_string(),
        variants_total: first.variants_total,
        variants_in_design: first.variants_in_design,
        range: [0, first.variants_total],
        cycles: first.cycles.clone(),
        objectives: first.objectives.clone(),
        calibrate: first.calibrate,
        fingerprint: first.fingerprint.clone(),
        swept: first.swept.clone(),
        merged_from: parts.iter().map(|p| p.2.display().to_string()).collect(),
        ..Summary::default()
    };
    let uniq = |f: &dyn Fn(&Summary) -> &String| {
        let mut v: Vec<String> = Vec::new();
        for p in &parts {
            let x = f(&p.0);
            if !x.is_empty() && !v.contains(x) {
                v.push(x.clone());
            }
        }
        v.join(", ")
    };
    summary.backend = uniq(&|s| &s.backend);
    summary.adapter = uniq(&|s| &s.adapter);
    let mut rows = Vec::new();
    let header = first_table.header.clone();
    let mut runs = 0.0;
    for (s, t, _) in parts {
        summary.counts.enumerated += s.counts.enumerated;
        summary.counts.dropped_by_constraint += s.counts.dropped_by_constraint;
        for (k, v) in &s.counts.dropped {
            *summary.counts.dropped.entry(k.clone()).or_default() += v;
        }
        summary.timings.enumerate_s += s.timings.enumerate_s;
        summary.timings.simulate_s += s.timings.simulate_s;
        runs += s.timings.variant_cycles_per_s * s.timings.simulate_s;
        rows.extend(t.rows);
    }
    if summary.timings.simulate_s > 0.0 {
        summary.timings.variant_cycles_per_s = runs / summary.timings.simulate_s;
    }
    let _lock = crate::outdir::open(out)?;
    for f in OUTPUTS.iter().chain([&SUMMARY, &PARTIAL, &PROGRESS]) {
        let path = out.join(f);
        if path.exists() {
            std::fs::remove_file(&path).map_err(io_err(&path))?;
        }
    }
    let table = Table { header, rows };
    let text = finish(out, table, &objectives, &mut summary, Instant::now(), t0)?;
    Ok(StudyReport { summary, text })
}

// ---------------------------------------------------------------------------------------------
// The rows of a run outside a study (`hevsweep run` on a design without a [sweep])
// ---------------------------------------------------------------------------------------------

/// Every variant of the design's list over one cycle under its procedure, as results.csv rows
/// (with the WLTP procedure: calibrated, with its figures). `simulate` as for [`run_study`].
pub fn design_rows(
    design: &Design,
    cycle: &Cycle,
    simulate: &mut Simulate,
) -> Result<Vec<(Outcome, Extra)>> {
    let set = VariantSet::from_design(design)?;
    let idx: Vec<usize> = (0..set.len()).collect();
    let cycles = [StudyCycle {
        cycle: cycle.clone(),
        weight: 1.0,
    }];
    simulate_batch(design, &set, &idx, &cycles, None, simulate, None)
}

/// Writes rows as results.csv (header from the row type, atomically).
pub fn write_rows(path: &Path, design: &Design, rows: &[(Outcome, Extra)]) -> Result<()> {
    let set = VariantSet::from_design(design)?;
    let mut bytes = header_line(design, &axis_columns(&set))?;
    bytes.extend(csv_bytes(rows, false)?);
    report::write_atomic(path, |w| w.write_all(&bytes))
}
