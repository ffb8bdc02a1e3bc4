//! The TCP side: a non-blocking listener and its clients. Nothing here waits:
//! a client that stalls fills only its own queue and is dropped when that is
//! full or has not drained for a bound; a client that sends something
//! malformed is closed alone; both are counted by reason.
//!
//! A slot is held by doing one's part, on a clock the caller gives: a
//! connection to the control port that sends no command within the first
//! message's deadline is closed (`idle`), a message that is not whole within
//! its deadline closes its sender (`slow_message`), and when the port is
//! full the oldest connection that has not yet shown itself (no command on
//! the control port, no valid message on the viewers') gives way to the new
//! one (`gave_way`) before any is refused (`too_many_clients`). A
//! connection that has shown itself is never displaced by a stranger.
//!
//! A TLS port (`crate::tls`) adds its own bound: a handshake not done
//! within `handshake_ns` closes (`tls_handshake_timeout`), one that fails
//! closes at once, counted by why (`tls_no_certificate`, `tls_unknown_ca`,
//! `tls_not_tls`, …), so a stranger without a certificate never holds a
//! slot past its handshake. Each client's role comes from its certificate;
//! without TLS every client is an operator, as before (this host's, or an
//! unauthenticated network's by `--insecure-network`).

use std::collections::BTreeMap;
use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};

use anyhow::{Context, Result};
use igtl::{Decoder, Limits, Message};
use igtl_bridge::{Outgoing, in_version};
use rustls::ServerConnection;
use shared_types::figures::ClientFigures;

use transport::tls::{Role, Tls};

/// Largest message accepted from a client: viewers send queries and
/// statuses, never large bodies.
const MAX_CLIENT_BODY: u64 = 64 * 1024;
/// The socket send buffer asked for each client (Linux doubles it).
const KERNEL_SEND_BUFFER: usize = 64 * 1024;
/// Bytes read from one client per pass.
const READ_CHUNK: usize = 16 * 1024;
/// Plaintext handed to a TLS connection at a time: what it holds unsent
/// stays small, and the queue's bound and stall rule see the rest.
const TLS_CHUNK: usize = 16 * 1024;

struct Client {
    id: ClientId,
    stream: TcpStream,
    /// The TLS side of a TLS port's connection.
    tls: Option<Box<ServerConnection>>,
    /// Its role and who its certificate says it is: at once without TLS,
    /// once its handshake is done with it.
    who: Option<(Role, String)>,
    peer: SocketAddr,
    queued: Vec<u8>,
    decoder: Decoder,
    /// When it connected (ns, the caller's clock).
    connected_ns: u64,
    /// Whether it has shown itself: the port's first valid message.
    shown: bool,
    /// Since when it has held part of a message.
    mid_message_since_ns: Option<u64>,
    /// Since when its queue has waited without a byte taken.
    unsent_since_ns: Option<u64>,
    /// The header version it is sent: 1 until it has sent a version-2
    /// message (as PLUS does), unless the server forces one.
    version: u16,
    /// Whether it has sent a version-2 message.
    sent_version_2: bool,
}

impl Client {
    /// What a whole message it sent says of it: whether it has shown
    /// itself, and whether it speaks header version 2 (as 3D Slicer
    /// announces): then it is sent version 2, unless one is forced. Whether
    /// it was upgraded now.
    fn took(&mut self, m: &Message, port: Port, forced_version: Option<u16>) -> bool {
        self.shown |= match port {
            Port::Viewers => true,
            Port::Control { is_command } => is_command(m),
        };
        if m.version < 2 || self.sent_version_2 {
            return false;
        }
        self.sent_version_2 = true;
        let upgraded = forced_version.is_none();
        if upgraded {
            self.version = 2;
        }
        let sent = if upgraded {
            "it is sent version 2 from now on"
        } else {
            "it is still sent the forced version"
        };
        eprintln!(
            "igtl-bridge: client {} sends header version 2: {sent}",
            self.peer
        );
        upgraded
    }
}

impl Client {
    /// A connection just accepted at `now_ns`, sent header `version`.
    /// Without TLS, whoever reaches the port may command.
    fn new(
        (id, stream, peer): (ClientId, TcpStream, SocketAddr),
        tls: Option<Box<ServerConnection>>,
        version: u16,
        now_ns: u64,
    ) -> Self {
        let who = tls.is_none().then(|| (Role::Operator, peer.to_string()));
        Self {
            id,
            stream,
            tls,
            who,
            peer,
            queued: Vec::new(),
            decoder: Decoder::new(Limits {
                max_body_bytes: MAX_CLIENT_BODY,
            }),
            version,
            sent_version_2: false,
            connected_ns: now_ns,
            shown: false,
            mid_message_since_ns: None,
            unsent_since_ns: None,
        }
    }

