//! `platoon bench ipc`: round-trip ping-pong between two processes (or two threads) over
//! every transport the emulator could use, measured in one run so the ratios are fair.
//!
//! A round trip is two hops: the parent publishes a packet carrying a sequence number, the
//! peer echoes it, the parent waits for the echo. The peer is this executable re-started
//! with the hidden `peer` arguments ([`peer_main`]); the `emulator` variant reuses
//! [`super::pingpong`] (the emulator's `V2vPacket`, `RunNode` ports and `Waiter`), the
//! `iceoryx2-*` variants are written directly against iceoryx2, without `src/ipc`'s wrappers.

use super::pingpong::{self, PingPongOptions};
use super::{
    check_selectors, pin_thread, restore_affinity, selected, thread_affinity, BenchEntry,
    BenchError, BenchReport, Environment, Ratio,
};
use crate::emulator::report::LatencyRecorder;
use crate::ipc::{
    monotonic_ns, own_cpu_ns, process_cpu_ns, run_config, unique_run_id, CleanupGuard, RunPrefix,
    WaitMode,
};
use iceoryx2::prelude::{
    CallbackProgression, NodeBuilder, PortFactory as _, ServiceName, WaitSetBuilder,
};
use std::io::ErrorKind;
use std::net::UdpSocket;
use std::os::linux::net::SocketAddrExt;
use std::os::unix::net::{SocketAddr, UnixDatagram};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The raw iceoryx2 service flavour (inter-process), named here rather than taken from
/// `src/ipc` so the raw variants depend on iceoryx2 only.
type RawSvc = iceoryx2::service::ipc::Service;

const STOP: u64 = u64::MAX;
const REPLY_TIMEOUT: Duration = Duration::from_secs(2);
const IDLE_TIMEOUT: Duration = Duration::from_secs(10);
const HANDSHAKE: Duration = Duration::from_secs(10);
/// Measurement rounds per variant (each with a fresh peer).
const ROUNDS: usize = 4;
/// Least warm-up per round.
const MIN_WARMUP: usize = 50;

/// Transport families, in report order.
pub const FAMILIES: [&str; 7] = [
    "emulator",
    "iceoryx2-busy",
    "iceoryx2-waitset",
    "unix-dgram",
    "udp",
    "crossbeam",
    "crossbeam-spin",
];

/// Payload sizes of the non-emulator variants (the emulator sends its own 56-byte packet).
pub const SIZES: [usize; 2] = [64, 4096];

/// Where the two sides run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Placement {
    /// Left to the scheduler.
    Unpinned,
    /// Both sides pinned to the same CPU.
    SameCpu,
    /// The sides pinned to two different CPUs.
    OtherCpu,
}

impl Placement {
    /// Name in row ids.
    pub fn name(self) -> &'static str {
        match self {
            Placement::Unpinned => "none",
            Placement::SameCpu => "same-cpu",
            Placement::OtherCpu => "other-cpu",
        }
    }
}

/// One measured combination.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Variant {
    /// One of [`FAMILIES`].
    pub family: &'static str,
    /// Blocking or busy.
    pub busy: bool,
    /// Payload bytes.
    pub bytes: usize,
    /// CPU placement.
    pub placement: Placement,
}

impl Variant {
    /// Row id `family/wait/bytesB/placement`.
    pub fn id(&self) -> String {
        format!(
            "{}/{}/{}B/{}",
            self.family,
            if self.busy { "busy" } else { "blocking" },
            self.bytes,
            self.placement.name()
        )
    }
}

/// Every variant, for `cpus` usable CPUs. Spinning variants are not run with both sides on
/// one CPU: the spinning side holds the CPU until the scheduler preempts it, so a round trip
/// measures the time slice, not the transport.
pub fn variants(cpus: usize) -> Vec<Variant> {
    let mut placements = vec![Placement::Unpinned, Placement::SameCpu];
    if cpus >= 2 {
        placements.push(Placement::OtherCpu);
    }
    let mut out = Vec::new();
    for &placement in &placements {
        for family in FAMILIES {
            let waits: &[bool] = match family {
                "emulator" => &[false, true],
                "iceoryx2-busy" | "crossbeam-spin" => &[true],
                _ => &[false],
            };
            let sizes: &[usize] = if family == "emulator" {
                &[std::mem::size_of::<crate::ipc::V2vPacket>()]
            } else {
                &SIZES
            };
            for &busy in waits {
                if busy && placement == Placement::SameCpu {
                    continue;
                }
                for &bytes in sizes {
                    out.push(Variant {
                        family,
                        busy,
                        bytes,
                        placement,
                    });
                }
            }
        }
    }
    out
}

/// What `platoon bench ipc` was asked to do.
#[derive(Debug, Clone)]
pub struct IpcOptions {
    /// The executable that serves as peer (the `platoon` binary).
    pub exe: PathBuf,
    /// Arguments that turn `exe` into a peer, followed by the peer specification
    /// (`["bench", "peer"]` for `platoon`).
    pub peer_args: Vec<String>,
    /// Measured round trips per variant.
    pub samples: usize,
    /// Unmeasured round trips first.
    pub warmup: usize,
    /// `--only` selectors (family names or id prefixes); empty = all.
    pub only: Vec<String>,
}

/// Samples and CPU time of one variant.
#[derive(Debug, Clone)]
struct Sampled {
    rtts: LatencyRecorder,
    own_cpu_ns: u64,
    peer_cpu_ns: Option<u64>,
}

