//! The twin's MJCF: robosuite's Panda arm and gripper (files extracted by
//! `launch_scripts/setup.sh`, never committed) placed on a table with the task's objects,
//! a front RealSense and a wrist camera.
//!
//! The robot's files are parsed and re-emitted rather than included, because the gripper
//! has to sit inside the arm's `right_hand` body and MJCF cannot attach into a body of an
//! included file. On the way the composition:
//! - drops robosuite's torque motors and adds position servos with the reference gains,
//! - sets the FR3's joint limits (the twin is an FR3 with the Panda's kinematics),
//! - turns on gravity compensation (Franka's controller compensates gravity itself),
//! - keeps only the collision meshes unless visual meshes are asked for (speed),
//! - makes mesh paths absolute.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Point3, Rotation3, Vector3};
use serde::{Deserialize, Serialize};

use crate::tasks::{ObjectKind, SceneObject};

/// FR3 hardware joint limits [rad] (franka_description).
pub const FR3_Q_MIN_RAD: [f64; 7] = [-2.9007, -1.8361, -2.9007, -3.0770, -2.8763, 0.4398, -3.0508];
pub const FR3_Q_MAX_RAD: [f64; 7] = [2.9007, 1.8361, 2.9007, -0.1169, 2.8763, 4.6216, 3.0508];

/// Position-servo stiffness per arm joint [N·m/rad] (damping = kp / 10).
const ARM_KP: [f64; 7] = [4500.0, 4500.0, 3500.0, 3500.0, 2000.0, 2000.0, 2000.0];
/// Torque limits per arm joint [N·m].
const ARM_TORQUE_NM: [f64; 7] = [87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0];

/// Error while composing or loading the scene.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error(
        "the Panda model is not at {0}: run launch_scripts/setup.sh (it extracts robosuite's \
         robots/panda and grippers/panda_gripper.xml there) or set TDP_PANDA_MODEL_DIR"
    )]
    Missing(PathBuf),
    #[error("reading {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("parsing {path}: {source}")]
    Xml {
        path: PathBuf,
        source: roxmltree::Error,
    },
    #[error("{path}: {message}")]
    Layout { path: PathBuf, message: String },
}

/// One camera of the scene.
#[derive(Debug, Clone)]
pub struct CameraSpec {
    /// MJCF camera name.
    pub name: String,
    pub width_px: u32,
    pub height_px: u32,
    /// Vertical field of view [deg].
    pub fovy_deg: f64,
}

/// Everything the scene depends on.
#[derive(Debug, Clone)]
pub struct SceneSpec {
    pub panda_dir: PathBuf,
    pub visual_meshes: bool,
    pub timestep_s: f64,
    pub front: CameraSpec,
    /// Pose of the front camera's optical frame (ROS: z forward, y down) in the base frame.
    pub base_from_front_optical: Isometry3<f64>,
    pub wrist: CameraSpec,
    pub wrist_mount: WristMount,
    pub table_rgba: [f32; 4],
    pub objects: Vec<SceneObject>,
}

/// Where the Panda files are: `$TDP_PANDA_MODEL_DIR`, else `<repo>/.deps/robosuite-1.5.2`.
pub fn default_panda_dir() -> PathBuf {
    if let Some(dir) = std::env::var_os("TDP_PANDA_MODEL_DIR") {
        return PathBuf::from(dir);
    }
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../.deps/robosuite-1.5.2")
}

/// Where the wrist camera sits on the hand: 6 cm off the approach axis, on one of the
/// two axes across it, looking at the space between the fingertips.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum WristMount {
    /// On the fingers' closing axis, behind one finger, which fills the middle of the
    /// view: the held block and what is under it show only past the finger's edges.
    BehindFinger,
    /// On the fingers' free axis, looking between them at the held block and the space
    /// below it.
    #[default]
    BetweenFingers,
}

