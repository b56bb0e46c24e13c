//! The hevsweep command line: parse arguments, call the library, print.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};

use hevsweep::cycle::{self, Cycle};
use hevsweep::design::Design;
use hevsweep::gpu::{self, Gpu, GpuConfig, OnFailure, Want};
use hevsweep::model::{aging, battery};
use hevsweep::params::Params;
use hevsweep::params::KELVIN_OFFSET;
use hevsweep::pareto::Objective;
use hevsweep::procedure::{self, Kind};
use hevsweep::results::{Outcome, TraceRow};
use hevsweep::{cpu, mapgen, report, study, Backend};

#[derive(Parser)]
#[command(
    name = "hevsweep",
    version,
    about = "Design-space sweeps of a P4 plug-in hybrid with an aging-aware ECMS"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// The procedure a command follows (overrides the design's `[procedure]`).
#[derive(clap::Args, Clone, Debug, Default)]
struct ProcArgs {
    /// single: one cycle from battery.soc_initial; wltp: the WLTP charge-depleting and
    /// charge-sustaining tests with utility-factor weighting (docs/MODEL.md).
    #[arg(long, value_enum)]
    procedure: Option<Kind>,
    /// The utility factor's normalisation distance d_n (km): 800 (EU 2017/1151), 2200 (Euro 6e-bis).
    #[arg(long = "dn-km")]
    dn_km: Option<f64>,
}

