//! 3D Slicer drives the robot: `guidance run --igtl --igtl-control` serves
//! the navigation, and a scripted navigation client (pyigtl, as Slicer's
//! ProstateBRP module speaks it) runs the workflow and its error paths
//! through the real processes, in each dialect; then a POINT list drives the
//! loop through its targets. The client checks every reply; this test checks
//! what the processes report: every STOP brakes to rest within its braking
//! distance and nothing comes back (by the plant's truth), the targets the
//! navigation gave on target by the plant's truth.

use std::path::Path;
use std::time::{Duration, Instant};

use formats::calibration::Calibration;
use integration_tests::{Proc, path, python_peer, unique_prefix};
use nalgebra::{Isometry3, Point3};
use robot_model::{Joints, RobotConfig};
use shared_types::wire::{TargetEvent, TargetOutcome};

fn rows(t: &Isometry3<f64>) -> serde_json::Value {
    let h = t.to_homogeneous();
    serde_json::json!(
        (0..4)
            .map(|r| (0..4).map(|c| h[(r, c)]).collect::<Vec<_>>())
            .collect::<Vec<_>>()
    )
}

/// What the client sends: the Z-frame registration that makes the image
/// frame the scanner's (robot_from_zframe is the identity by default), two
/// reachable targets far apart, one beyond the insertion limit, and two points.
pub(crate) fn plan(calibration: &Calibration) -> serde_json::Value {
    let robot = RobotConfig::default()
        .robot_with_exit_angle(
            robot_model::ExitAngle::from_radians(calibration.exit_angle_rad).unwrap(),
        )
        .unwrap();
    let scanner = |q: Joints| calibration.scanner_from_robot * robot.tip(&q);
    let q = Joints {
        translation_mm: 15.0,
        rotation_rad: 5f64.to_radians(),
        insertion_mm: 55.0,
    };
    let q2 = Joints {
        translation_mm: 35.0,
        rotation_rad: -15f64.to_radians(),
        insertion_mm: 75.0,
    };
    let far = Joints {
        insertion_mm: 100.0,
        ..q
    };
    let mut bad_rows = rows(&calibration.scanner_from_robot);
    bad_rows[0][0] = serde_json::json!(bad_rows[0][0].as_f64().unwrap() * 1.5);
    let p = |v: Point3<f64>| serde_json::json!([v.x, v.y, v.z]);
    let points = [
        Joints {
            translation_mm: 10.0,
            rotation_rad: -5f64.to_radians(),
            insertion_mm: 45.0,
        },
        Joints {
            translation_mm: 20.0,
            rotation_rad: 8f64.to_radians(),
            insertion_mm: 60.0,
        },
    ];
    serde_json::json!({
        "clb": rows(&calibration.scanner_from_robot),
        "bad_clb": bad_rows,
        "target": p(scanner(q)),
        "target2": p(scanner(q2)),
        "far_target": p(scanner(far)),
        "retract_mm": q.insertion_mm - robot.workspace().insertion_mm.lo(),
        "points": points.iter().map(|q| p(scanner(*q))).collect::<Vec<_>>(),
    })
}

/// A served run: `guidance run --igtl-control` in `dialect` with `extra`
/// flags, its ports and calibration once it listens.
struct Served {
    run: Proc,
    report: std::path::PathBuf,
    port: u16,
    viewer_port: u16,
    calibration: Calibration,
}

/// Starts the navigation's server in `dialect` under `d`, its resources
/// named by `prefix`, with `extra` flags (a configuration), and waits until
/// it listens.
fn serve(d: &Path, prefix: &str, dialect: &str, extra: &[&str]) -> Served {
    let run_dir = d.join("run");
    let report = d.join("report.json");
    let (run_dir_s, report_s) = (path(&run_dir), path(&report));
    let mut args = integration_tests::SERVE_THE_NAVIGATION.to_vec();
    args.extend([
        "--brp-dialect",
        dialect,
        "--quiet",
        "--prefix",
        prefix,
        // A bound, not the test's clock: the run is interrupted when done.
        "--duration",
        "600",
        "--run-dir",
        &run_dir_s,
        "--report",
        &report_s,
    ]);
    args.extend(extra);
    let run = Proc::start("guidance", &args, d, "guidance");
    let port = integration_tests::read_port_file(&run_dir.join("igtl-port"), &run);
    let viewer_port = integration_tests::read_port_file(&run_dir.join("igtl-viewer-port"), &run);
    let calibration = Calibration::read_file(&run_dir.join("calibration.json")).unwrap();
    Served {
        run,
        report,
        port,
        viewer_port,
        calibration,
    }
}

