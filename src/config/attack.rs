//! `[attack]`: explicit windows or a generator, Bernoulli loss and the targeted links.

use super::checks::Checker;
use super::schema::{AttackSection, RuleSection, TargetsEntry};
use super::ConfigError;
use crate::core::attack::{
    DosSchedule, DosTargets, DosWindow, PacketLoss, PeriodicSpec, RandomSpec, WindowOrigin,
};
use crate::core::model::TIME_TOLERANCE;
use crate::core::network::{AttackRule, GilbertElliott, RuleAction, RuleKind};
use crate::core::scenario::Timing;
use crate::core::topology::Topology;
use nalgebra::Vector3;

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
fn generator(ck: &Checker, a: &AttackSection, at: &str) -> Result<Option<Generator>, ConfigError> {
    let given = given_attack_keys(a);
    let Some(name) = a.generator.as_deref() else {
        if let Some((k, _)) = given.iter().find(|(_, g)| *g) {
            return Err(ck.err(
                &format!("{at}.{k}"),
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
                &format!("{at}.generator"),
                format!("unknown generator `{other}`: use \"periodic\" or \"random\""),
            ))
        }
    };
    for (k, g) in &given {
        if *g && !allowed.contains(k) {
            return Err(ck.err(
                &format!("{at}.{k}"),
                format!("not read by generator = \"{name}\""),
            ));
        }
    }
    if !a.windows.is_empty() {
        return Err(ck.err(
            &format!("{at}.windows"),
            format!("give either explicit windows or generator = \"{name}\", not both"),
        ));
    }
    Ok(Some(gen))
}

/// The generator's windows, validated; `None` without a generator.
fn generated_windows(
    ck: &Checker,
    a: &AttackSection,
    at: &str,
    timing: &Timing,
) -> Result<Option<Vec<DosWindow>>, ConfigError> {
    let Some(gen) = generator(ck, a, at)? else {
        return Ok(None);
    };
    let start = a
        .start
        .map_or(Ok(0.0), |x| ck.non_negative(&format!("{at}.start"), x))?;
    let stop = a.stop.map_or(Ok(timing.duration), |x| {
        ck.non_negative(&format!("{at}.stop"), x)
    })?;
    if stop < start {
        return Err(ck.err(
            &format!("{at}.stop"),
            format!("must not precede attack.start ({start}), got {stop}"),
        ));
    }
    // Windows starting after the run's end are never active: they are not generated.
    let horizon = timing.duration;
    Ok(Some(match gen {
        Generator::Periodic => {
            let spec = periodic_spec(ck, a, at, start, stop)?;
            periodic_count(ck, a, at, &spec, timing)?;
            spec.windows_before(horizon)
        }
        Generator::Random => random_spec(ck, a, at, timing, start, stop)?.windows_before(horizon),
    }))
}

/// `period` or `frequency` of the periodic generator.
fn periodic_period(ck: &Checker, a: &AttackSection, at: &str) -> Result<f64, ConfigError> {
    match (a.period, a.frequency) {
        (Some(_), Some(_)) => Err(ck.err(
            &format!("{at}.frequency"),
            "give either `period` or `frequency`, not both",
        )),
        (Some(p), None) => ck.positive(&format!("{at}.period"), p),
        (None, Some(f)) => Ok(1.0 / ck.positive(&format!("{at}.frequency"), f)?),
        (None, None) => Err(ck.err(
            &format!("{at}.period"),
            "generator = \"periodic\" needs `period` or `frequency`",
        )),
    }
}

/// Window length of the periodic generator: from `duty`, `fraction` or `duration`.
fn periodic_duration(
    ck: &Checker,
    a: &AttackSection,
    at: &str,
    period: f64,
) -> Result<f64, ConfigError> {
    match (a.duty, a.fraction, a.duration) {
        (Some(d), None, None) => Ok(period * ck.fraction_open(&format!("{at}.duty"), d)?),
        (None, Some(d), None) => Ok(period * ck.fraction_open(&format!("{at}.fraction"), d)?),
        (None, None, Some(d)) => {
            let d = ck.positive(&format!("{at}.duration"), d)?;
            if d >= period - TIME_TOLERANCE {
                return Err(ck.err(
                    &format!("{at}.duration"),
                    format!("must be shorter than the period ({period} s), got {d}"),
                ));
            }
            Ok(d)
        }
        (None, None, None) => Err(ck.err(
            &format!("{at}.duty"),
            "generator = \"periodic\" needs one of `duty`, `fraction` or `duration`",
        )),
        _ => Err(ck.err(
            &format!("{at}.duty"),
            "give only one of `duty`, `fraction` or `duration`",
        )),
    }
}

