//! The hot path allocates nothing after start-up: one sample through
//! transport → registration → transport → controller → transport, counted by
//! a counting global allocator over a thousand samples after a warm-up.
//!
//! Over crossbeam that is all of our code, and it allocates nothing. Over
//! iceoryx2 0.10 each publish allocates exactly one reference-counted loan
//! handle inside iceoryx2 (`Publisher::loan_uninit` → `Rc::new`, 48 bytes),
//! freed when the sample is sent: the test holds it to exactly that, so any
//! allocation of ours, or a leak, still fails it.

use std::rc::Rc;
use std::time::Duration;

use controller::servo::Tracking;
use guidance::bench::Setup;
use guidance::bench::transport::{
    Endpoints, IoxSink, IoxSource, Sink, Source, Stream, Wait, channel,
};
use shared_types::clock::monotonic_ns;
use shared_types::stats::{Latency, SampleCounts, SequenceTracker, freshest};
use shared_types::transport::{BlockingWait, Services, WaitMode};
use shared_types::wire::{JointSetpoint, MarkerSample, PoseEstimate, PoseStatus};
use stats_alloc::{INSTRUMENTED_SYSTEM, Region, StatsAlloc};

#[global_allocator]
static GLOBAL: &StatsAlloc<std::alloc::System> = &INSTRUMENTED_SYSTEM;

/// Everything the two consuming stages do per sample.
struct Path<'a> {
    setup: &'a Setup,
    estimator: registration::PoseEstimator,
    controller: controller::servo::Controller,
    drained_markers: Vec<MarkerSample>,
    drained_poses: Vec<PoseEstimate>,
    seq: (SequenceTracker, SequenceTracker),
    counts: (SampleCounts, SampleCounts),
    latency: Latency,
    published: u64,
    /// Samples published on any of the three streams.
    sends: u64,
}

impl<'a> Path<'a> {
    fn new(setup: &'a Setup) -> Self {
        Self {
            setup,
            estimator: setup.estimator(),
            controller: setup.controller().expect("controller"),
            drained_markers: Vec::with_capacity(1024),
            drained_poses: Vec::with_capacity(1024),
            seq: Default::default(),
            counts: Default::default(),
            latency: Latency::default(),
            published: 0,
            sends: 0,
        }
    }

    fn step(
        &mut self,
        i: u64,
        markers: (&mut impl Sink<MarkerSample>, &mut impl Source<MarkerSample>),
        poses: (&mut impl Sink<PoseEstimate>, &mut impl Source<PoseEstimate>),
        setpoints: (
            &mut impl Sink<JointSetpoint>,
            &mut impl Source<JointSetpoint>,
        ),
    ) {
        let mut sample = self.setup.samples[(i as usize) % self.setup.samples.len()];
        sample.seq = i;
        sample.acquired_ns = monotonic_ns();
        markers.0.send(sample).expect("send markers");
        self.sends += 1;
        assert_eq!(
            markers
                .1
                .wait(WaitMode::Block, Duration::from_secs(1))
                .expect("wait"),
            Wait::Ready
        );
        self.drained_markers.clear();
        while let Some(s) = markers.1.try_receive().expect("receive") {
            self.drained_markers.push(s);
        }
        let s = freshest(
            &self.drained_markers,
            |s| s.seq,
            &mut self.seq.0,
            &mut self.counts.0,
        )
        .expect("a sample");
        let mut pose = self.estimator.estimate_sample(&s, monotonic_ns());
        pose.seq = i;
        poses.0.send(pose).expect("send pose");
        self.sends += 1;
        assert_eq!(
            poses
                .1
                .wait(WaitMode::Block, Duration::from_secs(1))
                .expect("wait"),
            Wait::Ready
        );
        self.drained_poses.clear();
        while let Some(p) = poses.1.try_receive().expect("receive") {
            self.drained_poses.push(p);
        }
        let p = freshest(
            &self.drained_poses,
            |p| p.seq,
            &mut self.seq.1,
            &mut self.counts.1,
        )
        .expect("a pose");
        if p.status() == Some(PoseStatus::Ok) {
            let now = monotonic_ns();
            let tracking = Tracking {
                translation_mm: p.measured_translation_mm,
                rotation_rad: p.measured_rotation_rad,
                insertion_mm: (p.has_insertion != 0).then_some(p.measured_insertion_mm),
            };
            if let Some(c) = self.controller.on_tracking(&tracking, now) {
                let commanded = monotonic_ns();
                self.latency.record_between(p.acquired_ns, commanded);
                setpoints
                    .0
                    .send(c.to_wire(self.published, Some(&p), commanded))
                    .expect("send setpoint");
                self.published += 1;
                self.sends += 1;
                while setpoints.1.try_receive().expect("receive").is_none() {}
            }
        } else {
            self.counts
                .1
                .reject(p.status().map_or("unknown_status", PoseStatus::name));
        }
    }
}

