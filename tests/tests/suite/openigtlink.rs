//! OpenIGTLink with real peers: pyigtl (PyPI, in a venv the tests make) as a
//! 3D Slicer-like client of the bridge and as a PlusServer-like tracker
//! server; PLUS sequence files, real and hand-made, through replay; malformed
//! bytes over real sockets.

use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use formats::calibration::Calibration;
use formats::feed::{FeedSample, RecordedJoints, read_feed_file};
use formats::plus::{MarkerSource, read_plus_sequence_file, write_plus_sequence};
use igtl::{Content, Message, Timestamp};
use integration_tests::{
    ENDLESS_SERVO, EndlessLoop, Proc, free_port, path, python_peer, run, stderr, unique_prefix,
    wait_for, write_simulated_feed,
};
use nalgebra::{Isometry3, Matrix4, Point3};
use robot_model::{ExitAngle, Joints, needle_frame};
use shared_types::figures::{FeedFigures, IgtlBridgeFigures, TrackerLinkFigures};
use shared_types::process_stats::ProcessStats;
use shared_types::wire::{JointSetpoint, PoseEstimate};
use transport::link::{Source, Waker};
use transport::services::{IoxLink, Services, WaitMode};

fn read_port(file: &Path) -> u16 {
    let mut port = 0;
    wait_for("the bridge's port file", Duration::from_secs(30), || {
        port = std::fs::read_to_string(file)
            .ok()
            .and_then(|t| t.trim().parse().ok())
            .unwrap_or(0);
        port != 0
    });
    port
}

pub(crate) fn jsonl(file: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(file)
        .unwrap_or_else(|e| panic!("{}: {e}", file.display()))
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

fn matrix_of(entry: &serde_json::Value) -> Matrix4<f64> {
    let rows = entry["matrix"].as_array().unwrap();
    Matrix4::from_fn(|r, c| rows[r][c].as_f64().unwrap())
}

/// `t` as the float32 matrix OpenIGTLink carries, back in f64.
fn as_f32(t: &Isometry3<f64>) -> Matrix4<f64> {
    t.to_homogeneous().map(|v| f64::from(v as f32))
}

/// Everything published on poses and setpoints while it runs.
struct Witness {
    stop: Arc<AtomicBool>,
    thread: std::thread::JoinHandle<(Vec<PoseEstimate>, Vec<JointSetpoint>)>,
}

impl Witness {
    fn start(prefix: &str) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let services = Services::new(prefix);
        let flag = stop.clone();
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let thread = std::thread::spawn(move || {
            let mut link = IoxLink::new(&services, "test-witness", WaitMode::Block).unwrap();
            let mut poses = link.source::<PoseEstimate>(&services.poses()).unwrap();
            let mut setpoints = link.source::<JointSetpoint>(&services.setpoints()).unwrap();
            let (_node, mut wake) = link.into_waker();
            ready_tx.send(()).unwrap();
            let (mut p, mut s) = (Vec::new(), Vec::new());
            while !flag.load(Ordering::Relaxed) {
                wake.wait(Duration::from_millis(20)).unwrap();
                while let Some(x) = poses.try_receive().unwrap() {
                    p.push(x);
                }
                while let Some(x) = setpoints.try_receive().unwrap() {
                    s.push(x);
                }
            }
            (p, s)
        });
        ready_rx.recv().unwrap();
        Self { stop, thread }
    }

    fn finish(self) -> (Vec<PoseEstimate>, Vec<JointSetpoint>) {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.join().unwrap()
    }
}

fn start_bridge(l: &EndlessLoop, extra: &[&str]) -> (Proc, u16) {
    let d = l.dir.path().to_path_buf();
    let d = d.as_path();
    let port_file = d.join("bridge.port");
    let mut args = vec![
        "--calibration".to_string(),
        path(&l.calibration),
        "--config".into(),
        path(&l.config),
        "--port".into(),
        "0".into(),
        "--port-file".into(),
        path(&port_file),
        "--prefix".into(),
        l.prefix.clone(),
        "--stats".into(),
        path(&d.join("bridge.json")),
    ];
    args.extend(extra.iter().map(|s| s.to_string()));
    let bridge = Proc::start("igtl-bridge", &args, d, "bridge");
    let port = read_port(&port_file);
    (bridge, port)
}

/// The Slicer-like pyigtl client, connected to the bridge on `port`; it
/// writes what it received to the first path when the second appears. It
/// announces header version 2 as Slicer does, and is sent version 2 once
/// the bridge has read that.
fn slicer_client(l: &EndlessLoop, bridge: &Proc, port: u16) -> (Proc, PathBuf, PathBuf) {
    slicer_client_of_version(l, bridge, port, 2)
}

/// The same client of a library with header `version` 1 or 2.
fn slicer_client_of_version(
    l: &EndlessLoop,
    bridge: &Proc,
    port: u16,
    version: u16,
) -> (Proc, PathBuf, PathBuf) {
    let d = l.dir.path().to_path_buf();
    let d = d.as_path();
    let (received, stop) = (d.join("client.jsonl"), d.join("client.stop"));
    let mut args = vec![port.to_string(), path(&received), path(&stop), "120".into()];
    if version == 1 {
        args.push("v1".into());
    }
    let client = python_peer("slicer_client.py", &args, d, "client");
    wait_for_log(bridge, "connected");
    if version == 2 {
        wait_for_log(bridge, "sends header version 2");
    }
    (client, received, stop)
}

