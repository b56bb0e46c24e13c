//! Every key a design file takes, with its unit and meaning: `hevsweep keys`.
//!
//! The keys themselves come from the modules that parse them (`Params::KEYS`, the design's shared
//! keys, `config::PROCEDURE_KEYS`, `config::CONTROLLER_KEYS`); this module adds a one-line meaning to each, and the
//! unit from the key's name suffix (`_kg`, `_rpm`, `_pct`...) or, for the keys whose name has
//! none, from `UNITS`. A key without a meaning here is a test failure, not a silent gap.

use serde::Serialize;

use crate::params::Params;

/// One design key.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct KeyInfo {
    /// The dotted key (`section.key`), or a top-level key (`name`).
    pub key: &'static str,
    /// The unit of its value; None for text, paths and tables.
    pub unit: Option<&'static str>,
    /// A `Params` key: may be a `[sweep.axes]` axis or set in `[[variants]]`.
    pub sweepable: bool,
    pub meaning: &'static str,
}

/// Top-level keys of a design (sections aside).
const TOP: &[&str] = &["name", "base", "cycle", "variants", "sweep"];

/// Name suffixes and the units they stand for, the longest first where one ends another.
const SUFFIX_UNITS: &[(&str, &str)] = &[
    ("_n_per_mps2", "N/(m/s)^2"),
    ("_j_per_k", "J/K"),
    ("_w_per_k", "W/K"),
    ("_n_per_mps", "N/(m/s)"),
    ("_j_per_kg", "J/kg"),
    ("_kg_per_l", "kg/L"),
    ("_g_per_ah", "g/Ah"),
    ("_g_per_g_fuel", "g/g"),
    ("_delta_soc", "1 (SoC)"),
    ("_kgm2", "kg m^2"),
    ("_mps2", "m/s^2"),
    ("_rpm", "rpm"),
    ("_pct", "%"),
    ("_frac", "1"),
    ("_ratio", "1"),
    ("_kg", "kg"),
    ("_ah", "Ah"),
    ("_kw", "kW"),
    ("_km", "km"),
    ("_a", "A"),
    ("_c", "°C"),
    ("_g", "g"),
    ("_m", "m"),
    ("_n", "N"),
    ("_w", "W"),
    ("_v", "V"),
];

/// Numeric keys whose name carries no unit suffix, and their unit ("1": dimensionless).
const UNITS: &[(&str, &str)] = &[
    ("battery.cell_v_min", "V"),
    ("battery.cell_v_max", "V"),
    ("gearbox.gear_ratios", "1"),
    ("gearbox.front_efficiency", "1"),
    ("machine.rear_efficiency", "1"),
    ("battery.n_series", "cells"),
    ("battery.n_parallel", "strings"),
    ("battery.soc_min", "1 (SoC)"),
    ("battery.soc_max", "1 (SoC)"),
    ("battery.soc_initial", "1 (SoC)"),
    ("auxiliaries.dcdc_efficiency", "1"),
    ("aging.c_nom", "C-rate (1/h)"),
    ("aging.throughput_directions", "directions (1 or 2)"),
    ("use.charge_target_soc", "1 (SoC)"),
    ("use.charge_at_departure", "0 or 1"),
    ("use.charged_days_share", "1"),
    ("thermal.lumped", "0 or 1"),
    ("thermal.cooling_cop", "1"),
    ("thermal.heating_cop", "1"),
    ("battery.hyst_initial", "1"),
    ("ecms.s", "1"),
    ("ecms.s_price", "1"),
    ("ecms.kp", "1/SoC"),
    ("ecms.s_floor", "1"),
    ("performance.soc", "1 (SoC)"),
    ("performance.tyre_friction", "1"),
    ("performance.front_load_share", "1"),
    ("vehicle.rolling_coeff", "1"),
    ("ecms.soc_ref_start", "1 (SoC)"),
    ("ecms.soc_ref_end", "1 (SoC)"),
    ("ecms.n_split", "points"),
    ("ecms.u_min", "1"),
    ("procedure.soc_cs", "1 (SoC)"),
    ("procedure.kp", "1/SoC"),
    ("procedure.max_cd_cycles", "cycles"),
    ("procedure.s_low", "1"),
    ("procedure.s_high", "1"),
    ("procedure.max_iter", "runs"),
    ("charger.efficiency", "1"),
    ("use.daily_share", "1"),
    ("use.days_per_year", "days/year"),
    ("use.rest_soc", "1 (SoC)"),
    ("controller.soc_points", "points"),
    ("controller.soc_grid_min", "1 (SoC)"),
    ("controller.soc_grid_max", "1 (SoC)"),
    ("controller.soc_target", "1 (SoC)"),
];

