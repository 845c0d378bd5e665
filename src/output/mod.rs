//! The run folder (docs/formats.md): `trajectory.csv`, `summary.json`, `scenario.toml`,
//! `attacks.csv`, `spacing.svg`, `velocity.svg`. One writer for the offline simulator and the
//! emulator, and one way to put a folder in place ([`Staging`]).

pub mod compare_figure;
pub mod emulated;
pub mod latency_figure;
pub mod plot;
pub mod provenance;
pub mod sha256;
pub mod staging;
pub mod tolerance_figure;

use crate::core::metrics::{Collision, RunMetrics, Trajectory, VehicleMetrics};
use crate::core::{AttackStats, OnCollision, RuleKind, RuleTally, Scenario};
pub use emulated::{
    EmulatorSummary, Fault, LatencyPath, MissCauses, ProcessSummary, SpawnedProcess,
};
use plot::{Panel, Series, Shading};
pub use provenance::{Provenance, Stamped, Tool};
use serde::{Deserialize, Serialize};
pub use staging::{Staging, OUTPUT_MARKERS};
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Writing the run folder failed.
#[derive(Debug, Error)]
pub enum OutputError {
    /// File system error with the path.
    #[error("cannot write {path}: {source}")]
    Io {
        /// File or folder.
        path: PathBuf,
        /// OS error.
        source: std::io::Error,
    },
    /// JSON encoding failed.
    #[error("cannot encode {path}: {source}")]
    Json {
        /// File.
        path: PathBuf,
        /// Encoder error.
        source: serde_json::Error,
    },
    /// `--out` names something the outputs must not replace (a user mistake).
    #[error("--out {}: {reason}", path.display())]
    NotReplaceable {
        /// The `--out` given.
        path: PathBuf,
        /// Why not.
        reason: String,
    },
    /// The finished outputs could not be moved into place.
    #[error("cannot move {} into place as {}: {source}", partial.display(), target.display())]
    Commit {
        /// The staging folder, kept.
        partial: PathBuf,
        /// `--out`.
        target: PathBuf,
        /// OS error.
        source: std::io::Error,
    },
    /// The new outputs are in place but the previous folder could not be removed.
    #[error(
        "the outputs are in {}, but the previous ones could not be removed from {}: {source}",
        target.display(),
        old.display()
    )]
    OldNotRemoved {
        /// `--out`.
        target: PathBuf,
        /// Where the previous outputs are now.
        old: PathBuf,
        /// OS error.
        source: std::io::Error,
    },
}

/// Percentiles of one measured latency path (microseconds).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LatencyStats {
    /// Median.
    pub p50: f64,
    /// 90th percentile.
    pub p90: f64,
    /// 99th percentile.
    pub p99: f64,
    /// 99.9th percentile.
    pub p999: f64,
    /// Largest sample.
    pub max: f64,
    /// Number of samples.
    pub samples: u64,
}

/// `summary.json`.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    /// Scenario name.
    pub scenario: String,
    /// DoS strategy.
    pub strategy: String,
    /// `sim`, `emulator-lockstep` or `emulator-realtime`.
    pub engine: String,
    /// Whether a gap reached 0.
    pub collision: bool,
    /// First collision, if any.
    pub first_collision: Option<Collision>,
    /// Smallest gap of any pair (m).
    pub min_gap: f64,
    /// Per-follower figures.
    pub vehicles: Vec<VehicleMetrics>,
    /// Realised attack statistics of the DoS-like windows (`[attack]`, `dos` and `queue`
    /// rules; `core::dos_like`).
    pub attack: AttackStats,
    /// With `[[attack.rule]]`: the realised counts of `[attack]` and every rule, per link.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub attack_rules: Vec<RuleTally>,
    /// Control steps recorded (K + 1, fewer when the run stopped at a collision).
    pub steps: usize,
    /// Simulated seconds (the time of the last recorded step).
    pub duration: f64,
    /// What the run did at its first collision (`scenario.on_collision`).
    pub on_collision: &'static str,
    /// Emulator only: per measured path.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub latency: Option<BTreeMap<LatencyPath, LatencyStats>>,
    /// Emulator only: commands that missed their deadline.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub deadline_misses: Option<u64>,
    /// Emulator only: anything else worth keeping (processes, packet counts, faults).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub emulator: Option<EmulatorSummary>,
    /// `sim --certificate`: the certified bands and whether the run stayed inside them.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub certified_band: Option<BandCheck>,
}

