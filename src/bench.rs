//! Throughput of both paths on the same variants: `hevsweep bench`.
//!
//! A case is (variants, cycle, candidate grid). Each path runs the case `runs` times and reports
//! the median wall time; one-off setup (opening the adapter, compiling the pipeline) is timed
//! separately and excluded. Work is counted in candidate evaluations: the candidates the step
//! enumerates (1 at standstill, n_split braking, 1 + gears x n_split in traction), summed over
//! the cycle's steps for the base variant (a variant's step kinds follow the trace, not its
//! parameters, except at the rare steps where the wheel torque changes sign with the mass).

use std::time::Instant;

use serde::Serialize;

use crate::config::Procedure;
use crate::cpu;
use crate::cycle::Cycle;
use crate::ecms::{self, Mode, State, VariantConsts};
use crate::error::Result;
use crate::gpu::{DeviceCounters, Gpu, OnFailure};
use crate::model::Powertrain;
use crate::params::Params;
use crate::procedure::{self};

/// One backend on one case: the line `--json` prints.
#[derive(Clone, Debug, Serialize)]
pub struct BenchRow {
    /// "cpu" or "gpu".
    pub backend: String,
    /// The GPU adapter, or the CPU and its thread count.
    pub adapter: String,
    pub cycle: String,
    pub variants: usize,
    pub steps: usize,
    pub gears: usize,
    pub n_split: usize,
    /// Mean candidates enumerated per step of the cycle.
    pub candidates_per_step: f64,
    /// Median wall time of the runs (s), setup excluded.
    pub wall_s: f64,
    /// Every run's wall time (s).
    pub wall_s_runs: Vec<f64>,
    /// One-off setup (s): adapter, device and pipeline for the GPU; 0 for the CPU.
    pub setup_s: f64,
    pub variant_cycles_per_s: f64,
    /// Candidate evaluations per second; DP rows count the backward pass's, every candidate at
    /// every grid point and engine layer of every step.
    pub candidate_evals_per_s: f64,
    /// This row's variant-cycles per second over the CPU row's of the same case (GPU rows only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gpu_over_cpu: Option<f64>,
    /// "wltp" for a row of the whole procedure per variant (CS calibration and CD test); absent
    /// for a single cycle.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub procedure: Option<String>,
    /// Procedure rows: cycles driven per variant (calibration runs and CD phases, counted in
    /// steps over the cycle's steps), the mean of the last run.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cycles_per_variant: Option<f64>,
    /// Procedure rows: variants through the whole procedure per second.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub procedures_per_s: Option<f64>,
    /// GPU rows: the mean variants per dispatch (`DeviceCounters::variants_per_dispatch`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub variants_per_dispatch: Option<f64>,
    /// GPU rows: dispatches per run (the mean of the runs).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub dispatches: Option<f64>,
    /// GPU rows: batches per run (the mean of the runs).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub batches: Option<f64>,
    /// GPU rows: seconds per run the host spent blocked on the device (the polls that wait for
    /// a submission, where map read-backs complete, and the submissions; the mean of the runs).
    /// wall_s less this is the host's own time (encoding, uploads, the f64 fold).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub host_wait_s: Option<f64>,
}

impl BenchRow {
    /// Adds a GPU row's device figures: what `g` did since `before`, over `runs` runs.
    pub fn with_device(mut self, g: &Gpu, before: &DeviceCounters, runs: usize) -> BenchRow {
        let c = g.counters().since(before);
        let runs = runs.max(1) as f64;
        self.variants_per_dispatch = Some(c.variants_per_dispatch());
        self.dispatches = Some(c.dispatches as f64 / runs);
        self.batches = Some(c.batches as f64 / runs);
        self.host_wait_s = Some(c.host_wait_s / runs);
        self
    }
}

/// Candidates enumerated over the cycle for one variant. The step kind, hence the count, depends
/// on the trace and the variant's mass, not on its state (`ecms::step_consts`).
pub fn candidates_per_cycle(pt: &Powertrain, p: &Params, cycle: &Cycle) -> u64 {
    let vc = VariantConsts::new(p, cycle.distance_m());
    let st = State::initial(p);
    cycle
        .step_inputs()
        .iter()
        .map(|inp| ecms::step_consts(pt, p, &vc, inp, &st).n_candidates as u64)
        .sum()
}

