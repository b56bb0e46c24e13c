//! Physics of the library path (MODEL.md "Checks" and the hand computations it asks for).
//!
//! Every expected value here is computed independently of `src/model` and `src/ecms.rs`: road
//! load, apparent mass, (4.24), (4.25), the Wang law and the map lookups are re-written in
//! tests/common/mod.rs or inline, with the arithmetic in comments.

mod common;

use common::*;

/// `held_design()` (tests/common: the pack held at battery.cell_temp_c, the one-state cell) with
/// `sets`, one variant: the physics of the step without the thermal model and the cell's
/// dynamics, which the hand checks switch on where they say so.
fn held_design_with(sets: &[(&str, f64)]) -> hevsweep::design::Design {
    let mut d = held_design();
    let p = params_with(&d.base, sets);
    d.variants = vec![hevsweep::sweep::Variant {
        name: "test".into(),
        params: p,
    }];
    d
}

use hevsweep::cpu::{self, TraceStep};
use hevsweep::cycle::{Cycle, StepInput};
use hevsweep::design::Powertrain;
use hevsweep::ecms::{self, State, VariantConsts};
use hevsweep::model::aging;
use hevsweep::params::Params;
use hevsweep::results::Outcome;
use hevsweep::simulator::Simulator;

/// Every variant of a design over one cycle on the CPU path with the ECMS.
fn simulate_cpu(d: &hevsweep::design::Design, cycle: &Cycle) -> Vec<Outcome> {
    Simulator::cpu()
        .outcomes(d, cycle)
        .expect("the CPU path does not fail")
}

// ------------------------------------------------------------------------------------------------
// Independent hand formulas
// ------------------------------------------------------------------------------------------------

/// The test mass (4.13a, 4.13b): MRO = m_less_pack + n_s n_p m_cell (1 + overhead), then
/// TM = MRO + 25 + 0.15 (max laden - MRO - 25) (EU 2017/1151 Annex XXI 3.2.25).
fn hand_mass(p: &Params) -> f64 {
    let mro = p.mro_less_pack_kg
        + p.n_series * p.n_parallel * p.cell_mass_kg * (1.0 + p.pack_overhead_frac);
    mro + 25.0 + 0.15 * (p.max_laden_mass_kg - mro - 25.0)
}

/// T_wh(k) = (F_res + m_app(k) a) r (4.11, 4.13, 4.14); gear 0 = engine decoupled.
fn hand_wheel_torque(pt: &Powertrain, p: &Params, inp: &StepInput, gear: u32) -> f64 {
    let r = p.wheel_radius_m;
    let v = inp.v_mps;
    let coast = if v > 0.0 {
        p.rolling_coeff * hand_mass(p) * p.gravity_mps2
            + p.f0_rest_n
            + p.f1_n_per_mps * v
            + p.f2_n_per_mps2 * v * v
    } else {
        0.0
    };
    let f_res = coast + hand_mass(p) * p.gravity_mps2 * inp.grade.atan().sin();
    let mut m_app = hand_mass(p)
        + p.wheel_inertia_kgm2 / (r * r)
        + p.mg_inertia_kgm2 * p.rear_final_drive * p.rear_final_drive / (r * r);
    if gear > 0 {
        let ratio = pt.gear_ratios()[gear as usize - 1] * p.front_final_drive;
        m_app += p.engine_inertia_kgm2 * ratio * ratio / (r * r);
    }
    (f_res + m_app * inp.a_mps2) * r
}

/// Machine + inverter efficiency at (T, omega) by hand bilinear interpolation of the design's
/// map (signed torque axis: the shipped map starts at -250 N m).
fn hand_eta_mg(pt: &Powertrain, t: f64, w: f64) -> f64 {
    let g = &pt.machine().efficiency;
    assert!(
        g.x()[0] < 0.0,
        "the shipped machine map has a signed torque axis"
    );
    bilinear(g.x(), g.y(), g.z(), t, w)
}

/// Severity factor sigma(c, T) = Gamma(c_nom, T_nom) / Gamma(c, T), by hand.
fn hand_sigma(p: &Params, c: f64) -> f64 {
    wang_gamma(p.c_nom, p.t_nom_k, 20.0) / wang_gamma(c, p.cell_temp_k, 20.0)
}

/// The energy terms of a step (J): (source side, sink side, sum of |terms|).
fn balance(s: &TraceStep) -> (f64, f64, f64) {
    let c = &s.choice;
    let lhs = c.e_ice_j + c.e_chem_j;
    let sinks = [
        c.e_wheel_j,
        c.e_drive_loss_j,
        c.e_mg_loss_j,
        c.e_batt_loss_j,
        c.e_aux_j,
        c.e_brake_j,
        c.e_slip_j,
    ];
    let rhs: f64 = sinks.iter().sum();
    let scale = c.e_ice_j.abs() + c.e_chem_j.abs() + sinks.iter().map(|x| x.abs()).sum::<f64>();
    (lhs, rhs, scale)
}

#[track_caller]
fn assert_balance_closes(label: &str, rows: &[TraceStep]) {
    for (i, s) in rows.iter().enumerate() {
        let (lhs, rhs, scale) = balance(s);
        let tol = (1e-9 * scale).max(1e-9);
        assert!(
            (lhs - rhs).abs() <= tol,
            "{label} step {i} (t = {}): e_ice + e_chem = {lhs} J but the sinks sum to {rhs} J \
             (difference {} J > {tol} J); {:?}",
            s.t_s,
            lhs - rhs,
            s.choice
        );
        let c = &s.choice;
        for (name, v) in [
            ("e_drive_loss_j", c.e_drive_loss_j),
            ("e_mg_loss_j", c.e_mg_loss_j),
            ("e_batt_loss_j", c.e_batt_loss_j),
            ("e_aux_j", c.e_aux_j),
            ("e_brake_j", c.e_brake_j),
            ("e_slip_j", c.e_slip_j),
        ] {
            assert!(
                v >= -1e-9,
                "{label} step {i} (t = {}): {name} = {v} J < 0 creates energy",
                s.t_s
            );
        }
    }
}

fn trace(p: &Params, cycle: &Cycle) -> (Vec<TraceStep>, cpu::RunEnd) {
    let d = held_design();
    cpu::trace_variant(&d.powertrain, p, cycle)
}

fn one(d: &hevsweep::design::Design, cycle: &Cycle) -> Outcome {
    let mut v = simulate_cpu(d, cycle);
    assert_eq!(v.len(), 1);
    v.remove(0)
}

// ------------------------------------------------------------------------------------------------
// 1. Per-step energy balance and step-by-step re-computation on WLTC class 3b
// ------------------------------------------------------------------------------------------------

