//! report.html: a study's front over all its results, for a person, in one offline file (inline
//! CSS and script, the data embedded as JSON; nothing is fetched).
//!
//! The page draws the scatter (first objective across, second up, a third as the front points'
//! colour with its scale) as SVG from the data, and the front's table below it. Hovering a point
//! shows the variant's swept parameters and figures; clicking a column header sorts the table by
//! it (again: the other way); clicking a point or a row highlights both. Opened with `#selftest`
//! the page checks those itself and writes the outcome into `#selftest` (the browser test).

use super::*;
use serde_json::{json, Value};

/// At most this many points of the cloud (and of the excluded) go into the page, every k-th
/// beyond; the front goes in whole.
pub(super) const MAX_POINTS: usize = 20_000;

/// Figures shown beside the swept parameters and the objectives, where results have them.
const FIGURES: &[&str] = &[
    "fuel_corr_g",
    "fuel_l_per_100km",
    "elec_kwh_per_100km",
    "co2_weighted_g_per_km",
    "fc_weighted_l_per_100km",
    "aer_km",
    "years_to_eol",
    "cycles_to_eol",
    "km_to_eol",
    "pack_kwh",
    "mass_kg",
    "peak_c_rate",
];

/// What the page shows: rows of a table holding (at least) the rows it shows, by index.
pub(super) struct View<'a> {
    pub table: &'a Table,
    /// The rows that count (no unmet steps, calibrated) and are not on the front, as
    /// [`sampled`] keeps them, and how many there are.
    pub cloud: &'a [usize],
    pub cloud_total: usize,
    /// Rows left out of the front, as [`sampled`] keeps them, and how many there are.
    pub excluded: &'a [usize],
    pub excluded_total: usize,
    pub front: &'a [usize],
    /// For a variant list: the parameter columns whose value differs between the rows that
    /// count (the page shows those).
    pub varying: &'a [&'a str],
    pub objectives: &'a [Objective],
    /// The results columns of the swept parameters (empty for a variant list).
    pub swept: &'a [String],
    pub title: &'a str,
    pub subtitle: &'a str,
}

/// The columns the page shows, in order: the variant, its name, its parameters (the swept ones,
/// or for a variant list those that differ), the objectives, then the figures.
fn columns(v: &View) -> Vec<(String, usize, &'static str)> {
    let t = v.table;
    let mut cols: Vec<(String, usize, &'static str)> = Vec::new();
    let add = |name: &str, role: &'static str, cols: &mut Vec<(String, usize, &'static str)>| {
        if let Some(k) = t.col(name) {
            if !cols.iter().any(|(n, _, _)| n == name) {
                cols.push((name.to_string(), k, role));
            }
        }
    };
    add("variant", "id", &mut cols);
    add("name", "id", &mut cols);
    if v.swept.is_empty() {
        for p in OUTCOME_PARAM_NAMES {
            if v.varying.contains(p) {
                add(p, "param", &mut cols);
            }
        }
    } else {
        for p in v.swept {
            add(p, "param", &mut cols);
        }
    }
    // A calibrated s is the variant's own.
    let calibrated = t
        .col("calibrated")
        .is_some_and(|k| v.front.iter().any(|&r| t.rows[r].get(k) == Some("true")));
    if calibrated {
        add("s", "param", &mut cols);
    }
    for o in v.objectives {
        add(&o.column, "objective", &mut cols);
    }
    for f in FIGURES {
        add(f, "figure", &mut cols);
    }
    cols
}

/// A cell as JSON: a number where it reads as one (null for NaN or empty, "inf" and "-inf" as
/// text), else the text.
fn cell(raw: &str, numeric: bool) -> Value {
    if !numeric {
        return Value::String(raw.to_string());
    }
    match raw.parse::<f64>() {
        Ok(x) if x.is_finite() => json!(x),
        Ok(x) if x.is_infinite() => Value::String(if x > 0.0 { "inf" } else { "-inf" }.into()),
        _ => Value::Null,
    }
}

/// The rows of `idx` the page takes: all up to [`MAX_POINTS`], else every k-th.
pub(super) fn sampled(idx: &[usize]) -> Vec<usize> {
    let stride = idx.len().div_ceil(MAX_POINTS).max(1);
    idx.iter().step_by(stride).copied().collect()
}

fn rows_json(v: &View, cols: &[(String, usize, &str)], numeric: &[bool], idx: &[usize]) -> Value {
    Value::Array(
        idx.iter()
            .map(|&r| {
                Value::Array(
                    cols.iter()
                        .zip(numeric)
                        .map(|((_, k, _), &n)| cell(v.table.rows[r].get(*k).unwrap_or(""), n))
                        .collect(),
                )
            })
            .collect(),
    )
}

