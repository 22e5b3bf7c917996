//! The Gym-style environment: `reset(seed)`, `step(action)`, `evaluate()`.
//!
//! One control frame (1/30 s) is [`SUBSTEPS`] physics steps. Each frame the low-level controller
//! turns the 34-D action into joint targets (position actuators) and a pelvis target; each physics
//! step the [`PelvisSupport`] wrench is applied to the pelvis and logged. Grasp welds switch at the
//! control rate (rule in [`crate::task`]). Observations carry what a policy may see (image,
//! proprioception and its last [`HISTORY`](wbwam_policy::HISTORY) states, instruction) and, separately, privileged state for
//! scripted experts. The environment records every control frame's state into the episode's
//! [`StateHistory`] (reset with the first state, pushed after each step), so every observation, whoever
//! drives the environment and however often a policy is queried, holds the right window.

use mujoco_rs::prelude::*;
use mujoco_rs::renderer::MjRenderer;
use thiserror::Error;
use wbwam_motion::Quat;
use wbwam_policy::StateHistory;
use wbwam_robot::kinematics::Pose;
use wbwam_robot::model::RobotModel;

use crate::action::{Command, ACTION_DIM};
use crate::controller::{LowLevel, Targets, FOOT_Z};
use crate::scene::{build_scene, weld_name, Hand, SceneError, Shape, NJ, ROBOT_NQ, ROBOT_NV, SUBSTEPS};
use crate::support::{PelvisState, PelvisSupport, SpringDamper, SupportLog};
use crate::task::{InitState, Layout, Milestones, ObjectState, TaskKind, WorldState, GRASP_DISTANCE};

/// Egocentric image size, pixels (square).
pub const IMAGE_SIZE: usize = 224;
/// Proprioception length: 29 joints, then root x, y, z, qx, qy, qz, qw.
pub const STATE_DIM: usize = NJ + 7;

