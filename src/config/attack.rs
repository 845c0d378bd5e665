//! `[attack]`: explicit windows or a generator, Bernoulli loss and the targeted links.

use super::checks::Checker;
use super::schema::{AttackSection, TargetsEntry};
use super::ConfigError;
use crate::core::attack::{
    DosSchedule, DosTargets, DosWindow, PacketLoss, PeriodicSpec, RandomSpec, WindowOrigin,
};
use crate::core::model::TIME_TOLERANCE;
use crate::core::scenario::Timing;
use crate::core::topology::Topology;

/// Keys of `[attack]` that only one generator reads, for the "not read here" errors.
const PERIODIC_KEYS: [&str; 8] = [
    "period",
    "frequency",
    "duty",
    "fraction",
    "duration",
    "phase",
    "start",
    "stop",
];
const RANDOM_KEYS: [&str; 7] = [
    "frequency",
    "fraction",
    "eta",
    "T0",
    "jitter",
    "start",
    "stop",
];

/// The generator a DoS schedule comes from.
#[derive(Clone, Copy, PartialEq)]
enum Generator {
    Periodic,
    Random,
}

fn given_attack_keys(a: &AttackSection) -> Vec<(&'static str, bool)> {
    vec![
        ("period", a.period.is_some()),
        ("frequency", a.frequency.is_some()),
        ("duty", a.duty.is_some()),
        ("fraction", a.fraction.is_some()),
        ("duration", a.duration.is_some()),
        ("phase", a.phase.is_some()),
        ("start", a.start.is_some()),
        ("stop", a.stop.is_some()),
        ("eta", a.eta.is_some()),
        ("T0", a.t0.is_some()),
        ("jitter", a.jitter.is_some()),
    ]
}

/// The generator named in `[attack]`, after checking that only its keys are given.
fn generator(ck: &Checker, a: &AttackSection) -> Result<Option<Generator>, ConfigError> {
    let given = given_attack_keys(a);
    let Some(name) = a.generator.as_deref() else {
        if let Some((k, _)) = given.iter().find(|(_, g)| *g) {
            return Err(ck.err(
                &format!("attack.{k}"),
                "only read with a generator: set `generator = \"periodic\"` or \"random\"",
            ));
        }
        return Ok(None);
    };
    let (gen, allowed): (Generator, &[&str]) = match name {
        "periodic" => (Generator::Periodic, &PERIODIC_KEYS),
        "random" => (Generator::Random, &RANDOM_KEYS),
        other => {
            return Err(ck.err(
                "attack.generator",
                format!("unknown generator `{other}`: use \"periodic\" or \"random\""),
            ))
        }
    };
    for (k, g) in &given {
        if *g && !allowed.contains(k) {
            return Err(ck.err(
                &format!("attack.{k}"),
                format!("not read by generator = \"{name}\""),
            ));
        }
    }
    if !a.windows.is_empty() {
        return Err(ck.err(
            "attack.windows",
            format!("give either explicit windows or generator = \"{name}\", not both"),
        ));
    }
    Ok(Some(gen))
}

/// The generator's windows, validated; `None` without a generator.
fn generated_windows(
    ck: &Checker,
    a: &AttackSection,
    timing: &Timing,
) -> Result<Option<Vec<DosWindow>>, ConfigError> {
    let Some(gen) = generator(ck, a)? else {
        return Ok(None);
    };
    let start = a
        .start
        .map_or(Ok(0.0), |x| ck.non_negative("attack.start", x))?;
    let stop = a
        .stop
        .map_or(Ok(timing.duration), |x| ck.non_negative("attack.stop", x))?;
    if stop < start {
        return Err(ck.err(
            "attack.stop",
            format!("must not precede attack.start ({start}), got {stop}"),
        ));
    }
    // Windows starting after the run's end are never active: they are not generated.
    let horizon = timing.duration;
    Ok(Some(match gen {
        Generator::Periodic => {
            let spec = periodic_spec(ck, a, start, stop)?;
            periodic_count(ck, a, &spec, timing)?;
            spec.windows_before(horizon)
        }
        Generator::Random => random_spec(ck, a, timing, start, stop)?.windows_before(horizon),
    }))
}

