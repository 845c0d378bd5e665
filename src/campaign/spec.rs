//! Campaign files: a base scenario, fixed overrides and sweep axes over dotted scenario keys,
//! expanded into a list of runs (grid or seeded random samples, repeats per point).

use super::outcome::Criteria;
use super::CampaignError;
use crate::config::{validate, ConfigError, ScenarioFile};
use crate::core::rng::mix;
use crate::core::Scenario;
use serde::Deserialize;
use std::path::{Path, PathBuf};
use toml::Value;

/// `[campaign]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CampaignSection {
    /// Name for reports, default the file stem.
    #[serde(default)]
    pub name: Option<String>,
    /// `grid` (every combination, default) or `random` (`samples` points).
    #[serde(default = "default_sample")]
    pub sample: String,
    /// Number of points with `sample = "random"`.
    #[serde(default)]
    pub samples: Option<u64>,
    /// Seeds the random points and the per-repeat seeds, default 0.
    #[serde(default)]
    pub seed: u64,
    /// Runs per point, each with its own seed, default 1.
    #[serde(default = "default_repeats")]
    pub repeats: u64,
    /// Keys that receive the per-repeat seed, default `attack.seed` and `noise.seed` (a key
    /// that is also an axis keeps the axis value).
    #[serde(default = "default_seed_keys")]
    pub seed_keys: Vec<String>,
}

impl Default for CampaignSection {
    fn default() -> Self {
        Self {
            name: None,
            sample: default_sample(),
            samples: None,
            seed: 0,
            repeats: default_repeats(),
            seed_keys: default_seed_keys(),
        }
    }
}

fn default_sample() -> String {
    "grid".into()
}
fn default_repeats() -> u64 {
    1
}
fn default_seed_keys() -> Vec<String> {
    vec!["attack.seed".into(), "noise.seed".into()]
}

/// `[outcome]`: the convergence criterion's knobs and the map's bins.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutcomeSection {
    /// Converged runs end with every |e_i| below this (m), default 0.1.
    #[serde(default)]
    pub threshold: Option<f64>,
    /// Length of the final (and the preceding comparison) window (s), default 5.
    #[serde(default)]
    pub window: Option<f64>,
    /// Map bins along the frequency axis, default 12.
    #[serde(default)]
    pub frequency_bins: Option<i64>,
    /// Map bins along the fraction axis, default 12.
    #[serde(default)]
    pub fraction_bins: Option<i64>,
}

/// One `[[axis]]`: a dotted key and its values (a list, or a range).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AxisEntry {
    /// Dotted scenario key, e.g. `attack.fraction` or `attack.windows[1][1]`.
    pub key: String,
    /// Explicit values.
    #[serde(default)]
    pub values: Option<Vec<Value>>,
    /// Range start (inclusive).
    #[serde(default)]
    pub from: Option<Value>,
    /// Range end (inclusive).
    #[serde(default)]
    pub to: Option<Value>,
    /// Grid: number of evenly spaced values from `from` to `to`.
    #[serde(default)]
    pub steps: Option<i64>,
    /// Grid: increment from `from` up to `to` (integers default to 1).
    #[serde(default)]
    pub step: Option<Value>,
}

/// A whole campaign file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CampaignFile {
    /// Base scenario: a path relative to the campaign file, or an inline scenario table.
    pub base: Value,
    /// `[campaign]`.
    #[serde(default)]
    pub campaign: CampaignSection,
    /// A partial scenario merged into the base before the axes (e.g. the attack generator).
    #[serde(default)]
    pub set: Option<toml::Table>,
    /// `[outcome]`.
    #[serde(default)]
    pub outcome: Option<OutcomeSection>,
    /// `[[axis]]`.
    #[serde(default)]
    pub axis: Vec<AxisEntry>,
}

/// Values of one axis, expanded: a finite list, or a range to sample from.
#[derive(Debug, Clone, PartialEq)]
pub enum AxisValues {
    /// Finite values (grid points, or choices for random samples).
    List(Vec<Value>),
    /// Uniform real range (random samples only).
    Real(f64, f64),
    /// Uniform integer range, inclusive (random samples only).
    Integer(i64, i64),
}

