//! Certified peak bound on every spacing error under any DoS pattern and any leader
//! acceleration `|a0| <= accel_bound` (docs/certificates.md).
//!
//! **System.** With the leader-input taps of [`crate::analysis::leader_input`], the augmented
//! state `x(k) = [z(k); a(k-1); a(k)]` (reduced z) and input `w(k) = a(k+1)` follow
//! `x(k+1) = A_m x(k) + B_m w(k)` in the mode m of step k. Scaled by the bound (`|w| <= 1`), one
//! `P > 0` and `lambda` in (0, 1) with, for **both** modes,
//! `[A_m B_m]' P [A_m B_m] <= diag(lambda P, 1 - lambda)`
//! give `V(k+1) <= lambda V(k) + (1 - lambda) w(k)^2` whatever the mode sequence, so the
//! ellipsoid `V <= r^2` (`r >= 1`) is invariant and `|c' x| <= r sqrt(c' P^-1 c)` on it: a peak
//! bound valid for every DoS pattern (no dwell-time condition: the same P serves both modes).
//!
//! **Per follower.** The modes are block lower triangular for predecessor-type topologies, so
//! follower i's spacing error `p_{i-1} - p_i - gap` depends only on vehicles 1..i: its LMI is
//! posed on that leading subsystem (exact, and smaller), balanced by an exact power-of-two
//! diagonal similarity, minimising `c' P^-1 c` through the Schur complement
//! `[g, c'; c, P] >= 0`, with a line search over lambda. Every solution is checked on the
//! numbers (Cholesky of P and of both `diag(lambda P, 1 - lambda) - N' P N` with a round-off
//! allowance, smallest eigenvalues) in the coordinates it was solved in, and the bound is
//! recomputed from the checked P (not taken from the solver's objective). The problem is
//! solved on the subspace reachable from formation and its solution lifted to the whole
//! subsystem and checked there (`reachable`): smaller solves that converge, the same checks.
//!
//! **Forced and free.** The run is linear: its error is the response to the leader's
//! accelerations from formation (forced) plus the response to the initial error with the
//! leader cruising (free). The forced part starts at cut 2 inside `V <= r^2` with r^2 the
//! largest V over the vertices of the first three accelerations (both modes of step 1); the
//! free part decays as `sqrt(g V0) lambda^((k-2)/2)` from its value `V0` at cut 2.

use std::cell::RefCell;
use std::ops::ControlFlow;
use std::ops::Range;
use std::time::Instant;

pub mod adversary;
mod barrier;
pub mod class;
pub mod coverage;
mod reachable;

use nalgebra::{Cholesky, DMatrix, DVector, Dyn, SymmetricEigen};
use serde::{Deserialize, Serialize};

use super::error::CertificateError;
use crate::analysis::leader_input::{
    dynamics_fingerprint, extract_leader_input, initial_cut, InitialCut, LeaderInputModel, TAPS,
};
use crate::analysis::modes::Mode;
use crate::analysis::side_by_side::side_by_side;
use crate::core::Scenario;
use crate::linalg::{balance_pair, block_spectral_radius, sym, upper_block_residual};
use crate::lmi::{MatExpr, Problem, SolveOptions, Status};
pub use class::{class_bound, DosClassPoint, SafetyClass};
pub use coverage::{largest_accel, CoveredStart};

/// Settings of the safety analysis.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SafetyConfig {
    /// Largest |leader acceleration| covered (m/s^2).
    pub accel_bound: f64,
    /// Points of the coarse lambda grid (log-spaced in 1 - lambda below 1 - rho^2).
    pub lambda_grid: usize,
    /// Golden-section steps after the grid (one solve each).
    pub lambda_refinements: usize,
    /// Margin of the posed LMIs (on P / (1 - lambda)).
    pub margin: f64,
    /// Bound only followers 1..=m (exact: each follower's bound uses vehicles 1..i only).
    pub followers: Option<usize>,
    /// One P per mode (every transition posed) instead of one P for both.
    pub per_mode: bool,
    /// Vehicles per window of the cascade (each follower's LMI holds its last `window`
    /// vehicles, reading the bounded states of the window before); 0 (default): the whole
    /// leading subsystem, no cascade. A window whose search verifies no bound falls back to
    /// the leading subsystem. Experimental: on the thesis platoon a window that reads coupling
    /// inputs is infeasible at the default margin, and far looser than the leading subsystem
    /// without it (docs/certificates.md).
    pub window: usize,
    /// Pose each follower's forced problem on the subspace reachable from formation (and the
    /// free part on the invariant subspace of its start) instead of the whole leading
    /// subsystem; default true (false: the whole subsystem, for comparison).
    pub reachable: bool,
    /// Follower 2 searches lambda around follower 1's best (three points and one golden step;
    /// the full search when the best lies at an end), followers 3 on around follower 2's best
    /// drifted by -0.1 per follower in `ln(1 - lambda)` (walking on while the best lies at an
    /// end), solved side by side on two workers; false: the full grid for every follower, one
    /// after the other. Default true.
    pub follow_lambda: bool,
    /// Which solver poses the peak problems (the lifts' small Lyapunov solves stay clarabel's).
    pub solver: PeakSolver,
}

/// The solver of the peak problems; every answer is checked the same way.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum PeakSolver {
    /// clarabel's interior-point method on the posed SDP (cost per iteration ~ n^6).
    Clarabel,
    /// The path-following barrier method in P (`barrier`; Newton steps ~ n^6 / 24 flops).
    Barrier,
    /// clarabel up to [`AUTO_CLARABEL_STATES`] states, the barrier method above.
    Auto,
}

/// Rounds of the barrier method at one lambda: P's ceiling is raised by [`CEILING_STEP`]
/// while it binds and the bound improves by more than [`CEILING_GAIN`] (relative).
const CEILING_ROUNDS: usize = 4;
/// Factor of the ceiling per round.
const CEILING_STEP: f64 = 10.0;
/// Relative improvement a raised ceiling must bring to be kept (a lower ceiling keeps P better
/// conditioned, which the lift's check needs).
const CEILING_GAIN: f64 = 1e-3;
/// Improvement below which a raise at the chosen lambda of a large problem is not followed by
/// another (thesis platoon, follower 6: the first raise gained 0.7 %, the second nothing for
/// 69 Newton steps).
const RAISE_AGAIN_GAIN: f64 = 1e-2;

/// Largest problem `PeakSolver::Auto` gives to clarabel.
pub const AUTO_CLARABEL_STATES: usize = 16;

impl SafetyConfig {
    /// The default search for `accel_bound`.
    pub fn new(accel_bound: f64) -> Self {
        SafetyConfig {
            accel_bound,
            lambda_grid: 4,
            lambda_refinements: 4,
            followers: None,
            margin: 1e-4,
            per_mode: false,
            window: 0,
            reachable: true,
            follow_lambda: true,
            solver: PeakSolver::Auto,
        }
    }
}

/// The free part of the bound: `amplitude * exp(-rate (t - start))` for t >= start.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FreeEnvelope {
    /// Envelope at `start`, per follower (m).
    pub amplitude: Vec<f64>,
    /// Decay rate of the envelope, per follower (1/s).
    pub rate: Vec<f64>,
    /// Time the envelope starts (s; the first two-mode cut).
    pub start: f64,
    /// Largest |free spacing error| before `start` (exact, leader cruising), per follower (m).
    pub before_start: Vec<f64>,
    /// Time after which the free envelope is below 10 % of the gap, per follower (s).
    pub below_tenth_gap_after: Vec<f64>,
}

/// The certified safety bound of one strategy (certificate.json's `safety`, written and read).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SafetyBound {
    /// Largest |leader acceleration| covered (m/s^2).
    pub accel_bound: f64,
    /// DoS class covered: `"any"` (every pattern) or a point's class.
    pub class: SafetyClass,
    /// Peak |spacing error| from formation, per follower (m).
    pub forced_max_spacing_error: Vec<f64>,
    /// Gap minus forced bound minus vehicle length, per follower (m).
    pub min_gap_in_formation: Vec<f64>,
    /// Forced plus free bound from the scenario's initial state, per follower (m).
    pub max_spacing_error: Vec<f64>,
    /// The free part's envelope.
    pub free_envelope: FreeEnvelope,
    /// How it was found.
    pub method: String,
    /// lambda chosen per follower.
    pub lambda: Vec<f64>,
    /// LMI solves run.
    pub solves: usize,
    /// Interior-point iterations over all solves.
    pub iterations: usize,
    /// Solves clarabel ended `AlmostSolved` (accepted: every solution is checked on the numbers).
    pub almost_solved: usize,
    /// Per follower, `[forced, leading]`: states of the forced problem (the reachable subspace)
    /// and of the whole leading subsystem.
    pub states: Vec<[usize; 2]>,
    /// Wall time of the whole analysis (ms).
    pub solve_ms: f64,
    /// Per follower, the largest |spacing error| of a run that exists inside the class (a
    /// periodic DoS pattern and a bang-bang leader from formation, [`adversary`]): the true
    /// worst case lies between it and the forced bound.
    pub worst_case_found: Vec<adversary::WorstCase>,
    /// Identity of the error dynamics bounded
    /// ([`crate::analysis::leader_input::dynamics_fingerprint`]): a run of another platoon,
    /// gains, strategy, topology or period is not covered.
    pub dynamics_fingerprint: String,
    /// Identity of the certified scenario's start ([`InitialCut::fingerprint`]): the one start
    /// besides formation that `max_spacing_error` covers.
    pub start_fingerprint: String,
}

