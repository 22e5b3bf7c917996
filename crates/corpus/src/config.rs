//! The corpus build configuration (TOML).
//!
//! ```toml
//! [filters]                 # all optional; defaults shown
//! min_frames = 15           # the paper's
//! max_abs_axis_angle = 5.0  # the paper's, on raw SMPL axis-angle before canonicalization
//! max_joint_step_deg = 60.0 # ours: any joint turning more between two 30 fps frames
//! max_root_step_m = 0.5     # ours: root translation jump between two 30 fps frames
//! on_discontinuity = "drop" # or "split": cut at each discontinuity, keep pieces >= min_frames
//!
//! [[source]]
//! name = "cmu-mb31"
//! paths = ["cmu/mb31/*.bvh.gz"]   # globs, relative to the config file (or `root`)
//! format = "bvh"                  # "bvh", "smpl" or "humanoid" (below)
//! rig = "cmu-mb31"                # or mapping = "my-rig.toml"; absent: auto-detect
//! fps = 120                       # optional override of the file's rate
//! text = "cmu"                    # "cmu", "bandai", "lafan1", "humanml3d", "tsv" or "none"
//! text_path = "cmu/trial_descriptions.csv"
//! capture = "cmu-trial"           # "cmu-trial" (the subject_trial id), "file" (default) or "stem"
//! weight = 1.0
//!
//! [[source]]                      # robot joint states through the robot's adapter G_e
//! name = "g1-moves"
//! paths = ["humanoid/g1_moves/*.csv.gz"]
//! format = "humanoid"
//! robot = "g1"                    # a built-in robot (its model names the CSV columns)
//! layout = "unitree-csv"          # "unitree-csv", "npz" or "lerobot" (paths name dataset roots)
//! fps = 60                        # required for unitree-csv (the CSV does not store it)
//! adapter = "../runs/adapter-g1"  # checkpoint, relative to the config file's folder (not `root`)
//! capture = "stem"                # the default for humanoid sources: the bare take name
//! ```
//!
//! A humanoid sequence is read with its layout's reader, reduced to the joints the adapter reads
//! (a sequence lacking any is rejected, naming them, never zero-filled), mapped to the 63-D by the
//! adapter at the file's rate, given the canonical root pose of the robot's floating base
//! (required), resampled to 30 fps and filtered like every other source.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// A configuration problem.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    /// The file is not valid TOML of the expected shape.
    #[error("{path}: {message}")]
    Parse { path: PathBuf, message: String },
    /// A value is out of range.
    #[error("{path}: source `{source_name}`: {message}")]
    Invalid { path: PathBuf, source_name: String, message: String },
    /// A quality-filter threshold is not a positive finite number (NaN would pass every sequence).
    #[error("{path}: [filters] {key} = {value:?} must be a positive finite number")]
    Filter { path: PathBuf, key: &'static str, value: f64 },
}

/// What to do with a sequence that has a discontinuity.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum OnDiscontinuity {
    /// Reject the whole sequence (the paper's behaviour).
    #[default]
    Drop,
    /// Cut at each discontinuity and keep the pieces of at least `min_frames`.
    Split,
}

/// Quality filter thresholds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Filters {
    /// Sequences shorter than this (30 fps frames) are dropped.
    pub min_frames: usize,
    /// Any raw source axis-angle component above this (radians) rejects the sequence.
    pub max_abs_axis_angle: f64,
    /// A joint turning more than this (degrees) between two 30 fps frames is a discontinuity.
    pub max_joint_step_deg: f64,
    /// A root translation step above this (meters) between two 30 fps frames is a discontinuity.
    pub max_root_step_m: f64,
    /// Drop or split at discontinuities.
    pub on_discontinuity: OnDiscontinuity,
}

