//! The benchmark's one small transport abstraction: a [`Sink`] sends a
//! fixed-size sample to every subscriber, a [`Source`] receives them in order
//! and waits for the next by blocking or by busy-polling.
//!
//! Four implementations sit behind it, and the stages in
//! [`stage`](super::stage) see only the traits, so no transport gets a code
//! path the others lack:
//!
//! - `iceoryx2`: the pipeline's own shared-memory services ([`Outbox`], [`Inbox`]).
//! - `crossbeam`: bounded channels between threads of one process (the in-host floor).
//! - `uds`, `tcp`: Unix domain and TCP loopback stream sockets between processes,
//!   what OpenIGTLink users have today. Each sample is one frame: a
//!   little-endian `u16` length, then the payload in postcard.
//!
//! Delivery semantics are the same everywhere: a subscriber that falls
//! [`SUBSCRIBER_BUFFER`] samples behind loses samples (never the publisher
//! waits), and the gap in `seq` counts them. A source reports
//! [`Wait::Closed`] once its publisher has gone and everything it sent has
//! been received.

use std::fmt::Debug;
use std::io::{Read, Write};
use std::os::fd::AsFd;
use std::path::{Path, PathBuf};
use std::rc::Rc;
use std::time::{Duration, Instant};

use iceoryx2::prelude::{Node, ZeroCopySend, ipc};
use serde::Serialize;
use serde::de::DeserializeOwned;
use shared_types::clock::monotonic_ns;
use shared_types::transport::{
    BlockingWait, Inbox, Outbox, SUBSCRIBER_BUFFER, Services, TransportError, WaitMode, WaitOutcome,
};

/// Largest frame a stream source accepts (bytes); the payloads are a few hundred.
pub const MAX_FRAME_BYTES: usize = 1024;
/// Bytes a stream publisher queues for one slow subscriber before it drops
/// samples for it: the same depth in samples as the shared-memory buffer.
const MAX_PENDING_BYTES: usize = SUBSCRIBER_BUFFER * 400;
/// How often a stream publisher looks for new subscribers.
const ACCEPT_EVERY_NS: u64 = 100_000_000;

/// Which transport.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, clap::ValueEnum)]
pub enum Transport {
    /// iceoryx2 shared memory between processes.
    #[value(name = "iceoryx2")]
    Iceoryx2,
    /// The same, blocking in the iceoryx2 listener's own timed wait (the
    /// choice the default was measured against).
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
    pub const ALL: [Transport; 5] = [
        Transport::Iceoryx2,
        Transport::Iceoryx2Listener,
        Transport::Crossbeam,
        Transport::Uds,
        Transport::Tcp,
    ];

    /// The name used on the command line and in the report.
    pub fn name(self) -> &'static str {
        match self {
            Transport::Iceoryx2 => "iceoryx2",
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
            _ => BlockingWait::Select,
        }
    }

    /// Whether the stages run as separate processes (all but crossbeam).
    pub fn between_processes(self) -> bool {
        self != Transport::Crossbeam
    }
}

/// A transport failure, with what was being done.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// iceoryx2 failed.
    #[error(transparent)]
    Iceoryx2(#[from] TransportError),
    /// A socket call failed.
    #[error("{what}: {source}")]
    Io {
        /// What was being done, with the endpoint.
        what: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// A peer sent a frame that does not decode.
    #[error("{endpoint}: bad frame: {detail}")]
    Frame {
        /// The endpoint it came from.
        endpoint: String,
        /// What is wrong with it.
        detail: String,
    },
}

fn io(what: impl Into<String>) -> impl FnOnce(std::io::Error) -> LinkError {
    let what = what.into();
    move |source| LinkError::Io { what, source }
}

/// Why a wait ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wait {
    /// Something may have arrived: drain the source.
    Ready,
    /// The timeout passed.
    TimedOut,
    /// The publisher has gone and nothing is left (or the process was asked to stop).
    Closed,
}

/// The sending end of a stream of samples.
pub trait Sink<T> {
    /// Sends `value` to every subscriber; returns how many it reached.
    fn send(&mut self, value: T) -> Result<usize, LinkError>;
    /// Subscribers attached now.
    fn subscribers(&mut self) -> usize;
}

