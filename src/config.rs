//! Behavior-set configuration.
