//! XML helpers shared by the MJCF and URDF loaders: parsing with line-accurate errors, element
//! children, number and boolean attributes, and the warnings about unknown elements.

use std::path::Path;

use roxmltree::{Document, Node};

use crate::model::ModelError;

/// Unknown element names met, each with its first line and count, in order of first appearance.
#[derive(Default)]
pub(crate) struct Unknown {
    seen: Vec<(String, u32, usize)>,
}

impl Unknown {
    /// Records an element this loader does not know.
    pub(crate) fn note(&mut self, xml: &Xml, node: Node) {
        let tag = node.tag_name().name();
        match self.seen.iter_mut().find(|(t, _, _)| t == tag) {
            Some(entry) => entry.2 += 1,
            None => self.seen.push((tag.to_string(), xml.line(node), 1)),
        }
    }

    /// One warning line per unknown element name.
    pub(crate) fn lines(&self) -> Vec<String> {
        self.seen
            .iter()
            .map(|(tag, line, n)| format!("line {line}: unknown element <{tag}> ignored ({n} in the file)"))
            .collect()
    }
}

/// The file name without extension, as a model name of last resort.
pub(crate) fn file_stem(path: &Path) -> String {
    path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default()
}

/// The element children of `node`.
pub(crate) fn elements<'a, 'i>(node: Node<'a, 'i>) -> impl Iterator<Item = Node<'a, 'i>> {
    node.children().filter(|c| c.is_element())
}

/// Deepest element nesting accepted. The MJCF loader walks bodies recursively (a robot's tree is
/// 10 to 20 deep): 5,000 nested bodies overflowed the main thread's 8 MiB stack (found by wbwam-fuzz).
pub(crate) const MAX_DEPTH: usize = 256;

/// Parses XML text (DTDs allowed: some URDF exporters write one); malformed text is
/// [`ModelError::Xml`] with the line roxmltree reports, except that a file ending early (which
/// roxmltree places at 1:1) is reported at its last line. Elements nested deeper than
/// [`MAX_DEPTH`] are an error at the line of the first one too deep.
pub(crate) fn parse_xml<'i>(text: &'i str, path: &Path) -> Result<Document<'i>, ModelError> {
    let options = roxmltree::ParsingOptions { allow_dtd: true, ..Default::default() };
    let doc = Document::parse_with_options(text, options).map_err(|e| {
        let (line, message) = match e {
            roxmltree::Error::UnclosedRootNode | roxmltree::Error::UnexpectedEndOfStream => {
                let last = u32::try_from(text.lines().count()).unwrap_or(u32::MAX).max(1);
                (last, format!("{e}: the file ends early (truncated?)"))
            }
            _ => (e.pos().row, e.to_string()),
        };
        ModelError::Xml { path: path.to_path_buf(), line, message }
    })?;
    // Node ids follow document order, a parent's before its children's: one pass gives every depth.
    let mut depth = vec![0usize; doc.descendants().count()];
    for n in doc.root().descendants().skip(1) {
        let id = n.id().get() as usize;
        depth[id] = n.parent().map_or(0, |p| depth[p.id().get() as usize]) + usize::from(n.is_element());
        if depth[id] > MAX_DEPTH {
            let line = doc.text_pos_at(n.range().start).row;
            return Err(ModelError::Xml { path: path.to_path_buf(), line, message: format!("elements nested deeper than {MAX_DEPTH} levels") });
        }
    }
    Ok(doc)
}

/// A parsed document and the path its errors name.
pub(crate) struct Xml<'a, 'i> {
    /// The parsed document (for line numbers).
    pub(crate) doc: &'a Document<'i>,
    /// The path every error names.
    pub(crate) path: &'a Path,
}

impl Xml<'_, '_> {
    /// The 1-based line where `node` starts.
    pub(crate) fn line(&self, node: Node) -> u32 {
        self.doc.text_pos_at(node.range().start).row
    }

    /// An error at `node`'s line.
    pub(crate) fn invalid(&self, node: Node, message: impl Into<String>) -> ModelError {
        ModelError::Invalid { path: self.path.to_path_buf(), line: self.line(node), message: message.into() }
    }

    /// An error about attribute `attr` of `node`, at the attribute's line, naming element and attribute.
    pub(crate) fn invalid_attr(&self, node: Node, attr: &str, message: impl std::fmt::Display) -> ModelError {
        let line = match node.attribute_node(attr) {
            Some(a) => self.doc.text_pos_at(a.range().start).row,
            None => self.line(node),
        };
        ModelError::Invalid {
            path: self.path.to_path_buf(),
            line,
            message: format!("<{}> attribute `{attr}`: {message}", node.tag_name().name()),
        }
    }

    /// Exactly `N` finite numbers from attribute `attr` of `node` (which must have it), separated by
    /// whitespace.
    pub(crate) fn numbers<const N: usize>(&self, node: Node, attr: &str) -> Result<[f64; N], ModelError> {
        let text = node.attribute(attr).unwrap_or_default();
        let mut out = [0.0; N];
        let mut n = 0;
        for word in text.split_ascii_whitespace() {
            let v: f64 = word.parse().ok().filter(|v: &f64| v.is_finite()).ok_or_else(|| {
                self.invalid_attr(node, attr, format!("`{word}` in \"{text}\" is not a finite number"))
            })?;
            if n < N {
                out[n] = v;
            }
            n += 1;
        }
        if n != N {
            return Err(self.invalid_attr(node, attr, format!("expected {N} numbers, found {n} in \"{text}\"")));
        }
        Ok(out)
    }

    /// A `true`/`false` attribute value.
    pub(crate) fn boolean(&self, node: Node, attr: &str, v: &str) -> Result<bool, ModelError> {
        match v {
            "true" => Ok(true),
            "false" => Ok(false),
            _ => Err(self.invalid_attr(node, attr, format!("`{v}` is neither `true` nor `false`"))),
        }
    }
}
