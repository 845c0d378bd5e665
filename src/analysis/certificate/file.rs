//! The certificate file (`certificate.json`): one schema that `platoon analyze` writes and
//! attack campaigns read. Campaigns read `strategy`, `boundary` (the union of every verified
//! certificate's region), the optional `topology` and, when present, `union` (the certificates
//! giving that boundary, with their P's, for the horizon-free V check); everything else is the
//! analysis record ([`CertificateRecord`]), kept as written, so a hand-written file may leave
//! it out.

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};

use super::clock::ClockRecord;
use super::config::CertificateConfig;
use super::error::CertificateError;
use super::full_p::FullPReport;
use super::refute::{NotTolerated, Refutation};
use super::types::WindowBound;
use super::types::{Certificate, Rates, SearchAttempt, SearchReport, ThesisForm};
use super::verify::Verification;
use crate::analysis::modes::Reduced;
use crate::core::attack::AttackStats;
use crate::linalg::similarity;

/// Onset frequencies (1/s) at which reports compare certificates.
pub const REPORT_FREQUENCIES: [f64; 3] = [0.05, 0.2, 0.5];

/// The condition the rates certify, as written into the file.
const CONDITION: &str =
    "-gamma_s (1 - f) + gamma_a f + (2 ln mu + |gamma_s + gamma_a| delta_star) F < 0";

/// A certified DoS-tolerance boundary for one strategy: every (F, f) with `f < f_max(F)` is
/// certified.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CertificateFile {
    /// Strategy name.
    pub strategy: String,
    /// Topology it was computed for; when absent it applies to every topology.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub topology: Option<String>,
    /// `[F, f_max]` pairs of the union of every verified certificate's region.
    pub boundary: Vec<[f64; 2]>,
    /// The rest of the file (the [`CertificateRecord`] analyze writes), by key.
    #[serde(flatten)]
    pub record: Map<String, Value>,
    /// File it came from (set on loading).
    #[serde(skip)]
    pub file: String,
}

impl CertificateFile {
    /// The file of one analysed strategy.
    pub fn new(
        strategy: &str,
        boundary: Vec<[f64; 2]>,
        record: &CertificateRecord,
    ) -> Result<Self, CertificateError> {
        let record = match serde_json::to_value(record)? {
            Value::Object(m) => m,
            _ => Map::new(),
        };
        Ok(CertificateFile {
            strategy: strategy.to_string(),
            topology: None,
            boundary,
            record,
            file: String::new(),
        })
    }

    /// The file as JSON with its keys in sorted order (the order it has always been written
    /// in), ready for `output::write_json`.
    pub fn to_value(&self) -> Result<Value, CertificateError> {
        // A struct serialises its fields in declaration order; through a Value they sort.
        Ok(serde_json::to_value(self)?)
    }

    /// Certified largest fraction at onset frequency `freq`: linear between the boundary's
    /// points (exact when the admissible region's edge is a line, as for the switched-system
    /// condition), the first point's value below its frequency (f_max does not increase with
    /// F), none beyond the last point.
    pub fn f_max(&self, freq: f64) -> Option<f64> {
        let b = &self.boundary;
        let first = b.first()?;
        if freq <= first[0] {
            return Some(first[1]);
        }
        for w in b.windows(2) {
            let ([f0, m0], [f1, m1]) = (w[0], w[1]);
            if freq <= f1 {
                let s = if f1 > f0 {
                    (freq - f0) / (f1 - f0)
                } else {
                    1.0
                };
                return Some(m0 + s * (m1 - m0));
            }
        }
        None
    }

    /// Whether this certificate is about `strategy` on `topology`.
    pub fn applies(&self, strategy: &str, topology: &str) -> bool {
        self.strategy == strategy && self.topology.as_deref().is_none_or(|t| t == topology)
    }

