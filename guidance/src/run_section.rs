//! The report's `run` section: how the run was set up and what it came
//! to beside the processes' own figures, one field each (`guidance run
//! --report`).

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde::Serialize;
use shared_types::figures::{FaultRecord, StopRecord, StruckFault, TissueInsertion};
use shared_types::process::Process;
use shared_types::stats::Applied;
use transport::exposure::Exposure;
use transport::placement::KeptAwake;

use crate::audit::{AuditSummary, Memory, Restart};
use crate::calibration_step::TimedTracker;

/// How `guidance run` was set up, and what came of it.
#[derive(Debug, Clone, Serialize)]
pub struct RunSection {
    /// How it was set up.
    #[serde(flatten)]
    pub setup: RunSetup,
    /// Where the launcher itself ran.
    pub launcher_placement: Applied,
    /// Each poller's CPU time: the pipeline CPU's idle time.
    pub kept_awake: Option<Vec<KeptAwake>>,
    /// How long the run lasted (s).
    pub duration_s: f64,
    /// Who may command on the control port.
    pub igtl_control_exposure: Option<Exposure>,
    /// Whether the run was interrupted (Ctrl-C).
    pub interrupted: bool,
    /// The children restarted, in order.
    pub restarts: Vec<Restart>,
    /// Each process's resident memory.
    pub memory: BTreeMap<Process, Memory>,
    /// The launcher's own account of the streams.
    pub audit: AuditSummary,
    /// Times the controller held.
    pub holds: Option<u64>,
    /// Each hold as the plant lived it: its speed, v²/2a, the motors' and
    /// joints' travel after it and the most they came back.
    pub stops: Option<Vec<StopRecord>>,
    /// Every drive fault the controller detected.
    pub drive_faults: Option<Vec<FaultRecord>>,
    /// The one still latched at the end.
    pub drive_fault_at_exit: Option<String>,
    /// The faults the plant struck.
    pub faults_struck: Option<Vec<StruckFault>>,
    /// With `[needle]`: each insertion into tissue, its curvature, depth,
    /// deflection and sweep.
    pub needle_insertions: Option<Vec<TissueInsertion>>,
}

/// How a run was set up: its flags, and what was measured before it.
#[derive(Debug, Clone, Serialize)]
pub struct RunSetup {
    /// The run's service prefix.
    pub prefix: String,
    /// Its directory (logs, recordings, the bridge's ports).
    pub run_dir: String,
    /// The tracker's rate (Hz).
    pub rate_hz: f64,
    /// The tracker's latency (ms).
    pub tracking_latency_ms: f64,
    /// The tracker's jitter (ms).
    pub tracking_jitter_ms: f64,
    /// What its stamps are (`acquisition`, `arrival`).
    pub stamps: String,
    /// The tracker's delay the controller was given (ms).
    pub tracking_delay_ms: f64,
    /// The temporal calibration that timed the simulated tracker, if one did.
    pub temporal_calibration: Option<TimedTracker>,
    /// The transmissions the drive host and the controller were given.
    pub transmissions: Transmissions,
    /// `--open-loop`.
    pub open_loop: bool,
    /// The servo's name.
    pub servo: String,
    /// `--wait`.
    pub wait: String,
    /// How each process of the pipeline waits.
    pub waits: BTreeMap<String, String>,
    /// `--placement`.
    pub placement: String,
    /// `--pipeline-idle`.
    pub pipeline_idle: String,
    /// `--igtl-control`.
    pub igtl_control: bool,
    /// The viewers' port, with control.
    pub igtl_viewer_port: Option<u16>,
    /// The faults injected (`--fault`).
    pub faults: Vec<String>,
    /// The navigation's dialect, with control.
    pub brp_dialect: Option<String>,
    /// The ROS 2 side.
    pub ros2: Ros2Run,
    /// The memory figures' warm-up (s).
    pub warmup_s: f64,
    /// The calibration's errors against the simulator's truth (the
    /// calibration's own output), where the run calibrated.
    pub calibration_errors_vs_truth: Option<registration::CalibrationErrors>,
}

/// The run's ROS 2 side.
#[derive(Debug, Clone, Serialize)]
pub struct Ros2Run {
    /// `--ros2`: the graph on DDS.
    pub graph: bool,
    /// `--ros2-control`: commands from ROS.
    pub control: bool,
    /// `--bag`: where the run was recorded as a bag.
    pub bag: Option<PathBuf>,
}

/// The drives' transmissions the drive host applies and the controller
/// predicts the errors of, and where they came from.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Transmissions {
    /// The file the drive host and the controller read (none: both run
    /// without, the encoders taken for the joints).
    pub file: Option<PathBuf>,
    /// Where they came from.
    pub source: TransmissionsSource,
    /// The temporal calibration that measured them, if this run did, apart
    /// from the one that timed the tracker.
    pub calibration: Option<TimedTracker>,
}

/// Where a run's transmissions came from, as the report says it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum TransmissionsSource {
    /// `--transmissions FILE`.
    Given,
    /// Measured before this run, by a temporal calibration of the simulator.
    Measured,
    /// Measured by `guidance calibrate`, in the real robot's calibration.
    Calibrated,
    /// A real robot's calibration without them: the fused servo measures
    /// them as it goes.
    NotMeasured,
    /// `--no-transmissions`.
    Off,
    /// A servo that has no use for them.
    Unused,
}
