//! The motion corpus.
