//! Per-variant figures from a run's totals (MODEL.md "What a run reports"), and their CSV form.

use serde::Serialize;

use crate::cycle::Cycle;
use crate::sweep::Variant;
use crate::model::{aging, battery, Powertrain};
use crate::params::Params;
use crate::run::RunEnd;

const J_PER_KWH: f64 = 3.6e6;

/// One row of results.csv (`Default`: the row of no run, whose field names give the header).
#[derive(Clone, Debug, Default, Serialize, PartialEq)]
pub struct Outcome {
    pub variant: usize,
    pub name: String,
    pub cycle: String,
    pub n_series: f64,
    pub n_parallel: f64,
    pub front_final_drive: f64,
    pub rear_final_drive: f64,
    pub s: f64,
    pub alpha_g_per_ah: f64,
    pub soc_initial: f64,
    pub cell_temp_c: f64,
    pub fuel_g: f64,
    pub fuel_l_per_100km: f64,
    pub elec_kwh: f64,
    pub elec_kwh_per_100km: f64,
    pub soc_final: f64,
    pub delta_soc: f64,
    /// The lowest SoC of the run (its start included).
    pub soc_lowest: f64,
    pub wheel_pos_kwh: f64,
    pub wheel_neg_kwh: f64,
    pub regen_kwh: f64,
    pub brake_kwh: f64,
    pub ah_cell: f64,
    pub ah_eff_cell: f64,
    pub cycles_to_eol: f64,
    pub km_to_eol: f64,
    pub peak_c_rate: f64,
    pub unmet_steps: u32,
    pub engine_starts: u32,
    pub pack_kwh: f64,
    pub mass_kg: f64,
    pub distance_km: f64,
    /// The variant's performance figures (`crate::performance`, docs/MODEL.md (P.1) to (P.5)).
    pub t_0_100_s: f64,
    pub ev_top_speed_kmh: f64,
    pub max_launch_grade_pct: f64,
    pub pack_power_kw_at_soc_min: f64,
}

pub fn outcome(
    variant: usize,
    name: &str,
    cycle: &str,
    distance_m: f64,
    pt: &Powertrain,
    p: &Params,
    end: &RunEnd,
) -> Outcome {
    let a = &end.acc;
    let km = distance_m / 1000.0;
    // Per-distance figures of a cycle that covers no distance are undefined: NaN, not 0.
    let per_100km = |x: f64| if km > 0.0 { x / km * 100.0 } else { f64::NAN };
    let gamma_nom = aging::gamma_ah(p.c_nom, p.t_nom_k, p.eol_loss_pct);
    let perf = crate::performance::performance(pt, p);
    // N_eol = Gamma_nom / A_eff (repetitions of this cycle); infinite when the cell never moved.
    let cycles_to_eol = if a.ah_eff_cell > 0.0 {
        gamma_nom / a.ah_eff_cell
    } else {
        f64::INFINITY
    };
    Outcome {
        variant,
        name: name.to_string(),
        cycle: cycle.to_string(),
        n_series: p.n_series,
        n_parallel: p.n_parallel,
        front_final_drive: p.front_final_drive,
        rear_final_drive: p.rear_final_drive,
        s: p.s,
        alpha_g_per_ah: p.alpha_g_per_ah,
        soc_initial: p.soc_initial,
        cell_temp_c: p.cell_temp_k - crate::params::KELVIN_OFFSET,
        fuel_g: a.fuel_g,
        fuel_l_per_100km: per_100km(a.fuel_g / 1000.0 / p.fuel_density_kg_per_l),
        elec_kwh: a.batt_j / J_PER_KWH,
        elec_kwh_per_100km: per_100km(a.batt_j / J_PER_KWH),
        soc_final: end.state.soc,
        delta_soc: end.state.soc - p.soc_initial,
        soc_lowest: a.soc_lowest.min(p.soc_initial),
        wheel_pos_kwh: a.wheel_pos_j / J_PER_KWH,
        wheel_neg_kwh: a.wheel_neg_j / J_PER_KWH,
        regen_kwh: a.regen_j / J_PER_KWH,
        brake_kwh: a.brake_j / J_PER_KWH,
        ah_cell: a.ah_cell,
        ah_eff_cell: a.ah_eff_cell,
        cycles_to_eol,
        km_to_eol: if km > 0.0 {
            cycles_to_eol * km
        } else {
            f64::NAN
        },
        peak_c_rate: a.peak_c_rate,
        unmet_steps: a.unmet_steps,
        engine_starts: a.engine_starts,
        pack_kwh: battery::pack_kwh(&pt.cell, p.n_series, p.n_parallel, p.cell_capacity_ah),
        mass_kg: p.vehicle_mass_kg(),
        distance_km: km,
        t_0_100_s: perf.t_0_100_s,
        ev_top_speed_kmh: perf.ev_top_speed_kmh,
        max_launch_grade_pct: perf.max_launch_grade_pct,
        pack_power_kw_at_soc_min: perf.pack_power_kw_at_soc_min,
    }
}