fn allowed_cpus() -> Vec<usize> {
    let Some(set) = thread_affinity() else {
        return vec![0];
    };
    // SAFETY: CPU_ISSET reads the mask we own.
    (0..libc::CPU_SETSIZE as usize)
        .filter(|&c| unsafe { libc::CPU_ISSET(c, &set) })
        .collect()
}

/// Runs every selected variant and returns the report (environment, rows, ratios).
pub fn bench(opts: &IpcOptions, command: &str) -> Result<BenchReport, BenchError> {
    let cpus = allowed_cpus();
    let all = variants(cpus.len());
    let chosen = chosen_variants(&all, opts)?;
    let mut env = Environment::begin();
    let rounds = ROUNDS.min(opts.samples).max(1);
    let acc = measure_rounds(&chosen, &cpus, rounds, opts)?;
    let entries: Vec<BenchEntry> = chosen
        .iter()
        .zip(acc)
        .filter_map(|(v, s)| s.map(|s| variant_entry(v, &s)))
        .collect();
    env.finish();
    let ratios = ratios(&entries);
    let mut warnings = env.warnings();
    if cpus.len() < 2 {
        warnings.push("only one CPU usable: other-cpu variants skipped".into());
    }
    Ok(BenchReport {
        bench: "ipc".into(),
        command: command.into(),
        environment: env,
        entries,
        ratios,
        targets: Vec::new(),
        warnings,
        notes: ipc_notes(rounds, round_warmup(opts, rounds)),
        scenario: None,
    })
}

/// The variants `--only` selects, after checking the selectors and `--samples`.
fn chosen_variants<'a>(
    all: &'a [Variant],
    opts: &IpcOptions,
) -> Result<Vec<&'a Variant>, BenchError> {
    let mut known: Vec<String> = FAMILIES.iter().map(|f| f.to_string()).collect();
    known.extend(all.iter().map(Variant::id));
    let known_ref: Vec<&str> = known.iter().map(String::as_str).collect();
    check_selectors(&opts.only, &known_ref)?;
    if opts.samples == 0 {
        return Err(BenchError::Usage("--samples must be at least 1".into()));
    }
    Ok(all
        .iter()
        .filter(|v| selected(&opts.only, v.family, &v.id()))
        .collect())
}

/// Warm-up round trips per round (at least `MIN_WARMUP` unless fewer were asked for).
fn round_warmup(opts: &IpcOptions, rounds: usize) -> usize {
    (opts.warmup / rounds).max(MIN_WARMUP.min(opts.warmup))
}

/// Measures `chosen` in `rounds` rounds per placement; the samples of `chosen[i]` merged into
/// slot `i` (None: never run).
///
/// Rounds with a fresh peer each, the variants of one placement interleaved and the order
/// reversed every other round: load drifts and the scheduler's placement of a new process
/// then hit every variant alike, which keeps the same-run ratios fair on a busy machine.
fn measure_rounds(
    chosen: &[&Variant],
    cpus: &[usize],
    rounds: usize,
    opts: &IpcOptions,
) -> Result<Vec<Option<Sampled>>, BenchError> {
    let mut acc: Vec<Option<Sampled>> = vec![None; chosen.len()];
    for placement in [Placement::Unpinned, Placement::SameCpu, Placement::OtherCpu] {
        let group: Vec<usize> = (0..chosen.len())
            .filter(|&i| chosen[i].placement == placement)
            .collect();
        let (parent_cpu, peer_cpu) = match placement {
            Placement::Unpinned => (None, None),
            Placement::SameCpu => (Some(cpus[0]), Some(cpus[0])),
            Placement::OtherCpu => (Some(cpus[0]), cpus.get(1).copied()),
        };
        for r in 0..rounds {
            let round = IpcOptions {
                samples: opts.samples / rounds
                    + if r + 1 == rounds {
                        opts.samples % rounds
                    } else {
                        0
                    },
                warmup: round_warmup(opts, rounds),
                ..opts.clone()
            };
            let mut order = group.clone();
            if r % 2 == 1 {
                order.reverse();
            }
            for i in order {
                let s = on_thread(parent_cpu, || run_variant(chosen[i], peer_cpu, &round))?;
                acc[i] = Some(match acc[i].take() {
                    None => s,
                    Some(a) => merged(a, &s),
                });
            }
        }
    }
    Ok(acc)
}

/// `a` with the samples and CPU times of `s` added (peer CPU only if both have it).
fn merged(mut a: Sampled, s: &Sampled) -> Sampled {
    a.rtts.merge(&s.rtts);
    a.own_cpu_ns += s.own_cpu_ns;
    a.peer_cpu_ns = a.peer_cpu_ns.zip(s.peer_cpu_ns).map(|(x, y)| x + y);
    a
}

/// The report row of one variant.
fn variant_entry(v: &Variant, s: &Sampled) -> BenchEntry {
    let mut e = BenchEntry::from_recorder(v.family, v.id(), &s.rtts);
    e.wait = Some(if v.busy { "busy" } else { "blocking" }.into());
    e.bytes = Some(v.bytes);
    e.config = Some(v.placement.name().into());
    let cpu = s.own_cpu_ns + s.peer_cpu_ns.unwrap_or(0);
    e.cpu_us_per_op = Some(cpu as f64 / 1000.0 / s.rtts.len().max(1) as f64);
    if s.peer_cpu_ns.is_none() && !v.family.starts_with("crossbeam") {
        e.note = Some("peer CPU time unreadable: own side only".into());
    }
    e
}

