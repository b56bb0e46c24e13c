//! The per-step decision: one variant, one step, every (gear, split) candidate.
//!
//! Written once, in the shape of the WGSL kernel (`shaders/ecms_step.wgsl`): plain numbers in,
//! a loop over candidate indices, no allocation, ties broken to the lower candidate index. The CPU
//! reference path (`crate::cpu`) calls it in f64 for every variant and step.
//!
//! Candidates (MODEL.md "Energy management"):
//! - traction (T_wh > 0 with the engine decoupled): index 0 is pure electric (engine decoupled
//!   and off, u = 1); index 1 + k n_split + j is gear k with split u_j = u_min + (1 - u_min) j /
//!   (n_split - 1), engine engaged;
//! - braking (T_wh <= 0): engine decoupled, index j recovers the share u_j = 1 - j / (n_split - 1)
//!   of the braking torque through the machine (index 0 all of it, so ties go to the most
//!   recovery), friction brakes take the rest;
//! - standstill (v = 0): one candidate, engine off, only the auxiliaries draw.

use crate::cycle::StepInput;
use crate::model::engine::EngineAtSpeed;
use crate::model::machine::MachineAtSpeed;
use crate::model::Powertrain;
use crate::model::{aging, battery, engine, machine, thermal, vehicle};
use crate::params::Params;

/// Per-variant constants, computed once before the step loop.
#[derive(Clone, Copy, Debug)]
pub struct VariantConsts {
    /// Test mass (4.13b).
    pub mass_kg: f64,
    /// The constant road-load term at the test mass (4.11a).
    pub f0_n: f64,
    /// The largest marginal severity of any charge current the pack may take
    /// (`aging::max_marginal_severity` up to the charge limit): the aging price of one more amp
    /// of recovered charge is at most alpha times this per cell Ah (the equivalence factor's
    /// floor in braking, (E.2)).
    pub sigma_marginal_max: f64,
    /// Apparent mass with the engine decoupled (4.13 without J_ice): m + J_wh/r^2 + J_mg tau_fr^2/r^2.
    pub m_app_ev_kg: f64,
    pub q_pack_ah: f64,
    pub i_discharge_max_a: f64,
    pub i_charge_max_a: f64,
    /// Aging rate term at nominal conditions, for the severity factor.
    pub rate_nom: f64,
    /// Cycle distance (m), for the distance-based SoC reference.
    pub cycle_distance_m: f64,
}

impl VariantConsts {
    pub fn new(p: &Params, cycle_distance_m: f64) -> VariantConsts {
        let mass_kg = p.vehicle_mass_kg();
        let rate_nom = aging::rate_term(p.c_nom, p.t_nom_k);
        let c_charge_max = p.pack_charge_limit_a() / p.n_parallel / p.cell_capacity_ah;
        let sigma_marginal_max =
            aging::max_marginal_severity(c_charge_max, p.cell_temp_k, rate_nom);
        let m_app_ev_kg = mass_kg
            + p.wheel_inertia_kgm2 / (p.wheel_radius_m * p.wheel_radius_m)
            + vehicle::reflected_mass_kg(p.mg_inertia_kgm2, p.rear_final_drive, p.wheel_radius_m);
        VariantConsts {
            mass_kg,
            f0_n: p.f0_n(),
            sigma_marginal_max,
            m_app_ev_kg,
            q_pack_ah: p.pack_capacity_ah(),
            i_discharge_max_a: p.pack_discharge_limit_a(),
            i_charge_max_a: p.pack_charge_limit_a(),
            rate_nom,
            cycle_distance_m,
        }
    }
}

/// What carries over from one step to the next.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct State {
    pub soc: f64,
    pub engine_on: bool,
    pub distance_m: f64,
    /// The pack's temperature (K): the lumped model's state (T.1) with `thermal.lumped` = 1,
    /// else held at `battery.cell_temp_c`.
    pub cell_temp_k: f64,
    /// The cell's RC-branch voltage (V) and hysteresis state (-1 to 1) (MODEL.md "Battery").
    pub v_rc_v: f64,
    pub hyst: f64,
}

impl State {
    /// The state a run starts from: the initial SoC and cell states (`battery.soc_initial`,
    /// `battery.v_rc_initial_v`, `battery.hyst_initial`), the engine off, and under the lumped
    /// model the pack at `thermal.initial_c`, or at the drive's ambient (where it was parked)
    /// when that is 0 K (its default); without it at `battery.cell_temp_c`.
    pub fn initial(p: &Params) -> State {
        let cell_temp_k = match lumped(p) {
            false => p.cell_temp_k,
            true if p.temp_initial_k > 0.0 => p.temp_initial_k,
            true => p.ambient_k,
        };
        State {
            soc: p.soc_initial,
            engine_on: false,
            distance_m: 0.0,
            cell_temp_k,
            v_rc_v: p.v_rc_initial_v,
            hyst: p.hyst_initial,
        }
    }
}

/// Whether a step at `st` needs the cell's dynamics: a table with them, or states away from
/// rest (a start state given by `battery.v_rc_initial_v` or `battery.hyst_initial`, which a
/// table without dynamics relaxes with its tau of 1 s). Otherwise the one-state cell's
/// arithmetic, which the dynamics with zeros reproduce to the bit.
#[inline(always)]
pub fn dynamic(pt: &Powertrain, st: &State) -> bool {
    st.v_rc_v != 0.0 || st.hyst != 0.0 || pt.cell.has_dynamics()
}

/// The cell's dynamic states of `st` (`battery::CellState`).
#[inline(always)]
pub fn cell_state(st: &State) -> battery::CellState {
    battery::CellState {
        v_rc_v: st.v_rc_v,
        hyst: st.hyst,
    }
}

/// Whether the variant runs the lumped thermal model (`thermal.lumped` = 1).
#[inline(always)]
pub fn lumped(p: &Params) -> bool {
    p.thermal_lumped == 1.0
}

/// The electric power the thermal loop draws at a step that starts at `st` (T.2, T.3); 0
/// without the lumped model.
#[inline(always)]
pub fn thermal_loop_electric_w(p: &Params, st: &State) -> f64 {
    if !lumped(p) {
        return 0.0;
    }
    let q = thermal::loop_heat_w(st.cell_temp_k, p.band_low_k, p.band_high_k, p.loop_heat_w);
    thermal::loop_electric_w(q, p.heating_cop, p.cooling_cop)
}

pub use crate::records::NO_FIRE_M;

