//! Clock-dependent certificates: one quadratic form per mode and per number of maps since the
//! mode began (docs/certificates.md, "Clock-dependent certificates").
//!
//! `V(k) = z(k)' P_m(tau) z(k)` with m the mode of map k and tau the number of maps of mode m
//! before it in the current run of that mode, clipped at `L`: `S_0 .. S_L` for the normal mode,
//! `A_0 .. A_L` for the attacked one. With `cs = exp(-gs T)`, `ca = exp(ga T)`:
//!
//! * flow: `Ms' S_(min(tau + 1, L)) Ms <= cs S_tau`, `Ma' A_(min(tau + 1, L)) Ma <= ca A_tau`;
//! * switches (through the map that ends the run): `Ms' A_0 Ms <= cs mu S_tau` and
//!   `Ma' S_0 Ma <= ca mu A_tau` for every tau.
//!
//! So every normal map multiplies V by at most cs, every attacked one by at most ca, and each
//! window (two switches) by at most `mu^2` more: the classical bound of the switched
//! certificate, with the same `f_max(F)`. One mu for both switches loses nothing (scaling every
//! `A_tau` by a factor moves it from one switch to the other). With `L = 0` it is already weaker
//! than the classical `Ps <= mu Pa` (which implies `Ms' Pa Ms <= cs mu Ps`).

use std::ops::Range;

use nalgebra::{Cholesky, DMatrix, SymmetricEigen};
use serde::{Deserialize, Serialize};

use super::cascade::{distinct_block_pairs, smallest_shift, FailFirst, MAX_SHIFT};
use super::config::CertificateConfig;
use super::error::CertificateError;
use super::joint::{decay, trace};
use super::modal::Modal;
pub use super::types::ClockP;
use super::types::{Certificate, Rates, SearchReport};
use super::verify::Verification;
use super::verify::{generalized_max, ratio_allowance};
use super::window::NORMAL_ROOMS;
use crate::analysis::modes::Reduced;
use crate::linalg::{block_diagonal, similarity, sym, upper_block_residual};
use crate::lmi::{LmiError, MatExpr, Problem, SolveOptions, SymVar};

/// The forms of a clock certificate as `certificate.json` writes them (rows of each matrix):
/// `S[tau]`, `A[tau]` for `tau = 0 ..= L`, in the member's coordinates.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClockRecord {
    /// L.
    pub length: usize,
    /// `S_0 .. S_L` (normal mode).
    #[serde(rename = "S")]
    pub normal: Vec<Vec<Vec<f64>>>,
    /// `A_0 .. A_L` (attacked mode).
    #[serde(rename = "A")]
    pub attacked: Vec<Vec<Vec<f64>>>,
}

impl ClockRecord {
    /// The record of `p`.
    pub fn of(p: &ClockP) -> Self {
        let rows = |m: &DMatrix<f64>| -> Vec<Vec<f64>> {
            (0..m.nrows())
                .map(|i| m.row(i).iter().copied().collect())
                .collect()
        };
        ClockRecord {
            length: p.length(),
            normal: p.normal.iter().map(rows).collect(),
            attacked: p.attacked.iter().map(rows).collect(),
        }
    }

    /// The forms as matrices of size `n`; an error when the record is not L + 1 square
    /// matrices of that size per mode.
    pub fn forms(&self, n: usize) -> Result<ClockP, String> {
        let of = |list: &[Vec<Vec<f64>>]| -> Result<Vec<DMatrix<f64>>, String> {
            if list.len() != self.length + 1 {
                return Err(format!(
                    "clock: {} forms for L = {}",
                    list.len(),
                    self.length
                ));
            }
            list.iter()
                .map(|m| {
                    if m.len() != n || m.iter().any(|r| r.len() != n) {
                        return Err(format!("clock: a form is not {n} x {n}"));
                    }
                    Ok(DMatrix::from_fn(n, n, |i, j| m[i][j]))
                })
                .collect()
        };
        Ok(ClockP {
            normal: of(&self.normal)?,
            attacked: of(&self.attacked)?,
        })
    }
}