impl Filters {
    /// The first threshold that is not a positive finite number, with its key: NaN compares false
    /// and would let every sequence through, a negative or infinite one reject or pass them all.
    pub fn first_invalid(&self) -> Option<(&'static str, f64)> {
        [("max_abs_axis_angle", self.max_abs_axis_angle), ("max_joint_step_deg", self.max_joint_step_deg), ("max_root_step_m", self.max_root_step_m)]
            .into_iter()
            .find(|&(_, v)| !(v.is_finite() && v > 0.0))
    }
}

impl Default for Filters {
    fn default() -> Self {
        Filters {
            min_frames: 15,
            max_abs_axis_angle: 5.0,
            max_joint_step_deg: 60.0,
            max_root_step_m: 0.5,
            on_discontinuity: OnDiscontinuity::Drop,
        }
    }
}

/// File format of a source.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Format {
    /// BVH, `.bvh` or `.bvh.gz`.
    Bvh,
    /// SMPL-family `.npz`.
    Smpl,
    /// Robot joint states (see [`JointLayout`]), mapped into the 63-D by an adapter.
    Humanoid,
}

/// File layout of a humanoid source (the readers of `wbwam_robot`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum JointLayout {
    /// Unitree CSV (`.csv` or `.csv.gz`): root pose and the robot model's joints per row.
    UnitreeCsv,
    /// The joint-state `.npz` of `wbwam_robot::humanoid` (named joints, optional root).
    Npz,
    /// LeRobot v2.1 dataset roots; every episode on disk is one sequence.
    Lerobot,
}

/// Where a sequence's texts come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum TextSource {
    /// No text.
    #[default]
    None,
    /// CMU `trial_descriptions.csv` (`subject_trial,description`), keyed by the file's trial id.
    Cmu,
    /// Bandai-Namco file names `dataset-N_{content}_{style}_{NNN}`.
    Bandai,
    /// LAFAN1 take names `{action}{N}_subject{M}` (`fallAndGetUp2_subject2`): the action in words.
    Lafan1,
    /// HumanML3D-style `<text_path>/<stem>.txt`, one `caption#tokens#start#end` per line.
    Humanml3d,
    /// A `name<TAB>text` table keyed by file stem.
    Tsv,
}

/// How copies of one capture are recognised.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CaptureRule {
    /// The source name and the file stem (`lafan1:walk4_subject1`): the default except for
    /// humanoid sources.
    File,
    /// The CMU `subject_trial` id (`07_01`), shared by every rig of that trial.
    CmuTrial,
    /// The bare file stem (`walk4_subject1`), shared by every source that names a take alike (a
    /// robot retarget named after its human take): the default for humanoid sources.
    Stem,
}

/// One source of the corpus.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SourceConfig {
    /// Name shown in the stats table.
    pub name: String,
    /// Path globs.
    pub paths: Vec<String>,
    /// File format.
    pub format: Format,
    /// Built-in rig profile name (BVH).
    pub rig: Option<String>,
    /// User mapping TOML (BVH).
    pub mapping: Option<PathBuf>,
    /// Built-in robot name (humanoid). The humanoid fields are not serialized when absent, which
    /// keeps them out of the stored config of every other source.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub robot: Option<String>,
    /// Joint-state file layout (humanoid).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub layout: Option<JointLayout>,
    /// Adapter checkpoint (humanoid), resolved against the config file's folder.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub adapter: Option<PathBuf>,
    /// Frame-rate override; for `layout = "unitree-csv"` the files' rate, which is required.
    pub fps: Option<f64>,
    /// Where the texts come from.
    #[serde(default)]
    pub text: TextSource,
    /// File the texts come from (CMU csv, TSV table, HumanML3D folder).
    pub text_path: Option<PathBuf>,
    /// Capture-id rule; `None` means the format's default (see [`SourceConfig::capture_rule`]).
    /// [`CorpusConfig::from_toml`] fills it in, so the stored config states it.
    #[serde(default)]
    pub capture: Option<CaptureRule>,
    /// Sampling weight.
    #[serde(default = "one")]
    pub weight: f64,
}

fn one() -> f64 {
    1.0
}

