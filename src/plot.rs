//! Scatter plots of a study: every variant as a point, the Pareto front highlighted, as SVG and
//! PNG from one scene, so both pictures show the same thing.
//!
//! The PNG is drawn with `tiny-skia` (anti-aliased shapes) and text from the pre-rasterised Noto
//! Sans Mono glyphs of the `noto-sans-mono-bitmap` crate, so no system font or library is needed.
//! The SVG names the same monospace font (any monospace font renders it at the same widths).
//! 1200 x 800 px; tick labels 20 px, axis labels 24 px, title 32 px.

use noto_sans_mono_bitmap::{get_raster, get_raster_width, FontWeight, RasterHeight};
use tiny_skia::{Color, FillRule, Paint, PathBuilder, Pixmap, Rect, Stroke, Transform};

pub const WIDTH: u32 = 1200;
pub const HEIGHT: u32 = 800;
/// At most this many cloud markers go into the SVG (every k-th point beyond that); the PNG draws
/// them all.
pub const SVG_MAX_MARKERS: usize = 20_000;

const LEFT: f64 = 140.0;
const RIGHT: f64 = 1160.0;
const TOP: f64 = 120.0;
const BOTTOM: f64 = 690.0;

/// What a chart shows, in data units.
#[derive(Clone, Debug, Default)]
pub struct Chart {
    pub title: String,
    /// One line under the title (counts, cycle).
    pub subtitle: String,
    pub x_label: String,
    pub y_label: String,
    /// The variants that count (no unmet steps).
    pub cloud: Vec<(f64, f64)>,
    /// Variants left out of the front (unmet steps), drawn as grey crosses.
    pub excluded: Vec<(f64, f64)>,
    /// The front's points (a subset of the cloud).
    pub front: Vec<(f64, f64)>,
    /// Join the front by a line in x order (two objectives).
    pub join_front: bool,
    /// Legend text of the front (e.g. "Pareto front (fuel min, cycles max)").
    pub front_label: String,
    /// A third quantity as the front points' colour, with its scale beside the plot.
    pub color: Option<ColorScale>,
}

/// The colour of each front point (viridis, low to high), and the scale's label.
#[derive(Clone, Debug, Default)]
pub struct ColorScale {
    pub label: String,
    /// One value per front point, in the order of `Chart::front`.
    pub front: Vec<f64>,
}

/// Viridis at 0, 1/8, ..., 1 (matplotlib's), interpolated linearly between.
const VIRIDIS: [(u8, u8, u8); 9] = [
    (68, 1, 84),
    (71, 44, 122),
    (59, 81, 139),
    (44, 113, 142),
    (33, 144, 141),
    (39, 173, 129),
    (92, 200, 99),
    (170, 220, 50),
    (253, 231, 37),
];

/// The colour scale's colour at `t` in [0, 1] (clamped; NaN is the low end).
fn viridis(t: f64) -> Rgba {
    let t = if t.is_nan() { 0.0 } else { t.clamp(0.0, 1.0) };
    let x = t * (VIRIDIS.len() - 1) as f64;
    let k = (x.floor() as usize).min(VIRIDIS.len() - 2);
    let f = x - k as f64;
    let (a, b) = (VIRIDIS[k], VIRIDIS[k + 1]);
    let mix = |p: u8, q: u8| (p as f64 + (q as f64 - p as f64) * f).round() as u8;
    Rgba(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2), 255)
}

/// The scale's range over the finite values (a degenerate range gets a width of its own).
fn color_range(values: &[f64]) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.iter().filter(|v| v.is_finite()) {
        lo = lo.min(*v);
        hi = hi.max(*v);
    }
    if !(lo.is_finite() && hi.is_finite()) {
        return (0.0, 1.0);
    }
    if hi - lo <= 1e-12 * lo.abs().max(1.0) {
        let w = (lo.abs() * 0.05).max(1e-3);
        return (lo - w, hi + w);
    }
    (lo, hi)
}

#[derive(Clone, Copy, Debug, PartialEq)]
struct Rgba(u8, u8, u8, u8);

