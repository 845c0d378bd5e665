//! The peak bound over the DoS class of a point `(F, f, eta, T0)`, from a switched
//! certificate's V bound with an input-to-state term (docs/certificates.md): for strategies
//! whose attacked mode is unstable (`zero`), where no bound holds for every pattern.
//!
//! **V bound of the class.** In a certificate's norm `|z|_m = sqrt(z' P_m z)` (m the mode of
//! the next map), the input-free error dynamics from cut j to cut k >= j >= 2 obey the
//! horizon-free bound the campaigns check, `ln V(k) - ln V(j) <= -gs (t_k - t_j) + (gs + ga)
//! |attacked| + c n` with `c = 2 ln mu + |gs + ga| Delta*`, `|attacked|` the DoS measure over
//! the send times `[t_{j-1}, t_{k-1})` and n the windows meeting `[t_{j-1}, t_k)`. Inside the
//! class, `|attacked| <= T0 + f (k - j) T` and `n <= eta + 1 + F (k - j + 1) T` (the window
//! already under way at t_{j-1} is the 1), so `V(k) <= V(j) exp(K - sigma (k - j) T)` with
//! `K = (gs + ga)+ T0 + c (eta + 1 + F T)` and `sigma = gs - (gs + ga)+ f - c F`, positive
//! inside the certificate's region.
//!
//! **Input term.** The forced response from formation is `z(k) = Phi(k, 2) z(2) + sum_j
//! Phi(k, j + 1) E_{m(j)} a_j`; by the triangle inequality in the norm,
//! `|z(k)| <= e^(K/2) (r2 + beta / (1 - e^(-sigma T / 2)))`, with `r2` the largest norm of
//! z(2) and `beta` of one map's input `E_m a` over the vertices of `|a| <= accel_bound` (both
//! modes, both P's), and `|e_i| <= sqrt(max_m c_i' P_m^-1 c_i) |z|`. The free part decays as
//! `e^(K/2) sqrt(V0) e^(-sigma (t - 2T) / 2)`. Every certificate of the analysis is
//! re-verified on the leader-input model's own reduced matrices before it is used, and the
//! point (F, f) minimising the bound is searched on a fixed grid for the scenario's own
//! windows (eta and T0 the smallest that hold them at that F and f).

use nalgebra::{Cholesky, DMatrix, DVector};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use super::{FreeEnvelope, NoSafetyBound, SafetyBound, SafetyConfig};
use crate::analysis::certificate::error::CertificateError;
use crate::analysis::certificate::types::{Certificate, Rates};
use crate::analysis::certificate::verify::verify;
use crate::analysis::certificate::window::verify_window;
use crate::analysis::leader_input::{
    dynamics_fingerprint, extract_leader_input, initial_cut, TAPS,
};
use crate::analysis::modes::Mode;
use crate::core::{DosSchedule, Scenario};
use crate::linalg::similarity;

/// A point of the DoS class: every pattern with `n(s, t) <= eta + F (t - s)` onsets and
/// `|attacked in [s, t]| <= T0 + f (t - s)` for all s < t.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DosClassPoint {
    /// Onset frequency F (1/s).
    #[serde(rename = "F")]
    pub frequency: f64,
    /// Attacked fraction f.
    #[serde(rename = "f")]
    pub fraction: f64,
    /// Onset offset eta.
    pub eta: f64,
    /// Duration offset T0 (s).
    #[serde(rename = "T0")]
    pub t0: f64,
}

impl DosClassPoint {
    /// The smallest point at rates (F, f) that holds `schedule` over `[0, horizon)`.
    pub fn of_schedule(
        schedule: &DosSchedule,
        horizon: f64,
        frequency: f64,
        fraction: f64,
    ) -> Self {
        DosClassPoint {
            frequency,
            fraction,
            eta: schedule.onset_offset(horizon, frequency),
            t0: schedule.duration_offset(horizon, fraction),
        }
    }

    /// Whether `schedule` over `[0, horizon)` lies in this class.
    pub fn holds(&self, schedule: &DosSchedule, horizon: f64) -> bool {
        let p = Self::of_schedule(schedule, horizon, self.frequency, self.fraction);
        p.eta <= self.eta && p.t0 <= self.t0
    }

    /// `(K, sigma)` of the class V bound `V(k) <= V(j) exp(K - sigma (k - j) T)` (docs above).
    pub fn growth(&self, rates: &Rates, t: f64) -> (f64, f64) {
        let slope = (rates.gamma_s + rates.gamma_a).max(0.0);
        let c = rates.onset_cost();
        let k = slope * self.t0 + c * (self.eta + 1.0 + self.frequency * t);
        let sigma = rates.gamma_s - slope * self.fraction - c * self.frequency;
        (k, sigma)
    }
}

/// The DoS class a safety bound covers: every pattern, or the class of one point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SafetyClass {
    /// Every DoS pattern (written `"any"`).
    Any,
    /// The class of a point (written `{"F", "f", "eta", "T0"}`).
    Point(DosClassPoint),
}