fn wait_for_log(p: &Proc, text: &str) {
    wait_for(text, Duration::from_secs(60), || {
        p.log_text().contains(text)
    });
}

#[test]
fn a_slicer_like_client_sees_what_the_loop_computed_and_a_status_when_the_feed_stops() {
    // Target 1 is out of reach (refused), target 2 is servoed on for good.
    let mut l = EndlessLoop::start(
        "igtl-client",
        "id,x_mm,y_mm,z_mm\n1,-40,-40,60\n2,-40,5,45\n",
    );
    let d = l.dir.path().to_path_buf();
    let d = d.as_path();
    let (mut bridge, port) = start_bridge(&l, &[]);
    assert!(
        bridge
            .log_text()
            .contains(&format!("OpenIGTLink server on 127.0.0.1:{port}")),
        "loopback by default: {}",
        bridge.log_text()
    );
    let witness = Witness::start(&l.prefix);
    let (mut client, received, stop) = slicer_client(&l, &bridge, port);
    // The closed loop: the simulated robot moves as the setpoints say.
    l.run_sim(3.0);
    // Stale after 200 ms: the client is told so.
    wait_for_log(&client, "status StaleTracking");
    std::fs::write(&stop, "").unwrap();
    client.wait_ok(Duration::from_secs(30));
    let (poses, setpoints) = witness.finish();
    bridge.interrupt_ok();
    l.stop();

    let messages = jsonl(&received);
    let calibration = Calibration::read_file(&l.calibration).unwrap();
    let of = |device: &str| -> Vec<&serde_json::Value> {
        messages.iter().filter(|m| m["device"] == device).collect()
    };
    let seq_of = |m: &serde_json::Value| -> u64 {
        m["metadata"]["SourceSeq"]
            .as_str()
            .unwrap()
            .parse()
            .unwrap()
    };

    // MarkerToScanner: exactly the pose's scanner_from_marker in float32.
    let markers = of("MarkerToScanner");
    assert!(
        markers.len() >= 60,
        "{} MarkerToScanner in 3 s",
        markers.len()
    );
    let pose_by_seq: BTreeMap<u64, &PoseEstimate> =
        poses.iter().map(|p| (p.source_seq, p)).collect();
    for m in &markers {
        assert_eq!(m["header_version"], 2);
        assert_eq!(m["metadata"]["TransformStatus"], "OK");
        let pose = pose_by_seq[&seq_of(m)];
        assert_eq!(matrix_of(m), as_f32(&pose.scanner_from_marker()), "{m}");
    }

    // NeedleToScanner: the controller's predicted needle, tip at the origin,
    // the needle along z at the exit angle to the robot's axis.
    let needles = of("NeedleToScanner");
    assert!(needles.len() >= 60, "{} NeedleToScanner", needles.len());
    let setpoint_by_seq: BTreeMap<u64, &JointSetpoint> =
        setpoints.iter().map(|s| (s.source_seq, s)).collect();
    let exit_angle = ExitAngle::from_radians(calibration.exit_angle_rad).unwrap();
    let axis = calibration.scanner_from_robot.rotation * nalgebra::Vector3::z();
    let mut matched = 0;
    for m in &needles {
        // A hold comes from no pose, so it names no sample.
        if m["metadata"]["SourceSeq"].is_null() {
            continue;
        }
        matched += 1;
        let sp = setpoint_by_seq[&seq_of(m)];
        let [t, r, i] = sp.predicted_joints;
        let q = Joints {
            translation_mm: t,
            rotation_rad: r,
            insertion_mm: i,
        };
        let expected = calibration.scanner_from_robot * needle_frame(&q, exit_angle);
        let got = matrix_of(m);
        assert_eq!(got, as_f32(&expected), "{m}");
        // Independent of how the bridge computes it: the tip is as far from
        // the target as the controller said, and the needle leaves the axis
        // at the exit angle.
        let tip = Point3::new(got[(0, 3)], got[(1, 3)], got[(2, 3)]);
        let to_target = (tip - Point3::from(sp.target_scanner_mm)).norm();
        assert!(
            (to_target - sp.predicted_tip_error_mm).abs() < 1e-3,
            "tip {to_target} mm from the target, controller said {}",
            sp.predicted_tip_error_mm
        );
        let z = nalgebra::Vector3::new(got[(0, 2)], got[(1, 2)], got[(2, 2)]);
        assert!((z.angle(&axis) - exit_angle.radians()).abs() < 1e-5);
    }
    assert!(matched >= 60, "{matched} needles from poses");

    // RobotToScanner is the calibration; TargetToScanner the target in hand.
    let robot = of("RobotToScanner");
    assert!(!robot.is_empty());
    assert_eq!(matrix_of(robot[0]), as_f32(&calibration.scanner_from_robot));
    let target = of("TargetToScanner");
    let expected_target = calibration.scanner_from_robot * Point3::new(-40.0, 5.0, 45.0);
    let t = matrix_of(target.last().unwrap());
    for k in 0..3 {
        assert_eq!(t[(k, 3)], f64::from(expected_target[k] as f32));
    }

    // STATUS: target 1 refused with its reason, and stale tracking once the
    // feed had stopped.
    let statuses = of("NeedleBridge");
    assert!(
        statuses.iter().any(|s| s["error_name"] == "TargetRefused"
            && s["code"] == 12
            && s["message"]
                .as_str()
                .unwrap()
                .starts_with("target 1 refused: rotation")),
        "{statuses:?}"
    );
    let stale: Vec<_> = statuses
        .iter()
        .filter(|s| s["error_name"] == "StaleTracking")
        .collect();
    assert_eq!(stale.len(), 1, "{statuses:?}");
    assert_eq!(stale[0]["code"], 7);
    let last_marker = markers.last().unwrap()["received"].as_f64().unwrap();
    assert!(
        stale[0]["received"].as_f64().unwrap() > last_marker + 0.15,
        "stale is said 200 ms after the last pose"
    );

    // The bridge accounts for every pose and measured its hops.
    let stats = ProcessStats::read(&d.join("bridge.json")).unwrap();
    let counts = stats.consumed.clone().unwrap();
    assert_eq!(counts.total(), poses.len() as u64, "{counts:?}");
    assert!(stats.hop("pose_to_igtl").count() >= markers.len() as u64 - 1);
    assert!(stats.hop("setpoint_to_igtl").count() > 0);
}

