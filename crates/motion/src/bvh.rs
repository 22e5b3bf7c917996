//! BVH reader: hierarchy and motion of any rig.
//!
//! Accepts any channel order per joint, position channels on any joint (they replace the OFFSET for
//! that frame), any units, LF / CRLF / mixed line endings, tabs, `End Site`, `Frame Time: .0083333`,
//! and gzipped files (`.gz`, detected by the magic bytes). Errors name the file and the line.
//!
//! Nothing the file says about itself is trusted: the `Frames:` count only bounds what is read
//! (memory is reserved for what the text can hold, never for what the header claims), and every
//! number is checked where it enters: a frame time outside [`FRAME_TIME_RANGE_S`], a non-finite
//! channel value, a rotation beyond [`MAX_ROTATION_DEG`] or a position (channel or OFFSET) beyond
//! [`MAX_POSITION`] is an error naming the line, the channel and the value. A joint has at most one
//! CHANNELS line (a second would shift every later channel of every frame).

use std::path::{Path, PathBuf};

pub use crate::motion::FRAME_TIME_RANGE_S;
use crate::rotation::{add, Axis, EulerOrder, Quat, Vec3};
/// Largest rotation channel value accepted, degrees (a few thousand turns: unwrapped Euler angles
/// of long clips stay far below it).
pub const MAX_ROTATION_DEG: f64 = 1e4;
/// Largest position channel value accepted, in the file's units (10 km in metres, 10 m in
/// micrometres).
pub const MAX_POSITION: f64 = 1e6;

/// What went wrong reading a BVH file.
#[derive(Debug, thiserror::Error)]
pub enum BvhError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    /// The file ends in `.gz` or starts with the gzip magic but does not inflate (corrupt, or
    /// past the cap of [`crate::gzip`]).
    #[error("{path}: cannot inflate: {source}")]
    Gzip { path: PathBuf, source: std::io::Error },
    /// A syntax or consistency problem at a line (1-based).
    #[error("{path}:{line}: {message}")]
    Syntax { path: PathBuf, line: usize, message: String },
}

/// One channel of a joint.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Channel {
    /// Translation along an axis (source units).
    Position(Axis),
    /// Rotation about an axis (degrees in the file).
    Rotation(Axis),
}

/// A joint of the hierarchy.
#[derive(Clone, Debug, PartialEq)]
pub struct BvhJoint {
    /// Joint name as written.
    pub name: String,
    /// Parent joint index (`None` for the root).
    pub parent: Option<usize>,
    /// Rest offset from the parent, in the parent's frame, source units.
    pub offset: Vec3,
    /// Channels in file order.
    pub channels: Vec<Channel>,
    /// Index of this joint's first channel within a motion line.
    pub channel_start: usize,
    /// Offset of the `End Site`, if the joint has one.
    pub end_site: Option<Vec3>,
    /// Rotation order of the joint's rotation channels (`None` if it has none).
    pub rotation_order: Option<EulerOrder>,
    /// Indices of the position channels for X, Y, Z within the joint's channels, if present.
    pub position_channels: [Option<usize>; 3],
}

impl BvhJoint {
    /// The joint's three rotation channels in file order, as (index within a motion line, axis);
    /// `None` unless it has exactly three (the parser allows only zero or three). Resolve this once
    /// per file and pass it to [`apply_euler`] per frame.
    pub fn rotation_channels(&self) -> Option<[(usize, Axis); 3]> {
        self.rotation_order?;
        let mut out = [(0, Axis::X); 3];
        let mut k = 0;
        for (c, ch) in self.channels.iter().enumerate() {
            if let Channel::Rotation(axis) = ch {
                *out.get_mut(k)? = (self.channel_start + c, *axis);
                k += 1;
            }
        }
        (k == 3).then_some(out)
    }
}

