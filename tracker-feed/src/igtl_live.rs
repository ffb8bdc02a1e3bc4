//! `tracker-feed igtl`: an OpenIGTLink client of a tracker server, feeding
//! the markers service. Socket in, frames by `igtl_frames`, samples out.

use shared_types::process::Process;
use std::io::{ErrorKind, Read};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use formats::feed::{FeedSample, RecordedJoints};
use igtl::{Decoder, Limits};
use shared_types::clock::monotonic_ns;
use shared_types::process_stats::ProcessStats;
use shared_types::wire::MarkerSample;
use tracker_feed::igtl_frames::{Frame, FrameAssembler};
use transport::services::{Outbox, ProcessArgs, terminating};

use crate::live::wait_for_subscribers;
use tracker_feed::args::IgtlArgs;

/// How long one read blocks before the loop looks at the clock and signals.
const READ_SLICE: Duration = Duration::from_millis(5);

/// `tracker-feed igtl`'s command line: its own flags (typed in the
/// library, for the launcher) and the flags every process shares.
#[derive(clap::Args)]
pub struct IgtlCommand {
    #[command(flatten)]
    igtl: IgtlArgs,
    #[command(flatten)]
    process: ProcessArgs,
}

fn resolve(connect: &str) -> Result<SocketAddr> {
    connect
        .to_socket_addrs()
        .with_context(|| format!("--connect {connect}: expected HOST:PORT"))?
        .next()
        .with_context(|| format!("--connect {connect}: no address"))
}

use shared_types::figures::{FeedFigures, TrackerConnections as Connections, TrackerLinkFigures};

pub fn run(args: &IgtlCommand) -> Result<()> {
    check(args)?;
    let address = resolve(&args.igtl.connect)?;
    // Pinned and prioritised before any thread starts, so threads inherit it.
    let _placed = args.process.place()?;
    let services = args.process.services();
    // Dropped after the node: the last process of a run removes what
    // iceoryx2 leaves of its prefix.
    let _cleanup = transport::services::RemoveOnDrop(services.clone());
    let node = std::rc::Rc::new(services.node("tracker-feed")?);
    let markers = Outbox::<MarkerSample>::open(&node, &services.markers())?;
    wait_for_subscribers(&node, &markers, args.igtl.wait_for_subscribers)?;

    let mut client = Client::new(args, address, markers);
    let started = Instant::now();
    let over = || {
        terminating(&node)
            || args
                .igtl
                .duration
                .is_some_and(|d| started.elapsed().as_secs_f64() >= d)
    };
    while let Some(stream) = client.connect(&over) {
        match client.read_until_it_ends(stream, &over)? {
            None => break,
            Some(reason) => {
                eprintln!("tracker-feed: connection to {address} ended ({reason}); reconnecting");
                *client.connections.ended.entry(reason).or_default() += 1;
            }
        }
    }
    let mut stats = client.stats;
    stats.set_figures(FeedFigures {
        link: Some(TrackerLinkFigures {
            server: address.to_string(),
            connections: client.connections,
            messages: client.assembler.counts,
        }),
        ..FeedFigures::default()
    });
    // Keep the publisher a moment: iceoryx2 drops a departed publisher's
    // samples that no subscriber has taken yet.
    std::thread::sleep(Duration::from_millis(200));
    Ok(args.process.write_stats(&stats)?)
}

/// `--markers`, `--frame-wait-ms` and `--reconnect-max-s` within their ranges.
fn check(args: &IgtlCommand) -> Result<()> {
    let count = args.igtl.markers.len();
    if !(shared_types::MIN_MARKERS..=shared_types::MAX_MARKERS).contains(&count) {
        bail!(
            "--markers: {count} given; a feed has {} to {} markers",
            shared_types::MIN_MARKERS,
            shared_types::MAX_MARKERS
        );
    }
    if let Some(tip) = &args.igtl.tip {
        if args.igtl.markers.iter().any(|m| m.name == tip.name) {
            bail!("--tip {}: that tool is one of the --markers", tip.name);
        }
    }
    if !(args.igtl.frame_wait_ms.is_finite() && args.igtl.frame_wait_ms >= 0.0) {
        bail!(
            "--frame-wait-ms {}: expected a time ≥ 0",
            args.igtl.frame_wait_ms
        );
    }
    if !(args.igtl.reconnect_max_s.is_finite() && args.igtl.reconnect_max_s >= 0.1) {
        bail!(
            "--reconnect-max-s {}: expected at least 0.1 s",
            args.igtl.reconnect_max_s
        );
    }
    Ok(())
}

/// The tracker server's client: connections made and ended, the frames
/// assembled from its messages, and the samples published.
struct Client {
    address: SocketAddr,
    limits: Limits,
    frame_wait_ns: u64,
    reconnect_max: Duration,
    markers: Outbox<MarkerSample>,
    assembler: FrameAssembler,
    connections: Connections,
    stats: ProcessStats,
    frames: Vec<Frame>,
    buffer: Vec<u8>,
    backoff: Duration,
    said_waiting: bool,
}

