//! The DP controller (src/dp.rs): against brute force over every control sequence of a tiny
//! problem, against the ECMS at the same final SoC, the level-set boundary, and its design keys.

mod common;

use common::*;
use hevsweep::config::{Controller, DpOptions};
use hevsweep::cpu;
use hevsweep::cycle::{Cycle, StepInput};
use hevsweep::design::Powertrain;
use hevsweep::dp;
use hevsweep::ecms::{self, State, VariantConsts};
use hevsweep::params::Params;

// `held_design()` (tests/common): the pack held at battery.cell_temp_c and the one-state cell,
// the DP's own model, whose state is the SoC and the engine's alone (docs/MODEL.md "Dynamic
// programming"), so that its optimum can be held to brute force and to the ECMS.

/// The first `n` samples of a cycle.
fn head(c: &Cycle, n: usize) -> Cycle {
    Cycle {
        name: format!("{}_head{n}", c.name),
        time_s: c.time_s[..n].to_vec(),
        speed_mps: c.speed_mps[..n].to_vec(),
        grade: c.grade[..n].to_vec(),
        phase: c.phase.get(..n).map(<[u32]>::to_vec).unwrap_or_default(),
    }
}

/// A cycle from speeds (km/h) at 1 s.
fn trace_kmh(v: &[f64]) -> Cycle {
    let mut text = String::from("time_s,speed_kmh\n");
    for (i, x) in v.iter().enumerate() {
        text.push_str(&format!("{i},{x}\n"));
    }
    Cycle::parse("tiny", &text).unwrap()
}

/// The least cost over every control sequence (each step: every candidate feasible from the
/// exact state), with SoC_end >= target; the cost is the DP's stage cost (fuel, start penalty,
/// aging price). Returns (cost, final SoC) of the best, or None when no sequence reaches target.
fn brute_force(
    pt: &Powertrain,
    p: &Params,
    vc: &VariantConsts,
    steps: &[StepInput],
    st: State,
    target: f64,
) -> Option<(f64, f64)> {
    let Some((inp, rest)) = steps.split_first() else {
        return (st.soc >= target).then_some((0.0, st.soc));
    };
    let sc = ecms::step_consts(pt, p, vc, inp, &st);
    let mut best: Option<(f64, f64)> = None;
    for index in 0..sc.n_candidates {
        let c = ecms::evaluate(pt, p, vc, &sc, inp, &st, index, false, f64::INFINITY);
        if !c.feasible {
            continue;
        }
        let start = c.gear > 0 && !st.engine_on;
        let cost = c.mdot_gps * inp.dt_s
            + if start { p.start_penalty_g } else { 0.0 }
            + p.alpha_g_per_ah * c.sigma * (c.i_a.abs() / p.n_parallel) * inp.dt_s / 3600.0;
        let next = State {
            soc: c.soc_next,
            engine_on: c.gear > 0,
            distance_m: st.distance_m + inp.v_mps * inp.dt_s,
            ..st
        };
        if let Some((rest_cost, soc)) = brute_force(pt, p, vc, rest, next, target) {
            if best.is_none_or(|(b, _)| cost + rest_cost < b) {
                best = Some((cost + rest_cost, soc));
            }
        }
    }
    best
}

/// The base powertrain with 3 splits (u = -1, 0, 1): 19 traction candidates, 3 braking.
fn tiny_powertrain() -> Powertrain {
    let mut pt = held_design().powertrain;
    pt = pt.clone().with_n_split(3).unwrap();
    pt
}

/// Five steps at 40 to 50 km/h: two accelerating, a cruise, two braking. Every gear is a choice
/// and u = -1 charges, so about 19^3 x 3^2 = 62,000 sequences differ in fuel and SoC.
fn tiny_cycle() -> Cycle {
    trace_kmh(&[40.0, 45.0, 50.0, 50.0, 45.0, 40.0])
}

