//! The seat file: what the launcher writes for each `--external` follower, so that a
//! controller in any language can take the seat without re-deriving the scenario's
//! discretisation or the services' limits (docs/formats.md#seat-file,
//! docs/seat-protocol.md).

use super::error::EmulatorError;
use super::shell::{heartbeat_period_ns, Role};
use super::ProcessArgs;
use crate::core::follower::SeatModel;
use crate::core::Follower;
use crate::ipc::{
    Channel, Command, Control, ControlKind, EventLimits, PubSubLimits, RunPrefix, SensorSample,
    ServiceNames, V2vPacket, WakeTarget, PROCESS_GATE, PROCESS_LAUNCHER, PROCESS_PLANT,
};
use iceoryx2::prelude::ZeroCopySend;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// `format` of every seat file.
pub const SEAT_FORMAT: &str = "platoon-emu seat";
/// `version` of the seat file written here; a reader refuses another.
pub const SEAT_VERSION: u32 = 1;

/// File name of follower `id`'s seat file in the run's `processes/` folder.
pub fn seat_file_name(id: usize) -> String {
    format!("seat-{id}.json")
}

/// The whole seat file.
#[derive(Debug, Clone, Serialize)]
pub struct SeatFile {
    /// Always [`SEAT_FORMAT`].
    pub format: &'static str,
    /// Always [`SEAT_VERSION`].
    pub version: u32,
    /// The run id: the first component of every service name.
    pub run_id: String,
    /// iceoryx2's `config.global.prefix` for the run (`<run id>.`).
    pub iceoryx2_prefix: String,
    /// The follower i whose seat this is.
    pub follower: usize,
    /// N.
    pub followers: usize,
    /// iceoryx2 node name of the seat (`vehicle-<i>`; also the report's `process`).
    pub node_name: String,
    /// The run's `processes/` folder, absolute: where `report` goes.
    pub run_dir: PathBuf,
    /// File name of the seat's report in `run_dir` (`vehicle-<i>.json`).
    pub report: String,
    /// Plant waits for every command each step (notify `wake/plant` with each command).
    pub lockstep: bool,
    /// `--busy-poll`: nobody sends wake-ups; the seat polls its subscribers (and sends none).
    pub busy_poll: bool,
    /// Real-time speed factor of the plant's clock.
    pub speed: f64,
    /// The launcher: when it no longer exists the seat stops.
    pub launcher_pid: Option<u32>,
    /// Time grid.
    pub timing: SeatTiming,
    /// Liveness rule.
    pub liveness: SeatLiveness,
    /// `Control::process` values of the other seats.
    pub process_ids: SeatProcessIds,
    /// `Control::kind` values.
    pub control_kinds: SeatControlKinds,
    /// Every service the seat opens, with its exact limits.
    pub services: SeatServices,
    /// The follower's control law, observers and initial packets at step 0.
    pub model: SeatModel,
}

/// The run's time grid, in the core's units.
#[derive(Debug, Clone, Serialize)]
pub struct SeatTiming {
    /// Run length (s).
    pub duration: f64,
    /// Plant step (s).
    pub plant_dt: f64,
    /// Control period T (s).
    pub control_dt: f64,
    /// Control steps per V2V beacon: the seat sends its packet at steps that are multiples.
    pub beacon_steps: u64,
    /// Freshness limit in beacon periods.
    pub stale_after: u64,
    /// Largest packet age in control steps that is fresh (`stale_after * beacon_steps`).
    pub fresh_age: u64,
    /// Last control step K (steps 0..=K).
    pub steps: u64,
}

/// The liveness rule as it applies to the seat.
#[derive(Debug, Clone, Serialize)]
pub struct SeatLiveness {
    /// A seat that has sent nothing for this long is lost; in lockstep also one that has not
    /// answered the current step within it (s).
    pub peer_timeout: f64,
    /// Heartbeat period: `min(peer_timeout / 4, 0.25)` (s).
    pub heartbeat: f64,
    /// How long the seat may wait for its counterparts before `Ready` (s).
    pub handshake_timeout: f64,
    /// How long a ready seat waits for `Start` (s).
    pub start_timeout: f64,
}

/// `Control::process` of the plant, the gate and the launcher.
#[derive(Debug, Clone, Serialize)]
pub struct SeatProcessIds {
    /// The plant.
    pub plant: u32,
    /// The gate.
    pub gate: u32,
    /// The launcher (from the launcher: everyone).
    pub launcher: u32,
}

/// `Control::kind` values.
#[derive(Debug, Clone, Serialize)]
pub struct SeatControlKinds {
    /// Process -> launcher: ports connected.
    pub ready: u32,
    /// Launcher -> all: begin.
    pub start: u32,
    /// Launcher -> all: stop.
    pub stop: u32,
    /// Process -> launcher: alive.
    pub heartbeat: u32,
    /// Process -> launcher: finished.
    pub done: u32,
    /// Launcher -> all: the process named is lost.
    pub lost: u32,
}

