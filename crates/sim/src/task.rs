//! The tasks: layouts, variations, sequential milestones and the paper's score.
//!
//! Each task is shaped like one of the paper's and scored the same way: milestones are reached in
//! order; each has a predicate on simulator state ([`WorldState`]) and latches once true; a later
//! milestone counts only after all earlier ones. A rollout ends at the time limit, on success (all
//! milestones) or on a fall (pelvis below [`FALL_HEIGHT`] or tilted past [`FALL_TILT`]). The score
//! of a task over `n` rollouts is `100 * sum(points) / (n * max_points)` ([`score`]).
//!
//! Grasping is a weld between a hand and an object: it switches on when the grip command closes
//! with the palm within [`GRASP_DISTANCE`] of the object's surface, and off when the grip opens.
//! The two-handed box needs both welds.
//!
//! World frame: Z up, the robot starts near the origin facing +X, tables are solid blocks.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::scene::{Hand, ObjectSpec, SceneSpec, Shape, StaticBox};

/// A grip closing with the palm farther than this from the object's surface grasps nothing, m.
pub const GRASP_DISTANCE: f64 = 0.05;
/// Pelvis below this height is a fall, m.
pub const FALL_HEIGHT: f64 = 0.3;
/// Pelvis tilt (angle of its Z axis from vertical) past this is a fall, rad.
pub const FALL_TILT: f64 = 1.0;
/// Seeds at or above this are evaluation seeds; demonstrations use seeds below it.
pub const EVAL_SEED_BASE: u64 = 1_000_000;
/// Committed evaluation initial states per task.
pub const EVAL_STATES: usize = 50;
/// The committed evaluation initial states of every task, like LIBERO's fixed init states.
pub const EVAL_STATES_JSON: &str = include_str!("../assets/eval_states.json");

/// The four tasks.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, PartialOrd, Ord)]
#[serde(rename_all = "kebab-case")]
pub enum TaskKind {
    /// Lift a box with both hands, carry it to the other table, place it.
    BoxTransfer,
    /// Two toys from a low stand into a container, bending.
    ToyPickup,
    /// Kneel, grasp a toy from the floor, stand up, place it into a box.
    KneelingToyStorage,
    /// One toy from a table into a container on the other table.
    ToyTransfer,
}

impl TaskKind {
    /// All tasks.
    pub const ALL: [TaskKind; 4] = [TaskKind::BoxTransfer, TaskKind::ToyPickup, TaskKind::KneelingToyStorage, TaskKind::ToyTransfer];

    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            TaskKind::BoxTransfer => "box-transfer",
            TaskKind::ToyPickup => "toy-pickup",
            TaskKind::KneelingToyStorage => "kneeling-toy-storage",
            TaskKind::ToyTransfer => "toy-transfer",
        }
    }

    /// Parses a command-line name.
    pub fn parse(s: &str) -> Option<TaskKind> {
        TaskKind::ALL.into_iter().find(|t| t.name() == s)
    }

    /// Episode time limit, s.
    pub fn time_limit(self) -> f64 {
        match self {
            TaskKind::BoxTransfer | TaskKind::ToyTransfer => 30.0,
            TaskKind::ToyPickup | TaskKind::KneelingToyStorage => 40.0,
        }
    }

    /// The milestones in order, with their points.
    pub fn milestones(self) -> Vec<(&'static str, f64)> {
        match self {
            TaskKind::BoxTransfer => vec![("lift", 5.0), ("transport", 5.0), ("place", 5.0)],
            TaskKind::ToyPickup => vec![("grasp-1", 5.0), ("place-1", 5.0), ("grasp-2", 5.0), ("place-2", 5.0)],
            TaskKind::KneelingToyStorage => vec![("kneel", 2.5), ("grasp", 5.0), ("stand", 2.5), ("place", 5.0)],
            TaskKind::ToyTransfer => vec![("grasp", 5.0), ("transport", 5.0), ("place", 5.0)],
        }
    }

    /// The scene camera that shows the task best from outside (`overview` looks from the front
    /// right, `overview_left` from the front left, past the kneeling task's side table).
    pub fn overview_camera(self) -> &'static str {
        match self {
            TaskKind::KneelingToyStorage | TaskKind::ToyPickup => "overview_left",
            _ => "overview",
        }
    }

    /// Sum of the milestones' points.
    pub fn max_points(self) -> f64 {
        self.milestones().iter().map(|m| m.1).sum()
    }
}

