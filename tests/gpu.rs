//! The GPU path against the f64 CPU path, and the WGSL against naga.
//!
//! The tests that need an adapter (any, lavapipe included) are `#[ignore]`d, so that a plain
//! `cargo test` counts them as ignored, not passed; `cargo test -- --ignored` runs them, and
//! there a missing adapter is a failure. scripts/test.sh runs them where it finds an adapter, and
//! always with HEVSWEEP_REQUIRE_GPU=1 (set by .ci/run). The naga checks need no adapter.

mod common;

use std::path::Path;
use std::sync::Mutex;

use hevsweep::compare::{self as validate, compare, Report};
use hevsweep::cpu;
use hevsweep::cycle::Cycle;
use hevsweep::design::{Design, Powertrain, Variant};
use hevsweep::gpu::sample::random_variants;
use hevsweep::gpu::shader;
use hevsweep::gpu::{Fault, Gpu, GpuConfig, OnFailure};
use hevsweep::params::Params;
use hevsweep::simulator::{Engine, Fallback, RunOptions, Simulator};

/// lavapipe uses every core for one dispatch: GPU tests take turns, so that their timings (and
/// the adaptive chunk sizes) are not skewed by each other.
static DEVICE_TURN: Mutex<()> = Mutex::new(());

fn design() -> Design {
    Design::load(Path::new("designs/renegade_4xe.toml")).expect("base design loads")
}

fn cycle(name: &str) -> Cycle {
    Cycle::load(&Path::new("cycles").join(format!("{name}.csv"))).expect("cycle loads")
}

/// The first `n` samples of a cycle.
fn cut(c: &Cycle, n: usize) -> Cycle {
    Cycle {
        name: format!("{}_first{n}", c.name),
        time_s: c.time_s[..n].to_vec(),
        speed_mps: c.speed_mps[..n].to_vec(),
        grade: c.grade[..n].to_vec(),
        phase: Vec::new(),
    }
}

/// Opens a device with `config`; no adapter fails the test (it runs only when asked for, with
/// `--ignored`). Some, always: the callers' `let Some(..) else` stays for their early returns.
fn gpu_or_skip(test: &str, config: GpuConfig) -> Option<Gpu> {
    match Gpu::open(hevsweep::gpu::Want::Any, config) {
        Ok(Some(g)) => {
            eprintln!("{test}: adapter {}", g.adapter.describe());
            Some(g)
        }
        Ok(None) => panic!("{test}: no GPU adapter found (not even lavapipe)"),
        Err(e) => panic!("{test}: an adapter exists but the device failed to open: {e}"),
    }
}

/// `gpu_or_skip` and this test's turn on the device (held while the guard lives).
fn device(test: &str, config: GpuConfig) -> Option<(Gpu, std::sync::MutexGuard<'static, ()>)> {
    let gpu = gpu_or_skip(test, config)?;
    Some((gpu, DEVICE_TURN.lock().unwrap_or_else(|e| e.into_inner())))
}

fn run_both(gpu: &Gpu, pt: &Powertrain, vars: &[Variant], c: &Cycle, record: bool) -> Report {
    let (r, t) = validate::validate(gpu, pt, vars, c, record).expect("gpu run");
    eprintln!("{}", r.table());
    eprintln!("cpu {:.2} s, gpu {:.2} s", t.cpu_s, t.gpu_s);
    r
}

fn assert_passed(r: &Report) {
    assert!(
        r.passed(),
        "{} failed:\n{}",
        r.cycle,
        r.failures().join("\n")
    );
}

// ---------------------------------------------------------------------------------------------
// naga: every kernel parses and validates, and the WGSL structs have the Rust sizes.

fn parse_and_validate(name: &str) -> (naga::Module, naga::valid::ModuleInfo) {
    let src = shader::assemble(name).unwrap_or_else(|e| panic!("{e}"));
    let module = naga::front::wgsl::parse_str(&src)
        .unwrap_or_else(|e| panic!("{name}: {}", e.emit_to_string(&src)));
    let info = naga::valid::Validator::new(
        naga::valid::ValidationFlags::all(),
        naga::valid::Capabilities::empty(),
    )
    .validate(&module)
    .unwrap_or_else(|e| panic!("{name}: {}", e.emit_to_string(&src)));
    (module, info)
}

#[test]
fn every_shader_validates_with_naga() {
    for (kernel, entry) in shader::KERNELS {
        let (module, _) = parse_and_validate(kernel);
        assert!(
            module.entry_points.iter().any(|e| e.name == *entry),
            "{kernel}: no entry point {entry}"
        );
    }
    // Every shared file is pulled in by some kernel (none lies unchecked).
    for (name, _) in shader::SOURCES {
        let used = shader::KERNELS.iter().any(|(k, _)| {
            k == name
                || shader::assemble(k)
                    .unwrap()
                    .contains(&format!("// ---- begin {name}\n"))
        });
        assert!(used, "{name} is included by no kernel");
    }
}

