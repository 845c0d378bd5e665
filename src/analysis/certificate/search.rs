//! The certificate search: a grid of (gs, mu), for each a feasible upper end of ga and a
//! bisection on ga below it, every solve verified, stopped by a solve budget (never by the
//! clock, so that the same input gives the same certificates on any machine).

use std::time::Instant;

use nalgebra::SymmetricEigen;

use super::cascade::Cascade;
use super::config::CertificateConfig;
use super::error::CertificateError;
use super::joint::BlockLmi;
use super::lyapunov::LyapunovCertificates;
use super::modal::Modal;
use super::solver::CertificateSolver;
use super::types::{Certificate, SearchAttempt, SearchReport};
use super::verify::spectral_radius;
use crate::analysis::modes::Reduced;
use crate::lmi::{LmiError, Status};

/// A single P block larger than this is not posed as an LMI in the search (one interior-point
/// iteration at n = 36 takes tens of seconds): the Lyapunov candidates are used instead.
pub const MAX_DENSE_LMI_BLOCK: usize = 16;

/// The cascade when `cfg.cascade` is set and the modes are block lower triangular, else the
/// modal split of a symmetric topology, else the Lyapunov candidates for a block too large
/// for an LMI, else the joint LMI.
pub fn choose_solver(reduced: &Reduced, cfg: &CertificateConfig) -> Box<dyn CertificateSolver> {
    if let Some(c) = cfg.cascade.then(|| Cascade::new(reduced, cfg)).flatten() {
        return Box::new(c);
    }
    match Modal::new(reduced, cfg) {
        Some(m) => Box::new(m),
        None if reduced.blocks.iter().any(|&b| b > MAX_DENSE_LMI_BLOCK) => {
            Box::new(LyapunovCertificates::new(reduced, cfg))
        }
        None => Box::new(BlockLmi::new(reduced, cfg)),
    }
}

/// Status text of a failed attempt.
pub(super) fn outcome(e: &CertificateError) -> String {
    match solver_status(e) {
        Some(status) => status.to_string(),
        None => e.to_string(),
    }
}

/// Status of an LMI error, if it came from a solve.
pub fn solver_status(e: &CertificateError) -> Option<Status> {
    match e {
        CertificateError::Lmi(LmiError::Infeasible { status, .. })
        | CertificateError::Lmi(LmiError::SolverFailed { status, .. })
        | CertificateError::Lmi(LmiError::Unbounded { status, .. }) => Some(*status),
        _ => None,
    }
}

/// Index of the certificate with the largest summed f_max over `frequencies`; on ties the
/// earlier one (the cheaper structure, tried first).
pub(super) fn widest(certificates: &[Certificate], frequencies: &[f64]) -> usize {
    let score = |c: &Certificate| -> f64 { frequencies.iter().map(|&f| c.f_max(f)).sum() };
    let mut best = 0;
    for (i, c) in certificates.iter().enumerate() {
        if score(c) > score(&certificates[best]) {
            best = i;
        }
    }
    best
}

/// One search in progress: the solver, the budget and the record.
struct Search<'a> {
    solver: Box<dyn CertificateSolver>,
    cfg: &'a CertificateConfig,
    report: SearchReport,
    last_status: String,
}

