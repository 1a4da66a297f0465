//! Static transforms (`/tf_static`) as a small tree: each child frame has one parent, so
//! the pose of any frame in the base frame is the chain of edges up to the base. Real
//! setups publish base -> camera_link (calibration) and the driver camera_link -> ... ->
//! optical frame; the twin publishes base -> optical frame directly. Both resolve here.

use std::collections::HashMap;

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use tdp_msgs::geometry_msgs::msg::{
    Quaternion as RosQuaternion, Transform, TransformStamped, Vector3,
};
use tdp_msgs::std_msgs::msg::Header;
use tdp_msgs::tf2_msgs::msg::TFMessage;

/// The message for one edge: `header.frame_id` <- `child`, what [`StaticTransforms`]
/// reads back.
pub fn transform_stamped(
    header: Header,
    child: &str,
    parent_from_child: &Isometry3<f64>,
) -> TransformStamped {
    let (t, q) = (
        parent_from_child.translation.vector,
        parent_from_child.rotation,
    );
    TransformStamped {
        header,
        child_frame_id: child.into(),
        transform: Transform {
            translation: Vector3 {
                x: t.x,
                y: t.y,
                z: t.z,
            },
            rotation: RosQuaternion {
                x: q.i,
                y: q.j,
                z: q.k,
                w: q.w,
            },
        },
    }
}

/// Every static edge seen so far, keyed by child frame.
#[derive(Debug, Clone, Default)]
pub struct StaticTransforms {
    parent_from_child: HashMap<String, (String, Isometry3<f64>)>,
}

impl StaticTransforms {
    /// Adds (or replaces) the edges of one /tf_static message. Edges with a non-finite or
    /// zero quaternion are skipped and named in the error so the node can log them.
    pub fn insert(&mut self, msg: &TFMessage) -> Result<(), String> {
        let mut bad = Vec::new();
        for t in &msg.transforms {
            let (tr, q) = (&t.transform.translation, &t.transform.rotation);
            let q = Quaternion::new(q.w, q.x, q.y, q.z);
            let finite = [tr.x, tr.y, tr.z, q.w, q.i, q.j, q.k]
                .iter()
                .all(|v| v.is_finite());
            if !finite || q.norm() < 1e-6 {
                bad.push(format!("{} -> {}", t.header.frame_id, t.child_frame_id));
                continue;
            }
            self.parent_from_child.insert(
                t.child_frame_id.clone(),
                (
                    t.header.frame_id.clone(),
                    Isometry3::from_parts(
                        Translation3::new(tr.x, tr.y, tr.z),
                        UnitQuaternion::from_quaternion(q),
                    ),
                ),
            );
        }
        if bad.is_empty() {
            Ok(())
        } else {
            Err(format!(
                "/tf_static: unusable transforms {}",
                bad.join(", ")
            ))
        }
    }

    /// `base` ← `frame`, if the edges connect them.
    pub fn lookup(&self, base: &str, frame: &str) -> Option<Isometry3<f64>> {
        let mut pose = Isometry3::identity();
        let mut at = frame;
        // A tree is at most as deep as it has edges; more steps means a cycle.
        for _ in 0..=self.parent_from_child.len() {
            if at == base {
                return Some(pose);
            }
            let (parent, parent_from_child) = self.parent_from_child.get(at)?;
            pose = parent_from_child * pose;
            at = parent;
        }
        None
    }

    pub fn is_empty(&self) -> bool {
        self.parent_from_child.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Point3, Vector3};

    fn edge(parent: &str, child: &str, pose: &Isometry3<f64>) -> TransformStamped {
        let header = Header {
            frame_id: parent.into(),
            ..Default::default()
        };
        transform_stamped(header, child, pose)
    }

    /// The message layout against numbers written out by hand (ROS: quaternion x, y, z,
    /// w): 90 degrees about z, then 1 m along x.
    #[test]
    fn an_edge_message_holds_ros_order_and_reads_back() {
        let pose = Isometry3::new(
            Vector3::new(1.0, 0.0, 0.0),
            Vector3::z() * std::f64::consts::FRAC_PI_2,
        );
        let m = edge("fr3_link0", "cam", &pose);
        let (t, q) = (&m.transform.translation, &m.transform.rotation);
        let half = std::f64::consts::FRAC_1_SQRT_2;
        assert_eq!((t.x, t.y, t.z), (1.0, 0.0, 0.0));
        for (got, want) in [(q.x, 0.0), (q.y, 0.0), (q.z, half), (q.w, half)] {
            assert!((got - want).abs() < 1e-12, "{q:?}");
        }
        assert_eq!(
            (m.header.frame_id.as_str(), m.child_frame_id.as_str()),
            ("fr3_link0", "cam")
        );
        let mut tf = StaticTransforms::default();
        tf.insert(&TFMessage {
            transforms: vec![m],
        })
        .unwrap();
        // The camera's x axis points along the base's y.
        let p = tf.lookup("fr3_link0", "cam").unwrap() * Point3::new(1.0, 0.0, 0.0);
        assert!((p - Point3::new(1.0, 1.0, 0.0)).norm() < 1e-12, "{p}");
    }

    #[test]
    fn chains_resolve_to_the_base_and_unknown_frames_do_not() {
        let base_from_link = Isometry3::new(Vector3::new(1.3, 0.0, 0.9), Vector3::z() * 3.0);
        let link_from_optical =
            Isometry3::new(Vector3::new(0.0, 0.015, 0.0), Vector3::new(-1.2, 0.1, 0.3));
        let mut tf = StaticTransforms::default();
        // Two messages, as from two static broadcasters.
        tf.insert(&TFMessage {
            transforms: vec![edge("fr3_link0", "camera_link", &base_from_link)],
        })
        .unwrap();
        tf.insert(&TFMessage {
            transforms: vec![edge(
                "camera_link",
                "camera_color_optical_frame",
                &link_from_optical,
            )],
        })
        .unwrap();
        let got = tf
            .lookup("fr3_link0", "camera_color_optical_frame")
            .unwrap();
        let want = base_from_link * link_from_optical;
        let p = Point3::new(0.1, -0.2, 1.0);
        assert!((got * p - want * p).norm() < 1e-9);
        assert!(tf
            .lookup("fr3_link0", "wrist_camera_color_optical_frame")
            .is_none());
        assert!(tf.lookup("world", "camera_link").is_none());
    }

    #[test]
    fn bad_edges_are_named_and_cycles_end() {
        let mut tf = StaticTransforms::default();
        let mut bad = edge("a", "b", &Isometry3::identity());
        bad.transform.rotation.w = f64::NAN;
        let err = tf.insert(&TFMessage {
            transforms: vec![bad],
        });
        assert!(err.unwrap_err().contains("a -> b"));
        assert!(tf.is_empty());
        tf.insert(&TFMessage {
            transforms: vec![
                edge("a", "b", &Isometry3::identity()),
                edge("b", "a", &Isometry3::identity()),
            ],
        })
        .unwrap();
        assert!(tf.lookup("base", "a").is_none());
    }
}
