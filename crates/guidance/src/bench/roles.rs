//! Wires a stage to a transport: the one place that knows which stream a
//! role reads and writes, and in which order it connects, so that a feed
//! started early publishes nothing to nobody.
//!
//! Connection order, the same for every transport: the controller subscribes
//! to the poses; registration publishes poses, waits for the controller, then
//! subscribes to the markers; the feed publishes markers and waits for
//! registration and the extra subscribers before its first sample. The floor's
//! echo waits for the pinger on the way back before it subscribes to the pings.

use std::fmt::Debug;
use std::rc::Rc;
use std::time::Duration;

use iceoryx2::prelude::{Node, ZeroCopySend, ipc};
use serde::Serialize;
use serde::de::DeserializeOwned;
use shared_types::stats::ProcessStats;
use shared_types::transport::{BlockingWait, WaitMode};

use super::Setup;
use super::stage::{self, CONNECT_TIMEOUT, FeedPlan, await_subscribers};
use super::transport::{
    Endpoints, IoxSink, IoxSource, LinkError, Sink, SocketKind, SocketSink, SocketSource, Source,
    Stream, Tcp, Uds,
};

/// How long a stage waits for input before it looks again whether its
/// publisher has gone.
pub const IDLE: Duration = Duration::from_millis(50);

/// A payload every transport carries.
pub trait Wire: Debug + Copy + ZeroCopySend + Serialize + DeserializeOwned + 'static {}
impl<T: Debug + Copy + ZeroCopySend + Serialize + DeserializeOwned + 'static> Wire for T {}

/// Opens the streams of one transport between processes.
pub trait Link {
    /// Its sending end.
    type Tx<T: Wire>: Sink<T>;
    /// Its receiving end.
    type Rx<T: Wire>: Source<T>;
    /// Publishes `stream`.
    fn sink<T: Wire>(&self, stream: Stream) -> Result<Self::Tx<T>, LinkError>;
    /// Subscribes to `stream` (connected when this returns), for a consumer
    /// that waits as `mode` says.
    fn source<T: Wire>(&self, stream: Stream, mode: WaitMode) -> Result<Self::Rx<T>, LinkError>;
}

/// iceoryx2, one node per process.
pub struct IoxLink {
    node: Rc<Node<ipc::Service>>,
    endpoints: Endpoints,
    blocking: BlockingWait,
}

impl IoxLink {
    /// A node named `bench-<name>` of the run's services.
    pub fn new(endpoints: &Endpoints, name: &str) -> Result<Self, LinkError> {
        Ok(Self {
            node: Rc::new(endpoints.services.node(&format!("bench-{name}"))?),
            endpoints: endpoints.clone(),
            blocking: BlockingWait::default(),
        })
    }

    /// The same link, its subscribers blocking as `blocking` says.
    pub fn blocking(mut self, blocking: BlockingWait) -> Self {
        self.blocking = blocking;
        self
    }
}

impl Link for IoxLink {
    type Tx<T: Wire> = IoxSink<T>;
    type Rx<T: Wire> = IoxSource<T>;

    fn sink<T: Wire>(&self, stream: Stream) -> Result<IoxSink<T>, LinkError> {
        IoxSink::open(&self.node, &self.endpoints, stream)
    }

    fn source<T: Wire>(&self, stream: Stream, mode: WaitMode) -> Result<IoxSource<T>, LinkError> {
        IoxSource::open(
            self.node.clone(),
            &self.endpoints,
            stream,
            mode,
            self.blocking,
        )
    }
}

/// Stream sockets of kind `K`.
pub struct SocketLink<K: SocketKind> {
    addr_of: Box<dyn Fn(Stream) -> K::Addr>,
}

impl SocketLink<Uds> {
    /// Unix sockets in the run's socket directory.
    pub fn uds(endpoints: &Endpoints) -> Self {
        let e = endpoints.clone();
        Self {
            addr_of: Box::new(move |s| e.socket_path(s)),
        }
    }
}

