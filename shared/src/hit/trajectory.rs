//! Reading trajectories: the CSV format of `tandem track` and `tandem itvt`,
//! and of the trajectories the tree lab loads in the browser (one reader for
//! both, so that both accept and refuse the same files).
//!
//! Data flow: CSV text (any `Read`: a file on the server, bytes in the
//! browser) → [`TrajectoryReader`] → [`Row`]s → tracker.
//!
//! Columns are found by name in the header; other columns are ignored. Each
//! value must be a finite number, and `t` must strictly increase. Every
//! error names the file, the line, the column and what was expected.

use std::io::Read;

use nalgebra::Point3;

/// What a command needs from each row beyond `t` and the wrist.
#[derive(Debug, Clone, Copy, Default)]
pub struct Needs {
    pub end_effector: bool,
    pub force: bool,
}

/// One sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Row {
    /// The line in the file (1 is the header).
    pub line: u64,
    pub t: f64,
    pub wrist: Point3<f64>,
    pub end_effector: Option<Point3<f64>>,
    pub force_n: Option<f64>,
}

/// What is wrong with a trajectory; `name` names the input (a file's path).
#[derive(Debug, thiserror::Error)]
pub enum InputError {
    #[error("{name}: {message}")]
    Header { name: String, message: String },
    #[error("{name}:{line}: {message}")]
    Row { name: String, line: u64, message: String },
}

struct Columns {
    t: usize,
    wrist: [usize; 3],
    end_effector: Option<[usize; 3]>,
    force: Option<usize>,
}

/// Streams the rows of a trajectory file.
pub struct TrajectoryReader<R: Read> {
    source: String,
    csv: csv::Reader<R>,
    headers: csv::StringRecord,
    columns: Columns,
    record: csv::StringRecord,
    previous_t: Option<f64>,
}

impl<R: Read> TrajectoryReader<R> {
    /// Reads the header; `source` names the input in errors.
    pub fn new(source: &str, reader: R, needs: Needs) -> Result<Self, InputError> {
        let mut csv = csv::ReaderBuilder::new().trim(csv::Trim::All).comment(Some(b'#')).from_reader(reader);
        let header_error = |message: String| InputError::Header { name: source.to_owned(), message };
        let headers = csv.headers().map_err(|e| header_error(format!("cannot read the header: {e}")))?.clone();
        if headers.is_empty() || (headers.len() == 1 && headers[0].is_empty()) {
            return Err(header_error(format!(
                "the file is empty; expected a header line with {}",
                expected_columns(needs)
            )));
        }
        let find = |name: &str| -> Result<usize, InputError> {
            headers.iter().position(|h| h == name).ok_or_else(|| {
                header_error(format!(
                    "missing column '{name}'; expected {}, found {}",
                    expected_columns(needs),
                    headers.iter().collect::<Vec<_>>().join(",")
                ))
            })
        };
        let xyz = |prefix: &str| -> Result<[usize; 3], InputError> {
            Ok([find(&format!("{prefix}_x"))?, find(&format!("{prefix}_y"))?, find(&format!("{prefix}_z"))?])
        };
        let columns = Columns {
            t: find("t")?,
            wrist: xyz("wrist")?,
            end_effector: needs.end_effector.then(|| xyz("ee")).transpose()?,
            force: needs.force.then(|| find("force")).transpose()?,
        };
        Ok(TrajectoryReader {
            source: source.to_owned(),
            csv,
            headers,
            columns,
            record: csv::StringRecord::new(),
            previous_t: None,
        })
    }

    fn row_error(&self, line: u64, message: String) -> InputError {
        InputError::Row { name: self.source.clone(), line, message }
    }