/// Keys whose value is text, a path or a table: no unit.
const NO_UNIT: &[&str] = &[
    "name",
    "base",
    "cycle",
    "variants",
    "sweep",
    "engine.fuel_map",
    "engine.full_load_curve",
    "engine.motoring_curve",
    "machine.efficiency_map",
    "machine.torque_curve",
    "battery.cell_table",
    "procedure.kind",
    "use.calendar_aging",
    "climate.profile",
    "controller.kind",
];

/// One line per key.
const MEANINGS: &[(&str, &str)] = &[
    ("name", "the design's name (summaries, variant names)"),
    (
        "base",
        "a design file this one overrides key by key (relative to this file)",
    ),
    (
        "cycle",
        "the drive cycle CSV run without --cycle (relative to this file)",
    ),
    (
        "variants",
        "[[variants]]: a list of named variants, each setting sweepable keys",
    ),
    (
        "sweep",
        "[sweep]: sampling, axes, constraints, calibration, cycles, objectives (docs/SCALING.md); with a base design it replaces the base's [sweep] unless it sets extends = true",
    ),
    (
        "vehicle.mro_less_pack_kg",
        "mass in running order (kerb mass with a 75 kg driver) without the battery pack",
    ),
    (
        "vehicle.max_laden_mass_kg",
        "technically permissible maximum laden mass (the test mass takes 15 % of the load it allows)",
    ),
    (
        "vehicle.pack_overhead_frac",
        "pack mass beyond its cells, as a fraction of the cell mass",
    ),
    (
        "vehicle.rolling_coeff",
        "rolling-resistance coefficient: the constant road-load term's part proportional to the test mass",
    ),
    (
        "vehicle.f0_rest_n",
        "the constant road-load term's part that does not depend on mass",
    ),
    (
        "vehicle.f1_n_per_mps",
        "road-load coefficient: term linear in speed",
    ),
    (
        "vehicle.f2_n_per_mps2",
        "road-load coefficient: term in speed squared",
    ),
    ("vehicle.wheel_radius_m", "dynamic wheel radius"),
    (
        "vehicle.wheel_inertia_kgm2",
        "rotational inertia of all four wheels",
    ),
    ("vehicle.gravity_mps2", "gravitational acceleration"),
    (
        "engine.fuel_map",
        "engine fuel-rate map CSV (speed x torque)",
    ),
    (
        "engine.full_load_curve",
        "engine full-load torque curve CSV",
    ),
    (
        "engine.motoring_curve",
        "engine motoring (drag) torque curve CSV",
    ),
    ("engine.inertia_kgm2", "rotational inertia of the engine"),
    ("engine.idle_speed_rpm", "engine idle speed"),
    ("engine.max_speed_rpm", "engine speed limit"),
    ("engine.start_penalty_g", "fuel charged per engine start"),
    (
        "engine.fuel_lhv_j_per_kg",
        "lower heating value of the fuel",
    ),
    (
        "engine.fuel_density_kg_per_l",
        "fuel density (for L/100 km)",
    ),
    ("gearbox.gear_ratios", "gearbox ratios, first gear first"),
    (
        "gearbox.front_final_drive_ratio",
        "front axle final-drive ratio",
    ),
    (
        "gearbox.front_efficiency",
        "gearbox and front final-drive efficiency",
    ),
    (
        "machine.efficiency_map",
        "electric machine efficiency map CSV (speed x torque)",
    ),
    (
        "machine.torque_curve",
        "electric machine maximum torque curve CSV",
    ),
    (
        "machine.inertia_kgm2",
        "rotational inertia of the machine's rotor",
    ),
    ("machine.max_speed_rpm", "electric machine speed limit"),
    (
        "machine.rear_final_drive_ratio",
        "rear axle reduction ratio (machine to wheel)",
    ),
    (
        "machine.rear_efficiency",
        "rear reduction and differential efficiency",
    ),
    (
        "battery.cell_table",
        "cell OCV and resistance table CSV (over SoC)",
    ),
    ("battery.n_series", "cells in series"),
    ("battery.n_parallel", "strings of cells in parallel"),
    ("battery.cell_capacity_ah", "nominal cell capacity"),
    ("battery.cell_mass_kg", "mass of one cell"),
    (
        "battery.cell_max_discharge_a",
        "cell continuous discharge current limit",
    ),
    ("battery.cell_max_charge_a", "cell charge current limit"),
    (
        "battery.pack_max_current_a",
        "pack current limit (either direction)",
    ),
    ("battery.soc_min", "lowest SoC the energy manager may use"),
    ("battery.soc_max", "highest SoC the energy manager may use"),
    (
        "battery.soc_initial",
        "SoC at the start of a single-cycle run",
    ),
    ("battery.cell_v_min", "cell discharge cut-off voltage"),
    ("battery.cell_v_max", "cell charge cut-off voltage"),
    ("battery.cell_temp_c", "cell temperature where the pack is held (thermal.lumped = 0): its aging and resistances (MODEL.md 4.31); the temperature the controllers price aging at"),
    (
        "auxiliaries.power_w",
        "auxiliary electric load, drawn throughout",
    ),
    (
        "auxiliaries.dcdc_efficiency",
        "efficiency of the DC/DC converter feeding the auxiliaries",
    ),
    ("aging.c_nom", "nominal C-rate of the aging severity factor"),
    (
        "aging.t_nom_c",
        "nominal temperature of the aging severity factor",
    ),
    ("aging.eol_loss_pct", "capacity loss at end of life"),
    (
        "aging.throughput_directions",
        "the charge the Ah-throughput counts: 2, moved in both directions (A = sum |I_cell| dt, the severity-factor literature and TUM's model of this cell); 1, drawn only (Wang et al.'s cycles x DOD x capacity)",
    ),
    (
        "ecms.s",
        "ECMS equivalence factor (price of battery energy in fuel)",
    ),
    (
        "ecms.alpha_g_per_ah",
        "ECMS price of severity-weighted cell throughput",
    ),
    (
        "machine.drag_iron_w",
        "the machine's open-circuit iron loss at zero torque at its top speed (scales as speed^1.5)",
    ),
    (
        "machine.drag_mech_w",
        "the machine's bearing and windage loss at its top speed (scales as speed^2)",
    ),
    (
        "performance.soc",
        "SoC of the pack's power for 0 to 100 km/h and the electric top speed",
    ),
    (
        "performance.tyre_friction",
        "tyre-road friction coefficient limiting each axle's force (performance figures)",
    ),
    (
        "performance.front_load_share",
        "front axle's static share of the weight (performance figures)",
    ),
    (
        "ecms.s_floor",
        "floor of the adaptive equivalence factor (> 0: regeneration always has a value)",
    ),
    (
        "ecms.kp",
        "adaptive ECMS gain on the SoC's distance from its reference",
    ),
    (
        "ecms.soc_ref_start",
        "adaptive ECMS: SoC reference at the cycle's start",
    ),
    (
        "ecms.soc_ref_end",
        "adaptive ECMS: SoC reference at the cycle's end (linear in distance)",
    ),
    (
        "ecms.n_split",
        "torque-split points per gear (traction) and recovery shares (braking)",
    ),
    (
        "ecms.u_min",
        "lowest torque split u of the candidate grid (below 0 the machine generates)",
    ),
    (
        "ecms.s_price",
        "declared price of battery energy for SoC corrections (default: ecms.s)",
    ),
    (
        "procedure.kind",
        "\"single\": one cycle; \"wltp\": the WLTP CD and CS tests",
    ),
    ("procedure.soc_cs", "WLTP: the charge-sustaining SoC level"),
    (
        "procedure.kp",
        "WLTP: adaptive ECMS gain around procedure.soc_cs",
    ),
    (
        "procedure.max_cd_cycles",
        "WLTP: most cycles of the charge-depleting test",
    ),
    (
        "procedure.dn_km",
        "WLTP: the utility factor's normalisation distance",
    ),
    (
        "procedure.co2_g_per_g_fuel",
        "CO2 emitted per gram of fuel burnt",
    ),
    (
        "procedure.cs_tolerance_delta_soc",
        "WLTP: CS calibration tolerance on |delta SoC|",
    ),
    (
        "procedure.s_low",
        "WLTP: CS calibration bracket of s, low end",
    ),
    (
        "procedure.s_high",
        "WLTP: CS calibration bracket of s, high end",
    ),
    (
        "procedure.max_iter",
        "WLTP: most simulations of the CS calibration",
    ),
    ("charger.power_kw", "charger power (AC side)"),
    (
        "battery.v_rc_initial_v",
        "the cell's RC-branch voltage at the start (> 0 after discharge)",
    ),
    (
        "battery.hyst_initial",
        "the cell's hysteresis state at the start (-1 after discharge, 1 after charge)",
    ),
    (
        "thermal.lumped",
        "1: the pack's temperature is the lumped model's state (MODEL.md \"Pack temperature\"); 0: held at battery.cell_temp_c",
    ),
    (
        "thermal.cell_heat_capacity_j_per_k",
        "heat capacity per cell, its share of the pack's structure included",
    ),
    (
        "thermal.cell_conductance_w_per_k",
        "thermal conductance to the ambient air per cell",
    ),
    (
        "thermal.band_low_c",
        "the thermal loop heats below this while the car is on",
    ),
    (
        "thermal.band_high_c",
        "the thermal loop cools above this while the car is on",
    ),
    (
        "thermal.loop_heat_w",
        "the heat the thermal loop moves at full power",
    ),
    (
        "thermal.cooling_cop",
        "heat the loop removes per W of electricity (drawn through the DC/DC)",
    ),
    (
        "thermal.heating_cop",
        "heat the loop adds per W of electricity",
    ),
    (
        "thermal.initial_c",
        "the pack's temperature at the start; -273.15 (the default): the drive's ambient",
    ),
    (
        "climate.drive_ambient_c",
        "the air the drives run in (default: the climate profile's annual mean, else 25)",
    ),
    (
        "climate.profile",
        "monthly mean air temperatures (CSV month,ambient_c, relative to this file): the pack parks and charges in them",
    ),
    (
        "use.charge_target_soc",
        "the SoC a charge ends at (held to battery.soc_max)",
    ),
    (
        "use.charge_at_departure",
        "0: charged on arrival, the pack rests at the target; 1: charged just before departure, it rests at the SoC the drive ended at",
    ),
    (
        "use.charged_days_share",
        "the share of days the car is charged (the days evenly spread; on the others the next drive starts where the last ended)",
    ),
    (
        "charger.efficiency",
        "charging efficiency, grid to pack terminals",
    ),
    ("use.daily_km", "daily-use life: the daily distances driven"),
    (
        "use.daily_share",
        "daily-use life: each distance's share of driving days",
    ),
    ("use.days_per_year", "daily-use life: driving days per year"),
    (
        "use.calendar_aging",
        "calendar aging: \"off\", \"shared\", \"sum\" or \"max\"",
    ),
    (
        "use.rest_soc",
        "holds the SoC the pack rests at between drives at one value (absent: it follows from the charging habit, use.charge_*)",
    ),
    (
        "controller.kind",
        "energy manager: \"ecms\", \"dp\" or \"both\"",
    ),
    ("controller.soc_points", "DP: SoC grid points"),
    (
        "controller.soc_grid_min",
        "DP: SoC grid's low end (default battery.soc_min)",
    ),
    (
        "controller.soc_grid_max",
        "DP: SoC grid's high end (default battery.soc_max)",
    ),
    (
        "controller.soc_target",
        "DP: terminal condition SoC_end >= this (default battery.soc_initial)",
    ),
];

