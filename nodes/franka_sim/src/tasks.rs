//! The twin's tasks: randomised scenes from a seed, gripper-delimited sub-tasks (the
//! paper's definition: each sub-task ends when the gripper closes or opens) and their
//! success tests, evaluated on ground-truth object poses.

use std::fmt;
use std::str::FromStr;

use nalgebra::{UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Which task the cell is set up for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TaskKind {
    /// Stack `n` blocks, one after another, on the base block at the table centre.
    Stack(usize),
    /// Put `n` blocks into the bowl.
    Bowl(usize),
}

impl TaskKind {
    pub const ALL: [&'static str; 6] = ["stack1", "stack2", "stack4", "bowl1", "bowl2", "bowl3"];

    /// Blocks the robot moves.
    pub fn moved_blocks(&self) -> usize {
        match *self {
            TaskKind::Stack(n) | TaskKind::Bowl(n) => n,
        }
    }

    /// The blocks the task itself places in the scene (a stack's base included).
    pub fn task_blocks(&self) -> usize {
        match *self {
            TaskKind::Stack(n) => n + 1,
            TaskKind::Bowl(n) => n,
        }
    }

    /// Most distractor blocks the scene can hold: each needs a palette colour no task
    /// block has, so that "the red block" stays one block.
    pub fn max_distractor_blocks(&self) -> usize {
        PALETTE.len().saturating_sub(self.task_blocks())
    }
}

impl FromStr for TaskKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "stack1" => Ok(TaskKind::Stack(1)),
            "stack2" => Ok(TaskKind::Stack(2)),
            "stack4" => Ok(TaskKind::Stack(4)),
            "bowl1" => Ok(TaskKind::Bowl(1)),
            "bowl2" => Ok(TaskKind::Bowl(2)),
            "bowl3" => Ok(TaskKind::Bowl(3)),
            other => Err(format!(
                "unknown task {other:?}; the tasks are {}",
                TaskKind::ALL.join(", ")
            )),
        }
    }
}

impl fmt::Display for TaskKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            TaskKind::Stack(n) => write!(f, "stack{n}"),
            TaskKind::Bowl(n) => write!(f, "bowl{n}"),
        }
    }
}

/// Optional variations for robustness runs (Colosseum-style).
#[derive(Debug, Clone, Copy, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Variations {
    /// Cube edge length range [m]; equal bounds = fixed size.
    pub block_size_m: [f64; 2],
    /// Draw block colours at random from the palette instead of in palette order.
    pub random_block_colors: bool,
    /// Table colour jitter (0 = the configured colour).
    pub table_color_jitter: f32,
    /// Blocks no sub-task touches, each of a colour no task block has (RLBench's stacking
    /// scenes have them): the images alone no longer say which block to pick.
    #[serde(default)]
    pub distractor_blocks: usize,
}

impl Variations {
    /// Whether `task`'s scenes can hold these variations: each distractor needs a palette
    /// colour no task block has. The message says what to change.
    pub fn check_for_task(&self, task: TaskKind) -> Result<(), String> {
        let (asked, most) = (self.distractor_blocks, task.max_distractor_blocks());
        if asked > most {
            return Err(format!(
                "{asked} distractors, but {task}'s own blocks leave {most} of the palette's {} \
                 colours free",
                PALETTE.len()
            ));
        }
        Ok(())
    }
}

impl Default for Variations {
    fn default() -> Self {
        Self {
            block_size_m: [0.04, 0.04],
            random_block_colors: false,
            table_color_jitter: 0.0,
            distractor_blocks: 0,
        }
    }
}

/// Shapes the scene knows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ObjectKind {
    Cube { half_size_m: f64 },
    Bowl { radius_m: f64, height_m: f64 },
}

/// An object placed in the scene (initial pose).
#[derive(Debug, Clone)]
pub struct SceneObject {
    pub name: String,
    /// Colour name used in instructions ("red").
    pub color_name: String,
    pub kind: ObjectKind,
    pub position_m: [f64; 3],
    pub yaw_rad: f64,
    pub rgba: [f32; 4],
}

/// Named colours for blocks, in the order they are used.
pub const PALETTE: [(&str, [f32; 4]); 6] = [
    ("red", [0.85, 0.1, 0.1, 1.0]),
    ("green", [0.1, 0.7, 0.2, 1.0]),
    ("blue", [0.1, 0.25, 0.85, 1.0]),
    ("yellow", [0.9, 0.8, 0.1, 1.0]),
    ("magenta", [0.8, 0.1, 0.7, 1.0]),
    ("cyan", [0.1, 0.75, 0.8, 1.0]),
];

