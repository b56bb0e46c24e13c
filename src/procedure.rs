//! The WLTP procedure for off-vehicle-charging hybrids (EU 2017/1151 Annex XXI Sub-Annex 8,
//! UN GTR 15; docs/MODEL.md "The PHEV procedure"), and battery life under daily use.
//!
//! The procedure is a driver over the single-cycle engine: every test is a sequence of phase
//! segments, and each segment is one call of the caller's simulator (the CPU path, the GPU path
//! or a test double) for all the variants still driving, started from the SoC each ended the last
//! segment with. Both backends therefore run the procedure in lockstep, a variant that has finished
//! its test is no longer dispatched, and the rules (break-off, weighting, corrections) are written
//! once, here, in f64.
//!
//! Per variant:
//! 1. Charge-sustaining (CS) test: from `soc_cs`, the energy manager's reference at `soc_cs`, s
//!    calibrated so that the cycle ends where it started (`study::calibrate`).
//! 2. Charge-depleting (CD) test: from `soc_max`, with the calibrated s, cycle after cycle until the
//!    first cycle whose relative electric energy change REEC = |dE_REESS| / E_cycle is below 0.04
//!    (the confirmation cycle; the one before it is the transition cycle), or until
//!    `max_cd_cycles` (then `cd_capped`).
//! 3. Figures: AER, EAER, R_CDC, the utility-factor weighted fuel, CO2 and grid energy from the
//!    per-phase figures, and with a `[use]` section the years to end of life under daily driving.

use serde::Serialize;
use toml::{Table, Value};

use crate::calibrate::{calibrate, curve_mean};
use crate::cycle::Cycle;
use crate::error::Result;
use crate::model::Powertrain;
use crate::model::{aging, battery};
use crate::params::Params;
use crate::run::RunEnd;
use crate::sweep::Calibrate;

/// The break-off threshold of the CD test: a cycle with REEC below it is the confirmation cycle.
pub const REEC_BREAK_OFF: f64 = 0.04;

/// The utility-factor coefficients C_1..C_10 (Sub-Annex 8 Appendix 5, table A8.App5/1).
pub const UF_COEFFICIENTS: [f64; 10] = [
    26.25, -38.94, -631.05, 5964.83, -25095.0, 60380.2, -87517.0, 75513.8, -35749.0, 7154.94,
];

/// Which procedure a run follows.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Kind {
    /// One cycle from `battery.soc_initial` (the single-cycle run).
    Single,
    /// The WLTP charge-depleting and charge-sustaining tests.
    Wltp,
}

/// The `[procedure]` section: which procedure, and the WLTP procedure's settings.
#[derive(Clone, Debug, PartialEq)]
pub struct Procedure {
    pub kind: Kind,
    /// Charge-sustaining SoC level: the CS test's start and the energy manager's reference.
    pub soc_cs: f64,
    /// Gain of the adaptive term s = max(0, s0 + kp (soc_cs - SoC)) in both tests (per unit SoC).
    pub kp: f64,
    /// Most cycles of the CD test.
    pub max_cd_cycles: u32,
    /// The utility factor's normalisation distance d_n (km).
    pub dn_km: f64,
    /// CO2 per fuel mass (g/g).
    pub co2_g_per_g: f64,
    /// The CS calibration of s.
    pub calibrate: Calibrate,
}

impl Default for Procedure {
    fn default() -> Procedure {
        Procedure {
            kind: Kind::Single,
            soc_cs: 0.25,
            kp: 30.0,
            max_cd_cycles: 12,
            dn_km: 800.0,
            co2_g_per_g: 3.17,
            calibrate: Calibrate {
                tolerance_delta_soc: 0.002,
                s_low: 1.0,
                s_high: 5.0,
                max_iter: 30,
            },
        }
    }
}

/// The `[charger]` section: the off-board charge the CD test and daily use recharge with.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Charger {
    /// Grid power while charging (kW, AC).
    pub power_kw: f64,
    /// Grid (AC) to pack terminals (DC).
    pub efficiency: f64,
}

impl Default for Charger {
    fn default() -> Charger {
        Charger {
            power_kw: 3.7,
            efficiency: 0.90,
        }
    }
}

