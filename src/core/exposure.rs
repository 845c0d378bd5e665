//! Which followers the attack acts on at each control step, and with which kinds of rule:
//! `trajectory.csv`'s `attacked` column and its per-kind columns. A function of the scenario
//! and the step alone (every sender sending at every beacon step, as the gate sees it), so
//! the offline simulator and the emulator's plant, which never sees the gate's verdicts,
//! mark the same rows.

use super::attack::{DosSchedule, WindowSpan};
use super::rules::{link_hash, AttackRule, RuleAction, RuleKind};
use super::scenario::{Scenario, Timing};

/// A burst-loss rule's chain on one incoming link of a follower it targets.
#[derive(Debug, Clone)]
struct Chain {
    /// The receiving follower's index (i-1).
    follower: usize,
    /// The link's draw hash.
    hash: u64,
    /// The chain's state (bad) after the last beacon step seen.
    bad: bool,
}

/// One rule as the exposure sees it, with a burst-loss rule's chains on the followers'
/// incoming links.
#[derive(Debug, Clone)]
struct ExposedRule {
    rule: AttackRule,
    /// Per follower: whether the rule targets one of its incoming links.
    covers_any: Vec<bool>,
    /// Burst loss: its chains, one per targeted incoming link, in follower order.
    chains: Vec<Chain>,
    /// Burst loss, per follower: whether the last beacon's packet was lost on one of them.
    lost_any: Vec<bool>,
    /// Its kind.
    kind: RuleKind,
    /// Whether it is active at the step being marked.
    active: bool,
    /// Its window verdict and the steps it holds for.
    span: Option<WindowSpan>,
}

/// The attack's reach at a step: follower `i` is **attacked** at step `k` when a packet sent
/// at `k` on one of its incoming links is withheld by a DoS window (of `[attack]` or of a
/// `dos` or `queue` rule), the Bernoulli loss or a burst-loss chain; its **kinds** are the
/// rules' kinds acting on one of its incoming links at `k` (a window holds `t_k`, or the rule
/// is always on; for `burst_loss`, its chain loses that packet). On steps without a beacon
/// it is the verdict a packet sent then would get (burst loss: the last beacon's).
#[derive(Debug, Clone)]
pub struct AttackExposure {
    timing: Timing,
    /// Senders each follower hears (index i-1).
    incoming: Vec<Vec<usize>>,
    section: DosSchedule,
    /// `[attack]`'s window verdict and the steps it holds for.
    section_span: Option<WindowSpan>,
    rules: Vec<ExposedRule>,
    /// Indices of the burst-loss rules (the only ones with per-step state).
    bursts: Vec<usize>,
    /// The last beacon step the chains moved with (None: none yet).
    chain_step: Option<u64>,
    /// The window rules' marks per follower (cut, kind bits) for the set of active rules in
    /// `window_set` (bit r: rule r active): window edges are rare, so they are recomputed only
    /// when the set changes.
    window_marks: Vec<(bool, u8)>,
    /// The active set `window_marks` is for (None: not computed; always None with more than
    /// 64 rules, which are then recomputed at every step).
    window_set: Option<u64>,
}

impl AttackExposure {
    /// The exposure of the scenario's followers to its attack.
    pub fn new(scn: &Scenario) -> Self {
        let receivers = scn.topology.receivers();
        let mut incoming = vec![Vec::new(); scn.followers()];
        for (from, tos) in receivers.iter().enumerate() {
            for &to in tos {
                if let Some(senders) = incoming.get_mut(to.wrapping_sub(1)) {
                    senders.push(from);
                }
            }
        }
        let rules: Vec<ExposedRule> = scn
            .rules
            .iter()
            .map(|r| {
                let kind = r.action.kind();
                let covers_any = incoming
                    .iter()
                    .enumerate()
                    .map(|(i, senders)| {
                        senders
                            .iter()
                            .any(|&from| r.schedule.targets.covers(from, i + 1))
                    })
                    .collect();
                let chains = if kind == RuleKind::BurstLoss {
                    incoming
                        .iter()
                        .enumerate()
                        .flat_map(|(i, senders)| senders.iter().map(move |&from| (i, from)))
                        .filter(|&(i, from)| r.schedule.targets.covers(from, i + 1))
                        .map(|(i, from)| Chain {
                            follower: i,
                            hash: link_hash(r.seed, from, i + 1),
                            bad: false,
                        })
                        .collect()
                } else {
                    Vec::new()
                };
                ExposedRule {
                    rule: r.clone(),
                    covers_any,
                    chains,
                    lost_any: vec![false; incoming.len()],
                    kind,
                    active: false,
                    span: None,
                }
            })
            .collect();
        let bursts = rules
            .iter()
            .enumerate()
            .filter(|(_, r)| r.kind == RuleKind::BurstLoss)
            .map(|(i, _)| i)
            .collect();
        Self {
            timing: scn.timing,
            incoming,
            section: scn.attack.clone(),
            section_span: None,
            window_marks: vec![(false, 0); scn.followers()],
            window_set: None,
            rules,
            bursts,
            chain_step: None,
        }
    }