pub const TABLE_RGBA: [f32; 4] = [0.62, 0.52, 0.40, 1.0];
const BOWL_RGBA: [f32; 4] = [0.92, 0.92, 0.9, 1.0];

/// Which gripper event ends a sub-task.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GripperEvent {
    Close,
    Open,
}

impl GripperEvent {
    pub fn as_str(&self) -> &'static str {
        match self {
            GripperEvent::Close => "close",
            GripperEvent::Open => "open",
        }
    }
}

/// What a sub-task does; the success test follows from it.
#[derive(Debug, Clone, PartialEq)]
pub enum SubTaskGoal {
    /// Grasp object `object` (index into the scene's objects).
    Grasp { object: usize },
    /// Release object `object` on top of `on` at `level` blocks above the table (stacking).
    PlaceOn {
        object: usize,
        on: usize,
        level: usize,
    },
    /// Release object `object` inside the bowl `bowl`.
    PlaceIn { object: usize, bowl: usize },
}

/// One gripper-delimited sub-task.
#[derive(Debug, Clone)]
pub struct SubTaskSpec {
    pub description: String,
    pub ends_with: GripperEvent,
    pub goal: SubTaskGoal,
}

/// A randomised episode: the scene and its sub-tasks.
#[derive(Debug, Clone)]
pub struct Episode {
    pub task: TaskKind,
    pub seed: u64,
    pub instruction: String,
    pub objects: Vec<SceneObject>,
    pub subtasks: Vec<SubTaskSpec>,
    pub table_rgba: [f32; 4],
}

/// Where objects may start on the table (base frame) [m].
const SPAWN_X_M: [f64; 2] = [0.38, 0.66];
const SPAWN_Y_M: [f64; 2] = [-0.22, 0.22];
/// Minimum distance between object centres at start [m].
const MIN_SEPARATION_M: f64 = 0.10;
const BOWL_RADIUS_M: f64 = 0.075;
const BOWL_HEIGHT_M: f64 = 0.04;

fn sample_free(rng: &mut ChaCha8Rng, taken: &[([f64; 2], f64)], radius: f64) -> [f64; 2] {
    for _ in 0..1000 {
        let p = [
            rng.gen_range(SPAWN_X_M[0]..SPAWN_X_M[1]),
            rng.gen_range(SPAWN_Y_M[0]..SPAWN_Y_M[1]),
        ];
        if taken.iter().all(|(q, r)| {
            ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt()
                >= MIN_SEPARATION_M.max(radius + r)
        }) {
            return p;
        }
    }
    // The spawn area is large enough for every task; this is unreachable in practice.
    [SPAWN_X_M[0], SPAWN_Y_M[0]]
}

fn draw_block_size_m(rng: &mut ChaCha8Rng, variations: &Variations) -> f64 {
    let [lo, hi] = variations.block_size_m;
    if hi > lo {
        rng.gen_range(lo..hi)
    } else {
        lo
    }
}

