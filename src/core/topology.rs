//! Communication topology (docs/model.md): who hears whom over V2V, and `H = L + diag(a_i0)`.

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

/// Topology presets; `Custom` takes adjacency and pinning from the scenario.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TopologyKind {
    /// Predecessor following.
    Pf,
    /// Predecessor + leader.
    Plf,
    /// Bidirectional.
    Bd,
    /// Bidirectional + leader.
    Bdl,
    /// Two predecessors.
    Tpf,
    /// Two predecessors + leader.
    Tplf,
    /// Adjacency and pinning given explicitly.
    Custom,
}

impl TopologyKind {
    /// Names accepted in a scenario file.
    pub const NAMES: &'static str = "pf, plf, bd, bdl, tpf, tplf, custom";

    /// Every preset (each kind but `Custom`), in the order of [`Self::NAMES`].
    pub const PRESETS: [TopologyKind; 6] = [
        TopologyKind::Pf,
        TopologyKind::Plf,
        TopologyKind::Bd,
        TopologyKind::Bdl,
        TopologyKind::Tpf,
        TopologyKind::Tplf,
    ];
}

/// Weights of the V2V graph: `adjacency[i-1][j-1] = a_ij` for followers, `pinning[i-1] = a_i0`.
#[derive(Debug, Clone, PartialEq)]
pub struct Topology {
    /// `a_ij`: follower i hears follower j (1-based ids stored 0-based).
    pub adjacency: Vec<Vec<f64>>,
    /// `a_i0`: follower i hears the leader.
    pub pinning: Vec<f64>,
}

impl Topology {
    /// Builds a preset for `n` followers. The predecessor of follower 1 is the leader, so links
    /// "to vehicle 0" add to the pinning weight (plf gives `a_10 = 2`).
    pub fn preset(kind: TopologyKind, n: usize) -> Option<Self> {
        let mut t = Self {
            adjacency: vec![vec![0.0; n]; n],
            pinning: vec![0.0; n],
        };
        let (back, forward, leader) = match kind {
            TopologyKind::Pf => (1, false, false),
            TopologyKind::Plf => (1, false, true),
            TopologyKind::Bd => (1, true, false),
            TopologyKind::Bdl => (1, true, true),
            TopologyKind::Tpf => (2, false, false),
            TopologyKind::Tplf => (2, false, true),
            TopologyKind::Custom => return None,
        };
        for i in 1..=n {
            for d in 1..=back {
                if d <= i {
                    t.add_link(i - d, i);
                }
            }
            if forward && i < n {
                t.add_link(i + 1, i);
            }
            if leader {
                t.add_link(0, i);
            }
        }
        Some(t)
    }

    fn add_link(&mut self, from: usize, to: usize) {
        if from == 0 {
            self.pinning[to - 1] += 1.0;
        } else {
            self.adjacency[to - 1][from - 1] += 1.0;
        }
    }

    /// Number of followers.
    pub fn followers(&self) -> usize {
        self.pinning.len()
    }

    /// Weight `a_ij` with `j = 0` for the leader (ids 1-based for followers).
    pub fn weight(&self, i: usize, j: usize) -> f64 {
        if j == 0 {
            self.pinning[i - 1]
        } else {
            self.adjacency[i - 1][j - 1]
        }
    }

    /// Sources follower `i` hears, with their weights, leader first.
    pub fn neighbours(&self, i: usize) -> Vec<(usize, f64)> {
        (0..=self.followers())
            .filter(|&j| j != i)
            .map(|j| (j, self.weight(i, j)))
            .filter(|&(_, w)| w != 0.0)
            .collect()
    }

    /// Every V2V link `(from, to)` that carries packets.
    pub fn links(&self) -> Vec<(usize, usize)> {
        (1..=self.followers())
            .flat_map(|i| self.neighbours(i).into_iter().map(move |(j, _)| (j, i)))
            .collect()
    }

    /// For every sender j = 0..=N, the followers that hear it: the network's fan-out, computed
    /// once so that forwarding loops never rescan the topology.
    pub fn receivers(&self) -> Vec<Vec<usize>> {
        let n = self.followers();
        (0..=n)
            .map(|j| {
                (1..=n)
                    .filter(|&i| i != j && self.weight(i, j) != 0.0)
                    .collect()
            })
            .collect()
    }

    /// `H = L + diag(a_i0)` with `L` the Laplacian of the follower adjacency.
    pub fn h_matrix(&self) -> DMatrix<f64> {
        let n = self.followers();
        DMatrix::from_fn(n, n, |r, c| {
            if r == c {
                self.adjacency[r].iter().sum::<f64>() - self.adjacency[r][r] + self.pinning[r]
            } else {
                -self.adjacency[r][c]
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plf_six_followers_is_thesis_l_plus_delta() {
        let h = Topology::preset(TopologyKind::Plf, 6).map(|t| t.h_matrix());
        let h = h.unwrap_or_else(|| DMatrix::zeros(1, 1));
        let mut want = DMatrix::<f64>::zeros(6, 6);
        for i in 0..6 {
            want[(i, i)] = 2.0;
            if i > 0 {
                want[(i, i - 1)] = -1.0;
            }
        }
        assert_eq!(h, want);
    }

    #[test]
    fn presets_have_expected_links() {
        let pf = Topology::preset(TopologyKind::Pf, 3).unwrap_or_else(|| unreachable!());
        assert_eq!(pf.links(), vec![(0, 1), (1, 2), (2, 3)]);
        let bd = Topology::preset(TopologyKind::Bd, 3).unwrap_or_else(|| unreachable!());
        assert_eq!(bd.links(), vec![(0, 1), (2, 1), (1, 2), (3, 2), (2, 3)]);
        let tplf = Topology::preset(TopologyKind::Tplf, 3).unwrap_or_else(|| unreachable!());
        assert_eq!(tplf.weight(1, 0), 2.0);
        assert_eq!(tplf.weight(2, 0), 2.0);
        assert_eq!(tplf.weight(3, 0), 1.0);
        assert_eq!(tplf.weight(3, 1), 1.0);
        assert_eq!(tplf.weight(3, 2), 1.0);
        let tpf = Topology::preset(TopologyKind::Tpf, 3).unwrap_or_else(|| unreachable!());
        assert_eq!(tpf.weight(1, 0), 1.0);
        assert_eq!(tpf.weight(2, 0), 1.0);
        assert_eq!(tpf.h_matrix()[(2, 2)], 2.0);
    }
}
