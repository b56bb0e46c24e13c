//! `validate` and `devices`: the CPU path against the GPU path, and the adapters.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};

use hevsweep::cycle::Cycle;
use hevsweep::design::Design;
use hevsweep::gpu::{self, Gpu, GpuConfig};
use hevsweep::params::Params;
use hevsweep::procedure;
use hevsweep::simulator::Fallback;
use hevsweep::simulator::{cpu_line, Engine, Simulator};

use super::{cycles_for, dp, gpu_config, load_design, not_both, wltp, ProcArgs};

#[derive(clap::Args)]
pub struct ValidateArgs {
    pub design: PathBuf,
    #[command(flatten)]
    pub proc_args: ProcArgs,
    /// Drive cycle CSV (repeatable); without it, the design's own cycle.
    #[arg(long = "cycle")]
    pub cycles: Vec<PathBuf>,
    /// Only the first N variants.
    #[arg(long)]
    pub limit: Option<usize>,
    /// N seeded random variants around the design's base instead of its own list.
    #[arg(long)]
    pub random: Option<usize>,
    /// Seed of --random.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Each cycle N times back to back (the long-cycle drift check).
    #[arg(long, default_value_t = 1)]
    pub repeat: usize,
    /// GPU path: steps per dispatch (default: adaptive).
    #[arg(long = "chunk-steps")]
    pub chunk_steps: Option<u32>,
    /// Skip recording and comparing each step's decision.
    #[arg(long)]
    pub no_decisions: bool,
    /// No progress output.
    #[arg(long)]
    pub quiet: bool,
}

/// `hevsweep validate`: the same variants on both paths, every column and decision compared.
pub fn validate(a: &ValidateArgs) -> Result<()> {
    let (design_path, repeat, quiet) = (&a.design, a.repeat, a.quiet);
    let decisions = !a.no_decisions;
    let config = gpu_config(a.chunk_steps);
    if repeat == 0 {
        bail!("--repeat must be at least 1");
    }
    let design = load_design(design_path, &a.proc_args)?;
    not_both(&design, "validate")?;
    let given = cycles_for(&design, &a.cycles)?;
    check_validate_memory(a, &given)?;
    let cycles: Vec<Cycle> = given
        .into_iter()
        .map(|c| if repeat > 1 { c.repeat(repeat) } else { c })
        .collect();
    let vars = validate_variants(a, &design)?;
    if vars.is_empty() {
        bail!("no variants to validate");
    }
    let g = Gpu::open_any(config).context("validate")?;
    println!("adapter: {}", g.adapter.describe());
    println!(
        "cpu: {}; gpu: f32 kernels, chunk steps {}",
        cpu_line(),
        match (config.chunk_steps, dp(&design)) {
            (Some(k), _) => k.to_string(),
            // The DP's forward pass runs fixed chunks (`Gpu::run_dp`), not adaptive ones.
            (None, true) => format!("{} (the DP's fixed forward chunks)", config.max_chunk_steps),
            (None, false) => "adaptive".into(),
        }
    );
    // Both paths run every variant on every cycle.
    let runs = (2 * vars.len() * cycles.len()) as u64;
    let first = if wltp(&design) {
        format!("{}: procedure on the cpu path", cycles[0].name)
    } else {
        format!("{}: cpu path", cycles[0].name)
    };
    let progress =
        hevsweep::progress::Progress::staged("validate", &first, "variant runs", runs, 0, quiet);
    if wltp(&design) {
        return validate_wltp(&design, &vars, &cycles, g, progress);
    }
    if dp(&design) {
        let o = design.controller.dp;
        println!(
            "controller: dp, {} SoC points{}; checks: fuel within 0.5 % and the final SoC within \
             one grid spacing, every variant",
            o.soc_points,
            o.soc_range
                .map(|(a, b)| format!(" over [{a}, {b}]"))
                .unwrap_or_default()
        );
    }
    validate_cycles(&design, &vars, &cycles, &g, progress, decisions)
}

/// The sizes, checked before the repeated cycles, the variants or their recorded decisions
/// are allocated.
fn check_validate_memory(a: &ValidateArgs, given: &[Cycle]) -> Result<()> {
    use hevsweep::memory;
    let repeat = a.repeat;
    let steps = given.iter().map(|c| c.steps()).max().unwrap_or(1) as f64;
    memory::check(
        &format!("--repeat {repeat} ({steps} steps per copy)"),
        repeat as f64 * steps,
        memory::BYTES_PER_STEP,
        "step",
    )
    .map_err(anyhow::Error::msg)?;
    if let Some(n) = a.random {
        let n = a.limit.unwrap_or(n).min(n) as f64;
        let per_variant =
            memory::BYTES_PER_VARIANT + 2.0 * repeat as f64 * steps * memory::BYTES_PER_DECISION;
        memory::check(
            &format!("--random {n} over {} steps", repeat as f64 * steps),
            n,
            per_variant,
            "variant (its recorded decisions on both paths included)",
        )
        .map_err(anyhow::Error::msg)?;
    }
    Ok(())
}

