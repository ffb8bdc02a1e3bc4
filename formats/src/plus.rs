//! PLUS sequence files (MetaIO `.igs.mha`), the recordings PlusServer and
//! fCal write, read into feed samples.
//!
//! The header is text, one `Key = Value` per line, up to the line starting
//! `ElementDataFile`; whatever follows (image data, possibly compressed) is
//! not read. Per frame, `Seq_FrameNNNN_<Name>Transform` holds 16 numbers row
//! by row (a rigid transform, mm), `Seq_FrameNNNN_<Name>TransformStatus` is
//! `OK` or a reason it is not (`INVALID`, `OUT_OF_VIEW`, …; absent means OK,
//! as older PLUS versions write), and `Seq_FrameNNNN_Timestamp` is seconds.
//!
//! A marker is named by its transform (`StylusToTracker`): the marker is the
//! transform's translation, or a point given in the tool's own frame
//! (`StylusToTracker@0/0/-100`), so one tracked tool can stand for several
//! markers. A frame whose transform is missing or not `OK` has that marker
//! not seen. The frame number is the sample's `seq`, so missing frames show
//! as gaps.

use std::collections::BTreeMap;
use std::fmt;
use std::io::{BufRead, Read};

use nalgebra::{Matrix4, Point3};

use crate::feed::{FeedSample, RecordedJoints};
use shared_types::{MAX_MARKERS, MIN_MARKERS};

/// Longest header line read (bytes): a 16-number transform is ~400.
pub const MAX_LINE_BYTES: usize = 64 * 1024;
/// Most frames a file may number (`Seq_Frame` indices are below this).
pub const MAX_FRAMES: u64 = 10_000_000;

/// One marker of the feed: a transform of the file and the point of its tool.
#[derive(Debug, Clone, PartialEq)]
pub struct MarkerSource {
    /// The transform's name without `Transform` (`StylusToTracker`).
    pub name: String,
    /// A point in the tool's frame (mm); the transform's origin when `None`.
    pub point_in_tool_mm: Option<[f64; 3]>,
}

impl std::fmt::Display for MarkerSource {
    /// As [`MarkerSource::from_str`](std::str::FromStr) reads it: `Name` or `Name@X/Y/Z`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.name)?;
        if let Some([x, y, z]) = self.point_in_tool_mm {
            write!(f, "@{x}/{y}/{z}")?;
        }
        Ok(())
    }
}

/// Written as the command line spells it (a launcher's flags).
impl serde::Serialize for MarkerSource {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.collect_str(self)
    }
}

impl std::str::FromStr for MarkerSource {
    type Err = String;

    /// `Name` or `Name@X/Y/Z` (mm, in the tool's frame).
    fn from_str(s: &str) -> Result<Self, String> {
        let (name, point) = match s.split_once('@') {
            None => (s, None),
            Some((name, point)) => {
                let parts: Vec<&str> = point.split('/').collect();
                let numbers: Vec<f64> = parts
                    .iter()
                    .filter_map(|p| p.trim().parse::<f64>().ok())
                    .filter(|v| v.is_finite())
                    .collect();
                if parts.len() != 3 || numbers.len() != 3 {
                    return Err(format!(
                        "marker `{s}`: the point after `@` is X/Y/Z, three numbers in mm"
                    ));
                }
                (name, Some([numbers[0], numbers[1], numbers[2]]))
            }
        };
        if name.is_empty() || name.contains(char::is_whitespace) {
            return Err(format!(
                "marker `{s}`: a transform name such as StylusToTracker"
            ));
        }
        Ok(Self {
            name: name.to_string(),
            point_in_tool_mm: point,
        })
    }
}