/// A validated axis.
#[derive(Debug, Clone, PartialEq)]
pub struct Axis {
    /// Dotted key.
    pub key: String,
    /// Path segments of the key.
    pub path: Vec<Segment>,
    /// Values.
    pub values: AxisValues,
}

/// One step of a dotted key: a table key or an array index.
#[derive(Debug, Clone, PartialEq)]
pub enum Segment {
    /// Table key.
    Key(String),
    /// Array index.
    Index(usize),
}

/// How points are chosen.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Sampling {
    /// Every combination of the axes' values.
    Grid,
    /// `n` independent seeded samples.
    Random(u64),
}

/// A loaded, checked campaign.
#[derive(Debug, Clone)]
pub struct Campaign {
    /// Name for reports.
    pub name: String,
    /// The campaign file (messages, summary).
    pub file: String,
    /// Base scenario with `[set]` merged in, before the axes.
    pub base: Value,
    /// Axes in file order.
    pub axes: Vec<Axis>,
    /// Grid or random.
    pub sampling: Sampling,
    /// Runs per point.
    pub repeats: u64,
    /// Campaign seed.
    pub seed: u64,
    /// Keys that get the per-repeat seed.
    pub seed_keys: Vec<Vec<Segment>>,
    /// Convergence criterion.
    pub criteria: Criteria,
    /// Map bins (frequency, fraction).
    pub bins: (usize, usize),
}

/// One run of a campaign: where it sits and the values it sets.
#[derive(Debug, Clone, PartialEq)]
pub struct RunSpec {
    /// Run id: `point * repeats + repeat`, stable across caps, shards and resumes.
    pub id: u64,
    /// Point index.
    pub point: u64,
    /// Repeat index.
    pub repeat: u64,
    /// Seed of this repeat.
    pub seed: u64,
    /// One value per axis.
    pub values: Vec<Value>,
}

fn invalid(file: &str, key: &str, reason: impl Into<String>) -> CampaignError {
    CampaignError::Config(ConfigError::Invalid {
        file: file.into(),
        key: key.into(),
        reason: reason.into(),
    })
}

/// Parses a dotted key with optional indices: `attack.windows[1][0]`.
pub fn parse_path(key: &str) -> Option<Vec<Segment>> {
    let mut out = Vec::new();
    for part in key.split('.') {
        let (name, mut rest) = match part.find('[') {
            Some(i) => (&part[..i], &part[i..]),
            None => (part, ""),
        };
        if name.is_empty() || !name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') {
            return None;
        }
        out.push(Segment::Key(name.to_string()));
        while !rest.is_empty() {
            let close = rest.find(']')?;
            if !rest.starts_with('[') {
                return None;
            }
            out.push(Segment::Index(rest[1..close].parse().ok()?));
            rest = &rest[close + 1..];
        }
    }
    (!out.is_empty()).then_some(out)
}

/// Sets `path` in `root` to `v`, creating missing tables; indices must exist.
pub fn set_path(root: &mut Value, path: &[Segment], v: Value) -> Result<(), String> {
    let mut cur = root;
    for (n, seg) in path.iter().enumerate() {
        let last = n + 1 == path.len();
        match seg {
            Segment::Key(k) => {
                let Value::Table(t) = cur else {
                    return Err(format!("`{k}` is inside something that is not a table"));
                };
                if last {
                    t.insert(k.clone(), v);
                    return Ok(());
                }
                cur = t
                    .entry(k.clone())
                    .or_insert_with(|| Value::Table(toml::Table::new()));
            }
            Segment::Index(i) => {
                let Value::Array(a) = cur else {
                    return Err(format!("[{i}] indexes something that is not an array"));
                };
                let len = a.len();
                let Some(slot) = a.get_mut(*i) else {
                    return Err(format!("index {i} is out of range (the array has {len})"));
                };
                if last {
                    *slot = v;
                    return Ok(());
                }
                cur = slot;
            }
        }
    }
    Ok(())
}

/// Reads `path` in `root`, if present.
pub fn get_path<'a>(root: &'a Value, path: &[Segment]) -> Option<&'a Value> {
    let mut cur = root;
    for seg in path {
        cur = match (seg, cur) {
            (Segment::Key(k), Value::Table(t)) => t.get(k)?,
            (Segment::Index(i), Value::Array(a)) => a.get(*i)?,
            _ => return None,
        };
    }
    Some(cur)
}

