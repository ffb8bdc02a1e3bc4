//! What each process reports of its run beside its latency and its counts
//! (`ProcessStats.extra`): its figures, typed. The process writes them and
//! the launcher reads them through the same struct, so a renamed or
//! retyped field fails to build or to read, and never drifts silently.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::stats::{Applied, SampleCounts, WaitStats};
use crate::wire::{SetpointStatus, TargetEvent, TargetOutcome};

/// The law one target runs under.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Law {
    /// Encoders corrected by tracking.
    Fused,
    /// Tracking alone.
    Tracking,
    /// Encoders alone.
    Encoders,
}

/// How a target ended.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TargetResult {
    /// The target's id.
    pub id: u32,
    /// Whether the inverse kinematics found joints inside the workspace.
    pub reachable: bool,
    /// Why not, for a refused target.
    pub refused_reason: Option<String>,
    /// The joint to blame, for a refused target.
    pub refused_joint: Option<String>,
    /// The law it ran under (none for a target never started).
    pub law: Option<Law>,
    /// Whether the predicted tip error stayed below tolerance for the dwell
    /// (for the encoder law: by the encoders alone).
    pub converged: bool,
    /// From the target's start until it first came within tolerance, as the
    /// controller saw it, for a converged target (s).
    pub time_to_converge_s: Option<f64>,
    /// The predicted tip error when the target ended (mm).
    pub tracked_error_mm: Option<f64>,
    /// Setpoints sent for this target.
    pub setpoints_sent: u64,
    /// Usable poses taken while it ran.
    pub poses_used: u64,
    /// Times the fused law found a joint beyond its goal and approached
    /// again from its side.
    pub reapproaches: u32,
    /// The target in scanner coordinates (mm).
    pub target_scanner_mm: [f64; 3],
    /// Why a reachable target did not converge, where the controller can
    /// say why (every pose refused and for what; no encoders).
    pub note: Option<String>,
    /// The target's label (as the targets file or the navigation gave it).
    pub label: Option<String>,
}

impl TargetResult {
    /// The result as a target event on the wire, numbered `seq`.
    pub fn to_event(&self, seq: u64, decided_ns: u64) -> TargetEvent {
        let outcome = match (self.reachable, self.converged) {
            (false, _) => TargetOutcome::Refused,
            (true, true) => TargetOutcome::Converged,
            (true, false) => TargetOutcome::NotConverged,
        };
        TargetEvent::new(
            seq,
            decided_ns,
            self.id,
            self.target_scanner_mm,
            outcome,
            self.refused_reason
                .as_deref()
                .or(self.note.as_deref())
                .unwrap_or(""),
        )
    }
}

/// Why the controller held.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HoldReason {
    /// No usable pose for the tracking's stale time.
    TrackingStale,
    /// No joint state for the encoders' stale time.
    EncodersStale,
}

/// One spell of holding.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HoldSpell {
    /// Why.
    pub reason: HoldReason,
    /// When it began (ns).
    pub began_ns: u64,
    /// From the last usable pose's acquisition to the hold (ms).
    pub since_last_acquired_ms: Option<f64>,
    /// From the last usable pose's arrival to the hold (ms).
    pub since_last_pose_ms: Option<f64>,
    /// The stale time in force (ms).
    pub stale_after_ms: f64,
    /// How long it held (ms), once it ended.
    pub held_ms: Option<f64>,
}

/// The first and last sequence number read from one publisher in turn.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct SeqRange {
    /// The first.
    pub first: u64,
    /// The last.
    pub last: u64,
}

/// One navigation command, as the report shows it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NavigationRecord {
    /// Its kind's name (`move`, `stop`, …; `unknown` for one not known).
    pub kind: String,
    /// The target it names.
    pub target_id: u32,
    /// Setpoints published before it (the controller's own bookkeeping).
    #[serde(skip)]
    pub published_before: u64,
    /// Setpoints published from it until the next command (or the end): a
    /// stop's is its one hold, an emergency's its one drives-off.
    pub setpoints_after: u64,
}