#[test]
fn guidance_run_with_igtl_serves_a_client_and_reports_the_hop() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let run_dir = d.join("run");
    let report = d.join("report.json");
    // A target that is never done: the run lasts its --duration, time for
    // the client to start and watch.
    let config = d.join("robot.toml");
    std::fs::write(&config, ENDLESS_SERVO).unwrap();
    let mut guidance = Proc::start(
        "guidance",
        &[
            "run",
            "--duration",
            "5",
            "--config",
            &path(&config),
            "--igtl",
            "0",
            "--quiet",
            "--run-dir",
            &path(&run_dir),
            "--report",
            &path(&report),
        ],
        d,
        "guidance",
    );
    let port = read_port(&run_dir.join("igtl-port"));
    let (received, stop) = (d.join("client.jsonl"), d.join("client.stop"));
    let mut client = python_peer(
        "slicer_client.py",
        &[port.to_string(), path(&received), path(&stop), "120".into()],
        d,
        "client",
    );
    guidance.wait_ok(Duration::from_secs(120));
    std::fs::write(&stop, "").unwrap();
    client.wait_ok(Duration::from_secs(30));
    let messages = jsonl(&received);
    for device in ["RobotToScanner", "MarkerToScanner", "NeedleToScanner"] {
        assert!(
            messages.iter().any(|m| m["device"] == device),
            "no {device} in {} messages",
            messages.len()
        );
    }
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    assert!(report["latency"]["pose_to_igtl"]["count"].as_u64().unwrap() > 0);
    assert!(
        report["latency"]["setpoint_to_igtl"]["count"]
            .as_u64()
            .unwrap()
            > 0
    );
    let bridge = report["children"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["process"] == "igtl-bridge")
        .unwrap();
    assert_eq!(bridge["clean"], true, "{bridge}");
    // The bridge's cost is in the report, its server's threads' included.
    let bridge_cpu = &report["cpu_ns_per_sample"]["igtl-bridge"];
    assert!(
        bridge_cpu.as_f64().is_some_and(|ns| ns > 0.0),
        "{bridge_cpu}"
    );
    assert!(
        guidance
            .log_text()
            .contains("OpenIGTLink server on 127.0.0.1:")
    );
}

#[test]
fn markers_from_a_plus_like_server_drive_the_loop() {
    let mut l = EndlessLoop::start("igtl-plus", "id,x_mm,y_mm,z_mm\n1,-40,5,45\n");
    let d = l.dir.path().to_path_buf();
    let d = d.as_path();
    let feed = d.join("feed.csv");
    let samples = write_simulated_feed(
        &feed,
        Joints {
            translation_mm: 10.0,
            rotation_rad: 0.1,
            insertion_mm: 50.0,
        },
        400,
    );
    let recorded = d.join("recorded.csv");
    let mut recorder = start_recorder(d, &l.prefix, &recorded, Some(4), &d.join("recorder.json"));
    let port = free_port();
    let mut server = python_peer(
        "plus_server.py",
        &[port.to_string(), path(&feed), "200".into()],
        d,
        "server",
    );
    let names = "Marker1ToTracker,Marker2ToTracker,Marker3ToTracker,Marker4ToTracker";
    let mut source = Proc::start(
        "tracker-feed",
        &[
            "igtl",
            "--connect",
            &format!("127.0.0.1:{port}"),
            "--markers",
            names,
            // The Python peer is slow on a loaded machine; PlusServer sends
            // a frame's tools back to back.
            "--frame-wait-ms",
            "100",
            "--wait-for-subscribers",
            "2",
            "--prefix",
            &l.prefix,
            "--stats",
            &path(&d.join("source.json")),
        ],
        d,
        "source",
    );
    server.wait_ok(Duration::from_secs(120));
    wait_for_log(&source, "ended (");
    source.interrupt_ok();
    // The recorder drains what it was sent before it ends.
    recorder.interrupt_ok();
    l.stop();

    // Every frame came through, each marker as PLUS sent it (float32), a
    // marker the feed had not seen as INVALID, so not seen.
    let (_, got) = read_feed_file(&recorded).unwrap();
    assert_eq!(got.len(), samples.len());
    for (g, s) in got.iter().zip(&samples) {
        // pyigtl stamps seconds as a Python float: within a microsecond.
        assert!(g.t_ns.abs_diff(s.t_ns) < 1_000, "{} vs {}", g.t_ns, s.t_ns);
        for (a, b) in g.markers.iter().zip(&s.markers) {
            match (a, b) {
                (Some(a), Some(b)) => assert!((a - b).norm() < 1e-4 * b.coords.norm().max(1.0)),
                (None, None) => {}
                _ => panic!("seen differs at {}: {a:?} vs {b:?}", s.seq),
            }
        }
    }
    let source = ProcessStats::read(&d.join("source.json")).unwrap();
    assert_eq!(source.published, 400);
    let messages = &tracker_link(&source).messages;
    let count = |m: &std::collections::BTreeMap<String, u64>| {
        m.get("Marker1ToTracker").copied().unwrap_or(0)
    };
    assert_eq!(
        count(&messages.used) + count(&messages.invalid),
        400,
        "{messages:?}"
    );
    // And the loop ran on them: poses from most samples, setpoints from them.
    let controller = ProcessStats::read(&d.join("controller.json")).unwrap();
    let poses = controller.consumed.unwrap();
    assert!(poses.processed >= 300, "{poses:?}");
    assert!(controller.published >= 300);
}

