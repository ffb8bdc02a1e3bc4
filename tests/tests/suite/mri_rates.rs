//! The loop at the rates an MR scanner tracks at (1–20 Hz, 50–500 ms late),
//! through the real processes over real shared memory: `guidance run` on
//! the embedded default, the simulated scanner slowed and delayed. The
//! tests assert accuracy, convergence, accounting and what is refused;
//! never a time.

use integration_tests::{
    calibrate_default_robot, every_reachable_target_converged, guidance, run, stderr, stdout_json,
};

/// Every encoder reading published is read by the controller (processed,
/// refused, lost in a gap of its sequence) or published before its first
/// read or after its last; and every marker sample is in a class.
fn everything_accounted_for(report: &serde_json::Value) {
    let e = &report["encoders"];
    let c = &e["consumed"];
    let rejected = integration_tests::sum_of(&c["rejected"]);
    let n = |v: &serde_json::Value| v.as_u64().unwrap();
    assert!(n(&c["processed"]) > 0, "{e}");
    assert_eq!(
        n(&c["processed"])
            + n(&c["superseded"])
            + rejected
            + n(&c["lost"])
            + n(&e["before_first_read"])
            + n(&e["after_last_read"]),
        n(&e["published"]),
        "{e}"
    );
    let a = &report["run"]["audit"];
    let a_rejected = integration_tests::sum_of(&a["rejected"]);
    assert_eq!(
        n(&a["processed"]) + n(&a["superseded"]) + a_rejected + n(&a["in_gaps"]),
        n(&a["published"]),
        "{a}"
    );
}

/// The stats a process of the run wrote, from the run directory.
fn stats(dir: &tempfile::TempDir, process: &str) -> serde_json::Value {
    let path = dir.path().join("run").join(format!("{process}.stats.json"));
    serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap()
}

#[test]
fn ten_hertz_150_ms_late_every_reachable_target_converges() {
    let (report, _, _dir) = guidance(&["--rate", "10", "--tracking-latency-ms", "150"], false);
    every_reachable_target_converged(&report);
    everything_accounted_for(&report);
    assert_eq!(report["run"]["servo"], "fused");
    assert!(
        report["run"]["needle_insertions"].is_null(),
        "no [needle], no tissue"
    );
}

/// `guidance run` with `[needle]` at its defaults, 10 Hz and 150 ms late,
/// with the needle strategy `strategy` (none: the default, compensated).
fn needle_run(strategy: Option<&str>) -> serde_json::Value {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("needle.toml");
    std::fs::write(&config, "[needle]\n").unwrap();
    let config = config.display().to_string();
    let mut args = vec![
        "--rate",
        "10",
        "--tracking-latency-ms",
        "150",
        "--config",
        &config,
    ];
    if let Some(s) = strategy {
        args.extend(["--needle-strategy", s]);
    }
    let (report, _, _run) = guidance(&args, false);
    everything_accounted_for(&report);
    let needle = &report["needle"];
    assert_eq!(needle["strategy"], strategy.unwrap_or("compensated"));
    // Every reachable built-in target, each with its insertions, the true
    // error of each, the curvature estimated against the true one, the
    // target's push and the sweep; the unreachable one refused as before.
    let targets = needle["targets"].as_array().expect("the needle's targets");
    let ids: Vec<u64> = targets
        .iter()
        .map(|t| t["target"].as_u64().unwrap())
        .collect();
    assert_eq!(ids, [1, 2, 4, 5], "{needle}");
    assert_eq!(integration_tests::target(&report, 3)["reachable"], false);
    for t in targets {
        let insertions = t["insertions"].as_array().unwrap();
        assert!((1..=3).contains(&insertions.len()), "{t}");
        for i in insertions {
            for key in [
                "true_error_mm",
                "true_curvature_per_mm",
                "estimated_curvature_per_mm",
                "target_displacement_mm",
                "sweep_mm",
            ] {
                assert!(i[key].as_f64().is_some(), "{key} of {i}");
            }
            assert!(
                i["target_displacement_mm"].as_f64().unwrap() > 0.0,
                "pushed: {i}"
            );
        }
        // No sweep: translation and rotation never move with the tip in.
        assert!(t["sweep_mm"].as_f64().unwrap() <= 0.05, "{t}");
    }
    report
}