/// Re-derives every step of a trace from the inputs and the chosen control, with the hand
/// formulas above, and checks the cycle totals against the accumulators.
/// `unmet_free`: the run must follow the whole trace. Otherwise unmet steps are allowed, but an
/// unmet step must not deliver more wheel torque than the trace asks for (the backward model
/// imposes the speed: over-delivery would leave the trace and book energy the road never took).
fn check_trace_by_hand(label: &str, pt: &Powertrain, p: &Params, cycle: &Cycle, unmet_free: bool) {
    let (rows, end) = cpu::trace_variant(pt, p, cycle);
    let steps = cycle.step_inputs();
    assert_eq!(rows.len(), steps.len());
    assert_balance_closes(label, &rows);

    let q_p = p.n_parallel * p.cell_capacity_ah;
    let (mut batt_j, mut chem_j, mut fuel_g, mut sum_i_dt) = (0.0, 0.0, 0.0, 0.0);
    let (mut pos_j, mut neg_j, mut ah) = (0.0, 0.0, 0.0);
    let mut soc = p.soc_initial;
    for (i, (s, inp)) in rows.iter().zip(&steps).enumerate() {
        let c = &s.choice;
        let at = format!("{label} step {i} (t = {})", s.t_s);
        let dt = inp.dt_s;
        assert_eq!(
            s.soc_before, soc,
            "{at}: SoC does not carry over from the previous step"
        );
        assert!(!(unmet_free && s.unmet), "{at}: unmet on WLTC class 3b");

        // Wheel: the delivered torque is the demand of the chosen gear (4.14); an unmet step
        // delivers at most the demand.
        let t_wh = hand_wheel_torque(pt, p, inp, c.gear);
        let want_t = if inp.v_mps > 0.0 { t_wh } else { 0.0 };
        if s.unmet {
            assert!(
                c.t_wh <= want_t + 1e-9 * want_t.abs(),
                "{at}: unmet step delivers T_wh = {} N m, more than the demand {want_t} N m \
                 (gear {}, u {}, T_ice {}, T_mg {})",
                c.t_wh,
                c.gear,
                c.u,
                c.t_ice,
                c.t_mg
            );
        } else {
            assert!(
                close(c.t_wh, want_t, 1e-9, 1e-9),
                "{at}: T_wh {} vs hand {want_t}",
                c.t_wh
            );
        }
        let w_wh = inp.v_mps / p.wheel_radius_m;
        assert!(
            close(c.e_wheel_j, c.t_wh * w_wh * dt, 1e-9, 1e-9),
            "{at}: e_wheel"
        );

        // Engine: fuel from the map at the operating point, inside the full-load curve.
        if c.gear == 0 {
            assert_eq!(
                (c.mdot_gps, c.t_ice, c.e_ice_j),
                (0.0, 0.0, 0.0),
                "{at}: decoupled engine"
            );
        } else {
            assert!(
                inp.v_mps > 0.0 && t_wh > 0.0,
                "{at}: engine engaged outside traction"
            );
            let g = &pt.engine().fuel_gps;
            let t_max = lerp(
                pt.engine().full_load.x(),
                pt.engine().full_load.y(),
                c.w_ice,
            );
            assert!(
                c.t_ice >= 0.0 && c.t_ice <= t_max + 1e-9,
                "{at}: T_ice {} vs T_max {t_max}",
                c.t_ice
            );
            assert!(
                c.w_ice >= p.idle_speed_rad_s - 1e-9 && c.w_ice <= p.engine_max_speed_rad_s + 1e-9
            );
            let mdot = bilinear(g.x(), g.y(), g.z(), c.t_ice, c.w_ice).max(0.0);
            assert!(
                close(c.mdot_gps, mdot, 1e-9, 1e-12),
                "{at}: mdot {} vs map {mdot}",
                c.mdot_gps
            );
            // Torque split: front gets (1 - u) T_wh through the gearbox (4.15).
            let ratio = pt.gear_ratios()[c.gear as usize - 1] * p.front_final_drive;
            let t_ice = (1.0 - c.u) * t_wh / (ratio * p.front_efficiency);
            if !s.unmet {
                assert!(
                    close(c.t_ice, t_ice, 1e-9, 1e-9),
                    "{at}: T_ice {} vs hand {t_ice}",
                    c.t_ice
                );
            }
        }

        // Machine: speed, torque limits, electric power (4.21, 4.22).
        assert!(
            close(c.w_mg, w_wh * p.rear_final_drive, 1e-12, 0.0),
            "{at}: omega_mg"
        );
        let t_lim = lerp(
            pt.machine().torque_curve.x(),
            pt.machine().torque_curve.y(),
            c.w_mg,
        );
        assert!(
            c.t_mg.abs() <= t_lim + 1e-9 && c.w_mg <= p.mg_max_speed_rad_s,
            "{at}: MG limits"
        );
        let p_mech = c.t_mg * c.w_mg;
        let p_mg = if c.t_mg == 0.0 {
            // (4.21a): the drag loss, iron as speed^1.5 and bearings as speed^2.
            let x = c.w_mg / p.mg_max_speed_rad_s;
            p.mg_drag_iron_w * x.powf(1.5) + p.mg_drag_mech_w * x * x
        } else if p_mech > 0.0 {
            p_mech / hand_eta_mg(pt, c.t_mg, c.w_mg)
        } else {
            p_mech * hand_eta_mg(pt, c.t_mg, c.w_mg)
        };
        assert!(
            close(c.p_mg_w, p_mg, 1e-9, 1e-9),
            "{at}: P_mg {} vs hand {p_mg}",
            c.p_mg_w
        );

        // Battery: (4.23), (4.24) with the table at the step's start SoC, limits, (4.25), (4.26).
        // The thermal loop (T.2, T.3) draws from the start of the step's temperature: full
        // power outside the band, over the heating or cooling COP.
        let t0 = s.before.cell_temp_k;
        let q_loop = if p.thermal_lumped != 1.0 || (p.band_low_k..=p.band_high_k).contains(&t0) {
            0.0
        } else if t0 < p.band_low_k {
            p.loop_heat_w
        } else {
            -p.loop_heat_w
        };
        let loop_el = if q_loop > 0.0 {
            q_loop / p.heating_cop
        } else {
            -q_loop / p.cooling_cop
        };
        let p_batt = p_mg + (p.aux_power_w + loop_el) / p.dcdc_efficiency;
        assert!(close(c.p_batt_w, p_batt, 1e-9, 1e-9), "{at}: P_batt");
        // (T.1): the pack's temperature after the step, the cells' loss P_i - P_batt and the
        // loop's heat held over it, exact: T + (Q - G (T - T_amb)) dt / C (1 - e^-x) / x.
        if p.thermal_lumped == 1.0 {
            let cells = p.n_series * p.n_parallel;
            let (cap, g) = (
                cells * p.cell_heat_capacity_j_per_k,
                cells * p.cell_conductance_w_per_k,
            );
            let q = c.p_i_w - c.p_batt_w + q_loop;
            let x = g * dt / cap;
            let want = t0 + (q - g * (t0 - p.ambient_k)) * dt / cap * (1.0 - (-x).exp()) / x;
            assert!(
                (s.after.cell_temp_k - want).abs() < 1e-9,
                "{at}: T {} vs hand {want}",
                s.after.cell_temp_k
            );
        } else {
            assert_eq!(s.after.cell_temp_k, p.cell_temp_k, "{at}: the pack is held");
        }
        let voc_p = p.n_series * lerp(pt.cell().ocv_v().x(), pt.cell().ocv_v().y(), soc);
        let i_a = hand_pack_current(pt, p.n_series, p.n_parallel, soc, p_batt);
        assert!(
            close(c.i_a, i_a, 1e-9, 1e-9),
            "{at}: I {} vs (4.24) {i_a}",
            c.i_a
        );
        assert!(
            c.i_a <= 132.5 + 1e-9 && -c.i_a <= 120.0 + 1e-9,
            "{at}: pack current {} A",
            c.i_a
        );
        // The cell voltage window with the resistance of this current.
        let v_cell = hand_pack_voltage(pt, p.n_series, p.n_parallel, soc, c.i_a) / p.n_series;
        assert!(
            v_cell >= p.cell_v_min && v_cell <= p.cell_v_max,
            "{at}: cell voltage {v_cell}"
        );
        assert!(
            close(c.e_chem_j, voc_p * c.i_a * dt, 1e-9, 1e-9),
            "{at}: P_i = Voc_p I"
        );
        let c_rate = c.i_a.abs() / (p.n_parallel * p.cell_capacity_ah);
        assert!(close(c.c_rate, c_rate, 1e-12, 1e-15), "{at}: C-rate");
        assert!(
            close(c.sigma, hand_sigma(p, c_rate), 1e-9, 0.0),
            "{at}: sigma"
        );
        let soc_next = soc - c.i_a * dt / (3600.0 * q_p);
        assert!(
            close(c.soc_next, soc_next, 1e-12, 0.0),
            "{at}: SoC update (4.25)"
        );
        if !s.unmet {
            // docs/MODEL.md: the end SoC is inside the window, or moves towards it (after an
            // unmet step left it outside), or the floor gave way: no candidate of the step was
            // feasible above SoC_min ("The floor gives way before the trace does").
            let floored = || {
                let vc = VariantConsts::new(p, 0.0);
                let st = State {
                    soc,
                    engine_on: i > 0 && rows[i - 1].choice.gear > 0,
                    distance_m: 0.0,
                    ..rows[i].before
                };
                let sc = ecms::step_consts(pt, p, &vc, inp, &st);
                (0..sc.n_candidates).all(|j| {
                    !ecms::evaluate(pt, p, &vc, &sc, inp, &st, j, false, f64::INFINITY).feasible
                })
            };
            let low_ok = c.soc_next >= p.soc_min - 1e-12 || c.soc_next >= soc || floored();
            let high_ok = c.soc_next <= p.soc_max + 1e-12 || c.soc_next <= soc;
            assert!(
                low_ok && high_ok,
                "{at}: SoC {} -> {} left the window",
                soc,
                c.soc_next
            );
        }

        batt_j += c.p_batt_w * dt;
        chem_j += c.e_chem_j;
        fuel_g += c.mdot_gps * dt;
        sum_i_dt += c.i_a * dt;
        ah += c.i_a.abs() / p.n_parallel * dt / 3600.0;
        if c.e_wheel_j > 0.0 {
            pos_j += c.e_wheel_j;
        } else {
            neg_j += c.e_wheel_j;
        }
        soc = c.soc_next;
    }

    // Cycle totals against the accumulators.
    let a = &end.acc;
    assert_rel(
        &format!("{label}: sum P_batt dt vs batt_j"),
        a.batt_j,
        batt_j,
        1e-9,
    );
    assert_rel(
        &format!("{label}: sum P_i dt vs chem_j"),
        a.chem_j,
        chem_j,
        1e-9,
    );
    assert!(
        close(a.fuel_g, fuel_g, 1e-9, 1e-9),
        "{label}: fuel {} vs {fuel_g}",
        a.fuel_g
    );
    assert_rel(&format!("{label}: wheel_pos_j"), a.wheel_pos_j, pos_j, 1e-9);
    assert_rel(&format!("{label}: wheel_neg_j"), a.wheel_neg_j, neg_j, 1e-9);
    assert_rel(&format!("{label}: ah_cell"), a.ah_cell, ah, 1e-9);
    let dsoc = end.state.soc - p.soc_initial;
    let want = -sum_i_dt / (3600.0 * q_p);
    assert!(
        (dsoc - want).abs() <= 1e-10,
        "{label}: delta SoC {dsoc} vs -(sum I dt)/(3600 Q_p) = {want}"
    );
    // No more is recovered than the wheels gave up, and the brakes take the rest.
    assert!(
        a.regen_j >= 0.0 && a.regen_j <= -a.wheel_neg_j,
        "{label}: regen {} vs braking {}",
        a.regen_j,
        a.wheel_neg_j
    );
    assert!(a.brake_j >= -1e-9, "{label}: brake_j {}", a.brake_j);
    if unmet_free {
        assert_eq!(a.unmet_steps, 0, "{label}");
    }
    // The trace is the same run as run_batch's.
    let batch = cpu::run_batch(pt, &[*p], cycle);
    assert_eq!(batch[0], end, "{label}: trace_variant and run_batch differ");
}

#[test]
fn wltc_energy_balance_and_step_recomputation_for_several_variants() {
    let d = held_design();
    let cycle = wltc3b();
    let cases: Vec<(&str, Vec<(&str, f64)>)> = vec![
        ("base design", vec![]),
        ("s = 2.5", vec![("ecms.s", 2.5)]),
        ("s = 2.0", vec![("ecms.s", 2.0)]),
        ("s = 2.8", vec![("ecms.s", 2.8)]),
        ("s = 4.0", vec![("ecms.s", 4.0)]),
        (
            "alpha = 50 g/Ah",
            vec![("ecms.s", 2.8), ("ecms.alpha_g_per_ah", 50.0)],
        ),
        ("SoC0 = 0.94", vec![("battery.soc_initial", 0.94)]),
        (
            "the lumped thermal model from -10 °C",
            vec![("thermal.lumped", 1.0), ("climate.drive_ambient_c", -10.0)],
        ),
        (
            "the lumped thermal model in 40 °C",
            vec![("thermal.lumped", 1.0), ("climate.drive_ambient_c", 40.0)],
        ),
    ];
    for (label, sets) in &cases {
        let p = params_with(&d.base, sets);
        check_trace_by_hand(label, &d.powertrain, &p, &cycle, true);
    }
}

#[test]
fn wltc_from_near_soc_min_balances_and_unmet_steps_do_not_over_deliver() {
    // Started 0.01 above SoC_min the pack reaches SoC_min, where the auxiliaries alone would take
    // it below the window: a light-load step can then have no feasible candidate (u >= u_min = -1
    // caps what the machine can generate through the road), so unmet steps are allowed here. An
    // unmet step must still close its balance and deliver no more than the demand.
    // (The shipped base design from 0.16 has one unmet step, at t = 418 s; s = 2.0 has two.)
    let d = held_design();
    for (label, s) in [
        ("SoC0 = 0.16, base s", d.base.s),
        ("SoC0 = 0.16, s = 2.0", 2.0),
        ("SoC0 = 0.16, s = 2.5", 2.5),
    ] {
        let p = params_with(&d.base, &[("battery.soc_initial", 0.16), ("ecms.s", s)]);
        check_trace_by_hand(label, &d.powertrain, &p, &wltc3b(), false);
    }
}

// ------------------------------------------------------------------------------------------------
// 2. Standstill uses only P_aux
// ------------------------------------------------------------------------------------------------