/// The notes of the ipc report: what the numbers mean and how they were taken.
fn ipc_notes(rounds: usize, warmup: usize) -> Vec<String> {
    vec![
        "times are round trips (two hops); a hop is about half".into(),
        "the emulator sends its own 56-byte V2vPacket through RunNode ports and the \
         Waiter (blocking: WaitSet + timerfd deadline + wake event; busy: spin on \
         has_samples); the other variants send 64 B or 4096 B"
            .into(),
        "CPU us/op = CPU time of both sides (process CPU clocks) per round trip".into(),
        format!(
            "each variant runs in {rounds} rounds with a fresh peer, the variants of one \
             placement interleaved (order reversed every other round), warm-up {warmup} round \
             trips per round"
        ),
        "spinning variants are not run on a single CPU (they would measure the time slice)".into(),
    ]
}

/// Runs `f` on a fresh thread pinned to `cpu` (so the caller's affinity is untouched and
/// spawned peers inherit the pin unless they pin themselves).
fn on_thread<T: Send>(
    cpu: Option<usize>,
    f: impl FnOnce() -> Result<T, BenchError> + Send,
) -> Result<T, BenchError> {
    std::thread::scope(|s| {
        s.spawn(move || {
            let saved = thread_affinity();
            if let Some(c) = cpu {
                pin_thread(c)?;
            }
            let r = f();
            if let Some(set) = saved {
                restore_affinity(&set);
            }
            r
        })
        .join()
        .map_err(|_| BenchError::Peer("measurement thread panicked".into()))?
    })
}

fn ratios(entries: &[BenchEntry]) -> Vec<Ratio> {
    let find = |id: &str| entries.iter().find(|e| e.id == id);
    let mut out = Vec::new();
    let emu = std::mem::size_of::<crate::ipc::V2vPacket>();
    for p in ["none", "same-cpu", "other-cpu"] {
        let pairs = [
            (
                format!("emulator/blocking/{emu}B/{p}"),
                format!("iceoryx2-waitset/blocking/64B/{p}"),
                Some(1.5),
            ),
            (
                format!("emulator/busy/{emu}B/{p}"),
                format!("iceoryx2-busy/busy/64B/{p}"),
                Some(1.5),
            ),
            (
                format!("iceoryx2-waitset/blocking/64B/{p}"),
                format!("unix-dgram/blocking/64B/{p}"),
                None,
            ),
            (
                format!("iceoryx2-busy/busy/64B/{p}"),
                format!("unix-dgram/blocking/64B/{p}"),
                None,
            ),
        ];
        for (a, b, target) in pairs {
            if let (Some(x), Some(y)) = (find(&a), find(&b)) {
                if y.p50_us > 0.0 {
                    out.push(Ratio {
                        what: format!("p50 {a} / {b}"),
                        numerator: a.clone(),
                        denominator: b.clone(),
                        value: x.p50_us / y.p50_us,
                        target,
                    });
                }
            }
        }
    }
    out
}

fn run_variant(
    v: &Variant,
    peer_cpu: Option<usize>,
    opts: &IpcOptions,
) -> Result<Sampled, BenchError> {
    let pin: Vec<String> = peer_cpu
        .map(|c| vec!["--pin".to_string(), c.to_string()])
        .unwrap_or_default();
    match (v.family, v.bytes) {
        ("emulator", _) => {
            let mut args = opts.peer_args.clone();
            args.push("emulator".into());
            args.extend(pin);
            let refs: Vec<&str> = args.iter().map(String::as_str).collect();
            let run = pingpong::run_parent_with(
                &opts.exe,
                &refs,
                &PingPongOptions {
                    iterations: opts.samples,
                    warmup: opts.warmup,
                    mode: if v.busy {
                        WaitMode::BusyPoll
                    } else {
                        WaitMode::Blocking
                    },
                },
            )?;
            let mut rtts = LatencyRecorder::new();
            run.rtts_ns.iter().for_each(|&r| rtts.record_ns(r));
            Ok(Sampled {
                rtts,
                own_cpu_ns: run.own_cpu_ns,
                peer_cpu_ns: run.peer_cpu_ns,
            })
        }
        ("iceoryx2-busy" | "iceoryx2-waitset", 64) => iox_parent::<8>(v, pin, opts),
        ("iceoryx2-busy" | "iceoryx2-waitset", 4096) => iox_parent::<512>(v, pin, opts),
        ("unix-dgram" | "udp", b) => socket_parent(v.family, b, pin, opts),
        ("crossbeam" | "crossbeam-spin", 64) => crossbeam_run::<8>(v.busy, peer_cpu, opts),
        ("crossbeam" | "crossbeam-spin", 4096) => crossbeam_run::<512>(v.busy, peer_cpu, opts),
        _ => Err(BenchError::Usage(format!("no runner for {}", v.id()))),
    }
}

/// A spawned peer process, killed on drop unless it finished cleanly.
struct PeerProcess {
    child: Child,
    done: bool,
}

impl PeerProcess {
    fn spawn(opts: &IpcOptions, spec: &[String]) -> Result<Self, BenchError> {
        let child = Command::new(&opts.exe)
            .args(&opts.peer_args)
            .args(spec)
            .stdin(Stdio::null())
            .spawn()
            .map_err(|e| BenchError::io(format!("starting {}", opts.exe.display()), e))?;
        Ok(Self { child, done: false })
    }

    fn pid(&self) -> u32 {
        self.child.id()
    }

    fn check_alive(&mut self) -> Result<(), BenchError> {
        match self.child.try_wait() {
            Ok(None) => Ok(()),
            Ok(Some(status)) => {
                self.done = true;
                Err(BenchError::Peer(format!("peer exited early: {status}")))
            }
            Err(e) => Err(BenchError::io("waitpid(peer)", e)),
        }
    }