/// The `[use]` section: how the car is driven and charged, for the battery's life.
#[derive(Clone, Debug, PartialEq)]
pub struct Use {
    /// Daily distances (km) and the share of days driven with each (shares sum to 1).
    pub daily_km: Vec<f64>,
    pub daily_share: Vec<f64>,
    pub days_per_year: f64,
    /// Calendar aging at rest (`aging::calendar_rate`) beside the cycle aging, combined so:
    /// None: cycle aging only.
    pub calendar: Option<aging::Combine>,
    /// The SoC the pack rests at between drives, for calendar aging; None: soc_max (recharged on
    /// arrival).
    pub rest_soc: Option<f64>,
}

/// What a design says about the procedure, its charger and its use (all optional sections).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Settings {
    pub procedure: Procedure,
    pub charger: Charger,
    pub usage: Option<Use>,
}

/// The design keys of the three sections (for messages and the docs).
pub const KEYS: &[&str] = &[
    "procedure.kind",
    "procedure.soc_cs",
    "procedure.kp",
    "procedure.max_cd_cycles",
    "procedure.dn_km",
    "procedure.co2_g_per_g_fuel",
    "procedure.cs_tolerance_delta_soc",
    "procedure.s_low",
    "procedure.s_high",
    "procedure.max_iter",
    "charger.power_kw",
    "charger.efficiency",
    "use.daily_km",
    "use.daily_share",
    "use.days_per_year",
    "use.calendar_aging",
    "use.rest_soc",
];

fn num(v: &Value, key: &str) -> std::result::Result<f64, String> {
    let x = match v {
        Value::Integer(i) => *i as f64,
        Value::Float(f) => *f,
        _ => return Err(format!("{key} must be a number, got {v}")),
    };
    if !x.is_finite() {
        return Err(format!("{key} must be a finite number, got {v}"));
    }
    Ok(x)
}

fn list(v: &Value, key: &str) -> std::result::Result<Vec<f64>, String> {
    match v {
        Value::Array(a) => a.iter().map(|x| num(x, key)).collect(),
        _ => Ok(vec![num(v, key)?]),
    }
}

impl Settings {
    /// Reads the optional `[procedure]`, `[charger]` and `[use]` sections; an error names the key.
    /// `base` is the design's base variant (the SoC window the CS level must lie in).
    pub fn parse(table: &Table, base: &Params) -> std::result::Result<Settings, String> {
        let mut s = Settings::default();
        for section in ["procedure", "charger", "use"] {
            let Some(v) = table.get(section) else {
                continue;
            };
            let Some(t) = v.as_table() else {
                return Err(format!("[{section}] must be a table"));
            };
            for (k, v) in t {
                s.read_key(section, k, v)?;
            }
        }
        if let Some(t) = table.get("use").and_then(Value::as_table) {
            s.usage = Some(Settings::parse_use(t)?);
        }
        s.check(base)?;
        Ok(s)
    }

    /// Takes `section.k = v` of the `[procedure]`, `[charger]` or `[use]` section (`[use]` is
    /// read whole by `parse_use`); an unknown key is an error.
    fn read_key(&mut self, section: &str, k: &str, v: &Value) -> std::result::Result<(), String> {
        let s = self;
        let key = format!("{section}.{k}");
        let p = &mut s.procedure;
        match key.as_str() {
            "procedure.kind" => {
                p.kind = match v.as_str() {
                    Some("single") => Kind::Single,
                    Some("wltp") => Kind::Wltp,
                    _ => return Err(format!("{key} must be \"single\" or \"wltp\", got {v}")),
                }
            }
            "procedure.soc_cs" => p.soc_cs = num(v, &key)?,
            "procedure.kp" => p.kp = num(v, &key)?,
            "procedure.max_cd_cycles" => {
                p.max_cd_cycles = match v.as_integer() {
                    Some(n) if (1..=1000).contains(&n) => n as u32,
                    _ => {
                        return Err(format!(
                            "{key} must be a whole number from 1 to 1000, got {v}"
                        ))
                    }
                }
            }
            "procedure.dn_km" => p.dn_km = num(v, &key)?,
            "procedure.co2_g_per_g_fuel" => p.co2_g_per_g = num(v, &key)?,
            "procedure.cs_tolerance_delta_soc" => p.calibrate.tolerance_delta_soc = num(v, &key)?,
            "procedure.s_low" => p.calibrate.s_low = num(v, &key)?,
            "procedure.s_high" => p.calibrate.s_high = num(v, &key)?,
            "procedure.max_iter" => {
                p.calibrate.max_iter = match v.as_integer() {
                    Some(n) if (2..=200).contains(&n) => n as u32,
                    _ => {
                        return Err(format!(
                            "{key} must be a whole number from 2 to 200, got {v}"
                        ))
                    }
                }
            }
            "charger.power_kw" => s.charger.power_kw = num(v, &key)?,
            "charger.efficiency" => s.charger.efficiency = num(v, &key)?,
            "use.daily_km" | "use.daily_share" | "use.days_per_year" | "use.calendar_aging"
            | "use.rest_soc" => {}
            _ => {
                return Err(format!(
                    "unknown key {key} (known: {})",
                    KEYS.iter()
                        .filter(|x| x.starts_with(section))
                        .copied()
                        .collect::<Vec<_>>()
                        .join(", ")
                ))
            }
        }
        Ok(())
    }

