//! `run`, `sweep` and `trace`: a design's variants through the chosen simulator.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};

use hevsweep::cycle::Cycle;
use hevsweep::design::Design;
use hevsweep::gpu::GpuConfig;
use hevsweep::pareto::Objective;

use hevsweep::results::Outcome;
use hevsweep::simulator::Simulator;
use hevsweep::{report, study, Backend};

use super::{cycles_for, gpu_config, load_design, not_both, wltp, ProcArgs, StudyArgs};

#[derive(clap::Args)]
pub struct RunArgs {
    pub design: PathBuf,
    #[command(flatten)]
    pub proc_args: ProcArgs,
    /// Drive cycle CSV (repeatable); without it, the design's own cycle.
    #[arg(long = "cycle")]
    pub cycles: Vec<PathBuf>,
    #[command(flatten)]
    pub path: PathArgs,
    /// Only the first N variants.
    #[arg(long)]
    pub limit: Option<usize>,
    #[arg(long, default_value = "out")]
    pub out: PathBuf,
    /// A design with a [sweep] runs as `sweep` does and takes its flags.
    #[command(flatten)]
    pub study: StudyArgs,
}

#[derive(clap::Args)]
pub struct SweepArgs {
    pub design: PathBuf,
    #[command(flatten)]
    pub proc_args: ProcArgs,
    /// Drive cycle CSV (repeatable); without it, the design's [[sweep.cycles]] or its cycle.
    #[arg(long = "cycle")]
    pub cycles: Vec<PathBuf>,
    #[command(flatten)]
    pub path: PathArgs,
    /// Only the first N variants (a preview).
    #[arg(long)]
    pub limit: Option<usize>,
    #[command(flatten)]
    pub study: StudyArgs,
    #[arg(long, default_value = "out")]
    pub out: PathBuf,
}

/// The simulator's path and its GPU dispatch size, as `run` and `sweep` take them.
#[derive(clap::Args)]
pub struct PathArgs {
    #[arg(long, value_parser = super::choice::<Backend>(), default_value = "auto")]
    pub backend: Backend,
    /// GPU path: steps per dispatch (default: adaptive, about 50 ms per dispatch).
    #[arg(long = "chunk-steps")]
    pub chunk_steps: Option<u32>,
}

impl PathArgs {
    /// The GPU configuration of these flags.
    fn config(&self) -> GpuConfig {
        gpu_config(self.chunk_steps)
    }
}

#[derive(clap::Args)]
pub struct TraceArgs {
    pub design: PathBuf,
    #[command(flatten)]
    pub proc_args: ProcArgs,
    /// Variant index (0-based: the design's list, or its sweep's variant index).
    #[arg(long, default_value_t = 0)]
    pub variant: usize,
    #[arg(long)]
    pub cycle: Option<PathBuf>,
    #[arg(long, value_parser = super::choice::<Backend>(), default_value = "auto")]
    pub backend: Backend,
    #[arg(long)]
    pub out: PathBuf,
    /// Replace an existing file that is not an earlier trace (never an input, a design file, a
    /// study's run files or anything but a regular file).
    #[arg(long)]
    pub force: bool,
}

/// The start of a trace's header line (`open_for_file` keeps an earlier trace replaceable).
const TRACE_HEADER: &str = "t_s,dt_s,v_mps,a_mps2,";

/// `hevsweep run`: every variant over each cycle (a design with a [sweep] runs as a study).
pub fn run(a: &RunArgs) -> Result<()> {
    let design_path = &a.design;
    let mut design = load_design(design_path, &a.proc_args)?;
    if a.limit == Some(0) {
        bail!("--limit must be >= 1");
    }
    if design.sweep.is_some() {
        // Every variant the design defines is its sweep: run it as a study.
        eprintln!(
            "{}: the design has a [sweep]: running it as `hevsweep sweep` would",
            design_path.display()
        );
        return run_study(
            design_path,
            &a.proc_args,
            &a.cycles,
            &a.path,
            a.limit,
            &a.study,
            &a.out,
        );
    }
    let only = a.study.study_only();
    if !only.is_empty() {
        bail!(
            "{}: {} appl{} to a study (a design with a [sweep]); this design has none",
            design_path.display(),
            only.join(", "),
            if only.len() == 1 { "ies" } else { "y" }
        );
    }
    if let Some(n) = a.limit {
        design.variants.truncate(n);
    }
    not_both(&design, "run")?;
    let cycles = cycles_for(&design, &a.cycles)?;
    let sim = Simulator::for_design(&design, a.path.backend, a.path.config())?;
    super::say(&sim, a.study.quiet);
    let out = &a.out;
    let _lock = study::open_for_rows(out, a.study.force, a.study.discard_unfinished)?;
    // A long variant (a DP) shows its own progress; the procedure's calls show theirs.
    hevsweep::progress::allow_within(!a.study.quiet);
    let t0 = std::time::Instant::now();
    if wltp(&design) {
        if cycles.len() != 1 {
            bail!(
                "--procedure wltp repeats one cycle, {} were given",
                cycles.len()
            );
        }
        let mut segment = sim.segment(&design.powertrain);
        let mut bar = hevsweep::progress::Progress::staged(
            "run",
            "wltp procedure",
            "variants",
            design.variants.len() as u64,
            0,
            a.study.quiet,
        );
        let mut calls = 0usize;
        let mut staged = |ps: &[hevsweep::params::Params], c: &Cycle| {
            calls += 1;
            bar.stage(&format!(
                "wltp procedure, simulator call {calls} ({} variant(s) on {})",
                ps.len(),
                c.name
            ));
            segment(ps, c)
        };
        let rows = study::design_rows(&design, &cycles[0], &mut staged)?;
        bar.inc(design.variants.len() as u64);
        bar.finish();
        let wall = t0.elapsed().as_secs_f64();
        let written = study::write_rows_as(out, &design, &rows, a.study.format)?;
        print_wltp_summary(&design, &cycles[0], &rows, wall);
        for path in written {
            println!("wrote {}", path.display());
        }
        return Ok(());
    }
    // Every variant over each cycle on the chosen path and controller.
    let mut rows: Vec<Outcome> = Vec::new();
    for c in &cycles {
        rows.extend(sim.outcomes(&design, c)?);
    }
    let wall = t0.elapsed().as_secs_f64();
    let written = study::write_outcomes_as(out, &rows, a.study.format)?;
    print_summary(&design, &rows, wall);
    for path in written {
        println!("wrote {}", path.display());
    }
    Ok(())
}

