//! The search of `ecms::search` with the splits of one gear in f64 vector lanes.
//!
//! A traction step's engaged candidates (gear k, split j) and a braking step's recovery shares
//! are evaluated four at a time in the 256-bit lanes of AVX2, chosen at run time
//! (`is_x86_feature_detected!`), so one binary runs on any x86-64 and takes the scalar loop
//! where AVX2 is missing. Every lane computes what `ecms::drive` and `ecms::complete` compute for
//! its candidate, with the same operations in the same order (IEEE add, subtract, multiply,
//! divide and square root, which round the same in a vector lane as in a scalar register; no
//! fused multiply-add), with selects where the scalar code branches or returns early: a lane's H
//! is bit for bit the scalar one. The lanes are then read in index order, with the aging term (a
//! pow and an exp, scalar) priced only when the lower bound can still beat the best H so far, as
//! `ecms::evaluate` prices it, and the strict `<` keeps ties at the lower index. So the decision
//! is the scalar search's, always, and the chosen candidate is evaluated again by the scalar
//! code (`ecms::decide`): results are the same to the byte. The tests
//! `vector_search_decides_as_the_scalar_loop` (tests/physics.rs) and `decide_matches_a_full_search`
//! hold it to that.
//!
//! What the scalar loop rejects candidate by candidate, these skip whole: a gear whose engine
//! speed is out of range or whose own wheel torque is not positive (`ecms::split`), a machine
//! over its speed limit, and four lanes that all fail the engine's full-load or the machine's
//! torque limit (the checks `ecms::drive` makes first).
//!
//! The maps' torque axes must be evenly spaced (`maps::UniformAxis`, true of every generated
//! map); otherwise `search` returns None and the scalar loop runs.

use std::arch::x86_64::*;
use std::cell::RefCell;

use crate::cycle::StepInput;
use crate::design::Powertrain;
use crate::ecms::{self, Mode, State, StepConsts, VariantConsts};
use crate::maps::{Grid2, UniformAxis};
use crate::model::battery::MAX_BRANCH_SEGMENTS;
use crate::params::Params;

/// Lanes of one vector.
const LANES: usize = 4;

/// Splits per gear whose u a traction step computes once for all gears.
const U_TABLE: usize = 128;

/// Whether this CPU runs the vector search.
#[inline]
pub fn available() -> bool {
    is_x86_feature_detected!("avx2")
}

/// `ecms::search` of a traction or braking step in vector lanes: Some(the scalar search's
/// result), or None at a standstill, when the CPU lacks AVX2, or when a map's torque axis is not
/// evenly spaced (the caller then runs the scalar loop).
#[inline]
pub fn search(
    pt: &Powertrain,
    p: &Params,
    vc: &VariantConsts,
    sc: &StepConsts,
    inp: &StepInput,
    st: &State,
) -> Option<Option<u32>> {
    if sc.mode == Mode::Standstill || !available() {
        return None;
    }
    let (Some(eta_x), Some(fuel_x)) = (
        pt.machine.efficiency.x_uniform,
        pt.engine.fuel_gps.x_uniform,
    ) else {
        return None;
    };
    // SAFETY: AVX2 is present (checked above); the functions below it are called only from it
    // (AVX2 code), and they read the maps only at indices their segments clamp to the grids
    // (see `bilinear`).
    Some(unsafe { search_avx2(pt, p, vc, sc, inp, st, eta_x, fuel_x) })
}

/// A map's even torque axis as vectors: start, 1 / spacing, last segment and end (points - 1),
/// and the grid with the speed segment of the step or gear.
struct MapLanes<'a> {
    grid: &'a Grid2,
    x0: __m256d,
    inv_step: __m256d,
    last: __m256d,
    end: __m256d,
    ny: __m256d,
    j: __m256d,
    ty: __m256d,
}