/// The form of V at clock `tau` in `mode` (`tau` clipped at L).
pub fn form(p: &ClockP, mode: crate::analysis::modes::Mode, tau: usize) -> &DMatrix<f64> {
    let forms = if mode == crate::analysis::modes::Mode::Normal {
        &p.normal
    } else {
        &p.attacked
    };
    &forms[tau.min(forms.len() - 1)]
}

/// One inequality `X' Q X <= c R` of a clock certificate, by its parts.
struct Condition<'a> {
    x: &'a DMatrix<f64>,
    q: &'a DMatrix<f64>,
    r: &'a DMatrix<f64>,
    c: f64,
    what: String,
}

/// Every inequality of the certificate at (cs, ca, mu), in one list (the LMI and the check
/// read the same one).
fn conditions<'a, P>(
    (ms, ma): (&'a DMatrix<f64>, &'a DMatrix<f64>),
    s: &'a [P],
    a: &'a [P],
    (cs, ca, mu): (f64, f64, f64),
) -> Vec<(&'a DMatrix<f64>, &'a P, &'a P, f64, String)> {
    let l = s.len() - 1;
    let mut out = Vec::with_capacity(4 * (l + 1));
    for tau in 0..=l {
        let next = (tau + 1).min(l);
        out.push((ms, &s[next], &s[tau], cs, format!("normal flow at {tau}")));
        out.push((ma, &a[next], &a[tau], ca, format!("attacked flow at {tau}")));
        out.push((
            ms,
            &a[0],
            &s[tau],
            cs * mu,
            format!("switch to attacked at {tau}"),
        ));
        out.push((
            ma,
            &s[0],
            &a[tau],
            ca * mu,
            format!("switch to normal at {tau}"),
        ));
    }
    out
}

/// The clock LMI of one mode pair (one vehicle's diagonal blocks, or a whole small system).
pub struct ClockLmi {
    control_dt: f64,
    normal: DMatrix<f64>,
    attacked: DMatrix<f64>,
    length: usize,
    options: SolveOptions,
    max_condition: f64,
    rate_slack: f64,
    mu_slack: f64,
}

impl ClockLmi {
    /// The LMI of `(normal, attacked)` with clock length `length` (L) and the search's
    /// normalisation and slacks.
    pub fn for_pair(
        control_dt: f64,
        normal: DMatrix<f64>,
        attacked: DMatrix<f64>,
        length: usize,
        cfg: &CertificateConfig,
    ) -> Self {
        Self {
            control_dt,
            normal,
            attacked,
            length,
            options: cfg.lmi_options(),
            max_condition: cfg.max_condition,
            rate_slack: cfg.rate_slack,
            mu_slack: cfg.mu_slack,
        }
    }

    /// One solve at (gs, ga, mu), posed tighter by the slacks; the forms it returns are not
    /// verified yet ([`verify_clock`] does that).
    pub fn solve(&self, gamma_s: f64, gamma_a: f64, mu: f64) -> Result<ClockP, CertificateError> {
        let t = self.control_dt;
        let n = self.normal.nrows();
        let mut p = Problem::with_options(self.options);
        let s: Vec<SymVar> = (0..=self.length).map(|_| p.symmetric(n)).collect();
        let a: Vec<SymVar> = (0..=self.length).map(|_| p.symmetric(n)).collect();
        let se: Vec<MatExpr> = s.iter().map(|v| v.expr()).collect();
        let ae: Vec<MatExpr> = a.iter().map(|v| v.expr()).collect();
        let mut objective = crate::lmi::LinExpr::default();
        for e in se.iter().chain(&ae) {
            p.psd(e, 1.0)?;
            p.scalar_leq(trace(e), self.max_condition)?;
            objective = objective.plus(&trace(e));
        }
        let cs = (-(gamma_s + self.rate_slack) * t).exp();
        let ca = ((gamma_a - self.rate_slack) * t).exp();
        let posed_mu = mu * (1.0 - self.mu_slack);
        for (x, q, r, c, _) in
            conditions((&self.normal, &self.attacked), &se, &ae, (cs, ca, posed_mu))
        {
            // X' Q X - c R <= 0.
            let lhs = decay(x, q, 0.0)?.sub(&r.scale(c))?;
            p.nsd(&lhs, 0.0)?;
        }
        p.minimize(objective)?;
        let sol = p.solve()?;
        let eval = |v: &SymVar| -> Result<DMatrix<f64>, LmiError> { Ok(sym(&sol.sym(v)?)) };
        let normal = s.iter().map(eval).collect::<Result<Vec<_>, _>>()?;
        let attacked = a.iter().map(eval).collect::<Result<Vec<_>, _>>()?;
        Ok(ClockP { normal, attacked })
    }
}

