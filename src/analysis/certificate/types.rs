//! A verified certificate, its admissible region and thesis form, and the search's record.

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use super::error::CertificateError;
use super::verify::{verify, Verification};
use crate::core::Strategy;
use crate::linalg::similarity;

/// A verified certificate.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Certificate {
    /// Strategy.
    pub strategy: Strategy,
    /// T (s).
    pub control_dt: f64,
    /// Normal-mode decay rate of V (1/s).
    pub gamma_s: f64,
    /// Attacked-mode growth rate of V (1/s; negative: it decays too).
    pub gamma_a: f64,
    /// Switching factor.
    pub mu: f64,
    /// Extra attacked time per window (s).
    pub delta_star: f64,
    /// One P for both modes.
    pub single_p: bool,
    /// `P_s` (in the coordinates of `coordinate_scale_log2`).
    #[serde(skip)]
    pub ps: DMatrix<f64>,
    /// `P_a`.
    #[serde(skip)]
    pub pa: DMatrix<f64>,
    /// Checks it passed.
    pub verification: Verification,
    /// Wall time of its solve (ms).
    pub solve_ms: f64,
    /// Coordinates of `ps`, `pa` and of the matrices they were verified with: the reduced
    /// state scaled by `D = diag(2^e)`, i.e. `w = D^-1 z`, `M_w = D^-1 M D` (exact in floating
    /// point). Empty: the reduced coordinates themselves.
    pub coordinate_scale_log2: Vec<i32>,
    /// A window-gain certificate ([`super::window`]): `Pa = Ps`, and the attacked inequality
    /// is this line on the exact gains of attacked intervals; `verification` holds the
    /// normal-mode checks at its gs (the largest its `Ps` verifies, at least the base's).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub window: Option<WindowBound>,
    /// A clock-dependent certificate ([`super::clock`]): its forms by maps since the switch
    /// (`ps`, `pa` are the last ones, `S_L` and `A_L`); `verification` holds its worst ratios.
    #[serde(skip)]
    pub clock: Option<ClockP>,
}

impl Certificate {
    /// Verifies `(ps, pa)` on the mode pair `modes` (given in the coordinates
    /// `coordinate_scale_log2` names) at `rates` = (gs, ga, mu) and wraps the result
    /// (`solve_ms` 0: the search that ran the solve stamps its wall time).
    pub fn verified(
        strategy: Strategy,
        control_dt: f64,
        modes: (&DMatrix<f64>, &DMatrix<f64>),
        (ps, pa): (DMatrix<f64>, DMatrix<f64>),
        (gamma_s, gamma_a, mu): (f64, f64, f64),
        coordinate_scale_log2: Vec<i32>,
    ) -> Result<Self, CertificateError> {
        let verification = verify(modes.0, modes.1, &ps, &pa, gamma_s, gamma_a, mu, control_dt)?;
        Ok(Certificate {
            strategy,
            control_dt,
            gamma_s,
            gamma_a,
            mu,
            delta_star: control_dt,
            single_p: mu == 1.0,
            ps,
            pa,
            verification,
            solve_ms: 0.0,
            coordinate_scale_log2,
            window: None,
            clock: None,
        })
    }

    /// A reduced-coordinate mode matrix in this certificate's coordinates.
    pub fn in_coordinates(&self, m: &DMatrix<f64>) -> DMatrix<f64> {
        if self.coordinate_scale_log2.is_empty() {
            m.clone()
        } else {
            similarity(m, &self.coordinate_scale_log2)
        }
    }

    /// The rates the region is computed from.
    pub fn rates(&self) -> Rates {
        Rates {
            gamma_s: self.gamma_s,
            gamma_a: self.gamma_a,
            mu: self.mu,
            delta_star: self.delta_star,
        }
    }

    /// `2 ln mu + |gs + ga| Delta*`: the cost of one onset.
    pub fn onset_cost(&self) -> f64 {
        self.rates().onset_cost()
    }