#[test]
fn zero_speed_cycle_draws_only_the_auxiliaries() {
    // 600 steps of 1 s at 0 m/s, base design (SoC0 = 0.5).
    let d = held_design_with(&[]);
    let p = d.variants[0].params;
    let cycle = constant(0.0, 600);
    let (rows, _) = trace(&p, &cycle);
    let o = one(&d, &cycle);

    // P_batt = P_aux / eta_dcdc = 300 / 0.95 = 315.789474 W on every step.
    let p_aux_b: f64 = 300.0 / 0.95;
    assert!((p_aux_b - 315.789474).abs() < 1e-6);
    for (i, s) in rows.iter().enumerate() {
        let c = &s.choice;
        assert_eq!(c.p_batt_w, p_aux_b, "step {i}");
        assert_eq!(
            (c.gear, c.mdot_gps, c.t_mg, c.t_wh, c.e_wheel_j, c.e_brake_j),
            (0, 0.0, 0.0, 0.0, 0.0, 0.0),
            "step {i}"
        );
    }
    assert_balance_closes("standstill", &rows);

    // elec = 315.789474 W x 600 s / 3.6e6 = 0.0526316 kWh.
    assert_rel("elec_kwh", o.elec_kwh, p_aux_b * 600.0 / 3.6e6, 1e-12);
    assert!((o.elec_kwh - 0.0526316).abs() < 1e-7);
    assert_eq!(o.fuel_g, 0.0);
    // No distance: the per-km figures are undefined (NaN), not 0, although energy was used.
    assert!(o.fuel_l_per_100km.is_nan(), "{}", o.fuel_l_per_100km);
    assert!(o.elec_kwh_per_100km.is_nan(), "{}", o.elec_kwh_per_100km);
    assert!(o.km_to_eol.is_nan(), "{}", o.km_to_eol);
    assert!(o.cycles_to_eol.is_finite() && o.cycles_to_eol > 0.0);
    assert_eq!(
        (o.wheel_pos_kwh, o.wheel_neg_kwh, o.regen_kwh),
        (0.0, 0.0, 0.0)
    );
    assert_eq!((o.distance_km, o.unmet_steps, o.engine_starts), (0.0, 0, 0));

    // SoC change by hand at the start SoC 0.5: cell Voc 3.2817 V, R_dis 0.03161 ohm (table row
    // 0.5, the first current column: the cell current, about 0.07 A, is below its 2.2192 A, where
    // the resistance holds). Voc_p = 120 x 3.2817 = 393.804 V; R_p = 120/12 x 0.03161 = 0.3161 ohm.
    // (4.24): disc = 393.804^2 - 4 x 0.3161 x 315.789474 = 155081.590416 - 399.284211
    // = 154682.306205; sqrt = 393.296715; I = (393.804 - 393.296715) / 0.6322 = 0.802412 A.
    // (4.25): dSoC = -I x 600 / (3600 x 12 x 2.3) = -0.802412 x 600 / 99360 = -0.00484548.
    let i0 = (393.804 - (393.804f64 * 393.804 - 4.0 * 0.3161 * p_aux_b).sqrt()) / 0.6322;
    assert!((i0 - 0.802412).abs() < 1e-6, "{i0}");
    let dsoc_start = -i0 * 600.0 / (3600.0 * 27.6);
    assert!((dsoc_start + 0.00484548).abs() < 1e-8);
    // The SoC falls by 0.005 over the run, and Voc drops 0.024 V per unit SoC below 0.5 (3.2805 V
    // at 0.45): the current rises by ~1e-5 relative; the start-SoC value is good to 1e-3.
    assert_rel(
        "delta_soc vs start-SoC hand value",
        o.delta_soc,
        dsoc_start,
        1e-3,
    );
    // Step by step, interpolating the table rows 0.45 (3.2805 V, 0.03161 ohm) and 0.5 (3.2817 V,
    // 0.03161 ohm) by hand: -0.00484557.
    let mut soc = 0.5;
    let mut ah = 0.0;
    for s in &rows {
        let x = (soc - 0.45) / 0.05;
        let voc_p = 120.0 * (3.2805 + x * (3.2817 - 3.2805));
        let r_p = 10.0 * 0.03161;
        let i = current_424(voc_p, r_p, p_aux_b);
        assert!(
            close(s.choice.i_a, i, 1e-10, 0.0),
            "I {} vs {i}",
            s.choice.i_a
        );
        soc -= i / (3600.0 * 27.6);
        ah += i / 12.0 / 3600.0;
    }
    assert!(
        (o.delta_soc - (soc - 0.5)).abs() < 1e-12,
        "{} vs {}",
        o.delta_soc,
        soc - 0.5
    );
    assert!((o.delta_soc + 0.00484557).abs() < 1e-8, "{}", o.delta_soc);
    assert_rel("ah_cell", o.ah_cell, ah, 1e-10);
}

// ------------------------------------------------------------------------------------------------
// 3. Pure electric against a BEV hand computation
// ------------------------------------------------------------------------------------------------

#[test]
fn constant_speed_pure_electric_matches_hand_bev_computation() {
    // 50 km/h = 13.888889 m/s for 300 steps of 1 s (a = 0), s = 0.1: electricity costs a tenth of
    // its fuel equivalent, so pure electric (index 0, gear 0, u = 1) is the cheapest candidate.
    let v = 50.0 / 3.6;
    // F0 held at the 171.3 N these figures were worked with: c_rr = 171.3 / (1934.5 x 9.81).
    let d = held_design_with(&[
        ("ecms.s", 0.1),
        ("ecms.s_floor", 0.1),
        ("vehicle.rolling_coeff", 171.3 / (1934.5 * 9.81)),
    ]);
    let pt = &d.powertrain;
    let p = d.variants[0].params;
    let cycle = constant(v, 300);
    let (rows, end) = trace(&p, &cycle);

    // F_res = 171.3 + 0 x v + 0.562 x 13.888889^2 = 171.3 + 108.410494 = 279.710494 N.
    let f_res = 171.3 + 0.0 * v + 0.562 * v * v;
    assert!((f_res - 279.710494).abs() < 1e-6);
    // T_wh = F_res r = 279.710494 x 0.336 = 93.982726 N m.
    let t_wh = f_res * 0.336;
    assert!((t_wh - 93.982726).abs() < 1e-6);
    // T_mg = T_wh / (tau_fr eta_r) = 93.982726 / (11 x 0.96) = 8.899879 N m.
    let t_mg = t_wh / (11.0 * 0.96);
    assert!((t_mg - 8.899879).abs() < 1e-6);
    // omega_mg = v / r tau_fr = 41.335979 x 11 = 454.695767 rad/s (4342.02 rpm).
    let w_mg = v / 0.336 * 11.0;
    assert!((w_mg - 454.695767).abs() < 1e-6);
    // eta_mg: map rows 0 and 10 N m, columns 4000 and 4500 rpm: row 0: 0.6148, 0.6081;
    // row 10: 0.7219, 0.7184. Speed fraction (4342.02 - 4000)/500 = 0.68405:
    // row 0: 0.6148 - 0.68405 x 0.0067 = 0.610217; row 10: 0.7219 - 0.68405 x 0.0035 = 0.719506;
    // torque fraction 0.889988: 0.610217 + 0.889988 x 0.109289 = 0.707483.
    let eta = pt.machine().efficiency_at(t_mg, w_mg);
    assert!((eta - 0.707483).abs() < 1e-6, "{eta}");
    assert_rel(
        "efficiency_at vs hand bilinear",
        eta,
        hand_eta_mg(pt, t_mg, w_mg),
        1e-12,
    );
    // P_mg = 8.899879 x 454.695767 / 0.707483 = 4046.737 / 0.707483 = 5719.910 W;
    // P_batt = 5719.910 + 315.789 = 6035.699 W.
    let p_mg = t_mg * w_mg / eta;
    let p_batt = p_mg + 300.0 / 0.95;
    assert!((p_batt - 6035.699).abs() < 1e-3, "{p_batt}");
    // Step 0 at SoC 0.5: Voc_p = 393.804 V; the cell current (about 1.3 A) is below the first
    // column (2.2192 A), so R_p = 10 x 0.03161 = 0.3161 ohm; disc = 155081.590 - 4 x 0.3161 x
    // 6035.699 = 147450.052; sqrt = 383.992255; I = (393.804 - 383.992255) / 0.6322 = 15.520001 A;
    // c = I / 27.6 = 0.562319.
    let i0 = current_424(393.804, 0.3161, p_batt);
    assert!((i0 - 15.520001).abs() < 1e-5, "{i0}");

    let mut soc = 0.5;
    for (k, s) in rows.iter().enumerate() {
        let c = &s.choice;
        assert_eq!(
            (c.index, c.gear, c.u),
            (0, 0, 1.0),
            "step {k}: not pure electric"
        );
        assert_eq!(c.mdot_gps, 0.0);
        assert_rel("T_wh", c.t_wh, t_wh, 1e-9);
        assert_rel("T_mg", c.t_mg, t_mg, 1e-9);
        assert_rel("omega_mg", c.w_mg, w_mg, 1e-9);
        assert_rel("P_mg", c.p_mg_w, p_mg, 1e-9);
        assert_rel("P_batt", c.p_batt_w, p_batt, 1e-9);
        // Pack at this step's SoC, the hand chain (not the library's SoC).
        let i = hand_pack_current(pt, 120.0, 12.0, soc, p_batt);
        assert_rel(&format!("I step {k}"), c.i_a, i, 1e-9);
        assert_rel("C-rate", c.c_rate, i / 27.6, 1e-9);
        soc -= i / (3600.0 * 27.6);
        assert_rel("SoC", c.soc_next, soc, 1e-12);
    }
    assert_rel("step 0 I", rows[0].choice.i_a, i0, 1e-9);
    assert_rel("step 0 C-rate", rows[0].choice.c_rate, 0.562319, 1e-6);
    assert_eq!(end.acc.fuel_g, 0.0);
    assert_eq!(end.acc.engine_starts, 0);
    // Energy from the pack over 300 s: 6035.699 W x 300 s.
    assert_rel("batt_j", end.acc.batt_j, p_batt * 300.0, 1e-9);
    assert_rel(
        "wheel_pos_j",
        end.acc.wheel_pos_j,
        t_wh * v / 0.336 * 300.0,
        1e-9,
    );
}

// ------------------------------------------------------------------------------------------------
// 4. C-rate falls as 1/n_p; Q_p = n_p Q_cell; R_p = (n_s/n_p) R
// ------------------------------------------------------------------------------------------------

