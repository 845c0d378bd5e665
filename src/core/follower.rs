//! The per-follower part of the control step (docs/step-order.md, step 2): what one vehicle
//! controller process runs, and what the offline simulator runs for every follower.

use super::estimation::{
    NeighbourEstimate, OwnObserver, PredecessorObserver, Propagation, V2vMessage,
};
use super::model::{constant_acceleration, Discrete};
use super::scenario::{Scenario, Strategy};
use nalgebra::{Matrix3, RowVector3, Vector3};
use serde::Serialize;

/// What the plant gives follower i at step k.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorReading {
    /// Own measurement `y = C x + noise` (unused rows zero).
    pub y: Vector3<f64>,
    /// Radar `[p_{i-1} - p_i, v_{i-1} - v_i] + noise`, `None` beyond the radar range.
    pub radar: Option<[f64; 2]>,
}

/// What follower i produces at step k.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FollowerOutput {
    /// The command `u_i(k)` (saturated).
    pub u: f64,
    /// Whether some link was stale (the strategy was active).
    pub degraded: bool,
    /// Its V2V packet `{i, k, xhat_i(k), u_i(k)}`.
    pub packet: V2vMessage,
}

/// One follower's controller: observer, neighbour estimates, control law and DoS strategy.
#[derive(Debug, Clone, PartialEq)]
pub struct Follower {
    /// Follower id 1..N.
    pub id: usize,
    /// Own model over the control period.
    pub own: Discrete,
    /// Own-state observer.
    pub observer: OwnObserver,
    /// One estimate per V2V neighbour (leader first).
    pub neighbours: Vec<NeighbourEstimate>,
    /// Index in `neighbours` of the predecessor, if it is a V2V neighbour.
    pub predecessor_slot: Option<usize>,
    /// Radar-fed predecessor observer (observer strategy only).
    pub radar_observer: Option<PredecessorObserver>,
    /// Last command sent.
    pub last_u: f64,
    /// Control gain `K` of law (3.7).
    control_gain: RowVector3<f64>,
    /// Own-observer gain `G`.
    observer_gain: Matrix3<f64>,
    /// Measurement matrix `C`.
    c: Matrix3<f64>,
    control_dt: f64,
    fresh_age: u64,
    gap: f64,
    strategy: Strategy,
    reweight: bool,
    u_min: f64,
    u_max: f64,
}

impl Follower {
    /// Controller of follower `id` at step 0, holding the initial packets of docs/step-order.md.
    pub fn new(scn: &Scenario, id: usize) -> Self {
        let t = scn.timing.control_dt;
        let neighbours = initial_neighbours(scn, id);
        let predecessor_slot = neighbours.iter().position(|n| n.source == id - 1);
        let radar_observer = (scn.strategy == Strategy::Observer).then(|| {
            let l = scn.radar_gain();
            PredecessorObserver::new(scn.initial_state(id - 1), t, [l.l1, l.l4, l.l6])
        });
        Self {
            id,
            own: scn.control_discrete(id),
            observer: OwnObserver {
                predicted: scn.initial_state(id) + scn.initial_estimation_error,
            },
            neighbours,
            predecessor_slot,
            radar_observer,
            last_u: 0.0,
            control_gain: scn.k,
            observer_gain: scn.g,
            c: scn.c,
            control_dt: t,
            fresh_age: scn.timing.fresh_age(),
            gap: scn.gap,
            strategy: scn.strategy,
            reweight: scn.reweight,
            u_min: scn.u_min,
            u_max: scn.u_max,
        }
    }

    /// Hands a packet received from the network to the neighbour it came from.
    pub fn receive(&mut self, msg: V2vMessage) -> bool {
        match self.neighbours.iter_mut().find(|n| n.source == msg.sender) {
            Some(n) => {
                n.offer(msg);
                true
            }
            None => false,
        }
    }

    /// Desired offset `D_ij = [-(i-j) d, 0, 0]`.
    fn offset(&self, j: usize) -> Vector3<f64> {
        Vector3::new(-((self.id as f64) - (j as f64)) * self.gap, 0.0, 0.0)
    }

    /// Whether neighbour `n`'s packet is fresh at step `k`.
    fn fresh(&self, n: &NeighbourEstimate, k: u64) -> bool {
        n.age(k) <= self.fresh_age
    }