    /// Whether realised (F, f) lies in the certified region: inside some union member's own
    /// region when the file lists them (exact), else below the interpolated `boundary`.
    pub fn covers(&self, freq: f64, fraction: f64) -> bool {
        match self.union_members() {
            Ok(Some(members)) => members
                .iter()
                .any(|m| freq.is_finite() && fraction < m.rates.f_max(freq)),
            _ => self.f_max(freq).is_some_and(|m| fraction < m),
        }
    }

    /// The certificates of the union with their P's (`union`); none in a file without them
    /// (hand-written, or written before the union was kept).
    pub fn union_members(&self) -> Result<Option<Vec<UnionMember>>, String> {
        match self.record.get("union") {
            None => Ok(None),
            Some(v) => serde_json::from_value(v.clone())
                .map(Some)
                .map_err(|e| format!("`union`: {e}")),
        }
    }
}

/// A certificate of the union, with what re-checking it and evaluating its Lyapunov function
/// `V = w' P w` (`w = D^-1 z`, `D = diag(2^coordinate_scale_log2)`, z the reduced state; `Ps`
/// in the normal mode, `Pa` in the attacked one) need. Its mode matrices are the file's
/// `Ms`, `Ma` (given in the best certificate's coordinates) rescaled by the exact similarity
/// with exponents `coordinate_scale_log2 - best's coordinate_scale_log2`
/// ([`UnionMember::in_own_coordinates`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct UnionMember {
    /// Its index in `certificates`.
    pub certificate: usize,
    /// Its rates.
    #[serde(flatten)]
    pub rates: Rates,
    /// One P for both modes.
    pub single_p: bool,
    /// Exponents of its coordinates (empty: the reduced state itself).
    pub coordinate_scale_log2: Vec<i32>,
    /// P of the normal mode (rows).
    #[serde(rename = "Ps")]
    pub ps: Vec<Vec<f64>>,
    /// P of the attacked mode (rows).
    #[serde(rename = "Pa")]
    pub pa: Vec<Vec<f64>>,
    /// Checks it passed.
    pub verification: Verification,
    /// `[F, f_max(F)]` at [`REPORT_FREQUENCIES`].
    pub f_max_at: Vec<[f64; 2]>,
    /// A window-gain certificate's line (`Pa = Ps`; re-checked by
    /// [`super::window::verify_window`] instead of the attacked inequality).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub window: Option<WindowBound>,
    /// A clock certificate's forms (`Ps`, `Pa` are its last ones; re-checked by
    /// [`super::clock::verify_clock`], V evaluated with the form of the clock).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clock: Option<ClockRecord>,
}

impl UnionMember {
    /// The member of certificate `index`.
    fn new(index: usize, c: &Certificate) -> Self {
        UnionMember {
            certificate: index,
            rates: c.rates(),
            single_p: c.single_p,
            coordinate_scale_log2: c.coordinate_scale_log2.clone(),
            ps: rows(&c.ps),
            pa: rows(&c.pa),
            verification: c.verification,
            f_max_at: REPORT_FREQUENCIES
                .iter()
                .map(|&f| [f, c.f_max(f)])
                .collect(),
            window: c.window,
            clock: c.clock.as_ref().map(ClockRecord::of),
        }
    }

    /// `(Ps, Pa)` as matrices; an error when they are not square of one size.
    pub fn matrices(&self) -> Result<(DMatrix<f64>, DMatrix<f64>), String> {
        let n = self.ps.len();
        let square = |m: &[Vec<f64>]| m.len() == n && m.iter().all(|r| r.len() == n);
        if n == 0 || !square(&self.ps) || !square(&self.pa) {
            return Err(format!(
                "certificate {}: Ps and Pa must be square matrices of one size",
                self.certificate
            ));
        }
        let of = |m: &[Vec<f64>]| DMatrix::from_fn(n, n, |i, j| m[i][j]);
        Ok((of(&self.ps), of(&self.pa)))
    }

