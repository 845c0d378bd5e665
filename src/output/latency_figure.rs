//! The latency outputs of an emulator run (docs/formats.md): `latency.csv` (percentiles per
//! path), `latency.svg` (HDR percentile curves: the processing paths on one panel, the
//! pickup of V2V packets, which waits for the next sample by design, on its own), and for
//! real-time runs `latency_timeline.csv` / `latency_timeline.svg` (the control loop's p99
//! per second, the seconds with deadline misses shaded).

use super::plot::{self, Panel, Series, Shading};
use super::{write_text, LatencyPath, LatencyStats, OutputError};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// One second of the plant's control loop in real time (`[second, second + 1)` of simulated
/// time; wall time is that over `--speed`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct TimelineSecond {
    /// Start of the second (s).
    pub second: u64,
    /// Commands answering a step of that second.
    pub samples: u64,
    /// Their median control-loop latency (µs, within 9 %), null without samples.
    #[serde(default)]
    pub p50_us: Option<f64>,
    /// Their 99th percentile control-loop latency (µs, within 9 %), null without samples.
    pub p99_us: Option<f64>,
    /// Their largest (µs), null without samples.
    pub max_us: Option<f64>,
    /// Commands that missed their period's end.
    pub deadline_misses: u64,
    /// Of those, missed because the plant stalled (docs/benchmarks.md).
    #[serde(default)]
    pub misses_stall: u64,
    /// Of those, missed because the vehicle answered late.
    #[serde(default)]
    pub misses_vehicle_late: u64,
    /// Of those, unexplained.
    #[serde(default)]
    pub misses_other: u64,
    /// Gate only: V2V packets of that second late at the gate.
    #[serde(default)]
    pub gate_late: u64,
}

/// What the latency figures draw, read back from the processes' reports.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LatencyRecord {
    /// Per path its HDR percentile curve `(quantile, µs)`.
    pub curves: BTreeMap<LatencyPath, Vec<(f64, f64)>>,
    /// The plant's per-second timeline (empty in lockstep).
    pub timeline: Vec<TimelineSecond>,
}

/// Header of `latency.csv`.
pub const LATENCY_HEADER: &str = "path,p50_us,p90_us,p99_us,p999_us,max_us,samples";
/// Header of `latency_timeline.csv`.
pub const TIMELINE_HEADER: &str = "second,samples,p99_us,max_us,deadline_misses";

/// Writes the latency files into `dir`: `latency.csv` and `latency.svg` when there are
/// percentiles, the timeline files when the record has a timeline. `deadline_us` is the
/// control period in wall time, the deadline of every command.
pub fn write_latency(
    dir: &Path,
    stats: Option<&BTreeMap<LatencyPath, LatencyStats>>,
    record: &LatencyRecord,
    deadline_us: f64,
) -> Result<(), OutputError> {
    if let Some(stats) = stats {
        let mut csv = format!("{LATENCY_HEADER}\n");
        for (name, l) in stats {
            csv.push_str(&format!(
                "{name},{},{},{},{},{},{}\n",
                l.p50, l.p90, l.p99, l.p999, l.max, l.samples
            ));
        }
        write_text(dir, "latency.csv", &csv)?;
        write_text(dir, "latency.svg", &render_percentiles(record, deadline_us))?;
    }
    if !record.timeline.is_empty() {
        write_text(dir, "latency_timeline.csv", &timeline_csv(&record.timeline))?;
        write_text(
            dir,
            "latency_timeline.svg",
            &plot::render(&[timeline_panel(&record.timeline, deadline_us)]),
        )?;
    }
    Ok(())
}

/// The percentile axis: x = log10(1 / (1 - q)), so each further nine is one step right.
fn nines(q: f64) -> f64 {
    if q < 1.0 {
        -(1.0 - q).log10()
    } else {
        f64::INFINITY
    }
}

/// The named ticks of the percentile axis up to `top` nines.
fn percentile_ticks(top: f64) -> Vec<(f64, String)> {
    let names = [
        "50%", "90%", "99%", "99.9%", "99.99%", "99.999%", "99.9999%",
    ];
    let qs = [0.5, 0.9, 0.99, 0.999, 0.9999, 0.99999, 0.999999];
    qs.iter()
        .zip(names)
        .map(|(&q, n)| (nines(q), n.to_string()))
        .filter(|(x, _)| *x <= top + 1e-9)
        .collect()
}

/// The HDR panel of `paths` (those of them the record has).
fn percentile_panel(record: &LatencyRecord, paths: &[LatencyPath], title: &str) -> Panel {
    let series: Vec<Series> = paths
        .iter()
        .filter_map(|p| record.curves.get(p).map(|c| (p, c)))
        .map(|(p, c)| Series {
            label: p.name().to_string(),
            points: c.iter().map(|&(q, us)| (nines(q), us)).collect(),
        })
        .collect();
    let reach = series
        .iter()
        .flat_map(|s| s.points.iter().map(|p| p.0))
        .fold(0.0, f64::max);
    // At least to 99.99 %, so that every run's axis reads the same.
    let top = reach.max(4.0).ceil();
    Panel {
        title: title.into(),
        x_label: "percentile".into(),
        y_label: "latency (µs, log scale)".into(),
        series,
        log_y: true,
        x_range: Some((0.0, top)),
        x_ticks: percentile_ticks(top),
        markers: true,
        ..Panel::default()
    }
}

