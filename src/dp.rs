//! The optimal benchmark: deterministic dynamic programming over the SoC (MODEL.md "Dynamic
//! programming"), the f64 CPU reference.
//!
//! The DP uses the ECMS's own model and candidates: at a grid state (SoC, engine on or off) it
//! calls `ecms::evaluate` for every candidate of the step, exactly as `ecms::decide` does, and
//! prices a candidate by the ECMS's terms without the equivalence factor: fuel (g), the start
//! penalty, and alpha times the severity-weighted cell throughput (D.1). Its state moves to the
//! candidate's own `soc_next` and engine state.
//!
//! Boundaries follow the level-set method (Elbert, Ebbesen and Guzzella, IEEE TCST 21 (2013)
//! 924): beside the cost-to-go J it carries a level-set function psi, the least terminal-constraint
//! violation reachable from a state (D.3). psi_N(x) = target - x, and a state is feasible when
//! psi <= 0. A candidate may be chosen only if psi at its next state is <= 0; where none is, the
//! state keeps the candidate of least psi, and its J stays finite (the cost along that path). No
//! penalty enters J, and interpolating J next to an infeasible neighbour never marks a feasible
//! state infeasible.
//!
//! The forward pass starts at the variant's real initial SoC and, at every step, re-optimises
//! over the candidates with J and psi of the next step interpolated at each candidate's exact next
//! SoC. The decision is then applied with `ecms::apply`, so every accumulator, and so every
//! results.csv column, comes from the same step physics as an ECMS run.

use rayon::prelude::*;

use crate::config::{grid, layers, DpOptions, Grid};
use crate::cycle::{Cycle, StepInput};
use crate::ecms::{self, Accum, Candidate, Drive, State, StepConsts, VariantConsts};
use crate::model::Powertrain;
use crate::params::Params;
use crate::run::RunEnd;

/// The DP beside an ECMS row (`--controller both`): written after the row's other columns.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct DpGap {
    /// The DP's fuel over the cycle (g), charge-sustaining from the row's initial SoC.
    pub fuel_dp_g: f64,
    pub soc_final_dp: f64,
    /// The ECMS's fuel corrected to the DP's final SoC at `ecms.s_price`, minus the DP's fuel,
    /// over the DP's fuel (%).
    pub dp_gap_pct: f64,
    /// The DP's total cost (g): its fuel plus the aging price alpha A_eff, the sum of (D.1).
    pub cost_dp_g: f64,
    /// The ECMS's total cost at the DP's final SoC (its corrected fuel plus alpha A_eff), minus
    /// the DP's, over the DP's (%; (D.6)). The DP minimises this cost, not the fuel alone, so
    /// with alpha > 0 it is the gap that a DP at least as good as the ECMS keeps >= 0.
    pub cost_gap_pct: f64,
}

/// A state's psi below this is feasible (psi is a SoC difference; the margin absorbs the rounding
/// of the interpolation).
const PSI_FEASIBLE: f64 = 1e-12;

/// Grid points times steps from which one variant's DP shows its own progress (where
/// `progress::allow_within` turned it on): a few seconds of work on two cores.
const DP_PROGRESS_FROM: usize = 500_000;

/// The coarsest grid spacing the DP is taken at without a warning: a second's largest SoC move
/// (about 1e-3, `TARGET_HEADROOM`'s ten steps). The grid-convergence study (docs/VALIDATION.md)
/// finds 2.5e-4 within 0.02 % of the finest grid; a grid coarser than one step's move cannot
/// resolve the choices its optimum is made of.
pub const COARSE_SPACING: f64 = 1e-3;

/// A warning when the DP grid of variant `p` is too coarse for its optimum to be converged
/// (spacing over [`COARSE_SPACING`]); None when it is fine.
pub fn coarse_grid_warning(p: &Params, opts: &DpOptions) -> Option<String> {
    let g = grid(p, opts, opts.target(p));
    (g.step > COARSE_SPACING).then(|| {
        format!(
            "the DP's SoC grid of {} points spaces them {:.3e} apart, coarser than {COARSE_SPACING:e} (a second's largest SoC move): its optimum is not converged (docs/VALIDATION.md: 3201 points on the base window are within 0.02 % of the finest grid), so its fuel and dp_gap_pct are not a benchmark; raise --soc-points or narrow --soc-grid",
            g.n, g.step
        )
    })
}

/// The runs of `ends` (of the variants `ps`) that end below their terminal target
/// ([`DpOptions::target`]) by more than the floor rule's tolerance
/// (`ecms::SOC_FLOOR_TOLERANCE`): the target could not be reached on this cycle. Each such run
/// gets one more unmet step (its row is then off the front and counted with unmet steps);
/// returns (index, end SoC, target) of each.
pub fn flag_missed_targets(
    ps: &[Params],
    ends: &mut [RunEnd],
    opts: &DpOptions,
) -> Vec<(usize, f64, f64)> {
    let mut missed = Vec::new();
    for (k, (p, e)) in ps.iter().zip(ends.iter_mut()).enumerate() {
        let target = opts.target(p);
        if e.state.soc < target - ecms::SOC_FLOOR_TOLERANCE {
            e.acc.unmet_steps += 1;
            missed.push((k, e.state.soc, target));
        }
    }
    missed
}

/// The stage cost of a candidate (D.1): fuel over the step, the start penalty, and the aging
/// price alpha sigma |I_cell| dt / 3600, the ECMS's H times dt without the electricity term.
fn stage_cost(c: &Candidate, p: &Params, st: &State, dt: f64) -> f64 {
    stage_cost_of(c.mdot_gps, c.gear, c.i_a, c.sigma, p, st, dt)
}

/// [`stage_cost`] from the candidate's fuel rate, gear, pack current and severity.
#[inline(always)]
fn stage_cost_of(
    mdot_gps: f64,
    gear: u32,
    i_a: f64,
    sigma: f64,
    p: &Params,
    st: &State,
    dt: f64,
) -> f64 {
    let start = gear > 0 && !st.engine_on;
    let aging = if p.alpha_g_per_ah > 0.0 {
        p.alpha_g_per_ah * sigma * (i_a.abs() * ecms::aged_share(p, i_a) / p.n_parallel) * dt
            / 3600.0
    } else {
        0.0
    };
    mdot_gps * dt + aging + if start { p.start_penalty_g } else { 0.0 }
}

/// The cost-to-go and level-set tables of one step's successor: per engine layer, one value per
/// grid point.
struct NextTables<'a> {
    grid: Grid,
    layers: usize,
    j: &'a [f64],
    psi: &'a [f64],
}

