//! Pareto fronts: the non-dominated variants over two or three objectives.
//!
//! A point p is dominated when some other point q is at least as good in every objective and
//! strictly better in one. Identical points do not dominate each other, so duplicates on the
//! front are all kept. Points with a NaN objective are never on the front.
//!
//! Two objectives: a sort and one sweep, O(n log n). Three objectives: a lexicographic sort and a
//! sweep that keeps the staircase of the (second, third) objective pairs seen so far in an
//! ordered map, O(n log n) as well (about a second for 1e6 points).

use std::collections::BTreeMap;

/// Minimise or maximise.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Sense {
    Min,
    Max,
}

/// One objective: a numeric column of results.csv and its sense.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Objective {
    pub column: String,
    pub sense: Sense,
}

/// The results.csv columns an objective may name, with the label (and unit) a plot shows.
pub const OBJECTIVE_COLUMNS: &[(&str, &str)] = &[
    ("fuel_g", "Fuel per cycle (g)"),
    ("fuel_corr_g", "Fuel per cycle at delta SoC 0 (g)"),
    ("fuel_l_per_100km", "Fuel (L/100 km)"),
    ("elec_kwh", "Battery energy per cycle (kWh)"),
    ("elec_kwh_per_100km", "Battery energy (kWh/100 km)"),
    ("delta_soc", "SoC change over the cycle (-)"),
    ("ah_cell", "Cell Ah-throughput per cycle (Ah)"),
    ("ah_eff_cell", "Effective cell Ah-throughput per cycle (Ah)"),
    ("cycles_to_eol", "Cycles to end of life (repetitions)"),
    ("km_to_eol", "Distance to end of life (km)"),
    ("peak_c_rate", "Peak cell C-rate (1/h)"),
    ("regen_kwh", "Regenerated energy per cycle (kWh)"),
    ("pack_kwh", "Pack energy (kWh)"),
    ("mass_kg", "Vehicle test mass (kg)"),
    ("engine_starts", "Engine starts per cycle (-)"),
    // The WLTP procedure's columns (procedure wltp; crate::procedure).
    ("aer_km", "All-electric range (km)"),
    ("eaer_km", "Equivalent all-electric range (km)"),
    ("r_cdc_km", "Charge-depleting cycle range (km)"),
    ("fc_cs_l_per_100km", "Charge-sustaining fuel (L/100 km)"),
    ("co2_cs_g_per_km", "Charge-sustaining CO2 (g/km)"),
    ("fc_weighted_l_per_100km", "UF-weighted fuel (L/100 km)"),
    ("co2_weighted_g_per_km", "UF-weighted CO2 (g/km)"),
    (
        "ec_weighted_kwh_per_100km",
        "UF-weighted grid energy (kWh/100 km)",
    ),
    ("years_to_eol", "Years to end of life, daily use (a)"),
    ("km_to_eol_use", "Distance to end of life, daily use (km)"),
    ("rest_soc_mean", "Mean SoC at rest between drives (-)"),
    ("uf_use", "Electric share of km, daily use (-)"),
    ("fc_use_l_per_100km", "Fuel, daily use (L/100 km)"),
    ("co2_use_g_per_km", "CO2, daily use (g/km)"),
    (
        "years_to_eol_sum",
        "Years to end of life, calendar + cycle loss (a)",
    ),
    (
        "years_to_eol_shared",
        "Years to end of life, shared aging state (a)",
    ),
    (
        "ah_eff_per_day",
        "Effective cell Ah-throughput per day (Ah)",
    ),
];

impl Objective {
    /// Parses "column:min" or "column:max"; a usage error naming what is wrong (a caller
    /// reading it from a file names the file and field around it).
    pub fn parse(s: &str) -> crate::Result<Objective> {
        Objective::parse_text(s).map_err(crate::Error::Usage)
    }

