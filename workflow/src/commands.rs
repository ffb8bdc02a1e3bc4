//! The phase commands (`CMD_<id>` with a phase's name): the transition
//! checked against the workflow's rules, then what entering the phase does,
//! each reply in the order the navigation reads them.

use igtl::status_code;

use super::{
    Action, Dialect, MotionKind, Output, Phase, Reply, Workflow, device, error_name, status,
    string, transition,
};

impl Workflow {
    pub(crate) fn on_phase_command(&mut self, id: &str, text: &str, out: &mut Output) {
        out.replies.push(string(&device("ACK_", id), text));
        let allowed = Phase::from_name(text)
            .ok_or_else(|| format!("{text:?} is not a phase of the workflow"))
            .and_then(|to| {
                transition(self.phase, to, self.stopped_in)
                    .map(|()| to)
                    .map_err(|d| d.to_string())
            });
        let to = match allowed {
            Ok(to) => to,
            Err(why) => return self.deny(id, text, why, out),
        };
        let from = self.phase;
        // Leaving a phase ends the motion in hand; the new phase may start another.
        let (moving, last_position) = self.end_motion();
        self.phase = to;
        self.report.phases.push(to);
        out.replies.push(self.current_status());
        let mut note = format!("CMD_{id} {from} → {to}");
        self.enter(to, from, moving, &mut note, out);
        self.report.note(note);
        if last_position {
            out.replies.push(self.current_position());
        }
    }

    /// A command the workflow refuses: the phase stays, and the refusal is
    /// told under the command's name.
    fn deny(&mut self, id: &str, text: &str, why: String, out: &mut Output) {
        self.report.denied += 1;
        self.report.note(format!("CMD_{id} {text}: {why}"));
        out.replies.push(status(
            "CURRENT_STATUS",
            status_code::OK,
            0,
            self.phase.name(),
            String::new(),
        ));
        out.replies.push(status(
            text,
            status_code::ACCESS_DENIED,
            0,
            "ACCESS_DENIED",
            why,
        ));
    }

    /// What entering `to` from `from` does (`moving`: a motion was in hand).
    fn enter(&mut self, to: Phase, from: Phase, moving: bool, note: &mut String, out: &mut Output) {
        match to {
            Phase::Undefined => {}
            Phase::StartUp => {
                // The controller answers for the drives (on_drives_answer).
                out.actions.push(Action::Enable);
                self.start_up_pending = Some(None);
                note.push_str(": asking the drives");
                self.target = None;
                self.aligned = false;
                self.reached = false;
            }
            Phase::Planning | Phase::Calibration => {
                if self.dialect == Dialect::Brp2021 {
                    out.replies.push(self.ok(to));
                }
            }
            Phase::Targeting => self.enter_targeting(note, out),
            Phase::MoveToTarget => self.enter_move_to_target(from, note, out),
            Phase::Manual => {
                // The operator may move the robot: what was aligned is not known to be.
                self.aligned = false;
                self.reached = false;
                out.replies.push(self.ok(to));
            }
            Phase::Stop => {
                if from != Phase::Stop {
                    self.stopped_in = from;
                }
                out.actions.push(Action::Stop);
                note.push_str(if moving {
                    ": held mid-motion"
                } else {
                    ": holding"
                });
                out.replies.push(self.ok(to));
            }
            Phase::Emergency => {
                self.drives_off = true;
                self.aligned = false;
                self.reached = false;
                out.actions.push(Action::Emergency);
                note.push_str(": drives off");
                out.replies.push(self.ok(to));
            }
        }
    }

    /// TARGETING: ready once calibrated; in 2021 it aligns to a target
    /// already accepted.
    fn enter_targeting(&mut self, note: &mut String, out: &mut Output) {
        let to = Phase::Targeting;
        if let Some(fault) = self.refuse_for_fault(to, out) {
            note.push_str(&fault);
            return;
        }
        match self.targeting_ready() {
            Err((code, why)) => {
                note.push_str(&format!(": not ready, {why}"));
                out.replies
                    .push(status(to.name(), code, 0, error_name(code), why));
            }
            Ok(()) => {
                out.replies.push(self.ok(to));
                if self.dialect == Dialect::Brp2021 && self.target.is_some() && !self.aligned {
                    self.start_motion(MotionKind::Align, out);
                    note.push_str(": aligning to the accepted target");
                }
            }
        }
    }

    /// MOVE_TO_TARGET: the insertion (2021) or the whole motion (2013), once
    /// ready.
    fn enter_move_to_target(&mut self, from: Phase, note: &mut String, out: &mut Output) {
        let to = Phase::MoveToTarget;
        if let Some(fault) = self.refuse_for_fault(to, out) {
            note.push_str(&fault);
            return;
        }
        match self.move_ready(from) {
            Err(why) => {
                note.push_str(&format!(": not ready, {why}"));
                out.replies.push(status(
                    to.name(),
                    status_code::DEVICE_NOT_READY,
                    0,
                    "NOT_READY",
                    why,
                ));
            }
            Ok(()) => {
                let kind = match self.dialect {
                    Dialect::Brp2021 => MotionKind::Insert,
                    Dialect::Brp2013 => MotionKind::AlignAndInsert,
                };
                self.reached = false;
                self.start_motion(kind, out);
                note.push_str(": moving");
                if self.dialect == Dialect::Brp2021 {
                    out.replies.push(self.ok(to));
                }
            }
        }
    }