/// The bounded signal a window reads from the window before it: the upstream vehicles'
/// reduced states `y = z[cols]`, scaled `y = L ytilde`, lie at every cut k >= 2 in the upstream
/// invariant set, projected: `ytilde' R_m ytilde <= V_m(x_up(k))` in the mode m of step k.
#[derive(Debug, Clone)]
struct Coupling {
    /// `R_m` per mode (q x q), checked against the upstream P's.
    weight: [DMatrix<f64>; 2],
    /// Upstream forced level: `V_m(x_up(k)) <= level` per unit accel_bound.
    level: f64,
    /// Upstream free part: `V_m(x_up(k)) <= free_alpha * free_rho^(k-2)`.
    free_alpha: f64,
    /// Its decay per step.
    free_rho: f64,
}

/// One follower's peak problem on its window of vehicles (balanced coordinates).
struct PeakSystem {
    /// `[A_m b_m B_m]` per mode (normal, attacked): state, leader input, coupling inputs;
    /// n x (n + 1 + q).
    steps: [DMatrix<f64>; 2],
    /// Spacing-error row c (n).
    output: DVector<f64>,
    /// x(2) / accel_bound at the vertices of the first accelerations.
    forced_start: Vec<DVector<f64>>,
    /// x(2) of the free part (leader cruising), both modes of step 1.
    free_start: Vec<DVector<f64>>,
    /// Bounded inputs from the window before (none for a window from vehicle 1).
    coupling: Option<Coupling>,
    /// Balancing exponents: `x = D w`, `D = diag(2^scale)`.
    scale: Vec<i32>,
    /// Reduced-state rows of the window.
    rows: Range<usize>,
    /// States of the whole window when this problem is posed on a subspace of it
    /// ([`reachable`]); None on the whole window.
    whole: Option<usize>,
    /// The P's the barrier method found for this problem, by lambda (a later solve starts
    /// from the one at the largest lambda not above its own: feasible there once scaled).
    warm: RefCell<Vec<(f64, barrier::Warm)>>,
}

/// What one solve cost and how clarabel ended it.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct SolveTally {
    /// Solves run.
    solves: usize,
    /// Interior-point iterations (of the solves that returned a point).
    iterations: usize,
    /// Solves accepted as `AlmostSolved`.
    almost: usize,
    /// Solves by the barrier method (their iterations are Newton steps).
    barrier: usize,
}

impl SolveTally {
    /// Adds another tally.
    fn add(&mut self, other: SolveTally) {
        self.solves += other.solves;
        self.iterations += other.iterations;
        self.almost += other.almost;
        self.barrier += other.barrier;
    }
}

/// A checked solution of one peak problem at one lambda.
#[derive(Debug, Clone)]
struct PeakSolution {
    lambda: f64,
    /// `r sqrt(c' P^-1 c)`: forced bound per unit accel_bound (k >= 2).
    forced_gain: f64,
    /// `sqrt(c' P^-1 c alpha)`: free envelope at cut 2 (m).
    free_amplitude: f64,
    /// Forced level `r^2`: `V_m(x(k)) <= level` for k >= 2 per unit accel_bound.
    level: f64,
    /// Free envelope of V: `V_m(x_free(k)) <= free_alpha free_rho^(k-2)`.
    free_alpha: f64,
    /// Its decay per step.
    free_rho: f64,
    /// The checked P's (balanced coordinates).
    p: [DMatrix<f64>; 2],
}

impl PeakSolution {
    /// What a search ranks by: the forced gain, or for a free problem (no input) its envelope.
    fn cost(&self, free_only: bool) -> f64 {
        if free_only {
            self.free_amplitude
        } else {
            self.forced_gain
        }
    }
}

/// `[A b B]` of the augmented window `rows` in mode `mode` (state `[z[rows]; a(k-1); a(k)]`,
/// inputs `a(k+1)` and `z[cols]`); the bound and the worst-case search both use it.
fn window_step(
    model: &LeaderInputModel,
    mode: Mode,
    rows: &Range<usize>,
    cols: &[usize],
) -> DMatrix<f64> {
    let m = model.reduced.matrix(mode);
    let e = model.reduced_input(mode);
    let w = rows.len();
    let n = w + 2;
    let mut s = DMatrix::zeros(n, n + 1 + cols.len());
    s.view_mut((0, 0), (w, w))
        .copy_from(&m.view((rows.start, rows.start), (w, w)));
    s.view_mut((0, w), (w, TAPS))
        .copy_from(&e.view((rows.start, 0), (w, TAPS)));
    // a(k) becomes the next state's a(k-1); the input a(k+1) its a(k).
    s[(w, w + 1)] = 1.0;
    s[(w + 1, w + 2)] = 1.0;
    for (j, &c) in cols.iter().enumerate() {
        for r in 0..w {
            s[(r, n + 1 + j)] = m[(rows.start + r, c)];
        }
    }
    s
}

/// `[A B]` of the augmented leading subsystem of size `lead` (no coupling inputs).
fn augmented_step(model: &LeaderInputModel, mode: Mode, lead: usize) -> DMatrix<f64> {
    window_step(model, mode, &(0..lead), &[])
}

/// The augmented start `[z[rows]; a(1); a(2)]` of a window.
fn start(z: &DVector<f64>, rows: &Range<usize>, a: [f64; 2]) -> DVector<f64> {
    let w = rows.len();
    let mut x = DVector::zeros(w + 2);
    x.rows_mut(0, w).copy_from(&z.rows(rows.start, w));
    x[w] = a[0];
    x[w + 1] = a[1];
    x
}

/// The whole window and the basis of the subspace a problem is posed on, when its solutions
/// are to be lifted there.
type Lift<'a> = Option<(&'a PeakSystem, &'a DMatrix<f64>)>;

/// The P's of one solve and its input weights `(mu_a, mu_y)` per mode.
type Posed = ([DMatrix<f64>; 2], [[f64; 2]; 2]);

/// Shrink of the projected upstream weight, so that round-off cannot make it too large.
const PROJECTION_SHRINK: f64 = 1e-4;

impl PeakSystem {
    /// Follower `follower`'s window `rows`, reading `z[cols]` of the window `up` before it.
    fn new(
        model: &LeaderInputModel,
        cut: &InitialCut,
        follower: usize,
        rows: Range<usize>,
        cols: &[usize],
        up: Option<(&PeakSystem, &PeakSolution)>,
    ) -> Result<Self, CertificateError> {
        let mut steps = [
            window_step(model, Mode::Normal, &rows, cols),
            window_step(model, Mode::Attacked, &rows, cols),
        ];
        let n = rows.len() + 2;
        let coupling = match up {
            Some((sys, sol)) if !cols.is_empty() => {
                let (l, weight) = sys.projection(sol, cols)?;
                for s in &mut steps {
                    let b = s.columns(n + 1, cols.len()) * &l;
                    s.columns_mut(n + 1, cols.len()).copy_from(&b);
                }
                Some(Coupling {
                    weight,
                    level: sol.level,
                    free_alpha: sol.free_alpha,
                    free_rho: sol.free_rho,
                })
            }
            _ if cols.is_empty() => None,
            _ => {
                return Err(CertificateError::NotVerified(
                    "safety: a window reads vehicles no window before it bounds".into(),
                ))
            }
        };
        let mut output = DVector::zeros(n);
        let row = model.spacing_output.row(follower);
        for (j, v) in row.iter().enumerate() {
            if rows.contains(&j) {
                output[j - rows.start] = *v;
            } else if *v != 0.0 {
                return Err(CertificateError::NotVerified(format!(
                    "safety: follower {}'s spacing error reads state {j} outside its window",
                    follower + 1
                )));
            }
        }
        let mut forced_start = Vec::new();
        for resp in &cut.formation_response {
            for v in 0..(1 << TAPS) {
                let a: Vec<f64> = (0..TAPS)
                    .map(|j| if v >> j & 1 == 1 { 1.0 } else { -1.0 })
                    .collect();
                let z = resp * DVector::from_row_slice(&a);
                forced_start.push(start(&z, &rows, [a[1], a[2]]));
            }
        }
        let free_start = cut.z0.iter().map(|z| start(z, &rows, [0.0; 2])).collect();
        let mut sys = PeakSystem {
            steps,
            output,
            forced_start,
            free_start,
            coupling,
            scale: vec![0; n],
            rows,
            whole: None,
            warm: RefCell::new(Vec::new()),
        };
        sys.balance();
        Ok(sys)
    }

    /// State dimension n.
    fn dim(&self) -> usize {
        self.output.len()
    }

    /// Exact power-of-two similarity `x = D w` that evens out the scales of both modes.
    fn balance(&mut self) {
        let n = self.dim();
        let sq = |s: &DMatrix<f64>| s.view((0, 0), (n, n)).into_owned();
        let e = balance_pair(&sq(&self.steps[0]), &sq(&self.steps[1]));
        let d = |i: usize| 2f64.powi(e[i]);
        for s in &mut self.steps {
            let cols = s.ncols();
            for i in 0..n {
                for j in 0..cols {
                    let dj = if j < n { d(j) } else { 1.0 };
                    s[(i, j)] *= dj / d(i);
                }
            }
        }
        for i in 0..n {
            self.output[i] *= d(i);
            for x in self
                .forced_start
                .iter_mut()
                .chain(self.free_start.iter_mut())
            {
                x[i] /= d(i);
            }
        }
        self.scale = e;
    }

