//! `platoon synth` and `platoon analyze`: gain synthesis and the DoS-tolerance certificate
//! (DESIGN section 5) as command-line shells over `platoon_emu::analysis`.

use anyhow::{Context, Result};
use nalgebra::DMatrix;
use platoon_emu::analysis::certificate::{
    self, Certificate, CertificateConfig, FullPConfig, FullPReport, SearchReport,
};
use platoon_emu::analysis::modes::{self, ModesError, Reduced};
use platoon_emu::analysis::synthesis::{self, SynthesisConfig};
use platoon_emu::config::{load_scenario_file, overrides, validate, ScenarioFile};
use platoon_emu::core::{Scenario, Strategy};
use platoon_emu::output::{self, plot};
use serde::Serialize;
use serde_json::json;
use std::path::Path;
use std::time::Instant;

use super::{parse_strategy, UserError};

/// Onset frequencies at which the summary compares strategies.
const REPORT_FREQUENCIES: [f64; 3] = [0.05, 0.2, 0.5];

/// Rows of a matrix as lists (row-major JSON).
fn rows(m: &DMatrix<f64>) -> Vec<Vec<f64>> {
    (0..m.nrows())
        .map(|i| m.row(i).iter().copied().collect())
        .collect()
}

fn c_matrix(scn: &Scenario) -> DMatrix<f64> {
    DMatrix::from_fn(scn.c_rows, 3, |i, j| scn.c[(i, j)])
}

/// `platoon synth`.
pub fn cmd_synth(
    scenario: &Path,
    out: &Path,
    gain_bound: Option<f64>,
    observer_gain_bound: Option<f64>,
    write_scenario: Option<&Path>,
    maximize_tolerance: bool,
    frequency: Option<f64>,
) -> Result<()> {
    let file = scenario.display().to_string();
    let mut raw = load_scenario_file(scenario)?;
    let scn = validate(&raw, &file)?;
    if maximize_tolerance {
        return co_design(
            scenario,
            &raw,
            &scn,
            out,
            frequency.unwrap_or(0.2),
            write_scenario,
        );
    }
    if frequency.is_some() {
        return Err(UserError("--frequency only applies with --maximize-tolerance".into()).into());
    }
    let mut cfg = SynthesisConfig::default();
    if let Some(b) = gain_bound {
        cfg.gain_bound = b;
    }
    if let Some(b) = observer_gain_bound {
        cfg.observer_gain_bound = b;
    }
    cfg.validate()
        .map_err(|e| UserError(format!("--gain-bound/--observer-gain-bound: {e}")))?;
    let gains = synthesis::synthesise(&scn.topology.h_matrix(), &scn.taus, &c_matrix(&scn), &cfg)
        .with_context(|| format!("synthesising gains for {file}"))?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let path = output::write_json(out, "gains.json", &gains)?;
    println!(
        "K = [{:.4}, {:.4}, {:.4}] (|K| {:.3} <= {}), decay alpha {:.3} 1/s",
        gains.k[0], gains.k[1], gains.k[2], gains.k_norm, gains.gain_bound, gains.alpha
    );
    for (n, g) in gains.g.iter().enumerate() {
        println!(
            "G[:, {n}] = [{:.4}, {:.4}, {:.4}] (|G| {:.3} <= {}), observer alpha {:.3} 1/s",
            g[0], g[1], g[2], gains.g_norm, gains.observer_gain_bound, gains.observer_alpha
        );
    }
    println!(
        "{} SDP solves, {} iterations, {:.1} ms; written {}",
        gains.solves,
        gains.iterations,
        gains.solve_ms,
        path.display()
    );
    if let Some(target) = write_scenario {
        set_gains(&mut raw, &gains)?;
        write_scenario_file(&raw, target)?;
    }
    Ok(())
}

/// Puts synthesised K and G into a scenario file's gains section.
fn set_gains(raw: &mut ScenarioFile, gains: &synthesis::Gains) -> Result<()> {
    Ok(overrides::set_gains(raw, &gains.k, &gains.g)?)
}

