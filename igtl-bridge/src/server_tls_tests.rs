//! The TLS port: rustls clients on loopback with certificates made here
//! (rcgen), the server's clock given. Each step is tried until the other
//! side has what it waits for (an I/O wait, not a time).

use std::io::{ErrorKind, Read, Write};
use std::net::TcpStream;
use std::os::unix::fs::OpenOptionsExt;
use std::path::Path;
use std::sync::Arc;

use igtl::{Content, Decoder, Limits, Message, Timestamp};
use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
    KeyUsagePurpose,
};
use rustls::pki_types::pem::PemObject;
use rustls::pki_types::{CertificateDer, PrivateKeyDer, ServerName};
use rustls::{ClientConfig, ClientConnection};

use super::{Deadlines, Port, Received, Server};
use transport::tls::{Role, Tls, TlsFiles};

const S: u64 = 1_000_000_000;
const DEADLINES: Deadlines = Deadlines {
    first_message_ns: 20 * S,
    message_ns: 20 * S,
    stalled_ns: 30 * S,
    handshake_ns: 2 * S,
};

/// A CA and what it issues, written where the server reads them.
struct Pki {
    issuer: Issuer<'static, KeyPair>,
    ca_pem: String,
    dir: tempfile::TempDir,
}

fn write(path: &Path, text: &str, mode: u32) {
    std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(mode)
        .open(path)
        .unwrap()
        .write_all(text.as_bytes())
        .unwrap();
}

impl Pki {
    fn new(ca_name: &str) -> Self {
        let key = KeyPair::generate().unwrap();
        let mut p = CertificateParams::new(Vec::<String>::new()).unwrap();
        p.distinguished_name.push(DnType::CommonName, ca_name);
        p.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
        p.key_usages = vec![KeyUsagePurpose::KeyCertSign];
        let ca_pem = p.self_signed(&key).unwrap().pem();
        let dir = tempfile::tempdir().unwrap();
        write(&dir.path().join("ca.pem"), &ca_pem, 0o644);
        Self {
            issuer: Issuer::new(p, key),
            ca_pem,
            dir,
        }
    }

    /// A certificate for `cn` (`sans` for a server), valid from
    /// `years` years after now to one year after that, and its key.
    fn issue(&self, cn: &str, sans: &[&str], years: i64) -> (String, String) {
        let key = KeyPair::generate().unwrap();
        let sans: Vec<String> = sans.iter().map(|s| s.to_string()).collect();
        let server = !sans.is_empty();
        let mut p = CertificateParams::new(sans).unwrap();
        p.distinguished_name.push(DnType::CommonName, cn);
        let now = time::OffsetDateTime::now_utc();
        p.not_before = now + time::Duration::days(365 * years - 1);
        p.not_after = now + time::Duration::days(365 * (years + 1));
        p.extended_key_usages = vec![if server {
            ExtendedKeyUsagePurpose::ServerAuth
        } else {
            ExtendedKeyUsagePurpose::ClientAuth
        }];
        let cert = p.signed_by(&key, &self.issuer).unwrap();
        (cert.pem(), key.serialize_pem())
    }

    /// The robot's files, its key of `key_mode`.
    fn robot_files(&self, key_mode: u32) -> TlsFiles {
        let (cert, key) = self.issue("robot", &["localhost"], 0);
        let d = self.dir.path();
        write(&d.join("robot.pem"), &cert, 0o644);
        write(&d.join("robot.key"), &key, key_mode);
        TlsFiles {
            cert: d.join("robot.pem"),
            key: d.join("robot.key"),
            client_ca: d.join("ca.pem"),
        }
    }

    /// The robot's TLS, its operator `alice`.
    fn server_tls(&self) -> Tls {
        Tls::load(&self.robot_files(0o600), vec!["CN=alice".into()]).unwrap()
    }

    /// A client that trusts this CA for the server, with `identity`.
    fn client(&self, identity: Option<(String, String)>) -> Arc<ClientConfig> {
        #[allow(deprecated)]
        let provider = Arc::new(rustls::crypto::ring::default_provider());
        let mut roots = rustls::RootCertStore::empty();
        roots
            .add(CertificateDer::from_pem_slice(self.ca_pem.as_bytes()).unwrap())
            .unwrap();
        let builder = ClientConfig::builder_with_provider(provider)
            .with_protocol_versions(&[&rustls::version::TLS13])
            .unwrap()
            .with_root_certificates(roots);
        let config = match identity {
            Some((cert, key)) => builder
                .with_client_auth_cert(
                    vec![CertificateDer::from_pem_slice(cert.as_bytes()).unwrap()],
                    PrivateKeyDer::from_pem_slice(key.as_bytes()).unwrap(),
                )
                .unwrap(),
            None => builder.with_no_client_auth(),
        };
        Arc::new(config)
    }
}

/// A client's TLS over a non-blocking socket.
struct Client {
    tcp: TcpStream,
    tls: ClientConnection,
    plain: Vec<u8>,
    failed: Option<String>,
}

