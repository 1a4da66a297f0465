//! `tdp sim` links MuJoCo (through franka_sim): bake an rpath to its library so `tdp`
//! runs without `LD_LIBRARY_PATH` (the directory comes from `launch_scripts/env.sh`).
fn main() {
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    if let Ok(dir) = std::env::var("MUJOCO_DYNAMIC_LINK_DIR") {
        println!("cargo::rustc-link-arg-bins=-Wl,-rpath,{dir}");
    }
}
