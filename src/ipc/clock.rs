//! The clocks of the emulator: `CLOCK_MONOTONIC` (every `sent_ns` and timer deadline) and the
//! one CPU-time reader (this process, another process by pid, reaped children), so reports,
//! benchmarks and the campaign count CPU time the same way.

/// CLOCK_MONOTONIC in nanoseconds (the time base of every `sent_ns` and of timer deadlines).
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC is always supported on Linux.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    debug_assert_eq!(rc, 0, "clock_gettime(CLOCK_MONOTONIC) failed");
    (ts.tv_sec as u64)
        .wrapping_mul(1_000_000_000)
        .wrapping_add(ts.tv_nsec as u64)
}

/// CPU time (user + system, all threads) of process `pid` in nanoseconds, from its POSIX
/// process CPU-time clock (`clock_getcpuclockid`); `None` if the process is gone.
pub fn process_cpu_ns(pid: u32) -> Option<u64> {
    let mut clock: libc::clockid_t = 0;
    // SAFETY: writes one clockid_t we own.
    if unsafe { libc::clock_getcpuclockid(pid as libc::pid_t, &mut clock) } != 0 {
        return None;
    }
    read_clock(clock)
}

/// CPU time (user + system, all threads) of the calling process in nanoseconds.
pub fn own_cpu_ns() -> u64 {
    read_clock(libc::CLOCK_PROCESS_CPUTIME_ID).unwrap_or(0)
}

/// [`own_cpu_ns`] in microseconds (the unit of the process reports).
pub fn own_cpu_us() -> u64 {
    own_cpu_ns() / 1000
}

/// CPU time (user + system) of every child this process has reaped, in nanoseconds; the
/// kernel keeps no clock for them, only the `RUSAGE_CHILDREN` sum (0 if unreadable).
pub fn children_cpu_ns() -> u64 {
    // SAFETY: rusage is plain data; getrusage writes into the struct we own.
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: as above.
    if unsafe { libc::getrusage(libc::RUSAGE_CHILDREN, &mut ru) } != 0 {
        return 0;
    }
    let ns = |t: libc::timeval| t.tv_sec as u64 * 1_000_000_000 + t.tv_usec as u64 * 1000;
    ns(ru.ru_utime) + ns(ru.ru_stime)
}

fn read_clock(clock: libc::clockid_t) -> Option<u64> {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec.
    if unsafe { libc::clock_gettime(clock, &mut ts) } != 0 {
        return None;
    }
    Some((ts.tv_sec as u64) * 1_000_000_000 + ts.tv_nsec as u64)
}
