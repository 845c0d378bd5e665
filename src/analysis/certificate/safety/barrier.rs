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
//! Nothing here is trusted: the caller checks the returned P by the same Cholesky and
//! eigenvalue checks as any solver's, and recomputes the bound from it.

use nalgebra::{Cholesky, DMatrix, DVector, Dyn};

/// Factor of t per outer step.
const T_GROWTH: f64 = 8.0;
/// Relative suboptimality `nu / (t f)` at which the path stops.
const GAP: f64 = 1e-5;
/// Newton decrement `lambda^2 / 2` at which a centring stops.
const CENTRED: f64 = 1e-4;
/// Newton steps of one solve (phase 1 and 2 together).
const NEWTON_BUDGET: usize = 400;
/// The LMIs are posed with `diag(lambda P, 1 - lambda)` shrunk by this factor: room for the
/// round-off of the check and for the lift's coupling (a homogeneous margin, so that scaling
/// P keeps it).
const RELATIVE_MARGIN: f64 = 1e-5;
/// The ceiling on P's eigenvalues over the largest of the first phase-1 point (kept along
/// warm starts; the caller raises it while it binds and the bound improves).
const CEILING: f64 = 1e3;
/// Halvings of a line search before the step is given up.
const HALVINGS: usize = 60;

/// One barrier term `F(P) + s M = alpha E' P E - N' P N + K + s M` (q x q), `-log det` of it.
struct Term {
    alpha: f64,
    /// n x q.
    e: DMatrix<f64>,
    /// n x q.
    n: DMatrix<f64>,
    /// q x q.
    k: DMatrix<f64>,
    /// Coefficient of the phase-1 variable s (q x q), if any.
    m: Option<DMatrix<f64>>,
}

impl Term {
    fn value(&self, p: &DMatrix<f64>, s: f64) -> DMatrix<f64> {
        let mut f = self.e.transpose() * p * &self.e * self.alpha
            - self.n.transpose() * p * &self.n
            + &self.k;
        if let Some(m) = &self.m {
            f += m * s;
        }
        (&f + f.transpose()) * 0.5
    }
}

/// The objective: `t c' P^-1 c` (phase 2) or `t s` (phase 1).
enum Objective {
    Peak(DVector<f64>),
    Phase1,
}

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
}

/// What one solve cost.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(super) struct BarrierTally {
    /// Newton steps (each one factorisation of the m x m system).
    pub(super) newton: usize,
    /// Whether a phase 1 ran.
    pub(super) phase1: bool,
    /// Newton steps of the phase 1.
    pub(super) phase1_newton: usize,
    /// Centrings of phase 2 (outer steps of the path).
    pub(super) outer: usize,
    /// Line-search halvings over all steps.
    pub(super) halvings: usize,
}

/// Index of the symmetric basis: `(i, j)` with `i <= j`, `E_ii = e_i e_i'`,
/// `E_ij = e_i e_j' + e_j e_i'`.
fn basis(n: usize) -> Vec<(usize, usize)> {
    let mut b = Vec::with_capacity(n * (n + 1) / 2);
    for j in 0..n {
        for i in 0..=j {
            b.push((i, j));
        }
    }
    b
}

/// The symmetric matrix of a coordinate vector.
fn matrix_of(b: &[(usize, usize)], v: &[f64], n: usize) -> DMatrix<f64> {
    let mut d = DMatrix::zeros(n, n);
    for (&(i, j), &x) in b.iter().zip(v) {
        d[(i, j)] = x;
        d[(j, i)] = x;
    }
    d
}

/// The coordinates of the gradient given as the matrix `G[a, b] = df / d(e_a e_b')`.
fn coords_of(b: &[(usize, usize)], g: &DMatrix<f64>) -> Vec<f64> {
    b.iter()
        .map(|&(i, j)| {
            if i == j {
                g[(i, i)]
            } else {
                g[(i, j)] + g[(j, i)]
            }
        })
        .collect()
}

/// Adds `sum over parts(ij), parts(kl) of phi(a, b, c, d)` to the Hessian (upper triangle).
fn add_hessian(
    h: &mut DMatrix<f64>,
    b: &[(usize, usize)],
    phi: impl Fn(usize, usize, usize, usize) -> f64,
) {
    for (q, &(k, l)) in b.iter().enumerate() {
        for (p, &(i, j)) in b.iter().enumerate().take(q + 1) {
            let mut v = phi(i, j, k, l);
            if k != l {
                v += phi(i, j, l, k);
            }
            if i != j {
                v += phi(j, i, k, l);
                if k != l {
                    v += phi(j, i, l, k);
                }
            }
            h[(p, q)] += v;
        }
    }
}

/// The barrier problem of one solve.
struct Barrier {
    n: usize,
    terms: Vec<Term>,
    objective: Objective,
    basis: Vec<(usize, usize)>,
}

/// The state of the path: P and (phase 1) s.
#[derive(Clone)]
struct Point {
    p: DMatrix<f64>,
    s: f64,
}