impl Client {
    fn connect(server: &Server, config: Arc<ClientConfig>) -> Self {
        let tcp = TcpStream::connect(server.local_addr().unwrap()).unwrap();
        tcp.set_nonblocking(true).unwrap();
        let name = ServerName::try_from("localhost").unwrap();
        Self {
            tcp,
            tls: ClientConnection::new(config, name).unwrap(),
            plain: Vec::new(),
            failed: None,
        }
    }

    /// What the socket takes and gives now.
    fn pump(&mut self) {
        if self.failed.is_some() {
            return;
        }
        while self.tls.wants_write() {
            match self.tls.write_tls(&mut self.tcp) {
                Ok(_) => {}
                Err(e) if e.kind() == ErrorKind::WouldBlock => break,
                Err(e) => return self.failed = Some(e.to_string()),
            }
        }
        match self.tls.read_tls(&mut self.tcp) {
            Ok(0) => self.failed = Some("closed".into()),
            Ok(_) => match self.tls.process_new_packets() {
                Ok(_) => {
                    let _ = self.tls.reader().read_to_end(&mut self.plain);
                }
                Err(e) => self.failed = Some(e.to_string()),
            },
            Err(e) if e.kind() == ErrorKind::WouldBlock => {}
            Err(e) => self.failed = Some(e.to_string()),
        }
    }

    fn send(&mut self, bytes: &[u8]) {
        self.tls.writer().write_all(bytes).unwrap();
    }
}

fn server(tls: Tls) -> Server {
    let any = "127.0.0.1:0".parse().unwrap();
    let port = Port::Control {
        is_command: |m| m.device_name.starts_with("CMD_"),
    };
    Server::bind(any, (port, DEADLINES), (8, 1 << 20), None, Some(tls)).unwrap()
}

fn greeting() -> Vec<igtl_bridge::Outgoing> {
    vec![igtl_bridge::Outgoing {
        message: status_message("NeedleBridge"),
        origin: igtl_bridge::Origin::State,
    }]
}

fn status_message(device: &str) -> Message {
    Message::new(
        device,
        Timestamp::default(),
        Content::Status {
            code: 1,
            subcode: 0,
            error_name: String::new(),
            message: "ok".into(),
        },
    )
}

fn command_bytes() -> Vec<u8> {
    let m = Message::new(
        "CMD_0001",
        Timestamp::default(),
        Content::String {
            encoding: 3,
            text: "TARGETING".into(),
        },
    );
    let mut out = Vec::new();
    igtl::encode(&m, &mut out).unwrap();
    out
}

/// Runs the server and `clients` at `now_ns` until `done`.
fn pump_until(
    s: &mut Server,
    clients: &mut [&mut Client],
    now_ns: u64,
    received: &mut Vec<Received>,
    done: impl Fn(&Server, &[&mut Client], &[Received]) -> bool,
) {
    for _ in 0..200_000 {
        s.accept(now_ns, greeting);
        s.read(now_ns, received);
        s.flush(now_ns);
        for c in clients.iter_mut() {
            c.pump();
        }
        if done(s, clients, received) {
            return;
        }
        std::thread::yield_now();
    }
    panic!("never done: closed {:?}", s.closed);
}

#[test]
fn an_operators_certificate_commands_a_viewers_watches_and_both_are_served() {
    let pki = Pki::new("test CA");
    let mut s = server(pki.server_tls());
    let mut alice = Client::connect(&s, pki.client(Some(pki.issue("alice", &[], 0))));
    let mut bob = Client::connect(&s, pki.client(Some(pki.issue("bob", &[], 0))));
    alice.send(&command_bytes());
    bob.send(&command_bytes());
    let mut received = Vec::new();
    pump_until(
        &mut s,
        &mut [&mut alice, &mut bob],
        0,
        &mut received,
        |_, c, r| r.len() == 2 && c.iter().all(|c| !c.plain.is_empty()),
    );
    let role_of = |cn: &str| {
        let r = received
            .iter()
            .find(|r| r.who.1.starts_with(&format!("CN={cn} at 127.0.0.1:")))
            .unwrap_or_else(|| panic!("nothing from {cn}"));
        assert_eq!(r.message.device_name, "CMD_0001");
        r.who.0
    };
    assert_eq!(role_of("alice"), Role::Operator);
    assert_eq!(role_of("bob"), Role::Viewer);
    // The greeting came through the TLS, whole.
    for c in [&alice, &bob] {
        let mut d = Decoder::new(Limits::default());
        d.extend(&c.plain);
        let m = d.next_message().unwrap().expect("the greeting");
        assert_eq!(m.device_name, "NeedleBridge");
    }
    let report = s.report();
    assert_eq!(report.authenticated.get("operator"), Some(&1), "{report:?}");
    assert_eq!(report.authenticated.get("viewer"), Some(&1), "{report:?}");
    assert!(report.tls);
}

