//! Ah-throughput aging of the graphite/LiFePO4 cell (MODEL.md "Aging"; Wang et al., J. Power
//! Sources 196 (2011) 3942, cycle-life fit of the A123 26650 cell).
//!
//! Throughput convention (`aging.throughput_directions`): 2, charge moved in both directions
//! counts, A = sum |I_cell| dt / 3600, so one equivalent full cycle moves 2 Q_cell; 1, the charge
//! drawn only, as Wang et al. count it (`ecms::aged_share`).

/// Gas constant (J/(mol K)).
pub const R_GAS: f64 = 8.314;
/// C-rates at which Wang et al. fitted the pre-exponential factor B, and B there.
pub const B_C_RATES: [f64; 4] = [0.5, 2.0, 6.0, 10.0];
pub const B_VALUES: [f64; 4] = [31630.0, 21681.0, 12934.0, 15512.0];
/// The C-rates (C) Wang et al. fitted the law over; outside them B(c) is held at its end value.
pub const FIT_C_RATE: (f64, f64) = (B_C_RATES[0], B_C_RATES[3]);
/// The cell temperatures (°C) of the cycle-life tests the law was fitted to; outside them the
/// Arrhenius term is an extrapolation.
pub const FIT_TEMP_C: (f64, f64) = (15.0, 60.0);
/// Throughput exponent z of the law.
pub const Z: f64 = 0.55;

/// Pre-exponential factor B(c): piecewise linear between the fitted C-rates, clamped outside
/// (below 0.5 C and above 10 C the end values hold).
pub fn b_factor(c_rate: f64) -> f64 {
    if c_rate <= B_C_RATES[0] {
        return B_VALUES[0];
    }
    for k in 0..3 {
        if c_rate <= B_C_RATES[k + 1] {
            let t = (c_rate - B_C_RATES[k]) / (B_C_RATES[k + 1] - B_C_RATES[k]);
            return B_VALUES[k] + t * (B_VALUES[k + 1] - B_VALUES[k]);
        }
    }
    B_VALUES[3]
}

/// The rate term B(c) exp(-(31700 - 370.3 c) / (R T)) of Q_loss[%] = that x A^0.55.
pub fn rate_term(c_rate: f64, temp_k: f64) -> f64 {
    b_factor(c_rate) * (-(31700.0 - 370.3 * c_rate) / (R_GAS * temp_k)).exp()
}

/// The largest marginal severity of a current of C-rate 0 to `c_max` at `temp_k` (the nominal
/// rate term `rate_nom`): d(c sigma(c)) / dc = sigma(c) (1 + (c / z) (B'(c) / B(c) + k)), with
/// k = 370.3 / (R T), the aging price of one more amp of a current at c. Evaluated at 401
/// C-rates over [0, c_max] and at both sides of every fitted C-rate inside it, plus 1 %: on
/// each segment of B the expression is smooth (a line times an exponential, its curvature far
/// below what 1 % covers at these spacings), and the margin covers what the sampling misses.
/// The last few results are kept per thread: every variant of a batch asks, and most share
/// their charge limit and temperature.
pub fn max_marginal_severity(c_max: f64, temp_k: f64, rate_nom: f64) -> f64 {
    let key = [c_max, temp_k, rate_nom].map(f64::to_bits);
    let kept = MARGINALS.get();
    if let Some(&(_, m)) = kept.iter().find(|(k, _)| *k == key) {
        return m;
    }
    let m = marginal_severity_bound(c_max, temp_k, rate_nom);
    let mut next = [(key, m); 4];
    next[1..].copy_from_slice(&kept[..3]);
    MARGINALS.set(next);
    m
}

thread_local! {
    /// The last bounds `max_marginal_severity` computed on this thread, newest first (an unused
    /// entry's keys are all-ones NaNs, which no call passes).
    static MARGINALS: std::cell::Cell<[([u64; 3], f64); 4]> =
        const { std::cell::Cell::new([([u64::MAX; 3], f64::NAN); 4]) };
}