/// A run against the certified band `|e_i(t)| <= r_i(t)` of a safety bound.
#[derive(Debug, Clone, Serialize)]
pub struct BandCheck {
    /// Certificate file.
    pub certificate: String,
    /// `formation` (forced bound) or `certified` (forced plus the free envelope).
    pub start: &'static str,
    /// Per follower, the largest `|e_i(t)| / r_i(t)` over the run (<= 1: inside).
    pub largest_ratio: Vec<f64>,
    /// Whether every follower stayed inside its band at every step.
    pub inside: bool,
    /// The band's radius per follower at t = 0 (m).
    pub radius_at_start: Vec<f64>,
    /// The smallest radius per follower over the run (m).
    pub radius_min: Vec<f64>,
}

impl BandCheck {
    /// The check of `traj` against `radius(i, t)` and the spacing panel's bands.
    pub fn of_run(
        certificate: String,
        start: &'static str,
        traj: &Trajectory,
        radius: impl Fn(usize, f64) -> f64,
    ) -> (Self, Vec<plot::Band>) {
        let n = traj.followers;
        let mut ratio = vec![0.0f64; n];
        let mut low = vec![f64::INFINITY; n];
        let mut bands: Vec<plot::Band> = (0..n)
            .map(|i| plot::Band {
                series: i,
                radius: Vec::with_capacity(traj.steps()),
            })
            .collect();
        for s in 0..traj.steps() {
            for r in traj.step_rows(s) {
                let i = r.vehicle - 1;
                let b = radius(i, r.t);
                ratio[i] = ratio[i].max(r.spacing_error.abs() / b);
                low[i] = low[i].min(b);
                bands[i].radius.push((r.t, b));
            }
        }
        let check = BandCheck {
            certificate,
            start,
            inside: ratio.iter().all(|r| *r <= 1.0),
            largest_ratio: ratio,
            radius_at_start: (0..n).map(|i| radius(i, 0.0)).collect(),
            radius_min: low,
        };
        (check, bands)
    }
}

/// The configured duration when every step was recorded, else the time of the last one.
fn recorded_duration(scn: &Scenario, traj: &Trajectory) -> f64 {
    match traj.steps().checked_sub(1) {
        Some(s) if s as u64 != scn.timing.steps => traj.step_rows(s).first().map_or(0.0, |r| r.t),
        Some(_) => scn.timing.duration,
        None => 0.0,
    }
}

