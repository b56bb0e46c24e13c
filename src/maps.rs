//! Component maps: 1-D curves and 2-D torque x speed grids, their interpolation, the CSV loaders.
//!
//! Every lookup in the model goes through [`segment`]: the engine fuel map and full-load/motoring
//! curves of MODEL.md (4.17), the machine efficiency map and torque limits (4.18 to 4.22), and the
//! cell OCV/resistance tables behind the battery current (4.24). Lookups clamp at the axis ends:
//! they never extrapolate. Feasibility (torque above full load, speed above the maximum) is decided
//! by the caller from the curves, not by the grids.
//!
//! CSV formats (lines starting with `#` are comments; blank lines are skipped):
//! - grid: header `torque_nm\speed_rpm` (or `torque_nm\speed_rad_s`) followed by the speeds, then
//!   one row per torque: the torque, then one value per speed;
//! - curve: header `speed_rpm,torque_nm` (or `speed_rad_s,torque_nm`), then `speed,torque` rows;
//! - cell table: header `soc,ocv_v,r_charge_ohm,r_discharge_ohm`, or `soc,ocv_v` then
//!   `r_charge_ohm_at_<I>_a` columns and as many `r_discharge_ohm_at_<I>_a` columns (resistance over
//!   SoC and current magnitude I in A), SoC from 0 to 1 inclusive.
//!
//! Speeds in rpm are converted to rad/s on load (x 2π/60); in memory every speed is rad/s.

use std::path::Path;

use crate::error::{Error, Result};

/// rpm -> rad/s.
const RPM_TO_RAD_S: f64 = std::f64::consts::PI / 30.0;

/// Index of the segment holding x: the largest i in [0, n-2] with axis[i] <= x (i = 0 below the
/// axis), and the fraction t = (x - axis[i]) / (axis[i+1] - axis[i]) clamped to [0, 1].
///
/// Binary search over a strictly increasing axis of at least 2 points (the constructors of
/// [`Curve1`] and [`Grid2`] guarantee both). The WGSL twin halves a bracket [lo, hi] until
/// hi = lo + 1; this loop finds the same index with a select per halving instead of a branch.
/// An axis of fewer than 2 points gives (0, 0).
/// A NaN x gives i = 0 and a NaN fraction (NaN propagates to the caller, as it should).
pub fn segment(axis: &[f64], x: f64) -> (usize, f64) {
    let n = axis.len();
    if n < 2 {
        return (0, 0.0);
    }
    // lo is the last index of [0, n - 2] with axis[lo] <= x, or 0 where there is none (x below
    // the axis, or NaN): the points at or below x are a prefix of the axis. Invariant: lo lies
    // in [base, base + size). The step is a select, not a branch (the comparisons of a lookup
    // are not predictable).
    let (mut base, mut size) = (0usize, n - 1);
    while size > 1 {
        let half = size / 2;
        base += usize::from(axis[base + half] <= x) * half;
        size -= half;
    }
    let lo = base;
    let t = (x - axis[lo]) / (axis[lo + 1] - axis[lo]);
    (lo, t.clamp(0.0, 1.0))
}

/// Where `segment` starts on an axis: the axis' span cut into even buckets, each holding the
/// segment of its start. A lookup takes its bucket's index and moves from there to where the
/// points say (`AxisGuide::segment`): the same (i, t) as `segment` to the bit, in one or two
/// comparisons where a bucket holds at most one knot, instead of a search of log2(n) steps.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct AxisGuide {
    x0: f64,
    /// Buckets per unit of x.
    inv_width: f64,
    /// The segment of each bucket's start.
    start: Vec<u32>,
}

impl AxisGuide {
    /// Four buckets per segment of the axis (its narrowest segment sets the bucket width, up to
    /// 4096 buckets). An axis of fewer than 2 points has no buckets (`segment` then searches).
    pub fn of(axis: &[f64]) -> AxisGuide {
        let n = axis.len();
        if n < 2 {
            return AxisGuide::default();
        }
        let span = axis[n - 1] - axis[0];
        let narrowest = axis
            .windows(2)
            .map(|w| w[1] - w[0])
            .fold(f64::INFINITY, f64::min);
        let buckets = ((span / narrowest).ceil() * 4.0).clamp(1.0, 4096.0) as usize;
        let inv_width = buckets as f64 / span;
        let start = (0..buckets)
            .map(|b| segment(axis, axis[0] + b as f64 / inv_width).0 as u32)
            .collect();
        AxisGuide {
            x0: axis[0],
            inv_width,
            start,
        }
    }

    /// `segment(axis, x)` for the axis this guide was made of (with another axis, or none, it
    /// is still `segment`, only slower: the moves below find the index from any start).
    // `!(u > 0.0)` and `!(axis[lo] <= x)`: a NaN x starts at 0 and stays there, as in `segment`.
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    #[inline]
    pub fn segment(&self, axis: &[f64], x: f64) -> (usize, f64) {
        let n = axis.len();
        if n < 2 || self.start.is_empty() {
            return segment(axis, x);
        }
        let u = (x - self.x0) * self.inv_width;
        let bucket = if !(u > 0.0) {
            0
        } else {
            // Saturating: beyond the buckets, the last.
            (u as u32 as usize).min(self.start.len() - 1)
        };
        // As in `segment`: lo is the last index of [0, n - 2] with axis[lo] <= x, or 0 where
        // there is none (the points at or below x are a prefix). Each loop ends where its side
        // holds.
        let mut lo = (self.start[bucket] as usize).min(n - 2);
        while lo > 0 && !(axis[lo] <= x) {
            lo -= 1;
        }
        while lo + 2 < n && axis[lo + 1] <= x {
            lo += 1;
        }
        let t = (x - axis[lo]) / (axis[lo + 1] - axis[lo]);
        (lo, t.clamp(0.0, 1.0))
    }
}

/// 1 / spacing of an axis whose points lie within 1e-9 of its span of an even spacing; None for
/// other axes (and axes of fewer than 2 points).
pub fn uniform_inv_step(axis: &[f64]) -> Option<f64> {
    let n = axis.len();
    if n < 2 {
        return None;
    }
    let span = axis[n - 1] - axis[0];
    let step = span / (n - 1) as f64;
    let even = axis
        .iter()
        .enumerate()
        .all(|(k, &a)| (a - (axis[0] + k as f64 * step)).abs() <= 1e-9 * span.abs());
    (even && step > 0.0).then(|| 1.0 / step)
}

/// `segment` for an evenly spaced axis of `n` points from `x0`, 1 / spacing `inv_step`: the
/// segment index is computed, not searched. The same (i, t) as `segment` up to rounding (at a
/// grid point it may give (i - 1, 1) for (i, 0): the same interpolated value).
pub fn segment_uniform(x0: f64, inv_step: f64, n: usize, x: f64) -> (usize, f64) {
    if n < 2 {
        return (0, 0.0);
    }
    UniformAxis::with_step(x0, inv_step, n).segment(x)
}

/// An evenly spaced axis with what `segment_uniform` needs per lookup computed once.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UniformAxis {
    pub x0: f64,
    /// 1 / spacing.
    pub inv_step: f64,
    /// Index of the last segment (points - 2), and points - 1 as f64 (the end in units of steps).
    last: usize,
    end: f64,
}

impl UniformAxis {
    /// The axis of `axis` when its points are evenly spaced (`uniform_inv_step`), else None.
    pub fn of(axis: &[f64]) -> Option<UniformAxis> {
        uniform_inv_step(axis).map(|inv| UniformAxis::with_step(axis[0], inv, axis.len()))
    }

    fn with_step(x0: f64, inv_step: f64, n: usize) -> UniformAxis {
        debug_assert!(n >= 2);
        UniformAxis {
            x0,
            inv_step,
            last: n - 2,
            end: (n - 1) as f64,
        }
    }

    /// The segment of x and its weight, clamped to the axis.
    // `!(u > 0.0)`, not `u <= 0.0`: a NaN x takes the first segment with weight 0.
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    #[inline]
    pub fn segment(&self, x: f64) -> (usize, f64) {
        let u = (x - self.x0) * self.inv_step;
        if u >= self.end {
            return (self.last, 1.0);
        }
        if !(u > 0.0) {
            return (0, 0.0);
        }
        // 0 < u < points - 1: the truncation is the floor (and a cast, where f64::floor is a
        // libm call on baseline x86-64), at most the last segment, and u - i is exact, in [0, 1).
        // Through u32, not usize: on baseline x86-64 the f64 <-> u32 conversions are one
        // instruction each, the f64 <-> u64 ones a branchy sequence (no axis has 2^32 points).
        let i = u as u32;
        (i as usize, u - i as f64)
    }
}

/// Checks an axis: at least 2 points, all finite, strictly increasing (`name` goes in the message).
fn check_axis(name: &str, axis: &[f64]) -> std::result::Result<(), String> {
    if axis.len() < 2 {
        return Err(format!(
            "{name} axis needs at least 2 points, has {}",
            axis.len()
        ));
    }
    for (i, v) in axis.iter().enumerate() {
        if !v.is_finite() {
            return Err(format!("{name} axis point {i} is not finite ({v})"));
        }
        if i > 0 && *v <= axis[i - 1] {
            return Err(format!(
                "{name} axis is not strictly increasing at point {i} ({} then {v})",
                axis[i - 1]
            ));
        }
    }
    Ok(())
}

/// A piecewise-linear curve y(x), clamped at both ends (no extrapolation).
#[derive(Clone, Debug, PartialEq)]
pub struct Curve1 {
    pub(crate) x: Vec<f64>,
    pub(crate) y: Vec<f64>,
    /// Where the lookups on the x axis start (`AxisGuide`).
    x_guide: AxisGuide,
}

impl Curve1 {
    /// The curve's x points (strictly increasing).
    pub fn x(&self) -> &[f64] {
        &self.x
    }

    /// The curve's values, one per x point.
    pub fn y(&self) -> &[f64] {
        &self.y
    }

    /// Checks: x and y of equal length, at least 2 points, x strictly increasing, all finite.
    pub fn new(x: Vec<f64>, y: Vec<f64>) -> std::result::Result<Curve1, String> {
        if x.len() != y.len() {
            return Err(format!(
                "curve has {} x values but {} y values",
                x.len(),
                y.len()
            ));
        }
        check_axis("x", &x)?;
        if let Some((i, v)) = y.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(format!("curve value {i} is not finite ({v})"));
        }
        let x_guide = AxisGuide::of(&x);
        Ok(Curve1 { x, y, x_guide })
    }

    /// The segment of x on the x axis (`segment`).
    #[inline]
    pub fn segment(&self, x: f64) -> (usize, f64) {
        self.x_guide.segment(&self.x, x)
    }

    /// Linear interpolation, clamped to the end values outside the x axis.
    pub fn eval(&self, x: f64) -> f64 {
        let (i, t) = self.segment(x);
        self.y[i] + t * (self.y[i + 1] - self.y[i])
    }
}

/// A bilinear grid over (torque, speed): `z[i * y.len() + j]` is the value at (x[i], y[j]), x is
/// torque (N·m) and y is speed (rad/s). Clamped at the edges (no extrapolation).
#[derive(Clone, Debug, PartialEq)]
///
/// The points are read through `x()`, `y()` and `z()`: what `new` derives from them (the even
/// axis, the speed guide, the columns' ranges and floor lines) stays theirs.
pub struct Grid2 {
    x: Vec<f64>,
    y: Vec<f64>,
    z: Vec<f64>,
    /// The torque axis when its points are evenly spaced (within 1e-9 of its span), else None:
    /// the per-candidate torque lookup is then an index computation, not a search
    /// (`UniformAxis::segment`).
    x_uniform: Option<UniformAxis>,
    /// Where the lookups on the speed axis start (`AxisGuide`).
    y_guide: AxisGuide,
    /// The least and greatest value of each speed column over the torque axis: the map at a
    /// speed between two columns lies within their ranges, up to the interpolation's roundings
    /// (the CPU lanes bound the machine's efficiency with it: `cpu::simd`).
    column_range: Vec<(f64, f64)>,
    /// A line below each speed column, (a, b) with a + b x below the column's value at every
    /// torque point x (the least-squares slope, lowered to touch the column, then by 1e-8 of
    /// its magnitudes): below the map's torque interpolation too, and so below the map at any
    /// speed between two columns (the CPU lanes bound the engine's fuel with it: `cpu::simd`).
    column_floor: Vec<(f64, f64)>,
}

