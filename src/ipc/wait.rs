//! Wait strategy: an epoll set of the process's own over the wake listeners' file
//! descriptors plus an optional Linux `timerfd` with absolute CLOCK_MONOTONIC deadlines, a
//! busy-poll mode that spins on the subscribers without system calls, or a plain sleep until
//! an absolute deadline (`clock_nanosleep`) for a loop paced by its clock alone.
//!
//! The epoll set replaces iceoryx2's `WaitSet`, which allocates on every wait (0.10 builds its
//! list of ready attachments per call); this one is created once and waits into a fixed
//! array on the stack, so a steady-state wait allocates nothing.
//!
//! Use: create the set ([`new_waitset`]), the [`TimerFd`] and the listeners first, then a
//! [`Waiter`] borrowing them (with [`Waiter::watching`] the channels their senders notify);
//! per cycle `set_deadline` (absolute ns), `wait`, then receive every subscriber until `None`.

use super::clock::monotonic_ns;
use super::error::IpcError;
use super::ports::WakeListener;
use super::service::Pollable;
use iceoryx2::prelude::FileDescriptorBased;
use iceoryx2_bb_posix::signal::SignalHandler;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

/// Wake-ups of this process so far: returns of a blocking wait from the kernel, or of a busy
/// wait with something to do (the processes wait in one loop each).
static WAKEUPS: AtomicU64 = AtomicU64::new(0);

/// Wake-ups of this process so far ([`Waiter::wait`] calls that slept and woke, or that
/// found work while spinning).
pub fn wakeups() -> u64 {
    WAKEUPS.load(Ordering::Relaxed)
}

/// Whether a SIGCONT came since [`continued`] last looked.
static CONTINUED: AtomicBool = AtomicBool::new(false);

extern "C" fn on_continue(_: libc::c_int) {
    CONTINUED.store(true, Ordering::Relaxed);
}

/// Notes every SIGCONT from now on, so that a process can tell a stop (job control, a
/// debugger) from a late wake-up; false if refused. iceoryx2's signal handler, which also
/// takes SIGCONT (and would then overwrite a pending termination request with it), is
/// installed first, so this handler replaces it for SIGCONT only. Call it before a
/// termination signal can come: it reads (and so clears) iceoryx2's last signal.
pub fn note_continues() -> bool {
    let _ = SignalHandler::termination_requested();
    // SAFETY: a zeroed sigaction with a handler that only stores an atomic flag.
    unsafe {
        let mut action: libc::sigaction = std::mem::zeroed();
        action.sa_sigaction = on_continue as extern "C" fn(libc::c_int) as libc::sighandler_t;
        action.sa_flags = libc::SA_RESTART;
        libc::sigemptyset(&mut action.sa_mask);
        libc::sigaction(libc::SIGCONT, &action, std::ptr::null_mut()) == 0
    }
}

/// Whether the process was continued (SIGCONT) since the last call (with
/// [`note_continues`]).
pub fn continued() -> bool {
    CONTINUED.swap(false, Ordering::Relaxed)
}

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

/// Creates the epoll set a process waits in (SIGINT/SIGTERM, caught by iceoryx2's signal
/// handler, are reported as [`Wake::terminate`]).
pub fn new_waitset() -> Result<EpollSet, IpcError> {
    EpollSet::new()
}

/// Most descriptors one wait reports (a process waits on its wake listener and its timer;
/// more are fine, the rest are reported by the next wait).
const MAX_EVENTS: usize = 8;

/// An epoll instance, created once per process; descriptors are added by [`Waiter::blocking`]
/// and removed when the waiter is dropped.
#[derive(Debug)]
pub struct EpollSet {
    raw: i32,
}

impl EpollSet {
    /// `epoll_create1(EPOLL_CLOEXEC)`.
    pub fn new() -> Result<Self, IpcError> {
        // SAFETY: plain system call without pointers.
        let raw = unsafe { libc::epoll_create1(libc::EPOLL_CLOEXEC) };
        if raw < 0 {
            return Err(IpcError::last_os("epoll_create1"));
        }
        Ok(Self { raw })
    }

