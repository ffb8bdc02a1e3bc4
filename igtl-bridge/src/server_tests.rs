//! Each deadline on a clock the test sets: real sockets on loopback,
//! the server's time given, no sleeps. A read is tried until the
//! kernel has delivered what the test wrote (an I/O wait, not a time).
use super::*;
use igtl::{Content, Timestamp};

const S: u64 = 1_000_000_000;
const DEADLINES: Deadlines = Deadlines {
    first_message_ns: 2 * S,
    message_ns: 2 * S,
    stalled_ns: 3 * S,
    handshake_ns: 2 * S,
};

fn command(m: &Message) -> bool {
    m.device_name.starts_with("CMD_")
}

fn server(port: Port, max_clients: usize, max_queued: usize) -> Server {
    let any = "127.0.0.1:0".parse().unwrap();
    Server::bind(
        any,
        (port, DEADLINES),
        (max_clients, max_queued),
        None,
        None,
    )
    .unwrap()
}

fn connect(s: &Server) -> TcpStream {
    TcpStream::connect(s.local_addr().unwrap()).unwrap()
}

fn encoded(device_name: &str, text: &str) -> Vec<u8> {
    let m = Message::new(
        device_name,
        Timestamp::default(),
        Content::String {
            encoding: 3,
            text: text.into(),
        },
    );
    let mut out = Vec::new();
    igtl::encode(&m, &mut out).unwrap();
    out
}

/// Accepts until `n` clients are in (loopback's handshake is done when
/// `connect` returns, but the accept queue is the kernel's).
fn accept_all(s: &mut Server, now_ns: u64, n: usize) {
    for _ in 0..100_000 {
        s.accept(now_ns, Vec::new);
        if s.clients.len() + s.closed.values().sum::<u64>() as usize >= n {
            return;
        }
        std::thread::yield_now();
    }
    panic!("{} of {n} connections accepted", s.clients.len());
}

/// Reads at `now_ns` until `n` messages have come.
fn read_messages(s: &mut Server, now_ns: u64, n: usize) -> Vec<Received> {
    let mut received = Vec::new();
    for _ in 0..100_000 {
        s.read(now_ns, &mut received);
        if received.len() >= n {
            return received;
        }
        std::thread::yield_now();
    }
    panic!("{} of {n} messages read", received.len());
}

fn closed(s: &Server, reason: &str) -> u64 {
    s.closed.get(reason).copied().unwrap_or(0)
}

#[test]
fn a_control_connection_without_a_command_by_its_deadline_is_closed_as_idle() {
    let mut s = server(
        Port::Control {
            is_command: command,
        },
        16,
        1 << 20,
    );
    let _silent = connect(&s);
    let mut polling = connect(&s);
    let mut navigation = connect(&s);
    accept_all(&mut s, 0, 3);
    // A poll is not a command: it does not keep a control slot.
    polling.write_all(&encoded("GET_STATUS", "")).unwrap();
    navigation
        .write_all(&encoded("CMD_0001", "START_UP"))
        .unwrap();
    read_messages(&mut s, S, 2);
    s.expire(2 * S - 1);
    assert_eq!(s.clients.len(), 3);
    s.expire(2 * S);
    assert_eq!(closed(&s, "idle"), 2, "{:?}", s.closed);
    assert_eq!(s.clients.len(), 1);
    // The navigation's connection has shown itself: no deadline of the
    // first message holds it any more.
    s.expire(3600 * S);
    assert_eq!(s.clients.len(), 1);
}

#[test]
fn a_silent_viewer_keeps_its_slot_and_a_message_not_whole_in_time_closes_its_sender() {
    let mut s = server(Port::Viewers, 16, 1 << 20);
    let _listener = connect(&s);
    let mut slow = connect(&s);
    let mut steady = connect(&s);
    accept_all(&mut s, 0, 3);
    let status = encoded("GET_STATUS", "");
    // A byte a second: the message's clock runs from its first byte.
    slow.write_all(&status[..1]).unwrap();
    // Whole messages, the last one's first half: its clock is its own.
    steady.write_all(&status).unwrap();
    read_messages(&mut s, 0, 1);
    steady.write_all(&status).unwrap();
    read_messages(&mut s, S, 1);
    steady.write_all(&status[..10]).unwrap();
    let steady_peer = steady.local_addr().unwrap();
    for _ in 0..100_000 {
        s.read(S + S / 2, &mut Vec::new());
        let held = |c: &Client| c.peer == steady_peer && c.decoder.mid_message();
        if s.clients.iter().any(held) {
            break;
        }
        std::thread::yield_now();
    }
    s.expire(2 * S - 1);
    assert_eq!(s.clients.len(), 3);
    s.expire(2 * S);
    assert_eq!(closed(&s, "slow_message"), 1, "{:?}", s.closed);
    s.expire(S + S / 2 + 2 * S);
    assert_eq!(closed(&s, "slow_message"), 2, "{:?}", s.closed);
    // The listener sent nothing and is never idle on the viewers' port.
    s.expire(3600 * S);
    assert_eq!(s.clients.len(), 1);
}

#[test]
fn a_full_port_makes_room_by_its_oldest_stranger_and_refuses_only_when_all_have_shown_themselves() {
    let mut s = server(Port::Viewers, 2, 1 << 20);
    let _stranger = connect(&s);
    accept_all(&mut s, 0, 1);
    let mut viewer = connect(&s);
    accept_all(&mut s, S, 2);
    viewer.write_all(&encoded("GET_STATUS", "")).unwrap();
    read_messages(&mut s, S, 1);
    let mut newcomer = connect(&s);
    accept_all(&mut s, 2 * S, 3);
    assert_eq!(closed(&s, "gave_way"), 1, "{:?}", s.closed);
    assert_eq!(
        s.clients.iter().map(|c| c.connected_ns).collect::<Vec<_>>(),
        [S, 2 * S],
        "the oldest stranger went, the viewer stayed"
    );
    newcomer.write_all(&encoded("GET_STATUS", "")).unwrap();
    read_messages(&mut s, 2 * S, 1);
    let _late = connect(&s);
    accept_all(&mut s, 3 * S, 4);
    assert_eq!(closed(&s, "too_many_clients"), 1, "{:?}", s.closed);
    assert_eq!(s.clients.len(), 2);
}

#[test]
fn a_queue_its_peer_does_not_take_is_stalled_by_time_however_small() {
    let mut s = server(Port::Viewers, 16, 64 << 20);
    let _not_reading = connect(&s);
    accept_all(&mut s, 0, 1);
    let big = Outgoing {
        message: Message::new(
            "Big",
            Timestamp::default(),
            Content::String {
                encoding: 3,
                text: "x".repeat(60_000),
            },
        ),
        origin: igtl_bridge::Origin::State,
    };
    // More than the kernel's buffers hold: the rest waits in the queue.
    for _ in 0..200 {
        s.broadcast(std::slice::from_ref(&big));
    }
    let mut last_taken_ns = 0;
    for k in 0..10_000u64 {
        let before = s.clients[0].queued.len();
        s.flush(k);
        if s.clients[0].queued.len() < before {
            last_taken_ns = k;
        } else if k > last_taken_ns + 100 {
            break;
        }
        std::thread::yield_now();
    }
    assert!(!s.clients[0].queued.is_empty(), "the kernel took it all");
    s.expire(last_taken_ns + 3 * S - 1);
    assert_eq!(s.clients.len(), 1);
    s.expire(last_taken_ns + 3 * S);
    assert_eq!(closed(&s, "stalled"), 1, "{:?}", s.closed);
}
