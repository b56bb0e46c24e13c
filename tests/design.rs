//! Design files: every rejection names the file and the key (or the map file and its line), and
//! explicit [[variants]] load in order with their overrides applied.

mod common;

use std::path::{Path, PathBuf};

use common::*;
use hevsweep::design::Design;
use hevsweep::params::Params;

/// The shipped base design's text with its map and cycle paths made absolute, so that it can be
/// written anywhere.
fn base_text() -> String {
    let text = std::fs::read_to_string(base_design_path()).unwrap();
    let root = root();
    let maps = format!("\"{}/designs/maps/", root.display());
    let cycles = format!("\"{}/cycles/", root.display());
    let climate = format!("\"{}/designs/climate/", root.display());
    let out = text
        .replace("\"maps/", &maps)
        .replace("\"../cycles/", &cycles)
        .replace("\"climate/", &climate);
    assert_eq!(
        out.matches(&maps).count(),
        6,
        "six map paths in the base design"
    );
    out
}

/// Replaces exactly one occurrence of `from` (so a test cannot silently edit nothing).
fn edit(text: &str, from: &str, to: &str) -> String {
    assert_eq!(
        text.matches(from).count(),
        1,
        "'{from}' must occur once in the design text"
    );
    text.replacen(from, to, 1)
}

/// Writes `text` as design.toml in a fresh temp dir and loads it.
fn load_text(text: &str) -> (tempfile::TempDir, PathBuf, hevsweep::Result<Design>) {
    let dir = tempdir();
    let path = dir.path().join("design.toml");
    write(&path, text);
    let r = Design::load(&path);
    (dir, path, r)
}

/// Loads `text`, expects a rejection whose message names `file` (the design file unless given)
/// and contains every one of `words`; returns the message.
#[track_caller]
fn rejects(text: &str, words: &[&str]) -> String {
    let (_dir, path, r) = load_text(text);
    let msg = match r {
        Ok(_) => panic!("accepted a bad design; expected an error with {words:?}"),
        Err(e) => e.to_string(),
    };
    println!("rejected: {msg}");
    assert!(
        msg.contains(&path.display().to_string()),
        "the message does not name {}: {msg}",
        path.display()
    );
    for w in words {
        assert!(msg.contains(w), "no '{w}' in: {msg}");
    }
    msg
}

/// Like `rejects`, for a message that must name another file (a map).
#[track_caller]
fn rejects_naming(text: &str, file: &Path, words: &[&str]) -> String {
    let (_dir, _path, r) = load_text(text);
    let msg = match r {
        Ok(_) => panic!(
            "accepted a bad design; expected an error naming {}",
            file.display()
        ),
        Err(e) => e.to_string(),
    };
    println!("rejected: {msg}");
    assert!(
        msg.contains(&file.display().to_string()),
        "the message does not name {}: {msg}",
        file.display()
    );
    for w in words {
        assert!(msg.contains(w), "no '{w}' in: {msg}");
    }
    msg
}

#[test]
fn the_relocated_base_design_loads_and_equals_the_shipped_one() {
    // Guards every rejection test below: the only difference from an accepted file is the edit.
    let (_dir, path, r) = load_text(&base_text());
    let d = r.unwrap_or_else(|e| panic!("{e}"));
    let shipped = base_design();
    assert_eq!(d.base, shipped.base);
    assert_eq!(d.name, "renegade_4xe");
    assert_eq!(d.path, path);
    assert_eq!(d.variants.len(), 1);
    assert_eq!(d.variants[0].name, "base");
    assert_eq!(d.variants[0].params, shipped.base);
    assert_eq!(
        d.powertrain.gear_ratios(),
        vec![4.459, 2.508, 1.556, 1.142, 0.851, 0.672]
    );
    assert_eq!((d.powertrain.n_split(), d.powertrain.u_min()), (41, -1.0));
    assert_eq!(d.cycle, Some(root().join("cycles/wltc_class3b.csv")));
    // Keys in their unit: 800 rpm = 83.7758 rad/s, 25 °C = 298.15 K, 42.7 MJ/kg = 42700 J/g.
    assert!((d.base.idle_speed_rad_s - 800.0 * std::f64::consts::PI / 30.0).abs() < 1e-12);
    assert!((d.base.cell_temp_k - 298.15).abs() < 1e-12);
    assert!((d.base.fuel_lhv_j_per_g - 42700.0).abs() < 1e-9);
}

