//! Service names and the iceoryx2 setup, owned here so every process opens
//! the same services with the same settings (design §6).
//!
//! A run is isolated by its *prefix* (default `needle-bridge`, or `--prefix`,
//! or `NEEDLE_BRIDGE_PREFIX`): service names live under it, and it also becomes
//! iceoryx2's own file prefix, so two runs on one machine share nothing, not
//! even the node registry.
//!
//! Each publish–subscribe service has a companion event service. A publisher
//! ([`Outbox`]) notifies it after every send, so a consumer that blocks sleeps
//! on an iceoryx2 event, never in a sleep loop; a consumer that spins only
//! polls. Subscribers copy each payload out at once (they are at most a few
//! hundred bytes), so no sample stays borrowed.
//!
//! This is the iceoryx2 side of the transport seam ([`crate::link`]): an
//! [`IoxLink`] opens a consumer's sinks and sources and hands over its waker.
//! Everything is generic over the iceoryx2 service type, so the same ports
//! run on the default (`ipc::Service`, whose event is a Unix datagram socket
//! with a file descriptor) and on [`semaphore::Service`], whose event is a
//! futex in shared memory.

use std::fmt::Debug;
use std::rc::Rc;
use std::time::Duration;

use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::Service;
use iceoryx2_bb_posix::file_descriptor_set::{
    FileDescriptorSet, FileDescriptorSetWaitError, FileEvent,
};

use crate::alarm::WakeAlarm;
use crate::error::{TransportError, fail};
pub use crate::link::WaitMode;
use crate::link::{Inputs, LinkError, Sink, Source, Waiter};
use shared_types::clock::monotonic_ns;
use shared_types::wire::{JointState, MarkerSample, PoseEstimate};

/// The stats file of `--stats` could not be written.
#[derive(Debug, thiserror::Error)]
#[error("cannot write stats to {}: {io}", path.display())]
pub struct StatsWriteError {
    /// The file.
    pub path: std::path::PathBuf,
    /// Why (in the message, not a separate source: it would print twice).
    pub io: std::io::Error,
}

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

/// The flags every process shares.
#[derive(Debug, Clone, clap::Args)]
pub struct ProcessArgs {
    /// Service prefix that isolates this run [default: $NEEDLE_BRIDGE_PREFIX, else `needle-bridge`].
    #[arg(long, value_name = "PREFIX")]
    pub prefix: Option<String>,
    /// How to wait for input: on an iceoryx2 event, busy-polling, or
    /// adaptively (sleep until just before the next sample is due, spin
    /// briefly, then block).
    #[arg(long, value_enum, default_value_t = WaitMode::Block)]
    pub wait: WaitMode,
    /// Write latency histograms and sample counts here (JSON) at exit.
    #[arg(long, value_name = "FILE")]
    pub stats: Option<std::path::PathBuf>,
    /// Pin the process to this CPU (as `guidance run --placement` decides).
    #[arg(long, value_name = "CPU")]
    pub cpu: Option<usize>,
    /// Run under SCHED_FIFO at this priority, where the system permits it.
    #[arg(long, value_name = "PRIORITY", value_parser = clap::value_parser!(u8).range(1..=99))]
    pub fifo_priority: Option<u8>,
}

impl ProcessArgs {
    /// Applies `--cpu` and `--fifo-priority` to the calling thread; call it
    /// before starting threads, which inherit it.
    pub fn place(&self) -> Result<crate::placement::Applied, crate::placement::PlacementError> {
        crate::placement::apply(crate::placement::ProcessPlacement {
            cpu: self.cpu,
            fifo_priority: self.fifo_priority,
        })
    }

    /// The services of the run these flags name.
    pub fn services(&self) -> Services {
        Services::new(&resolve_prefix(self.prefix.as_deref()))
    }

