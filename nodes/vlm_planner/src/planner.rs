//! Planning passes: decomposition (instruction + front image → sub-tasks) and one
//! trajectory per sub-task (annotated top-down view → voxel path), each answer validated,
//! re-asked once quoting the error, and voted on when `n > 1`.

use image::RgbImage;
use nalgebra::Point3;
use serde_json::Value;
use sha2::{Digest, Sha256};
use tdp_geometry::{Cell, VoxelGrid};

use crate::annotate::{encode_png, prompt_images, PromptImages};
use crate::answer::{
    decomposition_schema, parse_decomposition, parse_trajectory, trajectory_schema,
    vote_decompositions, vote_paths, DecompositionAnswer, GripperEvent, SubTaskSpec,
    TrajectoryAnswer,
};
use crate::cache::{Cache, CacheError};
use crate::client::{parse_response, request_body, ChatClient, Choice, Message, Part, VlmError};
use crate::config::{Mode, Prompts, Validated};

#[derive(Debug, thiserror::Error)]
pub enum PlanError {
    #[error(transparent)]
    Vlm(#[from] VlmError),
    #[error(transparent)]
    Cache(#[from] CacheError),
    #[error("the {what} answer is not a Chat Completions response: {message}")]
    BadResponse { what: &'static str, message: String },
    #[error("the {what} answer was rejected twice (asked once more after: {first}); last: {last}")]
    Rejected {
        what: &'static str,
        first: String,
        last: String,
    },
    #[error("{0}")]
    Input(String),
    #[error("mode oracle has no VLM to ask: trajectories come from the twin or a demonstration")]
    OracleMode,
}

/// A top-down view from camera_ingest: colour and height above the table per pixel
/// (same size; pixel mapping [`VoxelGrid::pixel_of`]).
#[derive(Debug, Clone)]
pub struct View {
    pub rgb: RgbImage,
    pub height_m: Vec<f32>,
}

/// A decomposition.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    pub plan_id: String,
    pub instruction: String,
    pub subtasks: Vec<SubTaskSpec>,
    pub reasoning: String,
    pub source: String,
}

/// A sub-task's trajectory.
#[derive(Debug, Clone)]
pub struct Trajectory {
    pub subtask_index: usize,
    pub cells: Vec<Cell>,
    /// The voxels as the VLM named them (before the start cell and interpolation).
    pub answered: Vec<Cell>,
    pub reasoning: String,
    /// The prompt images (none for an oracle).
    pub prompt: Option<PromptImages>,
    pub source: String,
}

/// Where answers come from.
#[derive(Debug, Clone)]
pub enum Backend {
    Vlm {
        // Boxed: the client (HTTP pool + settings) dwarfs the other variants.
        client: Box<ChatClient>,
        record: Option<Cache>,
    },
    Replay(Cache),
    Oracle,
}

impl Backend {
    /// The backend a config asks for.
    pub fn from_config(v: &Validated) -> Result<Self, VlmError> {
        let c = &v.config;
        Ok(match c.mode {
            Mode::Vlm => Backend::Vlm {
                client: Box::new(ChatClient::new(&c.vlm)?),
                record: c.cache.record.then(|| Cache::new(&c.cache.dir)),
            },
            Mode::Replay => Backend::Replay(Cache::new(&c.cache.dir)),
            // Perturbed is the oracle relay too: neither asks a VLM.
            Mode::Oracle | Mode::Perturbed => Backend::Oracle,
        })
    }

    pub fn source(&self) -> &'static str {
        match self {
            Backend::Vlm { .. } => "vlm",
            Backend::Replay(_) => "replay",
            Backend::Oracle => "oracle",
        }
    }
}

pub struct Planner {
    v: Validated,
    backend: Backend,
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// Fills `{name}` placeholders (other braces, like the JSON example, stay).
fn fill(template: &str, values: &[(&str, String)]) -> String {
    let mut out = template.to_string();
    for (name, value) in values {
        out = out.replace(&format!("{{{name}}}"), value);
    }
    out
}

/// Cells where something rises above the table, with its height: far rows first, like
/// the image. Below this a cell counts as bare table [m].
const OBJECT_MIN_HEIGHT_M: f32 = 0.01;

pub fn cell_levels_text(view: &View, grid: &VoxelGrid) -> String {
    let (w, h) = view.rgb.dimensions();
    let [rows, cols, levels] = grid.dims();
    let mut top = vec![0f32; (rows * cols) as usize];
    let table_z = grid.min_in_base().z;
    for v in 0..h {
        for u in 0..w {
            let (x, y) = grid.point_of_pixel(f64::from(u) + 0.5, f64::from(v) + 0.5, w, h);
            if let Some(c) = grid.cell_of(&Point3::new(x, y, table_z)) {
                let slot = &mut top[(c.i * cols + c.j) as usize];
                let hm = view
                    .height_m
                    .get((v * w + u) as usize)
                    .copied()
                    .unwrap_or(0.0);
                if hm.is_finite() && hm > *slot {
                    *slot = hm;
                }
            }
        }
    }
    let level_h = (grid.max_in_base().z - table_z) / f64::from(levels);
    let mut cells = Vec::new();
    for i in (0..rows).rev() {
        for j in 0..cols {
            let hm = top[(i * cols + j) as usize];
            if hm >= OBJECT_MIN_HEIGHT_M {
                let k = ((f64::from(hm) / level_h) as u32).min(levels - 1);
                cells.push(format!(
                    "{} {:.0} cm (level {k})",
                    grid.cell_id(i, j),
                    f64::from(hm) * 100.0
                ));
            }
        }
    }
    if cells.is_empty() {
        "nothing rises above the table anywhere".into()
    } else {
        format!("{}; every other cell is bare table", cells.join(", "))
    }
}

impl Planner {
    pub fn new(v: Validated, backend: Backend) -> Self {
        Self { v, backend }
    }

