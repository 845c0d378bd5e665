//! Cascade certificate for block lower-triangular mode pairs (predecessor-type topologies).
//!
//! With vehicle `i` driven only by vehicles `j < i`, both mode matrices are block lower
//! triangular. A per-vehicle block-diagonal `P = diag(P_1, ..., P_N)` then exists exactly when
//! every diagonal block pair `(Ms_ii, Ma_ii)` has one (strictly), but the joint LMI that finds it
//! is badly conditioned: the couplings must be absorbed by weights on the blocks that grow
//! geometrically along the string, so interior-point solves of the whole system end
//! `NumericalError` or need seconds at n = 54. The cascade instead
//! 1. solves one small LMI per vehicle on its diagonal blocks, posed `margin` (1/s) tighter than
//!    the rates it reports, and
//! 2. finds, vehicle by vehicle, the smallest power-of-two weight `2^e_i` (exact in floating
//!    point) under which the leading subsystem of vehicles `0..=i` satisfies both decay
//!    inequalities in the scaled coordinates `w = D^-1 z`, `D = diag(2^e)`, `M_w = D^-1 M D`
//!    (the couplings below the diagonal shrink by `2^(e_j - e_i)`).
//!
//! The result is verified as a whole by [`super::verify::verify`] on `(D^-1 Ms D,
//! D^-1 Ma D)` with `P_w = diag(P_i)`; it is a certificate of the reduced system itself because
//! `P = D^-1 P_w D^-1` satisfies the same inequalities (the similarity is exact). It is reported
//! in the scaled coordinates, where `P_w` keeps the per-vehicle condition numbers (the reduced-
//! coordinate `P` would carry the geometric weights, ~1e10 and beyond, as a full P does).

use std::ops::Range;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use nalgebra::{Cholesky, DMatrix};

use super::config::CertificateConfig;
use super::error::CertificateError;
use super::joint::BlockLmi;
use super::solver::CertificateSolver;
use super::types::Certificate;
use crate::analysis::modes::Reduced;
use crate::core::Strategy;
use crate::linalg::blocks::diagonal_block;
use crate::linalg::{block_diagonal, similarity, upper_block_residual};

/// One vehicle's (P_s, P_a).
type BlockPair = (DMatrix<f64>, DMatrix<f64>);

/// Largest weight step between consecutive vehicles, as a power of two.
pub(super) const MAX_SHIFT: i32 = 60;
/// Largest total weight: beyond ~2^1000 between two blocks the scaled couplings would round
/// away (or overflow), and the similarity would no longer be exact.
const MAX_TOTAL_SHIFT: i32 = 900;

/// Per-vehicle LMIs and the scaling search of one block lower-triangular reduced system.
pub struct Cascade {
    strategy: Strategy,
    control_dt: f64,
    normal: DMatrix<f64>,
    attacked: DMatrix<f64>,
    ranges: Vec<Range<usize>>,
    /// Distinct diagonal block pairs, and for each vehicle the index of its pair.
    vehicles: Vec<BlockLmi>,
    which: Vec<usize>,
    margin: f64,
    /// Which vehicle's LMI is tried first.
    first_try: FailFirst,
}

impl Cascade {
    /// The cascade for `reduced`, or `None` when it has one block or is not block lower
    /// triangular (bidirectional topologies): those go to the joint LMI or Lyapunov candidates.
    pub fn new(reduced: &Reduced, cfg: &CertificateConfig) -> Option<Self> {
        let ranges = reduced.block_ranges();
        if !reduced.per_vehicle
            || ranges.len() < 2
            || upper_block_residual(&reduced.normal, &ranges) != 0.0
            || upper_block_residual(&reduced.attacked, &ranges) != 0.0
        {
            return None;
        }
        let (pairs, which) = distinct_block_pairs(reduced, &ranges);
        let vehicles = pairs
            .into_iter()
            .map(|(ms, ma)| {
                let len = ms.nrows();
                BlockLmi::for_pair(reduced.strategy, reduced.control_dt, ms, ma, vec![len], cfg)
            })
            .collect();
        Some(Self {
            strategy: reduced.strategy,
            control_dt: reduced.control_dt,
            normal: reduced.normal.clone(),
            attacked: reduced.attacked.clone(),
            ranges,
            vehicles,
            which,
            margin: cfg.cascade_margin,
            first_try: FailFirst::default(),
        })
    }

