//! The offline simulator: a loop over the core's step function with an in-memory network
//! that applies the DoS schedule exactly as the gate process does.

use crate::core::{
    gate_forwards, Divergence, Follower, Plant, RunMetrics, Scenario, SensorReading, Trajectory,
    V2vMessage,
};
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

/// Runs the scenario from t = 0 to its duration (steps 0..=K).
pub fn simulate(scn: &Scenario) -> Result<SimRun, SimError> {
    let trajectory = simulate_trajectory(scn)?;
    let metrics = RunMetrics::from_trajectory(&trajectory, scn.gap, scn.vehicle_length);
    Ok(SimRun {
        trajectory,
        metrics,
    })
}

/// Runs the scenario and returns only the recorded rows.
pub fn simulate_trajectory(scn: &Scenario) -> Result<Trajectory, SimError> {
    let n = scn.followers();
    let mut traj = Trajectory::new(n);
    traj.rows.reserve((scn.timing.steps as usize + 1) * n);
    traj.leader.reserve(scn.timing.steps as usize + 1);
    simulate_with(scn, |v| {
        traj.record(v.k, v.t, *v.leader, v.followers, v.u, v.degraded, scn.gap)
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
}

/// Runs the scenario, handing every control step to `on_step` instead of storing it (the
/// campaign runner computes its figures on the fly, without a trajectory in memory).
pub fn simulate_with(scn: &Scenario, mut on_step: impl FnMut(&StepView)) -> Result<(), SimError> {
    let n = scn.followers();
    let timing = scn.timing;
    let mut plant = Plant::new(scn);
    let mut followers: Vec<Follower> = (1..=n).map(|i| Follower::new(scn, i)).collect();
    let mut readings = vec![
        SensorReading {
            y: Vector3::zeros(),
            radar: None
        };
        n
    ];
    let mut u = vec![0.0; n];
    let mut degraded = vec![false; n];
    let mut sent: Vec<V2vMessage> = Vec::with_capacity(n + 1);
    // Receivers of each sender, so the network loop does not rescan the topology.
    let receivers: Vec<Vec<usize>> = scn.topology.receivers();
    for k in 0..=timing.steps {
        let t = timing.time_of(k);
        plant.read_sensors(&mut readings);
        sent.clear();
        for (i, f) in followers.iter_mut().enumerate() {
            let out = f.step(k, &readings[i]);
            u[i] = out.u;
            degraded[i] = out.degraded;
            sent.push(out.packet);
        }
        on_step(&StepView {
            k,
            t,
            leader: &plant.leader,
            followers: &plant.followers,
            u: &u,
            degraded: &degraded,
        });
        if k == timing.steps {
            break;
        }
        if timing.is_beacon(k) {
            sent.push(plant.leader_message(k));
            for msg in &sent {
                for &i in &receivers[msg.sender] {
                    if gate_forwards(&scn.attack, msg.sender, i, msg.step, t) {
                        followers[i - 1].receive(*msg);
                    }
                }
            }
        }
        for (i, &ui) in u.iter().enumerate() {
            plant.apply(i + 1, ui);
        }
        plant.advance();
        if let Some(vehicle) = plant.first_non_finite() {
            return Err(SimError::Diverged {
                vehicle,
                step: k + 1,
                time: timing.time_of(k + 1),
            });
        }
    }
    Ok(())
}
