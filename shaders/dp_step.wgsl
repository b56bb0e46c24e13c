// The DP of src/dp.rs (MODEL.md "Dynamic programming", (D.1) to (D.4); "DP on the GPU"): the
// backward pass one invocation per (variant, engine layer, SoC point), a variant's padded to
// whole workgroups, and one dispatch per step,
// the forward pass one invocation per variant, `chunk.step_count` steps per dispatch. Functions
// carry the names of their Rust twins in dp.rs with a dp_ prefix. The candidates, their physics
// and the step's accumulation are those of the ECMS kernel, included whole (step_consts,
// evaluate, decide, candidate_at, apply): there is no second model here.
//
// Differences from the f64 twin: f32 tables and interpolation; a state is feasible when its psi
// is <= DP_PSI_FEASIBLE, a margin at f32 resolution instead of dp.rs's 1e-12.

// #include "ecms_step.wgsl"

// Rust twin: layout::GpuDpGrid. One variant's grid (dp::Grid) and where its tables sit.
struct GpuDpGrid {
    lo_hi: i32,
    lo_lo: u32,
    min_hi: i32,
    min_lo: u32,
    max_hi: i32,
    max_lo: u32,
    step: f32,
    n: u32,
    layers: u32,
    stride: u32,
    base: u32,
    nodes: u32,
}

@group(0) @binding(8) var<storage, read> dp_grid: array<GpuDpGrid>;
// Per variant: (J, psi) as f32 bits of step k, layer l, point i at base + k stride + l n + i
// (k = 0 to K), then the SoC of its grid points (dp::Grid::x) in fixed point (hi, lo) from
// `nodes`. One buffer holds both, so the forward pass stays within 8 storage bindings.
@group(0) @binding(10) var<storage, read_write> dp_tables: array<vec2<u32>>;

// psi at or below this is feasible (D.3). psi is a SoC difference, stored in f32 (near the
// boundary |psi| is about a grid spacing, so 1e-10 and finer) and interpolated at the exact
// offset from a grid point; the margin is 1e-9 of SoC where the f64 twin takes 1e-12. A wider one
// lets the forward pass end below the target by that much, and it rides that edge.
const DP_PSI_FEASIBLE: f32 = 1e-9;

fn dp_load(e: u32) -> vec2<f32> {
    return bitcast<vec2<f32>>(dp_tables[e]);
}

fn dp_node(g: GpuDpGrid, i: u32) -> Fixed {
    let w = dp_tables[g.nodes + i];
    return Fixed(bitcast<i32>(w.x), w.y);
}

fn dp_fixed_sub(a: Fixed, b: Fixed) -> Fixed {
    let lo = a.lo - b.lo;
    let borrow = select(0, 1, a.lo < b.lo);
    return Fixed(a.hi - b.hi - borrow, lo);
}

// Grid::holds: the next SoC has a cost-to-go.
fn dp_holds(g: GpuDpGrid, x: Fixed) -> bool {
    return fixed_ge(x, Fixed(g.min_hi, g.min_lo)) && fixed_ge(Fixed(g.max_hi, g.max_lo), x);
}

// NextTables::at: (J, psi) of step k1 at SoC x, engine layer of `engine_on`, by Grid::interp
// (linear on the uniform grid, held at the ends). The segment comes from the f32 position, the
// weight from the exact offset to its first point (an f32 position near point 3000 is 2e-4 of a
// spacing coarse; the offset is not).
fn dp_next(g: GpuDpGrid, k1: u32, x: Fixed, engine_on: bool) -> vec2<f32> {
    let l = select(0u, 1u, g.layers == 2u && engine_on);
    let off = g.base + k1 * g.stride + l * g.n;
    let f = fixed_to_f32(dp_fixed_sub(x, Fixed(g.lo_hi, g.lo_lo))) / g.step;
    if f <= 0.0 {
        return dp_load(off);
    }
    if f >= f32(g.n - 1u) {
        return dp_load(off + g.n - 1u);
    }
    var i = min(u32(floor(f)), g.n - 2u);
    // The segment by exact comparisons (f's rounding can put x one segment off next to a grid
    // point), and the weight at most 1: the interpolation is then monotone in x wherever the
    // values are and v_i + (v_i+1 - v_i) is v_i+1 (MODEL.md (D.10)).
    if i > 0u && !fixed_ge(x, dp_node(g, i)) {
        i -= 1u;
    } else if i + 2u < g.n && fixed_ge(x, dp_node(g, i + 1u)) {
        i += 1u;
    }
    let t = min(fixed_to_f32(dp_fixed_sub(x, dp_node(g, i))) / g.step, 1.0);
    let a = dp_load(off + i);
    if t == 0.0 {
        return a;
    }
    return a + t * (dp_load(off + i + 1u) - a);
}

