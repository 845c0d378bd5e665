//! The dense single-P certificate (mu = 1, one P for both modes) by the barrier method in P
//! (`certificate::barrier`) instead of an interior-point SDP: for reduced blocks too large for
//! clarabel (one iteration at n = 54 takes about 20 s), where the search otherwise has only the
//! Lyapunov-equation candidates.
//!
//! **Problem.** On the pair balanced by an exact power-of-two similarity, for a posed attacked
//! rate ga (`ca = exp((ga - slack) T)`): the smallest `lambda = exp(-gs T)` with
//! `lambda P - Ms' P Ms > 0`, `ca P - Ma' P Ma > 0`, `I < P < ceiling I` (a generalised
//! eigenvalue problem, quasi-convex). Solved by bisection on ln lambda between the start's
//! `lambda(P)` (the largest generalised eigenvalue of `Ms' P Ms` for P; first tried at 1,
//! gs = 0, when above) and `exp(-gs_sup T)`. Each point is a phase 1: minimise s with
//! `lambda P - Ms' P Ms + s P0 > 0` and the other terms (P0 the last feasible P: s measures
//! lambda in its metric) by the barrier path, stopped as soon as s < 0 (feasible) or once a
//! centred point has `s - nu / t > 0` (the central path's bound: infeasible). ga runs over
//! a short increasing list (`DenseConfig::ga_fractions` of gs_sup), each starting from the last P
//! (feasible there: ca only grows); the first from `P = 2 I`, the phase 1 then relaxing both
//! modes by s (`ca P - Ma' P Ma + s P0 > 0` too) until both hold.
//!
//! **Rates.** From each final P, `gs = -ln(lambda(P) (1 + margin)) / T` and the posed ga, then
//! [`super::verify::verify`] on the balanced pair, the margin raised tenfold (three times at
//! most) while the round-off allowance refuses it. Budgets are in Newton steps.

use nalgebra::{Cholesky, DMatrix, SymmetricEigen};

use super::barrier::{
    basis, Barrier, BarrierTally, Objective, Point, Term, CENTRED, HALVINGS, T_GROWTH,
};
use super::config::CertificateConfig;
use super::error::CertificateError;
use super::types::{Certificate, SearchAttempt};
use super::verify::generalized_max;
use crate::analysis::modes::Reduced;
use crate::linalg::{balance_pair, similarity, sym};

/// Knobs of the dense stage.
#[derive(Debug, Clone, PartialEq)]
pub struct DenseConfig {
    /// Attacked rates posed, in units of gs_sup (with mu = 1, f_max(F) is about
    /// gs / (gs + ga)), in increasing order; those not above ga_inf (+ twice the rate slack)
    /// are skipped.
    pub ga_fractions: Vec<f64>,
    /// Newton steps of the whole stage (every ga together).
    pub newton_budget: usize,
    /// P's ceiling (`I < P < ceiling I`): a bound on its condition number that keeps the
    /// verification's round-off allowance (~ n eps cond |M|^2) far below gs T; an
    /// infeasibility found is one within it.
    pub ceiling: f64,
}

impl Default for DenseConfig {
    fn default() -> Self {
        Self {
            ga_fractions: vec![-1.0, -0.5, 0.0, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0],
            newton_budget: 400,
            ceiling: 1e5,
        }
    }
}
/// The bisection on gs stops at this width (fraction of gs_sup).
const LAMBDA_TOLERANCE: f64 = 0.02;
/// Bisection steps on gs per ga.
const BISECTIONS: usize = 8;
/// First relative margin of lambda(P) in the certificate's gs.
const FIRST_MARGIN: f64 = 1e-8;

/// What the dense stage did: every verified certificate and its record.
#[derive(Debug, Clone, Default)]
pub struct DenseOutcome {
    /// Verified certificates (mu = 1), one per ga that gave one.
    pub certificates: Vec<Certificate>,
    /// One record per ga posed (outcome says what the barrier did).
    pub attempts: Vec<SearchAttempt>,
    /// Newton steps spent.
    pub newton: usize,
}

