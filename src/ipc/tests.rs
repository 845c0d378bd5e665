//! Tests of the ipc module (each test uses its own prefix and a [`CleanupGuard`]).

use super::*;
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::time::Duration;

const T: Duration = Duration::from_secs(10);

/// A failure of the ipc layer or of a test's own machinery (a thread, a timeout).
type TestError = Box<dyn std::error::Error + Send + Sync>;

type R = Result<(), TestError>;

fn fresh(followers: u32) -> (CleanupGuard, ServiceNames) {
    let prefix = RunPrefix::unique();
    (
        CleanupGuard::new(prefix.clone()),
        ServiceNames::new(prefix, followers),
    )
}

/// Independent scan (not via `list_prefix_files`): every path under /dev/shm and
/// /tmp/iceoryx2 whose path contains the run's file prefix `<id>.`.
fn scan(prefix: &RunPrefix) -> Vec<PathBuf> {
    fn walk(dir: &Path, needle: &str, out: &mut Vec<PathBuf>) {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return;
        };
        for e in entries.flatten() {
            let p = e.path();
            if p.to_string_lossy().contains(needle) {
                out.push(p.clone());
            }
            if e.file_type().map(|t| t.is_dir()).unwrap_or(false) {
                walk(&p, needle, out);
            }
        }
    }
    let mut out = Vec::new();
    walk(Path::new(SHM_DIR), &prefix.file_prefix(), &mut out);
    walk(Path::new("/tmp/iceoryx2"), &prefix.file_prefix(), &mut out);
    out
}

/// One packet from a sender thread to a receiver thread (own node each), woken by an event.
fn round_trip<P>(
    names: &ServiceNames,
    value: P,
    tx: fn(&RunNode) -> Result<Sender<P>, IpcError>,
    rx: fn(&RunNode) -> Result<Receiver<P>, IpcError>,
) -> Result<P, TestError>
where
    P: std::fmt::Debug + Copy + Send + iceoryx2::prelude::ZeroCopySend + 'static,
{
    let rx_names = names.clone();
    let receiver = std::thread::spawn(move || -> Result<P, TestError> {
        let node = RunNode::new(rx_names, "rx")?;
        let r = rx(&node)?;
        let wake = node.wake_listener(WakeTarget::Launcher)?;
        r.wait_for_publishers(1, T)?;
        let ws = new_waitset()?;
        let timer = TimerFd::new()?;
        let mut waiter = Waiter::blocking(&ws, &[&wake], Some(&timer))?;
        waiter.set_deadline(monotonic_ns() + 10_000_000_000)?;
        loop {
            let w = waiter.wait()?;
            if let Some(v) = r.latest()? {
                return Ok(v);
            }
            if w.deadline_reached || w.terminate {
                return Err(TestError::from("receiver timed out"));
            }
        }
    });
    let node = RunNode::new(names.clone(), "tx")?;
    let s = tx(&node)?;
    let notify = node.wake_notifier(WakeTarget::Launcher)?;
    s.wait_for_subscribers(1, T)?;
    notify.wait_for_listeners(1, T)?;
    let receivers = s.send(value)?;
    assert_eq!(receivers, 1, "sample delivered to one subscriber");
    notify.notify()?;
    receiver
        .join()
        .map_err(|_| TestError::from("receiver thread panicked"))?
}

