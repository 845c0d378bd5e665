//! `[platoon]` topology: a preset, or a checked custom adjacency and pinning.

use super::checks::Checker;
use super::schema::PlatoonSection;
use super::ConfigError;
use crate::core::topology::{Topology, TopologyKind};

/// The topology `[platoon]` asks for, `n` followers.
pub(super) fn build_topology(
    ck: &Checker,
    p: &PlatoonSection,
    n: usize,
) -> Result<Topology, ConfigError> {
    if p.topology != TopologyKind::Custom {
        if p.adjacency.is_some() || p.pinning.is_some() {
            return Err(ck.err(
                "platoon.adjacency",
                "adjacency/pinning are only read with topology = \"custom\"",
            ));
        }
        return Topology::preset(p.topology, n)
            .ok_or_else(|| ck.err("platoon.topology", "not a preset"));
    }
    let adj = p
        .adjacency
        .as_ref()
        .ok_or_else(|| ck.err("platoon.adjacency", "required with topology = \"custom\""))?;
    let pin = p
        .pinning
        .as_ref()
        .ok_or_else(|| ck.err("platoon.pinning", "required with topology = \"custom\""))?;
    if adj.len() != n {
        return Err(ck.err(
            "platoon.adjacency",
            format!("needs {n} rows (one per follower), got {}", adj.len()),
        ));
    }
    let mut adjacency = Vec::with_capacity(n);
    for (i, row) in adj.iter().enumerate() {
        let row = ck.vector(&format!("platoon.adjacency[{i}]"), row, n)?;
        for (j, w) in row.iter().enumerate() {
            ck.non_negative(&format!("platoon.adjacency[{i}][{j}]"), *w)?;
        }
        if row[i] != 0.0 {
            return Err(ck.err(
                &format!("platoon.adjacency[{i}][{i}]"),
                "a follower cannot listen to itself",
            ));
        }
        adjacency.push(row);
    }
    let pinning = ck.vector("platoon.pinning", pin, n)?;
    for (i, w) in pinning.iter().enumerate() {
        ck.non_negative(&format!("platoon.pinning[{i}]"), *w)?;
    }
    if pinning.iter().all(|&w| w == 0.0) {
        return Err(ck.err(
            "platoon.pinning",
            "no follower hears the leader: H = L + diag(pinning) is singular",
        ));
    }
    Ok(Topology { adjacency, pinning })
}
