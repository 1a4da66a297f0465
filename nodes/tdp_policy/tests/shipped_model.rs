//! The main job's policy, shipped in git (`models/stack1_tdp_cpu`): it loads into the node
//! as a checkpoint, and it stays small enough to live in the repository.

use std::path::Path;
use std::process::Command;

#[test]
fn the_shipped_policy_loads_and_stays_a_few_mb() {
    let model = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/stack1_tdp_cpu");
    let out = Command::new(env!("CARGO_BIN_EXE_tdp_policy"))
        .arg("--check")
        .arg("--checkpoint")
        .arg(&model)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && text.contains("loads (tdp, 10 Hz)"),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let bytes: u64 = std::fs::read_dir(&model)
        .unwrap()
        .map(|e| e.unwrap().metadata().unwrap().len())
        .sum();
    assert!(
        bytes < 5_000_000,
        "models/stack1_tdp_cpu is {bytes} bytes: a model in git stays a few MB"
    );
}