/// The needle in tissue through the real processes: aimed straight, the
/// bend and the push put the tip 2 mm or more from the target at the
/// median; compensated, within 0.7 mm (the goals, per run).
#[test]
fn with_the_needle_in_tissue_the_compensated_strategy_lands_where_the_straight_one_misses() {
    let straight = needle_run(Some("straight"));
    let n = &straight["needle"];
    for t in n["targets"].as_array().unwrap() {
        assert_eq!(t["insertions"].as_array().unwrap().len(), 1, "{t}");
    }
    let median = n["true_error_median_mm"].as_f64().unwrap();
    eprintln!("straight: median true error {median:.3} mm (`-- --nocapture`)");
    assert!(median >= 2.0, "straight: median {median} mm: {n}");

    let compensated = needle_run(None);
    let n = &compensated["needle"];
    let median = n["true_error_median_mm"].as_f64().unwrap();
    eprintln!("compensated: median true error {median:.3} mm");
    assert!(median <= 0.7, "compensated: median {median} mm: {n}");
    // What it drew back it did for a predicted miss past the tolerance.
    for t in n["targets"].as_array().unwrap() {
        for i in t["insertions"].as_array().unwrap() {
            if i["retracted"] == true {
                assert!(i["predicted_miss_mm"].as_f64().unwrap() > 0.6, "{i}");
            }
        }
    }
}

#[test]
fn one_hertz_500_ms_late_every_reachable_target_converges() {
    let (report, _, _dir) = guidance(&["--rate", "1", "--tracking-latency-ms", "500"], false);
    every_reachable_target_converged(&report);
    everything_accounted_for(&report);
}

#[test]
fn arrival_stamps_are_timed_by_a_temporal_calibration_and_the_loop_converges() {
    let (report, _, _dir) = guidance(
        &[
            "--rate",
            "10",
            "--tracking-latency-ms",
            "150",
            "--stamps",
            "arrival",
        ],
        false,
    );
    let timed = &report["run"]["temporal_calibration"];
    let delay = timed["delay_ms"].as_f64().unwrap();
    // The bound a real robot's calibration is held to (acceptance_ros2_control.rs).
    assert!((delay - 150.0).abs() <= 5.0, "{timed}");
    assert_eq!(timed["true_delay_ms"], 150.0);
    assert_eq!(report["run"]["tracking_delay_ms"].as_f64(), Some(delay));
    every_reachable_target_converged(&report);
}

