//! Sub-tasks from the gripper: as in VLM-TDP, a demonstration splits wherever the gripper
//! closes or opens, and every sub-task ends with that event.
//!
//! The detector works on the gripper width at the control rate. A close starts when the
//! width falls `event_delta_m` below its running maximum (an open: rises that far above
//! its running minimum); it counts only if it still holds `debounce_s` later (twitches
//! and sensor chatter are ignored); the sub-task ends when the width has settled
//! (changes less than `settle_m` per step), so the closing motion belongs to it.

use crate::config::GripperEvents;

/// What ends a sub-task.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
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

/// Finds the close/open events in `widths_m` (one value per control step of `dt_s`).
pub fn detect_events(widths_m: &[f64], dt_s: f64, cfg: &GripperEvents) -> Vec<DetectedEvent> {
    let n = widths_m.len();
    let mut events = Vec::new();
    if n < 2 {
        return events;
    }
    let delta = cfg.event_delta_m;
    let debounce = (cfg.debounce_s / dt_s).ceil() as usize;
    // Unknown until the first motion, so a recording may start with the gripper closed.
    let mut state: Option<GripperEvent> = None;
    let (mut hi, mut hi_k, mut lo, mut lo_k) = (widths_m[0], 0, widths_m[0], 0);
    let mut k = 1;
    while k < n {
        let w = widths_m[k];
        // >= so the extreme's index is the last sample before the motion.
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
            // A twitch: start watching again after it, from where the width went back to.
            k = check;
        }
        (hi, hi_k, lo, lo_k) = (widths_m[k], k, widths_m[k], k);
        k += 1;
    }
    events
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
