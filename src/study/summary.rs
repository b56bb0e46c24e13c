//! summary.json and the text a run prints: counts, timings, the best variant per objective,
//! and the reports (results.csv sorted, pareto.csv, the plots) shared by a run and a merge.

use super::*;

#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct CycleInfo {
    pub name: String,
    /// Normalised weight (share of the distance).
    pub weight: f64,
    pub distance_km: f64,
    pub steps: usize,
}

#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct Counts {
    /// Variants of this run's index range.
    pub enumerated: usize,
    /// Dropped by `[sweep.constraints]`, in all and per constraint.
    pub dropped_by_constraint: usize,
    pub dropped: BTreeMap<String, usize>,
    /// Variants simulated.
    pub run: usize,
    /// Rows of results.csv.
    pub rows: usize,
    /// Variants with unmet steps (off the front).
    pub with_unmet_steps: usize,
    /// Variants whose calibration did not reach the tolerance (0 without calibration).
    pub not_calibrated: usize,
    /// Variants that ran but fail a `[sweep.constraints]` limit on a result column (off the
    /// front), in all and per limit.
    #[serde(default)]
    pub failed_result_constraint: usize,
    #[serde(default)]
    pub failed: BTreeMap<String, usize>,
    pub on_front: usize,
}

#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct Timings {
    pub enumerate_s: f64,
    pub simulate_s: f64,
    pub report_s: f64,
    pub total_s: f64,
    /// Variant-cycle runs per second of simulate_s (calibration runs counted once).
    pub variant_cycles_per_s: f64,
    /// Batches found complete and skipped (resume).
    pub resumed_batches: usize,
}

#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct Best {
    /// "column:sense".
    pub objective: String,
    pub variant: usize,
    pub name: String,
    /// Null when not finite.
    pub value: Option<f64>,
}

/// The energy manager of a study's rows, as summary.json records it: the kind, and for the DP
/// (`dp` or `both`) its grid and terminal condition (None: the variant's window, its initial SoC).
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct ControllerInfo {
    /// "ecms", "dp" or "both".
    pub kind: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub soc_points: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub soc_grid: Option<[f64; 2]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub soc_target: Option<f64>,
}

impl ControllerInfo {
    /// The design's controller (the DP's options only where a DP runs).
    pub fn of(design: &Design) -> ControllerInfo {
        use crate::dp::Controller;
        let c = &design.controller;
        let kind = match c.kind {
            Controller::Ecms => "ecms",
            Controller::Dp => "dp",
            Controller::Both => "both",
        };
        let dp = c.kind != Controller::Ecms;
        ControllerInfo {
            kind: kind.into(),
            soc_points: dp.then_some(c.dp.soc_points),
            soc_grid: c.dp.soc_range.filter(|_| dp).map(|(a, b)| [a, b]),
            soc_target: c.dp.soc_target.filter(|_| dp),
        }
    }
}

/// The procedure of a study's rows: "single", or "wltp" with its d_n.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct ProcedureInfo {
    pub kind: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dn_km: Option<f64>,
    /// The charge-sustaining level the WLTP procedure calibrates s at.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub soc_cs: Option<f64>,
}

impl ProcedureInfo {
    pub fn of(design: &Design) -> ProcedureInfo {
        let p = &design.settings.procedure;
        let wltp = p.kind == Kind::Wltp;
        ProcedureInfo {
            kind: if wltp { "wltp" } else { "single" }.into(),
            dn_km: wltp.then_some(p.dn_km),
            soc_cs: wltp.then_some(p.soc_cs),
        }
    }
}