/// The largest generalised eigenvalue of `M' P M` for P (`lambda(P)`), or None when P is not
/// positive definite.
fn ratio(m: &DMatrix<f64>, p: &DMatrix<f64>) -> Option<f64> {
    let l = Cholesky::new(sym(p))?;
    generalized_max(&l, &(m.transpose() * p * m)).ok()
}

/// The terms at (lambda, ca): both modes with the phase-1 variable s (`lambda P - Ms' P Ms +
/// s P0`, `ca P - Ma' P Ma + s P0`, P0 the start: s is in units of lambda there), `P > I`,
/// `P < ceiling I`.
fn terms(
    (ms, ma): (&DMatrix<f64>, &DMatrix<f64>),
    (lambda, ca, ceiling): (f64, f64, f64),
    p0: &DMatrix<f64>,
) -> Vec<Term> {
    let n = ms.nrows();
    let eye = DMatrix::<f64>::identity(n, n);
    let zero = DMatrix::<f64>::zeros(n, n);
    let mode = |alpha: f64, m: &DMatrix<f64>, s: Option<DMatrix<f64>>| Term {
        weight: 1.0,
        alpha,
        e: eye.clone(),
        n: m.clone(),
        k: zero.clone(),
        m: s,
    };
    vec![
        mode(lambda, ms, Some(sym(p0))),
        mode(ca, ma, Some(sym(p0))),
        Term {
            weight: 1.0,
            alpha: 1.0,
            e: eye.clone(),
            n: zero.clone(),
            k: -eye.clone(),
            m: None,
        },
        Term {
            weight: 1.0,
            alpha: -1.0,
            e: eye.clone(),
            n: zero,
            k: eye * ceiling,
            m: None,
        },
    ]
}

/// What one feasibility solve at lambda found.
enum Found {
    /// A P strictly inside every term with s < 0 (so `lambda P - Ms' P Ms > 0`).
    Feasible(DMatrix<f64>),
    /// A centred point with `s - nu / t > 0`: no P within the bounds has s < 0.
    Infeasible,
    /// The budget (or a singular step) ended it first.
    Undecided,
}

/// Phase 1 at lambda: minimises s with `lambda P - Ms' P Ms + s P0 > 0` and the other terms
/// from P0 = `p` (strictly inside the attacked term and the bounds), stopped as soon as s < 0
/// or once the central path proves s* > 0.
fn feasible_at(
    (ms, ma): (&DMatrix<f64>, &DMatrix<f64>),
    (lambda, ca, ceiling): (f64, f64, f64),
    p: &DMatrix<f64>,
    budget: &mut usize,
    tally: &mut BarrierTally,
) -> Found {
    let n = ms.nrows();
    let (Some(r), Some(ra)) = (ratio(ms, p), ratio(ma, p)) else {
        return Found::Undecided;
    };
    let excess = (r - lambda).max(ra - ca);
    if excess < 0.0 {
        return Found::Feasible(p.clone());
    }
    let bar = Barrier {
        n,
        terms: terms((ms, ma), (lambda, ca, ceiling), p),
        objective: Objective::Phase1,
        basis: basis(n),
    };
    // In P0's metric s = lambda(P0) - lambda puts P0 on the boundary: room above it.
    let s0 = excess * 1.5 + 1e-12;
    let mut x = Point {
        p: p.clone(),
        s: s0,
    };
    if !feasible_with(&bar.terms, &x) {
        return Found::Undecided;
    }
    let nu = bar.nu();
    let mut t = nu / s0;
    loop {
        loop {
            if *budget == 0 {
                return Found::Undecided;
            }
            *budget -= 1;
            tally.newton += 1;
            let Some((y, dec, hv)) = bar.newton_step(&x, t) else {
                return Found::Undecided;
            };
            tally.halvings += hv;
            x = y;
            if x.s < 0.0 {
                return Found::Feasible(x.p);
            }
            if hv == HALVINGS {
                return Found::Undecided;
            }
            if dec <= CENTRED {
                break;
            }
        }
        tally.outer += 1;
        if x.s - nu / t > 0.0 {
            return Found::Infeasible;
        }
        t *= T_GROWTH;
    }
}