/// The wrist camera in robosuite's gripper body frame (its fingers slide along the
/// body's x): the eye, and the optical frame looking at the fingertips with the image's
/// up away from the hand.
fn wrist_camera_in_gripper_body(mount: WristMount) -> (Point3<f64>, Rotation3<f64>) {
    let side = match mount {
        WristMount::BehindFinger => Vector3::x(),
        WristMount::BetweenFingers => Vector3::y(),
    };
    let eye = Point3::from(0.06 * side + Vector3::new(0.0, 0.0, 0.02));
    (eye, optical_look_at(eye, Point3::new(0.0, 0.0, 0.13), side))
}

/// The wrist camera's optical frame in `fr3_hand` (robosuite's gripper body is turned
/// −90° about z from the hand frame).
pub fn hand_from_wrist_optical(mount: WristMount) -> Isometry3<f64> {
    let (eye, r) = wrist_camera_in_gripper_body(mount);
    let hand_from_body =
        nalgebra::UnitQuaternion::from_axis_angle(&Vector3::z_axis(), -std::f64::consts::FRAC_PI_2);
    Isometry3::from_parts(nalgebra::Translation3::identity(), hand_from_body)
        * Isometry3::from_parts(
            eye.coords.into(),
            nalgebra::UnitQuaternion::from_rotation_matrix(&r),
        )
}

/// The pose of a ROS optical frame turned into MJCF `xyaxes` (MuJoCo cameras look along
/// −z with +y up; optical frames look along +z with +y down).
pub fn mjcf_xyaxes(rotation: &Rotation3<f64>) -> [f64; 6] {
    let m = rotation.matrix();
    [
        m[(0, 0)],
        m[(1, 0)],
        m[(2, 0)],
        -m[(0, 1)],
        -m[(1, 1)],
        -m[(2, 1)],
    ]
}

/// The rotation of an optical frame at `eye` looking at `target`, image "up" toward `up`.
pub fn optical_look_at(eye: Point3<f64>, target: Point3<f64>, up: Vector3<f64>) -> Rotation3<f64> {
    let z = (target - eye).normalize();
    let x = z.cross(&up).normalize();
    let y = z.cross(&x);
    Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_columns(&[x, y, z]))
}

fn fmt3(v: [f64; 3]) -> String {
    format!("{:.6} {:.6} {:.6}", v[0], v[1], v[2])
}

/// A parsed XML element, owned, so it can be edited and re-emitted.
#[derive(Debug, Clone)]
struct Element {
    name: String,
    attributes: Vec<(String, String)>,
    children: Vec<Element>,
}

impl Element {
    fn from_node(node: roxmltree::Node<'_, '_>) -> Self {
        Self {
            name: node.tag_name().name().to_string(),
            attributes: node
                .attributes()
                .map(|a| (a.name().to_string(), a.value().to_string()))
                .collect(),
            children: node
                .children()
                .filter(|c| c.is_element())
                .map(Element::from_node)
                .collect(),
        }
    }

    fn attr(&self, key: &str) -> Option<&str> {
        self.attributes
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.as_str())
    }

    fn set_attr(&mut self, key: &str, value: String) {
        match self.attributes.iter_mut().find(|(k, _)| k == key) {
            Some((_, v)) => *v = value,
            None => self.attributes.push((key.to_string(), value)),
        }
    }

    fn child(&self, name: &str) -> Option<&Element> {
        self.children.iter().find(|c| c.name == name)
    }

    fn write(&self, out: &mut String, indent: usize) {
        let pad = " ".repeat(indent);
        let _ = write!(out, "{pad}<{}", self.name);
        for (k, v) in &self.attributes {
            let v = v
                .replace('&', "&amp;")
                .replace('"', "&quot;")
                .replace('<', "&lt;");
            let _ = write!(out, " {k}=\"{v}\"");
        }
        if self.children.is_empty() {
            out.push_str("/>\n");
        } else {
            out.push_str(">\n");
            for c in &self.children {
                c.write(out, indent + 2);
            }
            let _ = writeln!(out, "{pad}</{}>", self.name);
        }
    }

    /// Depth-first search for a `body` with this name.
    fn find_body_mut(&mut self, name: &str) -> Option<&mut Element> {
        if self.name == "body" && self.attr("name") == Some(name) {
            return Some(self);
        }
        self.children.iter_mut().find_map(|c| c.find_body_mut(name))
    }
}

