//! The 34-D action interface, in the paper's grouping. This module is the one definition of it.
//!
//! | dims  | group      | meaning                                                   | unit  | kind     |
//! |-------|------------|-----------------------------------------------------------|-------|----------|
//! | 0-13  | arms       | joint targets of G1 joints 15-28 (model order: left shoulder pitch, roll, yaw, elbow, wrist roll, pitch, yaw, then right) | rad | absolute |
//! | 14-15 | grip       | left, right: 0 open, 1 closed (closed above 0.5)           | -     | absolute |
//! | 16-17 | head       | reserved: the G1's head is fixed; held at 0               | -     | absolute |
//! | 18    | posture    | pelvis height above the floor                             | m     | absolute |
//! | 19    | posture    | pelvis pitch (+ leans forward)                            | rad   | absolute |
//! | 20    | posture    | pelvis roll (+ tilts toward the robot's right)            | rad   | absolute |
//! | 21    | posture    | stance width (distance between the feet centres)          | m     | absolute |
//! | 22    | posture    | pelvis forward offset from the feet midpoint (- sits back) | m     | absolute |
//! | 23    | posture    | pelvis lateral offset from the feet midpoint (+ left)     | m     | absolute |
//! | 24-26 | waist      | waist yaw, roll, pitch joint targets (G1 joints 12-14)    | rad   | absolute |
//! | 27    | locomotion | forward velocity of the root target, heading frame        | m/s   | rate     |
//! | 28    | locomotion | lateral velocity of the root target (+ left)              | m/s   | rate     |
//! | 29    | locomotion | yaw rate of the root target (+ counter-clockwise)         | rad/s | rate     |
//! | 30    | locomotion | step height (swing-foot apex above the floor)             | m     | absolute |
//! | 31    | locomotion | step period (one swing)                                   | s     | absolute |
//! | 32    | locomotion | step length limit (largest foothold move per step)        | m     | absolute |
//! | 33    | mode       | 0 stand, 1 walk, 2 kneel (rounded to the nearest)         | -     | absolute |
//!
//! Values outside [`RANGES`] are clipped by [`Command::from_vector`]. Dimensions that a dataset
//! never varies (the head) have zero spread, so normalization divides by `max(std, NORM_EPS)`.

use serde::{Deserialize, Serialize};

/// Length of an action vector.
pub const ACTION_DIM: usize = 34;
/// Floor on the standard deviation when normalizing actions (constant dims have zero spread).
pub const NORM_EPS: f64 = 1e-6;

/// Name of each dimension, as datasets label the action vector.
pub const NAMES: [&str; ACTION_DIM] = [
    "left_shoulder_pitch", "left_shoulder_roll", "left_shoulder_yaw", "left_elbow", "left_wrist_roll", "left_wrist_pitch", "left_wrist_yaw",
    "right_shoulder_pitch", "right_shoulder_roll", "right_shoulder_yaw", "right_elbow", "right_wrist_roll", "right_wrist_pitch", "right_wrist_yaw",
    "grip_left", "grip_right", "head_reserved_0", "head_reserved_1",
    "pelvis_height", "pelvis_pitch", "pelvis_roll", "stance_width", "pelvis_forward", "pelvis_lateral",
    "waist_yaw", "waist_roll", "waist_pitch",
    "root_vx", "root_vy", "root_yaw_rate", "step_height", "step_period", "step_length",
    "mode",
];

/// Range of each dimension (arms and waist: the G1's hardware limits, copied from Unitree's MJCF;
/// a test checks them against the model).
#[allow(clippy::approx_constant)]
pub const RANGES: [[f64; 2]; ACTION_DIM] = [
    [-3.0892, 2.6704],
    [-1.5882, 2.2515],
    [-2.618, 2.618],
    [-1.0472, 2.0944],
    [-1.97222, 1.97222],
    [-1.61443, 1.61443],
    [-1.61443, 1.61443],
    [-3.0892, 2.6704],
    [-2.2515, 1.5882],
    [-2.618, 2.618],
    [-1.0472, 2.0944],
    [-1.97222, 1.97222],
    [-1.61443, 1.61443],
    [-1.61443, 1.61443],
    [0.0, 1.0],
    [0.0, 1.0],
    [0.0, 0.0],
    [0.0, 0.0],
    [0.30, 0.82],
    [-0.2, 1.2],
    [-0.3, 0.3],
    [0.14, 0.40],
    [-0.25, 0.15],
    [-0.1, 0.1],
    [-2.618, 2.618],
    [-0.52, 0.52],
    [-0.52, 0.52],
    [-0.6, 0.6],
    [-0.3, 0.3],
    [-1.0, 1.0],
    [0.0, 0.12],
    [0.3, 0.9],
    [0.05, 0.35],
    [0.0, 2.0],
];

