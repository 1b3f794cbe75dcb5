//! Landmarks.