/// Deep merge: tables merge key by key, anything else replaces.
fn merge(into: &mut Value, from: &Value) {
    match (into, from) {
        (Value::Table(a), Value::Table(b)) => {
            for (k, v) in b {
                match a.get_mut(k) {
                    Some(slot) => merge(slot, v),
                    None => {
                        a.insert(k.clone(), v.clone());
                    }
                }
            }
        }
        (slot, v) => *slot = v.clone(),
    }
}

fn as_f64(v: &Value) -> Option<f64> {
    match v {
        Value::Float(x) => Some(*x),
        Value::Integer(i) => Some(*i as f64),
        _ => None,
    }
}

fn axis_values(
    file: &str,
    n: usize,
    a: &AxisEntry,
    sampling: Sampling,
) -> Result<AxisValues, CampaignError> {
    let key = format!("axis[{n}]");
    match (&a.values, &a.from, &a.to) {
        (Some(vs), None, None) => {
            if a.steps.is_some() || a.step.is_some() {
                return Err(invalid(
                    file,
                    &key,
                    "`steps`/`step` go with `from`/`to`, not `values`",
                ));
            }
            if vs.is_empty() {
                return Err(invalid(file, &format!("{key}.values"), "is empty"));
            }
            Ok(AxisValues::List(vs.clone()))
        }
        (None, Some(from), Some(to)) => {
            let ints = matches!((from, to), (Value::Integer(_), Value::Integer(_)))
                && a.steps.is_none()
                && a.step
                    .as_ref()
                    .is_none_or(|s| matches!(s, Value::Integer(_)));
            let (lo, hi) = match (as_f64(from), as_f64(to)) {
                (Some(lo), Some(hi)) if lo.is_finite() && hi.is_finite() => (lo, hi),
                _ => {
                    return Err(invalid(
                        file,
                        &format!("{key}.from"),
                        "`from` and `to` must be numbers",
                    ))
                }
            };
            if hi < lo {
                return Err(invalid(
                    file,
                    &format!("{key}.to"),
                    format!("must not be below `from` ({lo}), got {hi}"),
                ));
            }
            if let Sampling::Random(_) = sampling {
                if a.steps.is_some() || a.step.is_some() {
                    return Err(invalid(
                        file,
                        &key,
                        "random sampling draws from [from, to]: drop `steps`/`step`",
                    ));
                }
                return Ok(if ints {
                    AxisValues::Integer(lo as i64, hi as i64)
                } else {
                    AxisValues::Real(lo, hi)
                });
            }
            if ints {
                let step = match &a.step {
                    Some(Value::Integer(s)) if *s > 0 => *s,
                    Some(_) => {
                        return Err(invalid(
                            file,
                            &format!("{key}.step"),
                            "must be a positive integer",
                        ))
                    }
                    None => 1,
                };
                let (lo, hi) = (lo as i64, hi as i64);
                return Ok(AxisValues::List(
                    (lo..=hi)
                        .step_by(step as usize)
                        .map(Value::Integer)
                        .collect(),
                ));
            }
            match (a.steps, &a.step) {
                (Some(_), Some(_)) => Err(invalid(file, &key, "give `steps` or `step`, not both")),
                (Some(k), None) => {
                    if !(1..=1_000_000).contains(&k) {
                        return Err(invalid(
                            file,
                            &format!("{key}.steps"),
                            format!("must be 1..=1000000, got {k}"),
                        ));
                    }
                    if k == 1 {
                        return Ok(AxisValues::List(vec![Value::Float(lo)]));
                    }
                    let d = (hi - lo) / (k - 1) as f64;
                    Ok(AxisValues::List(
                        (0..k)
                            .map(|i| Value::Float(if i == k - 1 { hi } else { lo + d * i as f64 }))
                            .collect(),
                    ))
                }
                (None, Some(s)) => {
                    let s = as_f64(s)
                        .filter(|s| s.is_finite() && *s > 0.0)
                        .ok_or_else(|| {
                            invalid(file, &format!("{key}.step"), "must be a number > 0")
                        })?;
                    let count = ((hi - lo) / s + 1e-9).floor() as u64 + 1;
                    if count > 1_000_000 {
                        return Err(invalid(
                            file,
                            &format!("{key}.step"),
                            format!("gives {count} values, more than 1000000"),
                        ));
                    }
                    Ok(AxisValues::List(
                        (0..count)
                            .map(|i| Value::Float(lo + s * i as f64))
                            .collect(),
                    ))
                }
                (None, None) => Err(invalid(
                    file,
                    &key,
                    "a float range needs `steps` or `step` on a grid",
                )),
            }
        }
        _ => Err(invalid(
            file,
            &key,
            "give either `values` or both `from` and `to`",
        )),
    }
}