/// What the legs are doing.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Mode {
    /// Feet planted; posture commands move the pelvis over them.
    Stand,
    /// Procedural stepping that follows the locomotion commands.
    Walk,
    /// Knees on the floor.
    Kneel,
}

impl Mode {
    /// The value of dimension 33.
    pub fn value(self) -> f64 {
        match self {
            Mode::Stand => 0.0,
            Mode::Walk => 1.0,
            Mode::Kneel => 2.0,
        }
    }

    /// The mode nearest to a dimension-33 value.
    pub fn from_value(v: f64) -> Mode {
        if v < 0.5 {
            Mode::Stand
        } else if v < 1.5 {
            Mode::Walk
        } else {
            Mode::Kneel
        }
    }
}

/// Pelvis posture over the feet (dims 18-23).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Posture {
    /// Pelvis height above the floor, m.
    pub height: f64,
    /// Pelvis pitch, rad (+ forward).
    pub pitch: f64,
    /// Pelvis roll, rad.
    pub roll: f64,
    /// Distance between the feet centres, m.
    pub stance_width: f64,
    /// Pelvis forward offset from the feet midpoint, m.
    pub forward: f64,
    /// Pelvis lateral offset from the feet midpoint, m.
    pub lateral: f64,
}

/// Root-target motion and gait (dims 27-32).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Locomotion {
    /// Forward velocity in the heading frame, m/s.
    pub vx: f64,
    /// Lateral velocity in the heading frame, m/s.
    pub vy: f64,
    /// Yaw rate, rad/s.
    pub yaw_rate: f64,
    /// Swing apex, m.
    pub step_height: f64,
    /// One swing, s.
    pub step_period: f64,
    /// Largest foothold move per step, m.
    pub step_length: f64,
}

/// One 34-D action, by name.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Command {
    /// Arm joint targets (G1 joints 15-28), rad.
    pub arms: [f64; 14],
    /// Grip of the left and right hand, 0 open .. 1 closed.
    pub grip: [f64; 2],
    /// Pelvis posture.
    pub posture: Posture,
    /// Waist yaw, roll, pitch targets, rad.
    pub waist: [f64; 3],
    /// Locomotion.
    pub locomotion: Locomotion,
    /// Leg mode.
    pub mode: Mode,
}

/// Standing pelvis height with slightly bent knees, m.
pub const STAND_HEIGHT: f64 = 0.76;

/// Arms hanging beside the body, elbows slightly bent, rad.
pub const ARMS_REST: [f64; 14] = [0.2, 0.2, 0.0, 0.9, 0.0, 0.0, 0.0, 0.2, -0.2, 0.0, 0.9, 0.0, 0.0, 0.0];

impl Default for Command {
    /// Standing still, arms at rest, hands open.
    fn default() -> Self {
        Command {
            arms: ARMS_REST,
            grip: [0.0; 2],
            posture: Posture { height: STAND_HEIGHT, pitch: 0.0, roll: 0.0, stance_width: 0.24, forward: 0.0, lateral: 0.0 },
            waist: [0.0; 3],
            locomotion: Locomotion { vx: 0.0, vy: 0.0, yaw_rate: 0.0, step_height: 0.06, step_period: 0.45, step_length: 0.25 },
            mode: Mode::Stand,
        }
    }
}

impl Command {
    /// The 34-D vector.
    pub fn to_vector(&self) -> [f64; ACTION_DIM] {
        let mut v = [0.0; ACTION_DIM];
        v[0..14].copy_from_slice(&self.arms);
        v[14..16].copy_from_slice(&self.grip);
        let p = self.posture;
        v[18..24].copy_from_slice(&[p.height, p.pitch, p.roll, p.stance_width, p.forward, p.lateral]);
        v[24..27].copy_from_slice(&self.waist);
        let l = self.locomotion;
        v[27..33].copy_from_slice(&[l.vx, l.vy, l.yaw_rate, l.step_height, l.step_period, l.step_length]);
        v[33] = self.mode.value();
        v
    }