/// The rows of `vars` from their run ends over `cycle` (variant i: index i, `vars[i]`'s name and
/// parameters): the one function every path and controller builds results rows with.
pub fn outcomes(pt: &Powertrain, vars: &[Variant], cycle: &Cycle, ends: &[RunEnd]) -> Vec<Outcome> {
    use rayon::prelude::*;
    let d = cycle.distance_m();
    // In parallel: each row computes its variant's performance figures.
    vars.par_iter()
        .zip(ends.par_iter())
        .enumerate()
        .map(|(i, (v, e))| outcome(i, &v.name, &cycle.name, d, pt, &v.params, e))
        .collect()
}

/// One row of a single-variant trace (MODEL.md "What a run reports": t, v, T_wh, gear, u, T_ice,
/// omega_ice, T_mg, omega_mg, P_batt, I, SoC, mdot_f, c, sigma), with every energy-balance term.
#[derive(Clone, Debug, Default, Serialize)]
pub struct TraceRow {
    pub t_s: f64,
    pub dt_s: f64,
    pub v_mps: f64,
    pub a_mps2: f64,
    pub grade: f64,
    pub t_wh_nm: f64,
    pub gear: u32,
    pub u: f64,
    pub t_ice_nm: f64,
    pub w_ice_rad_s: f64,
    pub t_mg_nm: f64,
    pub w_mg_rad_s: f64,
    pub p_mg_w: f64,
    pub p_batt_w: f64,
    pub i_a: f64,
    pub soc: f64,
    pub mdot_gps: f64,
    pub c_rate: f64,
    pub sigma: f64,
    pub h_gps: f64,
    pub candidate: u32,
    pub unmet: bool,
    pub e_ice_j: f64,
    pub e_chem_j: f64,
    pub e_wheel_j: f64,
    pub e_drive_loss_j: f64,
    pub e_mg_loss_j: f64,
    pub e_batt_loss_j: f64,
    pub e_aux_j: f64,
    pub e_brake_j: f64,
    pub e_slip_j: f64,
}

impl TraceRow {
    pub fn new(s: &crate::cpu::TraceStep) -> TraceRow {
        let c = &s.choice;
        TraceRow {
            t_s: s.t_s,
            dt_s: s.input.dt_s,
            v_mps: s.input.v_mps,
            a_mps2: s.input.a_mps2,
            grade: s.input.grade,
            t_wh_nm: c.t_wh,
            gear: c.gear,
            u: c.u,
            t_ice_nm: c.t_ice,
            w_ice_rad_s: c.w_ice,
            t_mg_nm: c.t_mg,
            w_mg_rad_s: c.w_mg,
            p_mg_w: c.p_mg_w,
            p_batt_w: c.p_batt_w,
            i_a: c.i_a,
            // As the run holds it (ecms::apply): inside [0, 1].
            soc: c.soc_next.clamp(0.0, 1.0),
            mdot_gps: c.mdot_gps,
            c_rate: c.c_rate,
            sigma: c.sigma,
            h_gps: c.h,
            candidate: c.index,
            unmet: s.unmet,
            e_ice_j: c.e_ice_j,
            e_chem_j: c.e_chem_j,
            e_wheel_j: c.e_wheel_j,
            e_drive_loss_j: c.e_drive_loss_j,
            e_mg_loss_j: c.e_mg_loss_j,
            e_batt_loss_j: c.e_batt_loss_j,
            e_aux_j: c.e_aux_j,
            e_brake_j: c.e_brake_j,
            e_slip_j: c.e_slip_j,
        }
    }
}
