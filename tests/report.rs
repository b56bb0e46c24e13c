//! A study's outputs for other programs and for a person: results and the front as Parquet
//! (typed, in row groups, value for value the CSV), merged from Parquet shards, and report.html
//! in a real headless Chromium.
//!
//! The browser test needs a `chromium` (Debian's package): it is `#[ignore]`d, so that a plain
//! `cargo test` counts it as ignored; `cargo test --test report -- --ignored` runs it, and there
//! a missing browser is a failure. scripts/test.sh runs it where `chromium` is on the PATH, and
//! always with HEVSWEEP_REQUIRE_BROWSER=1 (set by .ci/run).

mod common;

use common::wltc_cut;
use std::path::{Path, PathBuf};
use std::process::Command;

use arrow_array::cast::AsArray;
use arrow_array::types::{Float64Type, Int64Type};
use arrow_array::Array;
use arrow_schema::DataType;
use hevsweep::columns::{self, Format, ParquetSink};
use hevsweep::cpu::{self, RunEnd};
use hevsweep::cycle::Cycle;
use hevsweep::design::Design;
use hevsweep::params::Params;
use hevsweep::pareto::Objective;
use hevsweep::study::{self, Shard, StudyCycle, StudyOptions, Table};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;

const BIN: &str = env!("CARGO_BIN_EXE_hevsweep");

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The base design with a small sweep: 3 x 3 x 2 x 2 = 36 variants, those of 144 cells in series
/// dropped (pack over 450 V); `vehicle.f0_rest_n` has no column of its own in `Outcome` (an axis
/// column, with a fractional value).
const SMALL: &str = r#"
[sweep]
[sweep.axes]
"battery.n_series" = [96, 120, 144]
"battery.n_parallel" = { start = 8, stop = 16, count = 3 }
"ecms.s" = [2.0, 3.0]
"vehicle.f0_rest_n" = [0.0, 30.25]
[sweep.constraints]
pack_voltage_max_v = 450.0
"#;

fn design() -> Design {
    let base = std::fs::read_to_string(root().join("designs/renegade_4xe.toml")).unwrap();
    Design::parse(
        &root().join("designs/report_test.toml"),
        &format!("{base}\n{SMALL}"),
    )
    .unwrap()
}

/// Two weighted cycles: each variant has two cycle rows and a weighted one.
fn cycles() -> Vec<StudyCycle> {
    vec![
        StudyCycle {
            cycle: wltc_cut(60, "cut60"),
            weight: 2.0,
        },
        StudyCycle {
            cycle: wltc_cut(90, "cut90"),
            weight: 1.0,
        },
    ]
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("hevsweep_report_{}_{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn opts(out: &Path, format: Format) -> StudyOptions {
    let mut o = StudyOptions::new(out);
    o.batch_size = 4;
    o.quiet = true;
    o.format = format;
    o.objectives = Some(
        ["fuel_corr_g:min", "cycles_to_eol:max", "pack_kwh:min"]
            .iter()
            .map(|s| Objective::parse(s).unwrap())
            .collect(),
    );
    o
}

fn cpu_sim(design: &Design) -> impl FnMut(&[Params], &Cycle) -> hevsweep::Result<Vec<RunEnd>> + '_ {
    move |ps: &[Params], c: &Cycle| Ok(cpu::run_batch(&design.powertrain, ps, c))
}