/// Runs the scripted navigation client's `scenarios` against the served
/// run (`run`, its control and viewers' ports) with `plan`, and fails with
/// both logs unless it succeeds.
fn drive(
    d: &Path,
    (run, port, viewer_port): (&Proc, u16, u16),
    plan: &serde_json::Value,
    dialect: &str,
    scenarios: &[&str],
) {
    let plan_file = d.join("plan.json");
    std::fs::write(&plan_file, plan.to_string()).unwrap();
    let mut args = vec![
        port.to_string(),
        viewer_port.to_string(),
        path(&plan_file),
        dialect.to_string(),
    ];
    args.extend(scenarios.iter().map(|s| s.to_string()));
    let mut client = python_peer("navigation_client.py", &args, d, "client");
    let status = client.wait(Duration::from_secs(400));
    assert!(
        status.success(),
        "{dialect}: the navigation client failed:\n{}\n--- guidance:\n{}",
        client.log_text(),
        run.log_text()
    );
}

/// Interrupts the served run; it ends cleanly and leaves nothing of its
/// prefix behind.
fn stop_served(run: &mut Proc, prefix: &str, dialect: &str) {
    run.interrupt();
    let status = run.wait(Duration::from_secs(60));
    assert!(
        status.success(),
        "{dialect}: guidance run ended {status}:\n{}",
        run.log_text()
    );
    integration_tests::assert_no_leftovers(prefix);
}

/// Serves the navigation in `dialect`, runs the scripted client's
/// scenarios, then the POINT list, and returns the run's report (and the
/// directory that holds the run's stats).
fn serve_and_drive(dialect: &str) -> (serde_json::Value, tempfile::TempDir) {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let prefix = unique_prefix(&format!("navigation-{dialect}"));
    let mut events = integration_tests::Witness::<TargetEvent>::open(
        &prefix,
        transport::services::Services::target_events,
    );
    let Served {
        mut run,
        report,
        port,
        viewer_port,
        calibration,
        ..
    } = serve(d, &prefix, dialect, &[]);
    let plan = plan(&calibration);
    drive(
        d,
        (&run, port, viewer_port),
        &plan,
        dialect,
        &["workflow", "errors", "points"],
    );
    // The POINT list's targets, each on target by the controller's verdict.
    let points: Vec<Point3<f64>> = plan["points"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| {
            Point3::new(
                p[0].as_f64().unwrap(),
                p[1].as_f64().unwrap(),
                p[2].as_f64().unwrap(),
            )
        })
        .collect();
    let mut ended: Vec<TargetEvent> = Vec::new();
    let start = Instant::now();
    while !points.iter().all(|p| {
        ended
            .iter()
            .any(|e| (Point3::from(e.target_scanner_mm) - p).norm() < 1e-3)
    }) {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "{dialect}: the POINT list's targets did not end: {ended:?}"
        );
        events.wait(Duration::from_millis(50));
        ended.extend(events.drain());
    }
    // The witness leaves first, so the run's clean-up finds no node of its prefix.
    drop(events);
    stop_served(&mut run, &prefix, dialect);
    for p in &points {
        let e = ended
            .iter()
            .find(|e| (Point3::from(e.target_scanner_mm) - p).norm() < 1e-3)
            .unwrap();
        assert_eq!(
            e.outcome(),
            Some(TargetOutcome::Converged),
            "{dialect}: {e:?}"
        );
    }
    let report = serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    (report, dir)
}

