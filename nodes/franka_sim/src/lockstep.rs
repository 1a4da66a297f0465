//! Lockstep with tdp_policy, for evaluation whose outcomes do not depend on machine load.
//!
//! After each camera frame the world waits until the policy has answered that frame on
//! `/tdp/policy/step` ([`PolicyStep`]) and whatever the answer says was sent (the
//! JointTrajectory stamped with the frame, gripper goals up to the answer's count) has
//! arrived. Gripper goals take effect at the frame they were answered by; a trajectory
//! at its observation time plus a fixed, stated latency. What arrives in between is held,
//! so nothing depends on when a message happened to arrive. Before the policy is ready
//! the world stays at its first frame, which is sent again every [`RESEND`].

use std::time::{Duration, Instant};

use tdp_msgs::tdp_msgs::msg::PolicyStep;
use tdp_msgs::trajectory_msgs::msg::JointTrajectory;

/// How often the first frame is sent again while the policy is not ready.
pub const RESEND: Duration = Duration::from_millis(500);

/// What the world should do after a wait ended.
#[derive(Debug, Default)]
pub struct Release {
    /// The trajectory answering the frame, to take effect at `at_s` sim time.
    pub trajectory: Option<(f64, JointTrajectory)>,
    /// The wait timed out: the answer (or what it announced) never came.
    pub timed_out: Option<String>,
}

pub struct Lockstep<G> {
    latency_s: f64,
    timeout: Duration,
    ready: bool,
    /// The frame waited on: (stamp ns, sim time s, since, last sent).
    waiting: Option<(i64, f64, Instant, Instant)>,
    answers: Vec<PolicyStep>,
    trajectories: Vec<JointTrajectory>,
    goals: Vec<G>,
    goals_received: u64,
    /// Gripper goals the world finished; after each the world holds until the policy
    /// says it has the result (since when, for the timeout), so its next decisions do
    /// not depend on when the result happened to arrive.
    goals_done: u64,
    results_pending: Option<Instant>,
    pub timeouts: u64,
}

impl<G> Lockstep<G> {
    pub fn new(latency_s: f64, timeout: Duration) -> Self {
        Self {
            latency_s,
            timeout,
            ready: false,
            waiting: None,
            answers: Vec::new(),
            trajectories: Vec::new(),
            goals: Vec::new(),
            goals_received: 0,
            goals_done: 0,
            results_pending: None,
            timeouts: 0,
        }
    }

    /// The policy has answered a frame as ready; frames are no longer sent again.
    pub fn ready(&self) -> bool {
        self.ready
    }

    pub fn waiting(&self) -> bool {
        self.waiting.is_some()
    }

    /// A camera frame went out at `stamp_ns` (sim time `t_s`): wait for its answer.
    pub fn frame_sent(&mut self, stamp_ns: i64, t_s: f64) {
        let now = Instant::now();
        self.waiting = Some((stamp_ns, t_s, now, now));
    }

    /// A gripper goal finished in the world (its result goes back to the policy).
    pub fn on_goal_done(&mut self) {
        self.goals_done += 1;
        self.results_pending.get_or_insert_with(Instant::now);
    }

    /// Whether the world must hold for the policy to receive a gripper result; `Err` with
    /// why once the timeout passed (the world then goes on).
    pub fn hold_for_results(&mut self) -> Result<bool, String> {
        let Some(since) = self.results_pending else {
            return Ok(false);
        };
        if self
            .answers
            .iter()
            .any(|a| a.gripper_goals_done >= self.goals_done)
        {
            self.results_pending = None;
            return Ok(false);
        }
        if since.elapsed() > self.timeout {
            self.results_pending = None;
            self.timeouts += 1;
            return Err(format!(
                "the policy never confirmed gripper result {}",
                self.goals_done
            ));
        }
        Ok(true)
    }

    pub fn on_answer(&mut self, step: PolicyStep) {
        self.answers.push(step);
    }

    pub fn on_trajectory(&mut self, t: JointTrajectory) {
        self.trajectories.push(t);
    }

    /// A gripper goal arrived; it is handed back by [`Self::take_goals`] when the frame
    /// it belongs to is released.
    pub fn on_goal(&mut self, goal: G) {
        self.goals_received += 1;
        self.goals.push(goal);
    }

    /// Whether the waited-on frame should be sent again (not ready yet).
    pub fn resend_due(&mut self) -> bool {
        match &mut self.waiting {
            Some((_, _, _, last)) if !self.ready && last.elapsed() >= RESEND => {
                *last = Instant::now();
                true
            }
            _ => false,
        }
    }

