//! DoS schedules: half-open windows `[start, end)` and the links they hit (docs/step-order.md, docs/formats.md).

use super::model::TIME_TOLERANCE;
use super::rng::{mix, unit, SplitMix64};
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
    /// The targets as `attacks.csv` writes them: `all`, `leader`, or `from>to` links joined
    /// by `;` (no comma, so the field needs no quoting).
    pub fn label(&self) -> String {
        match self {
            DosTargets::All => "all".into(),
            DosTargets::Leader => "leader".into(),
            DosTargets::Links(l) => l
                .iter()
                .map(|(f, t)| format!("{f}>{t}"))
                .collect::<Vec<_>>()
                .join(";"),
        }
    }

    /// Whether the link `from -> to` is targeted.
    pub fn covers(&self, from: usize, to: usize) -> bool {
        match self {
            DosTargets::All => true,
            DosTargets::Leader => from == 0,
            DosTargets::Links(l) => l.iter().any(|&(f, t)| f == from && t == to),
        }
    }
}

/// A DoS schedule: windows plus targets, and optional random packet loss on top.
#[derive(Debug, Clone, PartialEq)]
pub struct DosSchedule {
    /// Windows sorted by start, non-overlapping.
    pub windows: Vec<DosWindow>,
    /// Links the windows hit.
    pub targets: DosTargets,
    /// Bernoulli loss on the targeted links outside (and inside) the windows.
    pub loss: Option<PacketLoss>,
    /// Where the windows come from (what `attacks.csv` names as their kind).
    pub origin: WindowOrigin,
}

/// The rule that produced a schedule's windows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum WindowOrigin {
    /// Explicit `windows`.
    #[default]
    Explicit,
    /// `generator = "periodic"`.
    Periodic,
    /// `generator = "random"`.
    Random,
}

impl WindowOrigin {
    /// The name in `attacks.csv`: `window`, `periodic` or `random`.
    pub fn name(self) -> &'static str {
        match self {
            WindowOrigin::Explicit => "window",
            WindowOrigin::Periodic => "periodic",
            WindowOrigin::Random => "random",
        }
    }
}

/// Bernoulli packet loss: each packet on a targeted link is lost with `probability`, decided by
/// a hash of `(seed, from, to, send step)` so that every engine drops the same packets.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PacketLoss {
    /// Loss probability in [0, 1].
    pub probability: f64,
    /// Seed of the hash.
    pub seed: u64,
}

impl PacketLoss {
    /// Whether the packet `from -> to` sent at control step `step` is lost.
    pub fn drops(&self, from: usize, to: usize, step: u64) -> bool {
        let mut h = mix(self.seed ^ 0x5851_F42D_4C95_7F2D);
        h = mix(h ^ from as u64);
        h = mix(h ^ (to as u64).rotate_left(32));
        h = mix(h ^ step);
        unit(h) < self.probability
    }
}

/// Realised statistics of a schedule over a horizon `[0, H)`, in the thesis's terms
/// (Assumptions 1-2): `n(t1,t2) <= eta + (t2-t1)/tau_D` and
/// `|attacked time in [t1,t2]| <= T0 + (t2-t1)/tau_a` for every interval inside the horizon,
/// with the rates taken as the realised ones (`1/tau_D = frequency`, `1/tau_a = fraction`) and
/// the offsets as the smallest that make the bounds hold.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct AttackStats {
    /// Fraction of the horizon under attack.
    pub fraction: f64,
    /// Number of onsets within the horizon.
    pub onsets: usize,
    /// Onsets per second.
    pub frequency: f64,
    /// Duration offset T_0 (s) with rate `fraction`.
    #[serde(rename = "T0")]
    pub t0: f64,
    /// 1 / fraction (null without attack).
    pub tau_a: Option<f64>,
    /// Onset offset eta with rate `frequency`.
    pub eta: f64,
    /// 1 / frequency (null without onsets).
    #[serde(rename = "tau_D")]
    pub tau_d: Option<f64>,
}

/// A window verdict and the control steps `from..=to` it holds for ([`DosSchedule::span_at`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WindowSpan {
    /// Whether a window holds these steps' times.
    pub active: bool,
    /// The step the verdict was found at.
    pub from: u64,
    /// The last step before the next window edge (`u64::MAX`: none).
    pub to: u64,
}

impl WindowSpan {
    /// Whether the verdict is known for `step`.
    pub fn holds(&self, step: u64) -> bool {
        self.from <= step && step <= self.to
    }
}

