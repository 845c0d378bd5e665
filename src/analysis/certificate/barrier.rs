//! The core of a path-following barrier method in a symmetric matrix variable P: barrier terms
//! `F(P) + s M = alpha E' P E - N' P N + K + s M`, `phi = -sum log det`, damped Newton steps in
//! the coordinates where the current P is the identity, backtracking that keeps every term
//! positive definite (Cholesky). Used by the peak bound ([`super::safety`], its own path and
//! phase 1) and by the dense single-P certificate ([`super::dense`], a method of centres).
//!
//! **Cost.** The variables are P's entries only (m = n (n + 1) / 2); the Newton system
//! `H d = -g` is formed in O(m^2) from a few n x n products per term (`tr(S L(E_ab) S L(E_cd))`
//! splits into products of entries of `E S E'`, `E S N'`, `N S N'`) and factored densely
//! (m^3 / 3 flops: about 0.3 GFlop at n = 44, 4 GFlop at n = 68).
//!
//! Nothing here is trusted: callers check the returned P by the same Cholesky and eigenvalue
//! checks as any solver's.

use nalgebra::{Cholesky, DMatrix, DVector, Dyn};

/// Factor of t per outer step.
pub(super) const T_GROWTH: f64 = 8.0;
/// Relative suboptimality `nu / (t f)` at which the path stops.
pub(super) const GAP: f64 = 1e-5;
/// Newton decrement `lambda^2 / 2` at which a centring stops.
pub(super) const CENTRED: f64 = 1e-4;
/// Halvings of a line search before the step is given up.
pub(super) const HALVINGS: usize = 60;

/// One barrier term `F(P) + s M = alpha E' P E - N' P N + K + s M` (q x q), `-log det` of it.
pub(super) struct Term {
    /// Weight of `-log det` of this term in the barrier (1: plain).
    pub(super) weight: f64,
    /// Weight of `E' P E`.
    pub(super) alpha: f64,
    /// n x q.
    pub(super) e: DMatrix<f64>,
    /// n x q.
    pub(super) n: DMatrix<f64>,
    /// q x q.
    pub(super) k: DMatrix<f64>,
    /// Coefficient of the phase-1 variable s (q x q), if any.
    pub(super) m: Option<DMatrix<f64>>,
}

impl Term {
    /// `F(P) + s M`, symmetrised.
    pub(super) fn value(&self, p: &DMatrix<f64>, s: f64) -> DMatrix<f64> {
        let mut f = self.e.transpose() * p * &self.e * self.alpha
            - self.n.transpose() * p * &self.n
            + &self.k;
        if let Some(m) = &self.m {
            f += m * s;
        }
        (&f + f.transpose()) * 0.5
    }
}

