//! The transport seam over each real transport and wait mode: every sample
//! arrives in order and the waker reports the end; a subscriber that falls
//! behind loses samples, and the loss is counted, never silent; and the
//! shipped registration and controller loops, run over each, account for
//! every sample in order. Nothing here asserts a timing.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use bench::roles::{self, IoxStage, Link, SocketLink};
use bench::stage;
use bench::transports::{ChannelInputs, Endpoints, Stream, Transport, channel};
use iceoryx2::prelude::ipc;
use shared_types::process_stats::ProcessStats;
use shared_types::stats::{SampleCounts, SequenceCheck, SequenceTracker};
use shared_types::wire::{JointSetpoint, MarkerSample, PoseEstimate};
use transport::link::{Sink, Source, Wait, Waiter, Waker};
use transport::placement::{self, Placement};
use transport::services::{Events, SUBSCRIBER_BUFFER, Services, WaitMode, stop_requested};

const WAITS: [WaitMode; 3] = [WaitMode::Block, WaitMode::Spin, WaitMode::Adaptive];

fn endpoints(test: &str) -> Endpoints {
    use std::sync::atomic::AtomicU16;
    static N: AtomicU16 = AtomicU16::new(0);
    let dir = tempfile::tempdir().expect("temp dir").keep();
    let n = N.fetch_add(1, Ordering::Relaxed);
    Endpoints {
        services: Services::new(&format!("nb-transport-{test}-{}-{n}", std::process::id())),
        socket_dir: dir,
        tcp_port_base: free_port_base(),
    }
}

/// Five free consecutive TCP ports on loopback, probed.
fn free_port_base() -> u16 {
    for attempt in 0..500u32 {
        let base = 20_000 + ((std::process::id() * 13 + attempt * 101) % 40_000) as u16;
        if (0..5).all(|i| std::net::TcpListener::bind(("127.0.0.1", base + i)).is_ok()) {
            return base;
        }
    }
    panic!("no five free consecutive ports");
}

fn sample(seq: u64) -> MarkerSample {
    let setup = bench::Setup::new(4).expect("set-up");
    let mut s = setup.samples[0];
    s.seq = seq;
    s
}

/// Receives until the publisher has gone; returns what a consumer counts.
fn drain_all(
    source: &mut impl Source<MarkerSample>,
    wake: &mut impl Waker,
    received: &AtomicU64,
) -> (Vec<u64>, SampleCounts) {
    let mut seqs = Vec::new();
    let mut counts = SampleCounts::default();
    let mut tracker = SequenceTracker::default();
    loop {
        let outcome = wake.wait(Duration::from_millis(50)).expect("wait");
        let mut got = false;
        while let Some(s) = source.try_receive().expect("receive") {
            got = true;
            wake.observed(0, s.acquired_ns);
            seqs.push(s.seq);
            received.store(seqs.len() as u64, Ordering::Release);
            match tracker.check(s.seq) {
                SequenceCheck::InOrder { lost } => {
                    counts.lost += lost;
                    counts.processed += 1;
                }
                SequenceCheck::NotNewer => counts.reject("not_newer"),
            }
        }
        if outcome == Wait::Gone && !got {
            return (seqs, counts);
        }
    }
}

/// The publishing and the subscribing end of `transport`, the latter
/// waiting as `mode` says.
fn links(transport: Transport, e: &Endpoints, mode: WaitMode) -> (AnyLink, AnyLink) {
    let iox = |name: &str, mode| -> AnyLink {
        let b = transport.blocking_wait();
        match transport {
            Transport::Iceoryx2 => {
                AnyLink::Sem(IoxStage::<Events>::new(e, name, mode, b).expect("link"))
            }
            _ => AnyLink::Ipc(IoxStage::<ipc::Service>::new(e, name, mode, b).expect("link")),
        }
    };
    match transport {
        Transport::Uds => (
            AnyLink::Uds(SocketLink::uds(e, mode)),
            AnyLink::Uds(SocketLink::uds(e, mode)),
        ),
        Transport::Tcp => (
            AnyLink::Tcp(SocketLink::tcp(e, mode)),
            AnyLink::Tcp(SocketLink::tcp(e, mode)),
        ),
        Transport::Crossbeam => unreachable!("crossbeam has no links between processes"),
        _ => (iox("pub", WaitMode::Block), iox("sub", mode)),
    }
}

