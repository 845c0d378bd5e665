//! The plant part of the control step (docs/step-order.md, steps 1 and 4): true vehicle states,
//! sensors, and exact integration over the control period. What the plant process runs.

use super::estimation::V2vMessage;
use super::follower::SensorReading;
use super::model::{Discrete, LeaderProfile};
use super::noise::GaussianNoise;
use super::scenario::{Scenario, Timing};
use nalgebra::{Matrix3, Vector3};

/// True states of the leader and all followers, integrated at the plant rate.
#[derive(Debug, Clone)]
pub struct Plant {
    /// Follower states `[p, v, a]` (index i-1).
    pub followers: Vec<Vector3<f64>>,
    /// Leader state `[p, v, a]` with the profile's acceleration.
    pub leader: Vector3<f64>,
    /// Inputs held over the current control period (index i-1).
    pub inputs: Vec<f64>,
    steps_done: u64,
    timing: Timing,
    plant: Vec<Discrete>,
    /// The plant steps of one control period composed (`plant^substeps`), per follower.
    period: Vec<Discrete>,
    profile: LeaderProfile,
    c: Matrix3<f64>,
    c_rows: usize,
    radar_range: f64,
    sensor_std: f64,
    radar_std: f64,
    noise: GaussianNoise,
}

impl Plant {
    /// Plant at t = 0 with the scenario's initial states and zero inputs.
    pub fn new(scn: &Scenario) -> Self {
        let n = scn.followers();
        let plant: Vec<Discrete> = (1..=n)
            .map(|i| scn.model(i).discretise(scn.timing.plant_dt))
            .collect();
        let period = plant
            .iter()
            .map(|d| compose(d, scn.timing.substeps))
            .collect();
        Self {
            followers: (1..=n).map(|i| scn.initial_state(i)).collect(),
            leader: scn.initial_state(0),
            inputs: vec![0.0; n],
            steps_done: 0,
            timing: scn.timing,
            plant,
            period,
            profile: scn.leader_profile.clone(),
            c: scn.c,
            c_rows: scn.c_rows,
            radar_range: scn.radar_range,
            sensor_std: scn.noise.sensor_std,
            radar_std: scn.noise.radar_std,
            noise: GaussianNoise::new(scn.noise.seed),
        }
    }

    /// Plant steps integrated so far.
    pub fn plant_steps(&self) -> u64 {
        self.steps_done
    }

    /// Current time.
    pub fn time(&self) -> f64 {
        self.steps_done as f64 * self.timing.plant_dt
    }

    /// Sensor readings of every follower. Noise is drawn follower by follower, own measurement
    /// rows first, then range and range rate; also beyond the radar range, so that the draw
    /// order never depends on the trajectory.
    pub fn read_sensors(&mut self, out: &mut [SensorReading]) {
        for (i, reading) in out.iter_mut().enumerate() {
            let x = self.followers[i];
            let mut y = self.c * x;
            for r in 0..self.c_rows {
                y[r] += self.noise.normal(self.sensor_std);
            }
            let ahead = if i == 0 {
                self.leader
            } else {
                self.followers[i - 1]
            };
            let range = ahead[0] - x[0] + self.noise.normal(self.radar_std);
            let rate = ahead[1] - x[1] + self.noise.normal(self.radar_std);
            let in_range = (ahead[0] - x[0]).abs() <= self.radar_range;
            *reading = SensorReading {
                y,
                radar: in_range.then_some([range, rate]),
            };
        }
    }

    /// The leader's V2V beacon at control step `k`: true state and acceleration.
    pub fn leader_message(&self, k: u64) -> V2vMessage {
        V2vMessage {
            sender: 0,
            step: k,
            state: self.leader,
            u: self.leader[2],
        }
    }

    /// Sets follower `id`'s input for the coming control period.
    pub fn apply(&mut self, id: usize, u: f64) {
        self.inputs[id - 1] = u;
    }