impl Grid2 {
    /// Checks: both axes at least 2 points, finite, strictly increasing; z of x.len() * y.len()
    /// finite values.
    pub fn new(x: Vec<f64>, y: Vec<f64>, z: Vec<f64>) -> std::result::Result<Grid2, String> {
        check_axis("torque", &x)?;
        check_axis("speed", &y)?;
        if z.len() != x.len() * y.len() {
            return Err(format!(
                "grid has {} values, expected {} torques x {} speeds = {}",
                z.len(),
                x.len(),
                y.len(),
                x.len() * y.len()
            ));
        }
        if let Some((k, v)) = z.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(format!(
                "grid value {k} (torque row {}, speed column {}) is not finite ({v})",
                k / y.len(),
                k % y.len()
            ));
        }
        let x_uniform = UniformAxis::of(&x);
        let y_guide = AxisGuide::of(&y);
        let column_range = (0..y.len())
            .map(|j| {
                let column = z.iter().skip(j).step_by(y.len());
                column.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| {
                    (lo.min(v), hi.max(v))
                })
            })
            .collect();
        let column_floor = (0..y.len())
            .map(|j| {
                let column: Vec<f64> = z.iter().skip(j).step_by(y.len()).copied().collect();
                line_below(&x, &column)
            })
            .collect();
        Ok(Grid2 {
            x,
            y,
            z,
            x_uniform,
            y_guide,
            column_range,
            column_floor,
        })
    }

    /// The torque axis (N·m).
    pub fn x(&self) -> &[f64] {
        &self.x
    }

    /// The speed axis (rad/s).
    pub fn y(&self) -> &[f64] {
        &self.y
    }

    /// The values, `z[i * y.len() + j]` at (x[i], y[j]).
    pub fn z(&self) -> &[f64] {
        &self.z
    }

    /// See the field.
    pub fn x_uniform(&self) -> Option<UniformAxis> {
        self.x_uniform
    }

    /// See the field.
    pub fn column_range(&self) -> &[(f64, f64)] {
        &self.column_range
    }

    /// See the field.
    pub fn column_floor(&self) -> &[(f64, f64)] {
        &self.column_floor
    }

    /// Bilinear interpolation at (torque x, speed y), each coordinate clamped to its axis.
    pub fn eval(&self, x: f64, y: f64) -> f64 {
        self.eval_at_speed(x, self.speed_segment(y))
    }

    /// The segment of speed y on the speed axis (`segment`).
    #[inline]
    pub fn speed_segment(&self, y: f64) -> (usize, f64) {
        self.y_guide.segment(&self.y, y)
    }

    /// `eval` with the speed axis already located (`segment(&self.y, y)`): a step shares one
    /// speed among all its candidates, so the search is done once per step or gear.
    #[inline]
    pub fn eval_at_speed(&self, x: f64, speed_segment: (usize, f64)) -> f64 {
        let (i, tx) = match &self.x_uniform {
            Some(axis) => axis.segment(x),
            None => segment(&self.x, x),
        };
        let (j, ty) = speed_segment;
        let ny = self.y.len();
        let k = i * ny + j;
        let (z0, z1) = (&self.z[k..k + 2], &self.z[k + ny..k + ny + 2]);
        let lo = z0[0] + ty * (z0[1] - z0[0]);
        let hi = z1[0] + ty * (z1[1] - z1[0]);
        lo + tx * (hi - lo)
    }
}

/// (a, b) with a + b x_i below z_i at every point (`Grid2::column_floor`): the least-squares
/// slope, the intercept lowered until the line touches the points, then by 1e-8 of the points'
/// magnitudes (max |x|, |z| times 1 + |b|). That is far above the roundings of evaluating the
/// line or interpolating the points, and above what the lanes' even torque axis may move a
/// point (`UniformAxis` takes an axis within 1e-9 of its span of even spacing as even: b times
/// 1e-9 of the span is at most 2e-9 of the magnitudes).
fn line_below(x: &[f64], z: &[f64]) -> (f64, f64) {
    let n = x.len() as f64;
    let (mx, mz) = (x.iter().sum::<f64>() / n, z.iter().sum::<f64>() / n);
    let sxx: f64 = x.iter().map(|xi| (xi - mx) * (xi - mx)).sum();
    let sxz: f64 = x.iter().zip(z).map(|(xi, zi)| (xi - mx) * (zi - mz)).sum();
    let b = if sxx > 0.0 { sxz / sxx } else { 0.0 };
    let touch = x
        .iter()
        .zip(z)
        .map(|(xi, zi)| zi - b * xi)
        .fold(f64::INFINITY, f64::min);
    let size = z.iter().chain(x).fold(0.0f64, |m, v| m.max(v.abs())) * (1.0 + b.abs());
    (touch - 1e-8 * size, b)
}

/// The engine maps of MODEL.md (4.17).
#[derive(Clone, Debug, PartialEq)]
pub struct EngineMaps {
    /// Fuel mass flow (g/s) over (crankshaft torque N·m, speed rad/s); every value >= 0.
    pub fuel_gps: Grid2,
    /// Full-load torque T_max(ω) (N·m, >= 0) over speed (rad/s).
    pub full_load: Curve1,
    /// Motoring (drag) torque (N·m, <= 0) over speed (rad/s), felt with the fuel cut.
    pub motoring: Curve1,
}

/// The electric machine maps of MODEL.md (4.18 to 4.22).
#[derive(Clone, Debug, PartialEq)]
pub struct MachineMaps {
    /// Efficiency in (0, 1] over (torque N·m, speed rad/s); the torque axis is either |T| (starts
    /// at >= 0: one value for motoring and generating) or signed T (starts below 0).
    pub efficiency: Grid2,
    /// Torque limit T_mg_max(ω) (N·m, > 0) over speed (rad/s), the same for both directions (4.18).
    pub torque_curve: Curve1,
}

impl MachineMaps {
    /// Efficiency at (torque, speed): if `efficiency.x[0] >= 0` the map is over |T| (one value for
    /// motoring and generating), else over signed T. The result feeds P_mg = T ω / η when motoring
    /// (4.21) and P_mg = T ω η when generating (4.22).
    pub fn efficiency_at(&self, t_nm: f64, w_rad_s: f64) -> f64 {
        self.efficiency_at_speed(t_nm, self.efficiency.speed_segment(w_rad_s))
    }

    /// `efficiency_at` with the speed axis already located (`segment(&efficiency.y, w)`).
    #[inline]
    pub fn efficiency_at_speed(&self, t_nm: f64, speed_segment: (usize, f64)) -> f64 {
        let t = if self.efficiency.x[0] >= 0.0 {
            t_nm.abs()
        } else {
            t_nm
        };
        self.efficiency.eval_at_speed(t, speed_segment)
    }
}

pub use crate::records::MAX_CELL_CURRENTS;

/// Cell open-circuit voltage and effective resistance over SoC in [0, 1] and current magnitude,
/// distinct for charge and discharge: the inputs of the pack current (4.24).
///
/// The resistance at a current between two columns is not interpolated itself: the voltage drop
/// R I is linear in |I| between the columns' currents, and the resistance holds at the first
/// column's value below it and at the last column's value above it (MODEL.md "Battery"). A table
/// of one column is the current-independent resistance of (4.24).
#[derive(Clone, Debug, PartialEq)]
pub struct CellTable {
    /// Open-circuit voltage (V, > 0) over SoC.
    pub(crate) ocv_v: Curve1,
    /// Cell current magnitudes of the resistance columns (A, > 0, strictly increasing).
    pub(crate) current_a: Vec<f64>,
    /// Resistance while charging (Ω, > 0) over SoC, one curve per entry of `current_a`, all on
    /// the SoC axis of `ocv_v`.
    pub(crate) r_charge_ohm: Vec<Curve1>,
    /// Resistance while discharging (Ω, > 0), as `r_charge_ohm`.
    pub(crate) r_discharge_ohm: Vec<Curve1>,
    /// R1 of the RC branch (Ω, >= 0) over SoC, on the SoC axis of `ocv_v` (MODEL.md 4.27).
    pub(crate) rc_r_ohm: Curve1,
    /// The RC branch's time constant (s, > 0) over SoC (4.27).
    pub(crate) rc_tau_s: Curve1,
    /// M(SoC), the hysteresis half-gap (V, >= 0): the OCV seen is OCV + M h (4.28, 4.29).
    pub(crate) hyst_v: Curve1,
    /// gamma, the rate at which h moves towards its bound per Ah of cell throughput (1/Ah, >= 0;
    /// 4.28).
    pub(crate) hyst_rate_per_ah: Curve1,
    /// E_a / R of the resistances R0 and R1 (K, >= 0) over SoC: at cell temperature T they are
    /// the table's times exp(E_a / R (1 / T - 1 / T_ref)), T_ref = [`CELL_TABLE_TEMP_K`] (4.31).
    pub(crate) r_arrhenius_k: Curve1,
    /// Whether any dynamic curve differs from the static cell's (set where the curves are).
    pub(crate) dynamic: bool,
}

/// The names of the cell table's optional dynamic columns, in the order of the file.
pub const CELL_DYNAMIC_COLUMNS: [&str; 4] = ["rc_r_ohm", "rc_tau_s", "hyst_v", "hyst_rate_per_ah"];

/// The optional column after the dynamic ones: E_a / R of the resistances (K, 4.31).
pub const CELL_ARRHENIUS_COLUMN: &str = "r_arrhenius_k";

/// The temperature the table's resistances hold at (K): the measurements' 25 °C (4.31).
pub const CELL_TABLE_TEMP_K: f64 = 298.15;

/// The values of the dynamic curves in a table without them: no RC branch (R1 = 0, tau = 1 s)
/// and no hysteresis (M = 0, gamma = 0), which is the static cell exactly.
pub const CELL_STATIC_DYNAMICS: [f64; 4] = [0.0, 1.0, 0.0, 0.0];

/// The cell's dynamics over one step of dt at a SoC ([`CellTable::dynamics_at`]; `model::battery` works with it).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Dynamics {
    /// e^(-dt/tau), the RC branch's decay over the step (4.27).
    pub decay: f64,
    /// tau/dt (1 - decay): the step mean of v_rc's free part (4.30).
    pub mean: f64,
    /// R1 of the RC branch (Ω), at the cell's temperature (times `r_scale`).
    pub r1_ohm: f64,
    /// exp(E_a / R (1 / T - 1 / T_ref)), the factor of the resistances R0 and R1 at the cell's
    /// temperature (4.31); 1 at T_ref or with E_a = 0.
    pub r_scale: f64,
    /// M, the hysteresis half-gap (V).
    pub hyst_v: f64,
    /// gamma (1/Ah of cell throughput).
    pub hyst_rate_per_ah: f64,
}

