//! A robot's control stays off the network unless asked for by name
//! (docs/decisions/0145-fail-closed-on-a-network.md): OpenIGTLink control on
//! an address another host reaches (the veth pair's, in a network
//! namespace of its own) is refused at start, naming the flag, and runs
//! with `--insecure-network`, which the report records; ROS 2 control with
//! DDS on the network is refused, naming why. The bridges refuse the same
//! when started on their own.

use std::time::Duration;

use integration_tests::{OwnNetwork, Proc, bin_dir, stderr, unique_prefix};

/// `guidance run` serving a navigation on the bridge host's veth address.
fn served_on_the_veth(
    network: &OwnNetwork,
    d: &std::path::Path,
    extra: &[&str],
) -> std::process::Command {
    let prefix = unique_prefix("exposure");
    let mut command = network.command(&bin_dir().join("guidance"));
    command.args(integration_tests::SERVE_THE_NAVIGATION);
    command.args(["--bind", "10.77.0.1", "--quiet", "--prefix", &prefix]);
    command.arg("--run-dir").arg(d.join("run"));
    command.arg("--report").arg(d.join("report.json"));
    command.args(extra);
    command
}

#[test]
fn control_on_the_network_is_refused_at_start_unless_an_insecure_network_is_asked_for() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (bridge_host, _other_host) = OwnNetwork::pair(d);
    let refused = served_on_the_veth(&bridge_host, d, &["--duration", "3"])
        .output()
        .unwrap();
    let err = stderr(&refused);
    assert!(
        !refused.status.success()
            && err.contains("--bind 10.77.0.1 with --igtl-control")
            && err.contains("--insecure-network"),
        "{err}"
    );
    assert!(!d.join("run/igtl-port").exists(), "it listened: {err}");

    let command = served_on_the_veth(&bridge_host, d, &["--insecure-network", "--duration", "4"]);
    let mut run = Proc::spawn(command, d, "guidance");
    run.wait_ok(Duration::from_secs(120));
    let bridge_log = std::fs::read_to_string(d.join("run/igtl-bridge.log")).unwrap();
    assert!(
        bridge_log.contains("WARNING: --insecure-network"),
        "{bridge_log}"
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("report.json")).unwrap()).unwrap();
    assert_eq!(
        report["run"]["igtl_control_exposure"], "insecure_network",
        "{}",
        report["run"]
    );
}

#[test]
fn ros2_control_on_the_network_is_refused_at_start_naming_why() {
    let run = integration_tests::bin("guidance")
        .args([
            "run",
            "--ros2",
            "--ros2-control",
            "--ros2-network",
            "--duration",
            "1",
        ])
        .output()
        .unwrap();
    let err = stderr(&run);
    assert!(
        !run.status.success()
            && err.contains("--ros2-network with --ros2-control")
            && err.contains("DDS Security"),
        "{err}"
    );
}

#[test]
fn the_bridges_on_their_own_refuse_control_on_the_network() {
    let igtl = integration_tests::bin("igtl-bridge")
        .args([
            "--calibration",
            "/nonexistent.json",
            "--control",
            "--bind",
            "0.0.0.0",
        ])
        .output()
        .unwrap();
    let err = stderr(&igtl);
    assert!(
        !igtl.status.success() && err.contains("--bind 0.0.0.0 with --control"),
        "{err}"
    );
    let ros = integration_tests::bin("ros-bridge")
        .args([
            "--calibration",
            "/nonexistent.json",
            "--network",
            "--control",
        ])
        .output()
        .unwrap();
    let err = stderr(&ros);
    assert!(
        !ros.status.success() && err.contains("--network with --control"),
        "{err}"
    );
}
