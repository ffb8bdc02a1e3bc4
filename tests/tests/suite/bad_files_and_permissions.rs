//! Bad files through the real binaries: each error names the file, the line
//! or field, and what was expected, and nothing panics. And the permissions
//! of what a run leaves in shared memory.

use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::time::Duration;

use integration_tests::{Proc, calibrate_default_robot, path, run, stderr, unique_prefix};

/// `controller ik` of one target with calibration `cal`: what reads it.
fn ik_with(cal: &Path) -> Vec<String> {
    ["ik", "--calibration", &path(cal), "--target", "1", "2", "3"]
        .map(String::from)
        .to_vec()
}

/// Runs `binary args`, which must fail (exit 1, not a panic) with stderr
/// containing every one of `expected`.
fn refuses(binary: &str, args: &[String], expected: &[&str]) {
    let out = run(binary, args);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(1), "{binary} {args:?}: {err}");
    assert!(!err.contains("panicked"), "{err}");
    for e in expected {
        assert!(err.contains(e), "no `{e}` in:\n{err}");
    }
}

#[test]
fn bad_feed_calibration_and_configuration_files_are_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let calibration = calibrate_default_robot(d);
    let process = |feed: &Path| -> Vec<String> {
        [
            "process",
            "--feed",
            &path(feed),
            "--calibration",
            &path(&calibration),
            "--out",
            &path(&d.join("poses.csv")),
        ]
        .map(String::from)
        .to_vec()
    };
    let header = "seq,t_ns,m1_x,m1_y,m1_z,m2_x,m2_y,m2_z,m3_x,m3_y,m3_z";

    // Feed CSV: a bad cell, a short row, a missing column, an absurd line.
    let feed = d.join("bad-cell.csv");
    std::fs::write(
        &feed,
        format!("{header}\n0,0,1,2,3,4,5,6,7,8,9\n1,2,1,2,3,4,12..5,6,7,8,9\n"),
    )
    .unwrap();
    refuses(
        "registration",
        &process(&feed),
        &[&format!(
            "{}:3: column `m2_y`: `12..5` is not",
            feed.display()
        )],
    );
    let feed = d.join("short-row.csv");
    std::fs::write(&feed, format!("{header}\n0,0,1,2,3\n")).unwrap();
    refuses(
        "registration",
        &process(&feed),
        &[
            &format!("{}:2:", feed.display()),
            "row has 5 cells, the header has 11",
        ],
    );
    let feed = d.join("no-t.csv");
    std::fs::write(&feed, "seq,m1_x,m1_y,m1_z,m2_x,m2_y,m2_z,m3_x,m3_y,m3_z\n").unwrap();
    refuses(
        "tracker-feed",
        &["replay".to_string(), path(&feed)],
        &[&format!("{}:1:", feed.display()), "t_ns"],
    );
    let feed = d.join("huge-line.csv");
    std::fs::write(&feed, format!("{header}\n{}\n", "1".repeat(100_000))).unwrap();
    refuses(
        "registration",
        &process(&feed),
        &[
            &format!("{}:2:", feed.display()),
            "line longer than 65536 bytes",
        ],
    );

    // Calibration JSON: not JSON, a transform that is not rigid.
    let cal = d.join("broken.json");
    std::fs::write(
        &cal,
        "{ \"format\": \"needle-bridge calibration\",\n  \"version\": 1,\n  oops }\n",
    )
    .unwrap();
    refuses(
        "controller",
        &ik_with(&cal),
        &[&cal.display().to_string(), "line 3"],
    );
    let text = std::fs::read_to_string(&calibration).unwrap();
    let mut json: serde_json::Value = serde_json::from_str(&text).unwrap();
    json["scanner_from_robot"][0][0] = serde_json::json!(2.0);
    let cal = d.join("not-rigid.json");
    std::fs::write(&cal, json.to_string()).unwrap();
    refuses(
        "controller",
        &ik_with(&cal),
        &[&format!("{}: field `scanner_from_robot`", cal.display())],
    );

    // Robot configuration TOML: a wrong type, an unknown field, a bad value.
    let cfg = d.join("type.toml");
    std::fs::write(&cfg, "[servo]\ndwell_s = 0.5\nmax_speed_mm_s = \"fast\"\n").unwrap();
    refuses(
        "controller",
        &["workspace".to_string(), "--config".into(), path(&cfg)],
        &[
            &format!("robot configuration {}", cfg.display()),
            "line 3",
            "max_speed_mm_s",
        ],
    );
    let cfg = d.join("unknown.toml");
    std::fs::write(&cfg, "[servo]\nmax_sped_mm_s = 1.0\n").unwrap();
    refuses(
        "controller",
        &["workspace".to_string(), "--config".into(), path(&cfg)],
        &[&cfg.display().to_string(), "max_sped_mm_s"],
    );
    let cfg = d.join("value.toml");
    std::fs::write(&cfg, "[registration]\nmax_marker_jump_mm = -1.0\n").unwrap();
    refuses(
        "controller",
        &["workspace".to_string(), "--config".into(), path(&cfg)],
        &[
            &cfg.display().to_string(),
            "registration.max_marker_jump_mm",
            "must be > 0",
        ],
    );
    // `[plant]` is the simulator's section: the launcher (before it starts
    // any process) and the simulated feed check it with the rest of the
    // file, a wrong type by its line, a bad value by its field.
    let wrong_type = d.join("plant-type.toml");
    std::fs::write(
        &wrong_type,
        "exit_angle_deg = 45.0\n[plant]\nmarkers = \"four\"\n",
    )
    .unwrap();
    let bad_value = d.join("plant-value.toml");
    std::fs::write(&bad_value, "[plant]\nmarkers = 40\n").unwrap();
    for (binary, command) in [("guidance", "run"), ("tracker-feed", "sim")] {
        let args = |cfg: &Path| vec![command.to_string(), "--config".into(), path(cfg)];
        refuses(
            binary,
            &args(&wrong_type),
            &[
                &wrong_type.display().to_string(),
                "line 3",
                "expected usize",
            ],
        );
        refuses(
            binary,
            &args(&bad_value),
            &[
                &bad_value.display().to_string(),
                "field `plant.markers`: 40 markers",
            ],
        );
    }
}

