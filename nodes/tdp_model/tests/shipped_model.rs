//! The checkpoint the main job ships (`models/stack1_tdp_cpu/`, `launch_scripts/run.sh`)
//! loads strictly into today's network, stays small, and the scene run.sh shows is one
//! it was never trained on.

use std::path::Path;

use tdp_model::checkpoint::{load_json, RunDir, RunInfo};
use tdp_model::{Policy, Variant};

#[test]
fn the_shipped_checkpoint_loads_and_the_main_job_scene_is_held_out() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/stack1_tdp_cpu");
    let run = RunDir::new(&dir);
    let policy = Policy::load(&dir, tch::Device::Cpu)
        .unwrap_or_else(|e| panic!("{}: {e} (re-export it: README \"Results\")", dir.display()));
    assert!(policy.needs_trajectory(), "the main job shows TDP");
    let info: RunInfo = load_json(&run.info()).unwrap();
    assert_eq!(info.variant, Variant::Tdp);
    assert_eq!(info.step, info.total_steps, "a finished training");
    let bytes = std::fs::metadata(run.ema()).unwrap().len();
    assert!(
        bytes < 16_000_000,
        "{bytes} bytes: keep the shipped model small"
    );

    // run.sh's default scene: `seed="${1:-NNN}"`.
    let run_sh = include_str!("../../../launch_scripts/run.sh");
    let seed: u64 = run_sh
        .lines()
        .find_map(|l| l.trim().strip_prefix("seed=\"${1:-"))
        .and_then(|rest| rest.split('}').next())
        .and_then(|s| s.parse().ok())
        .expect("run.sh sets seed=\"${1:-NNN}\"");
    assert!(!info.demo_seeds.is_empty(), "the run names its demo seeds");
    assert!(
        !info.demo_seeds.contains(&seed),
        "run.sh's seed {seed} is a training seed"
    );
}
