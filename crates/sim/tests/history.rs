//! The motion history reaches the policy: at every query of a rollout, a recording policy must have been
//! handed the exact states of the previous 16 control frames (oldest first, the first state repeated
//! before there were 16), whatever `replan_every` is, and a new episode must start a new history.

use wbwam_policy::{ActionChunk, Observation, Policy, PolicyError, PolicyMetadata, HISTORY};
use wbwam_sim::action::{Command, ACTION_DIM};
use wbwam_sim::env::{Env, ObsMode};
use wbwam_sim::eval::{rollout, PolicyAgent, CHUNK_ROWS};
use wbwam_sim::task::{InitState, TaskKind};

/// Dimension 7 (right shoulder pitch) moves by this per frame, rad, so that consecutive states differ.
const RAMP: f64 = 0.01;

/// Answers, at its `q`-th query of an episode, the actions of frames `q * every ..` (a hold with a sawtooth
/// on dimension 7), and keeps every observation it was given.
struct Recorder {
    metadata: PolicyMetadata,
    every: usize,
    seen: Vec<Observation>,
    resets: usize,
}

/// The action of control frame `f`, as the evaluator executes it (f32 on the way, like any policy's).
fn action(f: usize) -> [f64; ACTION_DIM] {
    let mut a = Command::default().to_vector();
    a[7] += RAMP * (f % 40) as f64;
    a.map(|v| v as f32 as f64)
}

impl Policy for Recorder {
    fn metadata(&self) -> &PolicyMetadata {
        &self.metadata
    }
    fn infer(&mut self, obs: &Observation) -> Result<ActionChunk, PolicyError> {
        let first = self.seen.len() * self.every;
        self.seen.push(obs.clone());
        let values: Vec<f32> = (first..first + CHUNK_ROWS).flat_map(|f| action(f).map(|v| v as f32)).collect();
        ActionChunk::new(CHUNK_ROWS, ACTION_DIM, values)
    }
    fn reset(&mut self) {
        self.resets += 1;
    }
}

/// The states (as f32) of every control frame of the episode from `init` under [`action`], frame 0 (the
/// reset) first, computed by stepping a second environment directly.
fn states(task: TaskKind, init: InitState) -> Vec<Vec<f32>> {
    let mut env = Env::new(task, ObsMode::State).unwrap();
    let obs = env.reset_to(init).unwrap();
    let mut out = vec![obs.state.map(|v| v as f32).to_vec()];
    for frame in 0.. {
        let step = env.step(&action(frame)).unwrap();
        out.push(step.observation.state.map(|v| v as f32).to_vec());
        if step.done {
            break;
        }
    }
    out
}

/// What the policy must see at frame `f`: the states of frames f - 15 ..= f, frame 0 standing in for
/// the frames before the episode.
fn window(states: &[Vec<f32>], f: usize) -> Vec<Vec<f32>> {
    (0..HISTORY).map(|i| states[(f + i).saturating_sub(HISTORY - 1)].clone()).collect()
}

#[test]
fn each_query_sees_the_states_of_the_previous_16_control_frames() {
    let task = TaskKind::ToyTransfer;
    let inits = InitState::evaluation(task);
    let mut env = Env::new(task, ObsMode::State).unwrap();
    let mut agent = PolicyAgent::new(Recorder { metadata: PolicyMetadata::default(), every: 1, seen: Vec::new(), resets: 0 });
    // Replanning every frame, every 5 frames (within the history), every 20 (beyond it) and every chunk.
    for (k, every) in [1, 5, 20, CHUNK_ROWS].into_iter().enumerate() {
        let init = inits[k].clone();
        let truth = states(task, init.clone());
        agent.0.seen.clear();
        agent.0.every = every;
        let result = rollout(&mut env, &mut agent, init, k, every, None).unwrap();
        assert_eq!(agent.0.resets, k + 1);
        let frames = truth.len() - 1;
        assert_eq!(((result.sim_seconds * 30.0).round() as usize), frames, "every {every}");
        // One query at each multiple of `every` before the episode ended.
        assert_eq!(agent.0.seen.len(), frames.div_ceil(every), "every {every}");
        for (q, obs) in agent.0.seen.iter().enumerate() {
            let f = q * every;
            assert_eq!(obs.state, truth[f], "every {every}: state at query {q} (frame {f})");
            assert_eq!(obs.state_history, window(&truth, f), "every {every}: history at query {q} (frame {f})");
            assert_eq!(obs.state_history[HISTORY - 1], obs.state);
        }
        // The first query (a new episode, after an earlier one on the same environment) sees the first
        // state 16 times; the ramp makes later frames differ, so the windows are not trivially equal.
        assert_eq!(agent.0.seen[0].state_history, vec![truth[0].clone(); HISTORY], "every {every}");
        let late = &agent.0.seen[agent.0.seen.len() / 2].state_history;
        assert!(late.windows(2).all(|w| w[0] != w[1]), "every {every}: consecutive states should differ");
    }
}
