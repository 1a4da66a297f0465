//! What the VLM must answer (JSON schemas), and the checks an answer passes before
//! anything is published: schema, ids and levels in range, path continuity, a start
//! near the end effector; plus the self-consistency vote over several answers.
//!
//! Continuity rule: consecutive voxels one cell apart (Chebyshev distance 1: a move to
//! any of the 26 neighbours) are kept as they are; gaps of up to
//! `validation.max_gap_cells` are **interpolated** (the cells on the straight line
//! between them are inserted); longer jumps are refused.

use serde::{Deserialize, Serialize};
use serde_json::{json, Value};
use tdp_geometry::{Cell, VoxelGrid};

use crate::config::ValidationSettings;

/// The gripper action that ends a sub-task (the demonstrations' type: one spelling).
pub use tdp_demo::GripperEvent;

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SubTaskSpec {
    pub description: String,
    pub ends_with_gripper: GripperEvent,
}

/// The schema of a decomposition answer (`reasoning` first: keys come in schema order).
pub fn decomposition_schema() -> Value {
    json!({
        "type": "object",
        "properties": {
            "reasoning": {"type": "string"},
            "subtasks": {
                "type": "array",
                "items": {
                    "type": "object",
                    "properties": {
                        "description": {"type": "string"},
                        "ends_with_gripper": {"type": "string", "enum": ["close", "open"]},
                    },
                    "required": ["description", "ends_with_gripper"],
                    "additionalProperties": false,
                },
            },
        },
        "required": ["reasoning", "subtasks"],
        "additionalProperties": false,
    })
}

/// The schema of a trajectory answer; ids and levels are enumerated (choosing among
/// listed ids beats free coordinates).
pub fn trajectory_schema(grid: &VoxelGrid) -> Value {
    let [rows, cols, levels] = grid.dims();
    let ids: Vec<String> = (0..rows)
        .flat_map(|i| (0..cols).map(move |j| (i, j)))
        .map(|(i, j)| grid.cell_id(i, j))
        .collect();
    let levels: Vec<u32> = (0..levels).collect();
    json!({
        "type": "object",
        "properties": {
            "reasoning": {"type": "string"},
            "waypoints": {
                "type": "array",
                "items": {
                    "type": "object",
                    "properties": {
                        "cell": {"type": "string", "enum": ids},
                        "level": {"type": "integer", "enum": levels},
                    },
                    "required": ["cell", "level"],
                    "additionalProperties": false,
                },
            },
        },
        "required": ["reasoning", "waypoints"],
        "additionalProperties": false,
    })
}

/// The JSON object in an answer: the whole text, a fenced block, or the outermost
/// braces (servers without `response_format` wrap it in prose).
pub fn extract_json(content: &str) -> Result<Value, String> {
    let t = content.trim();
    if let Ok(v) = serde_json::from_str::<Value>(t) {
        return Ok(v);
    }
    if let Some(start) = t.find("```") {
        let rest = &t[start + 3..];
        let rest = rest.strip_prefix("json").unwrap_or(rest);
        if let Some(end) = rest.find("```") {
            if let Ok(v) = serde_json::from_str::<Value>(rest[..end].trim()) {
                return Ok(v);
            }
        }
    }
    match (t.find('{'), t.rfind('}')) {
        (Some(a), Some(b)) if a < b => serde_json::from_str(&t[a..=b])
            .map_err(|e| format!("the answer is not valid JSON: {e}")),
        _ => Err("the answer holds no JSON object".into()),
    }
}

fn reasoning(v: &Value) -> String {
    v.get("reasoning")
        .and_then(Value::as_str)
        .unwrap_or_default()
        .to_string()
}

/// A checked decomposition.
#[derive(Debug, Clone, PartialEq)]
pub struct DecompositionAnswer {
    pub subtasks: Vec<SubTaskSpec>,
    pub reasoning: String,
}

