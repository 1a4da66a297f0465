//! Measures the scripted expert's success rate on one task: runs the expert through
//! episodes of seeds `0..N` in the twin (no cameras rendered, no bags written) and prints
//! each episode's outcome and the total.
//!
//! ```text
//! cargo run --release -p franka_sim --example expert_rate -- stack2 20
//! ```
//!
//! Arguments: the task (`stack1`, `stack2`, `stack4`, `bowl1`, `bowl2`, `bowl3`), the
//! number of seeds (default 20) and the first seed (default 0). Uses the embedded
//! `config/franka_sim.yaml` (physics timestep, default variations). With
//! `EXPERT_RATE_VERBOSE=1` a failed episode also prints where each object ended.

use franka_sim::cell::{fr3_joint_names, Cell};
use franka_sim::config::SimConfig;
use franka_sim::demo::run_expert_episode;
use franka_sim::sim::Sim;
use franka_sim::tasks::{Episode, TaskKind};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let usage = "usage: expert_rate TASK [SEEDS=20] [FIRST_SEED=0]";
    let task: TaskKind = args
        .first()
        .ok_or_else(|| anyhow::anyhow!("{usage}"))?
        .parse()
        .map_err(|e: String| anyhow::anyhow!("{e}\n{usage}"))?;
    let parse = |i: usize, default: u64| -> anyhow::Result<u64> {
        args.get(i).map_or(Ok(default), |s| {
            s.parse()
                .map_err(|_| anyhow::anyhow!("{s:?} is not a number\n{usage}"))
        })
    };
    let seeds = parse(1, 20)?;
    let first = parse(2, 0)?;
    let verbose = std::env::var_os("EXPERT_RATE_VERBOSE").is_some();
    let mut config = SimConfig::load(None)?;
    // Cameras are built with the scene but never rendered here; keep them tiny.
    for (w, h) in [
        (
            &mut config.cameras.front.width_px,
            &mut config.cameras.front.height_px,
        ),
        (
            &mut config.cameras.wrist.width_px,
            &mut config.cameras.wrist.height_px,
        ),
    ] {
        (*w, *h) = (64, 48);
    }
    let mut cell: Option<Cell> = None;
    let mut successes = 0;
    let started = std::time::Instant::now();
    for seed in first..first + seeds {
        let episode = Episode::generate(task, seed, &config.variations);
        match cell.as_mut() {
            Some(c) => c.reset(episode),
            None => {
                cell = Some(Cell::new(
                    Sim::new(&config.scene(&episode))?,
                    episode,
                    fr3_joint_names(&config.joint_prefix),
                ))
            }
        }
        let cell = cell.as_mut().expect("built above");
        let outcome = run_expert_episode(cell, 0.1, config.expert, |_, _, _| Ok(()))?;
        if outcome.success {
            successes += 1;
        } else if verbose {
            for (object, state) in cell.episode.objects.iter().zip(cell.sim.object_states()) {
                let p = state.position_m;
                println!(
                    "    {:8} at ({:.3}, {:.3}, {:.3})",
                    object.name, p.x, p.y, p.z
                );
            }
        }
        println!(
            "seed {seed:3}: {} in {:5.1} s sim{}",
            if outcome.success { "ok  " } else { "FAIL" },
            outcome.duration_s,
            outcome
                .failure
                .map(|f| format!(" ({f})"))
                .unwrap_or_default()
        );
    }
    println!(
        "{task}: {successes}/{seeds} succeeded ({:.1} s wall)",
        started.elapsed().as_secs_f64()
    );
    Ok(())
}