    fn finish(mut self) -> Result<(), BenchError> {
        let deadline = Instant::now() + HANDSHAKE;
        loop {
            match self.child.try_wait() {
                Ok(Some(status)) => {
                    self.done = true;
                    return if status.success() {
                        Ok(())
                    } else {
                        Err(BenchError::Peer(format!("peer failed: {status}")))
                    };
                }
                Ok(None) if Instant::now() < deadline => {
                    std::thread::sleep(Duration::from_millis(2))
                }
                Ok(None) => return Err(BenchError::Peer("peer did not exit".into())),
                Err(e) => return Err(BenchError::io("waitpid(peer)", e)),
            }
        }
    }
}

impl Drop for PeerProcess {
    fn drop(&mut self) {
        if !self.done {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// CPU clocks of both sides: (own, peer).
fn cpu_now(peer: Option<u32>) -> (u64, Option<u64>) {
    (own_cpu_ns(), peer.and_then(process_cpu_ns))
}

fn cpu_since(start: (u64, Option<u64>), peer: Option<u32>, rtts: LatencyRecorder) -> Sampled {
    let end = cpu_now(peer);
    Sampled {
        rtts,
        own_cpu_ns: end.0.saturating_sub(start.0),
        peer_cpu_ns: end.1.zip(start.1).map(|(b, a)| b.saturating_sub(a)),
    }
}

/// The raw side's WaitSet when it blocks (None: it polls).
fn raw_waitset(waitset: bool) -> Result<Option<iceoryx2::waitset::WaitSet<RawSvc>>, BenchError> {
    if !waitset {
        return Ok(None);
    }
    WaitSetBuilder::new()
        .create::<RawSvc>()
        .map(Some)
        .map_err(ix("waitset"))
}

fn ix<E: std::fmt::Debug>(what: &'static str) -> impl Fn(E) -> BenchError {
    move |e| BenchError::Iceoryx2(format!("{what}: {e:?}"))
}

fn service_name(prefix: &str, what: &str) -> Result<ServiceName, BenchError> {
    ServiceName::new(&format!("{prefix}/bench/{what}")).map_err(ix("service name"))
}

/// A raw publish-subscribe service of `[u64; W]` packets.
type RawPubSub<const W: usize> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<RawSvc, [u64; W], ()>;
/// A raw event service.
type RawEvent = iceoryx2::service::port_factory::event::PortFactory<RawSvc>;

/// The four raw iceoryx2 services of one variant and the ports of one side.
struct RawPorts<const W: usize> {
    tx: iceoryx2::port::publisher::Publisher<RawSvc, [u64; W], ()>,
    rx: iceoryx2::port::subscriber::Subscriber<RawSvc, [u64; W], ()>,
    notifier: iceoryx2::port::notifier::Notifier<RawSvc>,
    listener: iceoryx2::port::listener::Listener<RawSvc>,
    tx_service: RawPubSub<W>,
    rx_service: RawPubSub<W>,
    notify_service: RawEvent,
    listen_service: RawEvent,
    _node: iceoryx2::node::Node<RawSvc>,
}

/// Opens (or creates) the one-to-one publish-subscribe service `what` of the run.
fn raw_pubsub<const W: usize>(
    node: &iceoryx2::node::Node<RawSvc>,
    prefix: &RunPrefix,
    what: &str,
) -> Result<RawPubSub<W>, BenchError> {
    node.service_builder(&service_name(prefix.as_str(), what)?)
        .publish_subscribe::<[u64; W]>()
        .history_size(0)
        .subscriber_max_buffer_size(4)
        .enable_safe_overflow(true)
        .max_publishers(1)
        .max_subscribers(1)
        .max_nodes(2)
        .open_or_create()
        .map_err(ix("publish-subscribe service"))
}

/// Opens (or creates) the one-to-one event service `{what}_event` of the run.
fn raw_event(
    node: &iceoryx2::node::Node<RawSvc>,
    prefix: &RunPrefix,
    what: &str,
) -> Result<RawEvent, BenchError> {
    node.service_builder(&service_name(prefix.as_str(), &format!("{what}_event"))?)
        .event()
        .max_notifiers(1)
        .max_listeners(1)
        .max_nodes(2)
        .open_or_create()
        .map_err(ix("event service"))
}

impl<const W: usize> RawPorts<W> {
    /// The parent sends on `ping` and listens on `pong`; the peer the other way round.
    fn open(prefix: &RunPrefix, parent: bool) -> Result<Self, BenchError> {
        crate::ipc::quiet_logging();
        // Owner-only iceoryx2 files, as the emulator's (held until the ports exist).
        let _umask = crate::ipc::UmaskGuard::owner_only();
        let config = run_config(prefix)?;
        let node = NodeBuilder::new()
            .config(&config)
            .create::<RawSvc>()
            .map_err(ix("node"))?;
        let (out, inp) = if parent {
            ("ping", "pong")
        } else {
            ("pong", "ping")
        };
        let tx_service = raw_pubsub::<W>(&node, prefix, out)?;
        let rx_service = raw_pubsub::<W>(&node, prefix, inp)?;
        let notify_service = raw_event(&node, prefix, out)?;
        let listen_service = raw_event(&node, prefix, inp)?;
        let tx = tx_service
            .publisher_builder()
            .create()
            .map_err(ix("publisher"))?;
        let rx = rx_service
            .subscriber_builder()
            .buffer_size(4)
            .create()
            .map_err(ix("subscriber"))?;
        let notifier = notify_service
            .notifier_builder()
            .create()
            .map_err(ix("notifier"))?;
        let listener = listen_service
            .listener_builder()
            .create()
            .map_err(ix("listener"))?;
        Ok(Self {
            tx,
            rx,
            notifier,
            listener,
            tx_service,
            rx_service,
            notify_service,
            listen_service,
            _node: node,
        })
    }

    fn connected(&self) -> bool {
        self.tx_service.dynamic_config().number_of_subscribers() >= 1
            && self.rx_service.dynamic_config().number_of_publishers() >= 1
            && self.notify_service.dynamic_config().number_of_listeners() >= 1
            && self.listen_service.dynamic_config().number_of_notifiers() >= 1
    }

    fn send(&self, p: [u64; W]) -> Result<(), BenchError> {
        self.tx
            .loan_uninit()
            .map_err(ix("loan"))?
            .write_payload(p)
            .send()
            .map_err(ix("send"))?;
        Ok(())
    }

    /// Takes every pending sample; returns the last one's payload.
    fn receive_last(&self) -> Result<Option<[u64; W]>, BenchError> {
        let mut last = None;
        while let Some(s) = self.rx.receive().map_err(ix("receive"))? {
            last = Some(*s.payload());
        }
        Ok(last)
    }
}

/// Waits for the next sample: spinning on the subscriber, or (with a WaitSet that has the
/// listener attached) blocking in the WaitSet, then draining the listener.
fn raw_next<const W: usize>(
    ports: &RawPorts<W>,
    waitset: Option<&iceoryx2::waitset::WaitSet<RawSvc>>,
    timeout: Duration,
) -> Result<Option<[u64; W]>, BenchError> {
    let start = Instant::now();
    loop {
        if let Some(ws) = waitset {
            let r = ws
                .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, timeout)
                .map_err(ix("waitset wait"))?;
            if matches!(
                r,
                iceoryx2::waitset::WaitSetRunResult::Interrupt
                    | iceoryx2::waitset::WaitSetRunResult::TerminationRequest
            ) {
                return Err(BenchError::Peer("interrupted".into()));
            }
            ports.listener.try_wait(|_| {}).map_err(ix("listener"))?;
        }
        if let Some(p) = ports.receive_last()? {
            return Ok(Some(p));
        }
        if start.elapsed() > timeout {
            return Ok(None);
        }
        std::hint::spin_loop();
    }
}

/// One raw iceoryx2 variant against a peer process: handshake, measured loop, stop.
fn iox_parent<const W: usize>(
    v: &Variant,
    pin: Vec<String>,
    opts: &IpcOptions,
) -> Result<Sampled, BenchError> {
    let waitset = v.family == "iceoryx2-waitset";
    let prefix = RunPrefix::unique();
    let _guard = CleanupGuard::new(prefix.clone());
    let ports = RawPorts::<W>::open(&prefix, true)?;
    let mut spec = vec![
        "iceoryx2".to_string(),
        "--wait".into(),
        if waitset { "waitset" } else { "busy" }.into(),
        "--bytes".into(),
        (W * 8).to_string(),
        "--prefix".into(),
        prefix.as_str().into(),
    ];
    spec.extend(pin);
    let mut peer = PeerProcess::spawn(opts, &spec)?;
    await_raw_peer(&ports, &mut peer)?;
    let ws = raw_waitset(waitset)?;
    let _attached = match &ws {
        Some(w) => Some(
            w.attach_notification(&ports.listener)
                .map_err(ix("waitset attach"))?,
        ),
        None => None,
    };
    let sampled = iox_round_trips(&ports, ws.as_ref(), &mut peer, opts)?;
    let mut payload = [0u64; W];
    payload[0] = STOP;
    ports.send(payload)?;
    if waitset {
        ports.notifier.notify().map_err(ix("notify"))?;
    }
    peer.finish()?;
    Ok(sampled)
}

/// The handshake: waits until the peer's ports are attached to all four services.
fn await_raw_peer<const W: usize>(
    ports: &RawPorts<W>,
    peer: &mut PeerProcess,
) -> Result<(), BenchError> {
    let t0 = Instant::now();
    while !ports.connected() {
        peer.check_alive()?;
        if t0.elapsed() > HANDSHAKE {
            return Err(BenchError::Peer("raw iceoryx2 peer did not connect".into()));
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    Ok(())
}

/// The measured loop of the raw iceoryx2 variants (the peer is notified when it waits in a
/// WaitSet, i.e. when `ws` is given).
fn iox_round_trips<const W: usize>(
    ports: &RawPorts<W>,
    ws: Option<&iceoryx2::waitset::WaitSet<RawSvc>>,
    peer: &mut PeerProcess,
    opts: &IpcOptions,
) -> Result<Sampled, BenchError> {
    let waitset = ws.is_some();
    let pid = Some(peer.pid());
    let mut rtts = LatencyRecorder::new();
    let mut cpu0 = cpu_now(pid);
    let mut payload = [0u64; W];
    for k in 0..(opts.warmup + opts.samples) as u64 {
        if k as usize == opts.warmup {
            cpu0 = cpu_now(pid);
        }
        payload[0] = k;
        let t0 = monotonic_ns();
        ports.send(payload)?;
        if waitset {
            ports.notifier.notify().map_err(ix("notify"))?;
        }
        loop {
            match raw_next(ports, ws, REPLY_TIMEOUT)? {
                Some(p) if p[0] == k => break,
                Some(_) => continue,
                None => {
                    peer.check_alive()?;
                    return Err(BenchError::Peer(format!("no echo of {k} within 2 s")));
                }
            }
        }
        if k as usize >= opts.warmup {
            rtts.record_ns(monotonic_ns().saturating_sub(t0));
        }
    }
    Ok(cpu_since(cpu0, pid, rtts))
}

/// A connected datagram socket (Unix or UDP).
trait Datagram {
    fn send_buf(&self, buf: &[u8]) -> std::io::Result<usize>;
    fn recv_buf(&self, buf: &mut [u8]) -> std::io::Result<usize>;
    fn set_timeout(&self, t: Duration) -> std::io::Result<()>;
}

impl Datagram for UnixDatagram {
    fn send_buf(&self, buf: &[u8]) -> std::io::Result<usize> {
        self.send(buf)
    }
    fn recv_buf(&self, buf: &mut [u8]) -> std::io::Result<usize> {
        self.recv(buf)
    }
    fn set_timeout(&self, t: Duration) -> std::io::Result<()> {
        self.set_read_timeout(Some(t))
    }
}

impl Datagram for UdpSocket {
    fn send_buf(&self, buf: &[u8]) -> std::io::Result<usize> {
        self.send(buf)
    }
    fn recv_buf(&self, buf: &mut [u8]) -> std::io::Result<usize> {
        self.recv(buf)
    }
    fn set_timeout(&self, t: Duration) -> std::io::Result<()> {
        self.set_read_timeout(Some(t))
    }
}

fn seq_of(buf: &[u8]) -> u64 {
    let mut b = [0u8; 8];
    b.copy_from_slice(&buf[..8]);
    u64::from_ne_bytes(b)
}

fn is_timeout(e: &std::io::Error) -> bool {
    matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut)
}

fn socket_parent(
    family: &str,
    bytes: usize,
    pin: Vec<String>,
    opts: &IpcOptions,
) -> Result<Sampled, BenchError> {
    let mut spec = vec![
        if family == "udp" { "udp" } else { "unix" }.to_string(),
        "--bytes".into(),
        bytes.to_string(),
        "--addr".into(),
    ];
    let io = |what: &'static str| move |e| BenchError::io(what, e);
    if family == "udp" {
        let sock = UdpSocket::bind("127.0.0.1:0").map_err(io("bind udp"))?;
        spec.push(sock.local_addr().map_err(io("udp address"))?.to_string());
        spec.extend(pin);
        let peer = PeerProcess::spawn(opts, &spec)?;
        sock.set_read_timeout(Some(HANDSHAKE))
            .map_err(io("udp timeout"))?;
        let mut hello = [0u8; 16];
        let (_, from) = sock.recv_from(&mut hello).map_err(io("udp hello"))?;
        sock.connect(from).map_err(io("udp connect"))?;
        socket_loop(&sock, bytes, peer, opts)
    } else {
        let name = format!("platoon-bench-{}", unique_run_id());
        let addr = SocketAddr::from_abstract_name(name.as_bytes()).map_err(io("unix address"))?;
        let sock = UnixDatagram::bind_addr(&addr).map_err(io("bind unix socket"))?;
        spec.push(name);
        spec.extend(pin);
        let peer = PeerProcess::spawn(opts, &spec)?;
        sock.set_read_timeout(Some(HANDSHAKE))
            .map_err(io("unix timeout"))?;
        let mut hello = [0u8; 16];
        let (_, from) = sock.recv_from(&mut hello).map_err(io("unix hello"))?;
        sock.connect_addr(&from).map_err(io("unix connect"))?;
        socket_loop(&sock, bytes, peer, opts)
    }
}

fn socket_loop(
    sock: &impl Datagram,
    bytes: usize,
    mut peer: PeerProcess,
    opts: &IpcOptions,
) -> Result<Sampled, BenchError> {
    let io = |what: &'static str| move |e| BenchError::io(what, e);
    sock.set_timeout(REPLY_TIMEOUT).map_err(io("timeout"))?;
    let mut out = vec![0u8; bytes];
    let mut inp = vec![0u8; bytes];
    let pid = Some(peer.pid());
    let mut rtts = LatencyRecorder::new();
    let mut cpu0 = cpu_now(pid);
    for k in 0..(opts.warmup + opts.samples) as u64 {
        if k as usize == opts.warmup {
            cpu0 = cpu_now(pid);
        }
        out[..8].copy_from_slice(&k.to_ne_bytes());
        let t0 = monotonic_ns();
        sock.send_buf(&out).map_err(io("send"))?;
        loop {
            match sock.recv_buf(&mut inp) {
                Ok(n) if n >= 8 && seq_of(&inp) == k => break,
                Ok(_) => continue,
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                Err(e) if is_timeout(&e) => {
                    peer.check_alive()?;
                    return Err(BenchError::Peer(format!("no echo of {k} within 2 s")));
                }
                Err(e) => return Err(BenchError::io("recv", e)),
            }
        }
        if k as usize >= opts.warmup {
            rtts.record_ns(monotonic_ns().saturating_sub(t0));
        }
    }
    let sampled = cpu_since(cpu0, pid, rtts);
    out[..8].copy_from_slice(&STOP.to_ne_bytes());
    sock.send_buf(&out).map_err(io("send"))?;
    peer.finish()?;
    Ok(sampled)
}

/// Crossbeam channels between this thread and a peer thread (pinned to `peer_cpu`).
fn crossbeam_run<const W: usize>(
    spin: bool,
    peer_cpu: Option<usize>,
    opts: &IpcOptions,
) -> Result<Sampled, BenchError> {
    use crossbeam::channel::bounded;
    let (ping_tx, ping_rx) = bounded::<[u64; W]>(1);
    let (pong_tx, pong_rx) = bounded::<[u64; W]>(1);
    std::thread::scope(|s| {
        let echo = s.spawn(move || crossbeam_echo(&ping_rx, &pong_tx, spin, peer_cpu));
        let result = crossbeam_round_trips(&ping_tx, &pong_rx, spin, opts);
        let mut stop = [0u64; W];
        stop[0] = STOP;
        let _ = ping_tx.send_timeout(stop, REPLY_TIMEOUT);
        let joined = echo
            .join()
            .map_err(|_| BenchError::Peer("peer thread panicked".into()))?;
        let sampled = result?;
        joined?;
        Ok(sampled)
    })
}

/// The peer thread: echoes every ping until `STOP` (spinning or blocking on the channel).
fn crossbeam_echo<const W: usize>(
    ping_rx: &crossbeam::channel::Receiver<[u64; W]>,
    pong_tx: &crossbeam::channel::Sender<[u64; W]>,
    spin: bool,
    peer_cpu: Option<usize>,
) -> Result<(), BenchError> {
    use crossbeam::channel::TryRecvError;
    if let Some(c) = peer_cpu {
        pin_thread(c)?;
    }
    let idle = Instant::now();
    loop {
        let p = if spin {
            match ping_rx.try_recv() {
                Ok(p) => p,
                Err(TryRecvError::Empty) if idle.elapsed() < IDLE_TIMEOUT * 6 => {
                    std::hint::spin_loop();
                    continue;
                }
                Err(_) => return Err(BenchError::Peer("ping channel closed".into())),
            }
        } else {
            ping_rx
                .recv_timeout(IDLE_TIMEOUT)
                .map_err(|e| BenchError::Peer(format!("peer thread: {e}")))?
        };
        if p[0] == STOP {
            return Ok(());
        }
        if pong_tx.send(p).is_err() {
            return Err(BenchError::Peer("pong channel closed".into()));
        }
    }
}

/// The measured loop of the crossbeam variants (own CPU time only: the peer is a thread).
fn crossbeam_round_trips<const W: usize>(
    ping_tx: &crossbeam::channel::Sender<[u64; W]>,
    pong_rx: &crossbeam::channel::Receiver<[u64; W]>,
    spin: bool,
    opts: &IpcOptions,
) -> Result<Sampled, BenchError> {
    use crossbeam::channel::{RecvTimeoutError, TryRecvError};
    let mut rtts = LatencyRecorder::new();
    let mut cpu0 = cpu_now(None);
    let mut payload = [0u64; W];
    for k in 0..(opts.warmup + opts.samples) as u64 {
        if k as usize == opts.warmup {
            cpu0 = cpu_now(None);
        }
        payload[0] = k;
        let t0 = monotonic_ns();
        ping_tx
            .send(payload)
            .map_err(|_| BenchError::Peer("peer thread gone".into()))?;
        let start = Instant::now();
        let got = loop {
            if spin {
                match pong_rx.try_recv() {
                    Ok(p) => break p,
                    Err(TryRecvError::Empty) if start.elapsed() < REPLY_TIMEOUT => {
                        std::hint::spin_loop()
                    }
                    Err(_) => return Err(BenchError::Peer("no echo".into())),
                }
            } else {
                match pong_rx.recv_timeout(REPLY_TIMEOUT) {
                    Ok(p) => break p,
                    Err(RecvTimeoutError::Timeout | RecvTimeoutError::Disconnected) => {
                        return Err(BenchError::Peer("no echo".into()))
                    }
                }
            }
        };
        if got[0] != k {
            return Err(BenchError::Peer(format!("echo {} for {k}", got[0])));
        }
        if k as usize >= opts.warmup {
            rtts.record_ns(monotonic_ns().saturating_sub(t0));
        }
    }
    Ok(cpu_since(cpu0, None, rtts))
}

/// The peer side, as parsed from the hidden `peer` arguments.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PeerSpec {
    /// `emulator`: [`pingpong::child_from_env`] (its run prefix and wait mode come from the
    /// environment set by [`pingpong::run_parent_with`]).
    Emulator,
    /// `iceoryx2 --wait busy|waitset --bytes N --prefix P`.
    Iceoryx2 {
        /// WaitSet waits (else busy poll).
        waitset: bool,
        /// Payload bytes (64 or 4096).
        bytes: usize,
        /// Run prefix of the services.
        prefix: String,
    },
    /// `unix --bytes N --addr NAME` (abstract socket name of the parent).
    Unix {
        /// Datagram size.
        bytes: usize,
        /// Parent's abstract name.
        addr: String,
    },
    /// `udp --bytes N --addr IP:PORT`.
    Udp {
        /// Datagram size.
        bytes: usize,
        /// Parent's address.
        addr: String,
    },
}

/// Parses `KIND [--wait W] [--bytes N] [--prefix P] [--addr A] [--pin CPU]`.
pub fn parse_peer(args: &[String]) -> Result<(PeerSpec, Option<usize>), BenchError> {
    let usage = |m: String| BenchError::Usage(format!("bench peer: {m}"));
    let kind = args.first().ok_or_else(|| usage("missing kind".into()))?;
    let mut wait = None;
    let mut bytes = None;
    let mut prefix = None;
    let mut addr = None;
    let mut pin = None;
    let mut it = args[1..].iter();
    while let Some(flag) = it.next() {
        let value = it
            .next()
            .ok_or_else(|| usage(format!("{flag} needs a value")))?;
        let num = || {
            value
                .parse::<usize>()
                .map_err(|_| usage(format!("{flag} {value}: not a number")))
        };
        match flag.as_str() {
            "--wait" => wait = Some(value.clone()),
            "--bytes" => bytes = Some(num()?),
            "--prefix" => prefix = Some(value.clone()),
            "--addr" => addr = Some(value.clone()),
            "--pin" => pin = Some(num()?),
            _ => return Err(usage(format!("unknown flag {flag}"))),
        }
    }
    let need = |v: Option<usize>| v.ok_or_else(|| usage("--bytes missing".into()));
    let need_s = |v: Option<String>, f: &str| v.ok_or_else(|| usage(format!("{f} missing")));
    let spec = match kind.as_str() {
        "emulator" => PeerSpec::Emulator,
        "iceoryx2" => PeerSpec::Iceoryx2 {
            waitset: match need_s(wait, "--wait")?.as_str() {
                "waitset" => true,
                "busy" => false,
                w => return Err(usage(format!("--wait {w}: use busy or waitset"))),
            },
            bytes: need(bytes)?,
            prefix: need_s(prefix, "--prefix")?,
        },
        "unix" => PeerSpec::Unix {
            bytes: need(bytes)?,
            addr: need_s(addr, "--addr")?,
        },
        "udp" => PeerSpec::Udp {
            bytes: need(bytes)?,
            addr: need_s(addr, "--addr")?,
        },
        k => return Err(usage(format!("unknown kind {k}"))),
    };
    Ok((spec, pin))
}

/// Runs the peer side described by `args` (the hidden `platoon bench peer …`).
pub fn peer_main(args: &[String]) -> Result<(), BenchError> {
    let (spec, pin) = parse_peer(args)?;
    crate::emulator::die_with_parent();
    if let Some(c) = pin {
        pin_thread(c)?;
    }
    match spec {
        PeerSpec::Emulator => match pingpong::child_from_env() {
            Some(r) => Ok(r?),
            None => Err(BenchError::Usage(format!(
                "bench peer emulator: {} is not set",
                pingpong::CHILD_ENV
            ))),
        },
        PeerSpec::Iceoryx2 {
            waitset,
            bytes,
            prefix,
        } => {
            let prefix = RunPrefix::new(&prefix)?;
            match bytes {
                64 => iox_peer::<8>(&prefix, waitset),
                4096 => iox_peer::<512>(&prefix, waitset),
                b => Err(BenchError::Usage(format!("--bytes {b}: use 64 or 4096"))),
            }
        }
        PeerSpec::Unix { bytes, addr } => {
            let io = |what: &'static str| move |e| BenchError::io(what, e);
            let parent =
                SocketAddr::from_abstract_name(addr.as_bytes()).map_err(io("unix address"))?;
            let own = SocketAddr::from_abstract_name(format!("{addr}-peer").as_bytes())
                .map_err(io("unix address"))?;
            let sock = UnixDatagram::bind_addr(&own).map_err(io("bind unix socket"))?;
            sock.connect_addr(&parent).map_err(io("unix connect"))?;
            echo_loop(&sock, bytes)
        }
        PeerSpec::Udp { bytes, addr } => {
            let io = |what: &'static str| move |e| BenchError::io(what, e);
            let sock = UdpSocket::bind("127.0.0.1:0").map_err(io("bind udp"))?;
            sock.connect(addr.as_str()).map_err(io("udp connect"))?;
            echo_loop(&sock, bytes)
        }
    }
}

fn echo_loop(sock: &impl Datagram, bytes: usize) -> Result<(), BenchError> {
    let io = |what: &'static str| move |e| BenchError::io(what, e);
    sock.set_timeout(IDLE_TIMEOUT).map_err(io("timeout"))?;
    sock.send_buf(&[0u8; 8]).map_err(io("hello"))?;
    let mut buf = vec![0u8; bytes.max(8)];
    loop {
        let n = match sock.recv_buf(&mut buf) {
            Ok(n) => n,
            Err(e) if e.kind() == ErrorKind::Interrupted => continue,
            Err(e) if is_timeout(&e) => {
                return Err(BenchError::Peer("parent silent for 10 s".into()))
            }
            Err(e) => return Err(BenchError::io("recv", e)),
        };
        if n >= 8 && seq_of(&buf) == STOP {
            return Ok(());
        }
        sock.send_buf(&buf[..n]).map_err(io("send"))?;
    }
}

fn iox_peer<const W: usize>(prefix: &RunPrefix, waitset: bool) -> Result<(), BenchError> {
    let ports = RawPorts::<W>::open(prefix, false)?;
    let t0 = Instant::now();
    while !ports.connected() {
        if t0.elapsed() > HANDSHAKE {
            return Err(BenchError::Peer(
                "raw iceoryx2 parent did not connect".into(),
            ));
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    let ws = raw_waitset(waitset)?;
    let _attached = match &ws {
        Some(w) => Some(
            w.attach_notification(&ports.listener)
                .map_err(ix("waitset attach"))?,
        ),
        None => None,
    };
    loop {
        let Some(p) = raw_next(&ports, ws.as_ref(), IDLE_TIMEOUT)? else {
            return Err(BenchError::Peer("parent silent for 10 s".into()));
        };
        if p[0] == STOP {
            return Ok(());
        }
        ports.send(p)?;
        if waitset {
            ports.notifier.notify().map_err(ix("notify"))?;
        }
    }
}
