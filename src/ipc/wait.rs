//! Wait strategy: an iceoryx2 [`WaitSet`] (epoll) over wake listeners plus an optional Linux
//! `timerfd` with absolute CLOCK_MONOTONIC deadlines (attached through iceoryx2's
//! `FileDescriptorBased` + `SynchronousMultiplexing` traits, since WaitSet timeouts are whole
//! milliseconds), or a busy-poll mode that spins on the subscribers without system calls.
//!
//! Use: create the `WaitSet` ([`new_waitset`]), the [`TimerFd`] and the listeners first, then
//! a [`Waiter`] borrowing them; per cycle `set_deadline` (absolute ns), `wait`, then receive
//! every subscriber until `None` (the waiter already drained the listeners).

use super::clock::monotonic_ns;
use super::error::IpcError;
use super::ports::WakeListener;
use super::service::{Pollable, Svc};
use iceoryx2::prelude::{
    CallbackProgression, FileDescriptor, FileDescriptorBased, SynchronousMultiplexing, WaitSet,
    WaitSetAttachmentId, WaitSetBuilder, WaitSetGuard,
};
use iceoryx2::waitset::WaitSetRunResult;
use iceoryx2_bb_posix::signal::SignalHandler;

/// How a process waits for input.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum WaitMode {
    /// Block in epoll on the wake listener (+ timer); senders notify after publishing.
    #[default]
    Blocking,
    /// Spin on the subscribers and the clock, no system calls; burns a core per process.
    BusyPoll,
}

impl WaitMode {
    /// Whether senders should notify the receiver's wake event after publishing (in busy
    /// mode nobody drains the listeners, so notifying is wasted system calls).
    pub fn notifies(self) -> bool {
        self == WaitMode::Blocking
    }
}

/// Creates the iceoryx2 WaitSet of a process (SIGINT/SIGTERM are caught and reported as
/// [`Wake::terminate`]).
pub fn new_waitset() -> Result<WaitSet<Svc>, IpcError> {
    Ok(WaitSetBuilder::new().create::<Svc>()?)
}

/// A non-blocking Linux timerfd on CLOCK_MONOTONIC, armed with absolute one-shot deadlines.
#[derive(Debug)]
pub struct TimerFd {
    fd: FileDescriptor,
    raw: i32,
}

impl TimerFd {
    /// Creates a disarmed timer (`timerfd_create(CLOCK_MONOTONIC, TFD_NONBLOCK | TFD_CLOEXEC)`).
    pub fn new() -> Result<Self, IpcError> {
        // SAFETY: plain system call without pointers.
        let raw = unsafe {
            libc::timerfd_create(
                libc::CLOCK_MONOTONIC,
                libc::TFD_NONBLOCK | libc::TFD_CLOEXEC,
            )
        };
        if raw < 0 {
            return Err(IpcError::last_os("timerfd_create"));
        }
        match FileDescriptor::new(raw) {
            Some(fd) => Ok(Self { fd, raw }),
            None => {
                // SAFETY: `raw` is a descriptor we own and nobody else refers to.
                unsafe { libc::close(raw) };
                Err(IpcError::Sys {
                    call: "FileDescriptor::new(timerfd)",
                    source: std::io::Error::from(std::io::ErrorKind::InvalidInput),
                })
            }
        }
    }

    fn settime(&self, flags: i32, ns: u64) -> Result<(), IpcError> {
        let spec = libc::itimerspec {
            it_interval: libc::timespec {
                tv_sec: 0,
                tv_nsec: 0,
            },
            it_value: libc::timespec {
                tv_sec: (ns / 1_000_000_000) as libc::time_t,
                tv_nsec: (ns % 1_000_000_000) as libc::c_long,
            },
        };
        // SAFETY: `spec` is a valid itimerspec, the old-value pointer may be null.
        let rc = unsafe { libc::timerfd_settime(self.raw, flags, &spec, std::ptr::null_mut()) };
        if rc < 0 {
            return Err(IpcError::last_os("timerfd_settime"));
        }
        Ok(())
    }

    /// Arms the timer to fire once at the absolute CLOCK_MONOTONIC time `deadline_ns`
    /// (a deadline in the past fires at once).
    pub fn arm_at(&self, deadline_ns: u64) -> Result<(), IpcError> {
        // an all-zero it_value would disarm: clamp to 1 ns
        self.settime(libc::TFD_TIMER_ABSTIME, deadline_ns.max(1))
    }