/// `period` or `frequency` of the periodic generator.
fn periodic_period(ck: &Checker, a: &AttackSection) -> Result<f64, ConfigError> {
    match (a.period, a.frequency) {
        (Some(_), Some(_)) => Err(ck.err(
            "attack.frequency",
            "give either `period` or `frequency`, not both",
        )),
        (Some(p), None) => ck.positive("attack.period", p),
        (None, Some(f)) => Ok(1.0 / ck.positive("attack.frequency", f)?),
        (None, None) => Err(ck.err(
            "attack.period",
            "generator = \"periodic\" needs `period` or `frequency`",
        )),
    }
}

/// Window length of the periodic generator: from `duty`, `fraction` or `duration`.
fn periodic_duration(ck: &Checker, a: &AttackSection, period: f64) -> Result<f64, ConfigError> {
    match (a.duty, a.fraction, a.duration) {
        (Some(d), None, None) => Ok(period * ck.fraction_open("attack.duty", d)?),
        (None, Some(d), None) => Ok(period * ck.fraction_open("attack.fraction", d)?),
        (None, None, Some(d)) => {
            let d = ck.positive("attack.duration", d)?;
            if d >= period - TIME_TOLERANCE {
                return Err(ck.err(
                    "attack.duration",
                    format!("must be shorter than the period ({period} s), got {d}"),
                ));
            }
            Ok(d)
        }
        (None, None, None) => Err(ck.err(
            "attack.duty",
            "generator = \"periodic\" needs one of `duty`, `fraction` or `duration`",
        )),
        _ => Err(ck.err(
            "attack.duty",
            "give only one of `duty`, `fraction` or `duration`",
        )),
    }
}

/// The periodic generator's parameters, checked.
fn periodic_spec(
    ck: &Checker,
    a: &AttackSection,
    start: f64,
    stop: f64,
) -> Result<PeriodicSpec, ConfigError> {
    let period = periodic_period(ck, a)?;
    let duration = periodic_duration(ck, a, period)?;
    let phase = a
        .phase
        .map_or(Ok(0.0), |x| ck.non_negative("attack.phase", x))?;
    if phase >= period - TIME_TOLERANCE {
        return Err(ck.err(
            "attack.phase",
            format!("must be below the period ({period} s), got {phase}"),
        ));
    }
    Ok(PeriodicSpec {
        period,
        duration,
        phase,
        start,
        stop,
    })
}

/// Refuses a periodic pattern with more onsets within the run than it has control steps
/// (windows shorter than a control step are not seen anyway), before generating any.
fn periodic_count(
    ck: &Checker,
    a: &AttackSection,
    spec: &PeriodicSpec,
    timing: &Timing,
) -> Result<(), ConfigError> {
    let span = spec.stop.min(timing.duration) - spec.start - spec.phase;
    let onsets = (span / spec.period - 1e-9).ceil().max(0.0);
    if onsets > timing.steps as f64 {
        let key = if a.frequency.is_some() {
            "attack.frequency"
        } else {
            "attack.period"
        };
        return Err(ck.err(
            key,
            format!(
                "gives {onsets} DoS windows within the run, more than its {} control steps",
                timing.steps
            ),
        ));
    }
    Ok(())
}

/// The random generator's parameters, checked.
fn random_spec(
    ck: &Checker,
    a: &AttackSection,
    timing: &Timing,
    start: f64,
    stop: f64,
) -> Result<RandomSpec, ConfigError> {
    let frequency = a
        .frequency
        .ok_or_else(|| ck.err("attack.frequency", "generator = \"random\" needs it"))?;
    let frequency = ck.non_negative("attack.frequency", frequency)?;
    let fraction = a
        .fraction
        .ok_or_else(|| ck.err("attack.fraction", "generator = \"random\" needs it"))?;
    let fraction = ck.non_negative("attack.fraction", fraction)?;
    if fraction >= 1.0 {
        return Err(ck.err(
            "attack.fraction",
            format!("must be below 1 (1 = attacked all the time), got {fraction}"),
        ));
    }
    let eta = a.eta.map_or(Ok(2.0), |x| ck.finite("attack.eta", x))?;
    if eta < 1.0 {
        return Err(ck.err(
            "attack.eta",
            format!("must be >= 1 (every onset uses one), got {eta}"),
        ));
    }
    let mean_window = if frequency > 0.0 {
        fraction / frequency
    } else {
        0.0
    };
    let t0 = random_t0(ck, a.t0, mean_window, timing.control_dt)?;
    let jitter = a
        .jitter
        .map_or(Ok(0.5), |x| ck.non_negative("attack.jitter", x))?;
    if jitter > 1.0 {
        return Err(ck.err(
            "attack.jitter",
            format!("is a relative spread in [0, 1], got {jitter}"),
        ));
    }
    Ok(RandomSpec {
        frequency,
        fraction,
        eta,
        t0,
        jitter,
        seed: a.seed.unwrap_or(0),
        start,
        stop,
        grid: timing.control_dt,
    })
}

