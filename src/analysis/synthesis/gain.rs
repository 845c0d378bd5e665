//! One generic gain synthesis: bisection on the decay rate over an LMI, every solved
//! candidate checked by eigenvalues and norm before it counts. The controller and the observer
//! are two [`GainDesign`]s.

use nalgebra::{Complex, DMatrix};

use super::error::SynthesisError;
use super::spectrum::max_re;
use super::types::SynthesisConfig;
use crate::lmi::{LmiError, SolveStats, Status};

/// One gain design problem: its LMI at a decay rate, the check of what it returns, and the
/// rank test of the modes its decay target must move.
pub(super) trait GainDesign {
    /// "controller" or "observer", for messages.
    const WHAT: &'static str;

    /// The bound on the gain's norm in force.
    fn gain_bound(&self) -> f64;

    /// Refuse a model whose modes with Re >= -alpha cannot be moved (PBH test).
    fn check_modes(&self, alpha: f64) -> Result<(), SynthesisError>;

    /// Solve the LMI at decay rate alpha: the gain and the cost of the solve.
    fn solve_at(&self, alpha: f64) -> Result<(DMatrix<f64>, SolveStats), LmiError>;

    /// Eigenvalues and norm of a solved gain, and a reason to reject it at alpha.
    fn check(&self, gain: &DMatrix<f64>, alpha: f64) -> Result<Check, SynthesisError>;
}

/// A verified gain: where the bisection ended and the final check's numbers.
pub(super) struct DesignedGain {
    /// The bisection's outcome (its value is the gain).
    pub bisection: Bisection<DMatrix<f64>>,
    /// The check of the returned gain (passed).
    pub check: Check,
}

/// The largest decay rate `design` reaches (or `fixed`, when given), verified: the one
/// synthesis behind both the controller and the observer (`cfg` already validated).
pub(super) fn synthesise_gain<D: GainDesign>(
    design: &D,
    fixed: Option<f64>,
    cfg: &SynthesisConfig,
) -> Result<DesignedGain, SynthesisError> {
    design.check_modes(fixed.unwrap_or(cfg.alpha_min))?;
    let bisection = bisect(
        fixed,
        (cfg.alpha_min, cfg.alpha_max),
        cfg.alpha_tol,
        |a| design.solve_at(a),
        |g, a| Ok(design.check(g, a)?.why),
    )
    .map_err(|s| stop_error(s, D::WHAT, design.gain_bound()))?;
    // Recompute for the report; `bisect` only returns verified candidates.
    let check = design.check(&bisection.value, bisection.alpha)?;
    if let Some(detail) = check.why {
        return Err(SynthesisError::VerificationFailed {
            what: D::WHAT,
            detail,
        });
    }
    Ok(DesignedGain { bisection, check })
}

/// Outcome of a bisection on the decay rate.
pub(super) struct Bisection<T> {
    /// Decay rate reached.
    pub alpha: f64,
    /// The candidate found there.
    pub value: T,
    /// Whether the upper end of the bracket was reached.
    pub capped: bool,
    /// Solves run.
    pub solves: usize,
    /// Solved candidates rejected by the check.
    pub rejected: usize,
    /// Interior-point iterations over all solves.
    pub iterations: u32,
    /// Wall time of all solves (ms).
    pub solve_ms: f64,
}

/// Why a bisection stopped without a result.
enum BisectStop {
    /// Infeasible at this alpha (the least acceptable one).
    Infeasible(f64),
    /// The solver failed at this alpha (the least acceptable one).
    Failed(f64, Status),
    /// The solution at this alpha (the least acceptable one) failed its check.
    Unverified(String),
    /// Any other error (posing, eigenvalue routines).
    Error(SynthesisError),
}

/// One solve's verdict: only a `Solved` answer that passes its check counts as feasible.
enum SolveVerdict<T> {
    /// Solved and verified.
    Feasible(T),
    /// Infeasibility certificate.
    Infeasible,
    /// Any other solver status.
    Failed(Status),
    /// Solved, but the check failed (an inaccurate answer near the boundary).
    Unverified(String),
}

/// The solves of one bisection and what they cost.
struct Solves<S, V> {
    solve: S,
    verify: V,
    solves: usize,
    rejected: usize,
    iterations: u32,
    solve_ms: f64,
}

