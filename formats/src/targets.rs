//! Targets files, each target visited in order:
//!
//! - CSV `id,x_mm,y_mm,z_mm`, one target a row;
//! - 3D Slicer markups: `.mrk.json` (its control points, `coordinateSystem`
//!   LPS or RAS, LPS by default as in Slicer's schema; points whose
//!   `positionStatus` is not `defined` are skipped) and `.fcsv` (its
//!   `# CoordinateSystem` header, RAS when absent as in the files before
//!   Slicer 4.11; quoted labels; trailing columns beyond the label ignored).
//!   Markups come out in RAS: LPS becomes RAS by negating x and y.
//!
//! An id is a label (`T1`, `apex-left`, `3`). On the wire a target is
//! numbered: a label that is a whole number keeps its number; the others are
//! numbered after the largest of those, in file order.
//!
//! The frame (scanner or robot) is not in the file; the controller's
//! `--target-frame` says it (a markups file's RAS is the navigation frame,
//! the scanner's in MRI). Errors name the file, the line (or the JSON
//! field) and the column.

use std::io::Read;
use std::path::Path;

use nalgebra::Point3;

use crate::lines::CsvLines;

/// Which frame a target's coordinates are in (`--target-frame`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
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
#[derive(Debug, Clone, PartialEq)]
pub struct TargetRow {
    /// The target's number on the wire.
    pub id: u32,
    /// Its label, as the file gives it.
    pub label: String,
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

/// Largest targets file read (bytes): a markups file of a thousand points
/// is far below it.
const MAX_FILE_BYTES: u64 = 16 << 20;

/// Reads the targets file at `path`, by its name: `.mrk.json`, `.fcsv`, or CSV.
pub fn read_targets_file(path: &Path) -> Result<Vec<TargetRow>, TargetsError> {
    let name = path.display().to_string();
    let fail = |problem: String| TargetsError {
        source_name: name.clone(),
        line: 0,
        problem,
    };
    let mut text = String::new();
    std::fs::File::open(path)
        .and_then(|f| f.take(MAX_FILE_BYTES + 1).read_to_string(&mut text))
        .map_err(|e| fail(format!("cannot read: {e}")))?;
    if text.len() as u64 > MAX_FILE_BYTES {
        return Err(fail(format!(
            "larger than {MAX_FILE_BYTES} bytes: not a targets file"
        )));
    }
    let lower = name.to_ascii_lowercase();
    if lower.ends_with(".mrk.json") || lower.ends_with(".json") {
        read_markups_json(&text, &name)
    } else if lower.ends_with(".fcsv") {
        read_fcsv(&text, &name)
    } else {
        read_targets(text.as_bytes(), &name)
    }
}

/// Numbers labelled points: a whole-number label keeps its number, the
/// others follow the largest, in order; a label given twice is an error at
/// its line.
fn number(
    points: Vec<(u64, String, Point3<f64>)>,
    source_name: &str,
) -> Result<Vec<TargetRow>, TargetsError> {
    let numeric = |l: &str| l.parse::<u32>().ok();
    let mut next = points
        .iter()
        .filter_map(|(_, l, _)| numeric(l))
        .max()
        .map_or(0, |m| m.saturating_add(1));
    let mut rows: Vec<TargetRow> = Vec::with_capacity(points.len());
    for (line, label, point_mm) in points {
        if rows.iter().any(|r| r.label == label) {
            return Err(TargetsError {
                source_name: source_name.to_string(),
                line,
                problem: format!("target {label:?} appears twice"),
            });
        }
        let id = numeric(&label).unwrap_or_else(|| {
            let id = next;
            next = next.saturating_add(1);
            id
        });
        rows.push(TargetRow {
            id,
            label,
            point_mm,
        });
    }
    Ok(rows)
}

/// Reads a targets CSV; `source_name` names it in errors.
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
    let mut points = Vec::new();
    while let Some(cells) = lines.next_cells().map_err(|e| unreadable(&lines, e))? {
        let line = lines.line_number();
        if cells.len() != HEADER.len() {
            return Err(fail(
                line,
                format!("row has {} cells, the header has 4", cells.len()),
            ));
        }
        let label = cells[0].clone();
        if label.is_empty() {
            return Err(fail(
                line,
                "column `id`: empty; a target needs a label".into(),
            ));
        }
        let mut xyz = [0.0; 3];
        for (i, v) in xyz.iter_mut().enumerate() {
            let text = &cells[i + 1];
            *v = finite(text).ok_or_else(|| {
                fail(
                    line,
                    format!(
                        "column `{}`: `{text}` is not a finite number",
                        HEADER[i + 1]
                    ),
                )
            })?;
        }
        points.push((line, label, Point3::from(xyz)));
    }
    number(points, source_name).map_err(|e| TargetsError {
        problem: format!("column `id`: {}", e.problem),
        ..e
    })
}