pub fn parse_decomposition(
    content: &str,
    rules: &ValidationSettings,
) -> Result<DecompositionAnswer, String> {
    let v = extract_json(content)?;
    let list = v
        .get("subtasks")
        .and_then(Value::as_array)
        .ok_or("the answer has no \"subtasks\" array")?;
    if list.is_empty() {
        return Err("\"subtasks\" is empty".into());
    }
    if list.len() > rules.max_subtasks {
        return Err(format!(
            "{} sub-tasks, more than the {} allowed",
            list.len(),
            rules.max_subtasks
        ));
    }
    let mut subtasks = Vec::with_capacity(list.len());
    for (n, item) in list.iter().enumerate() {
        let s: SubTaskSpec = serde_json::from_value(item.clone()).map_err(|e| {
            format!("sub-task {}: {e} (expected {{\"description\": string, \"ends_with_gripper\": \"close\" | \"open\"}})", n + 1)
        })?;
        if s.description.trim().is_empty() {
            return Err(format!("sub-task {} has an empty description", n + 1));
        }
        subtasks.push(s);
    }
    if rules.require_alternating {
        let mut expected = GripperEvent::Close;
        for (n, s) in subtasks.iter().enumerate() {
            if s.ends_with_gripper != expected {
                return Err(format!(
                    "sub-task {} (\"{}\") ends with \"{}\", but the gripper is {} then, so it must end with \"{}\" (close and open alternate, starting with close)",
                    n + 1,
                    s.description,
                    s.ends_with_gripper.as_str(),
                    if expected == GripperEvent::Close { "open" } else { "closed" },
                    expected.as_str()
                ));
            }
            expected = match expected {
                GripperEvent::Close => GripperEvent::Open,
                GripperEvent::Open => GripperEvent::Close,
            };
        }
    }
    Ok(DecompositionAnswer {
        subtasks,
        reasoning: reasoning(&v),
    })
}

/// A checked trajectory.
#[derive(Debug, Clone, PartialEq)]
pub struct TrajectoryAnswer {
    /// The path, starting at the end effector's voxel, gaps interpolated.
    pub cells: Vec<Cell>,
    /// The voxels as the VLM named them.
    pub answered: Vec<Cell>,
    pub reasoning: String,
}

fn chebyshev(a: Cell, b: Cell) -> u32 {
    a.i.abs_diff(b.i)
        .max(a.j.abs_diff(b.j))
        .max(a.k.abs_diff(b.k))
}

pub fn parse_trajectory(
    content: &str,
    grid: &VoxelGrid,
    rules: &ValidationSettings,
    start: Cell,
) -> Result<TrajectoryAnswer, String> {
    let v = extract_json(content)?;
    let list = v
        .get("waypoints")
        .and_then(Value::as_array)
        .ok_or("the answer has no \"waypoints\" array")?;
    if list.is_empty() {
        return Err("\"waypoints\" is empty".into());
    }
    if list.len() > rules.max_waypoints {
        return Err(format!(
            "{} waypoints, more than the {} allowed",
            list.len(),
            rules.max_waypoints
        ));
    }
    let [rows, cols, levels] = grid.dims();
    let last_id = grid.cell_id(rows - 1, cols - 1);
    let mut answered = Vec::with_capacity(list.len());
    for (n, w) in list.iter().enumerate() {
        let id = w
            .get("cell")
            .and_then(Value::as_str)
            .ok_or_else(|| format!("waypoint {}: no \"cell\" string", n + 1))?;
        let (i, j) = grid.parse_cell_id(id).map_err(|_| {
            format!(
                "waypoint {}: \"{id}\" is not a cell id of this grid (a1 to {last_id})",
                n + 1
            )
        })?;
        let k = w
            .get("level")
            .and_then(Value::as_u64)
            .filter(|k| *k < u64::from(levels))
            .ok_or_else(|| {
                format!(
                    "waypoint {}: level {} is not an integer from 0 to {}",
                    n + 1,
                    w.get("level")
                        .map(Value::to_string)
                        .unwrap_or("(none)".into()),
                    levels - 1
                )
            })? as u32;
        answered.push(Cell { i, j, k });
    }
    let first = answered[0];
    if chebyshev(first, start) > rules.start_tolerance_cells {
        return Err(format!(
            "the path starts at {} level {}, but the gripper is at {} level {}: start at the gripper",
            grid.cell_id(first.i, first.j),
            first.k,
            grid.cell_id(start.i, start.j),
            start.k
        ));
    }
    let mut cells = vec![start];
    for (n, c) in answered.iter().enumerate() {
        let prev = *cells.last().expect("starts with the start cell");
        let d = chebyshev(prev, *c);
        if d > rules.max_gap_cells {
            return Err(format!(
                "waypoint {} ({} level {}) is {d} cells from the one before ({} level {}): move at most {} cell(s) at a time",
                n + 1,
                grid.cell_id(c.i, c.j),
                c.k,
                grid.cell_id(prev.i, prev.j),
                prev.k,
                rules.max_gap_cells
            ));
        }
        for t in 1..d {
            let lerp = |a: u32, b: u32| {
                (f64::from(a) + (f64::from(b) - f64::from(a)) * f64::from(t) / f64::from(d)).round()
                    as u32
            };
            cells.push(Cell {
                i: lerp(prev.i, c.i),
                j: lerp(prev.j, c.j),
                k: lerp(prev.k, c.k),
            });
        }
        if d > 0 {
            cells.push(*c);
        }
    }
    Ok(TrajectoryAnswer {
        cells,
        answered,
        reasoning: reasoning(&v),
    })
}

