//! The motion history a policy sees: the last [`HISTORY`] states of an episode at the control rate.

/// States in a motion history: the last 16 control steps (about 0.53 s at 30 Hz), Stage II's window.
pub const HISTORY: usize = 16;

/// The last [`HISTORY`] states of an episode, oldest first, newest last, one per control step (30 Hz in
/// the G1 suite). It owns the rule: [`reset`](Self::reset) at the start of an episode fills every row
/// with the first state, [`push`](Self::push) after each control step drops the oldest row, so after
/// `k < HISTORY` pushes the oldest `HISTORY - k` rows still hold the first state.
/// Values are float32, the precision the policy and the wire use.
#[derive(Debug, Clone, PartialEq)]
pub struct StateHistory {
    /// Values per state.
    dim: usize,
    /// (HISTORY, dim) row-major, oldest row first.
    values: Vec<f32>,
}

impl StateHistory {
    /// The history at the start of an episode: `first_state` repeated [`HISTORY`] times.
    pub fn new(first_state: &[f32]) -> Self {
        Self { dim: first_state.len(), values: first_state.repeat(HISTORY) }
    }

    /// Starts a new episode: every row becomes `first_state` (whose length becomes the state dimension).
    pub fn reset(&mut self, first_state: &[f32]) {
        self.dim = first_state.len();
        self.values.clear();
        for _ in 0..HISTORY {
            self.values.extend_from_slice(first_state);
        }
    }

    /// Records the state of the next control step as the newest row, dropping the oldest. Panics unless
    /// `state.len()` is the dimension of the episode's first state.
    pub fn push(&mut self, state: &[f32]) {
        assert_eq!(state.len(), self.dim, "state of {} values pushed onto a history of {}-value states", state.len(), self.dim);
        self.values.copy_within(self.dim.., 0);
        let newest = (HISTORY - 1) * self.dim;
        self.values[newest..].copy_from_slice(state);
    }

    /// Values per state.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Row `i` (0 the oldest, `HISTORY - 1` the newest); panics if `i >= HISTORY`.
    pub fn row(&self, i: usize) -> &[f32] {
        assert!(i < HISTORY, "history row {i} out of range: {HISTORY} rows");
        &self.values[i * self.dim..(i + 1) * self.dim]
    }

    /// The newest state (the last one pushed, or the first state right after a reset).
    pub fn newest(&self) -> &[f32] {
        self.row(HISTORY - 1)
    }

    /// The [`HISTORY`] rows, oldest first.
    pub fn rows(&self) -> impl ExactSizeIterator<Item = &[f32]> + '_ {
        (0..HISTORY).map(|i| self.row(i))
    }

    /// All values, row-major (HISTORY, dim), oldest row first: the layout of the wire's array.
    pub fn values(&self) -> &[f32] {
        &self.values
    }

    /// The rows as owned vectors, oldest first (the form of [`crate::Observation::state_history`]).
    pub fn to_rows(&self) -> Vec<Vec<f32>> {
        self.rows().map(<[f32]>::to_vec).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A distinct 3-value state per step `t`.
    fn state(t: usize) -> Vec<f32> {
        vec![t as f32, -(t as f32) * 0.5, 100.0 + t as f32]
    }

    #[test]
    fn reset_repeats_the_first_state() {
        let h = StateHistory::new(&state(7));
        assert_eq!(h.dim(), 3);
        assert_eq!(h.rows().len(), HISTORY);
        assert!(h.rows().all(|r| r == state(7)), "{h:?}");
        assert_eq!(h.newest(), &state(7)[..]);
        assert_eq!(h.values(), &state(7).repeat(HISTORY)[..]);
        assert_eq!(h.to_rows(), vec![state(7); HISTORY]);
    }

    #[test]
    fn after_k_pushes_the_window_is_the_last_16_states_in_order() {
        // States 0 (the reset), 1, 2, ...: after k pushes row i holds state max(0, k - 15 + i).
        let mut h = StateHistory::new(&state(0));
        for k in 1..=40 {
            h.push(&state(k));
            let expected: Vec<Vec<f32>> = (0..HISTORY).map(|i| state((k + i).saturating_sub(HISTORY - 1))).collect();
            assert_eq!(h.to_rows(), expected, "after {k} pushes");
            assert_eq!(h.newest(), &state(k)[..]);
        }
        // k = 3 spelled out: 12 copies of the first state, then states 1, 2, 3.
        let mut h = StateHistory::new(&state(0));
        (1..=3).for_each(|t| h.push(&state(t)));
        assert!(h.rows().take(13).all(|r| r == state(0)));
        assert_eq!((h.row(13), h.row(14), h.row(15)), (&state(1)[..], &state(2)[..], &state(3)[..]));
        // Exactly 15 pushes: the first state is the oldest row, once.
        let mut h = StateHistory::new(&state(0));
        (1..=15).for_each(|t| h.push(&state(t)));
        assert_eq!(h.to_rows(), (0..16).map(state).collect::<Vec<_>>());
    }

    #[test]
    fn reset_forgets_the_previous_episode() {
        let mut h = StateHistory::new(&state(0));
        (1..=20).for_each(|t| h.push(&state(t)));
        h.reset(&[5.0, 6.0]);
        assert_eq!((h.dim(), h.to_rows()), (2, vec![vec![5.0, 6.0]; HISTORY]));
        h.push(&[7.0, 8.0]);
        assert_eq!((h.row(14), h.newest()), (&[5.0, 6.0][..], &[7.0, 8.0][..]));
    }

    #[test]
    #[should_panic(expected = "state of 2 values pushed onto a history of 3-value states")]
    fn a_state_of_another_dimension_is_refused() {
        StateHistory::new(&state(0)).push(&[1.0, 2.0]);
    }
}
