// The per-step decision of src/ecms.rs, one invocation per variant, `chunk.step_count` steps per
// dispatch. Functions carry the names of their Rust twins (step_consts, control, evaluate,
// battery_point, severity, decide, apply) and compute what they compute; the differences are f32,
// sentinels for the infinities, quantities shared by many candidates looked up once
// (StepConsts.mg, GearConsts), and the SoC in exact fixed point (shared/fixed.wgsl). The Rust
// evaluate is written as stages (drive: the SoC-free part; complete: the battery; saturated: the
// fallback) so that the CPU DP can share the first between grid points; this evaluate is one
// function with the same arithmetic in the same order.
//
// Candidates (MODEL.md "Energy management", ecms.rs module doc):
// - traction: index 0 pure electric (engine decoupled and off, u = 1); index 1 + k n_split + j is
//   gear k + 1 with split u_j = u_min + (1 - u_min) j / (n_split - 1);
// - braking: index j recovers the share 1 - j / (n_split - 1) through the machine (index 0 all);
// - standstill: one candidate.

// #include "shared/layout.wgsl"
// #include "shared/fixed.wgsl"
// #include "shared/maps.wgsl"
// #include "shared/vehicle.wgsl"
// #include "shared/engine.wgsl"
// #include "shared/machine.wgsl"
// #include "shared/battery.wgsl"
// #include "shared/aging.wgsl"
// #include "shared/thermal.wgsl"

@group(0) @binding(0) var<storage, read> tables: array<f32>;
@group(0) @binding(1) var<uniform> header: GpuTables;
@group(0) @binding(2) var<storage, read> steps: array<GpuStep>;
@group(0) @binding(3) var<storage, read> params: array<GpuParams>;
@group(0) @binding(4) var<storage, read_write> state: array<GpuState>;
@group(0) @binding(5) var<storage, read_write> accum: array<GpuAccum>;
@group(0) @binding(6) var<uniform> chunk: GpuChunk;
@group(0) @binding(7) var<storage, read_write> decisions: array<u32>;

override WORKGROUP_SIZE: u32 = 64u;
// decide's search and the DP's backward pass (dp_step.wgsl) with their cuts (true), or every
// candidate in index order (false: the tests' reference, GpuConfig::search_cuts).
override SEARCH_CUTS: bool = true;

// ecms::Mode
const MODE_STANDSTILL: u32 = 0u;
const MODE_TRACTION: u32 = 1u;
const MODE_BRAKING: u32 = 2u;

// ecms::State, the SoC in fixed point.
struct State {
    soc: Fixed,
    engine_on: bool,
    distance_m: f32,
    cell_temp_k: f32,
    v_rc_v: f32,
    hyst: f32,
}

// GpuState <-> State.
fn state_of(s: GpuState) -> State {
    return State(Fixed(s.soc_hi, s.soc_lo), s.engine_on != 0u, s.distance_m, s.cell_temp_k, s.v_rc_v, s.hyst);
}

fn gpu_state(st: State) -> GpuState {
    return GpuState(st.soc.hi, st.soc.lo, u32(st.engine_on), st.distance_m, st.cell_temp_k, st.v_rc_v, st.hyst, 0u);
}

// ecms::lumped and ecms::loop_electric_w: the thermal loop's electric power at a step that
// starts at st (T.2, T.3), 0 without the lumped model.
fn lumped(p: GpuParams) -> bool {
    return p.thermal_lumped == 1.0;
}

fn thermal_loop_electric_w(p: GpuParams, st: State) -> f32 {
    if !lumped(p) {
        return 0.0;
    }
    let q = loop_heat_w(st.cell_temp_k, p.band_low_k, p.band_high_k, p.loop_heat_w);
    return loop_electric_w(q, p.heating_cop, p.cooling_cop);
}

// ecms::StepConsts: the same members under the same names, in the same order, but the Rust
// twin's `gears` array: this kernel computes one gear's GearConsts when its candidate loop
// enters the gear (next_gear_consts), one gear's worth of registers instead of MAX_GEARS.
struct StepConsts {
    mode: u32,
    w_wh: f32,
    f_res_n: f32,
    t_wh_ev: f32,
    voc_p: f32,
    dis: Branch,
    chg: Branch,
    p_aux_batt_w: f32,
    // The machine's drag loss at the step's speed (4.21a), drawn at zero torque.
    mg_drag_w: f32,
    s: f32,
    n_candidates: u32,
    // The machine maps at this step's machine speed (the same for every candidate), looked up
    // once (model::machine::MachineAtSpeed).
    mg: MachineAtSpeed,
}

// ecms::s_floor (E.2): the declared floor, in braking steps lifted where the aging price of
// recovered charge would outweigh what the charge is worth.
fn s_floor(p: GpuParams, mode: u32, voc_p: f32) -> f32 {
    if mode != MODE_BRAKING {
        return p.s_floor;
    }
    let lift = p.alpha_g_per_ah * p.sigma_marginal_max * p.fuel_lhv_j_per_g
        / (3600.0 * p.n_parallel * voc_p) * (1.0 + 1e-6);
    // A severity that over- or underflows lifts nothing (inf and NaN fail the comparison).
    if !(abs(lift) <= 3.4e38) {
        return p.s_floor;
    }
    return max(p.s_floor, lift);
}

// Params::mg_drag_w (4.21a): the machine's loss at zero torque at speed w.
fn mg_drag_w(p: GpuParams, w_rad_s: f32) -> f32 {
    let x = abs(w_rad_s / p.mg_max_speed_rad_s);
    return p.mg_drag_iron_w * x * sqrt(x) + p.mg_drag_mech_w * x * x;
}

