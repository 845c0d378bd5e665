//! The attack rules of a scenario (`[[attack.rule]]`, docs/attacks.md) as descriptions: what
//! each does, when and where. The network model ([`super::network::AttackGate`]) applies them;
//! the scenario holds them.

use super::attack::{DosSchedule, DosWindow};
use super::model::TIME_TOLERANCE;
use super::rng::{mix, unit};
use nalgebra::Vector3;
use serde::Serialize;

/// The kinds of attack rule.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum RuleKind {
    /// Withhold.
    Dos,
    /// Deliver later by a fixed delay plus seeded jitter.
    Delay,
    /// Hold and release in order after the window.
    Queue,
    /// Replace by the sender's packet of `lag` earlier.
    Replay,
    /// Alter the state and input.
    Fdi,
    /// Gilbert-Elliott loss.
    BurstLoss,
    /// The network's own delay on every link.
    Latency,
}

impl RuleKind {
    /// Every kind, in the order of `trajectory.csv`'s kind columns.
    pub const ALL: [RuleKind; 7] = [
        RuleKind::Dos,
        RuleKind::Delay,
        RuleKind::Queue,
        RuleKind::Replay,
        RuleKind::Fdi,
        RuleKind::BurstLoss,
        RuleKind::Latency,
    ];

    /// Its bit in a follower's set of acting kinds (`FollowerRow::kinds`).
    pub fn bit(self) -> u8 {
        1 << (self as u8)
    }

    /// The name in scenario files and outputs.
    pub fn name(self) -> &'static str {
        match self {
            RuleKind::Dos => "dos",
            RuleKind::Delay => "delay",
            RuleKind::Queue => "queue",
            RuleKind::Replay => "replay",
            RuleKind::Fdi => "fdi",
            RuleKind::BurstLoss => "burst_loss",
            RuleKind::Latency => "latency",
        }
    }

    /// What its counter in `summary.json` counts.
    pub fn counted(self) -> &'static str {
        match self {
            RuleKind::Dos => "withheld",
            RuleKind::Delay | RuleKind::Latency => "delayed",
            RuleKind::Queue => "queued",
            RuleKind::Replay => "replayed",
            RuleKind::Fdi => "altered",
            RuleKind::BurstLoss => "lost",
        }
    }
}

/// Gilbert-Elliott two-state loss chain: at each send step of a link the chain first moves
/// (good to bad with `p_good_bad`, bad to good with `p_bad_good`), then the packet is lost
/// with the new state's loss probability. It starts good.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GilbertElliott {
    /// Good to bad transition probability per send step.
    pub p_good_bad: f64,
    /// Bad to good transition probability per send step.
    pub p_bad_good: f64,
    /// Loss probability in the good state.
    pub loss_good: f64,
    /// Loss probability in the bad state.
    pub loss_bad: f64,
}

impl GilbertElliott {
    /// The chain's state after the packet of send step `step` moved it from `bad` (one draw
    /// of the link's hash `link` and the step).
    pub fn moved(&self, bad: bool, link: u64, step: u64) -> bool {
        let u = unit(mix(link ^ step));
        if bad {
            u >= self.p_bad_good
        } else {
            u < self.p_good_bad
        }
    }

    /// Whether the packet of send step `step` is lost with the chain in state `bad` (the
    /// packet's draw after the move's: the same in every engine and in the exposure).
    pub fn loses(&self, bad: bool, link: u64, step: u64) -> bool {
        let p = if bad { self.loss_bad } else { self.loss_good };
        // A draw in [0, 1) decides nothing at p <= 0 or p >= 1 (the defaults): skip it.
        if p <= 0.0 || p >= 1.0 {
            return p >= 1.0;
        }
        unit(mix(mix(link ^ step))) < p
    }
}

/// The hash of a rule's draws on the link `from -> to`: per packet one more [`mix`] with the
/// send step gives its draw, the same in every engine.
pub fn link_hash(seed: u64, from: usize, to: usize) -> u64 {
    let mut h = mix(seed ^ 0x6A09_E667_F3BC_C908);
    h = mix(h ^ from as u64);
    mix(h ^ (to as u64).rotate_left(32))
}