    /// The scaling `L` and the weights `R_m` of the reduced states `cols` (inside this
    /// window) as a downstream window reads them, checked: `P_m - H' R_m H >= 0` with
    /// `ytilde = H w`, so `ytilde' R_m ytilde <= V_m` wherever this window's state is.
    fn projection(
        &self,
        sol: &PeakSolution,
        cols: &[usize],
    ) -> Result<(DMatrix<f64>, [DMatrix<f64>; 2]), CertificateError> {
        let not = |what: &str| CertificateError::NotVerified(format!("safety: coupling {what}"));
        if self.whole.is_some() {
            return Err(not("reads a window posed on a subspace"));
        }
        let n = self.dim();
        let q = cols.len();
        // y = H0 w: the selected entries of x = D w.
        let mut h0 = DMatrix::zeros(q, n);
        for (j, &c) in cols.iter().enumerate() {
            if !self.rows.contains(&c) {
                return Err(not("reads a state outside the window before"));
            }
            let i = c - self.rows.start;
            h0[(j, i)] = 2f64.powi(self.scale[i]);
        }
        let chols: Vec<Cholesky<f64, Dyn>> = sol
            .p
            .iter()
            .map(|p| Cholesky::new(p.clone()).ok_or_else(|| not("P not positive definite")))
            .collect::<Result<_, _>>()?;
        // G_m = H0 P_m^-1 H0'.
        let gram = |c: &Cholesky<f64, Dyn>| sym(&(&h0 * c.solve(&h0.transpose())));
        let g = [gram(&chols[0]), gram(&chols[1])];
        let l = Cholesky::new(g[0].clone())
            .ok_or_else(|| not("Gram matrix not positive definite"))?
            .l();
        let l_inv = l
            .clone()
            .try_inverse()
            .ok_or_else(|| not("singular scaling"))?;
        let h = &l_inv * &h0;
        let mut weight = [DMatrix::zeros(q, q), DMatrix::zeros(q, q)];
        for m in 0..2 {
            let gt = sym(&(&l_inv * &g[m] * l_inv.transpose()));
            let inv = gt
                .try_inverse()
                .ok_or_else(|| not("singular Gram matrix"))?;
            weight[m] = sym(&inv) * (1.0 - PROJECTION_SHRINK);
            let rest = sym(&(&sol.p[m] - h.transpose() * &weight[m] * &h));
            if Cholesky::new(rest).is_none() {
                return Err(not("weight not below the upstream P"));
            }
        }
        Ok((l, weight))
    }

    /// Poses and solves the LMIs at `lambda` (one P per mode with every transition when
    /// `per_mode`), minimising `max_m c' P_m^-1 c`, with `x' P_m x <= 1` for every x of
    /// `normalise` (the free problem's starts: its input column is zero). Returns the P's, the
    /// input weights `(mu_a, mu_y)` per mode and what the solve cost.
    fn solve(
        &self,
        lambda: f64,
        margin: f64,
        per_mode: bool,
        normalise: &[DVector<f64>],
    ) -> Result<(Posed, SolveTally), CertificateError> {
        let n = self.dim();
        let mut p = Problem::with_options(SolveOptions {
            accept_almost_solved: true,
            ..SolveOptions::default()
        });
        let first = p.symmetric(n);
        let vars = if per_mode {
            [first, p.symmetric(n)]
        } else {
            [first, first]
        };
        let ps = [vars[0].expr(), vars[1].expr()];
        let g = p.scalar();
        // P scaled by 1 / (1 - lambda): the input weights sum to 1, P stays well scaled.
        let mut mus = Vec::new();
        let mut weights = Vec::new();
        for now in &ps {
            let w = match &self.coupling {
                None => {
                    let zero_col = MatExpr::zeros(n, 1);
                    let input = MatExpr::constant(&DMatrix::from_element(1, 1, 1.0));
                    MatExpr::block2(&now.scale(lambda), &zero_col, &zero_col.transpose(), &input)?
                }
                Some(c) => {
                    let mode = weights.len();
                    let (ma, my) = (p.scalar(), p.scalar());
                    p.scalar_geq(ma, 0.0)?;
                    p.scalar_geq(my, 0.0)?;
                    p.scalar_leq(ma.expr().plus(&my.expr().scale(c.level)), 1.0)?;
                    mus.push((ma, my));
                    let q = c.weight[mode].nrows();
                    let inputs = MatExpr::block2(
                        &MatExpr::scalar(ma),
                        &MatExpr::zeros(1, q),
                        &MatExpr::zeros(q, 1),
                        &MatExpr::constant_times(&c.weight[mode], &my.expr()),
                    )?;
                    let cross = MatExpr::zeros(n, q + 1);
                    MatExpr::block2(&now.scale(lambda), &cross, &cross.transpose(), &inputs)?
                }
            };
            weights.push(w);
        }
        let c = MatExpr::constant(&DMatrix::from_column_slice(n, 1, self.output.as_slice()));
        for (s, w) in self.steps.iter().zip(&weights) {
            for next in &ps[..1 + usize::from(per_mode)] {
                let grown = next.premul(&s.transpose())?.postmul(s)?;
                p.nsd(&grown.sub(w)?, margin)?;
            }
        }
        for px in &ps[..1 + usize::from(per_mode)] {
            p.psd(
                &MatExpr::block2(&MatExpr::scalar(g), &c.transpose(), &c, px)?,
                0.0,
            )?;
            for x in normalise {
                let col = DMatrix::from_column_slice(n, 1, x.as_slice());
                let v = px.premul(&col.transpose())?.postmul(&col)?;
                if let Some(e) = v.entry(0, 0) {
                    // P is posed as P / (1 - lambda).
                    p.scalar_leq(e.clone(), 1.0 / (1.0 - lambda))?;
                }
            }
        }
        p.minimize(g)?;
        let sol = p.solve()?;
        let tally = SolveTally {
            solves: 1,
            iterations: sol.stats.iterations as usize,
            almost: usize::from(sol.status == Status::AlmostSolved),
            barrier: 0,
        };
        let mut mu = [[1.0 - lambda, 0.0]; 2];
        for (m, (ma, my)) in mus.iter().enumerate() {
            mu[m] = [
                sol.value(*ma)?.max(0.0) * (1.0 - lambda),
                sol.value(*my)?.max(0.0) * (1.0 - lambda),
            ];
        }
        Ok((
            (
                [
                    sym(&sol.sym(&vars[0])?) * (1.0 - lambda),
                    sym(&sol.sym(&vars[1])?) * (1.0 - lambda),
                ],
                mu,
            ),
            tally,
        ))
    }

    /// [`Self::solve`] then [`Self::check`] at `lambda`.
    fn solve_checked(
        &self,
        lambda: f64,
        cfg: &SafetyConfig,
        normalise: &[DVector<f64>],
    ) -> (Result<PeakSolution, CertificateError>, SolveTally) {
        self.solve_lifted(lambda, cfg, normalise, None, Rounds::All)
    }

    /// [`Self::solve_checked`], each checked solution then lifted to `lift`'s whole window
    /// (`(whole, basis)`, [`Self::lift`]) when this problem is posed on a subspace of it: the
    /// barrier method's rounds keep the last solution whose lift passes.
    fn solve_lifted(
        &self,
        lambda: f64,
        cfg: &SafetyConfig,
        normalise: &[DVector<f64>],
        lift: Lift,
        rounds: Rounds,
    ) -> (Result<PeakSolution, CertificateError>, SolveTally) {
        if self.uses_barrier(cfg) {
            return self.solve_barrier(lambda, normalise, lift, cfg, rounds);
        }
        if let Rounds::Raise(incumbent) = rounds {
            // clarabel has no ceiling to raise.
            return (Ok(*incumbent), SolveTally::default());
        }
        let (r, mut tally) = self.solve_clarabel(lambda, cfg, normalise);
        match (r, lift) {
            (Ok(sol), Some((whole, u))) => {
                let (l, t) = self.lift(whole, u, &sol, cfg);
                tally.add(t);
                (l, tally)
            }
            (r, _) => (r, tally),
        }
    }

    /// clarabel's solve at `lambda`, checked.
    fn solve_clarabel(
        &self,
        lambda: f64,
        cfg: &SafetyConfig,
        normalise: &[DVector<f64>],
    ) -> (Result<PeakSolution, CertificateError>, SolveTally) {
        match self.solve(lambda, cfg.margin, cfg.per_mode, normalise) {
            Ok(((p, mu), tally)) => (self.check(&p, &mu, lambda), tally),
            Err(e) => (
                Err(e),
                SolveTally {
                    solves: 1,
                    ..SolveTally::default()
                },
            ),
        }
    }

    /// Whether `cfg` gives this problem to the barrier method (one P, no coupling inputs).
    fn uses_barrier(&self, cfg: &SafetyConfig) -> bool {
        let fits = self.coupling.is_none() && !cfg.per_mode;
        fits && match cfg.solver {
            PeakSolver::Clarabel => false,
            PeakSolver::Barrier => true,
            PeakSolver::Auto => self.dim() > AUTO_CLARABEL_STATES,
        }
    }

