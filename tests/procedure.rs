//! The WLTP procedure for off-vehicle-charging hybrids (src/procedure.rs): the utility factor, the
//! break-off rule, the weighting, the charge-sustaining correction, daily-use life, the design
//! sections, and the procedure on the GPU path against the CPU path.

mod common;

use common::*;
use hevsweep::config::{Charger, Kind, Procedure, Settings, Use};
use hevsweep::cpu::{self, RunEnd};
use hevsweep::cycle::Cycle;
use hevsweep::design::Design;
use hevsweep::ecms::Accum;
use hevsweep::model::aging;
use hevsweep::params::Params;
use hevsweep::procedure::{self, utility_factor, PhaseRecord, WltpRun};

fn cpu_sim(
    pt: &hevsweep::design::Powertrain,
) -> impl FnMut(&[Params], &Cycle) -> hevsweep::Result<Vec<RunEnd>> + '_ {
    move |ps, c| Ok(cpu::run_batch(pt, ps, c))
}

fn wltp_settings(d: &Design) -> Settings {
    let mut s = d.settings.clone();
    s.procedure.kind = Kind::Wltp;
    s
}

/// The procedure for one variant of the base design with `sets`, on the CPU path.
fn run_one(sets: &[(&str, f64)], proc: &Procedure) -> (Design, WltpRun) {
    let d = base_design();
    let p = params_with(&d.base, sets);
    let run = {
        let mut sim = cpu_sim(&d.powertrain);
        procedure::run(&[p], &wltc3b(), proc, &mut sim)
            .unwrap()
            .remove(0)
    };
    (d, run)
}

#[test]
fn utility_factor_at_hand_computed_distances() {
    // 1 - exp(-sum C_i (d/d_n)^i), evaluated independently (Python, double precision).
    for (d, dn, uf) in [
        (0.0, 800.0, 0.0),
        (10.0, 800.0, 0.2745377920234423),
        (23.266, 800.0, 0.5126331002297118),
        (50.0, 800.0, 0.7545898267421769),
        (100.0, 800.0, 0.9020750374789341),
        (800.0, 800.0, 0.9998802375068275),
        (50.0, 2200.0, 0.4347665825094901),
    ] {
        let got = utility_factor(d, dn);
        assert!(
            (got - uf).abs() < 1e-12,
            "UF({d}, {dn}) = {got}, expected {uf}"
        );
    }
    // Clamped at d_n, and never falling.
    assert_eq!(utility_factor(1500.0, 800.0), utility_factor(800.0, 800.0));
    let mut last = 0.0;
    for k in 0..=800 {
        let u = utility_factor(k as f64, 800.0);
        assert!(u >= last - 1e-15, "UF falls at {k} km");
        last = u;
    }
}

#[test]
fn phases_cut_the_cycle_into_its_steps() {
    let c = wltc3b();
    let ph = c.phases();
    assert_eq!(ph.len(), 4);
    let steps: Vec<_> = ph.iter().flat_map(|p| p.step_inputs()).collect();
    assert_eq!(steps, c.step_inputs());
    // The phase ends of GTR 15 (589, 1022, 1477, 1800 s).
    let ends: Vec<f64> = ph.iter().map(|p| *p.time_s.last().unwrap()).collect();
    assert_eq!(ends, vec![589.0, 1022.0, 1477.0, 1800.0]);
    let d: f64 = ph.iter().map(|p| p.distance_m()).sum();
    assert!((d - c.distance_m()).abs() < 1e-6);
    // Repeated: phases numbered on, 8 of them.
    let r = c.repeat(2);
    assert_eq!(r.phases().len(), 8);
    assert_eq!(r.phase_steps().last().unwrap().0, 8);
    // A cycle without the column is one phase.
    let flat = constant(10.0, 30);
    assert_eq!(flat.phases().len(), 1);
    assert_eq!(flat.phases()[0].step_inputs(), flat.step_inputs());
}

#[test]
fn bad_phase_columns_are_refused_with_the_line() {
    for (text, word) in [
        ("time_s,speed_kmh,phase\n0,0,1\n1,5,3\n", "out of order"),
        ("time_s,speed_kmh,phase\n0,0,2\n1,5,2\n", "out of order"),
        (
            "time_s,speed_kmh,phase\n0,0,1\n1,5,2\n2,0,1\n",
            "out of order",
        ),
        ("time_s,speed_kmh,phase\n0,0,0\n1,5,1\n", "whole number"),
        ("time_s,speed_kmh,phase\n0,0,1\n1,5,x\n", "whole number"),
    ] {
        let e = Cycle::parse("ph.csv", text).unwrap_err().to_string();
        assert!(
            e.contains("ph.csv") && e.contains("line") && e.contains(word),
            "{e}"
        );
    }
}

#[test]
fn the_first_fuel_burning_step_is_accumulated() {
    let d = base_design();
    // Free electricity, a gentle cruise: all electric, no fuel, fire_m stays infinite.
    let p = params_with(&d.base, &[("ecms.s", 1e-6), ("ecms.s_floor", 1e-6)]);
    let e = cpu::run_batch(&d.powertrain, &[p], &constant(8.0, 60)).remove(0);
    assert_eq!(e.acc.fuel_g, 0.0);
    assert!(e.acc.fire_m.is_infinite());
    // Dear electricity: the engine fires, and fire_m is the distance before that step.
    let p = params_with(&d.base, &[("ecms.s", 20.0)]);
    let c = wltc3b();
    let (steps, end) = cpu::trace_variant(&d.powertrain, &p, &c);
    let first = steps.iter().position(|s| s.choice.mdot_gps > 0.0).unwrap();
    let before: f64 = steps[..first]
        .iter()
        .map(|s| s.input.v_mps * s.input.dt_s)
        .sum();
    assert!((end.acc.fire_m - before).abs() < 1e-9);
    assert_eq!(Accum::default().fire_m, f64::INFINITY);
}