impl Episode {
    /// The episode for `seed`: same seed, same scene.
    pub fn generate(task: TaskKind, seed: u64, variations: &Variations) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x7464_705f_7369_6d00);
        let mut palette: Vec<usize> = (0..PALETTE.len()).collect();
        if variations.random_block_colors {
            for i in (1..palette.len()).rev() {
                palette.swap(i, rng.gen_range(0..=i));
            }
        }
        let sizes: Vec<f64> = (0..task.moved_blocks() + 1)
            .map(|_| draw_block_size_m(&mut rng, variations))
            .collect();
        let mut taken: Vec<([f64; 2], f64)> = Vec::new();
        let mut objects = Vec::new();
        let cube = |name: String, color: usize, size: f64, xy: [f64; 2], yaw: f64| {
            let (color_name, rgba) = PALETTE[palette[color % palette.len()]];
            SceneObject {
                name,
                color_name: color_name.into(),
                kind: ObjectKind::Cube {
                    half_size_m: size / 2.0,
                },
                position_m: [xy[0], xy[1], size / 2.0],
                yaw_rad: yaw,
                rgba,
            }
        };
        let mut subtasks = Vec::new();
        let mut instruction;
        match task {
            TaskKind::Stack(n) => {
                // The base block sits near the table centre; the others around it.
                let base_xy = [
                    0.52 + rng.gen_range(-0.03..0.03),
                    rng.gen_range(-0.03..0.03),
                ];
                taken.push((base_xy, 0.03));
                let yaw = rng.gen_range(-0.6..0.6);
                objects.push(cube("block0".into(), 0, sizes[0], base_xy, yaw));
                for (i, &size) in sizes.iter().enumerate().skip(1) {
                    let xy = sample_free(&mut rng, &taken, 0.03);
                    taken.push((xy, 0.03));
                    let yaw = rng.gen_range(-0.6..0.6);
                    objects.push(cube(format!("block{i}"), i, size, xy, yaw));
                }
                let base_color = objects[0].color_name.clone();
                let mut below = base_color.clone();
                for (i, object) in objects.iter().enumerate().skip(1) {
                    let color = object.color_name.clone();
                    subtasks.push(SubTaskSpec {
                        description: format!("pick up the {color} block"),
                        ends_with: GripperEvent::Close,
                        goal: SubTaskGoal::Grasp { object: i },
                    });
                    subtasks.push(SubTaskSpec {
                        description: format!("stack the {color} block on the {below} block"),
                        ends_with: GripperEvent::Open,
                        goal: SubTaskGoal::PlaceOn {
                            object: i,
                            on: i - 1,
                            level: i,
                        },
                    });
                    below = color;
                }
                instruction = if n == 1 {
                    format!(
                        "stack the {} block on the {base_color} block",
                        objects[1].color_name
                    )
                } else {
                    format!("stack {n} blocks on the {base_color} block")
                };
            }
            TaskKind::Bowl(n) => {
                let bowl_xy = sample_free(&mut rng, &taken, BOWL_RADIUS_M);
                taken.push((bowl_xy, BOWL_RADIUS_M + 0.02));
                objects.push(SceneObject {
                    name: "bowl".into(),
                    color_name: "white".into(),
                    kind: ObjectKind::Bowl {
                        radius_m: BOWL_RADIUS_M,
                        height_m: BOWL_HEIGHT_M,
                    },
                    position_m: [bowl_xy[0], bowl_xy[1], 0.0],
                    yaw_rad: 0.0,
                    rgba: BOWL_RGBA,
                });
                for i in 1..=n {
                    let xy = sample_free(&mut rng, &taken, 0.03);
                    taken.push((xy, 0.03));
                    let yaw = rng.gen_range(-0.6..0.6);
                    objects.push(cube(format!("block{i}"), i - 1, sizes[i], xy, yaw));
                    let color = objects[i].color_name.clone();
                    subtasks.push(SubTaskSpec {
                        description: format!("pick up the {color} block"),
                        ends_with: GripperEvent::Close,
                        goal: SubTaskGoal::Grasp { object: i },
                    });
                    subtasks.push(SubTaskSpec {
                        description: format!("put the {color} block in the bowl"),
                        ends_with: GripperEvent::Open,
                        goal: SubTaskGoal::PlaceIn { object: i, bowl: 0 },
                    });
                }
                instruction = if n == 1 {
                    format!("put the {} block in the bowl", objects[1].color_name)
                } else {
                    format!("put the {n} blocks in the bowl")
                };
            }
        }
        let jitter = variations.table_color_jitter;
        let mut table_rgba = TABLE_RGBA;
        if jitter > 0.0 {
            for c in &mut table_rgba[..3] {
                *c = (*c + rng.gen_range(-jitter..jitter)).clamp(0.0, 1.0);
            }
        }
        // Drawn last, so that a scene without distractors is the one it always was.
        let distractors = variations
            .distractor_blocks
            .min(task.max_distractor_blocks());
        for k in 0..distractors {
            let size = draw_block_size_m(&mut rng, variations);
            let xy = sample_free(&mut rng, &taken, 0.03);
            taken.push((xy, 0.03));
            let yaw = rng.gen_range(-0.6..0.6);
            let color = task.task_blocks() + k;
            objects.push(cube(format!("distractor{k}"), color, size, xy, yaw));
        }
        if distractors > 0 && task.moved_blocks() > 1 {
            // "stack 2 blocks" no longer says which: name them.
            // Both kinds put the moved blocks at 1..=n (a stack's base, a bowl at 0).
            let moved: Vec<&str> = objects[1..=task.moved_blocks()]
                .iter()
                .map(|o| o.color_name.as_str())
                .collect();
            let (last, rest) = moved.split_last().expect("two or more moved blocks");
            let names = format!("{} and {last} blocks", rest.join(", "));
            instruction = match task {
                TaskKind::Stack(_) => {
                    format!("stack the {names} on the {} block", objects[0].color_name)
                }
                TaskKind::Bowl(_) => format!("put the {names} in the bowl"),
            };
        }
        Episode {
            task,
            seed,
            instruction,
            objects,
            subtasks,
            table_rgba,
        }
    }
}