    /// The barrier method at `lambda` from the last P it found here, each point of the end of
    /// its path checked in turn ([`Self::check`]); the first that passes serves.
    fn solve_barrier(
        &self,
        lambda: f64,
        normalise: &[DVector<f64>],
        lift: Lift,
        cfg: &SafetyConfig,
        rounds: Rounds,
    ) -> (Result<PeakSolution, CertificateError>, SolveTally) {
        let n = self.dim();
        let steps = [
            self.steps[0].columns(0, n + 1).into_owned(),
            self.steps[1].columns(0, n + 1).into_owned(),
        ];
        let mu = [[1.0 - lambda, 0.0]; 2];
        let free_only = self.forced_start.is_empty();
        let cost = |s: &PeakSolution| s.cost(free_only);
        let mut tally = SolveTally::default();
        // Across lambdas only the point and its ceiling carry over (the path starts again).
        let mut start = self
            .warm
            .borrow()
            .iter()
            .filter(|(l, _)| *l <= lambda)
            .max_by(|a, b| a.0.total_cmp(&b.0))
            .map(|(_, w)| w.clone());
        let mut best: Option<(PeakSolution, barrier::Warm)> = None;
        let raising = matches!(rounds, Rounds::Raise(_));
        let count = match rounds {
            Rounds::All => CEILING_ROUNDS,
            Rounds::First => 1,
            Rounds::Raise(incumbent) => {
                // Only this lambda's own binding point is raised; the incumbent stays unless
                // a raised round beats it.
                let own = self
                    .warm
                    .borrow()
                    .iter()
                    .rev()
                    .find(|(l, w)| *l == lambda && w.binding)
                    .map(|(_, w)| w.clone());
                match own {
                    Some(w) => {
                        best = Some((*incumbent, w.clone()));
                        start = Some(barrier::Warm {
                            ceiling: w.ceiling * CEILING_STEP,
                            ..w
                        });
                        CEILING_ROUNDS - 1
                    }
                    None => return (Ok(*incumbent), tally),
                }
            }
        };
        let mut last = CertificateError::NotVerified(format!(
            "safety: the barrier method found no strictly feasible P at lambda {lambda}"
        ));
        for _ in 0..count {
            let (path, end, bt) =
                barrier::solve_peak(&steps, &self.output, lambda, normalise, start.as_ref());
            tally.add(SolveTally {
                solves: 1,
                iterations: bt.newton,
                almost: 0,
                barrier: 1,
            });
            // The end of the path first, then the more central points before it (more room
            // for the lift's coupling, a bound looser by about nu / t).
            let mut found = None;
            for p in &path {
                let checked = self.check(&[p.clone(), p.clone()], &mu, lambda);
                let lifted = match (checked, lift) {
                    (Ok(sol), Some((whole, u))) => {
                        let (l, t) = self.lift(whole, u, &sol, cfg);
                        tally.add(t);
                        l
                    }
                    (r, _) => r,
                };
                match lifted {
                    Ok(sol) => {
                        found = Some((sol, p.clone()));
                        break;
                    }
                    Err(e) => last = e,
                }
            }
            let Some((sol, p)) = found else { break };
            let gain = best.as_ref().map(|(b, _)| 1.0 - cost(&sol) / cost(b));
            if gain.is_some_and(|g| g <= CEILING_GAIN) {
                break;
            }
            // At the chosen lambda of a large problem, a raise that gained little is the last:
            // the next gains less still and costs a whole path.
            let last_raise = raising && gain.is_some_and(|g| g <= RAISE_AGAIN_GAIN);
            let top = SymmetricEigen::new(p.clone()).eigenvalues.max();
            let binding = top > 0.5 * end.ceiling;
            let ceiling = end.ceiling;
            // The path starts again (resumed at a large t, the centring stalls).
            let t = 0.0;
            best = Some((
                sol,
                barrier::Warm {
                    p: p.clone(),
                    ceiling,
                    t: 0.0,
                    binding,
                },
            ));
            if !binding || last_raise {
                break;
            }
            start = Some(barrier::Warm {
                p,
                ceiling: ceiling * CEILING_STEP,
                t,
                binding,
            });
        }
        match best {
            Some((sol, warm)) => {
                self.warm.borrow_mut().push((lambda, warm));
                (Ok(sol), tally)
            }
            None => (Err(last), tally),
        }
    }

    /// Checks the P's and input weights on the numbers and computes the bounds they
    /// certify.
    fn check(
        &self,
        ps: &[DMatrix<f64>; 2],
        mu: &[[f64; 2]; 2],
        lambda: f64,
    ) -> Result<PeakSolution, CertificateError> {
        let n = self.dim();
        let not = |what: String| CertificateError::NotVerified(format!("safety: {what}"));
        if !(lambda > 0.0 && lambda < 1.0) || mu.iter().flatten().any(|m| m.is_nan() || *m < 0.0) {
            return Err(not(format!(
                "lambda {lambda} or weights {mu:?} out of range"
            )));
        }
        // One P for both modes (the barrier method's, every lift): each distinct P and each
        // distinct pair is checked once. Eigenvalues only: the vectors are not read.
        let same = ps[0] == ps[1];
        let distinct = if same { &ps[..1] } else { &ps[..] };
        let names: &[&str] = if same {
            &["both modes"]
        } else {
            &["normal", "attacked"]
        };
        let mut gain2 = 0.0f64;
        for (p, mode) in distinct.iter().zip(names) {
            let chol = Cholesky::new(p.clone())
                .ok_or_else(|| not(format!("P of the {mode} mode is not positive definite")))?;
            gain2 = gain2.max(quad_inverse(&chol, &self.output)?);
        }
        let p_norm = distinct
            .iter()
            .map(|p| p.symmetric_eigenvalues().max())
            .fold(0.0, f64::max);
        let cols = self.steps[0].ncols();
        for (m, ((s, now), mode)) in self
            .steps
            .iter()
            .zip(ps)
            .zip(["normal", "attacked"])
            .enumerate()
        {
            let mut weight = DMatrix::zeros(cols, cols);
            weight.view_mut((0, 0), (n, n)).copy_from(&(now * lambda));
            weight[(n, n)] = mu[m][0];
            if let Some(c) = &self.coupling {
                let q = cols - n - 1;
                weight
                    .view_mut((n + 1, n + 1), (q, q))
                    .copy_from(&(&c.weight[m] * mu[m][1]));
            }
            let s_norm = s.norm();
            let scale = p_norm.max(weight.amax());
            let allowance = 8.0 * cols as f64 * f64::EPSILON * (1.0 + s_norm * s_norm) * scale;
            for (next, to) in distinct.iter().zip(names) {
                let q = sym(&(&weight - s.transpose() * next * s));
                let lo = q.symmetric_eigenvalues().min();
                if lo.is_nan() || lo <= allowance {
                    return Err(not(format!(
                        "{mode} -> {to}: smallest eigenvalue {lo:e} of diag(lambda P, mu) - N' P' N not above the allowance {allowance:e}"
                    )));
                }
                let shifted = &q - DMatrix::from_diagonal_element(cols, cols, allowance);
                Cholesky::new(shifted)
                    .ok_or_else(|| not(format!("{mode} -> {to}: Cholesky failed")))?;
            }
        }
        let v = |x: &DVector<f64>| {
            ps.iter()
                .map(|p| (x.transpose() * p * x)[(0, 0)])
                .fold(0.0f64, f64::max)
        };
        // Round-off of the recomputation, generously.
        let up = 1.0 + 1e-9;
        let (up_level, up_alpha, up_rho) = self
            .coupling
            .as_ref()
            .map_or((0.0, 0.0, 0.0), |c| (c.level, c.free_alpha, c.free_rho));
        // V(k+1) <= lambda V(k) + mu_a + mu_y level_up: invariant above this level.
        let input_level = mu
            .iter()
            .map(|m| (m[0] + m[1] * up_level) / (1.0 - lambda))
            .fold(0.0f64, f64::max);
        let level = self.forced_start.iter().map(v).fold(input_level, f64::max) * up;
        let v0 = self.free_start.iter().map(v).fold(0.0f64, f64::max) * up;
        // V(j+1) <= lambda V(j) + mu_y alpha_up rho_up^j sums to (V0 + mu_y alpha_up /
        // (rho - low)) rho^j for any rho >= max(lambda, rho_up) above low = min of them.
        let (free_alpha, free_rho) = if up_alpha > 0.0 {
            let low = lambda.min(up_rho);
            let rho = lambda.max(up_rho).max(low + 0.05 * (1.0 - low));
            let mu_y = mu[0][1].max(mu[1][1]);
            ((v0 + mu_y * up_alpha / (rho - low)) * up, rho)
        } else {
            (v0, lambda)
        };
        Ok(PeakSolution {
            lambda,
            forced_gain: (gain2 * level).sqrt() * up,
            free_amplitude: (gain2 * free_alpha).sqrt() * up,
            level,
            free_alpha,
            free_rho,
            p: ps.clone(),
        })
    }
}

/// `c' P^-1 c` from P's Cholesky factor.
fn quad_inverse(chol: &Cholesky<f64, Dyn>, c: &DVector<f64>) -> Result<f64, CertificateError> {
    let y = chol
        .l()
        .solve_lower_triangular(c)
        .ok_or_else(|| CertificateError::NotVerified("safety: singular Cholesky factor".into()))?;
    Ok(y.norm_squared())
}

/// How far below `1 - rho^2` the lambda grid reaches in `1 - lambda` (a factor). Above
/// `1 - rho^2` no P exists; far below it the input weight `1 - lambda` starves the bound,
/// which grows like `(1 - lambda)^(-1/2)` there (thesis platoon: the best `1 - lambda` lies
/// within a factor 5 of `1 - rho^2` for every follower).
const LAMBDA_SPAN: f64 = 30.0;