    pub fn grid(&self) -> &VoxelGrid {
        &self.v.grid
    }

    pub fn config(&self) -> &Validated {
        &self.v
    }

    pub fn source(&self) -> &'static str {
        self.backend.source()
    }

    fn prompts(&self) -> &Prompts {
        &self.v.prompts
    }

    /// One request through the backend: the raw response body.
    async fn complete(&self, what: &'static str, body: &Value) -> Result<Value, PlanError> {
        match &self.backend {
            Backend::Vlm { client, record } => {
                let ex = client.send(body).await?;
                let usage = parse_response(&ex.response)
                    .map(|a| a.usage)
                    .unwrap_or_default();
                tracing::info!(
                    "VLM {what}: {:.0} ms, {} attempt(s), tokens {} prompt + {} completion = {}",
                    ex.latency.as_secs_f64() * 1e3,
                    ex.attempts,
                    usage.prompt_tokens,
                    usage.completion_tokens,
                    usage.total_tokens
                );
                if let Some(cache) = record {
                    cache.store(body, &ex.response)?;
                }
                Ok(ex.response)
            }
            Backend::Replay(cache) => {
                let r = cache.load(body)?;
                tracing::debug!("VLM {what}: replayed from {}", cache.dir().display());
                Ok(r)
            }
            Backend::Oracle => Err(PlanError::OracleMode),
        }
    }