impl<'a> MapLanes<'a> {
    #[inline(always)]
    unsafe fn new(grid: &'a Grid2, axis: UniformAxis, speed_segment: (usize, f64)) -> MapLanes<'a> {
        let n = grid.x.len();
        MapLanes {
            grid,
            x0: _mm256_set1_pd(axis.x0),
            inv_step: _mm256_set1_pd(axis.inv_step),
            last: _mm256_set1_pd((n - 2) as f64),
            end: _mm256_set1_pd((n - 1) as f64),
            ny: _mm256_set1_pd(grid.y.len() as f64),
            j: _mm256_set1_pd(speed_segment.0 as f64),
            ty: _mm256_set1_pd(speed_segment.1),
        }
    }

    /// `Grid2::eval_at_speed` of four torques: `UniformAxis::segment` (u >= end: the last
    /// segment at weight 1; !(u > 0), NaN included: the first at weight 0; else the truncation
    /// and u - i), then the four corners and the same two-stage interpolation.
    #[inline(always)]
    unsafe fn bilinear(&self, x: __m256d) -> __m256d {
        let zero = _mm256_setzero_pd();
        let u = _mm256_mul_pd(_mm256_sub_pd(x, self.x0), self.inv_step);
        let hi = _mm256_cmp_pd::<_CMP_GE_OQ>(u, self.end);
        let pos = _mm256_cmp_pd::<_CMP_GT_OQ>(u, zero);
        let trunc = _mm256_cvtepi32_pd(_mm256_cvttpd_epi32(u));
        let i = _mm256_blendv_pd(_mm256_blendv_pd(zero, trunc, pos), self.last, hi);
        let t_mid = _mm256_sub_pd(u, trunc);
        let tx = _mm256_blendv_pd(_mm256_blendv_pd(zero, t_mid, pos), _mm256_set1_pd(1.0), hi);
        // k = i ny + j, exact in f64; 0 <= i <= points - 2 and 0 <= j <= ny - 2, so k + ny + 1 is
        // at most the grid's last index.
        let k = _mm256_cvttpd_epi32(_mm256_add_pd(_mm256_mul_pd(i, self.ny), self.j));
        let z = self.grid.z.as_ptr();
        let ny = self.grid.y.len();
        // SAFETY: every index k, k + 1, k + ny, k + ny + 1 lies in z (above).
        let (z00, z01, z10, z11) = unsafe {
            (
                _mm256_i32gather_pd::<8>(z, k),
                _mm256_i32gather_pd::<8>(z.add(1), k),
                _mm256_i32gather_pd::<8>(z.add(ny), k),
                _mm256_i32gather_pd::<8>(z.add(ny + 1), k),
            )
        };
        let lo = _mm256_add_pd(z00, _mm256_mul_pd(self.ty, _mm256_sub_pd(z01, z00)));
        let hi = _mm256_add_pd(z10, _mm256_mul_pd(self.ty, _mm256_sub_pd(z11, z10)));
        _mm256_add_pd(lo, _mm256_mul_pd(tx, _mm256_sub_pd(hi, lo)))
    }
}

/// |x| (the sign bit cleared, as f64::abs).
#[inline(always)]
unsafe fn abs(x: __m256d) -> __m256d {
    _mm256_andnot_pd(_mm256_set1_pd(-0.0), x)
}

/// `vehicle::shaft_torque_nm` of four wheel-side torques: t / (ratio eta) for t >= 0, else
/// t eta / ratio (a NaN takes the second form, as the scalar `if`). Only the forms some lane
/// takes are computed (the splits of one vector mostly share a sign).
#[inline(always)]
unsafe fn shaft_torque(t: __m256d, ratio: f64, efficiency: f64) -> __m256d {
    let ge = _mm256_cmp_pd::<_CMP_GE_OQ>(t, _mm256_setzero_pd());
    let mask = _mm256_movemask_pd(ge);
    let drive = if mask != 0 {
        _mm256_div_pd(t, _mm256_set1_pd(ratio * efficiency))
    } else {
        t
    };
    if mask == 0b1111 {
        return drive;
    }
    let back = _mm256_div_pd(
        _mm256_mul_pd(t, _mm256_set1_pd(efficiency)),
        _mm256_set1_pd(ratio),
    );
    _mm256_blendv_pd(back, drive, ge)
}

/// `machine::electric_power_w` of four torques at the step's speed: P = T omega / eta when the
/// mechanical power is > 0 (4.21), else T omega eta (4.22); only the forms some lane takes.
#[inline(always)]
unsafe fn electric_power(t_mg: __m256d, w_mg: __m256d, eta: __m256d) -> __m256d {
    let p_mech = _mm256_mul_pd(t_mg, w_mg);
    let motoring = _mm256_cmp_pd::<_CMP_GT_OQ>(p_mech, _mm256_setzero_pd());
    match _mm256_movemask_pd(motoring) {
        0b1111 => _mm256_div_pd(p_mech, eta),
        0 => _mm256_mul_pd(p_mech, eta),
        _ => _mm256_blendv_pd(
            _mm256_mul_pd(p_mech, eta),
            _mm256_div_pd(p_mech, eta),
            motoring,
        ),
    }
}

/// What every candidate of a step shares, as vectors: the machine at the step's speed, the
/// pack's branches (4.24) and limits, the prices of H.
struct StepLanes<'a> {
    sc: &'a StepConsts,
    eta_map: MapLanes<'a>,
    eta_of_abs: bool,
    mg_t_max: __m256d,
    w_mg: __m256d,
    p_aux: __m256d,
    rear_final_drive: f64,
    rear_efficiency: f64,
    /// E and G of both branches in one table, the charge branch's segments after the
    /// discharge branch's.
    e_all: [f64; 2 * MAX_BRANCH_SEGMENTS],
    g_all: [f64; 2 * MAX_BRANCH_SEGMENTS],
    i_dis_max: __m256d,
    i_chg_max: __m256d,
    soc: __m256d,
    soc_min: __m256d,
    soc_max: __m256d,
    soc_per_a: __m256d,
    dt: __m256d,
    n_series: __m256d,
    n_parallel: __m256d,
    v_min: __m256d,
    v_max: __m256d,
    voc_p: __m256d,
    s: __m256d,
    lhv: __m256d,
}

