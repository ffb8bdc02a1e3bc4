//! The TCP side: a non-blocking listener and its clients. Nothing here waits:
//! a client that stalls fills only its own queue and is dropped when that is
//! full; a client that sends something malformed is closed alone; both are
//! counted by reason.

use std::collections::BTreeMap;
use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};

use anyhow::{Context, Result};
use igtl::{Decoder, Limits, Message};
use igtl_bridge::{Outgoing, in_version};

/// Largest message accepted from a client: viewers send queries and
/// statuses, never large bodies.
const MAX_CLIENT_BODY: u64 = 64 * 1024;
/// The socket send buffer asked for each client (Linux doubles it).
const KERNEL_SEND_BUFFER: usize = 64 * 1024;
/// Bytes read from one client per pass.
const READ_CHUNK: usize = 16 * 1024;

struct Client {
    id: ClientId,
    stream: TcpStream,
    peer: SocketAddr,
    queued: Vec<u8>,
    decoder: Decoder,
    /// The header version it is sent: 1 until it has sent a version-2
    /// message (as PLUS does), unless the server forces one.
    version: u16,
    /// Whether it has sent a version-2 message.
    sent_version_2: bool,
}

/// A client, for as long as it is connected (never reused).
pub type ClientId = u64;

/// A message a client sent, with when it was read.
pub struct Received {
    /// Who sent it.
    pub client: ClientId,
    /// Its address.
    pub peer: SocketAddr,
    /// The message.
    pub message: Message,
    /// When it was decoded (ns, monotonic).
    pub received_ns: u64,
}

/// Why a client went away, for the report.
fn close_reason(e: &std::io::Error) -> &'static str {
    match e.kind() {
        ErrorKind::ConnectionReset | ErrorKind::BrokenPipe | ErrorKind::ConnectionAborted => {
            "disconnected"
        }
        _ => "io_error",
    }
}

/// The listener, its clients, and what happened to them.
pub struct Server {
    listener: TcpListener,
    clients: Vec<Client>,
    max_clients: usize,
    max_queued_bytes: usize,
    scratch: Vec<u8>,
    read_buffer: Vec<u8>,
    accepted: u64,
    closed: BTreeMap<String, u64>,
    received: BTreeMap<String, u64>,
    /// The header version every client is sent, if forced (`--header-version`).
    forced_version: Option<u16>,
    /// Clients that went away since the last [`Server::take_gone`].
    gone: Vec<ClientId>,
    upgraded: u64,
    scratch_v1: Vec<u8>,
}

impl Server {
    /// Listens on `address`; a client with more than `max_queued_bytes`
    /// waiting to be sent counts as stalled.
    /// `forced_version` sends every client that header version; without it,
    /// each gets version 1 until it has sent version 2.
    pub fn bind(
        address: SocketAddr,
        max_clients: usize,
        max_queued_bytes: usize,
        forced_version: Option<u16>,
    ) -> Result<Self> {
        let listener =
            TcpListener::bind(address).with_context(|| format!("cannot listen on {address}"))?;
        listener
            .set_nonblocking(true)
            .context("cannot make the listener non-blocking")?;
        Ok(Self {
            listener,
            clients: Vec::new(),
            max_clients,
            max_queued_bytes,
            scratch: Vec::with_capacity(4096),
            read_buffer: vec![0; READ_CHUNK],
            accepted: 0,
            closed: BTreeMap::new(),
            received: BTreeMap::new(),
            forced_version,
            gone: Vec::new(),
            upgraded: 0,
            scratch_v1: Vec::with_capacity(4096),
        })
    }

    /// The address listened on.
    pub fn local_addr(&self) -> Result<SocketAddr> {
        self.listener.local_addr().context("listener address")
    }

    fn count_close(&mut self, reason: &str) {
        *self.closed.entry(reason.to_string()).or_default() += 1;
    }

