//! The bytes the host and the WGSL kernels share: `#[repr(C)]` Pod structs, each the twin of a
//! WGSL struct of the same name: in `shaders/shared/layout.wgsl`, which every kernel includes,
//! but for `GpuDpGrid`, whose twin is in `shaders/dp_step.wgsl`, the only kernel that reads it.
//!
//! Rules (the WGSL side states the same):
//! - only 4-byte scalars (`f32`, `u32`), so the WGSL alignment of every member is 4 and the Rust
//!   and WGSL offsets agree member by member;
//! - every struct a size that is a multiple of 16 bytes, with the gap filled by `_pad` fields
//!   (uniform buffers require it for nested structs, and it keeps storage array strides equal to
//!   `size_of`); `GpuParams` and `GpuAccum`, generated from the parameter and accumulator lists,
//!   end in one `_pad` array sized to fit, their WGSL twins spell the padding out;
//! - a `const` size assert under every struct, so a drift fails to compile; the test
//!   `layouts_match_naga` in tests/gpu.rs also asks naga for the WGSL sizes and compares every
//!   member's name and offset with `FIELDS` (`pod_struct!`).
//!
//! Every f32 here is computed on the host in f64 and cast once.

use bytemuck::{Pod, Zeroable};

use crate::cycle::StepInput;
use crate::ecms::{accum_kind, Accum, VariantConsts};
use crate::model::Powertrain;
use crate::params::Params;

