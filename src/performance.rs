//! Performance figures of a variant (docs/MODEL.md "Performance", (P.1) to (P.5)): the pack's
//! discharge power, 0 to 100 km/h, the electric top speed and the steepest grade the car starts
//! on. They come from the maps and limits the step model uses (the engine's full-load curve, the
//! machine's torque curve and efficiency map, the pack's branches and its current and voltage
//! limits, the road load and apparent masses of (4.11) to (4.14)), computed once per variant in
//! f64 on the host, so a row has the same figures on either path.
//!
//! Stated limits: full load of the engine and the machine at once; ideal shifts (the gear of the
//! largest wheel force at each speed, no shift time, no torque build-up); the engine launches
//! through a slipping clutch at idle in first gear, as the step model does; each axle's force
//! limited by the tyre-road friction `performance.tyre_friction` times its static share of the
//! weight (`performance.front_load_share`; no load transfer); the pack at `performance.soc`; the
//! auxiliaries drawing their power throughout.

use serde::Serialize;

use crate::ecms::VariantConsts;
use crate::model::{battery, engine, vehicle, Powertrain};
use crate::params::Params;

/// The integration step of 0 to 100 km/h (s; classical Runge-Kutta, fourth order).
pub const DT_S: f64 = 0.05;
/// The longest 0 to 100 km/h integrated (s): a car slower than that reports +inf.
pub const T_MAX_S: f64 = 60.0;
/// 100 km/h in m/s.
pub const V_100_MPS: f64 = 100.0 / 3.6;

/// The figures of one variant (results.csv columns of the same names).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Performance {
    /// 0 to 100 km/h on the flat (s); +inf when the car does not reach it within `T_MAX_S`.
    pub t_0_100_s: f64,
    /// The highest speed the machine alone holds on the flat (km/h).
    pub ev_top_speed_kmh: f64,
    /// The steepest grade the car starts on from standstill (%, 100 tan theta).
    pub max_launch_grade_pct: f64,
    /// The discharge power the pack gives at `battery.soc_min` within the cell voltage window and
    /// the current limits (kW, at its terminals).
    pub pack_power_kw_at_soc_min: f64,
}

/// (P.1) The largest terminal power (W) the pack gives at `soc`: the maximum of U(I) I over the
/// discharge branch's segments (U = E_s - G_s I on segment s), for 0 <= I <= the discharge
/// limit and U >= n_s v_min. P is concave on each segment, so its maximum there is at E / (2 G)
/// clamped to the segment's allowed currents.
pub fn pack_power_w(pt: &Powertrain, p: &Params, soc: f64) -> f64 {
    let (_, dis, _) = battery::pack_branches(&pt.cell, soc, p.n_series, p.n_parallel);
    let i_max = p.pack_discharge_limit_a();
    let u_min = p.n_series * p.cell_v_min;
    let mut best: f64 = 0.0;
    for s in 0..=dis.n_knots {
        let lo = if s == 0 { 0.0 } else { dis.i_knot_a[s - 1] };
        let hi = if s == dis.n_knots {
            f64::INFINITY
        } else {
            dis.i_knot_a[s]
        };
        let (e, g) = (dis.e_v[s], dis.g_ohm[s]);
        // The voltage floor: E - G I >= u_min.
        let i_volt = if g > 0.0 {
            (e - u_min) / g
        } else {
            f64::INFINITY
        };
        let top = hi.min(i_max).min(i_volt);
        if top < lo {
            continue;
        }
        let i_peak = if g > 0.0 { e / (2.0 * g) } else { top };
        let i = i_peak.clamp(lo, top);
        best = best.max((e - g * i) * i);
    }
    best
}

/// The operating conditions the figures share.
struct Vehicle<'a> {
    pt: &'a Powertrain,
    p: &'a Params,
    /// Test mass, F0 at it and the apparent mass with the engine decoupled, as the step model
    /// has them (4.11a, 4.13, 4.13b).
    mass_kg: f64,
    f0_n: f64,
    m_app_ev_kg: f64,
    /// The machine's electric power available for traction (W): the pack's at `performance.soc`
    /// less the auxiliaries' (4.23).
    p_mg_max_w: f64,
}