    fn parse_text(s: &str) -> std::result::Result<Objective, String> {
        let Some((column, sense)) = s.split_once(':') else {
            return Err(format!(
                "\"{s}\" must be column:min or column:max, e.g. \"fuel_g:min\""
            ));
        };
        let sense = match sense.trim() {
            "min" => Sense::Min,
            "max" => Sense::Max,
            other => {
                return Err(format!(
                    "\"{s}\": unknown sense \"{other}\" (accepted: min, max)"
                ))
            }
        };
        let column = column.trim();
        if !OBJECTIVE_COLUMNS.iter().any(|(c, _)| *c == column) {
            let known: Vec<&str> = OBJECTIVE_COLUMNS.iter().map(|(c, _)| *c).collect();
            return Err(format!(
                "\"{s}\": unknown objective column {column} (accepted: {})",
                known.join(", ")
            ));
        }
        Ok(Objective {
            column: column.to_string(),
            sense,
        })
    }

    /// The default pair: least fuel, most cycles to end of life.
    pub fn default_pair() -> Vec<Objective> {
        vec![
            Objective {
                column: "fuel_g".into(),
                sense: Sense::Min,
            },
            Objective {
                column: "cycles_to_eol".into(),
                sense: Sense::Max,
            },
        ]
    }

    /// The plot label of the column, with its unit.
    pub fn label(&self) -> &'static str {
        column_label(&self.column)
    }

    /// "fuel_g:min" form.
    pub fn spec(&self) -> String {
        let s = match self.sense {
            Sense::Min => "min",
            Sense::Max => "max",
        };
        format!("{}:{s}", self.column)
    }

    /// True when `a` is better than `b` in this objective.
    pub fn better(&self, a: f64, b: f64) -> bool {
        match self.sense {
            Sense::Min => a < b,
            Sense::Max => a > b,
        }
    }
}

/// The plot label (with unit) of a results column; the column name itself when unknown.
pub fn column_label(column: &str) -> &'static str {
    OBJECTIVE_COLUMNS
        .iter()
        .find(|(c, _)| *c == column)
        .map(|(_, l)| *l)
        .unwrap_or("value")
}

/// The non-dominated points. `values[k][i]` is objective k of point i (2 or 3 objectives, all
/// of the same length); `senses[k]` its sense. Returns the indices of the front, ascending.
/// Panics when the number of objectives is not 2 or 3 or the lengths differ.
pub fn front(values: &[Vec<f64>], senses: &[Sense]) -> Vec<usize> {
    assert!(
        values.len() == senses.len() && (2..=3).contains(&values.len()),
        "front needs 2 or 3 objectives with a sense each"
    );
    let n = values[0].len();
    assert!(
        values.iter().all(|v| v.len() == n),
        "objective lengths differ"
    );
    // Everything as minimisation; NaN points leave here.
    let key = |k: usize, i: usize| match senses[k] {
        Sense::Min => values[k][i],
        Sense::Max => -values[k][i],
    };
    let mut idx: Vec<usize> = (0..n)
        .filter(|&i| (0..values.len()).all(|k| !values[k][i].is_nan()))
        .collect();
    let mut out = if values.len() == 2 {
        front2(&mut idx, |i| (key(0, i), key(1, i)))
    } else {
        front3(&mut idx, |i| (key(0, i), key(1, i), key(2, i)))
    };
    out.sort_unstable();
    out
}

/// Two objectives, both minimised: sort by (a, b); within a group of equal a only the points of
/// the group's least b can survive, and they do when every earlier group's least b is larger.
fn front2(idx: &mut [usize], f: impl Fn(usize) -> (f64, f64)) -> Vec<usize> {
    let mut pts: Vec<(f64, f64, usize)> = idx
        .iter()
        .map(|&i| {
            let (a, b) = f(i);
            (a + 0.0, b + 0.0, i)
        })
        .collect();
    pts.sort_unstable_by(|x, y| x.0.total_cmp(&y.0).then(x.1.total_cmp(&y.1)));
    let mut out = Vec::new();
    let mut best_prev = f64::INFINITY;
    let mut any_prev = false;
    let mut g = 0;
    while g < pts.len() {
        let a = pts[g].0;
        let mut end = g;
        while end < pts.len() && pts[end].0 == a {
            end += 1;
        }
        let b_min = pts[g].1;
        if !any_prev || b_min < best_prev {
            out.extend(pts[g..end].iter().take_while(|p| p.1 == b_min).map(|p| p.2));
            best_prev = b_min;
        }
        any_prev = true;
        g = end;
    }
    out
}

