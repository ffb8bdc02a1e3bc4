//! Service names and the iceoryx2 setup, owned here so every process opens
//! the same services with the same settings (design §6).
//!
//! A run is isolated by its *prefix* (default `needle-bridge`, or `--prefix`,
//! or `NEEDLE_BRIDGE_PREFIX`): service names live under it, and it also becomes
//! iceoryx2's own file prefix, so two runs on one machine share nothing, not
//! even the node registry.
//!
//! Each publish–subscribe service has a companion event service. A publisher
//! ([`Outbox`]) notifies it after every send, so a consumer that blocks
//! ([`Inbox::wait`]) sleeps on an iceoryx2 event, never in a sleep loop; a
//! consumer that spins only polls. Subscribers copy each payload out at once
//! (they are at most a few hundred bytes), so no sample stays borrowed.

use std::fmt::Debug;
use std::time::Duration;

use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2_bb_posix::file_descriptor_set::{
    FileDescriptorSet, FileDescriptorSetWaitError, FileEvent,
};

use crate::wire::{MarkerSample, PoseEstimate};

/// The prefix used when neither `--prefix` nor the environment names one.
pub const DEFAULT_PREFIX: &str = "needle-bridge";
/// The environment variable that sets the prefix.
pub const PREFIX_ENV: &str = "NEEDLE_BRIDGE_PREFIX";

/// The samples a subscriber's buffer holds. Deep enough to ride out the VM's
/// multi-millisecond stalls at 10 kHz; a consumer that falls further behind
/// loses the oldest samples, and the gap in `seq` counts them as lost.
pub const SUBSCRIBER_BUFFER: usize = 256;
/// Subscribers a service admits (the pipeline, a recorder, monitors, and the
/// benchmark's extra fan-out subscribers).
pub const MAX_SUBSCRIBERS: usize = 8;
/// Publishers a service admits (a restarted process needs a second slot
/// while its dead predecessor is cleaned up).
pub const MAX_PUBLISHERS: usize = 2;

/// An iceoryx2 failure, with what was being done.
#[derive(Debug, thiserror::Error)]
#[error("iceoryx2: {what}: {detail}")]
pub struct TransportError {
    /// What failed, e.g. `open service needle-bridge/markers`.
    pub what: String,
    /// iceoryx2's error.
    pub detail: String,
}

/// Maps an iceoryx2 error to a [`TransportError`]; `what` is only called on
/// failure, so the per-sample calls format (and allocate) nothing.
fn fail<E: Debug>(what: impl FnOnce() -> String) -> impl FnOnce(E) -> TransportError {
    move |e| TransportError {
        what: what(),
        detail: format!("{e:?}"),
    }
}

/// How a consumer waits for input.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum WaitMode {
    /// Sleep on an iceoryx2 event until a sample is announced.
    Block,
    /// Busy-poll: lowest latency, one core per spinning process.
    Spin,
}

/// The flags every process shares.
#[derive(Debug, Clone, clap::Args)]
pub struct ProcessArgs {
    /// Service prefix that isolates this run [default: $NEEDLE_BRIDGE_PREFIX, else `needle-bridge`].
    #[arg(long, value_name = "PREFIX")]
    pub prefix: Option<String>,
    /// How to wait for input: on an iceoryx2 event, or busy-polling.
    #[arg(long, value_enum, default_value_t = WaitMode::Block)]
    pub wait: WaitMode,
    /// Write latency histograms and sample counts here (JSON) at exit.
    #[arg(long, value_name = "FILE")]
    pub stats: Option<std::path::PathBuf>,
}

impl ProcessArgs {
    /// The services of the run these flags name.
    pub fn services(&self) -> Services {
        Services::new(&resolve_prefix(self.prefix.as_deref()))
    }
}

/// The run's prefix: the flag if given, else the environment, else the default.
pub fn resolve_prefix(flag: Option<&str>) -> String {
    flag.map(str::to_string)
        .or_else(|| std::env::var(PREFIX_ENV).ok().filter(|p| !p.is_empty()))
        .unwrap_or_else(|| DEFAULT_PREFIX.to_string())
}

/// Where iceoryx2 keeps shared memory on Linux.
const SHM_DIR: &str = "/dev/shm";

/// The services of one run.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Services {
    prefix: String,
}

