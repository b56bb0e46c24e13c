//! Numerics of a study's rows and of the WLTP procedure: the charge-sustaining correction of
//! fuel, the DP gap, and the calibration of s to charge-sustaining (no I/O).

use crate::dp::DpGap;
use crate::error::{Error, Result};
use crate::maps::Curve1;
use crate::model::Powertrain;
use crate::params::Params;
use crate::results::Outcome;
use crate::run::RunEnd;
use crate::sweep::Calibrate;

/// Mean of a piecewise-linear curve over [a, b] (either order; the value at a when a = b).
pub fn curve_mean(c: &Curve1, a: f64, b: f64) -> f64 {
    let (lo, hi) = if a <= b { (a, b) } else { (b, a) };
    if hi - lo <= 1e-12 {
        return c.eval(lo);
    }
    let mut xs = vec![lo];
    xs.extend(c.x.iter().copied().filter(|x| *x > lo && *x < hi));
    xs.push(hi);
    let area: f64 = xs
        .windows(2)
        .map(|w| 0.5 * (c.eval(w[0]) + c.eval(w[1])) * (w[1] - w[0]))
        .sum();
    area / (hi - lo)
}

/// Fuel corrected to delta SoC = 0 (g).
///
/// The charge the run took from the pack, -delta_soc Q_p (Ah), carries the chemical energy
/// E = -delta_soc Q_p 3600 n_s U_oc (J), with U_oc the mean cell OCV between the initial and final
/// SoC. It is priced in fuel at a declared equivalence factor s (the ECMS's marginal exchange
/// rate between chemical energy and fuel, the same for every variant of a study):
/// fuel_corr = fuel + s E / Q_lhv (Q_lhv in J/g). A run
/// that ended with less charge gets fuel added, one that ended with more gets fuel taken off.
pub fn fuel_corrected_g(
    fuel_g: f64,
    delta_soc: f64,
    q_pack_ah: f64,
    n_series: f64,
    mean_cell_ocv_v: f64,
    s: f64,
    lhv_j_per_g: f64,
) -> f64 {
    let e_j = -delta_soc * q_pack_ah * 3600.0 * n_series * mean_cell_ocv_v;
    fuel_g + s * e_j / lhv_j_per_g
}

/// [`fuel_corrected_g`] for a variant's run, at the declared price `s_price` (the design's
/// `ecms.s_price`): one price for every variant, so that runs made at different s compare.
pub fn fuel_corrected_for(pt: &Powertrain, p: &Params, o: &Outcome, s_price: f64) -> f64 {
    let ocv = curve_mean(&pt.cell.ocv_v, o.soc_initial, o.soc_final);
    fuel_corrected_g(
        o.fuel_g,
        o.delta_soc,
        p.pack_capacity_ah(),
        p.n_series,
        ocv,
        s_price,
        p.fuel_lhv_j_per_g,
    )
}

/// The DP beside an ECMS run of the same variant (D.5): the ECMS's fuel corrected from its own
/// final SoC to the DP's, at the declared price, against the DP's fuel.
pub fn dp_gap(pt: &Powertrain, p: &Params, ecms: &RunEnd, dp: &RunEnd, s_price: f64) -> DpGap {
    let (a, b) = (ecms.state.soc, dp.state.soc);
    let ocv = curve_mean(&pt.cell.ocv_v, a.min(b), a.max(b));
    let ecms_at_dp = fuel_corrected_g(
        ecms.acc.fuel_g,
        a - b,
        p.pack_capacity_ah(),
        p.n_series,
        ocv,
        s_price,
        p.fuel_lhv_j_per_g,
    );
    let f = dp.acc.fuel_g;
    // (D.6): the cost (D.1) sums, fuel (and start penalties, in the fuel) plus the aging price.
    let cost_dp = f + p.alpha_g_per_ah * dp.acc.ah_eff_cell;
    let cost_ecms = ecms_at_dp + p.alpha_g_per_ah * ecms.acc.ah_eff_cell;
    DpGap {
        fuel_dp_g: f,
        soc_final_dp: b,
        dp_gap_pct: if f > 0.0 {
            100.0 * (ecms_at_dp - f) / f
        } else {
            f64::NAN
        },
        cost_dp_g: cost_dp,
        cost_gap_pct: if cost_dp > 0.0 {
            100.0 * (cost_ecms - cost_dp) / cost_dp
        } else {
            f64::NAN
        },
    }
}

/// One variant's calibrated run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Calibrated {
    /// The equivalence factor whose run is reported.
    pub s: f64,
    pub end: RunEnd,
    /// Simulations of this variant, the two bracket ends included.
    pub iterations: u32,
    /// |delta_soc| <= tolerance was reached. False when [s_low, s_high] holds no sign change of
    /// delta_soc, when max_iter ran out, or when delta_soc jumps across zero (the bracket closed
    /// without a point inside the tolerance); the run closest to delta_soc = 0 is reported then.
    pub calibrated: bool,
}

pub(crate) fn check_len(ends: &[RunEnd], n: usize) -> Result<()> {
    if ends.len() != n {
        return Err(Error::Internal(format!(
            "the simulator returned {} results for {n} variants",
            ends.len()
        )));
    }
    Ok(())
}

