//! The engine (MODEL.md "Engine", "Kinematics"; excerpt 4.8, 4.17).

use crate::maps::EngineMaps;

/// What the engine maps give at one speed (the splits of one gear share the engine's speed):
/// the twin of the kernel's `EngineAtSpeed` (shaders/shared/engine.wgsl), the same members.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct EngineAtSpeed {
    pub full_load_nm: f64,
    pub motoring_nm: f64,
    /// The fuel map's speed segment (`maps::segment`).
    pub fuel_speed: (usize, f64),
}

impl EngineAtSpeed {
    pub fn new(maps: &EngineMaps, w_rad_s: f64) -> EngineAtSpeed {
        EngineAtSpeed {
            full_load_nm: maps.full_load.eval(w_rad_s),
            motoring_nm: maps.motoring.eval(w_rad_s),
            fuel_speed: maps.fuel_gps.speed_segment(w_rad_s),
        }
    }
}

/// Where an engaged engine runs for a kinematic crank speed: at that speed, or at idle through a
/// slipping clutch when below idle and slipping is allowed (launch). None when the speed is out
/// of range (above the maximum, or below idle without slip).
pub fn operating_speed_rad_s(w_kin: f64, idle: f64, max: f64, slip_allowed: bool) -> Option<f64> {
    if w_kin > max {
        None
    } else if w_kin >= idle {
        Some(w_kin)
    } else if slip_allowed {
        Some(idle)
    } else {
        None
    }
}

/// Fuel rate (g/s) of an engaged engine at brake torque T (4.17), or None when the point is
/// infeasible: above the full-load curve, or below the motoring (drag) curve. T < 0 is motoring:
/// fuel cut, zero fuel. The speed-only work is the caller's: the full-load and motoring torques
/// at omega and the fuel map's speed segment (one engine speed per gear and step, shared by all
/// splits; `ecms::step_consts`).
pub fn fuel_rate_at(
    maps: &EngineMaps,
    t_nm: f64,
    t_max_nm: f64,
    t_motoring_nm: f64,
    speed_segment: (usize, f64),
) -> Option<f64> {
    if t_nm > t_max_nm {
        return None;
    }
    if t_nm < 0.0 {
        return if t_nm >= t_motoring_nm {
            Some(0.0)
        } else {
            None
        };
    }
    Some(maps.fuel_gps.eval_at_speed(t_nm, speed_segment).max(0.0))
}
