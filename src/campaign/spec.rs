//! Campaign files: a base scenario, fixed overrides and sweep axes over dotted scenario keys,
//! expanded into a list of runs (grid or seeded random samples, repeats per point).

use super::inputs::{FileHash, InputHashes};
use super::outcome::Criteria;
use super::CampaignError;
pub use crate::config::overrides::Segment;
use crate::config::overrides::{merge_table, parse_path, set_path, Override, Overrides};
use crate::config::{validate, ConfigError, ScenarioFile};
use crate::core::rng::mix;
use crate::core::Scenario;
use serde::Deserialize;
use std::path::{Path, PathBuf};
use toml::Value;

/// Most runs a campaign may plan (grid points or samples, times repeats): the run list is
/// built before any run, so a bigger campaign is refused rather than allocated.
pub const MAX_CAMPAIGN_RUNS: u64 = 100_000_000;

/// Most values one grid axis may have (a `from`/`to` range is expanded into a list).
pub const MAX_AXIS_VALUES: u64 = 1_000_000;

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
    /// Keys (as written, and parsed) that get the per-repeat seed.
    pub seed_keys: Vec<(String, Vec<Segment>)>,
    /// Convergence criterion.
    pub criteria: Criteria,
    /// Map bins (frequency, fraction).
    pub bins: (usize, usize),
    /// Hashes of the campaign file and the base scenario file as read.
    pub inputs: InputHashes,
    /// The campaign as one self-contained file: the base (with `[set]` and `--set`) inline,
    /// the name resolved; written to an output folder as `campaign.toml` so that a row can be
    /// replayed from the folder alone.
    pub definition: toml::Table,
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

fn as_f64(v: &Value) -> Option<f64> {
    match v {
        Value::Float(x) => Some(*x),
        Value::Integer(i) => Some(*i as f64),
        _ => None,
    }
}

/// The values of `[[axis]]` number `n`: a list, or a range (a grid, or bounds to draw from).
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
        (None, Some(from), Some(to)) => range_values(file, &key, a, (from, to), sampling),
        _ => Err(invalid(
            file,
            &key,
            "give either `values` or both `from` and `to`",
        )),
    }
}

/// An axis given by `from` and `to` (`key` is `axis[n]`).
fn range_values(
    file: &str,
    key: &str,
    a: &AxisEntry,
    (from, to): (&Value, &Value),
    sampling: Sampling,
) -> Result<AxisValues, CampaignError> {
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
                key,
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
        return integer_grid(file, key, a, lo as i64, hi as i64);
    }
    float_grid(file, key, a, lo, hi)
}

/// Grid of integers from `lo` to `hi` by `step` (default 1).
fn integer_grid(
    file: &str,
    key: &str,
    a: &AxisEntry,
    lo: i64,
    hi: i64,
) -> Result<AxisValues, CampaignError> {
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
    // Counted before expanding: a huge range is refused, never materialised.
    let count = (hi as i128 - lo as i128) / step as i128 + 1;
    if count > MAX_AXIS_VALUES as i128 {
        let at = if a.step.is_some() { "step" } else { "to" };
        return Err(invalid(
            file,
            &format!("{key}.{at}"),
            format!("gives {count} values, more than {MAX_AXIS_VALUES}"),
        ));
    }
    Ok(AxisValues::List(
        (lo..=hi)
            .step_by(step as usize)
            .map(Value::Integer)
            .collect(),
    ))
}

/// Grid of floats from `lo` to `hi`: `steps` evenly spaced values, or every `step`.
fn float_grid(
    file: &str,
    key: &str,
    a: &AxisEntry,
    lo: f64,
    hi: f64,
) -> Result<AxisValues, CampaignError> {
    match (a.steps, &a.step) {
        (Some(_), Some(_)) => Err(invalid(file, key, "give `steps` or `step`, not both")),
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
                .ok_or_else(|| invalid(file, &format!("{key}.step"), "must be a number > 0"))?;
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
            key,
            "a float range needs `steps` or `step` on a grid",
        )),
    }
}

