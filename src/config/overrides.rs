//! The one way to change a scenario file before validation: dotted-key overrides such as
//! `attack.windows[1][0] = 2.5`, set on the file's TOML table and read back through the schema.
//! Campaign axes and seed keys, `platoon run --strategy/--control-rate/--plant-rate` and the
//! gains `platoon synth --write-scenario` writes all go through it.

use super::checks::shown;
use super::{
    load_scenario_file, validate, ConfigError, ScenarioFile, MAX_CONTROL_RATE, MAX_PLANT_RATE,
};
use crate::core::scenario::{Scenario, Strategy};
use std::path::Path;
use thiserror::Error;
use toml::Value;

/// One step of a dotted key: a table key or an array index.
#[derive(Debug, Clone, PartialEq)]
pub enum Segment {
    /// Table key.
    Key(String),
    /// Array index.
    Index(usize),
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

/// Deep merge of a partial scenario: tables merge key by key, anything else replaces.
pub fn merge_table(into: &mut Value, from: &Value) {
    match (into, from) {
        (Value::Table(a), Value::Table(b)) => {
            for (k, v) in b {
                match a.get_mut(k) {
                    Some(slot) => merge_table(slot, v),
                    None => {
                        a.insert(k.clone(), v.clone());
                    }
                }
            }
        }
        (slot, v) => *slot = v.clone(),
    }
}

/// An override that cannot be applied: its key and why.
#[derive(Debug, Clone, PartialEq, Error)]
#[error("{key}: {reason}")]
pub struct OverrideError {
    /// Dotted key.
    pub key: String,
    /// What is wrong.
    pub reason: String,
}

impl OverrideError {
    /// The same failure as an invalid key of scenario file `file`.
    pub fn in_file(self, file: &str) -> ConfigError {
        ConfigError::Invalid {
            file: file.into(),
            key: self.key,
            reason: self.reason,
        }
    }
}

/// One dotted key and the value it sets.
#[derive(Debug, Clone, PartialEq)]
pub struct Override {
    /// The key as written (messages).
    pub key: String,
    /// Its segments.
    pub path: Vec<Segment>,
    /// The value it sets.
    pub value: Value,
}

/// Overrides in the order they are applied (a later one wins on the same key).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Overrides(pub Vec<Override>);

impl Overrides {
    /// Adds `key = value`; fails when `key` is not a dotted key.
    pub fn set(&mut self, key: &str, value: Value) -> Result<(), OverrideError> {
        let path = parse_path(key).ok_or_else(|| OverrideError {
            key: key.into(),
            reason: "not a dotted key like `attack.fraction` or `attack.windows[1][1]`".into(),
        })?;
        self.0.push(Override {
            key: key.into(),
            path,
            value,
        });
        Ok(())
    }

    /// Adds `key = value` for a key of plain table names (no indices), known to be well formed.
    fn set_table_key(&mut self, key: &str, value: Value) {
        self.0.push(Override {
            key: key.into(),
            path: key.split('.').map(|k| Segment::Key(k.into())).collect(),
            value,
        });
    }

    /// Sets every override in the TOML table `root` (the raw scenario, possibly partial).
    pub fn apply_to_table(&self, root: &mut Value) -> Result<(), OverrideError> {
        for o in &self.0 {
            set_path(root, &o.path, o.value.clone()).map_err(|reason| OverrideError {
                key: o.key.clone(),
                reason,
            })?;
        }
        Ok(())
    }

    /// `raw` with every override set, read back through the schema.
    pub fn apply(&self, raw: &ScenarioFile) -> Result<ScenarioFile, OverrideError> {
        if self.0.is_empty() {
            return Ok(raw.clone());
        }
        let failed = |reason: String| OverrideError {
            key: self
                .0
                .iter()
                .map(|o| o.key.as_str())
                .collect::<Vec<_>>()
                .join(", "),
            reason,
        };
        let mut table = Value::try_from(raw).map_err(|e| failed(e.to_string()))?;
        self.apply_to_table(&mut table)?;
        table
            .try_into()
            .map_err(|e: toml::de::Error| failed(e.to_string().trim_end().to_string()))
    }
}

/// One `--set KEY=VALUE`: the campaign's dotted key, and a TOML value (`2.5`, `[1, 2]`,
/// `"text"`, `true`); a bare word such as `hold` is taken as a string.
pub fn parse_assignment(text: &str) -> Result<(String, Value), OverrideError> {
    let Some((key, value)) = text.split_once('=') else {
        return Err(OverrideError {
            key: text.into(),
            reason: "expected KEY=VALUE, e.g. `attack.windows=[[10.0, 12.0]]`".into(),
        });
    };
    let (key, value) = (key.trim(), value.trim());
    let parsed = toml::from_str::<toml::Table>(&format!("v = {value}"))
        .ok()
        .and_then(|mut t| t.remove("v"));
    let bare_word = !value.is_empty()
        && value
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || "_-.".contains(c));
    match parsed {
        Some(v) => Ok((key.to_string(), v)),
        None if bare_word => Ok((key.to_string(), Value::String(value.into()))),
        None => Err(OverrideError {
            key: key.into(),
            reason: format!("`{value}` is not a TOML value"),
        }),
    }
}

