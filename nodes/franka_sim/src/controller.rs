//! `fr3_arm_controller`: the JointTrajectoryController's semantics (ros2_controllers,
//! Humble/Jazzy), sampled by the twin at every physics step.
//!
//! - A new message replaces the running trajectory; interpolation starts from the
//!   desired state at the time the new trajectory starts (the running trajectory's, or
//!   the hold: franka_ros2's FR3 config, `interpolate_from_desired_state` /
//!   `open_loop_control`), or from the measured state ([`StartFrom::Measured`], the
//!   ros2_controllers default).
//! - `header.stamp` zero = start now; otherwise absolute (sim) time. A trajectory that
//!   ends in the past is rejected.
//! - All joints named (any order, mapped by name); `time_from_start` strictly increasing;
//!   positions only → linear, + velocities → cubic, + accelerations → quintic.
//! - Rejected messages leave the running trajectory (or the hold) untouched.

use tdp_msgs::trajectory_msgs::msg::JointTrajectory;

/// Arm joints in the controller's order.
pub const JOINTS: usize = 7;

/// Why a trajectory was refused; the text is what the controller logs.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Rejection {
    #[error("empty trajectory (no points)")]
    NoPoints,
    #[error("joint_names must name all {JOINTS} joints exactly once ({expected:?}); got {got:?}")]
    JointNames {
        expected: Vec<String>,
        got: Vec<String>,
    },
    #[error("point {point}: {field} has {got} values for {want} joints")]
    Size {
        point: usize,
        field: &'static str,
        got: usize,
        want: usize,
    },
    #[error("point {point}: {field} holds a non-finite value")]
    NotFinite { point: usize, field: &'static str },
    #[error("time_from_start must strictly increase: point {point} is at {time_s} s after {previous_s} s")]
    TimeNotIncreasing {
        point: usize,
        time_s: f64,
        previous_s: f64,
    },
    #[error("the trajectory ends at {end_s:.3} s, in the past (now {now_s:.3} s)")]
    EndsInPast { end_s: f64, now_s: f64 },
    #[error("points mix interpolation orders: point {point} lacks {field} that point 0 has")]
    MixedOrder { point: usize, field: &'static str },
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Knot {
    time_s: f64,
    q: [f64; JOINTS],
    dq: Option<[f64; JOINTS]>,
    ddq: Option<[f64; JOINTS]>,
}

/// Where the spline to a new trajectory starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StartFrom {
    /// What the controller commanded at that instant (the robot's config).
    #[default]
    Desired,
    /// Where the arm is.
    Measured,
}

/// The controller's state: the running trajectory or a hold position.
#[derive(Debug, Clone)]
pub struct TrajectoryController {
    joint_names: Vec<String>,
    knots: Vec<Knot>,
    hold: [f64; JOINTS],
    start_from: StartFrom,
    /// The largest |desired - measured| per joint while a trajectory runs; beyond it the
    /// trajectory is dropped and the arm held where it is (the JTC's path constraints).
    path_tolerance_rad: Option<f64>,
}

fn to_array(v: &[f64], map: &[usize; JOINTS]) -> [f64; JOINTS] {
    std::array::from_fn(|j| v[map[j]])
}

fn seconds(d: &tdp_msgs::builtin_interfaces::msg::Duration) -> f64 {
    d.to_secs_f64()
}

impl TrajectoryController {
    /// A controller holding `q_rad`; `joint_names` in the controller's joint order.
    pub fn new(joint_names: Vec<String>, q_rad: [f64; JOINTS]) -> Self {
        assert_eq!(joint_names.len(), JOINTS);
        Self {
            joint_names,
            knots: Vec::new(),
            hold: q_rad,
            start_from: StartFrom::default(),
            path_tolerance_rad: None,
        }
    }

    pub fn set_path_tolerance(&mut self, tolerance_rad: Option<f64>) {
        self.path_tolerance_rad = tolerance_rad;
    }

    /// The JTC's path check at `now_s`, the arm measured at `q`: a running trajectory
    /// the arm lags by more than the tolerance is dropped and the arm held at `q`.
    /// Returns the lag (rad) when it did so.
    pub fn check_path(&mut self, now_s: f64, q: &[f64; JOINTS]) -> Option<f64> {
        let tolerance = self.path_tolerance_rad?;
        if !self.is_active(now_s) || self.knots.first().is_some_and(|k| now_s < k.time_s) {
            return None;
        }
        let (desired, _) = self.sample(now_s);
        let lag = (0..JOINTS)
            .map(|j| (desired[j] - q[j]).abs())
            .fold(0.0, f64::max);
        (lag > tolerance).then(|| {
            self.hold(*q);
            lag
        })
    }

    pub fn set_start_from(&mut self, start_from: StartFrom) {
        self.start_from = start_from;
    }

    pub fn joint_names(&self) -> &[String] {
        &self.joint_names
    }

    /// Holds `q_rad` (reset; nothing running).
    pub fn hold(&mut self, q_rad: [f64; JOINTS]) {
        self.knots.clear();
        self.hold = q_rad;
    }

    /// Whether a trajectory is still running at `now_s`.
    pub fn is_active(&self, now_s: f64) -> bool {
        self.knots.last().is_some_and(|k| k.time_s > now_s)
    }

    /// Takes a new trajectory at sim time `now_s`, the arm measured at `q`, `dq`.
    pub fn accept(
        &mut self,
        msg: &JointTrajectory,
        now_s: f64,
        q: [f64; JOINTS],
        dq: [f64; JOINTS],
    ) -> Result<(), Rejection> {
        if msg.points.is_empty() {
            return Err(Rejection::NoPoints);
        }
        // Map message columns to our joints by name.
        let mut map = [usize::MAX; JOINTS];
        let names_ok = msg.joint_names.len() == JOINTS
            && self.joint_names.iter().enumerate().all(|(j, name)| {
                match msg.joint_names.iter().position(|n| n == name) {
                    Some(col) => {
                        map[j] = col;
                        true
                    }
                    None => false,
                }
            });
        if !names_ok {
            return Err(Rejection::JointNames {
                expected: self.joint_names.clone(),
                got: msg.joint_names.clone(),
            });
        }
        let has_dq = !msg.points[0].velocities.is_empty();
        let has_ddq = !msg.points[0].accelerations.is_empty();
        let start_s = {
            let s = msg.header.stamp.to_secs_f64();
            if s == 0.0 {
                now_s
            } else {
                s
            }
        };
        let mut knots = Vec::with_capacity(msg.points.len() + 1);
        let mut previous_s = f64::NEG_INFINITY;
        for (i, p) in msg.points.iter().enumerate() {
            let check = |field: &'static str, v: &[f64], required: bool| -> Result<(), Rejection> {
                if v.is_empty() && !required {
                    return Ok(());
                }
                if v.len() != JOINTS {
                    return Err(Rejection::Size {
                        point: i,
                        field,
                        got: v.len(),
                        want: JOINTS,
                    });
                }
                if v.iter().any(|x| !x.is_finite()) {
                    return Err(Rejection::NotFinite { point: i, field });
                }
                Ok(())
            };
            check("positions", &p.positions, true)?;
            check("velocities", &p.velocities, false)?;
            check("accelerations", &p.accelerations, false)?;
            if has_dq && p.velocities.is_empty() {
                return Err(Rejection::MixedOrder {
                    point: i,
                    field: "velocities",
                });
            }
            if has_ddq && p.accelerations.is_empty() {
                return Err(Rejection::MixedOrder {
                    point: i,
                    field: "accelerations",
                });
            }
            let t = seconds(&p.time_from_start);
            if !t.is_finite() || t <= previous_s {
                return Err(Rejection::TimeNotIncreasing {
                    point: i,
                    time_s: t,
                    previous_s,
                });
            }
            previous_s = t;
            knots.push(Knot {
                time_s: start_s + t,
                q: to_array(&p.positions, &map),
                dq: has_dq.then(|| to_array(&p.velocities, &map)),
                ddq: has_ddq.then(|| to_array(&p.accelerations, &map)),
            });
        }
        let end_s = knots.last().map_or(start_s, |k| k.time_s);
        if end_s < now_s {
            return Err(Rejection::EndsInPast { end_s, now_s });
        }
        // Interpolate from the desired (or measured) state, unless the first point is at
        // the start (time_from_start 0: a jump, as in ros2_controllers).
        if knots[0].time_s > start_s.max(now_s) {
            let from = start_s.max(now_s);
            let (q, dq) = match self.start_from {
                StartFrom::Desired => self.sample(now_s),
                StartFrom::Measured => (q, dq),
            };
            knots.insert(
                0,
                Knot {
                    time_s: from,
                    q,
                    dq: has_dq.then_some(dq),
                    ddq: has_ddq.then_some([0.0; JOINTS]),
                },
            );
        }
        self.hold = knots.last().map_or(q, |k| k.q);
        self.knots = knots;
        Ok(())
    }

    /// The desired position and velocity at `now_s`.
    pub fn sample(&self, now_s: f64) -> ([f64; JOINTS], [f64; JOINTS]) {
        let Some(first) = self.knots.first() else {
            return (self.hold, [0.0; JOINTS]);
        };
        if now_s < first.time_s {
            // Not started yet (stamp in the future): hold the start.
            return (first.q, [0.0; JOINTS]);
        }
        let last = self.knots.last().expect("non-empty");
        if now_s >= last.time_s {
            return (last.q, [0.0; JOINTS]);
        }
        let i = self
            .knots
            .windows(2)
            .position(|w| now_s < w[1].time_s)
            .expect("inside");
        let (a, b) = (&self.knots[i], &self.knots[i + 1]);
        let h = b.time_s - a.time_s;
        let t = now_s - a.time_s;
        let mut q = [0.0; JOINTS];
        let mut dq = [0.0; JOINTS];
        for j in 0..JOINTS {
            (q[j], dq[j]) = match (a.dq, b.dq, a.ddq, b.ddq) {
                (Some(va), Some(vb), Some(aa), Some(ab)) => {
                    quintic(a.q[j], va[j], aa[j], b.q[j], vb[j], ab[j], h, t)
                }
                (Some(va), Some(vb), _, _) => cubic(a.q[j], va[j], b.q[j], vb[j], h, t),
                _ => {
                    let v = (b.q[j] - a.q[j]) / h;
                    (a.q[j] + v * t, v)
                }
            };
        }
        (q, dq)
    }
}