impl Barrier {
    fn nu(&self) -> f64 {
        self.terms.iter().map(|t| t.k.nrows() as f64).sum()
    }

    fn has_s(&self) -> bool {
        matches!(self.objective, Objective::Phase1)
    }

    /// `f(P)` (without t): `c' P^-1 c` or s; None when P is not positive definite.
    fn objective(&self, x: &Point) -> Option<f64> {
        match &self.objective {
            Objective::Peak(c) => {
                let ch = Cholesky::new(x.p.clone())?;
                Some(c.dot(&ch.solve(c)))
            }
            Objective::Phase1 => Some(x.s),
        }
    }

    /// The inverses of every term at x (None outside the domain) and `phi(x)`.
    fn inverses(&self, x: &Point) -> Option<(Vec<DMatrix<f64>>, f64)> {
        let mut phi = 0.0;
        let mut out = Vec::with_capacity(self.terms.len());
        for t in &self.terms {
            let ch: Cholesky<f64, Dyn> = Cholesky::new(t.value(&x.p, x.s))?;
            let l = ch.l_dirty();
            let mut ld = 0.0;
            for i in 0..l.nrows() {
                let d = l[(i, i)];
                if !(d > 0.0 && d.is_finite()) {
                    return None;
                }
                ld += d.ln();
            }
            phi -= 2.0 * ld;
            out.push(ch.inverse());
        }
        Some((out, phi))
    }

    /// `t f + phi` at x, None outside the domain.
    fn merit(&self, x: &Point, t: f64) -> Option<f64> {
        let f = self.objective(x)?;
        let (_, phi) = self.inverses(x)?;
        Some(t * f + phi)
    }

    /// Gradient and Hessian of `t f + phi` at x (coordinates: P's basis, then s).
    fn newton_system(&self, x: &Point, t: f64) -> Option<(DVector<f64>, DMatrix<f64>)> {
        let b = &self.basis;
        let m = b.len();
        let dim = m + usize::from(self.has_s());
        let mut h = DMatrix::zeros(dim, dim);
        let mut g = DVector::zeros(dim);
        let (inv, _) = self.inverses(x)?;
        for (term, s) in self.terms.iter().zip(&inv) {
            let a = term.alpha;
            let see = &term.e * s * term.e.transpose();
            let sen = &term.e * s * term.n.transpose();
            let snn = &term.n * s * term.n.transpose();
            // d(-log det F) / d(e_a e_b') = -(alpha E S E' - N S N')[a, b].
            let grad = -(&see * a - &snn);
            for (r, v) in coords_of(b, &grad).into_iter().enumerate() {
                g[r] += v;
            }
            add_hessian(&mut h, b, |i, j, k, l| {
                a * a * see[(j, k)] * see[(l, i)]
                    - a * sen[(j, k)] * sen[(i, l)]
                    - a * sen[(k, j)] * sen[(l, i)]
                    + snn[(j, k)] * snn[(l, i)]
            });
            if let (Some(mm), true) = (&term.m, self.has_s()) {
                let sms = s * mm * s;
                g[m] -= (s * mm).trace();
                h[(m, m)] += (&sms * mm).trace();
                let cross =
                    &term.e * &sms * term.e.transpose() * a - &term.n * &sms * term.n.transpose();
                for (r, v) in coords_of(b, &cross).into_iter().enumerate() {
                    h[(r, m)] += v;
                }
            }
        }
        match &self.objective {
            Objective::Peak(c) => {
                let q = Cholesky::new(x.p.clone())?.inverse();
                let y = &q * c;
                let grad = &y * y.transpose() * (-t);
                for (r, v) in coords_of(b, &grad).into_iter().enumerate() {
                    g[r] += v;
                }
                add_hessian(&mut h, b, |i, j, k, l| {
                    t * (y[i] * q[(j, k)] * y[l] + y[k] * q[(l, i)] * y[j])
                });
            }
            Objective::Phase1 => g[m] += t,
        }
        h.fill_lower_triangle_with_upper_triangle();
        Some((g, h))
    }

    /// This barrier in the coordinates `P = L Pt L'` (Pt = I at the current point, which
    /// keeps the Newton system well conditioned; Newton's step does not depend on them).
    fn scaled(&self, l: &DMatrix<f64>, l_inv: &DMatrix<f64>) -> Barrier {
        let lt = l.transpose();
        Barrier {
            n: self.n,
            terms: self
                .terms
                .iter()
                .map(|t| Term {
                    alpha: t.alpha,
                    e: &lt * &t.e,
                    n: &lt * &t.n,
                    k: t.k.clone(),
                    m: t.m.clone(),
                })
                .collect(),
            objective: match &self.objective {
                Objective::Peak(c) => Objective::Peak(l_inv * c),
                Objective::Phase1 => Objective::Phase1,
            },
            basis: self.basis.clone(),
        }
    }