/// An engaged gear's engine, as vectors.
struct EngineLanes<'a> {
    ratio: f64,
    efficiency: f64,
    t_max: __m256d,
    t_motoring: __m256d,
    fuel_map: MapLanes<'a>,
}

impl<'a> StepLanes<'a> {
    #[inline(always)]
    unsafe fn new(
        pt: &'a Powertrain,
        p: &Params,
        vc: &VariantConsts,
        sc: &'a StepConsts,
        dt: f64,
        st: &State,
        eta_x: UniformAxis,
    ) -> StepLanes<'a> {
        let mut e_all = [0.0; 2 * MAX_BRANCH_SEGMENTS];
        let mut g_all = [0.0; 2 * MAX_BRANCH_SEGMENTS];
        e_all[..MAX_BRANCH_SEGMENTS].copy_from_slice(&sc.dis.e_v);
        e_all[MAX_BRANCH_SEGMENTS..].copy_from_slice(&sc.chg.e_v);
        g_all[..MAX_BRANCH_SEGMENTS].copy_from_slice(&sc.dis.g_ohm);
        g_all[MAX_BRANCH_SEGMENTS..].copy_from_slice(&sc.chg.g_ohm);
        StepLanes {
            sc,
            eta_map: MapLanes::new(&pt.machine.efficiency, eta_x, sc.mg.efficiency_speed),
            eta_of_abs: pt.machine.efficiency.x[0] >= 0.0,
            mg_t_max: _mm256_set1_pd(sc.mg.torque_max_nm),
            w_mg: _mm256_set1_pd(sc.mg.w_rad_s),
            p_aux: _mm256_set1_pd(sc.p_aux_batt_w),
            rear_final_drive: p.rear_final_drive,
            rear_efficiency: p.rear_efficiency,
            e_all,
            g_all,
            i_dis_max: _mm256_set1_pd(vc.i_discharge_max_a),
            i_chg_max: _mm256_set1_pd(vc.i_charge_max_a),
            soc: _mm256_set1_pd(st.soc),
            soc_min: _mm256_set1_pd(p.soc_min),
            soc_max: _mm256_set1_pd(p.soc_max),
            soc_per_a: _mm256_set1_pd(3600.0 * vc.q_pack_ah),
            dt: _mm256_set1_pd(dt),
            n_series: _mm256_set1_pd(p.n_series),
            n_parallel: _mm256_set1_pd(p.n_parallel),
            v_min: _mm256_set1_pd(p.cell_v_min),
            v_max: _mm256_set1_pd(p.cell_v_max),
            voc_p: _mm256_set1_pd(sc.voc_p),
            s: _mm256_set1_pd(sc.s),
            lhv: _mm256_set1_pd(p.fuel_lhv_j_per_g),
        }
    }

    /// Four candidates of wheel torque `t_wh` and splits `u` (`engine`: the engaged gear's,
    /// None with the engine decoupled, braking): the mask of the feasible ones (`ecms::drive`
    /// and `ecms::complete` accept them), H without the aging term, and the pack current.
    #[inline(always)]
    unsafe fn eval(
        &self,
        t_wh: __m256d,
        u: __m256d,
        engine: Option<&EngineLanes>,
    ) -> Option<Evaluated> {
        let zero = _mm256_setzero_pd();
        let one = _mm256_set1_pd(1.0);
        // Split (4.13 to 4.16), the cheap engine check (over the full-load torque) and the
        // machine's torque limit.
        let t_rear = _mm256_mul_pd(u, t_wh);
        let t_mg = shaft_torque(t_rear, self.rear_final_drive, self.rear_efficiency);
        let mut ok = _mm256_cmp_pd::<_CMP_LE_OQ>(abs(t_mg), self.mg_t_max);
        let mut t_ice = zero;
        if let Some(g) = engine {
            let t_front = _mm256_mul_pd(_mm256_sub_pd(one, u), t_wh);
            t_ice = shaft_torque(t_front, g.ratio, g.efficiency);
            ok = _mm256_andnot_pd(_mm256_cmp_pd::<_CMP_GT_OQ>(t_ice, g.t_max), ok);
        }
        if _mm256_movemask_pd(ok) == 0 {
            // Rejected before the machine's power, all four.
            return None;
        }
        // The machine's electric power and the terminal power (4.21 to 4.23).
        let eta = self
            .eta_map
            .bilinear(if self.eta_of_abs { abs(t_mg) } else { t_mg });
        let p_mg = electric_power(t_mg, self.w_mg, eta);
        let p_batt = _mm256_add_pd(p_mg, self.p_aux);
        // Engine fuel (4.17): below zero torque the fuel is cut, feasible down to the motoring
        // torque; else the map, never below 0. Decoupled: no fuel.
        let mut mdot = zero;
        if let Some(g) = engine {
            let not_motoring = _mm256_cmp_pd::<_CMP_NLT_UQ>(t_ice, zero);
            let dragged = _mm256_cmp_pd::<_CMP_GE_OQ>(t_ice, g.t_motoring);
            ok = _mm256_and_pd(ok, _mm256_or_pd(not_motoring, dragged));
            let fuel = _mm256_max_pd(g.fuel_map.bilinear(t_ice), zero);
            mdot = _mm256_blendv_pd(zero, fuel, not_motoring);
        }
        // Battery (4.24): the branch of the power's sign, the segment holding |P| (the first knot
        // above it), the current on that segment's line.
        let sc = self.sc;
        let charging = _mm256_cmp_pd::<_CMP_LT_OQ>(p_batt, zero);
        let p_abs = abs(p_batt);
        let mut seg = zero;
        let mut below = _mm256_cmp_pd::<_CMP_EQ_OQ>(zero, zero);
        for k in 0..sc.dis.n_knots {
            let knot = _mm256_blendv_pd(
                _mm256_set1_pd(sc.dis.p_knot_w[k]),
                _mm256_set1_pd(sc.chg.p_knot_w[k]),
                charging,
            );
            below = _mm256_and_pd(below, _mm256_cmp_pd::<_CMP_LE_OQ>(knot, p_abs));
            seg = _mm256_add_pd(seg, _mm256_and_pd(below, one));
        }
        let chg_offset = _mm256_set1_pd(MAX_BRANCH_SEGMENTS as f64);
        let at = _mm256_cvttpd_epi32(_mm256_add_pd(seg, _mm256_and_pd(charging, chg_offset)));
        // SAFETY: seg <= n_knots < MAX_BRANCH_SEGMENTS, plus at most that offset.
        let (e, g) = unsafe {
            (
                _mm256_i32gather_pd::<8>(self.e_all.as_ptr(), at),
                _mm256_i32gather_pd::<8>(self.g_all.as_ptr(), at),
            )
        };
        let disc = _mm256_sub_pd(
            _mm256_mul_pd(e, e),
            _mm256_mul_pd(_mm256_mul_pd(_mm256_set1_pd(4.0), g), p_batt),
        );
        ok = _mm256_and_pd(ok, _mm256_cmp_pd::<_CMP_GE_OQ>(disc, zero));
        let i = _mm256_div_pd(
            _mm256_mul_pd(_mm256_set1_pd(2.0), p_batt),
            _mm256_add_pd(e, _mm256_sqrt_pd(disc)),
        );
        // Current limits, the SoC window after the step (4.25), the cell voltage window.
        ok = _mm256_and_pd(ok, _mm256_cmp_pd::<_CMP_LE_OQ>(i, self.i_dis_max));
        let minus_i = _mm256_xor_pd(i, _mm256_set1_pd(-0.0));
        ok = _mm256_and_pd(ok, _mm256_cmp_pd::<_CMP_LE_OQ>(minus_i, self.i_chg_max));
        let soc_next = _mm256_sub_pd(
            self.soc,
            _mm256_div_pd(_mm256_mul_pd(i, self.dt), self.soc_per_a),
        );
        let above_min = _mm256_or_pd(
            _mm256_cmp_pd::<_CMP_GE_OQ>(soc_next, self.soc_min),
            _mm256_cmp_pd::<_CMP_GE_OQ>(soc_next, self.soc),
        );
        let below_max = _mm256_or_pd(
            _mm256_cmp_pd::<_CMP_LE_OQ>(soc_next, self.soc_max),
            _mm256_cmp_pd::<_CMP_LE_OQ>(soc_next, self.soc),
        );
        ok = _mm256_and_pd(ok, _mm256_and_pd(above_min, below_max));
        let v_cell = _mm256_div_pd(_mm256_sub_pd(e, _mm256_mul_pd(g, i)), self.n_series);
        ok = _mm256_and_pd(ok, _mm256_cmp_pd::<_CMP_GE_OQ>(v_cell, self.v_min));
        ok = _mm256_and_pd(ok, _mm256_cmp_pd::<_CMP_LE_OQ>(v_cell, self.v_max));
        // Fuel and priced electricity (4.26 and MODEL.md "Energy management").
        let p_i = _mm256_mul_pd(self.voc_p, i);
        let energy = _mm256_add_pd(mdot, _mm256_div_pd(_mm256_mul_pd(self.s, p_i), self.lhv));
        let mask = _mm256_movemask_pd(ok) as u32;
        if mask == 0 {
            return None;
        }
        let mut out = Evaluated {
            mask,
            energy: [0.0; LANES],
            i_cell: [0.0; LANES],
        };
        // SAFETY: LANES f64 each, unaligned stores.
        unsafe {
            _mm256_storeu_pd(out.energy.as_mut_ptr(), energy);
            _mm256_storeu_pd(
                out.i_cell.as_mut_ptr(),
                _mm256_div_pd(abs(i), self.n_parallel),
            );
        }
        Some(out)
    }
}

