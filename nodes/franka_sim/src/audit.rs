//! What the arm's controller actually commanded, checked at every physics step: the
//! desired joint positions the twin's [`crate::controller`] hands the servos, with
//! velocity and acceleration taken as finite differences of those samples. It knows
//! nothing of how tdp_policy builds or checks its chunks, so it sees what a gate that
//! checks the wrong thing lets through (an overshooting spline, a jump at a hand-over).

use serde::{Deserialize, Serialize};

use crate::controller::JOINTS;

/// The limits the commanded motion must keep (config `audit:`; defaults: Franka's
/// conservative FR3 set, and half the FR3's 10 rad/s^2).
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct AuditLimits {
    pub q_min_rad: [f64; JOINTS],
    pub q_max_rad: [f64; JOINTS],
    pub dq_max_rad_s: [f64; JOINTS],
    pub ddq_max_rad_s2: [f64; JOINTS],
    /// Finite differences of a sampled spline overshoot its analytic peak a little.
    pub tolerance: f64,
}

/// The audit so far (published as JSON on `/sim/controller_audit`).
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct AuditReport {
    /// Physics steps checked (from the first commanded trajectory on).
    pub steps: u64,
    pub violations: u64,
    /// The largest |velocity| / limit and |acceleration| / limit over all joints.
    pub peak_velocity_ratio: f64,
    pub peak_acceleration_ratio: f64,
    /// The first violation, in words.
    pub first_violation: Option<String>,
    /// Times the controller dropped its trajectory because the arm lagged it by more
    /// than the path tolerance (pushing against the table or a block): its reference
    /// then snaps to where the arm is, which is no commanded motion and is not checked.
    #[serde(default)]
    pub path_aborts: u64,
}

#[derive(Debug, Clone)]
pub struct ExecutionAudit {
    limits: AuditLimits,
    /// The last two samples: (time s, desired positions).
    last: Option<(f64, [f64; JOINTS])>,
    last_velocity: Option<[f64; JOINTS]>,
    pub report: AuditReport,
}

impl ExecutionAudit {
    pub fn new(limits: AuditLimits) -> Self {
        Self {
            limits,
            last: None,
            last_velocity: None,
            report: AuditReport::default(),
        }
    }

    /// Starts over (a new episode).
    pub fn reset(&mut self) {
        *self = Self::new(self.limits.clone());
    }

    /// The controller dropped its trajectory (path tolerance) and holds where the arm
    /// is: the differences start again from there.
    pub fn on_path_abort(&mut self) {
        self.report.path_aborts += 1;
        self.last = None;
        self.last_velocity = None;
    }

    /// The controller's desired positions at `t_s`.
    #[allow(clippy::needless_range_loop)] // joint j indexes positions and limits alike
    pub fn sample(&mut self, t_s: f64, q: &[f64; JOINTS]) {
        let l = &self.limits;
        let slack = 1.0 + l.tolerance;
        let mut bad = Vec::new();
        for j in 0..JOINTS {
            if q[j] < l.q_min_rad[j] - 1e-6 || q[j] > l.q_max_rad[j] + 1e-6 {
                bad.push(format!(
                    "joint {} at {:.4} rad outside [{}, {}]",
                    j + 1,
                    q[j],
                    l.q_min_rad[j],
                    l.q_max_rad[j]
                ));
            }
        }
        let mut velocity = None;
        if let Some((t0, q0)) = self.last {
            let dt = t_s - t0;
            if dt > 0.0 {
                let v: [f64; JOINTS] = std::array::from_fn(|j| (q[j] - q0[j]) / dt);
                for j in 0..JOINTS {
                    let ratio = v[j].abs() / l.dq_max_rad_s[j];
                    self.report.peak_velocity_ratio = self.report.peak_velocity_ratio.max(ratio);
                    if ratio > slack {
                        bad.push(format!(
                            "joint {} commanded at {:.3} rad/s (limit {})",
                            j + 1,
                            v[j],
                            l.dq_max_rad_s[j]
                        ));
                    }
                }
                if let Some(v0) = self.last_velocity {
                    for j in 0..JOINTS {
                        let a = (v[j] - v0[j]) / dt;
                        let ratio = a.abs() / l.ddq_max_rad_s2[j];
                        self.report.peak_acceleration_ratio =
                            self.report.peak_acceleration_ratio.max(ratio);
                        if ratio > slack {
                            bad.push(format!(
                                "joint {} commanded at {a:.2} rad/s^2 (limit {})",
                                j + 1,
                                l.ddq_max_rad_s2[j]
                            ));
                        }
                    }
                }
                velocity = Some(v);
            }
        }
        self.report.steps += 1;
        if !bad.is_empty() {
            self.report.violations += 1;
            if self.report.first_violation.is_none() {
                self.report.first_violation = Some(format!("at {t_s:.3} s: {}", bad.join("; ")));
            }
        }
        self.last = Some((t_s, *q));
        self.last_velocity = velocity;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> AuditLimits {
        AuditLimits {
            q_min_rad: [-2.0; JOINTS],
            q_max_rad: [2.0; JOINTS],
            dq_max_rad_s: [1.0; JOINTS],
            ddq_max_rad_s2: [5.0; JOINTS],
            tolerance: 0.02,
        }
    }

    #[test]
    fn smooth_motion_passes_and_a_jump_or_a_hard_start_does_not() {
        // 0.5 rad/s after a 0.2 s ramp at 2.5 rad/s^2, sampled at 1 kHz.
        let mut a = ExecutionAudit::new(limits());
        for k in 0..1000 {
            let t = k as f64 * 1e-3;
            let q = if t < 0.2 {
                1.25 * t * t
            } else {
                0.05 + 0.5 * (t - 0.2)
            };
            a.sample(t, &[q; JOINTS]);
        }
        assert_eq!(a.report.violations, 0, "{:?}", a.report);
        assert!((a.report.peak_velocity_ratio - 0.5).abs() < 0.01);
        assert!((a.report.peak_acceleration_ratio - 0.5).abs() < 0.02);
        // A 5 mm jump in one step (a hand-over from the measured state).
        let mut b = ExecutionAudit::new(limits());
        b.sample(0.0, &[0.0; JOINTS]);
        b.sample(0.001, &[0.0; JOINTS]);
        b.sample(0.002, &[0.005; JOINTS]);
        assert!(b.report.violations > 0);
        assert!(b.report.first_violation.as_ref().unwrap().contains("rad/s"));
        // The same jump right after the controller dropped its trajectory (the reference
        // snaps to the arm): not a commanded motion, counted as an abort.
        let mut d = ExecutionAudit::new(limits());
        d.sample(0.0, &[0.0; JOINTS]);
        d.sample(0.001, &[0.0; JOINTS]);
        d.on_path_abort();
        d.sample(0.002, &[0.005; JOINTS]);
        d.sample(0.003, &[0.005; JOINTS]);
        assert_eq!((d.report.violations, d.report.path_aborts), (0, 1));
        // Straight to 0.8 rad/s: within the velocity limit, not the acceleration one.
        let mut c = ExecutionAudit::new(limits());
        for k in 0..100 {
            let t = k as f64 * 1e-3;
            c.sample(t, &[if k < 50 { 0.0 } else { 0.8 * (t - 0.049) }; JOINTS]);
        }
        assert!(c.report.violations > 0);
        assert!(c.report.peak_velocity_ratio < 1.0);
        assert!(c.report.peak_acceleration_ratio > 100.0);
    }
}