/// A host struct shared with WGSL: its name, size and `FIELDS` (member names and offsets).
type RustLayout = (&'static str, usize, &'static [(&'static str, usize)]);

/// Every host struct shared with WGSL.
fn rust_layouts() -> Vec<RustLayout> {
    use hevsweep::layout::*;
    use std::mem::size_of;
    vec![
        ("GpuCurve1", size_of::<GpuCurve1>(), GpuCurve1::FIELDS),
        ("GpuGrid2", size_of::<GpuGrid2>(), GpuGrid2::FIELDS),
        ("GpuCellR", size_of::<GpuCellR>(), GpuCellR::FIELDS),
        ("GpuTables", size_of::<GpuTables>(), GpuTables::FIELDS),
        ("GpuStep", size_of::<GpuStep>(), GpuStep::FIELDS),
        ("GpuParams", size_of::<GpuParams>(), GpuParams::FIELDS),
        ("GpuState", size_of::<GpuState>(), GpuState::FIELDS),
        ("GpuAccum", size_of::<GpuAccum>(), GpuAccum::FIELDS),
        ("GpuChunk", size_of::<GpuChunk>(), GpuChunk::FIELDS),
        ("GpuDpGrid", size_of::<GpuDpGrid>(), GpuDpGrid::FIELDS),
    ]
}

/// The WGSL struct `name` of `module` against its Rust twin: equal sizes, members packed (4-byte
/// scalars or 16-byte-multiple structs, so offsets never skip), and the same members (name and
/// offset) in the same order, padding (`_pad...`, spelt out per member in WGSL, one array in a
/// generated Rust struct) aside. Equal sizes and offsets alone would not catch two f32 members
/// swapped on one side.
fn compare_layout(
    module: &naga::Module,
    name: &str,
    size: usize,
    rust: &[(&str, usize)],
) -> Result<(), String> {
    let mut layouter = naga::proc::Layouter::default();
    layouter.update(module.to_ctx()).unwrap();
    let (h, ty) = module
        .types
        .iter()
        .find(|(_, t)| t.name.as_deref() == Some(name))
        .ok_or_else(|| format!("WGSL has no struct {name}"))?;
    if layouter[h].size as usize != size {
        return Err(format!(
            "{name}: WGSL size {} vs Rust size {size} (a member added on one side only, or the \
             WGSL padding to resize)",
            layouter[h].size
        ));
    }
    let naga::TypeInner::Struct { members, .. } = &ty.inner else {
        return Err(format!("{name} is not a struct"));
    };
    let mut at = 0;
    for m in members {
        if m.offset != at {
            return Err(format!(
                "{name}.{:?}: WGSL offset {} skips",
                m.name, m.offset
            ));
        }
        at += layouter[m.ty].size;
    }
    let wgsl: Vec<(String, usize)> = members
        .iter()
        .map(|m| (m.name.clone().unwrap_or_default(), m.offset as usize))
        .filter(|(n, _)| !n.starts_with("_pad"))
        .collect();
    let rust: Vec<(String, usize)> = rust
        .iter()
        .filter(|(n, _)| !n.starts_with("_pad"))
        .map(|(n, o)| (n.to_string(), *o))
        .collect();
    if wgsl != rust {
        return Err(format!(
            "{name}: members (name, offset), WGSL vs Rust:\n{wgsl:?}\n{rust:?}"
        ));
    }
    Ok(())
}

#[test]
fn layouts_match_naga() {
    // The DP kernel includes the step kernel whole: every shared struct is in it.
    let (module, _) = parse_and_validate(shader::DP_STEP);
    for (name, size, fields) in rust_layouts() {
        compare_layout(&module, name, size, fields).unwrap_or_else(|e| panic!("{e}"));
    }
    // The generated structs: the parameters in `Params` order at the head of `GpuParams`.
    let head: Vec<&str> = hevsweep::layout::GpuParams::FIELDS
        .iter()
        .take(hevsweep::layout::GPU_PARAMS_FIELDS)
        .map(|(n, _)| *n)
        .collect();
    assert_eq!(head, hevsweep::params::Params::FIELDS);
}

#[test]
fn the_layout_check_catches_a_swap_and_a_member_more() {
    // layout.wgsl with two f32 members of GpuParams swapped, and with one member more at the
    // head of GpuParams and at the end of GpuAccum.
    let src = shader::assemble(shader::DP_STEP).unwrap();
    let swap = "    soc_min: f32,\n    soc_max: f32,\n";
    assert!(src.contains(swap));
    let swapped = src.replace(swap, "    soc_max: f32,\n    soc_min: f32,\n");
    let head = "struct GpuParams {\n";
    let more_params = src.replacen(head, &format!("{head}    extra: f32,\n"), 1);
    let start = src.find("struct GpuAccum {").unwrap();
    let end = start + src[start..].find("\n}").unwrap();
    let more_accum = format!("{}\n    extra: u32,{}", &src[..end], &src[end..]);
    let params = rust_layouts()[5];
    let accum = rust_layouts()[7];
    for (text, (name, size, fields), what) in [
        (&swapped, params, "soc_max".to_string()),
        (&more_params, params, format!("size {}", params.1 + 4)),
        (&more_accum, accum, format!("size {}", accum.1 + 4)),
    ] {
        let module = naga::front::wgsl::parse_str(text).unwrap();
        let e = compare_layout(&module, name, size, fields).unwrap_err();
        assert!(e.contains(name) && e.contains(&what), "{e}");
    }
}

// ---------------------------------------------------------------------------------------------
// CPU against GPU

/// 500 seeded random variants (n_series 96..144, n_parallel 8..16, both final drives, s 2..4,
/// alpha 0..2, SoC_0 0.3..0.9, cell 10..45 °C) over the first 1000 s of WLTC class 3b and over
/// UDDS, each within the tolerances of `validate`; decisions compared on the WLTC part.
#[test]
#[ignore = "needs a GPU adapter (lavapipe will do): cargo test -- --ignored, as scripts/test.sh does where one is found"]
fn random_variants_match_cpu_on_two_cycles() {
    let Some((gpu, _turn)) = device(
        "random_variants_match_cpu_on_two_cycles",
        GpuConfig::default(),
    ) else {
        return;
    };
    let d = design();
    let vars = random_variants(&d.base, 500, 2024);
    let r = run_both(
        &gpu,
        &d.powertrain,
        &vars,
        &cut(&cycle("wltc_class3b"), 1001),
        true,
    );
    assert_passed(&r);
    let dec = r.decisions.as_ref().unwrap();
    assert!(
        dec.differ * 1000 < dec.steps,
        "more than 0.1 % of the decisions differ: {dec:?}"
    );
    let r = run_both(&gpu, &d.powertrain, &vars, &cycle("udds"), false);
    assert_passed(&r);
}

/// The device twice, with the kernels' cuts (the default) and without them (`search_cuts =
/// false`: every candidate in index order), and the device turn.
fn with_and_without_cuts(test: &str) -> Option<(Gpu, Gpu, std::sync::MutexGuard<'static, ()>)> {
    let (cut, turn) = device(test, GpuConfig::default())?;
    let full = Gpu::open_any(GpuConfig {
        search_cuts: false,
        ..GpuConfig::default()
    })
    .unwrap();
    Some((cut, full, turn))
}

/// The step kernel's cuts (the running least H against the bounds from the fuel's floor lines,
/// the efficiency's ceiling and the priced electricity; the last engaged choice first) leave
/// every decision as the search over every candidate in index order gives it, to the bit, and
/// the totals within validate's tolerances (the two pipelines are compiled apart, so their f32
/// roundings of the same decisions may differ in the last bits): random variants (aging priced
/// on most), one of them from SoC_min (the floor and fallback stages), one with a start
/// penalty, over WLTC and UDDS.
#[test]
#[ignore = "needs a GPU adapter (lavapipe will do): cargo test -- --ignored, as scripts/test.sh does where one is found"]
fn the_kernel_cuts_keep_every_decision() {
    let Some((cut_gpu, full_gpu, _turn)) =
        with_and_without_cuts("the_kernel_cuts_keep_every_decision")
    else {
        return;
    };
    let d = design();
    let mut vars = random_variants(&d.base, 96, 31);
    vars[0].params.soc_initial = vars[0].params.soc_min;
    vars[1].params.start_penalty_g = 0.4;
    vars[2].params.alpha_g_per_ah = 0.0;
    let params: Vec<Params> = vars.iter().map(|v| v.params).collect();
    for c in [cut(&cycle("wltc_class3b"), 900), cycle("udds")] {
        let cut_run = cut_gpu
            .run(&d.powertrain, &params, &c, true, OnFailure::Error)
            .unwrap();
        let full_run = full_gpu
            .run(&d.powertrain, &params, &c, true, OnFailure::Error)
            .unwrap();
        assert_eq!(cut_run.decisions, full_run.decisions, "{}", c.name);
        let cut_rows = validate::outcomes(&d.powertrain, &vars, &c, &cut_run.ends);
        let full_rows = validate::outcomes(&d.powertrain, &vars, &c, &full_run.ends);
        assert_passed(&compare(&c.name, &full_rows, &cut_rows));
    }
}

/// The DP kernel's cuts (the lines below J and psi over a point's SoC window, the bounds on a
/// candidate's current: MODEL.md (D.7) to (D.9) in f32 with their margins) leave the backward
/// pass's tables, and so every forward decision, as the loop over every candidate gives them:
/// random variants (aging priced on most), one with a start penalty (two engine layers), one from
/// SoC_min, over the start of WLTC and over the extra-high end, on a coarse and a narrow grid.
#[test]
#[ignore = "needs a GPU adapter (lavapipe will do): cargo test -- --ignored, as scripts/test.sh does where one is found"]
fn the_dp_kernel_cuts_keep_every_decision() {
    let Some((cut_gpu, full_gpu, _turn)) =
        with_and_without_cuts("the_dp_kernel_cuts_keep_every_decision")
    else {
        return;
    };
    let d = design();
    let mut vars = random_variants(&d.base, 6, 17);
    vars[0].params.soc_initial = vars[0].params.soc_min;
    vars[1].params.start_penalty_g = 0.4;
    vars[2].params.alpha_g_per_ah = 0.0;
    let params: Vec<Params> = vars.iter().map(|v| v.params).collect();
    let w = cycle("wltc_class3b");
    let tail = Cycle {
        name: "wltc_class3b_last300".into(),
        time_s: w.time_s[1500..]
            .iter()
            .map(|t| t - w.time_s[1500])
            .collect(),
        speed_mps: w.speed_mps[1500..].to_vec(),
        grade: w.grade[1500..].to_vec(),
        phase: w.phase[1500..].to_vec(),
    };
    let grids = [
        (101, None),
        (
            61,
            Some((d.base.soc_initial - 0.02, d.base.soc_initial + 0.02)),
        ),
    ];
    let (mut decided, mut expected) = (0, 0);
    for c in [cut(&w, 300), tail] {
        for (points, range) in grids {
            let opts = hevsweep::config::DpOptions {
                soc_points: points,
                soc_range: range,
                soc_target: None,
            };
            let a = cut_gpu
                .run_dp(&d.powertrain, &params, &c, &opts, true, OnFailure::Error)
                .unwrap();
            let b = full_gpu
                .run_dp(&d.powertrain, &params, &c, &opts, true, OnFailure::Error)
                .unwrap();
            assert_eq!(a.decisions, b.decisions, "{}, {points} points", c.name);
            for (x, y) in a.ends.iter().zip(&b.ends) {
                assert_eq!(x.acc, y.acc, "{}, {points} points", c.name);
                assert_eq!(x.state, y.state, "{}, {points} points", c.name);
            }
            decided += a.decisions.as_ref().map_or(0, |v| v.len());
            expected += params.len() * c.step_inputs().len();
        }
    }
    assert_eq!(decided, expected);
}

/// Several batches (forced small) of several chunks each give bit-for-bit the results of one
/// batch with the same chunks, and match the CPU path.
#[test]
#[ignore = "needs a GPU adapter (lavapipe will do): cargo test -- --ignored, as scripts/test.sh does where one is found"]
fn batches_and_chunks_do_not_change_results() {
    let small = GpuConfig {
        max_batch: Some(48),
        chunk_steps: Some(37),
        ..GpuConfig::default()
    };
    let Some((gpu, _turn)) = device("batches_and_chunks_do_not_change_results", small) else {
        return;
    };
    let d = design();
    let c = cut(&cycle("wltc_class3b"), 400);
    let vars = random_variants(&d.base, 130, 5);
    let params: Vec<Params> = vars.iter().map(|v| v.params).collect();
    let before = gpu.counters();
    let many = gpu
        .run(&d.powertrain, &params, &c, true, OnFailure::Error)
        .unwrap();
    assert_eq!(many.stats.batches, 3);
    assert_eq!(many.stats.batch_size, 48);
    assert_eq!(
        many.stats.bound,
        Some(hevsweep::gpu::sizing::Bound::MaxBatch)
    );
    assert_eq!(many.stats.dispatches, 3 * 11, "{:?}", many.stats);
    // The device's counters saw the same batches and dispatches, each of its batch's variants
    // (48, 48 and 34), and the host waited on it for some of the run.
    let done = gpu.counters().since(&before);
    assert_eq!((done.batches, done.dispatches), (3, 33), "{done:?}");
    assert_eq!(done.variant_dispatches, 11 * 130);
    assert!(done.host_wait_s > 0.0 && done.host_wait_s == many.stats.host_wait_s);
    let one_gpu = Gpu::open_any(GpuConfig {
        max_batch: None,
        ..small
    })
    .unwrap();
    let one = one_gpu
        .run(&d.powertrain, &params, &c, true, OnFailure::Error)
        .unwrap();
    assert_eq!(one.stats.batches, 1);
    assert_eq!(many.ends, one.ends);
    assert_eq!(many.decisions, one.decisions);
    let cpu_rows = validate::outcomes(
        &d.powertrain,
        &vars,
        &c,
        &cpu::run_batch(&d.powertrain, &params, &c),
    );
    let gpu_rows = validate::outcomes(&d.powertrain, &vars, &c, &many.ends);
    assert_passed(&compare(&c.name, &cpu_rows, &gpu_rows));
}

/// More than 65,535 workgroups: the grid spills into its second dimension and the variant index
/// is computed from both. Workgroups of 2 (a config knob) keep the batch within lavapipe's
/// 128 MiB bindings; a 3-sample cycle and a coarse control grid keep it fast. Every variant,
/// the far end included, matches the CPU path.
#[test]
#[ignore = "needs a GPU adapter (lavapipe will do): cargo test -- --ignored, as scripts/test.sh does where one is found"]
fn variants_past_65535_workgroups() {
    let cfg = GpuConfig {
        workgroup_size: 2,
        ..GpuConfig::default()
    };
    let Some((gpu, _turn)) = device("variants_past_65535_workgroups", cfg) else {
        return;
    };
    let max_dim = gpu.limits().max_compute_workgroups_per_dimension as usize;
    let n = max_dim * 2 + 101;
    let mut d = design();
    d.powertrain = d.powertrain.clone().with_n_split(3).unwrap();
    let two = d.powertrain.gear_ratios()[..2].to_vec();
    d.powertrain = d.powertrain.clone().with_gear_ratios(two).unwrap();
    let c = Cycle {
        name: "three_samples".into(),
        time_s: vec![0.0, 1.0, 2.0],
        speed_mps: vec![4.0, 5.0, 5.5],
        grade: vec![0.0, 0.02, 0.0],
        phase: Vec::new(),
    };
    let vars = random_variants(&d.base, n, 99);
    let params: Vec<Params> = vars.iter().map(|v| v.params).collect();
    assert_eq!(gpu.batch_size(n, c.steps(), false), n, "one batch");
    let out = gpu
        .run(&d.powertrain, &params, &c, false, OnFailure::Error)
        .unwrap();
    assert_eq!(out.stats.grid, (max_dim as u32, 2), "{:?}", out.stats);
    let cpu_ends = cpu::run_batch(&d.powertrain, &params, &c);
    let far = n - 1;
    eprintln!(
        "variant {far}: cpu soc {:.6} fuel {:.6} g, gpu soc {:.6} fuel {:.6} g",
        cpu_ends[far].state.soc,
        cpu_ends[far].acc.fuel_g,
        out.ends[far].state.soc,
        out.ends[far].acc.fuel_g
    );
    let cpu_rows = validate::outcomes(&d.powertrain, &vars, &c, &cpu_ends);
    let gpu_rows = validate::outcomes(&d.powertrain, &vars, &c, &out.ends);
    // The far end alone, then all.
    let r = compare(&c.name, &cpu_rows[far..], &gpu_rows[far..]);
    assert_passed(&r);
    let r = compare(&c.name, &cpu_rows, &gpu_rows);
    eprintln!("{}", r.table());
    assert_passed(&r);
}

/// A failed dispatch (a destroyed buffer) and a lost device are errors with a message; with
/// `OnFailure::Cpu` the batch is rerun on the CPU path and gives its results exactly.
#[test]
#[ignore = "needs a GPU adapter (lavapipe will do): cargo test -- --ignored, as scripts/test.sh does where one is found"]
fn gpu_failures_are_errors_or_cpu_reruns() {
    let d = design();
    let c = cut(&cycle("wltc_class3b"), 200);
    let vars = random_variants(&d.base, 20, 3);
    let params: Vec<Params> = vars.iter().map(|v| v.params).collect();
    let cpu_ends = cpu::run_batch(&d.powertrain, &params, &c);
    for fault in [Fault::DestroyStateBuffer, Fault::LoseDevice] {
        let cfg = GpuConfig {
            chunk_steps: Some(50),
            fault: Some(fault),
            ..GpuConfig::default()
        };
        let Some((gpu, _turn)) = device("gpu_failures_are_errors_or_cpu_reruns", cfg) else {
            return;
        };
        let err = gpu
            .run(&d.powertrain, &params, &c, false, OnFailure::Error)
            .expect_err("an injected fault must fail the run");
        let msg = err.to_string();
        eprintln!("{fault:?}: {msg}");
        assert!(msg.starts_with("gpu: "), "{msg}");
        // A fresh device for the auto-mode run (the lost one stays lost).
        let gpu = Gpu::open_any(cfg).unwrap();
        let rerun = |vs: &[Params]| (cpu::run_batch(&d.powertrain, vs, &c), Vec::new());
        let out = gpu
            .run(&d.powertrain, &params, &c, false, OnFailure::Rerun(&rerun))
            .unwrap();
        assert_eq!(out.stats.cpu_fallback_batches, 1, "{fault:?}");
        assert_eq!(out.stats.failures.len(), 1);
        assert_eq!(out.stats.reruns, vec![0..params.len()]);
        assert_eq!(out.ends, cpu_ends, "{fault:?}: the rerun is the CPU path's");
        // The rerun as the simulator's `--backend auto` policy: the CPU path's ends, and the
        // failure as a warning of the run (handed to the sink, printed by nobody here).
        let sim = Simulator::new(Engine::Gpu(Gpu::open_any(cfg).unwrap(), Fallback::Cpu));
        let heard = std::sync::Arc::new(std::sync::Mutex::new(Vec::<String>::new()));
        let h = heard.clone();
        let sim = sim.with_warnings(std::sync::Arc::new(move |w: &str| {
            h.lock().unwrap().push(w.to_string())
        }));
        let run = sim
            .run(&d.powertrain, &params, &c, RunOptions::default())
            .unwrap();
        assert_eq!(run.ends, cpu_ends, "{fault:?}: the simulator's rerun");
        assert_eq!(run.warnings.len(), 1, "{:?}", run.warnings);
        assert!(
            run.warnings[0].ends_with(&format!(
                "rerunning variants 0..{} on the CPU path",
                params.len()
            )),
            "{}",
            run.warnings[0]
        );
        assert_eq!(*heard.lock().unwrap(), run.warnings);
    }
}

/// Ten repetitions of WLTC class 3b (18,009 steps): the per-chunk partial sums folded into f64
/// keep the totals as close to the f64 path as over one repetition (no drift with cycle length).
/// Every column is within its tolerance, unmet_steps equal included: variants that end riding
/// the SoC_min boundary take the same candidate on both paths there under the floor rule
/// (docs/MODEL.md "SoC window"), whichever side of the floor the last 1e-7 of their SoC is on.
#[test]
#[ignore = "needs a GPU adapter (lavapipe will do): cargo test -- --ignored, as scripts/test.sh does where one is found"]
fn long_cycles_do_not_drift() {
    let Some((gpu, _turn)) = device("long_cycles_do_not_drift", GpuConfig::default()) else {
        return;
    };
    let d = design();
    let base = cycle("wltc_class3b");
    let vars = random_variants(&d.base, 24, 11);
    let one = run_both(&gpu, &d.powertrain, &vars, &base, false);
    assert_passed(&one);
    let ten_cycle = base.repeat(10);
    let params: Vec<Params> = vars.iter().map(|v| v.params).collect();
    let cpu_ends = cpu::run_batch(&d.powertrain, &params, &ten_cycle);
    let gpu_ends = gpu
        .run(&d.powertrain, &params, &ten_cycle, false, OnFailure::Error)
        .unwrap()
        .ends;
    let cpu_rows = validate::outcomes(&d.powertrain, &vars, &ten_cycle, &cpu_ends);
    let gpu_rows = validate::outcomes(&d.powertrain, &vars, &ten_cycle, &gpu_ends);
    let ten = compare(&ten_cycle.name, &cpu_rows, &gpu_rows);
    eprintln!("{}", ten.table());
    assert_passed(&ten);
    // The set must hold variants that ride the floor, or the unmet check above proves nothing.
    let riding = cpu_ends
        .iter()
        .zip(&params)
        .filter(|(c, p)| c.state.soc < p.soc_min + 0.02)
        .count();
    eprintln!(
        "{riding} of {} variants end within 0.02 of SoC_min",
        params.len()
    );
    assert!(riding >= 3, "{riding}");
    for name in ["fuel_g", "elec_kwh", "ah_cell", "wheel_pos_kwh"] {
        let m = |r: &Report| r.columns.iter().find(|c| c.name == name).unwrap().median;
        eprintln!(
            "{name}: median rel diff x1 {:.3e}, x10 {:.3e}",
            m(&one),
            m(&ten)
        );
        assert!(m(&ten) < 2e-5, "{name} drifts: {:.3e}", m(&ten));
    }
}

/// At a standstill only the auxiliaries draw: the battery gives P_aux / eta_dcdc for the whole
/// cycle, on the GPU as by hand.
#[test]
#[ignore = "needs a GPU adapter (lavapipe will do): cargo test -- --ignored, as scripts/test.sh does where one is found"]
fn standstill_draws_only_the_auxiliaries() {
    let Some((gpu, _turn)) = device(
        "standstill_draws_only_the_auxiliaries",
        GpuConfig::default(),
    ) else {
        return;
    };
    let d = design();
    let c = Cycle::constant("stand", 1.0, 601, 0.0);
    let vars = random_variants(&d.base, 10, 4);
    let params: Vec<Params> = vars.iter().map(|v| v.params).collect();
    let out = gpu
        .run(&d.powertrain, &params, &c, false, OnFailure::Error)
        .unwrap();
    for (p, e) in params.iter().zip(&out.ends) {
        let hand = p.aux_power_w / p.dcdc_efficiency * 600.0;
        assert!(
            (e.acc.batt_j - hand).abs() < 1e-5 * hand,
            "{} vs {hand}",
            e.acc.batt_j
        );
        assert_eq!(e.acc.fuel_g, 0.0);
        assert_eq!(e.acc.unmet_steps, 0);
    }
}

/// The floor rule (docs/MODEL.md "SoC window") on both paths: from SoC_min at standstill and at
/// 5 km/h (where the machine cannot return what the auxiliaries draw), no candidate keeps the
/// floor; both paths take, step for step, the candidate ending highest, no step is unmet, and
/// the SoC sinks below SoC_min alike.
#[test]
#[ignore = "needs a GPU adapter (lavapipe will do): cargo test -- --ignored, as scripts/test.sh does where one is found"]
fn the_floor_rule_matches_on_both_paths() {
    let Some((gpu, _turn)) = device("the_floor_rule_matches_on_both_paths", GpuConfig::default())
    else {
        return;
    };
    let d = design();
    let mut vars = random_variants(&d.base, 8, 5);
    for v in &mut vars {
        v.params.soc_initial = v.params.soc_min;
    }
    let params: Vec<Params> = vars.iter().map(|v| v.params).collect();
    for c in [
        Cycle::constant("stand", 1.0, 61, 0.0),
        Cycle::constant("walk", 1.0, 61, 5.0 / 3.6),
    ] {
        let out = gpu
            .run(&d.powertrain, &params, &c, true, OnFailure::Error)
            .unwrap();
        let decisions = out.decisions.unwrap();
        for (k, (p, g)) in params.iter().zip(&out.ends).enumerate() {
            let (rows, e) = cpu::trace_variant(&d.powertrain, p, &c);
            assert_eq!(e.acc.unmet_steps, 0, "{} variant {k}", c.name);
            assert_eq!(g.acc.unmet_steps, 0, "{} variant {k}", c.name);
            assert!(e.state.soc < p.soc_min, "{} variant {k}", c.name);
            assert!(
                (g.state.soc - e.state.soc).abs() < 1e-6,
                "{} variant {k}: soc {} vs {}",
                c.name,
                g.state.soc,
                e.state.soc
            );
            let mine = &decisions[k * c.steps()..(k + 1) * c.steps()];
            for (i, r) in rows.iter().enumerate() {
                assert_eq!(mine[i], r.choice.index, "{} variant {k} step {i}", c.name);
            }
            // What `trace --backend gpu` prints: the kernel's decisions replayed in f64 are the
            // CPU run, to the byte (the floor stage's candidates taken in their plain form).
            let (_, replayed) = cpu::replay_variant(&d.powertrain, p, &c, mine).unwrap();
            assert_eq!(replayed, e, "{} variant {k}: replay", c.name);
        }
    }
}

/// A synthetic trace of `n` 1-s samples over hills (grades up to +-8 %), with a launch, speeds
/// of 0 to 35 m/s and hard braking: the shipped cycles are flat.
fn hills(n: usize) -> Cycle {
    Cycle {
        name: "hills".into(),
        time_s: (0..n).map(|i| i as f64).collect(),
        speed_mps: (0..n)
            .map(|i| {
                let t = i as f64;
                (18.0 + 12.0 * (t / 37.0).sin() + 5.0 * (t / 11.0).cos()).max(0.0)
                    * (1.0 - (-t / 8.0).exp())
            })
            .collect(),
        grade: (0..n).map(|i| 0.08 * (i as f64 / 53.0).sin()).collect(),
        phase: Vec::new(),
    }
}

/// Hills: the grade term, launches and hard braking on both paths.
#[test]
#[ignore = "needs a GPU adapter (lavapipe will do): cargo test -- --ignored, as scripts/test.sh does where one is found"]
fn graded_cycle_matches_cpu() {
    let Some((gpu, _turn)) = device("graded_cycle_matches_cpu", GpuConfig::default()) else {
        return;
    };
    let d = design();
    let c = hills(400);
    let vars = random_variants(&d.base, 64, 8);
    let r = run_both(&gpu, &d.powertrain, &vars, &c, true);
    assert_passed(&r);
}

/// The command line: `devices` names the adapter, `validate` prints the comparison and exits 0.
#[test]
#[ignore = "needs a GPU adapter (lavapipe will do): cargo test -- --ignored, as scripts/test.sh does where one is found"]
fn cli_devices_and_validate() {
    let Some((_gpu, _turn)) = device("cli_devices_and_validate", GpuConfig::default()) else {
        return;
    };
    let exe = env!("CARGO_BIN_EXE_hevsweep");
    let o = std::process::Command::new(exe)
        .arg("devices")
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success() && out.contains("device type"), "{out}");
    let o = std::process::Command::new(exe)
        .args([
            "validate",
            "designs/renegade_4xe.toml",
            "--cycle",
            "cycles/hwfet.csv",
            "--random",
            "16",
        ])
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{out}\n{err}");
    // A design with a [sweep] validates its sweep's variants, the first --limit of them.
    let o = std::process::Command::new(exe)
        .args([
            "validate",
            "designs/pack_sizing_cs.toml",
            "--cycle",
            "cycles/hwfet.csv",
            "--limit",
            "6",
            "--no-decisions",
        ])
        .output()
        .unwrap();
    let sweep_out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{sweep_out}");
    assert!(sweep_out.contains("6 variants on hwfet"), "{sweep_out}");
    for want in [
        "adapter:",
        "fuel_g",
        "elec_kwh",
        "soc_final",
        "cycles_to_eol",
        "unmet_steps",
        "decisions:",
    ] {
        assert!(out.contains(want), "no {want} in:\n{out}");
    }
}

/// A study on the GPU path: calibrating s (all variants searching together on the device) brings
/// every variant within the design's tolerance, and the results agree with the same study on the
/// CPU path within the validation tolerances (calibrated s within 1 %, fuel within 0.5 %).
#[test]
#[ignore = "needs a GPU adapter (lavapipe will do): cargo test -- --ignored, as scripts/test.sh does where one is found"]
fn calibrating_study_on_the_gpu_matches_the_cpu() {
    let Some((gpu, _turn)) = device(
        "calibrating_study_on_the_gpu_matches_the_cpu",
        GpuConfig::default(),
    ) else {
        return;
    };
    use hevsweep::study::{self, StudyCycle, StudyOptions, Table};
    let text = std::fs::read_to_string("designs/renegade_4xe.toml").unwrap()
        + r#"
[sweep]
s = "calibrate"
[sweep.axes]
"battery.n_series" = [96, 120, 144]
"battery.n_parallel" = [8, 12, 16]
"machine.rear_final_drive_ratio" = [9.0, 11.0]
[sweep.calibrate]
tolerance_delta_soc = 0.003
"#;
    let d = Design::parse(Path::new("designs/gpu_study_test.toml"), &text).unwrap();
    let cycles = vec![StudyCycle {
        cycle: cut(&cycle("wltc_class3b"), 601),
        weight: 1.0,
    }];
    let dir = std::env::temp_dir().join(format!("hevsweep_gpu_study_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut tables = Vec::new();
    for backend in ["cpu", "gpu"] {
        let out = dir.join(backend);
        let mut o = StudyOptions::new(&out);
        o.quiet = true;
        o.batch_size = 7;
        o.backend = backend.into();
        let pt = d.powertrain.clone();
        let mut sim = |ps: &[Params], c: &Cycle| -> hevsweep::Result<Vec<cpu::RunEnd>> {
            if backend == "cpu" {
                Ok(cpu::run_batch(&pt, ps, c))
            } else {
                Ok(gpu.run(&pt, ps, c, false, OnFailure::Error)?.ends)
            }
        };
        let r = study::run_study(&d, &cycles, &o, &mut sim).unwrap();
        assert_eq!(r.summary.counts.not_calibrated, 0, "{backend}");
        assert!(r.summary.counts.on_front >= 1, "{backend}");
        tables.push(Table::read(&out.join("results.csv")).unwrap());
    }
    let (c, g) = (&tables[0], &tables[1]);
    assert_eq!(c.rows.len(), 18);
    assert_eq!(c.rows.len(), g.rows.len());
    let num = |t: &Table, r: usize, name: &str| -> f64 {
        t.rows[r][t.col(name).unwrap()].parse().unwrap()
    };
    for r in 0..c.rows.len() {
        assert!(num(g, r, "delta_soc").abs() <= 0.003, "row {r}");
        assert_eq!(g.rows[r][g.col("calibrated").unwrap()].to_string(), "true");
        let (sc, sg) = (num(c, r, "s"), num(g, r, "s"));
        assert!((sc - sg).abs() <= 0.01 * sc, "row {r}: s cpu {sc} gpu {sg}");
        let (fc, fg) = (num(c, r, "fuel_corr_g"), num(g, r, "fuel_corr_g"));
        assert!(
            (fc - fg).abs() <= 0.005 * fc,
            "row {r}: fuel_corr cpu {fc} gpu {fg}"
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `bench` with both paths: a CPU row and a GPU row per case, the GPU row with its setup time
/// and its ratio to the CPU row.
#[test]
#[ignore = "needs a GPU adapter (lavapipe will do): cargo test -- --ignored, as scripts/test.sh does where one is found"]
fn cli_bench_runs_both_paths() {
    let Some((_gpu, _turn)) = device("cli_bench_runs_both_paths", GpuConfig::default()) else {
        return;
    };
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_hevsweep"))
        .args([
            "bench",
            "designs/renegade_4xe.toml",
            "--cycle",
            "cycles/hwfet.csv",
            "--variants",
            "8",
            "--n-split",
            "5",
            "--runs",
            "1",
            "--json",
        ])
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{out}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let rows: Vec<serde_json::Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(rows.len(), 2, "{out}");
    assert_eq!(rows[0]["backend"], "cpu");
    assert_eq!(rows[1]["backend"], "gpu");
    assert!(rows[1]["setup_s"].as_f64().unwrap() > 0.0);
    assert_eq!(
        rows[0]["candidates_per_step"],
        rows[1]["candidates_per_step"]
    );
    let ratio = rows[1]["gpu_over_cpu"].as_f64().unwrap();
    let want = rows[1]["variant_cycles_per_s"].as_f64().unwrap()
        / rows[0]["variant_cycles_per_s"].as_f64().unwrap();
    assert!((ratio - want).abs() < 1e-9 * want);
}

/// One run of 1,000,000 variants: the batches are sized from the adapter's limits (every
/// per-variant buffer within one storage binding and the largest buffer), and every variant
/// matches the CPU path. A 3-sample cycle and a coarse control grid keep it quick.
#[test]
#[ignore = "needs a GPU adapter (lavapipe will do): cargo test -- --ignored, as scripts/test.sh does where one is found"]
fn a_million_variants_in_one_run() {
    let Some((gpu, _turn)) = device("a_million_variants_in_one_run", GpuConfig::default()) else {
        return;
    };
    let mut d = design();
    d.powertrain = d.powertrain.clone().with_n_split(3).unwrap();
    let two = d.powertrain.gear_ratios()[..2].to_vec();
    d.powertrain = d.powertrain.clone().with_gear_ratios(two).unwrap();
    let c = Cycle {
        name: "three_samples".into(),
        time_s: vec![0.0, 1.0, 2.0],
        speed_mps: vec![3.0, 4.5, 4.0],
        grade: vec![0.0, 0.01, -0.01],
        phase: Vec::new(),
    };
    let n = 1_000_000;
    let vars = random_variants(&d.base, n, 1234);
    let params: Vec<Params> = vars.iter().map(|v| v.params).collect();
    let out = gpu
        .run(&d.powertrain, &params, &c, true, OnFailure::Error)
        .unwrap();
    let l = gpu.limits();
    let bind = l.max_storage_buffer_binding_size.min(l.max_buffer_size);
    let b = out.stats.batch_size as u64;
    eprintln!("{:?}; binding {bind} bytes", out.stats);
    assert_eq!(out.ends.len(), n);
    assert_eq!(out.stats.batches, n.div_ceil(out.stats.batch_size));
    assert!(b * std::mem::size_of::<hevsweep::layout::GpuParams>() as u64 <= bind);
    assert!(b * std::mem::size_of::<hevsweep::layout::GpuAccum>() as u64 <= bind);
    let (gx, gy) = out.stats.grid;
    assert!(
        gx <= l.max_compute_workgroups_per_dimension
            && gy <= l.max_compute_workgroups_per_dimension
    );
    // Over three steps one decision moves a variant's whole result. Where the f32 kernel chose
    // another candidate than the f64 path, the two must be a near tie of H on the f64 path
    // (within 1e-6 relative: f32 cannot order them); with a million random variants about one
    // such tie is expected, and those variants are set aside. All others compare within the
    // tolerances.
    let steps = c.step_inputs();
    let gpu_dec = out.decisions.as_ref().unwrap();
    let mut ties = Vec::new();
    for (v, p) in params.iter().enumerate() {
        let vc = hevsweep::ecms::VariantConsts::new(p, c.distance_m());
        let mut st = hevsweep::ecms::State::initial(p);
        let mut acc = hevsweep::ecms::Accum::default();
        for (k, inp) in steps.iter().enumerate() {
            let (best, unmet) = hevsweep::cpu::decide(&d.powertrain, p, &vc, inp, &st);
            let gpu_choice = gpu_dec[v * steps.len() + k] & !hevsweep::run::UNMET_BIT;
            if gpu_choice != best.index {
                let sc = hevsweep::ecms::step_consts(&d.powertrain, p, &vc, inp, &st);
                let h = hevsweep::ecms::evaluate(
                    &d.powertrain,
                    p,
                    &vc,
                    &sc,
                    inp,
                    &st,
                    gpu_choice,
                    false,
                    f64::INFINITY,
                )
                .h;
                assert!(
                    (h - best.h).abs() <= 1e-6 * best.h.abs().max(1e-3),
                    "variant {v}, step {k}: the kernel chose {gpu_choice} (H {h}) over {} (H {})",
                    best.index,
                    best.h
                );
                ties.push(v);
                break;
            }
            hevsweep::ecms::apply(&d.powertrain, &best, unmet, p, inp, &mut st, &mut acc);
        }
    }
    eprintln!("near ties set aside: {ties:?}");
    assert!(ties.len() <= 10, "{} near ties", ties.len());
    let keep: Vec<usize> = (0..n).filter(|v| !ties.contains(v)).collect();
    let pick =
        |ends: &[cpu::RunEnd]| -> Vec<cpu::RunEnd> { keep.iter().map(|&v| ends[v]).collect() };
    let kept: Vec<Variant> = keep.iter().map(|&v| vars[v].clone()).collect();
    let cpu_ends = cpu::run_batch(&d.powertrain, &params, &c);
    let r = compare(
        &c.name,
        &validate::outcomes(&d.powertrain, &kept, &c, &pick(&cpu_ends)),
        &validate::outcomes(&d.powertrain, &kept, &c, &pick(&out.ends)),
    );
    assert_passed(&r);
}

/// Variants may differ in any scalar parameter: for every key of `Params::KEYS`, a variant with
/// that one parameter moved by 3 % (n_series and n_parallel by one cell, a zero to 2) runs on both
/// paths over
/// a graded synthetic trace, with aging priced and the adaptive ECMS on so that those terms
/// count too. Where the change moves the CPU result, the GPU result moves with it and stays within
/// the tolerances (a parameter the kernel took from elsewhere would not).
#[test]
#[ignore = "needs a GPU adapter (lavapipe will do): cargo test -- --ignored, as scripts/test.sh does where one is found"]
fn every_parameter_varies_per_variant() {
    let Some((gpu, _turn)) = device("every_parameter_varies_per_variant", GpuConfig::default())
    else {
        return;
    };
    let d = design();
    let c = hills(500);
    let mut base = d.base;
    base.alpha_g_per_ah = 1.0;
    base.kp = 2.0;
    base.soc_ref_end = 0.4;
    base.start_penalty_g = 0.3;
    // The lumped thermal model on, from a cold start, so that its parameters act.
    base.thermal_lumped = 1.0;
    base.ambient_k = 5.0 + 273.15;
    let mut vars = vec![Variant {
        name: "base".into(),
        params: base,
    }];
    for key in Params::KEYS {
        let v = base.get(key).unwrap();
        let mut p = base;
        let moved = match *key {
            "battery.n_series" | "battery.n_parallel" => p.set(key, v + 1.0),
            // The other throughput convention: the charge drawn only.
            "aging.throughput_directions" => p.set(key, 1.0),
            "use.charge_at_departure" => p.set(key, 1.0),
            "thermal.lumped" => p.set(key, 0.0),
            "thermal.initial_c" => p.set(key, 20.0),
            "battery.hyst_initial" => p.set(key, 0.5),
            _ if v == 0.0 => p.set(key, 2.0),
            _ => {
                p.set(key, v * 1.03) && p.validate().is_ok() || {
                    p = base;
                    p.set(key, v * 0.97)
                }
            }
        };
        assert!(moved && p.validate().is_ok(), "{key}: {:?}", p.validate());
        vars.push(Variant {
            name: key.to_string(),
            params: p,
        });
    }
    let params: Vec<Params> = vars.iter().map(|v| v.params).collect();
    let cpu_rows = validate::outcomes(
        &d.powertrain,
        &vars,
        &c,
        &cpu::run_batch(&d.powertrain, &params, &c),
    );
    let gpu_out = gpu
        .run(&d.powertrain, &params, &c, false, OnFailure::Error)
        .unwrap();
    let gpu_rows = validate::outcomes(&d.powertrain, &vars, &c, &gpu_out.ends);
    let r = compare(&c.name, &cpu_rows, &gpu_rows);
    eprintln!("{}", r.table());
    assert_passed(&r);
    // Which keys moved the run (fuel, battery energy, SoC or effective Ah) on the CPU path; each
    // of those moved the GPU run the same way.
    let sig = |o: &hevsweep::results::Outcome| [o.fuel_g, o.elec_kwh, o.soc_final, o.ah_eff_cell];
    let mut moved = Vec::new();
    let mut still = Vec::new();
    for k in 1..vars.len() {
        let (cb, ck) = (sig(&cpu_rows[0]), sig(&cpu_rows[k]));
        let (gb, gk) = (sig(&gpu_rows[0]), sig(&gpu_rows[k]));
        let cpu_delta: Vec<f64> = (0..4).map(|i| ck[i] - cb[i]).collect();
        let gpu_delta: Vec<f64> = (0..4).map(|i| gk[i] - gb[i]).collect();
        // A move is visible well above the paths' difference (medians ~1e-8 relative).
        let scale: Vec<f64> = (0..4).map(|i| 1e-6 * cb[i].abs().max(1e-3)).collect();
        if (0..4).any(|i| cpu_delta[i].abs() > 10.0 * scale[i]) {
            for i in 0..4 {
                let tol = 0.2 * cpu_delta[i].abs() + scale[i];
                assert!(
                    (gpu_delta[i] - cpu_delta[i]).abs() <= tol,
                    "{}: output {i} moved by {} on the CPU, {} on the GPU",
                    vars[k].name,
                    cpu_delta[i],
                    gpu_delta[i]
                );
            }
            moved.push(vars[k].name.clone());
        } else {
            still.push(vars[k].name.clone());
        }
    }
    eprintln!("moved the run: {moved:?}\nno visible effect on this trace: {still:?}");
    assert!(moved.len() >= 25, "only {} keys moved the run", moved.len());
}

/// `trace --backend gpu`: the kernel's recorded decisions replayed in f64 give the CPU trace's
/// decisions and quantities on the base design over WLTC class 3b (all 1800 decisions agree here,
/// docs/VALIDATION.md), and a sweep design's variant index picks that sweep variant.
#[test]
#[ignore = "needs a GPU adapter (lavapipe will do): cargo test -- --ignored, as scripts/test.sh does where one is found"]
fn cli_trace_on_the_gpu_replays_its_decisions() {
    let Some((_gpu, _turn)) = device(
        "cli_trace_on_the_gpu_replays_its_decisions",
        GpuConfig::default(),
    ) else {
        return;
    };
    let dir = std::env::temp_dir().join(format!("hevsweep_gpu_trace_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let run = |backend: &str, design: &str, variant: &str| -> Vec<csv::StringRecord> {
        let out = dir.join(format!("{backend}_{variant}.csv"));
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_hevsweep"))
            .args([
                "trace",
                design,
                "--variant",
                variant,
                "--backend",
                backend,
                "--out",
            ])
            .arg(&out)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let mut r = csv::Reader::from_path(&out).unwrap();
        let mut rows = vec![r.headers().unwrap().clone()];
        rows.extend(r.records().map(|x| x.unwrap()));
        rows
    };
    let cpu_rows = run("cpu", "designs/renegade_4xe.toml", "0");
    let gpu_rows = run("gpu", "designs/renegade_4xe.toml", "0");
    assert_eq!(cpu_rows.len(), 1801);
    assert_eq!(cpu_rows[0], gpu_rows[0]);
    let col = |name: &str| cpu_rows[0].iter().position(|h| h == name).unwrap();
    let (cand, unmet, soc) = (col("candidate"), col("unmet"), col("soc"));
    for (c, g) in cpu_rows[1..].iter().zip(&gpu_rows[1..]) {
        assert_eq!(c[cand], g[cand]);
        assert_eq!(c[unmet], g[unmet]);
        let (a, b): (f64, f64) = (c[soc].parse().unwrap(), g[soc].parse().unwrap());
        assert!((a - b).abs() < 1e-6, "soc {a} vs {b}");
    }
    // Variant 1200 of pack_sizing.toml is the sweep's variant 1200 (n_series 102, n_parallel 8,
    // rear drive 11, s 2.4), not the design's base.
    let d = Design::load(Path::new("designs/pack_sizing_cs.toml")).unwrap();
    let set = hevsweep::sweep::VariantSet::from_design(&d).unwrap();
    let p = set.params(1200);
    let rows = run("gpu", "designs/pack_sizing_cs.toml", "1200");
    let (steps, _) = cpu::trace_variant(&d.powertrain, &p, &cycle("wltc_class3b"));
    let same = steps
        .iter()
        .zip(&rows[1..])
        .filter(|(s, r)| s.choice.index.to_string() == r[cand])
        .count();
    assert!(
        same * 100 >= 99 * steps.len(),
        "{same} of {} decisions",
        steps.len()
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The cell voltage window binds on the kernel as on the CPU path: near full charge, a stop from
/// 70 km/h at 2.5 m/s^2 recovers less where the charge voltage would pass 3.6 V (the SoC window
/// opened to 0.99 so that only the voltage limits), the same decisions on both paths.
#[test]
#[ignore = "needs a GPU adapter (lavapipe will do): cargo test -- --ignored, as scripts/test.sh does where one is found"]
fn charge_voltage_limits_regeneration_on_both_paths() {
    let Some((gpu, _turn)) = device(
        "charge_voltage_limits_regeneration_on_both_paths",
        GpuConfig::default(),
    ) else {
        return;
    };
    // The one-state cell of the hand-worked tests, whose resistance rises near full: the shipped
    // cell's R0 is constant over SoC and meets 3.6 V under these pulses only above SoC 0.99.
    let d = common::held_design();
    let mut speed: Vec<f64> = (0..10)
        .map(|k| (70.0 / 3.6 - 2.5 * k as f64).max(0.0))
        .collect();
    speed.extend([0.0, 0.0]);
    let c = Cycle {
        name: "stop".into(),
        time_s: (0..speed.len()).map(|k| k as f64).collect(),
        grade: vec![0.0; speed.len()],
        speed_mps: speed,
        phase: Vec::new(),
    };
    let variant = |name: &str, soc0: f64, v_max: f64| {
        let mut p = d.base;
        for (k, v) in [
            ("battery.soc_initial", soc0),
            ("battery.soc_max", 0.99),
            ("battery.cell_v_max", v_max),
        ] {
            assert!(p.set(k, v), "{k}");
        }
        p.validate().unwrap();
        Variant {
            name: name.into(),
            params: p,
        }
    };
    let vars = vec![
        variant("full", 0.94, 3.6),
        variant("full_open", 0.94, 5.0),
        variant("mid", 0.5, 3.6),
        variant("mid_open", 0.5, 5.0),
    ];
    let r = run_both(&gpu, &d.powertrain, &vars, &c, true);
    assert_passed(&r);
    assert_eq!(r.decisions.as_ref().unwrap().differ, 0);
    let params: Vec<Params> = vars.iter().map(|v| v.params).collect();
    let out = gpu
        .run(&d.powertrain, &params, &c, false, OnFailure::Error)
        .unwrap();
    let regen: Vec<f64> = out.ends.iter().map(|e| e.acc.regen_j).collect();
    assert!(regen[0] < 0.8 * regen[1], "{regen:?}");
    assert!((regen[2] - regen[3]).abs() <= 1e-6 * regen[3], "{regen:?}");
}

// ---------------------------------------------------------------------------------------------
// The DP controller: CPU (src/dp.rs) against GPU (shaders/dp_step.wgsl)

/// The base powertrain with `n_split` splits per gear (a small candidate set keeps lavapipe fast).
fn dp_design(n_split: usize) -> Design {
    let mut d = design();
    d.powertrain = d.powertrain.clone().with_n_split(n_split).unwrap();
    d
}

fn dp_both(
    gpu: &Gpu,
    pt: &Powertrain,
    vars: &[Variant],
    c: &Cycle,
    opts: &hevsweep::config::DpOptions,
) -> Report {
    let (r, t) = validate::validate_dp(gpu, pt, vars, c, opts, true).expect("gpu dp run");
    eprintln!("{}", r.table());
    eprintln!("cpu {:.2} s, gpu {:.2} s", t.cpu_s, t.gpu_s);
    r
}

/// Seeded random variants (pack, final drives, alpha 0..2, SoC_0 0.3..0.9, cell 10..45 °C) on
/// the first 240 s of WLTC class 3b, 61 SoC points over each window: fuel within 0.5 % and the
/// final SoC within one grid spacing of the CPU's, variant by variant, and most decisions equal.
#[test]
#[ignore = "needs a GPU adapter (lavapipe will do): cargo test -- --ignored, as scripts/test.sh does where one is found"]
fn dp_matches_cpu_on_a_cut_cycle() {
    let Some((gpu, _turn)) = device("dp_matches_cpu_on_a_cut_cycle", GpuConfig::default()) else {
        return;
    };
    let d = dp_design(5);
    let vars = random_variants(&d.base, 6, 3);
    let c = cut(&cycle("wltc_class3b"), 240);
    let opts = hevsweep::config::DpOptions {
        soc_points: 61,
        soc_range: None,
        soc_target: None,
    };
    let r = dp_both(&gpu, &d.powertrain, &vars, &c, &opts);
    assert_passed(&r);
    let dd = r.decisions.expect("decisions compared");
    assert!(
        dd.differ * 20 <= dd.steps,
        "{} of {} decisions differ",
        dd.differ,
        dd.steps
    );
}

/// A start penalty (the DP's second engine layer) on UDDS's first 300 s, the grid narrowed to
/// [0.45, 0.6] around SoC_0 = 0.5: two batches of two variants and one batch of four give the
/// same results, and both match the CPU.
#[test]
#[ignore = "needs a GPU adapter (lavapipe will do): cargo test -- --ignored, as scripts/test.sh does where one is found"]
fn dp_engine_layers_and_batches_match_cpu() {
    let config = GpuConfig {
        max_batch: Some(2),
        ..GpuConfig::default()
    };
    let Some((gpu, _turn)) = device("dp_engine_layers_and_batches_match_cpu", config) else {
        return;
    };
    let one = Gpu::open(hevsweep::gpu::Want::Any, GpuConfig::default())
        .unwrap()
        .unwrap();
    let d = dp_design(3);
    let mut vars = random_variants(&d.base, 4, 11);
    for (i, v) in vars.iter_mut().enumerate() {
        v.params.start_penalty_g = 0.3 * (i + 1) as f64;
        v.params.soc_initial = 0.5;
    }
    let c = cut(&cycle("udds"), 300);
    let opts = hevsweep::config::DpOptions {
        soc_points: 121,
        soc_range: Some((0.45, 0.6)),
        soc_target: None,
    };
    let r = dp_both(&gpu, &d.powertrain, &vars, &c, &opts);
    assert_passed(&r);
    let ps: Vec<Params> = vars.iter().map(|v| v.params).collect();
    let split = gpu
        .run_dp(&d.powertrain, &ps, &c, &opts, false, OnFailure::Error)
        .unwrap();
    assert_eq!(split.stats.batches, 2);
    let whole = one
        .run_dp(&d.powertrain, &ps, &c, &opts, false, OnFailure::Error)
        .unwrap();
    assert_eq!(whole.stats.batches, 1);
    for (a, b) in split.ends.iter().zip(&whole.ends) {
        assert_eq!(a.acc, b.acc);
        assert_eq!(a.state, b.state);
    }
    // The penalty is paid: every variant starts its engine, and the CPU's starts are the GPU's.
    assert!(split.ends.iter().all(|e| e.acc.engine_starts > 0));
}

/// Tables that cannot fit one storage binding are an error naming the ways out (fewer points, the
/// CPU path), not a crash or a silent truncation.
#[test]
#[ignore = "needs a GPU adapter (lavapipe will do): cargo test -- --ignored, as scripts/test.sh does where one is found"]
fn dp_tables_too_large_for_the_device() {
    let Some((gpu, _turn)) = device("dp_tables_too_large_for_the_device", GpuConfig::default())
    else {
        return;
    };
    let d = dp_design(3);
    let c = cycle("udds");
    let opts = hevsweep::config::DpOptions {
        soc_points: 100_001,
        soc_range: None,
        soc_target: None,
    };
    let bind = gpu.limits().max_storage_buffer_binding_size;
    if hevsweep::gpu::dp::table_bytes(c.steps(), &opts, 1) <= bind {
        eprintln!(
            "dp_tables_too_large_for_the_device: SKIPPED: this adapter's binding ({bind} bytes) \
             holds the largest tables"
        );
        return;
    }
    let e = gpu
        .run_dp(&d.powertrain, &[d.base], &c, &opts, false, OnFailure::Error)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("exceed the adapter's largest storage binding"),
        "{e}"
    );
    assert!(
        e.contains("--soc-points") && e.contains("--backend cpu"),
        "{e}"
    );
}

/// Runs the hevsweep binary from the crate root with `args`; asserts success and returns stdout.
fn hevsweep_ok(args: &[&str]) -> String {
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_hevsweep"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout).to_string();
    let err = String::from_utf8_lossy(&o.stderr).to_string();
    assert!(o.status.success(), "{args:?}:\n{out}\n{err}");
    out
}

/// The DP on the GPU path from the command line: `run --backend gpu --controller dp` writes the
/// fuel of `Gpu::run_dp`, `trace --backend gpu` replays its decisions, `validate --controller dp`
/// judges it against the CPU DP (exit 0, the DP's checks in its table), and `bench --controller
/// dp` has a gpu-dp row beside the cpu-dp one.
#[test]
#[ignore = "needs a GPU adapter (lavapipe will do): cargo test -- --ignored, as scripts/test.sh does where one is found"]
fn cli_dp_on_the_gpu() {
    let Some((gpu, _turn)) = device("cli_dp_on_the_gpu", GpuConfig::default()) else {
        return;
    };
    let dir = std::env::temp_dir().join(format!("hevsweep-dp-gpu-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cyc = dir.join("cut.csv");
    let text = std::fs::read_to_string("cycles/wltc_class3b.csv").unwrap();
    let cut_text: String = text.lines().take(152).map(|l| format!("{l}\n")).collect();
    std::fs::write(&cyc, cut_text).unwrap();
    let cyc_s = cyc.to_str().unwrap();
    let dp_args = [
        "--controller",
        "dp",
        "--soc-points",
        "101",
        "--soc-grid",
        "0.45,0.55",
        "--cycle",
        cyc_s,
    ];
    let run = hevsweep_ok;
    let out_dir = dir.join("run");
    let mut a = vec!["run", "designs/renegade_4xe.toml", "--backend", "gpu"];
    a.extend(dp_args);
    a.extend(["--out", out_dir.to_str().unwrap()]);
    run(&a);
    let csv = std::fs::read_to_string(out_dir.join("results.csv")).unwrap();
    let mut lines = csv.lines();
    let head: Vec<&str> = lines.next().unwrap().split(',').collect();
    let row: Vec<&str> = lines.next().unwrap().split(',').collect();
    let fuel: f64 = row[head.iter().position(|h| *h == "fuel_g").unwrap()]
        .parse()
        .unwrap();
    let d = dp_design(design().powertrain.n_split());
    let c = Cycle::load(&cyc).unwrap();
    let opts = hevsweep::config::DpOptions {
        soc_points: 101,
        soc_range: Some((0.45, 0.55)),
        soc_target: None,
    };
    let g = gpu
        .run_dp(&d.powertrain, &[d.base], &c, &opts, false, OnFailure::Error)
        .unwrap();
    assert!(
        (fuel - g.ends[0].acc.fuel_g).abs() <= 1e-6 * fuel.max(1.0),
        "{fuel} vs {}",
        g.ends[0].acc.fuel_g
    );
    let cpu = hevsweep::dp::run_batch(&d.powertrain, &[d.base], &c, &opts);
    assert!((fuel - cpu[0].acc.fuel_g).abs() <= 0.005 * fuel, "{fuel}");

    let tr = dir.join("trace.csv");
    let mut a = vec!["trace", "designs/renegade_4xe.toml", "--backend", "gpu"];
    a.extend(dp_args);
    a.extend(["--out", tr.to_str().unwrap()]);
    run(&a);
    assert_eq!(
        std::fs::read_to_string(&tr).unwrap().lines().count(),
        c.steps() + 1
    );

    // The random variants' SoC_0 (0.3 to 0.9) inside the grid: the default, the window.
    let window_args = [
        "--controller",
        "dp",
        "--soc-points",
        "101",
        "--cycle",
        cyc_s,
    ];
    let mut a = vec!["validate", "designs/renegade_4xe.toml", "--random", "3"];
    a.extend(window_args);
    let out = run(&a);
    for want in [
        "controller: dp",
        "soc_final/spacing",
        "fuel_g",
        "decisions:",
    ] {
        assert!(out.contains(want), "no {want} in:\n{out}");
    }

    let mut a = vec![
        "bench",
        "designs/renegade_4xe.toml",
        "--variants",
        "2",
        "--n-split",
        "3",
        "--runs",
        "1",
        "--json",
    ];
    a.extend(window_args);
    let out = run(&a);
    let rows: Vec<serde_json::Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(rows.len(), 2, "{out}");
    assert_eq!(rows[0]["backend"], "cpu-dp");
    assert_eq!(rows[1]["backend"], "gpu-dp");
    // A DP row counts the backward pass's evaluations: every candidate at each of the 101 grid
    // points (one engine layer: no start penalty) of every step.
    for r in &rows {
        let f = |k: &str| r[k].as_f64().unwrap();
        let want = f("variant_cycles_per_s") * f("candidates_per_step") * f("steps") * 101.0;
        let got = f("candidate_evals_per_s");
        assert!((got - want).abs() <= 1e-9 * want, "{got} vs {want}: {r}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// The DP with a terminal SoC below the start (controller.soc_target) on the GPU path against
/// the CPU path: `validate --controller dp` within its tolerances on a cut cycle.
#[test]
#[ignore = "needs a GPU adapter (lavapipe will do): cargo test -- --ignored, as scripts/test.sh does where one is found"]
fn dp_with_a_target_soc_matches_on_both_paths() {
    if gpu_or_skip(
        "dp_with_a_target_soc_matches_on_both_paths",
        GpuConfig::default(),
    )
    .is_none()
    {
        return;
    }
    let dir = std::env::temp_dir().join(format!("hevsweep_dp_target_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("cycles/wltc_class3b.csv"),
    )
    .unwrap();
    let cut: String = text.lines().take(302).map(|l| format!("{l}\n")).collect();
    let cyc = dir.join("cut300.csv");
    std::fs::write(&cyc, cut).unwrap();
    let out = hevsweep_ok(&[
        "validate",
        "designs/renegade_4xe.toml",
        "--controller",
        "dp",
        "--soc-points",
        "201",
        "--soc-grid",
        "0.4,0.6",
        "--soc-target",
        "0.47",
        "--cycle",
        cyc.to_str().unwrap(),
        "--quiet",
    ]);
    assert!(out.contains("all columns within tolerance"), "{out}");
    // Random variants whose SoC_0 (0.3 to 0.9) lies outside the grid's range: the grid is widened
    // to hold it with headroom above the target (dp::TARGET_HEADROOM), so the charge-sustaining
    // end is reachable and both paths meet it alike.
    let out = hevsweep_ok(&[
        "validate",
        "designs/renegade_4xe.toml",
        "--controller",
        "dp",
        "--soc-points",
        "101",
        "--soc-grid",
        "0.45,0.55",
        "--random",
        "3",
        "--cycle",
        cyc.to_str().unwrap(),
        "--quiet",
    ]);
    assert!(out.contains("all columns within tolerance"), "{out}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `controller.kind = "both"` on the GPU path: a study whose ECMS rows run on the kernel and whose
/// DP runs on the DP kernel (`study::run_study_with_dp`), against the same study on the CPU path:
/// the DP's columns within validate's DP tolerances (fuel 0.5 %, final SoC within the spacing).
#[test]
#[ignore = "needs a GPU adapter (lavapipe will do): cargo test -- --ignored, as scripts/test.sh does where one is found"]
fn controller_both_on_the_gpu_matches_the_cpu_study() {
    use hevsweep::study::{self, StudyCycle, StudyOptions};
    let _turn = DEVICE_TURN.lock().unwrap_or_else(|e| e.into_inner());
    let Some(g) = gpu_or_skip(
        "controller_both_on_the_gpu_matches_the_cpu_study",
        GpuConfig::default(),
    ) else {
        return;
    };
    let base = std::fs::read_to_string("designs/renegade_4xe.toml").unwrap();
    let text = format!(
        "{base}\n[controller]\nkind = \"both\"\nsoc_points = 201\nsoc_grid_min = 0.45\nsoc_grid_max = 0.55\n\n[sweep]\nsampling = \"grid\"\n\n[sweep.axes]\n\"battery.n_parallel\" = [8.0, 16.0]\n"
    );
    let d = Design::parse(Path::new("designs/both_gpu_test.toml"), &text).unwrap();
    let cycles = vec![StudyCycle {
        cycle: cut(&cycle("wltc_class3b"), 241),
        weight: 1.0,
    }];
    let pt = d.powertrain.clone();
    let opts_dp = d.controller.dp;
    let mut rows = Vec::new();
    for gpu_path in [false, true] {
        let out =
            std::env::temp_dir().join(format!("hevsweep_both_{}_{}", std::process::id(), gpu_path));
        let _ = std::fs::remove_dir_all(&out);
        let mut o = StudyOptions::new(&out);
        o.quiet = true;
        if gpu_path {
            let mut sim =
                |ps: &[Params], c: &Cycle| Ok(g.run(&pt, ps, c, false, OnFailure::Error)?.ends);
            let mut dp_sim = |ps: &[Params], c: &Cycle| {
                Ok(g.run_dp(&pt, ps, c, &opts_dp, false, OnFailure::Error)?
                    .ends)
            };
            study::run_study_with_dp(&d, &cycles, &o, &mut sim, Some(&mut dp_sim)).unwrap();
        } else {
            let mut sim = |ps: &[Params], c: &Cycle| Ok(cpu::run_batch(&pt, ps, c));
            study::run_study(&d, &cycles, &o, &mut sim).unwrap();
        }
        let text = std::fs::read_to_string(out.join("results.csv")).unwrap();
        let mut lines = text.lines();
        let header: Vec<String> = lines.next().unwrap().split(',').map(String::from).collect();
        let body: Vec<Vec<String>> = lines
            .map(|l| l.split(',').map(String::from).collect())
            .collect();
        rows.push((header, body));
        let _ = std::fs::remove_dir_all(&out);
    }
    let (h, cpu_rows) = &rows[0];
    let (h2, gpu_rows) = &rows[1];
    assert_eq!(h, h2);
    let at = |k: &str| h.iter().position(|x| x == k).unwrap();
    assert_eq!(cpu_rows.len(), 2);
    for (a, b) in cpu_rows.iter().zip(gpu_rows) {
        let num = |r: &Vec<String>, k: &str| r[at(k)].parse::<f64>().unwrap();
        let (fa, fb) = (num(a, "fuel_dp_g"), num(b, "fuel_dp_g"));
        assert!(
            (fa - fb).abs() <= 0.005 * fa.max(1.0),
            "fuel_dp_g {fa} vs {fb}"
        );
        let spacing = 0.1 / 200.0;
        let (sa, sb) = (num(a, "soc_final_dp"), num(b, "soc_final_dp"));
        assert!((sa - sb).abs() <= spacing, "soc_final_dp {sa} vs {sb}");
        let (ga, gb) = (num(a, "dp_gap_pct"), num(b, "dp_gap_pct"));
        assert!(ga.is_finite() && gb.is_finite(), "{ga} {gb}");
        let (ea, eb) = (num(a, "fuel_g"), num(b, "fuel_g"));
        assert!(
            (ea - eb).abs() <= 0.005 * ea.max(1.0),
            "fuel_g {ea} vs {eb}"
        );
    }
}

/// The cell's dynamic states on the kernel (docs/MODEL.md (4.27) to (4.30)): a cell table with an
/// RC branch and hysteresis gives the CPU path's results within the validate tolerances on WLTC
/// class 3b, for a few pack sizes and initial states.
#[test]
#[ignore = "needs a GPU adapter (lavapipe will do): cargo test -- --ignored, as scripts/test.sh does where one is found"]
fn the_cells_dynamic_states_on_the_gpu_match_the_cpu() {
    let Some((gpu, _turn)) = device(
        "the_cells_dynamic_states_on_the_gpu_match_the_cpu",
        GpuConfig::default(),
    ) else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let d = common::design_with_dynamics(dir.path(), 0.015, 60.0, 0.018, 5.0);
    let c = cycle("wltc_class3b");
    let vars: Vec<Variant> = [(12.0, 0.0, 0.0), (8.0, 0.02, -0.5), (16.0, -0.01, 0.7)]
        .iter()
        .enumerate()
        .map(|(k, &(np, v_rc, h))| {
            let mut p = d.base;
            p.n_parallel = np;
            p.v_rc_initial_v = v_rc;
            p.hyst_initial = h;
            Variant {
                name: format!("dyn{k}"),
                params: p,
            }
        })
        .collect();
    assert_cell_states_match(&gpu, &d, &vars, &c);
}

/// The variants on both paths: every column within the validate tolerances, and the end states
/// of the cell (v_rc within 0.1 mV, h within 1e-3) and of the pack (within 0.01 K) alike.
fn assert_cell_states_match(gpu: &Gpu, d: &Design, vars: &[Variant], c: &Cycle) {
    let params: Vec<Params> = vars.iter().map(|v| v.params).collect();
    let cpu_ends = cpu::run_batch(&d.powertrain, &params, c);
    let cpu_rows = validate::outcomes(&d.powertrain, vars, c, &cpu_ends);
    let gpu_out = gpu
        .run(&d.powertrain, &params, c, false, OnFailure::Error)
        .unwrap();
    let gpu_rows = validate::outcomes(&d.powertrain, vars, c, &gpu_out.ends);
    let r = compare(&c.name, &cpu_rows, &gpu_rows);
    eprintln!("{}", r.table());
    assert_passed(&r);
    for (a, b) in cpu_ends.iter().zip(&gpu_out.ends) {
        let (x, y) = (&a.state, &b.state);
        assert!(
            (x.v_rc_v - y.v_rc_v).abs() < 1e-4,
            "{} {}",
            x.v_rc_v,
            y.v_rc_v
        );
        assert!((x.hyst - y.hyst).abs() < 1e-3, "{} {}", x.hyst, y.hyst);
        assert!(
            (x.cell_temp_k - y.cell_temp_k).abs() < 0.01,
            "{} {}",
            x.cell_temp_k,
            y.cell_temp_k
        );
    }
}

/// The shipped cell on the kernel (docs/MODEL.md (4.27) to (4.31)): its RC branch, hysteresis
/// and the resistances' temperature factor, with the lumped thermal model from a cold and a hot
/// start (the factor then moves every step), give the CPU path's results within the validate
/// tolerances on WLTC class 3b, and the same end temperature and states.
#[test]
#[ignore = "needs a GPU adapter (lavapipe will do): cargo test -- --ignored, as scripts/test.sh does where one is found"]
fn the_shipped_cell_with_its_temperature_on_the_gpu_matches_the_cpu() {
    let Some((gpu, _turn)) = device(
        "the_shipped_cell_with_its_temperature_on_the_gpu_matches_the_cpu",
        GpuConfig::default(),
    ) else {
        return;
    };
    let d = common::base_design();
    assert!(d.powertrain.cell().has_arrhenius());
    let c = cycle("wltc_class3b");
    let vars: Vec<Variant> = [(12.0, -5.0), (8.0, 40.0), (16.0, 25.0)]
        .iter()
        .enumerate()
        .map(|(k, &(np, t0_c))| {
            let mut p = d.base;
            p.n_parallel = np;
            p.thermal_lumped = 1.0;
            p.temp_initial_k = t0_c + 273.15;
            Variant {
                name: format!("warm{k}"),
                params: p,
            }
        })
        .collect();
    assert_cell_states_match(&gpu, &d, &vars, &c);
}
