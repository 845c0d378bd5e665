//! Two-process V2V ping-pong over the emulator's own ports (the `emulator` variant of
//! `platoon bench ipc`, and the multi-process test of the ipc layer).
//!
//! The parent plays vehicle 1 (publishes on `v2v_up/1`, notifies `wake/gate`), the child plays
//! the gate (answers on `v2v_down/1`, notifies `wake/vehicle/1`). The child is the same
//! executable, started with [`CHILD_ENV`] set to the run prefix.

use super::BenchError;
use crate::ipc::{
    monotonic_ns, new_waitset, own_cpu_ns, process_cpu_ns, CleanupGuard, IpcError, Pollable,
    Receiver, RunNode, RunPrefix, Sender, ServiceNames, TimerFd, V2vPacket, WaitMode, Waiter,
    WakeListener, WakeNotifier, WakeTarget,
};
use std::path::Path;
use std::process::{Child, Command as Process, Stdio};
use std::time::{Duration, Instant};

/// Environment variable that turns the process into the ping-pong child (value: run prefix).
pub const CHILD_ENV: &str = "PE_IPC_PINGPONG_CHILD";
/// Environment variable with the child's wait mode (`busy` or `blocking`).
pub const MODE_ENV: &str = "PE_IPC_PINGPONG_MODE";

const STOP_STEP: u64 = u64::MAX;
const WARMUP: usize = 100;
const HANDSHAKE: Duration = Duration::from_secs(10);
const REPLY_TIMEOUT_NS: u64 = 2_000_000_000;
const IDLE_TIMEOUT_NS: u64 = 10_000_000_000;

/// Round-trip statistics in microseconds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PingPongStats {
    /// Measured round trips (after warm-up).
    pub iterations: usize,
    /// Median round trip.
    pub p50_us: f64,
    /// 99th percentile round trip.
    pub p99_us: f64,
    /// Largest round trip.
    pub max_us: f64,
}

fn mode_name(mode: WaitMode) -> &'static str {
    match mode {
        WaitMode::Blocking => "blocking",
        WaitMode::BusyPoll => "busy",
    }
}

/// If [`CHILD_ENV`] is set, runs the child side and returns its result; otherwise `None`.
pub fn child_from_env() -> Option<Result<(), BenchError>> {
    let prefix = std::env::var(CHILD_ENV).ok()?;
    let mode = match std::env::var(MODE_ENV).as_deref() {
        Ok("busy") => WaitMode::BusyPoll,
        _ => WaitMode::Blocking,
    };
    Some(
        RunPrefix::new(&prefix)
            .map_err(BenchError::from)
            .and_then(|p| run_child(&p, mode)),
    )
}

fn run_child(prefix: &RunPrefix, mode: WaitMode) -> Result<(), BenchError> {
    let node = RunNode::new(ServiceNames::new(prefix.clone(), 1), "pingpong_gate")?;
    let up = node.v2v_up_receiver(1)?;
    let wake = node.wake_listener(WakeTarget::Gate)?;
    let down = node.v2v_down_sender(1)?;
    let notify = node.wake_notifier(WakeTarget::Vehicle(1))?;
    down.wait_for_subscribers(1, HANDSHAKE)?;
    notify.wait_for_listeners(1, HANDSHAKE)?;
    up.wait_for_publishers(1, HANDSHAKE)?;

    let waitset = new_waitset()?;
    let timer = TimerFd::new()?;
    let mut waiter = match mode {
        WaitMode::Blocking => {
            Waiter::blocking(&waitset, &[&wake], Some(&timer))?.watching(&[&up as &dyn Pollable])
        }
        WaitMode::BusyPoll => Waiter::busy(&[&up as &dyn Pollable]),
    };
    let mut limit = StickyDeadline::new(IDLE_TIMEOUT_NS);
    loop {
        waiter.set_deadline(limit.next())?;
        let w = waiter.wait()?;
        if w.terminate {
            return Err(BenchError::PingPong("child: terminated".into()));
        }
        let mut stop = false;
        let mut failure = None;
        up.drain(|p| {
            if p.step == STOP_STEP {
                stop = true;
            } else if let Err(e) = down.send(p) {
                failure = Some(e);
            }
        })?;
        if let Some(e) = failure {
            return Err(e.into());
        }
        if mode.notifies() {
            notify.notify()?;
        }
        if stop {
            return Ok(());
        }
        if w.deadline_reached {
            return Err(BenchError::PingPong(
                "child: parent silent for at least 5 s".into(),
            ));
        }
    }
}

/// A timeout renewed only when half of it is left, so that waits, like the emulator's
/// (bounded by the next heartbeat), rarely arm their timer again: at least half the timeout
/// passes before it expires.
struct StickyDeadline {
    timeout_ns: u64,
    at: u64,
}

