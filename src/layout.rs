//! The bytes the host and the WGSL kernels share: `#[repr(C)]` Pod structs, each the twin of a
//! WGSL struct of the same name in `shaders/shared/layout.wgsl`.
//!
//! Rules (the WGSL side states the same):
//! - only 4-byte scalars (`f32`, `u32`), so the WGSL alignment of every member is 4 and the Rust
//!   and WGSL offsets agree member by member;
//! - every struct a size that is a multiple of 16 bytes, with the gap filled by explicit `_pad`
//!   fields (uniform buffers require it for nested structs, and it keeps storage array strides
//!   equal to `size_of`);
//! - a `const` size assert under every struct, so a drift fails to compile; the test
//!   `layouts_match_naga` in tests/gpu.rs also asks naga for the WGSL sizes.
//!
//! Every f32 here is computed on the host in f64 and cast once.

use bytemuck::{Pod, Zeroable};

use crate::cycle::StepInput;
use crate::design::Powertrain;
use crate::ecms::VariantConsts;
use crate::params::Params;

/// A 1-D curve inside the table array: x at `x_off..x_off + n`, y at `y_off..y_off + n`.
/// WGSL twin: `GpuCurve1` (shaders/shared/layout.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct GpuCurve1 {
    pub x_off: u32,
    pub y_off: u32,
    pub n: u32,
    pub _pad0: u32,
}
const _: () = assert!(std::mem::size_of::<GpuCurve1>() == 16);

/// A 2-D grid inside the table array: torque axis `x_off..x_off + nx`, speed axis
/// `y_off..y_off + ny`, values `z_off..z_off + nx * ny` (row-major over torque, as `Grid2::z`);
/// `x_inv_step` is `Grid2::x_uniform`'s 1 / spacing (0 when the torque axis is not evenly spaced).
/// WGSL twin: `GpuGrid2` (shaders/shared/layout.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct GpuGrid2 {
    pub x_off: u32,
    pub nx: u32,
    pub y_off: u32,
    pub ny: u32,
    pub z_off: u32,
    pub x_inv_step: f32,
    pub _pad1: u32,
    pub _pad2: u32,
}
const _: () = assert!(std::mem::size_of::<GpuGrid2>() == 32);

/// The cell table's resistance columns inside the table array: the column currents at
/// `current_off..current_off + n_current`; column k's resistances over SoC at
/// `r_charge_off + k n_soc` and `r_discharge_off + k n_soc`, on the SoC axis of
/// `GpuTables::ocv_v` (n_soc = its `n`). WGSL twin: `GpuCellR` (shaders/shared/layout.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct GpuCellR {
    pub current_off: u32,
    pub n_current: u32,
    pub r_charge_off: u32,
    pub r_discharge_off: u32,
    pub _pad0: u32,
    pub _pad1: u32,
    pub _pad2: u32,
    pub _pad3: u32,
}
const _: () = assert!(std::mem::size_of::<GpuCellR>() == 32);

/// Where each map of the `Powertrain` sits in the table array, plus the control grid. Bound as a
/// uniform. WGSL twin: `GpuTables` (shaders/shared/layout.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct GpuTables {
    pub fuel_gps: GpuGrid2,
    pub full_load: GpuCurve1,
    pub motoring: GpuCurve1,
    pub mg_efficiency: GpuGrid2,
    pub mg_torque_curve: GpuCurve1,
    pub ocv_v: GpuCurve1,
    pub cell_r: GpuCellR,
    /// Gear ratios at `gears_off..gears_off + n_gears`, first gear first.
    pub gears_off: u32,
    pub n_gears: u32,
    pub n_split: u32,
    pub u_min: f32,
}
const _: () = assert!(std::mem::size_of::<GpuTables>() == 176);

/// One cycle step (`cycle::StepInput`) plus the distance driven before and after it, summed on the
/// host in f64 in the order `ecms::apply` sums it, so the kernel never accumulates distance.
/// WGSL twin: `GpuStep` (shaders/shared/layout.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct GpuStep {
    pub dt_s: f32,
    pub v_mps: f32,
    pub a_mps2: f32,
    pub grade: f32,
    pub distance_m: f32,
    pub distance_end_m: f32,
    pub _pad0: f32,
    pub _pad1: f32,
}
const _: () = assert!(std::mem::size_of::<GpuStep>() == 32);

