//! Demonstration data sets from CSV (read by `csv`, the crate's one CSV reader): a header
//! line names the columns; the caller selects the state columns, the velocity columns and
//! optionally a group column (trajectory id) by name. Every selected state and velocity
//! field must be a finite number.
//!
//! Grouping rule: with a group column, rows with the same value belong to the same
//! trajectory (wherever they are in the file); without one, blank lines separate
//! trajectories (the gnuplot convention), and a file without blank lines is one trajectory.
//! Group ids are numbered 0.. in order of first appearance. Missing columns are reported by
//! name together with the columns the file has.

use std::path::Path;

use super::csv::{read_csv_text, CsvError, CsvReader};

#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error(transparent)]
    Csv(#[from] CsvError),
    #[error("column {name:?} is selected twice")]
    DuplicateSelection { name: String },
    #[error("select at least one state column and one velocity column")]
    NoColumns,
}

/// Selected columns of a demonstration file, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Dataset {
    pub state_names: Vec<String>,
    pub velocity_names: Vec<String>,
    /// N × state_names.len().
    pub states: Vec<f64>,
    /// N × velocity_names.len().
    pub velocities: Vec<f64>,
    /// Trajectory id per row, 0-based.
    pub groups: Vec<usize>,
    /// The group column's value (or "block i") per id.
    pub group_labels: Vec<String>,
}

impl Dataset {
    pub fn len(&self) -> usize {
        self.groups.len()
    }

    pub fn is_empty(&self) -> bool {
        self.groups.is_empty()
    }

    pub fn state(&self, row: usize) -> &[f64] {
        let d = self.state_names.len();
        &self.states[row * d..(row + 1) * d]
    }

    /// State column `c` over every row.
    pub fn state_column(&self, c: usize) -> Vec<f64> {
        let d = self.state_names.len();
        self.states.iter().skip(c).step_by(d).copied().collect()
    }

    /// The rows `keep` (in that order) as a new data set with the same columns and groups.
    pub fn select_rows(&self, keep: &[usize]) -> Dataset {
        let (d, dv) = (self.state_names.len(), self.velocity_names.len());
        Dataset {
            state_names: self.state_names.clone(),
            velocity_names: self.velocity_names.clone(),
            states: keep
                .iter()
                .flat_map(|&i| self.states[i * d..(i + 1) * d].iter().cloned())
                .collect(),
            velocities: keep
                .iter()
                .flat_map(|&i| self.velocities[i * dv..(i + 1) * dv].iter().cloned())
                .collect(),
            groups: keep.iter().map(|&i| self.groups[i]).collect(),
            group_labels: self.group_labels.clone(),
        }
    }

    pub fn n_groups(&self) -> usize {
        self.group_labels.len()
    }
}

/// Reads `path` (see the module rules; at most `csv::MAX_CSV_BYTES`).
pub fn read_csv(
    path: &Path,
    state: &[String],
    velocity: &[String],
    group: Option<&str>,
) -> Result<Dataset, DatasetError> {
    let text = read_csv_text(path)?;
    parse_csv(&text, &path.display().to_string(), state, velocity, group)
}

