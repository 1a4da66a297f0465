//! Every key of the shipped node configs (`config/*.yaml`) is documented: a comment on
//! its line, or a comment block directly above it. A comment documents the key below it
//! and the keys that follow it in the same block (siblings with no blank line between,
//! and the first children of a documented section; an inline comment documents only its
//! own key), so `# Policy image size [px]` above
//! `policy_image:` covers `width_px` and `height_px`. (`config/franka_ros2/` holds ROS 2
//! parameter files for franka_ros2, explained in their own README.)

use std::path::Path;

/// The line index and text of every key `text` leaves undocumented.
fn undocumented(text: &str) -> Vec<(usize, String)> {
    let lines: Vec<&str> = text.lines().collect();
    // A YAML block-mapping key at the start of a line: its indent.
    let key_indent = |line: &str| -> Option<usize> {
        let body = line.trim_start();
        let key = body.split(':').next()?;
        let is_key = body.len() > key.len()
            && !key.is_empty()
            && key
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "_./~-".contains(c))
            && body[key.len() + 1..]
                .chars()
                .next()
                .is_none_or(char::is_whitespace);
        is_key.then(|| line.len() - body.len())
    };
    // Whether a key's documentation carries over to the keys after it (a comment block).
    let mut covers = vec![false; lines.len()];
    let mut missing = Vec::new();
    for (i, line) in lines.iter().enumerate() {
        let Some(indent) = key_indent(line) else {
            continue;
        };
        let inline = line.contains(" #");
        let mut ok = false;
        let mut j = i;
        while j > 0 {
            j -= 1;
            let above = lines[j].trim_start();
            if above.is_empty() {
                break;
            }
            if above.starts_with('#') {
                ok = true;
                break;
            }
            // A sibling or the parent section: documented if that key is.
            if key_indent(lines[j]).is_some_and(|d| d <= indent) {
                ok = covers[j];
                break;
            }
            // Deeper lines (a sibling's children, list items) are skipped.
        }
        covers[i] = ok;
        if !(ok || inline) {
            missing.push((i + 1, line.trim().to_string()));
        }
    }
    missing
}

#[test]
fn the_rule_flags_what_it_should() {
    let text = "\
# A section.
a:
  b: 1
  c: 2

  d: 3        # inline
  e:
    f: 1

g: 1
h:
  # Documented.
  i: 2
";
    let lines: Vec<String> = undocumented(text).into_iter().map(|(_, l)| l).collect();
    assert_eq!(lines, ["e:", "f: 1", "g: 1", "h:"]);
}

#[test]
fn every_key_of_the_shipped_configs_is_documented() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config");
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "yaml"))
        .collect();
    files.sort();
    assert!(files.len() >= 8, "{files:?}");
    let mut report = Vec::new();
    for file in &files {
        let text = std::fs::read_to_string(file).unwrap();
        for (line, key) in undocumented(&text) {
            report.push(format!("{}:{line}: {key}", file.display()));
        }
    }
    assert!(
        report.is_empty(),
        "undocumented config keys (add a comment above or after each):\n{}",
        report.join("\n")
    );
}
