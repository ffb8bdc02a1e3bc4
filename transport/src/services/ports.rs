//! The ports: a producer's outbox, a consumer's inbox and source, and the
//! doorbells a semaphore-event consumer is woken by.

use super::*;

pub(super) fn doorbell_name(id: &str) -> String {
    format!("doorbell/{id}")
}

pub(super) fn rings_prefix(stream: &str) -> String {
    format!("{stream}/rings/")
}

/// What begins the doorbell id of a consumer off the control path (a
/// viewers' bridge): publishers ring those doorbells last.
pub(super) const OFF_PATH_DOORBELL: &str = "view-";

/// A process-unique id for a consumer's doorbell; `off_path` for a
/// consumer the control path does not wait on.
pub(super) fn doorbell_id(off_path: bool) -> String {
    use std::sync::atomic::{AtomicU64, Ordering};
    static N: AtomicU64 = AtomicU64::new(0);
    format!(
        "{}{}-{}",
        if off_path { OFF_PATH_DOORBELL } else { "" },
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    )
}

pub(super) fn open_event<S: Service>(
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
pub(super) const DOORBELL_NOTIFIERS: usize = 16;

/// A consumer's doorbell, as a publisher holds it.
pub(super) struct Doorbell<S: Service> {
    pub(super) id: String,
    service: EventService<S>,
    notifier: Notifier<S>,
}

pub(super) type PubSub<T, S> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<S, T, ()>;
pub(super) type EventService<S> = iceoryx2::service::port_factory::event::PortFactory<S>;

pub(super) fn open_pubsub<T, S>(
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
    pub(super) doorbells: Vec<Doorbell<S>>,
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
pub(super) trait Input<S: Service> {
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
    pub(super) inbox: Rc<Inbox<T, S>>,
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
