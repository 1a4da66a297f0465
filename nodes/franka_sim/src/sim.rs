//! The physics: one MuJoCo model and data, the arm's and gripper's servos, ground truth,
//! and the two cameras. Everything here is in the robot base frame (`fr3_link0`), SI units.

use std::rc::Rc;

use mujoco_rs::prelude::*;
use mujoco_rs::renderer::MjRenderer;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use crate::model::{scene_xml, ModelError, SceneSpec};
use crate::tasks::{Episode, ObjectState};

/// Errors of the twin.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error("MuJoCo could not load the scene: {0}")]
    Load(String),
    #[error("the scene has no {kind} named {name:?}")]
    Missing { kind: &'static str, name: String },
    #[error(
        "offscreen rendering failed ({0}); headless rendering needs EGL (Debian packages libegl1, \
         libegl-mesa0, libgl1-mesa-dri; launch_scripts/setup.sh installs them) and MUJOCO_GL=egl"
    )]
    Render(String),
}

/// One rendered camera frame.
#[derive(Debug, Clone)]
pub struct Frame {
    pub width_px: u32,
    pub height_px: u32,
    /// Row-major rgb8.
    pub rgb: Vec<u8>,
    /// Row-major z-depth [m] (only for cameras with depth).
    pub depth_m: Option<Vec<f32>>,
}

struct Camera {
    renderer: MjRenderer,
    width_px: u32,
    height_px: u32,
    depth: bool,
}

impl Camera {
    fn new(
        model: &MjModel,
        name: &str,
        width_px: u32,
        height_px: u32,
        depth: bool,
    ) -> Result<Self, SimError> {
        let id = model
            .name_to_id(MjtObjBase::mjOBJ_CAMERA, name)
            .ok_or_else(|| SimError::Missing {
                kind: "camera",
                name: name.into(),
            })?;
        let renderer = MjRenderer::builder()
            .width(width_px)
            .height(height_px)
            .rgb(true)
            .depth(depth)
            .camera(MjvCamera::new_fixed(id))
            .build(model)
            .map_err(|e| SimError::Render(format!("{e:?}")))?;
        Ok(Self {
            renderer,
            width_px,
            height_px,
            depth,
        })
    }

    fn render(&mut self, data: &mut MjData<Rc<MjModel>>) -> Result<Frame, SimError> {
        self.renderer
            .sync_data(data)
            .map_err(|e| SimError::Render(format!("{e:?}")))?;
        self.renderer
            .render()
            .map_err(|e| SimError::Render(format!("{e:?}")))?;
        Ok(Frame {
            width_px: self.width_px,
            height_px: self.height_px,
            rgb: self
                .renderer
                .rgb_flat()
                .map(<[u8]>::to_vec)
                .unwrap_or_default(),
            depth_m: if self.depth {
                self.renderer.depth_flat().map(<[f32]>::to_vec)
            } else {
                None
            },
        })
    }
}

fn id(model: &MjModel, kind: MjtObjBase, name: &str) -> Result<usize, SimError> {
    let label = match kind {
        MjtObjBase::mjOBJ_JOINT => "joint",
        MjtObjBase::mjOBJ_ACTUATOR => "actuator",
        MjtObjBase::mjOBJ_GEOM => "geom",
        MjtObjBase::mjOBJ_BODY => "body",
        MjtObjBase::mjOBJ_SITE => "site",
        _ => "object",
    };
    model
        .name_to_id(kind, name)
        .ok_or_else(|| SimError::Missing {
            kind: label,
            name: name.into(),
        })
}

fn int_at(ptr: *const i32, i: usize) -> usize {
    // SAFETY: callers index arrays of the model's own sizes with ids MuJoCo gave them.
    unsafe { *ptr.add(i) as usize }
}

/// The twin's physics and cameras.
pub struct Sim {
    data: MjData<Rc<MjModel>>,
    arm_qpos: [usize; 7],
    arm_dof: [usize; 7],
    arm_ctrl: [usize; 7],
    finger_qpos: [usize; 2],
    finger_ctrl: [usize; 2],
    finger_pads: [usize; 2],
    /// Per object: qpos address of its free joint, its body id and its geoms.
    objects: Vec<(usize, usize, Vec<usize>)>,
    hand_body: usize,
    front: Camera,
    wrist: Camera,
    timestep_s: f64,
}

