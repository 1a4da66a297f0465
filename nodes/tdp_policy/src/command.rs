//! A predicted chunk → the JointTrajectory the controller gets, with the safety rules
//! applied (DESIGN "Timing on the robot" and "Safety, always on").
//!
//! Row `r` of a chunk is the joint state the policy wants `r + 2 - n_obs` control steps
//! after the observation (the dataset's action is the next step's state), so the first
//! executed row is due one step after the observation. Rows already due when the chunk
//! is ready are dropped; the rest go out with `time_from_start` from the observation
//! stamp, positions and velocities (cubic interpolation in the JTC).

use tdp_geometry::fr3::JOINTS;
use tdp_msgs::builtin_interfaces::msg::{Duration, Time};
use tdp_msgs::std_msgs::msg::Header;
use tdp_msgs::trajectory_msgs::msg::{JointTrajectory, JointTrajectoryPoint};

use crate::config::{CommandConfig, EndVelocity, Limits};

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
    #[error("too fast: joint {joint} would reach {peak:.2} {unit} (limit {limit:.2}) on the way to point {point}, even {stretch:.2}x slower", unit = if *quantity == "velocity" { "rad/s" } else { "rad/s^2" })]
    TooFast {
        point: usize,
        joint: usize,
        /// "velocity" or "acceleration" (of the executed spline).
        quantity: &'static str,
        peak: f64,
        limit: f64,
        stretch: f64,
    },
    #[error("jump: joint {joint} would move {step_rad:.3} rad to point {point} (limit {limit_rad:.3} rad per point)")]
    TooFar {
        point: usize,
        joint: usize,
        step_rad: f64,
        limit_rad: f64,
    },
    #[error("out of range: row {row} puts joint {joint} at {q_rad:.4} rad, {outside_rad:.3} rad past its limit (at most {limit_rad:.3} rad is clamped)")]
    OutOfRange {
        row: usize,
        joint: usize,
        q_rad: f64,
        outside_rad: f64,
        limit_rad: f64,
    },
    #[error("overshoot: the spline to point {point} takes joint {joint} to {q_rad:.4} rad, past its limit {limit_rad:.4}")]
    Overshoot {
        point: usize,
        joint: usize,
        q_rad: f64,
        limit_rad: f64,
    },
    #[error(
        "no controller: nothing subscribes to {topic} (fr3_arm_controller inactive or crashed?)"
    )]
    NoController { topic: String },
    #[error("the clock jumped back {back_ms:.0} ms (sim time reset? bag replay looped?): schedule and history cleared")]
    ClockJumped { back_ms: f64 },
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
            Self::TooFar { .. } => "too_far",
            Self::OutOfRange { .. } => "out_of_range",
            Self::Overshoot { .. } => "overshoot",
            Self::NoController { .. } => "no_controller",
            Self::ClockJumped { .. } => "clock_jumped",
        }
    }
}

/// The points sent to the controller, kept to evaluate the running trajectory when the
/// next chunk takes over.
#[derive(Debug, Clone, PartialEq)]
pub struct Sent {
    /// Where the controller's spline starts (None for a trajectory seen from outside).
    pub start: Option<StartState>,
    pub due_ns: Vec<i64>,
    pub positions: Vec<[f64; JOINTS]>,
    pub velocities: Vec<[f64; JOINTS]>,
}

impl Sent {
    /// Position and velocity the trajectory asks for at `t_ns`: cubic Hermite between
    /// points (what the JTC's spline does), the last point held after the end.
    pub fn sample(&self, t_ns: i64) -> ([f64; JOINTS], [f64; JOINTS]) {
        let n = self.due_ns.len();
        if let Some(s) = self
            .start
            .filter(|s| t_ns < self.due_ns[0] && s.at_ns < self.due_ns[0])
        {
            if t_ns <= s.at_ns {
                return (s.q_rad, s.dq_rad_s);
            }
            let h = (self.due_ns[0] - s.at_ns) as f64 * 1e-9;
            let seconds = (t_ns - s.at_ns) as f64 * 1e-9;
            return hermite(
                (&s.q_rad, &s.dq_rad_s),
                (&self.positions[0], &self.velocities[0]),
                h,
                seconds / h,
            );
        }
        if t_ns <= self.due_ns[0] {
            return (self.positions[0], self.velocities[0]);
        }
        if t_ns >= self.due_ns[n - 1] {
            return (self.positions[n - 1], [0.0; JOINTS]);
        }
        let i = self.due_ns.partition_point(|d| *d <= t_ns) - 1;
        let h = (self.due_ns[i + 1] - self.due_ns[i]) as f64 * 1e-9;
        let s = (t_ns - self.due_ns[i]) as f64 * 1e-9 / h;
        hermite(
            (&self.positions[i], &self.velocities[i]),
            (&self.positions[i + 1], &self.velocities[i + 1]),
            h,
            s,
        )
    }
}

