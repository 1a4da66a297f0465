//! A predicted chunk → the JointTrajectory the controller gets, with the safety rules
//! applied (DESIGN "Timing on the robot" and "Safety, always on").
//!
//! Row `r` of a chunk is the joint state the policy wants `r + 2 - n_obs` control steps
//! after the observation (the dataset's action is the next step's state), so the first
//! executed row is due one step after the observation. Rows already due when the chunk
//! is ready are dropped; the rest go out with `time_from_start` from the observation
//! stamp, positions and velocities (cubic interpolation in the JTC).

use tdp_geometry::fr3::JOINTS;
use tdp_msgs::builtin_interfaces::msg::Duration;
use tdp_msgs::std_msgs::msg::Header;
use tdp_msgs::trajectory_msgs::msg::{JointTrajectory, JointTrajectoryPoint};

use crate::config::{CommandConfig, EndVelocity, Limits};
use crate::inputs::time_of_ns;

/// Why a chunk (or a gripper goal) was not sent. Each kind is counted in the status.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Refusal {
    #[error("disabled: waiting for true on the enable topic")]
    Disabled,
    #[error("stale {what}: newest is {age_ms:.0} ms old (watchdog {limit_ms:.0} ms)")]
    Stale {
        what: &'static str,
        age_ms: f64,
        limit_ms: f64,
    },
    #[error("no {what} within tolerance of the observation step at {at_ms:.0} ms before the newest frame")]
    NoObservation { what: &'static str, at_ms: f64 },
    #[error("bad input: {0}")]
    BadInput(String),
    #[error("no voxel trajectory yet: a TDP checkpoint needs the sub-task's trajectory")]
    NoTrajectory,
    #[error("inference failed: {0}")]
    Inference(String),
    #[error("non-finite value in predicted row {row}, column {column}")]
    NonFinite { row: usize, column: usize },
    #[error("late: every executed point was due before the chunk was ready ({latency_ms:.0} ms after the observation)")]
    Late { latency_ms: f64 },
    #[error("too fast: joint {joint} must move {delta_rad:.3} rad in {dt_ms:.0} ms ({speed:.2} rad/s > limit {limit:.2}) {from}")]
    TooFast {
        joint: usize,
        delta_rad: f64,
        dt_ms: f64,
        speed: f64,
        limit: f64,
        from: &'static str,
    },
}

impl Refusal {
    /// A short name for counting and for "once per episode of trouble" logging.
    pub fn kind(&self) -> &'static str {
        match self {
            Self::Disabled => "disabled",
            Self::Stale { what, .. } => match *what {
                "image" => "stale_image",
                "wrist image" => "stale_image",
                "joint state" => "stale_joint_state",
                _ => "stale_gripper_state",
            },
            Self::NoObservation { .. } => "no_observation",
            Self::BadInput(_) => "bad_input",
            Self::NoTrajectory => "no_trajectory",
            Self::Inference(_) => "inference",
            Self::NonFinite { .. } => "non_finite",
            Self::Late { .. } => "late",
            Self::TooFast { .. } => "too_fast",
        }
    }
}

/// The points sent to the controller, kept to evaluate the running trajectory when the
/// next chunk takes over.
#[derive(Debug, Clone, PartialEq)]
pub struct Sent {
    pub due_ns: Vec<i64>,
    pub positions: Vec<[f64; JOINTS]>,
    pub velocities: Vec<[f64; JOINTS]>,
}

