//! The WLTP procedure for off-vehicle-charging hybrids (EU 2017/1151 Annex XXI Sub-Annex 8,
//! UN GTR 15; docs/MODEL.md "The PHEV procedure"), and battery life under daily use.
//!
//! The procedure is a driver over the single-cycle engine: every test is a sequence of phase
//! segments, and each segment is one call of the caller's simulator (the CPU path, the GPU path
//! or a test double) for all the variants still driving, started from the SoC each ended the last
//! segment with. Both backends therefore run the procedure in lockstep, a variant that has finished
//! its test is no longer dispatched, and the rules (break-off, weighting, corrections) are written
//! once, here, in f64.
//!
//! Per variant:
//! 1. Charge-sustaining (CS) test: from `soc_cs`, the energy manager's reference at `soc_cs`, s
//!    calibrated so that the cycle ends where it started (`study::calibrate`).
//! 2. Charge-depleting (CD) test: from `soc_max`, with the calibrated s, cycle after cycle until the
//!    first cycle whose relative electric energy change REEC = |dE_REESS| / E_cycle is below 0.04
//!    (the confirmation cycle; the one before it is the transition cycle), or until
//!    `max_cd_cycles` (then `cd_capped`).
//! 3. Figures: AER, EAER, R_CDC, the utility-factor weighted fuel, CO2 and grid energy from the
//!    per-phase figures, and with a `[use]` section the years to end of life under daily driving.

use serde::Serialize;

use crate::calibrate::{calibrate, curve_mean};
use crate::climate::Climate;
use crate::config::{Charger, Procedure, Settings, Use};
use crate::cycle::Cycle;
use crate::error::Result;
use crate::model::Powertrain;
use crate::model::{aging, battery, thermal};
use crate::params::Params;
use crate::run::RunEnd;

/// The break-off threshold of the CD test: a cycle with REEC below it is the confirmation cycle.
pub const REEC_BREAK_OFF: f64 = 0.04;

/// The utility-factor coefficients C_1..C_10 (Sub-Annex 8 Appendix 5, table A8.App5/1).
pub const UF_COEFFICIENTS: [f64; 10] = [
    26.25, -38.94, -631.05, 5964.83, -25095.0, 60380.2, -87517.0, 75513.8, -35749.0, 7154.94,
];

/// The utility factor at distance d (Sub-Annex 8 Appendix 5 paragraph 3):
/// UF(d) = 1 - exp(-sum_{i=1..10} C_i (d / d_n)^i), with d clamped to [0, d_n].
pub fn utility_factor(d_km: f64, dn_km: f64) -> f64 {
    let x = (d_km / dn_km).clamp(0.0, 1.0);
    let mut sum = 0.0;
    let mut xi = 1.0;
    for c in UF_COEFFICIENTS {
        xi *= x;
        sum += c * xi;
    }
    1.0 - (-sum).exp()
}

/// One phase of the CD test as driven by one variant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PhaseRecord {
    /// 1-based cycle number and the phase number within the cycle.
    pub cycle: u32,
    pub phase: u32,
    pub distance_m: f64,
    pub fuel_g: f64,
    /// Pack terminal energy drawn (J, > 0 discharging): dE_REESS of the phase.
    pub batt_j: f64,
    /// Positive wheel energy of the run (J).
    pub wheel_pos_j: f64,
    /// The phase's cycle energy demand as the regulation defines it (J, `cycle_energy_j`): the
    /// target trace at the variant's road load and test mass, whatever the run did.
    pub e_cycle_j: f64,
    pub ah_eff_cell: f64,
    pub soc_end: f64,
    /// Distance into the phase of its first fuel-burning step (m), +inf when none.
    pub fire_m: f64,
    pub unmet_steps: u32,
    /// The pack's temperature over the phase: its time integral (K s), the phase's duration (s)
    /// and its highest (K); the end state, which the next phase starts from.
    pub temp_ks: f64,
    pub time_s: f64,
    pub temp_peak_k: f64,
    pub end: crate::ecms::State,
}

/// One variant's run of the procedure.
#[derive(Clone, Debug, PartialEq)]
pub struct WltpRun {
    /// The variant as the tests ran it: reference `soc_cs`, gain `kp`, calibrated s, and
    /// `soc_initial` = `soc_cs` (the CS test's start).
    pub params: Params,
    /// The CS test.
    pub cs: RunEnd,
    pub calibrated: bool,
    pub iterations: u32,
    /// Every phase driven in the CD test, the confirmation cycle included.
    pub cd: Vec<PhaseRecord>,
    /// Phases per cycle.
    pub phases_per_cycle: usize,
    /// The confirmation cycle (1-based); None when the test was capped.
    pub confirmation: Option<u32>,
}

impl WltpRun {
    /// The pack's mean and highest temperature over the CD test's phases (°C; the start's
    /// temperature is in the highest).
    pub fn cd_temps_c(&self) -> (f64, f64) {
        let (ks, s) = self
            .cd
            .iter()
            .fold((0.0, 0.0), |(k, t), r| (k + r.temp_ks, t + r.time_s));
        let start = crate::ecms::State::initial(&self.params).cell_temp_k;
        let peak = self.cd.iter().map(|r| r.temp_peak_k).fold(start, f64::max);
        let c = crate::params::KELVIN_OFFSET;
        (
            crate::results::mean_temp_k(&self.params, ks, s) - c,
            peak - c,
        )
    }

