#!/usr/bin/env python3
"""Export forward-kinematics fixtures from MuJoCo for crates/robot/tests/model.rs.

Writes crates/robot/tests/fixtures/g1_fk.json: for three models, MuJoCo's joint order, joint limits,
body order and, for a handful of configurations, qpos and the world pose of every body (xpos, xquat
w-first) and of the sites, after mj_kinematics. The models:

- g1_mocap_29dof: assets/robots/unitree_g1/g1_mocap_29dof.gmr.xml, the model GMR solves IK on, with
  the <mesh> assets and mesh geoms stripped (the STL files are not shipped; geoms do not move bodies);
- mjcf_features: crates/robot/tests/fixtures/mjcf_features.xml (degrees, euler sequences, default
  classes, frames, joint anchors and ref);
- urdf_features: crates/robot/tests/fixtures/urdf_features.urdf, through MuJoCo's URDF importer.

Configurations: zero (the model's own root pose), two hand-chosen poses and three seeded random ones
(joints uniform within their range, or +-pi when unlimited), all but the first with a non-trivial
root pose for floating-base models. Values are rounded to 12 decimals (positions are ~1 m, so
1e-12 m is far below the 1e-9 m tolerance of the test).

Needs the MuJoCo Python bindings (`python3 -m venv /work/.venv-mujoco &&
/work/.venv-mujoco/bin/pip install mujoco==3.17.0`):

    /work/.venv-mujoco/bin/python scripts/robot/export_fk_fixture.py
"""
from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np

REPO = Path(__file__).resolve().parents[2]
FIXTURES = REPO / "crates" / "robot" / "tests" / "fixtures"
OUT = FIXTURES / "g1_fk.json"
G1 = REPO / "assets" / "robots" / "unitree_g1" / "g1_mocap_29dof.gmr.xml"


def strip_meshes(path: Path) -> str:
    """The MJCF text without <mesh> assets and without geoms that use a mesh."""
    tree = ET.parse(path)
    for parent in tree.iter():
        for child in list(parent):
            if child.tag == "mesh" or (child.tag == "geom" and "mesh" in child.attrib):
                parent.remove(child)
    return ET.tostring(tree.getroot(), encoding="unicode")


def quat_from_axis_angle(axis, angle):
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis)
    return np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * axis])


def r(values):
    return [round(float(v), 12) for v in values]


def name(m, kind, i):
    return mujoco.mj_id2name(m, kind, i)


def hinge_joints(m):
    """(joint id, name, qpos address) of every hinge joint, in model order."""
    out = []
    for j in range(m.njnt):
        if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE:
            out.append((j, name(m, mujoco.mjtObj.mjOBJ_JOINT, j), int(m.jnt_qposadr[j])))
        elif m.jnt_type[j] != mujoco.mjtJoint.mjJNT_FREE:
            raise SystemExit(f"unexpected joint type in {name(m, mujoco.mjtObj.mjOBJ_JOINT, j)}")
    return out


def export(m, label, hand_poses, seed):
    """The fixture entry of model `m`: meta data and the FK of every configuration."""
    d = mujoco.MjData(m)
    floating = m.njnt > 0 and m.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE
    joints = hinge_joints(m)
    ranges = []
    for j, _, _ in joints:
        ranges.append([float(x) for x in m.jnt_range[j]] if m.jnt_limited[j] else None)
    bodies = [name(m, mujoco.mjtObj.mjOBJ_BODY, b) for b in range(1, m.nbody)]
    sites = [name(m, mujoco.mjtObj.mjOBJ_SITE, s) for s in range(m.nsite)]

    rng = np.random.default_rng(seed)
    configs = []

    def add(config_label, root_pos, root_quat, q_by_name):
        qpos = m.qpos0.copy()
        if floating:
            qpos[0:3] = root_pos
            qpos[3:7] = np.asarray(root_quat) / np.linalg.norm(root_quat)
        for (j, jname, adr), rng_ in zip(joints, ranges):
            v = q_by_name.get(jname, 0.0)
            if rng_ is not None:
                v = min(max(v, rng_[0]), rng_[1])
            qpos[adr] = v
        d.qpos[:] = qpos
        mujoco.mj_kinematics(m, d)
        site_quat = {}
        for s, sname in enumerate(sites):
            q = np.zeros(4)
            mujoco.mju_mat2Quat(q, d.site_xmat[s])
            site_quat[sname] = r(q)
        configs.append(
            {
                "label": config_label,
                "qpos": r(qpos),
                "xpos": {b: r(d.xpos[i + 1]) for i, b in enumerate(bodies)},
                "xquat": {b: r(d.xquat[i + 1]) for i, b in enumerate(bodies)},
                "site_xpos": {s: r(d.site_xpos[k]) for k, s in enumerate(sites)},
                "site_xquat": site_quat,
            }
        )

    root_pos0 = m.qpos0[0:3].copy() if floating else np.zeros(3)
    root_quat0 = m.qpos0[3:7].copy() if floating else np.array([1.0, 0, 0, 0])
    add("zero", root_pos0, root_quat0, {})
    for pose_label, (root_pos, axis, angle, q) in hand_poses.items():
        add(pose_label, root_pos, quat_from_axis_angle(axis, angle), q)
    for k in range(3):
        q = {}
        for (j, jname, _), rng_ in zip(joints, ranges):
            lo, hi = rng_ if rng_ is not None else (-math.pi, math.pi)
            q[jname] = float(rng.uniform(lo, hi))
        root_pos = root_pos0 + rng.uniform(-0.5, 0.5, 3)
        root_quat = rng.normal(size=4)
        add(f"random{k}", root_pos, root_quat, q)

    return {
        "label": label,
        "floating": bool(floating),
        "joints": [jname for _, jname, _ in joints],
        "qpos_address": [adr for _, _, adr in joints],
        "jnt_range": ranges,
        "bodies": bodies,
        "sites": sites,
        "configs": configs,
    }


