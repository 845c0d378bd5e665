//! A path-following barrier method for the one LMI family of the peak bound
//! (docs/certificates.md): for both modes `N_m = [A_m b_m]`,
//! `F_m(P) = diag(lambda P, 1 - lambda) - N_m' P N_m > 0`, `P > 0`, `x' P x < 1` for the starts
//! `x` of a free problem, minimising `c' P^-1 c`.
//!
//! **Why not clarabel here.** An interior-point solve of the posed SDP factors a KKT system
//! with dense blocks of the PSD cones: its cost per iteration grows like n^6 with large
//! constants (thesis platoon, follower 5 on its 38 reachable states: 4.7 s per iteration,
//! follower 6 on 44: `NumericalError` after 216 s). Here the variables are P's entries only
//! (m = n (n + 1) / 2), the Newton system `H d = -g` is formed in O(m^2) from a few n x n
//! products per term (`tr(S L(E_ab) S L(E_cd))` splits into products of entries of
//! `E S E'`, `E S N'`, `N S N'`) and factored densely (m^3 / 3 flops, about 0.3 GFlop at n = 44).
//!
//! **Method.** Minimise `t f(P) + phi(P)`, `phi = -sum log det F_j(P)` over every term, by
//! damped Newton steps with a backtracking line search that keeps every `F_j` positive
//! definite (Cholesky), for t growing by [`T_GROWTH`] until `nu / t` (the suboptimality of a
//! central point, nu the sum of the terms' sizes) is below [`GAP`] times the objective. The
//! start is strictly feasible: the previous lambda's P when it still is (scaled down), else a
//! phase 1 (minimise s with `lambda P - A_m' P A_m + s I > 0`, `0 < P < I`, stopped once
//! s < 0, then P scaled down until the input column fits). Budgets are in Newton steps.
//!
//! The generic core (terms, Newton steps in the coordinates where P is the identity, line
//! search) is [`super::super::barrier`]'s, shared with the dense single-P certificate.
//!
//! Nothing here is trusted: the caller checks the returned P by the same Cholesky and
//! eigenvalue checks as any solver's, and recomputes the bound from it.

use nalgebra::{DMatrix, DVector};

pub(super) use super::super::barrier::BarrierTally;
use super::super::barrier::{
    basis, feasible, follow, scaled_into, Barrier, Objective, Point, Term, CENTRED, CENTRING_STEPS,
    GAP, HALVINGS, T_GROWTH,
};

/// Newton steps of one solve (phase 1 and 2 together).
const NEWTON_BUDGET: usize = 400;
/// The LMIs are posed with `diag(lambda P, 1 - lambda)` shrunk by this factor: room for the
/// round-off of the check and for the lift's coupling (a homogeneous margin, so that scaling
/// P keeps it).
const RELATIVE_MARGIN: f64 = 1e-5;
/// The ceiling on P's eigenvalues over the largest of the first phase-1 point (kept along
/// warm starts; the caller raises it while it binds and the bound improves).
const CEILING: f64 = 1e3;

/// Where a solve starts: a P, its ceiling, and the t of the path to resume at (0: from the
/// start of the path).
#[derive(Debug, Clone, Default)]
pub(super) struct Warm {
    /// The point.
    pub(super) p: DMatrix<f64>,
    /// P's ceiling.
    pub(super) ceiling: f64,
    /// t to resume at (used only when P is strictly feasible as it is).
    pub(super) t: f64,
    /// Whether P's largest eigenvalue reached half the ceiling (a raised one may help).
    pub(super) binding: bool,
}

/// The peak problem's terms at lambda: both modes `[A b]` (n x (n + 1)), P > 0, and the starts.
fn peak_terms(steps: &[DMatrix<f64>; 2], lambda: f64, starts: &[DVector<f64>]) -> Vec<Term> {
    let n = steps[0].nrows();
    let mut e = DMatrix::zeros(n, n + 1);
    e.view_mut((0, 0), (n, n)).fill_with_identity();
    let mut k = DMatrix::zeros(n + 1, n + 1);
    k[(n, n)] = (1.0 - lambda) * (1.0 - RELATIVE_MARGIN);
    let mut terms: Vec<Term> = steps
        .iter()
        .map(|s| Term {
            weight: 1.0,
            alpha: lambda * (1.0 - RELATIVE_MARGIN),
            e: e.clone(),
            n: s.columns(0, n + 1).into_owned(),
            k: k.clone(),
            m: None,
        })
        .collect();
    terms.push(Term::identity_bound(n, 1.0, 0.0));
    for x in starts {
        terms.push(Term {
            weight: 1.0,
            alpha: 0.0,
            e: DMatrix::zeros(n, 1),
            n: DMatrix::from_column_slice(n, 1, x.as_slice()),
            k: DMatrix::from_element(1, 1, 1.0),
            m: None,
        });
    }
    terms
}

/// A strictly feasible P of the peak problem at `lambda` by phase 1, or None.
fn phase1(
    steps: &[DMatrix<f64>; 2],
    lambda: f64,
    terms: &[Term],
    budget: &mut usize,
    tally: &mut BarrierTally,
) -> Option<DMatrix<f64>> {
    tally.phase1 = true;
    let n = steps[0].nrows();
    let eye = DMatrix::<f64>::identity(n, n);
    let mut p1: Vec<Term> = steps
        .iter()
        .map(|s| Term {
            weight: 1.0,
            alpha: lambda,
            e: eye.clone(),
            n: s.columns(0, n).into_owned(),
            k: DMatrix::zeros(n, n),
            m: Some(eye.clone()),
        })
        .collect();
    p1.push(Term::identity_bound(n, 1.0, 0.0));
    p1.push(Term::identity_bound(n, -1.0, 1.0));
    let bar = Barrier {
        n,
        terms: p1,
        objective: Objective::Phase1,
        basis: basis(n),
    };
    let p = &eye * 0.5;
    let low = bar
        .terms
        .iter()
        .take(2)
        .map(|t| {
            nalgebra::SymmetricEigen::new(t.value(&p, 0.0))
                .eigenvalues
                .min()
        })
        .fold(f64::INFINITY, f64::min);
    let x = Point {
        p,
        s: 1.0 + (-low).max(0.0),
    };
    let found = follow(&bar, x, 1.0, budget, tally, |x| x.s < 0.0)?;
    if found.s >= 0.0 {
        return None;
    }
    scaled_into(terms, &found.p)
}

