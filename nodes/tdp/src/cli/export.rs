//! `tdp export`: a run's deployable files in a small folder.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::Args;
use tdp_model::checkpoint::{export_run, RunDir, WeightPrecision};

/// Copies what the policy needs from a `tdp train` run -- config.yaml, run.json,
/// normalizer.json, loss.png and the EMA weights as float16 (half the size; loaded into
/// the float32 network) -- into OUT, to ship with a repository or copy to the robot PC.
/// tdp_policy, `tdp eval` and `tdp bench policy` take OUT like a run directory; training
/// cannot resume from it (no optimiser state, no raw weights).
#[derive(Debug, Args)]
pub struct ExportArgs {
    /// The `tdp train` run directory.
    run: PathBuf,
    /// Where to write (created; files there are replaced).
    #[arg(long)]
    out: PathBuf,
}

pub fn run(a: ExportArgs) -> anyhow::Result<ExitCode> {
    let src = RunDir::new(&a.run);
    // Only a run the policy can load is worth exporting.
    src.load_config()
        .with_context(|| format!("{}: not a loadable `tdp train` run", a.run.display()))?;
    let bytes = export_run(&src, &RunDir::new(&a.out), WeightPrecision::Float16)?;
    println!(
        "exported {} -> {} (EMA weights as float16: {:.1} MB)",
        a.run.display(),
        a.out.display(),
        bytes as f64 / 1e6
    );
    Ok(ExitCode::SUCCESS)
}