    /// Cycles driven in the CD test (the confirmation cycle included).
    pub fn cycles_driven(&self) -> u32 {
        self.cd.last().map_or(0, |r| r.cycle)
    }

    /// The transition cycle n: the one before the confirmation cycle, or every cycle driven when
    /// the test was capped.
    pub fn n_cd_cycles(&self) -> u32 {
        match self.confirmation {
            Some(k) => k - 1,
            None => self.cycles_driven(),
        }
    }

    /// The phases up to the end of the transition cycle.
    pub fn cd_phases(&self) -> &[PhaseRecord] {
        let n = self.n_cd_cycles();
        let end = self.cd.iter().take_while(|r| r.cycle <= n).count();
        &self.cd[..end]
    }
}

/// A simulator of one segment: every variant given over one cycle, from its `soc_initial`.
pub type Segment<'a> = dyn FnMut(&[Params], &Cycle) -> Result<Vec<RunEnd>> + 'a;

/// The variant with the procedure's energy manager: reference `soc_cs`, gain `kp`.
pub fn procedure_params(p: &Params, proc: &Procedure) -> Params {
    let mut q = *p;
    q.soc_ref_start = proc.soc_cs;
    q.soc_ref_end = proc.soc_cs;
    q.kp = proc.kp;
    q.soc_initial = proc.soc_cs;
    q
}

/// Runs the procedure for every variant together (see the module doc). `sim` is called with the
/// variants still driving, so a variant whose CD test has ended costs nothing more.
pub fn run(
    variants: &[Params],
    cycle: &Cycle,
    proc: &Procedure,
    sim: &mut Segment,
) -> Result<Vec<WltpRun>> {
    // 1. The CS test, s calibrated per variant.
    let cs_params: Vec<Params> = variants.iter().map(|p| procedure_params(p, proc)).collect();
    let cal = calibrate(&cs_params, &proc.calibrate, &mut |ps| sim(ps, cycle))?;
    let mut runs: Vec<WltpRun> = cs_params
        .iter()
        .zip(&cal)
        .map(|(p, c)| {
            let mut q = *p;
            q.s = c.s;
            WltpRun {
                params: q,
                cs: c.end,
                calibrated: c.calibrated,
                iterations: c.iterations,
                cd: Vec::new(),
                phases_per_cycle: 0,
                confirmation: None,
            }
        })
        .collect();

    // 2. The CD test, phase by phase, cycle by cycle.
    let phases = cycle.phases();
    let mut soc: Vec<f64> = runs.iter().map(|r| r.params.soc_max).collect();
    let mut active: Vec<usize> = (0..runs.len()).collect();
    for r in &mut runs {
        r.phases_per_cycle = phases.len();
    }
    for k in 1..=proc.max_cd_cycles {
        if active.is_empty() {
            break;
        }
        for (j, ph) in phases.iter().enumerate() {
            let ps: Vec<Params> = active
                .iter()
                .map(|&v| {
                    let mut q = runs[v].params;
                    q.soc_initial = soc[v];
                    // The test drives on: each phase starts in the state the last left.
                    if let Some(last) = runs[v].cd.last() {
                        q.temp_initial_k = last.end.cell_temp_k;
                        q.v_rc_initial_v = last.end.v_rc_v;
                        q.hyst_initial = last.end.hyst;
                    }
                    q
                })
                .collect();
            let ends = sim(&ps, ph)?;
            if ends.len() != ps.len() {
                return Err(crate::Error::Internal(format!(
                    "the simulator returned {} results for {} variants",
                    ends.len(),
                    ps.len()
                )));
            }
            let d = ph.distance_m();
            let ph_steps = ph.step_inputs();
            for (&v, e) in active.iter().zip(&ends) {
                let e_cycle_j = steps_energy_j(&ph_steps, &runs[v].params);
                soc[v] = e.state.soc;
                runs[v].cd.push(PhaseRecord {
                    cycle: k,
                    phase: j as u32 + 1,
                    distance_m: d,
                    fuel_g: e.acc.fuel_g,
                    batt_j: e.acc.batt_j,
                    wheel_pos_j: e.acc.wheel_pos_j,
                    e_cycle_j,
                    ah_eff_cell: e.acc.ah_eff_cell,
                    soc_end: e.state.soc,
                    fire_m: e.acc.fire_m,
                    unmet_steps: e.acc.unmet_steps,
                    temp_ks: e.acc.temp_ks,
                    time_s: e.acc.time_s,
                    temp_peak_k: e.acc.temp_peak_k,
                    end: e.state,
                });
            }
        }
        // The break-off rule on the cycle just driven.
        active.retain(|&v| {
            let r = &mut runs[v];
            let (de, ec) =
                r.cd.iter()
                    .filter(|x| x.cycle == k)
                    .fold((0.0, 0.0), |(a, b), x| (a + x.batt_j, b + x.e_cycle_j));
            if reec(de, ec) < REEC_BREAK_OFF {
                r.confirmation = Some(k);
                false
            } else {
                true
            }
        });
    }
    Ok(runs)
}

/// The rotational-mass allowance k_r of the regulation's cycle energy: the inertia term is
/// (1 + k_r) TM a (EU 2017/1151 Annex XXI Sub-Annex 7 paragraph 5).
pub const CYCLE_ENERGY_KR: f64 = 0.03;

