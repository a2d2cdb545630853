//! The one reader of the crate's CSV data files: the demonstrations of `omnipilot record`
//! (`behavior::DemoTable`) and the data sets of `train ds` / `train ann` (`dataset`).
//!
//! The format: the first non-blank line is the header (column names, each named once);
//! every other non-blank line is a row with exactly as many fields; fields are separated
//! by commas, trimmed and stripped of one pair of surrounding double quotes (no quoted
//! commas: our files never hold text with commas). Blank lines are not rows; the reader
//! counts them as block separators (the gnuplot convention `dataset` uses for
//! trajectories). A numeric field is whatever Rust's `f64` parser accepts; anything else is
//! refused as `file:line: column `name`: "abc" is not a number`. Which fields may be
//! empty is the caller's choice: [`CsvReader::optional`] reads an empty field (and `NaN`,
//! what the recorder writes for a feature it did not see) as missing (NaN).
//!
//! Limits: at most [`MAX_CSV_BYTES`] (512 MiB, 80× the 6.5 MB of the 20 corridor episodes of
//! `make models`) and [`MAX_CSV_ROWS`] rows (1,000,000, 200× their 5,046; ≈ 28 h of
//! demonstration at the 10 Hz tick), so a wrong path cannot exhaust memory.

use std::path::Path;

use crate::model_file::{read_text_limited, ReadError};

/// Largest CSV file read (see the module doc).
pub const MAX_CSV_BYTES: u64 = 512 << 20;
/// Most data rows read (see the module doc).
pub const MAX_CSV_ROWS: usize = 1_000_000;

#[derive(Debug, thiserror::Error)]
pub enum CsvError {
    #[error(transparent)]
    Read(#[from] ReadError),
    #[error("{origin}: the file is empty (no header line)")]
    NoHeader { origin: String },
    #[error("{origin}: the header names column `{name}` twice")]
    DuplicateHeader { origin: String, name: String },
    #[error("{origin}: no column named {name:?}; the file has: {}", available.join(", "))]
    MissingColumn {
        origin: String,
        name: String,
        available: Vec<String>,
    },
    #[error("{origin}:{line}: {got} fields, the header has {expected}")]
    FieldCount {
        origin: String,
        line: usize,
        expected: usize,
        got: usize,
    },
    #[error("{origin}:{line}: column `{column}`: {value:?} is not a number")]
    NotANumber {
        origin: String,
        line: usize,
        column: String,
        value: String,
    },
    #[error("{origin}:{line}: column `{column}`: {value:?} is not a finite number")]
    NotFinite {
        origin: String,
        line: usize,
        column: String,
        value: String,
    },
    #[error(
        "{origin}:{line}: column `scenario`: {value:?} is not a scenario; allowed are corridor, open, cluttered or empty"
    )]
    NotAScenario {
        origin: String,
        line: usize,
        value: String,
    },
    #[error("{origin}: more than {max_rows} rows")]
    TooManyRows { origin: String, max_rows: usize },
    #[error("{origin}: no data rows")]
    NoRows { origin: String },
}

/// A cursor over the rows of CSV text: [`CsvReader::next_row`] advances, the accessors
/// read fields of the current row. Allocates one field list, reused for every row.
#[derive(Debug)]
pub struct CsvReader<'t> {
    origin: String,
    columns: Vec<String>,
    lines: std::iter::Enumerate<std::str::Lines<'t>>,
    fields: Vec<&'t str>,
    line: usize,
    block: usize,
    rows: usize,
    max_rows: usize,
}

/// One field: trimmed, one pair of surrounding quotes removed.
fn field(raw: &str) -> &str {
    let f = raw.trim();
    f.strip_prefix('"')
        .and_then(|g| g.strip_suffix('"'))
        .unwrap_or(f)
}