fn step_consts(p: GpuParams, inp: GpuStep, st: State) -> StepConsts {
    let w_wh = wheel_speed_rad_s(inp.v_mps, p.wheel_radius_m);
    let f_res_n = road_load_n(
        p.f0_n,
        p.f1_n_per_mps,
        p.f2_n_per_mps2,
        p.mass_kg,
        p.gravity_mps2,
        inp.v_mps,
        inp.grade,
    );
    let t_wh_ev = wheel_torque_nm(f_res_n, p.m_app_ev_kg, inp.a_mps2, p.wheel_radius_m);
    var mode = MODE_BRAKING;
    if inp.v_mps <= 0.0 {
        mode = MODE_STANDSTILL;
    } else if t_wh_ev > 0.0 {
        mode = MODE_TRACTION;
    }
    let n_split = header.n_split;
    var n_candidates = n_split;
    if mode == MODE_STANDSTILL {
        n_candidates = 1u;
    } else if mode == MODE_TRACTION {
        n_candidates = 1u + header.n_gears * n_split;
    }
    let soc = fixed_to_f32(st.soc);
    // battery::pack_branches: the OCV and both branches at the SoC, its segment found once.
    let ss = segment(header.ocv_v.x_off, header.ocv_v.n, soc);
    let ocv0 = tables[header.ocv_v.y_off + ss.i];
    let ocv1 = tables[header.ocv_v.y_off + ss.i + 1u];
    // The cell's dynamics (4.27 to 4.31), as StepConsts::set_state: the OCV shifted by the
    // hysteresis and the RC branch's state, the resistances at the pack's temperature, the RC's
    // build-up as a resistance (a table without dynamics adds 0 and 0, its factor is 1).
    let dy = dynamics_at(ss, inp.dt_s, st.cell_temp_k);
    let shift = dy.hyst_v * st.hyst - dy.mean * st.v_rc_v;
    let extra = dy.r1_ohm * (1.0 - dy.mean);
    let voc_p = pack_voc_v(p.n_series, ocv0 + ss.t * (ocv1 - ocv0) + shift);
    let dis = pack_branch(voc_p, header.cell_r.r_discharge_off, ss, p.n_series, p.n_parallel, false, dy.r_scale, extra);
    let chg = pack_branch(voc_p, header.cell_r.r_charge_off, ss, p.n_series, p.n_parallel, true, dy.r_scale, extra);
    // Adaptive ECMS (E.1): s_i = max(s_floor,i, s0 + kp (SoC_ref - SoC_i)), SoC_ref linear in
    // distance; the floor (E.2) as ecms::s_floor.
    var frac = 0.0;
    if p.cycle_distance_m > 0.0 {
        frac = min(st.distance_m / p.cycle_distance_m, 1.0);
    }
    let soc_ref = p.soc_ref_start + (p.soc_ref_end - p.soc_ref_start) * frac;
    return StepConsts(
        mode,
        w_wh,
        f_res_n,
        t_wh_ev,
        voc_p,
        dis,
        chg,
        terminal_power_w(0.0, p.aux_power_w + thermal_loop_electric_w(p, st), p.dcdc_efficiency),
        mg_drag_w(p, w_wh * p.rear_final_drive),
        max(p.s + p.kp * (soc_ref - soc), s_floor(p, mode, voc_p)),
        n_candidates,
        machine_at_speed(w_wh * p.rear_final_drive),
    );
}

// ecms::Candidate without the energy-balance terms only the trace reports (e_ice_j,
// e_drive_loss_j, e_mg_loss_j, e_batt_loss_j, e_aux_j, e_slip_j): apply needs none of them.
struct Candidate {
    index: u32,
    feasible: bool,
    h: f32,
    gear: u32,
    u: f32,
    t_wh: f32,
    t_ice: f32,
    w_ice: f32,
    mdot_gps: f32,
    t_mg: f32,
    w_mg: f32,
    p_mg_w: f32,
    p_batt_w: f32,
    i_a: f32,
    p_i_w: f32,
    soc_next: Fixed,
    c_rate: f32,
    sigma: f32,
    e_chem_j: f32,
    e_wheel_j: f32,
    e_brake_j: f32,
}

// The (gear, u) ecms::control returns.
struct Control {
    gear: u32,
    u: f32,
}

fn control(mode: u32, index: u32) -> Control {
    let n = header.n_split;
    let span = f32(n - 1u);
    if mode == MODE_STANDSTILL {
        return Control(0u, 0.0);
    }
    if mode == MODE_BRAKING {
        // From the most recovery down, so that a tie goes to the most recovery.
        return Control(0u, (span - f32(index)) / span);
    }
    if index == 0u {
        return Control(0u, 1.0);
    }
    let k = (index - 1u) / n;
    let j = (index - 1u) % n;
    return Control(k + 1u, header.u_min + (1.0 - header.u_min) * f32(j) / span);
}

// ecms::GearConsts, what every traction candidate of one gear shares: ratio, wheel torque with
// the engine inertia (4.13, 4.14), crank speed (4.8), the operating speed and the engine maps
// there. The same members as the Rust twin, plus `gear`: the Rust twin is an element of
// StepConsts.gears, indexed by the gear; this one is computed per gear and says which.
struct GearConsts {
    gear: u32,
    ratio: f32,
    t_wh: f32,
    w_kin: f32,
    w_op: MaybeF32,
    engine: EngineAtSpeed,
}

fn gear_consts(p: GpuParams, sc: StepConsts, inp: GpuStep, gear: u32) -> GearConsts {
    let ratio = tables[header.gears_off + gear - 1u] * p.front_final_drive;
    let m_app = p.m_app_ev_kg + reflected_mass_kg(p.engine_inertia_kgm2, ratio, p.wheel_radius_m);
    let t_wh = wheel_torque_nm(sc.f_res_n, m_app, inp.a_mps2, p.wheel_radius_m);
    let w_kin = sc.w_wh * ratio;
    let w_op = operating_speed_rad_s(
        w_kin,
        p.idle_speed_rad_s,
        p.engine_max_speed_rad_s,
        gear == 1u,
    );
    var engine = EngineAtSpeed();
    if w_op.some {
        engine = engine_at_speed(w_op.value);
    }
    return GearConsts(gear, ratio, t_wh, w_kin, w_op, engine);
}

