//! The search of `ecms::search` with the splits of one gear in f64 vector lanes.
//!
//! A traction step's engaged candidates (gear k, split j) and a braking step's recovery shares
//! are evaluated eight at a time in the 512-bit lanes of AVX-512 or four at a time in the 256-bit
//! lanes of AVX2, the widest the CPU has, chosen at run time (`is_x86_feature_detected!`), so one
//! binary runs on any x86-64 and takes the scalar loop where AVX2 is missing. Both widths are one
//! generic code (`core.rs`, over the trait `Lanes`), with an implementation per instruction set
//! (`avx2.rs`, `avx512.rs`) whose one-to-one operations are one line each (`one_to_one!`). A
//! [`Vector`] is the proof that the CPU has its width's features (it is made only by detection),
//! chosen once per batch; the search's buffer and hint ([`Scratch`]) are carried by the caller. Every lane computes what
//! `ecms::drive` and `ecms::complete` compute for its candidate, with the same operations in the
//! same order (IEEE add, subtract, multiply, divide and square root, which round the same in a
//! vector lane as in a scalar register; no fused multiply-add), with selects where the scalar
//! code branches or returns early: a lane's H is bit for bit the scalar one. The feasible lanes
//! are collected (in an order that favours a tight bound early, see `collect_step`), and `choose`
//! takes the first in index order of least H, which is what the scalar loop's strict `<` keeps,
//! with the aging term (a pow and an exp, scalar) priced only for candidates whose lower bound
//! can still reach the least H. So the decision is the scalar search's, always, and the chosen
//! candidate is evaluated again by the scalar code (`ecms::decide`): results are the same to the
//! byte, at either width. The tests `vector_search_decides_as_the_scalar_loop` (tests/physics.rs,
//! every width this CPU has) and `decide_matches_a_full_search` hold it to that.
//!
//! What the scalar loop rejects candidate by candidate, these skip whole: a gear whose engine
//! speed is out of range or whose own wheel torque is not positive (`ecms::split`), a machine
//! over its speed limit, and a vector of lanes that all fail the engine's full-load or the
//! machine's torque limit (the checks `ecms::drive` makes first).
//!
//! Divisions whose outcome a margin decides are skipped (the cell voltage and SoC windows,
//! `VoltageMargin` and `SocMargin`: the division runs where a lane is near a limit). A step
//! stores only the lanes whose lower bound is not above an H already priced (`collect_step`),
//! and a vector of lanes whose lower bounds are all above it stops early: before the fuel map
//! (`FuelFloor`, `EfficiencyBound`), before the machine's map, and before the pack's current
//! (`PricedBound`, `StepLanes::cut`).
//!
//! The maps' torque axes must be evenly spaced (`maps::UniformAxis`, true of every generated
//! map); otherwise `search` returns None and the scalar loop runs.

mod avx2;
mod avx512;
mod core;

use crate::cycle::StepInput;
use crate::ecms::{Mode, State, StepConsts, VariantConsts};
use crate::model::battery::MAX_BRANCH_SEGMENTS;
use crate::model::Powertrain;
use crate::params::Params;

pub use self::core::Scratch;

/// The lane operations that are one intrinsic each, one line each: `name(args) -> type =
/// intrinsic;` gives `unsafe fn name(args) -> type { intrinsic(args) }`, inlined into the
/// `#[target_feature]` function of its width.
macro_rules! one_to_one {
    ($( $name:ident ( $($a:ident : $t:ty),* ) -> $r:ty = $f:path; )*) => {
        $(
            #[inline(always)]
            unsafe fn $name($($a: $t),*) -> $r {
                // SAFETY: the trait's contract: the CPU has the width's features, and a pointer
                // argument addresses N f64.
                unsafe { $f($($a),*) }
            }
        )*
    };
}
use one_to_one;

/// The lane code of one search.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Width {
    /// Four f64 lanes (AVX2).
    Avx2,
    /// Eight f64 lanes (AVX-512 F and DQ).
    Avx512,
}

