//! Minimal SVG line charts: one panel per figure or side-by-side panels, DoS windows shaded,
//! labelled axes and a legend (the thesis's Figs 3.5-3.12 as a reader expects them).
//! Heatmap panels (campaign tolerance maps) share the same frame.

use std::fmt::Write;

/// One line of a chart.
#[derive(Debug, Clone)]
pub struct Series {
    /// Legend label.
    pub label: String,
    /// Points (x, y).
    pub points: Vec<(f64, f64)>,
}

/// One panel: title, axis labels, series and shaded x-intervals.
#[derive(Debug, Clone, Default)]
pub struct Panel {
    /// Title above the panel.
    pub title: String,
    /// X axis label.
    pub x_label: String,
    /// Y axis label.
    pub y_label: String,
    /// Lines.
    pub series: Vec<Series>,
    /// Shaded intervals `[x0, x1)` (DoS windows).
    pub shaded: Vec<(f64, f64)>,
    /// Label of the shading in the legend.
    pub shaded_label: String,
    /// Logarithmic y axis (positive values only; latency plots).
    pub log_y: bool,
    /// Dashed horizontal reference lines `(y, label)`, e.g. the collision threshold.
    pub hlines: Vec<(f64, String)>,
    /// Fixed y range (e.g. [0, 1] for fractions); None: fitted to the data.
    pub y_range: Option<(f64, f64)>,
}

const COLOURS: [&str; 10] = [
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
    "#bcbd22", "#17becf",
];
const W: f64 = 640.0;
const H: f64 = 400.0;
const ML: f64 = 70.0;
const MR: f64 = 170.0;
const MT: f64 = 36.0;
const MB: f64 = 52.0;
/// Plot area width and height inside a panel.
const PW: f64 = W - ML - MR;
const PH: f64 = H - MT - MB;

/// The bold title centred over the plot area of the panel at `ox`.
fn title(out: &mut String, ox: f64, text: &str) {
    let _ = writeln!(
        out,
        r##"<text x="{:.1}" y="22" font-size="15" text-anchor="middle" font-weight="bold">{}</text>"##,
        ox + ML + PW / 2.0,
        escape(text)
    );
}

/// "Nice" tick step for a span, so axes read 0, 10, 20 rather than 0, 13.7, 27.4.
fn tick_step(span: f64) -> f64 {
    if !(span.is_finite() && span > 0.0) {
        return 1.0;
    }
    let raw = span / 6.0;
    let mag = 10f64.powf(raw.log10().floor());
    let norm = raw / mag;
    let nice = if norm < 1.5 {
        1.0
    } else if norm < 3.5 {
        2.0
    } else if norm < 7.5 {
        5.0
    } else {
        10.0
    };
    nice * mag
}

/// The y value as drawn (log10 on a logarithmic axis; non-positive values are not drawn).
fn ty(p: &Panel, y: f64) -> f64 {
    if !p.log_y {
        y
    } else if y > 0.0 {
        y.log10()
    } else {
        f64::NAN
    }
}

