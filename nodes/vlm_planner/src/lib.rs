//! The planner of VLM-TDP: an instruction becomes gripper-delimited sub-tasks, and each
//! sub-task a path of (cell, level) voxels on the workspace grid, from any
//! OpenAI-compatible VLM, from recorded answers, or from an oracle.
//!
//! - [`config`]: `config/vlm_planner.yaml` and the prompt templates.
//! - [`client`]: the Chat Completions client (retries, backoff, refusals, truncation).
//! - [`annotate`]: the prompt image (grid, cell ids, legend, gripper ring) and PNGs.
//! - [`answer`]: answer schemas, validation (ranges, continuity, start) and voting.
//! - [`cache`]: record/replay of request/response pairs by content hash.
//! - [`planner`]: decomposition and trajectory passes with one re-ask on a bad answer.
//! - [`publish`]: plans and paths as `tdp_msgs` / visualization messages.
//! - [`sequence`]: gripper events from finger widths, and a plan's progress.
//! - [`node`]: the DDS shell; [`oracle`]: the twin's ground truth relayed (mode oracle).
//! - [`scripted`]: a local server speaking the protocol from a script (tests, demos).

pub mod annotate;
pub mod answer;
pub mod cache;
pub mod client;
pub mod config;
pub mod node;
pub mod oracle;
pub mod planner;
pub mod publish;
pub mod scripted;
pub mod sequence;

pub use answer::{GripperEvent, SubTaskSpec};
pub use planner::{Backend, Plan, PlanError, Planner, Trajectory, View};
