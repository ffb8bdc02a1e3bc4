//! The robot driven from the ROS graph (`--ros2-control`), decided without
//! I/O: `/desired_position` and `/desired_command` (SmartTemplate's names
//! and meanings) in, navigation commands to the controller out.
//!
//! - `/desired_position` (geometry_msgs/PoseStamped, m, frame `scanner` or
//!   `robot_base`): the needle into that point. With a needle model
//!   (`[needle]`) the controller's strategy aligns out of tissue and
//!   inserts; without one the robot aligns and inserts in one motion, after
//!   first drawing the needle back where it is if the motion would move it
//!   sideways in tissue (the workflow's rule: [`RetractRule`]).
//! - `/desired_command` (std_msgs/String): `HOME` (the home joints, needle
//!   drawn back), `RETRACT` (the insertion alone back to its least, where
//!   the robot is), `ABORT` and `STOP` (hold where the robot is, every
//!   target dropped).
//!
//! A message the robot must not act on is refused with its reason and
//! counted ([`Refusal::key`]); none stops the bridge.

use std::collections::BTreeMap;

use nalgebra::{Isometry3, Point3};
use robot_model::{Joints, NavigationConfig, Robot};
use shared_types::wire::{NavigationCommand, NavigationKind, TargetFrameCode};

use crate::frames::{name, point_mm};
use crate::msg::{PoseStamped, StringMsg};

/// Why a ROS message was not acted on.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Refusal {
    /// A frame that is neither `scanner` nor `robot_base`.
    #[error("frame `{0}`: a target is given in `scanner` or `robot_base`")]
    UnknownFrame(String),
    /// A coordinate that is NaN or infinite.
    #[error("position {axis} = {value}: not a finite number")]
    NotFinite {
        /// `x`, `y` or `z`.
        axis: &'static str,
        /// The value.
        value: f64,
    },
    /// Outside the workspace.
    #[error("target ({x:.4}, {y:.4}, {z:.4}) m in `{frame}` is out of reach: {why}")]
    OutOfReach {
        /// The frame it was given in.
        frame: String,
        /// x (m).
        x: f64,
        /// y (m).
        y: f64,
        /// z (m).
        z: f64,
        /// The workspace's reason.
        why: String,
    },
    /// A command the robot does not know.
    #[error("command `{0}`: the commands are HOME, RETRACT, ABORT and STOP")]
    UnknownCommand(String),
    /// A command that needs the robot's joints before they were read.
    #[error("{0}: the robot's joints have not been read yet")]
    NoJointsYet(&'static str),
    /// HOME with the needle in: the way home moves it sideways.
    #[error("HOME with the needle inserted {0:.1} mm: send RETRACT first")]
    NeedleIn(f64),
}

impl Refusal {
    /// The counter a refusal is counted under.
    pub fn key(&self) -> &'static str {
        match self {
            Refusal::UnknownFrame(_) => "unknown_frame",
            Refusal::NotFinite { .. } => "not_finite",
            Refusal::OutOfReach { .. } => "out_of_reach",
            Refusal::UnknownCommand(_) => "unknown_command",
            Refusal::NoJointsYet(_) => "no_joints_yet",
            Refusal::NeedleIn(_) => "needle_in",
        }
    }
}

/// Why a subscribed message's bytes are not a message.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DecodeError {
    /// Too short for the encapsulation header.
    #[error("{0} bytes: shorter than the 4-byte encapsulation header")]
    Short(usize),
    /// An encapsulation other than plain CDR (XCDR2, parameter lists).
    #[error("encapsulation {0:#06x}: not plain CDR (0x0000 or 0x0001)")]
    Encapsulation(u16),
    /// CDR that is not the type.
    #[error("CDR: {0}")]
    Cdr(String),
}