/// `q * R`, where `R` is the rotation of three Euler channels of a motion line (degrees), composed
/// in file order. Applying the channels to `q` one axis at a time costs half of building `R` and
/// multiplying.
#[inline]
pub fn apply_euler(q: Quat, frame: &[f32], channels: &[(usize, Axis); 3]) -> Quat {
    // Half-angle sines and cosines in f32: the values are f32 degrees already, and this is the hot
    // loop of canonicalization (three per joint and frame). All three come first so that no partial
    // product has to survive a libm call.
    let sc = channels.map(|(c, _)| (0.5 * frame[c].to_radians()).sin_cos());
    let mut q = q;
    for (&(_, axis), (s, c)) in channels.iter().zip(sc) {
        q = q.mul_axis(axis, s as f64, c as f64);
    }
    q
}

/// A parsed BVH file.
#[derive(Clone, Debug, PartialEq)]
pub struct Bvh {
    /// Joints in file order (parents before children).
    pub joints: Vec<BvhJoint>,
    /// Seconds per frame.
    pub frame_time: f64,
    /// Channel values, `frames x channels`, row-major, as written (degrees, source units).
    pub values: Vec<f32>,
    /// Number of channels per frame.
    pub channels: usize,
}

impl Bvh {
    /// Read a `.bvh` or `.bvh.gz` file.
    pub fn read(path: &Path) -> Result<Bvh, BvhError> {
        let text = read_text(path)?;
        Bvh::parse(&text, path)
    }

    /// Number of frames.
    pub fn frames(&self) -> usize {
        self.values.len().checked_div(self.channels).unwrap_or(0)
    }

    /// Frames per second.
    pub fn fps(&self) -> f64 {
        1.0 / self.frame_time
    }

    /// Index of a joint by exact name.
    pub fn joint(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }

    /// The channel values of frame `t`.
    pub fn frame(&self, t: usize) -> &[f32] {
        &self.values[t * self.channels..(t + 1) * self.channels]
    }

    /// Local rotation of joint `j` in frame `t` (identity if the joint has no rotation channels).
    pub fn local_rotation(&self, j: usize, frame: &[f32]) -> Quat {
        self.joints[j].rotation_channels().map_or(Quat::IDENTITY, |r| apply_euler(Quat::IDENTITY, frame, &r))
    }

    /// Local translation of joint `j` in frame `t`: its position channels where present, else OFFSET.
    pub fn local_translation(&self, j: usize, frame: &[f32]) -> Vec3 {
        let joint = &self.joints[j];
        let mut p = joint.offset;
        for (axis, ch) in joint.position_channels.iter().enumerate() {
            if let Some(c) = ch {
                p[axis] = frame[joint.channel_start + c] as f64;
            }
        }
        p
    }

    /// World positions of all joints with every rotation zero and OFFSETs as translations (the rest
    /// pose the file's hierarchy describes).
    pub fn zero_pose_positions(&self) -> Vec<Vec3> {
        let mut p: Vec<Vec3> = Vec::with_capacity(self.joints.len());
        for j in &self.joints {
            let base = j.parent.map_or([0.0; 3], |q| p[q]);
            p.push(add(base, j.offset));
        }
        p
    }

    /// Global rotations and world positions of all joints in frame `t`.
    pub fn world(&self, t: usize) -> (Vec<Quat>, Vec<Vec3>) {
        let frame = self.frame(t);
        let mut g = Vec::with_capacity(self.joints.len());
        let mut p: Vec<Vec3> = Vec::with_capacity(self.joints.len());
        for (j, joint) in self.joints.iter().enumerate() {
            let local_t = self.local_translation(j, frame);
            let local_r = self.local_rotation(j, frame);
            match joint.parent {
                None => {
                    g.push(local_r);
                    p.push(local_t);
                }
                Some(q) => {
                    p.push(add(p[q], g[q].rotate(local_t)));
                    g.push(g[q] * local_r);
                }
            }
        }
        (g, p)
    }

    /// Parse BVH text; `path` is used in error messages only.
    pub fn parse(text: &str, path: &Path) -> Result<Bvh, BvhError> {
        Parser { path, bytes: text.len(), lines: text.lines().enumerate().peekable() }.parse()
    }
}

