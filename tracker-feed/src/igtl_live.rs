//! `tracker-feed igtl`: an OpenIGTLink client of a tracker server, feeding
//! the markers service. Socket in, frames by `igtl_frames`, samples out.

use std::collections::BTreeMap;
use std::io::{ErrorKind, Read};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use formats::feed::{FeedSample, RecordedJoints};
use formats::plus::MarkerSource;
use igtl::{Decoder, Limits};
use shared_types::clock::monotonic_ns;
use shared_types::stats::ProcessStats;
use shared_types::wire::MarkerSample;
use tracker_feed::igtl_frames::{Frame, FrameAssembler};
use transport::services::{Outbox, ProcessArgs, terminating};

use crate::live::{wait_for_subscribers, write_stats};

/// How long one read blocks before the loop looks at the clock and signals.
const READ_SLICE: Duration = Duration::from_millis(5);

#[derive(clap::Args)]
pub struct IgtlArgs {
    /// The server, HOST:PORT (PlusServer listens on 18944 by default).
    #[arg(long, value_name = "HOST:PORT")]
    connect: String,
    /// The tools that are the markers, in order, by device name
    /// (`StylusToTracker`, or `StylusToTracker@X/Y/Z` for a point in the
    /// tool's frame, mm); 3 to 8.
    #[arg(
        long,
        value_delimiter = ',',
        required = true,
        value_name = "NAME[@X/Y/Z],…"
    )]
    markers: Vec<MarkerSource>,
    /// Longest a frame waits for its last tool before it is published with
    /// the missing ones as not seen (ms).
    #[arg(long, default_value_t = 5.0)]
    frame_wait_ms: f64,
    /// Longest wait between reconnection attempts (s); the wait doubles from 0.1 s.
    #[arg(long, default_value_t = 2.0)]
    reconnect_max_s: f64,
    /// Largest message body accepted (bytes); larger closes the connection.
    #[arg(long, default_value_t = 1 << 20)]
    max_body_bytes: u64,
    /// Stop after this many seconds (default: until SIGINT/SIGTERM).
    #[arg(long)]
    duration: Option<f64>,
    /// Publish nothing until this many subscribers listen on the markers service.
    #[arg(long, default_value_t = 0)]
    wait_for_subscribers: usize,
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

/// What happened to connections, for the stats.
#[derive(Default, serde::Serialize)]
struct Connections {
    established: u64,
    failed_attempts: u64,
    /// Why connections ended, by reason (`closed_by_server`, or a decode
    /// error's kind: `crc`, `truncated`, `body_too_large`, …).
    ended: BTreeMap<String, u64>,
}

pub fn run(args: &IgtlArgs) -> Result<()> {
    let count = args.markers.len();
    if !(shared_types::MIN_MARKERS..=shared_types::MAX_MARKERS).contains(&count) {
        bail!("--markers: {count} given; a feed has 3 to 8 markers");
    }
    if !(args.frame_wait_ms.is_finite() && args.frame_wait_ms >= 0.0) {
        bail!(
            "--frame-wait-ms {}: expected a time ≥ 0",
            args.frame_wait_ms
        );
    }
    if !(args.reconnect_max_s.is_finite() && args.reconnect_max_s >= 0.1) {
        bail!(
            "--reconnect-max-s {}: expected at least 0.1 s",
            args.reconnect_max_s
        );
    }
    let address = resolve(&args.connect)?;
    let frame_wait_ns = (args.frame_wait_ms * 1e6) as u64;
    let limits = Limits {
        max_body_bytes: args.max_body_bytes,
    };

    // Pinned and prioritised before any thread starts, so threads inherit it.
    let _placed = args.process.place()?;
    let services = args.process.services();
    // Dropped after the node: the last process of a run removes what
    // iceoryx2 leaves of its prefix.
    let _cleanup = transport::services::RemoveOnDrop(services.clone());
    let node = std::rc::Rc::new(services.node("tracker-feed")?);
    let mut markers = Outbox::<MarkerSample>::open(&node, &services.markers())?;
    wait_for_subscribers(&node, &markers, args.wait_for_subscribers)?;

    let mut assembler = FrameAssembler::new(args.markers.clone());
    let mut connections = Connections::default();
    let mut stats = ProcessStats::new("tracker-feed");
    let mut frames: Vec<Frame> = Vec::new();
    let mut buffer = vec![0u8; 16 * 1024];
    let started = Instant::now();
    let over = |node: &_| {
        terminating(node)
            || args
                .duration
                .is_some_and(|d| started.elapsed().as_secs_f64() >= d)
    };
    let mut publish = |frames: &mut Vec<Frame>, stats: &mut ProcessStats| -> Result<()> {
        for f in frames.drain(..) {
            let sample = FeedSample {
                seq: stats.published,
                t_ns: f.source_t_ns,
                markers: f.markers,
                tip: None,
                joints: RecordedJoints::default(),
            };
            markers.send(sample.to_wire(monotonic_ns())?)?;
            stats.published += 1;
        }
        Ok(())
    };
    let mut backoff = Duration::from_millis(100);
    let mut said_waiting = false;
    'connect: while !over(&node) {
        let mut stream = match TcpStream::connect_timeout(&address, Duration::from_secs(1)) {
            Ok(s) => s,
            Err(e) => {
                connections.failed_attempts += 1;
                if !said_waiting {
                    eprintln!("tracker-feed: cannot connect to {address} ({e}); retrying");
                    said_waiting = true;
                }
                let until = Instant::now() + backoff;
                while Instant::now() < until {
                    if over(&node) {
                        break 'connect;
                    }
                    std::thread::sleep(Duration::from_millis(10));
                }
                backoff = (backoff * 2).min(Duration::from_secs_f64(args.reconnect_max_s));
                continue;
            }
        };
        said_waiting = false;
        backoff = Duration::from_millis(100);
        connections.established += 1;
        eprintln!("tracker-feed: connected to {address}");
        stream
            .set_read_timeout(Some(READ_SLICE))
            .context("cannot set the socket's read timeout")?;
        let _ = stream.set_nodelay(true);
        let mut decoder = Decoder::new(limits);
        let ended = loop {
            if over(&node) {
                break None;
            }
            match stream.read(&mut buffer) {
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
                    decoder.extend(&buffer[..n]);
                    let now = monotonic_ns();
                    let failed = loop {
                        match decoder.next_message() {
                            Ok(Some(m)) => assembler.on_message(&m, now, &mut frames),
                            Ok(None) => break None,
                            Err(e) => break Some(e),
                        }
                    };
                    if let Some(e) = failed {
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
            assembler.flush_stale(monotonic_ns(), frame_wait_ns, &mut frames);
            publish(&mut frames, &mut stats)?;
        };
        assembler.finish(&mut frames);
        publish(&mut frames, &mut stats)?;
        match ended {
            None => break,
            Some(reason) => {
                eprintln!("tracker-feed: connection to {address} ended ({reason}); reconnecting");
                *connections.ended.entry(reason).or_default() += 1;
            }
        }
    }
    stats.extra = serde_json::json!({
        "server": address.to_string(),
        "connections": connections,
        "messages": assembler.counts,
    });
    // Keep the publisher a moment: iceoryx2 drops a departed publisher's
    // samples that no subscriber has taken yet.
    std::thread::sleep(Duration::from_millis(200));
    write_stats(&args.process, &stats)
}
