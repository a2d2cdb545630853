//! The demonstration data set of a behavior (SPEC §6, thesis §7.1): the CSV of
//! `omnipilot record` read into columns ([`DemoTable`], through the crate's one CSV reader:
//! an empty field or `NaN` is a missing value, any other non-number is refused with its
//! file, line and column), the behavior triplets x = (u, f₁, f₂) per tick with ẋ by central
//! differences within each contiguous stretch of a demonstration, mirrored
//! ([`triplet_dataset`]), the network's pairs of features and the command a reaction time
//! later ([`ann_dataset`]), and the thinning before training ([`thin`], [`drop_rest`]).

use std::collections::HashMap;
use std::path::Path;

use anyhow::{bail, Result};

use super::{BehaviorSpec, CommandVariable};
use crate::learn::csv::{read_csv_text, CsvError, CsvReader};
use crate::learn::dataset::Dataset;
use crate::scenario::Scenario;

/// Columns of the demonstration CSV that hold text (the demonstration id, the task name and
/// the scenario label); their cells in [`DemoTable::rows`] are NaN.
pub const TEXT_COLUMNS: [&str; 3] = ["demo", "task", "scenario"];

/// A demonstration CSV read into columns; missing values (empty or `NaN`) and the text
/// columns are NaN.
#[derive(Debug, Clone)]
pub struct DemoTable {
    /// The file (or the name given to [`DemoTable::parse`]).
    pub origin: String,
    pub columns: Vec<String>,
    index: HashMap<String, usize>,
    pub rows: Vec<Vec<f64>>,
    /// Demonstration id per row (`file#demo`).
    pub demo: Vec<String>,
    /// The world's scenario label at each row's pose (`scenario` column; `None` where it is
    /// empty or the file has no such column).
    pub scenario: Vec<Option<Scenario>>,
}

impl DemoTable {
    /// Reads `path` (at most `csv::MAX_CSV_BYTES` and `csv::MAX_CSV_ROWS`).
    pub fn read(path: &Path) -> Result<Self, CsvError> {
        let text = read_csv_text(path)?;
        Self::parse(&text, &path.display().to_string())
    }

    /// Parses CSV text; `origin` names the source in errors and demonstration ids.
    pub fn parse(text: &str, origin: &str) -> Result<Self, CsvError> {
        let mut csv = CsvReader::new(text, origin)?;
        let demo_col = csv.column("demo")?;
        let scenario_col = csv.columns().iter().position(|c| c == "scenario");
        let is_text: Vec<bool> = csv
            .columns()
            .iter()
            .map(|c| TEXT_COLUMNS.contains(&c.as_str()))
            .collect();
        let mut rows = Vec::new();
        let mut demo = Vec::new();
        let mut scenario = Vec::new();
        while csv.next_row()? {
            demo.push(format!("{origin}#{}", csv.text(demo_col)));
            let label = scenario_col.map_or("", |c| csv.text(c));
            scenario.push(match label {
                "" => None,
                name => Some(
                    Scenario::from_name(name).ok_or_else(|| CsvError::NotAScenario {
                        origin: origin.to_string(),
                        line: csv.line(),
                        value: name.to_string(),
                    })?,
                ),
            });
            let row = is_text
                .iter()
                .enumerate()
                .map(|(i, &text)| if text { Ok(f64::NAN) } else { csv.optional(i) })
                .collect::<Result<Vec<f64>, CsvError>>()?;
            rows.push(row);
        }
        csv.require_rows()?;
        let columns = csv.columns().to_vec();
        let index = columns
            .iter()
            .cloned()
            .enumerate()
            .map(|(i, c)| (c, i))
            .collect();
        Ok(Self {
            origin: origin.to_string(),
            columns,
            index,
            rows,
            demo,
            scenario,
        })
    }