#[test]
fn round_trip_every_packet_type() -> R {
    let (_g, names) = fresh(3);
    let s = SensorSample {
        step: 7,
        sim_time: 0.07,
        sent_ns: monotonic_ns(),
        vehicle: 2,
        radar_valid: 1,
        y: [1.0, -2.5, 3.25],
        y_len: 3,
        _pad: 0,
        radar: [10.5, -0.25],
    };
    assert_eq!(
        round_trip(&names, s, |n| n.sensor_sender(2), |n| n.sensor_receiver(2))?,
        s
    );
    let c = Command {
        vehicle: 3,
        step: 9,
        u: -0.5,
        sample_sent_ns: 11,
        sent_ns: 12,
        ..Command::default()
    };
    assert_eq!(
        round_trip(
            &names,
            c,
            |n| n.command_sender(3),
            |n| n.command_receiver(3)
        )?,
        c
    );
    let v = V2vPacket {
        sender: 0,
        step: 5,
        state: [100.0, 20.0, 0.5],
        u: 0.5,
        sent_ns: 13,
        ..V2vPacket::default()
    };
    assert_eq!(
        round_trip(&names, v, |n| n.v2v_up_sender(0), |n| n.v2v_up_receiver(0))?,
        v
    );
    let v1 = V2vPacket { sender: 2, ..v };
    assert_eq!(
        round_trip(
            &names,
            v1,
            |n| n.v2v_down_sender(1),
            |n| n.v2v_down_receiver(1)
        )?,
        v1
    );
    let k = Control::new(ControlKind::Ready, PROCESS_GATE, 0, 14);
    let got = round_trip(
        &names,
        k,
        |n| n.control_up_sender(PROCESS_GATE),
        |n| n.control_up_receiver(PROCESS_GATE),
    )?;
    assert_eq!(got, k);
    assert_eq!(got.kind(), Some(ControlKind::Ready));
    let k = Control::new(ControlKind::Start, PROCESS_LAUNCHER, 0, 15);
    let got = round_trip(
        &names,
        k,
        |n| n.control_down_sender(),
        |n| n.control_down_receiver(),
    )?;
    assert_eq!(got.kind(), Some(ControlKind::Start));
    assert_eq!(ControlKind::from_u32(99), None);
    Ok(())
}

#[test]
fn every_channel_has_one_publisher() -> R {
    let (_g, names) = fresh(2);
    let a = RunNode::new(names.clone(), "a")?;
    let forger = RunNode::new(names.clone(), "forger")?;
    let _s = a.sensor_sender(1)?;
    let _d = a.control_down_sender()?;
    let _u = a.control_up_sender(PROCESS_PLANT)?;
    assert!(forger.sensor_sender(1).is_err(), "second sensor publisher");
    assert!(
        forger.control_down_sender().is_err(),
        "forged Stop publisher"
    );
    assert!(
        forger.control_up_sender(PROCESS_PLANT).is_err(),
        "forged Done publisher"
    );
    // another process's own channel is a different service
    assert!(forger.control_up_sender(PROCESS_GATE).is_ok());
    Ok(())
}

#[test]
fn a_service_made_by_someone_else_is_refused() -> R {
    let (_g, names) = fresh(1);
    let other = RunNode::new(names.clone(), "other")?;
    let name = names.command(1)?;
    // created first with room for two publishers: joining it would let a forger in
    let _service = other
        .node()
        .service_builder(&name)
        .publish_subscribe::<Command>()
        .history_size(0)
        .enable_safe_overflow(true)
        .subscriber_max_buffer_size(4)
        .max_publishers(2)
        .max_subscribers(2)
        .max_nodes(4)
        .create();
    assert!(_service.is_ok(), "creating the foreign service");
    let ours = RunNode::new(names, "ours")?;
    match ours.command_receiver(1) {
        Err(IpcError::ForeignService { found, .. }) => assert!(found.contains('2'), "{found}"),
        other => panic!("expected ForeignService, got {other:?}"),
    }
    Ok(())
}

#[test]
fn indices_are_checked() {
    let (_g, names) = fresh(2);
    assert!(names.sensor(0).is_err());
    assert!(names.sensor(3).is_err());
    assert!(names.sensor(2).is_ok());
    assert!(names.v2v_up(0).is_ok());
    assert!(names.v2v_up(3).is_err());
    assert!(names.wake(WakeTarget::Vehicle(0)).is_err());
    assert!(RunPrefix::new("").is_err());
    assert!(RunPrefix::new("a/b").is_err());
    assert!(RunPrefix::new("pe_ok-1_").is_ok());
    assert!(
        RunPrefix::new("a.b").is_err(),
        "the separator cannot occur in an id"
    );
    assert!(RunPrefix::new(&"x".repeat(RunPrefix::MAX_LEN)).is_ok());
    assert!(RunPrefix::new(&"x".repeat(RunPrefix::MAX_LEN + 1)).is_err());
}

