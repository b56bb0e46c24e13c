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
    use hevsweep::bench::{self, Case};
    let config = GpuConfig {
        workgroup_size: a.workgroup_size,
        ..gpu_config(a.chunk_steps)
    };
    let cpu_max = if a.no_cpu { 0 } else { a.cpu_max };
    let use_gpu = !a.no_gpu;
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
    let design = load_design(&a.design, &a.proc_args)?;
    let given: Vec<PathBuf> = a.cycle.iter().cloned().collect();
    let base_cycle = cycles_for(&design, &given)?.remove(0);
    // The largest case's size, checked before any of it is allocated.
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
    let proc = wltp(&design).then_some(&design.settings.procedure);
    not_both(&design, "bench")?;
    let (gpu, setup_s) = if use_gpu {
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
    };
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
        vec![design.powertrain.n_split]
    } else {
        a.n_split.clone()
    };
    let n_cases = a.cycle_repeat.len() * splits.len() * a.variants.len();
    let n_paths = usize::from(cpu_max > 0) + usize::from(gpu.is_some());
    let mut progress = hevsweep::progress::Progress::staged(
        "bench",
        &format!(
            "case 1/{n_cases} {}",
            if cpu_max > 0 { "cpu" } else { "gpu" }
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
        for &ns in &splits {
            let mut pt = design.powertrain.clone();
            pt.n_split = ns;
            let candidates = bench::candidates_per_cycle(&pt, &design.base, &cycle);
            for &n in &a.variants {
                let vars: Vec<_> = gpu::sample::random_variants(&design.base, n, a.seed)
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
                let mut case_rows = Vec::new();
                case_no += 1;
                if cpu_max > 0 {
                    progress.stage(&format!("case {case_no}/{n_cases} cpu"));
                    case_rows.push(match proc {
                        Some(pr) => {
                            let mut segment = cpu_sim.segment(&pt);
                            let n = n.min(cpu_max);
                            case.procedure("cpu", &cpu_adapter, n, pr, &mut segment, 0.0)?
                        }
                        None if dp(&design) => {
                            let opts = design.controller.dp;
                            let mut r =
                                case.cpu_with(n.min(cpu_max), &cpu_adapter, "cpu-dp", |vs| {
                                    dp::run_batch(&pt, vs, &cycle, &opts)
                                });
                            r.candidate_evals_per_s *= dp_points(&design);
                            r
                        }
                        None => case.cpu(n.min(cpu_max), &cpu_adapter),
                    });
                    progress.inc(a.runs as u64);
                }
                if let Some((gpu_sim, g)) = gpu.as_ref().and_then(|s| s.gpu().map(|g| (s, g))) {
                    progress.stage(&format!("case {case_no}/{n_cases} gpu"));
                    let mut r = match proc {
                        Some(pr) => {
                            let mut segment = gpu_sim.segment(&pt);
                            let adapter = g.adapter.describe();
                            case.procedure("gpu", &adapter, n, pr, &mut segment, setup_s)?
                        }
                        None if dp(&design) => {
                            let opts = design.controller.dp;
                            let mut r = case.gpu_with(g, setup_s, "gpu-dp", |vs| {
                                g.run_dp(&pt, vs, &cycle, &opts, false, OnFailure::Error)
                            })?;
                            r.candidate_evals_per_s *= dp_points(&design);
                            r
                        }
                        None => case.gpu(g, setup_s)?,
                    };
                    progress.inc(a.runs as u64);
                    r.gpu_over_cpu = case_rows
                        .first()
                        .map(|c| r.variant_cycles_per_s / c.variant_cycles_per_s);
                    case_rows.push(r);
                }
                for r in &case_rows {
                    if a.json {
                        println!("{}", serde_json::to_string(r)?);
                    }
                }
                if !a.json {
                    eprintln!(
                        "case: {}{} ({} steps), {} gears x {} splits, {} variants",
                        if proc.is_some() {
                            "WLTP procedure on "
                        } else {
                            ""
                        },
                        cycle.name,
                        cycle.steps(),
                        pt.gear_ratios.len(),
                        ns,
                        n
                    );
                }
                rows.extend(case_rows);
            }
        }
    }
    progress.finish();
    if !a.json {
        print!("{}", bench::table(&rows));
        println!(
            "(wall_s: median of {} run(s), setup excluded; the CPU path runs at most {} variants per case)",
            a.runs, cpu_max
        );
    }
    Ok(())
}
