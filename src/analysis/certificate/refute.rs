//! Upper bounds on the true DoS tolerance: periodic patterns inside a class (F, f) under which
//! the linear error dynamics provably diverge, so that no sound certificate can reach them.
//!
//! A certificate for the class (F, f) covers every pattern with at most F onsets per second and
//! attack fraction below f (any offsets eta, T0: they only scale the transient). One period of
//! a periodic pattern, windows of `n_i` normal maps then `a_i` attacked ones, maps the reduced
//! state by `M = prod_i Ma^(a_i) Ms^(n_i)`; when its spectral radius exceeds 1 the pattern
//! diverges from almost every start. A window's `a` attacked maps need a DoS of only
//! `(a - 1) T + eps` (a window covers the send times `s <= t_k < e`), so the pattern has fraction
//! `sum (a_i - 1) / p` plus any eps and frequency `W / (p T)` for W windows in a period of p
//! maps: every sound certificate has `f_max(F) <=` that fraction at every `F >= W / (p T)`
//! (eta = W, T0 = the attacked time of a period suffice). With grid-aligned windows (as the
//! campaigns draw them) the same pattern has fraction `sum a_i / p`. Beacons go out every
//! control step (the two-mode model needs `v2v_dt = control_dt`), so a window's phase relative
//! to them is all in that one step.
//!
//! The scan, in two stages counted in period maps (never in seconds):
//! * **one window**: for each attacked length `a` (every one up to [`DENSE_ATTACKED`], then
//!   geometrically), the largest `n` with `rho(Ma^a Ms^n) > 1` found bit by bit from powers of
//!   two of `Ms` (a longer normal part lowers the fraction and the frequency alike, so it is
//!   the best pattern of that `a` at every F it serves; an `a` none of whose patterns with 1,
//!   a/8, a or the previous length's normal maps diverges is skipped);
//! * **several windows**: a seeded random search over patterns of 2 and 3 windows, then local
//!   moves on each frequency's best ([`RefuteConfig::multi_evaluations`]).
//!
//! Per F the result is the pattern of smallest fraction among those with at most F onsets per
//! second. The search assumes nothing it relies on: each pattern it reports is checked on its
//! own ([`diverges`]), with a margin against the round-off of defective eigenvalues at 1
//! (Jordan blocks of the dead-reckoned estimates).

use std::time::Instant;

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use super::error::CertificateError;
use super::verify::spectral_radius;
use crate::analysis::modes::Reduced;
use crate::core::rng::SplitMix64;

/// Every attacked length up to this is scanned; above it, lengths grow by [`ATTACKED_GROWTH`].
pub const DENSE_ATTACKED: usize = 16;

/// Ratio of successive attacked lengths above [`DENSE_ATTACKED`].
pub const ATTACKED_GROWTH: f64 = 1.1;

/// Powers of two of each mode kept: normal and attacked parts up to `2^POWERS - 1` maps.
pub const POWERS: usize = 17;

/// A period map's computed spectral radius must exceed 1 by this much to count as divergent.
pub const RHO_MARGIN: f64 = 1e-9;

/// The check of a reported pattern raises its period map to the power `K` (a power of two) at
/// which `rho^K` reaches 4, at most this power of two; it diverges when `rho(M^K) >= 2`.
pub const MAX_CHECK_POWER: u32 = 16;

/// Knobs of the scan (counted in period maps, never in seconds).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RefuteConfig {
    /// Longest attacked part scanned (maps).
    pub max_attacked: usize,
    /// Largest number of period maps the single-window scan evaluates.
    pub max_evaluations: usize,
    /// Period maps of the multi-window search (at a reduced state of at most 36; scaled by
    /// `(36 / n)^3` above).
    pub multi_evaluations: usize,
    /// Seed of the multi-window search.
    pub seed: u64,
}

impl Default for RefuteConfig {
    fn default() -> Self {
        RefuteConfig {
            max_attacked: 1 << 15,
            max_evaluations: 4000,
            multi_evaluations: 3000,
            seed: 1,
        }
    }
}

/// One periodic pattern: per window, `[normal, attacked]` maps (normal first), the windows in
/// order, the whole repeated.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Pattern {
    /// `[normal, attacked]` maps of each window of one period.
    pub windows: Vec<[usize; 2]>,
    /// Spectral radius of its period map.
    pub rho: f64,
}

