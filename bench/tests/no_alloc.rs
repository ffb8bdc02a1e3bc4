//! The shipped loops allocate nothing per sample after start-up: samples go
//! feed → registration's loop → controller's loop, each loop on a thread of
//! its own as it runs in its process, counted by a counting global
//! allocator over a thousand samples after a warm-up.
//!
//! The feed goes in lockstep, a sample a millisecond at most: the next sample
//! only after the last one's pose
//! (and, for a usable pose, its setpoint) has come out, so every sample makes
//! exactly one pose and every usable pose exactly one setpoint, and the
//! publishes in the window are known exactly. Over crossbeam all of the code
//! is ours, and it allocates nothing (crossbeam's one-off allocations of a
//! thread's first blocking receive are made when the input is watched). Over iceoryx2 0.10 each publish
//! allocates exactly one reference-counted loan handle inside iceoryx2
//! (`Publisher::loan_uninit` → `Rc::new`, 48 bytes), freed when the sample is
//! sent: the test holds it to exactly that, so any allocation of ours, or a
//! leak, still fails it.

use std::time::Duration;

use bench::Setup;
use bench::roles::{self, IoxStage, Link};
use bench::transports::{ChannelInputs, Endpoints, Stream, channel};
use iceoryx2::prelude::ipc;
use shared_types::figures::ControllerFigures;
use shared_types::wire::{JointSetpoint, MarkerSample, PoseEstimate, PoseStatus};
use stats_alloc::{INSTRUMENTED_SYSTEM, Region, StatsAlloc};
use transport::link::{Inputs, Sink, Source, Waiter};
use transport::services::{
    BlockingWait, Events, IoxInputs, Services, WaitMode, WakeStyle, stop_requested,
};

#[global_allocator]
static GLOBAL: &StatsAlloc<std::alloc::System> = &INSTRUMENTED_SYSTEM;

const WARM_UP: u64 = 300;
const MEASURED: u64 = 1000;

/// Waits (spinning, which allocates nothing) until `source` yields a sample
/// that `wanted` accepts.
fn await_one<T>(source: &mut impl Source<T>, wanted: impl Fn(&T) -> bool) -> T {
    let start = std::time::Instant::now();
    loop {
        if let Some(v) = source.try_receive().expect("receive") {
            if wanted(&v) {
                return v;
            }
        }
        assert!(start.elapsed() < Duration::from_secs(30), "nothing came");
        std::hint::spin_loop();
    }
}

/// Feeds samples one at a time through the loops; returns the allocations
/// and frees, and the publishes (markers, poses, setpoints), of the measured
/// window.
fn lockstep(
    setup: &Setup,
    markers: &mut impl Sink<MarkerSample>,
    poses: &mut impl Source<PoseEstimate>,
    setpoints: &mut impl Source<JointSetpoint>,
) -> (stats_alloc::Stats, u64) {
    // A sample a millisecond, as a tracker paces them, so that the adaptive
    // wait learns the stream and sleeps, spins and blocks as it does in use.
    let t0 = shared_types::clock::monotonic_ns();
    let mut step = |i: u64| -> u64 {
        shared_types::clock::sleep_until_ns(t0 + i * 1_000_000);
        let mut s = setup.samples[(i as usize) % setup.samples.len()];
        s.seq = i;
        s.source_t_ns = 1_000_000 * (i + 1);
        s.acquired_ns = shared_types::clock::monotonic_ns();
        markers.send(s).expect("send");
        let pose = await_one(poses, |p| p.source_seq == i);
        if pose.status() == Some(PoseStatus::Ok) {
            await_one(setpoints, |sp| sp.source_seq == i);
            3
        } else {
            2
        }
    };
    for i in 0..WARM_UP {
        step(i);
    }
    let region = Region::new(GLOBAL);
    let mut publishes = 0;
    for i in WARM_UP..WARM_UP + MEASURED {
        publishes += step(i);
    }
    (region.change(), publishes)
}

