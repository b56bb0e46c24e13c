//! The tool subcommands: `merge`, `cycles`, `aging`, `cell`, `uf`, `keys`, `gen-maps`.

use std::path::PathBuf;

use anyhow::{bail, Result};

use hevsweep::cycle;
use hevsweep::design::Design;
use hevsweep::mapgen;

use hevsweep::report;

#[derive(clap::Args)]
pub struct MergeArgs {
    /// The shard output folders.
    #[arg(required = true)]
    pub dirs: Vec<PathBuf>,
    #[arg(long)]
    pub out: PathBuf,
    /// Write into a folder that is not empty (replacing its outputs; an interrupted sweep
    /// there only with --discard-unfinished).
    #[arg(long)]
    pub force: bool,
    /// With --force: also replace an interrupted sweep in --out.
    #[arg(long = "discard-unfinished", requires = "force")]
    pub discard_unfinished: bool,
}

#[derive(clap::Args)]
pub struct CyclesArgs {
    /// The folder of cycle CSVs (default: ./cycles, else the cycles built into hevsweep).
    pub dir: Option<PathBuf>,
}

/// The shipped cycles, built into the binary: `hevsweep cycles` lists them where there is no
/// ./cycles (an installed binary, run outside the repository).
const SHIPPED_CYCLES: [(&str, &str); 7] = [
    ("hwfet.csv", include_str!("../../cycles/hwfet.csv")),
    ("nedc.csv", include_str!("../../cycles/nedc.csv")),
    ("udds.csv", include_str!("../../cycles/udds.csv")),
    (
        "wltc_class1.csv",
        include_str!("../../cycles/wltc_class1.csv"),
    ),
    (
        "wltc_class2.csv",
        include_str!("../../cycles/wltc_class2.csv"),
    ),
    (
        "wltc_class3a.csv",
        include_str!("../../cycles/wltc_class3a.csv"),
    ),
    (
        "wltc_class3b.csv",
        include_str!("../../cycles/wltc_class3b.csv"),
    ),
];

#[derive(clap::Args)]
pub struct AgingArgs {
    #[arg(long = "c-rate", allow_negative_numbers = true)]
    pub c_rate: f64,
    #[arg(long = "temp-c", allow_negative_numbers = true)]
    pub temp_c: f64,
    /// Nominal C-rate of the severity factor.
    #[arg(long = "c-nom", default_value_t = 1.0)]
    pub c_nom: f64,
    /// Nominal temperature of the severity factor (°C).
    #[arg(
        long = "t-nom-c",
        default_value_t = 25.0,
        allow_negative_numbers = true
    )]
    pub t_nom_c: f64,
    /// Cell capacity (Ah), for equivalent full cycles.
    #[arg(long = "capacity-ah", default_value_t = 2.3)]
    pub capacity_ah: f64,
    /// Capacity loss at end of life (%).
    #[arg(long = "eol-pct", default_value_t = 20.0)]
    pub eol_pct: f64,
    /// The charge the throughput counts: 2, moved in both directions (the designs' choice); 1,
    /// drawn only (Wang et al.'s cycles x DOD x capacity).
    #[arg(long = "throughput-directions", default_value_t = 2.0)]
    pub throughput_directions: f64,
}

#[derive(clap::Args)]
pub struct CellArgs {
    pub design: PathBuf,
    /// Current as a multiple of the cell capacity (1/h).
    #[arg(long = "c-rate", required_unless_present = "profile")]
    pub c_rate: Option<f64>,
    /// Charge from SoC 0.05 instead of discharging from 0.95.
    #[arg(long, conflicts_with = "profile")]
    pub charge: bool,
    /// A current profile instead of a constant current: a CSV with columns time_s and
    /// current_a (A, positive = charge), row k's current held until the next row's time.
    #[arg(long, conflicts_with = "c_rate")]
    pub profile: Option<PathBuf>,
    /// With --profile: the SoC it starts from (default the design's battery.soc_initial).
    #[arg(long = "soc-initial")]
    pub soc_initial: Option<f64>,
    /// One JSON object: c_rate, current_a, arrays soc, voltage_v, ah, and stop_reason (with
    /// --profile: arrays time_s, voltage_v, soc, and stop_reason).
    #[arg(long)]
    pub json: bool,
}

#[derive(clap::Args)]
pub struct UfArgs {
    /// Distance driven in charge-depleting operation (km).
    #[arg(long)]
    pub km: f64,
    /// Normalisation distance d_n (km).
    #[arg(long = "dn-km", default_value_t = 800.0)]
    pub dn_km: f64,
    /// One JSON object: km, dn_km, uf.
    #[arg(long)]
    pub json: bool,
}