fn check_report(dialect: &str, report: &serde_json::Value) {
    let targets = report["targets"].as_array().unwrap();
    let nav = &report["navigation"];
    assert_eq!(nav["control"], true, "{nav}");
    let sessions = nav["sessions"].as_array().unwrap();
    assert!(
        sessions.len() >= 4,
        "{dialect}: {} sessions: {nav}",
        sessions.len()
    );
    for s in sessions {
        assert_eq!(s["dialect"], dialect, "{s}");
    }
    let workflow = &sessions[0];
    let phases: Vec<&str> = workflow["phases"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p.as_str().unwrap())
        .collect();
    assert_eq!(
        phases,
        [
            "START_UP",
            "PLANNING",
            "CALIBRATION",
            "TARGETING",
            "MOVE_TO_TARGET",
            "MANUAL",
            "STOP",
            "EMERGENCY"
        ],
        "{dialect}"
    );
    assert!(nav["commands_refused"].as_u64().unwrap() >= 1, "{nav}");
    let ack = &report["latency"]["command_to_ack"];
    assert!(ack["count"].as_u64().unwrap() >= 40, "{dialect}: {ack}");
    // The figures BENCHMARKS.md quotes (`-- --nocapture`); not asserted: a
    // busy machine moves them.
    let us = |k: &str| ack[k].as_f64().unwrap() / 1e3;
    eprintln!(
        "{dialect}: command → ACK over {} commands: p50 {:.1} µs, p99 {:.1} µs, max {:.1} µs",
        ack["count"],
        us("p50_ns"),
        us("p99_ns"),
        us("max_ns")
    );
    // Every target the navigation's motions converged on, on target by the
    // plant's truth.
    let converged: Vec<&serde_json::Value> =
        targets.iter().filter(|t| t["converged"] == true).collect();
    assert!(converged.len() >= 3, "{dialect}: {targets:?}");
    for t in &converged {
        let e = t["true_error_mm"].as_f64().unwrap();
        assert!(e <= 0.5, "{dialect}: target {t}: true error {e} mm");
    }
    // A motion that moves the needle sideways while it is in is a retract
    // first, converged, then that motion: the errors scenario moves to its
    // target from where the workflow scenario left the needle in.
    let retracts: Vec<usize> = (0..targets.len())
        .filter(|&i| {
            targets[i]["label"]
                .as_str()
                .is_some_and(|l| l.ends_with(" retract"))
        })
        .collect();
    assert!(!retracts.is_empty(), "{dialect}: no retract: {targets:?}");
    for &i in &retracts {
        let retract = &targets[i];
        let label = retract["label"].as_str().unwrap();
        let of = label.trim_end_matches(" retract");
        let then = if dialect == "2021" {
            format!("{of} align")
        } else {
            of.to_string()
        };
        if retract["converged"] == true {
            let next = targets.get(i + 1).map(|t| &t["label"]);
            assert_eq!(
                next.and_then(|l| l.as_str()),
                Some(then.as_str()),
                "{dialect}: after {label}: {targets:?}"
            );
        }
    }
    assert!(
        retracts.iter().any(|&i| targets[i]["converged"] == true),
        "{dialect}: no retract converged: {targets:?}"
    );
    for label in ["P0", "P1"] {
        let t = targets
            .iter()
            .find(|t| t["label"] == label)
            .unwrap_or_else(|| panic!("{dialect}: no target {label}: {targets:?}"));
        assert_eq!(t["converged"], true, "{dialect}: {t}");
    }
}

fn controller_and_plant(dialect: &str, report: &serde_json::Value) {
    let run_dir = Path::new(report["run"]["run_dir"].as_str().unwrap());
    let read = |name: &str| -> serde_json::Value {
        let file = run_dir.join(format!("{name}.stats.json"));
        let text =
            std::fs::read_to_string(&file).unwrap_or_else(|e| panic!("{}: {e}", file.display()));
        serde_json::from_str(&text).unwrap()
    };
    // Every stop and emergency reached the controller.
    let controller = read("controller");
    let log = controller["extra"]["navigation_log"].as_array().unwrap();
    let holds = log
        .iter()
        .filter(|c| c["kind"] == "stop" || c["kind"] == "emergency")
        .count();
    assert!(holds >= 4, "{dialect}: {log:?}");
    assert!(
        log.iter().any(|c| c["kind"] == "enable"),
        "{dialect}: {log:?}"
    );
    let plant = read("tracker-feed");
    let rejected = &plant["extra"]["drive_host"]["setpoints"]["rejected"];
    assert!(
        rejected.get("drives_off").is_none(),
        "{dialect}: the plant was sent setpoints with its drives off: {rejected}"
    );
    // The plant saw the holds (STOP and EMERGENCY in the workflow, STOP,
    // EMERGENCY and the disconnect in the error paths), and by its truth
    // each STOP stopped: no motor went on further than it needs to brake
    // from the speed it had (v² / 2a at the servo's hardest braking, the
    // speed as a record reads it, good to 2 %) plus 0.1 mm (or °), and
    // nothing came back.
    let stops = plant["extra"]["stops"].as_array().unwrap();
    assert!(stops.len() >= 4, "{dialect}: the plant saw {stops:?}");
    for stop in stops.iter().filter(|s| s["status"] == "holding") {
        integration_tests::stops::check_stop_record(dialect, stop);
    }
}