    /// Writes `stats` where `--stats` says, if it does.
    pub fn write_stats(
        &self,
        stats: &shared_types::stats::ProcessStats,
    ) -> Result<(), StatsWriteError> {
        match &self.stats {
            Some(path) => stats.write(path).map_err(|io| StatsWriteError {
                path: path.clone(),
                io,
            }),
            None => Ok(()),
        }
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

    /// Joint states (the drives' encoders), tracker-feed → controller.
    pub fn joint_states(&self) -> String {
        format!("{}/joint-states", self.prefix)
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

    /// The drives' state (ready, not ready, a fault), controller → the
    /// navigation's bridge and the launcher.
    pub fn drive_events(&self) -> String {
        format!("{}/drive-events", self.prefix)
    }

    /// Navigation commands (targets, stop, emergency), the OpenIGTLink
    /// bridge → controller.
    pub fn navigation(&self) -> String {
        format!("{}/navigation", self.prefix)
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
        let _ = Node::<Events>::list(&config, |state| {
            alive |= match state {
                iceoryx2::node::NodeState::Alive(view) => {
                    owner_runs(iceoryx2::node::NodeView::id(&view))
                }
                _ => false,
            };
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
    pub fn node(&self, name: &str) -> Result<Node<Events>, TransportError> {
        self.node_of::<Events>(name)
    }

    /// A node of this run on the iceoryx2 service type `S`.
    pub fn node_of<S: Service>(&self, name: &str) -> Result<Node<S>, TransportError> {
        let config = self.config()?;
        NodeBuilder::new()
            .config(&config)
            .name(&NodeName::new(name).map_err(fail(|| format!("node name `{name}`")))?)
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<S>()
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
    pub fn subscribers<T>(&self, node: &Node<Events>, name: &str) -> Result<usize, TransportError>
    where
        T: Debug + Copy + ZeroCopySend + 'static,
    {
        Ok(open_pubsub::<T, Events>(node, name)?
            .0
            .dynamic_config()
            .number_of_subscribers())
    }

    /// Whether the markers service has at least `markers` subscribers, the
    /// poses service at least `poses` and the joint states `joint_states`: a
    /// feed started then publishes nothing to nobody.
    pub fn connected(
        &self,
        node: &Node<Events>,
        markers: usize,
        poses: usize,
        joint_states: usize,
    ) -> Result<bool, TransportError> {
        Ok(
            self.subscribers::<MarkerSample>(node, &self.markers())? >= markers
                && self.subscribers::<PoseEstimate>(node, &self.poses())? >= poses
                && self.subscribers::<JointState>(node, &self.joint_states())? >= joint_states,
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

/// How the consumers of an iceoryx2 service type are woken.
///
/// With `ipc::Service` each stream has its event service, and a consumer of
/// several streams selects on their listeners' file descriptors. The
/// semaphore event has no file descriptor, so a consumer has one *doorbell*
/// (`doorbell/<id>`, an event service of its own) and announces each stream
/// it wakes on as a service `<stream>/rings/<id>`; each publisher of the
/// stream finds the announcements when its subscribers change and rings the
/// doorbells with every sample.
pub trait WakeStyle: Service + 'static {
    /// Whether consumers are woken through doorbells.
    const DOORBELL: bool;
}

impl WakeStyle for ipc::Service {
    const DOORBELL: bool = false;
}

impl WakeStyle for semaphore::Service {
    const DOORBELL: bool = true;
}

/// The service type of the run's processes: the semaphore event (one futex
/// a wake-up) measured lower in latency and CPU than the Unix datagram
/// socket (BENCHMARKS.md).
pub type Events = semaphore::Service;

/// Whether the process that made node `id` still runs. iceoryx2 tells a
/// node alive by a lock on its monitor file, and it opens that file without
/// close-on-exec, so the children a launcher spawns hold their launcher's
/// lock too. A launcher killed by SIGKILL is a zombie until its parent
/// reaps it, and its node stays "alive" through its children until the
/// last of them has gone, after its own sweep (seen beside two busy
/// threads: a killed run left its launcher's 31 files every time). So a
/// node whose maker is gone or a zombie is not alive; one whose maker
/// cannot be told counts as running.
fn owner_runs(id: &iceoryx2::identifiers::UniqueNodeId) -> bool {
    id.pid::<Events>()
        .map_or(true, |pid| process_runs(pid.value()))
}

/// Whether process `pid` runs: it exists and is not a zombie.
fn process_runs(pid: i32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Err(e) => e.kind() != std::io::ErrorKind::NotFound,
        // `pid (comm) state …`: the name may hold a parenthesis itself.
        Ok(stat) => !stat
            .rsplit_once(')')
            .is_some_and(|(_, rest)| rest.trim_start().starts_with(['Z', 'X'])),
    }
}

fn doorbell_name(id: &str) -> String {
    format!("doorbell/{id}")
}

fn rings_prefix(stream: &str) -> String {
    format!("{stream}/rings/")
}

/// What begins the doorbell id of a consumer off the control path (a
/// viewers' bridge): publishers ring those doorbells last.
const OFF_PATH_DOORBELL: &str = "view-";

/// A process-unique id for a consumer's doorbell; `off_path` for a
/// consumer the control path does not wait on.
fn doorbell_id(off_path: bool) -> String {
    use std::sync::atomic::{AtomicU64, Ordering};
    static N: AtomicU64 = AtomicU64::new(0);
    format!(
        "{}{}-{}",
        if off_path { OFF_PATH_DOORBELL } else { "" },
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    )
}

fn open_event<S: Service>(
    node: &Node<S>,
    name: &str,
    create: bool,
) -> Result<EventService<S>, TransportError> {
    let service_name: ServiceName = name
        .try_into()
        .map_err(fail(|| format!("service name `{name}`")))?;
    let builder = node
        .service_builder(&service_name)
        .event()
        .max_notifiers(DOORBELL_NOTIFIERS)
        .max_listeners(MAX_SUBSCRIBERS * 2);
    if create {
        builder
            .open_or_create()
            .map_err(fail(|| format!("open event service `{name}`")))
    } else {
        builder
            .open()
            .map_err(fail(|| format!("open event service `{name}`")))
    }
}

/// Notifiers a doorbell admits: the publishers of every stream its consumer
/// wakes on, and the consumer's ticker.
const DOORBELL_NOTIFIERS: usize = 16;

/// A consumer's doorbell, as a publisher holds it.
struct Doorbell<S: Service> {
    id: String,
    service: EventService<S>,
    notifier: Notifier<S>,
}

type PubSub<T, S> = iceoryx2::service::port_factory::publish_subscribe::PortFactory<S, T, ()>;
type EventService<S> = iceoryx2::service::port_factory::event::PortFactory<S>;

fn open_pubsub<T, S>(
    node: &Node<S>,
    name: &str,
) -> Result<(PubSub<T, S>, EventService<S>), TransportError>
where
    T: Debug + Copy + ZeroCopySend + 'static,
    S: Service,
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
pub struct Outbox<T: Debug + Copy + ZeroCopySend + 'static, S: Service = Events> {
    service: PubSub<T, S>,
    /// Taken when the outbox goes, before its last notify.
    publisher: Option<Publisher<S, T, ()>>,
    notifier: Notifier<S>,
    name: String,
    /// The doorbells of this stream's consumers, and what they were found
    /// with: the node (to open them), the subscriber count (a change means
    /// a consumer came or went).
    doorbells: Vec<Doorbell<S>>,
    node: Rc<Node<S>>,
    known_subscribers: usize,
}

impl<T: Debug + Copy + ZeroCopySend + 'static, S: Service> Drop for Outbox<T, S> {
    /// The publisher leaves, then a last notify wakes whoever blocks, so a
    /// consumer asleep without a timeout (the semaphore event's blocking
    /// wait) finds it gone.
    fn drop(&mut self) {
        drop(self.publisher.take());
        let _ = self.notifier.notify();
        for d in &self.doorbells {
            let _ = d.notifier.notify();
        }
    }
}

impl<T: Debug + Copy + ZeroCopySend + 'static, S: Service + 'static> Outbox<T, S> {
    /// Opens (or creates) the service `name` for sending, on `node` (which
    /// it keeps, to open its consumers' doorbells).
    pub fn open(node: &Rc<Node<S>>, name: &str) -> Result<Self, TransportError> {
        let (data, event) = open_pubsub::<T, S>(node, name)?;
        Ok(Self {
            publisher: Some(
                data.publisher_builder()
                    .backpressure_strategy(BackpressureStrategy::DiscardData)
                    .create()
                    .map_err(fail(|| format!("create publisher on `{name}`")))?,
            ),
            notifier: event
                .notifier_builder()
                .create()
                .map_err(fail(|| format!("create notifier on `{name}`")))?,
            service: data,
            name: name.to_string(),
            doorbells: Vec::new(),
            node: node.clone(),
            known_subscribers: usize::MAX,
        })
    }

    /// Subscribers currently connected to the service.
    pub fn subscribers(&self) -> usize {
        self.service.dynamic_config().number_of_subscribers()
    }

    /// Looks for the doorbells of this stream's consumers again: the ones
    /// announced as `<stream>/rings/<id>` are opened, the ones nobody
    /// listens to any more dropped. Done when the subscriber count changes
    /// or a doorbell has lost its consumer; a consumer announces itself
    /// before it subscribes, so none is missed.
    fn refresh_doorbells(&mut self, subscribers: usize) {
        self.known_subscribers = subscribers;
        self.doorbells
            .retain(|d| d.service.dynamic_config().number_of_listeners() > 0);
        let prefix = rings_prefix(&self.name);
        let mut announced: Vec<String> = Vec::new();
        let _ = S::list(self.node.config(), |details| {
            if let Some(id) = details.static_details.name().as_str().strip_prefix(&prefix) {
                announced.push(id.to_string());
            }
            CallbackProgression::Continue
        });
        let node = self.node.clone();
        for id in announced {
            if self.doorbells.iter().any(|d| d.id == id) {
                continue;
            }
            // A consumer that has just gone leaves nothing to open: skip it.
            let Ok(service) = open_event(&node, &doorbell_name(&id), false) else {
                continue;
            };
            let Ok(notifier) = service.notifier_builder().create() else {
                continue;
            };
            self.doorbells.push(Doorbell {
                id,
                service,
                notifier,
            });
        }
        // The control path's consumers first: a viewers' bridge rung before
        // them put its wake-up (a futex wake, an IPI to its CPU) on the
        // sample's path (BENCHMARKS.md, the cost as the work grows).
        self.doorbells
            .sort_by_key(|d| d.id.starts_with(OFF_PATH_DOORBELL));
    }

    /// Sends a copy of `value` to every subscriber and wakes the ones that block.
    /// Returns how many subscribers it reached.
    pub fn send(&mut self, value: T) -> Result<usize, TransportError> {
        // A consumer that died and was cleaned up, and another that came,
        // between two sends (a feed killed and restarted while nothing was
        // sent) leave the count as it was; the dead one's doorbell has no
        // listener any more, and says so.
        let subscribers = self.subscribers();
        let lost_one = self
            .doorbells
            .iter()
            .any(|d| d.service.dynamic_config().number_of_listeners() == 0);
        if subscribers != self.known_subscribers || lost_one {
            self.refresh_doorbells(subscribers);
        }
        let publisher = self.publisher.as_ref().ok_or_else(|| TransportError {
            what: format!("send on `{}`", self.name),
            detail: "the publisher has gone".into(),
        })?;
        let sample = publisher
            .loan_uninit()
            .map_err(fail(|| format!("loan a sample on `{}`", self.name)))?;
        let reached = sample
            .write_payload(value)
            .send()
            .map_err(fail(|| format!("send on `{}`", self.name)))?;
        // The doorbells first: they wake the pipeline's consumers, and on one
        // core a woken consumer of higher priority runs at once, so whatever
        // comes after its ring is off the sample's path. The stream's own
        // event (for consumers that listen on it, not through a doorbell)
        // comes after.
        for d in &self.doorbells {
            // A doorbell whose consumer has gone fails; the next refresh
            // drops it.
            let _ = d.notifier.notify();
        }
        self.notifier
            .notify()
            .map_err(fail(|| format!("notify on `{}`", self.name)))?;
        Ok(reached)
    }
}

impl<T: Debug + Copy + ZeroCopySend + 'static, S: Service + 'static> Sink<T> for Outbox<T, S> {
    fn send(&mut self, value: T) -> Result<usize, LinkError> {
        Ok(Outbox::send(self, value)?)
    }

    fn subscribers(&mut self) -> usize {
        Outbox::subscribers(self)
    }
}

/// How a blocking wait on iceoryx2 events sleeps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum BlockingWait {
    /// select(2) on the listeners' sockets, then drain their wake-ups without
    /// blocking: three system calls per wake-up, a timeout precise to µs, any
    /// number of inputs. Needs events with a file descriptor (`ipc::Service`).
    #[default]
    Select,
    /// The listener's own `timed_wait`. On `ipc::Service` it sets
    /// `SO_RCVTIMEO` (rounded to the 4 ms tick) and switches the socket
    /// between blocking and non-blocking on every call; it is kept to measure
    /// against (`guidance bench`). One input only.
    ListenerTimedWait,
    /// The listener's `blocking_wait`, for events without a file descriptor
    /// ([`semaphore::Service`]): one futex wait, which only a notification
    /// ends (the timeout is not kept). One input only.
    ListenerBlocking,
}

/// The receiving end of a service: a subscriber and, for a consumer that
/// sleeps, its listener.
pub struct Inbox<T: Debug + Copy + ZeroCopySend + 'static, S: Service = Events> {
    service: PubSub<T, S>,
    subscriber: Subscriber<S, T, ()>,
    /// None for an inbox that only polls: without a listener, a publisher's
    /// notify has no one to wake and costs no system call.
    listener: Option<Listener<S>>,
    name: String,
    /// The publisher of the last sample received, and how many times it
    /// changed (a restarted upstream process is a new publisher).
    origin: std::cell::Cell<Option<u128>>,
    new_publishers: std::cell::Cell<u64>,
    /// A sample has arrived, so a publisher count of 0 means it has gone.
    seen_publisher: std::cell::Cell<bool>,
}

impl<T: Debug + Copy + ZeroCopySend + 'static, S: Service> Inbox<T, S> {
    /// Opens (or creates) the service `name` for a consumer that sleeps on
    /// its event (`listen`) or only polls it.
    pub fn open(node: &Node<S>, name: &str, listen: bool) -> Result<Self, TransportError> {
        let (data, event) = open_pubsub::<T, S>(node, name)?;
        let listener = if listen {
            Some(
                event
                    .listener_builder()
                    .create()
                    .map_err(fail(|| format!("create listener on `{name}`")))?,
            )
        } else {
            None
        };
        Ok(Self {
            subscriber: data
                .subscriber_builder()
                .buffer_size(SUBSCRIBER_BUFFER)
                .create()
                .map_err(fail(|| format!("create subscriber on `{name}`")))?,
            listener,
            service: data,
            name: name.to_string(),
            origin: std::cell::Cell::new(None),
            new_publishers: std::cell::Cell::new(0),
            seen_publisher: std::cell::Cell::new(false),
        })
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
            self.seen_publisher.set(true);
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

    /// Whether a sample is waiting.
    pub fn has_samples(&self) -> Result<bool, TransportError> {
        self.subscriber
            .has_samples()
            .map_err(fail(|| format!("poll `{}`", self.name)))
    }
}

/// One input of a consumer's waker, whatever it carries.
trait Input<S: Service> {
    fn pending(&self) -> Result<bool, TransportError>;
    fn listener(&self) -> Option<&Listener<S>>;
    fn name(&self) -> &str;
    fn gone(&self) -> bool;
}

impl<T: Debug + Copy + ZeroCopySend + 'static, S: Service> Input<S> for Inbox<T, S> {
    fn pending(&self) -> Result<bool, TransportError> {
        self.has_samples()
    }
    fn listener(&self) -> Option<&Listener<S>> {
        self.listener.as_ref()
    }
    fn name(&self) -> &str {
        &self.name
    }
    fn gone(&self) -> bool {
        self.seen_publisher.get() && self.publishers() == 0
    }
}

/// The most sources one consumer's waker watches.
pub const MAX_INPUTS: usize = 4;

/// A subscription of a consumer: its samples, shared with the waker that
/// watches it.
pub struct IoxSource<T: Debug + Copy + ZeroCopySend + 'static, S: Service = Events> {
    inbox: Rc<Inbox<T, S>>,
}

impl<T: Debug + Copy + ZeroCopySend + 'static, S: Service> IoxSource<T, S> {
    /// Publishers currently attached to the service.
    pub fn publishers(&self) -> usize {
        self.inbox.publishers()
    }
}