impl Pattern {
    /// Period (maps).
    pub fn period(&self) -> usize {
        self.windows.iter().map(|w| w[0] + w[1]).sum()
    }

    /// Attacked maps per period.
    pub fn attacked(&self) -> usize {
        self.windows.iter().map(|w| w[1]).sum()
    }

    /// Its DoS fraction with the shortest windows that attack its maps: `sum (a_i - 1) / p`
    /// (the infimum; any eps above it realises the pattern).
    pub fn fraction(&self) -> f64 {
        let dos: usize = self.windows.iter().map(|w| w[1].saturating_sub(1)).sum();
        dos as f64 / self.period() as f64
    }

    /// Its fraction with grid-aligned windows: `sum a_i / p`.
    pub fn grid_fraction(&self) -> f64 {
        self.attacked() as f64 / self.period() as f64
    }

    /// Onset frequency (1/s) at control period `t`: windows per period over its length.
    pub fn frequency(&self, t: f64) -> f64 {
        self.windows.len() as f64 / (self.period() as f64 * t)
    }

    /// Whether it has at most F onsets per second on average (`windows / (p T) <= F`).
    fn within(&self, frequency: f64, t: f64) -> bool {
        self.frequency(t) <= frequency * (1.0 + 1e-12)
    }
}

/// At one F: the smallest fraction at which a checked periodic pattern of the class diverges.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NotTolerated {
    /// F (onsets/s).
    pub frequency: f64,
    /// Every sound certificate has `f_max(F) <=` this: the pattern's DoS fraction (its windows
    /// `(attacked - 1) T` plus any eps long).
    pub fraction: f64,
    /// The same pattern with grid-aligned windows of `attacked T`: `attacked / period`.
    pub grid_fraction: f64,
    /// Pattern period (control steps).
    pub period: usize,
    /// Attacked steps per period.
    pub attacked: usize,
    /// `[normal, attacked]` steps of each window of a period, in order.
    pub windows: Vec<[usize; 2]>,
    /// Spectral radius of its period map (growth of the error per period).
    pub rho: f64,
    /// Offsets of the class it lies in: `n(t1, t2) <= eta + F (t2 - t1)` with eta = its
    /// windows per period ...
    pub eta: f64,
    /// ... and attacked time `<= T0 + f (t2 - t1)` with T0 = its attacked time per period (s).
    pub t0: f64,
}

/// The scan's result: per F the smallest diverging fraction found, and its cost.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Refutation {
    /// One point per frequency where some checked pattern diverges (ascending F).
    pub not_tolerated: Vec<NotTolerated>,
    /// Every checked diverging pattern: per scanned attacked length, its single-window pattern
    /// with the longest diverging normal part, then the multi-window ones.
    pub patterns: Vec<Pattern>,
    /// Period maps whose spectral radius was computed.
    pub evaluations: usize,
    /// Whether `max_evaluations` cut the scan short.
    pub budget_exhausted: bool,
    /// Wall time (ms).
    pub refute_ms: f64,
}

impl Refutation {
    /// The point at frequency F (exactly one of the scan's frequencies), if any pattern diverges.
    pub fn at(&self, frequency: f64) -> Option<&NotTolerated> {
        self.not_tolerated
            .iter()
            .find(|p| (p.frequency - frequency).abs() <= 1e-12 * frequency.max(1.0))
    }
}

/// `M^k` from the powers of two `pow[j] = M^(2^j)` (k < 2^pow.len()).
fn power(pow: &[DMatrix<f64>], k: usize) -> DMatrix<f64> {
    let n = pow[0].nrows();
    let mut r = DMatrix::identity(n, n);
    for (j, p) in pow.iter().enumerate() {
        if k >> j & 1 == 1 {
            r = p * r;
        }
    }
    r
}

/// `M, M^2, M^4, ..., M^(2^(count - 1))`.
fn powers_of_two(m: &DMatrix<f64>, count: usize) -> Vec<DMatrix<f64>> {
    let mut out = vec![m.clone()];
    while out.len() < count {
        let last = &out[out.len() - 1];
        out.push(last * last);
    }
    out
}

