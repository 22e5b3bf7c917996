//! The per-robot adapter G_e: one robot joint-state frame (d_e floats) to one frame of the
//! unified 63-D motion space, the paper's three-layer MLP.
//!
//! ```text
//! x   (n, d_in)    z-scored joint state (the caller normalizes; see wbwam-adapter)
//! h1  (n, hidden)  = ReLU(input(x))           input  = Linear(d_in, hidden)   "net.0"
//! h2  (n, hidden)  = ReLU(middle(h1))         middle = Linear(hidden, hidden) "net.2"
//! y   (n, d_out)   = output(h2)               output = Linear(hidden, d_out)  "net.4"
//! ```
//!
//! `y` is the z-scored 63-D pose. The tensor names are those of a PyTorch
//! `self.net = nn.Sequential(Linear, ReLU, Linear, ReLU, Linear)`, so weights move between the two.

use serde::{Deserialize, Serialize};
use wbwam_engine::act::{relu_backward, relu_forward};
use wbwam_engine::linear::Linear;
use wbwam_engine::params::{Grads, ParamStore, ParamValues};

use crate::init::InitRng;

/// Sizes of an adapter.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AdapterConfig {
    /// Input width d_e: the robot's joint count (29 for the Unitree G1).
    pub d_in: usize,
    /// Width of both hidden layers (128 in the paper).
    pub hidden: usize,
    /// Output width: the 63-D motion space (21 joints x axis-angle).
    pub d_out: usize,
}

impl AdapterConfig {
    /// The paper's adapter for a robot with `d_in` joints: hidden 128, output 63.
    pub fn paper(d_in: usize) -> AdapterConfig {
        AdapterConfig { d_in, hidden: 128, d_out: 63 }
    }

    /// Number of trainable scalars.
    pub fn param_count(&self) -> usize {
        let lin = |i: usize, o: usize| i * o + o;
        lin(self.d_in, self.hidden) + lin(self.hidden, self.hidden) + lin(self.hidden, self.d_out)
    }
}

/// The adapter's layers (handles into a [`ParamStore`]).
#[derive(Clone, Debug)]
pub struct Adapter {
    /// Sizes.
    pub config: AdapterConfig,
    /// `Linear(d_in, hidden)`.
    input: Linear,
    /// `Linear(hidden, hidden)`.
    middle: Linear,
    /// `Linear(hidden, d_out)`.
    output: Linear,
}

/// Saved activations of a forward pass over `n` rows (reallocated when `n` changes).
#[derive(Clone, Debug, Default)]
pub struct AdapterActs {
    /// Rows of the last forward pass.
    n: usize,
    /// Input `(n, d_in)`, kept for the first layer's weight gradient.
    x: Vec<f32>,
    /// First pre-activation `(n, hidden)`.
    h1_pre: Vec<f32>,
    /// `ReLU(h1_pre)`.
    h1: Vec<f32>,
    /// Second pre-activation `(n, hidden)`.
    h2_pre: Vec<f32>,
    /// `ReLU(h2_pre)`.
    h2: Vec<f32>,
    /// Output `(n, d_out)`, normalized pose.
    pub y: Vec<f32>,
}

/// Gradient buffers reused across backward passes.
#[derive(Clone, Debug, Default)]
pub struct AdapterScratch {
    /// `dL/dh2 (n, hidden)`, then masked into `dL/dh2_pre`.
    d_h2: Vec<f32>,
    /// `dL/dh1 (n, hidden)`, then masked into `dL/dh1_pre`.
    d_h1: Vec<f32>,
}

impl Adapter {
    /// Registers the three layers under PyTorch `nn.Sequential` names (`net.0`, `net.2`, `net.4`).
    pub fn new(config: AdapterConfig, store: &mut ParamStore) -> Adapter {
        let c = config;
        let input = Linear::new(store, "net.0", c.d_in, c.hidden);
        let middle = Linear::new(store, "net.2", c.hidden, c.hidden);
        let output = Linear::new(store, "net.4", c.hidden, c.d_out);
        Adapter { config, input, middle, output }
    }