/// `T0` of the random generator: at least one control period, default twice the mean window.
fn random_t0(
    ck: &Checker,
    t0: Option<f64>,
    mean_window: f64,
    control_dt: f64,
) -> Result<f64, ConfigError> {
    let Some(x) = t0 else {
        return Ok((2.0 * mean_window).max(control_dt));
    };
    let x = ck.finite("attack.T0", x)?;
    if x < control_dt {
        return Err(ck.err(
            "attack.T0",
            format!(
                "must be at least one control period ({control_dt} s) for any window to fit, got {x}"
            ),
        ));
    }
    Ok(x)
}

/// Bernoulli packet loss on the targeted links, if asked for.
fn bernoulli_loss(ck: &Checker, a: &AttackSection) -> Result<Option<PacketLoss>, ConfigError> {
    let Some(p) = a.bernoulli else {
        return Ok(None);
    };
    let p = ck.non_negative("attack.bernoulli", p)?;
    if p > 1.0 {
        return Err(ck.err(
            "attack.bernoulli",
            format!("is a probability in [0, 1], got {p}"),
        ));
    }
    Ok(Some(PacketLoss {
        probability: p,
        seed: a.seed.unwrap_or(0),
    }))
}

/// The explicit windows, checked and sorted by start (none may overlap another).
fn explicit_windows(ck: &Checker, a: &AttackSection) -> Result<Vec<DosWindow>, ConfigError> {
    let mut windows = Vec::with_capacity(a.windows.len());
    for (i, w) in a.windows.iter().enumerate() {
        let key = format!("attack.windows[{i}]");
        let w = ck.vector(&key, w, 2)?;
        if w[0] < 0.0 {
            return Err(ck.err(&key, format!("starts before t = 0 ({})", w[0])));
        }
        if w[1] <= w[0] + TIME_TOLERANCE {
            return Err(ck.err(&key, format!("is empty or reversed: [{}, {})", w[0], w[1])));
        }
        windows.push((
            i,
            DosWindow {
                start: w[0],
                end: w[1],
            },
        ));
    }
    windows.sort_by(|x, y| x.1.start.total_cmp(&y.1.start));
    for pair in windows.windows(2) {
        if pair[1].1.start < pair[0].1.end - TIME_TOLERANCE {
            return Err(ck.err(
                &format!("attack.windows[{}]", pair[1].0),
                format!(
                    "[{}, {}) overlaps [{}, {})",
                    pair[1].1.start, pair[1].1.end, pair[0].1.start, pair[0].1.end
                ),
            ));
        }
    }
    Ok(windows.into_iter().map(|(_, w)| w).collect())
}