impl Services {
    /// The services under `prefix`.
    pub fn new(prefix: &str) -> Self {
        Self {
            prefix: prefix.to_string(),
        }
    }

    /// The prefix.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// Marker samples, tracker-feed → registration.
    pub fn markers(&self) -> String {
        format!("{}/markers", self.prefix)
    }

    /// Pose estimates, registration → controller.
    pub fn poses(&self) -> String {
        format!("{}/poses", self.prefix)
    }

    /// Joint setpoints, controller → robot (the plant).
    pub fn setpoints(&self) -> String {
        format!("{}/setpoints", self.prefix)
    }

    /// How targets ended, controller → viewers.
    pub fn target_events(&self) -> String {
        format!("{}/target-events", self.prefix)
    }

    /// Targets, anyone → controller.
    pub fn targets(&self) -> String {
        format!("{}/targets", self.prefix)
    }

    /// iceoryx2's file prefix for this run: the service prefix with anything
    /// but letters, digits, `-` and `_` replaced, and a `_` after it, so that
    /// no run's prefix is the start of another's.
    fn file_prefix(&self) -> String {
        self.prefix
            .chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                    c
                } else {
                    '_'
                }
            })
            .chain("_".chars())
            .collect()
    }

    /// The iceoryx2 configuration that isolates this run: its file prefix is
    /// derived from the service prefix.
    pub fn config(&self) -> Result<Config, TransportError> {
        let mut config = Config::default();
        config.global.prefix =
            FileName::new(self.file_prefix().as_bytes()).map_err(fail(|| {
                format!("prefix `{}` as a file prefix", self.prefix)
            }))?;
        Ok(config)
    }

    /// Every file and directory iceoryx2 keeps for this run, in shared memory
    /// (`/dev/shm`) and under its root directory (`/tmp/iceoryx2`: event
    /// sockets, node and service records). Empty once a run has cleaned up.
    pub fn leftovers(&self) -> Vec<std::path::PathBuf> {
        let start = self.file_prefix();
        let ours = |e: &std::fs::DirEntry| e.file_name().to_string_lossy().starts_with(&start);
        let list = |dir: &std::path::Path| -> Vec<std::fs::DirEntry> {
            std::fs::read_dir(dir)
                .map(|d| d.flatten().collect())
                .unwrap_or_default()
        };
        let root = self.root_dir();
        let mut found: Vec<std::path::PathBuf> = Vec::new();
        for dir in [
            std::path::PathBuf::from(SHM_DIR),
            root.clone(),
            root.join("services"),
            root.join("nodes"),
        ] {
            found.extend(list(&dir).iter().filter(|e| ours(e)).map(|e| e.path()));
        }
        // A node's directory is named by its id alone; it is ours when what
        // it holds is.
        for node_dir in list(&root.join("nodes")) {
            if !node_dir.file_type().is_ok_and(|t| t.is_dir()) {
                continue;
            }
            let inside = list(&node_dir.path());
            if !inside.is_empty() && inside.iter().all(&ours) {
                found.extend(inside.iter().map(|e| e.path()));
                found.push(node_dir.path());
            }
        }
        found
    }

    /// Whether a process still has a node of this run alive.
    pub fn has_live_nodes(&self) -> bool {
        let Ok(config) = self.config() else {
            return false;
        };
        let mut alive = false;
        // A listing that fails finds nothing alive to protect.
        let _ = Node::<ipc::Service>::list(&config, |state| {
            alive |= matches!(state, iceoryx2::node::NodeState::Alive(_));
            if alive {
                CallbackProgression::Stop
            } else {
                CallbackProgression::Continue
            }
        });
        alive
    }

    /// Removes what [`Self::leftovers`] finds, once no node of the run is
    /// alive: iceoryx2 removes a service when its last port goes, but not the
    /// node-id counter (`<prefix>_…_node.….global_mgmt`), and a process that
    /// was killed leaves all of its resources. While a node is alive (a
    /// recorder someone attached to the run, say) nothing is removed: its
    /// owner cleans up. Returns how many files and directories were removed.
    pub fn remove_leftovers(&self) -> usize {
        if self.has_live_nodes() {
            return 0;
        }
        let mut removed = 0;
        // Files before the directories that held them.
        let (dirs, files): (Vec<_>, Vec<_>) =
            self.leftovers().into_iter().partition(|p| p.is_dir());
        for p in files.iter().chain(&dirs) {
            let gone = if p.is_dir() {
                std::fs::remove_dir(p)
            } else {
                std::fs::remove_file(p)
            };
            removed += usize::from(gone.is_ok());
        }
        removed
    }

    fn root_dir(&self) -> std::path::PathBuf {
        std::path::PathBuf::from(Config::default().global.root_path().to_string())
    }

    /// A node of this run, named for the process (its name shows in `iox2 node list`).
    pub fn node(&self, name: &str) -> Result<Node<ipc::Service>, TransportError> {
        let config = self.config()?;
        NodeBuilder::new()
            .config(&config)
            .name(&NodeName::new(name).map_err(fail(|| format!("node name `{name}`")))?)
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<ipc::Service>()
            .map_err(fail(|| format!("create node `{name}`")))
            .inspect(|_| self.restrict_global_segment())
    }

    /// iceoryx2 creates every resource of a run readable and writable by its
    /// user only, except the node-id counter (`<prefix>_…_node.….global_mgmt`
    /// in /dev/shm), which it leaves writable by everyone so that other users
    /// can create nodes. A run's processes are one user's, so the counter is
    /// made the user's own too; any other user is kept out of the run.
    fn restrict_global_segment(&self) {
        use std::os::unix::fs::PermissionsExt;
        let Ok(entries) = std::fs::read_dir(SHM_DIR) else {
            return;
        };
        let start = format!("{}_", self.prefix);
        for entry in entries.flatten() {
            let name = entry.file_name();
            let name = name.to_string_lossy();
            if !(name.starts_with(&start) && name.ends_with(".global_mgmt")) {
                continue;
            }
            if let Ok(meta) = entry.metadata() {
                if meta.permissions().mode() & 0o077 != 0 {
                    // Fails harmlessly on a file another user created.
                    let _ = std::fs::set_permissions(
                        entry.path(),
                        std::fs::Permissions::from_mode(0o600),
                    );
                }
            }
        }
    }

    /// Subscribers connected to the service `name` (carrying `T`) right now.
    pub fn subscribers<T>(
        &self,
        node: &Node<ipc::Service>,
        name: &str,
    ) -> Result<usize, TransportError>
    where
        T: Debug + Copy + ZeroCopySend + 'static,
    {
        Ok(open_pubsub::<T>(node, name)?
            .0
            .dynamic_config()
            .number_of_subscribers())
    }

    /// Whether the markers service has at least `markers` subscribers and
    /// the poses service at least `poses`: a feed started then publishes
    /// nothing to nobody.
    pub fn connected(
        &self,
        node: &Node<ipc::Service>,
        markers: usize,
        poses: usize,
    ) -> Result<bool, TransportError> {
        Ok(
            self.subscribers::<MarkerSample>(node, &self.markers())? >= markers
                && self.subscribers::<PoseEstimate>(node, &self.poses())? >= poses,
        )
    }
}