impl Sent {
    /// Position and velocity the trajectory asks for at `t_ns`: cubic Hermite between
    /// points (what the JTC's spline does), the last point held after the end.
    pub fn sample(&self, t_ns: i64) -> ([f64; JOINTS], [f64; JOINTS]) {
        let n = self.due_ns.len();
        if t_ns <= self.due_ns[0] {
            return (self.positions[0], self.velocities[0]);
        }
        if t_ns >= self.due_ns[n - 1] {
            return (self.positions[n - 1], [0.0; JOINTS]);
        }
        let i = self.due_ns.partition_point(|d| *d <= t_ns) - 1;
        let h = (self.due_ns[i + 1] - self.due_ns[i]) as f64 * 1e-9;
        let s = (t_ns - self.due_ns[i]) as f64 * 1e-9 / h;
        let (h00, h10, h01, h11) = (
            2.0 * s.powi(3) - 3.0 * s * s + 1.0,
            s.powi(3) - 2.0 * s * s + s,
            -2.0 * s.powi(3) + 3.0 * s * s,
            s.powi(3) - s * s,
        );
        let (d00, d10, d01, d11) = (
            6.0 * s * s - 6.0 * s,
            3.0 * s * s - 4.0 * s + 1.0,
            -6.0 * s * s + 6.0 * s,
            3.0 * s * s - 2.0 * s,
        );
        let (p0, p1, v0, v1) = (
            self.positions[i],
            self.positions[i + 1],
            self.velocities[i],
            self.velocities[i + 1],
        );
        let mut p = [0.0; JOINTS];
        let mut v = [0.0; JOINTS];
        for j in 0..JOINTS {
            p[j] = h00 * p0[j] + h10 * h * v0[j] + h01 * p1[j] + h11 * h * v1[j];
            v[j] = (d00 * p0[j] + d10 * h * v0[j] + d01 * p1[j] + d11 * h * v1[j]) / h;
        }
        (p, v)
    }
}

impl Sent {
    /// How far (`p`, `v`) at `t_ns` is from what this trajectory asks for then:
    /// (position rad, velocity rad/s), max over joints.
    pub fn gap_at(&self, t_ns: i64, p: &[f64; JOINTS], v: &[f64; JOINTS]) -> (f64, f64) {
        let (sp, sv) = self.sample(t_ns);
        (0..JOINTS).fold((0.0f64, 0.0f64), |(dp, dv), j| {
            (dp.max((p[j] - sp[j]).abs()), dv.max((v[j] - sv[j]).abs()))
        })
    }

    /// The points of a received JointTrajectory (absolute due times from its stamp);
    /// `None` for an empty or malformed one.
    pub fn from_trajectory(t: &JointTrajectory) -> Option<Self> {
        let stamp = crate::inputs::stamp_ns(&t.header.stamp);
        let mut sent = Sent {
            due_ns: Vec::new(),
            positions: Vec::new(),
            velocities: Vec::new(),
        };
        for p in &t.points {
            let d = &p.time_from_start;
            sent.due_ns
                .push(stamp + i64::from(d.sec) * 1_000_000_000 + i64::from(d.nanosec));
            sent.positions.push(p.positions.as_slice().try_into().ok()?);
            sent.velocities
                .push(p.velocities.as_slice().try_into().unwrap_or([0.0; JOINTS]));
        }
        (!sent.due_ns.is_empty()).then_some(sent)
    }
}

/// The hand-over from `running` to `next`, seen from outside: how far `next`'s first
/// point is from `running`'s spline at the same time, (position rad, velocity rad/s),
/// max over joints.
pub fn seam(running: &Sent, next: &Sent) -> (f64, f64) {
    running.gap_at(next.due_ns[0], &next.positions[0], &next.velocities[0])
}