/// A `#[repr(C)]` Pod struct (Clone, Copy, Debug, Default, PartialEq, every member `pub`) and
/// `FIELDS`, each member's name and byte offset in declaration order, which `layouts_match_naga`
/// (tests/gpu.rs) compares with the WGSL twin. After `pad16`, a trailing `_pad: [u32; n]` of
/// zeros rounds the size up to a multiple of 16 bytes (the WGSL twin spells its padding out).
macro_rules! pod_struct {
    (pad16 $(#[$m:meta])* pub struct $name:ident { $( $(#[$fm:meta])* $f:ident : $t:ty, )* }) => {
        pod_struct! {
            $(#[$m])*
            pub struct $name {
                $( $(#[$fm])* $f: $t, )*
                _pad: [u32; pad_words(&[$( std::mem::size_of::<$t>(), )*])],
            }
        }
    };
    ($(#[$m:meta])* pub struct $name:ident { $( $(#[$fm:meta])* $f:ident : $t:ty, )* }) => {
        $(#[$m])*
        #[repr(C)]
        #[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
        pub struct $name {
            $( $(#[$fm])* pub $f: $t, )*
        }

        impl $name {
            /// Each member's name and byte offset, in declaration order.
            pub const FIELDS: &'static [(&'static str, usize)] =
                &[$( (stringify!($f), std::mem::offset_of!($name, $f)), )*];
        }
    };
}

/// The 4-byte words that round members of `sizes` bytes up to a multiple of 16 bytes.
const fn pad_words(sizes: &[usize]) -> usize {
    let mut total = 0;
    let mut k = 0;
    while k < sizes.len() {
        total += sizes[k];
        k += 1;
    }
    (16 - total % 16) % 16 / 4
}

pod_struct! {
    /// A 1-D curve inside the table array: x at `x_off..x_off + n`, y at `y_off..y_off + n`.
    /// WGSL twin: `GpuCurve1` (shaders/shared/layout.wgsl).
    pub struct GpuCurve1 {
        x_off: u32,
        y_off: u32,
        n: u32,
        _pad0: u32,
    }
}
const _: () = assert!(std::mem::size_of::<GpuCurve1>() == 16);

pod_struct! {
    /// A 2-D grid inside the table array: torque axis `x_off..x_off + nx`, speed axis `y_off..y_off
    /// + ny`, values `z_off..z_off + nx * ny` (row-major over torque, as `Grid2::z`); `x_inv_step`
    /// is `Grid2::x_uniform`'s 1 / spacing (0 when the torque axis is not evenly spaced); per
    /// speed column j, `range_off + 2 j` holds `Grid2::column_range` (least, greatest) and
    /// `floor_off + 2 j` the line (a, b) of `Grid2::column_floor` lowered for f32 (`f32_floor`).
    /// WGSL twin: `GpuGrid2` (shaders/shared/layout.wgsl).
    pub struct GpuGrid2 {
        x_off: u32,
        nx: u32,
        y_off: u32,
        ny: u32,
        z_off: u32,
        x_inv_step: f32,
        range_off: u32,
        floor_off: u32,
    }
}
const _: () = assert!(std::mem::size_of::<GpuGrid2>() == 32);

pod_struct! {
    /// The cell table's resistance columns inside the table array: the column currents at
    /// `current_off..current_off + n_current`; column k's resistances over SoC at
    /// `r_charge_off + k n_soc` and `r_discharge_off + k n_soc`, and the dynamics' curves, on the SoC axis of
    /// `GpuTables::ocv_v` (n_soc = its `n`). WGSL twin: `GpuCellR` (shaders/shared/layout.wgsl).
    pub struct GpuCellR {
        current_off: u32,
        n_current: u32,
        r_charge_off: u32,
        r_discharge_off: u32,
        /// The cell's dynamics over SoC (R1, tau, M, gamma; MODEL.md 4.27 to 4.30), on the same
        /// axis: a table without them holds R1 = 0, tau = 1, M = 0, gamma = 0, which leave the
        /// one-state cell's figures as they are.
        rc_r_off: u32,
        rc_tau_off: u32,
        hyst_v_off: u32,
        hyst_rate_off: u32,
        /// E_a / R of the resistances over SoC (4.31; 0 in a table without it).
        r_arrhenius_off: u32,
        _pad0: u32,
        _pad1: u32,
        _pad2: u32,
    }
}
const _: () = assert!(std::mem::size_of::<GpuCellR>() == 48);

pod_struct! {
    /// Where each map of the `Powertrain` sits in the table array, plus the control grid. Bound as
    /// a uniform. WGSL twin: `GpuTables` (shaders/shared/layout.wgsl).
    pub struct GpuTables {
        fuel_gps: GpuGrid2,
        full_load: GpuCurve1,
        motoring: GpuCurve1,
        mg_efficiency: GpuGrid2,
        mg_torque_curve: GpuCurve1,
        ocv_v: GpuCurve1,
        cell_r: GpuCellR,
        /// Gear ratios at `gears_off..gears_off + n_gears`, first gear first.
        gears_off: u32,
        n_gears: u32,
        n_split: u32,
        u_min: f32,
    }
}
const _: () = assert!(std::mem::size_of::<GpuTables>() == 192);

pod_struct! {
    /// One cycle step (`cycle::StepInput`) plus the distance driven before and after it, summed on
    /// the host in f64 in the order `ecms::apply` sums it, so the kernel never accumulates
    /// distance. WGSL twin: `GpuStep` (shaders/shared/layout.wgsl).
    pub struct GpuStep {
        dt_s: f32,
        v_mps: f32,
        a_mps2: f32,
        grade: f32,
        distance_m: f32,
        distance_end_m: f32,
        _pad0: f32,
        _pad1: f32,
    }
}
const _: () = assert!(std::mem::size_of::<GpuStep>() == 32);

/// `GpuParams` from the parameter list (`records::param_list!`): its fields in `Params` order,
/// then the `VariantConsts` tail (`records::variant_consts_list!`) and the fixed-point window.
macro_rules! gpu_params {
    ($( $field:ident : $key:literal $(* $scale:tt)? $(+ $offset:tt)? $(default $def:literal)? ),* $(,)?) => {
        crate::records::variant_consts_list!(gpu_params_with [$($field)*]);
    };
}

/// `GpuParams` from the parameters' fields (in brackets) and the `VariantConsts` fields.
macro_rules! gpu_params_with {
    ([$($field:ident)*] $($vc:ident),* $(,)?) => {
        pod_struct! { pad16
            /// Every `Params` field, in the same order, then the `VariantConsts` values.
            /// WGSL twin: `GpuParams` (shared/records.wgsl, generated by build.rs).
            pub struct GpuParams {
                $( $field: f32, )*
                $( $vc: f32, )*
                // soc_min and soc_max in the fixed point of `GpuState::soc_hi/soc_lo` (the
                // window rule is decided on the exact SoC).
                soc_min_hi: i32,
                soc_min_lo: u32,
                soc_max_hi: i32,
                soc_max_lo: u32,
            }
        }

        impl GpuParams {
            /// The f32 copy of a variant: `p` field by field, then `vc` (both computed in f64).
            pub fn new(p: &Params, vc: &VariantConsts) -> GpuParams {
                let f = |x: f64| x as f32;
                let (soc_min_hi, soc_min_lo) = soc_to_fixed(p.soc_min);
                let (soc_max_hi, soc_max_lo) = soc_to_fixed(p.soc_max);
                GpuParams {
                    $( $field: f(p.$field), )*
                    $( $vc: f(vc.$vc), )*
                    soc_min_hi,
                    soc_min_lo,
                    soc_max_hi,
                    soc_max_lo,
                    _pad: Default::default(),
                }
            }
        }
    };
}
crate::records::param_list!(gpu_params);
const _: () = assert!(std::mem::size_of::<GpuParams>() == 336);

/// Number of `Params` fields at the head of `GpuParams`.
pub const GPU_PARAMS_FIELDS: usize = Params::FIELDS.len();

pod_struct! {
    /// What carries over between dispatches (`ecms::State`): SoC, whether the engine ran in the
    /// last step, distance. The SoC is fixed point, soc_hi 2^-24 + soc_lo 2^-56 (`soc_to_fixed`):
    /// the kernel adds each step's f32 change to it exactly, in integer arithmetic, so the SoC does
    /// not drift and the window rule resolves margins far below an f32 ulp (a strategy that rides
    /// SoC_min decides at margins of 1e-8 and less). WGSL twin: `GpuState`
    /// (shaders/shared/layout.wgsl).
    pub struct GpuState {
        soc_hi: i32,
        soc_lo: u32,
        engine_on: u32,
        distance_m: f32,
        /// The pack temperature (K), the RC branch's voltage (V) and the hysteresis state of
        /// `ecms::State`.
        cell_temp_k: f32,
        v_rc_v: f32,
        hyst: f32,
        _pad: u32,
    }
}
const _: () = assert!(std::mem::size_of::<GpuState>() == 32);

/// `GpuAccum` from the accumulator list (`records::accum_list!`), and its fold into `ecms::Accum`.
macro_rules! gpu_accum {
    ($( $(#[$doc:meta])* $field:ident : $kind:ident, )*) => {
        pod_struct! { pad16
            /// One chunk's partial sums for one variant (`ecms::Accum` over the chunk's steps
            /// only, started from zero by the kernel, a `min` quantity from `NO_FIRE_M`). The
            /// host folds these into f64 (`add_to`).
            /// WGSL twin: `GpuAccum` (shared/records.wgsl, generated by build.rs).
            pub struct GpuAccum {
                $( $(#[$doc])* $field: accum_kind!(gpu $kind), )*
            }
        }

        impl GpuAccum {
            /// Every `sum` and `max` partial finite (a failed dispatch leaves NaN or inf).
            pub fn is_finite(&self) -> bool {
                $( (!accum_kind!(checked $kind) || (self.$field as f64).is_finite()) && )* true
            }

            /// Adds this chunk's partials to the f64 totals `acc` (`sum` and `count` add, `max`
            /// keeps the larger, `min` the smaller of the values the chunk set).
            pub fn add_to(&self, acc: &mut Accum) {
                $( accum_kind!(fold $kind, acc.$field, self.$field); )*
            }
        }
    };
}
crate::records::accum_list!(gpu_accum);
const _: () = assert!(std::mem::size_of::<GpuAccum>() == 80);

pod_struct! {
    /// What one dispatch does: steps `step_begin..step_begin + step_count` for variants
    /// `0..n_variants` of the batch. Bound as a uniform, rewritten before each dispatch.
    /// WGSL twin: `GpuChunk` (shaders/shared/layout.wgsl).
    pub struct GpuChunk {
        step_begin: u32,
        step_count: u32,
        n_variants: u32,
        /// Nonzero: write each step's chosen candidate to the decision buffer.
        record: u32,
        /// Decision buffer row length (the cycle's step count).
        record_stride: u32,
        _pad0: u32,
        _pad1: u32,
        _pad2: u32,
    }
}
const _: () = assert!(std::mem::size_of::<GpuChunk>() == 32);

pod_struct! {
    /// One variant's DP grid and where its tables sit (`config::Grid`; MODEL.md "DP on the GPU"). The
    /// SoCs are fixed point (`soc_to_fixed`): `lo` the first point, `min` and `max` the range a
    /// next SoC must fall in to be a choice (the grid's ends widened by `dp.rs`'s rounding margin).
    /// `dp_tables` holds (J, psi) pairs (f32 bits), `stride` per step (engine layers x points, the
    /// same for every variant of a batch), steps 0 to K of this variant from `base`, then its
    /// points' SoCs (fixed point) from `nodes`. WGSL twin: `GpuDpGrid` (shaders/dp_step.wgsl).
    pub struct GpuDpGrid {
        lo_hi: i32,
        lo_lo: u32,
        min_hi: i32,
        min_lo: u32,
        max_hi: i32,
        max_lo: u32,
        step: f32,
        n: u32,
        layers: u32,
        stride: u32,
        base: u32,
        nodes: u32,
    }
}
const _: () = assert!(std::mem::size_of::<GpuDpGrid>() == 48);

impl GpuDpGrid {
    /// The grid `g` of a variant with `layers` engine layers, its tables from `base` (entries)
    /// and its points from `nodes`.
    pub fn new(
        g: &crate::config::Grid,
        layers: usize,
        stride: usize,
        base: u32,
        nodes: u32,
    ) -> Self {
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
        rc_r_off: push(cell.rc_r_ohm.y()),
        rc_tau_off: push(cell.rc_tau_s.y()),
        hyst_v_off: push(cell.hyst_v.y()),
        hyst_rate_off: push(cell.hyst_rate_per_ah.y()),
        r_arrhenius_off: push(cell.r_arrhenius_k.y()),
        _pad0: 0,
        _pad1: 0,
        _pad2: 0,
    };
    let mut grid = |g: &crate::maps::Grid2| GpuGrid2 {
        x_off: push(g.x()),
        nx: g.x().len() as u32,
        y_off: push(g.y()),
        ny: g.y().len() as u32,
        z_off: push(g.z()),
        x_inv_step: g.x_uniform().map_or(0.0, |a| a.inv_step) as f32,
        range_off: push(
            &g.column_range()
                .iter()
                .flat_map(|&(lo, hi)| [lo, hi])
                .collect::<Vec<_>>(),
        ),
        floor_off: push(&f32_floor(g)),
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

/// `Grid2::column_floor` as (a, b) pairs per speed column for the kernel's f32 arithmetic: each
/// line lowered by a further 1e-5 of the column's magnitudes (max |x|, |z| times 1 + |b|, those
/// of `maps::line_below`). That is far above the f32 roundings (2^-24 each) of the values and
/// the line's coefficients when cast, of evaluating the line and of the kernel's bilinear
/// interpolation, so the line stays below the map as the kernel computes it (its cut before the
/// fuel map, shaders/ecms_step.wgsl).
fn f32_floor(g: &crate::maps::Grid2) -> Vec<f64> {
    let ny = g.y().len();
    let x_size = g.x().iter().fold(0.0f64, |m, v| m.max(v.abs()));
    (0..ny)
        .flat_map(|j| {
            let (a, b) = g.column_floor()[j];
            let z_size = g
                .z()
                .iter()
                .skip(j)
                .step_by(ny)
                .fold(0.0f64, |m, v| m.max(v.abs()));
            let size = z_size.max(x_size) * (1.0 + b.abs());
            [a - 1e-5 * size, b]
        })
        .collect()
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
            f0_n: 0.0,
            sigma_marginal_max: 0.0,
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
            f0_n: 8.0,
            sigma_marginal_max: 9.0,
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
            &slots[GPU_PARAMS_FIELDS..GPU_PARAMS_FIELDS + 9],
            &[1.0, 8.0, 9.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0]
        );
    }

    /// Two chunks fold into f64 as each quantity's kind says: sums add, the peak is the larger,
    /// counts add, the first firing is the smaller of the chunks that fired (an unfired chunk's
    /// `NO_FIRE_M` is no distance).
    #[test]
    fn chunks_fold_by_kind() {
        let a = GpuAccum {
            fuel_g: 1.5,
            batt_j: -2.0,
            ah_eff_cell: 0.25,
            peak_c_rate: 3.0,
            unmet_steps: 2,
            engine_starts: 1,
            fire_m: crate::ecms::NO_FIRE_M,
            ..Default::default()
        };
        let b = GpuAccum {
            fuel_g: 2.0,
            batt_j: 5.0,
            ah_eff_cell: 0.5,
            peak_c_rate: 2.0,
            unmet_steps: 1,
            engine_starts: 4,
            fire_m: 1250.0,
            ..Default::default()
        };
        let mut acc = Accum::default();
        assert_eq!(acc.fire_m, f64::INFINITY);
        a.add_to(&mut acc);
        assert_eq!(acc.fire_m, f64::INFINITY);
        b.add_to(&mut acc);
        assert_eq!(
            (acc.fuel_g, acc.batt_j, acc.ah_eff_cell, acc.peak_c_rate),
            (3.5, 3.0, 0.75, 3.0)
        );
        assert_eq!((acc.unmet_steps, acc.engine_starts), (3, 5));
        assert_eq!(acc.fire_m, 1250.0);
        assert_eq!((acc.regen_j, acc.brake_j, acc.chem_j), (0.0, 0.0, 0.0));
        // The sentinel is no failure; a NaN sum or an infinite peak is.
        assert!(a.is_finite() && b.is_finite());
        let nan = GpuAccum {
            regen_j: f32::NAN,
            ..b
        };
        let inf = GpuAccum {
            peak_c_rate: f32::INFINITY,
            ..b
        };
        assert!(!nan.is_finite() && !inf.is_finite());
    }

    /// The packed floor lines (`f32_floor`) lie below the fuel map as f32 arithmetic
    /// interpolates its f32 values (the kernel's `grid2_at`), at every pair of speed columns,
    /// four speeds between them and torques over and beyond the axis; the packed ranges hold
    /// every value of their columns.
    #[test]
    fn packed_floors_and_ranges_bound_the_f32_maps() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        let d = crate::design::Design::load(&root.join("designs/renegade_4xe.toml")).unwrap();
        let packed = pack_tables(&d.powertrain);
        let t = &packed.data;
        for (h, map) in [
            (packed.header.fuel_gps, &d.powertrain.engine.fuel_gps),
            (
                packed.header.mg_efficiency,
                &d.powertrain.machine.efficiency,
            ),
        ] {
            let (nx, ny) = (h.nx as usize, h.ny as usize);
            let x = &t[h.x_off as usize..][..nx];
            let z = &t[h.z_off as usize..][..nx * ny];
            let floor = &t[h.floor_off as usize..][..2 * ny];
            let range = &t[h.range_off as usize..][..2 * ny];
            for j in 0..ny {
                let column = (0..nx).map(|i| map.z()[i * ny + j]);
                assert!(column.clone().all(|v| v >= range[2 * j] as f64 - 1e-6));
                assert!(column.clone().all(|v| v <= range[2 * j + 1] as f64 + 1e-6));
            }
            let (x0, x1) = (x[0], x[nx - 1]);
            for j in 0..ny - 1 {
                for ty in [0.0f32, 0.3, 0.7, 1.0] {
                    for k in 0..=400 {
                        let tq = x0 - 10.0 + (x1 - x0 + 20.0) * k as f32 / 400.0;
                        let tc = tq.max(x0).min(x1);
                        let i = x.partition_point(|&v| v <= tc).clamp(1, nx - 1) - 1;
                        let tx = ((tc - x[i]) / (x[i + 1] - x[i])).clamp(0.0, 1.0);
                        let at = |i: usize, j: usize| z[i * ny + j];
                        let lo = at(i, j) + ty * (at(i, j + 1) - at(i, j));
                        let hi = at(i + 1, j) + ty * (at(i + 1, j + 1) - at(i + 1, j));
                        let v = lo + tx * (hi - lo);
                        let line = |c: usize| floor[2 * c] + floor[2 * c + 1] * tc;
                        let below = line(j).min(line(j + 1));
                        assert!(
                            below <= v,
                            "column {j}, ty {ty}, torque {tq}: {below} > {v}"
                        );
                    }
                }
            }
        }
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