/// Read a file, inflating it when it is gzip (by magic bytes or a `.gz` name).
pub fn read_text(path: &Path) -> Result<String, BvhError> {
    let bytes = std::fs::read(path).map_err(|source| BvhError::Io { path: path.to_owned(), source })?;
    let gz_name = path.extension().is_some_and(|e| e.eq_ignore_ascii_case("gz"));
    let gz_magic = bytes.starts_with(&[0x1f, 0x8b]);
    let raw = if gz_name || gz_magic {
        if !gz_magic {
            return Err(BvhError::Gzip {
                path: path.to_owned(),
                source: std::io::Error::new(std::io::ErrorKind::InvalidData, "missing gzip magic bytes 1f 8b"),
            });
        }
        crate::gzip::gunzip_capped(&bytes).map_err(|source| BvhError::Gzip { path: path.to_owned(), source })?
    } else {
        bytes
    };
    String::from_utf8(raw).map_err(|e| BvhError::Syntax {
        path: path.to_owned(),
        line: 0,
        message: format!("not UTF-8 text (byte {})", e.utf8_error().valid_up_to()),
    })
}

struct Parser<'a, I: Iterator<Item = (usize, &'a str)>> {
    path: &'a Path,
    /// Length of the text: every channel value takes at least two bytes (a digit and a separator).
    bytes: usize,
    lines: std::iter::Peekable<I>,
}