/// A feasible candidate of a step: its index, fuel and priced electricity, start penalty and
/// cell current |I| / n_p (what `ecms::priced` needs for H).
#[derive(Clone, Copy)]
struct Feasible {
    index: u32,
    energy: f64,
    penalty: f64,
    i_cell: f64,
}

impl Feasible {
    /// H without the aging term, the same sum as `ecms::priced`'s.
    #[inline(always)]
    fn lower(&self) -> f64 {
        self.energy + self.penalty
    }

    /// H with the aging term (`ecms::priced`).
    #[inline(always)]
    fn full(&self, p: &Params, vc: &VariantConsts) -> f64 {
        let sigma = ecms::severity(p, vc, self.i_cell / p.cell_capacity_ah);
        self.energy + p.alpha_g_per_ah * sigma * self.i_cell / 3600.0 + self.penalty
    }
}

thread_local! {
    /// The feasible candidates of the step being searched (kept between steps for its capacity).
    static FEASIBLE: RefCell<Vec<Feasible>> = const { RefCell::new(Vec::new()) };
}

/// The search's choice among the feasible candidates (in index order): the first of least H,
/// which is what the scalar loop's strict `<` keeps. H is at least its lower bound (the aging
/// term is >= 0, and the sums keep one order, so in floating point too). So the candidate of
/// least lower bound is priced first, and then only those whose lower bound is not above the
/// best H so far; of equal H the lower index wins. The pow and exp of the aging term are paid
/// for the few candidates near the minimum, not for every improvement of a running minimum.
// `!(alpha > 0.0)`: the scalar code prices aging only when `alpha > 0.0` holds (not for NaN).
#[allow(clippy::neg_cmp_op_on_partial_ord)]
fn choose(p: &Params, vc: &VariantConsts, f: &[Feasible]) -> Option<u32> {
    let mut m = None;
    let mut m_lower = f64::INFINITY;
    for (k, c) in f.iter().enumerate() {
        if c.lower() < m_lower {
            m_lower = c.lower();
            m = Some(k);
        }
    }
    let m = m?;
    if !(p.alpha_g_per_ah > 0.0) {
        return Some(f[m].index);
    }
    let mut best_h = f[m].full(p, vc);
    if best_h.is_nan() {
        return scan(p, vc, f);
    }
    let mut best = m;
    for (k, c) in f.iter().enumerate() {
        if k == m || c.lower() > best_h {
            continue;
        }
        let h = c.full(p, vc);
        if h < best_h || (h == best_h && k < best) {
            best_h = h;
            best = k;
        }
    }
    Some(f[best].index)
}

