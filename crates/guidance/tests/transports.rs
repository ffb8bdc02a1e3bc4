//! The benchmark's transport abstraction, over each real transport: every
//! sample arrives in order and the source reports the end; a subscriber that
//! falls behind loses samples, and the loss is counted, never silent.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use guidance::bench::roles::{IoxLink, Link, SocketLink};
use guidance::bench::stage;
use guidance::bench::transport::{Endpoints, Sink, Source, Stream, Transport, Wait, channel};
use shared_types::stats::{SampleCounts, SequenceCheck, SequenceTracker};
use shared_types::transport::{SUBSCRIBER_BUFFER, Services, WaitMode};
use shared_types::wire::MarkerSample;

fn endpoints(test: &str) -> Endpoints {
    let dir = tempfile::tempdir().expect("temp dir").keep();
    let base = 30_000
        + (std::process::id() % 20_000) as u16
        + match test {
            "order" => 0,
            _ => 7,
        };
    Endpoints {
        services: Services::new(&format!("nb-transport-{test}-{}", std::process::id())),
        socket_dir: dir,
        tcp_port_base: base,
    }
}

fn sample(seq: u64) -> MarkerSample {
    let setup = guidance::bench::Setup::new(4).expect("set-up");
    let mut s = setup.samples[0];
    s.seq = seq;
    s
}

/// Receives until the source closes; returns what a consumer counts.
fn drain_all(
    source: &mut impl Source<MarkerSample>,
    mode: WaitMode,
    received: &AtomicU64,
) -> (Vec<u64>, SampleCounts) {
    let mut seqs = Vec::new();
    let mut counts = SampleCounts::default();
    let mut tracker = SequenceTracker::default();
    loop {
        let outcome = source.wait(mode, Duration::from_millis(50)).expect("wait");
        let mut got = false;
        while let Some(s) = source.try_receive().expect("receive") {
            got = true;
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
        if outcome == Wait::Closed && !got {
            return (seqs, counts);
        }
    }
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
    test: &str,
) -> (Vec<u64>, SampleCounts) {
    let e = endpoints(test);
    // Removes what iceoryx2 left of the prefix once the threads below are gone.
    let _cleanup = shared_types::transport::RemoveOnDrop(e.services.clone());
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
    match transport {
        Transport::Crossbeam => {
            let (tx, mut rx) = channel::<MarkerSample>(1);
            let mut rx = rx.remove(0);
            let publisher = std::thread::spawn(move || publish_on(tx, publish));
            std::thread::sleep(subscriber_delay);
            let got = drain_all(&mut rx, mode, &received);
            publisher.join().expect("publisher");
            got
        }
        _ => {
            let e2 = e.clone();
            let publisher = std::thread::spawn(move || match transport {
                Transport::Iceoryx2 | Transport::Iceoryx2Listener => publish_on(
                    IoxLink::new(&e2, "pub")
                        .expect("link")
                        .sink(Stream::Markers)
                        .expect("sink"),
                    publish,
                ),
                Transport::Uds => publish_on(
                    SocketLink::uds(&e2)
                        .sink::<MarkerSample>(Stream::Markers)
                        .expect("sink"),
                    publish,
                ),
                Transport::Tcp | Transport::Crossbeam => publish_on(
                    SocketLink::tcp(&e2)
                        .sink::<MarkerSample>(Stream::Markers)
                        .expect("sink"),
                    publish,
                ),
            });
            let got = match transport {
                Transport::Iceoryx2 | Transport::Iceoryx2Listener => {
                    let link = IoxLink::new(&e, "sub")
                        .expect("link")
                        .blocking(transport.blocking_wait());
                    let mut source = link
                        .source::<MarkerSample>(Stream::Markers, mode)
                        .expect("source");
                    std::thread::sleep(subscriber_delay);
                    drain_all(&mut source, mode, &received)
                }
                Transport::Uds => {
                    let mut source = SocketLink::uds(&e)
                        .source::<MarkerSample>(Stream::Markers, mode)
                        .expect("source");
                    std::thread::sleep(subscriber_delay);
                    drain_all(&mut source, mode, &received)
                }
                Transport::Tcp | Transport::Crossbeam => {
                    let mut source = SocketLink::tcp(&e)
                        .source::<MarkerSample>(Stream::Markers, mode)
                        .expect("source");
                    std::thread::sleep(subscriber_delay);
                    drain_all(&mut source, mode, &received)
                }
            };
            publisher.join().expect("publisher");
            got
        }
    }
}

#[test]
fn every_transport_delivers_every_sample_in_order() {
    for transport in Transport::ALL {
        for mode in [WaitMode::Block, WaitMode::Spin] {
            let n = 3000;
            // Half the subscriber buffer in flight at most.
            let window = Some(SUBSCRIBER_BUFFER as u64 / 2);
            let (seqs, counts) = run(
                transport,
                mode,
                (n, window, stage::FEED_LINGER),
                Duration::ZERO,
                "order",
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
            "loss",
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
            Transport::Iceoryx2 | Transport::Iceoryx2Listener | Transport::Crossbeam
        ) {
            assert!(
                received <= SUBSCRIBER_BUFFER as u64 + 1,
                "{transport:?}: {received} received"
            );
        }
    }
}
