//! The design-space sweep: which variants a study runs, read from the design's `[sweep]` table.
//!
//! ```toml
//! [sweep]
//! sampling = "grid"        # "grid" (Cartesian product, the default) | "random" | "lhs"
//! samples = 5000           # random / lhs only (required there)
//! seed = 1                 # random / lhs only (0 when absent)
//! s = "calibrate"          # optional: calibrate ecms.s per variant (see `Calibrate`)
//! [sweep.axes]             # Params::KEYS entries, values in the key's unit, declaration order kept
//! "battery.n_series" = [96, 108, 120]                          # a list
//! "machine.rear_final_drive_ratio" = { start = 9.0, stop = 13.0, count = 5 }
//! "ecms.s" = { start = 2.0, stop = 3.5, step = 0.25 }
//! [sweep.constraints]      # the design-time ones drop variants before they run; limits on
//! pack_voltage_min_v = 300.0  # any other results column (COLUMN_min / COLUMN_max) keep the
//! t_0_100_s_max = 9.0      # rows that fail them off the front
//! [sweep.calibrate]        # only with s = "calibrate"
//! tolerance_delta_soc = 0.01
//! [[sweep.cycles]]         # optional: several cycles with weights (distance shares)
//! file = "../cycles/udds.csv"
//! weight = 0.55
//! [sweep.pareto]
//! objectives = ["fuel_g:min", "cycles_to_eol:max"]
//! ```
//!
//! Variant `i` of a sweep is always the same parameter set, whatever the shard or limit:
//! - grid: `i` read as a mixed-radix number over the axes, the LAST axis varying fastest;
//! - random: each coordinate of point `i` is drawn from a hash of (seed, i, axis) alone
//!   (splitmix64), so point `i` does not depend on how many points are drawn;
//! - lhs (Latin hypercube): axis `a` is cut into `samples` equal strata; a permutation of the
//!   strata per axis, drawn from the seed, gives point `i` its stratum, and a hash of
//!   (seed, i, axis) its place inside the stratum. Every stratum of every axis is hit once.
//!
//! In random and LHS sampling a list axis picks one of its items (uniformly, or stratum by
//! stratum), a range axis draws from [start, stop]; the integer axes `battery.n_series` and
//! `battery.n_parallel` draw a whole number uniformly from the integers inside [start, stop]
//! (rounding the draw to the integer grid, each integer with the same probability).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use toml::{Table, Value};

use crate::error::{Error, Result};
use crate::model::Powertrain;
use crate::params::Params;
use crate::pareto::Objective;

/// Parameters that only take whole numbers.
pub const INTEGER_KEYS: [&str; 2] = ["battery.n_series", "battery.n_parallel"];

/// Largest grid a sweep may enumerate.
pub const MAX_VARIANTS: usize = 1_000_000_000;
/// Largest Latin hypercube (it keeps one permutation of the strata per axis in memory).
pub const MAX_LHS_SAMPLES: usize = 20_000_000;

/// Tolerance within which a range's stop counts as on its step grid.
const STEP_TOL: f64 = 1e-9;

/// How the variants of a sweep are drawn.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Sampling {
    /// The Cartesian product of the axes.
    Grid,
    /// `samples` independent uniform points.
    Random { samples: usize, seed: u64 },
    /// A Latin hypercube of `samples` points.
    Lhs { samples: usize, seed: u64 },
}

/// One swept parameter.
#[derive(Clone, Debug, PartialEq)]
pub struct Axis {
    /// The `Params::KEYS` entry.
    pub key: String,
    /// The grid points in the key's unit: the list's items, or the range's points.
    pub values: Vec<f64>,
    /// Given as a list: random and LHS sampling pick among the items.
    pub is_list: bool,
    /// A whole-number parameter (`INTEGER_KEYS`).
    pub integer: bool,
    /// The smallest and largest value (a range's start and stop).
    pub lo: f64,
    pub hi: f64,
}

impl Axis {
    /// The value at the fraction `u` in [0, 1) of the axis, for random and LHS sampling.
    pub fn at_fraction(&self, u: f64) -> f64 {
        let u = u.clamp(0.0, 1.0);
        if self.is_list {
            let n = self.values.len();
            return self.values[((u * n as f64) as usize).min(n - 1)];
        }
        if self.integer {
            let first = self.lo.ceil();
            let last = self.hi.floor();
            let n = (last - first + 1.0).max(1.0);
            return (first + (u * n).floor()).min(last.max(first));
        }
        self.lo + u * (self.hi - self.lo)
    }
}

