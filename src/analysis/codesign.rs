//! Co-design (`platoon synth --maximize-tolerance`): synthesis knobs chosen by the certified
//! DoS tolerance. Every point of a grid of gain bounds, decay targets and radar poles gets its
//! gains synthesised and its certificate searched; the best is the one with the largest
//! certified f_max at the asked frequency.

use std::time::Instant;

use serde::Serialize;
use serde_json::{json, Value};
use thiserror::Error;

use super::certificate::{self, CertificateConfig};
use super::modes::{self, ModesError};
use super::synthesis::{self, Gains, SynthesisConfig};
use crate::config::{overrides, validate, ConfigError, ScenarioFile};
use crate::core::{Scenario, Strategy};

/// |K| bounds of the grid.
pub const CODESIGN_GAIN_BOUNDS: [f64; 3] = [3.0, 6.0, 10.0];
/// |G| bounds of the grid.
pub const CODESIGN_OBSERVER_BOUNDS: [f64; 2] = [3.0, 6.0];
/// Controller decay targets (1/s; None: the largest the gain bound allows). A slower target
/// gives a different, less aggressive K inside the same bound.
pub const CODESIGN_DECAY_TARGETS: [Option<f64>; 3] = [None, Some(0.25), Some(0.5)];
/// Radar observer poles of the grid (only the observer strategy reads the radar observer, so
/// other strategies get the scenario's one pole set).
pub const CODESIGN_RADAR_POLES: [[f64; 3]; 2] = [[4.0, 5.0, 6.0], [8.0, 10.0, 12.0]];
/// Solve budget of the certificate search per grid point: a count, so that the chosen point
/// does not depend on the machine (the thesis presets' full searches take at most 141).
pub const CODESIGN_POINT_BUDGET_SOLVES: usize = 150;