/// n_p with the test mass held at 1934.5 kg: the mass in running order held at 1845 kg, the
/// mass without the pack 1845 - 120 n_p x 0.070 x 1.5 = 1845 - 12.6 n_p (4.13a, 4.13b).
fn np_variant(n_p: f64, s: f64) -> Params {
    let base = held_design().base;
    params_with(
        &base,
        &[
            ("battery.n_parallel", n_p),
            ("vehicle.mro_less_pack_kg", 1845.0 - 12.6 * n_p),
            ("ecms.s", s),
            ("ecms.s_floor", s.min(base.s_floor)),
            // F0 held at the 171.3 N the hand figures below were worked with.
            ("vehicle.rolling_coeff", 171.3 / (1934.5 * 9.81)),
        ],
    )
}

#[test]
fn c_rate_scales_as_one_over_np_at_fixed_demand() {
    let d = held_design();
    let pt = &d.powertrain;
    let v = 50.0 / 3.6;
    let cycle = constant(v, 30);
    let mut first = Vec::new();
    for n_p in [6.0, 12.0, 24.0] {
        let p = np_variant(n_p, 0.1);
        assert_rel("m_veh held", p.vehicle_mass_kg(), 1934.5, 1e-12);
        assert_eq!(p.pack_capacity_ah(), n_p * 2.3, "Q_p = n_p Q_cell");
        let (rows, _) = cpu::trace_variant(pt, &p, &cycle);
        let c = rows[0].choice;
        assert_eq!((c.index, c.gear), (0, 0), "n_p {n_p}: pure electric");
        // Same demand: P_batt does not depend on n_p (same mass, same SoC0).
        assert_rel("P_batt", c.p_batt_w, 6035.699427527, 1e-9);
        // The cell current is I / n_p, about 2.6, 1.3 and 0.65 A. For n_p = 12 and 24 it is below
        // the first column (2.2192 A): R_p = (n_s/n_p) R_dis(0.5) = 120/n_p x 0.03161, and (4.24)
        // with Voc_p = 393.804 V gives I = 15.520001 A (c = 0.562319) and, with R_p 0.15805,
        // I = 15.422114 A (c = 0.279386). For n_p = 6 it lies between the columns at 2.2192 A
        // (drop 0.03161 x 2.2192 = 0.070149 V) and 4.4384 A (0.022088 x 4.4384 = 0.098035 V): the
        // drop's slope there is G = 0.027886 / 2.2192 = 0.012566 ohm, so the pack line is
        // U = E - G_p I with G_p = 20 G = 0.25132 ohm and E = 393.804 - 120 (0.070149 - 2.2192 G)
        // = 388.732507 V; (4.24) with E, G_p: I = 15.685682 A (cell 2.614 A, on the segment),
        // c = I / 13.8 = 1.136644; the effective R_p = (Voc_p - U) / I = 0.574640 ohm.
        let r_p = [0.574640, 0.3161, 0.15805][(n_p as usize / 12).min(2)];
        assert_rel(
            "R_p from e_batt_loss / (I^2 dt)",
            c.e_batt_loss_j / (c.i_a * c.i_a),
            r_p,
            1e-6,
        );
        let i = if n_p == 6.0 {
            current_424(388.732507, 0.25132, c.p_batt_w)
        } else {
            current_424(393.804, r_p, c.p_batt_w)
        };
        assert_rel("I_pack", c.i_a, i, 1e-8);
        assert_rel("c = I_pack / (n_p Q_cell)", c.c_rate, i / (n_p * 2.3), 1e-8);
        // Q_p in (4.25): SoC drop of the step = I dt / (3600 n_p Q_cell).
        assert_rel("dSoC", 0.5 - c.soc_next, i / (3600.0 * n_p * 2.3), 1e-8);
        first.push((n_p, c.c_rate, c.i_a, r_p));
    }
    let hand_c = [1.136644, 0.562319, 0.279386];
    for ((n_p, c, _, _), h) in first.iter().zip(hand_c) {
        assert!((c - h).abs() < 2e-6, "n_p {n_p}: c {c} vs hand {h}");
    }
    // 1/n_p: c(n_p) n_p / (c(12) x 12) = I_pack(n_p) / I_pack(12). The pack current is not quite the
    // same: to first order I = P/Voc (1 + R_p P / Voc^2) with the effective R_p of each, so the
    // ratio - 1 = (R_p(n_p) - R_p(12)) P / Voc^2 = +1.01 % (n_p = 6) and -0.62 % (n_p = 24) at
    // this 6.0 kW demand; the exact values from (4.24) are +1.07 % and -0.63 %.
    let (_, c12, _, r12) = first[1];
    for (n_p, c, _, r_p) in &first {
        let ratio = c * n_p / (c12 * 12.0);
        let first_order = (r_p - r12) * 6035.699 / (393.804 * 393.804);
        assert!(
            (ratio - 1.0 - first_order).abs() < 5e-3,
            "n_p {n_p}: ratio {ratio} vs 1 + {first_order}"
        );
        assert!(
            (ratio - 1.0).abs() < 1.5e-2,
            "n_p {n_p}: C-rate x n_p not constant: {ratio}"
        );
    }
    // At the auxiliary-only demand (standstill, 315.8 W) the R_p term is (0.6322 - 0.3161) x 315.8 /
    // 393.804^2 = 6.4e-4: there the C-rate falls as 1/n_p within 1e-3.
    let idle = constant(0.0, 5);
    let mut cn = Vec::new();
    for n_p in [6.0, 12.0, 24.0] {
        let (rows, _) = cpu::trace_variant(pt, &np_variant(n_p, 2.5), &idle);
        cn.push(rows[0].choice.c_rate * n_p);
    }
    // c n_p = I / Q_cell = 0.802412 / 2.3 = 0.348875 (n_p = 12).
    assert!((cn[1] - 0.348875).abs() < 1e-6, "{}", cn[1]);
    for x in &cn {
        assert!((x / cn[1] - 1.0).abs() < 1e-3, "c n_p = {x} vs {}", cn[1]);
    }
}

// ------------------------------------------------------------------------------------------------
// 5. Wang law: effective throughput and cycles / km to end of life
// ------------------------------------------------------------------------------------------------

#[test]
fn wang_throughput_and_life_match_a_hand_sum() {
    // Hand Gamma at the nominal point (1 C, 25 °C): B(1) = 31630 + (0.5/1.5)(21681 - 31630)
    // = 28313.667; Ea = 31700 - 370.3 = 31329.7 J/mol; Gamma = (20 / (B exp(-Ea/(8.314 x 298.15))))
    // ^(1/0.55) = 17824.93 Ah.
    let g_nom = wang_gamma(1.0, 298.15, 20.0);
    assert!((g_nom - 17824.93).abs() < 0.01, "{g_nom}");
    assert_rel(
        "aging::gamma_ah",
        aging::gamma_ah(1.0, 298.15, 20.0),
        g_nom,
        1e-12,
    );

    // 100 km/h for 300 s, pure electric (s = 0.1): P_batt = 22.2 kW, I = 57.5 A, c = 2.08 C at the
    // start (B interpolated between the 2 C and 6 C points), falling a little as the SoC drops.
    // Two variants: the base nominal point, and a warm cell (35 °C) judged against (2 C, 25 °C).
    let v = 100.0 / 3.6;
    let cycle = constant(v, 300);
    let distance_km = v * 300.0 / 1000.0; // 8.333 km
    for sets in [
        vec![("ecms.s", 0.1), ("ecms.s_floor", 0.1)],
        vec![
            ("ecms.s", 0.1),
            ("ecms.s_floor", 0.1),
            ("battery.cell_temp_c", 35.0),
            ("aging.c_nom", 2.0),
        ],
    ] {
        let d = held_design_with(&sets);
        let p = d.variants[0].params;
        let (rows, _) = trace(&p, &cycle);
        let o = one(&d, &cycle);
        let (mut ah, mut ah_eff, mut peak) = (0.0, 0.0, 0.0f64);
        for s in &rows {
            let c = &s.choice;
            assert_eq!(c.gear, 0);
            let i_cell = c.i_a.abs() / 12.0;
            let c_rate = i_cell / 2.3;
            assert!(c_rate > 2.0 && c_rate < 2.5, "c {c_rate}");
            // sigma = Gamma(c_nom, T_nom) / Gamma(c, T), Gamma at the cell temperature.
            let sigma =
                wang_gamma(p.c_nom, p.t_nom_k, 20.0) / wang_gamma(c_rate, p.cell_temp_k, 20.0);
            assert_rel("sigma", c.sigma, sigma, 1e-9);
            ah += i_cell * 1.0 / 3600.0;
            ah_eff += sigma * i_cell * 1.0 / 3600.0;
            peak = peak.max(c_rate);
        }
        // ~ 300 s x 4.8 A / 3600 = 0.40 Ah of cell throughput.
        assert!(ah > 0.38 && ah < 0.42, "{ah}");
        assert_rel("ah_cell", o.ah_cell, ah, 1e-9);
        assert_rel("ah_eff_cell", o.ah_eff_cell, ah_eff, 1e-9);
        assert_rel("peak_c_rate", o.peak_c_rate, peak, 1e-12);
        let gamma_nom = wang_gamma(p.c_nom, p.t_nom_k, 20.0);
        assert_rel(
            "cycles_to_eol = Gamma_nom / A_eff",
            o.cycles_to_eol,
            gamma_nom / ah_eff,
            1e-9,
        );
        assert_rel(
            "km_to_eol",
            o.km_to_eol,
            o.cycles_to_eol * distance_km,
            1e-9,
        );
        assert_rel("distance", o.distance_km, distance_km, 1e-12);
    }
    // The base case in numbers: sigma(2.08 C, 25 °C) = 0.813 (Gamma grows from 1 C to 2 C because
    // B falls faster than the activation energy does), so A_eff < A.
    let d = held_design_with(&[("ecms.s", 0.1), ("ecms.s_floor", 0.1)]);
    let o = one(&d, &cycle);
    assert!(
        o.ah_eff_cell < o.ah_cell && o.ah_eff_cell > 0.75 * o.ah_cell,
        "{} vs {}",
        o.ah_eff_cell,
        o.ah_cell
    );
}

// ------------------------------------------------------------------------------------------------
// 6. Pack mass enters the vehicle mass and the dynamics
// ------------------------------------------------------------------------------------------------

