#![allow(unsafe_code)] // The one module that calls the C library: see below.
//! A deadline that ends the calling thread's blocking wait: the adaptive
//! wait's sleep before a due sample, on an event whose wait has no timeout
//! of its own (the semaphore event's `sem_wait`), which the sample must
//! still be able to end if it comes early.
//!
//! Linux: a POSIX timer on the monotonic clock, armed at an absolute time
//! and directed at one thread (`SIGEV_THREAD_ID`), delivers a real-time
//! signal whose handler does nothing. The handler is installed without
//! `SA_RESTART`, under which Linux would resume the `sem_wait` (signal(7);
//! the tests check it), so the blocked wait returns `EINTR` at the
//! deadline. Signals of this number go to the threads that armed a timer,
//! and only while it is armed.
//!
//! This is the one place of the project that calls the C library directly:
//! neither the standard library nor rustix offers POSIX timers.

use std::io;
use std::sync::OnceLock;

/// The signal the alarms send: a real-time signal above the C library's
/// own (glibc keeps the first for its threads; `SIGRTMIN()` is past them).
fn alarm_signal() -> libc::c_int {
    libc::SIGRTMIN() + 4
}

extern "C" fn on_alarm(_signal: libc::c_int) {}

/// Installs the do-nothing handler once per process.
fn install_handler() -> io::Result<()> {
    static INSTALLED: OnceLock<Result<(), i32>> = OnceLock::new();
    let installed = INSTALLED.get_or_init(|| {
        // SAFETY: a zeroed sigaction is a valid value of the C struct; its
        // mask is then emptied and its handler set to a function that
        // touches nothing, which is async-signal-safe.
        unsafe {
            let mut action: libc::sigaction = std::mem::zeroed();
            action.sa_sigaction = on_alarm as *const () as libc::sighandler_t;
            action.sa_flags = 0;
            libc::sigemptyset(&mut action.sa_mask);
            if libc::sigaction(alarm_signal(), &action, std::ptr::null_mut()) == 0 {
                Ok(())
            } else {
                Err(io::Error::last_os_error().raw_os_error().unwrap_or(0))
            }
        }
    });
    installed.map_err(io::Error::from_raw_os_error)
}

/// A one-shot alarm that interrupts the blocking calls of the thread that
/// made it, at a time of the monotonic clock.
pub struct WakeAlarm {
    timer: libc::timer_t,
    armed: bool,
}

impl std::fmt::Debug for WakeAlarm {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("WakeAlarm")
            .field("armed", &self.armed)
            .finish()
    }
}

impl WakeAlarm {
    /// An alarm for the calling thread, disarmed.
    pub fn for_this_thread() -> io::Result<Self> {
        install_handler()?;
        // SAFETY: the sigevent is zeroed and then filled with the fields
        // SIGEV_THREAD_ID reads; timer_create writes the timer's id into
        // `timer` and reads nothing else of ours.
        unsafe {
            let mut event: libc::sigevent = std::mem::zeroed();
            event.sigev_notify = libc::SIGEV_THREAD_ID;
            event.sigev_signo = alarm_signal();
            event.sigev_notify_thread_id = libc::gettid();
            let mut timer: libc::timer_t = std::ptr::null_mut();
            if libc::timer_create(libc::CLOCK_MONOTONIC, &mut event, &mut timer) != 0 {
                return Err(io::Error::last_os_error());
            }
            Ok(Self {
                timer,
                armed: false,
            })
        }
    }

    /// Sends the signal at `deadline_ns` of the monotonic clock (at once if
    /// that has passed), replacing any deadline set before.
    pub fn arm_at(&mut self, deadline_ns: u64) -> io::Result<()> {
        // A zero it_value would disarm: the earliest deadline is 1 ns.
        let deadline_ns = deadline_ns.max(1);
        self.set(
            libc::TIMER_ABSTIME,
            libc::timespec {
                tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
                tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
            },
        )?;
        self.armed = true;
        Ok(())
    }

    /// Takes back a deadline that has not come (nothing if none is set).
    pub fn disarm(&mut self) -> io::Result<()> {
        if !self.armed {
            return Ok(());
        }
        self.set(
            0,
            libc::timespec {
                tv_sec: 0,
                tv_nsec: 0,
            },
        )?;
        self.armed = false;
        Ok(())
    }