/// A task name that is none of [`TaskKind::ALL`].
#[derive(Debug, thiserror::Error)]
#[error("unknown task {0:?}; tasks: box-transfer, toy-pickup, kneeling-toy-storage, toy-transfer")]
pub struct UnknownTask(pub String);

impl std::str::FromStr for TaskKind {
    type Err = UnknownTask;
    fn from_str(s: &str) -> Result<TaskKind, UnknownTask> {
        TaskKind::parse(s).ok_or_else(|| UnknownTask(s.to_string()))
    }
}

/// The tasks a command runs: one, or `all` four.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TaskSet {
    /// One task.
    One(TaskKind),
    /// All of [`TaskKind::ALL`].
    All,
}

impl TaskSet {
    /// The tasks, in [`TaskKind::ALL`] order.
    pub fn tasks(self) -> Vec<TaskKind> {
        match self {
            TaskSet::One(t) => vec![t],
            TaskSet::All => TaskKind::ALL.to_vec(),
        }
    }
}

impl std::str::FromStr for TaskSet {
    type Err = UnknownTask;
    fn from_str(s: &str) -> Result<TaskSet, UnknownTask> {
        if s == "all" {
            Ok(TaskSet::All)
        } else {
            s.parse().map(TaskSet::One)
        }
    }
}

/// Colours of the variations.
pub const COLORS: [(&str, [f64; 4]); 5] = [
    ("red", [0.85, 0.15, 0.12, 1.0]),
    ("green", [0.15, 0.7, 0.2, 1.0]),
    ("blue", [0.15, 0.3, 0.85, 1.0]),
    ("yellow", [0.95, 0.85, 0.1, 1.0]),
    ("purple", [0.55, 0.2, 0.7, 1.0]),
];
/// Colours used by demonstrations; the rest are unseen.
pub const SEEN_COLORS: usize = 3;
/// Container or target shift of the unseen variations, m (along Y).
pub const CONTAINER_SHIFT: f64 = 0.15;

/// Whether a variation appears in demonstrations.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Split {
    /// In demonstrations and evaluation.
    Seen,
    /// Evaluation only (generalization).
    Unseen,
}

/// Object colour and shape and the container's shift.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Variation {
    /// Index into [`COLORS`].
    pub color: usize,
    /// Toy shape (the box task's box is always a cube).
    pub shape: Shape,
    /// Container (or target table) shift along Y, m.
    pub container_shift: f64,
}

impl Variation {
    /// Seen when the colour is seen, the shape is a cube or cylinder and there is no shift.
    pub fn split(&self) -> Split {
        if self.color < SEEN_COLORS && self.shape != Shape::Sphere && self.container_shift == 0.0 {
            Split::Seen
        } else {
            Split::Unseen
        }
    }

    /// A random variation of the given split.
    pub fn sample(rng: &mut ChaCha8Rng, split: Split) -> Variation {
        match split {
            Split::Seen => Variation {
                color: rng.gen_range(0..SEEN_COLORS),
                shape: if rng.gen_bool(0.5) { Shape::Cube } else { Shape::Cylinder },
                container_shift: 0.0,
            },
            Split::Unseen => {
                // At least one unseen factor; each factor is unseen with probability 1/2 otherwise.
                let which = rng.gen_range(0..3);
                let color = if which == 0 || rng.gen_bool(0.5) { rng.gen_range(SEEN_COLORS..COLORS.len()) } else { rng.gen_range(0..SEEN_COLORS) };
                let shape = if which == 1 || rng.gen_bool(0.5) { Shape::Sphere } else { Shape::Cube };
                let shift = if which == 2 || rng.gen_bool(0.5) { if rng.gen_bool(0.5) { CONTAINER_SHIFT } else { -CONTAINER_SHIFT } } else { 0.0 };
                Variation { color, shape, container_shift: shift }
            }
        }
    }
}

/// Everything random about an episode, drawn from its seed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct InitState {
    /// Task.
    pub task: TaskKind,
    /// The seed it was drawn from.
    pub seed: u64,
    /// Variation.
    pub variation: Variation,
    /// Robot start (x, y, yaw), m and rad.
    pub robot: [f64; 3],
    /// Offsets of the objects from their nominal places (x, y), m.
    pub object_jitter: Vec<[f64; 2]>,
}

