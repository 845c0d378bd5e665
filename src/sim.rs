//! The offline simulator: a loop over the core's control step ([`Platoon`]) with the core's
//! delivery routine and DoS gate, the same ones the gate process applies.

use crate::core::network::AttackGate;
use crate::core::step::Platoon;
use crate::core::{Controller, Divergence, OnCollision, RunMetrics, Scenario, Trajectory};
use nalgebra::Vector3;
use thiserror::Error;

/// Why a run stopped early.
#[derive(Debug, Error, PartialEq)]
pub enum SimError {
    /// A state became NaN or infinite.
    #[error("{}", Divergence { vehicle: *vehicle, step: *step, time: *time })]
    Diverged {
        /// Follower id.
        vehicle: usize,
        /// Control step.
        step: u64,
        /// Time (s).
        time: f64,
    },
}

/// Result of an offline run.
#[derive(Debug, Clone)]
pub struct SimRun {
    /// Recorded rows.
    pub trajectory: Trajectory,
    /// Figures over those rows.
    pub metrics: RunMetrics,
}

/// Runs the scenario from t = 0 to its duration (steps 0..=K), or to its first collision
/// with `on_collision = stop`.
pub fn simulate(scn: &Scenario) -> Result<SimRun, SimError> {
    simulate_platoon(scn, Platoon::new(scn))
}

/// Runs the scenario with follower i's controller `controller(i)` instead of the built-in
/// one (a user's own law; [`crate::core::Follower`] for the others): the same loop, gate and
/// plant as [`simulate`].
pub fn simulate_controllers<C: Controller>(
    scn: &Scenario,
    controller: impl FnMut(usize) -> C,
) -> Result<SimRun, SimError> {
    simulate_platoon(scn, Platoon::with_controllers(scn, controller))
}

fn simulate_platoon<C: Controller>(
    scn: &Scenario,
    platoon: Platoon<C>,
) -> Result<SimRun, SimError> {
    let trajectory = record_platoon(scn, platoon)?;
    let metrics = RunMetrics::from_trajectory(&trajectory, scn.gap, scn.vehicle_length);
    Ok(SimRun {
        trajectory,
        metrics,
    })
}

/// Runs the scenario and returns only the recorded rows.
pub fn simulate_trajectory(scn: &Scenario) -> Result<Trajectory, SimError> {
    record_platoon(scn, Platoon::new(scn))
}

fn record_platoon<C: Controller>(
    scn: &Scenario,
    platoon: Platoon<C>,
) -> Result<Trajectory, SimError> {
    let n = scn.followers();
    let mut traj = Trajectory::new(n);
    traj.rows.reserve((scn.timing.steps as usize + 1) * n);
    traj.leader.reserve(scn.timing.steps as usize + 1);
    run_platoon(scn, platoon, |v| {
        traj.record(
            v.k,
            v.t,
            *v.leader,
            v.followers,
            v.u,
            v.degraded,
            v.attacked,
            v.kinds,
            scn.gap,
        )
    })?;
    Ok(traj)
}

/// What the loop shows its observer at each control step k = 0..=K, after the followers have
/// computed their commands and before the network and the plant move on.
#[derive(Debug, Clone, Copy)]
pub struct StepView<'a> {
    /// Control step k.
    pub k: u64,
    /// Time t_k (s).
    pub t: f64,
    /// Leader's true state.
    pub leader: &'a Vector3<f64>,
    /// Followers' true states (index i-1).
    pub followers: &'a [Vector3<f64>],
    /// Commands u_i(k).
    pub u: &'a [f64],
    /// Whether follower i's strategy was active.
    pub degraded: &'a [bool],
    /// Whether the attack withheld one of follower i's incoming links at k.
    pub attacked: &'a [bool],
    /// The attack kinds acting on each follower at k (bits [`crate::core::RuleKind::bit`]).
    pub kinds: &'a [u8],
}

/// Runs the scenario, handing every control step to `on_step` instead of storing it (the
/// campaign runner computes its figures on the fly, without a trajectory in memory).
pub fn simulate_with(scn: &Scenario, on_step: impl FnMut(&StepView)) -> Result<(), SimError> {
    run_platoon(scn, Platoon::new(scn), on_step)
}

/// The loop of every offline run: control step, observer, delivery, integration.
fn run_platoon<C: Controller>(
    scn: &Scenario,
    mut platoon: Platoon<C>,
    mut on_step: impl FnMut(&StepView),
) -> Result<(), SimError> {
    let timing = scn.timing;
    let mut gate = AttackGate::new(scn);
    for k in 0..=timing.steps {
        platoon.control_step(k, timing.is_beacon(k));
        on_step(&StepView {
            k,
            t: timing.time_of(k),
            leader: &platoon.plant.leader,
            followers: &platoon.plant.followers,
            u: &platoon.u,
            degraded: &platoon.degraded,
            attacked: &platoon.attacked,
            kinds: &platoon.kinds,
        });
        let stop = scn.on_collision == OnCollision::Stop
            && platoon.plant.first_collision(scn.vehicle_length).is_some();
        if stop || k == timing.steps {
            break;
        }
        platoon.deliver(&mut gate, k + 1);
        platoon.integrate();
        if let Some(vehicle) = platoon.plant.first_non_finite() {
            return Err(SimError::Diverged {
                vehicle,
                step: k + 1,
                time: timing.time_of(k + 1),
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::load_scenario;
    use crate::core::Strategy;
    use std::path::Path;

    /// Thesis case 2 with `zero`: follower 1 hits the leader at 38.92 s.
    fn colliding() -> Scenario {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/thesis_case2.toml");
        let scn = load_scenario(&path).unwrap_or_else(|e| panic!("{e}"));
        scn.with_strategy(Strategy::Zero)
    }

    #[test]
    fn stop_ends_the_run_at_the_first_collision_and_keeps_its_prefix() {
        let on = colliding();
        let mut off = on.clone();
        off.on_collision = OnCollision::Stop;
        let full = simulate(&on).unwrap_or_else(|e| panic!("{e}"));
        let cut = simulate(&off).unwrap_or_else(|e| panic!("{e}"));
        let c = full
            .metrics
            .first_collision
            .expect("case 2 with zero collides");
        assert_eq!(full.trajectory.steps() as u64, on.timing.steps + 1);
        // The collision step is the last one recorded, and nothing before it changed.
        let k = (c.t / on.timing.control_dt).round() as usize;
        assert_eq!(cut.trajectory.steps(), k + 1);
        assert_eq!(cut.metrics.first_collision, Some(c));
        let n = on.followers();
        assert_eq!(
            cut.trajectory.rows[..],
            full.trajectory.rows[..(k + 1) * n],
            "the stopped run differs from the full one before the collision"
        );
    }

    #[test]
    fn stop_without_a_collision_runs_to_the_end() {
        let mut scn = colliding().with_strategy(Strategy::Observer);
        scn.on_collision = OnCollision::Stop;
        let run = simulate(&scn).unwrap_or_else(|e| panic!("{e}"));
        assert!(!run.metrics.collision);
        assert_eq!(run.trajectory.steps() as u64, scn.timing.steps + 1);
    }
}