impl Serialize for SafetyClass {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            SafetyClass::Any => s.serialize_str("any"),
            SafetyClass::Point(p) => p.serialize(s),
        }
    }
}

impl<'de> Deserialize<'de> for SafetyClass {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Written {
            Name(String),
            Point(DosClassPoint),
        }
        match Written::deserialize(d)? {
            Written::Name(n) if n == "any" => Ok(SafetyClass::Any),
            Written::Name(n) => Err(serde::de::Error::custom(format!(
                "class {n:?}: expected \"any\" or {{\"F\", \"f\", \"eta\", \"T0\"}}"
            ))),
            Written::Point(p) => Ok(SafetyClass::Point(p)),
        }
    }
}

/// One certificate's numbers for the bound, in its own coordinates.
struct Norms {
    /// Index in the analysis's certificates.
    index: usize,
    rates: Rates,
    /// `sqrt(max_m c_i' P_m^-1 c_i)` per follower.
    output: Vec<f64>,
    /// Largest norm of one map's input per unit accel_bound.
    beta: f64,
    /// Largest norm of z(2) from formation per unit accel_bound.
    start: f64,
    /// Largest V of the free start z0 at cut 2.
    free_v0: f64,
}

/// The forced gain `e^(K/2) (r2 + beta / (1 - e^(-sigma T / 2)))` of a point, or None
/// outside the certificate's region.
fn forced_norm(n: &Norms, p: &DosClassPoint, t: f64) -> Option<f64> {
    let (k, sigma) = p.growth(&n.rates, t);
    if !(sigma > 0.0 && k.is_finite()) {
        return None;
    }
    let q = (-sigma * t / 2.0).exp();
    let g = (k / 2.0).exp() * (n.start + n.beta / (1.0 - q));
    g.is_finite().then_some(g)
}

/// Largest `sqrt(x' P x)` over `xs` and both P's.
fn largest_norm<'a>(xs: impl Iterator<Item = DVector<f64>> + 'a, ps: &[&DMatrix<f64>; 2]) -> f64 {
    xs.flat_map(|x| ps.map(|p| x.dot(&(p * &x)).max(0.0).sqrt()))
        .fold(0.0, f64::max)
}

/// The sign vertices of `|a_j| <= 1`, j < `taps`.
fn vertices(taps: usize) -> impl Iterator<Item = DVector<f64>> {
    (0..1usize << taps)
        .map(move |v| DVector::from_fn(taps, |j, _| if v >> j & 1 == 1 { 1.0 } else { -1.0 }))
}

/// Fractions tried per frequency, as shares of the certificate's f_max there.
const FRACTION_SHARES: usize = 48;
/// Frequencies tried: log-spaced from `1e-4` to `1` onsets/s, plus the pattern's own.
const FREQUENCIES: usize = 41;

