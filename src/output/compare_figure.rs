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