    /// Runs control step `k` with this step's sensor reading (docs/step-order.md, steps 2a-2f).
    pub fn step(&mut self, k: u64, reading: &SensorReading) -> FollowerOutput {
        let xhat = self
            .observer
            .correct(&reading.y, &self.c, &self.observer_gain, self.control_dt);
        for n in self.neighbours.iter_mut() {
            n.advance(k);
        }
        let degraded = self.neighbours.iter().any(|n| !self.fresh(n, k));
        if let Some(obs) = self.radar_observer.as_mut() {
            let fresh_pred = self
                .predecessor_slot
                .map(|s| &self.neighbours[s])
                .filter(|n| n.age(k) <= self.fresh_age)
                .map(|n| &n.estimate);
            obs.update(k, fresh_pred, reading.radar, &xhat);
        }
        let raw = if !degraded {
            self.consensus(&xhat, k, false)
        } else {
            match self.strategy {
                Strategy::Zero => 0.0,
                Strategy::Hold => self.last_u,
                Strategy::Predict => self.consensus(&xhat, k, false),
                Strategy::Observer => self.consensus(&xhat, k, true),
            }
        };
        let u = raw.clamp(self.u_min, self.u_max);
        self.last_u = u;
        self.observer.predict(&xhat, u, &self.own);
        FollowerOutput {
            u,
            degraded,
            packet: V2vMessage {
                sender: self.id,
                step: k,
                state: xhat,
                u,
            },
        }
    }

    /// Law (3.7): `K * sum_j w_ij (xhat_i - xhat_j - D_ij)`. With `use_radar`, the predecessor
    /// comes from the radar observer, stale links are dropped and (with reweight) their weight
    /// moves to the predecessor link: the attack-time topology `H^delta`.
    fn consensus(&self, xhat: &Vector3<f64>, k: u64, use_radar: bool) -> f64 {
        let mut sum = Vector3::zeros();
        let pred = self.id - 1;
        let mut pred_weight = 0.0;
        for n in &self.neighbours {
            if use_radar && n.source == pred {
                pred_weight += n.weight;
            } else if use_radar && !self.fresh(n, k) {
                if self.reweight {
                    pred_weight += n.weight;
                }
            } else {
                sum += (xhat - n.estimate - self.offset(n.source)) * n.weight;
            }
        }
        if use_radar && pred_weight != 0.0 {
            if let Some(obs) = &self.radar_observer {
                sum += (xhat - obs.state - self.offset(pred)) * pred_weight;
            }
        }
        (self.control_gain * sum)[0]
    }
}

/// A 3x3 matrix as three rows (the JSON form of the seat model).
pub type Rows3 = [[f64; 3]; 3];

fn rows(m: &Matrix3<f64>) -> Rows3 {
    [0, 1, 2].map(|r| [m[(r, 0)], m[(r, 1)], m[(r, 2)]])
}

fn arr(v: &Vector3<f64>) -> [f64; 3] {
    [v[0], v[1], v[2]]
}

/// A bound of the saturation as JSON can hold it: `None` for an infinite one.
fn bound(x: f64) -> Option<f64> {
    x.is_finite().then_some(x)
}

/// Everything [`Follower::new`] computed for one follower, at step 0, in plain numbers: what
/// an outside controller needs to run the same step without re-deriving the discretisation
/// (the `model` of the seat file, docs/formats.md#seat-file).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SeatModel {
    /// Follower id i (1..=N).
    pub id: usize,
    /// Control period T (s).
    pub control_dt: f64,
    /// Largest packet age (control steps) that still counts as fresh.
    pub fresh_age: u64,
    /// Desired gap d (m): `D_ij = [-(i-j) d, 0, 0]`.
    pub gap: f64,
    /// DoS strategy while a link is stale.
    pub strategy: Strategy,
    /// Observer strategy: dropped weights move to the predecessor link.
    pub reweight: bool,
    /// Lower saturation, `None` when unbounded.
    pub u_min: Option<f64>,
    /// Upper saturation, `None` when unbounded.
    pub u_max: Option<f64>,
    /// Control gain K of law (3.7).
    pub k: [f64; 3],
    /// Own-observer gain G (rows).
    pub g: Rows3,
    /// Measurement matrix C (rows; unused rows zero).
    pub c: Rows3,
    /// Own model over the control period: `x+ = phi x + gamma u`.
    pub own: SeatDiscrete,
    /// The own observer's first prediction `xhat(0|-1)` (true initial state plus the
    /// scenario's initial estimation error).
    pub initial_prediction: [f64; 3],
    /// One entry per V2V neighbour, leader first (the order the law sums in).
    pub neighbours: Vec<SeatNeighbour>,
    /// Index in `neighbours` of the predecessor (i-1), if it is a V2V neighbour.
    pub predecessor_slot: Option<usize>,
    /// The radar-fed predecessor observer (observer strategy only).
    pub radar_observer: Option<SeatRadarObserver>,
}

