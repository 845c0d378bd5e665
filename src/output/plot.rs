//! Minimal SVG line charts: one panel per figure or side-by-side panels, DoS windows shaded,
//! labelled axes and a legend (the thesis's Figs 3.5-3.12 as a reader expects them).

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
    if y1 <= y0 {
        y0 -= 1.0;
        y1 += 1.0;
    }
    let pad = 0.05 * (y1 - y0);
    (x0, x1, y0 - pad, y1 + pad)
}

fn panel_svg(out: &mut String, p: &Panel, ox: f64) {
    let (x0, x1, y0, y1) = bounds(p);
    let pw = W - ML - MR;
    let ph = H - MT - MB;
    let sx = |x: f64| ox + ML + (x - x0) / (x1 - x0) * pw;
    let sy = |y: f64| MT + (1.0 - (y - y0) / (y1 - y0)) * ph;
    let _ = writeln!(
        out,
        r##"<text x="{:.1}" y="22" font-size="15" text-anchor="middle" font-weight="bold">{}</text>"##,
        ox + ML + pw / 2.0,
        escape(&p.title)
    );
    for &(a, b) in &p.shaded {
        let a = a.max(x0);
        let b = b.min(x1);
        if b > a {
            let _ = writeln!(
                out,
                r##"<rect x="{:.1}" y="{MT}" width="{:.1}" height="{ph}" fill="#d62728" fill-opacity="0.12"/>"##,
                sx(a),
                sx(b) - sx(a)
            );
        }
    }
    let _ = writeln!(
        out,
        r##"<rect x="{:.1}" y="{MT}" width="{pw}" height="{ph}" fill="none" stroke="#333"/>"##,
        ox + ML
    );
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
    let ys = if p.log_y { 1.0 } else { tick_step(y1 - y0) };
    let mut t = (y0 / ys).ceil() * ys;
    while t <= y1 + 1e-9 * ys {
        let _ = writeln!(
            out,
            r##"<line x1="{0:.1}" y1="{1:.1}" x2="{2:.1}" y2="{1:.1}" stroke="#ddd"/><text x="{3:.1}" y="{4:.1}" font-size="12" text-anchor="end">{5}</text>"##,
            ox + ML,
            sy(t),
            ox + ML + pw,
            ox + ML - 6.0,
            sy(t) + 4.0,
            if p.log_y {
                fmt_tick(10f64.powf(t), 10f64.powf(t))
            } else {
                fmt_tick(t, ys)
            }
        );
        t += ys;
    }
    for (y, label) in &p.hlines {
        let y = ty(p, *y);
        if y.is_finite() && y >= y0 && y <= y1 {
            let _ = writeln!(
                out,
                r##"<line x1="{0:.1}" y1="{1:.1}" x2="{2:.1}" y2="{1:.1}" stroke="#000" stroke-dasharray="6,4"/><text x="{3:.1}" y="{4:.1}" font-size="11">{5}</text>"##,
                ox + ML,
                sy(y),
                ox + ML + pw,
                ox + ML + 4.0,
                sy(y) - 4.0,
                escape(label)
            );
        }
    }
    let _ = writeln!(
        out,
        r##"<text x="{:.1}" y="{:.1}" font-size="13" text-anchor="middle">{}</text>"##,
        ox + ML + pw / 2.0,
        H - 12.0,
        escape(&p.x_label)
    );
    let _ = writeln!(
        out,
        r##"<text x="{0:.1}" y="{1:.1}" font-size="13" text-anchor="middle" transform="rotate(-90 {0:.1} {1:.1})">{2}</text>"##,
        ox + 18.0,
        MT + ph / 2.0,
        escape(&p.y_label)
    );
    for (n, s) in p.series.iter().enumerate() {
        let colour = COLOURS[n % COLOURS.len()];
        let mut d = String::with_capacity(s.points.len() * 14);
        // Thin dense series to about two points per pixel column: same picture, small file.
        let stride = (s.points.len() / (2 * pw as usize)).max(1);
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
                sx(x),
                sy(y)
            );
            first = false;
        }
        let _ = writeln!(
            out,
            r##"<path d="{d}" fill="none" stroke="{colour}" stroke-width="1.4"/>"##
        );
        let ly = MT + 10.0 + 18.0 * n as f64;
        let lx = ox + W - MR + 10.0;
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
        let ly = MT + 10.0 + 18.0 * p.series.len() as f64;
        let lx = ox + W - MR + 10.0;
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

fn fmt_tick(v: f64, step: f64) -> String {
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
