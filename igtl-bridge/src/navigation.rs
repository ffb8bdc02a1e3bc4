//! The navigation side of the bridge: who controls the robot, the workflow's
//! replies to that client, and its actions to the controller over the
//! navigation service. The decisions are the [`workflow`] crate's.

use anyhow::Result;
use igtl::{Content, Message, Timestamp};
use shared_types::figures::{NavigationFigures, SessionFigures};
use shared_types::stats::{Latency, hop};
use shared_types::wire::{
    DriveEvent, DriveState, NavigationCommand, NavigationKind, TargetEvent, TargetFrameCode,
    TargetOutcome,
};
use transport::link::Sink;
use workflow::{Action, Reply, SessionReport, Workflow};

use crate::server::{ClientId, Received, Server};
use transport::tls::Role;

/// Sessions kept for the report; later ones are only counted.
const SESSIONS_KEPT: usize = 64;

/// One ended (or running) session, for the report.
fn session_figures(client: String, report: SessionReport) -> SessionFigures {
    SessionFigures {
        client,
        dialect: report.dialect.map(|d| d.name().to_string()),
        received: report.received,
        phases: report.phases.iter().map(|p| p.name().to_string()).collect(),
        denied: report.denied,
        targets_accepted: report.targets_accepted,
        targets_refused: report.targets_refused,
        motions_converged: report.motions_converged,
        motions_not_converged: report.motions_not_converged,
        log: report.log,
        log_dropped: report.log_dropped,
    }
}

/// The navigation side's state.
pub struct Navigation<S> {
    workflow: Workflow,
    /// Whether clients may drive the robot (`--control`).
    control: bool,
    controlling: Option<(ClientId, String)>,
    commands: S,
    seq: u64,
    wall_minus_monotonic_ns: i64,
    command_to_ack: Latency,
    sessions: Vec<SessionFigures>,
    sessions_dropped: u64,
    refused: u64,
    /// Commands refused because a viewer's certificate sent them.
    refused_viewer: u64,
    commands_sent: std::collections::BTreeMap<&'static str, u64>,
    /// The seq of the last START_UP (`Enable`) sent: its answer names it.
    start_up_seq: Option<u64>,
}

/// Whether a message asks the robot for something (a poll or a status does not).
pub(crate) fn is_command(m: &Message) -> bool {
    match &m.content {
        Content::String { .. } => m.device_name.starts_with("CMD_"),
        Content::Transform { .. } | Content::Point { .. } => true,
        _ => false,
    }
}

impl<S: Sink<NavigationCommand>> Navigation<S> {
    /// The navigation side, sending the controller `commands`.
    pub fn new(
        workflow: Workflow,
        control: bool,
        commands: S,
        wall_minus_monotonic_ns: i64,
    ) -> Self {
        Self {
            workflow,
            control,
            controlling: None,
            commands,
            seq: 0,
            wall_minus_monotonic_ns,
            command_to_ack: Latency::default(),
            sessions: Vec::new(),
            sessions_dropped: 0,
            refused: 0,
            refused_viewer: 0,
            commands_sent: Default::default(),
            start_up_seq: None,
        }
    }

    /// Tells the workflow where the loop believes the robot is.
    pub fn on_tracked(&mut self, joints: robot_model::Joints) {
        self.workflow.on_tracked(joints);
    }

    /// A tip reading (robot frame): CURRENT_POSITION's place where the
    /// workflow shows the observed tip.
    pub fn on_tip(&mut self, tip: nalgebra::Point3<f64>) {
        self.workflow.on_tip(tip);
    }

    fn to_messages(&self, replies: Vec<Reply>, now_ns: u64) -> Vec<Message> {
        let stamp = Timestamp::from_ns(now_ns.saturating_add_signed(self.wall_minus_monotonic_ns));
        replies
            .into_iter()
            .map(|r| Message::new(&r.device, stamp, r.content))
            .collect()
    }

    fn send(
        &mut self,
        kind: NavigationKind,
        target: Option<&workflow::RobotTarget>,
        received_ns: u64,
    ) -> Result<()> {
        let c = match target {
            Some(t) => NavigationCommand::target(
                self.seq,
                received_ns,
                kind,
                t.id,
                &t.label,
                t.robot_mm.coords.into(),
                TargetFrameCode::Robot,
            ),
            None => NavigationCommand::new(self.seq, received_ns, kind),
        };
        self.commands.send(c)?;
        self.seq += 1;
        *self.commands_sent.entry(kind.name()).or_default() += 1;
        Ok(())
    }

