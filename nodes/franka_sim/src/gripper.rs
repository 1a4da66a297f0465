//! The franka_gripper node's behaviour: `move`, `grasp` and `homing` goals run one at a
//! time to completion (goals are never preempted; later ones wait), fingers move at the
//! goal's speed, and a grasp succeeds when `width − ε_inner < measured < width + ε_outer`.

use std::collections::VecDeque;

/// Widest opening of the Franka hand [m].
pub const MAX_WIDTH_M: f64 = 0.08;
/// A motion ends when the fingers stop (blocked or arrived) for this long [s].
const SETTLE_S: f64 = 0.1;
/// Or after this long at the latest [s].
const TIMEOUT_S: f64 = 5.0;
/// Homing speed [m/s].
const HOMING_SPEED_M_S: f64 = 0.1;

/// A gripper goal, as the three actions carry them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GripperGoal {
    Move {
        width_m: f64,
        speed_m_s: f64,
    },
    Grasp {
        width_m: f64,
        epsilon_inner_m: f64,
        epsilon_outer_m: f64,
        speed_m_s: f64,
        force_n: f64,
    },
    Homing,
}

/// The result the action returns.
#[derive(Debug, Clone, PartialEq)]
pub struct GripperOutcome {
    pub goal_id: u64,
    pub success: bool,
    pub error: String,
    pub width_m: f64,
}

#[derive(Debug, Clone, Copy)]
struct Running {
    id: u64,
    goal: GripperGoal,
    start_s: f64,
    start_width_m: f64,
    target_m: f64,
    speed_m_s: f64,
    still_since_s: Option<f64>,
    last_width_m: f64,
}

/// Goal queue and the running motion; the twin calls [`Gripper::update`] every step and
/// drives the finger servos with [`Gripper::servo_width_m`].
#[derive(Debug, Default)]
pub struct Gripper {
    queue: VecDeque<(u64, GripperGoal)>,
    running: Option<Running>,
    servo_width_m: f64,
    next_id: u64,
}

fn validate(goal: &GripperGoal) -> Result<(), String> {
    let (width, speed) = match *goal {
        GripperGoal::Move { width_m, speed_m_s } => (width_m, speed_m_s),
        GripperGoal::Grasp {
            width_m,
            speed_m_s,
            epsilon_inner_m,
            epsilon_outer_m,
            force_n,
        } => {
            if !(epsilon_inner_m.is_finite()
                && epsilon_outer_m.is_finite()
                && epsilon_inner_m >= 0.0
                && epsilon_outer_m >= 0.0)
            {
                return Err(format!("epsilon must be finite and >= 0 (inner {epsilon_inner_m}, outer {epsilon_outer_m})"));
            }
            if !(force_n.is_finite() && force_n >= 0.0) {
                return Err(format!("force must be finite and >= 0 N, got {force_n}"));
            }
            (width_m, speed_m_s)
        }
        GripperGoal::Homing => return Ok(()),
    };
    if !(width.is_finite() && (0.0..=MAX_WIDTH_M).contains(&width)) {
        return Err(format!("width {width} m is outside 0 to {MAX_WIDTH_M} m"));
    }
    if !(speed.is_finite() && speed > 0.0) {
        return Err(format!("speed must be > 0 m/s, got {speed}"));
    }
    Ok(())
}

impl Gripper {
    pub fn new(width_m: f64) -> Self {
        Self {
            servo_width_m: width_m,
            ..Default::default()
        }
    }

    /// Queues a goal; invalid goals are aborted at once (returned as a failed outcome).
    pub fn submit(&mut self, goal: GripperGoal) -> Result<u64, GripperOutcome> {
        self.next_id += 1;
        let id = self.next_id;
        if let Err(error) = validate(&goal) {
            return Err(GripperOutcome {
                goal_id: id,
                success: false,
                error,
                width_m: self.servo_width_m,
            });
        }
        self.queue.push_back((id, goal));
        Ok(id)
    }

    pub fn is_idle(&self) -> bool {
        self.running.is_none() && self.queue.is_empty()
    }

    /// The width the finger servos should hold now [m].
    pub fn servo_width_m(&self) -> f64 {
        self.servo_width_m
    }