/// Cubic Hermite segment: position and velocity at `t` of `h`.
fn cubic(q0: f64, v0: f64, q1: f64, v1: f64, h: f64, t: f64) -> (f64, f64) {
    let a2 = (3.0 * (q1 - q0) - (2.0 * v0 + v1) * h) / (h * h);
    let a3 = (2.0 * (q0 - q1) + (v0 + v1) * h) / (h * h * h);
    (
        q0 + v0 * t + a2 * t * t + a3 * t * t * t,
        v0 + 2.0 * a2 * t + 3.0 * a3 * t * t,
    )
}

/// Quintic segment matching position, velocity and acceleration at both ends.
#[allow(clippy::too_many_arguments)]
fn quintic(q0: f64, v0: f64, a0: f64, q1: f64, v1: f64, a1: f64, h: f64, t: f64) -> (f64, f64) {
    let (h2, h3, h4, h5) = (h * h, h * h * h, h.powi(4), h.powi(5));
    let c3 = (20.0 * (q1 - q0) - (8.0 * v1 + 12.0 * v0) * h - (3.0 * a0 - a1) * h2) / (2.0 * h3);
    let c4 =
        (30.0 * (q0 - q1) + (14.0 * v1 + 16.0 * v0) * h + (3.0 * a0 - 2.0 * a1) * h2) / (2.0 * h4);
    let c5 = (12.0 * (q1 - q0) - (6.0 * v1 + 6.0 * v0) * h - (a0 - a1) * h2) / (2.0 * h5);
    let c2 = a0 / 2.0;
    let q = q0 + v0 * t + c2 * t * t + c3 * t.powi(3) + c4 * t.powi(4) + c5 * t.powi(5);
    let v = v0 + 2.0 * c2 * t + 3.0 * c3 * t * t + 4.0 * c4 * t.powi(3) + 5.0 * c5 * t.powi(4);
    (q, v)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tdp_msgs::builtin_interfaces::msg::Duration;
    use tdp_msgs::trajectory_msgs::msg::JointTrajectoryPoint;

    fn names() -> Vec<String> {
        (1..=7).map(|j| format!("fr3_joint{j}")).collect()
    }

    fn point(q: f64, dq: Option<f64>, t: f64) -> JointTrajectoryPoint {
        JointTrajectoryPoint {
            positions: vec![q; 7],
            velocities: dq.map(|v| vec![v; 7]).unwrap_or_default(),
            time_from_start: Duration::from_secs_f64(t),
            ..Default::default()
        }
    }

    fn traj(points: Vec<JointTrajectoryPoint>) -> JointTrajectory {
        JointTrajectory {
            joint_names: names(),
            points,
            ..Default::default()
        }
    }

    #[test]
    fn linear_without_velocities_cubic_with_them() {
        let mut c = TrajectoryController::new(names(), [0.0; 7]);
        c.set_start_from(StartFrom::Measured);
        c.accept(&traj(vec![point(1.0, None, 1.0)]), 0.0, [0.0; 7], [0.0; 7])
            .unwrap();
        assert!((c.sample(0.5).0[3] - 0.5).abs() < 1e-12);
        c.accept(
            &traj(vec![point(1.0, Some(0.0), 1.0)]),
            0.0,
            [0.0; 7],
            [0.0; 7],
        )
        .unwrap();
        let (q, dq) = c.sample(0.5);
        assert!(
            (q[0] - 0.5).abs() < 1e-12 && (dq[0] - 1.5).abs() < 1e-12,
            "{q:?} {dq:?}"
        );
        assert!(c.sample(0.0).1[0].abs() < 1e-12, "starts at rest");
        assert_eq!(c.sample(2.0), ([1.0; 7], [0.0; 7]), "holds the end");
    }

    #[test]
    fn quintic_meets_its_end_conditions() {
        let (q, v) = quintic(0.0, 0.5, 0.0, 1.0, 0.0, 0.0, 2.0, 2.0);
        assert!((q - 1.0).abs() < 1e-9 && v.abs() < 1e-9);
        let (q, v) = quintic(0.0, 0.5, 0.0, 1.0, 0.0, 0.0, 2.0, 0.0);
        assert!(q.abs() < 1e-12 && (v - 0.5).abs() < 1e-12);
    }

    #[test]
    fn a_new_message_replaces_the_running_one_from_the_measured_or_desired_state() {
        let mut c = TrajectoryController::new(names(), [0.0; 7]);
        c.set_start_from(StartFrom::Measured);
        c.accept(&traj(vec![point(1.0, None, 1.0)]), 0.0, [0.0; 7], [0.0; 7])
            .unwrap();
        c.accept(&traj(vec![point(-1.0, None, 1.0)]), 0.5, [0.4; 7], [0.0; 7])
            .unwrap();
        assert!((c.sample(0.5).0[0] - 0.4).abs() < 1e-12);
        assert!((c.sample(1.5).0[0] + 1.0).abs() < 1e-12);
        // From the desired state (the default): the arm lags at 0.4, the spline goes on
        // from where the running one was (0.5 rad, 1 rad/s), without a jump.
        let mut c = TrajectoryController::new(names(), [0.0; 7]);
        c.accept(&traj(vec![point(1.0, None, 1.0)]), 0.0, [0.0; 7], [0.0; 7])
            .unwrap();
        c.accept(
            &traj(vec![point(-1.0, Some(0.0), 1.0)]),
            0.5,
            [0.4; 7],
            [0.0; 7],
        )
        .unwrap();
        let (q, dq) = c.sample(0.5);
        assert!((q[0] - 0.5).abs() < 1e-12 && (dq[0] - 1.0).abs() < 1e-12);
        assert!((c.sample(1.5).0[0] + 1.0).abs() < 1e-12);
    }

    #[test]
    fn joints_are_mapped_by_name_in_any_order() {
        let mut c = TrajectoryController::new(names(), [0.0; 7]);
        let mut msg = traj(vec![JointTrajectoryPoint {
            positions: (0..7).map(|j| j as f64).collect(),
            time_from_start: Duration { sec: 1, nanosec: 0 },
            ..Default::default()
        }]);
        msg.joint_names.reverse();
        c.accept(&msg, 0.0, [0.0; 7], [0.0; 7]).unwrap();
        assert_eq!(c.sample(1.0).0, [6.0, 5.0, 4.0, 3.0, 2.0, 1.0, 0.0]);
    }

    #[test]
    fn bad_trajectories_are_rejected_and_the_hold_is_kept() {
        let mut c = TrajectoryController::new(names(), [0.3; 7]);
        let mut wrong = traj(vec![point(1.0, None, 1.0)]);
        wrong.joint_names[2] = "panda_joint3".into();
        assert!(matches!(
            c.accept(&wrong, 0.0, [0.3; 7], [0.0; 7]),
            Err(Rejection::JointNames { .. })
        ));
        let mut six = traj(vec![point(1.0, None, 1.0)]);
        six.joint_names.pop();
        assert!(matches!(
            c.accept(&six, 0.0, [0.3; 7], [0.0; 7]),
            Err(Rejection::JointNames { .. })
        ));
        let back = traj(vec![point(1.0, None, 1.0), point(1.0, None, 0.5)]);
        assert!(matches!(
            c.accept(&back, 0.0, [0.3; 7], [0.0; 7]),
            Err(Rejection::TimeNotIncreasing { .. })
        ));
        let nan = traj(vec![point(f64::NAN, None, 1.0)]);
        assert!(matches!(
            c.accept(&nan, 0.0, [0.3; 7], [0.0; 7]),
            Err(Rejection::NotFinite { .. })
        ));
        assert!(matches!(
            c.accept(&traj(vec![]), 0.0, [0.3; 7], [0.0; 7]),
            Err(Rejection::NoPoints)
        ));
        let mut past = traj(vec![point(1.0, None, 1.0)]);
        past.header.stamp.sec = 10;
        assert!(matches!(
            c.accept(&past, 20.0, [0.3; 7], [0.0; 7]),
            Err(Rejection::EndsInPast { .. })
        ));
        assert_eq!(c.sample(5.0).0, [0.3; 7]);
    }

    #[test]
    fn a_stamp_in_the_future_waits() {
        let mut c = TrajectoryController::new(names(), [0.0; 7]);
        let mut msg = traj(vec![point(1.0, None, 1.0)]);
        msg.header.stamp.sec = 2;
        c.accept(&msg, 0.0, [0.0; 7], [0.0; 7]).unwrap();
        assert_eq!(c.sample(1.0).0, [0.0; 7]);
        assert!((c.sample(2.5).0[0] - 0.5).abs() < 1e-12);
    }
}
