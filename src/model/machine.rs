//! The electric machine (MODEL.md "Electric machine"; excerpt 4.18 to 4.22).

use crate::maps::MachineMaps;

/// What the machine maps give at one speed (every candidate of a step runs the machine at the
/// same speed, so both paths look these up once per step): the twin of the kernel's
/// `MachineAtSpeed` (shaders/shared/machine.wgsl), the same members.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct MachineAtSpeed {
    pub w_rad_s: f64,
    /// T_mg_max(omega) (4.18), looked up at any speed (`within_limits_at` checks the speed).
    pub torque_max_nm: f64,
    /// The efficiency map's speed segment (`maps::segment`).
    pub efficiency_speed: (usize, f64),
}

impl MachineAtSpeed {
    pub fn new(maps: &MachineMaps, w_rad_s: f64) -> MachineAtSpeed {
        MachineAtSpeed {
            w_rad_s,
            torque_max_nm: maps.torque_curve.eval(w_rad_s),
            efficiency_speed: maps.efficiency.speed_segment(w_rad_s),
        }
    }

    /// Inside the envelope (4.18): |T| <= T_max(omega), omega <= omega_max.
    #[inline(always)]
    pub fn within_limits_at(&self, t_nm: f64, w_max: f64) -> bool {
        self.w_rad_s <= w_max && t_nm.abs() <= self.torque_max_nm
    }
}

/// Electric power at the machine terminals (W, > 0 draws from the battery):
/// motoring P = T omega / eta (4.21), generating P = T omega eta (4.22); at zero torque the
/// machine still spins with the wheels, and the inverter holding it there draws its drag loss
/// `drag_w` (4.21a).
pub fn electric_power_w(t_nm: f64, w_rad_s: f64, efficiency: f64, drag_w: f64) -> f64 {
    // `!(|T| > 0)`: zero, and NaN as the vector lanes decide it (cpu::simd::electric_power).
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    if !(t_nm.abs() > 0.0) {
        return drag_w;
    }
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
        assert!((electric_power_w(100.0, 200.0, 0.9, 50.0) - 20000.0 / 0.9).abs() < 1e-9);
        assert!((electric_power_w(-100.0, 200.0, 0.9, 50.0) + 18000.0).abs() < 1e-9);
        // Zero torque: the drag loss alone (4.21a), whatever the map's efficiency there.
        assert_eq!(electric_power_w(0.0, 200.0, 0.9, 50.0), 50.0);
        assert_eq!(electric_power_w(0.0, 0.0, 0.9, 0.0), 0.0);
    }
}