// stage_cost (D.1): fuel, the start penalty, and alpha sigma |I_cell| dt / 3600 (of the share the
// throughput counts, aged_share).
fn dp_stage_cost(c: Candidate, p: GpuParams, st: State, dt: f32) -> f32 {
    let start = c.gear > 0u && !st.engine_on;
    var aging = 0.0;
    if p.alpha_g_per_ah > 0.0 {
        aging = p.alpha_g_per_ah * c.sigma * (abs(c.i_a) * aged_share(p, c.i_a) / p.n_parallel) * dt / 3600.0;
    }
    return c.mdot_gps * dt + aging + select(0.0, p.start_penalty_g, start);
}

// The Option<(index, cost-to-go, psi)> choose returns.
struct DpChoice {
    found: bool,
    index: u32,
    j: f32,
    psi: f32,
}

// choose (D.2, D.3): among the candidates whose next state has psi <= DP_PSI_FEASIBLE, the least
// stage cost + J (strict <, ties to the lower index); when there is none, the least psi (ties to
// the lower cost + J, then the lower index). A candidate whose next SoC leaves the grid is not a
// choice. The psi returned is the least one either way. DpPick holds what the candidates offered
// so far, in their order (dp_offer), and dp_picked the choice.
struct DpPick {
    ok: bool,
    ok_index: u32,
    ok_j: f32,
    best: DpChoice,
}

fn dp_offer(pick: ptr<function, DpPick>, index: u32, total: f32, psi: f32) {
    if psi <= DP_PSI_FEASIBLE && (!(*pick).ok || total < (*pick).ok_j) {
        (*pick).ok = true;
        (*pick).ok_index = index;
        (*pick).ok_j = total;
    }
    let b = (*pick).best;
    if !b.found || psi < b.psi || (psi == b.psi && total < b.j) {
        (*pick).best = DpChoice(true, index, total, psi);
    }
}

fn dp_picked(pick: DpPick) -> DpChoice {
    var best = pick.best;
    if pick.ok {
        best.index = pick.ok_index;
        best.j = pick.ok_j;
    }
    return best;
}

fn dp_choose(p: GpuParams, g: GpuDpGrid, inp: GpuStep, st: State, k1: u32) -> DpChoice {
    let sc = step_consts(p, inp, st);
    var pick = DpPick();
    var gc = GearConsts();
    for (var index = 0u; index < sc.n_candidates; index++) {
        gc = next_gear_consts(p, sc, inp, gc, index);
        let c = evaluate(p, sc, gc, inp, st, index, false, F32_MAX);
        if !c.feasible || !dp_holds(g, c.soc_next) {
            continue;
        }
        let nx = dp_next(g, k1, c.soc_next, c.gear > 0u);
        dp_offer(&pick, index, dp_stage_cost(c, p, st, inp.dt_s) + nx.x, nx.y);
    }
    return dp_picked(pick);
}

// One candidate's part that does not depend on the SoC (the twin of ecms::drive, with the fields
// the DP reads): evaluate's split, its engine and machine checks, the machine's and the pack's
// terminal power and the fuel rate, with the same functions, so that with battery_solution it is
// evaluate's result for every candidate the DP can choose. ok = 0: a candidate evaluate rejects
// whatever the SoC.
struct DpDrive {
    p_mg: f32,
    p_batt: f32,
    mdot: f32,
    gear: u32,
    ok: u32,
}

