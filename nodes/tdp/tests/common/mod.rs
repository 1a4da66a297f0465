//! Helpers shared by the `tdp` command's tests: paths, the venv's Python, running tools.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .canonicalize()
        .expect("repo root exists")
}

/// `../shared` beside the checkout (override with `TDP_SHARED`).
pub fn shared_dir() -> PathBuf {
    std::env::var_os("TDP_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|| repo_root().join("../shared"))
}

pub fn external_bags() -> Vec<PathBuf> {
    let dir = shared_dir().join("external-bags");
    let mut bags: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| {
            panic!(
                "{}: {e} (the external bags must be beside the checkout)",
                dir.display()
            )
        })
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .collect();
    bags.sort();
    assert!(!bags.is_empty(), "no bags in {}", dir.display());
    bags
}

pub fn python() -> PathBuf {
    std::env::var_os("TDP_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| repo_root().join(".venv/bin/python"))
}

pub fn tdp(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_tdp"))
        .args(args)
        .output()
        .expect("tdp runs")
}

pub fn tdp_ok(args: &[&str]) -> String {
    let out = tdp(args);
    assert!(
        out.status.success(),
        "tdp {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("utf-8 output")
}

/// Runs a peer script from `tests/peers/` with the venv's Python.
pub fn peer(script: &str, args: &[&str]) -> String {
    let path = repo_root().join("tests/peers").join(script);
    let out = Command::new(python())
        .arg(&path)
        .args(args)
        .output()
        .unwrap_or_else(|e| {
            panic!(
                "cannot run {} (run launch_scripts/setup.sh first): {e}",
                python().display()
            )
        });
    assert!(
        out.status.success(),
        "{script} {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("utf-8 output")
}

pub fn json_lines(text: &str) -> Vec<serde_json::Value> {
    text.lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| serde_json::from_str(l).expect("JSON line"))
        .collect()
}
