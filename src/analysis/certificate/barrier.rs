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

use nalgebra::{Cholesky, DMatrix, DMatrixView, DMatrixViewMut, DVector, Dyn};

/// Factor of t per outer step.
pub(super) const T_GROWTH: f64 = 8.0;
/// Relative suboptimality `nu / (t f)` at which the path stops (1e-4 of `c' P^-1 c` is 5e-5 of
/// the bound; the tenfold smaller gap cost one more centring, the longest of the path).
pub(super) const GAP: f64 = 1e-4;
/// Newton decrement `lambda^2 / 2` at which a centring stops.
pub(super) const CENTRED: f64 = 1e-4;
/// Newton steps of one centring before t grows anyway. Near the end of the path the Newton
/// system is singular to working precision (it is factored with a regularisation), the
/// decrement then falls by about 2 % per step and a centring to [`CENTRED`] takes hundreds of
/// steps for no measurable gain in the objective; early centrings need 5 to 10 (thesis
/// platoon, followers 1-6: the same bounds to 0.01 m, 552 s -> 89 s with the faster Hessian).
pub(super) const CENTRING_STEPS: usize = 15;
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
    /// `alpha P + c I` (n x n): `P > 0` is `(1, 0)`, `P < c I` is `(-1, c)`.
    pub(super) fn identity_bound(n: usize, alpha: f64, c: f64) -> Term {
        Term {
            weight: 1.0,
            alpha,
            e: DMatrix::identity(n, n),
            n: DMatrix::zeros(n, n),
            k: DMatrix::identity(n, n) * c,
            m: None,
        }
    }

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

/// Size at and below which a diagonal block is factored (or a triangular solve done) by
/// nalgebra's unblocked routines.
const LEAF: usize = 64;
/// Columns of L at and below which `B L^-T` is solved directly.
const SOLVE_LEAF: usize = 32;
/// Columns per block of the trailing update (one matrix product each).
const UPDATE_BLOCK: usize = 64;
/// Trailing updates (by columns) and triangular solves (by rows) from this size on are split
/// between two threads: every entry is computed by the same products either way.
const PARALLEL_UPDATE: usize = 256;

/// The lower Cholesky factor of a symmetric positive definite matrix (its lower triangle
/// read), recursive by halves: `L11 = chol(A11)`, `L21 = A21 L11^-T` (itself recursive),
/// `A22 -= L21 L21'` on the lower triangle only, `L22 = chol(A22)`. Nearly all of the m^3 / 3
/// flops are then matrix products (nalgebra's gemm), half of them on a second thread for
/// large systems. None when it is not positive definite.
pub(super) fn blocked_cholesky(mut a: DMatrix<f64>) -> Option<DMatrix<f64>> {
    factor_in_place(&mut a.view_range_mut(.., ..))?;
    // The strict upper triangle still holds A's entries.
    a.fill_upper_triangle(0.0, 1);
    if a.iter().all(|v| v.is_finite()) {
        Some(a)
    } else {
        None
    }
}

/// [`blocked_cholesky`] on a view: its lower triangle becomes L (the upper is left as is).
fn factor_in_place(a: &mut DMatrixViewMut<'_, f64>) -> Option<()> {
    let n = a.nrows();
    if n <= LEAF {
        let mut block = a.clone_owned();
        block.fill_upper_triangle_with_lower_triangle();
        let l = Cholesky::new(block)?.l();
        a.copy_from(&l);
        return Some(());
    }
    let n1 = n / 2;
    let (mut left, mut right) = a.columns_range_pair_mut(0..n1, n1..n);
    {
        let (mut top, mut bottom) = left.rows_range_pair_mut(0..n1, n1..n);
        factor_in_place(&mut top)?;
        let l11 = top.as_view();
        if bottom.nrows() >= PARALLEL_UPDATE {
            // The rows of `B L^-T` are independent: half of them on a second thread.
            let half = bottom.nrows() / 2;
            let (mut upper, mut lower) = bottom.rows_range_pair_mut(0..half, half..);
            let (a, b) = std::thread::scope(|scope| {
                let other = scope.spawn(|| solve_right_lower_transposed(&mut lower, &l11));
                let mine = solve_right_lower_transposed(&mut upper, &l11);
                (mine, other.join().ok().flatten())
            });
            a?;
            b?;
        } else {
            solve_right_lower_transposed(&mut bottom, &l11)?;
        }
    }
    let l21 = left.rows(n1, n - n1);
    let mut a22 = right.rows_mut(n1, n - n1);
    lower_update(&mut a22, &l21);
    factor_in_place(&mut a22)
}