    /// Takes every pending connection, queueing `greeting()` for each.
    pub fn accept(&mut self, greeting: impl Fn() -> Vec<Outgoing>) {
        loop {
            match self.listener.accept() {
                Ok((stream, peer)) => {
                    if self.clients.len() >= self.max_clients {
                        eprintln!(
                            "igtl-bridge: refused {peer}: already {} clients",
                            self.clients.len()
                        );
                        self.count_close("too_many_clients");
                        continue;
                    }
                    if let Err(e) = stream.set_nonblocking(true) {
                        eprintln!("igtl-bridge: dropped {peer}: {e}");
                        self.count_close("io_error");
                        continue;
                    }
                    let _ = stream.set_nodelay(true);
                    // A bounded kernel buffer: what a slow client has not
                    // read piles up in our queue, where it is seen and
                    // bounded, not in megabytes of autotuned socket buffer.
                    let _ = rustix::net::sockopt::set_socket_send_buffer_size(
                        &stream,
                        KERNEL_SEND_BUFFER,
                    );
                    self.accepted += 1;
                    eprintln!("igtl-bridge: client {peer} connected");
                    let mut client = Client {
                        id: self.accepted,
                        stream,
                        peer,
                        queued: Vec::new(),
                        decoder: Decoder::new(Limits {
                            max_body_bytes: MAX_CLIENT_BODY,
                        }),
                        version: self.forced_version.unwrap_or(1),
                        sent_version_2: false,
                    };
                    for o in greeting() {
                        // The bridge's own messages always encode.
                        let m = in_version(&o.message, client.version);
                        if igtl::encode(&m, &mut client.queued).is_err() {
                            client.queued.clear();
                        }
                    }
                    self.clients.push(client);
                }
                Err(e) if e.kind() == ErrorKind::WouldBlock => return,
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                Err(e) => {
                    eprintln!("igtl-bridge: accept failed: {e}");
                    return;
                }
            }
        }
    }

    /// Queues `messages` for every client; false when there is none. A
    /// client whose queue would pass the limit is dropped as stalled.
    pub fn broadcast(&mut self, messages: &[Outgoing]) -> bool {
        if self.clients.is_empty() || messages.is_empty() {
            return !self.clients.is_empty() && !messages.is_empty();
        }
        // Encoded once per header version that some client is sent.
        self.scratch.clear();
        self.scratch_v1.clear();
        let (mut v1, mut v2) = (false, false);
        for c in &self.clients {
            v1 |= c.version == 1;
            v2 |= c.version >= 2;
        }
        for o in messages {
            for (wanted, version, out) in
                [(v1, 1u16, &mut self.scratch_v1), (v2, 2, &mut self.scratch)]
            {
                if !wanted {
                    continue;
                }
                if let Err(e) = igtl::encode(&in_version(&o.message, version), out) {
                    eprintln!("igtl-bridge: cannot encode {}: {e}", o.message.device_name);
                }
            }
        }
        let mut stalled = Vec::new();
        for (i, c) in self.clients.iter_mut().enumerate() {
            let bytes = if c.version == 1 {
                &self.scratch_v1
            } else {
                &self.scratch
            };
            if c.queued.len() + bytes.len() > self.max_queued_bytes {
                stalled.push(i);
            } else {
                c.queued.extend_from_slice(bytes);
            }
        }
        for i in stalled.into_iter().rev() {
            let c = self.clients.swap_remove(i);
            eprintln!(
                "igtl-bridge: dropped {}: {} bytes queued and not read (stalled)",
                c.peer,
                c.queued.len()
            );
            self.gone.push(c.id);
            self.count_close("stalled");
        }
        !self.clients.is_empty()
    }

    /// Queues `messages` for one client, in its header version.
    pub fn send_to(&mut self, client: ClientId, messages: &[igtl::Message]) {
        let Some(c) = self.clients.iter_mut().find(|c| c.id == client) else {
            return;
        };
        for m in messages {
            if let Err(e) = igtl::encode(&in_version(m, c.version), &mut c.queued) {
                eprintln!("igtl-bridge: cannot encode {}: {e}", m.device_name);
            }
        }
    }

    /// The clients that went away since the last call.
    pub fn take_gone(&mut self) -> Vec<ClientId> {
        std::mem::take(&mut self.gone)
    }