impl Summary {
    /// Summary of a run's metrics.
    pub fn new(scn: &Scenario, metrics: &RunMetrics, traj: &Trajectory, engine: &str) -> Self {
        Self {
            scenario: scn.name.clone(),
            strategy: scn.strategy.name().to_string(),
            engine: engine.to_string(),
            collision: metrics.collision,
            first_collision: metrics.first_collision,
            min_gap: metrics.min_gap,
            vehicles: metrics.vehicles.clone(),
            attack: crate::core::dos_like(scn).stats(scn.timing.duration),
            attack_rules: if scn.rules.is_empty() {
                Vec::new()
            } else {
                crate::core::realised_tallies(scn)
            },
            steps: traj.steps(),
            duration: recorded_duration(scn, traj),
            on_collision: scn.on_collision.name(),
            latency: None,
            deadline_misses: None,
            emulator: None,
            certified_band: None,
        }
    }
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> OutputError + '_ {
    move |source| OutputError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Writes `text` to `dir/name`.
pub fn write_text(dir: &Path, name: &str, text: &str) -> Result<PathBuf, OutputError> {
    let path = dir.join(name);
    std::fs::write(&path, text).map_err(io_err(&path))?;
    Ok(path)
}

/// Writes any serialisable value as pretty JSON to `dir/name`.
pub fn write_json<T: Serialize>(dir: &Path, name: &str, v: &T) -> Result<PathBuf, OutputError> {
    let path = dir.join(name);
    let text = serde_json::to_string_pretty(v).map_err(|source| OutputError::Json {
        path: path.clone(),
        source,
    })?;
    std::fs::write(&path, text + "\n").map_err(io_err(&path))?;
    Ok(path)
}

/// Header of `trajectory.csv`: after `attacked`, one 0/1 column per attack kind
/// ([`RuleKind::ALL`], named by [`RuleKind::name`]): whether that kind acted on one of the
/// follower's incoming links at that step.
pub const TRAJECTORY_HEADER: &str =
    "t,vehicle,p,v,a,u,spacing_error,mode,attacked,dos,delay,queue,replay,fdi,burst_loss,latency";

/// Writes `trajectory.csv`: per control step the leader's row (vehicle 0, `u` its
/// acceleration, spacing error, mode and attacked 0), then one row per follower. Floats are
/// printed with Rust's shortest round-trip form, so reading them back gives the same bits.
pub fn write_trajectory(dir: &Path, traj: &Trajectory) -> Result<PathBuf, OutputError> {
    let path = dir.join("trajectory.csv");
    let f = std::fs::File::create(&path).map_err(io_err(&path))?;
    let mut w = std::io::BufWriter::new(f);
    let mut body = || -> std::io::Result<()> {
        writeln!(w, "{TRAJECTORY_HEADER}")?;
        for (s, leader) in traj.leader.iter().enumerate() {
            let rows = traj.step_rows(s);
            if let Some(first) = rows.first() {
                // The leader follows its profile: its command is its acceleration.
                let (p, v, a) = (leader[0], leader[1], leader[2]);
                writeln!(w, "{},0,{p},{v},{a},{a},0,0,0,0,0,0,0,0,0,0", first.t)?;
            }
            for r in rows {
                write!(
                    w,
                    "{},{},{},{},{},{},{},{},{}",
                    r.t, r.vehicle, r.p, r.v, r.a, r.u, r.spacing_error, r.mode, r.attacked
                )?;
                for kind in RuleKind::ALL {
                    write!(w, ",{}", u8::from(r.kinds & kind.bit() != 0))?;
                }
                writeln!(w)?;
            }
        }
        w.flush()
    };
    body().map_err(io_err(&path))?;
    Ok(path)
}

/// The effective scenario's file name in a run folder (and in the emulator's `processes/`).
pub const SCENARIO_FILE: &str = "scenario.toml";

/// Writes `dir/scenario.toml`: the effective scenario's text (`config::effective_text`),
/// the one writer of that file for every command.
pub fn write_scenario(dir: &Path, text: &str) -> Result<PathBuf, OutputError> {
    write_text(dir, SCENARIO_FILE, text)
}

/// Header of `attacks.csv`.
pub const ATTACKS_HEADER: &str = "rule,kind,start,end,targets";

/// Writes `attacks.csv`: every window of the scenario's attack, one row each: first the
/// `[attack]` section's (rule `0`, kind `window`, `periodic` or `random` after where the
/// windows come from), then each `[[attack.rule]]`'s (rule `rule[i]`, kind the rule's kind;
/// an always-on rule has one row over the whole run), with `[start, end)` in seconds and
/// the targeted links.
pub fn write_attacks(dir: &Path, scn: &Scenario) -> Result<PathBuf, OutputError> {
    let a = &scn.attack;
    let (kind, targets) = (a.origin.name(), a.targets.label());
    let mut text = format!("{ATTACKS_HEADER}\n");
    for w in &a.windows {
        text.push_str(&format!("0,{kind},{},{},{targets}\n", w.start, w.end));
    }
    for (i, r) in scn.rules.iter().enumerate() {
        let (kind, targets) = (r.action.kind().name(), r.schedule.targets.label());
        let whole = [crate::core::DosWindow {
            start: 0.0,
            end: scn.timing.duration,
        }];
        let windows = if r.always {
            &whole[..]
        } else {
            &r.schedule.windows
        };
        for w in windows {
            text.push_str(&format!(
                "rule[{i}],{kind},{},{},{targets}\n",
                w.start, w.end
            ));
        }
    }
    write_text(dir, "attacks.csv", &text)
}

/// Colour of an attack kind's shading in the figures.
pub fn kind_colour(kind: RuleKind) -> &'static str {
    match kind {
        RuleKind::Dos => "#d62728",
        RuleKind::Delay => "#ff7f0e",
        RuleKind::Queue => "#9467bd",
        RuleKind::Replay => "#8c564b",
        RuleKind::Fdi => "#e377c2",
        RuleKind::BurstLoss => "#7f7f7f",
        RuleKind::Latency => "#bcbd22",
    }
}

/// Per attack kind, the steps at which it acted on some follower (`FollowerRow::kinds`),
/// merged into intervals `[t_k, t_k + control_dt)`. A kind acting over the whole run (the
/// always-on `latency`) is not shaded: it goes into `notes` instead.
fn kind_shading(traj: &Trajectory, control_dt: f64, notes: &mut Vec<String>) -> Vec<Shading> {
    let steps = traj.steps();
    let mut out = Vec::new();
    for kind in RuleKind::ALL {
        let mut intervals: Vec<(f64, f64)> = Vec::new();
        let mut acting_steps = 0;
        for s in 0..steps {
            let rows = traj.step_rows(s);
            if !rows.iter().any(|r| r.kinds & kind.bit() != 0) {
                continue;
            }
            acting_steps += 1;
            let t = rows[0].t;
            match intervals.last_mut() {
                Some(last) if (last.1 - t).abs() < 1e-9 * control_dt.max(1.0) + 1e-12 => {
                    last.1 = t + control_dt
                }
                _ => intervals.push((t, t + control_dt)),
            }
        }
        if acting_steps == 0 {
            continue;
        }
        if acting_steps == steps {
            notes.push(format!("{} on every step", kind.name()));
            continue;
        }
        let label = match kind {
            RuleKind::Dos => "DoS".to_string(),
            k => k.name().replace('_', " "),
        };
        out.push(Shading {
            label,
            colour: kind_colour(kind),
            intervals,
        });
    }
    out
}

