//! Learning-rate schedule: linear warmup, then cosine decay with warm restarts.

/// The schedule of one run.
#[derive(Clone, Copy, Debug)]
pub struct Schedule {
    /// Peak learning rate.
    pub lr: f32,
    /// Warmup steps.
    pub warmup: u64,
    /// Cosine period after warmup.
    pub period: u64,
    /// Floor as a fraction of `lr`.
    pub min_ratio: f32,
}

impl Schedule {
    /// From the config: `warmup` as a fraction of `steps`; `period` 0 = the remaining steps.
    pub fn new(lr: f32, steps: u64, warmup: f64, period: u64, min_ratio: f32) -> Schedule {
        let warmup = (steps as f64 * warmup).round() as u64;
        let period = if period == 0 { steps.saturating_sub(warmup).max(1) } else { period };
        Schedule { lr, warmup, period, min_ratio }
    }

    /// Learning rate of step `step` (0-based).
    pub fn at(&self, step: u64) -> f32 {
        if step < self.warmup {
            return self.lr * (step + 1) as f32 / self.warmup as f32;
        }
        let phase = ((step - self.warmup) % self.period) as f64 / self.period as f64;
        let cos = 0.5 * (1.0 + (std::f64::consts::PI * phase).cos());
        self.lr * (self.min_ratio + (1.0 - self.min_ratio) * cos as f32)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn warmup_peak_and_restart() {
        let s = Schedule::new(1.0, 100, 0.1, 45, 0.0);
        assert_eq!(s.warmup, 10);
        assert!((s.at(0) - 0.1).abs() < 1e-6);
        assert_eq!(s.at(9), 1.0);
        assert_eq!(s.at(10), 1.0);
        assert!(s.at(54) < 0.01, "end of first period");
        assert_eq!(s.at(55), 1.0, "restart");
        let single = Schedule::new(1.0, 100, 0.05, 0, 0.1);
        assert!((single.at(99) - 0.1).abs() < 0.01);
    }
}