impl NextTables<'_> {
    /// Layer l's J and psi.
    fn layer(&self, l: usize) -> (&[f64], &[f64]) {
        let n = self.grid.n;
        (&self.j[l * n..(l + 1) * n], &self.psi[l * n..(l + 1) * n])
    }

    fn at(&self, x: f64, engine_on: bool) -> (f64, f64) {
        let l = if self.layers == 2 && engine_on { 1 } else { 0 };
        let n = self.grid.n;
        // One location serves both tables.
        let at = self.grid.locate(x);
        (
            Grid::interp_at(&self.j[l * n..(l + 1) * n], at),
            Grid::interp_at(&self.psi[l * n..(l + 1) * n], at),
        )
    }
}

/// What every state of a variant's DP shares: the powertrain, the variant and its constants.
struct Ctx<'a> {
    pt: &'a Powertrain,
    p: &'a Params,
    vc: VariantConsts,
}

impl Ctx<'_> {
    /// The step's candidates with their SoC-free part evaluated once (`ecms::drive`), and the
    /// step's constants without the state's fields (`StepConsts::set_state` sets them per state).
    fn drives(&self, inp: &StepInput, st: &State) -> (StepConsts, Vec<Drive>) {
        let (pt, p) = (self.pt, self.p);
        let sc = ecms::step_consts(pt, p, &self.vc, inp, st);
        let drives = (0..sc.n_candidates)
            .filter_map(|index| ecms::drive(pt, p, &sc, inp, index))
            .collect();
        (sc, drives)
    }

    /// The choice at one state (D.2, D.3): among the candidates whose next state has psi <= 0,
    /// the one of least stage cost + J; when there is none, the one of least psi (ties to the
    /// lower cost + J, then to the lower index). None when no candidate is feasible for the step
    /// physics. `sc` holds the step's constants at this state, `drives` the step's candidates
    /// that pass the SoC-free checks, in index order; only their battery part is evaluated here.
    /// Returns (index, cost-to-go, psi).
    fn choose(
        &self,
        sc: &StepConsts,
        drives: &[Drive],
        inp: &StepInput,
        st: &State,
        next: &NextTables,
    ) -> Option<(u32, f64, f64)> {
        let (p, vc) = (self.p, &self.vc);
        let mut best_ok: Option<(u32, f64)> = None;
        let mut best_psi: Option<(u32, f64, f64)> = None;
        for d in drives {
            let c = ecms::complete(d, p, vc, sc, st, inp.dt_s, f64::INFINITY);
            // Outside the grid the DP knows no cost-to-go: such a candidate is not a choice.
            if !c.feasible || !next.grid.holds(c.soc_next) {
                continue;
            }
            let (j1, psi1) = next.at(c.soc_next, c.gear > 0);
            let total = stage_cost(&c, p, st, inp.dt_s) + j1;
            if psi1 <= PSI_FEASIBLE && best_ok.is_none_or(|(_, j)| total < j) {
                best_ok = Some((d.index(), total));
            }
            if best_psi.is_none_or(|(_, j, s)| psi1 < s || (psi1 == s && total < j)) {
                best_psi = Some((d.index(), total, psi1));
            }
        }
        let (bi, bj, bpsi) = best_psi?;
        Some(match best_ok {
            Some((i, j)) => (i, j, bpsi),
            None => (bi, bj, bpsi),
        })
    }

    /// [`Ctx::choose`] over every candidate at a grid point's state `st`: the step's shared
    /// constants `sc_step` with the state's fields set.
    fn choose_every(
        &self,
        sc_step: &StepConsts,
        drives: &[Drive],
        inp: &StepInput,
        st: &State,
        next: &NextTables,
    ) -> Option<(u32, f64, f64)> {
        let mut sc = *sc_step;
        sc.set_state(self.pt, self.p, &self.vc, st, inp.dt_s);
        self.choose(&sc, drives, inp, st, next)
    }

    /// A grid point's (J, psi): the choice's, or the fallback's where no candidate is a choice.
    fn settle(
        &self,
        chosen: Option<(u32, f64, f64)>,
        inp: &StepInput,
        st: &State,
        next: &NextTables,
    ) -> (f64, f64) {
        match chosen {
            Some((_, jv, pv)) => (jv, pv),
            None => {
                let (_, jv, pv) = self.fallback(inp, st, next);
                (jv, pv)
            }
        }
    }

    /// The step decision where no candidate is feasible: the ECMS's fallback (the saturated
    /// candidate delivering the most wheel torque), the step unmet, and its next state's J and
    /// psi.
    fn fallback(&self, inp: &StepInput, st: &State, next: &NextTables) -> (Candidate, f64, f64) {
        let c = ecms::unmet_decision(self.pt, self.p, &self.vc, inp, st);
        let (j1, psi1) = next.at(c.soc_next, c.gear > 0);
        (c, stage_cost(&c, self.p, st, inp.dt_s) + j1, psi1)
    }
}

/// One variant under DP over a cycle's steps (the terminal condition SoC_end >= `target`): the
/// backward pass over the SoC grid, then the forward pass from the variant's initial SoC. Returns
/// the end of the run and every step's decision (the candidate index, with `run::UNMET_BIT` on
/// unmet steps, as the GPU path records them, so `cpu::replay_variant` traces them).
pub fn solve_variant(
    pt: &Powertrain,
    p: &Params,
    steps: &[StepInput],
    distance_m: f64,
    opts: &DpOptions,
    target: f64,
) -> (RunEnd, Vec<u32>) {
    solve(pt, p, steps, distance_m, opts, target, true, true)
}

/// [`solve_variant`] with every candidate of every grid point evaluated (no cuts, `Cuts`): the
/// reference the tests hold the cut backward pass to (the same decisions, so the same results
/// to the byte).
pub fn solve_variant_exhaustive(
    pt: &Powertrain,
    p: &Params,
    steps: &[StepInput],
    distance_m: f64,
    opts: &DpOptions,
    target: f64,
) -> (RunEnd, Vec<u32>) {
    solve(pt, p, steps, distance_m, opts, target, false, true)
}

/// `show`: the variant's progress (not for variants solved side by side).
#[allow(clippy::too_many_arguments)]
fn solve(
    pt: &Powertrain,
    p: &Params,
    steps: &[StepInput],
    distance_m: f64,
    opts: &DpOptions,
    target: f64,
    cut: bool,
    show: bool,
) -> (RunEnd, Vec<u32>) {
    let ctx = Ctx {
        pt,
        p,
        vc: VariantConsts::new(p, distance_m),
    };
    let width = layers(p) * grid(p, opts, target).n;
    // A long variant (the base design's WLTC at 3201 points takes seconds) shows its passes.
    let mut bar = if show && steps.len() * width >= DP_PROGRESS_FROM {
        crate::progress::within("dp variant", "steps", 2 * steps.len() as u64)
    } else {
        crate::progress::Progress::new("", "", 0, 0, true)
    };
    bar.stage("backward pass");
    let t = backward(&ctx, steps, opts, target, cut, &mut bar);
    bar.stage("forward pass");
    let out = t.forward(&ctx, steps, &mut bar);
    bar.finish();
    out
}

