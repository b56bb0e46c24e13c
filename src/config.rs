//! The settings a design declares for the behaviour it configures, kept apart from that
//! behaviour so that the design reads them without depending on it: the `[controller]` section
//! (which energy manager, the DP's options) and the DP's SoC grid (docs/MODEL.md "Dynamic
//! programming"), which the CPU DP, the GPU layout and the GPU DP all take from here.

use crate::params::Params;

/// Which energy manager runs a variant.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Controller {
    /// The adaptive, aging-aware ECMS (the default).
    Ecms,
    /// Dynamic programming over the SoC: the optimal benchmark (either path).
    Dp,
    /// A study's ECMS rows with the DP of the same variants beside them (`fuel_dp_g`,
    /// `dp_gap_pct`).
    Both,
}

/// The DP's options (`[controller]` in a design).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DpOptions {
    /// SoC grid points (both ends included).
    pub soc_points: usize,
    /// The grid's SoC range; None: the variant's window [soc_min, soc_max]. A narrower range
    /// buys resolution for the same points, and constrains the DP to stay inside it (a
    /// charge-sustaining optimum rarely strays far from its start). Either way the grid is
    /// widened to hold the initial SoC and the target.
    pub soc_range: Option<(f64, f64)>,
    /// The terminal condition SoC_end >= target; None: the variant's initial SoC
    /// (charge-sustaining). A target below the start lets the DP deplete down to it, one above
    /// makes it charge.
    pub soc_target: Option<f64>,
}

impl DpOptions {
    /// The terminal SoC of a variant's DP (D.3).
    pub fn target(&self, p: &Params) -> f64 {
        self.soc_target.unwrap_or(p.soc_initial)
    }
}

impl Default for DpOptions {
    fn default() -> DpOptions {
        // The grid-convergence study (docs/VALIDATION.md): on the base design's window, 3201 points
        // (2.5e-4 SoC apart) are within 0.02 % of the finest grid's fuel on WLTC class 3b.
        DpOptions {
            soc_points: 3201,
            soc_range: None,
            soc_target: None,
        }
    }
}

/// The `[controller]` section: which energy manager, and the DP's grid.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ControllerSettings {
    pub kind: Controller,
    pub dp: DpOptions,
}

impl Default for ControllerSettings {
    fn default() -> ControllerSettings {
        ControllerSettings {
            kind: Controller::Ecms,
            dp: DpOptions::default(),
        }
    }
}

/// The keys of `[controller]`.
pub const KEYS: &[&str] = &[
    "controller.kind",
    "controller.soc_points",
    "controller.soc_grid_min",
    "controller.soc_grid_max",
    "controller.soc_target",
];

impl ControllerSettings {
    /// Reads the optional `[controller]` section; an error names the key.
    pub fn parse(table: &toml::Table) -> std::result::Result<ControllerSettings, String> {
        let mut s = ControllerSettings::default();
        let Some(v) = table.get("controller") else {
            return Ok(s);
        };
        let Some(t) = v.as_table() else {
            return Err("[controller] must be a table".into());
        };
        for (k, v) in t {
            match k.as_str() {
                "kind" => {
                    s.kind = match v.as_str() {
                        Some("ecms") => Controller::Ecms,
                        Some("dp") => Controller::Dp,
                        Some("both") => Controller::Both,
                        _ => {
                            return Err(format!(
                                "controller.kind must be \"ecms\", \"dp\" or \"both\", got {v}"
                            ))
                        }
                    }
                }
                "soc_points" => {
                    s.dp.soc_points = match v.as_integer() {
                        Some(n) if (3..=100_001).contains(&n) => n as usize,
                        _ => {
                            return Err(format!(
                        "controller.soc_points must be a whole number from 3 to 100001, got {v}"
                    ))
                        }
                    }
                }
                "soc_grid_min" | "soc_grid_max" | "soc_target" => {}
                _ => {
                    return Err(format!(
                        "unknown key controller.{k} (known: {})",
                        KEYS.join(", ")
                    ))
                }
            }
        }
        let bound = |k: &str| -> std::result::Result<Option<f64>, String> {
            match t.get(k) {
                None => Ok(None),
                Some(v) => match v.as_float().or(v.as_integer().map(|i| i as f64)) {
                    Some(x) if (0.0..=1.0).contains(&x) => Ok(Some(x)),
                    _ => Err(format!("controller.{k} must be a SoC in [0, 1], got {v}")),
                },
            }
        };
        s.dp.soc_target = bound("soc_target")?;
        s.dp.soc_range = match (bound("soc_grid_min")?, bound("soc_grid_max")?) {
            (None, None) => None,
            (Some(a), Some(b)) if a < b => Some((a, b)),
            (Some(a), Some(b)) => {
                return Err(format!(
                    "controller.soc_grid_min ({a}) must be below controller.soc_grid_max ({b})"
                ))
            }
            _ => {
                return Err(
                    "controller.soc_grid_min and controller.soc_grid_max go together".into(),
                )
            }
        };
        Ok(s)
    }
}