#[test]
fn dp_equals_brute_force_on_a_tiny_problem() {
    let pt = tiny_powertrain();
    let d = held_design();
    // A start penalty and an aging price, so that the engine layer and the aging term of the
    // cost both matter.
    let cycle = tiny_cycle();
    let steps = cycle.step_inputs();
    let p = params_with(
        &d.base,
        &[
            ("engine.start_penalty_g", 0.4),
            ("ecms.alpha_g_per_ah", 50.0),
        ],
    );
    let vc = VariantConsts::new(&p, cycle.distance_m());
    for target in [p.soc_initial - 1e-3, p.soc_initial, p.soc_initial + 2e-4] {
        let brute = brute_force(&pt, &p, &vc, &steps, State::initial(&p), target)
            .expect("a sequence reaches the target");
        // A fine grid over a narrow range around the start: the interpolation error is then far
        // below the gap between sequences.
        let opts = DpOptions {
            soc_points: 4001,
            soc_range: Some((p.soc_initial - 0.004, p.soc_initial + 0.004)),
            soc_target: None,
        };
        let (end, decisions) =
            dp::solve_variant(&pt, &p, &steps, cycle.distance_m(), &opts, target);
        assert_eq!(decisions.len(), steps.len());
        assert_eq!(end.acc.unmet_steps, 0);
        // The DP's own sequence is one of the brute force's: its cost is at least the least.
        let dp_cost = end.acc.fuel_g + p.alpha_g_per_ah * end.acc.ah_eff_cell;
        assert!(
            (dp_cost - brute.0).abs() <= 1e-6 * brute.0.max(1.0),
            "target {target}: DP {dp_cost} g, brute force {} g",
            brute.0
        );
        assert!(
            end.state.soc >= target - 2e-6,
            "{} < {target}",
            end.state.soc
        );
    }
}

#[test]
fn dp_never_burns_more_than_the_ecms_at_the_same_final_soc() {
    let d = held_design();
    let pt = &d.powertrain;
    // The low phase of WLTC class 3b cut to its first 300 s, for three packs and two aging
    // weights.
    let cycle = head(&wltc3b(), 301);
    let steps = cycle.step_inputs();
    for sets in [
        vec![],
        vec![("battery.n_parallel", 6.0)],
        vec![("battery.n_parallel", 18.0), ("ecms.alpha_g_per_ah", 100.0)],
    ] {
        let p = params_with(&d.base, &sets);
        let ecms_end = cpu::run_batch(pt, &[p], &cycle).remove(0);
        // 2.5e-5 SoC between points, below the 1e-4 to 1e-3 a step moves: coarser grids are off
        // by up to 1 % on so short a cycle (docs/VALIDATION.md).
        let opts = DpOptions {
            soc_points: 1601,
            soc_range: Some((p.soc_initial - 0.02, p.soc_initial + 0.02)),
            soc_target: None,
        };
        let (dp_end, _) = dp::solve_variant(
            pt,
            &p,
            &steps,
            cycle.distance_m(),
            &opts,
            ecms_end.state.soc,
        );
        let cost = |e: &cpu::RunEnd| e.acc.fuel_g + p.alpha_g_per_ah * e.acc.ah_eff_cell;
        let (c_dp, c_ecms) = (cost(&dp_end), cost(&ecms_end));
        // Within the grid's spacing of the ECMS's final SoC.
        assert!(
            dp_end.state.soc >= ecms_end.state.soc - 2.5e-5,
            "{sets:?}: DP ends at {}, ECMS at {}",
            dp_end.state.soc,
            ecms_end.state.soc
        );
        assert!(
            c_dp <= c_ecms * (1.0 + 1e-3),
            "{sets:?}: DP {c_dp} g against ECMS {c_ecms} g"
        );
    }
}

#[test]
fn the_level_set_keeps_a_barely_reachable_target_feasible() {
    // A target just below the most charge the cycle can put in: a penalty-free level set must
    // still find the charging path, and a target above it returns the path of most charge.
    let pt = tiny_powertrain();
    let d = held_design();
    let cycle = tiny_cycle();
    let steps = cycle.step_inputs();
    let p = d.base;
    let vc = VariantConsts::new(&p, cycle.distance_m());
    // The most charge: brute force on -SoC_end (target far below, cost = -soc via a search).
    fn max_soc(
        pt: &Powertrain,
        p: &Params,
        vc: &VariantConsts,
        steps: &[StepInput],
        st: State,
    ) -> f64 {
        let Some((inp, rest)) = steps.split_first() else {
            return st.soc;
        };
        let sc = ecms::step_consts(pt, p, vc, inp, &st);
        (0..sc.n_candidates)
            .filter_map(|i| {
                let c = ecms::evaluate(pt, p, vc, &sc, inp, &st, i, false, f64::INFINITY);
                c.feasible.then(|| {
                    let next = State {
                        soc: c.soc_next,
                        engine_on: c.gear > 0,
                        distance_m: st.distance_m + inp.v_mps * inp.dt_s,
                        ..st
                    };
                    max_soc(pt, p, vc, rest, next)
                })
            })
            .fold(f64::NEG_INFINITY, f64::max)
    }
    let top = max_soc(&pt, &p, &vc, &steps, State::initial(&p));
    assert!(top > p.soc_initial + 1e-4, "the cycle can charge: {top}");
    let opts = DpOptions {
        soc_points: 4001,
        soc_range: Some((p.soc_initial - 0.004, p.soc_initial + 0.004)),
        soc_target: None,
    };
    let spacing = 0.008 / 4000.0;
    let near = top - 3.0 * spacing;
    let (end, _) = dp::solve_variant(&pt, &p, &steps, cycle.distance_m(), &opts, near);
    assert!(
        end.state.soc >= near - spacing,
        "{} < {near}",
        end.state.soc
    );
    let brute = brute_force(&pt, &p, &vc, &steps, State::initial(&p), near).unwrap();
    assert!(
        end.acc.fuel_g <= brute.0 * (1.0 + 1e-3) + 1e-9,
        "{} vs {}",
        end.acc.fuel_g,
        brute.0
    );
    // Unreachable: the least violation, i.e. the most charge.
    let (end, _) = dp::solve_variant(&pt, &p, &steps, cycle.distance_m(), &opts, top + 0.01);
    assert!(
        (end.state.soc - top).abs() <= spacing,
        "{} vs the most charge {top}",
        end.state.soc
    );
}

