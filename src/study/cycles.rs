//! A study's cycles and their weights (shares of the distance), and the weighted row.

use super::*;

/// A cycle of the study with its weight (a share of the distance driven, before normalising).
#[derive(Clone, Debug)]
pub struct StudyCycle {
    pub cycle: Cycle,
    pub weight: f64,
}

/// The cycles of a study: those given (with `weights`, one per cycle, or none for equal
/// weights), else the design's `[[sweep.cycles]]`, else the design's own cycle.
pub fn study_cycles(
    design: &Design,
    given: &[PathBuf],
    weights: &[f64],
) -> Result<Vec<StudyCycle>> {
    if !given.is_empty() {
        if !weights.is_empty() && weights.len() != given.len() {
            return Err(Error::Usage(format!(
                "--weight given {} time(s) for {} --cycle(s): give one per cycle or none",
                weights.len(),
                given.len()
            )));
        }
        let mut out = Vec::with_capacity(given.len());
        for (k, path) in given.iter().enumerate() {
            let weight = weights.get(k).copied().unwrap_or(1.0);
            if !(weight.is_finite() && weight > 0.0) {
                return Err(Error::Usage(format!(
                    "--weight {weight}: must be a number > 0"
                )));
            }
            out.push(StudyCycle {
                cycle: Cycle::load(path)?,
                weight,
            });
        }
        return Ok(out);
    }
    if !weights.is_empty() {
        return Err(Error::Usage("--weight needs --cycle".into()));
    }
    let specs = design.sweep_cycle_specs()?;
    if !specs.is_empty() {
        return specs
            .iter()
            .enumerate()
            .map(|(k, c)| {
                Ok(StudyCycle {
                    cycle: design.load_cycle(&format!("sweep.cycles[{k}].file"), &c.file)?,
                    weight: c.weight,
                })
            })
            .collect();
    }
    match &design.cycle {
        Some(c) => Ok(vec![StudyCycle {
            cycle: design.load_cycle("cycle", c)?,
            weight: 1.0,
        }]),
        None => Err(Error::input(
            &design.path,
            "the design names no cycle: add cycle = \"...\" or [[sweep.cycles]], or give --cycle",
        )),
    }
}

/// Distance shares turned into per-repetition shares: x_c = (w_c / d_c) / sum_k (w_k / d_k),
/// with w normalised. One "weighted cycle" drives x_c repetitions of cycle c (sum x_c = 1), so
/// that cycle c covers the share w_c of its distance D = sum_c x_c d_c = 1 / sum_c (w_c / d_c).
pub fn repetition_shares(weights: &[f64], distances_km: &[f64]) -> Vec<f64> {
    let wsum: f64 = weights.iter().sum();
    let inv: Vec<f64> = weights
        .iter()
        .zip(distances_km)
        .map(|(w, d)| w / wsum / d)
        .collect();
    let total: f64 = inv.iter().sum();
    inv.iter().map(|v| v / total).collect()
}

/// The weighted combination of one variant's per-cycle rows (same order as `weights`).
///
/// Weights are shares of the distance driven (normalised to sum 1), as in a city/highway mix.
/// With x_c the repetition shares of [`repetition_shares`], one weighted cycle is x_c
/// repetitions of each cycle c, of distance D = sum x_c d_c. Then:
/// - totals per weighted cycle (fuel_g, elec_kwh, wheel, regen and brake energies, Ah and
///   effective Ah, delta_soc, fuel_corr_g): sum_c x_c q_c;
/// - per distance: fuel_l_per_100km = sum_c w_c fuel_l_per_100km_c (likewise elec_kwh_per_100km);
/// - aging: the effective throughput per km is sum_c w_c A_eff,c / d_c, so
///   km_to_eol = 1 / sum_c (w_c / km_to_eol_c) (weighted harmonic mean) and
///   cycles_to_eol = km_to_eol / D = 1 / sum_c (x_c / cycles_to_eol_c);
/// - distance_km = D; peak_c_rate the largest, soc_lowest the lowest; unmet_steps and engine_starts the totals over one
///   pass of every cycle (so that any unmet step keeps the variant off the front);
/// - s: sum_c w_c s_c (the calibrated values differ per cycle); soc_final = soc_initial + delta_soc.
pub fn weighted_outcome(rows: &[Outcome], weights: &[f64]) -> Outcome {
    assert!(!rows.is_empty() && rows.len() == weights.len());
    let wsum: f64 = weights.iter().sum();
    let w: Vec<f64> = weights.iter().map(|x| x / wsum).collect();
    let d: Vec<f64> = rows.iter().map(|r| r.distance_km).collect();
    let x = repetition_shares(&w, &d);
    let by_x =
        |f: &dyn Fn(&Outcome) -> f64| rows.iter().zip(&x).map(|(r, x)| x * f(r)).sum::<f64>();
    let by_w =
        |f: &dyn Fn(&Outcome) -> f64| rows.iter().zip(&w).map(|(r, w)| w * f(r)).sum::<f64>();
    let harmonic = |f: &dyn Fn(&Outcome) -> f64, shares: &[f64]| {
        let s: f64 = rows.iter().zip(shares).map(|(r, a)| a / f(r)).sum();
        1.0 / s
    };
    let mut o = rows[0].clone();
    o.cycle = WEIGHTED.to_string();
    o.s = by_w(&|r| r.s);
    o.fuel_g = by_x(&|r| r.fuel_g);
    o.fuel_l_per_100km = by_w(&|r| r.fuel_l_per_100km);
    o.elec_kwh = by_x(&|r| r.elec_kwh);
    o.elec_kwh_per_100km = by_w(&|r| r.elec_kwh_per_100km);
    o.delta_soc = by_x(&|r| r.delta_soc);
    o.soc_final = o.soc_initial + o.delta_soc;
    o.soc_lowest = rows
        .iter()
        .map(|r| r.soc_lowest)
        .fold(f64::INFINITY, f64::min);
    o.wheel_pos_kwh = by_x(&|r| r.wheel_pos_kwh);
    o.wheel_neg_kwh = by_x(&|r| r.wheel_neg_kwh);
    o.regen_kwh = by_x(&|r| r.regen_kwh);
    o.brake_kwh = by_x(&|r| r.brake_kwh);
    o.ah_cell = by_x(&|r| r.ah_cell);
    o.ah_eff_cell = by_x(&|r| r.ah_eff_cell);
    o.cycles_to_eol = harmonic(&|r| r.cycles_to_eol, &x);
    o.km_to_eol = harmonic(&|r| r.km_to_eol, &w);
    o.peak_c_rate = rows.iter().map(|r| r.peak_c_rate).fold(0.0, f64::max);
    o.unmet_steps = rows.iter().map(|r| r.unmet_steps).sum();
    o.engine_starts = rows.iter().map(|r| r.engine_starts).sum();
    o.distance_km = x.iter().zip(&d).map(|(x, d)| x * d).sum();
    o
}
