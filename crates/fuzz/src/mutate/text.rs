//! Token-level mutations of text formats, on bytes (a mutant need not stay UTF-8).

use std::ops::Range;

use rand::Rng as _;

use super::{pick, Dict, MAX_INPUT, SPECIAL_NUMBERS};
use crate::Rng;

/// Which format-specific mutations join the generic ones.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Flavor {
    /// Generic text only.
    Plain,
    /// BVH: `CHANNELS n ...`, `Frames:`, `Frame Time:`, motion lines of channel values.
    Bvh,
    /// CSV: comma-separated fields.
    Csv,
    /// XML (MJCF, URDF): elements one per line, attributes, closing tags, nesting.
    Xml,
}

/// Byte ranges of the numbers of `text`: an optional sign, digits, an optional fraction and an
/// optional exponent; a sign counts only when it does not follow a letter or digit.
pub fn numbers(text: &[u8]) -> Vec<Range<usize>> {
    let mut out = Vec::new();
    let n = text.len();
    let mut i = 0;
    while i < n {
        let prev_word = i > 0 && (text[i - 1].is_ascii_alphanumeric() || text[i - 1] == b'_');
        let starts = match text[i] {
            b'0'..=b'9' => !prev_word || text[i - 1].is_ascii_digit(),
            b'-' | b'+' => !prev_word && i + 1 < n && (text[i + 1].is_ascii_digit() || text[i + 1] == b'.'),
            b'.' => !prev_word && i + 1 < n && text[i + 1].is_ascii_digit(),
            _ => false,
        };
        if !starts || prev_word {
            i += 1;
            continue;
        }
        let start = i;
        if matches!(text[i], b'-' | b'+') {
            i += 1;
        }
        while i < n && text[i].is_ascii_digit() {
            i += 1;
        }
        if i < n && text[i] == b'.' {
            i += 1;
            while i < n && text[i].is_ascii_digit() {
                i += 1;
            }
        }
        if i + 1 < n && matches!(text[i], b'e' | b'E') && (text[i + 1].is_ascii_digit() || matches!(text[i + 1], b'-' | b'+')) {
            i += 2;
            while i < n && text[i].is_ascii_digit() {
                i += 1;
            }
        }
        out.push(start..i);
    }
    out
}

/// Byte ranges of the words of `text`: a letter followed by letters, digits, `_`, `.`, `:`, `-`.
pub fn words(text: &[u8]) -> Vec<Range<usize>> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < text.len() {
        if text[i].is_ascii_alphabetic() && (i == 0 || !text[i - 1].is_ascii_alphanumeric()) {
            let start = i;
            while i < text.len() && (text[i].is_ascii_alphanumeric() || matches!(text[i], b'_' | b'.' | b':' | b'-')) {
                i += 1;
            }
            out.push(start..i);
        } else {
            i += 1;
        }
    }
    out
}

/// Byte ranges of the lines of `text`, each without its `\n`.
pub fn lines(text: &[u8]) -> Vec<Range<usize>> {
    let mut out = Vec::new();
    let mut start = 0;
    for (i, &b) in text.iter().enumerate() {
        if b == b'\n' {
            out.push(start..i);
            start = i + 1;
        }
    }
    if start < text.len() {
        out.push(start..text.len());
    }
    out
}

/// `text` with `range` replaced by `with`.
pub fn splice(text: &mut Vec<u8>, range: Range<usize>, with: &[u8]) {
    text.splice(range, with.iter().copied());
}

/// A number's text turned into a related one: negated, off by one, scaled up or down, zeroed.
fn arith(rng: &mut Rng, number: &[u8]) -> Vec<u8> {
    let s = std::str::from_utf8(number).unwrap_or("0");
    let is_int = !s.contains(['.', 'e', 'E']);
    let v: f64 = s.parse().unwrap_or(0.0);
    let r = match rng.gen_range(0..9) {
        0 => -v,
        1 => v + 1.0,
        2 => v - 1.0,
        3 => v * 2.0,
        4 => v / 2.0,
        5 => v * 1e6,
        6 => v * 1e30,
        7 => v * 1e-6,
        _ => 0.0,
    };
    if is_int && r.abs() < 9e18 && r.fract() == 0.0 {
        format!("{}", r as i64).into_bytes()
    } else {
        format!("{r}").into_bytes()
    }
}

