//! Whole-body inverse kinematics: damped least squares with Levenberg-Marquardt damping and joint
//! limits, in the form of mink's QP that GMR solves.
//!
//! Each [`FrameTask`] asks a body's origin to reach a world pose. With the Jacobian `J_t` (6 x nv,
//! [`crate::kinematics`]) and error `e_t` (world position error, then the world rotation vector
//! `log(q_target q^-1)`) of each task and the cost vector `c_t = [pos_cost x3, rot_cost x3]`, one
//! step solves
//!
//! `min_dq  sum_t |diag(c_t) (J_t dq - e_t)|^2 + (damping + sum_t lm |diag(c_t) e_t|^2) |dq|^2`
//!
//! subject to `lo <= q + dq <= hi` for every joint (mink's objective, with its LM damping `lm = 1`
//! and GMR's `damping = 0.5`). The box is enforced by a small active-set loop: joints that would
//! leave their range are pinned on the bound and the rest re-solved, so limits hold exactly after
//! every step. A frame iterates until the error norm improves by less than `min_improvement`
//! (GMR: 0.001, at most 10 iterations after the first step).

use wbwam_motion::rotation::sub;
use wbwam_motion::{Quat, Vec3};

use crate::kinematics::{forward, nv, Pose, RobotState};
use crate::model::RobotModel;

/// A body that should reach a world pose.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameTask {
    /// Body index in the model.
    pub body: usize,
    /// Position cost (per metre).
    pub pos_cost: f64,
    /// Orientation cost (per radian).
    pub rot_cost: f64,
    /// Target pose of the body origin.
    pub target: Pose,
}

/// Solver settings; the defaults are GMR's.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IkOptions {
    /// Tikhonov damping on the step.
    pub damping: f64,
    /// Levenberg-Marquardt damping factor on the squared weighted error.
    pub lm_damping: f64,
    /// Iterations after the first step.
    pub max_iters: usize,
    /// Stop when the error norm improves by less than this.
    pub min_improvement: f64,
}

impl Default for IkOptions {
    fn default() -> Self {
        IkOptions { damping: 0.5, lm_damping: 1.0, max_iters: 10, min_improvement: 1e-3 }
    }
}

/// The IK solver for one model; owns its scratch buffers.
pub struct IkSolver {
    nv: usize,
    limits: Vec<[f64; 2]>,
    /// Velocity columns each body depends on (root 0..6, then its chain's joints), per body.
    columns: Vec<Vec<usize>>,
    poses: Vec<Pose>,
    h: Vec<f64>,
    g: Vec<f64>,
    dq: Vec<f64>,
    fixed: Vec<bool>,
}

/// World rotation vector taking `from` to `to`: `log(to * from^-1)`.
pub fn rotation_error(to: Quat, from: Quat) -> Vec3 {
    let mut d = to * from.conj();
    if d.w < 0.0 {
        d = -d;
    }
    d.to_axis_angle()
}

impl IkSolver {
    /// A solver for `model` enforcing `limits` (one `[lo, hi]` per joint, radians).
    pub fn new(model: &RobotModel, limits: Vec<[f64; 2]>) -> IkSolver {
        assert_eq!(limits.len(), model.dof());
        let nv = nv(model);
        let columns = (0..model.bodies.len())
            .map(|b| {
                let mut cols: Vec<usize> = (0..6).collect();
                let mut chain = Vec::new();
                let mut k = b;
                loop {
                    if let Some(j) = model.bodies[k].joint {
                        chain.push(6 + j);
                    }
                    match model.bodies[k].parent {
                        Some(p) => k = p,
                        None => break,
                    }
                }
                chain.reverse();
                cols.extend(chain);
                cols
            })
            .collect();
        IkSolver {
            nv,
            limits,
            columns,
            poses: vec![Pose::IDENTITY; model.bodies.len()],
            h: vec![0.0; nv * nv],
            g: vec![0.0; nv],
            dq: vec![0.0; nv],
            fixed: vec![false; nv],
        }
    }