/// Any of the links, so one test body serves every transport.
enum AnyLink {
    Ipc(IoxStage<ipc::Service>),
    Sem(IoxStage<Events>),
    Uds(SocketLink<bench::transports::Uds>),
    Tcp(SocketLink<bench::transports::Tcp>),
}

macro_rules! with_link {
    ($link:expr, $l:ident => $body:expr) => {
        match $link {
            AnyLink::Ipc($l) => $body,
            AnyLink::Sem($l) => $body,
            AnyLink::Uds($l) => $body,
            AnyLink::Tcp($l) => $body,
        }
    };
}

/// Publishes `n` samples on a thread of its own over `transport` and keeps
/// the publisher `linger` longer, while this thread subscribes, or first
/// sleeps `subscriber_delay` to fall behind. With a `window`, the publisher
/// never runs more than that many samples ahead of what the subscriber has
/// received, so nothing can overflow however slow the machine.
fn run(
    transport: Transport,
    mode: WaitMode,
    (n, window, linger): (u64, Option<u64>, Duration),
    subscriber_delay: Duration,
) -> (Vec<u64>, SampleCounts) {
    let e = endpoints("seam");
    // Removes what iceoryx2 left of the prefix once the threads below are gone.
    let _cleanup = transport::services::RemoveOnDrop(e.services.clone());
    let template = sample(0);
    let received = Arc::new(AtomicU64::new(0));
    let progress = received.clone();
    let publish = move |sink: &mut dyn FnMut(MarkerSample)| {
        for i in 0..n {
            while window.is_some_and(|w| i >= progress.load(Ordering::Acquire) + w) {
                std::thread::sleep(Duration::from_micros(50));
            }
            let mut s = template;
            s.seq = i;
            s.acquired_ns = shared_types::clock::monotonic_ns();
            sink(s);
        }
        // iceoryx2 drops a departed publisher's samples, so the publisher
        // stays until a subscriber that was behind has drained.
        std::thread::sleep(linger);
    };
    fn publish_on<T: Sink<MarkerSample>>(
        mut sink: T,
        publish: impl Fn(&mut dyn FnMut(MarkerSample)),
    ) {
        stage::await_subscribers(&mut sink, 1, "test").expect("subscriber");
        publish(&mut |s| {
            sink.send(s).expect("send");
        });
    }
    if transport == Transport::Crossbeam {
        let (tx, mut rx) = channel::<MarkerSample>(1);
        let mut rx = rx.remove(0);
        let mut inputs = ChannelInputs::default();
        inputs.watch(&rx);
        let mut wake = Waiter::new(inputs, mode, stop_requested);
        let publisher = std::thread::spawn(move || publish_on(tx, publish));
        std::thread::sleep(subscriber_delay);
        let got = drain_all(&mut rx, &mut wake, &received);
        publisher.join().expect("publisher");
        return got;
    }
    let e2 = e.clone();
    let publisher = std::thread::spawn(move || {
        let (tx_link, _) = links(transport, &e2, WaitMode::Block);
        with_link!(tx_link, l => publish_on(l.sink::<MarkerSample>(Stream::Markers).expect("sink"), publish))
    });
    let (_, rx_link) = links(transport, &e, mode);
    let got = with_link!(rx_link, l => {
        let mut l = l;
        let mut source = l.source::<MarkerSample>(Stream::Markers).expect("source");
        let mut wake = l.into_waker();
        std::thread::sleep(subscriber_delay);
        drain_all(&mut source, &mut wake, &received)
    });
    publisher.join().expect("publisher");
    got
}