// An infeasible candidate: +inf in the search, never the fallback's choice either (the twin of
// ecms::rejected).
fn rejected(c: Candidate) -> Candidate {
    var r = c;
    r.feasible = false;
    r.h = F32_MAX;
    r.t_wh = -F32_MAX;
    return r;
}

// ecms::split: the wheel torque (4.13 to 4.16), the wheel-side torque the engine must deliver and
// the machine's (< 0: generating); ok false where an engaged gear's own inertia would have to be
// braked (not a traction candidate, and never the fallback's choice).
struct Split {
    ok: bool,
    t_wh: f32,
    t_front: f32,
    t_rear: f32,
}

fn split(sc: StepConsts, gc: GearConsts, gear: u32, u: f32) -> Split {
    if sc.mode == MODE_STANDSTILL {
        return Split(true, 0.0, 0.0, 0.0);
    }
    if sc.mode == MODE_BRAKING {
        return Split(true, sc.t_wh_ev, 0.0, u * sc.t_wh_ev);
    }
    if gear == 0u {
        return Split(true, sc.t_wh_ev, 0.0, sc.t_wh_ev);
    }
    if gc.t_wh <= 0.0 {
        return Split(false, gc.t_wh, 0.0, 0.0);
    }
    return Split(true, gc.t_wh, (1.0 - u) * gc.t_wh, u * gc.t_wh);
}

// The cheap engine checks of an engaged gear (ecms::drive's): its speed in range and the shaft
// torque of the front wheel-side torque within the full-load curve.
fn engine_fits(p: GpuParams, gc: GearConsts, t_front: f32) -> bool {
    return gc.w_op.some
        && !(shaft_torque_nm(t_front, gc.ratio, p.front_efficiency) > gc.engine.full_load_nm);
}

// ecms::evaluate. `saturate`: the fallback when no candidate is feasible (torques clipped to
// their limits, machine off when the pack cannot take its power, delivered torque reported).
// Without `saturate` an infeasible candidate is never chosen, so evaluate returns as soon as one
// is found infeasible (H = F32_MAX), in the Rust twin's order: engine speed and full load,
// machine, battery, fuel map.
fn evaluate(
    p: GpuParams,
    sc: StepConsts,
    gc: GearConsts,
    inp: GpuStep,
    st: State,
    index: u32,
    saturate: bool,
    bound: f32,
) -> Candidate {
    let dt = inp.dt_s;
    let ctl = control(sc.mode, index);
    let gear = ctl.gear;
    let u = ctl.u;
    var c = Candidate();
    c.index = index;
    c.gear = gear;
    c.u = u;
    c.feasible = true;

    // Wheel torque and its split (4.13 to 4.16).
    let sp = split(sc, gc, gear, u);
    if !sp.ok {
        return rejected(c);
    }
    let t_wh = sp.t_wh;
    var t_front = sp.t_front;
    let t_rear = sp.t_rear;
    var t_brk = 0.0; // friction brakes (<= 0)
    // Cheap engine checks first: a gear whose speed is out of range, or a torque above the
    // full-load curve, rejects the candidate before the battery is solved.
    if gear > 0u && !saturate && !engine_fits(p, gc, t_front) {
        return rejected(c);
    }

    // Machine (4.9, 4.16, 4.21, 4.22).
    let w_mg = sc.mg.w_rad_s;
    var t_mg = shaft_torque_nm(t_rear, p.rear_final_drive, p.rear_efficiency);
    if !within_limits_at(sc.mg, t_mg, p.mg_max_speed_rad_s) {
        if saturate {
            var t_lim = 0.0;
            if w_mg <= p.mg_max_speed_rad_s {
                t_lim = sc.mg.torque_max_nm;
            }
            t_mg = clamp(t_mg, -t_lim, t_lim);
        } else {
            return rejected(c);
        }
    }

    // Battery (4.23 to 4.26) with its limits; in the fallback the machine is switched off when
    // the pack cannot take its power, and the pack then gives what the auxiliaries need.
    var cur = battery_point(p, sc, st, dt, t_mg);
    if !cur.ok {
        if saturate {
            t_mg = 0.0;
            cur = battery_point(p, sc, st, dt, t_mg);
        } else {
            return rejected(c);
        }
    }
    let t_rear_del = wheel_side_torque_nm(t_mg, p.rear_final_drive, p.rear_efficiency);
    c.t_mg = t_mg;
    c.w_mg = w_mg;
    c.p_mg_w = cur.p_mg;
    c.p_batt_w = cur.p_batt;
    c.i_a = cur.i;
    c.p_i_w = internal_power_w(sc.voc_p, cur.i);
    c.soc_next = cur.soc_next;

    // Engine (4.8, 4.15, 4.17), with clutch slip at idle in first gear (launch).
    if saturate {
        // The fallback gives the engine what the (clipped or switched-off) machine leaves of the
        // demand, so that no candidate delivers more than the trace asks for.
        t_front = t_wh - t_rear_del;
    }
    var t_front_del = 0.0;
    if gear > 0u {
        let ratio = gc.ratio;
        if !gc.w_op.some {
            c.feasible = false;
        } else {
            let w_ice = gc.w_op.value;
            var t_ice = shaft_torque_nm(t_front, ratio, p.front_efficiency);
            let t_max = gc.engine.full_load_nm;
            if t_ice > t_max {
                if saturate {
                    t_ice = t_max;
                } else {
                    return rejected(c);
                }
            }
            let mdot = fuel_rate_at(t_ice, gc.engine);
            c.mdot_gps = select(0.0, mdot.value, mdot.some);
            if !mdot.some {
                c.feasible = false;
            }
            c.t_ice = t_ice;
            c.w_ice = w_ice;
            t_front_del = wheel_side_torque_nm(t_ice, ratio, p.front_efficiency);
        }
    }
    if !c.feasible && !saturate {
        c.h = F32_MAX;
        return c;
    }

    // Aging: cell C-rate (MODEL.md "Aging"). The severity factor is computed below only when H
    // needs it; decide computes the chosen candidate's.
    let i_cell = abs(cur.i) / p.n_parallel;
    c.c_rate = i_cell / p.cell_capacity_ah;
    let i_aged = i_cell * aged_share(p, cur.i);

    // Delivered wheel torque and the energy terms apply needs.
    if sc.mode == MODE_STANDSTILL {
        c.t_wh = 0.0;
    } else if sc.mode == MODE_BRAKING {
        t_brk = t_wh - t_rear_del;
        c.t_wh = t_wh;
    } else {
        c.t_wh = t_front_del + t_rear_del;
    }
    let w_wh = sc.w_wh;
    c.e_chem_j = c.p_i_w * dt;
    c.e_wheel_j = c.t_wh * w_wh * dt;
    c.e_brake_j = -t_brk * w_wh * dt;

    // Equivalent consumption (MODEL.md "Energy management").
    let start = gear > 0u && !st.engine_on;
    if !c.feasible {
        c.h = F32_MAX;
        return c;
    }
    // As ecms::evaluate: the aging term (>= 0) only while the candidate can still beat `bound`,
    // the least H so far; the lower bound is <= the full H in floating point (same sum order).
    let energy = c.mdot_gps + sc.s * c.p_i_w / p.fuel_lhv_j_per_g;
    let penalty = select(0.0, p.start_penalty_g / dt, start);
    let lower = energy + penalty;
    c.h = lower;
    if p.alpha_g_per_ah > 0.0 && lower < bound {
        c.sigma = severity(p, c.c_rate);
        c.h = energy + p.alpha_g_per_ah * c.sigma * i_aged / 3600.0 + penalty;
    }
    return c;
}