/// The period map of `windows` (`[normal, attacked]` each, in order), step by step.
pub fn period_map(reduced: &Reduced, windows: &[[usize; 2]]) -> DMatrix<f64> {
    let mut m = DMatrix::identity(reduced.dim(), reduced.dim());
    for &[normal, attacked] in windows {
        for _ in 0..normal {
            m = &reduced.normal * m;
        }
        for _ in 0..attacked {
            m = &reduced.attacked * m;
        }
    }
    m
}

/// The cached powers of both modes, for period maps of any pattern.
struct Powers {
    normal: Vec<DMatrix<f64>>,
    attacked: Vec<DMatrix<f64>>,
}

impl Powers {
    /// The period map of `windows` from the powers of two.
    fn period_map(&self, windows: &[[usize; 2]]) -> DMatrix<f64> {
        let n = self.normal[0].nrows();
        let mut m = DMatrix::identity(n, n);
        for &[normal, attacked] in windows {
            m = power(&self.attacked, attacked) * power(&self.normal, normal) * m;
        }
        m
    }
}

/// Whether a period map provably diverges, and its spectral radius: `rho(M) > 1 +`
/// [`RHO_MARGIN`] and, raised to the power of two K at which `rho^K` reaches 4 (at most
/// `2^`[`MAX_CHECK_POWER`]), `rho(M^K) >= 2`. A defective eigenvalue at 1 (a Jordan block, which
/// grows polynomially, not exponentially) gives computed radii a little above 1 that do not
/// survive the power; a true radius above 1 does.
pub fn diverges(m: &DMatrix<f64>, reduced: &Reduced) -> Result<Option<f64>, CertificateError> {
    let blocks = reduced.block_ranges();
    let rho = spectral_radius(m, &blocks)?;
    if rho.is_nan() || rho <= 1.0 + RHO_MARGIN {
        return Ok(None);
    }
    let mut k: u32 = 0;
    while rho.powf(2f64.powi(k as i32)) < 4.0 {
        k += 1;
        if k > MAX_CHECK_POWER {
            return Ok(None);
        }
    }
    let mut p = m.clone();
    for _ in 0..k {
        p = &p * &p;
    }
    let rho_k = spectral_radius(&p, &blocks)?;
    Ok((rho_k.is_finite() && rho_k >= 2.0).then_some(rho))
}

/// The attacked lengths scanned: 1..=[`DENSE_ATTACKED`], then growing by [`ATTACKED_GROWTH`]
/// up to `max`.
pub fn attacked_lengths(max: usize) -> Vec<usize> {
    let mut out: Vec<usize> = (1..=DENSE_ATTACKED.min(max)).collect();
    let mut a = DENSE_ATTACKED as f64;
    loop {
        a *= ATTACKED_GROWTH;
        let k = a.round() as usize;
        if k > max {
            break;
        }
        if out.last() != Some(&k) {
            out.push(k);
        }
    }
    out
}

