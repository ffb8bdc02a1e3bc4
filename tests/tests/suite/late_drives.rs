//! Drives that start after the navigation, through the real processes: the
//! controller told its robot's drives read (`--encoders expected`, as
//! `guidance run` tells it) and the OpenIGTLink bridge serving a navigation
//! before any joint-state publisher exists; the simulated robot's feed only
//! later. A START_UP before the drives publish must not be answered ready
//! untested, as a robot without encoders is: a driver slower to start than
//! the navigation would let a frozen encoder through.

use std::time::Duration;

use integration_tests::{
    Proc, Witness, ZFRAME_IN_FRONT, calibrate_default_robot, path, python_peer, unique_prefix,
    wait_for,
};
use shared_types::wire::JointState;

/// Runs the acceptance client's `test` (`start_up:CODE:TEXT`) on `port` to
/// its end; it must pass.
fn start_up_answered(port: u16, test: &str, d: &std::path::Path, name: &str, logs: &[&Proc]) {
    let mut client = python_peer(
        "brp_acceptance.py",
        &[port.to_string(), test.into()],
        d,
        name,
    );
    let status = client.wait(Duration::from_secs(120));
    let others: String = logs
        .iter()
        .map(|p| format!("\n--- {}:\n{}", p.log.display(), p.log_text()))
        .collect();
    assert!(
        status.success(),
        "{name}: {test}:\n{}{others}",
        client.log_text()
    );
}

#[test]
fn a_start_up_before_the_drives_publish_is_not_answered_ready_and_the_next_tests_them() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let calibration = calibrate_default_robot(d);
    let config = d.join("robot.toml");
    std::fs::write(&config, ZFRAME_IN_FRONT).unwrap();
    let prefix = unique_prefix("late-drives");
    let common = [
        "--prefix".to_string(),
        prefix.to_string(),
        "--config".into(),
        path(&config),
        "--calibration".into(),
        path(&calibration),
    ];
    let mut controller = Proc::start(
        "controller",
        &[
            vec!["run".into(), "--encoders".into(), "expected".into()],
            common.to_vec(),
        ]
        .concat(),
        d,
        "controller",
    );
    let port_file = d.join("igtl-port");
    let mut bridge = Proc::start(
        "igtl-bridge",
        &[
            vec![
                "--port".into(),
                "0".into(),
                "--control".into(),
                "--brp-dialect".into(),
                "2013".into(),
                "--port-file".into(),
                path(&port_file),
            ],
            common.to_vec(),
        ]
        .concat(),
        d,
        "igtl-bridge",
    );
    let port = integration_tests::read_port_file(&port_file, &bridge);

    // No joint-state publisher yet: the START_UP waits for the drives'
    // readings, and none comes within `encoder_loss_ms`. A controller that
    // took this for a robot without encoders answers 1, ready.
    start_up_answered(
        port,
        "start_up:13:no reading from the drives",
        d,
        "before the drives",
        &[&controller, &bridge],
    );

    // The drives start, the insertion's encoder frozen from the first
    // reading: once they publish, a START_UP steps each joint and names it.
    let mut joint_states = Witness::<JointState>::open(&prefix, |s| s.joint_states());
    let mut feed = Proc::start(
        "tracker-feed",
        &[
            "sim",
            "--prefix",
            &prefix,
            "--config",
            &path(&config),
            "--fault",
            "encoder-freeze:insertion",
        ],
        d,
        "tracker-feed",
    );
    wait_for("the drives' first reading", Duration::from_secs(60), || {
        joint_states.wait(Duration::from_millis(50));
        !joint_states.drain().is_empty()
    });
    start_up_answered(
        port,
        "start_up:13:insertion: encoder-freeze: START_UP's self-test",
        d,
        "with the drives",
        &[&controller, &bridge, &feed],
    );

    // Each ends cleanly. The prefix's files go with `prefix`: the test's
    // own witness leaves some (`guidance run`'s tests hold the processes to
    // leaving none).
    feed.interrupt_ok();
    bridge.interrupt_ok();
    controller.interrupt_ok();
}