/// The best rates the forms themselves verify, and the check's smallest room: gs and ga from
/// the largest flow ratios of each mode, mu from the largest switch ratios over the flow
/// factors, each with its round-off allowance and a relative room (the smallest of the window certificates' `NORMAL_ROOMS`
/// at which [`verify_clock`] passes). The solver poses its rates with slack but may return a
/// point short of them (`AlmostSolved`), and one that beats them: either way the certificate
/// is what its own numbers give.
pub fn tight_rates(
    (ms, ma): (&DMatrix<f64>, &DMatrix<f64>),
    p: &ClockP,
    t: f64,
) -> Result<((f64, f64, f64), f64), CertificateError> {
    let allowance = allowance((ms, ma), p)?;
    // Ratios at c = 1 (unit factors): the flow ratios are the factors needed.
    let ratios: Vec<(usize, f64)> = conditions((ms, ma), &p.normal, &p.attacked, (1.0, 1.0, 1.0))
        .iter()
        .enumerate()
        .map(|(i, (x, q, r, _, what))| {
            let lr = Cholesky::new(sym(r)).ok_or_else(|| {
                CertificateError::NotVerified(format!("{what}: form not positive definite"))
            })?;
            Ok((i % 4, generalized_max(&lr, &(x.transpose() * *q * *x))?))
        })
        .collect::<Result<_, CertificateError>>()?;
    let worst = |kind: usize| {
        ratios
            .iter()
            .filter(|(k, _)| *k == kind)
            .fold(0.0f64, |m, (_, r)| m.max(*r))
    };
    let mut last = None;
    for room in NORMAL_ROOMS {
        let up = (1.0 + allowance) * (1.0 + room);
        let (cs, ca) = (worst(0) * up, worst(1) * up);
        let mu = (worst(2) * up * up / cs)
            .max(worst(3) * up * up / ca)
            .max(1.0);
        let rates = (-cs.ln() / t, ca.ln() / t, mu);
        match verify_clock((ms, ma), p, rates, t) {
            Ok(r) => return Ok((rates, r)),
            Err(e) => last = Some(e),
        }
    }
    Err(last.unwrap_or_else(|| CertificateError::NotVerified("no room tried".into())))
}

/// The relative round-off allowance of the generalised eigenvalues: ~ n eps cond |M|^2, with
/// room (`verify::ratio_allowance`); an error when a form is not positive definite.
fn allowance(
    (ms, ma): (&DMatrix<f64>, &DMatrix<f64>),
    p: &ClockP,
) -> Result<f64, CertificateError> {
    let n = ms.nrows();
    if p.normal.is_empty() || p.normal.len() != p.attacked.len() {
        return Err(CertificateError::NotVerified(
            "clock forms: both modes need L + 1 forms".into(),
        ));
    }
    let mut cond = 1.0f64;
    for m in p.normal.iter().chain(&p.attacked) {
        if m.nrows() != n || m.ncols() != n {
            return Err(CertificateError::NotVerified(
                "clock form of the wrong size".into(),
            ));
        }
        let (lo, hi) = eig_range(m);
        if lo.is_nan() || lo <= 0.0 {
            return Err(CertificateError::NotVerified(format!(
                "clock form not positive definite ({lo:e})"
            )));
        }
        cond = cond.max(hi / lo);
    }
    Ok(ratio_allowance(cond, ms, ma))
}