#[test]
fn pack_mass_is_added_to_the_vehicle() {
    // n_p = 12 vs 24 at the same glider: the difference is 120 x 12 x 0.070 kg x 1.5 = 151.2 kg;
    // the base is 1788.8 + 151.2 = 1940 kg.
    let d = design_with_variants(&[
        vec![("ecms.s", 0.1), ("ecms.s_floor", 0.1)],
        vec![
            ("ecms.s", 0.1),
            ("ecms.s_floor", 0.1),
            ("battery.n_parallel", 24.0),
        ],
    ]);
    // 50 km/h on a 5 % grade.
    let text = "time_s,speed_kmh,grade\n".to_string()
        + &(0..=20)
            .map(|t| format!("{t},50,0.05\n"))
            .collect::<String>();
    let cycle = Cycle::parse("grade5.csv", &text).unwrap();
    let o = simulate_cpu(&d, &cycle);
    assert_rel("m(12)", o[0].mass_kg, 1934.5, 1e-12);
    // 151.2 kg more pack is 0.85 x 151.2 = 128.52 kg more test mass (4.13b).
    assert_rel(
        "m(24) - m(12)",
        o[1].mass_kg - o[0].mass_kg,
        0.85 * 120.0 * 12.0 * 0.070 * 1.5,
        1e-9,
    );
    assert!((o[1].mass_kg - o[0].mass_kg - 128.52).abs() < 1e-9);
    // The extra mass climbs and rolls: dT_wh = 128.52 x 9.81 x (sin(atan 0.05) + 0.009) x 0.336
    // = 128.52 x 9.81 x (0.0499376 + 0.009) x 0.336 = 21.1547 + 3.8126 = 24.9673 N m, both pure
    // electric (4.11, 4.11a).
    let t: Vec<f64> = d
        .variants
        .iter()
        .map(|v| {
            let (rows, _) = cpu::trace_variant(&d.powertrain, &v.params, &cycle);
            assert_eq!(rows[0].choice.gear, 0);
            rows[0].choice.t_wh
        })
        .collect();
    assert!((t[1] - t[0] - 24.9673).abs() < 1e-4, "{}", t[1] - t[0]);
    assert!(
        o[1].elec_kwh > o[0].elec_kwh,
        "the heavier car uses more energy"
    );
}

// ------------------------------------------------------------------------------------------------
// 7. Determinism and the tie-break
// ------------------------------------------------------------------------------------------------

#[test]
fn runs_are_bit_identical_and_batch_order_independent() {
    let sets = vec![
        vec![],
        vec![("ecms.s", 2.8), ("ecms.alpha_g_per_ah", 20.0)],
        vec![("battery.n_parallel", 8.0)],
        vec![("ecms.kp", 5.0), ("battery.soc_initial", 0.3)],
    ];
    let d = design_with_variants(&sets);
    let cycle = wltc3b();
    let a = simulate_cpu(&d, &cycle);
    let b = simulate_cpu(&d, &cycle);
    assert_eq!(a, b);
    assert_eq!(
        format!("{a:?}"),
        format!("{b:?}"),
        "not bit-identical (signed zeros?)"
    );
    // Each variant alone gives what it gives in the parallel batch.
    for (i, s) in sets.iter().enumerate() {
        let alone = one(&design_with(s), &cycle);
        let bits = |o: &Outcome| {
            [
                o.fuel_g,
                o.elec_kwh,
                o.soc_final,
                o.ah_eff_cell,
                o.peak_c_rate,
                o.regen_kwh,
            ]
            .map(f64::to_bits)
        };
        assert_eq!(
            bits(&alone),
            bits(&a[i]),
            "variant {i} differs alone vs in the batch"
        );
    }
}

#[test]
fn free_recovery_ties_break_to_index_zero() {
    // s = 0 (and its floor 0) and alpha = 0: every braking candidate has H = 0 g/s, so the
    // lower index wins: index 0, u = 1, the most recovery (docs/MODEL.md "Step kinds"). Checked
    // on the braking steps where index 0 is feasible (near full or at the current limit a
    // smaller share is the first feasible one). A design refuses s <= 0; the model itself is
    // driven at s = 0 here, set past the check.
    let d = held_design_with(&[("ecms.alpha_g_per_ah", 0.0), ("battery.soc_initial", 0.5)]);
    let pt = &d.powertrain;
    let mut p = d.variants[0].params;
    p.s = 0.0;
    p.s_floor = 0.0;
    let cycle = wltc3b();
    let (rows, end) = cpu::trace_variant(pt, &p, &cycle);
    let vc = VariantConsts::new(&p, cycle.distance_m());
    let mut braking = 0;
    for (s, inp) in rows.iter().zip(cycle.step_inputs()) {
        let c = &s.choice;
        if !(inp.v_mps > 0.0 && hand_wheel_torque(pt, &p, &inp, 0) < 0.0) {
            continue;
        }
        let st = State {
            soc: s.soc_before,
            engine_on: false,
            distance_m: 0.0,
            ..s.before
        };
        let sc = ecms::step_consts(pt, &p, &vc, &inp, &st);
        let first = (0..sc.n_candidates).find(|&j| {
            ecms::evaluate(pt, &p, &vc, &sc, &inp, &st, j, false, f64::INFINITY).feasible
        });
        if first == Some(0) {
            braking += 1;
            assert_eq!((c.index, c.gear, c.u), (0, 0, 1.0), "t = {}", s.t_s);
            assert!(
                c.e_brake_j.abs() <= 1e-9 * c.e_wheel_j.abs(),
                "t = {}: no friction",
                s.t_s
            );
        }
    }
    // WLTC class 3b decelerates on several hundred steps.
    assert!(braking > 300, "{braking}");
    assert!(end.acc.regen_j > 0.0);
    assert!(end.acc.brake_j < 0.05 * -end.acc.wheel_neg_j);
    // Not vacuous: with electricity priced (s = 2.5), braking recovers through the machine.
    let priced = params_with(&d.base, &[("ecms.s", 2.5)]);
    let (rows, end) = cpu::trace_variant(pt, &priced, &cycle);
    let recovering = rows
        .iter()
        .filter(|s| s.choice.t_wh < 0.0 && s.choice.u > 0.0)
        .count();
    assert!(recovering > 100, "{recovering}");
    assert!(end.acc.regen_j > 0.0);
}

// ------------------------------------------------------------------------------------------------
// 8. Unmet steps are counted, never an abort
// ------------------------------------------------------------------------------------------------

#[track_caller]
fn check_unmet_run(label: &str, cycle: &Cycle, min_unmet: u32) -> Vec<TraceStep> {
    let d = held_design_with(&[]);
    let o = one(&d, cycle);
    assert!(
        o.unmet_steps >= min_unmet,
        "{label}: unmet {} < {min_unmet}",
        o.unmet_steps
    );
    for (name, x) in [
        ("fuel_g", o.fuel_g),
        ("elec_kwh", o.elec_kwh),
        ("soc_final", o.soc_final),
        ("ah_eff_cell", o.ah_eff_cell),
        ("peak_c_rate", o.peak_c_rate),
        ("wheel_pos_kwh", o.wheel_pos_kwh),
    ] {
        assert!(x.is_finite(), "{label}: {name} = {x}");
    }
    assert!(
        (0.0..=1.0).contains(&o.soc_final),
        "{label}: SoC {}",
        o.soc_final
    );
    let (rows, end) = cpu::trace_variant(&d.powertrain, &d.variants[0].params, cycle);
    assert_eq!(
        rows.iter().filter(|s| s.unmet).count() as u32,
        end.acc.unmet_steps,
        "{label}"
    );
    assert_eq!(end.acc.unmet_steps, o.unmet_steps);
    for (s, inp) in rows.iter().zip(cycle.step_inputs()) {
        let c = &s.choice;
        assert!(
            (0.0..=1.0).contains(&c.soc_next),
            "{label} t = {}: SoC {}",
            s.t_s,
            c.soc_next
        );
        assert!(
            c.i_a.is_finite() && c.mdot_gps.is_finite() && c.t_wh.is_finite(),
            "{label} t = {}",
            s.t_s
        );
        if s.unmet {
            // The fallback never delivers more than the demand; braking is always met by the
            // friction brakes (delivered = demand).
            let demand = hand_wheel_torque(&d.powertrain, &d.base, &inp, c.gear);
            if demand > 0.0 {
                assert!(
                    c.t_wh <= demand * (1.0 + 1e-9),
                    "{label} t = {}: unmet, delivered {} of {demand}",
                    s.t_s,
                    c.t_wh
                );
            } else {
                assert!(
                    close(c.t_wh, demand, 1e-9, 1e-9),
                    "{label} t = {}: braking {} of {demand}",
                    s.t_s,
                    c.t_wh
                );
            }
        }
    }
    assert_balance_closes(label, &rows);
    rows
}

#[test]
fn impossible_acceleration_is_counted_unmet_and_the_run_goes_on() {
    // 0 -> 200 km/h in 1 s (a = 55.6 m/s^2), 200 km/h held (the machine is over its speed limit:
    // 55.6/0.336 x 11 = 1819 rad/s > 1466 rad/s, and the road needs 1906 N x 55.6 m/s = 106 kW >
    // 96 kW from the engine), then down to 50 km/h and held there (feasible).
    let mut text = String::from("time_s,speed_kmh\n0,0\n1,200\n2,200\n3,200\n");
    for (k, v) in [150, 100, 50, 50, 50, 50, 50, 50].iter().enumerate() {
        text += &format!("{},{v}\n", 4 + k);
    }
    let cycle = Cycle::parse("step200.csv", &text).unwrap();
    let rows = check_unmet_run("0->200 km/h", &cycle, 3);
    assert!(rows[0].unmet && rows[1].unmet && rows[2].unmet);
    // The last steps at 50 km/h are met again.
    assert!(rows.iter().rev().take(4).all(|s| !s.unmet));
}

#[test]
fn impossible_grade_is_counted_unmet() {
    // 60 km/h up a 0.6 grade: F = 1940 x 9.81 x 0.6 / sqrt(1.36) + 171.3 + 0.562 x 16.667^2
    // = 9791.5 + 327.4 = 10119 N; x 16.667 m/s = 168.6 kW at the wheels, more than the
    // 96 kW x 0.93 + 44 kW x 0.96 = 131.5 kW both axles can deliver.
    let text = "time_s,speed_kmh,grade\n".to_string()
        + &(0..=10)
            .map(|t| format!("{t},60,0.6\n"))
            .collect::<String>();
    let cycle = Cycle::parse("wall.csv", &text).unwrap();
    check_unmet_run("grade 0.6", &cycle, 10);
}