#[test]
fn break_off_rule_on_small_base_and_big_packs() {
    let mut proc = wltp_settings(&base_design()).procedure;
    // Tiny pack (2.3 Ah x 120 s, 0.9 kWh): cycle 1 depletes it, cycle 2 confirms.
    let (_, tiny) = run_one(&[("battery.n_parallel", 1.0)], &proc);
    assert_eq!(tiny.confirmation, Some(2));
    assert_eq!(tiny.n_cd_cycles(), 1);
    // The base pack (10.75 kWh): two CD cycles, the third confirms.
    let (_, base) = run_one(&[], &proc);
    assert_eq!(base.confirmation, Some(3));
    assert_eq!(base.n_cd_cycles(), 2);
    // A pack three times the base: more cycles.
    let (_, big) = run_one(&[("battery.n_parallel", 36.0)], &proc);
    assert!(big.n_cd_cycles() >= 5, "{}", big.n_cd_cycles());
    // Every cycle before the confirmation has REEC >= 0.04, the confirmation one below.
    for r in [&tiny, &base, &big] {
        let k = r.confirmation.unwrap();
        for c in 1..=k {
            let (de, ec) =
                r.cd.iter()
                    .filter(|x| x.cycle == c)
                    .fold((0.0, 0.0), |(a, b), x| (a + x.batt_j, b + x.wheel_pos_j));
            let reec = procedure::reec(de, ec);
            assert_eq!(
                reec < procedure::REEC_BREAK_OFF,
                c == k,
                "cycle {c}: {reec}"
            );
        }
        assert_eq!(r.cycles_driven(), k);
        assert_eq!(r.cd.len(), 4 * k as usize);
    }
    // The big pack with a cap of 2 cycles: capped and flagged, never an endless run.
    proc.max_cd_cycles = 2;
    let (d, capped) = run_one(&[("battery.n_parallel", 36.0)], &proc);
    assert_eq!(capped.confirmation, None);
    assert_eq!(capped.cycles_driven(), 2);
    assert_eq!(capped.n_cd_cycles(), 2);
    let mut s = wltp_settings(&d);
    s.procedure = proc;
    let f = procedure::figures(&d.powertrain, &capped, &s, d.s_price, wltc3b().distance_m());
    assert!(f.cd_capped);
}

