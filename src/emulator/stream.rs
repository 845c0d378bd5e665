//! The plant's streamed record of the run, one line per control step, flushed as it goes so
//! that a run that dies keeps its trajectory up to the fault. The launcher rebuilds the
//! core's `Trajectory` from it and writes the usual outputs.

use crate::core::Trajectory;
use nalgebra::Vector3;
use std::io::{BufRead, Write};
use std::path::Path;

/// File name inside the run's `processes/` folder.
pub const STREAM_FILE: &str = "plant_trajectory.csv";

/// Fields per follower on a line: `p,v,a,u,mode,attacked,kinds`.
const FOLLOWER_FIELDS: usize = 7;

/// Appends one line per control step: `k,t,leader p,v,a` then `p,v,a,u,mode,attacked,kinds`
/// per follower (`kinds` the bits of [`crate::core::RuleKind::bit`]).
pub struct TrajectoryStream<W: Write> {
    out: W,
}

impl<W: Write> TrajectoryStream<W> {
    /// Wraps a writer (a `BufWriter<File>` in the plant).
    pub fn new(out: W) -> Self {
        Self { out }
    }

    /// Writes step `k` (floats in shortest round-trip form, so the reader gets the same bits).
    #[allow(clippy::too_many_arguments)]
    pub fn write_step(
        &mut self,
        k: u64,
        t: f64,
        leader: &Vector3<f64>,
        followers: &[Vector3<f64>],
        u: &[f64],
        degraded: &[bool],
        attacked: &[bool],
        kinds: &[u8],
    ) -> std::io::Result<()> {
        write!(
            self.out,
            "{k},{t},{},{},{}",
            leader[0], leader[1], leader[2]
        )?;
        let flags = degraded.iter().zip(attacked).zip(kinds);
        for ((x, ui), ((d, a), kind)) in followers.iter().zip(u).zip(flags) {
            write!(
                self.out,
                ",{},{},{},{},{},{},{kind}",
                x[0],
                x[1],
                x[2],
                ui,
                u8::from(*d),
                u8::from(*a)
            )?;
        }
        writeln!(self.out)
    }

    /// Flushes to the OS.
    pub fn flush(&mut self) -> std::io::Result<()> {
        self.out.flush()
    }
}

/// Rebuilds the trajectory from a stream file; a truncated last line (a crash mid-write) is
/// dropped.
pub fn read_stream(path: &Path, followers: usize, gap: f64) -> std::io::Result<Trajectory> {
    let f = std::fs::File::open(path)?;
    let mut traj = Trajectory::new(followers);
    let mut states = vec![Vector3::zeros(); followers];
    let mut u = vec![0.0; followers];
    let mut degraded = vec![false; followers];
    let mut attacked = vec![false; followers];
    let mut kinds = vec![0u8; followers];
    for line in std::io::BufReader::new(f).lines() {
        let line = line?;
        let fields: Vec<&str> = line.split(',').collect();
        if fields.len() != 2 + 3 + FOLLOWER_FIELDS * followers {
            break;
        }
        let num = |s: &str| s.parse::<f64>().ok();
        let (Some(k), Some(t)) = (fields[0].parse::<u64>().ok(), num(fields[1])) else {
            break;
        };
        let (Some(lp), Some(lv), Some(la)) = (num(fields[2]), num(fields[3]), num(fields[4]))
        else {
            break;
        };
        let mut ok = true;
        for i in 0..followers {
            let b = 5 + FOLLOWER_FIELDS * i;
            match (
                num(fields[b]),
                num(fields[b + 1]),
                num(fields[b + 2]),
                num(fields[b + 3]),
                fields[b + 6].parse::<u8>().ok(),
            ) {
                (Some(p), Some(v), Some(a), Some(ui), Some(kind)) => {
                    states[i] = Vector3::new(p, v, a);
                    u[i] = ui;
                    degraded[i] = fields[b + 4] == "1";
                    attacked[i] = fields[b + 5] == "1";
                    kinds[i] = kind;
                }
                _ => ok = false,
            }
        }
        if !ok {
            break;
        }
        let leader = Vector3::new(lp, lv, la);
        traj.record(k, t, leader, &states, &u, &degraded, &attacked, &kinds, gap);
    }
    Ok(traj)
}