#[test]
fn rejects_broken_toml() {
    // The toml parser names the line: [battery] is line 46 of the file, n_parallel line 49.
    let t = edit(&base_text(), "[battery]", "[battery");
    rejects(&t, &["not valid TOML", "line 46"]);
    let t = edit(&base_text(), "n_parallel = 12 ", "n_parallel = = 12 ");
    rejects(&t, &["not valid TOML", "line 49"]);
}

#[test]
fn rejects_unknown_keys() {
    let t = base_text().replacen(
        "name = \"renegade_4xe\"",
        "name = \"renegade_4xe\"\ncolour = \"red\"",
        1,
    );
    rejects(&t, &["unknown key colour"]);
    let t = edit(&base_text(), "n_parallel = 12 ", "n_paralel = 12 ");
    rejects(&t, &["unknown key battery.n_paralel"]);
    let t = edit(&base_text(), "[aging]", "[ageing]");
    rejects(&t, &["unknown key ageing"]);
}

#[test]
fn rejects_missing_keys() {
    let t = edit(&base_text(), "cell_mass_kg = 0.070", "");
    rejects(&t, &["missing key battery.cell_mass_kg"]);
    let t = edit(
        &base_text(),
        "gear_ratios = [4.459, 2.508, 1.556, 1.142, 0.851, 0.672]",
        "",
    );
    rejects(&t, &["missing key gearbox.gear_ratios"]);
    let t = edit(&base_text(), "name = \"renegade_4xe\"", "");
    rejects(&t, &["missing key name"]);
    let text = base_text();
    let start = text.find("[auxiliaries]").unwrap();
    let end = text.find("[aging]").unwrap();
    let t = format!("{}{}", &text[..start], &text[end..]);
    rejects(&t, &["missing section [auxiliaries]"]);
}

#[test]
fn rejects_bad_cell_counts() {
    let t = edit(&base_text(), "n_parallel = 12 ", "n_parallel = 0 ");
    rejects(&t, &["battery.n_parallel", "whole number >= 1"]);
    let t = edit(&base_text(), "n_series = 120 ", "n_series = -1 ");
    rejects(&t, &["battery.n_series", "whole number >= 1"]);
    let t = edit(&base_text(), "n_parallel = 12 ", "n_parallel = 2.5 ");
    rejects(&t, &["battery.n_parallel", "whole number", "2.5"]);
    let t = edit(&base_text(), "n_parallel = 12 ", "n_parallel = \"twelve\" ");
    rejects(&t, &["battery.n_parallel", "must be a number"]);
}

#[test]
fn rejects_out_of_range_values() {
    let t = edit(&base_text(), "soc_min = 0.15 ", "soc_min = 0.95 ");
    rejects(&t, &["battery.soc_min", "battery.soc_max"]);
    let t = edit(&base_text(), "soc_min = 0.15 ", "soc_min = 0.96 ");
    rejects(&t, &["battery.soc_min", "battery.soc_max"]);
    let t = edit(
        &base_text(),
        "dcdc_efficiency = 0.95 ",
        "dcdc_efficiency = 1.2 ",
    );
    rejects(&t, &["auxiliaries.dcdc_efficiency", "(0, 1]"]);
    let t = edit(
        &base_text(),
        "front_efficiency = 0.93 ",
        "front_efficiency = 0.0 ",
    );
    rejects(&t, &["gearbox.front_efficiency"]);
    let t = edit(
        &base_text(),
        "mro_less_pack_kg = 1693.8 ",
        "mro_less_pack_kg = -1693.8 ",
    );
    rejects(&t, &["vehicle.mro_less_pack_kg", "> 0"]);
    let t = edit(
        &base_text(),
        "cell_mass_kg = 0.070 ",
        "cell_mass_kg = -0.070 ",
    );
    rejects(&t, &["battery.cell_mass_kg", "> 0"]);
    let t = edit(
        &base_text(),
        "pack_overhead_frac = 0.5 ",
        "pack_overhead_frac = -0.1 ",
    );
    rejects(&t, &["vehicle.pack_overhead_frac", ">= 0"]);
    let t = edit(&base_text(), "soc_initial = 0.5 ", "soc_initial = 1.5 ");
    rejects(&t, &["battery.soc_initial", "[0, 1]"]);
    let t = edit(&base_text(), "gravity_mps2 = 9.81", "gravity_mps2 = nan");
    rejects(&t, &["vehicle.gravity_mps2", "finite"]);
    let t = edit(&base_text(), "n_split = 41 ", "n_split = 1 ");
    rejects(&t, &["ecms.n_split"]);
    let t = edit(
        &base_text(),
        "gear_ratios = [4.459,",
        "gear_ratios = [-4.459,",
    );
    rejects(&t, &["gearbox.gear_ratios[0]"]);
}