/// The environment failed.
#[derive(Debug, Error)]
pub enum SimError {
    /// Building the scene failed.
    #[error(transparent)]
    Scene(#[from] SceneError),
    /// MuJoCo rejected the scene.
    #[error("MuJoCo could not compile the {task} scene: {message}")]
    Compile {
        /// Task name.
        task: &'static str,
        /// MuJoCo's message.
        message: String,
    },
    /// The renderer could not start (EGL) or render.
    #[error("cannot render the egocentric camera: {0}")]
    Render(#[from] mujoco_rs::renderer::RendererError),
    /// The renderer gave no RGB buffer.
    #[error("cannot render the egocentric camera: no RGB buffer")]
    NoRgb,
    /// The robot model did not load.
    #[error("robot model: {0}")]
    Robot(wbwam_robot::ModelError),
    /// The built scene lacks a named element the environment needs.
    #[error("the scene has no {kind} named {name:?}")]
    MissingName {
        /// Element kind (body, site, camera, equality).
        kind: &'static str,
        /// Its name.
        name: String,
    },
    /// `step`, `evaluate` or a render came before the first `reset`.
    #[error("the environment has no episode: call reset first")]
    NotReset,
    /// An initial state of another task.
    #[error("initial state of {got} given to a {expected} environment")]
    TaskMismatch {
        /// The environment's task.
        expected: &'static str,
        /// The initial state's task.
        got: &'static str,
    },
    /// `step` after the episode ended.
    #[error("the episode is over (success, fall or time limit): reset before stepping again")]
    EpisodeOver,
}

/// Which observations a step produces.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ObsMode {
    /// Proprioception only, no rendering.
    State,
    /// Egocentric RGB image and proprioception.
    Rgb,
}

/// State only a scripted expert may use.
#[derive(Clone, Debug, PartialEq)]
pub struct Privileged {
    /// The predicate view of the world.
    pub world: WorldState,
    /// Palm-centre positions, left then right, m.
    pub palms: [[f64; 3]; 2],
    /// Pelvis pose.
    pub pelvis: Pose,
    /// The controller's planar root target (x, y, yaw).
    pub root_target: [f64; 3],
}

/// One observation.
#[derive(Clone, Debug, PartialEq)]
pub struct Observation {
    /// Control frame index.
    pub frame: usize,
    /// Egocentric RGB, 224 x 224 x 3, HWC (in `rgb` mode).
    pub image: Option<Vec<u8>>,
    /// Proprioception ([`STATE_DIM`]): joints in model order, rad; root position, m; root
    /// quaternion x, y, z, w.
    pub state: [f64; STATE_DIM],
    /// The motion history: the states of the last [`HISTORY`](wbwam_policy::HISTORY) control frames (30 Hz), (HISTORY,
    /// [`STATE_DIM`]), oldest first, newest last, in float32 (the policy's precision; the newest row is
    /// `state` rounded to f32). Right after a reset every row is the first state.
    pub state_history: StateHistory,
    /// The task instruction.
    pub instruction: String,
    /// Privileged state for scripted experts; a policy under evaluation never sees it.
    pub privileged: Privileged,
}

/// The outcome of one step.
#[derive(Clone, Debug, PartialEq)]
pub struct Step {
    /// The observation after the step.
    pub observation: Observation,
    /// The episode is over (success, fall or time limit).
    pub done: bool,
}

/// How a rollout went.
#[derive(Clone, Debug, PartialEq)]
pub struct Evaluation {
    /// Milestone times.
    pub milestones: Milestones,
    /// Points earned.
    pub points: f64,
    /// All milestones reached.
    pub success: bool,
    /// The robot fell.
    pub fell: bool,
    /// Simulated time, s.
    pub time: f64,
    /// Pelvis-support effort.
    pub support: SupportLog,
    /// Horizontal travel of planted feet, m (foot slip).
    pub slip: f64,
    /// Time feet were planted, summed over both feet, s.
    pub stance_time: f64,
}

struct Ids {
    pelvis: usize,
    knees: [usize; 2],
    feet: [usize; 2],
    hands: [usize; 2],
    palms: [usize; 2],
    objects: Vec<usize>,
    /// Weld id per (hand, object), `None` where the hand may not grasp it.
    welds: Vec<[Option<usize>; 2]>,
    ego: usize,
}

/// The simulated G1 doing one task.
pub struct Env {
    task: TaskKind,
    mode: ObsMode,
    /// Whether the next observations carry the image in rgb mode ([`Env::set_images`]).
    images: bool,
    robot: RobotModel,
    support: Box<dyn PelvisSupport>,
    episode: Option<Episode>,
}

struct Episode {
    init: InitState,
    layout: Layout,
    data: MjData<Box<MjModel>>,
    renderer: Option<MjRenderer>,
    ids: Ids,
    controller: LowLevel,
    milestones: Milestones,
    support_log: SupportLog,
    slip: f64,
    stance_time: f64,
    last_feet: [[f64; 3]; 2],
    history: StateHistory,
    frame: usize,
    done: bool,
    fell: bool,
    mass: f64,
}

fn id(model: &MjModel, kind: MjtObjBase, name: &str) -> Result<usize, SimError> {
    let label = match kind {
        MjtObjBase::mjOBJ_BODY => "body",
        MjtObjBase::mjOBJ_SITE => "site",
        MjtObjBase::mjOBJ_CAMERA => "camera",
        MjtObjBase::mjOBJ_EQUALITY => "equality",
        _ => "element",
    };
    model.name_to_id(kind, name).ok_or_else(|| SimError::MissingName { kind: label, name: name.to_string() })
}

impl Env {
    /// An environment for `task` producing `mode` observations, with the default spring-damper support.
    pub fn new(task: TaskKind, mode: ObsMode) -> Result<Env, SimError> {
        Env::with_support(task, mode, Box::new(SpringDamper::default()))
    }

    /// An environment with a given pelvis support.
    pub fn with_support(task: TaskKind, mode: ObsMode, support: Box<dyn PelvisSupport>) -> Result<Env, SimError> {
        let robot = wbwam_robot::builtin::model_by_name("g1-hw").expect("g1-hw is built in").map_err(SimError::Robot)?;
        Ok(Env { task, mode, images: true, robot, support, episode: None })
    }

    /// The task.
    pub fn task(&self) -> TaskKind {
        self.task
    }