    fn ctl(&self, op: i32, fd: i32, token: u64) -> Result<(), IpcError> {
        let mut event = libc::epoll_event {
            events: libc::EPOLLIN as u32,
            u64: token,
        };
        // SAFETY: `event` is a valid epoll_event for the duration of the call.
        if unsafe { libc::epoll_ctl(self.raw, op, fd, &mut event) } < 0 {
            return Err(IpcError::last_os("epoll_ctl"));
        }
        Ok(())
    }

    /// Waits up to `timeout_ms` (-1: until something fires) and writes the tokens of the
    /// ready descriptors into `ready`; an interrupted wait (EINTR) reports none.
    fn wait(&self, ready: &mut [u64; MAX_EVENTS], timeout_ms: i32) -> Result<usize, IpcError> {
        let mut events = [libc::epoll_event { events: 0, u64: 0 }; MAX_EVENTS];
        // SAFETY: `events` has room for MAX_EVENTS entries.
        let n = unsafe {
            libc::epoll_wait(self.raw, events.as_mut_ptr(), MAX_EVENTS as i32, timeout_ms)
        };
        if n < 0 {
            let e = std::io::Error::last_os_error();
            if e.kind() == std::io::ErrorKind::Interrupted {
                return Ok(0);
            }
            return Err(IpcError::Sys {
                call: "epoll_wait",
                source: e,
            });
        }
        let n = n as usize;
        for (slot, e) in ready.iter_mut().zip(&events[..n]) {
            *slot = e.u64;
        }
        Ok(n)
    }
}

impl Drop for EpollSet {
    fn drop(&mut self) {
        // SAFETY: `raw` is a descriptor this set owns.
        unsafe { libc::close(self.raw) };
    }
}

/// A non-blocking Linux timerfd on CLOCK_MONOTONIC, armed with absolute one-shot deadlines.
#[derive(Debug)]
pub struct TimerFd {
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
        Ok(Self { raw })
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

impl Drop for TimerFd {
    fn drop(&mut self) {
        // SAFETY: `raw` is a descriptor this timer owns.
        unsafe { libc::close(self.raw) };
    }
}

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

/// Token of the timer in the epoll set (listeners are 0..).
const TIMER_TOKEN: u64 = u64::MAX;

enum Mode<'a> {
    Blocking {
        epoll: &'a EpollSet,
        listeners: Vec<&'a WakeListener>,
        timer: Option<&'a TimerFd>,
        /// The channels whose senders notify the listeners (empty: not known).
        data: Vec<&'a dyn Pollable>,
        /// The deadline the timer is armed for (None: disarmed, or it has passed).
        armed: Option<u64>,
    },
    Busy {
        pollables: Vec<&'a dyn Pollable>,
    },
    Sleep,
}

/// Waits for wake-ups and/or an absolute deadline: blocking in epoll, busy polling, or
/// sleeping until the deadline.
pub struct Waiter<'a> {
    mode: Mode<'a>,
    deadline_ns: Option<u64>,
}

impl std::fmt::Debug for Waiter<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let mode = match &self.mode {
            Mode::Blocking { .. } => "Blocking",
            Mode::Busy { .. } => "BusyPoll",
            Mode::Sleep => "Sleep",
        };
        f.debug_struct("Waiter")
            .field("mode", &mode)
            .field("deadline_ns", &self.deadline_ns)
            .finish()
    }
}

/// The descriptor of a wake listener's socket.
fn listener_fd(l: &WakeListener) -> i32 {
    // SAFETY: the descriptor is only registered in (and removed from) the epoll set while
    // the listener, which owns it, is borrowed by the waiter.
    unsafe { l.port().file_descriptor().native_handle() }
}