#[test]
fn rejects_bad_variant_overrides() {
    let v = |body: &str| format!("{}\n[[variants]]\nname = \"v\"\n{body}\n", base_text());
    rejects(
        &v("battery.n_paralel = 6"),
        &["variants[0]", "battery.n_paralel", "not a parameter"],
    );
    rejects(
        &v("gearbox.gear_ratios = [4.0, 2.0]"),
        &["variants[0]", "gearbox.gear_ratios", "shared"],
    );
    rejects(
        &v("engine.fuel_map = \"maps/other.csv\""),
        &["variants[0]", "engine.fuel_map", "shared"],
    );
    rejects(
        &v("battery.n_parallel = 0"),
        &["variants[0]", "battery.n_parallel", "whole number >= 1"],
    );
    rejects(
        &v("battery.n_parallel = 6.5"),
        &["variants[0]", "battery.n_parallel", "whole number"],
    );
    rejects(
        &v("battery.soc_min = 0.99"),
        &["variants[0]", "battery.soc_min"],
    );
    rejects(&v("colour = 1"), &["variants[0]", "colour"]);
    // The second of two variants is named by its index.
    let t = format!(
        "{}\n[[variants]]\nname = \"ok\"\nbattery.n_parallel = 6\n\n[[variants]]\nname = \"bad\"\nauxiliaries.dcdc_efficiency = 1.2\n",
        base_text()
    );
    rejects(&t, &["variants[1]", "bad", "auxiliaries.dcdc_efficiency"]);
}

/// The shipped fuel map's lines, and the index of its header line (the first non-comment line).
fn fuel_map_lines() -> (Vec<String>, usize) {
    let text = std::fs::read_to_string(root().join("designs/maps/engine_fuel_gps.csv")).unwrap();
    let lines: Vec<String> = text.lines().map(str::to_string).collect();
    let h = lines
        .iter()
        .position(|l| l.starts_with("torque_nm"))
        .unwrap();
    (lines, h)
}

fn with_fuel_map(map_path: &Path) -> String {
    let abs = format!("{}/designs/maps/engine_fuel_gps.csv", root().display());
    edit(&base_text(), &abs, &map_path.display().to_string())
}

#[test]
fn rejects_a_non_monotonic_map_speed_axis_naming_the_map_file_and_line() {
    let (mut lines, h) = fuel_map_lines();
    // Header "torque_nm\speed_rpm,800,1000,1200,...": make it 800,1200,1000.
    assert!(
        lines[h].starts_with("torque_nm\\speed_rpm,800,1000,1200,"),
        "{}",
        lines[h]
    );
    lines[h] = lines[h].replacen(",800,1000,1200,", ",800,1200,1000,", 1);
    let dir = tempdir();
    let map = dir.path().join("fuel_bad_axis.csv");
    write(&map, &(lines.join("\n") + "\n"));
    // The header is on line h + 1 of the file (1-based).
    let line = format!("line {}", h + 1);
    rejects_naming(
        &with_fuel_map(&map),
        &map,
        &[&line, "speed", "not strictly increasing"],
    );
}

#[test]
fn rejects_map_rows_out_of_order_naming_the_map_file_and_line() {
    // Torque rows out of order: swap the rows for 10 and 20 N m.
    let (mut lines, h) = fuel_map_lines();
    let dir = tempdir();
    assert!(lines[h + 2].starts_with("10,") && lines[h + 3].starts_with("20,"));
    lines.swap(h + 2, h + 3);
    let map2 = dir.path().join("fuel_bad_rows.csv");
    write(&map2, &(lines.join("\n") + "\n"));
    let line = format!("line {}", h + 4);
    rejects_naming(
        &with_fuel_map(&map2),
        &map2,
        &[&line, "torque", "not strictly increasing"],
    );
}

