//! Bakes an rpath to MuJoCo's library (from `MUJOCO_DYNAMIC_LINK_DIR`, set by
//! `launch_scripts/env.sh`) into our binaries, so they run without `LD_LIBRARY_PATH`.
fn main() {
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    if let Ok(dir) = std::env::var("MUJOCO_DYNAMIC_LINK_DIR") {
        println!("cargo::rustc-link-arg-bins=-Wl,-rpath,{dir}");
    }
}