    /// PyTorch's `nn.Linear` default: weight and bias both U(-1/sqrt(fan_in), 1/sqrt(fan_in)).
    pub fn init(&self, store: &mut ParamStore, seed: u64) {
        let mut rng = InitRng::new(seed);
        for layer in [self.input, self.middle, self.output] {
            let bound = 1.0 / (layer.d_in as f32).sqrt();
            rng.uniform(store.get_mut(layer.weight), bound);
            rng.uniform(store.get_mut(layer.bias), bound);
        }
    }

    /// Forward over `n` rows of `x (n, d_in)`; the output lands in `a.y (n, d_out)`.
    pub fn forward(&self, p: ParamValues<'_>, x: &[f32], n: usize, a: &mut AdapterActs) {
        let c = self.config;
        assert_eq!(x.len(), n * c.d_in, "adapter input must be (n, d_in)");
        if a.n != n || a.y.len() != n * c.d_out {
            *a = AdapterActs {
                n,
                x: vec![0.0; n * c.d_in],
                h1_pre: vec![0.0; n * c.hidden],
                h1: vec![0.0; n * c.hidden],
                h2_pre: vec![0.0; n * c.hidden],
                h2: vec![0.0; n * c.hidden],
                y: vec![0.0; n * c.d_out],
            };
        }
        a.x.copy_from_slice(x);
        self.input.forward(p, &a.x, n, &mut a.h1_pre);
        relu_forward(&a.h1_pre, &mut a.h1);
        self.middle.forward(p, &a.h1, n, &mut a.h2_pre);
        relu_forward(&a.h2_pre, &mut a.h2);
        self.output.forward(p, &a.h2, n, &mut a.y);
    }