/// `hevsweep sweep`.
pub fn sweep(a: &SweepArgs) -> Result<()> {
    run_study(
        &a.design,
        &a.proc_args,
        &a.cycles,
        &a.path,
        a.limit,
        &a.study,
        &a.out,
    )
}

/// A study (`sweep`, and `run` on a design with a [sweep]): the study runner of
/// `hevsweep::study` on the chosen simulator.
fn run_study(
    design_path: &Path,
    pa: &ProcArgs,
    cycle_paths: &[PathBuf],
    path: &PathArgs,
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
    opts.discard_unfinished = a.discard_unfinished;
    if let Some(b) = a.batch_size {
        opts.batch_size = b;
    }
    opts.quiet = a.quiet;
    opts.format = a.format;
    if !a.objectives.is_empty() {
        let parsed: hevsweep::Result<Vec<Objective>> =
            a.objectives.iter().map(|o| Objective::parse(o)).collect();
        opts.objectives = Some(parsed.map_err(|e| anyhow::anyhow!("--objectives: {e}"))?);
    }
    if a.device_batch == Some(0) {
        bail!("--device-batch must be >= 1");
    }
    let design = load_design(design_path, pa)?;
    if let Some(spec) = &design.sweep_spec {
        // What the study sweeps, said before it runs (a base design's axes included).
        let axes: Vec<String> = spec
            .axes
            .iter()
            .map(|x| format!("{} ({} values)", x.key, x.values.len()))
            .collect();
        eprintln!(
            "{}: sweeps {} axis(es): {}; {} variant(s)",
            design_path.display(),
            axes.len(),
            axes.join(", "),
            spec.len()
        );
    }
    let cycles = study::study_cycles(&design, cycle_paths, &a.weights)?;
    let sim = Simulator::for_design(&design, path.backend, path.config())?;
    super::say(&sim, a.quiet);
    opts.device_batch = a.device_batch.unwrap_or(0);
    interrupt::on_signal_say_how_to_resume(out);
    let r = study::run_on(&design, &cycles, &opts, &sim)?;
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
        let mut args: Vec<String> = std::env::args()
            .filter(|a| a != "--force" && a != "--discard-unfinished")
            .collect();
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
    // Why a number is NaN or infinite, row by row.
    for r in rows.iter().take(20) {
        let notes = study::row_notes(&(r.clone(), study::Extra::default())).unwrap_or_default();
        if !notes.is_empty() {
            println!("note: {} on {}: {notes}", r.name, r.cycle);
        }
    }
}

/// `hevsweep trace`: one variant, step by step.
pub fn trace(a: &TraceArgs) -> Result<()> {
    let (design_path, variant, out) = (&a.design, a.variant, &a.out);
    let design = load_design(design_path, &a.proc_args)?;
    let given: Vec<PathBuf> = a.cycle.iter().cloned().collect();
    let cycle = cycles_for(&design, &given)?.remove(0);
    let v = hevsweep::simulator::trace_variant_of(&design, variant)?;
    // The output checked (and its folder locked) before anything runs.
    if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
        report::ensure_dir(parent)?;
    }
    let mut inputs: Vec<&Path> = vec![design_path.as_path()];
    inputs.extend(a.cycle.as_deref());
    inputs.extend(design.cycle.as_deref());
    let _lock = study::open_for_file(out, &inputs, TRACE_HEADER, a.force)?;
    let sim = Simulator::for_design(&design, a.backend, GpuConfig::default())?;
    super::say(&sim, false);
    hevsweep::progress::allow_within(true);
    let t = sim.trace_design(&design, variant, &v, &cycle)?;
    if let Some(note) = &t.note {
        eprintln!("{note}");
    }
    if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
        report::ensure_dir(parent)?;
    }
    report::write_csv(out, &t.rows).with_context(|| format!("trace of variant {variant}"))?;
    let o = &t.outcome;
    println!(
        "{} on {}: {} steps, fuel {:.1} g ({:.2} L/100 km), SoC {:.4} -> {:.4}, unmet {}",
        o.name,
        o.cycle,
        t.rows.len(),
        o.fuel_g,
        o.fuel_l_per_100km,
        o.soc_initial,
        o.soc_final,
        o.unmet_steps
    );
    println!("wrote {}", out.display());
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