/// Checks a JointTrajectory as the controller got it against the safety rules, from the
/// outside (a recorded bag, a benchmark): 7 named joints, finite values, targets inside
/// the limits, strictly increasing times after `received_ns`, and no step faster than
/// the velocity limits: from `measured` (the arm when it was received) to the first
/// point over at least `dt_ns` (the chunk's control step), and between points. Returns
/// every violation found.
pub fn audit(
    t: &JointTrajectory,
    received_ns: i64,
    measured: Option<&[f64; JOINTS]>,
    limits: &Limits,
    dt_ns: i64,
) -> Vec<String> {
    let mut bad = Vec::new();
    if t.joint_names.len() != JOINTS {
        bad.push(format!("{} joints named", t.joint_names.len()));
    }
    let Some(sent) = Sent::from_trajectory(t) else {
        bad.push("no points, or a point without 7 positions".into());
        return bad;
    };
    // 1 ms of slack for stamps rounded by the transport.
    if sent.due_ns[0] <= received_ns - 1_000_000 {
        bad.push(format!(
            "first point due {:.1} ms before the message arrived",
            (received_ns - sent.due_ns[0]) as f64 * 1e-6
        ));
    }
    let mut from = measured.copied();
    let mut from_ns = received_ns;
    for (i, (p, due)) in sent.positions.iter().zip(&sent.due_ns).enumerate() {
        if i > 0 && *due <= sent.due_ns[i - 1] {
            bad.push(format!("point {i}: time_from_start does not increase"));
        }
        for j in 0..JOINTS {
            let (q, v) = (p[j], sent.velocities[i][j]);
            if !q.is_finite() || !v.is_finite() {
                bad.push(format!("point {i} joint {}: not finite", j + 1));
            } else if q < limits.q_min_rad[j] - 1e-9 || q > limits.q_max_rad[j] + 1e-9 {
                bad.push(format!(
                    "point {i} joint {}: {q:.4} rad outside the limits",
                    j + 1
                ));
            } else if v.abs() > limits.dq_max_rad_s[j] + 1e-9 {
                bad.push(format!(
                    "point {i} joint {}: velocity {v:.3} rad/s over the limit",
                    j + 1
                ));
            }
            if let Some(f) = &from {
                let mut span = (*due - from_ns).max(1) as f64 * 1e-9;
                if i == 0 {
                    span = span.max(dt_ns as f64 * 1e-9);
                }
                let speed = (q - f[j]).abs() / span;
                // 2 % slack: the arm moved on a little between sending and receiving.
                if speed > limits.dq_max_rad_s[j] * 1.02 {
                    bad.push(format!(
                        "point {i} joint {}: {speed:.2} rad/s needed, limit {}",
                        j + 1,
                        limits.dq_max_rad_s[j]
                    ));
                }
            }
        }
        from = Some(*p);
        from_ns = *due;
    }
    bad
}

/// How much the new chunk's first point differs from what the running trajectory asks
/// for at the same time: max over joints.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Seam {
    /// Before the cross-fade (what the network alone would have done).
    pub raw_position_rad: f64,
    pub raw_velocity_rad_s: f64,
    /// As sent.
    pub position_rad: f64,
    pub velocity_rad_s: f64,
}

/// A chunk ready to publish.
#[derive(Debug, Clone, PartialEq)]
pub struct Command {
    pub trajectory: JointTrajectory,
    pub sent: Sent,
    /// Targets moved inside the joint limits.
    pub clamped: usize,
    /// Against the previous chunk, if it still ran.
    pub seam: Option<Seam>,
    /// Chunk rows of the points sent (for the gripper schedule and markers).
    pub rows: Vec<usize>,
}

/// What a chunk needs besides its rows.
pub struct ChunkTiming {
    pub obs_stamp_ns: i64,
    pub dt_ns: i64,
    pub n_obs_steps: usize,
    pub first_executed: usize,
    pub n_executed: usize,
}

impl ChunkTiming {
    /// When row `r` is due.
    pub fn due_ns(&self, r: usize) -> i64 {
        self.obs_stamp_ns + (r as i64 + 2 - self.n_obs_steps as i64) * self.dt_ns
    }
}

