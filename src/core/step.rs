//! The one control step over all followers and the one V2V delivery routine. The offline
//! simulator loops over them, the mode-matrix extraction runs them on basis vectors, and the
//! gate process applies the same fan-out to every packet it forwards.
//!
//! Delivery is split in two: [`Network`] knows who hears whom (the topology's links) and fans
//! each packet out over them, and a [`Gate`] decides, packet by packet and link by link, what
//! gets through now and what it releases later. [`DosGate`] is a pure function of the send
//! step; the stateful network model of the attack rules is `core::network::AttackGate`.

use super::attack::{gate_forwards, DosSchedule};
use super::controller::Controller;
use super::estimation::V2vMessage;
pub use super::exposure::AttackExposure;
use super::follower::{Follower, SensorReading};
use super::plant::Plant;
use super::scenario::{Scenario, Timing};
use nalgebra::Vector3;
use std::convert::Infallible;

/// A directed V2V link from sender `from` to receiver `to` (0 = leader).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Link {
    /// Sender id (0 = leader).
    pub from: usize,
    /// Receiving follower id 1..N.
    pub to: usize,
}

/// The network model: decides the fate of each packet on each link, now or later.
pub trait Gate {
    /// The packet `msg` on `link` as it reaches the receiver before the next control step
    /// (possibly altered), or `None` when it is withheld or held for a later step.
    fn forward(&mut self, link: Link, msg: &V2vMessage) -> Option<V2vMessage>;

    /// Hands `deliver` every held packet due by control step `step` (to be in the receivers'
    /// hands before that step runs); a stateless gate holds none.
    fn release<E>(
        &mut self,
        _step: u64,
        _deliver: impl FnMut(Link, V2vMessage) -> Result<(), E>,
    ) -> Result<(), E> {
        Ok(())
    }
}

/// Any `FnMut(link, send_step) -> bool` is a gate that passes or withholds (forced modes,
/// tests).
impl<F: FnMut(Link, u64) -> bool> Gate for F {
    fn forward(&mut self, link: Link, msg: &V2vMessage) -> Option<V2vMessage> {
        self(link, msg.step).then_some(*msg)
    }
}

/// The attack gate: withholds a packet whose link is under DoS at its send time `t_k`, or that
/// the Bernoulli loss drops ([`gate_forwards`]).
#[derive(Debug, Clone)]
pub struct DosGate {
    schedule: DosSchedule,
    timing: Timing,
}

impl DosGate {
    /// The gate of the scenario's attack.
    pub fn new(scn: &Scenario) -> Self {
        Self {
            schedule: scn.attack.clone(),
            timing: scn.timing,
        }
    }
}

impl DosGate {
    /// Whether the packet sent on `link` at `send_step` is withheld (the gate is a pure
    /// function of link and send step, so it needs no `&mut`).
    pub fn withholds(&self, link: Link, send_step: u64) -> bool {
        let send_time = self.timing.time_of(send_step);
        !gate_forwards(&self.schedule, link.from, link.to, send_step, send_time)
    }
}

impl Gate for DosGate {
    fn forward(&mut self, link: Link, msg: &V2vMessage) -> Option<V2vMessage> {
        (!self.withholds(link, msg.step)).then_some(*msg)
    }
}

/// The V2V links of the topology: the followers that hear each sender.
#[derive(Debug, Clone, PartialEq)]
pub struct Network {
    /// Receivers of each sender (index = sender id, 0 = leader).
    receivers: Vec<Vec<usize>>,
}

impl Network {
    /// The links of the scenario's topology.
    pub fn new(scn: &Scenario) -> Self {
        Self {
            receivers: scn.topology.receivers(),
        }
    }

    /// Number of senders (the leader and every follower).
    pub fn senders(&self) -> usize {
        self.receivers.len()
    }

    /// The one fan-out: offers the packet `msg` to `gate` on each of its sender's links, in
    /// receiver order, and hands each link with what reaches the receiver now (`None`:
    /// withheld or held for later) to `on_link` (an id outside the platoon has no links).
    pub fn fan_out<E>(
        &self,
        gate: &mut impl Gate,
        msg: &V2vMessage,
        mut on_link: impl FnMut(Link, Option<V2vMessage>) -> Result<(), E>,
    ) -> Result<(), E> {
        let Some(receivers) = self.receivers.get(msg.sender) else {
            return Ok(());
        };
        for &to in receivers {
            let link = Link {
                from: msg.sender,
                to,
            };
            on_link(link, gate.forward(link, msg))?;
        }
        Ok(())
    }

    /// Delivers `packets` (in order) to every follower `gate` lets each one through to now,
    /// then what the gate releases for step `next_step`.
    pub fn deliver(
        &self,
        gate: &mut impl Gate,
        packets: &[V2vMessage],
        next_step: u64,
        followers: &mut [impl Controller],
    ) {
        for msg in packets {
            let delivered = self.fan_out(gate, msg, |link, out| {
                if let Some(m) = out {
                    followers[link.to - 1].receive(m);
                }
                Ok::<(), Infallible>(())
            });
            let Ok(()) = delivered;
        }
        let released = gate.release(next_step, |link, m| {
            followers[link.to - 1].receive(m);
            Ok::<(), Infallible>(())
        });
        let Ok(()) = released;
    }
}