#[test]
fn the_temporal_calibration_recovers_150_ms_at_10_hz_within_10_ms() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let calibration = calibrate_default_robot(d);
    let rec = d.join("rec");
    let out = run(
        "tracker-feed",
        [
            "synth-temporal",
            "--json",
            "--out-dir",
            rec.to_str().unwrap(),
            "--rate",
            "10",
            "--tracking-latency-ms",
            "150",
        ],
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let files = stdout_json(&out);
    let out = run(
        "registration",
        [
            "temporal-calibrate",
            "--json",
            "--feed",
            files["feed"].as_str().unwrap(),
            "--joints",
            files["joints"].as_str().unwrap(),
            "--truth",
            files["truth"].as_str().unwrap(),
            "--calibration",
            calibration.to_str().unwrap(),
        ],
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let r = stdout_json(&out);
    let e = &r["estimate"];
    assert!(r["error_ms"].as_f64().unwrap().abs() <= 10.0, "{r}");
    assert!(
        (e["delay_ms"].as_f64().unwrap() - 150.0).abs() <= 10.0,
        "{r}"
    );
    // The seeded recording's figure is 0.1 ms; weighing the noisy tip
    // readings as much as the marker-tracked joints made it 0.6 ms.
    assert!(e["delay_sigma_ms"].as_f64().unwrap() < 0.5, "{r}");
    assert_eq!(r["truth"]["delay_ms"], 150.0);
    // The same fit measures each drive's transmission, the insertion's too
    // (from the tip readings): the simulator's actuator errors, within
    // what a seeded 40 s recording at 10 Hz resolves.
    let transmissions = e["transmissions"].as_array().unwrap();
    let joints: Vec<&str> = transmissions
        .iter()
        .map(|t| t["joint"].as_str().unwrap())
        .collect();
    assert_eq!(joints, ["translation", "rotation", "insertion"], "{r}");
    for (j, t) in transmissions.iter().enumerate() {
        let truth = |k: &str| r["truth"][k][j].as_f64().unwrap();
        let value = |k: &str| t[k].as_f64().unwrap_or_else(|| panic!("{k}: {t}"));
        assert!((value("scale") - truth("scale")).abs() < 0.01, "{t}");
        assert!((value("offset") - truth("offset")).abs() < 0.3, "{t}");
        assert!((value("backlash") - truth("backlash")).abs() < 0.1, "{t}");
        assert!(
            value("scale_sigma") > 0.0 && value("scale_sigma") < 0.005,
            "{t}"
        );
        assert!(
            value("backlash_sigma") > 0.0 && value("backlash_sigma") < 0.1,
            "{t}"
        );
    }

    // A recording without motion cannot be timed, and says so.
    let still = d.join("still.csv");
    let joints = std::fs::read_to_string(files["joints"].as_str().unwrap()).unwrap();
    let mut lines = joints.lines();
    let mut text = format!("{}\n", lines.next().unwrap());
    for (i, _) in lines.enumerate() {
        text.push_str(&format!("{i},{},1.0,2.0,3.0\n", i as u64 * 1_000_000));
    }
    std::fs::write(&still, text).unwrap();
    let out = run(
        "registration",
        [
            "temporal-calibrate",
            "--feed",
            files["feed"].as_str().unwrap(),
            "--joints",
            still.to_str().unwrap(),
            "--calibration",
            calibration.to_str().unwrap(),
        ],
    );
    assert_eq!(out.status.code(), Some(1));
    assert!(
        stderr(&out).contains("no joint moved enough to time"),
        "{}",
        stderr(&out)
    );
}

#[test]
fn a_stale_one_hertz_tracker_is_noticed_after_its_period_and_latency_and_the_robot_holds_still() {
    let (report, _, dir) = guidance(
        &[
            "--rate",
            "1",
            "--tracking-latency-ms",
            "500",
            "--tracking-stops-after",
            "5",
            "--duration",
            "12",
        ],
        false,
    );
    let controller = stats(&dir, "controller");
    let spells = controller["extra"]["hold_spells"].as_array().unwrap();
    let stale: Vec<&serde_json::Value> = spells
        .iter()
        .filter(|s| s["reason"] == "tracking_stale")
        .collect();
    assert!(!stale.is_empty(), "the controller never held: {spells:?}");
    for s in &stale {
        // Not after 200 ms: after the tracker's period (1 s) and its
        // latency (0.5 s), and a margin.
        let since_acquired = s["since_last_acquired_ms"].as_f64().unwrap();
        let since_pose = s["since_last_pose_ms"].as_f64().unwrap();
        assert!(since_acquired >= 1500.0, "{s}");
        assert!(since_pose >= 1000.0, "{s}");
        assert!(
            (1000.0..=3000.0).contains(&s["stale_after_ms"].as_f64().unwrap()),
            "{s}"
        );
    }
    // Holding on the encoders: the motors stay where they were, to within a
    // count of the encoders (0.001 mm, 0.001°).
    let feed = stats(&dir, "tracker-feed");
    let holds = &feed["extra"]["holds"];
    assert!(holds["spells"].as_u64().unwrap() >= 1, "{holds}");
    for m in holds["max_motion"].as_array().unwrap() {
        assert!(
            m.as_f64().unwrap() <= 0.0015,
            "moved while holding: {holds}"
        );
    }
    // The encoders went on: the controller read them to the end.
    everything_accounted_for(&report);
}

#[test]
fn poses_older_than_the_encoder_history_are_counted_too_old_and_not_used() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("short-history.toml");
    std::fs::write(&config, "[servo]\nencoder_history_s = 0.2\n").unwrap();
    let (report, _, _run) = guidance(
        &[
            "--rate",
            "10",
            "--tracking-latency-ms",
            "500",
            "--duration",
            "4",
            "--config",
            config.to_str().unwrap(),
        ],
        false,
    );
    let poses = &report["poses"];
    // Every usable pose is half a second old, older than the 0.2 s history.
    assert!(
        poses["rejected"]["too_old"].as_u64().unwrap() >= 1,
        "{poses}"
    );
    assert_eq!(poses["processed"], 0, "{poses}");
}

#[test]
fn a_tracker_whose_stamps_run_ahead_is_refused_by_name() {
    let (report, _, dir) = guidance(
        &[
            "--rate",
            "50",
            "--stamp-offset-ms",
            "1000",
            "--duration",
            "3",
        ],
        false,
    );
    let samples = &report["samples"];
    assert!(
        samples["rejected"]["stamp_ahead"].as_u64().unwrap() >= 1,
        "{samples}"
    );
    assert_eq!(samples["processed"], 0, "{samples}");
    let log = std::fs::read_to_string(dir.path().join("run").join("registration.log")).unwrap();
    assert!(log.contains("stamp_ahead"), "{log}");
}