impl<T: Debug + Copy + ZeroCopySend + 'static, S: Service> Source<T> for IoxSource<T, S> {
    fn try_receive(&mut self) -> Result<Option<T>, LinkError> {
        Ok(self.inbox.try_receive()?)
    }

    fn take_new_publishers(&mut self) -> u64 {
        self.inbox.take_new_publishers()
    }

    fn publishers(&mut self) -> Option<usize> {
        Some(self.inbox.publishers())
    }
}

/// A consumer's own doorbell: the event service its publishers ring, its
/// listener, and the announcements of the streams it wakes on.
struct OwnDoorbell<S: Service> {
    id: String,
    _service: EventService<S>,
    listener: Listener<S>,
    /// `<stream>/rings/<id>`, kept open as long as the consumer lives.
    rings: Vec<EventService<S>>,
}

/// Rings a consumer's doorbell every [`TICK`] from a thread of its own, so
/// that a wait with no timeout of its own (the semaphore's blocking wait)
/// still returns to look at the clock: stale input, holds, timeouts.
struct Ticker {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

/// How often a doorbell consumer's ticker rings: the precision of its
/// timeouts (stale input is noticed within this of its timeout).
pub const TICK: Duration = Duration::from_millis(20);

impl Ticker {
    fn start<S: Service + 'static>(config: Config, doorbell: String) -> Self {
        use std::sync::atomic::{AtomicBool, Ordering};
        let stop = std::sync::Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::spawn(move || {
            let Ok(node) = NodeBuilder::new()
                .config(&config)
                .signal_handling_mode(SignalHandlingMode::Disabled)
                .create::<S>()
            else {
                return;
            };
            let Ok(service) = open_event(&node, &doorbell, false) else {
                return;
            };
            let Ok(notifier) = service.notifier_builder().create() else {
                return;
            };
            while !flag.load(Ordering::Relaxed) {
                std::thread::sleep(TICK);
                let _ = notifier.notify();
            }
        });
        Self {
            stop,
            thread: Some(thread),
        }
    }
}