/// Smallest and largest eigenvalue of a symmetric matrix.
fn eig_range(m: &DMatrix<f64>) -> (f64, f64) {
    let e = SymmetricEigen::new(sym(m)).eigenvalues;
    (e.min(), e.max())
}

/// Re-checks a clock certificate from its own numbers: every form positive definite, and every
/// flow and switch inequality at (gs, ga, mu) by the generalised eigenvalue (with a round-off
/// allowance that grows with the condition numbers) and by a Cholesky factor of its gap.
/// Returns the smallest relative room `1 - ratio / c` over the inequalities.
pub fn verify_clock(
    (ms, ma): (&DMatrix<f64>, &DMatrix<f64>),
    p: &ClockP,
    (gamma_s, gamma_a, mu): (f64, f64, f64),
    t: f64,
) -> Result<f64, CertificateError> {
    if !(mu >= 1.0 && gamma_s.is_finite() && gamma_a.is_finite()) {
        return Err(CertificateError::NotVerified(format!(
            "rates gs {gamma_s}, ga {gamma_a}, mu {mu}"
        )));
    }
    let allowance = allowance((ms, ma), p)?;
    let cs = (-gamma_s * t).exp();
    let ca = (gamma_a * t).exp();
    let mut room = f64::INFINITY;
    for (x, q, r, c, what) in conditions((ms, ma), &p.normal, &p.attacked, (cs, ca, mu)) {
        let cond = Condition { x, q, r, c, what };
        room = room.min(check(&cond, allowance)?);
    }
    Ok(room)
}

/// `X' Q X <= c R` on the numbers: the generalised eigenvalue plus allowance (relative) at
/// most c, and `c R - X' Q X` with a Cholesky factor; the relative room `1 - ratio / c`.
fn check(k: &Condition<'_>, allowance: f64) -> Result<f64, CertificateError> {
    let lr = Cholesky::new(sym(k.r)).ok_or_else(|| {
        CertificateError::NotVerified(format!("{}: form not positive definite", k.what))
    })?;
    let q = k.x.transpose() * k.q * k.x;
    let ratio = generalized_max(&lr, &q)?;
    if ratio.is_nan() || ratio * (1.0 + allowance) > k.c {
        return Err(CertificateError::NotVerified(format!(
            "{}: ratio {ratio:.12} (allowance {allowance:e}) > {:.12}",
            k.what, k.c
        )));
    }
    Cholesky::new(sym(&(k.r * k.c - &q))).ok_or_else(|| {
        CertificateError::NotVerified(format!("{}: gap not positive definite", k.what))
    })?;
    Ok(1.0 - ratio / k.c)
}

/// A verified clock certificate of a whole reduced system.
#[derive(Debug, Clone, PartialEq)]
pub struct ClockCertificate {
    /// The forms, in the coordinates of `coordinate_scale_log2`.
    pub forms: ClockP,
    /// Rates (gs, ga in 1/s; mu; Delta* = T): the region is the classical one of these.
    pub rates: Rates,
    /// Coordinates of the forms: `w = D^-1 z`, `D = diag(2^e)` (as
    /// [`super::types::Certificate`]).
    pub coordinate_scale_log2: Vec<i32>,
    /// Smallest relative room `1 - ratio / c` over the inequalities.
    pub room: f64,
}

impl ClockCertificate {
    /// `f_max(F)` of its rates.
    pub fn f_max(&self, frequency: f64) -> f64 {
        self.rates.f_max(frequency)
    }
}