/// The largest step `s >= step` whose time `s * dt` (plus the grid tolerance) is still before
/// `edge`, found with the same arithmetic as [`DosSchedule::active_at`] (so a cached verdict is
/// exactly the one a search would give); `step` itself when that cannot be settled in a few
/// tries (far out, where steps stop being distinct times).
fn last_step_before(edge: f64, step: u64, dt: f64) -> u64 {
    let before = |s: u64| s as f64 * dt + TIME_TOLERANCE < edge;
    if edge == f64::INFINITY {
        return u64::MAX;
    }
    // NaN-safe: a dt that is not positive (or NaN) gives no grid to cache over.
    if dt.is_nan() || dt <= 0.0 || !edge.is_finite() {
        return step;
    }
    let guess = ((edge - TIME_TOLERANCE) / dt).floor();
    let mut s = if guess >= u64::MAX as f64 {
        return step;
    } else if guess > step as f64 {
        guess as u64
    } else {
        step
    };
    for _ in 0..4 {
        if s == step || before(s) {
            break;
        }
        s -= 1;
    }
    if !before(s) {
        return step;
    }
    for _ in 0..4 {
        if s == u64::MAX || !before(s + 1) {
            return s;
        }
        s += 1;
    }
    step
}

impl DosSchedule {
    /// No attack at all.
    pub fn none() -> Self {
        Self {
            windows: Vec::new(),
            targets: DosTargets::All,
            loss: None,
            origin: WindowOrigin::Explicit,
        }
    }

    /// Whether some window is active at `t` (half-open, with the grid tolerance). Windows are
    /// sorted and disjoint, so only the last one starting at or before `t` can hold it: a
    /// binary search keeps long random schedules cheap (this runs for every packet).
    pub fn active_at(&self, t: f64) -> bool {
        let x = t + TIME_TOLERANCE;
        let n = self.windows.partition_point(|w| w.start <= x);
        n > 0 && x < self.windows[n - 1].end
    }

    /// [`Self::active_at`] at control step `step` (time `step * control_dt`), with the steps
    /// the verdict holds for: callers walking the steps in order search the windows again
    /// only at an edge.
    pub fn span_at(&self, step: u64, control_dt: f64) -> WindowSpan {
        let x = step as f64 * control_dt + TIME_TOLERANCE;
        let n = self.windows.partition_point(|w| w.start <= x);
        let active = n > 0 && x < self.windows[n - 1].end;
        let edge = if active {
            self.windows[n - 1].end
        } else {
            self.windows.get(n).map_or(f64::INFINITY, |w| w.start)
        };
        WindowSpan {
            active,
            from: step,
            to: last_step_before(edge, step, control_dt),
        }
    }

    /// [`Self::active_at`] at control step `step` through the cache `span` (searched again only
    /// when `step` is outside the span it holds).
    pub fn active_cached(&self, span: &mut Option<WindowSpan>, step: u64, control_dt: f64) -> bool {
        match span {
            Some(sp) if sp.holds(step) => sp.active,
            _ => {
                let sp = self.span_at(step, control_dt);
                *span = Some(sp);
                sp.active
            }
        }
    }

    /// Whether a packet on `from -> to` sent at control step `step` (time `t`) is withheld:
    /// by a DoS window, or by the Bernoulli loss.
    pub fn withholds(&self, from: usize, to: usize, step: u64, t: f64) -> bool {
        self.withholds_when(from, to, step, self.active_at(t))
    }

    /// [`Self::withholds`] with the window verdict of the send time given (`active`), so that
    /// callers looking at many links of one step search the windows once.
    pub fn withholds_when(&self, from: usize, to: usize, step: u64, active: bool) -> bool {
        self.targets.covers(from, to)
            && (active || self.loss.is_some_and(|l| l.drops(from, to, step)))
    }

