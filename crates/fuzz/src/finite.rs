//! Checks of what a reader returned when it accepted an input: every number finite. A failed check
//! names the output and the first bad index, which becomes the finding's signature.

/// Floats of any width, for the checks.
pub trait Float: Copy {
    /// Whether the value is neither NaN nor infinite.
    fn finite(self) -> bool;
    /// The value as f64, for the message.
    fn wide(self) -> f64;
}

impl Float for f32 {
    fn finite(self) -> bool {
        self.is_finite()
    }
    fn wide(self) -> f64 {
        f64::from(self)
    }
}

impl Float for f64 {
    fn finite(self) -> bool {
        self.is_finite()
    }
    fn wide(self) -> f64 {
        self
    }
}

/// Every value of `values` finite, else an error naming `what` and the first bad index.
pub fn all<T: Float>(what: &str, values: &[T]) -> Result<(), String> {
    match values.iter().position(|v| !v.finite()) {
        None => Ok(()),
        Some(i) => Err(format!("non-finite {what}[{i}] = {}", values[i].wide())),
    }
}

/// One value finite.
pub fn one<T: Float>(what: &str, value: T) -> Result<(), String> {
    if value.finite() {
        Ok(())
    } else {
        Err(format!("non-finite {what} = {}", value.wide()))
    }
}

/// One value finite and above zero (a frame rate, a time step).
pub fn positive(what: &str, value: f64) -> Result<(), String> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(format!("non-finite or non-positive {what} = {value}"))
    }
}

/// Every float of a TOML value tree finite (a parsed config serialized back), naming the key path.
pub fn toml_tree(path: &str, value: &toml::Value) -> Result<(), String> {
    match value {
        toml::Value::Float(f) if !f.is_finite() => Err(format!("non-finite {path} = {f}")),
        toml::Value::Array(items) => {
            items.iter().enumerate().try_for_each(|(i, v)| toml_tree(&format!("{path}[{i}]"), v))
        }
        toml::Value::Table(table) => table.iter().try_for_each(|(k, v)| toml_tree(&format!("{path}.{k}"), v)),
        _ => Ok(()),
    }
}

/// Every float of a serializable config finite: it is serialized to a TOML tree (which keeps NaN
/// and infinities, unlike JSON) and walked. A value TOML cannot hold is reported as such.
pub fn config<T: serde::Serialize>(what: &str, config: &T) -> Result<(), String> {
    match toml::Value::try_from(config) {
        Ok(tree) => toml_tree(what, &tree),
        Err(e) => Err(format!("{what} does not serialize back to TOML: {e}")),
    }
}
