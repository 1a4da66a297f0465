//! Sub-task sequencing without DDS: gripper events from the finger joint states, and the
//! plan's progress through its sub-tasks.

use tdp_demo::segment::GripperEventDetector;

use crate::answer::GripperEvent;
use crate::config::GripperSettings;

/// Gripper events from the live finger joint states, with the demonstrations' detector:
/// the width is sampled at the dataset's rate, linearly interpolated between messages as
/// the dataset interpolates it, so a sub-task ends at the sample where training ended it.
#[derive(Debug, Clone)]
pub struct GripperTracker {
    detector: GripperEventDetector,
    settings: GripperSettings,
    period_ns: i64,
    /// The first sample's time (sample k is at `first_ns + k * period_ns`).
    first_ns: Option<i64>,
    /// The newest width and its stamp.
    last: Option<(i64, f64)>,
}

/// A gripper event and the time of the sub-task's last sample (the message clock).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TrackedEvent {
    pub kind: GripperEvent,
    pub end_ns: i64,
}

impl GripperTracker {
    pub fn new(settings: GripperSettings) -> Self {
        let period_s = 1.0 / settings.sample_rate_hz;
        Self {
            detector: GripperEventDetector::new(settings.events(), period_s),
            settings,
            period_ns: (period_s * 1e9).round() as i64,
            first_ns: None,
            last: None,
        }
    }

    /// Feeds one width stamped `stamp_ns`; returns the events that completed. Non-finite
    /// widths and repeated stamps are ignored; a stamp more than a sample older than the
    /// last (a bag replayed again, sim time reset) starts the detector over.
    pub fn update(&mut self, width_m: f64, stamp_ns: i64) -> Vec<TrackedEvent> {
        if !width_m.is_finite() {
            return Vec::new();
        }
        let (Some(first), Some((last_ns, last_m))) = (self.first_ns, self.last) else {
            self.first_ns = Some(stamp_ns);
            self.last = Some((stamp_ns, width_m));
            return self.push(width_m);
        };
        if stamp_ns < last_ns - self.period_ns {
            *self = Self::new(self.settings);
            return self.update(width_m, stamp_ns);
        }
        if stamp_ns <= last_ns {
            return Vec::new();
        }
        let mut events = Vec::new();
        // Every sample time in (last_ns, stamp_ns]: interpolated between the two messages.
        let mut tick = first + self.detector.samples() as i64 * self.period_ns;
        while tick <= stamp_ns {
            let f = (tick - last_ns) as f64 / (stamp_ns - last_ns) as f64;
            events.extend(self.push(last_m + (width_m - last_m) * f));
            tick += self.period_ns;
        }
        self.last = Some((stamp_ns, width_m));
        events
    }

    fn push(&mut self, width_m: f64) -> Vec<TrackedEvent> {
        let first = self.first_ns.unwrap_or_default();
        self.detector
            .push(width_m)
            .into_iter()
            .map(|e| TrackedEvent {
                kind: e.kind,
                end_ns: first + e.end as i64 * self.period_ns,
            })
            .collect()
    }
}

/// Where a plan stands.
#[derive(Debug, Clone, PartialEq)]
pub enum Progress {
    /// Sub-task `index` is being planned or executed.
    At {
        index: usize,
        ready: bool,
    },
    Complete,
    Failed(String),
}

/// What a gripper event did to the plan.
#[derive(Debug, Clone, PartialEq)]
pub enum Step {
    /// Sub-task `finished` ended as planned; plan the next one.
    Advance { finished: usize, next: usize },
    /// The last sub-task ended.
    Complete,
    /// Nothing changes (with the reason).
    Ignored(String),
}

/// A plan's progress through its sub-tasks.
#[derive(Debug, Clone)]
pub struct Sequence {
    events: Vec<GripperEvent>,
    progress: Progress,
}

impl Sequence {
    /// A plan whose sub-tasks end with these events; sub-task 0 is being planned.
    pub fn new(events: Vec<GripperEvent>) -> Self {
        Self {
            events,
            progress: Progress::At {
                index: 0,
                ready: false,
            },
        }
    }

    pub fn progress(&self) -> &Progress {
        &self.progress
    }

    pub fn count(&self) -> usize {
        self.events.len()
    }

    /// The current sub-task's trajectory is published: the robot may execute it.
    pub fn ready(&mut self, index: usize) {
        if let Progress::At { index: i, ready } = &mut self.progress {
            if *i == index {
                *ready = true;
            }
        }
    }

    pub fn fail(&mut self, reason: String) {
        self.progress = Progress::Failed(reason);
    }