/// Re-checks a clock certificate on the reduced modes (in the reduced coordinates): the
/// modes are moved to its coordinates by the exact similarity, then [`verify_clock`] at its
/// rates. Returns the smallest room.
pub fn verify_clock_certificate(
    (normal, attacked): (&DMatrix<f64>, &DMatrix<f64>),
    c: &ClockCertificate,
    t: f64,
) -> Result<f64, CertificateError> {
    let e = &c.coordinate_scale_log2;
    if !e.is_empty() && e.len() != normal.nrows() {
        return Err(CertificateError::NotVerified(
            "clock certificate: coordinate scale of the wrong size".into(),
        ));
    }
    let (ms, ma) = if e.is_empty() {
        (normal.clone(), attacked.clone())
    } else {
        (similarity(normal, e), similarity(attacked, e))
    };
    if (c.rates.delta_star - t).abs() > 0.0 {
        return Err(CertificateError::NotVerified(format!(
            "clock certificate: Delta* {} is not T = {t}",
            c.rates.delta_star
        )));
    }
    verify_clock(
        (&ms, &ma),
        &c.forms,
        (c.rates.gamma_s, c.rates.gamma_a, c.rates.mu),
        t,
    )
}

/// Clock certificates of a block lower-triangular reduced system by the cascade of
/// [`super::cascade`]: one clock LMI per vehicle on its diagonal blocks (identical blocks
/// solved once), posed `margin` tighter, then power-of-two weights vehicle by vehicle, the
/// smallest under which the leading subsystem verifies at the asked rates; the whole is
/// verified and its rates read off its own numbers ([`tight_rates`]).
pub struct ClockCascade {
    control_dt: f64,
    normal: DMatrix<f64>,
    attacked: DMatrix<f64>,
    ranges: Vec<Range<usize>>,
    /// Distinct diagonal block pairs, and for each vehicle the index of its pair.
    vehicles: Vec<ClockLmi>,
    which: Vec<usize>,
    margin: f64,
    /// Which distinct block's LMI is tried first (they run on the available cores).
    first_try: FailFirst,
    /// Modal coordinates `y = O z` when the cascade runs on a modal pair ([`Self::modal`]),
    /// with the reduced pair the forms are mapped back to and verified on.
    back: Option<(DMatrix<f64>, DMatrix<f64>, DMatrix<f64>)>,
}

impl ClockCascade {
    /// The cascade for `reduced` with clock length `length`; None when the system is not
    /// per-vehicle block lower triangular or a block exceeds [`MAX_CLOCK_BLOCK`] states.
    pub fn new(reduced: &Reduced, length: usize, cfg: &CertificateConfig) -> Option<Self> {
        let ranges = reduced.block_ranges();
        if !reduced.per_vehicle
            || ranges.iter().any(|r| r.len() > MAX_CLOCK_BLOCK)
            || upper_block_residual(&reduced.normal, &ranges) != 0.0
            || upper_block_residual(&reduced.attacked, &ranges) != 0.0
        {
            return None;
        }
        let (pairs, which) = distinct_block_pairs(reduced, &ranges);
        let vehicles = pairs
            .into_iter()
            .map(|(ms, ma)| ClockLmi::for_pair(reduced.control_dt, ms, ma, length, cfg))
            .collect();
        Some(Self {
            control_dt: reduced.control_dt,
            normal: reduced.normal.clone(),
            attacked: reduced.attacked.clone(),
            ranges,
            vehicles,
            which,
            margin: cfg.cascade_margin,
            first_try: FailFirst::default(),
            back: None,
        })
    }

    /// The cascade on the modal pair of a symmetric topology ([`super::modal`]): its forms are
    /// proposed there and mapped back, `P = O' D^-1 Q D^-1 O`, then verified (and their rates
    /// read) on the reduced pair itself; None when the pair does not split.
    pub fn modal(reduced: &Reduced, length: usize, cfg: &CertificateConfig) -> Option<Self> {
        let modal = Modal::new(reduced, cfg)?;
        let mut c = Self::new(modal.modal_pair(), length, cfg)?;
        c.back = Some((
            modal.coords().clone(),
            reduced.normal.clone(),
            reduced.attacked.clone(),
        ));
        Some(c)
    }

