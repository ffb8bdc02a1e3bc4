//! The joint-state file: what the drives' encoders read, as CSV with a header
//! row, recorded and replayed beside a feed file.
//!
//! Columns, in any order: `seq,t_ns,translation_mm,rotation_deg,insertion_mm`.
//! All five must be there; an empty joint cell is a joint whose encoder was
//! not read in that row. It is plain numeric CSV, read like the feed file
//! (see [`crate::feed`]), and every bad row is an error naming the source,
//! the line and the column.
//! The writer prints [`FEED_DECIMALS`] decimals, so a written file reads
//! back and writes again to the same bytes.

use std::io::{Read, Write};

use crate::feed::{FEED_DECIMALS, FeedError, FeedProblem};
use crate::lines::CsvLines;
use shared_types::wire::JointState;

/// The columns, in the order the writer puts them.
pub const JOINT_COLUMNS: [&str; 5] = [
    "seq",
    "t_ns",
    "translation_mm",
    "rotation_deg",
    "insertion_mm",
];

/// One row: an encoder reading at `t_ns`. Rotation is in radians here and in
/// degrees in the file.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointRow {
    /// Sequence number at the source.
    pub seq: u64,
    /// When the encoders were read (ns; any monotonic base in a file).
    pub t_ns: u64,
    /// Translation (mm), rotation (rad), insertion (mm); `None` not read.
    pub joints: [Option<f64>; 3],
}

impl JointRow {
    /// The row of a wire reading (its source time): the drives' own
    /// encoders, before any transmission the drive host applied, so a
    /// recording calibrates the drives whatever the run was given.
    pub fn from_wire(s: &JointState) -> Self {
        Self {
            seq: s.seq,
            t_ns: s.source_t_ns,
            joints: [
                s.actuator_joint(0),
                s.actuator_joint(1),
                s.actuator_joint(2),
            ],
        }
    }

    /// The wire reading of this row, acquired at `acquired_ns`.
    pub fn to_wire(&self, acquired_ns: u64) -> JointState {
        let mut state = JointState::new(self.seq, acquired_ns, [0.0; 3]);
        state.source_t_ns = self.t_ns;
        state.known_mask = 0;
        for (i, v) in self.joints.iter().enumerate() {
            if let Some(v) = v {
                state.joints[i] = *v;
                state.known_mask |= 1 << i;
            }
        }
        state.actuator_joints = state.joints;
        state
    }
}

/// Reads a whole joint-state file, or the first error; `source_name` names
/// it in every error.
pub fn read_joints(reader: impl Read, source_name: &str) -> Result<Vec<JointRow>, FeedError> {
    let mut lines = CsvLines::new(reader);
    let fail = |lines: &CsvLines<_>, column: Option<&str>, problem| FeedError {
        source_name: source_name.to_string(),
        line: lines.line_number().max(1),
        column: column.map(str::to_string),
        problem,
    };
    let unreadable = |e: std::io::Error| FeedProblem::Unreadable(e.to_string());
    let header = match lines.next_cells() {
        Ok(Some(h)) => h,
        Ok(None) => return Err(fail(&lines, None, FeedProblem::NoHeader)),
        Err(e) => return Err(fail(&lines, None, unreadable(e))),
    };
    let mut index = [usize::MAX; 5];
    for (i, name) in header.iter().enumerate() {
        let Some(k) = JOINT_COLUMNS.iter().position(|c| c == name) else {
            return Err(fail(&lines, Some(name), FeedProblem::UnknownColumn));
        };
        if index[k] != usize::MAX {
            return Err(fail(&lines, Some(name), FeedProblem::DuplicateColumn));
        }
        index[k] = i;
    }
    if let Some(k) = index.iter().position(|&i| i == usize::MAX) {
        return Err(fail(
            &lines,
            Some(JOINT_COLUMNS[k]),
            FeedProblem::MissingColumn,
        ));
    }
    let mut rows = Vec::new();
    loop {
        let cells = match lines.next_cells() {
            Ok(Some(c)) => c,
            Ok(None) => return Ok(rows),
            Err(e) => return Err(fail(&lines, None, unreadable(e))),
        };
        if cells.len() != header.len() {
            return Err(fail(
                &lines,
                None,
                FeedProblem::FieldCount {
                    expected: header.len() as u64,
                    found: cells.len() as u64,
                },
            ));
        }
        let bad = |k: usize, expected| {
            fail(
                &lines,
                Some(JOINT_COLUMNS[k]),
                FeedProblem::BadValue {
                    value: cells[index[k]].clone(),
                    expected,
                },
            )
        };
        let whole = |k: usize| {
            let text = &cells[index[k]];
            if text.is_empty() {
                return Err(fail(&lines, Some(JOINT_COLUMNS[k]), FeedProblem::EmptyCell));
            }
            text.parse::<u64>()
                .map_err(|_| bad(k, "a whole number ≥ 0"))
        };
        let value = |k: usize| {
            let text = &cells[index[k]];
            if text.is_empty() {
                return Ok(None);
            }
            text.parse::<f64>()
                .map(Some)
                .map_err(|_| bad(k, "a number"))
        };
        rows.push(JointRow {
            seq: whole(0)?,
            t_ns: whole(1)?,
            joints: [value(2)?, value(3)?.map(f64::to_radians), value(4)?],
        });
    }
}

