//! `guidance run` end to end: real processes over real shared memory, on the
//! embedded default (simulated robot, calibration from a simulated recording,
//! built-in targets), isolated by a prefix of the test's own.

use std::collections::BTreeSet;
use std::time::{Duration, Instant};

use integration_tests::{
    Witness, assert_no_leftovers, every_reachable_target_converged, guidance, target, unique_prefix,
};
use shared_types::wire::JointSetpoint;
use transport::services::Services;

#[test]
fn closed_loop_converges_refuses_the_unreachable_target_and_accounts_for_every_sample() {
    let (report, seen, dir) = guidance(&[], true);
    // The built-in targets: 1, 2, 4 and 5 are reachable; 3 needs 45° of rotation.
    every_reachable_target_converged(&report);
    let refused = target(&report, 3);
    assert_eq!(refused["reachable"], false);
    assert!(
        refused["refused_reason"]
            .as_str()
            .unwrap()
            .contains("rotation 45.000°"),
        "{refused}"
    );
    assert_eq!(refused["setpoints_sent"], 0);
    assert!(
        !seen.contains(&3),
        "a setpoint for the refused target reached the setpoints service"
    );
    assert_eq!(
        seen,
        BTreeSet::from([1, 2, 4, 5]),
        "setpoints seen on the service"
    );

    every_sample_accounted_for(&report);
    for hop in [
        "markers_to_pose",
        "pose_to_setpoint",
        "setpoint_to_plant",
        "acquired_to_setpoint",
        "loop",
    ] {
        let h = &report["latency"][hop];
        assert!(h["count"].as_u64().unwrap() > 100, "{hop}: {h}");
        for k in ["p50_ns", "p90_ns", "p99_ns", "p999_ns", "max_ns"] {
            assert!(h[k].as_u64().unwrap() > 0, "{hop}.{k}: {h}");
        }
        assert!(
            h["p50_ns"].as_u64() <= h["p99_ns"].as_u64()
                && h["p99_ns"].as_u64() <= h["max_ns"].as_u64()
        );
        let text =
            std::fs::read_to_string(dir.path().join(format!("report.{hop}.hdr.txt"))).unwrap();
        assert!(
            text.starts_with("       Value     Percentile TotalCount"),
            "{hop}: {text}"
        );
    }
    assert!(
        report["children"]
            .as_array()
            .unwrap()
            .iter()
            .all(|c| c["clean"] == true),
        "{}",
        report["children"]
    );
    the_pipeline_cpu_was_kept_awake_and_the_cpu_is_told_per_message(&report);
}

/// Every marker sample the feed published is processed, superseded,
/// rejected or lost, and there were more than a thousand.
fn every_sample_accounted_for(report: &serde_json::Value) {
    let s = &report["samples"];
    let rejected = integration_tests::sum_of(&s["rejected"]);
    let published = s["published"].as_u64().unwrap();
    assert!(published > 1000, "{s}");
    assert_eq!(
        published,
        s["processed"].as_u64().unwrap()
            + s["superseded"].as_u64().unwrap()
            + rejected
            + s["lost"].as_u64().unwrap(),
        "every published sample is processed, superseded, rejected or lost: {s}"
    );
}

/// Beside a busy thread per CPU at normal priority, the loop loses no
/// marker sample, accounts for every one, and brings every reachable
/// target in. What the load costs in time and superseded samples is the
/// benchmark's (`scripts/control-path-side-by-side --loads`), not a test's.
#[test]
fn beside_a_busy_thread_per_cpu_no_sample_is_lost_and_every_reachable_target_converges() {
    let busy = integration_tests::BusyThreads::one_per_cpu();
    let (report, _, _dir) = guidance(&[], false);
    drop(busy);
    every_reachable_target_converged(&report);
    every_sample_accounted_for(&report);
    assert_eq!(
        report["samples"]["lost"], 0,
        "a marker sample lost under load: {}",
        report["samples"]
    );
}