/// Reads a campaign file, loads its base and checks every axis.
pub fn load_campaign(path: &Path) -> Result<Campaign, CampaignError> {
    load_campaign_with(path, &Overrides::default())
}

/// [`load_campaign`] with `set` (the command line's `--set`) applied to the base after the
/// file's `[set]` and before the axes.
pub fn load_campaign_with(path: &Path, set: &Overrides) -> Result<Campaign, CampaignError> {
    let file = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|source| {
        CampaignError::Config(ConfigError::Io {
            file: file.clone(),
            source,
        })
    })?;
    let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
    let stem = path.file_stem().map(|s| s.to_string_lossy().to_string());
    parse_campaign_with(&text, &file, &dir, stem, set)
}

/// TOML text as a table, or the parse error naming `file`.
fn parse_toml<T: serde::de::DeserializeOwned>(text: &str, file: &str) -> Result<T, CampaignError> {
    toml::from_str(text).map_err(|e| {
        CampaignError::Config(ConfigError::Parse {
            file: file.into(),
            message: e.to_string().trim_end().to_string(),
        })
    })
}

/// The base scenario: a file relative to `dir` (with the hash of its bytes), or the inline
/// table.
fn read_base(
    base: &Value,
    file: &str,
    dir: &Path,
) -> Result<(Value, Option<FileHash>), CampaignError> {
    match base {
        Value::String(p) => {
            let bp: PathBuf = dir.join(p);
            let bfile = bp.display().to_string();
            let btext = std::fs::read_to_string(&bp).map_err(|source| {
                CampaignError::Config(ConfigError::Io {
                    file: bfile.clone(),
                    source,
                })
            })?;
            let table = parse_toml::<toml::Table>(&btext, &bfile)?;
            Ok((
                Value::Table(table),
                Some(FileHash::of(&bfile, btext.as_bytes())),
            ))
        }
        Value::Table(t) => Ok((Value::Table(t.clone()), None)),
        _ => Err(invalid(
            file,
            "base",
            "must be a scenario path (relative to the campaign file) or an inline table",
        )),
    }
}

/// `[campaign] sample` and `samples`.
fn sampling(file: &str, c: &CampaignSection) -> Result<Sampling, CampaignError> {
    match c.sample.as_str() {
        "grid" => {
            if c.samples.is_some() {
                return Err(invalid(
                    file,
                    "campaign.samples",
                    "only read with sample = \"random\"",
                ));
            }
            Ok(Sampling::Grid)
        }
        "random" => match c.samples {
            Some(n) if n > 0 => Ok(Sampling::Random(n)),
            _ => Err(invalid(
                file,
                "campaign.samples",
                "sample = \"random\" needs samples > 0",
            )),
        },
        other => Err(invalid(
            file,
            "campaign.sample",
            format!("unknown sampling `{other}`: use \"grid\" or \"random\""),
        )),
    }
}