// The severity factor of a C-rate at the variant's cell temperature (MODEL.md "Aging"):
// (rate_term(c, T) / rate_term(c_nom, T_nom))^(1/z).
fn severity(p: GpuParams, c_rate: f32) -> f32 {
    return severity_at(p, c_rate, p.cell_temp_k);
}

// aging::severity at the cell temperature temp_k.
fn severity_at(p: GpuParams, c_rate: f32, temp_k: f32) -> f32 {
    return pow(rate_term(c_rate, temp_k) / p.rate_nom, 1.0 / Z);
}

// ecms::BatteryPoint
struct BatteryPoint {
    ok: bool,
    p_mg: f32,
    p_batt: f32,
    i: f32,
    r: f32,
    soc_next: Fixed,
}

fn battery_point(
    p: GpuParams,
    sc: StepConsts,
    st: State,
    dt: f32,
    t_mg: f32,
) -> BatteryPoint {
    let pw = machine_power(sc, t_mg);
    return battery_solution(p, sc, st, dt, pw.x, pw.y);
}

// ecms::machine_power: the machine's electric power at torque t_mg at the step's speed (4.21,
// 4.21a, 4.22) and the pack's terminal power with the auxiliaries (4.23), (P_mg, P_batt): the
// part of battery_point that does not depend on the SoC.
fn machine_power(sc: StepConsts, t_mg: f32) -> vec2<f32> {
    let eta = efficiency_at_speed(header.mg_efficiency, t_mg, sc.mg.efficiency_speed);
    let p_mg = electric_power_w(t_mg, sc.mg.w_rad_s, eta, sc.mg_drag_w);
    return vec2<f32>(p_mg, p_mg + sc.p_aux_batt_w);
}

// ecms::battery_solution: the pack's current for terminal power p_batt (of machine power p_mg) at
// the state's branches (4.24) and its limits.
fn battery_solution(
    p: GpuParams,
    sc: StepConsts,
    st: State,
    dt: f32,
    p_mg: f32,
    p_batt: f32,
) -> BatteryPoint {
    var b = sc.dis;
    if p_batt < 0.0 {
        b = sc.chg;
    }
    // (4.24) on the segment of the current axis that holds |P_batt|: Voc -> E, R -> G.
    let seg = segment_of_power(b, abs(p_batt));
    let e = b.e_v[seg];
    let g = b.g_ohm[seg];
    let cur = current_a(e, g, p_batt);
    var ok = cur.some;
    // Beyond the segment's maximum power: the fallback draws that power's current.
    var i = cur.value;
    if !cur.some {
        i = e / (2.0 * g);
    }
    ok = ok && i <= p.i_discharge_max_a && -i <= p.i_charge_max_a;
    let soc_next = soc_after(st.soc, i, dt, p.q_pack_ah);
    ok = ok && soc_allowed(
        st.soc,
        soc_next,
        Fixed(p.soc_min_hi, p.soc_min_lo),
        Fixed(p.soc_max_hi, p.soc_max_lo),
    );
    // The cell voltage window with the resistance of this current (MODEL.md "Battery").
    let v_cell = branch_voltage_v(b, seg, i) / p.n_series;
    ok = ok && v_cell >= p.cell_v_min && v_cell <= p.cell_v_max;
    return BatteryPoint(ok, p_mg, p_batt, i, branch_resistance_ohm(b, sc.voc_p, seg, i), soc_next);
}

// The (Candidate, bool) ecms::decide returns.
struct Decision {
    c: Candidate,
    unmet: bool,
}

// The gear constants for candidate `index`: `gc` while the gear stays, else those of the new gear
// (candidates run gear by gear).
fn next_gear_consts(
    p: GpuParams,
    sc: StepConsts,
    inp: GpuStep,
    gc: GearConsts,
    index: u32,
) -> GearConsts {
    if sc.mode != MODE_TRACTION || index == 0u {
        return gc;
    }
    let gear = control(sc.mode, index).gear;
    if gear == gc.gear {
        return gc;
    }
    return gear_consts(p, sc, inp, gear);
}

// The candidate `index` of a step, evaluated on its own (its gear's constants computed here).
fn candidate_at(
    p: GpuParams,
    sc: StepConsts,
    inp: GpuStep,
    st: State,
    index: u32,
    saturate: bool,
) -> Candidate {
    let gc = next_gear_consts(p, sc, inp, GearConsts(), index);
    return evaluate(p, sc, gc, inp, st, index, saturate, F32_MAX);
}

