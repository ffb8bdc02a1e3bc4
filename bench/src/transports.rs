//! The benchmark's transports beside iceoryx2, on the same seam as the
//! shipped processes ([`transport::link`]): their [`Sink`]s, [`Source`]s
//! and the [`Inputs`] a [`transport::link::Waiter`] sleeps on.
//!
//! - `crossbeam`: bounded channels between threads of one process (the
//!   in-host floor); a waker blocks in `crossbeam_channel::Select`.
//! - `uds`, `tcp`: Unix domain and TCP loopback stream sockets between
//!   processes, what OpenIGTLink users have today. Each sample is one frame:
//!   a little-endian `u16` length, then the payload in postcard; a waker
//!   blocks in poll(2) on the sockets.
//!
//! iceoryx2 itself is `transport::services` (`IoxLink`): as the
//! processes ship it (the semaphore event, doorbells), with the Unix datagram
//! event and select, and with the listener's own timed wait.
//!
//! Delivery semantics are the same everywhere: a subscriber that falls
//! [`SUBSCRIBER_BUFFER`] samples behind loses samples (never the publisher
//! waits), and the gap in `seq` counts them.

use std::cell::RefCell;
use std::fmt::Debug;
use std::io::{Read, Write};
use std::os::fd::AsFd;
use std::path::{Path, PathBuf};
use std::rc::Rc;
use std::time::{Duration, Instant};

use serde::Serialize;
use serde::de::DeserializeOwned;
use shared_types::clock::monotonic_ns;
use transport::link::{Inputs, LinkError, Sink, Source};
use transport::services::{BlockingWait, SUBSCRIBER_BUFFER, Services};

/// Largest frame a stream source accepts (bytes); the payloads are a few hundred.
pub const MAX_FRAME_BYTES: usize = 1024;
/// Bytes a stream publisher queues for one slow subscriber before it drops
/// samples for it: the same depth in samples as the shared-memory buffer.
const MAX_PENDING_BYTES: usize = SUBSCRIBER_BUFFER * 400;
/// How often a stream publisher looks for new subscribers.
const ACCEPT_EVERY_NS: u64 = 100_000_000;

/// Which transport.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, clap::ValueEnum, serde::Serialize,
)]
#[serde(rename_all = "kebab-case")]
pub enum Transport {
    /// iceoryx2 shared memory between processes, as the processes ship:
    /// the semaphore event (a futex in shared memory, one system call per
    /// wake-up), each consumer woken through its doorbell.
    #[value(name = "iceoryx2")]
    Iceoryx2,
    /// iceoryx2 with its default event, a Unix datagram socket per stream,
    /// a consumer selecting on the sockets (what shipped before).
    #[value(name = "iceoryx2-socket")]
    Iceoryx2Socket,
    /// The same, blocking in the iceoryx2 listener's own timed wait (the
    /// choice the socket variant was measured against).
    #[value(name = "iceoryx2-listener")]
    Iceoryx2Listener,
    /// crossbeam channels between threads of one process.
    Crossbeam,
    /// Unix domain stream sockets between processes.
    Uds,
    /// TCP over loopback between processes.
    Tcp,
}

impl Transport {
    /// Every transport, in the order the report lists them.
    pub const ALL: [Transport; 6] = [
        Transport::Iceoryx2,
        Transport::Iceoryx2Socket,
        Transport::Iceoryx2Listener,
        Transport::Crossbeam,
        Transport::Uds,
        Transport::Tcp,
    ];

    /// The name used on the command line and in the report.
    pub fn name(self) -> &'static str {
        match self {
            Transport::Iceoryx2 => "iceoryx2",
            Transport::Iceoryx2Socket => "iceoryx2-socket",
            Transport::Iceoryx2Listener => "iceoryx2-listener",
            Transport::Crossbeam => "crossbeam",
            Transport::Uds => "uds",
            Transport::Tcp => "tcp",
        }
    }

    /// How an iceoryx2 subscriber of this transport blocks.
    pub fn blocking_wait(self) -> BlockingWait {
        match self {
            Transport::Iceoryx2Listener => BlockingWait::ListenerTimedWait,
            Transport::Iceoryx2 => BlockingWait::ListenerBlocking,
            _ => BlockingWait::Select,
        }
    }

    /// Whether the stages run as separate processes (all but crossbeam).
    pub fn between_processes(self) -> bool {
        self != Transport::Crossbeam
    }
}

