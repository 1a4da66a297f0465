//! Build script of the crates whose binaries load libtorch or MuJoCo (`tdp`, `franka_sim`,
//! `tdp_policy`): bakes an rpath to both libraries (the directories come from
//! `launch_scripts/env.sh`) into the binaries, so they run from a fresh shell without
//! `LD_LIBRARY_PATH`. An rpath to a library a binary does not link is never read.
fn main() {
    for var in ["MUJOCO_DYNAMIC_LINK_DIR", "TDP_TORCH_LIB_DIR"] {
        println!("cargo::rerun-if-env-changed={var}");
        if let Ok(dir) = std::env::var(var) {
            println!("cargo::rustc-link-arg-bins=-Wl,-rpath,{dir}");
        }
    }
}
