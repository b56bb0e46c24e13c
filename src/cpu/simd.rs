//! The traction search of `ecms::search` with the splits of one gear in f64 vector lanes.
//!
//! A traction step's engaged candidates (gear k, split j) are evaluated four splits at a time in
//! the 256-bit lanes of AVX2, chosen at run time (`is_x86_feature_detected!`), so one binary
//! runs on any x86-64 and takes the scalar loop where AVX2 is missing. Every lane computes what
//! `ecms::drive` and `ecms::complete` compute for its candidate, with the same operations in the
//! same order (IEEE add, subtract, multiply, divide and square root, which round the same in a
//! vector lane as in a scalar register; no fused multiply-add), and with selects where the scalar
//! code branches or returns early: a lane's H is bit for bit the scalar one. The lanes are then
//! read in index order, with the aging term (a pow and an exp, scalar) priced only when the lower
//! bound can still beat the best H so far, as `ecms::evaluate` prices it, and the strict `<` keeps
//! ties at the lower index. So the decision is the scalar search's, always (the tests
//! `simd_search_decides_as_the_scalar_loop` and `decide_matches_a_full_search` hold it to that).
//!
//! Whole gears that the scalar loop rejects split by split are skipped: a gear whose engine
//! speed is out of range, whose own wheel torque is not positive (`ecms::split`), or a machine
//! over its speed limit (every candidate fails the machine check).
//!
//! The maps' torque axes must be evenly spaced (`maps::UniformAxis`, true of every generated
//! map); otherwise `search_traction` returns None and the scalar loop runs.

use std::arch::x86_64::*;

use crate::cycle::StepInput;
use crate::design::Powertrain;
use crate::ecms::{self, Mode, State, StepConsts, VariantConsts};
use crate::maps::{Grid2, UniformAxis};
use crate::model::battery::MAX_BRANCH_SEGMENTS;
use crate::params::Params;

/// Lanes of one vector.
const LANES: usize = 4;

/// Whether this CPU runs the vector search.
#[inline]
pub fn available() -> bool {
    is_x86_feature_detected!("avx2")
}