impl SocketLink<Tcp> {
    /// TCP on loopback from the run's base port.
    pub fn tcp(endpoints: &Endpoints) -> Self {
        let e = endpoints.clone();
        Self {
            addr_of: Box::new(move |s| e.tcp_addr(s)),
        }
    }
}

impl<K: SocketKind> Link for SocketLink<K> {
    type Tx<T: Wire> = SocketSink<K>;
    type Rx<T: Wire> = SocketSource<K>;

    fn sink<T: Wire>(&self, stream: Stream) -> Result<SocketSink<K>, LinkError> {
        SocketSink::bind((self.addr_of)(stream))
    }

    fn source<T: Wire>(
        &self,
        stream: Stream,
        _mode: WaitMode,
    ) -> Result<SocketSource<K>, LinkError> {
        let mut source = SocketSource::new((self.addr_of)(stream));
        source.connect(CONNECT_TIMEOUT)?;
        Ok(source)
    }
}

/// A stage of the benchmark.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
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
}

impl Role {
    /// The role's name, as in the report.
    pub fn name(self) -> &'static str {
        match self {
            Role::Feed => "tracker-feed",
            Role::Registration => "registration",
            Role::Controller => "controller",
            Role::Monitor => "monitor",
            Role::Echo => "echo",
        }
    }
}

/// What a stage needs to know of the run.
#[derive(Debug, Clone, Copy)]
pub struct RunShape {
    /// How the stage waits for input (monitors always block).
    pub wait: WaitMode,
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

/// Runs `role` over `link` and returns what it measured.
pub fn run<L: Link>(
    link: &L,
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
            let mut markers = link.source(Stream::Markers, shape.wait)?;
            stage::registration(
                &mut markers,
                &mut poses,
                &setup.estimator(),
                shape.wait,
                IDLE,
            )?
        }
        Role::Controller => {
            let mut setpoints = link.sink(Stream::Setpoints)?;
            let mut poses = link.source(Stream::Poses, shape.wait)?;
            let mut controller = setup.controller()?;
            stage::controller(
                &mut poses,
                &mut setpoints,
                &mut controller,
                shape.wait,
                IDLE,
            )?
        }
        Role::Monitor => stage::monitor(&mut link.source(Stream::Markers, WaitMode::Block)?, IDLE)?,
        Role::Echo => {
            let mut pong = link.sink(Stream::Pong)?;
            await_subscribers(&mut pong, 1, "pong")?;
            let mut ping = link.source(Stream::Ping, shape.wait)?;
            stage::echo(&mut ping, &mut pong, shape.wait, IDLE)?
        }
    })
}

/// The floor's near end over `link`: `rounds` round trips after a warm-up.
pub fn ping<L: Link>(
    link: &L,
    payload: shared_types::wire::MarkerSample,
    wait: WaitMode,
    rounds: u64,
) -> Result<shared_types::stats::Latency, LinkError> {
    let mut ping = link.sink(Stream::Ping)?;
    let mut pong = link.source(Stream::Pong, wait)?;
    await_subscribers(&mut ping, 1, "ping")?;
    stage::ping(&mut ping, &mut pong, payload, wait, rounds, rounds / 10)
}

/// Pins the calling thread to `cpu`.
pub fn pin_to(cpu: usize) -> Result<(), std::io::Error> {
    let mut set = rustix::thread::CpuSet::new();
    set.set(cpu);
    rustix::thread::sched_setaffinity(None, &set).map_err(std::io::Error::from)
}

/// Puts the calling thread under SCHED_FIFO at a middle priority, so its
/// wake-ups preempt a spinning stage on the same core; false where the
/// system does not permit it (no CAP_SYS_NICE or RLIMIT_RTPRIO).
pub fn realtime() -> bool {
    use thread_priority::{
        RealtimeThreadSchedulePolicy, ThreadPriority, ThreadPriorityValue, ThreadSchedulePolicy,
        set_thread_priority_and_policy, thread_native_id,
    };
    let Ok(value) = ThreadPriorityValue::try_from(50u8) else {
        return false;
    };
    set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Crossplatform(value),
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    )
    .is_ok()
}