#[test]
fn light_load_at_soc_min_follows_the_trace_under_the_floor_rule() {
    // 5 km/h (1.3889 m/s) with the pack exactly at SoC_min = 0.15. The auxiliaries need
    // 300/0.95 = 315.8 W from the pack, so every candidate that does not return at least that much
    // would take the SoC below the window. The most the machine can generate is at u = u_min = -1:
    // rear wheel torque -T_wh, T_wh = (171.3 + 0.562 x 1.3889^2) x 0.336 = 172.38 x 0.336
    // = 57.92 N m; T_mg = -57.92 x 0.96 / 11 = -5.055 N m at 1.3889/0.336 x 11 = 45.47 rad/s:
    // 229.9 W mechanical, less than 315.8 W even at efficiency 1. So no candidate keeps the
    // floor on any step. Under the floor rule (docs/MODEL.md "SoC window") every step follows
    // the trace with the candidate ending highest: an engine gear at u = u_min (the most the
    // machine returns), no step is unmet, and the SoC sinks below SoC_min by the net draw.
    let t_wh = (171.3 + 0.562 * (5.0f64 / 3.6).powi(2)) * 0.336;
    assert!((t_wh - 57.92).abs() < 0.01, "{t_wh}");
    let p_gen_max = t_wh * 0.96 / 11.0 * (5.0 / 3.6 / 0.336 * 11.0);
    assert!(
        (p_gen_max - 229.9).abs() < 0.1 && p_gen_max < 300.0 / 0.95,
        "{p_gen_max}"
    );

    let cycle = constant(5.0 / 3.6, 10);
    let d = held_design_with(&[("battery.soc_initial", 0.15)]);
    let o = one(&d, &cycle);
    assert_eq!(o.unmet_steps, 0, "the floor gives way before the trace");
    let p = &d.variants[0].params;
    let (rows, end) = cpu::trace_variant(&d.powertrain, p, &cycle);
    assert_balance_closes("5 km/h at SoC_min", &rows);
    let mut soc = p.soc_min;
    for (s, inp) in rows.iter().zip(cycle.step_inputs()) {
        let c = &s.choice;
        assert!(!s.unmet);
        assert!(
            c.gear > 0 && c.u == d.powertrain.u_min(),
            "t = {}: gear {}, u {}",
            s.t_s,
            c.gear,
            c.u
        );
        let demand = hand_wheel_torque(&d.powertrain, p, &inp, c.gear);
        assert!(
            (c.t_wh - demand).abs() <= 1e-9 * demand,
            "t = {}: T_wh = {} N m for a demand of {demand} N m",
            s.t_s,
            c.t_wh
        );
        // A net draw smaller than the auxiliaries' (the machine returns 230 W at most).
        assert!(
            c.p_batt_w > 0.0 && c.p_batt_w < 300.0 / 0.95,
            "{}",
            c.p_batt_w
        );
        assert!(c.soc_next < soc && c.soc_next < p.soc_min);
        soc = c.soc_next;
    }
    assert_eq!(end.state.soc, soc);
    assert!(
        o.soc_final < p.soc_min && o.soc_final > p.soc_min - 1e-4,
        "{}",
        o.soc_final
    );
}

// ------------------------------------------------------------------------------------------------
// 9. Charge-sustaining sanity and electric range on WLTC class 3b
// ------------------------------------------------------------------------------------------------