/// The default placement pins the pipeline to the last CPU, kept awake by a
/// poller, and every process blocks. The CPU per message handled restates
/// the CPU per sample.
fn the_pipeline_cpu_was_kept_awake_and_the_cpu_is_told_per_message(report: &serde_json::Value) {
    let run = &report["run"];
    assert_eq!(run["placement"], "one-core");
    assert_eq!(run["pipeline_idle"], "poll");
    assert_eq!(run["wait"], "block");
    let cores = std::thread::available_parallelism().map_or(1, usize::from);
    assert_eq!(
        run["waits"],
        serde_json::json!({
            "tracker-feed": "block", "registration": "block", "controller": "block",
        })
    );
    let kept = run["kept_awake"].as_array().expect("kept_awake");
    let cpus: Vec<u64> = kept.iter().map(|k| k["cpu"].as_u64().unwrap()).collect();
    assert_eq!(cpus, vec![cores as u64 - 1], "{kept:?}");
    assert!(
        kept.iter().all(|k| k["cpu_ns"].as_u64().unwrap() > 0),
        "{kept:?}"
    );

    let per_sample = &report["cpu_ns_per_sample"];
    let per_message = &report["cpu_ns_per_message"];
    let f = |v: &serde_json::Value, k: &str| v[k].as_f64().unwrap_or_else(|| panic!("{k}: {v}"));
    let published = report["samples"]["published"].as_f64().unwrap();
    let taken = |c: &serde_json::Value| {
        c["processed"].as_f64().unwrap()
            + c["superseded"].as_f64().unwrap()
            + c["rejected"]
                .as_object()
                .unwrap()
                .values()
                .map(|v| v.as_f64().unwrap())
                .sum::<f64>()
    };
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-6 * a.abs().max(b.abs()).max(1.0);
    // Registration takes every sample it did not lose.
    let s = &report["samples"];
    let registration_took = taken(s);
    assert!(close(
        f(per_message, "registration") * registration_took,
        f(per_sample, "registration") * published
    ));
    // The controller: every pose and encoder reading it took.
    let controller_took = taken(&report["poses"]) + taken(&report["encoders"]["consumed"]);
    assert!(close(
        f(per_message, "controller") * controller_took,
        f(per_sample, "controller") * published
    ));
    // The feed's CPU is its plant's and its sends'.
    let plant = f(per_message, "tracker-feed plant");
    let publishing = f(per_message, "tracker-feed publishing");
    assert!(plant > 0.0 && publishing > 0.0, "{per_message}");
    assert!(
        close(plant + publishing, f(per_sample, "tracker-feed")),
        "{per_message} against {per_sample}"
    );
}

#[test]
fn a_fused_run_measures_the_transmissions_first_and_the_controller_takes_them() {
    let (report, _, dir) = guidance(&[], false);
    every_reachable_target_converged(&report);
    let t = &report["run"]["transmissions"];
    assert_eq!(t["source"], "measured", "{t}");
    let file = std::path::PathBuf::from(t["file"].as_str().unwrap());
    assert!(file.starts_with(dir.path().join("run")), "{t}");
    let by_joint = formats::transmissions::read_transmissions_file(&file).unwrap();
    assert!(by_joint.iter().all(Option::is_some), "{by_joint:?}");
    // Each near the simulated robot's own.
    let measured = &t["calibration"];
    for joint in measured["estimate"]["transmissions"].as_array().unwrap() {
        let k = ["translation", "rotation", "insertion"]
            .iter()
            .position(|j| joint["joint"] == *j)
            .unwrap();
        let truth = |key: &str| measured["truth"][key][k].as_f64().unwrap();
        integration_tests::assert_transmission_near(
            joint,
            [truth("scale"), truth("offset"), truth("backlash")],
        );
    }
    let log = std::fs::read_to_string(dir.path().join("run/controller.log")).unwrap();
    assert!(
        log.contains("controller: transmissions of translation, rotation, insertion from"),
        "{log}"
    );
    // Without them, nothing is measured and the controller is told nothing.
    let (report, _, dir) = guidance(&["--no-transmissions"], false);
    every_reachable_target_converged(&report);
    assert_eq!(report["run"]["transmissions"]["source"], "off");
    let log = std::fs::read_to_string(dir.path().join("run/controller.log")).unwrap();
    assert!(!log.contains("transmissions of"), "{log}");
}

#[test]
fn a_transmissions_file_that_is_not_one_stops_the_run_before_any_process_starts() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("timing.json");
    std::fs::write(
        &bad,
        r#"{"estimate": {"transmissions": [{"joint": "insertion", "scale": 0}]}}"#,
    )
    .unwrap();
    let prefix = unique_prefix("badtx");
    let bad_path = bad.to_str().unwrap();
    let out = integration_tests::run(
        "guidance",
        [
            "run",
            "--quiet",
            "--prefix",
            &prefix,
            "--transmissions",
            bad_path,
        ],
    );
    assert!(!out.status.success());
    let stderr = integration_tests::stderr(&out);
    assert!(stderr.contains("--transmissions"), "{stderr}");
    assert!(stderr.contains(&bad.display().to_string()), "{stderr}");
    assert!(stderr.contains("missing field `scale_sigma`"), "{stderr}");
    assert!(
        !stderr.contains("calibrated from"),
        "no process started: {stderr}"
    );
    assert_no_leftovers(&prefix);
}

