//! The equivalent-circuit pack (MODEL.md "Battery"; excerpt 4.23 to 4.26).

use crate::maps::{CellTable, MAX_CELL_CURRENTS};

/// Pack open-circuit voltage and resistance from cell values: Voc_p = n_s Voc, R_p = (n_s/n_p) R.
pub fn pack_voc_v(n_s: f64, cell_voc_v: f64) -> f64 {
    n_s * cell_voc_v
}

pub fn pack_resistance_ohm(n_s: f64, n_p: f64, cell_r_ohm: f64) -> f64 {
    n_s / n_p * cell_r_ohm
}

/// Battery terminal power (4.23, with the DC/DC efficiency as MODEL.md states):
/// P_batt = P_mg + P_aux / eta_dcdc.
pub fn terminal_power_w(p_mg_w: f64, p_aux_w: f64, dcdc_efficiency: f64) -> f64 {
    p_mg_w + p_aux_w / dcdc_efficiency
}

/// Pack current (A, > 0 discharges) for terminal power P (4.24), or None when
/// Voc^2 < 4 R P (the pack cannot deliver that power).
/// I = (Voc - sqrt(Voc^2 - 4 R P)) / (2 R), computed in the equivalent form
/// I = 2 P / (Voc + sqrt(Voc^2 - 4 R P)), which does not cancel when P is small (f32 kernels).
pub fn current_a(voc_v: f64, r_ohm: f64, p_w: f64) -> Option<f64> {
    let disc = voc_v * voc_v - 4.0 * r_ohm * p_w;
    if disc < 0.0 {
        None
    } else {
        Some(2.0 * p_w / (voc_v + disc.sqrt()))
    }
}

pub use crate::records::MAX_BRANCH_SEGMENTS;

/// One side (charge or discharge) of the pack at one SoC, as the straight lines of its voltage
/// drop over current (MODEL.md "Battery", 4.24 with a current-dependent resistance).
///
/// The table gives each current column k a resistance R_k at this SoC; the drop R I is linear in
/// |I| between the columns' currents I_k, and R holds at R_0 below I_0 and at R_(n-1) above the
/// last. On segment s the terminal voltage is therefore a line U = E_s - G_s I in the signed
/// current (I > 0 discharges), and the power P = U I is the quadratic of (4.24) with Voc -> E_s
/// and R -> G_s: the current of a power is (4.24) on the segment holding |P|. `p_knot_w[k]` is
/// |P| at the column current I_k; a power of magnitude p lies on segment s = the number of knots
/// with `p_knot_w[k] <= p`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Branch {
    pub n_knots: usize,
    /// The column currents I_k (A); not in the WGSL twin, which finds segments by power only.
    pub i_knot_a: [f64; MAX_CELL_CURRENTS],
    pub p_knot_w: [f64; MAX_CELL_CURRENTS],
    pub e_v: [f64; MAX_BRANCH_SEGMENTS],
    pub g_ohm: [f64; MAX_BRANCH_SEGMENTS],
}

/// The [`Branch`] of a pack of open-circuit voltage `voc_p` (V) whose column currents are
/// `i_knot_a` (pack A, strictly increasing) with resistances `r_knot_ohm` (pack Ω); `charge`
/// picks the side (the drop adds to Voc while charging). Drops D_k = R_k I_k; on the segment
/// between I_(k-1) and I_k, G = (D_k - D_(k-1)) / (I_k - I_(k-1)) and
/// E = Voc -+ (D_(k-1) - G I_(k-1)) (minus discharging); below I_0 and above I_(n-1) E = Voc and
/// G = R_0 or R_(n-1). Knot powers |P_k| = I_k (Voc -+ D_k).
pub fn branch(voc_p: f64, i_knot_a: &[f64], r_knot_ohm: &[f64], charge: bool) -> Branch {
    let n = i_knot_a.len();
    let side = if charge { -1.0 } else { 1.0 };
    let mut b = Branch {
        n_knots: n,
        ..Branch::default()
    };
    b.e_v[0] = voc_p;
    b.g_ohm[0] = r_knot_ohm[0];
    for k in 0..n {
        let d = r_knot_ohm[k] * i_knot_a[k];
        b.i_knot_a[k] = i_knot_a[k];
        b.p_knot_w[k] = i_knot_a[k] * (voc_p - side * d);
        if k > 0 {
            let d0 = r_knot_ohm[k - 1] * i_knot_a[k - 1];
            let g = (d - d0) / (i_knot_a[k] - i_knot_a[k - 1]);
            b.g_ohm[k] = g;
            b.e_v[k] = voc_p - side * (d0 - g * i_knot_a[k - 1]);
        }
    }
    b.e_v[n] = voc_p;
    b.g_ohm[n] = r_knot_ohm[n - 1];
    b
}

impl Branch {
    /// The segment of a power of magnitude `p_abs_w` (W).
    pub fn segment_of_power(&self, p_abs_w: f64) -> usize {
        let mut s = 0;
        while s < self.n_knots && self.p_knot_w[s] <= p_abs_w {
            s += 1;
        }
        s
    }

