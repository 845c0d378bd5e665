//! Switched-system DoS-tolerance certificate (docs/analysis.md, the thesis's Theorem II.1 stated
//! soundly) on the reduced mode matrices of [`crate::analysis::modes`].
//!
//! A certificate is `P_s, P_a > 0`, rates `gs`, `ga` (1/s, rates of the quadratic forms) and
//! `mu >= 1` with, for T = control_dt,
//! `Ms' Ps Ms <= exp(-gs T) Ps`, `Ma' Pa Ma <= exp(ga T) Pa`, `Ps <= mu Pa`, `Pa <= mu Ps`.
//! The first two are linear in P for fixed rates, so they are posed directly (no Schur
//! complement), each as one PSD cone, with per-vehicle block-diagonal P (valid, cheaper, more
//! conservative than a full P). Every solve is normalised (`P >= I`, `trace P <= max_condition`)
//! and minimises trace; it is posed with the rates tightened by `rate_slack`, and the posed
//! rates are then checked on the numbers (Cholesky factors of P and of each gap, generalised
//! eigenvalues with a round-off allowance): only certificates that pass are kept.
//!
//! **Single full P.** [`single_p_full`] tries mu = 1 with given (gs, ga) targets on the pair
//! balanced by an exact power-of-two diagonal similarity `D^-1 M D` (a certificate of the
//! balanced pair is one of the reduced pair, `P = D^-1 Pb D^-1`): first per-vehicle
//! block-diagonal, then one dense n x n P (three PSD cones; slow: n = 54 does not finish in a
//! minute on two cores), each verified as above on the balanced pair.
//!
//! **Admissible DoS.** Let a DoS pattern (all V2V links) have long-run attack fraction f and
//! onset frequency F (onsets/s). Map k is attacked iff the DoS is active at t_{k-1}; a window of
//! length D covers between D/T - 1 and D/T + 1 grid points, so the attacked time differs from
//! the DoS time by at most Delta* = T per window, in either direction, and each window costs at
//! most two switches (factor mu each). Over [0, t):
//! `ln V(t) - ln V(0) <= -gs t + (gs + ga) |attacked| + 2 ln(mu) n_windows` and
//! `(gs + ga) |attacked| <= (gs + ga) f t + |gs + ga| Delta* n_windows`. Hence exponential
//! convergence whenever `-gs (1 - f) + ga f + (2 ln mu + |gs + ga| Delta*) F < 0`.
//! A signed `(gs + ga) Delta*` would, with `gs + ga < 0`, reward misalignment,
//! which is not a valid bound (windows can also be shorter on the grid), hence `|gs + ga|`.
//! The condition is affine in f, so `f_max(F)` (every fraction in [0, f_max) admissible) is
//! `(gs - cF) / (gs + ga)` clipped to [0, 1] when `gs + ga > 0`, and 1 (if `gs > cF`) or 0
//! otherwise, with `c = 2 ln mu + |gs + ga| Delta*`.
//!
//! **Thesis form** ((3.13)-(3.14) with the slips fixed): with `1/tau_a = f` and
//! `xi* = (2 ln mu + |gs + ga| Delta*) F` the frequency bound (3.13) reads
//! `F <= xi* / (2 ln mu + |gs + ga| Delta*)` (two switches per window, not one), and (3.14)
//! must read `tau_a > (gs + ga) / (gs - xi*)` (the thesis prints `gs + xi*`), needing
//! `xi* < gs`.

//!
//! **Rooms.** [`config`] holds the search's knobs, [`types`] the certificate and the search's
//! record, [`verify`](mod@verify) the numerical checks every candidate must pass, [`solver`] the
//! [`CertificateSolver`] trait with one file per solver ([`joint`], [`cascade`], [`modal`],
//! [`lyapunov`]), [`search`](mod@search) the grid search, [`window`] the window-gain certificates derived
//! from the union's members, [`clock`] the clock-dependent certificates (one form per mode and
//! per map since the switch), [`refute`](mod@refute) the periodic patterns that bound the true tolerance from
//! above, [`full_p`] the single dense-P attempt, [`dense`] the one-P (and two-P feasibility)
//! certificates by the barrier method of `barrier` (path following in P, shared with the safety
//! bound), [`safety`] the peak bound on the spacing errors (every pattern, or the class of a
//! point) and which runs it covers, and
//! [`file`](mod@file) the `certificate.json` schema that `platoon analyze` writes and campaigns read.

pub mod analyse;
mod barrier;
pub mod cascade;
pub mod clock;
pub mod config;
pub mod dense;
mod error;
pub mod file;
pub mod full_p;
pub mod joint;
pub mod lyapunov;
pub mod modal;
pub mod refute;
pub mod safety;
pub mod search;
pub mod solver;
pub mod types;
pub mod verify;
pub mod window;

pub use analyse::{analyse, AnalysisError};
pub use cascade::Cascade;
pub use config::{default_frequencies, CertificateConfig, Objective};
pub use error::CertificateError;
pub use file::{Analysis, CertificateFile, CertificateRecord, UnionMember, REPORT_FREQUENCIES};
pub use full_p::{merge_full_p, single_p_full, FullPConfig, FullPReport};
pub use joint::BlockLmi;
pub use lyapunov::LyapunovCertificates;
pub use modal::Modal;
pub use refute::{refute, NotTolerated, Pattern, Refutation, RefuteConfig};
pub use search::{choose_solver, search, solver_status};
pub use solver::CertificateSolver;
pub use types::{
    Certificate, Rates, SearchAttempt, SearchReport, ThesisForm, UnionPoint, WindowBound,
};
pub use verify::{spectral_radius, verify, Verification};
pub use window::{verify_window, window_certificates};