/// The backward pass (D.2, D.3), with the exact cuts (D.7 to D.9) or every candidate evaluated.
fn backward(
    ctx: &Ctx,
    steps: &[StepInput],
    opts: &DpOptions,
    target: f64,
    cut: bool,
    bar: &mut crate::progress::Progress,
) -> Tables {
    let p = ctx.p;
    let mut t = Tables::new(grid(p, opts, target), layers(p), steps.len(), target);
    // The distance at the start of each step (the ECMS's SoC reference reads it; the DP's cost
    // does not, but step_consts takes the state whole).
    let mut dist = Vec::with_capacity(steps.len());
    let mut d = 0.0;
    for inp in steps {
        dist.push(d);
        d += inp.v_mps * inp.dt_s;
    }
    // What each grid point's pack gives every step (its branches and current bounds).
    let packs = steps
        .first()
        .filter(|_| cut)
        .map(|inp| Cuts::packs(ctx, &t.grid, inp));
    for k in (0..steps.len()).rev() {
        bar.inc(1);
        match &packs {
            Some(packs) => t.backward_step_cut(ctx, packs, k, &steps[k], dist[k]),
            None => t.backward_step(ctx, k, &steps[k], dist[k]),
        }
    }
    t
}

/// A variant's cost-to-go J and level-set psi (D.2, D.3) at every step, engine layer and grid
/// point: `width` = layers x points entries per step, steps 0..=K.
struct Tables {
    grid: Grid,
    layers: usize,
    width: usize,
    j: Vec<f64>,
    psi: Vec<f64>,
}

impl Tables {
    /// The tables of K steps, with (D.3) at the end: psi_N(x) = target - x, J_N = 0.
    fn new(grid: Grid, layers: usize, k_steps: usize, target: f64) -> Tables {
        let n = grid.n;
        let width = layers * n;
        let j = vec![0.0; (k_steps + 1) * width];
        let mut psi = vec![0.0; (k_steps + 1) * width];
        for l in 0..layers {
            for i in 0..n {
                psi[k_steps * width + l * n + i] = target - grid.x(i);
            }
        }
        Tables {
            grid,
            layers,
            width,
            j,
            psi,
        }
    }

    /// The tables of step k+1, as the choice of step k reads them.
    fn next(&self, k: usize) -> NextTables<'_> {
        let w = self.width;
        NextTables {
            grid: self.grid,
            layers: self.layers,
            j: &self.j[(k + 1) * w..(k + 2) * w],
            psi: &self.psi[(k + 1) * w..(k + 2) * w],
        }
    }

    /// Step k of the backward pass (D.2): each grid point's best candidate against step k+1's
    /// tables, the grid points in parallel. The candidates' SoC-free part is evaluated once for
    /// the step; each grid point solves the battery.
    fn backward_step(&mut self, ctx: &Ctx, k: usize, inp: &StepInput, dist_m: f64) {
        let (n, width) = (self.grid.n, self.width);
        let grid = self.grid;
        let at = |node: usize| held(ctx.p, grid.x(node % n), node / n == 1, dist_m);
        let (sc_step, drives) = ctx.drives(inp, &at(0));
        let next = self.next(k);
        let cells: Vec<(f64, f64)> = (0..width)
            .into_par_iter()
            .map(|node| {
                let st = at(node);
                let chosen = ctx.choose_every(&sc_step, &drives, inp, &st, &next);
                ctx.settle(chosen, inp, &st, &next)
            })
            .collect();
        self.store(k, cells);
    }

    /// Step k's J and psi at every grid point, in node order.
    fn store(&mut self, k: usize, cells: Vec<(f64, f64)>) {
        let width = self.width;
        for (node, (jv, pv)) in cells.into_iter().enumerate() {
            self.j[k * width + node] = jv;
            self.psi[k * width + node] = pv;
        }
    }

    /// [`Tables::backward_step`] with the exact cuts (`Cuts`, MODEL.md "Dynamic programming"):
    /// the same J and psi at every grid point, most candidates skipped by their bounds.
    fn backward_step_cut(
        &mut self,
        ctx: &Ctx,
        packs: &[PointPack],
        k: usize,
        inp: &StepInput,
        dist_m: f64,
    ) {
        let (n, width) = (self.grid.n, self.width);
        let grid = self.grid;
        let at = |node: usize| held(ctx.p, grid.x(node % n), node / n == 1, dist_m);
        let (sc_step, drives) = ctx.drives(inp, &at(0));
        let cuts = Cuts::new(ctx, &drives, self.layers, inp.dt_s);
        let next = self.next(k);
        let layers = self.layers;
        // A grid point's layers together: their candidates end at the same next SoC.
        let points: Vec<[(f64, f64); 2]> = (0..n)
            .into_par_iter()
            .map_init(Scratch::default, |scratch, i| {
                let mut cells = [(0.0, 0.0); 2];
                let chosen = if layers == 2 {
                    cuts.choose(ctx, &packs[i], &[at(i), at(n + i)], &next, scratch)
                } else {
                    let c = cuts.choose(ctx, &packs[i], &[at(i)], &next, scratch);
                    c.map(|[c]| [c, None])
                };
                for (l, cell) in cells.iter_mut().enumerate().take(layers) {
                    let st = at(l * n + i);
                    let chosen = match chosen {
                        Ok(chosen) => chosen[l],
                        // A NaN or a grid point without bounds: every candidate, as without cuts.
                        Err(()) => ctx.choose_every(&sc_step, &drives, inp, &st, &next),
                    };
                    *cell = ctx.settle(chosen, inp, &st, &next);
                }
                cells
            })
            .collect();
        let cells = (0..width).map(|node| points[node % n][node / n]).collect();
        self.store(k, cells);
    }

    /// The forward pass from the variant's initial state: at every step the best candidate
    /// against the next step's tables at its exact next SoC, applied with `ecms::apply`; the end
    /// of the run and every step's encoded decision.
    fn forward(
        &self,
        ctx: &Ctx,
        steps: &[StepInput],
        bar: &mut crate::progress::Progress,
    ) -> (RunEnd, Vec<u32>) {
        let (pt, p) = (ctx.pt, ctx.p);
        let mut st = State::initial(p);
        let mut acc = Accum::default();
        let mut decisions = Vec::with_capacity(steps.len());
        for (k, inp) in steps.iter().enumerate() {
            let next = self.next(k);
            let (sc, drives) = ctx.drives(inp, &st);
            let (c, unmet) = match ctx.choose(&sc, &drives, inp, &st, &next) {
                Some((index, _, _)) => (
                    ecms::chosen(pt, p, &ctx.vc, &sc, inp, &st, index, false),
                    false,
                ),
                None => (ctx.fallback(inp, &st, &next).0, true),
            };
            decisions.push(
                crate::run::Decision {
                    index: c.index,
                    unmet,
                }
                .encode(),
            );
            ecms::apply(pt, &c, unmet, p, inp, &mut st, &mut acc);
            bar.inc(1);
        }
        (RunEnd { acc, state: st }, decisions)
    }
}

