//! The minimal iceoryx2 ping-pong the floor is compared with: a publisher and
//! a subscriber per direction, `send_copy` and `receive` in a busy loop,
//! iceoryx2's defaults, none of the project's wrappers (no `Outbox`, `Inbox`,
//! notifier, origin tracking or waker). Whatever the project's floor costs
//! above this is the project's.

use iceoryx2::prelude::*;
use shared_types::clock::monotonic_ns;
use shared_types::stats::Latency;
use shared_types::wire::MarkerSample;
use transport::error::TransportError;
use transport::services::{Services, stop_requested};

type Pub = iceoryx2::port::publisher::Publisher<ipc::Service, MarkerSample, ()>;
type Sub = iceoryx2::port::subscriber::Subscriber<ipc::Service, MarkerSample, ()>;
type Factory =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, MarkerSample, ()>;

/// One end's ports, and the services (to count who is attached).
struct Ends {
    publisher: Pub,
    subscriber: Sub,
    out: Factory,
    back: Factory,
}

impl Ends {
    fn subscribers_out(&self) -> usize {
        self.out.dynamic_config().number_of_subscribers()
    }
    fn publishers_back(&self) -> usize {
        self.back.dynamic_config().number_of_publishers()
    }
}

fn err(what: &str) -> impl FnOnce(String) -> TransportError + '_ {
    move |detail| TransportError {
        what: what.to_string(),
        detail,
    }
}

fn ports(
    node: &Node<ipc::Service>,
    services: &Services,
    out: &str,
    back: &str,
) -> Result<Ends, TransportError> {
    let open = |name: &str| -> Result<_, TransportError> {
        let service_name: ServiceName = format!("{}/{name}", services.prefix())
            .as_str()
            .try_into()
            .map_err(|e| err("raw service name")(format!("{e:?}")))?;
        node.service_builder(&service_name)
            .publish_subscribe::<MarkerSample>()
            .open_or_create()
            .map_err(|e| err("raw service")(format!("{e:?}")))
    };
    let (out, back) = (open(out)?, open(back)?);
    let publisher = out
        .publisher_builder()
        .create()
        .map_err(|e| err("raw publisher")(format!("{e:?}")))?;
    let subscriber = back
        .subscriber_builder()
        .create()
        .map_err(|e| err("raw subscriber")(format!("{e:?}")))?;
    Ok(Ends {
        publisher,
        subscriber,
        out,
        back,
    })
}

/// The far end: sends every ping straight back, until the pinger has gone
/// (or a stop is asked for).
pub fn echo(services: &Services) -> Result<u64, TransportError> {
    let node = services.node_of::<ipc::Service>("bench-raw-echo")?;
    let ends = ports(&node, services, "raw-pong", "raw-ping")?;
    let (publisher, subscriber) = (&ends.publisher, &ends.subscriber);
    let mut echoed = 0u64;
    let mut seen = false;
    let mut polls = 0u32;
    loop {
        match subscriber
            .receive()
            .map_err(|e| err("raw receive")(format!("{e:?}")))?
        {
            Some(s) => {
                publisher
                    .send_copy(*s.payload())
                    .map_err(|e| err("raw send")(format!("{e:?}")))?;
                echoed += 1;
                seen = true;
            }
            None => {
                polls = polls.wrapping_add(1);
                if polls % 4096 == 0 {
                    let gone = seen && ends.publishers_back() == 0;
                    if gone || stop_requested() {
                        return Ok(echoed);
                    }
                }
                std::hint::spin_loop();
            }
        }
    }
}

/// The near end: `rounds` round trips of `payload` after `warm_up`, each
/// timed from send to its echo, busy-polling.
pub fn ping(
    services: &Services,
    payload: MarkerSample,
    rounds: u64,
    warm_up: u64,
) -> Result<Latency, TransportError> {
    let node = services.node_of::<ipc::Service>("bench-raw-ping")?;
    let ends = ports(&node, services, "raw-ping", "raw-pong")?;
    let (publisher, subscriber) = (&ends.publisher, &ends.subscriber);
    let start = std::time::Instant::now();
    while ends.subscribers_out() == 0 {
        if start.elapsed() > super::stage::CONNECT_TIMEOUT {
            return Err(err("raw ping")("no echo subscribed".into()));
        }
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
    // The echo's publisher must be there too before the first ping.
    while ends.publishers_back() == 0 {
        if start.elapsed() > super::stage::CONNECT_TIMEOUT {
            return Err(err("raw ping")("no echo publishing".into()));
        }
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
    let mut round_trip = Latency::default();
    for i in 0..warm_up + rounds {
        let mut sample = payload;
        sample.seq = i;
        let sent = monotonic_ns();
        publisher
            .send_copy(sample)
            .map_err(|e| err("raw send")(format!("{e:?}")))?;
        loop {
            let got = subscriber
                .receive()
                .map_err(|e| err("raw receive")(format!("{e:?}")))?;
            if got.is_some_and(|s| s.payload().seq == i) {
                break;
            }
            std::hint::spin_loop();
        }
        if i >= warm_up {
            round_trip.record_between(sent, monotonic_ns());
        }
    }
    Ok(round_trip)
}
