//! Planning passes against a local scripted Chat Completions server: good answers, bad
//! JSON, ids out of range, a teleporting path, refusals, truncation, voting, and
//! record → replay without a server.

use image::{Rgb, RgbImage};
use serde_json::Value;
use tdp_geometry::Cell;
use vlm_planner::cache::CacheError;
use vlm_planner::config::{PlannerConfig, Validated};
use vlm_planner::scripted::{completion, Received, Reply, ScriptedServer};
use vlm_planner::{Backend, GripperEvent, PlanError, Planner, View};

const PLAN: &str = r#"{"reasoning": "the red block is left of the bowl", "subtasks": [
  {"description": "grasp the red block", "ends_with_gripper": "close"},
  {"description": "put the red block in the bowl", "ends_with_gripper": "open"}]}"#;
/// From the gripper at c1 level 3 to c3 level 0.
const PATH: &str = r#"Thinking first. ```json
{"reasoning": "block in c3", "waypoints": [{"cell": "c1", "level": 3},
  {"cell": "c2", "level": 2}, {"cell": "c3", "level": 1}, {"cell": "c3", "level": 0}]}
```"#;

fn config(server: Option<&ScriptedServer>, cache: Option<&std::path::Path>) -> Validated {
    let mut c = PlannerConfig::embedded();
    if let Some(s) = server {
        c.vlm.base_url = s.base_url();
    }
    c.vlm.timeout_s = 2.0;
    c.vlm.backoff_initial_s = 0.01;
    c.vlm.backoff_max_s = 0.02;
    if let Some(dir) = cache {
        c.cache.dir = dir.into();
        c.cache.record = true;
    }
    c.validate().unwrap()
}

fn planner(v: Validated) -> Planner {
    let backend = Backend::from_config(&v).unwrap();
    Planner::new(v, backend)
}

fn is_decomposition(r: &Received) -> bool {
    r.body.to_string().contains("task planner")
}

fn inputs() -> (RgbImage, View) {
    let front = RgbImage::from_fn(320, 240, |u, v| Rgb([(u % 256) as u8, (v % 256) as u8, 90]));
    let view = View {
        rgb: RgbImage::from_pixel(300, 300, Rgb([180, 160, 140])),
        height_m: vec![0.0; 300 * 300],
    };
    (front, view)
}

fn ee(v: &Validated) -> nalgebra::Point3<f64> {
    v.grid.center_of(Cell { i: 0, j: 2, k: 3 })
}

fn user_text(r: &Received, message: usize) -> String {
    let content = &r.body["messages"][message]["content"];
    match content {
        Value::String(s) => s.clone(),
        Value::Array(parts) => parts
            .iter()
            .filter_map(|p| p["text"].as_str())
            .collect::<Vec<_>>()
            .join("\n"),
        _ => String::new(),
    }
}

#[tokio::test]
async fn good_answers_become_a_plan_and_a_path() {
    let server =
        ScriptedServer::start(|_, r| Reply::content(if is_decomposition(r) { PLAN } else { PATH }))
            .unwrap();
    let v = config(Some(&server), None);
    let start = ee(&v);
    let p = planner(v);
    let (front, view) = inputs();
    let plan = p
        .decompose("put the red block in the bowl", &front)
        .await
        .unwrap();
    assert_eq!(plan.subtasks.len(), 2);
    assert_eq!(plan.subtasks[1].ends_with_gripper, GripperEvent::Open);
    assert!(plan.plan_id.starts_with("plan-"));
    assert_eq!(plan.source, "vlm");
    let t = p.trajectory(&plan, 0, &view, &start).await.unwrap();
    let c = |i, j, k| Cell { i, j, k };
    assert_eq!(t.cells, [c(0, 2, 3), c(1, 2, 2), c(2, 2, 1), c(2, 2, 0)]);
    assert_eq!(t.reasoning, "block in c3");

    let got = server.received();
    assert_eq!(got.len(), 2);
    // Decomposition: the instruction and one image; trajectory: raw + annotated view,
    // the schema, and the gripper's voxel and the sub-task named in the text.
    let images = |r: &Received| r.body.to_string().matches("data:image/png;base64,").count();
    assert_eq!((images(&got[0]), images(&got[1])), (1, 2));
    assert!(user_text(&got[0], 0).contains("put the red block in the bowl"));
    let text = user_text(&got[1], 0);
    assert!(text.contains("cell c1 at level 3"), "{text}");
    assert!(text.contains("\"grasp the red block\""), "{text}");
    assert!(text.contains("level 5: 42 to 50 cm"), "{text}");
    assert_eq!(
        got[1].body["response_format"]["json_schema"]["schema"]["properties"]["waypoints"]["items"]
            ["properties"]["cell"]["enum"][35],
        "f6"
    );
}

#[tokio::test]
async fn bad_json_is_re_asked_once_quoting_the_error() {
    let server = ScriptedServer::sequence(vec![
        Reply::content("I think the block is in c3, go there"),
        Reply::content(PLAN),
    ])
    .unwrap();
    let p = planner(config(Some(&server), None));
    let plan = p.decompose("put it away", &inputs().0).await.unwrap();
    assert_eq!(plan.subtasks.len(), 2);
    let got = server.received();
    assert_eq!(got.len(), 2);
    let messages = got[1].body["messages"].as_array().unwrap();
    assert_eq!(messages.len(), 3, "question, bad answer, correction");
    assert_eq!(
        messages[1]["content"],
        "I think the block is in c3, go there"
    );
    let correction = user_text(&got[1], 2);
    assert!(
        correction.contains("rejected") && correction.contains("no JSON object"),
        "{correction}"
    );
}

async fn rejected_twice(path: &str) -> String {
    let path = path.to_string();
    let server = ScriptedServer::start(move |_, r| {
        Reply::content(if is_decomposition(r) { PLAN } else { &path })
    })
    .unwrap();
    let v = config(Some(&server), None);
    let start = ee(&v);
    let p = planner(v);
    let (front, view) = inputs();
    let plan = p.decompose("x", &front).await.unwrap();
    let err = p.trajectory(&plan, 0, &view, &start).await.unwrap_err();
    assert!(matches!(err, PlanError::Rejected { .. }), "{err}");
    assert_eq!(
        server.received().len(),
        3,
        "decomposition + ask + one re-ask"
    );
    err.to_string()
}

#[tokio::test]
async fn ids_out_of_range_are_rejected() {
    let err = rejected_twice(r#"{"reasoning": "", "waypoints": [{"cell": "c1", "level": 3}, {"cell": "h9", "level": 2}]}"#).await;
    assert!(err.contains("\"h9\" is not a cell id"), "{err}");
    let err =
        rejected_twice(r#"{"reasoning": "", "waypoints": [{"cell": "c1", "level": 7}]}"#).await;
    assert!(err.contains("level 7"), "{err}");
}

#[tokio::test]
async fn a_teleporting_path_is_rejected() {
    let err = rejected_twice(r#"{"reasoning": "", "waypoints": [{"cell": "c1", "level": 3}, {"cell": "f6", "level": 0}]}"#).await;
    assert!(err.contains("5 cells from the one before"), "{err}");
}

#[tokio::test]
async fn refusals_and_truncated_answers_are_not_plans() {
    let refusal = serde_json::json!({
        "choices": [{"message": {"content": null, "refusal": "I can't help"}, "finish_reason": "stop"}]
    });
    let server = ScriptedServer::sequence(vec![Reply::ok(refusal), Reply::content(PLAN)]).unwrap();
    let p = planner(config(Some(&server), None));
    p.decompose("x", &inputs().0).await.unwrap();
    assert!(user_text(&server.received()[1], 2).contains("refused: I can't help"));

    let server =
        ScriptedServer::always(Reply::ok(completion(&["{\"reasoning\": \"long"], "length")))
            .unwrap();
    let p = planner(config(Some(&server), None));
    let err = p.decompose("x", &inputs().0).await.unwrap_err().to_string();
    assert!(err.contains("cut off at max_tokens"), "{err}");
}

#[tokio::test]
async fn several_answers_are_voted_on() {
    let other = r#"{"reasoning": "", "waypoints": [{"cell": "c1", "level": 3}, {"cell": "d1", "level": 3}]}"#;
    let server = ScriptedServer::start(move |_, r| {
        if is_decomposition(r) {
            Reply::contents(&[PLAN, PLAN, PLAN])
        } else {
            Reply::contents(&[other, PATH, PATH, "garbage"])
        }
    })
    .unwrap();
    let mut v = config(Some(&server), None);
    v.config.vlm.n = 4;
    let start = ee(&v);
    let p = planner(v);
    let (front, view) = inputs();
    let plan = p.decompose("x", &front).await.unwrap();
    let t = p.trajectory(&plan, 0, &view, &start).await.unwrap();
    assert_eq!(
        t.cells.len(),
        4,
        "the majority path, not the first: {:?}",
        t.cells
    );
    assert_eq!(server.received()[1].body["n"], 4);
}

#[tokio::test]
async fn recorded_answers_replay_without_a_server_and_misses_fail_loudly() {
    let dir = tempfile::tempdir().unwrap();
    let cache = dir.path().join("cache");
    let (front, view) = inputs();
    let (plan, path) = {
        let server = ScriptedServer::start(|_, r| {
            Reply::content(if is_decomposition(r) { PLAN } else { PATH })
        })
        .unwrap();
        let v = config(Some(&server), Some(&cache));
        let start = ee(&v);
        let p = planner(v);
        let plan = p
            .decompose("put the block in the bowl", &front)
            .await
            .unwrap();
        let t = p.trajectory(&plan, 0, &view, &start).await.unwrap();
        (plan, t.cells)
    };
    assert_eq!(std::fs::read_dir(&cache).unwrap().count(), 2);
    let mut v = config(None, Some(&cache));
    v.config.mode = vlm_planner::config::Mode::Replay;
    v.config.vlm.base_url = "http://127.0.0.1:9/v1".into();
    let start = ee(&v);
    let p = planner(v);
    assert_eq!(p.source(), "replay");
    let replayed = p
        .decompose("put the block in the bowl", &front)
        .await
        .unwrap();
    assert_eq!(replayed.subtasks, plan.subtasks);
    assert_eq!(replayed.plan_id, plan.plan_id);
    let t = p.trajectory(&replayed, 0, &view, &start).await.unwrap();
    assert_eq!(t.cells, path);
    assert_eq!(t.source, "replay");
    let miss = p.decompose("something else", &front).await.unwrap_err();
    assert!(
        matches!(miss, PlanError::Cache(CacheError::Miss { .. })),
        "{miss}"
    );
}