    /// A matrix given in coordinates `from` (exponents, empty: none) in this member's.
    pub fn in_own_coordinates(&self, m: &DMatrix<f64>, from: &[i32]) -> DMatrix<f64> {
        let exp = |e: &[i32], i: usize| e.get(i).copied().unwrap_or(0);
        let shift: Vec<i32> = (0..m.nrows())
            .map(|i| exp(&self.coordinate_scale_log2, i) - exp(from, i))
            .collect();
        if shift.iter().all(|&e| e == 0) {
            m.clone()
        } else {
            similarity(m, &shift)
        }
    }
}

/// One verified certificate in brief: its rates and f_max at the report frequencies.
#[derive(Debug, Clone, Serialize)]
pub struct CertificateSummary {
    /// Whether it gives the union somewhere (then `union` holds its P's).
    pub in_union: bool,
    /// Normal-mode decay rate of V (1/s).
    pub gamma_s: f64,
    /// Attacked-mode growth rate of V (1/s).
    pub gamma_a: f64,
    /// Switching factor.
    pub mu: f64,
    /// One P for both modes.
    pub single_p: bool,
    /// `[F, f_max(F)]` at [`REPORT_FREQUENCIES`].
    pub f_max_at: Vec<[f64; 2]>,
    /// The window-gain line, for a certificate derived from a classical one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub window: Option<WindowBound>,
    /// The clock length L of a clock certificate.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub clock_length: Option<usize>,
}

/// How the search went: its cost and everything it tried.
#[derive(Debug, Clone, Serialize)]
pub struct SearchRecord {
    /// LMI solves run.
    pub solves: usize,
    /// Whole search wall time (ms).
    pub search_ms: f64,
    /// Wall time of the mode extraction and reduction (ms).
    pub extract_ms: f64,
    /// Whether the solve budget cut the search short.
    pub budget_exhausted: bool,
    /// Everything tried.
    pub attempts: Vec<SearchAttempt>,
    /// The search's knobs.
    pub config: CertificateConfig,
}

/// What one analysed strategy puts in its file besides strategy and boundary (the union): the
/// best single certificate (rates, region, checks, matrices), every certificate in brief, the
/// union's members with their P's, and the search.
#[derive(Debug, Clone, Serialize)]
pub struct CertificateRecord {
    /// T (s).
    pub control_dt: f64,
    /// Best certificate's gs (1/s).
    pub gamma_s: f64,
    /// Best certificate's ga (1/s).
    pub gamma_a: f64,
    /// Best certificate's mu.
    pub mu: f64,
    /// Extra attacked time per window (s).
    pub delta_star: f64,
    /// f_max as F -> 0.
    pub max_fraction: f64,
    /// Largest onset frequency tolerated at f -> 0 (null: any).
    pub max_frequency: f64,
    /// The condition the rates certify.
    pub condition: &'static str,
    /// What the rates are rates of.
    pub rates_are_of: &'static str,
    /// Whether the best certificate has one P.
    pub single_p: bool,
    /// Whether any mu = 1 certificate was verified.
    pub single_p_found: bool,
    /// The thesis's (3.13)-(3.14) at the report frequencies and the scenario's own.
    pub thesis_form: Vec<ThesisForm>,
    /// The scenario's own DoS pattern.
    pub scenario_attack: AttackStats,
    /// Whether that pattern is admissible.
    pub scenario_attack_admissible: bool,
    /// `[F, f_max]` of the best single certificate (the one the top-level rates and
    /// matrices describe).
    pub best_single: Vec<[f64; 2]>,
    /// Per point of `boundary`: the index in `certificates` of the certificate giving it
    /// (null: none admits any fraction there).
    pub boundary_source: Vec<Option<usize>>,
    /// Every verified certificate in brief.
    pub certificates: Vec<CertificateSummary>,
    /// The certificates giving `boundary` somewhere, with their P's (the others are in
    /// `certificates` in brief only, to keep the file small).
    pub union: Vec<UnionMember>,
    /// Checks the best certificate passed.
    pub verification: Verification,
    /// Reduced state dimension.
    pub reduced_dim: usize,
    /// Stacked state dimension.
    pub stacked_dim: usize,
    /// Block sizes of P.
    pub blocks: Vec<usize>,
    /// Spectral radius of the normal mode.
    pub rho_normal: f64,
    /// Spectral radius of the attacked mode.
    pub rho_attacked: f64,
    /// Supremum of gs.
    pub gamma_s_sup: f64,
    /// Infimum of ga.
    pub gamma_a_inf: f64,
    /// Structure of the best certificate's P.
    pub p_structure: &'static str,
    /// Solver of the search.
    pub method: &'static str,
    /// The dense single-P attempt, when run.
    pub full_p: Option<FullPReport>,
    /// How the search went.
    pub search: SearchRecord,
    /// What `Ms`, `Ma`, `Ps`, `Pa` are coordinates of.
    pub coordinates: &'static str,
    /// Exponents of the coordinate scaling (empty: none).
    pub coordinate_scale_log2: Vec<i32>,
    /// Normal mode in the certificate's coordinates (rows).
    #[serde(rename = "Ms")]
    pub ms: Vec<Vec<f64>>,
    /// Attacked mode in the certificate's coordinates (rows).
    #[serde(rename = "Ma")]
    pub ma: Vec<Vec<f64>>,
    /// P of the normal mode (rows).
    #[serde(rename = "Ps")]
    pub ps: Vec<Vec<f64>>,
    /// P of the attacked mode (rows).
    #[serde(rename = "Pa")]
    pub pa: Vec<Vec<f64>>,
    /// Per F (of `boundary`), the smallest fraction at which a periodic pattern of the class
    /// provably diverges: no sound certificate reaches it (absent: no pattern found).
    pub not_tolerated: Vec<NotTolerated>,
    /// The scan behind `not_tolerated`: its cost.
    pub refutation: RefutationRecord,
}