/// The receiving end of a stream of samples.
pub trait Source<T> {
    /// The next sample, oldest first, if one is waiting.
    fn try_receive(&mut self) -> Result<Option<T>, LinkError>;
    /// Waits for input as `mode` says, at most `timeout`.
    fn wait(&mut self, mode: WaitMode, timeout: Duration) -> Result<Wait, LinkError>;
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

// ---------------------------------------------------------------- iceoryx2

/// A publisher on an iceoryx2 service.
pub struct IoxSink<T: Debug + Copy + ZeroCopySend + 'static> {
    outbox: Outbox<T>,
}

impl<T: Debug + Copy + ZeroCopySend + 'static> IoxSink<T> {
    /// Opens `stream` for sending on `node`.
    pub fn open(
        node: &Node<ipc::Service>,
        e: &Endpoints,
        stream: Stream,
    ) -> Result<Self, LinkError> {
        Ok(Self {
            outbox: Outbox::open(node, &e.service(stream))?,
        })
    }
}

impl<T: Debug + Copy + ZeroCopySend + 'static> Sink<T> for IoxSink<T> {
    fn send(&mut self, value: T) -> Result<usize, LinkError> {
        Ok(self.outbox.send(value)?)
    }

    fn subscribers(&mut self) -> usize {
        self.outbox.subscribers()
    }
}

/// A subscriber on an iceoryx2 service.
pub struct IoxSource<T: Debug + Copy + ZeroCopySend + 'static> {
    node: Rc<Node<ipc::Service>>,
    inbox: Inbox<T>,
    /// A sample has arrived, so a publisher count of 0 means it has gone.
    seen_publisher: bool,
}

impl<T: Debug + Copy + ZeroCopySend + 'static> IoxSource<T> {
    /// Opens `stream` for a consumer that waits as `mode` says, blocking as
    /// `blocking` says.
    pub fn open(
        node: Rc<Node<ipc::Service>>,
        e: &Endpoints,
        stream: Stream,
        mode: WaitMode,
        blocking: BlockingWait,
    ) -> Result<Self, LinkError> {
        let inbox = Inbox::open_for(&node, &e.service(stream), mode)?.with_blocking_wait(blocking);
        Ok(Self {
            node,
            inbox,
            seen_publisher: false,
        })
    }
}