/// A drive fault the controller detected.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FaultRecord {
    /// The fault's name (`stall`, `encoder_freeze`, …).
    pub kind: String,
    /// The joint's name, where one joint is to blame.
    pub joint: Option<String>,
    /// When it was detected (ns, `CLOCK_MONOTONIC`).
    pub detected_ns: u64,
    /// `<joint>: <kind>: …`, as STATUS texts carry it.
    pub text: String,
}

/// One insertion of the needle strategy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InsertionRecord {
    /// The target it was for.
    pub target: u32,
    /// 1 for the first insertion of a target.
    pub attempt: u32,
    /// Its id with the controller.
    pub id: u32,
    /// The bend it learned (1/mm), where it judged one.
    pub learned_curvature_per_mm: Option<f64>,
    /// That bend's bevel (°).
    pub learned_bevel_deg: Option<f64>,
    /// The tip readings the bend was fitted to.
    pub readings: Option<usize>,
    /// The miss it predicted at the judging (mm).
    pub predicted_miss_mm: Option<f64>,
    /// Whether it was drawn back for another.
    pub retracted: bool,
    /// How far its confirmation images showed the target pushed (mm).
    pub seen_push_mm: Option<f64>,
}

/// The needle strategy's account.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NeedleFigures {
    /// `straight` or `compensated`.
    pub strategy: String,
    /// The most insertions a target gets.
    pub max_insertions: u32,
    /// Every insertion, in order.
    pub insertions: Vec<InsertionRecord>,
    /// The controller's id of each target's last insertion, by target.
    #[serde(default)]
    pub final_ids: BTreeMap<u32, u32>,
    /// Why the strategy was ended early, if it was.
    pub ended: Option<String>,
}

/// The controller's figures.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ControllerFigures {
    /// How each target ended, in order.
    pub targets: Vec<TargetResult>,
    /// What became of the joint states.
    pub joint_states: SampleCounts,
    /// The joint states' sequence numbers, per publisher in turn.
    pub joint_states_seqs: Vec<SeqRange>,
    /// Times it held.
    pub holds: u64,
    /// Holds the drive host held short, which the controller took for its
    /// command.
    pub holds_short_taken: u64,
    /// The first spells of holding.
    pub hold_spells: Vec<HoldSpell>,
    /// Why it was holding at exit, if it was.
    pub holding_at_exit: Option<HoldReason>,
    /// The tracking's stale time (ms).
    pub stale_after_ms: f64,
    /// The tracking's period, as learned (ms).
    pub tracking_period_ms: Option<f64>,
    /// New pose publishers (a restarted registration).
    pub source_restarts: u64,
    /// New joint-state publishers (a restarted feed or driver).
    pub encoder_restarts: u64,
    /// What became of the navigation's commands.
    pub navigation: SampleCounts,
    /// The first navigation commands.
    pub navigation_log: Vec<NavigationRecord>,
    /// Whether EMERGENCY had the drives off at exit.
    pub drives_off_at_exit: bool,
    /// The drive faults it detected, in order.
    pub faults: Vec<FaultRecord>,
    /// The fault latched at exit, if any.
    pub fault_at_exit: Option<String>,
    /// Setpoints sent while a fault was latched that were no brake (a
    /// defect if ever non-zero).
    pub setpoints_while_faulted_not_held: u64,
    /// Its loop's CPU time (ns).
    pub cpu_ns: u64,
    /// What its waits did.
    pub wait: WaitStats,
    /// The needle strategy's account, where one ran.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub needle: Option<NeedleFigures>,
    /// How the process ran (its flags and placement), for a process run
    /// from the command line.
    #[serde(default, flatten, skip_serializing_if = "Option::is_none")]
    pub run: Option<ControllerRun>,
}

/// How a controller process was run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControllerRun {
    /// `--open-loop`.
    pub open_loop: bool,
    /// The servo's name (`fused`, `tracking`, `encoders-only`).
    pub servo: String,
    /// `--tracking-delay-ms`: how much earlier than its stamp a pose was
    /// acquired (ms).
    pub tracking_delay_ms: f64,
    /// Where it ran.
    pub placement: Applied,
}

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
    /// Where it ran.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub placement: Option<Applied>,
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