impl Sim {
    /// Builds the scene for `spec` (which fixes the objects of the task) and loads it.
    pub fn new(spec: &SceneSpec) -> Result<Self, SimError> {
        let xml = scene_xml(spec)?;
        let model =
            Rc::new(MjModel::from_xml_string(&xml).map_err(|e| SimError::Load(format!("{e:?}")))?);
        let m = model.ffi();
        let mut arm_qpos = [0; 7];
        let mut arm_dof = [0; 7];
        let mut arm_ctrl = [0; 7];
        for j in 0..7 {
            let jid = id(&model, MjtObjBase::mjOBJ_JOINT, &format!("joint{}", j + 1))?;
            arm_qpos[j] = int_at(m.jnt_qposadr, jid);
            arm_dof[j] = int_at(m.jnt_dofadr, jid);
            arm_ctrl[j] = id(&model, MjtObjBase::mjOBJ_ACTUATOR, &format!("arm{}", j + 1))?;
        }
        let mut finger_qpos = [0; 2];
        let mut finger_ctrl = [0; 2];
        for k in 0..2 {
            let jid = id(
                &model,
                MjtObjBase::mjOBJ_JOINT,
                &format!("finger_joint{}", k + 1),
            )?;
            finger_qpos[k] = int_at(m.jnt_qposadr, jid);
            finger_ctrl[k] = id(
                &model,
                MjtObjBase::mjOBJ_ACTUATOR,
                &format!("finger{}", k + 1),
            )?;
        }
        let finger_pads = [
            id(&model, MjtObjBase::mjOBJ_GEOM, "finger1_pad_collision")?,
            id(&model, MjtObjBase::mjOBJ_GEOM, "finger2_pad_collision")?,
        ];
        let mut objects = Vec::new();
        for object in &spec.objects {
            let jid = id(&model, MjtObjBase::mjOBJ_JOINT, &object.name)?;
            let body = id(&model, MjtObjBase::mjOBJ_BODY, &object.name)?;
            let geoms = (0..m.ngeom as usize)
                .filter(|&g| int_at(m.geom_bodyid, g) == body)
                .collect();
            objects.push((int_at(m.jnt_qposadr, jid), body, geoms));
        }
        let hand_body = id(&model, MjtObjBase::mjOBJ_BODY, "right_gripper")?;
        let front = Camera::new(
            &model,
            &spec.front.name,
            spec.front.width_px,
            spec.front.height_px,
            true,
        )?;
        let wrist = Camera::new(
            &model,
            &spec.wrist.name,
            spec.wrist.width_px,
            spec.wrist.height_px,
            false,
        )?;
        let data = MjData::new(model);
        Ok(Self {
            data,
            arm_qpos,
            arm_dof,
            arm_ctrl,
            finger_qpos,
            finger_ctrl,
            finger_pads,
            objects,
            hand_body,
            front,
            wrist,
            timestep_s: spec.timestep_s,
        })
    }

    pub fn timestep_s(&self) -> f64 {
        self.timestep_s
    }

    /// Simulated time since the last reset [s].
    pub fn time_s(&self) -> f64 {
        self.data.ffi().time
    }