/// The single-window scan (module docs): per attacked length, the longest diverging normal
/// part, checked. Returns false when the budget ran out.
fn scan_single(
    reduced: &Reduced,
    pw: &Powers,
    cfg: &RefuteConfig,
    evaluations: &mut usize,
    patterns: &mut Vec<Pattern>,
) -> Result<bool, CertificateError> {
    let blocks = reduced.block_ranges();
    let max_attacked = cfg.max_attacked.min((1 << POWERS) - 1);
    let (ms, ma) = (&pw.normal, &pw.attacked);
    for a in attacked_lengths(max_attacked) {
        let attacked = power(ma, a);
        // A quick look first: when none of n = 1, a/8, a and the previous length's normal part
        // diverges, this a is skipped (the radius is not monotone in n: one normal map right
        // after the attack can damp what a few hundred let grow again, so one n alone would
        // not do). `|M|_F <= 1` bounds the radius without an eigenvalue solve.
        let hint = patterns.last().map_or(0, |p| p.windows[0][0]);
        let mut any = false;
        for n in [hint, a / 8, a, 1] {
            if n == 0 || n >= 1 << POWERS {
                continue;
            }
            if *evaluations >= cfg.max_evaluations {
                return Ok(false);
            }
            *evaluations += 1;
            let m = &attacked * power(ms, n);
            if m.norm() > 1.0 && spectral_radius(&m, &blocks)? > 1.0 + RHO_MARGIN {
                any = true;
                break;
            }
        }
        if !any {
            continue;
        }
        // Bit by bit from the top: the largest n whose period map's radius exceeds 1 (at least
        // one normal map: a pattern without one has no onsets).
        let mut normal = 0;
        let mut normal_map = DMatrix::identity(reduced.dim(), reduced.dim());
        for j in (0..POWERS).rev() {
            if *evaluations >= cfg.max_evaluations {
                return Ok(false);
            }
            let candidate = &ms[j] * &normal_map;
            *evaluations += 1;
            let m = &attacked * &candidate;
            if m.norm() > 1.0 && spectral_radius(&m, &blocks)? > 1.0 + RHO_MARGIN {
                normal += 1 << j;
                normal_map = candidate;
            }
        }
        if normal == 0 {
            continue;
        }
        // The scan's radius is a hint; the pattern counts only once checked on its own.
        // When the check fails, a shorter normal part (more attack) is tried, a few times.
        for back in [0, 1, 2, 4, 8, 16] {
            if back >= normal {
                break;
            }
            let n = normal - back;
            let m = &attacked * power(ms, n);
            *evaluations += 1;
            if let Some(rho) = diverges(&m, reduced)? {
                patterns.push(Pattern {
                    windows: vec![[n, a]],
                    rho,
                });
                break;
            }
        }
    }
    Ok(true)
}

/// `total` split into `parts` positive parts at random (`total >= parts`).
fn split(rng: &mut SplitMix64, total: usize, parts: usize) -> Vec<usize> {
    let mut cuts: Vec<usize> = (1..parts)
        .map(|_| 1 + (rng.next_unit() * (total - 1) as f64) as usize)
        .collect();
    cuts.sort_unstable();
    cuts.dedup();
    let mut out = Vec::with_capacity(parts);
    let mut last = 0;
    for c in cuts.into_iter().chain(std::iter::once(total)) {
        if c > last {
            out.push(c - last);
            last = c;
        }
    }
    out
}

