//! The controller's workspace, fk and ik command lines, run as real processes.

use integration_tests::{run, stderr, stdout_json};

fn close(v: &serde_json::Value, expected: f64, tol: f64) -> bool {
    v.as_f64().is_some_and(|x| (x - expected).abs() <= tol)
}

#[test]
fn workspace_with_the_seed_defaults() {
    let out = run("controller", ["workspace", "--json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let v = stdout_json(&out);
    let pair = |k: &str, lo: f64, hi: f64| close(&v[k][0], lo, 5e-4) && close(&v[k][1], hi, 5e-4);
    assert!(pair("translation_mm", 0.0, 40.0), "{v}");
    assert!(pair("rotation_deg", -26.565, 26.565), "{v}");
    assert!(pair("insertion_mm", 28.284, 84.853), "{v}");
    assert!(close(&v["exit_angle_deg"], 45.0, 1e-12), "{v}");
}

#[test]
fn workspace_from_a_configuration_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("robot.toml");
    std::fs::write(
        &path,
        "exit_angle_deg = 30.0\n[limits]\nrotation_deg = [-10.0, 15.0]\n",
    )
    .unwrap();
    let v = stdout_json(&run(
        "controller",
        ["workspace", "--json", "--config", path.to_str().unwrap()],
    ));
    assert!(
        close(&v["rotation_deg"][0], -10.0, 1e-9) && close(&v["rotation_deg"][1], 15.0, 1e-9),
        "{v}"
    );
    // Insertion follows from the anatomy at 30°: (15 + 5) / sin 30° = 40.
    assert!(close(&v["insertion_mm"][0], 40.0, 1e-9), "{v}");
    assert!(close(&v["exit_angle_deg"], 30.0, 1e-12), "{v}");
}

#[test]
fn bad_configuration_names_the_file_and_field() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("robot.toml");
    std::fs::write(&path, "[limits]\ntranslation_mm = [40.0, 0.0]\n").unwrap();
    let out = run(
        "controller",
        ["workspace", "--config", path.to_str().unwrap()],
    );
    assert_eq!(out.status.code(), Some(1));
    let err = stderr(&out);
    assert!(
        err.contains("robot.toml")
            && err.contains("limits.translation_mm")
            && err.contains("not a range"),
        "{err}"
    );
}

