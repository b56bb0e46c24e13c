//! CPU (f64) against GPU (f32): the same variants on both paths, compared column by column and
//! decision by decision. Shared by `hevsweep validate`, the procedure's comparison and
//! tests/gpu.rs; no production run goes through it.
//!
//! Differences. For a column checked relatively, the difference of variant i is
//! |gpu - cpu| / max(|cpu|, floor): the floor is the scale below which a quantity counts as zero
//! (a charge-sustaining run's net battery energy can be ~0 kWh, and 1e-6 kWh of 1e-5 kWh is no
//! error worth a failure). Absolute columns take |gpu - cpu|. Two equal values (both infinite
//! included: a cell that never moved has infinite cycles to EOL; and two NaN, the per-km figures
//! of a cycle without distance) differ by 0; an infinite or NaN value against a finite one
//! differs by infinity.
//!
//! Tolerances (per column, see `COLUMNS`):
//! - fuel_g, elec_kwh (and their per-100 km forms): <= 0.5 % for at least 99 % of the variants,
//!   median <= 0.05 %; floors 1 g, 0.01 kWh, 0.01 L/100 km, 0.05 kWh/100 km;
//! - soc_final, delta_soc, soc_lowest: <= 0.002 absolute, every variant;
//! - cycles_to_eol, km_to_eol: <= 1 %, every variant; floors 1 cycle, 1 km;
//! - unmet_steps and every input column (sizes, ratios, s, alpha, SoC_0, temperature, pack
//!   energy, mass, distance): equal (they also prove the rows line up);
//! - the other totals (wheel, regeneration and brake energy, Ah-throughputs, peak C-rate, engine
//!   starts) are reported without a tolerance: one different decision can move a peak or a start
//!   count by a whole step's worth.

use crate::cpu;
use crate::cycle::Cycle;
use crate::error::Result;
use crate::gpu::{Gpu, OnFailure};
use crate::model::Powertrain;
use crate::params::Params;
use crate::procedure::WltpFigures;
use crate::progress::Progress;
pub use crate::results::outcomes;
use crate::results::Outcome;
use crate::run::Decision;
use crate::sweep::Variant;

/// How a column is judged.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Check {
    /// Relative difference <= `tol` for at least `share` of the variants, median <= `median`.
    Share {
        tol: f64,
        share: f64,
        median: f64,
        floor: f64,
    },
    /// Relative difference <= `tol` for every variant.
    Rel { tol: f64, floor: f64 },
    /// Absolute difference <= `tol` for every variant.
    Abs { tol: f64 },
    /// Equal for every variant.
    Equal,
    /// Relative difference reported, not judged.
    Report { floor: f64 },
}

impl Check {
    pub fn describe(&self) -> String {
        match *self {
            Check::Share {
                tol, share, median, ..
            } => format!(
                "rel <= {}% for {}%, median <= {}%",
                tol * 100.0,
                share * 100.0,
                median * 100.0
            ),
            Check::Rel { tol, .. } => format!("rel <= {}%", tol * 100.0),
            Check::Abs { tol } => format!("abs <= {tol}"),
            Check::Equal => "equal".into(),
            Check::Report { .. } => "(reported)".into(),
        }
    }

    /// The difference of one variant's values.
    pub fn diff(&self, cpu: f64, gpu: f64) -> f64 {
        if cpu == gpu || (cpu.is_nan() && gpu.is_nan()) {
            return 0.0;
        }
        let d = (gpu - cpu).abs();
        if !d.is_finite() {
            return f64::INFINITY;
        }
        match *self {
            Check::Share { floor, .. } | Check::Rel { floor, .. } | Check::Report { floor } => {
                d / cpu.abs().max(floor)
            }
            Check::Abs { .. } | Check::Equal => d,
        }
    }

    /// The floor of a relative check (0 for the others).
    pub fn floor(&self) -> f64 {
        match *self {
            Check::Share { floor, .. } | Check::Rel { floor, .. } | Check::Report { floor } => {
                floor
            }
            _ => 0.0,
        }
    }

