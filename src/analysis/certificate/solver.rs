//! The one interface the search solves through, and the choice of solver for a reduced system.

use super::cascade::Cascade;
use super::config::CertificateConfig;
use super::joint::BlockLmi;
use super::lyapunov::LyapunovCertificates;
use super::types::Certificate;
use super::CertificateError;
use crate::analysis::modes::Reduced;

/// One way of finding `(Ps, Pa)` at given rates; whatever it returns has passed
/// [`super::verify::verify`].
pub trait CertificateSolver {
    /// Name for reports: "joint", "cascade" or "lyapunov".
    fn name(&self) -> &'static str;

    /// How far (1/s) above what `Pa = I` needs the search looks for ga: a P shared with the
    /// normal mode (mu near 1) may need more, which only cheap solvers can afford.
    fn ga_headroom(&self) -> f64;

    /// One verified solve at (gs, ga, mu) (mu = 1: one P for both modes).
    fn solve(&self, gamma_s: f64, gamma_a: f64, mu: f64) -> Result<Certificate, CertificateError>;
}

/// A single P block larger than this is not posed as an LMI in the search (one interior-point
/// iteration at n = 36 takes tens of seconds): the Lyapunov candidates are used instead.
pub const MAX_DENSE_LMI_BLOCK: usize = 16;

/// The cascade when `cfg.cascade` is set and the modes are block lower triangular, else the
/// Lyapunov candidates for a block too large for an LMI, else the joint LMI.
pub fn choose_solver(reduced: &Reduced, cfg: &CertificateConfig) -> Box<dyn CertificateSolver> {
    match cfg.cascade.then(|| Cascade::new(reduced, cfg)).flatten() {
        Some(c) => Box::new(c),
        None if reduced.blocks.iter().any(|&b| b > MAX_DENSE_LMI_BLOCK) => {
            Box::new(LyapunovCertificates::new(reduced, cfg))
        }
        None => Box::new(BlockLmi::new(reduced, cfg)),
    }
}