    /// The limits the solver enforces.
    pub fn limits(&self) -> &[[f64; 2]] {
        &self.limits
    }

    /// Clamps a state's joints into the enforced limits.
    pub fn clamp(&self, state: &mut RobotState) {
        for (q, [lo, hi]) in state.q.iter_mut().zip(&self.limits) {
            *q = q.clamp(*lo, *hi);
        }
    }

    /// Norm of the concatenated unweighted task errors (GMR's convergence measure).
    pub fn error(&mut self, model: &RobotModel, state: &RobotState, tasks: &[FrameTask]) -> f64 {
        self.squared_errors(model, state, tasks, |_, pos2, rot2| pos2 + rot2).sqrt()
    }

    /// Sum over tasks of `f(task, |position error|^2, |rotation error|^2)` at `state`.
    fn squared_errors(&mut self, model: &RobotModel, state: &RobotState, tasks: &[FrameTask], f: impl Fn(&FrameTask, f64, f64) -> f64) -> f64 {
        forward(model, state, &mut self.poses);
        tasks
            .iter()
            .map(|t| {
                let p = self.poses[t.body];
                let ep = sub(t.target.pos, p.pos);
                let er = rotation_error(t.target.quat, p.quat);
                f(t, ep.iter().map(|v| v * v).sum(), er.iter().map(|v| v * v).sum())
            })
            .sum()
    }

    /// One damped least-squares step with limits; returns the error norm before the step.
    pub fn step(&mut self, model: &RobotModel, state: &mut RobotState, tasks: &[FrameTask], opts: &IkOptions) -> f64 {
        let nv = self.nv;
        forward(model, state, &mut self.poses);
        self.h.fill(0.0);
        self.g.fill(0.0);
        let mut mu = opts.damping;
        let mut err2 = 0.0;
        // Jacobian columns of the current task, 6 rows x columns.len().
        let mut jac = [[0.0f64; 6]; 48];
        for t in tasks {
            let pose = self.poses[t.body];
            let cols = &self.columns[t.body];
            let point = pose.pos;
            for (c, &col) in cols.iter().enumerate() {
                jac[c] = self.column(model, col, point);
            }
            let ep = sub(t.target.pos, pose.pos);
            let er = rotation_error(t.target.quat, pose.quat);
            let e = [ep[0], ep[1], ep[2], er[0], er[1], er[2]];
            let w = [t.pos_cost, t.pos_cost, t.pos_cost, t.rot_cost, t.rot_cost, t.rot_cost];
            let mut we2 = 0.0;
            for r in 0..6 {
                err2 += e[r] * e[r];
                we2 += (w[r] * e[r]).powi(2);
            }
            mu += opts.lm_damping * we2;
            for (a, &ca) in cols.iter().enumerate() {
                let mut ga = 0.0;
                for r in 0..6 {
                    ga += w[r] * w[r] * jac[a][r] * e[r];
                }
                self.g[ca] += ga;
                for (b, &cb) in cols.iter().enumerate().skip(a) {
                    let mut s = 0.0;
                    for r in 0..6 {
                        s += w[r] * w[r] * jac[a][r] * jac[b][r];
                    }
                    self.h[ca * nv + cb] += s;
                }
            }
        }
        for a in 0..nv {
            self.h[a * nv + a] += mu;
            for b in 0..a {
                self.h[a * nv + b] = self.h[b * nv + a];
            }
        }
        self.solve_with_limits(state);
        state.integrate(&self.dq);
        // `q + (bound - q)` can land one ulp outside the bound: clamp so the limits hold exactly.
        self.clamp(state);
        err2.sqrt()
    }

    /// Solves a frame GMR's way: step, then keep stepping while the error improves by at least
    /// `min_improvement`, at most `max_iters` more times. Returns (steps, final error norm).
    pub fn solve(&mut self, model: &RobotModel, state: &mut RobotState, tasks: &[FrameTask], opts: &IkOptions) -> (usize, f64) {
        let mut current = self.step(model, state, tasks, opts);
        let mut next = self.error(model, state, tasks);
        let mut steps = 1;
        while current - next > opts.min_improvement && steps <= opts.max_iters {
            current = next;
            self.step(model, state, tasks, opts);
            next = self.error(model, state, tasks);
            steps += 1;
        }
        (steps, next)
    }

