//! `franka_sim`: a MuJoCo digital twin of the FR3 + RealSense cell.
//!
//! - [`model`]: the scene's MJCF, composed from robosuite's Panda files (extracted by
//!   `launch_scripts/setup.sh`) and the task's objects.
//! - [`sim`]: physics, servos, ground truth and the two cameras.
//! - [`controller`]: the JointTrajectoryController's semantics.
//! - [`audit`]: the controller's commanded motion checked against the limits.
//! - [`gripper`]: the franka_gripper node's move/grasp/homing behaviour.
//! - [`tasks`]: randomised episodes, gripper-delimited sub-tasks and success tests.
//! - [`cell`]: all of the above stepped together; what the node and the recorder drive.
//! - [`expert`], [`demo`]: the scripted expert (IK to waypoints at 10 Hz) and its runner.
//! - [`driver`]: the real drivers' messages built from the twin's state.
//! - [`record`]: demonstration bags (`tdp sim record`).
//! - [`config`]: the config file (`config/franka_sim.yaml`).
//! - [`node`]: the DDS node (the `franka_sim` binary).

pub mod audit;
pub mod cell;
pub mod config;
pub mod controller;
pub mod demo;
pub mod driver;
pub mod expert;
pub mod gripper;
pub mod lockstep;
pub mod model;
pub mod node;
pub mod record;
pub mod sim;
pub mod tasks;