#[derive(Subcommand)]
enum Command {
    /// Runs every variant of a design over its cycle(s) and writes DIR/results.csv.
    Run {
        design: PathBuf,
        #[command(flatten)]
        proc_args: ProcArgs,
        /// Drive cycle CSV (repeatable); without it, the design's own cycle.
        #[arg(long = "cycle")]
        cycles: Vec<PathBuf>,
        #[arg(long, value_enum, default_value = "auto")]
        backend: Backend,
        /// GPU path: steps per dispatch (default: adaptive, about 50 ms per dispatch).
        #[arg(long = "chunk-steps")]
        chunk_steps: Option<u32>,
        /// Only the first N variants.
        #[arg(long)]
        limit: Option<usize>,
        #[arg(long, default_value = "out")]
        out: PathBuf,
    },
    /// Runs the same variants on the CPU and the GPU path and compares every output column and
    /// every step decision; exits non-zero when a difference is over its tolerance.
    Validate {
        design: PathBuf,
        #[command(flatten)]
        proc_args: ProcArgs,
        /// Drive cycle CSV (repeatable); without it, the design's own cycle.
        #[arg(long = "cycle")]
        cycles: Vec<PathBuf>,
        /// Only the first N variants.
        #[arg(long)]
        limit: Option<usize>,
        /// N seeded random variants around the design's base instead of its own list.
        #[arg(long)]
        random: Option<usize>,
        /// Seed of --random.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Each cycle N times back to back (the long-cycle drift check).
        #[arg(long, default_value_t = 1)]
        repeat: usize,
        /// GPU path: steps per dispatch (default: adaptive).
        #[arg(long = "chunk-steps")]
        chunk_steps: Option<u32>,
        /// Skip recording and comparing each step's decision.
        #[arg(long)]
        no_decisions: bool,
    },
    /// Lists the GPU adapters wgpu finds and what each --backend choice would use.
    Devices,
    /// Throughput of both paths on the same variants: wall time (median of --runs), variant-cycles
    /// and candidate evaluations per second, and the GPU/CPU ratio.
    Bench(BenchArgs),
    /// Runs a design's sweep (or its variant list) over weighted cycles in batches, then writes
    /// results.csv, pareto.csv, pareto.svg, pareto.png and summary.json into --out.
    Sweep {
        design: PathBuf,
        #[command(flatten)]
        proc_args: ProcArgs,
        /// Drive cycle CSV (repeatable); without it, the design's [[sweep.cycles]] or its cycle.
        #[arg(long = "cycle")]
        cycles: Vec<PathBuf>,
        /// Weight of each --cycle, as a share of distance (one per --cycle, or none: equal).
        #[arg(long = "weight", allow_negative_numbers = true)]
        weights: Vec<f64>,
        #[arg(long, value_enum, default_value = "auto")]
        backend: Backend,
        /// GPU path: steps per dispatch (default: adaptive, about 50 ms per dispatch).
        #[arg(long = "chunk-steps")]
        chunk_steps: Option<u32>,
        /// Run only shard K of N: "K/N" (0-based), "env" or "env/N" (K from SLURM_ARRAY_TASK_ID
        /// or JOB_COMPLETION_INDEX, N from SLURM_ARRAY_TASK_COUNT or HEVSWEEP_SHARD_COUNT).
        #[arg(long)]
        shard: Option<String>,
        /// Only the first N variants (a preview).
        #[arg(long)]
        limit: Option<usize>,
        /// Continue an interrupted run in --out from its completed batches.
        #[arg(long)]
        resume: bool,
        /// Variants per batch (the unit of resume and of progress).
        #[arg(long = "batch-size")]
        batch_size: Option<usize>,
        /// Pareto objectives, e.g. "fuel_corr_g:min,cycles_to_eol:max" (overrides the design's).
        #[arg(long, value_delimiter = ',')]
        objectives: Vec<String>,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
        #[arg(long, default_value = "out")]
        out: PathBuf,
    },
    /// Joins the output folders of `sweep --shard` runs into one, as an unsharded run writes it.
    Merge {
        /// The shard output folders.
        #[arg(required = true)]
        dirs: Vec<PathBuf>,
        #[arg(long)]
        out: PathBuf,
    },
    /// Writes the per-step trace of one variant. On the GPU path the kernel's decisions are
    /// recorded and each step's quantities are then computed in f64 from them.
    Trace {
        design: PathBuf,
        #[command(flatten)]
        proc_args: ProcArgs,
        /// Variant index (0-based: the design's list, or its sweep's variant index).
        #[arg(long, default_value_t = 0)]
        variant: usize,
        #[arg(long)]
        cycle: Option<PathBuf>,
        #[arg(long, value_enum, default_value = "auto")]
        backend: Backend,
        #[arg(long)]
        out: PathBuf,
    },
    /// Lists the cycles of a folder with duration, distance and max speed.
    Cycles {
        #[arg(default_value = "cycles")]
        dir: PathBuf,
    },
    /// Aging law for one cell at constant C-rate and temperature.
    Aging {
        #[arg(long = "c-rate")]
        c_rate: f64,
        #[arg(long = "temp-c")]
        temp_c: f64,
        /// Nominal C-rate of the severity factor.
        #[arg(long = "c-nom", default_value_t = 1.0)]
        c_nom: f64,
        /// Nominal temperature of the severity factor (°C).
        #[arg(long = "t-nom-c", default_value_t = 25.0)]
        t_nom_c: f64,
        /// Cell capacity (Ah), for equivalent full cycles.
        #[arg(long = "capacity-ah", default_value_t = 2.3)]
        capacity_ah: f64,
        /// Capacity loss at end of life (%).
        #[arg(long = "eol-pct", default_value_t = 20.0)]
        eol_pct: f64,
    },
    /// One cell of the design under constant current from rest, in 1 s steps, from SoC 0.95
    /// down (or 0.05 up with --charge) until a cell voltage limit or the end of the SoC range:
    /// SoC, terminal voltage and Ah moved (to check a cell table against a datasheet).
    Cell {
        design: PathBuf,
        /// Current as a multiple of the cell capacity (1/h).
        #[arg(long = "c-rate")]
        c_rate: f64,
        /// Charge from SoC 0.05 instead of discharging from 0.95.
        #[arg(long)]
        charge: bool,
        /// One JSON object: c_rate, current_a, arrays soc, voltage_v, ah, and stop_reason.
        #[arg(long)]
        json: bool,
    },
    /// The WLTP utility factor at a distance (Sub-Annex 8 Appendix 5).
    Uf {
        /// Distance driven in charge-depleting operation (km).
        #[arg(long)]
        km: f64,
        /// Normalisation distance d_n (km).
        #[arg(long = "dn-km", default_value_t = 800.0)]
        dn_km: f64,
        /// One JSON object: km, dn_km, uf.
        #[arg(long)]
        json: bool,
    },
    /// Regenerates the shipped maps: engine and machine from their physical models, the cell
    /// table fitted to the measured cell data; prints the residuals of the cell fit.
    GenMaps {
        #[arg(long, default_value = "designs/maps")]
        out: PathBuf,
        /// The folder of the measured cell data (designs/maps/measured/README.md).
        #[arg(long = "cell-data", default_value = hevsweep::mapgen::CELL_DATA_DIR)]
        cell_data: PathBuf,
    },
}

