//! The processes one by one over real shared memory: replay through
//! registration and controller, stale tracking, and record → replay → record.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use controller::servo::{Controller, Options, ServoMode, TargetSpec, TrackedPose};
use controller::tracking::Measured;
use formats::calibration::Calibration;
use formats::feed::{FeedSample, read_feed_file};
use integration_tests::{
    Proc, Witness, calibrate_default_robot, path, unique_prefix, write_simulated_feed as write_feed,
};
use nalgebra::Point3;
use registration::PoseEstimator;
use robot_model::{ExitAngle, Joints, RobotConfig};
use shared_types::figures::{ControllerFigures, HoldReason};
use shared_types::process_stats::ProcessStats;
use shared_types::wire::{JointSetpoint, PoseStatus, SetpointStatus};
use transport::services::Services;

/// A servo that never gives up on its target: the replayed robot does not
/// move, so the target is never reached and nothing depends on time.
const PATIENT: &str = "[servo]\ntarget_timeout_s = 600.0\n";

/// Drains a witness subscriber until `until` says stop.
fn collect(
    witness: &mut Witness<JointSetpoint>,
    mut until: impl FnMut(&[JointSetpoint]) -> bool,
) -> Vec<JointSetpoint> {
    let mut got = Vec::new();
    let start = Instant::now();
    while !until(&got) {
        witness.wait(Duration::from_millis(20));
        got.extend(witness.drain());
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "timed out with {} setpoints",
            got.len()
        );
    }
    got
}

/// registration and controller running on a calibration of the default
/// robot, one target in robot coordinates, a witness on the setpoints, and a
/// feed file of the robot held still — connected, waiting for a feed.
struct Pipeline {
    dir: tempfile::TempDir,
    witness: Witness<JointSetpoint>,
    registration: Proc,
    controller: Proc,
    calibration: std::path::PathBuf,
    feed: std::path::PathBuf,
    /// Last: its leftovers are removed after everything above is gone.
    prefix: integration_tests::TestPrefix,
}

impl Pipeline {
    fn start(name: &str, held_at: Joints, samples: usize, target: [f64; 3], wait: &str) -> Self {
        Self::start_with_servo(name, held_at, samples, target, wait, Some("tracking"))
    }

    /// The same, the controller's `--servo` as given (its default without).
    fn start_with_servo(
        name: &str,
        held_at: Joints,
        samples: usize,
        target: [f64; 3],
        wait: &str,
        servo: Option<&str>,
    ) -> Self {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let calibration = calibrate_default_robot(d);
        let config = d.join("robot.toml");
        std::fs::write(&config, PATIENT).unwrap();
        let feed = d.join("feed.csv");
        write_feed(&feed, held_at, samples);
        let targets = d.join("targets.csv");
        std::fs::write(
            &targets,
            format!(
                "id,x_mm,y_mm,z_mm\n7,{},{},{}\n",
                target[0], target[1], target[2]
            ),
        )
        .unwrap();
        let prefix = unique_prefix(name);
        let services = Services::new(&prefix);
        let witness = Witness::open(&prefix, Services::setpoints);
        let common = [
            "--prefix".to_string(),
            prefix.clone(),
            "--config".into(),
            path(&config),
            "--wait".into(),
            wait.into(),
        ];
        let registration = Proc::start(
            "registration",
            &[
                vec![
                    "run".into(),
                    "--calibration".into(),
                    path(&calibration),
                    "--stats".into(),
                    path(&d.join("reg.json")),
                ],
                common.to_vec(),
            ]
            .concat(),
            d,
            "registration",
        );
        let controller = Proc::start(
            "controller",
            &[
                vec![
                    "run".into(),
                    "--calibration".into(),
                    path(&calibration),
                    "--targets".into(),
                    path(&targets),
                ],
                vec![
                    "--target-frame".into(),
                    "robot".into(),
                    "--stats".into(),
                    path(&d.join("ctl.json")),
                ],
                // A replayed feed has no encoders: the per-pose servo,
                // whose every setpoint the model below reproduces (asked
                // for, or the fused servo's own choice with no encoders).
                servo.map_or(Vec::new(), |s| vec!["--servo".into(), s.into()]),
                common.to_vec(),
            ]
            .concat(),
            d,
            "controller",
        );
        let start = std::time::Instant::now();
        while !services.connected(witness.node(), 1, 1, 0).unwrap() {
            assert!(
                start.elapsed() < Duration::from_secs(30),
                "registration and controller did not connect; logs:\n{}\n{}",
                registration.log_text(),
                controller.log_text()
            );
            std::thread::sleep(Duration::from_millis(2));
        }
        Self {
            dir,
            prefix,
            witness,
            registration,
            controller,
            calibration,
            feed,
        }
    }