/// A subscribed message from its bytes on the wire: the encapsulation
/// header (CDR big- or little-endian), then the CDR body, decoded by
/// `cdr-encoding`, the decoder RustDDS itself uses.
pub fn decode_cdr<M: serde::de::DeserializeOwned>(bytes: &[u8]) -> Result<M, DecodeError> {
    let (header, body) = bytes
        .split_first_chunk::<4>()
        .ok_or(DecodeError::Short(bytes.len()))?;
    let cdr = |e: cdr_encoding::Error| DecodeError::Cdr(e.to_string());
    let (message, _) = match u16::from_be_bytes([header[0], header[1]]) {
        0x0000 => cdr_encoding::from_bytes::<M, byteorder::BigEndian>(body).map_err(cdr)?,
        0x0001 => cdr_encoding::from_bytes::<M, byteorder::LittleEndian>(body).map_err(cdr)?,
        other => return Err(DecodeError::Encapsulation(other)),
    };
    Ok(message)
}

/// When a motion would move the needle sideways in tissue, and so first
/// draws it back: the navigation's own rule.
pub type RetractRule = NavigationConfig;

/// The ROS control's state.
#[derive(Debug)]
pub struct RosControl {
    robot: Robot,
    scanner_from_robot: Isometry3<f64>,
    /// Whether the controller runs a needle strategy (`[needle]`).
    needle_strategy: bool,
    /// The insertion the needle is drawn back to (mm).
    least_insertion_mm: f64,
    retract: RetractRule,
    tracked: Option<Joints>,
    /// A target waiting for the retract (by its id) before it to converge.
    after_retract: Option<(u32, NavigationCommand)>,
    next_id: u32,
    next_seq: u64,
    /// Messages acted on.
    pub accepted: u64,
    /// Messages refused, by [`Refusal::key`] (and `undecodable` for what
    /// the shell could not decode).
    pub refused: BTreeMap<String, u64>,
}

impl RosControl {
    /// Control of `robot`; `least_insertion_mm` is where a retract draws
    /// the needle back to (the standoff with `[needle]`).
    pub fn new(
        robot: Robot,
        scanner_from_robot: Isometry3<f64>,
        needle_strategy: bool,
        least_insertion_mm: f64,
        retract: RetractRule,
    ) -> Self {
        Self {
            robot,
            scanner_from_robot,
            needle_strategy,
            least_insertion_mm,
            retract,
            tracked: None,
            after_retract: None,
            next_id: 1,
            next_seq: 0,
            accepted: 0,
            refused: BTreeMap::new(),
        }
    }

    /// Where the robot is (the controller's belief, or the encoders).
    pub fn on_tracked(&mut self, joints: Joints) {
        self.tracked = Some(joints);
    }

    /// Counts a message the shell could not decode.
    pub fn undecodable(&mut self) {
        *self.refused.entry("undecodable".into()).or_default() += 1;
    }

    fn counted<T>(&mut self, result: Result<T, Refusal>) -> Result<T, Refusal> {
        match &result {
            Ok(_) => self.accepted += 1,
            Err(r) => *self.refused.entry(r.key().into()).or_default() += 1,
        }
        result
    }

    fn command(&mut self, now_ns: u64, kind: NavigationKind) -> NavigationCommand {
        self.next_seq += 1;
        NavigationCommand::new(self.next_seq, now_ns, kind)
    }

    fn target_command(
        &mut self,
        now_ns: u64,
        kind: NavigationKind,
        label: &str,
        robot_mm: Point3<f64>,
    ) -> NavigationCommand {
        self.next_seq += 1;
        let id = self.next_id;
        self.next_id = self.next_id.wrapping_add(1).max(1);
        NavigationCommand::target(
            self.next_seq,
            now_ns,
            kind,
            id,
            label,
            robot_mm.coords.into(),
            TargetFrameCode::Robot,
        )
    }

    /// `/desired_position`: the commands to send, in order.
    pub fn on_desired_position(
        &mut self,
        msg: &PoseStamped,
        now_ns: u64,
    ) -> Result<Vec<NavigationCommand>, Refusal> {
        let result = self.desired_position(msg, now_ns);
        self.counted(result)
    }