impl<'t> CsvReader<'t> {
    /// Reads the header of `text`; `origin` names the source in errors.
    pub fn new(text: &'t str, origin: &str) -> Result<Self, CsvError> {
        let mut lines = text.lines().enumerate();
        let header = lines
            .by_ref()
            .map(|(_, l)| l)
            .find(|l| !l.trim().is_empty())
            .ok_or_else(|| CsvError::NoHeader {
                origin: origin.to_string(),
            })?;
        let columns: Vec<String> = header.split(',').map(|f| field(f).to_string()).collect();
        for (i, name) in columns.iter().enumerate() {
            if columns[..i].contains(name) {
                return Err(CsvError::DuplicateHeader {
                    origin: origin.to_string(),
                    name: name.clone(),
                });
            }
        }
        Ok(Self {
            origin: origin.to_string(),
            fields: Vec::with_capacity(columns.len()),
            columns,
            lines,
            line: 0,
            block: 0,
            rows: 0,
            max_rows: MAX_CSV_ROWS,
        })
    }

    /// The same reader refusing more than `max_rows` rows.
    pub fn with_max_rows(mut self, max_rows: usize) -> Self {
        self.max_rows = max_rows;
        self
    }

    pub fn origin(&self) -> &str {
        &self.origin
    }

    pub fn columns(&self) -> &[String] {
        &self.columns
    }

    /// The index of column `name`, refused naming the columns the file has.
    pub fn column(&self, name: &str) -> Result<usize, CsvError> {
        self.columns
            .iter()
            .position(|c| c == name)
            .ok_or_else(|| CsvError::MissingColumn {
                origin: self.origin.clone(),
                name: name.to_string(),
                available: self.columns.clone(),
            })
    }

    /// Advances to the next row; `false` after the last one. A row with the wrong number of
    /// fields, or one past the row limit, is refused.
    pub fn next_row(&mut self) -> Result<bool, CsvError> {
        let mut blank = false;
        for (index, text) in self.lines.by_ref() {
            if text.trim().is_empty() {
                blank = true;
                continue;
            }
            if blank && self.rows > 0 {
                self.block += 1;
            }
            self.line = index + 1;
            self.rows += 1;
            if self.rows > self.max_rows {
                return Err(CsvError::TooManyRows {
                    origin: self.origin.clone(),
                    max_rows: self.max_rows,
                });
            }
            self.fields.clear();
            self.fields.extend(text.split(',').map(field));
            if self.fields.len() != self.columns.len() {
                return Err(CsvError::FieldCount {
                    origin: self.origin.clone(),
                    line: self.line,
                    expected: self.columns.len(),
                    got: self.fields.len(),
                });
            }
            return Ok(true);
        }
        Ok(false)
    }

    /// Rows read so far.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// The file line (1-based) of the current row.
    pub fn line(&self) -> usize {
        self.line
    }

    /// The block of the current row: 0, then one more after each run of blank lines.
    pub fn block(&self) -> usize {
        self.block
    }

    /// Field `column` of the current row as text.
    pub fn text(&self, column: usize) -> &'t str {
        self.fields[column]
    }

    /// Field `column` as a number (any `f64`, NaN and infinities included).
    pub fn number(&self, column: usize) -> Result<f64, CsvError> {
        let value = self.fields[column];
        value.parse::<f64>().map_err(|_| CsvError::NotANumber {
            origin: self.origin.clone(),
            line: self.line,
            column: self.columns[column].clone(),
            value: value.to_string(),
        })
    }

    /// Field `column` as a finite number.
    pub fn finite(&self, column: usize) -> Result<f64, CsvError> {
        let v = self.number(column)?;
        if v.is_finite() {
            Ok(v)
        } else {
            Err(CsvError::NotFinite {
                origin: self.origin.clone(),
                line: self.line,
                column: self.columns[column].clone(),
                value: self.fields[column].to_string(),
            })
        }
    }

    /// Field `column` as a number that may be missing: an empty field is NaN.
    pub fn optional(&self, column: usize) -> Result<f64, CsvError> {
        if self.fields[column].is_empty() {
            Ok(f64::NAN)
        } else {
            self.number(column)
        }
    }

    /// `NoRows` when the file had none (call after the last [`next_row`](Self::next_row)).
    pub fn require_rows(&self) -> Result<(), CsvError> {
        if self.rows == 0 {
            Err(CsvError::NoRows {
                origin: self.origin.clone(),
            })
        } else {
            Ok(())
        }
    }
}

