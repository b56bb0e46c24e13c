//! hevsweep: design-space sweeps of a P4 plug-in hybrid with an aging-aware ECMS.
//!
//! Data flows one way: design + cycle -> variants -> (CPU | GPU) step loop -> per-variant
//! results -> reports. `cpu` is the f64 reference; `gpu` runs the same step in WGSL.

pub mod bench;
pub mod cellfit;
pub mod cpu;
pub mod csvtext;
pub mod cycle;
pub mod design;
pub mod dp;
pub mod ecms;
pub mod error;
pub mod gpu;
pub mod input;
pub mod keys;
pub mod layout;
pub mod mapgen;
pub mod maps;
pub mod model;
pub mod outdir;
pub mod params;
pub mod pareto;
pub mod plot;
pub mod procedure;
pub mod progress;
pub mod report;
pub mod results;
pub mod study;
pub mod sweep;

pub use error::{Error, Result};

use cycle::Cycle;
use design::Design;
use results::Outcome;

/// Which path simulates.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Backend {
    /// A hardware GPU when there is one, else the CPU path.
    Auto,
    /// The f64 CPU reference path.
    Cpu,
    /// The WGSL kernels on any adapter, software ones included.
    Gpu,
}

/// Runs every variant of a design over one cycle on the CPU path.
pub fn simulate_cpu(design: &Design, cycle: &Cycle) -> Vec<Outcome> {
    let params: Vec<_> = design.variants.iter().map(|v| v.params).collect();
    let ends = cpu::run_batch(&design.powertrain, &params, cycle);
    let d = cycle.distance_m();
    design
        .variants
        .iter()
        .zip(&ends)
        .enumerate()
        .map(|(i, (v, e))| {
            results::outcome(i, &v.name, &cycle.name, d, &design.powertrain, &v.params, e)
        })
        .collect()
}

/// Runs every variant of a design over one cycle on the GPU path (the twin of `simulate_cpu`).
/// `on_failure` says what a failed batch does: an error, or a rerun on the CPU path.
pub fn simulate_gpu(
    gpu: &gpu::Gpu,
    design: &Design,
    cycle: &Cycle,
    on_failure: gpu::OnFailure,
) -> Result<Vec<Outcome>> {
    let params: Vec<_> = design.variants.iter().map(|v| v.params).collect();
    let out = gpu.run(&design.powertrain, &params, cycle, false, on_failure)?;
    Ok(gpu::validate::outcomes(
        &design.powertrain,
        &design.variants,
        cycle,
        &out.ends,
    ))
}