#[test]
fn the_dp_grid_is_consistent_across_ranges() {
    // The same nodes through two ranges (0.001 apart from 0.15 over the whole window, and from
    // 0.45 over [0.45, 0.55]) give the same result when the optimum stays inside the narrow one.
    let d = held_design();
    let cycle = head(&wltc3b(), 201);
    let p = d.base;
    let steps = cycle.step_inputs();
    let whole = DpOptions {
        soc_points: 801,
        soc_range: None,
        soc_target: None,
    };
    let narrow = DpOptions {
        soc_points: 101,
        soc_range: Some((0.45, 0.55)),
        soc_target: None,
    };
    assert_eq!((p.soc_min, p.soc_max), (0.15, 0.95));
    let a = dp::run_variant(&d.powertrain, &p, &steps, cycle.distance_m(), &whole);
    let b = dp::run_variant(&d.powertrain, &p, &steps, cycle.distance_m(), &narrow);
    assert!(
        (a.acc.fuel_g - b.acc.fuel_g).abs() <= 1e-9 * a.acc.fuel_g.max(1.0),
        "{} vs {}",
        a.acc.fuel_g,
        b.acc.fuel_g
    );
    assert!(a.state.soc >= p.soc_initial - 1e-3);
}

#[test]
fn controller_keys_are_read_and_bad_ones_refused() {
    let text = std::fs::read_to_string(base_design_path()).unwrap();
    let path = root().join("designs/dp_test.toml");
    let ok = format!("{text}\n[controller]\nkind = \"dp\"\nsoc_points = 51\nsoc_grid_min = 0.3\nsoc_grid_max = 0.7\n");
    let d = hevsweep::design::Design::parse(&path, &ok).unwrap();
    assert_eq!(d.controller.kind, Controller::Dp);
    assert_eq!(d.controller.dp.soc_points, 51);
    assert_eq!(d.controller.dp.soc_range, Some((0.3, 0.7)));
    assert_eq!(held_design().controller.kind, Controller::Ecms);
    for (extra, word) in [
        ("kind = \"pmp\"", "controller.kind"),
        ("soc_points = 2", "controller.soc_points"),
        ("soc_points = 1.5", "controller.soc_points"),
        ("soc_grid_min = 0.3", "soc_grid_max go together"),
        (
            "soc_grid_min = 0.7\nsoc_grid_max = 0.3",
            "controller.soc_grid_min",
        ),
        (
            "soc_grid_min = -0.1\nsoc_grid_max = 0.3",
            "controller.soc_grid_min",
        ),
        ("grid = 3", "controller.grid"),
    ] {
        let bad = format!("{text}\n[controller]\n{extra}\n");
        let e = hevsweep::design::Design::parse(&path, &bad)
            .unwrap_err()
            .to_string();
        assert!(e.contains("dp_test.toml"), "no file in: {e}");
        assert!(e.contains(word), "no {word} in: {e}");
    }
}