/// Writes a scenario file that must load again.
fn write_scenario_file(raw: &ScenarioFile, target: &Path) -> Result<()> {
    let text = overrides::scenario_text(raw, &target.display().to_string())?;
    if let Some(dir) = target.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    std::fs::write(target, text).with_context(|| format!("writing {}", target.display()))?;
    println!("scenario with these gains: {}", target.display());
    Ok(())
}

/// Grid of the co-design: |K| bounds, |G| bounds, radar poles (only the observer strategy
/// reads the radar observer, so other strategies get one pole set).
const CODESIGN_GAIN_BOUNDS: [f64; 3] = [3.0, 6.0, 10.0];
const CODESIGN_OBSERVER_BOUNDS: [f64; 2] = [3.0, 6.0];
/// Controller decay targets (1/s; None: the largest the gain bound allows). A slower target
/// gives a different, less aggressive K inside the same bound.
const CODESIGN_DECAY_TARGETS: [Option<f64>; 3] = [None, Some(0.25), Some(0.5)];
const CODESIGN_RADAR_POLES: [[f64; 3]; 2] = [[4.0, 5.0, 6.0], [8.0, 10.0, 12.0]];
/// Time budget of the certificate search per grid point (s).
const CODESIGN_POINT_BUDGET_S: f64 = 6.0;

/// One point of the co-design grid and its certified tolerance.
#[derive(Serialize)]
struct CoDesignPoint {
    gain_bound: f64,
    observer_gain_bound: f64,
    /// Controller decay target of the synthesis (None: maximised).
    decay_target: Option<f64>,
    radar_poles: [f64; 3],
    k: Option<[f64; 3]>,
    g: Option<Vec<[f64; 3]>>,
    alpha: Option<f64>,
    observer_alpha: Option<f64>,
    /// Certified f_max at the frequency (0 when nothing was certified).
    f_max: f64,
    /// Tie-break: mean certified f_max over F = 0.01..1.
    mean_f_max: f64,
    gamma_s: Option<f64>,
    gamma_a: Option<f64>,
    mu: Option<f64>,
    outcome: String,
    search_ms: f64,
}