    /// Moves every burst-loss chain through the beacon steps up to `step` (from the start
    /// again when asked for an earlier step).
    fn advance_chains(&mut self, step: u64) {
        if self.bursts.is_empty() {
            return;
        }
        if self.chain_step.is_some_and(|s| s > step) {
            for &r in &self.bursts {
                self.rules[r].chains.iter_mut().for_each(|c| c.bad = false);
            }
            self.chain_step = None;
        }
        let b = self.timing.beacon_steps.max(1);
        let first = self.chain_step.map_or(0, |s| s + b);
        let last = self.timing.beacon_at_or_before(step);
        if last < first {
            return;
        }
        for &r in &self.bursts {
            let rule = &mut self.rules[r];
            let RuleAction::BurstLoss(ge) = rule.rule.action else {
                continue;
            };
            rule.lost_any.iter_mut().for_each(|l| *l = false);
            for c in &mut rule.chains {
                let mut s = first;
                while s <= last {
                    c.bad = ge.moved(c.bad, c.hash, s);
                    s += b;
                }
                rule.lost_any[c.follower] |= ge.loses(c.bad, c.hash, last);
            }
        }
        self.chain_step = Some(last);
    }

    /// Writes whether followers 1..=`attacked.len()` are attacked at `step`, and their kinds
    /// (bits [`RuleKind::bit`]) into `kinds`. Called once per step, in step order, by both
    /// engines (an earlier step recomputes the chains from the start).
    pub fn mark(&mut self, step: u64, attacked: &mut [bool], kinds: &mut [u8]) {
        self.advance_chains(step);
        let dt = self.timing.control_dt;
        let mut set = 0u64;
        for (r, rule) in self.rules.iter_mut().enumerate() {
            rule.active =
                rule.rule.always || rule.rule.schedule.active_cached(&mut rule.span, step, dt);
            if rule.active && rule.kind != RuleKind::BurstLoss {
                set |= 1u64.checked_shl(r as u32).unwrap_or(0);
            }
        }
        if self.rules.len() > 64 || self.window_set != Some(set) {
            self.update_window_marks();
            self.window_set = (self.rules.len() <= 64).then_some(set);
        }
        let section_active = self.section.active_cached(&mut self.section_span, step, dt);
        let section_idle = !section_active && self.section.loss.is_none();
        for (i, (a, kind)) in attacked.iter_mut().zip(kinds.iter_mut()).enumerate() {
            let (to, (mut cut, mut bits)) = (i + 1, self.window_marks[i]);
            if !section_idle {
                let senders = self.incoming.get(i).map_or(&[][..], Vec::as_slice);
                if senders
                    .iter()
                    .any(|&from| self.section.withholds_when(from, to, step, section_active))
                {
                    cut = true;
                    bits |= RuleKind::Dos.bit();
                }
            }
            if self.bursts.iter().any(|&r| {
                let rule = &self.rules[r];
                rule.active && rule.lost_any[i]
            }) {
                cut = true;
                bits |= RuleKind::BurstLoss.bit();
            }
            *a = cut;
            *kind = bits;
        }
    }

