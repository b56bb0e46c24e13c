//! Generators for the shipped maps of designs/maps/, and the CSV writers they (and the tests) use.
//!
//! No measured tables are public for the Renegade 4xe's 1.3 L turbo engine or its rear machine, so
//! the shipped maps come from small physical models whose every coefficient is stated here with
//! its unit and either its source or "estimate:" and how it was chosen. A measured map in the same
//! CSV format replaces a generated one without code changes (see designs/maps/README.md).
//!
//! - Engine (MODEL.md 4.17): a Willans line, fuel power = (P_brake + P_loss) / e_ind, with the
//!   loss torque from a friction-mean-effective-pressure model plus a part-load pumping term.
//! - Machine (MODEL.md 4.18 to 4.22): constant torque to base speed then constant power; losses
//!   k_cu T² + k_fe ω^1.5 + k_mech ω² + P_inv; the efficiency map is over signed torque.
//! - Cell (MODEL.md 4.24): OCV and charge/discharge resistance of the A123 ANR26650M1 over SoC
//!   and current, fitted to public measurements of the cell (crate::cellfit).
//!
//! All arithmetic is +, -, *, / and sqrt (no libm transcendental functions), so the written files
//! are the same bytes on every platform; the regeneration test holds the committed files to that.

use std::fmt::Write as _;
use std::path::Path;

use crate::cellfit;
use crate::error::{Error, Result};
use crate::maps::{CellTable, Curve1, EngineMaps, Grid2, MachineMaps};

const PI: f64 = std::f64::consts::PI;

/// rpm -> rad/s.
fn rad_s(rpm: f64) -> f64 {
    rpm * PI / 30.0
}

/// rad/s -> rpm.
fn rpm(w_rad_s: f64) -> f64 {
    w_rad_s * 30.0 / PI
}

// =============================================================================================
// Engine: 1.3 L turbo petrol (FCA "FireFly" GSE T4 family), 96 kW / 270 N·m version of the 4xe
// =============================================================================================

/// Displacement V_d, m³: 1332 cm³ (the brief; bore 70 mm x stroke 86.5 mm x 4 cylinders gives
/// 1331.6 cm³, consistent).
pub const ENGINE_DISPLACEMENT_M3: f64 = 1.332e-3;

/// Fuel lower heating value, J/g: 42.7 MJ/kg, the common petrol value of MODEL.md (Engine) and of
/// designs/renegade_4xe.toml (`fuel_lhv_j_per_kg`). A design that changes Q_lhv should regenerate
/// the fuel map: the map is fuel mass, computed with this value.
pub const FUEL_LHV_J_PER_G: f64 = 42_700.0;

/// Friction mean effective pressure, constant term a, Pa (0.75 bar).
/// Estimate: the Barnes-Moss correlation for 4-cylinder SI engines quoted by Heywood (Internal
/// Combustion Engine Fundamentals, 1988, ch. 13), fmep = 0.97 + 0.15 N + 0.05 N² bar with N in
/// krpm, scaled by about 0.8 for a modern roller-follower, low-tension-ring engine.
pub const FMEP_A_PA: f64 = 0.75e5;
/// fmep linear speed term b, Pa per krpm (0.12 bar/krpm). Estimate: as [`FMEP_A_PA`].
pub const FMEP_B_PA_PER_KRPM: f64 = 0.12e5;
/// fmep quadratic speed term c, Pa per krpm² (0.045 bar/krpm²). Estimate: as [`FMEP_A_PA`]
/// (0.05 scaled by 0.9: the windage/oil-pumping share scales less with the modern design).
pub const FMEP_C_PA_PER_KRPM2: f64 = 0.045e5;

/// Pumping mean effective pressure at zero brake torque, Pa (0.45 bar). Estimate: throttled
/// near-idle manifold pressure of about 0.4-0.5 bar against a near-atmospheric exhaust.
pub const PMEP_ZERO_LOAD_PA: f64 = 0.45e5;
/// Brake torque at which the throttle is wide open and pumping vanishes, N·m. Estimate: about
/// 12.3 bar bmep (= 4π T / V_d), the torque the engine would make at atmospheric manifold
/// pressure; above it the turbo boosts and pumping work is taken as zero.
pub const PMEP_ZERO_AT_NM: f64 = 130.0;

/// Peak indicated efficiency e_ind (gross of friction and pumping), dimensionless. Estimate:
/// chosen so that the map's minimum BSFC is about 236 g/kWh (at 200 N·m, 2000 rpm; brake
/// efficiency 3.6e6 / (42700 x 236) = 36 %), typical of a current downsized turbocharged
/// direct-injection petrol engine.
pub const E_IND_PEAK: f64 = 0.38;
/// Speed of the best indicated efficiency, krpm. Estimate: heat loss grows below it (slow
/// combustion cycle), flow and combustion-duration losses above it.
pub const E_IND_BEST_KRPM: f64 = 2.5;
/// Relative loss of e_ind per krpm² away from [`E_IND_BEST_KRPM`]. Estimate: about 13 % lower
/// indicated efficiency at 6000 rpm than at 2500 rpm.
pub const E_IND_SPEED_LOSS_PER_KRPM2: f64 = 0.0105;
/// Load ratio T / T_max above which knock-limited spark retard (low speed) or component-protection
/// enrichment (high speed) starts to cost efficiency, dimensionless. Estimate.
pub const E_IND_HIGH_LOAD_START: f64 = 0.75;
/// Relative e_ind loss at full load and low speed from spark retard, dimensionless. Estimate:
/// 6 % at full load at and below [`E_IND_KNOCK_FULL_RPM`], fading out by [`E_IND_KNOCK_END_RPM`].
pub const E_IND_KNOCK_LOSS: f64 = 0.06;
/// Speed at and below which the full knock loss applies, rpm. Estimate.
pub const E_IND_KNOCK_FULL_RPM: f64 = 2000.0;
/// Speed above which knock costs nothing, rpm. Estimate.
pub const E_IND_KNOCK_END_RPM: f64 = 3500.0;
/// Relative e_ind loss at full load and maximum speed from enrichment, dimensionless. Estimate:
/// 8 % at 6000 rpm, growing linearly from [`E_IND_ENRICH_START_RPM`].
pub const E_IND_ENRICH_LOSS: f64 = 0.08;
/// Speed above which full-load enrichment starts, rpm. Estimate.
pub const E_IND_ENRICH_START_RPM: f64 = 3500.0;
/// Maximum engine speed, rpm (the brief; designs/renegade_4xe.toml `max_speed_rpm`).
pub const ENGINE_MAX_SPEED_RPM: f64 = 6000.0;

/// Full-load torque knots below the power range, (rpm, N·m). 270 N·m from 1850 rpm is the
/// published rating of this engine (the brief); the build-up below 1850 rpm (turbo lag, about
/// 110 N·m at 800 rpm) and the end of the plateau at 3000 rpm are estimates.
pub const FULL_LOAD_TORQUE_KNOTS: [(f64, f64); 6] = [
    (800.0, 110.0),
    (1000.0, 140.0),
    (1250.0, 180.0),
    (1500.0, 225.0),
    (1850.0, 270.0),
    (3000.0, 270.0),
];
/// Full-load power knots of the power range, (rpm, W); torque = P / ω. 96 kW at 5500 rpm is the
/// rating (the brief); 90 kW at 4000, 94.5 kW at 5000 and 92 kW at the 6000 rpm limit are
/// estimates that make the power rise gently to its peak and fall slightly after it.
pub const FULL_LOAD_POWER_KNOTS: [(f64, f64); 4] = [
    (4000.0, 90.0e3),
    (5000.0, 94.5e3),
    (5500.0, 96.0e3),
    (6000.0, 92.0e3),
];

