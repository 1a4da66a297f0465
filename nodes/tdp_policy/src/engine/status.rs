//! The status topic: counts, recent latencies and the one JSON object a second.

use std::collections::BTreeMap;

use serde_json::json;

use super::Engine;
use crate::command::Seam;
use crate::gripper::Hand;

/// Counts and latest values for the status topic.
#[derive(Debug, Default, Clone)]
pub struct Stats {
    pub chunks_computed: u64,
    pub chunks_sent: u64,
    pub refusals: BTreeMap<&'static str, u64>,
    pub input_errors: BTreeMap<&'static str, u64>,
    pub last_refusal: Option<String>,
    pub last_refusal_kind: Option<&'static str>,
    pub clamped_targets: u64,
    pub gripper_goals: u64,
    /// Goals whose result came back.
    pub gripper_done: u64,
    pub gripper_failures: u64,
    /// The last [`RECENT`] chunks' newest-frame arrival → chunk ready [ms], and its
    /// parts: waiting in the queue before the chunk started, encoding frames not encoded
    /// on arrival.
    pub latency_ms: Vec<f64>,
    pub queued_ms: Vec<f64>,
    pub encode_ms: Vec<f64>,
    /// Seams of the last [`RECENT`] sent chunks.
    pub seams: Vec<Seam>,
    /// Chunks slowed down to keep the executed spline inside the limits, and the
    /// stretch of the last [`RECENT`] sent chunks (1 = as predicted).
    pub retimed: u64,
    pub stretches: Vec<f64>,
    /// Times the ROS clock went backwards.
    pub clock_jumps: u64,
    /// Chunks the controller dropped because the arm lagged them (path tolerance).
    pub path_aborts: u64,
}

/// How many recent values [`Stats`] keeps (a node runs for days).
pub const RECENT: usize = 1000;

pub(super) fn push_recent<T>(v: &mut Vec<T>, x: T) {
    if v.len() >= RECENT {
        v.remove(0);
    }
    v.push(x);
}

impl Engine {
    /// The status topic's JSON object at `now_ns`.
    pub(super) fn status_json(&self, now_ns: i64) -> String {
        let state = if self.v.config.preview {
            "preview"
        } else if !self.enabled {
            "disabled"
        } else if !self.controller {
            "no_controller"
        } else if self.trouble.is_some() {
            "refusing"
        } else if self.stats.chunks_sent == 0 {
            "waiting"
        } else {
            "running"
        };
        let median = |v: &[f64]| {
            let mut s: Vec<f64> = v.iter().rev().take(100).copied().collect();
            s.sort_by(f64::total_cmp);
            s.get(s.len() / 2).copied()
        };
        let seam = self.stats.seams.last();
        json!({
            "stamp_ns": now_ns,
            "state": state,
            "enabled": self.enabled,
            "trouble": self.trouble.map(|t| t.kind),
            // How long no chunk has gone out for refusals, and how many (a policy stuck
            // on a scene unlike its training data refuses every chunk the same way).
            "trouble_for_s": self.trouble.map(|t| (now_ns - t.since_ns) as f64 * 1e-9),
            "refused_in_a_row": self.trouble.map(|t| t.refusals),
            "last_refusal": self.stats.last_refusal,
            "chunks_computed": self.stats.chunks_computed,
            "chunks_sent": self.stats.chunks_sent,
            "refusals": self.stats.refusals,
            "input_errors": self.stats.input_errors,
            "clamped_targets": self.stats.clamped_targets,
            "latency_ms_median": median(&self.stats.latency_ms),
            "queued_ms_median": median(&self.stats.queued_ms),
            "encode_ms_median": median(&self.stats.encode_ms),
            "seam_position_rad": seam.map(|s| s.position_rad),
            "seam_velocity_rad_s": seam.map(|s| s.velocity_rad_s),
            "retimed_chunks": self.stats.retimed,
            "stretch_last": self.stats.stretches.last(),
            "stretch_max": self.stats.stretches.iter().rev().take(100).copied().reduce(f64::max),
            "clock_jumps": self.stats.clock_jumps,
            "path_aborts": self.stats.path_aborts,
            // Each stream's newest stamp against our clock (negative: ahead of it).
            "input_age_ms": self
                .newest_stamps()
                .iter()
                .map(|(what, stamp_ns, _)| (what.to_string(), stamp_ns.map(|s| (now_ns - s) as f64 * 1e-6)))
                .collect::<BTreeMap<String, Option<f64>>>(),
            "conditioned_on": self.conditioned_on(),
            "subtask": self.subtask.as_ref().map(|s| format!("{}/{}: {}", s.plan_id, s.index, s.description)),
            "gripper": match (self.hand.in_flight(), self.hand.commanded()) {
                (true, _) => "goal running",
                (false, Some(Hand::Open)) => "open",
                (false, Some(Hand::Closed)) => "closed",
                (false, None) => "unknown",
            },
            "gripper_goals": self.stats.gripper_goals,
            "gripper_failures": self.stats.gripper_failures,
        })
        .to_string()
    }
}