/// A grid point's choice: the candidate's index, its cost-to-go and psi.
type Chosen = (u32, f64, f64);

/// The cuts' margin: a bound skips a candidate only when it clears what it is compared with by
/// this much of the magnitudes involved. Their rounding is below 1e-12 of them, so a skipped
/// candidate is strictly worse in exact arithmetic and in floating point.
const CUT_MARGIN: f64 = 1e-9;

/// Whether linear interpolation between `v`'s values, as `Grid::interp_at` computes it, can
/// only fall or stay as the SoC rises (MODEL.md (D.10)): every value finite and at most the one
/// before, and v_i + (v_i+1 - v_i) exactly v_i+1 (so that a segment's end meets the next one's
/// start from above; each operation of the interpolation is monotone in t).
fn falls_exactly(v: &[f64]) -> bool {
    v.iter().all(|x| x.is_finite())
        && v.windows(2)
            .all(|w| w[1] <= w[0] && w[0] + (w[1] - w[0]) == w[1])
}

/// The least terminal power (W) that is surely above `p_w` by more than the rounding of a pack
/// current computed from either (MODEL.md (D.10)): their currents are then in the same order.
fn above(p_w: f64) -> f64 {
    p_w + CUT_MARGIN * (1.0 + p_w.abs())
}

/// How far a computed next SoC may lie outside its candidate's SoC bounds by rounding (the
/// bounds and the SoC are within 1e-15 of their exact values).
const CUT_SOC_SLACK: f64 = 1e-12;

/// What a grid point's pack is at every step: the step constants' battery fields at its SoC (the
/// branches and OCV that `ecms::battery_end` reads) and the bounds on the pack current of a
/// terminal power P that the branches give (MODEL.md (D.7)): [1/E_max of the discharge branch,
/// 1/U_min of the discharge branch, 1/U_max of the charge branch, 1/E_min of the charge branch],
/// None where the branches do not bound it (a negative slope or a voltage that is not positive).
struct PointPack {
    sc: StepConsts,
    k: Option<[f64; 4]>,
}

/// The candidates a grid point evaluated before its blocks' pass, and its choices, reused from
/// point to point by a thread.
#[derive(Default)]
struct Scratch {
    done: Vec<usize>,
    /// The positions of the last point's feasible choices among the step's candidates.
    hint: [Option<usize>; 2],
}

/// Whether a candidate (or a block of them) of bounds `lj` on its cost + J and `lp` on its psi
/// can change neither of `best`'s choices (MODEL.md (D.9), (D.10)): no lower cost among the
/// feasible, and no lower psi. Where the psi is exact, an equal one changes nothing once a
/// feasible candidate is found, and before that only with a lower cost. Where psi falls over the
/// window and the candidate draws more power than one already evaluated (`beyond_ref`), it ends
/// at a lower SoC, so at a psi no lower; an equal one matters as for the exact psi.
#[inline(always)]
fn skip(best: &Best, exact: bool, falls: bool, lj: f64, lp: f64, beyond_ref: bool) -> bool {
    let no_ok = lj > best.ok_bar || lp > PSI_FEASIBLE;
    let tie_harmless = best.ok.is_some() || lj > best.psi_j_bar;
    let no_psi = if exact {
        lp > best.psi_s || (lp == best.psi_s && tie_harmless)
    } else {
        lp > best.psi_bar || (falls && beyond_ref && tie_harmless)
    };
    no_ok && no_psi
}

/// Candidates next to each other in index order (one gear's neighbouring splits, one layer),
/// with what their bounds need (MODEL.md (D.11)).
struct Block {
    start: usize,
    end: usize,
    layer: usize,
    /// The least and greatest positive and negative parts of the terminal power.
    pp: (f64, f64),
    pn: (f64, f64),
    /// The least terminal power.
    p_min: f64,
    /// The least stage cost without aging, at engine off and on.
    g_min: [f64; 2],
}

/// Candidates in a block: a bound per block costs about as much as one per candidate.
const BLOCK: usize = 8;

impl Block {
    /// The least of the block's candidates' bounds on cost + J and on psi, each computed as for
    /// one candidate (`Cuts::choose`): every operation is monotone in its operand, and a product
    /// with a fixed factor is least at an end of the operand's range.
    #[inline(always)]
    fn bounds<const M: usize>(&self, eo: [usize; M], lj: &Line, lp: &Line) -> ([f64; M], f64) {
        let least = |b: f64, (lo, hi): (f64, f64)| (b * lo).min(b * hi);
        let (pp, pn) = (least(lj.bd, self.pp), least(lj.bc, self.pn));
        (
            eo.map(|e| self.g_min[e] + lj.a + pp + pn),
            lp.a + least(lp.bd, self.pp) + least(lp.bc, self.pn),
        )
    }
}

/// A line below J or psi of one layer over a SoC window, as a bound on the candidates: a
/// candidate of terminal power P = P+ + P- (its positive and negative parts) and lower stage cost
/// g has J_{k+1} >= g + a + bd P+ + bc P- (J), psi_{k+1} >= a + bd P+ + bc P- (psi).
#[derive(Clone, Copy, Default)]
struct Line {
    a: f64,
    bd: f64,
    bc: f64,
    /// The window is flat (psi only): every candidate's next psi is `a` itself, not just above
    /// it.
    exact: bool,
    /// The values over the window do not rise with the SoC, and interpolating between them
    /// cannot either in floating point (psi only, MODEL.md (D.10)): a candidate whose next SoC is
    /// at most another's has a psi at least the other's.
    falls: bool,
}

/// One step's candidates as the cuts read them (MODEL.md (D.7) to (D.11)), SoC-free, built once
/// per step: those that `ecms::complete` may find feasible, the ones reading next layer 0 first.
struct Cuts<'a> {
    drives: Vec<&'a Drive>,
    /// drives[..split] read layer 0 of step k + 1, the rest layer 1 (engine on, two layers).
    split: usize,
    p_pos: Vec<f64>,
    p_neg: Vec<f64>,
    /// The candidates in blocks of [`BLOCK`], in index order.
    blocks: Vec<Block>,
    /// The stage cost without its aging term, at engine off and on (D.8).
    g: [Vec<f64>; 2],
    p_min: f64,
    p_max: f64,
    /// The candidates by P, the most charge first: the least psi is most often the first
    /// feasible one's.
    by_p: Vec<usize>,
    /// dt / (3600 Q): the SoC moved by one amp over the step.
    per_amp: f64,
    dt: f64,
}