/// summary.json.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct Summary {
    pub design: String,
    pub design_file: String,
    /// "grid", "random", "lhs" or "list" (the design's own variants).
    pub sampling: String,
    /// "K/N".
    pub shard: String,
    /// Variants in the study: all of the design's, or the first `limit`.
    pub variants_total: usize,
    /// Variants the design defines (before `limit`).
    #[serde(default)]
    pub variants_in_design: usize,
    /// This run's variant index range [start, end).
    pub range: [usize; 2],
    pub cycles: Vec<CycleInfo>,
    pub objectives: Vec<String>,
    /// Whether s was calibrated per variant: by `[sweep.calibrate]`, or by the WLTP procedure's
    /// charge-sustaining test.
    pub calibrate: bool,
    /// The energy manager (with the DP's grid and target).
    #[serde(default)]
    pub controller: ControllerInfo,
    /// The procedure (with the WLTP's d_n); its cycle is `cycles`' one, driven repeatedly.
    #[serde(default)]
    pub procedure: ProcedureInfo,
    /// The hevsweep version that wrote the rows.
    #[serde(default)]
    pub version: String,
    pub counts: Counts,
    pub backend: String,
    pub adapter: String,
    pub timings: Timings,
    pub best: Vec<Best>,
    /// The shard folders a merge read (empty for a run).
    pub merged_from: Vec<String>,
    /// The study's fingerprint (design, cycles, limit, objectives), the same for its shards and
    /// their merge; `merge` joins only folders that carry the same one.
    #[serde(default)]
    pub fingerprint: String,
    /// The results.csv columns of the swept parameters (shown with the front on stdout).
    #[serde(default)]
    pub swept: Vec<String>,
    /// The `[sweep.constraints]` limits on result columns the front respects.
    #[serde(default)]
    pub result_constraints: Vec<crate::sweep::ResultLimit>,
    /// FNV-1a of each output file written with this summary (results.csv, pareto.csv, the
    /// plots): `merge` checks them, so that a file left by another run is not taken for this one's.
    #[serde(default)]
    pub files: BTreeMap<String, String>,
}

/// What a finished study or merge returns: its summary and the text table for stdout.
#[derive(Clone, Debug)]
pub struct StudyReport {
    pub summary: Summary,
    pub text: String,
}

