//! `compare.svg` of `platoon sim --compare`: a grid with one column per strategy and one row
//! per quantity (spacing errors, velocities), every row on one shared y axis so that the
//! strategies compare at a glance.

use super::plot::{self, Panel};

/// One strategy's column: its spacing-error and velocity panels
/// ([`super::trajectory_panels`]).
#[derive(Debug, Clone)]
pub struct CompareColumn {
    /// Spacing errors e_i over time.
    pub spacing: Panel,
    /// Velocities over time.
    pub velocity: Panel,
}

/// The grid as one SVG document: row 1 the spacing errors, row 2 the velocities, a column
/// per strategy in the order given.
pub fn render(columns: &[CompareColumn]) -> String {
    let mut spacing: Vec<Panel> = columns.iter().map(|c| c.spacing.clone()).collect();
    let mut velocity: Vec<Panel> = columns.iter().map(|c| c.velocity.clone()).collect();
    plot::share_y(&mut spacing);
    plot::share_y(&mut velocity);
    spacing.extend(velocity);
    plot::render_grid(&spacing, columns.len().max(1))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::output::plot::Series;

    fn panel(title: &str, ys: &[f64]) -> Panel {
        Panel {
            title: title.into(),
            series: vec![Series {
                label: "e1".into(),
                points: ys.iter().enumerate().map(|(i, &y)| (i as f64, y)).collect(),
            }],
            ..Panel::default()
        }
    }

    #[test]
    fn rows_share_their_y_axis_and_a_blow_up_is_clipped() {
        let columns: Vec<CompareColumn> = [[0.0, 2.0], [-1.0, 1.0], [0.0, 5000.0]]
            .iter()
            .map(|ys| CompareColumn {
                spacing: panel("s", ys),
                velocity: panel("v", &[15.0, 16.0]),
            })
            .collect();
        let mut row: Vec<Panel> = columns.iter().map(|c| c.spacing.clone()).collect();
        plot::share_y(&mut row);
        assert!(
            row.iter().all(|p| p.y_range == Some((-1.0, 2.0))),
            "{row:?}"
        );
        assert!(row[2].notes[0].starts_with("off scale"));
        assert!(row[0].notes.is_empty());
        let svg = render(&columns);
        assert!(
            svg.starts_with(r#"<svg xmlns="http://www.w3.org/2000/svg" width="1920" height="800""#)
        );
    }
}