    fn number(&self, line: u64, index: usize) -> Result<f64, InputError> {
        let name = &self.headers[index];
        let text = &self.record[index];
        match text.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            Ok(v) => Err(self.row_error(line, format!("column '{name}': {v} is not a finite number"))),
            Err(_) if text.is_empty() => {
                Err(self.row_error(line, format!("column '{name}' is empty; expected a number")))
            }
            Err(_) => Err(self.row_error(line, format!("column '{name}': '{text}' is not a number"))),
        }
    }

    fn point(&self, line: u64, [x, y, z]: [usize; 3]) -> Result<Point3<f64>, InputError> {
        Ok(Point3::new(self.number(line, x)?, self.number(line, y)?, self.number(line, z)?))
    }

    fn next_row(&mut self) -> Option<Result<Row, InputError>> {
        match self.csv.read_record(&mut self.record) {
            Ok(false) => return None,
            Ok(true) => {}
            Err(e) => {
                let line = e.position().map_or(0, |p| p.line());
                let message = match e.kind() {
                    csv::ErrorKind::UnequalLengths { expected_len, len, .. } => {
                        format!("expected {expected_len} fields like the header, found {len}")
                    }
                    _ => e.to_string(),
                };
                return Some(Err(self.row_error(line, message)));
            }
        }
        let line = self.record.position().map_or(0, |p| p.line());
        Some(self.parse_row(line))
    }

    fn parse_row(&mut self, line: u64) -> Result<Row, InputError> {
        let t = self.number(line, self.columns.t)?;
        if let Some(previous) = self.previous_t
            && t <= previous
        {
            return Err(self.row_error(
                line,
                format!("t = {t} is not after the previous row's t = {previous}; t must strictly increase"),
            ));
        }
        let row = Row {
            line,
            t,
            wrist: self.point(line, self.columns.wrist)?,
            end_effector: self.columns.end_effector.map(|c| self.point(line, c)).transpose()?,
            force_n: self.columns.force.map(|c| self.number(line, c)).transpose()?,
        };
        self.previous_t = Some(t);
        Ok(row)
    }
}

impl<R: Read> Iterator for TrajectoryReader<R> {
    type Item = Result<Row, InputError>;

    fn next(&mut self) -> Option<Self::Item> {
        self.next_row()
    }
}

fn expected_columns(needs: Needs) -> String {
    let mut columns = vec!["t", "wrist_x", "wrist_y", "wrist_z"];
    if needs.end_effector {
        columns.extend(["ee_x", "ee_y", "ee_z"]);
    }
    if needs.force {
        columns.push("force");
    }
    columns.join(",")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rows(text: &str, needs: Needs) -> Result<Vec<Row>, InputError> {
        TrajectoryReader::new("traj.csv", text.as_bytes(), needs)?.collect()
    }

    #[test]
    fn reads_columns_by_name_in_any_order() {
        let r = rows("extra,wrist_z,t,wrist_y,wrist_x\nq,3,0.5,2,1\n", Needs::default()).unwrap();
        assert_eq!(r[0].t, 0.5);
        assert_eq!(r[0].wrist, Point3::new(1.0, 2.0, 3.0));
        assert_eq!(r[0].line, 2);
    }

    #[test]
    fn errors_name_file_line_and_column() {
        let e = rows("t,wrist_x,wrist_y,wrist_z\n0,0,0,0\n1,abc,0,0\n", Needs::default()).unwrap_err();
        assert_eq!(e.to_string(), "traj.csv:3: column 'wrist_x': 'abc' is not a number");
        let e = rows("t,wrist_x,wrist_y,wrist_z\n0,NaN,0,0\n", Needs::default()).unwrap_err();
        assert_eq!(e.to_string(), "traj.csv:2: column 'wrist_x': NaN is not a finite number");
        let e = rows("t,wrist_x,wrist_y,wrist_z\n1,0,0,0\n0.5,0,0,0\n", Needs::default()).unwrap_err();
        assert!(e.to_string().starts_with("traj.csv:3: t = 0.5 is not after"), "{e}");
        let e = rows("t,wrist_x,wrist_y,wrist_z\n1,0,0\n", Needs::default()).unwrap_err();
        assert_eq!(e.to_string(), "traj.csv:2: expected 4 fields like the header, found 3");
    }

    #[test]
    fn missing_columns_say_what_was_expected() {
        let needs = Needs { end_effector: true, force: false };
        let e = rows("t,wrist_x,wrist_y,wrist_z\n", needs).unwrap_err().to_string();
        assert!(e.contains("missing column 'ee_x'") && e.contains("t,wrist_x,wrist_y,wrist_z,ee_x,ee_y,ee_z"), "{e}");
        let e = rows("", Needs::default()).unwrap_err().to_string();
        assert!(e.contains("empty"), "{e}");
    }
}