    /// Whether a DoS with fraction f and frequency F satisfies the sound condition.
    pub fn admissible(&self, frequency: f64, fraction: f64) -> bool {
        self.rates().admissible(frequency, fraction)
    }

    /// Largest f such that every fraction in [0, f) is admissible at frequency F.
    pub fn f_max(&self, frequency: f64) -> f64 {
        self.rates().f_max(frequency)
    }

    /// f_max as F -> 0 (the attack fraction tolerated at vanishing onset frequency).
    pub fn max_fraction(&self) -> f64 {
        self.rates().max_fraction()
    }

    /// Largest onset frequency tolerated at f -> 0.
    pub fn max_frequency(&self) -> f64 {
        self.rates().max_frequency()
    }

    /// The thesis's (3.13)-(3.14), slips fixed, at frequency F.
    pub fn thesis_form(&self, frequency: f64) -> ThesisForm {
        let c = self.onset_cost();
        let xi = c * frequency;
        let slope = self.gamma_s + self.gamma_a;
        let tau_a_min = if xi >= self.gamma_s {
            None
        } else if slope <= 0.0 {
            Some(1.0)
        } else {
            Some((slope / (self.gamma_s - xi)).max(1.0))
        };
        ThesisForm {
            frequency,
            xi_star: xi,
            frequency_bound_denominator: c,
            tau_a_min,
            f_max: self.f_max(frequency),
        }
    }
}

/// The rates of a certificate: all its region depends on (one definition of f_max, used by
/// the search, the certificate file and campaigns).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Rates {
    /// Normal-mode decay rate of V (1/s).
    pub gamma_s: f64,
    /// Attacked-mode growth rate of V (1/s; negative: it decays too).
    pub gamma_a: f64,
    /// Switching factor.
    pub mu: f64,
    /// Extra attacked time per window (s).
    pub delta_star: f64,
}

impl Rates {
    /// `2 ln mu + |gs + ga| Delta*`: the cost of one onset.
    pub fn onset_cost(&self) -> f64 {
        2.0 * self.mu.ln() + (self.gamma_s + self.gamma_a).abs() * self.delta_star
    }

    /// Whether a DoS with fraction f and frequency F satisfies the sound condition.
    pub fn admissible(&self, frequency: f64, fraction: f64) -> bool {
        -self.gamma_s * (1.0 - fraction) + self.gamma_a * fraction + self.onset_cost() * frequency
            < 0.0
    }

    /// Largest f such that every fraction in [0, f) is admissible at frequency F.
    pub fn f_max(&self, frequency: f64) -> f64 {
        let margin = self.gamma_s - self.onset_cost() * frequency;
        if margin <= 0.0 {
            return 0.0;
        }
        let slope = self.gamma_s + self.gamma_a;
        if slope <= 0.0 {
            1.0
        } else {
            (margin / slope).clamp(0.0, 1.0)
        }
    }

    /// f_max as F -> 0.
    pub fn max_fraction(&self) -> f64 {
        let slope = self.gamma_s + self.gamma_a;
        if slope <= 0.0 {
            1.0
        } else {
            (self.gamma_s / slope).min(1.0)
        }
    }

    /// Largest onset frequency tolerated at f -> 0.
    pub fn max_frequency(&self) -> f64 {
        let c = self.onset_cost();
        if c > 0.0 {
            self.gamma_s / c
        } else {
            f64::INFINITY
        }
    }

    /// The bound on `ln V(t) - ln V(0)` the certificate guarantees after `elapsed` seconds
    /// with `attacked` seconds of DoS in `windows` windows:
    /// `-gs t + (gs + ga) |attacked| + (2 ln mu + |gs + ga| Delta*) n(t)`.
    pub fn log_v_bound(&self, elapsed: f64, attacked: f64, windows: usize) -> f64 {
        -self.gamma_s * elapsed
            + (self.gamma_s + self.gamma_a) * attacked
            + self.onset_cost() * windows as f64
    }
}

