//! The seat of a follower's control law: what the core's control step, the offline simulator
//! and a vehicle controller process call, so a user's own law runs in all of them.

use super::estimation::V2vMessage;
use super::follower::{Follower, FollowerOutput, SensorReading};

/// A follower's controller as the step function sees it: packets in, one step per sample.
///
/// The built-in [`Follower`] implements it; so can a user's own law, which then runs in
/// [`crate::sim::simulate_controllers`] and, through [`crate::emulator::vehicle::run_seat`],
/// as a seat of the emulator.
pub trait Controller {
    /// Offers a V2V packet the network delivered; `false` when its sender is not one of this
    /// follower's neighbours (the emulator counts those).
    fn receive(&mut self, msg: V2vMessage) -> bool;

    /// Runs control step `k` with this step's sensor reading: the command, whether a DoS
    /// strategy was active, and the V2V packet `{i, k, xhat_i(k), u_i(k)}` (sent at beacon
    /// steps only).
    fn step(&mut self, k: u64, reading: &SensorReading) -> FollowerOutput;
}

impl Controller for Follower {
    fn receive(&mut self, msg: V2vMessage) -> bool {
        Follower::receive(self, msg)
    }

    fn step(&mut self, k: u64, reading: &SensorReading) -> FollowerOutput {
        Follower::step(self, k, reading)
    }
}

/// A boxed law is a law (a platoon mixing built-in and user controllers).
impl<C: Controller + ?Sized> Controller for Box<C> {
    fn receive(&mut self, msg: V2vMessage) -> bool {
        (**self).receive(msg)
    }

    fn step(&mut self, k: u64, reading: &SensorReading) -> FollowerOutput {
        (**self).step(k, reading)
    }
}