/// Orders f64 keys totally for the staircase map (-0.0 and 0.0 made equal).
#[derive(Clone, Copy, Debug, PartialEq)]
struct Key(f64);
impl Eq for Key {}
impl PartialOrd for Key {
    fn partial_cmp(&self, o: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Key {
    fn cmp(&self, o: &Self) -> std::cmp::Ordering {
        (self.0 + 0.0).total_cmp(&(o.0 + 0.0))
    }
}

/// Three objectives, all minimised. After a lexicographic sort every dominator of a point comes
/// before it; runs of identical points are decided together. The staircase holds, for the kept
/// points so far, b -> least c with c strictly falling as b rises: a point is dominated when the
/// entry with the largest b' <= b has c' <= c.
fn front3(idx: &mut [usize], f: impl Fn(usize) -> (f64, f64, f64)) -> Vec<usize> {
    let mut pts: Vec<(f64, f64, f64, usize)> = idx
        .iter()
        .map(|&i| {
            let (a, b, c) = f(i);
            (a + 0.0, b + 0.0, c + 0.0, i)
        })
        .collect();
    pts.sort_unstable_by(|x, y| {
        x.0.total_cmp(&y.0)
            .then(x.1.total_cmp(&y.1))
            .then(x.2.total_cmp(&y.2))
    });
    let mut stairs: BTreeMap<Key, f64> = BTreeMap::new();
    let mut out = Vec::new();
    let mut g = 0;
    while g < pts.len() {
        let (a, b, c, _) = pts[g];
        let mut end = g + 1;
        while end < pts.len() && pts[end].0 == a && pts[end].1 == b && pts[end].2 == c {
            end += 1;
        }
        let dominated = stairs
            .range(..=Key(b))
            .next_back()
            .is_some_and(|(_, &c_best)| c_best <= c);
        if !dominated {
            out.extend(pts[g..end].iter().map(|p| p.3));
            // Remove entries the new one covers (b' >= b and c' >= c), then insert it.
            let covered: Vec<Key> = stairs
                .range(Key(b)..)
                .take_while(|(_, &cc)| cc >= c)
                .map(|(k, _)| *k)
                .collect();
            for k in covered {
                stairs.remove(&k);
            }
            stairs.insert(Key(b), c);
        }
        g = end;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parse_objectives() {
        let o = Objective::parse("fuel_g:min").unwrap();
        assert_eq!(o.sense, Sense::Min);
        assert_eq!(o.spec(), "fuel_g:min");
        let e = Objective::parse("fuel_g").unwrap_err();
        assert!(
            matches!(&e, crate::Error::Usage(m) if m.contains("column:min")),
            "{e:?}"
        );
        assert!(Objective::parse("fuel_g:least")
            .unwrap_err()
            .to_string()
            .contains("least"));
        let e = Objective::parse("fuel_kg:min").unwrap_err().to_string();
        assert!(e.contains("fuel_kg") && e.contains("cycles_to_eol"), "{e}");
    }

    #[test]
    fn small_fronts_by_hand() {
        // (fuel min, cycles max): (1, 10) and (2, 20) trade off; (2, 10) is dominated by (1, 10);
        // (1, 10) appears twice and both copies stay.
        let fuel = vec![1.0, 2.0, 2.0, 1.0, 3.0];
        let cycles = vec![10.0, 20.0, 10.0, 10.0, 20.0];
        let f = front(&[fuel, cycles], &[Sense::Min, Sense::Max]);
        assert_eq!(f, vec![0, 1, 3]);
        // Three objectives: a point best in the third alone stays.
        let a = vec![1.0, 2.0, 2.0];
        let b = vec![1.0, 2.0, 2.0];
        let c = vec![5.0, 1.0, 5.0];
        assert_eq!(
            front(&[a, b, c], &[Sense::Min, Sense::Min, Sense::Min]),
            vec![0, 1]
        );
    }

    #[test]
    fn nan_and_infinity() {
        let fuel = vec![1.0, f64::NAN, 2.0];
        let cycles = vec![10.0, 1e9, f64::INFINITY];
        assert_eq!(
            front(&[fuel, cycles], &[Sense::Min, Sense::Max]),
            vec![0, 2]
        );
    }
}