impl Vehicle<'_> {
    fn new<'a>(pt: &'a Powertrain, p: &'a Params) -> Vehicle<'a> {
        let p_aux = battery::terminal_power_w(0.0, p.aux_power_w, p.dcdc_efficiency);
        let vc = VariantConsts::new(p, 0.0);
        Vehicle {
            pt,
            p,
            mass_kg: vc.mass_kg,
            f0_n: vc.f0_n,
            m_app_ev_kg: vc.m_app_ev_kg,
            p_mg_max_w: (pack_power_w(pt, p, p.perf_soc) - p_aux).max(0.0),
        }
    }

    /// The coast-down force at speed v on the flat (4.11; 0 at standstill).
    fn road_n(&self, v: f64) -> f64 {
        let p = self.p;
        vehicle::road_load_n(
            self.f0_n,
            p.f1_n_per_mps,
            p.f2_n_per_mps2,
            self.mass_kg,
            p.gravity_mps2,
            v,
            0.0,
        )
    }

    /// The largest wheel force of the machine at speed v (N, >= 0): its torque curve, its top
    /// speed and the electric power it may draw (4.18, 4.21 with the map's efficiency), through
    /// the rear reduction.
    fn rear_force_n(&self, v: f64) -> f64 {
        let p = self.p;
        let w = vehicle::wheel_speed_rad_s(v, p.wheel_radius_m) * p.rear_final_drive;
        if w > p.mg_max_speed_rad_s {
            return 0.0;
        }
        let m = &self.pt.machine;
        let t_max = m.torque_curve.eval(w).max(0.0);
        let power = |t: f64| {
            crate::model::machine::electric_power_w(t, w, m.efficiency_at(t, w), p.mg_drag_w(w))
        };
        let limit = self.p_mg_max_w;
        let t = if w <= 0.0 || power(t_max) <= limit {
            t_max
        } else {
            // The torque whose electric power is the limit (P grows with T): regula falsi with
            // the Illinois halving, kept on the side within the limit, to 1e-9 of the power.
            let (mut lo, mut flo) = (0.0, power(0.0) - limit);
            let (mut hi, mut fhi) = (t_max, power(t_max) - limit);
            if flo >= 0.0 {
                return 0.0;
            }
            let mut side = 0;
            for _ in 0..40 {
                let t = (lo * fhi - hi * flo) / (fhi - flo);
                let ft = power(t) - limit;
                if ft <= 0.0 {
                    (lo, flo) = (t, ft);
                    if side == -1 {
                        fhi *= 0.5;
                    }
                    side = -1;
                } else {
                    (hi, fhi) = (t, ft);
                    if side == 1 {
                        flo *= 0.5;
                    }
                    side = 1;
                }
                if ft.abs() <= 1e-9 * limit || hi - lo <= 1e-9 * t_max {
                    break;
                }
            }
            lo
        };
        vehicle::wheel_side_torque_nm(t, p.rear_final_drive, p.rear_efficiency) / p.wheel_radius_m
    }

    /// The engine's largest wheel force at speed v in gear k (0-based) and that gear's apparent
    /// mass (4.8, 4.13, full load of 4.17, clutch slip at idle in first gear); None when the
    /// engine cannot run in that gear at v.
    fn front_force_n(&self, v: f64, k: usize) -> Option<(f64, f64)> {
        let p = self.p;
        let ratio = self.pt.gear_ratios[k] * p.front_final_drive;
        let w_kin = vehicle::wheel_speed_rad_s(v, p.wheel_radius_m) * ratio;
        let w = engine::operating_speed_rad_s(
            w_kin,
            p.idle_speed_rad_s,
            p.engine_max_speed_rad_s,
            k == 0,
        )?;
        let t = self.pt.engine.full_load.eval(w).max(0.0);
        let f = vehicle::wheel_side_torque_nm(t, ratio, p.front_efficiency) / p.wheel_radius_m;
        let m_app = self.m_app_ev_kg
            + vehicle::reflected_mass_kg(p.engine_inertia_kgm2, ratio, p.wheel_radius_m);
        Some((f, m_app))
    }

    /// Each axle's friction limit (N) on a slope of angle theta: mu times its share of m g cos.
    fn grip_n(&self, theta: f64) -> (f64, f64) {
        let p = self.p;
        let n = self.mass_kg * p.gravity_mps2 * theta.cos() * p.perf_tyre_friction;
        (
            n * p.perf_front_load_share,
            n * (1.0 - p.perf_front_load_share),
        )
    }

    /// (P.2) The largest acceleration at speed v on the flat over the gears (ideal shifts), the
    /// front and rear wheel forces each within their grip.
    fn acceleration(&self, v: f64) -> f64 {
        let (grip_f, grip_r) = self.grip_n(0.0);
        let rear = self.rear_force_n(v).min(grip_r);
        let road = self.road_n(v);
        let mut best = (rear - road) / self.m_app_ev_kg;
        for k in 0..self.pt.gear_ratios.len() {
            if let Some((f, m_app)) = self.front_force_n(v, k) {
                best = best.max((f.min(grip_f) + rear - road) / m_app);
            }
        }
        best
    }

    /// The largest wheel force at standstill on a slope of angle theta (the front's over the
    /// gears the engine can launch in), each axle within its grip there.
    fn launch_force_n(&self, theta: f64) -> f64 {
        let (grip_f, grip_r) = self.grip_n(theta);
        let front = (0..self.pt.gear_ratios.len())
            .filter_map(|k| self.front_force_n(0.0, k))
            .map(|(f, _)| f)
            .fold(0.0, f64::max);
        front.min(grip_f) + self.rear_force_n(0.0).min(grip_r)
    }
}