    /// Windows clipped to `[0, horizon)`, empty ones dropped.
    fn clipped(&self, horizon: f64) -> impl Iterator<Item = (f64, f64)> + '_ {
        self.windows
            .iter()
            .map(move |w| (w.start.max(0.0), w.end.min(horizon)))
            .filter(|(s, e)| e > s)
    }

    /// Smallest `T0` with `|attacked time in [t1, t2]| <= T0 + rate (t2 - t1)` for every
    /// interval inside `[0, horizon)`. The worst interval starts at a window start and ends at
    /// a window end, so this is a maximum-subarray scan over the windows.
    pub fn duration_offset(&self, horizon: f64, rate: f64) -> f64 {
        let mut best = 0.0f64;
        let mut cur = 0.0f64;
        let mut last_end: Option<f64> = None;
        for (s, e) in self.clipped(horizon) {
            let gap = last_end.map_or(0.0, |le| (s - le).max(0.0));
            cur = (cur - rate * gap).max(0.0) + (1.0 - rate) * (e - s);
            best = best.max(cur);
            last_end = Some(e);
        }
        best
    }

    /// Smallest `eta` with `n(t1, t2) <= eta + rate (t2 - t1)` for every interval inside
    /// `[0, horizon)` (n counts onsets in `[t1, t2)`; the worst interval starts at an onset and
    /// ends just after one).
    pub fn onset_offset(&self, horizon: f64, rate: f64) -> f64 {
        let mut best = 0.0f64;
        let mut cur = 0.0f64;
        let mut last: Option<f64> = None;
        for w in self.windows.iter().filter(|w| Self::onset_in(w, horizon)) {
            let gap = last.map_or(0.0, |l| w.start - l);
            cur = (cur - rate * gap).max(0.0) + 1.0;
            best = best.max(cur);
            last = Some(w.start);
        }
        best
    }

    fn onset_in(w: &DosWindow, horizon: f64) -> bool {
        w.start >= -TIME_TOLERANCE && w.start < horizon - TIME_TOLERANCE
    }

    /// Fraction of `[0, horizon)` under attack, onsets in it, their frequency and the
    /// Assumption 1-2 offsets at those realised rates.
    pub fn stats(&self, horizon: f64) -> AttackStats {
        let covered = self.clipped(horizon).fold(0.0, |acc, (s, e)| acc + (e - s));
        let onsets = self
            .windows
            .iter()
            .filter(|w| Self::onset_in(w, horizon))
            .count();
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
            t0: self.duration_offset(horizon, fraction),
            tau_a: (fraction > 0.0).then(|| 1.0 / fraction),
            eta: self.onset_offset(horizon, frequency),
            tau_d: (frequency > 0.0).then(|| 1.0 / frequency),
        }
    }
}

/// The gate's forwarding rule: a packet passes unless its link is under DoS at its send time
/// or the Bernoulli loss drops it (a function of the send step, so every engine agrees).
pub fn gate_forwards(
    schedule: &DosSchedule,
    from: usize,
    to: usize,
    send_step: u64,
    send_time: f64,
) -> bool {
    !schedule.withholds(from, to, send_step, send_time)
}

/// Periodic DoS: onsets at `start + phase + k period`, each lasting `duration`, clipped to
/// `[start, stop)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PeriodicSpec {
    /// Time between onsets (s).
    pub period: f64,
    /// Length of each window (s), `0 < duration < period`.
    pub duration: f64,
    /// First onset after `start` (s), in `[0, period)`.
    pub phase: f64,
    /// No attack before this time (s).
    pub start: f64,
    /// No attack from this time on (s).
    pub stop: f64,
}

impl PeriodicSpec {
    /// The windows of the pattern.
    pub fn windows(&self) -> Vec<DosWindow> {
        self.windows_before(f64::INFINITY)
    }

    /// The windows with an onset before `horizon` (s): generation stops there, so a `stop`
    /// far beyond a run's end costs nothing.
    pub fn windows_before(&self, horizon: f64) -> Vec<DosWindow> {
        let last = self.stop.min(horizon);
        let mut out = Vec::new();
        let mut k = 0u64;
        loop {
            // Multiply rather than accumulate, so onsets stay on the decimal grid.
            let s = self.start + self.phase + k as f64 * self.period;
            if s >= last - TIME_TOLERANCE {
                break;
            }
            let e = (s + self.duration).min(self.stop);
            out.push(DosWindow { start: s, end: e });
            k += 1;
        }
        out
    }
}

/// Random (aperiodic) DoS regulated so that every realised schedule meets the thesis's
/// Assumptions 1-2 with the given rates and offsets:
/// `n(t1,t2) <= eta + frequency (t2-t1)` and `|attacked in [t1,t2]| <= T0 + fraction (t2-t1)`.
/// Off and on times are drawn uniformly from `mean x [1 - jitter, 1 + jitter]` with means
/// `(1-f)/F` and `f/F` (so the unregulated pattern has the target rates) and then cut by two
/// token buckets, of depth `eta`
/// (onsets, refilled at F) and `T0` (attack time, refilled at f); a bucket that starts full
/// and is never overdrawn bounds consumption over any interval by depth + rate x length.
/// Onsets and ends lie on the control grid, so the gate sees exactly these windows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RandomSpec {
    /// Target onset frequency F = 1/tau_D (onsets/s).
    pub frequency: f64,
    /// Target attacked-time fraction f = 1/tau_a, in [0, 1).
    pub fraction: f64,
    /// Onset offset eta (>= 1).
    pub eta: f64,
    /// Duration offset T0 (s).
    pub t0: f64,
    /// Relative spread of the off and on times, in [0, 1] (0: periodic until a bucket
    /// binds).
    pub jitter: f64,
    /// Seed of the draws.
    pub seed: u64,
    /// No attack before this time (s).
    pub start: f64,
    /// No attack from this time on (s).
    pub stop: f64,
    /// Grid the onsets and ends are placed on (the control period, s).
    pub grid: f64,
}