/// Every design key, in file order: top-level keys, then section by section as the base
/// design lays them out.
pub fn all() -> Vec<KeyInfo> {
    let mut names: Vec<&'static str> = TOP.to_vec();
    let sections = crate::design::SECTIONS;
    let shared = crate::design::shared_keys();
    for s in sections {
        let in_section = |k: &&'static str| k.split_once('.').is_some_and(|(a, _)| a == *s);
        names.extend(Params::KEYS.iter().copied().filter(in_section));
        names.extend(shared.iter().copied().filter(in_section));
    }
    names.extend(crate::config::PROCEDURE_KEYS);
    // The parameters of the optional sections ([charger], [use]).
    let in_required = |k: &&'static str| {
        k.split_once('.')
            .is_some_and(|(a, _)| sections.contains(&a))
    };
    names.extend(Params::KEYS.iter().copied().filter(|k| !in_required(k)));
    names.extend(crate::config::CONTROLLER_KEYS);
    names
        .into_iter()
        .map(|key| KeyInfo {
            key,
            unit: unit(key),
            sweepable: Params::KEYS.contains(&key),
            meaning: meaning(key),
        })
        .collect()
}

/// The unit of a key's value: its name suffix's, else `UNITS`'s; None for text and paths.
pub fn unit(key: &str) -> Option<&'static str> {
    if NO_UNIT.contains(&key) {
        return None;
    }
    if let Some((_, u)) = UNITS.iter().find(|(k, _)| *k == key) {
        return Some(u);
    }
    SUFFIX_UNITS
        .iter()
        .find(|(suffix, _)| key.ends_with(suffix))
        .map(|(_, u)| *u)
}

