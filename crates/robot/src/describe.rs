//! The text report of a robot model (`wbwam robot show`): header, joint table, body tree, loader
//! warnings.

use std::fmt::Write as _;
use std::path::Path;

use crate::builtin::{model_by_name, MODEL_NAMES};
use crate::model::{BodyKind, ModelError, RobotModel};

/// Loads a built-in model by name (see [`MODEL_NAMES`]) or a model file (MJCF or URDF); returns it
/// with a line saying where it came from.
pub fn load_named(arg: &Path) -> Result<(RobotModel, String), ModelError> {
    if let Some((name, what)) = MODEL_NAMES.iter().find(|(n, _)| arg.as_os_str() == *n) {
        let model = model_by_name(name).expect("MODEL_NAMES are built in")?;
        return Ok((model, format!("built-in `{name}`: {what}")));
    }
    let model = RobotModel::load(arg)?;
    let ext = arg.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
    let format = if ext == "urdf" { "URDF" } else { "MJCF" };
    Ok((model, format!("{format}, {}", arg.display())))
}

/// The report: header, joint table, body tree, warnings.
pub fn describe(model: &RobotModel, source: &str) -> String {
    let mut s = String::new();
    let sites = model.bodies.iter().filter(|b| b.kind == BodyKind::Site).count();
    let _ = writeln!(s, "model          {} ({source})", model.name);
    let _ = writeln!(s, "dof            {}", model.dof());
    let _ = writeln!(
        s,
        "floating base  {} (root body `{}`)",
        if model.floating_base { "yes" } else { "no" },
        model.bodies[0].name
    );
    let _ = writeln!(s, "bodies         {} links, {sites} sites", model.bodies.len() - sites);

    let name_w = model.joints.iter().map(|j| j.name.len()).max().unwrap_or(4).max(5);
    let _ = writeln!(s, "\njoints (angles in rad)");
    let _ = writeln!(s, "  {:>3}  {:<name_w$}  {:<22}  {:<20}  body", "#", "joint", "axis", "range");
    for (i, j) in model.joints.iter().enumerate() {
        let axis = j.axis.iter().map(|&v| num(v)).collect::<Vec<_>>().join(" ");
        let range = match j.range {
            Some([lo, hi]) => format!("{lo:.4} .. {hi:.4}"),
            None => "unlimited".into(),
        };
        let _ = writeln!(s, "  {i:>3}  {:<name_w$}  {axis:<22}  {range:<20}  {}", j.name, model.bodies[j.body].name);
    }

    let _ = writeln!(s, "\nbody tree");
    let mut depth = vec![0usize; model.bodies.len()];
    for (i, b) in model.bodies.iter().enumerate() {
        depth[i] = b.parent.map_or(0, |p| depth[p] + 1);
        let mark = match (b.kind, b.joint, b.parent) {
            (BodyKind::Site, _, _) => "  [site]".to_string(),
            (_, Some(j), _) => format!("  <- {} (#{j})", model.joints[j].name),
            (_, None, None) if model.floating_base => "  [floating base]".to_string(),
            (_, None, _) => "  [fixed]".to_string(),
        };
        let _ = writeln!(s, "  {}{}{mark}", "  ".repeat(depth[i]), b.name);
    }

    if !model.warnings.is_empty() {
        let _ = writeln!(s, "\nloader warnings");
        for w in &model.warnings {
            let _ = writeln!(s, "  {w}");
        }
    }
    s
}

/// A number for the axis column: integers plainly (no `-0`), others to 4 decimals.
fn num(v: f64) -> String {
    if v == 0.0 {
        "0".into()
    } else if v == v.round() {
        format!("{v:.0}")
    } else {
        format!("{v:.4}")
    }
}
