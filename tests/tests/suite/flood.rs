//! A flood of idle and hostile connections beside a real navigation:
//! `guidance run --igtl --igtl-control` serving ProstateBRP's navigation
//! while 120 connections across its two ports stay idle, send random
//! bytes, announce a 2⁴⁰-byte body, send a bad CRC, or send a START_UP a
//! byte a second. A 3D Slicer-like viewer and a navigation (the acceptance
//! client) come after them and are served; then the strangers are renewed
//! as fast as the bridge closes them, for 30 s, and the viewer's stream
//! never pauses.

use std::io::{ErrorKind, Read, Write};
use std::net::TcpStream;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use igtl::{Content, Message, Timestamp};
use integration_tests::{Proc, python_peer, unique_prefix};

/// What a stranger does once connected.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Stranger {
    /// Nothing.
    Idle,
    /// 512 random bytes.
    RandomBytes,
    /// A header that announces a 2⁴⁰-byte body.
    Oversized,
    /// A whole message whose CRC is wrong.
    BadCrc,
    /// A START_UP, one byte a second.
    ByteASecond,
}

const STRANGERS: [Stranger; 5] = [
    Stranger::Idle,
    Stranger::RandomBytes,
    Stranger::Oversized,
    Stranger::BadCrc,
    Stranger::ByteASecond,
];

/// Which port a stranger came to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Port {
    Control,
    Viewers,
}

/// One stranger's connection, as it lived it.
#[derive(Debug)]
struct Lived {
    kind: Stranger,
    port: Port,
    /// From its connection to the bridge closing it; none: still open
    /// when the test ended it.
    closed_after: Option<Duration>,
}

fn start_up() -> Vec<u8> {
    let m = Message::new(
        "CMD_0001",
        Timestamp::default(),
        Content::String {
            encoding: 3,
            text: "START_UP".into(),
        },
    );
    let mut out = Vec::new();
    igtl::encode(&m, &mut out).unwrap();
    out
}

/// The bytes `kind` sends at once (the byte-a-second one sends its own).
fn first_bytes(kind: Stranger, seed: u64) -> Vec<u8> {
    use rand::{RngExt, SeedableRng};
    let message = start_up();
    match kind {
        Stranger::Idle | Stranger::ByteASecond => Vec::new(),
        Stranger::RandomBytes => {
            let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
            (0..512).map(|_| rng.random::<u8>()).collect()
        }
        Stranger::Oversized => {
            let mut header = message[..igtl::HEADER_SIZE].to_vec();
            header[42..50].copy_from_slice(&(1u64 << 40).to_be_bytes());
            header
        }
        Stranger::BadCrc => {
            let mut bad = message;
            bad[50] ^= 0xff;
            bad
        }
    }
}

/// Connects to `port` as `kind` and lives until the bridge closes the
/// connection or `stop` is set.
fn live(kind: Stranger, (port, address): (Port, u16), seed: u64, stop: &AtomicBool) -> Lived {
    let connected = Instant::now();
    let lived = |closed: bool| Lived {
        kind,
        port,
        closed_after: closed.then(|| connected.elapsed()),
    };
    let Ok(mut stream) = TcpStream::connect(("127.0.0.1", address)) else {
        // Refused at once is closed at once.
        return lived(true);
    };
    stream
        .set_read_timeout(Some(Duration::from_millis(50)))
        .unwrap();
    if stream.write_all(&first_bytes(kind, seed)).is_err() {
        return lived(true);
    }
    let slow = start_up();
    let mut next_byte = 0;
    let mut buffer = [0u8; 4096];
    while !stop.load(Ordering::Relaxed) {
        if kind == Stranger::ByteASecond
            && next_byte < slow.len()
            && connected.elapsed() >= Duration::from_secs(next_byte as u64)
        {
            if stream.write_all(&slow[next_byte..=next_byte]).is_err() {
                return lived(true);
            }
            next_byte += 1;
        }
        // An idle stranger reads nothing: it takes what it is sent only so
        // far as the kernel's buffers do.
        if kind == Stranger::Idle {
            match stream.peek(&mut buffer[..1]) {
                Ok(0) => return lived(true),
                // Sent something it will not read: it looks again later.
                Ok(_) => std::thread::sleep(Duration::from_millis(50)),
                Err(e) if e.kind() == ErrorKind::WouldBlock || e.kind() == ErrorKind::TimedOut => {}
                Err(_) => return lived(true),
            }
            continue;
        }
        match stream.read(&mut buffer) {
            Ok(0) => return lived(true),
            Ok(_) => {}
            Err(e) if e.kind() == ErrorKind::WouldBlock || e.kind() == ErrorKind::TimedOut => {}
            Err(_) => return lived(true),
        }
    }
    lived(false)
}