/// Why a co-design could not run.
#[derive(Debug, Error)]
pub enum CoDesignError {
    /// The scenario is outside what the two-mode model covers, or its reduction failed.
    #[error(transparent)]
    Modes(#[from] ModesError),
    /// A candidate scenario (the base with a point's gains) does not validate.
    #[error(transparent)]
    Scenario(#[from] ConfigError),
}

/// One point of the co-design grid and its certified tolerance.
#[derive(Debug, Clone, Serialize)]
pub struct CoDesignPoint {
    /// Bound on |K|.
    pub gain_bound: f64,
    /// Bound on |G|.
    pub observer_gain_bound: f64,
    /// Controller decay target of the synthesis (None: maximised).
    pub decay_target: Option<f64>,
    /// Radar observer poles.
    pub radar_poles: [f64; 3],
    /// Synthesised K (None: synthesis failed).
    pub k: Option<[f64; 3]>,
    /// Synthesised G.
    pub g: Option<Vec<[f64; 3]>>,
    /// Controller decay rate reached (1/s).
    pub alpha: Option<f64>,
    /// Observer decay rate reached (1/s).
    pub observer_alpha: Option<f64>,
    /// Certified f_max at the frequency (0 when nothing was certified).
    pub f_max: f64,
    /// Tie-break: mean certified f_max over F = 0.01..1.
    pub mean_f_max: f64,
    /// Best certificate's gs (1/s).
    pub gamma_s: Option<f64>,
    /// Best certificate's ga (1/s).
    pub gamma_a: Option<f64>,
    /// Best certificate's mu.
    pub mu: Option<f64>,
    /// What happened ("certified (n solves)", or why not).
    pub outcome: String,
    /// Wall time of the point (ms).
    pub search_ms: f64,
}

impl CoDesignPoint {
    /// The point before anything was computed.
    fn new(
        gain_bound: f64,
        observer_gain_bound: f64,
        decay_target: Option<f64>,
        radar_poles: [f64; 3],
    ) -> Self {
        CoDesignPoint {
            gain_bound,
            observer_gain_bound,
            decay_target,
            radar_poles,
            k: None,
            g: None,
            alpha: None,
            observer_alpha: None,
            f_max: 0.0,
            mean_f_max: 0.0,
            gamma_s: None,
            gamma_a: None,
            mu: None,
            outcome: String::new(),
            search_ms: 0.0,
        }
    }

    /// Ranking: f_max at F, then mean f_max; ties (e.g. every point tolerating every pattern)
    /// go to the faster certified convergence in normal operation.
    fn key(&self) -> (f64, f64, f64) {
        (self.f_max, self.mean_f_max, self.gamma_s.unwrap_or(0.0))
    }

    /// Fills in the certificate search's result on `scn`.
    fn certify(
        &mut self,
        scn: &Scenario,
        ccfg: &CertificateConfig,
        frequency: f64,
    ) -> Result<(), ModesError> {
        let reduced = modes::extract(scn).and_then(|m| modes::reduce(&m))?;
        match certificate::search(&reduced, ccfg) {
            Err(e) => self.outcome = e.to_string(),
            Ok(rep) => {
                let c = rep.best();
                self.f_max = rep.boundary(&[frequency])[0][1];
                let all = certificate::default_frequencies();
                self.mean_f_max =
                    rep.boundary(&all).iter().map(|p| p[1]).sum::<f64>() / all.len() as f64;
                self.gamma_s = Some(c.gamma_s);
                self.gamma_a = Some(c.gamma_a);
                self.mu = Some(c.mu);
                self.outcome = format!(
                    "certified ({} solves{})",
                    rep.solves,
                    if rep.budget_exhausted {
                        ", budget hit"
                    } else {
                        ""
                    }
                );
            }
        }
        Ok(())
    }
}

/// The grid's result: every point, the best one with its candidate, the whole wall time.
#[derive(Debug, Clone)]
pub struct CoDesign<C> {
    /// Every grid point, in grid order.
    pub points: Vec<CoDesignPoint>,
    /// Index of the best certified point and its candidate (None: nothing certified).
    pub best: Option<(usize, C)>,
    /// Wall time of the whole co-design (s).
    pub search_s: f64,
}

impl<C> CoDesign<C> {
    /// The `gains.json` record of a co-design at `frequency` for `strategy`.
    pub fn record(&self, strategy: Strategy, frequency: f64) -> Value {
        json!({
            "mode": "maximize_tolerance",
            "strategy": strategy.name(),
            "frequency": frequency,
            "objective": "largest certified f_max(F), then mean f_max over F = 0.01..1, then the certified normal-mode rate gamma_s (per-vehicle block-diagonal certificate search per point)",
            "point_budget_solves": CODESIGN_POINT_BUDGET_SOLVES,
            "search_s": self.search_s,
            "best": self.best.as_ref().map(|(i, _)| *i),
            "points": self.points,
        })
    }
}

/// Every (|K| bound, |G| bound, decay target) of the grid.
fn knobs() -> impl Iterator<Item = (f64, f64, Option<f64>)> {
    CODESIGN_GAIN_BOUNDS.iter().flat_map(|&kb| {
        CODESIGN_OBSERVER_BOUNDS.iter().flat_map(move |&gb| {
            CODESIGN_DECAY_TARGETS
                .iter()
                .map(move |&alpha| (kb, gb, alpha))
        })
    })
}

/// The candidate of a grid point as a scenario file: `raw` (named `file` in errors) with the
/// point's gains and radar poles set through the one override mechanism, and validated.
pub fn file_candidate(
    raw: &ScenarioFile,
    file: &str,
    gains: &Gains,
    radar_poles: [f64; 3],
) -> Result<(Scenario, ScenarioFile), ConfigError> {
    let mut point = overrides::gain_overrides(&gains.k, &gains.g);
    let poles = radar_poles.iter().map(|&p| toml::Value::Float(p)).collect();
    point
        .set("controller.radar_poles", toml::Value::Array(poles))
        .and_then(|()| point.apply(raw))
        .map_err(|e| e.in_file(file))
        .and_then(|cand| validate(&cand, file).map(|s| (s, cand)))
}

/// Runs the co-design grid on `scn` at onset frequency `frequency` (> 0). `candidate` turns a
/// point's gains and radar poles into its scenario (and whatever the caller keeps of it, e.g.
/// the scenario file to write); `progress` sees each point when it is done.
pub fn co_design<C>(
    scn: &Scenario,
    frequency: f64,
    mut candidate: impl FnMut(&Gains, [f64; 3]) -> Result<(Scenario, C), ConfigError>,
    mut progress: impl FnMut(&CoDesignPoint),
) -> Result<CoDesign<C>, CoDesignError> {
    modes::check_supported(scn)?;
    let start = Instant::now();
    let ccfg = CertificateConfig {
        frequencies: vec![frequency],
        max_solves: CODESIGN_POINT_BUDGET_SOLVES,
        ..CertificateConfig::default()
    };
    let poles: Vec<[f64; 3]> = if scn.strategy == Strategy::Observer {
        CODESIGN_RADAR_POLES.to_vec()
    } else {
        vec![scn.radar_poles]
    };
    let h = scn.topology.h_matrix();
    let c = synthesis::output_matrix(scn);
    let mut points: Vec<CoDesignPoint> = Vec::new();
    let mut best: Option<(usize, C)> = None;
    for (kb, gb, alpha_target) in knobs() {
        let cfg = SynthesisConfig {
            gain_bound: kb,
            observer_gain_bound: gb,
            alpha: alpha_target,
            ..SynthesisConfig::default()
        };
        let gains = synthesis::synthesise(&h, &scn.taus, &c, &cfg);
        for &rp in &poles {
            let t0 = Instant::now();
            let mut point = CoDesignPoint::new(kb, gb, alpha_target, rp);
            match &gains {
                Err(e) => point.outcome = format!("synthesis failed: {e}"),
                Ok(g) => {
                    point.k = Some(g.k);
                    point.g = Some(g.g.clone());
                    point.alpha = Some(g.alpha);
                    point.observer_alpha = Some(g.observer_alpha);
                    let (s, cand) = candidate(g, rp)?;
                    point.certify(&s, &ccfg, frequency)?;
                    let better = best
                        .as_ref()
                        .is_none_or(|(i, _)| point.key() > points[*i].key());
                    if better && point.f_max > 0.0 {
                        best = Some((points.len(), cand));
                    }
                }
            }
            point.search_ms = t0.elapsed().as_secs_f64() * 1e3;
            progress(&point);
            points.push(point);
        }
    }
    Ok(CoDesign {
        points,
        best,
        search_s: start.elapsed().as_secs_f64(),
    })
}
