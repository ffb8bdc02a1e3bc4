//! `kill -9` in the middle of `guidance run`: the others notice and hold, the
//! launcher restarts the dead process (iceoryx2's dead-node cleanup removes
//! what it left), the loop converges again, and the report accounts for
//! every marker sample.

use std::path::Path;
use std::time::{Duration, Instant};

use integration_tests::Proc;
use shared_types::wire::TargetEvent;

/// The pid of the running `binary` whose command line contains `needle`.
fn find_pid(binary: &str, needle: &str) -> Option<i32> {
    for entry in std::fs::read_dir("/proc").ok()? {
        let entry = entry.ok()?;
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<i32>() else {
            continue;
        };
        let Ok(cmdline) = std::fs::read(entry.path().join("cmdline")) else {
            continue;
        };
        let args: Vec<String> = cmdline
            .split(|&b| b == 0)
            .map(|a| String::from_utf8_lossy(a).into_owned())
            .collect();
        let is_binary = args
            .first()
            .is_some_and(|a| Path::new(a).file_name().is_some_and(|f| f == binary));
        // The launcher writes its children's flags as `--prefix=PREFIX`.
        let named = |a: &String| a == needle || a.split_once('=').is_some_and(|(_, v)| v == needle);
        if is_binary && args.iter().any(named) {
            return Some(pid);
        }
    }
    None
}

struct Outcome {
    report: serde_json::Value,
    log: String,
    run_dir: std::path::PathBuf,
    _dir: tempfile::TempDir,
}

/// When the victim is killed.
#[derive(Clone, Copy)]
enum KillAt {
    /// This long after the feed started: somewhere in the loop.
    AfterFeedStart(Duration),
    /// Once target 2 has ended: targets 1 and 2 are done, 4 and 5 to come.
    TargetTwoEnded,
}

/// Runs `guidance run` on the built-in targets, kills `victim` with SIGKILL
/// at `when`, and waits for the run to end.
fn run_and_kill(victim: &str, when: KillAt) -> Outcome {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let run_dir = d.join("run");
    let report = d.join("report.json");
    let prefix = integration_tests::unique_prefix(&format!("kill-{victim}"));
    // The test's own witness of the targets' ends, subscribed before the run
    // so that none is missed; only the kills on target 2's end need it.
    let mut target_events = matches!(when, KillAt::TargetTwoEnded).then(|| {
        integration_tests::Witness::<TargetEvent>::open(
            &prefix,
            transport::services::Services::target_events,
        )
    });
    let mut guidance = Proc::start(
        "guidance",
        &[
            "run",
            "--quiet",
            "--prefix",
            &prefix,
            "--run-dir",
            &run_dir.display().to_string(),
            "--report",
            &report.display().to_string(),
        ],
        d,
        "guidance",
    );
    let start = Instant::now();
    match when {
        KillAt::AfterFeedStart(after) => {
            while find_pid("tracker-feed", &prefix).is_none() {
                assert!(
                    start.elapsed() < Duration::from_secs(60),
                    "{}",
                    guidance.log_text()
                );
                std::thread::sleep(Duration::from_millis(20));
            }
            std::thread::sleep(after);
        }
        KillAt::TargetTwoEnded => {
            let events = target_events.as_mut().expect("opened for this kill");
            let mut ended = Vec::new();
            while !ended.contains(&2) {
                assert!(
                    start.elapsed() < Duration::from_secs(60),
                    "target 2 did not end within 60 s (ended: {ended:?})\n{}",
                    guidance.log_text()
                );
                events.wait(Duration::from_millis(50));
                ended.extend(events.drain().iter().map(|e| e.target_id));
            }
            assert!(
                ended.starts_with(&[1, 2]),
                "targets end in order: {ended:?}"
            );
        }
    }
    let pid = find_pid(victim, &prefix).unwrap_or_else(|| panic!("no {victim} running"));
    rustix::process::kill_process(
        rustix::process::Pid::from_raw(pid).unwrap(),
        rustix::process::Signal::KILL,
    )
    .unwrap();
    guidance.wait_ok(Duration::from_secs(120));
    Outcome {
        report: serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap(),
        log: guidance.log_text(),
        run_dir,
        _dir: dir,
    }
}