/// The page's data: columns, objectives and the rows of the front, the cloud and the excluded.
fn data(v: &View) -> Value {
    let cols = columns(v);
    let kinds = crate::columns::kinds_for(&v.table.header, &result_kinds());
    let numeric: Vec<bool> = cols
        .iter()
        .map(|(_, k, _)| {
            !matches!(
                kinds.get(*k),
                Some(crate::columns::Kind::Str) | Some(crate::columns::Kind::Bool)
            )
        })
        .collect();
    json!({
        "title": v.title,
        "subtitle": v.subtitle,
        "columns": cols.iter().zip(&numeric).map(|((n, _, role), &num)| json!({
            "name": n,
            "label": crate::pareto::column_label(n),
            "role": role,
            "numeric": num,
        })).collect::<Vec<_>>(),
        "objectives": v.objectives.iter().map(|o| json!({
            "column": o.column,
            "sense": match o.sense { Sense::Min => "min", Sense::Max => "max" },
            "label": o.label(),
        })).collect::<Vec<_>>(),
        "front": rows_json(v, &cols, &numeric, &sampled(v.front)),
        "cloud": rows_json(v, &cols, &numeric, v.cloud),
        "cloud_total": v.cloud_total,
        "excluded": rows_json(v, &cols, &numeric, v.excluded),
        "excluded_total": v.excluded_total,
    })
}