/// The cycle energy demand of a trace (J) as the regulation defines it for REEC (EU 2017/1151
/// Annex XXI Sub-Annex 7 paragraph 5; (W.1) of docs/MODEL.md): the sum over the trace's steps of
/// F_i d_i where F_i > 0, with F_i = f0 + f1 v + f2 v^2 + (1 + k_r) TM a, v the step's mean
/// speed, a its acceleration, d_i = v dt, and f0 the variant's at its test mass TM (4.11a,
/// 4.13b). It is a property of the target trace and the road load, not of the run: a run that
/// brakes on friction or cannot follow the trace has the same E_cycle.
pub fn cycle_energy_j(cycle: &Cycle, p: &Params) -> f64 {
    steps_energy_j(&cycle.step_inputs(), p)
}

/// `cycle_energy_j` over a trace's steps (`Cycle::step_inputs`), which the CD test builds once
/// per phase for every variant. The coast-down part is (4.11)'s on the flat.
fn steps_energy_j(steps: &[crate::cycle::StepInput], p: &Params) -> f64 {
    let tm = p.vehicle_mass_kg();
    let f0 = p.f0_n();
    steps
        .iter()
        .map(|s| {
            let v = s.v_mps;
            let coast = crate::model::vehicle::road_load_n(
                f0,
                p.f1_n_per_mps,
                p.f2_n_per_mps2,
                tm,
                p.gravity_mps2,
                v,
                0.0,
            );
            let f = coast + (1.0 + CYCLE_ENERGY_KR) * tm * s.a_mps2;
            if f > 0.0 && v > 0.0 {
                f * v * s.dt_s
            } else {
                0.0
            }
        })
        .sum()
}

/// REEC = |dE_REESS| / E_cycle; 0 for a cycle without energy demand.
pub fn reec(de_reess_j: f64, e_cycle_j: f64) -> f64 {
    if e_cycle_j > 0.0 {
        de_reess_j.abs() / e_cycle_j
    } else {
        0.0
    }
}

/// The procedure's figures (results.csv columns, names as in the issue that specified them).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct WltpFigures {
    pub aer_km: f64,
    pub eaer_km: f64,
    pub r_cdc_km: f64,
    pub n_cd_cycles: u32,
    pub cd_capped: bool,
    pub uf_cd: f64,
    pub fc_cs_l_per_100km: f64,
    pub co2_cs_g_per_km: f64,
    pub fc_weighted_l_per_100km: f64,
    pub co2_weighted_g_per_km: f64,
    pub ec_weighted_kwh_per_100km: f64,
    /// Fuel of the CS test after the charge-balance correction (g).
    pub fuel_cs_corr_g: f64,
    /// Grid energy to recharge after the CD test (kWh, AC).
    pub e_ac_kwh: f64,
    /// Severity-weighted cell Ah per day, years and km to end of life under `[use]` (empty
    /// without one).
    pub ah_eff_per_day: Option<f64>,
    pub years_to_eol: Option<f64>,
    pub km_to_eol_use: Option<f64>,
    /// The years to end of life under the two calendar/cycle combinations that bound the life
    /// (docs/MODEL.md (A.2) and (A.4)): the sum of the two losses (the pessimistic bound; the
    /// superposition of Schmalstieg et al. and of SimSES) and the shared state (the shipped
    /// choice). Equal, and the cycle life, where `[use]` leaves calendar aging out.
    pub years_to_eol_sum: Option<f64>,
    pub years_to_eol_shared: Option<f64>,
    /// The mean SoC the pack rests at between drives under `[use]`'s charging rule.
    pub rest_soc_mean: Option<f64>,
    /// The figures of `[use]`'s days and charging habit beside the regulation's UF-weighted
    /// ones: the equivalent electric share of km (the utility factor of this use), fuel
    /// (L/100 km) and CO2 (g/km) over the days (past the CD test, the CS test's fuel as burnt).
    pub uf_use: Option<f64>,
    pub fc_use_l_per_100km: Option<f64>,
    pub co2_use_g_per_km: Option<f64>,
}

/// The CS test's charge-balance correction (Sub-Annex 8 Appendix 2): applied when the battery
/// energy change exceeds the threshold share of the fuel energy (0.5 % for four phases, 1 % for
/// three, 1.5 % for two or one); the residual terminal energy is priced in fuel at the declared
/// price `s_price` (the same for every variant), fuel_corr = fuel + s_price dE / Q_lhv.
pub fn cs_corrected_fuel_g(
    fuel_g: f64,
    batt_j: f64,
    phases: usize,
    s_price: f64,
    lhv_j_per_g: f64,
) -> f64 {
    let threshold = match phases {
        p if p >= 4 => 0.005,
        3 => 0.01,
        _ => 0.015,
    };
    let e_fuel = fuel_g * lhv_j_per_g;
    if e_fuel > 0.0 && batt_j.abs() / e_fuel <= threshold {
        fuel_g
    } else {
        fuel_g + s_price * batt_j / lhv_j_per_g
    }
}

/// A recharge (MODEL.md "Battery life under daily use", the charger): the cell C-rates it runs
/// at, each with the share of the charge it moves, and the AC energy (J).
#[derive(Clone, Debug, PartialEq)]
pub struct Recharge {
    /// (cell C-rate, share of the charge moved at it): one part for a charge at constant current
    /// throughout, then one per SoC interval of the constant-voltage phase.
    pub parts: Vec<(f64, f64)>,
    pub e_ac_j: f64,
}