/// What is wrong with a sequence file.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlusProblem {
    /// The OS refused to read.
    #[error("cannot read: {0}")]
    Unreadable(String),
    /// A header line is not text.
    #[error("header line is not UTF-8 text")]
    NotText,
    /// A header line longer than [`MAX_LINE_BYTES`].
    #[error("header line longer than {MAX_LINE_BYTES} bytes")]
    LineTooLong,
    /// A header line without ` = `.
    #[error("expected `Key = Value`, found `{0}`")]
    NotKeyValue(String),
    /// A `Seq_Frame` key without a frame number.
    #[error("`{0}`: expected Seq_FrameNNNN_<Field> with a frame number below {MAX_FRAMES}")]
    BadFrameKey(String),
    /// A transform without 16 numbers.
    #[error("`{field}`: expected 16 numbers (a 4×4 matrix row by row), found `{value}`")]
    BadMatrix {
        /// The key.
        field: String,
        /// The value.
        value: String,
    },
    /// A matrix whose last row is not 0 0 0 1.
    #[error("`{field}`: the last row is {row:?}, not 0 0 0 1 of a rigid transform")]
    NotRigid {
        /// The key.
        field: String,
        /// The last row.
        row: [f64; 4],
    },
    /// A timestamp that is not a non-negative number of seconds.
    #[error("`{field}`: expected a timestamp in seconds (≥ 0), found `{value}`")]
    BadTimestamp {
        /// The key.
        field: String,
        /// The value.
        value: String,
    },
    /// A frame without `Seq_FrameNNNN_Timestamp`.
    #[error("frame {frame} has no Seq_Frame{frame:04}_Timestamp")]
    NoTimestamp {
        /// The frame number.
        frame: u64,
    },
    /// A marker name that no frame of the file has.
    #[error("no frame has a transform `{name}Transform` (transforms in this file: {available})")]
    UnknownTransform {
        /// The name asked for.
        name: String,
        /// The transforms the file has.
        available: String,
    },
    /// Too few or too many markers asked for.
    #[error(
        "{0} markers; a feed has between 3 and 8 (name a transform twice with @X/Y/Z points to get more)"
    )]
    MarkerCount(usize),
    /// No `Seq_Frame` fields at all.
    #[error("no frames (no Seq_FrameNNNN_ fields before ElementDataFile)")]
    NoFrames,
}

/// A sequence-file error: the file, the 1-based line (0 for the whole file),
/// and what is wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub struct PlusError {
    /// The file name the reader was given.
    pub source_name: String,
    /// The header line, 0 when the problem is not one line's.
    pub line: u64,
    /// What is wrong.
    pub problem: PlusProblem,
}

impl fmt::Display for PlusError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}:{}: {}", self.source_name, self.line, self.problem)
    }
}

#[derive(Default)]
struct Frame {
    first_line: u64,
    timestamp_s: Option<f64>,
    /// Transform name (without `Transform`) → matrix.
    transforms: BTreeMap<String, Matrix4<f64>>,
    /// Transform name → status value.
    statuses: BTreeMap<String, String>,
}