    /// Writes what each client's socket takes now.
    pub fn flush(&mut self) {
        let mut gone = Vec::new();
        for (i, c) in self.clients.iter_mut().enumerate() {
            while !c.queued.is_empty() {
                match c.stream.write(&c.queued) {
                    Ok(0) => {
                        gone.push((i, "disconnected"));
                        break;
                    }
                    Ok(n) => {
                        c.queued.drain(..n);
                    }
                    Err(e) if e.kind() == ErrorKind::WouldBlock => break,
                    Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                    Err(e) => {
                        gone.push((i, close_reason(&e)));
                        break;
                    }
                }
            }
        }
        self.remove(gone);
    }

    /// Reads what clients sent, into `received`: counted by type; anything
    /// malformed closes that client only. A client that sends a version-2
    /// message is sent version 2 from then on (unless the version is forced).
    pub fn read(&mut self, received: &mut Vec<Received>) {
        let mut gone = Vec::new();
        for (i, c) in self.clients.iter_mut().enumerate() {
            loop {
                match c.stream.read(&mut self.read_buffer) {
                    Ok(0) => {
                        let reason = match c.decoder.finish() {
                            Ok(()) => "disconnected".to_string(),
                            Err(e) => {
                                eprintln!("igtl-bridge: client {}: {e}", c.peer);
                                e.kind().to_string()
                            }
                        };
                        gone.push((i, reason));
                        break;
                    }
                    Ok(n) => {
                        c.decoder.extend(&self.read_buffer[..n]);
                        let failed = loop {
                            match c.decoder.next_message() {
                                Ok(Some(m)) => {
                                    *self
                                        .received
                                        .entry(m.content.type_name().to_string())
                                        .or_default() += 1;
                                    if m.version >= 2 && !c.sent_version_2 {
                                        c.sent_version_2 = true;
                                        let sent = match self.forced_version {
                                            None => {
                                                c.version = 2;
                                                self.upgraded += 1;
                                                "it is sent version 2 from now on"
                                            }
                                            Some(_) => "it is still sent the forced version",
                                        };
                                        eprintln!(
                                            "igtl-bridge: client {} sends header version 2: {sent}",
                                            c.peer
                                        );
                                    }
                                    received.push(Received {
                                        client: c.id,
                                        peer: c.peer,
                                        message: m,
                                        received_ns: shared_types::clock::monotonic_ns(),
                                    });
                                }
                                Ok(None) => break None,
                                Err(e) => break Some(e),
                            }
                        };
                        if let Some(e) = failed {
                            eprintln!(
                                "igtl-bridge: closing {}: {e} (other clients are served on)",
                                c.peer
                            );
                            gone.push((i, e.kind().to_string()));
                            break;
                        }
                    }
                    Err(e) if e.kind() == ErrorKind::WouldBlock => break,
                    Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                    Err(e) => {
                        gone.push((i, close_reason(&e).to_string()));
                        break;
                    }
                }
            }
        }
        self.remove(gone);
    }

    fn remove<R: AsRef<str>>(&mut self, mut gone: Vec<(usize, R)>) {
        gone.sort_by_key(|(i, _)| *i);
        gone.dedup_by_key(|(i, _)| *i);
        for (i, reason) in gone.into_iter().rev() {
            let c = self.clients.swap_remove(i);
            self.gone.push(c.id);
            if reason.as_ref() == "disconnected" {
                eprintln!("igtl-bridge: client {} disconnected", c.peer);
            }
            self.count_close(reason.as_ref());
        }
    }

    /// Sends what is queued (briefly) and closes every client.
    pub fn close_all(&mut self) {
        for c in &mut self.clients {
            let _ = c.stream.set_nonblocking(false);
            let _ = c
                .stream
                .set_write_timeout(Some(std::time::Duration::from_millis(200)));
            let _ = c.stream.write_all(&c.queued);
            let _ = c.stream.shutdown(std::net::Shutdown::Both);
        }
        let n = self.clients.len() as u64;
        self.clients.clear();
        if n > 0 {
            *self.closed.entry("bridge_stopped".into()).or_default() += n;
        }
    }

    /// Clients accepted and closed (by reason), and messages received (by type).
    pub fn report(&self) -> serde_json::Value {
        serde_json::json!({
            "accepted": self.accepted,
            "closed": self.closed,
            "received": self.received,
            "connected": self.clients.len(),
            "upgraded_to_version_2": self.upgraded,
            "forced_version": self.forced_version,
        })
    }
}