    fn desired_position(
        &mut self,
        msg: &PoseStamped,
        now_ns: u64,
    ) -> Result<Vec<NavigationCommand>, Refusal> {
        let p = msg.pose.position;
        for (axis, value) in [("x", p.x), ("y", p.y), ("z", p.z)] {
            if !value.is_finite() {
                return Err(Refusal::NotFinite { axis, value });
            }
        }
        let frame = msg.header.frame_id.trim_start_matches('/');
        let robot_mm = match frame {
            name::SCANNER => self
                .scanner_from_robot
                .inverse_transform_point(&point_mm(&p)),
            name::ROBOT_BASE => point_mm(&p),
            other => return Err(Refusal::UnknownFrame(other.into())),
        };
        let joints = self
            .robot
            .reach(&robot_mm)
            .map_err(|e| Refusal::OutOfReach {
                frame: frame.into(),
                x: p.x,
                y: p.y,
                z: p.z,
                why: e.to_string(),
            })?;
        // A new target ends whatever was waiting for a retract.
        self.after_retract = None;
        let label = format!("ros target {}", self.next_id);
        if self.needle_strategy {
            return Ok(vec![self.target_command(
                now_ns,
                NavigationKind::Insert,
                &label,
                robot_mm,
            )]);
        }
        let target = self.target_command(now_ns, NavigationKind::Move, &label, robot_mm);
        match self.tracked {
            Some(now) if self.needle_in_and_moving_sideways(&now, &joints) => {
                let back = self.retract_where(now, now_ns, &format!("{label} retract"));
                self.after_retract = Some((back.target_id, target));
                Ok(vec![back])
            }
            _ => Ok(vec![target]),
        }
    }

    fn needle_in_and_moving_sideways(&self, now: &Joints, to: &Joints) -> bool {
        self.retract
            .needle_in_and_moving_sideways(now, to, self.least_insertion_mm)
    }

    /// The needle back to its least insertion where the robot is.
    fn retract_where(&mut self, now: Joints, now_ns: u64, label: &str) -> NavigationCommand {
        let back = self.robot.tip(&Joints {
            insertion_mm: self.least_insertion_mm,
            ..now
        });
        let kind = if self.needle_strategy {
            NavigationKind::Withdraw
        } else {
            NavigationKind::Move
        };
        self.target_command(now_ns, kind, label, back)
    }

    /// `/desired_command`: the commands to send, in order.
    pub fn on_desired_command(
        &mut self,
        msg: &StringMsg,
        now_ns: u64,
    ) -> Result<Vec<NavigationCommand>, Refusal> {
        let result = self.desired_command(msg, now_ns);
        self.counted(result)
    }

    fn desired_command(
        &mut self,
        msg: &StringMsg,
        now_ns: u64,
    ) -> Result<Vec<NavigationCommand>, Refusal> {
        let command = msg.data.trim().to_ascii_uppercase();
        match command.as_str() {
            "STOP" | "ABORT" => {
                self.after_retract = None;
                Ok(vec![self.command(now_ns, NavigationKind::Stop)])
            }
            "RETRACT" => {
                let now = self.tracked.ok_or(Refusal::NoJointsYet("RETRACT"))?;
                self.after_retract = None;
                Ok(vec![self.retract_where(now, now_ns, "ros retract")])
            }
            "HOME" => {
                let now = self.tracked.ok_or(Refusal::NoJointsYet("HOME"))?;
                let home = Joints {
                    translation_mm: 0.0,
                    rotation_rad: 0.0,
                    insertion_mm: self.least_insertion_mm,
                };
                if self.needle_in_and_moving_sideways(&now, &home) {
                    return Err(Refusal::NeedleIn(now.insertion_mm));
                }
                self.after_retract = None;
                let tip = self.robot.tip(&home);
                Ok(vec![self.target_command(
                    now_ns,
                    NavigationKind::Move,
                    "ros home",
                    tip,
                )])
            }
            _ => Err(Refusal::UnknownCommand(msg.data.clone())),
        }
    }