impl Client {
    fn new(args: &IgtlCommand, address: SocketAddr, markers: Outbox<MarkerSample>) -> Self {
        Self {
            address,
            limits: Limits {
                max_body_bytes: args.igtl.max_body_bytes,
            },
            frame_wait_ns: (args.igtl.frame_wait_ms * 1e6) as u64,
            reconnect_max: Duration::from_secs_f64(args.igtl.reconnect_max_s),
            markers,
            assembler: FrameAssembler::new(args.igtl.markers.clone(), args.igtl.tip.clone()),
            connections: Connections::default(),
            stats: ProcessStats::new(Process::TrackerFeed),
            frames: Vec::new(),
            buffer: vec![0u8; 16 * 1024],
            backoff: Duration::from_millis(100),
            said_waiting: false,
        }
    }

    /// Connects, retrying with a backoff that doubles up to
    /// `--reconnect-max-s`; `None` once the run is `over`.
    fn connect(&mut self, over: &impl Fn() -> bool) -> Option<TcpStream> {
        while !over() {
            match TcpStream::connect_timeout(&self.address, Duration::from_secs(1)) {
                Ok(stream) => {
                    self.said_waiting = false;
                    self.backoff = Duration::from_millis(100);
                    self.connections.established += 1;
                    eprintln!("tracker-feed: connected to {}", self.address);
                    return Some(stream);
                }
                Err(e) => {
                    self.connections.failed_attempts += 1;
                    if !self.said_waiting {
                        eprintln!(
                            "tracker-feed: cannot connect to {} ({e}); retrying",
                            self.address
                        );
                        self.said_waiting = true;
                    }
                    let until = Instant::now() + self.backoff;
                    while Instant::now() < until {
                        if over() {
                            return None;
                        }
                        std::thread::sleep(Duration::from_millis(10));
                    }
                    self.backoff = (self.backoff * 2).min(self.reconnect_max);
                }
            }
        }
        None
    }

    /// Reads the connection, publishing each frame as it is whole, until
    /// it ends (why) or the run is `over` (`None`).
    fn read_until_it_ends(
        &mut self,
        mut stream: TcpStream,
        over: &impl Fn() -> bool,
    ) -> Result<Option<String>> {
        let address = self.address;
        stream
            .set_read_timeout(Some(READ_SLICE))
            .context("cannot set the socket's read timeout")?;
        let _ = stream.set_nodelay(true);
        let mut decoder = Decoder::new(self.limits);
        let ended = loop {
            if over() {
                break None;
            }
            match stream.read(&mut self.buffer) {
                Ok(0) => {
                    break Some(match decoder.finish() {
                        Ok(()) => "closed_by_server".to_string(),
                        Err(e) => {
                            eprintln!("tracker-feed: {address}: {e}");
                            e.kind().to_string()
                        }
                    });
                }
                Ok(n) => {
                    decoder.extend(&self.buffer[..n]);
                    if let Some(e) = self.assemble(&mut decoder) {
                        eprintln!("tracker-feed: {address}: {e}; dropping the connection");
                        break Some(e.kind().to_string());
                    }
                }
                Err(e)
                    if matches!(
                        e.kind(),
                        ErrorKind::WouldBlock | ErrorKind::TimedOut | ErrorKind::Interrupted
                    ) => {}
                Err(e) => {
                    eprintln!("tracker-feed: {address}: {e}");
                    break Some("io_error".to_string());
                }
            }
            self.assembler
                .flush_stale(monotonic_ns(), self.frame_wait_ns, &mut self.frames);
            self.publish()?;
        };
        self.assembler.finish(&mut self.frames);
        self.publish()?;
        Ok(ended)
    }

    /// Hands every whole message to the frame assembler; the decoder's
    /// error, if the stream went bad.
    fn assemble(&mut self, decoder: &mut Decoder) -> Option<igtl::DecodeError> {
        let now = monotonic_ns();
        loop {
            match decoder.next_message() {
                Ok(Some(m)) => self.assembler.on_message(&m, now, &mut self.frames),
                Ok(None) => return None,
                Err(e) => return Some(e),
            }
        }
    }

    /// Publishes the frames assembled so far, numbered in order.
    fn publish(&mut self) -> Result<()> {
        for f in self.frames.drain(..) {
            let sample = FeedSample {
                seq: self.stats.published,
                t_ns: f.source_t_ns,
                markers: f.markers,
                tip: f.tip,
                joints: RecordedJoints::default(),
            };
            self.markers.send(sample.to_wire(monotonic_ns())?)?;
            self.stats.published += 1;
        }
        Ok(())
    }
}