#[test]
fn open_loop_leaves_a_millimetre_or_more_on_typical_targets() {
    let (report, _, _dir) = guidance(&["--open-loop"], false);
    let errors: Vec<f64> = [1, 2, 4, 5]
        .iter()
        .map(|id| target(&report, *id)["true_error_mm"].as_f64().unwrap())
        .collect();
    let misses = errors.iter().filter(|e| **e >= 1.0).count();
    assert!(
        misses >= 3,
        "open-loop true errors {errors:?}: fewer than 3 of 4 miss by ≥ 1 mm"
    );
}

/// The pids of live processes whose command line mentions `needle`.
fn pids_with(needle: &str) -> Vec<(u32, String)> {
    let mut found = Vec::new();
    for entry in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(cmd) = std::fs::read(entry.path().join("cmdline")) else {
            continue;
        };
        let cmd = String::from_utf8_lossy(&cmd).replace('\0', " ");
        if cmd.contains(needle) {
            found.push((pid, cmd));
        }
    }
    found
}

fn assert_no_process_of(prefix: &str) {
    assert!(
        pids_with(prefix).is_empty(),
        "left running: {:?}",
        pids_with(prefix)
    );
}

/// Starts `guidance run` in a process group of its own, as a terminal would.
fn start_in_own_group(dir: &std::path::Path, prefix: &str, extra: &[&str]) -> std::process::Child {
    use std::os::unix::process::CommandExt;
    integration_tests::bin("guidance")
        .arg("run")
        .args(extra)
        .args([
            "--quiet",
            "--duration",
            "60",
            "--prefix",
            prefix,
            "--report",
        ])
        .arg(dir.join("report.json"))
        .arg("--run-dir")
        .arg(dir.join("run"))
        .process_group(0)
        .stderr(std::fs::File::create(dir.join("guidance.log")).unwrap())
        .spawn()
        .unwrap()
}

/// The report a run started in `dir` wrote (`--report dir/report.json`).
fn read_report(dir: &std::path::Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).unwrap()).unwrap()
}

/// Waits for `child` to end, at most `limit`; panics saying `what` did not happen.
fn wait_for_exit(
    child: &mut std::process::Child,
    limit: Duration,
    what: &str,
) -> std::process::ExitStatus {
    let start = Instant::now();
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            return s;
        }
        assert!(start.elapsed() < limit, "{what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn wait_for_setpoints(prefix: &str) {
    let mut witness = Witness::<JointSetpoint>::open(prefix, Services::setpoints);
    let start = Instant::now();
    while witness.try_receive().is_none() {
        witness.wait(Duration::from_millis(50));
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "no setpoint within a minute"
        );
    }
}

