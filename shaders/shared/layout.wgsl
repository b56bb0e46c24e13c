// The structs the host shares with the kernels. Each is the twin of the Rust struct of the same
// name in src/layout.rs (same members, same order, 4-byte scalars only, explicit _pad members up
// to a multiple of 16 bytes); tests/gpu.rs `layouts_match_naga` checks the sizes and every
// member's name and offset. A member added to GpuParams or GpuAccum (generated on the Rust side
// from the parameter and accumulator lists) may need the _pad members below it resized.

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
    _pad1: u32,
    _pad2: u32,
}

// Rust twin: layout::GpuCellR. The cell table's resistance columns inside `tables`: currents at
// current_off, column k over the SoC axis of GpuTables.ocv_v at r_charge_off + k n_soc and
// r_discharge_off + k n_soc.
struct GpuCellR {
    current_off: u32,
    n_current: u32,
    r_charge_off: u32,
    r_discharge_off: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
    _pad3: u32,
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

// Rust twin: layout::GpuParams. Every Params field in Params order, then the VariantConsts.
struct GpuParams {
    mro_less_pack_kg: f32,
    max_laden_mass_kg: f32,
    pack_overhead_frac: f32,
    rolling_coeff: f32,
    f0_rest_n: f32,
    f1_n_per_mps: f32,
    f2_n_per_mps2: f32,
    wheel_radius_m: f32,
    wheel_inertia_kgm2: f32,
    gravity_mps2: f32,
    engine_inertia_kgm2: f32,
    idle_speed_rad_s: f32,
    engine_max_speed_rad_s: f32,
    start_penalty_g: f32,
    fuel_lhv_j_per_g: f32,
    fuel_density_kg_per_l: f32,
    front_final_drive: f32,
    front_efficiency: f32,
    mg_inertia_kgm2: f32,
    mg_max_speed_rad_s: f32,
    rear_final_drive: f32,
    rear_efficiency: f32,
    mg_drag_iron_w: f32,
    mg_drag_mech_w: f32,
    n_series: f32,
    n_parallel: f32,
    cell_capacity_ah: f32,
    cell_mass_kg: f32,
    cell_max_discharge_a: f32,
    cell_max_charge_a: f32,
    pack_max_current_a: f32,
    soc_min: f32,
    soc_max: f32,
    soc_initial: f32,
    cell_v_min: f32,
    cell_v_max: f32,
    cell_temp_k: f32,
    aux_power_w: f32,
    dcdc_efficiency: f32,
    c_nom: f32,
    t_nom_k: f32,
    eol_loss_pct: f32,
    s: f32,
    alpha_g_per_ah: f32,
    kp: f32,
    soc_ref_start: f32,
    soc_ref_end: f32,
    s_floor: f32,
    perf_soc: f32,
    perf_tyre_friction: f32,
    perf_front_load_share: f32,
    // VariantConsts
    mass_kg: f32,
    f0_n: f32,
    sigma_marginal_max: f32,
    m_app_ev_kg: f32,
    q_pack_ah: f32,
    i_discharge_max_a: f32,
    i_charge_max_a: f32,
    rate_nom: f32,
    cycle_distance_m: f32,
    // soc_min and soc_max as Fixed (shared/fixed.wgsl).
    soc_min_hi: i32,
    soc_min_lo: u32,
    soc_max_hi: i32,
    soc_max_lo: u32,
}

// Rust twin: layout::GpuState. What carries over between dispatches (ecms::State); the SoC as
// Fixed (shared/fixed.wgsl).
struct GpuState {
    soc_hi: i32,
    soc_lo: u32,
    engine_on: u32,
    distance_m: f32,
}

// Rust twin: layout::GpuAccum. One chunk's partial sums (ecms::Accum), started from zero (a
// `min` quantity from NO_FIRE_M).
struct GpuAccum {
    fuel_g: f32,
    batt_j: f32,
    chem_j: f32,
    wheel_pos_j: f32,
    wheel_neg_j: f32,
    regen_j: f32,
    brake_j: f32,
    ah_cell: f32,
    ah_eff_cell: f32,
    peak_c_rate: f32,
    unmet_steps: u32,
    engine_starts: u32,
    // Distance at the start of the chunk's first fuel-burning step; NO_FIRE_M when none.
    fire_m: f32,
    // The lowest SoC at a step's end; NO_FIRE_M when the chunk ran no step.
    soc_lowest: f32,
    _pad0: u32,
    _pad1: u32,
}

// GpuAccum::fire_m of a chunk that burnt no fuel (ecms::NO_FIRE_M).
const NO_FIRE_M: f32 = 3.0e38;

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

// Bit 31 of a decision record: the step was unmet (run::UNMET_BIT).
const UNMET_BIT: u32 = 0x80000000u;

// Largest finite f32: stands in for the +/- infinity of the Rust twins (f64::INFINITY), which
// WGSL has no literal for. Only feasibility decides, never the sentinel's value.
const F32_MAX: f32 = 3.40282347e38;

// Option<f32> of the Rust twins.
struct MaybeF32 {
    some: bool,
    value: f32,
}