/// The cost of the periodic-pattern scan, as written into the file.
#[derive(Debug, Clone, Serialize)]
pub struct RefutationRecord {
    /// Period maps whose spectral radius was computed.
    pub evaluations: usize,
    /// Whether its evaluation budget cut it short.
    pub budget_exhausted: bool,
    /// Diverging patterns found (one per attacked length at most).
    pub patterns: usize,
    /// Wall time (ms).
    pub refute_ms: f64,
}

/// One strategy's analysis: the reduced system, the search and the optional full-P attempt.
#[derive(Debug, Clone)]
pub struct Analysis {
    /// The reduced two-mode system.
    pub reduced: Reduced,
    /// The block-diagonal search (with a full-P certificate merged in, if one was found).
    pub report: SearchReport,
    /// The dense single-P attempt, when run.
    pub full_p: Option<FullPReport>,
    /// Wall time of the mode extraction and reduction (ms).
    pub extract_ms: f64,
    /// The periodic patterns that diverge: the upper bound on the tolerance.
    pub refutation: Refutation,
}

/// Rows of a matrix as lists (row-major JSON).
fn rows(m: &DMatrix<f64>) -> Vec<Vec<f64>> {
    (0..m.nrows())
        .map(|i| m.row(i).iter().copied().collect())
        .collect()
}

