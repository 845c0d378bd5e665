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
/// with the new state's loss probability. It starts good. [`LossChain`] realises it.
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
    /// How many send steps the chain stays in the state (`bad`) it enters at send number
    /// `entry` (one draw of the link's hash `link` and `entry`): geometric, at least 1, with
    /// the state's leaving probability, the law of one move per send step.
    fn sojourn(&self, bad: bool, link: u64, entry: u64) -> u64 {
        let leave = if bad {
            self.p_bad_good
        } else {
            self.p_good_bad
        };
        if leave >= 1.0 {
            return 1;
        }
        if leave <= 0.0 {
            return u64::MAX;
        }
        // u in (0, 1]: P(stay >= s + 1) = (1 - leave)^s.
        let u = 1.0 - unit(mix(link.rotate_left(29) ^ entry));
        let extra = (u.ln() / (-leave).ln_1p()).floor();
        1u64.saturating_add(extra.clamp(0.0, u64::MAX as f64) as u64)
    }

    /// Whether the packet of send step `step` is lost with the chain in state `bad` (the
    /// packet's own draw: the same in every engine and in the exposure).
    pub fn loses(&self, bad: bool, link: u64, step: u64) -> bool {
        let p = if bad { self.loss_bad } else { self.loss_good };
        // A draw in [0, 1) decides nothing at p <= 0 or p >= 1 (the defaults): skip it.
        if p <= 0.0 || p >= 1.0 {
            return p >= 1.0;
        }
        unit(mix(mix(link ^ step))) < p
    }
}

/// One link's [`GilbertElliott`] chain, realised by its sojourn times: on entering a state it
/// draws how many send steps it stays, so finding its state at a send step costs a comparison
/// instead of a draw per step, and the state is a function of the send step alone (a link
/// whose sender skipped a step, or a second observer of the same link, sees the same chain).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LossChain {
    /// The link's draw hash ([`link_hash`]).
    link: u64,
    /// Whether the current sojourn is in the bad state.
    bad: bool,
    /// Send numbers of the current sojourn, `[entry, until)`; send number m is send step
    /// m - 1 (m = 0: the good state before the first send step).
    entry: u64,
    until: u64,
    /// The current state's loss verdict when its probability (0 or 1) needs no draw.
    decided: Option<bool>,
}

impl LossChain {
    /// The chain of the link with draw hash `link`, in the good state before its first send.
    pub fn new(ge: &GilbertElliott, link: u64) -> Self {
        Self {
            link,
            bad: false,
            entry: 0,
            until: ge.sojourn(false, link, 0),
            decided: Self::decided(ge, false),
        }
    }

    fn decided(ge: &GilbertElliott, bad: bool) -> Option<bool> {
        let p = if bad { ge.loss_bad } else { ge.loss_good };
        (p <= 0.0 || p >= 1.0).then_some(p >= 1.0)
    }

    /// Whether the chain is bad at the link's send step number `send` (the beacon number):
    /// it moves forward from where it was; asked for an earlier step, it starts again.
    #[inline]
    pub fn bad_at(&mut self, ge: &GilbertElliott, send: u64) -> bool {
        let m = send.saturating_add(1);
        if m < self.entry || m >= self.until {
            self.move_to(ge, m);
        }
        self.bad
    }

    /// [`Self::bad_at`] across a sojourn's end (rare: out of line).
    #[inline(never)]
    fn move_to(&mut self, ge: &GilbertElliott, m: u64) {
        if m < self.entry {
            *self = Self::new(ge, self.link);
        }
        // `until` = MAX: the chain never leaves this state.
        while m >= self.until && self.until < u64::MAX {
            self.bad = !self.bad;
            self.entry = self.until;
            self.until = self
                .entry
                .saturating_add(ge.sojourn(self.bad, self.link, self.entry));
        }
        self.decided = Self::decided(ge, self.bad);
    }

    /// The first send step number at which its loss verdict may change, when it needs no
    /// draw until then (`None`: every packet takes its own draw).
    pub fn verdict_until(&self) -> Option<u64> {
        self.decided.map(|_| self.until.saturating_sub(1))
    }

    /// Whether the packet of send step `step` (send number `send`) is lost.
    #[inline]
    pub fn loses(&mut self, ge: &GilbertElliott, send: u64, step: u64) -> bool {
        let bad = self.bad_at(ge, send);
        match self.decided {
            Some(lost) => lost,
            None => ge.loses(bad, self.link, step),
        }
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

#[cfg(test)]
mod tests {
    use super::*;

    const GE: GilbertElliott = GilbertElliott {
        p_good_bad: 0.2,
        p_bad_good: 0.3,
        loss_good: 0.0,
        loss_bad: 1.0,
    };

    /// The sojourn-time realisation has the law of one move per send step: stationary bad
    /// fraction p_gb / (p_gb + p_bg), mean sojourns 1 / p_bg and 1 / p_gb, and a first
    /// send step bad with probability p_gb (the chain starts good and moves first).
    #[test]
    fn loss_chain_follows_the_gilbert_elliott_law() {
        let mut chain = LossChain::new(&GE, link_hash(3, 1, 2));
        let sends = 400_000u64;
        let (mut bad, mut runs_bad, mut runs_good) = (0u64, 0u64, 0u64);
        let mut last = None;
        for s in 0..sends {
            let b = chain.bad_at(&GE, s);
            bad += u64::from(b);
            if last != Some(b) {
                if b {
                    runs_bad += 1;
                } else {
                    runs_good += 1;
                }
            }
            last = Some(b);
        }
        let fraction = bad as f64 / sends as f64;
        assert!((fraction - 0.4).abs() < 0.01, "bad fraction {fraction}");
        let mean_bad = bad as f64 / runs_bad as f64;
        let mean_good = (sends - bad) as f64 / runs_good as f64;
        assert!(
            (mean_bad - 1.0 / 0.3).abs() < 0.08,
            "mean bad sojourn {mean_bad}"
        );
        assert!(
            (mean_good - 5.0).abs() < 0.12,
            "mean good sojourn {mean_good}"
        );
        let links = 40_000u64;
        let first_bad = (0..links)
            .filter(|&l| LossChain::new(&GE, link_hash(l, 0, 1)).bad_at(&GE, 0))
            .count();
        let p = first_bad as f64 / links as f64;
        assert!((p - 0.2).abs() < 0.01, "first send bad with {p}");
    }

    /// The state is a function of the send step: asked in any order, the chain answers as
    /// it does walking forward; probabilities 0 and 1 hold or flip for ever.
    #[test]
    fn loss_chain_state_depends_on_the_send_step_alone() {
        let hash = link_hash(9, 2, 3);
        let mut forward = LossChain::new(&GE, hash);
        let walk: Vec<bool> = (0..500).map(|s| forward.bad_at(&GE, s)).collect();
        let mut jumping = LossChain::new(&GE, hash);
        for s in [499u64, 3, 250, 251, 0, 17, 498, 100] {
            assert_eq!(jumping.bad_at(&GE, s), walk[s as usize], "send {s}");
        }
        let stuck = GilbertElliott {
            p_good_bad: 0.0,
            ..GE
        };
        let mut never = LossChain::new(&stuck, hash);
        assert!((0..1000).all(|s| !never.loses(&stuck, s, s)));
        assert!(!never.bad_at(&stuck, u64::MAX));
        let flip = GilbertElliott {
            p_good_bad: 1.0,
            p_bad_good: 1.0,
            ..GE
        };
        let mut always = LossChain::new(&flip, hash);
        assert!((0..1000).all(|s| always.bad_at(&flip, s) == (s % 2 == 0)));
    }
}
