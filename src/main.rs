//! The hevsweep command line: parse arguments, call the library, print.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};

use hevsweep::cycle::{self, Cycle};
use hevsweep::design::Design;
use hevsweep::dp::{self, Controller, ControllerSettings};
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
    /// The energy manager: ecms (default, or the design's [controller] kind), dp (dynamic
    /// programming over the SoC, charge-sustaining, CPU path; docs/MODEL.md), or both (sweep: the
    /// ECMS rows with the DP's fuel_dp_g and dp_gap_pct beside them).
    #[arg(long, value_enum)]
    controller: Option<Controller>,
    /// DP: SoC grid points over [soc_min, soc_max] (default: the design's controller.soc_points).
    #[arg(long = "soc-points")]
    soc_points: Option<usize>,
    /// DP: the SoC grid's range "MIN,MAX" (default: the design's controller.soc_grid_min and
    /// soc_grid_max, or the variant's SoC window).
    #[arg(
        long = "soc-grid",
        value_delimiter = ',',
        allow_negative_numbers = true
    )]
    soc_grid: Vec<f64>,
    /// DP: the terminal condition SoC_end >= T (default: the design's controller.soc_target, or
    /// the initial SoC: charge-sustaining).
    #[arg(long = "soc-target", allow_negative_numbers = true)]
    soc_target: Option<f64>,
}

/// The options of a study (`sweep`, and `run` on a design with a `[sweep]`).
#[derive(clap::Args, Clone, Debug, Default)]
struct StudyArgs {
    /// Weight of each --cycle, as a share of distance (one per --cycle, or none: equal).
    #[arg(long = "weight", allow_negative_numbers = true)]
    weights: Vec<f64>,
    /// Run only shard K of N: "K/N" (0-based), "env" or "env/N" (K from SLURM_ARRAY_TASK_ID
    /// or JOB_COMPLETION_INDEX, N from SLURM_ARRAY_TASK_COUNT or HEVSWEEP_SHARD_COUNT).
    #[arg(long)]
    shard: Option<String>,
    /// Continue an interrupted run in --out from its completed batches (a finished run of the
    /// same study is left as it is).
    #[arg(long)]
    resume: bool,
    /// Replace the outputs of a finished run in --out, or discard an unfinished one.
    #[arg(long)]
    force: bool,
    /// Variants per batch: the unit of resume (default 512).
    #[arg(long = "batch-size")]
    batch_size: Option<usize>,
    /// Variants per simulator call (default: the batch size on the CPU path; on the GPU path as
    /// many as the device's limits allow, at most 65536).
    #[arg(long = "device-batch")]
    device_batch: Option<usize>,
    /// Pareto objectives, e.g. "fuel_corr_g:min,cycles_to_eol:max" (overrides the design's).
    #[arg(long, value_delimiter = ',')]
    objectives: Vec<String>,
    /// No progress output.
    #[arg(long)]
    quiet: bool,
}