/// Fuel-map torque axis: 0 to 280 N·m in 10 N·m steps (a little above the 270 N·m maximum).
pub const ENGINE_GRID_TORQUE_NM: (f64, f64, usize) = (0.0, 10.0, 29);
/// Fuel-map and motoring-curve speed axis: 800 (idle) to 6000 rpm (maximum) in 200 rpm steps.
pub const ENGINE_GRID_SPEED_RPM: (f64, f64, usize) = (800.0, 200.0, 27);

/// Engine full-load curve T_max(ω), N·m, over speed in rad/s (knots of
/// [`FULL_LOAD_TORQUE_KNOTS`] and [`FULL_LOAD_POWER_KNOTS`], linear between them).
pub fn engine_full_load() -> Curve1 {
    let mut x = Vec::new();
    let mut y = Vec::new();
    for (n, t) in FULL_LOAD_TORQUE_KNOTS {
        x.push(rad_s(n));
        y.push(t);
    }
    for (n, p) in FULL_LOAD_POWER_KNOTS {
        x.push(rad_s(n));
        y.push(p / rad_s(n));
    }
    Curve1::new(x, y).expect("the full-load knots are increasing and finite")
}

/// Mechanical friction torque, N·m, at speed ω (rad/s): T_fric = fmep V_d / (4π) for a
/// four-stroke engine, fmep = a + b N + c N² with N in krpm ([`FMEP_A_PA`] and following).
pub fn engine_friction_torque_nm(w_rad_s: f64) -> f64 {
    let n_krpm = rpm(w_rad_s) / 1000.0;
    let fmep = FMEP_A_PA + FMEP_B_PA_PER_KRPM * n_krpm + FMEP_C_PA_PER_KRPM2 * n_krpm * n_krpm;
    fmep * ENGINE_DISPLACEMENT_M3 / (4.0 * PI)
}

/// Pumping torque, N·m, at brake torque T (N·m): pmep falls linearly from
/// [`PMEP_ZERO_LOAD_PA`] at T <= 0 (closed throttle) to zero at [`PMEP_ZERO_AT_NM`].
pub fn engine_pumping_torque_nm(t_nm: f64) -> f64 {
    let open = (t_nm / PMEP_ZERO_AT_NM).clamp(0.0, 1.0);
    PMEP_ZERO_LOAD_PA * (1.0 - open) * ENGINE_DISPLACEMENT_M3 / (4.0 * PI)
}

/// Indicated efficiency e_ind(T, ω), dimensionless: [`E_IND_PEAK`] lowered away from the best
/// speed, and near full load by knock (low speed) or enrichment (high speed). The load ratio is
/// T / T_max(ω), clamped to [0, 1] (grid points above full load reuse the full-load value).
pub fn engine_indicated_efficiency(t_nm: f64, w_rad_s: f64, full_load: &Curve1) -> f64 {
    let n = rpm(w_rad_s);
    let dn = n / 1000.0 - E_IND_BEST_KRPM;
    let speed_factor = 1.0 - E_IND_SPEED_LOSS_PER_KRPM2 * dn * dn;
    let load = (t_nm / full_load.eval(w_rad_s)).clamp(0.0, 1.0);
    let high = ((load - E_IND_HIGH_LOAD_START) / (1.0 - E_IND_HIGH_LOAD_START)).clamp(0.0, 1.0);
    let knock =
        ((E_IND_KNOCK_END_RPM - n) / (E_IND_KNOCK_END_RPM - E_IND_KNOCK_FULL_RPM)).clamp(0.0, 1.0);
    let enrich = ((n - E_IND_ENRICH_START_RPM) / (ENGINE_MAX_SPEED_RPM - E_IND_ENRICH_START_RPM))
        .clamp(0.0, 1.0);
    let load_factor = 1.0 - high * (E_IND_KNOCK_LOSS * knock + E_IND_ENRICH_LOSS * enrich);
    E_IND_PEAK * speed_factor * load_factor
}

/// Fuel mass flow, g/s, at brake torque T >= 0 (N·m) and speed ω (rad/s), the Willans line:
/// mdot = (T + T_fric(ω) + T_pump(T)) ω / (e_ind(T, ω) Q_lhv).
pub fn engine_fuel_gps(t_nm: f64, w_rad_s: f64, full_load: &Curve1) -> f64 {
    let t_loss = engine_friction_torque_nm(w_rad_s) + engine_pumping_torque_nm(t_nm);
    let fuel_power_w =
        (t_nm + t_loss) * w_rad_s / engine_indicated_efficiency(t_nm, w_rad_s, full_load);
    fuel_power_w / FUEL_LHV_J_PER_G
}

/// Evenly spaced axis: `count` points from `start` in steps of `step`.
fn axis((start, step, count): (f64, f64, usize)) -> Vec<f64> {
    (0..count).map(|k| start + step * k as f64).collect()
}

/// The engine maps: fuel grid from [`engine_fuel_gps`], full-load curve from
/// [`engine_full_load`], motoring curve = -(T_fric(ω) + T_pump(0)) on the grid speeds (the drag of
/// the fuel-cut engine with the throttle closed).
pub fn engine_maps() -> EngineMaps {
    let full_load = engine_full_load();
    let torques = axis(ENGINE_GRID_TORQUE_NM);
    let speeds: Vec<f64> = axis(ENGINE_GRID_SPEED_RPM).into_iter().map(rad_s).collect();
    let mut z = Vec::with_capacity(torques.len() * speeds.len());
    for &t in &torques {
        for &w in &speeds {
            z.push(engine_fuel_gps(t, w, &full_load));
        }
    }
    let drag: Vec<f64> = speeds
        .iter()
        .map(|&w| -(engine_friction_torque_nm(w) + engine_pumping_torque_nm(0.0)))
        .collect();
    EngineMaps {
        fuel_gps: Grid2::new(torques, speeds.clone(), z).expect("engine grid is well formed"),
        full_load,
        motoring: Curve1::new(speeds, drag).expect("motoring curve is well formed"),
    }
}

/// Minimum brake-specific fuel consumption over the fuel-map grid points with
/// 0 < T <= T_max(ω): (BSFC g/kWh, torque N·m, speed rad/s). BSFC = mdot / (T ω) x 3.6e6.
pub fn min_bsfc_g_per_kwh(maps: &EngineMaps) -> (f64, f64, f64) {
    let g = &maps.fuel_gps;
    let mut best = (f64::INFINITY, 0.0, 0.0);
    for (i, &t) in g.x().iter().enumerate() {
        for (j, &w) in g.y().iter().enumerate() {
            if t <= 0.0 || w <= 0.0 || t > maps.full_load.eval(w) + 1e-9 {
                continue;
            }
            let bsfc = g.z()[i * g.y().len() + j] / (t * w) * 3.6e6;
            if bsfc < best.0 {
                best = (bsfc, t, w);
            }
        }
    }
    best
}

// =============================================================================================
// Electric machine: rear-axle 44 kW / 250 N·m permanent-magnet machine with its inverter
// =============================================================================================

