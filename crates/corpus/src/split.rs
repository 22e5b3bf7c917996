//! The deterministic held-out split and the nested scale subsets, both keyed by capture id.
//!
//! A capture id names one recorded take; copies of it (the same CMU subject_trial in several rigs)
//! share it, so deciding by capture keeps all copies on one side of the split and in the same
//! subsets. Both decisions hash the capture id with SHA-256, so they are reproducible from Python:
//!
//! ```text
//! h = int.from_bytes(hashlib.sha256(capture.encode()).digest()[:8], "big")
//! heldout = h / 2**64 < fraction
//! subset_order_key = int.from_bytes(hashlib.sha256(("subset:" + capture).encode()).digest()[:8], "big")
//! ```

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::collections::{BTreeMap, HashMap};

/// Default fraction of captures held out for evaluation.
pub const HELDOUT_FRACTION: f64 = 0.10;

/// Default nested subsets, in percent of the training hours.
pub const SUBSET_PERCENTS: [u32; 3] = [25, 50, 100];

/// Side of the held-out split; serialised as `"train"` / `"heldout"`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    /// Used for training and for the normalization statistics.
    Train,
    /// Held out for evaluation; in no scale subset.
    Heldout,
}

/// First 8 bytes of SHA-256(`prefix` + `text`) as a big-endian u64.
fn hash_u64(prefix: &str, text: &str) -> u64 {
    let digest = Sha256::new().chain_update(prefix.as_bytes()).chain_update(text.as_bytes()).finalize();
    let mut head = [0u8; 8];
    head.copy_from_slice(&digest[..8]);
    u64::from_be_bytes(head)
}

/// Whether `capture` is held out: SHA-256 of the capture id, first 8 bytes as a big-endian u64,
/// divided by 2^64, is below `fraction` (so about `fraction` of all captures are held out).
/// `fraction` >= 1 holds out everything, <= 0 nothing.
pub fn is_heldout(capture: &str, fraction: f64) -> bool {
    if fraction >= 1.0 {
        return true;
    }
    (hash_u64("", capture) as f64) * 2f64.powi(-64) < fraction
}

/// The side of the split of `capture` (see [`is_heldout`]).
pub fn split_of(capture: &str, fraction: f64) -> Split {
    if is_heldout(capture, fraction) {
        Split::Heldout
    } else {
        Split::Train
    }
}

/// Nested scale subsets of the training set.
///
/// `train` has one entry per training sequence: (capture id, hours). Captures are ordered by
/// SHA-256 of `"subset:" + capture` (first 8 bytes, big-endian; ties by capture id) and subset p
/// takes captures in that order while the hours taken before a capture are below p% of the total,
/// so the capture that crosses the threshold is included and a subset's hours lie in
/// [target, target + hours of one capture). All sequences of a capture go together, every smaller
/// subset is a prefix of the larger ones (nested by construction), and p >= 100 contains
/// everything. Returns, per entry of `train`, the percents (ascending, deduplicated) whose subset
/// contains it.
pub fn assign_subsets(train: &[(String, f64)], percents: &[u32]) -> Vec<Vec<u32>> {
    let mut percents = percents.to_vec();
    percents.sort_unstable();
    percents.dedup();
    let mut hours: BTreeMap<&str, f64> = BTreeMap::new();
    for (capture, h) in train {
        *hours.entry(capture.as_str()).or_insert(0.0) += h;
    }
    let mut order: Vec<(u64, &str, f64)> = hours.into_iter().map(|(c, h)| (hash_u64("subset:", c), c, h)).collect();
    order.sort_by(|a, b| (a.0, a.1).cmp(&(b.0, b.1)));
    let total: f64 = order.iter().map(|o| o.2).sum();
    let mut member: HashMap<&str, Vec<u32>> = HashMap::with_capacity(order.len());
    let mut before = 0.0;
    for (_, capture, h) in order {
        let ps = percents.iter().copied().filter(|&p| p >= 100 || before < total * p as f64 / 100.0);
        member.insert(capture, ps.collect());
        before += h;
    }
    train.iter().map(|(c, _)| member.get(c.as_str()).cloned().unwrap_or_default()).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hash_matches_python_hashlib() {
        // python3: int.from_bytes(hashlib.sha256(b"cmu/01_01").digest()[:8], "big")
        assert_eq!(hash_u64("", "cmu/01_01"), 0x479036c08095c28a);
        assert_eq!(hash_u64("subset:", "cmu/01_01"), 0xaaaf9dead7d9fcbb);
        // 0.2795... and 0.8785...
        assert!(is_heldout("cmu/01_01", 0.28) && !is_heldout("cmu/01_01", 0.27));
        assert!(!is_heldout("capture-0", HELDOUT_FRACTION));
        assert!(is_heldout("capture-0", 1.0) && !is_heldout("capture-0", 0.0));
        assert_eq!(split_of("cmu/01_01", 0.5), Split::Heldout);
    }

    #[test]
    fn heldout_fraction_near_ten_percent() {
        let held = (0..10_000).filter(|i| is_heldout(&format!("capture-{i}"), HELDOUT_FRACTION)).count();
        let frac = held as f64 / 10_000.0;
        assert!((frac - 0.10).abs() < 0.01, "held-out fraction {frac}");
    }

    /// 400 captures, 1-3 sequences each, varying hours.
    fn synthetic() -> Vec<(String, f64)> {
        let mut v = vec![];
        for c in 0..400 {
            for s in 0..(1 + c % 3) {
                v.push((format!("cap-{c}"), 0.01 + 0.001 * ((c * 7 + s * 13) % 50) as f64));
            }
        }
        v
    }

    #[test]
    fn subsets_nested_atomic_and_on_target() {
        let train = synthetic();
        let percents = [10, 25, 50, 100];
        let subs = assign_subsets(&train, &[50, 25, 100, 10, 25]);
        let total: f64 = train.iter().map(|t| t.1).sum();
        let mut per_capture: BTreeMap<&str, f64> = BTreeMap::new();
        for (c, h) in &train {
            *per_capture.entry(c).or_default() += h;
        }
        let max_capture = per_capture.values().cloned().fold(0.0, f64::max);
        for (i, s) in subs.iter().enumerate() {
            assert!(s.contains(&100));
            // Nested: membership in p implies membership in every larger percent.
            let first = percents.iter().position(|p| s.contains(p)).unwrap();
            assert_eq!(s.as_slice(), &percents[first..]);
            // Atomic: every sequence of the capture has the same list.
            for (j, t) in train.iter().enumerate() {
                if t.0 == train[i].0 {
                    assert_eq!(&subs[j], s);
                }
            }
        }
        for p in [10u32, 25, 50] {
            let hours: f64 = train.iter().zip(&subs).filter(|(_, s)| s.contains(&p)).map(|(t, _)| t.1).sum();
            let target = total * p as f64 / 100.0;
            assert!(hours >= target && hours < target + max_capture, "p {p}: {hours} vs {target}");
        }
    }

    #[test]
    fn subsets_deterministic_under_reordering() {
        let train = synthetic();
        let subs = assign_subsets(&train, &SUBSET_PERCENTS);
        let mut rev = train.clone();
        rev.reverse();
        let mut subs_rev = assign_subsets(&rev, &SUBSET_PERCENTS);
        subs_rev.reverse();
        assert_eq!(subs, subs_rev);
        assert_eq!(subs, assign_subsets(&train, &SUBSET_PERCENTS));
        assert!(assign_subsets(&train, &[0]).iter().all(|s| s.is_empty()));
    }
}
