//! The machine's floor for the 1 kHz emulator's wake-up pattern, measured beside the
//! emulator by `bench loop`: the same number of processes with nothing to do.
//!
//! A "plant" sleeps until each 1 ms tick and sends one Unix datagram to each of N "vehicles"
//! (the system call an iceoryx2 event notification makes underneath); a "gate" sleeps on its
//! own ticks half a period later, as the emulator's gate does. The vehicles block in `recv`
//! and record how late they woke; no shared memory, no control step. What this costs (the CPU
//! of every process) is a lower bound on what the emulator can cost with blocking waits on
//! the same machine, and the vehicles' wake-up latency a lower bound on their share of the
//! control loop. The roles run as `platoon bench floor-role ...` (hidden), placed as the
//! emulator's processes are (`--pin`, `--fifo`), on abstract socket names (no files).

use super::BenchError;
use crate::emulator::report::LatencyRecorder;
use crate::ipc::monotonic_ns;
use std::os::linux::net::SocketAddrExt;
use std::os::unix::net::{SocketAddr, UnixDatagram};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

/// One control period (ns).
const PERIOD_NS: u64 = 1_000_000;
/// Time the roles get to start and bind before the first tick.
const LEAD_NS: u64 = 300_000_000;
/// A receiver gives up after this long without a datagram (the plant died).
const SILENCE: Duration = Duration::from_secs(2);

/// What one floor run measured.
#[derive(Debug, Default)]
pub struct Floor {
    /// CPU time of every role process together (µs).
    pub cpu_us: u64,
    /// The vehicles' wake-up latency (plant's send -> awake), all vehicles merged.
    pub vehicle_wakeup: LatencyRecorder,
    /// Periods run.
    pub periods: u64,
    /// Refusals of pinning or SCHED_FIFO, as the roles reported them.
    pub notes: Vec<String>,
}

impl Floor {
    /// CPU of every role process, in % of one core over the ticking time.
    pub fn cpu_percent(&self) -> f64 {
        let ticking_s = self.periods as f64 * PERIOD_NS as f64 / 1e9;
        100.0 * self.cpu_us as f64 / 1e6 / ticking_s.max(1e-9)
    }
}

/// The socket name of a role in the run `tag`.
fn address(tag: &str, role: &str) -> Result<SocketAddr, BenchError> {
    SocketAddr::from_abstract_name(format!("platoon-floor-{tag}-{role}").as_bytes())
        .map_err(|e| BenchError::io("floor socket address", e))
}

/// Runs the floor: `followers` vehicles, `periods` ticks, placed as `pin` / `fifo` say
/// (pinned like the emulator's `--pin`: plant 0, gate 1, vehicle i on i + 1, modulo the CPUs).
pub fn measure(
    exe: &Path,
    followers: usize,
    periods: u64,
    pin: bool,
    fifo: Option<i32>,
) -> Result<Floor, BenchError> {
    let tag = format!("{}-{:x}", std::process::id(), monotonic_ns());
    let start = monotonic_ns() + LEAD_NS;
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    let before = children_cpu_us();
    let mut roles: Vec<(String, usize)> = (1..=followers)
        .map(|i| (format!("vehicle{i}"), i + 1))
        .collect();
    roles.push(("gate".into(), 1));
    roles.push(("plant".into(), 0));
    let mut children: Vec<(String, Child)> = Vec::new();
    for (role, cpu) in &roles {
        let mut c = Command::new(exe);
        c.args(["bench", "floor-role", role, &tag])
            .args(["--start", &start.to_string()])
            .args(["--periods", &periods.to_string()])
            .args(["--followers", &followers.to_string()]);
        if pin {
            c.args(["--pin", &(cpu % cpus).to_string()]);
        }
        if let Some(p) = fifo {
            c.args(["--fifo", &p.to_string()]);
        }
        let child = c
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| BenchError::io("starting a floor role", e))?;
        children.push((role.clone(), child));
    }
    // Bounded: the ticks, the lead, and the receivers' silence timeout, with room.
    let give_up = start + periods * PERIOD_NS + 3 * SILENCE.as_nanos() as u64;
    let mut floor = Floor {
        periods,
        ..Floor::default()
    };
    let mut failure = None;
    for (role, mut child) in children {
        let status = loop {
            match child.try_wait() {
                Ok(Some(s)) => break Some(s),
                Ok(None) if monotonic_ns() < give_up => {
                    std::thread::sleep(Duration::from_millis(5))
                }
                _ => {
                    let _ = child.kill();
                    let _ = child.wait();
                    break None;
                }
            }
        };
        let out = child
            .wait_with_output()
            .map_err(|e| BenchError::io("reading a floor role", e))?;
        let stdout = String::from_utf8_lossy(&out.stdout);
        for line in stdout.lines() {
            if let Some(hex) = line.strip_prefix("wakeup ") {
                if let Some(rec) = LatencyRecorder::from_hex(hex.trim()) {
                    floor.vehicle_wakeup.merge(&rec);
                }
            } else if let Some(note) = line.strip_prefix("note ") {
                if !floor.notes.iter().any(|n| n == note) {
                    floor.notes.push(note.to_string());
                }
            }
        }
        if !status.is_some_and(|s| s.success()) && failure.is_none() {
            failure = Some(format!(
                "floor role {role} failed ({}): {}",
                status.map_or("timed out".to_string(), |s| s.to_string()),
                String::from_utf8_lossy(&out.stderr).trim()
            ));
        }
    }
    floor.cpu_us = children_cpu_us().saturating_sub(before);
    match failure {
        Some(f) => Err(BenchError::Peer(f)),
        None => Ok(floor),
    }
}