/// Every `Params` field, in the same order, then the `VariantConsts` values.
/// WGSL twin: `GpuParams` (shaders/shared/layout.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct GpuParams {
    pub glider_mass_kg: f32,
    pub pack_overhead_frac: f32,
    pub f0_n: f32,
    pub f1_n_per_mps: f32,
    pub f2_n_per_mps2: f32,
    pub wheel_radius_m: f32,
    pub wheel_inertia_kgm2: f32,
    pub gravity_mps2: f32,
    pub engine_inertia_kgm2: f32,
    pub idle_speed_rad_s: f32,
    pub engine_max_speed_rad_s: f32,
    pub start_penalty_g: f32,
    pub fuel_lhv_j_per_g: f32,
    pub fuel_density_kg_per_l: f32,
    pub front_final_drive: f32,
    pub front_efficiency: f32,
    pub mg_inertia_kgm2: f32,
    pub mg_max_speed_rad_s: f32,
    pub rear_final_drive: f32,
    pub rear_efficiency: f32,
    pub n_series: f32,
    pub n_parallel: f32,
    pub cell_capacity_ah: f32,
    pub cell_mass_kg: f32,
    pub cell_max_discharge_a: f32,
    pub cell_max_charge_a: f32,
    pub pack_max_current_a: f32,
    pub soc_min: f32,
    pub soc_max: f32,
    pub soc_initial: f32,
    pub cell_v_min: f32,
    pub cell_v_max: f32,
    pub cell_temp_k: f32,
    pub aux_power_w: f32,
    pub dcdc_efficiency: f32,
    pub c_nom: f32,
    pub t_nom_k: f32,
    pub eol_loss_pct: f32,
    pub s: f32,
    pub alpha_g_per_ah: f32,
    pub kp: f32,
    pub soc_ref_start: f32,
    pub soc_ref_end: f32,
    // VariantConsts
    pub mass_kg: f32,
    pub m_app_ev_kg: f32,
    pub q_pack_ah: f32,
    pub i_discharge_max_a: f32,
    pub i_charge_max_a: f32,
    pub rate_nom: f32,
    pub cycle_distance_m: f32,
    // soc_min and soc_max in the fixed point of `GpuState::soc_hi/soc_lo` (the window rule is
    // decided on the exact SoC).
    pub soc_min_hi: i32,
    pub soc_min_lo: u32,
    pub soc_max_hi: i32,
    pub soc_max_lo: u32,
    pub _pad0: f32,
    pub _pad1: f32,
}
const _: () = assert!(std::mem::size_of::<GpuParams>() == 224);

/// Number of `Params` fields at the head of `GpuParams`.
pub const GPU_PARAMS_FIELDS: usize = 43;

impl GpuParams {
    /// The f32 copy of a variant: `p` field by field, then `vc` (both computed in f64).
    pub fn new(p: &Params, vc: &VariantConsts) -> GpuParams {
        let f = |x: f64| x as f32;
        let (soc_min_hi, soc_min_lo) = soc_to_fixed(p.soc_min);
        let (soc_max_hi, soc_max_lo) = soc_to_fixed(p.soc_max);
        GpuParams {
            glider_mass_kg: f(p.glider_mass_kg),
            pack_overhead_frac: f(p.pack_overhead_frac),
            f0_n: f(p.f0_n),
            f1_n_per_mps: f(p.f1_n_per_mps),
            f2_n_per_mps2: f(p.f2_n_per_mps2),
            wheel_radius_m: f(p.wheel_radius_m),
            wheel_inertia_kgm2: f(p.wheel_inertia_kgm2),
            gravity_mps2: f(p.gravity_mps2),
            engine_inertia_kgm2: f(p.engine_inertia_kgm2),
            idle_speed_rad_s: f(p.idle_speed_rad_s),
            engine_max_speed_rad_s: f(p.engine_max_speed_rad_s),
            start_penalty_g: f(p.start_penalty_g),
            fuel_lhv_j_per_g: f(p.fuel_lhv_j_per_g),
            fuel_density_kg_per_l: f(p.fuel_density_kg_per_l),
            front_final_drive: f(p.front_final_drive),
            front_efficiency: f(p.front_efficiency),
            mg_inertia_kgm2: f(p.mg_inertia_kgm2),
            mg_max_speed_rad_s: f(p.mg_max_speed_rad_s),
            rear_final_drive: f(p.rear_final_drive),
            rear_efficiency: f(p.rear_efficiency),
            n_series: f(p.n_series),
            n_parallel: f(p.n_parallel),
            cell_capacity_ah: f(p.cell_capacity_ah),
            cell_mass_kg: f(p.cell_mass_kg),
            cell_max_discharge_a: f(p.cell_max_discharge_a),
            cell_max_charge_a: f(p.cell_max_charge_a),
            pack_max_current_a: f(p.pack_max_current_a),
            soc_min: f(p.soc_min),
            soc_max: f(p.soc_max),
            soc_initial: f(p.soc_initial),
            cell_v_min: f(p.cell_v_min),
            cell_v_max: f(p.cell_v_max),
            cell_temp_k: f(p.cell_temp_k),
            aux_power_w: f(p.aux_power_w),
            dcdc_efficiency: f(p.dcdc_efficiency),
            c_nom: f(p.c_nom),
            t_nom_k: f(p.t_nom_k),
            eol_loss_pct: f(p.eol_loss_pct),
            s: f(p.s),
            alpha_g_per_ah: f(p.alpha_g_per_ah),
            kp: f(p.kp),
            soc_ref_start: f(p.soc_ref_start),
            soc_ref_end: f(p.soc_ref_end),
            mass_kg: f(vc.mass_kg),
            m_app_ev_kg: f(vc.m_app_ev_kg),
            q_pack_ah: f(vc.q_pack_ah),
            i_discharge_max_a: f(vc.i_discharge_max_a),
            i_charge_max_a: f(vc.i_charge_max_a),
            rate_nom: f(vc.rate_nom),
            cycle_distance_m: f(vc.cycle_distance_m),
            soc_min_hi,
            soc_min_lo,
            soc_max_hi,
            soc_max_lo,
            _pad0: 0.0,
            _pad1: 0.0,
        }
    }
}