/// The key's one-line meaning ("" for a key this table lacks; a unit test forbids that).
pub fn meaning(key: &str) -> &'static str {
    MEANINGS
        .iter()
        .find(|(k, _)| *k == key)
        .map_or("", |(_, m)| m)
}

/// The listing `hevsweep keys` prints.
pub fn table(keys: &[KeyInfo]) -> String {
    let w = keys.iter().map(|k| k.key.len()).max().unwrap_or(3);
    let wu = keys
        .iter()
        .map(|k| k.unit.unwrap_or("").chars().count())
        .max()
        .unwrap_or(4)
        .max(4);
    let mut s = format!("{:<w$}  {:<wu$}  sweep  meaning\n", "key", "unit");
    for k in keys {
        s += &format!(
            "{:<w$}  {:<wu$}  {:<5}  {}\n",
            k.key,
            k.unit.unwrap_or(""),
            if k.sweepable { "yes" } else { "" },
            k.meaning
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_key_has_a_meaning_and_numbers_a_unit() {
        let keys = all();
        for k in &keys {
            assert!(!k.meaning.is_empty(), "{} has no meaning", k.key);
            assert!(
                k.unit.is_some() || NO_UNIT.contains(&k.key),
                "{} has no unit",
                k.key
            );
        }
        let mut names: Vec<&str> = keys.iter().map(|k| k.key).collect();
        let n = names.len();
        names.sort();
        names.dedup();
        assert_eq!(names.len(), n, "a key listed twice");
        // Nothing in the tables that is not a key.
        for (k, _) in MEANINGS.iter().chain(UNITS) {
            assert!(names.contains(k), "{k} is no design key");
        }
        for k in NO_UNIT {
            assert!(names.contains(k), "{k} is no design key");
        }
    }

    #[test]
    fn units_come_from_the_suffix() {
        assert_eq!(unit("vehicle.mro_less_pack_kg"), Some("kg"));
        assert_eq!(unit("vehicle.f0_rest_n"), Some("N"));
        assert_eq!(unit("vehicle.f2_n_per_mps2"), Some("N/(m/s)^2"));
        assert_eq!(unit("engine.idle_speed_rpm"), Some("rpm"));
        assert_eq!(unit("battery.cell_temp_c"), Some("°C"));
        assert_eq!(unit("battery.cell_max_charge_a"), Some("A"));
        assert_eq!(unit("ecms.alpha_g_per_ah"), Some("g/Ah"));
        assert_eq!(unit("battery.n_series"), Some("cells"));
        assert_eq!(unit("battery.cell_v_min"), Some("V"));
        assert_eq!(unit("engine.fuel_map"), None);
    }
}