/// The objective: `t c' P^-1 c` (the peak bound), or `t s` (phase 1).
pub(super) enum Objective {
    /// `c' P^-1 c`.
    Peak(DVector<f64>),
    /// The phase-1 variable s.
    Phase1,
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

/// Columns per panel of [`blocked_cholesky`].
const PANEL: usize = 96;

/// The lower Cholesky factor of a symmetric positive definite matrix (its lower triangle read),
/// by panels: the trailing update is one matrix product per panel (nalgebra's gemm), which is
/// where the m^3 / 3 flops of a Newton system go. None when it is not positive definite.
pub(super) fn blocked_cholesky(mut a: DMatrix<f64>) -> Option<DMatrix<f64>> {
    let m = a.nrows();
    let mut k = 0;
    while k < m {
        let b = PANEL.min(m - k);
        let l11 = Cholesky::new(a.view((k, k), (b, b)).into_owned())?.l();
        let r = m - k - b;
        if r > 0 {
            // L21 = A21 L11^-T, then A22 -= L21 L21'.
            let y = l11.solve_lower_triangular(&a.view((k + b, k), (r, b)).transpose())?;
            let l21 = y.transpose();
            a.view_mut((k + b, k + b), (r, r)).gemm(-1.0, &l21, &y, 1.0);
            a.view_mut((k + b, k), (r, b)).copy_from(&l21);
        }
        a.view_mut((k, k), (b, b)).copy_from(&l11);
        k += b;
    }
    // The strict upper triangle still holds A's entries.
    a.fill_upper_triangle(0.0, 1);
    if a.iter().all(|v| v.is_finite()) {
        Some(a)
    } else {
        None
    }
}

/// x with `L L' x = g` for the factor of [`blocked_cholesky`].
fn solve_factored(l: &DMatrix<f64>, g: &DVector<f64>) -> Option<DVector<f64>> {
    let y = l.solve_lower_triangular(g)?;
    l.transpose().solve_upper_triangular(&y)
}

/// Index of the symmetric basis: `(i, j)` with `i <= j`, `E_ii = e_i e_i'`,
/// `E_ij = e_i e_j' + e_j e_i'`.
pub(super) fn basis(n: usize) -> Vec<(usize, usize)> {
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
pub(super) struct Barrier {
    /// P is n x n.
    pub(super) n: usize,
    /// The terms, each kept positive definite.
    pub(super) terms: Vec<Term>,
    /// What the path minimises.
    pub(super) objective: Objective,
    /// P's coordinates ([`basis`]).
    pub(super) basis: Vec<(usize, usize)>,
}

/// The state of the path: P and (phase 1) s.
#[derive(Clone)]
pub(super) struct Point {
    /// P.
    pub(super) p: DMatrix<f64>,
    /// The phase-1 variable (0 otherwise).
    pub(super) s: f64,
}

impl Barrier {
    /// Sum of the terms' sizes (the barrier parameter).
    pub(super) fn nu(&self) -> f64 {
        self.terms
            .iter()
            .map(|t| t.weight * t.k.nrows() as f64)
            .sum()
    }

    fn has_s(&self) -> bool {
        matches!(self.objective, Objective::Phase1)
    }

    /// `f(P)` (without t): `c' P^-1 c` or s; None when P is not positive definite.
    pub(super) fn objective(&self, x: &Point) -> Option<f64> {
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
            phi -= 2.0 * t.weight * ld;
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
            let (a, w) = (term.alpha, term.weight);
            let see = &term.e * s * term.e.transpose();
            let sen = &term.e * s * term.n.transpose();
            let snn = &term.n * s * term.n.transpose();
            // d(-log det F) / d(e_a e_b') = -(alpha E S E' - N S N')[a, b].
            let grad = -(&see * a - &snn) * w;
            for (r, v) in coords_of(b, &grad).into_iter().enumerate() {
                g[r] += v;
            }
            add_hessian(&mut h, b, |i, j, k, l| {
                w * (a * a * see[(j, k)] * see[(l, i)]
                    - a * sen[(j, k)] * sen[(i, l)]
                    - a * sen[(k, j)] * sen[(l, i)]
                    + snn[(j, k)] * snn[(l, i)])
            });
            if let (Some(mm), true) = (&term.m, self.has_s()) {
                let sms = s * mm * s;
                g[m] -= w * (s * mm).trace();
                h[(m, m)] += w * (&sms * mm).trace();
                let cross =
                    &term.e * &sms * term.e.transpose() * a - &term.n * &sms * term.n.transpose();
                for (r, v) in coords_of(b, &cross).into_iter().enumerate() {
                    h[(r, m)] += w * v;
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
                    weight: t.weight,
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
    pub(super) fn newton_step(&self, x: &Point, t: f64) -> Option<(Point, f64, usize)> {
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
            if let Some(ch) = blocked_cholesky(hr) {
                break ch;
            }
            reg = if reg == 0.0 { 1e-14 } else { reg * 100.0 };
            if reg > 1e-4 {
                return None;
            }
        };
        let d = -solve_factored(&ch, &g)?;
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

/// Whether P is strictly inside every term.
pub(super) fn feasible(terms: &[Term], p: &DMatrix<f64>) -> bool {
    terms
        .iter()
        .all(|t| Cholesky::new(t.value(p, 0.0)).is_some())
}

/// P scaled down by halves until strictly feasible (at most 60 halvings).
pub(super) fn scaled_into(terms: &[Term], p: &DMatrix<f64>) -> Option<DMatrix<f64>> {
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
pub(super) fn follow(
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

#[cfg(test)]
mod tests {
    use super::*;

    /// The panel factor equals nalgebra's unblocked one (several panels and a ragged last one),
    /// and refuses an indefinite matrix.
    #[test]
    fn blocked_cholesky_matches_the_plain_one() {
        let m = 2 * PANEL + 17;
        let a = DMatrix::from_fn(m, m, |i, j| ((i * 7 + j * 13) % 11) as f64 / 11.0 - 0.5);
        let spd = &a * a.transpose() + DMatrix::identity(m, m);
        let l = blocked_cholesky(spd.clone()).unwrap_or_else(|| panic!("not factored"));
        let want = Cholesky::new(spd.clone())
            .unwrap_or_else(|| panic!("nalgebra"))
            .l();
        assert!(
            (&l - &want).amax() < 1e-10 * want.amax(),
            "{}",
            (&l - &want).amax()
        );
        let g = DVector::from_fn(m, |i, _| i as f64);
        let x = solve_factored(&l, &g).unwrap_or_else(|| panic!("solve"));
        assert!((&spd * &x - &g).amax() < 1e-8 * g.amax());
        let mut bad = spd;
        bad[(m - 1, m - 1)] = -1.0;
        assert!(blocked_cholesky(bad).is_none());
    }
}