/// Ground truth the success tests read: each object's position and orientation, and
/// whether the gripper holds it.
#[derive(Debug, Clone)]
pub struct ObjectState {
    pub position_m: Vector3<f64>,
    pub orientation: UnitQuaternion<f64>,
}

/// The verdict on one sub-task, evaluated right after its gripper event (and, for
/// placements, once the object has settled).
pub fn subtask_succeeded(
    episode: &Episode,
    goal: &SubTaskGoal,
    objects: &[ObjectState],
    held: Option<usize>,
) -> bool {
    match *goal {
        SubTaskGoal::Grasp { object } => held == Some(object),
        SubTaskGoal::PlaceOn { object, on, level } => {
            let p = objects[object].position_m;
            let base = objects[on].position_m;
            let size = cube_size(episode, object);
            let expected_z = stacked_centre_z(episode, object, level);
            held != Some(object)
                && ((p.x - base.x).powi(2) + (p.y - base.y).powi(2)).sqrt() < 0.6 * size
                && (p.z - expected_z).abs() < 0.01
                && upright(&objects[object].orientation)
        }
        SubTaskGoal::PlaceIn { object, bowl } => {
            let p = objects[object].position_m;
            let b = objects[bowl].position_m;
            let ObjectKind::Bowl { radius_m, height_m } = episode.objects[bowl].kind else {
                return false;
            };
            held != Some(object)
                && ((p.x - b.x).powi(2) + (p.y - b.y).powi(2)).sqrt() < radius_m
                && p.z < b.z + height_m
        }
    }
}

/// The episode is done when every placement holds at the end (a later sub-task must not
/// undo an earlier one).
pub fn episode_succeeded(episode: &Episode, objects: &[ObjectState], held: Option<usize>) -> bool {
    episode
        .subtasks
        .iter()
        .filter(|s| s.ends_with == GripperEvent::Open)
        .all(|s| subtask_succeeded(episode, &s.goal, objects, held))
}

/// The height of `object`'s centre once it rests on a stack of `level` blocks (block i
/// of the episode is the stack's level i) [m].
pub fn stacked_centre_z(episode: &Episode, object: usize, level: usize) -> f64 {
    (0..level).map(|i| cube_size(episode, i)).sum::<f64>() + cube_size(episode, object) / 2.0
}

/// A cube's edge length; 0 for a bowl [m].
pub fn cube_size(episode: &Episode, object: usize) -> f64 {
    match episode.objects[object].kind {
        ObjectKind::Cube { half_size_m } => 2.0 * half_size_m,
        ObjectKind::Bowl { .. } => 0.0,
    }
}