fn dp_drive(p: GpuParams, sc: StepConsts, inp: GpuStep, index: u32) -> DpDrive {
    let ctl = control(sc.mode, index);
    let gear = ctl.gear;
    var d = DpDrive(0.0, 0.0, 0.0, gear, 0u);
    var gc = GearConsts();
    if gear > 0u {
        gc = gear_consts(p, sc, inp, gear);
    }
    let sp = split(sc, gc, gear, ctl.u);
    if !sp.ok || (gear > 0u && !engine_fits(p, gc, sp.t_front)) {
        return d;
    }
    let t_mg = shaft_torque_nm(sp.t_rear, p.rear_final_drive, p.rear_efficiency);
    if !within_limits_at(sc.mg, t_mg, p.mg_max_speed_rad_s) {
        return d;
    }
    let pw = machine_power(sc, t_mg);
    d.p_mg = pw.x;
    d.p_batt = pw.y;
    if gear > 0u {
        let mdot = fuel_rate_at(shaft_torque_nm(sp.t_front, gc.ratio, p.front_efficiency), gc.engine);
        if !mdot.some {
            return d;
        }
        d.mdot = mdot.value;
    }
    d.ok = 1u;
    return d;
}

// The cuts of dp.rs at a grid point (MODEL.md (D.7) to (D.9)) in f32, with margins: a candidate
// is left out only where lower bounds on its cost + J and its psi show that it can change neither
// the feasible choice nor the least psi (dp_offer), so the choices are those of the loop over
// every candidate (SEARCH_CUTS = false). The bounds need no battery solution.

// A line below one layer of J or psi over the point's SoC window, as a bound on a candidate of
// terminal power P: a + bd max(P, 0) + bc min(P, 0).
struct DpLine {
    a: f32,
    bd: f32,
    bc: f32,
}

// What the bounds of a point need: whether it has them, and per layer the lines below J and psi.
struct DpCuts {
    on: bool,
    j0: DpLine,
    psi0: DpLine,
    j1: DpLine,
    psi1: DpLine,
    // Per layer, whether psi falls exactly over the window (D.10), and the least terminal power
    // of an offered candidate (one with a psi) so far.
    falls0: bool,
    falls1: bool,
    p_ref0: f32,
    p_ref1: f32,
}

// The cuts' margin: 1e-5 of the magnitudes a bound is made of, far above their f32 roundings
// (about 1e-7 of them).
const DP_CUT_MARGIN: f32 = 1e-5;

// (D.7): bounds on the pack current of a terminal power P from the point's branches,
// (1/E_max of the discharge branch, 1/U_min of it, 1/U_max of the charge branch, 1/E_min of it);
// none (x < 0) where a segment's slope is negative or a voltage not positive.
fn dp_current_bounds(p: GpuParams, sc: StepConsts) -> vec4<f32> {
    var e_max_d = 0.0;
    var u_min_d = F32_MAX;
    var e_min_c = F32_MAX;
    var u_max_c = 0.0;
    for (var s = 0u; s <= sc.dis.n_knots; s++) {
        let e = sc.dis.e_v[s];
        let g = sc.dis.g_ohm[s];
        if !(e > 0.0 && g >= 0.0) {
            return vec4<f32>(-1.0);
        }
        e_max_d = max(e_max_d, e);
        u_min_d = min(u_min_d, e - g * p.i_discharge_max_a);
    }
    for (var s = 0u; s <= sc.chg.n_knots; s++) {
        let e = sc.chg.e_v[s];
        let g = sc.chg.g_ohm[s];
        if !(e > 0.0 && g >= 0.0) {
            return vec4<f32>(-1.0);
        }
        e_min_c = min(e_min_c, e);
        u_max_c = max(u_max_c, e + g * p.i_charge_max_a);
    }
    if !(u_min_d > 0.0) {
        return vec4<f32>(-1.0);
    }
    return vec4<f32>(1.0 / e_max_d, 1.0 / u_min_d, 1.0 / u_max_c, 1.0 / e_min_c);
}

// Cuts::lines: the lines below layer l's J and psi of step k1 over the window [x + dlo, x + dhi]
// (SoC offsets from the point's x), in one pass: per table the chord's slope beta over the
// window, and alpha the least of v - beta d at the window's ends and at every grid point in it
// (v is linear between grid points, so v - beta d is least at one of them), lowered by the margin.
// A candidate's next SoC lies between -per_amp P kb.y and -per_amp P kb.x (P >= 0; kb.z and kb.w
// charging), and a line is least at the end its slope sets. `ok` false where a value is not
// finite; `falls`: psi's values over the window (and a grid point beyond each end) fall exactly
// (dp.rs falls_exactly), so its interpolation cannot rise with the SoC there (D.10).
struct DpLines {
    ok: bool,
    j: DpLine,
    psi: DpLine,
    falls: bool,
}