/// Reads a campaign file, loads its base and checks every axis.
pub fn load_campaign(path: &Path) -> Result<Campaign, CampaignError> {
    let file = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|source| {
        CampaignError::Config(ConfigError::Io {
            file: file.clone(),
            source,
        })
    })?;
    let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
    let stem = path.file_stem().map(|s| s.to_string_lossy().to_string());
    parse_campaign(&text, &file, &dir, stem)
}

/// Parses campaign text; `dir` resolves a relative base path, `file` names it in messages.
pub fn parse_campaign(
    text: &str,
    file: &str,
    dir: &Path,
    default_name: Option<String>,
) -> Result<Campaign, CampaignError> {
    let raw: CampaignFile = toml::from_str(text).map_err(|e| {
        CampaignError::Config(ConfigError::Parse {
            file: file.into(),
            message: e.to_string().trim_end().to_string(),
        })
    })?;
    let mut base = match &raw.base {
        Value::String(p) => {
            let bp: PathBuf = dir.join(p);
            let bfile = bp.display().to_string();
            let btext = std::fs::read_to_string(&bp).map_err(|source| {
                CampaignError::Config(ConfigError::Io {
                    file: bfile.clone(),
                    source,
                })
            })?;
            let v: toml::Table = toml::from_str(&btext).map_err(|e| {
                CampaignError::Config(ConfigError::Parse {
                    file: bfile,
                    message: e.to_string().trim_end().to_string(),
                })
            })?;
            Value::Table(v)
        }
        Value::Table(t) => Value::Table(t.clone()),
        _ => {
            return Err(invalid(
                file,
                "base",
                "must be a scenario path (relative to the campaign file) or an inline table",
            ))
        }
    };
    if let Some(set) = &raw.set {
        merge(&mut base, &Value::Table(set.clone()));
    }
    let c = &raw.campaign;
    let sampling = match c.sample.as_str() {
        "grid" => {
            if c.samples.is_some() {
                return Err(invalid(
                    file,
                    "campaign.samples",
                    "only read with sample = \"random\"",
                ));
            }
            Sampling::Grid
        }
        "random" => match c.samples {
            Some(n) if n > 0 => Sampling::Random(n),
            _ => {
                return Err(invalid(
                    file,
                    "campaign.samples",
                    "sample = \"random\" needs samples > 0",
                ))
            }
        },
        other => {
            return Err(invalid(
                file,
                "campaign.sample",
                format!("unknown sampling `{other}`: use \"grid\" or \"random\""),
            ))
        }
    };
    if c.repeats == 0 || c.repeats > 1_000_000 {
        return Err(invalid(
            file,
            "campaign.repeats",
            format!("must be 1..=1000000, got {}", c.repeats),
        ));
    }
    let mut axes = Vec::with_capacity(raw.axis.len());
    for (n, a) in raw.axis.iter().enumerate() {
        let path = parse_path(&a.key).ok_or_else(|| {
            invalid(
                file,
                &format!("axis[{n}].key"),
                format!(
                    "`{}` is not a dotted key like `attack.fraction` or `attack.windows[1][1]`",
                    a.key
                ),
            )
        })?;
        if axes.iter().any(|x: &Axis| x.key == a.key) {
            return Err(invalid(
                file,
                &format!("axis[{n}].key"),
                format!("`{}` is swept twice", a.key),
            ));
        }
        let values = axis_values(file, n, a, sampling)?;
        // The key must exist in the schema with that kind of value: try the first value on the
        // base; a typo would otherwise turn every run into an error row.
        let probe = match &values {
            AxisValues::List(v) => v[0].clone(),
            AxisValues::Real(lo, _) => Value::Float(*lo),
            AxisValues::Integer(lo, _) => Value::Integer(*lo),
        };
        let mut trial = base.clone();
        set_path(&mut trial, &path, probe)
            .map_err(|r| invalid(file, &format!("axis[{n}].key"), r))?;
        if let Err(e) = trial.try_into::<ScenarioFile>() {
            return Err(invalid(
                file,
                &format!("axis[{n}].key"),
                format!(
                    "`{}` does not fit the scenario schema: {}",
                    a.key,
                    e.to_string().trim_end()
                ),
            ));
        }
        axes.push(Axis {
            key: a.key.clone(),
            path,
            values,
        });
    }
    if let Sampling::Grid = sampling {
        let total = axes.iter().try_fold(c.repeats, |acc, a| match &a.values {
            AxisValues::List(v) => acc.checked_mul(v.len() as u64),
            _ => Some(acc),
        });
        if total.is_none_or(|t| t > 100_000_000) {
            return Err(invalid(
                file,
                "axis",
                "the grid has more than 100000000 runs",
            ));
        }
    }
    let mut seed_keys = Vec::new();
    for (n, k) in c.seed_keys.iter().enumerate() {
        let p = parse_path(k).ok_or_else(|| {
            invalid(
                file,
                &format!("campaign.seed_keys[{n}]"),
                format!("`{k}` is not a dotted key"),
            )
        })?;
        if !axes.iter().any(|a| a.key == *k) {
            seed_keys.push(p);
        }
    }
    let o = raw.outcome.clone().unwrap_or(OutcomeSection {
        threshold: None,
        window: None,
        frequency_bins: None,
        fraction_bins: None,
    });
    let positive = |key: &str, v: Option<f64>, d: f64| -> Result<f64, CampaignError> {
        match v {
            None => Ok(d),
            Some(x) if x.is_finite() && x > 0.0 => Ok(x),
            Some(x) => Err(invalid(file, key, format!("must be > 0, got {x}"))),
        }
    };
    let bins = |key: &str, v: Option<i64>| -> Result<usize, CampaignError> {
        match v {
            None => Ok(12),
            Some(b) if (1..=200).contains(&b) => Ok(b as usize),
            Some(b) => Err(invalid(file, key, format!("must be 1..=200, got {b}"))),
        }
    };
    let criteria = Criteria {
        threshold: positive("outcome.threshold", o.threshold, 0.1)?,
        window: positive("outcome.window", o.window, 5.0)?,
    };
    Ok(Campaign {
        name: c
            .name
            .clone()
            .or(default_name)
            .unwrap_or_else(|| "campaign".into()),
        file: file.into(),
        base,
        axes,
        sampling,
        repeats: c.repeats,
        seed: c.seed,
        seed_keys,
        criteria,
        bins: (
            bins("outcome.frequency_bins", o.frequency_bins)?,
            bins("outcome.fraction_bins", o.fraction_bins)?,
        ),
    })
}