impl Drop for Ticker {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn any_pending<S: Service>(inputs: &[Rc<dyn Input<S>>]) -> Result<bool, LinkError> {
    for input in inputs {
        if input.pending()? {
            return Ok(true);
        }
    }
    Ok(false)
}

/// The inputs of one consumer, as its waker watches them.
pub struct IoxInputs<S: Service = Events> {
    inputs: Vec<Rc<dyn Input<S>>>,
    /// Reused by every select(2) (so that waiting allocates nothing).
    wait_set: FileDescriptorSet,
    blocking: BlockingWait,
    /// The consumer's doorbell, where consumers are woken that way.
    doorbell: Option<OwnDoorbell<S>>,
    /// Declared after the doorbell: dropped (and joined) first.
    ticker: Option<Ticker>,
    /// Ends the adaptive wait's sleep on the doorbell at its deadline, made
    /// by the thread that first sleeps (the loop's); None until then, or
    /// where the system refused one (the sleep then does not listen).
    alarm: Option<Result<WakeAlarm, ()>>,
}

impl<S: Service> IoxInputs<S> {
    fn drain_wakeups(&self) -> Result<(), TransportError> {
        if let Some(d) = &self.doorbell {
            d.listener
                .try_wait(|_| {})
                .map_err(fail(|| format!("listen on `{}`", doorbell_name(&d.id))))?;
        }
        for input in &self.inputs {
            if let Some(l) = input.listener() {
                l.try_wait(|_| {})
                    .map_err(fail(|| format!("listen on `{}`", input.name())))?;
            }
        }
        Ok(())
    }