    /// With a drive fault latched, `phase` is refused: STATUS 18 under its
    /// name; the note says why.
    pub(crate) fn refuse_for_fault(&self, phase: Phase, out: &mut Output) -> Option<String> {
        let fault = self.drive_fault.as_ref()?;
        out.replies.push(status(
            phase.name(),
            status_code::HARDWARE_FAULT,
            0,
            "HARDWARE_FAULT",
            format!("{fault}; START_UP clears it once the drives answer"),
        ));
        Some(format!(": refused, drive fault latched ({fault})"))
    }

    /// STATUS CURRENT_STATUS with the phase the robot is in.
    fn current_status(&self) -> Reply {
        status(
            "CURRENT_STATUS",
            status_code::OK,
            0,
            self.phase.name(),
            String::new(),
        )
    }

    /// The controller answered START_UP: the drives are `ready` or not
    /// (`why`). Ready clears a latched fault and switches the drives on.
    pub fn on_drives_answer(&mut self, ready: bool, why: &str) -> Output {
        let mut out = Output::default();
        if self.start_up_pending.take().is_none() {
            return out;
        }
        if ready {
            self.drive_fault = None;
            self.drives_off = false;
            self.report.note("START_UP: the drives answer".into());
            out.replies.push(self.ok(Phase::StartUp));
        } else {
            self.report
                .note(format!("START_UP: the drives are not ready: {why}"));
            out.replies.push(status(
                Phase::StartUp.name(),
                status_code::DEVICE_NOT_READY,
                0,
                "NOT_READY",
                format!("the drives are not ready: {why}"),
            ));
        }
        out
    }

    /// The controller reported a drive fault (`text`, `<joint>: <kind>: …`):
    /// latched until a START_UP the drives answer. A motion in hand ends
    /// with STATUS 18 under the phase's name; its position stops.
    pub fn on_drive_fault(&mut self, text: &str) -> Output {
        let mut out = Output::default();
        self.drive_fault = Some(text.to_string());
        self.aligned = false;
        self.reached = false;
        self.report.note(format!("drive fault: {text}"));
        if let Some(m) = self.motion.take() {
            self.report.motions_not_converged += 1;
            out.replies.push(status(
                self.phase.name(),
                status_code::HARDWARE_FAULT,
                0,
                "HARDWARE_FAULT",
                text.to_string(),
            ));
            self.report.note(format!(
                "motion {} ({:?}) ended by the drive fault",
                m.id, m.kind
            ));
        }
        out
    }

    /// The controller told stale drives (`text`): the motion in hand holds
    /// until they read again, and goes on then. The navigation hears STATUS
    /// 7 (time out) under the phase's name, once a spell; the needle's
    /// positions go on meanwhile (where it stands), and the motion's end is
    /// told as ever.
    pub fn on_drives_stale(&mut self, text: &str) -> Output {
        let mut out = Output::default();
        self.report.note(format!("drives stale: {text}"));
        if self.motion.is_some() {
            out.replies.push(status(
                self.phase.name(),
                status_code::TIME_OUT,
                0,
                "DRIVES_STALE",
                text.to_string(),
            ));
        }
        out
    }

    pub(crate) fn ok(&self, phase: Phase) -> Reply {
        status(phase.name(), status_code::OK, 0, "", String::new())
    }

    /// TARGETING can act once a calibration is accepted.
    pub(crate) fn targeting_ready(&self) -> Result<(), (u16, String)> {
        if self.image_from_robot.is_some() {
            return Ok(());
        }
        let code = match self.dialect {
            Dialect::Brp2021 => status_code::ACCESS_DENIED,
            Dialect::Brp2013 => status_code::DEVICE_NOT_READY,
        };
        Err((
            code,
            "no calibration has been accepted (CLB_ in CALIBRATION)".into(),
        ))
    }

    /// MOVE_TO_TARGET can act with an accepted target, (2021) once aligned,
    /// and never straight from MANUAL.
    pub(crate) fn move_ready(&self, from: Phase) -> Result<(), String> {
        if from == Phase::Manual {
            return Err("from MANUAL the robot is not known to be aligned: TARGETING first".into());
        }
        if self.target.is_none() {
            return Err("no target has been accepted (TGT_ in TARGETING)".into());
        }
        if self.dialect == Dialect::Brp2021 && !self.aligned {
            return Err(
                "the robot is not aligned to the target yet (IS_IN_TARGETING_POS 0)".into(),
            );
        }
        Ok(())
    }
}