    /// The `[use]` section: the daily distances and their shares, the days per year, the
    /// calendar aging and the rest SoC.
    fn parse_use(t: &Table) -> std::result::Result<Use, String> {
        let daily_km = match t.get("daily_km") {
            Some(v) => list(v, "use.daily_km")?,
            None => return Err("[use] needs use.daily_km".into()),
        };
        let daily_share = match t.get("daily_share") {
            Some(v) => list(v, "use.daily_share")?,
            None if daily_km.len() == 1 => vec![1.0],
            None => return Err("use.daily_share must be given with several use.daily_km".into()),
        };
        let days_per_year = match t.get("days_per_year") {
            Some(v) => num(v, "use.days_per_year")?,
            None => return Err("[use] needs use.days_per_year".into()),
        };
        let calendar = match t.get("calendar_aging") {
            None => None,
            Some(v) => match v.as_str() {
                Some("off") => None,
                Some("shared") => Some(aging::Combine::Shared),
                Some("max") => Some(aging::Combine::Max),
                Some("sum") => Some(aging::Combine::Sum),
                _ => {
                    return Err(format!(
                    "use.calendar_aging must be \"off\", \"shared\", \"sum\" or \"max\", got {v}"
                ))
                }
            },
        };
        let rest_soc = match t.get("rest_soc") {
            None => None,
            Some(v) => Some(num(v, "use.rest_soc")?),
        };
        Ok(Use {
            daily_km,
            daily_share,
            days_per_year,
            calendar,
            rest_soc,
        })
    }

    /// The ranges every setting must be in; the message names the key. The negated comparisons
    /// are deliberate: a NaN must fail them.
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    pub fn check(&self, base: &Params) -> std::result::Result<(), String> {
        let p = &self.procedure;
        if !(p.soc_cs > base.soc_min && p.soc_cs < base.soc_max) {
            return Err(format!(
                "procedure.soc_cs must lie inside (battery.soc_min, battery.soc_max) = ({}, {}), got {}",
                base.soc_min, base.soc_max, p.soc_cs
            ));
        }
        if p.kp < 0.0 {
            return Err(format!("procedure.kp must be >= 0, got {}", p.kp));
        }
        if !(p.dn_km > 0.0) {
            return Err(format!("procedure.dn_km must be > 0, got {}", p.dn_km));
        }
        if !(p.co2_g_per_g > 0.0) {
            return Err(format!(
                "procedure.co2_g_per_g_fuel must be > 0, got {}",
                p.co2_g_per_g
            ));
        }
        let c = &p.calibrate;
        if !(c.tolerance_delta_soc > 0.0) {
            return Err("procedure.cs_tolerance_delta_soc must be > 0".into());
        }
        if !(c.s_low > 0.0 && c.s_high > c.s_low) {
            return Err(format!(
                "procedure.s_low and procedure.s_high must satisfy 0 < s_low < s_high, got {} and {}",
                c.s_low, c.s_high
            ));
        }
        if !(self.charger.power_kw > 0.0) {
            return Err(format!(
                "charger.power_kw must be > 0, got {}",
                self.charger.power_kw
            ));
        }
        if !(self.charger.efficiency > 0.0 && self.charger.efficiency <= 1.0) {
            return Err(format!(
                "charger.efficiency must be in (0, 1], got {}",
                self.charger.efficiency
            ));
        }
        if let Some(u) = &self.usage {
            if u.daily_km.is_empty() {
                return Err("use.daily_km is empty".into());
            }
            if u.daily_km.iter().any(|d| *d < 0.0) {
                return Err("use.daily_km must hold distances >= 0".into());
            }
            if u.daily_share.len() != u.daily_km.len() {
                return Err(format!(
                    "use.daily_share has {} entries, use.daily_km {}: give one share per distance",
                    u.daily_share.len(),
                    u.daily_km.len()
                ));
            }
            if u.daily_share.iter().any(|x| *x < 0.0)
                || (u.daily_share.iter().sum::<f64>() - 1.0).abs() > 1e-6
            {
                return Err("use.daily_share must be shares >= 0 that sum to 1".into());
            }
            if !(u.days_per_year > 0.0 && u.days_per_year <= 366.0) {
                return Err(format!(
                    "use.days_per_year must be in (0, 366], got {}",
                    u.days_per_year
                ));
            }
            if let Some(r) = u.rest_soc {
                if !(0.0..=1.0).contains(&r) {
                    return Err(format!("use.rest_soc must be in [0, 1], got {r}"));
                }
                if u.calendar.is_none() {
                    return Err("use.rest_soc is only used with calendar aging \
                                (use.calendar_aging = \"shared\", \"sum\" or \"max\")"
                        .into());
                }
            }
        }
        Ok(())
    }
}