    /// Whether the observations that follow carry the egocentric image (rgb mode; on from the
    /// start). Rendering is most of a step's cost, so a loop that looks only at the frames it
    /// queries on turns it off in between. The physics is the same either way; the image of a
    /// frame may differ by one level in a few pixels (llvmpipe, see [`crate::eval`]).
    pub fn set_images(&mut self, on: bool) {
        self.images = on;
    }

    /// The observation mode of the next step: `mode`, or state only while images are off.
    fn observed_mode(&self) -> ObsMode {
        if self.images { self.mode } else { ObsMode::State }
    }

    /// Starts the episode of `seed` (its [`InitState`]).
    pub fn reset(&mut self, seed: u64) -> Result<Observation, SimError> {
        self.reset_to(InitState::from_seed(self.task, seed))
    }

    /// Starts an episode from an explicit initial state.
    pub fn reset_to(&mut self, init: InitState) -> Result<Observation, SimError> {
        if init.task != self.task {
            return Err(SimError::TaskMismatch { expected: self.task.name(), got: init.task.name() });
        }
        self.support.reset();
        let layout = Layout::new(&init);
        let xml = build_scene(&layout.scene)?;
        let model = MjModel::from_xml_string(&xml).map_err(|e| SimError::Compile { task: self.task.name(), message: e.to_string() })?;
        let mut data = MjData::new(Box::new(model));
        let m = data.model();
        let body = |n: &str| id(m, MjtObjBase::mjOBJ_BODY, n);
        let mut welds = Vec::new();
        for o in &layout.scene.objects {
            let mut w = [None, None];
            for &h in &o.hands {
                w[h as usize] = Some(id(m, MjtObjBase::mjOBJ_EQUALITY, &weld_name(h, &o.name))?);
            }
            welds.push(w);
        }
        let ids = Ids {
            pelvis: body("pelvis")?,
            knees: [body("left_knee_link")?, body("right_knee_link")?],
            feet: [body("left_ankle_roll_link")?, body("right_ankle_roll_link")?],
            hands: [body(&Hand::Left.body())?, body(&Hand::Right.body())?],
            palms: [id(m, MjtObjBase::mjOBJ_SITE, &Hand::Left.site())?, id(m, MjtObjBase::mjOBJ_SITE, &Hand::Right.site())?],
            objects: layout.scene.objects.iter().map(|o| body(&o.name)).collect::<Result<_, _>>()?,
            welds,
            ego: id(m, MjtObjBase::mjOBJ_CAMERA, "ego")?,
        };
        // The robot is the tree under the pelvis; objects are trees of their own.
        let mass: f64 = (0..m.nbody() as usize).filter(|&b| m.body_rootid()[b] as usize == ids.pelvis).map(|b| m.body_mass()[b]).sum();
        let dt = 1.0 / crate::scene::CONTROL_HZ;
        let mut controller = LowLevel::new(self.robot.clone(), init.robot, dt);
        let targets = controller.update(&Command::default());
        // Start on the controller's first targets, so the first frame does not jump.
        {
            let qpos = data.qpos_mut();
            qpos[0..3].copy_from_slice(&targets.pelvis.pos);
            let q = targets.pelvis.quat;
            qpos[3..7].copy_from_slice(&[q.w, q.x, q.y, q.z]);
            qpos[7..ROBOT_NQ].copy_from_slice(&targets.joints);
            data.ctrl_mut()[..NJ].copy_from_slice(&targets.joints);
        }
        data.forward();
        let renderer = match self.mode {
            ObsMode::State => None,
            ObsMode::Rgb => Some(
                MjRenderer::builder()
                    .width(IMAGE_SIZE as u32)
                    .height(IMAGE_SIZE as u32)
                    .camera(MjvCamera::new_fixed(ids.ego))
                    .build(data.model())
                    .map_err(SimError::Render)?,
            ),
        };
        let mut ep = Episode {
            milestones: Milestones::new(self.task),
            init,
            layout,
            data,
            renderer,
            ids,
            controller,
            support_log: SupportLog::default(),
            slip: 0.0,
            stance_time: 0.0,
            last_feet: [[0.0; 3]; 2],
            history: StateHistory::new(&[0.0; STATE_DIM]),
            frame: 0,
            done: false,
            fell: false,
            mass,
        };
        // Let contacts settle for 0.2 s under the first targets before the episode's clock starts.
        for _ in 0..6 {
            ep.physics_frame(&targets, self.support.as_mut(), false);
        }
        ep.support_log = SupportLog::default();
        ep.data.set_time(0.0);
        ep.data.forward();
        // Slip is measured from where the feet stand once settled.
        ep.last_feet = ep.ids.feet.map(|b| xpos(&ep.data, b));
        ep.history.reset(&to_f32(&ep.state()));
        let obs = ep.observe(self.observed_mode())?;
        self.episode = Some(ep);
        Ok(obs)
    }