/// What an accumulator kind of `accum_list!` means: its host (f64) and GPU (f32) types, its
/// starting value, how a chunk's GPU partial folds into the host total, and whether that
/// partial is checked for finiteness (a `min` partial is `NO_FIRE_M` when unset; the fold arms expand in `layout`).
macro_rules! accum_kind {
    (host count) => {
        u32
    };
    (host $k:ident) => {
        f64
    };
    (gpu count) => {
        u32
    };
    (gpu $k:ident) => {
        f32
    };
    (start count) => {
        0
    };
    (start min) => {
        f64::INFINITY
    };
    (start $k:ident) => {
        0.0
    };
    (fold sum, $a:expr, $g:expr) => {
        $a += $g as f64
    };
    (fold max, $a:expr, $g:expr) => {
        $a = $a.max($g as f64)
    };
    (fold count, $a:expr, $g:expr) => {
        $a += $g
    };
    (fold min, $a:expr, $g:expr) => {
        if $g < crate::ecms::NO_FIRE_M {
            $a = $a.min($g as f64)
        }
    };
    (checked sum) => {
        true
    };
    (checked max) => {
        true
    };
    (checked $k:ident) => {
        false
    };
}
pub(crate) use accum_kind;

/// How far below SoC_min a step may end, moving down, and still be met: the floor rule's
/// tolerance (docs/MODEL.md "SoC window"). 2^-8, exact in f64 and in the kernels' fixed point,
/// so that both paths draw the line at the same SoC.
pub const SOC_FLOOR_TOLERANCE: f64 = 1.0 / 256.0;

