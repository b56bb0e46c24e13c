//! The sweep engine: enumeration, sampling, constraints, fronts, shards, resume, calibration,
//! weighted cycles and reports. Small studies on short cycles (a cut of the WLTC) keep it fast.

mod common;

use common::wltc_cut;
use std::path::{Path, PathBuf};

use hevsweep::cpu::{self, RunEnd};
use hevsweep::cycle::Cycle;
use hevsweep::design::Design;
use hevsweep::ecms::{Accum, State};
use hevsweep::maps::Curve1;
use hevsweep::params::Params;
use hevsweep::pareto::{self, Objective, Sense};
use hevsweep::results::{self, Outcome};
use hevsweep::study::{self, Shard, StudyCycle, StudyOptions};
use hevsweep::sweep::{self, Constraints, Sampling, SweepSpec, VariantSet};
use hevsweep::Error;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn base_text() -> String {
    std::fs::read_to_string(root().join("designs/renegade_4xe.toml")).unwrap()
}

/// The base design with `extra` appended, as if it were designs/sweep_test.toml.
fn design_with(extra: &str) -> Design {
    try_design(extra).unwrap()
}

fn try_design(extra: &str) -> hevsweep::Result<Design> {
    let text = format!("{}\n{}", base_text(), extra);
    Design::parse(&root().join("designs/sweep_test.toml"), &text)
}

fn spec_of(extra: &str) -> SweepSpec {
    SweepSpec::from_design(&design_with(extra))
        .unwrap()
        .unwrap()
}

/// The error of a bad sweep, as text.
fn spec_err(extra: &str) -> String {
    let msg = match try_design(extra) {
        Err(e) => e.to_string(),
        Ok(d) => match SweepSpec::from_design(&d) {
            Err(e) => e.to_string(),
            Ok(_) => panic!("expected an error for:\n{extra}"),
        },
    };
    assert!(msg.contains("sweep_test.toml"), "no file in: {msg}");
    msg
}

/// The first `steps` steps of the WLTC class 3b.
fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("hevsweep_sweep_{}_{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn opts(out: &Path, batch: usize) -> StudyOptions {
    let mut o = StudyOptions::new(out);
    o.batch_size = batch;
    o.quiet = true;
    o
}

fn cpu_sim(design: &Design) -> impl FnMut(&[Params], &Cycle) -> hevsweep::Result<Vec<RunEnd>> + '_ {
    move |ps: &[Params], c: &Cycle| Ok(cpu::run_batch(&design.powertrain, ps, c))
}

