//! The one interface the search solves through (the choice of solver is the search's).

use super::error::CertificateError;
use super::types::Certificate;

/// One way of finding `(Ps, Pa)` at given rates; whatever it returns has passed
/// [`super::verify::verify`].
pub trait CertificateSolver {
    /// Name for reports: "joint", "cascade", "modal" or "lyapunov".
    fn name(&self) -> &'static str;

    /// How far (1/s) above what `Pa = I` needs the search looks for ga: a P shared with the
    /// normal mode (mu near 1) may need more, which only cheap solvers can afford.
    fn ga_headroom(&self) -> f64;

    /// One verified solve at (gs, ga, mu) (mu = 1: one P for both modes).
    fn solve(&self, gamma_s: f64, gamma_a: f64, mu: f64) -> Result<Certificate, CertificateError>;
}