fn load(path: &Path) -> Result<Element, ModelError> {
    let text = std::fs::read_to_string(path).map_err(|source| {
        if source.kind() == std::io::ErrorKind::NotFound {
            ModelError::Missing(path.to_path_buf())
        } else {
            ModelError::Read {
                path: path.to_path_buf(),
                source,
            }
        }
    })?;
    let doc = roxmltree::Document::parse(&text).map_err(|source| ModelError::Xml {
        path: path.to_path_buf(),
        source,
    })?;
    Ok(Element::from_node(doc.root_element()))
}

/// Rewrites a robot body tree: FR3 limits, gravity compensation, visual geoms kept or not.
fn adapt_bodies(e: &mut Element, visual: bool) {
    if e.name == "body" {
        e.set_attr("gravcomp", "1".into());
    }
    if e.name == "joint" {
        if let Some(j) = e
            .attr("name")
            .and_then(|n| n.strip_prefix("joint"))
            .and_then(|n| n.parse::<usize>().ok())
        {
            if (1..=7).contains(&j) {
                e.set_attr(
                    "range",
                    format!("{} {}", FR3_Q_MIN_RAD[j - 1], FR3_Q_MAX_RAD[j - 1]),
                );
            }
        }
    }
    e.children.retain(|c| {
        let is_visual_geom = c.name == "geom" && c.attr("group") == Some("1");
        // robosuite's own cameras are not part of our cell.
        // Nor are its visualisation sites (one is a 10 m cylinder).
        (visual || !is_visual_geom) && c.name != "camera" && c.name != "site"
    });
    for c in &mut e.children {
        adapt_bodies(c, visual);
    }
}

/// Mesh, material and texture assets, with absolute file paths; visual-only meshes are
/// dropped when not needed.
fn assets(root: &Element, dir: &Path, used_meshes: &[String]) -> Vec<Element> {
    let Some(asset) = root.child("asset") else {
        return Vec::new();
    };
    asset
        .children
        .iter()
        .filter(|a| {
            a.name != "mesh"
                || a.attr("name")
                    .is_some_and(|n| used_meshes.iter().any(|u| u == n))
        })
        .map(|a| {
            let mut a = a.clone();
            if let Some(file) = a.attr("file") {
                a.set_attr("file", dir.join(file).to_string_lossy().into_owned());
            }
            a
        })
        .collect()
}

fn collect_meshes(e: &Element, out: &mut Vec<String>) {
    if e.name == "geom" {
        if let Some(m) = e.attr("mesh") {
            out.push(m.to_string());
        }
    }
    for c in &e.children {
        collect_meshes(c, out);
    }
}

fn element(name: &str, attributes: &[(&str, String)]) -> Element {
    Element {
        name: name.into(),
        attributes: attributes
            .iter()
            .map(|(k, v)| (k.to_string(), v.clone()))
            .collect(),
        children: Vec::new(),
    }
}

fn rgba(c: [f32; 4]) -> String {
    format!("{} {} {} {}", c[0], c[1], c[2], c[3])
}