macro_rules! accum_struct {
    ($( $(#[$doc:meta])* $field:ident : $kind:ident, )*) => {
        /// Running totals over a cycle (SI: g, J, Ah).
        #[derive(Clone, Copy, Debug, PartialEq)]
        pub struct Accum {
            $( $(#[$doc])* pub $field: accum_kind!(host $kind), )*
        }

        impl Default for Accum {
            fn default() -> Accum {
                Accum { $( $field: accum_kind!(start $kind), )* }
            }
        }
    };
}
crate::records::accum_list!(accum_struct);

/// Which of the three step kinds a step is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    Standstill,
    Traction,
    Braking,
}

/// Quantities of a step shared by all its candidates (hoisted out of the candidate loop).
///
/// One struct on both paths: the kernel's `StepConsts` (shaders/ecms_step.wgsl) has these
/// members under these names, in this order, but `gears`. The kernel computes a gear's
/// `GearConsts` when its candidate loop enters the gear (one gear's worth of registers instead
/// of an array of MAX_GEARS), so its `GearConsts` carries the gear's number as well.
#[derive(Clone, Copy, Debug)]
pub struct StepConsts {
    pub mode: Mode,
    pub w_wh: f64,
    pub f_res_n: f64,
    /// Wheel torque with the engine decoupled (4.14 with the EV apparent mass).
    pub t_wh_ev: f64,
    pub voc_p: f64,
    /// The pack's discharge and charge branches at the step's SoC (4.24 over current).
    pub dis: battery::Branch,
    pub chg: battery::Branch,
    pub p_aux_batt_w: f64,
    /// The machine's drag loss at the step's speed (4.21a), drawn at zero torque.
    pub mg_drag_w: f64,
    /// Equivalence factor of this step: the adaptive form s0 + kp (SoC_ref - SoC), never below
    /// its floor (E.1, E.2).
    pub s: f64,
    pub n_candidates: u32,
    /// The machine maps at the step's machine speed (4.9): one speed per step, shared by all
    /// candidates.
    pub mg: MachineAtSpeed,
    /// Per-gear quantities shared by all splits of that gear (traction steps only).
    pub gears: [GearConsts; MAX_GEARS],
}

pub use crate::records::MAX_GEARS;

/// What one engaged gear of a traction step shares among its splits; the kernel's
/// `GearConsts` has the same members (and the gear's number, see [`StepConsts`]).
#[derive(Clone, Copy, Debug, Default)]
pub struct GearConsts {
    /// Gearbox times final-drive ratio.
    pub ratio: f64,
    /// Wheel torque demand with this gear's engine inertia (4.13, 4.14).
    pub t_wh: f64,
    /// Kinematic crank speed (4.8).
    pub w_kin: f64,
    /// The engine's speed in this gear (clutch slip at idle in first gear); None when it cannot
    /// run in this gear (`engine::operating_speed_rad_s`).
    pub w_op: Option<f64>,
    /// The engine maps at w_op (default where w_op is None).
    pub engine: EngineAtSpeed,
}

pub fn step_consts(
    pt: &Powertrain,
    p: &Params,
    vc: &VariantConsts,
    inp: &StepInput,
    st: &State,
) -> StepConsts {
    let w_wh = vehicle::wheel_speed_rad_s(inp.v_mps, p.wheel_radius_m);
    let f_res_n = vehicle::road_load_n(
        vc.f0_n,
        p.f1_n_per_mps,
        p.f2_n_per_mps2,
        vc.mass_kg,
        p.gravity_mps2,
        inp.v_mps,
        inp.grade,
    );
    let t_wh_ev = vehicle::wheel_torque_nm(f_res_n, vc.m_app_ev_kg, inp.a_mps2, p.wheel_radius_m);
    let mode = if inp.v_mps <= 0.0 {
        Mode::Standstill
    } else if t_wh_ev > 0.0 {
        Mode::Traction
    } else {
        Mode::Braking
    };
    let n_split = pt.n_split as u32;
    let n_candidates = match mode {
        Mode::Standstill => 1,
        Mode::Traction => 1 + pt.gear_ratios.len() as u32 * n_split,
        Mode::Braking => n_split,
    };
    let mut sc = StepConsts {
        mode,
        w_wh,
        f_res_n,
        t_wh_ev,
        voc_p: 0.0,
        dis: battery::Branch::default(),
        chg: battery::Branch::default(),
        p_aux_batt_w: battery::terminal_power_w(
            0.0,
            p.aux_power_w + thermal_loop_electric_w(p, st),
            p.dcdc_efficiency,
        ),
        mg_drag_w: p.mg_drag_w(w_wh * p.rear_final_drive),
        s: 0.0,
        n_candidates,
        mg: MachineAtSpeed::new(&pt.machine, w_wh * p.rear_final_drive),
        gears: [GearConsts::default(); MAX_GEARS],
    };
    // Filled in place (the table is large and mostly unused).
    if mode == Mode::Traction {
        for (k, g) in sc.gears.iter_mut().enumerate().take(pt.gear_ratios.len()) {
            g.ratio = pt.gear_ratios[k] * p.front_final_drive;
            let m_app = vc.m_app_ev_kg
                + vehicle::reflected_mass_kg(p.engine_inertia_kgm2, g.ratio, p.wheel_radius_m);
            g.t_wh = vehicle::wheel_torque_nm(f_res_n, m_app, inp.a_mps2, p.wheel_radius_m);
            g.w_kin = w_wh * g.ratio;
            let w_op = engine::operating_speed_rad_s(
                g.w_kin,
                p.idle_speed_rad_s,
                p.engine_max_speed_rad_s,
                k == 0,
            );
            g.w_op = w_op;
            if let Some(w_ice) = w_op {
                g.engine = EngineAtSpeed::new(&pt.engine, w_ice);
            }
        }
    }
    sc.set_state(pt, p, vc, st, inp.dt_s);
    sc
}

impl StepConsts {
    /// The fields that depend on the state: the pack's OCV and branches at its SoC (4.24), and
    /// the equivalence factor. Everything else in a step's constants is the same at any state, so
    /// the DP builds them once per step and sets these at each grid point.
    #[inline(always)]
    pub fn set_state(
        &mut self,
        pt: &Powertrain,
        p: &Params,
        vc: &VariantConsts,
        st: &State,
        dt: f64,
    ) {
        let (dis, chg) = (&mut self.dis, &mut self.chg);
        let (n_s, n_p) = (p.n_series, p.n_parallel);
        // A cell with dynamics (4.27 to 4.31): the step-mean voltage is the OCV shifted by the
        // hysteresis and the RC branch's state, with the RC's own build-up as a resistance, so
        // the current stays (4.24)'s closed form; Voc_p is that effective voltage.
        let voc_p = if dynamic(pt, st) {
            // The resistances at the pack's temperature (4.31).
            let d = pt.cell.dynamics_at_temp(st.soc, dt, st.cell_temp_k);
            let cs = cell_state(st);
            let shift = battery::dynamic_shift_v(&d, &cs);
            let r = (d.r_scale, battery::dynamic_extra_ohm(&d));
            battery::pack_branches_dyn_into(&pt.cell, st.soc, n_s, n_p, shift, r, dis, chg)
        } else {
            battery::pack_branches_into(&pt.cell, st.soc, n_s, n_p, dis, chg)
        };
        // Adaptive ECMS (E.1): s_i = max(s_floor,i, s0 + kp (SoC_ref - SoC_i)), SoC_ref linear
        // in distance (constant when start == end).
        let frac = if vc.cycle_distance_m > 0.0 {
            (st.distance_m / vc.cycle_distance_m).min(1.0)
        } else {
            0.0
        };
        let soc_ref = p.soc_ref_start + (p.soc_ref_end - p.soc_ref_start) * frac;
        self.voc_p = voc_p;
        self.s = (p.s + p.kp * (soc_ref - st.soc)).max(s_floor(p, vc, self.mode, voc_p));
    }
}

/// The floor of the equivalence factor at a step of kind `mode` whose pack OCV is `voc_p` (E.2):
/// the declared `ecms.s_floor`, and in braking steps lifted where the aging price of charge would
/// otherwise outweigh what the charge is worth. One more amp of recovered pack current is worth
/// s Voc_p / Q_lhv (g/s) and its aging costs at most alpha sigma_marginal_max / (3600 n_p);
/// above alpha sigma_marginal_max Q_lhv / (3600 n_p Voc_p) (times 1 + 1e-6) every amp recovered
/// lowers H, so braking recovers all that the machine and the pack can take, at any alpha.
#[inline(always)]
pub fn s_floor(p: &Params, vc: &VariantConsts, mode: Mode, voc_p: f64) -> f64 {
    if mode != Mode::Braking {
        return p.s_floor;
    }
    let lift = p.alpha_g_per_ah * vc.sigma_marginal_max * p.fuel_lhv_j_per_g
        / (3600.0 * p.n_parallel * voc_p)
        * (1.0 + 1e-6);
    // A severity that over- or underflows (outside what designs allow) lifts nothing.
    if lift.is_finite() {
        p.s_floor.max(lift)
    } else {
        p.s_floor
    }
}

/// One evaluated candidate: the operating point and every energy-balance term of the step.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Candidate {
    pub index: u32,
    pub feasible: bool,
    /// Equivalent consumption H (g/s); +inf when infeasible.
    pub h: f64,
    /// Gear engaged (1-based), 0 with the engine decoupled.
    pub gear: u32,
    pub u: f64,
    /// Wheel torque delivered (N m): the demand when feasible.
    pub t_wh: f64,
    pub t_ice: f64,
    pub w_ice: f64,
    pub mdot_gps: f64,
    pub t_mg: f64,
    pub w_mg: f64,
    pub p_mg_w: f64,
    pub p_batt_w: f64,
    pub i_a: f64,
    pub p_i_w: f64,
    pub soc_next: f64,
    pub c_rate: f64,
    pub sigma: f64,
    /// Kinematic crank speed (rad/s), wheel-side torques delivered by each axle (N m) and the
    /// pack resistance of the step (ohm): what `energy_terms` needs.
    pub w_kin: f64,
    pub t_front_del: f64,
    pub t_rear_del: f64,
    pub r_ohm: f64,
    /// Energy terms of the step (J): the balance of MODEL.md "Checks". `evaluate` fills the three
    /// that `apply` sums (chemical, wheel, friction brakes); `energy_terms` the rest, for the
    /// chosen candidate only (the kernel has no use for them).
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

/// The control of candidate `index`: (gear, 1-based, 0 = decoupled; u).
pub fn control(pt: &Powertrain, mode: Mode, index: u32) -> (u32, f64) {
    let n = pt.n_split as u32;
    let span = (n - 1) as f64;
    match mode {
        Mode::Standstill => (0, 0.0),
        // From the most recovery down, so that a tie goes to the most recovery.
        Mode::Braking => (0, (span - index as f64) / span),
        Mode::Traction if index == 0 => (0, 1.0),
        Mode::Traction => {
            let k = (index - 1) / n;
            let j = (index - 1) % n;
            (k + 1, pt.u_min + (1.0 - pt.u_min) * j as f64 / span)
        }
    }
}

/// Evaluates one candidate. `saturate` is the fallback used when no candidate is feasible:
/// instead of rejecting, the engine and machine torques are clipped to their limits, the machine
/// is switched off when the battery cannot take its power, and the candidate reports the wheel
/// torque it actually delivers.
///
/// `bound` is the least H found so far (+inf for none, and in the fallback). The aging term of H
/// is >= 0, so a feasible candidate whose H without it is already >= `bound` cannot win the strict
/// `<` of `decide`: its severity factor (a pow and an exp) is then not computed, and it returns
/// feasible with that lower bound as `h` and `sigma` 0. The decision is the same.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub fn evaluate(
    pt: &Powertrain,
    p: &Params,
    vc: &VariantConsts,
    sc: &StepConsts,
    inp: &StepInput,
    st: &State,
    index: u32,
    saturate: bool,
    bound: f64,
) -> Candidate {
    if saturate {
        return saturated(pt, p, vc, sc, inp, st, index, bound);
    }
    match drive(pt, p, sc, inp, index) {
        Some(d) => complete(&d, p, vc, sc, st, inp.dt_s, bound),
        None => rejected(blank(pt, sc, index)),
    }
}

/// A candidate with only its control filled in.
fn blank(pt: &Powertrain, sc: &StepConsts, index: u32) -> Candidate {
    let (gear, u) = control(pt, sc.mode, index);
    controlled(index, gear, u)
}

/// A feasible candidate of control (index, gear, u) and nothing else.
fn controlled(index: u32, gear: u32, u: f64) -> Candidate {
    Candidate {
        index,
        gear,
        u,
        feasible: true,
        ..Default::default()
    }
}

/// The wheel torque of a candidate and its split (4.13 to 4.16): (T_wh, front wheel-side torque
/// the engine must deliver, rear wheel-side torque of the machine, kinematic crank speed). None
/// for an engaged gear whose own wheel torque is not positive: the engine's inertia would have
/// to be braked, so it is no traction candidate, and never the fallback's choice either.
#[inline(always)]
fn split(sc: &StepConsts, gear: u32, u: f64) -> Option<(f64, f64, f64, f64)> {
    Some(match sc.mode {
        Mode::Standstill => (0.0, 0.0, 0.0, 0.0),
        Mode::Braking => (sc.t_wh_ev, 0.0, u * sc.t_wh_ev, 0.0),
        Mode::Traction if gear == 0 => (sc.t_wh_ev, 0.0, sc.t_wh_ev, 0.0),
        Mode::Traction => {
            let g = &sc.gears[(gear - 1) as usize];
            if g.t_wh <= 0.0 {
                return None;
            }
            (g.t_wh, (1.0 - u) * g.t_wh, u * g.t_wh, g.w_kin)
        }
    })
}

/// The engine of an engaged candidate (4.8, 4.15, 4.17), with clutch slip at idle in first gear
/// (launch): it delivers the front wheel-side torque `t_front`, clipped to its full-load torque
/// when `saturate`. Fills the engine's fields of `c` (a missing fuel rate makes it infeasible) and
/// returns the wheel-side torque delivered; None when the torque is over the full-load curve
/// (not saturated).
#[inline(always)]
fn engine_point(
    pt: &Powertrain,
    p: &Params,
    sc: &StepConsts,
    c: &mut Candidate,
    t_front: f64,
    saturate: bool,
) -> Option<f64> {
    if c.gear == 0 {
        return Some(0.0);
    }
    let g = &sc.gears[(c.gear - 1) as usize];
    let Some(w_ice) = g.w_op else {
        c.feasible = false;
        return Some(0.0);
    };
    let t_max = g.engine.full_load_nm;
    let mut t_ice = vehicle::shaft_torque_nm(t_front, g.ratio, p.front_efficiency);
    if t_ice > t_max {
        if !saturate {
            return None;
        }
        t_ice = t_max;
    }
    let mdot = engine::fuel_rate_at(
        &pt.engine,
        t_ice,
        t_max,
        g.engine.motoring_nm,
        g.engine.fuel_speed,
    );
    c.mdot_gps = mdot.unwrap_or(0.0);
    if mdot.is_none() {
        c.feasible = false;
    }
    c.t_ice = t_ice;
    c.w_ice = w_ice;
    Some(vehicle::wheel_side_torque_nm(
        t_ice,
        g.ratio,
        p.front_efficiency,
    ))
}

/// The wheel-side fields of a candidate once both axles' delivered torques are known: the
/// delivered wheel torque (braking: the friction brakes take whatever the machine does not, so
/// the demand is always met), the wheel and friction-brake energies.
#[inline(always)]
fn wheel_terms(c: &mut Candidate, sc: &StepConsts, t_wh: f64, t_front_del: f64, dt: f64) {
    let mut t_brk = 0.0; // friction brakes (<= 0)
    c.t_wh = match sc.mode {
        Mode::Standstill => 0.0,
        Mode::Braking => {
            t_brk = t_wh - c.t_rear_del;
            t_wh
        }
        Mode::Traction => t_front_del + c.t_rear_del,
    };
    c.t_front_del = t_front_del;
    c.e_wheel_j = c.t_wh * sc.w_wh * dt;
    c.e_brake_j = -t_brk * sc.w_wh * dt;
}

/// The part of a candidate's evaluation (not saturated) that does not depend on the SoC: the
/// split, the machine's torque and electric power, the engine's torque and fuel, the wheel terms.
/// None when the candidate is rejected whatever the battery. The battery's part, which depends on
/// the SoC through the pack's OCV and resistance, is `complete`'s: the DP evaluates this once per
/// step and `complete` at each grid point.
#[derive(Clone, Copy, Debug)]
pub struct Drive {
    c: Candidate,
}

impl Drive {
    pub fn index(&self) -> u32 {
        self.c.index
    }

    pub fn gear(&self) -> u32 {
        self.c.gear
    }

    /// Fuel mass flow (g/s).
    pub fn mdot_gps(&self) -> f64 {
        self.c.mdot_gps
    }

    /// The battery's terminal power (W, > 0 discharging), which does not depend on the SoC.
    pub fn p_batt_w(&self) -> f64 {
        self.c.p_batt_w
    }

    /// False when the SoC-free part already rejects the candidate (no fuel rate at its engine
    /// point): `complete` then returns it infeasible at every state.
    pub fn feasible(&self) -> bool {
        self.c.feasible
    }
}

/// The battery's part of [`complete`] alone: Some((SoC after the step, pack current)) where
/// `complete` would return the candidate feasible, None where it would reject it. The same
/// arithmetic as `complete` (the same `battery_solution`), so the same bits; only the pack's
/// branches and OCV of `sc` are read, and they must be `st.soc`'s.
#[inline(always)]
pub fn battery_end(
    d: &Drive,
    p: &Params,
    vc: &VariantConsts,
    sc: &StepConsts,
    st: &State,
    dt: f64,
) -> Option<(f64, f64)> {
    let cur = battery_solution(p, vc, sc, st, dt, d.c.p_mg_w, d.c.p_batt_w);
    (cur.ok && d.c.feasible).then_some((cur.soc_next, cur.i))
}

/// See [`Drive`].
#[inline(always)]
pub fn drive(
    pt: &Powertrain,
    p: &Params,
    sc: &StepConsts,
    inp: &StepInput,
    index: u32,
) -> Option<Drive> {
    let dt = inp.dt_s;
    let mut c = blank(pt, sc, index);
    let (t_wh, t_front, t_rear, w_kin) = split(sc, c.gear, c.u)?;
    if c.gear > 0 {
        // Cheap engine checks first: a gear whose speed is out of range, or a torque above the
        // full-load curve, rejects the candidate before the machine and the battery.
        let g = &sc.gears[(c.gear - 1) as usize];
        if g.w_op.is_none()
            || vehicle::shaft_torque_nm(t_front, g.ratio, p.front_efficiency)
                > g.engine.full_load_nm
        {
            return None;
        }
    }
    // Machine (4.9, 4.16, 4.21, 4.22).
    let t_mg = vehicle::shaft_torque_nm(t_rear, p.rear_final_drive, p.rear_efficiency);
    if !sc.mg.within_limits_at(t_mg, p.mg_max_speed_rad_s) {
        return None;
    }
    let (p_mg, p_batt) = machine_power(pt, sc, t_mg);
    c.t_mg = t_mg;
    c.w_mg = sc.mg.w_rad_s;
    c.p_mg_w = p_mg;
    c.p_batt_w = p_batt;
    c.t_rear_del = vehicle::wheel_side_torque_nm(t_mg, p.rear_final_drive, p.rear_efficiency);
    let t_front_del = engine_point(pt, p, sc, &mut c, t_front, false)?;
    c.w_kin = w_kin;
    wheel_terms(&mut c, sc, t_wh, t_front_del, dt);
    Some(Drive { c })
}

/// A candidate's evaluation from its SoC-free part at the state `st` (the pack's branches in
/// `sc` belong to `st.soc`): the battery (4.23 to 4.26) with its limits, rejected when they do
/// not hold, then the aging rate and the equivalent consumption H.
#[inline(always)]
pub fn complete(
    d: &Drive,
    p: &Params,
    vc: &VariantConsts,
    sc: &StepConsts,
    st: &State,
    dt: f64,
    bound: f64,
) -> Candidate {
    let mut c = d.c;
    let cur = battery_solution(p, vc, sc, st, dt, c.p_mg_w, c.p_batt_w);
    if !cur.ok {
        return rejected(controlled(c.index, c.gear, c.u));
    }
    battery_terms(&mut c, sc, &cur, dt);
    priced(c, p, vc, sc, st, dt, bound)
}

/// The battery's fields of a candidate from its solution.
#[inline(always)]
fn battery_terms(c: &mut Candidate, sc: &StepConsts, cur: &BatteryPoint, dt: f64) {
    c.p_mg_w = cur.p_mg;
    c.p_batt_w = cur.p_batt;
    c.i_a = cur.i;
    c.p_i_w = battery::internal_power_w(sc.voc_p, cur.i);
    c.soc_next = cur.soc_next;
    c.r_ohm = cur.r;
    c.e_chem_j = c.p_i_w * dt;
}

/// The share of a pack current `i_a` (A, > 0 discharging) that the cell's Ah-throughput counts
/// (MODEL.md "Aging", the throughput convention `aging.throughput_directions`): 1 with both
/// directions counted (A = sum |I_cell| dt / 3600); with one direction, 1 discharging and 0
/// charging (A = the charge drawn, Wang et al.'s cycles x DOD x capacity).
#[inline(always)]
pub fn aged_share(p: &Params, i_a: f64) -> f64 {
    if p.throughput_directions == 1.0 && i_a < 0.0 {
        0.0
    } else {
        1.0
    }
}

/// The C-rate and the equivalent consumption H of an evaluated candidate (MODEL.md "Energy
/// management"): fuel, priced electricity, the start penalty, then the priced aging (only when
/// it can still matter, see `bound`); +inf when infeasible.
#[inline(always)]
fn priced(
    mut c: Candidate,
    p: &Params,
    vc: &VariantConsts,
    sc: &StepConsts,
    st: &State,
    dt: f64,
    bound: f64,
) -> Candidate {
    // Aging: cell C-rate (MODEL.md "Aging"). The severity factor is computed below only when H
    // needs it (alpha > 0 and the candidate can still win); `decide` computes the chosen one's.
    let i_cell = c.i_a.abs() / p.n_parallel;
    c.c_rate = i_cell / p.cell_capacity_ah;
    let i_aged = i_cell * aged_share(p, c.i_a);
    let start = c.gear > 0 && !st.engine_on;
    if !c.feasible {
        c.h = f64::INFINITY;
        return c;
    }
    // The sums keep one order, fuel + electricity (+ aging) + start, so that the lower bound
    // (aging left out) is <= the full H in floating point too.
    let energy = c.mdot_gps + sc.s * c.p_i_w / p.fuel_lhv_j_per_g;
    let penalty = if start { p.start_penalty_g / dt } else { 0.0 };
    let lower = energy + penalty;
    c.h = if p.alpha_g_per_ah > 0.0 && lower < bound {
        c.sigma = severity(p, vc, c.c_rate);
        energy + p.alpha_g_per_ah * c.sigma * i_aged / 3600.0 + penalty
    } else {
        lower
    };
    c
}

/// The fallback's evaluation (see `evaluate`): the engine and machine torques clipped to their
/// limits, the machine switched off when the battery cannot take its power, the engine given
/// what the machine leaves of the demand.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn saturated(
    pt: &Powertrain,
    p: &Params,
    vc: &VariantConsts,
    sc: &StepConsts,
    inp: &StepInput,
    st: &State,
    index: u32,
    bound: f64,
) -> Candidate {
    let dt = inp.dt_s;
    let mut c = blank(pt, sc, index);
    let Some((t_wh, _, t_rear, w_kin)) = split(sc, c.gear, c.u) else {
        return rejected(c);
    };
    let mut t_mg = vehicle::shaft_torque_nm(t_rear, p.rear_final_drive, p.rear_efficiency);
    if !sc.mg.within_limits_at(t_mg, p.mg_max_speed_rad_s) {
        // Above the maximum speed the machine gives no torque.
        let t_lim = if sc.mg.w_rad_s <= p.mg_max_speed_rad_s {
            sc.mg.torque_max_nm
        } else {
            0.0
        };
        t_mg = t_mg.clamp(-t_lim, t_lim);
    }
    let mut cur = battery_point(p, vc, sc, st, dt, t_mg, pt);
    if !cur.ok {
        t_mg = 0.0;
        cur = battery_point(p, vc, sc, st, dt, t_mg, pt);
    }
    c.t_mg = t_mg;
    c.w_mg = sc.mg.w_rad_s;
    c.t_rear_del = vehicle::wheel_side_torque_nm(t_mg, p.rear_final_drive, p.rear_efficiency);
    battery_terms(&mut c, sc, &cur, dt);
    // No candidate delivers more than the trace asks for.
    let t_front = t_wh - c.t_rear_del;
    let t_front_del = engine_point(pt, p, sc, &mut c, t_front, true).unwrap_or(0.0);
    c.w_kin = w_kin;
    wheel_terms(&mut c, sc, t_wh, t_front_del, dt);
    priced(c, p, vc, sc, st, dt, bound)
}

/// The energy terms of a candidate's step that only the trace and the balance check read
/// (MODEL.md "Checks"): engine brake energy, clutch slip, driveline, machine, I^2 R and auxiliary
/// losses. `decide` fills them for the chosen candidate.
pub fn energy_terms(c: &mut Candidate, sc: &StepConsts, dt: f64) {
    let w_wh = sc.w_wh;
    c.e_ice_j = c.t_ice * c.w_ice * dt;
    // Clutch slip: the engine runs at w_ice, its output shaft at the kinematic speed.
    c.e_slip_j = c.t_ice * (c.w_ice - c.w_kin) * dt;
    // Driveline losses: shaft power in (the clutch output at the kinematic speed for the engine)
    // minus wheel power out, for both axles.
    c.e_drive_loss_j =
        (c.t_ice * c.w_kin - c.t_front_del * w_wh + c.t_mg * c.w_mg - c.t_rear_del * w_wh) * dt;
    c.e_mg_loss_j = (c.p_mg_w - c.t_mg * c.w_mg) * dt;
    c.e_batt_loss_j = c.r_ohm * c.i_a * c.i_a * dt;
    c.e_aux_j = sc.p_aux_batt_w * dt;
}

/// An infeasible candidate: +inf in the search, never the fallback's choice either.
fn rejected(mut c: Candidate) -> Candidate {
    c.feasible = false;
    c.h = f64::INFINITY;
    c.t_wh = f64::NEG_INFINITY;
    c
}

/// Severity factor sigma(c, T) = Gamma_nom / Gamma(c, T) (MODEL.md "Aging"), with the nominal
/// rate term computed once per variant.
pub fn severity(p: &Params, vc: &VariantConsts, c_rate: f64) -> f64 {
    // The last few computed on this thread are kept: a step prices its winner in the search and
    // again when it is evaluated whole (`chosen`), and pow and exp are most of the cost.
    let key = [c_rate, p.cell_temp_k, vc.rate_nom].map(f64::to_bits);
    let kept = SEVERITIES.get();
    if let Some(&(_, sigma)) = kept.iter().find(|(k, _)| *k == key) {
        return sigma;
    }
    let sigma = severity_uncached(p, vc, c_rate);
    let mut next = [(key, sigma); SEVERITIES_KEPT];
    next[1..].copy_from_slice(&kept[..SEVERITIES_KEPT - 1]);
    SEVERITIES.set(next);
    sigma
}

/// [`severity`] computed, not looked up: the same number, for callers whose C-rates hardly repeat
/// (the DP's grid points), where the lookup costs more than it saves.
pub fn severity_uncached(p: &Params, vc: &VariantConsts, c_rate: f64) -> f64 {
    (aging::rate_term(c_rate, p.cell_temp_k) / vc.rate_nom).powf(1.0 / aging::Z)
}

/// How many severities `severity` keeps.
const SEVERITIES_KEPT: usize = 4;

thread_local! {
    /// The last severities computed on this thread, newest first: (the bits of C-rate,
    /// temperature and nominal rate term; sigma). An unused entry's keys are all-ones NaNs, and
    /// a call with them would get NaN, as computing it would give.
    static SEVERITIES: std::cell::Cell<[([u64; 3], f64); SEVERITIES_KEPT]> =
        const { std::cell::Cell::new([([u64::MAX; 3], f64::NAN); SEVERITIES_KEPT]) };
}

struct BatteryPoint {
    ok: bool,
    p_mg: f64,
    p_batt: f64,
    i: f64,
    r: f64,
    soc_next: f64,
}

/// The machine's electric power at torque `t_mg` (4.21, 4.22) and the battery's terminal power
/// with the auxiliaries (4.23).
#[inline(always)]
fn machine_power(pt: &Powertrain, sc: &StepConsts, t_mg: f64) -> (f64, f64) {
    let eta = pt.machine.efficiency_at_speed(t_mg, sc.mg.efficiency_speed);
    let p_mg = machine::electric_power_w(t_mg, sc.mg.w_rad_s, eta, sc.mg_drag_w);
    (p_mg, p_mg + sc.p_aux_batt_w)
}

#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn battery_point(
    p: &Params,
    vc: &VariantConsts,
    sc: &StepConsts,
    st: &State,
    dt: f64,
    t_mg: f64,
    pt: &Powertrain,
) -> BatteryPoint {
    let (p_mg, p_batt) = machine_power(pt, sc, t_mg);
    battery_solution(p, vc, sc, st, dt, p_mg, p_batt)
}