/// The utility factor at distance d (Sub-Annex 8 Appendix 5 paragraph 3):
/// UF(d) = 1 - exp(-sum_{i=1..10} C_i (d / d_n)^i), with d clamped to [0, d_n].
pub fn utility_factor(d_km: f64, dn_km: f64) -> f64 {
    let x = (d_km / dn_km).clamp(0.0, 1.0);
    let mut sum = 0.0;
    let mut xi = 1.0;
    for c in UF_COEFFICIENTS {
        xi *= x;
        sum += c * xi;
    }
    1.0 - (-sum).exp()
}

/// One phase of the CD test as driven by one variant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PhaseRecord {
    /// 1-based cycle number and the phase number within the cycle.
    pub cycle: u32,
    pub phase: u32,
    pub distance_m: f64,
    pub fuel_g: f64,
    /// Pack terminal energy drawn (J, > 0 discharging): dE_REESS of the phase.
    pub batt_j: f64,
    /// Positive wheel energy of the run (J).
    pub wheel_pos_j: f64,
    /// The phase's cycle energy demand as the regulation defines it (J, `cycle_energy_j`): the
    /// target trace at the variant's road load and test mass, whatever the run did.
    pub e_cycle_j: f64,
    pub ah_eff_cell: f64,
    pub soc_end: f64,
    /// Distance into the phase of its first fuel-burning step (m), +inf when none.
    pub fire_m: f64,
    pub unmet_steps: u32,
}

/// One variant's run of the procedure.
#[derive(Clone, Debug, PartialEq)]
pub struct WltpRun {
    /// The variant as the tests ran it: reference `soc_cs`, gain `kp`, calibrated s, and
    /// `soc_initial` = `soc_cs` (the CS test's start).
    pub params: Params,
    /// The CS test.
    pub cs: RunEnd,
    pub calibrated: bool,
    pub iterations: u32,
    /// Every phase driven in the CD test, the confirmation cycle included.
    pub cd: Vec<PhaseRecord>,
    /// Phases per cycle.
    pub phases_per_cycle: usize,
    /// The confirmation cycle (1-based); None when the test was capped.
    pub confirmation: Option<u32>,
}

impl WltpRun {
    /// Cycles driven in the CD test (the confirmation cycle included).
    pub fn cycles_driven(&self) -> u32 {
        self.cd.last().map_or(0, |r| r.cycle)
    }

    /// The transition cycle n: the one before the confirmation cycle, or every cycle driven when
    /// the test was capped.
    pub fn n_cd_cycles(&self) -> u32 {
        match self.confirmation {
            Some(k) => k - 1,
            None => self.cycles_driven(),
        }
    }

    /// The phases up to the end of the transition cycle.
    pub fn cd_phases(&self) -> &[PhaseRecord] {
        let n = self.n_cd_cycles();
        let end = self.cd.iter().take_while(|r| r.cycle <= n).count();
        &self.cd[..end]
    }
}

/// A simulator of one segment: every variant given over one cycle, from its `soc_initial`.
pub type Segment<'a> = dyn FnMut(&[Params], &Cycle) -> Result<Vec<RunEnd>> + 'a;