    /// One cascade solve at (gs, ga, mu) (mu = 1: one P for both modes), verified as a whole.
    pub fn solve(
        &self,
        gamma_s: f64,
        gamma_a: f64,
        mu: f64,
    ) -> Result<Certificate, CertificateError> {
        let t = self.control_dt;
        let (gs_posed, ga_posed) = (gamma_s + self.margin, gamma_a - self.margin);
        let solved = self.solve_vehicles(gs_posed, ga_posed, mu)?;
        let (blocks_s, blocks_a): (Vec<_>, Vec<_>) = solved.into_iter().unzip();
        let n = self.normal.nrows();
        let qs = block_diagonal(&blocks_s, n);
        let qa = block_diagonal(&blocks_a, n);
        let e = self.weights(&qs, &qa, (-gamma_s * t).exp(), (gamma_a * t).exp())?;
        let ms_w = similarity(&self.normal, &e);
        let ma_w = similarity(&self.attacked, &e);
        Certificate::verified(
            self.strategy,
            t,
            (&ms_w, &ma_w),
            (qs, qa),
            (gamma_s, gamma_a, mu),
            e,
        )
    }

    /// The power-of-two weights, vehicle by vehicle: the smallest under which the leading
    /// subsystem decays at `cs` (normal) and `ca` (attacked) with the per-vehicle P's.
    fn weights(
        &self,
        qs: &DMatrix<f64>,
        qa: &DMatrix<f64>,
        cs: f64,
        ca: f64,
    ) -> Result<Vec<i32>, CertificateError> {
        let mut e = vec![0i32; self.normal.nrows()];
        let mut base = 0i32;
        for (v, r) in self.ranges.iter().enumerate().skip(1) {
            let lead = r.end;
            let holds = |k: i32, e: &mut [i32]| -> bool {
                e[r.clone()].fill(base + k);
                let q = |m: &DMatrix<f64>| {
                    similarity(&m.view((0, 0), (lead, lead)).into_owned(), &e[..lead])
                };
                let sub = |p: &DMatrix<f64>| p.view((0, 0), (lead, lead)).into_owned();
                decays(&q(&self.normal), &sub(qs), cs) && decays(&q(&self.attacked), &sub(qa), ca)
            };
            let k = smallest_shift(|k| holds(k, &mut e)).ok_or_else(|| {
                CertificateError::NotVerified(format!(
                    "cascade: the couplings into vehicle block {v} are not absorbed by weights up to 2^{MAX_SHIFT}"
                ))
            })?;
            e[r.clone()].fill(base + k);
            base += k;
            if base > MAX_TOTAL_SHIFT {
                return Err(CertificateError::NotVerified(format!(
                    "cascade: weights reach 2^{base} at vehicle block {v} (more than 2^{MAX_TOTAL_SHIFT} would not be exact)"
                )));
            }
        }
        Ok(e)
    }
}

impl CertificateSolver for Cascade {
    fn name(&self) -> &'static str {
        "cascade"
    }

    fn ga_headroom(&self) -> f64 {
        // Milliseconds per solve: room for a P shared with the normal mode.
        32.0
    }

    fn solve(&self, gamma_s: f64, gamma_a: f64, mu: f64) -> Result<Certificate, CertificateError> {
        Cascade::solve(self, gamma_s, gamma_a, mu)
    }
}

impl Cascade {
    /// The per-vehicle LMIs (one per distinct block pair), spread over the available cores
    /// (they are independent), the one that failed last tried first ([`FailFirst`]).
    fn solve_vehicles(
        &self,
        gamma_s: f64,
        gamma_a: f64,
        mu: f64,
    ) -> Result<Vec<BlockPair>, CertificateError> {
        let distinct = self.first_try.run(&self.vehicles, |lmi: &BlockLmi| {
            lmi.solve(gamma_s, gamma_a, mu).map(|c| (c.ps, c.pa))
        })?;
        Ok(self.which.iter().map(|&i| distinct[i].clone()).collect())
    }
}

