//! The drive host through a real process: the test is the controller, on
//! the loop's setpoint service, and a real `tracker-feed sim` is the
//! drives. Setpoints out of order, EMERGENCY, a command with the drives
//! off, the switch back on and a controller that falls silent mid-motion:
//! each does to the plant's encoders what the host's rules say.

use std::path::Path;
use std::time::{Duration, Instant};

use integration_tests::{Proc, TestPrefix, Witness, unique_prefix};
use shared_types::wire::{JointSetpoint, JointState, SetpointStatus};
use transport::link::WaitMode;
use transport::services::{IoxLink, Outbox, Services};

/// A slow motor (its lag, s), so that a motion lasts seconds and where it
/// stopped tells whether it was stopped.
const CONFIG: &str = "[plant]\nmotor_lag_s = 3.0\n[faults]\ncommand_watchdog_ms = 300.0\n";

/// Where a motor stopped stands still to the encoders' resolution (mm).
const STILL_MM: f64 = 0.0011;

fn setpoint(seq: u64, status: SetpointStatus, translation_mm: f64) -> JointSetpoint {
    JointSetpoint::to_joints(
        seq,
        status,
        [translation_mm, 0.0, 0.0],
        shared_types::clock::monotonic_ns(),
    )
}

/// The encoders' newest translation (mm), after `wait`.
fn translation_after(readings: &mut Witness<JointState>, wait: Duration) -> f64 {
    let until = Instant::now() + wait;
    let mut newest = None;
    while Instant::now() < until || newest.is_none() {
        readings.wait(Duration::from_millis(20));
        if let Some(r) = readings.drain().last() {
            newest = Some(r.joints[0]);
        }
        assert!(
            Instant::now() < until + Duration::from_secs(30),
            "no reading"
        );
    }
    newest.unwrap_or_default()
}

/// Whether the translation stands still over `span`, once what was just
/// sent has had time to reach the drives, and where.
fn standing(readings: &mut Witness<JointState>, span: Duration) -> (bool, f64) {
    let a = translation_after(readings, Duration::from_millis(300));
    let b = translation_after(readings, span);
    ((b - a).abs() <= STILL_MM, b)
}

/// A real `tracker-feed sim` as the drives, and the test as their
/// controller on the loop's setpoint service.
struct PlantDrives {
    readings: Witness<JointState>,
    commands: Outbox<JointSetpoint>,
    _link: IoxLink,
    feed: Proc,
    /// Its services' files, removed last.
    _prefix: TestPrefix,
}

impl PlantDrives {
    /// The feed started in `d` with `args` besides `sim` and its prefix
    /// (named after `name`).
    fn start(d: &Path, name: &str, args: &[&str]) -> Self {
        let prefix = unique_prefix(name);
        let readings = Witness::<JointState>::open(&prefix, Services::joint_states);
        let services = Services::new(&prefix);
        let link = IoxLink::new(&services, "test-controller", WaitMode::Block).unwrap();
        let commands = link.sink::<JointSetpoint>(&services.setpoints()).unwrap();
        let line = [&["sim", "--prefix", prefix.as_str()], args].concat();
        let feed = Proc::start("tracker-feed", &line, d, "feed");
        Self {
            readings,
            commands,
            _link: link,
            feed,
            _prefix: prefix,
        }
    }
}

