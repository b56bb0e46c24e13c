// The equivalent-circuit pack: the twins of src/model/battery.rs (MODEL.md "Battery";
// 4.23 to 4.26).

// Voc_p = n_s Voc.
fn pack_voc_v(n_s: f32, cell_voc_v: f32) -> f32 {
    return n_s * cell_voc_v;
}

// R_p = (n_s / n_p) R.
fn pack_resistance_ohm(n_s: f32, n_p: f32, cell_r_ohm: f32) -> f32 {
    return n_s / n_p * cell_r_ohm;
}

// (4.23): P_batt = P_mg + P_aux / eta_dcdc.
fn terminal_power_w(p_mg_w: f32, p_aux_w: f32, dcdc_efficiency: f32) -> f32 {
    return p_mg_w + p_aux_w / dcdc_efficiency;
}

// (4.24) in the rationalised form I = 2 P / (Voc + sqrt(Voc^2 - 4 R P)), which does not cancel
// when P is small; none when Voc^2 < 4 R P.
fn current_a(voc_v: f32, r_ohm: f32, p_w: f32) -> MaybeF32 {
    let disc = voc_v * voc_v - 4.0 * r_ohm * p_w;
    if disc < 0.0 {
        return MaybeF32(false, 0.0);
    }
    return MaybeF32(true, 2.0 * p_w / (voc_v + sqrt(disc)));
}

// MAX_CELL_CURRENTS and MAX_BRANCH_SEGMENTS: shared/records.wgsl.
// #include "shared/records.wgsl"

// battery::Branch without i_knot_a (segments are found by power here): one side of the pack at one
// SoC as lines U = E_s - G_s I, one per segment of the current axis (below the first column,
// between columns, above the last); p_knot_w[k] = |P| at column k.
struct Branch {
    n_knots: u32,
    p_knot_w: array<f32, MAX_CELL_CURRENTS>,
    e_v: array<f32, MAX_BRANCH_SEGMENTS>,
    g_ohm: array<f32, MAX_BRANCH_SEGMENTS>,
}

// (4.24) over current. battery::pack_branch with battery::branch inlined: the columns of the cell table (header.cell_r)
// at the SoC segment `ss`, scaled to the pack (I_p = n_p I, R_p = (n_s / n_p) R), as lines: drops
// D_k = R_k I_k; between I_(k-1) and I_k, G = (D_k - D_(k-1)) / (I_k - I_(k-1)) and
// E = Voc -+ (D_(k-1) - G I_(k-1)); below the first and above the last column E = Voc, G = R_0 or
// R_(n-1); |P_k| = I_k (Voc -+ D_k) (minus discharging, plus charging).
fn pack_branch(voc_p: f32, r_off: u32, ss: Segment, n_s: f32, n_p: f32, charge: bool, r_scale: f32, extra_ohm: f32) -> Branch {
    let cr = header.cell_r;
    let n_soc = header.ocv_v.n;
    let n = cr.n_current;
    let side = select(1.0, -1.0, charge);
    var b: Branch;
    b.n_knots = n;
    var i0 = 0.0;
    var d0 = 0.0;
    for (var k = 0u; k < n; k++) {
        let r0 = tables[r_off + k * n_soc + ss.i];
        let r1 = tables[r_off + k * n_soc + ss.i + 1u];
        let r = pack_resistance_ohm(n_s, n_p, (r0 + ss.t * (r1 - r0)) * r_scale + extra_ohm);
        let i = n_p * tables[cr.current_off + k];
        let d = r * i;
        b.p_knot_w[k] = i * (voc_p - side * d);
        if k == 0u {
            b.e_v[0] = voc_p;
            b.g_ohm[0] = r;
        } else {
            let g = (d - d0) / (i - i0);
            b.g_ohm[k] = g;
            b.e_v[k] = voc_p - side * (d0 - g * i0);
        }
        b.e_v[k + 1u] = voc_p;
        b.g_ohm[k + 1u] = r;
        i0 = i;
        d0 = d;
    }
    return b;
}

