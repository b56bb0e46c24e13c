// The electric machine: the twins of src/model/machine.rs (MODEL.md "Electric machine";
// 4.18 to 4.22).

// Terminal power (W, > 0 draws): motoring T omega / eta (4.21), generating T omega eta (4.22).
fn electric_power_w(t_nm: f32, w_rad_s: f32, efficiency: f32, drag_w: f32) -> f32 {
    // Zero torque (4.21a): the drag loss.
    if !(abs(t_nm) > 0.0) {
        return drag_w;
    }
    let p_mech = t_nm * w_rad_s;
    if p_mech > 0.0 {
        return p_mech / efficiency;
    }
    return p_mech * efficiency;
}

// What the machine maps give at one speed: every candidate of a step runs the machine at the
// same speed, so the kernel looks these up once per step.
struct MachineAtSpeed {
    w_rad_s: f32,
    torque_max_nm: f32,
    efficiency_speed: Segment,
}

fn machine_at_speed(w_rad_s: f32) -> MachineAtSpeed {
    return MachineAtSpeed(
        w_rad_s,
        curve1_eval(header.mg_torque_curve, w_rad_s),
        segment(header.mg_efficiency.y_off, header.mg_efficiency.ny, w_rad_s),
    );
}

// Inside the envelope (4.18) at a speed looked up by machine_at_speed: |T| <= T_max(omega),
// omega <= omega_max.
fn within_limits_at(m: MachineAtSpeed, t_nm: f32, w_max: f32) -> bool {
    return m.w_rad_s <= w_max && abs(t_nm) <= m.torque_max_nm;
}