/// `ecms::search` of a traction step in vector lanes: Some(the scalar search's result), or None
/// when the step is no traction step, the CPU lacks AVX2, or a map's torque axis is not evenly
/// spaced (the caller then runs the scalar loop).
#[inline]
pub fn search_traction(
    pt: &Powertrain,
    p: &Params,
    vc: &VariantConsts,
    sc: &StepConsts,
    inp: &StepInput,
    st: &State,
) -> Option<Option<u32>> {
    if sc.mode != Mode::Traction || !available() {
        return None;
    }
    let (Some(eta_x), Some(fuel_x)) = (
        pt.machine.efficiency.x_uniform,
        pt.engine.fuel_gps.x_uniform,
    ) else {
        return None;
    };
    // SAFETY: AVX2 is present (checked above); the function reads the maps only at indices its
    // segments clamp to the grids (see `bilinear`).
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
    #[target_feature(enable = "avx2")]
    fn new(grid: &'a Grid2, axis: UniformAxis, speed_segment: (usize, f64)) -> MapLanes<'a> {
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
    #[target_feature(enable = "avx2")]
    fn bilinear(&self, x: __m256d) -> __m256d {
        let zero = _mm256_setzero_pd();
        let u = _mm256_mul_pd(_mm256_sub_pd(x, self.x0), self.inv_step);
        let hi = _mm256_cmp_pd::<_CMP_GE_OQ>(u, self.end);
        let pos = _mm256_cmp_pd::<_CMP_GT_OQ>(u, zero);
        let trunc = _mm256_cvtepi32_pd(_mm256_cvttpd_epi32(u));
        let i = _mm256_blendv_pd(_mm256_blendv_pd(zero, trunc, pos), self.last, hi);
        let t_mid = _mm256_sub_pd(u, trunc);
        let tx = _mm256_blendv_pd(
            _mm256_blendv_pd(zero, t_mid, pos),
            _mm256_set1_pd(1.0),
            hi,
        );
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
#[target_feature(enable = "avx2")]
fn abs(x: __m256d) -> __m256d {
    _mm256_andnot_pd(_mm256_set1_pd(-0.0), x)
}

/// `vehicle::shaft_torque_nm` of four wheel-side torques: t / (ratio eta) for t >= 0, else
/// t eta / ratio (a NaN takes the second form, as the scalar `if`).
#[target_feature(enable = "avx2")]
fn shaft_torque(t: __m256d, ratio: f64, efficiency: f64) -> __m256d {
    let drive = _mm256_div_pd(t, _mm256_set1_pd(ratio * efficiency));
    let back = _mm256_div_pd(
        _mm256_mul_pd(t, _mm256_set1_pd(efficiency)),
        _mm256_set1_pd(ratio),
    );
    let ge = _mm256_cmp_pd::<_CMP_GE_OQ>(t, _mm256_setzero_pd());
    _mm256_blendv_pd(back, drive, ge)
}

#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx2")]
fn search_avx2(
    pt: &Powertrain,
    p: &Params,
    vc: &VariantConsts,
    sc: &StepConsts,
    inp: &StepInput,
    st: &State,
    eta_x: UniformAxis,
    fuel_x: UniformAxis,
) -> Option<u32> {
    let mut best_h = f64::INFINITY;
    let mut best = None;
    // Index 0, pure electric, as the scalar loop evaluates it.
    let c = ecms::evaluate(pt, p, vc, sc, inp, st, 0, false, best_h);
    if c.feasible && c.h < best_h {
        best_h = c.h;
        best = Some(0);
    }
    if !sc.mg_speed_ok {
        // Every engaged candidate fails the machine check of `ecms::drive`.
        return best;
    }
    let n = pt.n_split;
    let dt = inp.dt_s;
    // Every candidate below is engaged: the start penalty is the same for all (`ecms::priced`).
    let penalty = if !st.engine_on {
        p.start_penalty_g / dt
    } else {
        0.0
    };

    // The split grid of `ecms::control`: u_j = u_min + (1 - u_min) j / (n - 1).
    let u_min = _mm256_set1_pd(pt.u_min);
    let u_span = _mm256_set1_pd(1.0 - pt.u_min);
    let span = _mm256_set1_pd((n as u32 - 1) as f64);
    let one = _mm256_set1_pd(1.0);
    let zero = _mm256_setzero_pd();
    let sign = _mm256_set1_pd(-0.0);

    // Machine (4.9, 4.16, 4.21, 4.22) at the step's speed.
    let eta_map = MapLanes::new(&pt.machine.efficiency, eta_x, sc.mg_eff_segment);
    let eta_of_abs = pt.machine.efficiency.x[0] >= 0.0;
    let mg_t_max = _mm256_set1_pd(sc.mg_t_max);
    let w_mg = _mm256_set1_pd(sc.w_mg);
    let p_aux = _mm256_set1_pd(sc.p_aux_batt_w);

    // The pack's branches (4.24): knot powers per branch, E and G of both in one table, the
    // charge branch's segments after the discharge branch's.
    let nk = sc.dis.n_knots;
    let mut e_all = [0.0; 2 * MAX_BRANCH_SEGMENTS];
    let mut g_all = [0.0; 2 * MAX_BRANCH_SEGMENTS];
    e_all[..MAX_BRANCH_SEGMENTS].copy_from_slice(&sc.dis.e_v);
    e_all[MAX_BRANCH_SEGMENTS..].copy_from_slice(&sc.chg.e_v);
    g_all[..MAX_BRANCH_SEGMENTS].copy_from_slice(&sc.dis.g_ohm);
    g_all[MAX_BRANCH_SEGMENTS..].copy_from_slice(&sc.chg.g_ohm);
    let chg_offset = _mm256_set1_pd(MAX_BRANCH_SEGMENTS as f64);
    let i_dis_max = _mm256_set1_pd(vc.i_discharge_max_a);
    let i_chg_max = _mm256_set1_pd(vc.i_charge_max_a);
    let soc = _mm256_set1_pd(st.soc);
    let soc_min = _mm256_set1_pd(p.soc_min);
    let soc_max = _mm256_set1_pd(p.soc_max);
    let soc_per_a = _mm256_set1_pd(3600.0 * vc.q_pack_ah);
    let dt_v = _mm256_set1_pd(dt);
    let n_series = _mm256_set1_pd(p.n_series);
    let n_parallel = _mm256_set1_pd(p.n_parallel);
    let v_min = _mm256_set1_pd(p.cell_v_min);
    let v_max = _mm256_set1_pd(p.cell_v_max);
    let voc_p = _mm256_set1_pd(sc.voc_p);
    let s = _mm256_set1_pd(sc.s);
    let lhv = _mm256_set1_pd(p.fuel_lhv_j_per_g);
    let penalty_v = _mm256_set1_pd(penalty);
    let four = _mm256_set1_pd(4.0);
    let two = _mm256_set1_pd(2.0);

    let mut lower = [0.0; LANES];
    let mut energy = [0.0; LANES];
    let mut i_cell = [0.0; LANES];
    for (k, g) in sc.gears.iter().enumerate().take(pt.gear_ratios.len()) {
        // `ecms::split` rejects a gear whose wheel torque is not positive, `ecms::drive` one out
        // of its speed range: every split of the gear.
        if !g.speed_ok || g.t_wh <= 0.0 {
            continue;
        }
        let t_wh = _mm256_set1_pd(g.t_wh);
        let t_max = _mm256_set1_pd(g.t_max);
        let t_motoring = _mm256_set1_pd(g.t_motoring);
        let fuel_map = MapLanes::new(&pt.engine.fuel_gps, fuel_x, g.fuel_segment);
        for j0 in (0..n).step_by(LANES) {
            let j0f = j0 as f64;
            let j = _mm256_setr_pd(j0f, j0f + 1.0, j0f + 2.0, j0f + 3.0);
            let u = _mm256_add_pd(u_min, _mm256_div_pd(_mm256_mul_pd(u_span, j), span));
            // Split (4.13 to 4.16) and the cheap engine check: over the full-load torque.
            let t_front = _mm256_mul_pd(_mm256_sub_pd(one, u), t_wh);
            let t_rear = _mm256_mul_pd(u, t_wh);
            let t_ice = shaft_torque(t_front, g.ratio, p.front_efficiency);
            let over = _mm256_cmp_pd::<_CMP_GT_OQ>(t_ice, t_max);
            // Machine: within its torque limit, its electric power and the terminal power (4.23).
            let t_mg = shaft_torque(t_rear, p.rear_final_drive, p.rear_efficiency);
            let mut ok = _mm256_andnot_pd(over, _mm256_cmp_pd::<_CMP_LE_OQ>(abs(t_mg), mg_t_max));
            let eta = eta_map.bilinear(if eta_of_abs { abs(t_mg) } else { t_mg });
            let p_mech = _mm256_mul_pd(t_mg, w_mg);
            let p_mg = _mm256_blendv_pd(
                _mm256_mul_pd(p_mech, eta),
                _mm256_div_pd(p_mech, eta),
                _mm256_cmp_pd::<_CMP_GT_OQ>(p_mech, zero),
            );
            let p_batt = _mm256_add_pd(p_mg, p_aux);
            // Engine fuel (4.17): below zero torque the fuel is cut, feasible down to the
            // motoring torque; else the map, never below 0.
            let motoring = _mm256_cmp_pd::<_CMP_LT_OQ>(t_ice, zero);
            let dragged = _mm256_cmp_pd::<_CMP_GE_OQ>(t_ice, t_motoring);
            let not_motoring = _mm256_cmp_pd::<_CMP_NLT_UQ>(t_ice, zero);
            ok = _mm256_and_pd(ok, _mm256_or_pd(not_motoring, dragged));
            let fuel = _mm256_max_pd(fuel_map.bilinear(t_ice), zero);
            let mdot = _mm256_blendv_pd(fuel, zero, motoring);
            // Battery (4.24): the branch of the power's sign, the segment holding |P| (the first
            // knot above it), the current on that segment's line.
            let charging = _mm256_cmp_pd::<_CMP_LT_OQ>(p_batt, zero);
            let p_abs = abs(p_batt);
            let mut seg = zero;
            let mut below = _mm256_cmp_pd::<_CMP_EQ_OQ>(zero, zero);
            for kn in 0..nk {
                let knot = _mm256_blendv_pd(
                    _mm256_set1_pd(sc.dis.p_knot_w[kn]),
                    _mm256_set1_pd(sc.chg.p_knot_w[kn]),
                    charging,
                );
                below = _mm256_and_pd(below, _mm256_cmp_pd::<_CMP_LE_OQ>(knot, p_abs));
                seg = _mm256_add_pd(seg, _mm256_and_pd(below, one));
            }
            let at = _mm256_cvttpd_epi32(_mm256_add_pd(seg, _mm256_and_pd(charging, chg_offset)));
            // SAFETY: seg <= n_knots < MAX_BRANCH_SEGMENTS, plus at most that offset.
            let (e, gr) = unsafe {
                (
                    _mm256_i32gather_pd::<8>(e_all.as_ptr(), at),
                    _mm256_i32gather_pd::<8>(g_all.as_ptr(), at),
                )
            };
            let disc = _mm256_sub_pd(
                _mm256_mul_pd(e, e),
                _mm256_mul_pd(_mm256_mul_pd(four, gr), p_batt),
            );
            ok = _mm256_and_pd(ok, _mm256_cmp_pd::<_CMP_GE_OQ>(disc, zero));
            let i = _mm256_div_pd(
                _mm256_mul_pd(two, p_batt),
                _mm256_add_pd(e, _mm256_sqrt_pd(disc)),
            );
            // Current limits, the SoC window after the step (4.25), the cell voltage window.
            ok = _mm256_and_pd(ok, _mm256_cmp_pd::<_CMP_LE_OQ>(i, i_dis_max));
            ok = _mm256_and_pd(
                ok,
                _mm256_cmp_pd::<_CMP_LE_OQ>(_mm256_xor_pd(i, sign), i_chg_max),
            );
            let soc_next = _mm256_sub_pd(soc, _mm256_div_pd(_mm256_mul_pd(i, dt_v), soc_per_a));
            let above_min = _mm256_or_pd(
                _mm256_cmp_pd::<_CMP_GE_OQ>(soc_next, soc_min),
                _mm256_cmp_pd::<_CMP_GE_OQ>(soc_next, soc),
            );
            let below_max = _mm256_or_pd(
                _mm256_cmp_pd::<_CMP_LE_OQ>(soc_next, soc_max),
                _mm256_cmp_pd::<_CMP_LE_OQ>(soc_next, soc),
            );
            ok = _mm256_and_pd(ok, _mm256_and_pd(above_min, below_max));
            let v_cell = _mm256_div_pd(_mm256_sub_pd(e, _mm256_mul_pd(gr, i)), n_series);
            ok = _mm256_and_pd(ok, _mm256_cmp_pd::<_CMP_GE_OQ>(v_cell, v_min));
            ok = _mm256_and_pd(ok, _mm256_cmp_pd::<_CMP_LE_OQ>(v_cell, v_max));
            // H without its aging term (4.26 and MODEL.md "Energy management").
            let p_i = _mm256_mul_pd(voc_p, i);
            let e_v = _mm256_add_pd(mdot, _mm256_div_pd(_mm256_mul_pd(s, p_i), lhv));
            let mask = _mm256_movemask_pd(ok) as u32;
            if mask == 0 {
                continue;
            }
            // SAFETY: LANES f64 each, unaligned stores.
            unsafe {
                _mm256_storeu_pd(lower.as_mut_ptr(), _mm256_add_pd(e_v, penalty_v));
                _mm256_storeu_pd(energy.as_mut_ptr(), e_v);
                _mm256_storeu_pd(i_cell.as_mut_ptr(), _mm256_div_pd(abs(i), n_parallel));
            }
            for l in 0..LANES.min(n - j0) {
                if mask & (1 << l) == 0 {
                    continue;
                }
                // `ecms::priced` with the bound of the search.
                let h = if p.alpha_g_per_ah > 0.0 && lower[l] < best_h {
                    let sigma = ecms::severity(p, vc, i_cell[l] / p.cell_capacity_ah);
                    energy[l] + p.alpha_g_per_ah * sigma * i_cell[l] / 3600.0 + penalty
                } else {
                    lower[l]
                };
                if h < best_h {
                    best_h = h;
                    best = Some((1 + k * n + j0 + l) as u32);
                }
            }
        }
    }
    best
}