/// The periodic generator's parameters, checked.
fn periodic_spec(
    ck: &Checker,
    a: &AttackSection,
    at: &str,
    start: f64,
    stop: f64,
) -> Result<PeriodicSpec, ConfigError> {
    let period = periodic_period(ck, a, at)?;
    let duration = periodic_duration(ck, a, at, period)?;
    let phase = a
        .phase
        .map_or(Ok(0.0), |x| ck.non_negative(&format!("{at}.phase"), x))?;
    if phase >= period - TIME_TOLERANCE {
        return Err(ck.err(
            &format!("{at}.phase"),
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
    at: &str,
    spec: &PeriodicSpec,
    timing: &Timing,
) -> Result<(), ConfigError> {
    let span = spec.stop.min(timing.duration) - spec.start - spec.phase;
    let onsets = (span / spec.period - 1e-9).ceil().max(0.0);
    if onsets > timing.steps as f64 {
        let key = if a.frequency.is_some() {
            &format!("{at}.frequency")
        } else {
            &format!("{at}.period")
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
    at: &str,
    timing: &Timing,
    start: f64,
    stop: f64,
) -> Result<RandomSpec, ConfigError> {
    let frequency = a.frequency.ok_or_else(|| {
        ck.err(
            &format!("{at}.frequency"),
            "generator = \"random\" needs it",
        )
    })?;
    let frequency = ck.non_negative(&format!("{at}.frequency"), frequency)?;
    let fraction = a
        .fraction
        .ok_or_else(|| ck.err(&format!("{at}.fraction"), "generator = \"random\" needs it"))?;
    let fraction = ck.non_negative(&format!("{at}.fraction"), fraction)?;
    if fraction >= 1.0 {
        return Err(ck.err(
            &format!("{at}.fraction"),
            format!("must be below 1 (1 = attacked all the time), got {fraction}"),
        ));
    }
    let eta = a
        .eta
        .map_or(Ok(2.0), |x| ck.finite(&format!("{at}.eta"), x))?;
    if eta < 1.0 {
        return Err(ck.err(
            &format!("{at}.eta"),
            format!("must be >= 1 (every onset uses one), got {eta}"),
        ));
    }
    let mean_window = if frequency > 0.0 {
        fraction / frequency
    } else {
        0.0
    };
    let t0 = random_t0(ck, at, a.t0, mean_window, timing.control_dt)?;
    let jitter = a
        .jitter
        .map_or(Ok(0.5), |x| ck.non_negative(&format!("{at}.jitter"), x))?;
    if jitter > 1.0 {
        return Err(ck.err(
            &format!("{at}.jitter"),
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
    at: &str,
    t0: Option<f64>,
    mean_window: f64,
    control_dt: f64,
) -> Result<f64, ConfigError> {
    let Some(x) = t0 else {
        return Ok((2.0 * mean_window).max(control_dt));
    };
    let x = ck.finite(&format!("{at}.T0"), x)?;
    if x < control_dt {
        return Err(ck.err(
            &format!("{at}.T0"),
            format!(
                "must be at least one control period ({control_dt} s) for any window to fit, got {x}"
            ),
        ));
    }
    Ok(x)
}

/// Bernoulli packet loss on the targeted links, if asked for.
fn bernoulli_loss(
    ck: &Checker,
    a: &AttackSection,
    at: &str,
) -> Result<Option<PacketLoss>, ConfigError> {
    let Some(p) = a.bernoulli else {
        return Ok(None);
    };
    let p = ck.non_negative(&format!("{at}.bernoulli"), p)?;
    if p > 1.0 {
        return Err(ck.err(
            &format!("{at}.bernoulli"),
            format!("is a probability in [0, 1], got {p}"),
        ));
    }
    Ok(Some(PacketLoss {
        probability: p,
        seed: a.seed.unwrap_or(0),
    }))
}

/// The explicit windows, checked and sorted by start (none may overlap another).
fn explicit_windows(
    ck: &Checker,
    a: &AttackSection,
    at: &str,
) -> Result<Vec<DosWindow>, ConfigError> {
    let mut windows = Vec::with_capacity(a.windows.len());
    for (i, w) in a.windows.iter().enumerate() {
        let key = format!("{at}.windows[{i}]");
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
                &format!("{at}.windows[{}]", pair[1].0),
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
    at: &str,
    topology: &Topology,
) -> Result<DosTargets, ConfigError> {
    let links = match &a.targets {
        None => return Ok(DosTargets::All),
        Some(TargetsEntry::Name(s)) if s == "all" => return Ok(DosTargets::All),
        Some(TargetsEntry::Name(s)) if s == "leader" => return Ok(DosTargets::Leader),
        Some(TargetsEntry::Name(s)) => {
            return Err(ck.err(
                &format!("{at}.targets"),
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
        let key = format!("{at}.targets[{i}]");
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
    let mut out = windows_with_defaults(ck, a, "attack", timing)?;
    out.rule = a
        .rule
        .iter()
        .enumerate()
        .map(|(i, r)| rule_with_defaults(ck, r, &format!("attack.rule[{i}]"), timing))
        .collect::<Result<_, _>>()?;
    Ok(out)
}

/// One `[[attack.rule]]` with its defaults written out: its window keys as for `[attack]`
/// and its kind's optional keys (`jitter` of delay and latency, fdi's `bias`, `u_bias` and
/// `ramp`, burst loss's `loss_good` and `loss_bad`).
fn rule_with_defaults(
    ck: &Checker,
    r: &RuleSection,
    at: &str,
    timing: &Timing,
) -> Result<RuleSection, ConfigError> {
    let kind = rule_kind(ck, r, at)?;
    let mut out = r.clone();
    // In delay and latency rules `jitter` is the kind's, not the random generator's spread.
    let kind_jitter = matches!(kind, RuleKind::Delay | RuleKind::Latency);
    let mut window = r.window.clone();
    if kind_jitter {
        window.jitter = None;
    }
    out.window = windows_with_defaults(ck, &window, at, timing)?;
    let zeros = || Some(vec![0.0; 3]);
    match kind {
        _ if kind_jitter => out.window.jitter = Some(r.window.jitter.unwrap_or(0.0)),
        RuleKind::Fdi => {
            out.bias = out.bias.or_else(zeros);
            out.ramp = out.ramp.or_else(zeros);
            out.u_bias.get_or_insert(0.0);
        }
        RuleKind::BurstLoss => {
            out.loss_good.get_or_insert(0.0);
            out.loss_bad.get_or_insert(1.0);
        }
        _ => {}
    }
    Ok(out)
}

/// The window keys of the table `a` at key `at` (`attack` or `attack.rule[i]`) with their
/// defaults written out (see [`attack_with_defaults`]); its rules are left as they are.
fn windows_with_defaults(
    ck: &Checker,
    a: &AttackSection,
    at: &str,
    timing: &Timing,
) -> Result<AttackSection, ConfigError> {
    let mut out = a.clone();
    out.targets
        .get_or_insert_with(|| TargetsEntry::Name("all".into()));
    out.seed.get_or_insert(0);
    let Some(gen) = generator(ck, a, at)? else {
        return Ok(out);
    };
    let start = a.start.unwrap_or(0.0);
    let stop = a.stop.unwrap_or(timing.duration);
    out.start = Some(start);
    out.stop = Some(stop);
    match gen {
        Generator::Periodic => out.phase = Some(periodic_spec(ck, a, at, start, stop)?.phase),
        Generator::Random => {
            let spec = random_spec(ck, a, at, timing, start, stop)?;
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
    schedule(ck, a, "attack", topology, timing)
}

/// The windows, targets and loss of the table `a` at key `at` (`attack` or `attack.rule[i]`).
fn schedule(
    ck: &Checker,
    a: &AttackSection,
    at: &str,
    topology: &Topology,
    timing: &Timing,
) -> Result<DosSchedule, ConfigError> {
    let generated = generated_windows(ck, a, at, timing)?;
    let loss = bernoulli_loss(ck, a, at)?;
    let windows = explicit_windows(ck, a, at)?;
    let targets = targets(ck, a, at, topology)?;
    let origin = match generator(ck, a, at)? {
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

/// The `[[attack.rule]]` rules, checked, in file order.
pub(super) fn build_rules(
    ck: &Checker,
    a: &AttackSection,
    topology: &Topology,
    timing: &Timing,
) -> Result<Vec<AttackRule>, ConfigError> {
    a.rule
        .iter()
        .enumerate()
        .map(|(i, r)| build_rule(ck, r, &format!("attack.rule[{i}]"), topology, timing))
        .collect()
}

/// The kind named by `kind`.
fn rule_kind(ck: &Checker, r: &RuleSection, at: &str) -> Result<RuleKind, ConfigError> {
    let key = format!("{at}.kind");
    let Some(name) = r.kind.as_deref() else {
        return Err(ck.err(&key, format!("missing: one of {}", kind_names())));
    };
    RuleKind::ALL
        .into_iter()
        .find(|k| k.name() == name)
        .ok_or_else(|| {
            ck.err(
                &key,
                format!("unknown kind `{name}`: use one of {}", kind_names()),
            )
        })
}

/// Every kind's name, in the order the docs list them, for error messages.
fn kind_names() -> String {
    RuleKind::ALL.map(RuleKind::name).join(", ")
}

/// The kind keys given in `r`, for the "not read by this kind" errors.
fn given_kind_keys(r: &RuleSection) -> [(&'static str, bool); 11] {
    [
        ("delay", r.delay.is_some()),
        ("lag", r.lag.is_some()),
        ("bias", r.bias.is_some()),
        ("u_bias", r.u_bias.is_some()),
        ("ramp", r.ramp.is_some()),
        ("p_good_bad", r.p_good_bad.is_some()),
        ("p_bad_good", r.p_bad_good.is_some()),
        ("loss_good", r.loss_good.is_some()),
        ("loss_bad", r.loss_bad.is_some()),
        ("base", r.base.is_some()),
        ("bernoulli", r.window.bernoulli.is_some()),
    ]
}

/// The keys each kind reads besides the window keys.
fn kind_keys(kind: RuleKind) -> &'static [&'static str] {
    match kind {
        RuleKind::Dos => &["bernoulli"],
        RuleKind::Delay => &["delay"],
        RuleKind::Queue => &[],
        RuleKind::Replay => &["lag"],
        RuleKind::Fdi => &["bias", "u_bias", "ramp"],
        RuleKind::BurstLoss => &["p_good_bad", "p_bad_good", "loss_good", "loss_bad"],
        RuleKind::Latency => &["base"],
    }
}

/// `v` if it is a probability.
fn probability(ck: &Checker, key: &str, v: f64) -> Result<f64, ConfigError> {
    let v = ck.non_negative(key, v)?;
    if v > 1.0 {
        return Err(ck.err(key, format!("is a probability in [0, 1], got {v}")));
    }
    Ok(v)
}

/// A required non-negative number of seconds.
fn seconds(ck: &Checker, at: &str, name: &str, v: Option<f64>) -> Result<f64, ConfigError> {
    let key = format!("{at}.{name}");
    let v = v.ok_or_else(|| ck.err(&key, "missing: this kind needs it (seconds, >= 0)"))?;
    ck.non_negative(&key, v)
}

/// A `[dp, dv, da]` vector, zero when not given.
fn state_offset(
    ck: &Checker,
    key: &str,
    v: &Option<Vec<f64>>,
) -> Result<Vector3<f64>, ConfigError> {
    match v {
        None => Ok(Vector3::zeros()),
        Some(v) => Ok(Vector3::from_column_slice(&ck.vector(key, v, 3)?)),
    }
}

/// The kind's action from its keys.
fn rule_action(
    ck: &Checker,
    r: &RuleSection,
    at: &str,
    kind: RuleKind,
) -> Result<RuleAction, ConfigError> {
    let jitter = |ck: &Checker| {
        r.window
            .jitter
            .map_or(Ok(0.0), |x| ck.non_negative(&format!("{at}.jitter"), x))
    };
    Ok(match kind {
        RuleKind::Dos => RuleAction::Dos,
        RuleKind::Queue => RuleAction::Queue,
        RuleKind::Delay => RuleAction::Delay {
            delay: seconds(ck, at, "delay", r.delay)?,
            jitter: jitter(ck)?,
        },
        RuleKind::Latency => RuleAction::Latency {
            base: seconds(ck, at, "base", r.base)?,
            jitter: jitter(ck)?,
        },
        RuleKind::Replay => RuleAction::Replay {
            lag: seconds(ck, at, "lag", r.lag)?,
        },
        RuleKind::Fdi => RuleAction::Fdi {
            bias: state_offset(ck, &format!("{at}.bias"), &r.bias)?,
            u_bias: r
                .u_bias
                .map_or(Ok(0.0), |x| ck.finite(&format!("{at}.u_bias"), x))?,
            ramp: state_offset(ck, &format!("{at}.ramp"), &r.ramp)?,
        },
        RuleKind::BurstLoss => {
            let need = |name: &str, v: Option<f64>| {
                let key = format!("{at}.{name}");
                let v = v.ok_or_else(|| {
                    ck.err(
                        &key,
                        "missing: burst_loss needs it (a probability in [0, 1])",
                    )
                })?;
                probability(ck, &key, v)
            };
            let or = |name: &str, v: Option<f64>, d: f64| {
                v.map_or(Ok(d), |x| probability(ck, &format!("{at}.{name}"), x))
            };
            RuleAction::BurstLoss(GilbertElliott {
                p_good_bad: need("p_good_bad", r.p_good_bad)?,
                p_bad_good: need("p_bad_good", r.p_bad_good)?,
                loss_good: or("loss_good", r.loss_good, 0.0)?,
                loss_bad: or("loss_bad", r.loss_bad, 1.0)?,
            })
        }
    })
}

/// One rule at key `at`, checked.
fn build_rule(
    ck: &Checker,
    r: &RuleSection,
    at: &str,
    topology: &Topology,
    timing: &Timing,
) -> Result<AttackRule, ConfigError> {
    if let Some(k) = r.unknown.keys().next() {
        return Err(ck.err(
            &format!("{at}.{k}"),
            "unknown key of an attack rule (docs/attacks.md lists them)",
        ));
    }
    let kind = rule_kind(ck, r, at)?;
    for (k, given) in given_kind_keys(r) {
        if given && !kind_keys(kind).contains(&k) {
            return Err(ck.err(
                &format!("{at}.{k}"),
                format!("not read by kind = \"{}\"", kind.name()),
            ));
        }
    }
    if !r.window.rule.is_empty() {
        return Err(ck.err(&format!("{at}.rule"), "rules do not nest"));
    }
    let action = rule_action(ck, r, at, kind)?;
    // In delay and latency rules `jitter` is the kind's, not the random generator's spread.
    let mut window = r.window.clone();
    if matches!(kind, RuleKind::Delay | RuleKind::Latency) {
        window.jitter = None;
    }
    let schedule = schedule(ck, &window, at, topology, timing)?;
    let has_windows = !window.windows.is_empty() || window.generator.is_some();
    let always = match kind {
        RuleKind::Latency if has_windows => {
            return Err(ck.err(
                &format!("{at}.windows"),
                "latency is always on: it takes no windows or generator",
            ))
        }
        RuleKind::Latency => true,
        RuleKind::BurstLoss => !has_windows,
        _ if !has_windows => {
            return Err(ck.err(
                &format!("{at}.windows"),
                format!("kind = \"{}\" needs windows or a generator", kind.name()),
            ))
        }
        _ => false,
    };
    Ok(AttackRule {
        action,
        schedule,
        always,
        seed: window.seed.unwrap_or(0),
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