/// Position and velocity at fraction `s` of a cubic Hermite segment of `h` seconds
/// (what the JTC's spline does between two points with velocities).
fn hermite(
    (p0, v0): (&[f64; JOINTS], &[f64; JOINTS]),
    (p1, v1): (&[f64; JOINTS], &[f64; JOINTS]),
    h: f64,
    s: f64,
) -> ([f64; JOINTS], [f64; JOINTS]) {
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
    let mut p = [0.0; JOINTS];
    let mut v = [0.0; JOINTS];
    for j in 0..JOINTS {
        p[j] = h00 * p0[j] + h10 * h * v0[j] + h01 * p1[j] + h11 * h * v1[j];
        v[j] = (d00 * p0[j] + d10 * h * v0[j] + d01 * p1[j] + d11 * h * v1[j]) / h;
    }
    (p, v)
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
        let stamp = t.header.stamp.to_ns();
        let mut sent = Sent {
            start: None,
            due_ns: Vec::new(),
            positions: Vec::new(),
            velocities: Vec::new(),
        };
        for p in &t.points {
            sent.due_ns.push(stamp + p.time_from_start.to_ns());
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
    /// How much longer than predicted the chunk takes (1 = as predicted) to keep the
    /// executed spline inside the velocity and acceleration limits.
    pub stretch: f64,
}

impl Command {
    /// When chunk row `r` is due as sent: a sent row's time; a later row one predicted
    /// interval (stretched like the chunk) after the last point; an earlier one, as
    /// predicted (it was past anyway).
    pub fn due_ns(&self, timing: &ChunkTiming, r: usize) -> i64 {
        match self.rows.iter().position(|&k| k == r) {
            Some(i) => self.sent.due_ns[i],
            None if r > *self.rows.last().expect("a command has points") => {
                let last = *self.rows.last().expect("non-empty");
                let after = (timing.due_ns(r) - timing.due_ns(last)) as f64 * self.stretch;
                self.sent.due_ns[self.rows.len() - 1] + after.round() as i64
            }
            None => timing.due_ns(r),
        }
    }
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

/// Where the controller's spline to a new chunk's first point starts: what it executes
/// when the chunk arrives (the robot's JTC: the running trajectory's desired state).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StartState {
    pub at_ns: i64,
    pub q_rad: [f64; JOINTS],
    pub dq_rad_s: [f64; JOINTS],
}

/// One cubic Hermite segment of the executed spline, for one joint.
#[derive(Debug, Clone, Copy)]
struct Segment {
    q0: f64,
    v0: f64,
    q1: f64,
    v1: f64,
    h_s: f64,
}

impl Segment {
    /// q(t) = q0 + v0 t + c2 t^2 + c3 t^3 on [0, h].
    fn coefficients(&self) -> (f64, f64) {
        let (d, h) = (self.q1 - self.q0, self.h_s);
        let c2 = (3.0 * d / h - 2.0 * self.v0 - self.v1) / h;
        let c3 = (-2.0 * d / h + self.v0 + self.v1) / (h * h);
        (c2, c3)
    }

    /// Times in (0, h) where the velocity peaks or the position turns.
    fn peak_velocity(&self) -> f64 {
        let (c2, c3) = self.coefficients();
        let mut peak = self.v0.abs().max(self.v1.abs());
        if c3 != 0.0 {
            let t = -c2 / (3.0 * c3);
            if t > 0.0 && t < self.h_s {
                peak = peak.max((self.v0 + 2.0 * c2 * t + 3.0 * c3 * t * t).abs());
            }
        }
        peak
    }

    /// The acceleration is linear in t: its peak is at an end.
    fn peak_acceleration(&self) -> f64 {
        let (c2, c3) = self.coefficients();
        (2.0 * c2).abs().max((2.0 * c2 + 6.0 * c3 * self.h_s).abs())
    }

    /// The position's range over the segment (the ends and where the velocity is zero).
    fn position_range(&self) -> (f64, f64) {
        let (c2, c3) = self.coefficients();
        let q = |t: f64| self.q0 + self.v0 * t + c2 * t * t + c3 * t * t * t;
        let (mut lo, mut hi) = (self.q0.min(self.q1), self.q0.max(self.q1));
        // v(t) = v0 + 2 c2 t + 3 c3 t^2 = 0.
        let (a, b, c) = (3.0 * c3, 2.0 * c2, self.v0);
        let roots: Vec<f64> = if a.abs() < 1e-12 {
            if b.abs() < 1e-12 {
                vec![]
            } else {
                vec![-c / b]
            }
        } else {
            let disc = b * b - 4.0 * a * c;
            if disc < 0.0 {
                vec![]
            } else {
                let r = disc.sqrt();
                vec![(-b + r) / (2.0 * a), (-b - r) / (2.0 * a)]
            }
        };
        for t in roots.into_iter().filter(|t| *t > 0.0 && *t < self.h_s) {
            lo = lo.min(q(t));
            hi = hi.max(q(t));
        }
        (lo, hi)
    }
}

/// The first limit the executed spline breaks: (point index the segment ends at, joint
/// index, what, peak, limit).
type Violation = (usize, usize, &'static str, f64, f64);

/// Checks the spline the controller builds from `start` through the points (cubic with
/// the velocities sent) against the velocity, acceleration and position limits.
fn check_spline(
    start: &StartState,
    due_ns: &[i64],
    positions: &[[f64; JOINTS]],
    velocities: &[[f64; JOINTS]],
    limits: &Limits,
) -> Result<(), Violation> {
    let mut from = (start.at_ns, start.q_rad, start.dq_rad_s);
    for i in 0..due_ns.len() {
        let h_s = (due_ns[i] - from.0) as f64 * 1e-9;
        for j in 0..JOINTS {
            let seg = Segment {
                q0: from.1[j],
                v0: from.2[j],
                q1: positions[i][j],
                v1: velocities[i][j],
                h_s,
            };
            let v = seg.peak_velocity();
            if v > limits.dq_max_rad_s[j] {
                return Err((i, j, "velocity", v, limits.dq_max_rad_s[j]));
            }
            let a = seg.peak_acceleration();
            if a > limits.ddq_max_rad_s2[j] {
                return Err((i, j, "acceleration", a, limits.ddq_max_rad_s2[j]));
            }
            let (lo, hi) = seg.position_range();
            // The start may be a hair outside (the arm is where it is).
            let (q_lo, q_hi) = (
                limits.q_min_rad[j].min(from.1[j]) - 1e-9,
                limits.q_max_rad[j].max(from.1[j]) + 1e-9,
            );
            if lo < q_lo {
                return Err((i, j, "position", lo, limits.q_min_rad[j]));
            }
            if hi > q_hi {
                return Err((i, j, "position", hi, limits.q_max_rad[j]));
            }
        }
        from = (due_ns[i], positions[i], velocities[i]);
    }
    Ok(())
}

/// Builds the trajectory for `rows` (joints + gripper per row, robot units), or says why
/// not. `start` is what the controller executes at `now_ns`; `previous` the running chunk.
///
/// The rules, in order: finite rows; points due after `now + min_lead`; targets at most
/// `max_clamp_rad` outside the joint limits (then clamped, with no velocity pointing
/// further out); the cross-fade with the running chunk; no step larger than
/// `max_step_rad`; then the spline the controller builds, from `start` through every
/// point, within the velocity, acceleration and position limits, stretched in time (by
/// at most `max_time_stretch`) until it is.
#[allow(clippy::too_many_arguments)]
pub fn build(
    rows: &[Vec<f64>],
    timing: &ChunkTiming,
    now_ns: i64,
    start: &StartState,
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
    // A small excursion is clamped; a larger one means the prediction is wrong.
    for &r in &kept {
        for (j, &q) in rows[r][..JOINTS].iter().enumerate() {
            let outside = (limits.q_min_rad[j] - q).max(q - limits.q_max_rad[j]);
            if outside > limits.max_clamp_rad {
                return Err(Refusal::OutOfRange {
                    row: r,
                    joint: j + 1,
                    q_rad: q,
                    outside_rad: outside,
                    limit_rad: limits.max_clamp_rad,
                });
            }
        }
    }
    let clamp = |r: usize, j: usize| rows[r][j].clamp(limits.q_min_rad[j], limits.q_max_rad[j]);
    let mut clamped = 0;
    let last_executed = executed.end - 1;
    let mut positions = Vec::with_capacity(kept.len());
    let mut velocities = Vec::with_capacity(kept.len());
    for &r in &kept {
        let q: [f64; JOINTS] = std::array::from_fn(|j| clamp(r, j));
        clamped += (0..JOINTS).filter(|&j| q[j] != rows[r][j]).count();
        let mut v = [0.0; JOINTS];
        let zero_end = r == last_executed && cfg.end_velocity == EndVelocity::Zero;
        if !zero_end {
            // Central differences over the chunk's own rows (one-sided at its ends).
            let (a, b) = (r.saturating_sub(1), (r + 1).min(rows.len() - 1));
            for j in 0..JOINTS {
                v[j] = ((clamp(b, j) - clamp(a, j)) / ((b - a) as f64 * dt))
                    .clamp(-limits.dq_max_rad_s[j], limits.dq_max_rad_s[j]);
                // At a limit, no velocity further out (the spline would overshoot it).
                let at_max = q[j] >= limits.q_max_rad[j] && v[j] > 0.0;
                let at_min = q[j] <= limits.q_min_rad[j] && v[j] < 0.0;
                if at_max || at_min {
                    v[j] = 0.0;
                }
            }
        }
        positions.push(q);
        velocities.push(v);
    }
    let planned_ns: Vec<i64> = kept.iter().map(|&r| timing.due_ns(r)).collect();

    // The hand-over: cross-fade the points the running trajectory also covers. Both are
    // inside the limits, so their blend is too; the spline check below sees the result.
    let mut seam = None;
    if let Some(prev) = previous.filter(|p| p.due_ns.last().is_some_and(|&end| end >= now_ns)) {
        let (raw_p, raw_v) = prev.gap_at(planned_ns[0], &positions[0], &velocities[0]);
        if cfg.blend_overlap {
            let end = *prev.due_ns.last().expect("checked non-empty");
            let overlap = planned_ns.iter().filter(|&&d| d <= end).count();
            for i in 0..overlap {
                let (op, ov) = prev.sample(planned_ns[i]);
                let w = (i + 1) as f64 / (overlap + 1) as f64;
                for j in 0..JOINTS {
                    positions[i][j] = w * positions[i][j] + (1.0 - w) * op[j];
                    velocities[i][j] = w * velocities[i][j] + (1.0 - w) * ov[j];
                }
            }
        }
        // The blend mixes in the running chunk's velocity; a zero end must stay zero.
        if cfg.end_velocity == EndVelocity::Zero && kept.last() == Some(&last_executed) {
            *velocities.last_mut().expect("kept is non-empty") = [0.0; JOINTS];
        }
        let (p, v) = prev.gap_at(planned_ns[0], &positions[0], &velocities[0]);
        seam = Some(Seam {
            raw_position_rad: raw_p,
            raw_velocity_rad_s: raw_v,
            position_rad: p,
            velocity_rad_s: v,
        });
    }

    // A jump no timing makes sensible: the network is off, not just fast.
    let mut from = start.q_rad;
    for (i, p) in positions.iter().enumerate() {
        for j in 0..JOINTS {
            let step = (p[j] - from[j]).abs();
            if step > limits.max_step_rad {
                return Err(Refusal::TooFar {
                    point: i,
                    joint: j + 1,
                    step_rad: step,
                    limit_rad: limits.max_step_rad,
                });
            }
        }
        from = *p;
    }

    // The executed spline within the limits: slow the chunk down until it is, or
    // refuse. The retimings tried, least added time first: every step slower (times
    // and velocities scaled), more time to reach the first point (from a standstill)
    // and to stop at the last one (its velocity is zero).
    let span_ns = (planned_ns[planned_ns.len() - 1] - now_ns) as f64;
    let mut retimings: Vec<(f64, Retiming, Vec<i64>)> = Vec::new();
    let mut k = 1.0f64;
    while k <= cfg.max_time_stretch + 1e-9 {
        for first_extra in [0.0, 0.5, 1.0, 1.5, 2.0] {
            for last_factor in [1.0, 1.5, 2.0, 3.0] {
                let r = Retiming {
                    slower: k,
                    first_extra_ns: (first_extra * timing.dt_ns as f64) as i64,
                    last_factor,
                };
                let due = r.apply(now_ns, &planned_ns);
                let stretch = (due[due.len() - 1] - now_ns) as f64 / span_ns;
                if stretch <= cfg.max_time_stretch + 1e-9 {
                    retimings.push((stretch, r, due));
                }
            }
        }
        k *= STRETCH_STEP;
    }
    retimings.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut worst = None;
    let mut chosen = None;
    for (stretch, r, due) in retimings {
        let v: Vec<[f64; JOINTS]> = velocities.iter().map(|v| v.map(|x| x / r.slower)).collect();
        match check_spline(start, &due, &positions, &v, limits) {
            Ok(()) => {
                chosen = Some((due, v, stretch));
                break;
            }
            Err(violation) => worst = Some((violation, stretch)),
        }
    }
    let Some((due_ns, scaled, stretch)) = chosen else {
        let ((point, joint, quantity, peak, limit), stretch) =
            worst.expect("the unstretched timing is always tried");
        return Err(if quantity == "position" {
            Refusal::Overshoot {
                point,
                joint: joint + 1,
                q_rad: peak,
                limit_rad: limit,
            }
        } else {
            Refusal::TooFast {
                point,
                joint: joint + 1,
                quantity,
                peak,
                limit,
                stretch,
            }
        });
    };

    let points = positions
        .iter()
        .zip(&scaled)
        .zip(&due_ns)
        .map(|((p, v), due)| JointTrajectoryPoint {
            positions: p.to_vec(),
            velocities: v.to_vec(),
            time_from_start: Duration::from_ns(due - timing.obs_stamp_ns),
            ..Default::default()
        })
        .collect();
    Ok(Command {
        trajectory: JointTrajectory {
            header: Header {
                stamp: Time::from_ns(timing.obs_stamp_ns),
                frame_id: String::new(),
            },
            joint_names: joint_names.to_vec(),
            points,
        },
        sent: Sent {
            start: Some(*start),
            due_ns,
            positions,
            velocities: scaled,
        },
        clamped,
        seam,
        rows: kept,
        stretch,
    })
}

/// How much each retiming try slows the chunk down.
const STRETCH_STEP: f64 = 1.05;

/// A slower timing of a chunk's points, from `now`.
#[derive(Debug, Clone, Copy)]
struct Retiming {
    /// Every interval (and the time to the first point) this many times longer.
    slower: f64,
    /// Extra time to reach the first point [ns].
    first_extra_ns: i64,
    /// The last interval (where the arm stops) this many times longer still.
    last_factor: f64,
}

impl Retiming {
    fn apply(&self, now_ns: i64, planned_ns: &[i64]) -> Vec<i64> {
        let n = planned_ns.len();
        let mut due = Vec::with_capacity(n);
        let mut previous = (now_ns, now_ns);
        for (i, &p) in planned_ns.iter().enumerate() {
            let mut interval = (p - previous.0) as f64 * self.slower;
            if i == 0 {
                interval += self.first_extra_ns as f64;
            }
            if i == n - 1 && n > 1 {
                interval *= self.last_factor;
            }
            let d = previous.1 + interval.round() as i64;
            due.push(d);
            previous = (p, d);
        }
        due
    }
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

    /// The controller at rest at `q` at `now`.
    fn at_rest(now: i64, q: [f64; JOINTS]) -> StartState {
        StartState {
            at_ns: now,
            q_rad: q,
            dq_rad_s: [0.0; JOINTS],
        }
    }

    /// `build` for an observation at `obs` ns, ready at `start.at_ns`, shipped limits.
    fn chunk(
        cfg: &CommandConfig,
        rows: &[Vec<f64>],
        obs: i64,
        start: &StartState,
        previous: Option<&Sent>,
    ) -> Result<Command, Refusal> {
        let (_, limits, names) = setup();
        build(
            rows,
            &timing(obs),
            start.at_ns,
            start,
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

    /// A chunk moving joint 1 at `speed` rad/s from `from` (row 0 = observation).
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

    /// Joint 1 of the ready pose at `q1`, moving at `dq1`, at `now`.
    fn moving_start(now: i64, q1: f64, dq1: f64) -> StartState {
        let mut q = tdp_geometry::fr3::READY_POSE_RAD;
        q[0] = q1;
        let mut dq = [0.0; JOINTS];
        dq[0] = dq1;
        StartState {
            at_ns: now,
            q_rad: q,
            dq_rad_s: dq,
        }
    }

    fn seconds(d: &Duration) -> f64 {
        d.to_secs_f64()
    }

    /// The executed spline sampled every millisecond from the start: the largest
    /// |velocity| and |acceleration| (finite differences of the samples) per joint.
    fn sampled_peaks(sent: &Sent) -> ([f64; JOINTS], [f64; JOINTS]) {
        let from = sent.start.expect("built chunks know their start").at_ns;
        let end = *sent.due_ns.last().unwrap();
        let (mut v_max, mut a_max) = ([0.0f64; JOINTS], [0.0f64; JOINTS]);
        let mut previous: Option<[f64; JOINTS]> = None;
        let mut t = from;
        while t <= end {
            let (_, v) = sent.sample(t);
            for j in 0..JOINTS {
                v_max[j] = v_max[j].max(v[j].abs());
                if let Some(p) = previous {
                    a_max[j] = a_max[j].max(((v[j] - p[j]) / 1e-3).abs());
                }
            }
            previous = Some(v);
            t += 1_000_000;
        }
        (v_max, a_max)
    }

    #[test]
    fn only_future_points_go_out_with_increasing_times_velocities_and_a_zero_end() {
        let (cfg, _, _) = setup();
        let rows = moving(0.5, 0.0);
        // Ready 40 ms after the observation, the controller already moving with the
        // chunk: all 8 executed rows go out as predicted, except that stopping from
        // 0.5 rad/s at the last one takes longer than one step at 5 rad/s^2.
        let now = 1_000 * DT + 40_000_000;
        let c = chunk(&cfg, &rows, 1_000 * DT, &moving_start(now, 0.02, 0.5), None).unwrap();
        assert!(c.stretch > 1.0 && c.stretch < 1.5, "{}", c.stretch);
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
            (times[0] - 0.1).abs() < 1e-9 && (times[6] - 0.7).abs() < 1e-9,
            "{times:?}"
        );
        assert!(times[7] > 0.8 + 1e-3, "{times:?}");
        assert!(times.windows(2).all(|w| w[1] > w[0]));
        assert!((t.points[0].positions[0] - 0.1 * 0.5 * 1.0).abs() < 1e-12);
        assert!((t.points[3].velocities[0] - 0.5).abs() < 1e-9);
        assert_eq!(t.points[7].velocities, vec![0.0; 7]);
        // 140 ms late: the first row (due at +100 ms) is dropped, times stay absolute.
        let now = 1_000 * DT + 140_000_000;
        let c = chunk(&cfg, &rows, 1_000 * DT, &moving_start(now, 0.07, 0.5), None).unwrap();
        assert_eq!(c.trajectory.points.len(), 7);
        assert!((seconds(&c.trajectory.points[0].time_from_start) - 0.2).abs() < 1e-9);
        // A point due within min_lead_ms is not sent either (60 ms before it is due the
        // controller could still reach it; 20 ms before, only with a jerk).
        let now = 1_000 * DT + 80_000_000;
        let c = chunk(&cfg, &rows, 1_000 * DT, &moving_start(now, 0.04, 0.5), None).unwrap();
        assert_eq!(c.rows[0], 2);
        // Nothing left in the future.
        let ready = tdp_geometry::fr3::READY_POSE_RAD;
        let err = chunk(&cfg, &rows, 0, &at_rest(2 * 8 * DT, ready), None).unwrap_err();
        assert_eq!(err.kind(), "late");
    }

    #[test]
    fn a_chunk_too_brisk_for_the_executed_spline_is_slowed_down_until_it_fits() {
        let (cfg, limits, _) = setup();
        let ready = tdp_geometry::fr3::READY_POSE_RAD;
        // From rest straight into 0.8 rad/s on joint 2 (limit 1 rad/s, 5 rad/s^2): the
        // straight lines between points are within the velocity limit, the spline the
        // controller builds (starting from rest 60 ms before the first point) is not.
        let rows: Vec<Vec<f64>> = (0..12)
            .map(|r| {
                let mut row = ready.to_vec();
                row[1] += 0.08 * r as f64;
                row.push(0.08);
                row
            })
            .collect();
        let now = 40_000_000;
        let c = chunk(&cfg, &rows, 0, &at_rest(now, ready), None).unwrap();
        assert!(c.stretch > 1.0 && c.stretch <= 3.0, "stretch {}", c.stretch);
        // Times are stretched from now; the last point still comes last and is at rest.
        let last = c.sent.due_ns.last().unwrap();
        assert_eq!(*last, c.due_ns(&timing(0), 8));
        assert!(*last > 800_000_000);
        // Sampled at 1 kHz, the executed spline keeps every limit.
        let (v, a) = sampled_peaks(&c.sent);
        for j in 0..JOINTS {
            assert!(v[j] <= limits.dq_max_rad_s[j] + 1e-6, "joint {j}: {v:?}");
            assert!(a[j] <= limits.ddq_max_rad_s2[j] * 1.01, "joint {j}: {a:?}");
        }
        // The same points unstretched break them: the check is not vacuous.
        let unstretched = Sent {
            due_ns: (1..=8).map(|r| r * DT).collect(),
            velocities: c
                .sent
                .velocities
                .iter()
                .map(|v| v.map(|x| x * c.stretch))
                .collect(),
            ..c.sent.clone()
        };
        let (v, a) = sampled_peaks(&unstretched);
        assert!(v[1] > limits.dq_max_rad_s[1] || a[1] > limits.ddq_max_rad_s2[1]);
        // A controller moving fast the other way cannot turn round in time, however
        // slowly the chunk runs: refused.
        let start = {
            let mut s = at_rest(now, ready);
            s.dq_rad_s[1] = -1.0;
            s
        };
        let err = chunk(&cfg, &rows, 0, &start, None).unwrap_err();
        assert!(
            matches!(
                err,
                Refusal::TooFast {
                    joint: 2,
                    quantity: "acceleration",
                    ..
                }
            ),
            "{err}"
        );
    }

    #[test]
    fn small_excursions_are_clamped_without_outward_velocity_and_the_rest_refused() {
        let (cfg, limits, _) = setup();
        let ready = tdp_geometry::fr3::READY_POSE_RAD;
        // Joint 1 at 2.33 rad moving outward slowly: clamped at 2.3476, and the spline
        // does not overshoot it (no velocity outward at the clamped points).
        let now = 40_000_000;
        let c = chunk(
            &cfg,
            &moving(0.05, 2.33),
            0,
            &moving_start(now, 2.332, 0.05),
            None,
        )
        .unwrap();
        assert!(c.clamped > 0);
        assert!(c.trajectory.points.iter().all(|p| p.positions[0] <= 2.3476));
        let mut t = c.sent.start.unwrap().at_ns;
        while t <= *c.sent.due_ns.last().unwrap() {
            assert!(c.sent.sample(t).0[0] <= limits.q_max_rad[0] + 1e-9);
            t += 1_000_000;
        }
        // 0.1 rad past the limit is no rounding: refused.
        let err = chunk(
            &cfg,
            &moving(0.1, 2.37),
            0,
            &moving_start(now, 2.374, 0.1),
            None,
        )
        .unwrap_err();
        assert!(matches!(err, Refusal::OutOfRange { joint: 1, .. }), "{err}");
        // A chunk that starts 0.5 rad away from where the controller is.
        let err = chunk(&cfg, &moving(0.1, 0.5), 0, &at_rest(now, ready), None).unwrap_err();
        assert!(
            matches!(
                err,
                Refusal::TooFar {
                    point: 0,
                    joint: 1,
                    ..
                }
            ),
            "{err}"
        );
        // 2.8 rad/s on joint 1: 0.28 rad per point.
        let err = chunk(&cfg, &moving(2.8, 0.0), 0, &at_rest(now, ready), None).unwrap_err();
        assert!(matches!(err, Refusal::TooFar { joint: 1, .. }), "{err}");
        let mut bad = moving(0.1, 0.0);
        bad[5][3] = f64::NAN;
        let err = chunk(&cfg, &bad, 0, &at_rest(now, ready), None).unwrap_err();
        assert_eq!(err, Refusal::NonFinite { row: 5, column: 3 });
    }

    #[test]
    fn the_spline_peaks_match_the_sampled_spline() {
        // Random segments: the closed-form peaks against 10 000 samples of the same cubic.
        let mut rng = 0x2545_f491_4f6c_dd1du64;
        let mut next = || {
            rng ^= rng << 13;
            rng ^= rng >> 7;
            rng ^= rng << 17;
            (rng % 20_001) as f64 / 10_000.0 - 1.0
        };
        for _ in 0..200 {
            let seg = Segment {
                q0: next(),
                v0: next() * 2.0,
                q1: next(),
                v1: next() * 2.0,
                h_s: 0.05 + next().abs() * 0.2,
            };
            let (c2, c3) = seg.coefficients();
            let (mut v, mut a, mut lo, mut hi) = (0.0f64, 0.0f64, f64::MAX, f64::MIN);
            for k in 0..=10_000 {
                let t = seg.h_s * k as f64 / 10_000.0;
                let q = seg.q0 + seg.v0 * t + c2 * t * t + c3 * t * t * t;
                v = v.max((seg.v0 + 2.0 * c2 * t + 3.0 * c3 * t * t).abs());
                a = a.max((2.0 * c2 + 6.0 * c3 * t).abs());
                lo = lo.min(q);
                hi = hi.max(q);
            }
            assert!((seg.peak_velocity() - v).abs() < 1e-6, "{seg:?}");
            assert!((seg.peak_acceleration() - a).abs() < 1e-6, "{seg:?}");
            let (l, h) = seg.position_range();
            assert!((l - lo).abs() < 1e-6 && (h - hi).abs() < 1e-6, "{seg:?}");
            // The ends are where the segment says.
            let end = seg.q0 + seg.v0 * seg.h_s + c2 * seg.h_s.powi(2) + c3 * seg.h_s.powi(3);
            assert!((end - seg.q1).abs() < 1e-9);
        }
    }

    #[test]
    fn the_hand_over_cross_fades_and_reports_the_seam() {
        // Chunks that end moving (no stop to retime), so that the numbers are simple.
        let cfg = CommandConfig {
            end_velocity: EndVelocity::Continue,
            ..setup().0
        };
        let now = 40_000_000;
        let first = chunk(
            &cfg,
            &moving(0.5, 0.0),
            0,
            &moving_start(now, 0.02, 0.5),
            None,
        )
        .unwrap();
        // The next observation 0.7 s later; this chunk is 0.02 rad off the first one.
        let obs = 7 * DT;
        let (at_obs, _) = first.sent.sample(obs);
        assert!(
            (at_obs[0] - 0.35).abs() < 1e-9,
            "the spline passes through the points"
        );
        let now = obs + 40_000_000;
        let (q, dq) = first.sent.sample(now);
        let start = StartState {
            at_ns: now,
            q_rad: q,
            dq_rad_s: dq,
        };
        let second = chunk(&cfg, &moving(0.5, 0.37), obs, &start, Some(&first.sent)).unwrap();
        let seam = second.seam.unwrap();
        // The overlapping point (due at 0.8 s, the first chunk's last) is averaged.
        assert!((seam.raw_position_rad - 0.02).abs() < 1e-9, "{seam:?}");
        assert!((seam.position_rad - 0.01).abs() < 1e-9, "{seam:?}");
        assert!(seam.velocity_rad_s < seam.raw_velocity_rad_s);
        // Before its first point the new chunk's spline starts where the old one was.
        let (q0, _) = second.sent.sample(now);
        assert!((q0[0] - q[0]).abs() < 1e-12);
        let no_blend = CommandConfig {
            blend_overlap: false,
            ..cfg
        };
        let raw = chunk(
            &no_blend,
            &moving(0.5, 0.37),
            obs,
            &start,
            Some(&first.sent),
        )
        .unwrap();
        assert_eq!(
            raw.seam.unwrap().position_rad,
            raw.seam.unwrap().raw_position_rad
        );
    }

    #[test]
    fn a_zero_end_stays_zero_when_the_last_point_is_cross_faded() {
        // The second chunk (same observation, 30 ms later) lies wholly inside the first,
        // which is still braking at its last point: the blend must not revive that speed.
        let (cfg, _, _) = setup();
        assert_eq!(cfg.end_velocity, EndVelocity::Zero);
        let rows = moving(0.5, 0.0);
        let now = 40_000_000;
        let first = chunk(&cfg, &rows, 0, &moving_start(now, 0.02, 0.5), None).unwrap();
        let now = now + 30_000_000;
        let (q, dq) = first.sent.sample(now);
        let start = StartState {
            at_ns: now,
            q_rad: q,
            dq_rad_s: dq,
        };
        let second = chunk(&cfg, &rows, 0, &start, Some(&first.sent)).unwrap();
        let last = second.trajectory.points.last().unwrap();
        assert_eq!(last.velocities, vec![0.0; 7]);
        let (_, v_end) = second.sent.sample(*second.sent.due_ns.last().unwrap());
        assert!(v_end.iter().all(|v| v.abs() < 1e-12), "{v_end:?}");
    }
}
