//! Demonstration data sets from CSV: a header line names the columns; the caller selects the
//! state columns, the velocity columns and optionally a group column (trajectory id) by
//! name.
//!
//! Grouping rule: with a group column, rows with the same value belong to the same
//! trajectory (wherever they are in the file); without one, blank lines separate
//! trajectories (the gnuplot convention), and a file without blank lines is one trajectory.
//! Group ids are numbered 0.. in order of first appearance. Missing columns are reported by
//! name together with the columns the file has.

use std::path::Path;

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum DatasetError {
    #[error("cannot read {path}: {message}")]
    Io { path: String, message: String },
    #[error("the file is empty (no header line)")]
    NoHeader,
    #[error("no column named {name:?}; the file has: {}", available.join(", "))]
    MissingColumn {
        name: String,
        available: Vec<String>,
    },
    #[error("column {name:?} is selected twice")]
    DuplicateSelection { name: String },
    #[error("the header names column {name:?} twice")]
    DuplicateHeader { name: String },
    #[error("line {line}: {got} fields, the header has {expected}")]
    FieldCount {
        line: usize,
        expected: usize,
        got: usize,
    },
    #[error("line {line}, column {column:?}: {value:?} is not a finite number")]
    Number {
        line: usize,
        column: String,
        value: String,
    },
    #[error("no data rows")]
    NoRows,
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

    pub fn n_groups(&self) -> usize {
        self.group_labels.len()
    }
}

/// Reads `path` (see the module rules).
pub fn read_csv(
    path: &Path,
    state: &[String],
    velocity: &[String],
    group: Option<&str>,
) -> Result<Dataset, DatasetError> {
    let text = std::fs::read_to_string(path).map_err(|e| DatasetError::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    })?;
    parse_csv(&text, state, velocity, group)
}

fn split_fields(line: &str) -> Vec<&str> {
    line.split(',')
        .map(|f| f.trim().trim_matches('"'))
        .collect()
}

/// Parses CSV text (see the module rules).
pub fn parse_csv(
    text: &str,
    state: &[String],
    velocity: &[String],
    group: Option<&str>,
) -> Result<Dataset, DatasetError> {
    if state.is_empty() || velocity.is_empty() {
        return Err(DatasetError::NoColumns);
    }
    let mut lines = text.lines().enumerate();
    let header = loop {
        match lines.next() {
            None => return Err(DatasetError::NoHeader),
            Some((_, l)) if l.trim().is_empty() => continue,
            Some((_, l)) => break split_fields(l),
        }
    };
    let available: Vec<String> = header.iter().map(|s| s.to_string()).collect();
    for (i, name) in available.iter().enumerate() {
        if available[..i].contains(name) {
            return Err(DatasetError::DuplicateHeader { name: name.clone() });
        }
    }
    let find = |name: &str| {
        available
            .iter()
            .position(|h| h == name)
            .ok_or_else(|| DatasetError::MissingColumn {
                name: name.to_string(),
                available: available.clone(),
            })
    };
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
        .map(|n| find(n))
        .collect::<Result<Vec<_>, _>>()?;
    let velocity_idx = velocity
        .iter()
        .map(|n| find(n))
        .collect::<Result<Vec<_>, _>>()?;
    let group_idx = group.map(find).transpose()?;
    let mut data = Dataset {
        state_names: state.to_vec(),
        velocity_names: velocity.to_vec(),
        states: Vec::new(),
        velocities: Vec::new(),
        groups: Vec::new(),
        group_labels: Vec::new(),
    };
    let mut block = 0usize;
    let mut block_has_rows = false;
    for (line_no, line) in lines {
        let line_no = line_no + 1;
        if line.trim().is_empty() {
            if block_has_rows {
                block += 1;
                block_has_rows = false;
            }
            continue;
        }
        let fields = split_fields(line);
        if fields.len() != available.len() {
            return Err(DatasetError::FieldCount {
                line: line_no,
                expected: available.len(),
                got: fields.len(),
            });
        }
        let number = |i: usize| -> Result<f64, DatasetError> {
            fields[i]
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| DatasetError::Number {
                    line: line_no,
                    column: available[i].clone(),
                    value: fields[i].to_string(),
                })
        };
        for &i in &state_idx {
            data.states.push(number(i)?);
        }
        for &i in &velocity_idx {
            data.velocities.push(number(i)?);
        }
        let label = match group_idx {
            Some(i) => fields[i].to_string(),
            None => format!("block {block}"),
        };
        let id = match data.group_labels.iter().position(|l| *l == label) {
            Some(id) => id,
            None => {
                data.group_labels.push(label);
                data.group_labels.len() - 1
            }
        };
        data.groups.push(id);
        block_has_rows = true;
    }
    if data.groups.is_empty() {
        return Err(DatasetError::NoRows);
    }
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
        let d = parse_csv(text, &names(&["x"]), &names(&["vx"]), None).unwrap();
        assert_eq!(d.groups, vec![0, 0, 1, 1, 2]);
        let one = parse_csv("x,vx\n1,-1\n2,-2\n", &names(&["x"]), &names(&["vx"]), None).unwrap();
        assert_eq!(one.groups, vec![0, 0]);
    }

    #[test]
    fn errors_name_the_problem() {
        let text = "x,vx,id\n1,-1,0\n";
        let e = parse_csv(text, &names(&["x", "z"]), &names(&["vx"]), None).unwrap_err();
        assert_eq!(
            e.to_string(),
            "no column named \"z\"; the file has: x, vx, id"
        );
        let e = parse_csv("x,vx\n1,oops\n", &names(&["x"]), &names(&["vx"]), None).unwrap_err();
        assert_eq!(
            e,
            DatasetError::Number {
                line: 2,
                column: "vx".into(),
                value: "oops".into()
            }
        );
        let e = parse_csv("x,vx\n1,NaN\n", &names(&["x"]), &names(&["vx"]), None).unwrap_err();
        assert!(matches!(e, DatasetError::Number { line: 2, .. }));
        let e = parse_csv("x,vx\n1\n", &names(&["x"]), &names(&["vx"]), None).unwrap_err();
        assert_eq!(
            e,
            DatasetError::FieldCount {
                line: 2,
                expected: 2,
                got: 1
            }
        );
        assert_eq!(
            parse_csv("x,vx\n", &names(&["x"]), &names(&["vx"]), None).unwrap_err(),
            DatasetError::NoRows
        );
        assert_eq!(
            parse_csv(text, &names(&["x"]), &names(&["x"]), None).unwrap_err(),
            DatasetError::DuplicateSelection { name: "x".into() }
        );
    }
}
