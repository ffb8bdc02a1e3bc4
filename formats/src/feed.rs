//! The feed file (design §7): marker samples as CSV with a header row.
//!
//! Columns, in any order after the header is read (the writer uses this one):
//! `seq,t_ns`, then `m1_x,m1_y,m1_z … mN_x,mN_y,mN_z` (3 ≤ N ≤ 8, numbered
//! without gaps), optionally `tip_x,tip_y,tip_z`, and optionally any of
//! `translation_mm,rotation_deg,insertion_mm`. An empty marker triple is a marker
//! not seen in that sample; an empty tip triple, no tip reading; an empty joint
//! cell, a joint value not known. Lines starting with `#` are comments.
//!
//! Decisions a reader of a file may need:
//! - Every unknown column, half-empty triple, unparsable number or short row is
//!   an error naming the source, the line and the column; nothing is skipped.
//! - `NaN` and `inf` parse, because a tracker can emit them and the pipeline must
//!   see, refuse and count them rather than lose them in the reader.
//! - The writer prints lengths and angles with [`FEED_DECIMALS`] decimals
//!   (1 nm, 1 µ°), far below tracker noise. That makes a written file a fixed
//!   point: reading it and writing it again gives the same bytes, even though
//!   rotation is held in radians in between.

use std::collections::HashMap;
use std::fmt;
use std::io::{Read, Write};

use nalgebra::Point3;

use crate::lines::CsvLines;
use shared_types::wire::{MarkerSample, TooManyMarkers};
use shared_types::{MAX_MARKERS, MIN_MARKERS};

/// Decimals the writer prints for every length (mm) and angle (degrees).
pub const FEED_DECIMALS: usize = 6;

/// Joint values recorded with a sample, each where known.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RecordedJoints {
    /// Translation along the axis (mm).
    pub translation_mm: Option<f64>,
    /// Rotation about the axis (rad; degrees in the file).
    pub rotation_rad: Option<f64>,
    /// Needle insertion (mm).
    pub insertion_mm: Option<f64>,
}

/// One row of a feed file.
#[derive(Debug, Clone, PartialEq)]
pub struct FeedSample {
    /// Sequence number of the sample at its source.
    pub seq: u64,
    /// Acquisition time (ns, `CLOCK_MONOTONIC` when live; any monotonic base in a file).
    pub t_ns: u64,
    /// Marker positions in scanner coordinates (mm); `None` is a marker not seen.
    pub markers: Vec<Option<Point3<f64>>>,
    /// Needle tip seen on an image, in scanner coordinates (mm), if any.
    pub tip: Option<Point3<f64>>,
    /// Joint values at this sample, where known.
    pub joints: RecordedJoints,
}

impl FeedSample {
    /// This row as a wire sample, acquired at `acquired_ns` (its `t_ns` is the
    /// wire's source time).
    pub fn to_wire(&self, acquired_ns: u64) -> Result<MarkerSample, TooManyMarkers> {
        let j = &self.joints;
        MarkerSample::new(
            self.seq,
            self.t_ns,
            acquired_ns,
            &self.markers,
            self.tip,
            [j.translation_mm, j.rotation_rad, j.insertion_mm],
        )
    }

    /// The row a wire sample records as (`t_ns` is the source time).
    pub fn from_wire(sample: &MarkerSample) -> Self {
        let [translation_mm, rotation_rad, insertion_mm] = sample.recorded_joints();
        FeedSample {
            seq: sample.seq,
            t_ns: sample.source_t_ns,
            markers: sample.markers().collect(),
            tip: sample.tip(),
            joints: RecordedJoints {
                translation_mm,
                rotation_rad,
                insertion_mm,
            },
        }
    }
}

/// Which columns a feed file has.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FeedLayout {
    marker_count: usize,
    /// Whether the `tip_x,tip_y,tip_z` columns are present.
    pub tip: bool,
    /// Whether the `translation_mm` column is present.
    pub translation: bool,
    /// Whether the `rotation_deg` column is present.
    pub rotation: bool,
    /// Whether the `insertion_mm` column is present.
    pub insertion: bool,
}

impl FeedLayout {
    /// A layout with `marker_count` markers and no optional columns.
    pub fn new(marker_count: usize) -> Result<Self, FeedProblem> {
        if !(MIN_MARKERS..=MAX_MARKERS).contains(&marker_count) {
            return Err(FeedProblem::MarkerCount(marker_count));
        }
        Ok(Self {
            marker_count,
            tip: false,
            translation: false,
            rotation: false,
            insertion: false,
        })
    }

