//! The stop latch: SIGINT or SIGTERM, seen by every loop and thread.

use super::*;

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
