//! DoS schedules: half-open windows `[start, end)` and the links they hit (DESIGN sections 3, 7).

use super::model::TIME_TOLERANCE;
use serde::Serialize;

/// One DoS window `[start, end)` in seconds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DosWindow {
    /// Onset time (s).
    pub start: f64,
    /// End time, exclusive (s).
    pub end: f64,
}

/// Which V2V links a DoS window withholds.
#[derive(Debug, Clone, PartialEq)]
pub enum DosTargets {
    /// Every V2V link.
    All,
    /// Only links from the leader.
    Leader,
    /// An explicit list of `(from, to)` links.
    Links(Vec<(usize, usize)>),
}

impl DosTargets {
    /// Whether the link `from -> to` is targeted.
    pub fn covers(&self, from: usize, to: usize) -> bool {
        match self {
            DosTargets::All => true,
            DosTargets::Leader => from == 0,
            DosTargets::Links(l) => l.iter().any(|&(f, t)| f == from && t == to),
        }
    }
}

/// A DoS schedule: windows plus targets.
#[derive(Debug, Clone, PartialEq)]
pub struct DosSchedule {
    /// Windows sorted by start, non-overlapping.
    pub windows: Vec<DosWindow>,
    /// Links the windows hit.
    pub targets: DosTargets,
}

/// Realised statistics of a schedule over a horizon.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct AttackStats {
    /// Fraction of the horizon under attack.
    pub fraction: f64,
    /// Number of onsets within the horizon.
    pub onsets: usize,
    /// Onsets per second.
    pub frequency: f64,
}

impl DosSchedule {
    /// No attack at all.
    pub fn none() -> Self {
        Self {
            windows: Vec::new(),
            targets: DosTargets::All,
        }
    }

    /// Whether some window is active at `t` (half-open, with the grid tolerance).
    pub fn active_at(&self, t: f64) -> bool {
        self.windows
            .iter()
            .any(|w| w.start <= t + TIME_TOLERANCE && t + TIME_TOLERANCE < w.end)
    }

    /// Whether a packet on `from -> to` sent at `t` is withheld.
    pub fn withholds(&self, from: usize, to: usize, t: f64) -> bool {
        self.targets.covers(from, to) && self.active_at(t)
    }

    /// Fraction of `[0, horizon)` under attack, onsets in it and their frequency.
    pub fn stats(&self, horizon: f64) -> AttackStats {
        let mut covered = 0.0;
        let mut onsets = 0;
        for w in &self.windows {
            let s = w.start.max(0.0);
            let e = w.end.min(horizon);
            if e > s {
                covered += e - s;
            }
            if w.start >= -TIME_TOLERANCE && w.start < horizon - TIME_TOLERANCE {
                onsets += 1;
            }
        }
        let fraction = if horizon > 0.0 {
            covered / horizon
        } else {
            0.0
        };
        let frequency = if horizon > 0.0 {
            onsets as f64 / horizon
        } else {
            0.0
        };
        AttackStats {
            fraction,
            onsets,
            frequency,
        }
    }
}

/// The gate's forwarding rule: a packet passes unless its link is under DoS at its send time.
pub fn gate_forwards(schedule: &DosSchedule, from: usize, to: usize, send_time: f64) -> bool {
    !schedule.withholds(from, to, send_time)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn case2() -> DosSchedule {
        DosSchedule {
            windows: vec![
                DosWindow {
                    start: 0.0,
                    end: 10.0,
                },
                DosWindow {
                    start: 16.0,
                    end: 45.0,
                },
            ],
            targets: DosTargets::All,
        }
    }

    #[test]
    fn windows_are_half_open_on_the_grid() {
        let s = case2();
        assert!(!gate_forwards(&s, 0, 1, 0.0));
        assert!(!gate_forwards(&s, 0, 1, 9.99));
        // 1000 * 0.01 is not exactly 10.0 in floating point; the tolerance makes it the end.
        assert!(gate_forwards(&s, 0, 1, 1000.0 * 0.01));
        assert!(gate_forwards(&s, 0, 1, 15.99));
        assert!(!gate_forwards(&s, 0, 1, 1600.0 * 0.01));
    }

    #[test]
    fn targets_select_links() {
        let mut s = case2();
        s.targets = DosTargets::Leader;
        assert!(!gate_forwards(&s, 0, 3, 1.0));
        assert!(gate_forwards(&s, 2, 3, 1.0));
        s.targets = DosTargets::Links(vec![(2, 3)]);
        assert!(gate_forwards(&s, 0, 3, 1.0));
        assert!(!gate_forwards(&s, 2, 3, 1.0));
    }

    #[test]
    fn stats_of_thesis_case2() {
        let st = case2().stats(65.0);
        assert_eq!(st.onsets, 2);
        assert!((st.fraction - 39.0 / 65.0).abs() < 1e-12);
        assert!((st.frequency - 2.0 / 65.0).abs() < 1e-12);
    }
}