#[test]
fn every_transport_and_wait_delivers_every_sample_in_order() {
    for transport in Transport::ALL {
        for mode in WAITS {
            let n = 3000;
            // Half the subscriber buffer in flight at most.
            let window = Some(SUBSCRIBER_BUFFER as u64 / 2);
            let (seqs, counts) = run(
                transport,
                mode,
                (n, window, stage::FEED_LINGER),
                Duration::ZERO,
            );
            let first_wrong = seqs.iter().zip(0..).position(|(s, i)| *s != i);
            assert_eq!(
                (seqs.len() as u64, first_wrong),
                (n, None),
                "{transport:?} {mode:?}: first out of place at {first_wrong:?}"
            );
            assert_eq!(
                (counts.processed, counts.lost),
                (n, 0),
                "{transport:?} {mode:?}"
            );
        }
    }
}

#[test]
fn a_subscriber_that_falls_behind_loses_samples_and_counts_them() {
    for transport in Transport::ALL {
        // Far more than the subscriber buffer plus any socket buffer, sent
        // while the subscriber sleeps.
        let n = 40_000;
        let (seqs, counts) = run(
            transport,
            WaitMode::Block,
            (n, None, Duration::from_millis(1500)),
            Duration::from_millis(500),
        );
        let received = seqs.len() as u64;
        assert!(received < n, "{transport:?}: nothing was lost");
        assert!(received >= 1, "{transport:?}: nothing arrived");
        assert!(
            seqs.windows(2).all(|w| w[0] < w[1]),
            "{transport:?}: out of order"
        );
        let (first, last) = (seqs[0], *seqs.last().expect("non-empty"));
        // Every hole between the first and the last sample received is
        // counted as lost; what went before the first and after the last is
        // what the benchmark counts against the published total.
        assert_eq!(
            counts.processed + counts.lost,
            last - first + 1,
            "{transport:?}: {counts:?}"
        );
        assert!(
            counts.lost > 0 || first > 0 || last < n - 1,
            "{transport:?}: no loss visible"
        );
        assert_eq!(
            n - (counts.processed),
            counts.lost + first + (n - 1 - last),
            "{transport:?}"
        );
        if matches!(
            transport,
            Transport::Iceoryx2
                | Transport::Iceoryx2Socket
                | Transport::Iceoryx2Listener
                | Transport::Crossbeam
        ) {
            assert!(
                received <= SUBSCRIBER_BUFFER as u64 + 1,
                "{transport:?}: {received} received"
            );
        }
    }
}