// The bounds of decide's cuts, the twins of the CPU lanes' (src/cpu/simd/core.rs: PricedBound,
// EfficiencyBound, FuelFloor; docs/PERFORMANCE.md "The cuts in the kernel"), with margins for f32.
// - priced: on a segment E - G I of the pack's branch (E > 0, G >= 0) the current of (4.24) is
//   at least P / E, so the priced electricity s Voc_p I / LHV is at least c P, c of the power's
//   branch: s Voc_p / (LHV E_max) discharging, s Voc_p / (LHV E_min) charging (E_max <= 2 E_min
//   on each branch keeps the roundings within a few f32 ulps of the magnitudes summed).
// - eta: the efficiency at the step's speed lies within the range of the map's two speed columns
//   around it (Grid2::column_range, tables at range_off), so with eta_hi their greatest
//   (1 + 1e-5) the machine's power is at least P_m / eta_hi (motoring) or P_m eta_hi.
// A lower bound on H is fuel (or a bound below it) + c P (P at most the terminal power) +
// penalty; a candidate whose bound is above the least H found by more than CUT_TOLERANCE of the
// magnitudes (far above the f32 roundings, about 1e-6) has a greater H and is left out.
struct StepCuts {
    priced: bool,
    c_dis: f32,
    c_chg: f32,
    eta: bool,
    eta_hi: f32,
    eta_inv_hi: f32,
}

const CUT_TOLERANCE: f32 = 3e-5;

fn finite_positive(x: f32) -> bool {
    return x > 0.0 && x <= F32_MAX;
}

// The least (x) and greatest (y) E of a branch's segments; x < 0 where a segment has E not
// positive and finite or G not >= 0 and finite.
fn e_range(b: Branch) -> vec2<f32> {
    var lo = F32_MAX;
    var hi = 0.0;
    for (var s = 0u; s <= b.n_knots; s++) {
        let e = b.e_v[s];
        let g = b.g_ohm[s];
        if !(finite_positive(e) && g >= 0.0 && g <= F32_MAX) {
            return vec2<f32>(-1.0, 0.0);
        }
        lo = min(lo, e);
        hi = max(hi, e);
    }
    return vec2<f32>(lo, hi);
}

fn step_cuts(p: GpuParams, sc: StepConsts) -> StepCuts {
    var cuts = StepCuts();
    let dis = e_range(sc.dis);
    let chg = e_range(sc.chg);
    let lhv = p.fuel_lhv_j_per_g;
    cuts.priced = dis.x > 0.0 && dis.y <= 2.0 * dis.x && chg.x > 0.0 && chg.y <= 2.0 * chg.x
        && sc.s >= 0.0 && sc.s <= F32_MAX && finite_positive(sc.voc_p) && finite_positive(lhv);
    let price = sc.s * sc.voc_p / lhv;
    cuts.c_dis = price / dis.y;
    cuts.c_chg = price / chg.x;
    cuts.priced = cuts.priced && cuts.c_dis <= F32_MAX && cuts.c_chg <= F32_MAX;
    let g = header.mg_efficiency;
    let j = sc.mg.efficiency_speed.i;
    let r = g.range_off + 2u * j;
    let lo = min(tables[r], tables[r + 2u]);
    cuts.eta_hi = max(tables[r + 1u], tables[r + 3u]) * (1.0 + 1e-5);
    cuts.eta_inv_hi = 1.0 / cuts.eta_hi;
    cuts.eta = lo > 0.0 && finite_positive(cuts.eta_hi) && finite_positive(cuts.eta_inv_hi);
    return cuts;
}

// Whether fuel + c p_term + penalty is above the bound by more than the tolerance.
fn above_bound(cuts: StepCuts, fuel: f32, p_term: f32, penalty: f32, bound: f32) -> bool {
    let c = select(cuts.c_dis, cuts.c_chg, p_term < 0.0);
    let priced = c * p_term;
    let lower = fuel + priced + penalty;
    let scale = fuel + abs(priced) + abs(penalty) + abs(bound);
    return lower > bound + CUT_TOLERANCE * scale;
}

// The line of Grid2::column_floor below the fuel map's two speed columns around a gear's
// speed (lowered for f32 by the host, layout::f32_floor), and the torque axis' ends: at a
// torque clamped to the axis, as the map clamps it, the map at that speed is at least the lesser
// line.
struct FuelFloor {
    a0: f32,
    b0: f32,
    a1: f32,
    b1: f32,
    x_first: f32,
    x_last: f32,
}

fn fuel_floor(speed: Segment) -> FuelFloor {
    let g = header.fuel_gps;
    let f = g.floor_off + 2u * speed.i;
    return FuelFloor(
        tables[f],
        tables[f + 1u],
        tables[f + 2u],
        tables[f + 3u],
        tables[g.x_off],
        tables[g.x_off + g.nx - 1u],
    );
}

fn below_fuel(f: FuelFloor, t_nm: f32) -> f32 {
    let t = min(max(t_nm, f.x_first), f.x_last);
    return max(min(f.a0 + f.b0 * t, f.a1 + f.b1 * t), 0.0);
}