fn io(what: impl Into<String>) -> impl FnOnce(std::io::Error) -> LinkError {
    let what = what.into();
    move |source| LinkError::Io { what, source }
}

/// Where the services of one benchmark run live: iceoryx2 service names
/// under the prefix, socket files in a directory, TCP ports from a base.
#[derive(Debug, Clone)]
pub struct Endpoints {
    /// The iceoryx2 services.
    pub services: Services,
    /// Directory of the Unix sockets.
    pub socket_dir: PathBuf,
    /// The first TCP port; each service adds its index.
    pub tcp_port_base: u16,
}

/// The benchmark's streams.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stream {
    /// tracker-feed → registration (and the extra subscribers).
    Markers,
    /// registration → controller.
    Poses,
    /// controller → (nobody in the benchmark).
    Setpoints,
    /// Floor measurement, out.
    Ping,
    /// Floor measurement, back.
    Pong,
}

impl Stream {
    fn name(self) -> &'static str {
        match self {
            Stream::Markers => "markers",
            Stream::Poses => "poses",
            Stream::Setpoints => "setpoints",
            Stream::Ping => "ping",
            Stream::Pong => "pong",
        }
    }

    fn index(self) -> u16 {
        self as u16
    }
}

impl Endpoints {
    /// The iceoryx2 service name of `stream`.
    pub fn service(&self, stream: Stream) -> String {
        match stream {
            Stream::Markers => self.services.markers(),
            Stream::Poses => self.services.poses(),
            Stream::Setpoints => self.services.setpoints(),
            Stream::Ping | Stream::Pong => format!("{}/{}", self.services.prefix(), stream.name()),
        }
    }

    /// The Unix socket path of `stream`.
    pub fn socket_path(&self, stream: Stream) -> PathBuf {
        self.socket_dir.join(format!("{}.sock", stream.name()))
    }

    /// The TCP address of `stream` (loopback).
    pub fn tcp_addr(&self, stream: Stream) -> std::net::SocketAddr {
        std::net::SocketAddr::from(([127, 0, 0, 1], self.tcp_port_base + stream.index()))
    }
}

// ---------------------------------------------------------------- crossbeam

/// The sending end of crossbeam channels, one per subscriber.
pub struct ChannelSink<T> {
    senders: Vec<crossbeam_channel::Sender<T>>,
}

/// The receiving end of one crossbeam channel.
pub struct ChannelSource<T> {
    receiver: crossbeam_channel::Receiver<T>,
    /// A sample a blocking wait took to learn that one had come; handed out
    /// first. (crossbeam has no wait on one receiver that leaves the sample
    /// in the channel, and `Select` allocates on every wait.)
    taken: std::sync::Arc<std::sync::Mutex<Option<T>>>,
}

/// A publisher with `subscribers` bounded channels of [`SUBSCRIBER_BUFFER`].
pub fn channel<T>(subscribers: usize) -> (ChannelSink<T>, Vec<ChannelSource<T>>) {
    let (senders, sources) = (0..subscribers)
        .map(|_| {
            let (tx, rx) = crossbeam_channel::bounded(SUBSCRIBER_BUFFER);
            (
                tx,
                ChannelSource {
                    receiver: rx,
                    taken: Default::default(),
                },
            )
        })
        .unzip();
    (ChannelSink { senders }, sources)
}

impl<T: Copy> Sink<T> for ChannelSink<T> {
    fn send(&mut self, value: T) -> Result<usize, LinkError> {
        let mut reached = 0;
        self.senders.retain(|tx| match tx.try_send(value) {
            Ok(()) => {
                reached += 1;
                true
            }
            // A full buffer drops this sample for that subscriber: its seq gap counts it.
            Err(crossbeam_channel::TrySendError::Full(_)) => true,
            Err(crossbeam_channel::TrySendError::Disconnected(_)) => false,
        });
        Ok(reached)
    }

    /// Subscribers not yet seen to have gone (a send notices).
    fn subscribers(&mut self) -> usize {
        self.senders.len()
    }
}

impl<T> Source<T> for ChannelSource<T> {
    fn try_receive(&mut self) -> Result<Option<T>, LinkError> {
        if let Some(v) = self.taken.lock().ok().and_then(|mut t| t.take()) {
            return Ok(Some(v));
        }
        Ok(self.receiver.try_recv().ok())
    }
}