/// A publish-subscribe service the seat opens.
#[derive(Debug, Clone, Serialize)]
pub struct SeatPubSub {
    /// Full service name.
    pub name: String,
    /// `publish` or `subscribe`: the seat's side.
    pub side: &'static str,
    /// iceoryx2 payload type name (`platoon_emu::<Name>.v1`).
    pub payload: &'static str,
    /// Payload size in bytes (alignment 8).
    pub payload_size: usize,
    /// Payload alignment in bytes.
    pub payload_align: usize,
    /// Exact publishers.
    pub publishers: usize,
    /// Exact subscribers.
    pub subscribers: usize,
    /// Exact nodes.
    pub nodes: usize,
    /// Exact subscriber buffer (history 0, safe overflow on).
    pub buffer: usize,
}

/// A wake-up event the seat opens.
#[derive(Debug, Clone, Serialize)]
pub struct SeatEvent {
    /// Full service name.
    pub name: String,
    /// `listen` or `notify`: the seat's side.
    pub side: &'static str,
    /// Notifiers.
    pub notifiers: usize,
    /// Listeners.
    pub listeners: usize,
    /// Nodes (notifiers + listeners).
    pub nodes: usize,
}

/// Every service of the seat.
#[derive(Debug, Clone, Serialize)]
pub struct SeatServices {
    /// Plant -> seat samples.
    pub sensor: SeatPubSub,
    /// Seat -> plant commands.
    pub command: SeatPubSub,
    /// Seat -> gate V2V packets.
    pub v2v_up: SeatPubSub,
    /// Gate -> seat forwarded V2V packets.
    pub v2v_down: SeatPubSub,
    /// Launcher -> all control.
    pub control_down: SeatPubSub,
    /// Seat -> launcher control (Ready, Heartbeat, Done).
    pub control_up: SeatPubSub,
    /// The seat's own wake-up.
    pub wake: SeatEvent,
    /// Notified with each command in lockstep.
    pub wake_plant: SeatEvent,
    /// Notified with each V2V packet.
    pub wake_gate: SeatEvent,
    /// Notified with Ready and Done.
    pub wake_launcher: SeatEvent,
}

fn pubsub<T: ZeroCopySend>(name: String, side: &'static str, l: PubSubLimits) -> SeatPubSub {
    SeatPubSub {
        name,
        side,
        // SAFETY: reading the type name iceoryx2 records for `T` (pinned with `#[type_name]`
        // in ipc/packets.rs); the layout guarantee it asks for is checked there at compile
        // time.
        payload: unsafe { <T as ZeroCopySend>::type_name() },
        payload_size: std::mem::size_of::<T>(),
        payload_align: std::mem::align_of::<T>(),
        publishers: l.publishers,
        subscribers: l.subscribers,
        nodes: l.nodes,
        buffer: l.buffer,
    }
}

fn event(name: String, side: &'static str, l: EventLimits) -> SeatEvent {
    SeatEvent {
        name,
        side,
        notifiers: l.notifiers,
        listeners: l.listeners,
        nodes: l.nodes(),
    }
}