/// Finds, for every variant together, the s in [s_low, s_high] with |delta_soc(s)| within the
/// tolerance. delta_soc rises with s (a dearer electricity makes the ECMS spare the battery), but
/// only a sign change between the bracket ends is assumed. The search is regula falsi with the
/// Illinois modification, falling back to bisection when the bracket stops halving. Every round
/// simulates all variants still searching in one call of `sim` (the first round both bracket
/// ends, 2n variants).
pub fn calibrate(
    variants: &[Params],
    cal: &Calibrate,
    sim: &mut dyn FnMut(&[Params]) -> Result<Vec<RunEnd>>,
) -> Result<Vec<Calibrated>> {
    let n = variants.len();

    let mut first = Vec::with_capacity(2 * n);
    for p in variants {
        first.push(with_s(p, cal.s_low));
        first.push(with_s(p, cal.s_high));
    }
    let ends = if n == 0 { Vec::new() } else { sim(&first)? };
    check_len(&ends, 2 * n)?;
    let mut st: Vec<Search> = Vec::with_capacity(n);
    for (k, p) in variants.iter().enumerate() {
        st.push(Search::start(p, ends[2 * k], ends[2 * k + 1], cal));
    }
    loop {
        let active: Vec<usize> = (0..n).filter(|&k| !st[k].done).collect();
        if active.is_empty() {
            break;
        }
        let trial: Vec<f64> = active.iter().map(|&k| st[k].trial()).collect();
        let ps: Vec<Params> = active
            .iter()
            .zip(&trial)
            .map(|(&k, &s)| with_s(&variants[k], s))
            .collect();
        let ends = sim(&ps)?;
        check_len(&ends, ps.len())?;
        for ((&k, &c), end) in active.iter().zip(&trial).zip(&ends) {
            st[k].step(&variants[k], c, end, cal);
        }
    }
    Ok(st.into_iter().map(|s| s.best).collect())
}

/// `p` with the equivalence factor `s`.
fn with_s(p: &Params, s: f64) -> Params {
    let mut q = *p;
    q.s = s;
    q
}

/// A run's delta SoC: its end's SoC less the variant's initial one.
fn dsoc(p: &Params, e: &RunEnd) -> f64 {
    e.state.soc - p.soc_initial
}

/// One variant's search of [`calibrate`]: the bracket [a, b] with delta SoC ga and gb at its
/// ends, the Illinois side, the width mark and the best run so far.
struct Search {
    a: f64,
    ga: f64,
    b: f64,
    gb: f64,
    side: i8,
    mark: f64,
    since_mark: u32,
    best: Calibrated,
    best_abs: f64,
    done: bool,
}

impl Search {
    /// The search after the two bracket ends' runs `el` (at s_low) and `eh` (at s_high).
    fn start(p: &Params, el: RunEnd, eh: RunEnd, cal: &Calibrate) -> Search {
        let tol = cal.tolerance_delta_soc;
        let (fl, fh) = (dsoc(p, &el), dsoc(p, &eh));
        let low_best = fl.abs() <= fh.abs();
        let best = Calibrated {
            s: if low_best { cal.s_low } else { cal.s_high },
            end: if low_best { el } else { eh },
            iterations: 2,
            calibrated: fl.abs().min(fh.abs()) <= tol,
        };
        let done = best.calibrated || fl.signum() == fh.signum() || fl.is_nan() || fh.is_nan();
        Search {
            a: cal.s_low,
            ga: fl,
            b: cal.s_high,
            gb: fh,
            side: 0,
            mark: cal.s_high - cal.s_low,
            since_mark: 0,
            best,
            best_abs: fl.abs().min(fh.abs()),
            done: done || cal.max_iter <= 2,
        }
    }

    /// The next s to try: the secant's, or the bracket's middle when the secant falls outside
    /// it or the bracket stopped halving.
    fn trial(&self) -> f64 {
        let s = self;
        let secant = s.b - s.gb * (s.b - s.a) / (s.gb - s.ga);
        let (lo, hi) = (s.a.min(s.b), s.a.max(s.b));
        if s.since_mark >= 3 || !(secant > lo && secant < hi) {
            0.5 * (s.a + s.b)
        } else {
            secant
        }
    }

    /// Takes the run `end` at the trial s `c`: the best run, the bracket (Illinois) and
    /// whether the search is done.
    fn step(&mut self, p: &Params, c: f64, end: &RunEnd, cal: &Calibrate) {
        let tol = cal.tolerance_delta_soc;
        let s = self;
        let fc = dsoc(p, end);
        s.best.iterations += 1;
        if fc.abs() < s.best_abs || fc.abs() <= tol {
            s.best_abs = fc.abs();
            s.best.s = c;
            s.best.end = *end;
        }
        if fc.abs() <= tol {
            s.best.calibrated = true;
            s.done = true;
            return;
        }
        // Illinois: replace the end with the same sign; halve the kept end's value when it
        // was kept twice in a row.
        if fc.signum() == s.gb.signum() {
            s.b = c;
            s.gb = fc;
            if s.side == -1 {
                s.ga *= 0.5;
            }
            s.side = -1;
        } else {
            s.a = c;
            s.ga = fc;
            if s.side == 1 {
                s.gb *= 0.5;
            }
            s.side = 1;
        }
        let width = (s.b - s.a).abs();
        if width <= 0.5 * s.mark {
            s.mark = width;
            s.since_mark = 0;
        } else {
            s.since_mark += 1;
        }
        if s.best.iterations >= cal.max_iter || width <= 1e-9 * s.a.abs().max(1.0) {
            s.done = true;
        }
    }
}
