//! `[emulator]`: settings only `platoon run` reads.

use super::checks::Checker;
use super::schema::{ScenarioFile, VehicleLoss};
use super::ConfigError;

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
        peer_timeout: e
            .peer_timeout
            .map_or(Ok(5.0), |x| ck.positive("emulator.peer_timeout", x))?,
    })
}
