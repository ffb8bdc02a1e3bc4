//! Wires a stage to a transport: the one place that knows which stream a
//! role reads and writes, and in which order it connects, so that a feed
//! started early publishes nothing to nobody. Registration and the
//! controller are the shipped loops (`registration::service::run`,
//! `controller::service::run`), stale detection, holds and accounting
//! included.
//!
//! Connection order, the same for every transport: the controller subscribes
//! to the poses; registration publishes poses, waits for the controller, then
//! subscribes to the markers; the feed publishes markers and waits for
//! registration and the extra subscribers before its first sample. The floor's
//! echo waits for the pinger on the way back before it subscribes to the pings.

use shared_types::process::Process;
use std::fmt::Debug;
use std::time::Duration;

use iceoryx2::prelude::ZeroCopySend;
use iceoryx2::service::Service;
use serde::Serialize;
use serde::de::DeserializeOwned;
use shared_types::process_stats::ProcessStats;
use shared_types::stats::Latency;
use shared_types::wire::MarkerSample;
use transport::link::{Discard, Inputs, LinkError, Nothing, Sink, Source, Waiter, Waker};
use transport::services::{
    BlockingWait, IoxInputs, IoxLink, IoxSource, Outbox, WaitMode, WakeStyle, stop_requested,
};

use super::Setup;
use super::stage::{self, CONNECT_TIMEOUT, FeedPlan, await_subscribers};
use super::transports::{
    Endpoints, SocketInputs, SocketKind, SocketSink, SocketSource, Stream, Tcp, Uds,
};

/// How long a stage waits for input before it looks again whether its
/// publisher has gone.
pub const IDLE: Duration = Duration::from_millis(50);

/// A payload every transport carries.
pub trait Wire: Debug + Copy + ZeroCopySend + Serialize + DeserializeOwned + 'static {}
impl<T: Debug + Copy + ZeroCopySend + Serialize + DeserializeOwned + 'static> Wire for T {}

/// One stage's side of a transport between processes: its sinks, its
/// sources (watched by its waker), and the waker.
pub trait Link {
    /// Its sending end.
    type Tx<T: Wire>: Sink<T>;
    /// Its receiving end.
    type Rx<T: Wire>: Source<T>;
    /// What the stage sleeps on.
    type Wake: Waker;
    /// Publishes `stream`.
    fn sink<T: Wire>(&self, stream: Stream) -> Result<Self::Tx<T>, LinkError>;
    /// Subscribes to `stream`, connected when this returns; the waker
    /// watches it.
    fn source<T: Wire>(&mut self, stream: Stream) -> Result<Self::Rx<T>, LinkError>;
    /// The waker over the sources so far.
    fn into_waker(self) -> Self::Wake;
}

/// iceoryx2 (service type `S`), one node per stage process.
pub struct IoxStage<S: Service> {
    link: IoxLink<S>,
    endpoints: Endpoints,
}

impl<S: WakeStyle> IoxStage<S> {
    /// A node `bench-<name>` of the run's services, waiting as `mode` and
    /// `blocking` say.
    pub fn new(
        endpoints: &Endpoints,
        name: &str,
        mode: WaitMode,
        blocking: BlockingWait,
    ) -> Result<Self, LinkError> {
        Ok(Self {
            link: IoxLink::<S>::open(&endpoints.services, &format!("bench-{name}"), mode)?
                .blocking(blocking),
            endpoints: endpoints.clone(),
        })
    }
}

impl<S: WakeStyle> Link for IoxStage<S>
where
    IoxInputs<S>: Inputs,
{
    type Tx<T: Wire> = Outbox<T, S>;
    type Rx<T: Wire> = IoxSource<T, S>;
    type Wake = Waiter<IoxInputs<S>>;

    fn sink<T: Wire>(&self, stream: Stream) -> Result<Outbox<T, S>, LinkError> {
        Ok(self.link.sink(&self.endpoints.service(stream))?)
    }

    fn source<T: Wire>(&mut self, stream: Stream) -> Result<IoxSource<T, S>, LinkError> {
        let name = self.endpoints.service(stream);
        Ok(self.link.source(&name)?)
    }

    fn into_waker(self) -> Waiter<IoxInputs<S>> {
        // The node lives as long as its ports (they hold what they need of it).
        self.link.into_waker().1
    }
}