const BLACK: Rgba = Rgba(20, 20, 20, 255);
const GRID: Rgba = Rgba(222, 222, 222, 255);
const CLOUD: Rgba = Rgba(76, 120, 168, 110);
const FRONT: Rgba = Rgba(214, 60, 50, 255);
const EXCLUDED: Rgba = Rgba(150, 150, 150, 200);
/// The cloud beside a coloured front: grey, so that colour means the front.
const CLOUD_GREY: Rgba = Rgba(120, 120, 120, 90);
const FRONT_OUTLINE: Rgba = Rgba(90, 20, 15, 255);
/// Room right of the plot for the colour scale.
const SCALE_ROOM: f64 = 190.0;

#[derive(Clone, Copy, Debug, PartialEq)]
enum Anchor {
    Start,
    Middle,
    End,
}

#[derive(Clone, Debug)]
enum Shape {
    Line {
        pts: Vec<(f64, f64)>,
        color: Rgba,
        width: f64,
    },
    Dots {
        pts: Vec<(f64, f64)>,
        r: f64,
        color: Rgba,
        outline: Option<Rgba>,
        /// Draw every k-th in the SVG.
        svg_stride: usize,
    },
    Crosses {
        pts: Vec<(f64, f64)>,
        r: f64,
        color: Rgba,
    },
    Rect {
        x: f64,
        y: f64,
        w: f64,
        h: f64,
        fill: Option<Rgba>,
        stroke: Option<Rgba>,
    },
    Text {
        x: f64,
        y: f64,
        text: String,
        size: RasterHeight,
        bold: bool,
        anchor: Anchor,
        /// Rotated by -90 degrees (reads bottom to top).
        vertical: bool,
        color: Rgba,
    },
}

/// "Nice" ticks covering [lo, hi]: steps of 1, 2 or 5 times a power of ten, about `target` of them.
pub fn nice_ticks(lo: f64, hi: f64, target: usize) -> (Vec<f64>, f64) {
    let span = (hi - lo).abs().max(f64::MIN_POSITIVE);
    let raw = span / target.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let first = (lo / step).ceil();
    let mut ticks = Vec::new();
    let mut k = first;
    while k * step <= hi + step * 1e-9 && ticks.len() < 100 {
        let v = k * step;
        ticks.push(if v.abs() < step * 1e-9 { 0.0 } else { v });
        k += 1.0;
    }
    (ticks, step)
}

/// A tick label with as many decimals as the step needs; scientific form for large or tiny ranges.
pub fn tick_label(v: f64, step: f64, max_abs: f64) -> String {
    if max_abs >= 1e7 || (max_abs > 0.0 && max_abs < 1e-3) {
        return format!("{v:.2e}");
    }
    let decimals = (-step.log10().floor()).clamp(0.0, 6.0) as usize;
    format!("{v:.decimals$}")
}

/// Data range with 4 % padding; a degenerate range gets a width of its own.
fn padded(lo: f64, hi: f64) -> (f64, f64) {
    if !(lo.is_finite() && hi.is_finite()) {
        return (0.0, 1.0);
    }
    if hi - lo <= 1e-12 * lo.abs().max(1.0) {
        let w = (lo.abs() * 0.05).max(1e-3);
        return (lo - w, hi + w);
    }
    let pad = 0.04 * (hi - lo);
    (lo - pad, hi + pad)
}

fn finite(pts: &[(f64, f64)]) -> Vec<(f64, f64)> {
    pts.iter()
        .copied()
        .filter(|(x, y)| x.is_finite() && y.is_finite())
        .collect()
}

fn glyph_width(size: RasterHeight, bold: bool) -> usize {
    get_raster_width(weight(bold), size)
}

fn weight(bold: bool) -> FontWeight {
    if bold {
        FontWeight::Bold
    } else {
        FontWeight::Regular
    }
}