impl Recharge {
    /// The constant-current C-rate (the first part's).
    pub fn c_rate(&self) -> f64 {
        self.parts.first().map_or(0.0, |p| p.0)
    }

    /// The charge-weighted mean of `f` over the parts' C-rates (`f` of the one C-rate of a
    /// constant-current charge, exactly).
    pub fn mean(&self, f: impl Fn(f64) -> f64) -> f64 {
        match self.parts.as_slice() {
            [(c, _)] => f(*c),
            parts => parts.iter().map(|(c, w)| w * f(*c)).sum(),
        }
    }
}

/// The SoC width of one interval of the constant-voltage phase.
const CV_STEP_SOC: f64 = 0.0025;

/// The pack's recharge from `soc_from` to `soc_to` at the charger's constant grid power, then at
/// the cell's voltage limit. The constant-current phase: the terminal current solves P = U I on
/// the charge branch (4.24 over current) at the mean OCV of its range and the resistances of its
/// middle SoC, limited to the pack's charge current; the terminal voltage U is that of the
/// current drawn. Where that current would take a cell above `battery.cell_v_max` (near full),
/// the charger holds the voltage (the CV phase): from the SoC where the constant current's
/// voltage meets the limit, each interval of [`CV_STEP_SOC`] charges at the current whose
/// terminal voltage is the limit at the interval's middle SoC (at most the constant current's),
/// at the limit's voltage. The cell charges in its steady state (docs/MODEL.md "Battery life
/// under daily use"): a charge lasts far longer than the RC branch's tau and drives the
/// hysteresis to its charge side, so the OCV seen is OCV + M (h = +1) and the RC branch adds R1
/// to every column (v_rc = R1 I), both at cell temperature `temp_k` (4.31).
pub fn recharge(
    pt: &Powertrain,
    p: &Params,
    charger: &Charger,
    (soc_from, soc_to): (f64, f64),
    temp_k: f64,
) -> Recharge {
    let soc_to = soc_to.max(soc_from);
    let cc = |from: f64, to: f64| -> (f64, f64) {
        let mid = 0.5 * (from + to);
        let d = pt.cell.dynamics_at_temp(mid, 0.0, temp_k);
        let ocv = curve_mean(&pt.cell.ocv_v, from, to) + d.hyst_v;
        let voc = battery::pack_voc_v(p.n_series, ocv);
        let (mut r_ch, _) = pt.cell.resistances_at(mid);
        for r in r_ch.iter_mut().take(pt.cell.current_a.len()) {
            *r = *r * d.r_scale + d.r1_ohm;
        }
        let chg = battery::pack_branch(&pt.cell, voc, &r_ch, p.n_series, p.n_parallel, true);
        let p_term = p.charger_power_kw * 1000.0 * charger.efficiency;
        // Charging power is negative (4.23 sign); a charging current always exists.
        let (i, _) = battery::branch_current_a(&chg, -p_term);
        let i = (-i.unwrap_or(0.0)).min(p.pack_charge_limit_a());
        let seg = chg.segment_of_current(i);
        (i, battery::branch_voltage_v(&chg, seg, -i))
    };
    let to_c = |i: f64| i / p.n_parallel / p.cell_capacity_ah;
    let ah = |dsoc: f64| dsoc * p.pack_capacity_ah();
    let (i_cc, u_cc) = cc(soc_from, soc_to);
    let u_max = p.n_series * p.cell_v_max;
    let soc_cv = cv_start_soc(pt, p, i_cc, (soc_from, soc_to), temp_k);
    let Some(soc_cv) = soc_cv else {
        let e_term_j = ah(soc_to - soc_from) * 3600.0 * u_cc;
        return Recharge {
            parts: vec![(to_c(i_cc), 1.0)],
            e_ac_j: e_term_j / charger.efficiency,
        };
    };
    let total = soc_to - soc_from;
    let mut parts = Vec::new();
    let mut e_term_j = 0.0;
    if soc_cv > soc_from {
        let (i, u) = cc(soc_from, soc_cv);
        parts.push((to_c(i), (soc_cv - soc_from) / total));
        e_term_j += ah(soc_cv - soc_from) * 3600.0 * u;
    }
    let mut s = soc_cv;
    while s < soc_to {
        let e = (s + CV_STEP_SOC).min(soc_to);
        let i = cv_current_a(pt, p, 0.5 * (s + e), temp_k).min(i_cc);
        parts.push((to_c(i), (e - s) / total));
        e_term_j += ah(e - s) * 3600.0 * u_max;
        s = e;
    }
    Recharge {
        parts,
        e_ac_j: e_term_j / charger.efficiency,
    }
}

/// The pack's steady charge branch at `soc` and `temp_k` ([`recharge`]): OCV + M, every column's
/// R0 scaled (4.31) plus R1.
fn charge_branch(pt: &Powertrain, p: &Params, soc: f64, temp_k: f64) -> battery::Branch {
    let d = pt.cell.dynamics_at_temp(soc, 0.0, temp_k);
    let (mut dis, mut chg) = (battery::Branch::default(), battery::Branch::default());
    let r = (d.r_scale, d.r1_ohm);
    battery::pack_branches_dyn_into(
        &pt.cell,
        soc,
        p.n_series,
        p.n_parallel,
        d.hyst_v,
        r,
        &mut dis,
        &mut chg,
    );
    chg
}

