//! Sub-task sequencing without DDS: gripper events from the finger joint states, and the
//! plan's progress through its sub-tasks.

use crate::answer::GripperEvent;
use crate::config::GripperSettings;

/// Turns a stream of gripper widths into close/open events: the width must settle
/// (move less than `settle_tolerance_m` for `debounce_ms`) at least `min_change_m` away
/// from the last settled width. Works for any object size (a grasp stops at the
/// object's width, not at a fixed threshold).
#[derive(Debug, Clone)]
pub struct GripperEventDetector {
    settings: GripperSettings,
    settled_m: Option<f64>,
    window_ref_m: f64,
    window_start_s: f64,
}

impl GripperEventDetector {
    pub fn new(settings: GripperSettings) -> Self {
        Self {
            settings,
            settled_m: None,
            window_ref_m: f64::NAN,
            window_start_s: 0.0,
        }
    }

    /// The last settled width, once there is one.
    pub fn width_m(&self) -> Option<f64> {
        self.settled_m
    }

    /// Feeds one width at time `t_s` (any monotonic clock); returns an event when one
    /// completes.
    pub fn update(&mut self, width_m: f64, t_s: f64) -> Option<GripperEvent> {
        if !width_m.is_finite() {
            return None;
        }
        // NaN (no window yet) starts one too.
        let moved = (width_m - self.window_ref_m).abs();
        if moved.is_nan() || moved > self.settings.settle_tolerance_m {
            self.window_ref_m = width_m;
            self.window_start_s = t_s;
        }
        let settled_for_s = t_s - self.window_start_s;
        if settled_for_s * 1e3 < self.settings.debounce_ms as f64 {
            return None;
        }
        let Some(settled) = self.settled_m else {
            self.settled_m = Some(width_m);
            return None;
        };
        if (width_m - settled).abs() < self.settings.min_change_m {
            return None;
        }
        self.settled_m = Some(width_m);
        Some(if width_m < settled {
            GripperEvent::Close
        } else {
            GripperEvent::Open
        })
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

    fn detector() -> GripperEventDetector {
        GripperEventDetector::new(
            crate::config::PlannerConfig::embedded()
                .validate()
                .unwrap()
                .config
                .gripper,
        )
    }

    /// Widths at 100 Hz: `(from_m, to_m, seconds)` ramps.
    fn feed(d: &mut GripperEventDetector, ramps: &[(f64, f64, f64)]) -> Vec<(GripperEvent, f64)> {
        let mut t = 0.0;
        let mut out = Vec::new();
        for (from, to, secs) in ramps {
            let n = (secs * 100.0) as usize;
            for s in 0..n {
                let w = from + (to - from) * (s as f64 / n.max(1) as f64).min(1.0);
                // Sensor noise well below the settle tolerance.
                let w = w + if s % 2 == 0 { 2e-4 } else { -2e-4 };
                if let Some(e) = d.update(w, t) {
                    out.push((e, t));
                }
                t += 0.01;
            }
        }
        out
    }

    #[test]
    fn grasps_and_releases_are_events_once_settled() {
        let mut d = detector();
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
        // Reported once the width has held still for the debounce (0.2 s).
        assert!((events[0].1 - 1.7).abs() < 0.05, "{events:?}");
        // Holding still, noise, or a wobble under min_change: no events.
        let mut d = detector();
        assert!(feed(
            &mut d,
            &[(0.08, 0.08, 1.0), (0.08, 0.077, 0.2), (0.077, 0.077, 1.0)]
        )
        .is_empty());
        assert!(d.update(f64::NAN, 10.0).is_none());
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
