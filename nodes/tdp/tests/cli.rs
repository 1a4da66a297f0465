//! The `tdp` command as a user meets it: help, the bundled sample, damaged bags.

mod common;

use common::*;

/// The subcommands a `--help` text lists under "Commands:" (not `help` itself).
fn subcommands(help: &str) -> Vec<String> {
    help.lines()
        .skip_while(|l| !l.starts_with("Commands:"))
        .skip(1)
        .take_while(|l| l.starts_with("  "))
        // A command's line; deeper indents continue a wrapped description.
        .filter(|l| !l.starts_with("   "))
        .filter_map(|l| l.split_whitespace().next())
        .filter(|c| *c != "help")
        .map(str::to_string)
        .collect()
}

#[test]
fn help_answers_for_every_subcommand() {
    // Walk the whole command tree from `tdp --help`: every command and subcommand has
    // a help text with a usage line and a description.
    let mut pending = vec![vec![]];
    let mut seen = 0;
    while let Some(path) = pending.pop() {
        let mut args: Vec<&str> = path.iter().map(String::as_str).collect();
        args.push("--help");
        let out = tdp_ok(&args);
        assert!(out.contains("Usage:"), "{args:?}: {out}");
        assert!(
            out.lines().next().is_some_and(|l| !l.trim().is_empty()),
            "{args:?} has no description: {out}"
        );
        seen += 1;
        for c in subcommands(&out) {
            let mut next = path.clone();
            next.push(c);
            pending.push(next);
        }
    }
    assert!(seen >= 30, "only {seen} commands found");
    assert!(tdp_ok(&["bag", "echo", "--help"]).contains("--json"));
}

#[test]
fn bundled_sample_is_reproducible_and_complete() {
    let dir = tempfile::tempdir().unwrap();
    let fresh = dir.path().join("sample.mcap");
    tdp_ok(&["bag", "sample", fresh.to_str().unwrap()]);
    let bundled = repo_root().join("bags/tdp_sample.mcap");
    assert_eq!(
        std::fs::read(&fresh).unwrap(),
        std::fs::read(&bundled).unwrap(),
        "bags/tdp_sample.mcap is stale: regenerate with `tdp bag sample bags/tdp_sample.mcap --overwrite`"
    );
    let info: serde_json::Value = serde_json::from_str(&tdp_ok(&[
        "bag",
        "info",
        bundled.to_str().unwrap(),
        "--json",
    ]))
    .unwrap();
    let topics: Vec<&str> = info["topics"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["name"].as_str().unwrap())
        .collect();
    for t in [
        "/franka/joint_states",
        "/camera/camera/color/image_raw",
        "/tdp/voxel_trajectory",
        "/tdp/action_chunk",
        "/fr3_arm_controller/joint_trajectory",
    ] {
        assert!(topics.contains(&t), "{t} missing from {topics:?}");
    }
    let echo = tdp_ok(&[
        "bag",
        "echo",
        bundled.to_str().unwrap(),
        "--topic",
        "/tdp/voxel_trajectory",
    ]);
    assert!(
        echo.contains("waypoints:\n- 95\n- 94\n- 93\n") && echo.ends_with("---\n"),
        "{echo}"
    );
}

#[test]
fn echo_on_a_truncated_bag_prints_what_it_can_and_fails() {
    let dir = tempfile::tempdir().unwrap();
    let bundled = std::fs::read(repo_root().join("bags/tdp_sample.mcap")).unwrap();
    let cut = dir.path().join("crashed.mcap");
    std::fs::write(&cut, &bundled[..bundled.len() * 2 / 3]).unwrap();
    let out = tdp(&[
        "bag",
        "echo",
        cut.to_str().unwrap(),
        "--topic",
        "/franka/joint_states",
        "--json",
    ]);
    assert!(!out.status.success());
    let printed = json_lines(&String::from_utf8(out.stdout).unwrap());
    assert!(
        printed.len() > 10 && printed.len() < 100,
        "printed {}",
        printed.len()
    );
    let stderr = String::from_utf8(out.stderr).unwrap();
    assert!(
        stderr.contains("crashed.mcap") && stderr.contains("stopped after"),
        "{stderr}"
    );
    // info agrees on what is readable and says why it stopped.
    let out = tdp(&["bag", "info", cut.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(String::from_utf8(out.stderr)
        .unwrap()
        .contains("before the fault"));
}

#[test]
fn unknown_topic_lists_the_topics_there_are() {
    let bag = repo_root().join("bags/tdp_sample.mcap");
    let out = tdp(&["bag", "echo", bag.to_str().unwrap(), "--topic", "/nope"]);
    assert!(!out.status.success());
    let stderr = String::from_utf8(out.stderr).unwrap();
    assert!(
        stderr.contains("/nope") && stderr.contains("/franka/joint_states"),
        "{stderr}"
    );
}

#[test]
fn our_tools_never_destroy_a_bag() {
    let dir = tempfile::tempdir().unwrap();
    let sample = dir.path().join("sample.mcap");
    let sample_s = sample.to_str().unwrap();
    tdp_ok(&["bag", "sample", sample_s]);
    let original = std::fs::read(&sample).unwrap();
    let stderr = |args: &[&str]| {
        let out = tdp(args);
        assert!(!out.status.success(), "{args:?} succeeded");
        String::from_utf8(out.stderr).unwrap()
    };
    // In place: refused, even with --overwrite, and through another spelling of the path.
    let other_spelling = dir.path().join(".").join("sample.mcap");
    for output in [sample_s, other_spelling.to_str().unwrap()] {
        for extra in [&[][..], &["--overwrite"]] {
            let mut args = vec!["bag", "filter", sample_s, output];
            args.extend(extra);
            let err = stderr(&args);
            assert!(err.contains("in place"), "{err}");
        }
    }
    // An existing output: refused without --overwrite (the file untouched), replaced with.
    let out = dir.path().join("out.mcap");
    let out_s = out.to_str().unwrap();
    tdp_ok(&[
        "bag",
        "filter",
        sample_s,
        out_s,
        "--topics",
        "/franka/joint_states",
    ]);
    let err = stderr(&["bag", "sample", out_s]);
    assert!(
        err.contains("already exists") && err.contains("--overwrite"),
        "{err}"
    );
    let err = stderr(&["bag", "filter", sample_s, out_s]);
    assert!(err.contains("already exists"), "{err}");
    tdp_ok(&["bag", "filter", sample_s, out_s, "--overwrite"]);
    assert_eq!(
        std::fs::read(&sample).unwrap(),
        original,
        "the input changed"
    );
    let info = tdp_ok(&["bag", "info", out_s, "--json"]);
    assert!(info.contains("/camera/camera/color/image_raw"), "{info}");
}