    /// This layout with every joint column.
    pub fn with_joints(self) -> Self {
        Self {
            translation: true,
            rotation: true,
            insertion: true,
            ..self
        }
    }

    /// This layout with the tip columns.
    pub fn with_tip(self) -> Self {
        Self { tip: true, ..self }
    }

    /// Number of markers per sample.
    pub fn marker_count(&self) -> usize {
        self.marker_count
    }

    /// The header row, in the writer's column order.
    pub fn header(&self) -> Vec<String> {
        let mut h = vec!["seq".to_string(), "t_ns".to_string()];
        for i in 1..=self.marker_count {
            h.extend(["x", "y", "z"].map(|a| format!("m{i}_{a}")));
        }
        if self.tip {
            h.extend(["tip_x", "tip_y", "tip_z"].map(String::from));
        }
        for (present, name) in [
            (self.translation, "translation_mm"),
            (self.rotation, "rotation_deg"),
            (self.insertion, "insertion_mm"),
        ] {
            if present {
                h.push(name.to_string());
            }
        }
        h
    }
}

/// What is wrong in a feed file, without where (see [`FeedError`]).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FeedProblem {
    /// The file has no header row.
    #[error("no header row (expected `seq,t_ns,m1_x,…`)")]
    NoHeader,
    /// A header names a column this format does not have.
    #[error(
        "unknown column (expected seq, t_ns, mK_x/y/z, tip_x/y/z, translation_mm, rotation_deg or insertion_mm)"
    )]
    UnknownColumn,
    /// A column appears twice.
    #[error("column appears twice")]
    DuplicateColumn,
    /// A required column is absent.
    #[error("required column is missing")]
    MissingColumn,
    /// Markers are not numbered 1…N with all three coordinates each.
    #[error("marker columns must be m1…mN with _x, _y and _z each ({0})")]
    MarkerColumns(String),
    /// The number of markers is outside 3…16.
    #[error("{0} markers; a feed has between 3 and 8")]
    MarkerCount(usize),
    /// A row has the wrong number of cells.
    #[error("row has {found} cells, the header has {expected}")]
    FieldCount {
        /// Cells in the header.
        expected: u64,
        /// Cells in this row.
        found: u64,
    },
    /// A cell that must hold a value is empty.
    #[error("empty cell where a value is required")]
    EmptyCell,
    /// A cell that does not parse as what its column holds.
    #[error("`{value}` is not {expected}")]
    BadValue {
        /// The cell's text.
        value: String,
        /// What the column holds.
        expected: &'static str,
    },
    /// Some but not all of a triple's cells are empty.
    #[error(
        "empty while other coordinates of `{group}` are given; leave all three empty for a point not seen"
    )]
    PartialPoint {
        /// The marker or tip, e.g. `m2` or `tip`.
        group: String,
    },
    /// The file could not be read (I/O error, or not UTF-8 text).
    #[error("cannot read: {0}")]
    Unreadable(String),
}

/// A feed file error: the source, the line and column, and what is wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub struct FeedError {
    /// The file (or stream) name the reader was given.
    pub source_name: String,
    /// 1-based line number in the file (0 when not known).
    pub line: u64,
    /// The column's header name, where one column is to blame.
    pub column: Option<String>,
    /// What is wrong.
    pub problem: FeedProblem,
}

impl fmt::Display for FeedError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}:{}: ", self.source_name, self.line)?;
        if let Some(c) = &self.column {
            write!(f, "column `{c}`: ")?;
        }
        write!(f, "{}", self.problem)
    }
}

/// Column indices of a parsed header.
#[derive(Debug, Clone)]
struct Columns {
    seq: usize,
    t_ns: usize,
    markers: Vec<[usize; 3]>,
    tip: Option<[usize; 3]>,
    translation: Option<usize>,
    rotation: Option<usize>,
    insertion: Option<usize>,
}

/// Reads samples from feed CSV text.
///
/// Feed files are plain numeric CSV, so the reader goes line by line and splits
/// on commas: that keeps line numbers exact (the csv crate's record positions
/// skip blank lines), and a quoted cell is refused as not a number.
pub struct FeedReader<R: Read> {
    lines: CsvLines<R>,
    source_name: String,
    header: Vec<String>,
    columns: Columns,
    layout: FeedLayout,
}