fn marginal_severity_bound(c_max: f64, temp_k: f64, rate_nom: f64) -> f64 {
    let c_max = c_max.max(0.0);
    let k = 370.3 / (R_GAS * temp_k);
    let marginal = |c: f64, slope: f64| {
        let sigma = (rate_term(c, temp_k) / rate_nom).powf(1.0 / Z);
        sigma * (1.0 + c / Z * (slope / b_factor(c) + k))
    };
    // The slope of B on the segment holding c (0 on the clamped ends); `right` picks the
    // segment above a fitted C-rate.
    let slope = |c: f64, right: bool| {
        for i in 0..B_C_RATES.len() - 1 {
            let (a, b) = (B_C_RATES[i], B_C_RATES[i + 1]);
            if (c > a || (right && c == a)) && (c < b || (!right && c == b)) {
                return (B_VALUES[i + 1] - B_VALUES[i]) / (b - a);
            }
        }
        0.0
    };
    let mut best: f64 = 0.0;
    for i in 0..=400 {
        let c = c_max * i as f64 / 400.0;
        best = best.max(marginal(c, slope(c, false)));
    }
    for &c in B_C_RATES.iter().filter(|&&c| c <= c_max) {
        best = best
            .max(marginal(c, slope(c, false)))
            .max(marginal(c, slope(c, true)));
    }
    best * 1.01
}

/// Capacity loss (%) after throughput A (Ah) at constant (c, T).
pub fn capacity_loss_pct(c_rate: f64, temp_k: f64, ah: f64) -> f64 {
    rate_term(c_rate, temp_k) * ah.powf(Z)
}

/// Gamma(c, T): the Ah-throughput to end of life (capacity loss `eol_pct`) at constant (c, T):
/// [eol / (B exp(-Ea / (R T)))]^(1 / z).
pub fn gamma_ah(c_rate: f64, temp_k: f64, eol_pct: f64) -> f64 {
    (eol_pct / rate_term(c_rate, temp_k)).powf(1.0 / Z)
}

/// Severity factor sigma(c, T) = Gamma_nom / Gamma(c, T) (Onori, Rizzoni et al.).
/// Since Gamma ~ rate_term^(-1/z), sigma = (rate_term(c, T) / rate_term(c_nom, T_nom))^(1/z);
/// the EOL threshold cancels.
pub fn severity(c_rate: f64, temp_k: f64, c_nom: f64, t_nom_k: f64) -> f64 {
    (rate_term(c_rate, temp_k) / rate_term(c_nom, t_nom_k)).powf(1.0 / Z)
}

/// Calendar aging of the A123 Nanophosphate LiFePO4/C cell (Swierczynski, Stroe, Stan,
/// Teodorescu, Kaer, IEEE Trans. Ind. Appl. 51 (2015) 3453; its parameters as TUM's SimSES
/// carries them, model "CLFP_Goebel"):
/// Q_loss,cal [%] = (b1 SoC%^b2 + b3) (b4 T_C^b5 + b6) t^b7, SoC in percent, T in degrees C,
/// t in months (MODEL.md "Battery life under daily use", (A.1)).
pub const CAL_B: [f64; 7] = [0.019, 0.823, 0.5195, 3.258e-9, 5.087, 0.295, 0.8];
/// The temperature range (degrees C) the calendar law is evaluated in: outside it the end value
/// holds (the law's T^b5 is undefined below 0 degrees C; its tests ran up to 60).
pub const CAL_TEMP_C: [f64; 2] = [0.0, 60.0];

/// The calendar law's rate (b1 SoC%^b2 + b3) (b4 T_C^b5 + b6): loss in % per month^b7, at rest
/// SoC `soc` (0..1) and cell temperature `temp_k`.
pub fn calendar_rate(soc: f64, temp_k: f64) -> f64 {
    let b = CAL_B;
    let t_c = (temp_k - 273.15).clamp(CAL_TEMP_C[0], CAL_TEMP_C[1]);
    let soc_pct = (soc * 100.0).clamp(0.0, 100.0);
    (b[0] * soc_pct.powf(b[1]) + b[2]) * (b[3] * t_c.powf(b[4]) + b[5])
}

