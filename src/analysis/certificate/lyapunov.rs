//! Lyapunov-equation certificates: a cheap, SDP-free candidate for reduced systems that do
//! not split by vehicle (bidirectional topologies), where the block-diagonal LMI is one dense
//! P and a single interior-point iteration takes tens of seconds at n = 36.
//!
//! For posed rates, `Ps` solves `Ms' Ps Ms = cs (Ps - I)` and `Pa` solves
//! `Ma' Pa Ma = ca (Pa - I)` (`cs = e^{-(gs + slack) T}`, `ca = e^{(ga - slack) T}`; each needs
//! `rho(M)^2 < c`), i.e. the decay inequalities with a margin of `c I`; mu = 1 uses `Ps` for
//! both modes. The coupling and everything else is left to [`super::verify::verify`]:
//! these are candidates, kept only when they pass. Less tight than an LMI (P is not optimised),
//! but milliseconds instead of minutes.

use nalgebra::DMatrix;

use super::config::CertificateConfig;
use super::error::CertificateError;
use super::solver::CertificateSolver;
use super::types::Certificate;
use crate::analysis::modes::Reduced;
use crate::core::Strategy;
use crate::linalg::discrete_lyapunov;

/// Lyapunov-equation candidates for one reduced system.
pub struct LyapunovCertificates {
    strategy: Strategy,
    control_dt: f64,
    normal: DMatrix<f64>,
    attacked: DMatrix<f64>,
    rate_slack: f64,
}

impl LyapunovCertificates {
    /// Candidates for `reduced` with the search's rate slack.
    pub fn new(reduced: &Reduced, cfg: &CertificateConfig) -> Self {
        Self {
            strategy: reduced.strategy,
            control_dt: reduced.control_dt,
            normal: reduced.normal.clone(),
            attacked: reduced.attacked.clone(),
            rate_slack: cfg.rate_slack,
        }
    }

    /// The candidate at (gs, ga, mu), verified.
    pub fn solve(
        &self,
        gamma_s: f64,
        gamma_a: f64,
        mu: f64,
    ) -> Result<Certificate, CertificateError> {
        let t = self.control_dt;
        let unstable = |what: &str| {
            CertificateError::NotVerified(format!(
                "{what}: the scaled mode is not Schur stable at these rates (no Lyapunov solution)"
            ))
        };
        let ps = discrete_lyapunov(&self.normal, (-(gamma_s + self.rate_slack) * t).exp())
            .ok_or_else(|| unstable("normal mode"))?;
        let pa = if mu == 1.0 {
            ps.clone()
        } else {
            discrete_lyapunov(&self.attacked, ((gamma_a - self.rate_slack) * t).exp())
                .ok_or_else(|| unstable("attacked mode"))?
        };
        let certify = |mu: f64, ps: DMatrix<f64>, pa: DMatrix<f64>| {
            Certificate::verified(
                self.strategy,
                t,
                (&self.normal, &self.attacked),
                (ps, pa),
                (gamma_s, gamma_a, mu),
                Vec::new(),
            )
        };
        let c = certify(mu, ps.clone(), pa.clone())?;
        if c.single_p {
            return Ok(c);
        }
        // Nothing optimised the coupling: report what these P need (rounded up to four
        // significant digits) rather than the grid's mu, which only bounds it.
        let v = &c.verification;
        let tight = round_up(v.mu_needed * (1.0 + v.allowance) * (1.0 + 1e-9));
        if tight < mu {
            if let Ok(t) = certify(tight, ps, pa) {
                return Ok(t);
            }
        }
        Ok(c)
    }
}

impl CertificateSolver for LyapunovCertificates {
    fn name(&self) -> &'static str {
        "lyapunov"
    }

    fn ga_headroom(&self) -> f64 {
        // Milliseconds per solve, as the cascade.
        32.0
    }

    fn solve(&self, gamma_s: f64, gamma_a: f64, mu: f64) -> Result<Certificate, CertificateError> {
        LyapunovCertificates::solve(self, gamma_s, gamma_a, mu)
    }
}

/// x rounded up to four significant digits (printed short: the nearest double to the
/// decimal; the caller re-verifies with it).
fn round_up(x: f64) -> f64 {
    let unit = 10f64.powi(x.abs().log10().floor() as i32 - 3);
    let up = (x / unit).ceil() * unit;
    format!("{up:.3e}").parse().unwrap_or(up)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_up_keeps_four_digits_and_never_rounds_down() {
        assert_eq!(round_up(1.0), 1.0);
        assert_eq!(round_up(986.01), 986.1);
        assert!(round_up(1.234_51) >= 1.234_51 && round_up(1.234_51) <= 1.2351);
    }
}
