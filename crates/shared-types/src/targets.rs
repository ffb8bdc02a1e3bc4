//! The targets file: CSV `id,x_mm,y_mm,z_mm`, one target a row, visited in order.
//!
//! The frame (scanner or robot) is not in the file; the controller's
//! `--target-frame` says it. Errors name the file, line and column.

use std::io::Read;

use nalgebra::Point3;

use crate::lines::CsvLines;

/// Which frame a target's coordinates are in (`--target-frame`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum TargetFrame {
    /// Scanner coordinates (picked on an MR image).
    Scanner,
    /// The robot's own frame R.
    Robot,
}

impl TargetFrame {
    /// The name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            TargetFrame::Scanner => "scanner",
            TargetFrame::Robot => "robot",
        }
    }
}

/// One target.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TargetRow {
    /// The target's id.
    pub id: u32,
    /// The point (mm).
    pub point_mm: Point3<f64>,
}

/// What is wrong with a targets file.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{source_name}:{line}: {problem}")]
pub struct TargetsError {
    /// The file name.
    pub source_name: String,
    /// 1-based line.
    pub line: u64,
    /// What is wrong, naming the column where one is to blame.
    pub problem: String,
}

const HEADER: [&str; 4] = ["id", "x_mm", "y_mm", "z_mm"];

/// Reads a targets file; `source_name` names it in errors.
pub fn read_targets(reader: impl Read, source_name: &str) -> Result<Vec<TargetRow>, TargetsError> {
    let mut lines = CsvLines::new(reader);
    let fail = |line: u64, problem: String| TargetsError {
        source_name: source_name.to_string(),
        line,
        problem,
    };
    let unreadable = |lines: &CsvLines<_>, e: std::io::Error| {
        fail(lines.line_number(), format!("cannot read: {e}"))
    };
    let header = lines.next_cells().map_err(|e| unreadable(&lines, e))?;
    match header {
        Some(h) if h == HEADER => {}
        Some(h) => {
            return Err(fail(
                lines.line_number(),
                format!("header is `{}`, expected `id,x_mm,y_mm,z_mm`", h.join(",")),
            ));
        }
        None => {
            return Err(fail(
                1,
                "empty file; expected the header `id,x_mm,y_mm,z_mm`".into(),
            ));
        }
    }
    let mut targets = Vec::new();
    while let Some(cells) = lines.next_cells().map_err(|e| unreadable(&lines, e))? {
        let line = lines.line_number();
        if cells.len() != HEADER.len() {
            return Err(fail(
                line,
                format!("row has {} cells, the header has 4", cells.len()),
            ));
        }
        let id = cells[0].parse::<u32>().map_err(|_| {
            fail(
                line,
                format!("column `id`: `{}` is not a whole number ≥ 0", cells[0]),
            )
        })?;
        let mut xyz = [0.0; 3];
        for (i, v) in xyz.iter_mut().enumerate() {
            let text = &cells[i + 1];
            *v = text
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| {
                    fail(
                        line,
                        format!(
                            "column `{}`: `{text}` is not a finite number",
                            HEADER[i + 1]
                        ),
                    )
                })?;
        }
        if targets.iter().any(|t: &TargetRow| t.id == id) {
            return Err(fail(
                line,
                format!("column `id`: target {id} appears twice"),
            ));
        }
        targets.push(TargetRow {
            id,
            point_mm: Point3::from(xyz),
        });
    }
    Ok(targets)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn read(text: &str) -> Result<Vec<TargetRow>, TargetsError> {
        read_targets(text.as_bytes(), "targets.csv")
    }

    #[test]
    fn reads_targets_in_order() {
        let t = read("id,x_mm,y_mm,z_mm\n3,-40,0,50\n\n1,-30.5,8,45\n").unwrap();
        assert_eq!(t.iter().map(|t| t.id).collect::<Vec<_>>(), vec![3, 1]);
        assert_eq!(t[1].point_mm, Point3::new(-30.5, 8.0, 45.0));
    }

    #[test]
    fn errors_name_line_and_column() {
        assert_eq!(
            read("id,x_mm,y_mm,z_mm\n1,0,0,0\n2,0,nan,0\n")
                .unwrap_err()
                .to_string(),
            "targets.csv:3: column `y_mm`: `nan` is not a finite number"
        );
        assert_eq!(
            read("id,x,y,z\n").unwrap_err().to_string(),
            "targets.csv:1: header is `id,x,y,z`, expected `id,x_mm,y_mm,z_mm`"
        );
        assert_eq!(
            read("id,x_mm,y_mm,z_mm\n1,0,0,0\n1,1,1,1\n")
                .unwrap_err()
                .to_string(),
            "targets.csv:3: column `id`: target 1 appears twice"
        );
        assert!(
            read("id,x_mm,y_mm,z_mm\n1,0,0\n")
                .unwrap_err()
                .to_string()
                .contains("row has 3 cells")
        );
    }
}