/// The pack's current for terminal power `p_batt` at the state's branches (4.24) and its limits:
/// the current limits, the SoC window after the step (4.25), the cell voltage window.
#[inline(always)]
fn battery_solution(
    p: &Params,
    vc: &VariantConsts,
    sc: &StepConsts,
    st: &State,
    dt: f64,
    p_mg: f64,
    p_batt: f64,
) -> BatteryPoint {
    let b = if p_batt < 0.0 { &sc.chg } else { &sc.dis };
    // (4.24) on the segment of the current axis that holds |P_batt|: Voc -> E, R -> G.
    let seg = b.segment_of_power(p_batt.abs());
    let (e, g) = (b.e_v[seg], b.g_ohm[seg]);
    let (mut ok, i) = match battery::current_a(e, g, p_batt) {
        Some(i) => (true, i),
        // Beyond the segment's maximum power: the fallback draws that power's current.
        None => (false, e / (2.0 * g)),
    };
    ok &= i <= vc.i_discharge_max_a && -i <= vc.i_charge_max_a;
    let soc_next = battery::soc_after(st.soc, i, dt, vc.q_pack_ah);
    ok &= battery::soc_allowed(st.soc, soc_next, p.soc_min, p.soc_max);
    // The cell voltage window with the resistance of this current (MODEL.md "Battery").
    let v_cell = battery::branch_voltage_v(b, seg, i) / p.n_series;
    ok &= v_cell >= p.cell_v_min && v_cell <= p.cell_v_max;
    BatteryPoint {
        ok,
        p_mg,
        p_batt,
        i,
        r: battery::branch_resistance_ohm(b, sc.voc_p, seg, i),
        soc_next,
    }
}