    /// Ends the wait when the frame's answer and all it announced are here (or on
    /// timeout); `None` while the world must keep waiting.
    pub fn poll(&mut self) -> Option<Release> {
        let (stamp, t_s, since, _) = self.waiting?;
        let answer = self
            .answers
            .iter()
            .rev()
            .find(|a| a.header.stamp.to_ns() == stamp)
            .cloned();
        if !self.ready {
            match &answer {
                Some(a) if a.ready => self.ready = true,
                // Answered, but not ready (no trajectory yet): wait for a later answer.
                Some(_) => {
                    self.answers.clear();
                    return None;
                }
                None => return None,
            }
        }
        let trajectory = self
            .trajectories
            .iter()
            .position(|t| t.header.stamp.to_ns() == stamp);
        let missing = match &answer {
            None => Some(format!("no answer for the frame at {t_s:.3} s")),
            Some(a) if a.commanded && trajectory.is_none() => Some(format!(
                "the JointTrajectory answering the frame at {t_s:.3} s never arrived"
            )),
            Some(a) if self.goals_received < a.gripper_goals_sent => Some(format!(
                "{} gripper goals announced by the frame at {t_s:.3} s, {} arrived",
                a.gripper_goals_sent, self.goals_received
            )),
            Some(_) => None,
        };
        if missing.is_some() {
            if since.elapsed() <= self.timeout {
                return None;
            }
            self.timeouts += 1;
        }
        self.waiting = None;
        self.answers.retain(|a| a.header.stamp.to_ns() > stamp);
        let trajectory = trajectory.map(|i| (t_s + self.latency_s, self.trajectories.remove(i)));
        // Trajectories for earlier frames can no longer take effect in order.
        self.trajectories.retain(|t| t.header.stamp.to_ns() > stamp);
        Some(Release {
            trajectory,
            timed_out: missing,
        })
    }

    /// The gripper goals that arrived up to now (applied at the released frame).
    pub fn take_goals(&mut self) -> Vec<G> {
        std::mem::take(&mut self.goals)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn answer(stamp_ns: i64, ready: bool, commanded: bool, goals: u64) -> PolicyStep {
        let mut a = PolicyStep {
            ready,
            commanded,
            gripper_goals_sent: goals,
            ..Default::default()
        };
        a.header.stamp = tdp_msgs::builtin_interfaces::msg::Time::from_ns(stamp_ns);
        a
    }

    fn trajectory(stamp_ns: i64) -> JointTrajectory {
        let mut t = JointTrajectory::default();
        t.header.stamp = tdp_msgs::builtin_interfaces::msg::Time::from_ns(stamp_ns);
        t
    }

    #[test]
    fn a_frame_is_released_only_when_its_answer_and_what_it_announced_are_here() {
        let mut l = Lockstep::<u8>::new(0.07, Duration::from_secs(60));
        l.frame_sent(1_000_000, 0.001);
        assert!(l.poll().is_none(), "no answer yet");
        // Not ready: the world stays.
        l.on_answer(answer(1_000_000, false, false, 0));
        assert!(l.poll().is_none());
        l.on_answer(answer(1_000_000, true, false, 0));
        let r = l.poll().unwrap();
        assert!(r.trajectory.is_none() && r.timed_out.is_none());

        l.frame_sent(101_000_000, 0.101);
        l.on_answer(answer(101_000_000, true, true, 1));
        assert!(l.poll().is_none(), "the trajectory is still on its way");
        l.on_trajectory(trajectory(101_000_000));
        assert!(l.poll().is_none(), "the gripper goal is still on its way");
        l.on_goal(7);
        let r = l.poll().unwrap();
        let (at, t) = r.trajectory.unwrap();
        assert!(
            (at - 0.171).abs() < 1e-12,
            "takes effect after the charged latency"
        );
        assert_eq!(t.header.stamp.to_ns(), 101_000_000);
        assert_eq!(l.take_goals(), vec![7]);
    }

    #[test]
    fn a_missing_answer_times_out_and_says_so() {
        let mut l = Lockstep::<u8>::new(0.07, Duration::from_millis(1));
        l.frame_sent(1, 0.0);
        l.on_answer(answer(1, true, false, 0));
        l.poll().unwrap();
        l.frame_sent(2, 0.1);
        std::thread::sleep(Duration::from_millis(5));
        let r = l.poll().unwrap();
        assert!(r.timed_out.unwrap().contains("no answer"));
        assert_eq!(l.timeouts, 1);
    }
}