/// Reads the joint-state file at `path`; errors name the path.
pub fn read_joints_file(path: &std::path::Path) -> Result<Vec<JointRow>, FeedError> {
    let (file, name) = crate::feed::open_named(path)?;
    read_joints(file, &name)
}

/// Writes `rows` to a new joint-state file at `path`.
pub fn write_joints_file(path: &std::path::Path, rows: &[JointRow]) -> std::io::Result<()> {
    let file = std::fs::File::create(path)?;
    let mut writer = JointsWriter::new(std::io::BufWriter::new(file))?;
    for row in rows {
        writer.write(row)?;
    }
    writer.finish()?;
    Ok(())
}

/// Writes joint-state rows as CSV.
pub struct JointsWriter<W: Write> {
    out: W,
}

impl<W: Write> JointsWriter<W> {
    /// Writes the header.
    pub fn new(mut out: W) -> std::io::Result<Self> {
        writeln!(out, "{}", JOINT_COLUMNS.join(","))?;
        Ok(Self { out })
    }

    /// Writes one row.
    pub fn write(&mut self, row: &JointRow) -> std::io::Result<()> {
        let cell = |v: Option<f64>| v.map_or(String::new(), |v| format!("{v:.FEED_DECIMALS$}"));
        writeln!(
            self.out,
            "{},{},{},{},{}",
            row.seq,
            row.t_ns,
            cell(row.joints[0]),
            cell(row.joints[1].map(f64::to_degrees)),
            cell(row.joints[2])
        )
    }

    /// Flushes and returns the writer.
    pub fn finish(mut self) -> std::io::Result<W> {
        self.out.flush()?;
        Ok(self.out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn err(text: &str) -> String {
        read_joints(text.as_bytes(), "j.csv")
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn rows_read_back_what_was_written_and_write_again_the_same() {
        let rows = [
            JointRow {
                seq: 0,
                t_ns: 1_000,
                joints: [Some(1.5), Some(0.25f64.to_radians()), Some(40.0)],
            },
            JointRow {
                seq: 1,
                t_ns: 2_000,
                joints: [Some(-2.0), None, Some(41.25)],
            },
        ];
        let mut w = JointsWriter::new(Vec::new()).unwrap();
        for r in &rows {
            w.write(r).unwrap();
        }
        let text = w.finish().unwrap();
        let back = read_joints(text.as_slice(), "j.csv").unwrap();
        assert_eq!(back.len(), 2);
        assert_eq!(back[1], rows[1]);
        assert!((back[0].joints[1].unwrap() - rows[0].joints[1].unwrap()).abs() < 1e-9);
        let mut again = JointsWriter::new(Vec::new()).unwrap();
        for r in &back {
            again.write(r).unwrap();
        }
        assert_eq!(again.finish().unwrap(), text);
        let wire = back[1].to_wire(77);
        assert_eq!((wire.acquired_ns, wire.source_t_ns), (77, 2_000));
        assert_eq!(JointRow::from_wire(&wire), back[1]);
        // A reading the drive host put in joint space is recorded as its
        // encoders read.
        let mut joints = wire;
        joints.joints = [9.0, 9.0, 9.0];
        joints.drive_flags |= JointState::TRANSMITTED;
        assert_eq!(JointRow::from_wire(&joints), back[1]);
    }

    #[test]
    fn bad_rows_name_the_file_the_line_and_the_column() {
        let head = "seq,t_ns,translation_mm,rotation_deg,insertion_mm\n";
        assert_eq!(
            err(&format!("{head}0,10,1,2,3\n\n1,20,1,x,3\n")),
            "j.csv:4: column `rotation_deg`: `x` is not a number"
        );
        assert_eq!(
            err(&format!("{head}0,,1,2,3\n")),
            "j.csv:2: column `t_ns`: empty cell where a value is required"
        );
        assert_eq!(
            err(&format!("{head}0,10,1,2\n")),
            "j.csv:2: row has 4 cells, the header has 5"
        );
        assert!(err("seq,t_ns,translation_mm,rotation_deg\n").contains("`insertion_mm`"));
        assert!(err("seq,t_ns,translation_mm,rotation_deg,insertion_mm,m1_x\n").contains("`m1_x`"));
        assert!(err("").contains("no header"));
    }
}