impl Width {
    /// Whether this CPU runs this width.
    #[inline]
    pub fn available(self) -> bool {
        match self {
            Width::Avx2 => is_x86_feature_detected!("avx2"),
            Width::Avx512 => {
                is_x86_feature_detected!("avx512f") && is_x86_feature_detected!("avx512dq")
            }
        }
    }
}

/// The widths this CPU runs, widest first (empty without AVX2).
pub fn widths() -> Vec<Width> {
    [Width::Avx512, Width::Avx2]
        .into_iter()
        .filter(|w| w.available())
        .collect()
}

/// The widest lane code this CPU runs; None without AVX2.
#[inline]
pub fn widest() -> Option<Width> {
    if Width::Avx512.available() {
        Some(Width::Avx512)
    } else if Width::Avx2.available() {
        Some(Width::Avx2)
    } else {
        None
    }
}

/// Whether this CPU runs the vector search (at some width).
#[inline]
pub fn available() -> bool {
    widest().is_some()
}

/// A width this CPU runs: made only where detection finds its features, so holding one is the
/// proof the lane code's `unsafe` calls rest on. Chosen once per batch (`cpu::run_batch`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Vector(Width);

impl Vector {
    /// This width, where the CPU runs it.
    pub fn of(width: Width) -> Option<Vector> {
        width.available().then_some(Vector(width))
    }

    /// The widest width this CPU runs; None without AVX2.
    pub fn widest() -> Option<Vector> {
        widest().map(Vector)
    }

    pub fn width(self) -> Width {
        self.0
    }
}

/// The search of a traction or braking step in `v`'s lanes: Some(the scalar search's result),
/// or None at a standstill or when a map's torque axis is not evenly spaced (the scalar loop then
/// runs). `scratch` carries the search's buffer and hint from step to step.
#[inline]
#[allow(clippy::too_many_arguments)]
pub fn search(
    v: Vector,
    scratch: &mut Scratch,
    pt: &Powertrain,
    p: &Params,
    vc: &VariantConsts,
    sc: &StepConsts,
    inp: &StepInput,
    st: &State,
) -> Option<Option<u32>> {
    if sc.mode == Mode::Standstill || !gathers_in_bounds(pt, sc) {
        return None;
    }
    let (Some(eta_x), Some(fuel_x)) = (
        pt.machine.efficiency.x_uniform(),
        pt.engine.fuel_gps.x_uniform(),
    ) else {
        return None;
    };
    // SAFETY: the width's features are present (a `Vector` exists only where they are); the functions below are called
    // only from the function of that width, and they read the maps only at indices their segments
    // clamp to the grids (see `bilinear`).
    Some(unsafe {
        match v.0 {
            Width::Avx2 => avx2::search(scratch, pt, p, vc, sc, inp, st, eta_x, fuel_x),
            Width::Avx512 => avx512::search(scratch, pt, p, vc, sc, inp, st, eta_x, fuel_x),
        }
    })
}

/// Whether every index the lanes gather lies in its table, checked on the step's own data
/// (the maps and step constants are public fields, so a caller could hand in inconsistent ones;
/// the scalar loop then takes the step and panics on a bad index where the lanes would read out
/// of bounds). A map of n x ny points read at speed segment j needs n, ny >= 2, n ny values and
/// j <= ny - 2 (`MapLanes::bilinear`); a branch needs n_knots < MAX_BRANCH_SEGMENTS.
fn gathers_in_bounds(pt: &Powertrain, sc: &StepConsts) -> bool {
    let map_ok = |g: &crate::maps::Grid2, j: usize| {
        g.x().len() >= 2
            && g.y().len() >= 2
            && g.z().len() == g.x().len() * g.y().len()
            && j + 2 <= g.y().len()
    };
    let gears = pt.gear_ratios.len().min(sc.gears.len());
    map_ok(&pt.machine.efficiency, sc.mg.efficiency_speed.0)
        && sc.gears[..gears]
            .iter()
            .all(|g| g.w_op.is_none() || map_ok(&pt.engine.fuel_gps, g.engine.fuel_speed.0))
        && sc.dis.n_knots < MAX_BRANCH_SEGMENTS
        && sc.chg.n_knots < MAX_BRANCH_SEGMENTS
}