/// The multi-window search: seeded random patterns of 2 or 3 windows (a long attack cut by a
/// few deliveries is what hurts `hold`: a fresh packet in the middle of the attack), each at a
/// frequency of `frequencies` with a period of 1 to 3 times its shortest and a fraction below
/// the smallest found there so far, then each F's best moved coordinate by coordinate while
/// it still diverges at a smaller fraction. Its budget is `cfg.multi_evaluations` scaled by
/// `(36 / n)^3` for a reduced state of n > 36 (the cost of one period map).
fn search_multi(
    reduced: &Reduced,
    pw: &Powers,
    frequencies: &[f64],
    cfg: &RefuteConfig,
    patterns: &mut Vec<Pattern>,
) -> Result<usize, CertificateError> {
    let t = reduced.control_dt;
    let blocks = reduced.block_ranges();
    let n = reduced.dim() as f64;
    let budget = (cfg.multi_evaluations as f64 * (36.0 / n).powi(3).min(1.0)) as usize;
    let mut rng = SplitMix64::new(cfg.seed);
    let mut evaluations = 0;
    let best_at = |patterns: &[Pattern], f: f64| -> f64 {
        patterns
            .iter()
            .filter(|p| p.within(f, t))
            .map(|p| p.fraction())
            .fold(1.0, f64::min)
    };
    let diverging = |windows: Vec<[usize; 2]>,
                     evaluations: &mut usize|
     -> Result<Option<Pattern>, CertificateError> {
        *evaluations += 1;
        let m = pw.period_map(&windows);
        if !(m.norm() > 1.0 && spectral_radius(&m, &blocks)? > 1.0 + RHO_MARGIN) {
            return Ok(None);
        }
        *evaluations += 1;
        Ok(diverges(&m, reduced)?.map(|rho| Pattern { windows, rho }))
    };
    let freqs: Vec<f64> = frequencies.iter().copied().filter(|f| *f > 0.0).collect();
    if freqs.is_empty() {
        return Ok(0);
    }
    let random_budget = budget * 3 / 4;
    while evaluations < random_budget {
        let f = freqs[(rng.next_unit() * freqs.len() as f64) as usize % freqs.len()];
        let count = 2 + (rng.next_unit() * 2.0) as usize;
        let min_period = (count as f64 / (f * t) - 1e-9).ceil();
        let period = (min_period * (1.0 + 2.0 * rng.next_unit())) as usize;
        let target = rng.next_unit() * best_at(patterns, f);
        let attacked = (target * period as f64) as usize + count;
        if period < attacked + count || period >= 1 << POWERS {
            evaluations += 1;
            continue;
        }
        let (a, b) = (
            split(&mut rng, attacked, count),
            split(&mut rng, period - attacked, count),
        );
        if a.len() != count || b.len() != count {
            evaluations += 1;
            continue;
        }
        let windows: Vec<[usize; 2]> = b.into_iter().zip(a).map(|(n, a)| [n, a]).collect();
        if let Some(p) = diverging(windows, &mut evaluations)? {
            if p.fraction() < best_at(patterns, f) {
                patterns.push(p);
            }
        }
    }
    // Local moves on each frequency's best multi-window pattern.
    let mut bests: Vec<Pattern> = Vec::new();
    for &f in &freqs {
        if let Some(p) = patterns
            .iter()
            .filter(|p| p.windows.len() > 1 && p.within(f, t))
            .min_by(|x, y| x.fraction().total_cmp(&y.fraction()))
        {
            if !bests.contains(p) {
                bests.push(p.clone());
            }
        }
    }
    for start in bests {
        let f = start.frequency(t);
        let mut here = start;
        let mut step = 0.1;
        while step >= 0.01 && evaluations < budget {
            let mut moved = false;
            for i in 0..here.windows.len() * 2 {
                for sign in [-1.0, 1.0] {
                    if evaluations >= budget {
                        break;
                    }
                    let mut w = here.windows.clone();
                    let v = &mut w[i / 2][i % 2];
                    let d = ((*v as f64 * step).round() as usize).max(1);
                    *v = if sign < 0.0 {
                        v.saturating_sub(d)
                    } else {
                        *v + d
                    };
                    if *v == 0 {
                        continue;
                    }
                    let candidate = Pattern {
                        windows: w.clone(),
                        rho: 0.0,
                    };
                    if !candidate.within(f, t) || candidate.fraction() >= here.fraction() {
                        continue;
                    }
                    if let Some(p) = diverging(w, &mut evaluations)? {
                        patterns.push(p.clone());
                        here = p;
                        moved = true;
                    }
                }
            }
            if !moved {
                step /= 2.0;
            }
        }
    }
    Ok(evaluations)
}

/// The scan (module docs) at the frequencies `frequencies` (1/s).
pub fn refute(
    reduced: &Reduced,
    frequencies: &[f64],
    cfg: &RefuteConfig,
) -> Result<Refutation, CertificateError> {
    let start = Instant::now();
    let t = reduced.control_dt;
    let pw = Powers {
        normal: powers_of_two(&reduced.normal, POWERS),
        attacked: powers_of_two(&reduced.attacked, POWERS),
    };
    let mut evaluations = 0;
    let mut patterns: Vec<Pattern> = Vec::new();
    let finished = scan_single(reduced, &pw, cfg, &mut evaluations, &mut patterns)?;
    evaluations += search_multi(reduced, &pw, frequencies, cfg, &mut patterns)?;
    let not_tolerated = frequencies
        .iter()
        .filter_map(|&freq| {
            patterns
                .iter()
                .filter(|p| p.within(freq, t))
                .min_by(|x, y| {
                    x.fraction()
                        .total_cmp(&y.fraction())
                        .then(x.grid_fraction().total_cmp(&y.grid_fraction()))
                })
                .map(|p| NotTolerated {
                    frequency: freq,
                    fraction: p.fraction(),
                    grid_fraction: p.grid_fraction(),
                    period: p.period(),
                    attacked: p.attacked(),
                    windows: p.windows.clone(),
                    rho: p.rho,
                    eta: p.windows.len() as f64,
                    t0: p.attacked() as f64 * t,
                })
        })
        .collect();
    Ok(Refutation {
        not_tolerated,
        patterns,
        evaluations,
        budget_exhausted: !finished,
        refute_ms: start.elapsed().as_secs_f64() * 1e3,
    })
}