/// The platoon between two control steps: true states, controllers, the packets of the last
/// beacon step not yet delivered, and what the followers produced at the last step. The
/// controllers are the built-in [`Follower`] unless a user's own law is given.
#[derive(Debug, Clone)]
pub struct Platoon<C = Follower> {
    /// True states of the leader and the followers.
    pub plant: Plant,
    /// Controllers of followers 1..N.
    pub followers: Vec<C>,
    /// Packets sent at the last beacon step (followers, then the leader), not yet delivered.
    pub in_flight: Vec<V2vMessage>,
    /// Commands `u_i(k)` of the last control step (index i-1).
    pub u: Vec<f64>,
    /// Whether follower i's strategy was active at the last control step (index i-1).
    pub degraded: Vec<bool>,
    /// Whether follower i had an incoming link withheld at the last control step (index
    /// i-1, [`AttackExposure`]).
    pub attacked: Vec<bool>,
    /// The attack kinds acting on follower i's incoming links at the last control step
    /// (index i-1, bits [`crate::core::RuleKind::bit`]).
    pub kinds: Vec<u8>,
    network: Network,
    exposure: AttackExposure,
    readings: Vec<SensorReading>,
}

impl Platoon {
    /// The scenario at t = 0 with the built-in controllers, nothing in flight.
    pub fn new(scn: &Scenario) -> Self {
        Self::with_controllers(scn, |id| Follower::new(scn, id))
    }
}

impl<C: Controller> Platoon<C> {
    /// The scenario at t = 0 with follower i's controller `controller(i)`, nothing in flight.
    pub fn with_controllers(scn: &Scenario, controller: impl FnMut(usize) -> C) -> Self {
        let n = scn.followers();
        let no_reading = SensorReading {
            y: Vector3::zeros(),
            radar: None,
        };
        Self {
            plant: Plant::new(scn),
            followers: (1..=n).map(controller).collect(),
            in_flight: Vec::with_capacity(n + 1),
            u: vec![0.0; n],
            degraded: vec![false; n],
            attacked: vec![false; n],
            kinds: vec![0; n],
            network: Network::new(scn),
            exposure: AttackExposure::new(scn),
            readings: vec![no_reading; n],
        }
    }

    /// Hands every packet in flight to `gate`, each one it passes to its receiver, and what
    /// it releases for control step `next_step`.
    pub fn deliver(&mut self, gate: &mut impl Gate, next_step: u64) {
        self.network
            .deliver(gate, &self.in_flight, next_step, &mut self.followers);
        self.in_flight.clear();
    }

    /// The one control step `k` over all followers: sensors read, every controller's step run,
    /// commands and flags kept (and which followers the attack cuts off at `k`); with
    /// `beacon`, their packets and the leader's go in flight.
    pub fn control_step(&mut self, k: u64, beacon: bool) {
        self.exposure.mark(k, &mut self.attacked, &mut self.kinds);
        self.plant.read_sensors(&mut self.readings);
        self.in_flight.clear();
        let steps = self.followers.iter_mut().zip(&self.readings);
        for (i, (f, reading)) in steps.enumerate() {
            let out = f.step(k, reading);
            self.u[i] = out.u;
            self.degraded[i] = out.degraded;
            if beacon {
                self.in_flight.push(out.packet);
            }
        }
        if beacon {
            self.in_flight.push(self.plant.leader_message(k));
        }
    }

    /// Holds the last commands over one control period and integrates the plant.
    pub fn integrate(&mut self) {
        for (i, &u) in self.u.iter().enumerate() {
            self.plant.apply(i + 1, u);
        }
        self.plant.advance();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::attack::{DosTargets, DosWindow, WindowOrigin};
    use crate::core::topology::{Topology, TopologyKind};

    fn scenario() -> Scenario {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/thesis_case1.toml");
        match crate::config::load_scenario(&path) {
            Ok(s) => s,
            Err(e) => panic!("{e}"),
        }
    }

    #[test]
    fn fan_out_offers_every_link_of_the_sender_in_order() {
        let mut scn = scenario();
        scn.topology = match Topology::preset(TopologyKind::Bdl, 3) {
            Some(t) => t,
            None => panic!("bdl is a preset"),
        };
        let network = Network::new(&scn);
        let mut seen = Vec::new();
        let mut gate = |link: Link, step: u64| link.to != 3 && step == 4;
        let msg = V2vMessage {
            sender: 2,
            step: 4,
            state: Vector3::zeros(),
            u: 0.0,
        };
        let r = network.fan_out(&mut gate, &msg, |link, out| {
            seen.push((link.to, out.is_some()));
            Ok::<(), ()>(())
        });
        assert_eq!(r, Ok(()));
        assert_eq!(seen, [(1, true), (3, false)]);
    }

    #[test]
    fn dos_gate_uses_the_send_step_time_and_targets() {
        let mut scn = scenario();
        scn.attack = DosSchedule {
            windows: vec![DosWindow {
                start: 0.5,
                end: 1.0,
            }],
            targets: DosTargets::Leader,
            loss: None,
            origin: WindowOrigin::Explicit,
        };
        let gate = DosGate::new(&scn);
        let k = (0.5 / scn.timing.control_dt).round() as u64;
        assert!(!gate.withholds(Link { from: 0, to: 1 }, k - 1));
        assert!(gate.withholds(Link { from: 0, to: 1 }, k));
        assert!(!gate.withholds(Link { from: 1, to: 2 }, k));
    }
}