/// The stats of the shipped registration and controller loops over
/// `transport`, threads of this process, fed `n` samples by this thread
/// (never more than a window ahead of registration's poses, seen by a second
/// subscriber, so nothing overflows however slow the machine), and every
/// setpoint the controller sent.
#[allow(
    clippy::too_many_lines,
    reason = "a test harness: the same two loops wired over crossbeam and over the process transports, side by side so the two wirings can be compared"
)]
fn shipped_loops(
    transport: Transport,
    mode: WaitMode,
    placement: Placement,
    n: u64,
) -> (ProcessStats, ProcessStats, Vec<JointSetpoint>) {
    let setup = bench::Setup::new(4).expect("set-up");
    let e = endpoints("loops");
    let _cleanup = transport::services::RemoveOnDrop(e.services.clone());
    let cores = std::thread::available_parallelism().map_or(1, usize::from);
    let place = move |role: &str| {
        placement::apply(placement.of(role, cores, mode)).expect("placement");
    };
    // The feed keeps within a quarter buffer of the slowest consumer: the
    // poses' watch, and the controller as its setpoints say (a controller
    // starved on a busy machine would otherwise lose what a full buffer
    // drops, and the test would measure the load, not the loop).
    let window = SUBSCRIBER_BUFFER as u64 / 4;
    let behind = |poses_seen: u64, setpoints: &[JointSetpoint]| {
        poses_seen.min(setpoints.last().map_or(0, |s| s.source_seq))
    };
    let samples: Vec<MarkerSample> = (0..n)
        .map(|i| {
            let mut s = setup.samples[(i as usize) % setup.samples.len()];
            s.seq = i;
            s.source_t_ns = 1_000_000 * (i + 1);
            s
        })
        .collect();
    let feed = |sink: &mut dyn Sink<MarkerSample>, seen: &mut dyn FnMut() -> u64| {
        for (i, s) in samples.iter().enumerate() {
            while (i as u64) > seen() + window {
                std::thread::sleep(Duration::from_micros(100));
            }
            let mut s = *s;
            s.acquired_ns = shared_types::clock::monotonic_ns();
            sink.send(s).expect("send");
            std::thread::sleep(Duration::from_micros(200));
        }
        std::thread::sleep(stage::FEED_LINGER);
    };
    if transport == Transport::Crossbeam {
        let (mut m_tx, mut m_rx) = channel::<MarkerSample>(1);
        let (p_tx, mut p_rx) = channel::<PoseEstimate>(2);
        let (s_tx, mut s_rx) = channel::<JointSetpoint>(1);
        let (reg_rx, ctl_rx, mut watch_rx) = (m_rx.remove(0), p_rx.remove(0), p_rx.remove(0));
        let mut sp_rx = s_rx.remove(0);
        return std::thread::scope(|sc| {
            let setup = &setup;
            let reg = sc.spawn(move || {
                place("registration");
                let (mut rx, mut tx) = (reg_rx, p_tx);
                let mut inputs = ChannelInputs::default();
                inputs.watch(&rx);
                let mut wake = Waiter::new(inputs, mode, stop_requested);
                roles::registration(&mut rx, &mut tx, &mut wake, setup).expect("registration")
            });
            let ctl = sc.spawn(move || {
                place("controller");
                let (mut rx, mut tx) = (ctl_rx, s_tx);
                let mut inputs = ChannelInputs::default();
                inputs.watch(&rx);
                let mut wake = Waiter::new(inputs, mode, stop_requested);
                roles::controller(&mut rx, &mut tx, &mut wake, setup).expect("controller")
            });
            let mut last = 0u64;
            let mut setpoints = Vec::new();
            feed(&mut m_tx, &mut || {
                while let Ok(Some(p)) = watch_rx.try_receive() {
                    last = p.source_seq;
                }
                while let Ok(Some(s)) = sp_rx.try_receive() {
                    setpoints.push(s);
                }
                behind(last, &setpoints)
            });
            drop(m_tx);
            let (r, c) = (reg.join().expect("reg"), ctl.join().expect("ctl"));
            while let Ok(Some(s)) = sp_rx.try_receive() {
                setpoints.push(s);
            }
            (r, c, setpoints)
        });
    }
    let e2 = e.clone();
    let reg = std::thread::spawn(move || {
        place("registration");
        let setup = bench::Setup::new(4).expect("set-up");
        let (_, link) = links(transport, &e2, mode);
        with_link!(link, l => {
            let mut l = l;
            let mut poses = l.sink::<PoseEstimate>(Stream::Poses).expect("sink");
            stage::await_subscribers::<PoseEstimate>(&mut poses, 2, "poses").expect("subscribers");
            let mut markers = l.source::<MarkerSample>(Stream::Markers).expect("source");
            let mut wake = l.into_waker();
            roles::registration(&mut markers, &mut poses, &mut wake, &setup).expect("registration")
        })
    });
    let e3 = e.clone();
    let ctl = std::thread::spawn(move || {
        place("controller");
        let setup = bench::Setup::new(4).expect("set-up");
        let (_, link) = links(transport, &e3, mode);
        with_link!(link, l => {
            let mut l = l;
            let mut setpoints = l.sink::<JointSetpoint>(Stream::Setpoints).expect("sink");
            stage::await_subscribers::<JointSetpoint>(&mut setpoints, 1, "setpoints").expect("subscribers");
            let mut poses = l.source::<PoseEstimate>(Stream::Poses).expect("source");
            let mut wake = l.into_waker();
            roles::controller(&mut poses, &mut setpoints, &mut wake, &setup).expect("controller")
        })
    });
    // This thread: the feed, a second subscriber of the poses (the window)
    // and the setpoints' collector.
    let (tx_link, watch_link) = links(transport, &e, WaitMode::Block);
    let (_, sp_link) = links(transport, &e, WaitMode::Block);
    let mut setpoints = Vec::new();
    with_link!(sp_link, sl => {
        let mut sl = sl;
        let mut sp = sl.source::<JointSetpoint>(Stream::Setpoints).expect("setpoints");
        with_link!(watch_link, wl => {
            let mut wl = wl;
            let mut watch = wl.source::<PoseEstimate>(Stream::Poses).expect("poses");
            with_link!(tx_link, tl => {
                let mut markers = tl.sink::<MarkerSample>(Stream::Markers).expect("markers");
                stage::await_subscribers::<MarkerSample>(&mut markers, 1, "markers").expect("subscribers");
                let mut last = 0u64;
                feed(&mut markers, &mut || {
                    while let Ok(Some(p)) = Source::<PoseEstimate>::try_receive(&mut watch) {
                        last = p.source_seq;
                    }
                    while let Ok(Some(s)) = Source::<JointSetpoint>::try_receive(&mut sp) {
                        setpoints.push(s);
                    }
                    behind(last, &setpoints)
                });
            });
            let r = reg.join().expect("reg");
            let c = ctl.join().expect("ctl");
            while let Ok(Some(s)) = Source::<JointSetpoint>::try_receive(&mut sp) {
                setpoints.push(s);
            }
            (r, c, setpoints)
        })
    })
}