/// The variant with the procedure's energy manager: reference `soc_cs`, gain `kp`.
pub fn procedure_params(p: &Params, proc: &Procedure) -> Params {
    let mut q = *p;
    q.soc_ref_start = proc.soc_cs;
    q.soc_ref_end = proc.soc_cs;
    q.kp = proc.kp;
    q.soc_initial = proc.soc_cs;
    q
}

/// Runs the procedure for every variant together (see the module doc). `sim` is called with the
/// variants still driving, so a variant whose CD test has ended costs nothing more.
pub fn run(
    variants: &[Params],
    cycle: &Cycle,
    proc: &Procedure,
    sim: &mut Segment,
) -> Result<Vec<WltpRun>> {
    // 1. The CS test, s calibrated per variant.
    let cs_params: Vec<Params> = variants.iter().map(|p| procedure_params(p, proc)).collect();
    let cal = calibrate(&cs_params, &proc.calibrate, &mut |ps| sim(ps, cycle))?;
    let mut runs: Vec<WltpRun> = cs_params
        .iter()
        .zip(&cal)
        .map(|(p, c)| {
            let mut q = *p;
            q.s = c.s;
            WltpRun {
                params: q,
                cs: c.end,
                calibrated: c.calibrated,
                iterations: c.iterations,
                cd: Vec::new(),
                phases_per_cycle: 0,
                confirmation: None,
            }
        })
        .collect();

    // 2. The CD test, phase by phase, cycle by cycle.
    let phases = cycle.phases();
    let mut soc: Vec<f64> = runs.iter().map(|r| r.params.soc_max).collect();
    let mut active: Vec<usize> = (0..runs.len()).collect();
    for r in &mut runs {
        r.phases_per_cycle = phases.len();
    }
    for k in 1..=proc.max_cd_cycles {
        if active.is_empty() {
            break;
        }
        for (j, ph) in phases.iter().enumerate() {
            let ps: Vec<Params> = active
                .iter()
                .map(|&v| {
                    let mut q = runs[v].params;
                    q.soc_initial = soc[v];
                    q
                })
                .collect();
            let ends = sim(&ps, ph)?;
            if ends.len() != ps.len() {
                return Err(crate::Error::Internal(format!(
                    "the simulator returned {} results for {} variants",
                    ends.len(),
                    ps.len()
                )));
            }
            let d = ph.distance_m();
            let ph_steps = ph.step_inputs();
            for (&v, e) in active.iter().zip(&ends) {
                let e_cycle_j = steps_energy_j(&ph_steps, &runs[v].params);
                soc[v] = e.state.soc;
                runs[v].cd.push(PhaseRecord {
                    cycle: k,
                    phase: j as u32 + 1,
                    distance_m: d,
                    fuel_g: e.acc.fuel_g,
                    batt_j: e.acc.batt_j,
                    wheel_pos_j: e.acc.wheel_pos_j,
                    e_cycle_j,
                    ah_eff_cell: e.acc.ah_eff_cell,
                    soc_end: e.state.soc,
                    fire_m: e.acc.fire_m,
                    unmet_steps: e.acc.unmet_steps,
                });
            }
        }
        // The break-off rule on the cycle just driven.
        active.retain(|&v| {
            let r = &mut runs[v];
            let (de, ec) =
                r.cd.iter()
                    .filter(|x| x.cycle == k)
                    .fold((0.0, 0.0), |(a, b), x| (a + x.batt_j, b + x.e_cycle_j));
            if reec(de, ec) < REEC_BREAK_OFF {
                r.confirmation = Some(k);
                false
            } else {
                true
            }
        });
    }
    Ok(runs)
}

/// The rotational-mass allowance k_r of the regulation's cycle energy: the inertia term is
/// (1 + k_r) TM a (EU 2017/1151 Annex XXI Sub-Annex 7 paragraph 5).
pub const CYCLE_ENERGY_KR: f64 = 0.03;