fn read(p: &Path) -> Vec<u8> {
    std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// Every cell of a Parquet file against the CSV's text of the same table: the same columns in
/// the same order, each typed as expected and each value equal (floats to the bit, empty cells
/// null). Returns the number of row groups.
fn assert_parquet_is_the_csv(parquet: &Path, csv: &Path) -> usize {
    let t = Table::read(csv).unwrap();
    let b =
        ParquetRecordBatchReaderBuilder::try_new(std::fs::File::open(parquet).unwrap()).unwrap();
    let groups = b.metadata().num_row_groups();
    let schema = b.schema().clone();
    let names: Vec<&str> = schema.fields().iter().map(|f| f.name().as_str()).collect();
    assert_eq!(
        names,
        t.header.iter().collect::<Vec<_>>(),
        "the CSV's columns"
    );
    let ty = |c: &str| schema.field_with_name(c).unwrap().data_type().clone();
    for c in [
        "variant",
        "n_series",
        "n_parallel",
        "unmet_steps",
        "engine_starts",
    ] {
        assert_eq!(ty(c), DataType::Int64, "{c}");
    }
    for c in ["name", "cycle", "notes"] {
        assert_eq!(ty(c), DataType::Utf8, "{c}");
    }
    assert_eq!(ty("calibrated"), DataType::Boolean);
    assert_eq!(ty("calib_iterations"), DataType::Int64);
    for c in [
        "fuel_g",
        "s",
        "pack_kwh",
        "fuel_corr_g",
        "vehicle.f0_rest_n",
    ] {
        assert_eq!(ty(c), DataType::Float64, "{c}");
    }
    let mut row = 0usize;
    for batch in b.build().unwrap() {
        let batch = batch.unwrap();
        for i in 0..batch.num_rows() {
            let want = &t.rows[row + i];
            for (c, f) in schema.fields().iter().enumerate() {
                let a = batch.column(c);
                let text = want.get(c).unwrap();
                let at = format!("{} row {} column {}", parquet.display(), row + i, f.name());
                if a.is_null(i) {
                    assert_eq!(text, "", "{at}: null where the CSV has a value");
                    continue;
                }
                match f.data_type() {
                    DataType::Int64 => {
                        let v = a.as_primitive::<Int64Type>().value(i);
                        assert_eq!(v as f64, text.parse::<f64>().unwrap(), "{at}");
                    }
                    DataType::Float64 => {
                        let v = a.as_primitive::<Float64Type>().value(i);
                        let w: f64 = text.parse().unwrap();
                        assert!(
                            v.to_bits() == w.to_bits() || (v.is_nan() && w.is_nan()),
                            "{at}: {v} vs {text}"
                        );
                    }
                    DataType::Boolean => {
                        assert_eq!(a.as_boolean().value(i).to_string(), text, "{at}")
                    }
                    DataType::Utf8 => assert_eq!(a.as_string::<i32>().value(i), text, "{at}"),
                    other => panic!("{at}: type {other}"),
                }
            }
        }
        row += batch.num_rows();
    }
    assert_eq!(row, t.rows.len(), "{}: every row", parquet.display());
    groups
}

/// A row whose notes say why a figure is NaN (a charge-depleting test that covered no distance)
/// is written to Parquet as text and read back as the CSV's: the notes column is Utf8, not a
/// number (a Parquet study of such rows failed to write).
#[test]
fn parquet_writes_the_notes_column_as_text() {
    let out = tmp("notes");
    std::fs::create_dir_all(&out).unwrap();
    let t = Table::from_csv(
        b"variant,name,cycle,fuel_g,eaer_km,notes\n0,a,wltc,12.5,NaN,\"eaer_km NaN: the charge-depleting test covered no distance\"\n1,b,wltc,13.0,30.5,\n",
    )
    .unwrap();
    let written = t.write_as(&out, "results", Format::Parquet, None).unwrap();
    assert_eq!(written, vec![out.join("results.parquet")]);
    let back = Table::read_parquet(&out.join("results.parquet")).unwrap();
    assert_eq!(back, t);
    assert_eq!(
        &back.rows[0][5],
        "eaer_km NaN: the charge-depleting test covered no distance"
    );
    std::fs::remove_dir_all(&out).unwrap();
}

/// results.parquet is written as the batches are recorded (its file is open in the folder while
/// the run simulates). A run stopped after some batches and resumed (the file started again from
/// the recorded rows) writes the same bytes as an uninterrupted run and as the whole table
/// written at once.
#[test]
fn parquet_written_as_batches_finish_survives_a_resume() {
    let design = design();
    let whole = tmp("pq_run_whole");
    let mut sim = cpu_sim(&design);
    let mut o = opts(&whole, Format::Both);
    o.batch_size = 2;
    study::run_study(&design, &cycles(), &o, &mut sim).unwrap();

    let resumed = tmp("pq_run_resumed");
    let mut calls = 0;
    let mut open_during_run = false;
    let mut failing = |ps: &[Params], c: &Cycle| {
        calls += 1;
        if calls > 9 {
            open_during_run = std::fs::read_dir(&resumed).unwrap().any(|e| {
                e.unwrap()
                    .file_name()
                    .to_string_lossy()
                    .starts_with(hevsweep::report::TMP_PREFIX)
            });
            return Err(hevsweep::Error::Usage("stopped".into()));
        }
        Ok(cpu::run_batch(&design.powertrain, ps, c))
    };
    let mut o = opts(&resumed, Format::Both);
    o.batch_size = 2;
    assert!(study::run_study(&design, &cycles(), &o, &mut failing).is_err());
    assert!(
        open_during_run,
        "results.parquet is open while the batches run"
    );
    assert!(resumed.join(study::PARTIAL).exists());
    assert!(!resumed.join("results.parquet").exists());
    o.resume = true;
    let mut sim = cpu_sim(&design);
    let r = study::run_study(&design, &cycles(), &o, &mut sim).unwrap();
    assert!(r.summary.timings.resumed_batches >= 2);
    let pq = |d: &Path| read(&d.join("results.parquet"));
    assert_eq!(pq(&resumed), pq(&whole));
    let at_once = tmp("pq_run_at_once");
    std::fs::create_dir_all(&at_once).unwrap();
    Table::read(&whole.join("results.csv"))
        .unwrap()
        .write_as(&at_once, "results", Format::Parquet, None)
        .unwrap();
    assert_eq!(pq(&at_once), pq(&whole));
    assert_parquet_is_the_csv(&whole.join("results.parquet"), &whole.join("results.csv"));
    for d in [whole, resumed, at_once] {
        std::fs::remove_dir_all(&d).unwrap();
    }
}

#[test]
fn parquet_holds_the_csv_value_for_value_with_types() {
    let design = design();
    let out = tmp("both");
    let mut sim = cpu_sim(&design);
    let r = study::run_study(&design, &cycles(), &opts(&out, Format::Both), &mut sim).unwrap();
    // 36 variants, 12 dropped, 24 run: two cycle rows and a weighted row each.
    assert_eq!(r.summary.counts.run, 24);
    assert_eq!(r.summary.counts.rows, 72);
    assert!(r.summary.counts.on_front >= 2);
    assert_parquet_is_the_csv(&out.join("results.parquet"), &out.join("results.csv"));
    assert_parquet_is_the_csv(&out.join("pareto.parquet"), &out.join("pareto.csv"));
    // Read back as text, it is the CSV to the byte (what merge relies on).
    assert_eq!(
        Table::read_parquet(&out.join("results.parquet")).unwrap(),
        Table::read(&out.join("results.csv")).unwrap()
    );
    for f in ["results.parquet", "pareto.parquet", "report.html"] {
        assert!(r.summary.files.contains_key(f), "{f} is recorded");
    }
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn the_writer_puts_batches_into_row_groups_as_they_come() {
    let header =
        csv::StringRecord::from(vec!["variant", "name", "n_series", "fuel_g", "calibrated"]);
    let kinds = columns::kinds_for(&header, &study::result_kinds());
    let out = tmp("groups");
    std::fs::create_dir_all(&out).unwrap();
    let path = out.join("t.parquet");
    let mut sink = ParquetSink::create(&path, &header, &kinds, 100).unwrap();
    let mut all = Vec::new();
    let mut max_bytes = 0;
    for b in 0..25 {
        let rows: Vec<csv::StringRecord> = (0..40)
            .map(|k| {
                let i = b * 40 + k;
                let fuel = ryu::Buffer::new().format(i as f64 * 0.1).to_string();
                let cal = ["true", "false", ""][i % 3];
                csv::StringRecord::from(vec![
                    i.to_string(),
                    format!("v{i}"),
                    "96.0".into(),
                    fuel,
                    cal.into(),
                ])
            })
            .collect();
        sink.push(&rows).unwrap();
        all.extend(rows);
        assert_eq!(sink.rows(), all.len());
        // Memory stays flat: only the row group being filled is held.
        let (held, bytes) = sink.buffered();
        assert_eq!(held, all.len() % 100, "after {} rows", all.len());
        max_bytes = max_bytes.max(bytes);
    }
    // Nothing is in place before the footer is written.
    assert!(!path.exists());
    assert!(
        max_bytes < 64 * 1024,
        "{max_bytes} bytes held for under 100 rows"
    );
    assert_eq!(sink.finish().unwrap(), 10, "1000 rows, 100 to a row group");
    let b = ParquetRecordBatchReaderBuilder::try_new(std::fs::File::open(&path).unwrap()).unwrap();
    let rgs: Vec<i64> = b
        .metadata()
        .row_groups()
        .iter()
        .map(|g| g.num_rows())
        .collect();
    assert_eq!(rgs, vec![100; 10]);
    let (h, back, groups) = columns::read_records(&path, &study::result_kinds()).unwrap();
    assert_eq!((h, groups), (header, 10));
    assert_eq!(back, all);
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn parquet_shards_merge_to_the_unsharded_run() {
    let design = design();
    let cycles = cycles();
    let whole = tmp("pq_whole");
    let mut sim = cpu_sim(&design);
    let r = study::run_study(&design, &cycles, &opts(&whole, Format::Parquet), &mut sim).unwrap();
    assert!(!whole.join("results.csv").exists() && !whole.join("pareto.csv").exists());
    let mut dirs = Vec::new();
    for k in 0..3 {
        let d = tmp(&format!("pq_shard{k}"));
        let mut o = opts(&d, Format::Parquet);
        o.shard = Shard { index: k, count: 3 };
        study::run_study(&design, &cycles, &o, &mut sim).unwrap();
        dirs.push(d);
    }
    let merged = tmp("pq_merged");
    let m = study::merge(&dirs, &merged).unwrap();
    for f in [
        "results.parquet",
        "pareto.parquet",
        "pareto.svg",
        "pareto.png",
        "report.html",
    ] {
        assert_eq!(read(&whole.join(f)), read(&merged.join(f)), "{f} differs");
    }
    assert!(!merged.join("results.csv").exists(), "the shards' format");
    assert_eq!(m.summary.counts, r.summary.counts);
    assert_eq!(m.summary.best, r.summary.best);

    // A changed Parquet shard is refused by its recorded hash.
    let p = dirs[1].join("results.parquet");
    let mut bytes = read(&p);
    let n = bytes.len();
    bytes[n / 2] ^= 1;
    std::fs::write(&p, bytes).unwrap();
    let e = study::merge(&dirs, &tmp("pq_bad")).unwrap_err().to_string();
    assert!(e.contains("results.parquet"), "{e}");
    for d in dirs.iter().chain([&whole, &merged]) {
        std::fs::remove_dir_all(d).unwrap();
    }
}

#[test]
fn the_cli_writes_the_format_asked_for() {
    let out = tmp("cli");
    let run = |args: &[&str]| {
        let o = Command::new(BIN)
            .args(args)
            .current_dir(root())
            .output()
            .unwrap();
        assert!(
            o.status.success(),
            "{args:?}\n{}",
            String::from_utf8_lossy(&o.stderr)
        );
        String::from_utf8_lossy(&o.stdout).into_owned()
    };
    // `run` on a design without a sweep: both tables, value for value.
    let d = out.join("run");
    let text = run(&[
        "run",
        "designs/renegade_4xe.toml",
        "--backend",
        "cpu",
        "--format",
        "both",
        "--out",
        d.to_str().unwrap(),
    ]);
    assert!(
        text.contains("results.parquet") && text.contains("results.csv"),
        "{text}"
    );
    let t = Table::read(&d.join("results.csv")).unwrap();
    let b = ParquetRecordBatchReaderBuilder::try_new(
        std::fs::File::open(d.join("results.parquet")).unwrap(),
    )
    .unwrap();
    let schema = b.schema().clone();
    assert_eq!(
        schema.field_with_name("n_series").unwrap().data_type(),
        &DataType::Int64
    );
    assert_eq!(
        Table::read_parquet(&d.join("results.parquet")).unwrap(),
        t,
        "the Parquet file reads back as the CSV"
    );
    // The WLTP procedure's rows: its figures typed too.
    let w = out.join("wltp");
    run(&[
        "run",
        "designs/renegade_4xe.toml",
        "--procedure",
        "wltp",
        "--backend",
        "cpu",
        "--format",
        "both",
        "--out",
        w.to_str().unwrap(),
    ]);
    let b = ParquetRecordBatchReaderBuilder::try_new(
        std::fs::File::open(w.join("results.parquet")).unwrap(),
    )
    .unwrap();
    let ty = |c: &str| b.schema().field_with_name(c).unwrap().data_type().clone();
    assert_eq!(ty("cd_capped"), DataType::Boolean);
    assert_eq!(ty("n_cd_cycles"), DataType::Int64);
    assert_eq!(ty("calibrated"), DataType::Boolean);
    assert_eq!(ty("years_to_eol"), DataType::Float64);
    assert_eq!(
        Table::read_parquet(&w.join("results.parquet")).unwrap(),
        Table::read(&w.join("results.csv")).unwrap()
    );
    // `sweep --format parquet`: no CSV tables.
    let s = out.join("sweep");
    run(&[
        "sweep",
        "designs/pack_sizing_cs.toml",
        "--backend",
        "cpu",
        "--limit",
        "6",
        "--quiet",
        "--format",
        "parquet",
        "--out",
        s.to_str().unwrap(),
    ]);
    for f in [
        "results.parquet",
        "pareto.parquet",
        "pareto.png",
        "report.html",
        "summary.json",
    ] {
        assert!(s.join(f).exists(), "{f}");
    }
    assert!(!s.join("results.csv").exists() && !s.join("pareto.csv").exists());
    std::fs::remove_dir_all(&out).unwrap();
}

/// The system's Chromium, or the skip's reason.
fn chromium() -> Result<String, String> {
    for c in ["chromium", "chromium-browser"] {
        if Command::new(c)
            .arg("--version")
            .output()
            .is_ok_and(|o| o.status.success())
        {
            return Ok(c.to_string());
        }
    }
    Err("no chromium on PATH (apt-get install chromium)".into())
}

fn browser(bin: &str, profile: &Path, args: &[&str]) -> std::process::Output {
    Command::new("timeout")
        .arg("120")
        .arg(bin)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-dev-shm-usage",
            "--no-first-run",
            "--hide-scrollbars",
        ])
        .arg(format!("--user-data-dir={}", profile.display()))
        .args(args)
        .output()
        .expect("run chromium")
}

#[test]
#[ignore = "needs Chromium: cargo test --test report -- --ignored, as scripts/test.sh does where one is found"]
fn report_html_works_in_a_real_browser() {
    let bin = chromium().unwrap_or_else(|why| panic!("report_html_works_in_a_real_browser: {why}"));
    let design = design();
    let out = tmp("html");
    let mut sim = cpu_sim(&design);
    study::run_study(&design, &cycles(), &opts(&out, Format::Csv), &mut sim).unwrap();
    let page = out.join("report.html");
    let html = std::fs::read_to_string(&page).unwrap();
    // Offline: nothing to fetch.
    for bad in ["src=", "href=", "<link", "@import", "url("] {
        assert!(!html.contains(bad), "report.html holds {bad:?}");
    }
    let front = Table::read(&out.join("pareto.csv")).unwrap();
    assert!(front.rows.len() >= 2, "a front to show");
    let url = format!("file://{}#selftest", page.display());
    let profile = out.join("profile");

    let o = browser(&bin, &profile, &["--dump-dom", &url]);
    let dom = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(
        o.status.success() && dom.contains("<tbody>"),
        "chromium --dump-dom failed ({:?}):\n{}",
        o.status,
        String::from_utf8_lossy(&o.stderr)
    );
    // The page's own checks (sorting, highlighting, hovering) passed in the browser.
    let st = dom.split("<pre id=\"selftest\">").nth(1).unwrap_or("");
    assert!(
        st.starts_with("selftest ok"),
        "the page's checks: {}",
        &st[..st.len().min(400)]
    );
    // Every front row is in the table, once, with its name and its swept n_series.
    let table = dom.split("id=\"front\"").nth(1).expect("the front's table");
    let body = table
        .split("<tbody>")
        .nth(1)
        .unwrap()
        .split("</tbody>")
        .next()
        .unwrap();
    let trs: Vec<&str> = body.split("<tr ").skip(1).collect();
    assert_eq!(
        trs.len(),
        front.rows.len(),
        "one table row per front variant"
    );
    let (vc, nc, sc) = (
        front.col("variant").unwrap(),
        front.col("name").unwrap(),
        front.col("n_series").unwrap(),
    );
    for r in &front.rows {
        let v = r.get(vc).unwrap();
        let tr = trs
            .iter()
            .find(|t| t.contains(&format!("data-variant=\"{v}\"")))
            .unwrap_or_else(|| panic!("variant {v} has no row"));
        assert!(tr.contains(&format!(">{}<", r.get(nc).unwrap())), "{tr}");
        let ns = r.get(sc).unwrap().parse::<f64>().unwrap() as i64;
        assert!(tr.contains(&format!(">{ns}<")), "n_series {ns} in {tr}");
        assert_eq!(
            dom.matches(&format!("data-variant=\"{v}\"")).count(),
            2,
            "a row and a point"
        );
    }

    let shot = out.join("shot.png");
    let o = browser(
        &bin,
        &profile,
        &[
            &format!("--screenshot={}", shot.display()),
            "--window-size=1280,1500",
            &url.replace("#selftest", ""),
        ],
    );
    assert!(
        o.status.success() && shot.exists(),
        "screenshot: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let pm = tiny_skia::Pixmap::decode_png(&read(&shot)).expect("a PNG");
    assert_eq!((pm.width(), pm.height()), (1280, 1500));
    let px = pm.pixels();
    let not_white = px
        .iter()
        .filter(|p| p.red() < 235 || p.green() < 235 || p.blue() < 235)
        .count();
    assert!(
        not_white * 100 > px.len() * 3,
        "the screenshot is mostly blank: {not_white} of {} pixels drawn",
        px.len()
    );
    // The coloured front: pixels of the scale's dark and bright ends (viridis).
    let near = |p: &tiny_skia::PremultipliedColorU8, c: (i32, i32, i32)| {
        (p.red() as i32 - c.0).abs() < 12
            && (p.green() as i32 - c.1).abs() < 12
            && (p.blue() as i32 - c.2).abs() < 12
    };
    assert!(
        px.iter().filter(|p| near(p, (68, 1, 84))).count() > 50,
        "the scale's dark end"
    );
    assert!(
        px.iter().filter(|p| near(p, (253, 231, 37))).count() > 50,
        "the scale's bright end"
    );
    std::fs::copy(
        &shot,
        std::env::temp_dir().join("hevsweep_report_screenshot.png"),
    )
    .unwrap();
    std::fs::remove_dir_all(&out).unwrap();
}