impl CellTable {
    /// A cell table, its shape checked (what the step's fixed-size arrays and lookups rely on):
    /// 1 to [`MAX_CELL_CURRENTS`] current columns, positive and strictly increasing, one
    /// charge and one discharge resistance curve per column, every curve on the OCV's SoC axis,
    /// every value finite with the OCV and the resistances > 0; a usage error naming the part.
    pub fn new(
        ocv_v: Curve1,
        current_a: Vec<f64>,
        r_charge_ohm: Vec<Curve1>,
        r_discharge_ohm: Vec<Curve1>,
    ) -> crate::Result<CellTable> {
        let bad = |m: String| Err(crate::Error::Usage(format!("cell table: {m}")));
        let n = current_a.len();
        if n == 0 || n > MAX_CELL_CURRENTS {
            return bad(format!("1 to {MAX_CELL_CURRENTS} current columns, got {n}"));
        }
        let rising = |w: &[f64]| w[1].partial_cmp(&w[0]) == Some(std::cmp::Ordering::Greater);
        let finite = current_a.iter().all(|c| c.is_finite());
        if !finite || current_a[0] <= 0.0 || !current_a.windows(2).all(rising) {
            return bad(format!(
                "currents must be > 0 and increasing, got {current_a:?}"
            ));
        }
        if r_charge_ohm.len() != n || r_discharge_ohm.len() != n {
            return bad(format!(
                "{n} current columns but {} charge and {} discharge curves",
                r_charge_ohm.len(),
                r_discharge_ohm.len()
            ));
        }
        let positive = |c: &Curve1| c.y.iter().all(|v| v.is_finite() && *v > 0.0);
        if !positive(&ocv_v) {
            return bad("the OCV must be finite and > 0".into());
        }
        for (branch, curves) in [("charge", &r_charge_ohm), ("discharge", &r_discharge_ohm)] {
            if let Some(k) = curves.iter().position(|c| c.x != ocv_v.x || !positive(c)) {
                return bad(format!(
                    "{branch} resistance {k} must lie on the OCV's SoC axis, finite and > 0"
                ));
            }
        }
        let flat = |v: f64| Curve1::new(ocv_v.x.clone(), vec![v; ocv_v.x.len()]);
        let [r1, tau, m, gamma] = CELL_STATIC_DYNAMICS.map(|v| flat(v).expect("the OCV's axis"));
        let arrhenius = flat(0.0).expect("the OCV's axis");
        Ok(CellTable {
            ocv_v,
            current_a,
            r_charge_ohm,
            r_discharge_ohm,
            rc_r_ohm: r1,
            rc_tau_s: tau,
            hyst_v: m,
            hyst_rate_per_ah: gamma,
            r_arrhenius_k: arrhenius,
            dynamic: false,
        })
    }

    /// A cell table with dynamics ([`CellTable::new`]'s checks, then): one RC branch of
    /// resistance `rc_r_ohm` (>= 0) and time constant `rc_tau_s` (> 0), the hysteresis half-gap
    /// `hyst_v` (>= 0) and rate `hyst_rate_per_ah` (>= 0), every curve on the OCV's SoC axis and
    /// finite; a usage error naming the column (MODEL.md 4.27 to 4.30).
    #[allow(clippy::too_many_arguments)]
    pub fn with_dynamics(
        ocv_v: Curve1,
        current_a: Vec<f64>,
        r_charge_ohm: Vec<Curve1>,
        r_discharge_ohm: Vec<Curve1>,
        rc_r_ohm: Curve1,
        rc_tau_s: Curve1,
        hyst_v: Curve1,
        hyst_rate_per_ah: Curve1,
    ) -> crate::Result<CellTable> {
        let mut t = CellTable::new(ocv_v, current_a, r_charge_ohm, r_discharge_ohm)?;
        let curves = [&rc_r_ohm, &rc_tau_s, &hyst_v, &hyst_rate_per_ah];
        for (k, (name, c)) in CELL_DYNAMIC_COLUMNS.iter().zip(curves).enumerate() {
            let (ok, need) = if k == 1 {
                (c.y.iter().all(|v| v.is_finite() && *v > 0.0), "> 0")
            } else {
                (c.y.iter().all(|v| v.is_finite() && *v >= 0.0), ">= 0")
            };
            if c.x != t.ocv_v.x || !ok {
                return Err(crate::Error::Usage(format!(
                    "cell table: {name} must lie on the OCV's SoC axis, finite and {need}"
                )));
            }
        }
        t.rc_r_ohm = rc_r_ohm;
        t.rc_tau_s = rc_tau_s;
        t.hyst_v = hyst_v;
        t.hyst_rate_per_ah = hyst_rate_per_ah;
        t.set_dynamic();
        Ok(t)
    }

    /// This table with its resistances R0 and R1 depending on the cell's temperature (4.31):
    /// `r_arrhenius_k` is E_a / R (K, finite and >= 0) over the OCV's SoC axis; a usage error
    /// naming the column otherwise.
    pub fn with_arrhenius(mut self, r_arrhenius_k: Curve1) -> crate::Result<CellTable> {
        if r_arrhenius_k.x != self.ocv_v.x
            || !r_arrhenius_k.y.iter().all(|v| v.is_finite() && *v >= 0.0)
        {
            return Err(crate::Error::Usage(format!(
                "cell table: {CELL_ARRHENIUS_COLUMN} must lie on the OCV's SoC axis, finite and >= 0"
            )));
        }
        self.r_arrhenius_k = r_arrhenius_k;
        self.set_dynamic();
        Ok(self)
    }

    /// Sets `dynamic`: whether any dynamic curve differs from the static cell's.
    fn set_dynamic(&mut self) {
        self.dynamic = self
            .dynamic_curves()
            .iter()
            .zip(CELL_STATIC_DYNAMICS)
            .any(|(c, v)| c.y.iter().any(|y| *y != v))
            || self.has_arrhenius();
    }

    /// Whether the resistances depend on the temperature (any E_a / R > 0): the writer adds the
    /// column then.
    pub fn has_arrhenius(&self) -> bool {
        self.r_arrhenius_k.y.iter().any(|v| *v != 0.0)
    }

    /// E_a / R of the resistances (K) over SoC (4.31).
    pub fn r_arrhenius_k(&self) -> &Curve1 {
        &self.r_arrhenius_k
    }

    /// Whether any dynamic curve differs from the static cell's ([`CELL_STATIC_DYNAMICS`]) or
    /// the resistances depend on the temperature: the writer adds the dynamic columns then.
    pub fn has_dynamics(&self) -> bool {
        self.dynamic
    }

    /// The dynamic curves in the order of [`CELL_DYNAMIC_COLUMNS`].
    pub fn dynamic_curves(&self) -> [&Curve1; 4] {
        [
            &self.rc_r_ohm,
            &self.rc_tau_s,
            &self.hyst_v,
            &self.hyst_rate_per_ah,
        ]
    }

    /// R1 of the RC branch (Ω) over SoC.
    pub fn rc_r_ohm(&self) -> &Curve1 {
        &self.rc_r_ohm
    }

    /// The RC branch's time constant (s) over SoC.
    pub fn rc_tau_s(&self) -> &Curve1 {
        &self.rc_tau_s
    }

    /// The hysteresis half-gap M (V) over SoC.
    pub fn hyst_v(&self) -> &Curve1 {
        &self.hyst_v
    }

    /// The hysteresis rate gamma (1/Ah) over SoC.
    pub fn hyst_rate_per_ah(&self) -> &Curve1 {
        &self.hyst_rate_per_ah
    }

    /// The cell's dynamics over a step of `dt_s` at `soc` (MODEL.md 4.27, 4.30): the RC
    /// branch's decay e^(-dt/tau) and step mean tau/dt (1 - e^(-dt/tau)) of its free part, with
    /// R1, M and gamma at the SoC (the SoC segment found once), the resistances at the table's
    /// temperature. A step of dt <= 0 has decay 1 and mean 1 (the limit).
    pub fn dynamics_at(&self, soc: f64, dt_s: f64) -> Dynamics {
        self.dynamics_at_temp(soc, dt_s, CELL_TABLE_TEMP_K)
    }

    /// [`CellTable::dynamics_at`] with the cell at `temp_k`: R1 and the factor of R0 scaled by
    /// (4.31). With E_a = 0 or at T_ref the factor is 1 exactly.
    pub fn dynamics_at_temp(&self, soc: f64, dt_s: f64, temp_k: f64) -> Dynamics {
        let (i, t) = self.ocv_v.segment(soc);
        let at = |c: &Curve1| c.y[i] + t * (c.y[i + 1] - c.y[i]);
        let tau = at(&self.rc_tau_s);
        let x = dt_s / tau;
        let (decay, mean) = if x > 0.0 {
            // 1 - e^(-x) as -expm1(-x): no cancellation when the step is short against tau.
            let one_minus = -(-x).exp_m1();
            (1.0 - one_minus, one_minus / x)
        } else {
            (1.0, 1.0)
        };
        let e_k = at(&self.r_arrhenius_k);
        let r_scale = if e_k == 0.0 {
            1.0
        } else {
            (e_k * (1.0 / temp_k - 1.0 / CELL_TABLE_TEMP_K)).exp()
        };
        Dynamics {
            decay,
            mean,
            r1_ohm: at(&self.rc_r_ohm) * r_scale,
            r_scale,
            hyst_v: at(&self.hyst_v),
            hyst_rate_per_ah: at(&self.hyst_rate_per_ah),
        }
    }

    /// Open-circuit voltage (V) over SoC.
    pub fn ocv_v(&self) -> &Curve1 {
        &self.ocv_v
    }

    /// Cell current magnitudes of the resistance columns (A).
    pub fn current_a(&self) -> &[f64] {
        &self.current_a
    }

    /// Resistance while charging (Ω) over SoC, one curve per current column.
    pub fn r_charge_ohm(&self) -> &[Curve1] {
        &self.r_charge_ohm
    }

    /// Resistance while discharging (Ω) over SoC, one curve per current column.
    pub fn r_discharge_ohm(&self) -> &[Curve1] {
        &self.r_discharge_ohm
    }

    /// The resistance of every column at `soc`, (charge, discharge); entries past
    /// `current_a.len()` are 0. The SoC segment is found once for all columns.
    pub fn resistances_at(&self, soc: f64) -> ([f64; MAX_CELL_CURRENTS], [f64; MAX_CELL_CURRENTS]) {
        let (i, t) = self.ocv_v.segment(soc);
        let mut r_ch = [0.0; MAX_CELL_CURRENTS];
        let mut r_dis = [0.0; MAX_CELL_CURRENTS];
        for k in 0..self.current_a.len() {
            let (c, d) = (&self.r_charge_ohm[k].y, &self.r_discharge_ohm[k].y);
            r_ch[k] = c[i] + t * (c[i + 1] - c[i]);
            r_dis[k] = d[i] + t * (d[i + 1] - d[i]);
        }
        (r_ch, r_dis)
    }
}

// ---------------------------------------------------------------------------------------------
// CSV reading
// ---------------------------------------------------------------------------------------------

use crate::csvtext::Row;

/// Reads a CSV file into rows (`csvtext::rows`: `#` comment lines and blank lines skipped, file
/// line numbers kept), dropping rows whose cells are all empty.
fn read_rows(path: &Path) -> Result<Vec<Row>> {
    let bytes = crate::input::read_capped(path, crate::input::MAX_TABLE_BYTES)
        .map_err(|e| Error::input(path, format!("cannot read the file: {e}")))?;
    let text = std::str::from_utf8(&bytes)
        .map_err(|e| Error::input(path, format!("not UTF-8 text: {e}")))?;
    let mut rows = crate::csvtext::rows(text)
        .map_err(|(line, e)| Error::input(path, format!("line {line}: malformed CSV: {e}")))?;
    rows.retain(|r| !r.cells.iter().all(|c| c.is_empty()));
    if rows.is_empty() {
        return Err(Error::input(
            path,
            "no header row: the file has no data lines",
        ));
    }
    Ok(rows)
}

/// Parses one cell as a finite number; `what` names the quantity in the message.
/// A map value refused: the file, its line and 1-based column, the field, the value and why.
fn bad_value(path: &Path, line: u64, col: usize, what: &str, v: f64, problem: &str) -> Error {
    Error::input(
        path,
        format!("line {line}, column {}: {what} {v} {problem}", col + 1),
    )
}

fn parse_cell(path: &Path, line: u64, col: usize, what: &str, cell: &str) -> Result<f64> {
    let v: f64 = cell.parse().map_err(|_| {
        Error::input(
            path,
            format!(
                "line {line}, column {}: {what} '{}' is not a number",
                col + 1,
                crate::input::shown(cell)
            ),
        )
    })?;
    if !v.is_finite() {
        return Err(Error::input(
            path,
            format!(
                "line {line}, column {}: {what} '{cell}' is not finite",
                col + 1
            ),
        ));
    }
    Ok(v)
}