/// `B := B L^-T` for L lower triangular (the lower triangle of `l` read), recursive by halves.
fn solve_right_lower_transposed(
    b: &mut DMatrixViewMut<'_, f64>,
    l: &DMatrixView<'_, f64>,
) -> Option<()> {
    let k = l.nrows();
    if k <= SOLVE_LEAF {
        // Column by column: X[:, j] = (B[:, j] - sum_{i<j} X[:, i] L[j, i]) / L[j, j], each an
        // update of one long contiguous column (nalgebra's solve runs down the short rows).
        for j in 0..k {
            for i in 0..j {
                let (xi, mut bj) = b.columns_range_pair_mut(i, j);
                bj.axpy(-l[(j, i)], &xi, 1.0);
            }
            let d = l[(j, j)];
            if !(d > 0.0 && d.is_finite()) {
                return None;
            }
            b.column_mut(j).scale_mut(1.0 / d);
        }
        return Some(());
    }
    let k1 = k / 2;
    let (mut b1, mut b2) = b.columns_range_pair_mut(0..k1, k1..k);
    solve_right_lower_transposed(&mut b1, &l.view((0, 0), (k1, k1)))?;
    b2.gemm(-1.0, &b1, &l.view((k1, 0), (k - k1, k1)).transpose(), 1.0);
    solve_right_lower_transposed(&mut b2, &l.view((k1, k1), (k - k1, k - k1)))
}

/// `A -= L L'` on the lower triangle of A (block columns below the diagonal blocks).
fn lower_update(a: &mut DMatrixViewMut<'_, f64>, l: &DMatrixView<'_, f64>) {
    let n = a.nrows();
    if n < PARALLEL_UPDATE {
        lower_update_columns(a, l, 0);
        return;
    }
    // Block column j costs about n - j: the first 1 - 1/sqrt(2) of the columns are half.
    let split = ((n as f64 * (1.0 - std::f64::consts::FRAC_1_SQRT_2)) as usize).max(1);
    let (mut first, mut second) = a.columns_range_pair_mut(0..split, split..n);
    std::thread::scope(|scope| {
        scope.spawn(|| lower_update_columns(&mut second, l, split));
        lower_update_columns(&mut first, l, 0);
    });
}