/// The cycle energy demand of a trace (J) as the regulation defines it for REEC (EU 2017/1151
/// Annex XXI Sub-Annex 7 paragraph 5; (W.1) of docs/MODEL.md): the sum over the trace's steps of
/// F_i d_i where F_i > 0, with F_i = f0 + f1 v + f2 v^2 + (1 + k_r) TM a, v the step's mean
/// speed, a its acceleration, d_i = v dt, and f0 the variant's at its test mass TM (4.11a,
/// 4.13b). It is a property of the target trace and the road load, not of the run: a run that
/// brakes on friction or cannot follow the trace has the same E_cycle.
pub fn cycle_energy_j(cycle: &Cycle, p: &Params) -> f64 {
    steps_energy_j(&cycle.step_inputs(), p)
}

/// `cycle_energy_j` over a trace's steps (`Cycle::step_inputs`), which the CD test builds once
/// per phase for every variant. The coast-down part is (4.11)'s on the flat.
fn steps_energy_j(steps: &[crate::cycle::StepInput], p: &Params) -> f64 {
    let tm = p.vehicle_mass_kg();
    let f0 = p.f0_n();
    steps
        .iter()
        .map(|s| {
            let v = s.v_mps;
            let coast = crate::model::vehicle::road_load_n(
                f0,
                p.f1_n_per_mps,
                p.f2_n_per_mps2,
                tm,
                p.gravity_mps2,
                v,
                0.0,
            );
            let f = coast + (1.0 + CYCLE_ENERGY_KR) * tm * s.a_mps2;
            if f > 0.0 && v > 0.0 {
                f * v * s.dt_s
            } else {
                0.0
            }
        })
        .sum()
}

/// REEC = |dE_REESS| / E_cycle; 0 for a cycle without energy demand.
pub fn reec(de_reess_j: f64, e_cycle_j: f64) -> f64 {
    if e_cycle_j > 0.0 {
        de_reess_j.abs() / e_cycle_j
    } else {
        0.0
    }
}

/// The procedure's figures (results.csv columns, names as in the issue that specified them).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct WltpFigures {
    pub aer_km: f64,
    pub eaer_km: f64,
    pub r_cdc_km: f64,
    pub n_cd_cycles: u32,
    pub cd_capped: bool,
    pub uf_cd: f64,
    pub fc_cs_l_per_100km: f64,
    pub co2_cs_g_per_km: f64,
    pub fc_weighted_l_per_100km: f64,
    pub co2_weighted_g_per_km: f64,
    pub ec_weighted_kwh_per_100km: f64,
    /// Fuel of the CS test after the charge-balance correction (g).
    pub fuel_cs_corr_g: f64,
    /// Grid energy to recharge after the CD test (kWh, AC).
    pub e_ac_kwh: f64,
    /// Severity-weighted cell Ah per day, years and km to end of life under `[use]` (empty
    /// without one).
    pub ah_eff_per_day: Option<f64>,
    pub years_to_eol: Option<f64>,
    pub km_to_eol_use: Option<f64>,
}

/// The CS test's charge-balance correction (Sub-Annex 8 Appendix 2): applied when the battery
/// energy change exceeds the threshold share of the fuel energy (0.5 % for four phases, 1 % for
/// three, 1.5 % for two or one); the residual terminal energy is priced in fuel at the declared
/// price `s_price` (the same for every variant), fuel_corr = fuel + s_price dE / Q_lhv.
pub fn cs_corrected_fuel_g(
    fuel_g: f64,
    batt_j: f64,
    phases: usize,
    s_price: f64,
    lhv_j_per_g: f64,
) -> f64 {
    let threshold = match phases {
        p if p >= 4 => 0.005,
        3 => 0.01,
        _ => 0.015,
    };
    let e_fuel = fuel_g * lhv_j_per_g;
    if e_fuel > 0.0 && batt_j.abs() / e_fuel <= threshold {
        fuel_g
    } else {
        fuel_g + s_price * batt_j / lhv_j_per_g
    }
}

