//! Estimators run by a follower: its own-state observer, neighbour estimates from V2V packets,
//! and the radar-fed predecessor observer (docs/model.md).

use super::model::{constant_acceleration, Discrete};
use nalgebra::{Matrix3, Vector3};

/// A V2V beacon as the control law sees it: `{id, k, xhat_id(k), u_id(k)}`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct V2vMessage {
    /// Sender id (0 = leader).
    pub sender: usize,
    /// Control step at which it was sent.
    pub step: u64,
    /// Sender's state estimate at that step (the leader's true state).
    pub state: Vector3<f64>,
    /// Sender's input at that step (the leader's acceleration).
    pub u: f64,
}

/// Own-state Luenberger observer in predictor/corrector form.
#[derive(Debug, Clone, PartialEq)]
pub struct OwnObserver {
    /// Prediction `xhat(k|k-1)`.
    pub predicted: Vector3<f64>,
}

impl OwnObserver {
    /// Corrector `xhat(k) = xhat(k|k-1) + T G (y - C xhat(k|k-1))`.
    pub fn correct(
        &self,
        y: &Vector3<f64>,
        c: &Matrix3<f64>,
        g: &Matrix3<f64>,
        t: f64,
    ) -> Vector3<f64> {
        self.predicted + g * (y - c * self.predicted) * t
    }

    /// Predictor `xhat(k+1|k) = Phi_c xhat(k) + Gamma_c u(k)`.
    pub fn predict(&mut self, corrected: &Vector3<f64>, u: f64, d: &Discrete) {
        self.predicted = d.step(corrected, u);
    }
}

/// How a receiver propagates a sender's packet over its age.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Propagation {
    /// A follower: its exact discretisation with the packet's input held.
    Follower(Discrete),
    /// The leader: constant acceleration.
    Leader(Matrix3<f64>),
}

impl Propagation {
    /// One control step forward.
    #[inline]
    pub fn step(&self, x: &Vector3<f64>, u: f64) -> Vector3<f64> {
        match self {
            Propagation::Follower(d) => d.step(x, u),
            Propagation::Leader(m) => m * x,
        }
    }
}

/// Packets received but not yet usable (sent at or after the current step) are kept here.
const PENDING: usize = 4;

/// A follower's view of one neighbour: newest usable packet and its dead-reckoned state.
#[derive(Debug, Clone, PartialEq)]
pub struct NeighbourEstimate {
    /// Neighbour id (0 = leader).
    pub source: usize,
    /// Normal-operation weight `a_ij`.
    pub weight: f64,
    /// Sender model used to propagate its packets.
    pub propagation: Propagation,
    /// Newest usable packet.
    pub packet: V2vMessage,
    /// Packet state propagated to `estimate_step`.
    pub estimate: Vector3<f64>,
    /// Step the estimate refers to.
    pub estimate_step: u64,
    /// Received packets waiting to become usable.
    pub pending: [Option<V2vMessage>; PENDING],
}

impl NeighbourEstimate {
    /// Starts from the packet every vehicle holds before step 0 (stamped step 0).
    pub fn new(source: usize, weight: f64, propagation: Propagation, initial: V2vMessage) -> Self {
        Self {
            source,
            weight,
            propagation,
            packet: initial,
            estimate: initial.state,
            estimate_step: initial.step,
            pending: [None; PENDING],
        }
    }

    /// Stores a packet from the network; it becomes usable from the step after it was sent.
    pub fn offer(&mut self, msg: V2vMessage) {
        if msg.step < self.packet.step {
            return;
        }
        let slot = self
            .pending
            .iter()
            .position(Option::is_none)
            .unwrap_or_else(|| {
                // Full: overwrite the oldest pending packet.
                let mut oldest = 0;
                for (n, p) in self.pending.iter().enumerate() {
                    if let (Some(p), Some(o)) = (p, self.pending[oldest]) {
                        if p.step < o.step {
                            oldest = n;
                        }
                    }
                }
                oldest
            });
        self.pending[slot] = Some(msg);
    }

    /// Brings the estimate to step `k`: adopts the newest packet sent before `k`, then
    /// dead-reckons it step by step with the packet's input.
    pub fn advance(&mut self, k: u64) {
        let mut newest: Option<V2vMessage> = None;
        for p in self.pending.iter_mut() {
            if let Some(m) = *p {
                if m.step < k {
                    if newest.is_none_or(|n| m.step >= n.step) {
                        newest = Some(m);
                    }
                    *p = None;
                }
            }
        }
        if let Some(m) = newest {
            if m.step >= self.packet.step {
                self.packet = m;
                self.estimate = m.state;
                self.estimate_step = m.step;
            }
        }
        while self.estimate_step < k {
            self.estimate = self.propagation.step(&self.estimate, self.packet.u);
            self.estimate_step += 1;
        }
    }