impl SourceConfig {
    /// The built-in procedural source (rig `wbwam-synth`): `paths` globs, texts from a `texts.tsv`.
    pub fn synthetic(paths: Vec<String>, texts: Option<PathBuf>) -> SourceConfig {
        SourceConfig {
            name: "synthetic".into(),
            paths,
            format: Format::Bvh,
            rig: Some(wbwam_motion::synthetic::SYNTH_RIG.into()),
            mapping: None,
            robot: None,
            layout: None,
            adapter: None,
            fps: None,
            text: if texts.is_some() { TextSource::Tsv } else { TextSource::None },
            text_path: texts,
            capture: Some(CaptureRule::File),
            weight: 1.0,
        }
    }

    /// The capture rule in force: the configured one, else [`CaptureRule::Stem`] for humanoid
    /// sources (a robot clip named after its take shares the take's split side) and
    /// [`CaptureRule::File`] for the others.
    pub fn capture_rule(&self) -> CaptureRule {
        self.capture.unwrap_or(match self.format {
            Format::Humanoid => CaptureRule::Stem,
            Format::Bvh | Format::Smpl => CaptureRule::File,
        })
    }

    /// The humanoid fields: present and consistent for `format = "humanoid"`, absent otherwise.
    fn check_humanoid(&self) -> Result<(), String> {
        let fields = [("robot", self.robot.is_some()), ("layout", self.layout.is_some()), ("adapter", self.adapter.is_some())];
        let named = |set: bool| fields.iter().filter(|f| f.1 == set).map(|f| f.0).collect::<Vec<_>>().join(", ");
        if self.format != Format::Humanoid {
            if fields.iter().any(|f| f.1) {
                return Err(format!("{} only apply to format = \"humanoid\"", named(true)));
            }
            return Ok(());
        }
        if self.rig.is_some() || self.mapping.is_some() {
            return Err("rig and mapping do not apply to format = \"humanoid\"".into());
        }
        if fields.iter().any(|f| !f.1) {
            return Err(format!("format = \"humanoid\" needs {}", named(false)));
        }
        if self.layout == Some(JointLayout::UnitreeCsv) && self.fps.is_none() {
            return Err("layout = \"unitree-csv\" needs fps (the CSV does not store its frame rate)".into());
        }
        Ok(())
    }
}

/// A corpus build configuration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CorpusConfig {
    /// Folder that relative paths start from (default: the config file's folder).
    pub root: Option<PathBuf>,
    /// Quality filters.
    #[serde(default)]
    pub filters: Filters,
    /// Sources.
    #[serde(rename = "source")]
    pub sources: Vec<SourceConfig>,
}

impl CorpusConfig {
    /// Parse TOML; relative paths resolve against `base` (or the config's `root`, itself relative to `base`).
    pub fn from_toml(text: &str, origin: &Path, base: &Path) -> Result<CorpusConfig, ConfigError> {
        let c: CorpusConfig =
            toml::from_str(text).map_err(|e| ConfigError::Parse { path: origin.to_owned(), message: e.to_string() })?;
        c.resolve(origin, base)
    }

    /// The config of a folder written by `wbwam_motion::synthetic::write_dataset`: its BVH files
    /// (`.bvh`, `.bvh.gz`) and `texts.tsv`, default filters.
    pub fn synthetic_folder(dir: &Path) -> CorpusConfig {
        let source = SourceConfig::synthetic(vec![dir.join("*.bvh*").to_string_lossy().into_owned()], Some(dir.join("texts.tsv")));
        CorpusConfig { root: Some(dir.to_path_buf()), filters: Filters::default(), sources: vec![source] }
    }