    /// The rows for which `keep(table, row index)` holds, in order (the stretches of a
    /// demonstration break where rows are dropped, as at a gap in time).
    pub fn filter_rows(&self, keep: impl Fn(&DemoTable, usize) -> bool) -> DemoTable {
        let kept: Vec<usize> = (0..self.rows.len()).filter(|&i| keep(self, i)).collect();
        DemoTable {
            origin: self.origin.clone(),
            columns: self.columns.clone(),
            index: self.index.clone(),
            rows: kept.iter().map(|&i| self.rows[i].clone()).collect(),
            demo: kept.iter().map(|&i| self.demo[i].clone()).collect(),
            scenario: kept.iter().map(|&i| self.scenario[i]).collect(),
        }
    }

    /// Sets column `name` to `values` (one per row), appending it when the table has no
    /// such column: e.g. the principal components of the recorded floor masks.
    pub fn set_column(&mut self, name: &str, values: &[f64]) -> Result<()> {
        if values.len() != self.rows.len() {
            bail!(
                "{}: column {name} has {} values for {} rows",
                self.origin,
                values.len(),
                self.rows.len()
            );
        }
        let c = match self.index.get(name) {
            Some(&c) => c,
            None => {
                let c = self.columns.len();
                self.columns.push(name.to_string());
                self.index.insert(name.to_string(), c);
                self.rows.iter_mut().for_each(|r| r.push(f64::NAN));
                c
            }
        };
        for (r, &v) in self.rows.iter_mut().zip(values) {
            r[c] = v;
        }
        Ok(())
    }

    /// The index of column `name`, refused naming the columns the file has.
    pub fn column(&self, name: &str) -> Result<usize, CsvError> {
        self.index
            .get(name)
            .copied()
            .ok_or_else(|| CsvError::MissingColumn {
                origin: self.origin.clone(),
                name: name.to_string(),
                available: self.columns.clone(),
            })
    }
}

/// The triplet data set of `spec` from `tables`: states (u, f₁, f₂) — (u, f₁, …, f_n) for a
/// spec with n inputs, e.g. a scenario model's candidates —, velocities by central
/// differences, one group per contiguous stretch of a demonstration (and per mirror; only a
/// two-input spec is mirrored).
pub fn triplet_dataset(tables: &[DemoTable], spec: &BehaviorSpec) -> Result<Dataset> {
    if spec.mirror.is_some() && spec.inputs.len() != 2 {
        bail!(
            "mirroring needs the two inputs of a triplet; the spec has {:?}",
            spec.inputs
        );
    }
    let mut states = Vec::new();
    let mut velocities = Vec::new();
    let mut groups = Vec::new();
    let mut labels = Vec::new();
    for table in tables {
        let t_col = table.column("t_s")?;
        let v_col = table.column("v_m_s")?;
        let w_col = table.column("w_rad_s")?;
        let in_cols: Vec<usize> = spec
            .inputs
            .iter()
            .map(|n| table.column(n))
            .collect::<Result<_, _>>()?;
        let req = spec
            .require
            .as_deref()
            .map(|n| table.column(n))
            .transpose()?;
        // Stretches: same demo, usable rows, consecutive ticks.
        let mut stretches: Vec<Vec<usize>> = Vec::new();
        let mut last: Option<(usize, f64)> = None;
        for (i, row) in table.rows.iter().enumerate() {
            let usable = req.is_none_or(|c| row[c] == 1.0)
                && in_cols.iter().all(|&c| row[c].is_finite())
                && row[w_col].is_finite()
                && (spec.command == CommandVariable::Omega || row[v_col] >= 0.05);
            if !usable {
                last = None;
                continue;
            }
            let continues = matches!(last, Some((j, t)) if table.demo[j] == table.demo[i] && row[t_col] - t < 0.15 + 1e-9 && row[t_col] > t);
            if !continues {
                stretches.push(Vec::new());
            }
            stretches.last_mut().expect("pushed").push(i);
            last = Some((i, row[t_col]));
        }
        for stretch in stretches.iter().filter(|s| s.len() >= 3) {
            let mirrors: &[Option<[f64; 2]>] = match &spec.mirror {
                Some(m) => &[None, Some(*m)],
                None => &[None],
            };
            for mirror in mirrors {
                let g = labels.len();
                labels.push(format!(
                    "{}{}",
                    table.demo[stretch[0]],
                    if mirror.is_some() { " (mirrored)" } else { "" }
                ));
                let (sign, signs) = match mirror {
                    Some(m) => (-1.0, &m[..]),
                    None => (1.0, &[][..]),
                };
                let x_of = |i: usize| -> Vec<f64> {
                    let r = &table.rows[i];
                    let u = match spec.command {
                        CommandVariable::Omega => r[w_col],
                        CommandVariable::Curvature => r[w_col] / r[v_col],
                    };
                    std::iter::once(sign * u)
                        .chain(
                            in_cols
                                .iter()
                                .enumerate()
                                .map(|(j, &c)| signs.get(j).unwrap_or(&1.0) * r[c]),
                        )
                        .collect()
                };
                for k in 1..stretch.len() - 1 {
                    let (a, b, c) = (stretch[k - 1], stretch[k], stretch[k + 1]);
                    let dt = table.rows[c][t_col] - table.rows[a][t_col];
                    let (xa, xb, xc) = (x_of(a), x_of(b), x_of(c));
                    states.extend_from_slice(&xb);
                    for d in 0..xb.len() {
                        velocities.push((xc[d] - xa[d]) / dt);
                    }
                    groups.push(g);
                }
            }
        }
    }
    if groups.is_empty() {
        bail!(
            "no usable rows for the {} behavior (inputs {:?})",
            spec.task,
            spec.inputs
        );
    }
    let mut state_names = vec![spec.command.state_name().to_string()];
    state_names.extend(spec.inputs.iter().cloned());
    Ok(Dataset {
        velocity_names: state_names.iter().map(|n| format!("d_{n}")).collect(),
        state_names,
        states,
        velocities,
        groups,
        group_labels: labels,
    })
}