/// A search of a step's candidates that stands in for the scalar loop where it can (the CPU
/// path's vector lanes, `cpu::simd`): Some(the scalar loop's result: the feasible candidate of
/// least H, ties to the lower index, None when none is feasible), or None to leave the step to
/// the scalar loop. It may keep state from step to step (a buffer, a hint of where to start),
/// which must never change its result. The step model knows no search but its own.
pub trait Search {
    /// The search of one step, or None.
    fn search(
        &mut self,
        pt: &Powertrain,
        p: &Params,
        vc: &VariantConsts,
        sc: &StepConsts,
        inp: &StepInput,
        st: &State,
    ) -> Option<Option<u32>>;
}

/// The scalar loop alone.
#[derive(Clone, Copy, Debug, Default)]
pub struct Scalar;

impl Search for Scalar {
    #[inline(always)]
    fn search(
        &mut self,
        _: &Powertrain,
        _: &Params,
        _: &VariantConsts,
        _: &StepConsts,
        _: &StepInput,
        _: &State,
    ) -> Option<Option<u32>> {
        None
    }
}

/// The decision of one step: the feasible candidate of least H (ties to the lower index) as
/// `by` or the scalar loop finds it; when none is feasible but some would be without the SoC
/// floor, the one of those that ends at the highest SoC (the trace is followed, the floor gives
/// way: docs/MODEL.md "SoC window"); else the fallback candidate delivering the most wheel torque
/// (the step is then unmet). The CPU path's `cpu::decide` passes its vector lanes.
#[inline(always)]
pub fn decide_in<S: Search + ?Sized>(
    pt: &Powertrain,
    p: &Params,
    vc: &VariantConsts,
    inp: &StepInput,
    st: &State,
    by: &mut S,
) -> (Candidate, bool) {
    let sc = step_consts(pt, p, vc, inp, st);
    let searched = by
        .search(pt, p, vc, &sc, inp, st)
        .unwrap_or_else(|| search_scalar(pt, p, vc, &sc, inp, st));
    let floorless;
    let (index, unmet, pe) = match searched {
        Some(index) => (index, false, p),
        None => {
            floorless = without_floor(p);
            match highest_end_soc(pt, &floorless, vc, &sc, inp, st) {
                Some(index) => (index, false, &floorless),
                None => (fallback(pt, p, vc, &sc, inp, st), true, p),
            }
        }
    };
    // The chosen candidate again, whole: the same inputs give the same numbers (its bound was
    // above its H when it won, so the aging term was computed then too).
    (chosen(pt, pe, vc, &sc, inp, st, index, unmet), unmet)
}