/// One channel as a waker watches it, whatever it carries.
trait ChannelInput: Send {
    fn pending(&self) -> bool;
    fn gone(&self) -> bool;
    /// Waits for a sample on this channel alone, keeping it for the source.
    fn block_alone(&self, timeout: Duration);
    fn select<'a>(&'a self, select: &mut crossbeam_channel::Select<'a>);
}

struct Watched<T> {
    receiver: crossbeam_channel::Receiver<T>,
    taken: std::sync::Arc<std::sync::Mutex<Option<T>>>,
}

impl<T: Send> ChannelInput for Watched<T> {
    fn pending(&self) -> bool {
        !self.receiver.is_empty() || self.taken.lock().is_ok_and(|t| t.is_some())
    }
    fn gone(&self) -> bool {
        // A receiver has no call for "disconnected and empty" but a receive.
        !self.pending()
            && matches!(
                self.receiver.try_recv(),
                Err(crossbeam_channel::TryRecvError::Disconnected)
            )
    }
    fn block_alone(&self, timeout: Duration) {
        if let Ok(v) = self.receiver.recv_timeout(timeout) {
            if let Ok(mut t) = self.taken.lock() {
                *t = Some(v);
            }
        }
    }
    fn select<'a>(&'a self, select: &mut crossbeam_channel::Select<'a>) {
        select.recv(&self.receiver);
    }
}

/// How long [`ChannelInputs::watch`] waits: long enough that crossbeam's
/// spin and yields before it blocks end well inside it on a busy machine.
const FIRST_WAIT: Duration = Duration::from_millis(20);

/// The channels a consumer thread's waker watches.
#[derive(Default)]
pub struct ChannelInputs {
    inputs: Vec<Box<dyn ChannelInput>>,
}

impl ChannelInputs {
    /// Watches `source` (input number: the count watched before it). Call
    /// it on the thread that will wait: it waits once, briefly, so that
    /// crossbeam allocates here what a thread's first blocking receive on a
    /// channel allocates (the thread's wait context, 48 bytes, and the
    /// channel's list of waiting receivers, 96), not in the middle of a
    /// stream. A loop whose waits had all ended spinning until then paid
    /// them at its first late sample (seen in CI: 2 allocations, 144 bytes).
    /// A sample that comes in the wait is kept for the source.
    pub fn watch<T: Send + 'static>(&mut self, source: &ChannelSource<T>) {
        let watched = Watched {
            receiver: source.receiver.clone(),
            taken: source.taken.clone(),
        };
        if !watched.pending() {
            watched.block_alone(FIRST_WAIT);
        }
        self.inputs.push(Box::new(watched));
    }
}

impl Inputs for ChannelInputs {
    fn pending(&mut self) -> Result<bool, LinkError> {
        Ok(self.inputs.iter().any(|i| i.pending()))
    }

    fn gone(&mut self) -> bool {
        !self.inputs.is_empty() && self.inputs.iter().all(|i| i.gone())
    }

    fn block(&mut self, timeout: Duration) -> Result<(), LinkError> {
        if let [one] = self.inputs.as_slice() {
            one.block_alone(timeout);
            return Ok(());
        }
        let mut select = crossbeam_channel::Select::new();
        for i in &self.inputs {
            i.select(&mut select);
        }
        // Ready (or disconnected) without taking anything: the loop drains.
        let _ = select.ready_timeout(timeout);
        Ok(())
    }
}

// ---------------------------------------------------------------- sockets

/// What differs between Unix and TCP stream sockets.
pub trait SocketKind {
    /// The connected stream.
    type Stream: Read + Write + AsFd;
    /// The listening socket.
    type Listener;
    /// Where to bind or connect.
    type Addr: Clone + Debug;
    /// Binds a non-blocking listener.
    fn bind(addr: &Self::Addr) -> std::io::Result<Self::Listener>;
    /// Accepts a pending connection, non-blocking.
    fn accept(listener: &Self::Listener) -> std::io::Result<Self::Stream>;
    /// Connects, blocking until connected or refused.
    fn connect(addr: &Self::Addr) -> std::io::Result<Self::Stream>;
    /// Sets the stream non-blocking (and, for TCP, no Nagle delay).
    fn configure(stream: &Self::Stream) -> std::io::Result<()>;
    /// Cleans up after the listener (the socket file).
    fn unbind(_addr: &Self::Addr) {}
}

/// Unix domain stream sockets.
pub struct Uds;
/// TCP over loopback.
pub struct Tcp;