/// Calendar capacity loss (%) after `months` at rest at (soc, T) (A.1).
pub fn calendar_loss_pct(soc: f64, temp_k: f64, months: f64) -> f64 {
    calendar_rate(soc, temp_k) * months.max(0.0).powf(CAL_B[6])
}

/// How calendar and cycle aging combine into one capacity loss.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Combine {
    /// One shared state, the capacity lost (A.4): both laws describe the loss of cyclable lithium
    /// (to the growing SEI), so each adds loss at the rate its own law has at the loss already
    /// reached, dQ/dt = g_cal(Q) + g_cyc(Q), the equivalent-time rule used for changing stress.
    /// It lies between the two bounds below.
    Shared,
    /// The sum of the two losses (A.2), the usual superposition (Schmalstieg et al., J. Power
    /// Sources 257 (2014) 325, add their calendar and cycle laws, and TUM's SimSES adds its
    /// calendar and cyclic losses, each from its own accumulated loss). Wang's cycle tests ran for
    /// months, so the calendar loss inside their fit is small beside the cycle loss it fits.
    /// Each law starts on its own steep early part, so the sum leans pessimistic.
    Sum,
    /// The larger of the two total losses (A.3), the shorter of the two lives: an optimistic
    /// bound, as if one mechanism (lithium lost to the growing SEI) drove both. (SimSES's "max"
    /// is another rule: the larger of the two increments at each step.)
    Max,
}