/// [`decide_in`] with the plain scalar loop: the reference the tests hold every other search to
/// (same decisions, so the same results to the byte).
pub fn decide_scalar(
    pt: &Powertrain,
    p: &Params,
    vc: &VariantConsts,
    inp: &StepInput,
    st: &State,
) -> (Candidate, bool) {
    decide_in(pt, p, vc, inp, st, &mut Scalar)
}

/// Candidate `index` of a step evaluated whole, as a decision takes it (`saturate` on unmet
/// steps), its severity and energy terms filled in.
#[allow(clippy::too_many_arguments)]
pub fn chosen(
    pt: &Powertrain,
    p: &Params,
    vc: &VariantConsts,
    sc: &StepConsts,
    inp: &StepInput,
    st: &State,
    index: u32,
    saturate: bool,
) -> Candidate {
    let mut best = evaluate(pt, p, vc, sc, inp, st, index, saturate, f64::INFINITY);
    // `priced` has computed the severity of this C-rate where it priced aging (sigma is 0 where
    // it did not; a computed 0 is computed again to the same 0).
    if best.sigma == 0.0 {
        best.sigma = severity(p, vc, best.c_rate);
    }
    energy_terms(&mut best, sc, inp.dt_s);
    best
}

/// The unmet decision of a step alone: `decide`'s last stage, the saturated candidate delivering
/// the most wheel torque (the DP's choice where none of its candidates is feasible; its grid ends
/// at SoC_min, so it has no floor stage: docs/MODEL.md).
pub fn unmet_decision(
    pt: &Powertrain,
    p: &Params,
    vc: &VariantConsts,
    inp: &StepInput,
    st: &State,
) -> Candidate {
    let sc = step_consts(pt, p, vc, inp, st);
    let index = fallback(pt, p, vc, &sc, inp, st);
    chosen(pt, p, vc, &sc, inp, st, index, true)
}