/// Spacing-error and velocity figures with the attack shaded per kind where it acted.
pub fn trajectory_panels(scn: &Scenario, traj: &Trajectory, title: &str) -> (Panel, Panel) {
    let n = traj.followers;
    let mut notes = Vec::new();
    let shading = kind_shading(traj, scn.timing.control_dt, &mut notes);
    let mut spacing = Vec::with_capacity(n);
    let mut velocity = Vec::with_capacity(n + 1);
    velocity.push(Series {
        label: "leader".into(),
        points: (0..traj.steps())
            .map(|s| (traj.step_rows(s)[0].t, traj.leader[s][1]))
            .collect(),
    });
    for i in 0..n {
        let rows = (0..traj.steps()).map(|s| traj.step_rows(s)[i]);
        spacing.push(Series {
            label: format!("e{}", i + 1),
            points: rows.clone().map(|r| (r.t, r.spacing_error)).collect(),
        });
        velocity.push(Series {
            label: format!("v{}", i + 1),
            points: rows.map(|r| (r.t, r.v)).collect(),
        });
    }
    // The first collision, on both panels; a run that stopped there says so.
    let collision = RunMetrics::from_trajectory(traj, scn.gap, scn.vehicle_length).first_collision;
    let vlines = collision
        .map(|c| {
            let how = match scn.on_collision {
                OnCollision::Stop => "run stopped",
                OnCollision::Continue => "run continues",
            };
            vec![(
                c.t,
                format!("collision {}-{} at {:.2} s ({how})", c.ahead, c.behind, c.t),
            )]
        })
        .unwrap_or_default();
    let base = Panel {
        x_label: "time t (s)".into(),
        shading,
        notes,
        vlines,
        ..Panel::default()
    };
    (
        Panel {
            title: format!("Spacing errors: {title}"),
            y_label: "spacing error e_i (m)".into(),
            series: spacing,
            hlines: vec![(scn.vehicle_length - scn.gap, "collision (gap 0)".into())],
            ..base.clone()
        },
        Panel {
            title: format!("Velocities: {title}"),
            y_label: "velocity v_i (m/s)".into(),
            series: velocity,
            ..base
        },
    )
}

/// What makes a run folder self-describing and replayable: the effective scenario's text
/// (`scenario.toml`) and the provenance `summary.json` ends with.
#[derive(Debug, Clone)]
pub struct RunOrigin {
    /// `config::effective_text` of the scenario the run used.
    pub scenario_toml: String,
    /// Tool, scenario file and hash, command, time.
    pub provenance: Provenance,
}

/// Writes the run folder's files into `dir` (a [`Staging`] folder, or a folder inside one)
/// and returns the summary path.
pub fn write_run(
    dir: &Path,
    scn: &Scenario,
    traj: &Trajectory,
    summary: &Summary,
    origin: &RunOrigin,
) -> Result<PathBuf, OutputError> {
    write_run_banded(dir, scn, traj, summary, origin, Vec::new())
}

/// [`write_run`] with certified bands drawn on the spacing errors (`sim --certificate`).
pub fn write_run_banded(
    dir: &Path,
    scn: &Scenario,
    traj: &Trajectory,
    summary: &Summary,
    origin: &RunOrigin,
    bands: Vec<plot::Band>,
) -> Result<PathBuf, OutputError> {
    std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    write_trajectory(dir, traj)?;
    write_scenario(dir, &origin.scenario_toml)?;
    write_attacks(dir, scn)?;
    let title = format!("{} ({})", scn.name, scn.strategy.name());
    let (mut spacing, velocity) = trajectory_panels(scn, traj, &title);
    if !bands.is_empty() {
        let reach = traj
            .rows
            .iter()
            .fold(0.0, |a: f64, r| a.max(r.spacing_error.abs()));
        let beyond: Vec<String> = bands
            .iter()
            .filter(|b| b.max_radius() > plot::BAND_REACH * reach)
            .map(|b| format!("e{} <= {:.3} m", b.series + 1, b.max_radius()))
            .collect();
        spacing.notes.push("dashed: certified |e_i| bands".into());
        if !beyond.is_empty() {
            spacing.notes.push("beyond the axis:".into());
            spacing.notes.extend(beyond);
        }
        spacing.bands = bands;
    }
    write_text(dir, "spacing.svg", &plot::render(&[spacing]))?;
    write_text(dir, "velocity.svg", &plot::render(&[velocity]))?;
    let stamped = Stamped {
        body: summary,
        provenance: &origin.provenance,
    };
    write_json(dir, "summary.json", &stamped)
}