#[test]
fn navigation_drives_the_robot_in_the_2021_dialect() {
    let (report, _dir) = serve_and_drive("2021");
    check_report("2021", &report);
    controller_and_plant("2021", &report);
}

#[test]
fn navigation_drives_the_robot_in_the_2013_dialect() {
    let (report, _dir) = serve_and_drive("2013");
    check_report("2013", &report);
    controller_and_plant("2013", &report);
}

/// The 2021 session with a needle that bends in tissue (`[needle]` at its
/// defaults): MOVE_TO_TARGET's insert goes to the controller's compensated
/// strategy. The client (`needle` scenario) sees the workflow as before,
/// CURRENT_POSITION the observed tip near the target; the viewers' STATUS
/// names each insertion; by the plant's truth the tip ends on the target
/// where the tissue pushed it, with no sweep.
#[test]
fn navigation_inserts_a_needle_that_bends_in_tissue_in_the_2021_dialect() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let config = d.join("needle.toml");
    std::fs::write(&config, "[needle]\n").unwrap();
    let prefix = unique_prefix("navigation-needle");
    let served = serve(d, &prefix, "2021", &["--config", &path(&config)]);
    let Served {
        mut run,
        report,
        port,
        viewer_port,
        calibration,
        ..
    } = served;
    let mut plan = plan(&calibration);
    // The workflow aligns with the tip at the standoff, out of tissue.
    let needled = RobotConfig::read_file(Some(&config)).unwrap();
    let needle = needled.needle.as_ref().unwrap();
    let standoff = needle.standoff_insertion_mm();
    let push = needle.target_push_mm.hypot(needle.target_push_lateral_mm);
    plan["needle_retract_mm"] = serde_json::json!(55.0 - standoff);
    // Out of tissue, a tip reading's noise (0.2 mm an axis) five times
    // over; on target, the push, the strategy's p90 bar with the model
    // wrong (1.5 mm: one run's error is a draw of the tissue) and the
    // noise.
    plan["needle_align_mm"] = serde_json::json!(1.0);
    plan["needle_miss_mm"] = serde_json::json!(push + 1.5 + 1.0);
    drive(d, (&run, port, viewer_port), &plan, "2021", &["needle"]);
    stop_served(&mut run, &prefix, "2021");
    let said: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("client.out")).unwrap()).unwrap();
    let statuses: Vec<&str> = said["needle"]["scenario"]["viewer_statuses"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|s| s.as_str())
        .collect();
    assert!(
        statuses
            .iter()
            .any(|s| s.contains("insertion 1 of 3: predicted miss")),
        "the viewers' STATUS names the insertions: {statuses:?}"
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    let needle = &report["needle"];
    assert_eq!(needle["strategy"], "compensated", "{needle}");
    let targets = needle["targets"].as_array().unwrap();
    assert_eq!(targets.len(), 1, "the one insert: {needle}");
    let t = &targets[0];
    let insertions = t["insertions"].as_array().unwrap();
    assert!((1..=3).contains(&insertions.len()), "{t}");
    // Re-inserted only where it judged a miss past the tolerance, and
    // each one drawn back is told so on the viewers' STATUS.
    for (i, insertion) in insertions.iter().enumerate() {
        let last = i + 1 == insertions.len();
        assert_eq!(insertion["retracted"], !last, "{t}");
        if !last {
            let told = format!("insertion {} of 3: predicted miss", i + 1);
            assert!(
                statuses
                    .iter()
                    .any(|s| s.contains(&told) && s.contains("drawn back for another insertion")),
                "{told}: {statuses:?}"
            );
        }
    }
    assert!(t["sweep_mm"].as_f64().unwrap() <= 0.05, "{t}");
    let error = t["true_error_mm"].as_f64().unwrap();
    assert!(
        error <= 1.5,
        "the bent tip {error} mm from the pushed target: {t}"
    );
    // RETRACT_NEEDLE's motion, the insertion alone, came to rest.
    let log: Vec<&str> = report["navigation"]["sessions"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|s| {
            s["log"]
                .as_array()
                .unwrap()
                .iter()
                .filter_map(|l| l.as_str())
        })
        .collect();
    assert!(
        log.iter().any(|l| l.contains("(Withdraw) converged")),
        "{log:?}"
    );
    eprintln!(
        "needle session: {} insertion(s), true error {error:.3} mm, CURRENT_POSITION {:.3} mm from the target it was given",
        insertions.len(),
        said["needle"]["scenario"]["miss_mm"]
    );
}
