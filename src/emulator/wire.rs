//! Conversions between the core's messages and the shared-memory packets, with the checks a
//! receiver applies before using a packet (sender in range, step in its window).
//!
//! Values are not checked for finiteness: each channel has one publisher, its legitimate
//! sender, so a NaN or infinite value is that sender's truth (a closed loop diverging), and
//! it is passed on exactly as the simulator passes it on, until the plant reports the
//! divergence. Refusing it would leave a lockstep run waiting for an answer that never comes.

use crate::core::{SensorReading, V2vMessage};
use crate::ipc::{SensorSample, V2vPacket};
use nalgebra::Vector3;

/// Wire form of a V2V message, stamped with the send time.
pub fn to_packet(msg: &V2vMessage, sent_ns: u64) -> V2vPacket {
    V2vPacket {
        sender: msg.sender as u32,
        _pad: 0,
        step: msg.step,
        state: [msg.state[0], msg.state[1], msg.state[2]],
        u: msg.u,
        sent_ns,
    }
}

/// Core form of a received V2V packet, or `None` if its sender is not a vehicle of the run.
pub fn from_packet(p: &V2vPacket, followers: usize) -> Option<V2vMessage> {
    ((p.sender as usize) <= followers).then(|| V2vMessage {
        sender: p.sender as usize,
        step: p.step,
        state: Vector3::new(p.state[0], p.state[1], p.state[2]),
        u: p.u,
    })
}

/// Wire form of follower `vehicle`'s sensor reading at step `step`.
pub fn to_sample(
    r: &SensorReading,
    vehicle: usize,
    step: u64,
    sim_time: f64,
    y_len: usize,
    sent_ns: u64,
) -> SensorSample {
    SensorSample {
        step,
        sim_time,
        sent_ns,
        vehicle: vehicle as u32,
        radar_valid: u32::from(r.radar.is_some()),
        y: [r.y[0], r.y[1], r.y[2]],
        y_len: y_len as u32,
        _pad: 0,
        radar: r.radar.unwrap_or([0.0; 2]),
    }
}

/// Core form of a received sample.
pub fn from_sample(s: &SensorSample) -> SensorReading {
    SensorReading {
        y: Vector3::new(s.y[0], s.y[1], s.y[2]),
        radar: (s.radar_valid != 0).then_some(s.radar),
    }
}

/// What a receiver makes of a packet's step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StepVerdict {
    /// Newer than the sender's last packet and not ahead of the receiver's time: used.
    Fresh,
    /// Not newer than the sender's last packet (a duplicate or a reordering): dropped.
    Stale,
    /// More than one beacon period past the receiver's current step: refused, so that a
    /// sender out of step (or a forgery) cannot shadow the genuine packets that follow.
    Future,
}

/// Judges a packet of step `step` from a sender whose last used packet had step `last`, at a
/// receiver whose current step is `current`; `period` is the beacon period in steps.
pub fn judge_step(step: u64, last: Option<u64>, current: u64, period: u64) -> StepVerdict {
    if step > current.saturating_add(period) {
        StepVerdict::Future
    } else if last.is_some_and(|l| step <= l) {
        StepVerdict::Stale
    } else {
        StepVerdict::Fresh
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_future_step_is_refused_and_later_genuine_ones_are_used() {
        let period = 2;
        // current step 10, last used packet of the sender: step 8
        assert_eq!(
            judge_step(1 << 62, Some(8), 10, period),
            StepVerdict::Future
        );
        // the refused packet did not move `last`: the genuine next one is used
        assert_eq!(judge_step(10, Some(8), 10, period), StepVerdict::Fresh);
        assert_eq!(judge_step(12, Some(10), 10, period), StepVerdict::Fresh);
        assert_eq!(judge_step(13, Some(10), 10, period), StepVerdict::Future);
        assert_eq!(judge_step(10, Some(10), 12, period), StepVerdict::Stale);
        assert_eq!(judge_step(0, None, 0, period), StepVerdict::Fresh);
        assert_eq!(
            judge_step(u64::MAX, None, u64::MAX - 1, period),
            StepVerdict::Fresh
        );
    }
}