/// Names as iceoryx2 0.10 gives them (taken from a run of `platoon run --run-id X`).
const ICEORYX2_NAMES: &[&str] = &[
    "X.0354a209029e7d094a819e2d4030ea331e6caaf0_1188422858377062944615434297541.data",
    "X.0354a209029e7d094a819e2d4030ea331e6caaf0_1188422858377062944615434297541.dynamic",
    "X.33c1ac61b54bf6edd0a0a8390f0c2fd7cf74d745_316913073244064034845982990543.event_mgmt",
    "X.0354a209029e7d094a819e2d4030ea331e6caaf0_1188422858377062944615434297541_316913073244064034845982990543.connection",
    "X.33c1ac61b54bf6edd0a0a8390f0c2fd7cf74d745_node.0_10_0.global_mgmt",
    "X.316913070756788117274231840965.event",
    "X.316913070756788117274231840965.port_tag",
    "X.7ba0ccba9537a51e0365b029f06b633f1dd29d87.service_tag",
    "X.7ba0ccba9537a51e0365b029f06b633f1dd29d87.service",
    "X.node.details",
    "X.316913070756788117274231840965.node_monitor",
    "X.316913070756788117274231840965.node_monitor_context",
    "X.316913070756788117274231840965.node_monitor_owner_lock",
];

#[test]
fn file_names_belong_to_exactly_one_run() -> R {
    let x = RunPrefix::new("X")?;
    let x1 = RunPrefix::new("X1")?;
    for name in ICEORYX2_NAMES {
        assert_eq!(x.classify(name), Some(RunFile::Iceoryx2), "{name}");
        assert_eq!(x1.classify(name), None, "{name}");
        assert_eq!(
            RunPrefix::of_file_name(name),
            Some((x.clone(), RunFile::Iceoryx2))
        );
        let of_x1 = name.replacen("X.", "X1.", 1);
        assert_eq!(x.classify(&of_x1), None, "{of_x1} is X1's, not X's");
    }
    assert_eq!(x.classify("X.run.lock"), Some(RunFile::Lock));
    assert_eq!(x.lock_path(), Path::new("/dev/shm/X.run.lock"));
    // similar names that neither iceoryx2 nor the project gives
    for other in [
        "X.notes.txt",
        "X.data",
        "X..data",
        "X.a b.data",
        "X.run.lock.bak",
        "X.0_node.global_mgmt",
        "X.abc.global_mgmt",
    ] {
        assert_eq!(x.classify(other), Some(RunFile::Other), "{other}");
    }
    for foreign in ["X_not_ours", "X", "X1.node.details", "Xnode.details"] {
        assert_eq!(x.classify(foreign), None, "{foreign}");
    }
    // iceoryx2's default prefix `iox2_` never yields a run of ours
    for name in [
        "iox2_0354a209029e7d094a819e2d4030ea331e6caaf0_1188422858377062944615434297541.data",
        "iox2_33c1ac61b54bf6edd0a0a8390f0c2fd7cf74d745_node.0_10_0.global_mgmt",
        "iox2_node.details",
    ] {
        let kind = RunPrefix::of_file_name(name).map(|(_, k)| k);
        assert!(
            matches!(kind, None | Some(RunFile::Other)),
            "{name}: {kind:?}"
        );
    }
    Ok(())
}