#[test]
fn weighted_values_come_from_the_phase_figures() {
    let d = base_design();
    let s = wltp_settings(&d);
    let (_, run) = run_one(&[], &s.procedure);
    let c = wltc3b();
    let f = procedure::figures(&d.powertrain, &run, &s, d.s_price, c.distance_m());
    // The telescoping sum: the phases' UF weights add up to UF(R_CDC).
    assert!((f.uf_cd - utility_factor(f.r_cdc_km, s.procedure.dn_km)).abs() < 1e-12);
    assert!((f.r_cdc_km - 2.0 * c.distance_m() / 1000.0).abs() < 1e-9);
    // Recomputed here from the per-phase figures.
    let p = &run.params;
    let rho = p.fuel_density_kg_per_l * 1000.0;
    let cs_km = c.distance_m() / 1000.0;
    let fc_cs = f.fuel_cs_corr_g / rho * 100.0 / cs_km;
    let co2_cs = f.fuel_cs_corr_g * 3.17 / cs_km;
    let (mut d_km, mut prev, mut fc, mut co2, mut usum, mut cd_fuel) =
        (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    for r in run.cd.iter().filter(|r| r.cycle <= 2) {
        let km = r.distance_m / 1000.0;
        d_km += km;
        let u = utility_factor(d_km, 800.0);
        let w = u - prev;
        prev = u;
        usum += w;
        fc += w * (r.fuel_g / rho * 100.0 / km);
        co2 += w * (r.fuel_g * 3.17 / km);
        cd_fuel += r.fuel_g;
    }
    fc += (1.0 - usum) * fc_cs;
    co2 += (1.0 - usum) * co2_cs;
    assert!((f.fc_weighted_l_per_100km - fc).abs() < 1e-9);
    assert!((f.co2_weighted_g_per_km - co2).abs() < 1e-9);
    assert!((f.fc_cs_l_per_100km - fc_cs).abs() < 1e-12);
    // EAER from the CS and the mean CD CO2.
    let co2_cd = cd_fuel * 3.17 / f.r_cdc_km;
    let eaer = (co2_cs - co2_cd) / co2_cs * f.r_cdc_km;
    assert!((f.eaer_km - eaer).abs() < 1e-9);
    // Sanity of the physics: the AER ends inside the CD range, EAER between AER and R_CDC, the
    // weighted fuel below the CS fuel, and the grid energy above the battery energy it restores.
    assert!(f.aer_km > 0.0 && f.aer_km <= f.eaer_km && f.eaer_km <= f.r_cdc_km);
    assert!(f.fc_weighted_l_per_100km < f.fc_cs_l_per_100km);
    let de: f64 = run.cd.iter().map(|r| r.batt_j).sum::<f64>() / 3.6e6;
    assert!(
        f.e_ac_kwh > de && f.e_ac_kwh < de / 0.8,
        "{} {de}",
        f.e_ac_kwh
    );
    // The CS test is calibrated, and the CD test starts full.
    assert!(run.calibrated);
    assert!((run.cs.state.soc - s.procedure.soc_cs).abs() <= 0.002);
    assert!(run.cd[0].soc_end < p.soc_max);
}

#[test]
fn cs_correction_follows_the_threshold() {
    let lhv = 42_700.0;
    // 1000 g of fuel = 42.7 MJ; 0.5 % of it is 213.5 kJ.
    assert_eq!(
        procedure::cs_corrected_fuel_g(1000.0, 200e3, 4, 2.5, lhv),
        1000.0
    );
    let c = procedure::cs_corrected_fuel_g(1000.0, 300e3, 4, 2.5, lhv);
    assert!((c - (1000.0 + 2.5 * 300e3 / lhv)).abs() < 1e-9);
    // Charge put into the pack is taken off; two phases allow 1.5 %.
    let c = procedure::cs_corrected_fuel_g(1000.0, -700e3, 2, 2.5, lhv);
    assert!((c - (1000.0 - 2.5 * 700e3 / lhv)).abs() < 1e-9);
    assert_eq!(
        procedure::cs_corrected_fuel_g(1000.0, -600e3, 2, 2.5, lhv),
        1000.0
    );
}

/// A hand-made run of variant `p`: one CD phase of 10 km (0.2 effective cell Ah, SoC 0.95 ->
/// 0.5, at 25 °C), and a CS test of 0.05 effective Ah and `cs_fuel_g` of fuel.
fn hand_run(p: Params, cs_fuel_g: f64) -> WltpRun {
    WltpRun {
        params: p,
        cs: RunEnd {
            acc: Accum {
                ah_eff_cell: 0.05,
                fuel_g: cs_fuel_g,
                ..Accum::default()
            },
            state: hevsweep::ecms::State::initial(&p),
        },
        calibrated: true,
        iterations: 3,
        cd: vec![PhaseRecord {
            cycle: 1,
            phase: 1,
            distance_m: 10_000.0,
            fuel_g: 0.0,
            batt_j: 1.0,
            wheel_pos_j: 1.0,
            e_cycle_j: 1.0,
            ah_eff_cell: 0.2,
            soc_end: 0.5,
            fire_m: f64::INFINITY,
            unmet_steps: 0,
            temp_ks: 298.15 * 600.0,
            time_s: 600.0,
            temp_peak_k: 298.15,
            end: hevsweep::ecms::State::initial(&p),
        }],
        phases_per_cycle: 1,
        confirmation: None,
    }
}

#[test]
fn daily_use_life_hand_worked() {
    // The one-state cell: the charger's current by hand from its resistance columns.
    let d = held_design();
    let mut p = d.base;
    p.charger_power_kw = 2.5;
    // The pack held at battery.cell_temp_c (the climate's temperatures: the next test).
    p.thermal_lumped = 0.0;
    // One CD phase of 10 km: 0.2 effective cell Ah, SoC 0.95 -> 0.5; CS: 0.05 Ah per 20 km.
    let run = hand_run(p, 0.0);
    assert_eq!(procedure::drive_at(&run, 5.0, 20_000.0), (0.1, 0.725));
    let (a, s) = procedure::drive_at(&run, 30.0, 20_000.0);
    assert!((a - (0.2 + 0.05 / 20.0 * 20.0)).abs() < 1e-12 && s == 0.5);

    // A charger whose current is known: P_term = 2 kW; solve (U + drop(I)) I = P by hand, the
    // charge drop of the resistance columns at the middle SoC, by bisection (no closed form).
    let charger = Charger { efficiency: 0.8 };
    let r = procedure::recharge(&d.powertrain, &p, &charger, (0.5, 0.95), p.cell_temp_k);
    assert_eq!(r.parts.len(), 1, "no CV phase at 2.5 kW up to 0.95");
    let (c_rate, e_ac) = (r.c_rate(), r.e_ac_j);
    let cell = &d.powertrain.cell();
    let term = |u: f64, mid: f64, i: f64| {
        u + p.n_series * hand_cell_drop(cell, mid, i / p.n_parallel, true)
    };
    let solve = |u: f64, mid: f64| {
        let (mut lo, mut hi) = (0.0, 1000.0);
        for _ in 0..200 {
            let m = 0.5 * (lo + hi);
            if term(u, mid, m) * m < 2000.0 {
                lo = m;
            } else {
                hi = m;
            }
        }
        0.5 * (lo + hi)
    };
    let u = p.n_series * hevsweep::study::curve_mean(cell.ocv_v(), 0.5, 0.95);
    let i = solve(u, 0.725);
    assert!((term(u, 0.725, i) * i - 2000.0).abs() < 1e-6);
    assert!((c_rate - i / p.n_parallel / p.cell_capacity_ah).abs() < 1e-12);
    let ah = 0.45 * p.n_parallel * p.cell_capacity_ah;
    assert!((e_ac - ah * 3600.0 * term(u, 0.725, i) / 0.8).abs() < 1e-6);

    let usage = Use {
        daily_km: vec![5.0, 30.0],
        daily_share: vec![0.5, 0.5],
        days_per_year: 250.0,
        calendar: None,
        rest_soc: None,
    };
    let life = procedure::daily_life(&d.powertrain, &run, &charger, None, &usage, 20_000.0);
    // Each day recharges at the C-rate of its own SoC range (OCV and resistance there).
    let hand_c = |from: f64| {
        let u = p.n_series * hevsweep::study::curve_mean(cell.ocv_v(), from, 0.95);
        solve(u, 0.5 * (from + 0.95)) / p.n_parallel / p.cell_capacity_ah
    };
    assert!((hand_c(0.5) - c_rate).abs() < 1e-12);
    let sigma = |c: f64| aging::severity(c, p.cell_temp_k, p.c_nom, p.t_nom_k);
    let day5 = 0.1 + sigma(hand_c(0.725)) * (0.95 - 0.725) * p.cell_capacity_ah;
    let day30 = 0.25 + sigma(c_rate) * 0.45 * p.cell_capacity_ah;
    let per_day = 0.5 * day5 + 0.5 * day30;
    assert!((life.ah_eff_per_day - per_day).abs() < 1e-12);
    let gamma = aging::gamma_ah(p.c_nom, p.t_nom_k, p.eol_loss_pct);
    let years = gamma / (per_day * 250.0);
    assert!((life.years_to_eol - years).abs() < 1e-9 * years);
    assert!((life.km_to_eol - years * 250.0 * 17.5).abs() < 1e-6 * life.km_to_eol);
    // Counting the charge drawn only, the recharge adds nothing: the days' drives alone.
    let mut drawn_run = run.clone();
    drawn_run.params.throughput_directions = 1.0;
    let drawn = procedure::daily_life(&d.powertrain, &drawn_run, &charger, None, &usage, 20_000.0);
    assert!((drawn.ah_eff_per_day - (0.5 * 0.1 + 0.5 * 0.25)).abs() < 1e-12);

    // With calendar aging at a rest SoC of 0.9. Sum (A.2): the years at which the calendar loss
    // (A.1) and the cycle loss (Wang's law at the nominal rate on the year's A_eff) add to the EOL
    // loss. Max (A.3): the sooner of the calendar life and the cycle life above.
    let b = aging::CAL_B;
    let t_c = p.cell_temp_k - 273.15;
    let cal_rate =
        |soc: f64| (b[0] * (100.0 * soc).powf(b[1]) + b[2]) * (b[3] * t_c.powf(b[4]) + b[5]);
    let sum = Use {
        calendar: Some(aging::Combine::Sum),
        rest_soc: Some(0.9),
        ..usage.clone()
    };
    let life_sum = procedure::daily_life(&d.powertrain, &run, &charger, None, &sum, 20_000.0);
    assert_eq!(life_sum.ah_eff_per_day, life.ah_eff_per_day);
    let y = life_sum.years_to_eol;
    let cal_loss = cal_rate(0.9) * (12.0 * y).powf(b[6]);
    let cyc_loss = aging::capacity_loss_pct(p.c_nom, p.t_nom_k, per_day * 250.0 * y);
    assert!(
        (cal_loss + cyc_loss - p.eol_loss_pct).abs() < 1e-9,
        "{cal_loss} + {cyc_loss} at {y} years"
    );
    assert!(
        y < years,
        "calendar aging must shorten the life: {y} vs {years}"
    );
    assert!((life_sum.km_to_eol - y * 250.0 * 17.5).abs() < 1e-6 * life_sum.km_to_eol);
    let max = Use {
        calendar: Some(aging::Combine::Max),
        ..sum.clone()
    };
    let life_max = procedure::daily_life(&d.powertrain, &run, &charger, None, &max, 20_000.0);
    let shared = Use {
        calendar: Some(aging::Combine::Shared),
        ..sum.clone()
    };
    let life_shared = procedure::daily_life(&d.powertrain, &run, &charger, None, &shared, 20_000.0);
    assert!(y < life_shared.years_to_eol && life_shared.years_to_eol < life_max.years_to_eol);
    let cal_years = (p.eol_loss_pct / cal_rate(0.9)).powf(1.0 / b[6]) / 12.0;
    let want = cal_years.min(years);
    assert!(
        (life_max.years_to_eol - want).abs() < 1e-9 * want,
        "{life_max:?} vs {want}"
    );
    assert!(life_max.years_to_eol > y);
    // The rest SoC defaults to soc_max, and a fuller pack ages faster.
    let full = Use {
        rest_soc: None,
        ..sum.clone()
    };
    let life_full = procedure::daily_life(&d.powertrain, &run, &charger, None, &full, 20_000.0);
    assert!(p.soc_max > 0.9 && life_full.years_to_eol < y);
    // The bounds reported beside the design's choice are those of the sum and the shared state,
    // whatever the choice; without calendar aging both are the cycle life.
    for (l, how) in [
        (&life_sum, "sum"),
        (&life_max, "max"),
        (&life_shared, "shared"),
    ] {
        assert_eq!(l.years_sum, y, "{how}");
        assert_eq!(l.years_shared, life_shared.years_to_eol, "{how}");
    }
    assert_eq!(
        (life.years_sum, life.years_shared),
        (life.years_to_eol, life.years_to_eol)
    );

    // Charging rules on the same run, 5 km a day, calendar aging on one state. Charged just
    // before departure, every day: the pack rests where the drive left it (0.725).
    let five = Use {
        daily_km: vec![5.0],
        daily_share: vec![1.0],
        calendar: Some(aging::Combine::Shared),
        rest_soc: None,
        ..usage.clone()
    };
    let with = |f: &dyn Fn(&mut Params)| {
        let mut r = run.clone();
        f(&mut r.params);
        procedure::daily_life(&d.powertrain, &r, &charger, None, &five, 20_000.0)
    };
    let rate_term = aging::rate_term(p.c_nom, p.t_nom_k);
    let life_of = |ah_day: f64, rate: f64| {
        aging::years_to_eol(
            rate,
            ah_day * 250.0,
            rate_term,
            p.eol_loss_pct,
            aging::Combine::Shared,
        )
    };
    let departure = with(&|q| q.charge_at_departure = 1.0);
    assert!((departure.rest_soc_mean - 0.725).abs() < 1e-12);
    assert!(
        (departure.ah_eff_per_day - day5).abs() < 1e-12,
        "the same drive and charge"
    );
    let want = life_of(day5, cal_rate(0.725));
    assert!((departure.years_to_eol - want).abs() < 1e-9 * want);
    let arrival = with(&|_| {});
    assert_eq!(arrival.rest_soc_mean, p.soc_max);
    assert!(
        arrival.years_to_eol < departure.years_to_eol,
        "a fuller rest ages faster"
    );
    // To a target of 0.8 on arrival: the day drives 5 km from 0.8 along the CD curve (3.33 to
    // 8.33 km: 0.1 Ah, down to 0.575) and charges 0.575 -> 0.8; the pack rests at 0.8.
    let target = with(&|q| q.charge_target_soc = 0.8);
    let c_08 = {
        let u = p.n_series * hevsweep::study::curve_mean(cell.ocv_v(), 0.575, 0.8);
        solve(u, 0.5 * (0.575 + 0.8)) / p.n_parallel / p.cell_capacity_ah
    };
    let day_08 = 0.1 + sigma(c_08) * (0.8 - 0.575) * p.cell_capacity_ah;
    assert!(
        (target.ah_eff_per_day - day_08).abs() < 1e-9,
        "{target:?} vs {day_08}"
    );
    assert!((target.rest_soc_mean - 0.8).abs() < 1e-12);
    // A hand-made week: charged on 3 days in 7 (days 2, 4 and 6, evenly spread), on arrival.
    // Rest SoCs 0.725, 0.5, 0.95, 0.725, 0.95, 0.725, 0.95; the third day starts at the CD test's
    // end (0.5) and drives on the CS test's rate (0.05 Ah per 20 km); each charge is 0.5 -> 0.95.
    let week = with(&|q| q.charged_days_share = 3.0 / 7.0);
    let rests = [0.725, 0.5, 0.95, 0.725, 0.95, 0.725, 0.95];
    let rest_mean = rests.iter().sum::<f64>() / 7.0;
    assert!((week.rest_soc_mean - rest_mean).abs() < 1e-12, "{week:?}");
    let charge = sigma(c_rate) * 0.45 * p.cell_capacity_ah;
    let ah_week = (6.0 * 0.1 + 0.05 / 20.0 * 5.0 + 3.0 * charge) / 7.0;
    assert!(
        (week.ah_eff_per_day - ah_week).abs() < 1e-12,
        "{} vs {ah_week}",
        week.ah_eff_per_day
    );
    // Its days drive on electricity until the CD test's engine start (here its whole 10 km):
    // all but the third day's 5 km, which starts at the CD test's end and burns the CS test's
    // fuel (400 g per 20 km here): a utility factor of 6/7, 100 g over 35 km.
    let mut fueled = run.clone();
    fueled.cs.acc.fuel_g = 400.0;
    fueled.params.charged_days_share = 3.0 / 7.0;
    let fueled_week =
        procedure::daily_life(&d.powertrain, &fueled, &charger, None, &five, 20_000.0);
    assert!(
        (fueled_week.electric_share - 6.0 / 7.0).abs() < 1e-12,
        "{fueled_week:?}"
    );
    assert!((fueled_week.fuel_g_per_km - 100.0 / 35.0).abs() < 1e-12);
    fueled.params.charged_days_share = 1.0;
    let fueled_daily =
        procedure::daily_life(&d.powertrain, &fueled, &charger, None, &five, 20_000.0);
    assert_eq!(
        (fueled_daily.electric_share, fueled_daily.fuel_g_per_km),
        (1.0, 0.0)
    );
    assert!(
        arrival.electric_share.is_nan(),
        "no CS fuel to compare with"
    );
    let rate_week = rests.iter().map(|&s| cal_rate(s)).sum::<f64>() / 7.0;
    let want = life_of(ah_week, rate_week);
    assert!(
        (week.years_to_eol - want).abs() < 1e-9 * want,
        "{} vs {want}",
        week.years_to_eol
    );
}

/// The base design's text with `extra` appended and `replace` applied.
/// The year's temperatures (docs/MODEL.md "Pack temperature"): a constant profile at the fixed
/// temperature gives the fixed temperature's life exactly; under the lumped model the pack parks
/// at each month's mean and charges in the loop's band, by hand; a colder climate lives longer
/// and a hotter one shorter.
#[test]
fn the_climate_sets_where_the_pack_parks_and_charges() {
    use hevsweep::climate::{self, Climate};
    let d = base_design();
    let mut p = d.base;
    p.thermal_lumped = 0.0;
    let run = hand_run(p, 800.0);
    let charger = Charger { efficiency: 0.9 };
    let usage = Use {
        daily_km: vec![15.0],
        daily_share: vec![1.0],
        days_per_year: 300.0,
        calendar: Some(aging::Combine::Shared),
        rest_soc: None,
    };
    let life = |r: &WltpRun, c: Option<&Climate>| {
        procedure::daily_life(&d.powertrain, r, &charger, c, &usage, 20_000.0)
    };
    // A constant profile at battery.cell_temp_c is the fixed temperature, to the bit.
    let fixed = life(&run, None);
    let at_25 = Climate::constant(25.0);
    assert_eq!(life(&run, Some(&at_25)), fixed);

    // The lumped model in a constant 0 °C: parked at 0 °C, charged at the band's 15 °C.
    let mut cold_run = run.clone();
    cold_run.params.thermal_lumped = 1.0;
    let at_0 = Climate::constant(0.0);
    let cold = life(&cold_run, Some(&at_0));
    let q = &cold_run.params;
    let year = procedure::Year::of(q, Some(&at_0));
    assert_eq!(year.parked_k, [273.15; 12]);
    assert_eq!(year.charging_k, [q.band_low_k; 12]);
    // The life from the day's severity-weighted Ah and calendar aging at the target SoC (the
    // pack charged on arrival rests full) and 0 °C, by (A.4).
    let day_ah = cold.ah_eff_per_day;
    let cal = aging::calendar_rate(q.soc_max, 273.15);
    let want = aging::years_to_eol(
        cal,
        day_ah * 300.0,
        aging::rate_term(q.c_nom, q.t_nom_k),
        q.eol_loss_pct,
        aging::Combine::Shared,
    );
    assert!(
        (cold.years_to_eol - want).abs() < 1e-12 * want,
        "{} vs {want}",
        cold.years_to_eol
    );
    // The charge ages less at 15 °C than at 25 °C (Wang's Arrhenius term), the parked pack far
    // less at 0 °C: the cold year lives longer.
    assert!(
        day_ah < fixed.ah_eff_per_day,
        "{day_ah} vs {}",
        fixed.ah_eff_per_day
    );
    assert!(cold.years_to_eol > fixed.years_to_eol);

    // The shipped climates: colder lives longer, hotter shorter, the temperate between.
    let load = |f: &str| climate::load(&root().join("designs/climate").join(f)).unwrap();
    let (c, t, h) = (
        load("stephenville_cold.csv"),
        load("new_york_temperate.csv"),
        load("phoenix_hot.csv"),
    );
    assert!(c.annual_mean_c() < t.annual_mean_c() && t.annual_mean_c() < h.annual_mean_c());
    let years = |cl: &Climate| life(&cold_run, Some(cl)).years_to_eol;
    let (yc, yt, yh) = (years(&c), years(&t), years(&h));
    assert!(yc > yt && yt > yh, "cold {yc}, temperate {yt}, hot {yh}");
    // Phoenix's parked months average the calendar rate over 13 to 36 °C: more than its annual
    // mean's rate (the law is convex in T), so a mean-temperature profile would flatter it.
    let mean_h = Climate::constant(h.annual_mean_c());
    assert!(years(&mean_h) > yh);
}

fn design_text(replace: &[(&str, &str)], extra: &str) -> hevsweep::Result<Design> {
    let mut text = std::fs::read_to_string(base_design_path()).unwrap();
    for (a, b) in replace {
        assert!(text.contains(a), "{a}");
        text = text.replace(a, b);
    }
    text.push_str(extra);
    Design::parse(&root().join("designs/procedure_test.toml"), &text)
}

#[test]
fn bad_keys_in_the_new_sections_are_rejected_naming_file_and_key() {
    for (replace, extra, word) in [
        (vec![], "\n[procedure_x]\nkind = 1\n", "procedure_x"),
        (
            vec![("kind = \"single\"", "kind = \"wltpx\"")],
            "",
            "procedure.kind",
        ),
        (
            vec![("soc_cs = 0.25", "soc_cs = 0.1")],
            "",
            "procedure.soc_cs",
        ),
        (vec![("kp = 30.0", "kpp = 30.0")], "", "procedure.kpp"),
        (
            vec![("max_cd_cycles = 12", "max_cd_cycles = 0")],
            "",
            "procedure.max_cd_cycles",
        ),
        (
            vec![("dn_km = 800.0", "dn_km = -800.0")],
            "",
            "procedure.dn_km",
        ),
        (
            vec![("efficiency = 0.90", "efficiency = 1.5")],
            "",
            "charger.efficiency",
        ),
        (
            vec![("power_kw = 3.7", "power_kw = \"fast\"")],
            "",
            "charger.power_kw",
        ),
        (
            vec![("[0.35, 0.35, 0.20, 0.10]", "[0.35, 0.35, 0.20]")],
            "",
            "use.daily_share",
        ),
        (
            vec![("[0.35, 0.35, 0.20, 0.10]", "[0.35, 0.35, 0.20, 0.20]")],
            "",
            "use.daily_share",
        ),
        (
            vec![("days_per_year = 300.0", "days_per_year = 400.0")],
            "",
            "use.days_per_year",
        ),
        (
            vec![("s_price = 2.776", "s_price = 0.0")],
            "",
            "ecms.s_price",
        ),
        (
            vec![("calendar_aging = \"shared\"", "calendar_aging = true")],
            "",
            "use.calendar_aging",
        ),
        (
            vec![(
                "calendar_aging = \"shared\"",
                "calendar_aging = \"shared\"\nrest_soc = 1.2",
            )],
            "",
            "use.rest_soc",
        ),
        (
            vec![(
                "calendar_aging = \"shared\"",
                "calendar_aging = \"off\"\nrest_soc = 0.5",
            )],
            "",
            "use.rest_soc",
        ),
    ] {
        let e = design_text(&replace, extra).unwrap_err().to_string();
        assert!(e.contains("procedure_test.toml"), "no file in: {e}");
        assert!(e.contains(word), "no {word} in: {e}");
    }
    // The shipped base parses, with the sections as written.
    let d = base_design();
    assert_eq!(d.settings.procedure.kind, Kind::Single);
    assert_eq!(d.base.charger_power_kw, 3.7);
    assert_eq!(d.settings.usage.as_ref().unwrap().daily_km.len(), 4);
    assert_eq!(d.s_price, 2.776);
    let ps = Design::load(&root().join("designs/pack_sizing.toml")).unwrap();
    assert_eq!(ps.settings.procedure.kind, Kind::Wltp);
}

/// The procedure on the GPU path against the CPU path: small packs on the first two WLTC phases
/// (a two-phase cycle), so that the CD test ends after a few short cycles.
#[test]
#[ignore = "needs a GPU adapter (lavapipe will do): cargo test -- --ignored, as scripts/test.sh does where one is found"]
fn procedure_on_the_gpu_matches_the_cpu_path() {
    let g = hevsweep::gpu::Gpu::open(hevsweep::gpu::Want::Any, Default::default())
        .unwrap_or_else(|e| panic!("an adapter exists but the device failed to open: {e}"))
        .expect("no GPU adapter found");
    let d = base_design();
    let full = wltc3b();
    let n = 1023; // samples 0..=1022 s: the low and medium phases
    let c = Cycle {
        name: "wltc_low_medium".into(),
        time_s: full.time_s[..n].to_vec(),
        speed_mps: full.speed_mps[..n].to_vec(),
        grade: full.grade[..n].to_vec(),
        phase: full.phase[..n].to_vec(),
    };
    assert_eq!(c.phases().len(), 2);
    let vars: Vec<Params> = [1.0, 2.0, 3.0]
        .iter()
        .map(|np| params_with(&d.base, &[("battery.n_parallel", *np)]))
        .collect();
    let mut s = wltp_settings(&d);
    s.procedure.max_cd_cycles = 8;
    let pt = &d.powertrain;
    let mut cpu_sim = cpu_sim(pt);
    let cpu_runs = procedure::run(&vars, &c, &s.procedure, &mut cpu_sim).unwrap();
    let mut gpu_sim = |ps: &[Params], c: &Cycle| -> hevsweep::Result<Vec<RunEnd>> {
        Ok(g.run(pt, ps, c, false, hevsweep::gpu::OnFailure::Error)?
            .ends)
    };
    let gpu_runs = procedure::run(&vars, &c, &s.procedure, &mut gpu_sim).unwrap();
    let fig = |runs: &[WltpRun]| -> Vec<_> {
        runs.iter()
            .map(|r| procedure::figures(pt, r, &s, d.s_price, c.distance_m()))
            .collect()
    };
    let (fc, fg) = (fig(&cpu_runs), fig(&gpu_runs));
    let (table, failures) = hevsweep::compare::compare_wltp(&fc, &fg);
    eprintln!("{table}");
    assert!(failures.is_empty(), "{failures:?}");
    for (a, b) in cpu_runs.iter().zip(&gpu_runs) {
        assert_eq!(a.confirmation, b.confirmation);
        assert!(a.confirmation.is_some());
        assert_eq!(a.cd.len(), b.cd.len());
    }
    // Bigger packs drive more CD cycles.
    assert!(fc[0].n_cd_cycles < fc[2].n_cd_cycles, "{fc:?}");
}

#[test]
fn bench_counts_the_cycles_the_procedure_drives() {
    // A procedure row's cycles per variant are the variant-steps handed to the simulator over the
    // cycle's steps: the calibration's simulations (`iterations`, both bracket ends included) plus
    // the CD cycles driven, since the phases cut the cycle into its steps.
    let d = base_design();
    let c = wltc3b();
    let vars = vec![
        params_with(&d.base, &[("battery.n_parallel", 4.0)]),
        params_with(&d.base, &[("battery.n_parallel", 12.0)]),
    ];
    let proc = wltp_settings(&d).procedure;
    let case = hevsweep::bench::Case {
        pt: &d.powertrain,
        variants: &vars,
        cycle: &c,
        candidates: hevsweep::bench::candidates_per_cycle(&d.powertrain, &d.base, &c),
        runs: 1,
    };
    let mut sim = cpu_sim(&d.powertrain);
    let row = case
        .procedure("cpu", "test", 2, &proc, &mut sim, 0.0)
        .unwrap();
    let runs = procedure::run(&vars, &c, &proc, &mut cpu_sim(&d.powertrain)).unwrap();
    let want: f64 = runs
        .iter()
        .map(|r| (r.iterations + r.cycles_driven()) as f64)
        .sum::<f64>()
        / 2.0;
    assert!(runs.iter().all(|r| r.cycles_driven() >= 2));
    let got = row.cycles_per_variant.unwrap();
    assert!(
        (got - want).abs() < 1e-9,
        "cycles per variant {got}, expected {want}"
    );
    assert_eq!(row.procedure.as_deref(), Some("wltp"));
    assert!((row.procedures_per_s.unwrap() * row.wall_s - 2.0).abs() < 1e-9);
    assert!((row.variant_cycles_per_s * row.wall_s - 2.0 * want).abs() < 1e-6);
    let t = hevsweep::bench::table(&[row]);
    assert!(t.lines().next().unwrap().ends_with("proc/s"), "{t}");
}

/// A segment simulator that loses variants is a fault inside the caller's program, not a usage
/// mistake: the procedure says so as `Error::Internal`, which a library caller can match.
#[test]
fn a_simulator_that_drops_variants_is_an_internal_error() {
    let d = base_design();
    let s = wltp_settings(&d);
    let mut short =
        |ps: &[Params], c: &Cycle| Ok(cpu::run_batch(&d.powertrain, &ps[..ps.len() - 1], c));
    let err = procedure::run(&[d.base, d.base], &wltc3b(), &s.procedure, &mut short)
        .expect_err("one result short");
    assert!(
        matches!(&err, hevsweep::Error::Internal(m) if m.contains("the simulator returned") && m.contains("variants")),
        "{err:?}"
    );
    assert!(err.to_string().starts_with("internal error: "), "{err}");
}

/// The charger's constant-voltage phase near full (docs/MODEL.md "Battery life under daily
/// use"): a fast charge to a full pack meets the cell's 3.6 V limit and then tapers, each
/// interval at the current whose terminal voltage is the limit, never above the constant
/// current; the parts' shares add to 1; a 3.7 kW charge to the window's top has no CV phase.
#[test]
fn the_charger_holds_the_voltage_near_full() {
    use hevsweep::model::battery;
    // The one-state cell (its branches are the charger's at rest and in steady state alike).
    let d = held_design();
    let mut p = d.base;
    p.n_parallel = 6.0;
    p.charger_power_kw = 11.0;
    let charger = Charger { efficiency: 0.9 };
    let r = procedure::recharge(&d.powertrain, &p, &charger, (0.5, 1.0), p.cell_temp_k);
    assert!(r.parts.len() > 2, "{:?}", r.parts);
    let share: f64 = r.parts.iter().map(|x| x.1).sum();
    assert!((share - 1.0).abs() < 1e-12, "{share}");
    let to_a = |c: f64| c * p.n_parallel * p.cell_capacity_ah;
    let i_cc = to_a(r.parts[0].0);
    let u_max = p.n_series * p.cell_v_max;
    // The CV parts: the limit's current at each interval's middle (the first part is the CC
    // phase up to where the limit is met).
    let mut s = 0.5 + r.parts[0].1 * 0.5;
    let mut last = f64::INFINITY;
    for &(c, w) in &r.parts[1..] {
        let width = w * 0.5;
        let mid = s + 0.5 * width;
        let i = to_a(c);
        assert!(
            i <= i_cc * (1.0 + 1e-12) && i <= last * (1.0 + 1e-12),
            "tapers at {mid}: {i}"
        );
        let (_, _, chg) =
            battery::pack_branches(d.powertrain.cell(), mid, p.n_series, p.n_parallel);
        let u = battery::branch_voltage_v(&chg, chg.segment_of_current(i), -i);
        assert!(i <= i_cc * (1.0 - 1e-9) || u <= u_max + 1e-6, "{mid}");
        if i < i_cc * (1.0 - 1e-9) && i > 0.01 * p.pack_capacity_ah() * (1.0 + 1e-9) {
            assert!(
                (u - u_max).abs() < 1e-6 * u_max,
                "at {mid}: {u} V against {u_max}"
            );
        }
        last = i;
        s += width;
    }
    assert!((s - 1.0).abs() < 1e-9, "{s}");
    assert!(
        last < 0.5 * i_cc,
        "the current tapers well below the CC's near full: {last} of {i_cc}"
    );
    // At the CC phase's end the CC current meets the limit.
    let soc_cv = 0.5 + r.parts[0].1 * 0.5;
    eprintln!("CV phase from SoC {soc_cv:.4}, {} parts", r.parts.len());
    let (_, _, chg) = battery::pack_branches(d.powertrain.cell(), soc_cv, p.n_series, p.n_parallel);
    let i_cc_here = to_a(
        procedure::recharge(&d.powertrain, &p, &charger, (0.5, soc_cv), p.cell_temp_k).c_rate(),
    );
    let u = battery::branch_voltage_v(&chg, chg.segment_of_current(i_cc_here), -i_cc_here);
    assert!(
        (u - u_max).abs() < 1e-3 * u_max,
        "{u} V at the CV's start, limit {u_max}"
    );
    // The charge's severity is its parts' charge-weighted mean (Wang's law ranks C-rates below
    // 2 C as more severe, its B(c) falling faster than the Arrhenius term rises, so the taper
    // does not make the charge gentler here).
    let sev = |c: f64| aging::severity(c, p.cell_temp_k, p.c_nom, p.t_nom_k);
    let hand: f64 = r.parts.iter().map(|(c, w)| w * sev(*c)).sum();
    assert!((r.mean(sev) - hand).abs() < 1e-12 * hand);
    // The base pack at 3.7 kW to the window's top: constant current all the way.
    let base = procedure::recharge(
        &d.powertrain,
        &d.base,
        &charger,
        (0.3, d.base.soc_max),
        d.base.cell_temp_k,
    );
    assert_eq!(base.parts.len(), 1);
}

/// The shipped cell charges in its steady state (docs/MODEL.md "Battery life under daily use"):
/// the charger's terminal voltage is n_s (mean OCV + M + (f R0 + f R1) I_cell), the RC branch
/// full and the hysteresis on its charge side, and a colder charge (4.31) draws the same power
/// at a higher voltage, so at a lower current.
#[test]
fn the_charger_sees_the_cells_steady_charge_voltage() {
    let d = base_design();
    let cell = d.powertrain.cell();
    assert!(cell.has_dynamics() && cell.has_arrhenius());
    let p = d.base;
    let charger = Charger { efficiency: 0.9 };
    let at = |t_k: f64| procedure::recharge(&d.powertrain, &p, &charger, (0.3, 0.6), t_k);
    let warm = at(p.cell_temp_k);
    assert_eq!(warm.parts.len(), 1, "no CV phase at 3.7 kW to SoC 0.6");
    let i_cell = warm.c_rate() * p.cell_capacity_ah;
    // By hand: the OCV's mean over 0.3..0.6 (trapezoids on the table's points), M, R0 and R1 at
    // the middle SoC 0.45, factor 1 at 25 °C.
    let (x, y) = (cell.ocv_v().x(), cell.ocv_v().y());
    let mut area = 0.0;
    for k in 1..x.len() {
        let (a, b) = (x[k - 1].max(0.3), x[k].min(0.6));
        if b > a {
            let (ya, yb) = (lerp(x, y, a), lerp(x, y, b));
            area += 0.5 * (ya + yb) * (b - a);
        }
    }
    let ocv = area / 0.3 + lerp(cell.hyst_v().x(), cell.hyst_v().y(), 0.45);
    let r = lerp(cell.r_charge_ohm()[0].x(), cell.r_charge_ohm()[0].y(), 0.45)
        + lerp(cell.rc_r_ohm().x(), cell.rc_r_ohm().y(), 0.45);
    let u = p.n_series * (ocv + r * i_cell);
    let p_term = u * i_cell * p.n_parallel;
    assert!(
        (p_term - p.charger_power_kw * 1000.0 * 0.9).abs() < 1e-6 * p_term,
        "{p_term} W at {i_cell} A a cell"
    );
    // Colder: the resistances x f(5 °C) = 2.5, the same power at a lower current.
    let cold = at(278.15);
    assert!(
        cold.c_rate() < warm.c_rate(),
        "{} {}",
        cold.c_rate(),
        warm.c_rate()
    );
}