/// Parses CSV text (see the module rules); `origin` names the source in errors.
pub fn parse_csv(
    text: &str,
    origin: &str,
    state: &[String],
    velocity: &[String],
    group: Option<&str>,
) -> Result<Dataset, DatasetError> {
    if state.is_empty() || velocity.is_empty() {
        return Err(DatasetError::NoColumns);
    }
    let mut csv = CsvReader::new(text, origin)?;
    let mut selected: Vec<&str> = Vec::new();
    for name in state
        .iter()
        .chain(velocity)
        .map(|s| s.as_str())
        .chain(group)
    {
        if selected.contains(&name) {
            return Err(DatasetError::DuplicateSelection {
                name: name.to_string(),
            });
        }
        selected.push(name);
    }
    let state_idx = state
        .iter()
        .map(|n| csv.column(n))
        .collect::<Result<Vec<_>, _>>()?;
    let velocity_idx = velocity
        .iter()
        .map(|n| csv.column(n))
        .collect::<Result<Vec<_>, _>>()?;
    let group_idx = group.map(|g| csv.column(g)).transpose()?;
    let mut data = Dataset {
        state_names: state.to_vec(),
        velocity_names: velocity.to_vec(),
        states: Vec::new(),
        velocities: Vec::new(),
        groups: Vec::new(),
        group_labels: Vec::new(),
    };
    while csv.next_row()? {
        for &i in &state_idx {
            data.states.push(csv.finite(i)?);
        }
        for &i in &velocity_idx {
            data.velocities.push(csv.finite(i)?);
        }
        let label = match group_idx {
            Some(i) => csv.text(i).to_string(),
            None => format!("block {}", csv.block()),
        };
        let id = match data.group_labels.iter().position(|l| *l == label) {
            Some(id) => id,
            None => {
                data.group_labels.push(label);
                data.group_labels.len() - 1
            }
        };
        data.groups.push(id);
    }
    csv.require_rows()?;
    Ok(data)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(v: &[&str]) -> Vec<String> {
        v.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn selects_columns_and_groups_by_value() {
        let text = "t,x,y,vx,vy,traj\n0,1,2,-1,-2,a\n1,0.5,1,-0.5,-1,a\n0,3,4,-3,-4,b\n2,0.25,0.5,-0.25,-0.5,a\n";
        let d = parse_csv(
            text,
            "d.csv",
            &names(&["x", "y"]),
            &names(&["vx", "vy"]),
            Some("traj"),
        )
        .unwrap();
        assert_eq!(d.states, vec![1.0, 2.0, 0.5, 1.0, 3.0, 4.0, 0.25, 0.5]);
        assert_eq!(
            d.velocities,
            vec![-1.0, -2.0, -0.5, -1.0, -3.0, -4.0, -0.25, -0.5]
        );
        assert_eq!(d.groups, vec![0, 0, 1, 0]);
        assert_eq!(d.group_labels, names(&["a", "b"]));
    }

    #[test]
    fn blank_lines_separate_trajectories_without_group_column() {
        let text = "x,vx\n1,-1\n0.5,-0.5\n\n\n2,-2\n1,-1\n\n3,-3\n";
        let d = parse_csv(text, "d.csv", &names(&["x"]), &names(&["vx"]), None).unwrap();
        assert_eq!(d.groups, vec![0, 0, 1, 1, 2]);
        let one = parse_csv(
            "x,vx\n1,-1\n2,-2\n",
            "d.csv",
            &names(&["x"]),
            &names(&["vx"]),
            None,
        )
        .unwrap();
        assert_eq!(one.groups, vec![0, 0]);
    }

    #[test]
    fn errors_name_the_problem() {
        let text = "x,vx,id\n1,-1,0\n";
        let e = parse_csv(text, "d.csv", &names(&["x", "z"]), &names(&["vx"]), None).unwrap_err();
        assert_eq!(
            e.to_string(),
            "d.csv: no column named \"z\"; the file has: x, vx, id"
        );
        let e = parse_csv(
            "x,vx\n1,oops\n",
            "d.csv",
            &names(&["x"]),
            &names(&["vx"]),
            None,
        )
        .unwrap_err();
        assert_eq!(
            e.to_string(),
            "d.csv:2: column `vx`: \"oops\" is not a number"
        );
        let e = parse_csv(
            "x,vx\n1,NaN\n",
            "d.csv",
            &names(&["x"]),
            &names(&["vx"]),
            None,
        )
        .unwrap_err();
        assert!(
            matches!(e, DatasetError::Csv(CsvError::NotFinite { line: 2, .. })),
            "{e}"
        );
        let e =
            parse_csv("x,vx\n1,\n", "d.csv", &names(&["x"]), &names(&["vx"]), None).unwrap_err();
        assert_eq!(e.to_string(), "d.csv:2: column `vx`: \"\" is not a number");
        let e = parse_csv("x,vx\n1\n", "d.csv", &names(&["x"]), &names(&["vx"]), None).unwrap_err();
        assert_eq!(e.to_string(), "d.csv:2: 1 fields, the header has 2");
        let e = parse_csv("x,vx\n", "d.csv", &names(&["x"]), &names(&["vx"]), None).unwrap_err();
        assert!(
            matches!(e, DatasetError::Csv(CsvError::NoRows { .. })),
            "{e}"
        );
        let e = parse_csv(text, "d.csv", &names(&["x"]), &names(&["x"]), None).unwrap_err();
        assert!(
            matches!(&e, DatasetError::DuplicateSelection { name } if name == "x"),
            "{e}"
        );
    }
}