impl StickyDeadline {
    fn new(timeout_ns: u64) -> Self {
        Self { timeout_ns, at: 0 }
    }

    /// The deadline of the next wait.
    fn next(&mut self) -> u64 {
        let now = monotonic_ns();
        if self.at < now + self.timeout_ns / 2 {
            self.at = now + self.timeout_ns;
        }
        self.at
    }
}

fn kill_child(child: &mut Child) {
    let _ = child.kill();
    let _ = child.wait();
}

fn child_exited(child: &mut Child) -> Result<(), BenchError> {
    match child.try_wait() {
        Ok(Some(status)) => Err(BenchError::PingPong(format!(
            "child exited early: {status}"
        ))),
        Ok(None) => Ok(()),
        Err(e) => Err(BenchError::io("waitpid(child)", e)),
    }
}

/// What [`run_parent_with`] measures.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PingPongOptions {
    /// Measured round trips.
    pub iterations: usize,
    /// Unmeasured round trips before (caches, page faults, scheduler settle).
    pub warmup: usize,
    /// Wait strategy of both sides.
    pub mode: WaitMode,
}

/// Raw result of [`run_parent_with`]: every measured round trip plus both sides' CPU time.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PingPongRun {
    /// Round-trip times in ns, in measurement order.
    pub rtts_ns: Vec<u64>,
    /// CPU time of this process during the measured round trips, ns.
    pub own_cpu_ns: u64,
    /// CPU time of the child during the measured round trips, ns (`None` if unreadable).
    pub peer_cpu_ns: Option<u64>,
}

/// Spawns `exe child_args…` as the child and measures `iterations` V2V round trips.
pub fn run_parent(
    exe: &Path,
    child_args: &[&str],
    iterations: usize,
    mode: WaitMode,
) -> Result<PingPongStats, BenchError> {
    let opts = PingPongOptions {
        iterations,
        warmup: WARMUP,
        mode,
    };
    let mut rtts = run_parent_with(exe, child_args, &opts)?.rtts_ns;
    rtts.sort_unstable();
    let pct = |q: f64| -> f64 {
        if rtts.is_empty() {
            return 0.0;
        }
        let idx = ((rtts.len() - 1) as f64 * q).round() as usize;
        rtts[idx.min(rtts.len() - 1)] as f64 / 1000.0
    };
    Ok(PingPongStats {
        iterations: rtts.len(),
        p50_us: pct(0.5),
        p99_us: pct(0.99),
        max_us: pct(1.0),
    })
}

/// Like [`run_parent`], with a chosen warm-up, returning every sample and the CPU time of
/// both processes (the `emulator` variant of `platoon bench ipc`).
pub fn run_parent_with(
    exe: &Path,
    child_args: &[&str],
    opts: &PingPongOptions,
) -> Result<PingPongRun, BenchError> {
    let mode = opts.mode;
    let prefix = RunPrefix::unique();
    let _guard = CleanupGuard::new(prefix.clone());
    let node = RunNode::new(ServiceNames::new(prefix.clone(), 1), "pingpong_vehicle")?;
    let down = node.v2v_down_receiver(1)?;
    let wake = node.wake_listener(WakeTarget::Vehicle(1))?;
    let up = node.v2v_up_sender(1)?;
    let notify = node.wake_notifier(WakeTarget::Gate)?;

    let mut child = Process::new(exe)
        .args(child_args)
        .env(CHILD_ENV, prefix.as_str())
        .env(MODE_ENV, mode_name(mode))
        .stdin(Stdio::null())
        .spawn()
        .map_err(|e| BenchError::io(exe.display().to_string(), e))?;
    let result = parent_loop(&mut child, &down, &wake, &up, &notify, opts);
    match result {
        Ok(stats) => {
            let deadline = Instant::now() + HANDSHAKE;
            loop {
                match child.try_wait() {
                    Ok(Some(status)) if status.success() => return Ok(stats),
                    Ok(Some(status)) => {
                        return Err(BenchError::PingPong(format!("child failed: {status}")));
                    }
                    Ok(None) if Instant::now() < deadline => {
                        std::thread::sleep(Duration::from_millis(5))
                    }
                    _ => {
                        kill_child(&mut child);
                        return Err(BenchError::PingPong("child did not exit".into()));
                    }
                }
            }
        }
        Err(e) => {
            kill_child(&mut child);
            Err(e)
        }
    }
}