    fn single_listener(&self, what: &str) -> Result<&Listener<S>, LinkError> {
        match self.inputs.as_slice() {
            [one] => one.listener().ok_or_else(|| {
                LinkError::Unsupported(format!("`{}` was opened without a listener", one.name()))
            }),
            _ => Err(LinkError::Unsupported(format!(
                "{what} wakes on one input; this consumer has {}",
                self.inputs.len()
            ))),
        }
    }

    fn listener_timed_wait(&self, timeout: Duration) -> Result<(), LinkError> {
        let l = self.single_listener("the listener's own timed wait")?;
        match l.timed_wait(|_| {}, timeout) {
            Ok(_) | Err(ListenerWaitError::InterruptSignal) => Ok(()),
            Err(e) => Err(fail(|| "listener timed wait".to_string())(e).into()),
        }
    }

    fn listener_blocking(&self) -> Result<(), LinkError> {
        let l = self.single_listener("a blocking semaphore wait")?;
        match l.blocking_wait(|_| {}) {
            Ok(_) | Err(ListenerWaitError::InterruptSignal) => Ok(()),
            Err(e) => Err(fail(|| "listener blocking wait".to_string())(e).into()),
        }
    }
}

impl<S: Service> IoxInputs<S> {
    fn any_pending(&self) -> Result<bool, LinkError> {
        any_pending(&self.inputs)
    }

    fn all_gone(&self) -> bool {
        !self.inputs.is_empty() && self.inputs.iter().all(|i| i.gone())
    }
}

impl Inputs for IoxInputs<ipc::Service> {
    fn pending(&mut self) -> Result<bool, LinkError> {
        self.any_pending()
    }