impl Cuts<'_> {
    /// Every grid point's pack (`PointPack`): the branches at its SoC, as `set_state` sets them.
    fn packs(ctx: &Ctx, grid: &Grid, inp: &StepInput) -> Vec<PointPack> {
        (0..grid.n)
            .map(|i| {
                let st = held(ctx.p, grid.x(i), false, 0.0);
                let sc = ecms::step_consts(ctx.pt, ctx.p, &ctx.vc, inp, &st);
                let k = current_bounds(&sc, &ctx.vc);
                PointPack { sc, k }
            })
            .collect()
    }

    fn new<'a>(ctx: &Ctx, all: &'a [Drive], layers: usize, dt: f64) -> Cuts<'a> {
        let p = ctx.p;
        let on = |d: &Drive| layers == 2 && d.gear() > 0;
        let mut drives: Vec<&Drive> = all.iter().filter(|d| d.feasible() && !on(d)).collect();
        let split = drives.len();
        drives.extend(all.iter().filter(|d| d.feasible() && on(d)));
        let pw: Vec<f64> = drives.iter().map(|d| d.p_batt_w()).collect();
        // (D.8): stage_cost_of with no aging, the same sums.
        let g: [Vec<f64>; 2] = [false, true].map(|engine_on| {
            drives
                .iter()
                .map(|d| {
                    let start = d.gear() > 0 && !engine_on;
                    d.mdot_gps() * dt + 0.0 + if start { p.start_penalty_g } else { 0.0 }
                })
                .collect()
        });
        let mut by_p: Vec<usize> = (0..drives.len()).collect();
        by_p.sort_by(|&a, &b| {
            pw[a]
                .total_cmp(&pw[b])
                .then(drives[a].index().cmp(&drives[b].index()))
        });
        let p_pos: Vec<f64> = pw.iter().map(|&x| x.max(0.0)).collect();
        let p_neg: Vec<f64> = pw.iter().map(|&x| x.min(0.0)).collect();
        let range = |v: &[f64]| {
            v.iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
                    (a.min(x), b.max(x))
                })
        };
        let least = |v: &[f64]| v.iter().copied().fold(f64::INFINITY, f64::min);
        let mut blocks = Vec::new();
        for (layer, (from, to)) in [(0, split), (split, drives.len())].into_iter().enumerate() {
            let mut start = from;
            while start < to {
                let end = (start + BLOCK).min(to);
                blocks.push(Block {
                    start,
                    end,
                    layer,
                    pp: range(&p_pos[start..end]),
                    pn: range(&p_neg[start..end]),
                    p_min: least(&pw[start..end]),
                    g_min: [least(&g[0][start..end]), least(&g[1][start..end])],
                });
                start = end;
            }
        }
        Cuts {
            split,
            p_pos,
            p_neg,
            blocks,
            g,
            p_min: pw.iter().copied().fold(f64::INFINITY, f64::min),
            p_max: pw.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            by_p,
            per_amp: dt / (3600.0 * ctx.vc.q_pack_ah),
            dt,
            drives,
        }
    }

    /// `Ctx::choose` at a grid point's states with the cuts (D.9): the same (index, J, psi) for
    /// each of `sts`, one or two states at the same SoC (the engine off, then on). Their
    /// candidates end at the same next SoC with the same J and psi there, so a candidate is
    /// evaluated once for both, and skipped where its bounds leave it for both. Err where the
    /// point has no bounds, or a J, psi or cost is NaN (the caller then evaluates every candidate
    /// at each state).
    fn choose<const M: usize>(
        &self,
        ctx: &Ctx,
        pack: &PointPack,
        sts: &[State; M],
        next: &NextTables,
        scratch: &mut Scratch,
    ) -> Result<[Option<Chosen>; M], ()> {
        let nd = self.drives.len();
        if nd == 0 {
            return Ok([None; M]);
        }
        let k = pack.k.ok_or(())?;
        let x = sts[0].soc;
        // A point before may have ended on a NaN (Err) with candidates still marked.
        scratch.done.clear();
        // The SoC window every candidate's next SoC lies in (D.7).
        let move_of =
            |pw: f64, kd: f64, kc: f64| self.per_amp * pw * if pw >= 0.0 { kd } else { kc };
        let lo = x - move_of(self.p_max, k[1], k[2]) - CUT_SOC_SLACK;
        let hi = x - move_of(self.p_min, k[0], k[3]) + CUT_SOC_SLACK;
        let mut lines = [(Line::default(), Line::default()); 2];
        for (l, line) in lines.iter_mut().enumerate() {
            let used = if l == 0 {
                self.split > 0
            } else {
                self.split < nd
            };
            if used {
                *line = self
                    .lines(next.grid, next.layer(l), lo, hi, x, k)
                    .ok_or(())?;
            }
        }
        let eo = sts.map(|st| st.engine_on as usize);
        let mut best = [(); M].map(|_| Best::default());
        let best = &mut best;
        // Per layer, the least terminal power of an evaluated candidate that had a psi (D.10).
        let mut p_ref = [f64::INFINITY; 2];
        let layer = |c: usize| (c >= self.split) as usize;
        // The candidates evaluated before the blocks' pass (`scratch.done`): the choices of the
        // point this thread settled last (a neighbour: most often this point's choices too),
        // then the most charging until one has a psi, then, for a state without a feasible one
        // yet, the one of least bound on J.
        for i in 0..M {
            if let Some(h) = scratch.hint[i].filter(|&h| h < nd && !scratch.done.contains(&h)) {
                self.evaluate(ctx, pack, sts, next, h, best, &mut p_ref)?;
                scratch.done.push(h);
            }
        }
        for &c in &self.by_p {
            // A candidate with a psi gives every state one.
            if best[0].psi.is_some() {
                break;
            }
            if scratch.done.contains(&c) {
                continue;
            }
            self.evaluate(ctx, pack, sts, next, c, best, &mut p_ref)?;
            // Rarely more than one or two: those before are not feasible.
            scratch.done.push(c);
        }
        for i in 0..M {
            if best[i].ok.is_some() {
                continue;
            }
            // The candidates of every block whose bound (D.11) is below the least found.
            let g = &self.g[eo[i]];
            let bound_j = |c: usize| {
                let lj = lines[layer(c)].0;
                g[c] + lj.a + lj.bd * self.p_pos[c] + lj.bc * self.p_neg[c]
            };
            let (mut least, mut least_j) = (0, f64::INFINITY);
            for blk in &self.blocks {
                let (lj, lp) = lines[blk.layer];
                if blk.bounds(eo, &lj, &lp).0[i] < least_j {
                    for c in blk.start..blk.end {
                        let cj = bound_j(c);
                        if cj < least_j {
                            (least, least_j) = (c, cj);
                        }
                    }
                }
            }
            if !scratch.done.contains(&least) {
                self.evaluate(ctx, pack, sts, next, least, best, &mut p_ref)?;
                scratch.done.push(least);
            }
        }
        for blk in &self.blocks {
            let l = blk.layer;
            let (exact, falls) = (lines[l].1.exact, lines[l].1.falls);
            // (D.9) and (D.10), as for one candidate below, for the whole block at once (D.11).
            let (bj, bp) = blk.bounds(eo, &lines[l].0, &lines[l].1);
            let beyond = blk.p_min > above(p_ref[l]);
            if (0..M).all(|i| skip(&best[i], exact, falls, bj[i], bp, beyond)) {
                continue;
            }
            let (lj, lp) = lines[l];
            for c in blk.start..blk.end {
                let (pp, pn) = (self.p_pos[c], self.p_neg[c]);
                let cp = lp.a + lp.bd * pp + lp.bc * pn;
                let beyond = self.p(c) > above(p_ref[l]);
                let leave = |i: usize| {
                    let cj = self.g[eo[i]][c] + lj.a + lj.bd * pp + lj.bc * pn;
                    skip(&best[i], exact, falls, cj, cp, beyond)
                };
                if (0..M).all(leave) || scratch.done.contains(&c) {
                    continue;
                }
                self.evaluate(ctx, pack, sts, next, c, best, &mut p_ref)?;
            }
        }
        scratch.done.clear();
        let mut out = [None; M];
        for i in 0..M {
            scratch.hint[i] = best[i].ok.map(|_| best[i].ok_pos);
            out[i] = best[i].psi.map(|(bi, bj, bpsi)| match best[i].ok {
                Some((oi, oj)) => (oi, oj, bpsi),
                None => (bi, bj, bpsi),
            });
        }
        Ok(out)
    }

    /// The lines below J and below psi (one layer of step k + 1) over the SoC window [lo, hi],
    /// as bounds on the candidates at SoC x (`Line`); None where a value is not finite. Each
    /// table is linear between grid points, so v - beta y is least at a grid point or an end of
    /// the window for any slope beta; beta is the chord's over the window.
    #[allow(clippy::too_many_arguments)]
    fn lines(
        &self,
        grid: Grid,
        (j, psi): (&[f64], &[f64]),
        lo: f64,
        hi: f64,
        x: f64,
        k: [f64; 4],
    ) -> Option<(Line, Line)> {
        let (lo, hi) = (lo.max(grid.x(0)), hi.min(grid.x(grid.n - 1)));
        // A NaN end fails this too.
        if lo.partial_cmp(&hi).is_none_or(|o| o.is_gt()) {
            return None;
        }
        let (la, lb) = (grid.locate(lo), grid.locate(hi));
        let chord = |v: &[f64]| {
            let (va, vb) = (Grid::interp_at(v, la), Grid::interp_at(v, lb));
            let beta = if hi > lo { (vb - va) / (hi - lo) } else { 0.0 };
            (
                va,
                beta,
                (va - beta * lo).min(vb - beta * hi),
                va.abs().max(vb.abs()),
            )
        };
        let (_, j_beta, mut j_alpha, mut j_top) = chord(j);
        let (pa, p_beta, mut p_alpha, mut p_top) = chord(psi);
        for i in la.0 + 1..=lb.0 {
            let xi = grid.x(i);
            j_alpha = j_alpha.min(j[i] - j_beta * xi);
            j_top = j_top.max(j[i].abs());
            p_alpha = p_alpha.min(psi[i] - p_beta * xi);
            p_top = p_top.max(psi[i].abs());
        }
        // psi over the window: every value its interpolation reads the same (psi is that value
        // exactly at every SoC of the window: v_i + t (v_i+1 - v_i) = v_i), or falling (D.10):
        // v_i + t (v_i+1 - v_i) is monotone in t on each segment (each operation is), and where
        // v_i + (v_i+1 - v_i) is v_i+1 itself it meets the next segment's start from above.
        let window = &psi[la.0..=lb.0 + 1];
        let flat = pa.is_finite() && window.iter().all(|&v| v == pa);
        let falls = falls_exactly(window);
        let line = |alpha: f64, beta: f64, top: f64, falls: bool| {
            let alpha = alpha - CUT_MARGIN * (1.0 + alpha.abs() + beta.abs() + top);
            // The candidate's end of its SoC range where the line is least (D.7): the top one
            // where the line falls, the bottom one where it rises.
            let (kd, kc) = if beta <= 0.0 {
                (k[0], k[3])
            } else {
                (k[1], k[2])
            };
            let line = Line {
                a: alpha + beta * x,
                bd: -beta * self.per_amp * kd,
                bc: -beta * self.per_amp * kc,
                exact: false,
                falls,
            };
            (line.a.is_finite() && line.bd.is_finite() && line.bc.is_finite()).then_some(line)
        };
        let psi_line = if flat {
            Line {
                a: pa,
                bd: 0.0,
                bc: 0.0,
                exact: true,
                falls: true,
            }
        } else {
            line(p_alpha, p_beta, p_top, falls)?
        };
        Some((line(j_alpha, j_beta, j_top, false)?, psi_line))
    }

    /// Candidate c's terminal power (W).
    fn p(&self, c: usize) -> f64 {
        self.p_pos[c] + self.p_neg[c]
    }

    /// Candidate c evaluated exactly as `Ctx::choose` does at each of `sts` (one SoC) and taken
    /// into its `best`; where it has a next psi (feasible for the step physics, its next SoC on
    /// the grid), its power taken into its layer's least in `p_ref` (D.10). Err on a NaN.
    #[allow(clippy::too_many_arguments)]
    fn evaluate<const M: usize>(
        &self,
        ctx: &Ctx,
        pack: &PointPack,
        sts: &[State; M],
        next: &NextTables,
        c: usize,
        best: &mut [Best; M],
        p_ref: &mut [f64; 2],
    ) -> Result<(), ()> {
        let (p, d, dt) = (ctx.p, self.drives[c], self.dt);
        // The battery reads the state's SoC alone.
        let Some((soc_next, i_a)) = ecms::battery_end(d, p, &ctx.vc, &pack.sc, &sts[0], dt) else {
            return Ok(());
        };
        if !next.grid.holds(soc_next) {
            return Ok(());
        }
        let (j1, psi1) = next.at(soc_next, d.gear() > 0);
        let ok = psi1 <= PSI_FEASIBLE;
        let mut sigma = None;
        for (st, best) in sts.iter().zip(best.iter_mut()) {
            let g = self.g[st.engine_on as usize][c];
            let total = if p.alpha_g_per_ah > 0.0 {
                // The aging term is >= 0: where the cost without it is already above the best
                // feasible one and psi cannot lower the least (nor, equal to it, matter once a
                // feasible candidate is found), the severity is not needed.
                let lower = g + j1;
                let no_psi = psi1 > best.psi_s || (psi1 == best.psi_s && best.ok.is_some());
                if no_psi && (!ok || lower > best.ok_j) {
                    if lower.is_nan() {
                        return Err(());
                    }
                    continue;
                }
                // `ecms::complete`'s C-rate and severity (`priced`).
                let sigma = *sigma.get_or_insert_with(|| {
                    let c_rate = i_a.abs() / p.n_parallel / p.cell_capacity_ah;
                    ecms::severity_uncached(p, &ctx.vc, c_rate)
                });
                stage_cost_of(d.mdot_gps(), d.gear(), i_a, sigma, p, st, dt) + j1
            } else {
                g + j1
            };
            if total.is_nan() || psi1.is_nan() {
                return Err(());
            }
            best.take(d.index(), total, psi1, ok);
            if best.ok.is_some_and(|(i, _)| i == d.index()) {
                best.ok_pos = c;
            }
        }
        let l = (c >= self.split) as usize;
        p_ref[l] = p_ref[l].min(self.p(c));
        Ok(())
    }
}