impl SocketKind for Uds {
    type Stream = std::os::unix::net::UnixStream;
    type Listener = std::os::unix::net::UnixListener;
    type Addr = PathBuf;

    fn bind(addr: &PathBuf) -> std::io::Result<Self::Listener> {
        remove_stale_socket(addr)?;
        let listener = std::os::unix::net::UnixListener::bind(addr)?;
        // Owner only: the samples are the patient's.
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(addr, std::fs::Permissions::from_mode(0o600))?;
        listener.set_nonblocking(true)?;
        Ok(listener)
    }

    fn accept(listener: &Self::Listener) -> std::io::Result<Self::Stream> {
        listener.accept().map(|(s, _)| s)
    }

    fn connect(addr: &PathBuf) -> std::io::Result<Self::Stream> {
        std::os::unix::net::UnixStream::connect(addr)
    }

    fn configure(stream: &Self::Stream) -> std::io::Result<()> {
        stream.set_nonblocking(true)
    }

    fn unbind(addr: &PathBuf) {
        let _ = std::fs::remove_file(addr);
    }
}

/// Removes a socket file left by a dead run; refuses to remove anything else.
fn remove_stale_socket(path: &Path) -> std::io::Result<()> {
    use std::os::unix::fs::FileTypeExt;
    match std::fs::symlink_metadata(path) {
        Ok(m) if m.file_type().is_socket() => std::fs::remove_file(path),
        Ok(_) => Err(std::io::Error::new(
            std::io::ErrorKind::AlreadyExists,
            format!("{} exists and is not a socket", path.display()),
        )),
        Err(_) => Ok(()),
    }
}

impl SocketKind for Tcp {
    type Stream = std::net::TcpStream;
    type Listener = std::net::TcpListener;
    type Addr = std::net::SocketAddr;

    fn bind(addr: &Self::Addr) -> std::io::Result<Self::Listener> {
        let listener = std::net::TcpListener::bind(addr)?;
        listener.set_nonblocking(true)?;
        Ok(listener)
    }

    fn accept(listener: &Self::Listener) -> std::io::Result<Self::Stream> {
        listener.accept().map(|(s, _)| s)
    }

    fn connect(addr: &Self::Addr) -> std::io::Result<Self::Stream> {
        std::net::TcpStream::connect(addr)
    }

    fn configure(stream: &Self::Stream) -> std::io::Result<()> {
        stream.set_nodelay(true)?;
        stream.set_nonblocking(true)
    }
}

struct Connection<S> {
    stream: S,
    /// Bytes of frames not yet written (a partial write, or a slow reader).
    pending: Vec<u8>,
}

/// A publisher on a stream socket: listens, and writes every frame to each
/// connected subscriber without ever blocking.
pub struct SocketSink<K: SocketKind> {
    addr: K::Addr,
    listener: K::Listener,
    connections: Vec<Connection<K::Stream>>,
    frame: Vec<u8>,
    last_accept_ns: u64,
}

impl<K: SocketKind> SocketSink<K> {
    /// Listens on `addr`.
    pub fn bind(addr: K::Addr) -> Result<Self, LinkError> {
        let listener = K::bind(&addr).map_err(io(format!("listen on {addr:?}")))?;
        Ok(Self {
            addr,
            listener,
            connections: Vec::new(),
            frame: Vec::with_capacity(MAX_FRAME_BYTES + 2),
            last_accept_ns: 0,
        })
    }