/// Owns a run's prefix for whoever made it (the launcher, the benchmark, a
/// test): when dropped, after the run's processes have ended, it removes
/// what iceoryx2 left of the prefix ([`Services::remove_leftovers`]).
#[derive(Debug)]
pub struct RemoveOnDrop(pub Services);

impl Drop for RemoveOnDrop {
    fn drop(&mut self) {
        self.0.remove_leftovers();
    }
}

type PubSub<T> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>;
type EventService = iceoryx2::service::port_factory::event::PortFactory<ipc::Service>;

fn open_pubsub<T>(
    node: &Node<ipc::Service>,
    name: &str,
) -> Result<(PubSub<T>, EventService), TransportError>
where
    T: Debug + Copy + ZeroCopySend + 'static,
{
    let service_name: ServiceName = name
        .try_into()
        .map_err(fail(|| format!("service name `{name}`")))?;
    let data = node
        .service_builder(&service_name)
        .publish_subscribe::<T>()
        .subscriber_max_buffer_size(SUBSCRIBER_BUFFER)
        .history_size(0)
        .max_subscribers(MAX_SUBSCRIBERS)
        .max_publishers(MAX_PUBLISHERS)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(fail(|| format!("open service `{name}`")))?;
    let event_name = format!("{name}/ready");
    let event_service_name: ServiceName = event_name
        .as_str()
        .try_into()
        .map_err(fail(|| format!("service name `{event_name}`")))?;
    let event = node
        .service_builder(&event_service_name)
        .event()
        .max_notifiers(MAX_PUBLISHERS * 2)
        .max_listeners(MAX_SUBSCRIBERS * 2)
        .open_or_create()
        .map_err(fail(|| format!("open event service `{event_name}`")))?;
    Ok((data, event))
}