    /// Advances one control frame under a 34-D action.
    pub fn step(&mut self, action: &[f64; ACTION_DIM]) -> Result<Step, SimError> {
        let mode = self.observed_mode();
        let ep = self.episode.as_mut().ok_or(SimError::NotReset)?;
        if ep.done {
            return Err(SimError::EpisodeOver);
        }
        let cmd = Command::from_vector(action);
        let targets = ep.controller.update(&cmd);
        ep.update_grasps(&cmd);
        ep.physics_frame(&targets, self.support.as_mut(), true);
        // mj_step leaves body poses at the start of its last step: bring them up to qpos.
        ep.data.forward();
        ep.frame += 1;
        let state = to_f32(&ep.state());
        ep.history.push(&state);
        let world = ep.world();
        let reached = ep.milestones.update(&ep.layout, &world);
        ep.fell = ep.fell || world.fallen();
        let limit = (self.task.time_limit() * crate::scene::CONTROL_HZ).round() as usize;
        ep.done = ep.fell || reached == ep.milestones.reached.len() || ep.frame >= limit;
        let observation = ep.observe(mode)?;
        Ok(Step { observation, done: ep.done })
    }

    /// The rollout so far, scored.
    pub fn evaluate(&self) -> Result<Evaluation, SimError> {
        let ep = self.episode.as_ref().ok_or(SimError::NotReset)?;
        Ok(Evaluation {
            points: ep.milestones.points(self.task),
            success: ep.milestones.success(),
            milestones: ep.milestones.clone(),
            fell: ep.fell,
            time: ep.data.time(),
            support: ep.support_log.clone(),
            slip: ep.slip,
            stance_time: ep.stance_time,
        })
    }

    /// The current episode's initial state and layout.
    pub fn layout(&self) -> Option<(&InitState, &Layout)> {
        self.episode.as_ref().map(|e| (&e.init, &e.layout))
    }

    /// Robot weight (mass times g), N, for reporting support effort.
    pub fn robot_weight(&self) -> f64 {
        self.episode.as_ref().map_or(0.0, |e| e.mass * 9.81)
    }

    /// Renders the current state from a named camera (`ego` or `overview`) at `width` x `height`.
    pub fn render_camera(&mut self, camera: &str, width: usize, height: usize) -> Result<Vec<u8>, SimError> {
        let ep = self.episode.as_mut().ok_or(SimError::NotReset)?;
        let cam = id(ep.data.model(), MjtObjBase::mjOBJ_CAMERA, camera)?;
        let mut r = MjRenderer::builder()
            .width(width as u32)
            .height(height as u32)
            .camera(MjvCamera::new_fixed(cam))
            .build(ep.data.model())
            .map_err(SimError::Render)?;
        r.sync_data(&mut ep.data).map_err(SimError::Render)?;
        r.render().map_err(SimError::Render)?;
        Ok(r.rgb_flat().ok_or(SimError::NoRgb)?.to_vec())
    }