/// Every `[[axis]]`, checked against the schema on `base`. On a grid the runs so far
/// (`repeats` x the values of the axes up to this one) are counted after each axis, so that
/// many wide axes are refused one axis past the limit instead of all being expanded first
/// (60 axes of 1 000 000 values are 60 million values, gigabytes, in a few kB of text).
fn axes(
    file: &str,
    entries: &[AxisEntry],
    base: &Value,
    sampling: Sampling,
    repeats: u64,
) -> Result<Vec<Axis>, CampaignError> {
    let mut axes = Vec::with_capacity(entries.len().min(1024));
    let mut runs = Some(repeats);
    for (n, a) in entries.iter().enumerate() {
        let key = format!("axis[{n}].key");
        let path = parse_path(&a.key).ok_or_else(|| {
            invalid(
                file,
                &key,
                format!(
                    "`{}` is not a dotted key like `attack.fraction` or `attack.windows[1][1]`",
                    a.key
                ),
            )
        })?;
        if axes.iter().any(|x: &Axis| x.key == a.key) {
            return Err(invalid(file, &key, format!("`{}` is swept twice", a.key)));
        }
        let values = axis_values(file, n, a, sampling)?;
        let axis = Axis {
            key: a.key.clone(),
            path,
            values,
        };
        if let (Sampling::Grid, AxisValues::List(v)) = (sampling, &axis.values) {
            runs = runs.and_then(|r| r.checked_mul(v.len() as u64));
            if runs.is_none_or(|r| r > MAX_CAMPAIGN_RUNS) {
                return Err(invalid(
                    file,
                    &format!("axis[{n}]"),
                    format!(
                        "the grid has more than {MAX_CAMPAIGN_RUNS} runs (repeats x the \
                         values of the axes up to this one)"
                    ),
                ));
            }
        }
        check_fits(file, &key, &axis, base)?;
        axes.push(axis);
    }
    Ok(axes)
}

/// The key must exist in the schema with that kind of value: the first value is tried on the
/// base, since a typo would otherwise turn every run into an error row.
fn check_fits(file: &str, key: &str, axis: &Axis, base: &Value) -> Result<(), CampaignError> {
    let probe = match &axis.values {
        AxisValues::List(v) => v[0].clone(),
        AxisValues::Real(lo, _) => Value::Float(*lo),
        AxisValues::Integer(lo, _) => Value::Integer(*lo),
    };
    let mut trial = base.clone();
    set_path(&mut trial, &axis.path, probe).map_err(|r| invalid(file, key, r))?;
    if let Err(e) = trial.try_into::<ScenarioFile>() {
        return Err(invalid(
            file,
            key,
            format!(
                "`{}` does not fit the scenario schema: {}",
                axis.key,
                e.to_string().trim_end()
            ),
        ));
    }
    Ok(())
}

/// Refuses random campaigns of more than [`MAX_CAMPAIGN_RUNS`] runs (samples x repeats).
fn check_samples(file: &str, samples: u64, repeats: u64) -> Result<(), CampaignError> {
    if samples
        .checked_mul(repeats)
        .is_none_or(|t| t > MAX_CAMPAIGN_RUNS)
    {
        return Err(invalid(
            file,
            "campaign.samples",
            format!(
                "{samples} samples x {repeats} repeats is more than the limit of \
                 {MAX_CAMPAIGN_RUNS} runs"
            ),
        ));
    }
    Ok(())
}

/// `[campaign] seed_keys`, without the keys an axis sets.
fn seed_keys(
    file: &str,
    keys: &[String],
    axes: &[Axis],
) -> Result<Vec<(String, Vec<Segment>)>, CampaignError> {
    let mut out = Vec::new();
    for (n, k) in keys.iter().enumerate() {
        let p = parse_path(k).ok_or_else(|| {
            invalid(
                file,
                &format!("campaign.seed_keys[{n}]"),
                format!("`{k}` is not a dotted key"),
            )
        })?;
        if !axes.iter().any(|a| a.key == *k) {
            out.push((k.clone(), p));
        }
    }
    Ok(out)
}

/// `[outcome]`: the convergence criterion and the map's bins.
fn outcome(
    file: &str,
    o: Option<&OutcomeSection>,
) -> Result<(Criteria, (usize, usize)), CampaignError> {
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
        threshold: positive("outcome.threshold", o.and_then(|o| o.threshold), 0.1)?,
        window: positive("outcome.window", o.and_then(|o| o.window), 5.0)?,
    };
    let bins = (
        bins("outcome.frequency_bins", o.and_then(|o| o.frequency_bins))?,
        bins("outcome.fraction_bins", o.and_then(|o| o.fraction_bins))?,
    );
    Ok((criteria, bins))
}

