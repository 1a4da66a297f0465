//! Sub-tasks from the gripper: as in VLM-TDP, a demonstration splits wherever the gripper
//! closes or opens, and every sub-task ends with that event.
//!
//! The detector works on the gripper width at the control rate. A close starts when the
//! width falls `event_delta_m` below its running maximum (an open: rises that far above
//! its running minimum); it counts only if it still holds `debounce_s` later (twitches
//! and sensor chatter are ignored); the sub-task ends when the width has settled
//! (changes less than `settle_m` per step), so the closing motion belongs to it.

use serde::{Deserialize, Serialize};

use crate::config::GripperEvents;

/// What ends a sub-task. The one type for demonstrations, plans (the VLM's answer spells it
/// "close" / "open") and the planner's progress.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GripperEvent {
    Close,
    Open,
}

impl GripperEvent {
    /// The `tdp_msgs/SubTask.ends_with_gripper` spelling: "close" or "open".
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Close => "close",
            Self::Open => "open",
        }
    }
}

/// One detected event, as sample indices at the control rate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DetectedEvent {
    pub kind: GripperEvent,
    /// The sample where the width began to move (its extreme before the motion).
    pub start: usize,
    /// The sample where the motion has settled: the last sample of the sub-task.
    pub end: usize,
}

/// Finds the close/open events in `widths_m` (one value per control step of `dt_s`): the
/// [`GripperEventDetector`] fed every width, then finished.
pub fn detect_events(widths_m: &[f64], dt_s: f64, cfg: &GripperEvents) -> Vec<DetectedEvent> {
    let mut detector = GripperEventDetector::new(*cfg, dt_s);
    let mut events: Vec<DetectedEvent> = widths_m.iter().flat_map(|w| detector.push(*w)).collect();
    events.extend(detector.finish());
    events
}

/// The gripper-event detector as a stream, one width per control step: training splits
/// recorded demonstrations with it ([`detect_events`]) and the planner advances its plan
/// with it on the live gripper, so both end a sub-task at the same sample.
///
/// An event is reported once it is certain: the motion held for the debounce and the
/// width settled, i.e. at the first sample after the sub-task's last.
#[derive(Debug, Clone)]
pub struct GripperEventDetector {
    delta_m: f64,
    settle_m: f64,
    /// The debounce in samples.
    debounce: usize,
    /// Samples pushed so far (the next sample's index).
    count: usize,
    /// The last event; unknown until the first, so a recording may start closed.
    last: Option<GripperEvent>,
    phase: Phase,
}

/// (width, sample index).
type Extreme = (f64, usize);

#[derive(Debug, Clone)]
enum Phase {
    Empty,
    /// Tracking the running extremes since the last event (or twitch).
    Watching {
        hi: Extreme,
        lo: Extreme,
    },
    /// The width moved `delta_m` past an extreme at `trigger`; waiting for the debounce.
    Confirming {
        kind: GripperEvent,
        start: usize,
        trigger: usize,
        /// The extremes it moved away from.
        hi_m: f64,
        lo_m: f64,
        /// Widths from `trigger` on.
        widths_m: Vec<f64>,
    },
    /// Confirmed; the width is still moving (last moving sample `end`).
    Settling {
        kind: GripperEvent,
        start: usize,
        end: Extreme,
    },
}

impl GripperEventDetector {
    /// A detector for widths sampled every `dt_s` seconds.
    pub fn new(cfg: GripperEvents, dt_s: f64) -> Self {
        Self {
            delta_m: cfg.event_delta_m,
            settle_m: cfg.settle_m,
            debounce: (cfg.debounce_s / dt_s).ceil().max(0.0) as usize,
            count: 0,
            last: None,
            phase: Phase::Empty,
        }
    }

    /// Samples pushed so far.
    pub fn samples(&self) -> usize {
        self.count
    }

    /// Feeds the next width; returns the events it completes (at most one unless the
    /// debounce is shorter than a step). Non-finite widths are a caller's bug upstream of
    /// here (the planner drops them), and count as no motion.
    pub fn push(&mut self, width_m: f64) -> Vec<DetectedEvent> {
        let width_m = if width_m.is_finite() {
            width_m
        } else {
            self.held_width().unwrap_or(0.0)
        };
        let k = self.count;
        self.count += 1;
        let mut events = Vec::new();
        self.step(k, width_m, &mut events);
        events
    }

