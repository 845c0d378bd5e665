//! The multi-process real-time emulator (docs/protocols.md): thin process shells around the
//! core's step function, talking over iceoryx2 shared memory.
//!
//! - `plant`: true dynamics at the plant rate, sensor samples, commands, the leader's beacon;
//! - `gate`: forwards V2V packets, withholding those the DoS schedule hits;
//! - `vehicle`: one follower's controller (`core::Follower`, unchanged);
//! - `launcher`: `platoon run`, which starts the others and collects their reports;
//! - `seat`: the seat file an `--external` controller reads (docs/formats.md#seat-file);
//! - `shell`: what every process does around its loop (scenario, node, handshake, report);
//! - `error`: [`EmulatorError`], with the divergence of the closed loop told apart.

pub mod error;
pub mod gate;
pub mod launcher;
pub mod plant;
pub mod report;
pub mod role;
pub mod seat;
pub mod shell;
pub mod stream;
pub mod vehicle;
pub mod wire;

pub use error::EmulatorError;
pub use shell::Role;

use crate::config::{
    emulator_settings, load_scenario_file, validate, ConfigError, EmulatorSettings,
};
use crate::core::Scenario;
use crate::ipc::{RunPrefix, ServiceNames, WaitMode};
use clap::Args;
use std::path::{Path, PathBuf};

/// File name of the effective scenario inside `<run dir>/processes/` (the run folder's own
/// name for it: one writer, [`crate::output::write_scenario`]).
pub use crate::output::SCENARIO_FILE;

/// Arguments every emulator process takes (the launcher passes them; an external controller
/// started by hand passes the same).
#[derive(Debug, Clone, Args)]
pub struct ProcessArgs {
    /// The run's `processes/` folder (effective scenario in, reports out).
    #[arg(long)]
    pub run_dir: PathBuf,
    /// Run id: the prefix of every shared-memory service of the run.
    #[arg(long)]
    pub run_id: String,
    /// Plant waits for every command (and the gate) each step: output equals `platoon sim`.
    #[arg(long)]
    pub lockstep: bool,
    /// Spin instead of blocking (burns a core per process).
    #[arg(long)]
    pub busy_poll: bool,
    /// Pin this process to a CPU.
    #[arg(long)]
    pub pin: Option<usize>,
    /// SCHED_FIFO priority (also mlockall).
    #[arg(long)]
    pub fifo: Option<i32>,
    /// Real-time speed factor (2 = twice as fast as real time).
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// PID of the launcher: when it no longer exists, this process stops (an external
    /// seat is not its child, so no death signal reaches it).
    #[arg(long)]
    pub launcher_pid: Option<u32>,
}

impl ProcessArgs {
    /// Scenario and emulator settings the launcher wrote for this run.
    pub fn load(&self) -> Result<(Scenario, EmulatorSettings), ConfigError> {
        let path = self.run_dir.join(SCENARIO_FILE);
        let file = path.display().to_string();
        let raw = load_scenario_file(&path)?;
        Ok((validate(&raw, &file)?, emulator_settings(&raw, &file)?))
    }

    /// Service names of this run.
    pub fn names(&self, followers: usize) -> Result<ServiceNames, crate::ipc::IpcError> {
        Ok(ServiceNames::new(
            RunPrefix::new(&self.run_id)?,
            followers as u32,
        ))
    }

    /// Blocking or busy-poll waits.
    pub fn wait_mode(&self) -> WaitMode {
        if self.busy_poll {
            WaitMode::BusyPoll
        } else {
            WaitMode::Blocking
        }
    }

    /// Arguments to pass on to a child process.
    pub fn to_args(&self) -> Vec<String> {
        let mut a = vec![
            "--run-dir".to_string(),
            self.run_dir.display().to_string(),
            "--run-id".to_string(),
            self.run_id.clone(),
            "--speed".to_string(),
            self.speed.to_string(),
        ];
        if let Some(pid) = self.launcher_pid {
            a.push("--launcher-pid".into());
            a.push(pid.to_string());
        }
        if self.lockstep {
            a.push("--lockstep".into());
        }
        if self.busy_poll {
            a.push("--busy-poll".into());
        }
        if let Some(p) = self.fifo {
            a.push("--fifo".into());
            a.push(p.to_string());
        }
        a
    }
}