/// The running choice of `Cuts::choose`: `Ctx::choose`'s two, in any order of the candidates
/// (ties to the lower index explicitly), and the bars a candidate's bounds must clear to be
/// skipped.
struct Best {
    ok: Option<(u32, f64)>,
    /// The feasible choice's position among the step's candidates (`Cuts::drives`).
    ok_pos: usize,
    ok_j: f64,
    ok_bar: f64,
    psi: Option<(u32, f64, f64)>,
    psi_s: f64,
    psi_bar: f64,
    /// The bar on the cost of a candidate with the least psi's value.
    psi_j_bar: f64,
}

impl Default for Best {
    fn default() -> Best {
        Best {
            ok: None,
            ok_pos: 0,
            ok_j: f64::INFINITY,
            ok_bar: f64::INFINITY,
            psi: None,
            psi_s: f64::INFINITY,
            psi_bar: f64::INFINITY,
            psi_j_bar: f64::INFINITY,
        }
    }
}

impl Best {
    fn take(&mut self, index: u32, total: f64, psi: f64, ok: bool) {
        let before = |(bi, bj): (u32, f64)| total < bj || (total == bj && index < bi);
        if ok && self.ok.is_none_or(before) {
            self.ok = Some((index, total));
            self.ok_j = total;
            self.ok_bar = total + CUT_MARGIN * total.abs();
        }
        if self
            .psi
            .is_none_or(|(bi, bj, bs)| psi < bs || (psi == bs && before((bi, bj))))
        {
            self.psi = Some((index, total, psi));
            self.psi_s = psi;
            self.psi_bar = psi + CUT_MARGIN * psi.abs();
            self.psi_j_bar = total + CUT_MARGIN * total.abs();
        }
    }
}

