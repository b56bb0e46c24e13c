//! Helpers shared by the integration tests (tests/physics.rs, tests/cli.rs, tests/design.rs).
#![allow(dead_code)]

use std::path::{Path, PathBuf};

use hevsweep::cycle::Cycle;
use hevsweep::design::{Design, Powertrain, Variant};
use hevsweep::params::Params;

/// The crate root (where Cargo.toml, designs/ and cycles/ live).
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

pub fn base_design_path() -> PathBuf {
    root().join("designs/renegade_4xe.toml")
}

/// The shipped base design (one variant, "base").
pub fn base_design() -> Design {
    Design::load(&base_design_path()).expect("the base design loads")
}

/// A shipped cycle by file name, e.g. "wltc_class3b.csv".
pub fn shipped_cycle(file: &str) -> Cycle {
    Cycle::load(&root().join("cycles").join(file)).expect("shipped cycle loads")
}

pub fn wltc3b() -> Cycle {
    shipped_cycle("wltc_class3b.csv")
}

/// The first `steps` steps of WLTC class 3b as a cycle named `name`, without its phases.
pub fn wltc_cut(steps: usize, name: &str) -> Cycle {
    let c = wltc3b();
    Cycle {
        name: name.to_string(),
        time_s: c.time_s[..=steps].to_vec(),
        speed_mps: c.speed_mps[..=steps].to_vec(),
        grade: c.grade[..=steps].to_vec(),
        phase: Vec::new(),
    }
}

/// A flat constant-speed trace: `steps` steps of 1 s at `v_mps` (so a = 0 on every step).
pub fn constant(v_mps: f64, steps: usize) -> Cycle {
    Cycle::constant("const", 1.0, steps + 1, v_mps)
}

/// The base parameters with `sets` applied (keys in the key's unit); panics on an unknown key so
/// that a typo in a test cannot silently leave the base value in place.
pub fn params_with(base: &Params, sets: &[(&str, f64)]) -> Params {
    let mut p = *base;
    for (k, v) in sets {
        assert!(p.set(k, *v), "unknown parameter key {k}");
    }
    p.validate()
        .unwrap_or_else(|e| panic!("test variant is invalid: {e}"));
    p
}

/// The base design reduced to one variant with `sets` applied.
pub fn design_with(sets: &[(&str, f64)]) -> Design {
    let mut d = base_design();
    let p = params_with(&d.base, sets);
    d.variants = vec![Variant {
        name: "test".into(),
        params: p,
    }];
    d
}

/// The base design with one variant per entry of `list`.
pub fn design_with_variants(list: &[Vec<(&str, f64)>]) -> Design {
    let mut d = base_design();
    let base = d.base;
    d.variants = list
        .iter()
        .enumerate()
        .map(|(i, sets)| Variant {
            name: format!("v{i}"),
            params: params_with(&base, sets),
        })
        .collect();
    d
}

/// |a - b| <= tol * max(|a|, |b|), with an absolute floor `floor` for values near zero.
pub fn close(a: f64, b: f64, tol: f64, floor: f64) -> bool {
    (a - b).abs() <= (tol * a.abs().max(b.abs())).max(floor)
}

#[track_caller]
pub fn assert_rel(what: &str, got: f64, want: f64, tol: f64) {
    assert!(
        close(got, want, tol, 0.0) || got == want,
        "{what}: got {got:.15e}, want {want:.15e} (relative {:.3e} > {tol:e})",
        (got - want).abs() / want.abs().max(got.abs())
    );
}

/// Linear interpolation in a table with strictly increasing `xs`, holding the end values outside
/// (the rule MODEL.md and designs/maps/README.md state), written independently of `maps::Curve1`.
pub fn lerp(xs: &[f64], ys: &[f64], x: f64) -> f64 {
    if x <= xs[0] {
        return ys[0];
    }
    let n = xs.len();
    if x >= xs[n - 1] {
        return ys[n - 1];
    }
    let k = (0..n - 1).find(|&k| x >= xs[k] && x <= xs[k + 1]).unwrap();
    ys[k] + (x - xs[k]) / (xs[k + 1] - xs[k]) * (ys[k + 1] - ys[k])
}

/// Bilinear interpolation on a row-major grid z[i * ny + j] over (xs[i], ys[j]), ends held.
pub fn bilinear(xs: &[f64], ys: &[f64], z: &[f64], x: f64, y: f64) -> f64 {
    let ny = ys.len();
    let row = |i: usize| -> f64 {
        let col: Vec<f64> = (0..ny).map(|j| z[i * ny + j]).collect();
        lerp(ys, &col, y)
    };
    let along: Vec<f64> = (0..xs.len()).map(row).collect();
    lerp(xs, &along, x)
}

/// Pack current (4.24) in its textbook form: I = (Voc - sqrt(Voc^2 - 4 R P)) / (2 R).
pub fn current_424(voc: f64, r: f64, p: f64) -> f64 {
    (voc - (voc * voc - 4.0 * r * p).sqrt()) / (2.0 * r)
}

/// The cell voltage drop R I (V) at current magnitude `i_abs` (A) by hand from the table: each
/// column's resistance interpolated over SoC, the drop linear in current between the column
/// currents, the resistance held below the first and above the last (MODEL.md "Battery").
pub fn hand_cell_drop(cell: &hevsweep::maps::CellTable, soc: f64, i_abs: f64, charge: bool) -> f64 {
    let cols = if charge {
        &cell.r_charge_ohm()
    } else {
        &cell.r_discharge_ohm()
    };
    let r: Vec<f64> = cols.iter().map(|c| lerp(c.x(), c.y(), soc)).collect();
    let is = &cell.current_a();
    let n = is.len();
    if i_abs <= is[0] {
        return r[0] * i_abs;
    }
    if i_abs >= is[n - 1] {
        return r[n - 1] * i_abs;
    }
    let drops: Vec<f64> = (0..n).map(|k| r[k] * is[k]).collect();
    lerp(is, &drops, i_abs)
}

