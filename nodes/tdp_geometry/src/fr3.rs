//! Franka FR3 (= Panda) forward kinematics, modified DH (Craig convention).
//!
//! Frames: `fr3_link0` (base) … `fr3_link8` (flange), `fr3_hand` (rotated −π/4 about the
//! flange z), `fr3_hand_tcp` (0.1034 m further along z, between the fingertips).

use std::f64::consts::{FRAC_PI_2, FRAC_PI_4};

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

/// Number of arm joints.
pub const JOINTS: usize = 7;

/// (a [m], d [m], alpha [rad]) per joint, then the flange.
const DH: [(f64, f64, f64); JOINTS + 1] = [
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -FRAC_PI_2),
    (0.0, 0.316, FRAC_PI_2),
    (0.0825, 0.0, FRAC_PI_2),
    (-0.0825, 0.384, -FRAC_PI_2),
    (0.0, 0.0, FRAC_PI_2),
    (0.088, 0.0, FRAC_PI_2),
    (0.0, 0.107, 0.0),
];

/// Distance from the hand frame to the TCP along z [m].
pub const TCP_OFFSET_M: f64 = 0.1034;

/// ros2_control's start pose (rad).
pub const READY_POSE_RAD: [f64; JOINTS] = [
    0.0,
    -FRAC_PI_4,
    0.0,
    -3.0 * FRAC_PI_4,
    0.0,
    FRAC_PI_2,
    FRAC_PI_4,
];

/// Modified DH: Rot_x(alpha) · Trans_x(a) · Rot_z(theta) · Trans_z(d).
fn dh(a_m: f64, d_m: f64, alpha_rad: f64, theta_rad: f64) -> Isometry3<f64> {
    let rot_x = Isometry3::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), alpha_rad),
    );
    let trans_x = Isometry3::translation(a_m, 0.0, 0.0);
    let rot_z = Isometry3::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), theta_rad),
    );
    let trans_z = Isometry3::translation(0.0, 0.0, d_m);
    rot_x * trans_x * rot_z * trans_z
}

/// `base_from_flange` for joint positions `q_rad`.
pub fn base_from_flange(q_rad: &[f64; JOINTS]) -> Isometry3<f64> {
    let mut pose = Isometry3::identity();
    for (j, (a, d, alpha)) in DH.iter().enumerate() {
        let theta = if j < JOINTS { q_rad[j] } else { 0.0 };
        pose *= dh(*a, *d, *alpha, theta);
    }
    pose
}

/// `base_from_tcp`: the hand's tool centre point (between the fingertips).
pub fn base_from_tcp(q_rad: &[f64; JOINTS]) -> Isometry3<f64> {
    let flange_from_hand = Isometry3::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), -FRAC_PI_4),
    );
    let hand_from_tcp = Isometry3::translation(0.0, 0.0, TCP_OFFSET_M);
    base_from_flange(q_rad) * flange_from_hand * hand_from_tcp
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: Vector3<f64>, b: Vector3<f64>, tol: f64) -> bool {
        (a - b).norm() < tol
    }

    #[test]
    fn zero_pose_is_the_textbook_one() {
        // All joints at zero: the arm stands straight up, offset by the two 0.0825 m
        // elbows and the 0.088 m wrist, flange pointing down.
        let flange = base_from_flange(&[0.0; JOINTS]);
        assert!(close(
            flange.translation.vector,
            Vector3::new(0.088, 0.0, 0.333 + 0.316 + 0.384 - 0.107),
            1e-12
        ));
        assert!(close(flange.rotation * Vector3::z(), -Vector3::z(), 1e-12));
        let tcp = base_from_tcp(&[0.0; JOINTS]);
        assert!(close(
            tcp.translation.vector,
            Vector3::new(0.088, 0.0, 0.926 - TCP_OFFSET_M),
            1e-12
        ));
    }

    #[test]
    fn ready_pose_points_down_in_front_of_the_robot() {
        let tcp = base_from_tcp(&READY_POSE_RAD);
        // libfranka's reference pose: TCP at about (0.307, 0, 0.487), z down, x along base x.
        assert!(
            close(
                tcp.translation.vector,
                Vector3::new(0.3069, 0.0, 0.4869),
                1e-3
            ),
            "{}",
            tcp.translation.vector
        );
        assert!(close(tcp.rotation * Vector3::z(), -Vector3::z(), 1e-9));
        assert!(
            close(tcp.rotation * Vector3::x(), Vector3::x(), 1e-9),
            "{}",
            tcp.rotation * Vector3::x()
        );
    }

    #[test]
    fn joint_one_turns_the_whole_arm_about_base_z() {
        let mut q = READY_POSE_RAD;
        let before = base_from_tcp(&q).translation.vector;
        q[0] = FRAC_PI_2;
        let after = base_from_tcp(&q).translation.vector;
        assert!(close(
            after,
            Vector3::new(-before.y, before.x, before.z),
            1e-12
        ));
    }
}