/// Sorts the table by variant, writes results and pareto (as `format`: CSV, Parquet or both),
/// the plots, report.html and summary.json, and returns the stdout text. Also fills the
/// summary's counts, best variants and timings.
pub(super) fn finish(
    out: &Path,
    mut table: Table,
    objectives: &[Objective],
    summary: &mut Summary,
    t_rep: Instant,
    t0: Instant,
    format: Format,
) -> Result<String> {
    let results_path = out.join("results.csv");
    let vcol = table.col_or_err("variant", &results_path)?;
    let key = |r: &csv::StringRecord| r.get(vcol).and_then(|v| v.parse::<usize>().ok());
    if let Some(bad) = table.rows.iter().find(|r| key(r).is_none()) {
        return Err(Error::input(
            &results_path,
            format!("a row has no valid variant index: {bad:?}"),
        ));
    }
    table.rows.sort_by_key(|r| key(r).unwrap_or(usize::MAX));
    // From here on a kill leaves the run files beside some of the outputs: resume writes them
    // all again, and a summary.json is written only after every output it records.
    report::arm_fault_points();
    report::fault_point("before results.csv");
    table.write_as(out, "results", format, None)?;

    // The rows that stand for a variant: its weighted row with several cycles, else its row.
    let ccol = table.col_or_err("cycle", &results_path)?;
    let multi = summary.cycles.len() > 1;
    let primary: Vec<usize> = (0..table.rows.len())
        .filter(|&k| !multi || table.rows[k].get(ccol) == Some(WEIGHTED))
        .collect();
    let unmet_col = table.col_or_err("unmet_steps", &results_path)?;
    let unmet = table.numbers(unmet_col);
    let cal_col = table.col_or_err("calibrated", &results_path)?;
    // Off the front: rows with unmet steps, and rows whose calibration of s failed (their SoC
    // change is not the one the study compares at).
    let (cands, mut excluded): (Vec<usize>, Vec<usize>) = primary
        .iter()
        .partition(|&&k| unmet[k] == 0.0 && table.rows[k].get(cal_col) != Some("false"));
    // Counted before the rows that fail a result limit join them below.
    summary.counts.with_unmet_steps = excluded.len();
    // Off the front too: rows that fail a limit on a result column (`[sweep.constraints]`).
    let mut failed: BTreeMap<String, usize> = BTreeMap::new();
    let mut limit_values = Vec::with_capacity(summary.result_constraints.len());
    for r in &summary.result_constraints {
        let col = table.col(&r.column).ok_or_else(|| {
            Error::input(
                &results_path,
                format!("{}: column {} is not in results.csv", r.key(), r.column),
            )
        })?;
        limit_values.push(table.numbers(col));
    }
    let cands: Vec<usize> = cands
        .into_iter()
        .filter(|&k| {
            let fail = summary
                .result_constraints
                .iter()
                .zip(&limit_values)
                .find(|(r, v)| !r.holds(v[k]));
            if let Some((r, _)) = fail {
                *failed.entry(r.spec()).or_default() += 1;
                excluded.push(k);
            }
            fail.is_none()
        })
        .collect();
    summary.counts.failed_result_constraint = failed.values().sum();
    summary.counts.failed = failed;
    let mut values: Vec<Vec<f64>> = Vec::with_capacity(objectives.len());
    for o in objectives {
        let col = table.col(&o.column).ok_or_else(|| {
            Error::input(
                &results_path,
                format!("objective column {} is not in results.csv", o.column),
            )
        })?;
        values.push(table.numbers(col));
    }
    let senses: Vec<Sense> = objectives.iter().map(|o| o.sense).collect();
    let cand_values: Vec<Vec<f64>> = values
        .iter()
        .map(|v| cands.iter().map(|&k| v[k]).collect())
        .collect();
    let front: Vec<usize> = pareto::front(&cand_values, &senses)
        .into_iter()
        .map(|j| cands[j])
        .collect();
    table.write_as(out, "pareto", format, Some(&front))?;

    // Plots: first objective across, second up.
    let pts = |rows: &[usize]| -> Vec<(f64, f64)> {
        rows.iter().map(|&k| (values[0][k], values[1][k])).collect()
    };
    let dropped = summary.counts.dropped_by_constraint;
    let cycles_txt = if multi {
        summary
            .cycles
            .iter()
            .map(|c| format!("{} {:.0}%", c.name, c.weight * 100.0))
            .collect::<Vec<_>>()
            .join(" + ")
    } else {
        summary
            .cycles
            .first()
            .map(|c| c.name.clone())
            .unwrap_or_default()
    };
    let chart = plot::Chart {
        title: format!("{}: Pareto front", summary.design),
        subtitle: format!(
            "{} | {} variants run{}, {} dropped by constraints | backend {}",
            cycles_txt,
            primary.len(),
            if summary.variants_total < summary.variants_in_design {
                format!(
                    " (limit: first {} of {})",
                    summary.variants_total, summary.variants_in_design
                )
            } else {
                String::new()
            },
            dropped,
            summary.backend
        ),
        x_label: objectives[0].label().to_string(),
        y_label: objectives[1].label().to_string(),
        cloud: pts(&cands),
        excluded: pts(&excluded),
        front: pts(&front),
        join_front: objectives.len() == 2,
        front_label: if objectives.len() == 2 {
            "Pareto front".to_string()
        } else {
            format!("front, 3 objectives (+ {})", objectives[2].column)
        },
        // Three objectives: the third as the front points' colour.
        color: objectives.get(2).map(|o| plot::ColorScale {
            label: format!("{} ({})", o.label(), o.spec()),
            front: front.iter().map(|&k| values[2][k]).collect(),
        }),
    };
    let svg = plot::svg(&chart);
    report::write_atomic(&out.join("pareto.svg"), |w| w.write_all(svg.as_bytes()))?;
    let png = plot::png(&chart).map_err(|e| Error::output(out.join("pareto.png"), e))?;
    report::write_atomic(&out.join("pareto.png"), |w| w.write_all(&png))?;
    let view = html::View {
        table: &table,
        cloud: &cands,
        excluded: &excluded,
        front: &front,
        objectives,
        swept: &summary.swept,
        title: &chart.title,
        subtitle: &chart.subtitle,
    };
    report::write_atomic(&out.join("report.html"), |w| {
        w.write_all(html::report(&view).as_bytes())
    })?;

    // Counts and the best variant per objective.
    let ncol = table.col_or_err("name", &results_path)?;
    summary.counts.run = primary.len();
    summary.counts.rows = table.rows.len();
    summary.counts.not_calibrated = primary
        .iter()
        .filter(|&&k| table.rows[k].get(cal_col) == Some("false"))
        .count();
    summary.counts.on_front = front.len();
    summary.best = objectives
        .iter()
        .zip(&values)
        .filter_map(|(o, v)| {
            let mut best: Option<usize> = None;
            for &k in &cands {
                if v[k].is_nan() {
                    continue;
                }
                if best.is_none_or(|b| o.better(v[k], v[b])) {
                    best = Some(k);
                }
            }
            best.map(|k| Best {
                objective: o.spec(),
                variant: key(&table.rows[k]).unwrap_or(0),
                name: table.rows[k].get(ncol).unwrap_or("").to_string(),
                value: Some(v[k]).filter(|x| x.is_finite()),
            })
        })
        .collect();
    summary.timings.report_s = t_rep.elapsed().as_secs_f64();
    summary.timings.total_s = t0.elapsed().as_secs_f64();
    summary.files = OUTPUTS
        .iter()
        .filter(|f| out.join(f).exists())
        .map(|f| Ok((f.to_string(), file_hash(&out.join(f))?)))
        .collect::<Result<_>>()?;
    let json = serde_json::to_string_pretty(&*summary)
        .map_err(|e| Error::output(out.join("summary.json"), e.to_string()))?;
    report::fault_point("before summary.json");
    report::write_atomic(&out.join("summary.json"), |w| {
        w.write_all(json.as_bytes())?;
        w.write_all(b"\n")
    })?;
    Ok(summary_text(summary, &table, &front, objectives))
}