/// Uniform in `mean x [1 - jitter, 1 + jitter)`, from the schedule's generator.
fn around(rng: &mut SplitMix64, mean: f64, jitter: f64) -> f64 {
    mean * (1.0 + jitter * (2.0 * rng.next_unit() - 1.0))
}

impl RandomSpec {
    /// Time (s) until the buckets at these levels hold a whole onset token and one step's
    /// worth of attack time.
    fn token_wait(&self, onset_level: f64, time_level: f64) -> f64 {
        let need_onset = if onset_level >= 1.0 {
            0.0
        } else {
            (1.0 - onset_level) / self.frequency
        };
        let need_time = (1.0 - self.fraction) * self.grid;
        let wait_time = if time_level >= need_time {
            0.0
        } else {
            (need_time - time_level) / self.fraction
        };
        need_onset.max(wait_time)
    }

    /// The windows of one realisation.
    pub fn windows(&self) -> Vec<DosWindow> {
        self.windows_before(f64::INFINITY)
    }

    /// The windows of one realisation with an onset before `horizon` (s): the draws stop
    /// there, so a `stop` far beyond a run's end costs nothing (earlier windows are the same).
    pub fn windows_before(&self, horizon: f64) -> Vec<DosWindow> {
        let (big_f, f, dt) = (self.frequency, self.fraction, self.grid);
        let mut out = Vec::new();
        if !(big_f > 0.0 && f > 0.0 && dt > 0.0 && f < 1.0) {
            return out;
        }
        let mut rng = SplitMix64::new(mix(self.seed ^ 0xD1B5_4A32_D192_ED03));
        // The schedule's draws have always started at the generator's second output.
        rng.next_u64();
        let mean_on = f / big_f;
        let mean_off = (1.0 - f) / big_f;
        let to_steps_up = |t: f64| (t / dt - 1e-9).ceil() as i64;
        let stop_k = (self.stop / dt + 1e-9).floor() as i64;
        let last_k = stop_k.min((horizon / dt + 1e-9).floor() as i64);
        // Bucket levels at the cursor (the end of the last window, or start).
        let mut cursor_k = to_steps_up(self.start.max(0.0));
        let mut onset_level = self.eta;
        let mut time_level = self.t0;
        let mut first = true;
        loop {
            let cursor = cursor_k as f64 * dt;
            let off = around(&mut rng, mean_off, self.jitter);
            let mut s_k = to_steps_up(cursor + off);
            if !first {
                // At least one step of quiet, so windows never merge into one onset.
                s_k = s_k.max(cursor_k + 1);
            }
            s_k = s_k.max(cursor_k + to_steps_up(self.token_wait(onset_level, time_level)));
            if s_k >= last_k {
                break;
            }
            let elapsed = (s_k - cursor_k) as f64 * dt;
            let on_at_s = (onset_level + big_f * elapsed).min(self.eta);
            let time_at_s = (time_level + f * elapsed).min(self.t0);
            let max_steps = ((time_at_s / ((1.0 - f) * dt)) + 1e-9).floor() as i64;
            let want = around(&mut rng, mean_on, self.jitter);
            let d_k = ((want / dt).round() as i64)
                .clamp(1, max_steps.max(1))
                .min(stop_k - s_k);
            out.push(DosWindow {
                start: s_k as f64 * dt,
                end: (s_k + d_k) as f64 * dt,
            });
            // The onset bucket keeps refilling during the window.
            onset_level = (on_at_s - 1.0 + big_f * d_k as f64 * dt).min(self.eta);
            time_level = (time_at_s - (1.0 - f) * d_k as f64 * dt).max(0.0);
            cursor_k = s_k + d_k;
            first = false;
        }
        out
    }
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
            loss: None,
            origin: WindowOrigin::Explicit,
        }
    }

    #[test]
    fn windows_are_half_open_on_the_grid() {
        let s = case2();
        assert!(!gate_forwards(&s, 0, 1, 0, 0.0));
        assert!(!gate_forwards(&s, 0, 1, 0, 9.99));
        // 1000 * 0.01 is not exactly 10.0 in floating point; the tolerance makes it the end.
        assert!(gate_forwards(&s, 0, 1, 0, 1000.0 * 0.01));
        assert!(gate_forwards(&s, 0, 1, 0, 15.99));
        assert!(!gate_forwards(&s, 0, 1, 0, 1600.0 * 0.01));
    }

    /// A cached span gives, step by step, exactly the verdict of a fresh search, and ends at
    /// an edge (the next step's search would see another window boundary).
    #[test]
    fn spans_agree_with_the_search_at_every_step() {
        let mut s = case2();
        // Touching and one-step windows, edges off the grid and on it.
        s.windows.extend(
            [
                (45.0, 45.013),
                (45.013, 45.02),
                (50.005, 50.006),
                (60.0, 61.0),
            ]
            .map(|(start, end)| DosWindow { start, end }),
        );
        for dt in [0.01, 0.001, 0.003, 0.1] {
            let mut span: Option<WindowSpan> = None;
            let mut searches = 0;
            let steps = (70.0 / dt) as u64;
            for k in 0..steps {
                let fresh = s.active_at(k as f64 * dt);
                let cached = match span.filter(|sp| sp.holds(k)) {
                    Some(sp) => sp.active,
                    None => {
                        searches += 1;
                        let sp = s.span_at(k, dt);
                        span = Some(sp);
                        sp.active
                    }
                };
                assert_eq!(cached, fresh, "dt {dt} step {k}");
            }
            assert!(
                searches <= 2 * s.windows.len() + 2,
                "dt {dt}: {searches} searches"
            );
        }
        assert_eq!(DosSchedule::none().span_at(5, 0.01).to, u64::MAX);
        assert_eq!(s.span_at(5, 0.0).to, 5, "no time grid: no caching");
    }

    #[test]
    fn targets_select_links() {
        let mut s = case2();
        s.targets = DosTargets::Leader;
        assert!(!gate_forwards(&s, 0, 3, 0, 1.0));
        assert!(gate_forwards(&s, 2, 3, 0, 1.0));
        s.targets = DosTargets::Links(vec![(2, 3)]);
        assert_eq!(s.targets.label(), "2>3");
        assert!(gate_forwards(&s, 0, 3, 0, 1.0));
        assert!(!gate_forwards(&s, 2, 3, 0, 1.0));
    }

    #[test]
    fn stats_of_thesis_case2() {
        let st = case2().stats(65.0);
        assert_eq!(st.onsets, 2);
        assert!((st.fraction - 39.0 / 65.0).abs() < 1e-12);
        assert!((st.frequency - 2.0 / 65.0).abs() < 1e-12);
    }

    /// Draws computed with the code before SplitMix64 moved to `rng`: seeded schedules and
    /// losses must never change.
    #[test]
    fn seeded_draws_are_pinned() {
        let spec = RandomSpec {
            frequency: 0.5,
            fraction: 0.3,
            eta: 2.0,
            t0: 1.5,
            jitter: 0.5,
            seed: 42,
            start: 0.0,
            stop: 30.0,
            grid: 0.01,
        };
        let steps: Vec<(i64, i64)> = spec
            .windows()
            .iter()
            .map(|w| {
                (
                    (w.start / 0.01).round() as i64,
                    (w.end / 0.01).round() as i64,
                )
            })
            .collect();
        assert_eq!(steps[..4], [(71, 152), (336, 384), (503, 581), (729, 804)]);
        assert_eq!(steps.len(), 15);
        assert_eq!(steps[14], (2865, 2896));
        assert_eq!(spec.windows()[2].end.to_bits(), 0x4017_3d70_a3d7_0a3e);
        let loss = PacketLoss {
            probability: 0.3,
            seed: 9,
        };
        let lost: Vec<u64> = (0..64).filter(|&k| loss.drops(0, 2, k)).collect();
        assert_eq!(
            lost,
            [0, 1, 2, 11, 14, 15, 18, 19, 24, 27, 29, 44, 48, 49, 50, 53, 58, 60, 63]
        );
        let lost: Vec<u64> = (0..16).filter(|&k| loss.drops(3, 1, k)).collect();
        assert_eq!(lost, [6, 8, 10, 12, 14]);
    }
}
