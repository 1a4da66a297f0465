//! Inputs as the policy needs them: joint states mapped by name into the policy's order
//! and checked, and stamped histories to build observation steps from.

use std::collections::VecDeque;

use tdp_geometry::fr3::JOINTS;
use tdp_msgs::sensor_msgs::msg::JointState;

/// FR3 hardware position limits [rad]: a measured state outside them (by more than the
/// configured margin) is a wrong joint map or a broken driver, not a pose.
pub const FR3_Q_MIN_RAD: [f64; JOINTS] =
    [-2.9007, -1.8361, -2.9007, -3.0770, -2.8763, 0.4398, -3.0508];
pub const FR3_Q_MAX_RAD: [f64; JOINTS] = [2.9007, 1.8361, 2.9007, -0.1169, 2.8763, 4.6216, 3.0508];
/// The hand's width range [m] (each finger 0 to 0.04).
pub const GRIPPER_MAX_WIDTH_M: f64 = 0.08;
/// How far past its travel a measured width may be (fingers overshoot a little when
/// they open fast) before it counts as a broken reading [m].
pub const GRIPPER_WIDTH_SLACK_M: f64 = 0.005;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum InputError {
    #[error("{0}; set joints.arm / joints.fingers")]
    Joints(#[from] tdp_geometry::JointMapError),
    #[error("joint '{name}' at {value:.4} rad is outside the FR3's range [{min}, {max}]")]
    OutOfRange {
        name: String,
        value: f64,
        min: f64,
        max: f64,
    },
    #[error("gripper width {0:.4} m is outside 0 to 0.08 m (by more than 5 mm)")]
    GripperWidth(f64),
    #[error("{what} stamp is zero (the driver sends no time)")]
    NoStamp { what: &'static str },
}

pub use tdp_geometry::JointMap;

/// The arm's 7 positions, checked against the FR3 hardware range (+ margin).
pub fn arm_positions(
    map: &mut JointMap,
    msg: &JointState,
    margin_rad: f64,
) -> Result<[f64; JOINTS], InputError> {
    let v = map.positions(msg)?;
    let mut q = [0.0; JOINTS];
    for (j, (value, name)) in v.iter().zip(map.names()).enumerate() {
        let (min, max) = (FR3_Q_MIN_RAD[j] - margin_rad, FR3_Q_MAX_RAD[j] + margin_rad);
        if !(min..=max).contains(value) {
            return Err(InputError::OutOfRange {
                name: name.clone(),
                value: *value,
                min,
                max,
            });
        }
        q[j] = *value;
    }
    Ok(q)
}

/// The gripper width: the sum of the finger positions (each is width/2).
pub fn gripper_width(map: &mut JointMap, msg: &JointState) -> Result<f64, InputError> {
    let w = map.sum(msg)?;
    if !(-GRIPPER_WIDTH_SLACK_M..=GRIPPER_MAX_WIDTH_M + GRIPPER_WIDTH_SLACK_M).contains(&w) {
        return Err(InputError::GripperWidth(w));
    }
    Ok(w.clamp(0.0, GRIPPER_MAX_WIDTH_M))
}

/// A stream's recent values by stamp, oldest first, at most `keep_ns` behind the newest.
#[derive(Debug, Clone)]
pub struct History<T> {
    items: VecDeque<(i64, T)>,
    keep_ns: i64,
}

impl<T> History<T> {
    pub fn new(keep_ns: i64) -> Self {
        Self {
            items: VecDeque::new(),
            keep_ns,
        }
    }

    /// Adds a value. A stamp more than `keep_ns` before the newest means the source's
    /// clock jumped back (a replayed bag, a restarted twin): the history starts over.
    /// Slightly older stamps are inserted in order.
    pub fn push(&mut self, stamp_ns: i64, value: T) {
        if let Some(&(newest, _)) = self.items.back() {
            if stamp_ns < newest - self.keep_ns {
                self.items.clear();
            }
        }
        let at = self.items.partition_point(|(s, _)| *s <= stamp_ns);
        self.items.insert(at, (stamp_ns, value));
        let newest = self.items.back().map(|(s, _)| *s).unwrap_or(stamp_ns);
        while self
            .items
            .front()
            .is_some_and(|(s, _)| *s < newest - self.keep_ns)
        {
            self.items.pop_front();
        }
    }

    pub fn newest(&self) -> Option<&(i64, T)> {
        self.items.back()
    }

    /// The value stamped nearest to `stamp_ns`, if within `tolerance_ns`.
    pub fn nearest(&self, stamp_ns: i64, tolerance_ns: i64) -> Option<&(i64, T)> {
        let at = self.items.partition_point(|(s, _)| *s < stamp_ns);
        [at.checked_sub(1), Some(at)]
            .into_iter()
            .flatten()
            .filter_map(|i| self.items.get(i))
            .min_by_key(|(s, _)| (s - stamp_ns).abs())
            .filter(|(s, _)| (s - stamp_ns).abs() <= tolerance_ns)
    }

    /// Whether the value to take for `stamp_ns` is known for good, whatever arrives later
    /// (a stream arrives in stamp order): one stamped at or after it is here, or the next
    /// one, a period after the newest, cannot be nearer to it by more than an eighth of
    /// that period (stamps rounded to a publisher's tick: the twin's 15 Hz gripper state
    /// comes 33 and 34 ms from the 30 Hz frames between its own). Streams stamped alike
    /// (the twin's cameras, its gripper state on every other frame) then pair the same
    /// way whichever arrives first, and nothing waits for a value of a later instant.
    pub fn nearest_is_settled(&self, stamp_ns: i64) -> bool {
        let mut newest = self.items.iter().rev().map(|(s, _)| *s);
        match (newest.next(), newest.next()) {
            (Some(last), _) if last >= stamp_ns => true,
            (Some(last), Some(before)) => {
                let period = last - before;
                last + period - stamp_ns >= stamp_ns - last - period / 8
            }
            _ => false,
        }
    }

    pub fn get_mut(&mut self, stamp_ns: i64) -> Option<&mut T> {
        self.items
            .iter_mut()
            .find(|(s, _)| *s == stamp_ns)
            .map(|(_, v)| v)
    }

    pub fn clear(&mut self) {
        self.items.clear();
    }

    pub fn len(&self) -> usize {
        self.items.len()
    }

    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(names: &[&str], pos: &[f64]) -> JointState {
        JointState {
            name: names.iter().map(|s| s.to_string()).collect(),
            position: pos.to_vec(),
            ..Default::default()
        }
    }

    fn fr3(prefix: &str) -> Vec<String> {
        (1..=7).map(|j| format!("{prefix}fr3_joint{j}")).collect()
    }

    #[test]
    fn joints_are_mapped_by_name_in_any_order_and_with_a_prefix() {
        use tdp_geometry::JointMapError;
        let ready = tdp_geometry::fr3::READY_POSE_RAD;
        let names = fr3("left_");
        let mut map = JointMap::new(&names);
        // Reversed order, plus a joint we don't use.
        let mut msg_names: Vec<&str> = names.iter().rev().map(String::as_str).collect();
        msg_names.push("left_fr3_finger_joint1");
        let mut pos: Vec<f64> = ready.iter().rev().copied().collect();
        pos.push(0.04);
        let q = arm_positions(&mut map, &state(&msg_names, &pos), 0.05).unwrap();
        assert_eq!(q, ready);
        let err = arm_positions(&mut JointMap::new(&fr3("")), &state(&msg_names, &pos), 0.05)
            .unwrap_err();
        assert!(
            matches!(err, InputError::Joints(JointMapError::Missing(ref n, _)) if n == "fr3_joint1"),
            "{err}"
        );
    }

    #[test]
    fn nan_out_of_range_and_ragged_states_are_refused() {
        use tdp_geometry::JointMapError;
        let names = fr3("");
        let n: Vec<&str> = names.iter().map(String::as_str).collect();
        let mut map = JointMap::new(&names);
        let mut q = tdp_geometry::fr3::READY_POSE_RAD.to_vec();
        q[2] = f64::NAN;
        assert!(matches!(
            arm_positions(&mut map, &state(&n, &q), 0.05),
            Err(InputError::Joints(JointMapError::NonFinite(..)))
        ));
        q[2] = 3.5;
        assert!(matches!(
            arm_positions(&mut map, &state(&n, &q), 0.05),
            Err(InputError::OutOfRange { .. })
        ));
        assert!(matches!(
            arm_positions(&mut map, &state(&n, &q[..3]), 0.05),
            Err(InputError::Joints(JointMapError::Lengths { .. }))
        ));
        let fingers: Vec<String> = vec!["f1".into(), "f2".into()];
        let mut fmap = JointMap::new(&fingers);
        assert!(
            (gripper_width(&mut fmap, &state(&["f1", "f2"], &[0.02, 0.02])).unwrap() - 0.04).abs()
                < 1e-12
        );
        assert!(gripper_width(&mut fmap, &state(&["f1", "f2"], &[0.2, 0.2])).is_err());
    }

    #[test]
    fn history_finds_the_nearest_within_tolerance_and_restarts_when_time_jumps_back() {
        let mut h = History::new(1_000);
        for s in [100, 200, 300, 250] {
            h.push(s, s);
        }
        assert_eq!(h.nearest(240, 20).map(|x| x.1), Some(250));
        assert_eq!(h.nearest(160, 20), None);
        assert!(h.nearest_is_settled(300) && h.nearest_is_settled(310));
        assert!(
            !h.nearest_is_settled(360),
            "the next value, at ~350, may be nearer"
        );
        assert!(h.nearest_is_settled(325), "a tie: the one that is here");
        assert!(
            h.nearest_is_settled(327),
            "the next nearer by 4, under 50/8"
        );
        assert!(!h.nearest_is_settled(330), "the next nearer by 10");
        assert_eq!(h.newest().map(|x| x.0), Some(300));
        h.push(2_000, 2_000);
        assert_eq!(h.len(), 1, "older than keep_ns behind the newest: dropped");
        h.push(10, 10);
        assert_eq!(h.len(), 1, "a clock jump back starts over");
    }
}
