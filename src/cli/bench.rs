//! `bench`: the throughput of both paths on the same variants.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};

use hevsweep::dp;
use hevsweep::gpu::{self, Gpu, GpuConfig, OnFailure};
use hevsweep::simulator::Fallback;
use hevsweep::simulator::{Engine, Simulator};

use super::{cycles_for, dp, dp_points, gpu_config, load_design, not_both, wltp, ProcArgs};

/// The options of `hevsweep bench`.
#[derive(clap::Args)]
pub struct BenchArgs {
    #[arg(default_value = "designs/renegade_4xe.toml")]
    pub design: PathBuf,
    /// single (default): one cycle per variant; wltp: the whole WLTP procedure per variant (the CS
    /// test's calibration and the CD test), the rows counting the cycles it drives.
    #[command(flatten)]
    pub proc_args: ProcArgs,
    /// Drive cycle CSV; without it, the design's own cycle.
    #[arg(long)]
    pub cycle: Option<PathBuf>,
    /// Variants per case (repeatable or comma-separated): seeded random variants around the
    /// base design spanning the sweep axes.
    #[arg(long, value_delimiter = ',', default_values_t = [100usize, 1000])]
    pub variants: Vec<usize>,
    /// The cycle driven N times back to back (repeatable or comma-separated).
    #[arg(long = "cycle-repeat", value_delimiter = ',', default_values_t = [1usize])]
    pub cycle_repeat: Vec<usize>,
    /// Splits per gear of the candidate grid (repeatable or comma-separated; default: the
    /// design's).
    #[arg(long = "n-split", value_delimiter = ',')]
    pub n_split: Vec<usize>,
    /// Timed runs per backend and case; the median is reported.
    #[arg(long, default_value_t = 3)]
    pub runs: usize,
    /// The CPU path runs at most this many of a case's variants (its rate does not depend
    /// on the batch size; its rows say how many it ran).
    #[arg(long = "cpu-max", default_value_t = 1000)]
    pub cpu_max: usize,
    /// Skip the CPU path.
    #[arg(long)]
    pub no_cpu: bool,
    /// Skip the GPU path.
    #[arg(long)]
    pub no_gpu: bool,
    /// One JSON object per line per backend and case, instead of the table.
    #[arg(long)]
    pub json: bool,
    /// GPU path: steps per dispatch (default: adaptive).
    #[arg(long = "chunk-steps")]
    pub chunk_steps: Option<u32>,
    /// GPU path: invocations per workgroup.
    #[arg(long = "workgroup-size", default_value_t = GpuConfig::default().workgroup_size)]
    pub workgroup_size: u32,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// No progress output.
    #[arg(long)]
    pub quiet: bool,
}

/// `hevsweep bench`: the throughput of both paths.
pub fn bench(a: BenchArgs) -> Result<()> {
    use hevsweep::bench;
    let config = GpuConfig {
        workgroup_size: a.workgroup_size,
        ..gpu_config(a.chunk_steps)
    };
    let cpu_max = if a.no_cpu { 0 } else { a.cpu_max };
    let use_gpu = !a.no_gpu;
    check_bench_args(&a, cpu_max, use_gpu)?;
    let design = load_design(&a.design, &a.proc_args)?;
    let given: Vec<PathBuf> = a.cycle.iter().cloned().collect();
    let base_cycle = cycles_for(&design, &given)?.remove(0);
    check_bench_memory(&a, &base_cycle)?;
    let proc = wltp(&design).then_some(&design.settings.procedure);
    not_both(&design, "bench")?;
    let (gpu, setup_s) = open_bench_gpu(use_gpu, cpu_max, config)?;
    let cpu_adapter = bench::cpu_adapter();
    if let Some(g) = &gpu {
        eprintln!("gpu: {} (setup {setup_s:.3} s)", g.adapter.describe());
    }
    // The procedure's segment simulators (the design's controller on each path).
    let cpu_sim = Simulator::cpu().with_controller(design.controller);
    let gpu = gpu.map(|g| {
        Simulator::new(Engine::Gpu(g, Fallback::Error)).with_controller(design.controller)
    });
    if cpu_max > 0 {
        eprintln!("cpu: {cpu_adapter}");
    }
    let splits = if a.n_split.is_empty() {
        vec![design.powertrain.n_split()]
    } else {
        a.n_split.clone()
    };
    let paths = Paths {
        design: &design,
        proc,
        cpu_sim: &cpu_sim,
        gpu: gpu.as_ref(),
        cpu_adapter: &cpu_adapter,
        cpu_max,
        setup_s,
        runs: a.runs,
    };
    let rows = paths.run_cases(&a, &base_cycle, &splits)?;
    if !a.json {
        print!("{}", bench::table(&rows));
        println!(
            "(wall_s: median of {} run(s), setup excluded; the CPU path runs at most {} variants per case)",
            a.runs, cpu_max
        );
    }
    Ok(())
}