    /// The segment of a current of magnitude `i_abs_a` (A).
    pub fn segment_of_current(&self, i_abs_a: f64) -> usize {
        let mut s = 0;
        while s < self.n_knots && self.i_knot_a[s] <= i_abs_a {
            s += 1;
        }
        s
    }
}

/// The pack current of terminal power `p_w` on branch `b` (4.24 on the segment of |P|): Some(I),
/// or None beyond the segment's maximum power, with the segment either way.
pub fn branch_current_a(b: &Branch, p_w: f64) -> (Option<f64>, usize) {
    let s = b.segment_of_power(p_w.abs());
    (current_a(b.e_v[s], b.g_ohm[s], p_w), s)
}

/// Terminal voltage on segment `s` of `b` at current `i_a`: U = E_s - G_s I.
pub fn branch_voltage_v(b: &Branch, s: usize, i_a: f64) -> f64 {
    b.e_v[s] - b.g_ohm[s] * i_a
}

/// The effective resistance (Voc - U) / I at current `i_a` on segment `s` (the loss is R I^2):
/// G_s + (Voc - E_s) / I, which is G_s on the first and last segments (E = Voc, and I = 0 lies
/// on the first).
pub fn branch_resistance_ohm(b: &Branch, voc_p: f64, s: usize, i_a: f64) -> f64 {
    if s == 0 || s == b.n_knots {
        b.g_ohm[s]
    } else {
        b.g_ohm[s] + (voc_p - b.e_v[s]) / i_a
    }
}

/// The pack at `soc`: its open-circuit voltage Voc_p = n_s Voc and its (discharge, charge)
/// branches ([`pack_branch`]).
pub fn pack_branches(cell: &CellTable, soc: f64, n_s: f64, n_p: f64) -> (f64, Branch, Branch) {
    let (mut dis, mut chg) = (Branch::default(), Branch::default());
    let voc_p = pack_branches_into(cell, soc, n_s, n_p, &mut dis, &mut chg);
    (voc_p, dis, chg)
}

/// [`pack_branches`] written into `dis` and `chg` (a step's constants hold them: no copies),
/// returning Voc_p.
pub fn pack_branches_into(
    cell: &CellTable,
    soc: f64,
    n_s: f64,
    n_p: f64,
    dis: &mut Branch,
    chg: &mut Branch,
) -> f64 {
    let voc_p = pack_voc_v(n_s, cell.ocv_v.eval(soc));
    let (r_ch, r_dis) = cell.resistances_at(soc);
    *dis = pack_branch(cell, voc_p, &r_dis, n_s, n_p, false);
    *chg = pack_branch(cell, voc_p, &r_ch, n_s, n_p, true);
    voc_p
}

/// One branch of the pack of open-circuit voltage `voc_p` from the cell table's column currents
/// and the cell resistances `r_cell_ohm` of those columns, scaled to the pack: I_p = n_p I,
/// R_p = (n_s / n_p) R.
pub fn pack_branch(
    cell: &CellTable,
    voc_p: f64,
    r_cell_ohm: &[f64; MAX_CELL_CURRENTS],
    n_s: f64,
    n_p: f64,
    charge: bool,
) -> Branch {
    let n = cell.current_a.len();
    let mut i_p = [0.0; MAX_CELL_CURRENTS];
    let mut r_p = [0.0; MAX_CELL_CURRENTS];
    for k in 0..n {
        i_p[k] = n_p * cell.current_a[k];
        r_p[k] = pack_resistance_ohm(n_s, n_p, r_cell_ohm[k]);
    }
    branch(voc_p, &i_p[..n], &r_p[..n], charge)
}

/// The dynamic states of one cell: the RC branch's voltage (V, > 0 while discharging) and the
/// hysteresis state h in [-1, 1] (+1 after charging) (MODEL.md 4.27, 4.28).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct CellState {
    pub v_rc_v: f64,
    pub hyst: f64,
}

pub use crate::maps::Dynamics;

/// The shift of the step-mean terminal voltage from the OCV (4.30): M h0 - mean v_rc0, the
/// hysteresis held at its start value over the step.
pub fn dynamic_shift_v(d: &Dynamics, s: &CellState) -> f64 {
    d.hyst_v * s.hyst - d.mean * s.v_rc_v
}

/// The resistance the RC branch adds to the step-mean voltage (4.30): r1 (1 - mean), the mean
/// over the step of the part of v_rc the step's own current builds.
pub fn dynamic_extra_ohm(d: &Dynamics) -> f64 {
    d.r1_ohm * (1.0 - d.mean)
}

/// The step-mean terminal voltage of a cell at `soc` and constant current `i_a` (A, > 0
/// discharges) over a step whose dynamics are `d`, from states `s` (4.30):
/// OCV + shift - (R0(SoC, |I|) + extra) I, R0 the table's (4.24 over current, the branch of the
/// current's sign).
pub fn cell_step_mean_voltage_v(
    cell: &CellTable,
    soc: f64,
    d: &Dynamics,
    s: &CellState,
    i_a: f64,
) -> f64 {
    shifted_cell_voltage_v(
        cell,
        soc,
        dynamic_shift_v(d, s),
        dynamic_extra_ohm(d),
        d.r_scale,
        i_a,
    )
}