/// Line search over lambda for one follower: a grid log-spaced in `1 - lambda` over
/// `[(1 - rho^2) / LAMBDA_SPAN, 1 - rho^2]`, then golden-section steps (one solve each) in
/// the bracket around the best grid point. Returns the best checked solution and what the
/// solves cost.
fn search_lambda(
    sys: &PeakSystem,
    rho2: f64,
    cfg: &SafetyConfig,
    last_error: &mut Option<CertificateError>,
    bracket: Bracket,
    lift: Lift,
) -> (Option<PeakSolution>, SolveTally) {
    let mut tally = SolveTally::default();
    let mut eval = |s: f64| -> Option<PeakSolution> {
        let lambda = 1.0 - s.exp();
        let rounds = if sys.dim() > RAISE_AT_THE_END_FROM {
            Rounds::First
        } else {
            Rounds::All
        };
        let (r, t) = sys.solve_lifted(lambda, cfg, &[], lift, rounds);
        tally.add(t);
        r.map_err(|e| *last_error = Some(e)).ok()
    };
    let top = (1.0 - rho2).max(1e-12).ln() - 1e-3;
    let (grid, refinements) = match bracket {
        // Three points around the previous follower's best (the best lambda moves slowly
        // along the platoon), one golden step.
        Bracket::Previous(s0) | Bracket::Predicted(s0) => (
            [s0 + FOLLOW_STEP, s0, s0 - FOLLOW_STEP]
                .map(|s| s.min(top))
                .to_vec(),
            1,
        ),
        Bracket::Grid => (lambda_grid(rho2, cfg.lambda_grid), cfg.lambda_refinements),
    };
    // Around a predicted lambda the bracket walks on while its best lies at an end.
    let walk = if matches!(bracket, Bracket::Predicted(_)) {
        BRACKET_WALK
    } else {
        0
    };
    let mut best = line_search(&grid, refinements, walk, top, &mut eval, |s| s.forced_gain);
    let at_end = |best: &Option<PeakSolution>| {
        best.as_ref().is_none_or(|b| {
            let s = (1.0 - b.lambda).ln();
            (s - grid[0]).abs() < 1e-9 || (s - grid[2]).abs() < 1e-9
        })
    };
    // Around the previous follower's best: the full grid when the best lies at an end (or
    // nothing was found); around a prediction only when nothing was.
    let widen = match bracket {
        Bracket::Previous(_) => at_end(&best),
        Bracket::Predicted(_) => best.is_none(),
        Bracket::Grid => false,
    };
    if widen {
        let wide = lambda_grid(rho2, cfg.lambda_grid);
        let again = line_search(&wide, cfg.lambda_refinements, 0, top, &mut eval, |s| {
            s.forced_gain
        });
        if again
            .as_ref()
            .is_some_and(|a| best.as_ref().is_none_or(|b| a.forced_gain < b.forced_gain))
        {
            best = again;
        }
    }
    // Large problems: the ceiling is raised at the chosen lambda only.
    if sys.dim() > RAISE_AT_THE_END_FROM {
        if let Some(b) = best.take() {
            let lambda = b.lambda;
            let raise = Rounds::Raise(Box::new(b.clone()));
            let (r, t) = sys.solve_lifted(lambda, cfg, &[], lift, raise);
            tally.add(t);
            best = Some(r.unwrap_or(b));
        }
    }
    (best, tally)
}

/// States above which the lambda search runs one round of the ceiling per lambda and raises it
/// at the chosen lambda only. There a raise moved the bound by 0.05 to 1 % (thesis platoon,
/// followers 3-6), about the same at every lambda, and each costs a solve of 60 Newton steps
/// at up to 35 ms; on small problems (followers 1-2 by the barrier method: 8 and 14 states) it
/// moves the bound by 6 and 21 % and changes which lambda is best, and a solve costs little.
const RAISE_AT_THE_END_FROM: usize = 32;

/// Which rounds of the barrier method's ceiling one solve runs.
enum Rounds {
    /// From the ceiling of the start, raised while it binds and the bound improves.
    All,
    /// One round at the ceiling of the start (the lambda search).
    First,
    /// The rounds above the first, from this lambda's own point, against the incumbent
    /// solution found there (returned when no raised round beats it).
    Raise(Box<PeakSolution>),
}

/// Where a follower's lambda search looks (`ln(1 - lambda)`).
#[derive(Debug, Clone, Copy)]
enum Bracket {
    /// The full grid.
    Grid,
    /// Around the previous follower's best.
    Previous(f64),
    /// Around a value predicted from an earlier follower's best ([`predicted_brackets`]).
    Predicted(f64),
}

/// Points a bracket around a predicted lambda may walk beyond its ends.
const BRACKET_WALK: usize = 3;

/// Step of the bracket around the previous follower's lambda (in `ln(1 - lambda)`): the best
/// `1 - lambda` of the thesis platoon shrinks by about 10 % per follower.
const FOLLOW_STEP: f64 = 0.2;

/// Free envelope (m) below which its own problem is not solved.
const FREE_WORTH_SOLVING: f64 = 1e-6;

/// Lambdas tried for the free problem after the forced one's: closer to 1 (more room for P,
/// slower decay).
const FREE_LAMBDA_RETRIES: [f64; 2] = [1.0 / 3.0, 1.0 / 10.0];

/// The free part on its own problem (`free`, leader cruising, starts normalised to norm 1):
/// `V(k+1) <= lambda V(k)` in both modes at the forced solution's lambda (or closer to 1 when
/// that fails), `V <= 1` at the starts, lifted and checked on the whole window. Puts its
/// envelope into `sol` when smaller than the one there; false when none was verified.
fn solve_free(
    free: &reachable::FreePart,
    sol: &mut PeakSolution,
    cfg: &SafetyConfig,
    last_error: &mut Option<CertificateError>,
) -> (bool, SolveTally) {
    let mut tally = SolveTally::default();
    let gap = 1.0 - sol.lambda;
    let scale = free.scale;
    for f in std::iter::once(1.0).chain(FREE_LAMBDA_RETRIES) {
        let lambda = 1.0 - gap * f;
        let reduced = &free.reduced;
        let (r, t) = reduced.solve_checked(lambda, cfg, &reduced.free_start);
        tally.add(t);
        let r = r.and_then(|fs| {
            let (lifted, t) = reduced.lift(&free.whole, &free.basis, &fs, cfg);
            tally.add(t);
            lifted
        });
        match r {
            Ok(fs) => {
                if fs.free_amplitude * scale >= sol.free_amplitude {
                    return (true, tally);
                }
                sol.free_amplitude = fs.free_amplitude * scale;
                sol.free_alpha = fs.free_alpha * scale * scale;
                sol.free_rho = fs.free_rho;
                return (true, tally);
            }
            Err(e) => *last_error = Some(e),
        }
    }
    (false, tally)
}

/// Minimises `cost(eval(s))` over `s`: the grid first (a failed `eval` costs infinity), then
/// while its best point lies at an end, up to `walk` more points beyond that end (same
/// spacing, never above `top`), then `refinements` golden-section steps in the bracket of the
/// best point's neighbours, one `eval` each. The grid is monotone.
fn line_search<T: Clone>(
    grid: &[f64],
    refinements: usize,
    walk: usize,
    top: f64,
    eval: &mut impl FnMut(f64) -> Option<T>,
    cost: impl Fn(&T) -> f64,
) -> Option<T> {
    let cost = |s: &Option<T>| s.as_ref().map_or(f64::INFINITY, &cost);
    if grid.is_empty() {
        return None;
    }
    let mut grid = grid.to_vec();
    let mut costs: Vec<(f64, Option<T>)> = grid
        .iter()
        .map(|&s| {
            let sol = eval(s);
            (cost(&sol), sol)
        })
        .collect();
    let best_of = |costs: &[(f64, Option<T>)]| {
        (0..costs.len()).fold(0, |b, i| if costs[i].0 < costs[b].0 { i } else { b })
    };
    for _ in 0..walk {
        let (k, b) = (grid.len(), best_of(&costs));
        if k < 2 || !costs[b].0.is_finite() || (b != 0 && b != k - 1) {
            break;
        }
        let (end, inner) = if b == 0 { (0, 1) } else { (k - 1, k - 2) };
        let s = grid[end] + (grid[end] - grid[inner]);
        if s > top {
            break;
        }
        let sol = eval(s);
        let c = (cost(&sol), sol);
        if end == 0 {
            grid.insert(0, s);
            costs.insert(0, c);
        } else {
            grid.push(s);
            costs.push(c);
        }
    }
    let k = grid.len();
    let best_i = best_of(&costs);
    let mut best = costs[best_i].1.clone();
    best.as_ref()?;
    // Bracket a <= x <= b around the best point x (f(x) below both ends when interior).
    let (mut a, mut x, mut b) = (
        grid[best_i.saturating_sub(1)],
        grid[best_i],
        grid[(best_i + 1).min(k - 1)],
    );
    let mut fx = costs[best_i].0;
    const GOLD: f64 = 0.381_966_011_250_105_1;
    for _ in 0..refinements {
        // The larger side of the bracket, whichever way the grid runs.
        let right = (b - x).abs() >= (x - a).abs();
        let u = if right {
            x + GOLD * (b - x)
        } else {
            x - GOLD * (x - a)
        };
        let sol = eval(u);
        let fu = cost(&sol);
        if fu < fx {
            // u is the new centre; x becomes the end on its side.
            if right {
                a = x;
            } else {
                b = x;
            }
            (x, fx) = (u, fu);
            best = sol;
        } else if right {
            b = u;
        } else {
            a = u;
        }
    }
    best
}

/// The grid of `ln(1 - lambda)`: `points` values log-spaced from `1 - rho^2` (just inside
/// it) down to `(1 - rho^2) / LAMBDA_SPAN`.
fn lambda_grid(rho2: f64, points: usize) -> Vec<f64> {
    let hi = (1.0 - rho2).max(1e-12).ln() - 1e-3;
    let lo = hi - LAMBDA_SPAN.ln();
    let k = points.max(2);
    (0..k)
        .map(|i| hi - (hi - lo) * i as f64 / (k - 1) as f64)
        .collect()
}

/// Followers bounded one after the other before the rest are solved side by side: their
/// best lambdas give the brackets of the others (cheap problems: 8 and 14 states on the
/// thesis platoon).
const FOLLOWERS_BEFORE_PARALLEL: usize = 2;

/// Workers that solve the later followers side by side (the machine this is sized for has
/// two cores; the Newton systems' own threads share them).
const FOLLOWER_WORKERS: usize = 2;

/// What the safety analysis of every follower reads.
struct FollowerContext<'a> {
    model: &'a LeaderInputModel,
    cut: &'a InitialCut,
    cfg: &'a SafetyConfig,
    /// The larger squared spectral radius of the two modes.
    rho2: f64,
    /// Workers that solve the later followers side by side.
    workers: usize,
}