/// The handshake: every port of the child attached, watching for an early child death.
fn await_child_ports(
    child: &mut Child,
    down: &Receiver<V2vPacket>,
    wake: &WakeListener,
    up: &Sender<V2vPacket>,
    notify: &WakeNotifier,
) -> Result<(), BenchError> {
    let start = Instant::now();
    loop {
        let ready = up.subscribers() >= 1
            && notify.listeners() >= 1
            && down.publishers() >= 1
            && wake.notifiers() >= 1;
        if ready {
            break;
        }
        child_exited(child)?;
        if start.elapsed() > HANDSHAKE {
            return Err(BenchError::from(IpcError::HandshakeTimeout {
                what: "ping-pong child ports".into(),
                expected: 4,
                got: 0,
            }));
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    Ok(())
}

/// The parent side: handshake, waiter, the measured round trips, then the stop packet.
fn parent_loop(
    child: &mut Child,
    down: &Receiver<V2vPacket>,
    wake: &WakeListener,
    up: &Sender<V2vPacket>,
    notify: &WakeNotifier,
    opts: &PingPongOptions,
) -> Result<PingPongRun, BenchError> {
    await_child_ports(child, down, wake, up, notify)?;
    let waitset = new_waitset()?;
    let timer = TimerFd::new()?;
    let mut waiter = match opts.mode {
        WaitMode::Blocking => {
            Waiter::blocking(&waitset, &[wake], Some(&timer))?.watching(&[down as &dyn Pollable])
        }
        WaitMode::BusyPoll => Waiter::busy(&[down as &dyn Pollable]),
    };
    let run = timed_round_trips(child, down, up, notify, &mut waiter, opts)?;
    up.send(V2vPacket {
        sender: 1,
        step: STOP_STEP,
        ..V2vPacket::default()
    })?;
    if opts.mode.notifies() {
        notify.notify()?;
    }
    Ok(run)
}

/// The measured loop: `warmup` unrecorded round trips, then `iterations` recorded ones, with
/// both sides' CPU clocks read around the recorded part only.
fn timed_round_trips(
    child: &mut Child,
    down: &Receiver<V2vPacket>,
    up: &Sender<V2vPacket>,
    notify: &WakeNotifier,
    waiter: &mut Waiter<'_>,
    opts: &PingPongOptions,
) -> Result<PingPongRun, BenchError> {
    let (mode, iterations, warmup) = (opts.mode, opts.iterations, opts.warmup);
    let mut rtts = Vec::with_capacity(iterations);
    let mut limit = StickyDeadline::new(REPLY_TIMEOUT_NS);
    let peer = child.id();
    let mut cpu0 = (own_cpu_ns(), process_cpu_ns(peer));
    for k in 0..(warmup + iterations) as u64 {
        if k as usize == warmup {
            cpu0 = (own_cpu_ns(), process_cpu_ns(peer));
        }
        let t0 = monotonic_ns();
        up.send(V2vPacket {
            sender: 1,
            step: k,
            state: [k as f64, 1.0, 2.0],
            u: -1.0,
            sent_ns: t0,
            ..V2vPacket::default()
        })?;
        if mode.notifies() {
            notify.notify()?;
        }
        waiter.set_deadline(limit.next())?;
        let mut got = false;
        while !got {
            let w = waiter.wait()?;
            if w.terminate {
                return Err(BenchError::PingPong("parent: terminated".into()));
            }
            down.drain(|p| got |= p.step == k && p.sent_ns == t0)?;
            if !got && w.deadline_reached {
                child_exited(child)?;
                return Err(BenchError::PingPong(format!(
                    "no reply to step {k} for at least 1 s"
                )));
            }
        }
        let t1 = monotonic_ns();
        if k as usize >= warmup {
            rtts.push(t1.saturating_sub(t0));
        }
    }
    let cpu1 = (own_cpu_ns(), process_cpu_ns(peer));
    Ok(PingPongRun {
        rtts_ns: rtts,
        own_cpu_ns: cpu1.0.saturating_sub(cpu0.0),
        peer_cpu_ns: cpu1.1.zip(cpu0.1).map(|(b, a)| b.saturating_sub(a)),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn test_name(f: &str) -> String {
        // libtest names omit the crate: "<crate>::bench::pingpong::tests" -> "bench::…::<f>"
        let module = module_path!();
        let module = module.split_once("::").map_or(module, |(_, rest)| rest);
        format!("{module}::{f}")
    }

    #[test]
    fn multiprocess_pingpong() -> Result<(), BenchError> {
        if let Some(child) = child_from_env() {
            return child;
        }
        let exe = std::env::current_exe().map_err(|e| BenchError::io("current_exe", e))?;
        let name = test_name("multiprocess_pingpong");
        let args = [name.as_str(), "--exact", "--nocapture", "--test-threads=1"];
        let s: PingPongStats = run_parent(&exe, &args, 1000, WaitMode::Blocking)?;
        println!(
            "ping-pong (blocking, {} round trips): p50 {:.1} us, p99 {:.1} us, max {:.1} us",
            s.iterations, s.p50_us, s.p99_us, s.max_us
        );
        assert_eq!(s.iterations, 1000);
        assert!(s.p50_us > 0.0 && s.p50_us <= s.p99_us && s.p99_us <= s.max_us);
        Ok(())
    }
}