/// Limits a variant must meet to be run (each optional). Checked in the order of `NAMES`; the
/// first one failed names why the variant was dropped.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Constraints {
    /// Lower limit on the nominal pack voltage (V), see [`Constraints::pack_voltage_v`].
    pub pack_voltage_min_v: Option<f64>,
    pub pack_voltage_max_v: Option<f64>,
    /// Limits on the pack energy (kWh), `model::battery::pack_kwh`.
    pub pack_kwh_min: Option<f64>,
    pub pack_kwh_max: Option<f64>,
    /// Limits on the vehicle test mass including the pack (kg), `Params::vehicle_mass_kg`.
    pub mass_kg_min: Option<f64>,
    pub mass_kg_max: Option<f64>,
}

impl Constraints {
    /// The constraint keys of `[sweep.constraints]`, in checking order.
    pub const NAMES: [&'static str; 6] = [
        "pack_voltage_min_v",
        "pack_voltage_max_v",
        "pack_kwh_min",
        "pack_kwh_max",
        "mass_kg_min",
        "mass_kg_max",
    ];

    /// Nominal pack voltage (V): n_s times the cell table's open-circuit voltage at SoC 0.5
    /// (`model::battery::pack_nominal_voltage_v`).
    pub fn pack_voltage_v(pt: &Powertrain, p: &Params) -> f64 {
        crate::model::battery::pack_nominal_voltage_v(&pt.cell, p.n_series)
    }

    /// None when the variant meets every constraint, else the key of the first one it fails.
    pub fn check(&self, pt: &Powertrain, p: &Params) -> Option<&'static str> {
        let v = Self::pack_voltage_v(pt, p);
        let kwh =
            crate::model::battery::pack_kwh(&pt.cell, p.n_series, p.n_parallel, p.cell_capacity_ah);
        let m = p.vehicle_mass_kg();
        let checks = [
            (self.pack_voltage_min_v, v, true),
            (self.pack_voltage_max_v, v, false),
            (self.pack_kwh_min, kwh, true),
            (self.pack_kwh_max, kwh, false),
            (self.mass_kg_min, m, true),
            (self.mass_kg_max, m, false),
        ];
        for (k, (limit, value, is_min)) in checks.into_iter().enumerate() {
            let Some(limit) = limit else { continue };
            let ok = if is_min {
                value >= limit
            } else {
                value <= limit
            };
            if !ok {
                return Some(Self::NAMES[k]);
            }
        }
        None
    }

    fn slot(&mut self, name: &str) -> Option<&mut Option<f64>> {
        Some(match name {
            "pack_voltage_min_v" => &mut self.pack_voltage_min_v,
            "pack_voltage_max_v" => &mut self.pack_voltage_max_v,
            "pack_kwh_min" => &mut self.pack_kwh_min,
            "pack_kwh_max" => &mut self.pack_kwh_max,
            "mass_kg_min" => &mut self.mass_kg_min,
            "mass_kg_max" => &mut self.mass_kg_max,
            _ => return None,
        })
    }
}

/// A limit on a results.csv column, `[sweep.constraints] COLUMN_min` or `COLUMN_max` for any
/// column that is not one of [`Constraints::NAMES`]: checked on the rows after they ran. A row
/// that fails one (NaN fails every limit) stays in results.csv and is off the front.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ResultLimit {
    pub column: String,
    pub limit: f64,
    /// True for a lower limit (`_min`: value >= limit), false for an upper one.
    pub min: bool,
}

impl ResultLimit {
    /// Whether a row's value meets the limit.
    pub fn holds(&self, value: f64) -> bool {
        if self.min {
            value >= self.limit
        } else {
            value <= self.limit
        }
    }

    /// The design key it was declared by (`sweep.constraints.COLUMN_min`).
    pub fn key(&self) -> String {
        format!(
            "sweep.constraints.{}_{}",
            self.column,
            if self.min { "min" } else { "max" }
        )
    }

    /// "column >= limit" or "column <= limit".
    pub fn spec(&self) -> String {
        format!(
            "{} {} {}",
            self.column,
            if self.min { ">=" } else { "<=" },
            self.limit
        )
    }
}

/// Per-variant calibration of the equivalence factor (`s = "calibrate"` in `[sweep]`): s is
/// searched in [s_low, s_high] until |delta_soc| <= tolerance_delta_soc, and the design's
/// `ecms.s` is ignored. See `study::calibrate`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Calibrate {
    pub tolerance_delta_soc: f64,
    pub s_low: f64,
    pub s_high: f64,
    /// Most simulations per variant and cycle, the two bracket ends included (>= 2).
    pub max_iter: u32,
}