impl<'a> Waiter<'a> {
    /// Blocking waiter: adds `listeners` and (for deadlines) `timer` to `epoll`.
    pub fn blocking(
        epoll: &'a EpollSet,
        listeners: &[&'a WakeListener],
        timer: Option<&'a TimerFd>,
    ) -> Result<Self, IpcError> {
        if listeners.is_empty() && timer.is_none() {
            return Err(IpcError::NothingToWaitOn);
        }
        // Any number of listeners: one wait reports at most MAX_EVENTS of them, but epoll is
        // level-triggered and every wait drains all listeners before it blocks, so none is
        // left behind.
        // Built first, so that a failed add below still removes what was added.
        let mut waiter = Self {
            mode: Mode::Blocking {
                epoll,
                listeners: Vec::with_capacity(listeners.len()),
                timer: None,
                data: Vec::new(),
                armed: None,
            },
            deadline_ns: None,
        };
        if let Mode::Blocking {
            listeners: added,
            timer: added_timer,
            ..
        } = &mut waiter.mode
        {
            for (k, l) in listeners.iter().enumerate() {
                epoll.ctl(libc::EPOLL_CTL_ADD, listener_fd(l), k as u64)?;
                added.push(*l);
            }
            if let Some(t) = timer {
                epoll.ctl(libc::EPOLL_CTL_ADD, t.raw, TIMER_TOKEN)?;
                *added_timer = Some(t);
            }
        }
        Ok(waiter)
    }

    /// Blocking only: `data` are the channels whose senders notify the listeners (every one
    /// of them). The waiter then drains the listeners only before it blocks and looks at the
    /// channels themselves instead of returning for a notification whose samples the caller
    /// has already taken: one `recv` and one `epoll_wait` per wake-up instead of four or five
    /// system calls.
    pub fn watching(mut self, channels: &[&'a dyn Pollable]) -> Self {
        if let Mode::Blocking { data, .. } = &mut self.mode {
            *data = channels.to_vec();
        }
        self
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

    /// A waiter that only sleeps until its deadline (`clock_nanosleep` on an absolute
    /// CLOCK_MONOTONIC time, one system call per wait), for a loop paced by its clock alone
    /// that polls its channels at every tick. Sets this thread's timer slack to 1 ns: the
    /// default 50 us of a normal thread would make every tick up to 50 us late.
    pub fn sleeping() -> Self {
        // SAFETY: prctl with integer arguments, on this thread only.
        unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong) };
        Self {
            mode: Mode::Sleep,
            deadline_ns: None,
        }
    }

    /// Sets the absolute CLOCK_MONOTONIC deadline (ns) of the following waits (the timer is
    /// armed again only when the deadline changed).
    pub fn set_deadline(&mut self, deadline_ns: u64) -> Result<(), IpcError> {
        if let Mode::Blocking { timer, armed, .. } = &mut self.mode {
            match timer {
                Some(t) if *armed != Some(deadline_ns) => {
                    t.arm_at(deadline_ns)?;
                    *armed = Some(deadline_ns);
                }
                Some(_) => {}
                None => return Err(IpcError::NothingToWaitOn),
            }
        }
        self.deadline_ns = Some(deadline_ns);
        Ok(())
    }

    /// Removes the deadline.
    pub fn clear_deadline(&mut self) -> Result<(), IpcError> {
        if let Mode::Blocking {
            timer: Some(t),
            armed,
            ..
        } = &mut self.mode
        {
            t.disarm()?;
            t.consume()?;
            *armed = None;
        }
        self.deadline_ns = None;
        Ok(())
    }

    /// The current deadline, if any.
    pub fn deadline(&self) -> Option<u64> {
        self.deadline_ns
    }

    /// Waits until a wake-up, the deadline or a termination signal (the caller then receives
    /// until `None`).
    pub fn wait(&mut self) -> Result<Wake, IpcError> {
        match &mut self.mode {
            Mode::Blocking {
                epoll,
                listeners,
                timer,
                data,
                armed,
            } => {
                let ports = Ports {
                    epoll,
                    listeners,
                    timer: *timer,
                    data,
                };
                wait_blocking(&ports, armed, &mut self.deadline_ns)
            }
            Mode::Busy { pollables } => wait_busy(pollables, &mut self.deadline_ns),
            Mode::Sleep => wait_sleeping(&mut self.deadline_ns),
        }
    }
}

impl Drop for Waiter<'_> {
    fn drop(&mut self) {
        // The set outlives the waiter: take its descriptors out again (errors are moot).
        if let Mode::Blocking {
            epoll,
            listeners,
            timer,
            ..
        } = &self.mode
        {
            for l in listeners {
                let _ = epoll.ctl(libc::EPOLL_CTL_DEL, listener_fd(l), 0);
            }
            if let Some(t) = timer {
                let _ = epoll.ctl(libc::EPOLL_CTL_DEL, t.raw, 0);
            }
        }
    }
}

