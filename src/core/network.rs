//! The stateful network model: the scenario's attack rules (`[[attack.rule]]`, docs/attacks.md)
//! applied packet by packet and link by link, with the state they need (held packets, each
//! link's recorded history, loss-chain states). One [`AttackGate`] serves the offline
//! simulator (driven once per control step), the emulator's gate process (driven with packets
//! as they arrive and once per step boundary) and the mode-matrix extraction.
//!
//! **Composition.** A packet sent on a link at step k first meets the `[attack]` section (a
//! `dos` rule: withheld by its windows or its Bernoulli loss), then every rule in file order,
//! each one that covers the link and is active at the send time `t_k` acting on it: `dos` and
//! `burst_loss` withhold it (nothing later sees it), `replay` swaps its content for the
//! genuine packet the sender sent `lag` earlier (step rewritten to k), `fdi` adds its bias to
//! the content as it is by then, `delay` and `latency` add their seconds to its arrival time
//! (`t_k` to begin with), and `queue` moves the arrival to the window's end if that is later.
//! The packet is used from the first control step at or after its arrival, and never before
//! step k + 1: step `k + max(1, ceil((arrival - t_k) / control_dt))`, rounded up to a step
//! that follows a beacon step (both engines hand packets over at beacon boundaries; every
//! step when `v2v_dt = control_dt`). A delay of at most one control period changes nothing. Replay histories and loss chains advance with every genuine packet
//! of their link, before any rule acts (the `[attack]` section included), so they do not
//! depend on the rules' order.

use super::attack::{DosSchedule, DosWindow, WindowSpan};
use super::estimation::V2vMessage;
use super::model::TIME_TOLERANCE;
use super::rng::{mix, unit};
pub use super::rules::{late_steps, link_hash, AttackRule, GilbertElliott, RuleAction, RuleKind};
use super::scenario::{Scenario, Timing};
use super::step::{Gate, Link};
use nalgebra::Vector3;
use serde::Serialize;
use std::collections::VecDeque;

/// A packet held for a later step.
#[derive(Debug, Clone, Copy)]
struct Held {
    due: u64,
    link: Link,
    msg: V2vMessage,
}

/// Per-rule state: the link-indexed history (replay), chain states (burst loss) and counters.
#[derive(Debug, Clone)]
struct RuleState {
    rule: AttackRule,
    /// Replay: lag in control steps (a whole number of beacon periods).
    lag_steps: u64,
    /// Replay: each link's genuine packets of the last `lag`, a ring indexed by beacon number.
    history: Vec<Vec<Option<V2vMessage>>>,
    /// Whether the rule targets each link.
    covers: Vec<bool>,
    /// Each link's draw hash ([`link_hash`]).
    hashes: Vec<u64>,
    /// Burst loss: whether each link's chain is in the bad state.
    bad: Vec<bool>,
    /// Packets the rule acted on, per link.
    tally: Vec<u64>,
    /// Control steps per beacon (the history ring's index unit).
    beacon_steps: u64,
    /// Its window verdict at the send step, and at the step `lag` later (replay's reading).
    span: Option<WindowSpan>,
    read_span: Option<WindowSpan>,
}

/// Realised counts of one rule, per link.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RuleTally {
    /// Index in `[[attack.rule]]`, or `None` for the `[attack]` section.
    pub rule: Option<usize>,
    /// Its kind.
    pub kind: RuleKind,
    /// What the counts count (`withheld`, `delayed`, `queued`, `replayed`, `altered`, `lost`).
    pub counted: &'static str,
    /// Packets acted on, over all links.
    pub packets: u64,
    /// Packets acted on per link `from>to` (links with none left out).
    pub links: std::collections::BTreeMap<String, u64>,
}