    /// A target ended (the controller's event): the target that waited for
    /// this retract, if it converged.
    pub fn on_target_ended(&mut self, id: u32, converged: bool) -> Option<NavigationCommand> {
        let (waits_for, _) = self.after_retract.as_ref()?;
        if *waits_for != id {
            return None;
        }
        let (_, target) = self.after_retract.take()?;
        converged.then_some(target)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frames::point_m;
    use crate::msg::Header;
    use approx::assert_relative_eq;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};
    use robot_model::RobotConfig;

    fn scanner_from_robot() -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(5.0, -60.0, 20.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.4),
        )
    }

    fn control(needle_strategy: bool) -> RosControl {
        let robot = RobotConfig::default().robot().expect("the default robot");
        let least = robot.workspace().insertion_mm.lo();
        RosControl::new(
            robot,
            scanner_from_robot(),
            needle_strategy,
            least,
            RetractRule::default(),
        )
    }

    fn reachable(c: &RosControl) -> (Joints, Point3<f64>) {
        let q = Joints {
            translation_mm: 10.0,
            rotation_rad: 0.1,
            insertion_mm: c.robot.workspace().insertion_mm.hi() - 5.0,
        };
        (q, c.robot.tip(&q))
    }

    fn at(frame: &str, p_mm: &Point3<f64>) -> PoseStamped {
        PoseStamped {
            header: Header {
                frame_id: frame.into(),
                ..Header::default()
            },
            pose: crate::msg::Pose {
                position: point_m(p_mm),
                ..Default::default()
            },
        }
    }

    fn word(text: &str) -> StringMsg {
        StringMsg { data: text.into() }
    }

    #[test]
    fn what_the_bag_encodes_decodes_and_bad_bytes_say_what_is_wrong() {
        let msg = at("scanner", &Point3::new(1.0, -2.0, 3.5));
        let bytes = crate::bag::cdr_bytes(&msg).expect("encodes");
        assert_eq!(decode_cdr::<PoseStamped>(&bytes), Ok(msg));
        assert_eq!(decode_cdr::<StringMsg>(&[0, 1]), Err(DecodeError::Short(2)));
        assert_eq!(
            decode_cdr::<StringMsg>(&[0, 7, 0, 0, 1, 0, 0, 0]),
            Err(DecodeError::Encapsulation(7))
        );
        assert!(matches!(
            decode_cdr::<PoseStamped>(&bytes[..12]),
            Err(DecodeError::Cdr(_))
        ));
    }

    #[test]
    fn a_target_in_either_frame_is_sent_in_the_robot_frame_in_millimetres() {
        let mut c = control(false);
        let (_, tip) = reachable(&c);
        let in_scanner = scanner_from_robot() * tip;
        for msg in [at("scanner", &in_scanner), at("/robot_base", &tip)] {
            let [sent] = c.on_desired_position(&msg, 7).expect("accepted")[..] else {
                panic!("one command");
            };
            assert_eq!(sent.kind(), Some(NavigationKind::Move));
            assert_eq!(sent.frame, TargetFrameCode::Robot as u32);
            assert_relative_eq!(Point3::from(sent.point_mm), tip, epsilon = 1e-9);
        }
        assert_eq!(c.accepted, 2);
        let mut with_model = control(true);
        let sent = with_model
            .on_desired_position(&at("robot_base", &tip), 7)
            .expect("accepted");
        assert_eq!(sent[0].kind(), Some(NavigationKind::Insert));
    }

    #[test]
    fn what_the_robot_must_not_act_on_is_refused_by_name_and_counted() {
        let mut c = control(false);
        let (_, tip) = reachable(&c);
        let refused = |c: &mut RosControl, msg: &PoseStamped| {
            c.on_desired_position(msg, 0).expect_err("refused")
        };
        assert_eq!(
            refused(&mut c, &at("map", &tip)),
            Refusal::UnknownFrame("map".into())
        );
        let nan = at("scanner", &Point3::new(f64::NAN, 0.0, 0.0));
        assert!(matches!(
            refused(&mut c, &nan),
            Refusal::NotFinite { axis: "x", .. }
        ));
        let far = refused(&mut c, &at("robot_base", &Point3::new(500.0, 0.0, 0.0)));
        assert!(far.to_string().contains("out of reach"), "{far}");
        let unknown = c
            .on_desired_command(&word("DANCE"), 0)
            .expect_err("refused");
        assert_eq!(unknown, Refusal::UnknownCommand("DANCE".into()));
        let early = c
            .on_desired_command(&word("RETRACT"), 0)
            .expect_err("refused");
        assert_eq!(early, Refusal::NoJointsYet("RETRACT"));
        c.undecodable();
        assert_eq!(c.accepted, 0);
        let keys: Vec<(&str, u64)> = c.refused.iter().map(|(k, v)| (k.as_str(), *v)).collect();
        assert_eq!(
            keys,
            [
                ("no_joints_yet", 1),
                ("not_finite", 1),
                ("out_of_reach", 1),
                ("undecodable", 1),
                ("unknown_command", 1),
                ("unknown_frame", 1)
            ]
        );
    }

    #[test]
    fn a_target_sideways_of_an_inserted_needle_waits_for_the_needle_to_come_back() {
        let mut c = control(false);
        let (inserted, _) = reachable(&c);
        c.on_tracked(inserted);
        let elsewhere = c.robot.tip(&Joints {
            translation_mm: 20.0,
            ..inserted
        });
        let [back] = c
            .on_desired_position(&at("robot_base", &elsewhere), 0)
            .expect("accepted")[..]
        else {
            panic!("a retract first");
        };
        let drawn_back = c.robot.tip(&Joints {
            insertion_mm: c.least_insertion_mm,
            ..inserted
        });
        assert_relative_eq!(Point3::from(back.point_mm), drawn_back, epsilon = 1e-9);
        assert_eq!(c.on_target_ended(back.target_id + 100, true), None);
        let then = c
            .on_target_ended(back.target_id, true)
            .expect("the target after the retract");
        assert_relative_eq!(Point3::from(then.point_mm), elsewhere, epsilon = 1e-9);
        // A retract that did not converge sends nothing after it.
        c.on_desired_position(&at("robot_base", &elsewhere), 0)
            .expect("accepted");
        let waiting = c.after_retract.as_ref().expect("waiting").0;
        assert_eq!(c.on_target_ended(waiting, false), None);
    }

    #[test]
    fn the_commands_hold_draw_back_or_go_home_and_home_waits_for_a_retract() {
        let mut c = control(false);
        let (inserted, _) = reachable(&c);
        c.on_tracked(inserted);
        for w in ["STOP", "abort "] {
            let sent = c.on_desired_command(&word(w), 0).expect("accepted");
            assert_eq!(sent[0].kind(), Some(NavigationKind::Stop), "{w}");
        }
        let home = c.on_desired_command(&word("HOME"), 0).expect_err("refused");
        assert_eq!(home, Refusal::NeedleIn(inserted.insertion_mm));
        let [back] = c.on_desired_command(&word("RETRACT"), 0).expect("accepted")[..] else {
            panic!("one command");
        };
        let q = c
            .robot
            .reach(&Point3::from(back.point_mm))
            .expect("reachable");
        assert_relative_eq!(q.translation_mm, inserted.translation_mm, epsilon = 1e-6);
        assert_relative_eq!(q.insertion_mm, c.least_insertion_mm, epsilon = 1e-6);
        c.on_tracked(q);
        let [home] = c.on_desired_command(&word("HOME"), 0).expect("accepted")[..] else {
            panic!("one command");
        };
        let q = c
            .robot
            .reach(&Point3::from(home.point_mm))
            .expect("reachable");
        assert_relative_eq!(q.translation_mm, 0.0, epsilon = 1e-6);
        assert_relative_eq!(q.rotation_rad, 0.0, epsilon = 1e-9);
    }
}