/// Reads a sequence file's header and turns its frames into feed samples,
/// one marker per `markers` entry, in frame order.
pub fn read_plus_sequence(
    reader: impl Read,
    source_name: impl Into<String>,
    markers: &[MarkerSource],
) -> Result<Vec<FeedSample>, PlusError> {
    let source_name = source_name.into();
    let err = |line: u64, problem: PlusProblem| PlusError {
        source_name: source_name.clone(),
        line,
        problem,
    };
    if !(MIN_MARKERS..=MAX_MARKERS).contains(&markers.len()) {
        return Err(err(0, PlusProblem::MarkerCount(markers.len())));
    }
    let mut reader = std::io::BufReader::new(reader);
    let mut frames: BTreeMap<u64, Frame> = BTreeMap::new();
    let mut raw = Vec::new();
    let mut line_number = 0u64;
    loop {
        raw.clear();
        let read = (&mut reader)
            .take(MAX_LINE_BYTES as u64 + 1)
            .read_until(b'\n', &mut raw)
            .map_err(|e| err(line_number, PlusProblem::Unreadable(e.to_string())))?;
        if read == 0 {
            break;
        }
        line_number += 1;
        if raw.len() > MAX_LINE_BYTES {
            return Err(err(line_number, PlusProblem::LineTooLong));
        }
        let text = std::str::from_utf8(&raw).map_err(|_| err(line_number, PlusProblem::NotText))?;
        let text = text.trim();
        if text.is_empty() {
            continue;
        }
        let Some((key, value)) = text.split_once('=') else {
            return Err(err(line_number, PlusProblem::NotKeyValue(text.to_string())));
        };
        let (key, value) = (key.trim(), value.trim());
        if key == "ElementDataFile" {
            // Image data follows; this reader wants the header only.
            break;
        }
        let Some(rest) = key.strip_prefix("Seq_Frame") else {
            continue;
        };
        let bad_key = || err(line_number, PlusProblem::BadFrameKey(key.to_string()));
        let (number, field) = rest.split_once('_').ok_or_else(bad_key)?;
        let frame_number: u64 = number
            .parse()
            .ok()
            .filter(|n| *n < MAX_FRAMES)
            .ok_or_else(bad_key)?;
        let frame = frames.entry(frame_number).or_insert_with(|| Frame {
            first_line: line_number,
            ..Frame::default()
        });
        read_field(frame, key, field, value, markers).map_err(|p| err(line_number, p))?;
    }
    if frames.is_empty() {
        return Err(err(0, PlusProblem::NoFrames));
    }
    if let Some(problem) = a_marker_never_seen(&frames, markers) {
        return Err(err(0, problem));
    }
    frames
        .into_iter()
        .map(|(number, frame)| {
            let t = frame
                .timestamp_s
                .ok_or_else(|| err(frame.first_line, PlusProblem::NoTimestamp { frame: number }))?;
            let markers = markers
                .iter()
                .map(|m| {
                    let ok = frame
                        .statuses
                        .get(&m.name)
                        .is_none_or(|s| s.eq_ignore_ascii_case("OK"));
                    let transform = frame.transforms.get(&m.name).filter(|_| ok)?;
                    let p = m.point_in_tool_mm.unwrap_or([0.0; 3]);
                    let h = transform * nalgebra::Vector4::new(p[0], p[1], p[2], 1.0);
                    Some(Point3::new(h.x, h.y, h.z))
                })
                .collect();
            Ok(FeedSample {
                seq: number,
                t_ns: (t * 1e9).round() as u64,
                markers,
                tip: None,
                joints: RecordedJoints::default(),
            })
        })
        .collect()
}

/// One field of a frame: its timestamp, a transform's status, or a
/// transform (named with or without the `Transform` suffix).
fn read_field(
    frame: &mut Frame,
    key: &str,
    field: &str,
    value: &str,
    markers: &[MarkerSource],
) -> Result<(), PlusProblem> {
    if field == "Timestamp" {
        let t: f64 = value
            .parse()
            .ok()
            .filter(|t: &f64| t.is_finite() && *t >= 0.0)
            .ok_or_else(|| PlusProblem::BadTimestamp {
                field: key.to_string(),
                value: value.to_string(),
            })?;
        frame.timestamp_s = Some(t);
    } else if let Some(name) = field.strip_suffix("TransformStatus") {
        frame.statuses.insert(name.to_string(), value.to_string());
    } else if let Some(name) = field.strip_suffix("Transform") {
        frame
            .transforms
            .insert(name.to_string(), parse_matrix(key, value)?);
    } else if markers.iter().any(|m| m.name == field) {
        // Some PLUS versions name a transform without the suffix.
        frame
            .transforms
            .insert(field.to_string(), parse_matrix(key, value)?);
    }
    Ok(())
}