/// The attack gate with every rule of the scenario (see the module docs for the order).
#[derive(Debug, Clone)]
pub struct AttackGate {
    timing: Timing,
    section: DosSchedule,
    section_tally: Vec<u64>,
    rules: Vec<RuleState>,
    /// Link index by `[from][to]` (`usize::MAX`: no such link).
    index: Vec<Vec<usize>>,
    links: Vec<Link>,
    /// The send step the rules' `active` flags and `section_active` are for.
    active_step: Option<u64>,
    /// Whether `[attack]`'s windows hold that send step.
    section_active: bool,
    /// `[attack]`'s window verdict and the steps it holds for.
    section_span: Option<WindowSpan>,
    /// Indices of the rules active at that send step, in file order.
    acting: Vec<usize>,
    /// Indices of the rules that record that send step's genuine packets: every burst loss
    /// (its chain moves), and a replay rule when it is active `lag` later (the one step that
    /// reads them back).
    recording: Vec<usize>,
    /// Held packets by due step, in arrival order within a step (due steps grow with the
    /// send step, so an insertion from the back is short).
    held: VecDeque<Held>,
    /// Scratch of one release: the newest due packet per link.
    due_now: Vec<(Link, V2vMessage)>,
    /// Held packets handed over so far.
    released: u64,
    /// Of those, the ones handed over at a step after their due step (a late release).
    released_late: u64,
}

/// Room for every packet the rules can hold at once (reserved up front, so that the gate's
/// steady state does not allocate): per link, one packet per beacon over the longest hold,
/// capped at 65,536 packets.
fn hold_capacity(scn: &Scenario, links: usize) -> usize {
    let dt = scn.timing.control_dt;
    let hold: u64 = scn
        .rules
        .iter()
        .map(|r| match r.action {
            RuleAction::Queue => r
                .schedule
                .windows
                .iter()
                .map(|w| {
                    ((w.end - w.start) / dt)
                        .ceil()
                        .max(0.0)
                        .min(u32::MAX as f64) as u64
                })
                .max()
                .unwrap_or(0),
            _ => r.max_delay_steps(dt),
        })
        .fold(1u64, u64::saturating_add);
    let per_link = hold / scn.timing.beacon_steps.max(1) + 1;
    (per_link.saturating_mul(links as u64).min(1 << 16) as usize).max(64)
}

impl AttackGate {
    /// The gate of the scenario's `[attack]` section and rules, on its topology's links.
    pub fn new(scn: &Scenario) -> Self {
        let receivers = scn.topology.receivers();
        let n = receivers.len();
        let mut index = vec![vec![usize::MAX; n]; n];
        let mut links = Vec::new();
        for (from, tos) in receivers.iter().enumerate() {
            for &to in tos {
                if let Some(slot) = index.get_mut(from).and_then(|r| r.get_mut(to)) {
                    *slot = links.len();
                    links.push(Link { from, to });
                }
            }
        }
        let timing = scn.timing;
        let held = VecDeque::with_capacity(hold_capacity(scn, links.len()));
        let rules = scn
            .rules
            .iter()
            .map(|r| RuleState::new(r.clone(), &links, &timing))
            .collect();
        Self {
            timing,
            section: scn.attack.clone(),
            section_tally: vec![0; links.len()],
            rules,
            index,
            released: 0,
            released_late: 0,
            links,
            held,
            active_step: None,
            section_active: false,
            section_span: None,
            acting: Vec::with_capacity(scn.rules.len()),
            recording: Vec::with_capacity(scn.rules.len()),
            due_now: Vec::with_capacity(n * n.min(8)),
        }
    }

    /// Packets held for a later step.
    pub fn held(&self) -> usize {
        self.held.len()
    }

    /// Held packets handed over so far, and how many of them after their due step.
    pub fn releases(&self) -> (u64, u64) {
        (self.released, self.released_late)
    }

    /// Realised counts of the `[attack]` section (if it has windows or loss) and of every rule.
    pub fn tallies(&self) -> Vec<RuleTally> {
        let mut out = Vec::with_capacity(self.rules.len() + 1);
        if !self.section.windows.is_empty() || self.section.loss.is_some() {
            out.push(self.tally_of(None, RuleKind::Dos, &self.section_tally));
        }
        for (i, r) in self.rules.iter().enumerate() {
            out.push(self.tally_of(Some(i), r.rule.action.kind(), &r.tally));
        }
        out
    }

