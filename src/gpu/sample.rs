//! Seeded random variants around a base design: the sets tests, `validate --random` and `bench`
//! use. splitmix64 (Steele, Lea, Flood 2014), so a seed gives the same set on every machine.

use crate::params::{Params, KELVIN_OFFSET};
use crate::sweep::Variant;

/// The splitmix64 generator.
#[derive(Clone, Debug)]
pub struct SplitMix64(pub u64);

impl SplitMix64 {
    /// The next number of the splitmix64 sequence: the state advances by the golden gamma and
    /// the project's one finaliser (`sweep::splitmix64`, which adds that gamma itself) mixes the
    /// old state.
    pub fn next_u64(&mut self) -> u64 {
        let z = crate::sweep::splitmix64(self.0);
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        z
    }

    /// Uniform in [0, 1) (53 random bits).
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.next_f64()
    }

    /// A whole number in [lo, hi], both included.
    pub fn int(&mut self, lo: u64, hi: u64) -> u64 {
        lo + self.next_u64() % (hi - lo + 1)
    }
}

/// The ranges the random variants span (design units: °C for the cell temperature).
pub const N_SERIES: (u64, u64) = (96, 144);
pub const N_PARALLEL: (u64, u64) = (8, 16);
pub const FRONT_FINAL_DRIVE: (f64, f64) = (3.0, 4.5);
pub const REAR_FINAL_DRIVE: (f64, f64) = (9.0, 13.0);
pub const S: (f64, f64) = (2.0, 4.0);
pub const ALPHA_G_PER_AH: (f64, f64) = (0.0, 2.0);
pub const SOC_INITIAL: (f64, f64) = (0.3, 0.9);
pub const CELL_TEMP_C: (f64, f64) = (10.0, 45.0);

/// `n` variants of `base` with n_series, n_parallel, both final drives, s, alpha, initial SoC and
/// cell temperature drawn uniformly from the ranges above; named "rand<seed>_<i>".
pub fn random_variants(base: &Params, n: usize, seed: u64) -> Vec<Variant> {
    let mut rng = SplitMix64(seed);
    (0..n)
        .map(|i| {
            let mut p = *base;
            p.n_series = rng.int(N_SERIES.0, N_SERIES.1) as f64;
            p.n_parallel = rng.int(N_PARALLEL.0, N_PARALLEL.1) as f64;
            p.front_final_drive = rng.range(FRONT_FINAL_DRIVE.0, FRONT_FINAL_DRIVE.1);
            p.rear_final_drive = rng.range(REAR_FINAL_DRIVE.0, REAR_FINAL_DRIVE.1);
            p.s = rng.range(S.0, S.1);
            p.alpha_g_per_ah = rng.range(ALPHA_G_PER_AH.0, ALPHA_G_PER_AH.1);
            p.soc_initial = rng.range(SOC_INITIAL.0, SOC_INITIAL.1);
            p.cell_temp_k = rng.range(CELL_TEMP_C.0, CELL_TEMP_C.1) + KELVIN_OFFSET;
            Variant {
                name: format!("rand{seed}_{i}"),
                params: p,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn splitmix_reference_values() {
        // First outputs for seed 1234567 (the reference sequence of the published algorithm).
        let mut r = SplitMix64(1234567);
        assert_eq!(r.next_u64(), 6457827717110365317);
        assert_eq!(r.next_u64(), 3203168211198807973);
    }

    #[test]
    fn variants_stay_in_range_and_repeat_with_the_seed() {
        let base = Params::zero();
        let a = random_variants(&base, 200, 7);
        let b = random_variants(&base, 200, 7);
        assert_eq!(a[199].params, b[199].params);
        for v in &a {
            let p = &v.params;
            assert!((96.0..=144.0).contains(&p.n_series) && p.n_series.fract() == 0.0);
            assert!((8.0..=16.0).contains(&p.n_parallel) && p.n_parallel.fract() == 0.0);
            assert!((0.3..0.9).contains(&p.soc_initial));
            assert!((283.15..318.15).contains(&p.cell_temp_k));
        }
    }
}