/// A marker whose transform no frame has, with the transforms there are.
fn a_marker_never_seen(
    frames: &BTreeMap<u64, Frame>,
    markers: &[MarkerSource],
) -> Option<PlusProblem> {
    let missing = markers
        .iter()
        .find(|m| !frames.values().any(|f| f.transforms.contains_key(&m.name)))?;
    let mut names: Vec<&str> = frames
        .values()
        .flat_map(|f| f.transforms.keys().map(String::as_str))
        .collect();
    names.sort_unstable();
    names.dedup();
    Some(PlusProblem::UnknownTransform {
        name: missing.name.clone(),
        available: if names.is_empty() {
            "none".into()
        } else {
            names.join(", ")
        },
    })
}

fn parse_matrix(key: &str, value: &str) -> Result<Matrix4<f64>, PlusProblem> {
    let numbers: Vec<f64> = value
        .split_whitespace()
        .map(str::parse::<f64>)
        .collect::<Result<_, _>>()
        .ok()
        .filter(|v: &Vec<f64>| v.len() == 16 && v.iter().all(|x| x.is_finite()))
        .ok_or_else(|| PlusProblem::BadMatrix {
            field: key.to_string(),
            value: value.to_string(),
        })?;
    let m = Matrix4::from_row_slice(&numbers);
    let last = [m[(3, 0)], m[(3, 1)], m[(3, 2)], m[(3, 3)]];
    let expected = [0.0, 0.0, 0.0, 1.0];
    if last
        .iter()
        .zip(expected)
        .any(|(a, b)| (a - b).abs() > robot_model::RIGID_TOLERANCE)
    {
        return Err(PlusProblem::NotRigid {
            field: key.to_string(),
            row: last,
        });
    }
    Ok(m)
}

/// Reads the sequence file at `path`; errors name the path.
pub fn read_plus_sequence_file(
    path: &std::path::Path,
    markers: &[MarkerSource],
) -> Result<Vec<FeedSample>, PlusError> {
    let name = path.display().to_string();
    let file = std::fs::File::open(path).map_err(|e| PlusError {
        source_name: name.clone(),
        line: 0,
        problem: PlusProblem::Unreadable(e.to_string()),
    })?;
    read_plus_sequence(file, name, markers)
}