#[test]
fn rejects_a_map_with_nan_naming_the_map_file_and_line() {
    let (mut lines, h) = fuel_map_lines();
    // First data row "0,0.07477,...": its second cell becomes NaN.
    let row = h + 1;
    let mut cells: Vec<String> = lines[row].split(',').map(str::to_string).collect();
    assert_eq!(cells[0], "0");
    cells[2] = "NaN".into();
    lines[row] = cells.join(",");
    let dir = tempdir();
    let map = dir.path().join("fuel_nan.csv");
    write(&map, &(lines.join("\n") + "\n"));
    let line = format!("line {}", row + 1);
    rejects_naming(&with_fuel_map(&map), &map, &[&line, "column 3", "NaN"]);
}

#[test]
fn rejects_a_missing_map_file() {
    // A relative map path resolves against the design's folder (the temp dir), and the message
    // names the resolved path.
    let abs = format!("{}/designs/maps/mg_torque_curve.csv", root().display());
    let t = edit(&base_text(), &abs, "maps/no_such_curve.csv");
    let (dir, _path, r) = load_text(&t);
    let Err(e) = r else {
        panic!("accepted a missing map")
    };
    let msg = e.to_string();
    let want = dir.path().join("maps/no_such_curve.csv");
    assert!(msg.contains(&want.display().to_string()), "{msg}");
    assert!(msg.contains("cannot read"), "{msg}");
    // The design and the key are named with the value as written.
    assert!(msg.contains("design.toml"), "{msg}");
    assert!(
        msg.contains("machine.torque_curve = \"maps/no_such_curve.csv\""),
        "{msg}"
    );
}

#[test]
fn rejects_a_missing_design_file() {
    let dir = tempdir();
    let path = dir.path().join("nope.toml");
    let Err(e) = Design::load(&path) else {
        panic!("loaded a missing file")
    };
    let msg = e.to_string();
    assert!(
        msg.contains(&path.display().to_string()) && msg.contains("cannot read"),
        "{msg}"
    );
}

#[test]
fn explicit_variants_load_in_order_with_overrides_applied() {
    let t = format!(
        "{}\n\
         [[variants]]\nname = \"np6\"\nbattery.n_parallel = 6\nvehicle.mro_less_pack_kg = 1864.4\n\n\
         [[variants]]\nname = \"adaptive\"\necms.s = 3.0\necms.kp = 2\n\n\
         [[variants]]\n[variants.battery]\ncell_temp_c = 35.0\n[variants.engine]\nidle_speed_rpm = 900\n",
        base_text()
    );
    let (_dir, _path, r) = load_text(&t);
    let d = r.unwrap_or_else(|e| panic!("{e}"));
    let names: Vec<&str> = d.variants.iter().map(|v| v.name.as_str()).collect();
    assert_eq!(names, ["np6", "adaptive", "variant2"]);
    let base = base_design().base;
    assert_eq!(d.base, base, "variants do not change the base");
    let overrides: [&[(&str, f64)]; 3] = [
        &[
            ("battery.n_parallel", 6.0),
            ("vehicle.mro_less_pack_kg", 1864.4),
        ],
        &[("ecms.s", 3.0), ("ecms.kp", 2.0)],
        &[
            ("battery.cell_temp_c", 35.0),
            ("engine.idle_speed_rpm", 900.0),
        ],
    ];
    for (v, ov) in d.variants.iter().zip(overrides) {
        for key in Params::KEYS {
            let want = ov
                .iter()
                .find(|(k, _)| k == key)
                .map(|(_, x)| *x)
                .unwrap_or_else(|| base.get(key).unwrap());
            let got = v.params.get(key).unwrap();
            assert!(
                (got - want).abs() <= 1e-12 * want.abs().max(1.0),
                "{}: {key} = {got}, want {want}",
                v.name
            );
        }
    }
    // The overrides in SI: 35 °C = 308.15 K; 900 rpm = 94.2478 rad/s.
    assert!((d.variants[2].params.cell_temp_k - 308.15).abs() < 1e-12);
    assert!((d.variants[2].params.idle_speed_rad_s - 94.24778).abs() < 1e-5);
    assert_eq!(d.variants[0].params.n_parallel, 6.0);
    // MRO 1864.4 + 720 x 0.070 x 1.5 = 1940 kg; TM = 1940 + 25 + 0.15 (2300 - 1965) (4.13b).
    assert!((d.variants[0].params.vehicle_mass_kg() - 2015.25).abs() < 1e-9);
}