/// Bodies of the task's objects, each on a free joint named after the object.
fn object_body(object: &SceneObject) -> Element {
    let mut body = element(
        "body",
        &[
            ("name", object.name.clone()),
            ("pos", fmt3(object.position_m)),
            ("euler", format!("0 0 {}", object.yaw_rad)),
        ],
    );
    body.children
        .push(element("freejoint", &[("name", object.name.clone())]));
    match object.kind {
        ObjectKind::Cube { half_size_m } => {
            body.children.push(element(
                "geom",
                &[
                    ("name", format!("{}_geom", object.name)),
                    ("type", "box".into()),
                    ("size", fmt3([half_size_m; 3])),
                    ("mass", "0.05".into()),
                    ("rgba", rgba(object.rgba)),
                    ("friction", "1.5 0.01 0.001".into()),
                    ("condim", "4".into()),
                ],
            ));
        }
        ObjectKind::Bowl { radius_m, height_m } => {
            let wall = 0.006;
            body.children.push(element(
                "geom",
                &[
                    ("name", format!("{}_bottom", object.name)),
                    ("type", "cylinder".into()),
                    ("size", format!("{radius_m} {}", wall / 2.0)),
                    ("pos", fmt3([0.0, 0.0, wall / 2.0])),
                    ("mass", "0.3".into()),
                    ("rgba", rgba(object.rgba)),
                ],
            ));
            // The rim: 12 thin boxes around the bottom.
            let n = 12;
            let half_len = radius_m * (std::f64::consts::PI / n as f64).tan() + 0.002;
            for k in 0..n {
                let a = k as f64 * std::f64::consts::TAU / n as f64;
                body.children.push(element(
                    "geom",
                    &[
                        ("name", format!("{}_wall{k}", object.name)),
                        ("type", "box".into()),
                        ("size", fmt3([wall / 2.0, half_len, height_m / 2.0])),
                        (
                            "pos",
                            fmt3([radius_m * a.cos(), radius_m * a.sin(), height_m / 2.0]),
                        ),
                        ("euler", format!("0 0 {a}")),
                        ("mass", "0.02".into()),
                        ("rgba", rgba(object.rgba)),
                    ],
                ));
            }
        }
    }
    body
}