#[derive(clap::Args)]
pub struct KeysArgs {
    /// One JSON array of objects: key, unit (null for text and paths), sweepable, meaning.
    #[arg(long)]
    pub json: bool,
    /// The columns of a run's results.csv and what each means, instead of the design keys (a
    /// study adds its own columns after these: fuel_corr_g, the axes, the WLTP figures).
    #[arg(long)]
    pub columns: bool,
}

#[derive(clap::Args)]
pub struct GenMapsArgs {
    #[arg(long, default_value = "designs/maps")]
    pub out: PathBuf,
    /// Overwrite map files that are already there.
    #[arg(long)]
    pub force: bool,
    /// The folder of the measured cell data (designs/maps/measured/README.md).
    #[arg(long = "cell-data", default_value = hevsweep::mapgen::CELL_DATA_DIR)]
    pub cell_data: PathBuf,
}

/// `hevsweep gen-maps`: the shipped maps, refusing to overwrite any without `force`.
pub fn gen_maps(a: &GenMapsArgs) -> Result<()> {
    let (out, force, cell_data) = (&a.out, a.force, &a.cell_data);
    // The folder locked while the maps are written; a study's folder is not a maps folder.
    let _lock = hevsweep::outdir::open(out)?;
    let study: Vec<&str> = [hevsweep::study::SUMMARY, hevsweep::study::PROGRESS]
        .into_iter()
        .filter(|f| out.join(f).exists())
        .collect();
    if !study.is_empty() && !force {
        bail!(
            "{} holds a study ({}): maps are not written into a study's folder without --force; give another --out",
            out.display(),
            study.join(", ")
        );
    }
    for f in mapgen::FILE_NAMES {
        report::replaceable(&out.join(f))?;
    }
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
    let f = &fit.fit;
    let show = |p: &hevsweep::cellfit::CellParams| {
        format!(
            "R0 {:.2} (discharge) and {:.2} mOhm (charge), R1 {:.2} mOhm, tau {:.1} s, gamma {:.3} per Ah, E_a/R {:.0} K, M {:.3} x the C/30 half-gap",
            1000.0 * p.r0_discharge_ohm,
            1000.0 * p.r0_charge_ohm,
            1000.0 * p.r1_ohm,
            p.tau_s,
            p.gamma_per_ah,
            p.arrhenius_k,
            p.hyst_share
        )
    };
    println!(
        "capacity of the tested cells (CC-CV charges): {:.4} Ah",
        f.capacity_ah
    );
    println!(
        "shape (pulse test, {:.1} mV RMS): {}",
        f.shape_rms_mv,
        show(&f.shape)
    );
    println!(
        "level (drive-cycle test's C/1 discharge): R0 x {:.4}, R1 x {:.4}: {}",
        f.level.0,
        f.level.1,
        show(&f.params)
    );
    print!("{}", hevsweep::cellfit::residual_table(&fit.residuals));
    let (measured, model) = fit.profile_loss_wh;
    println!(
        "energy lost in the cell over the held-out current profile (against the C/30 discharge curve): {measured:.4} Wh measured, {model:.4} Wh in the model ({:+.1} %)",
        100.0 * (model / measured - 1.0)
    );
    let (measured, model) = fit.profile_charge_loss_wh;
    println!(
        "of it in the profile's charge pulses: {measured:.4} Wh measured, {model:.4} Wh in the model ({:+.1} %)",
        100.0 * (model / measured - 1.0)
    );
    Ok(())
}