fn dp_line_of(alpha: f32, beta: f32, top: f32, span: f32, kb: vec4<f32>, per_amp: f32) -> DpLine {
    let a = alpha - DP_CUT_MARGIN * (1.0 + abs(alpha) + top + abs(beta) * span);
    var kd = kb.x;
    var kc = kb.w;
    if beta > 0.0 {
        kd = kb.y;
        kc = kb.z;
    }
    return DpLine(a, -beta * per_amp * kd, -beta * per_amp * kc);
}

fn dp_finite(line: DpLine) -> bool {
    return abs(line.a) < F32_MAX && abs(line.bd) < F32_MAX && abs(line.bc) < F32_MAX;
}

fn dp_lines(
    g: GpuDpGrid,
    k1: u32,
    l: u32,
    x: Fixed,
    dlo: f32,
    dhi: f32,
    kb: vec4<f32>,
    per_amp: f32,
) -> DpLines {
    let e_lo = fixed_add(x, fixed_from_f32(dlo));
    let e_hi = fixed_add(x, fixed_from_f32(dhi));
    let engine_on = l == 1u;
    // (J, psi) at the window's ends.
    let v_lo = dp_next(g, k1, e_lo, engine_on);
    let v_hi = dp_next(g, k1, e_hi, engine_on);
    let beta = (v_hi - v_lo) / (dhi - dlo);
    var alpha = min(v_lo - beta * dlo, v_hi - beta * dhi);
    var top = max(abs(v_lo), abs(v_hi));
    // The grid points in the window, and one more on each side (a superset only lowers alpha).
    let origin = Fixed(g.lo_hi, g.lo_lo);
    let f_lo = fixed_to_f32(dp_fixed_sub(e_lo, origin)) / g.step;
    let f_hi = fixed_to_f32(dp_fixed_sub(e_hi, origin)) / g.step;
    let last = f32(g.n - 1u);
    let i0 = u32(clamp(floor(f_lo) - 1.0, 0.0, last));
    let i1 = u32(clamp(ceil(f_hi) + 1.0, 0.0, last));
    let off = g.base + k1 * g.stride + l * g.n;
    var falls = true;
    var before = 0.0;
    for (var i = i0; i <= i1; i++) {
        let v = dp_load(off + i);
        let d = fixed_to_f32(dp_fixed_sub(dp_node(g, i), x));
        alpha = min(alpha, v - beta * d);
        top = max(top, abs(v));
        falls = falls && abs(v.y) < F32_MAX && (i == i0 || (v.y <= before && before + (v.y - before) == v.y));
        before = v.y;
    }
    let span = dhi - dlo;
    let j = dp_line_of(alpha.x, beta.x, top.x, span, kb, per_amp);
    let psi = dp_line_of(alpha.y, beta.y, top.y, span, kb, per_amp);
    return DpLines(dp_finite(j) && dp_finite(psi), j, psi, falls);
}

fn dp_cuts(p: GpuParams, g: GpuDpGrid, sc: StepConsts, x: Fixed, k1: u32, dt: f32) -> DpCuts {
    var cuts = DpCuts();
    let kb = dp_current_bounds(p, sc);
    if !SEARCH_CUTS || kb.x < 0.0 {
        return cuts;
    }
    let per_amp = dt / (3600.0 * p.q_pack_ah);
    // Every candidate's next SoC within the pack's current limits (an infeasible one is no
    // choice), widened by the margin.
    let dlo = -per_amp * p.i_discharge_max_a * (1.0 + DP_CUT_MARGIN) - 1e-9;
    let dhi = per_amp * p.i_charge_max_a * (1.0 + DP_CUT_MARGIN) + 1e-9;
    let l0 = dp_lines(g, k1, 0u, x, dlo, dhi, kb, per_amp);
    cuts.on = l0.ok;
    cuts.j0 = l0.j;
    cuts.psi0 = l0.psi;
    cuts.falls0 = l0.falls;
    cuts.p_ref0 = F32_MAX;
    cuts.p_ref1 = F32_MAX;
    if g.layers == 2u {
        let l1 = dp_lines(g, k1, 1u, x, dlo, dhi, kb, per_amp);
        cuts.on = cuts.on && l1.ok;
        cuts.j1 = l1.j;
        cuts.psi1 = l1.psi;
        cuts.falls1 = l1.falls;
    }
    return cuts;
}

