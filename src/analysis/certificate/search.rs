//! The certificate search: a grid of (gs, mu), for each a feasible upper end of ga and a
//! bisection on ga below it, then a refinement per target frequency (a pattern search over
//! gs and ln mu from the certificate widest there), every solve verified, stopped by a solve
//! budget (never by the clock, so that the same input gives the same certificates on any
//! machine). The certified region is the union of every certificate verified on the way.

use std::collections::HashMap;
use std::time::Instant;

use nalgebra::SymmetricEigen;

use super::cascade::Cascade;
use super::config::CertificateConfig;
use super::dense::{dense_single_p, DenseConfig};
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

/// Largest reduced state the dense single-P barrier stage is run on by default: its Newton
/// steps cost about n^6 / 24 flops (0.02 s at 27 states, 0.8 to 1.6 s at 68, loaded), and on
/// the thesis platoon's 68-state `bd` `observer` block it proves no mu = 1 certificate at
/// gs >= 0 up to ga = 1.73 in 400 steps (docs/certificates.md), so it is not run there.
pub const MAX_DENSE_BARRIER_DIM: usize = 32;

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

/// Index of the classical certificate (not a window-gain one: the best single certificate is
/// one of `Ms' Ps Ms`, `Ma' Pa Ma`, couplings) with the largest summed f_max over
/// `frequencies`; on ties the earlier one (the cheaper structure, tried first).
pub(super) fn widest(certificates: &[Certificate], frequencies: &[f64]) -> usize {
    let score = |c: &Certificate| -> f64 { frequencies.iter().map(|&f| c.f_max(f)).sum() };
    let mut best = 0;
    for (i, c) in certificates.iter().enumerate() {
        if c.window.is_none() && c.clock.is_none() && score(c) > score(&certificates[best]) {
            best = i;
        }
    }
    best
}

/// First steps of the refinement in gs / gs_sup and in ln mu.
const REFINE_FIRST_STEP: (f64, f64) = (0.04, std::f64::consts::LN_2);
/// The refinement of one frequency ends when its gs step falls below this.
const REFINE_LAST_GS_STEP: f64 = 0.009;
/// Largest gs / gs_sup the refinement poses (at gs_sup itself no P exists).
const REFINE_MAX_GS_FRACTION: f64 = 0.985;
/// A neighbour must widen f_max(F) by more than this to be moved to.
const REFINE_MIN_GAIN: f64 = 1e-4;
/// Relative width (of gs + ga) to which the refinement bisects ga.
const REFINE_GA_TOLERANCE: f64 = 0.005;

/// The largest ga at which (gs, mu) reaches `f_max(F) >= target`, or None when no ga does
/// (`2 ln mu F >= gs`, or a target of 1 or more). f_max falls with ga where `gs + ga > 0`:
/// `(gs - (2 ln mu + (gs + ga) T) F) / (gs + ga) >= target` iff
/// `gs + ga <= (gs - 2 ln mu F) / (target + T F)`.
fn ga_to_widen((gs, mu): (f64, f64), frequency: f64, target: f64, t: f64) -> Option<f64> {
    let margin = gs - 2.0 * mu.ln() * frequency;
    if margin <= 0.0 || target >= 1.0 {
        return None;
    }
    Some(margin / (target + t * frequency) - gs)
}

/// mu to three significant digits (printed short; ln mu then moves by about the step).
fn short(mu: f64) -> f64 {
    format!("{mu:.2e}").parse().unwrap_or(mu)
}

/// What one solve at a (gs, ga, mu) gave: the certificate, or the status of the failure.
type Answer = Result<Certificate, String>;

/// One search in progress: the solver, the budget and the record.
struct Search<'a> {
    reduced: &'a Reduced,
    solver: Box<dyn CertificateSolver>,
    cfg: &'a CertificateConfig,
    report: SearchReport,
    last_status: String,
    /// Every point solved so far (by the bits of gs, ga, mu): the refinement poses some points
    /// again (a fifth of the `bd` search's), which the solver would answer the same way.
    solved: HashMap<[u64; 3], Answer>,
}