/// A recorded decision (the GPU path's, or the DP's) evaluated again in f64, as `decide` would
/// have returned it: a met step without the SoC floor (the floor only decides feasibility, so
/// this is the same candidate whether the search or the floor stage chose it), an unmet one in
/// the saturated form. None when the step has no candidate `index` here.
pub fn replayed(
    pt: &Powertrain,
    p: &Params,
    vc: &VariantConsts,
    inp: &StepInput,
    st: &State,
    index: u32,
    unmet: bool,
) -> Option<Candidate> {
    let sc = step_consts(pt, p, vc, inp, st);
    if index >= sc.n_candidates {
        return None;
    }
    Some(if unmet {
        chosen(pt, p, vc, &sc, inp, st, index, true)
    } else {
        chosen(pt, &without_floor(p), vc, &sc, inp, st, index, false)
    })
}

/// The scalar search: every candidate in index order. Only the index and H are kept: with
/// `evaluate` inlined, the terms that the comparison does not read are not computed, and no
/// candidate is copied.
fn search_scalar(
    pt: &Powertrain,
    p: &Params,
    vc: &VariantConsts,
    sc: &StepConsts,
    inp: &StepInput,
    st: &State,
) -> Option<u32> {
    let mut best_h = f64::INFINITY;
    let mut best = None;
    for index in 0..sc.n_candidates {
        let c = evaluate(pt, p, vc, sc, inp, st, index, false, best_h);
        if c.feasible && c.h < best_h {
            best_h = c.h;
            best = Some(index);
        }
    }
    best
}