    fn tally_of(&self, rule: Option<usize>, kind: RuleKind, counts: &[u64]) -> RuleTally {
        let links = self
            .links
            .iter()
            .zip(counts)
            .filter(|(_, &c)| c > 0)
            .map(|(l, &c)| (format!("{}>{}", l.from, l.to), c))
            .collect();
        RuleTally {
            rule,
            kind,
            counted: kind.counted(),
            packets: counts.iter().sum(),
            links,
        }
    }

    /// The first step at or after `due` that follows a beacon step (packets arrive at beacon
    /// boundaries, where both engines hand them over).
    fn aligned(&self, due: u64) -> u64 {
        let b = self.timing.beacon_steps.max(1);
        if b == 1 {
            return due;
        }
        let r = (due + b - 1) % b;
        if r == 0 {
            due
        } else {
            due + (b - r)
        }
    }

    /// Finds, once per send step rather than per link, which windows hold `step`.
    #[inline]
    fn refresh(&mut self, step: u64) {
        if self.active_step != Some(step) {
            self.refresh_now(step);
        }
    }

    /// [`Self::refresh`]'s work, out of line: it runs once per send step, the check per packet.
    #[inline(never)]
    fn refresh_now(&mut self, step: u64) {
        let dt = self.timing.control_dt;
        self.section_active = self.section.active_cached(&mut self.section_span, step, dt);
        self.acting.clear();
        self.recording.clear();
        for (i, r) in self.rules.iter_mut().enumerate() {
            let schedule = &r.rule.schedule;
            if r.rule.always || schedule.active_cached(&mut r.span, step, dt) {
                self.acting.push(i);
            }
            let recording = match r.rule.action {
                // Replay reads a send step's packets back only when it is active `lag` later.
                RuleAction::Replay { .. } => {
                    let read_at = step.saturating_add(r.lag_steps);
                    r.rule.always || schedule.active_cached(&mut r.read_span, read_at, dt)
                }
                RuleAction::BurstLoss(_) => true,
                _ => false,
            };
            if recording {
                self.recording.push(i);
            }
        }
        self.active_step = Some(step);
    }

    /// Whether `[attack]` withholds `msg` on link number `li` (counted).
    fn section_withholds(&mut self, li: usize, link: Link, msg: &V2vMessage) -> bool {
        self.refresh(msg.step);
        let cut = self
            .section
            .withholds_when(link.from, link.to, msg.step, self.section_active);
        if cut {
            self.section_tally[li] += 1;
        }
        cut
    }

    /// The rules' fate of `msg` on link number `li`: `None` withheld, else the content and
    /// the delivery step.
    fn judge(&mut self, li: usize, link: Link, msg: &V2vMessage) -> Option<(V2vMessage, u64)> {
        // Every genuine packet moves the histories and chains, also one `[attack]` withholds
        // (the sender sent it): so they are a function of the send steps alone, as
        // `AttackExposure` assumes.
        self.refresh(msg.step);
        for &i in &self.recording {
            self.rules[i].observe(li, msg);
        }
        if self.section_withholds(li, link, msg) {
            return None;
        }
        let t = self.timing.time_of(msg.step);
        let mut out = *msg;
        let mut late = 0.0;
        let mut withheld = false;
        for &i in &self.acting {
            let r = &mut self.rules[i];
            if r.covers[li] && !r.act(li, msg, t, &mut out, &mut late) {
                withheld = true;
                break;
            }
        }
        (!withheld).then(|| (out, msg.step + 1 + late_steps(late, self.timing.control_dt)))
    }

    /// Gate verdicts for the `[attack]` section alone, no rules: today's pure DoS rule.
    fn plain(&self) -> bool {
        self.rules.is_empty()
    }
}