/// The certified peak bound of `scn`'s strategy over the class of its own DoS windows, from
/// the verified certificates `certificates` of its analysis, or why there is none.
pub fn class_bound(
    scn: &Scenario,
    cfg: &SafetyConfig,
    certificates: &[Certificate],
) -> Result<Result<SafetyBound, NoSafetyBound>, CertificateError> {
    let started = std::time::Instant::now();
    let none = |reason: String| Ok(Err(NoSafetyBound { reason, solves: 0 }));
    if !scn.rules.is_empty() {
        return none(
            "the scenario has [[attack.rule]] rules: the class bound covers DoS windows only"
                .into(),
        );
    }
    let model = extract_leader_input(scn)?;
    let cut = initial_cut(scn, &model)?;
    let r = &model.reduced;
    let t = model.modes.control_dt;
    let followers = cfg
        .followers
        .unwrap_or(model.modes.layout.followers)
        .min(model.modes.layout.followers);
    let mut usable = Vec::new();
    let mut refused = 0;
    for (index, c) in certificates.iter().enumerate() {
        match norms(index, c, &model, &cut, followers) {
            Some(n) => usable.push(n),
            None => refused += 1,
        }
    }
    if usable.is_empty() {
        return none(format!(
            "none of the {} certificates verifies on the leader-input model's reduced modes ({} states)",
            certificates.len(),
            r.dim()
        ));
    }
    let horizon = scn.timing.duration;
    let own = scn.attack.stats(horizon);
    let mut frequencies: Vec<f64> = (0..FREQUENCIES)
        .map(|i| 10f64.powf(-4.0 + 4.0 * i as f64 / (FREQUENCIES - 1) as f64))
        .collect();
    frequencies.push(own.frequency);
    let mut best: Option<(f64, &Norms, DosClassPoint)> = None;
    for n in &usable {
        for &freq in &frequencies {
            let top = n.rates.f_max(freq);
            for s in 0..FRACTION_SHARES {
                let fraction = top * s as f64 / FRACTION_SHARES as f64;
                let p = DosClassPoint::of_schedule(&scn.attack, horizon, freq, fraction);
                if let Some(g) = forced_norm(n, &p, t) {
                    if best.as_ref().is_none_or(|(b, _, _)| g < *b) {
                        best = Some((g, n, p));
                    }
                }
            }
        }
    }
    let Some((gain, n, point)) = best else {
        return none(format!(
            "the scenario's DoS windows (fraction {:.3}, {} onsets) lie in no certified class: every point (F, f) that holds them has f >= f_max(F) for every certificate",
            own.fraction, own.onsets
        ));
    };
    let b = cfg.accel_bound;
    let (k, sigma) = point.growth(&n.rates, t);
    let forced: Vec<f64> = (0..followers)
        .map(|i| (n.output[i] * gain * b).max(cut.early_forced[i] * b))
        .collect();
    let start = 2.0 * t;
    let amplitude: Vec<f64> = (0..followers)
        .map(|i| n.output[i] * (k / 2.0).exp() * n.free_v0.sqrt())
        .collect();
    let before_start: Vec<f64> = (0..followers)
        .map(|i| cut.early_free[0][i].abs().max(cut.early_free[1][i].abs()))
        .collect();
    let free_max: Vec<f64> = amplitude
        .iter()
        .zip(&before_start)
        .map(|(a, e)| a.max(*e))
        .collect();
    let rate = sigma / 2.0;
    let rates = n.rates;
    let envelope = FreeEnvelope {
        below_tenth_gap_after: amplitude
            .iter()
            .map(|&a| super::settle_time(a, rate, start, 0.1 * scn.gap))
            .collect(),
        rate: vec![rate; followers],
        amplitude,
        start,
        before_start,
    };
    let mut bound = SafetyBound::of_parts(
        scn,
        b,
        SafetyClass::Point(point),
        forced,
        free_max,
        envelope,
    );
    bound.method = format!(
        "switched certificate's V bound with an input-to-state term (certificate {} of the analysis: gs {:.4}, ga {:.4}, mu {:.4}; K {:.3}, sigma {:.4}/s); {} of {} certificates verified on the leader-input model",
        n.index,
        rates.gamma_s,
        rates.gamma_a,
        rates.mu,
        k,
        sigma,
        usable.len(),
        usable.len() + refused
    );
    bound.states = vec![[r.dim(), r.dim()]; followers];
    bound.solve_ms = started.elapsed().as_secs_f64() * 1e3;
    bound.dynamics_fingerprint = dynamics_fingerprint(scn);
    bound.start_fingerprint = cut.fingerprint();
    Ok(Ok(bound))
}

/// The norms of certificate `c` on `model`, when it verifies there.
fn norms(
    index: usize,
    c: &Certificate,
    model: &crate::analysis::leader_input::LeaderInputModel,
    cut: &crate::analysis::leader_input::InitialCut,
    followers: usize,
) -> Option<Norms> {
    let r = &model.reduced;
    let n = r.dim();
    if c.ps.nrows() != n || c.pa.nrows() != n {
        return None;
    }
    let e = if c.coordinate_scale_log2.is_empty() {
        vec![0; n]
    } else {
        c.coordinate_scale_log2.clone()
    };
    if e.len() != n {
        return None;
    }
    let (ms, ma) = (similarity(&r.normal, &e), similarity(&r.attacked, &e));
    let rates = c.rates();
    let verified = match &c.window {
        Some(w) => verify_window((&ms, &ma), &c.ps, w, &rates, r.control_dt).is_ok(),
        None => verify(
            &ms,
            &ma,
            &c.ps,
            &c.pa,
            rates.gamma_s,
            rates.gamma_a,
            rates.mu,
            r.control_dt,
        )
        .is_ok(),
    };
    if !verified {
        return None;
    }
    // w = D^-1 z: inputs and starts scale by D^-1, output rows by D.
    let down = |v: DVector<f64>| DVector::from_fn(n, |i, _| v[i] * 2f64.powi(-e[i]));
    let ps = [&c.ps, &c.pa];
    let inputs = [Mode::Normal, Mode::Attacked].map(|m| model.reduced_input(m).clone());
    let beta = largest_norm(
        inputs
            .iter()
            .flat_map(|ein| vertices(TAPS).map(move |v| down(ein * v))),
        &ps,
    );
    let start = largest_norm(
        cut.formation_response
            .iter()
            .flat_map(|resp| vertices(TAPS).map(move |v| down(resp * v))),
        &ps,
    );
    let free_v0 = largest_norm(cut.z0.iter().cloned().map(down), &ps).powi(2);
    let chols: Vec<Cholesky<f64, nalgebra::Dyn>> = ps
        .iter()
        .map(|p| Cholesky::new((*p).clone()))
        .collect::<Option<_>>()?;
    let output = (0..followers)
        .map(|i| {
            let row = model.spacing_output.row(i);
            let cw = DVector::from_fn(n, |j, _| row[j] * 2f64.powi(e[j]));
            chols
                .iter()
                .map(|ch| cw.dot(&ch.solve(&cw)).max(0.0).sqrt())
                .fold(0.0, f64::max)
        })
        .collect();
    Some(Norms {
        index,
        rates,
        output,
        beta,
        start,
        free_v0,
    })
}