/// How many steps of each kind a cycle has for one variant (standstill, traction, braking).
pub fn step_kinds(pt: &Powertrain, p: &Params, cycle: &Cycle) -> [usize; 3] {
    let vc = VariantConsts::new(p, cycle.distance_m());
    let st = State::initial(p);
    let mut n = [0; 3];
    for inp in &cycle.step_inputs() {
        match ecms::step_consts(pt, p, &vc, inp, &st).mode {
            Mode::Standstill => n[0] += 1,
            Mode::Traction => n[1] += 1,
            Mode::Braking => n[2] += 1,
        }
    }
    n
}

pub fn median(xs: &[f64]) -> f64 {
    let mut v = xs.to_vec();
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    if n == 0 {
        f64::NAN
    } else if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// What a case is, shared by its rows.
pub struct Case<'a> {
    pub pt: &'a Powertrain,
    pub variants: &'a [Params],
    pub cycle: &'a Cycle,
    /// Candidates per variant-cycle (`candidates_per_cycle` of the base variant).
    pub candidates: u64,
    pub runs: usize,
}

impl Case<'_> {
    fn row(
        &self,
        backend: &str,
        adapter: &str,
        n: usize,
        walls: Vec<f64>,
        setup_s: f64,
    ) -> BenchRow {
        let wall_s = median(&walls);
        let steps = self.cycle.steps();
        BenchRow {
            backend: backend.into(),
            adapter: adapter.into(),
            cycle: self.cycle.name.clone(),
            variants: n,
            steps,
            gears: self.pt.gear_ratios.len(),
            n_split: self.pt.n_split,
            candidates_per_step: self.candidates as f64 / steps as f64,
            wall_s,
            wall_s_runs: walls,
            setup_s,
            variant_cycles_per_s: n as f64 / wall_s,
            candidate_evals_per_s: n as f64 * self.candidates as f64 / wall_s,
            gpu_over_cpu: None,
            procedure: None,
            cycles_per_variant: None,
            procedures_per_s: None,
            variants_per_dispatch: None,
            dispatches: None,
            batches: None,
            host_wait_s: None,
        }
    }

    /// The WLTP procedure (`procedure::run`) on the first `n` variants, `runs` times, through the
    /// segment simulator `sim`. Work is counted in variant-steps driven, so a row's
    /// variant-cycles are cycle equivalents (a CD phase counts as its share of the cycle) and its
    /// candidate evaluations use the base variant's mean per step.
    pub fn procedure(
        &self,
        backend: &str,
        adapter: &str,
        n: usize,
        proc: &Procedure,
        sim: &mut procedure::Segment,
        setup_s: f64,
    ) -> Result<BenchRow> {
        let vars = &self.variants[..n];
        let mut walls = Vec::with_capacity(self.runs);
        let mut steps_driven = 0u64;
        for _ in 0..self.runs {
            steps_driven = 0;
            let mut counted = |ps: &[Params], c: &Cycle| {
                steps_driven += (ps.len() * c.steps()) as u64;
                sim(ps, c)
            };
            let t = Instant::now();
            let out = procedure::run(vars, self.cycle, proc, &mut counted)?;
            walls.push(t.elapsed().as_secs_f64());
            std::hint::black_box(out);
        }
        let mut row = self.row(backend, adapter, n, walls, setup_s);
        let cycles = steps_driven as f64 / self.cycle.steps().max(1) as f64;
        let per_step = row.candidates_per_step;
        row.variant_cycles_per_s = cycles / row.wall_s;
        row.candidate_evals_per_s = steps_driven as f64 * per_step / row.wall_s;
        row.procedure = Some("wltp".into());
        row.cycles_per_variant = Some(cycles / n as f64);
        row.procedures_per_s = Some(n as f64 / row.wall_s);
        Ok(row)
    }

    /// The CPU path on the first `n` variants, `runs` times.
    pub fn cpu(&self, n: usize, adapter: &str) -> BenchRow {
        self.cpu_with(n, adapter, "cpu", |vars| {
            cpu::run_batch(self.pt, vars, self.cycle)
        })
    }

    /// A CPU-side simulator `run` (the ECMS path, or the DP) on the first `n` variants, `runs`
    /// times; the rows say `backend`.
    pub fn cpu_with<T>(
        &self,
        n: usize,
        adapter: &str,
        backend: &str,
        run: impl Fn(&[Params]) -> T,
    ) -> BenchRow {
        let vars = &self.variants[..n];
        let walls = (0..self.runs)
            .map(|_| {
                let t = Instant::now();
                let ends = run(vars);
                let s = t.elapsed().as_secs_f64();
                std::hint::black_box(ends);
                s
            })
            .collect();
        self.row(backend, adapter, n, walls, 0.0)
    }

    /// The GPU path on every variant, `runs` times (the device was opened by the caller, whose
    /// time is `setup_s`).
    pub fn gpu(&self, g: &Gpu, setup_s: f64) -> Result<BenchRow> {
        self.gpu_with(g, setup_s, "gpu", |vars, cycle| {
            g.run(self.pt, vars, cycle, false, OnFailure::Error)
        })
    }

    /// A GPU-side simulator `run` (the ECMS kernel, or the DP's) of variants over a cycle on
    /// every variant and the case's cycle, `runs` times; the rows say `backend`. Before the
    /// timed runs one untimed run of the first variant over the cycle's first
    /// [`WARM_UP_SAMPLES`] samples builds what a driver builds at a pipeline's first dispatch
    /// (lavapipe compiles the shader then: 17 s for the step kernel with a new WORKGROUP_SIZE, 25 s
    /// for the DP's, the first time), so that the timings are of the runs alone.
    pub fn gpu_with<T>(
        &self,
        g: &Gpu,
        setup_s: f64,
        backend: &str,
        run: impl Fn(&[Params], &Cycle) -> Result<T>,
    ) -> Result<BenchRow> {
        let n = self.cycle.time_s.len().min(WARM_UP_SAMPLES);
        let head = self
            .cycle
            .samples(0..n, format!("{}_warm_up", self.cycle.name));
        if let Some(first) = self.variants.first() {
            std::hint::black_box(run(std::slice::from_ref(first), &head)?);
        }
        let mut walls = Vec::with_capacity(self.runs);
        let before = g.counters();
        for _ in 0..self.runs {
            let t = Instant::now();
            let out = run(self.variants, self.cycle)?;
            walls.push(t.elapsed().as_secs_f64());
            std::hint::black_box(out);
        }
        Ok(self
            .row(
                backend,
                &g.adapter.describe(),
                self.variants.len(),
                walls,
                setup_s,
            )
            .with_device(g, &before, self.runs))
    }
}

