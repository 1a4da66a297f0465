//! `tdp_policy`: observations → TDP/DP action chunks → safe JointTrajectory messages for
//! franka_ros2's JointTrajectoryController and goals for franka_gripper.
//!
//! - [`config`]: `config/tdp_policy.yaml` (layered: defaults, file, `-p` overrides).
//! - [`inputs`]: joint states mapped by name and checked; stamped histories.
//! - [`command`]: a chunk → the trajectory to send, with the safety rules and the
//!   hand-over between chunks; [`command::Refusal`] says why nothing was sent.
//! - [`gripper`]: the predicted width channel → grasp / move goals, one at a time.
//! - [`engine`]: the whole loop without DDS (inputs in, outputs out), driven by tests.
//! - [`node`]: the DDS shell.
//! - [`synthetic`]: stand-in robot inputs for benchmarks and tests.

pub mod command;
pub mod config;
pub mod engine;
pub mod gripper;
pub mod inputs;
pub mod node;
pub mod synthetic;

pub use config::{PolicyNodeConfig, Validated};
pub use engine::{Engine, Input, Output};
