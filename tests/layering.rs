//! The crate layering the README states, checked on the dependency graph cargo resolves
//! for each crate on its own (`cargo tree -p`, normal dependencies, features as that crate
//! needs them):
//!
//! msgs → core crates (no DDS below the node runtime) → node libraries (never depending on
//! each other) → the node binaries and the `tdp` CLI.

use std::collections::BTreeSet;
use std::process::Command;

/// Crates that must build without the DDS stack: the network, the data pipeline and the
/// maths the nodes share.
const DDS_FREE: &[&str] = &[
    "tdp_msgs",
    "ros2msg",
    "tdp_config",
    "tdp_rosbag",
    "tdp_geometry",
    "tdp_vision",
    "tdp_demo",
    "tdp_model",
];
/// What "the DDS stack" is.
const DDS_CRATES: &[&str] = &["rustdds", "ros2-client", "tokio", "tdp_node"];
/// The node libraries; each binary is a thin shell over one of them.
const NODE_LIBRARIES: &[&str] = &["camera_ingest", "vlm_planner", "franka_sim", "tdp_policy"];

/// Every package in `krate`'s normal dependency tree (itself included).
fn dependency_closure(krate: &str) -> BTreeSet<String> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = Command::new(cargo)
        .args([
            "tree",
            "--offline",
            "-e",
            "normal",
            "--prefix",
            "none",
            "-p",
            krate,
        ])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("cargo runs");
    assert!(
        out.status.success(),
        "cargo tree -p {krate}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout)
        .expect("cargo tree prints UTF-8")
        .lines()
        .filter_map(|l| l.split_whitespace().next())
        .map(str::to_string)
        .collect()
}

#[test]
fn the_network_and_the_data_pipeline_build_without_dds() {
    for krate in DDS_FREE {
        let closure = dependency_closure(krate);
        assert!(closure.contains(*krate), "{krate} is not in its own tree");
        let dds: Vec<_> = DDS_CRATES
            .iter()
            .filter(|d| closure.contains(**d))
            .collect();
        assert!(dds.is_empty(), "{krate} depends on {dds:?}");
        let nodes: Vec<_> = NODE_LIBRARIES
            .iter()
            .filter(|n| closure.contains(**n))
            .collect();
        assert!(
            nodes.is_empty(),
            "{krate} (a core crate) depends on node {nodes:?}"
        );
    }
}

#[test]
fn node_libraries_never_depend_on_each_other() {
    for krate in NODE_LIBRARIES {
        let closure = dependency_closure(krate);
        let others: Vec<_> = NODE_LIBRARIES
            .iter()
            .filter(|n| *n != krate && closure.contains(**n))
            .collect();
        assert!(others.is_empty(), "{krate} depends on {others:?}");
    }
}