/// The command-line overrides of the scenario file: `--set`, `--seed`, `--duration` of every
/// subcommand that reads a scenario, and `platoon run`'s strategy and rates.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RunOverrides {
    /// `--set KEY=VALUE` (and `--seed`, `--duration`), applied first, in order.
    pub set: Overrides,
    /// `controller.strategy`.
    pub strategy: Option<Strategy>,
    /// Control rate (Hz): `scenario.control_dt = 1 / rate`.
    pub control_rate: Option<f64>,
    /// Plant rate (Hz): `scenario.plant_dt = 1 / rate`.
    pub plant_rate: Option<f64>,
    /// Real-time speed factor of `platoon run` (`--speed`): the wall-clock rates are the
    /// scenario's times it, and they are checked against the clock; `None` offline (`sim`,
    /// `analyze`, `synth`), where no clock serves them.
    pub speed: Option<f64>,
}

impl RunOverrides {
    /// The overrides of `--strategy`, `--control-rate` and `--plant-rate`.
    pub fn new(
        strategy: Option<Strategy>,
        control_rate: Option<f64>,
        plant_rate: Option<f64>,
    ) -> Self {
        Self {
            set: Overrides::default(),
            strategy,
            control_rate,
            plant_rate,
            speed: Some(1.0),
        }
    }

    /// Only `--set`-style overrides, offline (`sim`, `analyze`, `synth`).
    pub fn with_set(set: Overrides) -> Self {
        Self {
            set,
            speed: None,
            ..Self::new(None, None, None)
        }
    }

    /// The same, run `speed` times faster than real time (`--speed`).
    pub fn at_speed(self, speed: f64) -> Self {
        Self {
            speed: Some(speed),
            ..self
        }
    }

    /// As dotted-key overrides of `raw`; a new control rate moves the beacon period with it
    /// when the two were equal.
    pub fn overrides(&self, raw: &ScenarioFile) -> Overrides {
        let mut out = self.set.clone();
        if let Some(s) = self.strategy {
            out.set_table_key("controller.strategy", Value::String(s.name().into()));
        }
        if let Some(hz) = self.control_rate {
            let old = raw.scenario.control_dt;
            let same_beacon = raw.scenario.v2v_dt.is_none_or(|v| (v - old).abs() < 1e-12);
            out.set_table_key("scenario.control_dt", Value::Float(1.0 / hz));
            if same_beacon {
                out.set_table_key("scenario.v2v_dt", Value::Float(1.0 / hz));
            }
        }
        if let Some(hz) = self.plant_rate {
            out.set_table_key("scenario.plant_dt", Value::Float(1.0 / hz));
        }
        out
    }
}

/// Reads `scenario`, applies `platoon run`'s overrides and validates the result.
pub fn effective_scenario(
    scenario: &Path,
    run: &RunOverrides,
) -> Result<(ScenarioFile, Scenario), ConfigError> {
    let file = scenario.display().to_string();
    let raw = load_scenario_file(scenario)?;
    let raw = run
        .overrides(&raw)
        .apply(&raw)
        .map_err(|e| e.in_file(&file))?;
    run.check_rates(&raw, &file)?;
    let scn = validate(&raw, &file)?;
    Ok((raw, scn))
}

impl RunOverrides {
    /// Refuses plant and control rates the real-time clock cannot serve, at the run's speed;
    /// the error names `--speed` when only the speed makes the rate too fast, else the flag
    /// when it set the rate, else the scenario key. Runs before `validate`, whose step limits
    /// would otherwise name only the key; periods that are not > 0 are left to it.
    fn check_rates(&self, raw: &ScenarioFile, file: &str) -> Result<(), ConfigError> {
        let Some(speed) = self.speed else {
            return Ok(());
        };
        let t = &raw.scenario;
        let rates = [
            (
                "--plant-rate",
                self.plant_rate,
                "scenario.plant_dt",
                t.plant_dt,
                MAX_PLANT_RATE,
            ),
            (
                "--control-rate",
                self.control_rate,
                "scenario.control_dt",
                t.control_dt,
                MAX_CONTROL_RATE,
            ),
        ];
        for (flag, given, key, dt, max) in rates {
            if !(dt.is_finite() && dt > 0.0) {
                continue;
            }
            let hz = 1.0 / dt;
            // A relative margin, so that exactly the limit (1 / (1 / max)) passes.
            let too_fast = |hz: f64| hz > max * (1.0 + 1e-9);
            if too_fast(hz * speed) {
                let (key, what) = match given {
                    _ if !too_fast(hz) => (
                        "--speed",
                        format!(
                            "{} (the {} Hz of {key} run at {} Hz)",
                            shown(speed),
                            shown(hz),
                            shown(hz * speed)
                        ),
                    ),
                    Some(given) => (flag, format!("{} Hz", shown(given))),
                    None => (key, format!("{} s ({} Hz)", shown(dt), shown(hz))),
                };
                return Err(ConfigError::Invalid {
                    file: file.into(),
                    key: key.into(),
                    reason: format!(
                        "{what} is faster than platoon run's real-time clock serves (at most {max} Hz)"
                    ),
                });
            }
        }
        Ok(())
    }
}

