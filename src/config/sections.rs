//! Checks of the plain sections (`[scenario]`, `[platoon]`, `[vehicle]`, `[leader]`, `[gains]`,
//! `[controller]`, `[noise]`), in the order `validate` runs them.

use super::checks::{shown, Checker};
use super::schema::{
    ControllerSection, GainsSection, LeaderSection, NoiseSection, ObserverGainEntry,
    PlatoonSection, ScenarioSection, VehicleSection,
};
use super::{ConfigError, MAX_FOLLOWERS, MAX_PLANT_STEPS, MAX_RECORDED_ROWS, TAU_RANGE};
use crate::core::model::{LeaderProfile, ProfileBreakpoint};
use crate::core::scenario::{NoiseSpec, Timing, THESIS_G, THESIS_K};
use nalgebra::{Matrix3, RowVector3, Vector3};

/// `[scenario]`: run length and the three periods, each a whole multiple of the next.
pub(super) fn timing(ck: &Checker, s: &ScenarioSection) -> Result<Timing, ConfigError> {
    let duration = ck.positive("scenario.duration", s.duration)?;
    let plant_dt = ck.positive("scenario.plant_dt", s.plant_dt)?;
    let control_dt = ck.positive("scenario.control_dt", s.control_dt)?;
    if !(control_dt / plant_dt).is_finite() {
        return Err(ck.err(
            "scenario.plant_dt",
            format!(
                "{} s is too short: control_dt / plant_dt is not a finite number",
                shown(plant_dt)
            ),
        ));
    }
    let substeps = ck.ratio("scenario.control_dt", control_dt, plant_dt, "plant_dt")? as usize;
    let v2v_dt = ck.positive("scenario.v2v_dt", s.v2v_dt.unwrap_or(control_dt))?;
    let beacon_steps = ck.ratio("scenario.v2v_dt", v2v_dt, control_dt, "control_dt")?;
    let steps = ck.ratio("scenario.duration", duration, control_dt, "control_dt")?;
    if s.stale_after < 1 {
        return Err(ck.err(
            "scenario.stale_after",
            format!("must be >= 1 beacon period, got {}", s.stale_after),
        ));
    }
    Ok(Timing {
        duration,
        plant_dt,
        control_dt,
        substeps,
        beacon_steps,
        stale_after: s.stale_after as u64,
        steps,
    })
}

/// The number of followers, within the platoon and the recorded-rows limits.
pub(super) fn followers(
    ck: &Checker,
    p: &PlatoonSection,
    timing: &Timing,
) -> Result<usize, ConfigError> {
    if p.followers < 1 || p.followers as usize > MAX_FOLLOWERS {
        return Err(ck.err(
            "platoon.followers",
            format!("must be 1..={MAX_FOLLOWERS}, got {}", p.followers),
        ));
    }
    let n = p.followers as usize;
    let (duration, steps) = (timing.duration, timing.steps);
    let rows = steps.saturating_add(1).saturating_mul(n as u64);
    if rows > MAX_RECORDED_ROWS {
        return Err(ck.err(
            "scenario.duration",
            format!(
                "{duration} s is {steps} control steps; with {n} followers that records {rows} \
                 trajectory rows, more than the limit of {MAX_RECORDED_ROWS}"
            ),
        ));
    }
    plant_steps(ck, timing, n)?;
    Ok(n)
}

/// The run's plant steps (substeps x control steps x followers), within [`MAX_PLANT_STEPS`].
fn plant_steps(ck: &Checker, timing: &Timing, n: usize) -> Result<(), ConfigError> {
    let (plant_dt, substeps, steps) = (timing.plant_dt, timing.substeps as u64, timing.steps);
    let total = substeps
        .checked_mul(steps)
        .and_then(|x| x.checked_mul(n as u64));
    match total {
        Some(t) if t <= MAX_PLANT_STEPS => Ok(()),
        _ => Err(ck.err(
            "scenario.plant_dt",
            format!(
                "{} s is {substeps} plant steps per control period; over {steps} control \
                 steps with {n} followers that is more than the limit of {MAX_PLANT_STEPS} plant steps",
                shown(plant_dt)
            ),
        )),
    }
}

/// Checked `[vehicle]`.
pub(super) struct Vehicles {
    /// Engine lag per follower.
    pub(super) taus: Vec<f64>,
    /// Measurement matrix (rows beyond `c_rows` are zero).
    pub(super) c: Matrix3<f64>,
    /// Measured outputs.
    pub(super) c_rows: usize,
    /// Input bounds (m/s^2).
    pub(super) u_min: f64,
    /// Upper input bound (m/s^2).
    pub(super) u_max: f64,
    /// Vehicle length (m).
    pub(super) length: f64,
}

