//! The one clock: `CLOCK_MONOTONIC`, in nanoseconds.
//!
//! Every process on a host reads the same monotonic clock, so a hop's latency
//! is the receiver's reading minus the stamp in the payload. The pure libraries
//! never call this; the process shells and their loops (each process's
//! `service` module) stamp and pass times in.

/// Nanoseconds of `CLOCK_MONOTONIC`.
pub fn monotonic_ns() -> u64 {
    let t = rustix::time::clock_gettime(rustix::time::ClockId::Monotonic);
    (t.tv_sec as u64) * 1_000_000_000 + t.tv_nsec as u64
}

/// `CLOCK_REALTIME − CLOCK_MONOTONIC` (ns), read back to back: what turns
/// the loop's stamps into the wall-clock stamps viewers and ROS expect.
pub fn wall_minus_monotonic_ns() -> i64 {
    let wall = rustix::time::clock_gettime(rustix::time::ClockId::Realtime);
    let wall_ns = wall.tv_sec * 1_000_000_000 + wall.tv_nsec;
    wall_ns - monotonic_ns() as i64
}

/// CPU time this thread has used (ns): `CLOCK_THREAD_CPUTIME_ID`, so a loop
/// that runs as a thread and one that runs as a process are measured alike.
pub fn thread_cpu_ns() -> u64 {
    let t = rustix::time::clock_gettime(rustix::time::ClockId::ThreadCPUTime);
    (t.tv_sec as u64) * 1_000_000_000 + t.tv_nsec as u64
}

/// CPU time the whole process has used (ns): `CLOCK_PROCESS_CPUTIME_ID`,
/// for a bridge whose cost is spread over threads it does not own (a DDS
/// stack's, a server's).
pub fn process_cpu_ns() -> u64 {
    let t = rustix::time::clock_gettime(rustix::time::ClockId::ProcessCPUTime);
    (t.tv_sec as u64) * 1_000_000_000 + t.tv_nsec as u64
}

/// Sleeps until `due_ns` of the monotonic clock: an absolute
/// `clock_nanosleep`, so a schedule does not drift. A signal ends it early.
pub fn sleep_until_ns(due_ns: u64) {
    let t = rustix::time::Timespec {
        tv_sec: (due_ns / 1_000_000_000) as i64,
        tv_nsec: (due_ns % 1_000_000_000) as i64,
    };
    let _ = rustix::thread::clock_nanosleep_absolute(rustix::thread::ClockId::Monotonic, &t);
}

/// Asks the kernel to end this thread's sleeps on time: a timer slack of
/// 1 ns instead of the default 50 µs, by which the kernel may otherwise delay
/// a wake-up to batch it with others.
pub fn precise_sleeps() {
    let _ = rustix::thread::set_current_timer_slack(std::num::NonZeroU64::new(1));
}
