//! act (being written).
