//! The feed's figures, whichever source it ran, and the simulated plant's
//! truth.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::by_target_id;
use crate::stats::SampleCounts;
use crate::wire::SetpointStatus;

/// One hold, as the drives lived it. Triples are translation (mm), rotation
/// (°), insertion (mm), and their speeds per second.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StopRecord {
    /// The setpoint's status (`holding`, `drives_off`, `faulted`).
    pub status: SetpointStatus,
    /// When the hold reached the drives (s): after the plant started, or
    /// on this host's monotonic clock for a driver's.
    pub at_s: f64,
    /// The motors' speed then (the plant's mean over the last few ms of its
    /// truth; a driver's over its last two readings); none where it was
    /// not known, and then nothing judges the travel.
    pub motor_speed: Option<[f64; 3]>,
    /// The distance each motor needs to stop from that speed at the servo's
    /// hardest braking, `v² / 2a`.
    pub braking: Option<[f64; 3]>,
    /// How far each motor went on after the hold arrived.
    pub motor_travel: [f64; 3],
    /// How far each joint went on (its lag behind the motor included);
    /// none where the joints are not known.
    pub joint_travel: Option<[f64; 3]>,
    /// The most each motor came back from the furthest it had gone.
    pub motor_back: [f64; 3],
    /// The same for each joint.
    pub joint_back: Option<[f64; 3]>,
    /// How often the drives were seen while the hold lasted (the plant's
    /// ticks, a driver's readings): none, and a motion followed the hold
    /// before anything of it was seen, so nothing here is measured.
    pub sights: u64,
}

/// What became of the setpoints, and what the host did to the drives.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct HostCounts {
    /// The setpoints: written (`processed`), overtaken in the same batch
    /// (`superseded`), refused by reason (`not_newer`, `drives_off`,
    /// `driver_restarted`, `unknown_status`), and the gaps in their
    /// sequence (`lost`).
    pub setpoints: SampleCounts,
    /// New commanders, whose sequence started again.
    pub commander_restarts: u64,
    /// Times EMERGENCY switched the drives off.
    pub switched_off: u64,
    /// Times a `DrivesOn` switched them on again.
    pub switched_on: u64,
    /// Motions the watchdog held, no setpoint following them in time.
    pub watchdog_holds: u64,
    /// Times the drives' driver restarted.
    pub driver_restarts: u64,
    /// Holds that overtook motion setpoints (drained with them, never
    /// written), and so held the drives at the last command they took.
    pub holds_short_of_untaken_motion: u64,
}

/// One target's truth, as the plant scored it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TruthFigures {
    /// The true tip error at the target's last setpoint (mm).
    pub error_mm: f64,
    /// From its first setpoint until it came within tolerance for good (s).
    pub time_to_converge_s: Option<f64>,
    /// The largest true error after it first came within tolerance (mm).
    pub overshoot_mm: Option<f64>,
}

/// The simulated tracker, as the plant ran it.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TrackingFigures {
    /// Its rate (Hz).
    pub rate_hz: f64,
    /// Its latency (ms).
    pub latency_ms: f64,
    /// Its jitter (ms).
    pub jitter_ms: f64,
    /// What its stamps are (`acquisition`, `arrival`).
    pub stamps: String,
    /// Samples acquired but not yet delivered as the run ended.
    pub in_flight_at_end: usize,
}

/// How far the encoders moved while the controller held (mm, °, mm): a
/// hold that holds moves nothing.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct HoldMotion {
    /// Spells of holding.
    pub spells: u64,
    /// The most each encoder moved during one.
    pub max_motion: [f64; 3],
}

/// A fault the plant struck (`tracker-feed sim --fault`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StruckFault {
    /// What failed (its command-line name).
    pub kind: String,
    /// The joint (its name), or every joint.
    pub joint: Option<String>,
    /// When it was armed (s after the plant started).
    pub armed_s: Option<f64>,
    /// When it struck (s after the plant started).
    pub struck_s: f64,
    /// When it ended (s after the plant started), for one that lasts a while.
    pub ended_s: Option<f64>,
    /// The motor's speed as it struck (mm/s or °/s; the fastest joint's
    /// without a joint).
    pub motor_speed: f64,
}