/// `n` strangers, each kind on both ports in turn; `renew`: each connects
/// again once closed, until `stop`. Each thread's record of every
/// connection it made.
fn flood(
    (n, ports): (u64, [(Port, u16); 2]),
    renew: bool,
    stop: &Arc<AtomicBool>,
) -> Vec<std::thread::JoinHandle<Vec<Lived>>> {
    (0..n)
        .map(|k| {
            let kind = STRANGERS[k as usize % STRANGERS.len()];
            let port = ports[(k / STRANGERS.len() as u64) as usize % 2];
            let stop = stop.clone();
            std::thread::spawn(move || {
                let mut lived = Vec::new();
                loop {
                    lived.push(live(kind, port, k + 1000 * lived.len() as u64, &stop));
                    if !renew || stop.load(Ordering::Relaxed) {
                        return lived;
                    }
                }
            })
        })
        .collect()
}

/// The longest a stranger may hold its connection: the deadline of its
/// kind (`[igtl]`'s defaults) and a second for a busy machine. An idle
/// stranger on the viewers' port is a listener until it stops taking its
/// stream or a newcomer needs its slot: it has none.
fn deadline(kind: Stranger, port: Port) -> Option<Duration> {
    let slack = Duration::from_secs(1);
    match (kind, port) {
        (Stranger::Idle, Port::Viewers) => None,
        (Stranger::Idle | Stranger::ByteASecond, _) => Some(Duration::from_secs(2) + slack),
        _ => Some(slack),
    }
}

/// The gaps between the messages a viewer received (s), from its
/// connection on.
fn stream_gaps(received: &[f64], connected: f64) -> (f64, f64) {
    let first = received.first().map_or(f64::INFINITY, |r| r - connected);
    let longest = received.windows(2).map(|w| w[1] - w[0]).fold(0.0, f64::max);
    (first, longest)
}

fn received_times(file: &Path) -> Vec<f64> {
    let mut times: Vec<f64> = std::fs::read_to_string(file)
        .unwrap()
        .lines()
        .map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).unwrap();
            v["received"].as_f64().unwrap()
        })
        .collect();
    times.sort_by(f64::total_cmp);
    times
}

fn connected_at(log: &str) -> f64 {
    log.lines()
        .find_map(|l| l.strip_prefix("connected at "))
        .and_then(|t| t.trim().parse().ok())
        .unwrap_or_else(|| panic!("the viewer never connected:\n{log}"))
}