/// The sending end of a service: a publisher and its notifier.
pub struct Outbox<T: Debug + Copy + ZeroCopySend + 'static> {
    service: PubSub<T>,
    publisher: Publisher<ipc::Service, T, ()>,
    notifier: Notifier<ipc::Service>,
    name: String,
}

impl<T: Debug + Copy + ZeroCopySend + 'static> Outbox<T> {
    /// Opens (or creates) the service `name` for sending.
    pub fn open(node: &Node<ipc::Service>, name: &str) -> Result<Self, TransportError> {
        let (data, event) = open_pubsub::<T>(node, name)?;
        Ok(Self {
            publisher: data
                .publisher_builder()
                .backpressure_strategy(BackpressureStrategy::DiscardData)
                .create()
                .map_err(fail(|| format!("create publisher on `{name}`")))?,
            notifier: event
                .notifier_builder()
                .create()
                .map_err(fail(|| format!("create notifier on `{name}`")))?,
            service: data,
            name: name.to_string(),
        })
    }

    /// Subscribers currently connected to the service.
    pub fn subscribers(&self) -> usize {
        self.service.dynamic_config().number_of_subscribers()
    }

    /// Sends a copy of `value` to every subscriber and wakes the ones that block.
    /// Returns how many subscribers it reached.
    pub fn send(&self, value: T) -> Result<usize, TransportError> {
        let sample = self
            .publisher
            .loan_uninit()
            .map_err(fail(|| format!("loan a sample on `{}`", self.name)))?;
        let reached = sample
            .write_payload(value)
            .send()
            .map_err(fail(|| format!("send on `{}`", self.name)))?;
        self.notifier
            .notify()
            .map_err(fail(|| format!("notify on `{}`", self.name)))?;
        Ok(reached)
    }
}

/// How a blocking [`Inbox::wait`] sleeps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum BlockingWait {
    /// select(2) on the listener's socket, then drain its wake-ups without
    /// blocking: three system calls per wake-up, a timeout precise to µs.
    #[default]
    Select,
    /// The listener's own `timed_wait`: it sets `SO_RCVTIMEO` (rounded to the
    /// 4 ms tick) and switches the socket between blocking and non-blocking
    /// on every call. Kept to measure against (`guidance bench`).
    ListenerTimedWait,
}

/// The receiving end of a service: a subscriber and its listener.
pub struct Inbox<T: Debug + Copy + ZeroCopySend + 'static> {
    blocking: BlockingWait,
    /// Reused by every blocking wait (so that waiting allocates nothing).
    wait_set: FileDescriptorSet,
    service: PubSub<T>,
    subscriber: Subscriber<ipc::Service, T, ()>,
    /// None for an inbox that only polls: without a listener, a publisher's
    /// notify has no one to wake and costs no system call.
    listener: Option<Listener<ipc::Service>>,
    name: String,
    /// The publisher of the last sample received, and how many times it
    /// changed (a restarted upstream process is a new publisher).
    origin: std::cell::Cell<Option<u128>>,
    new_publishers: std::cell::Cell<u64>,
}

/// Why a wait ended without input.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WaitOutcome {
    /// Something may have arrived: drain the inbox.
    Ready,
    /// The timeout passed.
    TimedOut,
    /// SIGINT or SIGTERM: shut down.
    Terminate,
}

