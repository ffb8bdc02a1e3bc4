//! `guidance bench` end to end: real stage processes over iceoryx2, Unix
//! sockets and TCP, threads over crossbeam, and every figure of the report
//! for every transport. Nothing here asserts a timing.

use integration_tests::{run, stderr, stdout_json};

const TRANSPORTS: [&str; 5] = ["iceoryx2", "iceoryx2-listener", "crossbeam", "uds", "tcp"];
const HOPS: [&str; 4] = [
    "markers_to_pose",
    "pose_to_setpoint",
    "acquired_to_setpoint",
    "feed_lateness",
];
const PERCENTILES: [&str; 7] = [
    "count", "p50_ns", "p90_ns", "p99_ns", "p999_ns", "p9999_ns", "max_ns",
];

#[test]
fn bench_reports_every_figure_for_every_transport_and_wait_strategy() {
    let out = tempfile::tempdir().expect("temp dir");
    let output = run(
        "guidance",
        [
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
            "--json",
            "--quiet",
            "--out",
        ]
        .iter()
        .map(|s| s.to_string())
        .chain([out.path().display().to_string()]),
    );
    assert!(output.status.success(), "{}", stderr(&output));
    let report = stdout_json(&output);
    let runs = report["runs"].as_array().expect("runs");
    assert_eq!(runs.len(), 10, "{report}");
    for transport in TRANSPORTS {
        for wait in ["block", "spin"] {
            let r = runs
                .iter()
                .find(|r| r["transport"] == transport && r["wait"] == wait)
                .unwrap_or_else(|| panic!("no run for {transport} {wait}"));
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
            let control = r["hops"]["acquired_to_setpoint"]["count"]
                .as_u64()
                .expect("count");
            // How many samples are superseded depends on the machine's load
            // (a spinning stage shares its core); that some reach the
            // controller does not.
            assert!(control > 0, "{transport} {wait}: {control} setpoints");
            assert!(
                r["hops"]["acquired_to_setpoint"]["p50_ns"]
                    .as_u64()
                    .expect("p50")
                    > 0
            );
            for process in ["tracker-feed", "registration", "controller"] {
                assert!(
                    r["cpu_ns_per_sample"][process].as_f64().expect("cpu") > 0.0,
                    "{transport} {wait} {process}"
                );
            }
            assert!(r["lost"].is_u64() && r["superseded"].is_u64(), "{r}");
            assert_eq!(r["extra_subscribers"], 1);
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
        assert!(report["sustained_hz"][transport].is_number(), "{report}");
    }
    let svg = std::fs::read_to_string(out.path().join("control_path.svg")).expect("plot");
    assert!(
        svg.starts_with("<svg")
            && svg.contains("iceoryx2 block +1 subscribers")
            && svg.contains("tcp spin"),
        "plot"
    );
    // The table, with each figure's ratio to iceoryx2, goes to stderr beside the JSON.
    let table = stderr(&output);
    assert!(
        table.contains("p50/iox") && table.contains("crossbeam"),
        "{table}"
    );
}

#[test]
fn bench_refuses_bad_settings_by_name() {
    for (args, expected) in [
        (
            vec!["bench", "--markers", "9"],
            "--markers 9: a marker sample holds 3 to 8 markers",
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
        let output = run("guidance", args.clone());
        assert!(!output.status.success(), "{args:?}");
        let text = stderr(&output);
        assert!(text.contains(expected), "{args:?}: {text}");
    }
}