/// Parses campaign text; `dir` resolves a relative base path, `file` names it in messages.
pub fn parse_campaign(
    text: &str,
    file: &str,
    dir: &Path,
    default_name: Option<String>,
) -> Result<Campaign, CampaignError> {
    parse_campaign_with(text, file, dir, default_name, &Overrides::default())
}

/// The base with `--set` applied; a key or value the schema refuses is named as `--set`'s.
fn apply_set(base: &mut Value, set: &Overrides) -> Result<(), CampaignError> {
    let named = |key: &str, reason: String| {
        CampaignError::Config(ConfigError::Invalid {
            file: "--set".into(),
            key: key.into(),
            reason,
        })
    };
    set.apply_to_table(base)
        .map_err(|e| named(&e.key, e.reason))?;
    if set.0.is_empty() {
        return Ok(());
    }
    match base.clone().try_into::<ScenarioFile>() {
        Ok(_) => Ok(()),
        Err(e) => {
            let keys: Vec<&str> = set.0.iter().map(|o| o.key.as_str()).collect();
            Err(named(
                &keys.join(", "),
                e.to_string().trim_end().to_string(),
            ))
        }
    }
}

/// [`parse_campaign`] with `set` applied to the base after `[set]`, before the axes.
pub fn parse_campaign_with(
    text: &str,
    file: &str,
    dir: &Path,
    default_name: Option<String>,
    set: &Overrides,
) -> Result<Campaign, CampaignError> {
    let raw: CampaignFile = parse_toml(text, file)?;
    let (mut base, base_hash) = read_base(&raw.base, file, dir)?;
    if let Some(set) = &raw.set {
        merge_table(&mut base, &Value::Table(set.clone()));
    }
    apply_set(&mut base, set)?;
    let c = &raw.campaign;
    let sampling = sampling(file, c)?;
    if c.repeats == 0 || c.repeats > 1_000_000 {
        return Err(invalid(
            file,
            "campaign.repeats",
            format!("must be 1..=1000000, got {}", c.repeats),
        ));
    }
    let axes = axes(file, &raw.axis, &base, sampling, c.repeats)?;
    if let Sampling::Random(n) = sampling {
        check_samples(file, n, c.repeats)?;
    }
    let seed_keys = seed_keys(file, &c.seed_keys, &axes)?;
    let (criteria, bins) = outcome(file, raw.outcome.as_ref())?;
    let name = c
        .name
        .clone()
        .or(default_name)
        .unwrap_or_else(|| "campaign".into());
    let definition = self_contained(text, file, &name, &base)?;
    Ok(Campaign {
        name,
        file: file.into(),
        base,
        axes,
        sampling,
        repeats: c.repeats,
        seed: c.seed,
        seed_keys,
        criteria,
        bins,
        inputs: InputHashes {
            campaign: FileHash::of(file, text.as_bytes()),
            base: base_hash,
            set: set_hash(set),
        },
        definition,
    })
}

/// The hash of the `--set` overrides (keys and values in order), none without any.
fn set_hash(set: &Overrides) -> Option<FileHash> {
    if set.0.is_empty() {
        return None;
    }
    let text: Vec<String> = set
        .0
        .iter()
        .map(|o| format!("{}={}", o.key, o.value))
        .collect();
    let text = text.join(" ");
    Some(FileHash::of(&format!("--set {text}"), text.as_bytes()))
}

