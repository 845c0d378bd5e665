//! The machine's floor for the 1 kHz emulator's wake-up pattern, without the emulator.
//!
//! Eight processes, as in `platoon bench loop` with six followers: a "plant" sleeping until
//! each 1 ms tick, then waking six "vehicles" with one Unix datagram each (the system call an
//! iceoryx2 event notification makes underneath), and a "gate" sleeping until its own ticks
//! half a period later (as the emulator's gate does). The vehicles block in `recv` and do
//! nothing else: no shared memory, no control step, no histogram. The CPU this costs
//! (all processes, from `getrusage`) is a lower bound on what the emulator can cost here with
//! blocking waits, and the vehicles' wake-up latency (plant's send -> vehicle awake) a lower
//! bound on its control-loop latency.
//!
//! `cargo run --release --example wake_floor -- [SECONDS] [--one-cpu | --fifo]` (default
//! 30 s; `--one-cpu` pins every process to CPU 0; `--fifo` pins as `--pin` does and adds
//! SCHED_FIFO 50, as `--fifo 50 --pin`). It prints CPU and latency and exits 0; sockets
//! live in a private folder under /tmp, removed at the end.

use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

const VEHICLES: usize = 6;
const PERIOD_NS: u64 = 1_000_000;

fn now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: valid pointer to a timespec on the stack.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

fn sleep_until(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    // SAFETY: absolute sleep on the monotonic clock; an interrupted sleep just returns early.
    unsafe {
        libc::clock_nanosleep(
            libc::CLOCK_MONOTONIC,
            libc::TIMER_ABSTIME,
            &ts,
            std::ptr::null_mut(),
        )
    };
}

fn pin_to_cpu(cpu: usize) {
    // SAFETY: a zeroed cpu_set_t with one bit set, for the calling process.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set);
    }
}

/// SCHED_FIFO at `priority` (a refusal, without the capability, leaves the default policy).
fn fifo(priority: i32) {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: plain system call on the calling process.
    unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
}

/// Placement of a role: `--one-cpu` puts all on CPU 0; `--fifo` pins as the emulator's
/// `--pin` does (plant 0, gate 1, vehicles round-robin) and adds SCHED_FIFO 50.
fn place(role: &str, args: &[String]) {
    if args.iter().any(|a| a == "--one-cpu") {
        pin_to_cpu(0);
    } else if args.iter().any(|a| a == "--fifo") {
        let cpu = match role {
            "plant" => 0,
            "gate" => 1,
            v => {
                v.trim_start_matches("vehicle")
                    .parse::<usize>()
                    .unwrap_or(0)
                    % 2
            }
        };
        pin_to_cpu(cpu);
        fifo(50);
    }
}

fn cpu_seconds(who: libc::c_int) -> f64 {
    // SAFETY: getrusage fills the struct.
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(who, &mut ru) };
    let t = |tv: libc::timeval| tv.tv_sec as f64 + tv.tv_usec as f64 * 1e-6;
    t(ru.ru_utime) + t(ru.ru_stime)
}

/// A receiver: wakes on each datagram, records plant-send -> awake, stops on an empty one.
fn receiver(dir: &Path, name: &str) -> std::io::Result<()> {
    let path = dir.join(name);
    let socket = UnixDatagram::bind(&path)?;
    // Bounded wait: a plant that died must not leave receivers behind.
    socket.set_read_timeout(Some(Duration::from_secs(2)))?;
    let mut latencies: Vec<u64> = Vec::with_capacity(1 << 20);
    let mut buf = [0u8; 8];
    // An empty datagram (the end) or a timeout stops the loop.
    while let Ok(8) = socket.recv(&mut buf) {
        let sent = u64::from_le_bytes(buf);
        if latencies.len() < latencies.capacity() {
            latencies.push(now_ns().saturating_sub(sent));
        }
    }
    report(name, latencies);
    Ok(())
}

/// Prints the count and quantiles of one process's wake-up latencies.
fn report(name: &str, mut latencies: Vec<u64>) {
    latencies.sort_unstable();
    let over_period = latencies.iter().filter(|&&l| l > PERIOD_NS).count();
    let q = |p: f64| {
        latencies
            .get(((latencies.len() as f64 * p) as usize).min(latencies.len().saturating_sub(1)))
            .copied()
            .unwrap_or(0) as f64
            / 1e3
    };
    println!(
        "{name}: {} wake-ups, latency p50 {:.1} us p99 {:.1} us p99.9 {:.1} us, later than a period {over_period} ({:.3} %)",
        latencies.len(),
        q(0.5),
        q(0.99),
        q(0.999),
        100.0 * over_period as f64 / latencies.len().max(1) as f64
    );
}