impl InitState {
    /// The initial state of `seed`; demonstration seeds draw seen variations, evaluation seeds
    /// ([`EVAL_SEED_BASE`] and up) alternate seen and unseen.
    pub fn from_seed(task: TaskKind, seed: u64) -> InitState {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ ((task as u64) << 56));
        let split = if seed >= EVAL_SEED_BASE && (seed - EVAL_SEED_BASE) % 2 == 1 { Split::Unseen } else { Split::Seen };
        let mut variation = Variation::sample(&mut rng, split);
        if task == TaskKind::BoxTransfer {
            // The box is always a cube: an unseen box variation needs another unseen factor.
            variation.shape = Shape::Cube;
            if split == Split::Unseen && variation.split() == Split::Seen {
                variation.color = SEEN_COLORS + (seed as usize % (COLORS.len() - SEEN_COLORS));
            }
        }
        let robot = [rng.gen_range(-0.03..0.03), rng.gen_range(-0.03..0.03), rng.gen_range(-0.05..0.05)];
        let object_jitter = (0..task_layout_objects(task)).map(|_| [rng.gen_range(-0.025..0.025), rng.gen_range(-0.025..0.025)]).collect();
        InitState { task, seed, variation, robot, object_jitter }
    }

    /// The committed evaluation states of a task ([`EVAL_STATES_JSON`], drawn once from seeds
    /// `EVAL_SEED_BASE .. + EVAL_STATES`): the random draws are fixed data, so changing the
    /// generator cannot silently change what evaluation starts from (a test compares the two).
    pub fn evaluation(task: TaskKind) -> Vec<InitState> {
        let all: Vec<InitState> = serde_json::from_str(EVAL_STATES_JSON).expect("the committed evaluation states parse (tested)");
        all.into_iter().filter(|s| s.task == task).collect()
    }

    /// The evaluation states as the generator draws them today (what [`EVAL_STATES_JSON`] holds).
    pub fn draw_evaluation(task: TaskKind) -> Vec<InitState> {
        (0..EVAL_STATES as u64).map(|k| InitState::from_seed(task, EVAL_SEED_BASE + k)).collect()
    }
}

fn task_layout_objects(task: TaskKind) -> usize {
    match task {
        TaskKind::ToyPickup => 2,
        _ => 1,
    }
}

/// An axis-aligned place on a surface where an object counts as placed.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Zone {
    /// Centre (x, y), m.
    pub center: [f64; 2],
    /// Half extents (x, y), m.
    pub half: [f64; 2],
    /// Height of the surface inside the zone, m.
    pub floor: f64,
    /// Top of the container walls (the surface plus a margin for open zones), m.
    pub rim: f64,
    /// A container: an object counts only fully inside its walls, below the rim.
    pub walls: bool,
}

impl Zone {
    /// Whether a point is over the zone, with `margin` of slack.
    pub fn contains_xy(&self, p: [f64; 3], margin: f64) -> bool {
        (p[0] - self.center[0]).abs() <= self.half[0] + margin && (p[1] - self.center[1]).abs() <= self.half[1] + margin
    }
}

/// A task's concrete scene for one initial state.
#[derive(Clone, Debug, PartialEq)]
pub struct Layout {
    /// Task.
    pub task: TaskKind,
    /// What goes into the MuJoCo scene.
    pub scene: SceneSpec,
    /// Where each object has to go.
    pub goal: Zone,
    /// Height of the surface each object starts on, m.
    pub start_surface: Vec<f64>,
    /// The instruction given to the policy.
    pub instruction: String,
}

const WOOD: [f64; 4] = [0.55, 0.4, 0.28, 1.0];
const BIN: [f64; 4] = [0.3, 0.35, 0.4, 1.0];

fn table(name: &str, center: [f64; 2], half: [f64; 2], top: f64) -> StaticBox {
    StaticBox { name: name.into(), pos: [center[0], center[1], top / 2.0], half: [half[0], half[1], top / 2.0], rgba: WOOD }
}