/// Every `stride`-th row of `data` (groups and labels kept).
pub fn thin(data: &Dataset, stride: usize) -> Dataset {
    let keep: Vec<usize> = (0..data.len()).step_by(stride.max(1)).collect();
    data.select_rows(&keep)
}

/// A triplet is "at rest" when every coordinate is within this fraction of its standard
/// deviation over the data set.
pub const REST_FRACTION_OF_STD: f64 = 0.1;
/// Of the points at rest only every this-many-th is kept.
pub const REST_KEEP_EVERY: usize = 10;

/// Drops most points at rest: a demonstration that has converged sits at the attractor for
/// the rest of its time, and left in, those points make EM spend its components on the
/// noise around the origin instead of on the motion toward it (measured on the corridor
/// demonstrations: 4 of 6 components at the origin with no coupling of ω̇ to α and β).
pub fn drop_rest(data: &Dataset) -> Dataset {
    let d = data.state_names.len();
    let n = data.len() as f64;
    let std: Vec<f64> = (0..d)
        .map(|j| {
            let m = data.states.iter().skip(j).step_by(d).sum::<f64>() / n;
            (data
                .states
                .iter()
                .skip(j)
                .step_by(d)
                .map(|v| (v - m).powi(2))
                .sum::<f64>()
                / n)
                .sqrt()
        })
        .collect();
    let mut rest_seen = 0usize;
    let keep: Vec<usize> = (0..data.len())
        .filter(|&i| {
            let x = data.state(i);
            let at_rest = x
                .iter()
                .zip(&std)
                .all(|(v, s)| v.abs() < REST_FRACTION_OF_STD * s);
            if at_rest {
                rest_seen += 1;
                rest_seen % REST_KEEP_EVERY == 1
            } else {
                true
            }
        })
        .collect();
    data.select_rows(&keep)
}