// H of a traction or braking candidate (gear 0: decoupled; u its split) as evaluate computes it,
// F32_MAX where evaluate finds it infeasible or where a lower bound on it is above `bound`
// (then H > bound: it is not the choice). The same arithmetic as evaluate (and battery_point)
// for what H and feasibility need, the cheap checks first: the engine's full-load and motoring
// torques and the machine's limits, then the cut on the efficiency's ceiling and the fuel's
// floor, the fuel map and the cut with it, the machine map and the cut on the terminal power,
// then the pack. The aging term where H can reach `bound` (<=: a candidate of equal H and lower
// index may follow, the search not running in index order).
fn search_h(
    p: GpuParams,
    sc: StepConsts,
    cuts: StepCuts,
    gc: GearConsts,
    floor: FuelFloor,
    inp: GpuStep,
    st: State,
    gear: u32,
    u: f32,
    penalty: f32,
    bound: f32,
) -> f32 {
    let dt = inp.dt_s;
    // The caller skips a gear whose wheel torque is not positive or whose speed is out of range.
    let sp = split(sc, gc, gear, u);
    if !sp.ok {
        return F32_MAX;
    }
    let t_front = sp.t_front;
    let t_rear = sp.t_rear;
    var t_ice = 0.0;
    if gear > 0u {
        t_ice = shaft_torque_nm(t_front, gc.ratio, p.front_efficiency);
        if t_ice > gc.engine.full_load_nm || (t_ice < 0.0 && !(t_ice >= gc.engine.motoring_nm)) {
            return F32_MAX;
        }
    }
    let w_mg = sc.mg.w_rad_s;
    let t_mg = shaft_torque_nm(t_rear, p.rear_final_drive, p.rear_efficiency);
    if !within_limits_at(sc.mg, t_mg, p.mg_max_speed_rad_s) {
        return F32_MAX;
    }
    let cut = cuts.priced && bound < F32_MAX;
    var p_lo = 0.0;
    if cut && cuts.eta {
        // The terminal power from the efficiency's ceiling, at most the map's (the drag loss at
        // zero torque, >= 0 as the model's coefficients are, bounded by min(drag, 0)).
        let p_mech = t_mg * w_mg;
        var p_mg_lo = p_mech * select(cuts.eta_hi, cuts.eta_inv_hi, p_mech > 0.0);
        if !(abs(t_mg) > 0.0) {
            p_mg_lo = min(sc.mg_drag_w, 0.0);
        }
        p_lo = p_mg_lo + sc.p_aux_batt_w;
        var fuel_lo = 0.0;
        if gear > 0u && t_ice >= 0.0 {
            fuel_lo = below_fuel(floor, t_ice);
        }
        if above_bound(cuts, fuel_lo, p_lo, penalty, bound) {
            return F32_MAX;
        }
    }
    var mdot = 0.0;
    if gear > 0u {
        let m = fuel_rate_at(t_ice, gc.engine);
        if !m.some {
            return F32_MAX;
        }
        mdot = m.value;
        if cut && cuts.eta && above_bound(cuts, mdot, p_lo, penalty, bound) {
            return F32_MAX;
        }
    }
    // battery_point: the machine's power, then the pack.
    let p_batt = machine_power(sc, t_mg).y;
    if cut && above_bound(cuts, mdot, p_batt, penalty, bound) {
        return F32_MAX;
    }
    // The branch of the power's sign read in place (segment_of_power, then the segment's line),
    // not copied.
    let charging = p_batt < 0.0;
    let p_abs = abs(p_batt);
    var seg = 0u;
    loop {
        if seg >= sc.dis.n_knots
            || select(sc.dis.p_knot_w[seg], sc.chg.p_knot_w[seg], charging) > p_abs
        {
            break;
        }
        seg += 1u;
    }
    let e = select(sc.dis.e_v[seg], sc.chg.e_v[seg], charging);
    let g = select(sc.dis.g_ohm[seg], sc.chg.g_ohm[seg], charging);
    let cur = current_a(e, g, p_batt);
    let i = cur.value;
    if !(cur.some && i <= p.i_discharge_max_a && -i <= p.i_charge_max_a) {
        return F32_MAX;
    }
    let soc_next = soc_after(st.soc, i, dt, p.q_pack_ah);
    let soc_ok = soc_allowed(
        st.soc,
        soc_next,
        Fixed(p.soc_min_hi, p.soc_min_lo),
        Fixed(p.soc_max_hi, p.soc_max_lo),
    );
    let v_cell = (e - g * i) / p.n_series;
    if !(soc_ok && v_cell >= p.cell_v_min && v_cell <= p.cell_v_max) {
        return F32_MAX;
    }
    // H as evaluate sums it.
    let energy = mdot + sc.s * internal_power_w(sc.voc_p, i) / p.fuel_lhv_j_per_g;
    let lower = energy + penalty;
    if p.alpha_g_per_ah > 0.0 && lower <= bound {
        let i_cell = abs(i) / p.n_parallel;
        let sigma = severity(p, i_cell / p.cell_capacity_ah);
        return energy + p.alpha_g_per_ah * sigma * (i_cell * aged_share(p, i)) / 3600.0 + penalty;
    }
    return lower;
}

// The (H, index) of least H over the candidates a search has met: strict < on H, ties to the
// lower index (the search visits candidates out of index order).
struct Best {
    h: f32,
    index: u32,
    found: bool,
}

fn better(b: Best, h: f32, index: u32) -> Best {
    if h < b.h || (b.found && h == b.h && index < b.index) {
        return Best(h, index, true);
    }
    return b;
}