fn dp_line_at(line: DpLine, p_w: f32) -> f32 {
    return line.a + line.bd * max(p_w, 0.0) + line.bc * min(p_w, 0.0);
}

// skip: whether drive d (with stage cost at least `cost_lo`) can change neither of pick's choices:
// no lower cost among the feasible (or no feasible psi), and no lower psi.
// (D.10): where psi falls over the window, a candidate drawing more power than an offered one
// (by more than 1e-5 of it, far above the roundings of an f32 current) ends at a SoC no higher,
// so at a psi no lower; an equal psi matters only before a feasible one is found, and then only
// with a lower cost.
fn dp_skip(cuts: DpCuts, pick: DpPick, g: GpuDpGrid, d: DpDrive, cost_lo: f32) -> bool {
    if !cuts.on || !pick.best.found {
        return false;
    }
    var lj = cuts.j0;
    var lp = cuts.psi0;
    var falls = cuts.falls0;
    var p_ref = cuts.p_ref0;
    if g.layers == 2u && d.gear > 0u {
        lj = cuts.j1;
        lp = cuts.psi1;
        falls = cuts.falls1;
        p_ref = cuts.p_ref1;
    }
    let j_lo = cost_lo + dp_line_at(lj, d.p_batt);
    let psi_lo = dp_line_at(lp, d.p_batt);
    let no_ok = psi_lo > DP_PSI_FEASIBLE || (pick.ok && j_lo > pick.ok_j);
    let beyond = p_ref < F32_MAX && d.p_batt > dp_above(p_ref);
    let no_psi = psi_lo > pick.best.psi
        || (falls && beyond && (pick.ok || j_lo > pick.best.j));
    return no_ok && no_psi;
}

// above: the least terminal power surely above p_w by more than the roundings of an f32 pack
// current computed from either (D.10).
fn dp_above(p_w: f32) -> f32 {
    return p_w + DP_CUT_MARGIN * (1.0 + abs(p_w));
}

// An offered candidate's power as the reference of its layer (D.10).
fn dp_offered(cuts: ptr<function, DpCuts>, g: GpuDpGrid, d: DpDrive) {
    if g.layers == 2u && d.gear > 0u {
        (*cuts).p_ref1 = min((*cuts).p_ref1, d.p_batt);
    } else {
        (*cuts).p_ref0 = min((*cuts).p_ref0, d.p_batt);
    }
}

// A step's candidates' SoC-free parts, WORKGROUP_SIZE at a time, shared by the workgroup's grid
// points (one variant's), and two scalars made uniform for the barriers.
var<workgroup> dp_wg_drives: array<DpDrive, WORKGROUP_SIZE>;
var<workgroup> dp_wg_stride: u32;
var<workgroup> dp_wg_candidates: u32;