/// The variants to compare: `--random` ones around the base, else the design's (its list, or
/// its sweep by variant index), the first `--limit` of them.
fn validate_variants(a: &ValidateArgs, design: &Design) -> Result<Vec<hevsweep::design::Variant>> {
    Ok(match a.random {
        Some(n) => {
            let mut v = gpu::sample::random_variants(&design.base, n, a.seed);
            v.truncate(a.limit.unwrap_or(n));
            v
        }
        None => {
            // The design's variants: its list, or its sweep by variant index (constraints are a
            // study's choice of what to run; every variant is valid to compare).
            let set = hevsweep::sweep::VariantSet::from_design(design)?;
            let n = a.limit.unwrap_or(set.len()).min(set.len());
            (0..n)
                .map(|i| hevsweep::design::checked_variant(&set, i, &a.design))
                .collect::<hevsweep::Result<Vec<_>>>()?
        }
    })
}

/// `validate` of the ECMS or the DP: each cycle on both paths, its table and times printed;
/// fails naming every column over its tolerance.
fn validate_cycles(
    design: &Design,
    vars: &[hevsweep::design::Variant],
    cycles: &[Cycle],
    g: &Gpu,
    mut progress: hevsweep::progress::Progress,
    decisions: bool,
) -> Result<()> {
    let mut failed = Vec::new();
    for c in cycles {
        let (r, t) = if dp(design) {
            let o = &design.controller.dp;
            hevsweep::compare::validate_dp(g, &design.powertrain, vars, c, o, decisions)?
        } else {
            hevsweep::compare::validate_with(
                g,
                &design.powertrain,
                vars,
                c,
                decisions,
                &mut progress,
            )?
        };
        println!();
        print!("{}", r.table());
        println!(
            "time: cpu {:.2} s{}, gpu {:.2} s",
            t.cpu_s,
            if decisions { " (with decisions)" } else { "" },
            t.gpu_s
        );
        if !r.passed() {
            failed.extend(r.failures().into_iter().map(|f| format!("{}: {f}", c.name)));
        }
    }
    progress.finish();
    if !failed.is_empty() {
        bail!("over tolerance:\n  {}", failed.join("\n  "));
    }
    println!("\nall columns within tolerance");
    Ok(())
}

pub fn devices() -> Result<()> {
    let list = gpu::list_adapters();
    if list.is_empty() {
        println!("no GPU adapter found: --backend auto uses the CPU path, --backend gpu fails");
        return Ok(());
    }
    println!(
        "{:<40} {:<14} {:<8} driver",
        "adapter", "device type", "API"
    );
    for a in &list {
        println!(
            "{:<40} {:<14} {:<8} {} {}",
            a.name,
            format!("{:?}", a.device_type),
            format!("{:?}", a.backend),
            a.driver,
            a.driver_info
        );
    }
    let hw = list.iter().any(|a| a.is_hardware());
    println!(
        "--backend auto: {}",
        if hw {
            "a hardware GPU (the first of the list in the order discrete, integrated; Vulkan first)"
        } else {
            "the CPU path (no hardware GPU)"
        }
    );
    println!("--backend gpu: the best of the list (software adapters included)");
    match Gpu::open_any(GpuConfig::default()) {
        Ok(g) => {
            let l = g.limits();
            println!(
                "opened {}: max storage binding {} MiB, max buffer {} MiB, max workgroups per dimension {}",
                g.adapter.describe(),
                l.max_storage_buffer_binding_size >> 20,
                l.max_buffer_size >> 20,
                l.max_compute_workgroups_per_dimension
            );
        }
        Err(e) => println!("opening the best adapter failed: {e}"),
    }
    Ok(())
}

/// `validate --procedure wltp`: the procedure on both paths, its figures compared.
fn validate_wltp(
    design: &Design,
    vars: &[hevsweep::design::Variant],
    cycles: &[Cycle],
    g: Gpu,
    mut progress: hevsweep::progress::Progress,
) -> Result<()> {
    let params: Vec<Params> = vars.iter().map(|v| v.params).collect();
    let pt = &design.powertrain;
    let paths = [
        ("cpu", Simulator::cpu().with_controller(design.controller)),
        (
            "gpu",
            Simulator::new(Engine::Gpu(g, Fallback::Error)).with_controller(design.controller),
        ),
    ];
    let mut failed = Vec::new();
    for c in cycles {
        let mut figures = Vec::new();
        let mut times = Vec::new();
        for (path, sim) in &paths {
            progress.stage(&format!("{}: procedure on the {path} path", c.name));
            // The CPU path in chunks, to show how far it is; the GPU path in one call.
            let chunk = match sim.engine() {
                Engine::Cpu => hevsweep::compare::progress_chunk(params.len()),
                _ => params.len(),
            };
            let t0 = std::time::Instant::now();
            let mut segment = sim.segment(pt);
            let d = c.distance_m();
            let mut path_figures = Vec::with_capacity(params.len());
            for part in params.chunks(chunk) {
                let runs = procedure::run(part, c, &design.settings.procedure, &mut segment)?;
                path_figures.extend(
                    runs.iter()
                        .map(|r| procedure::figures(pt, r, &design.settings, design.s_price, d)),
                );
                progress.inc(part.len() as u64);
            }
            figures.push(path_figures);
            times.push(t0.elapsed().as_secs_f64());
        }
        let (table, f) = hevsweep::compare::compare_wltp(&figures[0], &figures[1]);
        println!("\n{}", c.name);
        print!("{table}");
        println!("time: cpu {:.2} s, gpu {:.2} s", times[0], times[1]);
        failed.extend(f.into_iter().map(|x| format!("{}: {x}", c.name)));
    }
    progress.finish();
    if !failed.is_empty() {
        bail!("over tolerance:\n  {}", failed.join("\n  "));
    }
    println!("\nall columns within tolerance");
    Ok(())
}