    /// Asks, checks every choice, votes; re-asks once quoting the first error.
    async fn ask<T>(
        &self,
        what: &'static str,
        mut messages: Vec<Message>,
        schema: &Value,
        check: impl Fn(&str) -> Result<T, String>,
        vote: impl Fn(&[T]) -> Option<usize>,
    ) -> Result<T, PlanError> {
        let mut first_error: Option<String> = None;
        loop {
            let body = request_body(&self.v.config.vlm, &messages, Some((what, schema)));
            let response = self.complete(what, &body).await?;
            let answer = parse_response(&response)
                .map_err(|message| PlanError::BadResponse { what, message })?;
            let mut good = Vec::new();
            let mut errors = Vec::new();
            let mut first_content = None;
            for choice in answer.choices {
                match choice {
                    Choice::Content(c) => {
                        match check(&c) {
                            Ok(t) => good.push(t),
                            Err(e) => errors.push(e),
                        }
                        first_content.get_or_insert(c);
                    }
                    Choice::Refusal(r) => errors.push(format!("the model refused: {r}")),
                    Choice::Truncated(c) => {
                        errors.push("the answer was cut off at max_tokens (finish_reason: length), so its JSON is incomplete; answer more briefly".into());
                        first_content.get_or_insert(c);
                    }
                }
            }
            if !good.is_empty() {
                if !errors.is_empty() {
                    tracing::debug!(
                        "{what}: {} of the answers rejected: {}",
                        errors.len(),
                        errors[0]
                    );
                }
                let n = vote(&good).expect("a vote over a non-empty list picks one");
                return Ok(good.swap_remove(n));
            }
            let error = errors
                .into_iter()
                .next()
                .unwrap_or_else(|| "no answer".into());
            if let Some(first) = first_error {
                return Err(PlanError::Rejected {
                    what,
                    first,
                    last: error,
                });
            }
            tracing::warn!("{what} answer rejected ({error}); asking once more");
            messages.push(Message::assistant(&first_content.unwrap_or_default()));
            messages.push(Message::user(vec![Part::Text(format!(
                "Your answer was rejected: {error}. Answer again with one corrected JSON object in the same format."
            ))]));
            first_error = Some(error);
        }
    }

    /// Instruction + front image → plan. The plan id is a content hash of both, so the
    /// same inputs give the same id (replays compare byte for byte).
    pub async fn decompose(&self, instruction: &str, front: &RgbImage) -> Result<Plan, PlanError> {
        let instruction = instruction.trim();
        if instruction.is_empty() {
            return Err(PlanError::Input("the instruction is empty".into()));
        }
        let width = self.v.config.annotation.front_width_px;
        let front = if front.width() > width {
            let height = (f64::from(front.height()) * f64::from(width) / f64::from(front.width()))
                .round()
                .max(1.0) as u32;
            crate::annotate::scale(front, width, height)
        } else {
            front.clone()
        };
        let png = encode_png(&front);
        let text = fill(
            &self.prompts().decompose,
            &[
                ("instruction", instruction.to_string()),
                (
                    "max_subtasks",
                    self.v.config.validation.max_subtasks.to_string(),
                ),
            ],
        );
        let rules = self.v.config.validation;
        let answer: DecompositionAnswer = self
            .ask(
                "decomposition",
                vec![Message::user(vec![
                    Part::Text(text),
                    Part::Png(png.clone()),
                ])],
                &decomposition_schema(),
                |c| parse_decomposition(c, &rules),
                vote_decompositions,
            )
            .await?;
        let mut h = Sha256::new();
        h.update(instruction.as_bytes());
        h.update(&png);
        Ok(Plan {
            plan_id: format!("plan-{}", &hex(&h.finalize())[..12]),
            instruction: instruction.to_string(),
            subtasks: answer.subtasks,
            reasoning: answer.reasoning,
            source: self.source().into(),
        })
    }