    /// The full `qpos` and `qvel` (robot first, then 7 / 6 per object), for determinism checks;
    /// empty before the first reset.
    pub fn physics_state(&self) -> (Vec<f64>, Vec<f64>) {
        self.episode.as_ref().map_or((Vec::new(), Vec::new()), |ep| (ep.data.qpos().to_vec(), ep.data.qvel().to_vec()))
    }
}

/// MuJoCo stores quaternions w, x, y, z; everything the environment hands out (proprioception,
/// object poses, datasets, like Unitree's CSV) says x, y, z, w.
pub fn xyzw(wxyz: &[f64]) -> [f64; 4] {
    [wxyz[1], wxyz[2], wxyz[3], wxyz[0]]
}

/// A state as the policy gets it, float32.
fn to_f32(state: &[f64; STATE_DIM]) -> [f32; STATE_DIM] {
    state.map(|v| v as f32)
}

fn xpos<M: mujoco_rs::wrappers::mj_model::traits::ModelType>(data: &MjData<M>, body: usize) -> [f64; 3] {
    let p = &data.xpos()[body];
    [p[0], p[1], p[2]]
}

fn xquat<M: mujoco_rs::wrappers::mj_model::traits::ModelType>(data: &MjData<M>, body: usize) -> Quat {
    let q = &data.xquat()[body];
    Quat { w: q[0], x: q[1], y: q[2], z: q[3] }
}

impl Episode {
    fn physics_frame(&mut self, targets: &Targets, support: &mut dyn PelvisSupport, log: bool) {
        self.data.ctrl_mut()[..NJ].copy_from_slice(&targets.joints);
        let pelvis = self.ids.pelvis;
        for _ in 0..SUBSTEPS {
            // The free joint: qpos = position, quaternion w x y z; qvel = world linear velocity, then
            // angular velocity in the body frame (rotated into the world here).
            let (p, v) = (&self.data.qpos()[0..7], &self.data.qvel()[0..6]);
            let q = Quat { w: p[3], x: p[4], y: p[5], z: p[6] };
            let state = PelvisState {
                pose: Pose { pos: [p[0], p[1], p[2]], quat: q },
                linear: [v[0], v[1], v[2]],
                angular: q.rotate([v[3], v[4], v[5]]),
            };
            let w = support.wrench(&targets.pelvis, &state);
            if log {
                self.support_log.push(&w);
            }
            let xf = &mut self.data.xfrc_applied_mut()[pelvis];
            xf[..3].copy_from_slice(&w.force);
            xf[3..].copy_from_slice(&w.torque);
            self.data.step();
        }
        if log {
            let dt = 1.0 / crate::scene::CONTROL_HZ;
            for f in 0..2 {
                let p = xpos(&self.data, self.ids.feet[f]);
                if targets.planted[f] && p[2] < FOOT_Z + 0.015 {
                    self.slip += (p[0] - self.last_feet[f][0]).hypot(p[1] - self.last_feet[f][1]);
                    self.stance_time += dt;
                }
                self.last_feet[f] = p;
            }
        }
    }

    fn palm(&self, hand: usize) -> [f64; 3] {
        let p = &self.data.site_xpos()[self.ids.palms[hand]];
        [p[0], p[1], p[2]]
    }

