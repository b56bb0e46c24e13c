//! The electric machine (MODEL.md "Electric machine"; excerpt 4.18 to 4.22).

/// Electric power at the machine terminals (W, > 0 draws from the battery):
/// motoring P = T omega / eta (4.21), generating P = T omega eta (4.22); zero torque draws nothing.
pub fn electric_power_w(t_nm: f64, w_rad_s: f64, efficiency: f64) -> f64 {
    let p_mech = t_nm * w_rad_s;
    if p_mech > 0.0 {
        p_mech / efficiency
    } else {
        p_mech * efficiency
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn power_by_hand() {
        // 100 N m at 200 rad/s = 20 kW mechanical; at eta 0.9: 22.22 kW drawn when motoring,
        // 18 kW returned when generating.
        assert!((electric_power_w(100.0, 200.0, 0.9) - 20000.0 / 0.9).abs() < 1e-9);
        assert!((electric_power_w(-100.0, 200.0, 0.9) + 18000.0).abs() < 1e-9);
        assert_eq!(electric_power_w(0.0, 200.0, 0.9), 0.0);
    }
}