/// The gate: wakes on its own ticks, records its lateness, stops after `ticks`.
fn gate(dir: &Path) -> std::io::Result<()> {
    let start_file = dir.join("start");
    let mut start = None;
    for _ in 0..5000 {
        if let Some(t) = std::fs::read_to_string(&start_file)
            .ok()
            .and_then(|s| s.trim().parse::<u64>().ok())
        {
            start = Some(t);
            break;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    let Some(start) = start else {
        return Err(std::io::Error::other(
            "the plant never wrote its start time",
        ));
    };
    let seconds: u64 = std::fs::read_to_string(dir.join("seconds"))
        .ok()
        .and_then(|s| s.trim().parse().ok())
        .unwrap_or(30);
    let mut latencies = Vec::with_capacity(seconds as usize * 1000);
    for k in 0..seconds * 1000 {
        let due = start + k * PERIOD_NS;
        sleep_until(due);
        latencies.push(now_ns().saturating_sub(due));
    }
    report("gate (own timer)", latencies);
    Ok(())
}

fn plant(dir: &Path, seconds: u64) -> std::io::Result<()> {
    let socket = UnixDatagram::unbound()?;
    let targets: Vec<PathBuf> = (0..VEHICLES)
        .map(|i| dir.join(format!("vehicle{i}")))
        .collect();
    for t in &targets {
        for _ in 0..2000 {
            if t.exists() {
                break;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    let ticks = seconds * 1000;
    let start = now_ns() + 20 * PERIOD_NS;
    // The gate's clock: its ticks sit half a period after the plant's.
    std::fs::write(dir.join("start"), (start + PERIOD_NS / 2).to_string())?;
    for k in 0..ticks {
        sleep_until(start + k * PERIOD_NS);
        for t in &targets {
            let _ = socket.send_to(&now_ns().to_le_bytes(), t);
        }
    }
    for t in &targets {
        let _ = socket.send_to(&[], t);
    }
    Ok(())
}

fn main() -> std::io::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    if args.len() >= 4 && args[1] == "--role" {
        let dir = PathBuf::from(&args[3]);
        place(&args[2], &args);
        return match args[2].as_str() {
            "gate" => gate(&dir),
            "plant" => {
                let seconds = args.get(4).and_then(|s| s.parse().ok()).unwrap_or(30);
                plant(&dir, seconds)
            }
            name => receiver(&dir, name),
        };
    }
    let seconds: u64 = args
        .iter()
        .skip(1)
        .find_map(|a| a.parse().ok())
        .unwrap_or(30)
        .clamp(1, 1000); // the receivers keep at most 2^20 latencies
    let one_cpu = args.iter().any(|a| a == "--one-cpu");
    let fifo_pin = args.iter().any(|a| a == "--fifo");
    let dir = std::env::temp_dir().join(format!("wake_floor-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    std::fs::write(dir.join("seconds"), seconds.to_string())?;
    let exe = std::env::current_exe()?;
    let spawn = |role: &str| -> std::io::Result<Child> {
        let mut c = Command::new(&exe);
        c.arg("--role").arg(role).arg(&dir);
        if role == "plant" {
            c.arg(seconds.to_string());
        }
        if one_cpu {
            c.arg("--one-cpu");
        } else if fifo_pin {
            c.arg("--fifo");
        }
        c.stdout(Stdio::inherit()).spawn()
    };
    let before = cpu_seconds(libc::RUSAGE_CHILDREN);
    let t0 = now_ns();
    let mut children = Vec::new();
    for i in 0..VEHICLES {
        children.push(spawn(&format!("vehicle{i}"))?);
    }
    children.push(spawn("gate")?);
    children.push(spawn("plant")?);
    for mut c in children {
        c.wait()?;
    }
    let wall = (now_ns() - t0) as f64 / 1e9;
    let cpu = cpu_seconds(libc::RUSAGE_CHILDREN) - before;
    let _ = std::fs::remove_dir_all(&dir);
    println!(
        "8 processes, {seconds} s at 1 kHz{}: CPU {:.1} % of one core ({cpu:.2} s in {wall:.1} s wall, start-up included)",
        if one_cpu {
            ", all on CPU 0"
        } else if fifo_pin {
            ", pinned, SCHED_FIFO 50"
        } else {
            ""
        },
        100.0 * cpu / wall
    );
    Ok(())
}
