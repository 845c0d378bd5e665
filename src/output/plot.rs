//! Minimal SVG line charts: one panel per figure, panels side by side or in a grid (rows
//! sharing their y axis), attack windows shaded per kind, labelled axes (linear, logarithmic or with
//! named ticks) and a legend (the thesis's Figs 3.5-3.12 as a reader expects them).
//! Heatmap panels (campaign outcome maps) share the same frame. The one writer of SVG.

use std::fmt::Write;

/// One line of a chart.
#[derive(Debug, Clone)]
pub struct Series {
    /// Legend label.
    pub label: String,
    /// Points (x, y).
    pub points: Vec<(f64, f64)>,
}

/// A set of shaded x-intervals `[x0, x1)` in one colour, with its legend entry.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Shading {
    /// Legend text.
    pub label: String,
    /// Fill colour (`#rrggbb`).
    pub colour: &'static str,
    /// The intervals.
    pub intervals: Vec<(f64, f64)>,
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
    /// Shaded x-intervals, each set in its own colour with a legend entry (attack kinds).
    pub shading: Vec<Shading>,
    /// Logarithmic y axis (positive values only; latency plots).
    pub log_y: bool,
    /// Dashed horizontal reference lines `(y, label)`, e.g. the collision threshold.
    pub hlines: Vec<(f64, String)>,
    /// Fixed y range (e.g. [0, 1] for fractions, or a row's shared range); None: fitted to
    /// the data.
    pub y_range: Option<(f64, f64)>,
    /// Logarithmic x axis (positive values only; onset frequencies).
    pub log_x: bool,
    /// Fixed x range; None: fitted to the data.
    pub x_range: Option<(f64, f64)>,
    /// Named x ticks `(x, label)` replacing the automatic ones (e.g. percentiles).
    pub x_ticks: Vec<(f64, String)>,
    /// Markers on the lines, a distinct shape and dash pattern per series, so that lines
    /// lying on each other stay visible.
    pub markers: bool,
    /// Legend lines without a symbol (e.g. "observer: no certificate").
    pub notes: Vec<String>,
    /// Dashed vertical markers `(x, label)`, e.g. the first collision.
    pub vlines: Vec<(f64, String)>,
    /// Symmetric bands `|y| <= r(x)` drawn as thin dashed lines in a series' colour (e.g. a
    /// certified bound on that series).
    pub bands: Vec<Band>,
}

/// A band widens the y range only up to this many times the data's largest |y|; a wider one
/// is drawn clipped (its caller says so in a note).
pub const BAND_REACH: f64 = 3.0;

/// A band `-r(x) <= y <= r(x)` around series `series`, in its colour.
#[derive(Debug, Clone, Default)]
pub struct Band {
    /// Index of the series whose colour it takes.
    pub series: usize,
    /// Points `(x, r)` with r >= 0.
    pub radius: Vec<(f64, f64)>,
}

