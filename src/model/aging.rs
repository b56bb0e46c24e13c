//! Ah-throughput aging of the graphite/LiFePO4 cell (MODEL.md "Aging"; Wang et al., J. Power
//! Sources 196 (2011) 3942, cycle-life fit of the A123 26650 cell).
//!
//! Throughput convention: charge moved in both directions counts, A = sum |I_cell| dt / 3600,
//! so one equivalent full cycle moves 2 Q_cell.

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
}
