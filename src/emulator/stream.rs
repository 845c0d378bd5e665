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
    /// The line being built (kept, so a step allocates nothing once it has grown).
    line: Vec<u8>,
}

impl<W: Write> TrajectoryStream<W> {
    /// Wraps a writer (a `BufWriter<File>` in the plant).
    pub fn new(out: W) -> Self {
        Self {
            out,
            line: Vec::with_capacity(1024),
        }
    }

    /// Writes step `k` (floats in shortest round-trip form, so the reader gets the same bits;
    /// zmij and itoa instead of `write!`, which cost half the plant's time per step at
    /// 1 kHz).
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
        let line = &mut self.line;
        line.clear();
        let mut floats = zmij::Buffer::new();
        let mut ints = itoa::Buffer::new();
        line.extend_from_slice(ints.format(k).as_bytes());
        for x in [t, leader[0], leader[1], leader[2]] {
            line.push(b',');
            line.extend_from_slice(floats.format(x).as_bytes());
        }
        let flags = degraded.iter().zip(attacked).zip(kinds);
        for ((x, ui), ((d, a), kind)) in followers.iter().zip(u).zip(flags) {
            for v in [x[0], x[1], x[2], *ui] {
                line.push(b',');
                line.extend_from_slice(floats.format(v).as_bytes());
            }
            line.extend_from_slice(&[b',', b'0' + u8::from(*d), b',', b'0' + u8::from(*a)]);
            line.push(b',');
            line.extend_from_slice(ints.format(*kind).as_bytes());
        }
        line.push(b'\n');
        self.out.write_all(line)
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

#[cfg(test)]
mod tests {
    use super::*;

    /// Every float comes back with its bits, whatever its form (exponents, signed zero,
    /// subnormals, non-finite values of a diverged run), and the flags and kinds with it.
    #[test]
    fn a_streamed_step_reads_back_bit_for_bit() {
        let values = [
            0.1,
            -0.0,
            1e21,
            1.5e-7,
            f64::MIN_POSITIVE / 8.0,
            f64::MAX,
            -123.456789012345,
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            15.0,
            1.0 / 3.0,
        ];
        let followers: Vec<_> = values
            .chunks(3)
            .map(|c| Vector3::new(c[0], c[1], c[2]))
            .collect();
        let n = followers.len();
        let u: Vec<f64> = values.iter().rev().take(n).copied().collect();
        let degraded = [true, false, true, false];
        let attacked = [false, true, true, false];
        let kinds = [0u8, 3, 255, 16];
        let leader = Vector3::new(-7.25, 15.0, 2.0);
        let mut bytes = Vec::new();
        let mut stream = TrajectoryStream::new(&mut bytes);
        for k in [0, 1, 12345] {
            let t = k as f64 * 0.001;
            let flags = (&degraded[..], &attacked[..], &kinds[..]);
            let (d, a, kind) = flags;
            stream
                .write_step(k, t, &leader, &followers, &u, d, a, kind)
                .unwrap();
        }
        let path = std::env::temp_dir().join(format!("stream-test-{}.csv", std::process::id()));
        std::fs::write(&path, &bytes).unwrap();
        let traj = read_stream(&path, n, 10.0).unwrap();
        std::fs::remove_file(&path).unwrap();
        assert_eq!(traj.leader.len(), 3);
        assert_eq!(traj.rows.len(), 3 * n);
        let bits = |x: f64| x.to_bits();
        for (r, row) in traj.rows.iter().enumerate() {
            let i = r % n;
            assert_eq!(row.vehicle, i + 1);
            for (got, want) in [row.p, row.v, row.a].into_iter().zip(followers[i].iter()) {
                assert_eq!(bits(got), bits(*want), "row {r}: {got} != {want}");
            }
            assert_eq!(bits(row.u), bits(u[i]));
            assert_eq!(row.mode, u8::from(degraded[i]));
            assert_eq!(row.attacked, u8::from(attacked[i]));
            assert_eq!(row.kinds, kinds[i]);
        }
        assert_eq!(traj.rows[2 * n].k, 12345);
        assert_eq!(bits(traj.rows[2 * n].t), bits(12345.0 * 0.001));
    }
}