/// Lays the chart out in pixels.
fn scene(chart: &Chart) -> Vec<Shape> {
    let cloud = finite(&chart.cloud);
    let excluded = finite(&chart.excluded);
    let front = finite(&chart.front);
    // The colour value of each finite front point.
    let front_c: Vec<f64> = match &chart.color {
        Some(c) => chart
            .front
            .iter()
            .zip(c.front.iter().chain(std::iter::repeat(&f64::NAN)))
            .filter(|((x, y), _)| x.is_finite() && y.is_finite())
            .map(|(_, v)| *v)
            .collect(),
        None => Vec::new(),
    };
    let right = if chart.color.is_some() {
        RIGHT - SCALE_ROOM
    } else {
        RIGHT
    };
    let hidden = (chart.cloud.len() - cloud.len()) + (chart.excluded.len() - excluded.len());
    let all = cloud.iter().chain(&excluded).chain(&front);
    let (mut x0, mut x1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for (x, y) in all {
        x0 = x0.min(*x);
        x1 = x1.max(*x);
        y0 = y0.min(*y);
        y1 = y1.max(*y);
    }
    let (x0, x1) = padded(x0, x1);
    let (y0, y1) = padded(y0, y1);
    let sx = |x: f64| LEFT + (x - x0) / (x1 - x0) * (right - LEFT);
    let sy = |y: f64| BOTTOM - (y - y0) / (y1 - y0) * (BOTTOM - TOP);
    let to_px = |pts: &[(f64, f64)]| -> Vec<(f64, f64)> {
        pts.iter().map(|(x, y)| (sx(*x), sy(*y))).collect()
    };

    let mut s = Vec::new();
    s.push(Shape::Rect {
        x: 0.0,
        y: 0.0,
        w: WIDTH as f64,
        h: HEIGHT as f64,
        fill: Some(Rgba(255, 255, 255, 255)),
        stroke: None,
    });
    let text = |x: f64, y: f64, t: &str, size: RasterHeight, anchor: Anchor| Shape::Text {
        x,
        y,
        text: t.to_string(),
        size,
        bold: false,
        anchor,
        vertical: false,
        color: BLACK,
    };

    // Grid and ticks.
    let (xt, xstep) = nice_ticks(x0, x1, 8);
    let (yt, ystep) = nice_ticks(y0, y1, 7);
    let xmax = x0.abs().max(x1.abs());
    let ymax = y0.abs().max(y1.abs());
    for v in &xt {
        let x = sx(*v);
        s.push(Shape::Line {
            pts: vec![(x, TOP), (x, BOTTOM)],
            color: GRID,
            width: 1.0,
        });
        s.push(Shape::Line {
            pts: vec![(x, BOTTOM), (x, BOTTOM + 7.0)],
            color: BLACK,
            width: 1.5,
        });
        s.push(text(
            x,
            BOTTOM + 22.0,
            &tick_label(*v, xstep, xmax),
            RasterHeight::Size20,
            Anchor::Middle,
        ));
    }
    for v in &yt {
        let y = sy(*v);
        s.push(Shape::Line {
            pts: vec![(LEFT, y), (right, y)],
            color: GRID,
            width: 1.0,
        });
        s.push(Shape::Line {
            pts: vec![(LEFT - 7.0, y), (LEFT, y)],
            color: BLACK,
            width: 1.5,
        });
        s.push(text(
            LEFT - 12.0,
            y,
            &tick_label(*v, ystep, ymax),
            RasterHeight::Size20,
            Anchor::End,
        ));
    }

    // Points: excluded first, then the cloud, then the front on top.
    if !excluded.is_empty() {
        s.push(Shape::Crosses {
            pts: to_px(&excluded),
            r: 4.0,
            color: EXCLUDED,
        });
    }
    let stride = cloud.len().div_ceil(SVG_MAX_MARKERS).max(1);
    s.push(Shape::Dots {
        pts: to_px(&cloud),
        r: 3.0,
        color: if chart.color.is_some() {
            CLOUD_GREY
        } else {
            CLOUD
        },
        outline: None,
        svg_stride: stride,
    });
    if chart.join_front && front.len() > 1 {
        let mut line = front.clone();
        line.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
        s.push(Shape::Line {
            pts: to_px(&line),
            color: FRONT,
            width: 2.5,
        });
    }
    match &chart.color {
        None => s.push(Shape::Dots {
            pts: to_px(&front),
            r: 5.0,
            color: FRONT,
            outline: Some(FRONT_OUTLINE),
            svg_stride: 1,
        }),
        Some(scale) => {
            // Each front point in its colour; the scale's bar and ticks right of the plot.
            let (c0, c1) = color_range(&front_c);
            let t = |v: f64| (v - c0) / (c1 - c0);
            let mut order: Vec<usize> = (0..front.len()).collect();
            // High values first, so that the low (dark) ones are drawn on top.
            order.sort_by(|&a, &b| front_c[b].total_cmp(&front_c[a]));
            for k in order {
                s.push(Shape::Dots {
                    pts: to_px(&front[k..k + 1]),
                    r: 6.0,
                    color: viridis(t(front_c[k])),
                    outline: Some(BLACK),
                    svg_stride: 1,
                });
            }
            let (bx, bw) = (right + 40.0, 24.0);
            let slices = 120;
            let h = (BOTTOM - TOP) / slices as f64;
            for j in 0..slices {
                s.push(Shape::Rect {
                    x: bx,
                    y: BOTTOM - (j + 1) as f64 * h,
                    w: bw,
                    h: h + 0.6,
                    fill: Some(viridis((j as f64 + 0.5) / slices as f64)),
                    stroke: None,
                });
            }
            s.push(Shape::Rect {
                x: bx,
                y: TOP,
                w: bw,
                h: BOTTOM - TOP,
                fill: None,
                stroke: Some(BLACK),
            });
            let (ct, cstep) = nice_ticks(c0, c1, 6);
            let cmax = c0.abs().max(c1.abs());
            let widest = ct
                .iter()
                .map(|v| tick_label(*v, cstep, cmax).chars().count())
                .max()
                .unwrap_or(0);
            let cw = glyph_width(RasterHeight::Size20, false) as f64;
            for v in &ct {
                let y = BOTTOM - t(*v) * (BOTTOM - TOP);
                s.push(Shape::Line {
                    pts: vec![(bx + bw, y), (bx + bw + 7.0, y)],
                    color: BLACK,
                    width: 1.5,
                });
                s.push(text(
                    bx + bw + 11.0,
                    y,
                    &tick_label(*v, cstep, cmax),
                    RasterHeight::Size20,
                    Anchor::Start,
                ));
            }
            s.push(Shape::Text {
                x: (bx + bw + 11.0 + widest as f64 * cw + 22.0).min(WIDTH as f64 - 14.0),
                y: (TOP + BOTTOM) / 2.0,
                text: scale.label.clone(),
                size: RasterHeight::Size20,
                bold: false,
                anchor: Anchor::Middle,
                vertical: true,
                color: BLACK,
            });
        }
    }

    // Frame, labels, title.
    s.push(Shape::Rect {
        x: LEFT,
        y: TOP,
        w: right - LEFT,
        h: BOTTOM - TOP,
        fill: None,
        stroke: Some(BLACK),
    });
    s.push(text(
        (LEFT + right) / 2.0,
        BOTTOM + 62.0,
        &chart.x_label,
        RasterHeight::Size24,
        Anchor::Middle,
    ));
    s.push(Shape::Text {
        x: 32.0,
        y: (TOP + BOTTOM) / 2.0,
        text: chart.y_label.clone(),
        size: RasterHeight::Size24,
        bold: false,
        anchor: Anchor::Middle,
        vertical: true,
        color: BLACK,
    });
    s.push(Shape::Text {
        x: WIDTH as f64 / 2.0,
        y: 30.0,
        text: chart.title.clone(),
        size: RasterHeight::Size32,
        bold: true,
        anchor: Anchor::Middle,
        vertical: false,
        color: BLACK,
    });
    s.push(text(
        WIDTH as f64 / 2.0,
        62.0,
        &chart.subtitle,
        RasterHeight::Size20,
        Anchor::Middle,
    ));

    // Legend: one row between the subtitle and the plot.
    let ly = 95.0;
    let cw = glyph_width(RasterHeight::Size20, false) as f64;
    let mut items: Vec<(u8, String)> = Vec::new();
    let mut cloud_label = format!("variants ({})", cloud.len());
    if stride > 1 {
        cloud_label.push_str(&format!(", every {stride}th in SVG"));
    }
    items.push((0, cloud_label));
    let front_label = match &chart.color {
        Some(_) => format!("{}, by colour ({})", chart.front_label, front.len()),
        None => format!("{} ({})", chart.front_label, front.len()),
    };
    items.push((1, front_label));
    if !excluded.is_empty() {
        items.push((2, format!("off the front ({})", excluded.len())));
    }
    if hidden > 0 {
        items.push((3, format!("{hidden} not finite, not shown")));
    }
    let total: f64 = items
        .iter()
        .map(|(_, t)| 34.0 + t.chars().count() as f64 * cw)
        .sum::<f64>()
        + 30.0 * (items.len() as f64 - 1.0);
    let mut x = (WIDTH as f64 - total) / 2.0;
    for (kind, label) in items {
        let m = (x + 10.0, ly);
        match kind {
            0 => s.push(Shape::Dots {
                pts: vec![m],
                r: 5.0,
                color: if chart.color.is_some() {
                    Rgba(150, 150, 150, 255)
                } else {
                    Rgba(76, 120, 168, 255)
                },
                outline: None,
                svg_stride: 1,
            }),
            1 => {
                if chart.join_front {
                    s.push(Shape::Line {
                        pts: vec![(m.0 - 10.0, ly), (m.0 + 10.0, ly)],
                        color: FRONT,
                        width: 2.5,
                    });
                }
                let (color, outline) = match chart.color {
                    Some(_) => (viridis(0.5), BLACK),
                    None => (FRONT, FRONT_OUTLINE),
                };
                s.push(Shape::Dots {
                    pts: vec![m],
                    r: 5.0,
                    color,
                    outline: Some(outline),
                    svg_stride: 1,
                });
            }
            2 => s.push(Shape::Crosses {
                pts: vec![m],
                r: 5.0,
                color: EXCLUDED,
            }),
            _ => {}
        }
        let tx = x + 34.0;
        s.push(text(tx, ly, &label, RasterHeight::Size20, Anchor::Start));
        x = tx + label.chars().count() as f64 * cw + 30.0;
    }
    s
}

// ---------------------------------------------------------------------------------------------
// SVG
// ---------------------------------------------------------------------------------------------

fn svg_color(c: Rgba) -> String {
    format!("rgb({},{},{})", c.0, c.1, c.2)
}

fn svg_opacity(c: Rgba) -> String {
    if c.3 == 255 {
        String::new()
    } else {
        format!(
            " fill-opacity=\"{:.3}\" stroke-opacity=\"{:.3}\"",
            c.3 as f64 / 255.0,
            c.3 as f64 / 255.0
        )
    }
}

fn escape(t: &str) -> String {
    t.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// The chart as an SVG document.
pub fn svg(chart: &Chart) -> String {
    use std::fmt::Write;
    let mut o = String::new();
    let _ = writeln!(
        o,
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{WIDTH}\" height=\"{HEIGHT}\" viewBox=\"0 0 {WIDTH} {HEIGHT}\">"
    );
    for shape in scene(chart) {
        match shape {
            Shape::Line { pts, color, width } => {
                let p: Vec<String> = pts.iter().map(|(x, y)| format!("{x:.1},{y:.1}")).collect();
                let _ = writeln!(
                    o,
                    "<polyline points=\"{}\" fill=\"none\" stroke=\"{}\" stroke-width=\"{width}\"{}/>",
                    p.join(" "),
                    svg_color(color),
                    svg_opacity(color)
                );
            }
            Shape::Dots {
                pts,
                r,
                color,
                outline,
                svg_stride,
            } => {
                let stroke = outline
                    .map(|c| format!(" stroke=\"{}\" stroke-width=\"1\"", svg_color(c)))
                    .unwrap_or_default();
                let _ = writeln!(
                    o,
                    "<g fill=\"{}\"{}{}>",
                    svg_color(color),
                    svg_opacity(color),
                    stroke
                );
                for (x, y) in pts.iter().step_by(svg_stride.max(1)) {
                    let _ = writeln!(o, "<circle cx=\"{x:.1}\" cy=\"{y:.1}\" r=\"{r}\"/>");
                }
                o.push_str("</g>\n");
            }
            Shape::Crosses { pts, r, color } => {
                let mut d = String::new();
                for (x, y) in &pts {
                    let _ = write!(
                        d,
                        "M{:.1},{:.1}L{:.1},{:.1}M{:.1},{:.1}L{:.1},{:.1}",
                        x - r,
                        y - r,
                        x + r,
                        y + r,
                        x - r,
                        y + r,
                        x + r,
                        y - r
                    );
                }
                let _ = writeln!(
                    o,
                    "<path d=\"{d}\" fill=\"none\" stroke=\"{}\" stroke-width=\"1.5\"{}/>",
                    svg_color(color),
                    svg_opacity(color)
                );
            }
            Shape::Rect {
                x,
                y,
                w,
                h,
                fill,
                stroke,
            } => {
                let f = fill.map(svg_color).unwrap_or_else(|| "none".into());
                let st = stroke
                    .map(|c| format!(" stroke=\"{}\" stroke-width=\"1.5\"", svg_color(c)))
                    .unwrap_or_default();
                let _ = writeln!(
                    o,
                    "<rect x=\"{x:.1}\" y=\"{y:.1}\" width=\"{w:.1}\" height=\"{h:.1}\" fill=\"{f}\"{st}/>"
                );
            }
            Shape::Text {
                x,
                y,
                text,
                size,
                bold,
                anchor,
                vertical,
                color,
            } => {
                // Noto Sans Mono advances 0.6 em: pick the em that gives the PNG's glyph width.
                let em = glyph_width(size, bold) as f64 / 0.6;
                let a = match anchor {
                    Anchor::Start => "start",
                    Anchor::Middle => "middle",
                    Anchor::End => "end",
                };
                let rot = if vertical {
                    format!(" transform=\"rotate(-90 {x:.1} {y:.1})\"")
                } else {
                    String::new()
                };
                let _ = writeln!(
                    o,
                    "<text x=\"{x:.1}\" y=\"{y:.1}\" font-family=\"'Noto Sans Mono', 'DejaVu Sans Mono', monospace\" font-size=\"{em:.1}\"{} text-anchor=\"{a}\" dominant-baseline=\"central\" fill=\"{}\"{rot}>{}</text>",
                    if bold { " font-weight=\"bold\"" } else { "" },
                    svg_color(color),
                    escape(&text)
                );
            }
        }
    }
    o.push_str("</svg>\n");
    o
}

// ---------------------------------------------------------------------------------------------
// PNG
// ---------------------------------------------------------------------------------------------

fn paint(c: Rgba) -> Paint<'static> {
    let mut p = Paint::default();
    p.set_color_rgba8(c.0, c.1, c.2, c.3);
    p.anti_alias = true;
    p
}

fn stroke_line(pm: &mut Pixmap, pts: &[(f64, f64)], c: Rgba, width: f64) {
    if pts.len() < 2 {
        return;
    }
    let mut pb = PathBuilder::new();
    pb.move_to(pts[0].0 as f32, pts[0].1 as f32);
    for (x, y) in &pts[1..] {
        pb.line_to(*x as f32, *y as f32);
    }
    if let Some(path) = pb.finish() {
        let stroke = Stroke {
            width: width as f32,
            ..Stroke::default()
        };
        pm.stroke_path(&path, &paint(c), &stroke, Transform::identity(), None);
    }
}

/// Blends one pixel of coverage `cov` (0..255) of colour `c` over the pixmap.
fn blend(data: &mut [u8], w: usize, h: usize, x: i64, y: i64, c: Rgba, cov: u8) {
    if x < 0 || y < 0 || x as usize >= w || y as usize >= h || cov == 0 {
        return;
    }
    let a = cov as u32 * c.3 as u32 / 255;
    let k = (y as usize * w + x as usize) * 4;
    let px = &mut data[k..k + 4];
    let inv = 255 - a;
    px[0] = ((c.0 as u32 * a + px[0] as u32 * inv) / 255) as u8;
    px[1] = ((c.1 as u32 * a + px[1] as u32 * inv) / 255) as u8;
    px[2] = ((c.2 as u32 * a + px[2] as u32 * inv) / 255) as u8;
    px[3] = (a + px[3] as u32 * inv / 255) as u8;
}

#[allow(clippy::too_many_arguments)]
fn draw_text(
    pm: &mut Pixmap,
    x: f64,
    y: f64,
    text: &str,
    size: RasterHeight,
    bold: bool,
    anchor: Anchor,
    vertical: bool,
    c: Rgba,
) {
    let (w, h) = (pm.width() as usize, pm.height() as usize);
    let gw = glyph_width(size, bold);
    let gh = size.val();
    let n = text.chars().count();
    let len = (n * gw) as f64;
    let start = match anchor {
        Anchor::Start => 0.0,
        Anchor::Middle => -len / 2.0,
        Anchor::End => -len,
    };
    let data = pm.data_mut();
    for (k, ch) in text.chars().enumerate() {
        let g = get_raster(ch, weight(bold), size).or_else(|| get_raster('?', weight(bold), size));
        let Some(g) = g else { continue };
        for (gy, row) in g.rows().enumerate() {
            for (gx, &cov) in row.iter().enumerate() {
                let along = start + (k * gw + gx) as f64;
                let across = gy as f64 - gh as f64 / 2.0;
                let (px, py) = if vertical {
                    (x + across, y - along - 1.0)
                } else {
                    (x + along, y + across)
                };
                blend(data, w, h, px.round() as i64, py.round() as i64, c, cov);
            }
        }
    }
}

/// The chart as PNG bytes.
pub fn png(chart: &Chart) -> std::result::Result<Vec<u8>, String> {
    let mut pm = Pixmap::new(WIDTH, HEIGHT).ok_or("cannot allocate the picture")?;
    pm.fill(Color::WHITE);
    for shape in scene(chart) {
        match shape {
            Shape::Line { pts, color, width } => stroke_line(&mut pm, &pts, color, width),
            Shape::Dots {
                pts,
                r,
                color,
                outline,
                ..
            } => {
                let p = paint(color);
                for (x, y) in &pts {
                    if let Some(path) = PathBuilder::from_circle(*x as f32, *y as f32, r as f32) {
                        pm.fill_path(&path, &p, FillRule::Winding, Transform::identity(), None);
                        if let Some(oc) = outline {
                            let stroke = Stroke {
                                width: 1.0,
                                ..Stroke::default()
                            };
                            pm.stroke_path(&path, &paint(oc), &stroke, Transform::identity(), None);
                        }
                    }
                }
            }
            Shape::Crosses { pts, r, color } => {
                for (x, y) in &pts {
                    stroke_line(&mut pm, &[(x - r, y - r), (x + r, y + r)], color, 1.5);
                    stroke_line(&mut pm, &[(x - r, y + r), (x + r, y - r)], color, 1.5);
                }
            }
            Shape::Rect {
                x,
                y,
                w,
                h,
                fill,
                stroke,
            } => {
                if let (Some(c), Some(rect)) = (
                    fill,
                    Rect::from_xywh(x as f32, y as f32, w as f32, h as f32),
                ) {
                    pm.fill_rect(rect, &paint(c), Transform::identity(), None);
                }
                if let Some(c) = stroke {
                    stroke_line(
                        &mut pm,
                        &[(x, y), (x + w, y), (x + w, y + h), (x, y + h), (x, y)],
                        c,
                        1.5,
                    );
                }
            }
            Shape::Text {
                x,
                y,
                text,
                size,
                bold,
                anchor,
                vertical,
                color,
            } => draw_text(&mut pm, x, y, &text, size, bold, anchor, vertical, color),
        }
    }
    pm.encode_png().map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_nice() {
        let (t, step) = nice_ticks(0.0, 10.0, 5);
        assert_eq!(step, 2.0);
        assert_eq!(t, vec![0.0, 2.0, 4.0, 6.0, 8.0, 10.0]);
        let (t, step) = nice_ticks(412.3, 498.0, 6);
        assert_eq!(step, 20.0);
        assert_eq!(t.first(), Some(&420.0));
        assert_eq!(tick_label(0.35, 0.05, 1.0), "0.35");
        assert_eq!(tick_label(4000.0, 500.0, 9000.0), "4000");
    }

    #[test]
    fn renders_both_formats() {
        let chart = Chart {
            title: "t".into(),
            subtitle: "s".into(),
            x_label: "x (g)".into(),
            y_label: "y (-)".into(),
            cloud: vec![(1.0, 2.0), (2.0, 3.0), (f64::NAN, 1.0)],
            excluded: vec![(1.5, 1.0)],
            front: vec![(1.0, 2.0)],
            join_front: true,
            front_label: "front".into(),
            color: None,
        };
        let s = svg(&chart);
        assert!(s.starts_with("<svg") && s.contains("x (g)") && s.contains("not finite"));
        let p = png(&chart).unwrap();
        assert_eq!(&p[1..4], b"PNG");
        // An empty chart still renders.
        assert!(png(&Chart::default()).is_ok());
    }

    #[test]
    fn a_third_objective_colours_the_front_with_its_scale() {
        let chart = Chart {
            title: "t".into(),
            x_label: "x".into(),
            y_label: "y".into(),
            cloud: vec![(1.0, 1.0), (2.0, 2.0), (3.0, 3.0), (2.5, 1.5)],
            // Dominated in x and y alone: only the third value (pack energy) keeps them.
            front: vec![(1.0, 1.0), (2.0, 2.0), (3.0, 3.0)],
            front_label: "front over 3 objectives".into(),
            color: Some(ColorScale {
                label: "pack energy (kWh) (pack_kwh:min)".into(),
                front: vec![30.0, 20.0, 10.0],
            }),
            ..Chart::default()
        };
        let shapes = scene(&chart);
        let dots: Vec<((f64, f64), Rgba)> = shapes
            .iter()
            .filter_map(|sh| match sh {
                Shape::Dots { pts, r, color, .. } if *r == 6.0 => Some((pts[0], *color)),
                _ => None,
            })
            .collect();
        assert_eq!(dots.len(), 3);
        // The point of the highest value is the scale's top colour, the lowest its bottom.
        let at = |x: f64| dots.iter().find(|(p, _)| (p.0 - x).abs() < 1.0).unwrap();
        let px: Vec<f64> = {
            let mut v: Vec<f64> = dots.iter().map(|d| d.0 .0).collect();
            v.sort_by(f64::total_cmp);
            v
        };
        assert_eq!(at(px[0]).1, viridis(1.0), "x = 1 has the most pack energy");
        assert_eq!(at(px[1]).1, viridis(0.5));
        assert_eq!(at(px[2]).1, viridis(0.0));
        // The PNG has those colours at those points, and the bar's ends beside the plot.
        let pm = Pixmap::decode_png(&png(&chart).unwrap()).unwrap();
        let pixel = |x: f64, y: f64| {
            let c = pm.pixel(x.round() as u32, y.round() as u32).unwrap();
            Rgba(c.red(), c.green(), c.blue(), c.alpha())
        };
        for (p, c) in &dots {
            assert_eq!(pixel(p.0, p.1), *c);
        }
        let bar_x = RIGHT - SCALE_ROOM + 52.0;
        let near = |a: Rgba, b: Rgba| {
            (a.0 as i32 - b.0 as i32).abs() < 8
                && (a.1 as i32 - b.1 as i32).abs() < 8
                && (a.2 as i32 - b.2 as i32).abs() < 8
        };
        assert!(near(pixel(bar_x, TOP + 2.0), viridis(1.0)));
        assert!(near(pixel(bar_x, BOTTOM - 2.0), viridis(0.0)));
        let svg = svg(&chart);
        assert!(
            svg.contains("pack energy (kWh) (pack_kwh:min)"),
            "the scale's label"
        );
        for tick in [">10<", ">20<", ">30<"] {
            assert!(svg.contains(tick), "tick {tick} of the scale");
        }
        // Two objectives: no scale, the front in one colour.
        let plain = Chart {
            color: None,
            ..chart.clone()
        };
        assert!(!svg_text_has(&plain, "pack energy"));
    }

    fn svg_text_has(chart: &Chart, t: &str) -> bool {
        svg(chart).contains(t)
    }
}