/// A map by target id, written with the ids as JSON's string keys and read
/// back from them. Read through a flattened struct (the plant's figures),
/// serde hands the keys over as strings, which a `u32` key refuses: so the
/// ids are parsed here, and one that is not a number is named.
mod by_target_id {
    use std::collections::BTreeMap;

    use serde::de::Error as _;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    pub fn serialize<S: Serializer, T: Serialize>(
        map: &BTreeMap<u32, T>,
        serializer: S,
    ) -> Result<S::Ok, S::Error> {
        map.serialize(serializer)
    }

    pub fn deserialize<'de, D: Deserializer<'de>, T: Deserialize<'de>>(
        deserializer: D,
    ) -> Result<BTreeMap<u32, T>, D::Error> {
        BTreeMap::<String, T>::deserialize(deserializer)?
            .into_iter()
            .map(|(id, v)| {
                id.parse()
                    .map(|id| (id, v))
                    .map_err(|_| D::Error::custom(format!("target id `{id}` is not a number")))
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The controller's figures with every optional part present.
    fn full() -> ControllerFigures {
        let mut joint_states = SampleCounts {
            processed: 40,
            ..Default::default()
        };
        joint_states.reject("not_newer");
        ControllerFigures {
            targets: vec![TargetResult {
                id: 3,
                reachable: true,
                law: Some(Law::Fused),
                converged: true,
                time_to_converge_s: Some(1.5),
                label: Some("apex".into()),
                target_scanner_mm: [1.0, 2.0, 3.0],
                ..Default::default()
            }],
            joint_states,
            joint_states_seqs: vec![SeqRange { first: 0, last: 9 }],
            holds: 2,
            holds_short_taken: 1,
            hold_spells: vec![HoldSpell {
                reason: HoldReason::TrackingStale,
                began_ns: 5,
                since_last_acquired_ms: Some(210.0),
                since_last_pose_ms: None,
                stale_after_ms: 200.0,
                held_ms: Some(30.0),
            }],
            holding_at_exit: Some(HoldReason::EncodersStale),
            stale_after_ms: 200.0,
            tracking_period_ms: Some(100.0),
            navigation_log: vec![NavigationRecord {
                kind: "stop".into(),
                target_id: 3,
                published_before: 0,
                setpoints_after: 1,
            }],
            faults: vec![FaultRecord {
                kind: "stall".into(),
                joint: Some("insertion".into()),
                detected_ns: 7,
                text: "insertion: stall: …".into(),
            }],
            fault_at_exit: Some("insertion: stall: …".into()),
            needle: Some(NeedleFigures {
                strategy: "compensated".into(),
                max_insertions: 3,
                insertions: vec![InsertionRecord {
                    target: 3,
                    attempt: 1,
                    id: 10031,
                    learned_curvature_per_mm: Some(0.003),
                    learned_bevel_deg: Some(80.0),
                    readings: Some(12),
                    predicted_miss_mm: Some(0.4),
                    retracted: false,
                    seen_push_mm: None,
                }],
                final_ids: [(3, 10031)].into(),
                ended: None,
            }),
            run: Some(ControllerRun {
                open_loop: false,
                servo: "fused".into(),
                tracking_delay_ms: 0.0,
                placement: Applied {
                    cpu: Some(1),
                    fifo_priority: None,
                },
            }),
            ..Default::default()
        }
    }

    /// Written and read back, the figures are what was written; the keys a
    /// stats file has are the ones its readers (the launcher, the tests,
    /// a user's script) look for.
    #[test]
    fn the_controllers_figures_read_back_as_written_under_their_keys() {
        let f = full();
        let json = serde_json::to_value(&f).unwrap();
        let back: ControllerFigures = serde_json::from_value(json.clone()).unwrap();
        assert_eq!(back, f);
        for key in [
            "targets",
            "joint_states",
            "joint_states_seqs",
            "holds",
            "holds_short_taken",
            "hold_spells",
            "holding_at_exit",
            "faults",
            "fault_at_exit",
            "navigation_log",
            "drives_off_at_exit",
            "cpu_ns",
            "wait",
            "needle",
            "open_loop",
            "servo",
            "placement",
        ] {
            assert!(json.get(key).is_some(), "no `{key}` in {json}");
        }
        assert_eq!(json["holding_at_exit"], "encoders_stale");
        assert_eq!(json["targets"][0]["law"], "fused");
        // A controller run by a test or the benchmark has no run of its
        // own, and no needle: neither key is written.
        let bare = ControllerFigures::default();
        let json = serde_json::to_value(&bare).unwrap();
        assert!(json.get("needle").is_none() && json.get("open_loop").is_none());
        let back: ControllerFigures = serde_json::from_value(json).unwrap();
        assert_eq!(back, bare);
    }

    /// A figure renamed by its writer is an error for its reader, not a
    /// figure silently gone.
    #[test]
    fn figures_missing_a_field_do_not_read() {
        let mut json = serde_json::to_value(full()).unwrap();
        let holds = json["holds"].take();
        json.as_object_mut().unwrap().remove("holds");
        json["hold_count"] = holds;
        let e = serde_json::from_value::<ControllerFigures>(json).unwrap_err();
        assert!(e.to_string().contains("missing field `holds`"), "{e}");
    }

    /// The simulated feed's figures read back as written, under the keys
    /// its readers look for; a replay's have none of the plant's, and a
    /// live tracker's link reads apart.
    #[test]
    fn the_feeds_figures_read_back_as_written_whichever_source_ran() {
        let stop = StopRecord {
            status: SetpointStatus::Holding,
            at_s: 1.5,
            motor_speed: Some([1.0, 2.0, 3.0]),
            braking: Some([0.001, 0.002, 0.003]),
            motor_travel: [0.0; 3],
            joint_travel: None,
            motor_back: [0.0; 3],
            joint_back: None,
            sights: 4,
        };
        let sim = FeedFigures {
            cpu_ns: Some(5),
            joint_states_published: Some(9),
            placement: Some(Applied::default()),
            plant: Some(PlantFigures {
                truth: [(
                    1,
                    TruthFigures {
                        error_mm: 0.1,
                        time_to_converge_s: None,
                        overshoot_mm: Some(0.2),
                    },
                )]
                .into(),
                stops: vec![stop],
                stops_count: 1,
                faults: vec![StruckFault {
                    kind: "stall".into(),
                    joint: Some("insertion".into()),
                    armed_s: None,
                    struck_s: 2.0,
                    ended_s: None,
                    motor_speed: 3.0,
                }],
                needle_insertions: Some(vec![TissueInsertion {
                    curvature_per_mm: 0.003,
                    deepest_mm: 30.0,
                    deflection_mm: 2.0,
                    sweep_mm: 0.01,
                    target_id: Some(10011),
                    target_displacement_mm: 1.0,
                    entered_s: Some(3.0),
                    deepest_s: None,
                }]),
                ..Default::default()
            }),
            ..Default::default()
        };
        let json = serde_json::to_value(&sim).unwrap();
        assert_eq!(
            serde_json::from_value::<FeedFigures>(json.clone()).unwrap(),
            sim
        );
        for key in [
            "cpu_ns",
            "cpu_plant_ns",
            "cpu_publishing_ns",
            "truth",
            "joint_states_published",
            "stops",
            "faults",
            "needle_insertions",
            "drive_host",
            "final_tip_scanner_mm",
        ] {
            assert!(json.get(key).is_some(), "no `{key}` in {json}");
        }
        assert_eq!(json["stops"][0]["status"], "holding");
        let replay = FeedFigures {
            cpu_ns: Some(5),
            elapsed_ns: Some(7),
            ..Default::default()
        };
        let json = serde_json::to_value(&replay).unwrap();
        assert!(json.get("truth").is_none() && json.get("server").is_none());
        assert_eq!(serde_json::from_value::<FeedFigures>(json).unwrap(), replay);
        let live = FeedFigures {
            link: Some(TrackerLinkFigures {
                server: "127.0.0.1:18944".into(),
                ..Default::default()
            }),
            ..Default::default()
        };
        let json = serde_json::to_value(&live).unwrap();
        assert_eq!(serde_json::from_value::<FeedFigures>(json).unwrap(), live);
    }
}