/// `tracker-feed record` of `markers`-marker samples on `prefix` into `out`.
/// `tracker-feed record` on `prefix` into `out`; with `markers` None, the
/// recorder's default (the marker count of the first sample).
fn start_recorder(
    d: &Path,
    prefix: &str,
    out: &Path,
    markers: Option<usize>,
    stats: &Path,
) -> Proc {
    let mut args = vec![
        "record".to_string(),
        "--out".into(),
        path(out),
        "--prefix".into(),
        prefix.into(),
        "--stats".into(),
        path(stats),
    ];
    if let Some(n) = markers {
        args.extend(["--markers".into(), n.to_string()]);
    }
    Proc::start("tracker-feed", &args, d, "recorder")
}

/// Replays `file` with `markers` and records what tracker-feed publishes,
/// with the recorder's defaults; returns the recording, the recorder's stats
/// and its last words.
fn replay_and_record(file: &Path, markers: &str) -> (Vec<FeedSample>, ProcessStats, String) {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let prefix = unique_prefix("plus-replay");
    let recorded = d.join("recorded.csv");
    let stats = d.join("recorder.json");
    let mut recorder = start_recorder(d, &prefix, &recorded, None, &stats);
    let mut replay = Proc::start(
        "tracker-feed",
        &[
            "replay",
            &path(file),
            "--markers",
            markers,
            "--rate",
            "5000",
            "--wait-for-subscribers",
            "1",
            "--prefix",
            &prefix,
        ],
        d,
        "replay",
    );
    replay.wait_ok(Duration::from_secs(60));
    // The recorder drains what it was sent before it ends.
    recorder.interrupt_ok();
    (
        read_feed_file(&recorded).unwrap().1,
        ProcessStats::read(&stats).unwrap(),
        recorder.log_text(),
    )
}

fn assert_same_samples(got: &[FeedSample], expected: &[FeedSample]) {
    assert_eq!(got.len(), expected.len());
    for (g, e) in got.iter().zip(expected) {
        assert_eq!((g.seq, g.t_ns), (e.seq, e.t_ns));
        for (a, b) in g.markers.iter().zip(&e.markers) {
            match (a, b) {
                // Feed files carry micrometres.
                (Some(a), Some(b)) => assert!((a - b).norm() < 2e-6, "{a} vs {b}"),
                (None, None) => {}
                _ => panic!("seen differs at {}: {a:?} vs {b:?}", e.seq),
            }
        }
    }
}

#[test]
fn real_plus_recordings_replay_frame_for_frame() {
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/plus");
    for (file, markers) in [
        (
            "SlidingProbeTrackingData.igs.mha",
            "NeedleToTracker,ProbeToTracker,ReferenceToTracker",
        ),
        (
            "TransformInterpolationTest.igs.mha",
            "ProbeToTracker,ReferenceToTracker,Stylus",
        ),
        (
            "EightLandmarkPointsTrackedForPhantomRegistration.igs.mha",
            "ReferenceToTracker,StylusToTracker,StylusToTracker@0/0/-100",
        ),
        (
            "WaterTankBottomTranslationTrackerBuffer-trimmed.igs.mha",
            "ProbeToTracker,ReferenceToTracker,StylusToTracker",
        ),
    ] {
        let sources: Vec<MarkerSource> = markers.split(',').map(|m| m.parse().unwrap()).collect();
        let expected = read_plus_sequence_file(&data.join(file), &sources).unwrap();
        // Three markers, and the recorder left to its defaults: it takes the
        // marker count from the stream and writes every sample.
        let (got, stats, words) = replay_and_record(&data.join(file), markers);
        assert_same_samples(&got, &expected);
        assert!(
            words.contains(&format!(
                "wrote {0} of {0} samples received",
                expected.len()
            )),
            "{file}: {words}"
        );
        let counts = stats.consumed.unwrap();
        assert_eq!(
            counts.processed as usize,
            expected.len(),
            "{file}: {counts:?}"
        );
    }
}