/// [`lower_update`] for the columns `c0 ..` of A given as `a` (all of A's rows).
fn lower_update_columns(a: &mut DMatrixViewMut<'_, f64>, l: &DMatrixView<'_, f64>, c0: usize) {
    let (n, width) = (a.nrows(), a.ncols());
    let mut j = 0;
    while j < width {
        let w = UPDATE_BLOCK.min(width - j);
        let row = c0 + j;
        a.view_mut((row, j), (n - row, w)).gemm(
            -1.0,
            &l.rows(row, n - row),
            &l.rows(row, w).transpose(),
            1.0,
        );
        j += w;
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

/// Basis size from which the Hessian's columns are written by two threads (n = 20 and up:
/// below it a thread costs more than it saves). The entries do not depend on the split.
const PARALLEL_COLUMNS: usize = 200;

/// The first `len` entries of column c of a.
fn col(a: &DMatrix<f64>, c: usize, len: usize) -> &[f64] {
    let rows = a.nrows();
    &a.as_slice()[c * rows..c * rows + len]
}

/// The Hessian of the barrier and the objective in P's basis, gathered as products of n x n
/// matrices: every term's `tr(S L(E_ab) S L(E_cd))` is a sum of products `X[b, c] Y[d, a]`,
/// with X, Y among `E S E'`, `E S N'`, `N S N'` (and for the objective `P^-1`, `y y'`).
#[derive(Default)]
struct HessianParts {
    /// `(c, A)`, A symmetric: `c (A_jk A_il + A_jl A_ik)`.
    symmetric: Vec<(f64, DMatrix<f64>)>,
    /// `(c, B, B')`: `c (B_jk B_il + B_kj B_li + B_jl B_ik + B_lj B_ki)`.
    skew: Vec<(f64, DMatrix<f64>, DMatrix<f64>)>,
    /// `(t, Q, y)`: `t (y_i y_l Q_jk + y_j y_k Q_il + y_i y_k Q_jl + y_j y_l Q_ik)`.
    objective: Option<(f64, DMatrix<f64>, DVector<f64>)>,
}

impl HessianParts {
    /// Adds to the upper triangle of the m x m Hessian block (`h[(p, q)]`, p <= q).
    ///
    /// Why this shape: summing `phi(a, b, c, d)` over the two orders of each basis pair
    /// entry by entry was half of a Newton step's time at n = 44; here, for a fixed column
    /// q = (k, l) and row block j, the rows i run down contiguous columns of the factors (a
    /// few fused multiply-adds per entry), and the symmetric factors need two products where
    /// the plain sum has four. The sums above count `(i, j)` and `(j, i)` once each, so an
    /// entry with `i = j` (or `k = l`) is halved.
    fn write_upper(&self, h: &mut DMatrix<f64>, basis: &[(usize, usize)], n: usize) {
        let dim = h.nrows();
        let m = basis.len();
        let hs = &mut h.as_mut_slice()[..m * dim];
        // Column q costs about q entries: the first m / sqrt(2) columns are half the work.
        let split = if m >= PARALLEL_COLUMNS {
            (m as f64 / std::f64::consts::SQRT_2) as usize
        } else {
            m
        };
        let (first, second) = hs.split_at_mut(split * dim);
        std::thread::scope(|scope| {
            if split < m {
                scope.spawn(|| self.write_columns(second, dim, &basis[split..], n));
            }
            self.write_columns(first, dim, &basis[..split], n);
        });
    }

    /// [`Self::write_upper`] for the columns `columns` (`dim` rows each) of the basis pairs
    /// `pairs`.
    fn write_columns(&self, columns: &mut [f64], dim: usize, pairs: &[(usize, usize)], n: usize) {
        let mut acc = vec![0.0; n];
        for (q, &(k, l)) in pairs.iter().enumerate() {
            {
                let column = &mut columns[q * dim..(q + 1) * dim];
                for j in 0..=l {
                    let len = if j < l { j + 1 } else { k + 1 };
                    let base = j * (j + 1) / 2;
                    let out = &mut acc[..len];
                    out.fill(0.0);
                    for (c, a) in &self.symmetric {
                        let (ajk, ajl) = (c * a[(j, k)], c * a[(j, l)]);
                        let (al, ak) = (col(a, l, len), col(a, k, len));
                        for ((o, x), y) in out.iter_mut().zip(al).zip(ak) {
                            *o += ajk * x + ajl * y;
                        }
                    }
                    for (c, b, bt) in &self.skew {
                        let (bjk, bkj) = (c * b[(j, k)], c * b[(k, j)]);
                        let (bjl, blj) = (c * b[(j, l)], c * b[(l, j)]);
                        let (bil, bli) = (col(b, l, len), col(bt, l, len));
                        let (bik, bki) = (col(b, k, len), col(bt, k, len));
                        for i in 0..len {
                            out[i] += bjk * bil[i] + bkj * bli[i] + bjl * bik[i] + blj * bki[i];
                        }
                    }
                    if let Some((t, qm, y)) = &self.objective {
                        let ys = &y.as_slice()[..len];
                        let yy = t * (y[l] * qm[(j, k)] + y[k] * qm[(j, l)]);
                        let (qk, ql) = (t * y[j] * y[l], t * y[j] * y[k]);
                        let (qil, qik) = (col(qm, l, len), col(qm, k, len));
                        for i in 0..len {
                            out[i] += yy * ys[i] + ql * qil[i] + qk * qik[i];
                        }
                    }
                    let kl = if k == l { 1.0 } else { 2.0 };
                    for (i, (h, o)) in column[base..base + len].iter_mut().zip(out).enumerate() {
                        *h += if i == j { 0.5 } else { 1.0 } * kl * *o;
                    }
                }
            }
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
        let mut parts = HessianParts::default();
        for (term, s) in self.terms.iter().zip(&inv) {
            let (a, w) = (term.alpha, term.weight);
            let with_e = a != 0.0 && term.e.iter().any(|v| *v != 0.0);
            let with_n = term.n.iter().any(|v| *v != 0.0);
            let see = &term.e * s * term.e.transpose();
            let snn = &term.n * s * term.n.transpose();
            // d(-log det F) / d(e_a e_b') = -(alpha E S E' - N S N')[a, b].
            let grad = -(&see * a - &snn) * w;
            for (r, v) in coords_of(b, &grad).into_iter().enumerate() {
                g[r] += v;
            }
            if with_e {
                parts.symmetric.push((w * a * a, see));
            }
            if with_n {
                parts.symmetric.push((w, snn));
            }
            if with_e && with_n {
                let sen = &term.e * s * term.n.transpose();
                let nes = sen.transpose();
                parts.skew.push((-w * a, sen, nes));
            }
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
                parts.objective = Some((t, q, y));
            }
            Objective::Phase1 => g[m] += t,
        }
        parts.write_upper(&mut h, b, self.n);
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
        for _ in 0..CENTRING_STEPS {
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

    /// The Hessian from [`HessianParts`] equals `sum_terms w tr(S L(B_p) S L(B_q))` plus the
    /// objective's `t (y' B_p Q B_q y + y' B_q Q B_p y)`, each entry formed from the basis
    /// matrices themselves, on terms with every shape the callers use (E and N both non-zero,
    /// N zero, E zero) and a phase-1 variable.
    #[test]
    fn hessian_equals_its_definition() {
        let n = 4;
        let fill = |r: usize, c: usize, seed: usize| {
            DMatrix::from_fn(r, c, |i, j| {
                (((i * 7 + j * 13 + seed * 5) % 11) as f64 - 5.0) / 10.0
            })
        };
        let eye = DMatrix::<f64>::identity(n, n);
        let mut e = DMatrix::zeros(n, n + 1);
        e.view_mut((0, 0), (n, n)).fill_with_identity();
        let mut k = DMatrix::zeros(n + 1, n + 1);
        k[(n, n)] = 0.3;
        let terms = [
            Term {
                weight: 1.0,
                alpha: 0.9,
                e: e.clone(),
                n: fill(n, n + 1, 1) * 0.3,
                k: k.clone(),
                m: None,
            },
            Term {
                weight: 0.7,
                alpha: 0.8,
                e,
                n: fill(n, n + 1, 2) * 0.3,
                k,
                m: Some(DMatrix::identity(n + 1, n + 1)),
            },
            Term::identity_bound(n, 1.0, 0.0),
            Term::identity_bound(n, -1.0, 50.0),
            Term {
                weight: 1.0,
                alpha: 0.0,
                e: DMatrix::zeros(n, 1),
                n: fill(n, 1, 3) * 0.2,
                k: DMatrix::from_element(1, 1, 1.0),
                m: None,
            },
        ];
        let b = basis(n);
        let c = DVector::from_fn(n, |i, _| 1.0 + i as f64);
        let p = &eye * 2.0 + fill(n, n, 4) * 0.1 + fill(n, n, 4).transpose() * 0.1;
        for objective in [Objective::Peak(c.clone()), Objective::Phase1] {
            let bar = Barrier {
                n,
                terms: terms
                    .iter()
                    .map(|t| Term {
                        weight: t.weight,
                        alpha: t.alpha,
                        e: t.e.clone(),
                        n: t.n.clone(),
                        k: t.k.clone(),
                        m: t.m.clone(),
                    })
                    .collect(),
                objective,
                basis: b.clone(),
            };
            let x = Point {
                p: p.clone(),
                s: 0.5,
            };
            let (_, h) = bar
                .newton_system(&x, 3.0)
                .unwrap_or_else(|| panic!("not in the domain"));
            let unit = |r: usize| {
                let mut v = vec![0.0; b.len()];
                v[r] = 1.0;
                matrix_of(&b, &v, n)
            };
            let lin = |t: &Term, d: &DMatrix<f64>| {
                t.e.transpose() * d * &t.e * t.alpha - t.n.transpose() * d * &t.n
            };
            let (inv, _) = bar.inverses(&x).unwrap_or_else(|| panic!("inverses"));
            for r in 0..b.len() {
                for q in 0..b.len() {
                    let (dr, dq) = (unit(r), unit(q));
                    let mut want: f64 = bar
                        .terms
                        .iter()
                        .zip(&inv)
                        .map(|(t, s)| t.weight * (s * lin(t, &dr) * s * lin(t, &dq)).trace())
                        .sum();
                    if let Objective::Peak(c) = &bar.objective {
                        let qi = p.clone().try_inverse().unwrap_or_else(|| panic!("P"));
                        let y = &qi * c;
                        want += 3.0
                            * ((y.transpose() * &dr * &qi * &dq * &y)[(0, 0)]
                                + (y.transpose() * &dq * &qi * &dr * &y)[(0, 0)]);
                    }
                    let got = h[(r, q)];
                    assert!(
                        (got - want).abs() <= 1e-10 * (1.0 + want.abs()),
                        "H[{r}, {q}] = {got}, its definition {want}"
                    );
                }
            }
        }
    }

    /// Written by two threads (m >= [`PARALLEL_COLUMNS`]), the Hessian is the one-thread one
    /// bit for bit.
    #[test]
    fn hessian_split_between_threads_is_the_serial_one() {
        let n = 21;
        let b = basis(n);
        assert!(b.len() >= PARALLEL_COLUMNS);
        let fill = |seed: usize| {
            DMatrix::from_fn(n, n, |i, j| {
                (((i * 7 + j * 13 + seed * 5) % 11) as f64 - 5.0) / 10.0
            })
        };
        let sym = |a: DMatrix<f64>| &a + a.transpose();
        let parts = HessianParts {
            symmetric: vec![(0.7, sym(fill(1))), (1.3, sym(fill(2)))],
            skew: vec![(-0.4, fill(3), fill(3).transpose())],
            objective: Some((
                2.0,
                sym(fill(4)),
                DVector::from_fn(n, |i, _| i as f64 / 7.0),
            )),
        };
        let m = b.len();
        let mut split = DMatrix::zeros(m, m);
        parts.write_upper(&mut split, &b, n);
        let mut serial = DMatrix::zeros(m, m);
        parts.write_columns(serial.as_mut_slice(), m, &b, n);
        assert_eq!(split, serial);
        assert!(split.amax() > 0.0);
    }

    /// The panel factor equals nalgebra's unblocked one (several panels and a ragged last one),
    /// and refuses an indefinite matrix.
    #[test]
    fn blocked_cholesky_matches_the_plain_one() {
        // Large enough that the top level splits its triangular solve and its update between
        // threads.
        let m = 2 * PARALLEL_UPDATE + 17;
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