/// The campaign file `text` with the base inline (`base`: `[set]` and `--set` merged),
/// no `[set]` and the name written out: the same runs from one file.
fn self_contained(
    text: &str,
    file: &str,
    name: &str,
    base: &Value,
) -> Result<toml::Table, CampaignError> {
    let mut t: toml::Table = parse_toml(text, file)?;
    t.remove("set");
    t.insert("base".into(), base.clone());
    let section = t
        .entry("campaign")
        .or_insert_with(|| Value::Table(toml::Table::new()));
    if let Value::Table(c) = section {
        c.insert("name".into(), Value::String(name.into()));
    }
    Ok(t)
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
            Sampling::Grid => self.grid_values(point),
            Sampling::Random(_) => self.random_values(point),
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

    /// The axis values of grid point `point`: last axis fastest, like nested loops in file
    /// order.
    fn grid_values(&self, point: u64) -> Vec<Value> {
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

    /// The axis values of random point `point`, drawn from the campaign seed.
    fn random_values(&self, point: u64) -> Vec<Value> {
        self.axes
            .iter()
            .enumerate()
            .map(|(n, a)| {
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
                        // In i128: the span of i64::MIN..=i64::MAX does not fit an i64.
                        let width = *hi as i128 - *lo as i128;
                        let span = (width + 1) as f64;
                        Value::Integer((*lo as i128 + ((u * span) as i128).min(width)) as i64)
                    }
                }
            })
            .collect()
    }

    /// The run's overrides: the repeat seed on every seed key, then the axis values.
    fn overrides(&self, spec: &RunSpec) -> (Overrides, Overrides) {
        let seeds = self
            .seed_keys
            .iter()
            .map(|(key, path)| Override {
                key: key.clone(),
                path: path.clone(),
                value: Value::Integer(spec.seed as i64),
            })
            .collect();
        let axes = self
            .axes
            .iter()
            .zip(&spec.values)
            .map(|(a, x)| Override {
                key: a.key.clone(),
                path: a.path.clone(),
                value: x.clone(),
            })
            .collect();
        (Overrides(seeds), Overrides(axes))
    }

    /// The run's scenario table: base, axis values, repeat seed.
    pub fn scenario_value(&self, spec: &RunSpec) -> Result<Value, String> {
        let mut v = self.base.clone();
        let (seeds, axes) = self.overrides(spec);
        seeds.apply_to_table(&mut v).map_err(|e| e.reason)?;
        axes.apply_to_table(&mut v).map_err(|e| e.to_string())?;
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

    /// Builds and validates the scenario of every point among `ids` (ascending run ids; the
    /// repeats of a point differ only in their seeds, so the first is checked): a bad axis
    /// value is reported before the first run, not as error rows after it.
    /// The ids are split among the cores; the error reported is the one of the lowest id.
    pub fn check_runs(&self, ids: &[u64]) -> Result<(), ConfigError> {
        let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
        let chunk = ids.len().div_ceil(threads).max(1024);
        let errors: Vec<ConfigError> = std::thread::scope(|s| {
            let workers: Vec<_> = ids
                .chunks(chunk)
                .map(|part| s.spawn(move || self.check_in_order(part)))
                .collect();
            workers
                .into_iter()
                .filter_map(|w| w.join().ok().and_then(Result::err))
                .collect()
        });
        errors.into_iter().next().map_or(Ok(()), Err)
    }

    /// [`Campaign::check_runs`] on one thread, stopping at the first bad point.
    fn check_in_order(&self, ids: &[u64]) -> Result<(), ConfigError> {
        let mut last_point = None;
        for &id in ids {
            let spec = self.run(id);
            if last_point == Some(spec.point) {
                continue;
            }
            last_point = Some(spec.point);
            self.scenario(&spec)
                .map_err(|e| self.name_values(&spec, e))?;
        }
        Ok(())
    }

    /// `e` with the run's axis values appended, so the message says which value is wrong.
    fn name_values(&self, spec: &RunSpec, e: ConfigError) -> ConfigError {
        let values: Vec<String> = self
            .axes
            .iter()
            .zip(&spec.values)
            .map(|(a, v)| format!("{} = {v}", a.key))
            .collect();
        if values.is_empty() {
            return e;
        }
        let at = format!("at the point {}", values.join(", "));
        match e {
            ConfigError::Invalid { file, key, reason } => ConfigError::Invalid {
                file,
                key,
                reason: format!("{reason} ({at})"),
            },
            ConfigError::Parse { file, message } => ConfigError::Parse {
                file,
                message: format!("{message} ({at})"),
            },
            other => other,
        }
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