    /// Disarms the timer.
    pub fn disarm(&self) -> Result<(), IpcError> {
        self.settime(0, 0)
    }

    /// Reads (clears) the expiration count; 0 if it has not fired.
    pub fn consume(&self) -> Result<u64, IpcError> {
        let mut count: u64 = 0;
        // SAFETY: reads 8 bytes into a valid u64.
        let n = unsafe {
            libc::read(
                self.raw,
                (&mut count as *mut u64).cast::<libc::c_void>(),
                std::mem::size_of::<u64>(),
            )
        };
        if n < 0 {
            let e = std::io::Error::last_os_error();
            if e.kind() == std::io::ErrorKind::WouldBlock {
                return Ok(0);
            }
            return Err(IpcError::Sys {
                call: "read(timerfd)",
                source: e,
            });
        }
        Ok(count)
    }
}

impl FileDescriptorBased for TimerFd {
    fn file_descriptor(&self) -> &FileDescriptor {
        &self.fd
    }
}

impl SynchronousMultiplexing for TimerFd {}

/// What ended a [`Waiter::wait`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Wake {
    /// A listener fired (blocking) or a pollable has data (busy); receive until `None`.
    pub notified: bool,
    /// The deadline set with [`Waiter::set_deadline`] has passed (it is now cleared).
    pub deadline_reached: bool,
    /// SIGINT or SIGTERM was received: shut down.
    pub terminate: bool,
}

type Attachment<'a> = (WaitSetAttachmentId<Svc>, WaitSetGuard<'a, 'a, Svc>);

enum Mode<'a> {
    Blocking {
        waitset: &'a WaitSet<Svc>,
        listeners: Vec<(&'a WakeListener, Attachment<'a>)>,
        timer: Option<(&'a TimerFd, Attachment<'a>)>,
    },
    Busy {
        pollables: Vec<&'a dyn Pollable>,
    },
}

/// Waits for wake-ups and/or an absolute deadline, in blocking or busy-poll mode.
pub struct Waiter<'a> {
    mode: Mode<'a>,
    deadline_ns: Option<u64>,
}

impl std::fmt::Debug for Waiter<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let mode = match &self.mode {
            Mode::Blocking { .. } => "Blocking",
            Mode::Busy { .. } => "BusyPoll",
        };
        f.debug_struct("Waiter")
            .field("mode", &mode)
            .field("deadline_ns", &self.deadline_ns)
            .finish()
    }
}

fn attach<'a, T: SynchronousMultiplexing + std::fmt::Debug>(
    waitset: &'a WaitSet<Svc>,
    what: &'a T,
) -> Result<Attachment<'a>, IpcError> {
    let guard = waitset.attach_notification(what)?;
    Ok((WaitSetAttachmentId::from_guard(&guard), guard))
}