/// One mutation of `text` (generic, or of `flavor`), words drawn from `dict`; `others` are other
/// inputs of the same format to splice lines from.
pub fn mutate(rng: &mut Rng, text: &mut Vec<u8>, flavor: Flavor, dict: &Dict, others: &[&[u8]]) {
    let specific = match flavor {
        Flavor::Plain => false,
        _ => rng.gen_bool(0.35),
    };
    if specific {
        let done = match flavor {
            Flavor::Bvh => bvh(rng, text),
            Flavor::Csv => csv(rng, text),
            Flavor::Xml => xml(rng, text),
            Flavor::Plain => false,
        };
        if done {
            return;
        }
    }
    generic(rng, text, dict, others);
}

/// A generic mutation; always changes something unless `text` is empty and nothing can be inserted.
pub fn generic(rng: &mut Rng, text: &mut Vec<u8>, dict: &Dict, others: &[&[u8]]) {
    for _ in 0..4 {
        if generic_once(rng, text, dict, others) {
            return;
        }
    }
    // Nothing applied (an empty or number-less text): insert a special number.
    let at = rng.gen_range(0..=text.len());
    splice(text, at..at, pick(rng, SPECIAL_NUMBERS).as_bytes());
}

fn generic_once(rng: &mut Rng, text: &mut Vec<u8>, dict: &Dict, others: &[&[u8]]) -> bool {
    match rng.gen_range(0..20) {
        // Numbers are what readers convert and trust: the most weight.
        0..=4 => {
            let nums = numbers(text);
            if nums.is_empty() {
                return false;
            }
            let r = pick(rng, &nums).clone();
            splice(text, r, pick(rng, SPECIAL_NUMBERS).as_bytes());
        }
        5..=6 => {
            let nums = numbers(text);
            if nums.is_empty() {
                return false;
            }
            let r = pick(rng, &nums).clone();
            let new = arith(rng, &text[r.clone()]);
            splice(text, r, &new);
        }
        7 => {
            // Delete one line or a few.
            let ls = lines(text);
            if ls.is_empty() {
                return false;
            }
            let i = rng.gen_range(0..ls.len());
            let j = (i + rng.gen_range(1..=4)).min(ls.len());
            let end = if ls[j - 1].end < text.len() { ls[j - 1].end + 1 } else { ls[j - 1].end };
            text.drain(ls[i].start..end);
        }
        8..=9 => {
            // Duplicate a line: mostly once, sometimes hundreds of times (counts and limits).
            let ls = lines(text);
            if ls.is_empty() {
                return false;
            }
            let l = pick(rng, &ls).clone();
            let times = if rng.gen_bool(0.9) { 1 } else { rng.gen_range(2..1000) };
            let mut line = text[l.clone()].to_vec();
            line.push(b'\n');
            if text.len() + line.len() * times > MAX_INPUT {
                return false;
            }
            let at = if l.end < text.len() { l.end + 1 } else { text.push(b'\n'); text.len() };
            let copies: Vec<u8> = line.iter().copied().cycle().take(line.len() * times).collect();
            splice(text, at..at, &copies);
        }
        10 => {
            // Swap two lines.
            let ls = lines(text);
            if ls.len() < 2 {
                return false;
            }
            let (mut a, mut b) = (rng.gen_range(0..ls.len()), rng.gen_range(0..ls.len()));
            if a == b {
                return false;
            }
            if a > b {
                std::mem::swap(&mut a, &mut b);
            }
            let (la, lb) = (text[ls[a].clone()].to_vec(), text[ls[b].clone()].to_vec());
            splice(text, ls[b].clone(), &la);
            splice(text, ls[a].clone(), &lb);
        }
        11 => {
            // Truncate the whole text: anywhere, or near the end (a cut-off download).
            if text.is_empty() {
                return false;
            }
            let at = if rng.gen_bool(0.5) { rng.gen_range(0..text.len()) } else { text.len() - rng.gen_range(1..=text.len().min(64)) };
            text.truncate(at);
        }
        12 => {
            // Truncate one line.
            let ls = lines(text);
            if ls.is_empty() {
                return false;
            }
            let l = pick(rng, &ls).clone();
            if l.is_empty() {
                return false;
            }
            let cut = rng.gen_range(l.start..l.end);
            text.drain(cut..l.end);
        }
        13 => {
            // Remove a bracket or quote.
            let at: Vec<usize> =
                text.iter().enumerate().filter(|(_, b)| b"{}[]()<>\"'".contains(b)).map(|(i, _)| i).collect();
            if at.is_empty() {
                return false;
            }
            text.remove(*pick(rng, &at));
        }
        14 => {
            // Insert a bracket, quote or separator.
            let at = rng.gen_range(0..=text.len());
            text.insert(at, *pick(rng, b"{}[]()<>\"',:=#\n"));
        }
        15 => {
            // Insert a byte that text readers trip over.
            let at = rng.gen_range(0..=text.len());
            let junk: &[&[u8]] = &[b"\0", b"\xff", b"\xc3", b"\r", b"\t", b" ", b"\r\n", b"\xef\xbb\xbf", b"\xed\xa0\x80"];
            splice(text, at..at, *pick(rng, junk));
        }
        16..=17 => {
            // A word replaced by another word the format uses.
            let ws = words(text);
            let (Some(w), false) = (dict.word(rng), ws.is_empty()) else { return false };
            let w = w.to_vec();
            let r = pick(rng, &ws).clone();
            splice(text, r, &w);
        }
        18 => {
            // A line of another input (or of this one) inserted somewhere.
            let source: &[u8] = if others.is_empty() || rng.gen_bool(0.3) { &text[..] } else { *pick(rng, others) };
            let ls = lines(source);
            if ls.is_empty() {
                return false;
            }
            let mut line = source[pick(rng, &ls).clone()].to_vec();
            line.push(b'\n');
            let tl = lines(text);
            let at = if tl.is_empty() { 0 } else { pick(rng, &tl).start };
            splice(text, at..at, &line);
        }
        _ => {
            // A number on a line of its own (a count in a header) changed by a little or a lot.
            let ls = lines(text);
            let counted: Vec<Range<usize>> = ls
                .iter()
                .take(400)
                .filter_map(|l| {
                    let nums = numbers(&text[l.clone()]);
                    (nums.len() == 1).then(|| l.start + nums[0].start..l.start + nums[0].end)
                })
                .collect();
            if counted.is_empty() {
                return false;
            }
            let r = pick(rng, &counted).clone();
            let v: i128 = std::str::from_utf8(&text[r.clone()]).ok().and_then(|s| s.parse().ok()).unwrap_or(1);
            let new = match rng.gen_range(0..7) {
                0 => v + 1,
                1 => v - 1,
                2 => v * 10,
                3 => v / 2,
                4 => 0,
                5 => -v,
                _ => *pick(rng, &[999_999_999, 4_294_967_296, 9_223_372_036_854_775_807, 18_446_744_073_709_551_615]),
            };
            splice(text, r, new.to_string().as_bytes());
        }
    }
    true
}