impl Search<'_> {
    /// One solve at (gs, ga, mu), recorded; None when the solve budget is spent.
    fn try_at(&mut self, gs: f64, ga: f64, mu: f64) -> Option<Option<Certificate>> {
        if self.report.solves >= self.cfg.max_solves {
            self.report.budget_exhausted = true;
            return None;
        }
        let t0 = Instant::now();
        self.report.solves += 1;
        let result = self.solver.solve(gs, ga, mu);
        let solve_ms = t0.elapsed().as_secs_f64() * 1e3;
        let (out, cert) = match result {
            Ok(c) => ("verified".to_string(), Some(Certificate { solve_ms, ..c })),
            Err(e) => (outcome(&e), None),
        };
        if cert.is_none() {
            self.last_status = out.clone();
        }
        self.report.attempts.push(SearchAttempt {
            gamma_s: gs,
            mu,
            gamma_a: ga,
            outcome: out,
            solve_ms,
        });
        Some(cert)
    }

    /// A feasible upper end for ga: `lo0` + 2, + 4, + 8, ... up to `ga_cap`. Returns the
    /// largest infeasible ga below it and the certificate (None inside: budget spent).
    fn upper_end(
        &mut self,
        (gs, mu): (f64, f64),
        lo0: f64,
        ga_cap: f64,
    ) -> Option<(f64, Option<Certificate>)> {
        let mut lo = lo0;
        let mut step = 2.0;
        loop {
            let hi = (lo0 + step).min(ga_cap);
            match self.try_at(gs, hi, mu)? {
                Some(c) => return Some((lo, Some(c))),
                None => {
                    lo = hi;
                    if hi >= ga_cap {
                        return Some((lo, None));
                    }
                    step *= 2.0;
                }
            }
        }
    }

    /// Bisection on ga between the infeasible `lo` and the verified `best`; the bool is false
    /// when the budget ran out on the way.
    fn lower_ga(
        &mut self,
        (gs, mu): (f64, f64),
        lo: f64,
        best: Certificate,
    ) -> (Certificate, bool) {
        let (mut lo, mut best) = (lo, best);
        for _ in 0..self.cfg.bisection_steps {
            let ga = 0.5 * (lo + best.gamma_a);
            match self.try_at(gs, ga, mu) {
                None => return (best, false),
                Some(Some(c)) => best = c,
                Some(None) => lo = ga,
            }
        }
        (best, true)
    }

    /// Every grid point in order, until the budget runs out or a certificate admits every
    /// fraction at every frequency.
    fn run_grid(&mut self, lo0: f64, ga_cap: f64) {
        let gs_sup = self.report.gamma_s_sup;
        for &(frac, mu) in &self.cfg.grid {
            let point = (frac * gs_sup, mu);
            let Some((lo, found)) = self.upper_end(point, lo0, ga_cap) else {
                return;
            };
            let Some(first) = found else { continue };
            let (best, finished) = self.lower_ga(point, lo, first);
            if !finished {
                self.report.certificates.push(best);
                return;
            }
            if mu == 1.0 {
                self.report.single_p_found = true;
            }
            let everything = self.cfg.frequencies.iter().all(|&f| best.f_max(f) >= 1.0);
            self.report.certificates.push(best);
            if everything {
                // Every fraction at every frequency: nothing wider to find.
                return;
            }
        }
    }

    /// Why no certificate came out.
    fn uncertifiable(self, ga_cap: f64) -> CertificateError {
        let (cfg, report) = (self.cfg, self.report);
        CertificateError::Uncertifiable {
            strategy: report.strategy.name(),
            solves: report.solves,
            last_status: self.last_status,
            reason: if report.budget_exhausted {
                "the solve budget ran out before any certificate was verified".into()
            } else {
                format!(
                    "no verified (gs, ga, mu) with gs up to {:.3}/s, mu up to {:.0}, ga up to {ga_cap:.2}/s",
                    cfg.grid.iter().map(|g| g.0).fold(0.0, f64::max) * report.gamma_s_sup,
                    cfg.grid.iter().map(|g| g.1).fold(1.0, f64::max)
                )
            },
        }
    }
}

/// The empty record of a search on `reduced` by `method`, with the spectral bounds.
fn empty_report(reduced: &Reduced, method: &'static str, rho: (f64, f64)) -> SearchReport {
    let t = reduced.control_dt;
    SearchReport {
        method,
        strategy: reduced.strategy,
        control_dt: t,
        reduced_dim: reduced.dim(),
        blocks: reduced.blocks.clone(),
        rho_normal: rho.0,
        rho_attacked: rho.1,
        gamma_s_sup: -2.0 * rho.0.ln() / t,
        gamma_a_inf: 2.0 * rho.1.ln() / t,
        certificates: Vec::new(),
        best: 0,
        single_p_found: false,
        attempts: Vec::new(),
        solves: 0,
        search_ms: 0.0,
        budget_exhausted: false,
    }
}