/// The pack's terminal voltage charging at `i_a` (A, > 0) at `soc` (the steady charge branch).
fn charge_voltage_v(pt: &Powertrain, p: &Params, soc: f64, i_a: f64, temp_k: f64) -> f64 {
    let chg = charge_branch(pt, p, soc, temp_k);
    battery::branch_voltage_v(&chg, chg.segment_of_current(i_a), -i_a)
}

/// The SoC in (`from`, `to`) where charging at `i_a` meets the cell voltage limit (the first on a
/// grid of [`CV_STEP_SOC`], refined by bisection), None where it does not before `to`.
fn cv_start_soc(
    pt: &Powertrain,
    p: &Params,
    i_a: f64,
    (from, to): (f64, f64),
    temp_k: f64,
) -> Option<f64> {
    let u_max = p.n_series * p.cell_v_max;
    let over = |s: f64| charge_voltage_v(pt, p, s, i_a, temp_k) > u_max;
    if i_a <= 0.0 || !over(to) {
        return None;
    }
    if over(from) {
        return Some(from);
    }
    let mut lo = from;
    while !over((lo + CV_STEP_SOC).min(to)) {
        lo += CV_STEP_SOC;
    }
    let mut hi = (lo + CV_STEP_SOC).min(to);
    for _ in 0..40 {
        let m = 0.5 * (lo + hi);
        if over(m) {
            hi = m;
        } else {
            lo = m;
        }
    }
    Some(hi)
}

/// The charging current (A, pack) whose terminal voltage at `soc` is the cell limit: on the
/// charge branch U = E_s + G_s |I|, so |I| = (n_s v_max - E_s) / G_s on the segment holding it;
/// a small floor (C/100) where the OCV itself is at the limit.
fn cv_current_a(pt: &Powertrain, p: &Params, soc: f64, temp_k: f64) -> f64 {
    let u_max = p.n_series * p.cell_v_max;
    let chg = charge_branch(pt, p, soc, temp_k);
    let floor = 0.01 * p.pack_capacity_ah();
    for s in 0..=chg.n_knots {
        let i = (u_max - chg.e_v[s]) / chg.g_ohm[s];
        let lo = if s == 0 { 0.0 } else { chg.i_knot_a[s - 1] };
        let hi = if s == chg.n_knots {
            f64::INFINITY
        } else {
            chg.i_knot_a[s]
        };
        if i >= lo && i <= hi {
            return i.max(floor);
        }
    }
    floor
}

/// The figures of one variant's run (see the module doc and docs/MODEL.md "The PHEV procedure").
pub fn figures(
    pt: &Powertrain,
    run: &WltpRun,
    settings: &Settings,
    s_price: f64,
    cycle_distance_m: f64,
) -> WltpFigures {
    let p = &run.params;
    let proc = &settings.procedure;
    let density_g_per_l = p.fuel_density_kg_per_l * 1000.0;
    let co2 = proc.co2_g_per_g;

    // CS test, corrected.
    let cs_km = cycle_distance_m / 1000.0;
    let fuel_cs = cs_corrected_fuel_g(
        run.cs.acc.fuel_g,
        run.cs.acc.batt_j,
        run.phases_per_cycle,
        s_price,
        p.fuel_lhv_j_per_g,
    );
    let per_km = |x: f64, km: f64| if km > 0.0 { x / km } else { f64::NAN };
    let fc_cs = per_km(fuel_cs / density_g_per_l * 100.0, cs_km);
    let co2_cs = per_km(fuel_cs * co2, cs_km);

    // CD phases up to the end of the transition cycle.
    let cd = run.cd_phases();
    // + 0.0: an empty sum is -0.0, and no distance is 0.
    let r_cdc_m: f64 = cd.iter().map(|r| r.distance_m).sum::<f64>() + 0.0;
    let aer_m = aer_m(run);
    let cd_km = r_cdc_m / 1000.0;
    let cd_fuel: f64 = cd.iter().map(|r| r.fuel_g).sum();
    let co2_cd_avg = per_km(cd_fuel * co2, cd_km);
    let eaer_km = if co2_cs > 0.0 && cd_km > 0.0 {
        (co2_cs - co2_cd_avg) / co2_cs * cd_km
    } else {
        f64::NAN
    };

    // The grid energy to recharge after the whole CD test, shared among the CD phases by their
    // battery energy.
    let soc_end = run.cd.last().map_or(p.soc_max, |r| r.soc_end);
    let e_ac_j = recharge(
        pt,
        p,
        &settings.charger,
        (soc_end, p.soc_max),
        p.cell_temp_k,
    )
    .e_ac_j;
    let de_cd: f64 = cd.iter().map(|r| r.batt_j).sum();

    let (mut uf_sum, mut d, mut uf_prev) = (0.0, 0.0, 0.0);
    let (mut fc_w, mut co2_w, mut ec_w) = (0.0, 0.0, 0.0);
    for r in cd {
        d += r.distance_m / 1000.0;
        let uf = utility_factor(d, proc.dn_km);
        let w = uf - uf_prev;
        uf_prev = uf;
        uf_sum += w;
        let km = r.distance_m / 1000.0;
        if km > 0.0 {
            fc_w += w * r.fuel_g / density_g_per_l * 100.0 / km;
            co2_w += w * r.fuel_g * co2 / km;
            if de_cd > 0.0 {
                ec_w += w * e_ac_j * (r.batt_j / de_cd) / 3.6e6 * 100.0 / km;
            }
        }
    }
    fc_w += (1.0 - uf_sum) * fc_cs;
    co2_w += (1.0 - uf_sum) * co2_cs;

    let mut f = WltpFigures {
        aer_km: aer_m / 1000.0,
        eaer_km,
        r_cdc_km: cd_km,
        n_cd_cycles: run.n_cd_cycles(),
        cd_capped: run.confirmation.is_none(),
        uf_cd: uf_sum,
        fc_cs_l_per_100km: fc_cs,
        co2_cs_g_per_km: co2_cs,
        fc_weighted_l_per_100km: fc_w,
        co2_weighted_g_per_km: co2_w,
        ec_weighted_kwh_per_100km: ec_w,
        fuel_cs_corr_g: fuel_cs,
        e_ac_kwh: e_ac_j / 3.6e6,
        ..WltpFigures::default()
    };
    if let Some(u) = &settings.usage {
        let climate = settings.climate.as_ref();
        let life = daily_life(pt, run, &settings.charger, climate, u, cycle_distance_m);
        f.ah_eff_per_day = Some(life.ah_eff_per_day);
        f.years_to_eol = Some(life.years_to_eol);
        f.km_to_eol_use = Some(life.km_to_eol);
        f.years_to_eol_sum = Some(life.years_sum);
        f.years_to_eol_shared = Some(life.years_shared);
        f.rest_soc_mean = Some(life.rest_soc_mean);
        f.uf_use = Some(life.electric_share);
        f.fc_use_l_per_100km = Some(life.fuel_g_per_km / density_g_per_l * 100.0);
        f.co2_use_g_per_km = Some(life.fuel_g_per_km * co2);
    }
    f
}

