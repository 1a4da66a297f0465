//! The predicted gripper channel → franka_gripper goals: `grasp` when it crosses to
//! closed, `move` to open when it crosses back (with hysteresis). franka_gripper never
//! preempts a goal, so one goal is in flight at a time; the next is sent when the
//! running one has answered.

use crate::config::GripperConfig;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Hand {
    Open,
    Closed,
}

/// A goal for franka_gripper.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GripperGoal {
    Grasp {
        width_m: f64,
        epsilon_inner_m: f64,
        epsilon_outer_m: f64,
        speed_m_s: f64,
        force_n: f64,
    },
    Move {
        width_m: f64,
        speed_m_s: f64,
    },
}

/// The rows of a chunk whose predicted widths may schedule a goal: from the first
/// executed one to one after the last row sent to the arm. A goal goes out one step
/// before its crossing, so it is due by the last point sent at the latest: never while
/// the arm holds with nothing commanded, never for rows the arm will not execute.
pub fn rows_for_gripper(
    first_executed: usize,
    last_sent: usize,
    rows: usize,
) -> std::ops::Range<usize> {
    first_executed..(last_sent + 2).min(rows)
}

#[derive(Debug, Clone)]
pub struct GripperCommander {
    cfg: GripperConfig,
    /// What the last goal asked for (or the measured state before any goal).
    commanded: Option<Hand>,
    in_flight: bool,
    /// The hand state the newest chunk wants, and when (ns).
    scheduled: Option<(i64, Hand)>,
    /// When the last goal finished (ns): the next waits `min_hold_s` after it.
    done_at_ns: Option<i64>,
}

impl GripperCommander {
    pub fn new(cfg: GripperConfig) -> Self {
        Self {
            cfg,
            commanded: None,
            in_flight: false,
            scheduled: None,
            done_at_ns: None,
        }
    }

    fn classify(&self, width_m: f64) -> Option<Hand> {
        if width_m < self.cfg.close_below_m {
            Some(Hand::Closed)
        } else if width_m > self.cfg.open_above_m {
            Some(Hand::Open)
        } else {
            None
        }
    }

    /// The measured width, until a goal has been sent: the hand starts as it is.
    pub fn on_measured(&mut self, width_m: f64) {
        if self.commanded.is_none() && !self.in_flight {
            self.commanded = self.classify(width_m);
        }
    }

    /// A new chunk: `widths` are its predicted widths with the times they are due. The
    /// first crossing away from the commanded state is scheduled one step before it is
    /// due (the fingers take that long to get there). A chunk that wants the same change
    /// keeps the earlier time (so a crossing that each replan predicts a little later
    /// still happens); one that wants no change cancels it.
    pub fn on_chunk(&mut self, widths: &[(i64, f64)], dt_ns: i64) {
        let previous = self.scheduled.take();
        let mut state = self.commanded;
        for &(due, w) in widths {
            match self.classify(w) {
                Some(h) if Some(h) != state => {
                    let at = match previous {
                        Some((t, p)) if p == h => t.min(due - dt_ns),
                        _ => due - dt_ns,
                    };
                    self.scheduled = Some((at, h));
                    return;
                }
                Some(h) => state = Some(h),
                None => {}
            }
        }
    }

    /// The goal to send now, if one is due and none is running.
    pub fn due_goal(&mut self, now_ns: i64) -> Option<GripperGoal> {
        let (at, hand) = self.scheduled?;
        let hold_ns = (self.cfg.min_hold_s * 1e9) as i64;
        if now_ns < at || self.in_flight || self.done_at_ns.is_some_and(|d| now_ns < d + hold_ns) {
            return None;
        }
        self.scheduled = None;
        self.in_flight = true;
        self.commanded = Some(hand);
        let c = &self.cfg;
        Some(match hand {
            Hand::Closed => GripperGoal::Grasp {
                width_m: c.grasp.width_m,
                epsilon_inner_m: c.grasp.epsilon_inner_m,
                epsilon_outer_m: c.grasp.epsilon_outer_m,
                speed_m_s: c.grasp.speed_m_s,
                force_n: c.grasp.force_n,
            },
            Hand::Open => GripperGoal::Move {
                width_m: c.open.width_m,
                speed_m_s: c.open.speed_m_s,
            },
        })
    }

    /// A goal has answered at `now_ns`, `succeeded` or not (failed, or could not be
    /// sent). After a failure the hand is what the measured width says, not what the goal
    /// asked for.
    pub fn on_done(&mut self, now_ns: i64, succeeded: bool) {
        self.in_flight = false;
        self.done_at_ns = Some(now_ns);
        if !succeeded {
            self.commanded = None;
        }
    }