    /// Reads a 34-D vector, clipping every value into [`RANGES`] (NaN becomes the range's low end).
    pub fn from_vector(v: &[f64; ACTION_DIM]) -> Command {
        let mut c = [0.0; ACTION_DIM];
        for (i, (&x, [lo, hi])) in v.iter().zip(RANGES).enumerate() {
            c[i] = if x.is_nan() { lo } else { x.clamp(lo, hi) };
        }
        let mut arms = [0.0; 14];
        arms.copy_from_slice(&c[0..14]);
        Command {
            arms,
            grip: [c[14], c[15]],
            posture: Posture { height: c[18], pitch: c[19], roll: c[20], stance_width: c[21], forward: c[22], lateral: c[23] },
            waist: [c[24], c[25], c[26]],
            locomotion: Locomotion { vx: c[27], vy: c[28], yaw_rate: c[29], step_height: c[30], step_period: c[31], step_length: c[32] },
            mode: Mode::from_value(c[33]),
        }
    }

    /// Whether a hand's grip counts as closed.
    pub fn closed(&self, hand: usize) -> bool {
        self.grip[hand] > 0.5
    }
}

/// Normalizes an action with a dataset's mean and std, dividing by `max(std, NORM_EPS)`.
pub fn normalize(v: &[f64; ACTION_DIM], mean: &[f64; ACTION_DIM], std: &[f64; ACTION_DIM]) -> [f64; ACTION_DIM] {
    std::array::from_fn(|i| (v[i] - mean[i]) / std[i].max(NORM_EPS))
}

/// Inverse of [`normalize`].
pub fn denormalize(z: &[f64; ACTION_DIM], mean: &[f64; ACTION_DIM], std: &[f64; ACTION_DIM]) -> [f64; ACTION_DIM] {
    std::array::from_fn(|i| z[i] * std[i].max(NORM_EPS) + mean[i])
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn vector_round_trip_inside_ranges() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for _ in 0..200 {
            let mut v: [f64; ACTION_DIM] = std::array::from_fn(|i| {
                let [lo, hi] = RANGES[i];
                lo + (hi - lo) * rng.gen::<f64>()
            });
            v[33] = [0.0, 1.0, 2.0][rng.gen_range(0..3)];
            let back = Command::from_vector(&v).to_vector();
            assert_eq!(back, v);
        }
    }

    #[test]
    fn default_round_trips_and_head_is_zero() {
        let c = Command::default();
        assert_eq!(Command::from_vector(&c.to_vector()), c);
        assert_eq!(&c.to_vector()[16..18], &[0.0, 0.0]);
    }

    #[test]
    fn out_of_range_is_clipped_and_nan_is_low() {
        let mut v = Command::default().to_vector();
        v[14] = 3.0;
        v[18] = f64::NAN;
        v[16] = 0.7;
        v[33] = 7.0;
        let c = Command::from_vector(&v);
        assert_eq!(c.grip[0], 1.0);
        assert_eq!(c.posture.height, RANGES[18][0]);
        assert_eq!(c.to_vector()[16], 0.0);
        assert_eq!(c.mode, Mode::Kneel);
    }

    #[test]
    fn normalization_round_trip_with_constant_dims() {
        let v = Command::default().to_vector();
        let mean = v;
        let mut std = [0.5; ACTION_DIM];
        std[16] = 0.0;
        std[17] = 0.0;
        let z = normalize(&v, &mean, &std);
        assert!(z.iter().all(|x| x.is_finite() && x.abs() < 1e-12));
        let mut w = v;
        w[0] += 0.25;
        let z = normalize(&w, &mean, &std);
        assert!((z[0] - 0.5).abs() < 1e-12);
        let back = denormalize(&z, &mean, &std);
        for i in 0..ACTION_DIM {
            assert!((back[i] - w[i]).abs() < 1e-12);
        }
    }

    #[test]
    fn arm_ranges_match_the_model() {
        let joints = crate::scene::g1_joints().unwrap();
        for (k, j) in joints[15..29].iter().enumerate() {
            assert_eq!(RANGES[k], j.range, "{}", j.name);
        }
        for (k, j) in joints[12..15].iter().enumerate() {
            assert_eq!(RANGES[24 + k], j.range, "{}", j.name);
        }
    }
}