    fn replay(&self, rate: &str) -> Proc {
        Proc::start(
            "tracker-feed",
            &[
                "replay".to_string(),
                path(&self.feed),
                "--rate".into(),
                rate.into(),
                "--prefix".into(),
                self.prefix.clone(),
            ],
            self.dir.path(),
            "replay",
        )
    }

    /// Stops registration and controller (SIGINT); both must exit cleanly.
    fn stop(&mut self) {
        assert!(
            self.registration.interrupt().success(),
            "{}",
            self.registration.log_text()
        );
        assert!(
            self.controller.interrupt().success(),
            "{}",
            self.controller.log_text()
        );
    }

    fn stats(&self, which: &str) -> ProcessStats {
        ProcessStats::read(&self.dir.path().join(format!("{which}.json"))).unwrap()
    }
}

#[test]
fn replayed_feed_gives_exactly_the_setpoints_the_geometry_core_computes() {
    replay_matches_the_model(Some("tracking"));
}

/// The fused servo (the default) on a replay without encoders: no
/// joint-state publisher exists, so it servos on tracking from the first
/// pose. Until 2026-12-18 it waited a second for encoders first, and the
/// first 200 poses made no setpoint (the count below failed).
#[test]
fn a_replay_without_encoders_is_servoed_from_its_first_pose_by_the_default_servo() {
    replay_matches_the_model(None);
}

fn replay_matches_the_model(servo: Option<&str>) {
    let q = Joints {
        translation_mm: 30.0,
        rotation_rad: 10f64.to_radians(),
        insertion_mm: 40.0,
    };
    let target = [-40.0, 0.0, 50.0];
    let name = if servo.is_some() {
        "replay"
    } else {
        "replay-fused"
    };
    let mut p = Pipeline::start_with_servo(name, q, 400, target, "block", servo);
    let mut replay = p.replay("200");
    // Drain the witness while the replay runs (its buffer holds 256), until
    // the replay has ended and no setpoint has come for half a second.
    let mut quiet_since = Instant::now();
    let mut last_len = 0;
    let got = collect(&mut p.witness, |g| {
        if g.len() != last_len {
            last_len = g.len();
            quiet_since = Instant::now();
        }
        replay.child.try_wait().unwrap().is_some()
            && quiet_since.elapsed() > Duration::from_millis(500)
    });
    assert!(
        replay.wait(Duration::from_secs(1)).success(),
        "{}",
        replay.log_text()
    );
    p.stop();

    // The same computation, in this process, on the same file, over the poses
    // the controller acted on (each setpoint names its source sample).
    let config = RobotConfig::from_toml_str(PATIENT).unwrap();
    let calibration = Calibration::read_file(&p.calibration).unwrap();
    let estimator = PoseEstimator::new(&calibration, config.registration);
    let robot = config
        .robot_with_exit_angle(ExitAngle::from_radians(calibration.exit_angle_rad).unwrap())
        .unwrap();
    let target = Point3::from(target);
    let spec = TargetSpec {
        id: 7,
        robot_mm: target,
        scanner_mm: calibration.scanner_from_robot * target,
    };
    let options = Options {
        mode: ServoMode::Tracking,
        ..Options::default()
    };
    let mut model = Controller::new(robot, config.servo, options, [spec]);
    let (_, samples) = read_feed_file(&p.feed).unwrap();
    let by_seq: BTreeMap<u64, &FeedSample> = samples.iter().map(|s| (s.seq, s)).collect();
    let usable = samples
        .iter()
        .filter(|s| {
            estimator
                .estimate_sample(&s.to_wire(0).unwrap(), 0)
                .status()
                == Some(PoseStatus::Ok)
        })
        .count();
    assert!(
        usable > 300 && usable < 400,
        "{usable} usable of 400: the faults should refuse some"
    );
    assert!(
        got.len() * 2 > usable,
        "{} setpoints for {usable} usable samples",
        got.len()
    );
    // After the replay ends the controller holds: one last setpoint, with no
    // source pose, repeating the last command. (A machine that stalls for the
    // stale timeout mid-replay makes a hold there too; a hold moves nothing,
    // so the servo's setpoints are still the model's.)
    let (hold, _) = got.split_last().unwrap();
    let servo: Vec<&JointSetpoint> = got
        .iter()
        .filter(|sp| sp.status() != Some(SetpointStatus::Holding))
        .collect();
    assert_eq!(hold.status(), Some(SetpointStatus::Holding));
    assert_eq!(hold.joints, servo.last().unwrap().joints);
    for (i, sp) in servo.iter().enumerate() {
        let wire = by_seq[&sp.source_seq].to_wire(0).unwrap();
        let pose = estimator.estimate_sample(&wire, 0);
        assert_eq!(
            pose.status(),
            Some(PoseStatus::Ok),
            "setpoint from a refused pose (seq {})",
            sp.source_seq
        );
        let now = (i as u64 + 1) * 5_000_000;
        let tracked = TrackedPose {
            stamp_ns: now,
            measured: Measured {
                translation_mm: pose.measured_translation_mm,
                rotation_rad: pose.measured_rotation_rad,
                insertion_mm: None,
            },
        };
        model.on_pose(&tracked, now).unwrap();
        let expected = model.step(now).unwrap();
        assert_eq!(
            sp.joints,
            [
                expected.joints.translation_mm,
                expected.joints.rotation_rad,
                expected.joints.insertion_mm
            ],
            "setpoint {i} (seq {})",
            sp.source_seq
        );
        assert_eq!(sp.predicted_tip_error_mm, expected.predicted_tip_error_mm);
        assert_eq!(sp.target_id, 7);
    }
    // Accounting at both consumers.
    let reg = p.stats("reg");
    let c = reg.consumed.unwrap();
    assert_eq!(
        c.total(),
        400,
        "registration accounts for every replayed sample: {c:?}"
    );
    let ctl = p.stats("ctl");
    let poses = ctl.consumed.unwrap();
    assert_eq!(
        poses.total(),
        reg.published,
        "controller accounts for every pose: {poses:?}"
    );
    assert_eq!(
        poses.lost, 0,
        "no pose lost between registration and controller"
    );
    assert_eq!(
        poses.processed as usize,
        servo.len(),
        "one setpoint per pose acted on, all seen on the service"
    );
    assert_eq!(ctl.published as usize, got.len(), "and the hold");
}