/// Whether x is strictly inside every term.
fn feasible_with(terms: &[Term], x: &Point) -> bool {
    terms
        .iter()
        .all(|t| Cholesky::new(t.value(&x.p, x.s)).is_some())
}

/// The largest gs found feasible at `ca` (as lambda = exp(-gs T)): first gs = 0 (nothing
/// below it is of use), then bisection on ln lambda up to gs_sup, each point from the last
/// feasible P; the last feasible P, its lambda(P), and why it stopped.
fn best_lambda(
    (ms, ma): (&DMatrix<f64>, &DMatrix<f64>),
    ca: f64,
    (ceiling, lambda_sup, tolerance): (f64, f64, f64),
    p0: DMatrix<f64>,
    budget: &mut usize,
    tally: &mut BarrierTally,
) -> (DMatrix<f64>, f64, &'static str) {
    // lambda(P) of the start counts only if the start holds the attacked term.
    let mut achieved = match (ratio(ms, &p0), ratio(ma, &p0)) {
        (Some(r), Some(ra)) if ra < ca => r,
        _ => f64::INFINITY,
    };
    let mut p = p0;
    // ln lambda between the feasible `achieved` and the infeasible `lo`.
    let mut lo = lambda_sup.ln();
    let mut why = "bisection done";
    for k in 0..BISECTIONS {
        if achieved.ln() - lo <= tolerance {
            break;
        }
        let target = if achieved < 1.0 {
            (0.5 * (lo + achieved.ln())).exp()
        } else if k == 0 {
            1.0
        } else {
            break;
        };
        match feasible_at((ms, ma), (target, ca, ceiling), &p, budget, tally) {
            Found::Feasible(q) => {
                why = "bisection done";
                if let Some(r) = ratio(ms, &q) {
                    achieved = r.min(achieved);
                    p = q;
                }
            }
            Found::Infeasible if target == 1.0 => {
                why = "infeasible at gs = 0 (phase 1: s - nu / t > 0 on the central path)";
                break;
            }
            Found::Infeasible => lo = target.ln(),
            Found::Undecided => {
                why = "Newton budget spent or step failed";
                if *budget == 0 {
                    break;
                }
                lo = target.ln();
            }
        }
    }
    (p, achieved, why)
}

/// The verified certificate of P at (lambda(P), ga), the margin raised while round-off refuses.
fn certify(
    reduced: &Reduced,
    (ms, ma): (&DMatrix<f64>, &DMatrix<f64>),
    p: &DMatrix<f64>,
    (lambda, ga): (f64, f64),
    exponents: &[i32],
) -> Result<Certificate, CertificateError> {
    let t = reduced.control_dt;
    let mut margin = FIRST_MARGIN;
    let mut last = None;
    for _ in 0..4 {
        let gs = -(lambda * (1.0 + margin)).ln() / t;
        match Certificate::verified(
            reduced.strategy,
            t,
            (ms, ma),
            (p.clone(), p.clone()),
            (gs, ga, 1.0),
            exponents.to_vec(),
        ) {
            Ok(c) => return Ok(c),
            Err(e) => last = Some(e),
        }
        margin *= 10.0;
    }
    Err(last.unwrap_or_else(|| CertificateError::NotVerified("no margin tried".into())))
}

