// Map lookups, the twins of src/maps.rs: segment, Curve1::eval (curve1_eval), Grid2::eval_at_speed
// (grid2_at, with the torque segment from grid2_torque_segment). Lookups clamp at the axis ends and
// never extrapolate. Every table is a stretch of the global f32 array `tables`, which the kernel
// declares; a map is named by its offsets (naga rejects pointers to storage buffers as function
// arguments, so the functions index the global array).

// Twin of the (usize, f64) maps::segment returns.
struct Segment {
    i: u32,
    t: f32,
}

// Twin of maps::segment over the axis tables[off .. off + n]: the largest i in [0, n-2] with
// axis[i] <= x (0 below the axis) and t = (x - axis[i]) / (axis[i+1] - axis[i]) in [0, 1], by the
// same halving bracket [lo, hi].
fn segment(off: u32, n: u32, x: f32) -> Segment {
    if n < 2u {
        return Segment(0u, 0.0);
    }
    var lo = 0u;
    var hi = n - 1u;
    loop {
        if hi - lo <= 1u {
            break;
        }
        let mid = (lo + hi) / 2u;
        if tables[off + mid] <= x {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let a0 = tables[off + lo];
    let a1 = tables[off + lo + 1u];
    let t = (x - a0) / (a1 - a0);
    return Segment(lo, clamp(t, 0.0, 1.0));
}

// Twin of maps::segment_uniform: the segment of an evenly spaced axis of n points from x0,
// computed rather than searched.
fn segment_uniform(x0: f32, inv_step: f32, n: u32, x: f32) -> Segment {
    if n < 2u {
        return Segment(0u, 0.0);
    }
    let u = (x - x0) * inv_step;
    let last = f32(n - 2u);
    if u >= last + 1.0 {
        return Segment(n - 2u, 1.0);
    }
    if !(u > 0.0) {
        return Segment(0u, 0.0);
    }
    let i = min(floor(u), last);
    return Segment(u32(i), clamp(u - i, 0.0, 1.0));
}

// The torque segment of a grid (Grid2::eval_at_speed): computed on an evenly spaced axis, else
// searched.
fn grid2_torque_segment(g: GpuGrid2, x: f32) -> Segment {
    if g.x_inv_step > 0.0 {
        return segment_uniform(tables[g.x_off], g.x_inv_step, g.nx, x);
    }
    return segment(g.x_off, g.nx, x);
}

// Twin of Curve1::eval: linear interpolation, clamped to the end values.
fn curve1_eval(c: GpuCurve1, x: f32) -> f32 {
    let s = segment(c.x_off, c.n, x);
    let y0 = tables[c.y_off + s.i];
    let y1 = tables[c.y_off + s.i + 1u];
    return y0 + s.t * (y1 - y0);
}

// Bilinear at (torque, speed) from the two axes' segments, each coordinate clamped to its axis:
// the twin of Grid2::eval_at_speed (a caller that looks up many torques at one speed finds the
// speed segment once).
fn grid2_at(g: GpuGrid2, sx: Segment, sy: Segment) -> f32 {
    let ny = g.ny;
    let z00 = tables[g.z_off + sx.i * ny + sy.i];
    let z01 = tables[g.z_off + sx.i * ny + sy.i + 1u];
    let z10 = tables[g.z_off + (sx.i + 1u) * ny + sy.i];
    let z11 = tables[g.z_off + (sx.i + 1u) * ny + sy.i + 1u];
    let lo = z00 + sy.t * (z01 - z00);
    let hi = z10 + sy.t * (z11 - z10);
    return lo + sx.t * (hi - lo);
}

// Twin of MachineMaps::efficiency_at: the map is over |T| when its torque axis starts at >= 0,
// else over signed T.
fn efficiency_at(efficiency: GpuGrid2, t_nm: f32, w_rad_s: f32) -> f32 {
    return efficiency_at_speed(
        efficiency,
        t_nm,
        segment(efficiency.y_off, efficiency.ny, w_rad_s),
    );
}

// efficiency_at with the speed segment already found.
fn efficiency_at_speed(efficiency: GpuGrid2, t_nm: f32, sw: Segment) -> f32 {
    let t = select(t_nm, abs(t_nm), tables[efficiency.x_off] >= 0.0);
    return grid2_at(efficiency, grid2_torque_segment(efficiency, t), sw);
}