fn finite(text: &str) -> Option<f64> {
    text.trim().parse::<f64>().ok().filter(|v| v.is_finite())
}

/// Which frame a markups file's coordinates are in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Markups {
    Ras,
    Lps,
}

impl Markups {
    fn to_ras(self, p: [f64; 3]) -> Point3<f64> {
        match self {
            Markups::Ras => Point3::from(p),
            Markups::Lps => Point3::new(-p[0], -p[1], p[2]),
        }
    }
}

/// Reads a Slicer markups JSON (`.mrk.json`): every markup's defined
/// control points, in order, in RAS. Errors name the field by its path.
pub fn read_markups_json(text: &str, source_name: &str) -> Result<Vec<TargetRow>, TargetsError> {
    let fail = |line: u64, problem: String| TargetsError {
        source_name: source_name.to_string(),
        line,
        problem,
    };
    let doc: serde_json::Value =
        serde_json::from_str(text).map_err(|e| fail(e.line() as u64, format!("not JSON: {e}")))?;
    let markups = doc["markups"]
        .as_array()
        .ok_or_else(|| fail(0, "field `markups`: missing or not a list".into()))?;
    let mut points = Vec::new();
    for (m, markup) in markups.iter().enumerate() {
        let system = match markup.get("coordinateSystem") {
            None => Markups::Lps,
            Some(v) => match v.as_str() {
                Some("LPS") => Markups::Lps,
                Some("RAS") => Markups::Ras,
                _ => {
                    return Err(fail(
                        0,
                        format!(
                            "field `markups[{m}].coordinateSystem`: {v} is neither \"LPS\" nor \"RAS\""
                        ),
                    ));
                }
            },
        };
        let Some(control_points) = markup.get("controlPoints") else {
            continue;
        };
        let control_points = control_points
            .as_array()
            .ok_or_else(|| fail(0, format!("field `markups[{m}].controlPoints`: not a list")))?;
        for (i, p) in control_points.iter().enumerate() {
            let field = |f: &str| format!("markups[{m}].controlPoints[{i}].{f}");
            let status = p
                .get("positionStatus")
                .and_then(|v| v.as_str())
                .unwrap_or("defined");
            if status != "defined" {
                continue;
            }
            let position = p["position"]
                .as_array()
                .filter(|a| a.len() == 3)
                .and_then(|a| {
                    let v: Vec<f64> = a
                        .iter()
                        .filter_map(|x| x.as_f64())
                        .filter(|x| x.is_finite())
                        .collect();
                    <[f64; 3]>::try_from(v).ok()
                })
                .ok_or_else(|| {
                    fail(
                        0,
                        format!(
                            "field `{}`: {} is not three finite numbers",
                            field("position"),
                            p["position"]
                        ),
                    )
                })?;
            let label = match p.get("label").and_then(|v| v.as_str()) {
                Some(l) if !l.is_empty() => l.to_string(),
                _ => p
                    .get("id")
                    .and_then(|v| v.as_str())
                    .filter(|l| !l.is_empty())
                    .map(str::to_string)
                    .ok_or_else(|| {
                        fail(
                            0,
                            format!("field `{}`: a point needs a label or an id", field("label")),
                        )
                    })?,
            };
            points.push((0, label, system.to_ras(position)));
        }
    }
    number(points, source_name)
}