/// The samples of the GPU rows' untimed warm-up run ([`Case::gpu_with`]).
pub const WARM_UP_SAMPLES: usize = 3;

/// The CPU's name and the thread count of the rayon pool.
pub fn cpu_adapter() -> String {
    let model = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|s| s.trim().to_string())
        })
        .unwrap_or_else(|| std::env::consts::ARCH.to_string());
    format!("{model}, {} threads", rayon::current_num_threads())
}

/// The text table of `hevsweep bench`.
pub fn table(rows: &[BenchRow]) -> String {
    use std::fmt::Write;
    let mut t = String::new();
    let procedure = rows.iter().any(|r| r.procedure.is_some());
    let _ = write!(
        t,
        "{:<7} {:>9} {:>7} {:>6} {:>9} {:>9} {:>12} {:>14} {:>8}",
        "backend",
        "variants",
        "steps",
        "cand",
        "setup_s",
        "wall_s",
        "var-cyc/s",
        "cand-evals/s",
        "gpu/cpu"
    );
    if procedure {
        let _ = write!(t, " {:>8} {:>9}", "cyc/var", "proc/s");
    }
    let device = rows.iter().any(|r| r.dispatches.is_some());
    if device {
        let _ = write!(t, " {:>10} {:>9} {:>8}", "var/disp", "disp", "wait_s");
    }
    let _ = writeln!(t);
    let opt = |x: Option<f64>, prec: usize| {
        x.map(|x| format!("{x:.prec$}"))
            .unwrap_or_else(|| "-".into())
    };
    for r in rows {
        let _ = write!(
            t,
            "{:<7} {:>9} {:>7} {:>6.1} {:>9.3} {:>9.3} {:>12.1} {:>14.3e} {:>8}",
            r.backend,
            r.variants,
            r.steps,
            r.candidates_per_step,
            r.setup_s,
            r.wall_s,
            r.variant_cycles_per_s,
            r.candidate_evals_per_s,
            opt(r.gpu_over_cpu, 2)
        );
        if procedure {
            let _ = write!(
                t,
                " {:>8} {:>9}",
                opt(r.cycles_per_variant, 2),
                opt(r.procedures_per_s, 2)
            );
        }
        if device {
            let _ = write!(
                t,
                " {:>10} {:>9} {:>8}",
                opt(r.variants_per_dispatch, 0),
                opt(r.dispatches, 0),
                opt(r.host_wait_s, 3)
            );
        }
        let _ = writeln!(t);
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_of_odd_and_even() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), 2.5);
        assert!(median(&[]).is_nan());
    }
}