/// The lines of `text` that start (after whitespace) with `key`, as line ranges.
fn lines_with(text: &[u8], key: &[u8]) -> Vec<Range<usize>> {
    lines(text)
        .into_iter()
        .filter(|l| {
            let line = &text[l.clone()];
            let trimmed = line.iter().position(|b| !b.is_ascii_whitespace()).map_or(&line[..0], |i| &line[i..]);
            trimmed.len() >= key.len() && trimmed[..key.len()].eq_ignore_ascii_case(key)
        })
        .collect()
}

/// Replaces the text after `key` on line `l` with `value`.
fn set_after(text: &mut Vec<u8>, l: Range<usize>, key: &[u8], value: &[u8]) {
    let line = &text[l.clone()];
    let Some(k) = line.windows(key.len()).position(|w| w.eq_ignore_ascii_case(key)) else { return };
    let from = l.start + k + key.len();
    let mut new = b" ".to_vec();
    new.extend_from_slice(value);
    splice(text, from..l.end, &new);
}

/// BVH-specific mutations; false when the text has nothing to apply them to.
fn bvh(rng: &mut Rng, text: &mut Vec<u8>) -> bool {
    match rng.gen_range(0..6) {
        0 => {
            let ls = lines_with(text, b"Frames:");
            let Some(l) = ls.first().cloned() else { return false };
            let v = *pick(rng, &["0", "1", "-1", "2", "999999999", "4294967296", "18446744073709551615", "100000", "nan", "1.5", "", "1e9"]);
            set_after(text, l, b"Frames:", v.as_bytes());
        }
        1 => {
            let ls = lines_with(text, b"Frame Time:");
            let Some(l) = ls.first().cloned() else { return false };
            let v = *pick(rng, &["0", "-0.01", "1e-30", "100", "nan", "inf", "1e-5", "0.0083333", "1e308", "-1", "", "0.033333 0.1"]);
            set_after(text, l, b"Frame Time:", v.as_bytes());
        }
        2 => {
            // A CHANNELS count that disagrees with the names after it, or an absurd one.
            let ls = lines_with(text, b"CHANNELS");
            if ls.is_empty() {
                return false;
            }
            let l = pick(rng, &ls).clone();
            let nums = numbers(&text[l.clone()]);
            let Some(n) = nums.first() else { return false };
            let v = *pick(rng, &["0", "1", "2", "4", "5", "7", "9", "99", "-3", "4294967299", "18446744073709551615"]);
            splice(text, l.start + n.start..l.start + n.end, v.as_bytes());
        }
        3 => {
            // A channel name changed: position for rotation, an unknown axis, a duplicate.
            let ls = lines_with(text, b"CHANNELS");
            if ls.is_empty() {
                return false;
            }
            let l = pick(rng, &ls).clone();
            let ws: Vec<Range<usize>> = words(&text[l.clone()]).into_iter().skip(1).collect();
            if ws.is_empty() {
                return false;
            }
            let w = pick(rng, &ws).clone();
            let name = *pick(rng, &["Xrotation", "Yrotation", "Zrotation", "Xposition", "Yposition", "Zposition", "Wrotation", "rotation", "Xrotationn"]);
            splice(text, l.start + w.start..l.start + w.end, name.as_bytes());
        }
        4 => {
            // A motion line with a value more or less.
            let Some(m) = lines_with(text, b"Frame Time:").first().map(|l| l.end) else { return false };
            let motion: Vec<Range<usize>> = lines(text).into_iter().filter(|l| l.start > m).collect();
            if motion.is_empty() {
                return false;
            }
            let l = pick(rng, &motion).clone();
            if rng.gen_bool(0.5) {
                splice(text, l.end..l.end, b" 0.0");
            } else {
                let nums = numbers(&text[l.clone()]);
                let Some(n) = nums.last() else { return false };
                text.drain(l.start + n.start..l.start + n.end);
            }
        }
        _ => {
            // A hierarchy keyword replaced, or an End Site / brace taken out.
            let keys: &[&[u8]] = &[b"JOINT", b"ROOT", b"End Site", b"OFFSET", b"{", b"}", b"MOTION", b"HIERARCHY", b"CHANNELS"];
            let key = *pick(rng, keys);
            let at: Vec<usize> = text.windows(key.len()).enumerate().filter(|(_, w)| *w == key).map(|(i, _)| i).take(400).collect();
            if at.is_empty() {
                return false;
            }
            let i = *pick(rng, &at);
            let with = *pick(rng, keys);
            if rng.gen_bool(0.3) {
                text.drain(i..i + key.len());
            } else {
                splice(text, i..i + key.len(), with);
            }
        }
    }
    true
}