// Branch::segment_of_power: the number of knots with p_knot_w[k] <= p_abs_w.
fn segment_of_power(b: Branch, p_abs_w: f32) -> u32 {
    var s = 0u;
    loop {
        if s >= b.n_knots || b.p_knot_w[s] > p_abs_w {
            break;
        }
        s += 1u;
    }
    return s;
}

// battery::branch_voltage_v: U = E_s - G_s I on segment s.
fn branch_voltage_v(b: Branch, s: u32, i_a: f32) -> f32 {
    return b.e_v[s] - b.g_ohm[s] * i_a;
}

// battery::branch_resistance_ohm: (Voc - U) / I = G_s + (Voc - E_s) / I, G_s on the first and last
// segments.
fn branch_resistance_ohm(b: Branch, voc_p: f32, s: u32, i_a: f32) -> f32 {
    if s == 0u || s == b.n_knots {
        return b.g_ohm[s];
    }
    return b.g_ohm[s] + (voc_p - b.e_v[s]) / i_a;
}

// (4.25): SoC - I dt / (3600 Q_p), the SoC in fixed point (the change is f32, its sum exact).
fn soc_after(soc: Fixed, i_a: f32, dt_s: f32, q_pack_ah: f32) -> Fixed {
    return fixed_add(soc, fixed_from_f32(-(i_a * dt_s / (3600.0 * q_pack_ah))));
}

// (4.26): P_i = Voc_p I.
fn internal_power_w(voc_v: f32, i_a: f32) -> f32 {
    return voc_v * i_a;
}

// The SoC window rule: inside [min, max], or moving back towards it (exact comparisons of fixed
// point values).
fn soc_allowed(soc: Fixed, soc_next: Fixed, soc_min: Fixed, soc_max: Fixed) -> bool {
    return (fixed_ge(soc_next, soc_min) || fixed_ge(soc_next, soc))
        && (fixed_ge(soc_max, soc_next) || fixed_ge(soc, soc_next));
}

// maps::CellTable::dynamics_at_temp at the SoC segment ss over a step of dt with the cell at
// temp_k (MODEL.md 4.27, 4.30, 4.31): the RC branch's decay e^(-dt/tau) and step mean
// tau/dt (1 - e^(-dt/tau)) (by its series below dt/tau = 1/64, where 1 - e^(-x) would lose the
// digits), R1 at the temperature, the resistances' factor, M and gamma.
// maps::CELL_TABLE_TEMP_K: the temperature the cell table's resistances hold at (K, 4.31).
const CELL_TABLE_TEMP_K: f32 = 298.15;

struct Dynamics {
    decay: f32,
    mean: f32,
    r1_ohm: f32,
    r_scale: f32,
    hyst_v: f32,
    hyst_rate_per_ah: f32,
}

fn cell_curve_at(off: u32, ss: Segment) -> f32 {
    let y0 = tables[off + ss.i];
    let y1 = tables[off + ss.i + 1u];
    return y0 + ss.t * (y1 - y0);
}

fn dynamics_at(ss: Segment, dt_s: f32, temp_k: f32) -> Dynamics {
    let cr = header.cell_r;
    let x = dt_s / cell_curve_at(cr.rc_tau_off, ss);
    var mean = 1.0 - x / 2.0 + x * x / 6.0 - x * x * x / 24.0;
    let decay = exp(-x);
    if x > 0.015625 {
        mean = (1.0 - decay) / x;
    }
    // (4.31), 1 / T - 1 / T_ref as (T_ref - T) / (T T_ref): no cancellation of two near
    // reciprocals in f32.
    let e_k = cell_curve_at(cr.r_arrhenius_off, ss);
    var r_scale = 1.0;
    if e_k != 0.0 {
        r_scale = exp(e_k * (CELL_TABLE_TEMP_K - temp_k) / (temp_k * CELL_TABLE_TEMP_K));
    }
    return Dynamics(
        decay,
        mean,
        cell_curve_at(cr.rc_r_off, ss) * r_scale,
        r_scale,
        cell_curve_at(cr.hyst_v_off, ss),
        cell_curve_at(cr.hyst_rate_off, ss),
    );
}