impl SeatFile {
    /// The seat file of follower `id` for the run the processes of `args` belong to, from
    /// the same `processes/scenario.toml` the `vehicle` binary would read.
    pub fn for_seat(args: &ProcessArgs, id: usize) -> Result<Self, EmulatorError> {
        let (scn, settings) = args.load().map_err(EmulatorError::RunScenario)?;
        let n = scn.followers();
        if id == 0 || id > n {
            return Err(EmulatorError::NotAFollower { id, followers: n });
        }
        let prefix = RunPrefix::new(&args.run_id).map_err(|source| EmulatorError::RunId {
            run_id: args.run_id.clone(),
            source,
        })?;
        let names = ServiceNames::new(prefix.clone(), n as u32);
        let i = id as u32;
        let s = |r: Result<_, _>| r.map(|name: iceoryx2::prelude::ServiceName| name.to_string());
        let wake = |t: WakeTarget, side| -> Result<SeatEvent, EmulatorError> {
            Ok(event(s(names.wake(t))?, side, t.limits(n)))
        };
        let services = SeatServices {
            sensor: pubsub::<SensorSample>(
                s(names.sensor(i))?,
                "subscribe",
                Channel::Sensor.limits(n),
            ),
            command: pubsub::<Command>(s(names.command(i))?, "publish", Channel::Command.limits(n)),
            v2v_up: pubsub::<V2vPacket>(s(names.v2v_up(i))?, "publish", Channel::V2vUp.limits(n)),
            v2v_down: pubsub::<V2vPacket>(
                s(names.v2v_down(i))?,
                "subscribe",
                Channel::V2vDown.limits(n),
            ),
            control_down: pubsub::<Control>(
                s(names.control_down())?,
                "subscribe",
                Channel::ControlDown.limits(n),
            ),
            control_up: pubsub::<Control>(
                s(names.control_up(i))?,
                "publish",
                Channel::ControlUp.limits(n),
            ),
            wake: wake(WakeTarget::Vehicle(i), "listen")?,
            wake_plant: wake(WakeTarget::Plant, "notify")?,
            wake_gate: wake(WakeTarget::Gate, "notify")?,
            wake_launcher: wake(WakeTarget::Launcher, "notify")?,
        };
        let role = Role::Vehicle(id);
        let t = scn.timing;
        Ok(Self {
            format: SEAT_FORMAT,
            version: SEAT_VERSION,
            run_id: args.run_id.clone(),
            iceoryx2_prefix: prefix.file_prefix(),
            follower: id,
            followers: n,
            node_name: role.name(),
            // Absolute: the seat may run from another folder than the launcher.
            run_dir: std::path::absolute(&args.run_dir)
                .map_err(|e| EmulatorError::io("resolving", &args.run_dir, e))?,
            report: format!("{}.json", role.name()),
            lockstep: args.lockstep,
            busy_poll: args.busy_poll,
            speed: args.speed,
            launcher_pid: args.launcher_pid,
            timing: SeatTiming {
                duration: t.duration,
                plant_dt: t.plant_dt,
                control_dt: t.control_dt,
                beacon_steps: t.beacon_steps,
                stale_after: t.stale_after,
                fresh_age: t.fresh_age(),
                steps: t.steps,
            },
            liveness: SeatLiveness {
                peer_timeout: settings.peer_timeout,
                heartbeat: heartbeat_period_ns(settings.peer_timeout) as f64 / 1e9,
                handshake_timeout: super::HANDSHAKE_TIMEOUT.as_secs_f64(),
                start_timeout: super::START_TIMEOUT.as_secs_f64(),
            },
            process_ids: SeatProcessIds {
                plant: PROCESS_PLANT,
                gate: PROCESS_GATE,
                launcher: PROCESS_LAUNCHER,
            },
            control_kinds: SeatControlKinds {
                ready: ControlKind::Ready as u32,
                start: ControlKind::Start as u32,
                stop: ControlKind::Stop as u32,
                heartbeat: ControlKind::Heartbeat as u32,
                done: ControlKind::Done as u32,
                lost: ControlKind::Lost as u32,
            },
            services,
            model: Follower::new(&scn, id).seat_model(),
        })
    }

    /// Writes `seat-<i>.json` into the run's `processes/` folder, whole or not at all (a
    /// temporary file renamed into place, so a controller polling for it never reads half).
    pub fn write(&self, run_dir: &Path) -> Result<PathBuf, EmulatorError> {
        let name = seat_file_name(self.follower);
        let path = run_dir.join(&name);
        let tmp = run_dir.join(format!(".{name}.tmp"));
        let text = serde_json::to_string_pretty(self).map_err(|e| EmulatorError::Io {
            what: format!("encoding {}", path.display()),
            source: e.into(),
        })?;
        std::fs::write(&tmp, text + "\n").map_err(|e| EmulatorError::io("writing", &tmp, e))?;
        std::fs::rename(&tmp, &path).map_err(|e| EmulatorError::io("writing", &path, e))?;
        Ok(path)
    }
}

#[cfg(test)]
mod tests {
    use crate::config::load_scenario;
    use crate::core::{Follower, Strategy};
    use std::path::Path;

    #[test]
    fn seat_model_is_what_the_follower_runs() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/thesis_case1.toml");
        let scn = load_scenario(&path).unwrap_or_else(|e| panic!("{e}"));
        let m = Follower::new(&scn, 2).seat_model();
        let d = scn.control_discrete(2);
        assert_eq!(m.own.phi[0][1], d.phi[(0, 1)]);
        assert_eq!(m.own.gamma[2], d.gamma[2]);
        assert_eq!(m.strategy, Strategy::Observer);
        assert_eq!(
            (m.u_min, m.u_max),
            (None, None),
            "unbounded, which JSON cannot hold"
        );
        // plf: follower 2 hears the leader and follower 1, leader first.
        let who: Vec<_> = m
            .neighbours
            .iter()
            .map(|n| (n.source, n.weight, n.propagation))
            .collect();
        assert_eq!(who, vec![(0, 1.0, "leader"), (1, 1.0, "follower")]);
        assert_eq!(m.neighbours[0].gamma, [0.0; 3]);
        assert_eq!(m.neighbours[1].initial_packet.state, [-7.0, 15.0, 0.0]);
        assert_eq!(m.predecessor_slot, Some(1));
        let radar = m
            .radar_observer
            .unwrap_or_else(|| panic!("observer strategy"));
        assert_eq!(radar.initial_state, [-7.0, 15.0, 0.0]);
        assert_eq!(m.initial_prediction, [-15.0, 15.0, 0.0]);
    }
}