impl CertificateRecord {
    /// The record of `analysis` for a scenario whose own DoS pattern is `attack`.
    pub fn new(analysis: &Analysis, attack: AttackStats, cfg: &CertificateConfig) -> Self {
        let (a, rep) = (analysis, &analysis.report);
        let best: &Certificate = rep.best();
        let dense = a.full_p.as_ref().and_then(|f| f.certificate.as_ref()) == Some(best);
        let members = rep.union_members(&cfg.frequencies);
        CertificateRecord {
            control_dt: rep.control_dt,
            gamma_s: best.gamma_s,
            gamma_a: best.gamma_a,
            mu: best.mu,
            delta_star: best.delta_star,
            max_fraction: best.max_fraction(),
            max_frequency: best.max_frequency(),
            condition: CONDITION,
            rates_are_of: "V = z' P z (quadratic forms), per second; T = control_dt",
            single_p: best.single_p,
            single_p_found: rep.single_p_found,
            thesis_form: REPORT_FREQUENCIES
                .iter()
                .chain(std::iter::once(&attack.frequency))
                .map(|&f| best.thesis_form(f))
                .collect(),
            scenario_attack_admissible: best.admissible(attack.frequency, attack.fraction),
            scenario_attack: attack,
            best_single: rep.best_single(&cfg.frequencies),
            boundary_source: rep
                .union(&cfg.frequencies)
                .iter()
                .map(|p| p.source)
                .collect(),
            certificates: rep
                .certificates
                .iter()
                .enumerate()
                .map(|(i, c)| summary(c, members.contains(&i)))
                .collect(),
            union: members
                .iter()
                .map(|&i| UnionMember::new(i, &rep.certificates[i]))
                .collect(),
            verification: best.verification,
            reduced_dim: a.reduced.dim(),
            stacked_dim: a.reduced.full_dim,
            blocks: a.reduced.blocks.clone(),
            rho_normal: rep.rho_normal,
            rho_attacked: rep.rho_attacked,
            gamma_s_sup: rep.gamma_s_sup,
            gamma_a_inf: rep.gamma_a_inf,
            p_structure: if dense {
                "dense (single full P, verified on the exactly balanced pair)"
            } else if rep.method == "modal" {
                "block diagonal in the modal coordinates of H (P = O' D^-1 diag(Q_k) D^-1 O, dense in z)"
            } else {
                "per-vehicle block diagonal"
            },
            method: rep.method,
            full_p: a.full_p.clone(),
            search: SearchRecord {
                solves: rep.solves,
                search_ms: rep.search_ms,
                extract_ms: a.extract_ms,
                budget_exhausted: rep.budget_exhausted,
                attempts: rep.attempts.clone(),
                config: cfg.clone(),
            },
            coordinates: if best.coordinate_scale_log2.is_empty() {
                "the reduced state z"
            } else {
                "the reduced state scaled by D = diag(2^coordinate_scale_log2): w = D^-1 z, Ms = D^-1 Ms_z D (exact)"
            },
            coordinate_scale_log2: best.coordinate_scale_log2.clone(),
            ms: rows(&best.in_coordinates(&a.reduced.normal)),
            ma: rows(&best.in_coordinates(&a.reduced.attacked)),
            ps: rows(&best.ps),
            pa: rows(&best.pa),
            not_tolerated: a.refutation.not_tolerated.clone(),
            refutation: RefutationRecord {
                evaluations: a.refutation.evaluations,
                budget_exhausted: a.refutation.budget_exhausted,
                patterns: a.refutation.patterns.len(),
                refute_ms: a.refutation.refute_ms,
            },
        }
    }
}

/// One certificate in brief.
fn summary(c: &Certificate, in_union: bool) -> CertificateSummary {
    CertificateSummary {
        in_union,
        gamma_s: c.gamma_s,
        gamma_a: c.gamma_a,
        mu: c.mu,
        single_p: c.single_p,
        f_max_at: REPORT_FREQUENCIES
            .iter()
            .map(|&f| [f, c.f_max(f)])
            .collect(),
        window: c.window,
        clock_length: c.clock.as_ref().map(|p| p.length()),
    }
}

impl Analysis {
    /// The certificate file of this analysis for a scenario whose own DoS pattern is `attack`.
    pub fn file(
        &self,
        attack: AttackStats,
        cfg: &CertificateConfig,
    ) -> Result<CertificateFile, CertificateError> {
        let record = CertificateRecord::new(self, attack, cfg);
        CertificateFile::new(
            self.report.strategy.name(),
            self.report.boundary(&cfg.frequencies),
            &record,
        )
    }
}