#[test]
fn prefixes_are_isolated() -> R {
    let (ga, a) = fresh(1);
    let (gb, b) = fresh(1);
    let na = RunNode::new(a, "a")?;
    let nb = RunNode::new(b, "b")?;
    let tx = na.sensor_sender(1)?;
    let rx_a = na.sensor_receiver(1)?;
    let rx_b = nb.sensor_receiver(1)?;
    assert_eq!(
        tx.subscribers(),
        1,
        "only run A's subscriber is visible to A"
    );
    assert_eq!(rx_b.publishers(), 0, "run B sees no publisher of run A");
    tx.send(SensorSample::default())?;
    assert!(rx_a.receive()?.is_some());
    assert!(rx_b.receive()?.is_none());
    let fa = list_prefix_files(ga.prefix())?;
    let fb = list_prefix_files(gb.prefix())?;
    assert!(!fa.is_empty() && !fb.is_empty());
    assert!(fa
        .iter()
        .all(|p| !p.to_string_lossy().contains(&gb.prefix().file_prefix())));
    // B's node list does not contain A's node
    let mut alive = 0;
    iceoryx2::node::Node::<Svc>::list(&run_config(gb.prefix())?, |_| {
        alive += 1;
        iceoryx2::prelude::CallbackProgression::Continue
    })
    .map_err(IpcError::from)?;
    assert_eq!(alive, 1);
    Ok(())
}

#[test]
fn cleanup_leaves_nothing() -> R {
    let (g, names) = fresh(2);
    {
        let n = RunNode::new(names, "c")?;
        let _s = n.sensor_sender(1)?;
        let _r = n.sensor_receiver(1)?;
        let _l = n.wake_listener(WakeTarget::Vehicle(2))?;
        let _t = n.wake_notifier(WakeTarget::Vehicle(2))?;
        let _u = n.control_up_sender(PROCESS_PLANT)?;
        assert!(scan(g.prefix()).len() > 5, "the run created files");
        assert_eq!(list_prefix_files(g.prefix())?.len(), scan(g.prefix()).len());
    }
    // iceoryx2 leaves the global_mgmt file behind after a clean shutdown
    let left = scan(g.prefix());
    assert!(
        left.iter()
            .any(|p| p.to_string_lossy().ends_with("global_mgmt")),
        "{left:?}"
    );
    assert!(remove_prefix_files(g.prefix())? >= 1);
    assert_eq!(scan(g.prefix()), Vec::<PathBuf>::new());
    assert!(list_prefix_files(g.prefix())?.is_empty());
    Ok(())
}

#[test]
fn run_files_are_owner_only() -> R {
    let (g, names) = fresh(1);
    let n = RunNode::new(names, "m")?;
    let _s = n.v2v_down_sender(1)?;
    let _r = n.v2v_down_receiver(1)?;
    let _l = n.wake_listener(WakeTarget::Gate)?;
    let _t = n.wake_notifier(WakeTarget::Gate)?;
    restrict_file_modes(g.prefix())?;
    let files = list_prefix_files(g.prefix())?;
    assert!(!files.is_empty());
    let mut checked: Vec<PathBuf> = files.clone();
    checked.extend(
        files
            .iter()
            .filter_map(|f| f.parent())
            .filter(|d| {
                // per-node directories (named by node id)
                d.parent().is_some_and(|pp| pp.ends_with("nodes"))
            })
            .map(Path::to_path_buf),
    );
    for p in checked {
        let mode = std::fs::symlink_metadata(&p)
            .map_err(|e| IpcError::Io {
                path: p.display().to_string(),
                source: e,
            })?
            .permissions()
            .mode();
        assert_eq!(
            mode & 0o077,
            0,
            "{} has mode {:o}",
            p.display(),
            mode & 0o7777
        );
    }
    // still usable after the chmod
    _s.send(V2vPacket::default())?;
    assert!(_r.receive()?.is_some());
    Ok(())
}