    fn accept_new(&mut self) -> Result<(), LinkError> {
        self.last_accept_ns = monotonic_ns();
        loop {
            match K::accept(&self.listener) {
                Ok(stream) => {
                    K::configure(&stream)
                        .map_err(io(format!("configure a connection on {:?}", self.addr)))?;
                    self.connections.push(Connection {
                        stream,
                        pending: Vec::with_capacity(MAX_PENDING_BYTES),
                    });
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => return Ok(()),
                Err(e) => return Err(io(format!("accept on {:?}", self.addr))(e)),
            }
        }
    }
}

impl<K: SocketKind> Drop for SocketSink<K> {
    fn drop(&mut self) {
        K::unbind(&self.addr);
    }
}

/// Writes what it can without blocking; Ok(false) when the peer is gone.
fn write_some(stream: &mut impl Write, bytes: &[u8]) -> std::io::Result<usize> {
    match stream.write(bytes) {
        Ok(n) => Ok(n),
        Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => Ok(0),
        Err(e) if e.kind() == std::io::ErrorKind::Interrupted => Ok(0),
        Err(e) => Err(e),
    }
}

impl<K: SocketKind, T: Serialize> Sink<T> for SocketSink<K> {
    fn send(&mut self, value: T) -> Result<usize, LinkError> {
        if monotonic_ns().saturating_sub(self.last_accept_ns) >= ACCEPT_EVERY_NS {
            self.accept_new()?;
        }
        encode_frame(&value, &mut self.frame).map_err(|detail| LinkError::Frame {
            endpoint: format!("{:?}", self.addr),
            detail,
        })?;
        let frame = &self.frame;
        let mut reached = 0;
        self.connections.retain_mut(|c| {
            let delivered = (|| -> std::io::Result<bool> {
                if !c.pending.is_empty() {
                    let n = write_some(&mut c.stream, &c.pending)?;
                    c.pending.drain(..n);
                }
                if c.pending.is_empty() {
                    let n = write_some(&mut c.stream, frame)?;
                    c.pending.extend_from_slice(&frame[n..]);
                    Ok(true)
                } else if c.pending.len() + frame.len() <= MAX_PENDING_BYTES {
                    c.pending.extend_from_slice(frame);
                    Ok(true)
                } else {
                    // Too far behind: this sample is lost for this subscriber.
                    Ok(false)
                }
            })();
            match delivered {
                Ok(d) => {
                    reached += usize::from(d);
                    true
                }
                // The subscriber has gone.
                Err(_) => false,
            }
        });
        Ok(reached)
    }

    fn subscribers(&mut self) -> usize {
        // A failed accept leaves the count as it was; the next send retries.
        let _ = self.accept_new();
        self.connections.len()
    }
}

/// `value` as one frame: little-endian `u16` length, then postcard.
fn encode_frame<T: Serialize>(value: &T, frame: &mut Vec<u8>) -> Result<(), String> {
    frame.clear();
    frame.resize(MAX_FRAME_BYTES + 2, 0);
    let len = postcard::to_slice(value, &mut frame[2..])
        .map_err(|e| format!("encode: {e}"))?
        .len();
    frame[..2].copy_from_slice(&(len as u16).to_le_bytes());
    frame.truncate(len + 2);
    Ok(())
}

/// A subscriber on a stream socket: connects (retrying until the publisher
/// listens) and decodes frames from a reusable buffer. Its state is shared
/// with the waker that watches it.
pub struct SocketSource<K: SocketKind> {
    state: Rc<RefCell<SocketState<K>>>,
}

/// What a socket subscriber holds: the connection and the bytes read.
pub struct SocketState<K: SocketKind> {
    addr: K::Addr,
    stream: K::Stream,
    buffer: Vec<u8>,
    start: usize,
    end: usize,
    eof: bool,
}

impl<K: SocketKind> SocketSource<K> {
    /// A subscriber of `addr`, connected, retrying for at most `timeout`.
    pub fn connect(addr: K::Addr, timeout: Duration) -> Result<Self, LinkError> {
        let start = Instant::now();
        let stream = loop {
            match K::connect(&addr) {
                Ok(s) => break s,
                Err(e) if start.elapsed() >= timeout => {
                    return Err(io(format!("connect to {addr:?} within {timeout:?}"))(e));
                }
                Err(_) => std::thread::sleep(Duration::from_millis(2)),
            }
        };
        K::configure(&stream).map_err(io(format!("configure connection to {addr:?}")))?;
        Ok(Self {
            state: Rc::new(RefCell::new(SocketState {
                addr,
                stream,
                buffer: vec![0; 64 * 1024],
                start: 0,
                end: 0,
                eof: false,
            })),
        })
    }
}

impl<K: SocketKind> SocketState<K> {
    /// A whole frame waiting in the buffer, decoded.
    fn buffered<T: DeserializeOwned>(&mut self) -> Result<Option<T>, LinkError> {
        let have = self.end - self.start;
        if have < 2 {
            return Ok(None);
        }
        let len =
            u16::from_le_bytes([self.buffer[self.start], self.buffer[self.start + 1]]) as usize;
        if len > MAX_FRAME_BYTES {
            return Err(LinkError::Frame {
                endpoint: format!("{:?}", self.addr),
                detail: format!("length {len} is over the {MAX_FRAME_BYTES}-byte limit"),
            });
        }
        if have < 2 + len {
            return Ok(None);
        }
        let body = &self.buffer[self.start + 2..self.start + 2 + len];
        let value = postcard::from_bytes(body).map_err(|e| LinkError::Frame {
            endpoint: format!("{:?}", self.addr),
            detail: e.to_string(),
        })?;
        self.start += 2 + len;
        Ok(Some(value))
    }

