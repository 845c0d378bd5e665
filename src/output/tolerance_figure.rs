//! `tolerance.svg` of `platoon analyze`: each certified strategy's boundary f_max(F) (the
//! union of its verified certificates' regions, and its best single certificate's where that
//! is smaller) over a
//! logarithmic onset-frequency axis (the attacks of interest sit at F << 1/s, where a
//! linear axis squeezes them against its edge), the scenario's own attack marked, and the
//! strategies without a certificate named in the legend; above each boundary, the band a
//! diverging periodic pattern proves not tolerated.

use super::plot::{self, Panel, Series};

/// What the figure shows.
#[derive(Debug, Clone, Default)]
pub struct ToleranceFigure {
    /// Scenario name (title).
    pub scenario: String,
    /// Per certified strategy: legend label and its boundary `(F, f_max)` (the union).
    pub boundaries: Vec<(String, Vec<(f64, f64)>)>,
    /// Per strategy: legend label and the smallest fraction `(F, f)` at which a periodic
    /// pattern provably diverges; the band from it up to f = 1 is proven not tolerated.
    pub not_tolerated: Vec<(String, Vec<(f64, f64)>)>,
    /// Best single certificates' boundaries, drawn after the unions (a strategy whose best
    /// single certificate is the whole union need not be listed).
    pub best_single: Vec<(String, Vec<(f64, f64)>)>,
    /// Strategies the analysis could not certify.
    pub uncertified: Vec<String>,
    /// The scenario's realised attack `(F, f)`.
    pub attack: (f64, f64),
}

/// Half the width of the scenario's cross, as a factor on F (log axis) and in f.
const CROSS: (f64, f64) = (1.25, 0.03);

/// The figure as one panel.
pub fn panel(fig: &ToleranceFigure) -> Panel {
    let mut series: Vec<Series> = fig
        .boundaries
        .iter()
        .chain(&fig.best_single)
        .map(|(label, points)| Series {
            label: label.clone(),
            points: points.clone(),
        })
        .collect();
    // The proven-not-tolerated band: its lower edge, hatched up to f = 1 by vertical strokes
    // at every fourth frequency (the plot has lines, not fills).
    for (label, points) in &fig.not_tolerated {
        let mut band = points.clone();
        for (i, &(x, y)) in points.iter().enumerate() {
            if i % 4 == 0 {
                band.extend([(f64::NAN, f64::NAN), (x, y), (x, 1.0)]);
            }
        }
        series.push(Series {
            label: format!("{label} (proven not tolerated)"),
            points: band,
        });
    }
    let (x, y) = fig.attack;
    let mut notes: Vec<String> = fig
        .uncertified
        .iter()
        .map(|s| format!("{s}: no certificate"))
        .collect();
    if x > 0.0 {
        series.push(Series {
            label: format!("scenario ({x:.3}, {y:.2})"),
            points: vec![
                (x / CROSS.0, y),
                (x * CROSS.0, y),
                (f64::NAN, f64::NAN),
                (x, y - CROSS.1),
                (x, y + CROSS.1),
            ],
        });
    } else {
        // No onset: F = 0 has no place on a log axis.
        notes.push(format!("scenario: F = 0, f = {y:.2}"));
    }
    // The axis spans the boundaries' frequencies and the scenario's.
    let xs = fig
        .boundaries
        .iter()
        .flat_map(|(_, p)| p.iter().map(|q| q.0))
        .chain([x / CROSS.0, x * CROSS.0])
        .filter(|v| *v > 0.0 && v.is_finite());
    let x_range = xs.fold(None, |r: Option<(f64, f64)>, v| {
        Some(r.map_or((v, v), |(lo, hi)| (lo.min(v), hi.max(v))))
    });
    Panel {
        title: format!("{}: certified DoS tolerance", fig.scenario),
        x_label: "onset frequency F (1/s, log scale)".into(),
        y_label: "attack fraction f (admissible below the line)".into(),
        series,
        y_range: Some((0.0, 1.0)),
        log_x: true,
        x_range,
        notes,
        ..Panel::default()
    }
}

/// The figure as one SVG document.
pub fn render(fig: &ToleranceFigure) -> String {
    plot::render(&[panel(fig)])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uncertified_strategies_are_named_and_the_axis_is_logarithmic() {
        let fig = ToleranceFigure {
            scenario: "case".into(),
            boundaries: vec![("observer (mu 1)".into(), vec![(0.01, 0.9), (1.0, 0.8)])],
            best_single: vec![("observer best single".into(), vec![(0.01, 0.5), (1.0, 0.4)])],
            not_tolerated: vec![("zero diverges above".into(), vec![(0.01, 0.95), (1.0, 0.9)])],
            uncertified: vec!["hold".into()],
            attack: (0.03, 0.6),
        };
        let p = panel(&fig);
        assert!(p.log_x);
        assert_eq!(p.notes, vec!["hold: no certificate".to_string()]);
        let svg = render(&fig);
        assert!(svg.contains(">hold: no certificate<") && svg.contains(">0.01<"));
        assert!(svg.contains("observer best single"));
        assert!(svg.contains("zero diverges above (proven not tolerated)"));
        // No attack onset: said in the legend instead of a cross at F = 0.
        let still = panel(&ToleranceFigure {
            attack: (0.0, 0.0),
            ..fig
        });
        assert!(still.notes.iter().any(|n| n.starts_with("scenario: F = 0")));
    }
}