fn main() -> ExitCode {
    // A closed pipe (`hevsweep ... | head`) ends the program quietly, as for other Unix tools,
    // instead of panicking inside println!.
    #[cfg(unix)]
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    let cli = Cli::parse();
    match dispatch(cli.command) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn dispatch(cmd: Command) -> Result<()> {
    match cmd {
        Command::Run {
            design,
            proc_args,
            cycles,
            backend,
            chunk_steps,
            limit,
            out,
        } => run(
            &design,
            &proc_args,
            &cycles,
            backend,
            gpu_config(chunk_steps),
            limit,
            &out,
        ),
        Command::Validate {
            design,
            proc_args,
            cycles,
            limit,
            random,
            seed,
            repeat,
            chunk_steps,
            no_decisions,
        } => validate_cmd(
            &design,
            &proc_args,
            &cycles,
            Selection {
                limit,
                random,
                seed,
            },
            repeat,
            gpu_config(chunk_steps),
            !no_decisions,
        ),
        Command::Devices => devices(),
        Command::Bench(args) => bench(args),
        Command::Sweep {
            design,
            proc_args,
            cycles,
            weights,
            backend,
            chunk_steps,
            shard,
            limit,
            resume,
            batch_size,
            objectives,
            quiet,
            out,
        } => {
            let mut opts = study::StudyOptions::new(out);
            if let Some(sh) = shard {
                opts.shard = study::Shard::parse(&sh)?;
            }
            opts.limit = limit;
            opts.resume = resume;
            if let Some(b) = batch_size {
                opts.batch_size = b;
            }
            opts.quiet = quiet;
            if !objectives.is_empty() {
                let parsed: std::result::Result<Vec<Objective>, String> =
                    objectives.iter().map(|o| Objective::parse(o)).collect();
                opts.objectives = Some(parsed.map_err(|e| anyhow::anyhow!("--objectives: {e}"))?);
            }
            sweep_cmd(
                &design,
                &proc_args,
                &cycles,
                &weights,
                backend,
                gpu_config(chunk_steps),
                opts,
            )
        }
        Command::Merge { dirs, out } => {
            let r = study::merge(&dirs, &out)?;
            print!("{}", r.text);
            Ok(())
        }
        Command::Trace {
            design,
            proc_args,
            variant,
            cycle,
            backend,
            out,
        } => trace(
            &design,
            &proc_args,
            variant,
            cycle.as_deref(),
            backend,
            &out,
        ),
        Command::Uf { km, dn_km, json } => uf_cmd(km, dn_km, json),
        Command::Cell {
            design,
            c_rate,
            charge,
            json,
        } => cell_cmd(&design, c_rate, charge, json),
        Command::Cycles { dir } => list_cycles(&dir),
        Command::Aging {
            c_rate,
            temp_c,
            c_nom,
            t_nom_c,
            capacity_ah,
            eol_pct,
        } => aging_cmd(c_rate, temp_c, c_nom, t_nom_c, capacity_ah, eol_pct),
        Command::GenMaps { out, cell_data } => {
            report::ensure_dir(&out)?;
            let fit = mapgen::write_all(&out, &cell_data)?;
            println!("wrote maps to {}", out.display());
            println!(
                "cell table against {}: model minus measured terminal voltage",
                cell_data.display()
            );
            print!("{}", hevsweep::cellfit::residual_table(&fit.residuals));
            let (measured, model) = fit.profile_loss_wh;
            println!(
                "energy lost in the cell over the held-out current profile: {measured:.4} Wh measured, {model:.4} Wh in the model ({:+.1} %)",
                100.0 * (model / measured - 1.0)
            );
            Ok(())
        }
    }
}

/// The cycles a command runs: those given, else the design's own.
fn cycles_for(design: &Design, given: &[PathBuf]) -> Result<Vec<Cycle>> {
    if given.is_empty() {
        let Some(own) = &design.cycle else {
            bail!(
                "{}: the design names no cycle: give one with --cycle FILE",
                design.path.display()
            );
        };
        return Ok(vec![Cycle::load(own)?]);
    }
    given.iter().map(|p| Ok(Cycle::load(p)?)).collect()
}

/// The path a command simulates on (one per command, so the size of the GPU variant is no
/// concern).
#[allow(clippy::large_enum_variant)]
enum Engine {
    Cpu,
    Gpu(Gpu, OnFailure),
}

fn gpu_config(chunk_steps: Option<u32>) -> GpuConfig {
    GpuConfig {
        chunk_steps,
        ..GpuConfig::default()
    }
}

fn cpu_line() -> String {
    format!(
        "cpu (f64 reference path, {} threads)",
        rayon::current_num_threads()
    )
}

/// Picks the path and says on stderr which (auto: a hardware GPU when there is one, else the
/// CPU path; gpu: any adapter, software ones included, or an error).
fn choose_backend(b: Backend, config: GpuConfig) -> Result<Engine> {
    match b {
        Backend::Cpu => Ok(Engine::Cpu),
        Backend::Gpu => {
            let g = Gpu::open_any(config).context("--backend gpu")?;
            eprintln!("backend: gpu on {}", g.adapter.describe());
            Ok(Engine::Gpu(g, OnFailure::Error))
        }
        Backend::Auto => match Gpu::open(Want::Hardware, config) {
            Ok(Some(g)) => {
                eprintln!(
                    "backend: gpu on {} (auto: a failed batch reruns on the CPU path)",
                    g.adapter.describe()
                );
                Ok(Engine::Gpu(g, OnFailure::Cpu))
            }
            Ok(None) => {
                let soft: Vec<String> = gpu::list_adapters().iter().map(|a| a.describe()).collect();
                let why = if soft.is_empty() {
                    "no GPU adapter found".to_string()
                } else {
                    format!(
                        "no hardware GPU; software adapters ({}) only with --backend gpu",
                        soft.join(", ")
                    )
                };
                eprintln!("backend: {} (auto: {why})", cpu_line());
                Ok(Engine::Cpu)
            }
            Err(e) => {
                eprintln!("warning: {e}");
                eprintln!("backend: {} (auto: the GPU failed to open)", cpu_line());
                Ok(Engine::Cpu)
            }
        },
    }
}

/// Loads a design and applies the command's procedure flags.
fn load_design(path: &Path, pa: &ProcArgs) -> Result<Design> {
    let mut design = Design::load(path)?;
    if let Some(k) = pa.procedure {
        design.settings.procedure.kind = k;
    }
    if let Some(d) = pa.dn_km {
        design.settings.procedure.dn_km = d;
    }
    design
        .settings
        .check(&design.base)
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    Ok(design)
}

fn wltp(design: &Design) -> bool {
    design.settings.procedure.kind == Kind::Wltp
}

/// The segment simulator of a chosen path (a study's `Simulate`).
fn simulator<'a>(
    engine: &'a Engine,
    pt: &'a hevsweep::design::Powertrain,
) -> impl FnMut(&[Params], &Cycle) -> hevsweep::error::Result<Vec<cpu::RunEnd>> + 'a {
    move |ps: &[Params], c: &Cycle| match engine {
        Engine::Cpu => Ok(cpu::run_batch(pt, ps, c)),
        Engine::Gpu(g, on_failure) => Ok(g.run(pt, ps, c, false, *on_failure)?.ends),
    }
}