/// CSV-specific mutations: a field deleted, duplicated or emptied in one row.
fn csv(rng: &mut Rng, text: &mut Vec<u8>) -> bool {
    let ls = lines(text);
    if ls.is_empty() {
        return false;
    }
    let l = pick(rng, &ls).clone();
    let commas: Vec<usize> = text[l.clone()].iter().enumerate().filter(|(_, &b)| b == b',').map(|(i, _)| l.start + i).collect();
    if commas.is_empty() {
        return false;
    }
    let c = *pick(rng, &commas);
    match rng.gen_range(0..4) {
        0 => {
            // Delete the field after this comma.
            let end = commas.iter().copied().find(|&x| x > c).unwrap_or(l.end);
            text.drain(c..end);
        }
        1 => splice(text, c..c, b",0.0"),
        2 => splice(text, c..c + 1, b",,"),
        _ => splice(text, c..c + 1, b";"),
    }
    true
}

/// XML-specific mutations; false when nothing applies.
fn xml(rng: &mut Rng, text: &mut Vec<u8>) -> bool {
    match rng.gen_range(0..6) {
        0 => {
            // An attribute value replaced: numbers, vectors of the wrong length, nothing.
            let quotes: Vec<usize> = text.windows(2).enumerate().filter(|(_, w)| w == b"=\"").map(|(i, _)| i + 2).take(2000).collect();
            if quotes.is_empty() {
                return false;
            }
            let start = *pick(rng, &quotes);
            let Some(len) = text[start..].iter().position(|&b| b == b'"') else { return false };
            let v = *pick(
                rng,
                &["nan", "1e308", "inf -inf nan", "", "1 2", "0 0 0 0", "0 0 0", "-1", "1e6 1e6 1e6", "0 0 0 0 0 0 0", "1 0 0 0", "x", "-1e-30 0 0", "hinge", "free", "ball", "slide", "fixed", "revolute", "continuous", "floating", "radian", "degree"],
            );
            splice(text, start..start + len, v.as_bytes());
        }
        1 => {
            // A closing tag removed (unbalanced document), or `/>` turned into `>`.
            let closes: Vec<usize> = text.windows(2).enumerate().filter(|(_, w)| w == b"</" || w == b"/>").map(|(i, _)| i).take(2000).collect();
            if closes.is_empty() {
                return false;
            }
            let i = *pick(rng, &closes);
            if text[i] == b'/' && text.get(i + 1) == Some(&b'>') {
                text.remove(i);
            } else if let Some(end) = text[i..].iter().position(|&b| b == b'>') {
                text.drain(i..i + end + 1);
            }
        }
        2 => {
            // An element line duplicated (two joints in a body, two roots, repeated names).
            let ls: Vec<Range<usize>> = lines(text).into_iter().filter(|l| text[l.clone()].contains(&b'<')).collect();
            if ls.is_empty() {
                return false;
            }
            let l = pick(rng, &ls).clone();
            let mut line = text[l.clone()].to_vec();
            line.push(b'\n');
            splice(text, l.start..l.start, &line);
        }
        3 => {
            // Deep nesting: an element opened many times around a line (recursive readers).
            let ls: Vec<Range<usize>> = lines(text).into_iter().filter(|l| text[l.clone()].contains(&b'<')).collect();
            if ls.is_empty() {
                return false;
            }
            let l = pick(rng, &ls).clone();
            let depth = *pick(rng, &[8usize, 100, 1000, 5000]);
            let (open, close): (&[u8], &[u8]) = if rng.gen_bool(0.5) { (b"<body>", b"</body>") } else { (b"<link name=\"x\">", b"</link>") };
            let mut head = Vec::new();
            let mut tail = Vec::new();
            for _ in 0..depth {
                head.extend_from_slice(open);
                tail.extend_from_slice(close);
            }
            splice(text, l.end..l.end, &tail);
            splice(text, l.start..l.start, &head);
        }
        4 => {
            // An attribute removed.
            let eqs: Vec<usize> = text.windows(2).enumerate().filter(|(_, w)| w == b"=\"").map(|(i, _)| i).take(2000).collect();
            if eqs.is_empty() {
                return false;
            }
            let eq = *pick(rng, &eqs);
            let start = text[..eq].iter().rposition(|b| b.is_ascii_whitespace()).map_or(eq, |i| i);
            let Some(len) = text[eq + 2..].iter().position(|&b| b == b'"') else { return false };
            text.drain(start..eq + 2 + len + 1);
        }
        _ => {
            // A name attribute pointed at another name (cycles, self-parents, duplicates).
            let names: Vec<Range<usize>> = text
                .windows(6)
                .enumerate()
                .filter(|(_, w)| w == b"name=\"" || w == b"link=\"")
                .filter_map(|(i, _)| {
                    let s = i + 6;
                    text[s..].iter().position(|&b| b == b'"').map(|n| s..s + n)
                })
                .take(4000)
                .collect();
            if names.len() < 2 {
                return false;
            }
            let from = text[pick(rng, &names).clone()].to_vec();
            let to = pick(rng, &names).clone();
            splice(text, to, &from);
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spans(text: &[u8], r: Vec<Range<usize>>) -> Vec<String> {
        r.into_iter().map(|r| String::from_utf8_lossy(&text[r]).into_owned()).collect()
    }

    #[test]
    fn tokens_of_a_bvh_header() {
        let t = b"Frames: 12\nFrame Time: 0.0083333\n-1.5e-3 x1 .5 g1_29dof 2\n";
        assert_eq!(spans(t, numbers(t)), ["12", "0.0083333", "-1.5e-3", ".5", "2"]);
        assert_eq!(spans(t, words(t)), ["Frames:", "Frame", "Time:", "x1", "g1_29dof"]);
        assert_eq!(lines(t).len(), 3);
    }

    #[test]
    fn the_bvh_flavour_changes_header_fields() {
        use rand::SeedableRng;
        let text = b"HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0 0\n  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n}\nMOTION\nFrames: 2\nFrame Time: 0.0333\n0 0 0 0 0 0\n1 1 1 1 1 1\n".to_vec();
        let mut rng = crate::Rng::seed_from_u64(4);
        let mut seen_frames = false;
        for _ in 0..300 {
            let mut t = text.clone();
            bvh(&mut rng, &mut t);
            let s = String::from_utf8_lossy(&t);
            seen_frames |= !s.contains("Frames: 2\n");
        }
        assert!(seen_frames);
    }
}