/// The deadline line and a y range that holds it and the data.
fn with_deadline(mut p: Panel, deadline_us: f64) -> Panel {
    let (lo, hi) = p
        .series
        .iter()
        .flat_map(|s| s.points.iter().map(|q| q.1))
        .filter(|v| *v > 0.0 && v.is_finite())
        .fold((deadline_us, deadline_us), |(a, b), v| (a.min(v), b.max(v)));
    if deadline_us > 0.0 && deadline_us.is_finite() {
        p.hlines.push((
            deadline_us,
            format!("control deadline (period) {}", fmt_us(deadline_us)),
        ));
        p.y_range = Some((lo / 1.5, hi * 1.5));
    }
    p
}

/// A latency with its unit: µs below 1 ms, ms above.
fn fmt_us(us: f64) -> String {
    if us >= 1000.0 {
        format!("{} ms", us / 1000.0)
    } else {
        format!("{us} µs")
    }
}

/// `latency.svg`: two panels, the processing paths and the V2V pickup.
pub fn render_percentiles(record: &LatencyRecord, deadline_us: f64) -> String {
    let pickup = [LatencyPath::V2vPickup, LatencyPath::OutsideV2vPickup];
    let processing: Vec<LatencyPath> = LatencyPath::ALL
        .into_iter()
        .filter(|p| !pickup.contains(p))
        .collect();
    let left = percentile_panel(record, &processing, "Latency per path (HDR percentiles)");
    let right = percentile_panel(record, &pickup, "V2V pickup (waits for the next sample)");
    plot::render(&[
        with_deadline(left, deadline_us),
        with_deadline(right, deadline_us),
    ])
}

/// `latency_timeline.csv`, one line per second (empty cells for a second without samples).
fn timeline_csv(timeline: &[TimelineSecond]) -> String {
    let opt = |v: Option<f64>| v.map(|x| x.to_string()).unwrap_or_default();
    let mut csv = format!("{TIMELINE_HEADER}\n");
    for s in timeline {
        csv.push_str(&format!(
            "{},{},{},{},{}\n",
            s.second,
            s.samples,
            opt(s.p99_us),
            opt(s.max_us),
            s.deadline_misses
        ));
    }
    csv
}

/// The timeline panel: p99 and max of the control loop per second (drawn at the second's
/// middle), the deadline, the seconds with misses shaded.
pub fn timeline_panel(timeline: &[TimelineSecond], deadline_us: f64) -> Panel {
    let at = |s: &TimelineSecond, v: Option<f64>| (s.second as f64 + 0.5, v.unwrap_or(f64::NAN));
    let misses: u64 = timeline.iter().map(|s| s.deadline_misses).sum();
    let panel = Panel {
        title: format!("control_loop per second ({misses} deadline misses)"),
        x_label: "time t (s)".into(),
        y_label: "control_loop latency (µs, log scale)".into(),
        series: vec![
            Series {
                label: "p99".into(),
                points: timeline.iter().map(|s| at(s, s.p99_us)).collect(),
            },
            Series {
                label: "max".into(),
                points: timeline.iter().map(|s| at(s, s.max_us)).collect(),
            },
        ],
        shading: vec![Shading {
            label: "deadline misses".into(),
            colour: "#d62728",
            intervals: timeline
                .iter()
                .filter(|s| s.deadline_misses > 0)
                .map(|s| (s.second as f64, s.second as f64 + 1.0))
                .collect(),
        }],
        log_y: true,
        x_range: Some((0.0, timeline.len() as f64)),
        markers: true,
        ..Panel::default()
    };
    with_deadline(panel, deadline_us)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentile_axis_is_in_nines() {
        assert!((nines(0.99) - 2.0).abs() < 1e-9 && nines(0.0) == 0.0);
        let labels: Vec<String> = percentile_ticks(4.0).into_iter().map(|t| t.1).collect();
        assert_eq!(labels, ["50%", "90%", "99%", "99.9%", "99.99%"]);
    }

    #[test]
    fn pickup_has_its_own_panel_and_the_deadline_is_drawn() {
        let record = LatencyRecord {
            curves: BTreeMap::from([
                (LatencyPath::ControlLoop, vec![(0.0, 40.0), (0.99, 90.0)]),
                (LatencyPath::VehicleWakeup, vec![(0.0, 40.0), (0.99, 90.0)]),
                (
                    LatencyPath::V2vPickup,
                    vec![(0.0, 9000.0), (0.99, 10_000.0)],
                ),
            ]),
            timeline: Vec::new(),
        };
        let svg = render_percentiles(&record, 10_000.0);
        assert_eq!(svg.matches("control deadline (period) 10 ms").count(), 2);
        assert!(svg.contains("V2V pickup") && svg.contains("99.99%"));
        // Both overlapping paths have a legend entry and their own dash pattern.
        assert!(svg.contains(">control_loop<") && svg.contains(">vehicle_wakeup<"));
        assert!(svg.contains(r#"stroke-dasharray="7,3""#));
    }

    #[test]
    fn timeline_shades_the_seconds_with_misses() {
        let second = |i: u64, misses: u64| TimelineSecond {
            second: i,
            samples: 100,
            p99_us: Some(80.0),
            max_us: Some(200.0),
            deadline_misses: misses,
            ..TimelineSecond::default()
        };
        let p = timeline_panel(&[second(0, 0), second(1, 3), second(2, 0)], 10_000.0);
        assert_eq!(p.shading[0].intervals, vec![(1.0, 2.0)]);
        assert!(p.title.contains("3 deadline misses"));
        let csv = timeline_csv(&[second(1, 3)]);
        assert_eq!(csv, format!("{TIMELINE_HEADER}\n1,100,80,200,3\n"));
    }
}