impl<T: Debug + Copy + ZeroCopySend + 'static> Source<T> for IoxSource<T> {
    fn try_receive(&mut self) -> Result<Option<T>, LinkError> {
        let received = self.inbox.try_receive()?;
        self.seen_publisher |= received.is_some();
        Ok(received)
    }

    fn wait(&mut self, mode: WaitMode, timeout: Duration) -> Result<Wait, LinkError> {
        Ok(match self.inbox.wait(&self.node, mode, timeout)? {
            WaitOutcome::Ready => Wait::Ready,
            WaitOutcome::Terminate => Wait::Closed,
            WaitOutcome::TimedOut => {
                if self.seen_publisher && self.inbox.publishers() == 0 {
                    Wait::Closed
                } else {
                    Wait::TimedOut
                }
            }
        })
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
    /// A sample taken by a blocking wait, handed out first.
    taken: Option<T>,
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
                    taken: None,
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
        if let Some(v) = self.taken.take() {
            return Ok(Some(v));
        }
        Ok(self.receiver.try_recv().ok())
    }

    fn wait(&mut self, mode: WaitMode, timeout: Duration) -> Result<Wait, LinkError> {
        use crossbeam_channel::{RecvTimeoutError, TryRecvError};
        if self.taken.is_some() || !self.receiver.is_empty() {
            return Ok(Wait::Ready);
        }
        match mode {
            WaitMode::Block => Ok(match self.receiver.recv_timeout(timeout) {
                Ok(v) => {
                    self.taken = Some(v);
                    Wait::Ready
                }
                Err(RecvTimeoutError::Timeout) => Wait::TimedOut,
                Err(RecvTimeoutError::Disconnected) => Wait::Closed,
            }),
            WaitMode::Spin => {
                let start = Instant::now();
                let mut polls = 0u32;
                loop {
                    match self.receiver.try_recv() {
                        Ok(v) => {
                            self.taken = Some(v);
                            return Ok(Wait::Ready);
                        }
                        Err(TryRecvError::Disconnected) => return Ok(Wait::Closed),
                        Err(TryRecvError::Empty) => {}
                    }
                    polls = polls.wrapping_add(1);
                    if polls % 1024 == 0 && start.elapsed() >= timeout {
                        return Ok(Wait::TimedOut);
                    }
                    std::hint::spin_loop();
                }
            }
        }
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
/// listens) and decodes frames from a reusable buffer.
pub struct SocketSource<K: SocketKind> {
    addr: K::Addr,
    stream: Option<K::Stream>,
    buffer: Vec<u8>,
    start: usize,
    end: usize,
    eof: bool,
}

impl<K: SocketKind> SocketSource<K> {
    /// A subscriber of `addr`; it connects on its first wait.
    pub fn new(addr: K::Addr) -> Self {
        Self {
            addr,
            stream: None,
            buffer: vec![0; 64 * 1024],
            start: 0,
            end: 0,
            eof: false,
        }
    }

    /// Connects now, retrying for at most `timeout`.
    pub fn connect(&mut self, timeout: Duration) -> Result<(), LinkError> {
        let start = Instant::now();
        loop {
            match K::connect(&self.addr) {
                Ok(s) => {
                    K::configure(&s)
                        .map_err(io(format!("configure connection to {:?}", self.addr)))?;
                    self.stream = Some(s);
                    return Ok(());
                }
                Err(e) if start.elapsed() >= timeout => {
                    return Err(io(format!("connect to {:?} within {timeout:?}", self.addr))(e));
                }
                Err(_) => std::thread::sleep(Duration::from_millis(2)),
            }
        }
    }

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
        let Some(stream) = self.stream.as_mut() else {
            return Ok(false);
        };
        if self.start == self.end {
            (self.start, self.end) = (0, 0);
        } else if self.end == self.buffer.len() {
            self.buffer.copy_within(self.start..self.end, 0);
            (self.start, self.end) = (0, self.end - self.start);
        }
        match stream.read(&mut self.buffer[self.end..]) {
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
        loop {
            if let Some(v) = self.buffered()? {
                return Ok(Some(v));
            }
            if self.eof || !self.fill()? {
                return Ok(None);
            }
        }
    }

    fn wait(&mut self, mode: WaitMode, timeout: Duration) -> Result<Wait, LinkError> {
        if self.stream.is_none() {
            self.connect(timeout)?;
        }
        if self.has_frame() {
            return Ok(Wait::Ready);
        }
        if self.eof {
            return Ok(Wait::Closed);
        }
        match mode {
            WaitMode::Block => {
                let Some(stream) = self.stream.as_ref() else {
                    return Ok(Wait::TimedOut);
                };
                let mut fds = [rustix::event::PollFd::new(
                    stream,
                    rustix::event::PollFlags::IN,
                )];
                let t = rustix::time::Timespec {
                    tv_sec: timeout.as_secs() as i64,
                    tv_nsec: i64::from(timeout.subsec_nanos()),
                };
                match rustix::event::poll(&mut fds, Some(&t)) {
                    Ok(0) => Ok(Wait::TimedOut),
                    Ok(_) => Ok(Wait::Ready),
                    Err(rustix::io::Errno::INTR) => Ok(Wait::TimedOut),
                    Err(e) => Err(io(format!("poll {:?}", self.addr))(e.into())),
                }
            }
            WaitMode::Spin => {
                let start = Instant::now();
                let mut polls = 0u32;
                loop {
                    self.fill()?;
                    if self.has_frame() {
                        return Ok(Wait::Ready);
                    }
                    if self.eof {
                        return Ok(Wait::Closed);
                    }
                    polls = polls.wrapping_add(1);
                    if polls % 64 == 0 && start.elapsed() >= timeout {
                        return Ok(Wait::TimedOut);
                    }
                }
            }
        }
    }
}
