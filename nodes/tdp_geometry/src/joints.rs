//! Joint states by name: the one mapping from a `sensor_msgs/JointState` (any order, any
//! extra joints, a robot prefix such as `left_fr3_joint1`) to the configured joints in the
//! configured order. The policy, the planner, the dataset builder and the tools use it.

use tdp_msgs::sensor_msgs::msg::JointState;

/// Why a joint state does not give the configured joints.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum JointMapError {
    #[error("joint state has no joint '{0}' (names: {1:?})")]
    Missing(String, Vec<String>),
    #[error("joint state has {names} names but {positions} positions")]
    Lengths { names: usize, positions: usize },
    #[error("joint '{0}' position {1} is not finite")]
    NonFinite(String, f64),
}

/// The indices of the configured joints in a message's order, cached while the message's
/// name list stays the same (drivers send the same list every time).
#[derive(Debug, Clone)]
pub struct JointMap {
    names: Vec<String>,
    cached_for: Vec<String>,
    indices: Vec<usize>,
}

impl JointMap {
    /// The joints wanted, in the order wanted.
    pub fn new(names: &[String]) -> Self {
        Self {
            names: names.to_vec(),
            cached_for: Vec::new(),
            indices: Vec::new(),
        }
    }

    /// The configured names.
    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// Positions of the configured joints, in the configured order; every one finite.
    pub fn positions(&mut self, msg: &JointState) -> Result<Vec<f64>, JointMapError> {
        if msg.name.len() != msg.position.len() {
            return Err(JointMapError::Lengths {
                names: msg.name.len(),
                positions: msg.position.len(),
            });
        }
        if self.cached_for != msg.name {
            let mut indices = Vec::with_capacity(self.names.len());
            for n in &self.names {
                let i = msg
                    .name
                    .iter()
                    .position(|m| m == n)
                    .ok_or_else(|| JointMapError::Missing(n.clone(), msg.name.clone()))?;
                indices.push(i);
            }
            self.indices = indices;
            self.cached_for = msg.name.clone();
        }
        self.indices
            .iter()
            .zip(&self.names)
            .map(|(&i, n)| {
                let v = msg.position[i];
                if v.is_finite() {
                    Ok(v)
                } else {
                    Err(JointMapError::NonFinite(n.clone(), v))
                }
            })
            .collect()
    }

    /// The sum of the configured joints' positions: the gripper width from its fingers
    /// (each finger joint is half the width).
    pub fn sum(&mut self, msg: &JointState) -> Result<f64, JointMapError> {
        Ok(self.positions(msg)?.iter().sum())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(names: &[&str], positions: &[f64]) -> JointState {
        JointState {
            name: names.iter().map(|s| s.to_string()).collect(),
            position: positions.to_vec(),
            ..JointState::default()
        }
    }

    #[test]
    fn joints_are_found_by_name_in_any_order_with_a_prefix() {
        let names: Vec<String> = ["left_fr3_joint2", "left_fr3_joint1"]
            .map(String::from)
            .to_vec();
        let mut map = JointMap::new(&names);
        let msg = state(
            &["left_fr3_joint1", "right_fr3_joint1", "left_fr3_joint2"],
            &[0.1, 9.0, 0.2],
        );
        assert_eq!(map.positions(&msg).unwrap(), [0.2, 0.1]);
        // Another order next time: found again, not read from the cached indices.
        let msg = state(&["left_fr3_joint2", "left_fr3_joint1"], &[0.3, 0.4]);
        assert_eq!(map.positions(&msg).unwrap(), [0.3, 0.4]);
        assert!((map.sum(&msg).unwrap() - 0.7).abs() < 1e-12);
    }

    #[test]
    fn missing_joints_short_positions_and_nan_are_named() {
        let mut map = JointMap::new(&["fr3_joint1".to_string()]);
        assert!(matches!(
            map.positions(&state(&["left_fr3_joint1"], &[0.0])),
            Err(JointMapError::Missing(n, _)) if n == "fr3_joint1"
        ));
        assert!(matches!(
            map.positions(&state(&["fr3_joint1"], &[])),
            Err(JointMapError::Lengths {
                names: 1,
                positions: 0
            })
        ));
        assert!(matches!(
            map.positions(&state(&["fr3_joint1"], &[f64::NAN])),
            Err(JointMapError::NonFinite(..))
        ));
    }
}