    fn drain(&mut self) -> Result<(), LinkError> {
        Ok(self.drain_wakeups()?)
    }

    fn gone(&mut self) -> bool {
        self.all_gone()
    }

    fn block(&mut self, timeout: Duration) -> Result<(), LinkError> {
        match self.blocking {
            BlockingWait::ListenerTimedWait => self.listener_timed_wait(timeout)?,
            BlockingWait::ListenerBlocking => self.listener_blocking()?,
            BlockingWait::Select => {
                // select(2) on the listeners' sockets, then drain their
                // wake-ups without blocking. The listener's own timed wait
                // would set a socket timeout (rounded to the 4 ms tick) and
                // switch the socket between blocking and non-blocking on
                // every call. The guards live in an array, so that waiting
                // allocates nothing.
                let mut guards: [Option<_>; MAX_INPUTS] = std::array::from_fn(|_| None);
                let listeners = self
                    .inputs
                    .iter()
                    .filter_map(|i| i.listener().map(|l| (i, l)));
                for (slot, (input, l)) in guards.iter_mut().zip(listeners) {
                    *slot = Some(
                        self.wait_set
                            .add(l)
                            .map_err(fail(|| format!("wait on `{}`", input.name())))?,
                    );
                }
                if guards[0].is_none() {
                    return Err(LinkError::Unsupported(
                        "a blocking wait on inputs opened without listeners".into(),
                    ));
                }
                let waited = self.wait_set.timed_wait(timeout, FileEvent::Read, |_| {});
                drop(guards);
                match waited {
                    Ok(_) | Err(FileDescriptorSetWaitError::Interrupt) => {}
                    Err(e) => return Err(fail(|| "select on the listeners".to_string())(e).into()),
                }
            }
        }
        // The wake-ups stay queued until the waiter's next wait drains them
        // ([`Inputs::drain`]), after the sample has been handled.
        Ok(())
    }
}

impl Inputs for IoxInputs<semaphore::Service> {
    fn pending(&mut self) -> Result<bool, LinkError> {
        self.any_pending()
    }

    /// The semaphore's wait has no timeout short of polling, so the sleep
    /// before a due sample blocks on the doorbell with a [`WakeAlarm`] set
    /// at the deadline: a sample that comes early ends it at once, as a
    /// blocking wait would. Without a doorbell or an alarm it sleeps without
    /// listening, and an early sample waits until the deadline.
    fn sleep_until(&mut self, deadline_ns: u64) -> Result<(), LinkError> {
        let alarm = self
            .alarm
            .get_or_insert_with(|| WakeAlarm::for_this_thread().map_err(|_| ()));
        let (Some(doorbell), Ok(alarm)) = (&self.doorbell, alarm) else {
            shared_types::clock::sleep_until_ns(deadline_ns);
            return Ok(());
        };
        let alarm_failed = |e: std::io::Error| TransportError {
            what: "set the wait's alarm".into(),
            detail: e.to_string(),
        };
        // The ticker's ring (or a sample's already taken) ends a sleep
        // early with nothing to take: sleep again, to the same deadline.
        while monotonic_ns() < deadline_ns && !any_pending(&self.inputs)? {
            alarm.arm_at(deadline_ns).map_err(alarm_failed)?;
            let waited = doorbell.listener.blocking_wait(|_| {});
            alarm.disarm().map_err(alarm_failed)?;
            match waited {
                Ok(_) | Err(ListenerWaitError::InterruptSignal) => {}
                Err(e) => return Err(fail(|| "sleep on the doorbell".to_string())(e).into()),
            }
        }
        Ok(())
    }

    fn drain(&mut self) -> Result<(), LinkError> {
        Ok(self.drain_wakeups()?)
    }

    fn gone(&mut self) -> bool {
        self.all_gone()
    }

    fn block(&mut self, timeout: Duration) -> Result<(), LinkError> {
        if let Some(d) = &self.doorbell {
            // One futex wait; a sample, the ticker or a signal ends it.
            return match d.listener.blocking_wait(|_| {}) {
                Ok(_) | Err(ListenerWaitError::InterruptSignal) => Ok(()),
                Err(e) => Err(fail(|| "wait on the doorbell".to_string())(e).into()),
            };
        }
        match self.blocking {
            BlockingWait::ListenerTimedWait => self.listener_timed_wait(timeout)?,
            BlockingWait::ListenerBlocking | BlockingWait::Select => self.listener_blocking()?,
        }
        Ok(())
    }
}

/// One consumer's side of iceoryx2: its node, the sources that wake it and
/// how it waits. The ports are opened on it, and [`IoxLink::into_waker`]
/// then hands the waiting over to the loop.
pub struct IoxLink<S: Service = Events> {
    node: Rc<Node<S>>,
    mode: WaitMode,
    inputs: IoxInputs<S>,
    /// A consumer the control path does not wait on: rung last.
    off_path: bool,
}

impl IoxLink<Events> {
    /// A consumer on a new node `name` of the run, waiting as `mode` says.
    pub fn new(services: &Services, name: &str, mode: WaitMode) -> Result<Self, TransportError> {
        Self::open(services, name, mode)
    }
}

impl<S: WakeStyle> IoxLink<S> {
    /// A consumer of service type `S` on a new node `name` of the run.
    pub fn open(services: &Services, name: &str, mode: WaitMode) -> Result<Self, TransportError> {
        Ok(Self::on(Rc::new(services.node_of::<S>(name)?), mode))
    }