    /// The end of the recording: a motion still being confirmed counts if it held until
    /// the end, one still moving ends at the last sample. (Each pass through a motion
    /// being confirmed leaves fewer samples to replay, so this ends.)
    pub fn finish(mut self) -> Vec<DetectedEvent> {
        let mut events = Vec::new();
        loop {
            match std::mem::replace(&mut self.phase, Phase::Empty) {
                Phase::Confirming {
                    kind,
                    start,
                    trigger,
                    hi_m,
                    lo_m,
                    widths_m,
                } => self.resolve(kind, start, trigger, hi_m, lo_m, widths_m, &mut events),
                Phase::Settling { kind, start, end } => {
                    events.push(self.event(kind, start, end.1));
                    break;
                }
                Phase::Watching { .. } | Phase::Empty => break,
            }
        }
        events
    }

    fn held_width(&self) -> Option<f64> {
        match &self.phase {
            Phase::Empty => None,
            Phase::Watching { hi, .. } => Some(hi.0),
            Phase::Confirming { widths_m, .. } => widths_m.last().copied(),
            Phase::Settling { end, .. } => Some(end.0),
        }
    }

    fn event(&mut self, kind: GripperEvent, start: usize, end: usize) -> DetectedEvent {
        self.last = Some(kind);
        DetectedEvent { kind, start, end }
    }

    fn step(&mut self, k: usize, w: f64, events: &mut Vec<DetectedEvent>) {
        match std::mem::replace(&mut self.phase, Phase::Empty) {
            Phase::Empty => {
                self.phase = Phase::Watching {
                    hi: (w, k),
                    lo: (w, k),
                }
            }
            Phase::Watching { mut hi, mut lo } => {
                // >= so the extreme's index is the last sample before the motion.
                if w >= hi.0 {
                    hi = (w, k);
                }
                if w <= lo.0 {
                    lo = (w, k);
                }
                let kind = if self.last != Some(GripperEvent::Close) && hi.0 - w > self.delta_m {
                    GripperEvent::Close
                } else if self.last != Some(GripperEvent::Open) && w - lo.0 > self.delta_m {
                    GripperEvent::Open
                } else {
                    self.phase = Phase::Watching { hi, lo };
                    return;
                };
                let start = match kind {
                    GripperEvent::Close => hi.1,
                    GripperEvent::Open => lo.1,
                };
                self.phase = Phase::Confirming {
                    kind,
                    start,
                    trigger: k,
                    hi_m: hi.0,
                    lo_m: lo.0,
                    widths_m: vec![w],
                };
                self.confirm_if_due(events);
            }
            Phase::Confirming {
                kind,
                start,
                trigger,
                hi_m,
                lo_m,
                mut widths_m,
            } => {
                widths_m.push(w);
                self.phase = Phase::Confirming {
                    kind,
                    start,
                    trigger,
                    hi_m,
                    lo_m,
                    widths_m,
                };
                self.confirm_if_due(events);
            }
            Phase::Settling { kind, start, end } => {
                if (w - end.0).abs() > self.settle_m {
                    self.phase = Phase::Settling {
                        kind,
                        start,
                        end: (w, k),
                    };
                } else {
                    events.push(self.event(kind, start, end.1));
                    self.phase = Phase::Watching { hi: end, lo: end };
                    self.step(k, w, events);
                }
            }
        }
    }

    /// Decides a motion once the debounce's samples are in.
    fn confirm_if_due(&mut self, events: &mut Vec<DetectedEvent>) {
        let Phase::Confirming { widths_m, .. } = &self.phase else {
            return;
        };
        if widths_m.len() <= self.debounce {
            return;
        }
        let Phase::Confirming {
            kind,
            start,
            trigger,
            hi_m,
            lo_m,
            widths_m,
        } = std::mem::replace(&mut self.phase, Phase::Empty)
        else {
            unreachable!("matched above")
        };
        self.resolve(kind, start, trigger, hi_m, lo_m, widths_m, events);
    }