#[test]
fn plus_files_written_by_the_tests_replay_with_invalid_tools_and_missing_frames() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // From the simulated robot: four markers with its dropouts.
    let samples = write_simulated_feed(&d.join("feed.csv"), Joints::default(), 300);
    let file = d.join("simulated.igs.mha");
    write_plus_sequence(&samples, &mut std::fs::File::create(&file).unwrap()).unwrap();
    let (got, _, _) = replay_and_record(
        &file,
        "Marker1ToTracker,Marker2ToTracker,Marker3ToTracker,Marker4ToTracker",
    );
    assert_same_samples(&got, &samples);
    assert!(
        samples
            .iter()
            .any(|s| s.markers.iter().any(Option::is_none))
    );

    // By hand: frame 2 missing, an INVALID status, a tool absent from a frame.
    let hand = d.join("hand.igs.mha");
    std::fs::write(
        &hand,
        "ObjectType = Image\nNDims = 3\nDimSize = 0 0 3\n\
         Seq_Frame0000_AToTrackerTransform = 1 0 0 1 0 1 0 2 0 0 1 3 0 0 0 1\n\
         Seq_Frame0000_BToTrackerTransform = 1 0 0 4 0 1 0 5 0 0 1 6 0 0 0 1\n\
         Seq_Frame0000_Timestamp = 10.000\n\
         Seq_Frame0001_AToTrackerTransform = 1 0 0 1 0 1 0 2 0 0 1 3 0 0 0 1\n\
         Seq_Frame0001_AToTrackerTransformStatus = INVALID\n\
         Seq_Frame0001_BToTrackerTransform = 1 0 0 4 0 1 0 5 0 0 1 6 0 0 0 1\n\
         Seq_Frame0001_Timestamp = 10.010\n\
         Seq_Frame0003_BToTrackerTransform = 1 0 0 4 0 1 0 5 0 0 1 6 0 0 0 1\n\
         Seq_Frame0003_BToTrackerTransformStatus = OK\n\
         Seq_Frame0003_Timestamp = 10.030\n\
         ElementDataFile = LOCAL\n",
    )
    .unwrap();
    let (got, stats, _) = replay_and_record(&hand, "AToTracker,BToTracker,BToTracker@0/0/1");
    let p = |x, y, z| Some(Point3::new(x, y, z));
    let expected = [
        (
            0,
            10_000_000_000,
            [p(1.0, 2.0, 3.0), p(4.0, 5.0, 6.0), p(4.0, 5.0, 7.0)],
        ),
        (
            1,
            10_010_000_000,
            [None, p(4.0, 5.0, 6.0), p(4.0, 5.0, 7.0)],
        ),
        (
            3,
            10_030_000_000,
            [None, p(4.0, 5.0, 6.0), p(4.0, 5.0, 7.0)],
        ),
    ]
    .map(|(seq, t_ns, m)| FeedSample {
        seq,
        t_ns,
        markers: m.to_vec(),
        tip: None,
        joints: RecordedJoints::default(),
    });
    assert_same_samples(&got, &expected);
    let counts = stats.consumed.unwrap();
    assert_eq!((counts.processed, counts.lost), (3, 1), "frame 2 is a gap");

    // A bad file is an error naming file, line and field.
    let bad = d.join("bad.igs.mha");
    std::fs::write(
        &bad,
        "ObjectType = Image\nSeq_Frame0000_AToTrackerTransform = 1 0 0\n",
    )
    .unwrap();
    let out = run(
        "tracker-feed",
        [
            "replay",
            &path(&bad),
            "--markers",
            "AToTracker,AToTracker,AToTracker",
        ],
    );
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains(&format!(
            "{}:2: `Seq_Frame0000_AToTrackerTransform`: expected 16 numbers",
            bad.display()
        )),
        "{}",
        stderr(&out)
    );
    let out = run("tracker-feed", ["replay", &path(&hand)]);
    assert!(
        stderr(&out).contains("a PLUS sequence file needs --markers"),
        "{}",
        stderr(&out)
    );
}

/// A raw client: `bytes` sent, then (optionally) the write side closed;
/// true if the bridge closed the connection within 10 s.
fn bridge_hangs_up_on(port: u16, bytes: &[u8], close_write: bool) -> bool {
    let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
    s.write_all(bytes).unwrap();
    if close_write {
        s.shutdown(std::net::Shutdown::Write).unwrap();
    }
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    let mut sink = [0u8; 4096];
    loop {
        match s.read(&mut sink) {
            Ok(0) => return true,
            Ok(_) => continue,
            Err(e) if e.kind() == std::io::ErrorKind::ConnectionReset => return true,
            Err(_) => return false,
        }
    }
}

fn status_bytes() -> Vec<u8> {
    let mut out = Vec::new();
    igtl::encode(
        &Message::new(
            "Probe",
            Timestamp::from_ns(1),
            Content::Status {
                code: 1,
                subcode: 0,
                error_name: String::new(),
                message: "hello".into(),
            },
        ),
        &mut out,
    )
    .unwrap();
    out
}