/// Pack terminal voltage (V) at pack current `i` (A, > 0 discharges): n_s (OCV -+ drop(|I| / n_p)).
pub fn hand_pack_voltage(pt: &Powertrain, n_s: f64, n_p: f64, soc: f64, i: f64) -> f64 {
    let ocv = lerp(pt.cell().ocv_v().x(), pt.cell().ocv_v().y(), soc);
    let drop = hand_cell_drop(pt.cell(), soc, i.abs() / n_p, i < 0.0);
    n_s * if i < 0.0 { ocv + drop } else { ocv - drop }
}

/// Pack current (A) of terminal power `p` (W) by bisection on P = U(I) I (no closed form used):
/// the root between 0 and the first power of two of amperes past it.
pub fn hand_pack_current(pt: &Powertrain, n_s: f64, n_p: f64, soc: f64, p: f64) -> f64 {
    let f = |i: f64| hand_pack_voltage(pt, n_s, n_p, soc, i) * i - p;
    let sign = if p < 0.0 { -1.0 } else { 1.0 };
    let mut hi = sign;
    while f(hi) * sign < 0.0 {
        hi *= 2.0;
    }
    let mut lo = 0.0;
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if f(mid) * sign < 0.0 {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// Wang et al. pre-exponential factor B(c), piecewise linear between 0.5, 2, 6, 10 C, clamped.
pub fn wang_b(c: f64) -> f64 {
    let cs = [0.5, 2.0, 6.0, 10.0];
    let bs = [31630.0, 21681.0, 12934.0, 15512.0];
    lerp(&cs, &bs, c)
}

/// Wang rate term B(c) exp(-(31700 - 370.3 c) / (8.314 T)).
pub fn wang_rate(c: f64, t_k: f64) -> f64 {
    wang_b(c) * (-(31700.0 - 370.3 * c) / (8.314 * t_k)).exp()
}

/// Gamma(c, T) = (eol / rate)^(1 / 0.55), Ah to end of life.
pub fn wang_gamma(c: f64, t_k: f64, eol: f64) -> f64 {
    (eol / wang_rate(c, t_k)).powf(1.0 / 0.55)
}

/// A temporary folder that the test owns.
pub fn tempdir() -> tempfile::TempDir {
    tempfile::tempdir().expect("temp dir")
}

pub fn write(path: &Path, text: &str) {
    std::fs::write(path, text).unwrap_or_else(|e| panic!("write {}: {e}", path.display()));
}

/// The one-state cell of the hand-worked tests: tests/data/cell_one_state.csv, the table shipped
/// before the cell had dynamics (OCV and effective resistances over SoC and four current
/// columns; see its header).
pub fn one_state_cell() -> hevsweep::maps::CellTable {
    hevsweep::maps::load_cell_table(&root().join("tests/data/cell_one_state.csv")).unwrap()
}

/// The base design with the pack held (`thermal.lumped` = 0), the one-state cell
/// ([`one_state_cell`]) and its s: the fixed-temperature, one-state physics of the hand-worked
/// tests.
pub fn held_design() -> Design {
    let mut d = base_design();
    // The one-state cell's charge-sustaining calibration on WLTC class 3b (delta SoC +0.0001),
    // as the base design had it with that cell.
    d.base = params_with(&d.base, &[("thermal.lumped", 0.0), ("ecms.s", 2.746)]);
    d.s_price = 2.746;
    for v in &mut d.variants {
        v.params = params_with(&v.params, &[("thermal.lumped", 0.0), ("ecms.s", 2.746)]);
    }
    d.powertrain = d.powertrain.clone().with_cell(one_state_cell());
    d
}

/// The base design with a cell table that has dynamics: the one-state cell's ([`one_state_cell`]) OCV and
/// resistances plus the columns
/// rc_r_ohm, rc_tau_s, hyst_v, hyst_rate_per_ah at every SoC (R1 `r1` ohm, tau `tau` s, M `m`
/// V, gamma `gamma` per Ah), written into `dir`. The design keeps the pack held
/// (`thermal.lumped` = 0).
pub fn design_with_dynamics(dir: &Path, r1: f64, tau: f64, m: f64, gamma: f64) -> Design {
    let shipped = std::fs::read_to_string(root().join("tests/data/cell_one_state.csv")).unwrap();
    let mut out = String::new();
    // The static columns: soc, ocv_v and the charge and discharge resistance columns.
    let mut width = 0;
    for line in shipped.lines() {
        if line.starts_with('#') {
            out += line;
        } else if line.starts_with("soc") {
            let cells: Vec<&str> = line.split(',').collect();
            width = cells.iter().take_while(|c| **c != "rc_r_ohm").count();
            out += &format!(
                "{},rc_r_ohm,rc_tau_s,hyst_v,hyst_rate_per_ah",
                cells[..width].join(",")
            );
        } else {
            let cells: Vec<&str> = line.split(',').collect();
            out += &format!("{},{r1},{tau},{m},{gamma}", cells[..width].join(","));
        }
        out.push('\n');
    }
    let cell = dir.join("cell.csv");
    std::fs::write(&cell, out).unwrap();
    let design = dir.join("dyn.toml");
    std::fs::write(
        &design,
        format!(
            "base = \"{}\"\nname = \"dyn\"\n[battery]\ncell_table = \"{}\"\n[thermal]\nlumped = 0\n",
            base_design_path().display(),
            cell.display()
        ),
    )
    .unwrap();
    Design::load(&design).unwrap()
}