impl Campaign {
    /// Number of points.
    pub fn points(&self) -> u64 {
        match self.sampling {
            Sampling::Grid => self
                .axes
                .iter()
                .map(|a| match &a.values {
                    AxisValues::List(v) => v.len() as u64,
                    _ => 1,
                })
                .product(),
            Sampling::Random(n) => n,
        }
    }

    /// Total runs (points x repeats).
    pub fn total_runs(&self) -> u64 {
        self.points() * self.repeats
    }

    /// The run with this id (`id < total_runs()`): a pure function of the campaign and the id,
    /// so caps, shards and resumes all agree on what run `id` is.
    pub fn run(&self, id: u64) -> RunSpec {
        let point = id / self.repeats;
        let repeat = id % self.repeats;
        let values = match self.sampling {
            Sampling::Grid => {
                // Last axis fastest, like nested loops in file order.
                let mut rem = point;
                let mut vals = vec![Value::Boolean(false); self.axes.len()];
                for (n, a) in self.axes.iter().enumerate().rev() {
                    if let AxisValues::List(v) = &a.values {
                        let len = v.len() as u64;
                        vals[n] = v[(rem % len) as usize].clone();
                        rem /= len;
                    }
                }
                vals
            }
            Sampling::Random(_) => self
                .axes
                .iter()
                .enumerate()
                .map(|(n, a)| {
                    // SplitMix64 as a hash: the campaign's only source of randomness.
                    let h = mix(mix(self.seed ^ 0xA5A5_5A5A_0F0F_F0F0)
                        ^ point.wrapping_mul(0x100_0000_01B3)
                        ^ (n as u64) << 48);
                    let u = (h >> 11) as f64 / (1u64 << 53) as f64;
                    match &a.values {
                        AxisValues::List(v) => {
                            v[((u * v.len() as f64) as usize).min(v.len() - 1)].clone()
                        }
                        AxisValues::Real(lo, hi) => Value::Float(lo + u * (hi - lo)),
                        AxisValues::Integer(lo, hi) => {
                            let span = (hi - lo + 1) as f64;
                            Value::Integer(lo + ((u * span) as i64).min(hi - lo))
                        }
                    }
                })
                .collect(),
        };
        RunSpec {
            id,
            point,
            repeat,
            // The same seed for the same repeat at every point: strategies and parameters are
            // compared on the same random schedules (common random numbers).
            seed: self.seed.wrapping_add(repeat) & (i64::MAX as u64),
            values,
        }
    }