/// A discrete step map `x+ = phi x + gamma u`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SeatDiscrete {
    /// State transition (rows).
    pub phi: Rows3,
    /// Input map.
    pub gamma: [f64; 3],
}

/// One V2V neighbour as follower i sees it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SeatNeighbour {
    /// Neighbour id j (0 = leader).
    pub source: usize,
    /// Weight `a_ij` (the leader: `a_i0`).
    pub weight: f64,
    /// `follower`: dead-reckoned with `phi x + gamma u` (the packet's u held); `leader`:
    /// with `phi x` (constant acceleration, `gamma` zero).
    pub propagation: &'static str,
    /// Dead-reckoning map over one control period.
    pub phi: Rows3,
    /// Input map (zero for the leader).
    pub gamma: [f64; 3],
    /// The packet held before step 0 (stamped step 0).
    pub initial_packet: SeatPacket,
}

/// A V2V packet's content.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SeatPacket {
    /// Step at which `state` was valid.
    pub step: u64,
    /// State `[p, v, a]`.
    pub state: [f64; 3],
    /// Input.
    pub u: f64,
}

/// The radar observer's matrices and start.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SeatRadarObserver {
    /// Constant-acceleration prediction (rows).
    pub phi: Rows3,
    /// Gain entries `[l1, l4, l6]` of `L = [[l1, 0], [0, l4], [0, l6]]`.
    pub gain: [f64; 3],
    /// The predecessor's true initial state (no prediction at step 0).
    pub initial_state: [f64; 3],
}

impl Follower {
    /// This follower's model in plain numbers; call it on a fresh [`Follower::new`] for the
    /// state at step 0. Pure: reads the fields, changes nothing.
    pub fn seat_model(&self) -> SeatModel {
        SeatModel {
            id: self.id,
            control_dt: self.control_dt,
            fresh_age: self.fresh_age,
            gap: self.gap,
            strategy: self.strategy,
            reweight: self.reweight,
            u_min: bound(self.u_min),
            u_max: bound(self.u_max),
            k: [
                self.control_gain[0],
                self.control_gain[1],
                self.control_gain[2],
            ],
            g: rows(&self.observer_gain),
            c: rows(&self.c),
            own: SeatDiscrete {
                phi: rows(&self.own.phi),
                gamma: arr(&self.own.gamma),
            },
            initial_prediction: arr(&self.observer.predicted),
            neighbours: self
                .neighbours
                .iter()
                .map(|n| {
                    let (propagation, phi, gamma) = match &n.propagation {
                        Propagation::Follower(d) => ("follower", rows(&d.phi), arr(&d.gamma)),
                        Propagation::Leader(m) => ("leader", rows(m), [0.0; 3]),
                    };
                    SeatNeighbour {
                        source: n.source,
                        weight: n.weight,
                        propagation,
                        phi,
                        gamma,
                        initial_packet: SeatPacket {
                            step: n.packet.step,
                            state: arr(&n.packet.state),
                            u: n.packet.u,
                        },
                    }
                })
                .collect(),
            predecessor_slot: self.predecessor_slot,
            radar_observer: self.radar_observer.as_ref().map(|o| SeatRadarObserver {
                phi: rows(&o.phi),
                gain: o.gain,
                initial_state: arr(&o.state),
            }),
        }
    }
}

/// One estimate per V2V neighbour of follower `id`, each holding the initial packet (the
/// leader's true state and profile acceleration, a follower's true state and input 0).
fn initial_neighbours(scn: &Scenario, id: usize) -> Vec<NeighbourEstimate> {
    let t = scn.timing.control_dt;
    scn.topology
        .neighbours(id)
        .into_iter()
        .map(|(j, w)| {
            let (prop, u0) = if j == 0 {
                (
                    Propagation::Leader(constant_acceleration(t)),
                    scn.leader_profile.accel_at(0.0),
                )
            } else {
                (Propagation::Follower(scn.control_discrete(j)), 0.0)
            };
            let initial = V2vMessage {
                sender: j,
                step: 0,
                state: scn.initial_state(j),
                u: u0,
            };
            NeighbourEstimate::new(j, w, prop, initial)
        })
        .collect()
}
