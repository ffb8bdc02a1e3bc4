//! A flood of idle and hostile connections beside a real navigation:
//! `guidance run --igtl --igtl-control` serving ProstateBRP's navigation
//! while 120 connections across its two ports stay idle, send random
//! bytes, announce a 2⁴⁰-byte body, send a bad CRC, or send a START_UP a
//! byte a second. A 3D Slicer-like viewer and a navigation (the acceptance
//! client) come after them and are served; then the strangers are renewed
//! as fast as the bridge closes them, until each has been closed ten times
//! and the viewer sent 1500 messages (about 25 s), and the viewer's stream
//! never pauses.

use std::io::{ErrorKind, Read, Write};
use std::net::TcpStream;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use igtl::{Content, Message, Timestamp};
use integration_tests::{Proc, python_peer, unique_prefix, wait_for};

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
/// connection or `stop` is set; counts the try in `tried` once it has
/// connected or been refused.
fn live(
    kind: Stranger,
    (port, address): (Port, u16),
    seed: u64,
    stop: &AtomicBool,
    tried: &AtomicUsize,
) -> Lived {
    let connected = Instant::now();
    let lived = |closed: bool| Lived {
        kind,
        port,
        closed_after: closed.then(|| connected.elapsed()),
    };
    let stream = TcpStream::connect(("127.0.0.1", address));
    tried.fetch_add(1, Ordering::Relaxed);
    let Ok(mut stream) = stream else {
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
/// again once closed, until stopped. The test waits on what they have
/// lived (connected, closed), not on a time that load can stretch.
struct Flood {
    threads: Vec<std::thread::JoinHandle<Vec<Lived>>>,
    stop: Arc<AtomicBool>,
    /// Per stranger, its connections tried (refused ones too).
    tried: Arc<Vec<AtomicUsize>>,
    /// Per stranger, its connections the bridge closed.
    closed: Arc<Vec<AtomicUsize>>,
    kinds: Vec<(Stranger, Port)>,
}

impl Flood {
    fn start((n, ports): (u64, [(Port, u16); 2]), renew: bool) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let counters = || Arc::new((0..n).map(|_| AtomicUsize::new(0)).collect::<Vec<_>>());
        let (tried, closed) = (counters(), counters());
        let mut kinds = Vec::new();
        let threads = (0..n)
            .map(|k| {
                let kind = STRANGERS[k as usize % STRANGERS.len()];
                let port = ports[(k / STRANGERS.len() as u64) as usize % 2];
                kinds.push((kind, port.0));
                let (stop, tried, closed) = (stop.clone(), tried.clone(), closed.clone());
                std::thread::spawn(move || {
                    let mut lived = Vec::new();
                    loop {
                        let seed = k + 1000 * lived.len() as u64;
                        let l = live(kind, port, seed, &stop, &tried[k as usize]);
                        if l.closed_after.is_some() {
                            closed[k as usize].fetch_add(1, Ordering::Relaxed);
                        }
                        lived.push(l);
                        if !renew || stop.load(Ordering::Relaxed) {
                            return lived;
                        }
                    }
                })
            })
            .collect();
        Self {
            threads,
            stop,
            tried,
            closed,
            kinds,
        }
    }

    /// Every stranger has tried to connect.
    fn all_tried(&self) -> bool {
        self.tried.iter().all(|t| t.load(Ordering::Relaxed) > 0)
    }

    /// Every stranger that has a deadline has been closed `times` times.
    fn each_closed(&self, times: usize) -> bool {
        self.kinds
            .iter()
            .zip(self.closed.iter())
            .all(|(&(kind, port), c)| {
                deadline(kind, port).is_none() || c.load(Ordering::Relaxed) >= times
            })
    }

    /// Stops them: each thread's record of every connection it made.
    fn stop(self) -> Vec<Lived> {
        self.stop.store(true, Ordering::Relaxed);
        self.threads
            .into_iter()
            .flat_map(|t| t.join().unwrap())
            .collect()
    }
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
    // each is closed by its own deadline, and counted under its reason. The
    // listener outlives the others' deadlines.
    let one_each = Flood::start((2 * STRANGERS.len() as u64, ports), false);
    wait_for(
        "one stranger of each kind closed",
        Duration::from_secs(30),
        || one_each.each_closed(1),
    );
    for l in one_each.stop() {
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

    // 120 strangers, then (once each has connected) the viewer and the
    // navigation.
    let first = Flood::start((120, ports), false);
    wait_for("120 strangers connected", Duration::from_secs(30), || {
        first.all_tried()
    });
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
    for l in &first.stop() {
        if let Some(bound) = deadline(l.kind, l.port) {
            let after = l
                .closed_after
                .unwrap_or_else(|| panic!("{l:?} was never closed"));
            assert!(after <= bound, "{l:?}: held past its deadline");
        }
    }

    // Renewed as fast as they are closed, until every stranger that has a
    // deadline has been closed ten times and the viewer has been sent 1500
    // messages meanwhile (about 25 s here): the stream and the memory are
    // judged over a flood of messages, not of seconds.
    let sent_to_viewer = || {
        let log = viewer.log_text();
        log.lines()
            .rev()
            .filter_map(|l| l.strip_prefix("received ")?.strip_suffix(" messages"))
            .find_map(|n| n.parse::<usize>().ok())
            .unwrap_or(0)
    };
    let before = sent_to_viewer();
    let renewed = Flood::start((120, ports), true);
    let renewing = Instant::now();
    wait_for(
        "every stranger closed ten times, and 1500 messages to the viewer",
        Duration::from_secs(180),
        || renewed.each_closed(10) && sent_to_viewer() >= before + 1500,
    );
    let renewed_s = renewing.elapsed().as_secs_f64();
    let renewals = renewed.stop().len();
    std::fs::write(&viewer_stop, "").unwrap();
    viewer.wait_ok(Duration::from_secs(30));
    run.interrupt_ok();
    integration_tests::assert_no_leftovers(&prefix);

    let (first_s, longest_s) =
        stream_gaps(&received_times(&received), connected_at(&viewer.log_text()));
    eprintln!(
        "START_UP answered in {answered_s:.3} s; the viewer's first message {first_s:.3} s after it connected, its longest pause {longest_s:.3} s; {renewals} strangers in {renewed_s:.1} s"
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