impl<R: Read> FeedReader<R> {
    /// Reads and checks the header; `source_name` (usually the path) names the
    /// file in every error.
    pub fn new(reader: R, source_name: impl Into<String>) -> Result<Self, FeedError> {
        let mut feed = Self {
            lines: CsvLines::new(reader),
            source_name: source_name.into(),
            header: Vec::new(),
            columns: Columns {
                seq: 0,
                t_ns: 0,
                markers: Vec::new(),
                tip: None,
                translation: None,
                rotation: None,
                insertion: None,
            },
            layout: FeedLayout::new(MIN_MARKERS).expect("3 markers is a valid layout"),
        };
        let header: Vec<String> = match feed.next_line()? {
            Some(cells) => cells,
            None => {
                let mut e = feed.error(None, FeedProblem::NoHeader);
                e.line = e.line.max(1);
                return Err(e);
            }
        };
        let (columns, layout) =
            parse_header(&header).map_err(|(col, problem)| feed.error(col, problem))?;
        feed.header = header;
        feed.columns = columns;
        feed.layout = layout;
        Ok(feed)
    }

    /// The columns this file has.
    pub fn layout(&self) -> FeedLayout {
        self.layout
    }

    /// The next sample, `None` at the end of the file.
    pub fn next_sample(&mut self) -> Option<Result<FeedSample, FeedError>> {
        match self.next_line() {
            Ok(None) => None,
            Ok(Some(cells)) => Some(self.parse_record(&cells)),
            Err(e) => Some(Err(e)),
        }
    }

    fn error(&self, column: Option<String>, problem: FeedProblem) -> FeedError {
        FeedError {
            source_name: self.source_name.clone(),
            line: self.lines.line_number(),
            column,
            problem,
        }
    }

    /// The cells of the next non-blank line, trimmed.
    fn next_line(&mut self) -> Result<Option<Vec<String>>, FeedError> {
        self.lines
            .next_cells()
            .map_err(|e| self.error(None, FeedProblem::Unreadable(e.to_string())))
    }

    fn parse_record(&self, cells: &[String]) -> Result<FeedSample, FeedError> {
        if cells.len() != self.header.len() {
            return Err(self.error(
                None,
                FeedProblem::FieldCount {
                    expected: self.header.len() as u64,
                    found: cells.len() as u64,
                },
            ));
        }
        let fail = |col: usize, problem| self.error(Some(self.header[col].clone()), problem);
        let cell = |col: usize| cells[col].as_str();
        let required_u64 = |col: usize| {
            let text = cell(col);
            if text.is_empty() {
                return Err(fail(col, FeedProblem::EmptyCell));
            }
            text.parse::<u64>().map_err(|_| {
                fail(
                    col,
                    FeedProblem::BadValue {
                        value: text.to_string(),
                        expected: "a whole number ≥ 0",
                    },
                )
            })
        };
        let optional_f64 = |col: usize| {
            let text = cell(col);
            if text.is_empty() {
                return Ok(None);
            }
            text.parse::<f64>().map(Some).map_err(|_| {
                fail(
                    col,
                    FeedProblem::BadValue {
                        value: text.to_string(),
                        expected: "a number",
                    },
                )
            })
        };
        let point = |cols: [usize; 3], group: String| -> Result<Option<Point3<f64>>, FeedError> {
            let [x, y, z] = [
                optional_f64(cols[0])?,
                optional_f64(cols[1])?,
                optional_f64(cols[2])?,
            ];
            match (x, y, z) {
                (Some(x), Some(y), Some(z)) => Ok(Some(Point3::new(x, y, z))),
                (None, None, None) => Ok(None),
                _ => {
                    let empty = [x, y, z].iter().position(Option::is_none).unwrap_or(0);
                    Err(fail(cols[empty], FeedProblem::PartialPoint { group }))
                }
            }
        };
        let c = &self.columns;
        let markers = c
            .markers
            .iter()
            .enumerate()
            .map(|(i, cols)| point(*cols, format!("m{}", i + 1)))
            .collect::<Result<Vec<_>, _>>()?;
        let opt = |col: Option<usize>| col.map_or(Ok(None), optional_f64);
        Ok(FeedSample {
            seq: required_u64(c.seq)?,
            t_ns: required_u64(c.t_ns)?,
            markers,
            tip: c.tip.map_or(Ok(None), |cols| point(cols, "tip".into()))?,
            joints: RecordedJoints {
                translation_mm: opt(c.translation)?,
                rotation_rad: opt(c.rotation)?.map(f64::to_radians),
                insertion_mm: opt(c.insertion)?,
            },
        })
    }
}

impl<R: Read> Iterator for FeedReader<R> {
    type Item = Result<FeedSample, FeedError>;
    fn next(&mut self) -> Option<Self::Item> {
        self.next_sample()
    }
}