    /// The whole messages its decoder holds, into `received` (counted by
    /// type, and its header version upgraded as it announces one): how
    /// many, or the error that ends it.
    fn take_messages(
        &mut self,
        (port, forced_version, who): (Port, Option<u16>, &(Role, String)),
        (by_type, upgraded): (&mut BTreeMap<String, u64>, &mut u64),
        received: &mut Vec<Received>,
    ) -> Result<usize, igtl::DecodeError> {
        let mut n = 0;
        while let Some(m) = self.decoder.next_message()? {
            n += 1;
            *by_type
                .entry(m.content.type_name().to_string())
                .or_default() += 1;
            if self.took(&m, port, forced_version) {
                *upgraded += 1;
            }
            received.push(Received {
                client: self.id,
                who: who.clone(),
                message: m,
                received_ns: shared_types::clock::monotonic_ns(),
            });
        }
        Ok(n)
    }
}

/// A client, for as long as it is connected (never reused).
pub type ClientId = u64;

/// The deadlines a connection is held to (ns).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Deadlines {
    /// The control port's first command.
    pub first_message_ns: u64,
    /// A message, from its first byte to its last.
    pub message_ns: u64,
    /// A send queue that takes no byte.
    pub stalled_ns: u64,
    /// A TLS handshake, from the connection.
    pub handshake_ns: u64,
}

impl From<&robot_model::IgtlConfig> for Deadlines {
    fn from(c: &robot_model::IgtlConfig) -> Self {
        let ns = |ms: f64| (ms * 1e6) as u64;
        Self {
            first_message_ns: ns(c.first_message_ms),
            message_ns: ns(c.message_ms),
            stalled_ns: ns(c.stalled_ms),
            handshake_ns: ns(c.handshake_ms),
        }
    }
}

/// What a connection shows itself by: the port it came to.
#[derive(Debug, Clone, Copy)]
pub enum Port {
    /// The viewers' (or, without control, the only) port: any valid message.
    /// A viewer that only reads its streams never shows itself: it keeps its
    /// slot until a newcomer finds the port full, or it stops reading.
    Viewers,
    /// The control port: a command, by `is_command`, within the first
    /// message's deadline.
    Control {
        /// Whether a message is a command.
        is_command: fn(&Message) -> bool,
    },
}

/// A message a client sent, with when it was read.
pub struct Received {
    /// Who sent it.
    pub client: ClientId,
    /// What it may do, and who it is: its certificate's subject and
    /// address, or its address without TLS.
    pub who: (Role, String),
    /// The message.
    pub message: Message,
    /// When it was decoded (ns, monotonic).
    pub received_ns: u64,
}

/// Connections taken from the accept queue per pass: a flood of them must
/// not keep the loop from its clients' streams.
const ACCEPTS_PER_PASS: usize = 32;

/// The log's lines about connections, a few of each kind: a flood of
/// strangers would otherwise write a line each (the counts are the
/// report's).
#[derive(Default)]
struct Telling {
    told: BTreeMap<&'static str, u64>,
}

impl Telling {
    /// Lines of one kind written in full before they thin out.
    const IN_FULL: u64 = 20;

    /// Writes `line` (of kind `key`): the first [`Telling::IN_FULL`], then
    /// one in a thousand with how many there were.
    fn say(&mut self, key: &'static str, line: impl FnOnce() -> String) {
        let n = self.told.entry(key).or_default();
        *n += 1;
        if *n <= Self::IN_FULL {
            eprintln!("igtl-bridge: {}", line());
        } else if *n % 1000 == 0 {
            eprintln!("igtl-bridge: {} ({n} such so far)", line());
        }
    }
}

/// Why a client's bytes could not be read.
enum ReadFailure {
    /// The socket's.
    Io(std::io::Error),
    /// The TLS's: the handshake refused it, or a record was bad.
    Tls(rustls::Error),
}