#[test]
fn the_shared_evaluation_is_the_ecms_evaluation() {
    // The DP evaluates a candidate's SoC-free part once per step (`ecms::drive`) and its battery
    // at each grid point (`ecms::complete`, with the state's fields set on the step's constants):
    // the same numbers, bit for bit, as `ecms::evaluate` at that state, for every candidate of
    // every step, at SoCs across the window and both engine states, with an aging price.
    let d = held_design();
    let pt = &d.powertrain;
    let p = params_with(&d.base, &[("ecms.alpha_g_per_ah", 100.0)]);
    let cycle = shipped_cycle("hwfet.csv");
    let vc = VariantConsts::new(&p, cycle.distance_m());
    let mut checked = 0;
    for (k, inp) in cycle.step_inputs().iter().enumerate() {
        let st0 = State {
            soc: 0.5,
            engine_on: false,
            distance_m: 10.0 * k as f64,
            ..State::initial(&p)
        };
        let sc0 = ecms::step_consts(pt, &p, &vc, inp, &st0);
        for soc in [0.151, 0.5, 0.949] {
            for engine_on in [false, true] {
                let st = State {
                    soc,
                    engine_on,
                    ..st0
                };
                let sc = ecms::step_consts(pt, &p, &vc, inp, &st);
                let mut shared = sc0;
                shared.set_state(pt, &p, &vc, &st, inp.dt_s);
                for index in 0..sc.n_candidates {
                    let want =
                        ecms::evaluate(pt, &p, &vc, &sc, inp, &st, index, false, f64::INFINITY);
                    match ecms::drive(pt, &p, &sc0, inp, index) {
                        Some(dr) => {
                            let got =
                                ecms::complete(&dr, &p, &vc, &shared, &st, inp.dt_s, f64::INFINITY);
                            assert_eq!(got, want, "step {k}, SoC {soc}, candidate {index}");
                            checked += 1;
                        }
                        None => {
                            assert!(
                                !want.feasible && want.t_wh == f64::NEG_INFINITY,
                                "step {k}: {index}"
                            )
                        }
                    }
                }
            }
        }
    }
    assert!(checked > 100_000, "{checked}");
}

#[test]
fn a_target_soc_below_the_start_lets_the_dp_deplete_to_it() {
    // With SoC_end >= 0.48 instead of >= 0.5 the DP may spend 0.02 of the pack: it ends within
    // the grid spacing above 0.48, and burns less than charge-sustaining by about that charge's
    // worth of fuel (positive, and below what the ECMS's price s would give it: the DP spends the
    // charge where it saves most).
    let d = held_design();
    let pt = &d.powertrain;
    let cycle = head(&wltc3b(), 601);
    let steps = cycle.step_inputs();
    let p = d.base;
    let mut opts = DpOptions {
        soc_points: 801,
        soc_range: Some((0.45, 0.55)),
        soc_target: None,
    };
    let cs = dp::run_variant(pt, &p, &steps, cycle.distance_m(), &opts);
    opts.soc_target = Some(0.48);
    assert_eq!(opts.target(&p), 0.48);
    let cd = dp::run_variant(pt, &p, &steps, cycle.distance_m(), &opts);
    let spacing = 0.1 / 800.0;
    assert!(cs.state.soc >= 0.5 - spacing, "{}", cs.state.soc);
    assert!(
        cd.state.soc >= 0.48 - spacing && cd.state.soc < 0.48 + 0.002,
        "{}",
        cd.state.soc
    );
    assert!(
        cd.acc.fuel_g < cs.acc.fuel_g,
        "{} vs {}",
        cd.acc.fuel_g,
        cs.acc.fuel_g
    );
    // The charge spent, priced at the design's s, bounds the saving from below: the optimum
    // uses it at least as well as a constant price would.
    let e_j = 0.02 * p.pack_capacity_ah() * 3600.0 * p.n_series * 3.28;
    let at_s = d.base.s * e_j / p.fuel_lhv_j_per_g;
    let saved = cs.acc.fuel_g - cd.acc.fuel_g;
    assert!(saved > 0.5 * at_s, "saved {saved} g, priced {at_s} g");
    // The key and its checks.
    let text = std::fs::read_to_string(base_design_path()).unwrap();
    let path = root().join("designs/dp_test.toml");
    let ok = format!("{text}\n[controller]\nkind = \"dp\"\nsoc_target = 0.4\n");
    let dd = hevsweep::design::Design::parse(&path, &ok).unwrap();
    assert_eq!(dd.controller.dp.soc_target, Some(0.4));
    let bad = format!("{text}\n[controller]\nsoc_target = 1.4\n");
    let e = hevsweep::design::Design::parse(&path, &bad)
        .unwrap_err()
        .to_string();
    assert!(e.contains("controller.soc_target"), "{e}");
}