    /// Backward from `dy (n, d_out)` of the last [`Self::forward`], accumulating into the
    /// store's gradients. No gradient flows to the input (it is data).
    pub fn backward(&self, p: ParamValues<'_>, g: &mut Grads<'_>, a: &AdapterActs, dy: &[f32], s: &mut AdapterScratch) {
        let (n, h) = (a.n, self.config.hidden);
        assert_eq!(dy.len(), n * self.config.d_out, "dy must be (n, d_out) of the last forward");
        s.d_h2.resize(n * h, 0.0);
        s.d_h1.resize(n * h, 0.0);
        self.output.backward(p, g, &a.h2, n, dy, Some(&mut s.d_h2), false);
        relu_backward(&a.h2_pre, &mut s.d_h2);
        self.middle.backward(p, g, &a.h1, n, &s.d_h2, Some(&mut s.d_h1), false);
        relu_backward(&a.h1_pre, &mut s.d_h1);
        self.input.backward(p, g, &a.x, n, &s.d_h1, None, false);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flow::mse_with_grad;
    use wbwam_engine::optim::AdamW;

    fn small() -> (Adapter, ParamStore) {
        let mut store = ParamStore::new();
        let model = Adapter::new(AdapterConfig { d_in: 5, hidden: 16, d_out: 6 }, &mut store);
        model.init(&mut store, 3);
        (model, store)
    }

    #[test]
    fn shapes_names_and_init_bounds() {
        let mut store = ParamStore::new();
        let cfg = AdapterConfig::paper(29);
        let model = Adapter::new(cfg, &mut store);
        model.init(&mut store, 0);
        assert_eq!(store.len(), cfg.param_count());
        assert_eq!(cfg.param_count(), 29 * 128 + 128 + 128 * 128 + 128 + 128 * 63 + 63);
        let shapes: Vec<(String, Vec<usize>)> = store.entries().iter().map(|e| (e.name.clone(), e.shape.clone())).collect();
        assert_eq!(
            shapes,
            vec![
                ("net.0.weight".into(), vec![128, 29]),
                ("net.0.bias".into(), vec![128]),
                ("net.2.weight".into(), vec![128, 128]),
                ("net.2.bias".into(), vec![128]),
                ("net.4.weight".into(), vec![63, 128]),
                ("net.4.bias".into(), vec![63]),
            ]
        );
        let w0 = store.get(store.id("net.0.weight").unwrap());
        let b = 1.0 / 29f32.sqrt();
        assert!(w0.iter().all(|v| v.abs() <= b) && w0.iter().any(|v| v.abs() > 0.9 * b));
        let w2 = store.get(store.id("net.2.weight").unwrap());
        assert!(w2.iter().all(|v| v.abs() <= 1.0 / 128f32.sqrt()));
        let mut acts = AdapterActs::default();
        let x = vec![0.1f32; 7 * 29];
        model.forward(store.values(), &x, 7, &mut acts);
        assert_eq!(acts.y.len(), 7 * 63);
        assert!(acts.y.iter().all(|v| v.is_finite()));
        // Identical rows give identical outputs; a second call with another n reallocates.
        assert_eq!(acts.y[..63], acts.y[6 * 63..]);
        model.forward(store.values(), &x[..2 * 29], 2, &mut acts);
        assert_eq!(acts.y.len(), 2 * 63);
    }

    /// `L = sum(y * r)` for fixed `r`, so `dL/dy = r`; with the ReLU pattern (which
    /// pre-activations are positive), to tell when a difference quotient straddles a kink.
    fn probe_loss(model: &Adapter, store: &ParamStore, x: &[f32], n: usize, r: &[f32]) -> (f64, Vec<bool>) {
        let mut a = AdapterActs::default();
        model.forward(store.values(), x, n, &mut a);
        let pattern = a.h1_pre.iter().chain(&a.h2_pre).map(|&v| v > 0.0).collect();
        (a.y.iter().zip(r).map(|(&y, &r)| y as f64 * r as f64).sum(), pattern)
    }

    #[test]
    fn backward_matches_finite_differences() {
        let (model, mut store) = small();
        let n = 4;
        let mut rng = InitRng::new(11);
        let mut x = vec![0.0f32; n * 5];
        rng.normal(&mut x, 1.0);
        let mut r = vec![0.0f32; n * 6];
        rng.normal(&mut r, 1.0);
        let mut a = AdapterActs::default();
        model.forward(store.values(), &x, n, &mut a);
        store.zero_grad();
        let mut s = AdapterScratch::default();
        {
            let (p, mut g) = store.split();
            model.backward(p, &mut g, &a, &r, &mut s);
        }
        let analytic = store.grad.clone();
        let h = 1e-2f32;
        let (mut checked, mut kinks) = (0, 0);
        for (i, &g) in analytic.iter().enumerate() {
            let orig = store.data[i];
            store.data[i] = orig + h;
            let (lp, pp) = probe_loss(&model, &store, &x, n, &r);
            store.data[i] = orig - h;
            let (lm, pm) = probe_loss(&model, &store, &x, n, &r);
            store.data[i] = orig;
            if pp != pm {
                // A ReLU switched between the two probes: the quotient is not the derivative.
                kinks += 1;
                continue;
            }
            let fd = (lp - lm) / (2.0 * h as f64);
            let g = g as f64;
            assert!((fd - g).abs() <= 1e-3 + 1e-2 * g.abs(), "param {i}: analytic {g} vs fd {fd}");
            checked += 1;
        }
        assert!(kinks * 20 < checked, "{kinks} kinks straddled, {checked} compared");
        assert!(analytic.iter().filter(|g| g.abs() > 1e-6).count() > checked / 2, "most gradients are non-zero");
    }

    #[test]
    fn loss_falls_on_a_small_regression() {
        let (model, mut store) = small();
        // Targets: a fixed smooth function of the inputs.
        let n = 64;
        let mut rng = InitRng::new(5);
        let mut x = vec![0.0f32; n * 5];
        rng.normal(&mut x, 1.0);
        let target: Vec<f32> = (0..n)
            .flat_map(|i| {
                let row = &x[i * 5..(i + 1) * 5];
                (0..6).map(move |j| (row[j % 5] * (1.0 + j as f32 * 0.3)).sin() + 0.5 * row[(j + 2) % 5] * row[(j + 3) % 5])
            })
            .collect();
        let mut opt = AdamW::new(store.len(), 0.9, 0.999, 0.0);
        let (mut a, mut s) = (AdapterActs::default(), AdapterScratch::default());
        let mut dy = vec![0.0f32; n * 6];
        let mut losses = vec![];
        for _ in 0..400 {
            model.forward(store.values(), &x, n, &mut a);
            losses.push(mse_with_grad(&a.y, &target, &mut dy));
            store.zero_grad();
            let (p, mut g) = store.split();
            model.backward(p, &mut g, &a, &dy, &mut s);
            opt.update(&mut store.data, &store.grad, 1e-2);
        }
        let (first, last) = (losses[0], *losses.last().unwrap());
        assert!(last < 0.1 * first, "loss {first} -> {last}");
    }
}