fn upright(q: &UnitQuaternion<f64>) -> bool {
    // Any face up: the body z axis (or x or y) is within ~15 degrees of the world z.
    let r = q.to_rotation_matrix();
    (0..3).any(|c| r.matrix()[(2, c)].abs() > 0.96)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_scene_and_sub_tasks_alternate_close_open() {
        for name in TaskKind::ALL {
            let task: TaskKind = name.parse().unwrap();
            let a = Episode::generate(task, 7, &Variations::default());
            let b = Episode::generate(task, 7, &Variations::default());
            assert_eq!(a.objects.len(), b.objects.len());
            for (x, y) in a.objects.iter().zip(&b.objects) {
                assert_eq!(x.position_m, y.position_m);
            }
            assert_eq!(a.subtasks.len(), 2 * task.moved_blocks());
            for (i, s) in a.subtasks.iter().enumerate() {
                let want = if i % 2 == 0 {
                    GripperEvent::Close
                } else {
                    GripperEvent::Open
                };
                assert_eq!(s.ends_with, want, "{name} sub-task {i}");
            }
            let c = Episode::generate(task, 8, &Variations::default());
            assert_ne!(a.objects[1].position_m, c.objects[1].position_m);
        }
    }

    #[test]
    fn objects_start_apart_inside_the_spawn_area() {
        for seed in 0..50 {
            let e = Episode::generate(TaskKind::Stack(4), seed, &Variations::default());
            assert_objects_apart(&e);
        }
    }

    fn assert_objects_apart(e: &Episode) {
        for (i, a) in e.objects.iter().enumerate() {
            for b in &e.objects[i + 1..] {
                let d = ((a.position_m[0] - b.position_m[0]).powi(2)
                    + (a.position_m[1] - b.position_m[1]).powi(2))
                .sqrt();
                assert!(
                    d >= MIN_SEPARATION_M - 1e-9,
                    "{} seed {}: {} and {} {d} m apart",
                    e.task,
                    e.seed,
                    a.name,
                    b.name
                );
            }
        }
    }

    #[test]
    fn stacking_success_needs_the_right_height_and_place() {
        let e = Episode::generate(TaskKind::Stack(1), 1, &Variations::default());
        let base = Vector3::new(0.5, 0.0, 0.02);
        let state = |p: Vector3<f64>| {
            vec![
                ObjectState {
                    position_m: base,
                    orientation: UnitQuaternion::identity(),
                },
                ObjectState {
                    position_m: p,
                    orientation: UnitQuaternion::identity(),
                },
            ]
        };
        let goal = &e.subtasks[1].goal;
        assert!(subtask_succeeded(
            &e,
            goal,
            &state(Vector3::new(0.505, 0.0, 0.06)),
            None
        ));
        assert!(
            !subtask_succeeded(&e, goal, &state(Vector3::new(0.505, 0.0, 0.06)), Some(1)),
            "still held"
        );
        assert!(
            !subtask_succeeded(&e, goal, &state(Vector3::new(0.56, 0.0, 0.02)), None),
            "beside"
        );
        assert!(
            !subtask_succeeded(&e, goal, &state(Vector3::new(0.5, 0.0, 0.10)), None),
            "floating"
        );
    }

    #[test]
    fn distractors_are_extra_blocks_of_colours_no_task_block_has() {
        let none = Variations::default();
        let with = |n| Variations {
            distractor_blocks: n,
            random_block_colors: true,
            ..Variations::default()
        };
        for name in TaskKind::ALL {
            let task: TaskKind = name.parse().unwrap();
            for seed in 0..20 {
                let plain = Episode::generate(task, seed, &none);
                let e = Episode::generate(task, seed, &with(2));
                let n = 2.min(task.max_distractor_blocks());
                assert_eq!(
                    e.objects.len(),
                    plain.objects.len() + n,
                    "{name} seed {seed}"
                );
                let extra = &e.objects[plain.objects.len()..];
                assert!(extra.iter().all(|o| o.name.starts_with("distractor")));
                let mut colours: Vec<&str> = e
                    .objects
                    .iter()
                    .filter(|o| matches!(o.kind, ObjectKind::Cube { .. }))
                    .map(|o| o.color_name.as_str())
                    .collect();
                colours.sort_unstable();
                colours.dedup();
                assert_eq!(colours.len(), task.task_blocks() + n, "{name} seed {seed}");
                assert_objects_apart(&e);
                // The instruction names every block it moves.
                for s in &e.subtasks {
                    if let SubTaskGoal::Grasp { object } = s.goal {
                        assert!(
                            e.instruction.contains(&e.objects[object].color_name),
                            "{name} seed {seed}: {:?}",
                            e.instruction
                        );
                    }
                }
            }
        }
        // No distractors asked for: the scene it always was, same draws.
        let a = Episode::generate(TaskKind::Stack(2), 3, &none);
        let b = Episode::generate(TaskKind::Stack(2), 3, &with(0));
        assert_eq!(a.instruction, "stack 2 blocks on the red block");
        assert_eq!(a.objects.len(), b.objects.len());
        let c = Episode::generate(
            TaskKind::Stack(2),
            3,
            &Variations {
                distractor_blocks: 3,
                ..none
            },
        );
        for (x, y) in a.objects.iter().zip(&c.objects) {
            assert_eq!((x.position_m, &x.color_name), (y.position_m, &y.color_name));
        }
        assert_eq!(c.table_rgba, a.table_rgba);
    }

    #[test]
    fn unknown_task_names_list_the_known_ones() {
        let e = "stack3".parse::<TaskKind>().unwrap_err();
        assert!(
            e.contains("stack1, stack2, stack4, bowl1, bowl2, bowl3"),
            "{e}"
        );
    }
}