/// Every file and socket under `root` whose name contains `needle`.
fn entries_with(root: &Path, needle: &str, out: &mut Vec<PathBuf>) {
    let Ok(dir) = std::fs::read_dir(root) else {
        return;
    };
    for entry in dir.flatten() {
        let p = entry.path();
        if p.is_dir() {
            entries_with(&p, needle, out);
        } else if entry.file_name().to_string_lossy().contains(needle) {
            out.push(p);
        }
    }
}

#[test]
fn shared_memory_of_a_run_is_the_users_alone() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let calibration = calibrate_default_robot(d);
    let prefix = unique_prefix("perm");
    let mut registration = Proc::start(
        "registration",
        &[
            "run",
            "--calibration",
            &path(&calibration),
            "--prefix",
            &prefix,
        ],
        d,
        "registration",
    );
    let mut feed = Proc::start(
        "tracker-feed",
        &[
            "sim",
            "--duration",
            "2",
            "--wait-for-subscribers",
            "1",
            "--prefix",
            &prefix,
        ],
        d,
        "feed",
    );
    // Until both processes have made their services: five entries and
    // more, the global management one among them. Each with its mode as
    // it was read: iceoryx2 makes some files on the way to others and
    // removes them, so one listed may be gone by the time it is looked at
    // (it cannot be read by another user then either).
    let start = std::time::Instant::now();
    let modes: Vec<(std::path::PathBuf, u32)> = loop {
        let mut found = Vec::new();
        entries_with(Path::new("/dev/shm"), &prefix, &mut found);
        entries_with(Path::new("/tmp/iceoryx2"), &prefix, &mut found);
        let modes: Vec<_> = found
            .into_iter()
            .filter_map(|p| {
                let mode = std::fs::symlink_metadata(&p).ok()?.permissions().mode();
                Some((p, mode))
            })
            .collect();
        let managed = modes
            .iter()
            .any(|(p, _)| p.to_string_lossy().ends_with(".global_mgmt"));
        if modes.len() >= 5 && managed {
            break modes;
        }
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "the services were never made: {modes:?}"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    for (p, mode) in &modes {
        assert_eq!(
            mode & 0o077,
            0,
            "{} is mode {:o}",
            p.display(),
            mode & 0o777
        );
    }
    feed.wait_ok(Duration::from_secs(30));
    registration.interrupt_ok();
}