/// Battery life under daily use.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Life {
    pub ah_eff_per_day: f64,
    /// Under the design's combination (`use.calendar_aging`).
    pub years_to_eol: f64,
    pub km_to_eol: f64,
    /// Under the sum (A.2) and the shared state (A.4): the bounds the figures report beside it.
    pub years_sum: f64,
    pub years_shared: f64,
    /// The mean SoC the pack rests at between drives (the charging rule's, or `use.rest_soc`).
    pub rest_soc_mean: f64,
    /// The days' equivalent electric share of km, 1 - their fuel per km over the CS test's (the
    /// utility factor of this use and charging habit, as EAER is to the CD range), and their fuel
    /// per km (g/km; past the CD test, the CS test's fuel as burnt).
    pub electric_share: f64,
    pub fuel_g_per_km: f64,
}

/// Cumulative (distance km, severity-weighted cell Ah, SoC) of a day's drive of `d_km` from
/// `soc_max`: the CD test's curve, piecewise linear between phase ends; past its end, the CS
/// test's Ah per km and the SoC the CD test ended at.
pub fn drive_at(run: &WltpRun, d_km: f64, cs_distance_m: f64) -> (f64, f64) {
    let c = curve_at(run, d_km, cs_distance_m);
    (c.ah_eff, c.soc)
}

/// A point of the CD test's curve ([`curve_at`]).
#[derive(Clone, Copy, Debug)]
struct CurvePoint {
    /// Cumulative severity-weighted cell Ah and fuel (g), and the SoC there.
    ah_eff: f64,
    fuel_g: f64,
    soc: f64,
}

/// The CD test's curve at `d_km` from its start: cumulative severity-weighted cell Ah and fuel,
/// and the SoC, piecewise linear between phase ends; past the test's end, the CS test's Ah and
/// fuel per km at the SoC the test ended at.
fn curve_at(run: &WltpRun, d_km: f64, cs_distance_m: f64) -> CurvePoint {
    let (mut d0, mut a0, mut f0, mut s0) = (0.0, 0.0, 0.0, run.params.soc_max);
    for r in &run.cd {
        let d1 = d0 + r.distance_m / 1000.0;
        let a1 = a0 + r.ah_eff_cell;
        if d_km <= d1 {
            let f = if d1 > d0 {
                (d_km - d0) / (d1 - d0)
            } else {
                1.0
            };
            return CurvePoint {
                ah_eff: a0 + f * (a1 - a0),
                fuel_g: f0 + f * r.fuel_g,
                soc: s0 + f * (r.soc_end - s0),
            };
        }
        d0 = d1;
        a0 = a1;
        f0 += r.fuel_g;
        s0 = r.soc_end;
    }
    let cs_km = cs_distance_m / 1000.0;
    let per_km = |x: f64| if cs_km > 0.0 { x / cs_km } else { 0.0 };
    CurvePoint {
        ah_eff: a0 + per_km(run.cs.acc.ah_eff_cell) * (d_km - d0),
        fuel_g: f0 + per_km(run.cs.acc.fuel_g) * (d_km - d0),
        soc: s0,
    }
}

/// The CD test's all-electric range (m): the distance to its first fuel-burning step.
fn aer_m(run: &WltpRun) -> f64 {
    let mut aer = 0.0;
    for r in &run.cd {
        if r.fire_m.is_finite() {
            return aer + r.fire_m;
        }
        aer += r.distance_m;
    }
    aer
}