/// Self-consistency: the most common path; ties go to the path that agrees most with
/// all the others (mean Jaccard overlap of their voxel sets), then to the earlier one.
pub fn vote_paths(paths: &[Vec<Cell>]) -> Option<usize> {
    let jaccard = |a: &[Cell], b: &[Cell]| {
        let sa: std::collections::BTreeSet<_> = a.iter().collect();
        let sb: std::collections::BTreeSet<_> = b.iter().collect();
        sa.intersection(&sb).count() as f64 / sa.union(&sb).count().max(1) as f64
    };
    let score = |n: usize| {
        let count = paths.iter().filter(|p| **p == paths[n]).count();
        let agreement: f64 = paths.iter().map(|p| jaccard(&paths[n], p)).sum();
        (count, agreement)
    };
    (0..paths.len()).fold(None, |best: Option<usize>, n| match best {
        None => Some(n),
        Some(b) => {
            let (cb, ab) = score(b);
            let (cn, an) = score(n);
            if cn > cb || (cn == cb && an > ab + 1e-12) {
                Some(n)
            } else {
                Some(b)
            }
        }
    })
}

/// The decomposition most answers agree on: the most common sequence of gripper events
/// (descriptions differ in wording), the first answer with it.
pub fn vote_decompositions(answers: &[DecompositionAnswer]) -> Option<usize> {
    let key = |a: &DecompositionAnswer| -> Vec<GripperEvent> {
        a.subtasks.iter().map(|s| s.ends_with_gripper).collect()
    };
    (0..answers.len()).max_by_key(|n| {
        let count = answers
            .iter()
            .filter(|a| key(a) == key(&answers[*n]))
            .count();
        // max_by_key keeps the last maximum; prefer earlier answers on ties.
        (count, std::cmp::Reverse(*n))
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::PlannerConfig;

    fn setup() -> (VoxelGrid, ValidationSettings) {
        let v = PlannerConfig::embedded().validate().unwrap();
        (v.grid, v.config.validation)
    }

    fn c(i: u32, j: u32, k: u32) -> Cell {
        Cell { i, j, k }
    }

    #[test]
    fn json_is_found_in_prose_and_fences() {
        for text in [
            r#"{"a": 1}"#,
            "Sure!\n```json\n{\"a\": 1}\n```\n",
            "Here: {\"a\": 1} hope it helps",
        ] {
            assert_eq!(extract_json(text).unwrap(), json!({"a": 1}), "{text}");
        }
        assert!(extract_json("no json here").is_err());
        assert!(extract_json("{\"a\": ").is_err());
    }

    #[test]
    fn decompositions_are_checked() {
        let (_, rules) = setup();
        let good = r#"{"reasoning": "r", "subtasks": [
            {"description": "grasp the block", "ends_with_gripper": "close"},
            {"description": "put it in the bowl", "ends_with_gripper": "open"}]}"#;
        let d = parse_decomposition(good, &rules).unwrap();
        assert_eq!(d.subtasks.len(), 2);
        assert_eq!(d.reasoning, "r");
        for (bad, says) in [
            (r#"{"subtasks": []}"#, "empty"),
            (r#"{"steps": []}"#, "no \"subtasks\""),
            (
                r#"{"subtasks": [{"description": "x", "ends_with_gripper": "squeeze"}]}"#,
                "sub-task 1",
            ),
            (
                r#"{"subtasks": [{"description": "x", "ends_with_gripper": "open"}]}"#,
                "must end with \"close\"",
            ),
            (
                r#"{"subtasks": [{"description": " ", "ends_with_gripper": "close"}]}"#,
                "empty description",
            ),
        ] {
            let err = parse_decomposition(bad, &rules).unwrap_err();
            assert!(err.contains(says), "{bad}: {err}");
        }
    }

    #[test]
    fn trajectories_are_range_checked_interpolated_and_start_at_the_gripper() {
        let (grid, rules) = setup();
        let start = c(0, 2, 3);
        let t = parse_trajectory(
            r#"{"reasoning": "go", "waypoints": [{"cell": "c1", "level": 3},
                {"cell": "c2", "level": 2}, {"cell": "c4", "level": 0}]}"#,
            &grid,
            &rules,
            start,
        )
        .unwrap();
        // c2 -> c4 level 2 -> 0 is a gap of 2: c3 level 1 is inserted.
        assert_eq!(t.cells, [c(0, 2, 3), c(1, 2, 2), c(2, 2, 1), c(3, 2, 0)]);
        assert_eq!(t.answered.len(), 3);
        // A first waypoint next to the gripper: the gripper's voxel goes first.
        let t = parse_trajectory(
            r#"{"waypoints": [{"cell": "d1", "level": 3}]}"#,
            &grid,
            &rules,
            start,
        )
        .unwrap();
        assert_eq!(t.cells, [start, c(0, 3, 3)]);
        for (bad, says) in [
            (
                r#"{"waypoints": [{"cell": "g1", "level": 0}]}"#,
                "\"g1\" is not a cell id",
            ),
            (r#"{"waypoints": [{"cell": "c1", "level": 6}]}"#, "level 6"),
            (
                r#"{"waypoints": [{"cell": "c1", "level": -1}]}"#,
                "level -1",
            ),
            (r#"{"waypoints": [{"cell": "c1"}]}"#, "level (none)"),
            (
                r#"{"waypoints": [{"cell": "f6", "level": 3}]}"#,
                "start at the gripper",
            ),
            (
                r#"{"waypoints": [{"cell": "c1", "level": 3}, {"cell": "c6", "level": 3}]}"#,
                "5 cells from the one before",
            ),
            (r#"{"waypoints": []}"#, "empty"),
            ("[1, 2", "no JSON object"),
        ] {
            let err = parse_trajectory(bad, &grid, &rules, start).unwrap_err();
            assert!(err.contains(says), "{bad}: {err}");
        }
    }

    #[test]
    fn votes_pick_the_majority_then_the_most_agreeable() {
        let a = vec![c(0, 0, 0), c(1, 0, 0)];
        let b = vec![c(0, 0, 0), c(0, 1, 0)];
        let x = vec![c(5, 5, 5)];
        assert_eq!(vote_paths(&[b.clone(), a.clone(), a.clone()]), Some(1));
        // No majority: b shares a cell with a and with [a + (1,1,0)]; x with nobody.
        let a2 = vec![c(0, 0, 0), c(1, 0, 0), c(1, 1, 0)];
        assert_eq!(vote_paths(&[x.clone(), a.clone(), a2.clone()]), Some(1));
        assert_eq!(vote_paths(&[]), None);
        let d = |events: &[GripperEvent]| DecompositionAnswer {
            subtasks: events
                .iter()
                .map(|e| SubTaskSpec {
                    description: "x".into(),
                    ends_with_gripper: *e,
                })
                .collect(),
            reasoning: String::new(),
        };
        use GripperEvent::*;
        let answers = [d(&[Close]), d(&[Close, Open]), d(&[Close, Open])];
        assert_eq!(vote_decompositions(&answers), Some(1));
        let answers = [d(&[Close]), d(&[Close, Open])];
        assert_eq!(vote_decompositions(&answers), Some(0), "ties: the first");
    }
}