#[test]
fn a_flood_of_strangers_never_locks_the_navigation_or_its_viewer_out() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let config = d.join("robot.toml");
    std::fs::write(&config, integration_tests::ZFRAME_IN_FRONT).unwrap();
    let prefix = unique_prefix("flood");
    let (run_dir, config_s, report) = (
        d.join("run").display().to_string(),
        config.display().to_string(),
        d.join("report.json").display().to_string(),
    );
    let mut args = integration_tests::SERVE_THE_NAVIGATION.to_vec();
    args.extend([
        "--brp-dialect",
        "2013",
        // START_UP answered as the drives answer: its time is the
        // bridge's, not the self-test's steps.
        "--no-start-up-test",
        "--quiet",
        "--warmup-s",
        "1",
        "--duration",
        "600",
        "--prefix",
        &prefix,
        "--run-dir",
        &run_dir,
        "--config",
        &config_s,
        "--report",
        &report,
    ]);
    let mut run = Proc::start("guidance", &args, d, "guidance");
    let control = integration_tests::read_port_file(&d.join("run/igtl-port"), &run);
    let viewers = integration_tests::read_port_file(&d.join("run/igtl-viewer-port"), &run);
    let ports = [(Port::Control, control), (Port::Viewers, viewers)];

    // One stranger of each kind on each port, fewer than a port's slots:
    // each is closed by its own deadline, and counted under its reason.
    let stop = Arc::new(AtomicBool::new(false));
    let one_each = flood((2 * STRANGERS.len() as u64, ports), false, &stop);
    std::thread::sleep(Duration::from_secs(4));
    stop.store(true, Ordering::Relaxed);
    for l in one_each.into_iter().flat_map(|t| t.join().unwrap()) {
        match deadline(l.kind, l.port) {
            Some(bound) => {
                let after = l
                    .closed_after
                    .unwrap_or_else(|| panic!("{l:?} was never closed"));
                assert!(after <= bound, "{l:?}: held past its deadline");
                eprintln!(
                    "{:?} on the {:?} port: closed after {after:?}",
                    l.kind, l.port
                );
            }
            None => assert_eq!(l.closed_after, None, "a listener keeps its slot: {l:?}"),
        }
    }

    // 120 strangers, then (a second later) the viewer and the navigation.
    let stop = Arc::new(AtomicBool::new(false));
    let first = flood((120, ports), false, &stop);
    std::thread::sleep(Duration::from_secs(1));
    let (received, viewer_stop) = (d.join("viewer.jsonl"), d.join("viewer.stop"));
    let mut viewer = python_peer(
        "slicer_client.py",
        &[
            viewers.to_string(),
            received.display().to_string(),
            viewer_stop.display().to_string(),
            "300".into(),
        ],
        d,
        "viewer",
    );
    let mut navigation = python_peer(
        "brp_acceptance.py",
        &[control.to_string(), "1".into()],
        d,
        "navigation",
    );
    let status = navigation.wait(Duration::from_secs(120));
    let told = navigation.log_text();
    assert!(
        status.success(),
        "the navigation, among strangers:\n{told}\n--- guidance:\n{}",
        run.log_text()
    );
    let answered_s: f64 = told
        .lines()
        .find_map(|l| l.strip_prefix("answered CMD_0001 START_UP in "))
        .and_then(|t| t.trim_end_matches(" s").parse().ok())
        .unwrap_or_else(|| panic!("no START_UP answer timed:\n{told}"));
    assert!(answered_s <= 1.0, "START_UP answered in {answered_s} s");

    // The first strangers: every one closed within its deadline.
    stop.store(true, Ordering::Relaxed);
    let lived: Vec<Lived> = first.into_iter().flat_map(|t| t.join().unwrap()).collect();
    for l in &lived {
        if let Some(bound) = deadline(l.kind, l.port) {
            let after = l
                .closed_after
                .unwrap_or_else(|| panic!("{l:?} was never closed"));
            assert!(after <= bound, "{l:?}: held past its deadline");
        }
    }

    // Renewed as fast as they are closed, for 30 s.
    let stop = Arc::new(AtomicBool::new(false));
    let renewed = flood((120, ports), true, &stop);
    std::thread::sleep(Duration::from_secs(30));
    stop.store(true, Ordering::Relaxed);
    let renewals: usize = renewed.into_iter().map(|t| t.join().unwrap().len()).sum();
    std::fs::write(&viewer_stop, "").unwrap();
    viewer.wait_ok(Duration::from_secs(30));
    run.interrupt_ok();
    integration_tests::assert_no_leftovers(&prefix);

    let (first_s, longest_s) =
        stream_gaps(&received_times(&received), connected_at(&viewer.log_text()));
    eprintln!(
        "START_UP answered in {answered_s:.3} s; the viewer's first message {first_s:.3} s after it connected, its longest pause {longest_s:.3} s; {renewals} strangers in 30 s"
    );
    assert!(
        first_s <= 1.0,
        "the viewer waited {first_s} s for its stream"
    );
    assert!(longest_s <= 1.0, "the viewer's stream paused {longest_s} s");

    // Every stranger counted under the reason that closed it: its own
    // deadline, or a newcomer it gave way to.
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("report.json")).unwrap()).unwrap();
    let clients = &report["igtl_clients"];
    eprintln!("clients: {clients}");
    let count = |port: &str, reason: &str| clients[port]["closed"][reason].as_u64().unwrap_or(0);
    for port in ["server", "viewers"] {
        // On the control port a byte-a-second stranger has two deadlines of
        // 2 s: no command since it connected (`idle`) and no whole message
        // since its first byte (`slow_message`). The first is due first, so
        // a check on time closes it `idle`; a check that wakes late finds
        // both due and says `slow_message` (CI: 9 idle, 0 slow). Either is
        // its deadline, which each stranger's close is held to above; on the
        // viewers' port only the message's deadline applies.
        let reasons: &[&str] = if port == "server" {
            &["body_too_large", "crc", "gave_way"]
        } else {
            &["slow_message", "body_too_large", "crc", "gave_way"]
        };
        for reason in reasons {
            assert!(count(port, reason) > 0, "{port}: no {reason}: {clients}");
        }
        let closed: u64 = clients[port]["closed"]
            .as_object()
            .unwrap()
            .values()
            .map(|v| v.as_u64().unwrap())
            .sum();
        let accepted = clients[port]["accepted"].as_u64().unwrap();
        let refused = count(port, "too_many_clients");
        assert_eq!(
            closed,
            accepted + refused,
            "{port}: every connection closed and counted: {clients}"
        );
    }
    assert!(count("server", "idle") > 0, "{clients}");
    assert_eq!(count("server", "too_many_clients"), 0, "{clients}");
    assert_eq!(count("viewers", "too_many_clients"), 0, "{clients}");
    // The navigation and the viewer were never displaced.
    let navigation = &report["navigation"];
    assert_eq!(
        navigation["sessions"].as_array().map(Vec::len),
        Some(1),
        "{navigation}"
    );
    // Memory flat: the queues and decoders are bounded.
    let memory = &report["run"]["memory"]["igtl-bridge"];
    let growth_kib = memory["growth_kib"].as_u64().unwrap();
    eprintln!("igtl-bridge memory: {memory}");
    assert!(
        growth_kib <= 8 * 1024,
        "the bridge grew {growth_kib} KiB: {memory}"
    );
}
