//! synth-calibration → calibrate → ik, run as real processes on real files.

use std::path::Path;

use integration_tests::{run, stderr, stdout_json};

fn synth(dir: &Path, extra: &[&str]) -> serde_json::Value {
    let mut args = vec![
        "synth-calibration",
        "--out-dir",
        dir.to_str().unwrap(),
        "--json",
    ];
    args.extend_from_slice(extra);
    let out = run("tracker-feed", &args);
    assert!(out.status.success(), "{}", stderr(&out));
    stdout_json(&out)
}

fn calibrate_args(files: &serde_json::Value, out: &Path) -> Vec<String> {
    let mut args = vec!["calibrate".to_string(), "--json".into()];
    for s in files["sweeps"].as_array().unwrap() {
        args.extend(["--sweep".into(), s.as_str().unwrap().into()]);
    }
    args.extend([
        "--needle".into(),
        files["needle"].as_str().unwrap().into(),
        "--truth".into(),
        files["truth"].as_str().unwrap().into(),
        "--out".into(),
        out.to_str().unwrap().into(),
    ]);
    args
}

#[test]
fn synthetic_recording_calibrates_within_the_bounds_and_writes_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let files = synth(dir.path(), &["--seed", "42", "--markers", "5"]);
    let cal_path = dir.path().join("calibration.json");
    let out = run("registration", calibrate_args(&files, &cal_path));
    assert!(out.status.success(), "{}", stderr(&out));
    let v = stdout_json(&out);
    let e = &v["errors_vs_truth"];
    assert!(e["axis_deg"].as_f64().unwrap() < 0.1, "{e}");
    assert!(e["x_axis_deg"].as_f64().unwrap() < 1.0, "{e}");
    assert!(e["origin_mm"].as_f64().unwrap() < 1.0, "{e}");
    assert!(e["exit_angle_deg"].as_f64().unwrap() < 0.8, "{e}");
    assert_eq!(v["quality"]["tip_readings_rejected"], 1);

    let written: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&cal_path).unwrap()).unwrap();
    for key in [
        "scanner_from_robot",
        "robot_from_marker_home",
        "exit_angle_deg",
        "marker_model_mm",
        "quality",
    ] {
        assert!(!written[key].is_null(), "calibration lacks `{key}`");
    }
    assert_eq!(written["scanner_from_robot"].as_array().unwrap().len(), 4);
    assert_eq!(written["marker_model_mm"].as_array().unwrap().len(), 5);
}

#[test]
fn ik_with_a_calibration_takes_scanner_coordinates() {
    let dir = tempfile::tempdir().unwrap();
    let files = synth(
        dir.path(),
        &[
            "--seed",
            "3",
            "--robot-origin",
            "-20,35.5,-110",
            "--robot-rotation-deg",
            "10,-80,35",
        ],
    );
    // The truth file is a calibration too: the seed's target (−40, 0, 40) in
    // the robot frame, expressed in scanner coordinates, is t 0, θ 0, L 56.569.
    let truth = files["truth"].as_str().unwrap();
    let rows: Vec<Vec<f64>> = serde_json::from_value(
        serde_json::from_str::<serde_json::Value>(&std::fs::read_to_string(truth).unwrap())
            .unwrap()["scanner_from_robot"]
            .clone(),
    )
    .unwrap();
    let p = [-40.0, 0.0, 40.0, 1.0];
    let scanner: Vec<String> = (0..3)
        .map(|r| (0..4).map(|c| rows[r][c] * p[c]).sum::<f64>().to_string())
        .collect();
    let mut args = vec![
        "ik".to_string(),
        "--json".into(),
        "--calibration".into(),
        truth.into(),
        "--target".into(),
    ];
    args.extend(scanner);
    let out = run("controller", &args);
    assert!(out.status.success(), "{}", stderr(&out));
    let v = stdout_json(&out);
    assert!(v["translation_mm"].as_f64().unwrap().abs() < 1e-6, "{v}");
    assert!(v["rotation_deg"].as_f64().unwrap().abs() < 1e-6, "{v}");
    assert!(
        (v["insertion_mm"].as_f64().unwrap() - 56.569).abs() < 5e-4,
        "{v}"
    );
}

#[test]
fn one_sweep_is_refused_with_what_is_missing() {
    let dir = tempfile::tempdir().unwrap();
    let files = synth(dir.path(), &["--sweeps", "1"]);
    let out = run(
        "registration",
        calibrate_args(&files, &dir.path().join("c.json")),
    );
    assert_eq!(out.status.code(), Some(1));
    assert!(
        stderr(&out).contains("1 sweep(s) given; the axis needs at least 2 rotation sweeps"),
        "{}",
        stderr(&out)
    );
    assert!(
        !dir.path().join("c.json").exists(),
        "no calibration is written on failure"
    );
}

#[test]
fn small_arc_names_the_sweep_file() {
    let dir = tempfile::tempdir().unwrap();
    let files = synth(dir.path(), &["--arc-deg", "20"]);
    let out = run(
        "registration",
        calibrate_args(&files, &dir.path().join("c.json")),
    );
    assert_eq!(out.status.code(), Some(1));
    let err = stderr(&out);
    assert!(
        err.contains("sweep 1, marker m1: the sweep spans") && err.contains("need at least 45°"),
        "{err}"
    );
    assert!(err.contains("sweep_1.csv"), "names the file: {err}");
}