impl Default for Calibrate {
    fn default() -> Self {
        Calibrate {
            tolerance_delta_soc: 0.01,
            s_low: 1.0,
            s_high: 5.0,
            max_iter: 30,
        }
    }
}

/// One cycle of a multi-cycle study and its weight (a share of the distance driven; the
/// weights are normalised to sum 1).
#[derive(Clone, Debug, PartialEq)]
pub struct CycleSpec {
    /// Resolved against the design file's folder.
    pub file: PathBuf,
    pub weight: f64,
}

/// A parsed `[sweep]` table.
#[derive(Clone, Debug)]
pub struct SweepSpec {
    /// The design file, for error messages.
    pub path: PathBuf,
    /// The design's base parameters; every variant starts from them.
    pub base: Params,
    pub axes: Vec<Axis>,
    pub sampling: Sampling,
    pub constraints: Constraints,
    /// `[sweep.constraints]` on result columns, in the order written.
    pub result_limits: Vec<ResultLimit>,
    pub calibrate: Option<Calibrate>,
    /// `[[sweep.cycles]]`; empty when absent (the design's own cycle then).
    pub cycles: Vec<CycleSpec>,
    /// `[sweep.pareto] objectives`; None when absent (the study's default pair).
    pub objectives: Option<Vec<Objective>>,
    /// LHS only: per axis, the stratum of each point.
    lhs_strata: Vec<Vec<u32>>,
    len: usize,
}

impl SweepSpec {
    /// Number of variants.
    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The swept keys, in declaration order.
    pub fn axis_keys(&self) -> Vec<&str> {
        self.axes.iter().map(|a| a.key.as_str()).collect()
    }

    /// The swept values of variant `i` (in each key's unit), in axis order. Panics if i >= len().
    pub fn axis_values(&self, i: usize) -> Vec<f64> {
        assert!(i < self.len, "variant {i} of a sweep of {}", self.len);
        match self.sampling {
            Sampling::Grid => {
                let mut rest = i;
                let mut out = vec![0.0; self.axes.len()];
                for (k, axis) in self.axes.iter().enumerate().rev() {
                    let n = axis.values.len();
                    out[k] = axis.values[rest % n];
                    rest /= n;
                }
                out
            }
            Sampling::Random { seed, .. } => self
                .axes
                .iter()
                .enumerate()
                .map(|(a, axis)| axis.at_fraction(unit(seed, STREAM_RANDOM, i as u64, a as u64)))
                .collect(),
            Sampling::Lhs { samples, seed } => self
                .axes
                .iter()
                .enumerate()
                .map(|(a, axis)| {
                    let stratum = self.lhs_strata[a][i] as f64;
                    let inside = unit(seed, STREAM_LHS_POINT, i as u64, a as u64);
                    axis.at_fraction((stratum + inside) / samples as f64)
                })
                .collect(),
        }
    }

    /// The parameters of variant `i`: the base with every axis set. Panics if i >= len().
    pub fn params(&self, i: usize) -> Params {
        let mut p = self.base;
        for (axis, v) in self.axes.iter().zip(self.axis_values(i)) {
            p.set(&axis.key, v);
        }
        p
    }

    /// The name of variant `i` in results: "v" and the index.
    pub fn name(&self, i: usize) -> String {
        format!("v{i}")
    }
}

/// The `[[sweep.cycles]]` of a design file's `[sweep]` table alone, resolved against the file's
/// folder.
pub fn cycle_specs(path: &Path, table: &Table) -> Result<Vec<CycleSpec>> {
    parse_cycles(table.get("cycles"), &folder_of(path)).map_err(|e| Error::input(path, e))
}

fn folder_of(path: &Path) -> PathBuf {
    path.parent().map(|d| d.to_path_buf()).unwrap_or_default()
}

/// One named parameter set: a design's variant, or a sweep's.
#[derive(Clone, Debug)]
pub struct Variant {
    pub name: String,
    pub params: Params,
}

/// The variants a study runs: a sweep, or the design's own list (or its base alone).
#[derive(Clone, Debug)]
pub enum VariantSet {
    Sweep(Box<SweepSpec>),
    List(Vec<Variant>),
}