    /// The path for sub-task `index` of `plan`, from the top-down view and the end
    /// effector's position (base frame).
    pub async fn trajectory(
        &self,
        plan: &Plan,
        index: usize,
        view: &View,
        ee_in_base: &Point3<f64>,
    ) -> Result<Trajectory, PlanError> {
        let subtask = plan.subtasks.get(index).ok_or_else(|| {
            PlanError::Input(format!(
                "sub-task {index} of a plan with {}",
                plan.subtasks.len()
            ))
        })?;
        let (w, h) = view.rgb.dimensions();
        if view.height_m.len() != (w * h) as usize || w == 0 {
            return Err(PlanError::Input(format!(
                "top-down view {w}x{h} with a height map of {} values",
                view.height_m.len()
            )));
        }
        let grid = &self.v.grid;
        let start = grid.nearest_cell(ee_in_base);
        let images = prompt_images(&view.rgb, grid, &self.v.config.annotation, Some(start));
        let [rows, cols, levels] = grid.dims();
        let lo = grid.min_in_base().z;
        let step = (grid.max_in_base().z - lo) / f64::from(levels);
        let legend: Vec<String> = (0..levels)
            .map(|k| {
                format!(
                    "  level {k}: {:.0} to {:.0} cm above the table",
                    f64::from(k) * step * 100.0,
                    f64::from(k + 1) * step * 100.0
                )
            })
            .collect();
        let ids: Vec<String> = (0..rows)
            .flat_map(|i| (0..cols).map(move |j| (i, j)))
            .map(|(i, j)| grid.cell_id(i, j))
            .collect();
        let plan_text: Vec<String> = plan
            .subtasks
            .iter()
            .enumerate()
            .map(|(n, s)| {
                format!(
                    "{}. {} ({})",
                    n + 1,
                    s.description,
                    s.ends_with_gripper.as_str()
                )
            })
            .collect();
        let text = fill(
            &self.prompts().trajectory,
            &[
                (
                    "columns",
                    format!(
                        "a to {}",
                        grid.cell_id(0, cols - 1).trim_end_matches(char::is_numeric)
                    ),
                ),
                ("rows", format!("1 to {rows}")),
                ("levels", levels.to_string()),
                ("top_level", (levels - 1).to_string()),
                ("level_legend", legend.join("\n")),
                ("heights", cell_levels_text(view, grid)),
                (
                    "plan",
                    format!("\"{}\": {}", plan.instruction, plan_text.join("; ")),
                ),
                ("subtask", subtask.description.clone()),
                ("subtask_number", (index + 1).to_string()),
                ("subtask_count", plan.subtasks.len().to_string()),
                (
                    "ends_with_gripper",
                    match subtask.ends_with_gripper {
                        GripperEvent::Close => "close".into(),
                        GripperEvent::Open => "open".into(),
                    },
                ),
                ("start_cell", grid.cell_id(start.i, start.j)),
                ("start_level", start.k.to_string()),
                ("cell_ids", ids.join(", ")),
                (
                    "max_waypoints",
                    self.v.config.validation.max_waypoints.to_string(),
                ),
            ],
        );
        let rules = self.v.config.validation;
        let answer: TrajectoryAnswer = self
            .ask(
                "trajectory",
                vec![Message::user(vec![
                    Part::Text(text),
                    Part::Png(encode_png(&images.raw)),
                    Part::Png(encode_png(&images.annotated)),
                ])],
                &trajectory_schema(grid),
                |c| parse_trajectory(c, grid, &rules, start),
                |answers: &[TrajectoryAnswer]| {
                    let paths: Vec<Vec<Cell>> = answers.iter().map(|a| a.cells.clone()).collect();
                    vote_paths(&paths)
                },
            )
            .await?;
        Ok(Trajectory {
            subtask_index: index,
            cells: answer.cells,
            answered: answer.answered,
            reasoning: answer.reasoning,
            prompt: Some(images),
            source: self.source().into(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn templates_fill_only_their_placeholders() {
        let t = fill("a {x} {\"json\": 1} {y}", &[("x", "1".into())]);
        assert_eq!(t, "a 1 {\"json\": 1} {y}");
    }

    #[test]
    fn cell_levels_follow_the_height_map() {
        let grid = crate::config::PlannerConfig::embedded()
            .validate()
            .unwrap()
            .grid;
        let (w, h) = (60u32, 60u32);
        let mut height_m = vec![0f32; (w * h) as usize];
        // A 20 cm tower in cell c4 (column 2, row index 3): image x 20..30, y 20..30.
        for v in 20..30 {
            for u in 20..30 {
                height_m[(v * w + u) as usize] = 0.2;
            }
        }
        let view = View {
            rgb: RgbImage::new(w, h),
            height_m,
        };
        let text = cell_levels_text(&view, &grid);
        // Levels are 0.5 m / 6 = 8.3 cm: 20 cm is level 2.
        assert_eq!(text, "c4 20 cm (level 2); every other cell is bare table");
        let flat = View {
            rgb: RgbImage::new(w, h),
            height_m: vec![0.0; (w * h) as usize],
        };
        assert_eq!(
            cell_levels_text(&flat, &grid),
            "nothing rises above the table anywhere"
        );
    }
}
