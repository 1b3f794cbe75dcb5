//! The transfer pipeline.