#[test]
fn ik_of_the_seed_ground_truth() {
    let out = run("controller", ["ik", "--target", "-40", "0", "40", "--json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let v = stdout_json(&out);
    assert_eq!(v["reachable"], true);
    assert!(close(&v["translation_mm"], 0.0, 1e-9), "{v}");
    assert!(close(&v["rotation_deg"], 0.0, 1e-9), "{v}");
    assert!(close(&v["insertion_mm"], 56.569, 5e-4), "{v}");
}

#[test]
fn ik_refuses_the_target_on_the_axis_with_exit_three() {
    let out = run("controller", ["ik", "--target", "0", "0", "40", "--json"]);
    assert_eq!(out.status.code(), Some(3));
    let v = stdout_json(&out);
    assert_eq!(v["reachable"], false);
    assert_eq!(v["joint"], "axis");
    let reason = v["reason"].as_str().unwrap();
    assert!(reason.contains("rotation axis"), "{reason}");
    assert!(stderr(&out).contains(reason), "reason also on stderr");
}

#[test]
fn ik_names_the_joint_and_the_amount_out_of_range() {
    // θ = atan2(40, 40) = 45°, 18.435° past the 26.565° limit.
    let out = run(
        "controller",
        ["ik", "--target", "-40", "-40", "60", "--json"],
    );
    assert_eq!(out.status.code(), Some(3));
    let v = stdout_json(&out);
    assert_eq!(v["joint"], "rotation");
    assert!(close(&v["violations"][0]["excess"], 18.435, 5e-4), "{v}");
    assert!(
        v["reason"].as_str().unwrap().contains("18.435° above"),
        "{v}"
    );
    // Too far back: t = 20 − 40 = −20 mm.
    let v = stdout_json(&run(
        "controller",
        ["ik", "--target", "-40", "0", "20", "--json"],
    ));
    assert_eq!(v["joint"], "translation");
    assert!(close(&v["violations"][0]["excess"], -20.0, 1e-9), "{v}");
}

#[test]
fn fk_then_ik_round_trips_through_the_command_line() {
    let v = stdout_json(&run(
        "controller",
        [
            "fk",
            "--translation",
            "12.5",
            "--rotation",
            "-15",
            "--insertion",
            "60",
            "--json",
        ],
    ));
    let tip: Vec<String> = (0..3)
        .map(|i| v["tip_mm"][i].as_f64().unwrap().to_string())
        .collect();
    assert_eq!(v["within_workspace"], true);
    let mut args = vec!["ik".to_string(), "--json".into(), "--target".into()];
    args.extend(tip);
    let back = stdout_json(&run("controller", &args));
    assert!(close(&back["translation_mm"], 12.5, 1e-9), "{back}");
    assert!(close(&back["rotation_deg"], -15.0, 1e-9), "{back}");
    assert!(close(&back["insertion_mm"], 60.0, 1e-9), "{back}");
}

#[test]
fn frame_of_three_markers_and_refusal_of_a_collinear_set() {
    let out = run(
        "registration",
        [
            "frame", "--marker", "-1.5,2,3", "--marker", "10,0,0", "--marker", "0,10,0", "--json",
        ],
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let v = stdout_json(&out);
    let m = &v["scanner_from_marker"];
    assert!(
        close(&m[3][3], 1.0, 0.0) && close(&m[3][0], 0.0, 0.0),
        "{v}"
    );
    // Origin at the centroid: ((−1.5 + 10 + 0)/3, (2 + 0 + 10)/3, (3 + 0 + 0)/3).
    assert!(
        close(&m[0][3], 8.5 / 3.0, 1e-12)
            && close(&m[1][3], 4.0, 1e-12)
            && close(&m[2][3], 1.0, 1e-12),
        "{v}"
    );
    let out = run(
        "registration",
        [
            "frame", "--marker", "0,0,0", "--marker", "1,0,0", "--marker", "2,0,0",
        ],
    );
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("collinear"), "{}", stderr(&out));
    let out = run(
        "registration",
        ["frame", "--marker", "0,0,0", "--marker", "1,0"],
    );
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("`1,0` has 2 value(s); expected X,Y,Z"),
        "{}",
        stderr(&out)
    );
}

/// The same targets as a CSV, as Slicer markups JSON in LPS and in RAS, and
/// as an `.fcsv` in LPS: `controller targets` (the check before a run) puts
/// each at the same robot-frame point, by the same calibration, and keeps
/// the labels.
#[test]
fn markups_files_give_the_same_robot_frame_targets_as_the_csv() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let calibration = integration_tests::calibrate_default_robot(d);
    // RAS points (scanner frame) and their labels.
    let points = [
        ("T1", [-20.5, 30.0, 160.25]),
        ("apex-left", [5.0, -2.5, 150.0]),
        ("7", [-35.0, 10.0, 170.0]),
    ];
    let csv: String = std::iter::once("id,x_mm,y_mm,z_mm\n".to_string())
        .chain(
            points
                .iter()
                .map(|(l, [x, y, z])| format!("{l},{x},{y},{z}\n")),
        )
        .collect();
    let control_points = |lps: bool| -> Vec<serde_json::Value> {
        let mut v: Vec<serde_json::Value> = points
            .iter()
            .enumerate()
            .map(|(i, (l, [x, y, z]))| {
                let p = if lps { [-x, -y, *z] } else { [*x, *y, *z] };
                serde_json::json!({"id": (i + 1).to_string(), "label": l, "position": p, "positionStatus": "defined"})
            })
            .collect();
        // Not placed: skipped.
        v.insert(1, serde_json::json!({"id": "9", "label": "unplaced", "position": [0, 0, 0], "positionStatus": "undefined"}));
        v
    };
    let mrk = |system: &str| {
        serde_json::json!({"markups": [{"type": "Fiducial", "coordinateSystem": system,
            "controlPoints": control_points(system == "LPS")}]})
        .to_string()
    };
    let fcsv: String = [
        "# Markups fiducial file version = 4.11\n".to_string(),
        "# CoordinateSystem = LPS\n".into(),
        "# columns = id,x,y,z,ow,ox,oy,oz,vis,sel,lock,label,desc,associatedNodeID\n".into(),
    ]
    .into_iter()
    .chain(points.iter().enumerate().map(|(i, (l, [x, y, z]))| {
        format!(
            "vtkMRMLMarkupsFiducialNode_{i},{},{},{z},0,0,0,1,1,1,0,\"{l}\",\"a, note\",,extra\n",
            -x, -y
        )
    }))
    .collect();
    let files = [
        ("targets.csv", csv),
        ("lps.mrk.json", mrk("LPS")),
        ("ras.mrk.json", mrk("RAS")),
        ("targets.fcsv", fcsv),
    ];
    let mut listed = Vec::new();
    for (name, text) in &files {
        let file = d.join(name);
        std::fs::write(&file, text).unwrap();
        let out = run(
            "controller",
            [
                "targets",
                "--json",
                "--targets",
                file.to_str().unwrap(),
                "--calibration",
                calibration.to_str().unwrap(),
            ],
        );
        assert!(out.status.success(), "{name}: {}", stderr(&out));
        let rows: Vec<serde_json::Value> = String::from_utf8(out.stdout)
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        listed.push((name, rows));
    }
    let (_, csv_rows) = &listed[0];
    assert_eq!(csv_rows.len(), 3);
    let labels: Vec<&str> = csv_rows
        .iter()
        .map(|r| r["label"].as_str().unwrap())
        .collect();
    assert_eq!(labels, ["T1", "apex-left", "7"]);
    // A numeric label keeps its number; the others follow it.
    let ids: Vec<u64> = csv_rows.iter().map(|r| r["id"].as_u64().unwrap()).collect();
    assert_eq!(ids, [8, 9, 7]);
    for (name, rows) in &listed[1..] {
        assert_eq!(rows.len(), 3, "{name}");
        for (a, b) in csv_rows.iter().zip(rows) {
            assert_eq!(a["label"], b["label"], "{name}");
            assert_eq!(a["id"], b["id"], "{name}");
            for k in 0..3 {
                let (x, y) = (
                    a["robot_mm"][k].as_f64().unwrap(),
                    b["robot_mm"][k].as_f64().unwrap(),
                );
                assert!((x - y).abs() < 1e-9, "{name}: {a} vs {b}");
            }
        }
    }
}