fn escape(t: &str) -> String {
    t.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// The page.
pub(super) fn report(v: &View) -> String {
    // Inside <script>, "</" would end the element: JSON strings take "<\/" for it.
    let json = data(v).to_string().replace("</", "<\\/");
    let mut page = String::with_capacity(json.len() + PAGE.len() + 256);
    page.push_str(
        &PAGE
            .replace("@TITLE@", &escape(v.title))
            .replace("@SUBTITLE@", &escape(v.subtitle)),
    );
    page = page.replace("@DATA@", &json);
    page
}

const PAGE: &str = r##"<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>@TITLE@</title>
<style>
body { font-family: system-ui, -apple-system, "Segoe UI", sans-serif; margin: 24px; color: #141414; }
h1 { font-size: 22px; margin: 0 0 4px 0; }
p.sub { margin: 0 0 12px 0; color: #444; }
#chart { position: relative; }
#plot { border: 1px solid #ddd; background: #fff; }
#plot .cloud { fill: #787878; fill-opacity: 0.35; }
#plot .excl { stroke: #999; stroke-width: 1.2; fill: none; }
#plot .front { stroke: #141414; stroke-width: 1; cursor: pointer; }
#plot .front.sel { stroke: #e0218a; stroke-width: 3.5; }
#plot .cloud:hover, #plot .front:hover { stroke: #e0218a; stroke-width: 2; }
#plot text { font-size: 13px; fill: #141414; }
#plot .grid { stroke: #e4e4e4; }
#tip { position: absolute; pointer-events: none; background: rgba(255,255,255,0.96);
  border: 1px solid #888; border-radius: 4px; padding: 6px 8px; font-size: 12px;
  box-shadow: 0 2px 6px rgba(0,0,0,0.2); white-space: nowrap; }
#tip table td { padding: 0 6px 0 0; }
#tip .k { color: #555; }
#legend { margin: 6px 0 18px 0; color: #333; font-size: 14px; }
table.front { border-collapse: collapse; font-size: 13px; }
table.front th { position: sticky; top: 0; background: #f2f2f2; cursor: pointer; user-select: none;
  border-bottom: 2px solid #bbb; padding: 4px 8px; text-align: right; }
table.front th.param { background: #eaf1f8; }
table.front th.objective { background: #fbeee6; }
table.front td { padding: 3px 8px; text-align: right; border-bottom: 1px solid #eee; }
table.front td.str { text-align: left; }
table.front tbody tr { cursor: pointer; }
table.front tbody tr:hover { background: #f7f7ff; }
table.front tbody tr.sel { background: #ffe0f0; outline: 2px solid #e0218a; }
th .arrow { color: #e0218a; }
#selftest { color: #666; font-size: 12px; }
</style>
</head>
<body>
<h1>@TITLE@</h1>
<p class="sub">@SUBTITLE@</p>
<div id="chart"><svg id="plot" xmlns="http://www.w3.org/2000/svg" width="980" height="580" role="img" aria-label="Pareto front"></svg><div id="tip" hidden></div></div>
<div id="legend"></div>
<h2 id="front-title" style="font-size:18px"></h2>
<table class="front" id="front"><thead><tr></tr></thead><tbody></tbody></table>
<pre id="selftest"></pre>
<script type="application/json" id="data">@DATA@</script>
<script>
"use strict";
(function () {
const D = JSON.parse(document.getElementById("data").textContent);
const NS = "http://www.w3.org/2000/svg";
const cols = D.columns;
const col = name => cols.findIndex(c => c.name === name);
const ob = D.objectives;
const ix = col(ob[0].column), iy = col(ob[1].column), ic = ob.length > 2 ? col(ob[2].column) : -1;
const iv = col("variant");
const num = v => (typeof v === "number" ? v : v === "inf" ? Infinity : v === "-inf" ? -Infinity : NaN);
const fmt = (v, c) => {
  if (v === null || v === undefined) return "";
  if (typeof v !== "number") return String(v);
  if (c && (c.role !== "objective" && c.role !== "figure" || Number.isInteger(v))) return String(v);
  return Math.abs(v) >= 100 ? v.toFixed(1) : Math.abs(v) >= 1 ? v.toFixed(3) : v.toPrecision(4);
};
const VIR = [[68,1,84],[71,44,122],[59,81,139],[44,113,142],[33,144,141],[39,173,129],[92,200,99],[170,220,50],[253,231,37]];
function viridis(t) {
  t = isFinite(t) ? Math.min(1, Math.max(0, t)) : 0;
  const x = t * (VIR.length - 1), k = Math.min(VIR.length - 2, Math.floor(x)), f = x - k;
  const m = j => Math.round(VIR[k][j] + (VIR[k + 1][j] - VIR[k][j]) * f);
  return "rgb(" + m(0) + "," + m(1) + "," + m(2) + ")";
}
function niceTicks(lo, hi, target) {
  const span = Math.max(Math.abs(hi - lo), 1e-300), raw = span / target;
  const mag = Math.pow(10, Math.floor(Math.log10(raw)));
  const step = [1, 2, 5, 10].map(m => m * mag).find(s => s >= raw) || 10 * mag;
  const out = [];
  for (let k = Math.ceil(lo / step); k * step <= hi + step * 1e-9 && out.length < 100; k++) out.push(k * step);
  return { ticks: out, step: step };
}
const tickText = (v, step) => v.toFixed(Math.max(0, Math.min(6, -Math.floor(Math.log10(step)))));
function range(vals) {
  let lo = Infinity, hi = -Infinity;
  for (const v of vals) if (isFinite(v)) { lo = Math.min(lo, v); hi = Math.max(hi, v); }
  if (!isFinite(lo)) return [0, 1];
  if (hi - lo <= 1e-12 * Math.max(1, Math.abs(lo))) { const w = Math.max(Math.abs(lo) * 0.05, 1e-3); return [lo - w, hi + w]; }
  return [lo, hi];
}
function el(tag, attrs, parent) {
  const e = document.createElementNS(NS, tag);
  for (const k in attrs) e.setAttribute(k, attrs[k]);
  if (parent) parent.appendChild(e);
  return e;
}

// The scatter.
const svg = document.getElementById("plot");
const W = 980, H = 580, L = 90, R = ic >= 0 ? W - 150 : W - 30, T = 20, B = H - 70;
const all = D.cloud.concat(D.excluded, D.front).filter(r => isFinite(num(r[ix])) && isFinite(num(r[iy])));
let [x0, x1] = range(all.map(r => num(r[ix]))), [y0, y1] = range(all.map(r => num(r[iy])));
const px = (x1 - x0) * 0.04, py = (y1 - y0) * 0.04;
x0 -= px; x1 += px; y0 -= py; y1 += py;
const sx = x => L + (x - x0) / (x1 - x0) * (R - L), sy = y => B - (y - y0) / (y1 - y0) * (B - T);
const xt = niceTicks(x0, x1, 8), yt = niceTicks(y0, y1, 7);
for (const v of xt.ticks) {
  el("line", { x1: sx(v), x2: sx(v), y1: T, y2: B, class: "grid" }, svg);
  el("text", { x: sx(v), y: B + 18, "text-anchor": "middle" }, svg).textContent = tickText(v, xt.step);
}
for (const v of yt.ticks) {
  el("line", { x1: L, x2: R, y1: sy(v), y2: sy(v), class: "grid" }, svg);
  el("text", { x: L - 8, y: sy(v) + 4, "text-anchor": "end" }, svg).textContent = tickText(v, yt.step);
}
el("rect", { x: L, y: T, width: R - L, height: B - T, fill: "none", stroke: "#141414" }, svg);
el("text", { x: (L + R) / 2, y: H - 28, "text-anchor": "middle", style: "font-size:15px" }, svg).textContent =
  ob[0].label + " (" + ob[0].sense + ")";
el("text", { x: 22, y: (T + B) / 2, "text-anchor": "middle", transform: "rotate(-90 22 " + (T + B) / 2 + ")", style: "font-size:15px" }, svg).textContent =
  ob[1].label + " (" + ob[1].sense + ")";

const tip = document.getElementById("tip");
function showTip(row, ev) {
  let h = "<table>";
  cols.forEach((c, k) => {
    h += "<tr><td class=\"k\">" + esc(c.name) + "</td><td>" + esc(fmt(row[k], c)) + "</td></tr>";
  });
  tip.innerHTML = h + "</table>";
  tip.hidden = false;
  const box = document.getElementById("chart").getBoundingClientRect();
  const x = (ev && ev.clientX !== undefined ? ev.clientX - box.left : 0) + 14;
  const y = (ev && ev.clientY !== undefined ? ev.clientY - box.top : 0) + 14;
  tip.style.left = x + "px";
  tip.style.top = y + "px";
}
const esc = s => String(s).replace(/&/g, "&amp;").replace(/</g, "&lt;").replace(/>/g, "&gt;");
function hoverable(e, row) {
  e.addEventListener("mouseenter", ev => showTip(row, ev));
  e.addEventListener("mousemove", ev => showTip(row, ev));
  e.addEventListener("mouseleave", () => { tip.hidden = true; });
}
const finite = r => isFinite(num(r[ix])) && isFinite(num(r[iy]));
for (const r of D.excluded.filter(finite)) {
  const x = sx(num(r[ix])), y = sy(num(r[iy])), d = 3.5;
  const p = el("path", { d: "M" + (x - d) + "," + (y - d) + "L" + (x + d) + "," + (y + d) + "M" + (x - d) + "," + (y + d) + "L" + (x + d) + "," + (y - d), class: "excl" }, svg);
  hoverable(p, r);
}
for (const r of D.cloud.filter(finite)) {
  hoverable(el("circle", { cx: sx(num(r[ix])), cy: sy(num(r[iy])), r: 3, class: "cloud" }, svg), r);
}
const [c0, c1] = ic >= 0 ? range(D.front.map(r => num(r[ic]))) : [0, 1];
const ct = v => (v - c0) / (c1 - c0);
const order = D.front.map((r, k) => k).filter(k => finite(D.front[k]));
if (ic >= 0) order.sort((a, b) => num(D.front[b][ic]) - num(D.front[a][ic]));
const dots = {};
for (const k of order) {
  const r = D.front[k];
  const c = el("circle", {
    cx: sx(num(r[ix])), cy: sy(num(r[iy])), r: 6, class: "front",
    fill: ic >= 0 ? viridis(ct(num(r[ic]))) : "rgb(214,60,50)", "data-variant": r[iv],
  }, svg);
  hoverable(c, r);
  c.addEventListener("click", () => select(r[iv]));
  dots[r[iv]] = c;
}
if (ic >= 0) {
  const bx = R + 30, bw = 18, n = 60, h = (B - T) / n;
  for (let j = 0; j < n; j++) el("rect", { x: bx, y: B - (j + 1) * h, width: bw, height: h + 0.5, fill: viridis((j + 0.5) / n) }, svg);
  el("rect", { x: bx, y: T, width: bw, height: B - T, fill: "none", stroke: "#141414" }, svg);
  const t = niceTicks(c0, c1, 6);
  for (const v of t.ticks) {
    const y = B - ct(v) * (B - T);
    el("line", { x1: bx + bw, x2: bx + bw + 5, y1: y, y2: y, stroke: "#141414" }, svg);
    el("text", { x: bx + bw + 8, y: y + 4 }, svg).textContent = tickText(v, t.step);
  }
  const lx = W - 12;
  el("text", { x: lx, y: (T + B) / 2, "text-anchor": "middle", transform: "rotate(-90 " + lx + " " + (T + B) / 2 + ")", style: "font-size:14px" }, svg).textContent =
    ob[2].label + " (" + ob[2].sense + ")";
}
document.getElementById("legend").textContent =
  "grey dots: the other variants that count (" + D.cloud_total + (D.cloud.length < D.cloud_total ? ", " + D.cloud.length + " shown" : "") + ")" +
  (D.excluded_total ? "; crosses: off the front, with unmet steps, not calibrated or over a limit of [sweep.constraints] (" + D.excluded_total + ")" : "") +
  "; large dots: the front (" + D.front.length + ")" + (ic >= 0 ? ", coloured by " + ob[2].label : "") +
  ". Hover a point for its parameters and figures; click it to find its row.";

// The front's table.
document.getElementById("front-title").textContent =
  "The front: " + D.front.length + " variant(s). Click a column to sort, a row or a point to highlight it.";
const table = document.getElementById("front");
const head = table.tHead.rows[0], body = table.tBodies[0];
cols.forEach((c, k) => {
  const th = document.createElement("th");
  th.className = c.role;
  th.dataset.col = c.name;
  th.title = c.label;
  th.innerHTML = esc(c.name) + " <span class=\"arrow\"></span>";
  th.addEventListener("click", () => sortBy(k));
  head.appendChild(th);
});
const trs = {};
for (const r of D.front) {
  const tr = document.createElement("tr");
  tr.dataset.variant = r[iv];
  cols.forEach((c, k) => {
    const td = document.createElement("td");
    if (!c.numeric) td.className = "str";
    td.textContent = fmt(r[k], c);
    tr.appendChild(td);
  });
  tr.addEventListener("click", () => select(r[iv]));
  tr.row = r;
  trs[r[iv]] = tr;
  body.appendChild(tr);
}
let sorted = { k: -1, dir: 1 };
function sortBy(k) {
  const dir = sorted.k === k ? -sorted.dir : 1;
  sorted = { k: k, dir: dir };
  const c = cols[k];
  const rows = Array.from(body.rows);
  const key = tr => tr.row[k];
  rows.sort((a, b) => {
    const u = key(a), v = key(b);
    const un = u === null || u === undefined, vn = v === null || v === undefined;
    if (un || vn) return un === vn ? 0 : un ? 1 : -1;
    const d = c.numeric ? num(u) - num(v) : String(u).localeCompare(String(v));
    return (d || 0) * dir || num(a.row[iv]) - num(b.row[iv]);
  });
  for (const tr of rows) body.appendChild(tr);
  Array.from(head.cells).forEach((th, j) => {
    th.querySelector(".arrow").textContent = j === k ? (dir > 0 ? "\u25b2" : "\u25bc") : "";
  });
}
let chosen = null;
function select(v) {
  if (chosen !== null) {
    if (trs[chosen]) trs[chosen].classList.remove("sel");
    if (dots[chosen]) dots[chosen].classList.remove("sel");
  }
  chosen = v;
  if (trs[v]) { trs[v].classList.add("sel"); trs[v].scrollIntoView({ block: "nearest" }); }
  if (dots[v]) { dots[v].classList.add("sel"); dots[v].parentNode.appendChild(dots[v]); }
}

// #selftest: the browser test's checks of the page's own behaviour.
if (location.hash === "#selftest") {
  const out = [];
  const check = (ok, what) => { if (!ok) out.push("FAIL " + what); };
  check(body.rows.length === D.front.length, "one row per front variant");
  check(Object.keys(dots).length === D.front.filter(finite).length, "one point per finite front variant");
  const k = ix;
  head.cells[k].dispatchEvent(new MouseEvent("click", { bubbles: true }));
  const vals = () => Array.from(body.rows).map(tr => num(tr.row[k]));
  const up = vals();
  check(up.every((v, j) => j === 0 || up[j - 1] <= v), "sorted up by " + cols[k].name);
  head.cells[k].dispatchEvent(new MouseEvent("click", { bubbles: true }));
  const down = vals();
  check(down.every((v, j) => j === 0 || down[j - 1] >= v), "sorted down by " + cols[k].name);
  const first = Object.keys(dots)[0];
  if (first !== undefined) {
    dots[first].dispatchEvent(new MouseEvent("click", { bubbles: true }));
    const sel = Array.from(body.rows).filter(tr => tr.classList.contains("sel"));
    check(sel.length === 1 && sel[0].dataset.variant === String(first), "a clicked point highlights its row");
    const other = body.rows[body.rows.length - 1];
    other.dispatchEvent(new MouseEvent("click", { bubbles: true }));
    check(dots[other.dataset.variant] === undefined || dots[other.dataset.variant].classList.contains("sel"), "a clicked row highlights its point");
    check(Array.from(body.rows).filter(tr => tr.classList.contains("sel")).length === 1, "one row highlighted");
    dots[first].dispatchEvent(new MouseEvent("mouseenter", { clientX: 100, clientY: 100 }));
    const r = trs[first].row;
    check(!tip.hidden && tip.textContent.indexOf(fmt(r[ix], cols[ix])) >= 0 && tip.textContent.indexOf(String(r[col("name")])) >= 0,
      "hovering a point shows its figures");
  }
  document.getElementById("selftest").textContent = out.length ? out.join("\n") : "selftest ok";
}
})();
</script>
</body>
</html>
"##;