// The backward pass at step chunk.step_begin (D.2, D.3): every (variant, layer, point) writes
// its J and psi from step k + 1's. A workgroup holds one variant's points (a variant's
// invocations padded to whole workgroups): its invocations compute the step's candidates'
// SoC-free parts (dp_drive) a tile at a time into workgroup memory, once for all its points, and
// each point then solves only the pack at its SoC (battery_solution) for each, in the candidates'
// order, as dp_choose does with evaluate. Where no candidate is a choice, fallback: the ECMS's
// unmet fallback (unmet_decision) and the tables at its next state.
@compute @workgroup_size(WORKGROUP_SIZE)
fn dp_backward(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let group = wid.y * nwg.x + wid.x;
    // The stride is the same for every variant of the batch.
    if lid == 0u {
        dp_wg_stride = dp_grid[0].stride;
    }
    let stride = workgroupUniformLoad(&dp_wg_stride);
    let groups = (stride + WORKGROUP_SIZE - 1u) / WORKGROUP_SIZE;
    let v = group / groups;
    if v >= chunk.n_variants {
        return;
    }
    let node = (group % groups) * WORKGROUP_SIZE + lid;
    let g = dp_grid[v];
    let l = node / g.n;
    let at_point = node < stride && l < g.layers;
    let k = chunk.step_begin;
    let inp = steps[k];
    let p = params[v];
    // The backward pass holds the pack at battery.cell_temp_c, at rest (dp.rs). A padding
    // invocation takes point 0's state: it computes drives, not a point.
    let i = select(0u, node % g.n, at_point);
    let st = State(dp_node(g, i), at_point && l == 1u, inp.distance_m, p.cell_temp_k, 0.0, 0.0);
    let sc = step_consts(p, inp, st);
    if lid == 0u {
        dp_wg_candidates = sc.n_candidates;
    }
    let n_candidates = workgroupUniformLoad(&dp_wg_candidates);
    let k1 = k + 1u;
    var pick = DpPick();
    var cuts = DpCuts();
    if at_point {
        cuts = dp_cuts(p, g, sc, st.soc, k1, inp.dt_s);
    }
    for (var base = 0u; base < n_candidates; base += WORKGROUP_SIZE) {
        var d = DpDrive(0.0, 0.0, 0.0, 0u, 0u);
        if base + lid < n_candidates {
            d = dp_drive(p, sc, inp, base + lid);
        }
        // The tile before is read by every point before it is overwritten.
        workgroupBarrier();
        dp_wg_drives[lid] = d;
        workgroupBarrier();
        if !at_point {
            continue;
        }
        let m = min(WORKGROUP_SIZE, n_candidates - base);
        for (var j = 0u; j < m; j++) {
            let dj = dp_wg_drives[j];
            if dj.ok == 0u {
                continue;
            }
            // dp_stage_cost without its aging term, the same sums (D.8).
            let start = dj.gear > 0u && !st.engine_on;
            let cost_lo = dj.mdot * inp.dt_s + 0.0 + select(0.0, p.start_penalty_g, start);
            if dp_skip(cuts, pick, g, dj, cost_lo) {
                continue;
            }
            let cur = battery_solution(p, sc, st, inp.dt_s, dj.p_mg, dj.p_batt);
            if !cur.ok || !dp_holds(g, cur.soc_next) {
                continue;
            }
            dp_offered(&cuts, g, dj);
            // The fields dp_stage_cost reads, as evaluate sets them.
            var c = Candidate();
            c.gear = dj.gear;
            c.mdot_gps = dj.mdot;
            c.i_a = cur.i;
            if p.alpha_g_per_ah > 0.0 {
                c.sigma = severity(p, abs(cur.i) / p.n_parallel / p.cell_capacity_ah);
            }
            let nx = dp_next(g, k1, cur.soc_next, dj.gear > 0u);
            dp_offer(&pick, base + j, dp_stage_cost(c, p, st, inp.dt_s) + nx.x, nx.y);
        }
    }
    if !at_point {
        return;
    }
    let best = dp_picked(pick);
    var out = vec2<f32>(best.j, best.psi);
    if !best.found {
        let c = unmet_decision(p, inp, st);
        let nx = dp_next(g, k1, c.soc_next, c.gear > 0u);
        out = vec2<f32>(dp_stage_cost(c, p, st, inp.dt_s) + nx.x, nx.y);
    }
    dp_tables[g.base + k * g.stride + node] = bitcast<vec2<u32>>(out);
}

// The forward pass (D.4) over this chunk's steps: at the exact state, choose again with step
// k + 1's J and psi interpolated; the chosen candidate whole (candidate_at), or the unmet
// fallback, applied by the ECMS kernel's apply.
@compute @workgroup_size(WORKGROUP_SIZE)
fn dp_forward(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let v = (wid.y * nwg.x + wid.x) * WORKGROUP_SIZE + lid;
    if v >= chunk.n_variants {
        return;
    }
    let p = params[v];
    let g = dp_grid[v];
    var st = state_of(state[v]);
    var acc = GpuAccum();
    acc.fire_m = NO_FIRE_M;
    acc.soc_lowest = NO_FIRE_M;
    for (var k = 0u; k < chunk.step_count; k++) {
        let i = chunk.step_begin + k;
        let inp = steps[i];
        let ch = dp_choose(p, g, inp, st, i + 1u);
        var c = Candidate();
        var unmet = false;
        if ch.found {
            c = candidate_at(p, step_consts(p, inp, st), inp, st, ch.index, false);
            c.sigma = severity(p, c.c_rate);
        } else {
            c = unmet_decision(p, inp, st);
            unmet = true;
        }
        if chunk.record != 0u {
            decisions[v * chunk.record_stride + i] = c.index | select(0u, UNMET_BIT, unmet);
        }
        apply(c, unmet, p, inp, &st, &acc);
    }
    state[v] = gpu_state(st);
    accum[v] = acc;
}