/// Stream sockets of kind `K`.
pub struct SocketLink<K: SocketKind> {
    addr_of: Box<dyn Fn(Stream) -> K::Addr>,
    inputs: SocketInputs,
    mode: WaitMode,
}

impl SocketLink<Uds> {
    /// Unix sockets in the run's socket directory.
    pub fn uds(endpoints: &Endpoints, mode: WaitMode) -> Self {
        let e = endpoints.clone();
        Self {
            addr_of: Box::new(move |s| e.socket_path(s)),
            inputs: SocketInputs::default(),
            mode,
        }
    }
}

impl SocketLink<Tcp> {
    /// TCP on loopback from the run's base port.
    pub fn tcp(endpoints: &Endpoints, mode: WaitMode) -> Self {
        let e = endpoints.clone();
        Self {
            addr_of: Box::new(move |s| e.tcp_addr(s)),
            inputs: SocketInputs::default(),
            mode,
        }
    }
}

impl<K: SocketKind + 'static> Link for SocketLink<K> {
    type Tx<T: Wire> = SocketSink<K>;
    type Rx<T: Wire> = SocketSource<K>;
    type Wake = Waiter<SocketInputs>;

    fn sink<T: Wire>(&self, stream: Stream) -> Result<SocketSink<K>, LinkError> {
        SocketSink::bind((self.addr_of)(stream))
    }

    fn source<T: Wire>(&mut self, stream: Stream) -> Result<SocketSource<K>, LinkError> {
        let source = SocketSource::connect((self.addr_of)(stream), CONNECT_TIMEOUT)?;
        self.inputs.watch(&source);
        Ok(source)
    }

    fn into_waker(self) -> Waiter<SocketInputs> {
        Waiter::new(self.inputs, self.mode, stop_requested)
    }
}

/// A stage of the benchmark.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Role {
    /// Publishes marker samples at the rate.
    Feed,
    /// Markers → poses.
    Registration,
    /// Poses → setpoints.
    Controller,
    /// An extra subscriber of the markers.
    Monitor,
    /// The floor's far end.
    Echo,
    /// The far end of the minimal iceoryx2 ping-pong (`bench::raw`).
    RawEcho,
}

impl Role {
    /// The process the role plays, whose name the report shows.
    pub fn process(self) -> Process {
        match self {
            Role::Feed => Process::TrackerFeed,
            Role::Registration => Process::Registration,
            Role::Controller => Process::Controller,
            Role::Monitor => Process::Monitor,
            Role::Echo => Process::Echo,
            Role::RawEcho => Process::RawEcho,
        }
    }

    /// The role's name, as in the report.
    pub fn name(self) -> &'static str {
        self.process().name()
    }
}

/// What a stage needs to know of the run.
#[derive(Debug, Clone, Copy)]
pub struct RunShape {
    /// The feed's schedule.
    pub plan: FeedPlan,
    /// Extra subscribers of the markers the feed waits for.
    pub extra_subscribers: usize,
}

