//! The one statement of a diverged closed loop, shared by the simulator, the plant process and
//! the launcher so that every engine reports it in the same words.

use thiserror::Error;

/// A follower's state became NaN or infinite at a control step: the closed loop diverged.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
#[error("state of vehicle {vehicle} is not finite at step {step} (t = {time:.3} s): the closed loop diverged")]
pub struct Divergence {
    /// Follower id (1..N).
    pub vehicle: usize,
    /// Control step at which the state was first seen non-finite.
    pub step: u64,
    /// Time of that step (s).
    pub time: f64,
}
