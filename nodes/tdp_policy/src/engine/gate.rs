//! The safety checks that need no inference (enabled, controller present, fresh and
//! good inputs) and what a refusal does.

use super::{Engine, CLOCK_LAG_NS};
use crate::command::Refusal;

impl Engine {
    /// Safety checks that need no inference: enabled, fresh and good inputs.
    pub(super) fn gate(&self, now_ns: i64) -> Result<(), Refusal> {
        self.gate_inputs(now_ns)?;
        // A preview commands nothing: the operator's gate and the controller do not apply.
        if self.v.config.preview {
            return Ok(());
        }
        if !self.enabled {
            return Err(Refusal::Disabled);
        }
        if !self.controller {
            return Err(self.no_controller());
        }
        Ok(())
    }

    /// Fresh and good inputs.
    pub(super) fn gate_inputs(&self, now_ns: i64) -> Result<(), Refusal> {
        if let Some((what, e)) = self.bad_inputs.first() {
            return Err(Refusal::BadInput(format!("{what}: {e}")));
        }
        self.fresh(now_ns)
    }

    /// Each stream's newest stamp and its watchdog [ms].
    pub(super) fn newest_stamps(&self) -> [(&'static str, Option<i64>, f64); 4] {
        let s = &self.v.config.safety;
        [
            ("image", self.frames[0].newest().map(|x| x.0), s.watchdog_ms),
            (
                "wrist image",
                self.frames[1].newest().map(|x| x.0),
                s.watchdog_ms,
            ),
            (
                "joint state",
                self.arm.newest().map(|x| x.0),
                s.joint_state_watchdog_ms,
            ),
            (
                "gripper state",
                self.gripper.newest().map(|x| x.0),
                s.gripper_state_watchdog_ms,
            ),
        ]
    }

    pub(super) fn fresh(&self, now_ns: i64) -> Result<(), Refusal> {
        let future_ms = self.max_future_ms();
        if now_ns <= 0 {
            return Err(Refusal::BadInput(
                "no ROS time yet (use_sim_time is set and nothing arrived on /clock)".into(),
            ));
        }
        for (what, stamp_ns, limit_ms) in self.newest_stamps() {
            let age_ms = stamp_ns.map_or(f64::INFINITY, |s| (now_ns - s) as f64 * 1e-6);
            // A stamp from the future means the clocks differ (sim time against the
            // system clock, an unsynchronised PC): freshness cannot be judged.
            if age_ms < -future_ms {
                return Err(Refusal::BadInput(format!(
                    "{what} is stamped {:.0} ms in the future: its clock and ours differ (use_sim_time? chrony/PTP?)",
                    -age_ms
                )));
            }
            if age_ms > limit_ms {
                return Err(Refusal::Stale {
                    what,
                    age_ms,
                    limit_ms,
                });
            }
        }
        Ok(())
    }

    /// How far ahead of our clock an input's stamp may be: a few ms on a robot (clocks
    /// synchronised); with use_sim_time our copy of /clock lags what the simulator
    /// stamps by up to [`CLOCK_LAG_NS`] (its publishing period, delivery, a loaded CPU).
    pub(super) fn max_future_ms(&self) -> f64 {
        let configured = self.v.config.safety.max_future_ms;
        if self.v.config.node.use_sim_time {
            configured.max(CLOCK_LAG_NS as f64 * 1e-6)
        } else {
            configured
        }
    }

    pub(super) fn no_controller(&self) -> Refusal {
        Refusal::NoController {
            topic: self.v.config.topics.joint_trajectory.clone(),
        }
    }

    pub(super) fn refuse(&mut self, r: Refusal) {
        // A goal scheduled from an earlier chunk must not outlive a refusal: the arm no
        // longer does what that chunk planned around it.
        self.hand.cancel_scheduled();
        let kind = r.kind();
        *self.stats.refusals.entry(kind).or_default() += 1;
        let text = r.to_string();
        let now_ns = self.now_ns();
        // Once per episode of trouble (the tick repeats it while it lasts), and
        // "disabled" is the operator's choice, not trouble.
        match &mut self.trouble {
            Some(t) if t.kind == kind => t.refusals += 1,
            trouble => {
                if kind == "disabled" {
                    tracing::info!("not sending: {text}");
                } else {
                    tracing::warn!("not sending: {text}");
                }
                // A new kind continues the same stretch without chunks; being disabled
                // was no trouble, and a clock that went back starts over.
                let earlier = trouble.filter(|t| t.kind != "disabled" && t.since_ns <= now_ns);
                *trouble = Some(Trouble {
                    kind,
                    since_ns: earlier.map_or(now_ns, |t| t.since_ns),
                    refusals: earlier.map_or(0, |t| t.refusals) + 1,
                    reminded_ns: now_ns,
                });
            }
        }
        self.stats.last_refusal = Some(text);
        self.stats.last_refusal_kind = Some(kind);
    }

    /// While nothing is sent for a reason other than the operator's, say so again now
    /// and then: an arm that stands still says nothing else, and a stream that stopped
    /// is refused only once.
    pub(super) fn remind_of_trouble(&mut self, now_ns: i64) {
        let Some(t) = self.trouble.as_mut() else {
            return;
        };
        if t.kind == "disabled" || now_ns - t.reminded_ns < TROUBLE_REMINDER_NS {
            return;
        }
        t.reminded_ns = now_ns;
        tracing::warn!(
            "still not sending after {:.0} s ({} refused): {}",
            (now_ns - t.since_ns) as f64 * 1e-9,
            t.refusals,
            self.stats.last_refusal.as_deref().unwrap_or(t.kind)
        );
    }
}

/// How often a refusal that goes on is logged again.
const TROUBLE_REMINDER_NS: i64 = 10_000_000_000;

/// A stretch of refusals: since the last chunk sent, the newest kind.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Trouble {
    pub kind: &'static str,
    /// The first refusal's clock [ns].
    pub since_ns: i64,
    /// Refusals counted since.
    pub refusals: u64,
    /// When it was last logged [ns].
    pub reminded_ns: i64,
}