    fn set(&mut self, flags: libc::c_int, value: libc::timespec) -> io::Result<()> {
        let spec = libc::itimerspec {
            it_interval: libc::timespec {
                tv_sec: 0,
                tv_nsec: 0,
            },
            it_value: value,
        };
        // SAFETY: `timer` came from timer_create and is deleted only on drop;
        // the kernel reads `spec` and writes nothing back (null old value).
        if unsafe { libc::timer_settime(self.timer, flags, &spec, std::ptr::null_mut()) } == 0 {
            Ok(())
        } else {
            Err(io::Error::last_os_error())
        }
    }
}

impl Drop for WakeAlarm {
    fn drop(&mut self) {
        // SAFETY: the timer is ours and deleted once; a pending signal of a
        // deleted timer is discarded by the kernel.
        unsafe {
            libc::timer_delete(self.timer);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared_types::clock::monotonic_ns;

    #[test]
    fn an_armed_alarm_ends_a_blocking_call_at_its_deadline_and_not_before() {
        let mut alarm = WakeAlarm::for_this_thread().unwrap();
        let start = monotonic_ns();
        let deadline = start + 20_000_000;
        alarm.arm_at(deadline).unwrap();
        let err = poll_a_silent_pipe(10_000).unwrap_err();
        assert_eq!(err.kind(), io::ErrorKind::Interrupted);
        assert!(monotonic_ns() >= deadline, "ended before its deadline");
    }

    #[test]
    fn an_armed_alarm_ends_a_semaphore_wait_that_nothing_posts() {
        // The wait it is for: sem_wait on a semaphore nobody posts, which
        // SA_RESTART would resume. Run in a thread of its own, so that a
        // wait the alarm fails to end fails the test instead of hanging it.
        let (done_tx, done_rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let mut alarm = WakeAlarm::for_this_thread().unwrap();
            // SAFETY: the semaphore lives on this thread's stack for the
            // whole wait, initialised before it and destroyed after it.
            let ended = unsafe {
                let mut semaphore: libc::sem_t = std::mem::zeroed();
                assert_eq!(libc::sem_init(&mut semaphore, 0, 0), 0);
                let deadline = monotonic_ns() + 20_000_000;
                alarm.arm_at(deadline).unwrap();
                let r = libc::sem_wait(&mut semaphore);
                let err = io::Error::last_os_error();
                let woke = monotonic_ns();
                libc::sem_destroy(&mut semaphore);
                (r, err.kind(), woke >= deadline)
            };
            let _ = done_tx.send(ended);
        });
        let (r, kind, after_deadline) = done_rx
            .recv_timeout(std::time::Duration::from_secs(60))
            .expect("the alarm did not end the semaphore wait");
        assert_eq!((r, kind), (-1, io::ErrorKind::Interrupted));
        assert!(after_deadline, "ended before its deadline");
    }

    #[test]
    fn a_disarmed_alarm_sends_nothing() {
        let mut alarm = WakeAlarm::for_this_thread().unwrap();
        // A second ahead: a busy machine does not reach it before the disarm.
        alarm.arm_at(monotonic_ns() + 1_000_000_000).unwrap();
        alarm.disarm().unwrap();
        // A poll past the deadline times out (0 ready), not interrupted.
        assert_eq!(poll_a_silent_pipe(1_500).unwrap(), 0);
    }

    #[test]
    fn an_alarm_goes_to_the_thread_that_made_it_only() {
        let mut alarm = WakeAlarm::for_this_thread().unwrap();
        let other = std::thread::spawn(|| poll_a_silent_pipe(200));
        alarm.arm_at(monotonic_ns() + 10_000_000).unwrap();
        let err = poll_a_silent_pipe(10_000).unwrap_err();
        assert_eq!(err.kind(), io::ErrorKind::Interrupted);
        // The other thread's poll ran its full time, uninterrupted.
        assert_eq!(other.join().unwrap().unwrap(), 0);
    }

    /// Blocks in a system call that only a signal or its timeout ends: a
    /// poll of a pipe nobody writes. Ok(0) when it timed out.
    fn poll_a_silent_pipe(timeout_ms: i32) -> io::Result<usize> {
        let (reader, _writer) = std::io::pipe()?;
        let mut poll = [libc::pollfd {
            fd: std::os::fd::AsRawFd::as_raw_fd(&reader),
            events: libc::POLLIN,
            revents: 0,
        }];
        // SAFETY: one valid pollfd; poll returns -1 with EINTR on a signal.
        let r = unsafe { libc::poll(poll.as_mut_ptr(), 1, timeout_ms) };
        if r < 0 {
            Err(io::Error::last_os_error())
        } else {
            Ok(r as usize)
        }
    }
}
