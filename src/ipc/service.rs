//! The base every port and every clean-up stands on: the iceoryx2 service flavour, a run's
//! iceoryx2 config, the settings a node needs (quiet logging, an owner-only umask while
//! iceoryx2 creates files) and the trait a busy-poll waiter spins on.

use super::error::IpcError;
use super::names::RunPrefix;
use iceoryx2::prelude::{
    set_log_level_from_env_or, Config, FileName, LogLevel, SemanticString as _,
};
use std::sync::{Mutex, PoisonError};

/// The iceoryx2 service flavour used for every port (inter-process, ports not `Send`).
pub type Svc = iceoryx2::service::ipc::Service;

/// Sets the iceoryx2 log level to `Error` (so "No config file was loaded" is not printed),
/// unless `IOX2_LOG_LEVEL` says otherwise.
pub fn quiet_logging() {
    set_log_level_from_env_or(LogLevel::Error);
}

/// The iceoryx2 config of a run: defaults with `global.prefix` = `<id>.`, so that every file
/// of the run is named `<id>.<rest>`, and a subscriber's buffer of expired connections cut
/// from 128 to its borrow limit: every receive scans that many slots plus one per publisher.
pub fn run_config(prefix: &RunPrefix) -> Result<Config, IpcError> {
    let mut config = Config::default();
    let pubsub = &mut config.defaults.publish_subscribe;
    pubsub.subscriber_expired_connection_buffer = pubsub.subscriber_max_borrowed_samples;
    let file_prefix = prefix.file_prefix();
    config.global.prefix =
        FileName::new(file_prefix.as_bytes()).map_err(|source| IpcError::InvalidName {
            name: file_prefix.clone(),
            source,
        })?;
    Ok(config)
}

/// Guards held now, and the umask to restore when the last one goes.
static UMASK_GUARDS: Mutex<(usize, libc::mode_t)> = Mutex::new((0, 0));

/// Umask 077 while it lives, the previous umask back when the last guard is dropped: hold one
/// while iceoryx2 creates its files (node, services, ports), so that they are owner-only
/// while every other file of the process (the run folder) follows the user's umask.
///
/// The umask is per process: guards nest and may be held by several threads at once, and a
/// file another thread creates while a guard is held is owner-only too.
#[derive(Debug)]
pub struct UmaskGuard {
    _private: (),
}

impl UmaskGuard {
    /// Sets umask 077 (if no guard is held yet) until the returned guard is dropped.
    pub fn owner_only() -> Self {
        let mut held = UMASK_GUARDS.lock().unwrap_or_else(PoisonError::into_inner);
        if held.0 == 0 {
            // SAFETY: umask cannot fail and touches no memory.
            held.1 = unsafe { libc::umask(0o077) };
        }
        held.0 += 1;
        Self { _private: () }
    }
}

impl Drop for UmaskGuard {
    fn drop(&mut self) {
        let mut held = UMASK_GUARDS.lock().unwrap_or_else(PoisonError::into_inner);
        held.0 = held.0.saturating_sub(1);
        if held.0 == 0 {
            // SAFETY: as above.
            unsafe {
                libc::umask(held.1);
            }
        }
    }
}

/// Something a busy-poll waiter can spin on without system calls.
pub trait Pollable {
    /// True if a receive would return a sample (or an error).
    fn has_pending(&self) -> bool;
}