/// Physically meaningless values are refused, naming the key: an equivalence factor s <= 0
/// (discharging would earn fuel), an initial SoC outside the SoC window.
#[test]
fn rejects_a_non_positive_s_and_an_initial_soc_outside_the_window() {
    let t = base_text();
    for s in ["0.0", "-1.0"] {
        let bad = t.replacen("\ns = 2.776 ", &format!("\ns = {s} "), 1);
        assert_ne!(bad, t);
        rejects(&bad, &["ecms.s must be > 0"]);
    }
    let bad = edit(&t, "soc_initial = 0.5 ", "soc_initial = 0.05 ");
    rejects(&bad, &["battery.soc_initial", "window", "0.15", "0.95"]);
    let bad = edit(&t, "soc_initial = 0.5 ", "soc_initial = 0.97 ");
    rejects(&bad, &["battery.soc_initial", "window"]);
}

/// A design that names a `base` holds only its differences; the base's relative paths resolve
/// against the base's folder, the design's own against its folder.
#[test]
fn a_design_with_a_base_holds_only_its_differences() {
    let dir = tempdir();
    let lib = dir.path().join("lib");
    let study = dir.path().join("studies").join("mine");
    std::fs::create_dir_all(&lib).unwrap();
    std::fs::create_dir_all(&study).unwrap();
    // The base design as shipped (relative paths maps/... and ../cycles/...), in lib/.
    std::os::unix::fs::symlink(root().join("designs/maps"), lib.join("maps")).unwrap();
    std::os::unix::fs::symlink(root().join("designs/climate"), lib.join("climate")).unwrap();
    std::os::unix::fs::symlink(root().join("cycles"), dir.path().join("cycles")).unwrap();
    std::fs::copy(base_design_path(), lib.join("base.toml")).unwrap();
    std::fs::create_dir_all(study.join("own")).unwrap();
    std::fs::copy(root().join("cycles/hwfet.csv"), study.join("own/hw.csv")).unwrap();
    let path = study.join("study.toml");
    write(
        &path,
        "base = \"../../lib/base.toml\"\nname = \"mine\"\ncycle = \"own/hw.csv\"\n\
         [battery]\nn_parallel = 10\n[sweep]\n[sweep.axes]\nbattery.n_series = [96, 120]\n",
    );
    let d = Design::load(&path).unwrap_or_else(|e| panic!("{e}"));
    let base = base_design();
    assert_eq!(d.name, "mine");
    assert_eq!(d.base.n_parallel, 10.0);
    assert_eq!(d.base.n_series, base.base.n_series);
    assert_eq!(d.base.mro_less_pack_kg, base.base.mro_less_pack_kg);
    assert_eq!(d.powertrain.gear_ratios(), base.powertrain.gear_ratios());
    assert_eq!(d.cycle.as_deref(), Some(study.join("own/hw.csv").as_path()));
    let spec = hevsweep::sweep::SweepSpec::from_design(&d)
        .unwrap()
        .unwrap();
    assert_eq!(spec.axis_keys(), ["battery.n_series"]);
    assert_eq!(spec.len(), 2);

    // Without the cycle override, the base's cycle resolves against lib/.
    write(&path, "base = \"../../lib/base.toml\"\n[ecms]\ns = 2.5\n");
    let d = Design::load(&path).unwrap();
    assert_eq!(d.name, "renegade_4xe");
    assert_eq!(d.base.s, 2.5);
    let c = d.cycle.unwrap();
    assert!(
        c.ends_with("lib/../cycles/wltc_class3b.csv"),
        "{}",
        c.display()
    );
    assert!(c.is_file());

    // A missing base is named with the path it resolved to.
    write(&path, "base = \"../nope.toml\"\n");
    let e = Design::load(&path).unwrap_err().to_string();
    assert!(
        e.contains("study.toml") && e.contains("base = \"../nope.toml\""),
        "{e}"
    );
    assert!(
        e.contains(&study.join("../nope.toml").display().to_string()),
        "{e}"
    );
}