/// Below these the demonstrated command is "standing still": |v| in m/s, |ω| in rad/s.
pub const STANDING_V_M_S: f64 = 1e-3;
pub const STANDING_W_RAD_S: f64 = 1e-3;

/// `table` without the ticks where the teacher stands still (v and ω both zero): once a
/// homing demonstration has arrived, the features it goes on perceiving are the
/// perception's noise at the goal (±1.7° of αg, βg in the demonstrations of `make models`,
/// truth within 0.005°), not states the teacher acts on. Left in, those ticks (964 of
/// 9000) taught the dynamical system that nothing near the goal needs correcting: its
/// dominant component there had ω̇ ≈ −0.23 ω − 0.001 αg − 0.001 βg, and its
/// approaches in the training room kept a βg of ±2° from 1.4 m to the goal.
pub fn drop_standing(table: &DemoTable) -> Result<DemoTable> {
    let v = table.column("v_m_s")?;
    let w = table.column("w_rad_s")?;
    Ok(table.filter_rows(|t, i| {
        let r = &t.rows[i];
        !(r[v].abs() < STANDING_V_M_S && r[w].abs() < STANDING_W_RAD_S)
    }))
}

/// The network's data set from the triplets: inputs (f₁, f₂) of one tick, output the u
/// demonstrated `reaction_rows` ticks later in the same stretch (rows without a later tick
/// are left out), the same groups.
pub fn ann_dataset(triplets: &Dataset, reaction_rows: usize) -> Dataset {
    let rows = triplets.len();
    let (mut inputs, mut outputs) = (Vec::with_capacity(2 * rows), Vec::with_capacity(rows));
    let mut groups = Vec::with_capacity(rows);
    for i in 0..rows {
        let j = i + reaction_rows;
        if j >= rows || triplets.groups[j] != triplets.groups[i] {
            continue;
        }
        inputs.extend_from_slice(&triplets.state(i)[1..]);
        outputs.push(triplets.state(j)[0]);
        groups.push(triplets.groups[i]);
    }
    Dataset {
        state_names: triplets.state_names[1..].to_vec(),
        velocity_names: triplets.state_names[..1].to_vec(),
        states: inputs,
        velocities: outputs,
        groups,
        group_labels: triplets.group_labels.clone(),
    }
}