impl<'a, I: Iterator<Item = (usize, &'a str)>> Parser<'a, I> {
    fn err(&self, line: usize, message: impl Into<String>) -> BvhError {
        BvhError::Syntax { path: self.path.to_owned(), line: line + 1, message: message.into() }
    }

    /// Next non-empty line as (index, trimmed text); `str::lines` leaves a trailing `\r` on CRLF lines.
    fn next_line(&mut self) -> Option<(usize, &'a str)> {
        for (i, l) in self.lines.by_ref() {
            let t = l.trim();
            if !t.is_empty() {
                return Some((i, t));
            }
        }
        None
    }

    fn expect_line(&mut self, what: &str, last: usize) -> Result<(usize, &'a str), BvhError> {
        self.next_line().ok_or_else(|| self.err(last, format!("unexpected end of file, expected {what}")))
    }

    fn parse(mut self) -> Result<Bvh, BvhError> {
        let (i, first) = self.next_line().ok_or_else(|| self.err(0, "empty file"))?;
        if !first.eq_ignore_ascii_case("HIERARCHY") {
            return Err(self.err(i, format!("expected HIERARCHY, found `{}`", clip(first))));
        }
        let mut joints: Vec<BvhJoint> = Vec::new();
        // Stack of open blocks: Some(joint index) or None for an End Site.
        let mut stack: Vec<Option<usize>> = Vec::new();
        let mut pending: Option<(String, usize)> = None;
        let mut channels = 0usize;
        let mut last = i;
        let motion_line = loop {
            let (i, line) = self.expect_line("MOTION", last)?;
            last = i;
            let mut tok = line.split_whitespace();
            let head = tok.next().unwrap_or("");
            match head.to_ascii_uppercase().as_str() {
                "ROOT" | "JOINT" => {
                    if head.eq_ignore_ascii_case("ROOT") != stack.is_empty() {
                        return Err(self.err(i, "ROOT must be the outermost block and JOINT nested in it"));
                    }
                    let name = tok.collect::<Vec<_>>().join(" ");
                    if name.is_empty() {
                        return Err(self.err(i, "joint without a name"));
                    }
                    pending = Some((name, i));
                }
                "END" => pending = Some((String::new(), i)),
                "{" => {
                    let (name, at) = pending.take().ok_or_else(|| self.err(i, "`{` without ROOT, JOINT or End Site"))?;
                    if name.is_empty() {
                        stack.push(None);
                    } else {
                        let parent = match stack.last() {
                            Some(Some(p)) => Some(*p),
                            Some(None) => return Err(self.err(at, "joint inside an End Site")),
                            None => None,
                        };
                        if parent.is_none() && !joints.is_empty() {
                            return Err(self.err(at, "a second ROOT is not supported"));
                        }
                        joints.push(BvhJoint {
                            name,
                            parent,
                            offset: [0.0; 3],
                            channels: Vec::new(),
                            channel_start: channels,
                            end_site: None,
                            rotation_order: None,
                            position_channels: [None; 3],
                        });
                        stack.push(Some(joints.len() - 1));
                    }
                }
                "}" => {
                    stack.pop().ok_or_else(|| self.err(i, "unbalanced `}`"))?;
                }
                "OFFSET" => {
                    let mut v = [0.0; 3];
                    for (k, slot) in v.iter_mut().enumerate() {
                        let t = tok.next().ok_or_else(|| self.err(i, format!("OFFSET needs 3 numbers, found {k}")))?;
                        *slot = parse_f64(t).ok_or_else(|| self.err(i, format!("bad number `{}` in OFFSET", clip(t))))?;
                        // Written as "not within" so that NaN is caught too.
                        #[allow(clippy::neg_cmp_op_on_partial_ord)]
                        if !(slot.abs() <= MAX_POSITION) {
                            return Err(self.err(i, format!("OFFSET value {} is not a finite number within +-{MAX_POSITION} units", clip(t))));
                        }
                    }
                    match stack.last() {
                        Some(Some(j)) => joints[*j].offset = v,
                        Some(None) => {
                            let owner = stack.iter().rev().find_map(|s| *s).ok_or_else(|| self.err(i, "End Site outside a joint"))?;
                            joints[owner].end_site = Some(v);
                        }
                        None => return Err(self.err(i, "OFFSET outside a joint")),
                    }
                }
                "CHANNELS" => {
                    let Some(Some(j)) = stack.last().copied() else {
                        return Err(self.err(i, "CHANNELS outside a joint"));
                    };
                    if !joints[j].channels.is_empty() {
                        return Err(self.err(i, format!("a second CHANNELS line for joint `{}`", clip(&joints[j].name))));
                    }
                    let n_text = tok.next().ok_or_else(|| self.err(i, "CHANNELS without a count"))?;
                    let n: usize = n_text.parse().map_err(|_| self.err(i, format!("bad channel count `{}`", clip(n_text))))?;
                    let names: Vec<&str> = tok.collect();
                    if names.len() != n {
                        return Err(self.err(i, format!("CHANNELS says {n} but lists {}", names.len())));
                    }
                    let mut chans = Vec::with_capacity(n);
                    for name in names {
                        chans.push(parse_channel(name).ok_or_else(|| self.err(i, format!("unknown channel `{}`", clip(name))))?);
                    }
                    let rot_axes: Vec<Axis> =
                        chans.iter().filter_map(|c| if let Channel::Rotation(a) = c { Some(*a) } else { None }).collect();
                    let joint = &mut joints[j];
                    joint.rotation_order = match rot_axes.len() {
                        0 => None,
                        3 => Some(EulerOrder::new([rot_axes[0], rot_axes[1], rot_axes[2]]).ok_or_else(|| {
                            self.err(i, format!("rotation channels {rot_axes:?} repeat an axis consecutively"))
                        })?),
                        k => return Err(self.err(i, format!("a joint needs 0 or 3 rotation channels, found {k}"))),
                    };
                    for (c, ch) in chans.iter().enumerate() {
                        if let Channel::Position(a) = ch {
                            joint.position_channels[a.index()] = Some(c);
                        }
                    }
                    joint.channel_start = channels;
                    channels += n;
                    joint.channels = chans;
                }
                "MOTION" => break i,
                _ => return Err(self.err(i, format!("unexpected `{}` in HIERARCHY", clip(line)))),
            }
        };
        if !stack.is_empty() {
            return Err(self.err(motion_line, "MOTION before the hierarchy's blocks are closed"));
        }
        if joints.is_empty() {
            return Err(self.err(motion_line, "no joints in HIERARCHY"));
        }
        let (i, frames_line) = self.expect_line("Frames:", motion_line)?;
        let frames = header_value(frames_line, "frames:")
            .and_then(|v| v.parse::<usize>().ok())
            .ok_or_else(|| self.err(i, format!("expected `Frames: N`, found `{}`", clip(frames_line))))?;
        let (i, time_line) = self.expect_line("Frame Time:", i)?;
        let time_text = header_value(time_line, "frame time:").unwrap_or("");
        let frame_time = parse_f64(time_text)
            .ok_or_else(|| self.err(i, format!("expected `Frame Time: seconds`, found `{}`", clip(time_line))))?;
        let (lo, hi) = FRAME_TIME_RANGE_S;
        if !(lo..=hi).contains(&frame_time) {
            return Err(self.err(i, format!("Frame Time {} s is outside {lo}..{hi} s (10 kHz to 0.1 Hz)", clip(time_text))));
        }
        // The header's count bounds the loop, not the allocation: reserve what the text can hold.
        let mut values = Vec::with_capacity(frames.saturating_mul(channels).min(self.bytes / 2));
        let kinds: Vec<(&str, Channel)> = joints.iter().flat_map(|j| j.channels.iter().map(move |c| (j.name.as_str(), *c))).collect();
        // One compare per value (NaN fails it too); the message is built only for a bad one.
        let limits: Vec<f64> = kinds.iter().map(|(_, c)| if matches!(c, Channel::Rotation(_)) { MAX_ROTATION_DEG } else { MAX_POSITION }).collect();
        let mut last = i;
        for f in 0..frames {
            let Some((i, line)) = self.next_line() else {
                return Err(self.err(last, format!("truncated: Frames says {frames}, file ends after {f} motion lines")));
            };
            last = i;
            let before = values.len();
            for t in line.split_ascii_whitespace() {
                let v = parse_f64(t).ok_or_else(|| self.err(i, format!("bad number `{}`", clip(t))))?;
                let k = values.len() - before;
                // Written as "not within" so that NaN, which fails every comparison, is caught too.
                #[allow(clippy::neg_cmp_op_on_partial_ord)]
                if k < channels && !(v.abs() <= limits[k]) {
                    let (joint, channel) = kinds[k];
                    let unit = if matches!(channel, Channel::Rotation(_)) { "deg" } else { "units" };
                    let why = if v.is_finite() { format!("is beyond +-{} {unit}", limits[k]) } else { "is not a finite number".into() };
                    return Err(self.err(i, format!("frame {f}, {joint} {channel:?}: value {} {why}", clip(t))));
                }
                values.push(v as f32);
            }
            let got = values.len() - before;
            if got != channels {
                return Err(self.err(i, format!("frame {f} has {got} values, the hierarchy has {channels} channels")));
            }
        }
        if let Some((i, _)) = self.next_line() {
            return Err(self.err(i, format!("more motion lines than Frames: {frames}")));
        }
        Ok(Bvh { joints, frame_time, values, channels })
    }
}