    /// Reads what the socket has without blocking; false if nothing came.
    fn fill(&mut self) -> Result<bool, LinkError> {
        if self.eof {
            return Ok(false);
        }
        if self.start == self.end {
            (self.start, self.end) = (0, 0);
        } else if self.end == self.buffer.len() {
            self.buffer.copy_within(self.start..self.end, 0);
            (self.start, self.end) = (0, self.end - self.start);
        }
        match self.stream.read(&mut self.buffer[self.end..]) {
            Ok(0) => {
                self.eof = true;
                Ok(false)
            }
            Ok(n) => {
                self.end += n;
                Ok(true)
            }
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::Interrupted
                ) =>
            {
                Ok(false)
            }
            // A reset is the publisher going away, like an end of stream.
            Err(e) if e.kind() == std::io::ErrorKind::ConnectionReset => {
                self.eof = true;
                Ok(false)
            }
            Err(e) => Err(io(format!("read from {:?}", self.addr))(e)),
        }
    }

    fn has_frame(&self) -> bool {
        let have = self.end - self.start;
        have >= 2 && {
            let len =
                u16::from_le_bytes([self.buffer[self.start], self.buffer[self.start + 1]]) as usize;
            have >= 2 + len.min(MAX_FRAME_BYTES + 1)
        }
    }
}

impl<K: SocketKind, T: DeserializeOwned> Source<T> for SocketSource<K> {
    fn try_receive(&mut self) -> Result<Option<T>, LinkError> {
        let mut state = self.state.borrow_mut();
        loop {
            if let Some(v) = state.buffered()? {
                return Ok(Some(v));
            }
            if !state.fill()? {
                return Ok(None);
            }
        }
    }
}

/// One socket subscription as a waker watches it.
trait SocketInput {
    fn pending(&self) -> Result<bool, LinkError>;
    fn gone(&self) -> bool;
    fn fd(&self) -> std::cell::Ref<'_, dyn AsFd + '_>;
}

impl<K: SocketKind> SocketInput for RefCell<SocketState<K>> {
    fn pending(&self) -> Result<bool, LinkError> {
        let mut state = self.borrow_mut();
        if state.has_frame() {
            return Ok(true);
        }
        state.fill()?;
        Ok(state.has_frame())
    }

    fn gone(&self) -> bool {
        let state = self.borrow();
        state.eof && !state.has_frame()
    }

    fn fd(&self) -> std::cell::Ref<'_, dyn AsFd + '_> {
        std::cell::Ref::map(self.borrow(), |s| &s.stream as &dyn AsFd)
    }
}

/// The sockets a consumer's waker watches.
#[derive(Default)]
pub struct SocketInputs {
    inputs: Vec<Rc<dyn SocketInput>>,
}

impl SocketInputs {
    /// Watches `source` (input number: the count watched before it).
    pub fn watch<K: SocketKind + 'static>(&mut self, source: &SocketSource<K>) {
        self.inputs.push(source.state.clone());
    }
}

impl Inputs for SocketInputs {
    fn pending(&mut self) -> Result<bool, LinkError> {
        for i in &self.inputs {
            if i.pending()? {
                return Ok(true);
            }
        }
        Ok(false)
    }

    fn gone(&mut self) -> bool {
        !self.inputs.is_empty() && self.inputs.iter().all(|i| i.gone())
    }

    fn block(&mut self, timeout: Duration) -> Result<(), LinkError> {
        // poll(2) on every socket at once.
        let held: Vec<std::cell::Ref<'_, dyn AsFd + '_>> =
            self.inputs.iter().map(|i| i.fd()).collect();
        let mut fds: Vec<rustix::event::PollFd<'_>> = held
            .iter()
            .map(|fd| {
                rustix::event::PollFd::from_borrowed_fd(fd.as_fd(), rustix::event::PollFlags::IN)
            })
            .collect();
        let t = rustix::time::Timespec {
            tv_sec: timeout.as_secs() as i64,
            tv_nsec: i64::from(timeout.subsec_nanos()),
        };
        match rustix::event::poll(&mut fds, Some(&t)) {
            Ok(_) | Err(rustix::io::Errno::INTR) => Ok(()),
            Err(e) => Err(io("poll the sockets")(e.into())),
        }
    }
}