/// Searches (gs, mu) with bisection on ga for the widest verified region (module docs).
pub fn search(
    reduced: &Reduced,
    cfg: &CertificateConfig,
) -> Result<SearchReport, CertificateError> {
    cfg.validate()?;
    let start = Instant::now();
    let t = reduced.control_dt;
    let blocks = reduced.block_ranges();
    let rho_s = spectral_radius(&reduced.normal, &blocks)?;
    let rho_a = spectral_radius(&reduced.attacked, &blocks)?;
    if rho_s.is_nan() || rho_s >= 1.0 {
        return Err(CertificateError::NormalUnstable {
            strategy: reduced.strategy.name(),
            rho: rho_s,
        });
    }
    // A growth rate that any Pa with Ma' Pa Ma <= e^{ga T} Pa for Pa = I satisfies.
    let ma_norm = SymmetricEigen::new(reduced.attacked.transpose() * &reduced.attacked)
        .eigenvalues
        .max()
        .sqrt();
    let solver = choose_solver(reduced, cfg);
    let report = empty_report(reduced, solver.name(), (rho_s, rho_a));
    // Pa = I needs at most ga = 2 ln |Ma| / T; the solver says how much more it can afford.
    let ga_cap = (2.0 * ma_norm.ln() / t).max(report.gamma_a_inf + 1.0) + solver.ga_headroom();
    let lo0 = report.gamma_a_inf + cfg.rate_slack;
    let mut search = Search {
        solver,
        cfg,
        report,
        last_status: String::from("none"),
    };
    search.run_grid(lo0, ga_cap);
    search.report.search_ms = start.elapsed().as_secs_f64() * 1e3;
    if search.report.certificates.is_empty() {
        return Err(search.uncertifiable(ga_cap));
    }
    let mut report = search.report;
    report.best = widest(&report.certificates, &cfg.frequencies);
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::modes;
    use crate::config::load_scenario;
    use crate::core::Strategy;

    fn thesis_reduced(strategy: Strategy) -> Reduced {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/thesis_case2.toml");
        let scn = load_scenario(&path).unwrap_or_else(|e| panic!("{e}"));
        let model = modes::extract(&scn.with_strategy(strategy)).unwrap_or_else(|e| panic!("{e}"));
        modes::reduce(&model).unwrap_or_else(|e| panic!("{e}"))
    }

    /// What a search decided, without its wall times.
    fn decisions(r: &SearchReport) -> Vec<(f64, f64, f64, String)> {
        r.attempts
            .iter()
            .map(|a| (a.gamma_s, a.gamma_a, a.mu, a.outcome.clone()))
            .collect()
    }

    /// Same input, same certificates, twice: the search is a function of its input (a solve
    /// budget, not a clock), also when the budget cuts it short.
    #[test]
    fn same_input_same_certificate_twice() {
        let red = thesis_reduced(Strategy::Zero);
        for max_solves in [CertificateConfig::default().max_solves, 7] {
            let cfg = CertificateConfig {
                max_solves,
                ..CertificateConfig::default()
            };
            let runs: Vec<SearchReport> = (0..2)
                .map(|_| search(&red, &cfg).unwrap_or_else(|e| panic!("{e}")))
                .collect();
            let (a, b) = (&runs[0], &runs[1]);
            assert_eq!(decisions(a), decisions(b));
            assert_eq!(a.best, b.best);
            assert_eq!(a.budget_exhausted, b.budget_exhausted);
            assert_eq!(a.budget_exhausted, a.solves == 7, "{max_solves}");
            assert_eq!(a.certificates.len(), b.certificates.len());
            for (x, y) in a.certificates.iter().zip(&b.certificates) {
                let stamp = |c: &Certificate| Certificate {
                    solve_ms: 0.0,
                    ..c.clone()
                };
                assert_eq!(stamp(x), stamp(y));
            }
        }
    }
}