/// The instantaneous terminal voltage of a cell at `soc`, current `i_a` and states `s` (4.29):
/// U = OCV(SoC) + M(SoC) h - v_rc - f R0(SoC, |I|) I. `m_v` is M at the SoC, `r_scale` the
/// temperature's factor f of the resistances (4.31; 1 at the table's temperature).
pub fn cell_voltage_v(
    cell: &CellTable,
    soc: f64,
    m_v: f64,
    r_scale: f64,
    s: &CellState,
    i_a: f64,
) -> f64 {
    shifted_cell_voltage_v(cell, soc, m_v * s.hyst - s.v_rc_v, 0.0, r_scale, i_a)
}

/// One cell's terminal voltage at `soc` and current `i_a` (A, > 0 discharges) on the branches
/// of its OCV shifted by `shift_v` and its resistances scaled by `r_scale` and raised by
/// `extra_ohm` ([`pack_branches_dyn_into`] for one cell), on the side of the current's sign.
fn shifted_cell_voltage_v(
    cell: &CellTable,
    soc: f64,
    shift_v: f64,
    extra_ohm: f64,
    r_scale: f64,
    i_a: f64,
) -> f64 {
    let (mut dis, mut chg) = (Branch::default(), Branch::default());
    let r = (r_scale, extra_ohm);
    pack_branches_dyn_into(cell, soc, 1.0, 1.0, shift_v, r, &mut dis, &mut chg);
    let b = if i_a < 0.0 { &chg } else { &dis };
    branch_voltage_v(b, b.segment_of_current(i_a.abs()), i_a)
}

/// The states after a step of `dt_s` at constant current `i_a` (A, > 0 discharges), exact under
/// the zero-order hold: v_rc1 = decay v_rc0 + (1 - decay) r1 I (4.27), and
/// h1 = e^(-gamma |I| dt / 3600) h0 + (1 - e^(-gamma |I| dt / 3600)) (-sign I) (4.28): charge
/// (I < 0) drives h towards +1, discharge towards -1, and I = 0 leaves h.
pub fn cell_state_after(d: &Dynamics, s: &CellState, i_a: f64, dt_s: f64) -> CellState {
    let v_rc_v = d.decay * s.v_rc_v + (1.0 - d.decay) * d.r1_ohm * i_a;
    let hyst = if i_a == 0.0 || d.hyst_rate_per_ah == 0.0 {
        s.hyst
    } else {
        let k = (-d.hyst_rate_per_ah * i_a.abs() * dt_s / 3600.0).exp();
        let target = if i_a < 0.0 { 1.0 } else { -1.0 };
        // A convex combination of h0 and the bound: h stays in [-1, 1].
        (k * s.hyst + (1.0 - k) * target).clamp(-1.0, 1.0)
    };
    CellState { v_rc_v, hyst }
}

/// The pack twin of [`pack_branches_into`] with the dynamics folded in (4.30, 4.31): Voc_p =
/// n_s (OCV + `shift_cell_v`), every column's cell resistance times f plus `extra`, where
/// `(f, extra) = r_cell`, scaled to the pack as there (R_p = n_s / n_p R). Returns Voc_p, the
/// effective open-circuit voltage of the step. With shift 0 and `r_cell` (1, 0) it is
/// [`pack_branches_into`] to the bit.
#[allow(clippy::too_many_arguments)]
pub fn pack_branches_dyn_into(
    cell: &CellTable,
    soc: f64,
    n_s: f64,
    n_p: f64,
    shift_cell_v: f64,
    r_cell: (f64, f64),
    dis: &mut Branch,
    chg: &mut Branch,
) -> f64 {
    let voc_p = pack_voc_v(n_s, cell.ocv_v.eval(soc) + shift_cell_v);
    let (mut r_ch, mut r_dis) = cell.resistances_at(soc);
    let (scale, extra) = r_cell;
    for k in 0..cell.current_a.len() {
        r_ch[k] = r_ch[k] * scale + extra;
        r_dis[k] = r_dis[k] * scale + extra;
    }
    *dis = pack_branch(cell, voc_p, &r_dis, n_s, n_p, false);
    *chg = pack_branch(cell, voc_p, &r_ch, n_s, n_p, true);
    voc_p
}

/// SoC after a step (4.25): SoC - I dt / (3600 Q_p), Q_p in Ah.
pub fn soc_after(soc: f64, i_a: f64, dt_s: f64, q_pack_ah: f64) -> f64 {
    soc - i_a * dt_s / (3600.0 * q_pack_ah)
}

/// Internal (chemical) power (4.26): P_i = Voc_p I.
pub fn internal_power_w(voc_v: f64, i_a: f64) -> f64 {
    voc_v * i_a
}

/// Whether a step's end SoC respects the window [min, max]. A SoC already outside the window may
/// move back towards it (so a pack started below SoC_min can still be charged).
pub fn soc_allowed(soc: f64, soc_next: f64, soc_min: f64, soc_max: f64) -> bool {
    (soc_next >= soc_min || soc_next >= soc) && (soc_next <= soc_max || soc_next <= soc)
}

/// Why a constant-current run of one cell ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StopReason {
    /// The next step's terminal voltage would leave [v_min, v_max].
    VoltageLimit,
    /// The next step would take the SoC past 0 (discharge) or 1 (charge).
    SocEnd,
}

