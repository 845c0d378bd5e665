//! Conversions between the core's messages and the shared-memory packets, with the checks a
//! receiver applies before trusting a packet (sender in range, finite values).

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

/// Core form of a received V2V packet, or `None` if it cannot be trusted.
pub fn from_packet(p: &V2vPacket, followers: usize) -> Option<V2vMessage> {
    let finite = p.state.iter().all(|x| x.is_finite()) && p.u.is_finite();
    ((p.sender as usize) <= followers && finite).then(|| V2vMessage {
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

/// Core form of a received sample, or `None` if it cannot be trusted.
pub fn from_sample(s: &SensorSample) -> Option<SensorReading> {
    let finite = s.y.iter().all(|x| x.is_finite()) && s.radar.iter().all(|x| x.is_finite());
    finite.then(|| SensorReading {
        y: Vector3::new(s.y[0], s.y[1], s.y[2]),
        radar: (s.radar_valid != 0).then_some(s.radar),
    })
}