/// An open container: a floor slab and four walls on a surface at `base`, returned with its zone.
fn container(name: &str, center: [f64; 2], inner: [f64; 2], base: f64, wall: f64) -> (Vec<StaticBox>, Zone) {
    let t = 0.01;
    let [cx, cy] = center;
    let mut v = vec![StaticBox { name: format!("{name}_floor"), pos: [cx, cy, base + t / 2.0], half: [inner[0] + t, inner[1] + t, t / 2.0], rgba: BIN }];
    let h = wall / 2.0;
    for (k, (dx, dy, hx, hy)) in [(inner[0] + t, 0.0, t, inner[1] + t), (-inner[0] - t, 0.0, t, inner[1] + t), (0.0, inner[1] + t, inner[0] + t, t), (0.0, -inner[1] - t, inner[0] + t, t)].into_iter().enumerate() {
        v.push(StaticBox { name: format!("{name}_wall{k}"), pos: [cx + dx, cy + dy, base + h], half: [hx, hy, h], rgba: BIN });
    }
    (v, Zone { center, half: inner, floor: base + t, rim: base + wall, walls: true })
}

fn toy(name: &str, v: &Variation, pos: [f64; 3], hands: Vec<Hand>) -> ObjectSpec {
    let size = match v.shape {
        Shape::Cube => [0.025, 0.025, 0.025],
        Shape::Cylinder => [0.025, 0.03, 0.0],
        Shape::Sphere => [0.028, 0.0, 0.0],
    };
    let mut o = ObjectSpec { name: name.into(), shape: v.shape, size, mass: 0.15, rgba: COLORS[v.color].1, pos, hands };
    // Resting 1 mm above its surface.
    o.pos[2] += half_height(&o) + 0.001;
    o
}

/// Half height of an object above its centre, m.
pub fn half_height(o: &ObjectSpec) -> f64 {
    match o.shape {
        Shape::Cube => o.size[2],
        Shape::Cylinder => o.size[1],
        Shape::Sphere => o.size[0],
    }
}

/// Largest horizontal extent of an object from its centre, upright, m.
pub fn half_width(o: &ObjectSpec) -> f64 {
    match o.shape {
        Shape::Cube => o.size[0].hypot(o.size[1]),
        Shape::Cylinder | Shape::Sphere => o.size[0],
    }
}

impl Layout {
    /// The layout of an initial state.
    pub fn new(init: &InitState) -> Layout {
        let v = &init.variation;
        let shift = v.container_shift;
        let j = |k: usize| init.object_jitter[k];
        let color = COLORS[v.color].0;
        let shape = match v.shape {
            Shape::Cube => "block",
            Shape::Cylinder => "cylinder",
            Shape::Sphere => "ball",
        };
        match init.task {
            TaskKind::BoxTransfer => {
                let top = 0.72;
                let statics = vec![table("table_a", [0.62, 0.0], [0.2, 0.3], top), table("table_b", [0.62, 0.95 + shift], [0.2, 0.3], top)];
                let bx = ObjectSpec {
                    name: "box".into(),
                    shape: Shape::Cube,
                    size: [0.09, 0.13, 0.08],
                    mass: 1.0,
                    rgba: COLORS[v.color].1,
                    pos: [0.5 + j(0)[0], j(0)[1], top + 0.08 + 0.001],
                    hands: Hand::BOTH.to_vec(),
                };
                Layout {
                    task: init.task,
                    scene: SceneSpec { statics, objects: vec![bx] },
                    goal: Zone { center: [0.5, 0.95 + shift], half: [0.12, 0.15], floor: top, rim: top + 0.2, walls: false },
                    start_surface: vec![top],
                    instruction: format!("carry the {color} box to the other table"),
                }
            }
            TaskKind::ToyTransfer => {
                let top = 0.72;
                let (walls, zone) = container("bin", [0.5, 0.95 + shift], [0.09, 0.09], top, 0.07);
                let mut statics = vec![table("table_a", [0.62, 0.0], [0.2, 0.3], top), table("table_b", [0.62, 0.95 + shift], [0.2, 0.3], top)];
                statics.extend(walls);
                let t = toy("toy", v, [0.45 + j(0)[0], -0.08 + j(0)[1], top], vec![Hand::Right]);
                Layout {
                    task: init.task,
                    scene: SceneSpec { statics, objects: vec![t] },
                    goal: zone,
                    start_surface: vec![top],
                    instruction: format!("put the {color} {shape} into the bin on the other table"),
                }
            }
            TaskKind::ToyPickup => {
                let low = 0.3;
                let (walls, zone) = container("bin", [0.46, -0.36 + shift], [0.09, 0.09], low, 0.07);
                let mut statics = vec![table("stand", [0.5, 0.05], [0.12, 0.14], low), table("bin_stand", [0.46, -0.36 + shift], [0.11, 0.11], low)];
                statics.extend(walls);
                let a = toy("toy_1", v, [0.44 + j(0)[0], -0.04 + j(0)[1], low], vec![Hand::Right]);
                let b = toy("toy_2", v, [0.44 + j(1)[0], 0.1 + j(1)[1], low], vec![Hand::Right]);
                Layout {
                    task: init.task,
                    scene: SceneSpec { statics, objects: vec![a, b] },
                    goal: zone,
                    start_surface: vec![low, low],
                    instruction: format!("bend down and put both {color} {shape}s into the bin"),
                }
            }
            TaskKind::KneelingToyStorage => {
                let top = 0.55;
                let (walls, zone) = container("storage", [0.42, -0.42 + shift], [0.09, 0.09], top, 0.07);
                let mut statics = vec![table("side_table", [0.46, -0.42 + shift], [0.13, 0.13], top)];
                statics.extend(walls);
                let t = toy("toy", v, [0.36 + j(0)[0], -0.06 + j(0)[1], 0.0], vec![Hand::Right]);
                Layout {
                    task: init.task,
                    scene: SceneSpec { statics, objects: vec![t] },
                    goal: zone,
                    start_surface: vec![0.0],
                    instruction: format!("kneel, pick up the {color} {shape} from the floor, stand up and store it in the box"),
                }
            }
        }
    }
}