    pub fn scheduled(&self) -> Option<(i64, Hand)> {
        self.scheduled
    }

    pub fn in_flight(&self) -> bool {
        self.in_flight
    }

    pub fn commanded(&self) -> Option<Hand> {
        self.commanded
    }

    /// Drops a scheduled goal (the inputs went stale or the policy was disabled).
    pub fn cancel_scheduled(&mut self) {
        self.scheduled = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::PolicyNodeConfig;

    const DT: i64 = 100;

    fn commander() -> GripperCommander {
        GripperCommander::new(
            PolicyNodeConfig::embedded()
                .validate()
                .unwrap()
                .config
                .gripper,
        )
    }

    #[test]
    fn closing_is_scheduled_at_the_crossing_and_one_goal_runs_at_a_time() {
        let mut g = commander();
        g.on_measured(0.079);
        assert_eq!(g.commanded(), Some(Hand::Open));
        // Open, open, then the channel drops below 0.06 at t = 300.
        g.on_chunk(&[(100, 0.08), (200, 0.065), (300, 0.05), (400, 0.04)], DT);
        assert_eq!(g.scheduled(), Some((200, Hand::Closed)));
        assert_eq!(g.due_goal(150), None);
        let goal = g.due_goal(200).unwrap();
        assert!(matches!(goal, GripperGoal::Grasp { force_n, .. } if force_n == 20.0));
        // While the grasp runs, a chunk that wants the hand open waits for it.
        g.on_chunk(&[(500, 0.08)], DT);
        assert_eq!(g.due_goal(1_000), None);
        g.on_done(1_000, true);
        assert_eq!(g.due_goal(1_500), None, "the hand holds for min_hold_s");
        assert!(matches!(
            g.due_goal(1_000_001_000),
            Some(GripperGoal::Move { width_m, .. }) if width_m == 0.08
        ));
    }

    #[test]
    fn the_hysteresis_band_and_an_unchanged_state_send_nothing() {
        let mut g = commander();
        g.on_measured(0.08);
        g.on_chunk(&[(100, 0.065), (200, 0.062), (300, 0.079)], DT);
        assert_eq!(g.scheduled(), None);
        // A schedule is replaced by the next chunk's view; the same change predicted
        // later keeps the earlier time (the crossing must not recede with each replan).
        g.on_chunk(&[(100, 0.03)], DT);
        assert_eq!(g.scheduled(), Some((0, Hand::Closed)));
        g.on_chunk(&[(300, 0.065), (400, 0.03)], DT);
        assert_eq!(g.scheduled(), Some((0, Hand::Closed)));
        g.on_chunk(&[(200, 0.08)], DT);
        assert_eq!(g.scheduled(), None);
    }

    #[test]
    fn only_the_rows_sent_and_the_next_one_can_schedule_a_goal() {
        // 12 predicted rows, 8 executed from row 1: rows 1-8 sent, row 9 is the next;
        // a crossing in rows 10-11 (never executed) schedules nothing.
        assert_eq!(rows_for_gripper(1, 8, 12), 1..10);
        // The last row sent is the chunk's last: nothing beyond the chunk.
        assert_eq!(rows_for_gripper(1, 11, 12), 1..12);
        let mut g = commander();
        g.on_measured(0.08);
        let widths: Vec<(i64, f64)> = (0..12)
            .map(|r| (r as i64 * DT, if r >= 10 { 0.02 } else { 0.08 }))
            .collect();
        let seen: Vec<(i64, f64)> = rows_for_gripper(1, 8, 12).map(|r| widths[r]).collect();
        g.on_chunk(&seen, DT);
        assert_eq!(
            g.scheduled(),
            None,
            "a close predicted after the last point sent"
        );
        let seen: Vec<(i64, f64)> = rows_for_gripper(1, 9, 12).map(|r| widths[r]).collect();
        g.on_chunk(&seen, DT);
        assert_eq!(g.scheduled(), Some((9 * DT, Hand::Closed)));
    }

    #[test]
    fn a_failed_goal_leaves_the_hand_as_measured() {
        let mut g = commander();
        g.on_measured(0.08);
        g.on_chunk(&[(100, 0.03)], DT);
        assert!(matches!(g.due_goal(0), Some(GripperGoal::Grasp { .. })));
        assert_eq!(g.commanded(), Some(Hand::Closed));
        // The grasp failed and the fingers stayed open: the next chunk that wants the
        // hand closed must send a grasp again.
        g.on_done(10, false);
        assert_eq!(g.commanded(), None);
        g.on_measured(0.079);
        assert_eq!(g.commanded(), Some(Hand::Open));
        g.on_chunk(&[(2_000_000_000, 0.03)], DT);
        assert!(g.scheduled().is_some());
    }
}