    /// Advances the running goal at sim time `now_s` with the measured width; returns the
    /// outcome when a goal finishes.
    pub fn update(&mut self, now_s: f64, measured_width_m: f64) -> Option<GripperOutcome> {
        if self.running.is_none() {
            let (id, goal) = self.queue.pop_front()?;
            let (target_m, speed_m_s) = match goal {
                GripperGoal::Move { width_m, speed_m_s } => (width_m, speed_m_s),
                // Squeeze: aim inside the object so the fingers press on it.
                GripperGoal::Grasp { speed_m_s, .. } => (0.0, speed_m_s),
                GripperGoal::Homing => (MAX_WIDTH_M, HOMING_SPEED_M_S),
            };
            self.running = Some(Running {
                id,
                goal,
                start_s: now_s,
                start_width_m: measured_width_m,
                target_m,
                speed_m_s,
                still_since_s: None,
                last_width_m: measured_width_m,
            });
        }
        let r = self.running.as_mut().expect("running");
        // The servo target ramps at the goal's speed.
        let elapsed = now_s - r.start_s;
        let travel = r.speed_m_s * elapsed;
        let ramp_done = travel >= (r.target_m - r.start_width_m).abs();
        self.servo_width_m = if ramp_done {
            r.target_m
        } else {
            r.start_width_m + travel * (r.target_m - r.start_width_m).signum()
        };
        let moving = (measured_width_m - r.last_width_m).abs() > 1e-5;
        r.last_width_m = measured_width_m;
        if moving {
            r.still_since_s = None;
        } else if r.still_since_s.is_none() {
            r.still_since_s = Some(now_s);
        }
        let settled = r.still_since_s.is_some_and(|t| now_s - t >= SETTLE_S);
        // A grasp ends when the fingers are blocked; a move when the ramp is done and
        // the fingers have stopped.
        let blocked = matches!(r.goal, GripperGoal::Grasp { .. }) && settled && elapsed > SETTLE_S;
        let finished = (ramp_done && settled) || blocked || elapsed > TIMEOUT_S;
        if !finished {
            return None;
        }
        let r = self.running.take().expect("running");
        let (success, error) = match r.goal {
            GripperGoal::Grasp {
                width_m,
                epsilon_inner_m,
                epsilon_outer_m,
                ..
            } => {
                let ok = width_m - epsilon_inner_m < measured_width_m
                    && measured_width_m < width_m + epsilon_outer_m;
                // The fingers keep squeezing whatever they hold, as the real gripper does.
                self.servo_width_m = if ok { r.target_m } else { measured_width_m };
                let error = if ok {
                    String::new()
                } else {
                    format!(
                        "grasp failed: width {measured_width_m:.4} m is not within ({:.4}, {:.4}) m",
                        width_m - epsilon_inner_m,
                        width_m + epsilon_outer_m
                    )
                };
                (ok, error)
            }
            GripperGoal::Move { width_m, .. } => {
                let ok = (measured_width_m - width_m).abs() < 0.005;
                let error = if ok {
                    String::new()
                } else {
                    format!("move stopped at {measured_width_m:.4} m (goal {width_m:.4} m)")
                };
                (ok, error)
            }
            GripperGoal::Homing => (true, String::new()),
        };
        Some(GripperOutcome {
            goal_id: r.id,
            success,
            error,
            width_m: measured_width_m,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Fingers that follow the servo at most `rate` per step and stop at `block`.
    fn run(g: &mut Gripper, mut width: f64, block: f64) -> (GripperOutcome, f64) {
        let dt = 0.002;
        for k in 0..10_000 {
            let now = k as f64 * dt;
            if let Some(o) = g.update(now, width) {
                return (o, now);
            }
            let target = g.servo_width_m().max(block);
            width += (target - width).clamp(-0.2 * dt, 0.2 * dt);
        }
        panic!("never finished");
    }

    #[test]
    fn grasp_succeeds_inside_epsilon_and_fails_outside() {
        let mut g = Gripper::new(0.08);
        g.submit(GripperGoal::Grasp {
            width_m: 0.04,
            epsilon_inner_m: 0.005,
            epsilon_outer_m: 0.005,
            speed_m_s: 0.1,
            force_n: 20.0,
        })
        .unwrap();
        let (o, _) = run(&mut g, 0.08, 0.041);
        assert!(o.success, "{o:?}");
        g.submit(GripperGoal::Grasp {
            width_m: 0.04,
            epsilon_inner_m: 0.005,
            epsilon_outer_m: 0.005,
            speed_m_s: 0.1,
            force_n: 20.0,
        })
        .unwrap();
        let (o, _) = run(&mut g, 0.08, 0.0);
        assert!(!o.success && o.error.contains("grasp failed"), "{o:?}");
    }

    #[test]
    fn move_runs_at_the_goal_speed() {
        let mut g = Gripper::new(0.0);
        g.submit(GripperGoal::Move {
            width_m: 0.08,
            speed_m_s: 0.05,
        })
        .unwrap();
        let (o, t) = run(&mut g, 0.0, 0.0);
        assert!(o.success);
        assert!(
            (1.5..2.0).contains(&t),
            "0.08 m at 0.05 m/s takes 1.6 s, took {t}"
        );
    }

    #[test]
    fn goals_outside_the_hand_are_aborted() {
        let mut g = Gripper::new(0.08);
        let e = g
            .submit(GripperGoal::Move {
                width_m: 0.09,
                speed_m_s: 0.1,
            })
            .unwrap_err();
        assert!(!e.success && e.error.contains("outside 0 to 0.08"), "{e:?}");
        assert!(g
            .submit(GripperGoal::Move {
                width_m: -0.01,
                speed_m_s: 0.1
            })
            .is_err());
        assert!(g
            .submit(GripperGoal::Move {
                width_m: f64::NAN,
                speed_m_s: 0.1
            })
            .is_err());
        assert!(g
            .submit(GripperGoal::Move {
                width_m: 0.04,
                speed_m_s: 0.0
            })
            .is_err());
        assert!(g.is_idle());
    }

    #[test]
    fn goals_queue_and_run_in_order() {
        let mut g = Gripper::new(0.08);
        let a = g
            .submit(GripperGoal::Move {
                width_m: 0.02,
                speed_m_s: 0.1,
            })
            .unwrap();
        let b = g.submit(GripperGoal::Homing).unwrap();
        let (o1, _) = run(&mut g, 0.08, 0.0);
        let (o2, _) = run(&mut g, o1.width_m, 0.0);
        assert_eq!((o1.goal_id, o2.goal_id), (a, b));
        assert!((o2.width_m - 0.08).abs() < 0.002);
    }
}
