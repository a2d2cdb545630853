//! The scenario classes of the thesis's first matching level (§5.1): a corridor (C), an open
//! room (O) and a cluttered space (L). One enum for the world labels (`sim::world`), the
//! training data (`omnipilot record --task scenario`), the classifiers (`learn::classify`),
//! the run-time percept and the evaluation, so the three names are spelt one way everywhere.

use std::fmt;

/// A scenario class; `scenario as usize` is its class index (0, 1, 2).
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Hash,
    PartialOrd,
    Ord,
    clap::ValueEnum,
    serde::Serialize,
    serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum Scenario {
    /// A pathway bounded by two walls (free width ≤ 3.2 m).
    Corridor,
    /// A room or hall with few, isolated obstacles.
    Open,
    /// A space with many obstacles close together.
    Cluttered,
}

impl Scenario {
    /// Every class in index order.
    pub const ALL: [Scenario; 3] = [Scenario::Corridor, Scenario::Open, Scenario::Cluttered];
    /// Number of classes.
    pub const COUNT: usize = 3;

    pub fn name(self) -> &'static str {
        match self {
            Scenario::Corridor => "corridor",
            Scenario::Open => "open",
            Scenario::Cluttered => "cluttered",
        }
    }

    /// The class of index `i`, if any.
    pub fn from_index(i: usize) -> Option<Scenario> {
        Scenario::ALL.get(i).copied()
    }

    /// The class named `name` (one of `corridor`, `open`, `cluttered`).
    pub fn from_name(name: &str) -> Option<Scenario> {
        Scenario::ALL.into_iter().find(|s| s.name() == name)
    }
}

impl fmt::Display for Scenario {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_and_indices_round_trip() {
        for (i, s) in Scenario::ALL.into_iter().enumerate() {
            assert_eq!(s as usize, i);
            assert_eq!(Scenario::from_index(i), Some(s));
            assert_eq!(Scenario::from_name(s.name()), Some(s));
            assert_eq!(serde_json::to_string(&s).unwrap(), format!("\"{s}\""));
        }
        assert_eq!(Scenario::from_name("hall"), None);
        assert_eq!(Scenario::from_index(3), None);
    }
}