    /// One cascade solve at (gs, ga, mu): verified as a whole, with the rates its numbers give
    /// (at least the asked ones).
    pub fn solve(
        &self,
        gamma_s: f64,
        gamma_a: f64,
        mu: f64,
    ) -> Result<ClockCertificate, CertificateError> {
        let t = self.control_dt;
        let posed = (
            gamma_s + self.margin,
            gamma_a - self.margin,
            mu * (-self.margin * t).exp(),
        );
        let distinct = self
            .first_try
            .run(&self.vehicles, |lmi| lmi.solve(posed.0, posed.1, posed.2))?;
        let n = self.normal.nrows();
        let length = distinct[0].length();
        let stack = |pick: &dyn Fn(&ClockP) -> &Vec<DMatrix<f64>>| -> Vec<DMatrix<f64>> {
            (0..=length)
                .map(|tau| {
                    let blocks: Vec<DMatrix<f64>> = self
                        .which
                        .iter()
                        .map(|&i| normalised_block(&pick(&distinct[i])[tau], &distinct[i]))
                        .collect();
                    block_diagonal(&blocks, n)
                })
                .collect()
        };
        let forms = ClockP {
            normal: stack(&|p| &p.normal),
            attacked: stack(&|p| &p.attacked),
        };
        let e = self.weights(&forms, (gamma_s, gamma_a, mu))?;
        let (forms, e, (ms, ma)) = match &self.back {
            None => {
                let modes = (similarity(&self.normal, &e), similarity(&self.attacked, &e));
                (forms, e, modes)
            }
            Some((o, normal, attacked)) => {
                // V = w' Q w with w = D^-1 y, y = O z.
                let back = |q: &DMatrix<f64>| {
                    let unscaled = DMatrix::from_fn(q.nrows(), q.ncols(), |i, j| {
                        q[(i, j)] * 2f64.powi(-e[i] - e[j])
                    });
                    sym(&(o.transpose() * unscaled * o))
                };
                let forms = ClockP {
                    normal: forms.normal.iter().map(back).collect(),
                    attacked: forms.attacked.iter().map(back).collect(),
                };
                (forms, Vec::new(), (normal.clone(), attacked.clone()))
            }
        };
        let (rates, room) = tight_rates((&ms, &ma), &forms, t)?;
        Ok(ClockCertificate {
            forms,
            rates: Rates {
                gamma_s: rates.0,
                gamma_a: rates.1,
                mu: rates.2,
                delta_star: t,
            },
            coordinate_scale_log2: e,
            room,
        })
    }

    /// The certificate at the smallest ga in `[lo, hi]` that solves at (gs, mu), bisected in
    /// `steps` solves after one at `hi` (None when that fails), and the solves run. Solves that
    /// fail count as infeasible (a numerical failure only narrows what is found).
    pub fn smallest_ga(
        &self,
        gamma_s: f64,
        mu: f64,
        (lo, hi): (f64, f64),
        steps: usize,
    ) -> (Option<ClockCertificate>, usize) {
        let Ok(mut best) = self.solve(gamma_s, hi, mu) else {
            return (None, 1);
        };
        let (mut lo, mut hi) = (lo, hi);
        for _ in 0..steps {
            let mid = 0.5 * (lo + hi);
            match self.solve(gamma_s, mid, mu) {
                Ok(c) => {
                    hi = mid;
                    best = c;
                }
                Err(_) => lo = mid,
            }
        }
        (Some(best), 1 + steps)
    }