/// CPU time (user + system, µs) of every child process waited for so far.
fn children_cpu_us() -> u64 {
    // SAFETY: getrusage fills the zeroed struct.
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    if unsafe { libc::getrusage(libc::RUSAGE_CHILDREN, &mut ru) } != 0 {
        return 0;
    }
    let us = |tv: libc::timeval| tv.tv_sec as u64 * 1_000_000 + tv.tv_usec as u64;
    us(ru.ru_utime) + us(ru.ru_stime)
}

/// The arguments of one role (`floor-role ROLE TAG --start NS --periods N --followers N
/// [--pin CPU] [--fifo PRIO]`).
#[derive(Debug)]
struct RoleArgs {
    role: String,
    tag: String,
    start: u64,
    periods: u64,
    followers: usize,
    pin: Option<usize>,
    fifo: Option<i32>,
}

fn parse_role(args: &[String]) -> Result<RoleArgs, BenchError> {
    let usage = |m: String| BenchError::Usage(format!("bench floor-role: {m}"));
    let (role, tag) = match args {
        [r, t, ..] => (r.clone(), t.clone()),
        _ => return Err(usage("expected ROLE TAG".into())),
    };
    let mut a = RoleArgs {
        role,
        tag,
        start: 0,
        periods: 0,
        followers: 0,
        pin: None,
        fifo: None,
    };
    let mut it = args[2..].iter();
    while let Some(key) = it.next() {
        let value = it
            .next()
            .ok_or_else(|| usage(format!("{key} needs a value")))?;
        let bad = |_| usage(format!("{key} {value}: not a number"));
        match key.as_str() {
            "--start" => a.start = value.parse().map_err(bad)?,
            "--periods" => a.periods = value.parse().map_err(bad)?,
            "--followers" => a.followers = value.parse().map_err(bad)?,
            "--pin" => a.pin = Some(value.parse().map_err(bad)?),
            "--fifo" => a.fifo = Some(value.parse().map_err(bad)?),
            other => return Err(usage(format!("unknown option {other}"))),
        }
    }
    Ok(a)
}

/// One role of the floor (the hidden `bench floor-role`): prints `note ...` lines for refused
/// placements and, for a vehicle, `wakeup <hex histogram>`.
pub fn role_main(args: &[String]) -> Result<(), BenchError> {
    let a = parse_role(args)?;
    crate::emulator::die_with_parent();
    for n in crate::emulator::apply_realtime(a.pin, a.fifo) {
        println!("note {n}");
    }
    match a.role.as_str() {
        "plant" => plant(&a),
        "gate" => gate(&a),
        _ => vehicle(&a),
    }
}

fn sleep_until(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    // SAFETY: an absolute sleep on the monotonic clock; an interrupted one returns early and
    // the caller's loop goes on (a tick late is what the floor measures).
    unsafe {
        libc::clock_nanosleep(
            libc::CLOCK_MONOTONIC,
            libc::TIMER_ABSTIME,
            &ts,
            std::ptr::null_mut(),
        )
    };
}

fn plant(a: &RoleArgs) -> Result<(), BenchError> {
    let socket = UnixDatagram::unbound().map_err(|e| BenchError::io("floor plant socket", e))?;
    // Never blocks on a full receiver (as iceoryx2's notifier): that datagram is dropped.
    socket
        .set_nonblocking(true)
        .map_err(|e| BenchError::io("floor plant socket", e))?;
    let targets = (1..=a.followers)
        .map(|i| address(&a.tag, &format!("vehicle{i}")))
        .collect::<Result<Vec<_>, _>>()?;
    for k in 0..a.periods {
        sleep_until(a.start + k * PERIOD_NS);
        for t in &targets {
            // A vehicle not yet bound misses this tick; the floor counts what arrives.
            let _ = socket.send_to_addr(&monotonic_ns().to_le_bytes(), t);
        }
    }
    for t in &targets {
        let _ = socket.send_to_addr(&[], t);
    }
    Ok(())
}

fn gate(a: &RoleArgs) -> Result<(), BenchError> {
    for k in 0..a.periods {
        sleep_until(a.start + k * PERIOD_NS + PERIOD_NS / 2);
    }
    Ok(())
}

fn vehicle(a: &RoleArgs) -> Result<(), BenchError> {
    let io = |what: &'static str| move |e| BenchError::io(what, e);
    let socket = UnixDatagram::bind_addr(&address(&a.tag, &a.role)?).map_err(io("floor bind"))?;
    socket
        .set_read_timeout(Some(SILENCE))
        .map_err(io("floor socket timeout"))?;
    let mut wakeup = LatencyRecorder::new();
    let mut buf = [0u8; 8];
    // An empty datagram (the end) or the silence timeout ends the loop.
    while let Ok(8) = socket.recv(&mut buf) {
        wakeup.record_ns(monotonic_ns().saturating_sub(u64::from_le_bytes(buf)));
    }
    println!("wakeup {}", wakeup.to_hex());
    Ok(())
}