/// `[[variants]]` takes quoted dotted keys as `[sweep.axes]` does, and `[sweep.axes]` takes bare
/// dotted keys as `[[variants]]` does: both syntaxes give the same design.
#[test]
fn variants_and_axes_take_both_key_syntaxes() {
    let t = base_text();
    let (_a, _p, bare) = load_text(&format!(
        "{t}\n[[variants]]\nname = \"x\"\nbattery.n_parallel = 10\n"
    ));
    let (_b, _q, quoted) = load_text(&format!(
        "{t}\n[[variants]]\nname = \"x\"\n\"battery.n_parallel\" = 10\n"
    ));
    let (bare, quoted) = (bare.unwrap(), quoted.unwrap());
    assert_eq!(quoted.variants[0].params.n_parallel, 10.0);
    assert_eq!(bare.variants[0].params, quoted.variants[0].params);

    let axes = |keys: &str| {
        let (_d, _p, r) = load_text(&format!("{t}\n[sweep]\n[sweep.axes]\n{keys}"));
        hevsweep::sweep::SweepSpec::from_design(&r.unwrap())
            .unwrap()
            .unwrap()
    };
    let a = axes("battery.n_series = [96, 120]\nmachine.rear_final_drive_ratio = { start = 9.0, stop = 11.0, count = 3 }\n");
    let b = axes("\"battery.n_series\" = [96, 120]\n\"machine.rear_final_drive_ratio\" = { start = 9.0, stop = 11.0, count = 3 }\n");
    assert_eq!(
        a.axis_keys(),
        ["battery.n_series", "machine.rear_final_drive_ratio"]
    );
    assert_eq!(a.axis_keys(), b.axis_keys());
    assert_eq!(a.len(), 6);
    for i in 0..6 {
        assert_eq!(a.axis_values(i), b.axis_values(i));
    }
}

/// A device or a file that is not a design: a clear message, no memory filled, and nothing of
/// the file's content in the message.
#[test]
fn an_endless_or_foreign_file_is_refused_without_echoing_it() {
    let e = Design::load(Path::new("/dev/zero"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("/dev/zero") && e.contains("limit"), "{e}");
    let e = Design::load(&root().join("cycles/udds.csv"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("not valid TOML at line 1"), "{e}");
    assert!(!e.contains("speed"), "the file's first line is echoed: {e}");
}

#[test]
fn a_bad_sweep_is_an_error_of_the_design_load() {
    // [sweep] is parsed when the design loads: the error names the file and the key there, and
    // a good one is there for every later use.
    let path = root().join("designs/sweep_at_load.toml");
    let base = std::fs::read_to_string(base_design_path()).unwrap();
    let bad = format!("{base}\n[sweep]\nsampling = \"grod\"\n");
    let e = Design::parse(&path, &bad).unwrap_err().to_string();
    assert!(e.contains("sweep_at_load.toml"), "{e}");
    assert!(e.contains("sweep.sampling"), "{e}");
    let good = format!("{base}\n[sweep]\n[sweep.axes]\n\"battery.n_series\" = [96, 120]\n");
    let d = Design::parse(&path, &good).unwrap();
    let spec = d.sweep_spec.as_ref().expect("parsed at load");
    assert_eq!(spec.axis_keys(), ["battery.n_series"]);
    assert_eq!(spec.len(), 2);
}

/// The library prints nothing: a design's warnings (here a 1 kg glider) go to the program's
/// sink (`hevsweep::warn`), which the CLI prints and a library caller may collect.
#[test]
fn design_warnings_go_to_the_sink() {
    let dir = tempdir();
    let path = dir.path().join("light.toml");
    write(
        &path,
        &format!(
            "base = \"{}\"\n[vehicle]\nmro_less_pack_kg = 1.0\n",
            base_design_path().display()
        ),
    );
    let heard = std::sync::Arc::new(std::sync::Mutex::new(Vec::<String>::new()));
    let h = heard.clone();
    hevsweep::warn::set_sink(Some(std::sync::Arc::new(move |w: &str| {
        h.lock().unwrap().push(w.to_string())
    })));
    Design::load(&path).unwrap();
    hevsweep::warn::set_sink(None);
    let heard = heard.lock().unwrap();
    assert!(
        heard
            .iter()
            .any(|w| w.starts_with(&path.display().to_string())
                && w.contains("vehicle.mro_less_pack_kg = 1")),
        "{heard:?}"
    );
}