fn run(
    design_path: &Path,
    pa: &ProcArgs,
    cycle_paths: &[PathBuf],
    backend: Backend,
    config: GpuConfig,
    limit: Option<usize>,
    out: &Path,
) -> Result<()> {
    let mut design = load_design(design_path, pa)?;
    if limit == Some(0) {
        bail!("--limit must be >= 1");
    }
    if design.sweep.is_some() {
        // Every variant the design defines is its sweep: run it as a study.
        eprintln!(
            "{}: the design has a [sweep]: running it as `hevsweep sweep` would",
            design_path.display()
        );
        let mut opts = study::StudyOptions::new(out);
        opts.limit = limit;
        return sweep_cmd(design_path, pa, cycle_paths, &[], backend, config, opts);
    }
    if let Some(n) = limit {
        design.variants.truncate(n);
    }
    let cycles = cycles_for(&design, cycle_paths)?;
    let engine = choose_backend(backend, config)?;
    report::ensure_dir(out)?;
    let t0 = std::time::Instant::now();
    if wltp(&design) {
        if cycles.len() != 1 {
            bail!(
                "--procedure wltp repeats one cycle, {} were given",
                cycles.len()
            );
        }
        let mut sim = simulator(&engine, &design.powertrain);
        let rows = study::design_rows(&design, &cycles[0], &mut sim)?;
        let wall = t0.elapsed().as_secs_f64();
        let path = out.join("results.csv");
        study::write_rows(&path, &design, &rows)?;
        print_wltp_summary(&design, &cycles[0], &rows, wall);
        println!("wrote {}", path.display());
        return Ok(());
    }
    let mut rows: Vec<Outcome> = Vec::new();
    for c in &cycles {
        match &engine {
            Engine::Cpu => rows.extend(hevsweep::simulate_cpu(&design, c)),
            Engine::Gpu(g, on_failure) => {
                rows.extend(hevsweep::simulate_gpu(g, &design, c, *on_failure)?)
            }
        }
    }
    let wall = t0.elapsed().as_secs_f64();
    let path = out.join("results.csv");
    report::write_csv(&path, &rows)?;
    print_summary(&design, &rows, wall);
    println!("wrote {}", path.display());
    Ok(())
}

/// `hevsweep sweep`: the study runner of `hevsweep::study` on the chosen path.
fn sweep_cmd(
    design_path: &Path,
    pa: &ProcArgs,
    cycle_paths: &[PathBuf],
    weights: &[f64],
    backend: Backend,
    config: GpuConfig,
    mut opts: study::StudyOptions,
) -> Result<()> {
    let design = load_design(design_path, pa)?;
    let cycles = study::study_cycles(&design, cycle_paths, weights)?;
    let engine = choose_backend(backend, config)?;
    match &engine {
        Engine::Cpu => {
            opts.backend = "cpu".into();
            opts.adapter = cpu_line();
        }
        Engine::Gpu(g, _) => {
            opts.backend = "gpu".into();
            opts.adapter = g.adapter.describe();
        }
    }
    let pt = design.powertrain.clone();
    let mut sim = simulator(&engine, &pt);
    let r = study::run_study(&design, &cycles, &opts, &mut sim)?;
    print!("{}", r.text);
    Ok(())
}