/// Builds the trajectory for `rows` (joints + gripper per row, robot units), or says why
/// not. `measured` is the arm's newest state at `now_ns`; `previous` the running chunk.
#[allow(clippy::too_many_arguments)]
pub fn build(
    rows: &[Vec<f64>],
    timing: &ChunkTiming,
    now_ns: i64,
    measured: &[f64; JOINTS],
    previous: Option<&Sent>,
    joint_names: &[String; JOINTS],
    cfg: &CommandConfig,
    limits: &Limits,
) -> Result<Command, Refusal> {
    for (r, row) in rows.iter().enumerate() {
        if let Some(c) = row.iter().position(|v| !v.is_finite()) {
            return Err(Refusal::NonFinite { row: r, column: c });
        }
    }
    let dt = timing.dt_ns as f64 * 1e-9;
    let min_lead_ns = (cfg.min_lead_ms * 1e6) as i64;
    let executed =
        timing.first_executed..(timing.first_executed + timing.n_executed).min(rows.len());
    let kept: Vec<usize> = executed
        .clone()
        .filter(|&r| timing.due_ns(r) > now_ns + min_lead_ns)
        .collect();
    if kept.is_empty() {
        return Err(Refusal::Late {
            latency_ms: (now_ns - timing.obs_stamp_ns) as f64 * 1e-6,
        });
    }
    let mut clamped = 0;
    let clamp = |r: usize, clamped: &mut usize| -> [f64; JOINTS] {
        let mut q = [0.0; JOINTS];
        for j in 0..JOINTS {
            q[j] = rows[r][j].clamp(limits.q_min_rad[j], limits.q_max_rad[j]);
            if q[j] != rows[r][j] {
                *clamped += 1;
            }
        }
        q
    };
    let last_executed = executed.end - 1;
    let mut positions = Vec::with_capacity(kept.len());
    let mut velocities = Vec::with_capacity(kept.len());
    for &r in &kept {
        positions.push(clamp(r, &mut clamped));
        let mut v = [0.0; JOINTS];
        let zero_end = r == last_executed && cfg.end_velocity == EndVelocity::Zero;
        if !zero_end {
            // Central differences over the chunk's own rows (one-sided at its ends).
            let (a, b) = (r.saturating_sub(1), (r + 1).min(rows.len() - 1));
            for j in 0..JOINTS {
                let qa = rows[a][j].clamp(limits.q_min_rad[j], limits.q_max_rad[j]);
                let qb = rows[b][j].clamp(limits.q_min_rad[j], limits.q_max_rad[j]);
                v[j] = ((qb - qa) / ((b - a) as f64 * dt))
                    .clamp(-limits.dq_max_rad_s[j], limits.dq_max_rad_s[j]);
            }
        }
        velocities.push(v);
    }
    let due_ns: Vec<i64> = kept.iter().map(|&r| timing.due_ns(r)).collect();

    // The hand-over: cross-fade the points the running trajectory also covers.
    let mut seam = None;
    if let Some(prev) = previous.filter(|p| p.due_ns.last().is_some_and(|&end| end >= now_ns)) {
        let (raw_p, raw_v) = prev.gap_at(due_ns[0], &positions[0], &velocities[0]);
        if cfg.blend_overlap {
            let end = *prev.due_ns.last().expect("checked non-empty");
            let overlap = due_ns.iter().filter(|&&d| d <= end).count();
            for i in 0..overlap {
                let (op, ov) = prev.sample(due_ns[i]);
                let w = (i + 1) as f64 / (overlap + 1) as f64;
                for j in 0..JOINTS {
                    positions[i][j] = w * positions[i][j] + (1.0 - w) * op[j];
                    velocities[i][j] = w * velocities[i][j] + (1.0 - w) * ov[j];
                }
            }
        }
        let (p, v) = prev.gap_at(due_ns[0], &positions[0], &velocities[0]);
        seam = Some(Seam {
            raw_position_rad: raw_p,
            raw_velocity_rad_s: raw_v,
            position_rad: p,
            velocity_rad_s: v,
        });
    }

    // Velocity limits: the jump from the measured state may be at most dq_max x dt (or
    // x the time to the first point, when that is longer), and between points.
    let mut from = *measured;
    let mut from_ns = now_ns;
    for (i, p) in positions.iter().enumerate() {
        let mut span = (due_ns[i] - from_ns) as f64 * 1e-9;
        if i == 0 {
            span = span.max(dt);
        }
        for j in 0..JOINTS {
            let speed = (p[j] - from[j]).abs() / span;
            if speed > limits.dq_max_rad_s[j] {
                return Err(Refusal::TooFast {
                    joint: j + 1,
                    delta_rad: p[j] - from[j],
                    dt_ms: span * 1e3,
                    speed,
                    limit: limits.dq_max_rad_s[j],
                    from: if i == 0 {
                        "from the measured state"
                    } else {
                        "between points"
                    },
                });
            }
        }
        from = *p;
        from_ns = due_ns[i];
    }

    let points = positions
        .iter()
        .zip(&velocities)
        .zip(&due_ns)
        .map(|((p, v), due)| {
            let t = time_of_ns(due - timing.obs_stamp_ns);
            JointTrajectoryPoint {
                positions: p.to_vec(),
                velocities: v.to_vec(),
                time_from_start: Duration {
                    sec: t.sec,
                    nanosec: t.nanosec,
                },
                ..Default::default()
            }
        })
        .collect();
    Ok(Command {
        trajectory: JointTrajectory {
            header: Header {
                stamp: time_of_ns(timing.obs_stamp_ns),
                frame_id: String::new(),
            },
            joint_names: joint_names.to_vec(),
            points,
        },
        sent: Sent {
            due_ns,
            positions,
            velocities,
        },
        clamped,
        seam,
        rows: kept,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::PolicyNodeConfig;

    const DT: i64 = 100_000_000;

    fn setup() -> (CommandConfig, Limits, [String; JOINTS]) {
        let v = PolicyNodeConfig::embedded().validate().unwrap();
        (v.config.command, v.limits, v.arm_joints)
    }

    /// `build` for an observation at `obs` ns, ready at `now` ns, shipped limits and names.
    fn chunk(
        cfg: &CommandConfig,
        rows: &[Vec<f64>],
        obs: i64,
        now: i64,
        measured: &[f64; JOINTS],
        previous: Option<&Sent>,
    ) -> Result<Command, Refusal> {
        let (_, limits, names) = setup();
        build(
            rows,
            &timing(obs),
            now,
            measured,
            previous,
            &names,
            cfg,
            &limits,
        )
    }

    fn timing(obs: i64) -> ChunkTiming {
        ChunkTiming {
            obs_stamp_ns: obs,
            dt_ns: DT,
            n_obs_steps: 2,
            first_executed: 1,
            n_executed: 8,
        }
    }

    /// A chunk moving joint 1 at `speed` rad/s from the ready pose (row 0 = observation).
    fn moving(speed: f64, from: f64) -> Vec<Vec<f64>> {
        let ready = tdp_geometry::fr3::READY_POSE_RAD;
        (0..12)
            .map(|r| {
                let mut row = ready.to_vec();
                row[0] = from + speed * r as f64 * 0.1;
                row.push(0.08);
                row
            })
            .collect()
    }

    fn seconds(d: &Duration) -> f64 {
        f64::from(d.sec) + f64::from(d.nanosec) * 1e-9
    }

    #[test]
    fn only_future_points_go_out_with_increasing_times_velocities_and_a_zero_end() {
        let (cfg, _, _) = setup();
        let ready = tdp_geometry::fr3::READY_POSE_RAD;
        let rows = moving(0.5, 0.0);
        // Ready 40 ms after the observation: all 8 executed rows are in the future.
        let c = chunk(
            &cfg,
            &rows,
            1_000 * DT,
            1_000 * DT + 40_000_000,
            &ready,
            None,
        )
        .unwrap();
        let t = &c.trajectory;
        assert_eq!(t.points.len(), 8);
        assert_eq!(t.joint_names.len(), 7);
        assert_eq!(t.header.stamp.sec, 100);
        let times: Vec<f64> = t
            .points
            .iter()
            .map(|p| seconds(&p.time_from_start))
            .collect();
        assert!(
            (times[0] - 0.1).abs() < 1e-9 && (times[7] - 0.8).abs() < 1e-9,
            "{times:?}"
        );
        assert!(times.windows(2).all(|w| w[1] > w[0]));
        assert!((t.points[0].positions[0] - 0.1 * 0.5 * 1.0).abs() < 1e-12);
        assert!((t.points[3].velocities[0] - 0.5).abs() < 1e-9);
        assert_eq!(t.points[7].velocities, vec![0.0; 7]);
        // 150 ms late: the first row (due at +100 ms) is dropped, times stay absolute.
        let c = chunk(
            &cfg,
            &rows,
            1_000 * DT,
            1_000 * DT + 150_000_000,
            &ready,
            None,
        )
        .unwrap();
        assert_eq!(c.trajectory.points.len(), 7);
        assert!((seconds(&c.trajectory.points[0].time_from_start) - 0.2).abs() < 1e-9);
        // Nothing left in the future.
        let err = chunk(&cfg, &rows, 0, 2 * 8 * DT, &ready, None).unwrap_err();
        assert_eq!(err.kind(), "late");
    }

    #[test]
    fn targets_are_clamped_to_the_limits_but_jumps_are_refused() {
        let (cfg, _, _) = setup();
        let ready = tdp_geometry::fr3::READY_POSE_RAD;
        // Joint 1 at 2.3 rad moving outward slowly: clamped at 2.3476.
        let mut start = ready;
        start[0] = 2.33;
        let c = chunk(&cfg, &moving(0.1, 2.33), 0, 40_000_000, &start, None).unwrap();
        assert!(c.clamped > 0);
        assert!(c.trajectory.points.iter().all(|p| p.positions[0] <= 2.3476));
        // 3 rad/s on joint 1 (limit 2): refused, not clamped.
        let err = chunk(&cfg, &moving(3.0, 0.0), 0, 40_000_000, &ready, None).unwrap_err();
        assert!(matches!(err, Refusal::TooFast { joint: 1, .. }), "{err}");
        // A chunk that starts 0.5 rad away from where the arm is.
        let err = chunk(&cfg, &moving(0.1, 0.5), 0, 40_000_000, &ready, None).unwrap_err();
        assert!(
            matches!(
                err,
                Refusal::TooFast {
                    from: "from the measured state",
                    ..
                }
            ),
            "{err}"
        );
        let mut bad = moving(0.1, 0.0);
        bad[5][3] = f64::NAN;
        let err = chunk(&cfg, &bad, 0, 40_000_000, &ready, None).unwrap_err();
        assert_eq!(err, Refusal::NonFinite { row: 5, column: 3 });
    }

    #[test]
    fn the_hand_over_cross_fades_and_reports_the_seam() {
        let (cfg, _, _) = setup();
        let ready = tdp_geometry::fr3::READY_POSE_RAD;
        let first = chunk(&cfg, &moving(0.5, 0.0), 0, 40_000_000, &ready, None).unwrap();
        // The next observation 0.7 s later; this chunk is 0.02 rad off the first one.
        let obs = 7 * DT;
        let (at_obs, _) = first.sent.sample(obs);
        assert!(
            (at_obs[0] - 0.35).abs() < 1e-9,
            "the spline passes through the points"
        );
        let mut measured = ready;
        measured[0] = first.sent.sample(obs + 40_000_000).0[0];
        let second = chunk(
            &cfg,
            &moving(0.5, 0.37),
            obs,
            obs + 40_000_000,
            &measured,
            Some(&first.sent),
        )
        .unwrap();
        let seam = second.seam.unwrap();
        // The overlapping point (due at 0.8 s, the first chunk's last) is averaged.
        assert!((seam.raw_position_rad - 0.02).abs() < 1e-9, "{seam:?}");
        assert!((seam.position_rad - 0.01).abs() < 1e-9, "{seam:?}");
        assert!(seam.velocity_rad_s < seam.raw_velocity_rad_s);
        let no_blend = CommandConfig {
            blend_overlap: false,
            ..cfg
        };
        let raw = chunk(
            &no_blend,
            &moving(0.5, 0.37),
            obs,
            obs + 40_000_000,
            &measured,
            Some(&first.sent),
        )
        .unwrap();
        assert_eq!(
            raw.seam.unwrap().position_rad,
            raw.seam.unwrap().raw_position_rad
        );
    }
}
