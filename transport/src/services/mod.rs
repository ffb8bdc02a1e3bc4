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
//!
//! By job: the flags every process shares and its prefix (`args`); the
//! run's service names, nodes and clean-up (`names`); the ports, the
//! doorbells and the sources (`ports`); one consumer's waking and its
//! link (`consumer`); the stop latch (`signals`).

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

mod args;
mod consumer;
mod names;
mod ports;
mod signals;

pub use args::*;
pub use consumer::*;
pub use names::*;
pub use ports::*;
pub use signals::*;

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