    /// The active window rules' (every kind but `burst_loss`) marks per follower.
    fn update_window_marks(&mut self) {
        for (i, m) in self.window_marks.iter_mut().enumerate() {
            *m = (false, 0);
            for r in self.rules.iter().filter(|r| r.active && r.covers_any[i]) {
                if r.kind != RuleKind::BurstLoss {
                    m.0 |= matches!(r.kind, RuleKind::Dos | RuleKind::Queue);
                    m.1 |= r.kind.bit();
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::attack::{DosTargets, DosWindow, WindowOrigin};
    use crate::core::estimation::V2vMessage;
    use crate::core::network::AttackGate;
    use crate::core::step::{Gate, Link};
    use nalgebra::Vector3;

    fn scenario(extra: &str) -> Scenario {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/thesis_case1.toml");
        let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{e}")) + extra;
        crate::config::parse_scenario(&text, "case1+rules").unwrap_or_else(|e| panic!("{e}"))
    }

    #[test]
    fn exposure_marks_only_receivers_of_withheld_links_inside_windows() {
        let mut scn = scenario("");
        scn.attack = DosSchedule {
            windows: vec![DosWindow {
                start: 0.5,
                end: 1.0,
            }],
            // plf: follower 3 hears 2 and the leader; only 2 -> 3 is cut.
            targets: DosTargets::Links(vec![(2, 3)]),
            loss: None,
            origin: WindowOrigin::Explicit,
        };
        let mut e = AttackExposure::new(&scn);
        let mut marks = vec![false; scn.followers()];
        let mut kinds = vec![0u8; scn.followers()];
        e.mark(50, &mut marks, &mut kinds);
        assert_eq!(marks, [false, false, true, false, false, false]);
        assert_eq!(kinds, [0, 0, RuleKind::Dos.bit(), 0, 0, 0]);
        e.mark(49, &mut marks, &mut kinds);
        assert!(marks.iter().all(|m| !m) && kinds.iter().all(|&k| k == 0));
        e.mark(100, &mut marks, &mut kinds);
        assert!(marks.iter().all(|m| !m), "the window is half-open");
        let mut none: Vec<bool> = Vec::new();
        e.mark(50, &mut none, &mut []);
    }

    /// The exposure's burst-loss verdicts are the gate's: a follower is attacked by the
    /// chain exactly at the steps the gate loses a packet on one of its links.
    #[test]
    fn burst_loss_exposure_matches_the_gate() {
        let scn = scenario(
            "\n[[attack.rule]]\nkind = \"burst_loss\"\np_good_bad = 0.2\np_bad_good = 0.3\n\
             loss_good = 0.05\nseed = 7\n[[attack.rule]]\nkind = \"delay\"\ndelay = 0.05\n\
             windows = [[1.0, 2.0]]\n",
        );
        // The section's window on the leader's links: the chains still move under it (the
        // sender sent), so the verdicts agree again after it.
        let mut scn = scn;
        scn.attack.windows = vec![DosWindow {
            start: 1.5,
            end: 2.7,
        }];
        scn.attack.targets = DosTargets::Leader;
        let in_section = |k: u64| (1.5..2.7).contains(&scn.timing.time_of(k));
        let n = scn.followers();
        let mut gate = AttackGate::new(&scn);
        let mut e = AttackExposure::new(&scn);
        let (mut marks, mut kinds) = (vec![false; n], vec![0u8; n]);
        let receivers = scn.topology.receivers();
        let mut lost_any = 0;
        let mut before = std::collections::BTreeMap::new();
        for k in 0..400u64 {
            e.mark(k, &mut marks, &mut kinds);
            for (from, tos) in receivers.iter().enumerate() {
                for &to in tos {
                    let msg = V2vMessage {
                        sender: from,
                        step: k,
                        state: Vector3::zeros(),
                        u: 0.0,
                    };
                    let _ = gate.forward(Link { from, to }, &msg);
                }
            }
            // The burst rule's counts per link grow exactly where it lost this step's packet.
            let tallies = gate.tallies();
            let burst = tallies.iter().find(|t| t.rule == Some(0));
            let now = burst.map(|t| t.links.clone()).unwrap_or_default();
            let mut lost = vec![false; n];
            for (link, c) in &now {
                if before.get(link) != Some(c) {
                    let to: usize = link
                        .split('>')
                        .nth(1)
                        .and_then(|s| s.parse().ok())
                        .unwrap_or(0);
                    lost[to - 1] = true;
                }
            }
            before = now;
            let _ = gate.release(k + 1, |_, _| Ok::<(), ()>(()));
            if in_section(k) {
                // Every follower hears the leader: all are cut by the section, nothing more.
                assert!(marks.iter().all(|&m| m), "step {k}");
                continue;
            }
            for i in 0..n {
                assert_eq!(marks[i], lost[i], "step {k} follower {}", i + 1);
                let bit = kinds[i] & RuleKind::BurstLoss.bit() != 0;
                assert_eq!(bit, lost[i], "step {k} follower {}", i + 1);
                let t = scn.timing.time_of(k);
                let delayed = kinds[i] & RuleKind::Delay.bit() != 0;
                assert_eq!(delayed, (1.0..2.0).contains(&t), "step {k}");
            }
            lost_any += lost.iter().filter(|&&l| l).count();
        }
        assert!(lost_any > 50, "the chain must lose packets: {lost_any}");
    }
}