// ecms::search with the CPU lanes' cuts (collect_step): the least H of a step and its index,
// the ties to the lower index. Braking: from the most recovery down (index order). Traction:
// index 0, then the gear of the last engaged choice (`hint`, its index; 0: none) from its split,
// then that gear's other splits and the other gears in order; a gear whose wheel torque is not
// positive or whose speed is out of range is skipped whole (evaluate rejects its every split).
// The order only makes the running least H tighter sooner; the choice is the same.
fn search(p: GpuParams, sc: StepConsts, inp: GpuStep, st: State, hint: u32) -> Best {
    var best = Best(F32_MAX, 0u, false);
    if !SEARCH_CUTS {
        return search_exhaustive(p, sc, inp, st);
    }
    if sc.mode == MODE_STANDSTILL {
        let c = evaluate(p, sc, GearConsts(), inp, st, 0u, false, F32_MAX);
        if c.feasible {
            best = better(best, c.h, 0u);
        }
        return best;
    }
    let cuts = step_cuts(p, sc);
    let n = header.n_split;
    let span = f32(n - 1u);
    if sc.mode == MODE_BRAKING {
        for (var j = 0u; j < n; j++) {
            let u = (span - f32(j)) / span;
            let h = search_h(p, sc, cuts, GearConsts(), FuelFloor(), inp, st, 0u, u, 0.0, best.h);
            best = better(best, h, j);
        }
        return best;
    }
    let h0 = search_h(p, sc, cuts, GearConsts(), FuelFloor(), inp, st, 0u, 1.0, 0.0, best.h);
    best = better(best, h0, 0u);
    let n_gears = header.n_gears;
    if n_gears == 0u || !(sc.mg.w_rad_s <= p.mg_max_speed_rad_s) {
        // No gear, or every engaged candidate fails the machine's speed limit.
        return best;
    }
    let penalty = select(0.0, p.start_penalty_g / inp.dt_s, !st.engine_on);
    var hk = 0u;
    var hj = 0u;
    if hint > 0u {
        hk = min((hint - 1u) / n, n_gears - 1u);
        hj = (hint - 1u) % n;
    }
    for (var gi = 0u; gi < n_gears; gi++) {
        var k = gi;
        if gi == 0u {
            k = hk;
        } else if gi <= hk {
            k = gi - 1u;
        }
        let gc = gear_consts(p, sc, inp, k + 1u);
        if !(gc.t_wh > 0.0) || !gc.w_op.some {
            continue;
        }
        let floor = fuel_floor(gc.engine.fuel_speed);
        let hs = select(0u, hj, gi == 0u);
        for (var sj = 0u; sj < n; sj++) {
            var j = sj;
            if sj == 0u {
                j = hs;
            } else if sj <= hs {
                j = sj - 1u;
            }
            // ecms::control's split, the same expression.
            let u = header.u_min + (1.0 - header.u_min) * f32(j) / span;
            let h = search_h(p, sc, cuts, gc, floor, inp, st, k + 1u, u, penalty, best.h);
            best = better(best, h, 1u + k * n + j);
        }
    }
    return best;
}

// `search` without its cuts and its order: evaluate over every candidate in index order, the
// least H kept by strict <.
fn search_exhaustive(p: GpuParams, sc: StepConsts, inp: GpuStep, st: State) -> Best {
    var best = Best(F32_MAX, 0u, false);
    var gc = GearConsts();
    for (var index = 0u; index < sc.n_candidates; index++) {
        gc = next_gear_consts(p, sc, inp, gc, index);
        let c = evaluate(p, sc, gc, inp, st, index, false, best.h);
        if c.feasible && c.h < best.h {
            best = Best(c.h, index, true);
        }
    }
    return best;
}

// ecms::decide: the feasible candidate of least H, strict < over increasing index (ties to the
// lower index); when none is feasible but some would be without the SoC floor, the one of those
// ending at the highest SoC (strict >, ties to the lower index); else the fallback candidate
// delivering the most wheel torque (strict >, ties to the lower index), and the step is unmet.
// Its three stages are the twins of ecms::search (`search`, with the cuts), ecms::highest_end_soc
// and ecms::fallback: they keep only the best index and its H, end SoC or torque, and the chosen
// candidate is evaluated again, whole (candidate_at).
fn decide(p: GpuParams, inp: GpuStep, st: State) -> Decision {
    return decide_from(p, inp, st, 0u);
}

// decide, its search starting from the gear and split of candidate `hint` (the last engaged
// choice; 0: none). The choice does not depend on it.
fn decide_from(p: GpuParams, inp: GpuStep, st: State, hint: u32) -> Decision {
    let sc = step_consts(p, inp, st);
    let s = search(p, sc, inp, st, hint);
    var best_index = s.index;
    var found = s.found;
    var gc = GearConsts();
    if found {
        var best = candidate_at(p, sc, inp, st, best_index, false);
        best.sigma = severity(p, best.c_rate);
        return Decision(best, false);
    }
    // ecms::without_floor: the lowest Fixed as SoC_min.
    var q = p;
    q.soc_min_hi = -2147483647i - 1i;
    q.soc_min_lo = 0u;
    var best_soc = Fixed(-2147483647i - 1i, 0u);
    gc = GearConsts();
    for (var index = 0u; index < sc.n_candidates; index++) {
        gc = next_gear_consts(q, sc, inp, gc, index);
        let c = evaluate(q, sc, gc, inp, st, index, false, F32_MAX);
        if c.feasible && (!found || !fixed_ge(best_soc, c.soc_next)) {
            best_soc = c.soc_next;
            best_index = index;
            found = true;
        }
    }
    if found {
        var best = candidate_at(q, sc, inp, st, best_index, false);
        best.sigma = severity(q, best.c_rate);
        return Decision(best, false);
    }
    return Decision(saturated_fallback(p, sc, inp, st), true);
}

// ecms::unmet_decision: decide's last stage alone (the DP's choice where none of its candidates
// is feasible; it has no floor stage, docs/MODEL.md).
fn unmet_decision(p: GpuParams, inp: GpuStep, st: State) -> Candidate {
    return saturated_fallback(p, step_consts(p, inp, st), inp, st);
}

// ecms::fallback, then the chosen candidate whole: the saturated candidate delivering the most
// wheel torque (strict >, ties to the lower index).
fn saturated_fallback(p: GpuParams, sc: StepConsts, inp: GpuStep, st: State) -> Candidate {
    var best_t = -F32_MAX;
    var best_index = 0u;
    var gc = GearConsts();
    for (var index = 0u; index < sc.n_candidates; index++) {
        gc = next_gear_consts(p, sc, inp, gc, index);
        let c = evaluate(p, sc, gc, inp, st, index, true, F32_MAX);
        if c.t_wh > best_t {
            best_t = c.t_wh;
            best_index = index;
        }
    }
    var best = candidate_at(p, sc, inp, st, best_index, true);
    best.sigma = severity(p, best.c_rate);
    return best;
}

// ecms::apply: state update (4.25) and accumulators. The accumulators are this chunk's partial
// sums (the host folds them into f64).
// ecms::aged_share: the share of a pack current the throughput counts (aging.throughput_directions:
// 2, both directions; 1, discharge only).
fn aged_share(p: GpuParams, i_a: f32) -> f32 {
    return select(1.0, 0.0, p.throughput_directions == 1.0 && i_a < 0.0);
}

