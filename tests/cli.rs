//! The hevsweep binary: subcommands, files written, and failures that name the file.

mod common;

use std::collections::HashMap;
use std::path::Path;
use std::process::{Command, Output};

use common::*;
use hevsweep::cycle::Cycle;
use hevsweep::design::Design;

const BIN: &str = env!("CARGO_BIN_EXE_hevsweep");

/// Runs the binary in the crate root (so designs/ and cycles/ resolve as a user would type them).
fn hevsweep(args: &[&str]) -> Output {
    Command::new(BIN)
        .args(args)
        .current_dir(root())
        .output()
        .expect("run hevsweep")
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[track_caller]
fn assert_ok(o: &Output) {
    assert!(
        o.status.success(),
        "exit {:?}\nstdout:\n{}\nstderr:\n{}",
        o.status,
        stdout(o),
        stderr(o)
    );
    assert!(!stderr(o).contains("panicked"), "{}", stderr(o));
}

/// Non-zero exit, no panic, and stderr contains every one of `words`.
#[track_caller]
fn assert_fails_with(o: &Output, words: &[&str]) {
    let err = stderr(o);
    assert!(
        !o.status.success(),
        "expected failure, got success\nstdout:\n{}",
        stdout(o)
    );
    assert!(
        !err.contains("panicked"),
        "panic instead of an error message:\n{err}"
    );
    for w in words {
        assert!(err.contains(w), "stderr lacks '{w}':\n{err}");
    }
}

/// A CSV file as (header, rows).
fn read_csv(path: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let mut r = csv::Reader::from_path(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let header = r.headers().unwrap().iter().map(str::to_string).collect();
    let rows = r
        .records()
        .map(|x| x.unwrap().iter().map(str::to_string).collect())
        .collect();
    (header, rows)
}

/// The library's outcomes in results.csv form (header, rows), through the same serializer.
fn library_rows(design: &Design, cycles: &[Cycle]) -> (Vec<String>, Vec<Vec<String>>) {
    let mut w = csv::Writer::from_writer(Vec::new());
    for c in cycles {
        for o in hevsweep::simulator::Simulator::cpu()
            .outcomes(design, c)
            .unwrap()
        {
            w.serialize(o).unwrap();
        }
    }
    let bytes = w.into_inner().unwrap();
    let mut r = csv::Reader::from_reader(bytes.as_slice());
    let header = r.headers().unwrap().iter().map(str::to_string).collect();
    let rows = r
        .records()
        .map(|x| x.unwrap().iter().map(str::to_string).collect())
        .collect();
    (header, rows)
}

/// Compares results.csv with the library's rows: same header, same text fields, numbers to 1e-12
/// relative.
#[track_caller]
fn assert_same_results(
    got: &(Vec<String>, Vec<Vec<String>>),
    want: &(Vec<String>, Vec<Vec<String>>),
) {
    assert_eq!(got.0, want.0, "header differs from the library's Outcome");
    assert_eq!(got.1.len(), want.1.len(), "row count");
    for (i, (g, w)) in got.1.iter().zip(&want.1).enumerate() {
        for ((col, a), b) in got.0.iter().zip(g).zip(w) {
            match (a.parse::<f64>(), b.parse::<f64>()) {
                (Ok(x), Ok(y)) => assert!(
                    x == y || close(x, y, 1e-12, 0.0),
                    "row {i} {col}: CLI {x} vs library {y}"
                ),
                _ => assert_eq!(a, b, "row {i} {col}"),
            }
        }
    }
}

fn col(header: &[String], name: &str) -> usize {
    header
        .iter()
        .position(|h| h == name)
        .unwrap_or_else(|| panic!("no column {name} in {header:?}"))
}

const RESULT_COLUMNS: [&str; 18] = [
    "variant",
    "fuel_g",
    "fuel_l_per_100km",
    "elec_kwh",
    "soc_final",
    "delta_soc",
    "wheel_pos_kwh",
    "wheel_neg_kwh",
    "regen_kwh",
    "ah_cell",
    "ah_eff_cell",
    "cycles_to_eol",
    "km_to_eol",
    "peak_c_rate",
    "unmet_steps",
    "pack_kwh",
    "mass_kg",
    "distance_km",
];

#[test]
fn run_base_design_writes_results_equal_to_the_library() {
    let out = tempdir();
    let o = hevsweep(&[
        "run",
        "designs/renegade_4xe.toml",
        "--out",
        out.path().to_str().unwrap(),
    ]);
    assert_ok(&o);
    let results = out.path().join("results.csv");
    let got = read_csv(&results);
    for c in RESULT_COLUMNS {
        col(&got.0, c);
    }
    assert_eq!(got.1.len(), 1, "one variant x one cycle");
    let row = &got.1[0];
    let num = |name: &str| row[col(&got.0, name)].parse::<f64>().unwrap();
    // WLTC class 3b: 23.266 km (cycles/README.md).
    assert!(
        (num("distance_km") - 23.27).abs() <= 0.01,
        "{}",
        num("distance_km")
    );
    assert_eq!(row[col(&got.0, "cycle")], "wltc_class3b");
    assert_eq!(num("variant"), 0.0);
    // The test mass of (4.13b): MRO 1845 kg + 25 kg + 15 % of (2300 - 1870) kg.
    assert_eq!(num("mass_kg"), 1934.5);

    let d = base_design();
    let want = library_rows(&d, &[wltc3b()]);
    assert_same_results(&got, &want);

    // The summary names the design and shows the variant's row.
    let text = stdout(&o);
    assert!(
        text.contains("renegade_4xe: 1 variant(s) x 1 cycle run(s)"),
        "{text}"
    );
    let lib = &hevsweep::simulator::Simulator::cpu()
        .outcomes(&d, &wltc3b())
        .unwrap()[0];
    let line = text
        .lines()
        .find(|l| l.starts_with("base "))
        .unwrap_or_else(|| panic!("no summary row:\n{text}"));
    assert!(
        line.contains("wltc_class3b") && line.contains(&format!("{:.2}", lib.fuel_l_per_100km)),
        "{line}"
    );
    assert!(text.contains("results.csv"), "{text}");
    // Nothing else is left in the output folder (no temporary files).
    let names: Vec<_> = std::fs::read_dir(out.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names, vec![std::ffi::OsString::from("results.csv")]);
}

#[test]
fn run_with_two_cycles_writes_two_rows_in_order() {
    let out = tempdir();
    let o = hevsweep(&[
        "run",
        "designs/renegade_4xe.toml",
        "--cycle",
        "cycles/udds.csv",
        "--cycle",
        "cycles/hwfet.csv",
        "--out",
        out.path().to_str().unwrap(),
    ]);
    assert_ok(&o);
    let got = read_csv(&out.path().join("results.csv"));
    assert_eq!(got.1.len(), 2);
    let c = col(&got.0, "cycle");
    assert_eq!(
        (got.1[0][c].as_str(), got.1[1][c].as_str()),
        ("udds", "hwfet")
    );
    // Distances 11.990 and 16.507 km (cycles/README.md).
    let dk = col(&got.0, "distance_km");
    let d0: f64 = got.1[0][dk].parse().unwrap();
    let d1: f64 = got.1[1][dk].parse().unwrap();
    assert!(
        (d0 - 11.990).abs() < 5e-4 && (d1 - 16.507).abs() < 5e-4,
        "{d0} {d1}"
    );
    let want = library_rows(
        &base_design(),
        &[shipped_cycle("udds.csv"), shipped_cycle("hwfet.csv")],
    );
    assert_same_results(&got, &want);
}

#[test]
fn backends_cpu_works_and_gpu_works_or_says_why() {
    let out = tempdir();
    let o = hevsweep(&[
        "run",
        "designs/renegade_4xe.toml",
        "--backend",
        "cpu",
        "--out",
        out.path().to_str().unwrap(),
    ]);
    assert_ok(&o);
    assert_same_results(
        &read_csv(&out.path().join("results.csv")),
        &library_rows(&base_design(), &[wltc3b()]),
    );

    let out = tempdir();
    let o = hevsweep(&[
        "run",
        "designs/renegade_4xe.toml",
        "--backend",
        "gpu",
        "--out",
        out.path().to_str().unwrap(),
    ]);
    assert!(!stderr(&o).contains("panicked"), "{}", stderr(&o));
    if o.status.success() {
        // Whatever the adapter, the columns that do not depend on the step decisions agree with
        // the CPU path (f32 on the GPU: 1e-5 relative).
        let got = read_csv(&out.path().join("results.csv"));
        let cpu = library_rows(&base_design(), &[wltc3b()]);
        assert_eq!(got.0, cpu.0);
        assert_eq!(got.1.len(), 1);
        for name in ["distance_km", "mass_kg", "pack_kwh"] {
            let (g, c): (f64, f64) = (
                got.1[0][col(&got.0, name)].parse().unwrap(),
                cpu.1[0][col(&cpu.0, name)].parse().unwrap(),
            );
            assert!(close(g, c, 1e-5, 0.0), "{name}: gpu {g} vs cpu {c}");
        }
    } else {
        let err = stderr(&o);
        assert!(
            err.contains("gpu") || err.contains("GPU"),
            "no clear message: {err}"
        );
        assert!(!out.path().join("results.csv").exists());
    }
}

/// `--backend gpu` without an adapter fails as a device error (exit 1, "error: gpu: ..."), not
/// as a usage error wrapping one ("--backend gpu: gpu: ..."), and writes nothing.
#[test]
fn gpu_without_an_adapter_is_a_device_error() {
    let out = tempdir();
    let o = Command::new(BIN)
        .args([
            "run",
            "designs/renegade_4xe.toml",
            "--backend",
            "gpu",
            "--out",
        ])
        .arg(out.path())
        .current_dir(root())
        .env("HEVSWEEP_ADAPTER", "no adapter is called this")
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    let err = stderr(&o);
    assert!(
        err.contains("error: gpu: no GPU adapter found") && err.contains("HEVSWEEP_ADAPTER"),
        "{err}"
    );
    assert!(!err.contains("--backend gpu: gpu:"), "{err}");
    assert!(!out.path().join("results.csv").exists());
}

#[test]
fn trace_writes_one_row_per_step_with_the_model_columns() {
    let dir = tempdir();
    let f = dir.path().join("trace.csv");
    let o = hevsweep(&[
        "trace",
        "designs/renegade_4xe.toml",
        "--out",
        f.to_str().unwrap(),
    ]);
    assert_ok(&o);
    let (h, rows) = read_csv(&f);
    assert_eq!(
        rows.len(),
        1800,
        "WLTC class 3b has 1801 samples, 1800 steps"
    );
    for c in [
        "t_s",
        "v_mps",
        "t_wh_nm",
        "gear",
        "u",
        "t_ice_nm",
        "w_ice_rad_s",
        "t_mg_nm",
        "w_mg_rad_s",
        "p_batt_w",
        "i_a",
        "soc",
        "mdot_gps",
        "c_rate",
        "sigma",
    ] {
        col(&h, c);
    }
    let num = |r: &Vec<String>, name: &str| r[col(&h, name)].parse::<f64>().unwrap();
    for (i, r) in rows.iter().enumerate() {
        assert_eq!(num(r, "t_s"), i as f64);
    }
    // The trace is the run: its last SoC and its fuel total are those of the library's outcome.
    let lib = &hevsweep::simulator::Simulator::cpu()
        .outcomes(&base_design(), &wltc3b())
        .unwrap()[0];
    assert_eq!(num(rows.last().unwrap(), "soc"), lib.soc_final);
    let fuel: f64 = rows
        .iter()
        .map(|r| num(r, "mdot_gps") * num(r, "dt_s"))
        .sum();
    assert!(
        close(fuel, lib.fuel_g, 1e-9, 1e-9),
        "{fuel} vs {}",
        lib.fuel_g
    );
    // Every row's energy terms close (the columns carry the balance of MODEL.md "Checks").
    for r in &rows {
        let lhs = num(r, "e_ice_j") + num(r, "e_chem_j");
        let sinks = [
            "e_wheel_j",
            "e_drive_loss_j",
            "e_mg_loss_j",
            "e_batt_loss_j",
            "e_aux_j",
            "e_brake_j",
            "e_slip_j",
        ];
        let rhs: f64 = sinks.iter().map(|s| num(r, s)).sum();
        let scale: f64 = lhs.abs() + sinks.iter().map(|s| num(r, s).abs()).sum::<f64>();
        assert!(
            (lhs - rhs).abs() <= (1e-9 * scale).max(1e-9),
            "t = {}: {lhs} vs {rhs}",
            num(r, "t_s")
        );
    }
    assert!(stdout(&o).contains("1800 steps"), "{}", stdout(&o));
}

#[test]
fn trace_of_a_missing_variant_fails_with_a_message() {
    let dir = tempdir();
    let f = dir.path().join("trace.csv");
    let o = hevsweep(&[
        "trace",
        "designs/renegade_4xe.toml",
        "--variant",
        "5",
        "--out",
        f.to_str().unwrap(),
    ]);
    assert_fails_with(
        &o,
        &["--variant 5", "designs/renegade_4xe.toml", "1 variant"],
    );
    assert!(!f.exists());
}

/// `trace` creates the folders of its output path; where it cannot write, the error names the
/// output path, not an internal temporary file.
#[test]
fn trace_creates_parent_folders_and_names_its_output_on_failure() {
    let dir = tempdir();
    let trace_to = |f: &Path| {
        hevsweep(&[
            "trace",
            "designs/renegade_4xe.toml",
            "--cycle",
            "cycles/hwfet.csv",
            "--backend",
            "cpu",
            "--out",
            f.to_str().unwrap(),
        ])
    };
    let f = dir
        .path()
        .join("no_such_dir")
        .join("deeper")
        .join("trace.csv");
    assert_ok(&trace_to(&f));
    assert!(f.is_file(), "the trace is written below new folders");

    // A parent that is a file cannot hold the trace.
    let blocker = dir.path().join("a_file");
    std::fs::write(&blocker, b"x").unwrap();
    let o = trace_to(&blocker.join("trace.csv"));
    assert_fails_with(&o, &[blocker.to_str().unwrap()]);
    let err = stderr(&o).replace(dir.path().to_str().unwrap(), "DIR");
    assert!(
        !err.contains(".tmp") && !err.contains("hevsweep-tmp"),
        "a temporary file is named: {err}"
    );
}

#[test]
fn cycles_lists_the_seven_shipped_cycles() {
    let o = hevsweep(&["cycles"]);
    assert_ok(&o);
    let text = stdout(&o);
    let mut got: HashMap<String, f64> = HashMap::new();
    for line in text.lines().skip(1) {
        let f: Vec<&str> = line.split_whitespace().collect();
        assert_eq!(f.len(), 4, "{line}");
        got.insert(f[0].to_string(), f[1].parse().unwrap());
    }
    // Durations from cycles/README.md.
    let want = [
        ("wltc_class1", 1022.0),
        ("wltc_class2", 1800.0),
        ("wltc_class3a", 1800.0),
        ("wltc_class3b", 1800.0),
        ("nedc", 1179.0),
        ("udds", 1369.0),
        ("hwfet", 765.0),
    ];
    assert_eq!(got.len(), 7, "{text}");
    for (name, dur) in want {
        assert_eq!(got.get(name), Some(&dur), "{name} in:\n{text}");
    }
}

/// The number after `label` on its line of `text`.
fn value_after(text: &str, label: &str) -> f64 {
    let line = text
        .lines()
        .find(|l| l.trim_start().starts_with(label))
        .unwrap_or_else(|| panic!("no '{label}' in:\n{text}"));
    line.trim_start()[label.len()..]
        .split_whitespace()
        .next()
        .unwrap()
        .parse()
        .unwrap()
}

#[test]
fn aging_prints_the_hand_values() {
    let o = hevsweep(&["aging", "--c-rate", "1", "--temp-c", "25"]);
    assert_ok(&o);
    let text = stdout(&o);
    // B(1 C) = 31630 + (0.5/1.5)(21681 - 31630) = 28313.667; Ea = 31700 - 370.3 = 31329.7 J/mol;
    // Gamma = (20 / (B exp(-Ea / (8.314 x 298.15))))^(1/0.55) = 17824.93 Ah.
    let b = 31630.0 + (0.5 / 1.5) * (21681.0 - 31630.0);
    let gamma = (20.0 / (b * (-31329.7f64 / (8.314 * 298.15)).exp())).powf(1.0 / 0.55);
    assert!((gamma - 17825.0).abs() < 1.0, "{gamma}");
    assert!((value_after(&text, "B(c)") - b).abs() <= 0.05, "{text}");
    assert!(
        (value_after(&text, "Gamma (Ah to EOL)") - gamma).abs() <= 0.05,
        "{text}"
    );
    assert!(text.contains("severity sigma            1.0000"), "{text}");
    // Equivalent full cycles, both directions: 17824.93 / (2 x 2.3) = 3875.
    assert_eq!(
        value_after(&text, "equivalent full cycles"),
        3875.0,
        "{text}"
    );
    assert!(text.contains("both directions"), "{text}");
    // Counting the charge drawn only, one cycle moves the capacity once: 17824.93 / 2.3 = 7750.
    let o = hevsweep(&[
        "aging",
        "--c-rate",
        "1",
        "--temp-c",
        "25",
        "--throughput-directions",
        "1",
    ]);
    assert_ok(&o);
    let text = stdout(&o);
    assert_eq!(
        value_after(&text, "equivalent full cycles"),
        7750.0,
        "{text}"
    );
    assert!(text.contains("the charge drawn only"), "{text}");

    // Off nominal: 2 C at 45 °C against (1 C, 25 °C): sigma = Gamma(1, 298.15) / Gamma(2, 318.15).
    let o = hevsweep(&["aging", "--c-rate", "2", "--temp-c", "45"]);
    assert_ok(&o);
    let text = stdout(&o);
    let sigma = wang_gamma(1.0, 298.15, 20.0) / wang_gamma(2.0, 318.15, 20.0);
    assert!(sigma > 1.5, "{sigma}");
    assert!(
        (value_after(&text, "severity sigma") - sigma).abs() <= 5e-5,
        "{sigma} vs\n{text}"
    );
    assert!(
        (value_after(&text, "Gamma (Ah to EOL)") - wang_gamma(2.0, 318.15, 20.0)).abs() <= 0.05,
        "{text}"
    );
}

#[test]
fn aging_rejects_bad_flags() {
    // clap reads `--c-rate -1` as an unknown argument '-1' (its usage error names it);
    // `--c-rate=-1` reaches the range check.
    for (args, flag) in [
        (&["aging", "--c-rate", "-1", "--temp-c", "25"][..], "-1"),
        (&["aging", "--c-rate=-1", "--temp-c", "25"], "--c-rate"),
        (&["aging", "--c-rate", "nan", "--temp-c", "25"], "--c-rate"),
        (&["aging", "--c-rate", "0", "--temp-c", "25"], "--c-rate"),
        (&["aging", "--c-rate", "1", "--temp-c", "500"], "--temp-c"),
        (&["aging", "--c-rate", "one", "--temp-c", "25"], "--c-rate"),
    ] {
        let o = hevsweep(args);
        assert_fails_with(&o, &[flag]);
        assert!(
            stdout(&o).is_empty(),
            "{args:?} printed results: {}",
            stdout(&o)
        );
    }
}

/// Files under `dir` (recursively), for "nothing was left behind" checks.
fn files_under(dir: &Path) -> Vec<String> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            out.extend(files_under(&p));
        } else {
            out.push(p.display().to_string());
        }
    }
    out
}