/// Refuses options that leave nothing to time or a case of no size.
fn check_bench_args(a: &BenchArgs, cpu_max: usize, use_gpu: bool) -> Result<()> {
    if a.runs == 0 {
        bail!("--runs must be at least 1");
    }
    if a.variants.contains(&0) {
        bail!("--variants: every size must be at least 1");
    }
    if a.cycle_repeat.contains(&0) {
        bail!("--cycle-repeat must be at least 1");
    }
    if a.n_split.iter().any(|&n| n < 2) {
        bail!("--n-split must be at least 2");
    }
    if cpu_max == 0 && !use_gpu {
        bail!("--no-cpu and --no-gpu leave nothing to run");
    }
    Ok(())
}

/// The largest case's size, checked before any of it is allocated.
fn check_bench_memory(a: &BenchArgs, base_cycle: &hevsweep::cycle::Cycle) -> Result<()> {
    use hevsweep::memory;
    let n_max = a.variants.iter().copied().max().unwrap_or(1);
    let rep_max = a.cycle_repeat.iter().copied().max().unwrap_or(1);
    memory::check(
        &format!("--variants {n_max}"),
        n_max as f64,
        memory::BYTES_PER_VARIANT,
        "variant",
    )
    .map_err(anyhow::Error::msg)?;
    memory::check(
        &format!(
            "--cycle-repeat {rep_max} ({} steps each)",
            base_cycle.steps()
        ),
        rep_max as f64 * base_cycle.steps() as f64,
        memory::BYTES_PER_STEP,
        "step",
    )
    .map_err(anyhow::Error::msg)?;
    Ok(())
}

/// The GPU path's device and its setup time (none without `use_gpu`, or when it cannot be
/// opened and the CPU path runs).
fn open_bench_gpu(use_gpu: bool, cpu_max: usize, config: GpuConfig) -> Result<(Option<Gpu>, f64)> {
    Ok(if use_gpu {
        let t = std::time::Instant::now();
        match Gpu::open_any(config) {
            Ok(g) => (Some(g), t.elapsed().as_secs_f64()),
            Err(e) if cpu_max > 0 => {
                eprintln!("bench: no GPU path ({e}); the CPU path alone");
                (None, 0.0)
            }
            Err(e) => return Err(e).context("bench"),
        }
    } else {
        (None, 0.0)
    })
}

/// The paths a bench run times, with what their rows share.
struct Paths<'a> {
    design: &'a hevsweep::design::Design,
    /// The WLTP procedure, when the design runs it.
    proc: Option<&'a hevsweep::config::Procedure>,
    cpu_sim: &'a Simulator,
    gpu: Option<&'a Simulator>,
    cpu_adapter: &'a str,
    /// The CPU path's most variants per case (0: no CPU path).
    cpu_max: usize,
    setup_s: f64,
    runs: usize,
}