    fn act(&mut self, actions: Vec<Action>, received_ns: u64) -> Result<()> {
        for a in actions {
            match a {
                Action::Move(t) => self.send(NavigationKind::Move, Some(&t), received_ns)?,
                Action::Insert(t) => self.send(NavigationKind::Insert, Some(&t), received_ns)?,
                Action::Withdraw(t) => {
                    self.send(NavigationKind::Withdraw, Some(&t), received_ns)?
                }
                Action::Queue(targets) => {
                    // A new list replaces the queue: the first moves, the rest follow.
                    for (i, t) in targets.iter().enumerate() {
                        let kind = if i == 0 {
                            NavigationKind::Move
                        } else {
                            NavigationKind::Queue
                        };
                        self.send(kind, Some(t), received_ns)?;
                    }
                }
                Action::Stop => self.send(NavigationKind::Stop, None, received_ns)?,
                Action::Emergency => self.send(NavigationKind::Emergency, None, received_ns)?,
                Action::Enable => {
                    self.start_up_seq = Some(self.seq);
                    self.send(NavigationKind::Enable, None, received_ns)?;
                }
            }
        }
        Ok(())
    }

    /// What clients sent: the controlling client's messages go to the
    /// workflow; the first command with no one in control starts a session;
    /// anyone else's commands are refused, their polls answered. The replies
    /// go out first, then the actions to the controller: an ACK does not
    /// wait on the controller's stream (its first publication opens the
    /// connection, tens of ms).
    pub fn on_received(&mut self, received: Vec<Received>, server: &mut Server) -> Result<()> {
        self.on_received_from(received, server, true)
    }

    /// What clients of the viewers' port sent: they watch; polls are
    /// answered, commands refused (they go to the control port).
    pub fn on_viewer_received(
        &mut self,
        received: Vec<Received>,
        server: &mut Server,
    ) -> Result<()> {
        self.on_received_from(received, server, false)
    }

    fn on_received_from(
        &mut self,
        received: Vec<Received>,
        server: &mut Server,
        control_port: bool,
    ) -> Result<()> {
        let mut answered = Vec::new();
        let mut actions = Vec::new();
        for r in received {
            let m = &r.message;
            // Slicer's announcement of header version 2 (the server has read it).
            if matches!(m.content, Content::Status { .. }) && m.device_name.is_empty() {
                continue;
            }
            let in_control = control_port
                && self
                    .controlling
                    .as_ref()
                    .is_some_and(|(c, _)| *c == r.client);
            let replies = if !self.control {
                self.refuse(m, "control is off: start the bridge with --igtl-control")
            } else if !control_port {
                self.refuse(
                    m,
                    "this is the viewers' port: commands go to the control port",
                )
            } else if r.who.0 == Role::Viewer && is_command(m) {
                self.refused_viewer += 1;
                let why = format!(
                    "{}: a viewer's certificate; only an operator's ([security] operators) commands",
                    r.who.1
                );
                self.refuse(m, &why)
            } else if in_control {
                let out = self.workflow.on_message(m);
                actions.push((out.actions, r.received_ns));
                out.replies
            } else if self.controlling.is_none() && is_command(m) {
                self.begin_session(r.client, r.who.1.clone());
                let out = self.workflow.on_message(m);
                actions.push((out.actions, r.received_ns));
                out.replies
            } else if let Some((_, who)) = &self.controlling {
                let why = format!("{who} controls the robot; this client may only poll");
                self.refuse(m, &why)
            } else {
                // A poll with no session: answered.
                self.workflow.refuse(m, "")
            };
            let messages = self.to_messages(replies, r.received_ns);
            server.send_to(r.client, &messages);
            if is_command(m) {
                answered.push(r.received_ns);
            }
        }
        if !answered.is_empty() {
            server.flush(shared_types::clock::monotonic_ns());
            let sent = shared_types::clock::monotonic_ns();
            for t in answered {
                self.command_to_ack.record_between(t, sent);
            }
        }
        for (a, received_ns) in actions {
            self.act(a, received_ns)?;
        }
        Ok(())
    }