/// The digits after the point of a front-table number: 1 from 100 up, else 3.
fn base_digits(x: f64) -> usize {
    if x.abs() >= 100.0 {
        1
    } else {
        3
    }
}

/// The short stdout report: counts, then the front's rows (at most 20, best first objective
/// first) with the parameter columns that vary along the front and the objective columns.
pub fn summary_text(
    summary: &Summary,
    table: &Table,
    front: &[usize],
    objectives: &[Objective],
) -> String {
    use std::fmt::Write;
    let c = &summary.counts;
    let mut t = String::new();
    let _ = writeln!(
        t,
        "{}: {} variant(s) enumerated, {} dropped by constraints{}, {} run, {} with unmet steps{}{}, {} on the front",
        summary.design,
        c.enumerated,
        c.dropped_by_constraint,
        if c.dropped.is_empty() {
            String::new()
        } else {
            format!(
                " ({})",
                c.dropped
                    .iter()
                    .map(|(k, v)| format!("{k}: {v}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        },
        c.run,
        c.with_unmet_steps,
        if summary.calibrate {
            format!(", {} not calibrated", c.not_calibrated)
        } else {
            String::new()
        },
        if summary.result_constraints.is_empty() {
            String::new()
        } else {
            format!(
                ", {} off the front by result constraints ({})",
                c.failed_result_constraint,
                summary
                    .result_constraints
                    .iter()
                    .map(|r| format!("{}: {}", r.spec(), c.failed.get(&r.spec()).unwrap_or(&0)))
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        },
        c.on_front
    );
    let _ = writeln!(
        t,
        "backend {}{} | simulate {:.1} s ({:.1} variant-cycles/s) | total {:.1} s",
        summary.backend,
        if summary.adapter.is_empty() {
            String::new()
        } else {
            format!(" ({})", summary.adapter)
        },
        summary.timings.simulate_s,
        summary.timings.variant_cycles_per_s,
        summary.timings.total_s
    );
    let params: Vec<&str> = OUTCOME_PARAM_NAMES
        .iter()
        .copied()
        .chain(["mass_kg"])
        .collect();
    let mut cols: Vec<(String, usize)> =
        vec![("variant".into(), table.col("variant").unwrap_or(0))];
    // A sweep shows its swept parameters (and a calibrated s); a variant list the parameters
    // that vary along the front.
    let swept: Vec<&str> = summary.swept.iter().map(String::as_str).collect();
    let shown: Vec<&str> = if swept.is_empty() {
        params
    } else {
        let mut v = swept.clone();
        let calibrated = table
            .col("calibrated")
            .is_some_and(|k| front.iter().any(|&r| table.rows[r].get(k) == Some("true")));
        if calibrated && !v.contains(&"s") {
            v.push("s");
        }
        v
    };
    for p in shown {
        if let Some(k) = table.col(p) {
            let first = front.first().and_then(|&r| table.rows[r].get(k));
            let varies = front.iter().any(|&r| table.rows[r].get(k) != first);
            if varies || !swept.is_empty() {
                cols.push((p.to_string(), k));
            }
        }
    }
    for o in objectives {
        if let Some(k) = table.col(&o.column) {
            if !cols.iter().any(|(n, _)| n == &o.column) {
                cols.push((o.column.clone(), k));
            }
        }
    }
    if front.is_empty() {
        let _ = writeln!(t, "the front is empty");
        return t;
    }
    let first = table.col(&objectives[0].column);
    let mut order = front.to_vec();
    if let Some(fc) = first {
        let v = |r: usize| {
            table.rows[r]
                .get(fc)
                .and_then(|x| x.parse::<f64>().ok())
                .unwrap_or(f64::NAN)
        };
        order.sort_by(|&a, &b| {
            let (x, y) = (v(a), v(b));
            match objectives[0].sense {
                Sense::Min => x.total_cmp(&y),
                Sense::Max => y.total_cmp(&x),
            }
        });
    }
    let _ = writeln!(
        t,
        "front ({}), by {}:",
        summary.objectives.join(", "),
        objectives[0].column
    );
    let width = |n: &str| n.len().max(10);
    for (n, _) in &cols {
        let _ = write!(t, "{:>w$} ", n, w = width(n));
    }
    t.push('\n');
    let shown_rows: Vec<usize> = order.iter().take(20).copied().collect();
    // Per column, the extra digits that keep different values of the shown rows apart (two
    // variants at 957.62 and 957.58 are not both "957.6").
    let extra: Vec<usize> = cols
        .iter()
        .map(|(_, k)| {
            let vals: Vec<f64> = shown_rows
                .iter()
                .filter_map(|&r| table.rows[r].get(*k).and_then(|v| v.parse::<f64>().ok()))
                .filter(|x| x.is_finite())
                .collect();
            let distinct = |f: &dyn Fn(f64) -> String| {
                let mut a: Vec<String> = vals.iter().map(|&x| f(x)).collect();
                a.sort();
                a.dedup();
                a.len()
            };
            // Values apart in their first six significant digits are kept apart (a calibrated s
            // that differs in the ninth is not).
            let want = distinct(&|x| format!("{x:.5e}"));
            (0..=3)
                .find(|&e| distinct(&|x| format!("{x:.p$}", p = base_digits(x) + e)) >= want)
                .unwrap_or(3)
        })
        .collect();
    for &r in &shown_rows {
        for (c, (n, k)) in cols.iter().enumerate() {
            let raw = table.rows[r].get(*k).unwrap_or("");
            let shown = match raw.parse::<f64>() {
                Ok(x) if n != "variant" && x.is_finite() && x.fract() != 0.0 => {
                    let digits = base_digits(x) + extra[c];
                    format!("{x:.digits$}")
                }
                // Whole numbers as integers ("96", not "96.0").
                Ok(x) if x.is_finite() && x.abs() < 1e15 => format!("{}", x as i64),
                _ => raw.to_string(),
            };
            let _ = write!(t, "{:>w$} ", shown, w = width(n));
        }
        t.push('\n');
    }
    if order.len() > 20 {
        let _ = writeln!(t, "... {} more on the front (pareto.csv)", order.len() - 20);
    }
    t
}