/// Reads a whole feed: its layout and every sample, or the first error.
pub fn read_feed(
    reader: impl Read,
    source_name: impl Into<String>,
) -> Result<(FeedLayout, Vec<FeedSample>), FeedError> {
    let mut feed = FeedReader::new(reader, source_name)?;
    let layout = feed.layout();
    let samples = feed.by_ref().collect::<Result<Vec<_>, _>>()?;
    Ok((layout, samples))
}

/// Writes `samples` to a new feed file at `path` in `layout`.
pub fn write_feed_file(
    path: &std::path::Path,
    layout: FeedLayout,
    samples: &[FeedSample],
) -> Result<(), FeedWriteError> {
    let file = std::fs::File::create(path)?;
    let mut writer = FeedWriter::new(std::io::BufWriter::new(file), layout)?;
    for s in samples {
        writer.write(s)?;
    }
    writer.finish()?;
    Ok(())
}

/// Reads the whole feed file at `path`; errors name the path.
pub fn read_feed_file(path: &std::path::Path) -> Result<(FeedLayout, Vec<FeedSample>), FeedError> {
    let (file, name) = open_named(path)?;
    read_feed(file, name)
}

/// Opens a numeric CSV file for reading, with the name its errors give;
/// a file that cannot be opened is an error at line 0.
pub(crate) fn open_named(path: &std::path::Path) -> Result<(std::fs::File, String), FeedError> {
    let name = path.display().to_string();
    match std::fs::File::open(path) {
        Ok(file) => Ok((file, name)),
        Err(e) => Err(FeedError {
            source_name: name,
            line: 0,
            column: None,
            problem: FeedProblem::Unreadable(e.to_string()),
        }),
    }
}

fn parse_header(header: &[String]) -> Result<(Columns, FeedLayout), (Option<String>, FeedProblem)> {
    let mut by_name: HashMap<&str, usize> = HashMap::new();
    let mut marker_axes: HashMap<usize, [Option<usize>; 3]> = HashMap::new();
    for (i, name) in header.iter().enumerate() {
        if by_name.insert(name.as_str(), i).is_some() {
            return Err((Some(name.clone()), FeedProblem::DuplicateColumn));
        }
        let known = matches!(
            name.as_str(),
            "seq"
                | "t_ns"
                | "tip_x"
                | "tip_y"
                | "tip_z"
                | "translation_mm"
                | "rotation_deg"
                | "insertion_mm"
        );
        if known {
            continue;
        }
        let marker = name
            .strip_prefix('m')
            .and_then(|rest| rest.split_once('_'))
            .and_then(|(k, axis)| {
                let k: usize = k.parse().ok().filter(|k| *k >= 1)?;
                let a = ["x", "y", "z"].iter().position(|c| *c == axis)?;
                Some((k, a))
            });
        match marker {
            Some((k, a)) => marker_axes.entry(k).or_default()[a] = Some(i),
            None => return Err((Some(name.clone()), FeedProblem::UnknownColumn)),
        }
    }
    let required = |name: &str| {
        by_name
            .get(name)
            .copied()
            .ok_or_else(|| (Some(name.to_string()), FeedProblem::MissingColumn))
    };
    let seq = required("seq")?;
    let t_ns = required("t_ns")?;
    let count = marker_axes.len();
    let mut markers = Vec::with_capacity(count);
    for k in 1..=count {
        let axes = marker_axes.get(&k).ok_or_else(|| {
            (
                None,
                FeedProblem::MarkerColumns(format!(
                    "m{k} is missing while a higher-numbered marker is present"
                )),
            )
        })?;
        let mut cols = [0; 3];
        for (a, col) in axes.iter().enumerate() {
            cols[a] = col.ok_or_else(|| {
                let name = format!("m{k}_{}", ["x", "y", "z"][a]);
                (
                    Some(name.clone()),
                    FeedProblem::MarkerColumns(format!("{name} is missing")),
                )
            })?;
        }
        markers.push(cols);
    }
    let mut layout = FeedLayout::new(count).map_err(|p| (None, p))?;
    let tip_cols = ["tip_x", "tip_y", "tip_z"].map(|n| by_name.get(n).copied());
    let tip = match tip_cols {
        [Some(x), Some(y), Some(z)] => Some([x, y, z]),
        [None, None, None] => None,
        _ => {
            let missing =
                ["tip_x", "tip_y", "tip_z"][tip_cols.iter().position(Option::is_none).unwrap_or(0)];
            return Err((Some(missing.to_string()), FeedProblem::MissingColumn));
        }
    };
    let translation = by_name.get("translation_mm").copied();
    let rotation = by_name.get("rotation_deg").copied();
    let insertion = by_name.get("insertion_mm").copied();
    layout.tip = tip.is_some();
    layout.translation = translation.is_some();
    layout.rotation = rotation.is_some();
    layout.insertion = insertion.is_some();
    Ok((
        Columns {
            seq,
            t_ns,
            markers,
            tip,
            translation,
            rotation,
            insertion,
        },
        layout,
    ))
}

