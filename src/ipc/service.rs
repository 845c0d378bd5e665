//! The base every port and every clean-up stands on: the iceoryx2 service flavour, a run's
//! iceoryx2 config, the process-wide settings a node needs (quiet logging, owner-only umask)
//! and the trait a busy-poll waiter spins on.

use super::error::IpcError;
use super::names::RunPrefix;
use iceoryx2::prelude::{
    set_log_level_from_env_or, Config, FileName, LogLevel, SemanticString as _,
};

/// The iceoryx2 service flavour used for every port (inter-process, ports not `Send`).
pub type Svc = iceoryx2::service::ipc::Service;

/// Sets the iceoryx2 log level to `Error` (so "No config file was loaded" is not printed),
/// unless `IOX2_LOG_LEVEL` says otherwise.
pub fn quiet_logging() {
    set_log_level_from_env_or(LogLevel::Error);
}

/// The iceoryx2 config of a run: defaults with `global.prefix` = `<id>.`, so that every file
/// of the run is named `<id>.<rest>`.
pub fn run_config(prefix: &RunPrefix) -> Result<Config, IpcError> {
    let mut config = Config::default();
    let file_prefix = prefix.file_prefix();
    config.global.prefix =
        FileName::new(file_prefix.as_bytes()).map_err(|source| IpcError::InvalidName {
            name: file_prefix.clone(),
            source,
        })?;
    Ok(config)
}

/// Sets the process umask to 077, so every file iceoryx2 creates afterwards is owner-only.
pub fn restrict_umask() {
    // SAFETY: umask cannot fail and touches no memory.
    unsafe {
        libc::umask(0o077);
    }
}

/// Something a busy-poll waiter can spin on without system calls.
pub trait Pollable {
    /// True if a receive would return a sample (or an error).
    fn has_pending(&self) -> bool;
}