/// The forms of a clock-dependent certificate ([`super::clock`]): `normal[tau]`, `attacked[tau]` for
/// `tau = 0 ..= L` (the last one for every later map of the run).
#[derive(Debug, Clone, PartialEq)]
pub struct ClockP {
    /// `S_0 .. S_L`.
    pub normal: Vec<DMatrix<f64>>,
    /// `A_0 .. A_L`.
    pub attacked: Vec<DMatrix<f64>>,
}

impl ClockP {
    /// L: the clock's last value.
    pub fn length(&self) -> usize {
        self.normal.len().saturating_sub(1)
    }
}

/// The line that bounds the log gain of an attacked interval in the `Ps` norm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WindowBound {
    /// Index (in the search's certificates) of the classical certificate whose `Ps` it uses.
    pub base: usize,
    /// Intervals computed exactly (maps).
    pub steps: usize,
    /// `a`: the log gain allowed per interval on top of the slope (= 2 ln mu).
    pub intercept: f64,
    /// `b`: log gain per attacked map (= ga T).
    pub slope: f64,
    /// The window length the line was drawn tangent to (maps).
    pub tangent: usize,
    /// Smallest `a + b k - G(k)` over `k <= steps` (>= 0), and `b steps - G(steps)` (>= 0).
    pub margin: f64,
}

/// The edge of the union of verified regions at one frequency and the certificate giving it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct UnionPoint {
    /// F (onsets/s).
    pub frequency: f64,
    /// Largest f_max(F) over the verified certificates.
    pub f_max: f64,
    /// Index (into the certificates) of the first certificate reaching it; none when no
    /// certificate admits any fraction at F.
    pub source: Option<usize>,
}

/// The thesis-form numbers at one frequency.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ThesisForm {
    /// F (onsets/s).
    pub frequency: f64,
    /// `xi* = (2 ln mu + |gs + ga| Delta*) F`, so that (3.13) holds with equality.
    pub xi_star: f64,
    /// Denominator of (3.13): `2 ln mu + |gs + ga| Delta*`.
    pub frequency_bound_denominator: f64,
    /// (3.14) fixed: `tau_a > (gs + ga) / (gs - xi*)` (None: no duration works, xi* >= gs).
    pub tau_a_min: Option<f64>,
    /// `1 / tau_a_min` clipped: the admissible fraction.
    pub f_max: f64,
}

/// One (gs, mu, ga) the search tried.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SearchAttempt {
    /// Posed gs.
    pub gamma_s: f64,
    /// Posed mu (1: single P).
    pub mu: f64,
    /// Posed ga.
    pub gamma_a: f64,
    /// Outcome: "verified", a solver status, or the failed check.
    pub outcome: String,
    /// Wall time (ms).
    pub solve_ms: f64,
}

/// Result of the search for one strategy.
#[derive(Debug, Clone, Serialize)]
pub struct SearchReport {
    /// How the LMIs were solved: "cascade" (per vehicle) or "joint".
    pub method: &'static str,
    /// Strategy.
    pub strategy: Strategy,
    /// T (s).
    pub control_dt: f64,
    /// Reduced state dimension.
    pub reduced_dim: usize,
    /// Block sizes of P.
    pub blocks: Vec<usize>,
    /// Spectral radius of the normal mode (from the diagonal blocks).
    pub rho_normal: f64,
    /// Spectral radius of the attacked mode.
    pub rho_attacked: f64,
    /// Supremum of gs: `-2 ln(rho_s) / T`.
    pub gamma_s_sup: f64,
    /// Infimum of ga: `2 ln(rho_a) / T`.
    pub gamma_a_inf: f64,
    /// Every verified certificate.
    pub certificates: Vec<Certificate>,
    /// Index of the one with the widest region (largest mean f_max over the frequencies).
    pub best: usize,
    /// Whether a single P (mu = 1) was verified.
    pub single_p_found: bool,
    /// Everything tried.
    pub attempts: Vec<SearchAttempt>,
    /// LMI solves run.
    pub solves: usize,
    /// Whole search wall time (ms).
    pub search_ms: f64,
    /// Whether the solve budget (`max_solves`) cut the search short.
    pub budget_exhausted: bool,
}