/// The day's drive of `d_km` from SoC `soc` (<= soc_max): (severity-weighted cell Ah, fuel
/// (g), the SoC it ends at), read off the CD test's curve ([`curve_at`]) from the point where
/// the test had that SoC (below the CD test's last SoC, the CS test's per km).
pub fn drive_from(run: &WltpRun, soc: f64, d_km: f64, cs_distance_m: f64) -> (f64, f64, f64) {
    let x0 = curve_distance_at(run, soc);
    let from = curve_at(run, x0, cs_distance_m);
    let to = curve_at(run, x0 + d_km, cs_distance_m);
    (to.ah_eff - from.ah_eff, to.fuel_g - from.fuel_g, to.soc)
}

/// The distance (km) along the CD test's curve at which its SoC falls to `soc`: 0 at soc_max
/// and above, the CD test's whole distance at or below its last SoC.
fn curve_distance_at(run: &WltpRun, soc: f64) -> f64 {
    let (mut d0, mut s0) = (0.0, run.params.soc_max);
    if soc >= s0 {
        return 0.0;
    }
    for r in &run.cd {
        let d1 = d0 + r.distance_m / 1000.0;
        if soc >= r.soc_end {
            let f = if s0 > r.soc_end {
                (s0 - soc) / (s0 - r.soc_end)
            } else {
                0.0
            };
            return d0 + f * (d1 - d0);
        }
        d0 = d1;
        s0 = r.soc_end;
    }
    d0
}

/// Days of the charging pattern [`daily_life`] follows when the car is charged on a share of
/// days only (52 weeks): days are charged evenly spread (day k when floor((k + 1) f) >
/// floor(k f)), and the daily distances follow their shares evenly spread too.
pub const CHARGING_PATTERN_DAYS: usize = 364;

/// One day of daily use: its distance class, its start SoC, whether the car is charged after
/// it. What the day adds: severity-weighted Ah (drive and charge), the SoC the pack rests at.
struct Day {
    ah_eff: f64,
    rest_soc: f64,
    /// The SoC the next day starts from.
    next_soc: f64,
    /// Fuel burnt (g).
    fuel_g: f64,
}

/// A day of `d_km` from `soc`, charged to the target after it when `charged` (on arrival or
/// just before the next departure, `use.charge_at_departure`).
fn day(
    pt: &Powertrain,
    run: &WltpRun,
    (charger, year): (&Charger, &Year),
    (soc, d_km, charged): (f64, f64, bool),
    cs_distance_m: f64,
) -> Day {
    let p = &run.params;
    let target = p.charge_target_soc.min(p.soc_max);
    let (a_drive, fuel_g, soc_end) = drive_from(run, soc, d_km, cs_distance_m);
    if !charged || soc_end >= target {
        return Day {
            ah_eff: a_drive,
            rest_soc: soc_end,
            next_soc: soc_end,
            fuel_g,
        };
    }
    // At the year's mean charging temperature (the months weighted by their days).
    let t_charge = Year::mean(&year.charging_k, |t| t);
    let charge = recharge(pt, p, charger, (soc_end, target), t_charge);
    // The recharge's throughput, where the convention counts charging (`aged_share`).
    let ah_chg = (target - soc_end) * p.cell_capacity_ah * crate::ecms::aged_share(p, -1.0);
    // The recharge's severity over its parts (its CV phase at falling C-rates), at the months'
    // charging temperatures.
    let sigma = Year::mean(&year.charging_k, |t| {
        charge.mean(|c| aging::severity(c, t, p.c_nom, p.t_nom_k))
    });
    Day {
        ah_eff: a_drive + sigma * ah_chg,
        rest_soc: if p.charge_at_departure == 1.0 {
            soc_end
        } else {
            target
        },
        next_soc: target,
        fuel_g,
    }
}

/// The temperatures of the year the pack lives (MODEL.md "Pack temperature"), month by month
/// (K): where it is parked (the climate's profile; without one the drive's ambient under the
/// lumped model, else `battery.cell_temp_c`) and where it charges (the parked temperature held in
/// the loop's band under the lumped model, else `battery.cell_temp_c`).
#[derive(Clone, Debug, PartialEq)]
pub struct Year {
    pub parked_k: [f64; 12],
    pub charging_k: [f64; 12],
}

impl Year {
    pub fn of(p: &Params, climate: Option<&Climate>) -> Year {
        let lumped = crate::ecms::lumped(p);
        let parked_k = match climate {
            Some(cl) => cl.monthly_c.map(|t| t + crate::params::KELVIN_OFFSET),
            None if lumped => [p.ambient_k; 12],
            None => [p.cell_temp_k; 12],
        };
        let charging_k = if lumped {
            parked_k.map(|t| thermal::charging_temp_k(t, p.band_low_k, p.band_high_k))
        } else {
            [p.cell_temp_k; 12]
        };
        Year {
            parked_k,
            charging_k,
        }
    }

    /// The year's mean of `f` over `temps_k`, each month weighted by its days; `f` of the one
    /// temperature where every month has it.
    pub fn mean(temps_k: &[f64; 12], f: impl Fn(f64) -> f64) -> f64 {
        if temps_k.iter().all(|t| *t == temps_k[0]) {
            return f(temps_k[0]);
        }
        let days: f64 = crate::climate::MONTH_DAYS.iter().sum();
        temps_k
            .iter()
            .zip(crate::climate::MONTH_DAYS)
            .map(|(t, d)| f(*t) * d)
            .sum::<f64>()
            / days
    }
}