/// The pack's recharge from `soc_from` to `soc_to` at the charger's constant grid power: the
/// cell C-rate and the AC energy (J). The terminal current solves P = U I on the charge branch
/// (4.24 over current) at the mean OCV of the range and the resistances of the middle SoC,
/// limited to the pack's charge current; the terminal voltage U is that of the current drawn.
pub fn recharge(
    pt: &Powertrain,
    p: &Params,
    charger: &Charger,
    soc_from: f64,
    soc_to: f64,
) -> (f64, f64) {
    let dsoc = (soc_to - soc_from).max(0.0);
    let mid = 0.5 * (soc_from + soc_to);
    let voc = battery::pack_voc_v(p.n_series, curve_mean(&pt.cell.ocv_v, soc_from, soc_to));
    let (r_ch, _) = pt.cell.resistances_at(mid);
    let chg = battery::pack_branch(&pt.cell, voc, &r_ch, p.n_series, p.n_parallel, true);
    let p_term = charger.power_kw * 1000.0 * charger.efficiency;
    // Charging power is negative (4.23 sign); a charging current always exists.
    let (i, _) = battery::branch_current_a(&chg, -p_term);
    let i = (-i.unwrap_or(0.0)).min(p.pack_charge_limit_a());
    let seg = chg.segment_of_current(i);
    let u = battery::branch_voltage_v(&chg, seg, -i);
    let ah_pack = dsoc * p.pack_capacity_ah();
    let e_term_j = ah_pack * 3600.0 * u;
    let c_rate = i / p.n_parallel / p.cell_capacity_ah;
    (c_rate, e_term_j / charger.efficiency)
}

/// The figures of one variant's run (see the module doc and docs/MODEL.md "The PHEV procedure").
pub fn figures(
    pt: &Powertrain,
    run: &WltpRun,
    settings: &Settings,
    s_price: f64,
    cycle_distance_m: f64,
) -> WltpFigures {
    let p = &run.params;
    let proc = &settings.procedure;
    let density_g_per_l = p.fuel_density_kg_per_l * 1000.0;
    let co2 = proc.co2_g_per_g;

    // CS test, corrected.
    let cs_km = cycle_distance_m / 1000.0;
    let fuel_cs = cs_corrected_fuel_g(
        run.cs.acc.fuel_g,
        run.cs.acc.batt_j,
        run.phases_per_cycle,
        s_price,
        p.fuel_lhv_j_per_g,
    );
    let per_km = |x: f64, km: f64| if km > 0.0 { x / km } else { f64::NAN };
    let fc_cs = per_km(fuel_cs / density_g_per_l * 100.0, cs_km);
    let co2_cs = per_km(fuel_cs * co2, cs_km);

    // CD phases up to the end of the transition cycle.
    let cd = run.cd_phases();
    // + 0.0: an empty sum is -0.0, and no distance is 0.
    let r_cdc_m: f64 = cd.iter().map(|r| r.distance_m).sum::<f64>() + 0.0;
    let mut aer_m = 0.0;
    for r in &run.cd {
        if r.fire_m.is_finite() {
            aer_m += r.fire_m;
            break;
        }
        aer_m += r.distance_m;
    }
    let cd_km = r_cdc_m / 1000.0;
    let cd_fuel: f64 = cd.iter().map(|r| r.fuel_g).sum();
    let co2_cd_avg = per_km(cd_fuel * co2, cd_km);
    let eaer_km = if co2_cs > 0.0 && cd_km > 0.0 {
        (co2_cs - co2_cd_avg) / co2_cs * cd_km
    } else {
        f64::NAN
    };

    // The grid energy to recharge after the whole CD test, shared among the CD phases by their
    // battery energy.
    let soc_end = run.cd.last().map_or(p.soc_max, |r| r.soc_end);
    let (_, e_ac_j) = recharge(pt, p, &settings.charger, soc_end, p.soc_max);
    let de_cd: f64 = cd.iter().map(|r| r.batt_j).sum();

    let (mut uf_sum, mut d, mut uf_prev) = (0.0, 0.0, 0.0);
    let (mut fc_w, mut co2_w, mut ec_w) = (0.0, 0.0, 0.0);
    for r in cd {
        d += r.distance_m / 1000.0;
        let uf = utility_factor(d, proc.dn_km);
        let w = uf - uf_prev;
        uf_prev = uf;
        uf_sum += w;
        let km = r.distance_m / 1000.0;
        if km > 0.0 {
            fc_w += w * r.fuel_g / density_g_per_l * 100.0 / km;
            co2_w += w * r.fuel_g * co2 / km;
            if de_cd > 0.0 {
                ec_w += w * e_ac_j * (r.batt_j / de_cd) / 3.6e6 * 100.0 / km;
            }
        }
    }
    fc_w += (1.0 - uf_sum) * fc_cs;
    co2_w += (1.0 - uf_sum) * co2_cs;

    let mut f = WltpFigures {
        aer_km: aer_m / 1000.0,
        eaer_km,
        r_cdc_km: cd_km,
        n_cd_cycles: run.n_cd_cycles(),
        cd_capped: run.confirmation.is_none(),
        uf_cd: uf_sum,
        fc_cs_l_per_100km: fc_cs,
        co2_cs_g_per_km: co2_cs,
        fc_weighted_l_per_100km: fc_w,
        co2_weighted_g_per_km: co2_w,
        ec_weighted_kwh_per_100km: ec_w,
        fuel_cs_corr_g: fuel_cs,
        e_ac_kwh: e_ac_j / 3.6e6,
        ..WltpFigures::default()
    };
    if let Some(u) = &settings.usage {
        let life = daily_life(pt, run, &settings.charger, u, cycle_distance_m);
        f.ah_eff_per_day = Some(life.ah_eff_per_day);
        f.years_to_eol = Some(life.years_to_eol);
        f.km_to_eol_use = Some(life.km_to_eol);
    }
    f
}