/// What every kill must show: one restart of the victim with its stale
/// resources cleaned, every child clean at the end, every reachable target
/// converged, and every sample accounted for.
fn check_common(o: &Outcome, victim: &str) -> serde_json::Value {
    let restarts = o.report["run"]["restarts"].as_array().unwrap();
    assert_eq!(restarts.len(), 1, "{restarts:?}\n{}", o.log);
    let r = restarts[0].clone();
    assert_eq!(r["process"], victim);
    assert_eq!(r["status"], "signal 9");
    assert!(r["dead_nodes_cleaned"].as_u64().unwrap() >= 1, "{r}");
    assert!(
        o.log
            .contains(&format!("guidance: {victim} died (signal 9)")),
        "{}",
        o.log
    );
    for c in o.report["children"].as_array().unwrap() {
        assert_eq!(c["clean"], true, "{c}\n{}", o.log);
        let expected = u64::from(c["process"] == victim);
        assert_eq!(c["restarts"], expected, "{c}");
    }
    // The loop converged afterwards: every reachable target, also those
    // after the restart.
    let targets = o.report["targets"].as_array().unwrap();
    assert_eq!(targets.len(), 5, "{targets:?}");
    for t in targets {
        assert_eq!(t["converged"], t["reachable"], "{t}");
    }
    // Every marker sample seen is in exactly one class.
    let s = &o.report["samples"];
    let rejected = integration_tests::sum_of(&s["rejected"]);
    let total = s["processed"].as_u64().unwrap()
        + s["superseded"].as_u64().unwrap()
        + rejected
        + s["lost"].as_u64().unwrap();
    assert_eq!(total, s["published"].as_u64().unwrap(), "{s}");
    if victim == "controller" {
        assert_eq!(s["lost"], 0, "registration kept registering: {s}");
    } else {
        assert_eq!(
            s["lost"], r["samples_in_gap"],
            "lost = fell in the gap: {s} {r}"
        );
    }
    let audit = &o.report["run"]["audit"];
    assert_eq!(audit["published"], s["published"]);
    // Every joint state too, from each feed in turn, unless the controller
    // died (a restarted controller's counts are its own).
    let e = &o.report["encoders"];
    let n = |v: &serde_json::Value| v.as_u64().unwrap();
    let feeds = if victim == "tracker-feed" { 2 } else { 1 };
    assert_eq!(n(&e["publishers"]), feeds, "{e}");
    if victim != "controller" {
        let c = &e["consumed"];
        let rejected: u64 = c["rejected"].as_object().unwrap().values().map(n).sum();
        let accounted = n(&c["processed"])
            + n(&c["superseded"])
            + rejected
            + n(&c["lost"])
            + n(&e["before_first_read"])
            + n(&e["after_last_read"]);
        assert_eq!(accounted, n(&e["published"]), "{e}");
        assert_eq!(rejected, 0, "the new feed's readings are taken: {e}");
    }
    r
}

#[test]
fn killed_registration_is_restarted_after_the_controller_holds() {
    let o = run_and_kill(
        "registration",
        KillAt::AfterFeedStart(Duration::from_millis(1500)),
    );
    let r = check_common(&o, "registration");
    // The controller noticed within the stale timeout, before the restart
    // (500 ms after the death), and held.
    let hold = r["hold_after_ms"].as_f64().expect("the controller held");
    assert!(hold < r["held_ms"].as_f64().unwrap(), "{r}");
    assert!(
        hold < 500.0,
        "held {hold} ms after the death, after the restart"
    );
    let controller_log = std::fs::read_to_string(o.run_dir.join("controller.log")).unwrap();
    assert!(
        controller_log.contains("stale tracking: no usable pose for 200 ms"),
        "{controller_log}"
    );
    assert!(
        controller_log.contains("poses from a new publisher"),
        "{controller_log}"
    );
    // Samples published while registration was down fell in the gap.
    assert!(r["samples_in_gap"].as_u64().unwrap() > 100, "{r}");
}

#[test]
fn killed_feed_is_restarted_and_registration_takes_its_new_sequence() {
    // Killed as target 4's first leg begins: the restarted feed is a new
    // robot at home, and the controller starts target 4 again from there
    // (a run in CI once left it 1.27 mm off when it did not).
    let o = run_and_kill("tracker-feed", KillAt::TargetTwoEnded);
    let r = check_common(&o, "tracker-feed");
    let hold = r["hold_after_ms"].as_f64().expect("the controller held");
    assert!(
        hold < 500.0,
        "held {hold} ms after the death, after the restart"
    );
    assert_eq!(r["samples_in_gap"], 0, "a dead feed publishes nothing: {r}");
    let registration_log = std::fs::read_to_string(o.run_dir.join("registration.log")).unwrap();
    assert!(
        registration_log.contains("markers from a new publisher"),
        "{registration_log}"
    );
    let controller_log = std::fs::read_to_string(o.run_dir.join("controller.log")).unwrap();
    assert!(
        controller_log.contains("joint states from a new publisher"),
        "{controller_log}"
    );
}

#[test]
fn killed_controller_is_restarted_where_it_left_off() {
    // Killed once targets 1 and 2 are done, not at a fixed time: the test
    // asserts where the restart resumes, and a loaded machine starts slower.
    let o = run_and_kill("controller", KillAt::TargetTwoEnded);
    let r = check_common(&o, "controller");
    // No setpoint while the controller was down: the robot held where it
    // was until the restarted controller moved it again.
    assert!(r["held_ms"].as_f64().unwrap() >= 500.0, "{r}");
    // Registration went on; its poses had no setpoint until the restart.
    assert!(r["samples_in_gap"].as_u64().unwrap() > 100, "{r}");
    let feed_log = std::fs::read_to_string(o.run_dir.join("tracker-feed.log")).unwrap();
    assert!(
        feed_log.contains("setpoints from a new publisher"),
        "{feed_log}"
    );
    // It resumed with the first target not yet done, not at target 1.
    let controller_log = std::fs::read_to_string(o.run_dir.join("controller.log")).unwrap();
    assert!(
        !controller_log.contains("target 1 converged"),
        "{controller_log}"
    );
    assert!(
        controller_log.contains("target 4 converged"),
        "{controller_log}"
    );
}