#[test]
fn malformed_input_closes_only_that_connection_and_is_counted() {
    let mut l = EndlessLoop::start("igtl-bad", "id,x_mm,y_mm,z_mm\n1,-40,5,45\n");
    let d = l.dir.path().to_path_buf();
    let d = d.as_path();
    let (mut bridge, port) = start_bridge(&l, &[]);
    // A well-behaved client, reading all along.
    let good = Arc::new(AtomicBool::new(true));
    let arrivals = Arc::new(Mutex::new(Vec::<(Instant, String)>::new()));
    let reader = {
        let (good, arrivals) = (good.clone(), arrivals.clone());
        let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
        s.set_read_timeout(Some(Duration::from_millis(50))).unwrap();
        std::thread::spawn(move || {
            let mut decoder = igtl::Decoder::new(igtl::Limits::default());
            let mut buf = [0u8; 4096];
            while good.load(Ordering::Relaxed) {
                match s.read(&mut buf) {
                    Ok(0) => break,
                    Ok(n) => {
                        decoder.extend(&buf[..n]);
                        while let Some(m) = decoder.next_message().unwrap() {
                            arrivals
                                .lock()
                                .unwrap()
                                .push((Instant::now(), m.device_name));
                        }
                    }
                    Err(_) => {}
                }
            }
        })
    };
    wait_for_log(&bridge, "connected");

    let valid = status_bytes();
    let mut bad_crc = valid.clone();
    *bad_crc.last_mut().unwrap() ^= 0x55;
    let mut huge = valid[..igtl::HEADER_SIZE].to_vec();
    huge[42..50].copy_from_slice(&(1u64 << 40).to_be_bytes());
    let mut unknown = valid.clone();
    unknown[2..14].copy_from_slice(b"NONSENSE\0\0\0\0");
    let truncated = valid[..valid.len() - 3].to_vec();
    // A valid message first: it is read and counted, not refused.
    let mut then_bad = valid.clone();
    then_bad.extend_from_slice(&bad_crc);
    for (bytes, close) in [
        (&then_bad, false),
        (&huge, false),
        (&unknown, false),
        (&truncated, true),
    ] {
        assert!(
            bridge_hangs_up_on(port, bytes, close),
            "the bridge kept a bad client"
        );
    }
    let refused_by = Instant::now();
    // The well-behaved client is served on: static transforms come each second.
    wait_for(
        "a RobotToScanner to the good client after the bad ones",
        Duration::from_secs(30),
        || {
            arrivals
                .lock()
                .unwrap()
                .iter()
                .any(|(t, device)| *t > refused_by && device == "RobotToScanner")
        },
    );
    good.store(false, Ordering::Relaxed);
    reader.join().unwrap();
    bridge.interrupt_ok();
    let log = bridge.log_text();
    for text in [
        "CRC mismatch",
        "announces a body of 1099511627776 bytes, more than the 65536-byte limit",
        "unknown message type \"NONSENSE\"",
        "connection closed inside a message",
    ] {
        assert!(log.contains(text), "no `{text}` in the log:\n{log}");
    }
    let stats = ProcessStats::read(&d.join("bridge.json")).unwrap();
    let clients = &bridge_figures(&stats).clients;
    assert_eq!(clients.accepted, 5);
    for kind in ["crc", "body_too_large", "unknown_type", "truncated"] {
        assert_eq!(clients.closed.get(kind), Some(&1), "{clients:?}");
    }
    assert_eq!(clients.received.get("STATUS"), Some(&1), "{clients:?}");
    l.stop();
}

#[test]
fn the_live_source_drops_a_server_that_sends_garbage_and_reconnects() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    let server = std::thread::spawn(move || {
        // Header versions 1 and 2 mixed; tool C as POSITION, the others as TRANSFORM.
        let frame = |t: u64, out: &mut Vec<u8>| {
            for (i, name) in ["AToTracker", "BToTracker", "CToTracker"]
                .iter()
                .enumerate()
            {
                let x = i as f32 * 10.0;
                let content = if i == 2 {
                    Content::Position {
                        position: [x, 1.0, 2.0],
                        quaternion: Some([0.0, 0.0, 0.0, 1.0]),
                    }
                } else {
                    Content::Transform {
                        matrix: [
                            [1.0, 0.0, 0.0, x],
                            [0.0, 1.0, 0.0, 1.0],
                            [0.0, 0.0, 1.0, 2.0],
                        ],
                    }
                };
                let mut m = Message::new(name, Timestamp::from_ns(t), content);
                m.version = if i == 0 { 1 } else { 2 };
                igtl::encode(&m, out).unwrap();
            }
        };
        // First connection: a frame, then a message with a bad CRC.
        let (mut s, _) = listener.accept().unwrap();
        let mut bytes = Vec::new();
        frame(1_000_000, &mut bytes);
        let mut bad = Vec::new();
        frame(2_000_000, &mut bad);
        *bad.last_mut().unwrap() ^= 1;
        bytes.extend_from_slice(&bad);
        s.write_all(&bytes).unwrap();
        // Second connection: ten good frames, then goodbye. Nobody listens
        // any more, so the source's next attempt is refused (not a third
        // connection made in the kernel's backlog, however slow this thread).
        let (mut s, _) = listener.accept().unwrap();
        drop(listener);
        let mut bytes = Vec::new();
        for k in 0..10 {
            frame(3_000_000 + k * 1_000_000, &mut bytes);
        }
        s.write_all(&bytes).unwrap();
        // Goodbye, gracefully: what the source sent is read to its end, so
        // the close is no reset that could lose the frames in its buffer.
        s.shutdown(std::net::Shutdown::Write).unwrap();
        std::io::copy(&mut s, &mut std::io::sink()).unwrap();
    });
    let prefix = unique_prefix("igtl-garbage");
    let stats_file = d.join("source.json");
    let mut source = Proc::start(
        "tracker-feed",
        &[
            "igtl",
            "--connect",
            &format!("127.0.0.1:{port}"),
            "--markers",
            "AToTracker,BToTracker,CToTracker",
            "--prefix",
            &prefix,
            "--stats",
            &path(&stats_file),
        ],
        d,
        "source",
    );
    server.join().unwrap();
    wait_for(
        "the second connection to end",
        Duration::from_secs(30),
        || source.log_text().matches("ended (").count() >= 2,
    );
    source.interrupt_ok();
    let stats = ProcessStats::read(&stats_file).unwrap();
    let link = tracker_link(&stats);
    let c = &link.connections;
    assert_eq!(c.established, 2, "{c:?}");
    assert_eq!(c.ended.get("crc"), Some(&1), "{c:?}");
    // One frame before the garbage (the frame it broke is dropped with the
    // connection, but its first two tools had arrived: published as
    // incomplete), ten after.
    assert_eq!(stats.published, 12, "{}", source.log_text());
    assert!(source.log_text().contains("CRC mismatch"));
    let used = &link.messages.used;
    // C's report of the broken frame was the one with the bad CRC.
    assert_eq!(
        used.get("CToTracker"),
        Some(&11),
        "POSITION counts as a tool: {used:?}"
    );
    assert_eq!(
        used.get("AToTracker"),
        Some(&12),
        "header version 1 too: {used:?}"
    );
}