#[test]
fn strangers_are_refused_at_the_handshake_each_by_why_and_hold_no_slot() {
    let pki = Pki::new("test CA");
    let mut s = server(pki.server_tls());
    let mut none = Client::connect(&s, pki.client(None));
    // Other CAs' clients (which trust our server): one of another name, one
    // of the same name (its signature does not verify).
    let other_ca = Pki::new("another CA");
    let mut foreign = Client::connect(&s, pki.client(Some(other_ca.issue("mallory", &[], 0))));
    let namesake_ca = Pki::new("test CA");
    let mut namesake = Client::connect(&s, pki.client(Some(namesake_ca.issue("alice", &[], 0))));
    let mut expired = Client::connect(&s, pki.client(Some(pki.issue("alice", &[], -2))));
    let mut plaintext = TcpStream::connect(s.local_addr().unwrap()).unwrap();
    plaintext.write_all(&command_bytes()).unwrap();
    let mut received = Vec::new();
    let reasons = [
        "tls_no_certificate",
        "tls_unknown_ca",
        "tls_certificate_out_of_date",
        "tls_not_tls",
    ];
    pump_until(
        &mut s,
        &mut [&mut none, &mut foreign, &mut namesake, &mut expired],
        0,
        &mut received,
        |s, _, _| s.closed.values().sum::<u64>() == 5,
    );
    assert!(received.is_empty(), "a stranger's bytes were read");
    assert!(s.clients.is_empty(), "a stranger holds a slot");
    assert!(s.authenticated.is_empty(), "{:?}", s.authenticated);
    for (r, n) in reasons.into_iter().zip([1, 2, 1, 1]) {
        assert_eq!(s.closed.get(r), Some(&n), "{r}: {:?}", s.closed);
    }
}

#[test]
fn a_handshake_not_done_by_its_deadline_is_closed() {
    let pki = Pki::new("test CA");
    let mut s = server(pki.server_tls());
    let silent = TcpStream::connect(s.local_addr().unwrap()).unwrap();
    for _ in 0..100_000 {
        s.accept(0, greeting);
        if !s.clients.is_empty() {
            break;
        }
        std::thread::yield_now();
    }
    assert_eq!(s.clients.len(), 1);
    s.expire(DEADLINES.handshake_ns - 1);
    assert_eq!(s.clients.len(), 1, "closed before its deadline");
    s.expire(DEADLINES.handshake_ns);
    assert!(s.clients.is_empty());
    assert_eq!(s.closed["tls_handshake_timeout"], 1, "{:?}", s.closed);
    drop(silent);
}

/// A port full of strangers that never finish a handshake does not lock an
/// operator out: the oldest gives way to each newcomer, and the operator,
/// once its command shows it, keeps its slot.
#[test]
fn strangers_stalled_in_their_handshake_give_way_to_an_operator() {
    let pki = Pki::new("test CA");
    let any = "127.0.0.1:0".parse().unwrap();
    let port = Port::Control {
        is_command: |m| m.device_name.starts_with("CMD_"),
    };
    let mut s = Server::bind(
        any,
        (port, DEADLINES),
        (2, 1 << 20),
        None,
        Some(pki.server_tls()),
    )
    .unwrap();
    let strangers: Vec<TcpStream> = (0..2)
        .map(|_| TcpStream::connect(s.local_addr().unwrap()).unwrap())
        .collect();
    for _ in 0..100_000 {
        s.accept(0, greeting);
        if s.clients.len() == 2 {
            break;
        }
        std::thread::yield_now();
    }
    assert_eq!(s.clients.len(), 2, "the strangers are in");
    let mut alice = Client::connect(&s, pki.client(Some(pki.issue("alice", &[], 0))));
    alice.send(&command_bytes());
    let mut received = Vec::new();
    pump_until(&mut s, &mut [&mut alice], 0, &mut received, |_, _, r| {
        r.len() == 1
    });
    assert_eq!(received[0].who.0, Role::Operator);
    assert_eq!(s.closed.get("gave_way"), Some(&1), "{:?}", s.closed);
    // Another stranger now displaces the one left, never the operator.
    let _late = TcpStream::connect(s.local_addr().unwrap()).unwrap();
    pump_until(&mut s, &mut [&mut alice], 0, &mut received, |s, _, _| {
        s.closed.get("gave_way") == Some(&2)
    });
    assert!(
        s.clients
            .iter()
            .any(|c| c.who.as_ref().is_some_and(|w| w.0 == Role::Operator))
    );
    drop(strangers);
}

/// A robot's key that others on its computer could read is refused at
/// start, by file and mode.
#[test]
fn a_key_others_may_read_is_refused_by_name() {
    let pki = Pki::new("test CA");
    let files = pki.robot_files(0o644);
    let said = Tls::load(&files, Vec::new()).unwrap_err().to_string();
    assert!(
        said.contains("robot.key: mode 644") && said.contains("chmod 600"),
        "{said}"
    );
}
