//! Pictures of motion.