/// Peak torque, N·m (the brief / the excerpt's 44 kW, 250 N·m machine).
pub const MG_MAX_TORQUE_NM: f64 = 250.0;
/// Peak power, W (the brief).
pub const MG_MAX_POWER_W: f64 = 44_000.0;
/// Maximum speed, rpm (the brief; designs/renegade_4xe.toml `max_speed_rpm`).
pub const MG_MAX_SPEED_RPM: f64 = 14_000.0;
/// Base speed, rad/s: P_max / T_max = 176 rad/s (1680.7 rpm), where constant torque meets
/// constant power.
pub const MG_BASE_SPEED_RAD_S: f64 = MG_MAX_POWER_W / MG_MAX_TORQUE_NM;

/// Copper (winding I²R) loss coefficient k_cu, W/(N·m)². Estimate: 5.0 kW of copper loss at
/// 250 N·m, with torque proportional to current (no saturation modelled); with the other terms
/// the rated point (250 N·m at base speed) comes out near 88.5 % efficient.
pub const MG_K_CU_W_PER_NM2: f64 = 0.08;
/// Iron (hysteresis + eddy) loss coefficient k_fe, W/(rad/s)^1.5, lumped with the inverter's
/// speed-dependent switching loss. Estimate: about 1.2 kW at 4000 rpm and 7.9 kW at 14000 rpm
/// (field weakening at top speed); with the other terms the map peaks near 0.945 at 4000 rpm.
pub const MG_K_FE_W_PER_RAD_S_1_5: f64 = 0.14;
/// Mechanical (bearing + windage) loss coefficient k_mech, W/(rad/s)². Estimate: about 60 W at
/// 14000 rpm.
pub const MG_K_MECH_W_PER_RAD_S2: f64 = 3.0e-5;
/// Constant inverter and auxiliary loss (gate drive, control, cooling pump share), W. Estimate.
pub const MG_P_INV_W: f64 = 400.0;
/// Lowest efficiency written to the map, dimensionless. Where the losses exceed a generating
/// point's mechanical power the physical "efficiency" is negative (the machine would draw
/// current); the map holds this small positive value instead, as the loader requires (0, 1].
pub const MG_ETA_FLOOR: f64 = 0.05;

/// Efficiency-map torque axis: -250 to 250 N·m in 10 N·m steps (signed: generating below 0).
pub const MG_GRID_TORQUE_NM: (f64, f64, usize) = (-250.0, 10.0, 51);
/// Efficiency-map speed axis: 0 to 14000 rpm in 500 rpm steps.
pub const MG_GRID_SPEED_RPM: (f64, f64, usize) = (0.0, 500.0, 29);

/// Machine torque limit, N·m, at speed ω (rad/s): T_max up to base speed, then P_max / ω.
pub fn machine_torque_limit_nm(w_rad_s: f64) -> f64 {
    if w_rad_s <= MG_BASE_SPEED_RAD_S {
        MG_MAX_TORQUE_NM
    } else {
        MG_MAX_POWER_W / w_rad_s
    }
}

/// Machine + inverter loss, W, at torque T (N·m, either sign) and speed ω (rad/s >= 0):
/// L = k_cu T² + k_fe ω^1.5 + k_mech ω² + P_inv.
pub fn machine_loss_w(t_nm: f64, w_rad_s: f64) -> f64 {
    let w = w_rad_s.abs();
    MG_K_CU_W_PER_NM2 * t_nm * t_nm
        + MG_K_FE_W_PER_RAD_S_1_5 * w * w.sqrt()
        + MG_K_MECH_W_PER_RAD_S2 * w * w
        + MG_P_INV_W
}

/// Machine efficiency from the loss model at a point with T ω != 0, else None.
/// Motoring (T ω > 0): η = P / (P + L); generating (T ω < 0): η = (|P| - L) / |P|, floored at
/// [`MG_ETA_FLOOR`]. With these, P_mg of MODEL.md (4.21) / (4.22) is the electrical power.
pub fn machine_efficiency(t_nm: f64, w_rad_s: f64) -> Option<f64> {
    let p = t_nm * w_rad_s;
    if p == 0.0 {
        return None;
    }
    let loss = machine_loss_w(t_nm, w_rad_s);
    if p > 0.0 {
        Some(p / (p + loss))
    } else {
        Some(((-p - loss) / -p).max(MG_ETA_FLOOR))
    }
}

/// The machine maps.
///
/// The efficiency grid is over signed torque ([`MG_GRID_TORQUE_NM`]) and speed
/// ([`MG_GRID_SPEED_RPM`]), filled from [`machine_efficiency`]. Where that is undefined:
/// - the ω = 0 column takes the values of the nearest non-zero speed column (500 rpm);
/// - then the T = 0 row takes, at each speed, the lower of the two nearest non-zero rows
///   (-10 and +10 N·m: the generating value, the conservative one).
///
/// Points outside the torque envelope are filled from the same model (they are infeasible; the
/// torque curve decides). The torque curve holds 0 rpm, the base speed, then every 100 rpm from
/// 1700 to 14000 rpm on the constant-power hyperbola; linear interpolation between knots 100 rpm
/// apart exceeds P_max by at most 0.1 %.
pub fn machine_maps() -> MachineMaps {
    let torques = axis(MG_GRID_TORQUE_NM);
    let speeds: Vec<f64> = axis(MG_GRID_SPEED_RPM).into_iter().map(rad_s).collect();
    let (nx, ny) = (torques.len(), speeds.len());
    let mut z: Vec<Option<f64>> = Vec::with_capacity(nx * ny);
    for &t in &torques {
        for &w in &speeds {
            z.push(machine_efficiency(t, w));
        }
    }
    // Undefined columns (ω = 0) first: copy the nearest column with a defined value.
    for j in 0..ny {
        if speeds[j] != 0.0 {
            continue;
        }
        let src = (0..ny).filter(|&k| speeds[k] != 0.0).min_by(|&a, &b| {
            (speeds[a] - speeds[j])
                .abs()
                .total_cmp(&(speeds[b] - speeds[j]).abs())
        });
        if let Some(src) = src {
            for i in 0..nx {
                z[i * ny + j] = z[i * ny + src];
            }
        }
    }
    // Then undefined rows (T = 0): the lower of the rows just below and just above.
    for i in 0..nx {
        if torques[i] != 0.0 {
            continue;
        }
        for j in 0..ny {
            let below = if i > 0 { z[(i - 1) * ny + j] } else { None };
            let above = if i + 1 < nx {
                z[(i + 1) * ny + j]
            } else {
                None
            };
            z[i * ny + j] = match (below, above) {
                (Some(a), Some(b)) => Some(a.min(b)),
                (a, b) => a.or(b),
            };
        }
    }
    let z: Vec<f64> = z.into_iter().map(|v| v.unwrap_or(MG_ETA_FLOOR)).collect();

    let mut cx = vec![0.0, MG_BASE_SPEED_RAD_S];
    let mut n = 1700.0;
    while n <= MG_MAX_SPEED_RPM {
        cx.push(rad_s(n));
        n += 100.0;
    }
    let cy: Vec<f64> = cx.iter().map(|&w| machine_torque_limit_nm(w)).collect();
    MachineMaps {
        efficiency: Grid2::new(torques, speeds, z).expect("machine grid is well formed"),
        torque_curve: Curve1::new(cx, cy).expect("torque curve is well formed"),
    }
}