    /// Reads a config file with its data `root` replaced (a benchmark pointing a shared config at
    /// another copy of the data); relative `root` resolves against the current folder.
    pub fn from_file_with_root(path: &Path, root: &Path) -> Result<CorpusConfig, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io { path: path.to_owned(), source })?;
        let mut c: CorpusConfig =
            toml::from_str(&text).map_err(|e| ConfigError::Parse { path: path.to_owned(), message: e.to_string() })?;
        c.root = Some(root.to_owned());
        c.resolve(path, path.parent().unwrap_or(Path::new(".")))
    }

    /// Checks every source and resolves its paths against `root` (itself relative to `base`).
    fn resolve(mut self, origin: &Path, base: &Path) -> Result<CorpusConfig, ConfigError> {
        let c = &mut self;
        if let Some((key, value)) = c.filters.first_invalid() {
            return Err(ConfigError::Filter { path: origin.to_owned(), key, value });
        }
        let root = match &c.root {
            Some(r) => base.join(r),
            None => base.to_owned(),
        };
        for s in &mut c.sources {
            let invalid = |message: String| ConfigError::Invalid { path: origin.to_owned(), source_name: s.name.clone(), message };
            if !(s.weight >= 0.0 && s.weight.is_finite()) {
                return Err(invalid(format!("weight must be >= 0, not {}", s.weight)));
            }
            if s.paths.is_empty() {
                return Err(invalid("no paths".into()));
            }
            if s.rig.is_some() && s.mapping.is_some() {
                return Err(invalid("give rig or mapping, not both".into()));
            }
            if matches!(s.text, TextSource::Cmu | TextSource::Tsv | TextSource::Humanml3d) && s.text_path.is_none() {
                return Err(invalid(format!("text = {:?} needs text_path", s.text)));
            }
            if let Some(f) = s.fps {
                if !wbwam_motion::motion::fps_is_plausible(f) {
                    return Err(invalid(format!("fps must be within 0.1..10000, not {f}")));
                }
            }
            s.check_humanoid().map_err(invalid)?;
            s.paths = s.paths.iter().map(|p| root.join(p).to_string_lossy().into_owned()).collect();
            s.mapping = s.mapping.as_ref().map(|m| root.join(m));
            s.text_path = s.text_path.as_ref().map(|m| root.join(m));
            // A checkpoint belongs to the project, not to the data under `root`.
            s.adapter = s.adapter.as_ref().map(|a| base.join(a));
            s.capture = Some(s.capture_rule());
        }
        c.root = Some(root);
        Ok(self)
    }

    /// Read a config file.
    pub fn from_file(path: &Path) -> Result<CorpusConfig, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io { path: path.to_owned(), source })?;
        CorpusConfig::from_toml(&text, path, path.parent().unwrap_or(Path::new(".")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SOURCE: &str = "[[source]]\nname = \"cmu\"\nformat = \"bvh\"\npaths = [\"*.bvh\"]\n";

    fn parse(text: &str) -> Result<CorpusConfig, ConfigError> {
        CorpusConfig::from_toml(text, Path::new("c.toml"), Path::new("."))
    }

    /// Issue 20 (found by wbwam-fuzz): `nan`, `-inf`, zero and negative thresholds are errors naming
    /// the key and the value; the defaults and a changed positive one parse.
    #[test]
    fn filter_thresholds_must_be_positive_and_finite() {
        assert_eq!(parse(SOURCE).unwrap().filters, Filters::default());
        let ok = parse(&format!("[filters]\nmax_root_step_m = 0.25\n{SOURCE}")).unwrap();
        assert_eq!(ok.filters.max_root_step_m, 0.25);
        for (key, value) in [("max_root_step_m", "nan"), ("max_abs_axis_angle", "-1e309"), ("max_joint_step_deg", "0.0"), ("max_joint_step_deg", "-3.0")] {
            let err = parse(&format!("[filters]\n{key} = {value}\n{SOURCE}")).unwrap_err();
            assert!(matches!(err, ConfigError::Filter { key: k, .. } if k == key), "{key} = {value}: {err}");
            assert!(err.to_string().starts_with("c.toml: [filters] ") && err.to_string().contains(key), "{err}");
        }
    }
}