/// `[vehicle]` for `n` followers.
pub(super) fn vehicles(
    ck: &Checker,
    v: &VehicleSection,
    n: usize,
) -> Result<Vehicles, ConfigError> {
    let taus = engine_lags(ck, v, n)?;
    let c_rows_raw = v.c.clone().unwrap_or_else(|| vec![vec![1.0, 1.0, 0.0]]);
    if c_rows_raw.is_empty() || c_rows_raw.len() > 3 {
        return Err(ck.err(
            "vehicle.C",
            format!("needs 1 to 3 rows, got {}", c_rows_raw.len()),
        ));
    }
    let mut c = Matrix3::zeros();
    for (r, row) in c_rows_raw.iter().enumerate() {
        let row = ck.vector(&format!("vehicle.C[{r}]"), row, 3)?;
        for (col, x) in row.iter().enumerate() {
            c[(r, col)] = *x;
        }
    }
    let u_min = v
        .u_min
        .map_or(Ok(f64::NEG_INFINITY), |x| ck.finite("vehicle.u_min", x))?;
    let u_max = v
        .u_max
        .map_or(Ok(f64::INFINITY), |x| ck.finite("vehicle.u_max", x))?;
    if u_min >= u_max {
        return Err(ck.err(
            "vehicle.u_max",
            format!("must exceed u_min ({u_min}), got {u_max}"),
        ));
    }
    let length = v
        .length
        .map_or(Ok(0.0), |x| ck.non_negative("vehicle.length", x))?;
    Ok(Vehicles {
        taus,
        c,
        c_rows: c_rows_raw.len(),
        u_min,
        u_max,
        length,
    })
}

/// `tau` (every follower) or `taus` (one each), default 0.54 s.
fn engine_lags(ck: &Checker, v: &VehicleSection, n: usize) -> Result<Vec<f64>, ConfigError> {
    match (v.tau, &v.taus) {
        (Some(_), Some(_)) => Err(ck.err("vehicle.taus", "give either `tau` or `taus`, not both")),
        (Some(t), None) => Ok(vec![engine_lag(ck, "vehicle.tau", t)?; n]),
        (None, Some(ts)) => {
            let ts = ck.vector("vehicle.taus", ts, n)?;
            for (i, t) in ts.iter().enumerate() {
                engine_lag(ck, &format!("vehicle.taus[{i}]"), *t)?;
            }
            Ok(ts)
        }
        (None, None) => Ok(vec![0.54; n]),
    }
}

/// One engine lag: > 0 and within [`TAU_RANGE`].
fn engine_lag(ck: &Checker, key: &str, tau: f64) -> Result<f64, ConfigError> {
    let tau = ck.positive(key, tau)?;
    let (lo, hi) = TAU_RANGE;
    if !(lo..=hi).contains(&tau) {
        return Err(ck.err(
            key,
            format!(
                "must lie in [{lo}, {hi}] s (the plant's discretisation is ill-conditioned \
                 outside), got {}",
                shown(tau)
            ),
        ));
    }
    Ok(tau)
}

/// Initial positions (default `-i * gap`) and speeds of the `n` followers.
pub(super) fn initial_state(
    ck: &Checker,
    p: &PlatoonSection,
    n: usize,
    gap: f64,
) -> Result<(Vec<f64>, Vec<f64>), ConfigError> {
    let positions = match &p.initial_positions {
        Some(ps) => ck.vector("platoon.initial_positions", ps, n)?,
        None => (1..=n).map(|i| -(i as f64) * gap).collect(),
    };
    let speeds = match (p.initial_speed, &p.initial_speeds) {
        (Some(_), Some(_)) => {
            return Err(ck.err(
                "platoon.initial_speeds",
                "give either `initial_speed` or `initial_speeds`, not both",
            ))
        }
        (Some(sp), None) => vec![ck.finite("platoon.initial_speed", sp)?; n],
        (None, Some(sps)) => ck.vector("platoon.initial_speeds", sps, n)?,
        (None, None) => vec![0.0; n],
    };
    Ok((positions, speeds))
}

/// Checked `[leader]`.
pub(super) struct Leader {
    /// Initial position (m).
    pub(super) position: f64,
    /// Initial speed (m/s).
    pub(super) speed: f64,
    /// Acceleration profile.
    pub(super) profile: LeaderProfile,
}