/// The attacked links: `all`, `leader` or explicit `[from, to]` links of the topology.
fn targets(
    ck: &Checker,
    a: &AttackSection,
    topology: &Topology,
) -> Result<DosTargets, ConfigError> {
    let links = match &a.targets {
        None => return Ok(DosTargets::All),
        Some(TargetsEntry::Name(s)) if s == "all" => return Ok(DosTargets::All),
        Some(TargetsEntry::Name(s)) if s == "leader" => return Ok(DosTargets::Leader),
        Some(TargetsEntry::Name(s)) => {
            return Err(ck.err(
                "attack.targets",
                format!(
                    "unknown target `{s}`: use \"all\", \"leader\" or a list of [from, to] links"
                ),
            ))
        }
        Some(TargetsEntry::Links(links)) => links,
    };
    let n = topology.followers();
    let mut out = Vec::with_capacity(links.len());
    for (i, l) in links.iter().enumerate() {
        let key = format!("attack.targets[{i}]");
        if l.len() != 2 {
            return Err(ck.err(
                &key,
                format!("a link is [from, to], got {} entries", l.len()),
            ));
        }
        let (f, t) = (l[0], l[1]);
        if f < 0 || f as usize > n || t < 1 || t as usize > n || f == t {
            return Err(ck.err(
                &key,
                format!("[{f}, {t}] is not a link: from is 0..={n} (0 = leader), to is 1..={n}"),
            ));
        }
        if topology.weight(t as usize, f as usize) == 0.0 {
            return Err(ck.err(
                &key,
                format!("vehicle {t} does not listen to {f} in this topology"),
            ));
        }
        out.push((f as usize, t as usize));
    }
    Ok(DosTargets::Links(out))
}

/// `a` with the defaults validation applied written out: targets `all`, seed 0, and the
/// generator's `start`, `stop` and `phase` (periodic) or `start`, `stop`, `eta`, `T0` and
/// `jitter` (random), each the value the generator used (the keys a generator does not read,
/// and its alternatives such as `period` or `frequency`, stay as written).
pub(super) fn attack_with_defaults(
    ck: &Checker,
    a: &AttackSection,
    timing: &Timing,
) -> Result<AttackSection, ConfigError> {
    let mut out = a.clone();
    out.targets
        .get_or_insert_with(|| TargetsEntry::Name("all".into()));
    out.seed.get_or_insert(0);
    let Some(gen) = generator(ck, a)? else {
        return Ok(out);
    };
    let start = a.start.unwrap_or(0.0);
    let stop = a.stop.unwrap_or(timing.duration);
    out.start = Some(start);
    out.stop = Some(stop);
    match gen {
        Generator::Periodic => out.phase = Some(periodic_spec(ck, a, start, stop)?.phase),
        Generator::Random => {
            let spec = random_spec(ck, a, timing, start, stop)?;
            out.eta = Some(spec.eta);
            out.t0 = Some(spec.t0);
            out.jitter = Some(spec.jitter);
        }
    }
    Ok(out)
}

/// The DoS schedule `[attack]` describes, on `topology` over `timing`.
pub(super) fn build_attack(
    ck: &Checker,
    a: &AttackSection,
    topology: &Topology,
    timing: &Timing,
) -> Result<DosSchedule, ConfigError> {
    let generated = generated_windows(ck, a, timing)?;
    let loss = bernoulli_loss(ck, a)?;
    let windows = explicit_windows(ck, a)?;
    let targets = targets(ck, a, topology)?;
    let origin = match generator(ck, a)? {
        None => WindowOrigin::Explicit,
        Some(Generator::Periodic) => WindowOrigin::Periodic,
        Some(Generator::Random) => WindowOrigin::Random,
    };
    Ok(DosSchedule {
        windows: generated.unwrap_or(windows),
        targets,
        loss,
        origin,
    })
}

#[cfg(test)]
mod tests {
    use crate::config::parse_scenario;

    /// A generator whose `stop` lies far beyond the run's end yields only the run's windows.
    #[test]
    fn generators_stop_at_the_run_end() {
        for gen in [
            "generator = \"periodic\"\nperiod = 1.0\nduty = 0.5",
            "generator = \"random\"\nfrequency = 0.5\nfraction = 0.3",
        ] {
            let text = format!(
                "[scenario]\nduration = 10.0\n[platoon]\nfollowers = 2\ngap = 5.0\n\
                 [attack]\n{gen}\nstop = 1e308\n"
            );
            let scn = parse_scenario(&text, "t.toml").unwrap_or_else(|e| panic!("{e}"));
            let w = &scn.attack.windows;
            assert!(!w.is_empty() && w.len() <= 10, "{gen}: {} windows", w.len());
            assert!(w.iter().all(|w| w.start < 10.0), "{gen}");
        }
    }
}
