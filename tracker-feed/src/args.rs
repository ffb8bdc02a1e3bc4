//! `tracker-feed sim`'s and `tracker-feed igtl`'s own flags, typed where
//! the launcher can build them (`transport::command_line` writes their
//! command line); the flags every process shares are the supervisor's.

use std::path::PathBuf;

use formats::plus::MarkerSource;
use simulator::faults::FaultSpec;
use simulator::timing::ScannerArgs;

/// What `tracker-feed sim` simulates.
#[derive(Debug, Clone, clap::Args, serde::Serialize)]
pub struct SimArgs {
    /// The simulated scanner's rate, latency and stamps, and the encoders' rate.
    #[command(flatten)]
    pub scanner: ScannerArgs,
    /// Robot configuration (TOML): the [plant] section sets the simulated errors.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Stop after this many seconds (default: until SIGINT/SIGTERM).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Publish nothing until this many subscribers listen on the markers service.
    #[arg(long, default_value_t = 0)]
    pub wait_for_subscribers: usize,
    /// A drive fault to inject, KIND[:JOINT][@SECONDS] (repeatable): KIND one
    /// of not-ready, stall, encoder-freeze, encoder-loss, encoder-jump,
    /// limit; JOINT translation, rotation or insertion (every joint when
    /// none); with a time, armed then and struck at the first moment from
    /// then that its joint moves (from the start without one); with +LASTS,
    /// over that many seconds after it struck (for good without).
    #[arg(long = "fault", value_name = "KIND[:JOINT][@SECONDS[+LASTS]]")]
    pub faults: Vec<FaultSpec>,
}

/// Which live tracker `tracker-feed igtl` takes markers from, and how.
#[derive(Debug, Clone, clap::Args, serde::Serialize)]
pub struct IgtlArgs {
    /// The server, HOST:PORT (PlusServer listens on 18944 by default).
    #[arg(long, value_name = "HOST:PORT")]
    pub connect: String,
    /// The tools that are the markers, in order, by device name
    /// (`StylusToTracker`, or `StylusToTracker@X/Y/Z` for a point in the
    /// tool's frame, mm); 3 to 16.
    #[arg(
        long,
        value_delimiter = ',',
        required = true,
        value_name = "NAME[@X/Y/Z],…"
    )]
    pub markers: Vec<MarkerSource>,
    /// The tool whose position is the needle tip (a tip coil, or the tip
    /// found on a confirmation image), `NAME` or `NAME@X/Y/Z`; its
    /// reports marked not OK are no tip reading.
    #[arg(long, value_name = "NAME[@X/Y/Z]")]
    pub tip: Option<MarkerSource>,
    /// Longest a frame waits for its last tool before it is published with
    /// the missing ones as not seen (ms).
    #[arg(long, default_value_t = 5.0)]
    pub frame_wait_ms: f64,
    /// Longest wait between reconnection attempts (s); the wait doubles from 0.1 s.
    #[arg(long, default_value_t = 2.0)]
    pub reconnect_max_s: f64,
    /// Largest message body accepted (bytes); larger closes the connection.
    #[arg(long, default_value_t = 1 << 20)]
    pub max_body_bytes: u64,
    /// Stop after this many seconds (default: until SIGINT/SIGTERM).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Publish nothing until this many subscribers listen on the markers service.
    #[arg(long, default_value_t = 0)]
    pub wait_for_subscribers: usize,
}

#[cfg(test)]
mod tests {
    use super::*;
    use simulator::timing::Stamps;

    #[test]
    fn the_feeds_flags_round_trip_through_their_command_line() {
        transport::command_line::round_trip(&SimArgs {
            scanner: ScannerArgs {
                rate: 10.0,
                tracking_latency_ms: 150.0,
                tracking_jitter_ms: 20.0,
                stamps: Stamps::Arrival,
                stamp_offset_ms: -5.0,
                tracking_stops_after: Some(2.5),
                encoder_rate: Some(0.0),
            },
            config: Some("/run/robot.toml".into()),
            duration: Some(12.0),
            wait_for_subscribers: 2,
            faults: vec![
                "stall:insertion@2+3".parse().unwrap(),
                "encoder-freeze".parse().unwrap(),
            ],
        })
        .unwrap();
        transport::command_line::round_trip(&IgtlArgs {
            connect: "127.0.0.1:18944".into(),
            markers: vec![
                "Marker0ToTracker".parse().unwrap(),
                "StylusToTracker@1.5/-2/30".parse().unwrap(),
            ],
            tip: Some("NeedleTipToTracker".parse().unwrap()),
            frame_wait_ms: 8.0,
            reconnect_max_s: 1.0,
            max_body_bytes: 4096,
            duration: None,
            wait_for_subscribers: 2,
        })
        .unwrap();
    }
}