#[test]
fn the_shipped_loops_allocate_nothing_per_sample() {
    let setup = Setup::new(4).expect("set-up");

    // crossbeam: every line of the path is ours.
    for mode in [WaitMode::Block, WaitMode::Adaptive] {
        let (mut m_tx, mut m_rx) = channel::<MarkerSample>(1);
        let (p_tx, mut p_rx) = channel::<PoseEstimate>(2);
        let (s_tx, mut s_rx) = channel::<JointSetpoint>(1);
        let (reg_rx, ctl_rx, mut watch) = (m_rx.remove(0), p_rx.remove(0), p_rx.remove(0));
        let mut sp = s_rx.remove(0);
        let change = std::thread::scope(|sc| {
            let setup = &setup;
            let reg = sc.spawn(move || {
                let (mut rx, mut tx) = (reg_rx, p_tx);
                let mut inputs = ChannelInputs::default();
                inputs.watch(&rx);
                let mut wake = Waiter::new(inputs, mode, stop_requested);
                roles::registration(&mut rx, &mut tx, &mut wake, setup).expect("registration")
            });
            let ctl = sc.spawn(move || {
                let (mut rx, mut tx) = (ctl_rx, s_tx);
                let mut inputs = ChannelInputs::default();
                inputs.watch(&rx);
                let mut wake = Waiter::new(inputs, mode, stop_requested);
                roles::controller(&mut rx, &mut tx, &mut wake, setup).expect("controller")
            });
            let (change, _) = lockstep(setup, &mut m_tx, &mut watch, &mut sp);
            drop(m_tx);
            reg.join().expect("registration");
            let stats = ctl.join().expect("controller");
            (change, stats)
        });
        let (change, controller) = change;
        assert_eq!(
            (change.allocations, change.reallocations),
            (0, 0),
            "crossbeam {mode:?}: {change:?} over {MEASURED} samples after the warm-up \
             (the controller's holds: {:?}, spells {:?})",
            controller.figures::<ControllerFigures>().map(|f| f.holds),
            controller
                .figures::<ControllerFigures>()
                .map(|f| &f.hold_spells)
        );
    }

    // iceoryx2 as the processes ship it (semaphore events, doorbells) and
    // with socket events, the loops on threads with nodes of their own.
    // Blocking: in lockstep, the feed's pace is the loops' own, which an
    // adaptive wait would learn and keep (crossbeam covers it above).
    for (events, (change, publishes)) in [
        (
            "semaphore",
            iceoryx2_lockstep::<Events>(&setup, BlockingWait::ListenerBlocking),
        ),
        (
            "socket",
            iceoryx2_lockstep::<ipc::Service>(&setup, BlockingWait::Select),
        ),
    ] {
        assert_eq!(
            (change.allocations, change.reallocations),
            (publishes as usize, 0),
            "iceoryx2 {events}: {change:?} for {publishes} publishes over {MEASURED} samples: \
             one loan handle per publish, nothing of ours"
        );
        // Each handle is freed once its sample is released, which need not be
        // before the window ends: the last handle of each of the three
        // streams before the window may be freed inside it, and the last
        // inside it after it (seen on a busy machine: one more free than
        // publishes). The diagnosis: this thread sees a sample as soon as it
        // is delivered, while its publisher (another thread) is still on its
        // way out of `send`, where the handle is dropped; no barrier this
        // thread can see comes between the two (only the publisher's next
        // send does), so a window's edges cannot be closed around them. The
        // sizes below show that every free is a handle; an allocator that
        // tells the window's own frees from the earlier ones needs unsafe
        // code, which the workspace forbids.
        const STREAMS: usize = 3;
        assert!(
            change.deallocations.abs_diff(publishes as usize) <= STREAMS,
            "iceoryx2 {events}: {change:?} for {publishes} publishes: every handle freed, \
             give or take one a stream at the window's edges"
        );
        let handle = change.bytes_allocated / change.allocations.max(1);
        assert_eq!(
            (change.bytes_allocated, change.bytes_deallocated),
            (change.allocations * handle, change.deallocations * handle),
            "iceoryx2 {events}: {change:?}: every allocation and every free is a handle of one size"
        );
    }
}

/// The lockstep over iceoryx2 of service type `S`, the loops blocking.
fn iceoryx2_lockstep<S: WakeStyle>(
    setup: &Setup,
    blocking: BlockingWait,
) -> (stats_alloc::Stats, u64)
where
    IoxInputs<S>: Inputs,
{
    let mode = WaitMode::Block;
    let endpoints = Endpoints {
        services: Services::new(&format!(
            "nb-noalloc-{}-{}",
            std::process::id(),
            std::any::type_name::<S>().len()
        )),
        socket_dir: std::env::temp_dir(),
        tcp_port_base: 0,
    };
    let _cleanup = transport::services::RemoveOnDrop(endpoints.services.clone());
    let (e1, e2) = (endpoints.clone(), endpoints.clone());
    let reg = std::thread::spawn(move || {
        let setup = Setup::new(4).expect("set-up");
        let mut l = IoxStage::<S>::new(&e1, "registration", mode, blocking).expect("link");
        let mut poses = l.sink::<PoseEstimate>(Stream::Poses).expect("sink");
        bench::stage::await_subscribers::<PoseEstimate>(&mut poses, 2, "poses")
            .expect("subscribers");
        let mut markers = l.source::<MarkerSample>(Stream::Markers).expect("source");
        let mut wake = l.into_waker();
        roles::registration(&mut markers, &mut poses, &mut wake, &setup).expect("registration")
    });
    let ctl = std::thread::spawn(move || {
        let setup = Setup::new(4).expect("set-up");
        let mut l = IoxStage::<S>::new(&e2, "controller", mode, blocking).expect("link");
        let mut setpoints = l.sink::<JointSetpoint>(Stream::Setpoints).expect("sink");
        bench::stage::await_subscribers::<JointSetpoint>(&mut setpoints, 1, "setpoints")
            .expect("subscribers");
        let mut poses = l.source::<PoseEstimate>(Stream::Poses).expect("source");
        let mut wake = l.into_waker();
        roles::controller(&mut poses, &mut setpoints, &mut wake, &setup).expect("controller")
    });
    // This thread's ports spin (no listeners): its waits allocate nothing.
    let mut watch_link =
        IoxStage::<S>::new(&endpoints, "watch", WaitMode::Spin, blocking).expect("link");
    let mut sp = watch_link
        .source::<JointSetpoint>(Stream::Setpoints)
        .expect("setpoints");
    let mut watch = watch_link
        .source::<PoseEstimate>(Stream::Poses)
        .expect("poses");
    let feed_link = IoxStage::<S>::new(&endpoints, "feed", WaitMode::Spin, blocking).expect("link");
    let mut markers = feed_link
        .sink::<MarkerSample>(Stream::Markers)
        .expect("markers");
    bench::stage::await_subscribers::<MarkerSample>(&mut markers, 1, "markers")
        .expect("subscribers");
    let measured = lockstep(setup, &mut markers, &mut watch, &mut sp);
    drop(markers);
    reg.join().expect("registration");
    ctl.join().expect("controller");
    measured
}