/// A sample the writer cannot write without losing something.
#[derive(Debug, thiserror::Error)]
pub enum FeedWriteError {
    /// The sample has a different number of markers than the file.
    #[error("sample {seq} has {found} markers, the feed file has {expected}")]
    MarkerCount {
        /// The sample's sequence number.
        seq: u64,
        /// Markers in the layout.
        expected: usize,
        /// Markers in the sample.
        found: usize,
    },
    /// The sample carries a value the file has no column for.
    #[error("sample {seq} has a `{column}` value but the feed file has no such column")]
    NoColumn {
        /// The sample's sequence number.
        seq: u64,
        /// The missing column.
        column: &'static str,
    },
    /// Writing failed.
    #[error(transparent)]
    Io(#[from] std::io::Error),
}

/// Writes samples as feed CSV.
pub struct FeedWriter<W: Write> {
    csv: csv::Writer<W>,
    layout: FeedLayout,
    row: Vec<String>,
}

impl<W: Write> FeedWriter<W> {
    /// Writes the header for `layout`.
    pub fn new(writer: W, layout: FeedLayout) -> Result<Self, FeedWriteError> {
        let mut csv = csv::WriterBuilder::new().from_writer(writer);
        csv.write_record(layout.header()).map_err(csv_to_io)?;
        Ok(Self {
            csv,
            layout,
            row: Vec::new(),
        })
    }

    /// Writes one sample; refuses one that does not fit the layout rather than
    /// dropping what has no column.
    pub fn write(&mut self, sample: &FeedSample) -> Result<(), FeedWriteError> {
        let layout = self.layout;
        let seq = sample.seq;
        if sample.markers.len() != layout.marker_count {
            return Err(FeedWriteError::MarkerCount {
                seq,
                expected: layout.marker_count,
                found: sample.markers.len(),
            });
        }
        let j = &sample.joints;
        for (has_value, has_column, column) in [
            (sample.tip.is_some(), layout.tip, "tip"),
            (
                j.translation_mm.is_some(),
                layout.translation,
                "translation_mm",
            ),
            (j.rotation_rad.is_some(), layout.rotation, "rotation_deg"),
            (j.insertion_mm.is_some(), layout.insertion, "insertion_mm"),
        ] {
            if has_value && !has_column {
                return Err(FeedWriteError::NoColumn { seq, column });
            }
        }
        let row = &mut self.row;
        row.clear();
        row.push(seq.to_string());
        row.push(sample.t_ns.to_string());
        let push_point = |row: &mut Vec<String>, p: &Option<Point3<f64>>| match p {
            Some(p) => row.extend([p.x, p.y, p.z].map(format_value)),
            None => row.extend(std::iter::repeat_n(String::new(), 3)),
        };
        for m in &sample.markers {
            push_point(row, m);
        }
        if layout.tip {
            push_point(row, &sample.tip);
        }
        for (present, value) in [
            (layout.translation, j.translation_mm),
            (layout.rotation, j.rotation_rad.map(f64::to_degrees)),
            (layout.insertion, j.insertion_mm),
        ] {
            if present {
                row.push(value.map(format_value).unwrap_or_default());
            }
        }
        self.csv.write_record(&*row).map_err(csv_to_io)?;
        Ok(())
    }

    /// The layout it writes.
    pub fn layout(&self) -> FeedLayout {
        self.layout
    }

    /// Flushes and returns the underlying writer.
    pub fn finish(self) -> Result<W, FeedWriteError> {
        self.csv
            .into_inner()
            .map_err(|e| FeedWriteError::Io(std::io::Error::other(e.to_string())))
    }
}

fn format_value(v: f64) -> String {
    format!("{v:.FEED_DECIMALS$}")
}

fn csv_to_io(e: csv::Error) -> FeedWriteError {
    match e.into_kind() {
        csv::ErrorKind::Io(e) => FeedWriteError::Io(e),
        other => FeedWriteError::Io(std::io::Error::other(format!("{other:?}"))),
    }
}

#[cfg(test)]
#[path = "feed_tests.rs"]
mod tests;