#[test]
fn the_simulator_runs_the_controller_it_is_given() {
    use hevsweep::config::ControllerSettings;
    use hevsweep::simulator::{RunOptions, Simulator};
    let d = held_design();
    let c = head(&wltc3b(), 120);
    let mut q = d.base;
    q.n_parallel = 8.0;
    let ps = [d.base, q];
    let pt = &d.powertrain;
    let opts = DpOptions {
        soc_points: 101,
        ..DpOptions::default()
    };
    let ctl = |kind| ControllerSettings { kind, dp: opts };
    let ecms = cpu::run_batch(pt, &ps, &c);
    let dp_ends = dp::run_batch(pt, &ps, &c, &opts);
    // The two controllers end differently here, so each comparison below can fail.
    assert_ne!(ecms[0].acc.fuel_g, dp_ends[0].acc.fuel_g);

    let s = Simulator::cpu().with_controller(ctl(Controller::Ecms));
    let run = s.run(pt, &ps, &c, RunOptions::default()).unwrap();
    assert_eq!(run.ends, ecms);
    assert!(run.decisions.is_none());
    assert!(s.beside(pt).is_none());
    // Recorded: one decision per step and variant, and the same ends.
    let rec = s.run(pt, &ps, &c, RunOptions { record: true }).unwrap();
    assert_eq!(rec.ends, ecms);
    assert_eq!(rec.decisions.unwrap().len(), ps.len() * c.steps());
    // The trace ends where the run does.
    let (steps, end) = s.trace(pt, &ps[1], &c).unwrap();
    assert_eq!(steps.len(), c.steps());
    assert_eq!(end, ecms[1]);

    let s = Simulator::cpu().with_controller(ctl(Controller::Dp));
    assert_eq!(
        s.run(pt, &ps, &c, RunOptions::default()).unwrap().ends,
        dp_ends
    );
    let mut seg = s.segment(pt);
    assert_eq!(seg(&ps, &c).unwrap(), dp_ends);
    // The DP's trace replays its decisions in f64 (`cpu::replay_variant`).
    let traced = s.trace(pt, &ps[0], &c).unwrap().1.acc.fuel_g;
    assert!(close(traced, dp_ends[0].acc.fuel_g, 1e-9, 1.0), "{traced}");

    // Both: the ECMS as the segment, the DP beside it on the same path.
    let s = Simulator::cpu().with_controller(ctl(Controller::Both));
    assert_eq!(s.segment(pt)(&ps, &c).unwrap(), ecms);
    let mut beside = s.beside(pt).expect("both runs the DP beside the ECMS");
    assert_eq!(beside(&ps, &c).unwrap(), dp_ends);
    assert_eq!(s.backend_name(), "cpu");
    assert_eq!(s.device_batch(c.steps()), 0);
}

/// A DP state with no feasible candidate takes the ECMS's unmet fallback alone, not the ECMS's
/// floor stage (docs/MODEL.md): at 5 km/h from SoC_min, where every candidate would sink below
/// the grid, each step is unmet with the saturated candidate, and the run and the replay of its
/// own decisions (what `trace` prints) agree to the byte.
#[test]
fn dp_at_the_floor_takes_the_unmet_fallback_and_replays_it() {
    let d = design_with(&[("battery.soc_initial", 0.15)]);
    let p = d.variants[0].params;
    let cycle = Cycle::constant("walk", 1.0, 21, 5.0 / 3.6);
    let steps = cycle.step_inputs();
    let opts = DpOptions {
        soc_points: 101,
        ..DpOptions::default()
    };
    let (end, decisions) = dp::solve_variant(
        &d.powertrain,
        &p,
        &steps,
        cycle.distance_m(),
        &opts,
        opts.target(&p),
    );
    assert_eq!(end.acc.unmet_steps, 20);
    let (rows, replayed) = cpu::replay_variant(&d.powertrain, &p, &cycle, &decisions).unwrap();
    assert_eq!(replayed, end, "the trace of a DP run is that run");
    // Each step's candidate is the saturated fallback's at the SoC before it (the most wheel
    // torque: the engine's state does not enter that choice), not the floor stage's.
    let vc = VariantConsts::new(&p, cycle.distance_m());
    let mut floor_differs = 0;
    for (r, inp) in rows.iter().zip(&steps) {
        let st = State {
            soc: r.soc_before,
            ..r.before
        };
        let want = ecms::unmet_decision(&d.powertrain, &p, &vc, inp, &st);
        assert!(r.unmet);
        assert_eq!(r.choice.index, want.index, "t = {}", r.t_s);
        assert_eq!(
            (r.choice.soc_next, r.choice.mdot_gps),
            (want.soc_next, want.mdot_gps)
        );
        // The floor stage takes a candidate in its plain form, the fallback in its saturated one.
        let (ecms_choice, ecms_unmet) = cpu::decide(&d.powertrain, &p, &vc, inp, &st);
        assert!(
            !ecms_unmet,
            "the ECMS follows the trace under the floor rule here"
        );
        floor_differs += (ecms_choice.mdot_gps != want.mdot_gps) as usize;
    }
    assert!(
        floor_differs > 0,
        "the case does not tell the two stages apart"
    );
}