    // `!(d <= tol)`, not `d > tol`: a NaN difference is over every tolerance.
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    pub fn over(&self, d: f64) -> bool {
        match *self {
            Check::Share { tol, .. } | Check::Rel { tol, .. } | Check::Abs { tol } => !(d <= tol),
            Check::Equal => d != 0.0,
            Check::Report { .. } => false,
        }
    }
}

/// One compared column of a row type: `Outcome` (a run's results) or `WltpFigures` (the
/// procedure's).
pub struct Column<T = Outcome> {
    pub name: &'static str,
    pub get: fn(&T) -> f64,
    pub check: Check,
}

/// Every column's differences over the first min(cpu, gpu) rows, under its check.
pub fn column_diffs<T>(columns: &[Column<T>], cpu: &[T], gpu: &[T]) -> Vec<ColumnDiff> {
    let n = cpu.len().min(gpu.len());
    columns
        .iter()
        .map(|col| {
            let d: Vec<f64> = (0..n)
                .map(|i| col.check.diff((col.get)(&cpu[i]), (col.get)(&gpu[i])))
                .collect();
            column_diff(col.name, col.check, d)
        })
        .collect()
}

/// `COLUMNS` from the results columns (`results::outcome_list!`): those with a check, in order.
macro_rules! compare_columns {
    (@acc [$($out:tt)*]) => {
        /// Every compared column of `Outcome` (`results::outcome_list!`), with its check.
        pub const COLUMNS: &[Column] = &[$($out)*];
    };
    (@acc [$($out:tt)*] $(#[$doc:meta])* $field:ident : $t:ty = $get:expr, skip, $label:literal;
        $($rest:tt)*) => {
        compare_columns!(@acc [$($out)*] $($rest)*);
    };
    (@acc [$($out:tt)*] $(#[$doc:meta])* $field:ident : $t:ty = $get:expr,
        $check:ident $({ $($c:tt)* })?, $label:literal; $($rest:tt)*) => {
        compare_columns!(@acc [$($out)* Column {
            name: stringify!($field),
            get: |o| f64::from(o.$field),
            check: Check::$check $({ $($c)* })?,
        },] $($rest)*);
    };
    ($($all:tt)*) => {
        compare_columns!(@acc [] $($all)*);
    };
}
crate::results::outcome_list!(compare_columns);

/// One column's differences over the variants.
#[derive(Clone, Debug)]
pub struct ColumnDiff {
    pub name: &'static str,
    pub check: Check,
    pub median: f64,
    pub max: f64,
    /// Variants over the column's tolerance.
    pub over: usize,
    /// The variant of the largest difference.
    pub worst: usize,
    pub pass: bool,
}

/// Step decisions compared (variant-major records of both paths).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct DecisionDiff {
    pub steps: u64,
    /// Steps whose chosen candidate index differs.
    pub differ: u64,
    /// Variants with at least one differing step.
    pub variants_differ: usize,
    /// Steps whose unmet flag differs.
    pub unmet_differ: u64,
}

/// The comparison of one cycle.
#[derive(Clone, Debug)]
pub struct Report {
    pub cycle: String,
    pub variants: usize,
    pub columns: Vec<ColumnDiff>,
    pub decisions: Option<DecisionDiff>,
    /// Rows that do not line up (variant or cycle names differ).
    pub misaligned: usize,
}

impl Report {
    pub fn passed(&self) -> bool {
        self.misaligned == 0 && self.columns.iter().all(|c| c.pass)
    }

    /// The columns that failed, with why.
    pub fn failures(&self) -> Vec<String> {
        let mut f: Vec<String> = self
            .columns
            .iter()
            .filter(|c| !c.pass)
            .map(|c| {
                format!(
                    "{}: {} (median {:.3e}, max {:.3e} at variant {}, {} over)",
                    c.name,
                    c.check.describe(),
                    c.median,
                    c.max,
                    c.worst,
                    c.over
                )
            })
            .collect();
        if self.misaligned > 0 {
            f.push(format!("{} rows do not line up", self.misaligned));
        }
        f
    }

    /// The table `hevsweep validate` prints.
    pub fn table(&self) -> String {
        let mut s = format!(
            "{} variants on {}\n{:<20} {:<36} {:>11} {:>11} {:>6}  {}\n",
            self.variants, self.cycle, "column", "check", "median", "max", "over", ""
        );
        for c in &self.columns {
            s.push_str(&format!(
                "{:<20} {:<36} {:>11.3e} {:>11.3e} {:>6}  {}\n",
                c.name,
                c.check.describe(),
                c.median,
                c.max,
                c.over,
                if c.pass { "ok" } else { "FAIL" }
            ));
        }
        if let Some(d) = &self.decisions {
            s.push_str(&format!(
                "decisions: {} of {} steps differ ({:.4}%), in {} of {} variants; unmet flag differs on {} steps\n",
                d.differ,
                d.steps,
                if d.steps > 0 { 100.0 * d.differ as f64 / d.steps as f64 } else { 0.0 },
                d.variants_differ,
                self.variants,
                d.unmet_differ
            ));
        }
        s
    }
}

/// One column's verdict from its per-variant differences (`Check::diff` of each variant).
pub fn column_diff(name: &'static str, check: Check, d: Vec<f64>) -> ColumnDiff {
    let n = d.len();
    let (worst, max) = d.iter().enumerate().fold((0, 0.0f64), |(wi, wm), (i, x)| {
        if *x > wm || x.is_nan() {
            (i, *x)
        } else {
            (wi, wm)
        }
    });
    let over = d.iter().filter(|x| check.over(**x)).count();
    // No variants: nothing differs.
    let med = if d.is_empty() {
        0.0
    } else {
        crate::bench::median(&d)
    };
    let pass = match check {
        Check::Share { share, median, .. } => {
            (over as f64) <= (1.0 - share) * n as f64 + 1e-9 && med <= median
        }
        Check::Report { .. } => true,
        _ => over == 0,
    };
    ColumnDiff {
        name,
        check,
        median: med,
        max,
        over,
        worst,
        pass,
    }
}

/// Compares two outcome lists row by row (same variants, same order).
pub fn compare(cycle: &str, cpu: &[Outcome], gpu: &[Outcome]) -> Report {
    let n = cpu.len().min(gpu.len());
    let misaligned = cpu
        .iter()
        .zip(gpu)
        .filter(|(c, g)| c.variant != g.variant || c.name != g.name || c.cycle != g.cycle)
        .count()
        + cpu.len().abs_diff(gpu.len());
    let columns = column_diffs(COLUMNS, cpu, gpu);
    Report {
        cycle: cycle.to_string(),
        variants: n,
        columns,
        decisions: None,
        misaligned,
    }
}

/// The DP's checks (`validate --controller dp`; MODEL.md "DP on the GPU"): fuel within 0.5 % for
/// every variant, the final SoC within one grid spacing (the column `soc_final/spacing`: the
/// difference over the variant's spacing, <= 1), unmet steps and the inputs equal. The electric
/// energy and the aging columns follow the final SoC and the throughput, which a decision at an
/// f32 tie moves by up to a grid spacing's worth: reported, not judged.
pub fn dp_check(col: &Column) -> Check {
    match col.name {
        "fuel_g" | "fuel_l_per_100km" => Check::Rel {
            tol: 0.005,
            floor: col.check.floor(),
        },
        "elec_kwh" | "elec_kwh_per_100km" | "cycles_to_eol" | "km_to_eol" => Check::Report {
            floor: col.check.floor(),
        },
        // A charge-sustaining change of SoC is near 0: relative to 0.01 at least.
        "delta_soc" => Check::Report { floor: 0.01 },
        _ => col.check,
    }
}

/// [`compare`] with the DP's checks; `spacing[i]` is variant i's SoC grid spacing.
pub fn compare_dp(cycle: &str, cpu: &[Outcome], gpu: &[Outcome], spacing: &[f64]) -> Report {
    let mut r = compare(cycle, cpu, gpu);
    let n = r.variants.min(spacing.len());
    r.columns = COLUMNS
        .iter()
        .map(|col| {
            if col.name == "soc_final" {
                let d = (0..n)
                    .map(|i| (cpu[i].soc_final - gpu[i].soc_final).abs() / spacing[i])
                    .collect();
                return column_diff("soc_final/spacing", Check::Abs { tol: 1.0 }, d);
            }
            let check = dp_check(col);
            let d = (0..n)
                .map(|i| check.diff((col.get)(&cpu[i]), (col.get)(&gpu[i])))
                .collect();
            column_diff(col.name, check, d)
        })
        .collect();
    r
}

/// [`validate`] for the DP controller: `dp::run_batch` (with `record`, `dp::solve_variant`'s
/// decisions) against `Gpu::run_dp`, judged by [`compare_dp`].
pub fn validate_dp(
    gpu: &Gpu,
    pt: &Powertrain,
    vars: &[Variant],
    cycle: &Cycle,
    opts: &crate::config::DpOptions,
    record: bool,
) -> Result<(Report, Timings)> {
    let params: Vec<Params> = vars.iter().map(|v| v.params).collect();
    let t0 = std::time::Instant::now();
    let (cpu_ends, cpu_dec) = if record {
        let (e, d) = crate::dp::run_batch_recorded(pt, &params, cycle, opts);
        (e, Some(d))
    } else {
        (crate::dp::run_batch(pt, &params, cycle, opts), None)
    };
    let cpu_s = t0.elapsed().as_secs_f64();
    let t1 = std::time::Instant::now();
    let out = gpu.run_dp(pt, &params, cycle, opts, record, OnFailure::Error)?;
    let gpu_s = t1.elapsed().as_secs_f64();
    let spacing: Vec<f64> = params
        .iter()
        .map(|p| crate::config::grid(p, opts, p.soc_initial).step)
        .collect();
    let cpu_rows = outcomes(pt, vars, cycle, &cpu_ends);
    let gpu_rows = outcomes(pt, vars, cycle, &out.ends);
    let mut report = compare_dp(&cycle.name, &cpu_rows, &gpu_rows, &spacing);
    if let (Some(c), Some(g)) = (cpu_dec, out.decisions) {
        report.decisions = Some(compare_decisions(&c, &g, cycle.steps()));
    }
    Ok((report, Timings { cpu_s, gpu_s }))
}

/// Compares decision records ([`Decision::encode`]d, variant-major, `n_steps` per variant).
pub fn compare_decisions(cpu: &[u32], gpu: &[u32], n_steps: usize) -> DecisionDiff {
    let mut d = DecisionDiff::default();
    if n_steps == 0 {
        return d;
    }
    for (c, g) in cpu.chunks(n_steps).zip(gpu.chunks(n_steps)) {
        let mut any = false;
        for (a, b) in c.iter().zip(g) {
            let (a, b) = (Decision::decode(*a), Decision::decode(*b));
            d.steps += 1;
            if a.index != b.index {
                d.differ += 1;
                any = true;
            }
            if a.unmet != b.unmet {
                d.unmet_differ += 1;
            }
        }
        d.variants_differ += any as usize;
    }
    d
}

/// Timings of a validation run (s).
#[derive(Clone, Copy, Debug, Default)]
pub struct Timings {
    pub cpu_s: f64,
    pub gpu_s: f64,
}

/// Runs `vars` over `cycle` on both paths (`record`: with every decision) and compares them.
pub fn validate(
    gpu: &Gpu,
    pt: &Powertrain,
    vars: &[Variant],
    cycle: &Cycle,
    record: bool,
) -> Result<(Report, Timings)> {
    let mut quiet = Progress::new("", "", 0, 0, true);
    validate_with(gpu, pt, vars, cycle, record, &mut quiet)
}

/// As `validate`, counting the variant runs of both paths on `progress` (the CPU path in
/// chunks of the batch, so that a long run shows how far it is).
pub fn validate_with(
    gpu: &Gpu,
    pt: &Powertrain,
    vars: &[Variant],
    cycle: &Cycle,
    record: bool,
    progress: &mut Progress,
) -> Result<(Report, Timings)> {
    let params: Vec<Params> = vars.iter().map(|v| v.params).collect();
    let t0 = std::time::Instant::now();
    progress.stage(&format!("{}: cpu path", cycle.name));
    let mut cpu_ends = Vec::with_capacity(params.len());
    let mut cpu_dec = record.then(Vec::new);
    for chunk in params.chunks(progress_chunk(params.len())) {
        match &mut cpu_dec {
            Some(dec) => {
                let (e, d) = cpu::run_batch_recorded(pt, chunk, cycle);
                cpu_ends.extend(e);
                dec.extend(d);
            }
            None => cpu_ends.extend(cpu::run_batch(pt, chunk, cycle)),
        }
        progress.inc(chunk.len() as u64);
    }
    let cpu_s = t0.elapsed().as_secs_f64();
    let t1 = std::time::Instant::now();
    progress.stage(&format!("{}: gpu path", cycle.name));
    let out = gpu.run(pt, &params, cycle, record, OnFailure::Error)?;
    progress.inc(params.len() as u64);
    let gpu_s = t1.elapsed().as_secs_f64();
    let cpu_rows = outcomes(pt, vars, cycle, &cpu_ends);
    let gpu_rows = outcomes(pt, vars, cycle, &out.ends);
    let mut report = compare(&cycle.name, &cpu_rows, &gpu_rows);
    if let (Some(c), Some(g)) = (cpu_dec, out.decisions) {
        report.decisions = Some(compare_decisions(&c, &g, cycle.steps()));
    }
    Ok((report, Timings { cpu_s, gpu_s }))
}

/// Variants per CPU-path call when progress is counted: about 16 calls per run, each with at
/// least two variants per thread.
pub fn progress_chunk(n: usize) -> usize {
    n.div_ceil(16).max(2 * rayon::current_num_threads()).max(1)
}

// The WLTP procedure's figures (validate --procedure wltp).

/// One compared column of the procedure's figures (CPU against GPU).
pub type FigureColumn = Column<WltpFigures>;

/// The procedure's columns with their CPU-vs-GPU tolerances (docs/VALIDATION.md "The PHEV
/// procedure"). The CD test's cycle count is a threshold decision (REEC against 0.04): it must
/// agree for 99 % of the variants; every figure built from it is judged the same way, with a
/// median bound.
pub const FIGURE_COLUMNS: &[FigureColumn] = &[
    Column {
        name: "n_cd_cycles",
        get: |f| f.n_cd_cycles as f64,
        check: Check::Share {
            tol: 0.0,
            share: 0.99,
            median: 0.0,
            floor: 1.0,
        },
    },
    Column {
        name: "cd_capped",
        get: |f| f.cd_capped as u8 as f64,
        check: Check::Equal,
    },
    Column {
        name: "aer_km",
        get: |f| f.aer_km,
        check: SHARE_2PCT,
    },
    Column {
        name: "eaer_km",
        get: |f| f.eaer_km,
        check: SHARE_2PCT,
    },
    Column {
        name: "r_cdc_km",
        get: |f| f.r_cdc_km,
        check: SHARE_1PCT,
    },
    Column {
        name: "uf_cd",
        get: |f| f.uf_cd,
        check: SHARE_1PCT,
    },
    Column {
        name: "fc_cs_l_per_100km",
        get: |f| f.fc_cs_l_per_100km,
        check: SHARE_1PCT,
    },
    Column {
        name: "co2_cs_g_per_km",
        get: |f| f.co2_cs_g_per_km,
        check: SHARE_1PCT,
    },
    Column {
        name: "fc_weighted_l_per_100km",
        get: |f| f.fc_weighted_l_per_100km,
        check: SHARE_1PCT,
    },
    Column {
        name: "co2_weighted_g_per_km",
        get: |f| f.co2_weighted_g_per_km,
        check: SHARE_1PCT,
    },
    Column {
        name: "ec_weighted_kwh_per_100km",
        get: |f| f.ec_weighted_kwh_per_100km,
        check: SHARE_1PCT,
    },
    Column {
        name: "years_to_eol",
        get: |f| f.years_to_eol.unwrap_or(0.0),
        check: SHARE_1PCT,
    },
];

const SHARE_1PCT: Check = Check::Share {
    tol: 0.01,
    share: 0.99,
    median: 0.002,
    floor: 0.01,
};
const SHARE_2PCT: Check = Check::Share {
    tol: 0.02,
    share: 0.99,
    median: 0.005,
    floor: 0.1,
};

/// CPU against GPU figures of the same variants: the table `validate --procedure wltp` prints
/// and the failures (empty when every column is within its tolerance).
pub fn compare_wltp(cpu: &[WltpFigures], gpu: &[WltpFigures]) -> (String, Vec<String>) {
    let n = cpu.len().min(gpu.len());
    let mut table = format!(
        "{n} variants, WLTP procedure\n{:<26} {:<36} {:>11} {:>11} {:>6}\n",
        "column", "check", "median", "max", "over"
    );
    let mut failures = Vec::new();
    if cpu.len() != gpu.len() {
        failures.push(format!(
            "{} CPU rows against {} GPU rows",
            cpu.len(),
            gpu.len()
        ));
    }
    for c in column_diffs(FIGURE_COLUMNS, cpu, gpu) {
        table.push_str(&format!(
            "{:<26} {:<36} {:>11.3e} {:>11.3e} {:>6}  {}\n",
            c.name,
            c.check.describe(),
            c.median,
            c.max,
            c.over,
            if c.pass { "ok" } else { "FAIL" }
        ));
        if !c.pass {
            failures.push(format!(
                "{}: {} (median {:.3e}, max {:.3e} at variant {}, {} over)",
                c.name,
                c.check.describe(),
                c.median,
                c.max,
                c.worst,
                c.over
            ));
        }
    }
    (table, failures)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every results column but the three names is compared, in the column order, and the
    /// per-cycle figures under the share rule.
    #[test]
    fn every_numeric_results_column_is_compared() {
        let compared: Vec<&str> = COLUMNS.iter().map(|c| c.name).collect();
        let numeric: Vec<&str> = crate::results::COLUMNS
            .iter()
            .map(|(n, _)| *n)
            .filter(|n| !["variant", "name", "cycle"].contains(n))
            .collect();
        assert_eq!(compared, numeric);
        let fuel = COLUMNS.iter().find(|c| c.name == "fuel_g").unwrap();
        assert!(matches!(fuel.check, Check::Share { tol, .. } if tol == 0.005));
        let o = Outcome {
            unmet_steps: 3,
            ..Default::default()
        };
        let unmet = COLUMNS.iter().find(|c| c.name == "unmet_steps").unwrap();
        assert_eq!((unmet.get)(&o), 3.0);
        assert_eq!(unmet.check, Check::Equal);
    }

    #[test]
    fn relative_difference_uses_the_floor() {
        let c = Check::Share {
            tol: 0.005,
            share: 0.99,
            median: 0.0005,
            floor: 0.01,
        };
        // 0.001 kWh apart around zero: 0.001 / 0.01 = 10 %.
        assert!((c.diff(0.0005, -0.0005) - 0.1).abs() < 1e-12);
        // Far above the floor: plain relative difference.
        assert!((c.diff(10.0, 10.01) - 0.001).abs() < 1e-12);
        assert_eq!(c.diff(f64::INFINITY, f64::INFINITY), 0.0);
        assert_eq!(c.diff(1.0, f64::INFINITY), f64::INFINITY);
        assert!(c.over(f64::NAN));
    }

    #[test]
    fn share_rule_allows_one_percent_over() {
        let row = |fuel: f64| Outcome {
            name: "v".into(),
            cycle: "c".into(),
            fuel_g: fuel,
            ..Default::default()
        };
        let cpu: Vec<Outcome> = (0..100).map(|_| row(100.0)).collect();
        let mut gpu = cpu.clone();
        gpu[3].fuel_g = 110.0; // 10 % off: 1 variant of 100 may be
        assert!(compare("c", &cpu, &gpu).passed());
        gpu[4].fuel_g = 90.0; // a second one may not
        let r = compare("c", &cpu, &gpu);
        assert!(!r.passed());
        assert_eq!(r.failures().len(), 1);
        assert!(r.failures()[0].starts_with("fuel_g"));
    }
}