fn read(p: &Path) -> Vec<u8> {
    std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

const SMALL: &str = r#"
[sweep]
[sweep.axes]
"battery.n_series" = [96, 120, 144]
"battery.n_parallel" = { start = 8, stop = 16, count = 3 }
"ecms.s" = { start = 2.0, stop = 3.0, step = 0.5 }
[sweep.constraints]
pack_voltage_max_v = 450.0
"#;

// ---------------------------------------------------------------------------------------------
// Enumeration
// ---------------------------------------------------------------------------------------------

#[test]
fn grid_counts_order_and_ranges() {
    let s = spec_of(
        r#"
[sweep]
sampling = "grid"
[sweep.axes]
"ecms.s" = { start = 2.0, stop = 3.5, step = 0.25 }
"battery.n_series" = [96, 108, 120]
"machine.rear_final_drive_ratio" = { start = 9.0, stop = 13.0, count = 5 }
"#,
    );
    // Declaration order kept, not alphabetical.
    assert_eq!(
        s.axis_keys(),
        [
            "ecms.s",
            "battery.n_series",
            "machine.rear_final_drive_ratio"
        ]
    );
    assert_eq!(
        s.axes[0].values,
        [2.0, 2.25, 2.5, 2.75, 3.0, 3.25, 3.5],
        "stop on the grid is included"
    );
    assert_eq!(s.axes[2].values, [9.0, 10.0, 11.0, 12.0, 13.0]);
    assert_eq!(s.len(), 7 * 3 * 5);
    assert_eq!(s.sampling, Sampling::Grid);
    // Mixed radix, last axis fastest.
    for i in 0..s.len() {
        let v = s.axis_values(i);
        assert_eq!(v[2], s.axes[2].values[i % 5]);
        assert_eq!(v[1], s.axes[1].values[(i / 5) % 3]);
        assert_eq!(v[0], s.axes[0].values[i / 15]);
        let p = s.params(i);
        assert_eq!(p.s, v[0]);
        assert_eq!(p.n_series, v[1]);
        assert_eq!(p.rear_final_drive, v[2]);
        assert_eq!(p.n_parallel, 12.0, "untouched keys keep the base value");
    }
    assert_eq!(s.name(7), "v7");

    // A stop off the step grid is left out; one within 1e-9 of it is kept (and exact).
    let s =
        spec_of("[sweep]\n[sweep.axes]\n\"ecms.s\" = { start = 2.0, stop = 3.6, step = 0.25 }\n");
    assert_eq!(*s.axes[0].values.last().unwrap(), 3.5);
    let s = spec_of(
        "[sweep]\n[sweep.axes]\n\"ecms.s\" = { start = 2.4, stop = 3.4000000001, step = 0.1 }\n",
    );
    assert_eq!(s.axes[0].values.len(), 11);
    assert_eq!(s.axes[0].values[1], 2.5, "no float noise in grid values");
    assert_eq!(*s.axes[0].values.last().unwrap(), 3.4000000001);
}

#[test]
fn all_listed_axes_work() {
    let s = spec_of(
        r#"
[sweep]
[sweep.axes]
"battery.n_series" = [100, 110]
"battery.n_parallel" = [10, 14]
"gearbox.front_final_drive_ratio" = [3.5, 3.9]
"machine.rear_final_drive_ratio" = [10.0, 12.0]
"ecms.s" = [2.2, 2.8]
"ecms.alpha_g_per_ah" = [0.0, 5.0]
"battery.soc_initial" = [0.4, 0.6]
"battery.cell_temp_c" = [10.0, 40.0]
"vehicle.mro_less_pack_kg" = [1700.0, 1900.0]
"#,
    );
    assert_eq!(s.len(), 512);
    let p = s.params(511);
    assert_eq!(
        (
            p.n_series,
            p.n_parallel,
            p.front_final_drive,
            p.rear_final_drive
        ),
        (110.0, 14.0, 3.9, 12.0)
    );
    assert_eq!((p.s, p.alpha_g_per_ah, p.soc_initial), (2.8, 5.0, 0.6));
    assert!((p.cell_temp_k - 313.15).abs() < 1e-9, "°C converted to K");
    assert_eq!(p.mro_less_pack_kg, 1900.0);
    assert_eq!(p.get("battery.cell_temp_c"), Some(40.0));
}

#[test]
fn variants_are_deterministic_across_calls_and_shards() {
    let a = spec_of(SMALL);
    let b = spec_of(SMALL);
    for i in 0..a.len() {
        assert_eq!(a.params(i), b.params(i));
    }
    // Shards tile the index range in order, whatever the count.
    for n in 1..=7 {
        let mut at = 0;
        for k in 0..n {
            let r = Shard { index: k, count: n }.range(a.len());
            assert_eq!(r.start, at);
            at = r.end;
        }
        assert_eq!(at, a.len());
    }
    // A sharded run reports variant i with the parameters of variant i.
    let design = design_with(SMALL);
    let cycles = vec![StudyCycle {
        cycle: wltc_cut(20, "cut20"),
        weight: 1.0,
    }];
    let out = tmp("det_shard");
    let mut o = opts(&out, 4);
    o.shard = Shard { index: 1, count: 2 };
    let mut sim = cpu_sim(&design);
    let run = study::run_study(&design, &cycles, &o, &mut sim).unwrap();
    let range = run.summary.range[0]..run.summary.range[1];
    let t = study::Table::read(&out.join("results.csv")).unwrap();
    let (vc, ns, np, sc) = (
        t.col("variant").unwrap(),
        t.col("n_series").unwrap(),
        t.col("n_parallel").unwrap(),
        t.col("s").unwrap(),
    );
    assert!(!t.rows.is_empty());
    for r in &t.rows {
        let i: usize = r[vc].parse().unwrap();
        assert!(range.contains(&i), "{i} outside {range:?}");
        let p = a.params(i);
        assert_eq!(r[ns].parse::<f64>().unwrap(), p.n_series);
        assert_eq!(r[np].parse::<f64>().unwrap(), p.n_parallel);
        assert_eq!(r[sc].parse::<f64>().unwrap(), p.s);
    }
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn shard_specs_parse() {
    let none = |_: &str| None;
    assert_eq!(
        Shard::parse_with("2/5", &none).unwrap(),
        Shard { index: 2, count: 5 }
    );
    let slurm = |k: &str| match k {
        "SLURM_ARRAY_TASK_ID" => Some("4".to_string()),
        "SLURM_ARRAY_TASK_MIN" => Some("1".to_string()),
        "SLURM_ARRAY_TASK_COUNT" => Some("8".to_string()),
        _ => None,
    };
    assert_eq!(
        Shard::parse_with("env", &slurm).unwrap(),
        Shard { index: 3, count: 8 }
    );
    let k8s = |k: &str| (k == "JOB_COMPLETION_INDEX").then(|| "6".to_string());
    assert_eq!(
        Shard::parse_with("env/16", &k8s).unwrap(),
        Shard {
            index: 6,
            count: 16
        }
    );
    for bad in ["4/4", "a/3", "0/0", "3", "env"] {
        let e = Shard::parse_with(bad, &none).unwrap_err().to_string();
        assert!(e.contains("--shard"), "{bad}: {e}");
    }
    assert!(Shard::parse_with("env", &k8s)
        .unwrap_err()
        .to_string()
        .contains("HEVSWEEP_SHARD_COUNT"));
}

// ---------------------------------------------------------------------------------------------
// Constraints
// ---------------------------------------------------------------------------------------------

#[test]
fn constraints_drop_hand_counted_variants() {
    // Cell OCV at SoC 0.5 is 3.2936 V: 90 s -> 296.424 V, 96 s -> 316.1856 V, 102 s -> 335.9472 V.
    // Mass: 1788.8 kg + n_s n_p 0.070 kg x 1.5; the 1925.3 kg ceiling allows n_s n_p <= 1300.
    let d = design_with(
        r#"
[sweep]
[sweep.axes]
"battery.n_series" = [90, 96, 102, 120]
"battery.n_parallel" = [6, 8, 12]
[sweep.constraints]
pack_voltage_min_v = 320.0
mass_kg_max = 1925.3
"#,
    );
    let s = SweepSpec::from_design(&d).unwrap().unwrap();
    let v = Constraints::pack_voltage_v(&d.powertrain, &s.params(3));
    assert!((v - 316.1856).abs() < 1e-9, "{v}");
    let why: Vec<Option<&str>> = (0..s.len())
        .map(|i| s.constraints.check(&d.powertrain, &s.params(i)))
        .collect();
    // n_s 90 and 96 fail the voltage floor (6 variants, checked first); of the rest only
    // 120 x 12 = 1440 cells exceeds the mass ceiling.
    let count = |w: Option<&str>| why.iter().filter(|x| **x == w).count();
    assert_eq!(count(Some("pack_voltage_min_v")), 6);
    assert_eq!(count(Some("mass_kg_max")), 1);
    assert_eq!(count(None), 5);
    assert_eq!(why[11], Some("mass_kg_max"));

    // The study reports the same counts and runs only the 5 kept.
    let out = tmp("constraints");
    let cycles = vec![StudyCycle {
        cycle: wltc_cut(10, "cut10"),
        weight: 1.0,
    }];
    let mut ran = 0;
    let mut sim = |ps: &[Params], c: &Cycle| {
        ran += ps.len();
        Ok(cpu::run_batch(&d.powertrain, ps, c))
    };
    let r = study::run_study(&d, &cycles, &opts(&out, 2), &mut sim).unwrap();
    assert_eq!(ran, 5);
    let c = &r.summary.counts;
    assert_eq!((c.enumerated, c.dropped_by_constraint, c.run), (12, 7, 5));
    assert_eq!(c.dropped["pack_voltage_min_v"], 6);
    assert_eq!(c.dropped["mass_kg_max"], 1);
    assert!(r.text.contains("pack_voltage_min_v: 6"), "{}", r.text);
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn pack_sizing_design_enumerates_its_grid() {
    let d = Design::load(&root().join("designs/pack_sizing_cs.toml")).unwrap();
    let s = SweepSpec::from_design(&d).unwrap().unwrap();
    assert_eq!(s.len(), 10_395);
    assert_eq!(
        s.axis_keys(),
        [
            "battery.n_series",
            "battery.n_parallel",
            "machine.rear_final_drive_ratio",
            "ecms.s"
        ]
    );
    let mut dropped = std::collections::BTreeMap::new();
    for i in 0..s.len() {
        if let Some(w) = s.constraints.check(&d.powertrain, &s.params(i)) {
            *dropped.entry(w).or_insert(0) += 1;
        }
    }
    // 138 s and 144 s exceed 450 V: 2 x 11 x 7 x 15; 96 s x 8 p is 5.73 kWh; above about 2170
    // cells (n_s n_p of 126x18, 132x17-18: 3 pairs) the test mass (4.13b) exceeds 2000 kg.
    assert_eq!(dropped["pack_voltage_max_v"], 2310);
    assert_eq!(dropped["pack_kwh_min"], 105);
    assert_eq!(dropped["mass_kg_max"], 3 * 105);
    assert_eq!(dropped.len(), 3);
    // The base design is one of the variants: 120 s, 12 p, 11:1 and s = 2.4 + 1/14 x k.
    let p = s.params(4 * 1155 + 4 * 105 + 3 * 15);
    assert_eq!(
        (p.n_series, p.n_parallel, p.rear_final_drive),
        (120.0, 12.0, 11.0)
    );
    assert_eq!(p.s, 2.4);
}

// ---------------------------------------------------------------------------------------------
// Random and Latin hypercube sampling
// ---------------------------------------------------------------------------------------------

fn sampled(kind: &str, samples: usize, seed: u64) -> SweepSpec {
    spec_of(&format!(
        r#"
[sweep]
sampling = "{kind}"
samples = {samples}
seed = {seed}
[sweep.axes]
"battery.n_series" = {{ start = 96, stop = 144, step = 6 }}
"battery.n_parallel" = [8, 10, 12]
"ecms.s" = {{ start = 2.0, stop = 3.0, count = 2 }}
"vehicle.mro_less_pack_kg" = {{ start = 1700.0, stop = 1900.0, count = 5 }}
"#
    ))
}

#[test]
fn random_sampling_is_reproducible_and_index_stable() {
    let a = sampled("random", 200, 1);
    let b = sampled("random", 200, 1);
    let c = sampled("random", 200, 2);
    let small = sampled("random", 10, 1);
    assert_eq!(a.len(), 200);
    let mut differ = 0;
    for i in 0..200 {
        let (pa, pc) = (a.params(i), c.params(i));
        assert_eq!(pa, b.params(i));
        differ += (pa != pc) as usize;
        if i < 10 {
            assert_eq!(
                pa,
                small.params(i),
                "point {i} must not depend on the count"
            );
        }
        // Integer axis: whole numbers inside the range; list axis: its items only.
        assert_eq!(pa.n_series.fract(), 0.0);
        assert!((96.0..=144.0).contains(&pa.n_series));
        assert!([8.0, 10.0, 12.0].contains(&pa.n_parallel));
        assert!((2.0..=3.0).contains(&pa.s));
        assert!((1700.0..=1900.0).contains(&pa.mro_less_pack_kg));
    }
    assert!(differ > 190, "another seed draws other points ({differ})");
    // Continuous axes are not stuck on the range's grid points.
    let off_grid = (0..200)
        .filter(|&i| ![2.0, 3.0].contains(&a.params(i).s))
        .count();
    assert!(off_grid > 190);
    // Every integer of the range shows up in 2000 draws.
    let many = sampled("random", 2000, 1);
    let mut seen: Vec<f64> = (0..2000).map(|i| many.params(i).n_series).collect();
    seen.sort_by(f64::total_cmp);
    seen.dedup();
    assert_eq!(seen.len(), 49);
}

#[test]
fn lhs_hits_every_stratum_once() {
    let n = 60;
    let a = sampled("lhs", n, 7);
    let b = sampled("lhs", n, 7);
    let c = sampled("lhs", n, 8);
    let mut differ = 0;
    for (axis, lo, hi) in [(2usize, 2.0, 3.0), (3, 1700.0, 1900.0)] {
        let mut strata: Vec<usize> = (0..n)
            .map(|i| {
                let v = a.axis_values(i)[axis];
                (((v - lo) / (hi - lo)) * n as f64).floor() as usize
            })
            .collect();
        strata.sort_unstable();
        assert_eq!(strata, (0..n).collect::<Vec<_>>(), "axis {axis}");
    }
    for i in 0..n {
        assert_eq!(a.params(i), b.params(i));
        differ += (a.params(i) != c.params(i)) as usize;
    }
    assert!(differ > n - 3);
    // The list axis's 3 items are balanced (20 each) and the integer axis stays whole.
    for item in [8.0, 10.0, 12.0] {
        let k = (0..n).filter(|&i| a.params(i).n_parallel == item).count();
        assert_eq!(k, 20, "item {item}");
    }
    assert!((0..n).all(|i| a.params(i).n_series.fract() == 0.0));
}

// ---------------------------------------------------------------------------------------------
// Pareto fronts
// ---------------------------------------------------------------------------------------------

fn brute_front(values: &[Vec<f64>], senses: &[Sense]) -> Vec<usize> {
    let n = values[0].len();
    let better_eq = |k: usize, a: f64, b: f64| match senses[k] {
        Sense::Min => a <= b,
        Sense::Max => a >= b,
    };
    (0..n)
        .filter(|&i| {
            !(0..n).any(|j| {
                let all = (0..values.len()).all(|k| better_eq(k, values[k][j], values[k][i]));
                let strict = (0..values.len()).any(|k| values[k][j] != values[k][i]);
                all && strict
            })
        })
        .collect()
}

#[test]
fn front_matches_brute_force_with_ties_and_duplicates() {
    for seed in 0..12u64 {
        let mut state = seed;
        let mut next = |levels: u64| {
            state = sweep::splitmix64(state);
            (state % levels) as f64
        };
        let n = 250 + 40 * seed as usize;
        // Few levels per objective: many ties and exact duplicates.
        let levels = 6 + seed % 20;
        for dims in [2usize, 3] {
            let values: Vec<Vec<f64>> = (0..dims)
                .map(|_| (0..n).map(|_| next(levels)).collect())
                .collect();
            let senses: Vec<Sense> = (0..dims)
                .map(|k| {
                    if (seed + k as u64).is_multiple_of(2) {
                        Sense::Min
                    } else {
                        Sense::Max
                    }
                })
                .collect();
            let fast = pareto::front(&values, &senses);
            let slow = brute_front(&values, &senses);
            assert_eq!(fast, slow, "seed {seed}, {dims} objectives");
            assert!(!fast.is_empty());
        }
    }
    // Exact duplicates on the front are all kept.
    let f = pareto::front(
        &[vec![1.0, 1.0, 2.0, 0.5], vec![1.0, 1.0, 0.5, 2.0]],
        &[Sense::Min, Sense::Min],
    );
    assert_eq!(f, vec![0, 1, 2, 3]);
}

#[test]
fn front_of_many_points_in_three_objectives() {
    // 300k continuous points: the sweep stays fast, and the front agrees with a brute-force
    // check on a 2k subset's own front.
    let n = 300_000;
    let mut state = 99u64;
    let mut u = || {
        state = sweep::splitmix64(state);
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let values: Vec<Vec<f64>> = (0..3).map(|_| (0..n).map(|_| u()).collect()).collect();
    let senses = [Sense::Min, Sense::Max, Sense::Min];
    let t = std::time::Instant::now();
    let f = pareto::front(&values, &senses);
    assert!(t.elapsed().as_secs_f64() < 10.0);
    assert!(f.len() > 20 && f.len() < n / 100, "{}", f.len());
    let sub: Vec<Vec<f64>> = values.iter().map(|v| v[..2000].to_vec()).collect();
    assert_eq!(pareto::front(&sub, &senses), brute_front(&sub, &senses));
}

// ---------------------------------------------------------------------------------------------
// Shards, merge, resume, limit
// ---------------------------------------------------------------------------------------------

/// The first 120 s of WLTC class 3b: launches enough to show unmet steps and limits.
fn launch_cycles() -> Vec<StudyCycle> {
    vec![StudyCycle {
        cycle: wltc_cut(120, "cut120"),
        weight: 1.0,
    }]
}

fn small_cycles() -> Vec<StudyCycle> {
    vec![StudyCycle {
        cycle: wltc_cut(40, "cut40"),
        weight: 1.0,
    }]
}

/// A study's results in memory (`study::results_in_memory`) are the results.csv its run writes,
/// to the byte: the variants that pass the constraints, in order, with every column, over two
/// cycles (each cycle's row and the weighted one), on the simulator the CLI uses.
#[test]
fn results_in_memory_are_the_results_file() {
    let design = design_with(SMALL);
    let cycles = vec![
        StudyCycle {
            cycle: wltc_cut(40, "cut40"),
            weight: 2.0,
        },
        StudyCycle {
            cycle: wltc_cut(60, "cut60"),
            weight: 1.0,
        },
    ];
    let out = tmp("in_memory");
    let sim = hevsweep::simulator::Simulator::cpu();
    let o = opts(&out, 4);
    study::run_on(&design, &cycles, &o, &sim).unwrap();
    let table = study::results_in_memory(&design, &cycles, &o, &sim).unwrap();
    assert_eq!(table.rows.len(), 18 * 3, "18 variants pass, 3 rows each");
    let copy = tmp("in_memory_copy");
    std::fs::create_dir_all(&copy).unwrap();
    table.write(&copy.join("results.csv"), None).unwrap();
    assert_eq!(
        read(&copy.join("results.csv")),
        read(&out.join("results.csv"))
    );
}

#[test]
fn shards_merge_to_the_unsharded_run() {
    let design = design_with(SMALL);
    let cycles = small_cycles();
    let whole = tmp("whole");
    let mut sim = cpu_sim(&design);
    let r = study::run_study(&design, &cycles, &opts(&whole, 4), &mut sim).unwrap();
    // 3 x 3 x 3 = 27 variants; 144 s (471 V) exceeds 450 V: 9 dropped.
    assert_eq!(r.summary.counts.enumerated, 27);
    assert_eq!(r.summary.counts.dropped_by_constraint, 9);
    assert_eq!(r.summary.counts.run, 18);
    assert!(!whole.join("results.partial.csv").exists());
    assert!(!whole.join("progress.json").exists());

    let mut dirs = Vec::new();
    for k in 0..3 {
        let d = tmp(&format!("shard{k}"));
        let mut o = opts(&d, 2);
        o.shard = Shard { index: k, count: 3 };
        study::run_study(&design, &cycles, &o, &mut sim).unwrap();
        dirs.push(d);
    }
    let merged = tmp("merged");
    // Order of the folders does not matter.
    let given = vec![dirs[2].clone(), dirs[0].clone(), dirs[1].clone()];
    let m = study::merge(&given, &merged).unwrap();
    for f in ["results.csv", "pareto.csv", "pareto.svg", "pareto.png"] {
        assert_eq!(read(&whole.join(f)), read(&merged.join(f)), "{f} differs");
    }
    assert_eq!(m.summary.counts, r.summary.counts);
    assert_eq!(m.summary.best, r.summary.best);

    // A missing or doubled shard is refused, and nothing is written.
    let bad = tmp("merged_bad");
    let e = study::merge(&dirs[..2], &bad).unwrap_err().to_string();
    assert!(e.contains("missing"), "{e}");
    let e = study::merge(&[dirs[0].clone(), dirs[0].clone()], &bad)
        .unwrap_err()
        .to_string();
    assert!(e.contains("overlap"), "{e}");
    assert!(!bad.join("results.csv").exists());
    for d in dirs.iter().chain([&whole, &merged]) {
        std::fs::remove_dir_all(d).unwrap();
    }
}

#[test]
fn limit_takes_the_first_variants_before_sharding() {
    let design = design_with(SMALL);
    let cycles = small_cycles();
    let out = tmp("limit");
    let mut o = opts(&out, 3);
    o.limit = Some(7);
    o.shard = Shard { index: 1, count: 2 };
    let mut sim = cpu_sim(&design);
    let r = study::run_study(&design, &cycles, &o, &mut sim).unwrap();
    assert_eq!(r.summary.range, [3, 7]);
    assert_eq!(r.summary.variants_total, 7);
    let t = study::Table::read(&out.join("results.csv")).unwrap();
    let v: Vec<&str> = t.rows.iter().map(|r| r.get(0).unwrap()).collect();
    assert_eq!(v, ["3", "4", "5", "6"]);
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn resume_after_a_kill_loses_and_doubles_nothing() {
    let design = design_with(SMALL);
    let cycles = small_cycles();
    let whole = tmp("resume_ref");
    let mut sim = cpu_sim(&design);
    study::run_study(&design, &cycles, &opts(&whole, 4), &mut sim).unwrap();

    // 18 variants in batches of 4: 5 batches. Fail in the third.
    let out = tmp("resume");
    let mut calls = 0;
    let mut failing = |ps: &[Params], c: &Cycle| {
        calls += 1;
        if calls == 3 {
            return Err(Error::Device("device lost (simulated)".into()));
        }
        Ok(cpu::run_batch(&design.powertrain, ps, c))
    };
    let e = study::run_study(&design, &cycles, &opts(&out, 4), &mut failing).unwrap_err();
    assert!(e.to_string().contains("simulated"));
    assert!(
        !out.join("results.csv").exists(),
        "no final output from a failed run"
    );
    let partial = std::fs::read_to_string(out.join("results.partial.csv")).unwrap();
    assert_eq!(partial.lines().count(), 1 + 8, "header and two batches");

    // Without --resume the unfinished run is not overwritten.
    let mut sim = cpu_sim(&design);
    let e = study::run_study(&design, &cycles, &opts(&out, 4), &mut sim).unwrap_err();
    assert!(e.to_string().contains("--resume"), "{e}");

    // A torn append (bytes after the last recorded batch) is dropped on resume.
    use std::io::Write;
    let mut f = std::fs::OpenOptions::new()
        .append(true)
        .open(out.join("results.partial.csv"))
        .unwrap();
    f.write_all(b"9,v9,half a row").unwrap();
    drop(f);

    // A panic in the simulator also leaves a resumable folder.
    let mut o = opts(&out, 4);
    o.resume = true;
    let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        let mut n = 0;
        let mut panicking = |ps: &[Params], c: &Cycle| {
            n += 1;
            if n == 2 {
                panic!("simulated crash");
            }
            Ok(cpu::run_batch(&design.powertrain, ps, c))
        };
        study::run_study(&design, &cycles, &o, &mut panicking)
    }));
    assert!(r.is_err());

    // Resume: only the remaining variants are simulated.
    let mut simulated = 0;
    let mut counting = |ps: &[Params], c: &Cycle| {
        simulated += ps.len();
        Ok(cpu::run_batch(&design.powertrain, ps, c))
    };
    let r = study::run_study(&design, &cycles, &o, &mut counting).unwrap();
    assert_eq!(
        simulated,
        18 - 12,
        "three batches were done before the crash"
    );
    assert_eq!(r.summary.timings.resumed_batches, 3);
    for f in ["results.csv", "pareto.csv"] {
        assert_eq!(read(&whole.join(f)), read(&out.join(f)), "{f} differs");
    }

    // Resuming with another batch size is refused (its batches would not line up).
    let again = tmp("resume_other");
    let mut failing2 = |_: &[Params], _: &Cycle| Err(Error::Device("stop".into()));
    let _ = study::run_study(&design, &cycles, &opts(&again, 4), &mut failing2);
    let mut o2 = opts(&again, 5);
    o2.resume = true;
    let mut sim = cpu_sim(&design);
    let e = study::run_study(&design, &cycles, &o2, &mut sim).unwrap_err();
    assert!(e.to_string().contains("different study"), "{e}");

    // An oversized progress record (a sparse file) is refused by its size, not read whole.
    std::fs::File::create(again.join("progress.json"))
        .unwrap()
        .set_len(hevsweep::input::MAX_RECORD_BYTES + 1)
        .unwrap();
    let mut o3 = opts(&again, 4);
    o3.resume = true;
    let e = study::run_study(&design, &cycles, &o3, &mut sim).unwrap_err();
    assert!(
        e.to_string().contains("progress.json") && e.to_string().contains("over the limit"),
        "{e}"
    );
    for d in [&whole, &out, &again] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

// ---------------------------------------------------------------------------------------------
// Calibration and the charge-sustaining correction
// ---------------------------------------------------------------------------------------------

#[test]
fn calibrated_s_meets_the_tolerance() {
    let design = design_with("");
    let cycle = wltc_cut(300, "cut300");
    let mut variants = Vec::new();
    for (ns, np) in [(96.0, 8.0), (120.0, 12.0), (144.0, 16.0)] {
        let mut p = design.base;
        p.n_series = ns;
        p.n_parallel = np;
        variants.push(p);
    }
    let cal = sweep::Calibrate {
        tolerance_delta_soc: 0.002,
        s_low: 1.0,
        s_high: 5.0,
        max_iter: 30,
    };
    let mut batches = Vec::new();
    let mut sim = |ps: &[Params]| {
        batches.push(ps.len());
        Ok(cpu::run_batch(&design.powertrain, ps, &cycle))
    };
    let out = study::calibrate(&variants, &cal, &mut sim).unwrap();
    assert_eq!(
        batches[0], 6,
        "both bracket ends of every variant in one batch"
    );
    assert!(batches.windows(2).all(|w| w[1] <= w[0]), "{batches:?}");
    for (p, r) in variants.iter().zip(&out) {
        let d = r.end.state.soc - p.soc_initial;
        assert!(r.calibrated, "not calibrated: {r:?}");
        assert!(d.abs() <= cal.tolerance_delta_soc, "delta_soc {d}");
        assert!(r.s > 1.0 && r.s < 5.0);
        assert!(r.iterations >= 3 && r.iterations <= 30);
        // The reported run is the run at the reported s.
        let mut q = *p;
        q.s = r.s;
        assert_eq!(cpu::run_batch(&design.powertrain, &[q], &cycle)[0], r.end);
    }
    // A higher s keeps more charge: the sign the search relies on.
    let lo = cpu::run_batch(&design.powertrain, &[with_s(&variants[1], 1.0)], &cycle)[0];
    let hi = cpu::run_batch(&design.powertrain, &[with_s(&variants[1], 5.0)], &cycle)[0];
    assert!(lo.state.soc < hi.state.soc);

    // A bracket without a sign change is flagged, not hidden: the closest end is reported.
    let narrow = sweep::Calibrate {
        s_low: 4.5,
        s_high: 5.0,
        ..cal
    };
    let mut sim = |ps: &[Params]| Ok(cpu::run_batch(&design.powertrain, ps, &cycle));
    let out = study::calibrate(&variants[1..2], &narrow, &mut sim).unwrap();
    assert!(!out[0].calibrated);
    assert_eq!(out[0].iterations, 2);
    // max_iter running out is flagged too.
    let short = sweep::Calibrate {
        tolerance_delta_soc: 1e-9,
        max_iter: 4,
        ..cal
    };
    let out = study::calibrate(&variants[1..2], &short, &mut sim).unwrap();
    assert!(!out[0].calibrated);
    assert_eq!(out[0].iterations, 4);
}

fn with_s(p: &Params, s: f64) -> Params {
    let mut q = *p;
    q.s = s;
    q
}

#[test]
fn calibrating_study_reports_flags() {
    let design = design_with(
        r#"
[sweep]
s = "calibrate"
[sweep.axes]
"battery.n_parallel" = [10, 14]
[sweep.calibrate]
tolerance_delta_soc = 0.005
"#,
    );
    let spec = SweepSpec::from_design(&design).unwrap().unwrap();
    assert_eq!(
        spec.calibrate.unwrap().s_high,
        5.0,
        "defaults fill the rest"
    );
    let out = tmp("calstudy");
    let cycles = vec![StudyCycle {
        cycle: wltc_cut(300, "cut300"),
        weight: 1.0,
    }];
    let mut sim = cpu_sim(&design);
    let r = study::run_study(&design, &cycles, &opts(&out, 8), &mut sim).unwrap();
    assert_eq!(r.summary.counts.not_calibrated, 0);
    let t = study::Table::read(&out.join("results.csv")).unwrap();
    let (cal, it, ds, s) = (
        t.col("calibrated").unwrap(),
        t.col("calib_iterations").unwrap(),
        t.col("delta_soc").unwrap(),
        t.col("s").unwrap(),
    );
    for row in &t.rows {
        assert_eq!(&row[cal], "true");
        assert!(row[it].parse::<u32>().unwrap() >= 2);
        assert!(row[ds].parse::<f64>().unwrap().abs() <= 0.005);
        assert_ne!(
            row[s].parse::<f64>().unwrap(),
            2.5,
            "the design's s is not used"
        );
    }
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn fuel_correction_by_hand() {
    // 0.02 of 27.6 Ah at 120 x 3.3 V: 0.552 Ah x 3600 x 396 V = 786 931.2 J of chemical energy;
    // at s = 2.5 and 42 700 J/g that is 46.0733 g of fuel.
    let f = study::fuel_corrected_g(500.0, -0.02, 27.6, 120.0, 3.3, 2.5, 42_700.0);
    assert!(
        (f - (500.0 + 2.5 * 786_931.2 / 42_700.0)).abs() < 1e-9,
        "{f}"
    );
    assert!((f - 546.0733).abs() < 1e-4);
    // Ending with more charge takes fuel off; none when the SoC did not move.
    assert!(study::fuel_corrected_g(500.0, 0.01, 27.6, 120.0, 3.3, 2.5, 42_700.0) < 500.0);
    assert_eq!(
        study::fuel_corrected_g(500.0, 0.0, 27.6, 120.0, 3.3, 2.5, 42_700.0),
        500.0
    );
    // Mean OCV of a piecewise-linear table over an interval: the exact integral.
    let c = Curve1::new(vec![0.0, 0.5, 1.0], vec![3.0, 3.2, 3.6]).unwrap();
    // Over [0.4, 0.6]: halves at mean (3.16 + 3.2)/2 and (3.2 + 3.28)/2 -> 3.21.
    assert!((study::curve_mean(&c, 0.6, 0.4) - 3.21).abs() < 1e-12);
    assert_eq!(study::curve_mean(&c, 0.5, 0.5), 3.2);
}

// ---------------------------------------------------------------------------------------------
// Several cycles with weights
// ---------------------------------------------------------------------------------------------

fn placeholder_outcome(design: &Design) -> Outcome {
    let end = RunEnd {
        acc: Accum::default(),
        state: State::initial(&design.base),
    };
    results::outcome(3, "v3", "a", 1000.0, &design.powertrain, &design.base, &end)
}

#[test]
fn weighted_figures_by_hand() {
    let design = design_with("");
    let mut a = placeholder_outcome(&design);
    a.cycle = "a".into();
    a.distance_km = 10.0;
    a.fuel_g = 400.0;
    a.fuel_l_per_100km = 5.0;
    a.elec_kwh_per_100km = 10.0;
    a.cycles_to_eol = 1000.0;
    a.km_to_eol = 10_000.0;
    a.ah_eff_cell = 2.0;
    a.unmet_steps = 1;
    a.peak_c_rate = 3.0;
    let mut b = a.clone();
    b.cycle = "b".into();
    b.distance_km = 20.0;
    b.fuel_g = 1000.0;
    b.fuel_l_per_100km = 8.0;
    b.elec_kwh_per_100km = 4.0;
    b.cycles_to_eol = 400.0;
    b.km_to_eol = 8000.0;
    b.ah_eff_cell = 5.0;
    b.unmet_steps = 2;
    b.peak_c_rate = 2.0;
    // Weights 3 : 2 normalise to distance shares 0.6 and 0.4.
    let w = study::weighted_outcome(&[a, b], &[3.0, 2.0]);
    assert_eq!(w.cycle, "weighted");
    let close = |x: f64, y: f64| (x - y).abs() < 1e-9 * y.abs().max(1.0);
    assert!(close(w.fuel_l_per_100km, 0.6 * 5.0 + 0.4 * 8.0));
    assert!(close(w.elec_kwh_per_100km, 0.6 * 10.0 + 0.4 * 4.0));
    // Aging per km: 0.6 / 10 000 + 0.4 / 8000 = 1.1e-4 per km -> 9090.9 km.
    assert!(close(w.km_to_eol, 1.0 / 1.1e-4));
    // Repetition shares: (0.6/10) : (0.4/20) = 0.75 : 0.25; the weighted cycle is 12.5 km.
    assert!(close(w.distance_km, 12.5));
    assert!(close(w.fuel_g, 0.75 * 400.0 + 0.25 * 1000.0));
    assert!(close(w.ah_eff_cell, 0.75 * 2.0 + 0.25 * 5.0));
    assert!(close(w.cycles_to_eol, 1.0 / (0.75 / 1000.0 + 0.25 / 400.0)));
    assert!(close(w.cycles_to_eol * w.distance_km, w.km_to_eol));
    assert_eq!(w.unmet_steps, 3);
    assert_eq!(w.peak_c_rate, 3.0);
}

#[test]
fn multi_cycle_study_writes_cycle_and_weighted_rows() {
    let design = design_with(
        r#"
[sweep]
[sweep.axes]
"battery.n_parallel" = [10, 14]
[[sweep.cycles]]
file = "../cycles/udds.csv"
weight = 0.55
[[sweep.cycles]]
file = "../cycles/hwfet.csv"
weight = 0.45
"#,
    );
    let from_design = study::study_cycles(&design, &[], &[]).unwrap();
    assert_eq!(from_design.len(), 2);
    assert_eq!(from_design[0].cycle.name, "udds");
    assert_eq!(from_design[1].weight, 0.45);
    // CLI cycles override; --weight must match them.
    let e = study::study_cycles(&design, &[root().join("cycles/nedc.csv")], &[1.0, 2.0])
        .unwrap_err()
        .to_string();
    assert!(e.contains("--weight"), "{e}");

    let cycles = vec![
        StudyCycle {
            cycle: wltc_cut(60, "cut60"),
            weight: 0.55,
        },
        StudyCycle {
            cycle: wltc_cut(120, "cut120"),
            weight: 0.45,
        },
    ];
    let out = tmp("multi");
    let mut sim = cpu_sim(&design);
    let r = study::run_study(&design, &cycles, &opts(&out, 8), &mut sim).unwrap();
    assert_eq!(r.summary.counts.rows, 6);
    assert_eq!(r.summary.counts.run, 2);
    let t = study::Table::read(&out.join("results.csv")).unwrap();
    let cyc: Vec<&str> = t.rows.iter().map(|r| &r[t.col("cycle").unwrap()]).collect();
    assert_eq!(
        cyc,
        ["cut60", "cut120", "weighted", "cut60", "cut120", "weighted"]
    );
    let f = t.col("fuel_l_per_100km").unwrap();
    for k in [0, 3] {
        let x: Vec<f64> = (k..k + 3).map(|j| t.rows[j][f].parse().unwrap()).collect();
        assert!((x[2] - (0.55 * x[0] + 0.45 * x[1])).abs() < 1e-9 * x[2].abs().max(1.0));
    }
    // The front is drawn from the weighted rows only.
    let p = study::Table::read(&out.join("pareto.csv")).unwrap();
    assert!(p
        .rows
        .iter()
        .all(|r| &r[t.col("cycle").unwrap()] == "weighted"));
    std::fs::remove_dir_all(&out).unwrap();
}

// ---------------------------------------------------------------------------------------------
// Reports
// ---------------------------------------------------------------------------------------------

#[test]
fn reports_are_written_and_consistent() {
    let design = design_with(&format!(
        "{SMALL}\n[sweep.pareto]\nobjectives = [\"fuel_g:min\", \"cycles_to_eol:max\", \"pack_kwh:min\"]\n"
    ));
    let out = tmp("reports");
    let mut o = opts(&out, 50);
    o.backend = "cpu".into();
    o.adapter = "test adapter".into();
    let mut sim = cpu_sim(&design);
    let r = study::run_study(&design, &small_cycles(), &o, &mut sim).unwrap();
    let png = read(&out.join("pareto.png"));
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    let svg = String::from_utf8(read(&out.join("pareto.svg"))).unwrap();
    assert!(svg.contains("Fuel per cycle (g)") && svg.contains("Cycles to end of life"));
    let json: serde_json::Value = serde_json::from_slice(&read(&out.join("summary.json"))).unwrap();
    assert_eq!(json["adapter"], "test adapter");
    assert_eq!(json["counts"]["enumerated"], 27);
    assert_eq!(json["objectives"][2], "pack_kwh:min");
    assert_eq!(json["best"].as_array().unwrap().len(), 3);

    // pareto.csv = the rows of the 3-objective front of results.csv, same columns.
    let t = study::Table::read(&out.join("results.csv")).unwrap();
    let p = study::Table::read(&out.join("pareto.csv")).unwrap();
    assert_eq!(t.header, p.header);
    let objs = [
        Objective::parse("fuel_g:min").unwrap(),
        Objective::parse("cycles_to_eol:max").unwrap(),
        Objective::parse("pack_kwh:min").unwrap(),
    ];
    let unmet = t.numbers(t.col("unmet_steps").unwrap());
    let ok: Vec<usize> = (0..t.rows.len()).filter(|&k| unmet[k] == 0.0).collect();
    let values: Vec<Vec<f64>> = objs
        .iter()
        .map(|o| {
            let v = t.numbers(t.col(&o.column).unwrap());
            ok.iter().map(|&k| v[k]).collect()
        })
        .collect();
    let senses: Vec<Sense> = objs.iter().map(|o| o.sense).collect();
    let expect: Vec<csv::StringRecord> = brute_front(&values, &senses)
        .into_iter()
        .map(|k| t.rows[ok[k]].clone())
        .collect();
    assert_eq!(p.rows, expect);
    assert_eq!(r.summary.counts.on_front, expect.len());
    // The best pack_kwh is the smallest pack run (96 s x 8 p).
    let best = &r.summary.best[2];
    assert_eq!(best.objective, "pack_kwh:min");
    let v = VariantSet::from_design(&design)
        .unwrap()
        .params(best.variant);
    assert_eq!((v.n_series, v.n_parallel), (96.0, 8.0));
    assert!(
        r.text.contains("on the front") && r.text.contains("fuel_g"),
        "{}",
        r.text
    );
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn unmet_steps_keep_a_variant_off_the_front() {
    // Rolling resistance of twice the weight cannot be overcome on the WLTC's launches: unmet
    // steps, so those variants are excluded.
    let design = design_with(
        "[sweep]\n[sweep.axes]\n\"vehicle.rolling_coeff\" = [0.009, 2.0]\n\"ecms.s\" = [2.0, 3.0]\n",
    );
    let out = tmp("unmet");
    let mut sim = cpu_sim(&design);
    let cycles = launch_cycles();
    let r = study::run_study(&design, &cycles, &opts(&out, 4), &mut sim).unwrap();
    let t = study::Table::read(&out.join("results.csv")).unwrap();
    let unmet = t.numbers(t.col("unmet_steps").unwrap());
    let p = study::Table::read(&out.join("pareto.csv")).unwrap();
    assert_eq!(unmet.iter().filter(|u| **u > 0.0).count(), 2, "{unmet:?}");
    for (k, u) in unmet.iter().enumerate() {
        if *u > 0.0 {
            assert!(!p.rows.contains(&t.rows[k]), "row {k} has unmet steps");
        }
    }
    assert!(!p.rows.is_empty());
    assert_eq!(r.summary.counts.with_unmet_steps, 2);
    assert_eq!(r.summary.counts.run, 4);
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn constraints_on_result_columns_keep_failing_rows_off_the_front() {
    // Two pack sizes over a short trace: the 3-string pack gives less power at soc_min than a
    // 44 kW limit allows (its resistance is four times the 12-string one's at the same current
    // limit), the 12-string one more; and a second limit that every row meets.
    let text = "[sweep]\n[sweep.axes]\n\"battery.n_parallel\" = [3, 12]\n\"ecms.s\" = [2.0, 3.0]\n\
                [sweep.constraints]\npack_power_kw_at_soc_min_min = 44.0\nt_0_100_s_max = 60.0\n";
    let design = design_with(text);
    let spec = design.sweep_spec.as_ref().unwrap();
    assert_eq!(spec.result_limits.len(), 2);
    let out = tmp("result_limits");
    let mut sim = cpu_sim(&design);
    let cycles = launch_cycles();
    let r = study::run_study(&design, &cycles, &opts(&out, 4), &mut sim).unwrap();
    let t = study::Table::read(&out.join("results.csv")).unwrap();
    let p = study::Table::read(&out.join("pareto.csv")).unwrap();
    let power = t.numbers(t.col("pack_power_kw_at_soc_min").unwrap());
    let np = t.numbers(t.col("n_parallel").unwrap());
    assert_eq!(t.rows.len(), 4, "every variant ran and is in results.csv");
    for k in 0..4 {
        assert_eq!(power[k] >= 44.0, np[k] == 12.0, "row {k}: {} kW", power[k]);
        if power[k] < 44.0 {
            assert!(
                !p.rows.contains(&t.rows[k]),
                "row {k} fails the limit but is on the front"
            );
        }
    }
    assert!(!p.rows.is_empty());
    assert_eq!(r.summary.counts.failed_result_constraint, 2);
    assert_eq!(r.summary.counts.with_unmet_steps, 0);
    assert!(
        r.text.contains("pack_power_kw_at_soc_min >= 44: 2"),
        "{}",
        r.text
    );
    let json = std::fs::read_to_string(out.join("summary.json")).unwrap();
    assert!(json.contains("\"result_constraints\""), "{json}");
    std::fs::remove_dir_all(&out).unwrap();

    // A limit on a column the study does not write is refused before anything runs.
    let design = design_with(
        "[sweep]\n[sweep.axes]\n\"ecms.s\" = [2.0, 3.0]\n[sweep.constraints]\neaer_km_min = 40.0\n",
    );
    let out = tmp("result_limits_bad");
    let mut calls = 0;
    let mut counting = |ps: &[Params], c: &Cycle| {
        calls += 1;
        Ok(cpu::run_batch(&design.powertrain, ps, c))
    };
    let e = study::run_study(&design, &cycles, &opts(&out, 4), &mut counting)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("sweep.constraints.eaer_km_min") && e.contains("sweep_test.toml"),
        "{e}"
    );
    assert_eq!(calls, 0);
    let _ = std::fs::remove_dir_all(&out);
    // A minimum above its maximum, and a key with no column, are clear errors at load.
    let e = spec_err("[sweep]\n[sweep.axes]\n\"ecms.s\" = [2.0]\n[sweep.constraints]\nfuel_g_min = 5.0\nfuel_g_max = 4.0\n");
    assert!(e.contains("fuel_g minimum 5 is above its maximum 4"), "{e}");
    let e =
        spec_err("[sweep]\n[sweep.axes]\n\"ecms.s\" = [2.0]\n[sweep.constraints]\nfuel_g = 5.0\n");
    assert!(
        e.contains("unknown key sweep.constraints.fuel_g") && e.contains("_min or _max"),
        "{e}"
    );
}

// ---------------------------------------------------------------------------------------------
// Bad specs
// ---------------------------------------------------------------------------------------------

#[test]
fn bad_sweep_specs_are_clear_errors() {
    let axes = |body: &str| format!("[sweep]\n[sweep.axes]\n{body}\n");
    let cases: Vec<(String, Vec<&str>)> = vec![
        (axes("\"battery.n_series\" = []"), vec!["battery.n_series", "empty"]),
        (
            axes("\"battery.n_cells\" = [1, 2]"),
            vec!["unknown parameter battery.n_cells", "accepted", "battery.n_series"],
        ),
        (
            axes("\"ecms.s\" = { start = 2.0, stop = 3.0, count = 0 }"),
            vec!["ecms.s", "count", ">= 1"],
        ),
        (
            axes("\"ecms.s\" = { start = 3.0, stop = 2.0, count = 3 }"),
            vec!["ecms.s", "inverted range"],
        ),
        (
            axes("\"ecms.s\" = { start = 2.0, stop = 3.0, step = 0 }"),
            vec!["\"ecms.s\"", "step must be > 0"],
        ),
        (
            axes("\"ecms.s\" = { start = 2.0, stop = 3.0, step = -0.5 }"),
            vec!["\"ecms.s\"", "step must be > 0"],
        ),
        (
            axes("\"ecms.s\" = { start = 2.0, stop = 3.0 }"),
            vec!["ecms.s", "count or step"],
        ),
        (
            axes("\"battery.n_series\" = [96, 0]"),
            vec!["battery.n_series", "value 1 (0)", "out of range"],
        ),
        (
            axes("\"battery.n_parallel\" = [10.5]"),
            vec!["battery.n_parallel", "whole number"],
        ),
        ("[sweep]\n".to_string(), vec!["sweep.axes"]),
        ("[sweep]\n[sweep.axes]\n".to_string(), vec!["[sweep.axes] is empty"]),
        (
            format!("[sweep]\nsampling = \"sobol\"\n{}", &axes("\"ecms.s\" = [2.0]")[8..]),
            vec!["unknown sampling \"sobol\"", "grid, random, lhs"],
        ),
        (
            format!(
                "[sweep]\nsampling = \"lhs\"\nsamples = 0\n{}",
                &axes("\"ecms.s\" = [2.0]")[8..]
            ),
            vec!["sweep.samples", ">= 1"],
        ),
        (
            format!("[sweep]\nsampling = \"random\"\n{}", &axes("\"ecms.s\" = [2.0]")[8..]),
            vec!["sweep.samples is required"],
        ),
        (
            format!("[sweep]\nsamples = 10\n{}", &axes("\"ecms.s\" = [2.0]")[8..]),
            vec!["sweep.samples", "random"],
        ),
        (
            format!("{}[sweep.constraints]\nvoltage = 400\n", axes("\"ecms.s\" = [2.0]")),
            vec!["sweep.constraints.voltage", "pack_voltage_max_v"],
        ),
        (
            format!("[sweep]\nmode = 1\n{}", &axes("\"ecms.s\" = [2.0]")[8..]),
            vec!["unknown key sweep.mode"],
        ),
        (
            format!("[sweep]\ns = \"calibrate\"\n{}", &axes("\"ecms.s\" = [2.0]")[8..]),
            vec!["ecms.s", "calibrate", "use one"],
        ),
        (
            format!("{}[sweep.calibrate]\nmax_iter = 5\n", axes("\"ecms.s\" = [2.0]")),
            vec!["sweep.calibrate", "not \"calibrate\""],
        ),
        (
            "[sweep]\ns = \"calibrate\"\n[sweep.calibrate]\ns_low = 3.0\ns_high = 2.0\n[sweep.axes]\n\"battery.n_parallel\" = [10]\n"
                .to_string(),
            vec!["s_low", "s_high"],
        ),
        (
            format!(
                "{}[sweep.pareto]\nobjectives = [\"fuel_g:min\", \"range:max\"]\n",
                axes("\"ecms.s\" = [2.0]")
            ),
            vec!["sweep.pareto.objectives[1]", "range"],
        ),
        (
            format!("{}[[sweep.cycles]]\nfile = \"x.csv\"\nweight = 0\n", axes("\"ecms.s\" = [2.0]")),
            vec!["sweep.cycles[0].weight", "> 0"],
        ),
        (
            format!(
                "[[variants]]\nname = \"a\"\nbattery.n_parallel = 10\n{}",
                axes("\"ecms.s\" = [2.0]")
            ),
            vec!["[[variants]]", "use one"],
        ),
    ];
    for (text, needles) in cases {
        let msg = spec_err(&text);
        for n in needles {
            assert!(msg.contains(n), "message lacks {n:?}:\n{msg}\nfor:\n{text}");
        }
    }
}

#[test]
fn a_bad_combination_names_its_variant_index() {
    // Each value is valid against the base design (2.0 to 3.6 V), but variant 3 has
    // cell_v_min 3.0 >= cell_v_max 2.9.
    let design = design_with(
        "[sweep]\n[sweep.axes]\n\"battery.cell_v_min\" = [2.0, 3.0]\n\"battery.cell_v_max\" = [3.6, 2.9]\n",
    );
    let out = tmp("badcombo");
    let mut sim = cpu_sim(&design);
    let e = study::run_study(&design, &small_cycles(), &opts(&out, 4), &mut sim)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("sweep_test.toml") && e.contains("variant 3 (v3)"),
        "{e}"
    );
    assert!(e.contains("battery.cell_v_min"), "{e}");
    assert!(!out.join("results.csv").exists());
    let _ = std::fs::remove_dir_all(&out);
}

/// results.csv has one column per swept parameter: the axes with an `Outcome` column of their own
/// (n_parallel here) use it, the others get a column named by their key, in the key's unit
/// (rpm for the idle speed), with the variant's value, before the `notes` column; shards of such
/// a study still merge to the unsharded bytes.
#[test]
fn every_swept_parameter_has_a_column() {
    let design = design_with(
        r#"
[sweep]
[sweep.axes]
"vehicle.mro_less_pack_kg" = [1700.0, 1800.0]
"battery.n_parallel" = [10, 14]
"engine.idle_speed_rpm" = [750.0, 850.0]
"#,
    );
    let out = tmp("axiscols");
    let mut sim = cpu_sim(&design);
    study::run_study(&design, &small_cycles(), &opts(&out, 3), &mut sim).unwrap();
    let t = study::Table::read(&out.join("results.csv")).unwrap();
    let h: Vec<&str> = t.header.iter().collect();
    let n = h.len();
    // The axis columns, then the notes (why a number is NaN or inf) last.
    assert_eq!(
        &h[n - 3..],
        &["vehicle.mro_less_pack_kg", "engine.idle_speed_rpm", "notes"],
        "{h:?}"
    );
    assert_eq!(h.iter().filter(|c| c.contains("n_parallel")).count(), 1);
    assert_eq!(t.rows.len(), 8);
    let (g, np, idle) = (
        t.col("vehicle.mro_less_pack_kg").unwrap(),
        t.col("n_parallel").unwrap(),
        t.col("engine.idle_speed_rpm").unwrap(),
    );
    for (i, row) in t.rows.iter().enumerate() {
        // Grid order: the last axis fastest.
        let want_g = [1700.0, 1800.0][i / 4];
        let want_np = [10.0, 14.0][(i / 2) % 2];
        let want_idle = [750.0, 850.0][i % 2];
        assert_eq!(row[g].parse::<f64>().unwrap(), want_g, "row {i}");
        assert_eq!(row[np].parse::<f64>().unwrap(), want_np, "row {i}");
        assert!(
            (row[idle].parse::<f64>().unwrap() - want_idle).abs() < 1e-9,
            "row {i}"
        );
    }
    // The mass column follows the mass in running order: 100 kg more, 85 kg more test mass
    // (15 % of the load the maximum laden mass allows goes with it).
    let m = t.col("mass_kg").unwrap();
    let dm: f64 = t.rows[4][m].parse::<f64>().unwrap() - t.rows[0][m].parse::<f64>().unwrap();
    assert!((dm - 85.0).abs() < 1e-9, "{dm}");
    // Shards and merge keep the columns.
    let mut dirs = Vec::new();
    for k in 0..2 {
        let d = tmp(&format!("axiscols_s{k}"));
        let mut o = opts(&d, 3);
        o.shard = study::Shard::parse(&format!("{k}/2")).unwrap();
        study::run_study(&design, &small_cycles(), &o, &mut sim).unwrap();
        dirs.push(d);
    }
    let merged = tmp("axiscols_merged");
    study::merge(&dirs, &merged).unwrap();
    assert_eq!(
        read(&out.join("results.csv")),
        read(&merged.join("results.csv"))
    );
    for d in dirs.iter().chain([&out, &merged]) {
        std::fs::remove_dir_all(d).unwrap();
    }
}

/// `controller.kind = "both"`: every row gains fuel_dp_g, soc_final_dp and dp_gap_pct, the DP's
/// own run of the row's variant and the ECMS's fuel corrected to the DP's final SoC against it.
#[test]
fn controller_both_writes_the_dp_beside_each_row() {
    let d = design_with(
        "[sweep.axes]\n\"battery.n_parallel\" = [8.0, 12.0]\n\n[controller]\nkind = \"both\"\nsoc_points = 201\nsoc_grid_min = 0.45\nsoc_grid_max = 0.55\n",
    );
    let out = tmp("both");
    let cycles = vec![StudyCycle {
        cycle: wltc_cut(150, "cut150"),
        weight: 1.0,
    }];
    let mut sim = |ps: &[Params], c: &Cycle| Ok(cpu::run_batch(&d.powertrain, ps, c));
    study::run_study(&d, &cycles, &opts(&out, 2), &mut sim).unwrap();
    let text = std::fs::read_to_string(out.join("results.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let at = |k: &str| {
        header
            .iter()
            .position(|h| *h == k)
            .unwrap_or_else(|| panic!("no {k}"))
    };
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 2);
    let set = VariantSet::from_design(&d).unwrap();
    for (k, row) in rows.iter().enumerate() {
        let p = set.params(k);
        let c = &cycles[0].cycle;
        let ecms = cpu::run_batch(&d.powertrain, &[p], c).remove(0);
        let dp = hevsweep::dp::run_batch(&d.powertrain, &[p], c, &d.controller.dp).remove(0);
        let g = study::dp_gap(&d.powertrain, &p, &ecms, &dp, d.s_price);
        let num = |k: &str| row[at(k)].parse::<f64>().unwrap();
        assert_eq!(num("fuel_dp_g"), dp.acc.fuel_g);
        assert_eq!(num("soc_final_dp"), dp.state.soc);
        assert_eq!(num("dp_gap_pct"), g.dp_gap_pct);
        // By hand: the ECMS ends at a different SoC; its fuel moved to the DP's SoC at s_price.
        let q = p.pack_capacity_ah();
        let ocv = study::curve_mean(
            d.powertrain.cell().ocv_v(),
            ecms.state.soc.min(dp.state.soc),
            ecms.state.soc.max(dp.state.soc),
        );
        let e_j = (dp.state.soc - ecms.state.soc) * q * 3600.0 * p.n_series * ocv;
        let ecms_at_dp = ecms.acc.fuel_g + d.s_price * e_j / p.fuel_lhv_j_per_g;
        let want = 100.0 * (ecms_at_dp - dp.acc.fuel_g) / dp.acc.fuel_g;
        assert!(
            (g.dp_gap_pct - want).abs() < 1e-9,
            "{} vs {want}",
            g.dp_gap_pct
        );
        assert_eq!(num("fuel_g"), ecms.acc.fuel_g);
    }
    std::fs::remove_dir_all(&out).unwrap();
    // One cycle, charge-sustaining only.
    let e = study::run_study(
        &d,
        &[
            StudyCycle {
                cycle: wltc_cut(20, "a"),
                weight: 1.0,
            },
            StudyCycle {
                cycle: wltc_cut(30, "b"),
                weight: 1.0,
            },
        ],
        &opts(&tmp("both2"), 2),
        &mut sim,
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("both"), "{e}");
}

// ---------------------------------------------------------------------------------------------
// The output folder: locks, finished runs, fingerprints, checksums, device batches
// ---------------------------------------------------------------------------------------------

/// A simulator that counts the variants and the calls it gets.
fn counting_sim<'a>(
    design: &'a Design,
    calls: &'a std::cell::RefCell<Vec<usize>>,
) -> impl FnMut(&[Params], &Cycle) -> hevsweep::Result<Vec<RunEnd>> + 'a {
    move |ps: &[Params], c: &Cycle| {
        calls.borrow_mut().push(ps.len());
        Ok(cpu::run_batch(&design.powertrain, ps, c))
    }
}

#[test]
fn a_held_output_folder_is_refused_and_left_untouched() {
    let design = design_with(SMALL);
    let out = tmp("locked");
    std::fs::create_dir_all(&out).unwrap();
    let lock = hevsweep::outdir::Lock::acquire(&out).unwrap();
    let mut sim = cpu_sim(&design);
    let e = study::run_study(&design, &small_cycles(), &opts(&out, 4), &mut sim)
        .unwrap_err()
        .to_string();
    assert!(e.contains("in use"), "{e}");
    assert!(
        e.contains(&format!("pid {}", std::process::id())),
        "the holder is named: {e}"
    );
    let names: Vec<_> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    assert_eq!(
        names,
        [hevsweep::outdir::LOCK],
        "nothing but the holder's lock"
    );
    drop(lock);
    study::run_study(&design, &small_cycles(), &opts(&out, 4), &mut sim).unwrap();
    assert!(
        !out.join(hevsweep::outdir::LOCK).exists(),
        "the lock goes with the run"
    );
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn a_finished_study_is_kept_unless_forced_and_resuming_it_is_a_no_op() {
    let design = design_with(SMALL);
    let cycles = small_cycles();
    let out = tmp("finished");
    let calls = std::cell::RefCell::new(Vec::new());
    let mut sim = counting_sim(&design, &calls);
    study::run_study(&design, &cycles, &opts(&out, 4), &mut sim).unwrap();
    let before = read(&out.join("results.csv"));
    // A killed run's temporary file, found by the next run in the folder.
    let stale = out.join(format!("{}x1", hevsweep::outdir::TMP_PREFIX));
    std::fs::write(&stale, b"half").unwrap();

    calls.borrow_mut().clear();
    let e = study::run_study(&design, &cycles, &opts(&out, 4), &mut sim)
        .unwrap_err()
        .to_string();
    assert!(e.contains("finished") && e.contains("--force"), "{e}");
    assert_eq!(read(&out.join("results.csv")), before);
    assert!(calls.borrow().is_empty());
    assert!(!stale.exists(), "the stale temporary file is removed");

    // --resume on the finished run of the same study and shard: nothing to do.
    let mut o = opts(&out, 4);
    o.resume = true;
    let r = study::run_study(&design, &cycles, &o, &mut sim).unwrap();
    assert!(r.text.contains("already finished"), "{}", r.text);
    assert!(calls.borrow().is_empty(), "no variant simulated");
    assert_eq!(read(&out.join("results.csv")), before);

    // --resume of another study onto it is refused.
    let mut other = opts(&out, 4);
    other.resume = true;
    other.limit = Some(5);
    let e = study::run_study(&design, &cycles, &other, &mut sim)
        .unwrap_err()
        .to_string();
    assert!(e.contains("another study"), "{e}");

    // --force runs it again.
    let mut f = opts(&out, 4);
    f.force = true;
    study::run_study(&design, &cycles, &f, &mut sim).unwrap();
    assert!(!calls.borrow().is_empty());
    assert_eq!(read(&out.join("results.csv")), before);
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn merge_refuses_its_inputs_as_out_non_empty_unfinished_stale_and_foreign_folders() {
    let design = design_with(SMALL);
    let cycles = small_cycles();
    let mut sim = cpu_sim(&design);
    let mut dirs = Vec::new();
    for k in 0..2 {
        let d = tmp(&format!("m_shard{k}"));
        let mut o = opts(&d, 3);
        o.shard = Shard { index: k, count: 2 };
        study::run_study(&design, &cycles, &o, &mut sim).unwrap();
        dirs.push(d);
    }
    let summary: serde_json::Value =
        serde_json::from_slice(&read(&dirs[0].join("summary.json"))).unwrap();
    assert_eq!(summary["fingerprint"].as_str().unwrap().len(), 16);
    assert_eq!(summary["files"]["results.csv"].as_str().unwrap().len(), 16);

    let e = study::merge(&dirs, &dirs[1]).unwrap_err().to_string();
    assert!(e.contains("one of the shard folders"), "{e}");
    let used = tmp("m_used");
    std::fs::create_dir_all(&used).unwrap();
    std::fs::write(used.join("notes.txt"), b"mine").unwrap();
    let e = study::merge(&dirs, &used).unwrap_err().to_string();
    assert!(e.contains("not empty"), "{e}");
    study::merge_into(&dirs, &used, true).unwrap();
    assert!(used.join("results.csv").exists());

    // A shard of another study (another cycle) has another fingerprint.
    let foreign = tmp("m_foreign");
    let mut o = opts(&foreign, 3);
    o.shard = Shard { index: 1, count: 2 };
    let other_cycle = vec![StudyCycle {
        cycle: wltc_cut(35, "cut40"),
        weight: 1.0,
    }];
    study::run_study(&design, &other_cycle, &o, &mut sim).unwrap();
    let out = tmp("m_out");
    let e = study::merge(&[dirs[0].clone(), foreign.clone()], &out)
        .unwrap_err()
        .to_string();
    assert!(e.contains("different study"), "{e}");

    // A changed results.csv no longer matches its summary.
    let mut bytes = read(&dirs[1].join("results.csv"));
    bytes.extend_from_slice(b"\n");
    std::fs::write(dirs[1].join("results.csv"), &bytes).unwrap();
    let e = study::merge(&dirs, &out).unwrap_err().to_string();
    assert!(e.contains("is not the file"), "{e}");

    // Stale finished files beside a newer unfinished run: refused.
    let mut o = opts(&dirs[1], 3);
    o.shard = Shard { index: 1, count: 2 };
    o.force = true;
    let mut failing = |_: &[Params], _: &Cycle| Err(Error::Device("killed (simulated)".into()));
    assert!(study::run_study(&design, &cycles, &o, &mut failing).is_err());
    let e = study::merge(&dirs, &out).unwrap_err().to_string();
    assert!(e.contains("unfinished"), "{e}");
    assert!(!out.join("results.csv").exists());
    for d in dirs.iter().chain([&used, &foreign]) {
        std::fs::remove_dir_all(d).unwrap();
    }
    let _ = std::fs::remove_dir_all(&out);
}

/// The CPU path, failing at call `k` (1-based) as a lost device would.
fn failing_at_call(
    design: &Design,
    k: usize,
) -> impl FnMut(&[Params], &Cycle) -> hevsweep::Result<Vec<RunEnd>> + '_ {
    let mut n = 0;
    move |ps: &[Params], c: &Cycle| {
        n += 1;
        if n == k {
            return Err(Error::Device("stop (simulated)".into()));
        }
        Ok(cpu::run_batch(&design.powertrain, ps, c))
    }
}

#[test]
fn a_resume_on_another_backend_is_recorded_and_an_altered_row_is_detected() {
    let design = design_with(SMALL);
    let cycles = small_cycles();
    let out = tmp("backends");
    let mut failing = failing_at_call(&design, 3);
    assert!(study::run_study(&design, &cycles, &opts(&out, 4), &mut failing).is_err());
    let partial = out.join("results.partial.csv");
    let text = std::fs::read_to_string(&partial).unwrap();
    assert!(text.lines().next().unwrap().ends_with(",row_checksum"));

    let mut o = opts(&out, 4);
    o.resume = true;
    o.backend = "gpu".into();
    let r = study::run_study(&design, &cycles, &o, &mut cpu_sim(&design)).unwrap();
    assert_eq!(r.summary.backend, "cpu, gpu", "both backends recorded");
    let json: serde_json::Value = serde_json::from_slice(&read(&out.join("summary.json"))).unwrap();
    assert_eq!(json["backend"], "cpu, gpu");
    assert!(
        !read(&out.join("results.csv")).ends_with(b",row_checksum\n"),
        "the checksums stay in the partial file"
    );
    let h = std::fs::read_to_string(out.join("results.csv")).unwrap();
    assert!(!h.lines().next().unwrap().contains("row_checksum"));

    // Alter one digit of a recorded row: the resume refuses it.
    let again = tmp("altered");
    let mut failing = failing_at_call(&design, 3);
    assert!(study::run_study(&design, &cycles, &opts(&again, 4), &mut failing).is_err());
    let p = again.join("results.partial.csv");
    let mut lines: Vec<String> = std::fs::read_to_string(&p)
        .unwrap()
        .lines()
        .map(str::to_string)
        .collect();
    let fuel = lines[0].split(',').position(|h| h == "fuel_g").unwrap();
    let mut f: Vec<String> = lines[2].split(',').map(str::to_string).collect();
    let first = if f[fuel].starts_with('1') { "2" } else { "1" };
    f[fuel] = format!("{first}{}", &f[fuel][1..]);
    lines[2] = f.join(",");
    std::fs::write(&p, lines.join("\n") + "\n").unwrap();
    let mut o = opts(&again, 4);
    o.resume = true;
    let e = study::run_study(&design, &cycles, &o, &mut cpu_sim(&design))
        .unwrap_err()
        .to_string();
    assert!(e.contains("checksum") && e.contains("line 3"), "{e}");
    for d in [&out, &again] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

/// The device batch: consecutive checkpoint batches simulated in one call, recorded one by one;
/// the results are those of the plain run, and a kill loses at most the call under way.
#[test]
fn device_batches_group_checkpoints_without_changing_results() {
    let design = design_with(SMALL);
    let cycles = vec![
        StudyCycle {
            cycle: wltc_cut(40, "cut40"),
            weight: 0.6,
        },
        StudyCycle {
            cycle: wltc_cut(25, "cut25"),
            weight: 0.4,
        },
    ];
    let plain = tmp("dev_plain");
    study::run_study(&design, &cycles, &opts(&plain, 2), &mut cpu_sim(&design)).unwrap();

    let out = tmp("dev_grouped");
    let calls = std::cell::RefCell::new(Vec::new());
    let mut o = opts(&out, 2);
    o.device_batch = 8;
    // 18 variants, batches of 2, calls of 8: 8 + 8 + 2 per cycle.
    study::run_study(&design, &cycles, &o, &mut counting_sim(&design, &calls)).unwrap();
    assert_eq!(*calls.borrow(), [8, 8, 8, 8, 2, 2]);
    for f in ["results.csv", "pareto.csv"] {
        assert_eq!(read(&plain.join(f)), read(&out.join(f)), "{f} differs");
    }

    // Killed in the second call: the first call's four batches are on disk, and a resume (on a
    // device of another size) finishes with the same bytes.
    let killed = tmp("dev_killed");
    let mut failing = failing_at_call(&design, 3);
    let mut k = opts(&killed, 2);
    k.device_batch = 8;
    assert!(study::run_study(&design, &cycles, &k, &mut failing).is_err());
    let pr: serde_json::Value =
        serde_json::from_slice(&read(&killed.join("progress.json"))).unwrap();
    assert_eq!(pr["batches_done"], 4);
    let mut r = opts(&killed, 2);
    r.resume = true;
    r.device_batch = 6;
    let r = study::run_study(&design, &cycles, &r, &mut cpu_sim(&design)).unwrap();
    assert_eq!(r.summary.timings.resumed_batches, 4);
    for f in ["results.csv", "pareto.csv"] {
        assert_eq!(read(&plain.join(f)), read(&killed.join(f)), "{f} differs");
    }
    for d in [&plain, &out, &killed] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

/// The WLTP procedure's study takes the same device batches: one call per procedure round over
/// the whole group, the results those of one batch per variant.
#[test]
fn device_batches_of_the_wltp_procedure_give_the_same_rows() {
    let design = Design::load(&root().join("designs/pack_sizing.toml")).unwrap();
    let cycles = vec![StudyCycle {
        cycle: Cycle::load(&root().join("cycles/hwfet.csv")).unwrap(),
        weight: 1.0,
    }];
    let mut a = opts(&tmp("wltp_b1"), 1);
    a.limit = Some(4);
    let mut b = opts(&tmp("wltp_d4"), 1);
    b.limit = Some(4);
    b.device_batch = 4;
    let ca = std::cell::RefCell::new(Vec::new());
    let cb = std::cell::RefCell::new(Vec::new());
    let ra = study::run_study(&design, &cycles, &a, &mut counting_sim(&design, &ca)).unwrap();
    let rb = study::run_study(&design, &cycles, &b, &mut counting_sim(&design, &cb)).unwrap();
    assert_eq!(ra.summary.counts.run, rb.summary.counts.run);
    let n = ra.summary.counts.run;
    assert!(n >= 2, "{n} variants run");
    assert!(
        ca.borrow().iter().all(|&k| k <= 2),
        "one variant per call (x2 bracket ends)"
    );
    assert!(
        cb.borrow().iter().any(|&k| k > 2),
        "grouped calls: {:?}",
        cb.borrow()
    );
    for f in ["results.csv", "pareto.csv"] {
        assert_eq!(read(&a.out.join(f)), read(&b.out.join(f)), "{f} differs");
    }
    for d in [&a.out, &b.out] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

/// The front table on stdout shows every swept parameter, also one that is constant along the
/// front (here n_series: the first 9 variants all have 96), whole numbers as integers.
#[test]
fn the_front_table_shows_the_swept_parameters() {
    let design = design_with(SMALL);
    let out = tmp("front_table");
    let mut o = opts(&out, 4);
    o.limit = Some(9);
    let r = study::run_study(&design, &small_cycles(), &o, &mut cpu_sim(&design)).unwrap();
    let lines: Vec<&str> = r.text.lines().collect();
    let at = lines.iter().position(|l| l.starts_with("front (")).unwrap();
    let header: Vec<&str> = lines[at + 1].split_whitespace().collect();
    assert_eq!(
        header[..4],
        ["variant", "n_series", "n_parallel", "s"],
        "{}",
        r.text
    );
    let row: Vec<&str> = lines[at + 2].split_whitespace().collect();
    assert_eq!(row[1], "96", "{}", r.text);
    assert!(["8", "12", "16"].contains(&row[2]), "{}", r.text);
    std::fs::remove_dir_all(&out).unwrap();
}

/// Shards are balanced over the variants that pass the constraints, not over indices: in
/// SMALL, n_series 144 (the last 9 indices) is dropped, so an index split would leave the last
/// of 3 shards empty.
#[test]
fn shards_are_balanced_over_the_variants_that_run() {
    let design = design_with(SMALL);
    let cycles = small_cycles();
    let mut dirs = Vec::new();
    let mut runs = Vec::new();
    for k in 0..3 {
        let d = tmp(&format!("bal{k}"));
        let mut o = opts(&d, 4);
        o.shard = Shard { index: k, count: 3 };
        let r = study::run_study(&design, &cycles, &o, &mut cpu_sim(&design)).unwrap();
        runs.push(r.summary.counts.run);
        dirs.push(d);
    }
    assert_eq!(runs, [6, 6, 6]);
    let whole = tmp("bal_whole");
    study::run_study(&design, &cycles, &opts(&whole, 4), &mut cpu_sim(&design)).unwrap();
    let merged = tmp("bal_merged");
    study::merge(&dirs, &merged).unwrap();
    for f in ["results.csv", "pareto.csv", "pareto.svg", "pareto.png"] {
        assert_eq!(read(&whole.join(f)), read(&merged.join(f)), "{f} differs");
    }
    // The ranges, by hand: kept indices 0..18, 6 each; the last shard takes the dropped tail.
    let s = Shard { index: 2, count: 3 };
    assert_eq!(s.balanced_range(27, &|i| i < 18), 12..27);
    assert_eq!(
        Shard { index: 1, count: 3 }.balanced_range(27, &|i| i < 18),
        6..12
    );
    assert_eq!(
        Shard { index: 3, count: 4 }.balanced_range(2, &|_| true),
        1..2
    );
    assert_eq!(
        Shard { index: 0, count: 4 }.balanced_range(2, &|_| true),
        0..0
    );
    for d in dirs.iter().chain([&whole, &merged]) {
        std::fs::remove_dir_all(d).unwrap();
    }
}

#[test]
fn a_study_on_the_cpu_simulator_is_the_study_of_its_segment_closure() {
    // `study::run_on` with `Simulator::cpu()` against `run_study` with `cpu::run_batch`: the
    // same outputs to the byte, and summary.json names the simulator's backend and adapter.
    let design = design_with(SMALL);
    let cycles = small_cycles();
    let by_closure = tmp("sim_closure");
    let mut sim = cpu_sim(&design);
    study::run_study(&design, &cycles, &opts(&by_closure, 4), &mut sim).unwrap();
    let by_simulator = tmp("sim_simulator");
    let s = hevsweep::simulator::Simulator::cpu().with_controller(design.controller);
    let r = study::run_on(&design, &cycles, &opts(&by_simulator, 4), &s).unwrap();
    for f in ["results.csv", "pareto.csv", "pareto.svg", "pareto.png"] {
        assert_eq!(
            read(&by_closure.join(f)),
            read(&by_simulator.join(f)),
            "{f} differs"
        );
    }
    assert_eq!(r.summary.backend, "cpu");
    assert!(
        r.summary.adapter.starts_with("cpu (f64 reference path, "),
        "{}",
        r.summary.adapter
    );
    for d in [&by_closure, &by_simulator] {
        std::fs::remove_dir_all(d).unwrap();
    }
}
