//! `platoon synth` and `platoon analyze`: gain synthesis and the DoS-tolerance certificate
//! (docs/analysis.md) as command-line shells over `platoon_emu::analysis`.

use anyhow::{Context, Result};
use platoon_emu::analysis::certificate::safety::{
    class_bound, largest_accel, safety_bound_with, CoveredStart, FollowerDone, NoSafetyBound,
    SafetyBound, SafetyClass, SafetyConfig,
};
use platoon_emu::analysis::certificate::{
    self, Analysis, AnalysisError, CertificateConfig, REPORT_FREQUENCIES,
};
use platoon_emu::analysis::codesign::{self, CoDesignError, CoDesignPoint};
use platoon_emu::analysis::modes::{self, ModesError};
use platoon_emu::analysis::side_by_side::side_by_side;
use platoon_emu::analysis::synthesis::{self, SynthesisConfig};
use platoon_emu::config::{
    effective_scenario, effective_text, overrides, Overrides, RunOverrides, ScenarioFile,
};
use platoon_emu::core::{Scenario, Strategy};
use platoon_emu::output::tolerance_figure::{self, ToleranceFigure};
use platoon_emu::output::{self, Provenance, RunOrigin, Stamped};
use serde_json::json;
use std::ops::ControlFlow;
use std::path::Path;

use super::{parse_strategy, UserError};

/// What `platoon synth` was asked to do.
pub struct SynthRequest<'a> {
    /// Scenario file.
    pub scenario: &'a Path,
    /// `--set`, `--seed`, `--duration`.
    pub set: &'a Overrides,
    /// Output folder.
    pub out: &'a Path,
    /// Bound on |K|.
    pub gain_bound: Option<f64>,
    /// Bound on |G|.
    pub observer_gain_bound: Option<f64>,
    /// Also write the scenario with the gains here.
    pub write_scenario: Option<&'a Path>,
    /// Co-design for DoS tolerance instead.
    pub maximize_tolerance: bool,
    /// Onset frequency of the co-design objective.
    pub frequency: Option<f64>,
}