/// Runs 200 steps, then counts the allocations of windows of 1000 more
/// until `steady` accepts one (at most three windows); returns the last
/// window's count with its number of sends. The counter is global, so a
/// stray allocation on another thread of the test harness can spoil one
/// window; an allocation per sample spoils all three.
fn allocations_after_warm_up(
    path: &mut Path<'_>,
    mut step: impl FnMut(&mut Path<'_>, u64),
    steady: impl Fn(&stats_alloc::Stats, u64) -> bool,
) -> (stats_alloc::Stats, u64) {
    for i in 0..200 {
        step(path, i);
    }
    let mut next = 200;
    let mut window = || {
        let sends_before = path.sends;
        let region = Region::new(GLOBAL);
        for i in next..next + 1000 {
            step(path, i);
        }
        next += 1000;
        (region.change(), path.sends - sends_before)
    };
    let mut last = window();
    for _ in 0..2 {
        if steady(&last.0, last.1) {
            break;
        }
        last = window();
    }
    last
}

#[test]
fn the_hot_path_allocates_nothing() {
    let setup = Setup::new(4).expect("set-up");

    // crossbeam
    {
        let mut path = Path::new(&setup);
        let (mut m_tx, mut m_rx) = channel::<MarkerSample>(1);
        let (mut p_tx, mut p_rx) = channel::<PoseEstimate>(1);
        let (mut s_tx, mut s_rx) = channel::<JointSetpoint>(1);
        let (mut m_rx, mut p_rx, mut s_rx) = (m_rx.remove(0), p_rx.remove(0), s_rx.remove(0));
        let (change, _) = allocations_after_warm_up(
            &mut path,
            |path, i| {
                path.step(
                    i,
                    (&mut m_tx, &mut m_rx),
                    (&mut p_tx, &mut p_rx),
                    (&mut s_tx, &mut s_rx),
                )
            },
            |c, _| c.allocations == 0 && c.reallocations == 0,
        );
        assert_eq!(
            (change.allocations, change.reallocations),
            (0, 0),
            "crossbeam: {change:?} over 1000 samples after the warm-up"
        );
    }

    // iceoryx2, publisher and subscriber in this process
    {
        let mut path = Path::new(&setup);
        let endpoints = Endpoints {
            services: Services::new(&format!("nb-noalloc-{}", std::process::id())),
            socket_dir: std::env::temp_dir(),
            tcp_port_base: 0,
        };
        let _cleanup = shared_types::transport::RemoveOnDrop(endpoints.services.clone());
        let node = Rc::new(endpoints.services.node("no-alloc").expect("node"));
        let mut m_rx = IoxSource::<MarkerSample>::open(
            node.clone(),
            &endpoints,
            Stream::Markers,
            WaitMode::Block,
            BlockingWait::Select,
        )
        .expect("open");
        let mut m_tx =
            IoxSink::<MarkerSample>::open(&node, &endpoints, Stream::Markers).expect("open");
        let mut p_rx = IoxSource::<PoseEstimate>::open(
            node.clone(),
            &endpoints,
            Stream::Poses,
            WaitMode::Block,
            BlockingWait::Select,
        )
        .expect("open");
        let mut p_tx =
            IoxSink::<PoseEstimate>::open(&node, &endpoints, Stream::Poses).expect("open");
        let mut s_rx = IoxSource::<JointSetpoint>::open(
            node.clone(),
            &endpoints,
            Stream::Setpoints,
            WaitMode::Block,
            BlockingWait::Select,
        )
        .expect("open");
        let mut s_tx =
            IoxSink::<JointSetpoint>::open(&node, &endpoints, Stream::Setpoints).expect("open");
        let (change, sends) = allocations_after_warm_up(
            &mut path,
            |path, i| {
                path.step(
                    i,
                    (&mut m_tx, &mut m_rx),
                    (&mut p_tx, &mut p_rx),
                    (&mut s_tx, &mut s_rx),
                )
            },
            |c, sends| c.allocations as u64 == sends && c.deallocations as u64 == sends,
        );
        assert!(sends >= 2000, "{sends} sends");
        assert_eq!(
            (
                change.allocations,
                change.deallocations,
                change.reallocations
            ),
            (sends as usize, sends as usize, 0),
            "iceoryx2: {change:?} over 1000 samples ({sends} publishes) after the warm-up"
        );
        assert!(change.bytes_allocated <= 64 * sends as usize, "{change:?}");
    }
}