/// The scalar loop's own order (`ecms::evaluate` with the running bound): `choose` where the
/// least lower bound's H is NaN.
fn scan(p: &Params, vc: &VariantConsts, f: &[Feasible]) -> Option<u32> {
    let mut best_h = f64::INFINITY;
    let mut best = None;
    for c in f {
        let lower = c.lower();
        let h = if p.alpha_g_per_ah > 0.0 && lower < best_h {
            c.full(p, vc)
        } else {
            lower
        };
        if h < best_h {
            best_h = h;
            best = Some(c.index);
        }
    }
    best
}

/// Four evaluated lanes, the real ones (`real`, indices `first` + lane) that are feasible
/// appended to `f`.
#[inline(always)]
fn collect(f: &mut Vec<Feasible>, lanes: &Evaluated, penalty: f64, first: usize, real: usize) {
    for l in 0..real {
        if lanes.mask & (1 << l) != 0 {
            f.push(Feasible {
                index: (first + l) as u32,
                energy: lanes.energy[l],
                penalty,
                i_cell: lanes.i_cell[l],
            });
        }
    }
}

/// Four evaluated candidates, lane by lane: the feasible ones (bit l), fuel and priced
/// electricity, the cell current |I| / n_p.
struct Evaluated {
    mask: u32,
    energy: [f64; LANES],
    i_cell: [f64; LANES],
}