/// The distinct diagonal block pairs `(Ms_ii, Ma_ii)` of `ranges`, and for each block the index
/// of its pair: identical pairs (the followers of a homogeneous `plf` platoon past the first)
/// are one LMI, solved once per point.
pub(super) fn distinct_block_pairs(
    reduced: &Reduced,
    ranges: &[Range<usize>],
) -> (Vec<BlockPair>, Vec<usize>) {
    let mut pairs: Vec<BlockPair> = Vec::new();
    let mut which = Vec::with_capacity(ranges.len());
    for r in ranges {
        let pair = (
            diagonal_block(&reduced.normal, r),
            diagonal_block(&reduced.attacked, r),
        );
        match pairs.iter().position(|p| *p == pair) {
            Some(i) => which.push(i),
            None => {
                which.push(pairs.len());
                pairs.push(pair);
            }
        }
    }
    (pairs, which)
}

/// Independent per-block solves that all must succeed, tried with the block that failed last
/// first: a failing solve then usually costs one block, not all of them before the failing one.
/// The order is a function of the solves so far, never of timing, and the answer does not
/// depend on it (each block's solve is deterministic); only which failure is reported does.
#[derive(Debug, Default)]
pub(super) struct FailFirst {
    last_failed: AtomicUsize,
}

impl FailFirst {
    /// `solve` on every item; the results in item order, or the first failure in the order
    /// tried (remembered for the next call).
    pub(super) fn run<T: Sync, R: Send>(
        &self,
        items: &[T],
        solve: impl Fn(&T) -> Result<R, CertificateError> + Sync,
    ) -> Result<Vec<R>, CertificateError> {
        let first = self.last_failed.load(Ordering::Relaxed);
        let order: Vec<usize> = (first < items.len())
            .then_some(first)
            .into_iter()
            .chain((0..items.len()).filter(|&i| i != first))
            .collect();
        in_order_until_failure(items, &order, solve).map_err(|(i, e)| {
            self.last_failed.store(i, Ordering::Relaxed);
            e
        })
    }
}

/// Runs `solve` on `items` in `order` (a permutation of their indices) on up to the available
/// cores, taking no new item after a failure. Returns the results in item order, or the index
/// and error of the first item in `order` that fails: exactly what one thread going through
/// `order` returns, whatever the timing (items are taken in order, so every item before a
/// failing one was taken and runs to its end).
pub(super) fn in_order_until_failure<T: Sync, R: Send>(
    items: &[T],
    order: &[usize],
    solve: impl Fn(&T) -> Result<R, CertificateError> + Sync,
) -> Result<Vec<R>, (usize, CertificateError)> {
    let workers = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .min(order.len());
    let next = AtomicUsize::new(0);
    let stop = AtomicBool::new(false);
    let work = || {
        let mut done: Vec<(usize, Result<R, CertificateError>)> = Vec::new();
        while !stop.load(Ordering::Acquire) {
            let pos = next.fetch_add(1, Ordering::AcqRel);
            let Some(&i) = order.get(pos) else { break };
            let r = solve(&items[i]);
            if r.is_err() {
                stop.store(true, Ordering::Release);
            }
            done.push((pos, r));
        }
        done
    };
    let mut done = if workers <= 1 {
        work()
    } else {
        let parts: Vec<_> = std::thread::scope(|scope| {
            let handles: Vec<_> = (0..workers).map(|_| scope.spawn(work)).collect();
            // Join every thread before looking at any result.
            handles.into_iter().map(|h| h.join()).collect()
        });
        let mut all = Vec::with_capacity(order.len());
        for part in parts {
            let part = part.map_err(|_| {
                (
                    0,
                    CertificateError::NotVerified("a per-block LMI thread panicked".into()),
                )
            })?;
            all.extend(part);
        }
        all
    };
    done.sort_by_key(|&(pos, _)| pos);
    let mut out: Vec<(usize, R)> = Vec::with_capacity(done.len());
    for (pos, r) in done {
        match r {
            Ok(v) => out.push((order[pos], v)),
            Err(e) => return Err((order[pos], e)),
        }
    }
    out.sort_by_key(|&(i, _)| i);
    Ok(out.into_iter().map(|(_, v)| v).collect())
}