/// Years to the capacity loss `eol_pct` under calendar aging at rate `cal_rate`
/// (`calendar_rate`) and cycle aging of `ah_eff_per_year` severity-weighted Ah a year at Wang's
/// nominal rate term `rate_nom`:
/// - (A.2) Sum: the y with cal_rate (12 y)^b7 + rate_nom (A_year y)^z = eol. Both terms rise
///   with y, so the root lies below either life alone and bisection finds it.
/// - (A.3) Max: the sooner of the two lives, calendar (eol / cal_rate)^(1/b7) / 12 and cycle
///   Gamma_nom / A_year.
/// - (A.4) Shared: y = integral from 0 to eol of dQ / (g_cal(Q) + g_cyc(Q)), where a law
///   Q = K y^a has the rate g(Q) = a K^(1/a) Q^(1 - 1/a) at loss Q (K_cal = cal_rate 12^b7,
///   a = b7; K_cyc = rate_nom A_year^z, a = z). With one term alone it gives that law's life.
pub fn years_to_eol(
    cal_rate: f64,
    ah_eff_per_year: f64,
    rate_nom: f64,
    eol_pct: f64,
    combine: Combine,
) -> f64 {
    let cycle_years = if ah_eff_per_year > 0.0 {
        (eol_pct / rate_nom).powf(1.0 / Z) / ah_eff_per_year
    } else {
        f64::INFINITY
    };
    let calendar_years = if cal_rate > 0.0 {
        (eol_pct / cal_rate).powf(1.0 / CAL_B[6]) / 12.0
    } else {
        f64::INFINITY
    };
    let mut hi = cycle_years.min(calendar_years);
    // One law alone (the other's life infinite): every combination is that law's own life.
    let one_law = !cycle_years.is_finite() || !calendar_years.is_finite();
    if combine == Combine::Max || one_law {
        return hi;
    }
    if combine == Combine::Shared {
        return shared_state_years(
            (cal_rate * 12f64.powf(CAL_B[6]), CAL_B[6]),
            (rate_nom * ah_eff_per_year.powf(Z), Z),
            eol_pct,
        );
    }
    let loss =
        |y: f64| cal_rate * (12.0 * y).powf(CAL_B[6]) + rate_nom * (ah_eff_per_year * y).powf(Z);
    let mut lo = 0.0;
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if mid <= lo || mid >= hi {
            break;
        }
        if loss(mid) < eol_pct {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// (A.4): the years to `eol_pct` of dQ/dt = sum of a K^(1/a) Q^(1 - 1/a) over the laws (K, a),
/// a law with K = 0 adding nothing. The integrand 1 / (dQ/dt) is 0 at Q = 0 and rises as a power
/// of Q; with Q = eol x^4 it becomes a smooth power of x, integrated by the midpoint rule.
fn shared_state_years(cal: (f64, f64), cyc: (f64, f64), eol_pct: f64) -> f64 {
    let rate = |(k, a): (f64, f64), q: f64| {
        if k > 0.0 {
            a * k.powf(1.0 / a) * q.powf(1.0 - 1.0 / a)
        } else {
            0.0
        }
    };
    const N: usize = 4096;
    let mut years = 0.0;
    for i in 0..N {
        let x = (i as f64 + 0.5) / N as f64;
        let q = eol_pct * x.powi(4);
        years += 4.0 * eol_pct * x.powi(3) / (rate(cal, q) + rate(cyc, q));
    }
    years / N as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn b_interpolation() {
        assert_eq!(b_factor(0.1), 31630.0);
        assert_eq!(b_factor(0.5), 31630.0);
        // Halfway from 2 C to 6 C: (21681 + 12934) / 2 = 17307.5.
        assert!((b_factor(4.0) - 17307.5).abs() < 1e-9);
        assert_eq!(b_factor(10.0), 15512.0);
        assert_eq!(b_factor(15.0), 15512.0);
    }

    #[test]
    fn gamma_by_hand() {
        // c = 1, T = 298.15 K: B = 31630 + (0.5/1.5)(21681 - 31630) = 28313.667;
        // Ea = 31700 - 370.3 = 31329.7 J/mol; Ea/(R T) = 31329.7 / 2478.819 = 12.6390;
        // exp(-12.6390) = 3.2432e-6; rate = 0.091826 %/Ah^0.55;
        // Gamma = (20 / 0.091826)^(1/0.55) = 217.80^1.81818 = 17,825 Ah (about 3,875
        // equivalent full cycles of a 2.3 Ah cell counted both ways).
        let b = 31630.0 + (0.5 / 1.5) * (21681.0 - 31630.0);
        let x: f64 = 31329.7 / (8.314 * 298.15);
        let rate = b * (-x).exp();
        let hand = (20.0 / rate).powf(1.0 / 0.55);
        let g = gamma_ah(1.0, 298.15, 20.0);
        assert!((g - hand).abs() / hand < 1e-12);
        assert!((g - 17_825.0).abs() < 5.0, "{g}");
        // The loss law at A = Gamma gives back the EOL threshold.
        assert!((capacity_loss_pct(1.0, 298.15, g) - 20.0).abs() < 1e-9);
    }

    #[test]
    fn severity_is_one_at_nominal_and_grows_with_heat() {
        assert!((severity(1.0, 298.15, 1.0, 298.15) - 1.0).abs() < 1e-12);
        assert!(severity(1.0, 318.15, 1.0, 298.15) > 1.0);
        // sigma = Gamma_nom / Gamma.
        let s = severity(5.0, 308.15, 1.0, 298.15);
        let r = gamma_ah(1.0, 298.15, 20.0) / gamma_ah(5.0, 308.15, 20.0);
        assert!((s - r).abs() / r < 1e-12);
    }

    #[test]
    fn calendar_law_by_hand() {
        // (0.019 x 50^0.823 + 0.5195)(3.258e-9 x 25^5.087 + 0.295) 166^0.8 = 20.026 % (Python,
        // double precision): the law's 166-month life to 80 % at 25 degrees C and SoC 0.5.
        let l = calendar_loss_pct(0.5, 298.15, 166.0);
        assert!((l - 20.026171490293383).abs() < 1e-9, "{l}");
        // At SoC 0.95 and 25 degrees C: 115.758 months to 20 %.
        let r = calendar_rate(0.95, 298.15);
        let months = (20.0 / r).powf(1.0 / CAL_B[6]);
        assert!((months - 115.75807713990164).abs() < 1e-6, "{months}");
        // Fuller and warmer age faster; below 0 degrees C the 0-degree value holds.
        assert!(calendar_rate(0.9, 298.15) > calendar_rate(0.3, 298.15));
        assert!(calendar_rate(0.5, 318.15) > calendar_rate(0.5, 298.15));
        assert_eq!(calendar_rate(0.5, 253.15), calendar_rate(0.5, 273.15));
        assert_eq!(calendar_loss_pct(0.5, 298.15, 0.0), 0.0);
    }

    #[test]
    fn combined_life_by_hand() {
        let rate_nom = rate_term(1.0, 298.15);
        let cal = calendar_rate(0.95, 298.15);
        let gamma = gamma_ah(1.0, 298.15, 20.0);
        let per_year = gamma / 25.0; // 25 years of cycle life alone
        let cal_alone = (20.0 / cal).powf(1.0 / CAL_B[6]) / 12.0;
        assert!((cal_alone - 115.75807713990164 / 12.0).abs() < 1e-6);
        // Max: the sooner life, here the calendar's 9.65 years; with a 5-year cycle life, that.
        let y = years_to_eol(cal, per_year, rate_nom, 20.0, Combine::Max);
        assert!((y - cal_alone).abs() < 1e-12 * cal_alone, "{y}");
        let y5 = years_to_eol(cal, gamma / 5.0, rate_nom, 20.0, Combine::Max);
        assert!((y5 - 5.0).abs() < 1e-9, "{y5}");
        // Sum: the losses add to the EOL loss at the root, below either life.
        let y = years_to_eol(cal, per_year, rate_nom, 20.0, Combine::Sum);
        assert!(y > 0.0 && y < cal_alone, "{y} vs {cal_alone}");
        let loss = calendar_loss_pct(0.95, 298.15, 12.0 * y)
            + capacity_loss_pct(1.0, 298.15, per_year * y);
        assert!((loss - 20.0).abs() < 1e-9, "{loss}");
        // Shared (A.4): between the two bounds; the integral computed independently (Python,
        // midpoint rule on 20000 points of Q = 20 x^4) gives 6.745877 years.
        let ys = years_to_eol(cal, per_year, rate_nom, 20.0, Combine::Shared);
        assert!((ys - 6.745877130006078).abs() < 1e-5, "{ys}");
        assert!(y < ys && ys < cal_alone);
        // Either term alone gives back its own life, whichever the combination.
        for c in [Combine::Max, Combine::Sum, Combine::Shared] {
            let yc = years_to_eol(0.0, per_year, rate_nom, 20.0, c);
            assert!((yc - 25.0).abs() < 1e-6 * 25.0, "{c:?}: {yc}");
            let y = years_to_eol(cal, 0.0, rate_nom, 20.0, c);
            assert!((y - cal_alone).abs() < 1e-6 * cal_alone, "{c:?}: {y}");
            assert!(years_to_eol(0.0, 0.0, rate_nom, 20.0, c).is_infinite());
        }
    }

    #[test]
    fn the_marginal_severity_bounds_every_finite_difference() {
        // The aging price of one more amp, (c2 sigma(c2) - c1 sigma(c1)) / (c2 - c1), over a fine
        // scan of the charge C-rates, never exceeds the bound; the bound is within 2 % of the
        // largest difference (it adds 1 %).
        for (c_max, t) in [(4.35, 298.15), (1.0, 278.15), (12.0, 318.15)] {
            let nom = rate_term(1.0, 298.15);
            let m = max_marginal_severity(c_max, t, nom);
            let cs = |c: f64| c * (rate_term(c, t) / nom).powf(1.0 / Z);
            let n = 100_000;
            let mut worst: f64 = 0.0;
            for i in 0..n {
                let (a, b) = (
                    c_max * i as f64 / n as f64,
                    c_max * (i + 1) as f64 / n as f64,
                );
                worst = worst.max((cs(b) - cs(a)) / (b - a));
            }
            assert!(worst <= m, "{c_max} {t}: {worst} > {m}");
            assert!(worst >= m / 1.02, "{c_max} {t}: {worst} vs {m}");
        }
    }
}