    /// The run's scenario table: base, axis values, repeat seed.
    pub fn scenario_value(&self, spec: &RunSpec) -> Result<Value, String> {
        let mut v = self.base.clone();
        for p in &self.seed_keys {
            set_path(&mut v, p, Value::Integer(spec.seed as i64))?;
        }
        for (a, x) in self.axes.iter().zip(&spec.values) {
            set_path(&mut v, &a.path, x.clone()).map_err(|r| format!("{}: {r}", a.key))?;
        }
        if let Some(Value::Table(s)) = v.get_mut("scenario") {
            let name = s
                .get("name")
                .and_then(Value::as_str)
                .unwrap_or("scenario")
                .to_string();
            s.insert("name".into(), Value::String(format!("{name}#{}", spec.id)));
        }
        Ok(v)
    }

    /// Builds and validates the run's scenario; the error names the campaign file and run.
    pub fn scenario(&self, spec: &RunSpec) -> Result<(ScenarioFile, Scenario), ConfigError> {
        let file = format!("{} [run {}]", self.file, spec.id);
        let v = self
            .scenario_value(spec)
            .map_err(|reason| ConfigError::Invalid {
                file: file.clone(),
                key: "axis".into(),
                reason,
            })?;
        let raw: ScenarioFile = v
            .try_into()
            .map_err(|e: toml::de::Error| ConfigError::Parse {
                file: file.clone(),
                message: e.to_string().trim_end().to_string(),
            })?;
        let scn = validate(&raw, &file)?;
        Ok((raw, scn))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_parse_and_set() {
        let p = parse_path("attack.windows[1][0]").unwrap_or_default();
        assert_eq!(
            p,
            vec![
                Segment::Key("attack".into()),
                Segment::Key("windows".into()),
                Segment::Index(1),
                Segment::Index(0)
            ]
        );
        assert!(parse_path("a..b").is_none());
        assert!(parse_path("a[x]").is_none());
        let mut v: Value = toml::from_str("[attack]\nwindows = [[0.0, 1.0], [2.0, 3.0]]")
            .unwrap_or(Value::Boolean(false));
        assert!(set_path(&mut v, &p, Value::Float(2.5)).is_ok());
        assert_eq!(get_path(&v, &p), Some(&Value::Float(2.5)));
        let bad = parse_path("attack.windows[5][0]").unwrap_or_default();
        assert!(set_path(&mut v, &bad, Value::Float(1.0)).is_err());
        let new = parse_path("noise.seed").unwrap_or_default();
        assert!(set_path(&mut v, &new, Value::Integer(3)).is_ok());
        assert_eq!(get_path(&v, &new), Some(&Value::Integer(3)));
    }
}
