//! Forward kinematics and Jacobians.
//!
//! A [`RobotState`] is the floating-base pose plus the joint angles. Velocities are generalized as
//! `nv = 6 + dof` columns: root linear velocity (3, world frame), root angular velocity (3, world
//! frame), then the joint rates in model order. A Jacobian has 6 rows: the linear velocity of a point
//! fixed on a body (world frame), then the body's angular velocity (world frame).

use wbwam_motion::rotation::{add, cross, sub};
use wbwam_motion::{Quat, Vec3};

use crate::model::RobotModel;

/// A rigid pose in the world frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    /// Position, metres.
    pub pos: Vec3,
    /// Orientation (body frame to world).
    pub quat: Quat,
}

impl Pose {
    /// The identity pose.
    pub const IDENTITY: Pose = Pose { pos: [0.0; 3], quat: Quat::IDENTITY };

    /// Maps a point given in this frame to the world.
    pub fn transform(&self, p: Vec3) -> Vec3 {
        add(self.pos, self.quat.rotate(p))
    }
}

/// The robot's configuration: floating-base pose and joint angles.
#[derive(Clone, Debug, PartialEq)]
pub struct RobotState {
    /// Root body position in the world, metres.
    pub root_pos: Vec3,
    /// Root body orientation in the world.
    pub root_quat: Quat,
    /// Joint angles in model order, radians.
    pub q: Vec<f64>,
}

impl RobotState {
    /// The model's zero configuration with its root where the model puts it.
    pub fn zero(model: &RobotModel) -> RobotState {
        RobotState { root_pos: model.bodies[0].pos, root_quat: model.bodies[0].quat, q: vec![0.0; model.dof()] }
    }

    /// Applies a generalized displacement `dv` (length `6 + dof`, layout of the module doc): the root
    /// rotates by the world-frame rotation vector `dv[3..6]`.
    pub fn integrate(&mut self, dv: &[f64]) {
        self.root_pos = add(self.root_pos, [dv[0], dv[1], dv[2]]);
        self.root_quat = (Quat::from_axis_angle([dv[3], dv[4], dv[5]]) * self.root_quat).normalize();
        for (q, d) in self.q.iter_mut().zip(&dv[6..]) {
            *q += d;
        }
    }
}

/// World poses of every body for one state; `out` has one entry per body.
pub fn forward(model: &RobotModel, state: &RobotState, out: &mut [Pose]) {
    assert_eq!(out.len(), model.bodies.len());
    assert_eq!(state.q.len(), model.dof());
    for (i, b) in model.bodies.iter().enumerate() {
        let parent = match b.parent {
            None => {
                out[0] = Pose { pos: state.root_pos, quat: state.root_quat };
                continue;
            }
            Some(p) => out[p],
        };
        // Local transform Trans(pos) Rot(quat) Trans(anchor) Rot(axis, q) Trans(-anchor).
        let (local_pos, local_quat) = match b.joint {
            None => (b.pos, b.quat),
            Some(j) => {
                let jt = &model.joints[j];
                let r = Quat::from_axis_angle_parts(jt.axis, state.q[j]);
                let shift = sub(jt.anchor, r.rotate(jt.anchor));
                (add(b.pos, b.quat.rotate(shift)), b.quat * r)
            }
        };
        out[i] = Pose { pos: parent.transform(local_pos), quat: parent.quat * local_quat };
    }
}

/// World poses of every body for each state of a trajectory, `[frame][body]`.
pub fn forward_trajectory(model: &RobotModel, states: &[RobotState]) -> Vec<Vec<Pose>> {
    states
        .iter()
        .map(|s| {
            let mut out = vec![Pose::IDENTITY; model.bodies.len()];
            forward(model, s, &mut out);
            out
        })
        .collect()
}

/// Number of generalized velocity columns, `6 + dof`.
pub fn nv(model: &RobotModel) -> usize {
    6 + model.dof()
}

/// The 6 x nv Jacobian (row-major into `out`) of the point `point` (world frame) fixed on `body`,
/// given the poses of [`forward`] for the same state.
pub fn jacobian(model: &RobotModel, poses: &[Pose], body: usize, point: Vec3, out: &mut [f64]) {
    let nv = nv(model);
    assert_eq!(out.len(), 6 * nv);
    out.fill(0.0);
    let root = poses[0].pos;
    let r = sub(point, root);
    for k in 0..3 {
        // Root translation moves the point one to one.
        out[k * nv + k] = 1.0;
        // Root rotation about world axis k: linear e_k x r, angular e_k.
        let mut e = [0.0; 3];
        e[k] = 1.0;
        let v = cross(e, r);
        for row in 0..3 {
            out[row * nv + 3 + k] = v[row];
        }
        out[(3 + k) * nv + 3 + k] = 1.0;
    }
    let mut b = body;
    loop {
        if let Some(j) = model.bodies[b].joint {
            let jt = &model.joints[j];
            let pose = poses[b];
            let axis = pose.quat.rotate(jt.axis);
            let anchor = pose.transform(jt.anchor);
            let v = cross(axis, sub(point, anchor));
            let col = 6 + j;
            for row in 0..3 {
                out[row * nv + col] = v[row];
                out[(3 + row) * nv + col] = axis[row];
            }
        }
        match model.bodies[b].parent {
            Some(p) => b = p,
            None => break,
        }
    }
}