/// What carries over between dispatches (`ecms::State`): SoC, whether the engine ran in the last
/// step, distance. The SoC is fixed point, soc_hi 2^-24 + soc_lo 2^-56 (`soc_to_fixed`): the
/// kernel adds each step's f32 change to it exactly, in integer arithmetic, so the SoC does not
/// drift and the window rule resolves margins far below an f32 ulp (a strategy that rides
/// SoC_min decides at margins of 1e-8 and less).
/// WGSL twin: `GpuState` (shaders/shared/layout.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct GpuState {
    pub soc_hi: i32,
    pub soc_lo: u32,
    pub engine_on: u32,
    pub distance_m: f32,
}
const _: () = assert!(std::mem::size_of::<GpuState>() == 16);

/// One chunk's partial sums for one variant (`ecms::Accum` over the chunk's steps only, started
/// from zero by the kernel). The host folds these into f64.
/// WGSL twin: `GpuAccum` (shaders/shared/layout.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct GpuAccum {
    pub fuel_g: f32,
    pub batt_j: f32,
    pub chem_j: f32,
    pub wheel_pos_j: f32,
    pub wheel_neg_j: f32,
    pub regen_j: f32,
    pub brake_j: f32,
    pub ah_cell: f32,
    pub ah_eff_cell: f32,
    pub peak_c_rate: f32,
    pub unmet_steps: u32,
    pub engine_starts: u32,
    /// Distance at the start of the chunk's first fuel-burning step; `NO_FIRE_M` when none.
    pub fire_m: f32,
    pub _pad0: u32,
    pub _pad1: u32,
    pub _pad2: u32,
}
const _: () = assert!(std::mem::size_of::<GpuAccum>() == 64);

/// `GpuAccum::fire_m` of a chunk that burnt no fuel (WGSL `NO_FIRE_M`).
pub const NO_FIRE_M: f32 = 3.0e38;

/// What one dispatch does: steps `step_begin..step_begin + step_count` for variants
/// `0..n_variants` of the batch. Bound as a uniform, rewritten before each dispatch.
/// WGSL twin: `GpuChunk` (shaders/shared/layout.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct GpuChunk {
    pub step_begin: u32,
    pub step_count: u32,
    pub n_variants: u32,
    /// Nonzero: write each step's chosen candidate to the decision buffer.
    pub record: u32,
    /// Decision buffer row length (the cycle's step count).
    pub record_stride: u32,
    pub _pad0: u32,
    pub _pad1: u32,
    pub _pad2: u32,
}
const _: () = assert!(std::mem::size_of::<GpuChunk>() == 32);