    /// The objective's task part, `sum_t |diag(c_t) e_t|^2`, at `state`.
    pub fn cost(&mut self, model: &RobotModel, state: &RobotState, tasks: &[FrameTask]) -> f64 {
        self.squared_errors(model, state, tasks, |t, pos2, rot2| t.pos_cost.powi(2) * pos2 + t.rot_cost.powi(2) * rot2)
    }

    /// Jacobian column `col` (6 rows) of a point on a body whose chain contains `col`.
    fn column(&self, model: &RobotModel, col: usize, point: Vec3) -> [f64; 6] {
        let root = self.poses[0].pos;
        if col < 3 {
            let mut c = [0.0; 6];
            c[col] = 1.0;
            return c;
        }
        let (axis, anchor) = if col < 6 {
            let mut a = [0.0; 3];
            a[col - 3] = 1.0;
            (a, root)
        } else {
            let jt = &model.joints[col - 6];
            let pose = self.poses[jt.body];
            (pose.quat.rotate(jt.axis), pose.transform(jt.anchor))
        };
        let v = wbwam_motion::rotation::cross(axis, sub(point, anchor));
        [v[0], v[1], v[2], axis[0], axis[1], axis[2]]
    }

    /// Solves `H dq = g` with the joints that would leave their range pinned on the bound.
    fn solve_with_limits(&mut self, state: &RobotState) {
        let nv = self.nv;
        self.fixed.fill(false);
        for _round in 0..4 {
            let mut rhs = self.g.clone();
            for a in 0..nv {
                if self.fixed[a] {
                    for b in 0..nv {
                        if !self.fixed[b] {
                            rhs[b] -= self.h[b * nv + a] * self.dq[a];
                        }
                    }
                }
            }
            let free: Vec<usize> = (0..nv).filter(|&a| !self.fixed[a]).collect();
            let sol = cholesky_solve(&self.h, nv, &free, &rhs);
            for (k, &a) in free.iter().enumerate() {
                self.dq[a] = sol[k];
            }
            let mut changed = false;
            for j in 0..self.limits.len() {
                let a = 6 + j;
                if self.fixed[a] {
                    continue;
                }
                let [lo, hi] = self.limits[j];
                let q = state.q[j] + self.dq[a];
                if q < lo || q > hi {
                    self.dq[a] = q.clamp(lo, hi) - state.q[j];
                    self.fixed[a] = true;
                    changed = true;
                }
            }
            if !changed {
                return;
            }
        }
        // Out of rounds: clamp what is left so the limits still hold exactly.
        for j in 0..self.limits.len() {
            let [lo, hi] = self.limits[j];
            self.dq[6 + j] = (state.q[j] + self.dq[6 + j]).clamp(lo, hi) - state.q[j];
        }
    }
}

/// Solves the sub-system of the symmetric positive-definite `h` (n x n) on the indices `idx`.
fn cholesky_solve(h: &[f64], n: usize, idx: &[usize], rhs: &[f64]) -> Vec<f64> {
    let m = idx.len();
    let mut l = vec![0.0; m * m];
    for i in 0..m {
        for j in 0..=i {
            let mut s = h[idx[i] * n + idx[j]];
            for k in 0..j {
                s -= l[i * m + k] * l[j * m + k];
            }
            if i == j {
                l[i * m + i] = s.max(1e-12).sqrt();
            } else {
                l[i * m + j] = s / l[j * m + j];
            }
        }
    }
    let mut y: Vec<f64> = idx.iter().map(|&a| rhs[a]).collect();
    for i in 0..m {
        for k in 0..i {
            y[i] -= l[i * m + k] * y[k];
        }
        y[i] /= l[i * m + i];
    }
    for i in (0..m).rev() {
        for k in i + 1..m {
            y[i] -= l[k * m + i] * y[k];
        }
        y[i] /= l[i * m + i];
    }
    y
}
