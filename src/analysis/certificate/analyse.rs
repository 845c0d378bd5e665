//! One strategy's whole analysis: mode matrices read off the control step, the reduction, the
//! certificate search and (when asked for and possible) the dense single-P attempt.

use std::time::Instant;

use thiserror::Error;

use super::config::CertificateConfig;
use super::error::CertificateError;
use super::file::Analysis;
use super::full_p::{merge_full_p, single_p_full, FullPConfig};
use super::refute::{refute, RefuteConfig};
use super::search::search;
use crate::analysis::modes::{self, ModesError};
use crate::core::Scenario;

/// Why a strategy's analysis stopped.
#[derive(Debug, Error)]
pub enum AnalysisError {
    /// The mode matrices could not be taken (an unsupported setting, or a numerical failure).
    #[error(transparent)]
    Modes(#[from] ModesError),
    /// The certificate search found nothing or failed.
    #[error("certifying strategy {strategy}")]
    Search {
        /// Strategy analysed.
        strategy: &'static str,
        /// What the search met.
        #[source]
        source: CertificateError,
    },
    /// The scan for diverging periodic patterns failed (an eigenvalue computation).
    #[error("periodic patterns of {strategy}")]
    Refute {
        /// Strategy analysed.
        strategy: &'static str,
        /// What the scan met.
        #[source]
        source: CertificateError,
    },
    /// The dense single-P attempt failed.
    #[error("full-P attempt for {strategy}")]
    FullP {
        /// Strategy analysed.
        strategy: &'static str,
        /// What the attempt met.
        #[source]
        source: CertificateError,
    },
}

/// Analyses the scenario's strategy (certificates, then the periodic patterns that bound the
/// tolerance from above at the certificates' frequencies); `full_p` also tries one dense P for both modes (it
/// needs a Schur-stable attacked mode, and costs minutes at n = 54, so it runs only on demand).
pub fn analyse(
    scn: &Scenario,
    cfg: &CertificateConfig,
    full_p: bool,
) -> Result<Analysis, AnalysisError> {
    let strategy = scn.strategy.name();
    let t0 = Instant::now();
    let reduced = modes::reduce(&modes::extract(scn)?)?;
    let extract_ms = t0.elapsed().as_secs_f64() * 1e3;
    // The scan for diverging patterns does not depend on the search: it runs beside it.
    let (searched, refutation) = std::thread::scope(|scope| {
        let scan = scope.spawn(|| refute(&reduced, &cfg.frequencies, &RefuteConfig::default()));
        let searched = search(&reduced, cfg);
        (searched, scan.join())
    });
    let mut report = searched.map_err(|source| AnalysisError::Search { strategy, source })?;
    let full_p = if full_p && report.rho_attacked < 1.0 {
        let f = single_p_full(&reduced, cfg, &FullPConfig::default())
            .map_err(|source| AnalysisError::FullP { strategy, source })?;
        merge_full_p(&mut report, &f, &cfg.frequencies);
        Some(f)
    } else {
        None
    };
    let refutation = refutation
        .map_err(|_| AnalysisError::Refute {
            strategy,
            source: CertificateError::NotVerified("the pattern scan's thread panicked".into()),
        })?
        .map_err(|source| AnalysisError::Refute { strategy, source })?;
    Ok(Analysis {
        reduced,
        report,
        full_p,
        extract_ms,
        refutation,
    })
}
