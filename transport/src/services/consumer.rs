//! One consumer's side: its own doorbell and ticker, the inputs its waker
//! watches, and the link its sinks and sources are opened on.

use super::*;

/// A consumer's own doorbell: the event service its publishers ring, its
/// listener, and the announcements of the streams it wakes on.
pub(super) struct OwnDoorbell<S: Service> {
    id: String,
    _service: EventService<S>,
    listener: Listener<S>,
    /// `<stream>/rings/<id>`, kept open as long as the consumer lives.
    rings: Vec<EventService<S>>,
}

/// Rings a consumer's doorbell every [`TICK`] from a thread of its own, so
/// that a wait with no timeout of its own (the semaphore's blocking wait)
/// still returns to look at the clock: stale input, holds, timeouts.
pub(super) struct Ticker {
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

pub(super) fn any_pending<S: Service>(inputs: &[Rc<dyn Input<S>>]) -> Result<bool, LinkError> {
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
