//! The subcommand tree. Doc comments are the `--help` text.

mod bag;
mod bag_dds;
mod bench;
mod bench_all;
mod bench_dds;
mod bench_ingest;
mod bench_ingest_node;
mod bench_planner;
mod bench_policy;
mod bench_policy_node;
mod bench_sim;
mod dataset;
mod eval;
mod eval_compare;
mod eval_report;
mod eval_twin;
mod eval_video;
mod export;
mod nodes;
mod plan;
mod replay;
mod sample;
mod sim;
mod stats;
mod topdown;
mod topic;
mod train;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// VLM-TDP: VLM-guided trajectory-conditioned diffusion policy for the Franka FR3.
///
/// The whole workflow in one tool: record demonstrations in the twin (`tdp sim record`)
/// or on the robot (`tdp bag record`), look at them (`tdp bag`, `tdp dataset`), train
/// (`tdp train`), evaluate in the twin or offline (`tdp eval`), check it on a robot
/// recording before it drives the robot (`tdp replay`), ship (`tdp export`);
/// plan one instruction without DDS (`tdp plan`, `tdp topdown`), talk to a live graph
/// (`tdp topic`) and measure against yardsticks (`tdp bench`). The nodes themselves are
/// the binaries camera_ingest, vlm_planner, tdp_policy and franka_sim.
/// Run `tdp <command> --help` for details.
#[derive(Debug, Parser)]
#[command(name = "tdp", version, propagate_version = true)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Inspect, print and cut rosbag2 MCAP recordings (bare .mcap or bag directory).
    #[command(subcommand)]
    Bag(bag::BagCommand),
    /// Topics on the live ROS graph: list, echo, hz, pub (run inside netns-run here).
    #[command(subcommand)]
    Topic(topic::TopicCommand),
    /// Render the planner's top-down view and height map of a recorded frame as PNGs.
    Topdown(topdown::TopDownArgs),
    /// One planning pass without DDS: instruction + recorded frame -> sub-tasks, voxel
    /// trajectories and the annotated prompt images (VLM, recorded answers, or oracle).
    Plan(plan::PlanArgs),
    /// The MuJoCo digital twin without DDS: record expert demonstrations, montages.
    #[command(subcommand)]
    Sim(sim::SimCommand),
    /// Train the TDP (or DP) policy on demonstration bags; resumable run directories.
    Train(train::TrainArgs),
    /// Look at a demonstration dataset: episodes, sub-tasks, voxel paths.
    #[command(subcommand)]
    Dataset(dataset::DatasetCommand),
    /// Evaluate a trained policy: closed-loop success in the twin over DDS, per sub-task
    /// like the paper's tables (`tdp eval --task T --run RUN`), or open-loop action error
    /// on recorded demonstrations (`tdp eval offline`).
    Eval(eval::EvalArgs),
    /// Check a checkpoint on a recording before it drives the robot: the bag played
    /// through camera_ingest, the planner and tdp_policy in preview (it commands
    /// nothing); what it would have sent is recorded and summarised.
    Replay(replay::ReplayArgs),
    /// Copy a run's deployable files (EMA weights as float16, normaliser, config) into a
    /// small folder to ship or put on the robot PC.
    Export(export::ExportArgs),
    /// Benchmarks that compare us with a reference implementation on this machine.
    #[command(subcommand)]
    Bench(bench::BenchCommand),
}

pub fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
        Command::Bag(c) => bag::run(c),
        Command::Topic(c) => topic::run(c),
        Command::Topdown(a) => topdown::run(a),
        Command::Plan(a) => plan::run(a),
        Command::Sim(c) => sim::run(c),
        Command::Train(a) => train::run(a),
        Command::Dataset(c) => dataset::run(c),
        Command::Eval(a) => eval::run(a),
        Command::Replay(a) => replay::run(a),
        Command::Export(a) => export::run(a),
        Command::Bench(c) => bench::run(c),
    }
}
