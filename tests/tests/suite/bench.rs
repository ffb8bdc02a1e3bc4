//! `guidance bench` end to end: real stage processes over iceoryx2, Unix
//! sockets and TCP, threads over crossbeam, and every figure of the report
//! for every transport. Nothing here asserts a timing.

use integration_tests::{run, stderr, stdout_json};

const TRANSPORTS: [&str; 6] = [
    "iceoryx2",
    "iceoryx2-socket",
    "iceoryx2-listener",
    "crossbeam",
    "uds",
    "tcp",
];
const WAITS: [&str; 3] = ["block", "spin", "adaptive"];
const HOPS: [&str; 4] = [
    "markers_to_pose",
    "pose_to_setpoint",
    "acquired_to_setpoint",
    "feed_lateness",
];
const PERCENTILES: [&str; 7] = [
    "count", "p50_ns", "p90_ns", "p99_ns", "p999_ns", "p9999_ns", "max_ns",
];

/// Runs `guidance bench` with `args` (and the output directory), checks it
/// succeeded and left nothing in shared memory; returns its JSON and stderr.
fn bench(args: &[&str], out: &std::path::Path) -> (serde_json::Value, String) {
    let child = integration_tests::bin("guidance")
        .args(args)
        .arg("--json")
        .arg("--quiet")
        .arg("--out")
        .arg(out)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("spawn guidance bench");
    let pid = child.id();
    let output = child.wait_with_output().expect("guidance bench");
    assert!(output.status.success(), "{}", stderr(&output));
    // Every run's prefix is `nb-bench-<pid>-<n>`: none may be left.
    let ours = format!("nb-bench-{pid}-");
    for dir in [
        "/dev/shm",
        "/tmp/iceoryx2",
        "/tmp/iceoryx2/services",
        "/tmp/iceoryx2/nodes",
    ] {
        let left: Vec<String> = std::fs::read_dir(dir)
            .map(|d| {
                d.flatten()
                    .map(|e| e.file_name().to_string_lossy().into_owned())
                    .filter(|n| n.starts_with(&ours))
                    .collect()
            })
            .unwrap_or_default();
        assert!(left.is_empty(), "the benchmark left in {dir}: {left:?}");
    }
    (stdout_json(&output), stderr(&output))
}

#[test]
fn bench_reports_every_figure_for_every_transport_wait_and_the_raw_floor() {
    let out = tempfile::tempdir().expect("temp dir");
    let (report, table) = bench(
        &[
            "bench",
            "--duration",
            "0.6",
            "--rounds",
            "2",
            "--rate",
            "500",
            "--subscribers",
            "1",
            "--floor-rounds",
            "300",
            "--search-rates",
            "400",
        ],
        out.path(),
    );
    let runs = report["runs"].as_array().expect("runs");
    assert_eq!(runs.len(), TRANSPORTS.len() * WAITS.len(), "{report}");
    for transport in TRANSPORTS {
        for wait in WAITS {
            let r = runs
                .iter()
                .find(|r| r["transport"] == transport && r["wait"] == wait)
                .unwrap_or_else(|| panic!("no run for {transport} {wait}"));
            assert_eq!(r["placement"], "none");
            for hop in HOPS {
                for p in PERCENTILES {
                    assert!(
                        r["hops"][hop][p].is_u64(),
                        "{transport} {wait} {hop} {p}: {r}"
                    );
                }
            }
            // Two rounds of 0.3 s at 500 Hz.
            assert_eq!(r["published"], 300, "{r}");
            // How many samples are superseded depends on the machine's load
            // (a spinning stage shares its core); that some reach the
            // controller, and that every sample is accounted for, does not.
            let control = r["hops"]["acquired_to_setpoint"]["count"]
                .as_u64()
                .expect("count");
            assert!(control > 0, "{transport} {wait}: {control} setpoints");
            for process in ["tracker-feed", "registration", "controller"] {
                assert!(
                    r["cpu_ns_per_sample"][process].as_f64().expect("cpu") > 0.0,
                    "{transport} {wait} {process}"
                );
            }
            assert!(r["lost"].is_u64() && r["superseded"].is_u64(), "{r}");
            assert_eq!(r["extra_subscribers"], 1);
            for hop in HOPS {
                let path = out
                    .path()
                    .join(format!("{transport}-{wait}-k1.{hop}.hdr.txt"));
                let text = std::fs::read_to_string(&path)
                    .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
                assert!(
                    text.contains("Value") && text.contains("Percentile"),
                    "{}",
                    path.display()
                );
            }
        }
        // The floor: blocking and spinning (the adaptive wait's floor is the
        // blocking one: a ping-pong is no periodic stream).
        for wait in ["block", "spin"] {
            let f = report["floor"]
                .as_array()
                .expect("floor")
                .iter()
                .find(|f| f["transport"] == transport && f["wait"] == wait)
                .unwrap_or_else(|| panic!("no floor for {transport} {wait}"));
            assert_eq!(f["count"], 300, "{f}");
            assert!(
                f["p50_ns"].as_u64().expect("p50") > 0
                    && f["p99_ns"].as_u64().expect("p99") >= f["p50_ns"].as_u64().expect("p50")
            );
        }
        assert!(report["sustained_hz"][transport].is_number(), "{report}");
    }
    let raw = report["floor"]
        .as_array()
        .expect("floor")
        .iter()
        .find(|f| f["transport"] == "iceoryx2-raw")
        .unwrap_or_else(|| panic!("no raw floor: {report}"));
    assert_eq!(
        (raw["wait"].as_str(), raw["count"].as_u64()),
        (Some("spin"), Some(300))
    );
    let svg = std::fs::read_to_string(out.path().join("control_path.svg")).expect("plot");
    assert!(
        svg.starts_with("<svg")
            && svg.contains("iceoryx2 block +1 subscribers")
            && svg.contains("tcp adaptive"),
        "plot"
    );
    // The table, with each figure's ratio to iceoryx2, goes to stderr beside the JSON.
    assert!(
        table.contains("p50/iox") && table.contains("crossbeam") && table.contains("iceoryx2-raw"),
        "{table}"
    );
}