/// Variant `i` of a design (its list or its sweep), its parameters checked.
fn checked_variant(
    set: &hevsweep::sweep::VariantSet,
    i: usize,
    design_path: &Path,
) -> Result<hevsweep::design::Variant> {
    let params = set.params(i);
    params
        .validate()
        .map_err(|e| anyhow::anyhow!("{}: variant {i}: {e}", design_path.display()))?;
    Ok(hevsweep::design::Variant {
        name: set.name(i),
        params,
    })
}

/// Which variants `validate` runs.
struct Selection {
    limit: Option<usize>,
    random: Option<usize>,
    seed: u64,
}

fn validate_cmd(
    design_path: &Path,
    pa: &ProcArgs,
    cycle_paths: &[PathBuf],
    sel: Selection,
    repeat: usize,
    config: GpuConfig,
    decisions: bool,
) -> Result<()> {
    if repeat == 0 {
        bail!("--repeat must be at least 1");
    }
    let design = load_design(design_path, pa)?;
    let cycles: Vec<Cycle> = cycles_for(&design, cycle_paths)?
        .into_iter()
        .map(|c| if repeat > 1 { c.repeat(repeat) } else { c })
        .collect();
    let vars: Vec<hevsweep::design::Variant> = match sel.random {
        Some(n) => {
            let mut v = gpu::sample::random_variants(&design.base, n, sel.seed);
            v.truncate(sel.limit.unwrap_or(n));
            v
        }
        None => {
            // The design's variants: its list, or its sweep by variant index (constraints are a
            // study's choice of what to run; every variant is valid to compare).
            let set = hevsweep::sweep::VariantSet::from_design(&design)?;
            let n = sel.limit.unwrap_or(set.len()).min(set.len());
            (0..n)
                .map(|i| checked_variant(&set, i, design_path))
                .collect::<Result<Vec<_>>>()?
        }
    };
    if vars.is_empty() {
        bail!("no variants to validate");
    }
    let g = Gpu::open_any(config).context("validate")?;
    println!("adapter: {}", g.adapter.describe());
    println!(
        "cpu: {}; gpu: f32 kernels, chunk steps {}",
        cpu_line(),
        config
            .chunk_steps
            .map(|k| k.to_string())
            .unwrap_or_else(|| "adaptive".into())
    );
    if wltp(&design) {
        return validate_wltp(&design, &vars, &cycles, g);
    }
    let mut failed = Vec::new();
    for c in &cycles {
        let (r, t) = gpu::validate::validate(&g, &design.powertrain, &vars, c, decisions)?;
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
    if !failed.is_empty() {
        bail!("over tolerance:\n  {}", failed.join("\n  "));
    }
    println!("\nall columns within tolerance");
    Ok(())
}

fn devices() -> Result<()> {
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

/// The options of `hevsweep bench`.
#[derive(clap::Args)]
struct BenchArgs {
    #[arg(default_value = "designs/renegade_4xe.toml")]
    design: PathBuf,
    /// Drive cycle CSV; without it, the design's own cycle.
    #[arg(long)]
    cycle: Option<PathBuf>,
    /// Variants per case (repeatable or comma-separated): seeded random variants around the
    /// base design spanning the sweep axes.
    #[arg(long, value_delimiter = ',', default_values_t = [100usize, 1000])]
    variants: Vec<usize>,
    /// The cycle driven N times back to back (repeatable or comma-separated).
    #[arg(long = "cycle-repeat", value_delimiter = ',', default_values_t = [1usize])]
    cycle_repeat: Vec<usize>,
    /// Splits per gear of the candidate grid (repeatable or comma-separated; default: the
    /// design's).
    #[arg(long = "n-split", value_delimiter = ',')]
    n_split: Vec<usize>,
    /// Timed runs per backend and case; the median is reported.
    #[arg(long, default_value_t = 3)]
    runs: usize,
    /// The CPU path runs at most this many of a case's variants (its rate does not depend
    /// on the batch size; its rows say how many it ran).
    #[arg(long = "cpu-max", default_value_t = 1000)]
    cpu_max: usize,
    /// Skip the CPU path.
    #[arg(long)]
    no_cpu: bool,
    /// Skip the GPU path.
    #[arg(long)]
    no_gpu: bool,
    /// One JSON object per line per backend and case, instead of the table.
    #[arg(long)]
    json: bool,
    /// GPU path: steps per dispatch (default: adaptive).
    #[arg(long = "chunk-steps")]
    chunk_steps: Option<u32>,
    /// GPU path: invocations per workgroup.
    #[arg(long = "workgroup-size", default_value_t = GpuConfig::default().workgroup_size)]
    workgroup_size: u32,
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

fn bench(a: BenchArgs) -> Result<()> {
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
    let design = Design::load(&a.design)?;
    let given: Vec<PathBuf> = a.cycle.iter().cloned().collect();
    let base_cycle = cycles_for(&design, &given)?.remove(0);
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
    if cpu_max > 0 {
        eprintln!("cpu: {cpu_adapter}");
    }
    let splits = if a.n_split.is_empty() {
        vec![design.powertrain.n_split]
    } else {
        a.n_split.clone()
    };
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
                if cpu_max > 0 {
                    case_rows.push(case.cpu(n.min(cpu_max), &cpu_adapter));
                }
                if let Some(g) = &gpu {
                    let mut r = case.gpu(g, setup_s)?;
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
                        "case: {} ({} steps), {} gears x {} splits, {} variants",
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
    if !a.json {
        print!("{}", bench::table(&rows));
        println!(
            "(wall_s: median of {} run(s), setup excluded; the CPU path runs at most {} variants per case)",
            a.runs, cpu_max
        );
    }
    Ok(())
}

fn print_summary(design: &Design, rows: &[Outcome], wall_s: f64) {
    println!(
        "{}: {} variant(s) x {} cycle run(s) in {:.2} s",
        design.name,
        design.variants.len(),
        rows.len() / design.variants.len().max(1),
        wall_s
    );
    println!(
        "{:<16} {:<14} {:>9} {:>10} {:>9} {:>8} {:>11} {:>8} {:>6}",
        "variant",
        "cycle",
        "fuel_L/100",
        "elec_kWh",
        "dSoC",
        "pack_kWh",
        "cycles_EOL",
        "peak_C",
        "unmet"
    );
    for r in rows.iter().take(20) {
        println!(
            "{:<16} {:<14} {:>9.2} {:>10.3} {:>9.4} {:>8.2} {:>11.0} {:>8.2} {:>6}",
            r.name,
            r.cycle,
            r.fuel_l_per_100km,
            r.elec_kwh,
            r.delta_soc,
            r.pack_kwh,
            r.cycles_to_eol,
            r.peak_c_rate,
            r.unmet_steps
        );
    }
    if rows.len() > 20 {
        println!("... {} more rows in results.csv", rows.len() - 20);
    }
    let unmet: u32 = rows.iter().map(|r| r.unmet_steps).sum();
    if unmet > 0 {
        println!("note: {unmet} step(s) could not follow the trace (unmet_steps column)");
    }
}

fn trace(
    design_path: &Path,
    pa: &ProcArgs,
    variant: usize,
    cycle_path: Option<&Path>,
    backend: Backend,
    out: &Path,
) -> Result<()> {
    let design = load_design(design_path, pa)?;
    let given: Vec<PathBuf> = cycle_path
        .map(|p| vec![p.to_path_buf()])
        .unwrap_or_default();
    let cycle = cycles_for(&design, &given)?.remove(0);
    let set = hevsweep::sweep::VariantSet::from_design(&design)?;
    if variant >= set.len() {
        bail!(
            "--variant {variant}: {} has {} variant(s) (0 to {})",
            design_path.display(),
            set.len(),
            set.len().saturating_sub(1)
        );
    }
    let mut v = checked_variant(&set, variant, design_path)?;
    let engine = choose_backend(backend, GpuConfig::default())?;
    let mut cycle = cycle;
    if wltp(&design) {
        // The CD test, whole: the procedure run for this variant gives the calibrated s and the
        // cycles driven; the trace drives them back to back from soc_max.
        let mut sim = simulator(&engine, &design.powertrain);
        let run =
            procedure::run(&[v.params], &cycle, &design.settings.procedure, &mut sim)?.remove(0);
        let n = run.cycles_driven().max(1) as usize;
        v.params = run.params;
        v.params.soc_initial = v.params.soc_max;
        eprintln!(
            "trace: the charge-depleting test, {n} cycle(s) from SoC {} with s = {:.4} (calibrated charge-sustaining at SoC {})",
            v.params.soc_max, v.params.s, design.settings.procedure.soc_cs
        );
        cycle = cycle.repeat(n);
    }
    let (steps, end) = match engine {
        Engine::Cpu => cpu::trace_variant(&design.powertrain, &v.params, &cycle),
        Engine::Gpu(g, on_failure) => {
            let run = g.run(&design.powertrain, &[v.params], &cycle, true, on_failure)?;
            let decisions = run.decisions.unwrap_or_default();
            cpu::replay_variant(&design.powertrain, &v.params, &cycle, &decisions)
                .map_err(|e| anyhow::anyhow!("replaying the GPU's decisions: {e}"))?
        }
    };
    let rows: Vec<TraceRow> = steps.iter().map(TraceRow::new).collect();
    report::write_csv(out, &rows).with_context(|| format!("trace of variant {variant}"))?;
    let o = hevsweep::results::outcome(
        variant,
        &v.name,
        &cycle.name,
        cycle.distance_m(),
        &design.powertrain,
        &v.params,
        &end,
    );
    println!(
        "{} on {}: {} steps, fuel {:.1} g ({:.2} L/100 km), SoC {:.4} -> {:.4}, unmet {}",
        v.name,
        cycle.name,
        rows.len(),
        o.fuel_g,
        o.fuel_l_per_100km,
        o.soc_initial,
        o.soc_final,
        o.unmet_steps
    );
    println!("wrote {}", out.display());
    Ok(())
}

fn list_cycles(dir: &Path) -> Result<()> {
    let list = cycle::load_dir(dir)?;
    if list.is_empty() {
        bail!("{}: no .csv cycles found", dir.display());
    }
    println!(
        "{:<16} {:>10} {:>13} {:>15}",
        "cycle", "duration_s", "distance_km", "max_speed_kmh"
    );
    for c in &list {
        println!(
            "{:<16} {:>10.0} {:>13.3} {:>15.1}",
            c.name,
            c.duration_s(),
            c.distance_m() / 1000.0,
            c.max_speed_mps() * 3.6
        );
    }
    Ok(())
}

fn aging_cmd(c: f64, temp_c: f64, c_nom: f64, t_nom_c: f64, q_ah: f64, eol: f64) -> Result<()> {
    for (name, v) in [
        ("--c-rate", c),
        ("--c-nom", c_nom),
        ("--capacity-ah", q_ah),
        ("--eol-pct", eol),
    ] {
        if !(v.is_finite() && v > 0.0) {
            bail!("{name} must be a number > 0, got {v}");
        }
    }
    for (name, v) in [("--temp-c", temp_c), ("--t-nom-c", t_nom_c)] {
        if !(v.is_finite() && v > -73.0 && v < 126.0) {
            bail!("{name} must be between -73 and 126 °C, got {v}");
        }
    }
    if eol >= 100.0 {
        bail!("--eol-pct must be below 100, got {eol}");
    }
    let t = temp_c + KELVIN_OFFSET;
    let tn = t_nom_c + KELVIN_OFFSET;
    let gamma = aging::gamma_ah(c, t, eol);
    let sigma = aging::severity(c, t, c_nom, tn);
    println!(
        "cell at {c} C, {temp_c} °C (Wang et al. 2011 Ah-throughput law, EOL at {eol} % loss)"
    );
    println!("  B(c)                      {:.1}", aging::b_factor(c));
    println!("  Gamma (Ah to EOL)         {gamma:.1} Ah");
    println!("  severity sigma            {sigma:.4}   (nominal {c_nom} C, {t_nom_c} °C)");
    println!(
        "  equivalent full cycles    {:.0}   (throughput counted in both directions: one cycle moves 2 x {q_ah} Ah)",
        gamma / (2.0 * q_ah)
    );
    Ok(())
}

/// Steps between the rows `cell` prints (the JSON holds every step).
const CELL_PRINT_EVERY: usize = 60;

fn cell_cmd(path: &Path, c_rate: f64, charge: bool, json: bool) -> Result<()> {
    if !(c_rate.is_finite() && c_rate > 0.0) {
        bail!("--c-rate must be a number > 0, got {c_rate}");
    }
    let design = Design::load(path)?;
    let p = design.variants[0].params;
    let run = battery::constant_current_run(
        &design.powertrain.cell,
        p.cell_capacity_ah,
        p.cell_v_min,
        p.cell_v_max,
        c_rate,
        charge,
        1.0,
    );
    if json {
        println!(
            "{}",
            serde_json::json!({
                "c_rate": c_rate,
                "current_a": run.current_a,
                "soc": run.soc,
                "voltage_v": run.voltage_v,
                "ah": run.ah,
                "total_ah": run.total_ah,
                "stop_reason": run.stop_reason.label(),
            })
        );
        return Ok(());
    }
    println!(
        "{}: one cell ({} Ah), {} at {c_rate} C = {:.4} A from rest, 1 s steps, window {} to {} V (every {CELL_PRINT_EVERY} s and the last step)",
        design.name,
        p.cell_capacity_ah,
        if charge { "charge" } else { "discharge" },
        run.current_a.abs(),
        p.cell_v_min,
        p.cell_v_max
    );
    println!("{:>7} {:>8} {:>11} {:>8}", "t_s", "soc", "voltage_v", "ah");
    let n = run.soc.len();
    for k in (0..n).filter(|k| k % CELL_PRINT_EVERY == 0 || k + 1 == n) {
        println!(
            "{:>7} {:>8.4} {:>11.4} {:>8.4}",
            k, run.soc[k], run.voltage_v[k], run.ah[k]
        );
    }
    println!(
        "stopped: {} after {n} steps, {:.4} Ah",
        run.stop_reason.label(),
        run.total_ah
    );
    Ok(())
}

fn uf_cmd(km: f64, dn_km: f64, json: bool) -> Result<()> {
    if !(km.is_finite() && km >= 0.0) {
        bail!("--km must be a distance >= 0, got {km}");
    }
    if !(dn_km.is_finite() && dn_km > 0.0) {
        bail!("--dn-km must be > 0, got {dn_km}");
    }
    let uf = procedure::utility_factor(km, dn_km);
    if json {
        println!(
            "{}",
            serde_json::json!({ "km": km, "dn_km": dn_km, "uf": uf })
        );
    } else {
        println!("UF({km} km, d_n = {dn_km} km) = {uf:.6}");
    }
    Ok(())
}

fn print_wltp_summary(
    design: &Design,
    cycle: &Cycle,
    rows: &[(Outcome, study::Extra)],
    wall_s: f64,
) {
    let p = &design.settings.procedure;
    println!(
        "{}: {} variant(s), WLTP procedure on {} (CS level {}, d_n {} km) in {:.2} s",
        design.name,
        rows.len(),
        cycle.name,
        p.soc_cs,
        p.dn_km,
        wall_s
    );
    println!(
        "{:<16} {:>7} {:>8} {:>8} {:>5} {:>7} {:>9} {:>9} {:>9} {:>9} {:>8} {:>6}",
        "variant",
        "s_cs",
        "AER_km",
        "EAER_km",
        "n_CD",
        "UF_CD",
        "FC_CS_L",
        "FC_w_L",
        "CO2_w_g",
        "EC_w_kWh",
        "years",
        "unmet"
    );
    for (o, x) in rows.iter().take(20) {
        let Some(f) = &x.wltp else { continue };
        println!(
            "{:<16} {:>7.3} {:>8.1} {:>8.1} {:>5} {:>7.3} {:>9.2} {:>9.2} {:>9.1} {:>9.2} {:>8} {:>6}",
            o.name,
            o.s,
            f.aer_km,
            f.eaer_km,
            format!("{}{}", f.n_cd_cycles, if f.cd_capped { "+" } else { "" }),
            f.uf_cd,
            f.fc_cs_l_per_100km,
            f.fc_weighted_l_per_100km,
            f.co2_weighted_g_per_km,
            f.ec_weighted_kwh_per_100km,
            f.years_to_eol
                .map(|y| format!("{y:.1}"))
                .unwrap_or_else(|| "-".into()),
            o.unmet_steps
        );
    }
    if rows.len() > 20 {
        println!("... {} more rows in results.csv", rows.len() - 20);
    }
    let capped = rows
        .iter()
        .filter(|(_, x)| x.wltp.is_some_and(|f| f.cd_capped))
        .count();
    if capped > 0 {
        println!(
            "note: {capped} variant(s) reached procedure.max_cd_cycles ({}) without a confirmation cycle (n_CD marked +, cd_capped column)",
            p.max_cd_cycles
        );
    }
    let uncal = rows
        .iter()
        .filter(|(_, x)| x.calibrated == Some(false))
        .count();
    if uncal > 0 {
        println!("note: {uncal} variant(s) failed the charge-sustaining calibration of s (calibrated column)");
    }
}

/// `validate --procedure wltp`: the procedure on both paths, its figures compared.
fn validate_wltp(
    design: &Design,
    vars: &[hevsweep::design::Variant],
    cycles: &[Cycle],
    g: Gpu,
) -> Result<()> {
    let params: Vec<Params> = vars.iter().map(|v| v.params).collect();
    let pt = &design.powertrain;
    let cpu_engine = Engine::Cpu;
    let gpu_engine = Engine::Gpu(g, OnFailure::Error);
    let mut failed = Vec::new();
    for c in cycles {
        let mut figures = Vec::new();
        let mut times = Vec::new();
        for engine in [&cpu_engine, &gpu_engine] {
            let t0 = std::time::Instant::now();
            let mut sim = simulator(engine, pt);
            let runs = procedure::run(&params, c, &design.settings.procedure, &mut sim)?;
            let d = c.distance_m();
            figures.push(
                runs.iter()
                    .map(|r| procedure::figures(pt, r, &design.settings, design.s_price, d))
                    .collect::<Vec<_>>(),
            );
            times.push(t0.elapsed().as_secs_f64());
        }
        let (table, f) = procedure::compare(&figures[0], &figures[1]);
        println!("\n{}", c.name);
        print!("{table}");
        println!("time: cpu {:.2} s, gpu {:.2} s", times[0], times[1]);
        failed.extend(f.into_iter().map(|x| format!("{}: {x}", c.name)));
    }
    if !failed.is_empty() {
        bail!("over tolerance:\n  {}", failed.join("\n  "));
    }
    println!("\nall columns within tolerance");
    Ok(())
}