/// Relative room the scaling search leaves below each rate, larger than the round-off
/// allowance of the final [`super::verify::verify`] (~1e-8 at n = 54 with well-conditioned
/// blocks, ~6e-6 for `hold` near its rate supremum, where the per-vehicle P's have condition
/// numbers ~5e5), so that a weight the search accepts also passes there; well below the
/// per-vehicle margin (`cascade_margin` T = 1e-4).
const SEARCH_ROOM: f64 = 3e-5;

/// Quick test of `M' P M < c (1 - SEARCH_ROOM) P` by Cholesky (the whole certificate is
/// verified properly afterwards).
fn decays(m: &DMatrix<f64>, p: &DMatrix<f64>, c: f64) -> bool {
    let gap = p * (c * (1.0 - SEARCH_ROOM)) - m.transpose() * p * m;
    Cholesky::new((&gap + gap.transpose()) * 0.5).is_some()
}

/// Smallest k in [0, MAX_SHIFT] with `holds(k)`, assuming larger k only help (probes 0, 1, 2,
/// 4, ... then bisects); `None` if even MAX_SHIFT fails.
pub(super) fn smallest_shift(mut holds: impl FnMut(i32) -> bool) -> Option<i32> {
    if holds(0) {
        return Some(0);
    }
    let (mut bad, mut good) = (0, None);
    let mut k = 1;
    while k <= MAX_SHIFT {
        if holds(k) {
            good = Some(k);
            break;
        }
        bad = k;
        k = if k * 2 > MAX_SHIFT && k < MAX_SHIFT {
            MAX_SHIFT
        } else {
            k * 2
        };
    }
    let mut good = good?;
    while good - bad > 1 {
        let mid = (good + bad) / 2;
        if holds(mid) {
            good = mid;
        } else {
            bad = mid;
        }
    }
    Some(good)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn smallest_shift_finds_the_threshold() {
        for threshold in [0, 1, 5, 17, 33, 60] {
            assert_eq!(smallest_shift(|k| k >= threshold), Some(threshold));
        }
        assert_eq!(smallest_shift(|_| false), None);
    }

    /// A solve that fails on the items of `bad`.
    fn failing(bad: &[usize]) -> impl Fn(&usize) -> Result<usize, CertificateError> + Sync + '_ {
        move |&i| {
            if bad.contains(&i) {
                Err(CertificateError::NotVerified(format!("item {i}")))
            } else {
                Ok(10 * i)
            }
        }
    }

    /// Results come back in item order; of several failures the first in the order tried is
    /// reported, every time (whatever the threads' timing).
    #[test]
    fn in_order_until_failure_answers_as_one_thread_would() {
        let items: Vec<usize> = (0..7).collect();
        let order = [3, 0, 1, 2, 4, 5, 6];
        let all = in_order_until_failure(&items, &order, failing(&[])).ok();
        assert_eq!(all, Some(vec![0, 10, 20, 30, 40, 50, 60]));
        for _ in 0..50 {
            let first = |bad: &[usize]| {
                in_order_until_failure(&items, &order, failing(bad))
                    .err()
                    .map(|e| e.0)
            };
            assert_eq!(first(&[5, 1]), Some(1));
            assert_eq!(first(&[1, 3]), Some(3));
            assert_eq!(first(&[6]), Some(6));
        }
    }

    /// The item that failed last is tried first next time (and so reported over an earlier one).
    #[test]
    fn fail_first_tries_the_last_failure_first() {
        let items: Vec<usize> = (0..6).collect();
        let f = FailFirst::default();
        assert!(f.run(&items, failing(&[4])).is_err());
        let e = f.run(&items, failing(&[1, 4])).err().map(|e| e.to_string());
        assert!(e.is_some_and(|m| m.contains("item 4")));
        assert_eq!(
            f.run(&items, failing(&[])).ok(),
            Some(vec![0, 10, 20, 30, 40, 50])
        );
    }
}
