//! Only an authenticated operator commands over a network (design §12):
//! the robot in one network namespace, its clients in another, joined by a
//! veth pair; OpenIGTLink over TLS 1.3 with client certificates from
//! `guidance certs`; the clients' plaintext OpenIGTLink carried by stunnel4
//! in client mode on their own host, as a Slicer or PLUS computer's.
//!
//! - pyigtl behind stunnel with an operator's certificate: ProstateBRP's
//!   2021 session, the tip onto the target;
//! - the reference C++ client behind stunnel with a viewer's: the viewers'
//!   streams (over TLS too), and its TARGETING on the control port refused
//!   (ACCESS_DENIED, naming the certificate) and counted;
//! - no certificate, another CA's, an expired one, and plaintext: each
//!   refused at the handshake and counted by why; none holds a slot or
//!   reaches the navigation.

use std::path::Path;
use std::time::{Duration, Instant};

use formats::calibration::Calibration;
use integration_tests::{
    OwnNetwork, Proc, bin_dir, path, pyigtl_python, python_script, unique_prefix,
};

/// The robot's ports in its own network (fixed: no other test's there).
const CONTROL_PORT: u16 = 18944;
const VIEWER_PORT: u16 = 18945;
/// The robot's address on the link.
const ROBOT: &str = "10.77.0.1";

/// `guidance certs` into `out`; its standard output.
fn certs(out: &Path, robot_host: &str, clients: &[&str]) -> String {
    let mut args = vec!["certs", "--out"];
    let out_s = path(out);
    args.push(&out_s);
    args.extend(["--robot-host", robot_host]);
    args.extend(clients);
    let done = integration_tests::run("guidance", &args);
    assert!(
        done.status.success(),
        "{}",
        integration_tests::stderr(&done)
    );
    String::from_utf8_lossy(&done.stdout).into_owned()
}

/// A client certificate of its own CA, valid until a year ago, for `cn`:
/// the CA's certificate and the client's (PEM), and the client's key.
fn expired_client(cn: &str) -> (String, String, String) {
    let ca_key = rcgen::KeyPair::generate().unwrap();
    let mut ca = rcgen::CertificateParams::new(Vec::<String>::new()).unwrap();
    ca.distinguished_name.push(
        rcgen::DnType::CommonName,
        "the tests' CA of expired certificates",
    );
    ca.is_ca = rcgen::IsCa::Ca(rcgen::BasicConstraints::Unconstrained);
    ca.key_usages = vec![rcgen::KeyUsagePurpose::KeyCertSign];
    let ca_pem = ca.self_signed(&ca_key).unwrap().pem();
    let issuer = rcgen::Issuer::new(ca, ca_key);
    let key = rcgen::KeyPair::generate().unwrap();
    let mut p = rcgen::CertificateParams::new(Vec::<String>::new()).unwrap();
    p.distinguished_name.push(rcgen::DnType::CommonName, cn);
    p.not_before = rcgen::date_time_ymd(2024, 1, 1);
    p.not_after = rcgen::date_time_ymd(2025, 1, 1);
    p.extended_key_usages = vec![rcgen::ExtendedKeyUsagePurpose::ClientAuth];
    let cert = p.signed_by(&key, &issuer).unwrap().pem();
    (ca_pem, cert, key.serialize_pem())
}