/// The bounds on the pack current that a point's branches give (`PointPack::k`, MODEL.md (D.7)).
/// On segment s a current solves P = (E_s - G_s I) I; with G_s >= 0 and E_s > 0, discharging
/// (P >= 0, 0 <= I <= I_dis,max) P / E_s <= I <= P / (E_s - G_s I_dis,max), charging
/// (P < 0, 0 <= -I <= I_chg,max) |P| / (E_s + G_s I_chg,max) <= |I| <= |P| / E_s.
fn current_bounds(sc: &StepConsts, vc: &VariantConsts) -> Option<[f64; 4]> {
    let (mut e_max_d, mut u_min_d) = (f64::NEG_INFINITY, f64::INFINITY);
    for s in 0..=sc.dis.n_knots {
        let (e, g) = (sc.dis.e_v[s], sc.dis.g_ohm[s]);
        if !(e > 0.0 && g >= 0.0) {
            return None;
        }
        e_max_d = e_max_d.max(e);
        u_min_d = u_min_d.min(e - g * vc.i_discharge_max_a);
    }
    let (mut e_min_c, mut u_max_c) = (f64::INFINITY, f64::NEG_INFINITY);
    for s in 0..=sc.chg.n_knots {
        let (e, g) = (sc.chg.e_v[s], sc.chg.g_ohm[s]);
        if !(e > 0.0 && g >= 0.0) {
            return None;
        }
        e_min_c = e_min_c.min(e);
        u_max_c = u_max_c.max(e + g * vc.i_charge_max_a);
    }
    let k = [1.0 / e_max_d, 1.0 / u_min_d, 1.0 / u_max_c, 1.0 / e_min_c];
    (u_min_d > 0.0 && k.iter().all(|v| v.is_finite() && *v > 0.0)).then_some(k)
}

/// A backward-pass state: the SoC and the engine's state of a grid node, the pack held at
/// battery.cell_temp_c and the cell at rest (MODEL.md "Dynamic programming": the DP's state is
/// the SoC and the engine's; the forward pass carries the temperature and the cell's states).
fn held(p: &Params, soc: f64, engine_on: bool, distance_m: f64) -> State {
    State {
        soc,
        engine_on,
        distance_m,
        cell_temp_k: p.cell_temp_k,
        v_rc_v: 0.0,
        hyst: 0.0,
    }
}

/// [`solve_variant`] charge-sustaining (SoC_end >= SoC_initial), the end of the run only.
pub fn run_variant(
    pt: &Powertrain,
    p: &Params,
    steps: &[StepInput],
    distance_m: f64,
    opts: &DpOptions,
) -> RunEnd {
    solve_variant(pt, p, steps, distance_m, opts, opts.target(p)).0
}

/// One variant's DP trace over a cycle (charge-sustaining): the forward pass's decisions replayed
/// by `cpu::replay_variant`, so its rows are the ECMS trace's.
pub fn trace_variant(
    pt: &Powertrain,
    p: &Params,
    cycle: &Cycle,
    opts: &DpOptions,
) -> (Vec<crate::cpu::TraceStep>, RunEnd) {
    let steps = cycle.step_inputs();
    let (_, decisions) = solve_variant(pt, p, &steps, cycle.distance_m(), opts, opts.target(p));
    crate::cpu::replay_variant(pt, p, cycle, &decisions)
        .expect("the DP's decisions are candidates of this path's own steps")
}

/// Every variant over one cycle under DP, charge-sustaining (SoC_end >= SoC_initial); results in
/// variant order. Each variant's backward pass runs its grid points in parallel.
pub fn run_batch(
    pt: &Powertrain,
    variants: &[Params],
    cycle: &Cycle,
    opts: &DpOptions,
) -> Vec<RunEnd> {
    solve_batch(pt, variants, cycle, opts)
        .into_iter()
        .map(|(e, _)| e)
        .collect()
}

/// [`run_batch`] with every step's decision (variant-major), as [`solve_variant`] returns them.
pub fn run_batch_recorded(
    pt: &Powertrain,
    vars: &[Params],
    cycle: &Cycle,
    opts: &DpOptions,
) -> (Vec<RunEnd>, Vec<u32>) {
    let solved = solve_batch(pt, vars, cycle, opts);
    let mut ends = Vec::with_capacity(vars.len());
    let mut dec = Vec::with_capacity(solved.iter().map(|(_, d)| d.len()).sum());
    for (e, ds) in solved {
        ends.push(e);
        dec.extend(ds);
    }
    (ends, dec)
}