/// Waits until the run's three children (registration, controller,
/// tracker-feed) are running, by their binaries: a process between fork
/// and exec still shows the launcher's command line, and a busy machine
/// once showed two of them at the first setpoint.
fn wait_for_the_children(prefix: &str) {
    let child_of = |cmd: &str| {
        let binary = cmd.split(' ').next().unwrap_or("");
        ["registration", "controller", "tracker-feed"]
            .iter()
            .any(|name| binary.ends_with(&format!("/{name}")))
    };
    let start = Instant::now();
    while pids_with(prefix)
        .iter()
        .filter(|(_, cmd)| child_of(cmd))
        .count()
        < 3
    {
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "registration, controller and tracker-feed not all running: {:?}",
            pids_with(prefix)
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn ctrl_c_stops_every_child_and_still_reports() {
    let dir = tempfile::tempdir().unwrap();
    let prefix = unique_prefix("ctrlc");
    let mut guidance = start_in_own_group(dir.path(), &prefix, &[]);
    wait_for_setpoints(&prefix);
    wait_for_the_children(&prefix);
    assert_eq!(
        pids_with(&prefix).len(),
        4,
        "guidance and its three children: {:?}",
        pids_with(&prefix)
    );
    // Ctrl-C reaches the whole foreground process group.
    let group = rustix::process::Pid::from_child(&guidance);
    rustix::process::kill_process_group(group, rustix::process::Signal::INT).unwrap();
    let status = wait_for_exit(
        &mut guidance,
        Duration::from_secs(20),
        "guidance did not stop on Ctrl-C",
    );
    let log = std::fs::read_to_string(dir.path().join("guidance.log")).unwrap();
    assert!(status.success(), "{status}: {log}");
    assert_no_process_of(&prefix);
    let report = read_report(dir.path());
    assert_eq!(report["run"]["interrupted"], true);
    for c in report["children"].as_array().unwrap() {
        assert_eq!(c["status"], "exit 0", "{c}");
    }
    assert_no_leftovers(&prefix);
}

#[test]
fn without_restarts_a_child_that_dies_is_reported_with_its_exit_status_and_the_rest_are_stopped() {
    let dir = tempfile::tempdir().unwrap();
    let prefix = unique_prefix("death");
    // With restarts off, the first death ends the run.
    let mut guidance = start_in_own_group(dir.path(), &prefix, &["--restart-limit", "0"]);
    wait_for_setpoints(&prefix);
    let (pid, _) = pids_with(&prefix)
        .into_iter()
        .find(|(_, cmd)| cmd.contains("registration run"))
        .expect("registration running");
    rustix::process::kill_process(
        rustix::process::Pid::from_raw(pid as i32).unwrap(),
        rustix::process::Signal::KILL,
    )
    .unwrap();
    let status = wait_for_exit(
        &mut guidance,
        Duration::from_secs(20),
        "guidance did not notice the death",
    );
    let log = std::fs::read_to_string(dir.path().join("guidance.log")).unwrap();
    assert_eq!(status.code(), Some(2), "{log}");
    assert!(
        log.contains("guidance: registration died (signal 9)"),
        "{log}"
    );
    assert_no_process_of(&prefix);
    let report = read_report(dir.path());
    let reg = report["children"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["process"] == "registration")
        .unwrap();
    assert_eq!(reg["status"], "signal 9");
    assert_eq!(reg["clean"], false);
    // What the killed process left in shared memory went with the run.
    assert_no_leftovers(&prefix);
}

#[test]
fn a_controller_refusing_its_targets_ends_the_run_at_once_with_its_words_and_leaves_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let prefix = unique_prefix("refused-targets");
    let targets = dir.path().join("targets.csv");
    std::fs::write(&targets, "id,x_mm,y_mm,z_mm\n1,-40,zero,50\n").unwrap();
    let mut guidance = start_in_own_group(
        dir.path(),
        &prefix,
        &["--targets", targets.to_str().unwrap()],
    );
    let status = wait_for_exit(
        &mut guidance,
        Duration::from_secs(120),
        "guidance did not end after its controller refused the targets",
    );
    let log = std::fs::read_to_string(dir.path().join("guidance.log")).unwrap();
    assert_eq!(status.code(), Some(1), "{log}");
    assert!(
        log.contains("guidance: error: controller ended during start-up (exit 1)"),
        "{log}"
    );
    assert!(
        log.contains("targets.csv:2: column `y_mm`: `zero` is not a finite number"),
        "{log}"
    );
    assert_eq!(
        log.matches("controller: error:").count(),
        1,
        "the controller's words, once, with its own prefix once: {log}"
    );
    assert_no_process_of(&prefix);
    assert_no_leftovers(&prefix);
}

#[test]
fn a_launcher_killed_with_sigkill_takes_its_children_along_and_leaves_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let prefix = unique_prefix("launcher-killed");
    let mut guidance = start_in_own_group(dir.path(), &prefix, &[]);
    wait_for_setpoints(&prefix);
    wait_for_the_children(&prefix);
    guidance.kill().unwrap();
    guidance.wait().unwrap();
    // The launcher ran no code: each child heard of its death from the
    // kernel (SIGTERM), ended cleanly, and the last one swept the prefix.
    let start = Instant::now();
    while !pids_with(&prefix).is_empty() {
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "left running: {:?}",
            pids_with(&prefix)
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let start = Instant::now();
    while !Services::new(&prefix).leftovers().is_empty() && start.elapsed() < Duration::from_secs(5)
    {
        // The children may still be on their way out of iceoryx2.
        std::thread::sleep(Duration::from_millis(20));
    }
    assert_no_leftovers(&prefix);
}

#[test]
fn a_reader_that_goes_away_costs_the_run_nothing_but_its_tables() {
    // `guidance run | head -2`: the tables' reader has gone before they
    // come. The run still ends clean, writes its report and leaves nothing
    // (a panic on the broken pipe once skipped the sweep of the prefix).
    let dir = tempfile::tempdir().unwrap();
    let prefix = unique_prefix("stdout-closed");
    let mut guidance = integration_tests::bin("guidance")
        .args(["run", "--quiet", "--prefix", &prefix, "--report"])
        .arg(dir.path().join("report.json"))
        .stdout(std::process::Stdio::piped())
        .stderr(std::fs::File::create(dir.path().join("guidance.log")).unwrap())
        .spawn()
        .unwrap();
    drop(guidance.stdout.take());
    let status = wait_for_exit(
        &mut guidance,
        Duration::from_secs(120),
        "guidance did not end with its stdout closed",
    );
    let log = std::fs::read_to_string(dir.path().join("guidance.log")).unwrap();
    assert!(status.success(), "{status}: {log}");
    let report = read_report(dir.path());
    every_reachable_target_converged(&report);
    assert_no_process_of(&prefix);
    assert_no_leftovers(&prefix);
}
