//! What each process reports of its run beside its latency and its counts
//! (`ProcessStats.extra`): its figures, typed. The process writes them and
//! the launcher reads them through the same struct, so a renamed or
//! retyped field fails to build or to read, and never drifts silently.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::stats::{Applied, SampleCounts, WaitStats};
use crate::wire::{TargetEvent, TargetOutcome};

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
}