impl<T: Debug + Copy + ZeroCopySend + 'static> Inbox<T> {
    /// Opens (or creates) the service `name` for receiving, able to block.
    pub fn open(node: &Node<ipc::Service>, name: &str) -> Result<Self, TransportError> {
        Self::open_for(node, name, WaitMode::Block)
    }

    /// Opens the service `name` for a consumer that waits as `mode` says. A
    /// spinning consumer gets no listener: nobody need wake it, and a
    /// publisher with no listener to notify makes no system call, which
    /// matters at a few µs per hop.
    pub fn open_for(
        node: &Node<ipc::Service>,
        name: &str,
        mode: WaitMode,
    ) -> Result<Self, TransportError> {
        let (data, event) = open_pubsub::<T>(node, name)?;
        let listener = match mode {
            WaitMode::Block => Some(
                event
                    .listener_builder()
                    .create()
                    .map_err(fail(|| format!("create listener on `{name}`")))?,
            ),
            WaitMode::Spin => None,
        };
        Ok(Self {
            subscriber: data
                .subscriber_builder()
                .buffer_size(SUBSCRIBER_BUFFER)
                .create()
                .map_err(fail(|| format!("create subscriber on `{name}`")))?,
            listener,
            service: data,
            blocking: BlockingWait::default(),
            wait_set: FileDescriptorSet::new(),
            name: name.to_string(),
            origin: std::cell::Cell::new(None),
            new_publishers: std::cell::Cell::new(0),
        })
    }

    /// The same inbox, sleeping as `blocking` says when it blocks.
    pub fn with_blocking_wait(mut self, blocking: BlockingWait) -> Self {
        self.blocking = blocking;
        self
    }

    /// Publishers currently attached to the service (0 once the upstream
    /// process has gone and its port was removed).
    pub fn publishers(&self) -> usize {
        self.service.dynamic_config().number_of_publishers()
    }

    /// The next sample, oldest first, if one is waiting.
    pub fn try_receive(&self) -> Result<Option<T>, TransportError> {
        let sample = self
            .subscriber
            .receive()
            .map_err(fail(|| format!("receive on `{}`", self.name)))?;
        Ok(sample.map(|s| {
            let origin = s.origin().value();
            if self
                .origin
                .replace(Some(origin))
                .is_some_and(|o| o != origin)
            {
                self.new_publishers.set(self.new_publishers.get() + 1);
            }
            *s.payload()
        }))
    }

    /// How many times, since the last call, a sample came from a publisher
    /// other than the one before: an upstream process that was restarted,
    /// whose sequence numbers start again.
    pub fn take_new_publishers(&self) -> u64 {
        self.new_publishers.replace(0)
    }

    /// Waits for input as `mode` says, at most `timeout`. Blocking sleeps on
    /// the service's event; spinning polls the subscriber. Either way a
    /// termination signal ends the wait.
    pub fn wait(
        &self,
        node: &Node<ipc::Service>,
        mode: WaitMode,
        timeout: Duration,
    ) -> Result<WaitOutcome, TransportError> {
        if terminating(node) {
            return Ok(WaitOutcome::Terminate);
        }
        match mode {
            WaitMode::Block if self.blocking == BlockingWait::ListenerTimedWait => {
                let listener = self.listener()?;
                if self.has_samples()? {
                    listener
                        .try_wait(|_| {})
                        .map_err(fail(|| format!("listen on `{}`", self.name)))?;
                    return Ok(WaitOutcome::Ready);
                }
                let woken = match listener.timed_wait(|_| {}, timeout) {
                    Ok(n) => n,
                    Err(ListenerWaitError::InterruptSignal) => {
                        return Ok(if terminating(node) {
                            WaitOutcome::Terminate
                        } else {
                            WaitOutcome::TimedOut
                        });
                    }
                    Err(e) => return Err(fail(|| format!("wait on `{}`", self.name))(e)),
                };
                if terminating(node) {
                    return Ok(WaitOutcome::Terminate);
                }
                Ok(if woken > 0 || self.has_samples()? {
                    WaitOutcome::Ready
                } else {
                    WaitOutcome::TimedOut
                })
            }
            WaitMode::Block => {
                let listener = self.listener()?;
                if !self.has_samples()? {
                    // select(2) on the listener's socket, then drain its
                    // wake-ups without blocking. The listener's own timed
                    // wait would set a socket timeout (rounded to the 4 ms
                    // tick) and switch the socket between blocking and
                    // non-blocking on every call: six system calls per
                    // wake-up instead of three.
                    let guard = self
                        .wait_set
                        .add(listener)
                        .map_err(fail(|| format!("wait on `{}`", self.name)))?;
                    let waited = self.wait_set.timed_wait(timeout, FileEvent::Read, |_| {});
                    drop(guard);
                    match waited {
                        Ok(_) => {}
                        // A signal interrupts the wait; a termination request ends it.
                        Err(FileDescriptorSetWaitError::Interrupt) => {
                            return Ok(if terminating(node) {
                                WaitOutcome::Terminate
                            } else {
                                WaitOutcome::TimedOut
                            });
                        }
                        Err(e) => return Err(fail(|| format!("wait on `{}`", self.name))(e)),
                    }
                }
                // Consume the wake-ups that announced what is there.
                listener
                    .try_wait(|_| {})
                    .map_err(fail(|| format!("listen on `{}`", self.name)))?;
                if terminating(node) {
                    return Ok(WaitOutcome::Terminate);
                }
                Ok(if self.has_samples()? {
                    WaitOutcome::Ready
                } else {
                    WaitOutcome::TimedOut
                })
            }
            WaitMode::Spin => spin_until(node, timeout, || self.has_samples()),
        }
    }

    /// Waits for input on this inbox or on `also`, at most `timeout`: one
    /// select(2) on both listeners when blocking (both inboxes opened to
    /// block), polling both when spinning. For a consumer of two streams
    /// that must see each as it comes.
    pub fn wait_either<U: Debug + Copy + ZeroCopySend + 'static>(
        &self,
        also: &Inbox<U>,
        node: &Node<ipc::Service>,
        mode: WaitMode,
        timeout: Duration,
    ) -> Result<WaitOutcome, TransportError> {
        if terminating(node) {
            return Ok(WaitOutcome::Terminate);
        }
        let ready =
            || -> Result<bool, TransportError> { Ok(self.has_samples()? || also.has_samples()?) };
        match mode {
            WaitMode::Block => {
                let (mine, theirs) = (self.listener()?, also.listener()?);
                if !ready()? {
                    let guards = (
                        self.wait_set
                            .add(mine)
                            .map_err(fail(|| format!("wait on `{}`", self.name)))?,
                        self.wait_set
                            .add(theirs)
                            .map_err(fail(|| format!("wait on `{}`", also.name)))?,
                    );
                    let waited = self.wait_set.timed_wait(timeout, FileEvent::Read, |_| {});
                    drop(guards);
                    match waited {
                        Ok(_) | Err(FileDescriptorSetWaitError::Interrupt) => {}
                        Err(e) => return Err(fail(|| format!("wait on `{}`", self.name))(e)),
                    }
                }
                for (listener, name) in [(mine, &self.name), (theirs, &also.name)] {
                    listener
                        .try_wait(|_| {})
                        .map_err(fail(|| format!("listen on `{name}`")))?;
                }
            }
            WaitMode::Spin => return spin_until(node, timeout, ready),
        }
        if terminating(node) {
            return Ok(WaitOutcome::Terminate);
        }
        Ok(if ready()? {
            WaitOutcome::Ready
        } else {
            WaitOutcome::TimedOut
        })
    }

    fn listener(&self) -> Result<&Listener<ipc::Service>, TransportError> {
        self.listener.as_ref().ok_or_else(|| TransportError {
            what: format!("block on `{}`", self.name),
            detail: "this inbox was opened for polling and has no listener".into(),
        })
    }

    fn has_samples(&self) -> Result<bool, TransportError> {
        self.subscriber
            .has_samples()
            .map_err(fail(|| format!("poll `{}`", self.name)))
    }
}