    /// Distance from a point to an object's surface (0 inside), m.
    fn surface_distance(&self, k: usize, p: [f64; 3]) -> f64 {
        let o = &self.layout.scene.objects[k];
        let c = xpos(&self.data, self.ids.objects[k]);
        let local = xquat(&self.data, self.ids.objects[k]).conj().rotate([p[0] - c[0], p[1] - c[1], p[2] - c[2]]);
        match o.shape {
            Shape::Cube => {
                let d: Vec<f64> = (0..3).map(|i| (local[i].abs() - o.size[i]).max(0.0)).collect();
                (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
            }
            Shape::Cylinder => {
                let r = (local[0].hypot(local[1]) - o.size[0]).max(0.0);
                let h = (local[2].abs() - o.size[1]).max(0.0);
                r.hypot(h)
            }
            Shape::Sphere => ((local[0].powi(2) + local[1].powi(2) + local[2].powi(2)).sqrt() - o.size[0]).max(0.0),
        }
    }

    fn held(&self) -> [Option<usize>; 2] {
        let active = self.data.eq_active();
        [0, 1].map(|h| self.ids.welds.iter().position(|w| w[h].is_some_and(|e| active[e])))
    }

    /// Closes welds for closing grips near an object and opens them for open grips.
    fn update_grasps(&mut self, cmd: &Command) {
        for (h, held) in self.held().into_iter().enumerate() {
            if !cmd.closed(h) {
                if let Some(k) = held {
                    let e = self.ids.welds[k][h].expect("held through a weld");
                    self.data.eq_active_mut()[e] = false;
                }
                continue;
            }
            if held.is_some() {
                continue;
            }
            let palm = self.palm(h);
            let nearest = (0..self.layout.scene.objects.len())
                .filter(|&k| self.ids.welds[k][h].is_some())
                .map(|k| (k, self.surface_distance(k, palm)))
                .filter(|&(_, d)| d <= GRASP_DISTANCE)
                .min_by(|a, b| a.1.total_cmp(&b.1));
            if let Some((k, _)) = nearest {
                let e = self.ids.welds[k][h].expect("filtered on weld");
                // The weld holds the object where it is now: relpose = object pose in the hand frame.
                let hp = xpos(&self.data, self.ids.hands[h]);
                let hq = xquat(&self.data, self.ids.hands[h]);
                let op = xpos(&self.data, self.ids.objects[k]);
                let oq = xquat(&self.data, self.ids.objects[k]);
                let rel_p = hq.conj().rotate([op[0] - hp[0], op[1] - hp[1], op[2] - hp[2]]);
                let rel_q = hq.conj() * oq;
                // SAFETY: writes numeric weld parameters (anchor, relpose) of an existing equality; MuJoCo
                // reads them as values, never as indices.
                let eq = unsafe { self.data.model_mut().eq_data_mut() };
                eq[e][0..3].copy_from_slice(&[0.0; 3]);
                eq[e][3..6].copy_from_slice(&rel_p);
                eq[e][6..10].copy_from_slice(&[rel_q.w, rel_q.x, rel_q.y, rel_q.z]);
                eq[e][10] = 1.0;
                self.data.eq_active_mut()[e] = true;
            }
        }
    }

    fn world(&self) -> WorldState {
        let pelvis = xpos(&self.data, self.ids.pelvis);
        let up = xquat(&self.data, self.ids.pelvis).rotate([0.0, 0.0, 1.0])[2];
        let qvel = self.data.qvel();
        let objects = self
            .ids
            .objects
            .iter()
            .enumerate()
            .map(|(k, &b)| {
                let q = xquat(&self.data, b);
                let v = &qvel[ROBOT_NV + 6 * k..ROBOT_NV + 6 * k + 3];
                ObjectState { pos: xpos(&self.data, b), quat: [q.x, q.y, q.z, q.w], speed: (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt() }
            })
            .collect();
        WorldState {
            time: self.data.time(),
            pelvis,
            pelvis_up: up,
            knees: self.ids.knees.map(|b| xpos(&self.data, b)[2]),
            objects,
            held: self.held(),
        }
    }

    /// Proprioception now: joints, root position, root quaternion x, y, z, w.
    fn state(&self) -> [f64; STATE_DIM] {
        let qpos = self.data.qpos();
        let mut state = [0.0; STATE_DIM];
        state[..NJ].copy_from_slice(&qpos[7..ROBOT_NQ]);
        state[NJ..NJ + 3].copy_from_slice(&qpos[0..3]);
        state[NJ + 3..].copy_from_slice(&xyzw(&qpos[3..7]));
        state
    }

    fn observe(&mut self, mode: ObsMode) -> Result<Observation, SimError> {
        let image = match (mode, self.renderer.as_mut()) {
            (ObsMode::Rgb, Some(r)) => {
                r.sync_data(&mut self.data).map_err(SimError::Render)?;
                r.render().map_err(SimError::Render)?;
                Some(r.rgb_flat().ok_or(SimError::NoRgb)?.to_vec())
            }
            _ => None,
        };
        let state = self.state();
        debug_assert_eq!(self.history.newest(), &to_f32(&state)[..], "the history is one step behind");
        let pelvis = Pose { pos: xpos(&self.data, self.ids.pelvis), quat: xquat(&self.data, self.ids.pelvis) };
        Ok(Observation {
            frame: self.frame,
            image,
            state,
            state_history: self.history.clone(),
            instruction: self.layout.instruction.clone(),
            privileged: Privileged { world: self.world(), palms: [self.palm(0), self.palm(1)], pelvis, root_target: self.controller.root() },
        })
    }
}