impl RuleState {
    fn new(rule: AttackRule, links: &[Link], timing: &Timing) -> Self {
        let lag_steps = match rule.action {
            RuleAction::Replay { lag } => {
                let b = timing.beacon_steps.max(1);
                let beacons = (lag / (timing.control_dt * b as f64)).round().max(0.0) as u64;
                beacons * b
            }
            _ => 0,
        };
        // A power of two, so the slot is a mask (each slot is checked by its step anyway).
        let depth = ((lag_steps / timing.beacon_steps.max(1)) as usize + 1).next_power_of_two();
        let history = match rule.action {
            RuleAction::Replay { .. } => vec![vec![None; depth]; links.len()],
            _ => Vec::new(),
        };
        let covers = links
            .iter()
            .map(|l| rule.schedule.targets.covers(l.from, l.to))
            .collect();
        let hashes = links
            .iter()
            .map(|l| link_hash(rule.seed, l.from, l.to))
            .collect();
        Self {
            rule,
            lag_steps,
            history,
            covers,
            hashes,
            bad: vec![false; links.len()],
            tally: vec![0; links.len()],
            beacon_steps: timing.beacon_steps.max(1),
            span: None,
            read_span: None,
        }
    }

    /// The ring slot of send step `step`.
    fn slot(&self, step: u64) -> usize {
        let mask = self.history.first().map_or(1, Vec::len).max(1) as u64 - 1;
        let beacon = if self.beacon_steps == 1 {
            step
        } else {
            step / self.beacon_steps
        };
        (beacon & mask) as usize
    }

    /// Advances the per-link state with a genuine packet (before any rule acts on it).
    fn observe(&mut self, li: usize, msg: &V2vMessage) {
        match self.rule.action {
            RuleAction::Replay { .. } => {
                let slot = self.slot(msg.step);
                self.history[li][slot] = Some(*msg);
            }
            RuleAction::BurstLoss(ge) if self.covers[li] => {
                self.bad[li] = ge.moved(self.bad[li], self.hashes[li], msg.step);
            }
            _ => {}
        }
    }

    /// Acts on the packet (content `out`, arrival `late` seconds after sending); `false`
    /// when it withholds it.
    fn act(
        &mut self,
        li: usize,
        msg: &V2vMessage,
        t: f64,
        out: &mut V2vMessage,
        late: &mut f64,
    ) -> bool {
        // The packet's draw (jitter; burst loss takes the next one, its move took this one),
        // made only when a jitter needs it.
        let hash = self.hashes[li];
        let jittered = |base: f64, jitter: f64| {
            if jitter > 0.0 {
                base + jitter * unit(mix(hash ^ msg.step))
            } else {
                base
            }
        };
        match &self.rule.action {
            RuleAction::Dos => {
                self.tally[li] += 1;
                return false;
            }
            RuleAction::BurstLoss(ge) => {
                if ge.loses(self.bad[li], self.hashes[li], msg.step) {
                    self.tally[li] += 1;
                    return false;
                }
                return true;
            }
            RuleAction::Delay { delay, jitter } => *late += jittered(*delay, *jitter),
            RuleAction::Latency { base, jitter } => *late += jittered(*base, *jitter),
            RuleAction::Queue => {
                let end = self.rule.window_at(t).map_or(t, |w| w.end);
                *late = late.max(end - t);
            }
            RuleAction::Replay { .. } => {
                let want = msg.step.checked_sub(self.lag_steps);
                let old = want.and_then(|w| self.history[li][self.slot(w)].filter(|m| m.step == w));
                match old {
                    Some(old) => {
                        *out = V2vMessage {
                            step: msg.step,
                            ..old
                        }
                    }
                    None => {
                        self.tally[li] += 1;
                        return false;
                    }
                }
            }
            RuleAction::Fdi { bias, u_bias, ramp } => {
                let since = self.rule.window_at(t).map_or(0.0, |w| t - w.start);
                out.state += bias + ramp * since;
                out.u += u_bias;
            }
        }
        self.tally[li] += 1;
        true
    }
}