/// Waits until `proc`'s log says `text` (a start-up line), or fails with it.
fn wait_for_log(proc: &Proc, text: &str, what: &str) {
    let start = Instant::now();
    while !proc.log_text().contains(text) {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "{what} never said {text:?}:\n{}",
            proc.log_text()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// stunnel on `host`, in `certs` (its configuration's paths are relative).
fn stunnel(host: &OwnNetwork, certs: &Path, conf: &str, d: &Path, name: &str) -> Proc {
    let mut command = host.command(Path::new("/usr/bin/stunnel4"));
    command.arg(conf).current_dir(certs);
    let tunnel = Proc::spawn(command, d, name);
    wait_for_log(&tunnel, "Configuration successful", name);
    tunnel
}

#[test]
fn only_an_operators_certificate_commands_over_the_network_and_strangers_are_refused() {
    integration_tests::need_stunnel();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (robot_host, client_host) = OwnNetwork::pair(d);
    let certs_dir = d.join("certs");
    let said = certs(
        &certs_dir,
        ROBOT,
        &["--operator", "Dr. Tuncali", "--viewer", "Console 2"],
    );
    assert!(said.contains("operators = [\"CN=Dr. Tuncali\"]"), "{said}");
    for key in ["robot.key", "dr--tuncali.key", "console-2.key"] {
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(certs_dir.join(key))
            .unwrap()
            .permissions()
            .mode();
        assert_eq!(mode & 0o777, 0o600, "{key}");
    }
    // Another robot's CA, and an expired certificate of a CA the robot
    // trusts (beside its own: a client-CA file may hold several).
    certs(
        &d.join("other"),
        "other-robot",
        &["--operator", "Dr. Tuncali"],
    );
    let (old_ca, old_cert, old_key) = expired_client("Dr. Tuncali");
    std::fs::write(d.join("old.pem"), old_cert).unwrap();
    std::fs::write(d.join("old.key"), old_key).unwrap();
    let client_cas = d.join("client-cas.pem");
    let ca = std::fs::read_to_string(certs_dir.join("ca.pem")).unwrap();
    std::fs::write(&client_cas, format!("{ca}{old_ca}")).unwrap();
    // The viewer's stunnel: a second local port for the viewers' port.
    let viewer_conf = std::fs::read_to_string(certs_dir.join("console-2.stunnel.conf"))
        .unwrap()
        .replace("accept = 127.0.0.1:18944", "accept = 127.0.0.1:28944");
    let viewer_conf = format!(
        "{viewer_conf}[viewers]\nclient = yes\naccept = 127.0.0.1:28945\nconnect = {ROBOT}:{VIEWER_PORT}\ncert = console-2.pem\nkey = console-2.key\nCAfile = ca.pem\nverifyChain = yes\ncheckIP = {ROBOT}\nsslVersion = TLSv1.3\n"
    );
    std::fs::write(certs_dir.join("viewer.stunnel.conf"), viewer_conf).unwrap();

    let config = d.join("robot.toml");
    std::fs::write(&config, "[security]\noperators = [\"CN=Dr. Tuncali\"]\n").unwrap();
    let prefix = unique_prefix("igtl-tls");
    let mut command = robot_host.command(&bin_dir().join("guidance"));
    let (cert, key) = (certs_dir.join("robot.pem"), certs_dir.join("robot.key"));
    command
        .args(["run", "--igtl", &CONTROL_PORT.to_string(), "--igtl-control"])
        .args(["--igtl-viewer-port", &VIEWER_PORT.to_string()])
        .args(["--bind", ROBOT, "--brp-dialect", "2021"])
        .args([
            "--igtl-tls-cert",
            &path(&cert),
            "--igtl-tls-key",
            &path(&key),
        ])
        .args([
            "--igtl-tls-client-ca",
            &path(&client_cas),
            "--igtl-tls-viewers",
        ])
        .args(["--config", &path(&config), "--quiet", "--prefix", &prefix])
        .args(["--duration", "600"])
        .arg("--run-dir")
        .arg(d.join("run"))
        .arg("--report")
        .arg(d.join("report.json"));
    let mut run = Proc::spawn(command, d, "guidance");
    integration_tests::read_port_file(&d.join("run/igtl-viewer-port"), &run);
    integration_tests::read_port_file(&d.join("run/igtl-port"), &run);
    let calibration = Calibration::read_file(&d.join("run/calibration.json")).unwrap();

    // Strangers first: none may reach the navigation.
    let mut command = client_host.command(pyigtl_python());
    command
        .arg(python_script("tls_strangers.py"))
        .args([
            ROBOT,
            &CONTROL_PORT.to_string(),
            &path(&certs_dir.join("ca.pem")),
        ])
        .arg(format!(
            "other_ca={}:{}",
            path(&d.join("other/dr--tuncali.pem")),
            path(&d.join("other/dr--tuncali.key"))
        ))
        .arg(format!(
            "expired={}:{}",
            path(&d.join("old.pem")),
            path(&d.join("old.key"))
        ))
        .args(["no_certificate", "plaintext"]);
    let strangers = command.output().unwrap();
    assert!(
        strangers.status.success(),
        "{}",
        integration_tests::stderr(&strangers)
    );
    let outcomes: serde_json::Value = serde_json::from_slice(&strangers.stdout).unwrap();
    for case in ["other_ca", "expired", "no_certificate", "plaintext"] {
        let outcome = outcomes[case].as_str().unwrap();
        assert!(outcome.starts_with("refused"), "{case}: {outcome}");
    }

    // The viewer: streams on the viewers' port, its TARGETING refused on
    // the control port; the operator's session beside it.
    let _viewer_tunnel = stunnel(
        &client_host,
        &certs_dir,
        "viewer.stunnel.conf",
        d,
        "viewer-stunnel",
    );
    let _operator_tunnel = stunnel(
        &client_host,
        &certs_dir,
        "dr--tuncali.stunnel.conf",
        d,
        "operator-stunnel",
    );
    let cpp = crate::openigtlink::reference_v1_client();
    let viewer = |port: &str, seconds: &str, command: Option<&str>, name: &str| {
        let mut c = client_host.command(cpp);
        c.args([port, seconds]).args(command);
        Proc::spawn(c, d, name)
    };
    let mut watching = viewer("28945", "4", None, "viewer-streams");
    let mut commanding = viewer("28944", "3", Some("TARGETING"), "viewer-command");
    let plan_file = d.join("plan.json");
    std::fs::write(
        &plan_file,
        crate::navigation::plan(&calibration).to_string(),
    )
    .unwrap();
    let mut command = client_host.command(pyigtl_python());
    command.arg(python_script("navigation_client.py")).args([
        &CONTROL_PORT.to_string(),
        "0",
        &path(&plan_file),
        "2021",
        "workflow",
    ]);
    let mut operator = Proc::spawn(command, d, "operator");
    let status = operator.wait(Duration::from_secs(300));
    assert!(
        status.success(),
        "the operator's session failed:\n{}\n--- guidance:\n{}",
        operator.log_text(),
        run.log_text()
    );
    for (v, what) in [
        (&mut watching, "viewer-streams"),
        (&mut commanding, "viewer-command"),
    ] {
        let status = v.wait(Duration::from_secs(60));
        assert!(status.success(), "{what}: {}", v.log_text());
    }
    run.interrupt();
    let status = run.wait(Duration::from_secs(60));
    assert!(
        status.success(),
        "guidance run ended {status}:\n{}",
        run.log_text()
    );
    integration_tests::assert_no_leftovers(&prefix);

    let streams = crate::openigtlink::jsonl(&d.join("viewer-streams.out"));
    for device in ["RobotToScanner", "MarkerToScanner", "NeedleToScanner"] {
        assert!(
            streams
                .iter()
                .any(|m| m["device"] == device && m["unpacked"] == true),
            "the viewer had no {device} over TLS: {} messages",
            streams.len()
        );
    }
    let answers = crate::openigtlink::jsonl(&d.join("viewer-command.out"));
    assert!(
        answers
            .iter()
            .any(|m| m["type"] == "STATUS" && m["error_name"] == "ACCESS_DENIED"),
        "the viewer's TARGETING was not refused: {answers:?}"
    );

    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("report.json")).unwrap()).unwrap();
    assert_eq!(
        report["run"]["igtl_control_exposure"], "authenticated",
        "{}",
        report["run"]
    );
    let stats: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(d.join("run/igtl-bridge.stats.json")).unwrap(),
    )
    .unwrap();
    let extra = &stats["extra"];
    let control = &extra["clients"];
    let closed = &control["closed"];
    for reason in [
        "tls_unknown_ca",
        "tls_certificate_out_of_date",
        "tls_no_certificate",
        "tls_not_tls",
    ] {
        assert_eq!(closed[reason], 1, "{reason}: {control}");
    }
    assert_eq!(control["tls"], true, "{control}");
    // The operator's session, the viewer's command connection; over TLS on
    // the viewers' port, the viewer's streams.
    assert_eq!(control["authenticated"]["operator"], 1, "{control}");
    assert_eq!(control["authenticated"]["viewer"], 1, "{control}");
    assert_eq!(
        extra["viewer_clients"]["authenticated"]["viewer"], 1,
        "{}",
        extra["viewer_clients"]
    );
    let nav = &extra["navigation"];
    assert_eq!(nav["commands_refused_viewer"], 1, "{nav}");
    let sessions = nav["sessions"].as_array().unwrap();
    assert!(!sessions.is_empty(), "{nav}");
    for s in sessions {
        assert!(
            s["client"]
                .as_str()
                .unwrap()
                .starts_with("CN=Dr. Tuncali at "),
            "a session not the operator's: {s}"
        );
    }
}