/// What a rule does to a packet it applies to.
#[derive(Debug, Clone, PartialEq)]
pub enum RuleAction {
    /// Withhold.
    Dos,
    /// Deliver `delay + u jitter` seconds later (u uniform in [0, 1), seeded per packet).
    Delay {
        /// Fixed delay (s).
        delay: f64,
        /// Largest extra delay (s).
        jitter: f64,
    },
    /// Hold until the step after the window's end.
    Queue,
    /// Forward the sender's genuine packet of `lag` seconds earlier, stamped with the send step.
    Replay {
        /// Age of the replayed packet (s).
        lag: f64,
    },
    /// Add `bias + ramp (t - window start)` to the state and `u_bias` to the input.
    Fdi {
        /// State offset `[dp, dv, da]`.
        bias: Vector3<f64>,
        /// Input offset.
        u_bias: f64,
        /// State offset growth per second since the window's start.
        ramp: Vector3<f64>,
    },
    /// Gilbert-Elliott loss.
    BurstLoss(GilbertElliott),
    /// The network's delay: `base + u jitter` seconds, always on.
    Latency {
        /// Fixed delay (s).
        base: f64,
        /// Largest extra delay (s).
        jitter: f64,
    },
}

impl RuleAction {
    /// The rule's kind.
    pub fn kind(&self) -> RuleKind {
        match self {
            RuleAction::Dos => RuleKind::Dos,
            RuleAction::Delay { .. } => RuleKind::Delay,
            RuleAction::Queue => RuleKind::Queue,
            RuleAction::Replay { .. } => RuleKind::Replay,
            RuleAction::Fdi { .. } => RuleKind::Fdi,
            RuleAction::BurstLoss(_) => RuleKind::BurstLoss,
            RuleAction::Latency { .. } => RuleKind::Latency,
        }
    }
}

/// One `[[attack.rule]]`: what it does, when (windows) and where (targets).
#[derive(Debug, Clone, PartialEq)]
pub struct AttackRule {
    /// What it does.
    pub action: RuleAction,
    /// Windows, targets and origin (and a `dos` rule's Bernoulli loss).
    pub schedule: DosSchedule,
    /// Active at every step, windows or not (`latency`, `burst_loss` without windows).
    pub always: bool,
    /// Seed of its draws (jitter, loss chain, Bernoulli loss).
    pub seed: u64,
}

impl AttackRule {
    /// Whether it acts on a packet sent on `from -> to` at time `t`.
    pub fn applies(&self, from: usize, to: usize, t: f64) -> bool {
        self.schedule.targets.covers(from, to) && (self.always || self.schedule.active_at(t))
    }

    /// The window holding `t`, if any.
    pub fn window_at(&self, t: f64) -> Option<&DosWindow> {
        let x = t + TIME_TOLERANCE;
        let n = self.schedule.windows.partition_point(|w| w.start <= x);
        (n > 0 && x < self.schedule.windows[n - 1].end).then(|| &self.schedule.windows[n - 1])
    }

    /// Whether the rule withholds the packet now (so the receiver's link goes stale): `dos`
    /// and `queue` inside their windows (the window-based part of [`crate::core::AttackExposure`]).
    pub fn cuts(&self, from: usize, to: usize, t: f64) -> bool {
        matches!(self.action.kind(), RuleKind::Dos | RuleKind::Queue) && self.applies(from, to, t)
    }

    /// Largest number of control steps it makes a packet later than the next step:
    /// `delay`/`latency` with their whole jitter, 0 for other kinds.
    pub fn max_delay_steps(&self, control_dt: f64) -> u64 {
        match self.action {
            RuleAction::Delay { delay, jitter } => late_steps(delay + jitter, control_dt),
            RuleAction::Latency { base, jitter } => late_steps(base + jitter, control_dt),
            _ => 0,
        }
    }
}

/// Steps beyond the next one for a packet arriving `late` seconds after its send time: it is
/// used from the first control step at or after its arrival, never before the next step.
pub fn late_steps(late: f64, control_dt: f64) -> u64 {
    // Exact shortcut (late <= dt gives late / dt <= 1): the common case skips the division.
    if late <= control_dt {
        return 0;
    }
    let steps = (late / control_dt - 1e-9).ceil();
    if steps > 1.0 {
        (steps - 1.0).min(u32::MAX as f64) as u64
    } else {
        0
    }
}