    /// The motion from `trigger` with the widths seen since: an event if it held
    /// throughout (then where it settled, and what came after replayed), else a twitch.
    #[allow(clippy::too_many_arguments)]
    fn resolve(
        &mut self,
        kind: GripperEvent,
        start: usize,
        trigger: usize,
        hi_m: f64,
        lo_m: f64,
        widths_m: Vec<f64>,
        events: &mut Vec<DetectedEvent>,
    ) {
        let moved = |w: f64| match kind {
            GripperEvent::Close => hi_m - w > self.delta_m,
            GripperEvent::Open => w - lo_m > self.delta_m,
        };
        let last = widths_m.len() - 1;
        if !widths_m.iter().all(|w| moved(*w)) {
            // A twitch: watch again from where the width went back to.
            let at = (widths_m[last], trigger + last);
            self.phase = Phase::Watching { hi: at, lo: at };
            return;
        }
        let mut end = 0;
        while end < last && (widths_m[end + 1] - widths_m[end]).abs() > self.settle_m {
            end += 1;
        }
        if end == last {
            self.phase = Phase::Settling {
                kind,
                start,
                end: (widths_m[last], trigger + last),
            };
            return;
        }
        events.push(self.event(kind, start, trigger + end));
        let at = (widths_m[end], trigger + end);
        self.phase = Phase::Watching { hi: at, lo: at };
        for (i, w) in widths_m.iter().enumerate().skip(end + 1) {
            self.step(trigger + i, *w, events);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> GripperEvents {
        GripperEvents {
            event_delta_m: 0.005,
            debounce_s: 0.3,
            settle_m: 0.001,
        }
    }

    /// Open (0.08) for `a` steps, closing over 4 steps to `to`, held `b` steps, then
    /// opening over 4 steps and held `c` steps.
    fn profile(a: usize, to: f64, b: usize, c: usize) -> Vec<f64> {
        let mut w = vec![0.08; a];
        w.extend((1..=4).map(|s| 0.08 + (to - 0.08) * f64::from(s) / 4.0));
        w.extend(std::iter::repeat_n(to, b));
        w.extend((1..=4).map(|s| to + (0.08 - to) * f64::from(s) / 4.0));
        w.extend(std::iter::repeat_n(0.08, c));
        w
    }

    #[test]
    fn close_then_open_is_two_events_ending_when_settled() {
        let w = profile(20, 0.04, 15, 10);
        let e = detect_events(&w, 0.1, &cfg());
        assert_eq!(e.len(), 2, "{e:?}");
        assert_eq!(e[0].kind, GripperEvent::Close);
        assert_eq!(e[0].start, 19, "last fully open sample");
        assert_eq!(e[0].end, 23, "closed at step 23");
        assert_eq!(e[1].kind, GripperEvent::Open);
        assert_eq!(e[1].start, 38);
        assert_eq!(e[1].end, 42);
        assert_eq!(GripperEvent::Close.as_str(), "close");
    }

    #[test]
    fn twitches_and_noise_are_ignored() {
        let mut w: Vec<f64> = (0..60)
            .map(|k| 0.08 + 0.001 * (k as f64 * 1.7).sin())
            .collect();
        // A 0.1 s dip of 1 cm: shorter than the 0.3 s debounce.
        w[30] = 0.07;
        assert!(detect_events(&w, 0.1, &cfg()).is_empty());
        // The same dip held for 0.6 s is a close.
        for x in &mut w[30..36] {
            *x = 0.07;
        }
        let e = detect_events(&w, 0.1, &cfg());
        assert_eq!(e.len(), 2, "close and re-open: {e:?}");
        assert_eq!(e[0].kind, GripperEvent::Close);
        assert_eq!(e[1].kind, GripperEvent::Open);
    }

    /// The batch algorithm training used before the detector became a stream: an
    /// independent statement of the same rule, to check the stream against.
    fn reference(widths_m: &[f64], dt_s: f64, cfg: &GripperEvents) -> Vec<DetectedEvent> {
        let n = widths_m.len();
        let mut events = Vec::new();
        if n < 2 {
            return events;
        }
        let delta = cfg.event_delta_m;
        let debounce = (cfg.debounce_s / dt_s).ceil() as usize;
        let mut state: Option<GripperEvent> = None;
        let (mut hi, mut hi_k, mut lo, mut lo_k) = (widths_m[0], 0, widths_m[0], 0);
        let mut k = 1;
        while k < n {
            let w = widths_m[k];
            if w >= hi {
                (hi, hi_k) = (w, k);
            }
            if w <= lo {
                (lo, lo_k) = (w, k);
            }
            let kind = if state != Some(GripperEvent::Close) && hi - w > delta {
                GripperEvent::Close
            } else if state != Some(GripperEvent::Open) && w - lo > delta {
                GripperEvent::Open
            } else {
                k += 1;
                continue;
            };
            let moved = |c: usize| match kind {
                GripperEvent::Close => hi - widths_m[c] > delta,
                GripperEvent::Open => widths_m[c] - lo > delta,
            };
            let check = (k + debounce).min(n - 1);
            if (k..=check).all(moved) {
                let mut end = k;
                while end + 1 < n && (widths_m[end + 1] - widths_m[end]).abs() > cfg.settle_m {
                    end += 1;
                }
                let start = match kind {
                    GripperEvent::Close => hi_k,
                    GripperEvent::Open => lo_k,
                };
                events.push(DetectedEvent { kind, start, end });
                state = Some(kind);
                k = end;
            } else {
                k = check;
            }
            (hi, hi_k, lo, lo_k) = (widths_m[k], k, widths_m[k], k);
            k += 1;
        }
        events
    }

    #[test]
    fn the_stream_finds_what_the_batch_rule_finds_on_random_gripper_traces() {
        // A small LCG: deterministic traces without a dependency.
        let mut state = 0x2545_f491_4f6c_dd1d_u64;
        let mut uniform = move || {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut checked_events = 0;
        for trace in 0..400 {
            // Holds, ramps of random speed to random widths (grasps stop at an object's
            // width), twitches, and sensor noise.
            let mut w = vec![];
            let mut x = if trace % 5 == 0 { 0.0 } else { 0.08 };
            while w.len() < 150 {
                let target = [0.0, 0.02, 0.04, 0.06, 0.08][(uniform() * 5.0) as usize];
                let steps = 1 + (uniform() * 8.0) as usize;
                for s in 1..=steps {
                    w.push(x + (target - x) * s as f64 / steps as f64);
                }
                x = target;
                for _ in 0..(uniform() * 12.0) as usize {
                    w.push(x + 0.0015 * (uniform() - 0.5));
                }
                if uniform() < 0.2 {
                    w.push(x - 0.01);
                }
            }
            for cfg in [
                cfg(),
                GripperEvents {
                    debounce_s: 0.0,
                    ..cfg()
                },
                GripperEvents {
                    debounce_s: 0.55,
                    settle_m: 0.003,
                    ..cfg()
                },
            ] {
                // Every prefix too: a recording may stop at any sample.
                for n in [w.len(), 37, 38, 101] {
                    let expected = reference(&w[..n], 0.1, &cfg);
                    assert_eq!(
                        detect_events(&w[..n], 0.1, &cfg),
                        expected,
                        "trace {trace}, {n} samples, {cfg:?}"
                    );
                    checked_events += expected.len();
                }
            }
        }
        assert!(
            checked_events > 1000,
            "traces with events: {checked_events}"
        );
    }

    #[test]
    fn events_come_out_of_the_stream_on_the_first_sample_after_the_sub_task() {
        let w = profile(20, 0.04, 15, 10);
        let mut d = GripperEventDetector::new(cfg(), 0.1);
        let mut reported = vec![];
        for (k, x) in w.iter().enumerate() {
            for e in d.push(*x) {
                reported.push((k, e));
            }
        }
        assert_eq!(d.samples(), w.len());
        assert!(d.finish().is_empty());
        let at: Vec<(usize, usize)> = reported.iter().map(|(k, e)| (*k, e.end)).collect();
        assert_eq!(at, [(24, 23), (43, 42)], "{reported:?}");
    }

    #[test]
    fn a_gripper_that_starts_closed_first_opens() {
        let mut w = vec![0.0; 10];
        w.extend(vec![0.08; 10]);
        let e = detect_events(&w, 0.1, &cfg());
        assert_eq!(e.len(), 1);
        assert_eq!(e[0].kind, GripperEvent::Open);
        assert!(detect_events(&[0.08; 30], 0.1, &cfg()).is_empty());
    }
}