/// Reads plaintext from `c` into `buf`: from its socket, or through its
/// TLS (reading and processing records until plaintext comes, the socket
/// would block, or the peer closed). 0: the peer closed.
fn read_plain(c: &mut Client, buf: &mut [u8]) -> Result<usize, ReadFailure> {
    let Some(tls) = c.tls.as_mut() else {
        return c.stream.read(buf).map_err(ReadFailure::Io);
    };
    loop {
        match tls.reader().read(buf) {
            Ok(n) => return Ok(n),
            Err(e) if e.kind() == ErrorKind::WouldBlock => {}
            // Closed without close_notify: as a plain TCP close.
            Err(e) if e.kind() == ErrorKind::UnexpectedEof => return Ok(0),
            Err(e) => return Err(ReadFailure::Io(e)),
        }
        match tls.read_tls(&mut c.stream) {
            Ok(0) => return Ok(0),
            Ok(_) => {
                if let Err(e) = tls.process_new_packets() {
                    // The alert that says why, if the socket takes it.
                    let _ = tls.write_tls(&mut c.stream);
                    return Err(ReadFailure::Tls(e));
                }
            }
            Err(e) => return Err(ReadFailure::Io(e)),
        }
    }
}

/// Writes what `c`'s socket takes of its queue (through its TLS, once its
/// handshake is done, and the handshake's own records before). Whether a
/// byte was taken, or why the client is gone.
fn send_queued(c: &mut Client) -> Result<bool, &'static str> {
    let mut taken = false;
    let Some(tls) = c.tls.as_mut() else {
        while !c.queued.is_empty() {
            match c.stream.write(&c.queued) {
                Ok(0) => return Err("disconnected"),
                Ok(n) => {
                    c.queued.drain(..n);
                    taken = true;
                }
                Err(e) if e.kind() == ErrorKind::WouldBlock => break,
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                Err(e) => return Err(close_reason(&e)),
            }
        }
        return Ok(taken);
    };
    loop {
        while tls.wants_write() {
            match tls.write_tls(&mut c.stream) {
                Ok(0) => return Err("disconnected"),
                Ok(_) => taken = true,
                Err(e) if e.kind() == ErrorKind::WouldBlock => return Ok(taken),
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                Err(e) => return Err(close_reason(&e)),
            }
        }
        if tls.is_handshaking() || c.queued.is_empty() {
            return Ok(taken);
        }
        let n = c.queued.len().min(TLS_CHUNK);
        // Into the connection's own buffer: it never refuses.
        if tls.writer().write_all(&c.queued[..n]).is_err() {
            return Err("io_error");
        }
        c.queued.drain(..n);
    }
}

/// Gives `c` its role once its TLS handshake is done (once), said and
/// counted.
fn authenticate(
    c: &mut Client,
    setup: Option<&Tls>,
    telling: &mut Telling,
    authenticated: &mut BTreeMap<&'static str, u64>,
) {
    let (None, Some(tls), Some(setup)) = (&c.who, c.tls.as_deref(), setup) else {
        return;
    };
    if tls.is_handshaking() {
        return;
    }
    let (role, subject) = setup.role_of(tls);
    let peer = c.peer;
    telling.say("authenticated", || {
        format!("client {peer} is {subject}: {}", role.name())
    });
    *authenticated.entry(role.name()).or_default() += 1;
    c.who = Some((role, format!("{subject} at {peer}")));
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
    port: Port,
    deadlines: Deadlines,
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
    telling: Telling,
    /// TLS on this port: its configuration and operators.
    tls: Option<Tls>,
    /// Handshakes done, by the role they gave.
    authenticated: BTreeMap<&'static str, u64>,
}

impl Server {
    /// Listens on `address`; a client with more than `max_queued_bytes`
    /// waiting to be sent counts as stalled.
    /// `forced_version` sends every client that header version; without it,
    /// each gets version 1 until it has sent version 2. With `tls`, every
    /// connection is TLS 1.3 with a client certificate.
    pub fn bind(
        address: SocketAddr,
        (port, deadlines): (Port, Deadlines),
        (max_clients, max_queued_bytes): (usize, usize),
        forced_version: Option<u16>,
        tls: Option<Tls>,
    ) -> Result<Self> {
        let listener =
            TcpListener::bind(address).with_context(|| format!("cannot listen on {address}"))?;
        listener
            .set_nonblocking(true)
            .context("cannot make the listener non-blocking")?;
        Ok(Self {
            listener,
            port,
            deadlines,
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
            telling: Telling::default(),
            tls,
            authenticated: BTreeMap::new(),
        })
    }