/// The variant with no SoC floor: every candidate's end SoC passes the window's lower bound.
fn without_floor(p: &Params) -> Params {
    Params {
        soc_min: f64::NEG_INFINITY,
        ..*p
    }
}

/// The second stage of `decide` (run with the floor removed from `p`): the feasible candidate
/// ending at the highest SoC, ties to the lower index; None when none is feasible.
fn highest_end_soc(
    pt: &Powertrain,
    p: &Params,
    vc: &VariantConsts,
    sc: &StepConsts,
    inp: &StepInput,
    st: &State,
) -> Option<u32> {
    let mut best_soc = f64::NEG_INFINITY;
    let mut best = None;
    for index in 0..sc.n_candidates {
        let c = evaluate(pt, p, vc, sc, inp, st, index, false, f64::INFINITY);
        if c.feasible && c.soc_next > best_soc {
            best_soc = c.soc_next;
            best = Some(index);
        }
    }
    best
}

/// The fallback of `decide` when no candidate is feasible, even without the SoC floor: the
/// saturated candidate delivering the most wheel torque, ties to the lower index.
fn fallback(
    pt: &Powertrain,
    p: &Params,
    vc: &VariantConsts,
    sc: &StepConsts,
    inp: &StepInput,
    st: &State,
) -> u32 {
    let mut best_t = f64::NEG_INFINITY;
    let mut best = 0;
    for index in 0..sc.n_candidates {
        let c = evaluate(pt, p, vc, sc, inp, st, index, true, f64::INFINITY);
        if c.t_wh > best_t {
            best_t = c.t_wh;
            best = index;
        }
    }
    best
}

/// Applies a decision: state update (4.25) and accumulators.
pub fn apply(
    pt: &Powertrain,
    c: &Candidate,
    unmet: bool,
    p: &Params,
    inp: &StepInput,
    st: &mut State,
    acc: &mut Accum,
) {
    let dt = inp.dt_s;
    let start = c.gear > 0 && !st.engine_on;
    acc.fuel_g += c.mdot_gps * dt + if start { p.start_penalty_g } else { 0.0 };
    acc.engine_starts += start as u32;
    acc.batt_j += c.p_batt_w * dt;
    acc.chem_j += c.e_chem_j;
    if c.e_wheel_j > 0.0 {
        acc.wheel_pos_j += c.e_wheel_j;
    } else {
        acc.wheel_neg_j += c.e_wheel_j;
    }
    if c.t_wh < 0.0 && c.p_mg_w < 0.0 {
        acc.regen_j -= c.p_mg_w * dt;
    }
    acc.brake_j += c.e_brake_j;
    let ah = c.i_a.abs() * aged_share(p, c.i_a) / p.n_parallel * dt / 3600.0;
    acc.ah_cell += ah;
    // The controller priced the step's aging at battery.cell_temp_c; it ages at the pack's.
    let sigma = if st.cell_temp_k == p.cell_temp_k {
        c.sigma
    } else {
        aging::severity(c.c_rate, st.cell_temp_k, p.c_nom, p.t_nom_k)
    };
    acc.ah_eff_cell += sigma * ah;
    acc.peak_c_rate = acc.peak_c_rate.max(c.c_rate);
    acc.loop_j += thermal_loop_electric_w(p, st) * dt;
    acc.time_s += dt;
    acc.temp_ks += st.cell_temp_k * dt;
    // A step that takes the SoC below SoC_min by more than the floor rule's tolerance, or out
    // of [0, 1], is unmet; the SoC stays in [0, 1].
    let sunk = c.soc_next < p.soc_min - SOC_FLOOR_TOLERANCE && c.soc_next < st.soc;
    let outside = !(0.0..=1.0).contains(&c.soc_next);
    acc.unmet_steps += (unmet || sunk || outside) as u32;
    if c.mdot_gps > 0.0 {
        acc.fire_m = acc.fire_m.min(st.distance_m);
    }
    let soc = c.soc_next.clamp(0.0, 1.0);
    acc.soc_lowest = acc.soc_lowest.min(soc);
    if dynamic(pt, st) {
        // (4.27), (4.28) at the step's start SoC and temperature (4.31), the cell carrying
        // 1 / n_p of the current.
        let d = pt.cell.dynamics_at_temp(st.soc, dt, st.cell_temp_k);
        let next = battery::cell_state_after(&d, &cell_state(st), c.i_a / p.n_parallel, dt);
        (st.v_rc_v, st.hyst) = (next.v_rc_v, next.hyst);
    }
    st.soc = soc;
    st.engine_on = c.gear > 0;
    st.distance_m += inp.v_mps * dt;
    if lumped(p) {
        st.cell_temp_k = pack_temp_after_k(p, c, st.cell_temp_k, dt);
    }
    acc.temp_peak_k = acc.temp_peak_k.max(st.cell_temp_k);
}

/// The pack's temperature after a step of `dt` from `temp_k` with candidate `c` (T.1): the
/// cells' heat is the pack's loss P_i - P_batt (every loss inside the cells), the loop's from
/// the step's start (T.2); the heat capacity and conductance are the cells' times their number.
#[inline(always)]
pub fn pack_temp_after_k(p: &Params, c: &Candidate, temp_k: f64, dt: f64) -> f64 {
    let cells = p.n_series * p.n_parallel;
    let q_cells = c.p_i_w - c.p_batt_w;
    let q_loop = thermal::loop_heat_w(temp_k, p.band_low_k, p.band_high_k, p.loop_heat_w);
    thermal::temp_after_k(
        temp_k,
        p.ambient_k,
        q_cells + q_loop,
        cells * p.cell_heat_capacity_j_per_k,
        cells * p.cell_conductance_w_per_k,
        dt,
    )
}