/// The means over the days of daily use: severity-weighted Ah, km, calendar rate at the rest
/// SoC, rest SoC and fuel (g), a day each.
#[derive(Clone, Copy, Debug, Default)]
struct Means {
    ah: f64,
    km: f64,
    cal: f64,
    rest: f64,
    fuel_g: f64,
}

impl Means {
    /// Adds `w` of a day of `km` resting at a calendar rate `cal`.
    fn add(&mut self, w: f64, x: &Day, km: f64, cal: f64, rest: f64) {
        self.ah += w * x.ah_eff;
        self.km += w * km;
        self.cal += w * cal;
        self.rest += w * rest;
        self.fuel_g += w * x.fuel_g;
    }
}

/// The days' means under `u`. Charged every day, each day starts at the target, and the means
/// are the shares' weighted sums; charged on a share of days only, they are the means over the
/// [`CHARGING_PATTERN_DAYS`] days of the pattern, each day starting where the last ended.
fn daily_means(
    pt: &Powertrain,
    run: &WltpRun,
    (charger, year): (&Charger, &Year),
    u: &Use,
    cs_distance_m: f64,
) -> Means {
    let p = &run.params;
    let target = p.charge_target_soc.min(p.soc_max);
    let rate = |soc: f64| {
        let soc = u.rest_soc.unwrap_or(soc);
        Year::mean(&year.parked_k, |t| aging::calendar_rate(soc, t))
    };
    let charger = (charger, year);
    let mut m = Means::default();
    if p.charged_days_share == 1.0 {
        for (&d, &share) in u.daily_km.iter().zip(&u.daily_share) {
            let x = day(pt, run, charger, (target, d, true), cs_distance_m);
            let rest = u.rest_soc.unwrap_or(x.rest_soc);
            m.add(share, &x, d, rate(x.rest_soc), rest);
        }
        if p.charge_at_departure == 0.0 {
            // Every day rests at the target: its rate, not a sum of shares of it.
            (m.cal, m.rest) = (rate(target), u.rest_soc.unwrap_or(target));
        }
        return m;
    }
    let f = p.charged_days_share;
    let mut counts = vec![0.0; u.daily_km.len()];
    let mut soc = target;
    let w = 1.0 / CHARGING_PATTERN_DAYS as f64;
    for k in 0..CHARGING_PATTERN_DAYS {
        // The distance class furthest behind its share so far.
        let c = (0..counts.len())
            .max_by(|&i, &j| {
                let lag = |m: usize| u.daily_share[m] * (k + 1) as f64 - counts[m];
                lag(i).total_cmp(&lag(j)).then(j.cmp(&i))
            })
            .unwrap_or(0);
        counts[c] += 1.0;
        let charged = ((k + 1) as f64 * f).floor() > (k as f64 * f).floor();
        let d = u.daily_km[c];
        let x = day(pt, run, charger, (soc, d, charged), cs_distance_m);
        m.add(w, &x, d, rate(x.rest_soc), u.rest_soc.unwrap_or(x.rest_soc));
        soc = x.next_soc;
    }
    m
}

/// Years and km to end of life under daily use (MODEL.md "Aging" and "Battery life under daily
/// use"): each day drives its distance from where the last left the pack (the charge target on
/// a day after charging) and, where it is charged, recharges to the target at the charger's
/// C-rate; the day's severity-weighted Ah (drive + charge, Wang's law through the severity
/// factor) against Gamma(c_nom, T_nom), with calendar aging at the SoC the pack rests at when
/// `use.calendar_aging` selects it ((A.2) to (A.4)). The pack rests at the target when it is
/// charged on arrival, at the drive's end SoC when it is charged just before departure or not
/// at all (`use.rest_soc`, where given, overrides the rest SoC).
pub fn daily_life(
    pt: &Powertrain,
    run: &WltpRun,
    charger: &Charger,
    climate: Option<&Climate>,
    u: &Use,
    cs_distance_m: f64,
) -> Life {
    let p = &run.params;
    let year = Year::of(p, climate);
    let m = daily_means(pt, run, (charger, &year), u, cs_distance_m);
    let (ah_day, km_day, mean_rate, rest_soc_mean) = (m.ah, m.km, m.cal, m.rest);
    // The days' fuel per km against the CS test's: the share of km the days drive as if on
    // electricity (as EAER is to the CD test's range).
    let fuel_g_per_km = m.fuel_g / m.km;
    let cs_fuel_g_per_km = run.cs.acc.fuel_g / (cs_distance_m / 1000.0);
    // (A.2) to (A.4): calendar aging at the rest SoC with the cycle aging; without it, the
    // cycle life alone (no calendar rate, whose maximum is then the cycle life).
    let (cal_rate, combine) = match u.calendar {
        Some(combine) => (mean_rate, combine),
        None => (0.0, aging::Combine::Max),
    };
    let years_by = |combine| {
        aging::years_to_eol(
            cal_rate,
            ah_day * u.days_per_year,
            aging::rate_term(p.c_nom, p.t_nom_k),
            p.eol_loss_pct,
            combine,
        )
    };
    let years = years_by(combine);
    Life {
        ah_eff_per_day: ah_day,
        years_to_eol: years,
        km_to_eol: years * u.days_per_year * km_day,
        years_sum: years_by(aging::Combine::Sum),
        years_shared: years_by(aging::Combine::Shared),
        rest_soc_mean,
        electric_share: 1.0 - fuel_g_per_km / cs_fuel_g_per_km,
        fuel_g_per_km,
    }
}