#[test]
fn timer_returns_at_absolute_deadline() -> R {
    let (_g, names) = fresh(1);
    let n = RunNode::new(names, "t")?;
    let l = n.wake_listener(WakeTarget::Plant)?;
    let ws = new_waitset()?;
    let timer = TimerFd::new()?;
    let mut w = Waiter::blocking(&ws, &[&l], Some(&timer))?;
    for offset_ns in [300_000u64, 2_500_000, 0] {
        let deadline = monotonic_ns() + offset_ns;
        w.set_deadline(deadline)?;
        let wake = loop {
            let wake = w.wait()?;
            if wake.deadline_reached || wake.terminate {
                break wake;
            }
        };
        let now = monotonic_ns();
        assert!(wake.deadline_reached, "{wake:?}");
        assert!(
            now >= deadline,
            "returned {} ns before the deadline",
            deadline - now
        );
        assert_eq!(w.deadline(), None);
    }
    // a notification wakes before a far deadline
    let notify = n.wake_notifier(WakeTarget::Plant)?;
    let far = monotonic_ns() + 5_000_000_000;
    w.set_deadline(far)?;
    notify.notify()?;
    let wake = w.wait()?;
    assert!(wake.notified && !wake.deadline_reached, "{wake:?}");
    assert!(monotonic_ns() < far);
    assert_eq!(l.drain()?, 0, "waiter drained the listener");
    // busy mode: deadline only
    let rx = n.sensor_receiver(1)?;
    let mut b = Waiter::busy(&[&rx as &dyn Pollable]);
    let deadline = monotonic_ns() + 200_000;
    b.set_deadline(deadline)?;
    let wake = b.wait()?;
    assert!(wake.deadline_reached && monotonic_ns() >= deadline);
    let tx = n.sensor_sender(1)?;
    tx.send(SensorSample::default())?;
    b.set_deadline(monotonic_ns() + 5_000_000_000)?;
    assert!(b.wait()?.notified);
    assert_eq!(rx.drain(|_| {})?, 1);
    let mut empty = Waiter::busy(&[]);
    assert!(matches!(empty.wait(), Err(IpcError::NothingToWaitOn)));
    Ok(())
}

/// A waiter watching its channels wakes for a notification with samples, and not again for
/// it once the samples are taken: the next wait sleeps until its deadline.
#[test]
fn watching_waiter_wakes_once_per_notification() -> R {
    let (_g, names) = fresh(1);
    let n = RunNode::new(names, "w")?;
    let l = n.wake_listener(WakeTarget::Vehicle(1))?;
    let notify = n.wake_notifier(WakeTarget::Vehicle(1))?;
    let rx = n.sensor_receiver(1)?;
    let tx = n.sensor_sender(1)?;
    let ws = new_waitset()?;
    let timer = TimerFd::new()?;
    let mut w = Waiter::blocking(&ws, &[&l], Some(&timer))?.watching(&[&rx as &dyn Pollable]);
    for round in 0..3 {
        tx.send(SensorSample {
            step: round,
            ..SensorSample::default()
        })?;
        notify.notify()?;
        w.set_deadline(monotonic_ns() + 5_000_000_000)?;
        let wake = w.wait()?;
        assert!(wake.notified && !wake.deadline_reached, "{wake:?}");
        assert_eq!(rx.drain(|_| {})?, 1);
        // The notification is consumed by the next wait, which then sleeps to its deadline.
        let deadline = monotonic_ns() + 3_000_000;
        w.set_deadline(deadline)?;
        let wake = w.wait()?;
        assert!(wake.deadline_reached && !wake.notified, "{wake:?}");
        assert!(monotonic_ns() >= deadline);
    }
    // Samples published without a notification (a notifier that skipped its socket write,
    // the iceoryx2 race) are still seen before the waiter blocks.
    tx.send(SensorSample::default())?;
    w.set_deadline(monotonic_ns() + 5_000_000_000)?;
    let started = monotonic_ns();
    assert!(w.wait()?.notified);
    assert!(monotonic_ns() - started < 1_000_000_000);
    assert_eq!(rx.drain(|_| {})?, 1);
    // An unchanged deadline keeps the armed timer: it still ends the wait.
    let deadline = monotonic_ns() + 2_000_000;
    w.set_deadline(deadline)?;
    w.set_deadline(deadline)?;
    let wake = w.wait()?;
    assert!(
        wake.deadline_reached && monotonic_ns() >= deadline,
        "{wake:?}"
    );
    Ok(())
}