#[test]
fn bad_cell_in_a_sweep_names_file_line_and_column() {
    let dir = tempfile::tempdir().unwrap();
    let files = synth(dir.path(), &[]);
    let sweep = files["sweeps"][1].as_str().unwrap();
    let mut lines: Vec<String> = std::fs::read_to_string(sweep)
        .unwrap()
        .lines()
        .map(String::from)
        .collect();
    let mut cells: Vec<String> = lines[9].split(',').map(String::from).collect();
    cells[6] = "12..5".into(); // m2_y
    lines[9] = cells.join(",");
    std::fs::write(sweep, lines.join("\n") + "\n").unwrap();
    let out = run(
        "registration",
        calibrate_args(&files, &dir.path().join("c.json")),
    );
    assert_eq!(out.status.code(), Some(1));
    let err = stderr(&out);
    assert!(
        err.contains(&format!(
            "{sweep}:10: column `m2_y`: `12..5` is not a number"
        )),
        "{err}"
    );
}

#[test]
fn plain_least_squares_is_worse_on_the_same_files() {
    let dir = tempfile::tempdir().unwrap();
    let files = synth(dir.path(), &["--seed", "5"]);
    let robust = stdout_json(&run(
        "registration",
        calibrate_args(&files, &dir.path().join("a.json")),
    ));
    let mut args = calibrate_args(&files, &dir.path().join("b.json"));
    args.push("--plain-least-squares".into());
    let plain = stdout_json(&run("registration", &args));
    let exit = |v: &serde_json::Value| v["errors_vs_truth"]["exit_angle_deg"].as_f64().unwrap();
    let axis = |v: &serde_json::Value| v["errors_vs_truth"]["axis_deg"].as_f64().unwrap();
    assert!(
        axis(&plain) > 2.0 * axis(&robust),
        "axis robust {} plain {}",
        axis(&robust),
        axis(&plain)
    );
    assert!(
        exit(&plain) > exit(&robust),
        "exit robust {} plain {}",
        exit(&robust),
        exit(&plain)
    );
    assert_eq!(plain["quality"]["tip_readings_rejected"], 0);
}

#[test]
fn same_seed_writes_the_same_files() {
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    synth(a.path(), &["--seed", "9"]);
    synth(b.path(), &["--seed", "9"]);
    for name in ["sweep_1.csv", "sweep_3.csv", "needle.csv", "truth.json"] {
        assert_eq!(
            std::fs::read(a.path().join(name)).unwrap(),
            std::fs::read(b.path().join(name)).unwrap(),
            "{name} differs between runs with one seed"
        );
    }
}

#[test]
fn registration_process_measures_the_joints_a_sweep_was_recorded_at() {
    let dir = tempfile::tempdir().unwrap();
    let files = synth(dir.path(), &["--seed", "4"]);
    let cal = dir.path().join("cal.json");
    let out = run("registration", calibrate_args(&files, &cal));
    assert!(out.status.success(), "{}", stderr(&out));
    let sweep = files["sweeps"][1].as_str().unwrap(); // translation 20 mm
    let poses = dir.path().join("poses.csv");
    let out = run(
        "registration",
        [
            "process",
            "--feed",
            sweep,
            "--calibration",
            cal.to_str().unwrap(),
            "--out",
            poses.to_str().unwrap(),
        ],
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let recorded = std::fs::read_to_string(sweep).unwrap();
    let measured = std::fs::read_to_string(&poses).unwrap();
    let mut lines = measured.lines();
    assert_eq!(
        lines.next(),
        Some("seq,t_ns,status,translation_mm,rotation_deg,fre_mm,base_offset_mm")
    );
    let rows: Vec<Vec<String>> = lines
        .map(|l| l.split(',').map(String::from).collect())
        .collect();
    assert_eq!(
        rows.len(),
        recorded.lines().count() - 1,
        "one row per sample, refused ones included"
    );
    let header: Vec<&str> = recorded.lines().next().unwrap().split(',').collect();
    let rot_col = header.iter().position(|h| *h == "rotation_deg").unwrap();
    let mut ok = 0;
    let (mut t_sq, mut rot_sq, mut worst_t, mut worst_rot) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for (row, rec) in rows.iter().zip(recorded.lines().skip(1)) {
        let rec: Vec<&str> = rec.split(',').collect();
        assert_eq!(row[0], rec[0], "seq");
        if row[2] != "ok" {
            assert!(
                [
                    "fre_too_high",
                    "base_moved",
                    "too_few_markers",
                    "marker_jump"
                ]
                .contains(&row[2].as_str()),
                "status {}",
                row[2]
            );
            continue;
        }
        ok += 1;
        let t: f64 = row[3].parse().unwrap();
        let rot: f64 = row[4].parse().unwrap();
        let rot_recorded: f64 = rec[rot_col].parse().unwrap();
        let d = (rot - rot_recorded + 540.0).rem_euclid(360.0) - 180.0;
        t_sq += (t - 20.0).powi(2);
        rot_sq += d * d;
        worst_t = worst_t.max((t - 20.0).abs());
        worst_rot = worst_rot.max(d.abs());
    }
    // Single samples carry σ 0.12 mm marker noise (and some miss a marker):
    // the RMS is what the servo sees after averaging, the worst is bounded.
    let (t_rms, rot_rms) = ((t_sq / ok as f64).sqrt(), (rot_sq / ok as f64).sqrt());
    assert!(
        t_rms < 0.1 && worst_t < 0.5,
        "translation error RMS {t_rms:.3} mm, worst {worst_t:.3} mm"
    );
    assert!(
        rot_rms < 0.3 && worst_rot < 1.5,
        "rotation error RMS {rot_rms:.3}°, worst {worst_rot:.3}°"
    );
    // 3% spikes on each of four markers refuse about a tenth of the samples.
    assert!(ok > 150, "{ok} of 200 samples usable");
}