/// `[leader]`; its speed defaults to the first follower's.
pub(super) fn leader(
    ck: &Checker,
    l: &LeaderSection,
    first_speed: f64,
) -> Result<Leader, ConfigError> {
    let position = l
        .initial_position
        .map_or(Ok(0.0), |x| ck.finite("leader.initial_position", x))?;
    let speed = l
        .initial_speed
        .map_or(Ok(first_speed), |x| ck.finite("leader.initial_speed", x))?;
    let initial_accel = l
        .initial_accel
        .map_or(Ok(0.0), |x| ck.finite("leader.initial_accel", x))?;
    let mut breakpoints = Vec::with_capacity(l.profile.len());
    for (i, bp) in l.profile.iter().enumerate() {
        let key = format!("leader.profile[{i}]");
        let t = ck.non_negative(&format!("{key}.t"), bp.t)?;
        let accel = ck.finite(&format!("{key}.accel"), bp.accel)?;
        if let Some(prev) = breakpoints.last().map(|b: &ProfileBreakpoint| b.t) {
            if t <= prev {
                return Err(ck.err(
                    &format!("{key}.t"),
                    format!("breakpoints must be in increasing time: {t} follows {prev}"),
                ));
            }
        }
        breakpoints.push(ProfileBreakpoint { t, accel });
    }
    Ok(Leader {
        position,
        speed,
        profile: LeaderProfile {
            initial_accel,
            breakpoints,
        },
    })
}

/// `[gains]`: K, and G shaped for `c_rows` measured outputs (defaults: the thesis's).
pub(super) fn gains(
    ck: &Checker,
    gs: &GainsSection,
    c_rows: usize,
) -> Result<(RowVector3<f64>, Matrix3<f64>), ConfigError> {
    let kv = match &gs.k {
        Some(k) => ck.vector("gains.K", k, 3)?,
        None => THESIS_K.to_vec(),
    };
    let k = RowVector3::new(kv[0], kv[1], kv[2]);
    let mut g = Matrix3::zeros();
    let one_row = |what: String| -> Result<(), ConfigError> {
        if c_rows == 1 {
            Ok(())
        } else {
            Err(ck.err("gains.G", what))
        }
    };
    match &gs.g {
        None => {
            one_row(format!(
                "must be given when C has {c_rows} rows (the default is for one)"
            ))?;
            for (r, x) in THESIS_G.iter().enumerate() {
                g[(r, 0)] = *x;
            }
        }
        Some(ObserverGainEntry::Column(col)) => {
            one_row(format!(
                "C has {c_rows} rows: give G as 3 rows of {c_rows} entries"
            ))?;
            let col = ck.vector("gains.G", col, 3)?;
            for (r, x) in col.iter().enumerate() {
                g[(r, 0)] = *x;
            }
        }
        Some(ObserverGainEntry::Matrix(rows)) => {
            if rows.len() != 3 {
                return Err(ck.err("gains.G", format!("needs 3 rows, got {}", rows.len())));
            }
            for (r, row) in rows.iter().enumerate() {
                let row = ck.vector(&format!("gains.G[{r}]"), row, c_rows)?;
                for (col, x) in row.iter().enumerate() {
                    g[(r, col)] = *x;
                }
            }
        }
    }
    Ok((k, g))
}

/// Checked `[controller]` numbers.
pub(super) struct Radar {
    /// Radar range (m).
    pub(super) range: f64,
    /// Predecessor observer poles (rad/s).
    pub(super) poles: [f64; 3],
    /// Initial own-state estimation error.
    pub(super) initial_estimation_error: Vector3<f64>,
}

/// `[controller]`'s radar range, observer poles and initial estimation error.
pub(super) fn radar(ck: &Checker, cs: &ControllerSection) -> Result<Radar, ConfigError> {
    let range = cs.radar_range.map_or(Ok(f64::INFINITY), |x| {
        ck.positive("controller.radar_range", x)
    })?;
    let poles = match &cs.radar_poles {
        Some(ps) => ck.vector("controller.radar_poles", ps, 3)?,
        None => vec![4.0, 5.0, 6.0],
    };
    for (i, s) in poles.iter().enumerate() {
        ck.positive(&format!("controller.radar_poles[{i}]"), *s)?;
    }
    let err0 = match &cs.initial_estimation_error {
        Some(e) => ck.vector("controller.initial_estimation_error", e, 3)?,
        None => vec![0.0; 3],
    };
    Ok(Radar {
        range,
        poles: [poles[0], poles[1], poles[2]],
        initial_estimation_error: Vector3::new(err0[0], err0[1], err0[2]),
    })
}

/// `[noise]`.
pub(super) fn noise(ck: &Checker, ns: &NoiseSection) -> Result<NoiseSpec, ConfigError> {
    Ok(NoiseSpec {
        seed: ns.seed.unwrap_or(0),
        sensor_std: ns
            .sensor_std
            .map_or(Ok(0.0), |x| ck.non_negative("noise.sensor_std", x))?,
        radar_std: ns
            .radar_std
            .map_or(Ok(0.0), |x| ck.non_negative("noise.radar_std", x))?,
    })
}