/// Peak efficiency over the efficiency-map grid points inside the torque envelope (T != 0,
/// ω > 0, |T| <= T_max(ω)): (η, torque N·m, speed rad/s).
pub fn peak_efficiency(maps: &MachineMaps) -> (f64, f64, f64) {
    let g = &maps.efficiency;
    let mut best = (0.0, 0.0, 0.0);
    for (i, &t) in g.x().iter().enumerate() {
        for (j, &w) in g.y().iter().enumerate() {
            if t == 0.0 || w <= 0.0 || t.abs() > maps.torque_curve.eval(w) + 1e-9 {
                continue;
            }
            let eta = g.z()[i * g.y().len() + j];
            if eta > best.0 {
                best = (eta, t, w);
            }
        }
    }
    best
}

// =============================================================================================
// Cell: A123 Systems ANR26650M1 (LiFePO4 / graphite, 26650 cylindrical), fitted to measurements
// =============================================================================================

/// The folder of the measured cell data, relative to the repository root (designs/maps/measured,
/// its README gives the source and licence).
pub const CELL_DATA_DIR: &str = "designs/maps/measured";

/// The ANR26650M1 cell table fitted to the measurements in `data_dir` (crate::cellfit), with the
/// report of the fit (residuals per test, losses over the held-out profile).
pub fn cell_table(data_dir: &Path) -> Result<(CellTable, cellfit::Report)> {
    let data = cellfit::read_data(data_dir)?;
    let fit = cellfit::fit(&data)?;
    let table = fit.table.clone();
    let report = cellfit::Report {
        fit,
        residuals: cellfit::residuals(&table, &data),
        profile_loss_wh: cellfit::profile_loss_wh(&table, &data),
        profile_charge_loss_wh: cellfit::profile_charge_loss_wh(&table, &data),
    };
    Ok((table, report))
}

// =============================================================================================
// CSV writers (the formats of crate::maps; speeds always written in rpm)
// =============================================================================================

/// Formats v with `decimals` decimals, trailing zeros (and a bare '.') removed, "-0" as "0".
fn num(v: f64, decimals: usize) -> String {
    let mut s = format!("{v:.decimals$}");
    if s.contains('.') {
        while s.ends_with('0') {
            s.pop();
        }
        if s.ends_with('.') {
            s.pop();
        }
    }
    if s == "-0" {
        s = "0".to_string();
    }
    s
}

/// The comment lines, each prefixed "# ".
fn comment_block(comments: &[String]) -> String {
    let mut s = String::new();
    for c in comments {
        let _ = writeln!(s, "# {c}");
    }
    s
}

fn write_text(path: &Path, text: &str) -> Result<()> {
    // Atomic, and never over a device node or a FIFO (report::replaceable).
    crate::report::write_atomic(path, |w| std::io::Write::write_all(w, text.as_bytes()))
}

/// Writes a grid as `torque_nm\speed_rpm,<speeds rpm>` then one row per torque; speeds and
/// torques with up to 3 decimals, values with up to `decimals`.
pub fn write_grid_csv(
    path: &Path,
    grid: &Grid2,
    comments: &[String],
    decimals: usize,
) -> Result<()> {
    let mut s = comment_block(comments);
    s.push_str("torque_nm\\speed_rpm");
    for &w in grid.y() {
        let _ = write!(s, ",{}", num(rpm(w), 3));
    }
    s.push('\n');
    for (i, &t) in grid.x().iter().enumerate() {
        s.push_str(&num(t, 3));
        for j in 0..grid.y().len() {
            let _ = write!(s, ",{}", num(grid.z()[i * grid.y().len() + j], decimals));
        }
        s.push('\n');
    }
    write_text(path, &s)
}

/// Writes a curve as `speed_rpm,torque_nm` rows; speeds with up to 3 decimals, torques with up to
/// `decimals`.
pub fn write_curve_csv(
    path: &Path,
    curve: &Curve1,
    comments: &[String],
    decimals: usize,
) -> Result<()> {
    let mut s = comment_block(comments);
    s.push_str("speed_rpm,torque_nm\n");
    for (&w, &t) in curve.x.iter().zip(&curve.y) {
        let _ = writeln!(s, "{},{}", num(rpm(w), 3), num(t, decimals));
    }
    write_text(path, &s)
}

/// Writes a cell table as `soc,ocv_v,r_charge_ohm_at_<I>_a..,r_discharge_ohm_at_<I>_a..` rows
/// (SoC and OCV with up to 4 decimals, currents up to 4, resistances up to 6). The curves must
/// share one SoC axis.
pub fn write_cell_csv(path: &Path, table: &CellTable, comments: &[String]) -> Result<()> {
    let x = &table.ocv_v.x;
    if table
        .r_charge_ohm
        .iter()
        .chain(&table.r_discharge_ohm)
        .any(|c| &c.x != x)
        || table.r_charge_ohm.len() != table.current_a.len()
        || table.r_discharge_ohm.len() != table.current_a.len()
    {
        return Err(Error::output(
            path,
            "the OCV and resistance curves must share one SoC axis, one curve per current",
        ));
    }
    let mut s = comment_block(comments);
    s.push_str("soc,ocv_v");
    for branch in ["charge", "discharge"] {
        for &i in &table.current_a {
            let _ = write!(s, ",r_{branch}_ohm_at_{}_a", num(i, 4));
        }
    }
    // The dynamic columns only where the table has dynamics: a static table is written in the
    // format it was read in.
    let dynamic = table.has_dynamics();
    let arrhenius = table.has_arrhenius();
    if dynamic {
        for name in crate::maps::CELL_DYNAMIC_COLUMNS {
            let _ = write!(s, ",{name}");
        }
    }
    if arrhenius {
        let _ = write!(s, ",{}", crate::maps::CELL_ARRHENIUS_COLUMN);
    }
    s.push('\n');
    for (k, (&soc, &ocv)) in x.iter().zip(&table.ocv_v.y).enumerate() {
        let _ = write!(s, "{},{}", num(soc, 4), num(ocv, 4));
        for c in table.r_charge_ohm.iter().chain(&table.r_discharge_ohm) {
            let _ = write!(s, ",{}", num(c.y[k], 6));
        }
        if dynamic {
            // R1 to 1e-6 Ω, tau to 1e-3 s, M to 1e-6 V, gamma to 1e-4 / Ah.
            for (c, decimals) in table.dynamic_curves().iter().zip([6, 3, 6, 4]) {
                let _ = write!(s, ",{}", num(c.y[k], decimals));
            }
        }
        if arrhenius {
            // E_a / R to 0.1 K.
            let _ = write!(s, ",{}", num(table.r_arrhenius_k().y[k], 1));
        }
        s.push('\n');
    }
    write_text(path, &s)
}

/// The six shipped files, by name.
pub const FILE_NAMES: [&str; 6] = [
    "engine_fuel_gps.csv",
    "engine_full_load.csv",
    "engine_motoring.csv",
    "mg_efficiency.csv",
    "mg_torque_curve.csv",
    "cell_anr26650m1.csv",
];