    /// The power-of-two weights, vehicle by vehicle: the smallest under which the leading
    /// subsystem verifies at `rates`.
    fn weights(
        &self,
        forms: &ClockP,
        rates: (f64, f64, f64),
    ) -> Result<Vec<i32>, CertificateError> {
        let t = self.control_dt;
        let mut e = vec![0i32; self.normal.nrows()];
        let mut base = 0i32;
        for (v, r) in self.ranges.iter().enumerate().skip(1) {
            let lead = r.end;
            let sub = |m: &DMatrix<f64>| m.view((0, 0), (lead, lead)).into_owned();
            let lead_forms = ClockP {
                normal: forms.normal.iter().map(sub).collect(),
                attacked: forms.attacked.iter().map(sub).collect(),
            };
            let mut holds = |k: i32| -> bool {
                e[r.clone()].fill(base + k);
                let ms = similarity(&sub(&self.normal), &e[..lead]);
                let ma = similarity(&sub(&self.attacked), &e[..lead]);
                verify_clock((&ms, &ma), &lead_forms, rates, t).is_ok()
            };
            let k = smallest_shift(&mut holds).ok_or_else(|| {
                    CertificateError::NotVerified(format!(
                        "clock cascade: the couplings into vehicle block {v} are not absorbed by weights up to 2^{MAX_SHIFT}"
                    ))
                })?;
            e[r.clone()].fill(base + k);
            base += k;
        }
        Ok(e)
    }
}

/// A vehicle's form scaled so that the smallest eigenvalue over all its forms is 1 (the
/// blocks of different vehicles then have comparable scales; a common factor per vehicle
/// changes none of its inequalities).
fn normalised_block(m: &DMatrix<f64>, all: &ClockP) -> DMatrix<f64> {
    let low = all
        .normal
        .iter()
        .chain(&all.attacked)
        .map(|p| eig_range(p).0)
        .fold(f64::INFINITY, f64::min);
    if low.is_finite() && low > 0.0 {
        m / low
    } else {
        m.clone()
    }
}

/// Largest diagonal block (states) a clock LMI is posed on: 2 (L + 1) forms of that size and
/// 4 (L + 1) cones per solve; the per-vehicle blocks of the presets have 6 to 12 states, one
/// dense block of 50 and more would take minutes per solve.
pub const MAX_CLOCK_BLOCK: usize = 16;

/// Clock length (maps) of the clock certificates the search adds.
pub const CLOCK_LENGTH: usize = 16;

/// Bisection steps on ga per frequency (after one solve at the ga that would just widen the
/// union there).
const CLOCK_BISECTIONS: usize = 6;

/// Fraction of the normal rate supremum the clock certificates are posed at (the cascade's
/// margin comes on top).
const CLOCK_GS_FRACTION: f64 = 0.93;

/// Share of gs the switches may cost at the frequency a certificate is sought for:
/// `2 ln mu F = CLOCK_SWITCH_SHARE gs`.
const CLOCK_SWITCH_SHARE: f64 = 0.1;

impl ClockCertificate {
    /// As a member of the search's certificates: `ps`, `pa` the last forms (`S_L`, `A_L`), the
    /// forms in `clock`, and in `verification` the worst ratios over the clock (normal flow,
    /// attacked flow, switches over their flow factor), condition numbers over every form and
    /// the smallest gap eigenvalues of the last forms.
    /// `normal`, `attacked`: the reduced modes (in the reduced coordinates).
    pub fn into_certificate(
        self,
        strategy: crate::core::Strategy,
        (normal, attacked): (&DMatrix<f64>, &DMatrix<f64>),
        t: f64,
    ) -> Result<Certificate, CertificateError> {
        let e = &self.coordinate_scale_log2;
        let (ms, ma) = if e.is_empty() {
            (normal.clone(), attacked.clone())
        } else {
            (similarity(normal, e), similarity(attacked, e))
        };
        let (ms, ma) = (&ms, &ma);
        let p = &self.forms;
        let allowance = allowance((ms, ma), p)?;
        let (cs, ca) = (
            (-self.rates.gamma_s * t).exp(),
            (self.rates.gamma_a * t).exp(),
        );
        let mut worst = [0.0f64; 4];
        for (i, (x, q, r, _, what)) in conditions((ms, ma), &p.normal, &p.attacked, (1.0, 1.0, 1.0))
            .into_iter()
            .enumerate()
        {
            let lr = Cholesky::new(sym(r)).ok_or_else(|| {
                CertificateError::NotVerified(format!("{what}: form not positive definite"))
            })?;
            worst[i % 4] = worst[i % 4].max(generalized_max(&lr, &(x.transpose() * q * x))?);
        }
        let cond = |forms: &[DMatrix<f64>]| {
            forms.iter().fold(1.0f64, |m, f| {
                let (lo, hi) = eig_range(f);
                m.max(hi / lo)
            })
        };
        let l = p.length();
        let (sl, al) = (p.normal[l].clone(), p.attacked[l].clone());
        let verification = Verification {
            normal_ratio: worst[0],
            attacked_ratio: worst[1],
            mu_needed: (worst[2] / cs).max(worst[3] / ca),
            allowance,
            cond_ps: cond(&p.normal),
            cond_pa: cond(&p.attacked),
            normal_gap_min_eig: eig_range(&(&sl * cs - ms.transpose() * &sl * ms)).0,
            attacked_gap_min_eig: eig_range(&(&al * ca - ma.transpose() * &al * ma)).0,
        };
        Ok(Certificate {
            strategy,
            control_dt: t,
            gamma_s: self.rates.gamma_s,
            gamma_a: self.rates.gamma_a,
            mu: self.rates.mu,
            delta_star: self.rates.delta_star,
            single_p: false,
            ps: sl,
            pa: al,
            verification,
            solve_ms: 0.0,
            coordinate_scale_log2: self.coordinate_scale_log2,
            window: None,
            clock: Some(self.forms),
        })
    }
}

