//! The controller's figures: how each target ended, its holds, faults,
//! the navigation's commands and the needle's account.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::stats::{SampleCounts, WaitStats};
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
    #[serde(default, with = "super::by_target_id")]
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
    /// How the process ran (its flags), for a process run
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
}
