// The engine: the twins of src/model/engine.rs (MODEL.md "Engine", "Kinematics"; 4.8, 4.17).
// The maps are the `GpuTables` uniform `header` the kernel declares.

// Where an engaged engine runs for a kinematic crank speed (4.8): at that speed, or at idle
// through a slipping clutch below idle when slip is allowed (launch); none when out of range.
fn operating_speed_rad_s(w_kin: f32, idle: f32, max: f32, slip_allowed: bool) -> MaybeF32 {
    if w_kin > max {
        return MaybeF32(false, 0.0);
    } else if w_kin >= idle {
        return MaybeF32(true, w_kin);
    } else if slip_allowed {
        return MaybeF32(true, idle);
    }
    return MaybeF32(false, 0.0);
}

// What the engine maps give at one speed: every candidate of a gear runs the engine at the same
// speed, so the kernel looks these up once per gear.
struct EngineAtSpeed {
    full_load_nm: f32,
    motoring_nm: f32,
    fuel_speed: Segment,
}

fn engine_at_speed(w_rad_s: f32) -> EngineAtSpeed {
    return EngineAtSpeed(
        curve1_eval(header.full_load, w_rad_s),
        curve1_eval(header.motoring, w_rad_s),
        segment(header.fuel_gps.y_off, header.fuel_gps.ny, w_rad_s),
    );
}

// Fuel rate (g/s) of an engaged engine (4.17) at a speed looked up by engine_at_speed; none above
// the full-load curve or below the motoring curve; T < 0 is motoring: fuel cut.
fn fuel_rate_at(t_nm: f32, e: EngineAtSpeed) -> MaybeF32 {
    if t_nm > e.full_load_nm {
        return MaybeF32(false, 0.0);
    }
    if t_nm < 0.0 {
        return MaybeF32(t_nm >= e.motoring_nm, 0.0);
    }
    let g = header.fuel_gps;
    let st = grid2_torque_segment(g, t_nm);
    return MaybeF32(true, max(grid2_at(g, st, e.fuel_speed), 0.0));
}