    /// Age in control steps of the packet in use at step `k`.
    pub fn age(&self, k: u64) -> u64 {
        k.saturating_sub(self.packet.step)
    }
}

/// Radar-fed observer of the predecessor's state `xi = [p, v, a]` (constant-acceleration model).
#[derive(Debug, Clone, PartialEq)]
pub struct PredecessorObserver {
    /// Current estimate.
    pub state: Vector3<f64>,
    /// `[[1,T,T^2/2],[0,1,T],[0,0,1]]`.
    pub phi: Matrix3<f64>,
    /// Gain entries `l1, l4, l6`.
    pub gain: [f64; 3],
}

impl PredecessorObserver {
    /// Observer started from the predecessor's initial state.
    pub fn new(initial: Vector3<f64>, t: f64, gain: [f64; 3]) -> Self {
        Self {
            state: initial,
            phi: constant_acceleration(t),
            gain,
        }
    }

    /// One control step: predict (except at step 0), then adopt the fresh packet estimate or
    /// correct with the radar `z = [phat_i + r1, vhat_i + r2]`.
    pub fn update(
        &mut self,
        k: u64,
        fresh_packet: Option<&Vector3<f64>>,
        radar: Option<[f64; 2]>,
        own: &Vector3<f64>,
    ) {
        if k > 0 {
            self.state = self.phi * self.state;
        }
        if let Some(x) = fresh_packet {
            self.state = *x;
        } else if let Some(r) = radar {
            let ep = own[0] + r[0] - self.state[0];
            let ev = own[1] + r[1] - self.state[1];
            self.state[0] += self.gain[0] * ep;
            self.state[1] += self.gain[1] * ev;
            self.state[2] += self.gain[2] * ev;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::model::VehicleModel;
    use crate::core::scenario::RadarGain;

    fn msg(step: u64, p: f64) -> V2vMessage {
        V2vMessage {
            sender: 1,
            step,
            state: Vector3::new(p, 1.0, 0.0),
            u: 0.0,
        }
    }

    #[test]
    fn packet_usable_from_next_step_and_dead_reckoned() {
        let prop = Propagation::Leader(constant_acceleration(0.1));
        let mut n = NeighbourEstimate::new(1, 1.0, prop, msg(0, 0.0));
        n.advance(0);
        assert_eq!(n.age(0), 0);
        n.offer(msg(3, 10.0));
        n.advance(3);
        // Sent at 3: not usable at 3, so the step-0 packet is propagated 3 steps at v = 1.
        assert_eq!(n.packet.step, 0);
        assert!((n.estimate[0] - 0.3).abs() < 1e-12);
        n.advance(4);
        assert_eq!(n.packet.step, 3);
        assert!((n.estimate[0] - 10.1).abs() < 1e-12);
        assert_eq!(n.age(4), 1);
        // An older packet arriving late never replaces a newer one.
        n.offer(msg(2, -5.0));
        n.advance(5);
        assert_eq!(n.packet.step, 3);
    }

    #[test]
    fn own_observer_converges_under_noise() {
        let m = VehicleModel::new(0.54);
        let t = 0.01;
        let d = m.discretise(t);
        let c = Matrix3::new(1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
        let g = Matrix3::new(1.2247, 0.0, 0.0, 2.6814, 0.0, 0.0, 1.3229, 0.0, 0.0);
        let mut noise = crate::core::noise::GaussianNoise::new(3);
        let mut x = Vector3::new(0.0, 15.0, 0.0);
        let mut obs = OwnObserver {
            predicted: Vector3::new(5.0, 10.0, 1.0),
        };
        let mut tail = 0.0;
        for k in 0..3000 {
            let u = (k as f64 * 0.01).sin();
            let mut y = c * x;
            y[0] += noise.normal(0.01);
            let xhat = obs.correct(&y, &c, &g, t);
            if k >= 2000 {
                tail += (xhat - x).norm();
            }
            obs.predict(&xhat, u, &d);
            x = d.step(&x, u);
        }
        let mean_err = tail / 1000.0;
        assert!(mean_err < 0.05, "mean estimation error {mean_err}");
    }

    #[test]
    fn predecessor_observer_poles_are_placed() {
        let t = 0.01;
        let g = RadarGain::from_poles([4.0, 5.0, 6.0], t);
        let mut obs = PredecessorObserver::new(Vector3::zeros(), t, [g.l1, g.l4, g.l6]);
        // Error dynamics with a predecessor at constant acceleration and a perfect radar.
        let truth_phi = constant_acceleration(t);
        let mut truth = Vector3::new(3.0, 2.0, 0.5);
        for k in 1..=500 {
            truth = truth_phi * truth;
            obs.update(k, None, Some([truth[0], truth[1]]), &Vector3::zeros());
        }
        let err = (obs.state - truth).norm();
        // The slowest pole is 4 rad/s: after 5 s the error has decayed by ~e^-20 (times polynomial).
        assert!(err < 1e-5, "error {err}");
    }
}