#[test]
fn stopping_the_feed_makes_the_controller_report_stale_tracking_and_hold() {
    let q = Joints {
        translation_mm: 20.0,
        rotation_rad: 0.0,
        insertion_mm: 45.0,
    };
    let mut p = Pipeline::start("stale", q, 200, [-40.0, 0.0, 50.0], "block");
    let mut replay = p.replay("200");
    let mut got = collect(&mut p.witness, |_| {
        replay.child.try_wait().unwrap().is_some()
    });
    assert!(replay.wait(Duration::from_secs(1)).success());
    // The replay takes a while to exit after its last sample: the hold may
    // have come before it had.
    let held = |g: &[JointSetpoint]| {
        g.last().and_then(JointSetpoint::status) == Some(SetpointStatus::Holding)
    };
    if !held(&got) {
        got.extend(collect(&mut p.witness, held));
    }
    // The hold came (collect gives up after its own limit); how soon after
    // the 200 ms stale timeout depends on the machine, so it is not asserted.
    let hold = got.last().unwrap();
    let before = got[got.len() - 2];
    assert_eq!(hold.status(), Some(SetpointStatus::Holding));
    assert_eq!(
        hold.joints, before.joints,
        "the hold repeats the last safe setpoint"
    );
    // Nothing moves while the tracking is gone.
    let more = collect(&mut p.witness, {
        let start = Instant::now();
        move |_| start.elapsed() > Duration::from_millis(600)
    });
    assert!(
        more.is_empty(),
        "{} setpoints sent while holding",
        more.len()
    );
    assert!(p.controller.interrupt().success());
    let log = p.controller.log_text();
    assert!(
        log.contains(
            "controller: stale tracking: no usable pose for 200 ms (the tracker's period and a margin); \
             holding the last safe setpoint"
        ),
        "{log}"
    );
    let stats = p.stats("ctl");
    // At least the hold after the feed stopped; a machine that stalls for
    // the stale timeout during the replay makes more.
    let figures: &ControllerFigures = stats.figures().expect("the controller's figures");
    assert!(figures.holds >= 1, "{figures:?}");
    assert_eq!(figures.holding_at_exit, Some(HoldReason::TrackingStale));
}