/// The text of the CSV file `path` (at most [`MAX_CSV_BYTES`]).
pub fn read_csv_text(path: &Path) -> Result<String, CsvError> {
    Ok(read_text_limited(path, MAX_CSV_BYTES)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every row's (line, block, fields) of `text`.
    fn rows(text: &str) -> Result<Vec<(usize, usize, Vec<String>)>, CsvError> {
        let mut r = CsvReader::new(text, "t.csv")?;
        let mut out = Vec::new();
        while r.next_row()? {
            let n = r.columns().len();
            out.push((
                r.line(),
                r.block(),
                (0..n).map(|i| r.text(i).to_string()).collect(),
            ));
        }
        Ok(out)
    }

    #[test]
    fn reads_fields_lines_and_blocks() {
        let text = "\n a , \"b\" ,c\n1,2,3\n\n\n4, \"5\" ,\n6,7,8\n\n";
        let r = CsvReader::new(text, "t.csv").unwrap();
        assert_eq!(r.columns(), ["a", "b", "c"]);
        assert_eq!(r.column("c").unwrap(), 2);
        let got = rows(text).unwrap();
        let s = |v: &[&str]| v.iter().map(|x| x.to_string()).collect::<Vec<_>>();
        assert_eq!(
            got,
            vec![
                (3, 0, s(&["1", "2", "3"])),
                (6, 1, s(&["4", "5", ""])),
                (7, 1, s(&["6", "7", "8"])),
            ]
        );
    }

    #[test]
    fn numbers_missing_values_and_refusals() {
        let text = "name,x,y\na,1.5,\nb,NaN,-inf\nc,abc,2\n";
        let mut r = CsvReader::new(text, "d.csv").unwrap();
        assert!(r.next_row().unwrap());
        assert_eq!(r.text(0), "a");
        assert_eq!(r.number(1).unwrap(), 1.5);
        assert_eq!(r.finite(1).unwrap(), 1.5);
        assert!(r.optional(2).unwrap().is_nan());
        let e = r.number(2).unwrap_err();
        assert_eq!(e.to_string(), "d.csv:2: column `y`: \"\" is not a number");
        assert!(r.next_row().unwrap());
        assert!(r.optional(1).unwrap().is_nan());
        assert_eq!(r.number(2).unwrap(), f64::NEG_INFINITY);
        assert_eq!(
            r.finite(2).unwrap_err().to_string(),
            "d.csv:3: column `y`: \"-inf\" is not a finite number"
        );
        assert!(r.next_row().unwrap());
        let e = r.optional(1).unwrap_err();
        assert_eq!(
            e.to_string(),
            "d.csv:4: column `x`: \"abc\" is not a number"
        );
        assert!(matches!(e, CsvError::NotANumber { line: 4, .. }));
        assert!(!r.next_row().unwrap());
        assert!(r.require_rows().is_ok());
    }

    #[test]
    fn malformed_files_are_refused_with_the_file_and_line() {
        let msg = |text: &str| rows(text).unwrap_err().to_string();
        assert_eq!(msg(""), "t.csv: the file is empty (no header line)");
        assert_eq!(msg("\n  \n"), "t.csv: the file is empty (no header line)");
        assert_eq!(msg("a,b,a\n"), "t.csv: the header names column `a` twice");
        assert_eq!(msg("a,b\n1,2\n3\n"), "t.csv:3: 1 fields, the header has 2");
        assert_eq!(msg("a,b\n1,2,3\n"), "t.csv:2: 3 fields, the header has 2");
        let r = CsvReader::new("a,b\n", "t.csv").unwrap();
        assert_eq!(
            r.column("z").unwrap_err().to_string(),
            "t.csv: no column named \"z\"; the file has: a, b"
        );
        assert_eq!(
            r.require_rows().unwrap_err().to_string(),
            "t.csv: no data rows"
        );
        let mut r = CsvReader::new("a\n1\n2\n3\n", "t.csv")
            .unwrap()
            .with_max_rows(2);
        assert!(r.next_row().unwrap() && r.next_row().unwrap());
        assert_eq!(
            r.next_row().unwrap_err().to_string(),
            "t.csv: more than 2 rows"
        );
    }
}