impl<'a> Waiter<'a> {
    /// Blocking waiter: attaches `listeners` and (for deadlines) `timer` to `waitset`.
    pub fn blocking(
        waitset: &'a WaitSet<Svc>,
        listeners: &[&'a WakeListener],
        timer: Option<&'a TimerFd>,
    ) -> Result<Self, IpcError> {
        let mut attached = Vec::with_capacity(listeners.len());
        for l in listeners {
            attached.push((*l, attach(waitset, l.port())?));
        }
        let timer = match timer {
            Some(t) => Some((t, attach(waitset, t)?)),
            None => None,
        };
        if attached.is_empty() && timer.is_none() {
            return Err(IpcError::NothingToWaitOn);
        }
        Ok(Self {
            mode: Mode::Blocking {
                waitset,
                listeners: attached,
                timer,
            },
            deadline_ns: None,
        })
    }

    /// Busy-poll waiter spinning on `pollables` (typically the process's receivers).
    pub fn busy(pollables: &[&'a dyn Pollable]) -> Self {
        Self {
            mode: Mode::Busy {
                pollables: pollables.to_vec(),
            },
            deadline_ns: None,
        }
    }

    /// Sets the absolute CLOCK_MONOTONIC deadline (ns) of the following waits.
    pub fn set_deadline(&mut self, deadline_ns: u64) -> Result<(), IpcError> {
        if let Mode::Blocking { timer, .. } = &self.mode {
            match timer {
                Some((t, _)) => t.arm_at(deadline_ns)?,
                None => return Err(IpcError::NothingToWaitOn),
            }
        }
        self.deadline_ns = Some(deadline_ns);
        Ok(())
    }

    /// Removes the deadline.
    pub fn clear_deadline(&mut self) -> Result<(), IpcError> {
        if let Mode::Blocking {
            timer: Some((t, _)),
            ..
        } = &self.mode
        {
            t.disarm()?;
            t.consume()?;
        }
        self.deadline_ns = None;
        Ok(())
    }

    /// The current deadline, if any.
    pub fn deadline(&self) -> Option<u64> {
        self.deadline_ns
    }

    /// Waits until a wake-up, the deadline or a termination signal; drains the fired
    /// listeners before returning (the caller then receives until `None`).
    pub fn wait(&mut self) -> Result<Wake, IpcError> {
        match &self.mode {
            Mode::Blocking {
                waitset,
                listeners,
                timer,
            } => wait_blocking(waitset, listeners, timer.as_ref(), &mut self.deadline_ns),
            Mode::Busy { pollables } => wait_busy(pollables, &mut self.deadline_ns),
        }
    }
}

/// The blocking wait: drain, then block in the WaitSet until a listener, the timer or a
/// signal fires.
#[inline]
fn wait_blocking(
    waitset: &WaitSet<Svc>,
    listeners: &[(&WakeListener, Attachment<'_>)],
    timer: Option<&(&TimerFd, Attachment<'_>)>,
    deadline_ns: &mut Option<u64>,
) -> Result<Wake, IpcError> {
    let mut wake = Wake::default();
    // iceoryx2 0.10's event can lose a wake-up: a drain that races a notifier
    // leaves the listener "notified" with an empty socket, and later notifiers
    // then skip the socket write, so epoll never fires again. Draining before
    // every block resets that state; if it found events, the caller has work and
    // must not block.
    let mut pending = 0;
    for (l, _) in listeners.iter() {
        pending += l.drain()?;
    }
    if pending > 0 {
        wake.notified = true;
        if deadline_ns.is_some_and(|d| monotonic_ns() >= d) {
            if let Some((t, _)) = timer {
                t.consume()?;
            }
            wake.deadline_reached = true;
            *deadline_ns = None;
        }
        return Ok(wake);
    }
    let mut fired: u64 = 0;
    let mut timer_fired = false;
    let timer_id = timer.map(|(_, (id, _))| id);
    let result = super::alloc::in_ipc(|| {
        waitset.wait_and_process_once(|id| {
            if timer_id == Some(&id) {
                timer_fired = true;
            } else if let Some(k) = listeners.iter().position(|(_, (lid, _))| lid == &id) {
                fired |= 1u64 << k.min(63);
            }
            CallbackProgression::Continue
        })
    })?;
    for (k, (l, _)) in listeners.iter().enumerate() {
        if fired & (1u64 << k.min(63)) != 0 {
            l.drain()?;
            wake.notified = true;
        }
    }
    let passed = deadline_ns.is_some_and(|d| monotonic_ns() >= d);
    if timer_fired || passed {
        if let Some((t, _)) = timer {
            t.consume()?;
        }
        if deadline_ns.is_some() {
            wake.deadline_reached = true;
        }
        *deadline_ns = None;
    }
    // Only SIGINT/SIGTERM end a process. An interrupt (EINTR: SIGCONT after a stop, a
    // debugger or strace attaching, SIGCHLD) is a wake-up with nothing to do: the caller
    // waits again, and a pending termination request is reported by that next wait.
    wake.terminate = matches!(result, WaitSetRunResult::TerminationRequest);
    Ok(wake)
}

/// The busy wait: spins on the pollables and the clock.
#[inline]
fn wait_busy(pollables: &[&dyn Pollable], deadline_ns: &mut Option<u64>) -> Result<Wake, IpcError> {
    let mut wake = Wake::default();
    if pollables.is_empty() && deadline_ns.is_none() {
        return Err(IpcError::NothingToWaitOn);
    }
    let mut spins: u32 = 0;
    loop {
        wake.notified = pollables.iter().any(|p| p.has_pending());
        wake.deadline_reached = deadline_ns.is_some_and(|d| monotonic_ns() >= d);
        if wake.notified || wake.deadline_reached {
            break;
        }
        // iceoryx2's handler turns SIGINT/SIGTERM (also the launcher's death signal) into a
        // flag that only a WaitSet reads: a spinning process must look at it itself, or it
        // would run on as an orphan.
        spins = spins.wrapping_add(1);
        if spins.is_multiple_of(4096) && SignalHandler::termination_requested() {
            wake.terminate = true;
            break;
        }
        std::hint::spin_loop();
    }
    if wake.deadline_reached {
        *deadline_ns = None;
    }
    Ok(wake)
}