/// What a blocking wait waits on.
struct Ports<'p, 'a> {
    epoll: &'p EpollSet,
    listeners: &'p [&'a WakeListener],
    timer: Option<&'a TimerFd>,
    data: &'p [&'a dyn Pollable],
}

/// The blocking wait: drain, then block in the epoll set until a listener, the timer or a
/// signal fires.
#[inline]
fn wait_blocking(
    p: &Ports,
    armed: &mut Option<u64>,
    deadline_ns: &mut Option<u64>,
) -> Result<Wake, IpcError> {
    let mut wake = Wake::default();
    // iceoryx2 0.10's event can lose a wake-up: a drain that races a notifier leaves the
    // listener "notified" with an empty socket, and later notifiers then skip the socket
    // write, so epoll never fires again. Draining before every block resets that state; the
    // notifier whose write the drain swallowed had published first, so its samples are
    // there to see. With the channels known, they decide whether there is work (a drained
    // notification may be one whose samples the caller took already); otherwise any
    // drained notification means work.
    let mut pending = 0;
    for l in p.listeners {
        pending += l.drain()?;
    }
    let work = if p.data.is_empty() {
        pending > 0
    } else {
        p.data.iter().any(|d| d.has_pending())
    };
    let passed = |d: &Option<u64>| d.is_some_and(|d| monotonic_ns() >= d);
    if work || passed(deadline_ns) {
        wake.notified = work;
        if passed(deadline_ns) {
            wake.deadline_reached = true;
            *deadline_ns = None;
            // Fired or about to: the next deadline arms it again (which clears its count).
            *armed = None;
        }
        return Ok(wake);
    }
    if SignalHandler::termination_requested() {
        wake.terminate = true;
        return Ok(wake);
    }
    // With a deadline the timer ends the wait; without one, a second bounds it (the caller
    // sees a wake-up with nothing to do and waits again).
    let timeout_ms = if deadline_ns.is_some() && p.timer.is_some() {
        -1
    } else {
        1000
    };
    let mut ready = [0u64; MAX_EVENTS];
    let n = p.epoll.wait(&mut ready, timeout_ms)?;
    WAKEUPS.fetch_add(1, Ordering::Relaxed);
    let mut timer_fired = false;
    for &token in &ready[..n] {
        if token == TIMER_TOKEN {
            timer_fired = true;
        } else if let Some(l) = p.listeners.get(token as usize) {
            // With the channels known, the next wait drains (one drain per wake-up).
            if p.data.is_empty() {
                l.drain()?;
            }
            wake.notified = true;
        }
    }
    if timer_fired {
        // Only a read clears a fired timerfd (a stale expiry would end the next wait).
        if let Some(t) = p.timer {
            t.consume()?;
        }
        if deadline_ns.is_none() {
            *armed = None;
        }
    }
    // The clock decides: an expiry counted for an earlier deadline ends nothing.
    if passed(deadline_ns) {
        wake.deadline_reached = true;
        *deadline_ns = None;
        *armed = None;
    }
    // Only SIGINT/SIGTERM end a process. An interrupt (EINTR: SIGCONT after a stop, a
    // debugger or strace attaching, SIGCHLD) is a wake-up with nothing to do: the caller
    // waits again, and a pending termination request is reported by that next wait.
    wake.terminate = SignalHandler::termination_requested();
    Ok(wake)
}

