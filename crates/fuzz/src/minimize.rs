//! Greedy minimization of a failing input: whole parts dropped, then chunks of lines, then chunks of
//! bytes deleted, each kept only while the input still fails the same way (the same signature, so
//! that minimizing one bug does not wander into another). Bounded by a number of attempts and a
//! time limit: a smaller reproducer is a convenience, the finding is saved either way.

use std::time::{Duration, Instant};

use crate::targets::Part;

/// Limits of one minimization.
#[derive(Clone, Copy, Debug)]
pub struct Budget {
    /// Runs of the reader at most.
    pub attempts: usize,
    /// Wall time at most.
    pub time: Duration,
}

impl Default for Budget {
    fn default() -> Self {
        Budget { attempts: 4000, time: Duration::from_secs(20) }
    }
}

struct Limit {
    left: usize,
    until: Instant,
}

impl Limit {
    fn more(&mut self) -> bool {
        if self.left == 0 || Instant::now() > self.until {
            return false;
        }
        self.left -= 1;
        true
    }
}

/// Ranges of the lines of `data` including their newline, for line-wise deletion.
fn line_spans(data: &[u8]) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut start = 0;
    for (i, &b) in data.iter().enumerate() {
        if b == b'\n' {
            out.push((start, i + 1));
            start = i + 1;
        }
    }
    if start < data.len() {
        out.push((start, data.len()));
    }
    out
}

/// Deletes chunks of `units` (spans of `data`) from large to single, keeping each deletion while
/// `fails` holds.
fn shrink_units(data: &mut Vec<u8>, spans: fn(&[u8]) -> Vec<(usize, usize)>, fails: &mut dyn FnMut(&[u8]) -> bool, limit: &mut Limit) {
    let mut chunk = spans(data).len() / 2;
    while chunk >= 1 {
        let mut i = 0;
        loop {
            let units = spans(data);
            if i >= units.len() {
                break;
            }
            let end = (i + chunk).min(units.len());
            let (a, b) = (units[i].0, units[end - 1].1);
            let mut candidate = data.clone();
            candidate.drain(a..b);
            if !limit.more() {
                return;
            }
            if fails(&candidate) {
                *data = candidate;
            } else {
                i += chunk;
            }
        }
        chunk /= 2;
    }
}

fn byte_spans(data: &[u8]) -> Vec<(usize, usize)> {
    (0..data.len()).map(|i| (i, i + 1)).collect()
}

/// Spans of 64 bytes, for a first coarse pass over large binary inputs.
fn block_spans(data: &[u8]) -> Vec<(usize, usize)> {
    (0..data.len()).step_by(64).map(|i| (i, (i + 64).min(data.len()))).collect()
}

/// `data` made smaller while `fails` holds: lines first when it looks like text, then bytes.
pub fn bytes(mut data: Vec<u8>, fails: &mut dyn FnMut(&[u8]) -> bool, budget: Budget) -> Vec<u8> {
    let mut limit = Limit { left: budget.attempts, until: Instant::now() + budget.time };
    // Lines first for anything with lines (a mutant may hold a stray non-UTF-8 byte and still be text).
    let text = data.iter().filter(|&&b| b == b'\n').count() >= 2;
    if text {
        shrink_units(&mut data, line_spans, fails, &mut limit);
    }
    if data.len() > 8192 {
        shrink_units(&mut data, block_spans, fails, &mut limit);
    }
    if data.len() <= 16384 {
        shrink_units(&mut data, byte_spans, fails, &mut limit);
    }
    data
}

/// `parts` made smaller while `fails` holds for their encoding: parts dropped, then each part's
/// bytes minimized with the others fixed.
pub fn parts(mut parts: Vec<Part>, fails: &mut dyn FnMut(&[Part]) -> bool, budget: Budget) -> Vec<Part> {
    let start = Instant::now();
    let mut i = 0;
    while parts.len() > 1 && i < parts.len() {
        let mut candidate = parts.clone();
        candidate.remove(i);
        if fails(&candidate) {
            parts = candidate;
        } else {
            i += 1;
        }
    }
    for k in 0..parts.len() {
        let left = budget.time.saturating_sub(start.elapsed());
        if left.is_zero() {
            break;
        }
        let data = std::mem::take(&mut parts[k].1);
        let mut check = |d: &[u8]| {
            let mut candidate = parts.clone();
            candidate[k].1 = d.to_vec();
            fails(&candidate)
        };
        let share = Budget { attempts: budget.attempts / parts.len().max(1), time: left };
        let small = bytes(data, &mut check, share);
        parts[k].1 = small;
    }
    parts
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bytes_shrink_to_what_still_fails() {
        let text: Vec<u8> = (0..50).flat_map(|i| format!("line {i} ok\n").into_bytes()).chain(b"the BUG is here\n".iter().copied()).collect();
        let small = bytes(text, &mut |d: &[u8]| d.windows(3).any(|w| w == b"BUG"), Budget::default());
        assert_eq!(small, b"BUG");
    }

    #[test]
    fn parts_drop_what_is_not_needed() {
        let parts: Vec<Part> = vec![("a".into(), b"xxxx".to_vec()), ("b".into(), b"yyBUGyy".to_vec()), ("c".into(), b"zz".to_vec())];
        let small = super::parts(parts, &mut |p: &[Part]| p.iter().any(|(_, d)| d.windows(3).any(|w| w == b"BUG")), Budget::default());
        assert_eq!(small, vec![("b".to_owned(), b"BUG".to_vec())]);
    }
}