/// Minimises `c' P^-1 c` over the peak LMIs at `lambda` for the steps `[A_m b_m]` (n x (n+1),
/// b zero for a free problem) with `x' P x < 1` at `starts`, from `warm` when it is (scaled)
/// strictly feasible. Returns the last few points of the path (best first: the caller checks
/// them in turn, the more central ones having more room) and what it cost; empty when no
/// strictly feasible point was found within the budget.
pub(super) fn solve_peak(
    steps: &[DMatrix<f64>; 2],
    c: &DVector<f64>,
    lambda: f64,
    starts: &[DVector<f64>],
    warm: Option<&Warm>,
) -> (Vec<DMatrix<f64>>, Warm, BarrierTally) {
    let n = steps[0].nrows();
    let mut tally = BarrierTally::default();
    let mut budget = NEWTON_BUDGET;
    let mut terms = peak_terms(steps, lambda, starts);
    let start = warm
        .filter(|w| w.p.nrows() == n)
        .and_then(|w| scaled_into(&terms, &w.p).map(|p| (p, w.ceiling)))
        .or_else(|| {
            phase1(steps, lambda, &terms, &mut budget, &mut tally).map(|p| {
                let top = nalgebra::SymmetricEigen::new(p.clone()).eigenvalues.max();
                (p, top * CEILING)
            })
        });
    tally.phase1_newton = tally.newton;
    let Some((p0, ceiling)) = start else {
        return (Vec::new(), Warm::default(), tally);
    };
    // P < ceiling I: directions reached only through round-off would let P grow without
    // bound (and the barrier with it).
    terms.push(Term::identity_bound(n, -1.0, ceiling));
    if !feasible(&terms, &p0) {
        return (Vec::new(), Warm::default(), tally);
    }
    let bar = Barrier {
        n,
        terms,
        objective: Objective::Peak(c.clone()),
        basis: basis(n),
    };
    let mut x = Point { p: p0, s: 0.0 };
    let Some(f0) = bar.objective(&x) else {
        return (Vec::new(), Warm::default(), tally);
    };
    let nu = bar.nu();
    // From the start of the path, or (a raised ceiling, same lambda) where the last one ended.
    let mut t = warm
        .filter(|w| w.t > 0.0 && w.p == x.p)
        .map_or(nu / f0.max(f64::MIN_POSITIVE), |w| w.t);
    let mut path: Vec<DMatrix<f64>> = Vec::new();
    // The outer loop of `follow`, keeping each centred point.
    'outer: loop {
        for _ in 0..CENTRING_STEPS {
            if budget == 0 {
                break 'outer;
            }
            budget -= 1;
            tally.newton += 1;
            let Some((y, dec, hv)) = bar.newton_step(&x, t) else {
                break 'outer;
            };
            tally.halvings += hv;
            x = y;
            if hv == HALVINGS {
                // No decrease left above round-off: the path ends here.
                break 'outer;
            }
            if dec <= CENTRED {
                break;
            }
        }
        tally.outer += 1;
        path.push(x.p.clone());
        let f = bar.objective(&x).unwrap_or(f64::INFINITY);
        if nu / t <= GAP * f {
            break;
        }
        t *= T_GROWTH;
    }
    if path.last().is_none_or(|p| p != &x.p) {
        path.push(x.p);
    }
    path.reverse();
    path.truncate(6);
    let end = Warm {
        p: path.first().cloned().unwrap_or_default(),
        ceiling,
        t,
        binding: false,
    };
    (path, end, tally)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Cholesky;

    /// On a one-mode scalar-input system the optimum is the Stein solution: with
    /// `X = P^-1`, `X = A X A' / lambda + b b' / (1 - lambda)` (the smallest X of the LMI).
    #[test]
    fn one_mode_optimum_is_the_stein_solution() {
        let a = DMatrix::from_row_slice(2, 2, &[0.9, 0.2, -0.1, 0.7]);
        let b = DVector::from_row_slice(&[0.3, 1.0]);
        let lambda = 0.95;
        let mut step = DMatrix::zeros(2, 3);
        step.view_mut((0, 0), (2, 2)).copy_from(&a);
        step.set_column(2, &b);
        let c = DVector::from_row_slice(&[1.0, -0.5]);
        let (path, _, tally) = solve_peak(&[step.clone(), step], &c, lambda, &[], None);
        let p = path.first().unwrap_or_else(|| panic!("no point"));
        // Stein by iteration.
        let mut x = DMatrix::zeros(2, 2);
        for _ in 0..5000 {
            x = &a * &x * a.transpose() / lambda + &b * b.transpose() / (1.0 - lambda);
        }
        let want = c.dot(&(&x * &c));
        let got = c.dot(
            &Cholesky::new(p.clone())
                .unwrap_or_else(|| panic!("P"))
                .solve(&c),
        );
        assert!(tally.newton > 0 && tally.phase1);
        assert!(
            got >= want * (1.0 - 1e-9) && got <= want * (1.0 + 1e-4),
            "{got} vs {want}"
        );
    }
}