/// One follower's search: its best checked solution (None: no bound), what it cost and why
/// the last solve failed.
struct FollowerOutcome {
    /// Follower (0-based).
    follower: usize,
    best: Option<PeakSolution>,
    /// States of the problem solved and of the whole window.
    states: [usize; 2],
    tally: SolveTally,
    last_error: Option<CertificateError>,
    /// Whether its bound came from a window cascade.
    cascaded: bool,
    /// Its window (a cascade's next window reads it).
    sys: PeakSystem,
}

impl FollowerContext<'_> {
    /// Follower `i`'s bound: the lambda search in `bracket`, on the
    /// subspace reachable from formation when there is one, then the free part's own problem.
    fn bound_follower(
        &self,
        i: usize,
        bracket: Bracket,
        before: Option<(&PeakSystem, &PeakSolution)>,
    ) -> Result<FollowerOutcome, CertificateError> {
        let (model, cut, cfg, rho2) = (self.model, self.cut, self.cfg, self.rho2);
        let (mut rows, mut cols) = window_of(model, i, cfg.window);
        if !cols.is_empty() && !before.is_some_and(|(s, _)| cols.iter().all(|c| s.rows.contains(c)))
        {
            // It reads vehicles the window before does not hold: the leading subsystem.
            (rows, cols) = (0..rows.end, Vec::new());
        }
        let coupled = !cols.is_empty();
        let lead = rows.end;
        let mut tally = SolveTally::default();
        let mut sys = PeakSystem::new(model, cut, i, rows, &cols, before)?;
        let whole = sys.dim();
        let mut last = None;
        // A window read by a cascade keeps its whole state (the projection reads it).
        let split = if cfg.reachable && cfg.window == 0 {
            sys.split_reachable()?
        } else {
            None
        };
        let mut free = None;
        let mut best = None;
        let mut dim = whole;
        if let Some(sp) = split {
            let (reduced, u) = &sp.forced;
            let (found, t) = search_lambda(reduced, rho2, cfg, &mut last, bracket, Some((&sys, u)));
            tally.add(t);
            if let Some(l) = found {
                (best, free, dim) = (Some(l), sp.free, u.ncols());
            }
        }
        if best.is_none() {
            let (found, t) = search_lambda(&sys, rho2, cfg, &mut last, bracket, None);
            tally.add(t);
            best = found;
        }
        let cascaded = coupled && best.is_some();
        if coupled && best.is_none() {
            // No window bound verified: the leading subsystem instead (it needs no input).
            sys = PeakSystem::new(model, cut, i, 0..lead, &[], None)?;
            let (dense, t) = search_lambda(&sys, rho2, cfg, &mut last, Bracket::Grid, None);
            tally.add(t);
            best = dense;
        }
        // The lifted P bounds the free part too; its own problem may bound it tighter (not
        // worth a solve when the start is round-off, as in formation).
        if let (Some(b), Some(fp)) = (best.as_mut(), free.as_ref()) {
            if b.free_amplitude > FREE_WORTH_SOLVING {
                let (_, t) = solve_free(fp, b, cfg, &mut last);
                tally.add(t);
            }
        }
        Ok(FollowerOutcome {
            follower: i,
            best,
            states: [dim, whole],
            tally,
            last_error: last,
            cascaded,
            sys,
        })
    }
}

/// Drift of the best `ln(1 - lambda)` from one follower to the next, for the brackets of
/// the followers solved side by side (thesis platoon, observer: -0.12, -0.13, -0.07, -0.13,
/// -0.07 along followers 1-6; a bracket that misses walks on, [`BRACKET_WALK`]).
const LAMBDA_DRIFT: f64 = -0.1;

/// The lambda brackets (`ln(1 - lambda)`) of the followers after `done`: the last bounded
/// follower's best, drifted by [`LAMBDA_DRIFT`] per follower. (Extrapolating the last two
/// bests instead follows the noise of a flat optimum: there two lambdas 0.3 % apart in
/// `1 - lambda` give bounds 0.05 % apart.)
fn predicted_brackets(done: &[FollowerOutcome], count: usize) -> Vec<(usize, Bracket)> {
    let last = done
        .iter()
        .rev()
        .find_map(|o| o.best.as_ref())
        .map(|b| (1.0 - b.lambda).ln());
    let k = done.len();
    (k..count)
        .map(|i| {
            let b = last.map_or(Bracket::Grid, |l| {
                Bracket::Predicted(l + LAMBDA_DRIFT * (i + 1 - k) as f64)
            });
            (i, b)
        })
        .collect()
}

/// The followers of `brackets` solved by the context's workers, the largest first;
/// `done` hears of each as it ends. The result is in follower order and does not depend on
/// which worker solved what (every follower's search reads only its own bracket).
fn solve_side_by_side(
    ctx: &FollowerContext<'_>,
    brackets: &[(usize, Bracket)],
    mut done: impl FnMut(&FollowerOutcome),
) -> Result<Vec<FollowerOutcome>, CertificateError> {
    // The largest problem first: the last follower bounds the wall time.
    let largest_first: Vec<(usize, Bracket)> = brackets.iter().rev().copied().collect();
    let mut results: Vec<Option<Result<FollowerOutcome, CertificateError>>> =
        (0..brackets.len()).map(|_| None).collect();
    side_by_side(
        &largest_first,
        ctx.workers,
        |&(i, bracket)| ctx.bound_follower(i, bracket, None),
        |k, outcome| {
            if let Ok(o) = &outcome {
                done(o);
            }
            results[brackets.len() - 1 - k] = Some(outcome);
            ControlFlow::Continue(())
        },
    );
    results
        .into_iter()
        .map(|r| {
            r.unwrap_or_else(|| {
                Err(CertificateError::NotVerified(
                    "safety: a follower's search did not report".into(),
                ))
            })
        })
        .collect()
}

/// Every follower's search: the first ones in order (each bracketing the one before), the rest
/// side by side ([`solve_side_by_side`]); stops after a follower without a bound. `progress`
/// hears of each follower as it ends.
fn solve_followers(
    ctx: &FollowerContext<'_>,
    count: usize,
    progress: &mut impl FnMut(FollowerDone),
) -> Result<(Vec<FollowerOutcome>, SolveTally), CertificateError> {
    let mut outcomes: Vec<FollowerOutcome> = Vec::with_capacity(count);
    let mut tally = SolveTally::default();
    let (cfg, cut) = (ctx.cfg, ctx.cut);
    let mut report = |o: &FollowerOutcome, tally: &mut SolveTally| {
        tally.add(o.tally);
        if let Some(best) = &o.best {
            progress(FollowerDone {
                follower: o.follower + 1,
                of: count,
                forced: (best.forced_gain * cfg.accel_bound)
                    .max(cut.early_forced[o.follower] * cfg.accel_bound),
                states: o.states[0],
                solves: tally.solves,
                iterations: tally.iterations,
            });
        }
    };
    // A window cascade reads the bounded states of the window before it: in order. Otherwise
    // the followers' problems are independent once their lambda brackets are fixed, and the
    // later (larger) ones are solved side by side.
    let sequential = if cfg.window > 0 || !cfg.follow_lambda {
        count
    } else {
        count.min(FOLLOWERS_BEFORE_PARALLEL)
    };
    for i in 0..sequential {
        let before = i
            .checked_sub(1)
            .and_then(|j| outcomes[j].best.as_ref().map(|b| (&outcomes[j].sys, b)));
        let bracket = outcomes
            .last()
            .filter(|_| cfg.follow_lambda)
            .and_then(|o| o.best.as_ref())
            .map_or(Bracket::Grid, |s| Bracket::Previous((1.0 - s.lambda).ln()));
        let o = ctx.bound_follower(i, bracket, before)?;
        report(&o, &mut tally);
        let stop = o.best.is_none();
        outcomes.push(o);
        if stop {
            break;
        }
    }
    if outcomes.len() == sequential && sequential < count {
        let brackets = predicted_brackets(&outcomes, count);
        let rest = solve_side_by_side(ctx, &brackets, |o| report(o, &mut tally))?;
        outcomes.extend(rest);
    }
    Ok((outcomes, tally))
}

/// Errors of the safety analysis that are answers, not failures.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct NoSafetyBound {
    /// Why no finite bound was found.
    pub reason: String,
    /// LMI solves run.
    pub solves: usize,
}

/// Whether the reduced modes are block lower triangular by vehicle (predecessor-type
/// topologies): then follower i's spacing error depends on vehicles 1..i only.
fn triangular(model: &LeaderInputModel) -> bool {
    let r = &model.reduced;
    let ranges = r.block_ranges();
    r.per_vehicle
        && ranges.len() == model.modes.layout.followers
        && upper_block_residual(&r.normal, &ranges) == 0.0
        && upper_block_residual(&r.attacked, &ranges) == 0.0
}

/// Follower i's window: the reduced rows of its last `window` vehicles and the reduced
/// states outside them that those rows read (in either mode). Without the triangular
/// structure (or with `window = 0`) the window is the leading subsystem (whole state when not
/// triangular) and reads nothing.
fn window_of(model: &LeaderInputModel, i: usize, window: usize) -> (Range<usize>, Vec<usize>) {
    let r = &model.reduced;
    let ranges = r.block_ranges();
    if !triangular(model) {
        return (0..r.dim(), Vec::new());
    }
    let first = if window == 0 {
        0
    } else {
        (i + 1).saturating_sub(window)
    };
    let rows = ranges[first].start..ranges[i].end;
    let cols = (0..r.dim())
        .filter(|c| !rows.contains(c))
        .filter(|&c| {
            rows.clone()
                .any(|row| r.normal[(row, c)] != 0.0 || r.attacked[(row, c)] != 0.0)
        })
        .collect();
    (rows, cols)
}