/// A client that connects with a tiny receive window and never reads.
fn stalled_client(port: u16) -> TcpStream {
    use rustix::net::{AddressFamily, SocketType, sockopt};
    let fd = rustix::net::socket(AddressFamily::INET, SocketType::STREAM, None).unwrap();
    sockopt::set_socket_recv_buffer_size(&fd, 4096).unwrap();
    let address: std::net::SocketAddr = ([127, 0, 0, 1], port).into();
    rustix::net::connect(&fd, &address).unwrap();
    TcpStream::from(fd)
}

#[test]
fn a_stalled_client_is_dropped_alone_and_the_others_are_served() {
    let mut l = EndlessLoop::start("igtl-stall", "id,x_mm,y_mm,z_mm\n1,-40,5,45\n");
    let d = l.dir.path().to_path_buf();
    let d = d.as_path();
    let (mut bridge, port) = start_bridge(&l, &["--every-sample", "--client-queue-bytes", "32768"]);
    let (mut client, received, stop) = slicer_client(&l, &bridge, port);
    let _stalled = stalled_client(port);
    l.run_sim(4.0);
    std::fs::write(&stop, "").unwrap();
    client.wait_ok(Duration::from_secs(30));
    bridge.interrupt_ok();
    let log = bridge.log_text();
    assert!(log.contains("queued and not read (stalled)"), "{log}");
    let stats = ProcessStats::read(&d.join("bridge.json")).unwrap();
    let clients = &bridge_figures(&stats).clients;
    assert_eq!(clients.closed.get("stalled"), Some(&1), "{clients:?}");
    // The reading client got every pose the bridge turned into a transform.
    let markers = jsonl(&received)
        .into_iter()
        .filter(|m| m["device"] == "MarkerToScanner")
        .count() as u64;
    let counts = stats.consumed.unwrap();
    assert!(markers + 5 >= counts.processed, "{markers} of {counts:?}");
    assert!(markers > 1000, "{markers} in 4 s at 500 Hz");
    l.stop();
}

/// Each of the bridge's streams is among `messages`.
fn every_stream_arrived(messages: &[serde_json::Value]) {
    for device in [
        "RobotToScanner",
        "MarkerToScanner",
        "NeedleToScanner",
        "TargetToScanner",
    ] {
        assert!(
            messages.iter().any(|m| m["device"] == device),
            "no {device} in {} messages",
            messages.len()
        );
    }
}

/// A client of a library without header version 2 (it never sends one) is
/// sent version 1, with no metadata, and reads every stream, as PLUS does.
#[test]
fn a_header_version_1_client_reads_everything() {
    let mut l = EndlessLoop::start("igtl-v1-auto", "id,x_mm,y_mm,z_mm\n1,-40,5,45\n");
    let (mut bridge, port) = start_bridge(&l, &[]);
    let (mut client, received, stop) = slicer_client_of_version(&l, &bridge, port, 1);
    l.run_sim(1.0);
    std::fs::write(&stop, "").unwrap();
    client.wait_ok(Duration::from_secs(30));
    bridge.interrupt_ok();
    let messages = jsonl(&received);
    every_stream_arrived(&messages);
    let wrong: Vec<_> = messages
        .iter()
        .filter(|m| m["header_version"] != 1 || m["metadata"] != serde_json::json!({}))
        .collect();
    assert!(
        wrong.is_empty(),
        "{} of {}: {:?}",
        wrong.len(),
        messages.len(),
        wrong.first()
    );
    l.stop();
}

