//! `[emulator]`: settings only `platoon run` reads.

use super::checks::{shown, Checker};
use super::schema::{ScenarioFile, VehicleLoss};
use super::{ConfigError, MAX_PEER_TIMEOUT};

/// Validated `[emulator]` settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EmulatorSettings {
    /// Fail-safe of a lost vehicle.
    pub on_vehicle_loss: VehicleLoss,
    /// Deceleration of the brake fail-safe (m/s^2, > 0).
    pub brake_decel: f64,
    /// Plant-silence timeout of vehicle processes (s).
    pub peer_timeout: f64,
}

/// Checks `[emulator]`.
pub fn emulator_settings(raw: &ScenarioFile, file: &str) -> Result<EmulatorSettings, ConfigError> {
    let ck = Checker { file };
    let e = &raw.emulator;
    Ok(EmulatorSettings {
        on_vehicle_loss: e.on_vehicle_loss.unwrap_or(VehicleLoss::Brake),
        brake_decel: e
            .brake_decel
            .map_or(Ok(3.0), |x| ck.positive("emulator.brake_decel", x))?,
        peer_timeout: e.peer_timeout.map_or(Ok(5.0), |x| peer_timeout(&ck, x))?,
    })
}

/// `peer_timeout` in (0, MAX_PEER_TIMEOUT] s, so that it fits the nanosecond clock.
fn peer_timeout(ck: &Checker, x: f64) -> Result<f64, ConfigError> {
    let x = ck.positive("emulator.peer_timeout", x)?;
    if x > MAX_PEER_TIMEOUT {
        return Err(ck.err(
            "emulator.peer_timeout",
            format!("must be at most {MAX_PEER_TIMEOUT} s, got {}", shown(x)),
        ));
    }
    Ok(x)
}
