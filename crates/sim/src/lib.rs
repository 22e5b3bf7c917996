//! The simulated G1 task suite: MuJoCo scenes of the Unitree G1 29-DoF, the 34-D action interface,
//! a low-level controller with a pelvis support, four tasks scored by sequential milestones, scripted
//! experts, LeRobot demonstrations and the evaluator.
//!
//! This crate links MuJoCo 3.17.0 (`scripts/setup-mujoco.sh`); nothing else in the workspace does.

pub mod action;
pub mod bench;
pub mod controller;
pub mod demos;
pub mod env;
pub mod eval;
pub mod expert;
pub mod scene;
pub mod support;
pub mod task;