#[test]
fn charge_sustaining_fuel_consumption_is_in_the_physical_range() {
    let cycle = wltc3b();
    let run = |s: f64| one(&held_design_with(&[("ecms.s", s)]), &cycle);
    let (mut lo, mut hi) = (2.0, 4.0);
    let (olo, ohi) = (run(lo), run(hi));
    assert!(
        olo.delta_soc < 0.0 && ohi.delta_soc > 0.0,
        "no sign change of delta SoC over s in [2, 4]: {} {}",
        olo.delta_soc,
        ohi.delta_soc
    );
    let mut found = None;
    for _ in 0..40 {
        let mid = 0.5 * (lo + hi);
        let o = run(mid);
        if o.delta_soc.abs() < 0.01 {
            found = Some((mid, o));
            break;
        }
        if o.delta_soc < 0.0 {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let (s, o) = found.expect("bisection found no s with |delta SoC| < 0.01");
    println!(
        "charge sustaining on WLTC class 3b: s = {s:.4}, delta SoC = {:+.4}, fuel {:.3} L/100 km",
        o.delta_soc, o.fuel_l_per_100km
    );
    assert!(
        (4.5..=8.0).contains(&o.fuel_l_per_100km),
        "charge-sustaining fuel {} L/100 km outside the real car's 4.5 to 8",
        o.fuel_l_per_100km
    );
    assert_eq!(o.unmet_steps, 0);
}

#[test]
fn electric_range_is_in_the_physical_range() {
    // From SoC_max with s = 0.1 (electricity nearly free): consumption from the WLTC class 3b run,
    // range = pack_kwh (SoC_max - SoC_min) / (kWh/100 km) x 100.
    let d = held_design_with(&[
        ("ecms.s", 0.1),
        ("ecms.s_floor", 0.1),
        ("battery.soc_initial", 0.95),
    ]);
    let o = one(&d, &wltc3b());
    // pack_kwh: 120 x 12 x 2.3 Ah x mean OCV (trapezoid over the table) = 3312 Ah x 3.2467 V = 10.75 kWh.
    assert!((o.pack_kwh - 10.753).abs() < 0.01, "{}", o.pack_kwh);
    let range = o.pack_kwh * (0.95 - 0.15) / o.elec_kwh_per_100km * 100.0;
    println!(
        "EV on WLTC class 3b: {:.2} kWh/100 km from the pack, range {range:.1} km",
        o.elec_kwh_per_100km
    );
    assert!((30.0..=60.0).contains(&range), "electric range {range} km");
    // Mostly electric: the engine covers only what the 44 kW machine cannot.
    assert!(o.fuel_l_per_100km < 0.5, "{}", o.fuel_l_per_100km);
}

// ------------------------------------------------------------------------------------------------
// 10. Adaptive ECMS
// ------------------------------------------------------------------------------------------------

#[test]
fn adaptive_ecms_pulls_the_soc_towards_the_reference() {
    // s = 2.0 is too low for charge sustaining (the pack drains); kp = 5 raises s_i as the SoC
    // falls below SoC_ref = 0.5.
    // Found: kp = 0 ends at SoC 0.159 (|SoC - ref| = 0.341), kp = 5 at 0.373 (0.127), kp = 20 at
    // 0.471 (0.029). A margin (half the distance at each step up in kp) keeps a controller that
    // ignores or inverts kp from passing by a hair.
    let cycle = wltc3b();
    let fixed = one(
        &held_design_with(&[("ecms.s", 2.0), ("ecms.kp", 0.0)]),
        &cycle,
    );
    let adaptive = one(
        &held_design_with(&[("ecms.s", 2.0), ("ecms.kp", 5.0)]),
        &cycle,
    );
    let stiff = one(
        &held_design_with(&[("ecms.s", 2.0), ("ecms.kp", 20.0)]),
        &cycle,
    );
    let dist = |o: &Outcome| (o.soc_final - 0.5).abs();
    println!(
        "s = 2.0: |SoC_final - 0.5| = {:.4} (kp 0), {:.4} (kp 5), {:.4} (kp 20)",
        dist(&fixed),
        dist(&adaptive),
        dist(&stiff)
    );
    assert!(
        fixed.delta_soc < -0.1,
        "s = 2.0 should drain: {}",
        fixed.delta_soc
    );
    assert!(
        dist(&adaptive) < 0.5 * dist(&fixed),
        "kp = 5: |SoC - ref| {} not well below kp = 0: {}",
        dist(&adaptive),
        dist(&fixed)
    );
    assert!(
        dist(&stiff) < 0.5 * dist(&adaptive),
        "kp = 20: {} vs kp = 5: {}",
        dist(&stiff),
        dist(&adaptive)
    );
    // The reference can fall with distance (blended mode): a reference ending at 0.2 lets the
    // adaptive run end lower than a constant 0.5 reference does.
    let blended = one(
        &held_design_with(&[("ecms.s", 2.0), ("ecms.kp", 5.0), ("ecms.soc_ref_end", 0.2)]),
        &cycle,
    );
    assert!(
        blended.soc_final < adaptive.soc_final,
        "{} vs {}",
        blended.soc_final,
        adaptive.soc_final
    );
}

/// The search's aging prune (`ecms::evaluate`'s `bound`) changes no decision: at every step of
/// WLTC class 3b, for variants with aging priced, `decide` picks the candidate (and H) of
/// a brute-force argmin over every candidate evaluated in full.
#[test]
fn decide_matches_a_full_search() {
    // `decide` prunes the aging term against the best H so far, keeps only the best index in its
    // loops and evaluates the winner again: the chosen candidate must be, field for field, the
    // one a plain search (every candidate evaluated in full, the whole candidate kept) picks, on
    // met steps and on the fallback's unmet ones.
    use hevsweep::ecms::{self, Accum, State, VariantConsts};
    let d = held_design();
    let pt = &d.powertrain;
    let c = wltc3b();
    let steps = c.step_inputs();
    let vars = hevsweep::gpu::sample::random_variants(&d.base, 12, 21);
    let (mut met, mut floor_seen, mut unmet_seen) = (0, 0, 0);
    for (n, v) in vars.iter().enumerate() {
        let mut p = v.params;
        p.alpha_g_per_ah = p.alpha_g_per_ah.max(0.5);
        if n % 3 == 0 {
            // Start at the bottom of the window, so that the floor rule is exercised too.
            p.soc_initial = p.soc_min;
        }
        if n % 4 == 1 {
            // A pack current limit of 20 A and three times the glider mass: the engine alone
            // cannot follow the accelerations, so that the fallback is exercised too.
            p.pack_max_current_a = 20.0;
            p.mro_less_pack_kg *= 3.0;
            p.max_laden_mass_kg *= 3.0;
        }
        let vc = VariantConsts::new(&p, c.distance_m());
        let mut st = State::initial(&p);
        let mut acc = Accum::default();
        for (k, inp) in steps.iter().enumerate() {
            let (got, unmet) = cpu::decide(pt, &p, &vc, inp, &st);
            let sc = ecms::step_consts(pt, &p, &vc, inp, &st);
            let all: Vec<_> = (0..sc.n_candidates)
                .map(|i| ecms::evaluate(pt, &p, &vc, &sc, inp, &st, i, false, f64::INFINITY))
                .collect();
            let mut best: Option<ecms::Candidate> = None;
            for e in &all {
                if e.feasible && best.is_none_or(|b| e.h < b.h) {
                    best = Some(*e);
                }
            }
            // None feasible: with the floor lifted, the one ending highest (docs/MODEL.md "SoC
            // window"), first of equals.
            let floorless = Params {
                soc_min: f64::NEG_INFINITY,
                ..p
            };
            let mut by_floor = false;
            if best.is_none() {
                for i in 0..sc.n_candidates {
                    let e =
                        ecms::evaluate(pt, &floorless, &vc, &sc, inp, &st, i, false, f64::INFINITY);
                    if e.feasible && best.is_none_or(|b| e.soc_next > b.soc_next) {
                        best = Some(e);
                        by_floor = true;
                    }
                }
            }
            let want_unmet = best.is_none();
            let mut want = best.unwrap_or_else(|| {
                let mut b: Option<ecms::Candidate> = None;
                for i in 0..sc.n_candidates {
                    let e = ecms::evaluate(pt, &p, &vc, &sc, inp, &st, i, true, f64::INFINITY);
                    if b.is_none_or(|b| e.t_wh > b.t_wh) {
                        b = Some(e);
                    }
                }
                b.unwrap()
            });
            want.sigma = ecms::severity(&p, &vc, want.c_rate);
            ecms::energy_terms(&mut want, &sc, inp.dt_s);
            assert_eq!(unmet, want_unmet, "variant {n} step {k}");
            assert_eq!(got, want, "variant {n} step {k}");
            if unmet {
                unmet_seen += 1;
            } else if by_floor {
                floor_seen += 1;
            } else {
                met += 1;
            }
            ecms::apply(pt, &got, unmet, &p, inp, &mut st, &mut acc);
        }
    }
    eprintln!("steps: {met} met, {floor_seen} by the floor rule, {unmet_seen} unmet");
    assert!(met > 12 * 1400, "{met}");
    assert!(floor_seen > 0, "no step was taken under the floor rule");
    assert!(unmet_seen > 0, "no unmet step was exercised");
}

/// The vector search (`cpu::simd`: the AVX-512 and the AVX2 lanes, each where the CPU has it)
/// decides every step as the plain scalar loop (`ecms::decide_scalar`), and so gives the same
/// candidate, field for field:
/// random variants with the aging term priced, left out (alpha = 0) and heavy, from SoC_min
/// (unmet steps, the fallback), from near full charge (the cell voltage window and SoC_max bind
/// in braking) and mid-window, over WLTC class 3b, UDDS and HWFET, each run on its own decisions.
#[cfg(target_arch = "x86_64")]
#[test]
fn vector_search_decides_as_the_scalar_loop() {
    use hevsweep::cpu::simd::{self, Width};
    use hevsweep::ecms::{self, Accum, State, VariantConsts};
    // Every width this CPU runs, the widest (what `decide` takes) and each narrower one.
    let widths = simd::widths();
    println!("vector widths on this CPU: {widths:?}");
    assert_eq!(simd::widest(), widths.first().copied());
    assert!(
        Width::Avx2.available() || !Width::Avx512.available(),
        "AVX-512 without AVX2"
    );
    // On an x86-64 with AVX2 the lanes must be held here, not skipped.
    #[cfg(target_arch = "x86_64")]
    assert_eq!(
        widths.contains(&Width::Avx2),
        std::arch::is_x86_feature_detected!("avx2"),
        "{widths:?}"
    );
    let d = held_design();
    let pt = &d.powertrain;
    let cycles = [
        wltc3b(),
        shipped_cycle("udds.csv"),
        shipped_cycle("hwfet.csv"),
    ];
    let vars = hevsweep::gpu::sample::random_variants(&d.base, 18, 7);
    let (mut steps_seen, mut unmet_seen, mut floored, mut moved) = (0usize, 0, 0, 0);
    for (n, v) in vars.iter().enumerate() {
        let mut p = v.params;
        match n % 6 {
            0 => p.soc_initial = p.soc_min,
            1 => p.soc_initial = p.soc_max - 0.01,
            2 => p.alpha_g_per_ah = 0.0,
            3 => p.alpha_g_per_ah = p.alpha_g_per_ah.max(0.5) * 20.0,
            // Aging priced on the charge drawn only: charging candidates carry no aging term.
            5 => {
                p.alpha_g_per_ah = p.alpha_g_per_ah.max(0.5) * 5.0;
                p.throughput_directions = 1.0;
            }
            _ => {}
        }
        let c = &cycles[n % cycles.len()];
        let vc = VariantConsts::new(&p, c.distance_m());
        let mut st = State::initial(&p);
        let mut acc = Accum::default();
        // Each width's lanes with their scratch carried from step to step, as a run carries them.
        let mut lanes: Vec<cpu::Lanes> = widths.iter().map(|&w| cpu::Lanes::of(w)).collect();
        for (k, inp) in c.step_inputs().iter().enumerate() {
            let got = cpu::decide(pt, &p, &vc, inp, &st);
            let want = ecms::decide_scalar(pt, &p, &vc, inp, &st);
            assert_eq!(got, want, "variant {n} on {} step {k}", c.name);
            for (l, &w) in lanes.iter_mut().zip(&widths) {
                let at = ecms::decide_in(pt, &p, &vc, inp, &st, l);
                assert_eq!(at, want, "{w:?}: variant {n} on {} step {k}", c.name);
                // From a hint of the search's start other than the last choice (out of range,
                // too, on some steps): the decision must not depend on it.
                l.set_hint(k % 7, (k * 13) % 45);
                let at = ecms::decide_in(pt, &p, &vc, inp, &st, l);
                assert_eq!(
                    at, want,
                    "{w:?} from a hint: variant {n} on {} step {k}",
                    c.name
                );
            }
            steps_seen += 1;
            unmet_seen += got.1 as usize;
            // The search found nothing and the floor gave way (`decide`'s second stage).
            floored += (!got.1 && got.0.soc_next < p.soc_min && got.0.soc_next < st.soc) as usize;
            moved += (got.0.index != 0) as usize;
            ecms::apply(pt, &got.0, got.1, &p, inp, &mut st, &mut acc);
        }
    }
    // Every H +inf: a nominal rate term that underflows (outside what designs allow) makes the
    // severity infinite, and the scalar loop's strict `<` keeps no candidate.
    let mut p = vars[0].params;
    p.t_nom_k = 0.15;
    p.alpha_g_per_ah = 1.0;
    let vc = VariantConsts::new(&p, cycles[0].distance_m());
    let mut st = State::initial(&p);
    let mut acc = Accum::default();
    for (k, inp) in cycles[0].step_inputs().iter().take(400).enumerate() {
        let want = ecms::decide_scalar(pt, &p, &vc, inp, &st);
        for &w in &widths {
            let at = cpu::decide_with(pt, &p, &vc, inp, &st, w);
            assert_eq!(at, want, "{w:?}: infinite H, step {k}");
        }
        ecms::apply(pt, &want.0, want.1, &p, inp, &mut st, &mut acc);
    }
    println!("{steps_seen} steps, {floored} past the SoC floor, {unmet_seen} unmet");
    assert!(steps_seen > 18 * 700, "{steps_seen}");
    assert!(
        floored + unmet_seen > 0,
        "no step past the search's first stage was exercised"
    );
    assert!(
        moved > steps_seen / 4,
        "{moved} of {steps_seen} steps off candidate 0"
    );
}

// ------------------------------------------------------------------------------------------------
// 10. The cell voltage window binds near full charge
// ------------------------------------------------------------------------------------------------

/// A stop from 70 km/h at 2.5 m/s^2 (1 s samples), then at rest.
fn braking_stop() -> Cycle {
    let mut speed: Vec<f64> = (0..10)
        .map(|k| (70.0 / 3.6 - 2.5 * k as f64).max(0.0))
        .collect();
    speed.extend([0.0, 0.0]);
    Cycle {
        name: "stop".into(),
        time_s: (0..speed.len()).map(|k| k as f64).collect(),
        grade: vec![0.0; speed.len()],
        speed_mps: speed,
        phase: Vec::new(),
    }
}

#[test]
fn regeneration_near_full_charge_is_limited_by_the_charge_voltage() {
    let cycle = braking_stop();
    // The SoC window opened to 0.99 so that only the voltage can limit the recovery.
    let run = |soc0: f64, v_max: f64| {
        let d = held_design_with(&[
            ("battery.soc_initial", soc0),
            ("battery.soc_max", 0.99),
            ("battery.cell_v_max", v_max),
        ]);
        let p = d.variants[0].params;
        let (rows, _) = cpu::trace_variant(&d.powertrain, &p, &cycle);
        (d, p, rows)
    };
    let regen = |rows: &[TraceStep]| -> f64 { rows.iter().map(|s| -s.choice.i_a.min(0.0)).sum() };
    // Mid-SoC the stop charges at up to about 8 A per cell, well inside 3.6 V: the window does
    // not bind, and a 5 V window recovers exactly as much.
    let (_, _, mid) = run(0.5, 3.6);
    let (_, _, mid_open) = run(0.5, 5.0);
    assert!(regen(&mid) > 50.0, "{}", regen(&mid));
    assert_eq!(regen(&mid), regen(&mid_open));
    // At SoC 0.94 the same currents would drive the cell above 3.6 V: the recovery is cut to
    // what the voltage allows (by about a quarter here), and every chosen step stays within the
    // window by hand.
    let (d, p, full) = run(0.94, 3.6);
    let (_, _, full_open) = run(0.94, 5.0);
    assert!(
        regen(&full) < 0.8 * regen(&full_open),
        "near full {} A s vs {} A s with the window open",
        regen(&full),
        regen(&full_open)
    );
    let mut top = 0.0f64;
    for s in &full {
        let u = hand_pack_voltage(
            &d.powertrain,
            p.n_series,
            p.n_parallel,
            s.soc_before,
            s.choice.i_a,
        ) / p.n_series;
        assert!(u <= 3.6 + 1e-9, "t = {}: cell at {u} V", s.t_s);
        top = top.max(u);
    }
    // The window binds: the highest chosen step is close to 3.6 V, and the open run goes past it.
    assert!(top > 3.55, "{top}");
    let over = full_open.iter().any(|s| {
        hand_pack_voltage(
            &d.powertrain,
            p.n_series,
            p.n_parallel,
            s.soc_before,
            s.choice.i_a,
        ) / p.n_series
            > 3.6
    });
    assert!(over, "with the window open no step would exceed 3.6 V");
    assert_balance_closes("stop near full charge", &full);
}

/// The throughput convention (`aging.throughput_directions`, MODEL.md "Aging"): with both
/// directions the run's Ah-throughput is the sum of |I_cell| dt over the trace, with one the
/// sum of the discharge only, and the severity-weighted throughput follows the same rule; with no
/// aging price (the decisions do not depend on it) the two runs take the same candidates, so the
/// counted charge halves roughly on a charge-sustaining cycle and the life grows to match.
#[test]
fn the_throughput_convention_counts_what_it_says() {
    let d = held_design();
    let pt = &d.powertrain;
    let c = wltc3b();
    let mut both = d.base;
    both.alpha_g_per_ah = 0.0;
    let mut drawn = both;
    drawn.throughput_directions = 1.0;
    let (t2, e2) = cpu::trace_variant(pt, &both, &c);
    let (t1, e1) = cpu::trace_variant(pt, &drawn, &c);
    let n_p = both.n_parallel;
    let (mut all, mut out, mut eff_all, mut eff_out) = (0.0, 0.0, 0.0, 0.0);
    for (s, r) in t2.iter().zip(&t1) {
        assert_eq!(
            s.choice.index, r.choice.index,
            "the same decisions without an aging price"
        );
        let ah = s.choice.i_a.abs() / n_p * s.input.dt_s / 3600.0;
        all += ah;
        eff_all += s.choice.sigma * ah;
        if s.choice.i_a > 0.0 {
            out += ah;
            eff_out += s.choice.sigma * ah;
        }
    }
    let rel = |a: f64, b: f64| (a - b).abs() <= 1e-9 * b.abs().max(1e-12);
    assert!(rel(e2.acc.ah_cell, all), "{} vs {all}", e2.acc.ah_cell);
    assert!(rel(e1.acc.ah_cell, out), "{} vs {out}", e1.acc.ah_cell);
    assert!(rel(e2.acc.ah_eff_cell, eff_all) && rel(e1.acc.ah_eff_cell, eff_out));
    // Charge-sustaining over the cycle: the charge drawn is about half of all that moved.
    let share = out / all;
    assert!((0.45..0.6).contains(&share), "drawn share {share}");
    let o2 = hevsweep::results::outcome(0, "both", &c.name, c.distance_m(), pt, &both, &e2);
    let o1 = hevsweep::results::outcome(0, "drawn", &c.name, c.distance_m(), pt, &drawn, &e1);
    assert!(rel(
        o1.cycles_to_eol * e1.acc.ah_eff_cell,
        o2.cycles_to_eol * e2.acc.ah_eff_cell
    ));
    assert!(o1.cycles_to_eol > 1.6 * o2.cycles_to_eol);
    // Other values are refused, naming the key.
    let mut bad = both;
    bad.throughput_directions = 1.5;
    let e = bad.validate().unwrap_err();
    assert!(e.contains("aging.throughput_directions"), "{e}");
}

/// The pack's temperature on a WLTC as an engineer reads it (docs/MODEL.md "Pack temperature"):
/// from -5 °C the loop heats at full power until the band's bottom and then holds the pack there,
/// switching as the air cools it; in 40 °C it cools to the band's top and holds it. The loop's draw is the column's energy.
#[test]
fn the_loop_brings_the_pack_into_its_band_and_holds_it() {
    let d = held_design();
    for (ambient_c, heating) in [(-5.0, true), (40.0, false)] {
        let p = params_with(
            &d.base,
            &[
                ("thermal.lumped", 1.0),
                ("climate.drive_ambient_c", ambient_c),
            ],
        );
        let (rows, end) = trace(&p, &wltc3b());
        let t_c = |s: &hevsweep::cpu::TraceStep| s.after.cell_temp_k - 273.15;
        assert!(
            (rows[0].before.cell_temp_k - p.ambient_k).abs() < 1e-12,
            "starts at the air's"
        );
        let edge = if heating { p.band_low_k } else { p.band_high_k };
        let entered = rows
            .iter()
            .position(|s| {
                if heating {
                    s.after.cell_temp_k >= edge
                } else {
                    s.after.cell_temp_k <= edge
                }
            })
            .expect("the loop reaches its band within the cycle");
        let mut loop_j = 0.0;
        for (k, s) in rows.iter().enumerate() {
            let outside = if heating {
                s.before.cell_temp_k < p.band_low_k
            } else {
                s.before.cell_temp_k > p.band_high_k
            };
            // Until the band it runs every step; then it only tops the pack up at the band's edge.
            assert!(
                outside || k > entered,
                "step {k}: the loop stopped outside its band"
            );
            let draw = if outside {
                p.loop_heat_w
                    / if heating {
                        p.heating_cop
                    } else {
                        p.cooling_cop
                    }
            } else {
                0.0
            };
            loop_j += draw * s.input.dt_s;
            if k < entered {
                // Outside the band the loop's heat dominates: the pack moves towards the band.
                let dt = s.after.cell_temp_k - s.before.cell_temp_k;
                assert!(if heating { dt > 0.0 } else { dt < 0.0 }, "step {k}: {dt}");
            } else if k > entered {
                // Once in, it stays within 0.05 K of the band (one step's drift).
                assert!(
                    s.after.cell_temp_k > p.band_low_k - 0.05
                        && s.after.cell_temp_k < p.band_high_k + 0.05,
                    "step {k}: {} °C",
                    t_c(s)
                );
            }
        }
        // Heating 20 K of a 1440-cell pack (1.44e5 J/K) at 2 kW, less about 90 W to the air,
        // takes C dT / Q = 1.44e5 x 20 / 1910 = 1508 s (the cells' own heat shortens it);
        // cooling 5 K against the cells' heat about 1.44e5 x 5 / 2000 = 360 s and more.
        let (lo, hi) = if heating { (1300, 1510) } else { (360, 700) };
        assert!((lo..=hi).contains(&entered), "entered at {entered}");
        assert!(
            (end.acc.loop_j - loop_j).abs() < 1e-6 * loop_j,
            "{} vs {loop_j}",
            end.acc.loop_j
        );
    }
}

/// The cell's dynamic states in the step (docs/MODEL.md (4.27) to (4.30)), on a cell table with
/// an RC branch and hysteresis: each step's states follow (4.27) and (4.28) from the last at the
/// step's current, by hand; the step's effective open-circuit voltage is the OCV shifted by
/// M h - mean v_rc; after a discharge the RC voltage is positive and the hysteresis state
/// negative, after charging (regeneration) the other way; the same table with zero dynamics is
/// the one-state cell to the bit.
#[test]
fn the_cells_dynamic_states_follow_the_current() {
    let dir = tempfile::tempdir().unwrap();
    let d = design_with_dynamics(dir.path(), 0.015, 60.0, 0.018, 5.0);
    assert!(d.powertrain.cell().has_dynamics());
    let p = d.base;
    let cycle = wltc_cut(600, "wltc600");
    let (rows, end) = cpu::trace_variant(&d.powertrain, &p, &cycle);
    let cell = d.powertrain.cell();
    let (mut saw_dis, mut saw_chg) = (false, false);
    for (k, s) in rows.iter().enumerate() {
        let dt = s.input.dt_s;
        let i_cell = s.choice.i_a / p.n_parallel;
        let soc0 = s.before.soc;
        // By hand: tau 60 s, decay e^(-dt/60); gamma 5 /Ah over |I| dt / 3600.
        let decay = (-dt / 60.0).exp();
        let v_rc = decay * s.before.v_rc_v + (1.0 - decay) * 0.015 * i_cell;
        assert!(
            (s.after.v_rc_v - v_rc).abs() < 1e-12,
            "step {k}: v_rc {} vs {v_rc}",
            s.after.v_rc_v
        );
        let h = if i_cell == 0.0 {
            s.before.hyst
        } else {
            let kk = (-5.0 * i_cell.abs() * dt / 3600.0).exp();
            kk * s.before.hyst + (1.0 - kk) * if i_cell < 0.0 { 1.0 } else { -1.0 }
        };
        assert!(
            (s.after.hyst - h).abs() < 1e-12,
            "step {k}: h {} vs {h}",
            s.after.hyst
        );
        assert!((-1.0..=1.0).contains(&s.after.hyst));
        // The step's effective OCV (what P_i = Voc_p I uses): n_s (OCV + M h0 - mean v_rc0).
        let mean = 60.0 / dt * (1.0 - decay);
        let ocv = lerp(cell.ocv_v().x(), cell.ocv_v().y(), soc0);
        let voc = p.n_series * (ocv + 0.018 * s.before.hyst - mean * s.before.v_rc_v);
        if s.choice.i_a != 0.0 {
            let got = s.choice.p_i_w / s.choice.i_a;
            assert!(
                (got - voc).abs() < 1e-9 * voc,
                "step {k}: Voc {got} vs {voc}"
            );
        }
        saw_dis |= s.after.v_rc_v > 0.0 && s.after.hyst < 0.0;
        saw_chg |= s.after.v_rc_v < 0.0 && s.after.hyst > s.before.hyst;
    }
    assert!(saw_dis && saw_chg, "discharge and regeneration both seen");
    assert_eq!(end.state.v_rc_v, rows.last().unwrap().after.v_rc_v);
    // Zero dynamics: the shipped one-state cell's run, bit for bit.
    let zero = design_with_dynamics(dir.path(), 0.0, 1.0, 0.0, 0.0);
    assert!(!zero.powertrain.cell().has_dynamics());
    let a = cpu::run_batch(&zero.powertrain, &[zero.base], &cycle);
    let b = cpu::run_batch(&held_design().powertrain, &[zero.base], &cycle);
    assert_eq!(a[0].acc, b[0].acc);
}

/// The shipped cell's resistances follow the pack's temperature (docs/MODEL.md (4.31)): the same
/// pure-electric drive at 50 km/h (same power at the terminals) loses in the cells f(T) =
/// exp(E_a / R (1/T - 1/298.15)) times what it loses at 25 °C and a little more (the factor
/// scales R0 and R1 alike; the current that delivers the power moves with the loss), more when
/// colder, less when warmer.
#[test]
fn a_colder_pack_loses_more_in_its_cells() {
    let d = base_design();
    let cell = d.powertrain.cell();
    assert!(cell.has_arrhenius());
    let e_k = cell.r_arrhenius_k().y()[0];
    let cycle = constant(50.0 / 3.6, 300);
    let loss_at = |t_c: f64| -> f64 {
        let p = params_with(
            &d.base,
            &[
                ("thermal.lumped", 0.0),
                ("battery.cell_temp_c", t_c),
                ("ecms.s", 0.1),
                ("ecms.s_floor", 0.1),
            ],
        );
        let (rows, _) = cpu::trace_variant(&d.powertrain, &p, &cycle);
        assert!(
            rows.iter().all(|r| r.choice.gear == 0),
            "pure electric at {t_c} °C"
        );
        rows.iter().map(|r| r.choice.e_batt_loss_j).sum()
    };
    let base = loss_at(25.0);
    assert!(base > 0.0);
    for t_c in [10.0, 40.0] {
        let f = (e_k * (1.0 / (t_c + 273.15) - 1.0 / 298.15)).exp();
        let ratio = loss_at(t_c) / base;
        // The current to deliver the power grows with the loss: the ratio is a little beyond
        // f, on the side away from 1.
        let (lo, hi) = if f > 1.0 {
            (f, 1.05 * f)
        } else {
            (0.95 * f, f)
        };
        assert!(
            (lo..=hi).contains(&ratio),
            "{t_c} °C: loss x {ratio}, factor {f}"
        );
    }
    assert!(loss_at(10.0) > base && loss_at(40.0) < base);
}
