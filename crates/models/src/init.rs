//! Seeded parameter initialization with PyTorch's default distributions.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A seeded generator for initialization, flow times and noise.
pub struct InitRng(ChaCha8Rng);

impl InitRng {
    /// A generator from a seed.
    pub fn new(seed: u64) -> InitRng {
        InitRng(ChaCha8Rng::seed_from_u64(seed))
    }

    /// Fills with U(-bound, bound) (PyTorch's Linear default has bound 1/sqrt(fan_in)).
    pub fn uniform(&mut self, out: &mut [f32], bound: f32) {
        out.iter_mut().for_each(|v| *v = self.0.gen_range(-bound..bound));
    }

    /// One draw from U(0, 1).
    pub fn unit(&mut self) -> f32 {
        self.0.gen::<f32>()
    }

    /// One draw from `0..n`.
    pub fn below(&mut self, n: u32) -> u32 {
        self.0.gen_range(0..n.max(1))
    }

    /// Fills with N(0, std^2), by Box-Muller.
    pub fn normal(&mut self, out: &mut [f32], std: f32) {
        for pair in out.chunks_mut(2) {
            let u1: f64 = 1.0 - self.0.gen::<f64>();
            let u2: f64 = self.0.gen::<f64>();
            let r = (-2.0 * u1.ln()).sqrt();
            let t = std::f64::consts::TAU * u2;
            pair[0] = (r * t.cos()) as f32 * std;
            if pair.len() > 1 {
                pair[1] = (r * t.sin()) as f32 * std;
            }
        }
    }
}

/// The tensors one part of a model registered in a shared store: their entry indices and the
/// prefix they share (so a part initializes only its own tensors, by its own names).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ParamScope {
    entries: std::ops::Range<usize>,
    prefix: String,
}

impl ParamScope {
    /// Starts a scope at the store's next entry, under its current prefix.
    pub fn open(store: &wbwam_engine::params::ParamStore) -> ParamScope {
        let n = store.entries().len();
        ParamScope { entries: n..n, prefix: store.prefix().to_string() }
    }

    /// Ends the scope after the entries registered since [`Self::open`].
    pub fn close(mut self, store: &wbwam_engine::params::ParamStore) -> ParamScope {
        self.entries.end = store.entries().len();
        self
    }

    /// `(name without the prefix, entry)` of every tensor of the scope.
    pub fn entries(&self, store: &wbwam_engine::params::ParamStore) -> Vec<(String, wbwam_engine::params::ParamEntry)> {
        store.entries()[self.entries.clone()].iter().map(|e| (e.name[self.prefix.len()..].to_string(), e.clone())).collect()
    }

    /// The scope's scalars in the store's flat buffers (a part's own optimizer works on them).
    pub fn scalars(&self, store: &wbwam_engine::params::ParamStore) -> std::ops::Range<usize> {
        let e = &store.entries()[self.entries.clone()];
        e.first().map_or(0, |f| f.offset)..e.last().map_or(0, |l| l.offset + l.len)
    }

    /// The prefix of the scope's names.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }
}

/// PyTorch's default initialization of a scope: Linear U(+-1/sqrt(fan_in)) (bias with its
/// weight's fan-in), embeddings (`*_emb`) N(0, 0.02^2), modulation tables N(0, 1/D), norm
/// weights 1 and biases 0. Draws in registration order, so a seed gives one model.
pub fn torch_defaults(store: &mut wbwam_engine::params::ParamStore, scope: &ParamScope, dim: usize, seed: u64) {
    let mut rng = InitRng::new(seed);
    let entries = scope.entries(store);
    for (name, e) in &entries {
        let v = &mut store.data[e.offset..e.offset + e.len];
        if name.ends_with("modulation") {
            rng.normal(v, 1.0 / (dim as f32).sqrt());
        } else if name.ends_with("_emb") {
            rng.normal(v, 0.02);
        } else if name.contains("norm") {
            v.fill(if name.ends_with(".weight") { 1.0 } else { 0.0 });
        } else if name.ends_with(".weight") {
            rng.uniform(v, 1.0 / (e.shape[1] as f32).sqrt());
        } else {
            let w = entries.iter().find(|(n, _)| *n == name.replace(".bias", ".weight")).expect("a bias has a weight");
            rng.uniform(v, 1.0 / (w.1.shape[1] as f32).sqrt());
        }
    }
}