/// One object's state.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ObjectState {
    /// Centre, m.
    pub pos: [f64; 3],
    /// Orientation, quaternion x, y, z, w ([`crate::env::xyzw`]).
    pub quat: [f64; 4],
    /// Speed of the centre, m/s.
    pub speed: f64,
}

/// What the milestone predicates look at.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WorldState {
    /// Simulated time, s.
    pub time: f64,
    /// Pelvis position, m.
    pub pelvis: [f64; 3],
    /// Cosine of the pelvis Z axis's angle from vertical.
    pub pelvis_up: f64,
    /// Height of the left and right knee-link origins, m.
    pub knees: [f64; 2],
    /// Objects, in layout order.
    pub objects: Vec<ObjectState>,
    /// The object each hand holds (left, right), by index.
    pub held: [Option<usize>; 2],
}

impl WorldState {
    /// Whether any hand holds object `k`.
    pub fn is_held(&self, k: usize) -> bool {
        self.held.contains(&Some(k))
    }

    /// Whether the robot has fallen.
    pub fn fallen(&self) -> bool {
        self.pelvis[2] < FALL_HEIGHT || self.pelvis_up < FALL_TILT.cos()
    }
}

fn lifted(layout: &Layout, w: &WorldState, k: usize, by: f64) -> bool {
    let o = &layout.scene.objects[k];
    w.objects[k].pos[2] - half_height(o) > layout.start_surface[k] + by
}

/// Released, at rest (below 0.1 m/s) and on the goal: for a container wholly inside its walls
/// with its bottom below the rim; for an open zone with its centre over the zone and its bottom
/// within 2 cm of the surface.
fn placed(layout: &Layout, w: &WorldState, k: usize) -> bool {
    let s = &w.objects[k];
    let o = &layout.scene.objects[k];
    let g = &layout.goal;
    let bottom = s.pos[2] - half_height(o);
    let inside = if g.walls {
        g.contains_xy(s.pos, -half_width(o)) && bottom < g.rim && bottom > g.floor - 0.01
    } else {
        g.contains_xy(s.pos, 0.0) && (bottom - g.floor).abs() < 0.02
    };
    !w.is_held(k) && inside && s.speed < 0.1
}

/// Some object not yet placed is held and lifted, while `placed_before` others are placed.
fn grasp_next(layout: &Layout, w: &WorldState, placed_before: usize) -> bool {
    let n = w.objects.len();
    let done: Vec<bool> = (0..n).map(|k| placed(layout, w, k)).collect();
    done.iter().filter(|&&d| d).count() >= placed_before && (0..n).any(|k| !done[k] && w.is_held(k) && lifted(layout, w, k, 0.03))
}