    /// Integrates one control period with the inputs held. When the leader's acceleration
    /// does not change inside the period (the usual case) the plant steps are applied as one
    /// composed map: the same exact ZOH solution, ten times fewer operations, equal to the
    /// step-by-step result up to round-off.
    pub fn advance(&mut self) {
        let n = self.timing.substeps;
        let h = self.timing.plant_dt;
        let t0 = self.time();
        let t_last = (self.steps_done + n as u64 - 1) as f64 * h;
        if n <= 1 || self.profile.changes_within(t0, t_last) {
            for _ in 0..n {
                self.advance_substep();
            }
            return;
        }
        let a = self.profile.accel_at(t0);
        let big_t = n as f64 * h;
        self.leader[0] += self.leader[1] * big_t + 0.5 * a * big_t * big_t;
        self.leader[1] += a * big_t;
        for ((x, d), &u) in self
            .followers
            .iter_mut()
            .zip(&self.period)
            .zip(&self.inputs)
        {
            *x = d.step(x, u);
        }
        self.steps_done += n as u64;
        self.leader[2] = self.profile.accel_at(self.time());
    }

    /// Integrates one plant step (exact ZOH for the followers; the leader's acceleration is
    /// the profile's at the start of the step). The real-time plant calls this once per tick.
    pub fn advance_substep(&mut self) {
        let h = self.timing.plant_dt;
        let a = self.profile.accel_at(self.time());
        self.leader[0] += self.leader[1] * h + 0.5 * a * h * h;
        self.leader[1] += a * h;
        for ((x, d), &u) in self.followers.iter_mut().zip(&self.plant).zip(&self.inputs) {
            *x = d.step(x, u);
        }
        self.steps_done += 1;
        self.leader[2] = self.profile.accel_at(self.time());
    }

    /// First follower (1-based) whose gap to the vehicle ahead, less `vehicle_length`, is at
    /// or below 0 (the collision test of the run metrics), if any.
    pub fn first_collision(&self, vehicle_length: f64) -> Option<usize> {
        let ahead = std::iter::once(self.leader[0]).chain(self.followers.iter().map(|x| x[0]));
        ahead
            .zip(&self.followers)
            .position(|(p_ahead, x)| p_ahead - x[0] - vehicle_length <= 0.0)
            .map(|i| i + 1)
    }

    /// First follower (1-based) whose state is not finite, if any.
    pub fn first_non_finite(&self) -> Option<usize> {
        self.followers
            .iter()
            .position(|x| !x.iter().all(|v| v.is_finite()))
            .map(|i| i + 1)
    }
}

/// `d` applied `n` times with the input held: `Phi^n`, `sum_{j<n} Phi^j Gamma`.
fn compose(d: &Discrete, n: usize) -> Discrete {
    let mut phi = nalgebra::Matrix3::identity();
    let mut gamma = nalgebra::Vector3::zeros();
    for _ in 0..n {
        gamma = d.phi * gamma + d.gamma;
        phi = d.phi * phi;
    }
    Discrete { phi, gamma }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::parse_scenario;

    #[test]
    fn composed_period_matches_plant_steps() {
        let text = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/config/thesis_case2.toml"
        ))
        .unwrap_or_default();
        let Ok(scn) = parse_scenario(&text, "thesis_case2.toml") else {
            panic!("thesis_case2.toml does not parse");
        };
        let mut fast = Plant::new(&scn);
        let mut slow = Plant::new(&scn);
        for k in 0..2000u64 {
            let u = (k as f64 * 0.01).sin();
            for i in 1..=scn.followers() {
                fast.apply(i, u * i as f64);
                slow.apply(i, u * i as f64);
            }
            fast.advance();
            for _ in 0..scn.timing.substeps {
                slow.advance_substep();
            }
            assert_eq!(fast.plant_steps(), slow.plant_steps());
            assert!(
                (fast.leader - slow.leader).norm() < 1e-9,
                "leader at step {k}"
            );
            for (a, b) in fast.followers.iter().zip(&slow.followers) {
                assert!((a - b).norm() < 1e-9, "follower at step {k}: {a} vs {b}");
            }
        }
    }
}