/// The dense stage on `reduced` (module docs): verified mu = 1 certificates, one per ga that
/// gives one, within `dcfg.newton_budget` Newton steps; `gamma_s_sup`, `gamma_a_inf` from the
/// search's spectral bounds. Stops early once a certificate admits every fraction at every
/// frequency of `frequencies`.
pub fn dense_single_p(
    reduced: &Reduced,
    cfg: &CertificateConfig,
    dcfg: &DenseConfig,
    (gamma_s_sup, gamma_a_inf): (f64, f64),
    frequencies: &[f64],
) -> DenseOutcome {
    let t = reduced.control_dt;
    let exponents = balance_pair(&reduced.normal, &reduced.attacked);
    let ms = similarity(&reduced.normal, &exponents);
    let ma = similarity(&reduced.attacked, &exponents);
    let n = ms.nrows();
    let mut out = DenseOutcome::default();
    let mut budget = dcfg.newton_budget;
    let mut warm: Option<DMatrix<f64>> = None;
    // ln lambda = -gs T: converged when gs moves by less than this fraction of gs_sup.
    let tol = LAMBDA_TOLERANCE * gamma_s_sup * t;
    let lambda_sup = (-gamma_s_sup * t).exp();
    for &frac in &dcfg.ga_fractions {
        if budget == 0 {
            break;
        }
        let ga = frac * gamma_s_sup;
        if ga <= gamma_a_inf + 2.0 * cfg.rate_slack {
            continue;
        }
        let ca = ((ga - cfg.rate_slack) * t).exp();
        // The first from P = 2 I (strictly above I): the phase 1 relaxes both modes there.
        let p0 = warm.take().unwrap_or_else(|| DMatrix::identity(n, n) * 2.0);
        let mut tally = BarrierTally::default();
        let (p, lambda, why) = best_lambda(
            (&ms, &ma),
            ca,
            (dcfg.ceiling, lambda_sup, tol),
            p0,
            &mut budget,
            &mut tally,
        );
        let (outcome, cert) = if lambda >= 1.0 {
            (format!("dense barrier: no gs > 0 ({why})"), None)
        } else {
            match certify(reduced, (&ms, &ma), &p, (lambda, ga), &exponents) {
                Ok(c) => (format!("dense barrier: verified ({why})"), Some(c)),
                Err(e) => (format!("dense barrier: {e} ({why})"), None),
            }
        };
        warm = Some(p);
        out.newton += tally.newton;
        out.attempts.push(SearchAttempt {
            // The certificate's gs, else the first gs posed (0).
            gamma_s: cert.as_ref().map_or(0.0, |c| c.gamma_s),
            mu: 1.0,
            gamma_a: ga,
            outcome: format!("{outcome}, {} Newton steps", tally.newton),
            solve_ms: 0.0,
        });
        if let Some(c) = cert {
            let everything = frequencies.iter().all(|&f| c.f_max(f) >= 1.0);
            out.certificates.push(c);
            if everything {
                break;
            }
        }
    }
    out
}

/// What a two-P feasibility check at one point found.
#[derive(Debug, Clone)]
pub enum TwoP {
    /// A verified certificate at the posed rates.
    Certified(Box<Certificate>),
    /// No `(Ps, Pa)` within the ceiling: a centred point of the phase 1 has `s - nu / t > 0`.
    Infeasible,
    /// The budget or a failed step ended the phase 1 first, or the check refused the answer.
    Undecided(String),
}

