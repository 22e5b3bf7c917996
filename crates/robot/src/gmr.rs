//! GMR's IK configuration files (`smplx_to_g1.json`, `bvh_lafan1_to_g1.json`, ...).
//!
//! Format (GMR @ 62ecdff): `ik_match_table{1,2}` map a robot body to `[human_body, pos_weight,
//! rot_weight, [dx, dy, dz], [qw, qx, qy, qz]]`. The quaternion is scalar first and right-multiplied
//! onto the human body's orientation (`q_target = q_human * q_offset`); the offset (metres) is then
//! added in the frame of that rotated orientation. `human_scale_table` scales the root position and
//! every listed body's position relative to the root; bodies it does not list are not targets.
//! GMR builds the targets of both stages from table 1's offsets, and so do we.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Deserialize;
use wbwam_motion::{Quat, Vec3};

/// A problem reading an IK configuration.
#[derive(Debug, thiserror::Error)]
pub enum IkConfigError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    /// The file is not a GMR IK configuration.
    #[error("{path}: {message}")]
    Parse { path: PathBuf, message: String },
}

/// One tracked pair: a robot body follows a human body.
#[derive(Clone, Debug, PartialEq)]
pub struct IkEntry {
    /// Robot body (MJCF body name).
    pub robot_body: String,
    /// Human body it tracks.
    pub human_body: String,
    /// Position cost (mink `position_cost`; the squared cost weighs the squared error).
    pub pos_weight: f64,
    /// Orientation cost.
    pub rot_weight: f64,
    /// Position offset in the rotated target frame, metres (table 1's, see the module doc).
    pub pos_offset: Vec3,
    /// Rotation offset right-multiplied onto the human orientation.
    pub rot_offset: Quat,
}

/// A GMR IK configuration.
#[derive(Clone, Debug, PartialEq)]
pub struct IkConfig {
    /// Root body of the robot.
    pub robot_root: String,
    /// Root body of the human skeleton.
    pub human_root: String,
    /// Metres subtracted from every target height.
    pub ground_height: f64,
    /// The human height the scale table assumes, metres.
    pub human_height_assumption: f64,
    /// Per human body scale factor.
    pub human_scale: BTreeMap<String, f64>,
    /// Stage 1 tasks (orientation-heavy), entries with both weights 0 removed.
    pub stage1: Vec<IkEntry>,
    /// Stage 2 tasks (position-heavy), with table 1's offsets.
    pub stage2: Vec<IkEntry>,
}

#[derive(Deserialize)]
struct RawConfig {
    robot_root_name: String,
    human_root_name: String,
    ground_height: f64,
    human_height_assumption: f64,
    use_ik_match_table1: bool,
    use_ik_match_table2: bool,
    human_scale_table: BTreeMap<String, f64>,
    ik_match_table1: BTreeMap<String, (String, f64, f64, Vec3, [f64; 4])>,
    ik_match_table2: BTreeMap<String, (String, f64, f64, Vec3, [f64; 4])>,
}

impl IkConfig {
    /// Reads a GMR IK configuration file.
    pub fn load(path: &Path) -> Result<IkConfig, IkConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| IkConfigError::Io { path: path.into(), source })?;
        IkConfig::parse(&text, path)
    }

    /// Parses the JSON text of a GMR IK configuration; `origin` names it in errors.
    pub fn parse(text: &str, origin: &Path) -> Result<IkConfig, IkConfigError> {
        let err = |message: String| IkConfigError::Parse { path: origin.into(), message };
        let raw: RawConfig = serde_json::from_str(text).map_err(|e| err(e.to_string()))?;
        let table1 = entries(&raw.ik_match_table1, &raw.ik_match_table1).map_err(&err)?;
        let stage2 = entries(&raw.ik_match_table2, &raw.ik_match_table1).map_err(&err)?;
        Ok(IkConfig {
            robot_root: raw.robot_root_name,
            human_root: raw.human_root_name,
            ground_height: raw.ground_height,
            human_height_assumption: raw.human_height_assumption,
            human_scale: raw.human_scale_table,
            stage1: if raw.use_ik_match_table1 { table1 } else { Vec::new() },
            stage2: if raw.use_ik_match_table2 { stage2 } else { Vec::new() },
        })
    }

    /// Human bodies any stage tracks, sorted.
    pub fn human_bodies(&self) -> Vec<String> {
        let mut v: Vec<String> = self.stage1.iter().chain(&self.stage2).map(|e| e.human_body.clone()).collect();
        v.sort();
        v.dedup();
        v
    }
}