def main():
    g1 = mujoco.MjModel.from_xml_string(strip_meshes(G1))
    g1_poses = {
        "squat": (
            [0.3, -0.2, 0.6],
            [0, 0, 1],
            math.radians(30),
            {
                "left_hip_pitch_joint": -1.0,
                "right_hip_pitch_joint": -1.1,
                "left_knee_joint": 1.6,
                "right_knee_joint": 1.5,
                "left_ankle_pitch_joint": -0.6,
                "right_ankle_pitch_joint": -0.5,
                "waist_pitch_joint": 0.3,
                "left_shoulder_pitch_joint": -0.5,
                "right_shoulder_pitch_joint": -0.7,
            },
        ),
        "wave": (
            [-0.1, 0.4, 0.9],
            [0.2, 1.0, 0.1],
            0.4,
            {
                "right_shoulder_roll_joint": -1.4,
                "right_shoulder_yaw_joint": 0.5,
                "right_elbow_joint": 1.2,
                "right_wrist_pitch_joint": 0.7,
                "left_wrist_roll_joint": 1.0,
                "left_hip_roll_joint": 0.4,
                "left_hip_yaw_joint": -0.6,
                "waist_yaw_joint": 0.8,
                "waist_roll_joint": -0.3,
            },
        ),
    }
    features = mujoco.MjModel.from_xml_path(str(FIXTURES / "mjcf_features.xml"))
    feature_poses = {
        "bent": ([0.2, 0.1, 0.8], [1, -1, 0.5], 1.0, {"shoulder": 0.5, "elbow": -0.3, "wrist": 2.5, "hip": -0.2}),
        "upside_down": ([0.0, 0.0, 1.5], [1, 0, 0], math.pi, {"shoulder": -0.7, "elbow": 1.0, "wrist": -3.0, "hip": 0.1}),
    }
    urdf = mujoco.MjModel.from_xml_path(str(FIXTURES / "urdf_features.urdf"))
    urdf_poses = {
        "bent": ([0, 0, 0], [0, 0, 1], 0.0, {"j1": 0.8, "j2": -2.0, "j3": 0.3}),
        "other": ([0, 0, 0], [0, 0, 1], 0.0, {"j1": -0.9, "j2": 3.0, "j3": -0.45}),
    }
    out = {
        "about": (
            "Forward kinematics by MuJoCo (mj_kinematics) for crates/robot/tests/model.rs; written by "
            "scripts/robot/export_fk_fixture.py. qpos is MuJoCo's (free root: x y z, quaternion w x y z, "
            "then the hinge joints at qpos_address); xquat and site_xquat are w x y z, world frame, metres."
        ),
        "mujoco_version": mujoco.__version__,
        "models": {
            "g1_mocap_29dof": export(g1, "assets/robots/unitree_g1/g1_mocap_29dof.gmr.xml", g1_poses, seed=1),
            "mjcf_features": export(features, "crates/robot/tests/fixtures/mjcf_features.xml", feature_poses, seed=2),
            "urdf_features": export(urdf, "crates/robot/tests/fixtures/urdf_features.urdf", urdf_poses, seed=3),
        },
    }
    OUT.write_text(json.dumps(out, separators=(",", ":")) + "\n")
    print(f"wrote {OUT} ({OUT.stat().st_size} bytes)")


if __name__ == "__main__":
    main()