/// Phase 1 for a two-P certificate at (gs, ga, mu) (mu > 1): the variable is
/// `P = diag(Ps, Pa)` (only its two diagonal blocks are unknowns), the terms
/// `cs Ps - Ms' Ps Ms + s I`, `ca Pa - Ma' Pa Ma + s I`, `mu Pa - Ps`, `mu Ps - Pa`,
/// `I < P < ceiling I`, from `P = 2 I`; stopped at s < 0 (then verified) or once the central
/// path proves s* > 0. Feasibility is monotone in the rates (a certificate at (gs, ga, mu) is
/// one at any smaller gs, larger ga, larger mu), so one infeasible point rules out every region
/// that would need it. Returns the outcome and the Newton steps spent.
pub fn two_p_at(
    reduced: &Reduced,
    cfg: &CertificateConfig,
    (gamma_s, gamma_a, mu): (f64, f64, f64),
    ceiling: f64,
    newton_budget: usize,
) -> (TwoP, usize) {
    let t = reduced.control_dt;
    let exponents = balance_pair(&reduced.normal, &reduced.attacked);
    let ms = similarity(&reduced.normal, &exponents);
    let ma = similarity(&reduced.attacked, &exponents);
    let n = ms.nrows();
    let cs = (-(gamma_s + cfg.rate_slack) * t).exp();
    let ca = ((gamma_a - cfg.rate_slack) * t).exp();
    let eye = DMatrix::<f64>::identity(n, n);
    let zero = DMatrix::<f64>::zeros(n, n);
    // n x n blocks placed as the first or second half of a 2n x n map.
    let top = |m: &DMatrix<f64>| {
        let mut x = DMatrix::zeros(2 * n, n);
        x.view_mut((0, 0), (n, n)).copy_from(m);
        x
    };
    let bottom = |m: &DMatrix<f64>| {
        let mut x = DMatrix::zeros(2 * n, n);
        x.view_mut((n, 0), (n, n)).copy_from(m);
        x
    };
    let term = |alpha: f64, e: DMatrix<f64>, nn: DMatrix<f64>, s: bool| Term {
        weight: 1.0,
        alpha,
        e,
        n: nn,
        k: zero.clone(),
        m: s.then(|| eye.clone()),
    };
    let big = DMatrix::<f64>::identity(2 * n, 2 * n);
    let terms = vec![
        term(cs, top(&eye), top(&ms), true),
        term(ca, bottom(&eye), bottom(&ma), true),
        term(mu, bottom(&eye), top(&eye), false),
        term(mu, top(&eye), bottom(&eye), false),
        Term {
            weight: 1.0,
            alpha: 1.0,
            e: big.clone(),
            n: DMatrix::zeros(2 * n, 2 * n),
            k: -big.clone(),
            m: None,
        },
        Term {
            weight: 1.0,
            alpha: -1.0,
            e: big.clone(),
            n: DMatrix::zeros(2 * n, 2 * n),
            k: &big * ceiling,
            m: None,
        },
    ];
    // Unknowns: the entries of the two diagonal blocks.
    let b: Vec<(usize, usize)> = basis(2 * n)
        .into_iter()
        .filter(|&(i, j)| (i < n) == (j < n))
        .collect();
    let bar = Barrier {
        n: 2 * n,
        terms,
        objective: Objective::Phase1,
        basis: b,
    };
    let p0 = &big * 2.0;
    let low = bar.terms[..2]
        .iter()
        .map(|t| SymmetricEigen::new(t.value(&p0, 0.0)).eigenvalues.min())
        .fold(f64::INFINITY, f64::min);
    let s0 = (-low).max(0.0) * 1.5 + 1e-9;
    let mut x = Point { p: p0, s: s0 };
    let mut newton = 0;
    if !feasible_with(&bar.terms, &x) {
        return (TwoP::Undecided("start outside".into()), newton);
    }
    let nu = bar.nu();
    let mut tt = nu / s0;
    loop {
        loop {
            if newton >= newton_budget {
                return (TwoP::Undecided("Newton budget spent".into()), newton);
            }
            newton += 1;
            let Some((y, dec, hv)) = bar.newton_step(&x, tt) else {
                return (TwoP::Undecided("Newton step failed".into()), newton);
            };
            x = y;
            if x.s < 0.0 {
                let ps = x.p.view((0, 0), (n, n)).into_owned();
                let pa = x.p.view((n, n), (n, n)).into_owned();
                let found = Certificate::verified(
                    reduced.strategy,
                    t,
                    (&ms, &ma),
                    (ps, pa),
                    (gamma_s, gamma_a, mu),
                    exponents,
                );
                return match found {
                    Ok(c) => (TwoP::Certified(Box::new(c)), newton),
                    Err(e) => (TwoP::Undecided(e.to_string()), newton),
                };
            }
            if hv == HALVINGS {
                return (TwoP::Undecided("no decrease left".into()), newton);
            }
            if dec <= CENTRED {
                break;
            }
        }
        if x.s - nu / tt > 0.0 {
            return (TwoP::Infeasible, newton);
        }
        tt *= T_GROWTH;
    }
}