/// The `gains.K` and `gains.G` overrides of synthesised gains; `g` has one column per measured
/// output (written as G's flat column for one output, else as its 3 rows).
pub fn gain_overrides(k: &[f64; 3], g: &[[f64; 3]]) -> Overrides {
    let floats = |xs: &mut dyn Iterator<Item = f64>| Value::Array(xs.map(Value::Float).collect());
    let g_value = if g.len() == 1 {
        floats(&mut g[0].iter().copied())
    } else {
        Value::Array(
            (0..3)
                .map(|i| floats(&mut g.iter().map(|col| col[i])))
                .collect(),
        )
    };
    let mut out = Overrides::default();
    out.set_table_key("gains.K", floats(&mut k.iter().copied()));
    out.set_table_key("gains.G", g_value);
    out
}

/// Puts synthesised gains into `raw` (see [`gain_overrides`]).
pub fn set_gains(
    raw: &mut ScenarioFile,
    k: &[f64; 3],
    g: &[[f64; 3]],
) -> Result<(), OverrideError> {
    *raw = gain_overrides(k, g).apply(raw)?;
    Ok(())
}

/// The text of `raw` as a scenario file named `file`, checked to validate so it loads again.
pub fn scenario_text(raw: &ScenarioFile, file: &str) -> Result<String, ConfigError> {
    let text = toml::to_string(raw).map_err(|e| ConfigError::Encode {
        file: file.into(),
        message: e.to_string(),
    })?;
    validate(raw, file)?;
    Ok(text)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ObserverGainEntry;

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

    const THESIS: &str = "[scenario]\nduration = 1.0\ncontrol_dt = 0.02\n[platoon]\nfollowers = 2\ngap = 5.0\n[noise]\nseed = 3\n";

    fn thesis() -> ScenarioFile {
        super::super::parse_scenario_file(THESIS, "t.toml").unwrap_or_else(|e| panic!("{e}"))
    }

    #[test]
    fn overrides_set_keys_and_keep_the_rest() {
        let raw = thesis();
        let same = Overrides::default()
            .apply(&raw)
            .map(|r| toml::to_string(&r).ok());
        assert_eq!(same, Ok(toml::to_string(&raw).ok()));
        let mut o = Overrides::default();
        assert!(o.set("noise.sensor_std", Value::Float(0.5)).is_ok());
        assert!(o.set("noise..x", Value::Float(0.5)).is_err());
        let changed = o.apply(&raw).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(changed.noise.sensor_std, Some(0.5));
        assert_eq!(changed.noise.seed, Some(3));
        let mut bad = Overrides::default();
        assert!(bad.set("platoon.gap[0]", Value::Float(1.0)).is_ok());
        let e = bad.apply(&raw).err().map(|e| e.key);
        assert_eq!(e.as_deref(), Some("platoon.gap[0]"));
    }

    #[test]
    fn run_overrides_move_the_beacon_with_the_control_rate() {
        let raw = thesis();
        let run = RunOverrides::new(Some(Strategy::Hold), Some(50.0), Some(500.0));
        let r = run
            .overrides(&raw)
            .apply(&raw)
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(r.controller.strategy, Some(Strategy::Hold));
        assert_eq!(r.scenario.control_dt, 0.02);
        assert_eq!(r.scenario.v2v_dt, Some(0.02));
        assert_eq!(r.scenario.plant_dt, 0.002);
    }

    #[test]
    fn gains_are_written_as_a_column_or_as_rows() {
        let mut raw = thesis();
        let k = [-1.0, -2.0, -3.0];
        assert!(set_gains(&mut raw, &k, &[[1.0, 2.0, 3.0]]).is_ok());
        assert_eq!(raw.gains.k, Some(k.to_vec()));
        assert!(
            matches!(&raw.gains.g, Some(ObserverGainEntry::Column(c)) if c == &[1.0, 2.0, 3.0])
        );
        assert!(set_gains(&mut raw, &k, &[[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]).is_ok());
        let rows = vec![vec![1.0, 4.0], vec![2.0, 5.0], vec![3.0, 6.0]];
        assert!(matches!(&raw.gains.g, Some(ObserverGainEntry::Matrix(m)) if m == &rows));
    }
}