    pub fn on_gripper(&mut self, event: GripperEvent) -> Step {
        let Progress::At { index, ready } = self.progress else {
            return Step::Ignored(format!("gripper {} after the plan ended", event.as_str()));
        };
        if !ready {
            return Step::Ignored(format!(
                "gripper {} while sub-task {} is still being planned",
                event.as_str(),
                index + 1
            ));
        }
        let expected = self.events[index];
        if event != expected {
            return Step::Ignored(format!(
                "gripper {} during sub-task {}, which ends with {}",
                event.as_str(),
                index + 1,
                expected.as_str()
            ));
        }
        if index + 1 == self.events.len() {
            self.progress = Progress::Complete;
            Step::Complete
        } else {
            self.progress = Progress::At {
                index: index + 1,
                ready: false,
            };
            Step::Advance {
                finished: index,
                next: index + 1,
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use GripperEvent::*;

    fn tracker() -> GripperTracker {
        GripperTracker::new(
            crate::config::PlannerConfig::embedded()
                .validate()
                .unwrap()
                .config
                .gripper,
        )
    }

    /// Widths at 100 Hz: `(from_m, to_m, seconds)` ramps; the events with their times.
    fn feed(d: &mut GripperTracker, ramps: &[(f64, f64, f64)]) -> Vec<(GripperEvent, f64)> {
        let mut t_ns = 5_000_000_000_i64;
        let mut out = Vec::new();
        for (from, to, secs) in ramps {
            let n = (secs * 100.0) as usize;
            for s in 0..n {
                let w = from + (to - from) * (s as f64 / n.max(1) as f64).min(1.0);
                // Sensor noise well below the settle tolerance.
                let w = w + if s % 2 == 0 { 2e-4 } else { -2e-4 };
                for e in d.update(w, t_ns) {
                    out.push((e.kind, t_ns as f64 * 1e-9 - 5.0));
                }
                t_ns += 10_000_000;
            }
        }
        out
    }

    #[test]
    fn grasps_and_releases_are_events_once_settled() {
        let mut d = tracker();
        let events = feed(
            &mut d,
            &[
                (0.08, 0.08, 1.0),
                (0.08, 0.045, 0.5), // closing on a 4.5 cm object
                (0.045, 0.045, 1.0),
                (0.045, 0.08, 0.5),
                (0.08, 0.08, 1.0),
            ],
        );
        let kinds: Vec<GripperEvent> = events.iter().map(|e| e.0).collect();
        assert_eq!(kinds, [Close, Open]);
        // Closed at 1.5 s; reported one sample (0.1 s) after it settled.
        assert!((events[0].1 - 1.6).abs() < 0.06, "{events:?}");
        // Holding still, noise, or a wobble under event_delta_m: no events.
        let mut d = tracker();
        assert!(feed(
            &mut d,
            &[(0.08, 0.08, 1.0), (0.08, 0.077, 0.2), (0.077, 0.077, 1.0)]
        )
        .is_empty());
        assert!(d.update(f64::NAN, 10).is_empty());
    }

    #[test]
    fn time_going_back_starts_the_detector_over() {
        let mut d = tracker();
        for k in 0..30 {
            assert!(d.update(0.08, k * 100_000_000).is_empty());
        }
        // The bag starts again (stamps from 0): it closes after 1 s; seen as it happens,
        // not once the stamps pass where the first run stopped (3 s).
        let mut closed_at_s = None;
        for k in 0..40 {
            let w = if k < 10 { 0.08 } else { 0.0 };
            if d.update(w, k * 100_000_000).iter().any(|e| e.kind == Close) {
                closed_at_s = Some(k as f64 * 0.1);
            }
        }
        let t = closed_at_s.expect("the close is found");
        assert!((1.0..1.6).contains(&t), "close reported at {t} s");
    }

    #[test]
    fn plans_advance_on_their_own_events_only() {
        let mut s = Sequence::new(vec![Close, Open]);
        assert!(matches!(s.on_gripper(Close), Step::Ignored(r) if r.contains("being planned")));
        s.ready(0);
        assert!(matches!(s.on_gripper(Open), Step::Ignored(r) if r.contains("ends with close")));
        assert_eq!(
            s.on_gripper(Close),
            Step::Advance {
                finished: 0,
                next: 1
            }
        );
        assert_eq!(
            s.progress(),
            &Progress::At {
                index: 1,
                ready: false
            }
        );
        s.ready(0); // stale: ignored
        assert!(matches!(s.on_gripper(Open), Step::Ignored(_)));
        s.ready(1);
        assert_eq!(s.on_gripper(Open), Step::Complete);
        assert!(matches!(s.on_gripper(Close), Step::Ignored(r) if r.contains("ended")));
    }
}