impl StopReason {
    pub fn label(self) -> &'static str {
        match self {
            StopReason::VoltageLimit => "voltage_limit",
            StopReason::SocEnd => "soc_end",
        }
    }
}

/// SoC at which a constant-current run starts: discharging from 0.95, charging from 0.05.
pub const RUN_START_SOC_DISCHARGE: f64 = 0.95;
pub const RUN_START_SOC_CHARGE: f64 = 0.05;

/// A constant-current run of one cell: per step, the SoC at its start, the terminal voltage there
/// under the current, and the Ah moved before it.
#[derive(Clone, Debug, PartialEq)]
pub struct CellRun {
    pub current_a: f64,
    pub soc: Vec<f64>,
    pub voltage_v: Vec<f64>,
    pub ah: Vec<f64>,
    /// Ah moved by the steps taken (the last row's included when the voltage stopped the run).
    pub total_ah: f64,
    pub stop_reason: StopReason,
}

/// One cell of capacity `capacity_ah` at constant current `c_rate` x capacity from rest (v_rc = 0,
/// h = 0), in steps of `dt_s`, at cell temperature `temp_k`, from SoC 0.95 down (or 0.05 up
/// when `charge`): each step's terminal voltage is the instantaneous one at the step's start
/// SoC and states under the current (4.29, 4.31; for a table without dynamics the table's
/// OCV minus its drop, 4.24 over current), the step is taken while that voltage lies in
/// [v_min, v_max], and the SoC (4.25) and the states (4.27, 4.28) follow. The run stops at the
/// first step whose voltage leaves the window or whose end SoC would pass 0 or 1.
#[allow(clippy::too_many_arguments)]
pub fn constant_current_run(
    cell: &CellTable,
    capacity_ah: f64,
    v_min: f64,
    v_max: f64,
    c_rate: f64,
    charge: bool,
    dt_s: f64,
    temp_k: f64,
) -> CellRun {
    let i = if charge { -c_rate } else { c_rate } * capacity_ah;
    let mut soc = if charge {
        RUN_START_SOC_CHARGE
    } else {
        RUN_START_SOC_DISCHARGE
    };
    let mut run = CellRun {
        current_a: i,
        soc: Vec::new(),
        voltage_v: Vec::new(),
        ah: Vec::new(),
        total_ah: 0.0,
        stop_reason: StopReason::SocEnd,
    };
    let mut ah = 0.0;
    let mut state = CellState::default();
    loop {
        let d = cell.dynamics_at_temp(soc, dt_s, temp_k);
        let u = cell_voltage_v(cell, soc, d.hyst_v, d.r_scale, &state, i);
        if !(u >= v_min && u <= v_max) {
            run.stop_reason = StopReason::VoltageLimit;
            break;
        }
        run.soc.push(soc);
        run.voltage_v.push(u);
        run.ah.push(ah);
        let next = soc_after(soc, i, dt_s, capacity_ah);
        if !(0.0..=1.0).contains(&next) {
            run.stop_reason = StopReason::SocEnd;
            break;
        }
        state = cell_state_after(&d, &state, i, dt_s);
        soc = next;
        ah += i.abs() * dt_s / 3600.0;
    }
    run.total_ah = ah;
    run
}

/// Why a current-profile run of one cell ended ([`profile_run`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ProfileStop {
    /// A row's terminal voltage left [v_min, v_max] (that row is not reported).
    VoltageLimit,
    /// The next interval would take the SoC past 0 or 1.
    SocEnd,
    /// The profile ran out.
    End,
}

impl ProfileStop {
    pub fn label(self) -> &'static str {
        match self {
            ProfileStop::VoltageLimit => "voltage_limit",
            ProfileStop::SocEnd => "soc_end",
            ProfileStop::End => "end",
        }
    }
}

/// A current profile through one cell: per row reported, its time, the terminal voltage then
/// and the SoC then.
#[derive(Clone, Debug, PartialEq)]
pub struct ProfileRun {
    pub time_s: Vec<f64>,
    pub voltage_v: Vec<f64>,
    pub soc: Vec<f64>,
    pub stop_reason: ProfileStop,
}

