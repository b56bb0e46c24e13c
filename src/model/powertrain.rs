//! What every variant of a design shares: the component maps, the gearbox and the control grid.

use crate::error::{Error, Result};
use crate::maps::{CellTable, EngineMaps, MachineMaps};
use crate::records::MAX_GEARS;

/// What every variant of a design shares: maps, gear ratios and the control grid. Built by
/// [`Powertrain::new`], which checks what the step relies on; its parts are read through the
/// accessors. A library caller cannot break those invariants afterwards:
///
/// ```compile_fail
/// # fn f(mut pt: hevsweep::model::Powertrain) {
/// pt.gear_ratios.push(1.0); // private: build another with Powertrain::new
/// # }
/// ```
#[derive(Clone, Debug, PartialEq)]
pub struct Powertrain {
    pub(crate) engine: EngineMaps,
    pub(crate) machine: MachineMaps,
    pub(crate) cell: CellTable,
    /// Gearbox ratios, first gear first (dimensionless).
    pub(crate) gear_ratios: Vec<f64>,
    /// Number of split values per gear in traction (u from u_min to 1) and of recovery
    /// fractions in braking (0 to 1).
    pub(crate) n_split: usize,
    /// Lowest traction split (u < 0: the machine generates while the engine drives more).
    pub(crate) u_min: f64,
}

/// The split values per gear a powertrain may take.
pub const N_SPLIT_RANGE: std::ops::RangeInclusive<usize> = 2..=1025;

impl Powertrain {
    /// A powertrain of these maps, 1 to [`MAX_GEARS`] gear ratios (each finite and > 0),
    /// `n_split` split values per gear ([`N_SPLIT_RANGE`]) and `u_min` in [-10, 1); a usage
    /// error naming the part otherwise.
    pub fn new(
        engine: EngineMaps,
        machine: MachineMaps,
        cell: CellTable,
        gear_ratios: Vec<f64>,
        n_split: usize,
        u_min: f64,
    ) -> Result<Powertrain> {
        Powertrain {
            engine,
            machine,
            cell,
            gear_ratios: Vec::new(),
            n_split: 0,
            u_min: 0.0,
        }
        .with_gear_ratios(gear_ratios)?
        .with_split(n_split, u_min)
    }

    /// The same powertrain with other gear ratios (checked as by [`Powertrain::new`]).
    pub fn with_gear_ratios(mut self, gear_ratios: Vec<f64>) -> Result<Powertrain> {
        if gear_ratios.is_empty() || gear_ratios.len() > MAX_GEARS {
            return Err(Error::Usage(format!(
                "a powertrain takes 1 to {MAX_GEARS} gear ratios, got {}",
                gear_ratios.len()
            )));
        }
        if let Some((i, r)) = gear_ratios
            .iter()
            .enumerate()
            .find(|(_, r)| !(r.is_finite() && **r > 0.0))
        {
            return Err(Error::Usage(format!(
                "gear ratio {i} must be a number > 0, got {r}"
            )));
        }
        self.gear_ratios = gear_ratios;
        Ok(self)
    }

    /// The same powertrain with another split grid (checked as by [`Powertrain::new`]).
    pub fn with_split(mut self, n_split: usize, u_min: f64) -> Result<Powertrain> {
        if !N_SPLIT_RANGE.contains(&n_split) {
            return Err(Error::Usage(format!(
                "a powertrain takes {} to {} split values per gear, got {n_split}",
                N_SPLIT_RANGE.start(),
                N_SPLIT_RANGE.end()
            )));
        }
        if !(-10.0..1.0).contains(&u_min) {
            return Err(Error::Usage(format!(
                "the lowest split u_min must be in [-10, 1), got {u_min}"
            )));
        }
        self.n_split = n_split;
        self.u_min = u_min;
        Ok(self)
    }

    /// The same powertrain with another cell table.
    pub fn with_cell(mut self, cell: CellTable) -> Powertrain {
        self.cell = cell;
        self
    }

    /// The same powertrain with `n_split` split values per gear.
    pub fn with_n_split(self, n_split: usize) -> Result<Powertrain> {
        let u_min = self.u_min;
        self.with_split(n_split, u_min)
    }

    pub fn engine(&self) -> &EngineMaps {
        &self.engine
    }

    pub fn machine(&self) -> &MachineMaps {
        &self.machine
    }

    pub fn cell(&self) -> &CellTable {
        &self.cell
    }

    /// Gearbox ratios, first gear first (dimensionless).
    pub fn gear_ratios(&self) -> &[f64] {
        &self.gear_ratios
    }

    /// Split values per gear in traction (u from u_min to 1) and recovery fractions in braking.
    pub fn n_split(&self) -> usize {
        self.n_split
    }

    /// The lowest traction split.
    pub fn u_min(&self) -> f64 {
        self.u_min
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn base() -> Powertrain {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        crate::design::Design::load(&root.join("designs/renegade_4xe.toml"))
            .unwrap()
            .powertrain
    }

    /// The gear count the step holds (16) is enforced where a powertrain is built, not only
    /// in design files: a 17th gear is refused with a message, as are bad ratios and splits.
    #[test]
    fn the_constructor_enforces_the_gears_and_the_split_grid() {
        let pt = base();
        let with = |ratios: Vec<f64>, n: usize, u: f64| {
            Powertrain::new(
                pt.engine.clone(),
                pt.machine.clone(),
                pt.cell.clone(),
                ratios,
                n,
                u,
            )
        };
        assert!(with(vec![3.0; 16], 45, -1.0).is_ok());
        let e = with(vec![3.0; 17], 45, -1.0).unwrap_err().to_string();
        assert!(e.contains("1 to 16 gear ratios, got 17"), "{e}");
        assert!(with(Vec::new(), 45, -1.0).is_err());
        let e = with(vec![3.0, f64::NAN], 45, -1.0).unwrap_err().to_string();
        assert!(e.contains("gear ratio 1"), "{e}");
        assert!(with(vec![3.0], 1, -1.0).is_err());
        assert!(with(vec![3.0], 45, 1.0).is_err());
        assert_eq!(pt.clone().with_n_split(3).unwrap().n_split(), 3);
        assert!(pt.with_n_split(0).is_err());
    }
}
