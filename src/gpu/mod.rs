//! The GPU path: the step of `crate::ecms` in WGSL (shaders/), run by wgpu in chunked dispatches,
//! in f32 with the totals folded into f64 on the host. Held to the CPU path by `crate::compare`.
//!
//! - `device`: adapter choice, the device and pipeline, failure detection;
//! - `dp`: the DP controller's kernel runs (`Gpu::run_dp`, the twin of `dp::run_batch`);
//! - `run`: batches, chunks, readback and the f64 fold (`Gpu::run`, the twin of
//!   `cpu::run_batch`);
//! - `shader`: the embedded WGSL and its include step;
//! - `sample`: seeded random variants for tests, `validate` and `bench`.

pub mod device;
pub mod dp;
pub mod run;
pub mod sample;
pub mod shader;
pub mod sizing;

pub use device::{list_adapters, AdapterSummary, DeviceCounters, Gpu, Want};
pub use run::{RunOutput, RunStats};

/// Knobs of the GPU path. `Default` is what the command line uses unless told otherwise.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GpuConfig {
    /// Steps per dispatch; `None`: adaptive, aiming at `target_dispatch_ms` per dispatch.
    pub chunk_steps: Option<u32>,
    /// Aim of the adaptive chunk size (ms per dispatch).
    pub target_dispatch_ms: f64,
    /// Most steps an adaptive chunk takes (bounds each f32 partial sum's length).
    pub max_chunk_steps: u32,
    /// Most variants per batch (below what the device limits allow); tests force small batches.
    pub max_batch: Option<usize>,
    /// Device memory one batch's buffers may take (bytes; `sizing`): wgpu reports no device
    /// memory size, so this is the caller's figure. The default, 4 GiB, fits any card the path
    /// targets and holds a million ECMS variants or one storage binding of DP tables.
    pub memory_budget: u64,
    /// Invocations per workgroup (the kernel's `WORKGROUP_SIZE` override).
    pub workgroup_size: u32,
    /// Longest wait for one submission before it counts as a hung device (s).
    pub wait_timeout_s: f64,
    /// Test hook: a failure injected before the second dispatch of the first batch.
    pub fault: Option<Fault>,
    /// The step kernel's search and the DP kernel's backward pass with their cuts (the default);
    /// false: every candidate in index order (the kernels' `SEARCH_CUTS` override), which the
    /// tests hold the cut searches to.
    pub search_cuts: bool,
}

impl Default for GpuConfig {
    fn default() -> Self {
        GpuConfig {
            chunk_steps: None,
            target_dispatch_ms: 50.0,
            max_chunk_steps: 512,
            max_batch: None,
            memory_budget: DEFAULT_MEMORY_BUDGET,
            workgroup_size: 64,
            wait_timeout_s: 600.0,
            fault: None,
            search_cuts: true,
        }
    }
}

/// The default [`GpuConfig::memory_budget`] (4 GiB).
pub const DEFAULT_MEMORY_BUDGET: u64 = 4 << 30;

/// Failures the tests inject to check that they are errors, never silently wrong results.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Fault {
    /// Destroys the state buffer: the next dispatch fails validation.
    DestroyStateBuffer,
    /// Destroys the device, as a driver reset would.
    LoseDevice,
}

/// The rerun of a failed batch's variants on another path: each variant's end and, when the
/// run records, its decisions (variant-major). The caller supplies it (the simulator's
/// `--backend auto` policy passes the CPU path); the GPU path knows no other path.
pub type Rerun<'a> =
    dyn Fn(&[crate::params::Params]) -> (Vec<crate::run::RunEnd>, Vec<u32>) + Sync + 'a;

/// What a run does when the GPU fails on a batch.
#[derive(Clone, Copy)]
pub enum OnFailure<'a> {
    /// Return the error (`--backend gpu`).
    Error,
    /// Rerun the failed batch with the given path and record why in [`RunStats`]
    /// (`--backend auto`).
    Rerun(&'a Rerun<'a>),
}