    /// The address listened on.
    pub fn local_addr(&self) -> Result<SocketAddr> {
        self.listener.local_addr().context("listener address")
    }

    fn count_close(&mut self, reason: &str) {
        *self.closed.entry(reason.to_string()).or_default() += 1;
    }

    /// Takes every pending connection at `now_ns`, queueing `greeting()`
    /// for each. A full port makes room by its oldest connection that has
    /// not shown itself; with none, the newcomer is refused.
    pub fn accept(&mut self, now_ns: u64, greeting: impl Fn() -> Vec<Outgoing>) {
        for _ in 0..ACCEPTS_PER_PASS {
            match self.listener.accept() {
                Ok((stream, peer)) => {
                    if self.clients.len() >= self.max_clients {
                        let stranger = (0..self.clients.len())
                            .filter(|&i| !self.clients[i].shown)
                            .min_by_key(|&i| self.clients[i].connected_ns);
                        let Some(i) = stranger else {
                            let n = self.clients.len();
                            self.telling.say("too_many_clients", || {
                                format!("refused {peer}: already {n} clients, each shown to be one")
                            });
                            self.count_close("too_many_clients");
                            continue;
                        };
                        let old = self.clients[i].peer;
                        self.telling.say("gave_way", || {
                            format!("{old} gives way to {peer}: the port is full and it has not shown itself")
                        });
                        self.remove(vec![(i, "gave_way")]);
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
                    let tls = match self.tls.as_ref().map(Tls::accept).transpose() {
                        Ok(tls) => tls.map(Box::new),
                        Err(e) => {
                            eprintln!("igtl-bridge: dropped {peer}: TLS: {e}");
                            self.count_close("io_error");
                            continue;
                        }
                    };
                    self.accepted += 1;
                    self.telling
                        .say("connected", || format!("client {peer} connected"));
                    let mut client = Client::new(
                        (self.accepted, stream, peer),
                        tls,
                        self.forced_version.unwrap_or(1),
                        now_ns,
                    );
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

    /// Writes what each client's socket takes at `now_ns`.
    pub fn flush(&mut self, now_ns: u64) {
        let mut gone = Vec::new();
        for (i, c) in self.clients.iter_mut().enumerate() {
            let taken = match send_queued(c) {
                Ok(taken) => taken,
                Err(reason) => {
                    gone.push((i, reason));
                    continue;
                }
            };
            c.unsent_since_ns = match (c.queued.is_empty(), taken) {
                (true, _) | (false, true) => (!c.queued.is_empty()).then_some(now_ns),
                (false, false) => c.unsent_since_ns.or(Some(now_ns)),
            };
        }
        self.remove(gone);
    }

    /// Closes, at `now_ns`, each connection past a deadline: a message not
    /// whole (`slow_message`), the control port's first command not sent
    /// (`idle`), a queue that took no byte (`stalled`).
    pub fn expire(&mut self, now_ns: u64) {
        let d = self.deadlines;
        let past = |since: Option<u64>, bound: u64| {
            since.is_some_and(|t| now_ns.saturating_sub(t) >= bound)
        };
        let mut gone = Vec::new();
        for (i, c) in self.clients.iter().enumerate() {
            let handshaking = c.tls.as_ref().is_some_and(|t| t.is_handshaking());
            let reason = if handshaking && past(Some(c.connected_ns), d.handshake_ns) {
                "tls_handshake_timeout"
            } else if past(c.mid_message_since_ns, d.message_ns) {
                "slow_message"
            } else if matches!(self.port, Port::Control { .. })
                && !c.shown
                && past(Some(c.connected_ns), d.first_message_ns)
            {
                "idle"
            } else if past(c.unsent_since_ns, d.stalled_ns) {
                "stalled"
            } else {
                continue;
            };
            let peer = c.peer;
            self.telling.say(reason, || {
                format!("closing {peer}: {reason} past its deadline")
            });
            gone.push((i, reason));
        }
        self.remove(gone);
    }

    /// Reads what clients sent, into `received`: counted by type; anything
    /// malformed closes that client only. A client that sends a version-2
    /// message is sent version 2 from then on (unless the version is forced).
    pub fn read(&mut self, now_ns: u64, received: &mut Vec<Received>) {
        let mut gone = Vec::new();
        let port = self.port;
        for (i, c) in self.clients.iter_mut().enumerate() {
            let mut whole = false;
            loop {
                match read_plain(c, &mut self.read_buffer) {
                    Ok(0) => {
                        let reason = if c.who.is_none() {
                            // Gone before its handshake was done.
                            "tls_closed_in_handshake".to_string()
                        } else {
                            match c.decoder.finish() {
                                Ok(()) => "disconnected".to_string(),
                                Err(e) => {
                                    let peer = c.peer;
                                    self.telling.say(e.kind(), || format!("client {peer}: {e}"));
                                    e.kind().to_string()
                                }
                            }
                        };
                        gone.push((i, reason));
                        break;
                    }
                    Ok(n) => {
                        authenticate(
                            c,
                            self.tls.as_ref(),
                            &mut self.telling,
                            &mut self.authenticated,
                        );
                        let Some(who) = c.who.clone() else {
                            // No plaintext comes before the handshake is done.
                            continue;
                        };
                        c.decoder.extend(&self.read_buffer[..n]);
                        let decoded = c.take_messages(
                            (port, self.forced_version, &who),
                            (&mut self.received, &mut self.upgraded),
                            received,
                        );
                        whole |= decoded.as_ref().is_ok_and(|&n| n > 0);
                        if let Err(e) = decoded {
                            let peer = c.peer;
                            self.telling.say(e.kind(), || {
                                format!("closing {peer}: {e} (other clients are served on)")
                            });
                            gone.push((i, e.kind().to_string()));
                            break;
                        }
                    }
                    Err(ReadFailure::Io(e)) if e.kind() == ErrorKind::WouldBlock => break,
                    Err(ReadFailure::Io(e)) if e.kind() == ErrorKind::Interrupted => continue,
                    Err(ReadFailure::Io(e)) => {
                        gone.push((i, close_reason(&e).to_string()));
                        break;
                    }
                    Err(ReadFailure::Tls(e)) => {
                        let reason = transport::tls::refusal(&e);
                        let peer = c.peer;
                        self.telling
                            .say(reason, || format!("refused {peer}: TLS: {e} ({reason})"));
                        gone.push((i, reason.to_string()));
                        break;
                    }
                }
            }
            // A handshake done without plaintext yet (a viewer that only reads).
            authenticate(
                c,
                self.tls.as_ref(),
                &mut self.telling,
                &mut self.authenticated,
            );
            // A message's clock starts at its first byte: anew after one
            // came whole.
            c.mid_message_since_ns = match (c.decoder.mid_message(), whole) {
                (false, _) => None,
                (true, true) => Some(now_ns),
                (true, false) => c.mid_message_since_ns.or(Some(now_ns)),
            };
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
                let peer = c.peer;
                self.telling
                    .say("disconnected", || format!("client {peer} disconnected"));
            }
            self.count_close(reason.as_ref());
        }
    }

    /// Sends what is queued (briefly, and a TLS client's close_notify) and
    /// closes every client.
    pub fn close_all(&mut self) {
        for c in &mut self.clients {
            let _ = c.stream.set_nonblocking(false);
            let _ = c
                .stream
                .set_write_timeout(Some(std::time::Duration::from_millis(200)));
            match c.tls.as_mut() {
                Some(tls) => {
                    if !tls.is_handshaking() {
                        let _ = tls.writer().write_all(&c.queued);
                    }
                    tls.send_close_notify();
                    while tls.wants_write() {
                        if tls.write_tls(&mut c.stream).is_err() {
                            break;
                        }
                    }
                }
                None => {
                    let _ = c.stream.write_all(&c.queued);
                }
            }
            let _ = c.stream.shutdown(std::net::Shutdown::Both);
        }
        let n = self.clients.len() as u64;
        self.clients.clear();
        if n > 0 {
            *self.closed.entry("bridge_stopped".into()).or_default() += n;
        }
    }

    /// Clients accepted and closed (by reason), and messages received (by type).
    pub fn report(&self) -> ClientFigures {
        ClientFigures {
            accepted: self.accepted,
            tls: self.tls.is_some(),
            authenticated: self
                .authenticated
                .iter()
                .map(|(role, n)| (role.to_string(), *n))
                .collect(),
            closed: self.closed.clone(),
            received: self.received.clone(),
            connected: self.clients.len() as u64,
            upgraded_to_version_2: self.upgraded,
            forced_version: self.forced_version,
        }
    }
}

#[cfg(test)]
#[path = "server_tls_tests.rs"]
mod tls_tests;

#[cfg(test)]
#[path = "server_tests.rs"]
mod tests;