fn bounds(p: &Panel) -> (f64, f64, f64, f64) {
    let (mut x0, mut x1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for s in &p.series {
        for &(x, y) in &s.points {
            let y = ty(p, y);
            if x.is_finite() && y.is_finite() {
                x0 = x0.min(x);
                x1 = x1.max(x);
                y0 = y0.min(y);
                y1 = y1.max(y);
            }
        }
    }
    if !x0.is_finite() {
        return (0.0, 1.0, 0.0, 1.0);
    }
    // Reference lines are shown only when the data come near them.
    for (y, _) in &p.hlines {
        let y = ty(p, *y);
        if y.is_finite() && y >= y0 - 0.2 * (y1 - y0) && y <= y1 + 0.2 * (y1 - y0) {
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
    }
    if x1 <= x0 {
        x1 = x0 + 1.0;
    }
    if let Some((lo, hi)) = p.y_range.filter(|(lo, hi)| hi > lo && !p.log_y) {
        let pad = 0.03 * (hi - lo);
        return (x0, x1, lo - pad, hi + pad);
    }
    if y1 <= y0 {
        y0 -= 1.0;
        y1 += 1.0;
    }
    let pad = 0.05 * (y1 - y0);
    (x0, x1, y0 - pad, y1 + pad)
}

/// Where data coordinates land in the plot area of the panel at `ox`.
#[derive(Debug, Clone, Copy)]
struct Frame {
    ox: f64,
    x0: f64,
    x1: f64,
    y0: f64,
    y1: f64,
}

impl Frame {
    /// Horizontal position of data x.
    fn sx(&self, x: f64) -> f64 {
        self.ox + ML + (x - self.x0) / (self.x1 - self.x0) * PW
    }

    /// Vertical position of data y (as drawn, i.e. after `ty` on a log axis).
    fn sy(&self, y: f64) -> f64 {
        MT + (1.0 - (y - self.y0) / (self.y1 - self.y0)) * PH
    }

    /// Left edge of the legend column.
    fn legend_x(&self) -> f64 {
        self.ox + W - MR + 10.0
    }
}

/// Baseline of legend entry `n` (one entry per 18 px from the top of the plot area).
fn legend_y(n: usize) -> f64 {
    MT + 10.0 + 18.0 * n as f64
}

/// One line-chart panel at x offset `ox`: title, shading, axes, series and legend.
fn panel_svg(out: &mut String, p: &Panel, ox: f64) {
    let (x0, x1, y0, y1) = bounds(p);
    let f = Frame { ox, x0, x1, y0, y1 };
    title(out, ox, &p.title);
    dos_shading(out, p, &f);
    let _ = writeln!(
        out,
        r##"<rect x="{:.1}" y="{MT}" width="{PW}" height="{PH}" fill="none" stroke="#333"/>"##,
        ox + ML
    );
    x_ticks(out, x0, x1, &|x| f.sx(x), PH);
    panel_y_ticks(out, p, &f);
    reference_lines(out, p, &f);
    axis_labels(out, ox, PW, PH, &p.x_label, &p.y_label);
    for (n, s) in p.series.iter().enumerate() {
        let colour = COLOURS[n % COLOURS.len()];
        series_path(out, p, s, colour, &f);
        let (lx, ly) = (f.legend_x(), legend_y(n));
        let _ = writeln!(
            out,
            r##"<line x1="{lx:.1}" y1="{ly:.1}" x2="{:.1}" y2="{ly:.1}" stroke="{colour}" stroke-width="2"/><text x="{:.1}" y="{:.1}" font-size="12">{}</text>"##,
            lx + 20.0,
            lx + 25.0,
            ly + 4.0,
            escape(&s.label)
        );
    }
    if !p.shaded.is_empty() {
        let (lx, ly) = (f.legend_x(), legend_y(p.series.len()));
        let _ = writeln!(
            out,
            r##"<rect x="{lx:.1}" y="{:.1}" width="20" height="10" fill="#d62728" fill-opacity="0.2"/><text x="{:.1}" y="{:.1}" font-size="12">{}</text>"##,
            ly - 5.0,
            lx + 25.0,
            ly + 4.0,
            escape(&p.shaded_label)
        );
    }
}

/// The shaded x-intervals (DoS windows), clipped to the x range.
fn dos_shading(out: &mut String, p: &Panel, f: &Frame) {
    for &(a, b) in &p.shaded {
        let a = a.max(f.x0);
        let b = b.min(f.x1);
        if b > a {
            let _ = writeln!(
                out,
                r##"<rect x="{:.1}" y="{MT}" width="{:.1}" height="{PH}" fill="#d62728" fill-opacity="0.12"/>"##,
                f.sx(a),
                f.sx(b) - f.sx(a)
            );
        }
    }
}

/// Horizontal grid lines with labels at the left (one per decade on a log axis).
fn panel_y_ticks(out: &mut String, p: &Panel, f: &Frame) {
    let (ox, y0, y1) = (f.ox, f.y0, f.y1);
    let ys = if p.log_y { 1.0 } else { tick_step(y1 - y0) };
    let mut t = (y0 / ys).ceil() * ys;
    while t <= y1 + 1e-9 * ys {
        let _ = writeln!(
            out,
            r##"<line x1="{0:.1}" y1="{1:.1}" x2="{2:.1}" y2="{1:.1}" stroke="#ddd"/><text x="{3:.1}" y="{4:.1}" font-size="12" text-anchor="end">{5}</text>"##,
            ox + ML,
            f.sy(t),
            ox + ML + PW,
            ox + ML - 6.0,
            f.sy(t) + 4.0,
            if p.log_y {
                fmt_tick(10f64.powf(t), 10f64.powf(t))
            } else {
                fmt_tick(t, ys)
            }
        );
        t += ys;
    }
}

/// The dashed horizontal reference lines that fall inside the y range.
fn reference_lines(out: &mut String, p: &Panel, f: &Frame) {
    for (y, label) in &p.hlines {
        let y = ty(p, *y);
        if y.is_finite() && y >= f.y0 && y <= f.y1 {
            let _ = writeln!(
                out,
                r##"<line x1="{0:.1}" y1="{1:.1}" x2="{2:.1}" y2="{1:.1}" stroke="#000" stroke-dasharray="6,4"/><text x="{3:.1}" y="{4:.1}" font-size="11">{5}</text>"##,
                f.ox + ML,
                f.sy(y),
                f.ox + ML + PW,
                f.ox + ML + 4.0,
                f.sy(y) - 4.0,
                escape(label)
            );
        }
    }
}

/// One series as a path; a non-finite point breaks the line.
fn series_path(out: &mut String, p: &Panel, s: &Series, colour: &str, f: &Frame) {
    let mut d = String::with_capacity(s.points.len() * 14);
    // Thin dense series to about two points per pixel column: same picture, small file.
    let stride = (s.points.len() / (2 * PW as usize)).max(1);
    let mut first = true;
    for (idx, &(x, y)) in s.points.iter().enumerate() {
        if idx % stride != 0 && idx + 1 != s.points.len() {
            continue;
        }
        let y = ty(p, y);
        if !(x.is_finite() && y.is_finite()) {
            first = true;
            continue;
        }
        let _ = write!(
            d,
            "{}{:.1},{:.1} ",
            if first { "M" } else { "L" },
            f.sx(x),
            f.sy(y)
        );
        first = false;
    }
    let _ = writeln!(
        out,
        r##"<path d="{d}" fill="none" stroke="{colour}" stroke-width="1.4"/>"##
    );
}

/// The x label under a panel and the rotated y label beside it.
fn axis_labels(out: &mut String, ox: f64, pw: f64, ph: f64, x_label: &str, y_label: &str) {
    let _ = writeln!(
        out,
        r##"<text x="{:.1}" y="{:.1}" font-size="13" text-anchor="middle">{}</text>"##,
        ox + ML + pw / 2.0,
        H - 12.0,
        escape(x_label)
    );
    let _ = writeln!(
        out,
        r##"<text x="{0:.1}" y="{1:.1}" font-size="13" text-anchor="middle" transform="rotate(-90 {0:.1} {1:.1})">{2}</text>"##,
        ox + 18.0,
        MT + ph / 2.0,
        escape(y_label)
    );
}

/// Tick marks and labels along the bottom of a panel of plot height `ph`.
fn x_ticks(out: &mut String, x0: f64, x1: f64, sx: &dyn Fn(f64) -> f64, ph: f64) {
    let xs = tick_step(x1 - x0);
    let mut t = (x0 / xs).ceil() * xs;
    while t <= x1 + 1e-9 * xs {
        let _ = writeln!(
            out,
            r##"<line x1="{0:.1}" y1="{1:.1}" x2="{0:.1}" y2="{2:.1}" stroke="#333"/><text x="{0:.1}" y="{3:.1}" font-size="12" text-anchor="middle">{4}</text>"##,
            sx(t),
            MT + ph,
            MT + ph + 5.0,
            MT + ph + 19.0,
            fmt_tick(t, xs)
        );
        t += xs;
    }
}

fn fmt_tick(v: f64, step: f64) -> String {
    // A tick at zero reached by accumulating steps can be -1e-17: no "-0.0" labels.
    let v = if v.abs() < 1e-9 * step { 0.0 } else { v };
    if step >= 1.0 {
        format!("{:.0}", v)
    } else {
        let digits = (-step.log10().floor()) as usize;
        format!("{:.*}", digits, v)
    }
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

/// Renders panels side by side as one SVG document.
pub fn render(panels: &[Panel]) -> String {
    let mut out = String::new();
    let total = W * panels.len().max(1) as f64;
    let _ = writeln!(
        out,
        r##"<svg xmlns="http://www.w3.org/2000/svg" width="{total}" height="{H}" viewBox="0 0 {total} {H}" font-family="sans-serif"><rect width="100%" height="100%" fill="white"/>"##
    );
    for (n, p) in panels.iter().enumerate() {
        panel_svg(&mut out, p, W * n as f64);
    }
    out.push_str("</svg>\n");
    out
}

/// A heatmap panel: cells over x and y bins coloured by a value in [0, 1] (red 0, green 1,
/// empty cells left white), with lines drawn on top (e.g. a certified boundary).
#[derive(Debug, Clone, Default)]
pub struct Heatmap {
    /// Title above the panel.
    pub title: String,
    /// X axis label.
    pub x_label: String,
    /// Y axis label.
    pub y_label: String,
    /// Bin edges along x (ascending, at least 2).
    pub x_edges: Vec<f64>,
    /// Bin edges along y (ascending, at least 2).
    pub y_edges: Vec<f64>,
    /// `cells[yi * nx + xi]`, `None` for an empty cell.
    pub cells: Vec<Option<f64>>,
    /// What the colour means (legend).
    pub value_label: String,
    /// Lines over the cells.
    pub lines: Vec<Series>,
}

/// Heatmap panels per row in `render_heatmaps`.
pub const HEATMAP_COLUMNS: usize = 4;

/// Red (0) through yellow (0.5) to green (1).
fn ramp(v: f64) -> String {
    let v = v.clamp(0.0, 1.0);
    let (r, g) = if v < 0.5 {
        (215.0, 48.0 + (200.0 - 48.0) * v * 2.0)
    } else {
        (
            215.0 - (215.0 - 44.0) * (v - 0.5) * 2.0,
            200.0 - (200.0 - 160.0) * (v - 0.5) * 2.0,
        )
    };
    format!("#{:02x}{:02x}{:02x}", r as u8, g as u8, 60)
}

/// The span of a list of bin edges, (0, 1) when there is none.
fn edge_span(edges: &[f64]) -> (f64, f64) {
    match (edges.first(), edges.last()) {
        (Some(&a), Some(&b)) if b > a => (a, b),
        _ => (0.0, 1.0),
    }
}

/// One heatmap panel at x offset `ox`; `clip` keeps its clip-path id unique in the document.
fn heatmap_svg(out: &mut String, h: &Heatmap, ox: f64, clip: usize) {
    let (x0, x1) = edge_span(&h.x_edges);
    let (y0, y1) = edge_span(&h.y_edges);
    let f = Frame { ox, x0, x1, y0, y1 };
    title(out, ox, &h.title);
    heatmap_cells(out, h, &f);
    let _ = writeln!(
        out,
        r##"<clipPath id="hm{clip}"><rect x="{:.1}" y="{MT}" width="{PW}" height="{PH}"/></clipPath><rect x="{:.1}" y="{MT}" width="{PW}" height="{PH}" fill="none" stroke="#333"/>"##,
        ox + ML,
        ox + ML
    );
    x_ticks(out, x0, x1, &|x| f.sx(x), PH);
    heatmap_y_ticks(out, &f);
    axis_labels(out, ox, PW, PH, &h.x_label, &h.y_label);
    heatmap_lines(out, h, &f, clip);
    colour_scale(out, h, &f);
}

/// One rectangle per non-empty cell, its value as a tooltip.
fn heatmap_cells(out: &mut String, h: &Heatmap, f: &Frame) {
    let nx = h.x_edges.len().saturating_sub(1);
    let ny = h.y_edges.len().saturating_sub(1);
    for yi in 0..ny {
        for xi in 0..nx {
            if let Some(Some(v)) = h.cells.get(yi * nx + xi) {
                let (a, b) = (f.sx(h.x_edges[xi]), f.sx(h.x_edges[xi + 1]));
                let (c, d) = (f.sy(h.y_edges[yi + 1]), f.sy(h.y_edges[yi]));
                let _ = writeln!(
                    out,
                    r##"<rect x="{a:.1}" y="{c:.1}" width="{:.1}" height="{:.1}" fill="{}"><title>{:.2}</title></rect>"##,
                    (b - a).max(0.5),
                    (d - c).max(0.5),
                    ramp(*v),
                    v
                );
            }
        }
    }
}

/// Tick marks and labels along the left edge (no grid lines over the cells).
fn heatmap_y_ticks(out: &mut String, f: &Frame) {
    let (ox, y0, y1) = (f.ox, f.y0, f.y1);
    let ys = tick_step(y1 - y0);
    let mut t = (y0 / ys).ceil() * ys;
    while t <= y1 + 1e-9 * ys {
        let _ = writeln!(
            out,
            r##"<line x1="{0:.1}" y1="{1:.1}" x2="{2:.1}" y2="{1:.1}" stroke="#333"/><text x="{3:.1}" y="{4:.1}" font-size="12" text-anchor="end">{5}</text>"##,
            ox + ML - 5.0,
            f.sy(t),
            ox + ML,
            ox + ML - 7.0,
            f.sy(t) + 4.0,
            fmt_tick(t, ys)
        );
        t += ys;
    }
}

/// The lines over the cells (first solid, the rest dashed), clipped to the plot area, with
/// their legend entries.
fn heatmap_lines(out: &mut String, h: &Heatmap, f: &Frame, clip: usize) {
    let lx = f.legend_x();
    for (n, s) in h.lines.iter().enumerate() {
        let mut d = String::new();
        for (i, &(x, y)) in s
            .points
            .iter()
            .filter(|p| p.0.is_finite() && p.1.is_finite())
            .enumerate()
        {
            let _ = write!(
                d,
                "{}{:.1},{:.1} ",
                if i == 0 { "M" } else { "L" },
                f.sx(x),
                f.sy(y)
            );
        }
        let _ = writeln!(
            out,
            r##"<path d="{d}" fill="none" stroke="#000" stroke-width="2.2" stroke-dasharray="{}" clip-path="url(#hm{clip})"/>"##,
            if n == 0 { "none" } else { "6 3" }
        );
        let ly = legend_y(n);
        let _ = writeln!(
            out,
            r##"<line x1="{lx:.1}" y1="{ly:.1}" x2="{:.1}" y2="{ly:.1}" stroke="#000" stroke-width="2"/><text x="{:.1}" y="{:.1}" font-size="11">{}</text>"##,
            lx + 20.0,
            lx + 25.0,
            ly + 4.0,
            escape(&s.label)
        );
    }
}

/// The colour scale under the line legend: five swatches from 1 (top) to 0.
fn colour_scale(out: &mut String, h: &Heatmap, f: &Frame) {
    let lx = f.legend_x();
    let top = MT + 18.0 * h.lines.len() as f64 + 20.0;
    let _ = writeln!(
        out,
        r##"<text x="{lx:.1}" y="{top:.1}" font-size="11">{}</text>"##,
        escape(&h.value_label)
    );
    for k in 0..=4 {
        let v = k as f64 / 4.0;
        let y = top + 8.0 + 16.0 * (4 - k) as f64;
        let _ = writeln!(
            out,
            r##"<rect x="{lx:.1}" y="{y:.1}" width="16" height="16" fill="{}"/><text x="{:.1}" y="{:.1}" font-size="11">{v:.2}</text>"##,
            ramp(v),
            lx + 22.0,
            y + 12.0
        );
    }
}

/// Renders heatmap panels as one SVG document, up to `HEATMAP_COLUMNS` per row.
pub fn render_heatmaps(maps: &[Heatmap]) -> String {
    let mut out = String::new();
    let cols = maps.len().clamp(1, HEATMAP_COLUMNS);
    let rows = maps.len().div_ceil(cols).max(1);
    let (total_w, total_h) = (W * cols as f64, H * rows as f64);
    let _ = writeln!(
        out,
        r##"<svg xmlns="http://www.w3.org/2000/svg" width="{total_w}" height="{total_h}" viewBox="0 0 {total_w} {total_h}" font-family="sans-serif"><rect width="100%" height="100%" fill="white"/>"##
    );
    for (n, m) in maps.iter().enumerate() {
        let _ = writeln!(
            out,
            r#"<g transform="translate(0 {})">"#,
            H * (n / cols) as f64
        );
        heatmap_svg(&mut out, m, W * (n % cols) as f64, n);
        out.push_str("</g>\n");
    }
    out.push_str("</svg>\n");
    out
}
