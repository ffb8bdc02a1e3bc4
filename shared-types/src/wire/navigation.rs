//! The navigation's commands to the controller, and how each target ended.

use super::*;

/// Which frame a target point is in, on the wire.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TargetFrameCode {
    /// Scanner coordinates.
    Scanner = 0,
    /// Robot coordinates.
    Robot = 1,
}

/// Room for a target's label on the wire (bytes of UTF-8, null-padded):
/// a Slicer markup's name has 64.
pub const TARGET_LABEL_BYTES: usize = 64;

/// What a navigation command asks of the controller.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NavigationKind {
    /// End the target in hand, drop the queue, and go to this target.
    Move = 1,
    /// Append this target to the queue.
    Queue = 2,
    /// Hold at once where the robot is, dropping every target.
    Stop = 3,
    /// Hold at once and switch the drives off: no setpoint until `Enable`.
    Emergency = 4,
    /// START_UP: drives on, and a latched drive fault cleared if the drives
    /// answer; the controller answers with a [`DriveEvent`] naming this
    /// command's `seq`.
    Enable = 5,
    /// End the target in hand, drop the queue, and put the needle into this
    /// target (the robot aligned): by the controller's needle strategy
    /// where it runs one (`[needle]`: aligned out of tissue, inserted,
    /// re-inserted where it would miss), else as [`NavigationKind::Move`].
    Insert = 6,
    /// End the target in hand, drop the queue, and draw the needle back to
    /// this point moving the insertion alone, translation and rotation held
    /// where they are: the needle is in tissue, which a sideways motion
    /// would tear.
    Withdraw = 7,
}

impl NavigationKind {
    /// The kind of a wire code.
    pub fn from_code(code: u32) -> Option<Self> {
        [
            Self::Move,
            Self::Queue,
            Self::Stop,
            Self::Emergency,
            Self::Enable,
            Self::Insert,
            Self::Withdraw,
        ]
        .into_iter()
        .find(|k| *k as u32 == code)
    }

    /// The name in reports.
    pub fn name(self) -> &'static str {
        match self {
            NavigationKind::Move => "move",
            NavigationKind::Queue => "queue",
            NavigationKind::Stop => "stop",
            NavigationKind::Emergency => "emergency",
            NavigationKind::Enable => "enable",
            NavigationKind::Insert => "insert",
            NavigationKind::Withdraw => "withdraw",
        }
    }
}

/// A command from the navigation (the OpenIGTLink bridge) to the controller.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("needle_bridge::NavigationCommand.v2")]
pub struct NavigationCommand {
    /// This stream's own sequence number.
    pub seq: u64,
    /// When the message that caused it was received (ns).
    pub received_ns: u64,
    /// The target point (mm), for `Move` and `Queue`.
    pub point_mm: [f64; 3],
    /// The target's id, as the controller reports it back.
    pub target_id: u32,
    /// A [`TargetFrameCode`]: the frame of `point_mm`.
    pub frame: u32,
    /// A [`NavigationKind`] code.
    pub kind: u32,
    /// The target's label (UTF-8, null-padded, cut at a character boundary).
    pub label: [u8; TARGET_LABEL_BYTES],
}

impl NavigationCommand {
    /// A command of `kind`; a target's fields zero.
    pub fn new(seq: u64, received_ns: u64, kind: NavigationKind) -> Self {
        Self {
            seq,
            received_ns,
            point_mm: [0.0; 3],
            target_id: 0,
            frame: TargetFrameCode::Robot as u32,
            kind: kind as u32,
            label: [0; TARGET_LABEL_BYTES],
        }
    }

    /// A `Move` or `Queue` of target `id` labelled `label` at `point_mm` in `frame`.
    pub fn target(
        seq: u64,
        received_ns: u64,
        kind: NavigationKind,
        id: u32,
        label: &str,
        point_mm: [f64; 3],
        frame: TargetFrameCode,
    ) -> Self {
        Self {
            point_mm,
            target_id: id,
            frame: frame as u32,
            label: text_field(label),
            ..Self::new(seq, received_ns, kind)
        }
    }

    /// The kind, or `None` for an unknown code.
    pub fn kind(&self) -> Option<NavigationKind> {
        NavigationKind::from_code(self.kind)
    }

    /// The label.
    pub fn label(&self) -> String {
        field_text(&self.label)
    }
}

/// How a target ended, as the controller reports it.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TargetOutcome {
    /// Outside the workspace (or on the axis): no setpoint was sent for it.
    Refused = 1,
    /// On target for the dwell.
    Converged = 2,
    /// Timed out, or the run stopped, before it converged.
    NotConverged = 3,
}

impl TargetOutcome {
    /// The outcome of a wire code.
    pub fn from_code(code: u32) -> Option<Self> {
        [Self::Refused, Self::Converged, Self::NotConverged]
            .into_iter()
            .find(|s| *s as u32 == code)
    }
}

/// Room for a target event's reason text (bytes of UTF-8, null-padded).
pub const TARGET_REASON_BYTES: usize = 120;

/// A target's end, controller → whoever shows it (the OpenIGTLink bridge).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("needle_bridge::TargetEvent.v1")]
pub struct TargetEvent {
    /// This stream's own sequence number.
    pub seq: u64,
    /// When the controller decided (ns).
    pub decided_ns: u64,
    /// The target, in scanner coordinates (mm).
    pub target_scanner_mm: [f64; 3],
    /// The target's id.
    pub target_id: u32,
    /// A [`TargetOutcome`] code.
    pub outcome: u32,
    /// Why, for a refusal; otherwise what the controller noted of how it
    /// ended, if anything (a needle strategy's insertion: `insertion 1 of
    /// 3: predicted miss 1.40 mm, drawn back`). UTF-8, null-padded, cut at
    /// a character boundary.
    pub reason: [u8; TARGET_REASON_BYTES],
}

impl TargetEvent {
    /// An event with `reason` cut to fit.
    pub fn new(
        seq: u64,
        decided_ns: u64,
        target_id: u32,
        target_scanner_mm: [f64; 3],
        outcome: TargetOutcome,
        reason: &str,
    ) -> Self {
        Self {
            seq,
            decided_ns,
            target_scanner_mm,
            target_id,
            outcome: outcome as u32,
            reason: text_field(reason),
        }
    }

    /// The outcome, or `None` for an unknown code.
    pub fn outcome(&self) -> Option<TargetOutcome> {
        TargetOutcome::from_code(self.outcome)
    }

    /// The reason text (lossy if a peer wrote bad bytes).
    pub fn reason(&self) -> String {
        field_text(&self.reason)
    }
}