#[test]
fn the_plants_drives_keep_the_hosts_order_latch_and_watchdog() {
    let dir = tempfile::tempdir().unwrap();
    let d: &Path = dir.path();
    std::fs::write(d.join("robot.toml"), CONFIG).unwrap();
    let p = |name: &str| d.join(name).display().to_string();
    let mut drives = PlantDrives::start(
        d,
        "drive-host",
        &["--config", &p("robot.toml"), "--stats", &p("feed.json")],
    );
    let PlantDrives {
        readings,
        commands,
        feed,
        ..
    } = &mut drives;
    // Its encoders read once its setpoint thread listens.
    let home = translation_after(readings, Duration::ZERO);
    let mut send = |sp: JointSetpoint| commands.send(sp).unwrap();

    // A hold's command moves the motor, and arms no watchdog.
    send(setpoint(10, SetpointStatus::Holding, 20.0));
    let start = Instant::now();
    while translation_after(readings, Duration::ZERO) < home + 0.5 {
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "the motor never moved:\n{}",
            feed.log_text()
        );
    }
    // Not newer: refused, the motor goes on to 20 mm.
    send(setpoint(10, SetpointStatus::Servo, -20.0));
    send(setpoint(9, SetpointStatus::Servo, -20.0));
    // EMERGENCY: it stops where it is, and a motion after it is refused.
    send(setpoint(11, SetpointStatus::DrivesOff, 0.0));
    let (still, off_at) = standing(readings, Duration::from_millis(300));
    // It had moved (the half millimetre waited for, to the encoders'
    // resolution: the EMERGENCY may land at once) and stopped far short.
    assert!(
        still && off_at >= home + 0.5 - STILL_MM && off_at < 19.0,
        "{off_at}"
    );
    send(setpoint(12, SetpointStatus::Servo, -20.0));
    let (still, at) = standing(readings, Duration::from_millis(300));
    assert!(
        still && (at - off_at).abs() <= STILL_MM,
        "{at} after {off_at}"
    );

    // Switched on where it is, then a motion the controller abandons: the
    // watchdog holds it where the motor is, far short of its command.
    send(setpoint(13, SetpointStatus::DrivesOn, off_at));
    send(setpoint(14, SetpointStatus::Servo, 40.0));
    let start = Instant::now();
    while translation_after(readings, Duration::ZERO) <= off_at + STILL_MM {
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "not switched on again:\n{}",
            feed.log_text()
        );
    }
    // It moves until the watchdog holds it (1.5 s without a setpoint):
    // then it stands, short of the 40 mm it was sent to.
    let held_at = loop {
        let (still, at) = standing(readings, Duration::from_millis(500));
        if still {
            break at;
        }
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "never held:\n{}",
            feed.log_text()
        );
    };
    assert!(held_at < 30.0, "{held_at}");
    feed.interrupt_ok();

    let stats: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("feed.json")).unwrap()).unwrap();
    let host = &stats["extra"]["drive_host"];
    let setpoints = &host["setpoints"];
    // Four are acted on: the hold, EMERGENCY, and the switch on with the
    // motion after it, which the drives take one after the other or, sent
    // together, as one batch whose newest is written (the other then
    // superseded).
    let count = |v: &serde_json::Value| v.as_u64().unwrap_or(0);
    assert_eq!(
        count(&setpoints["processed"]) + count(&setpoints["superseded"]),
        4,
        "{host}"
    );
    assert!(count(&setpoints["processed"]) >= 3, "{host}");
    assert_eq!(setpoints["rejected"]["not_newer"], 2, "{host}");
    assert_eq!(setpoints["rejected"]["drives_off"], 1, "{host}");
    assert_eq!(
        (
            &host["switched_off"],
            &host["switched_on"],
            &host["watchdog_holds"]
        ),
        (&1.into(), &1.into(), &1.into()),
        "{host}"
    );
}

/// A calibration's transmissions, as `registration temporal-calibrate
/// --json` prints them: translation 0.98 mm of joint per mm of encoder,
/// the joint 5 mm on where the encoder reads 0; the other joints none.
const TRANSMISSIONS: &str = r#"{"estimate": {"delay_ms": 0.0, "transmissions": [
    {"joint": "translation", "scale": 0.98, "scale_sigma": 0.001,
     "offset": 5.0, "offset_sigma": 0.05, "backlash": 0.1, "backlash_sigma": 0.01}]}}"#;

#[test]
fn the_plants_drives_are_read_and_commanded_in_joint_space_through_the_transmissions() {
    let dir = tempfile::tempdir().unwrap();
    let d: &Path = dir.path();
    std::fs::write(d.join("transmissions.json"), TRANSMISSIONS).unwrap();
    let p = |name: &str| d.join(name).display().to_string();
    let mut drives = PlantDrives::start(
        d,
        "drive-host-joints",
        &["--transmissions", &p("transmissions.json")],
    );
    let PlantDrives {
        readings,
        commands,
        feed,
        ..
    } = &mut drives;
    let _ = translation_after(readings, Duration::ZERO);
    // Joint 24.6 mm: the motor at (24.6 − 5) / 0.98 = 20 mm.
    commands
        .send(setpoint(1, SetpointStatus::Servo, 24.6))
        .unwrap();
    let start = Instant::now();
    let mut seen = 0;
    let settled = loop {
        readings.wait(Duration::from_millis(20));
        let mut last = None;
        for r in readings.drain() {
            // Every reading, moving or not, is the encoders through the
            // transmission, and says so.
            assert!(r.transmitted(), "{r:?}");
            let expected = 0.98 * r.actuator_joints[0] + 5.0;
            assert!((r.joints[0] - expected).abs() < 1e-9, "{r:?}");
            assert_eq!(r.joints[1..], r.actuator_joints[1..], "no transmission");
            seen += 1;
            last = Some(r);
        }
        if let Some(r) = last.filter(|r| (r.actuator_joints[0] - 20.0).abs() < 0.01) {
            break r;
        }
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "the motor never reached 20 mm:\n{}",
            feed.log_text()
        );
    };
    assert!(seen > 1);
    assert!((settled.joints[0] - 24.6).abs() < 0.01, "{settled:?}");
    feed.interrupt_ok();
}