impl StudyArgs {
    /// The study flags given that only a study takes (`run` on a design without a [sweep]
    /// refuses them).
    fn study_only(&self) -> Vec<&'static str> {
        let mut v = Vec::new();
        if !self.weights.is_empty() {
            v.push("--weight");
        }
        if self.shard.is_some() {
            v.push("--shard");
        }
        if self.resume {
            v.push("--resume");
        }
        if self.batch_size.is_some() {
            v.push("--batch-size");
        }
        if self.device_batch.is_some() {
            v.push("--device-batch");
        }
        if !self.objectives.is_empty() {
            v.push("--objectives");
        }
        v
    }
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
        /// A design with a [sweep] runs as `sweep` does and takes its flags.
        #[command(flatten)]
        study: StudyArgs,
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
        /// No progress output.
        #[arg(long)]
        quiet: bool,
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
        #[arg(long, value_enum, default_value = "auto")]
        backend: Backend,
        /// GPU path: steps per dispatch (default: adaptive, about 50 ms per dispatch).
        #[arg(long = "chunk-steps")]
        chunk_steps: Option<u32>,
        /// Only the first N variants (a preview).
        #[arg(long)]
        limit: Option<usize>,
        #[command(flatten)]
        study: StudyArgs,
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
        /// Write into a folder that is not empty (replacing its outputs).
        #[arg(long)]
        force: bool,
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
        #[arg(long = "c-rate", allow_negative_numbers = true)]
        c_rate: f64,
        #[arg(long = "temp-c", allow_negative_numbers = true)]
        temp_c: f64,
        /// Nominal C-rate of the severity factor.
        #[arg(long = "c-nom", default_value_t = 1.0)]
        c_nom: f64,
        /// Nominal temperature of the severity factor (°C).
        #[arg(
            long = "t-nom-c",
            default_value_t = 25.0,
            allow_negative_numbers = true
        )]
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
    /// Lists every key a design file takes: its unit, whether it can be swept (a [sweep.axes]
    /// axis or a [[variants]] entry) and its meaning.
    Keys {
        /// One JSON array of objects: key, unit (null for text and paths), sweepable, meaning.
        #[arg(long)]
        json: bool,
    },
    /// Regenerates the shipped maps: engine and machine from their physical models, the cell
    /// table fitted to the measured cell data; prints the residuals of the cell fit.
    GenMaps {
        #[arg(long, default_value = "designs/maps")]
        out: PathBuf,
        /// Overwrite map files that are already there.
        #[arg(long)]
        force: bool,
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
    size_thread_pool();
    match dispatch(cli.command) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// The CPU path's threads: RAYON_NUM_THREADS when set (rayon reads it), else a Slurm task's
/// SLURM_CPUS_PER_TASK, else the CPUs of the affinity mask (rayon's default); never more than the
/// affinity mask holds.
fn size_thread_pool() {
    if std::env::var_os("RAYON_NUM_THREADS").is_some() {
        return;
    }
    let Some(n) = std::env::var("SLURM_CPUS_PER_TASK")
        .ok()
        .and_then(|v| v.trim().parse::<usize>().ok())
        .filter(|&n| n >= 1)
    else {
        return;
    };
    let avail = std::thread::available_parallelism().map_or(n, |a| a.get());
    let _ = rayon::ThreadPoolBuilder::new()
        .num_threads(n.min(avail))
        .build_global();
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
            study,
        } => run(
            &design,
            &proc_args,
            &cycles,
            backend,
            gpu_config(chunk_steps),
            limit,
            &out,
            &study,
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
            quiet,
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
            ValidateFlags {
                decisions: !no_decisions,
                quiet,
            },
        ),
        Command::Devices => devices(),
        Command::Bench(args) => bench(args),
        Command::Sweep {
            design,
            proc_args,
            cycles,
            backend,
            chunk_steps,
            limit,
            study,
            out,
        } => sweep_cmd(
            &design,
            &proc_args,
            &cycles,
            backend,
            gpu_config(chunk_steps),
            limit,
            &study,
            &out,
        ),
        Command::Merge { dirs, out, force } => {
            let r = study::merge_into(&dirs, &out, force)?;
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
        Command::GenMaps {
            out,
            force,
            cell_data,
        } => gen_maps(&out, force, &cell_data),
        Command::Keys { json } => {
            let keys = hevsweep::keys::all();
            if json {
                println!("{}", serde_json::to_string_pretty(&keys)?);
            } else {
                print!("{}", hevsweep::keys::table(&keys));
            }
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
        return Ok(vec![design.load_cycle("cycle", own)?]);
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
    if let Some(c) = pa.controller {
        design.controller.kind = c;
    }
    if let Some(n) = pa.soc_points {
        if !(3..=100_001).contains(&n) {
            bail!("--soc-points must be from 3 to 100001, got {n}");
        }
        design.controller.dp.soc_points = n;
    }
    if !pa.soc_grid.is_empty() && pa.soc_grid.len() != 2 {
        bail!(
            "--soc-grid takes MIN,MAX, got {} value(s)",
            pa.soc_grid.len()
        );
    }
    if let [a, b] = pa.soc_grid[..] {
        if !(0.0 <= a && a < b && b <= 1.0) {
            bail!("--soc-grid must be MIN,MAX with 0 <= MIN < MAX <= 1, got {a},{b}");
        }
        design.controller.dp.soc_range = Some((a, b));
    }
    if let Some(t) = pa.soc_target {
        if !(0.0..=1.0).contains(&t) {
            bail!("--soc-target must be a SoC in [0, 1], got {t}");
        }
        design.controller.dp.soc_target = Some(t);
    }
    if dp(&design)
        && hevsweep::sweep::SweepSpec::from_design(&design)?.is_some_and(|s| s.calibrate.is_some())
    {
        bail!(
            "{}: [sweep.calibrate] calibrates the ECMS's s; the DP controller has no s to calibrate",
            path.display()
        );
    }
    if dp(&design) && wltp(&design) {
        bail!(
            "{}: the DP controller is charge-sustaining only; the WLTP procedure's charge-depleting \
             test needs the ECMS (--controller ecms)",
            path.display()
        );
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

fn dp(design: &Design) -> bool {
    design.controller.kind == Controller::Dp
}

/// The DP's states per step of the base variant (grid points x engine layers): its backward pass
/// evaluates every candidate at each, so a DP bench row counts its candidate evaluations so.
fn dp_points(design: &Design) -> f64 {
    (design.controller.dp.soc_points.max(3) * dp::layers(&design.base)) as f64
}

/// `--controller both` is a study's comparison (its rows gain the DP's columns).
fn not_both(design: &Design, cmd: &str) -> Result<()> {
    if design.controller.kind == Controller::Both {
        bail!(
            "{cmd}: --controller both compares the two in a study's results.csv (hevsweep sweep); \
             use --controller ecms or dp here"
        );
    }
    Ok(())
}

/// The path of a design's runs. Both controllers run on either path: the DP's GPU path is
/// shaders/dp_step.wgsl (`Gpu::run_dp`).
fn backend_for(design: &Design, b: Backend, config: GpuConfig) -> Result<Engine> {
    let engine = choose_backend(b, config)?;
    if dp(design) || design.controller.kind == Controller::Both {
        if let Engine::Gpu(..) = engine {
            eprintln!("backend: the DP runs on the GPU path (shaders/dp_step.wgsl)");
        }
    }
    Ok(engine)
}

/// The segment simulator of a chosen path and controller (a study's `Simulate`).
fn simulator<'a>(
    engine: &'a Engine,
    pt: &'a hevsweep::design::Powertrain,
    ctl: &'a ControllerSettings,
) -> impl FnMut(&[Params], &Cycle) -> hevsweep::error::Result<Vec<cpu::RunEnd>> + 'a {
    move |ps: &[Params], c: &Cycle| match (engine, ctl.kind) {
        (Engine::Cpu, Controller::Dp) => Ok(dp::run_batch(pt, ps, c, &ctl.dp)),
        // Both: the ECMS here; the study runs the DP beside it.
        (Engine::Cpu, Controller::Ecms | Controller::Both) => Ok(cpu::run_batch(pt, ps, c)),
        (Engine::Gpu(g, on_failure), Controller::Dp) => {
            Ok(g.run_dp(pt, ps, c, &ctl.dp, false, *on_failure)?.ends)
        }
        (Engine::Gpu(g, on_failure), Controller::Ecms | Controller::Both) => {
            Ok(g.run(pt, ps, c, false, *on_failure)?.ends)
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn run(
    design_path: &Path,
    pa: &ProcArgs,
    cycle_paths: &[PathBuf],
    backend: Backend,
    config: GpuConfig,
    limit: Option<usize>,
    out: &Path,
    study_args: &StudyArgs,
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
        return sweep_cmd(
            design_path,
            pa,
            cycle_paths,
            backend,
            config,
            limit,
            study_args,
            out,
        );
    }
    let only = study_args.study_only();
    if !only.is_empty() {
        bail!(
            "{}: {} appl{} to a study (a design with a [sweep]); this design has none",
            design_path.display(),
            only.join(", "),
            if only.len() == 1 { "ies" } else { "y" }
        );
    }
    if let Some(n) = limit {
        design.variants.truncate(n);
    }
    not_both(&design, "run")?;
    let cycles = cycles_for(&design, cycle_paths)?;
    let engine = backend_for(&design, backend, config)?;
    let _lock = hevsweep::outdir::open(out)?;
    let t0 = std::time::Instant::now();
    if wltp(&design) {
        if cycles.len() != 1 {
            bail!(
                "--procedure wltp repeats one cycle, {} were given",
                cycles.len()
            );
        }
        let mut sim = simulator(&engine, &design.powertrain, &design.controller);
        let rows = study::design_rows(&design, &cycles[0], &mut sim)?;
        let wall = t0.elapsed().as_secs_f64();
        let path = out.join("results.csv");
        study::write_rows(&path, &design, &rows)?;
        print_wltp_summary(&design, &cycles[0], &rows, wall);
        println!("wrote {}", path.display());
        return Ok(());
    }
    // Every variant over each cycle on the chosen path and controller (the study's simulator).
    let params: Vec<Params> = design.variants.iter().map(|v| v.params).collect();
    let mut sim = simulator(&engine, &design.powertrain, &design.controller);
    let mut rows: Vec<Outcome> = Vec::new();
    for c in &cycles {
        let ends = sim(&params, c)?;
        rows.extend(gpu::validate::outcomes(
            &design.powertrain,
            &design.variants,
            c,
            &ends,
        ));
    }
    let wall = t0.elapsed().as_secs_f64();
    let path = out.join("results.csv");
    report::write_csv(&path, &rows)?;
    print_summary(&design, &rows, wall);
    println!("wrote {}", path.display());
    Ok(())
}

/// The most variants one simulator call of a GPU study takes by default (a kill loses at most
/// the call under way).
const DEVICE_BATCH_CAP: usize = 65536;

/// `hevsweep sweep`: the study runner of `hevsweep::study` on the chosen path.
#[allow(clippy::too_many_arguments)]
fn sweep_cmd(
    design_path: &Path,
    pa: &ProcArgs,
    cycle_paths: &[PathBuf],
    backend: Backend,
    config: GpuConfig,
    limit: Option<usize>,
    a: &StudyArgs,
    out: &Path,
) -> Result<()> {
    let mut opts = study::StudyOptions::new(out);
    if let Some(sh) = &a.shard {
        opts.shard = study::Shard::parse(sh)?;
    }
    opts.limit = limit;
    opts.resume = a.resume;
    opts.force = a.force;
    if let Some(b) = a.batch_size {
        opts.batch_size = b;
    }
    opts.quiet = a.quiet;
    if !a.objectives.is_empty() {
        let parsed: std::result::Result<Vec<Objective>, String> =
            a.objectives.iter().map(|o| Objective::parse(o)).collect();
        opts.objectives = Some(parsed.map_err(|e| anyhow::anyhow!("--objectives: {e}"))?);
    }
    if a.device_batch == Some(0) {
        bail!("--device-batch must be >= 1");
    }
    let design = load_design(design_path, pa)?;
    let cycles = study::study_cycles(&design, cycle_paths, &a.weights)?;
    let engine = backend_for(&design, backend, config)?;
    match &engine {
        Engine::Cpu => {
            opts.backend = "cpu".into();
            opts.adapter = cpu_line();
            opts.device_batch = a.device_batch.unwrap_or(0);
        }
        Engine::Gpu(g, _) => {
            opts.backend = "gpu".into();
            opts.adapter = g.adapter.describe();
            let steps = cycles.iter().map(|c| c.cycle.steps()).max().unwrap_or(1);
            // The DP's batches are its tables' (sized for two engine layers, the most a variant
            // of the sweep may need); too large a table is the first call's error.
            let batch = if dp(&design) {
                g.dp_batch_size(usize::MAX, steps, &design.controller.dp, 2, false)
                    .unwrap_or(1)
            } else {
                g.batch_size(usize::MAX, steps, false)
            };
            opts.device_batch = a
                .device_batch
                .unwrap_or_else(|| batch.min(DEVICE_BATCH_CAP));
        }
    }
    interrupt::on_signal_say_how_to_resume(out);
    let pt = design.powertrain.clone();
    let mut sim = simulator(&engine, &pt, &design.controller);
    // `--controller both`: the DP half on the same path as the ECMS rows.
    let dp_ctl = ControllerSettings {
        kind: Controller::Dp,
        ..design.controller
    };
    let mut dp_sim = simulator(&engine, &pt, &dp_ctl);
    let dp_half: Option<&mut study::Simulate> =
        (design.controller.kind == Controller::Both).then_some(&mut dp_sim);
    let r = study::run_study_with_dp(&design, &cycles, &opts, &mut sim, dp_half)?;
    print!("{}", r.text);
    Ok(())
}

/// What SIGINT and SIGTERM (Ctrl-C, a scheduler's preemption) print during a study: the
/// finished batches are on disk, and the command that continues them.
mod interrupt {
    use std::path::Path;
    use std::sync::OnceLock;

    static MESSAGE: OnceLock<Vec<u8>> = OnceLock::new();

    extern "C" fn on_signal(sig: libc::c_int) {
        if let Some(m) = MESSAGE.get() {
            // SAFETY: write(2) and _exit(2) are async-signal-safe; the buffer is never freed.
            unsafe {
                libc::write(2, m.as_ptr().cast(), m.len());
            }
        }
        unsafe { libc::_exit(128 + sig) }
    }

    /// The command line as typed, with --resume (and without --force).
    fn resume_command() -> String {
        let mut args: Vec<String> = std::env::args().filter(|a| a != "--force").collect();
        if !args.iter().any(|a| a == "--resume") {
            args.push("--resume".into());
        }
        args.iter()
            .map(|a| {
                if !a.is_empty()
                    && a.chars()
                        .all(|c| c.is_alphanumeric() || "_-./=:,+@%".contains(c))
                {
                    a.clone()
                } else {
                    format!("'{}'", a.replace('\'', "'\\''"))
                }
            })
            .collect::<Vec<_>>()
            .join(" ")
    }

    pub fn on_signal_say_how_to_resume(out: &Path) {
        let text = format!(
            "\ninterrupted: the finished batches are kept in {}; continue the run with\n  {}\n",
            out.display(),
            resume_command()
        );
        if MESSAGE.set(text.into_bytes()).is_ok() {
            #[cfg(unix)]
            // SAFETY: the handler only calls async-signal-safe functions.
            unsafe {
                let h = on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t;
                libc::signal(libc::SIGINT, h);
                libc::signal(libc::SIGTERM, h);
            }
        }
    }
}

/// `hevsweep gen-maps`: the shipped maps, refusing to overwrite any without `force`.
fn gen_maps(out: &Path, force: bool, cell_data: &Path) -> Result<()> {
    if !force {
        let there: Vec<String> = mapgen::FILE_NAMES
            .iter()
            .filter(|f| out.join(f).exists())
            .map(|f| f.to_string())
            .collect();
        if !there.is_empty() {
            bail!(
                "{} already holds {}: add --force to overwrite them, or give another --out",
                out.display(),
                there.join(", ")
            );
        }
    }
    report::ensure_dir(out)?;
    let fit = mapgen::write_all(out, cell_data)?;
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

/// What `validate` compares besides the columns, and whether it shows progress.
struct ValidateFlags {
    /// Record and compare each step's decision.
    decisions: bool,
    quiet: bool,
}

fn validate_cmd(
    design_path: &Path,
    pa: &ProcArgs,
    cycle_paths: &[PathBuf],
    sel: Selection,
    repeat: usize,
    config: GpuConfig,
    flags: ValidateFlags,
) -> Result<()> {
    let ValidateFlags { decisions, quiet } = flags;
    if repeat == 0 {
        bail!("--repeat must be at least 1");
    }
    let design = load_design(design_path, pa)?;
    not_both(&design, "validate")?;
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
    // Both paths run every variant on every cycle.
    let runs = (2 * vars.len() * cycles.len()) as u64;
    let first = if wltp(&design) {
        format!("{}: procedure on the cpu path", cycles[0].name)
    } else {
        format!("{}: cpu path", cycles[0].name)
    };
    let mut progress =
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
    let mut failed = Vec::new();
    for c in &cycles {
        let (r, t) = if dp(&design) {
            let o = &design.controller.dp;
            gpu::validate::validate_dp(&g, &design.powertrain, &vars, c, o, decisions)?
        } else {
            gpu::validate::validate_with(
                &g,
                &design.powertrain,
                &vars,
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
    /// single (default): one cycle per variant; wltp: the whole WLTP procedure per variant (the CS
    /// test's calibration and the CD test), the rows counting the cycles it drives.
    #[command(flatten)]
    proc_args: ProcArgs,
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
    /// No progress output.
    #[arg(long)]
    quiet: bool,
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
    let design = load_design(&a.design, &a.proc_args)?;
    let given: Vec<PathBuf> = a.cycle.iter().cloned().collect();
    let base_cycle = cycles_for(&design, &given)?.remove(0);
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
                            let mut sim = simulator(&Engine::Cpu, &pt, &design.controller);
                            case.procedure("cpu", &cpu_adapter, n.min(cpu_max), pr, &mut sim, 0.0)?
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
                if let Some(g) = &gpu {
                    progress.stage(&format!("case {case_no}/{n_cases} gpu"));
                    let mut r = match proc {
                        Some(pr) => {
                            let mut sim = |ps: &[Params], c: &Cycle| {
                                Ok(g.run(&pt, ps, c, false, OnFailure::Error)?.ends)
                            };
                            case.procedure("gpu", &g.adapter.describe(), n, pr, &mut sim, setup_s)?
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
    not_both(&design, "trace")?;
    let engine = backend_for(&design, backend, GpuConfig::default())?;
    let mut cycle = cycle;
    if wltp(&design) {
        // The CD test, whole: the procedure run for this variant gives the calibrated s and the
        // cycles driven; the trace drives them back to back from soc_max.
        let mut sim = simulator(&engine, &design.powertrain, &design.controller);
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
        Engine::Cpu if dp(&design) => {
            dp::trace_variant(&design.powertrain, &v.params, &cycle, &design.controller.dp)
        }
        Engine::Cpu => cpu::trace_variant(&design.powertrain, &v.params, &cycle),
        Engine::Gpu(g, on_failure) => {
            let run = if dp(&design) {
                let o = &design.controller.dp;
                g.run_dp(&design.powertrain, &[v.params], &cycle, o, true, on_failure)?
            } else {
                g.run(&design.powertrain, &[v.params], &cycle, true, on_failure)?
            };
            let decisions = run.decisions.unwrap_or_default();
            cpu::replay_variant(&design.powertrain, &v.params, &cycle, &decisions)
                .map_err(|e| anyhow::anyhow!("replaying the GPU's decisions: {e}"))?
        }
    };
    let rows: Vec<TraceRow> = steps.iter().map(TraceRow::new).collect();
    if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
        report::ensure_dir(parent)?;
    }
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
    let (lo, hi) = aging::FIT_C_RATE;
    for (name, v) in [("--c-rate", c), ("--c-nom", c_nom)] {
        if !(lo..=hi).contains(&v) {
            eprintln!("warning: {name} {v} is outside {lo} to {hi} C, the C-rates Wang et al. fitted: B(c) is held at its value at {} C", if v < lo { lo } else { hi });
        }
    }
    let (lo, hi) = aging::FIT_TEMP_C;
    for (name, v) in [("--temp-c", temp_c), ("--t-nom-c", t_nom_c)] {
        if !(lo..=hi).contains(&v) {
            eprintln!("warning: {name} {v} is outside {lo} to {hi} °C, the temperatures the law was fitted to: the result is an extrapolation");
        }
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
    mut progress: hevsweep::progress::Progress,
) -> Result<()> {
    let params: Vec<Params> = vars.iter().map(|v| v.params).collect();
    let pt = &design.powertrain;
    let cpu_engine = Engine::Cpu;
    let gpu_engine = Engine::Gpu(g, OnFailure::Error);
    let mut failed = Vec::new();
    for c in cycles {
        let mut figures = Vec::new();
        let mut times = Vec::new();
        for (path, engine) in [("cpu", &cpu_engine), ("gpu", &gpu_engine)] {
            progress.stage(&format!("{}: procedure on the {path} path", c.name));
            // The CPU path in chunks, to show how far it is; the GPU path in one call.
            let chunk = match engine {
                Engine::Cpu => gpu::validate::progress_chunk(params.len()),
                _ => params.len(),
            };
            let t0 = std::time::Instant::now();
            let mut sim = simulator(engine, pt, &design.controller);
            let d = c.distance_m();
            let mut path_figures = Vec::with_capacity(params.len());
            for part in params.chunks(chunk) {
                let runs = procedure::run(part, c, &design.settings.procedure, &mut sim)?;
                path_figures.extend(
                    runs.iter()
                        .map(|r| procedure::figures(pt, r, &design.settings, design.s_price, d)),
                );
                progress.inc(part.len() as u64);
            }
            figures.push(path_figures);
            times.push(t0.elapsed().as_secs_f64());
        }
        let (table, f) = procedure::compare(&figures[0], &figures[1]);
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