/// One cell of capacity `capacity_ah` through a current profile from rest (v_rc = 0, h = 0, the
/// hysteresis between its branches) at `soc0`: row k's current `i_a[k]` (A, > 0 discharges)
/// is held from `time_s[k]` to `time_s[k + 1]`. Row k's voltage is the terminal voltage at
/// time_k under its own current (4.29, the states carried exactly from row to row by 4.27 and
/// 4.28 with the dynamics at the interval's start SoC, the SoC by 4.25); the last row has no
/// interval, and its voltage is that at its time under the previous row's current (the end of
/// the last interval). The run stops at the first row whose voltage leaves [v_min, v_max]
/// (not reported) or whose interval would take the SoC past 0 or 1. The cell is at `temp_k[k]`
/// (K) at row k: the resistances' factor (4.31) there, and over its interval. `time_s` must
/// increase strictly and hold as many rows as `i_a` and `temp_k`, at least 2.
#[allow(clippy::too_many_arguments)]
pub fn profile_run(
    cell: &CellTable,
    capacity_ah: f64,
    v_min: f64,
    v_max: f64,
    soc0: f64,
    time_s: &[f64],
    i_a: &[f64],
    temp_k: &[f64],
) -> ProfileRun {
    let n = time_s.len().min(i_a.len()).min(temp_k.len());
    let mut run = ProfileRun {
        time_s: Vec::with_capacity(n),
        voltage_v: Vec::with_capacity(n),
        soc: Vec::with_capacity(n),
        stop_reason: ProfileStop::End,
    };
    let (mut soc, mut state) = (soc0, CellState::default());
    for k in 0..n {
        let last = k + 1 == n;
        let i = if last && k > 0 { i_a[k - 1] } else { i_a[k] };
        let d = cell.dynamics_at_temp(soc, 0.0, temp_k[k]);
        let u = cell_voltage_v(cell, soc, d.hyst_v, d.r_scale, &state, i);
        if !(u >= v_min && u <= v_max) {
            run.stop_reason = ProfileStop::VoltageLimit;
            break;
        }
        run.time_s.push(time_s[k]);
        run.voltage_v.push(u);
        run.soc.push(soc);
        if last {
            break;
        }
        let dt = time_s[k + 1] - time_s[k];
        let next = soc_after(soc, i, dt, capacity_ah);
        if !(0.0..=1.0).contains(&next) {
            run.stop_reason = ProfileStop::SocEnd;
            break;
        }
        state = cell_state_after(&cell.dynamics_at_temp(soc, dt, temp_k[k]), &state, i, dt);
        soc = next;
    }
    run
}

/// The cell's open-circuit voltage averaged over its SoC axis (V): the trapezoid rule over the
/// table's points (MODEL.md "What a run reports": pack energy).
pub fn mean_ocv_v(cell: &CellTable) -> f64 {
    let ocv = &cell.ocv_v;
    let mut mean = 0.0;
    for k in 0..ocv.x.len() - 1 {
        mean += 0.5 * (ocv.y[k] + ocv.y[k + 1]) * (ocv.x[k + 1] - ocv.x[k]);
    }
    mean / (ocv.x[ocv.x.len() - 1] - ocv.x[0])
}

/// Pack energy (kWh): n_s n_p Q_cell times the OCV averaged over SoC 0..1 (the energy a full
/// discharge at vanishing current delivers; MODEL.md "What a run reports").
pub fn pack_kwh(cell: &CellTable, n_s: f64, n_p: f64, cell_capacity_ah: f64) -> f64 {
    n_s * n_p * cell_capacity_ah * mean_ocv_v(cell) / 1000.0
}