/// `platoon synth`.
pub fn cmd_synth(req: &SynthRequest) -> Result<()> {
    let &SynthRequest {
        scenario,
        set,
        out,
        gain_bound,
        observer_gain_bound,
        write_scenario,
        maximize_tolerance,
        frequency,
    } = req;
    let file = scenario.display().to_string();
    let (mut raw, scn) = effective_scenario(scenario, &RunOverrides::with_set(set.clone()))?;
    let origin = origin_of(&raw, scenario)?;
    if maximize_tolerance {
        return co_design(
            scenario,
            &raw,
            &scn,
            out,
            frequency.unwrap_or(0.2),
            write_scenario,
            &origin,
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
    let gains = synthesis::synthesise(
        &scn.topology.h_matrix(),
        &scn.taus,
        &synthesis::output_matrix(&scn),
        &cfg,
    )
    .with_context(|| format!("synthesising gains for {file}"))?;
    let path = write_stamped(out, "gains.json", &gains, &origin)?;
    outln!(
        "K = [{:.4}, {:.4}, {:.4}] (|K| {:.3} <= {}), decay alpha {:.3} 1/s",
        gains.k[0],
        gains.k[1],
        gains.k[2],
        gains.k_norm,
        gains.gain_bound,
        gains.alpha
    );
    for (n, g) in gains.g.iter().enumerate() {
        outln!(
            "G[:, {n}] = [{:.4}, {:.4}, {:.4}] (|G| {:.3} <= {}), observer alpha {:.3} 1/s",
            g[0],
            g[1],
            g[2],
            gains.g_norm,
            gains.observer_gain_bound,
            gains.observer_alpha
        );
    }
    outln!(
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

/// The effective scenario of `raw` (read from `scenario`) and the command's provenance.
fn origin_of(raw: &ScenarioFile, scenario: &Path) -> Result<RunOrigin> {
    Ok(RunOrigin {
        scenario_toml: effective_text(raw, &scenario.display().to_string())?,
        provenance: Provenance::capture(Some(scenario))?,
    })
}

/// Replaces `out` as a whole (staged next to it) with its `scenario.toml` and `name`: `body`
/// followed by the provenance keys; returns the final path of `name`.
fn write_stamped<T: serde::Serialize>(
    out: &Path,
    name: &str,
    body: &T,
    origin: &RunOrigin,
) -> Result<std::path::PathBuf> {
    let staging = output::Staging::begin(out).map_err(crate::output_error)?;
    let written = (|| -> Result<()> {
        output::write_scenario(staging.path(), &origin.scenario_toml)?;
        let stamped = Stamped {
            body,
            provenance: &origin.provenance,
        };
        output::write_json(staging.path(), name, &stamped)?;
        Ok(())
    })();
    crate::settle(staging, out, written)?;
    Ok(out.join(name))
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
    outln!("scenario with these gains: {}", target.display());
    Ok(())
}

/// `platoon synth --maximize-tolerance`: synthesis knobs chosen by the certified f_max at F.
fn co_design(
    scenario: &Path,
    raw: &ScenarioFile,
    scn: &Scenario,
    out: &Path,
    frequency: f64,
    write_scenario: Option<&Path>,
    origin: &RunOrigin,
) -> Result<()> {
    if !(frequency.is_finite() && frequency > 0.0) {
        return Err(UserError(format!("--frequency = {frequency} must be positive")).into());
    }
    let file = scenario.display().to_string();
    let candidate = |g: &synthesis::Gains, rp| codesign::file_candidate(raw, &file, g, rp);
    let progress = |p: &CoDesignPoint| print_point(p, frequency);
    let design = match codesign::co_design(scn, frequency, candidate, progress) {
        Ok(d) => d,
        Err(CoDesignError::Modes(e)) => return Err(modes_error(e, &file)),
        Err(e) => return Err(e.into()),
    };
    let record = design.record(scn.strategy, frequency);
    let path = write_stamped(out, "gains.json", &record, origin)?;
    let total_s = design.search_s;
    let points = &design.points;
    match &design.best {
        None => outln!(
            "no grid point was certified at F = {frequency} ({} points, {total_s:.1} s); written {}",
            points.len(),
            path.display()
        ),
        Some((i, cand)) => {
            let p = &points[*i];
            outln!(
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

/// One co-design point's line.
fn print_point(point: &CoDesignPoint, frequency: f64) {
    outln!(
        "|K| <= {:4}, |G| <= {:4}, decay {}, radar poles {:?}: f_max({frequency}) = {:.3}, mean f_max {:.3}, gs {} ({}, {:.1} s)",
        point.gain_bound,
        point.observer_gain_bound,
        point.decay_target.map_or("max".to_string(), |a| format!("{a}")),
        point.radar_poles,
        point.f_max,
        point.mean_f_max,
        point.gamma_s.map_or("-".to_string(), |g| format!("{g:.3}")),
        point.outcome,
        point.search_ms / 1e3
    );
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

/// One strategy's analysis, its errors in the words of the command line.
fn analyse(scn: &Scenario, file: &str, cfg: &CertificateConfig, full_p: bool) -> Result<Analysis> {
    certificate::analyse(scn, cfg, full_p).map_err(|e| match e {
        AnalysisError::Modes(e) => modes_error(e, file),
        AnalysisError::Search { strategy, source } => {
            anyhow::Error::new(source).context(format!("certifying strategy {strategy} of {file}"))
        }
        AnalysisError::Refute { strategy, source } => {
            anyhow::Error::new(source).context(format!("periodic patterns of {strategy} of {file}"))
        }
        AnalysisError::FullP { strategy, source } => {
            anyhow::Error::new(source).context(format!("full-P attempt for {strategy} of {file}"))
        }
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
            B = +1/tau and G = [1.2247, 2.6814, 1.3229] (docs/model.md, section 'Where the thesis slips'). The readings below give \
            the eigenvalues under both signs.",
        "thesis_gains": thesis,
        "scenario_gains": own,
    }))
}

/// What `tolerance.svg` shows: each certified strategy's certified region (the union of its
/// verified certificates) and, where smaller, its best single certificate's; the uncertified
/// ones by name; the scenario's attack.
fn tolerance_figure(
    results: &[(Strategy, &Analysis)],
    uncertified: &[String],
    scn: &Scenario,
    cfg: &CertificateConfig,
) -> ToleranceFigure {
    let stats = scn.attack.stats(scn.timing.duration);
    let line = |p: Vec<[f64; 2]>| p.iter().map(|q| (q[0], q[1])).collect::<Vec<_>>();
    let mut best_single = Vec::new();
    let mut boundaries = Vec::new();
    let mut not_tolerated = Vec::new();
    for (s, a) in results {
        let (union, best) = (
            a.report.boundary(&cfg.frequencies),
            a.report.best_single(&cfg.frequencies),
        );
        let members = a.report.union_members(&cfg.frequencies).len();
        if union != best {
            best_single.push((
                format!("{} best single (mu {})", s.name(), a.report.best().mu),
                line(best),
            ));
        }
        // One member is the best single certificate itself: name its mu as before.
        let label = if members <= 1 {
            format!("{} (mu {})", s.name(), a.report.best().mu)
        } else {
            format!("{} (union of {members} certificates)", s.name())
        };
        boundaries.push((label, line(union)));
        let diverging: Vec<(f64, f64)> = a
            .refutation
            .not_tolerated
            .iter()
            .map(|p| (p.frequency, p.fraction))
            .collect();
        if !diverging.is_empty() {
            not_tolerated.push((format!("{} diverges above", s.name()), diverging));
        }
    }
    ToleranceFigure {
        scenario: scn.name.clone(),
        boundaries,
        not_tolerated,
        best_single,
        uncertified: uncertified.to_vec(),
        attack: (stats.frequency, stats.fraction),
    }
}

/// The strategies `--strategy` names (none: the scenario's own).
fn strategies_of(strategy: Option<&str>, scn: &Scenario) -> Result<Vec<Strategy>> {
    match strategy {
        None => Ok(vec![scn.strategy]),
        Some("all") => Ok(Strategy::ALL.to_vec()),
        Some(list) => list.split(',').map(|s| parse_strategy(s.trim())).collect(),
    }
}

/// Whether an analysis error only means "this strategy has no certificate".
fn is_uncertified(e: &anyhow::Error) -> bool {
    e.downcast_ref::<certificate::CertificateError>()
        .is_some_and(|c| {
            matches!(
                c,
                certificate::CertificateError::Uncertifiable { .. }
                    | certificate::CertificateError::NormalUnstable { .. }
            )
        })
}

/// One analysed strategy's summary lines: the best single certificate, then the union.
fn print_analysis(s: Strategy, a: &Analysis, path: &Path, frequencies: &[f64]) {
    let b = a.report.best();
    let at: Vec<String> = REPORT_FREQUENCIES
        .iter()
        .map(|&f| format!("f_max({f}) = {:.3}", b.f_max(f)))
        .collect();
    let full_p = match &a.full_p {
        None => String::new(),
        Some(f) => format!(
            " (full-P attempt {:.1} s: {})",
            f.search_ms / 1e3,
            f.attempts
                .iter()
                .map(|t| format!(
                    "gs {:.2} ga {:+.2} {} {:.1} s",
                    t.gamma_s,
                    t.gamma_a,
                    t.outcome,
                    t.solve_ms / 1e3
                ))
                .collect::<Vec<_>>()
                .join("; ")
        ),
    };
    outln!(
        "{:8} reduced state {:3} ({} stacked), best single: gs {:.3}, ga {:+.3}, mu {}: {}; mu = 1 {}{}; {} solves in {:.1} s{} -> {}",
        s.name(),
        a.reduced.dim(),
        a.reduced.full_dim,
        b.gamma_s,
        b.gamma_a,
        b.mu,
        at.join(", "),
        if a.report.single_p_found { "found" } else { "not found" },
        full_p,
        a.report.solves,
        a.report.search_ms / 1e3,
        if a.report.budget_exhausted { " (solve budget hit: coarse search)" } else { "" },
        path.display()
    );
    print_union(a, frequencies);
}

/// The certified region's line: the union's f_max at the report frequencies, each with the
/// certificate giving it (members counted over `frequencies`, those of the file).
fn print_union(a: &Analysis, frequencies: &[f64]) {
    let rep = &a.report;
    let at: Vec<String> = rep
        .union(&REPORT_FREQUENCIES)
        .iter()
        .map(|p| match p.source.map(|i| &rep.certificates[i]) {
            Some(c) => format!(
                "f_max({}) = {:.3} (gs {:.3}, ga {:+.3}, mu {}{})",
                p.frequency,
                p.f_max,
                c.gamma_s,
                c.gamma_a,
                format!("{:.3}", c.mu)
                    .trim_end_matches('0')
                    .trim_end_matches('.'),
                if c.window.is_some() {
                    ", window gain"
                } else {
                    ""
                }
            ),
            None => format!("f_max({}) = 0", p.frequency),
        })
        .collect();
    outln!(
        "{:8} certified region (union of {} of {} verified certificates): {}",
        "",
        rep.union_members(frequencies).len(),
        rep.certificates.len(),
        at.join(", ")
    );
    print_gap(a);
}

/// The gap between the certified region and the smallest fraction at which a periodic
/// pattern provably diverges, at the report frequencies.
fn print_gap(a: &Analysis) {
    let r = &a.refutation;
    let at: Vec<String> = a
        .report
        .union(&REPORT_FREQUENCIES)
        .iter()
        .map(|p| match r.at(p.frequency) {
            Some(n) => format!(
                "F = {}: certified f <= {:.3}, diverges at f = {:.3} ({} of {} steps attacked)",
                p.frequency, p.f_max, n.fraction, n.attacked, n.period
            ),
            None => format!(
                "F = {}: certified f <= {:.3}, no periodic pattern diverges",
                p.frequency, p.f_max
            ),
        })
        .collect();
    outln!(
        "{:8} gap to divergence: {}; {} period maps in {:.1} s{}",
        "",
        at.join("; "),
        r.evaluations,
        r.refute_ms / 1e3,
        if r.budget_exhausted {
            " (budget hit)"
        } else {
            ""
        }
    );
}

/// `--accel-bound`: a value in m/s^2, or `profile` (the scenario profile's largest |accel|).
fn parse_accel_bound(text: &str, scn: &Scenario) -> Result<f64> {
    if text == "profile" {
        return Ok(largest_accel(scn));
    }
    match text.parse::<f64>() {
        Ok(b) if b.is_finite() && b >= 0.0 => Ok(b),
        _ => Err(UserError(format!(
            "--accel-bound = {text}: needs a finite number >= 0 (m/s^2)"
        ))
        .into()),
    }
}

/// One strategy's certified peak bound: the `safety` value of certificate.json and its line.
/// Over every DoS pattern when one quadratic function serves both modes; otherwise (an
/// unstable mode) over the class of the scenario's own DoS windows, from the analysis's
/// verified certificates.
fn safety_of(
    scn: &Scenario,
    analysis: &Analysis,
    accel_bound: f64,
    file: &str,
) -> Result<(serde_json::Value, String)> {
    let cfg = SafetyConfig::new(accel_bound);
    let name = scn.strategy.name();
    // Six followers take minutes: one line per follower as it is bounded.
    let started = std::time::Instant::now();
    let progress = |d: FollowerDone| {
        eprintln!(
            "{name}: safety: follower {} of {}: |e| <= {:.2} m ({} states; {} solves, {} iterations, {:.1} s so far)",
            d.follower,
            d.of,
            d.forced,
            d.states,
            d.solves,
            d.iterations,
            started.elapsed().as_secs_f64()
        )
    };
    let found = safety_bound_with(scn, &cfg, progress)
        .with_context(|| format!("peak bound for {name} of {file}"))?;
    let bound = match found {
        Ok(b) => b,
        Err(every) => {
            let class = class_bound(scn, &cfg, &analysis.report.certificates)
                .with_context(|| format!("class peak bound for {name} of {file}"))?;
            match class {
                Ok(b) => return class_line(name, &b, &every),
                Err(none) => {
                    let line = format!(
                        "{name}: no finite peak bound with |a0| <= {accel_bound} m/s²: not for every DoS pattern ({}); not for the class of the scenario's windows ({})",
                        every.reason, none.reason
                    );
                    let v = json!({"accel_bound": accel_bound, "class": "any", "none": every.reason,
                        "class_none": none.reason, "solves": every.solves,
                        "method": "invariant ellipsoid, one P for both modes; switched certificate's V bound with an input-to-state term"});
                    return Ok((v, line));
                }
            }
        }
    };
    let (forced, min_gap) = (bound.largest_forced(), bound.smallest_gap());
    let verdict = if min_gap > 0.0 {
        "a platoon in formation cannot collide under any DoS pattern"
    } else {
        "finite but not useful: the certified bound does not keep every gap positive under every DoS pattern"
    };
    let reached: Vec<f64> = bound
        .worst_case_found
        .iter()
        .map(|w| w.spacing_error)
        .collect();
    let line = format!(
        "{name}: {verdict} while |a0| <= {accel_bound} m/s²: |e_i| <= {forced:.2} m, min gap >= {min_gap:.2} m (per follower {:.2?} m; from the scenario's start {:.2?} m; runs that exist reach {reached:.2?} m; {} solves in {:.1} s)",
        bound.forced_max_spacing_error,
        bound.max_spacing_error,
        bound.solves,
        bound.solve_ms / 1e3
    );
    Ok((serde_json::to_value(&bound)?, line))
}

/// Values in scientific notation, comma-separated.
fn sci(values: &[f64]) -> String {
    values
        .iter()
        .map(|v| format!("{v:.3e}"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// The `safety` value and line of a bound over the class of the scenario's windows.
fn class_line(
    name: &str,
    bound: &SafetyBound,
    every: &NoSafetyBound,
) -> Result<(serde_json::Value, String)> {
    let SafetyClass::Point(p) = bound.class else {
        anyhow::bail!("a class bound without its point");
    };
    let (forced, min_gap) = (bound.largest_forced(), bound.smallest_gap());
    let verdict = if min_gap > 0.0 {
        "a platoon in formation cannot collide under any DoS pattern of the class"
    } else {
        "finite but not useful: the certified bound does not keep every gap positive in the class"
    };
    let line = format!(
        "{name}: no bound for every DoS pattern ({}); for the class of the scenario's windows (F {:.4}/s, f {:.3}, eta {:.2}, T0 {:.2} s): {verdict} while |a0| <= {} m/s²: |e_i| <= {forced:.3e} m, min gap >= {min_gap:.3e} m (per follower [{}] m; from the scenario's start [{}] m)",
        every.reason,
        p.frequency,
        p.fraction,
        p.eta,
        p.t0,
        bound.accel_bound,
        sci(&bound.forced_max_spacing_error),
        sci(&bound.max_spacing_error),
    );
    let mut v = serde_json::to_value(bound)?;
    if let Some(m) = v.as_object_mut() {
        m.insert("any_none".into(), json!(every.reason));
    }
    Ok((v, line))
}

/// `platoon analyze`.
pub fn cmd_analyze(
    scenario: &Path,
    strategy: Option<&str>,
    out: &Path,
    (full_p, accel_bound): (bool, Option<&str>),
    set: &Overrides,
) -> Result<()> {
    let file = scenario.display().to_string();
    let (raw, scn) = effective_scenario(scenario, &RunOverrides::with_set(set.clone()))?;
    let accel_bound = accel_bound
        .map(|a| parse_accel_bound(a, &scn))
        .transpose()?;
    let strategies = strategies_of(strategy, &scn)?;
    modes::check_supported(&scn.with_strategy(strategies[0])).map_err(|e| modes_error(e, &file))?;
    let origin = origin_of(&raw, scenario)?;
    // Written next to `out` and moved in place when every strategy is done (or refused).
    let staging = output::Staging::begin(out).map_err(crate::output_error)?;
    let written = certify_into(
        (staging.path(), out),
        &file,
        (&scn, &CertificateConfig::of_file(&raw)),
        &strategies,
        (full_p, accel_bound),
        &origin,
    );
    let uncertified = crate::settle(staging, out, written)?;
    if uncertified.is_empty() {
        Ok(())
    } else {
        anyhow::bail!(
            "no certificate for {} of {file} (the others are written)",
            uncertified.join(", ")
        )
    }
}

/// Writes the certificates of `strategies`, sign_check.json and tolerance.svg into `dir`
/// (the staging folder of `out`, which the messages name); returns the strategies that could
/// not be certified.
fn certify_into(
    (dir, out): (&Path, &Path),
    file: &str,
    (scn, cfg): (&Scenario, &CertificateConfig),
    strategies: &[Strategy],
    (full_p, accel_bound): (bool, Option<f64>),
    origin: &RunOrigin,
) -> Result<Vec<String>> {
    output::write_scenario(dir, &origin.scenario_toml)?;
    let mut done: Vec<(Strategy, Analysis)> = Vec::new();
    let mut uncertified: Vec<String> = Vec::new();
    // The strategies' searches are independent: two run side by side, and each is reported
    // in the given order as soon as it and those before it are done.
    let mut analysed: Vec<Option<Result<Analysis>>> = strategies.iter().map(|_| None).collect();
    let mut reported = 0;
    let mut failed = None;
    side_by_side(
        strategies,
        ANALYSIS_WORKERS,
        |&s| analyse(&scn.with_strategy(s), file, cfg, full_p),
        |k, a| {
            analysed[k] = Some(a);
            while let Some(a) = analysed.get_mut(reported).and_then(Option::take) {
                let s = strategies[reported];
                reported += 1;
                let counts = (scn, cfg, s, strategies.len());
                let lists = (&mut done, &mut uncertified);
                if let Err(e) = certify_one((dir, out, file), counts, a, accel_bound, origin, lists)
                {
                    // An error ends the command: no strategy after it is analysed.
                    failed = Some(e);
                    return ControlFlow::Break(());
                }
            }
            ControlFlow::Continue(())
        },
    );
    if let Some(e) = failed {
        return Err(e);
    }
    if let Some(s) = strategies.get(reported) {
        anyhow::bail!("the analysis of {} did not end", s.name());
    }
    output::write_json(dir, "sign_check.json", &sign_check_json(scn)?)?;
    // Also when nothing was certified: the figure then says so in its legend.
    let refs: Vec<(Strategy, &Analysis)> = done.iter().map(|(s, a)| (*s, a)).collect();
    let svg = tolerance_figure::render(&tolerance_figure(&refs, &uncertified, scn, cfg));
    output::write_text(dir, "tolerance.svg", &svg)?;
    outln!(
        "figure {}; sign check {}",
        out.join("tolerance.svg").display(),
        out.join("sign_check.json").display()
    );
    Ok(uncertified)
}

/// Strategies analysed side by side by `platoon analyze` (the machine it is sized for has
/// two cores).
const ANALYSIS_WORKERS: usize = 2;

/// Writes and prints one strategy's certificate from its analysis (`analysed`), with its
/// safety bound when `accel_bound` is given; a strategy that cannot be certified joins
/// `uncertified` when there are several.
fn certify_one(
    (dir, out, file): (&Path, &Path, &str),
    (scn, cfg, s, count): (&Scenario, &CertificateConfig, Strategy, usize),
    analysed: Result<Analysis>,
    accel_bound: Option<f64>,
    origin: &RunOrigin,
    (done, uncertified): (&mut Vec<(Strategy, Analysis)>, &mut Vec<String>),
) -> Result<()> {
    let a = match analysed {
        Ok(a) => a,
        // With several strategies, one that cannot be certified does not hide the others.
        Err(e) if count > 1 && is_uncertified(&e) => {
            outln!("{:8} not certified: {e:#}", s.name());
            uncertified.push(s.name().to_string());
            return Ok(());
        }
        Err(e) => return Err(e),
    };
    let name = if count == 1 {
        "certificate.json".to_string()
    } else {
        format!("certificate_{}.json", s.name())
    };
    let stats = scn.attack.stats(scn.timing.duration);
    // The certificate's keys are sorted; the provenance keys join them in that order.
    let mut value = a.file(stats, cfg)?.to_value()?;
    let safety = accel_bound
        .map(|b| safety_of(&scn.with_strategy(s), &a, b, file))
        .transpose()?;
    if let Some(map) = value.as_object_mut() {
        map.extend(origin.provenance.fields());
        if let Some((v, _)) = &safety {
            map.insert("safety".into(), v.clone());
        }
    }
    output::write_json(dir, &name, &value)?;
    print_analysis(s, &a, &out.join(&name), &cfg.frequencies);
    if let Some((_, line)) = safety {
        outln!("{line}");
    }
    done.push((s, a));
    Ok(())
}

/// `sim --certificate FILE`: the file's safety bound, checked to cover a run of `scn`.
pub(crate) fn certified_band(
    file: &Path,
    scn: &Scenario,
) -> Result<(String, SafetyBound, CoveredStart)> {
    let name = file.display().to_string();
    let text = std::fs::read_to_string(file)
        .map_err(|e| UserError(format!("--certificate {name}: cannot read: {e}")))?;
    let value: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| UserError(format!("--certificate {name}: not JSON: {e}")))?;
    let refuse =
        |why: String| -> anyhow::Error { UserError(format!("--certificate {name}: {why}")).into() };
    match value.get("strategy").and_then(|s| s.as_str()) {
        Some(s) if s == scn.strategy.name() => {}
        Some(s) => {
            return Err(refuse(format!(
                "`strategy` is {s}, the run's is {} (set --strategy {s})",
                scn.strategy.name()
            )))
        }
        None => return Err(refuse("no `strategy` key: not a certificate file".into())),
    }
    let Some(safety) = value.get("safety") else {
        return Err(refuse(
            "no `safety` key: write it with `platoon analyze SCENARIO --accel-bound`".into(),
        ));
    };
    if let Some(none) = safety.get("none") {
        return Err(refuse(format!("`safety` holds no bound: {none}")));
    }
    let bound: SafetyBound =
        serde_json::from_value(safety.clone()).map_err(|e| refuse(format!("key `safety`: {e}")))?;
    let start = bound
        .covers(scn)
        .map_err(|why| refuse(format!("its safety bound does not cover this run: {why}")))?;
    Ok((name, bound, start))
}

/// How summary.json names a covered start.
pub(crate) fn start_name(start: CoveredStart) -> &'static str {
    match start {
        CoveredStart::Formation => "formation",
        CoveredStart::Certified => "certified",
    }
}