/// Polls `ready` until it says yes, `timeout` passes or a stop is requested
/// (the clock and the stop flag are read every 1024 polls, not every one).
fn spin_until(
    node: &Node<ipc::Service>,
    timeout: Duration,
    ready: impl Fn() -> Result<bool, TransportError>,
) -> Result<WaitOutcome, TransportError> {
    let start = std::time::Instant::now();
    let mut polls = 0u32;
    loop {
        if ready()? {
            return Ok(WaitOutcome::Ready);
        }
        polls = polls.wrapping_add(1);
        if polls % 1024 == 0 {
            if terminating(node) {
                return Ok(WaitOutcome::Terminate);
            }
            if start.elapsed() >= timeout {
                return Ok(WaitOutcome::TimedOut);
            }
        }
        std::hint::spin_loop();
    }
}

/// Whether SIGINT or SIGTERM asked this process to stop (the flag is
/// consumed: it answers true once per signal, as `Node::wait` does).
///
/// This reads the flag iceoryx2's signal handler sets instead of calling
/// `node.wait(0)`, which costs a `nanosleep` system call on every wait.
pub fn terminating(node: &Node<ipc::Service>) -> bool {
    node.signal_handling_mode() == SignalHandlingMode::HandleTerminationRequests
        && iceoryx2_bb_posix::signal::SignalHandler::termination_requested()
}