/// Time after which `amplitude exp(-rate (t - start))` is below `level`.
fn settle_time(amplitude: f64, rate: f64, start: f64, level: f64) -> f64 {
    if amplitude <= level {
        start
    } else if rate > 0.0 {
        start + (amplitude / level).ln() / rate
    } else {
        f64::INFINITY
    }
}

/// One follower's bound, as the search finishes it (for progress lines on long analyses).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FollowerDone {
    /// Follower (1-based).
    pub follower: usize,
    /// Followers to bound.
    pub of: usize,
    /// Its forced bound (m).
    pub forced: f64,
    /// States of its problem.
    pub states: usize,
    /// Solves so far, all followers.
    pub solves: usize,
    /// Interior-point iterations or Newton steps so far.
    pub iterations: usize,
}

/// The certified peak bound of `scn`'s strategy over every DoS pattern, or why there is none.
pub fn safety_bound(
    scn: &Scenario,
    cfg: &SafetyConfig,
) -> Result<Result<SafetyBound, NoSafetyBound>, CertificateError> {
    safety_bound_with(scn, cfg, |_| {})
}

/// [`safety_bound`], telling `progress` of each follower as it is bounded.
pub fn safety_bound_with(
    scn: &Scenario,
    cfg: &SafetyConfig,
    progress: impl FnMut(FollowerDone),
) -> Result<Result<SafetyBound, NoSafetyBound>, CertificateError> {
    bound_by_workers(scn, cfg, FOLLOWER_WORKERS, progress)
}

/// [`safety_bound_with`] with `workers` solving the later followers side by side.
fn bound_by_workers(
    scn: &Scenario,
    cfg: &SafetyConfig,
    workers: usize,
    mut progress: impl FnMut(FollowerDone),
) -> Result<Result<SafetyBound, NoSafetyBound>, CertificateError> {
    let started = Instant::now();
    if !(cfg.accel_bound.is_finite() && cfg.accel_bound >= 0.0) {
        return Err(CertificateError::InvalidConfig(format!(
            "accel_bound = {} (needs a finite value >= 0)",
            cfg.accel_bound
        )));
    }
    let model = extract_leader_input(scn)?;
    let cut = initial_cut(scn, &model)?;
    let r = &model.reduced;
    let ranges = r.block_ranges();
    let radius = |m: &DMatrix<f64>| {
        block_spectral_radius(m, &ranges).map_err(|e| CertificateError::NotVerified(e.to_string()))
    };
    let (rho_s, rho_a) = (radius(&r.normal)?, radius(&r.attacked)?);
    if rho_s.max(rho_a) >= 1.0 {
        let mode = if rho_s >= 1.0 { "normal" } else { "attacked" };
        return Ok(Err(NoSafetyBound {
            reason: format!(
                "the {mode} mode is not stable (spectral radius {:.6} >= 1): a long enough DoS lets the errors grow without bound, so no bound holds for every DoS pattern",
                rho_s.max(rho_a)
            ),
            solves: 0,
        }));
    }
    let rho2 = rho_s.max(rho_a).powi(2);
    let t = model.modes.control_dt;
    let count = cfg
        .followers
        .unwrap_or(model.modes.layout.followers)
        .min(model.modes.layout.followers);
    let ctx = FollowerContext {
        model: &model,
        cut: &cut,
        cfg,
        rho2,
        workers,
    };
    let (solved, worst) = std::thread::scope(|scope| {
        // The periodic worst cases read only the model: searched beside the solves.
        let worst = scope.spawn(|| adversary::worst_cases(&model, cfg.accel_bound, count));
        (solve_followers(&ctx, count, &mut progress), worst.join())
    });
    let (outcomes, tally) = solved?;
    let worst = worst.map_err(|_| {
        CertificateError::NotVerified("safety: the worst-case search did not end".into())
    })?;
    let mut per_follower = Vec::with_capacity(count);
    let mut states = Vec::with_capacity(count);
    let mut cascaded = 0;
    for o in outcomes {
        let Some(best) = o.best else {
            let why = o
                .last_error
                .map_or_else(|| "no solve ran".to_string(), |e| e.to_string());
            return Ok(Err(NoSafetyBound {
                reason: format!(
                    "follower {}: no quadratic function bounds its spacing error in both modes ({why})",
                    o.follower + 1
                ),
                solves: tally.solves,
            }));
        };
        cascaded += usize::from(o.cascaded);
        states.push(o.states);
        per_follower.push(best);
    }
    let mut bound = assemble(scn, cfg, &cut, &per_follower, t, tally, started);
    bound.states = states;
    if cascaded > 0 {
        bound.method = format!(
            "invariant ellipsoid, one P for both modes; window cascade of {} vehicles for {cascaded} followers, the leading subsystem for the others; line search over lambda",
            cfg.window
        );
    } else if bound.states.iter().any(|[f, w]| f < w) {
        bound.method = "invariant ellipsoid, one P for both modes, per follower on the subspace of its leading subsystem reachable from formation (the free part on the invariant subspace of its start); line search over lambda".into();
    }
    if tally.barrier > 0 {
        bound.method = format!(
            "{}; solved by the barrier method (path-following in P, Newton steps counted as iterations) for {} of {} solves{}",
            bound.method,
            tally.barrier,
            tally.solves,
            if tally.barrier < tally.solves {
                ", clarabel for the others (problems up to 16 states, the lifts)"
            } else {
                ""
            }
        );
    }
    bound.worst_case_found = worst;
    bound.dynamics_fingerprint = dynamics_fingerprint(scn);
    bound.start_fingerprint = cut.fingerprint();
    bound.solve_ms = started.elapsed().as_secs_f64() * 1e3;
    Ok(Ok(bound))
}

/// The bound's report from the per-follower solutions.
fn assemble(
    scn: &Scenario,
    cfg: &SafetyConfig,
    cut: &InitialCut,
    sols: &[PeakSolution],
    t: f64,
    tally: SolveTally,
    started: Instant,
) -> SafetyBound {
    let b = cfg.accel_bound;
    let start = 2.0 * t;
    let forced: Vec<f64> = sols
        .iter()
        .enumerate()
        .map(|(i, s)| (s.forced_gain * b).max(cut.early_forced[i] * b))
        .collect();
    let before_start: Vec<f64> = (0..sols.len())
        .map(|i| cut.early_free[0][i].abs().max(cut.early_free[1][i].abs()))
        .collect();
    let amplitude: Vec<f64> = sols.iter().map(|s| s.free_amplitude).collect();
    let rate: Vec<f64> = sols.iter().map(|s| -s.free_rho.ln() / (2.0 * t)).collect();
    let free_max: Vec<f64> = amplitude
        .iter()
        .zip(&before_start)
        .map(|(a, e)| a.max(*e))
        .collect();
    FreeEnvelope {
        below_tenth_gap_after: amplitude
            .iter()
            .zip(&rate)
            .map(|(&a, &r)| settle_time(a, r, start, 0.1 * scn.gap))
            .collect(),
        amplitude,
        rate,
        start,
        before_start,
    }
    .into_bound(scn, cfg, forced, free_max, sols, tally, started)
}

impl FreeEnvelope {
    #[allow(clippy::too_many_arguments)]
    fn into_bound(
        self,
        scn: &Scenario,
        cfg: &SafetyConfig,
        forced: Vec<f64>,
        free_max: Vec<f64>,
        sols: &[PeakSolution],
        tally: SolveTally,
        started: Instant,
    ) -> SafetyBound {
        let mut b = SafetyBound::of_parts(
            scn,
            cfg.accel_bound,
            SafetyClass::Any,
            forced,
            free_max,
            self,
        );
        b.method = "invariant ellipsoid, one P for both modes, per follower on its leading subsystem; line search over lambda".into();
        b.lambda = sols.iter().map(|s| s.lambda).collect();
        b.solves = tally.solves;
        b.iterations = tally.iterations;
        b.almost_solved = tally.almost;
        b.solve_ms = started.elapsed().as_secs_f64() * 1e3;
        b
    }
}

impl SafetyBound {
    /// A bound from its forced part and the free part's largest value and envelope (gaps and
    /// totals derived; the search's record empty, for the caller to fill).
    fn of_parts(
        scn: &Scenario,
        accel_bound: f64,
        class: SafetyClass,
        forced: Vec<f64>,
        free_max: Vec<f64>,
        free_envelope: FreeEnvelope,
    ) -> Self {
        SafetyBound {
            accel_bound,
            class,
            min_gap_in_formation: forced
                .iter()
                .map(|f| scn.gap - f - scn.vehicle_length)
                .collect(),
            max_spacing_error: forced.iter().zip(&free_max).map(|(f, e)| f + e).collect(),
            forced_max_spacing_error: forced,
            free_envelope,
            method: String::new(),
            lambda: Vec::new(),
            solves: 0,
            iterations: 0,
            almost_solved: 0,
            states: Vec::new(),
            solve_ms: 0.0,
            worst_case_found: Vec::new(),
            dynamics_fingerprint: String::new(),
            start_fingerprint: String::new(),
        }
    }

    /// The largest forced bound over the followers (m).
    pub fn largest_forced(&self) -> f64 {
        self.forced_max_spacing_error
            .iter()
            .fold(0.0, |a, &b| a.max(b))
    }