/// One variant's DP grid and where its tables sit (`dp::Grid`; MODEL.md "DP on the GPU"). The
/// SoCs are fixed point (`soc_to_fixed`): `lo` the first point, `min` and `max` the range a next
/// SoC must fall in to be a choice (the grid's ends widened by `dp.rs`'s rounding margin).
/// `dp_tables` holds (J, psi) pairs (f32 bits), `stride` per step (engine layers x points, the
/// same for every variant of a batch), steps 0 to K of this variant from `base`, then its points'
/// SoCs (fixed point) from `nodes`. WGSL twin: `GpuDpGrid` (shaders/dp_step.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct GpuDpGrid {
    pub lo_hi: i32,
    pub lo_lo: u32,
    pub min_hi: i32,
    pub min_lo: u32,
    pub max_hi: i32,
    pub max_lo: u32,
    pub step: f32,
    pub n: u32,
    pub layers: u32,
    pub stride: u32,
    pub base: u32,
    pub nodes: u32,
}
const _: () = assert!(std::mem::size_of::<GpuDpGrid>() == 48);

impl GpuDpGrid {
    /// The grid `g` of a variant with `layers` engine layers, its tables from `base` (entries)
    /// and its points from `nodes`.
    pub fn new(g: &crate::dp::Grid, layers: usize, stride: usize, base: u32, nodes: u32) -> Self {
        let (a, b) = g.bounds();
        let (lo_hi, lo_lo) = soc_to_fixed(g.lo);
        let (min_hi, min_lo) = soc_to_fixed(a);
        let (max_hi, max_lo) = soc_to_fixed(b);
        GpuDpGrid {
            lo_hi,
            lo_lo,
            min_hi,
            min_lo,
            max_hi,
            max_lo,
            step: g.step as f32,
            n: g.n as u32,
            layers: layers as u32,
            stride: stride as u32,
            base,
            nodes,
        }
    }
}

/// 2^24 and 2^-56, the scales of the fixed-point SoC.
const FIX_HI: f64 = 16_777_216.0;
const FIX_LO: f64 = 4_294_967_296.0;

/// A SoC (or any value of |x| < 128) as fixed point (hi, lo): x = hi 2^-24 + lo 2^-56, lo in
/// [0, 2^32), rounded to the nearest 2^-56.
pub fn soc_to_fixed(x: f64) -> (i32, u32) {
    let s = x * FIX_HI;
    let h = s.floor();
    let lo = ((s - h) * FIX_LO).round();
    if lo >= FIX_LO {
        (h as i32 + 1, 0)
    } else {
        (h as i32, lo as u32)
    }
}

/// The value of a fixed-point SoC (to f64 rounding).
pub fn soc_from_fixed(hi: i32, lo: u32) -> f64 {
    hi as f64 / FIX_HI + lo as f64 / (FIX_HI * FIX_LO)
}

/// A decision record: the candidate index in the low 31 bits, bit 31 set when the step was unmet.
pub const UNMET_BIT: u32 = 1 << 31;

/// The shared tables of a powertrain: the f32 array and the header of offsets into it.
pub struct PackedTables {
    pub header: GpuTables,
    pub data: Vec<f32>,
}

/// Packs every map, the gear ratios and the control grid of `pt`.
pub fn pack_tables(pt: &Powertrain) -> PackedTables {
    let mut data: Vec<f32> = Vec::new();
    let mut push = |v: &[f64]| -> u32 {
        let off = data.len() as u32;
        data.extend(v.iter().map(|x| *x as f32));
        off
    };
    let mut curve = |c: &crate::maps::Curve1| GpuCurve1 {
        x_off: push(&c.x),
        y_off: push(&c.y),
        n: c.x.len() as u32,
        _pad0: 0,
    };
    let full_load = curve(&pt.engine.full_load);
    let motoring = curve(&pt.engine.motoring);
    let mg_torque_curve = curve(&pt.machine.torque_curve);
    let ocv_v = curve(&pt.cell.ocv_v);
    let cell = &pt.cell;
    let current_off = push(&cell.current_a);
    let columns =
        |r: &[crate::maps::Curve1]| -> Vec<f64> { r.iter().flat_map(|c| c.y.clone()).collect() };
    let r_charge_off = push(&columns(&cell.r_charge_ohm));
    let r_discharge_off = push(&columns(&cell.r_discharge_ohm));
    let cell_r = GpuCellR {
        current_off,
        n_current: cell.current_a.len() as u32,
        r_charge_off,
        r_discharge_off,
        ..Default::default()
    };
    let mut grid = |g: &crate::maps::Grid2| GpuGrid2 {
        x_off: push(&g.x),
        nx: g.x.len() as u32,
        y_off: push(&g.y),
        ny: g.y.len() as u32,
        z_off: push(&g.z),
        x_inv_step: g.x_uniform.map_or(0.0, |a| a.inv_step) as f32,
        ..Default::default()
    };
    let fuel_gps = grid(&pt.engine.fuel_gps);
    let mg_efficiency = grid(&pt.machine.efficiency);
    let gears_off = push(&pt.gear_ratios);
    let header = GpuTables {
        fuel_gps,
        full_load,
        motoring,
        mg_efficiency,
        mg_torque_curve,
        ocv_v,
        cell_r,
        gears_off,
        n_gears: pt.gear_ratios.len() as u32,
        n_split: pt.n_split as u32,
        u_min: pt.u_min as f32,
    };
    PackedTables { header, data }
}