/// The median tick period of the demonstrations (s).
pub fn median_tick_s(tables: &[DemoTable]) -> Result<f64> {
    let mut dts = Vec::new();
    for t in tables {
        let c = t.column("t_s")?;
        for w in t.rows.windows(2) {
            let dt = w[1][c] - w[0][c];
            if dt > 0.0 && dt.is_finite() {
                dts.push(dt);
            }
        }
    }
    if dts.is_empty() {
        bail!("the demonstrations have no two consecutive ticks");
    }
    dts.sort_by(f64::total_cmp);
    Ok(dts[dts.len() / 2])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_demonstration_csv_reads_with_missing_values_and_text_columns() {
        let csv = "demo,task,t_s,v_m_s,truth_offset_m,alpha_rad\n\
                   0,corridor,0.0,0.25,,NaN\n\
                   0,corridor,0.1,0.3,0.5,-0.125\n\
                   \n\
                   1,corridor,0.0,-1e-3,-0.25,inf\n";
        let t = DemoTable::parse(csv, "d.csv").unwrap();
        assert_eq!(t.demo, ["d.csv#0", "d.csv#0", "d.csv#1"]);
        assert_eq!(t.origin, "d.csv");
        let (task, v, truth, alpha) = (
            t.column("task").unwrap(),
            t.column("v_m_s").unwrap(),
            t.column("truth_offset_m").unwrap(),
            t.column("alpha_rad").unwrap(),
        );
        assert!(t.rows.iter().all(|r| r[task].is_nan()));
        assert_eq!(
            t.rows.iter().map(|r| r[v]).collect::<Vec<_>>(),
            [0.25, 0.3, -1e-3]
        );
        assert!(t.rows[0][truth].is_nan() && t.rows[0][alpha].is_nan());
        assert_eq!((t.rows[1][truth], t.rows[1][alpha]), (0.5, -0.125));
        assert_eq!(t.rows[2][alpha], f64::INFINITY);
        assert_eq!(
            t.column("beta_rad").unwrap_err().to_string(),
            "d.csv: no column named \"beta_rad\"; the file has: demo, task, t_s, v_m_s, truth_offset_m, alpha_rad"
        );
    }

    #[test]
    fn a_demonstration_csv_with_text_in_a_numeric_column_is_refused() {
        let refused = |csv: &str| DemoTable::parse(csv, "d.csv").unwrap_err().to_string();
        assert_eq!(
            refused("demo,t_s,v_m_s\n0,0.0,0.2\n0,0.1,abc\n"),
            "d.csv:3: column `v_m_s`: \"abc\" is not a number"
        );
        assert_eq!(
            refused("demo,t_s\n0,0.0\n0,0.1,9\n"),
            "d.csv:3: 3 fields, the header has 2"
        );
        assert_eq!(refused("demo,t_s\n"), "d.csv: no data rows");
        assert!(refused("t_s\n0.1\n").starts_with("d.csv: no column named \"demo\""));
    }

    /// The reaction shift pairs each tick's inputs with the u `reaction_rows` later in the
    /// same group and drops the rows without one.
    #[test]
    fn ann_dataset_pairs_features_with_the_later_command() {
        let triplets = Dataset {
            state_names: vec!["omega_rad_s".into(), "a".into(), "b".into()],
            velocity_names: vec!["d_omega".into(), "d_a".into(), "d_b".into()],
            // group 0: rows 0..3, group 1: rows 3..5; u = 10·row, inputs (row, −row).
            states: (0..5)
                .flat_map(|i| [10.0 * i as f64, i as f64, -(i as f64)])
                .collect(),
            velocities: vec![0.0; 15],
            groups: vec![0, 0, 0, 1, 1],
            group_labels: vec!["g0".into(), "g1".into()],
        };
        let d = ann_dataset(&triplets, 1);
        assert_eq!(d.state_names, ["a", "b"]);
        assert_eq!(d.velocity_names, ["omega_rad_s"]);
        assert_eq!(d.groups, [0, 0, 1]);
        assert_eq!(d.states, [0.0, 0.0, 1.0, -1.0, 3.0, -3.0]);
        assert_eq!(d.velocities, [10.0, 20.0, 40.0]);
    }

    /// Only the ticks where both v and ω are below the thresholds go; a tick turning in
    /// place (v 0, ω not) or creeping (v 2 mm/s) stays.
    #[test]
    fn drop_standing_removes_only_the_ticks_standing_still() {
        let csv = "demo,t_s,v_m_s,w_rad_s\n\
                   0,0.0,0.2,0.1\n\
                   0,0.1,0.0,0.3\n\
                   0,0.2,0.002,0.0\n\
                   0,0.3,0.0,0.0\n\
                   0,0.4,-0.0005,0.0009\n\
                   1,0.0,0.1,-0.2\n";
        let t = DemoTable::parse(csv, "d.csv").unwrap();
        let kept = drop_standing(&t).unwrap();
        let time = kept.column("t_s").unwrap();
        assert_eq!(
            kept.rows.iter().map(|r| r[time]).collect::<Vec<_>>(),
            [0.0, 0.1, 0.2, 0.0]
        );
        assert_eq!(kept.demo, ["d.csv#0", "d.csv#0", "d.csv#0", "d.csv#1"]);
        let no_command = DemoTable::parse("demo,t_s,v_m_s\n0,0.0,0.1\n", "e.csv").unwrap();
        assert!(drop_standing(&no_command)
            .unwrap_err()
            .to_string()
            .contains("w_rad_s"));
    }
}
