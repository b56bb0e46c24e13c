//! What every variant of a design shares: the component maps, the gearbox and the control grid.

use crate::maps::{CellTable, EngineMaps, MachineMaps};

/// What every variant of a design shares: maps, gear ratios and the control grid.
#[derive(Clone, Debug, PartialEq)]
pub struct Powertrain {
    pub engine: EngineMaps,
    pub machine: MachineMaps,
    pub cell: CellTable,
    /// Gearbox ratios, first gear first (dimensionless).
    pub gear_ratios: Vec<f64>,
    /// Number of split values per gear in traction (u from u_min to 1) and of recovery
    /// fractions in braking (0 to 1).
    pub n_split: usize,
    /// Lowest traction split (u < 0: the machine generates while the engine drives more).
    pub u_min: f64,
}