/// Whether milestone `m` of the layout's task holds in `w`.
pub fn milestone_holds(layout: &Layout, m: usize, w: &WorldState) -> bool {
    match (layout.task, m) {
        (TaskKind::BoxTransfer, 0) => w.held == [Some(0), Some(0)] && lifted(layout, w, 0, 0.05),
        (TaskKind::BoxTransfer, 1) => w.held == [Some(0), Some(0)] && layout.goal.contains_xy(w.objects[0].pos, 0.1),
        (TaskKind::ToyTransfer, 1) => w.is_held(0) && layout.goal.contains_xy(w.objects[0].pos, 0.1),
        (TaskKind::BoxTransfer, 2) | (TaskKind::ToyTransfer, 2) => placed(layout, w, 0),
        (TaskKind::ToyTransfer, 0) => w.is_held(0) && lifted(layout, w, 0, 0.03),
        // The toys look alike and the instruction gives no order: either may go first.
        (TaskKind::ToyPickup, 0) => grasp_next(layout, w, 0),
        (TaskKind::ToyPickup, 1) => (0..w.objects.len()).any(|k| placed(layout, w, k)),
        (TaskKind::ToyPickup, 2) => grasp_next(layout, w, 1),
        (TaskKind::ToyPickup, 3) => (0..w.objects.len()).all(|k| placed(layout, w, k)),
        (TaskKind::KneelingToyStorage, 0) => w.pelvis[2] < 0.58 && w.knees.iter().all(|&z| z < 0.12),
        (TaskKind::KneelingToyStorage, 1) => w.is_held(0) && lifted(layout, w, 0, 0.03),
        (TaskKind::KneelingToyStorage, 2) => w.pelvis[2] > 0.68 && w.is_held(0),
        (TaskKind::KneelingToyStorage, 3) => placed(layout, w, 0),
        _ => false,
    }
}

/// Sequential, latching milestone credit for one rollout.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Milestones {
    /// Time each milestone was reached, s.
    pub reached: Vec<Option<f64>>,
}

impl Milestones {
    /// None reached yet.
    pub fn new(task: TaskKind) -> Milestones {
        Milestones { reached: vec![None; task.milestones().len()] }
    }

    /// Checks the next unreached milestones in order against `w`; returns how many are reached.
    pub fn update(&mut self, layout: &Layout, w: &WorldState) -> usize {
        let mut n = self.reached.iter().take_while(|r| r.is_some()).count();
        while n < self.reached.len() && milestone_holds(layout, n, w) {
            self.reached[n] = Some(w.time);
            n += 1;
        }
        n
    }

    /// Points earned.
    pub fn points(&self, task: TaskKind) -> f64 {
        // fold from +0.0: an empty f64 `sum` is -0.0.
        task.milestones().iter().zip(&self.reached).filter(|(_, r)| r.is_some()).fold(0.0, |a, (m, _)| a + m.1)
    }

    /// All milestones reached.
    pub fn success(&self) -> bool {
        self.reached.iter().all(Option::is_some)
    }
}