/// One insertion of the needle into the plant's tissue.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TissueInsertion {
    /// Its curvature near the entry (1/mm): the tissue's mean plus this
    /// insertion's draw.
    pub curvature_per_mm: f64,
    /// The deepest its tip went past the entry (mm).
    pub deepest_mm: f64,
    /// The tip's sideways deflection from the straight line there (mm).
    pub deflection_mm: f64,
    /// The most any point of its shaft in tissue moved off its track (mm).
    pub sweep_mm: f64,
    /// The target of the setpoints in force as the tip entered the tissue
    /// (the plant's, where it scores the tip): the motion that put it in.
    pub target_id: Option<u32>,
    /// How far the tissue had pushed that target then (mm).
    pub target_displacement_mm: f64,
    /// When the plant first saw the tip in tissue (s of the plant's clock).
    pub entered_s: Option<f64>,
    /// When it went deepest (s of the plant's clock).
    pub deepest_s: Option<f64>,
}

/// The joints' truth as the run ended.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct FinalJoints {
    /// Translation (mm).
    pub translation_mm: f64,
    /// Rotation (°).
    pub rotation_deg: f64,
    /// Insertion (mm).
    pub insertion_mm: f64,
}

/// What the simulated plant (`tracker-feed sim`) adds: its truth.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PlantFigures {
    /// The CPU of its sends of markers and joint states (ns, sampled).
    pub cpu_publishing_ns: u64,
    /// The rest: the simulation and its taking of setpoints (ns).
    pub cpu_plant_ns: u64,
    /// Each target's truth, by id.
    #[serde(with = "by_target_id")]
    pub truth: BTreeMap<u32, TruthFigures>,
    /// The simulated tracker.
    pub tracking: TrackingFigures,
    /// How far the encoders moved while the controller held.
    pub holds: HoldMotion,
    /// The faults it struck.
    pub faults: Vec<StruckFault>,
    /// Each insertion of the needle into tissue, with `[needle]`.
    pub needle_insertions: Option<Vec<TissueInsertion>>,
    /// When the plant started (ns, `CLOCK_MONOTONIC`).
    pub plant_start_ns: u64,
    /// What each hold did to the plant, by its truth.
    pub stops: Vec<StopRecord>,
    /// Holds in all (records past the first are only counted).
    pub stops_count: u64,
    /// The drive host's: the setpoints, the switches, the watchdog.
    pub drive_host: HostCounts,
    /// The needle tip's truth as the run ended (scanner, mm).
    pub final_tip_scanner_mm: [f64; 3],
    /// The joints' truth as the run ended.
    pub final_joints: FinalJoints,
}

/// The feed's figures, whichever source it ran: a replay, a live tracker,
/// the simulated plant (which adds its truth).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct FeedFigures {
    /// Its CPU time (ns; the simulator's both threads).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cpu_ns: Option<u64>,
    /// A paced replay's: from its first sample to its last (ns).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub elapsed_ns: Option<u64>,
    /// Joint states it published, where it published any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub joint_states_published: Option<u64>,
    /// The simulated plant's truth, where it ran the plant.
    #[serde(default, flatten, skip_serializing_if = "Option::is_none")]
    pub plant: Option<PlantFigures>,
    /// A live tracker's link (`tracker-feed igtl`), where it ran one.
    #[serde(default, flatten, skip_serializing_if = "Option::is_none")]
    pub link: Option<TrackerLinkFigures>,
}

/// A live tracker's OpenIGTLink link, as `tracker-feed igtl` kept it.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TrackerLinkFigures {
    /// The tracker's address.
    pub server: String,
    /// Its connections.
    pub connections: TrackerConnections,
    /// What became of its messages other than frames.
    pub messages: MessageCounts,
}

/// What happened to a live tracker's connections.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TrackerConnections {
    /// Connections made.
    pub established: u64,
    /// Attempts that failed.
    pub failed_attempts: u64,
    /// Why connections ended, by reason (`closed_by_server`, or a decode
    /// error's kind: `crc`, `truncated`, `body_too_large`, …).
    pub ended: BTreeMap<String, u64>,
}

/// What became of a live tracker's messages other than frames.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct MessageCounts {
    /// Transforms and positions used, by device.
    pub used: BTreeMap<String, u64>,
    /// Tool reports with a status other than OK, by device.
    pub invalid: BTreeMap<String, u64>,
    /// Messages of devices no marker names, by device.
    pub other_devices: BTreeMap<String, u64>,
    /// Messages of types that carry no position (STATUS, IMAGE, …), by type.
    pub other_types: BTreeMap<String, u64>,
    /// Frames that ended with a named tool missing.
    pub incomplete_frames: u64,
    /// Reports older than the frame in hand (dropped; the frame moved on).
    pub late: u64,
}