/// The sleeping waiter returns at (not before) its absolute deadline and needs one.
#[test]
fn sleeping_waiter_returns_at_its_deadline() -> R {
    let mut w = Waiter::sleeping();
    assert!(matches!(w.wait(), Err(IpcError::NothingToWaitOn)));
    for offset_ns in [0u64, 300_000, 2_000_000] {
        let deadline = monotonic_ns() + offset_ns;
        w.set_deadline(deadline)?;
        let wake = w.wait()?;
        assert!(wake.deadline_reached, "{wake:?}");
        assert!(monotonic_ns() >= deadline);
        assert_eq!(w.deadline(), None);
    }
    Ok(())
}

#[test]
fn handshake_waits_for_counterparts() -> R {
    let (_g, names) = fresh(2);
    let n = RunNode::new(names.clone(), "h")?;
    let tx = n.sensor_sender(2)?;
    let notify = n.wake_notifier(WakeTarget::Vehicle(2))?;
    match tx.wait_for_subscribers(1, Duration::from_millis(20)) {
        Err(IpcError::HandshakeTimeout {
            expected: 1,
            got: 0,
            ..
        }) => {}
        other => panic!("expected a handshake timeout, got {other:?}"),
    }
    let (done_tx, done_rx) = std::sync::mpsc::channel::<()>();
    let t = std::thread::spawn(move || -> R {
        std::thread::sleep(Duration::from_millis(30));
        let n = RunNode::new(names, "h2")?;
        let _r = n.sensor_receiver(2)?;
        let _l = n.wake_listener(WakeTarget::Vehicle(2))?;
        // keep the ports until the main thread has seen them
        let _ = done_rx.recv_timeout(T);
        Ok(())
    });
    tx.wait_for_subscribers(1, T)?;
    notify.wait_for_listeners(1, T)?;
    assert_eq!(tx.subscribers(), 1);
    let _ = done_tx.send(());
    t.join().map_err(|_| TestError::from("thread panicked"))??;
    Ok(())
}

#[test]
fn ports_for_100_followers() -> R {
    let (_g, names) = fresh(100);
    let plant = RunNode::new(names.clone(), "plant")?;
    let gate = RunNode::new(names, "gate")?;
    let mut keep_s = Vec::new();
    let mut keep_c = Vec::new();
    let mut keep_n = Vec::new();
    let mut keep_u = Vec::new();
    let mut keep_d = Vec::new();
    let _leader = plant.v2v_up_sender(0)?;
    let _leader_rx = gate.v2v_up_receiver(0)?;
    for i in 1..=100 {
        keep_s.push(plant.sensor_sender(i)?);
        keep_c.push(plant.command_receiver(i)?);
        keep_n.push(plant.wake_notifier(WakeTarget::Vehicle(i))?);
        keep_n.push(gate.wake_notifier(WakeTarget::Vehicle(i))?);
        keep_u.push(gate.v2v_up_receiver(i)?);
        keep_d.push(gate.v2v_down_sender(i)?);
    }
    let _pw = plant.wake_listener(WakeTarget::Plant)?;
    let _gw = gate.wake_listener(WakeTarget::Gate)?;
    let _gn = plant.wake_notifier(WakeTarget::Gate)?;
    // every follower's notifiers fit on the shared wake events
    let mut many = Vec::new();
    let mut many_up = Vec::new();
    for i in 1..=100 {
        many.push(gate.wake_notifier(WakeTarget::Plant)?);
        many_up.push(gate.control_up_sender(i)?);
    }
    assert_eq!(keep_s.len(), 100);
    Ok(())
}

fn test_name(f: &str) -> String {
    // libtest names omit the crate: "<crate>::ipc::tests" -> "ipc::tests::<f>"
    let module = module_path!();
    let module = module.split_once("::").map_or(module, |(_, rest)| rest);
    format!("{module}::{f}")
}