fn header_value<'t>(line: &'t str, key: &str) -> Option<&'t str> {
    let lower = line.get(..key.len())?;
    lower.eq_ignore_ascii_case(key).then(|| line[key.len()..].trim())
}

fn parse_channel(name: &str) -> Option<Channel> {
    let lower = name.to_ascii_lowercase();
    let axis = Axis::parse(lower.chars().next()?)?;
    match &lower[1..] {
        "position" => Some(Channel::Position(axis)),
        "rotation" => Some(Channel::Rotation(axis)),
        _ => None,
    }
}

/// Rust's float parser accepts `.0083333` and `-.5`; `nan` and `inf` parse too, and the range
/// checks then name them.
fn parse_f64(t: &str) -> Option<f64> {
    t.parse().ok()
}

fn clip(s: &str) -> String {
    s.chars().take(40).collect()
}

/// Write a BVH (hierarchy as given, values as given). Used for fixtures and by the synthetic source.
pub fn write(bvh: &Bvh) -> String {
    use std::fmt::Write as _;
    let mut s = String::from("HIERARCHY\n");
    let children = |p: Option<usize>| bvh.joints.iter().enumerate().filter(move |(_, j)| j.parent == p).map(|(i, _)| i);
    fn rec(bvh: &Bvh, j: usize, depth: usize, s: &mut String, kids: &dyn Fn(Option<usize>) -> Vec<usize>) {
        let ind = "  ".repeat(depth);
        let joint = &bvh.joints[j];
        let kw = if joint.parent.is_none() { "ROOT" } else { "JOINT" };
        let _ = writeln!(s, "{ind}{kw} {}\n{ind}{{", joint.name);
        let o = joint.offset;
        let _ = writeln!(s, "{ind}  OFFSET {} {} {}", o[0], o[1], o[2]);
        let names: Vec<String> = joint
            .channels
            .iter()
            .map(|c| match c {
                Channel::Position(a) => format!("{a:?}position"),
                Channel::Rotation(a) => format!("{a:?}rotation"),
            })
            .collect();
        let _ = writeln!(s, "{ind}  CHANNELS {} {}", names.len(), names.join(" "));
        for k in kids(Some(j)) {
            rec(bvh, k, depth + 1, s, kids);
        }
        if let Some(e) = joint.end_site {
            let _ = writeln!(s, "{ind}  End Site\n{ind}  {{\n{ind}    OFFSET {} {} {}\n{ind}  }}", e[0], e[1], e[2]);
        }
        let _ = writeln!(s, "{ind}}}");
    }
    let kids = |p: Option<usize>| children(p).collect::<Vec<_>>();
    for r in kids(None) {
        rec(bvh, r, 0, &mut s, &kids);
    }
    let _ = writeln!(s, "MOTION\nFrames: {}\nFrame Time: {}", bvh.frames(), bvh.frame_time);
    for t in 0..bvh.frames() {
        let line: Vec<String> = bvh.frame(t).iter().map(|v| v.to_string()).collect();
        let _ = writeln!(s, "{}", line.join(" "));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) const SMALL: &str = "HIERARCHY\nROOT Hips\n{\n\tOFFSET 0 0 0\n\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n\tJOINT Leg\n\t{\n\t\tOFFSET 0 -10 0\n\t\tCHANNELS 3 Zrotation Xrotation Yrotation\n\t\tEnd Site\n\t\t{\n\t\t\tOFFSET 0 -10 0\n\t\t}\n\t}\n}\nMOTION\nFrames: 2\nFrame Time: .0083333\n1 2 3 0 0 0 90 0 0\n1 2 3 0 0 0 0 90 0\n";

    fn p() -> &'static Path {
        Path::new("test.bvh")
    }

    /// `SMALL` with one header line or value replaced.
    fn altered(from: &str, to: &str) -> String {
        assert!(SMALL.contains(from), "{from}");
        SMALL.replacen(from, to, 1)
    }

    #[test]
    fn a_frame_count_the_text_cannot_hold_is_an_error_not_an_allocation() {
        // Before: `Vec::with_capacity(frames * channels)` from the header aborted the process.
        let text = altered("Frames: 2", "Frames: 999999999");
        let err = Bvh::parse(&text, p()).unwrap_err().to_string();
        assert!(err.contains("test.bvh:") && err.contains("truncated: Frames says 999999999, file ends after 2 motion lines"), "{err}");
        let text = altered("Frames: 2", &format!("Frames: {}", usize::MAX));
        assert!(Bvh::parse(&text, p()).is_err(), "frames x channels overflowing usize");
    }

    #[test]
    fn non_finite_and_absurd_channel_values_are_errors_naming_line_channel_and_value() {
        // Before: `nan` was accepted, and 1e308 became infinity as f32.
        for (value, channel) in [("nan", "Hips Rotation(Z)"), ("1e308", "Hips Rotation(Z)"), ("-1e308", "Hips Rotation(Z)"), ("inf", "Hips Rotation(Z)")] {
            let text = altered("1 2 3 0 0 0 90 0 0", &format!("1 2 3 {value} 0 0 90 0 0"));
            let err = Bvh::parse(&text, p()).unwrap_err().to_string();
            assert!(err.contains("test.bvh:19:") && err.contains(channel) && err.contains(value), "{value}: {err}");
        }
        let err = Bvh::parse(&altered("1 2 3 0 0 0 0 90 0", "1 2 3 0 0 0 0 90 20000"), p()).unwrap_err().to_string();
        assert!(err.contains("test.bvh:20:") && err.contains("frame 1, Leg Rotation(Y): value 20000 is beyond +-10000 deg"), "{err}");
        let err = Bvh::parse(&altered("1 2 3 0 0 0 90 0 0", "1 2 -2e6 0 0 0 90 0 0"), p()).unwrap_err().to_string();
        assert!(err.contains("Hips Position(Z): value -2e6 is beyond +-1000000 units"), "{err}");
        // Large but plausible values still read.
        assert!(Bvh::parse(&altered("1 2 3 0 0 0 90 0 0", "1 2 3 0 0 0 9999 0 0"), p()).is_ok());
    }

    /// Found by `wbwam-fuzz bvh` (crates/fuzz): a joint with two CHANNELS lines counted both in the
    /// channel total but kept only the second list, so reading a frame indexed past the channel
    /// kinds and panicked; and an End Site OFFSET of 1e400 went through as infinity.
    #[test]
    fn a_second_channels_line_and_an_infinite_offset_are_errors() {
        let chans = "\t\tCHANNELS 3 Zrotation Xrotation Yrotation\n";
        let text = SMALL
            .replacen(chans, &format!("{chans}{chans}"), 1)
            .replace("1 2 3 0 0 0 90 0 0\n", "1 2 3 0 0 0 90 0 0 0 0 0\n")
            .replace("1 2 3 0 0 0 0 90 0\n", "1 2 3 0 0 0 0 90 0 0 0 0\n");
        let err = Bvh::parse(&text, p()).unwrap_err().to_string();
        assert!(err.contains("test.bvh:10:") && err.contains("a second CHANNELS line for joint `Leg`"), "{err}");
        let err = Bvh::parse(&altered("\t\t\tOFFSET 0 -10 0", "\t\t\tOFFSET 0 -1e400 0"), p()).unwrap_err().to_string();
        assert!(err.contains("test.bvh:12:") && err.contains("OFFSET value -1e400"), "{err}");
        let err = Bvh::parse(&altered("\t\tOFFSET 0 -10 0\n\t\tCHANNELS", "\t\tOFFSET 0 nan 0\n\t\tCHANNELS"), p()).unwrap_err().to_string();
        assert!(err.contains("test.bvh:8:") && err.contains("OFFSET value nan"), "{err}");
    }

    #[test]
    fn a_frame_time_outside_the_plausible_range_is_an_error() {
        // Before: 1e-30 read as 10^30 fps and 100 as 0.01 fps.
        for t in ["1e-30", "100", "0", "-0.01", "nan"] {
            let err = Bvh::parse(&altered("Frame Time: .0083333", &format!("Frame Time: {t}")), p()).unwrap_err().to_string();
            assert!(err.contains("test.bvh:18:") && err.contains("Frame Time"), "{t}: {err}");
        }
        for t in ["0.0001", "10", "0.033333"] {
            assert!(Bvh::parse(&altered("Frame Time: .0083333", &format!("Frame Time: {t}")), p()).is_ok(), "{t}");
        }
    }

    #[test]
    fn parses_small_file() {
        let b = Bvh::parse(SMALL, p()).unwrap();
        assert_eq!(b.joints.len(), 2);
        assert_eq!(b.frames(), 2);
        assert!((b.fps() - 120.0).abs() < 1e-2);
        assert_eq!(b.joints[1].end_site, Some([0.0, -10.0, 0.0]));
        // Frame 0: Leg rotated 90 deg about Z: its end (0,-10,0) goes to (10,0,0) relative to the leg.
        let (g, pos) = b.world(0);
        assert_eq!(pos[0], [1.0, 2.0, 3.0]);
        let end = add(pos[1], g[1].rotate([0.0, -10.0, 0.0]));
        // Channel angles are f32, so positions hold to f32 precision.
        assert!((end[0] - 11.0).abs() < 1e-5 && (end[1] - (-8.0)).abs() < 1e-5);
    }

    #[test]
    fn crlf_mixed_and_tabs() {
        let crlf = SMALL.replacen('\n', "\r\n", 5);
        assert_eq!(Bvh::parse(&crlf, p()).unwrap(), Bvh::parse(SMALL, p()).unwrap());
        let all = SMALL.replace('\n', "\r\n");
        assert_eq!(Bvh::parse(&all, p()).unwrap(), Bvh::parse(SMALL, p()).unwrap());
    }

    #[test]
    fn write_round_trip() {
        let b = Bvh::parse(SMALL, p()).unwrap();
        assert_eq!(Bvh::parse(&write(&b), p()).unwrap(), b);
    }

    fn err_line(text: &str) -> (usize, String) {
        match Bvh::parse(text, p()) {
            Err(BvhError::Syntax { line, message, path }) => {
                assert_eq!(path, p());
                (line, message)
            }
            other => panic!("expected a syntax error, got {other:?}"),
        }
    }

    #[test]
    fn malformed_inputs_name_the_line() {
        let lines: Vec<&str> = SMALL.lines().collect();
        // Truncated: drop the last motion line.
        let truncated = lines[..lines.len() - 1].join("\n");
        let (l, m) = err_line(&truncated);
        assert!(m.contains("truncated"), "{m}");
        assert_eq!(l, lines.len() - 1);
        // Wrong channel count on a motion line.
        let short = SMALL.replace("1 2 3 0 0 0 0 90 0", "1 2 3 0 0 0 0 90");
        let (l, m) = err_line(&short);
        assert_eq!(l, lines.len());
        assert!(m.contains("8 values"), "{m}");
        // Bad number.
        let bad = SMALL.replace("0 -10 0\n\t\tCHANNELS", "0 -1x0 0\n\t\tCHANNELS");
        let (l, m) = err_line(&bad);
        assert_eq!(l, 8);
        assert!(m.contains("bad number"), "{m}");
        // Missing MOTION.
        let (_, m) = err_line(&SMALL[..SMALL.find("MOTION").unwrap()]);
        assert!(m.contains("MOTION"), "{m}");
        // CHANNELS count disagrees with the names.
        let (l, _) = err_line(&SMALL.replace("CHANNELS 3 Zrotation", "CHANNELS 4 Zrotation"));
        assert_eq!(l, 9);
    }

    #[test]
    fn not_gzip_names_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("broken.bvh.gz");
        std::fs::write(&path, SMALL).unwrap();
        match Bvh::read(&path) {
            Err(e @ BvhError::Gzip { .. }) => assert!(e.to_string().contains("broken.bvh.gz")),
            other => panic!("expected gzip error, got {other:?}"),
        }
        let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
        std::io::Write::write_all(&mut gz, SMALL.as_bytes()).unwrap();
        let mut bytes = gz.finish().unwrap();
        let good = dir.path().join("good.bvh.gz");
        std::fs::write(&good, &bytes).unwrap();
        assert_eq!(Bvh::read(&good).unwrap(), Bvh::parse(SMALL, p()).unwrap());
        bytes.truncate(bytes.len() / 2);
        std::fs::write(&good, &bytes).unwrap();
        assert!(matches!(Bvh::read(&good), Err(BvhError::Gzip { .. })));
        // A decompression bomb (a valid header, then 64 MiB of padding from 64 KiB) is refused at
        // the cap, naming the file, instead of being inflated whole.
        let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
        std::io::Write::write_all(&mut gz, SMALL.as_bytes()).unwrap();
        std::io::Write::write_all(&mut gz, &vec![b' '; 64 << 20]).unwrap();
        let bomb = dir.path().join("bomb.bvh.gz");
        std::fs::write(&bomb, gz.finish().unwrap()).unwrap();
        match Bvh::read(&bomb) {
            Err(e @ BvhError::Gzip { .. }) => assert!(e.to_string().contains("bomb.bvh.gz") && e.to_string().contains("decompression bombs"), "{e}"),
            other => panic!("expected the inflate cap, got {other:?}"),
        }
    }
}