    /// The smallest gap in formation over the followers (m).
    pub fn smallest_gap(&self) -> f64 {
        self.min_gap_in_formation
            .iter()
            .fold(f64::INFINITY, |a, &b| a.min(b))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::leader_input::in_formation;
    use crate::config::load_scenario;
    use crate::core::Strategy;
    use std::path::Path;

    /// A checked P passes, and the same P scaled up (claiming half the bound) is caught.
    #[test]
    fn check_catches_a_bound_too_small() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/thesis_case2.toml");
        let scn = match load_scenario(&path) {
            Ok(s) => s.with_strategy(Strategy::Observer),
            Err(e) => panic!("{e}"),
        };
        let model = extract_leader_input(&scn).unwrap_or_else(|e| panic!("{e}"));
        let cut = initial_cut(&scn, &model).unwrap_or_else(|e| panic!("{e}"));
        let (rows, cols) = window_of(&model, 0, 2);
        assert!(cols.is_empty());
        let sys =
            PeakSystem::new(&model, &cut, 0, rows, &cols, None).unwrap_or_else(|e| panic!("{e}"));
        let lambda = 0.995;
        let ((ps, mu), _) = sys
            .solve(lambda, 1e-4, false, &[])
            .unwrap_or_else(|e| panic!("{e}"));
        let sol = sys
            .check(&ps, &mu, lambda)
            .unwrap_or_else(|e| panic!("{e}"));
        assert!(sol.forced_gain.is_finite() && sol.forced_gain > 0.0);
        let tighter = [&ps[0] * 4.0, &ps[1] * 4.0];
        assert!(
            sys.check(&tighter, &mu, lambda).is_err(),
            "P x 4 claims half the bound"
        );
        // A lambda the P was not solved for is caught too.
        assert!(sys.check(&ps, &mu, lambda - 0.01).is_err());
    }

    /// Follower `i`'s leading subsystem of the thesis platoon in formation, `observer`.
    fn formation_leading_system(i: usize) -> PeakSystem {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/thesis_case2.toml");
        let scn = match load_scenario(&path) {
            Ok(s) => in_formation(&s.with_strategy(Strategy::Observer)),
            Err(e) => panic!("{e}"),
        };
        let model = extract_leader_input(&scn).unwrap_or_else(|e| panic!("{e}"));
        let cut = initial_cut(&scn, &model).unwrap_or_else(|e| panic!("{e}"));
        let (rows, cols) = window_of(&model, i, 0);
        PeakSystem::new(&model, &cut, i, rows, &cols, None).unwrap_or_else(|e| panic!("{e}"))
    }

    /// Followers solved side by side give the same bounds, solves and Newton steps whatever
    /// the number of workers (each reads only its own bracket), and report every follower.
    #[test]
    fn followers_side_by_side_do_not_depend_on_the_workers() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/thesis_case2.toml");
        let scn = match load_scenario(&path) {
            Ok(s) => in_formation(&s.with_strategy(Strategy::Observer)),
            Err(e) => panic!("{e}"),
        };
        let mut cfg = SafetyConfig::new(2.0);
        cfg.followers = Some(4);
        let run = |workers: usize| {
            let mut heard = Vec::new();
            let b = match bound_by_workers(&scn, &cfg, workers, |d| heard.push(d.follower)) {
                Ok(Ok(b)) => b,
                Ok(Err(e)) => panic!("{}", e.reason),
                Err(e) => panic!("{e}"),
            };
            heard.sort_unstable();
            assert_eq!(heard, vec![1, 2, 3, 4]);
            b
        };
        let (one, two) = (run(1), run(2));
        assert_eq!(one.forced_max_spacing_error, two.forced_max_spacing_error);
        assert_eq!((one.solves, one.iterations), (two.solves, two.iterations));
        assert_eq!(one.states, two.states);
    }

    /// The barrier method's P for follower 1 passes the check with a bound no looser than
    /// clarabel's at the same lambda (within 0.1 %), and the same P made slightly infeasible
    /// (scaled by 1.001: the input row is tight at the optimum) is refused.
    #[test]
    fn barrier_solution_is_checked_and_a_perturbed_one_refused() {
        let sys = formation_leading_system(0);
        let lambda = 0.996;
        let mut cfg = SafetyConfig::new(2.0);
        cfg.solver = PeakSolver::Barrier;
        let (r, tally) = sys.solve_checked(lambda, &cfg, &[]);
        let sol = r.unwrap_or_else(|e| panic!("{e}"));
        assert!(tally.iterations > 0);
        cfg.solver = PeakSolver::Clarabel;
        let clarabel = match sys.solve_checked(lambda, &cfg, &[]) {
            (Ok(s), _) => s,
            (Err(e), _) => panic!("{e}"),
        };
        assert!(
            sol.forced_gain <= clarabel.forced_gain * 1.001,
            "barrier {} vs clarabel {}",
            sol.forced_gain,
            clarabel.forced_gain
        );
        let mu = [[1.0 - lambda, 0.0]; 2];
        assert!(sys.check(&sol.p, &mu, lambda).is_ok());
        let bad = [&sol.p[0] * 1.001, &sol.p[1] * 1.001];
        assert!(
            sys.check(&bad, &mu, lambda).is_err(),
            "P x 1.001 leaves the LMI"
        );
    }

    /// Follower 2 in formation: the forced problem is solved on a smaller reachable subspace,
    /// its lift passes the check on the whole window with (nearly) the reduced bound; a
    /// subspace that misses a reachable direction (a mutated, non-invariant basis) gives a
    /// smaller reduced bound that the lift refuses, and so does the reduced P scaled up.
    #[test]
    fn lift_is_checked_on_the_whole_window() {
        let sys = formation_leading_system(1);
        let split = match sys.split_reachable() {
            Ok(Some(s)) => s,
            Ok(None) => panic!("no reachable subspace"),
            Err(e) => panic!("{e}"),
        };
        // In formation the free starts are round-off.
        assert!(split.free.as_ref().is_none_or(|f| f.scale < 1e-9));
        let (reduced, u) = &split.forced;
        assert!(u.ncols() < sys.dim(), "{} of {}", u.ncols(), sys.dim());
        let cfg = SafetyConfig::new(2.0);
        let lambda = 0.9955;
        let solve = |s: &PeakSystem| match s.solve_checked(lambda, &cfg, &[]) {
            (Ok(sol), _) => sol,
            (Err(e), _) => panic!("{e}"),
        };
        let sol = solve(reduced);
        let lifted = match reduced.lift(&sys, u, &sol, &cfg) {
            (Ok(l), _) => l,
            (Err(e), _) => panic!("{e}"),
        };
        assert!(
            lifted.forced_gain >= sol.forced_gain * (1.0 - 1e-9)
                && lifted.forced_gain <= sol.forced_gain * 1.001,
            "lifted {} vs reduced {}",
            lifted.forced_gain,
            sol.forced_gain
        );
        let mut scaled = sol.clone();
        scaled.p = [&sol.p[0] * 4.0, &sol.p[1] * 4.0];
        assert!(reduced.lift(&sys, u, &scaled, &cfg).0.is_err(), "P x 4");
        // Drop the last basis direction: the subspace is no longer invariant.
        let short = u.columns(0, u.ncols() - 1).into_owned();
        let truncated = sys.on_subspace(&short, true);
        let wrong = solve(&truncated);
        assert!(
            truncated.lift(&sys, &short, &wrong, &cfg).0.is_err(),
            "a non-invariant basis must be refused (reduced bound {} vs {})",
            wrong.forced_gain,
            sol.forced_gain
        );
    }

    /// The line search finds the minimum of a unimodal cost between grid points, skips
    /// failed points, and the lambda grid stays below 1 - rho^2 and spans LAMBDA_SPAN.
    #[test]
    fn line_search_refines_between_grid_points() {
        let rho2 = 0.982f64;
        let grid = lambda_grid(rho2, 4);
        let top = (1.0 - rho2).ln();
        assert!(grid
            .iter()
            .all(|&s| s < top && s >= top - LAMBDA_SPAN.ln() - 1e-2));
        assert!(grid.windows(2).all(|w| w[1] < w[0]));
        // Minimum at s* between two grid points; s above s_fail "fails" (no P).
        let s_star = grid[1] - 0.37 * (grid[1] - grid[2]);
        let s_fail = grid[0] - 0.1;
        let mut evals = 0;
        let mut eval = |s: f64| {
            evals += 1;
            (s < s_fail).then_some(s)
        };
        let f = |s: &f64| 1.0 + (s - s_star).powi(2);
        let coarse = line_search(&grid, 0, 0, top, &mut eval, f).unwrap_or(f64::NAN);
        let fine = line_search(&grid, 6, 0, top, &mut eval, f).unwrap_or(f64::NAN);
        assert_eq!(evals, 4 + 4 + 6);
        assert!(
            (fine - s_star).abs() < 0.3 * (coarse - s_star).abs(),
            "{fine} vs {coarse}, s* = {s_star}"
        );
        let mut none = |_: f64| None::<f64>;
        assert!(line_search(&grid, 3, 0, top, &mut none, f).is_none());
        // A minimum below the grid's last point: the walk reaches it (two steps beyond, and a
        // third that passes it), the plain grid stops at its end; a walk never passes `top`.
        let step = grid[2] - grid[3];
        let below = grid[3] - 1.6 * step;
        let g = |s: &f64| 1.0 + (s - below).powi(2);
        let mut plain = |s: f64| Some(s);
        let stuck = line_search(&grid, 0, 0, top, &mut plain, g).unwrap_or(f64::NAN);
        assert_eq!(stuck, grid[3]);
        let mut walked = Vec::new();
        let mut tracked = |s: f64| {
            walked.push(s);
            Some(s)
        };
        let found = line_search(&grid, 0, 3, top, &mut tracked, g).unwrap_or(f64::NAN);
        assert!((found - (grid[3] - 2.0 * step)).abs() < 1e-12, "{found}");
        assert_eq!(walked.len(), 4 + 3);
        let above = grid[0] + 5.0 * step;
        let h = |s: &f64| 1.0 + (s - above).powi(2);
        let mut capped = |s: f64| {
            assert!(s <= top, "{s} above {top}");
            Some(s)
        };
        assert_eq!(line_search(&grid, 0, 3, top, &mut capped, h), Some(grid[0]));
    }
}