/// Battery life under daily use.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Life {
    pub ah_eff_per_day: f64,
    pub years_to_eol: f64,
    pub km_to_eol: f64,
}

/// Cumulative (distance km, severity-weighted cell Ah, SoC) of a day's drive of `d_km` from
/// `soc_max`: the CD test's curve, piecewise linear between phase ends; past its end, the CS
/// test's Ah per km and the SoC the CD test ended at.
pub fn drive_at(run: &WltpRun, d_km: f64, cs_distance_m: f64) -> (f64, f64) {
    let (mut d0, mut a0, mut s0) = (0.0, 0.0, run.params.soc_max);
    for r in &run.cd {
        let d1 = d0 + r.distance_m / 1000.0;
        let a1 = a0 + r.ah_eff_cell;
        if d_km <= d1 {
            let f = if d1 > d0 {
                (d_km - d0) / (d1 - d0)
            } else {
                1.0
            };
            return (a0 + f * (a1 - a0), s0 + f * (r.soc_end - s0));
        }
        d0 = d1;
        a0 = a1;
        s0 = r.soc_end;
    }
    let cs_km = cs_distance_m / 1000.0;
    let rate = if cs_km > 0.0 {
        run.cs.acc.ah_eff_cell / cs_km
    } else {
        0.0
    };
    (a0 + rate * (d_km - d0), s0)
}

/// Years and km to end of life under daily use (MODEL.md "Aging" and "Battery life under daily
/// use"): each day drives its distance from `soc_max` and recharges to `soc_max` at the charger's
/// C-rate; the day's severity-weighted Ah (drive + charge, Wang's law through the severity factor)
/// against Gamma(c_nom, T_nom), with calendar aging at rest when `use.calendar_aging` selects it ((A.2) to (A.4)).
pub fn daily_life(
    pt: &Powertrain,
    run: &WltpRun,
    charger: &Charger,
    u: &Use,
    cs_distance_m: f64,
) -> Life {
    let p = &run.params;
    let mut ah_day = 0.0;
    let mut km_day = 0.0;
    for (&d, &share) in u.daily_km.iter().zip(&u.daily_share) {
        let (a_drive, soc_end) = drive_at(run, d, cs_distance_m);
        let (c_chg, _) = recharge(pt, p, charger, soc_end, p.soc_max);
        let ah_chg = (p.soc_max - soc_end).max(0.0) * p.cell_capacity_ah;
        let sigma = aging::severity(c_chg, p.cell_temp_k, p.c_nom, p.t_nom_k);
        ah_day += share * (a_drive + sigma * ah_chg);
        km_day += share * d;
    }
    // (A.2) to (A.4): calendar aging at the rest SoC with the cycle aging; without it, the
    // cycle life alone (no calendar rate, whose maximum is then the cycle life).
    let (cal_rate, combine) = match u.calendar {
        Some(combine) => (
            aging::calendar_rate(u.rest_soc.unwrap_or(p.soc_max), p.cell_temp_k),
            combine,
        ),
        None => (0.0, aging::Combine::Max),
    };
    let years = aging::years_to_eol(
        cal_rate,
        ah_day * u.days_per_year,
        aging::rate_term(p.c_nom, p.t_nom_k),
        p.eol_loss_pct,
        combine,
    );
    Life {
        ah_eff_per_day: ah_day,
        years_to_eol: years,
        km_to_eol: years * u.days_per_year * km_day,
    }
}