#[test]
fn record_replay_record_is_identical_and_every_sample_is_recorded() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // 1. Record the simulator for a second.
    let prefix = unique_prefix("record1");
    let rec_stats = d.join("rec1.json");
    let sim_stats = d.join("sim.json");
    let first = d.join("first.csv");
    let mut rec = Proc::start(
        "tracker-feed",
        &[
            "record".to_string(),
            "--out".into(),
            path(&first),
            "--prefix".into(),
            prefix.clone(),
            "--stats".into(),
            path(&rec_stats),
        ],
        d,
        "record1",
    );
    let mut sim = Proc::start(
        "tracker-feed",
        &[
            "sim".to_string(),
            "--duration".into(),
            "1".into(),
            "--wait-for-subscribers".into(),
            "1".into(),
            "--prefix".into(),
            prefix.to_string(),
            "--stats".into(),
            path(&sim_stats),
        ],
        d,
        "sim",
    );
    assert!(
        sim.wait(Duration::from_secs(30)).success(),
        "{}",
        sim.log_text()
    );
    assert!(rec.interrupt().success(), "{}", rec.log_text());
    let published = ProcessStats::read(&sim_stats).unwrap().published;
    let recorded = ProcessStats::read(&rec_stats).unwrap().consumed.unwrap();
    assert!(
        published >= 400,
        "{published} samples in a second at 500 Hz"
    );
    assert_eq!(
        recorded.processed, published,
        "the recorder wrote every published sample: {recorded:?}"
    );
    assert_eq!(recorded.lost, 0);

    // 2. Replay that file and record it again.
    let prefix = unique_prefix("record2");
    let second = d.join("second.csv");
    let mut rec = Proc::start(
        "tracker-feed",
        &[
            "record".to_string(),
            "--out".into(),
            path(&second),
            "--prefix".into(),
            prefix.clone(),
        ],
        d,
        "record2",
    );
    let mut replay = Proc::start(
        "tracker-feed",
        &[
            "replay".to_string(),
            path(&first),
            "--rate".into(),
            "2000".into(),
            "--wait-for-subscribers".into(),
            "1".into(),
            "--prefix".into(),
            prefix.to_string(),
        ],
        d,
        "replay",
    );
    assert!(
        replay.wait(Duration::from_secs(30)).success(),
        "{}",
        replay.log_text()
    );
    // The recorder drains what it was sent before it ends.
    assert!(rec.interrupt().success());
    let (a, b) = (
        std::fs::read_to_string(&first).unwrap(),
        std::fs::read_to_string(&second).unwrap(),
    );
    assert_eq!(a.lines().count() as u64, published + 1);
    assert!(a == b, "record → replay → record changed the file");
}

#[test]
fn busy_polling_consumers_deliver_the_same_accounting() {
    let q = Joints {
        translation_mm: 20.0,
        rotation_rad: 0.1,
        insertion_mm: 45.0,
    };
    let mut p = Pipeline::start("spin", q, 300, [-40.0, 0.0, 50.0], "spin");
    let mut replay = p.replay("200");
    assert!(replay.wait(Duration::from_secs(30)).success());
    // Nothing to wait for: registration, stopped first, takes what is left
    // in its buffer and sends its last pose before it ends, and the
    // controller, stopped after it, takes that.
    p.stop();
    let reg = p.stats("reg");
    let markers = reg.consumed.unwrap();
    assert_eq!(markers.total(), 300, "{markers:?}");
    let poses = p.stats("ctl").consumed.unwrap();
    assert_eq!(poses.total(), reg.published, "{poses:?}");
    // How many a spinning controller overtakes depends on the machine's load
    // (beside a build it superseded 27 of 254): only that it took poses holds.
    assert!(poses.processed > 0, "{poses:?}");
}

#[test]
fn looped_replay_keeps_sequence_numbers_and_times_increasing() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let feed = d.join("feed.csv");
    write_feed(
        &feed,
        Joints {
            translation_mm: 10.0,
            rotation_rad: 0.0,
            insertion_mm: 40.0,
        },
        50,
    );
    let (_, original) = read_feed_file(&feed).unwrap();
    let prefix = unique_prefix("loop");
    let recorded = d.join("recorded.csv");
    let mut rec = Proc::start(
        "tracker-feed",
        &[
            "record".to_string(),
            "--out".into(),
            path(&recorded),
            "--prefix".into(),
            prefix.clone(),
        ],
        d,
        "record",
    );
    let feed_path = path(&feed);
    let args = [
        "replay",
        &feed_path,
        "--as-recorded",
        "--loop",
        "--wait-for-subscribers",
        "1",
        "--prefix",
        &prefix,
    ];
    let mut replay = Proc::start("tracker-feed", &args, d, "replay");
    // 50 samples 2 ms apart: 0.1 s a round. Three rounds recorded (the
    // recorder writes as it goes, a buffer at a time), then it ends.
    let lines =
        || std::fs::read(&recorded).map_or(0, |b| b.iter().filter(|&&c| c == b'\n').count());
    integration_tests::wait_for("three rounds recorded", Duration::from_secs(60), || {
        lines() > 150
    });
    assert!(replay.interrupt().success(), "{}", replay.log_text());
    // The recorder drains what it was sent before it ends.
    assert!(rec.interrupt().success(), "{}", rec.log_text());
    let (_, got) = read_feed_file(&recorded).unwrap();
    assert!(got.len() >= 150, "only {} samples", got.len());
    let span_t = original[49].t_ns - original[0].t_ns + 2_000_000;
    for (i, s) in got.iter().enumerate() {
        let (round, k) = (i / 50, i % 50);
        assert_eq!(s.seq, original[k].seq + 50 * round as u64, "sample {i}");
        assert_eq!(
            s.t_ns,
            original[k].t_ns + span_t * round as u64,
            "sample {i}"
        );
        assert_eq!(s.markers, original[k].markers, "sample {i}");
    }
}