/// # Safety
/// The CPU has AVX2.
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx2")]
unsafe fn search_avx2(
    pt: &Powertrain,
    p: &Params,
    vc: &VariantConsts,
    sc: &StepConsts,
    inp: &StepInput,
    st: &State,
    eta_x: UniformAxis,
    fuel_x: UniformAxis,
) -> Option<u32> {
    FEASIBLE.with_borrow_mut(|f| {
        f.clear();
        collect_step(pt, p, vc, sc, inp, st, eta_x, fuel_x, f);
        choose(p, vc, f)
    })
}

/// The feasible candidates of a traction or braking step, in index order, into `f`.
///
/// # Safety
/// The CPU has AVX2.
// `!(w <= w_max)`: a NaN speed fails the machine's limits (`MachineAtSpeed::within_limits_at`).
#[allow(clippy::too_many_arguments, clippy::neg_cmp_op_on_partial_ord)]
#[inline(always)]
unsafe fn collect_step(
    pt: &Powertrain,
    p: &Params,
    vc: &VariantConsts,
    sc: &StepConsts,
    inp: &StepInput,
    st: &State,
    eta_x: UniformAxis,
    fuel_x: UniformAxis,
    f: &mut Vec<Feasible>,
) {
    let n = pt.n_split;
    let span = _mm256_set1_pd((n as u32 - 1) as f64);
    let lanes = StepLanes::new(pt, p, vc, sc, inp.dt_s, st, eta_x);
    if sc.mode == Mode::Braking {
        // Recovery shares u_j = j / (n - 1) of the braking torque (`ecms::control`); no engine,
        // no fuel, no start.
        let t_wh = _mm256_set1_pd(sc.t_wh_ev);
        if !(sc.mg.w_rad_s <= p.mg_max_speed_rad_s) {
            // Every candidate fails the machine check of `ecms::drive`.
            return;
        }
        for j0 in (0..n).step_by(LANES) {
            let u = _mm256_div_pd(lane_indices(j0), span);
            if let Some(ev) = lanes.eval(t_wh, u, None) {
                collect(f, &ev, 0.0, j0, LANES.min(n - j0));
            }
        }
        return;
    }
    // Index 0, pure electric, as the scalar loop evaluates it.
    let c = ecms::evaluate(pt, p, vc, sc, inp, st, 0, false, f64::NEG_INFINITY);
    if c.feasible {
        f.push(Feasible {
            index: 0,
            energy: c.mdot_gps + sc.s * c.p_i_w / p.fuel_lhv_j_per_g,
            penalty: 0.0,
            i_cell: c.i_a.abs() / p.n_parallel,
        });
    }
    if !(sc.mg.w_rad_s <= p.mg_max_speed_rad_s) {
        // Every engaged candidate fails the machine check of `ecms::drive`.
        return;
    }
    // Every candidate below is engaged: the start penalty is the same for all (`ecms::priced`).
    let penalty = if !st.engine_on {
        p.start_penalty_g / inp.dt_s
    } else {
        0.0
    };
    // The split grid of `ecms::control`, u_j = u_min + (1 - u_min) j / (n - 1), once for all
    // gears (within the table's length; beyond it, per gear).
    let u_min = _mm256_set1_pd(pt.u_min);
    let u_span = _mm256_set1_pd(1.0 - pt.u_min);
    let split = |j0: usize| {
        // SAFETY: AVX2 is present (this function's contract).
        unsafe {
            _mm256_add_pd(
                u_min,
                _mm256_div_pd(_mm256_mul_pd(u_span, lane_indices(j0)), span),
            )
        }
    };
    let tabled = n <= U_TABLE;
    let mut u_table = [_mm256_setzero_pd(); U_TABLE / LANES];
    if tabled {
        for (b, u) in u_table.iter_mut().enumerate().take(n.div_ceil(LANES)) {
            *u = split(b * LANES);
        }
    }
    for (k, g) in sc.gears.iter().enumerate().take(pt.gear_ratios.len()) {
        // `ecms::split` rejects a gear whose wheel torque is not positive, `ecms::drive` one out
        // of its speed range: every split of the gear.
        if g.w_op.is_none() || g.t_wh <= 0.0 {
            continue;
        }
        let t_wh = _mm256_set1_pd(g.t_wh);
        let engine = EngineLanes {
            ratio: g.ratio,
            efficiency: p.front_efficiency,
            t_max: _mm256_set1_pd(g.engine.full_load_nm),
            t_motoring: _mm256_set1_pd(g.engine.motoring_nm),
            fuel_map: MapLanes::new(&pt.engine.fuel_gps, fuel_x, g.engine.fuel_speed),
        };
        for j0 in (0..n).step_by(LANES) {
            let u = if tabled {
                u_table[j0 / LANES]
            } else {
                split(j0)
            };
            if let Some(ev) = lanes.eval(t_wh, u, Some(&engine)) {
                collect(f, &ev, penalty, 1 + k * n + j0, LANES.min(n - j0));
            }
        }
    }
}

/// j0, j0 + 1, j0 + 2, j0 + 3 as f64.
#[inline(always)]
unsafe fn lane_indices(j0: usize) -> __m256d {
    let j = j0 as f64;
    _mm256_setr_pd(j, j + 1.0, j + 2.0, j + 3.0)
}