impl VariantSet {
    pub fn len(&self) -> usize {
        match self {
            VariantSet::Sweep(s) => s.len(),
            VariantSet::List(v) => v.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub fn params(&self, i: usize) -> Params {
        match self {
            VariantSet::Sweep(s) => s.params(i),
            VariantSet::List(v) => v[i].params,
        }
    }

    pub fn name(&self, i: usize) -> String {
        match self {
            VariantSet::Sweep(s) => s.name(i),
            VariantSet::List(v) => v[i].name.clone(),
        }
    }

    pub fn sweep(&self) -> Option<&SweepSpec> {
        match self {
            VariantSet::Sweep(s) => Some(s),
            VariantSet::List(_) => None,
        }
    }
}

const SWEEP_KEYS: [&str; 8] = [
    "sampling",
    "samples",
    "seed",
    "s",
    "axes",
    "constraints",
    "calibrate",
    "cycles",
];

impl SweepSpec {
    /// Parses a design file's `[sweep]` table over its base parameters (`Design::parse` does,
    /// once); the error names the offending key.
    pub fn parse(path: &Path, base: &Params, t: &Table) -> std::result::Result<SweepSpec, String> {
        parse_sweep(path, base, t)
    }
}

fn parse_sweep(path: &Path, base: &Params, t: &Table) -> std::result::Result<SweepSpec, String> {
    check_sweep_keys(t)?;
    let sampling = parse_sampling(t)?;
    let calibrate = parse_sweep_calibrate(t)?;

    let axes = parse_axes(t.get("axes"), base)?;
    if calibrate.is_some() && axes.iter().any(|a| a.key == "ecms.s") {
        return Err(
            "sweep.axes.\"ecms.s\": s cannot be an axis when sweep.s = \"calibrate\" (use one)"
                .into(),
        );
    }
    let (constraints, result_limits) = parse_constraints(t.get("constraints"))?;
    let cycles = parse_cycles(t.get("cycles"), &folder_of(path))?;
    let objectives = match t.get("pareto") {
        None => None,
        Some(v) => Some(parse_pareto(v)?),
    };

    let len = variant_count(&sampling, &axes)?;
    let lhs_strata = match sampling {
        Sampling::Lhs { samples, seed } => (0..axes.len())
            .map(|a| permutation(samples, seed, a as u64))
            .collect(),
        _ => Vec::new(),
    };
    Ok(SweepSpec {
        path: path.to_path_buf(),
        base: *base,
        axes,
        sampling,
        constraints,
        result_limits,
        calibrate,
        cycles,
        objectives,
        lhs_strata,
        len,
    })
}

/// Refuses a key of `[sweep]` it does not take.
fn check_sweep_keys(t: &Table) -> std::result::Result<(), String> {
    for key in t.keys() {
        if !SWEEP_KEYS.contains(&key.as_str()) && key != "pareto" {
            return Err(format!(
                "unknown key sweep.{key} (accepted: {}, pareto)",
                SWEEP_KEYS.join(", ")
            ));
        }
    }
    Ok(())
}

/// `sweep.sampling` with its `samples` and `seed` (grid when none is given).
fn parse_sampling(t: &Table) -> std::result::Result<Sampling, String> {
    let sampling_name = match t.get("sampling") {
        None => "grid",
        Some(Value::String(s)) => s.as_str(),
        Some(v) => return Err(format!("sweep.sampling must be a string, got {v}")),
    };
    let samples = match t.get("samples") {
        None => None,
        Some(v) => match v.as_integer() {
            Some(n) if n >= 1 => Some(n as usize),
            Some(0) => return Err("sweep.samples must be >= 1, got 0".into()),
            _ => {
                return Err(format!(
                    "sweep.samples must be a whole number >= 1, got {v}"
                ))
            }
        },
    };
    let seed = match t.get("seed") {
        None => None,
        Some(v) => match v.as_integer() {
            Some(n) if n >= 0 => Some(n as u64),
            _ => return Err(format!("sweep.seed must be a whole number >= 0, got {v}")),
        },
    };
    let sampling = match sampling_name {
        "grid" => {
            if samples.is_some() || seed.is_some() {
                return Err(
                    "sweep.samples and sweep.seed apply to sampling = \"random\" or \"lhs\" only"
                        .into(),
                );
            }
            Sampling::Grid
        }
        "random" | "lhs" => {
            let Some(samples) = samples else {
                return Err(format!(
                    "sweep.samples is required with sampling = \"{sampling_name}\""
                ));
            };
            let seed = seed.unwrap_or(0);
            if sampling_name == "random" {
                if samples > MAX_VARIANTS {
                    return Err(format!("sweep.samples must be at most {MAX_VARIANTS}"));
                }
                Sampling::Random { samples, seed }
            } else {
                if samples > MAX_LHS_SAMPLES {
                    return Err(format!(
                        "sweep.samples must be at most {MAX_LHS_SAMPLES} with sampling = \"lhs\""
                    ));
                }
                Sampling::Lhs { samples, seed }
            }
        }
        other => {
            return Err(format!(
                "sweep.sampling: unknown sampling \"{other}\" (accepted: grid, random, lhs)"
            ))
        }
    };
    Ok(sampling)
}

/// `sweep.s = "calibrate"` and its `[sweep.calibrate]`: the calibration, if any.
fn parse_sweep_calibrate(t: &Table) -> std::result::Result<Option<Calibrate>, String> {
    let calibrating = match t.get("s") {
        None => false,
        Some(Value::String(s)) if s == "calibrate" => true,
        Some(v) => {
            return Err(format!(
                "sweep.s must be \"calibrate\" (to sweep s, add \"ecms.s\" under [sweep.axes]), got {v}"
            ))
        }
    };
    let calibrate = match (calibrating, t.get("calibrate")) {
        (false, None) => None,
        (false, Some(_)) => {
            return Err("[sweep.calibrate] is given but sweep.s is not \"calibrate\"".into())
        }
        (true, None) => Some(Calibrate::default()),
        (true, Some(v)) => Some(parse_calibrate(v)?),
    };
    Ok(calibrate)
}

/// The number of variants a sweep draws: the grid's size (at most `MAX_VARIANTS`), or the
/// samples.
fn variant_count(sampling: &Sampling, axes: &[Axis]) -> std::result::Result<usize, String> {
    let len = match *sampling {
        Sampling::Grid => {
            let mut n: usize = 1;
            for a in axes {
                n = n
                    .checked_mul(a.values.len())
                    .filter(|&n| n <= MAX_VARIANTS)
                    .ok_or_else(|| {
                        format!("[sweep.axes]: the grid has more than {MAX_VARIANTS} variants")
                    })?;
            }
            n
        }
        Sampling::Random { samples, .. } | Sampling::Lhs { samples, .. } => samples,
    };
    Ok(len)
}

fn as_f64(v: &Value) -> Option<f64> {
    match v {
        Value::Integer(i) => Some(*i as f64),
        Value::Float(f) => Some(*f),
        _ => None,
    }
}

/// Rounds to 12 significant digits, so that 2.4 + 0.1 k prints as 2.5 and not 2.5000000000000004.
fn tidy(v: f64) -> f64 {
    if v == 0.0 || !v.is_finite() {
        return v;
    }
    format!("{v:.11e}").parse().unwrap_or(v)
}

fn parse_axes(v: Option<&Value>, base: &Params) -> std::result::Result<Vec<Axis>, String> {
    let Some(v) = v else {
        return Err("missing [sweep.axes]: a sweep needs at least one axis".into());
    };
    let Some(t) = v.as_table() else {
        return Err("sweep.axes must be a table of key = values".into());
    };
    if t.is_empty() {
        return Err("[sweep.axes] is empty: a sweep needs at least one axis".into());
    }
    // One syntax for keys, as in [[variants]]: `"battery.n_series" = ...` (a quoted key) and
    // `battery.n_series = ...` (a dotted key, which TOML reads as a table `battery`) both name
    // the parameter battery.n_series.
    let mut entries: Vec<(String, &Value)> = Vec::with_capacity(t.len());
    for (key, value) in t {
        match value {
            Value::Table(sub) if !Params::KEYS.contains(&key.as_str()) && !key.contains('.') => {
                for (k, v) in sub {
                    entries.push((format!("{key}.{k}"), v));
                }
            }
            _ => entries.push((key.clone(), value)),
        }
    }
    let mut axes = Vec::with_capacity(entries.len());
    // Declaration order: the crate enables toml's `preserve_order`, so `Table` iterates as written.
    for (key, value) in entries {
        let key = &key;
        let name = format!("sweep.axes.\"{key}\"");
        if !Params::KEYS.contains(&key.as_str()) {
            return Err(format!(
                "{name}: unknown parameter {key} (accepted: {})",
                Params::KEYS.join(", ")
            ));
        }
        let integer = INTEGER_KEYS.contains(&key.as_str());
        let axis = match value {
            Value::Array(items) => {
                if items.is_empty() {
                    return Err(format!("{name} is empty: give at least one value"));
                }
                let mut values = Vec::with_capacity(items.len());
                for (k, item) in items.iter().enumerate() {
                    let x = as_f64(item)
                        .ok_or_else(|| format!("{name}[{k}] must be a number, got {item}"))?;
                    values.push(x);
                }
                let lo = values.iter().copied().fold(f64::INFINITY, f64::min);
                let hi = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                Axis {
                    key: key.clone(),
                    values,
                    is_list: true,
                    integer,
                    lo,
                    hi,
                }
            }
            Value::Table(r) => parse_range(&name, key, r, integer)?,
            other => {
                return Err(format!(
                    "{name} must be a list of values or a range {{ start, stop, count | step }}, got {other}"
                ))
            }
        };
        for (k, x) in axis.values.iter().enumerate() {
            let mut p = *base;
            p.set(key, *x);
            if let Err(e) = p.validate() {
                return Err(format!("{name}: value {k} ({x}) is out of range: {e}"));
            }
        }
        if !axis.is_list {
            for x in [axis.lo, axis.hi] {
                let mut p = *base;
                p.set(key, x);
                if let Err(e) = p.validate() {
                    return Err(format!("{name}: range end {x} is out of range: {e}"));
                }
            }
        }
        axes.push(axis);
    }
    Ok(axes)
}

fn parse_range(
    name: &str,
    key: &str,
    r: &Table,
    integer: bool,
) -> std::result::Result<Axis, String> {
    for k in r.keys() {
        if !["start", "stop", "count", "step"].contains(&k.as_str()) {
            return Err(format!(
                "{name}: unknown range key {k} (accepted: start, stop, count or step)"
            ));
        }
    }
    let num = |k: &str| -> std::result::Result<f64, String> {
        let v = r
            .get(k)
            .ok_or_else(|| format!("{name}: the range needs {k}"))?;
        match as_f64(v) {
            Some(x) if x.is_finite() => Ok(x),
            _ => Err(format!("{name}.{k} must be a number, got {v}")),
        }
    };
    let start = num("start")?;
    let stop = num("stop")?;
    if start > stop {
        return Err(format!(
            "{name}: inverted range, start {start} > stop {stop}"
        ));
    }
    let values = match (r.get("count"), r.get("step")) {
        (Some(_), Some(_)) => {
            return Err(format!("{name}: give count or step, not both"));
        }
        (None, None) => return Err(format!("{name}: the range needs count or step")),
        (Some(c), None) => {
            let count = match c.as_integer() {
                Some(n) if n >= 1 => n as usize,
                Some(0) => return Err(format!("{name}.count must be >= 1, got 0")),
                _ => return Err(format!("{name}.count must be a whole number >= 1, got {c}")),
            };
            if count > MAX_VARIANTS {
                return Err(format!("{name}.count must be at most {MAX_VARIANTS}"));
            }
            if count == 1 {
                if start != stop {
                    return Err(format!(
                        "{name}: count = 1 needs start = stop (got {start} and {stop})"
                    ));
                }
                vec![start]
            } else {
                (0..count)
                    .map(|k| {
                        if k + 1 == count {
                            stop
                        } else {
                            tidy(start + (stop - start) * k as f64 / (count - 1) as f64)
                        }
                    })
                    .collect()
            }
        }
        (None, Some(_)) => {
            let step = num("step")?;
            if step <= 0.0 {
                return Err(format!("{name}.step must be > 0, got {step}"));
            }
            let n = ((stop - start + STEP_TOL) / step).floor();
            if n + 1.0 > MAX_VARIANTS as f64 {
                return Err(format!("{name}: more than {MAX_VARIANTS} values"));
            }
            let n = n as usize;
            (0..=n)
                .map(|k| {
                    let v = start + step * k as f64;
                    if (v - stop).abs() <= STEP_TOL {
                        stop
                    } else {
                        tidy(v)
                    }
                })
                .collect()
        }
    };
    Ok(Axis {
        key: key.to_string(),
        values,
        is_list: false,
        integer,
        lo: start,
        hi: stop,
    })
}

/// `[sweep.constraints]`: the design-time limits, and the limits on result columns (any other
/// `COLUMN_min` / `COLUMN_max`; their columns are checked against the study's results.csv
/// header before it runs).
fn parse_constraints(
    v: Option<&Value>,
) -> std::result::Result<(Constraints, Vec<ResultLimit>), String> {
    let mut c = Constraints::default();
    let mut results = Vec::new();
    let Some(v) = v else {
        return Ok((c, results));
    };
    let Some(t) = v.as_table() else {
        return Err("sweep.constraints must be a table".into());
    };
    for (key, value) in t {
        let x = match as_f64(value) {
            Some(x) if x.is_finite() => x,
            _ => {
                return Err(format!(
                    "sweep.constraints.{key} must be a number, got {value}"
                ))
            }
        };
        if let Some(slot) = c.slot(key) {
            *slot = Some(x);
            continue;
        }
        let limit = if let Some(col) = key.strip_suffix("_min") {
            (col, true)
        } else if let Some(col) = key.strip_suffix("_max") {
            (col, false)
        } else {
            return Err(format!(
                "unknown key sweep.constraints.{key} (accepted: {}, or a results column with _min or _max, e.g. eaer_km_min)",
                Constraints::NAMES.join(", ")
            ));
        };
        if limit.0.is_empty() {
            return Err(format!("sweep.constraints.{key} names no column"));
        }
        results.push(ResultLimit {
            column: limit.0.to_string(),
            limit: x,
            min: limit.1,
        });
    }
    for lo in results.iter().filter(|r| r.min) {
        let hi = results.iter().find(|o| !o.min && o.column == lo.column);
        if let Some(hi) = hi.filter(|hi| lo.limit > hi.limit) {
            return Err(format!(
                "sweep.constraints: the {} minimum {} is above its maximum {}",
                lo.column, lo.limit, hi.limit
            ));
        }
    }
    let pairs = [
        ("pack_voltage", c.pack_voltage_min_v, c.pack_voltage_max_v),
        ("pack_kwh", c.pack_kwh_min, c.pack_kwh_max),
        ("mass_kg", c.mass_kg_min, c.mass_kg_max),
    ];
    for (what, lo, hi) in pairs {
        if let (Some(lo), Some(hi)) = (lo, hi) {
            if lo > hi {
                return Err(format!(
                    "sweep.constraints: the {what} minimum {lo} is above its maximum {hi}"
                ));
            }
        }
    }
    Ok((c, results))
}

fn parse_calibrate(v: &Value) -> std::result::Result<Calibrate, String> {
    let Some(t) = v.as_table() else {
        return Err("sweep.calibrate must be a table".into());
    };
    let mut c = Calibrate::default();
    for (key, value) in t {
        let name = format!("sweep.calibrate.{key}");
        match key.as_str() {
            "tolerance_delta_soc" | "s_low" | "s_high" => {
                let x = as_f64(value)
                    .filter(|x| x.is_finite())
                    .ok_or_else(|| format!("{name} must be a number, got {value}"))?;
                match key.as_str() {
                    "tolerance_delta_soc" => c.tolerance_delta_soc = x,
                    "s_low" => c.s_low = x,
                    _ => c.s_high = x,
                }
            }
            "max_iter" => match value.as_integer() {
                Some(n) if (2..=1000).contains(&n) => c.max_iter = n as u32,
                _ => {
                    return Err(format!(
                        "{name} must be a whole number from 2 to 1000, got {value}"
                    ))
                }
            },
            _ => {
                return Err(format!(
                    "unknown key {name} (accepted: tolerance_delta_soc, s_low, s_high, max_iter)"
                ))
            }
        }
    }
    if c.tolerance_delta_soc.is_nan() || c.tolerance_delta_soc <= 0.0 {
        return Err(format!(
            "sweep.calibrate.tolerance_delta_soc must be > 0, got {}",
            c.tolerance_delta_soc
        ));
    }
    if !(c.s_low > 0.0 && c.s_low < c.s_high) {
        return Err(format!(
            "sweep.calibrate: need 0 < s_low < s_high, got s_low {} and s_high {}",
            c.s_low, c.s_high
        ));
    }
    Ok(c)
}

fn parse_cycles(
    v: Option<&Value>,
    dir: &std::path::Path,
) -> std::result::Result<Vec<CycleSpec>, String> {
    let Some(v) = v else { return Ok(Vec::new()) };
    let Some(list) = v.as_array() else {
        return Err("sweep.cycles must be an array of tables ([[sweep.cycles]])".into());
    };
    if list.is_empty() {
        return Err("sweep.cycles is empty".into());
    }
    let mut out = Vec::with_capacity(list.len());
    for (i, entry) in list.iter().enumerate() {
        let name = format!("sweep.cycles[{i}]");
        let Some(t) = entry.as_table() else {
            return Err(format!("{name} must be a table with file and weight"));
        };
        for k in t.keys() {
            if k != "file" && k != "weight" {
                return Err(format!("unknown key {name}.{k} (accepted: file, weight)"));
            }
        }
        let file = match t.get("file") {
            Some(Value::String(s)) => dir.join(s),
            Some(other) => return Err(format!("{name}.file must be a string, got {other}")),
            None => return Err(format!("{name}.file is missing")),
        };
        let weight = match t.get("weight") {
            None => 1.0,
            Some(w) => match as_f64(w) {
                Some(x) if x.is_finite() && x > 0.0 => x,
                _ => return Err(format!("{name}.weight must be a number > 0, got {w}")),
            },
        };
        out.push(CycleSpec { file, weight });
    }
    Ok(out)
}

fn parse_pareto(v: &Value) -> std::result::Result<Vec<Objective>, String> {
    let Some(t) = v.as_table() else {
        return Err("sweep.pareto must be a table".into());
    };
    for k in t.keys() {
        if k != "objectives" {
            return Err(format!(
                "unknown key sweep.pareto.{k} (accepted: objectives)"
            ));
        }
    }
    let Some(list) = t.get("objectives").and_then(|o| o.as_array()) else {
        return Err(
            "sweep.pareto.objectives must be a list such as [\"fuel_g:min\", \"cycles_to_eol:max\"]"
                .into(),
        );
    };
    if !(2..=3).contains(&list.len()) {
        return Err(format!(
            "sweep.pareto.objectives must name 2 or 3 objectives, got {}",
            list.len()
        ));
    }
    let mut out: Vec<Objective> = Vec::new();
    for (i, o) in list.iter().enumerate() {
        let Some(s) = o.as_str() else {
            return Err(format!(
                "sweep.pareto.objectives[{i}] must be a string, got {o}"
            ));
        };
        let obj = Objective::parse(s).map_err(|e| format!("sweep.pareto.objectives[{i}]: {e}"))?;
        if out.iter().any(|x| x.column == obj.column) {
            return Err(format!(
                "sweep.pareto.objectives[{i}]: {} is named twice",
                obj.column
            ));
        }
        out.push(obj);
    }
    Ok(out)
}

// ---------------------------------------------------------------------------------------------
// Deterministic draws
// ---------------------------------------------------------------------------------------------

const STREAM_RANDOM: u64 = 0x5241_4e44_4f4d_0001;
const STREAM_LHS_POINT: u64 = 0x4c48_5350_4f49_4e54;
const STREAM_LHS_PERM: u64 = 0x4c48_5350_4552_4d53;

/// The splitmix64 finaliser: a bijective mix of 64 bits.
pub fn splitmix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A number in [0, 1) from (seed, stream, i, a) alone.
fn unit(seed: u64, stream: u64, i: u64, a: u64) -> f64 {
    let h = splitmix64(
        splitmix64(splitmix64(seed ^ stream) ^ i) ^ a.wrapping_mul(0xA24B_AED4_963E_E407),
    );
    (h >> 11) as f64 / (1u64 << 53) as f64
}

/// A permutation of 0..n from (seed, axis): Fisher-Yates driven by a splitmix64 sequence.
fn permutation(n: usize, seed: u64, axis: u64) -> Vec<u32> {
    let mut p: Vec<u32> = (0..n as u32).collect();
    let mut state = splitmix64(seed ^ STREAM_LHS_PERM) ^ splitmix64(axis);
    for k in (1..n).rev() {
        state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let r = splitmix64(state);
        // Multiply-shift maps r to 0..=k without modulo bias worth noting at these sizes.
        let j = ((r as u128 * (k as u128 + 1)) >> 64) as usize;
        p.swap(k, j);
    }
    p
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn permutation_is_a_permutation() {
        for n in [1usize, 2, 7, 100] {
            let mut p = permutation(n, 3, 1);
            p.sort_unstable();
            assert_eq!(p, (0..n as u32).collect::<Vec<_>>());
        }
        assert_ne!(permutation(50, 1, 0), permutation(50, 2, 0));
        assert_ne!(permutation(50, 1, 0), permutation(50, 1, 1));
    }

    #[test]
    fn unit_is_in_range_and_spread() {
        let mut sum = 0.0;
        for i in 0..10_000 {
            let u = unit(7, STREAM_RANDOM, i, 0);
            assert!((0.0..1.0).contains(&u));
            sum += u;
        }
        assert!((sum / 10_000.0 - 0.5).abs() < 0.02);
    }

    #[test]
    fn integer_axis_fraction_covers_each_integer() {
        let a = Axis {
            key: "battery.n_parallel".into(),
            values: vec![8.0, 18.0],
            is_list: false,
            integer: true,
            lo: 8.0,
            hi: 18.0,
        };
        assert_eq!(a.at_fraction(0.0), 8.0);
        assert_eq!(a.at_fraction(0.999_999), 18.0);
        let mut seen = [0usize; 11];
        for k in 0..1100 {
            let v = a.at_fraction((k as f64 + 0.5) / 1100.0);
            assert_eq!(v.fract(), 0.0);
            seen[(v - 8.0) as usize] += 1;
        }
        assert!(seen.iter().all(|&n| n == 100), "{seen:?}");
    }

    #[test]
    fn tidy_rounds_float_noise() {
        assert_eq!(tidy(2.4 + 0.1), 2.5);
        assert_eq!(tidy(0.1 + 0.2), 0.3);
        assert_eq!(tidy(-1.0e-20), -1.0e-20);
    }
}