const DEAD_ENV: &str = "PE_IPC_TEST_DEAD_NODE";

#[test]
fn dead_node_is_cleaned_up() -> R {
    if let Ok(prefix) = std::env::var(DEAD_ENV) {
        // child: hold a publisher until SIGKILLed
        let n = RunNode::new(ServiceNames::new(RunPrefix::new(&prefix)?, 1), "doomed")?;
        let _p = n.sensor_sender(1)?;
        std::thread::sleep(Duration::from_secs(30));
        return Ok(());
    }
    let (g, names) = fresh(1);
    let n = RunNode::new(names, "survivor")?;
    let rx = n.sensor_receiver(1)?;
    let exe = std::env::current_exe().map_err(|e| IpcError::Io {
        path: "current_exe".into(),
        source: e,
    })?;
    let name = test_name("dead_node_is_cleaned_up");
    let mut child = std::process::Command::new(exe)
        .args([name.as_str(), "--exact", "--test-threads=1"])
        .env(DEAD_ENV, g.prefix().as_str())
        .stdout(std::process::Stdio::null())
        .spawn()
        .map_err(|e| IpcError::Io {
            path: "spawn".into(),
            source: e,
        })?;
    let waited = rx.wait_for_publishers(1, T);
    let _ = child.kill(); // SIGKILL
    let _ = child.wait();
    waited?;
    assert_eq!(rx.publishers(), 1, "a dead node keeps its port slot");
    let report = cleanup_dead_nodes(g.prefix())?;
    assert_eq!(report.cleaned, 1, "{report:?}");
    assert_eq!(report.alive, 1, "{report:?}");
    assert_eq!(rx.publishers(), 0, "slot released");
    Ok(())
}

#[test]
fn run_lock_is_exclusive_and_removes_its_file() -> R {
    let (g, _) = fresh(1);
    let path = g.prefix().lock_path();
    let TryLock::Acquired(lock) = RunLock::try_acquire(g.prefix())? else {
        return Err("a fresh lock is free".into());
    };
    assert_eq!(lock.path(), path);
    assert_eq!(lock_holder_pid(&path), Some(std::process::id()));
    let mode = std::fs::metadata(&path)?.permissions().mode() & 0o777;
    assert_eq!(mode, 0o600);
    // a second open file description conflicts, also in the same process
    match RunLock::try_acquire(g.prefix())? {
        TryLock::Held { pid } => assert_eq!(pid, Some(std::process::id())),
        TryLock::Acquired(_) => return Err("the lock was taken twice".into()),
    }
    assert!(list_prefix_files(g.prefix())?.contains(&path));
    assert!(
        prefixes_on_disk(&["pe"])?.contains(g.prefix()),
        "a run is found by its lock file alone"
    );
    let mut tally = StaleCleanup::default();
    tally.clean_run(g.prefix())?;
    assert_eq!(tally.removed_files, 0);
    assert_eq!(
        tally.live_runs,
        vec![LiveRun {
            run_id: g.prefix().as_str().to_string(),
            why: Liveness::Locked {
                pid: Some(std::process::id())
            },
        }]
    );
    assert!(path.exists(), "a clean-up leaves a held lock alone");
    assert_eq!(
        remove_prefix_files(g.prefix())?,
        0,
        "the lock file is its holder's"
    );
    assert!(path.exists());
    drop(lock);
    assert!(!path.exists(), "released with its file");
    // a lock file left by a dead holder is free: taken, rewritten with our PID
    std::fs::write(&path, "999999999\n")?;
    let TryLock::Acquired(lock) = RunLock::try_acquire(g.prefix())? else {
        return Err("a dead holder's lock is free".into());
    };
    assert_eq!(lock_holder_pid(&path), Some(std::process::id()));
    drop(lock);
    assert!(!path.exists());
    Ok(())
}