/// Any stage failure.
#[derive(Debug, thiserror::Error)]
pub enum RoleError {
    /// A transport failed.
    #[error(transparent)]
    Link(#[from] LinkError),
    /// The set-up failed.
    #[error(transparent)]
    Setup(#[from] super::SetupError),
}

/// The shipped registration loop over any transport, ending when the feed
/// has gone.
pub fn registration(
    markers: &mut impl Source<MarkerSample>,
    poses: &mut impl Sink<shared_types::wire::PoseEstimate>,
    wake: &mut impl Waker,
    setup: &Setup,
) -> Result<ProcessStats, RoleError> {
    let settings = registration::service::Settings {
        stale: Duration::from_secs_f64(setup.config.servo.stale_timeout_ms / 1e3),
        stale_margin: Duration::from_secs_f64(setup.config.servo.stale_margin_ms / 1e3),
        until_upstream_leaves: true,
    };
    Ok(registration::service::run(
        markers,
        poses,
        wake,
        &mut setup.registrar(),
        settings,
        &mut |_| {},
    )?)
}

/// The shipped controller loop over any transport, ending when registration
/// has gone. The benchmark sends no targets and reads no target events.
pub fn controller(
    poses: &mut impl Source<shared_types::wire::PoseEstimate>,
    setpoints: &mut impl Sink<shared_types::wire::JointSetpoint>,
    wake: &mut impl Waker,
    setup: &Setup,
) -> Result<ProcessStats, RoleError> {
    let mut controller = setup.controller()?;
    let settings = controller::service::Settings {
        idle_check: IDLE,
        until_done: false,
        until_upstream_leaves: true,
    };
    let target = setup.target;
    let (mut stats, figures) = controller::service::run(
        controller::service::Ports {
            poses,
            // The benchmark's robot has no encoders: the controller runs the
            // tracking law, one setpoint per pose, which is what it measures.
            joint_states: &mut Nothing,
            navigation: &mut Nothing,
            setpoints,
            events: &mut Discard,
            drive_events: &mut Discard,
            needle: None,
        },
        wake,
        &mut controller,
        |_| target,
        settings,
        &mut |_| {},
    )?;
    stats.set_figures(figures);
    Ok(stats)
}

/// Runs `role` over `link` and returns what it measured.
pub fn run<L: Link>(
    mut link: L,
    role: Role,
    setup: &Setup,
    shape: RunShape,
) -> Result<ProcessStats, RoleError> {
    Ok(match role {
        Role::Feed => {
            let mut markers = link.sink(Stream::Markers)?;
            await_subscribers(&mut markers, 1 + shape.extra_subscribers, "markers")?;
            stage::feed(&mut markers, &setup.samples, shape.plan)?
        }
        Role::Registration => {
            let mut poses = link.sink(Stream::Poses)?;
            await_subscribers(&mut poses, 1, "poses")?;
            let mut markers = link.source(Stream::Markers)?;
            let mut wake = link.into_waker();
            registration(&mut markers, &mut poses, &mut wake, setup)?
        }
        Role::Controller => {
            let mut setpoints = link.sink(Stream::Setpoints)?;
            let mut poses = link.source(Stream::Poses)?;
            let mut wake = link.into_waker();
            controller(&mut poses, &mut setpoints, &mut wake, setup)?
        }
        Role::Monitor => {
            let mut markers = link.source(Stream::Markers)?;
            let mut wake = link.into_waker();
            stage::monitor(&mut markers, &mut wake, IDLE)?
        }
        Role::RawEcho => {
            return Err(RoleError::Link(LinkError::Unsupported(
                "the raw echo runs on iceoryx2 alone (bench::raw::echo)".into(),
            )));
        }
        Role::Echo => {
            let mut pong = link.sink(Stream::Pong)?;
            await_subscribers(&mut pong, 1, "pong")?;
            let mut ping = link.source(Stream::Ping)?;
            let mut wake = link.into_waker();
            stage::echo(&mut ping, &mut pong, &mut wake, IDLE)?
        }
    })
}

/// The floor's near end over `link`: `rounds` round trips after a warm-up.
pub fn ping<L: Link>(
    mut link: L,
    payload: MarkerSample,
    rounds: u64,
) -> Result<Latency, LinkError> {
    let mut ping = link.sink(Stream::Ping)?;
    let mut pong = link.source(Stream::Pong)?;
    let mut wake = link.into_waker();
    await_subscribers(&mut ping, 1, "ping")?;
    stage::ping(
        &mut ping,
        &mut pong,
        &mut wake,
        payload,
        rounds,
        rounds / 10,
    )
}