/// Adds clock certificates to the union (docs/certificates.md, "Clock-dependent
/// certificates"): at each refinement frequency F where the union admits some fraction but not
/// every one, one point `gs = CLOCK_GS_FRACTION gs_sup`, `2 ln mu F = CLOCK_SWITCH_SHARE gs`,
/// ga bisected from the largest value that would still widen f_max(F). Per-vehicle cascades
/// (`plf` and other predecessor topologies) and the modal split (`bd`) only; a point that
/// does not verify adds nothing.
pub fn add_clock(report: &mut SearchReport, reduced: &Reduced, cfg: &CertificateConfig) {
    let t = reduced.control_dt;
    let cascade = ClockCascade::new(reduced, CLOCK_LENGTH, cfg)
        .or_else(|| ClockCascade::modal(reduced, CLOCK_LENGTH, cfg));
    let Some(cascade) = cascade else { return };
    let gs = CLOCK_GS_FRACTION * report.gamma_s_sup;
    for &frequency in &cfg.refine_frequencies {
        // Within the search's budget of solves, like every other stage.
        if report.budget_exhausted || report.solves + 1 + CLOCK_BISECTIONS > cfg.max_solves {
            return;
        }
        let now = report.union(&[frequency]).first().map_or(0.0, |p| p.f_max);
        if now >= 1.0 || now <= 0.0 {
            continue;
        }
        let mu = (CLOCK_SWITCH_SHARE * gs / (2.0 * frequency)).exp();
        // The largest ga that could still widen f_max(F) (as in the search's refinement): f_max
        // falls with ga, and f_max(F) >= now needs gs + ga <= (gs - 2 ln mu F) / (now + T F).
        let margin = gs - 2.0 * mu.ln() * frequency;
        if margin <= 0.0 {
            continue;
        }
        let hi = margin / (now + t * frequency) - gs;
        let lo = report.gamma_a_inf.max(-gs);
        if hi <= lo {
            continue;
        }
        let start = std::time::Instant::now();
        let (found, solves) = cascade.smallest_ga(gs, mu, (lo, hi), CLOCK_BISECTIONS);
        report.solves += solves;
        if let Some(c) = found {
            if c.f_max(frequency) > now {
                if let Ok(mut cert) =
                    c.into_certificate(reduced.strategy, (&reduced.normal, &reduced.attacked), t)
                {
                    cert.solve_ms = start.elapsed().as_secs_f64() * 1e3;
                    report.certificates.push(cert);
                }
            }
        }
    }
}