/// Writes feed samples as a PLUS sequence file (header only, no image data):
/// marker `i` becomes `Marker<i+1>ToTracker`, a pure translation, with status
/// `INVALID` where it was not seen. What tests and the `plus` examples use.
pub fn write_plus_sequence(
    samples: &[FeedSample],
    out: &mut impl std::io::Write,
) -> std::io::Result<()> {
    writeln!(out, "ObjectType = Image")?;
    writeln!(out, "NDims = 3")?;
    writeln!(out, "BinaryData = True")?;
    writeln!(out, "DimSize = 0 0 {}", samples.len())?;
    writeln!(out, "ElementType = MET_OTHER")?;
    for s in samples {
        let frame = s.seq;
        for (i, m) in s.markers.iter().enumerate() {
            let key = format!("Seq_Frame{frame:04}_Marker{}ToTracker", i + 1);
            let p = m.unwrap_or(Point3::origin());
            writeln!(
                out,
                "{key}Transform = 1 0 0 {} 0 1 0 {} 0 0 1 {} 0 0 0 1",
                p.x, p.y, p.z
            )?;
            writeln!(
                out,
                "{key}TransformStatus = {}",
                if m.is_some() { "OK" } else { "INVALID" }
            )?;
        }
        writeln!(
            out,
            "Seq_Frame{frame:04}_Timestamp = {}",
            s.t_ns as f64 / 1e9
        )?;
    }
    writeln!(out, "ElementDataFile = LOCAL")?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(list: &[&str]) -> Vec<MarkerSource> {
        list.iter().map(|s| s.parse().expect("marker")).collect()
    }

    const HAND_MADE: &str = "ObjectType = Image
NDims = 3
DimSize = 0 0 3
Seq_Frame0000_AToTrackerTransform = 1 0 0 1 0 1 0 2 0 0 1 3 0 0 0 1
Seq_Frame0000_BToTrackerTransform = 0 -1 0 10 1 0 0 20 0 0 1 30 0 0 0 1
Seq_Frame0000_BToTrackerTransformStatus = OK
Seq_Frame0000_Timestamp = 1.5
Seq_Frame0001_AToTrackerTransform = 1 0 0 1 0 1 0 2 0 0 1 3 0 0 0 1
Seq_Frame0001_AToTrackerTransformStatus = INVALID
Seq_Frame0001_BToTrackerTransform = 0 -1 0 10 1 0 0 20 0 0 1 30 0 0 0 1
Seq_Frame0001_Timestamp = 1.6
Seq_Frame0003_BToTrackerTransform = 0 -1 0 10 1 0 0 20 0 0 1 30 0 0 0 1
Seq_Frame0003_Timestamp = 1.8
ElementDataFile = LOCAL
\u{1}\u{2}binary image data that is not read\u{ff}";

    #[test]
    fn status_missing_devices_and_missing_frames() {
        let mut bytes = HAND_MADE.as_bytes().to_vec();
        bytes.extend_from_slice(&[0xff, 0xfe, 0x00, 0x80]);
        let s = read_plus_sequence(
            &bytes[..],
            "hand.igs.mha",
            &names(&["AToTracker", "BToTracker", "BToTracker@1/0/0"]),
        )
        .expect("reads");
        assert_eq!(s.iter().map(|s| s.seq).collect::<Vec<_>>(), [0, 1, 3]);
        assert_eq!(s[0].t_ns, 1_500_000_000);
        assert_eq!(s[0].markers[0], Some(Point3::new(1.0, 2.0, 3.0)));
        assert_eq!(s[0].markers[1], Some(Point3::new(10.0, 20.0, 30.0)));
        // The tool's x axis is the tracker's y: (1,0,0) in B is (10,21,30).
        assert_eq!(s[0].markers[2], Some(Point3::new(10.0, 21.0, 30.0)));
        assert_eq!(s[1].markers[0], None, "INVALID is not seen");
        assert_eq!(s[2].markers[0], None, "missing from the frame is not seen");
        assert!(s[2].markers[1].is_some());
    }

    #[test]
    fn errors_name_the_line_and_field() {
        let m = names(&["AToTracker", "BToTracker", "BToTracker@0/0/1"]);
        let bad = HAND_MADE.replace(
            "0 -1 0 10 1 0 0 20 0 0 1 30 0 0 0 1\nSeq_Frame0000_BToTrackerTransformStatus",
            "0 -1 0 10 1 0 0 20\nSeq_Frame0000_BToTrackerTransformStatus",
        );
        let e = read_plus_sequence(bad.as_bytes(), "f.mha", &m).expect_err("bad");
        assert_eq!(
            e.to_string(),
            "f.mha:5: `Seq_Frame0000_BToTrackerTransform`: expected 16 numbers (a 4×4 matrix row by row), found `0 -1 0 10 1 0 0 20`"
        );
        let bad = HAND_MADE.replace(
            "Seq_Frame0001_Timestamp = 1.6",
            "Seq_Frame0001_Timestamp = soon",
        );
        let e = read_plus_sequence(bad.as_bytes(), "f.mha", &m).expect_err("bad");
        assert_eq!(e.line, 11);
        assert!(e.to_string().contains("found `soon`"), "{e}");
        let bad = HAND_MADE.replace("Seq_Frame0003_Timestamp = 1.8\n", "");
        let e = read_plus_sequence(bad.as_bytes(), "f.mha", &m).expect_err("bad");
        assert_eq!(
            e.to_string(),
            "f.mha:12: frame 3 has no Seq_Frame0003_Timestamp"
        );
        let e = read_plus_sequence(
            HAND_MADE.as_bytes(),
            "f.mha",
            &names(&["AToTracker", "BToTracker", "CToTracker"]),
        )
        .expect_err("unknown");
        assert_eq!(
            e.to_string(),
            "f.mha:0: no frame has a transform `CToTrackerTransform` (transforms in this file: AToTracker, BToTracker)"
        );
        let e = read_plus_sequence(
            HAND_MADE.as_bytes(),
            "f.mha",
            &names(&["AToTracker", "BToTracker"]),
        )
        .expect_err("two");
        assert!(matches!(e.problem, PlusProblem::MarkerCount(2)));
        let bad = HAND_MADE.replace(
            "1 0 0 1 0 1 0 2 0 0 1 3 0 0 0 1",
            "1 0 0 1 0 1 0 2 0 0 1 3 0 0 1 1",
        );
        let e = read_plus_sequence(bad.as_bytes(), "f.mha", &m).expect_err("not rigid");
        assert_eq!(e.line, 4);
        assert!(e.to_string().contains("not 0 0 0 1"), "{e}");
        assert!("Stylus@1/2".parse::<MarkerSource>().is_err());
        assert!("".parse::<MarkerSource>().is_err());
    }

    #[test]
    fn written_files_read_back() {
        let samples: Vec<FeedSample> = (0..5u64)
            .map(|i| FeedSample {
                seq: 10 + 2 * i,
                t_ns: 1_000_000_000 + i * 2_000_000,
                markers: vec![
                    Some(Point3::new(i as f64, 0.5, -3.25)),
                    if i == 2 {
                        None
                    } else {
                        Some(Point3::new(1.0, 2.0, 3.0))
                    },
                    Some(Point3::new(-7.0, 8.125, 9.0)),
                ],
                tip: None,
                joints: RecordedJoints::default(),
            })
            .collect();
        let mut text = Vec::new();
        write_plus_sequence(&samples, &mut text).expect("writes");
        let back = read_plus_sequence(
            &text[..],
            "w.mha",
            &names(&["Marker1ToTracker", "Marker2ToTracker", "Marker3ToTracker"]),
        )
        .expect("reads");
        assert_eq!(back, samples);
    }

    /// The real recordings of PlusLibData (tests/data/plus, BSD-3): each reads,
    /// frame for frame, with the transforms its README lists.
    #[test]
    fn real_plus_recordings_read() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/data/plus");
        for (file, frames, markers) in [
            (
                "WaterTankBottomTranslationTrackerBuffer-trimmed.igs.mha",
                801,
                "ProbeToTracker,ReferenceToTracker,StylusToTracker",
            ),
            (
                "SlidingProbeTrackingData.igs.mha",
                85,
                "NeedleToTracker,ProbeToTracker,ReferenceToTracker",
            ),
            (
                "TransformInterpolationTest.igs.mha",
                500,
                "ProbeToTracker,ReferenceToTracker,Stylus",
            ),
            (
                "EightLandmarkPointsTrackedForPhantomRegistration.igs.mha",
                1000,
                "ReferenceToTracker,StylusToTracker,StylusToTracker@0/0/-100",
            ),
        ] {
            let m = names(&markers.split(',').collect::<Vec<_>>());
            let s = read_plus_sequence_file(&dir.join(file), &m).unwrap_or_else(|e| panic!("{e}"));
            assert_eq!(s.len(), frames, "{file}");
            assert!(s.windows(2).all(|w| w[0].seq < w[1].seq), "{file}");
            let seen = s
                .iter()
                .flat_map(|s| &s.markers)
                .filter(|m| m.is_some())
                .count();
            assert!(seen > frames, "{file}: {seen} markers seen");
            if file.starts_with("WaterTank") {
                // Seq_Frame0000_ProbeToTrackerTransform's translation column.
                assert_eq!(
                    s[0].markers[0],
                    Some(Point3::new(194.556, -32.4817, 5.69268))
                );
                assert_eq!(s[0].t_ns, 7_415_679_586_000);
            }
        }
    }
}