/// Writes the six map files into `dir` (created if missing): the engine fuel grid, full-load
/// and motoring curves, the machine efficiency grid and torque curve, and the cell table fitted
/// to the measurements in `cell_data`. Returns the report of the cell fit.
pub fn write_all(dir: &Path, cell_data: &Path) -> Result<cellfit::Report> {
    std::fs::create_dir_all(dir).map_err(|e| Error::output(dir, e.to_string()))?;
    let regen = "Generated by hevsweep (src/mapgen.rs); regenerate with `hevsweep gen-maps --out designs/maps`.".to_string();
    let model_note =
        "Not measured: a physical model with stated coefficients (sources and estimates in src/mapgen.rs and designs/maps/README.md).".to_string();

    let engine = engine_maps();
    let (bsfc, bsfc_t, bsfc_w) = min_bsfc_g_per_kwh(&engine);
    write_grid_csv(
        &dir.join(FILE_NAMES[0]),
        &engine.fuel_gps,
        &[
            "Engine fuel mass flow, g/s: rows = crankshaft torque (N.m), columns = engine speed (rpm).".to_string(),
            "Jeep Renegade 4xe 1.3 L turbo petrol (1332 cm3, 96 kW / 270 N.m).".to_string(),
            model_note.clone(),
            "Willans line: fuel power = (P_brake + P_friction + P_pumping) / e_ind; fuel = fuel power / Q_lhv, Q_lhv = 42.7 MJ/kg.".to_string(),
            format!(
                "Friction: fmep = {} + {} N + {} N^2 bar (N in krpm); T_fric = fmep V_d / (4 pi), V_d = {} m3.",
                num(FMEP_A_PA / 1e5, 4),
                num(FMEP_B_PA_PER_KRPM / 1e5, 4),
                num(FMEP_C_PA_PER_KRPM2 / 1e5, 4),
                num(ENGINE_DISPLACEMENT_M3, 6)
            ),
            format!(
                "Pumping: pmep = {} bar at zero torque, falling linearly to 0 at {} N.m.",
                num(PMEP_ZERO_LOAD_PA / 1e5, 4),
                num(PMEP_ZERO_AT_NM, 1)
            ),
            format!(
                "e_ind: {} peak at {} rpm, lower away from it and above {} of full load (knock / enrichment).",
                num(E_IND_PEAK, 4),
                num(E_IND_BEST_KRPM * 1000.0, 0),
                num(E_IND_HIGH_LOAD_START, 2)
            ),
            format!(
                "Minimum BSFC on the grid (0 < T <= full load): {} g/kWh at {} N.m, {} rpm.",
                num(bsfc, 1),
                num(bsfc_t, 1),
                num(rpm(bsfc_w), 0)
            ),
            "Points above the full-load curve are model extrapolations: engine_full_load.csv decides feasibility.".to_string(),
            regen.clone(),
        ],
        5,
    )?;
    write_curve_csv(
        &dir.join(FILE_NAMES[1]),
        &engine.full_load,
        &[
            "Engine full-load torque, N.m, over engine speed (rpm).".to_string(),
            "Rating: 270 N.m from 1850 rpm, 96 kW at 5500 rpm, 6000 rpm maximum.".to_string(),
            "Estimate: the build-up below 1850 rpm, the end of the plateau (3000 rpm) and the power at 4000/5000/6000 rpm (90/94.5/92 kW).".to_string(),
            regen.clone(),
        ],
        2,
    )?;
    write_curve_csv(
        &dir.join(FILE_NAMES[2]),
        &engine.motoring,
        &[
            "Engine motoring (drag) torque with fuel cut and closed throttle, N.m (<= 0), over engine speed (rpm).".to_string(),
            "= -(T_fric + T_pump at zero load), the same friction and pumping model as engine_fuel_gps.csv.".to_string(),
            model_note.clone(),
            regen.clone(),
        ],
        3,
    )?;

    let machine = machine_maps();
    let (eta, eta_t, eta_w) = peak_efficiency(&machine);
    write_grid_csv(
        &dir.join(FILE_NAMES[3]),
        &machine.efficiency,
        &[
            "Rear electric machine + inverter efficiency: rows = signed shaft torque (N.m, < 0 generating), columns = speed (rpm).".to_string(),
            "44 kW / 250 N.m, base speed 176 rad/s (1680.7 rpm), 14000 rpm maximum.".to_string(),
            model_note.clone(),
            format!(
                "Losses L = {} T^2 + {} w^1.5 + {} w^2 + {} W (T in N.m, w in rad/s).",
                num(MG_K_CU_W_PER_NM2, 6),
                num(MG_K_FE_W_PER_RAD_S_1_5, 6),
                num(MG_K_MECH_W_PER_RAD_S2, 8),
                num(MG_P_INV_W, 1)
            ),
            format!(
                "Motoring eta = P / (P + L); generating eta = (|P| - L) / |P|, floored at {}.",
                num(MG_ETA_FLOOR, 3)
            ),
            "The 0 rpm column repeats the 500 rpm column; the 0 N.m row is the lower of the -10 and +10 N.m rows.".to_string(),
            "Points beyond the torque limit (mg_torque_curve.csv) come from the same loss model and are infeasible.".to_string(),
            format!(
                "Peak efficiency inside the torque envelope: {} at {} N.m, {} rpm.",
                num(eta, 4),
                num(eta_t, 1),
                num(rpm(eta_w), 0)
            ),
            regen.clone(),
        ],
        4,
    )?;
    write_curve_csv(
        &dir.join(FILE_NAMES[4]),
        &machine.torque_curve,
        &[
            "Rear electric machine torque limit, N.m, over speed (rpm), the same for motoring and generating.".to_string(),
            "250 N.m to the base speed 44000/250 rad/s (1680.676 rpm), then 44 kW constant power to 14000 rpm.".to_string(),
            regen.clone(),
        ],
        3,
    )?;
    let (cell, report) = cell_table(cell_data)?;
    let currents: Vec<String> = cell.current_a.iter().map(|i| num(*i, 4)).collect();
    write_cell_csv(
        &dir.join(FILE_NAMES[5]),
        &cell,
        &[
            "A123 Systems ANR26650M1 LiFePO4 cell, 2.3 Ah, fresh: OCV (V), R0 (ohm) for charge and discharge, one RC branch, a one-state hysteresis".to_string(),
            "and the resistances' Arrhenius factor exp(E (1/T - 1/298.15 K)) (MODEL.md 4.24, 4.27 to 4.31), over SoC; R0 the same at every current.".to_string(),
            "Fitted to measurements of the 2.5 Ah ANR26650M1-B (A123 26650 M1B LAB dataset, Mendeley Data doi 10.17632/p8kf893yv3.1, CC BY 4.0;".to_string(),
            format!(
                "files in designs/maps/measured): capacity {} Ah from the CC-CV charges, currents scaled by C-rate (x 2.3 / {}), resistances x {} / 2.3.",
                num(report.fit.capacity_ah, 4),
                num(report.fit.capacity_ah, 4),
                num(report.fit.capacity_ah, 4)
            ),
            format!(
                "One column at {} A (the 20 A pulses). OCV: the C/30 discharge curve plus M; M = {} x half the C/30 charge-discharge gap.",
                currents.join(", "),
                num(report.fit.params.hyst_share, 4)
            ),
            "R0, R1, tau, gamma, E and M's share from the pulse test; R0 and R1 levelled to the drive-cycle test's C/1 discharge. Method: src/cellfit.rs, designs/maps/README.md.".to_string(),
            regen,
        ],
    )?;
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::maps::{load_cell_table, load_engine, load_machine};
    use std::path::PathBuf;

    fn shipped(name: &str) -> PathBuf {
        PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/designs/maps")).join(name)
    }

    #[test]
    fn willans_fuel_hand_worked() {
        // T = 100 N·m at 2000 rpm.
        // ω = 2000 π / 30 = 209.4395102 rad/s; N = 2 krpm.
        // fmep = 0.75 + 0.12 x 2 + 0.045 x 4 = 1.17 bar = 117000 Pa;
        // T_fric = 117000 x 1.332e-3 / (4π) = 155.844 / 12.5663706 = 12.40167 N·m.
        // pmep = 0.45 bar x (1 - 100/130) = 45000 x 0.2307692 = 10384.6 Pa;
        // T_pump = 10384.6 x 1.332e-3 / (4π) = 13.8323 / 12.5663706 = 1.10074 N·m.
        // T_max(2000 rpm) = 270 (plateau): load 0.37 < 0.75, no knock/enrichment term;
        // e_ind = 0.38 x (1 - 0.0105 x (2 - 2.5)²) = 0.38 x 0.997375 = 0.3790025.
        // fuel power = (100 + 12.40167 + 1.10074) x 209.4395 / 0.3790025
        //            = 113.50241 x 209.4395 / 0.3790025 = 23771.89 / 0.3790025 = 62722.2 W;
        // mdot = 62722.2 / 42700 = 1.46890 g/s.
        let fl = engine_full_load();
        let w = 2000.0 * PI / 30.0;
        assert!((engine_friction_torque_nm(w) - 12.40167).abs() < 1e-5);
        assert!((engine_pumping_torque_nm(100.0) - 1.10074).abs() < 1e-5);
        assert!((engine_indicated_efficiency(100.0, w, &fl) - 0.3790025).abs() < 1e-9);
        let mdot = engine_fuel_gps(100.0, w, &fl);
        assert!((mdot - 1.46890).abs() < 1e-5, "mdot = {mdot}");
        // BSFC there: 1.46890 / (100 x 209.4395) x 3.6e6 = 252.5 g/kWh.
        assert!((mdot / (100.0 * w) * 3.6e6 - 252.5).abs() < 0.05);
        // The grid node (100 N·m, 2000 rpm) holds the same value.
        assert!((engine_maps().fuel_gps.eval(100.0, w) - mdot).abs() < 1e-12);
        // Near full load at 2000 rpm the knock term applies: load = 260 / 270 = 0.963,
        // high = (0.963 - 0.75) / 0.25 = 0.85185, knock = (3500 - 2000) / 1500 = 1 (full);
        // e_ind = 0.3790025 x (1 - 0.85185 x 0.06) = 0.3790025 x 0.948889 = 0.3596316.
        assert!((engine_indicated_efficiency(260.0, w, &fl) - 0.3596316).abs() < 1e-6);
    }

    #[test]
    fn min_bsfc_in_range_and_idle_fuel_positive() {
        let e = engine_maps();
        let (bsfc, t, w) = min_bsfc_g_per_kwh(&e);
        assert!(
            (230.0..=250.0).contains(&bsfc),
            "min BSFC {bsfc} g/kWh at {t} N·m, {} rpm",
            rpm(w)
        );
        // The best point lies at a realistic place: mid-to-high load, 1500..4000 rpm.
        assert!(
            t >= 150.0 && (1500.0..=4000.0).contains(&rpm(w)),
            "at {t} N·m, {} rpm",
            rpm(w)
        );
        // Idle (800 rpm, T = 0): fuel positive and plausible (0.05..0.2 g/s, 0.25..1 L/h).
        let idle = e.fuel_gps.eval(0.0, rad_s(800.0));
        assert!(idle > 0.05 && idle < 0.2, "idle fuel {idle} g/s");
        // Fuel rises with torque at every speed and with speed at every torque.
        let g = &e.fuel_gps;
        let ny = g.y().len();
        for i in 0..g.x().len() {
            for j in 0..ny {
                assert!(g.z()[i * ny + j] > 0.0);
                if i > 0 {
                    assert!(g.z()[i * ny + j] > g.z()[(i - 1) * ny + j]);
                }
                if j > 0 {
                    assert!(g.z()[i * ny + j] > g.z()[i * ny + j - 1]);
                }
            }
        }
    }

    #[test]
    fn full_load_and_motoring_shape() {
        let e = engine_maps();
        let fl = &e.full_load;
        assert_eq!(fl.eval(rad_s(1850.0)), 270.0);
        assert_eq!(fl.eval(rad_s(2500.0)), 270.0);
        // Peak power 96 kW at 5500 rpm: check on a fine speed sweep.
        let mut best = (0.0, 0.0);
        let mut n = 800.0;
        while n <= 6000.0 {
            let p = fl.eval(rad_s(n)) * rad_s(n);
            if p > best.0 {
                best = (p, n);
            }
            n += 10.0;
        }
        assert!(
            (best.0 - 96_000.0).abs() < 1.0 && best.1 == 5500.0,
            "peak {best:?}"
        );
        assert!(fl.y.iter().all(|&t| (0.0..=270.0).contains(&t)));
        // Motoring: -(T_fric + T_pump(0)) at each speed, negative, growing with speed.
        // At 800 rpm: fmep = 0.75 + 0.096 + 0.0288 = 0.8748 bar, + 0.45 bar pumping = 1.3248 bar;
        // T = 132480 x 1.332e-3 / (4π) = 14.0425 N·m.
        assert!((e.motoring.eval(rad_s(800.0)) + 14.0425).abs() < 1e-3);
        for k in 1..e.motoring.y.len() {
            assert!(e.motoring.y[k] < e.motoring.y[k - 1] && e.motoring.y[k] < 0.0);
        }
    }

    #[test]
    fn machine_efficiency_hand_worked() {
        // T = 100 N·m at 3000 rpm: ω = 100π = 314.159265 rad/s, P = 31415.93 W.
        // L = 0.08 x 100² + 0.14 x 314.159265^1.5 + 3e-5 x 314.159265² + 400
        //   = 800 + 0.14 x 5568.328 + 3e-5 x 98696.04 + 400 = 800 + 779.566 + 2.96088 + 400
        //   = 1982.527 W.
        // Motoring: η = 31415.93 / (31415.93 + 1982.53) = 31415.93 / 33398.45 = 0.940640.
        // Generating: η = (31415.93 - 1982.53) / 31415.93 = 29433.40 / 31415.93 = 0.936894.
        let w = 3000.0 * PI / 30.0;
        assert!((machine_loss_w(100.0, w) - 1982.527).abs() < 1e-3);
        assert!((machine_efficiency(100.0, w).unwrap() - 0.940640).abs() < 1e-6);
        assert!((machine_efficiency(-100.0, w).unwrap() - 0.936894).abs() < 1e-6);
        // The same point on the map (a grid node: 100 N·m, 3000 rpm).
        let m = machine_maps();
        assert!((m.efficiency_at(100.0, w) - 0.940640).abs() < 1e-6);
        assert!((m.efficiency_at(-100.0, w) - 0.936894).abs() < 1e-6);
        // Generating at 10 N·m, 500 rpm: ω = 52.36 rad/s, P = 523.60 W,
        // L = 8 + 0.14 x 52.36^1.5 + 3e-5 x 52.36² + 400 = 8 + 0.14 x 378.877 + 0.0822 + 400
        //   = 8 + 53.043 + 0.082 + 400 = 461.125 W; η = (523.60 - 461.125) / 523.60 = 0.11932.
        assert!((m.efficiency_at(-10.0, rad_s(500.0)) - 0.11932).abs() < 1e-5);
        // Generating 1 N·m at 10 rad/s: 10 W in against 400 W of losses: floored.
        assert_eq!(machine_efficiency(-1.0, 10.0), Some(MG_ETA_FLOOR));
        // Undefined where no power flows.
        assert_eq!(machine_efficiency(0.0, 100.0), None);
        assert_eq!(machine_efficiency(50.0, 0.0), None);
    }

    #[test]
    fn machine_peak_efficiency_in_range() {
        let m = machine_maps();
        let (eta, t, w) = peak_efficiency(&m);
        assert!(
            (0.93..=0.95).contains(&eta),
            "peak {eta} at {t} N·m, {} rpm",
            rpm(w)
        );
        // The rated point (250 N·m at base speed) is less efficient than the peak, as in real machines.
        let rated = machine_efficiency(250.0, MG_BASE_SPEED_RAD_S).unwrap();
        assert!(rated > 0.8 && rated < eta - 0.03, "rated {rated}");
    }

    #[test]
    fn energy_sense_at_every_map_point() {
        // Motoring draws more electrical power than it delivers (P_el = T ω / η > T ω, 4.21);
        // generating returns less than it takes (|P_el| = |T ω| η < |T ω|, 4.22). Checked at every
        // grid node and between nodes.
        let m = machine_maps();
        let g = &m.efficiency;
        let check = |t: f64, w: f64| {
            let eta = m.efficiency_at(t, w);
            assert!(eta > 0.0 && eta < 1.0, "eta {eta} at {t}, {w}");
            let p_mech = t * w;
            if p_mech > 0.0 {
                assert!(p_mech / eta > p_mech);
            } else if p_mech < 0.0 {
                assert!((p_mech * eta).abs() < p_mech.abs());
            }
        };
        for &t in g.x() {
            for &w in g.y() {
                check(t, w);
            }
        }
        for k in 0..g.x().len() - 1 {
            for l in 0..g.y().len() - 1 {
                check(
                    0.5 * (g.x()[k] + g.x()[k + 1]),
                    0.5 * (g.y()[l] + g.y()[l + 1]),
                );
            }
        }
        // And the loaded shipped map (rounded to 4 decimals) keeps the sense.
        let shipped = load_machine(
            &shipped("mg_efficiency.csv"),
            &shipped("mg_torque_curve.csv"),
        )
        .unwrap();
        assert!(shipped.efficiency.z().iter().all(|&e| e > 0.0 && e < 1.0));
        // Generating is never better than motoring at the same |T|, ω: (P - L)/P <= P/(P + L).
        let ny = g.y().len();
        let nx = g.x().len();
        for i in 0..nx / 2 {
            for j in 0..ny {
                assert_eq!(g.x()[i], -g.x()[nx - 1 - i]);
                assert!(g.z()[i * ny + j] <= g.z()[(nx - 1 - i) * ny + j]);
            }
        }
    }

    #[test]
    fn machine_zero_row_and_column_rule() {
        let m = machine_maps();
        let g = &m.efficiency;
        let ny = g.y().len();
        let row = |t: f64| g.x().iter().position(|&x| x == t).unwrap();
        let (r0, rm, rp) = (row(0.0), row(-10.0), row(10.0));
        for j in 0..ny {
            // T = 0: the lower of the ±10 N·m rows (the generating one).
            assert_eq!(
                g.z()[r0 * ny + j],
                g.z()[rm * ny + j].min(g.z()[rp * ny + j])
            );
            assert_eq!(g.z()[r0 * ny + j], g.z()[rm * ny + j]);
        }
        for i in 0..g.x().len() {
            // ω = 0 column = the 500 rpm column.
            assert_eq!(g.y()[0], 0.0);
            assert_eq!(g.z()[i * ny], g.z()[i * ny + 1]);
        }
    }

    #[test]
    fn machine_torque_curve_shape() {
        let c = machine_maps().torque_curve;
        assert_eq!(c.eval(0.0), 250.0);
        assert_eq!(c.eval(MG_BASE_SPEED_RAD_S), 250.0);
        assert!((c.eval(rad_s(14000.0)) * rad_s(14000.0) - 44_000.0).abs() < 1e-6);
        // At and between knots the power stays within 0.1 % of 44 kW above base speed.
        let mut n = 1681.0;
        while n <= 14000.0 {
            let w = rad_s(n);
            let p = c.eval(w) * w;
            assert!(
                (44_000.0 * 0.999..=44_000.0 * 1.001).contains(&p),
                "{p} W at {n} rpm"
            );
            n += 7.0;
        }
    }

    fn measured() -> PathBuf {
        PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/")).join(CELL_DATA_DIR)
    }

    #[test]
    fn fitted_cell_table_shape_and_residuals() {
        let (c, report) = cell_table(&measured()).unwrap();
        let residuals = &report.residuals;
        let fit = &report.fit;
        // Flat plateau 3.2-3.35 V between 20 % and 90 %, steep fall below 10 %, rise near full.
        let mut s = 0.2;
        while s <= 0.9 {
            let v = c.ocv_v.eval(s);
            assert!((3.2..=3.36).contains(&v), "OCV {v} at {s}");
            s += 0.01;
        }
        assert!(c.ocv_v.eval(0.1) - c.ocv_v.eval(0.0) > 0.3);
        assert!(c.ocv_v.eval(1.0) - c.ocv_v.eval(0.95) > 0.1);
        // The capacity of the CC-CV charges: 2.42 to 2.45 Ah charged from SoC 0.013 to 0.020,
        // 2.47 to 2.49 Ah each, against the OCV test's 2.591 Ah at C/30.
        assert!(
            (2.47..=2.49).contains(&fit.capacity_ah),
            "{}",
            fit.capacity_ah
        );
        // One column at the 20 A pulse current, scaled by C-rate.
        assert_eq!(c.current_a.len(), 1);
        assert!((c.current_a[0] - 20.0 * 2.3 / fit.capacity_ah).abs() < 1e-12);
        // The shape: a current step of the pulse test's cell is about 10 to 11 mOhm measured (the
        // data README), x Q / 2.3 here, at the pulse train's 26 to 32 °C; the RC branch builds
        // the 10 s drop of about 14.7 mOhm and the 1 C one of 27 to 30 mOhm; E_a between 15 and
        // 50 kJ/mol, as cells' resistances show; M a share of the C/30 half-gap.
        let sh = &fit.shape;
        for r0 in [sh.r0_discharge_ohm, sh.r0_charge_ohm] {
            assert!((0.009..=0.014).contains(&r0), "{sh:?}");
        }
        assert!(
            (0.012..=0.03).contains(&sh.r1_ohm) && (10.0..=100.0).contains(&sh.tau_s),
            "{sh:?}"
        );
        assert!((1800.0..=6000.0).contains(&sh.arrhenius_k), "{sh:?}");
        assert!(
            (0.0..=1.0).contains(&sh.hyst_share) && sh.gamma_per_ah > 0.0,
            "{sh:?}"
        );
        assert!(fit.shape_rms_mv < 8.0, "{}", fit.shape_rms_mv);
        // The drive-cycle test's cell steps 13.65 against 11.31 mOhm at the end of the same
        // C/1 discharge: about 1.21 x the pulse test's R0.
        assert!((1.15..=1.25).contains(&fit.level.0), "{:?}", fit.level);
        assert!((0.8..=1.25).contains(&fit.level.1), "{:?}", fit.level);
        // The table is the fit's, with the dynamics and the temperature term.
        assert!(c.has_dynamics() && c.has_arrhenius());
        let d = c.dynamics_at(0.5, 1.0);
        assert!((d.r1_ohm - fit.params.r1_ohm).abs() < 1e-15);
        let (ch, dis) = c.resistances_at(0.5);
        assert_eq!(
            (ch[0], dis[0]),
            (fit.params.r0_charge_ohm, fit.params.r0_discharge_ohm)
        );
        // Issue goals on the held-out current profile: voltage RMS at most 15 mV, the energy
        // lost in its charge pulses within 10 % of the measurement.
        let row = |name: &str| residuals.iter().find(|r| r.test == name).unwrap();
        let held = row("drive-cycle test: current profile");
        assert!(
            held.role == cellfit::Role::HeldOut && held.samples > 3000 && held.rms_mv <= 15.0,
            "{held:?}"
        );
        let (measured, model) = report.profile_charge_loss_wh;
        assert!((model / measured - 1.0).abs() <= 0.10, "{measured} {model}");
        let (measured, model) = report.profile_loss_wh;
        assert!((model / measured - 1.0).abs() <= 0.10, "{measured} {model}");
        assert!(row("drive-cycle test: C/1 discharge").rms_mv < 15.0);
    }

    #[test]
    fn bad_cell_data_names_the_file_and_line() {
        let dir = tempfile::tempdir().unwrap();
        for f in std::fs::read_dir(measured()).unwrap() {
            let f = f.unwrap().path();
            std::fs::copy(&f, dir.path().join(f.file_name().unwrap())).unwrap();
        }
        let bad = dir.path().join(cellfit::PULSE_FILE);
        std::fs::write(&bad, "time_s,step,current_a,voltage_v,chg_ah,dis_ah,temp_c\n1,1,0,3.5,0,0,25\n2,1,0,x,0,0,25\n").unwrap();
        let msg = cell_table(dir.path()).unwrap_err().to_string();
        assert!(
            msg.contains(cellfit::PULSE_FILE) && msg.contains("line 3: voltage_v 'x'"),
            "{msg}"
        );
        std::fs::write(
            &bad,
            "time_s,step,current_a,volts,chg_ah,dis_ah\n1,1,0,3.5,0,0\n",
        )
        .unwrap();
        let msg = cell_table(dir.path()).unwrap_err().to_string();
        assert!(msg.contains("no column 'voltage_v'"), "{msg}");
        std::fs::remove_file(dir.path().join(cellfit::OCV_FILE)).unwrap();
        let msg = cell_table(dir.path()).unwrap_err().to_string();
        assert!(
            msg.contains(cellfit::OCV_FILE) && msg.contains("cannot read"),
            "{msg}"
        );
    }

    #[test]
    fn number_format() {
        assert_eq!(num(800.0000000000001, 3), "800");
        assert_eq!(num(1680.6761, 3), "1680.676");
        assert_eq!(num(0.12340, 5), "0.1234");
        assert_eq!(num(-0.000001, 3), "0");
        assert_eq!(num(-14.04249, 3), "-14.042");
        assert_eq!(num(250.0, 3), "250");
    }

    #[test]
    fn writers_round_trip_through_loaders() {
        let dir = tempfile::tempdir().unwrap();
        write_all(dir.path(), &measured()).unwrap();
        let p = |n: &str| dir.path().join(n);
        let e = load_engine(&p(FILE_NAMES[0]), &p(FILE_NAMES[1]), &p(FILE_NAMES[2])).unwrap();
        let m = load_machine(&p(FILE_NAMES[3]), &p(FILE_NAMES[4])).unwrap();
        let c = load_cell_table(&p(FILE_NAMES[5])).unwrap();
        let (ge, gm, (gc, _)) = (
            engine_maps(),
            machine_maps(),
            cell_table(&measured()).unwrap(),
        );
        let close = |a: &[f64], b: &[f64], tol: f64| {
            assert_eq!(a.len(), b.len());
            for (x, y) in a.iter().zip(b) {
                assert!((x - y).abs() <= tol * (1.0 + y.abs()), "{x} vs {y}");
            }
        };
        close(e.fuel_gps.x(), ge.fuel_gps.x(), 1e-12);
        close(e.fuel_gps.y(), ge.fuel_gps.y(), 1e-9);
        close(e.fuel_gps.z(), ge.fuel_gps.z(), 5e-6);
        close(&e.full_load.y, &ge.full_load.y, 5e-3);
        close(&e.motoring.y, &ge.motoring.y, 5e-4);
        close(m.efficiency.z(), gm.efficiency.z(), 5e-5);
        close(&m.torque_curve.x, &gm.torque_curve.x, 1e-6);
        close(&m.torque_curve.y, &gm.torque_curve.y, 5e-4);
        close(&c.ocv_v.x, &gc.ocv_v.x, 1e-12);
        close(&c.ocv_v.y, &gc.ocv_v.y, 5e-5);
        close(&c.current_a, &gc.current_a, 5e-5);
        for (a, b) in c
            .r_charge_ohm
            .iter()
            .chain(&c.r_discharge_ohm)
            .zip(gc.r_charge_ohm.iter().chain(&gc.r_discharge_ohm))
        {
            close(&a.y, &b.y, 5e-7);
        }
    }

    #[test]
    fn committed_files_match_regeneration() {
        let dir = tempfile::tempdir().unwrap();
        write_all(dir.path(), &measured()).unwrap();
        for name in FILE_NAMES {
            let fresh = std::fs::read(dir.path().join(name)).unwrap();
            let committed = std::fs::read(shipped(name))
                .unwrap_or_else(|e| panic!("cannot read committed designs/maps/{name}: {e}"));
            assert!(
                fresh == committed,
                "designs/maps/{name} differs from what write_all produces: regenerate with `hevsweep gen-maps --out designs/maps`"
            );
        }
    }

    #[test]
    fn shipped_files_load() {
        let e = load_engine(
            &shipped("engine_fuel_gps.csv"),
            &shipped("engine_full_load.csv"),
            &shipped("engine_motoring.csv"),
        )
        .unwrap();
        let m = load_machine(
            &shipped("mg_efficiency.csv"),
            &shipped("mg_torque_curve.csv"),
        )
        .unwrap();
        let c = load_cell_table(&shipped("cell_anr26650m1.csv")).unwrap();
        // Speeds arrive in rad/s: the engine grid runs 800..6000 rpm = 83.78..628.32 rad/s.
        assert!((e.fuel_gps.y()[0] - rad_s(800.0)).abs() < 1e-9);
        assert!((e.fuel_gps.y()[e.fuel_gps.y().len() - 1] - rad_s(6000.0)).abs() < 1e-9);
        assert!((m.efficiency.y()[m.efficiency.y().len() - 1] - rad_s(14000.0)).abs() < 1e-9);
        // The signed machine map starts below zero: efficiency_at reads signed torque.
        assert!(m.efficiency.x()[0] < 0.0);
        let (bsfc, _, _) = min_bsfc_g_per_kwh(&e);
        assert!((230.0..=250.0).contains(&bsfc));
        let (eta, _, _) = peak_efficiency(&m);
        assert!((0.93..=0.95).contains(&eta));
        assert_eq!(c.ocv_v.x[0], 0.0);
        assert_eq!(c.ocv_v.x[c.ocv_v.x.len() - 1], 1.0);
    }
}