/// The steps of a cycle with the distance before and after each, summed in f64 step by step as
/// `ecms::apply` does (`distance += v dt`).
pub fn pack_steps(steps: &[StepInput]) -> Vec<GpuStep> {
    let mut x = 0.0f64;
    steps
        .iter()
        .map(|s| {
            let before = x;
            x += s.v_mps * s.dt_s;
            GpuStep {
                dt_s: s.dt_s as f32,
                v_mps: s.v_mps as f32,
                a_mps2: s.a_mps2 as f32,
                grade: s.grade as f32,
                distance_m: before as f32,
                distance_end_m: x as f32,
                _pad0: 0.0,
                _pad1: 0.0,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `GpuParams` holds the `Params` fields in `Params` order: setting field k alone (by its
    /// design-file key) changes slot k alone.
    #[test]
    fn params_fields_in_params_order() {
        assert_eq!(Params::KEYS.len(), GPU_PARAMS_FIELDS);
        let vc = VariantConsts {
            mass_kg: 0.0,
            m_app_ev_kg: 0.0,
            q_pack_ah: 0.0,
            i_discharge_max_a: 0.0,
            i_charge_max_a: 0.0,
            rate_nom: 0.0,
            cycle_distance_m: 0.0,
        };
        for (k, key) in Params::KEYS.iter().enumerate() {
            let mut p = Params::zero();
            // 1000 in the key's unit; the SI value is nonzero for every key (offsets only add).
            assert!(p.set(key, 1000.0));
            let g = GpuParams::new(&p, &vc);
            let slots: &[f32] = bytemuck::cast_slice(std::slice::from_ref(&g));
            for (j, v) in slots[..GPU_PARAMS_FIELDS].iter().enumerate() {
                // Params::zero() packs to all zeros, so only slot k may be nonzero.
                assert_eq!(*v != 0.0, j == k, "{key}: slot {j} is {v}");
            }
        }
    }

    #[test]
    fn consts_follow_the_fields() {
        let vc = VariantConsts {
            mass_kg: 1.0,
            m_app_ev_kg: 2.0,
            q_pack_ah: 3.0,
            i_discharge_max_a: 4.0,
            i_charge_max_a: 5.0,
            rate_nom: 6.0,
            cycle_distance_m: 7.0,
        };
        let g = GpuParams::new(&Params::zero(), &vc);
        let slots: &[f32] = bytemuck::cast_slice(std::slice::from_ref(&g));
        assert_eq!(
            &slots[GPU_PARAMS_FIELDS..GPU_PARAMS_FIELDS + 7],
            &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0]
        );
    }

    #[test]
    fn fixed_point_soc_round_trips() {
        for x in [
            0.0,
            0.15,
            0.5,
            0.95,
            1.0,
            0.30444329130831427,
            -0.001,
            1.0 - 1e-15,
        ] {
            let (h, l) = soc_to_fixed(x);
            assert!((soc_from_fixed(h, l) - x).abs() < 1e-16, "{x}");
        }
        assert_eq!(soc_to_fixed(0.5), (1 << 23, 0));
        // -2^-56: one unit below zero.
        assert_eq!(soc_to_fixed(-(2f64.powi(-56))), (-1, u32::MAX));
    }

    #[test]
    fn steps_carry_f64_distance() {
        let s = StepInput {
            dt_s: 1.0,
            v_mps: 10.0,
            a_mps2: 0.0,
            grade: 0.0,
        };
        let g = pack_steps(&[s, s, s]);
        assert_eq!(g[0].distance_m, 0.0);
        assert_eq!(g[2].distance_m, 20.0);
        assert_eq!(g[2].distance_end_m, 30.0);
    }
}