fn apply(
    c: Candidate,
    unmet: bool,
    p: GpuParams,
    inp: GpuStep,
    st: ptr<function, State>,
    acc: ptr<function, GpuAccum>,
) {
    let dt = inp.dt_s;
    let start = c.gear > 0u && !(*st).engine_on;
    (*acc).fuel_g += c.mdot_gps * dt + select(0.0, p.start_penalty_g, start);
    (*acc).engine_starts += u32(start);
    (*acc).batt_j += c.p_batt_w * dt;
    (*acc).chem_j += c.e_chem_j;
    if c.e_wheel_j > 0.0 {
        (*acc).wheel_pos_j += c.e_wheel_j;
    } else {
        (*acc).wheel_neg_j += c.e_wheel_j;
    }
    if c.t_wh < 0.0 && c.p_mg_w < 0.0 {
        (*acc).regen_j -= c.p_mg_w * dt;
    }
    (*acc).brake_j += c.e_brake_j;
    let ah = abs(c.i_a) * aged_share(p, c.i_a) / p.n_parallel * dt / 3600.0;
    (*acc).ah_cell += ah;
    // The controller priced the step's aging at battery.cell_temp_c; it ages at the pack's.
    var sigma = c.sigma;
    if (*st).cell_temp_k != p.cell_temp_k {
        sigma = severity_at(p, c.c_rate, (*st).cell_temp_k);
    }
    (*acc).ah_eff_cell += sigma * ah;
    (*acc).peak_c_rate = max((*acc).peak_c_rate, c.c_rate);
    (*acc).loop_j += thermal_loop_electric_w(p, *st) * dt;
    (*acc).time_s += dt;
    (*acc).temp_ks += (*st).cell_temp_k * dt;
    // Below SoC_min by more than the floor rule's tolerance (ecms::SOC_FLOOR_TOLERANCE = 2^-8,
    // hi 2^16 exactly), moving down, or out of [0, 1]: unmet; the SoC stays in [0, 1].
    let floor = fixed_add(c.soc_next, Fixed(65536, 0u));
    let sunk = !fixed_ge(floor, Fixed(p.soc_min_hi, p.soc_min_lo)) && !fixed_ge(c.soc_next, (*st).soc);
    var soc = c.soc_next;
    let low = !fixed_ge(soc, Fixed(0, 0u));
    let high = !fixed_ge(Fixed(16777216, 0u), soc);
    if low {
        soc = Fixed(0, 0u);
    }
    if high {
        soc = Fixed(16777216, 0u);
    }
    (*acc).unmet_steps += u32(unmet || sunk || low || high);
    if c.mdot_gps > 0.0 {
        (*acc).fire_m = min((*acc).fire_m, inp.distance_m);
    }
    (*acc).soc_lowest = min((*acc).soc_lowest, fixed_to_f32(soc));
    // battery::cell_state_after (4.27, 4.28) at the step's start SoC, the cell's current I / n_p.
    let dy = dynamics_at(segment(header.ocv_v.x_off, header.ocv_v.n, fixed_to_f32((*st).soc)), dt, (*st).cell_temp_k);
    let i_cell = c.i_a / p.n_parallel;
    (*st).v_rc_v = dy.decay * (*st).v_rc_v + (1.0 - dy.decay) * dy.r1_ohm * i_cell;
    if i_cell != 0.0 && dy.hyst_rate_per_ah != 0.0 {
        let k = exp(-dy.hyst_rate_per_ah * abs(i_cell) * dt / 3600.0);
        (*st).hyst = clamp(k * (*st).hyst + (1.0 - k) * select(-1.0, 1.0, i_cell < 0.0), -1.0, 1.0);
    }
    (*st).soc = soc;
    (*st).engine_on = c.gear > 0u;
    (*st).distance_m = inp.distance_end_m;
    if lumped(p) {
        (*st).cell_temp_k = pack_temp_after_k(p, c, (*st).cell_temp_k, dt);
    }
    (*acc).temp_peak_k = max((*acc).temp_peak_k, (*st).cell_temp_k);
}

// ecms::pack_temp_after_k (T.1): the cells' heat P_i - P_batt and the loop's from the step's
// start, the cells' heat capacity and conductance times their number.
fn pack_temp_after_k(p: GpuParams, c: Candidate, temp_k: f32, dt: f32) -> f32 {
    let cells = p.n_series * p.n_parallel;
    let q_cells = c.p_i_w - c.p_batt_w;
    let q_loop = loop_heat_w(temp_k, p.band_low_k, p.band_high_k, p.loop_heat_w);
    return temp_after_k(
        temp_k,
        p.ambient_k,
        q_cells + q_loop,
        cells * p.cell_heat_capacity_j_per_k,
        cells * p.cell_conductance_w_per_k,
        dt,
    );
}

@compute @workgroup_size(WORKGROUP_SIZE)
fn ecms_step(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    // Past max_compute_workgroups_per_dimension the host lays the workgroups out in rows of
    // nwg.x along the second dimension: the variant counts whole rows, then workgroups.
    let v = (wid.y * nwg.x + wid.x) * WORKGROUP_SIZE + lid;
    if v >= chunk.n_variants {
        return;
    }
    let p = params[v];
    var st = state_of(state[v]);
    var acc = GpuAccum();
    acc.fire_m = NO_FIRE_M;
    acc.soc_lowest = NO_FIRE_M;
    // The last engaged choice, where decide's search starts (only its speed depends on it).
    var hint = 0u;
    for (var k = 0u; k < chunk.step_count; k++) {
        let i = chunk.step_begin + k;
        let inp = steps[i];
        let d = decide_from(p, inp, st, hint);
        if d.c.gear > 0u {
            hint = d.c.index;
        }
        if chunk.record != 0u {
            decisions[v * chunk.record_stride + i] = d.c.index | select(0u, UNMET_BIT, d.unmet);
        }
        apply(d.c, d.unmet, p, inp, &st, &acc);
    }
    state[v] = gpu_state(st);
    accum[v] = acc;
}