impl Paths<'_> {
    /// Every case (cycle repeats x splits x variant counts) on the paths, with its progress;
    /// the rows of all.
    fn run_cases(
        &self,
        a: &BenchArgs,
        base_cycle: &hevsweep::cycle::Cycle,
        splits: &[usize],
    ) -> Result<Vec<hevsweep::bench::BenchRow>> {
        use hevsweep::bench::{self, Case};
        let n_cases = a.cycle_repeat.len() * splits.len() * a.variants.len();
        let n_paths = usize::from(self.cpu_max > 0) + usize::from(self.gpu.is_some());
        let mut progress = hevsweep::progress::Progress::staged(
            "bench",
            &format!(
                "case 1/{n_cases} {}",
                if self.cpu_max > 0 { "cpu" } else { "gpu" }
            ),
            "timed runs",
            (n_cases * n_paths * a.runs) as u64,
            0,
            a.quiet,
        );
        let mut case_no = 0;
        let mut rows = Vec::new();
        for &rep in &a.cycle_repeat {
            let cycle = if rep > 1 {
                base_cycle.repeat(rep)
            } else {
                base_cycle.clone()
            };
            for &ns in splits {
                let mut pt = self.design.powertrain.clone();
                pt = pt.clone().with_n_split(ns).unwrap();
                let candidates = bench::candidates_per_cycle(&pt, &self.design.base, &cycle);
                for &n in &a.variants {
                    let vars: Vec<_> = gpu::sample::random_variants(&self.design.base, n, a.seed)
                        .into_iter()
                        .map(|v| v.params)
                        .collect();
                    let case = Case {
                        pt: &pt,
                        variants: &vars,
                        cycle: &cycle,
                        candidates,
                        runs: a.runs,
                    };
                    case_no += 1;
                    let label = format!("case {case_no}/{n_cases}");
                    let case_rows = self.case_rows(&case, n, &mut progress, &label)?;
                    print_case(a, self.proc.is_some(), &case, n, &case_rows)?;
                    rows.extend(case_rows);
                }
            }
        }
        progress.finish();
        Ok(rows)
    }

    /// One case's rows: the CPU path's, then the GPU path's (with its ratio to the CPU's).
    fn case_rows(
        &self,
        case: &hevsweep::bench::Case,
        n: usize,
        progress: &mut hevsweep::progress::Progress,
        label: &str,
    ) -> Result<Vec<hevsweep::bench::BenchRow>> {
        let mut case_rows = Vec::new();
        if self.cpu_max > 0 {
            progress.stage(&format!("{label} cpu"));
            case_rows.push(self.cpu_row(case, n)?);
            progress.inc(self.runs as u64);
        }
        if let Some((gpu_sim, g)) = self.gpu.and_then(|s| s.gpu().map(|g| (s, g))) {
            progress.stage(&format!("{label} gpu"));
            let mut r = self.gpu_row(case, n, gpu_sim, g)?;
            progress.inc(self.runs as u64);
            r.gpu_over_cpu = case_rows
                .first()
                .map(|c| r.variant_cycles_per_s / c.variant_cycles_per_s);
            case_rows.push(r);
        }
        Ok(case_rows)
    }

    /// The CPU path's row of a case (the procedure, the DP or the ECMS) on at most `cpu_max`
    /// of its `n` variants.
    fn cpu_row(&self, case: &hevsweep::bench::Case, n: usize) -> Result<hevsweep::bench::BenchRow> {
        let (pt, cycle, design) = (case.pt, case.cycle, self.design);
        let cpu_adapter = self.cpu_adapter;
        Ok(match self.proc {
            Some(pr) => {
                let mut segment = self.cpu_sim.segment(pt);
                let n = n.min(self.cpu_max);
                case.procedure("cpu", cpu_adapter, n, pr, &mut segment, 0.0)?
            }
            None if dp(design) => {
                let opts = design.controller.dp;
                let mut r = case.cpu_with(n.min(self.cpu_max), cpu_adapter, "cpu-dp", |vs| {
                    dp::run_batch(pt, vs, cycle, &opts)
                });
                r.candidate_evals_per_s *= dp_points(design);
                r
            }
            None => case.cpu(n.min(self.cpu_max), cpu_adapter),
        })
    }

    /// The GPU path's row of a case (the procedure, the DP or the ECMS) on its `n` variants.
    fn gpu_row(
        &self,
        case: &hevsweep::bench::Case,
        n: usize,
        gpu_sim: &Simulator,
        g: &Gpu,
    ) -> Result<hevsweep::bench::BenchRow> {
        let (pt, design, setup_s) = (case.pt, self.design, self.setup_s);
        Ok(match self.proc {
            Some(pr) => {
                let mut segment = gpu_sim.segment(pt);
                let adapter = g.adapter.describe();
                let before = g.counters();
                case.procedure("gpu", &adapter, n, pr, &mut segment, setup_s)?
                    .with_device(g, &before, self.runs)
            }
            None if dp(design) => {
                let opts = design.controller.dp;
                let mut r = case.gpu_with(g, setup_s, "gpu-dp", |vs, c| {
                    g.run_dp(pt, vs, c, &opts, false, OnFailure::Error)
                })?;
                r.candidate_evals_per_s *= dp_points(design);
                r
            }
            None => case.gpu(g, setup_s)?,
        })
    }
}

/// Prints a case's rows as JSON lines (`--json`), else the case's line on stderr.
fn print_case(
    a: &BenchArgs,
    on_wltp: bool,
    case: &hevsweep::bench::Case,
    n: usize,
    case_rows: &[hevsweep::bench::BenchRow],
) -> Result<()> {
    for r in case_rows {
        if a.json {
            println!("{}", serde_json::to_string(r)?);
        }
    }
    if !a.json {
        eprintln!(
            "case: {}{} ({} steps), {} gears x {} splits, {} variants",
            if on_wltp { "WLTP procedure on " } else { "" },
            case.cycle.name,
            case.cycle.steps(),
            case.pt.gear_ratios().len(),
            case.pt.n_split(),
            n
        );
    }
    Ok(())
}