/// `platoon synth --maximize-tolerance`: synthesis knobs chosen by the certified f_max at F.
fn co_design(
    scenario: &Path,
    raw: &ScenarioFile,
    scn: &Scenario,
    out: &Path,
    frequency: f64,
    write_scenario: Option<&Path>,
) -> Result<()> {
    if !(frequency.is_finite() && frequency > 0.0) {
        return Err(UserError(format!("--frequency = {frequency} must be positive")).into());
    }
    let file = scenario.display().to_string();
    modes::check_supported(scn).map_err(|e| modes_error(e, &file))?;
    let start = Instant::now();
    let ccfg = CertificateConfig {
        frequencies: vec![frequency],
        time_budget_s: CODESIGN_POINT_BUDGET_S,
        ..CertificateConfig::default()
    };
    let poles: Vec<[f64; 3]> = if scn.strategy == Strategy::Observer {
        CODESIGN_RADAR_POLES.to_vec()
    } else {
        vec![scn.radar_poles]
    };
    let mut points: Vec<CoDesignPoint> = Vec::new();
    let mut best: Option<(usize, ScenarioFile)> = None;
    let knobs = CODESIGN_GAIN_BOUNDS.iter().flat_map(|&kb| {
        CODESIGN_OBSERVER_BOUNDS.iter().flat_map(move |&gb| {
            CODESIGN_DECAY_TARGETS
                .iter()
                .map(move |&alpha| (kb, gb, alpha))
        })
    });
    for (kb, gb, alpha_target) in knobs {
        {
            let cfg = SynthesisConfig {
                gain_bound: kb,
                observer_gain_bound: gb,
                alpha: alpha_target,
                ..SynthesisConfig::default()
            };
            let gains =
                synthesis::synthesise(&scn.topology.h_matrix(), &scn.taus, &c_matrix(scn), &cfg);
            for &rp in &poles {
                let t0 = Instant::now();
                let mut point = CoDesignPoint {
                    gain_bound: kb,
                    observer_gain_bound: gb,
                    decay_target: alpha_target,
                    radar_poles: rp,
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
                };
                match &gains {
                    Err(e) => point.outcome = format!("synthesis failed: {e}"),
                    Ok(g) => {
                        point.k = Some(g.k);
                        point.g = Some(g.g.clone());
                        point.alpha = Some(g.alpha);
                        point.observer_alpha = Some(g.observer_alpha);
                        let mut cand = raw.clone();
                        set_gains(&mut cand, g)?;
                        cand.controller.radar_poles = Some(rp.to_vec());
                        let s = validate(&cand, &file)?;
                        let reduced = modes::extract(&s)
                            .and_then(|m| modes::reduce(&m))
                            .map_err(|e| modes_error(e, &file))?;
                        match certificate::search(&reduced, &ccfg) {
                            Err(e) => point.outcome = e.to_string(),
                            Ok(rep) => {
                                let c = rep.best();
                                point.f_max = rep.envelope(&[frequency])[0][1];
                                let all = certificate::default_frequencies();
                                point.mean_f_max =
                                    rep.envelope(&all).iter().map(|p| p[1]).sum::<f64>()
                                        / all.len() as f64;
                                point.gamma_s = Some(c.gamma_s);
                                point.gamma_a = Some(c.gamma_a);
                                point.mu = Some(c.mu);
                                point.outcome = format!(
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
                        // Ties (e.g. every point tolerating every pattern) go to the
                        // faster certified convergence in normal operation.
                        let key =
                            |p: &CoDesignPoint| (p.f_max, p.mean_f_max, p.gamma_s.unwrap_or(0.0));
                        let better = best
                            .as_ref()
                            .is_none_or(|(i, _)| key(&point) > key(&points[*i]));
                        if better && point.f_max > 0.0 {
                            best = Some((points.len(), cand));
                        }
                    }
                }
                point.search_ms = t0.elapsed().as_secs_f64() * 1e3;
                println!(
                    "|K| <= {kb:4}, |G| <= {gb:4}, decay {}, radar poles {rp:?}: f_max({frequency}) = {:.3}, mean f_max {:.3}, gs {} ({}, {:.1} s)",
                    alpha_target.map_or("max".to_string(), |a| format!("{a}")),
                    point.f_max,
                    point.mean_f_max,
                    point.gamma_s.map_or("-".to_string(), |g| format!("{g:.3}")),
                    point.outcome,
                    point.search_ms / 1e3
                );
                points.push(point);
            }
        }
    }
    let total_s = start.elapsed().as_secs_f64();
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let best_idx = best.as_ref().map(|(i, _)| *i);
    let path = output::write_json(
        out,
        "gains.json",
        &json!({
            "mode": "maximize_tolerance",
            "strategy": scn.strategy.name(),
            "frequency": frequency,
            "objective": "largest certified f_max(F), then mean f_max over F = 0.01..1, then the certified normal-mode rate gamma_s (per-vehicle block-diagonal certificate search per point)",
            "point_budget_s": CODESIGN_POINT_BUDGET_S,
            "search_s": total_s,
            "best": best_idx,
            "points": points,
        }),
    )?;
    match &best {
        None => println!(
            "no grid point was certified at F = {frequency} ({} points, {total_s:.1} s); written {}",
            points.len(),
            path.display()
        ),
        Some((i, cand)) => {
            let p = &points[*i];
            println!(
                "best: |K| <= {}, |G| <= {}, decay {}, radar poles {:?}: f_max({frequency}) = {:.3}, gs {}; {} points in {total_s:.1} s; written {}",
                p.gain_bound,
                p.observer_gain_bound,
                p.decay_target.map_or("max".to_string(), |a| format!("{a}")),
                p.radar_poles,
                p.f_max,
                p.gamma_s.map_or("-".to_string(), |g| format!("{g:.3}")),
                points.len(),
                path.display()
            );
            if let Some(target) = write_scenario {
                write_scenario_file(cand, target)?;
            }
        }
    }
    Ok(())
}

/// Unsupported settings are the user's to change: exit code 2.
fn modes_error(e: ModesError, file: &str) -> anyhow::Error {
    match e {
        ModesError::StaleAfter(_)
        | ModesError::BeaconPeriod(_)
        | ModesError::Saturation { .. }
        | ModesError::PartialTargets(_)
        | ModesError::RadarRange(_) => UserError(format!("{file}: {e}")).into(),
        other => anyhow::Error::new(other).context(format!("mode matrices of {file}")),
    }
}

/// One strategy's analysis result.
struct Analysed {
    reduced: Reduced,
    report: SearchReport,
    /// The dense single-P attempt (run when the attacked mode is Schur stable).
    full_p: Option<FullPReport>,
    extract_ms: f64,
}

fn analyse(scn: &Scenario, file: &str, cfg: &CertificateConfig, full_p: bool) -> Result<Analysed> {
    let t0 = Instant::now();
    let model = modes::extract(scn).map_err(|e| modes_error(e, file))?;
    let reduced = modes::reduce(&model).map_err(|e| modes_error(e, file))?;
    let extract_ms = t0.elapsed().as_secs_f64() * 1e3;
    let mut report = certificate::search(&reduced, cfg)
        .with_context(|| format!("certifying strategy {} of {file}", scn.strategy.name()))?;
    // One P for both modes needs Ma Schur stable; the dense P costs minutes at n = 54, so it
    // runs only when asked for.
    let full_p = if full_p && report.rho_attacked < 1.0 {
        let f = certificate::single_p_full(&reduced, cfg, &FullPConfig::default())
            .with_context(|| format!("full-P attempt for {} of {file}", scn.strategy.name()))?;
        certificate::merge_full_p(&mut report, &f, &cfg.frequencies);
        Some(f)
    } else {
        None
    };
    Ok(Analysed {
        reduced,
        report,
        full_p,
        extract_ms,
    })
}

#[derive(Serialize)]
struct CertificateSummary {
    gamma_s: f64,
    gamma_a: f64,
    mu: f64,
    single_p: bool,
    f_max_at: Vec<[f64; 2]>,
}

fn certificate_json(scn: &Scenario, a: &Analysed, cfg: &CertificateConfig) -> serde_json::Value {
    let rep = &a.report;
    let best: &Certificate = rep.best();
    let stats = scn.attack.stats(scn.timing.duration);
    let others: Vec<CertificateSummary> = rep
        .certificates
        .iter()
        .map(|c| CertificateSummary {
            gamma_s: c.gamma_s,
            gamma_a: c.gamma_a,
            mu: c.mu,
            single_p: c.single_p,
            f_max_at: REPORT_FREQUENCIES
                .iter()
                .map(|&f| [f, c.f_max(f)])
                .collect(),
        })
        .collect();
    json!({
        "strategy": rep.strategy.name(),
        "control_dt": rep.control_dt,
        "gamma_s": best.gamma_s,
        "gamma_a": best.gamma_a,
        "mu": best.mu,
        "delta_star": best.delta_star,
        "max_fraction": best.max_fraction(),
        "max_frequency": best.max_frequency(),
        "boundary": rep.boundary(&cfg.frequencies),
        "condition": "-gamma_s (1 - f) + gamma_a f + (2 ln mu + |gamma_s + gamma_a| delta_star) F < 0",
        "rates_are_of": "V = z' P z (quadratic forms), per second; T = control_dt",
        "single_p": best.single_p,
        "single_p_found": rep.single_p_found,
        "thesis_form": REPORT_FREQUENCIES
            .iter()
            .chain(std::iter::once(&stats.frequency))
            .map(|&f| best.thesis_form(f))
            .collect::<Vec<_>>(),
        "scenario_attack": stats,
        "scenario_attack_admissible": best.admissible(stats.frequency, stats.fraction),
        "envelope": rep.envelope(&cfg.frequencies),
        "certificates": others,
        "verification": best.verification,
        "reduced_dim": a.reduced.dim(),
        "stacked_dim": a.reduced.full_dim,
        "blocks": a.reduced.blocks,
        "rho_normal": rep.rho_normal,
        "rho_attacked": rep.rho_attacked,
        "gamma_s_sup": rep.gamma_s_sup,
        "gamma_a_inf": rep.gamma_a_inf,
        "p_structure": if a.full_p.as_ref().and_then(|f| f.certificate.as_ref()) == Some(best) {
            "dense (single full P, verified on the exactly balanced pair)"
        } else {
            "per-vehicle block diagonal"
        },
        "method": rep.method,
        "full_p": a.full_p,
        "search": {
            "solves": rep.solves,
            "search_ms": rep.search_ms,
            "extract_ms": a.extract_ms,
            "budget_exhausted": rep.budget_exhausted,
            "attempts": rep.attempts,
            "config": cfg,
        },
        "coordinates": if best.coordinate_scale_log2.is_empty() {
            "the reduced state z"
        } else {
            "the reduced state scaled by D = diag(2^coordinate_scale_log2): w = D^-1 z, Ms = D^-1 Ms_z D (exact)"
        },
        "coordinate_scale_log2": best.coordinate_scale_log2,
        "Ms": rows(&best.in_coordinates(&a.reduced.normal)),
        "Ma": rows(&best.in_coordinates(&a.reduced.attacked)),
        "Ps": rows(&best.ps),
        "Pa": rows(&best.pa),
    })
}

fn sign_check_json(scn: &Scenario) -> Result<serde_json::Value> {
    let n = scn.followers();
    let thesis = synthesis::check_thesis_signs(n).context("checking the thesis's gains")?;
    let g = [scn.g[(0, 0)], scn.g[(1, 0)], scn.g[(2, 0)]];
    let c = [scn.c[(0, 0)], scn.c[(0, 1)], scn.c[(0, 2)]];
    let k = [scn.k[0], scn.k[1], scn.k[2]];
    let own = synthesis::check_gain_signs(scn.taus[0], &scn.topology.h_matrix(), k, g, c)
        .context("checking the scenario's gains")?;
    Ok(json!({
        "explanation": "The thesis prints B = [0, 0, -1/tau] and G_ob = -[1.2247, 2.6814, 1.3229]. \
            With B = -1/tau its K is destabilising (every A + lambda B K has an eigenvalue with \
            positive real part); with B = +1/tau (the physical engine lag) K = [-2.7386, -5.3068, \
            -2.7725] stabilises every block. Its observer gain as printed makes A - G C unstable; \
            the negated G is stable. So the printed B and G both carry a sign slip; this tool uses \
            B = +1/tau and G = [1.2247, 2.6814, 1.3229] (DESIGN section 3). The readings below give \
            the eigenvalues under both signs.",
        "thesis_gains": thesis,
        "scenario_gains": own,
    }))
}

fn tolerance_panel(
    results: &[(Strategy, &Analysed)],
    scn: &Scenario,
    cfg: &CertificateConfig,
) -> plot::Panel {
    let mut series: Vec<plot::Series> = results
        .iter()
        // The best certificate's region (the `boundary` campaigns check). The union of all
        // verified regions (`envelope`) is valid too, but its low-F gains come from mu >> 1
        // certificates whose decay there is so slow that finite runs do not show it.
        .map(|(s, a)| plot::Series {
            label: format!("{} (mu {})", s.name(), a.report.best().mu),
            points: a
                .report
                .boundary(&cfg.frequencies)
                .iter()
                .map(|p| (p[0], p[1]))
                .collect(),
        })
        .collect();
    let stats = scn.attack.stats(scn.timing.duration);
    let (x, y) = (stats.frequency, stats.fraction);
    let (dx, dy) = (0.02, 0.03);
    series.push(plot::Series {
        label: format!("scenario ({x:.2}, {y:.2})"),
        points: vec![
            (x - dx, y),
            (x + dx, y),
            (f64::NAN, f64::NAN),
            (x, y - dy),
            (x, y + dy),
        ],
    });
    plot::Panel {
        title: format!("{}: certified DoS tolerance", scn.name),
        x_label: "onset frequency F (1/s)".into(),
        y_label: "attack fraction f (admissible below the line)".into(),
        series,
        y_range: Some((0.0, 1.0)),
        ..plot::Panel::default()
    }
}

/// `platoon analyze`.
pub fn cmd_analyze(
    scenario: &Path,
    strategy: Option<&str>,
    out: &Path,
    full_p: bool,
) -> Result<()> {
    let file = scenario.display().to_string();
    let scn = validate(&load_scenario_file(scenario)?, &file)?;
    let strategies: Vec<Strategy> = match strategy {
        None => vec![scn.strategy],
        Some("all") => Strategy::ALL.to_vec(),
        Some(list) => list
            .split(',')
            .map(|s| parse_strategy(s.trim()))
            .collect::<Result<_>>()?,
    };
    modes::check_supported(&scn.with_strategy(strategies[0])).map_err(|e| modes_error(e, &file))?;
    let cfg = CertificateConfig::default();
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let mut done: Vec<(Strategy, Analysed)> = Vec::new();
    let mut uncertified: Vec<String> = Vec::new();
    for &s in &strategies {
        let a = match analyse(&scn.with_strategy(s), &file, &cfg, full_p) {
            Ok(a) => a,
            // With several strategies, one that cannot be certified does not hide the others.
            Err(e)
                if strategies.len() > 1
                    && e.downcast_ref::<certificate::CertificateError>()
                        .is_some_and(|c| {
                            matches!(
                                c,
                                certificate::CertificateError::Uncertifiable { .. }
                                    | certificate::CertificateError::NormalUnstable { .. }
                            )
                        }) =>
            {
                println!("{:8} not certified: {e:#}", s.name());
                uncertified.push(s.name().to_string());
                continue;
            }
            Err(e) => return Err(e),
        };
        let name = if strategies.len() == 1 {
            "certificate.json".to_string()
        } else {
            format!("certificate_{}.json", s.name())
        };
        let path = output::write_json(out, &name, &certificate_json(&scn, &a, &cfg))?;
        let b = a.report.best();
        let at: Vec<String> = REPORT_FREQUENCIES
            .iter()
            .map(|&f| format!("f_max({f}) = {:.3}", b.f_max(f)))
            .collect();
        println!(
            "{:8} reduced state {:3} ({} stacked), gs {:.3}, ga {:+.3}, mu {}: {}; mu = 1 {}{}; {} solves in {:.1} s{} -> {}",
            s.name(),
            a.reduced.dim(),
            a.reduced.full_dim,
            b.gamma_s,
            b.gamma_a,
            b.mu,
            at.join(", "),
            if a.report.single_p_found { "found" } else { "not found" },
            match &a.full_p {
                None => String::new(),
                Some(f) => format!(
                    " (full-P attempt {:.1} s: {})",
                    f.search_ms / 1e3,
                    f.attempts
                        .iter()
                        .map(|t| format!("gs {:.2} ga {:+.2} {} {:.1} s", t.gamma_s, t.gamma_a, t.outcome, t.solve_ms / 1e3))
                        .collect::<Vec<_>>()
                        .join("; ")
                ),
            },
            a.report.solves,
            a.report.search_ms / 1e3,
            if a.report.budget_exhausted { " (time budget hit: coarse search)" } else { "" },
            path.display()
        );
        done.push((s, a));
    }
    let signs = output::write_json(out, "sign_check.json", &sign_check_json(&scn)?)?;
    if !done.is_empty() {
        let refs: Vec<(Strategy, &Analysed)> = done.iter().map(|(s, a)| (*s, a)).collect();
        let svg = plot::render(&[tolerance_panel(&refs, &scn, &cfg)]);
        let fig = output::write_text(out, "tolerance.svg", &svg)?;
        println!("figure {}; sign check {}", fig.display(), signs.display());
    }
    if uncertified.is_empty() {
        Ok(())
    } else {
        anyhow::bail!(
            "no certificate for {} of {file} (the others are written)",
            uncertified.join(", ")
        )
    }
}