#[test]
fn rate_and_latency_flags_that_make_no_sense_are_refused_by_name() {
    for (args, named) in [
        (vec!["--rate", "0"], "--rate 0"),
        (vec!["--rate", "-10"], "--rate -10"),
        (
            vec!["--tracking-latency-ms", "-5"],
            "--tracking-latency-ms -5",
        ),
        (
            vec!["--tracking-jitter-ms", "-1"],
            "--tracking-jitter-ms -1",
        ),
        (
            vec!["--tracking-stops-after", "0"],
            "--tracking-stops-after 0",
        ),
        (vec!["--encoder-rate", "-1"], "--encoder-rate -1"),
        (vec!["--tracking-delay-ms", "-3"], "--tracking-delay-ms -3"),
        (vec!["--encoder-rate", "0"], "--encoder-rate 0"),
        (
            vec!["--needle-strategy", "straight"],
            "--needle-strategy straight: the robot configuration has no [needle]",
        ),
    ] {
        let mut all = vec!["run", "--quiet"];
        all.extend(&args);
        let out = run("guidance", &all);
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
        assert!(err.contains(named), "{args:?}: no `{named}` in {err}");
    }
    let out = run("tracker-feed", ["sim", "--tracking-latency-ms", "-5"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(
        stderr(&out).contains("--tracking-latency-ms -5"),
        "{}",
        stderr(&out)
    );
}

#[test]
fn encoders_are_recorded_and_replayed_beside_the_markers_and_counted() {
    use formats::joints::read_joints_file;
    use integration_tests::{Proc, unique_prefix};
    use std::time::Duration;
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let p = |name: &str| d.join(name).display().to_string();
    let stats_of = |name: &str| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(d.join(name)).unwrap()).unwrap()
    };

    // The simulated robot's encoders, recorded beside its markers.
    let live = unique_prefix("joints-live");
    let mut recorder = Proc::start(
        "tracker-feed",
        &[
            "record",
            "--out",
            &p("rec.csv"),
            "--joints-out",
            &p("joints.csv"),
            "--idle-exit",
            "1",
            "--prefix",
            &live,
            "--stats",
            &p("record.json"),
        ],
        d,
        "record",
    );
    let mut sim = Proc::start(
        "tracker-feed",
        &[
            "sim",
            "--duration",
            "2",
            "--wait-for-subscribers",
            "1",
            "--prefix",
            &live,
            "--stats",
            &p("sim.json"),
        ],
        d,
        "sim",
    );
    sim.wait_ok(Duration::from_secs(60));
    recorder.wait_ok(Duration::from_secs(60));
    let published = stats_of("sim.json")["extra"]["joint_states_published"]
        .as_u64()
        .unwrap();
    let counts = &stats_of("record.json")["extra"]["joint_states"];
    let recorded = read_joints_file(&d.join("joints.csv")).unwrap();
    assert_eq!(
        counts["processed"].as_u64().unwrap(),
        recorded.len() as u64,
        "{counts}"
    );
    assert!(!recorded.is_empty());
    assert!(
        recorded.len() as u64 + counts["lost"].as_u64().unwrap() <= published,
        "{counts} of {published}"
    );
    assert!(
        recorded
            .windows(2)
            .all(|w| w[0].seq < w[1].seq && w[0].t_ns <= w[1].t_ns)
    );

    // Replayed on the recorded clock, and recorded again: every reading
    // published, and each one recorded is the original of its seq.
    let again = unique_prefix("joints-replay");
    let mut recorder = Proc::start(
        "tracker-feed",
        &[
            "record",
            "--out",
            &p("rec2.csv"),
            "--joints-out",
            &p("joints2.csv"),
            "--idle-exit",
            "1",
            "--prefix",
            &again,
        ],
        d,
        "record2",
    );
    let mut replay = Proc::start(
        "tracker-feed",
        &[
            "replay",
            &p("rec.csv"),
            "--joints",
            &p("joints.csv"),
            "--as-recorded",
            "--wait-for-subscribers",
            "1",
            "--prefix",
            &again,
            "--stats",
            &p("replay.json"),
        ],
        d,
        "replay",
    );
    replay.wait_ok(Duration::from_secs(60));
    recorder.wait_ok(Duration::from_secs(60));
    assert_eq!(
        stats_of("replay.json")["extra"]["joint_states_published"].as_u64(),
        Some(recorded.len() as u64)
    );
    let replayed = read_joints_file(&d.join("joints2.csv")).unwrap();
    assert!(!replayed.is_empty());
    for r in &replayed {
        let original = recorded
            .iter()
            .find(|o| o.seq == r.seq)
            .expect("a recorded seq");
        assert_eq!(r.joints, original.joints, "seq {}", r.seq);
    }
}