impl Search<'_> {
    /// One solve at (gs, ga, mu), recorded; None when the solve budget is spent. A point
    /// solved before is answered from the record, and counts as a solve all the same (so that
    /// the budget, and with it every certificate, is what re-solving it would give).
    fn try_at(&mut self, gs: f64, ga: f64, mu: f64) -> Option<Option<Certificate>> {
        if self.report.solves >= self.cfg.max_solves {
            self.report.budget_exhausted = true;
            return None;
        }
        let t0 = Instant::now();
        self.report.solves += 1;
        let key = [gs.to_bits(), ga.to_bits(), mu.to_bits()];
        let answer = match self.solved.get(&key) {
            Some(a) => a.clone(),
            None => {
                let a = self.solver.solve(gs, ga, mu).map_err(|e| outcome(&e));
                self.solved.insert(key, a.clone());
                a
            }
        };
        let solve_ms = t0.elapsed().as_secs_f64() * 1e3;
        let (out, cert) = match answer {
            Ok(c) => ("verified".to_string(), Some(Certificate { solve_ms, ..c })),
            Err(status) => (status, None),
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

    /// After the grid: for each of `cfg.refine_frequencies`, a pattern search over
    /// (gs / gs_sup, ln mu) from the certificate with the largest f_max(F) so far, each point
    /// at its smallest verified ga ([`Self::smallest_ga`]); moves to a neighbour that widens
    /// f_max(F), halves the steps when none does, and stops at `cfg.refine_solves` solves per
    /// frequency. Every certificate it verifies joins the union.
    fn refine(&mut self, lo0: f64, ga_cap: f64) {
        let gs_sup = self.report.gamma_s_sup;
        let t = self.report.control_dt;
        for &freq in &self.cfg.refine_frequencies {
            let Some(c) = self
                .report
                .certificates
                .iter()
                .max_by(|a, b| a.f_max(freq).total_cmp(&b.f_max(freq)))
            else {
                return;
            };
            // Nothing to widen (every fraction admitted), or nothing to start from (no
            // certificate admits any fraction at F: the grid found no usable rates there).
            if c.f_max(freq) >= 1.0 || c.f_max(freq) <= 0.0 {
                continue;
            }
            let mut here = (c.gamma_s / gs_sup, c.mu.ln(), c.gamma_a, c.f_max(freq));
            let mut step = REFINE_FIRST_STEP;
            let spent = self.report.solves;
            // The last move's direction is tried first; its reverse (where it came from) not.
            let mut last: Option<(f64, f64)> = None;
            'search: while step.0 >= REFINE_LAST_GS_STEP {
                let mut moved = false;
                let order = [(0.0, 1.0), (0.0, -1.0), (1.0, 0.0), (-1.0, 0.0)];
                let dirs = last.into_iter().chain(
                    order
                        .into_iter()
                        .filter(|&d| Some(d) != last && Some((-d.0, -d.1)) != last),
                );
                for (dx, dy) in dirs.collect::<Vec<_>>() {
                    if self.report.solves - spent >= self.cfg.refine_solves {
                        break 'search;
                    }
                    let x = (here.0 + dx * step.0).min(REFINE_MAX_GS_FRACTION);
                    let y = (here.1 + dy * step.1).max(0.0);
                    if x <= 0.0 || (x == here.0 && y == here.1) {
                        continue;
                    }
                    let point = (x * gs_sup, if y == 0.0 { 1.0 } else { short(y.exp()) });
                    // Above this ga the point cannot make the move (widen f_max(F)): once
                    // the neighbour's ga fails there, no higher one is posed.
                    let ga_top = ga_to_widen(point, freq, here.3 + REFINE_MIN_GAIN, t)
                        .unwrap_or(f64::NEG_INFINITY);
                    let Some(found) = self.smallest_ga(point, here.2, lo0, (ga_cap, ga_top)) else {
                        return;
                    };
                    let Some(cert) = found else { continue };
                    let (f, ga) = (cert.f_max(freq), cert.gamma_a);
                    self.report.certificates.push(cert);
                    if f > here.3 + REFINE_MIN_GAIN {
                        here = (x, y, ga, f);
                        last = Some((dx, dy));
                        moved = true;
                        break;
                    }
                }
                if !moved {
                    step = (step.0 / 2.0, step.1 / 2.0);
                    last = None;
                }
            }
        }
    }

    /// The verified certificate with the smallest ga found at (gs, mu), starting next to
    /// `ga_near` (a neighbour's): up from it until one verifies (not past `ga_cap`, nor past
    /// `ga_stop` once a solve there has failed), then bisection down to a
    /// relative width of [`REFINE_GA_TOLERANCE`]. None: the budget ran out; Some(None): nothing
    /// verified up to `ga_cap`.
    fn smallest_ga(
        &mut self,
        (gs, mu): (f64, f64),
        ga_near: f64,
        lo0: f64,
        (ga_cap, ga_stop): (f64, f64),
    ) -> Option<Option<Certificate>> {
        let width = |ga: f64| REFINE_GA_TOLERANCE * (gs + ga).abs().max(0.1);
        let mut lo = lo0;
        let mut hi = ga_near.max(lo0 + width(ga_near));
        let mut up = 4.0 * width(hi);
        let mut best = loop {
            match self.try_at(gs, hi, mu)? {
                Some(c) => break c,
                None if hi >= ga_cap.min(ga_stop) => return Some(None),
                None => {
                    lo = hi;
                    hi = (hi + up).min(ga_cap);
                    up *= 2.0;
                }
            }
        };
        // Below the first verified ga: a step down first (the neighbour's ga is close).
        let mut down = 4.0 * width(hi);
        while best.gamma_a - lo > width(best.gamma_a) {
            let ga = if lo == lo0 && best.gamma_a - down > lo {
                best.gamma_a - down
            } else {
                0.5 * (lo + best.gamma_a)
            };
            match self.try_at(gs, ga, mu) {
                None => break,
                Some(Some(c)) => {
                    best = c;
                    down *= 2.0;
                }
                Some(None) => lo = ga,
            }
        }
        Some(Some(best))
    }

    /// The dense single-P certificates by the barrier method ([`super::dense`]) where P's
    /// structure limits the solver (one block too large for an LMI: "lyapunov"; blocks the
    /// modes couple: "joint"), up to [`MAX_DENSE_BARRIER_DIM`] states, unless the union already
    /// admits every fraction everywhere: each ga it poses counts as one solve.
    fn dense(&mut self) {
        let r = &self.report;
        let structured = !matches!(self.solver.name(), "lyapunov" | "joint");
        let everything = !r.certificates.is_empty()
            && r.union(&self.cfg.frequencies)
                .iter()
                .all(|p| p.f_max >= 1.0);
        if structured || everything || r.reduced_dim > MAX_DENSE_BARRIER_DIM {
            return;
        }
        let found = dense_single_p(
            self.reduced,
            self.cfg,
            &DenseConfig::default(),
            (r.gamma_s_sup, r.gamma_a_inf),
            &self.cfg.frequencies,
        );
        self.report.solves += found.attempts.len();
        self.report.attempts.extend(found.attempts);
        self.report.single_p_found |= !found.certificates.is_empty();
        self.report.certificates.extend(found.certificates);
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

/// Adds the window-gain certificates ([`super::window`]) of every classical certificate that
/// gives the union somewhere, unless the union already admits every fraction everywhere or the
/// attacked mode decays (its classical rates are then as good).
fn add_windows(report: &mut SearchReport, reduced: &Reduced, frequencies: &[f64]) {
    if report.rho_attacked < 1.0 || report.union(frequencies).iter().all(|p| p.f_max >= 1.0) {
        return;
    }
    for i in report.union_members(frequencies) {
        let base = &report.certificates[i];
        let (ms, ma) = (
            base.in_coordinates(&reduced.normal),
            base.in_coordinates(&reduced.attacked),
        );
        // A base whose gains cannot be computed soundly simply gives none.
        if let Ok(found) = super::window::window_certificates(i, base, (&ms, &ma)) {
            report.certificates.extend(found);
        }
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
        reduced,
        solver,
        cfg,
        report,
        last_status: String::from("none"),
        solved: HashMap::new(),
    };
    search.run_grid(lo0, ga_cap);
    if !search.report.certificates.is_empty() && !search.report.budget_exhausted {
        search.refine(lo0, ga_cap);
    }
    search.dense();
    if search.report.certificates.is_empty() {
        search.report.search_ms = start.elapsed().as_secs_f64() * 1e3;
        return Err(search.uncertifiable(ga_cap));
    }
    let mut report = search.report;
    add_windows(&mut report, reduced, &cfg.frequencies);
    if cfg.clock {
        super::clock::add_clock(&mut report, reduced, cfg);
    }
    report.search_ms = start.elapsed().as_secs_f64() * 1e3;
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

    /// `clock = false` leaves out the clock stage and nothing else: the same classical and
    /// window certificates, no clock member; on, a clock member joins (a short refinement at
    /// F = 0.5 leaves it room).
    #[test]
    fn clock_switch_leaves_out_the_clock_stage_only() {
        let red = thesis_reduced(Strategy::Zero);
        let on = CertificateConfig {
            refine_frequencies: vec![0.5],
            refine_solves: 10,
            ..CertificateConfig::default()
        };
        let off = CertificateConfig {
            clock: false,
            ..on.clone()
        };
        let run = |cfg: &CertificateConfig| search(&red, cfg).unwrap_or_else(|e| panic!("{e}"));
        let (a, b) = (run(&on), run(&off));
        assert!(a.certificates.iter().any(|c| c.clock.is_some()));
        assert!(b.certificates.iter().all(|c| c.clock.is_none()));
        let classical = |r: &SearchReport| -> Vec<Certificate> {
            r.certificates
                .iter()
                .filter(|c| c.clock.is_none())
                .map(|c| Certificate {
                    solve_ms: 0.0,
                    ..c.clone()
                })
                .collect()
        };
        assert_eq!(classical(&a), classical(&b));
        assert_eq!(decisions(&a), decisions(&b));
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