/// The performance figures of variant `p` (docs/MODEL.md (P.1) to (P.5)). The last few are
/// kept per thread, keyed by the variant without the parameters the figures do not read (the
/// energy manager's, the aging law's): in a grid sweep the variants that differ only there
/// follow each other.
pub fn performance(pt: &Powertrain, p: &Params) -> Performance {
    let key = Params {
        s: 0.0,
        alpha_g_per_ah: 0.0,
        kp: 0.0,
        soc_ref_start: 0.0,
        soc_ref_end: 0.0,
        s_floor: 0.0,
        soc_initial: 0.0,
        c_nom: 0.0,
        t_nom_k: 0.0,
        eol_loss_pct: 0.0,
        cell_temp_k: 0.0,
        ..*p
    };
    KEPT.with_borrow_mut(|kept| {
        // A new design (another powertrain) forgets the figures of the last one.
        if kept.as_ref().is_none_or(|(q, _)| q != pt) {
            *kept = Some((pt.clone(), Vec::new()));
        }
        let (_, list) = kept.as_mut().expect("set above");
        if let Some(&(_, perf)) = list.iter().find(|(k, _)| *k == key) {
            return perf;
        }
        let perf = compute(pt, p);
        list.insert(0, (key, perf));
        list.truncate(KEPT_ENTRIES);
        perf
    })
}

/// What `performance` keeps per thread: the powertrain of the last call and its last figures.
type Kept = (Powertrain, Vec<(Params, Performance)>);

/// How many results `performance` keeps per thread.
const KEPT_ENTRIES: usize = 8;

thread_local! {
    /// The powertrain of the last call on this thread and its last figures, newest first (the
    /// key of `performance`, the figures).
    static KEPT: std::cell::RefCell<Option<Kept>> = const { std::cell::RefCell::new(None) };
}

fn compute(pt: &Powertrain, p: &Params) -> Performance {
    let car = Vehicle::new(pt, p);
    Performance {
        t_0_100_s: t_0_100_s(&car),
        ev_top_speed_kmh: ev_top_speed_mps(&car) * 3.6,
        max_launch_grade_pct: launch_grade_pct(&car),
        pack_power_kw_at_soc_min: pack_power_w(pt, p, p.soc_min) / 1000.0,
    }
}

/// (P.3) 0 to 100 km/h: dv/dt = a(v) of (P.2) integrated by the classical Runge-Kutta rule in
/// steps of `DT_S`; the crossing of 100 km/h interpolated linearly within its step.
fn t_0_100_s(car: &Vehicle) -> f64 {
    let (mut t, mut v) = (0.0, 0.0);
    let a = |v: f64| car.acceleration(v.max(0.0));
    while t < T_MAX_S {
        let k1 = a(v);
        if k1 <= 0.0 {
            return f64::INFINITY;
        }
        let k2 = a(v + 0.5 * DT_S * k1);
        let k3 = a(v + 0.5 * DT_S * k2);
        let k4 = a(v + DT_S * k3);
        let v1 = v + DT_S / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4);
        if v1 <= v {
            return f64::INFINITY;
        }
        if v1 >= V_100_MPS {
            return t + DT_S * (V_100_MPS - v) / (v1 - v);
        }
        t += DT_S;
        v = v1;
    }
    f64::INFINITY
}

/// (P.4) The electric top speed: the first speed from standstill at which the machine's largest
/// wheel force (at the pack's power at `performance.soc`) no longer exceeds the coast-down force,
/// found on a 5 km/h scan and refined by bisection to 1e-6 m/s; the machine's own top speed at
/// most.
fn ev_top_speed_mps(car: &Vehicle) -> f64 {
    let p = car.p;
    let v_max = p.mg_max_speed_rad_s / p.rear_final_drive * p.wheel_radius_m;
    let surplus = |v: f64| car.rear_force_n(v) - car.road_n(v);
    let step = 5.0 / 3.6;
    let mut v = step;
    if surplus(v) <= 0.0 {
        return 0.0;
    }
    while v + step < v_max && surplus(v + step) > 0.0 {
        v += step;
    }
    let (mut lo, mut hi) = (v, (v + step).min(v_max));
    if surplus(hi) > 0.0 {
        return hi;
    }
    while hi - lo > 1e-6 {
        let mid = 0.5 * (lo + hi);
        if surplus(mid) > 0.0 {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    lo
}

/// (P.5) The steepest launch grade: the angle theta at which the standstill wheel force (full
/// load, each axle within mu times its share of m g cos theta) equals the grade force
/// m g sin theta (the coast-down part is 0 at standstill, (4.11)), by bisection; 100 tan theta.
fn launch_grade_pct(car: &Vehicle) -> f64 {
    let mg = car.mass_kg * car.p.gravity_mps2;
    let surplus = |theta: f64| car.launch_force_n(theta) - mg * theta.sin();
    let (mut lo, mut hi) = (0.0, std::f64::consts::FRAC_PI_2 * 0.999);
    if surplus(lo) <= 0.0 {
        return 0.0;
    }
    if surplus(hi) > 0.0 {
        return 100.0 * hi.tan();
    }
    for _ in 0..50 {
        let mid = 0.5 * (lo + hi);
        if surplus(mid) > 0.0 {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    100.0 * lo.tan()
}