/// Every variant's [`solve_variant`], in order. Variants run side by side, a thread each (its
/// grid points then in parallel only where a thread is idle), where the threads' tables fit in
/// a share of the memory: a variant alone forks and joins its grid points at every step, which
/// costs a DP of 201 points about a quarter of its time on two cores (docs/PERFORMANCE.md).
fn solve_batch(
    pt: &Powertrain,
    vars: &[Params],
    cycle: &Cycle,
    opts: &DpOptions,
) -> Vec<(RunEnd, Vec<u32>)> {
    let steps = cycle.step_inputs();
    let d = cycle.distance_m();
    let solve_one =
        |p: &Params, bar: bool| solve(pt, p, &steps, d, opts, opts.target(p), true, bar);
    let table_bytes = vars
        .iter()
        .map(|p| tables_bytes(p, opts, steps.len()))
        .fold(0.0, f64::max);
    let threads = rayon::current_num_threads().min(vars.len()) as f64;
    if vars.len() > 1
        && threads * table_bytes <= SIDE_BY_SIDE_SHARE * crate::memory::available_bytes()
    {
        vars.par_iter().map(|p| solve_one(p, false)).collect()
    } else {
        // Inside the pool, so that each step's points are split among its threads without the
        // caller handing them over and waiting at every step.
        rayon::scope(|_| vars.iter().map(|p| solve_one(p, true)).collect())
    }
}

/// The share of the available memory that variants solved side by side may hold in tables.
const SIDE_BY_SIDE_SHARE: f64 = 0.25;

/// What a variant's J and psi tables hold (bytes): two f64 per step, layer and grid point.
fn tables_bytes(p: &Params, opts: &DpOptions, k_steps: usize) -> f64 {
    let width = layers(p) * grid(p, opts, opts.target(p)).n;
    16.0 * ((k_steps + 1) * width) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The cut choice does not depend on what its scratch holds from the points before (a point
    /// that ended on a NaN leaves its evaluated candidates marked, and a hint may name any
    /// candidate): with the point's own choice marked as already evaluated and a stale hint, it
    /// still makes exactly the choice of every candidate.
    #[test]
    fn the_cut_choice_ignores_a_stale_scratch() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        let d = crate::design::Design::load(&root.join("designs/renegade_4xe.toml")).unwrap();
        let cycle = Cycle::load(&root.join("cycles/wltc_class3b.csv")).unwrap();
        let steps = &cycle.step_inputs()[..400];
        let p = d.base;
        let ctx = Ctx {
            pt: &d.powertrain,
            p: &p,
            vc: VariantConsts::new(&p, cycle.distance_m()),
        };
        let opts = DpOptions {
            soc_points: 101,
            ..DpOptions::default()
        };
        let target = opts.target(&p);
        let mut bar = crate::progress::Progress::new("", "", 0, 0, true);
        let t = backward(&ctx, steps, &opts, target, true, &mut bar);
        let packs = Cuts::packs(&ctx, &t.grid, &steps[0]);
        let bits = |c: Option<Chosen>| c.map(|(i, j, s)| (i, j.to_bits(), s.to_bits()));
        let mut checked = 0;
        for k in (100..380).step_by(10) {
            let next = t.next(k);
            let inp = &steps[k];
            let (sc_step, drives) = ctx.drives(inp, &held(&p, t.grid.x(0), false, 0.0));
            let cuts = Cuts::new(&ctx, &drives, t.layers, inp.dt_s);
            for (i, pack) in packs.iter().enumerate() {
                let st = held(&p, t.grid.x(i), false, 0.0);
                let want = ctx.choose_every(&sc_step, &drives, inp, &st, &next);
                let Some((index, _, _)) = want else { continue };
                let Some(at) = cuts.drives.iter().position(|d| d.index() == index) else {
                    continue;
                };
                let mut scratch = Scratch {
                    done: vec![at, 0],
                    hint: [Some(cuts.drives.len() - 1), None],
                };
                if let Ok([got]) = cuts.choose(&ctx, pack, &[st], &next, &mut scratch) {
                    assert_eq!(bits(got), bits(want), "step {k}, point {i}");
                    checked += 1;
                }
            }
        }
        assert!(checked > 1000, "{checked} points checked");
    }

    /// (D.10)'s condition by hand: a rise, a value that does not survive the interpolation's
    /// rounding, and a value that is not finite each fail it.
    #[test]
    fn falling_psi_is_recognised_exactly() {
        assert!(falls_exactly(&[0.5, 0.25, 0.25, -0.125]));
        assert!(falls_exactly(&[0.3, 0.2]));
        assert!(!falls_exactly(&[0.2, 0.3]));
        // 0.2 + (-0.1 - 0.2) is -0.10000000000000003 in f64, and 1 + (-1e-17 - 1) is 0: each
        // segment would end below the next one's start.
        assert!(!falls_exactly(&[0.2, -0.1]));
        assert!(!falls_exactly(&[1.0, -1e-17]));
        assert!(!falls_exactly(&[f64::INFINITY, f64::INFINITY]));
        assert!(!falls_exactly(&[0.1, f64::NAN]));
        assert!(!falls_exactly(&[0.1, f64::NEG_INFINITY]));
    }

    /// The cut backward pass writes the same J and psi, bit for bit, at every step, layer and
    /// grid point as the one that evaluates every candidate (MODEL.md (D.9)); tests/dp.rs holds
    /// the decisions of whole runs to each other.
    #[test]
    fn cut_tables_are_the_exhaustive_ones() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        let d = crate::design::Design::load(&root.join("designs/renegade_4xe.toml")).unwrap();
        let cycle = Cycle::load(&root.join("cycles/wltc_class3b.csv")).unwrap();
        let all_steps = cycle.step_inputs();
        let mut aged = d.base;
        assert!(aged.set("ecms.alpha_g_per_ah", 100.0) && aged.set("engine.start_penalty_g", 0.3));
        // The cycle's start (urban, from standstill) and its end (the extra-high phase and its
        // braking to a stop), from the terminal condition back.
        for (p, steps) in [
            (d.base, &all_steps[..300]),
            (aged, &all_steps[..300]),
            (d.base, &all_steps[1500..]),
            (aged, &all_steps[1500..]),
        ] {
            let ctx = Ctx {
                pt: &d.powertrain,
                p: &p,
                vc: VariantConsts::new(&p, cycle.distance_m()),
            };
            for points in [51, 401] {
                let opts = DpOptions {
                    soc_points: points,
                    ..DpOptions::default()
                };
                let target = opts.target(&p);
                let mut bar = crate::progress::Progress::new("", "", 0, 0, true);
                let cut = backward(&ctx, steps, &opts, target, true, &mut bar);
                let all = backward(&ctx, steps, &opts, target, false, &mut bar);
                let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert!(bits(&cut.j) == bits(&all.j), "J, {points} points");
                assert!(bits(&cut.psi) == bits(&all.psi), "psi, {points} points");
            }
        }
    }
}