/// The SoC grid: `n` points from `lo` to `hi`.
#[derive(Clone, Copy, Debug)]
pub struct Grid {
    pub lo: f64,
    pub step: f64,
    pub n: usize,
}

/// SoC kept on the grid above the target when the grid is widened to hold it: room for about ten
/// steps of the largest SoC moves (1e-3 per second), so that the target is reachable from inside.
pub const TARGET_HEADROOM: f64 = 0.01;

/// The grid of a variant's DP: the SoC window (or `opts.soc_range`), widened to hold the initial
/// SoC and the target with `TARGET_HEADROOM` above it (a target on the grid's top point could be
/// met only by a next SoC exactly there), in `opts.soc_points` points (at least 3).
pub fn grid(p: &Params, opts: &DpOptions, target: f64) -> Grid {
    let (lo, hi) = opts.soc_range.unwrap_or((p.soc_min, p.soc_max));
    let lo = lo.min(p.soc_initial).min(target);
    let hi = hi.max(p.soc_initial);
    let hi = if target + TARGET_HEADROOM > hi {
        (target + TARGET_HEADROOM).min(1.0).max(hi)
    } else {
        hi
    };
    let n = opts.soc_points.max(3);
    Grid {
        lo,
        step: (hi - lo) / (n - 1) as f64,
        n,
    }
}

impl Grid {
    /// Point `i` of the grid.
    pub fn x(&self, i: usize) -> f64 {
        if i + 1 == self.n {
            self.lo + self.step * (self.n - 1) as f64
        } else {
            self.lo + self.step * i as f64
        }
    }

    /// The range a next SoC must fall in to have a cost-to-go: the ends, widened by a rounding
    /// margin.
    pub fn bounds(&self) -> (f64, f64) {
        let span = self.step * (self.n - 1) as f64;
        let tol = 1e-12 * span.max(1.0);
        (self.lo - tol, self.lo + span + tol)
    }

    pub(crate) fn holds(&self, x: f64) -> bool {
        let (a, b) = self.bounds();
        x >= a && x <= b
    }

    /// Where x falls: the segment's first point and the weight of the next, held at the ends.
    pub(crate) fn locate(&self, x: f64) -> (usize, f64) {
        let f = ((x - self.lo) / self.step).clamp(0.0, (self.n - 1) as f64);
        let i = (f.floor() as usize).min(self.n - 2);
        (i, f - i as f64)
    }

    /// Linear interpolation of `v` (one value per point) at a located x.
    pub(crate) fn interp_at(v: &[f64], (i, t): (usize, f64)) -> f64 {
        if t == 0.0 {
            v[i]
        } else {
            v[i] + t * (v[i + 1] - v[i])
        }
    }
}

/// Engine layers of a variant's tables: the engine state matters only through the start penalty.
pub fn layers(p: &Params) -> usize {
    if p.start_penalty_g > 0.0 {
        2
    } else {
        1
    }
}