/// Composes the scene's MJCF text.
pub fn scene_xml(spec: &SceneSpec) -> Result<String, ModelError> {
    let robot_dir = spec.panda_dir.join("robots/panda");
    let gripper_dir = spec.panda_dir.join("grippers");
    let robot_path = robot_dir.join("robot.xml");
    let gripper_path = gripper_dir.join("panda_gripper.xml");
    let robot = load(&robot_path)?;
    let gripper = load(&gripper_path)?;

    let layout = |path: &Path, message: &str| ModelError::Layout {
        path: path.to_path_buf(),
        message: message.into(),
    };
    let mut arm = robot
        .child("worldbody")
        .and_then(|w| w.child("body"))
        .cloned()
        .ok_or_else(|| layout(&robot_path, "no <worldbody><body> (the arm)"))?;
    let mut hand = gripper
        .child("worldbody")
        .and_then(|w| w.child("body"))
        .cloned()
        .ok_or_else(|| layout(&gripper_path, "no <worldbody><body> (the gripper)"))?;

    adapt_bodies(&mut arm, spec.visual_meshes);
    adapt_bodies(&mut hand, spec.visual_meshes);
    let (eye, r) = wrist_camera_in_gripper_body(spec.wrist_mount);
    hand.children.push(element(
        "camera",
        &[
            ("name", spec.wrist.name.clone()),
            ("pos", fmt3([eye.x, eye.y, eye.z])),
            (
                "xyaxes",
                mjcf_xyaxes(&r).map(|v| format!("{v:.6}")).join(" "),
            ),
            ("fovy", format!("{}", spec.wrist.fovy_deg)),
        ],
    ));
    let right_hand = arm
        .find_body_mut("right_hand")
        .ok_or_else(|| layout(&robot_path, "no body named right_hand"))?;
    right_hand.children.push(hand);

    let mut meshes = Vec::new();
    collect_meshes(&arm, &mut meshes);
    let mut asset = element("asset", &[]);
    asset.children.extend(assets(&robot, &robot_dir, &meshes));
    asset
        .children
        .extend(assets(&gripper, &gripper_dir, &meshes));

    let max_w = spec.front.width_px.max(spec.wrist.width_px);
    let max_h = spec.front.height_px.max(spec.wrist.height_px);
    let front_rot = spec.base_from_front_optical.rotation.to_rotation_matrix();
    let front_pos = spec.base_from_front_optical.translation.vector;

    let mut out = String::new();
    let _ = writeln!(out, "<mujoco model=\"fr3_cell\">");
    let _ = writeln!(out, "  <compiler angle=\"radian\" autolimits=\"true\"/>");
    let _ = writeln!(
        out,
        "  <option timestep=\"{}\" integrator=\"implicitfast\" cone=\"elliptic\" impratio=\"10\"/>",
        spec.timestep_s
    );
    let _ = writeln!(
        out,
        "  <visual>\n    <global offwidth=\"{max_w}\" offheight=\"{max_h}\"/>\n    <quality shadowsize=\"0\" \
         offsamples=\"0\"/>\n    <map znear=\"0.01\" zfar=\"50\"/>\n    <headlight ambient=\"0.35 0.35 0.35\" \
         diffuse=\"0.45 0.45 0.45\" specular=\"0.1 0.1 0.1\"/>\n  </visual>"
    );
    asset.write(&mut out, 2);
    let _ = writeln!(out, "  <worldbody>");
    let _ = writeln!(
        out,
        "    <light name=\"top\" pos=\"0.5 0 2.0\" dir=\"0 0 -1\" directional=\"true\" castshadow=\"false\" \
         diffuse=\"0.5 0.5 0.5\"/>"
    );
    // The table top is z = 0 with the robot base at the origin.
    let _ = writeln!(
        out,
        "    <geom name=\"table\" type=\"box\" pos=\"0.25 0 -0.02\" size=\"0.95 0.8 0.02\" rgba=\"{}\" \
         friction=\"1 0.005 0.0001\"/>",
        rgba(spec.table_rgba)
    );
    let _ = writeln!(
        out,
        "    <camera name=\"{}\" pos=\"{}\" xyaxes=\"{}\" fovy=\"{}\"/>",
        spec.front.name,
        fmt3([front_pos.x, front_pos.y, front_pos.z]),
        mjcf_xyaxes(&front_rot).map(|v| format!("{v:.6}")).join(" "),
        spec.front.fovy_deg
    );
    arm.write(&mut out, 4);
    for object in &spec.objects {
        object_body(object).write(&mut out, 4);
    }
    let _ = writeln!(out, "  </worldbody>");
    let _ = writeln!(out, "  <actuator>");
    for j in 0..7 {
        let kp = ARM_KP[j];
        let _ = writeln!(
            out,
            "    <position name=\"arm{}\" joint=\"joint{}\" kp=\"{kp}\" kv=\"{}\" forcerange=\"{} {}\" ctrlrange=\"{} {}\"/>",
            j + 1,
            j + 1,
            kp / 10.0,
            -ARM_TORQUE_NM[j],
            ARM_TORQUE_NM[j],
            FR3_Q_MIN_RAD[j],
            FR3_Q_MAX_RAD[j]
        );
    }
    for (k, (lo, hi)) in [(0.0, 0.04), (-0.04, 0.0)].iter().enumerate() {
        let _ = writeln!(
            out,
            "    <position name=\"finger{}\" joint=\"finger_joint{}\" kp=\"2000\" kv=\"40\" forcerange=\"-40 40\" ctrlrange=\"{lo} {hi}\"/>",
            k + 1,
            k + 1
        );
    }
    let _ = writeln!(out, "  </actuator>");
    let _ = writeln!(out, "</mujoco>");
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn look_at_gives_a_right_handed_optical_frame() {
        let r = optical_look_at(
            Point3::new(1.3, 0.0, 0.9),
            Point3::new(0.5, 0.0, 0.0),
            Vector3::z(),
        );
        let m = r.matrix();
        // Looking toward −x and down; image x (right) is the robot's −y… seen from the front,
        // the camera's right is the base frame's +y.
        assert!(m[(0, 2)] < 0.0 && m[(2, 2)] < 0.0);
        assert!((m.determinant() - 1.0).abs() < 1e-9);
        assert!(m[(1, 0)] > 0.99);
    }

    #[test]
    fn xyaxes_flip_y_and_keep_x() {
        let r = Rotation3::identity();
        assert_eq!(mjcf_xyaxes(&r), [1.0, 0.0, 0.0, 0.0, -1.0, 0.0]);
    }
}