#[test]
fn run_rejects_a_broken_design_naming_it() {
    let dir = tempdir();
    let design = dir.path().join("broken.toml");
    write(&design, "name = [\n");
    let out = dir.path().join("out");
    std::fs::create_dir(&out).unwrap();
    let o = hevsweep(&[
        "run",
        design.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_fails_with(&o, &[design.to_str().unwrap(), "TOML"]);
    assert!(files_under(&out).is_empty(), "{:?}", files_under(&out));
    // A design that does not exist.
    let missing = dir.path().join("missing.toml");
    let o = hevsweep(&[
        "run",
        missing.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_fails_with(&o, &[missing.to_str().unwrap()]);
    assert!(files_under(&out).is_empty());
}

#[test]
fn run_rejects_a_bad_cycle_naming_the_file_and_line() {
    let dir = tempdir();
    let cycle = dir.path().join("bad.csv");
    // Line 4 goes back in time.
    write(&cycle, "time_s,speed_kmh\n0,0\n2,10\n1,20\n");
    let out = dir.path().join("out");
    std::fs::create_dir(&out).unwrap();
    let o = hevsweep(&[
        "run",
        "designs/renegade_4xe.toml",
        "--cycle",
        cycle.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_fails_with(&o, &[cycle.to_str().unwrap(), "line 4", "time_s"]);
    assert!(files_under(&out).is_empty(), "{:?}", files_under(&out));
}

#[test]
fn run_rejects_an_unwritable_output_naming_it() {
    let dir = tempdir();
    let plain = dir.path().join("plain");
    write(&plain, "not a folder\n");
    let out = plain.join("sub");
    let o = hevsweep(&[
        "run",
        "designs/renegade_4xe.toml",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_fails_with(&o, &[out.to_str().unwrap()]);
    assert_eq!(std::fs::read_to_string(&plain).unwrap(), "not a folder\n");
    assert_eq!(files_under(dir.path()), vec![plain.display().to_string()]);

    // results.csv cannot be created (a folder of that name is in the way): the error names it and
    // no temporary file is left in the output folder.
    let out = dir.path().join("out");
    std::fs::create_dir_all(out.join("results.csv")).unwrap();
    let o = hevsweep(&[
        "run",
        "designs/renegade_4xe.toml",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_fails_with(&o, &[out.join("results.csv").to_str().unwrap()]);
    assert!(files_under(&out).is_empty(), "{:?}", files_under(&out));
}

/// `sweep` through the binary: two shards merged give the bytes of the unsharded run; the
/// outputs of issue 4 are all there and consistent (front rows are results rows; the summary
/// counts them); `run` on a design with a [sweep] runs the same study.
#[test]
fn sweep_shards_merge_and_run_through_the_cli() {
    let dir = tempdir();
    let p = |name: &str| dir.path().join(name).to_str().unwrap().to_string();
    let common = [
        "designs/pack_sizing_cs.toml",
        "--cycle",
        "cycles/hwfet.csv",
        "--limit",
        "150",
        "--backend",
        "cpu",
        "--quiet",
    ];
    let mut whole = vec!["sweep"];
    whole.extend(common);
    let whole_out = p("whole");
    whole.extend(["--out", &whole_out]);
    let o = hevsweep(&whole);
    assert_ok(&o);
    assert!(stdout(&o).contains("on the front"), "{}", stdout(&o));
    let mut shard_dirs = Vec::new();
    for k in 0..2 {
        let d = p(&format!("s{k}"));
        let shard = format!("{k}/2");
        let mut a = vec!["sweep"];
        a.extend(common);
        a.extend(["--shard", &shard, "--batch-size", "7", "--out", &d]);
        assert_ok(&hevsweep(&a));
        shard_dirs.push(d);
    }
    let merged = p("merged");
    let o = hevsweep(&["merge", &shard_dirs[0], &shard_dirs[1], "--out", &merged]);
    assert_ok(&o);
    for f in ["results.csv", "pareto.csv", "pareto.svg", "pareto.png"] {
        let a = std::fs::read(Path::new(&whole_out).join(f)).unwrap();
        let b = std::fs::read(Path::new(&merged).join(f)).unwrap();
        assert!(a == b, "{f}: merged differs from the unsharded run");
    }
    let (h, rows) = read_csv(&Path::new(&whole_out).join("results.csv"));
    let (ph, front) = read_csv(&Path::new(&whole_out).join("pareto.csv"));
    assert_eq!(h, ph);
    assert!(!front.is_empty());
    for r in &front {
        assert!(
            rows.contains(r),
            "front row {:?} is not a results row",
            r[0]
        );
        assert_eq!(r[col(&h, "unmet_steps")], "0");
    }
    // One column per swept parameter of pack_sizing.toml.
    for axis in ["n_series", "n_parallel", "rear_final_drive", "s"] {
        col(&h, axis);
    }
    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(Path::new(&whole_out).join("summary.json")).unwrap(),
    )
    .unwrap();
    // --limit 150 counts the variants that run: the prefix enumerated holds 150 that pass the
    // constraints, and the ones dropped among them.
    let dropped = summary["counts"]["dropped_by_constraint"].as_u64().unwrap();
    assert!(dropped > 0);
    assert_eq!(
        summary["counts"]["enumerated"].as_u64().unwrap(),
        150 + dropped
    );
    assert_eq!(rows.len(), 150);
    assert_eq!(
        summary["counts"]["run"].as_u64().unwrap() as usize,
        rows.len()
    );
    assert_eq!(
        summary["counts"]["on_front"].as_u64().unwrap() as usize,
        front.len()
    );
    assert_eq!(summary["backend"], "cpu");

    // `run` on the same design with the same cycle writes the same results.
    let via_run = p("via_run");
    let o = hevsweep(&[
        "run",
        "designs/pack_sizing_cs.toml",
        "--cycle",
        "cycles/hwfet.csv",
        "--limit",
        "150",
        "--backend",
        "cpu",
        "--out",
        &via_run,
    ]);
    assert_ok(&o);
    let (rh, rrows) = read_csv(&Path::new(&via_run).join("results.csv"));
    assert_eq!(rh, h);
    assert_eq!(rrows, rows, "run on a [sweep] design is the sweep");
}

/// Bad sweep flags fail with a message and write nothing.
#[test]
fn sweep_rejects_bad_flags_without_output() {
    let dir = tempdir();
    for (flag, value, words) in [
        ("--shard", "2/2", &["--shard 2/2", "below the count"][..]),
        ("--shard", "a/b", &["--shard a/b"][..]),
        ("--objectives", "fuel_g:sideways", &["--objectives"][..]),
        ("--limit", "0", &["--limit"][..]),
        ("--batch-size", "0", &["batch size"][..]),
    ] {
        let out = dir.path().join(format!("o{}", flag.len() + value.len()));
        let o = hevsweep(&[
            "sweep",
            "designs/pack_sizing_cs.toml",
            "--backend",
            "cpu",
            flag,
            value,
            "--out",
            out.to_str().unwrap(),
        ]);
        assert_fails_with(&o, words);
        assert!(
            !out.join("results.csv").exists() && !out.join("pareto.csv").exists(),
            "{flag} {value}: output written"
        );
    }
}

/// `bench --json` on the CPU path: one line per case with the keys of issue 5, and figures that
/// agree with each other and with a hand count of the candidates (1 at standstill, n_split
/// braking, 1 + 6 gears x n_split in traction).
#[test]
fn bench_json_lines_count_the_work() {
    let o = hevsweep(&[
        "bench",
        "designs/renegade_4xe.toml",
        "--cycle",
        "cycles/hwfet.csv",
        "--variants",
        "3,5",
        "--n-split",
        "5",
        "--runs",
        "2",
        "--no-gpu",
        "--json",
    ]);
    assert_ok(&o);
    let d = base_design();
    let c = Cycle::load(&root().join("cycles/hwfet.csv")).unwrap();
    let mut pt = d.powertrain.clone();
    pt = pt.clone().with_n_split(5).unwrap();
    let [stand, traction, braking] = hevsweep::bench::step_kinds(&pt, &d.base, &c);
    assert_eq!(stand + traction + braking, c.steps());
    let hand = (stand + traction * (1 + 6 * 5) + braking * 5) as f64 / c.steps() as f64;
    let lines: Vec<serde_json::Value> = stdout(&o)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}")))
        .collect();
    assert_eq!(lines.len(), 2);
    for (v, n) in lines.iter().zip([3, 5]) {
        for key in [
            "backend",
            "adapter",
            "variants",
            "steps",
            "candidates_per_step",
            "wall_s",
            "setup_s",
            "variant_cycles_per_s",
            "candidate_evals_per_s",
        ] {
            assert!(v.get(key).is_some(), "no {key} in {v}");
        }
        assert_eq!(v["backend"], "cpu");
        assert_eq!(v["variants"], n);
        assert_eq!(v["steps"], c.steps());
        let cand = v["candidates_per_step"].as_f64().unwrap();
        assert!((cand - hand).abs() < 1e-12, "{cand} vs {hand}");
        let wall = v["wall_s"].as_f64().unwrap();
        let runs: Vec<f64> = v["wall_s_runs"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        assert_eq!(runs.len(), 2);
        assert!(
            (wall - 0.5 * (runs[0] + runs[1])).abs() < 1e-12,
            "median of two"
        );
        let vc = v["variant_cycles_per_s"].as_f64().unwrap();
        assert!((vc * wall - n as f64).abs() < 1e-9 * n as f64);
        let ce = v["candidate_evals_per_s"].as_f64().unwrap();
        assert!((ce - vc * cand * c.steps() as f64).abs() < 1e-9 * ce);
    }
    let o = hevsweep(&["bench", "--runs", "0", "--no-gpu"]);
    assert_fails_with(&o, &["--runs"]);
    let o = hevsweep(&["bench", "--n-split", "1", "--no-gpu"]);
    assert_fails_with(&o, &["--n-split"]);
}

/// `bench --procedure wltp --json`: a procedure row per case, its rates consistent with its
/// cycles driven, and the flag's value checked.
#[test]
fn bench_procedure_rows() {
    let o = hevsweep(&[
        "bench",
        "--procedure",
        "wltp",
        "--variants",
        "2",
        "--runs",
        "1",
        "--no-gpu",
        "--json",
    ]);
    assert_ok(&o);
    let v: serde_json::Value = serde_json::from_str(stdout(&o).trim()).unwrap();
    assert_eq!(v["procedure"], "wltp");
    assert_eq!(v["variants"], 2);
    let wall = v["wall_s"].as_f64().unwrap();
    let cyc = v["cycles_per_variant"].as_f64().unwrap();
    // Two bracket runs of the calibration and at least two CD cycles (the confirmation one).
    assert!(cyc >= 4.0, "{cyc} cycles per variant");
    let vc = v["variant_cycles_per_s"].as_f64().unwrap();
    assert!((vc * wall - 2.0 * cyc).abs() < 1e-6 * vc * wall, "{v}");
    let pps = v["procedures_per_s"].as_f64().unwrap();
    assert!((pps * wall - 2.0).abs() < 1e-9, "{v}");
    let o = hevsweep(&["bench", "--procedure", "weekly", "--no-gpu"]);
    assert_fails_with(&o, &["--procedure"]);
}

#[test]
fn uf_prints_the_utility_factor() {
    let o = hevsweep(&["uf", "--km", "50", "--json"]);
    assert_ok(&o);
    let v: serde_json::Value = serde_json::from_str(stdout(&o).trim()).unwrap();
    assert_eq!(v["km"], 50.0);
    assert_eq!(v["dn_km"], 800.0);
    assert!((v["uf"].as_f64().unwrap() - 0.7545898267421769).abs() < 1e-12);
    let o = hevsweep(&["uf", "--km", "50", "--dn-km", "2200"]);
    assert_ok(&o);
    assert!(stdout(&o).contains("0.434767"), "{}", stdout(&o));
    let o = hevsweep(&["uf", "--km", "-3"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("--km"), "{}", stderr(&o));
}

#[test]
fn run_with_the_wltp_procedure_writes_its_columns() {
    let dir = std::env::temp_dir().join(format!("hevsweep_cli_wltp_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let o = hevsweep(&[
        "run",
        "designs/renegade_4xe.toml",
        "--procedure",
        "wltp",
        "--backend",
        "cpu",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert_ok(&o);
    let (h, rows) = read_csv(&dir.join("results.csv"));
    let get = |k: &str| -> f64 { rows[0][col(&h, k)].parse().unwrap() };
    for k in [
        "aer_km",
        "eaer_km",
        "r_cdc_km",
        "n_cd_cycles",
        "uf_cd",
        "fc_cs_l_per_100km",
        "co2_cs_g_per_km",
        "fc_weighted_l_per_100km",
        "co2_weighted_g_per_km",
        "ec_weighted_kwh_per_100km",
        "years_to_eol",
    ] {
        assert!(get(k).is_finite() && get(k) > 0.0, "{k} = {}", get(k));
    }
    assert_eq!(get("n_cd_cycles"), 2.0);
    // The CS row's SoC starts at the CS level, and weighting lowers the fuel.
    assert_eq!(get("soc_initial"), 0.25);
    assert!(get("fc_weighted_l_per_100km") < get("fc_cs_l_per_100km"));
    // The d_n flag changes the weights: a larger d_n gives each km less weight.
    let o = hevsweep(&[
        "run",
        "designs/renegade_4xe.toml",
        "--procedure",
        "wltp",
        "--dn-km",
        "2200",
        "--backend",
        "cpu",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert_ok(&o);
    let (h2, rows2) = read_csv(&dir.join("results.csv"));
    let uf_2200: f64 = rows2[0][col(&h2, "uf_cd")].parse().unwrap();
    // UF(46.53 km) with d_n 800 and 2200 (hand-computed as in tests/procedure.rs).
    assert!((get("uf_cd") - 0.7341015014396117).abs() < 1e-9);
    assert!(uf_2200 < get("uf_cd") - 0.2, "{uf_2200}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `--controller dp` on run and trace (CPU path): charge-sustaining rows whose fuel matches the
/// library's DP, a trace of one row per step; the combinations it cannot serve are refused
/// (tests/gpu.rs `cli_dp_on_the_gpu` runs it on the GPU path).
#[test]
fn controller_dp_on_run_and_trace() {
    let dir = tempdir();
    // The first 120 s of WLTC class 3b.
    let text = std::fs::read_to_string(root().join("cycles/wltc_class3b.csv")).unwrap();
    let cut: String = text.lines().take(122).map(|l| format!("{l}\n")).collect();
    let cyc = dir.path().join("cut.csv");
    write(&cyc, &cut);
    let cyc_s = cyc.to_str().unwrap();
    let out = dir.path().join("dp");
    let args = [
        "--controller",
        "dp",
        "--soc-points",
        "201",
        "--soc-grid",
        "0.45,0.55",
    ];
    let mut run = vec!["run", "designs/renegade_4xe.toml", "--cycle", cyc_s];
    run.extend(args);
    run.extend(["--out", out.to_str().unwrap()]);
    let o = hevsweep(&run);
    assert_ok(&o);
    let (h, rows) = read_csv(&out.join("results.csv"));
    assert_eq!(rows.len(), 1);
    let d = base_design();
    let c = Cycle::load(&cyc).unwrap();
    let opts = hevsweep::config::DpOptions {
        soc_points: 201,
        soc_range: Some((0.45, 0.55)),
        soc_target: None,
    };
    let end = hevsweep::dp::run_variant(
        &d.powertrain,
        &d.base,
        &c.step_inputs(),
        c.distance_m(),
        &opts,
    );
    let fuel: f64 = rows[0][col(&h, "fuel_g")].parse().unwrap();
    assert!(
        (fuel - end.acc.fuel_g).abs() <= 1e-9 * fuel.max(1.0),
        "{fuel} vs {}",
        end.acc.fuel_g
    );
    let dsoc: f64 = rows[0][col(&h, "delta_soc")].parse().unwrap();
    assert!(dsoc >= -5e-4, "charge-sustaining within the grid: {dsoc}");
    // Under the lumped thermal model the loop's draw, which the backward pass does not see
    // (docs/MODEL.md "Dynamic programming"), may leave it short by at most that energy in SoC.
    let pack_kwh: f64 = rows[0][col(&h, "pack_kwh")].parse().unwrap();
    let mut warm = d.base;
    warm.thermal_lumped = 1.0;
    let e = hevsweep::dp::run_variant(
        &d.powertrain,
        &warm,
        &c.step_inputs(),
        c.distance_m(),
        &opts,
    );
    let loop_kwh = e.acc.loop_j / 3.6e6;
    assert!(loop_kwh > 0.0, "the pack starts below the loop's band");
    let short = e.state.soc - warm.soc_initial;
    assert!(
        short >= -5e-4 - loop_kwh / pack_kwh,
        "charge-sustaining but for the loop: {short}, loop {loop_kwh} kWh"
    );

    let tr = dir.path().join("trace.csv");
    let mut trace = vec!["trace", "designs/renegade_4xe.toml", "--cycle", cyc_s];
    trace.extend(args);
    trace.extend(["--out", tr.to_str().unwrap()]);
    let o = hevsweep(&trace);
    assert_ok(&o);
    let (_, trows) = read_csv(&tr);
    assert_eq!(trows.len(), c.steps());

    for (extra, word) in [
        (vec!["--procedure", "wltp"], "charge-sustaining only"),
        (vec!["--soc-points", "2"], "--soc-points"),
        (vec!["--soc-grid", "0.6,0.4"], "--soc-grid"),
    ] {
        let mut a = run.clone();
        a.extend(extra);
        assert_fails_with(&hevsweep(&a), &[word]);
    }
    let o = hevsweep(&[
        "validate",
        "designs/renegade_4xe.toml",
        "--controller",
        "both",
    ]);
    assert_fails_with(&o, &["--controller both compares the two in a study"]);
}

// ---------------------------------------------------------------------------------------------
// Output folders held, interrupted and reused; inputs that make no physical sense
// ---------------------------------------------------------------------------------------------

/// The arguments of a sweep of 3000 variants of the single-cycle study into `out`.
fn long_sweep(out: &Path) -> Vec<String> {
    [
        "sweep",
        "designs/pack_sizing_cs.toml",
        "--backend",
        "cpu",
        "--limit",
        "3000",
        "--batch-size",
        "4",
        "--out",
        out.to_str().unwrap(),
    ]
    .map(str::to_string)
    .to_vec()
}

/// [`long_sweep`] started in the background, its output piped.
fn spawn_sweep(out: &Path, extra: &[&str]) -> std::process::Child {
    Command::new(BIN)
        .args(long_sweep(out))
        .args(extra)
        .current_dir(root())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("spawn hevsweep")
}

/// Waits until the run has recorded a batch.
fn wait_for_progress(out: &Path, child: &mut std::process::Child) {
    let t0 = std::time::Instant::now();
    let recorded = || {
        std::fs::read_to_string(out.join("progress.json"))
            .ok()
            .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
            .and_then(|v| v["batches_done"].as_u64())
            .is_some_and(|n| n >= 1)
    };
    while !recorded() {
        if let Ok(Some(s)) = child.try_wait() {
            panic!("the sweep ended ({s}) before recording a batch");
        }
        assert!(t0.elapsed().as_secs() < 120, "no progress.json after 120 s");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}

/// Two processes on one --out: the second refuses at once, naming the holder, and touches
/// nothing; SIGINT says how to resume, and that command finishes the run.
#[test]
fn a_held_folder_is_refused_and_sigint_says_how_to_resume() {
    let dir = tempdir();
    let out = dir.path().join("run");
    let mut first = spawn_sweep(&out, &["--quiet"]);
    wait_for_progress(&out, &mut first);
    let o = hevsweep(&[
        "sweep",
        "designs/pack_sizing.toml",
        "--backend",
        "cpu",
        "--limit",
        "5",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_fails_with(&o, &["in use", &format!("pid {}", first.id())]);
    assert!(!out.join("results.csv").exists());

    // SAFETY: sends SIGINT to the child this test started.
    unsafe {
        libc::kill(first.id() as i32, libc::SIGINT);
    }
    let done = first.wait_with_output().unwrap();
    let err = stderr(&done);
    assert_eq!(done.status.code(), Some(130), "{err}");
    assert!(err.contains("interrupted"), "{err}");
    let line = err
        .lines()
        .find(|l| l.contains("--resume"))
        .unwrap_or_else(|| panic!("no resume command in: {err}"));
    assert!(line.contains("sweep designs/pack_sizing_cs.toml"), "{line}");
    assert!(
        out.join("progress.json").exists(),
        "the finished batches are kept"
    );

    // The command it gives (with a smaller limit it would be another study: keep it).
    let args: Vec<&str> = line.split_whitespace().skip(1).collect();
    let o = hevsweep(&args);
    assert_ok(&o);
    assert!(out.join("results.csv").exists());
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert!(summary["timings"]["resumed_batches"].as_u64().unwrap() >= 1);
    assert!(!out.join(".hevsweep.lock").exists());

    // Again on the finished folder: refused without --force.
    let mut again = long_sweep(&out);
    again.push("--quiet".into());
    let o = hevsweep(&again.iter().map(String::as_str).collect::<Vec<_>>());
    assert_fails_with(&o, &["finished", "--force"]);
}

/// `run` on a study design takes `sweep`'s flags; on a design without a [sweep] the study-only
/// ones are refused. Progress lines appear when stderr is not a terminal, unless --quiet.
#[test]
fn run_takes_the_sweep_flags_and_prints_progress_lines_off_a_terminal() {
    let dir = tempdir();
    let out = dir.path().join("o");
    let o = Command::new(BIN)
        .args([
            "run",
            "designs/pack_sizing_cs.toml",
            "--cycle",
            "cycles/hwfet.csv",
            "--backend",
            "cpu",
            "--limit",
            "30",
            "--batch-size",
            "5",
            "--objectives",
            "fuel_g:min,cycles_to_eol:max",
            "--out",
            out.to_str().unwrap(),
        ])
        .env("HEVSWEEP_PROGRESS_S", "0")
        .current_dir(root())
        .output()
        .unwrap();
    assert_ok(&o);
    let err = stderr(&o);
    let lines: Vec<&str> = err.lines().filter(|l| l.starts_with("simulate:")).collect();
    assert!(lines.len() >= 2, "progress lines, start and end: {err}");
    assert!(lines.last().unwrap().contains("/"), "{err}");
    assert!(out.join("summary.json").exists());

    let out2 = dir.path().join("q");
    let o = hevsweep(&[
        "run",
        "designs/pack_sizing_cs.toml",
        "--cycle",
        "cycles/hwfet.csv",
        "--backend",
        "cpu",
        "--limit",
        "10",
        "--quiet",
        "--out",
        out2.to_str().unwrap(),
    ]);
    assert_ok(&o);
    assert!(!stderr(&o).contains("simulate:"), "{}", stderr(&o));

    let o = hevsweep(&[
        "run",
        "designs/renegade_4xe.toml",
        "--shard",
        "0/2",
        "--out",
        dir.path().join("r").to_str().unwrap(),
    ]);
    assert_fails_with(&o, &["--shard", "[sweep]"]);
}

#[test]
fn gen_maps_refuses_to_overwrite_without_force() {
    let dir = tempdir();
    let out = dir.path().join("maps");
    assert_ok(&hevsweep(&["gen-maps", "--out", out.to_str().unwrap()]));
    let f = out.join("engine_fuel_gps.csv");
    std::fs::write(&f, b"mine").unwrap();
    let o = hevsweep(&["gen-maps", "--out", out.to_str().unwrap()]);
    assert_fails_with(&o, &["--force", "engine_fuel_gps.csv"]);
    assert_eq!(std::fs::read(&f).unwrap(), b"mine");
    assert_ok(&hevsweep(&[
        "gen-maps",
        "--out",
        out.to_str().unwrap(),
        "--force",
    ]));
    assert_ne!(std::fs::read(&f).unwrap(), b"mine");
}

#[test]
fn aging_takes_negative_temperatures_and_warns_outside_the_fit() {
    let o = hevsweep(&["aging", "--c-rate", "1", "--temp-c", "-20"]);
    assert_ok(&o);
    assert!(stdout(&o).contains("-20 °C"), "{}", stdout(&o));
    assert!(
        stderr(&o).contains("warning: --temp-c -20"),
        "{}",
        stderr(&o)
    );
    let o = hevsweep(&["aging", "--c-rate", "20", "--temp-c", "25"]);
    assert_ok(&o);
    assert!(
        stderr(&o).contains("warning: --c-rate 20"),
        "{}",
        stderr(&o)
    );
    let o = hevsweep(&["aging", "--c-rate", "1", "--temp-c", "25"]);
    assert_ok(&o);
    assert!(!stderr(&o).contains("warning"), "{}", stderr(&o));
}

/// Cycles the model runs but should flag: steps of 10 s and 1e-9 s, and no distance at all
/// (then the per-km columns are NaN, not 0). A 1 kg glider is flagged too.
#[test]
fn doubtful_cycles_and_masses_are_flagged_and_undefined_figures_are_nan() {
    let dir = tempdir();
    let coarse = dir.path().join("coarse.csv");
    write(&coarse, "time_s,speed_kmh\n0,0\n10,20\n20,30\n30,0\n");
    let fine = dir.path().join("fine.csv");
    write(&fine, "time_s,speed_kmh\n0,0\n1,10\n1.000000001,10\n2,0\n");
    let idle = dir.path().join("idle.csv");
    let mut text = String::from("time_s,speed_kmh\n");
    for t in 0..=3600 {
        text.push_str(&format!("{t},0\n"));
    }
    write(&idle, &text);
    let design = dir.path().join("light.toml");
    write(
        &design,
        &format!(
            "base = \"{}\"\n[vehicle]\nmro_less_pack_kg = 1.0\n",
            base_design_path().display()
        ),
    );
    for (cycle, words) in [
        (&coarse, &["a time step of 10 s", "aging"][..]),
        (&fine, &["a time step of 1.00e-9 s"][..]),
        (&idle, &["no distance", "NaN"][..]),
    ] {
        let out = dir.path().join(cycle.file_stem().unwrap());
        let o = hevsweep(&[
            "run",
            design.to_str().unwrap(),
            "--cycle",
            cycle.to_str().unwrap(),
            "--backend",
            "cpu",
            "--out",
            out.to_str().unwrap(),
        ]);
        assert_ok(&o);
        let err = stderr(&o);
        assert!(
            err.contains(&format!("warning: {}", cycle.display())),
            "the file is named: {err}"
        );
        for w in words {
            assert!(err.contains(w), "no '{w}' in: {err}");
        }
        assert!(
            err.contains("vehicle.mro_less_pack_kg = 1"),
            "the 1 kg glider is flagged: {err}"
        );
    }
    let (h, rows) = read_csv(&dir.path().join("idle").join("results.csv"));
    for c in ["fuel_l_per_100km", "elec_kwh_per_100km", "km_to_eol"] {
        assert_eq!(rows[0][col(&h, c)], "NaN", "{c}");
    }
    assert!(rows[0][col(&h, "elec_kwh")].parse::<f64>().unwrap() > 0.0);
}

/// Files that are not what they should be: refused with a message that names them and never
/// echoes their content; a device is cut at the size cap.
#[test]
fn foreign_and_endless_inputs_are_refused_without_their_content() {
    let o = hevsweep(&["run", "cycles/udds.csv", "--out", "/nonexistent/never"]);
    assert_fails_with(&o, &["cycles/udds.csv", "not valid TOML"]);
    assert!(!stderr(&o).contains("speed"), "{}", stderr(&o));
    let o = hevsweep(&[
        "run",
        "designs/renegade_4xe.toml",
        "--cycle",
        "designs/renegade_4xe.toml",
        "--backend",
        "cpu",
        "--out",
        "/nonexistent/never",
    ]);
    assert_fails_with(&o, &["designs/renegade_4xe.toml", "unknown column"]);
    assert!(!stderr(&o).contains("renegade_4xe\""), "{}", stderr(&o));
    for (args, what) in [
        (vec!["run", "/dev/zero"], "/dev/zero"),
        (
            vec!["run", "designs/renegade_4xe.toml", "--cycle", "/dev/zero"],
            "/dev/zero",
        ),
    ] {
        let mut a = args.clone();
        a.extend(["--backend", "cpu", "--out", "/nonexistent/never"]);
        let o = hevsweep(&a);
        assert_fails_with(&o, &[what, "limit"]);
    }
}

/// A Slurm task's CPU allocation sizes the CPU path's thread pool.
#[test]
fn slurm_cpus_per_task_sizes_the_thread_pool() {
    let dir = tempdir();
    let o = Command::new(BIN)
        .args([
            "sweep",
            "designs/pack_sizing_cs.toml",
            "--cycle",
            "cycles/hwfet.csv",
            "--limit",
            "5",
            "--quiet",
            "--backend",
            "cpu",
            "--out",
            dir.path().join("o").to_str().unwrap(),
        ])
        .env("SLURM_CPUS_PER_TASK", "1")
        .env_remove("RAYON_NUM_THREADS")
        .current_dir(root())
        .output()
        .unwrap();
    assert_ok(&o);
    assert!(
        stdout(&o).contains("f64 reference path, 1 threads"),
        "{}",
        stdout(&o)
    );
}

/// `cell --json` as (soc, voltage_v, ah, stop_reason).
fn cell_run(args: &[&str]) -> (Vec<f64>, Vec<f64>, Vec<f64>, String) {
    let mut a = vec!["cell", "designs/renegade_4xe.toml", "--json"];
    a.extend_from_slice(args);
    let o = hevsweep(&a);
    assert_ok(&o);
    let v: serde_json::Value = serde_json::from_str(stdout(&o).trim()).unwrap();
    let arr = |k: &str| -> Vec<f64> {
        v[k].as_array()
            .unwrap_or_else(|| panic!("no array {k}"))
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect()
    };
    (
        arr("soc"),
        arr("voltage_v"),
        arr("ah"),
        v["stop_reason"].as_str().unwrap().to_string(),
    )
}

#[test]
fn cell_discharge_steps_by_hand_to_the_cut_off() {
    let d = base_design();
    let cell = &d.powertrain.cell();
    assert!(cell.has_dynamics());
    let (soc, u, ah, stop) = cell_run(&["--c-rate", "1"]);
    assert!(soc.len() == u.len() && u.len() == ah.len() && soc.len() > 3000);
    // The shipped cell's values (constant over SoC), at the design's 25 °C (factor 1, 4.31).
    let dy = cell.dynamics_at(0.5, 1.0);
    let tau = cell.rc_tau_s().y()[0];
    let gamma = cell.hyst_rate_per_ah().y()[0];
    assert_eq!(dy.r_scale, 1.0);
    // 1 C of 2.3 Ah for 1 s moves 2.3 / 3600 Ah, SoC 1 / 3600, from 0.95 down (4.25).
    for k in 0..soc.len() {
        assert!(
            (soc[k] - (0.95 - k as f64 / 3600.0)).abs() < 1e-9,
            "step {k}"
        );
        assert!((ah[k] - 2.3 * k as f64 / 3600.0).abs() < 1e-9, "step {k}");
        // Terminal voltage (4.29) by hand: from rest at constant 2.3 A, after t = k s the RC
        // branch holds R1 I (1 - e^(-t/tau)) (4.27) and h = -(1 - e^(-gamma I t / 3600)) (4.28,
        // from 0 towards -1); U = OCV + M h - v_rc - R0 I.
        let t = k as f64;
        let v_rc = dy.r1_ohm * 2.3 * (1.0 - (-t / tau).exp());
        let h = -(1.0 - (-gamma * 2.3 * t / 3600.0).exp());
        let m = lerp(cell.hyst_v().x(), cell.hyst_v().y(), soc[k]);
        let hand = lerp(cell.ocv_v().x(), cell.ocv_v().y(), soc[k]) + m * h
            - v_rc
            - hand_cell_drop(cell, soc[k], 2.3, false);
        assert!((u[k] - hand).abs() < 1e-9, "step {k}: {} vs {hand}", u[k]);
        assert!(u[k] >= 2.0 && u[k] <= 3.6);
    }
    // It ends at the 2.0 V cut-off (the voltage of the next step is below it), near empty.
    assert_eq!(stop, "voltage_limit");
    let last = *soc.last().unwrap() - 1.0 / 3600.0;
    assert!(last < 0.02, "{last}");
    // The text form says the same.
    let o = hevsweep(&["cell", "designs/renegade_4xe.toml", "--c-rate", "1"]);
    assert_ok(&o);
    assert!(
        stdout(&o).contains(&format!("stopped: voltage_limit after {} steps", soc.len())),
        "{}",
        stdout(&o)
    );
}

/// The SoC at which a measured CC-CV charge reached 3.6 V: the end of its CC phase (step 2), the
/// SoC counted back from full at the end of the CV phase over the tested cells' 2.4799 Ah (the
/// fit's capacity from these charges, src/cellfit.rs).
fn measured_soc_at_charge_limit(file: &str) -> f64 {
    let text = std::fs::read_to_string(root().join("designs/maps/measured").join(file)).unwrap();
    let mut r = csv::Reader::from_reader(text.as_bytes());
    let (mut cc_end, mut last) = (0.0, 0.0);
    for row in r.records() {
        let row = row.unwrap();
        let chg: f64 = row[4].parse().unwrap();
        if &row[1] == "2" {
            cc_end = chg;
        }
        last = chg;
    }
    1.0 - (last - cc_end) / 2.4799
}

#[test]
fn cell_charge_reaches_the_limit_near_where_the_measured_cells_did() {
    // The 2.5 and 5 A CC-CV charges of the tested cells, at equal C-rate here, from rest at SoC
    // 0.05. The measured cells reached 3.6 V at SoC 0.964 and 0.945; the model's cell, its R0
    // and R1 constant over SoC (without the rise of the resistance near full), later, within
    // 0.05. (At 4 C, 10 A, the model reaches 3.6 V far too early, at SoC 0.26 against 0.89: R1
    // does not fall with the current as the cell's steady resistance does; docs/VALIDATION.md.)
    for (file, amps) in [
        ("a123_m1b_cccv_1c_25c.csv", 2.5),
        ("a123_m1b_cccv_2c_25c.csv", 5.0),
    ] {
        let c_rate = amps / 2.4799;
        let (soc, u, _, stop) = cell_run(&["--c-rate", &c_rate.to_string(), "--charge"]);
        assert!((soc[0] - 0.05).abs() < 1e-12);
        assert!(soc.windows(2).all(|w| w[1] > w[0]) && u.iter().all(|&v| v <= 3.6));
        assert_eq!(stop, "voltage_limit", "{file}");
        let measured = measured_soc_at_charge_limit(file);
        let model = *soc.last().unwrap();
        assert!(
            model > measured && model - measured < 0.05,
            "{file}: 3.6 V at SoC {model} in the model, {measured} measured"
        );
    }
}

#[test]
fn cell_rejects_bad_arguments() {
    let o = hevsweep(&["cell", "designs/renegade_4xe.toml", "--c-rate", "0"]);
    assert_fails_with(&o, &["--c-rate"]);
    let o = hevsweep(&["cell", "designs/no_such.toml", "--c-rate", "1"]);
    assert_fails_with(&o, &["no_such.toml"]);
    // A tiny current from 0.05 ends at the top of the SoC range or the charge limit, never past 1.
    let (soc, _, _, stop) = cell_run(&["--c-rate", "20", "--charge"]);
    assert_eq!(stop, "voltage_limit");
    assert!(soc.len() < 600 && soc.iter().all(|&s| s <= 1.0));
}

/// The base design with its cell table replaced by `table` (CSV text), in a temporary folder:
/// (the folder, the design's path).
fn design_with_cell_table(table: &str) -> (tempfile::TempDir, std::path::PathBuf) {
    let dir = tempdir();
    let root = root();
    let text = std::fs::read_to_string(root.join("designs/renegade_4xe.toml")).unwrap();
    let maps = format!("\"{}/", root.join("designs/maps").display());
    let cycles = format!("\"{}/", root.join("cycles").display());
    let text = text
        .replace("\"maps/cell_anr26650m1.csv\"", "\"cell.csv\"")
        .replace("\"maps/", &maps)
        .replace("\"../cycles/", &cycles)
        .replace(
            "\"climate/",
            &format!("\"{}/", root.join("designs/climate").display()),
        );
    std::fs::write(dir.path().join("cell.csv"), table).unwrap();
    let design = dir.path().join("design.toml");
    std::fs::write(&design, text).unwrap();
    (dir, design)
}

/// `cell --profile` with a hand-made table and profile: OCV 3.2 + 0.2 SoC, R0 10 mOhm,
/// R1 20 mOhm with tau 10 s, M 10 mV, gamma 360 / Ah, and 10 s of 2.3 A discharge, 10 s of
/// 2.3 A charge (the file's sign: positive charges) from SoC 0.5 at rest.
#[test]
fn cell_profile_steps_by_hand() {
    let (dir, design) = design_with_cell_table(
        "soc,ocv_v,r_charge_ohm,r_discharge_ohm,rc_r_ohm,rc_tau_s,hyst_v,hyst_rate_per_ah\n\
         0,3.2,0.01,0.01,0.02,10,0.01,360\n1,3.4,0.01,0.01,0.02,10,0.01,360\n",
    );
    let profile = dir.path().join("profile.csv");
    std::fs::write(&profile, "time_s,current_a\n0,-2.3\n10,2.3\n20,0\n").unwrap();
    let (d, p) = (design.to_str().unwrap(), profile.to_str().unwrap());
    let o = hevsweep(&["cell", d, "--profile", p, "--json"]);
    assert_ok(&o);
    let v: serde_json::Value = serde_json::from_str(stdout(&o).trim()).unwrap();
    let arr = |k: &str| -> Vec<f64> {
        v[k].as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect()
    };
    let (t, u, soc) = (arr("time_s"), arr("voltage_v"), arr("soc"));
    assert_eq!(v["stop_reason"], "end");
    assert_eq!(t, [0.0, 10.0, 20.0]);
    // Row 0, at rest under 2.3 A: 3.3 - 0.01 x 2.3 = 3.277 V. Over the first 10 s
    // (dt / tau = 1, gamma |I| dt / 3600 = 2.3): v_rc = 0.046 (1 - e^-1) = 29.078 mV,
    // h = -(1 - e^-2.3) = -0.899741, SoC = 0.5 - 1/360.
    let (e1, e23) = ((-1.0f64).exp(), (-2.3f64).exp());
    let (v1, h1, s1) = (0.046 * (1.0 - e1), -(1.0 - e23), 0.5 - 1.0 / 360.0);
    // Row 1 under -2.3 A: 3.2 + 0.2 SoC + 0.01 h - v_rc + 0.023 = 3.284369 V. Then
    // v_rc = e^-1 v_rc - 0.046 (1 - e^-1) = -18.381 mV, h = e^-2.3 h + (1 - e^-2.3) = 0.809534.
    let u1 = 3.2 + 0.2 * s1 + 0.01 * h1 - v1 + 0.023;
    let (v2, h2) = (e1 * v1 - 0.046 * (1.0 - e1), e23 * h1 + (1.0 - e23));
    // Row 2, the last: at its time under the previous row's current: 3.349476 V.
    let u2 = 3.3 + 0.01 * h2 - v2 + 0.023;
    for (got, hand, rounded) in [
        (u[0], 3.277, 3.277),
        (u[1], u1, 3.284369),
        (u[2], u2, 3.349476),
    ] {
        assert!(
            (got - hand).abs() < 1e-12 && (got - rounded).abs() < 1e-6,
            "{got} vs {hand}"
        );
    }
    assert!((soc[0] - 0.5).abs() < 1e-15 && (soc[1] - s1).abs() < 1e-15);
    assert!((soc[2] - 0.5).abs() < 1e-12);
    // --soc-initial moves the start; the text form prints the rows and the reason.
    let o = hevsweep(&["cell", d, "--profile", p, "--soc-initial", "0.25"]);
    assert_ok(&o);
    let text = stdout(&o);
    assert!(
        text.contains("0.2500") && text.contains("stopped: end after 3 rows"),
        "{text}"
    );
    // A profile that charges past the 3.6 V window stops there: 100 A of charge at rest reads
    // 3.3 + 1 V on its first row.
    std::fs::write(&profile, "time_s,current_a\n0,100\n1,0\n").unwrap();
    let o = hevsweep(&["cell", d, "--profile", p, "--json"]);
    assert_ok(&o);
    let v: serde_json::Value = serde_json::from_str(stdout(&o).trim()).unwrap();
    assert_eq!(v["stop_reason"], "voltage_limit");
    assert_eq!(v["time_s"].as_array().unwrap().len(), 0);
    // Discharging 2.3 A for 1800 s from SoC 0.4 would pass 0: it stops before.
    std::fs::write(&profile, "time_s,current_a\n0,-2.3\n1800,0\n").unwrap();
    let o = hevsweep(&["cell", d, "--profile", p, "--soc-initial", "0.4", "--json"]);
    assert_ok(&o);
    let v: serde_json::Value = serde_json::from_str(stdout(&o).trim()).unwrap();
    assert_eq!(v["stop_reason"], "soc_end");
}

/// `cell --profile` at the profile's own temperature (its `temp_c` column, docs/MODEL.md
/// (4.31)): with E_a / R = 3000 K, at 0 °C R0 x f = 2.511618, so the first row under 2.3 A of
/// discharge at rest reads 3.3 - 2.511618 x 0.01 x 2.3 = 3.242233 V; without the column the
/// design's 25 °C, where f = 1: 3.277 V.
#[test]
fn cell_profile_runs_at_the_profiles_temperature() {
    let (dir, design) = design_with_cell_table(
        "soc,ocv_v,r_charge_ohm,r_discharge_ohm,rc_r_ohm,rc_tau_s,hyst_v,hyst_rate_per_ah,r_arrhenius_k\n\
         0,3.2,0.01,0.01,0.02,10,0.01,360,3000\n1,3.4,0.01,0.01,0.02,10,0.01,360,3000\n",
    );
    let profile = dir.path().join("profile.csv");
    let (d, p) = (design.to_str().unwrap(), profile.to_str().unwrap());
    let first = |text: &str| -> f64 {
        std::fs::write(&profile, text).unwrap();
        let o = hevsweep(&["cell", d, "--profile", p, "--json"]);
        assert_ok(&o);
        let v: serde_json::Value = serde_json::from_str(stdout(&o).trim()).unwrap();
        v["voltage_v"][0].as_f64().unwrap()
    };
    let cold = first("time_s,current_a,temp_c\n0,-2.3,0\n10,0,0\n");
    assert!((cold - 3.242_233).abs() < 1e-6, "{cold}");
    let warm = first("time_s,current_a\n0,-2.3\n10,0\n");
    assert!((warm - 3.277).abs() < 1e-12, "{warm}");
}

#[test]
fn cell_profile_rejects_bad_files_naming_line_and_field() {
    let dir = tempdir();
    let profile = dir.path().join("p.csv");
    let p = profile.to_str().unwrap();
    let run = |text: &str| {
        std::fs::write(&profile, text).unwrap();
        hevsweep(&["cell", "designs/renegade_4xe.toml", "--profile", p])
    };
    assert_fails_with(
        &run("time_s,amps\n0,1\n1,2\n"),
        &["p.csv", "no column 'current_a'"],
    );
    assert_fails_with(
        &run("time_s,current_a\n0,1\n1,x\n"),
        &[
            "p.csv",
            "line 3, column 2 (current_a)",
            "'x' is not a finite number",
        ],
    );
    assert_fails_with(
        &run("time_s,current_a\n0,1\n5,2\n5,0\n"),
        &["p.csv", "line 4, column 1 (time_s)", "must increase"],
    );
    assert_fails_with(&run(""), &["p.csv", "empty"]);
    assert_fails_with(
        &run("time_s,current_a,temp_c\n0,1,25\n1,2,-300\n"),
        &[
            "p.csv",
            "line 3, column 3 (temp_c)",
            "outside -60 to 100 °C",
        ],
    );
    assert_fails_with(
        &run("time_s,current_a,temp_c\n0,1,warm\n1,2,25\n"),
        &[
            "p.csv",
            "line 2, column 3 (temp_c)",
            "'warm' is not a finite number",
        ],
    );
    assert_fails_with(
        &run("time_s,current_a\n0,1\n"),
        &["p.csv", "at least 2 rows"],
    );
    let o = hevsweep(&[
        "cell",
        "designs/renegade_4xe.toml",
        "--profile",
        "no_such.csv",
    ]);
    assert_fails_with(&o, &["no_such.csv", "cannot read"]);
    // --profile and the constant-current flags exclude each other.
    let o = hevsweep(&[
        "cell",
        "designs/renegade_4xe.toml",
        "--profile",
        p,
        "--c-rate",
        "1",
    ]);
    assert!(
        !o.status.success() && stderr(&o).contains("cannot be used with"),
        "{}",
        stderr(&o)
    );
    let o = hevsweep(&[
        "cell",
        "designs/renegade_4xe.toml",
        "--soc-initial",
        "0.5",
        "--c-rate",
        "1",
    ]);
    assert_fails_with(&o, &["--soc-initial goes with --profile"]);
    let o = hevsweep(&["cell", "designs/renegade_4xe.toml"]);
    assert!(
        !o.status.success() && stderr(&o).contains("--c-rate"),
        "{}",
        stderr(&o)
    );
}

/// `--quiet` leaves stderr empty on a run that has nothing to warn of (no backend line, no
/// progress), and the results are the same.
#[test]
fn quiet_runs_print_nothing() {
    let out = tempdir();
    let o = hevsweep(&[
        "run",
        "designs/renegade_4xe.toml",
        "--backend",
        "cpu",
        "--quiet",
        "--out",
        out.path().to_str().unwrap(),
    ]);
    assert_ok(&o);
    assert_eq!(stderr(&o), "", "--quiet prints nothing on stderr");
    assert!(out.path().join("results.csv").exists());
}

/// `keys --columns` lists results.csv's columns, in the order and with the names of the file a
/// run writes.
#[test]
fn keys_columns_lists_the_results_columns_in_file_order() {
    let o = hevsweep(&["keys", "--columns", "--json"]);
    assert_ok(&o);
    let list: Vec<serde_json::Value> = serde_json::from_str(&stdout(&o)).unwrap();
    let out = tempdir();
    assert_ok(&hevsweep(&[
        "run",
        "designs/renegade_4xe.toml",
        "--backend",
        "cpu",
        "--out",
        out.path().to_str().unwrap(),
    ]));
    let (header, _) = read_csv(&out.path().join("results.csv"));
    let listed: Vec<&str> = list.iter().map(|c| c["column"].as_str().unwrap()).collect();
    assert_eq!(listed, header);
    assert!(list
        .iter()
        .all(|c| !c["meaning"].as_str().unwrap().is_empty()));
    let text = stdout(&hevsweep(&["keys", "--columns"]));
    assert!(text
        .lines()
        .any(|l| l.starts_with("fuel_g ") && l.contains("Fuel per cycle (g)")));
}

/// `keys` lists every key of the shipped designs, marks exactly the `Params` keys sweepable, and
/// each of those is accepted as a `[sweep.axes]` axis; a listed key that is not sweepable is
/// refused there, naming it. docs/SCALING.md lists the sweepable keys with their units.
#[test]
fn keys_lists_every_design_key_and_the_sweepable_ones_sweep() {
    let o = hevsweep(&["keys", "--json"]);
    assert_ok(&o);
    let list: Vec<serde_json::Value> = serde_json::from_str(&stdout(&o)).unwrap();
    let by_key: HashMap<String, &serde_json::Value> = list
        .iter()
        .map(|k| (k["key"].as_str().unwrap().to_string(), k))
        .collect();
    assert_eq!(by_key.len(), list.len(), "a key listed twice");
    for k in &list {
        assert!(!k["meaning"].as_str().unwrap().is_empty(), "{k}");
        assert!(k["unit"].is_null() || k["unit"].is_string(), "{k}");
    }

    for file in [
        "renegade_4xe.toml",
        "pack_sizing.toml",
        "pack_sizing_cs.toml",
    ] {
        let text = std::fs::read_to_string(root().join("designs").join(file)).unwrap();
        let table: toml::Table = text.parse().unwrap();
        for (k, v) in &table {
            match v {
                toml::Value::Table(t) if k != "sweep" => {
                    for sub in t.keys() {
                        let full = format!("{k}.{sub}");
                        assert!(by_key.contains_key(&full), "{file}: {full} not listed");
                    }
                }
                _ => assert!(by_key.contains_key(k), "{file}: {k} not listed"),
            }
        }
    }
    for k in hevsweep::params::Params::KEYS {
        assert_eq!(by_key[*k]["sweepable"], true, "{k}");
        assert!(by_key[*k]["unit"].is_string(), "{k} has no unit");
    }
    let sweepable: Vec<&str> = list
        .iter()
        .filter(|k| k["sweepable"] == true)
        .map(|k| k["key"].as_str().unwrap())
        .collect();
    assert_eq!(sweepable.len(), hevsweep::params::Params::KEYS.len());

    // Every listed sweepable key as a one-value axis (the base design's value) of one study.
    let base = base_design();
    let dir = tempdir();
    let mut text = format!(
        "base = \"{}\"\nname = \"every_key\"\n[sweep]\n[sweep.axes]\n",
        base_design_path().display()
    );
    for k in &sweepable {
        text += &format!("{k} = [{:?}]\n", base.base.get(k).unwrap());
    }
    let design = dir.path().join("every_key.toml");
    write(&design, &text);
    let out = dir.path().join("o");
    let o = hevsweep(&[
        "sweep",
        design.to_str().unwrap(),
        "--backend",
        "cpu",
        "--quiet",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_ok(&o);
    let (_, rows) = read_csv(&out.join("results.csv"));
    assert_eq!(rows.len(), 1);

    let bad = dir.path().join("bad.toml");
    write(
        &bad,
        &format!(
            "base = \"{}\"\n[sweep]\n[sweep.axes]\n\"ecms.n_split\" = [21, 41]\n",
            base_design_path().display()
        ),
    );
    assert!(by_key["ecms.n_split"]["sweepable"] == false);
    let o = hevsweep(&["run", bad.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert_fails_with(&o, &["bad.toml", "ecms.n_split"]);

    // The text listing, and the docs' table of sweepable keys (key and unit).
    let o = hevsweep(&["keys"]);
    assert_ok(&o);
    let line = stdout(&o)
        .lines()
        .find(|l| l.starts_with("battery.n_series "))
        .map(str::to_string)
        .unwrap_or_default();
    assert!(line.contains("cells") && line.contains("yes"), "{line}");
    let docs = std::fs::read_to_string(root().join("docs/SCALING.md")).unwrap();
    for k in &sweepable {
        let unit = by_key[*k]["unit"].as_str().unwrap();
        let row = format!("| `{k}` | {unit} |");
        assert!(docs.contains(&row), "docs/SCALING.md lacks the row {row}");
    }
}

/// The lines a command prints on stderr (not a terminal here) that start with `prefix`, with
/// HEVSWEEP_PROGRESS_S set to `every_s` (and two CPU threads, so that validate's CPU path runs
/// in chunks of 4 variants).
fn progress_lines(args: &[&str], every_s: &str, prefix: &str) -> (Output, Vec<String>) {
    let o = Command::new(BIN)
        .args(args)
        .env("HEVSWEEP_PROGRESS_S", every_s)
        .env("RAYON_NUM_THREADS", "2")
        .current_dir(root())
        .output()
        .unwrap();
    let lines = stderr(&o)
        .lines()
        .filter(|l| l.starts_with(prefix))
        .map(str::to_string)
        .collect();
    (o, lines)
}

/// Progress lines: the first starts with `first`, one starts with each of `middle`, the last
/// contains `last`.
#[track_caller]
fn assert_progress(lines: &[String], err: &str, first: &str, middle: &[&str], last: &str) {
    assert!(lines.first().is_some_and(|l| l.starts_with(first)), "{err}");
    for m in middle {
        assert!(
            lines.iter().any(|l| l.starts_with(m)),
            "no '{m}' line: {err}"
        );
    }
    assert!(lines.last().is_some_and(|l| l.contains(last)), "{err}");
}

/// `bench` says on stderr what runs and how far, at most every HEVSWEEP_PROGRESS_S seconds
/// (start and end lines always), and nothing with --quiet.
#[test]
fn bench_prints_progress_lines_off_a_terminal() {
    let bench = [
        "bench",
        "--no-gpu",
        "--cycle",
        "cycles/hwfet.csv",
        "--variants",
        "4,8",
        "--runs",
        "2",
        "--json",
    ];
    let (o, lines) = progress_lines(&bench, "0", "bench:");
    assert_ok(&o);
    assert_progress(
        &lines,
        &stderr(&o),
        "bench: case 1/2 cpu: 0/4 timed runs",
        &["bench: case 2/2 cpu: 2/4"],
        "4/4 timed runs (100.0 %)",
    );
    assert_eq!(
        stdout(&o).lines().count(),
        2,
        "the JSON rows stay on stdout"
    );
    // A long interval: the first and the last line only.
    let (o, lines) = progress_lines(&bench, "3600", "bench:");
    assert_ok(&o);
    assert_eq!(lines.len(), 2, "{}", stderr(&o));
    let mut quiet = bench.to_vec();
    quiet.push("--quiet");
    let (o, lines) = progress_lines(&quiet, "0", "bench:");
    assert_ok(&o);
    assert!(lines.is_empty(), "{}", stderr(&o));
}

/// `validate` says on stderr how far each path is, as `bench` does.
#[test]
#[ignore = "needs a GPU adapter (lavapipe will do): cargo test -- --ignored, as scripts/test.sh does where one is found"]
fn validate_prints_progress_lines_off_a_terminal() {
    let validate = [
        "validate",
        "designs/pack_sizing_cs.toml",
        "--cycle",
        "cycles/hwfet.csv",
        "--limit",
        "12",
    ];
    let (o, lines) = progress_lines(&validate, "0", "validate:");
    assert_ok(&o);
    assert_progress(
        &lines,
        &stderr(&o),
        "validate: hwfet: cpu path: 0/24 variant runs",
        &[
            "validate: hwfet: cpu path: 4/24",
            "validate: hwfet: gpu path: 12/24",
        ],
        "24/24 variant runs",
    );
}

/// The life study (README "Battery life: charging habit, climate and pack size"), as an engineer
/// reads its table: at every pack size and habit the hot climate ages the pack sooner than the
/// temperate one and that sooner than the cold one; a departure timer and charging on fewer days
/// each lengthen the life at every size and climate; the thermal loop heats most in the cold;
/// every variant calibrated and followed the trace.
#[test]
fn the_life_study_ranks_climates_and_habits() {
    let dir = tempfile::tempdir().unwrap();
    let mut by_climate = Vec::new();
    for k in ["cold", "temperate", "hot"] {
        let out = dir.path().join(k);
        let design = format!("designs/life_study_{k}.toml");
        let o = hevsweep(&[
            "sweep",
            &design,
            "--backend",
            "cpu",
            "--quiet",
            "--out",
            out.to_str().unwrap(),
        ]);
        assert_ok(&o);
        let (h, rows) = read_csv(&out.join("results.csv"));
        assert_eq!(rows.len(), 28, "{k}");
        let f = |r: &Vec<String>, c: &str| -> f64 { r[col(&h, c)].parse().unwrap() };
        let mut m = std::collections::BTreeMap::new();
        let mut loop_kwh = 0.0;
        for r in &rows {
            assert_eq!(r[col(&h, "calibrated")], "true", "{k}");
            assert_eq!(f(r, "unmet_steps"), 0.0, "{k}");
            let key = (
                f(r, "n_parallel") as u32,
                f(r, "use.charge_at_departure") as u32,
                (f(r, "use.charged_days_share") * 10.0) as u32,
            );
            m.insert(key, f(r, "years_to_eol"));
            loop_kwh += f(r, "thermal_loop_kwh");
        }
        by_climate.push((k, m, loop_kwh));
    }
    let (cold, temperate, hot) = (&by_climate[0].1, &by_climate[1].1, &by_climate[2].1);
    for (key, y) in temperate {
        assert!(
            cold[key] > *y && *y > hot[key],
            "{key:?}: {} {y} {}",
            cold[key],
            hot[key]
        );
    }
    for (_, m, _) in &by_climate {
        for (&(np, dep, share), y) in m {
            if dep == 0 {
                assert!(m[&(np, 1, share)] > *y, "departure timer at {np} strings");
            }
            if share == 10 {
                assert!(m[&(np, dep, 5)] > *y, "every other day at {np} strings");
            }
        }
    }
    assert!(by_climate[0].2 > by_climate[1].2 && by_climate[1].2 > by_climate[2].2);
}