    /// A consumer on `node`.
    pub fn on(node: Rc<Node<S>>, mode: WaitMode) -> Self {
        Self {
            node,
            mode,
            inputs: IoxInputs {
                inputs: Vec::new(),
                wait_set: FileDescriptorSet::new(),
                blocking: BlockingWait::default(),
                doorbell: None,
                ticker: None,
                alarm: None,
            },
            off_path: false,
        }
    }

    /// The same link, for a consumer off the control path (a viewers'
    /// bridge): its publishers ring it after the pipeline's consumers.
    /// Before its first source.
    pub fn off_the_control_path(mut self) -> Self {
        self.off_path = true;
        self
    }

    /// The consumer's doorbell, made on the first waking source.
    fn doorbell(&mut self) -> Result<&mut OwnDoorbell<S>, TransportError> {
        if self.inputs.doorbell.is_none() {
            let id = doorbell_id(self.off_path);
            let service = open_event(&self.node, &doorbell_name(&id), true)?;
            let listener = service.listener_builder().create().map_err(fail(|| {
                format!("create listener on `{}`", doorbell_name(&id))
            }))?;
            self.inputs.doorbell = Some(OwnDoorbell {
                id,
                _service: service,
                listener,
                rings: Vec::new(),
            });
        }
        self.inputs.doorbell.as_mut().ok_or_else(|| TransportError {
            what: "make a doorbell".into(),
            detail: "it vanished".into(),
        })
    }

    /// The same link, blocking as `blocking` says.
    pub fn blocking(mut self, blocking: BlockingWait) -> Self {
        self.inputs.blocking = blocking;
        self
    }

    /// Its node.
    pub fn node(&self) -> &Rc<Node<S>> {
        &self.node
    }

    /// Publishes the service `name`.
    pub fn sink<T: Debug + Copy + ZeroCopySend + 'static>(
        &self,
        name: &str,
    ) -> Result<Outbox<T, S>, TransportError> {
        Outbox::open(&self.node, name)
    }

    /// Subscribes to `name`; its samples wake the waker (input number: the
    /// count of waking sources before it). A spinning consumer gets no
    /// listener, so its publishers' notifies cost no system call.
    pub fn source<T: Debug + Copy + ZeroCopySend + 'static>(
        &mut self,
        name: &str,
    ) -> Result<IoxSource<T, S>, TransportError> {
        if self.inputs.inputs.len() == MAX_INPUTS {
            return Err(TransportError {
                what: format!("subscribe to `{name}`"),
                detail: format!("a consumer wakes on at most {MAX_INPUTS} sources"),
            });
        }
        let sleeps = self.mode != WaitMode::Spin;
        if S::DOORBELL && sleeps {
            // Announced before subscribing: a publisher looks for doorbells
            // when its subscribers change, and must find this one.
            let node = self.node.clone();
            let doorbell = self.doorbell()?;
            let ring = open_event(
                &node,
                &format!("{}{}", rings_prefix(name), doorbell.id),
                true,
            )?;
            doorbell.rings.push(ring);
        }
        let inbox = Rc::new(Inbox::open(&self.node, name, sleeps && !S::DOORBELL)?);
        self.inputs.inputs.push(inbox.clone());
        Ok(IoxSource { inbox })
    }

    /// Subscribes to `name` without waking on it: taken when something else
    /// wakes the consumer.
    pub fn polled<T: Debug + Copy + ZeroCopySend + 'static>(
        &self,
        name: &str,
    ) -> Result<IoxSource<T, S>, TransportError> {
        Ok(IoxSource {
            inbox: Rc::new(Inbox::open(&self.node, name, false)?),
        })
    }

    /// The waker over the sources opened so far, and the node (keep it as
    /// long as the ports).
    pub fn into_waker(mut self) -> (Rc<Node<S>>, Waiter<IoxInputs<S>>)
    where
        IoxInputs<S>: Inputs,
    {
        if let Some(d) = &self.inputs.doorbell {
            self.inputs.ticker = Some(Ticker::start::<S>(
                self.node.config().clone(),
                doorbell_name(&d.id),
            ));
        }
        (
            self.node,
            Waiter::new(self.inputs, self.mode, stop_requested),
        )
    }
}

/// The iceoryx2 service type whose event is a semaphore (a futex) in shared
/// memory instead of a Unix datagram socket: one system call per wake-up
/// instead of about five, but no file descriptor, so it cannot be selected on
/// with others, and its timed wait polls. Otherwise it is `ipc::Service`.
pub mod semaphore {
    use core::fmt::Debug;
    use iceoryx2::prelude::ZeroCopySend;
    use iceoryx2_bb_elementary_traits::testing::abandonable::Abandonable;
    use iceoryx2_cal::shm_allocator::bump_allocator::BumpAllocator;
    use iceoryx2_cal::shm_allocator::pool_allocator::PoolAllocator;
    use iceoryx2_cal::*;

    /// `ipc::Service` with the semaphore event.
    #[derive(Debug, Clone)]
    pub struct Service {}