/// The columns of an `.fcsv` file when its header does not name them.
const FCSV_COLUMNS: [&str; 14] = [
    "id",
    "x",
    "y",
    "z",
    "ow",
    "ox",
    "oy",
    "oz",
    "vis",
    "sel",
    "lock",
    "label",
    "desc",
    "associatedNodeID",
];

/// Reads a Slicer fiducials CSV (`.fcsv`), in RAS.
pub fn read_fcsv(text: &str, source_name: &str) -> Result<Vec<TargetRow>, TargetsError> {
    let fail = |line: u64, problem: String| TargetsError {
        source_name: source_name.to_string(),
        line,
        problem,
    };
    let mut system = Markups::Ras;
    let mut columns: Vec<String> = FCSV_COLUMNS.iter().map(|c| c.to_string()).collect();
    let mut points = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = i as u64 + 1;
        let trimmed = raw.trim();
        if trimmed.is_empty() {
            continue;
        }
        if let Some(comment) = trimmed.strip_prefix('#') {
            if let Some((key, value)) = comment.split_once('=') {
                let (key, value) = (key.trim(), value.trim());
                if key.eq_ignore_ascii_case("CoordinateSystem") {
                    system = match value {
                        "RAS" | "0" => Markups::Ras,
                        "LPS" | "1" => Markups::Lps,
                        other => {
                            return Err(fail(
                                line,
                                format!("CoordinateSystem `{other}` is neither RAS nor LPS"),
                            ));
                        }
                    };
                } else if key.eq_ignore_ascii_case("columns") {
                    columns = value.split(',').map(|c| c.trim().to_string()).collect();
                }
            }
            continue;
        }
        let record = csv::ReaderBuilder::new()
            .has_headers(false)
            .from_reader(raw.as_bytes())
            .records()
            .next()
            .transpose()
            .map_err(|e| fail(line, format!("not a CSV row: {e}")))?
            .ok_or_else(|| fail(line, "not a CSV row".into()))?;
        let cell = |name: &str| {
            columns
                .iter()
                .position(|c| c == name)
                .and_then(|i| record.get(i))
        };
        let mut xyz = [0.0; 3];
        for (v, name) in xyz.iter_mut().zip(["x", "y", "z"]) {
            let text = cell(name).ok_or_else(|| {
                fail(
                    line,
                    format!("row has {} cells; column `{name}` is missing", record.len()),
                )
            })?;
            *v = finite(text).ok_or_else(|| {
                fail(
                    line,
                    format!("column `{name}`: `{text}` is not a finite number"),
                )
            })?;
        }
        let label = cell("label")
            .filter(|l| !l.trim().is_empty())
            .or_else(|| cell("id").filter(|l| !l.trim().is_empty()))
            .ok_or_else(|| fail(line, "column `label`: empty, and no id either".into()))?
            .trim()
            .to_string();
        points.push((line, label, system.to_ras(xyz)));
    }
    number(points, source_name)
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
            "targets.csv:3: column `id`: target \"1\" appears twice"
        );
        assert!(
            read("id,x_mm,y_mm,z_mm\n1,0,0\n")
                .unwrap_err()
                .to_string()
                .contains("row has 3 cells")
        );
    }

    #[test]
    fn ids_are_labels_and_numbers_stay_numbers() {
        let t = read("id,x_mm,y_mm,z_mm\nT0,1,2,3\n7,0,0,0\napex-left,4,5,6\n").unwrap();
        let got: Vec<(u32, &str)> = t.iter().map(|t| (t.id, t.label.as_str())).collect();
        assert_eq!(got, vec![(8, "T0"), (7, "7"), (9, "apex-left")]);
        assert_eq!(
            read("id,x_mm,y_mm,z_mm\n,1,2,3\n").unwrap_err().to_string(),
            "targets.csv:2: column `id`: empty; a target needs a label"
        );
    }

    const MRK_LPS: &str = r#"{
      "@schema": "https://raw.githubusercontent.com/slicer/slicer/master/Modules/Loadable/Markups/Resources/Schema/markups-schema-v1.0.3.json#",
      "markups": [{
        "type": "Fiducial", "coordinateSystem": "LPS", "coordinateUnits": "mm",
        "controlPoints": [
          {"id": "1", "label": "T1", "position": [10.0, -20.0, 30.5], "positionStatus": "defined"},
          {"id": "2", "label": "skipped", "position": [0.0, 0.0, 0.0], "positionStatus": "undefined"},
          {"id": "3", "label": "apex-left", "position": [-1.5, 2.0, 3.0], "positionStatus": "defined"}
        ]
      }]
    }"#;

    #[test]
    fn markups_json_in_lps_and_ras_give_the_same_ras_points() {
        let lps = read_markups_json(MRK_LPS, "t.mrk.json").unwrap();
        let ras = read_markups_json(
            &MRK_LPS
                .replace("\"LPS\"", "\"RAS\"")
                .replace("[10.0, -20.0, 30.5]", "[-10.0, 20.0, 30.5]")
                .replace("[-1.5, 2.0, 3.0]", "[1.5, -2.0, 3.0]"),
            "t.mrk.json",
        )
        .unwrap();
        assert_eq!(lps, ras);
        assert_eq!(lps.len(), 2, "the undefined point is skipped");
        assert_eq!(lps[0].label, "T1");
        assert_eq!(lps[0].point_mm, Point3::new(-10.0, 20.0, 30.5));
        assert_eq!(lps[1].label, "apex-left");
        let e = read_markups_json(&MRK_LPS.replace("[-1.5, 2.0, 3.0]", "[1, 2]"), "t.mrk.json")
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            "t.mrk.json:0: field `markups[0].controlPoints[2].position`: [1,2] is not three finite numbers"
        );
        let e = read_markups_json(&MRK_LPS.replace("\"LPS\"", "\"IJK\""), "t.mrk.json")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("`markups[0].coordinateSystem`: \"IJK\" is neither"),
            "{e}"
        );
        let e = read_markups_json("{\n\"markups\": [,]}", "t.mrk.json")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("t.mrk.json:2: not JSON"), "{e}");
    }

    #[test]
    fn fcsv_reads_its_coordinate_system_quoted_labels_and_extra_columns() {
        let text = "# Markups fiducial file version = 4.11\n\
            # CoordinateSystem = LPS\n\
            # columns = id,x,y,z,ow,ox,oy,oz,vis,sel,lock,label,desc,associatedNodeID\n\
            vtkMRMLMarkupsFiducialNode_0,10,-20,30.5,0,0,0,1,1,1,0,T1,,vtkMRMLScalarVolumeNode1\n\
            vtkMRMLMarkupsFiducialNode_1,-1.5,2,3,0,0,0,1,1,1,0,\"apex, left\",a note,,extra,columns\n";
        let t = read_fcsv(text, "t.fcsv").unwrap();
        assert_eq!(t.len(), 2);
        assert_eq!(t[0].label, "T1");
        assert_eq!(t[0].point_mm, Point3::new(-10.0, 20.0, 30.5));
        assert_eq!(t[1].label, "apex, left");
        assert_eq!(t[1].point_mm, Point3::new(1.5, -2.0, 3.0));
        // The same points in RAS (the default without the header).
        let ras = read_fcsv(
            "vtkMRMLMarkupsFiducialNode_0,-10,20,30.5,0,0,0,1,1,1,0,T1,,\n",
            "t.fcsv",
        )
        .unwrap();
        assert_eq!(ras[0].point_mm, t[0].point_mm);
        let e = read_fcsv(
            "# CoordinateSystem = LPS\nF_0,1,zz,3,0,0,0,1,1,1,0,T1,,\n",
            "t.fcsv",
        )
        .unwrap_err()
        .to_string();
        assert_eq!(e, "t.fcsv:2: column `y`: `zz` is not a finite number");
        let e = read_fcsv("# CoordinateSystem = XYZ\n", "t.fcsv")
            .unwrap_err()
            .to_string();
        assert_eq!(e, "t.fcsv:1: CoordinateSystem `XYZ` is neither RAS nor LPS");
    }
}