/// Applies `--pin` and `--fifo`; what the OS refuses is returned as a note, never fatal.
pub fn apply_realtime(pin: Option<usize>, fifo: Option<i32>) -> Vec<String> {
    let mut notes = Vec::new();
    if let Some(cpu) = pin {
        // SAFETY: cpu_set_t is plain data; sched_setaffinity reads it.
        let ok = unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            libc::CPU_SET(cpu, &mut set);
            libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) == 0
        };
        if !ok {
            notes.push(format!(
                "pinning to CPU {cpu} refused: {}",
                std::io::Error::last_os_error()
            ));
        }
    }
    if let Some(prio) = fifo {
        let param = libc::sched_param {
            sched_priority: prio,
        };
        // SAFETY: plain system calls on this process.
        let ok = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) == 0 };
        if !ok {
            notes.push(format!(
                "SCHED_FIFO {prio} refused: {} (needs root or RLIMIT_RTPRIO)",
                std::io::Error::last_os_error()
            ));
        }
        // SAFETY: as above.
        if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } != 0 {
            notes.push(format!(
                "mlockall refused: {}",
                std::io::Error::last_os_error()
            ));
        }
    }
    notes
}

/// Puts the gate under SCHED_BATCH when it runs without `--fifo`: a batch task does not
/// preempt the task that woke it, so a vehicle sends its command and packet and sleeps
/// before the gate runs, instead of being switched out and in again (two context switches,
/// the costliest part of a period on a VM), and the packets of one period come in fewer
/// wake-ups (a notifier skips its socket write while the gate has not drained). The gate
/// has a whole period for its packets; the vehicles stay normal tasks, since a batch task
/// also waits for the end of another task's time slice on a busy CPU. Same priority
/// otherwise; any user may choose it. A refusal is a note.
pub fn apply_batch() -> Option<String> {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: plain system call on this process.
    let ok = unsafe { libc::sched_setscheduler(0, libc::SCHED_BATCH, &param) == 0 };
    (!ok).then(|| format!("SCHED_BATCH refused: {}", std::io::Error::last_os_error()))
}

/// Gives the plant a short time slice (100 us; SCHED_OTHER with `sched_runtime`, EEVDF's
/// slice request, Linux 6.12 and later) when it runs without `--fifo`: its virtual deadline
/// is then earlier than those of the vehicles it wakes, so they do not preempt it after
/// each notification (it publishes every sample in one go, well inside the slice), and it
/// preempts them when its tick comes. Any user may ask; a refusal (an older kernel) is a
/// note.
pub fn apply_short_slice() -> Option<String> {
    /// `struct sched_attr` (SCHED_ATTR_SIZE_VER1).
    #[repr(C)]
    struct SchedAttr {
        size: u32,
        sched_policy: u32,
        sched_flags: u64,
        sched_nice: i32,
        sched_priority: u32,
        sched_runtime: u64,
        sched_deadline: u64,
        sched_period: u64,
        sched_util_min: u32,
        sched_util_max: u32,
    }
    let attr = SchedAttr {
        size: std::mem::size_of::<SchedAttr>() as u32,
        sched_policy: libc::SCHED_OTHER as u32,
        sched_flags: 0,
        sched_nice: 0,
        sched_priority: 0,
        sched_runtime: 100_000,
        sched_deadline: 0,
        sched_period: 0,
        sched_util_min: 0,
        sched_util_max: 0,
    };
    // SAFETY: sched_setattr(0, attr, 0) on this thread; `attr` is a valid sched_attr.
    let rc = unsafe { libc::syscall(libc::SYS_sched_setattr, 0, &attr as *const SchedAttr, 0) };
    (rc != 0).then(|| {
        format!(
            "a short time slice was refused: {}",
            std::io::Error::last_os_error()
        )
    })
}

/// Exits this child when its launcher dies, so no process runs on as an orphan: the death
/// signal is SIGTERM, which ends the waits of blocking and busy-polling processes alike.
pub fn die_with_parent() {
    // SAFETY: prctl with integer arguments.
    unsafe {
        libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
    }
}

/// Path of a process's report in the run folder.
pub fn report_path(run_dir: &Path, process: &str) -> PathBuf {
    run_dir.join(format!("{process}.json"))
}

/// How long a process waits for its peers during the start-up handshake: longer than the
/// launcher waits for its seats (40 s, 300 s with `--external`), which decides and reports.
pub const HANDSHAKE_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(310);

/// Invalid packets from one seat (commands at the plant, V2V packets at the gate) from which
/// on they are reported as a fault of that seat (`platoon run` then exits 1): a few can be a
/// glitch, this many are a broken controller.
pub const INVALID_PACKETS_FAULT: u64 = 10;

/// How long a ready process waits for the start signal: longer than the launcher waits for
/// every seat to be ready (at most 300 s with external seats), so that only a launcher that
/// is gone lets it expire.
pub const START_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(360);