    impl iceoryx2::service::Service for Service {
        type StaticStorage = static_storage::recommended::Ipc;
        type ConfigSerializer = serialize::recommended::Recommended;
        type PersistentDynamicStorage<T: Debug + Send + Sync + ZeroCopySend + 'static> =
            dynamic_storage::recommended::PersistentIpc<T>;
        type Bag = bag::recommended::Recommended;
        type DynamicStorage<T: Debug + Send + Sync + ZeroCopySend + 'static> =
            dynamic_storage::recommended::Ipc<T>;
        type ServiceNameHasher = hash::recommended::Recommended;
        type SharedMemory = shared_memory::recommended::Ipc<PoolAllocator>;
        type ResizableSharedMemory = resizable_shared_memory::recommended::Ipc<PoolAllocator>;
        type Connection = zero_copy_connection::recommended::Ipc;
        type Event = event::SemaphoreShmCountingBitSet;
        type Monitoring = monitoring::recommended::Ipc;
        type Reactor = reactor::recommended::Ipc;
        type ArcThreadSafetyPolicy<T: Send + Debug + Abandonable> =
            arc_sync_policy::single_threaded::SingleThreaded<T>;
        type BlackboardMgmt<KeyType: Send + Sync + Debug + ZeroCopySend + 'static> =
            dynamic_storage::recommended::Ipc<KeyType>;
        type BlackboardPayload = shared_memory::recommended::Ipc<BumpAllocator>;
        type UniqueId = iceoryx2::unique_id_generator::unique_system_id::UniqueSystemId;
    }

    impl iceoryx2::service::internal::ServiceInternal<Service> for Service {}
}

/// Whether SIGINT or SIGTERM asked this process to stop. Once asked, it
/// stays asked: every loop and thread of the process sees it.
///
/// This reads the flag iceoryx2's signal handler sets (a node created with
/// `HandleTerminationRequests` installs it), which is consumed on reading,
/// into a latch of this process; it costs no system call, where
/// `node.wait(0)` costs a `nanosleep`.
pub fn stop_requested() -> bool {
    use std::sync::atomic::{AtomicBool, Ordering};
    static STOP: AtomicBool = AtomicBool::new(false);
    if STOP.load(Ordering::Relaxed) {
        return true;
    }
    if iceoryx2_bb_posix::signal::SignalHandler::termination_requested() {
        STOP.store(true, Ordering::Relaxed);
        return true;
    }
    false
}

/// Whether SIGINT or SIGTERM asked this process to stop, for a node that
/// handles termination requests.
pub fn terminating<S: Service>(node: &Node<S>) -> bool {
    node.signal_handling_mode() == SignalHandlingMode::HandleTerminationRequests && stop_requested()
}

#[cfg(test)]
mod tests {
    use super::{IoxLink, OFF_PATH_DOORBELL, RemoveOnDrop, Services, WaitMode, process_runs};
    use shared_types::wire::JointState;
    use std::time::{Duration, Instant};

    /// Viewers' bridges subscribed before and after the controller are
    /// rung after it: their wake-ups are off the sample's path.
    #[test]
    fn a_publisher_rings_the_control_paths_consumers_before_the_viewers_bridges() {
        let services = Services::new(&format!("nb-unit-rings-{}", std::process::id()));
        let _clean = RemoveOnDrop(services.clone());
        let mut links = Vec::new();
        let mut states = Vec::new();
        for (i, off_path) in [true, true, false, true, false, true]
            .into_iter()
            .enumerate()
        {
            let link = IoxLink::new(&services, &format!("consumer-{i}"), WaitMode::Block).unwrap();
            let mut link = if off_path {
                link.off_the_control_path()
            } else {
                link
            };
            states.push(link.source::<JointState>(&services.joint_states()).unwrap());
            links.push(link);
        }
        let feed = IoxLink::new(&services, "feed", WaitMode::Block).unwrap();
        let mut out = feed.sink::<JointState>(&services.joint_states()).unwrap();
        assert_eq!(out.send(JointState::new(0, 1, [0.0; 3])).unwrap(), 6);
        let off_path: Vec<bool> = out
            .doorbells
            .iter()
            .map(|d| d.id.starts_with(OFF_PATH_DOORBELL))
            .collect();
        assert_eq!(off_path, [false, false, true, true, true, true]);
    }

    /// A zombie holds no lock of its own (its files closed as it exited),
    /// and one reaped is gone: neither keeps a run's node alive.
    #[test]
    fn a_zombie_or_reaped_process_does_not_run_and_this_one_does() {
        assert!(process_runs(std::process::id() as i32));
        let mut child = std::process::Command::new("true")
            .spawn()
            .expect("spawn true");
        let pid = child.id() as i32;
        let start = Instant::now();
        // Not reaped: once it has exited it is a zombie.
        while process_runs(pid) {
            assert!(
                start.elapsed() < Duration::from_secs(30),
                "`true` still runs after 30 s"
            );
            std::thread::sleep(Duration::from_millis(5));
        }
        let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).expect("a zombie's stat");
        assert!(stat.contains(") Z"), "{stat}");
        child.wait().expect("reap");
        assert!(!process_runs(pid));
    }
}