    fn refuse(&mut self, m: &Message, why: &str) -> Vec<Reply> {
        if is_command(m) {
            self.refused += 1;
        }
        self.workflow.refuse(m, why)
    }

    fn begin_session(&mut self, client: ClientId, peer: String) {
        eprintln!("igtl-bridge: {peer} controls the robot (a new session, in UNDEFINED)");
        self.controlling = Some((client, peer));
        // What came before (polls without a session) is not a session.
        self.workflow.begin_session();
    }

    fn keep(&mut self, report: SessionReport, client: String) {
        if self.sessions.len() < SESSIONS_KEPT {
            self.sessions.push(session_figures(client, report));
        } else {
            self.sessions_dropped += 1;
        }
    }

    /// Clients that went away: the controlling one ends its session (a STOP
    /// if it was moving).
    pub fn on_gone(&mut self, gone: &[ClientId], now_ns: u64) -> Result<()> {
        let Some((id, peer)) = self.controlling.clone() else {
            return Ok(());
        };
        if !gone.contains(&id) {
            return Ok(());
        }
        eprintln!("igtl-bridge: the controlling client {peer} went away; the session ends");
        let out = self.workflow.end_session();
        self.act(out.actions, now_ns)?;
        self.controlling = None;
        let report = self.workflow.begin_session();
        self.keep(report, peer);
        Ok(())
    }

    /// A target ended: if it was the workflow's motion, its replies go to
    /// the controlling client, then the motion that follows (the alignment
    /// after a retract) to the controller, as for a command.
    pub fn on_target_event(
        &mut self,
        e: &TargetEvent,
        server: &mut Server,
        now_ns: u64,
    ) -> Result<()> {
        let converged = e.outcome() == Some(TargetOutcome::Converged);
        let out = self.workflow.on_motion_ended(e.target_id, converged);
        self.reply(out.replies, server, now_ns);
        self.act(out.actions, now_ns)
    }

    /// The controller told the drives' state: the answer to the START_UP
    /// sent, or a fault, goes to the workflow and its replies to the
    /// controlling client.
    pub fn on_drive_event(&mut self, e: &DriveEvent, server: &mut Server, now_ns: u64) {
        let out = match e.state() {
            Some(state @ (DriveState::Ready | DriveState::NotReady))
                if e.answers().is_some() && self.start_up_seq == e.answers() =>
            {
                self.start_up_seq = None;
                self.workflow
                    .on_drives_answer(state == DriveState::Ready, &e.text())
            }
            Some(DriveState::Fault) => self.workflow.on_drive_fault(&e.text()),
            Some(DriveState::Stale) => self.workflow.on_drives_stale(&e.text()),
            _ => return,
        };
        self.reply(out.replies, server, now_ns);
    }

    /// Time passed: the needle's position while it moves.
    pub fn on_tick(&mut self, server: &mut Server, now_ns: u64) {
        let replies = self.workflow.on_tick(now_ns);
        self.reply(replies, server, now_ns);
    }

    fn reply(&mut self, replies: Vec<Reply>, server: &mut Server, now_ns: u64) {
        if replies.is_empty() {
            return;
        }
        if let Some((id, _)) = self.controlling {
            let messages = self.to_messages(replies, now_ns);
            server.send_to(id, &messages);
        }
    }

    /// The run ended: the session in hand goes into the report.
    pub fn finish(&mut self) {
        if let Some((_, peer)) = self.controlling.take() {
            let report = self.workflow.begin_session();
            self.keep(report, peer);
        }
    }

    /// The command → ACK hop.
    pub fn command_to_ack(&self) -> &Latency {
        &self.command_to_ack
    }

    /// What the navigation side did.
    pub fn report(&self) -> NavigationFigures {
        NavigationFigures {
            control: self.control,
            sessions: self.sessions.clone(),
            sessions_dropped: self.sessions_dropped,
            commands_refused: self.refused,
            commands_refused_viewer: self.refused_viewer,
            commands_to_controller: self
                .commands_sent
                .iter()
                .map(|(kind, n)| (kind.to_string(), *n))
                .collect(),
            drives_off_at_exit: self.workflow.drives_off(),
            hop: hop::COMMAND_TO_ACK.to_string(),
        }
    }
}
