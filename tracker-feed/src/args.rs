//! The flags of `tracker-feed sim`, `igtl`, `synth-calibration` and
//! `synth-temporal`, typed where the launcher can build them (`transport::command_line` writes their
//! command line); the flags every process shares are the supervisor's.

use std::path::PathBuf;

use formats::plus::MarkerSource;
use simulator::faults::FaultSpec;
use simulator::timing::{ScannerArgs, Stamps};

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
    /// The drives' calibrated transmissions (what `registration
    /// temporal-calibrate --json` printed, or a calibration that holds
    /// them), which the drive host applies: the joint states go out in
    /// joint space, the setpoints are written to the motors through them.
    #[arg(long, value_name = "FILE")]
    pub transmissions: Option<PathBuf>,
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

/// What `tracker-feed synth-calibration` records, and where.
#[derive(Debug, Clone, clap::Args, serde::Serialize)]
pub struct SynthArgs {
    /// Directory to write sweep_K.csv, needle.csv and truth.json into (created if needed).
    #[arg(long, value_name = "DIR")]
    pub out_dir: PathBuf,
    /// Seed of the random robot and noise; the same seed writes the same files.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Marker noise, σ per coordinate (mm).
    #[arg(long, default_value_t = 0.12)]
    pub noise_mm: f64,
    /// Share of marker readings replaced by 8–15 mm spikes.
    #[arg(long, default_value_t = 0.03)]
    pub outlier_fraction: f64,
    /// Share of marker readings missing.
    #[arg(long, default_value_t = 0.015)]
    pub dropout_fraction: f64,
    /// Markers on the end-effector (3–16).
    #[arg(long, default_value_t = 4)]
    pub markers: usize,
    /// Rotation sweeps, spread evenly over translation 0–40 mm.
    #[arg(long, default_value_t = 3)]
    pub sweeps: usize,
    /// Samples per sweep.
    #[arg(long, default_value_t = 200)]
    pub samples_per_sweep: usize,
    /// Arc each sweep turns through, centred on home (degrees).
    #[arg(long, default_value_t = 360.0)]
    pub arc_deg: f64,
    /// Exit angle of the true robot (degrees).
    #[arg(long, default_value_t = 45.0)]
    pub exit_angle_deg: f64,
    /// Tip readings, spread evenly over insertion 30–80 mm.
    #[arg(long, default_value_t = 8)]
    pub tip_readings: usize,
    /// Tip reading noise, σ per coordinate (mm).
    #[arg(long, default_value_t = 0.2)]
    pub tip_noise_mm: f64,
    /// Tip readings displaced 6 mm across the needle.
    #[arg(long, default_value_t = 1)]
    pub tip_outliers: usize,
    /// The true robot's origin in scanner coordinates, X,Y,Z (mm); random without it.
    #[arg(
        long,
        value_name = "X,Y,Z",
        allow_hyphen_values = true,
        requires = "robot_rotation_deg"
    )]
    pub robot_origin: Option<String>,
    /// The true robot's orientation as roll,pitch,yaw about scanner x, y, z (degrees).
    #[arg(
        long,
        value_name = "R,P,Y",
        allow_hyphen_values = true,
        requires = "robot_origin"
    )]
    pub robot_rotation_deg: Option<String>,
    /// One JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

/// What `tracker-feed synth-temporal` records, and where.
#[derive(Debug, Clone, clap::Args, serde::Serialize)]
pub struct SynthTemporalArgs {
    /// Directory to write feed.csv, joints.csv and truth.json into (created if needed).
    #[arg(long)]
    pub out_dir: PathBuf,
    /// Tracking samples per second.
    #[arg(long, default_value_t = 10.0, allow_negative_numbers = true)]
    pub rate: f64,
    /// Each tracking sample arrives this long after it was acquired (ms).
    #[arg(
        long,
        value_name = "MS",
        default_value_t = 150.0,
        allow_negative_numbers = true
    )]
    pub tracking_latency_ms: f64,
    /// … give or take up to this much, uniformly (ms).
    #[arg(
        long,
        value_name = "MS",
        default_value_t = 0.0,
        allow_negative_numbers = true
    )]
    pub tracking_jitter_ms: f64,
    /// What the tracking samples are stamped with.
    #[arg(long, value_enum, default_value_t = Stamps::Arrival)]
    pub stamps: Stamps,
    /// Encoder readings per second [default: the configuration's
    /// `plant.encoder_rate_hz`].
    #[arg(long, value_name = "HZ", allow_negative_numbers = true)]
    pub encoder_rate: Option<f64>,
    /// Length of the recording (s, simulated).
    #[arg(long, default_value_t = 40.0)]
    pub duration: f64,
    /// Robot configuration (TOML): the [plant] section is the robot recorded.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// One JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

#[cfg(test)]
mod tests {
    use super::*;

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
            transmissions: Some("/run/transmissions.json".into()),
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
        transport::command_line::round_trip(&SynthArgs {
            out_dir: "/r/calibration-recording".into(),
            seed: 7,
            noise_mm: 0.2,
            outlier_fraction: 0.0,
            dropout_fraction: 0.02,
            markers: 6,
            sweeps: 4,
            samples_per_sweep: 100,
            arc_deg: 90.0,
            exit_angle_deg: 44.2,
            tip_readings: 6,
            tip_noise_mm: 0.1,
            tip_outliers: 0,
            robot_origin: Some("-10,5,-200".into()),
            robot_rotation_deg: Some("1,-2,3".into()),
            json: true,
        })
        .unwrap();
        transport::command_line::round_trip(&SynthTemporalArgs {
            out_dir: "/r/temporal-recording".into(),
            rate: 1.0,
            tracking_latency_ms: 500.0,
            tracking_jitter_ms: 10.0,
            stamps: Stamps::Acquisition,
            encoder_rate: Some(500.0),
            duration: 60.0,
            config: Some("/r/robot.toml".into()),
            json: true,
        })
        .unwrap();
    }
}