/// The backward pass's exact cuts (docs/MODEL.md (D.7) to (D.9)) skip only candidates that
/// cannot change a grid point's J or psi: on seeded random variants (the aging price and the
/// start penalty on, so that the severity's cut and the engine layer are taken too), on a coarse
/// and a fine grid and a narrow one whose window the candidates leave, with a target that
/// binds, the cut DP's decisions and run end are those of the one that evaluates every
/// candidate, to the bit.
#[test]
fn dp_cuts_change_no_decision() {
    let d = base_design();
    let pt = &d.powertrain;
    let cycle = wltc_cut(240, "wltc_head240");
    let steps = cycle.step_inputs();
    let mut ps: Vec<Params> = hevsweep::gpu::sample::random_variants(&d.base, 3, 7)
        .into_iter()
        .map(|v| v.params)
        .collect();
    ps.push(params_with(
        &d.base,
        &[
            ("engine.start_penalty_g", 0.4),
            ("ecms.alpha_g_per_ah", 100.0),
        ],
    ));
    ps.push(params_with(&d.base, &[("ecms.alpha_g_per_ah", 30.0)]));
    let grids = [
        (201, None),
        (801, None),
        (
            101,
            Some((d.base.soc_initial - 0.01, d.base.soc_initial + 0.01)),
        ),
    ];
    let mut cases = 0;
    for p in &ps {
        for (points, range) in grids {
            let opts = DpOptions {
                soc_points: points,
                soc_range: range,
                soc_target: None,
            };
            for target in [opts.target(p), opts.target(p) + 2e-3] {
                let args = (pt, p, &steps[..], cycle.distance_m(), &opts, target);
                let cut = dp::solve_variant(args.0, args.1, args.2, args.3, args.4, args.5);
                let all =
                    dp::solve_variant_exhaustive(args.0, args.1, args.2, args.3, args.4, args.5);
                assert_eq!(cut.1, all.1, "decisions, {points} points, target {target}");
                assert_eq!(cut.0, all.0, "run end, {points} points, target {target}");
                cases += 1;
            }
        }
    }
    assert_eq!(cases, ps.len() * grids.len() * 2);
}

/// A batch's variants solved side by side (a thread each, `dp::run_batch_recorded`) give each
/// variant's own run end and decisions, in the batch's order, as it gives alone.
#[test]
fn a_batch_side_by_side_is_its_variants_alone() {
    let d = base_design();
    let pt = &d.powertrain;
    let cycle = wltc_cut(300, "wltc_head300");
    let steps = cycle.step_inputs();
    let mut ps: Vec<Params> = hevsweep::gpu::sample::random_variants(&d.base, 5, 11)
        .into_iter()
        .map(|v| v.params)
        .collect();
    ps.push(params_with(&d.base, &[("engine.start_penalty_g", 0.4)]));
    let opts = DpOptions {
        soc_points: 101,
        soc_range: None,
        soc_target: None,
    };
    let (ends, decisions) = dp::run_batch_recorded(pt, &ps, &cycle, &opts);
    assert_eq!(ends.len(), ps.len());
    assert_eq!(decisions.len(), ps.len() * steps.len());
    for (v, p) in ps.iter().enumerate() {
        let (end, dec) =
            dp::solve_variant(pt, p, &steps, cycle.distance_m(), &opts, opts.target(p));
        assert_eq!(ends[v], end, "variant {v}: run end");
        assert_eq!(
            &decisions[v * steps.len()..(v + 1) * steps.len()],
            &dec[..],
            "variant {v}: decisions"
        );
    }
    // The variants differ: a batch that returned one variant's run for all would fail above.
    assert!(ends.windows(2).any(|w| w[0] != w[1]));
}