#[test]
fn bench_runs_each_placement_beside_the_others() {
    let out = tempfile::tempdir().expect("temp dir");
    let (report, _) = bench(
        &[
            "bench",
            "--transports",
            "iceoryx2,uds",
            "--wait",
            "block,spin,adaptive",
            "--placement",
            "none,one-core,spread",
            "--duration",
            "0.4",
            "--rounds",
            "1",
            "--rate",
            "500",
            "--floor-rounds",
            "100",
            "--no-search",
        ],
        out.path(),
    );
    let runs = report["runs"].as_array().expect("runs");
    // Spinning stages on one core are not run (they would take turns by
    // time slice): 2 transports × (3 waits × 3 placements − 1).
    assert_eq!(runs.len(), 2 * 8, "{report}");
    for r in runs {
        assert_eq!(r["published"], 200, "{r}");
        let c = r["hops"]["acquired_to_setpoint"]["count"]
            .as_u64()
            .expect("count");
        assert!(c > 0, "{r}");
    }
    assert!(
        !runs
            .iter()
            .any(|r| r["wait"] == "spin" && r["placement"] == "one-core"),
        "{report}"
    );
    assert!(
        report["notes"].as_array().expect("notes").iter().any(|n| n
            .as_str()
            .is_some_and(|n| n.contains("spin with one-core is not run"))),
        "{report}"
    );
}

#[test]
fn bench_refuses_bad_settings_by_name() {
    for (args, expected) in [
        (
            vec!["bench", "--markers", "17"],
            "--markers 17: a marker sample holds 3 to 16 markers",
        ),
        (
            vec!["bench", "--rate", "0"],
            "--rate 0: a rate lies in (0, 100000] Hz",
        ),
        (
            vec!["bench", "--duration", "-1"],
            "--duration -1: must be > 0 s",
        ),
        (
            vec!["bench", "--subscribers", "0,8"],
            "--subscribers 8: the markers service admits 8 subscribers",
        ),
        (
            vec!["bench", "--search-rates", "1000,0"],
            "--search-rates: 0 Hz is not in (0, 100000]",
        ),
    ] {
        // Told where to write, so the test can see that nothing was.
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("bench-out");
        let mut args = args.clone();
        args.extend(["--out", out.to_str().unwrap()]);
        let output = run("guidance", args.clone());
        assert!(!output.status.success(), "{args:?}");
        let text = stderr(&output);
        assert!(text.contains(expected), "{args:?}: {text}");
        assert!(
            !out.exists(),
            "{args:?}: a refused run made {}",
            out.display()
        );
    }
}

#[test]
fn plot_sweep_draws_a_sweeps_panels_and_names_what_is_wrong_in_a_bad_file() {
    let dir = tempfile::tempdir().unwrap();
    let panels = dir.path().join("panels.json");
    let svg = dir.path().join("sweep.svg");
    let plot = || {
        let args = [
            "plot-sweep",
            panels.to_str().unwrap(),
            svg.to_str().unwrap(),
        ];
        run("guidance", args)
    };
    std::fs::write(
        &panels,
        r#"{"title": "control path as the work grows",
            "panels": [{"title": "tracking rate", "x_label": "samples per second",
                        "y_label": "µs", "log_x": true,
                        "series": [{"name": "control path p50",
                                    "points": [[10, 75.6], [500, 28.9], [5000, 24.1]]}]}]}"#,
    )
    .unwrap();
    let output = plot();
    assert!(output.status.success(), "{}", stderr(&output));
    let drawn = std::fs::read_to_string(&svg).unwrap();
    assert!(drawn.contains("tracking rate") && drawn.contains("control path p50"));

    // A series without its points: the file, the line and the field.
    std::fs::write(
        &panels,
        "{\"title\": \"t\",\n \"panels\": [{\"title\": \"p\", \"x_label\": \"x\", \"y_label\": \"y\",\n  \"log_x\": false, \"series\": [{\"name\": \"n\"}]}]}",
    )
    .unwrap();
    let output = plot();
    assert!(!output.status.success());
    let text = stderr(&output);
    assert!(
        text.contains(&format!("{}: not a sweep's panels", panels.display()))
            && text.contains("missing field `points`")
            && text.contains("line 3"),
        "{text}"
    );
}