    /// Puts the arm at `q_rad` (at rest, servos holding it), the gripper open and the
    /// objects at the episode's initial poses.
    pub fn reset(&mut self, episode: &Episode, q_rad: &[f64; 7]) {
        self.data.reset();
        let qpos = self.data.qpos_mut();
        for j in 0..7 {
            qpos[self.arm_qpos[j]] = q_rad[j];
        }
        qpos[self.finger_qpos[0]] = 0.04;
        qpos[self.finger_qpos[1]] = -0.04;
        for (object, (adr, _, _)) in episode.objects.iter().zip(&self.objects) {
            let q = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), object.yaw_rad);
            qpos[*adr..*adr + 3].copy_from_slice(&object.position_m);
            qpos[*adr + 3..*adr + 7].copy_from_slice(&[q.w, q.i, q.j, q.k]);
        }
        self.set_arm_target(q_rad);
        self.set_gripper_target(0.08);
        self.data.forward();
    }

    /// Servo targets for the arm [rad], clamped to the simulated (FR3) limits by MuJoCo's
    /// control range.
    pub fn set_arm_target(&mut self, q_rad: &[f64; 7]) {
        let ctrl = self.data.ctrl_mut();
        for j in 0..7 {
            ctrl[self.arm_ctrl[j]] = q_rad[j];
        }
    }

    /// Finger servo target as a gripper width [m] (each finger moves width / 2).
    pub fn set_gripper_target(&mut self, width_m: f64) {
        let half = (width_m / 2.0).clamp(0.0, 0.04);
        let ctrl = self.data.ctrl_mut();
        ctrl[self.finger_ctrl[0]] = half;
        ctrl[self.finger_ctrl[1]] = -half;
    }

    /// Advances the physics by one timestep.
    pub fn step(&mut self) {
        self.data.step();
    }

    pub fn arm_positions_rad(&self) -> [f64; 7] {
        let qpos = self.data.qpos();
        std::array::from_fn(|j| qpos[self.arm_qpos[j]])
    }

    pub fn arm_velocities_rad_s(&self) -> [f64; 7] {
        let qvel = self.data.qvel();
        std::array::from_fn(|j| qvel[self.arm_dof[j]])
    }

    /// Joint torques the servos apply [N·m] (what the real robot's `effort` reports, minus
    /// gravity, which the twin compensates like Franka's controller).
    pub fn arm_efforts_nm(&self) -> [f64; 7] {
        let force = self.data.actuator_force();
        std::array::from_fn(|j| force[self.arm_ctrl[j]])
    }

    /// Each finger's opening [m] (FR3 reports width / 2 per finger).
    pub fn finger_positions_m(&self) -> [f64; 2] {
        let qpos = self.data.qpos();
        [qpos[self.finger_qpos[0]], -qpos[self.finger_qpos[1]]]
    }

    pub fn gripper_width_m(&self) -> f64 {
        let [a, b] = self.finger_positions_m();
        a + b
    }

    /// Ground-truth object poses, in the order of the episode's objects.
    pub fn object_states(&self) -> Vec<ObjectState> {
        let qpos = self.data.qpos();
        self.objects
            .iter()
            .map(|(adr, _, _)| ObjectState {
                position_m: Vector3::new(qpos[*adr], qpos[*adr + 1], qpos[*adr + 2]),
                orientation: UnitQuaternion::from_quaternion(Quaternion::new(
                    qpos[*adr + 3],
                    qpos[*adr + 4],
                    qpos[*adr + 5],
                    qpos[*adr + 6],
                )),
            })
            .collect()
    }

    /// The object both finger pads touch, if any: what the gripper holds.
    pub fn held_object(&self) -> Option<usize> {
        let contacts = self.data.contact();
        let touching = |pad: usize, geoms: &[usize]| {
            contacts.iter().any(|c| {
                let (a, b) = (c.geom[0] as usize, c.geom[1] as usize);
                (a == pad && geoms.contains(&b)) || (b == pad && geoms.contains(&a))
            })
        };
        self.objects.iter().position(|(_, _, geoms)| {
            touching(self.finger_pads[0], geoms) && touching(self.finger_pads[1], geoms)
        })
    }

    /// Position of the gripper body (`fr3_hand`-like) [m], for tests.
    pub fn hand_position_m(&self) -> Vector3<f64> {
        let p = self.data.xpos()[self.hand_body];
        Vector3::new(p[0], p[1], p[2])
    }

    /// Renders the front camera: rgb8 + z-depth [m].
    pub fn render_front(&mut self) -> Result<Frame, SimError> {
        self.front.render(&mut self.data)
    }

    /// Renders the wrist camera: rgb8.
    pub fn render_wrist(&mut self) -> Result<Frame, SimError> {
        self.wrist.render(&mut self.data)
    }
}