/// `--header-version 1` sends version 1 even to a client that announced 2.
#[test]
fn header_version_1_reaches_a_pyigtl_client() {
    let mut l = EndlessLoop::start("igtl-v1", "id,x_mm,y_mm,z_mm\n1,-40,5,45\n");
    let (mut bridge, port) = start_bridge(&l, &["--header-version", "1"]);
    let (mut client, received, stop) = slicer_client(&l, &bridge, port);
    l.run_sim(1.0);
    std::fs::write(&stop, "").unwrap();
    client.wait_ok(Duration::from_secs(30));
    bridge.interrupt_ok();
    let messages = jsonl(&received);
    let markers: Vec<_> = messages
        .iter()
        .filter(|m| m["device"] == "MarkerToScanner")
        .collect();
    assert!(markers.len() >= 20, "{} in 1 s", markers.len());
    assert!(
        messages
            .iter()
            .all(|m| m["header_version"] == 1 && m["metadata"] == serde_json::json!({}))
    );
    l.stop();
}

/// The client of `tests/cpp/v1_client.cxx`, built against the reference
/// OpenIGTLink library (Debian's libopenigtlink-dev 1.11, header version 1
/// only) into the target directory on first use. `.ci/run` installs the
/// package; on a machine without it the test installs it where it may (as
/// root), and otherwise says what to install.
pub(crate) fn reference_v1_client() -> &'static Path {
    static CLIENT: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    CLIENT.get_or_init(|| {
        let header = Path::new("/usr/include/openigtlink/igtlClientSocket.h");
        if !header.exists() {
            let root = rustix::process::geteuid().is_root();
            assert!(
                root,
                "the reference OpenIGTLink library is missing: apt-get install libopenigtlink-dev g++"
            );
            for args in [
                &["update", "-qq"][..],
                &["install", "-y", "-qq", "libopenigtlink-dev", "g++"][..],
            ] {
                let out = std::process::Command::new("apt-get").args(args).output().unwrap();
                assert!(
                    out.status.success(),
                    "apt-get {args:?}: {}",
                    String::from_utf8_lossy(&out.stderr)
                );
            }
        }
        let source = Path::new(env!("CARGO_MANIFEST_DIR")).join("cpp/v1_client.cxx");
        let exe = integration_tests::bin_dir().join("igtl-reference-v1-client");
        let out = std::process::Command::new("g++")
            .args(["-O1", "-I/usr/include/openigtlink"])
            .arg(&source)
            .args(["-lOpenIGTLink", "-o"])
            .arg(&exe)
            .output()
            .expect("run g++");
        assert!(
            out.status.success(),
            "g++ {}: {}",
            source.display(),
            String::from_utf8_lossy(&out.stderr)
        );
        exe
    })
}

/// The strictest version-1 peer: a client of the reference C++ library,
/// which knows no header version 2, reads every stream and the answers to
/// its polls, each body unpacked with a good CRC, all in version 1.
#[test]
fn a_client_of_the_reference_cpp_library_reads_everything() {
    let client_exe = reference_v1_client();
    let mut l = EndlessLoop::start("igtl-cpp-v1", "id,x_mm,y_mm,z_mm\n1,-40,5,45\n");
    let (mut bridge, port) = start_bridge(&l, &[]);
    let d = l.dir.path().to_path_buf();
    let out_file = d.join("cpp-client.jsonl");
    let mut client = std::process::Command::new(client_exe)
        .args([port.to_string(), "6".into()])
        .stdout(std::fs::File::create(&out_file).unwrap())
        .stderr(std::fs::File::create(d.join("cpp-client.log")).unwrap())
        .spawn()
        .unwrap();
    wait_for_log(&bridge, "connected");
    l.run_sim(2.0);
    let status = client.wait().unwrap();
    assert!(
        status.success(),
        "the C++ client failed: {}",
        std::fs::read_to_string(d.join("cpp-client.log")).unwrap_or_default()
    );
    bridge.interrupt_ok();
    let messages = jsonl(&out_file);
    every_stream_arrived(&messages);
    let bad: Vec<_> = messages
        .iter()
        .filter(|m| m["header_version"] != 1 || m["unpacked"] != true)
        .collect();
    assert!(
        bad.is_empty(),
        "{} of {}: {:?}",
        bad.len(),
        messages.len(),
        bad.first()
    );
    let current = messages
        .iter()
        .find(|m| m["device"] == "CURRENT_STATUS")
        .expect("the CURRENT_STATUS poll answered");
    assert_eq!(current["code"], 1);
    assert_eq!(current["error_name"], "UNDEFINED");
    let aligned = messages
        .iter()
        .find(|m| m["device"] == "IS_IN_TARGETING_POS")
        .expect("the CURRENT_POSITION poll answered");
    assert_eq!(aligned["text"], "0");
    l.stop();
}

/// The OpenIGTLink bridge's figures in its stats.
fn bridge_figures(stats: &ProcessStats) -> &IgtlBridgeFigures {
    stats
        .figures()
        .unwrap_or_else(|| panic!("not the bridge's stats: {:?}", stats.process()))
}

/// A live tracker's link, in `tracker-feed igtl`'s stats.
fn tracker_link(stats: &ProcessStats) -> &TrackerLinkFigures {
    stats
        .figures::<FeedFigures>()
        .and_then(|f| f.link.as_ref())
        .unwrap_or_else(|| panic!("no tracker link in {:?}", stats.figures))
}