impl Gate for AttackGate {
    fn forward(&mut self, link: Link, msg: &V2vMessage) -> Option<V2vMessage> {
        let li = *self.index.get(link.from)?.get(link.to)?;
        if li == usize::MAX {
            return None;
        }
        if self.plain() {
            return (!self.section_withholds(li, link, msg)).then_some(*msg);
        }
        let (out, due) = self.judge(li, link, msg)?;
        let due = self.aligned(due);
        if due <= msg.step + 1 {
            return Some(out);
        }
        let mut at = self.held.len();
        while at > 0 && self.held[at - 1].due > due {
            at -= 1;
        }
        self.held.insert(
            at,
            Held {
                due,
                link,
                msg: out,
            },
        );
        None
    }

    fn release<E>(
        &mut self,
        step: u64,
        mut deliver: impl FnMut(Link, V2vMessage) -> Result<(), E>,
    ) -> Result<(), E> {
        if self.held.front().is_none_or(|h| h.due > step) {
            return Ok(());
        }
        // Receivers keep only the newest packet of a link (docs/attacks.md): a burst is
        // handed over as that one packet, so no receiver buffer overflows in either engine.
        self.due_now.clear();
        while let Some(h) = self.held.front().copied() {
            if h.due > step {
                break;
            }
            self.held.pop_front();
            self.released_late += u64::from(h.due < step);
            match self.due_now.iter_mut().find(|(l, _)| *l == h.link) {
                Some((_, m)) if h.msg.step >= m.step => *m = h.msg,
                Some(_) => {}
                None => self.due_now.push((h.link, h.msg)),
            }
        }
        for &(link, msg) in &self.due_now {
            self.released += 1;
            deliver(link, msg)?;
        }
        Ok(())
    }
}

/// The gate after the whole run as both engines drive it: every sender sends at every beacon
/// step and what is due is released before each step (a pure function of the scenario, like
/// [`crate::core::AttackExposure`]; packet contents do not change any rule's counts).
pub fn realised_gate(scn: &Scenario) -> AttackGate {
    let mut gate = AttackGate::new(scn);
    let links = gate.links.clone();
    for k in (0..scn.timing.steps).filter(|&k| scn.timing.is_beacon(k)) {
        for link in &links {
            let msg = V2vMessage {
                sender: link.from,
                step: k,
                state: Vector3::zeros(),
                u: 0.0,
            };
            let _ = gate.forward(*link, &msg);
        }
        let released = gate.release(k + 1, |_, _| Ok::<(), std::convert::Infallible>(()));
        let Ok(()) = released;
    }
    gate
}

/// The realised counts of every rule over the run ([`realised_gate`]'s tallies).
pub fn realised_tallies(scn: &Scenario) -> Vec<RuleTally> {
    realised_gate(scn).tallies()
}

/// The DoS-like schedule: the windows of `[attack]` and of every rule that makes links stale
/// inside its windows (`dos`, `queue`), merged, with `[attack]`'s targets and loss. Its
/// statistics are the run's `attack` figures in `summary.json`.
pub fn dos_like(scn: &Scenario) -> DosSchedule {
    let mut s = scn.attack.clone();
    let cutting = scn
        .rules
        .iter()
        .filter(|r| matches!(r.action.kind(), RuleKind::Dos | RuleKind::Queue));
    let mut any = false;
    for r in cutting {
        s.windows.extend(r.schedule.windows.iter().copied());
        any = true;
    }
    if !any {
        return s;
    }
    s.windows.sort_by(|a, b| a.start.total_cmp(&b.start));
    let mut merged: Vec<DosWindow> = Vec::with_capacity(s.windows.len());
    for w in s.windows.drain(..) {
        match merged.last_mut() {
            Some(last) if w.start <= last.end + TIME_TOLERANCE => last.end = last.end.max(w.end),
            _ => merged.push(w),
        }
    }
    s.windows = merged;
    s
}