/// `hevsweep cycles`.
pub fn list_cycles(a: &CyclesArgs) -> Result<()> {
    let here = PathBuf::from("cycles");
    let list = match &a.dir {
        Some(dir) => {
            let list = cycle::load_dir(dir)?;
            if list.is_empty() {
                bail!("{}: no .csv cycles found", dir.display());
            }
            list
        }
        None if here.is_dir() => cycle::load_dir(&here)?,
        None => {
            eprintln!("no ./cycles folder here: the cycles built into hevsweep (give a folder to list another)");
            SHIPPED_CYCLES
                .iter()
                .map(|(name, text)| cycle::Cycle::parse(name, text))
                .collect::<hevsweep::Result<Vec<_>>>()?
        }
    };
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

/// `hevsweep aging`.
pub fn aging(a: &AgingArgs) -> Result<()> {
    let f = hevsweep::tools::aging_figures(
        a.c_rate,
        a.temp_c,
        a.c_nom,
        a.t_nom_c,
        a.capacity_ah,
        a.eol_pct,
        a.throughput_directions,
    )?;
    for w in &f.warnings {
        eprintln!("warning: {w}");
    }
    let (c, temp_c, c_nom, t_nom_c, eol) = (f.c_rate, f.temp_c, f.c_nom, f.t_nom_c, f.eol_pct);
    println!(
        "cell at {c} C, {temp_c} °C (Wang et al. 2011 Ah-throughput law, EOL at {eol} % loss)"
    );
    println!("  B(c)                      {:.1}", f.b_factor);
    println!("  Gamma (Ah to EOL)         {:.1} Ah", f.gamma_ah);
    println!(
        "  severity sigma            {:.4}   (nominal {c_nom} C, {t_nom_c} °C)",
        f.severity
    );
    let how = if f.throughput_directions == 1.0 {
        "the charge drawn only: one cycle moves"
    } else {
        "in both directions: one cycle moves 2 x"
    };
    println!(
        "  equivalent full cycles    {:.0}   (throughput counted {how} {} Ah)",
        f.equivalent_full_cycles, f.capacity_ah
    );
    Ok(())
}

const CELL_PRINT_EVERY: usize = 60;

/// `hevsweep cell --profile`.
fn cell_profile(design: &Design, profile: &std::path::Path, a: &CellArgs) -> Result<()> {
    let run = hevsweep::tools::cell_profile(design, profile, a.soc_initial)?;
    if a.json {
        println!("{}", hevsweep::tools::cell_profile_json(&run));
        return Ok(());
    }
    let p = design.variants[0].params;
    println!(
        "{}: one cell ({} Ah) through the current profile {} from rest, window {} to {} V",
        design.name,
        p.cell_capacity_ah,
        profile.display(),
        p.cell_v_min,
        p.cell_v_max
    );
    println!("{:>10} {:>11} {:>8}", "time_s", "voltage_v", "soc");
    for k in 0..run.time_s.len() {
        println!(
            "{:>10} {:>11.4} {:>8.4}",
            run.time_s[k], run.voltage_v[k], run.soc[k]
        );
    }
    println!(
        "stopped: {} after {} rows",
        run.stop_reason.label(),
        run.time_s.len()
    );
    Ok(())
}

/// `hevsweep cell`.
pub fn cell(a: &CellArgs) -> Result<()> {
    let design = Design::load(&a.design)?;
    if let Some(profile) = &a.profile {
        return cell_profile(&design, profile, a);
    }
    if a.soc_initial.is_some() {
        bail!("--soc-initial goes with --profile: a constant-current run starts from SoC 0.95 (0.05 with --charge)");
    }
    let c_rate = a.c_rate.expect("clap requires --c-rate without --profile");
    let (charge, json) = (a.charge, a.json);
    let run = hevsweep::tools::cell_run(&design, c_rate, charge)?;
    let p = design.variants[0].params;
    if json {
        println!("{}", hevsweep::tools::cell_json(c_rate, &run));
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

/// `hevsweep uf`.
pub fn uf(a: &UfArgs) -> Result<()> {
    let (km, dn_km, json) = (a.km, a.dn_km, a.json);
    let uf = hevsweep::tools::utility_factor(km, dn_km)?;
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

/// `hevsweep merge`.
pub fn merge(a: &MergeArgs) -> Result<()> {
    let r = hevsweep::study::merge_with(&a.dirs, &a.out, a.force, a.discard_unfinished)?;
    print!("{}", r.text);
    Ok(())
}

/// `hevsweep keys`.
pub fn keys(a: &KeysArgs) -> Result<()> {
    if a.columns {
        let cols = hevsweep::results::COLUMNS;
        if a.json {
            let list: Vec<serde_json::Value> = cols
                .iter()
                .map(|(c, m)| serde_json::json!({ "column": c, "meaning": m }))
                .collect();
            println!("{}", serde_json::to_string_pretty(&list)?);
        } else {
            let width = cols.iter().map(|(c, _)| c.len()).max().unwrap_or(0);
            for (c, m) in cols {
                println!("{c:width$}  {m}");
            }
        }
        return Ok(());
    }
    let keys = hevsweep::keys::all();
    if a.json {
        println!("{}", serde_json::to_string_pretty(&keys)?);
    } else {
        print!("{}", hevsweep::keys::table(&keys));
    }
    Ok(())
}