#[test]
fn the_shipped_loops_account_for_every_sample_in_order_over_every_transport_wait_and_placement() {
    let mut combos: Vec<(Transport, WaitMode, Placement)> = Transport::ALL
        .iter()
        .flat_map(|t| WAITS.iter().map(move |w| (*t, *w, Placement::None)))
        .collect();
    for p in [Placement::OneCore, Placement::Spread] {
        for w in [WaitMode::Block, WaitMode::Adaptive] {
            combos.push((Transport::Iceoryx2, w, p));
        }
    }
    let n = 300;
    for (transport, mode, placement) in combos {
        let what = format!("{transport:?} {mode:?} {placement:?}");
        let (reg, ctl, setpoints) = shipped_loops(transport, mode, placement, n);
        let r = reg.consumed.expect("registration counts");
        assert_eq!((r.total(), r.lost), (n, 0), "{what}: registration {r:?}");
        assert_eq!(r.rejected.get("not_newer"), None, "{what}: {r:?}");
        let c = ctl.consumed.expect("controller counts");
        assert_eq!(
            (c.total(), c.lost),
            (reg.published, 0),
            "{what}: controller {c:?}"
        );
        assert_eq!(c.rejected.get("not_newer"), None, "{what}: {c:?}");
        assert!(c.processed > 0, "{what}: the controller acted on nothing");
        // Every setpoint arrived, numbered in order, each from a newer sample.
        assert_eq!(setpoints.len() as u64, ctl.published, "{what}");
        assert!(setpoints.iter().zip(0..).all(|(s, i)| s.seq == i), "{what}");
        // Each from a newer sample; a hold (the feed has stopped and the
        // controller's stale timeout passed) comes from none.
        let moving: Vec<u64> = setpoints
            .iter()
            .filter(|s| s.status() != Some(shared_types::wire::SetpointStatus::Holding))
            .map(|s| s.source_seq)
            .collect();
        assert!(
            moving.windows(2).all(|w| w[0] < w[1]),
            "{what}: setpoints out of order"
        );
    }
}