/// Checks that a row has as many cells as the header (no ragged rows).
fn check_width(path: &Path, row: &Row, width: usize) -> Result<()> {
    if row.cells.len() != width {
        return Err(Error::input(
            path,
            format!(
                "line {}: ragged row: {} cells where the header has {}",
                row.line,
                row.cells.len(),
                width
            ),
        ));
    }
    Ok(())
}

/// Checks that `values` (each with its line and column) form a strictly increasing axis of at
/// least 2 points.
fn check_file_axis(path: &Path, name: &str, values: &[(f64, u64, usize)]) -> Result<()> {
    if values.len() < 2 {
        return Err(Error::input(
            path,
            format!(
                "the {name} axis needs at least 2 points, the file has {}",
                values.len()
            ),
        ));
    }
    for k in 1..values.len() {
        let (prev, _, _) = values[k - 1];
        let (v, line, col) = values[k];
        if v <= prev {
            return Err(Error::input(
                path,
                format!(
                    "line {line}, column {}: the {name} axis is not strictly increasing ({prev} then {v})",
                    col + 1
                ),
            ));
        }
    }
    Ok(())
}

/// A range rule for map values: returns the problem (e.g. "is negative") when `v` is out of range.
type RangeCheck = fn(f64) -> Option<&'static str>;

/// Speed unit named in a header, and its factor to rad/s.
fn speed_factor(unit: &str) -> Option<f64> {
    match unit {
        "speed_rpm" => Some(RPM_TO_RAD_S),
        "speed_rad_s" => Some(1.0),
        _ => None,
    }
}

/// Loads a torque x speed grid; `what` names the values and `check` their range.
fn load_grid(path: &Path, what: &str, check: RangeCheck) -> Result<Grid2> {
    let rows = read_rows(path)?;
    let header = &rows[0];
    let corner = header.cells[0].as_str();
    let factor = match corner.split_once('\\') {
        Some(("torque_nm", unit)) => speed_factor(unit),
        _ => None,
    }
    .ok_or_else(|| {
        Error::input(
            path,
            format!(
                "line {}: unknown header/units '{}': the first cell must be \
                 'torque_nm\\speed_rpm' or 'torque_nm\\speed_rad_s'",
                header.line,
                crate::input::shown(corner)
            ),
        )
    })?;
    let width = header.cells.len();
    let mut speeds = Vec::with_capacity(width.saturating_sub(1));
    for (col, cell) in header.cells.iter().enumerate().skip(1) {
        speeds.push((
            parse_cell(path, header.line, col, "speed", cell)?,
            header.line,
            col,
        ));
    }
    check_file_axis(path, "speed", &speeds)?;
    let mut torques = Vec::with_capacity(rows.len() - 1);
    let mut z = Vec::with_capacity((rows.len() - 1) * speeds.len());
    for row in &rows[1..] {
        check_width(path, row, width)?;
        torques.push((
            parse_cell(path, row.line, 0, "torque", &row.cells[0])?,
            row.line,
            0,
        ));
        for (col, cell) in row.cells.iter().enumerate().skip(1) {
            let v = parse_cell(path, row.line, col, what, cell)?;
            if let Some(problem) = check(v) {
                return Err(bad_value(path, row.line, col, what, v, problem));
            }
            z.push(v);
        }
    }
    check_file_axis(path, "torque", &torques)?;
    let x = torques.iter().map(|(v, _, _)| *v).collect();
    let y = speeds.iter().map(|(v, _, _)| *v * factor).collect();
    Grid2::new(x, y, z).map_err(|e| Error::input(path, e))
}

/// Loads a speed -> torque curve; `what` names the torque and `check` its range.
fn load_curve(path: &Path, what: &str, check: RangeCheck) -> Result<Curve1> {
    let rows = read_rows(path)?;
    let header = &rows[0];
    let factor = match header.cells.as_slice() {
        [speed, torque] if torque == "torque_nm" => speed_factor(speed),
        _ => None,
    }
    .ok_or_else(|| {
        Error::input(
            path,
            format!(
                "line {}: unknown header/units '{}': expected 'speed_rpm,torque_nm' or 'speed_rad_s,torque_nm'",
                header.line,
                crate::input::shown(&header.cells.join(","))
            ),
        )
    })?;
    let mut speeds = Vec::with_capacity(rows.len() - 1);
    let mut torques = Vec::with_capacity(rows.len() - 1);
    for row in &rows[1..] {
        check_width(path, row, 2)?;
        speeds.push((
            parse_cell(path, row.line, 0, "speed", &row.cells[0])?,
            row.line,
            0,
        ));
        let t = parse_cell(path, row.line, 1, what, &row.cells[1])?;
        if let Some(problem) = check(t) {
            return Err(Error::input(
                path,
                format!("line {}, column 2: {what} {t} {problem}", row.line),
            ));
        }
        torques.push(t);
    }
    check_file_axis(path, "speed", &speeds)?;
    let x = speeds.iter().map(|(v, _, _)| *v * factor).collect();
    Curve1::new(x, torques).map_err(|e| Error::input(path, e))
}

fn negative(v: f64) -> Option<&'static str> {
    (v < 0.0).then_some("is negative (must be >= 0)")
}

fn positive(v: f64) -> Option<&'static str> {
    (v > 0.0).then_some("is positive (a drag torque must be <= 0)")
}

fn not_positive(v: f64) -> Option<&'static str> {
    (v <= 0.0).then_some("is not positive (must be > 0)")
}

fn not_efficiency(v: f64) -> Option<&'static str> {
    (v <= 0.0 || v > 1.0).then_some("is outside (0, 1]")
}

/// Loads the engine maps: the fuel grid (g/s, >= 0), the full-load curve (N·m, >= 0) and the
/// motoring curve (N·m, <= 0).
pub fn load_engine(fuel: &Path, full_load: &Path, motoring: &Path) -> Result<EngineMaps> {
    Ok(EngineMaps {
        fuel_gps: load_grid(fuel, "fuel flow", negative)?,
        full_load: load_curve(full_load, "full-load torque", negative)?,
        motoring: load_curve(motoring, "motoring torque", positive)?,
    })
}

/// Loads the machine maps: the efficiency grid (values in (0, 1], torque axis |T| or signed T)
/// and the torque-limit curve (N·m, > 0).
pub fn load_machine(efficiency: &Path, torque_curve: &Path) -> Result<MachineMaps> {
    Ok(MachineMaps {
        efficiency: load_grid(efficiency, "efficiency", not_efficiency)?,
        torque_curve: load_curve(torque_curve, "torque limit", not_positive)?,
    })
}

/// The current of a resistance column header `r_<branch>_ohm_at_<I>_a` (None when the name has
/// another shape or I is not a positive finite number).
fn column_current(name: &str, branch: &str) -> Option<f64> {
    let i: f64 = name
        .strip_prefix(&format!("r_{branch}_ohm_at_"))?
        .strip_suffix("_a")?
        .parse()
        .ok()?;
    (i.is_finite() && i > 0.0).then_some(i)
}

/// The current columns of a cell table header after `soc,ocv_v`: either the one-column form
/// `r_charge_ohm,r_discharge_ohm` (current-independent resistance), or n charge columns
/// `r_charge_ohm_at_<I>_a` then n discharge columns `r_discharge_ohm_at_<I>_a` with the same
/// currents, strictly increasing, n from 1 to [`MAX_CELL_CURRENTS`].
fn cell_currents(path: &Path, header: &Row, cells: &[String]) -> Result<Vec<f64>> {
    let bad = |why: String| {
        Error::input(
            path,
            format!(
                "line {}: unknown header/units '{}': expected 'soc,ocv_v,r_charge_ohm,r_discharge_ohm' \
                 or 'soc,ocv_v' then r_charge_ohm_at_<I>_a columns and as many r_discharge_ohm_at_<I>_a \
                 columns (I in A){why}",
                header.line,
                crate::input::shown(&cells.join(","))
            ),
        )
    };
    if cells.len() < 4 || cells[0] != "soc" || cells[1] != "ocv_v" {
        return Err(bad(String::new()));
    }
    if cells[2..] == ["r_charge_ohm", "r_discharge_ohm"] {
        return Ok(vec![1.0]);
    }
    let rest = &cells[2..];
    if !rest.len().is_multiple_of(2) || rest.len() / 2 > MAX_CELL_CURRENTS {
        return Err(bad(format!(
            ": {} resistance columns, where charge and discharge need as many, at most {MAX_CELL_CURRENTS} each",
            rest.len()
        )));
    }
    let n = rest.len() / 2;
    let mut currents = Vec::with_capacity(n);
    for k in 0..n {
        let (ch, dis) = (&rest[k], &rest[n + k]);
        let (Some(i), Some(j)) = (
            column_current(ch, "charge"),
            column_current(dis, "discharge"),
        ) else {
            return Err(bad(format!(
                ": column {} '{ch}' or column {} '{dis}'",
                k + 3,
                n + k + 3
            )));
        };
        if i != j {
            return Err(bad(format!(
                ": column {} is at {i} A but column {} at {j} A (the discharge columns repeat the charge currents)",
                k + 3,
                n + k + 3
            )));
        }
        if k > 0 && i <= currents[k - 1] {
            return Err(bad(format!(
                ": the column currents are not strictly increasing ({} then {i} A)",
                currents[k - 1]
            )));
        }
        currents.push(i);
    }
    Ok(currents)
}

/// How many dynamic columns a header ends with: the four of [`CELL_DYNAMIC_COLUMNS`] in order,
/// optionally followed by [`CELL_ARRHENIUS_COLUMN`] (4 or 5), or none (0); an error when it
/// names some of them but not so.
fn cell_dynamic_columns(path: &Path, header: &Row) -> Result<usize> {
    let cells = &header.cells;
    let four_at = |end: usize| end >= 4 && cells[end - 4..end] == CELL_DYNAMIC_COLUMNS;
    let n = cells.len();
    let with_arrhenius = n >= 5 && cells[n - 1] == CELL_ARRHENIUS_COLUMN && four_at(n - 1);
    let count = if with_arrhenius {
        5
    } else if four_at(n) {
        4
    } else {
        0
    };
    let named = cells[..n - count]
        .iter()
        .any(|c| CELL_DYNAMIC_COLUMNS.contains(&c.as_str()) || c.as_str() == CELL_ARRHENIUS_COLUMN);
    if named {
        return Err(Error::input(
            path,
            format!(
                "line {}: the dynamic columns must be all four of '{}', in that order, after the resistance columns, optionally followed by '{CELL_ARRHENIUS_COLUMN}' (or none of them)",
                header.line,
                CELL_DYNAMIC_COLUMNS.join(",")
            ),
        ));
    }
    Ok(count)
}