type RawTable = BTreeMap<String, (String, f64, f64, Vec3, [f64; 4])>;

/// Entries of `table` with the offsets of `offsets` (GMR uses table 1's for both stages).
fn entries(table: &RawTable, offsets: &RawTable) -> Result<Vec<IkEntry>, String> {
    let mut out = Vec::new();
    for (robot_body, (human_body, pos_weight, rot_weight, _, _)) in table {
        if *pos_weight == 0.0 && *rot_weight == 0.0 {
            continue;
        }
        let (_, _, _, pos_offset, q) = offsets
            .get(robot_body)
            .ok_or_else(|| format!("`{robot_body}` is in ik_match_table2 but not in ik_match_table1"))?;
        let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
        if (n - 1.0).abs() > 1e-3 {
            return Err(format!("`{robot_body}`: offset quaternion {q:?} is not unit"));
        }
        out.push(IkEntry {
            robot_body: robot_body.clone(),
            human_body: human_body.clone(),
            pos_weight: *pos_weight,
            rot_weight: *rot_weight,
            pos_offset: *pos_offset,
            rot_offset: Quat { w: q[0], x: q[1], y: q[2], z: q[3] }.normalize(),
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn g1_config_reads_with_table1_offsets_in_both_stages() {
        let text = include_str!("../../../assets/robots/gmr/smplx_to_g1.json");
        let c = IkConfig::parse(text, Path::new("smplx_to_g1.json")).unwrap();
        assert_eq!(c.robot_root, "pelvis");
        assert_eq!(c.human_scale["left_wrist"], 0.8);
        // Table 1: 14 entries, none all-zero. Table 2 drops torso_link? No: it has rot 10.
        assert_eq!(c.stage1.len(), 14);
        assert_eq!(c.stage2.len(), 14);
        let toe2 = c.stage2.iter().find(|e| e.robot_body == "left_toe_link").unwrap();
        assert_eq!((toe2.pos_weight, toe2.rot_weight), (100.0, 50.0));
        // Table 2 writes [0, 0, 0] for the toe offset; table 1's [0, 0.02, 0] is the one used.
        assert_eq!(toe2.pos_offset, [0.0, 0.02, 0.0]);
        let hip1 = c.stage1.iter().find(|e| e.robot_body == "left_hip_roll_link").unwrap();
        assert_eq!((hip1.pos_weight, hip1.rot_weight), (0.0, 10.0));
    }

    /// Our variant differs from GMR's SMPL-X config in the four hip tasks' robot body only.
    #[test]
    fn hip_yaw_variant_moves_only_the_hip_tasks() {
        let gmr = IkConfig::parse(include_str!("../../../assets/robots/gmr/smplx_to_g1.json"), Path::new("smplx_to_g1.json")).unwrap();
        let ours = IkConfig::parse(include_str!("../../../assets/robots/gmr/smplx_to_g1.hip-yaw.json"), Path::new("hip-yaw")).unwrap();
        let renamed = |entries: &[IkEntry]| {
            let mut v: Vec<IkEntry> =
                entries.iter().map(|e| IkEntry { robot_body: e.robot_body.replace("hip_roll_link", "hip_yaw_link"), ..e.clone() }).collect();
            v.sort_by(|a, b| a.robot_body.cmp(&b.robot_body));
            v
        };
        assert_eq!(renamed(&ours.stage1), renamed(&gmr.stage1));
        assert_eq!(renamed(&ours.stage2), renamed(&gmr.stage2));
        assert_eq!(ours.stage1.iter().filter(|e| e.robot_body.ends_with("hip_yaw_link")).count(), 2);
        assert!(ours.stage2.iter().all(|e| !e.robot_body.ends_with("hip_roll_link")));
        assert_eq!((ours.human_scale, ours.human_height_assumption), (gmr.human_scale, gmr.human_height_assumption));
    }

    #[test]
    fn bad_json_names_the_file() {
        let e = IkConfig::parse("{\"robot_root_name\": 3}", Path::new("x.json")).unwrap_err();
        assert!(e.to_string().starts_with("x.json: "), "{e}");
    }
}