/// The sleeping wait: `clock_nanosleep` until the deadline (restarted after a signal's
/// handler, so a termination request is seen at the deadline, at most one tick later).
#[inline]
fn wait_sleeping(deadline_ns: &mut Option<u64>) -> Result<Wake, IpcError> {
    let Some(d) = *deadline_ns else {
        return Err(IpcError::NothingToWaitOn);
    };
    let mut wake = Wake::default();
    if SignalHandler::termination_requested() {
        wake.terminate = true;
        return Ok(wake);
    }
    if monotonic_ns() < d {
        let at = libc::timespec {
            tv_sec: (d / 1_000_000_000) as libc::time_t,
            tv_nsec: (d % 1_000_000_000) as libc::c_long,
        };
        // SAFETY: `at` is a valid timespec; no remainder is asked for (absolute time).
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &at,
                std::ptr::null_mut(),
            )
        };
        // It returns the error number itself; EINTR is a wake-up with nothing to do.
        if rc != 0 && rc != libc::EINTR {
            return Err(IpcError::Sys {
                call: "clock_nanosleep",
                source: std::io::Error::from_raw_os_error(rc),
            });
        }
        WAKEUPS.fetch_add(1, Ordering::Relaxed);
    }
    if monotonic_ns() >= d {
        wake.deadline_reached = true;
        *deadline_ns = None;
    }
    wake.terminate = SignalHandler::termination_requested();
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
    WAKEUPS.fetch_add(1, Ordering::Relaxed);
    Ok(wake)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ipc::{CleanupGuard, RunNode, RunPrefix, ServiceNames, WakeTarget};

    type R = Result<(), Box<dyn std::error::Error>>;

    #[test]
    fn more_listeners_than_one_wait_reports() -> R {
        let prefix = RunPrefix::unique();
        let _guard = CleanupGuard::new(prefix.clone());
        let n = 3 * MAX_EVENTS as u32;
        let node = RunNode::new(ServiceNames::new(prefix, n), "many")?;
        let listeners = (1..=n)
            .map(|i| node.wake_listener(WakeTarget::Vehicle(i)))
            .collect::<Result<Vec<_>, _>>()?;
        let notifiers = (1..=n)
            .map(|i| node.wake_notifier(WakeTarget::Vehicle(i)))
            .collect::<Result<Vec<_>, _>>()?;
        let borrowed: Vec<&WakeListener> = listeners.iter().collect();
        let ws = new_waitset()?;
        let timer = TimerFd::new()?;
        let mut w = Waiter::blocking(&ws, &borrowed, Some(&timer))?;
        // The last listener alone wakes the waiter.
        w.set_deadline(monotonic_ns() + 5_000_000_000)?;
        notifiers[n as usize - 1].notify()?;
        assert!(w.wait()?.notified);
        // All at once: after the wake-up nothing is left pending, so the next wait sleeps
        // until its deadline.
        for t in &notifiers {
            t.notify()?;
        }
        w.set_deadline(monotonic_ns() + 5_000_000_000)?;
        assert!(w.wait()?.notified);
        let deadline = monotonic_ns() + 2_000_000;
        w.set_deadline(deadline)?;
        let wake = w.wait()?;
        assert!(wake.deadline_reached && !wake.notified, "{wake:?}");
        assert!(listeners.iter().all(|l| l.drain().is_ok_and(|d| d == 0)));
        Ok(())
    }
}