/// Loads a cell table: header `soc,ocv_v` then the resistance columns ([`cell_currents`]),
/// optionally followed by the dynamic columns `rc_r_ohm,rc_tau_s,hyst_v,hyst_rate_per_ah`
/// (R1 >= 0 Ω, tau > 0 s, M >= 0 V, gamma >= 0 1/Ah; MODEL.md 4.27 to 4.30; without them the
/// static cell: R1 = 0, tau = 1, M = 0, gamma = 0) and, after them, optionally `r_arrhenius_k`
/// (E_a / R >= 0 K of the resistances, 4.31; without it 0: the resistances at any temperature
/// are the table's); SoC strictly increasing from 0 to 1
/// inclusive, OCV > 0 and never falling with the SoC, resistances > 0, and on every row a
/// voltage drop R I that grows with the current, with a discharge power I (OCV - R I) that
/// grows too (so that the pack current of a power is unique, 4.24).
pub fn load_cell_table(path: &Path) -> Result<CellTable> {
    let rows = read_rows(path)?;
    let header = &rows[0];
    let n_dyn = cell_dynamic_columns(path, header)?;
    let dynamic = n_dyn > 0;
    let currents = cell_currents(path, header, &header.cells[..header.cells.len() - n_dyn])?;
    let n = currents.len();
    let width = 2 + 2 * n + n_dyn;
    let mut dyn_y: Vec<Vec<f64>> = vec![Vec::new(); n_dyn];
    let mut soc = Vec::with_capacity(rows.len() - 1);
    let mut ocv = Vec::with_capacity(rows.len() - 1);
    let mut r_ch: Vec<Vec<f64>> = vec![Vec::new(); n];
    let mut r_dis: Vec<Vec<f64>> = vec![Vec::new(); n];
    for row in &rows[1..] {
        check_width(path, row, width)?;
        soc.push((
            parse_cell(path, row.line, 0, "SoC", &row.cells[0])?,
            row.line,
            0,
        ));
        let mut values = Vec::with_capacity(width - 1);
        for col in 1..2 + 2 * n {
            let what = match col {
                1 => "OCV",
                c if c < 2 + n => "charge resistance",
                _ => "discharge resistance",
            };
            let v = parse_cell(path, row.line, col, what, &row.cells[col])?;
            if let Some(problem) = not_positive(v) {
                return Err(bad_value(path, row.line, col, what, v, problem));
            }
            values.push(v);
        }
        for (k, col) in (2 + 2 * n..width).enumerate() {
            let what = CELL_DYNAMIC_COLUMNS
                .get(k)
                .copied()
                .unwrap_or(CELL_ARRHENIUS_COLUMN);
            let v = parse_cell(path, row.line, col, what, &row.cells[col])?;
            let problem = if k == 1 { not_positive(v) } else { negative(v) };
            if let Some(problem) = problem {
                return Err(bad_value(path, row.line, col, what, v, problem));
            }
            dyn_y[k].push(v);
        }
        let u = values[0];
        for (branch, r, first_col) in [
            ("charge", &values[1..1 + n], 3),
            ("discharge", &values[1 + n..], 3 + n),
        ] {
            for k in 1..n {
                let (d0, d1) = (r[k - 1] * currents[k - 1], r[k] * currents[k]);
                let p_falls =
                    branch == "discharge" && currents[k] * (u - d1) <= currents[k - 1] * (u - d0);
                if d1 <= d0 || p_falls {
                    return Err(Error::input(
                        path,
                        format!(
                            "line {}, column {}: {branch} resistance {}: the voltage drop R I ({d1} V at {} A) must exceed {d0} V at {} A{}",
                            row.line,
                            first_col + k,
                            r[k],
                            currents[k],
                            currents[k - 1],
                            if p_falls { ", and the power I (OCV - R I) must grow with the current" } else { "" }
                        ),
                    ));
                }
            }
        }
        ocv.push(u);
        for k in 0..n {
            r_ch[k].push(values[1 + k]);
            r_dis[k].push(values[1 + n + k]);
        }
    }
    check_file_axis(path, "SoC", &soc)?;
    let (first, first_line, _) = soc[0];
    let (last, last_line, _) = soc[soc.len() - 1];
    if first != 0.0 || last != 1.0 {
        let line = if first != 0.0 { first_line } else { last_line };
        return Err(Error::input(
            path,
            format!("line {line}: the SoC axis must cover [0, 1] exactly: it runs from {first} to {last}"),
        ));
    }
    // The open-circuit voltage of a cell rises with its charge: a falling OCV would make
    // charging lower the voltage and the energy terms change sign (MODEL.md "Battery").
    if let Some(k) = (1..ocv.len()).find(|&k| ocv[k] < ocv[k - 1]) {
        return Err(Error::input(
            path,
            format!(
                "line {}, column 2: OCV {} V at SoC {} is below {} V at SoC {} (line {}): the open-circuit voltage must not fall as the SoC rises",
                soc[k].1, ocv[k], soc[k].0, ocv[k - 1], soc[k - 1].0, soc[k - 1].1
            ),
        ));
    }
    let x: Vec<f64> = soc.iter().map(|(v, _, _)| *v).collect();
    let curve = |y: Vec<f64>| Curve1::new(x.clone(), y).map_err(|e| Error::input(path, e));
    let (ocv, r_ch, r_dis) = (
        curve(ocv)?,
        r_ch.into_iter().map(curve).collect::<Result<Vec<_>>>()?,
        r_dis.into_iter().map(curve).collect::<Result<Vec<_>>>()?,
    );
    let table = if dynamic {
        let mut d = dyn_y.into_iter().map(curve);
        let mut next = || d.next().expect("four dynamic columns");
        let (r1, tau, m, gamma) = (next()?, next()?, next()?, next()?);
        let t = CellTable::with_dynamics(ocv, currents, r_ch, r_dis, r1, tau, m, gamma);
        match d.next() {
            Some(e) => {
                let e = e?;
                t.and_then(|t| t.with_arrhenius(e))
            }
            None => t,
        }
    } else {
        CellTable::new(ocv, currents, r_ch, r_dis)
    };
    table.map_err(|e| Error::input(path, e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The cell table's shape is checked where it is built: more current columns than the step's
    /// arrays hold, unsorted currents, a missing curve or one on another SoC axis are refused.
    #[test]
    fn cell_tables_are_checked_where_they_are_built() {
        let soc = vec![0.0, 1.0];
        let c = |y: Vec<f64>| Curve1::new(soc.clone(), y).unwrap();
        let ocv = c(vec![3.0, 3.4]);
        let r = |n: usize| (0..n).map(|_| c(vec![0.01, 0.01])).collect::<Vec<_>>();
        assert!(CellTable::new(ocv.clone(), vec![1.0, 2.0], r(2), r(2)).is_ok());
        let nine: Vec<f64> = (1..=9).map(|k| k as f64).collect();
        let e = CellTable::new(ocv.clone(), nine, r(9), r(9))
            .unwrap_err()
            .to_string();
        assert!(e.contains("1 to 8 current columns, got 9"), "{e}");
        assert!(CellTable::new(ocv.clone(), vec![2.0, 1.0], r(2), r(2)).is_err());
        assert!(CellTable::new(ocv.clone(), vec![1.0, 2.0], r(1), r(2)).is_err());
        let other = Curve1::new(vec![0.0, 0.5], vec![0.01, 0.01]).unwrap();
        let e = CellTable::new(ocv, vec![1.0], vec![other], r(1))
            .unwrap_err()
            .to_string();
        assert!(e.contains("charge resistance 0"), "{e}");
    }
    use std::path::PathBuf;

    // ----- segment / eval on hand-worked points -----

    #[test]
    fn segment_hand_worked() {
        let axis = [0.0, 10.0, 20.0, 40.0];
        // 25 lies in [20, 40]: i = 2, t = (25 - 20) / (40 - 20) = 5 / 20 = 0.25.
        assert_eq!(segment(&axis, 25.0), (2, 0.25));
        // 5 lies in [0, 10]: i = 0, t = 5 / 10 = 0.5.
        assert_eq!(segment(&axis, 5.0), (0, 0.5));
        // On a knot the segment starting there is chosen: 10 -> i = 1, t = 0.
        assert_eq!(segment(&axis, 10.0), (1, 0.0));
        // The last knot belongs to the last segment: i = n - 2 = 2, t = 1.
        assert_eq!(segment(&axis, 40.0), (2, 1.0));
        // Below the axis: i = 0, t = (-5 - 0) / 10 = -0.5 clamped to 0.
        assert_eq!(segment(&axis, -5.0), (0, 0.0));
        // Above: i = 2, t = (100 - 20) / 20 = 4 clamped to 1.
        assert_eq!(segment(&axis, 100.0), (2, 1.0));
        // A 2-point axis: one segment, 0.3 -> t = 0.3.
        assert_eq!(segment(&[0.0, 1.0], 0.3), (0, 0.3));
        // Degenerate axes do not panic.
        assert_eq!(segment(&[1.0], 3.0), (0, 0.0));
    }

    #[test]
    fn segment_matches_linear_scan() {
        // Uneven axis of 7 points; every probe is checked against the definition directly.
        let axis = [-3.0, -1.0, 0.0, 0.5, 2.0, 7.0, 8.0];
        let mut x = -5.0;
        while x < 10.0 {
            let (i, t) = segment(&axis, x);
            let want_i = (0..axis.len() - 1)
                .rev()
                .find(|&k| axis[k] <= x)
                .unwrap_or(0);
            let want_t = ((x - axis[want_i]) / (axis[want_i + 1] - axis[want_i])).clamp(0.0, 1.0);
            assert_eq!(i, want_i, "x = {x}");
            assert!((t - want_t).abs() < 1e-15, "x = {x}");
            x += 0.125;
        }
        // Axes of every length from 2 to 40 (uneven spacing), probed below, above, at and between
        // every knot, and at NaN: the index of the definition and its fraction, exactly.
        for n in 2..=40usize {
            let axis: Vec<f64> = (0..n).map(|k| (k * k) as f64 * 0.5 + k as f64).collect();
            let mut probes = vec![axis[0] - 1.0, axis[n - 1] + 1.0, f64::NAN];
            for k in 0..n {
                probes.push(axis[k]);
                if k + 1 < n {
                    probes.push(0.5 * (axis[k] + axis[k + 1]));
                }
            }
            for x in probes {
                let want_i = (0..n - 1).rev().find(|&k| axis[k] <= x).unwrap_or(0);
                let want_t =
                    ((x - axis[want_i]) / (axis[want_i + 1] - axis[want_i])).clamp(0.0, 1.0);
                let (i, t) = segment(&axis, x);
                assert_eq!(i, want_i, "n = {n}, x = {x}");
                assert!(
                    t == want_t || (t.is_nan() && want_t.is_nan()),
                    "n = {n}, x = {x}"
                );
            }
        }
    }

    #[test]
    fn column_floors_and_ranges_bound_every_column() {
        // A convex, a concave and a wavy column over an uneven torque axis, and the shipped
        // fuel map: each floor line is below every point of its column, and touches one to
        // within its margin (1e-8 of the magnitudes); each range holds the column's values.
        let x = vec![-20.0, 0.0, 15.0, 40.0, 80.0, 150.0];
        let y = vec![100.0, 200.0, 300.0];
        let column = |j: usize, t: f64| match j {
            0 => 0.2 + 1e-4 * t * t,
            1 => 5.0 - (t - 60.0).abs() * 0.01,
            _ => 1.0 + 0.3 * (t * 0.1).sin(),
        };
        let z: Vec<f64> = x
            .iter()
            .flat_map(|&t| (0..y.len()).map(move |j| column(j, t)))
            .collect();
        let synthetic = Grid2::new(x, y, z).unwrap();
        let maps = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("designs/maps");
        let shipped = load_engine(
            &maps.join("engine_fuel_gps.csv"),
            &maps.join("engine_full_load.csv"),
            &maps.join("engine_motoring.csv"),
        )
        .expect("the shipped engine maps load");
        let grids = [synthetic, shipped.fuel_gps];
        for g in &grids {
            let ny = g.y.len();
            for j in 0..ny {
                let (a, b) = g.column_floor[j];
                let (lo, hi) = g.column_range[j];
                let mut gap = f64::INFINITY;
                let mut size = 0.0f64;
                for (i, &t) in g.x.iter().enumerate() {
                    let v = g.z[i * ny + j];
                    assert!(a + b * t <= v, "column {j}, point {i}");
                    assert!(lo <= v && v <= hi, "column {j}, point {i}");
                    gap = gap.min(v - (a + b * t));
                    size = size.max(v.abs()).max(t.abs());
                }
                assert!(
                    gap <= 2e-8 * size * (1.0 + b.abs()),
                    "column {j}: gap {gap}"
                );
            }
        }
    }

    #[test]
    fn a_guided_segment_is_segment_to_the_bit() {
        // Axes even to rounding (rpm to rad/s, as the shipped maps' speed axes), uneven ones
        // (the shipped SoC axis and full-load speeds, a quadratic one), a 2-point axis; each with
        // its own guide, and the uneven one with another axis' guide (still right, only slower).
        let rpm = |points: &[f64]| -> Vec<f64> {
            points
                .iter()
                .map(|r| r * std::f64::consts::PI / 30.0)
                .collect()
        };
        let even: Vec<f64> = (0..27).map(|k| 800.0 + 200.0 * k as f64).collect();
        let soc = [
            0.0, 0.01, 0.02, 0.03, 0.05, 0.075, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5,
            0.55, 0.6, 0.65, 0.7, 0.75, 0.8, 0.85, 0.9, 0.925, 0.95, 0.965, 0.98, 0.99, 1.0,
        ];
        let full_load = [
            800.0, 1000.0, 1250.0, 1500.0, 1850.0, 3000.0, 4000.0, 5000.0, 5500.0,
        ];
        let quadratic: Vec<f64> = (0..40).map(|k| (k * k) as f64 + 0.5 * k as f64).collect();
        let axes = [
            rpm(&even),
            soc.to_vec(),
            rpm(&full_load),
            quadratic.clone(),
            vec![-1.0, 2.0],
        ];
        let mut cases: Vec<(Vec<f64>, AxisGuide)> =
            axes.iter().map(|a| (a.clone(), AxisGuide::of(a))).collect();
        cases.push((quadratic, AxisGuide::of(&soc)));
        for (axis, guide) in cases {
            let n = axis.len();
            let mut probes = vec![axis[0] - 1.0, axis[n - 1] + 1.0, f64::NAN, -1e300, 1e300];
            for k in 0..n {
                probes.extend([axis[k], axis[k] - 1e-12, axis[k] + 1e-12]);
                if k + 1 < n {
                    probes.push(0.3 * axis[k] + 0.7 * axis[k + 1]);
                }
            }
            for x in probes {
                let (want, got) = (segment(&axis, x), guide.segment(&axis, x));
                assert_eq!(want.0, got.0, "x = {x} on {axis:?}");
                assert_eq!(want.1.to_bits(), got.1.to_bits(), "x = {x} on {axis:?}");
            }
        }
    }

    #[test]
    fn uniform_axes_are_found_and_indexed_like_the_search() {
        // -250..250 step 10 (the machine map's torque axis): inv step 0.1.
        let even: Vec<f64> = (0..51).map(|k| -250.0 + 10.0 * k as f64).collect();
        assert_eq!(uniform_inv_step(&even), Some(0.1));
        // rpm to rad/s keeps an even axis even (to rounding).
        let rads: Vec<f64> = (0..29)
            .map(|k| k as f64 * 500.0 * std::f64::consts::PI / 30.0)
            .collect();
        assert!(uniform_inv_step(&rads).is_some());
        assert_eq!(uniform_inv_step(&[0.0, 1.0, 3.0]), None);
        assert_eq!(uniform_inv_step(&[0.0, 1.0, 2.0 + 1e-6]), None);
        assert_eq!(uniform_inv_step(&[1.0]), None);
        // Hand values: x = -245 -> u = 0.5: (0, 0.5); x = 0 -> u = 25: (25, 0); the ends clamp.
        assert_eq!(segment_uniform(-250.0, 0.1, 51, -245.0), (0, 0.5));
        assert_eq!(segment_uniform(-250.0, 0.1, 51, 0.0), (25, 0.0));
        assert_eq!(segment_uniform(-250.0, 0.1, 51, -300.0), (0, 0.0));
        assert_eq!(segment_uniform(-250.0, 0.1, 51, 250.0), (49, 1.0));
        assert_eq!(segment_uniform(-250.0, 0.1, 51, 1e9), (49, 1.0));
        // Against the search: the same interpolation weight on every probe.
        let mut x = -260.0;
        while x < 260.0 {
            let (i, t) = segment(&even, x);
            let (j, u) = segment_uniform(even[0], 0.1, even.len(), x);
            let (a, b) = (even[i] + t * 10.0, even[j] + u * 10.0);
            assert!((a - b).abs() < 1e-9, "x = {x}: {a} vs {b}");
            x += 0.37;
        }
        // A grid on an even torque axis interpolates as one on the same axis searched.
        let y = vec![0.0, 100.0];
        let z: Vec<f64> = even.iter().flat_map(|t| [t * t, 2.0 * t]).collect();
        let g = Grid2::new(even.clone(), y.clone(), z.clone()).unwrap();
        assert_eq!(g.x_uniform.map(|a| a.inv_step), Some(0.1));
        let searched = Grid2 {
            x_uniform: None,
            ..g.clone()
        };
        for &(tq, w) in &[(-243.3, 10.0), (0.0, 50.0), (17.77, 99.0), (249.9, 0.0)] {
            let (a, b) = (g.eval(tq, w), searched.eval(tq, w));
            assert!((a - b).abs() <= 1e-9 * a.abs().max(1.0), "{tq}: {a} vs {b}");
        }
    }

    #[test]
    fn curve_eval_hand_worked_and_clamped() {
        let c = Curve1::new(vec![0.0, 10.0, 20.0], vec![0.0, 100.0, 50.0]).unwrap();
        // 15: segment [10, 20], t = 0.5: 100 + 0.5 * (50 - 100) = 75.
        assert_eq!(c.eval(15.0), 75.0);
        // 2.5: segment [0, 10], t = 0.25: 0 + 0.25 * 100 = 25.
        assert_eq!(c.eval(2.5), 25.0);
        // Outside: the end values, no extrapolation.
        assert_eq!(c.eval(-1.0), 0.0);
        assert_eq!(c.eval(30.0), 50.0);
    }

    #[test]
    fn grid_eval_hand_worked_and_clamped() {
        // z(0,0) = 1, z(0,100) = 2, z(10,0) = 3, z(10,100) = 5.
        let g = Grid2::new(vec![0.0, 10.0], vec![0.0, 100.0], vec![1.0, 2.0, 3.0, 5.0]).unwrap();
        // (5, 50): along speed at T = 0: 1 + 0.5 * (2 - 1) = 1.5; at T = 10: 3 + 0.5 * (5 - 3) = 4;
        // along torque: 1.5 + 0.5 * (4 - 1.5) = 2.75.
        assert_eq!(g.eval(5.0, 50.0), 2.75);
        // (2, 25): at T = 0: 1 + 0.25 * 1 = 1.25; at T = 10: 3 + 0.25 * 2 = 3.5;
        // 1.25 + 0.2 * (3.5 - 1.25) = 1.25 + 0.45 = 1.7.
        assert!((g.eval(2.0, 25.0) - 1.7).abs() < 1e-12);
        // The corners are exact, and outside the grid the edge values hold.
        assert_eq!(g.eval(10.0, 100.0), 5.0);
        assert_eq!(g.eval(20.0, 200.0), 5.0);
        assert_eq!(g.eval(-1.0, -1.0), 1.0);
        // Clamped in torque only: T = 99 -> row T = 10, speed 50: 4.
        assert_eq!(g.eval(99.0, 50.0), 4.0);
    }

    #[test]
    fn grid_layout_is_row_per_torque() {
        // 2 torques x 3 speeds: z[i * 3 + j]. At (x[1], y[2]) = (1, 20) the value is z[5].
        let g = Grid2::new(
            vec![0.0, 1.0],
            vec![0.0, 10.0, 20.0],
            vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0],
        )
        .unwrap();
        assert_eq!(g.eval(1.0, 20.0), 5.0);
        assert_eq!(g.eval(0.0, 20.0), 2.0);
        assert_eq!(g.eval(1.0, 0.0), 3.0);
    }

    #[test]
    fn constructors_reject_bad_input() {
        assert!(Curve1::new(vec![0.0, 1.0], vec![0.0])
            .unwrap_err()
            .contains("2 x values but 1"));
        assert!(Curve1::new(vec![0.0], vec![0.0])
            .unwrap_err()
            .contains("at least 2"));
        assert!(Curve1::new(vec![0.0, 0.0], vec![0.0, 1.0])
            .unwrap_err()
            .contains("not strictly increasing"));
        assert!(Curve1::new(vec![0.0, 1.0], vec![f64::NAN, 1.0])
            .unwrap_err()
            .contains("not finite"));
        assert!(Grid2::new(vec![0.0, 1.0], vec![0.0, 1.0], vec![0.0; 3])
            .unwrap_err()
            .contains("expected"));
        assert!(Grid2::new(vec![1.0, 0.0], vec![0.0, 1.0], vec![0.0; 4])
            .unwrap_err()
            .contains("torque axis"));
        assert!(Grid2::new(vec![0.0, 1.0], vec![0.0], vec![0.0; 2])
            .unwrap_err()
            .contains("speed axis"));
        assert!(Grid2::new(
            vec![0.0, 1.0],
            vec![0.0, 1.0],
            vec![0.0, 0.0, f64::INFINITY, 0.0]
        )
        .unwrap_err()
        .contains("not finite"));
    }

    #[test]
    fn efficiency_over_abs_or_signed_torque() {
        let curve = Curve1::new(vec![0.0, 100.0], vec![50.0, 50.0]).unwrap();
        // |T| map: torque 0..10, 0.8 at T = 0 and 0.9 at T = 10, the same at both speeds.
        let abs = MachineMaps {
            efficiency: Grid2::new(vec![0.0, 10.0], vec![0.0, 100.0], vec![0.8, 0.8, 0.9, 0.9])
                .unwrap(),
            torque_curve: curve.clone(),
        };
        // T = -5 is read at |T| = 5: 0.8 + 0.5 * 0.1 = 0.85, as is T = +5.
        assert!((abs.efficiency_at(-5.0, 50.0) - 0.85).abs() < 1e-12);
        assert!((abs.efficiency_at(5.0, 50.0) - 0.85).abs() < 1e-12);
        // Signed map: -10 -> 0.7, +10 -> 0.9.
        let signed = MachineMaps {
            efficiency: Grid2::new(
                vec![-10.0, 10.0],
                vec![0.0, 100.0],
                vec![0.7, 0.7, 0.9, 0.9],
            )
            .unwrap(),
            torque_curve: curve,
        };
        // T = -5: t = (-5 + 10) / 20 = 0.25: 0.7 + 0.25 * 0.2 = 0.75; T = +5: t = 0.75: 0.85.
        assert!((signed.efficiency_at(-5.0, 50.0) - 0.75).abs() < 1e-12);
        assert!((signed.efficiency_at(5.0, 50.0) - 0.85).abs() < 1e-12);
    }

    // ----- loaders -----

    const GOOD_FUEL: &str = "# a comment\ntorque_nm\\speed_rpm,1000,2000\n0,0.1,0.2\n100,1.0,2.0\n";
    const GOOD_FULL: &str = "speed_rpm,torque_nm\n1000,100\n2000,150\n";
    const GOOD_MOTOR: &str = "speed_rpm,torque_nm\n1000,-10\n2000,-15\n";
    const GOOD_EFF: &str = "torque_nm\\speed_rad_s,0,100\n-10,0.8,0.85\n10,0.9,0.95\n";
    const GOOD_TQ: &str = "speed_rad_s,torque_nm\n0,250\n1000,40\n";
    const GOOD_CELL: &str = "soc,ocv_v,r_charge_ohm,r_discharge_ohm\n0,2.8,0.012,0.015\n0.5,3.27,0.010,0.010\n1,3.45,0.014,0.011\n";

    struct Files {
        _dir: tempfile::TempDir,
        fuel: PathBuf,
        full: PathBuf,
        motor: PathBuf,
        eff: PathBuf,
        tq: PathBuf,
        cell: PathBuf,
    }

    /// Writes the good files, with `bad` replacing the content of the file named `which`.
    fn files(which: &str, bad: &str) -> Files {
        let dir = tempfile::tempdir().unwrap();
        let write = |name: &str, good: &str| {
            let p = dir.path().join(name);
            std::fs::write(&p, if name == which { bad } else { good }).unwrap();
            p
        };
        Files {
            fuel: write("fuel.csv", GOOD_FUEL),
            full: write("full.csv", GOOD_FULL),
            motor: write("motor.csv", GOOD_MOTOR),
            eff: write("eff.csv", GOOD_EFF),
            tq: write("tq.csv", GOOD_TQ),
            cell: write("cell.csv", GOOD_CELL),
            _dir: dir,
        }
    }

    /// Loads all three kinds with `which` replaced by `bad`; returns the error message.
    fn error_of(which: &str, bad: &str) -> String {
        let f = files(which, bad);
        let r = match which {
            "fuel.csv" | "full.csv" | "motor.csv" => {
                load_engine(&f.fuel, &f.full, &f.motor).map(|_| ())
            }
            "eff.csv" | "tq.csv" => load_machine(&f.eff, &f.tq).map(|_| ()),
            "cell.csv" => load_cell_table(&f.cell).map(|_| ()),
            _ => panic!("unknown file {which}"),
        };
        let msg = r.expect_err("the bad file was accepted").to_string();
        assert!(
            msg.contains(which),
            "message does not name the file {which}: {msg}"
        );
        msg
    }

    fn assert_rejects(which: &str, bad: &str, problem: &str) {
        let msg = error_of(which, bad);
        assert!(msg.contains(problem), "expected '{problem}' in: {msg}");
    }

    #[test]
    fn good_files_load_with_units_converted() {
        let f = files("", "");
        let e = load_engine(&f.fuel, &f.full, &f.motor).unwrap();
        // 1000 rpm = 1000 * 2π / 60 = 104.7197551... rad/s.
        assert!((e.fuel_gps.y[0] - 104.71975511965977).abs() < 1e-9);
        assert_eq!(e.fuel_gps.x, vec![0.0, 100.0]);
        assert_eq!(e.fuel_gps.z, vec![0.1, 0.2, 1.0, 2.0]);
        assert!((e.full_load.x[1] - 209.43951023931953).abs() < 1e-9);
        assert_eq!(e.motoring.y, vec![-10.0, -15.0]);
        let m = load_machine(&f.eff, &f.tq).unwrap();
        assert_eq!(m.efficiency.y, vec![0.0, 100.0]);
        assert_eq!(m.torque_curve.x, vec![0.0, 1000.0]);
        let c = load_cell_table(&f.cell).unwrap();
        // Halfway between 0.5 and 1: 3.27 + 0.5 * (3.45 - 3.27) = 3.36.
        assert!((c.ocv_v.eval(0.75) - 3.36).abs() < 1e-12);
        assert_eq!(c.r_discharge_ohm[0].y, vec![0.015, 0.010, 0.011]);
        assert_eq!(c.current_a, vec![1.0]);
    }

    #[test]
    fn rejects_unreadable_file() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("missing_cell.csv");
        let msg = load_cell_table(&missing).unwrap_err().to_string();
        assert!(
            msg.contains("missing_cell.csv") && msg.contains("cannot read"),
            "{msg}"
        );
        let f = files("", "");
        let msg = load_engine(&dir.path().join("nofuel.csv"), &f.full, &f.motor)
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("nofuel.csv") && msg.contains("cannot read"),
            "{msg}"
        );
    }

    #[test]
    fn rejects_empty_file() {
        assert_rejects("fuel.csv", "# only a comment\n\n", "no header row");
    }

    #[test]
    fn rejects_unknown_headers_and_units() {
        assert_rejects(
            "fuel.csv",
            "torque_nm\\speed_hz,1,2\n0,1,1\n1,1,1\n",
            "unknown header/units",
        );
        assert_rejects(
            "fuel.csv",
            "torque,1000,2000\n0,1,1\n1,1,1\n",
            "unknown header/units",
        );
        assert_rejects(
            "eff.csv",
            "speed_rpm\\torque_nm,1,2\n0,1,1\n1,1,1\n",
            "unknown header/units",
        );
        assert_rejects(
            "full.csv",
            "speed_rps,torque_nm\n1,1\n2,2\n",
            "unknown header/units",
        );
        assert_rejects(
            "motor.csv",
            "speed_rpm,torque_kgm\n1,-1\n2,-2\n",
            "unknown header/units",
        );
        assert_rejects(
            "tq.csv",
            "speed_rpm,torque_nm,extra\n1,1,1\n2,2,2\n",
            "unknown header/units",
        );
        assert_rejects(
            "cell.csv",
            "soc,ocv,r_charge_ohm,r_discharge_ohm\n0,3,0.01,0.01\n1,3,0.01,0.01\n",
            "unknown header/units",
        );
    }

    #[test]
    fn rejects_non_numeric_cells_naming_the_line() {
        // Line 1 is a comment, line 2 the header, so the bad torque is on line 4, column 1.
        let msg = error_of(
            "fuel.csv",
            "# c\ntorque_nm\\speed_rpm,1000,2000\n0,0.1,0.2\nabc,1,2\n",
        );
        assert!(
            msg.contains("line 4, column 1") && msg.contains("'abc' is not a number"),
            "{msg}"
        );
        assert_rejects(
            "fuel.csv",
            "torque_nm\\speed_rpm,1000,x\n0,0.1,0.2\n1,1,2\n",
            "speed 'x' is not a number",
        );
        assert_rejects(
            "eff.csv",
            "torque_nm\\speed_rpm,1000,2000\n0,0.9,0.9\n1,0.9,?\n",
            "efficiency '?' is not a number",
        );
        assert_rejects(
            "full.csv",
            "speed_rpm,torque_nm\n1000,lots\n2000,1\n",
            "not a number",
        );
        assert_rejects(
            "cell.csv",
            "soc,ocv_v,r_charge_ohm,r_discharge_ohm\n0,3,0.01,0.01\n1,3,0.01,ohm\n",
            "not a number",
        );
    }

    #[test]
    fn rejects_nan_and_inf() {
        assert_rejects(
            "fuel.csv",
            "torque_nm\\speed_rpm,1000,2000\n0,NaN,0.2\n1,1,2\n",
            "'NaN' is not finite",
        );
        assert_rejects(
            "eff.csv",
            "torque_nm\\speed_rpm,1000,inf\n0,0.9,0.9\n1,0.9,0.9\n",
            "'inf' is not finite",
        );
        assert_rejects(
            "motor.csv",
            "speed_rpm,torque_nm\n1000,-inf\n2000,-1\n",
            "not finite",
        );
        assert_rejects(
            "cell.csv",
            "soc,ocv_v,r_charge_ohm,r_discharge_ohm\n0,nan,0.01,0.01\n1,3,0.01,0.01\n",
            "not finite",
        );
    }

    #[test]
    fn rejects_ragged_rows() {
        let msg = error_of(
            "fuel.csv",
            "torque_nm\\speed_rpm,1000,2000\n0,0.1,0.2\n100,1.0\n",
        );
        assert!(
            msg.contains("line 3") && msg.contains("ragged row: 2 cells where the header has 3"),
            "{msg}"
        );
        assert_rejects(
            "eff.csv",
            "torque_nm\\speed_rpm,1000,2000\n0,0.9,0.9,0.9\n1,0.9,0.9\n",
            "ragged row",
        );
        assert_rejects("tq.csv", "speed_rpm,torque_nm\n0,250\n1000\n", "ragged row");
        assert_rejects(
            "cell.csv",
            "soc,ocv_v,r_charge_ohm,r_discharge_ohm\n0,3,0.01\n1,3,0.01,0.01\n",
            "ragged row",
        );
    }

    #[test]
    fn rejects_axes_not_strictly_increasing() {
        assert_rejects(
            "fuel.csv",
            "torque_nm\\speed_rpm,2000,1000\n0,0.1,0.2\n1,1,2\n",
            "speed axis is not strictly increasing",
        );
        let msg = error_of(
            "fuel.csv",
            "torque_nm\\speed_rpm,1000,2000\n10,0.1,0.2\n10,1,2\n",
        );
        assert!(
            msg.contains("line 3") && msg.contains("torque axis is not strictly increasing"),
            "{msg}"
        );
        assert_rejects(
            "full.csv",
            "speed_rpm,torque_nm\n2000,100\n1000,150\n",
            "speed axis is not strictly increasing",
        );
        assert_rejects(
            "cell.csv",
            "soc,ocv_v,r_charge_ohm,r_discharge_ohm\n0,3,0.01,0.01\n0.6,3,0.01,0.01\n0.5,3,0.01,0.01\n1,3,0.01,0.01\n",
            "SoC axis is not strictly increasing",
        );
    }

    #[test]
    fn rejects_axes_of_fewer_than_two_points() {
        assert_rejects(
            "fuel.csv",
            "torque_nm\\speed_rpm,1000\n0,0.1\n1,1\n",
            "speed axis needs at least 2 points",
        );
        assert_rejects(
            "eff.csv",
            "torque_nm\\speed_rpm,1000,2000\n0,0.9,0.9\n",
            "torque axis needs at least 2 points",
        );
        assert_rejects(
            "full.csv",
            "speed_rpm,torque_nm\n1000,100\n",
            "speed axis needs at least 2 points",
        );
        assert_rejects("tq.csv", "speed_rpm,torque_nm\n", "at least 2 points");
        assert_rejects(
            "cell.csv",
            "soc,ocv_v,r_charge_ohm,r_discharge_ohm\n0,3,0.01,0.01\n",
            "SoC axis needs at least 2 points",
        );
    }

    #[test]
    fn rejects_out_of_range_values() {
        let msg = error_of(
            "fuel.csv",
            "torque_nm\\speed_rpm,1000,2000\n0,0.1,-0.2\n1,1,2\n",
        );
        assert!(
            msg.contains("line 2, column 3") && msg.contains("fuel flow -0.2 is negative"),
            "{msg}"
        );
        assert_rejects(
            "eff.csv",
            "torque_nm\\speed_rpm,1000,2000\n0,0,0.9\n1,0.9,0.9\n",
            "efficiency 0 is outside (0, 1]",
        );
        assert_rejects(
            "eff.csv",
            "torque_nm\\speed_rpm,1000,2000\n0,0.9,0.9\n1,1.01,0.9\n",
            "efficiency 1.01 is outside (0, 1]",
        );
        assert_rejects(
            "eff.csv",
            "torque_nm\\speed_rpm,1000,2000\n0,0.9,0.9\n1,-0.5,0.9\n",
            "outside (0, 1]",
        );
        assert_rejects(
            "full.csv",
            "speed_rpm,torque_nm\n1000,-1\n2000,150\n",
            "full-load torque -1 is negative",
        );
        assert_rejects(
            "motor.csv",
            "speed_rpm,torque_nm\n1000,-10\n2000,3\n",
            "motoring torque 3 is positive",
        );
        assert_rejects(
            "tq.csv",
            "speed_rpm,torque_nm\n0,250\n1000,0\n",
            "torque limit 0 is not positive",
        );
        assert_rejects(
            "tq.csv",
            "speed_rpm,torque_nm\n0,-250\n1000,40\n",
            "torque limit -250 is not positive",
        );
        let cell =
            |row: &str| format!("soc,ocv_v,r_charge_ohm,r_discharge_ohm\n0,3,0.01,0.01\n{row}\n");
        assert_rejects("cell.csv", &cell("1,0,0.01,0.01"), "OCV 0 is not positive");
        assert_rejects(
            "cell.csv",
            &cell("1,3,-0.01,0.01"),
            "charge resistance -0.01 is not positive",
        );
        assert_rejects(
            "cell.csv",
            &cell("1,3,0.01,0"),
            "discharge resistance 0 is not positive",
        );
    }

    #[test]
    fn rejects_soc_axis_not_covering_zero_to_one() {
        let head = "soc,ocv_v,r_charge_ohm,r_discharge_ohm\n";
        let msg = error_of(
            "cell.csv",
            &format!("{head}0.1,3,0.01,0.01\n1,3,0.01,0.01\n"),
        );
        assert!(
            msg.contains("line 2") && msg.contains("must cover [0, 1]"),
            "{msg}"
        );
        let msg = error_of(
            "cell.csv",
            &format!("{head}0,3,0.01,0.01\n0.5,3,0.01,0.01\n0.9,3,0.01,0.01\n"),
        );
        assert!(
            msg.contains("line 4") && msg.contains("runs from 0 to 0.9"),
            "{msg}"
        );
        assert_rejects(
            "cell.csv",
            &format!("{head}0,3,0.01,0.01\n0.9,3,0.01,0.01\n"),
            "must cover [0, 1]",
        );
        assert_rejects(
            "cell.csv",
            &format!("{head}-0.1,3,0.01,0.01\n1,3,0.01,0.01\n"),
            "must cover [0, 1]",
        );
        assert_rejects(
            "cell.csv",
            &format!("{head}0,3,0.01,0.01\n1.2,3,0.01,0.01\n"),
            "must cover [0, 1]",
        );
    }

    const CURRENT_HEAD: &str =
        "soc,ocv_v,r_charge_ohm_at_2_a,r_charge_ohm_at_8_a,r_discharge_ohm_at_2_a,r_discharge_ohm_at_8_a\n";

    #[test]
    fn current_columns_load_and_interpolate_over_soc() {
        let f = files(
            "cell.csv",
            &format!("# a comment\n{CURRENT_HEAD}0,3.0,0.030,0.020,0.040,0.016\n1,3.4,0.050,0.030,0.020,0.010\n"),
        );
        let c = load_cell_table(&f.cell).unwrap();
        assert_eq!(c.current_a, vec![2.0, 8.0]);
        assert_eq!(c.r_charge_ohm[1].y, vec![0.020, 0.030]);
        assert_eq!(c.r_discharge_ohm[0].y, vec![0.040, 0.020]);
        // At SoC 0.25: charge 0.030 + 0.25 x 0.020 = 0.035 and 0.020 + 0.25 x 0.010 = 0.0225;
        // discharge 0.040 - 0.25 x 0.020 = 0.035 and 0.016 - 0.25 x 0.006 = 0.0145.
        let (ch, dis) = c.resistances_at(0.25);
        for (got, want) in [
            (ch[0], 0.035),
            (ch[1], 0.0225),
            (dis[0], 0.035),
            (dis[1], 0.0145),
        ] {
            assert!((got - want).abs() < 1e-15, "{got} vs {want}");
        }
        assert_eq!((ch[2], dis[7]), (0.0, 0.0));
        // Clamped outside [0, 1].
        assert_eq!(c.resistances_at(1.5).0[0], 0.050);
    }

    #[test]
    fn dynamic_columns_load_and_default_to_the_static_cell() {
        let rows = "0,3.0,0.030,0.020,0.040,0.016\n1,3.4,0.050,0.030,0.020,0.010\n";
        let old =
            load_cell_table(&files("cell.csv", &format!("{CURRENT_HEAD}{rows}")).cell).unwrap();
        // Without the columns: R1 = 0, tau = 1 s, M = 0, gamma = 0, and no dynamics.
        assert!(!old.has_dynamics());
        let d = old.dynamics_at(0.4, 1.0);
        assert_eq!((d.r1_ohm, d.hyst_v, d.hyst_rate_per_ah), (0.0, 0.0, 0.0));
        assert!((d.decay - (-1.0f64).exp()).abs() < 1e-15);
        // The same rows with the static values written out load to the same table.
        let head = format!(
            "{},rc_r_ohm,rc_tau_s,hyst_v,hyst_rate_per_ah\n",
            CURRENT_HEAD.trim_end()
        );
        let same = rows.replace('\n', ",0,1,0,0\n");
        let f = files("cell.csv", &format!("{head}{same}"));
        assert_eq!(load_cell_table(&f.cell).unwrap(), old);
        // Values: R1 10 to 20 mOhm, tau 30 s, M 15 to 25 mV, gamma 4 / Ah; at SoC 0.5 the mean.
        let dynamic = "0,3.0,0.030,0.020,0.040,0.016,0.01,30,0.015,4\n1,3.4,0.050,0.030,0.020,0.010,0.02,30,0.025,4\n";
        let c = load_cell_table(&files("cell.csv", &format!("{head}{dynamic}")).cell).unwrap();
        assert!(c.has_dynamics() && c.resistances_at(0.5) == old.resistances_at(0.5));
        let d = c.dynamics_at(0.5, 3.0);
        assert!((d.r1_ohm - 0.015).abs() < 1e-15 && (d.hyst_v - 0.02).abs() < 1e-15);
        assert!((d.decay - (-0.1f64).exp()).abs() < 1e-15 && d.hyst_rate_per_ah == 4.0);
        // Out of range, named by column; some but not all four columns; not a number.
        for (bad, problem) in [
            ("-0.01,30,0.015,4", "column 7: rc_r_ohm -0.01 is negative"),
            ("0.01,0,0.015,4", "column 8: rc_tau_s 0 is not positive"),
            ("0.01,30,-0.001,4", "column 9: hyst_v -0.001 is negative"),
            (
                "0.01,30,0.015,-1",
                "column 10: hyst_rate_per_ah -1 is negative",
            ),
            ("0.01,x,0.015,4", "column 8: rc_tau_s 'x' is not a number"),
        ] {
            let text = format!("{head}0,3.0,0.030,0.020,0.040,0.016,{bad}\n1,3.4,0.050,0.030,0.020,0.010,0.02,30,0.025,4\n");
            let msg = error_of("cell.csv", &text);
            assert!(msg.contains("line 2") && msg.contains(problem), "{msg}");
        }
        let msg = error_of(
            "cell.csv",
            &format!(
                "{},rc_r_ohm,rc_tau_s\n0,3.0,0.030,0.020,0.040,0.016,0.01,30\n",
                CURRENT_HEAD.trim_end()
            ),
        );
        assert!(
            msg.contains("all four of 'rc_r_ohm,rc_tau_s,hyst_v,hyst_rate_per_ah'"),
            "{msg}"
        );
        // The constructor checks what the loader does not see: each curve on the OCV's axis.
        let x = |y: Vec<f64>| Curve1::new(vec![0.0, 1.0], y).unwrap();
        let e = CellTable::with_dynamics(
            old.ocv_v.clone(),
            old.current_a.clone(),
            old.r_charge_ohm.clone(),
            old.r_discharge_ohm.clone(),
            x(vec![0.0, 0.0]),
            Curve1::new(vec![0.0, 0.5], vec![1.0, 1.0]).unwrap(),
            x(vec![0.0, 0.0]),
            x(vec![0.0, 0.0]),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("rc_tau_s must lie on the OCV's SoC axis"), "{e}");
    }

    #[test]
    fn the_arrhenius_column_loads_after_the_dynamic_ones_and_is_checked() {
        let head4 = format!(
            "{},rc_r_ohm,rc_tau_s,hyst_v,hyst_rate_per_ah",
            CURRENT_HEAD.trim_end()
        );
        let rows = |e0: &str, e1: &str| {
            format!("0,3.0,0.030,0.020,0.040,0.016,0.01,30,0.015,4,{e0}\n1,3.4,0.050,0.030,0.020,0.010,0.02,30,0.025,4,{e1}\n")
        };
        let head5 = format!("{head4},r_arrhenius_k\n");
        let c =
            load_cell_table(&files("cell.csv", &format!("{head5}{}", rows("3000", "4000"))).cell)
                .unwrap();
        assert!(c.has_arrhenius() && c.has_dynamics());
        // E = 3500 K at SoC 0.5; at 0 °C f = exp(3500 (1/273.15 - 1/298.15)) = 2.928279.
        let d = c.dynamics_at_temp(0.5, 1.0, 273.15);
        assert!((d.r_scale - 2.928_279).abs() < 1e-6, "{}", d.r_scale);
        assert!((d.r1_ohm - 0.015 * d.r_scale).abs() < 1e-15);
        assert_eq!(c.dynamics_at(0.5, 1.0).r_scale, 1.0);
        // All zero: the resistances do not depend on the temperature, and the table is the
        // one with the four columns alone.
        let zero = load_cell_table(&files("cell.csv", &format!("{head5}{}", rows("0", "0"))).cell)
            .unwrap();
        let four = rows("0", "0").replace(",0\n", "\n");
        let without =
            load_cell_table(&files("cell.csv", &format!("{head4}\n{four}")).cell).unwrap();
        assert!(!zero.has_arrhenius());
        assert_eq!(zero, without);
        for (e0, problem) in [
            ("-1", "column 11: r_arrhenius_k -1 is negative"),
            ("x", "column 11: r_arrhenius_k 'x' is not a number"),
            ("inf", "column 11: r_arrhenius_k"),
        ] {
            let msg = error_of("cell.csv", &format!("{head5}{}", rows(e0, "3000")));
            assert!(
                msg.contains("line 2") && msg.contains(problem),
                "{e0}: {msg}"
            );
        }
        // Alone, or before the dynamic columns: refused, naming the order.
        for head in [
            format!("{},r_arrhenius_k\n", CURRENT_HEAD.trim_end()),
            format!(
                "{},r_arrhenius_k,rc_r_ohm,rc_tau_s,hyst_v,hyst_rate_per_ah\n",
                CURRENT_HEAD.trim_end()
            ),
        ] {
            let msg = error_of("cell.csv", &format!("{head}{}", rows("3000", "3000")));
            assert!(
                msg.contains("optionally followed by 'r_arrhenius_k'"),
                "{msg}"
            );
        }
        // The writer keeps it: a table written and read back is the same table.
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("cell.csv");
        crate::mapgen::write_cell_csv(&out, &c, &[]).unwrap();
        assert_eq!(load_cell_table(&out).unwrap(), c);
    }

    #[test]
    fn rejects_bad_current_columns_naming_line_and_column() {
        // The discharge columns must repeat the charge currents.
        assert_rejects(
            "cell.csv",
            "soc,ocv_v,r_charge_ohm_at_2_a,r_discharge_ohm_at_3_a\n0,3,0.01,0.01\n1,3,0.01,0.01\n",
            "column 3 is at 2 A but column 4 at 3 A",
        );
        assert_rejects(
            "cell.csv",
            "soc,ocv_v,r_charge_ohm_at_8_a,r_charge_ohm_at_2_a,r_discharge_ohm_at_8_a,r_discharge_ohm_at_2_a\n0,3,0.01,0.01,0.01,0.01\n1,3,0.01,0.01,0.01,0.01\n",
            "not strictly increasing (8 then 2 A)",
        );
        assert_rejects(
            "cell.csv",
            "soc,ocv_v,r_charge_ohm_at_2_a,r_charge_at_8_a,r_discharge_ohm_at_2_a,r_discharge_ohm_at_8_a\n0,3,0.01,0.01,0.01,0.01\n1,3,0.01,0.01,0.01,0.01\n",
            "column 4 'r_charge_at_8_a'",
        );
        assert_rejects(
            "cell.csv",
            "soc,ocv_v,r_charge_ohm_at_2_a,r_charge_ohm_at_-8_a,r_discharge_ohm_at_2_a\n0,3,0.01,0.01,0.01\n1,3,0.01,0.01,0.01\n",
            "3 resistance columns",
        );
        // A drop R I that does not grow with the current: 0.02 x 2 = 0.04 V, 0.004 x 8 = 0.032 V.
        let msg = error_of(
            "cell.csv",
            &format!("{CURRENT_HEAD}0,3,0.02,0.01,0.02,0.01\n1,3,0.02,0.01,0.02,0.004\n"),
        );
        assert!(
            msg.contains("line 3, column 6: discharge resistance 0.004")
                && msg.contains("must exceed 0.04 V at 2 A"),
            "{msg}"
        );
        assert_rejects(
            "cell.csv",
            &format!("{CURRENT_HEAD}0,3,0.02,0.01,0.02,0.01\n1,3,0.02,0.01,0.02\n"),
            "ragged row",
        );
        assert_rejects(
            "cell.csv",
            &format!("{CURRENT_HEAD}0,3,0.02,0.01,0.02,0.01\n1,3,0.02,-0.01,0.02,0.01\n"),
            "line 3, column 4: charge resistance -0.01 is not positive",
        );
        // Past the maximum power: 2 A x (3 - 0.5 x 2) = 4 W, 8 A x (3 - 0.3 x 8) = 4.8 W fine;
        // 0.36 x 8 = 2.88 V of drop leaves 8 x 0.12 = 0.96 W, less than 4 W.
        assert_rejects(
            "cell.csv",
            &format!("{CURRENT_HEAD}0,3,0.02,0.01,0.5,0.36\n1,3,0.02,0.01,0.02,0.01\n"),
            "the power I (OCV - R I) must grow with the current",
        );
    }
}