impl SearchReport {
    /// The certificate with the widest region.
    pub fn best(&self) -> &Certificate {
        &self.certificates[self.best]
    }

    /// The classical certificates (`Ms' Ps Ms`, `Ma' Pa Ma`, couplings), without the
    /// window-gain and clock ones.
    pub fn classical(&self) -> impl Iterator<Item = &Certificate> {
        self.certificates
            .iter()
            .filter(|c| c.window.is_none() && c.clock.is_none())
    }

    /// `[F, f_max(F)]` of the best single certificate.
    pub fn best_single(&self, frequencies: &[f64]) -> Vec<[f64; 2]> {
        let c = self.best();
        frequencies.iter().map(|&f| [f, c.f_max(f)]).collect()
    }

    /// The certified region: at each F the largest f_max(F) over the verified certificates
    /// (each is valid on its own, so their union is certified) and which one gives it.
    pub fn union(&self, frequencies: &[f64]) -> Vec<UnionPoint> {
        frequencies
            .iter()
            .map(|&frequency| {
                let mut point = UnionPoint {
                    frequency,
                    f_max: 0.0,
                    source: None,
                };
                for (i, c) in self.certificates.iter().enumerate() {
                    let m = c.f_max(frequency);
                    if m > point.f_max {
                        point.f_max = m;
                        point.source = Some(i);
                    }
                }
                point
            })
            .collect()
    }

    /// `[F, f_max(F)]` of the union: the certified boundary.
    pub fn boundary(&self, frequencies: &[f64]) -> Vec<[f64; 2]> {
        self.union(frequencies)
            .iter()
            .map(|p| [p.frequency, p.f_max])
            .collect()
    }

    /// Indices of the certificates that give the union somewhere in `frequencies`, ascending.
    pub fn union_members(&self, frequencies: &[f64]) -> Vec<usize> {
        let mut m: Vec<usize> = self
            .union(frequencies)
            .iter()
            .filter_map(|p| p.source)
            .collect();
        m.sort_unstable();
        m.dedup();
        m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cert(gs: f64, ga: f64, mu: f64) -> Certificate {
        Certificate {
            strategy: Strategy::Zero,
            control_dt: 0.01,
            gamma_s: gs,
            gamma_a: ga,
            mu,
            delta_star: 0.01,
            single_p: mu == 1.0,
            ps: DMatrix::identity(1, 1),
            pa: DMatrix::identity(1, 1),
            verification: Verification {
                normal_ratio: 0.0,
                attacked_ratio: 0.0,
                mu_needed: 1.0,
                allowance: 0.0,
                cond_ps: 1.0,
                cond_pa: 1.0,
                normal_gap_min_eig: 0.0,
                attacked_gap_min_eig: 0.0,
            },
            solve_ms: 0.0,
            coordinate_scale_log2: Vec::new(),
            window: None,
            clock: None,
        }
    }

    #[test]
    fn f_max_is_the_edge_of_the_condition() {
        for c in [
            cert(1.0, 2.0, 10.0),
            cert(0.9, 1.2, 1.0),
            cert(0.5, -1.5, 3.0),
        ] {
            for f in [0.01, 0.05, 0.2, 0.5, 1.0] {
                let m = c.f_max(f);
                if m > 0.0 {
                    assert!(
                        c.admissible(f, 0.0) && c.admissible(f, 0.999 * m),
                        "{f} {m}"
                    );
                }
                if m < 1.0 {
                    assert!(!c.admissible(f, m + 1e-9), "{f} {m}");
                }
            }
        }
        // gs + ga < 0: every fraction or none, and |gs + ga| Delta* still costs per onset.
        let c = cert(0.5, -1.5, 1.0);
        assert_eq!(c.f_max(0.5), 1.0);
        assert!((c.onset_cost() - 0.01).abs() < 1e-15);
        let t = cert(1.0, 2.0, 10.0).thesis_form(0.05);
        assert!(t
            .tau_a_min
            .is_some_and(|tau| (1.0 / tau - t.f_max).abs() < 1e-12));
    }
}