impl Band {
    /// Largest radius of the band.
    pub fn max_radius(&self) -> f64 {
        self.radius.iter().fold(0.0, |a, &(_, r)| a.max(r))
    }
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

/// The bold title centred over the plot area of the panel at (`ox`, `oy`).
fn title(out: &mut String, ox: f64, oy: f64, text: &str) {
    let _ = writeln!(
        out,
        r##"<text x="{:.1}" y="{:.1}" font-size="15" text-anchor="middle" font-weight="bold">{}</text>"##,
        ox + ML + PW / 2.0,
        oy + 22.0,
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

/// A value as drawn on an axis (log10 on a logarithmic one; non-positive values are not
/// drawn there).
fn axis_value(log: bool, v: f64) -> f64 {
    if !log {
        v
    } else if v > 0.0 {
        v.log10()
    } else {
        f64::NAN
    }
}

/// The y value as drawn.
fn ty(p: &Panel, y: f64) -> f64 {
    axis_value(p.log_y, y)
}

/// The x value as drawn.
fn tx(p: &Panel, x: f64) -> f64 {
    axis_value(p.log_x, x)
}

/// The data's extent as drawn: (x0, x1, y0, y1), None without a finite point.
fn data_extent(p: &Panel) -> Option<(f64, f64, f64, f64)> {
    let mut e = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for s in &p.series {
        for &(x, y) in &s.points {
            let (x, y) = (tx(p, x), ty(p, y));
            if x.is_finite() && y.is_finite() {
                e = (e.0.min(x), e.1.max(x), e.2.min(y), e.3.max(y));
            }
        }
    }
    e.0.is_finite().then_some(e)
}

/// A fixed range as drawn, when it is usable.
fn fixed_range(log: bool, r: Option<(f64, f64)>) -> Option<(f64, f64)> {
    let (lo, hi) = r?;
    let (lo, hi) = (axis_value(log, lo), axis_value(log, hi));
    (lo.is_finite() && hi.is_finite() && hi > lo).then_some((lo, hi))
}

fn bounds(p: &Panel) -> (f64, f64, f64, f64) {
    let (mut x0, mut x1, mut y0, mut y1) = data_extent(p).unwrap_or((0.0, 1.0, 0.0, 1.0));
    // Bands count only when they stay near the data (a far one is drawn clipped).
    let reach = y0.abs().max(y1.abs());
    for b in &p.bands {
        let r = b.max_radius();
        if !p.log_y && r.is_finite() && r <= BAND_REACH * reach {
            y0 = y0.min(-r);
            y1 = y1.max(r);
        }
    }
    // Reference lines are shown only when the data come near them.
    for (y, _) in &p.hlines {
        let y = ty(p, *y);
        if y.is_finite() && y >= y0 - 0.2 * (y1 - y0) && y <= y1 + 0.2 * (y1 - y0) {
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
    }
    if let Some((lo, hi)) = fixed_range(p.log_x, p.x_range) {
        (x0, x1) = (lo, hi);
    }
    if x1 <= x0 {
        x1 = x0 + 1.0;
    }
    if let Some((lo, hi)) = fixed_range(p.log_y, p.y_range) {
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

/// Panels whose own y span exceeds this many times the median span are clipped to the
/// others' shared range (one run that blows up must not flatten every other panel).
const OFF_SCALE: f64 = 10.0;

/// Gives every panel of `panels` one y range, that of them all together (data and reference
/// lines), so that a row of a grid compares at a glance. A panel whose data span more than
/// `OFF_SCALE` times the median span is drawn clipped to the others' range, with a legend
/// note giving its own.
pub fn share_y(panels: &mut [Panel]) {
    // `bounds` pads by 5 % each side: take the padding back off.
    let extents: Vec<(f64, f64)> = panels
        .iter()
        .map(|p| {
            let (_, _, y0, y1) = bounds(p);
            let pad = (y1 - y0) / 1.1 * 0.05;
            (y0 + pad, y1 - pad)
        })
        .collect();
    let mut spans: Vec<f64> = extents.iter().map(|(lo, hi)| hi - lo).collect();
    spans.sort_by(f64::total_cmp);
    let Some(&median) = spans.get(spans.len().saturating_sub(1) / 2) else {
        return;
    };
    let off_scale = |(lo, hi): (f64, f64)| hi - lo > OFF_SCALE * median;
    let (lo, hi) = extents
        .iter()
        .filter(|e| !off_scale(**e))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), e| {
            (a.min(e.0), b.max(e.1))
        });
    if !(lo.is_finite() && hi > lo) {
        return;
    }
    for (p, e) in panels.iter_mut().zip(&extents) {
        let back = |v: f64| if p.log_y { 10f64.powf(v) } else { v };
        if off_scale(*e) {
            let (a, b) = (back(e.0), back(e.1));
            let digits = if b - a >= 10.0 { 0 } else { 2 };
            p.notes
                .push(format!("off scale: y in [{a:.digits$}, {b:.digits$}]"));
        }
        p.y_range = Some((back(lo), back(hi)));
    }
}

/// Where data coordinates (as drawn) land in the plot area of the panel at (`ox`, `oy`).
#[derive(Debug, Clone, Copy)]
struct Frame {
    ox: f64,
    oy: f64,
    x0: f64,
    x1: f64,
    y0: f64,
    y1: f64,
}

impl Frame {
    /// Horizontal position of data x (as drawn).
    fn sx(&self, x: f64) -> f64 {
        self.ox + ML + (x - self.x0) / (self.x1 - self.x0) * PW
    }

    /// Vertical position of data y (as drawn, i.e. after `ty` on a log axis).
    fn sy(&self, y: f64) -> f64 {
        self.oy + MT + (1.0 - (y - self.y0) / (self.y1 - self.y0)) * PH
    }

    /// Top of the plot area.
    fn top(&self) -> f64 {
        self.oy + MT
    }

    /// Left edge of the legend column.
    fn legend_x(&self) -> f64 {
        self.ox + W - MR + 10.0
    }

    /// Baseline of legend entry `n` (one entry per 18 px from the top of the plot area).
    fn legend_y(&self, n: usize) -> f64 {
        self.oy + MT + 10.0 + 18.0 * n as f64
    }
}

/// One line-chart panel at (`ox`, `oy`): title, shading, axes, series and legend.
fn panel_svg(out: &mut String, p: &Panel, ox: f64, oy: f64, clip: usize) {
    let (x0, x1, y0, y1) = bounds(p);
    let f = Frame {
        ox,
        oy,
        x0,
        x1,
        y0,
        y1,
    };
    title(out, ox, oy, &p.title);
    shading(out, p, &f);
    let _ = writeln!(
        out,
        r##"<clipPath id="pl{clip}"><rect x="{0:.1}" y="{1:.1}" width="{PW}" height="{PH}"/></clipPath><rect x="{0:.1}" y="{1:.1}" width="{PW}" height="{PH}" fill="none" stroke="#333"/>"##,
        ox + ML,
        f.top()
    );
    panel_x_ticks(out, p, &f);
    panel_y_ticks(out, p, &f);
    reference_lines(out, p, &f);
    axis_labels(out, ox, oy, &p.x_label, &p.y_label);
    let _ = writeln!(out, r#"<g clip-path="url(#pl{clip})">"#);
    for b in &p.bands {
        band_paths(out, p, b, &f);
    }
    for (n, s) in p.series.iter().enumerate() {
        series_path(out, p, s, n, &f);
    }
    vertical_lines(out, p, &f);
    out.push_str("</g>\n");
    legend(out, p, &f);
}

/// The legend column: one entry per series (line, and marker when drawn), the shading,
/// then the notes.
fn legend(out: &mut String, p: &Panel, f: &Frame) {
    let lx = f.legend_x();
    let mut row = 0;
    for (n, s) in p.series.iter().enumerate() {
        let colour = COLOURS[n % COLOURS.len()];
        let ly = f.legend_y(row);
        let _ = writeln!(
            out,
            r##"<line x1="{lx:.1}" y1="{ly:.1}" x2="{:.1}" y2="{ly:.1}" stroke="{colour}" stroke-width="2"{}/><text x="{:.1}" y="{:.1}" font-size="12">{}</text>"##,
            lx + 20.0,
            dash_attr(p, n),
            lx + 25.0,
            ly + 4.0,
            escape(&s.label)
        );
        if p.markers {
            marker(out, n, lx + 10.0, ly, colour);
        }
        row += 1;
    }
    for s in p.shading.iter().filter(|s| !s.intervals.is_empty()) {
        let ly = f.legend_y(row);
        let _ = writeln!(
            out,
            r##"<rect x="{lx:.1}" y="{:.1}" width="20" height="10" fill="{}" fill-opacity="0.3"/><text x="{:.1}" y="{:.1}" font-size="12">{}</text>"##,
            ly - 5.0,
            s.colour,
            lx + 25.0,
            ly + 4.0,
            escape(&s.label)
        );
        row += 1;
    }
    for note in &p.notes {
        let _ = writeln!(
            out,
            r##"<text x="{lx:.1}" y="{:.1}" font-size="12" font-style="italic">{}</text>"##,
            f.legend_y(row) + 4.0,
            escape(note)
        );
        row += 1;
    }
}

/// The shaded x-intervals, each set in its colour, clipped to the x range.
fn shading(out: &mut String, p: &Panel, f: &Frame) {
    for s in &p.shading {
        for &(a, b) in &s.intervals {
            let a = tx(p, a).max(f.x0);
            let b = tx(p, b).min(f.x1);
            if b > a {
                let _ = writeln!(
                    out,
                    r##"<rect x="{:.1}" y="{:.1}" width="{:.1}" height="{PH}" fill="{}" fill-opacity="0.12"/>"##,
                    f.sx(a),
                    f.top(),
                    f.sx(b) - f.sx(a),
                    s.colour
                );
            }
        }
    }
}

/// Ticks of an axis spanning `[v0, v1]` as drawn: `(position, label)`. On a log axis one
/// per decade, with 2 and 5 between when the axis spans few decades.
fn ticks(log: bool, v0: f64, v1: f64) -> Vec<(f64, String)> {
    let mut out = Vec::new();
    if log {
        let few = v1 - v0 < 2.5;
        let mut d = v0.floor();
        while d <= v1 + 1e-9 {
            for m in [1.0, 2.0, 5.0] {
                let t = d + f64::log10(m);
                if (m == 1.0 || few) && t >= v0 - 1e-9 && t <= v1 + 1e-9 {
                    let v = 10f64.powf(t);
                    out.push((t, fmt_tick(v, v)));
                }
            }
            d += 1.0;
        }
        return out;
    }
    let step = tick_step(v1 - v0);
    let mut t = (v0 / step).ceil() * step;
    while t <= v1 + 1e-9 * step {
        out.push((t, fmt_tick(t, step)));
        t += step;
    }
    out
}

/// Horizontal grid lines with labels at the left.
fn panel_y_ticks(out: &mut String, p: &Panel, f: &Frame) {
    for (t, label) in ticks(p.log_y, f.y0, f.y1) {
        let _ = writeln!(
            out,
            r##"<line x1="{0:.1}" y1="{1:.1}" x2="{2:.1}" y2="{1:.1}" stroke="#ddd"/><text x="{3:.1}" y="{4:.1}" font-size="12" text-anchor="end">{5}</text>"##,
            f.ox + ML,
            f.sy(t),
            f.ox + ML + PW,
            f.ox + ML - 6.0,
            f.sy(t) + 4.0,
            label
        );
    }
}

/// Tick marks and labels along the bottom: the named ticks when given, else automatic ones
/// (with vertical grid lines on a log axis, where the spacing varies).
fn panel_x_ticks(out: &mut String, p: &Panel, f: &Frame) {
    let named: Vec<(f64, String)> = p
        .x_ticks
        .iter()
        .map(|(x, l)| (tx(p, *x), escape(l)))
        .filter(|(x, _)| x.is_finite() && *x >= f.x0 - 1e-9 && *x <= f.x1 + 1e-9)
        .collect();
    let grid = p.log_x || !named.is_empty();
    let list = if p.x_ticks.is_empty() {
        ticks(p.log_x, f.x0, f.x1)
    } else {
        named
    };
    let bottom = f.top() + PH;
    for (t, label) in list {
        if grid {
            let _ = writeln!(
                out,
                r##"<line x1="{0:.1}" y1="{1:.1}" x2="{0:.1}" y2="{2:.1}" stroke="#ddd"/>"##,
                f.sx(t),
                f.top(),
                bottom
            );
        }
        x_tick(out, f.sx(t), bottom, &label);
    }
}

/// One tick mark and its label under the plot area's bottom edge `bottom`.
fn x_tick(out: &mut String, x: f64, bottom: f64, label: &str) {
    let _ = writeln!(
        out,
        r##"<line x1="{0:.1}" y1="{1:.1}" x2="{0:.1}" y2="{2:.1}" stroke="#333"/><text x="{0:.1}" y="{3:.1}" font-size="12" text-anchor="middle">{4}</text>"##,
        x,
        bottom,
        bottom + 5.0,
        bottom + 19.0,
        label
    );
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

/// The dashed vertical markers inside the x range, labelled at the top.
fn vertical_lines(out: &mut String, p: &Panel, f: &Frame) {
    for (x, label) in &p.vlines {
        let x = tx(p, *x);
        if x.is_finite() && x >= f.x0 && x <= f.x1 {
            let _ = writeln!(
                out,
                r##"<line x1="{0:.1}" y1="{1:.1}" x2="{0:.1}" y2="{2:.1}" stroke="#c00" stroke-width="1.5" stroke-dasharray="4,3"/><text x="{3:.1}" y="{4:.1}" font-size="11" fill="#c00">{5}</text>"##,
                f.sx(x),
                f.top(),
                f.top() + PH,
                f.sx(x) + 3.0,
                f.top() + 12.0,
                escape(label)
            );
        }
    }
}

/// A band's two edges `+r(x)` and `-r(x)`, thin and dashed in its series' colour.
fn band_paths(out: &mut String, p: &Panel, b: &Band, f: &Frame) {
    let colour = COLOURS[b.series % COLOURS.len()];
    let stride = (b.radius.len() / (2 * PW as usize)).max(1);
    for sign in [1.0, -1.0] {
        let mut d = String::new();
        let mut first = true;
        for (idx, &(x, r)) in b.radius.iter().enumerate() {
            let (x, y) = (tx(p, x), ty(p, sign * r));
            if !(x.is_finite() && y.is_finite()) {
                first = true;
                continue;
            }
            if idx % stride != 0 && idx + 1 != b.radius.len() {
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
            r##"<path d="{d}" fill="none" stroke="{colour}" stroke-width="1" stroke-dasharray="5,3" opacity="0.8"/>"##
        );
    }
}

/// Dash patterns of series with markers (solid first).
const DASHES: [&str; 4] = ["", "7,3", "2,2", "9,3,2,3"];

/// The stroke-dasharray attribute of series `n`, empty for a solid line.
fn dash_attr(p: &Panel, n: usize) -> String {
    let d = if p.markers {
        DASHES[n % DASHES.len()]
    } else {
        ""
    };
    if d.is_empty() {
        String::new()
    } else {
        format!(r#" stroke-dasharray="{d}""#)
    }
}

/// Marker shape `n` (circle, square, triangle, diamond, cross, plus, repeating) at (x, y).
fn marker(out: &mut String, n: usize, x: f64, y: f64, colour: &str) {
    let r = 3.5;
    let _ = match n % 6 {
        0 => writeln!(
            out,
            r##"<circle cx="{x:.1}" cy="{y:.1}" r="{r}" fill="{colour}"/>"##
        ),
        1 => writeln!(
            out,
            r##"<rect x="{:.1}" y="{:.1}" width="{}" height="{}" fill="{colour}"/>"##,
            x - r,
            y - r,
            2.0 * r,
            2.0 * r
        ),
        2 => writeln!(
            out,
            r##"<path d="M{x:.1},{:.1} L{:.1},{:.1} L{:.1},{:.1} Z" fill="{colour}"/>"##,
            y - r - 1.0,
            x - r - 0.5,
            y + r,
            x + r + 0.5,
            y + r
        ),
        3 => writeln!(
            out,
            r##"<path d="M{x:.1},{:.1} L{:.1},{y:.1} L{x:.1},{:.1} L{:.1},{y:.1} Z" fill="none" stroke="{colour}" stroke-width="1.5"/>"##,
            y - r - 1.0,
            x + r + 1.0,
            y + r + 1.0,
            x - r - 1.0
        ),
        4 => writeln!(
            out,
            r##"<path d="M{:.1},{:.1} L{:.1},{:.1} M{:.1},{:.1} L{:.1},{:.1}" stroke="{colour}" stroke-width="1.8"/>"##,
            x - r,
            y - r,
            x + r,
            y + r,
            x - r,
            y + r,
            x + r,
            y - r
        ),
        _ => writeln!(
            out,
            r##"<path d="M{:.1},{y:.1} L{:.1},{y:.1} M{x:.1},{:.1} L{x:.1},{:.1}" stroke="{colour}" stroke-width="1.8"/>"##,
            x - r - 1.0,
            x + r + 1.0,
            y - r - 1.0,
            y + r + 1.0
        ),
    };
}

/// Markers per series across the plot width.
const MARKERS_PER_SERIES: usize = 24;

/// Series `n` as a path; a non-finite point breaks the line. With markers, about
/// `MARKERS_PER_SERIES` of them evenly spaced along x, staggered per series so that
/// coinciding lines show every series' shape.
fn series_path(out: &mut String, p: &Panel, s: &Series, n: usize, f: &Frame) {
    let colour = COLOURS[n % COLOURS.len()];
    let mut d = String::with_capacity(s.points.len() * 14);
    // Thin dense series to about two points per pixel column: same picture, small file.
    let stride = (s.points.len() / (2 * PW as usize)).max(1);
    let mut first = true;
    let spacing = PW / MARKERS_PER_SERIES as f64;
    let mut next_marker = f.sx(f.x0) + spacing * ((n % 4) as f64 + 0.5) / 4.0;
    let mut marks = Vec::new();
    for (idx, &(x, y)) in s.points.iter().enumerate() {
        let (x, y) = (tx(p, x), ty(p, y));
        if !(x.is_finite() && y.is_finite() && x >= f.x0 - 1e-9 && x <= f.x1 + 1e-9) {
            first = true;
            continue;
        }
        let (px, py) = (f.sx(x), f.sy(y));
        if p.markers && px >= next_marker {
            marks.push((px, py));
            next_marker = px + spacing;
        }
        if idx % stride != 0 && idx + 1 != s.points.len() {
            continue;
        }
        let _ = write!(d, "{}{px:.1},{py:.1} ", if first { "M" } else { "L" });
        first = false;
    }
    let _ = writeln!(
        out,
        r##"<path d="{d}" fill="none" stroke="{colour}" stroke-width="1.6"{}/>"##,
        dash_attr(p, n)
    );
    for (x, y) in marks {
        marker(out, n, x, y, colour);
    }
}

/// The x label under a panel at (`ox`, `oy`) and the rotated y label beside it.
fn axis_labels(out: &mut String, ox: f64, oy: f64, x_label: &str, y_label: &str) {
    let _ = writeln!(
        out,
        r##"<text x="{:.1}" y="{:.1}" font-size="13" text-anchor="middle">{}</text>"##,
        ox + ML + PW / 2.0,
        oy + H - 12.0,
        escape(x_label)
    );
    let _ = writeln!(
        out,
        r##"<text x="{0:.1}" y="{1:.1}" font-size="13" text-anchor="middle" transform="rotate(-90 {0:.1} {1:.1})">{2}</text>"##,
        ox + 18.0,
        oy + MT + PH / 2.0,
        escape(y_label)
    );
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

/// The opening `<svg>` element of a `w` x `h` document on a white background.
fn svg_open(out: &mut String, w: f64, h: f64) {
    let _ = writeln!(
        out,
        r##"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="sans-serif"><rect width="100%" height="100%" fill="white"/>"##
    );
}

/// Renders panels side by side as one SVG document.
pub fn render(panels: &[Panel]) -> String {
    render_grid(panels, panels.len().max(1))
}

/// Renders panels as one SVG document, `columns` per row, row by row (give a row a shared
/// y axis with [`share_y`]).
pub fn render_grid(panels: &[Panel], columns: usize) -> String {
    let cols = columns.clamp(1, panels.len().max(1));
    let rows = panels.len().div_ceil(cols).max(1);
    let mut out = String::new();
    svg_open(&mut out, W * cols as f64, H * rows as f64);
    for (n, p) in panels.iter().enumerate() {
        panel_svg(&mut out, p, W * (n % cols) as f64, H * (n / cols) as f64, n);
    }
    out.push_str("</svg>\n");
    out
}

/// An outcome that heatmap cells count, with its colour in the cells and the legend.
#[derive(Debug, Clone, Default)]
pub struct Category {
    /// Legend label.
    pub label: String,
    /// Fill colour (`#rrggbb`).
    pub colour: String,
}

/// A shaded polygon over a heatmap's cells (e.g. a certified-safe region), with its legend
/// entry; clipped to the plot area.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Region {
    /// Legend label.
    pub label: String,
    /// Outline and (translucent) fill colour (`#rrggbb`).
    pub colour: String,
    /// Corners (x, y), in order.
    pub points: Vec<(f64, f64)>,
}

/// A heatmap panel: cells over x and y bins, each split left to right into the shares of
/// the runs it holds per category (empty cells left white), with lines drawn on top (e.g. a
/// certified boundary).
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
    /// `cells[yi * nx + xi]`: runs per category, in the order of `categories`.
    pub cells: Vec<Vec<usize>>,
    /// What the cells count (legend).
    pub categories: Vec<Category>,
    /// Lines over the cells.
    pub lines: Vec<Series>,
    /// Shaded regions over the cells, under the lines.
    pub regions: Vec<Region>,
}

/// The span of a list of bin edges, (0, 1) when there is none.
fn edge_span(edges: &[f64]) -> (f64, f64) {
    match (edges.first(), edges.last()) {
        (Some(&a), Some(&b)) if b > a => (a, b),
        _ => (0.0, 1.0),
    }
}

/// One heatmap panel at (`ox`, `oy`); `clip` keeps its clip-path id unique in the document.
fn heatmap_svg(out: &mut String, h: &Heatmap, ox: f64, oy: f64, clip: usize) {
    let (x0, x1) = edge_span(&h.x_edges);
    let (y0, y1) = edge_span(&h.y_edges);
    let f = Frame {
        ox,
        oy,
        x0,
        x1,
        y0,
        y1,
    };
    title(out, ox, oy, &h.title);
    heatmap_cells(out, h, &f);
    let _ = writeln!(
        out,
        r##"<clipPath id="hm{clip}"><rect x="{0:.1}" y="{1:.1}" width="{PW}" height="{PH}"/></clipPath><rect x="{0:.1}" y="{1:.1}" width="{PW}" height="{PH}" fill="none" stroke="#333"/>"##,
        ox + ML,
        f.top()
    );
    for (t, label) in ticks(false, x0, x1) {
        x_tick(out, f.sx(t), f.top() + PH, &label);
    }
    heatmap_y_ticks(out, &f);
    axis_labels(out, ox, oy, &h.x_label, &h.y_label);
    heatmap_regions(out, h, &f, clip);
    heatmap_lines(out, h, &f, clip);
    category_legend(out, h, &f);
}

/// Per non-empty cell one rectangle per category present, widths in proportion to its
/// runs, the counts as a tooltip.
fn heatmap_cells(out: &mut String, h: &Heatmap, f: &Frame) {
    let nx = h.x_edges.len().saturating_sub(1);
    let ny = h.y_edges.len().saturating_sub(1);
    for yi in 0..ny {
        for xi in 0..nx {
            let Some(counts) = h.cells.get(yi * nx + xi) else {
                continue;
            };
            let total: usize = counts.iter().sum();
            if total == 0 {
                continue;
            }
            let (a, b) = (f.sx(h.x_edges[xi]), f.sx(h.x_edges[xi + 1]));
            let (c, d) = (f.sy(h.y_edges[yi + 1]), f.sy(h.y_edges[yi]));
            let tip: Vec<String> = counts
                .iter()
                .zip(&h.categories)
                .filter(|(&k, _)| k > 0)
                .map(|(k, cat)| format!("{k} {}", cat.label))
                .collect();
            let mut x = a;
            for (&k, cat) in counts.iter().zip(&h.categories) {
                let w = (b - a) * k as f64 / total as f64;
                if k > 0 {
                    let _ = writeln!(
                        out,
                        r##"<rect x="{x:.1}" y="{c:.1}" width="{:.1}" height="{:.1}" fill="{}"><title>{}</title></rect>"##,
                        w.max(0.5),
                        (d - c).max(0.5),
                        cat.colour,
                        escape(&tip.join(", "))
                    );
                }
                x += w;
            }
        }
    }
}

/// Tick marks and labels along the left edge (no grid lines over the cells).
fn heatmap_y_ticks(out: &mut String, f: &Frame) {
    for (t, label) in ticks(false, f.y0, f.y1) {
        let _ = writeln!(
            out,
            r##"<line x1="{0:.1}" y1="{1:.1}" x2="{2:.1}" y2="{1:.1}" stroke="#333"/><text x="{3:.1}" y="{4:.1}" font-size="12" text-anchor="end">{5}</text>"##,
            f.ox + ML - 5.0,
            f.sy(t),
            f.ox + ML,
            f.ox + ML - 7.0,
            f.sy(t) + 4.0,
            label
        );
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
        let ly = f.legend_y(n);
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

/// The regions, translucent with a dashed outline in their colour, clipped to the plot area;
/// their legend entries follow the lines'.
fn heatmap_regions(out: &mut String, h: &Heatmap, f: &Frame, clip: usize) {
    let lx = f.legend_x();
    for (n, r) in h.regions.iter().enumerate() {
        let d: Vec<String> = r
            .points
            .iter()
            .filter(|p| p.0.is_finite() && p.1.is_finite())
            .map(|&(x, y)| format!("{:.1},{:.1}", f.sx(x), f.sy(y)))
            .collect();
        let colour = escape(&r.colour);
        if !d.is_empty() {
            let _ = writeln!(
                out,
                r##"<polygon points="{}" fill="{colour}" fill-opacity="0.18" stroke="{colour}" stroke-width="3" stroke-dasharray="2 3" clip-path="url(#hm{clip})"><title>{}</title></polygon>"##,
                d.join(" "),
                escape(&r.label)
            );
        }
        let ly = f.legend_y(h.lines.len() + n);
        let _ = writeln!(
            out,
            r##"<rect x="{lx:.1}" y="{:.1}" width="20" height="12" fill="{colour}" fill-opacity="0.18" stroke="{colour}" stroke-width="2" stroke-dasharray="2 3"/><text x="{:.1}" y="{:.1}" font-size="11">{}</text>"##,
            ly - 6.0,
            lx + 25.0,
            ly + 4.0,
            escape(&r.label)
        );
    }
}

/// The categories' swatches under the line and region legends, and what a white cell means.
fn category_legend(out: &mut String, h: &Heatmap, f: &Frame) {
    let lx = f.legend_x();
    let above = h.lines.len() + h.regions.len();
    let below = f.legend_y(above + h.categories.len()) + 10.0;
    let _ = writeln!(
        out,
        r##"<rect x="{lx:.1}" y="{:.1}" width="16" height="12" fill="white" stroke="#999"/><text x="{:.1}" y="{below:.1}" font-size="12">no runs</text>"##,
        below - 10.0,
        lx + 22.0
    );
    for (n, cat) in h.categories.iter().enumerate() {
        let ly = f.legend_y(above + n) + 6.0;
        let _ = writeln!(
            out,
            r##"<rect x="{lx:.1}" y="{:.1}" width="16" height="12" fill="{}"/><text x="{:.1}" y="{:.1}" font-size="12">{}</text>"##,
            ly - 6.0,
            cat.colour,
            lx + 22.0,
            ly + 4.0,
            escape(&cat.label)
        );
    }
}

/// Renders heatmap panels as one SVG document in a near-square grid (4 panels: 2 x 2).
pub fn render_heatmaps(maps: &[Heatmap]) -> String {
    let cols = (maps.len() as f64).sqrt().ceil().max(1.0) as usize;
    let rows = maps.len().div_ceil(cols).max(1);
    let mut out = String::new();
    svg_open(&mut out, W * cols as f64, H * rows as f64);
    for (n, m) in maps.iter().enumerate() {
        heatmap_svg(&mut out, m, W * (n % cols) as f64, H * (n / cols) as f64, n);
    }
    out.push_str("</svg>\n");
    out
}