/// Nominal pack voltage (V): n_s times the cell's open-circuit voltage at SoC 0.5 (the
/// `[sweep.constraints]` pack voltage).
pub fn pack_nominal_voltage_v(cell: &CellTable, n_s: f64) -> f64 {
    pack_voc_v(n_s, cell.ocv_v.eval(0.5))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn current_by_hand() {
        // Voc 400 V, R 0.1 ohm, P 20 kW: disc = 160000 - 8000 = 152000, sqrt = 389.8718,
        // I = (400 - 389.8718) / 0.2 = 50.641 A; check P = Voc I - R I^2.
        let i = current_a(400.0, 0.1, 20000.0).unwrap();
        assert!((i - (400.0 - 152000f64.sqrt()) / 0.2).abs() < 1e-9, "{i}");
        assert!((400.0 * i - 0.1 * i * i - 20000.0).abs() < 1e-6);
        // Charging (P < 0): negative current, and P_i = Voc I is more negative than P:
        // the I^2 R loss is paid by the charger.
        let ic = current_a(400.0, 0.1, -20000.0).unwrap();
        assert!(ic < 0.0 && internal_power_w(400.0, ic) > -20000.0);
        // Beyond the maximum power Voc^2 / 4R = 400 kW: infeasible.
        assert!(current_a(400.0, 0.1, 400_001.0).is_none());
        assert_eq!(current_a(400.0, 0.1, 0.0), Some(0.0));
    }

    #[test]
    fn soc_by_hand() {
        // 27.6 A for 3600 s from a 27.6 Ah pack empties one full SoC unit.
        assert!((soc_after(0.9, 27.6, 3600.0, 27.6) + 0.1).abs() < 1e-12);
        assert!(soc_allowed(0.5, 0.49, 0.2, 0.9));
        assert!(!soc_allowed(0.21, 0.19, 0.2, 0.9));
        // Below the window: charging is allowed, discharging is not.
        assert!(soc_allowed(0.1, 0.11, 0.2, 0.9));
        assert!(!soc_allowed(0.1, 0.09, 0.2, 0.9));
        assert!(!soc_allowed(0.89, 0.91, 0.2, 0.9));
    }

    #[test]
    fn branch_lines_by_hand() {
        // Voc 300 V; columns at 10 and 40 A with 0.2 and 0.1 ohm: drops 2 V and 4 V.
        let b = branch(300.0, &[10.0, 40.0], &[0.2, 0.1], false);
        // Below 10 A: U = 300 - 0.2 I; between: G = (4 - 2) / 30 = 0.0666.., E = 300 - (2 - G 10);
        // above 40 A: U = 300 - 0.1 I.
        let g = 2.0 / 30.0;
        assert_eq!(
            (b.e_v[0], b.g_ohm[0], b.e_v[2], b.g_ohm[2]),
            (300.0, 0.2, 300.0, 0.1)
        );
        assert!((b.g_ohm[1] - g).abs() < 1e-15 && (b.e_v[1] - (298.0 + g * 10.0)).abs() < 1e-12);
        // Knot powers: 10 x 298 = 2980 W, 40 x 296 = 11840 W.
        assert_eq!(b.p_knot_w[..2], [2980.0, 11840.0]);
        // 20 A is on the middle segment: drop 2 + g 10 = 2.6667 V, U = 297.3333 V, P = 5946.67 W;
        // the current of that power comes back, and the lines meet at the knots.
        let p = 20.0 * (300.0 - (2.0 + g * 10.0));
        let (i, s) = branch_current_a(&b, p);
        assert_eq!(s, 1);
        assert!((i.unwrap() - 20.0).abs() < 1e-9, "{i:?}");
        assert!((branch_voltage_v(&b, 1, 20.0) - (300.0 - 2.0 - g * 10.0)).abs() < 1e-12);
        assert!(
            (branch_resistance_ohm(&b, 300.0, 1, 20.0) - (2.0 + g * 10.0) / 20.0).abs() < 1e-15
        );
        for (k, i_k) in [(0usize, 10.0), (1, 40.0)] {
            assert!(
                (branch_voltage_v(&b, k, i_k) - branch_voltage_v(&b, k + 1, i_k)).abs() < 1e-12
            );
        }
        // 60 A: above the last column, U = 300 - 0.1 x 60 = 294 V.
        let (i, s) = branch_current_a(&b, 60.0 * 294.0);
        assert_eq!(s, 2);
        assert!((i.unwrap() - 60.0).abs() < 1e-9);

        // Charging, the same columns: U = Voc + drop. At -20 A the drop is 2.6667 V:
        // U = 302.6667 V, P = -6053.33 W.
        let c = branch(300.0, &[10.0, 40.0], &[0.2, 0.1], true);
        assert_eq!(c.p_knot_w[..2], [3020.0, 12160.0]);
        let p = -20.0 * (300.0 + 2.0 + g * 10.0);
        let (i, s) = branch_current_a(&c, p);
        assert_eq!(s, 1);
        let i = i.unwrap();
        assert!((i + 20.0).abs() < 1e-9, "{i}");
        assert!((branch_voltage_v(&c, s, i) - (302.0 + g * 10.0)).abs() < 1e-9);
        assert!((branch_resistance_ohm(&c, 300.0, s, i) - (2.0 + g * 10.0) / 20.0).abs() < 1e-12);
        // One column: the current-independent (4.24).
        let one = branch(400.0, &[1.0], &[0.1], false);
        assert_eq!(
            branch_current_a(&one, 20000.0).0,
            current_a(400.0, 0.1, 20000.0)
        );
        assert_eq!(branch_current_a(&one, 0.0), (Some(0.0), 0));
    }

    use crate::maps::Curve1;

    /// A one-column table on SoC 0 and 1 with OCV 3.2 to 3.4 V, R0 0.01 Ω and the dynamics given.
    fn dyn_table(r1: f64, tau: f64, m: f64, gamma: f64) -> CellTable {
        let c = |a: f64, b: f64| Curve1::new(vec![0.0, 1.0], vec![a, b]).unwrap();
        CellTable::with_dynamics(
            c(3.2, 3.4),
            vec![1.0],
            vec![c(0.01, 0.01)],
            vec![c(0.01, 0.01)],
            c(r1, r1),
            c(tau, tau),
            c(m, m),
            c(gamma, gamma),
        )
        .unwrap()
    }

    #[test]
    fn the_resistances_follow_the_cell_temperature_by_arrhenius() {
        // E = 3000 K (4.31): at 0 °C f = exp(3000 (1/273.15 - 1/298.15)) = exp(0.920895)
        // = 2.511618, at 35 °C exp(3000 (1/308.15 - 1/298.15)) = exp(-0.326523) = 0.721422.
        let c = |v: f64| Curve1::new(vec![0.0, 1.0], vec![v, v]).unwrap();
        let cell = dyn_table(0.02, 20.0, 0.0, 0.0)
            .with_arrhenius(c(3000.0))
            .unwrap();
        assert!(cell.has_dynamics() && cell.has_arrhenius());
        let cold = cell.dynamics_at_temp(0.5, 1.0, 273.15);
        let warm = cell.dynamics_at_temp(0.5, 1.0, 308.15);
        assert!((cold.r_scale - 2.511_618).abs() < 1e-6, "{}", cold.r_scale);
        assert!((warm.r_scale - 0.721_422).abs() < 1e-6, "{}", warm.r_scale);
        assert!((cold.r1_ohm - 0.02 * cold.r_scale).abs() < 1e-15);
        // At the table's 25 °C the factor is 1 exactly, and the cell is the table's.
        let at_ref = cell.dynamics_at_temp(0.5, 1.0, crate::maps::CELL_TABLE_TEMP_K);
        assert_eq!(at_ref, cell.dynamics_at(0.5, 1.0));
        assert_eq!(at_ref.r_scale, 1.0);
        // A 10 A discharge from rest at SoC 0.5 (OCV 3.3 V, R0 10 mOhm): U = 3.3 - f 0.01 x 10.
        let rest = CellState::default();
        for d in [cold, warm, at_ref] {
            let u = cell_voltage_v(&cell, 0.5, 0.0, d.r_scale, &rest, 10.0);
            assert!((u - (3.3 - d.r_scale * 0.1)).abs() < 1e-12, "{u}");
        }
        // The RC branch builds to f R1 I: after 60 s at 5 A from rest at 0 °C,
        // 2.511618 x 0.1 (1 - e^-3) = 0.238657 V.
        let d = cell.dynamics_at_temp(0.5, 60.0, 273.15);
        let s = cell_state_after(&d, &rest, 5.0, 60.0);
        assert!((s.v_rc_v - 0.238_657).abs() < 1e-6, "{}", s.v_rc_v);
        // Colder loses more: the step-mean voltage under the same current is lower.
        let u_cold = cell_step_mean_voltage_v(&cell, 0.5, &cold, &rest, 10.0);
        let u_warm = cell_step_mean_voltage_v(&cell, 0.5, &warm, &rest, 10.0);
        assert!(u_cold < u_warm, "{u_cold} {u_warm}");
    }

    #[test]
    fn rc_branch_is_exact_against_its_step_response() {
        // R1 = 20 mOhm, tau = 20 s, 5 A from rest: v_rc(t) = 0.1 (1 - e^(-t/20)) V.
        let cell = dyn_table(0.02, 20.0, 0.0, 0.0);
        let closed = |t: f64| 0.02 * 5.0 * (1.0 - (-t / 20.0).exp());
        // 0.1 (1 - e^-1) = 0.0632121 V at t = 20 s, 0.1 (1 - e^-3) = 0.0950213 V at 60 s.
        assert!((closed(20.0) - 0.063_212_06).abs() < 1e-8);
        assert!((closed(60.0) - 0.095_021_29).abs() < 1e-8);
        for dt in [0.5, 1.0, 4.0, 20.0, 60.0] {
            let d = cell.dynamics_at(0.5, dt);
            assert!((d.decay - (-dt / 20.0f64).exp()).abs() < 1e-15);
            let mut s = CellState::default();
            let mut t = 0.0;
            while t < 60.0 - 1e-9 {
                s = cell_state_after(&d, &s, 5.0, dt);
                t += dt;
                if (t - 20.0).abs() < 1e-9 {
                    assert!((s.v_rc_v - closed(20.0)).abs() < 1e-14, "dt {dt}");
                }
            }
            // Every step size lands on the same state at a common time: exact, not approximate.
            assert!(
                (s.v_rc_v - closed(60.0)).abs() < 1e-14,
                "dt {dt}: {}",
                s.v_rc_v
            );
            assert_eq!(s.hyst, 0.0);
        }
        // The step mean over dt = 10 s: tau/dt (1 - e^(-dt/tau)) = 2 (1 - e^-0.5) = 0.7869387.
        let d = cell.dynamics_at(0.5, 10.0);
        assert!((d.mean - 0.786_938_68).abs() < 1e-8, "{}", d.mean);
        // From v_rc0 = 0.05 V under 5 A, the mean of v_rc(t) = 0.05 e^(-t/20) + 0.1 (1 - e^(-t/20))
        // over 10 s is 0.05 mean + 0.1 (1 - mean): the shift carries the first part, the extra
        // resistance r1 (1 - mean) = 4.2612 mOhm times I the second.
        let s0 = CellState {
            v_rc_v: 0.05,
            hyst: 0.0,
        };
        let closed_mean = 0.05 * d.mean + 0.1 * (1.0 - d.mean);
        let n = 100_000;
        let mut sum = 0.0;
        for k in 0..n {
            let t = (k as f64 + 0.5) * 10.0 / n as f64;
            sum += 0.05 * (-t / 20.0).exp() + 0.1 * (1.0 - (-t / 20.0).exp());
        }
        assert!((sum / n as f64 - closed_mean).abs() < 1e-10);
        assert!((dynamic_extra_ohm(&d) - 0.02 * (1.0 - 0.786_938_68)).abs() < 1e-10);
        assert!((dynamic_shift_v(&d, &s0) + 0.05 * d.mean).abs() < 1e-15);
        // The step-mean voltage (4.30) at SoC 0.5: 3.3 - 0.05 mean - (0.01 + r1 (1 - mean)) 5.
        let u = cell_step_mean_voltage_v(&cell, 0.5, &d, &s0, 5.0);
        assert!((u - (3.3 - closed_mean - 0.05)).abs() < 1e-12, "{u}");
        // A step shorter than tau by far keeps its precision (1 - e^-x by expm1).
        let tiny = cell.dynamics_at(0.5, 1e-9);
        assert!((tiny.mean - 1.0).abs() < 1e-10 && tiny.decay < 1.0);
    }

    #[test]
    fn hysteresis_traces_its_gap_over_a_charge_discharge_loop() {
        // M = 20 mV, gamma = 10 / Ah. Charging 2 A for 360 s (0.2 Ah) from h = 0:
        // h = 1 - e^-2 = 0.8646647; then discharging 2 A for 720 s (0.4 Ah):
        // h = 0.8646647 e^-4 - (1 - e^-4) = -0.9658475.
        let cell = dyn_table(0.0, 1.0, 0.02, 10.0);
        let d = cell.dynamics_at(0.5, 1.0);
        assert_eq!((d.hyst_v, d.hyst_rate_per_ah), (0.02, 10.0));
        let mut s = CellState::default();
        for _ in 0..360 {
            s = cell_state_after(&d, &s, -2.0, 1.0);
            assert!((0.0..=1.0).contains(&s.hyst));
        }
        assert!((s.hyst - 0.864_664_72).abs() < 1e-8, "{}", s.hyst);
        let after_charge = s.hyst;
        for _ in 0..720 {
            let before = s.hyst;
            s = cell_state_after(&d, &s, 2.0, 1.0);
            assert!(s.hyst < before && s.hyst >= -1.0);
        }
        assert!((s.hyst - (-0.965_847_5)).abs() < 1e-7, "{}", s.hyst);
        // A rest leaves h; the OCV seen is OCV + M h: 3.3 + 0.0172933 after the charge,
        // 3.3 - 0.0193169 after the discharge; the loop spans 36.6 mV of the 2 M = 40 mV gap.
        assert_eq!(cell_state_after(&d, &s, 0.0, 100.0).hyst, s.hyst);
        let seen = |h: f64| {
            3.3 + dynamic_shift_v(
                &d,
                &CellState {
                    v_rc_v: 0.0,
                    hyst: h,
                },
            )
        };
        assert!((seen(after_charge) - 3.317_293_3).abs() < 1e-7);
        assert!((seen(s.hyst) - 3.280_683_1).abs() < 1e-7);
        // Long loops stay inside [-1, 1] and approach the bounds.
        for _ in 0..100_000 {
            s = cell_state_after(&d, &s, -50.0, 1.0);
        }
        assert!(s.hyst <= 1.0 && s.hyst > 1.0 - 1e-12, "{}", s.hyst);
        assert!((seen(s.hyst) - 3.32).abs() < 1e-12);
    }

    #[test]
    fn a_static_table_is_the_old_model_to_the_bit() {
        // A table built without dynamics: R1 = 0, tau = 1, M = 0, gamma = 0, and the dynamic
        // shift and extra resistance are exactly 0 in any state it can reach.
        let c =
            |a: f64, b: f64| Curve1::new(vec![0.0, 0.5, 1.0], vec![a, 0.5 * (a + b), b]).unwrap();
        let cell = CellTable::new(
            c(3.0, 3.4),
            vec![2.0, 10.0],
            vec![c(0.03, 0.05), c(0.02, 0.03)],
            vec![c(0.025, 0.02), c(0.015, 0.012)],
        )
        .unwrap();
        assert!(!cell.has_dynamics());
        let d = cell.dynamics_at(0.3, 1.0);
        let s = cell_state_after(&d, &CellState::default(), 7.0, 1.0);
        assert_eq!(s, CellState::default());
        assert_eq!((dynamic_shift_v(&d, &s), dynamic_extra_ohm(&d)), (0.0, 0.0));
        for table in [cell, dyn_table(0.01, 30.0, 0.02, 5.0)] {
            for soc in [0.0, 0.13, 0.5, 0.77, 1.0] {
                let (voc, dis, chg) = pack_branches(&table, soc, 96.0, 3.0);
                let (mut dis2, mut chg2) = (Branch::default(), Branch::default());
                let voc2 = pack_branches_dyn_into(
                    &table,
                    soc,
                    96.0,
                    3.0,
                    0.0,
                    (1.0, 0.0),
                    &mut dis2,
                    &mut chg2,
                );
                assert_eq!(voc.to_bits(), voc2.to_bits());
                for (a, b) in [(&dis, &dis2), (&chg, &chg2)] {
                    assert_eq!(a.n_knots, b.n_knots);
                    for k in 0..a.e_v.len() {
                        assert_eq!(a.e_v[k].to_bits(), b.e_v[k].to_bits());
                        assert_eq!(a.g_ohm[k].to_bits(), b.g_ohm[k].to_bits());
                    }
                    for k in 0..a.p_knot_w.len() {
                        assert_eq!(a.p_knot_w[k].to_bits(), b.p_knot_w[k].to_bits());
                        assert_eq!(a.i_knot_a[k].to_bits(), b.i_knot_a[k].to_bits());
                    }
                }
            }
        }
        // Shift and extra fold in as an OCV and a resistance: at SoC 0.5, 96s3p, shift -10 mV
        // and extra 5 mOhm give Voc_p = 96 x 3.29 and the one-column line R_p = 32 x 0.015.
        let t = dyn_table(0.0, 1.0, 0.0, 0.0);
        let (mut dis, mut chg) = (Branch::default(), Branch::default());
        let voc =
            pack_branches_dyn_into(&t, 0.5, 96.0, 3.0, -0.01, (1.0, 0.005), &mut dis, &mut chg);
        assert!((voc - 96.0 * 3.29).abs() < 1e-12);
        assert!((dis.g_ohm[0] - 32.0 * 0.015).abs() < 1e-12 && (chg.g_ohm[1] - 0.48).abs() < 1e-12);
    }
}