    /// One damped Newton step at t; returns the new point, `lambda^2 / 2` and the halvings.
    fn newton_step(&self, x: &Point, t: f64) -> Option<(Point, f64, usize)> {
        let l = Cholesky::new(x.p.clone())?.l();
        let l_inv = l.clone().try_inverse()?;
        let here = Point {
            p: DMatrix::identity(self.n, self.n),
            s: x.s,
        };
        let (g, h) = self.scaled(&l, &l_inv).newton_system(&here, t)?;
        let scale = h.diagonal().amax().max(f64::MIN_POSITIVE);
        let mut reg = 0.0;
        let ch = loop {
            let mut hr = h.clone();
            if reg > 0.0 {
                for i in 0..hr.nrows() {
                    hr[(i, i)] += reg * scale;
                }
            }
            if let Some(ch) = Cholesky::new(hr) {
                break ch;
            }
            reg = if reg == 0.0 { 1e-14 } else { reg * 100.0 };
            if reg > 1e-4 {
                return None;
            }
        };
        let d = -ch.solve(&g);
        let dec = -g.dot(&d) / 2.0;
        let m = self.basis.len();
        let dp = &l * matrix_of(&self.basis, &d.as_slice()[..m], self.n) * l.transpose();
        let ds = if self.has_s() { d[m] } else { 0.0 };
        let f0 = self.merit(x, t)?;
        let mut step = 1.0;
        for h in 0..HALVINGS {
            let y = Point {
                p: &x.p + &dp * step,
                s: x.s + ds * step,
            };
            if let Some(f) = self.merit(&y, t) {
                if f <= f0 - 0.25 * step * 2.0 * dec {
                    return Some((y, dec, h));
                }
            }
            step *= 0.5;
        }
        // No decrease at round-off level: the point is as central as it gets.
        Some((x.clone(), 0.0, HALVINGS))
    }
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
            alpha: lambda * (1.0 - RELATIVE_MARGIN),
            e: e.clone(),
            n: s.columns(0, n + 1).into_owned(),
            k: k.clone(),
            m: None,
        })
        .collect();
    terms.push(Term {
        alpha: 1.0,
        e: DMatrix::identity(n, n),
        n: DMatrix::zeros(n, n),
        k: DMatrix::zeros(n, n),
        m: None,
    });
    for x in starts {
        terms.push(Term {
            alpha: 0.0,
            e: DMatrix::zeros(n, 1),
            n: DMatrix::from_column_slice(n, 1, x.as_slice()),
            k: DMatrix::from_element(1, 1, 1.0),
            m: None,
        });
    }
    terms
}

/// Whether P is strictly inside every term.
fn feasible(terms: &[Term], p: &DMatrix<f64>) -> bool {
    terms
        .iter()
        .all(|t| Cholesky::new(t.value(p, 0.0)).is_some())
}

/// P scaled down by halves until strictly feasible (at most 60 halvings).
fn scaled_into(terms: &[Term], p: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let mut q = p.clone();
    for _ in 0..60 {
        if feasible(terms, &q) {
            return Some(q);
        }
        q *= 0.5;
    }
    None
}

/// Runs the path from x at t0 until the gap test or the budget; returns the last point and
/// the steps spent; `stop` ends it early (phase 1: s < 0).
fn follow(
    bar: &Barrier,
    mut x: Point,
    mut t: f64,
    budget: &mut usize,
    tally: &mut BarrierTally,
    stop: impl Fn(&Point) -> bool,
) -> Option<Point> {
    let nu = bar.nu();
    loop {
        // Centre at t.
        loop {
            if *budget == 0 {
                return None;
            }
            *budget -= 1;
            tally.newton += 1;
            let (y, dec, hv) = bar.newton_step(&x, t)?;
            tally.halvings += hv;
            x = y;
            if stop(&x) {
                return Some(x);
            }
            if dec <= CENTRED {
                break;
            }
        }
        let f = bar.objective(&x)?;
        if nu / t <= GAP * f.abs().max(f64::MIN_POSITIVE) {
            return Some(x);
        }
        t *= T_GROWTH;
    }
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
            alpha: lambda,
            e: eye.clone(),
            n: s.columns(0, n).into_owned(),
            k: DMatrix::zeros(n, n),
            m: Some(eye.clone()),
        })
        .collect();
    p1.push(Term {
        alpha: 1.0,
        e: eye.clone(),
        n: DMatrix::zeros(n, n),
        k: DMatrix::zeros(n, n),
        m: None,
    });
    p1.push(Term {
        alpha: -1.0,
        e: eye.clone(),
        n: DMatrix::zeros(n, n),
        k: eye.clone(),
        m: None,
    });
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
    terms.push(Term {
        alpha: -1.0,
        e: DMatrix::identity(n, n),
        n: DMatrix::zeros(n, n),
        k: DMatrix::identity(n, n) * ceiling,
        m: None,
    });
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
        loop {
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
    };
    (path, end, tally)
}

#[cfg(test)]
mod tests {
    use super::*;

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