impl<T, S, V> Solves<S, V>
where
    S: FnMut(f64) -> Result<(T, SolveStats), LmiError>,
    V: FnMut(&T, f64) -> Result<Option<String>, SynthesisError>,
{
    /// One solve at alpha, counted, and its verdict.
    fn at(&mut self, alpha: f64) -> Result<SolveVerdict<T>, BisectStop> {
        let r = (self.solve)(alpha);
        self.solves += 1;
        let stats = match &r {
            Ok((_, s)) => Some(*s),
            Err(e) => e.stats(),
        };
        if let Some(s) = stats {
            self.iterations += s.iterations;
            self.solve_ms += s.solve_ms;
        }
        match r {
            Ok((v, _)) => match (self.verify)(&v, alpha).map_err(BisectStop::Error)? {
                None => Ok(SolveVerdict::Feasible(v)),
                Some(why) => {
                    self.rejected += 1;
                    Ok(SolveVerdict::Unverified(why))
                }
            },
            Err(LmiError::Infeasible { .. }) => Ok(SolveVerdict::Infeasible),
            Err(LmiError::Unbounded { status, .. })
            | Err(LmiError::SolverFailed { status, .. }) => Ok(SolveVerdict::Failed(status)),
            Err(e) => Err(BisectStop::Error(e.into())),
        }
    }

    /// The bisection's record around its result.
    fn finish(self, (alpha, value): (f64, T), capped: bool) -> Bisection<T> {
        Bisection {
            alpha,
            value,
            capped,
            solves: self.solves,
            rejected: self.rejected,
            iterations: self.iterations,
            solve_ms: self.solve_ms,
        }
    }
}

/// Largest feasible alpha in `[lo, hi]` to within tol, or the single point `fixed`. `verify`
/// returns a reason to reject a solved candidate. Inside the bracket a failed or rejected
/// solve counts as infeasible (conservative); at the required point (lo or `fixed`) it is
/// reported, so no unverified gain ever comes out.
fn bisect<T>(
    fixed: Option<f64>,
    (lo, hi): (f64, f64),
    tol: f64,
    solve: impl FnMut(f64) -> Result<(T, SolveStats), LmiError>,
    verify: impl FnMut(&T, f64) -> Result<Option<String>, SynthesisError>,
) -> Result<Bisection<T>, BisectStop> {
    let mut solves = Solves {
        solve,
        verify,
        solves: 0,
        rejected: 0,
        iterations: 0,
        solve_ms: 0.0,
    };
    let required = fixed.unwrap_or(lo);
    let mut best = match solves.at(required)? {
        SolveVerdict::Feasible(v) => (required, v),
        SolveVerdict::Infeasible => return Err(BisectStop::Infeasible(required)),
        SolveVerdict::Failed(status) => return Err(BisectStop::Failed(required, status)),
        SolveVerdict::Unverified(why) => return Err(BisectStop::Unverified(why)),
    };
    if fixed.is_some() {
        return Ok(solves.finish(best, false));
    }
    if let SolveVerdict::Feasible(v) = solves.at(hi)? {
        return Ok(solves.finish((hi, v), true));
    }
    let (mut lo, mut hi) = (lo, hi);
    while hi - lo > tol {
        let mid = 0.5 * (lo + hi);
        match solves.at(mid)? {
            SolveVerdict::Feasible(v) => {
                lo = mid;
                best = (mid, v);
            }
            _ => hi = mid,
        }
    }
    Ok(solves.finish(best, false))
}

/// Turn a bisection stop into a synthesis error with context.
fn stop_error(stop: BisectStop, what: &'static str, gain_bound: f64) -> SynthesisError {
    match stop {
        BisectStop::Infeasible(alpha) => SynthesisError::Infeasible {
            what,
            gain_bound,
            alpha,
        },
        BisectStop::Failed(alpha, status) => SynthesisError::SolverFailed {
            what,
            alpha,
            status,
        },
        BisectStop::Unverified(detail) => SynthesisError::VerificationFailed { what, detail },
        BisectStop::Error(e) => e,
    }
}

/// Result of checking a solved gain: its eigenvalues, its norm, and a reason to reject it.
pub(super) struct Check {
    /// Eigenvalues computed before any rejection.
    pub eigs: Vec<Complex<f64>>,
    /// Norm of the gain.
    pub norm: f64,
    /// Why the gain is rejected (None: it passed).
    pub why: Option<String>,
}

impl Check {
    /// A rejection before any eigenvalue was computed.
    pub fn reject(norm: f64, why: String) -> Self {
        Check {
            eigs: Vec::new(),
            norm,
            why: Some(why),
        }
    }

    /// The eigenvalues of every block (`spectrum`), rejecting the gain at the first block
    /// whose slowest mode decays slower than `alpha` (within `tol`); `why` words that
    /// rejection from the block and its worst real part.
    pub fn decay<B>(
        norm: f64,
        alpha: f64,
        tol: f64,
        blocks: impl IntoIterator<Item = B>,
        mut spectrum: impl FnMut(&B) -> Result<Vec<Complex<f64>>, SynthesisError>,
        why: impl Fn(&B, f64) -> String,
    ) -> Result<Self, SynthesisError> {
        let mut eigs = Vec::new();
        for block in blocks {
            let e = spectrum(&block)?;
            let worst = max_re(&e);
            if worst > -alpha + tol {
                return Ok(Check {
                    eigs,
                    norm,
                    why: Some(why(&block, worst)),
                });
            }
            eigs.extend(e);
        }
        Ok(Check {
            eigs,
            norm,
            why: None,
        })
    }
}