/// The paper's task score: `100 * sum of rollout points / (rollouts * max points)`.
pub fn score(points: &[f64], max_points: f64) -> f64 {
    if points.is_empty() {
        return 0.0;
    }
    100.0 * points.iter().fold(0.0, |a, p| a + p) / (points.len() as f64 * max_points)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_task_set_parses_every_task_name_and_all() {
        for t in TaskKind::ALL {
            assert_eq!(t.name().parse::<TaskSet>().unwrap().tasks(), vec![t]);
        }
        assert_eq!("all".parse::<TaskSet>().unwrap().tasks(), TaskKind::ALL.to_vec());
        let e = "box".parse::<TaskSet>().unwrap_err().to_string();
        assert!(e.contains("\"box\"") && e.contains("toy-transfer"), "{e}");
    }

    fn world(layout: &Layout) -> WorldState {
        WorldState {
            time: 0.0,
            pelvis: [0.0, 0.0, 0.76],
            pelvis_up: 1.0,
            knees: [0.45, 0.45],
            objects: layout.scene.objects.iter().map(|o| ObjectState { pos: o.pos, quat: [0.0, 0.0, 0.0, 1.0], speed: 0.0 }).collect(),
            held: [None, None],
        }
    }

    #[test]
    fn score_formula_hand_computed() {
        // Three box-transfer rollouts: all three milestones, lift only, nothing: (15 + 5 + 0) / (3 * 15).
        assert!((score(&[15.0, 5.0, 0.0], 15.0) - 44.444_444_444).abs() < 1e-6);
        assert_eq!(score(&[], 15.0), 0.0);
        assert_eq!(TaskKind::KneelingToyStorage.max_points(), 15.0);
        assert_eq!(TaskKind::ToyPickup.max_points(), 20.0);
    }

    #[test]
    fn box_transfer_milestones_are_sequential_and_latch() {
        let layout = Layout::new(&InitState::from_seed(TaskKind::BoxTransfer, 3));
        let mut m = Milestones::new(TaskKind::BoxTransfer);
        let mut w = world(&layout);
        // The box already sits in the goal zone? Not at the start: nothing holds.
        assert_eq!(m.update(&layout, &w), 0);
        // Placed in the goal without lifting first: no credit, place counts only after lift and transport.
        w.objects[0].pos = [layout.goal.center[0], layout.goal.center[1], layout.goal.floor + 0.08];
        assert_eq!(m.update(&layout, &w), 0);
        // Lifted with one hand only: not a lift.
        w.objects[0].pos = layout.scene.objects[0].pos;
        w.objects[0].pos[2] += 0.1;
        w.held = [Some(0), None];
        assert_eq!(m.update(&layout, &w), 0);
        w.held = [Some(0), Some(0)];
        w.time = 1.0;
        assert_eq!(m.update(&layout, &w), 1);
        // Lowered again: lift stays latched.
        w.objects[0].pos[2] -= 0.1;
        w.time = 2.0;
        assert_eq!(m.update(&layout, &w), 1);
        assert_eq!(m.reached[0], Some(1.0));
        // Carried over the goal, then released on it and at rest.
        w.objects[0].pos = [layout.goal.center[0], layout.goal.center[1], layout.goal.floor + 0.15];
        w.time = 3.0;
        assert_eq!(m.update(&layout, &w), 2);
        w.held = [None, None];
        w.objects[0].pos[2] = layout.goal.floor + 0.08;
        w.objects[0].speed = 0.5;
        assert_eq!(m.update(&layout, &w), 2, "still sliding");
        w.objects[0].speed = 0.0;
        assert_eq!(m.update(&layout, &w), 3);
        assert!(m.success());
        assert_eq!(m.points(TaskKind::BoxTransfer), 15.0);
    }

    #[test]
    fn kneeling_needs_knees_down_and_standing_after_grasp() {
        let layout = Layout::new(&InitState::from_seed(TaskKind::KneelingToyStorage, 1));
        let mut m = Milestones::new(TaskKind::KneelingToyStorage);
        let mut w = world(&layout);
        w.pelvis[2] = 0.5;
        assert_eq!(m.update(&layout, &w), 0, "low pelvis but knees up is a squat");
        w.knees = [0.06, 0.07];
        assert_eq!(m.update(&layout, &w), 1);
        // Standing before grasping earns nothing more.
        w.pelvis[2] = 0.76;
        w.knees = [0.45, 0.45];
        assert_eq!(m.update(&layout, &w), 1);
        w.held = [None, Some(0)];
        w.objects[0].pos[2] += 0.2;
        assert_eq!(m.update(&layout, &w), 3, "grasp and stand in one frame");
        let mut dropped = Milestones::new(TaskKind::KneelingToyStorage);
        let mut d = world(&layout);
        d.pelvis[2] = 0.5;
        d.knees = [0.06, 0.07];
        d.held = [None, Some(0)];
        d.objects[0].pos[2] += 0.2;
        assert_eq!(dropped.update(&layout, &d), 2);
        d.held = [None, None];
        d.pelvis[2] = 0.76;
        assert_eq!(dropped.update(&layout, &d), 2, "standing up without the toy");
        assert_eq!(m.points(TaskKind::KneelingToyStorage), 10.0);
    }

    #[test]
    fn toy_pickup_takes_the_toys_in_either_order_and_needs_both_in_the_bin() {
        let layout = Layout::new(&InitState::from_seed(TaskKind::ToyPickup, 2));
        let mut m = Milestones::new(TaskKind::ToyPickup);
        let mut w = world(&layout);
        let g = layout.goal;
        let in_bin = |o: &ObjectSpec| [g.center[0], g.center[1], g.floor + half_height(o) + 0.001];
        // Toy 2 first.
        w.held = [None, Some(1)];
        w.objects[1].pos[2] += 0.1;
        assert_eq!(m.update(&layout, &w), 1, "grasping toy 2 first counts");
        w.held = [None, None];
        w.objects[1].pos = in_bin(&layout.scene.objects[1]);
        assert_eq!(m.update(&layout, &w), 2);
        // Re-grasping the toy already in the bin is not the second grasp.
        w.held = [None, Some(1)];
        w.objects[1].pos[2] += 0.1;
        assert_eq!(m.update(&layout, &w), 2);
        w.held = [None, None];
        w.objects[1].pos = in_bin(&layout.scene.objects[1]);
        w.held = [None, Some(0)];
        w.objects[0].pos[2] += 0.1;
        assert_eq!(m.update(&layout, &w), 3);
        w.held = [None, None];
        w.objects[0].pos = in_bin(&layout.scene.objects[0]);
        assert_eq!(m.update(&layout, &w), 4);
        assert_eq!(m.points(TaskKind::ToyPickup), 20.0);
    }

    #[test]
    fn a_toy_balanced_on_the_bin_wall_is_not_placed() {
        let layout = Layout::new(&InitState::from_seed(TaskKind::ToyTransfer, 0));
        let mut w = world(&layout);
        let g = layout.goal;
        let o = &layout.scene.objects[0];
        // On the wall top: centre over the wall (0.09-0.11 m out), bottom on the rim.
        w.objects[0].pos = [g.center[0] + g.half[0] + 0.01, g.center[1], g.rim + half_height(o)];
        assert!(!milestone_holds(&layout, 2, &w));
        // Just inside the walls but overhanging one: not placed either.
        w.objects[0].pos = [g.center[0] + g.half[0] - 0.01, g.center[1], g.floor + half_height(o)];
        assert!(!milestone_holds(&layout, 2, &w));
        w.objects[0].pos = [g.center[0], g.center[1], g.floor + half_height(o)];
        assert!(milestone_holds(&layout, 2, &w));
        w.held = [None, Some(0)];
        assert!(!milestone_holds(&layout, 2, &w), "still in the hand");
    }

    #[test]
    fn the_box_travels_in_both_hands() {
        let layout = Layout::new(&InitState::from_seed(TaskKind::BoxTransfer, 0));
        let mut w = world(&layout);
        w.objects[0].pos = [layout.goal.center[0], layout.goal.center[1], layout.goal.floor + 0.2];
        w.held = [None, Some(0)];
        assert!(!milestone_holds(&layout, 1, &w), "one hand");
        w.held = [Some(0), Some(0)];
        assert!(milestone_holds(&layout, 1, &w));
    }

    #[test]
    fn falls_are_detected() {
        let layout = Layout::new(&InitState::from_seed(TaskKind::ToyTransfer, 0));
        let mut w = world(&layout);
        assert!(!w.fallen());
        w.pelvis[2] = 0.2;
        assert!(w.fallen());
        w.pelvis[2] = 0.7;
        w.pelvis_up = 0.3;
        assert!(w.fallen());
    }

    #[test]
    fn seeds_give_fixed_states_and_eval_seeds_are_disjoint() {
        for task in TaskKind::ALL {
            assert_eq!(InitState::from_seed(task, 17), InitState::from_seed(task, 17));
            assert_ne!(InitState::from_seed(task, 17), InitState::from_seed(task, 18));
            let eval = InitState::evaluation(task);
            assert_eq!(eval, InitState::draw_evaluation(task), "assets/eval_states.json no longer matches the generator: regenerate it deliberately (cargo run -p wbwam-sim --example write_eval_states)");
            assert_eq!(eval.len(), EVAL_STATES);
            assert!(eval.iter().all(|s| s.seed >= EVAL_SEED_BASE));
            assert!(eval.iter().filter(|s| s.variation.split() == Split::Unseen).count() == EVAL_STATES / 2);
            for s in 0..200 {
                assert_eq!(InitState::from_seed(task, s).variation.split(), Split::Seen);
            }
        }
    }
}
