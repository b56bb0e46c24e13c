// The structs the host shares with the kernels. Each is the twin of the Rust struct of the same
// name in src/layout.rs (same members, same order, 4-byte scalars only, explicit _pad members up
// to a multiple of 16 bytes); tests/gpu.rs `layouts_match_naga` checks the sizes and every
// member's name and offset. GpuParams and GpuAccum, and the constants both languages share, are
// generated from the record lists of src/records.rs (shared/records.wgsl, written by build.rs).

// #include "shared/records.wgsl"

// Rust twin: layout::GpuCurve1. A 1-D curve inside `tables`.
struct GpuCurve1 {
    x_off: u32,
    y_off: u32,
    n: u32,
    _pad0: u32,
}

// Rust twin: layout::GpuGrid2. A torque x speed grid inside `tables`, z row-major over torque.
struct GpuGrid2 {
    x_off: u32,
    nx: u32,
    y_off: u32,
    ny: u32,
    z_off: u32,
    // 1 / spacing of an evenly spaced torque axis, 0 otherwise (Grid2::x_uniform).
    x_inv_step: f32,
    // Per speed column j: (least, greatest) of the column at range_off + 2 j
    // (Grid2::column_range), a line (a, b) below it at floor_off + 2 j (Grid2::column_floor,
    // lowered for f32: layout::f32_floor).
    range_off: u32,
    floor_off: u32,
}

// Rust twin: layout::GpuCellR. The cell table's resistance columns inside `tables`: currents at
// current_off, column k over the SoC axis of GpuTables.ocv_v at r_charge_off + k n_soc and
// r_discharge_off + k n_soc; the cell's dynamics (R1, tau, M, gamma) and E_a / R of the
// resistances (4.31) over the same axis.
struct GpuCellR {
    current_off: u32,
    n_current: u32,
    r_charge_off: u32,
    r_discharge_off: u32,
    rc_r_off: u32,
    rc_tau_off: u32,
    hyst_v_off: u32,
    hyst_rate_off: u32,
    r_arrhenius_off: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

// Rust twin: layout::GpuTables. The powertrain's maps and control grid (a uniform).
struct GpuTables {
    fuel_gps: GpuGrid2,
    full_load: GpuCurve1,
    motoring: GpuCurve1,
    mg_efficiency: GpuGrid2,
    mg_torque_curve: GpuCurve1,
    ocv_v: GpuCurve1,
    cell_r: GpuCellR,
    gears_off: u32,
    n_gears: u32,
    n_split: u32,
    u_min: f32,
}

// Rust twin: layout::GpuStep. One cycle step (cycle::StepInput) and the distance around it.
struct GpuStep {
    dt_s: f32,
    v_mps: f32,
    a_mps2: f32,
    grade: f32,
    distance_m: f32,
    distance_end_m: f32,
    _pad0: f32,
    _pad1: f32,
}

// Rust twin: layout::GpuState. What carries over between dispatches (ecms::State); the SoC as
// Fixed (shared/fixed.wgsl).
struct GpuState {
    soc_hi: i32,
    soc_lo: u32,
    engine_on: u32,
    distance_m: f32,
    cell_temp_k: f32,
    v_rc_v: f32,
    hyst: f32,
    _pad: u32,
}

// Rust twin: layout::GpuChunk. The steps and variants one dispatch covers (a uniform).
struct GpuChunk {
    step_begin: u32,
    step_count: u32,
    n_variants: u32,
    record: u32,
    record_stride: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

// Largest finite f32: stands in for the +/- infinity of the Rust twins (f64::INFINITY), which
// WGSL has no literal for. Only feasibility decides, never the sentinel's value.
const F32_MAX: f32 = 3.40282347e38;

// Option<f32> of the Rust twins.
struct MaybeF32 {
    some: bool,
    value: f32,
}
