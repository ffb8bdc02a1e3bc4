use super::*;
use approx::assert_relative_eq;
use igtl::{Message, Timestamp};
use nalgebra::{Translation3, UnitQuaternion, Vector3};
use robot_model::RobotConfig;

fn robot() -> Robot {
    RobotConfig::default().robot().unwrap()
}

/// A scanner frame turned and moved against the robot's, and the Z-frame
/// where the configuration's default puts it (on the robot's origin).
fn frames() -> Frames {
    Frames {
        scanner_from_robot: Isometry3::from_parts(
            Translation3::new(10.0, -20.0, 150.0),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 0.3),
        ),
        robot_from_zframe: Isometry3::identity(),
    }
}

fn workflow(dialect: Dialect) -> Workflow {
    workflow_retracting(dialect, NavigationConfig::default())
}

fn workflow_retracting(dialect: Dialect, retract: NavigationConfig) -> Workflow {
    let mut w = Workflow::new(dialect, robot(), frames(), 100_000_000, retract);
    w.begin_session();
    w
}

fn msg(name: &str, content: Content) -> Message {
    Message::new(name, Timestamp::from_ns(0), content)
}

/// `CMD_<id>` `phase`; a START_UP's drives answer at once, ready (the
/// tests of drives that do not are below).
fn cmd(w: &mut Workflow, id: &str, phase: &str) -> Output {
    let mut out = cmd_unanswered(w, id, phase);
    if out.actions.contains(&Action::Enable) {
        out.replies.extend(w.on_drives_answer(true, "").replies);
    }
    out
}

fn cmd_unanswered(w: &mut Workflow, id: &str, phase: &str) -> Output {
    w.on_message(&msg(
        &format!("CMD_{id}"),
        Content::String {
            encoding: 3,
            text: phase.into(),
        },
    ))
}

fn matrix_of(t: &Isometry3<f64>) -> [[f32; 4]; 3] {
    match transform_content(t) {
        Content::Transform { matrix } => matrix,
        _ => unreachable!(),
    }
}

fn translation(p: Point3<f64>) -> [[f32; 4]; 3] {
    matrix_of(&Isometry3::from_parts(
        Translation3::from(p.coords),
        UnitQuaternion::identity(),
    ))
}

/// The Z-frame registration that makes the image frame the scanner's.
fn clb(w: &mut Workflow, id: &str) -> Output {
    let m = matrix_of(&frames().scanner_from_robot);
    w.on_message(&msg(&format!("CLB_{id}"), Content::Transform { matrix: m }))
}

fn tgt(w: &mut Workflow, id: &str, image_mm: Point3<f64>) -> Output {
    w.on_message(&msg(
        &format!("TGT_{id}"),
        Content::Transform {
            matrix: translation(image_mm),
        },
    ))
}

/// A target inside the workspace, in scanner (= image) coordinates.
fn reachable() -> (Point3<f64>, Joints) {
    let q = Joints {
        translation_mm: 20.0,
        rotation_rad: 0.1,
        insertion_mm: 50.0,
    };
    (frames().scanner_from_robot * robot().tip(&q), q)
}

/// (type, device, code) of each reply, for comparing sequences.
fn shape(out: &Output) -> Vec<(String, String, Option<u16>)> {
    out.replies
        .iter()
        .map(|r| {
            let code = match &r.content {
                Content::Status { code, .. } => Some(*code),
                _ => None,
            };
            (r.content.type_name().to_string(), r.device.clone(), code)
        })
        .collect()
}

fn s(t: &str, d: &str, c: Option<u16>) -> (String, String, Option<u16>) {
    (t.into(), d.into(), c)
}

fn status_of(r: &Reply) -> (u16, i64, &str, &str) {
    match &r.content {
        Content::Status {
            code,
            subcode,
            error_name,
            message,
        } => (*code, *subcode, error_name, message),
        other => panic!("not a STATUS: {other:?}"),
    }
}

/// The target a motion goes to: a move, or an insert (which the
/// controller's needle strategy may take).
fn moved(out: &Output) -> Option<&RobotTarget> {
    out.actions.iter().find_map(|a| match a {
        Action::Move(t) | Action::Insert(t) | Action::Withdraw(t) => Some(t),
        _ => None,
    })
}

/// The phase command's three replies, in order.
fn phase_replies(id: &str, phase: &str, code: Option<u16>) -> Vec<(String, String, Option<u16>)> {
    let mut v = vec![
        s("STRING", &format!("ACK_{id}"), None),
        s("STATUS", "CURRENT_STATUS", Some(1)),
    ];
    if let Some(c) = code {
        v.push(s("STATUS", phase, Some(c)));
    }
    v
}

#[test]
#[allow(
    clippy::too_many_lines,
    reason = "the whole 2021 session as the navigation sends it, reply after reply: split, it would no longer read as the transcript it checks"
)]
fn normal_workflow_2021_aligns_then_inserts() {
    let mut w = workflow(Dialect::Brp2021);
    let out = cmd(&mut w, "1", "START_UP");
    assert_eq!(shape(&out), phase_replies("1", "START_UP", Some(1)));
    match &out.replies[0].content {
        Content::String { text, .. } => assert_eq!(text, "START_UP"),
        other => panic!("{other:?}"),
    }
    assert_eq!(status_of(&out.replies[1]).2, "START_UP");
    assert_eq!(
        shape(&cmd(&mut w, "2", "PLANNING")),
        phase_replies("2", "PLANNING", Some(1))
    );
    assert_eq!(
        shape(&cmd(&mut w, "3", "CALIBRATION")),
        phase_replies("3", "CALIBRATION", Some(1))
    );
    let out = clb(&mut w, "4");
    assert_eq!(
        shape(&out),
        vec![
            s("TRANSFORM", "ACK_4", None),
            s("STATUS", "CALIBRATION", Some(1))
        ]
    );
    assert_eq!(
        out.replies[0].content,
        Content::Transform {
            matrix: matrix_of(&frames().scanner_from_robot)
        }
    );
    assert!(
        status_of(&out.replies[1]).3.contains("0.000 mm and 0.000°"),
        "{out:?}"
    );
    let out = cmd(&mut w, "5", "TARGETING");
    assert_eq!(shape(&out), phase_replies("5", "TARGETING", Some(1)));
    assert!(
        out.actions.is_empty(),
        "TARGETING without a target does not move"
    );

    let (target, q) = reachable();
    let out = tgt(&mut w, "6", target);
    assert_eq!(
        shape(&out),
        vec![
            s("TRANSFORM", "ACK_6", None),
            s("STATUS", "TARGET", Some(1)),
            s("TRANSFORM", "TARGET", None),
        ]
    );
    // The reachable pose: tip at the target, z along the needle.
    let Content::Transform { matrix } = &out.replies[2].content else {
        unreachable!()
    };
    let pose = rigid(matrix).unwrap();
    let expected = frames().scanner_from_robot * needle_frame(&q, robot().exit_angle());
    assert_relative_eq!(pose.translation.vector, target.coords, epsilon = 1e-3);
    assert_relative_eq!(
        pose.rotation * Vector3::z(),
        expected.rotation * Vector3::z(),
        epsilon = 1e-5
    );
    // Aligning: translation and rotation of the target, needle retracted.
    let align = moved(&out).expect("TARGETING aligns").clone();
    let lo = robot().workspace().insertion_mm.lo();
    let aligned_q = robot().reach(&align.robot_mm).unwrap();
    assert_relative_eq!(aligned_q.translation_mm, q.translation_mm, epsilon = 1e-4);
    assert_relative_eq!(aligned_q.rotation_rad, q.rotation_rad, epsilon = 1e-6);
    assert_relative_eq!(aligned_q.insertion_mm, lo, epsilon = 1e-6);
    assert_eq!(align.label, "6 align");
    assert!(
        w.on_tick(1).is_empty(),
        "no position is sent unasked while aligning"
    );

    let poll = |w: &mut Workflow| {
        w.on_message(&msg(
            "CURRENT_POSITION",
            Content::String {
                encoding: 3,
                text: String::new(),
            },
        ))
    };
    w.on_tracked(aligned_q);
    let out = poll(&mut w);
    assert_eq!(
        shape(&out),
        vec![
            s("TRANSFORM", "CURRENT_POSITION", None),
            s("STRING", "IS_IN_TARGETING_POS", None),
            s("STRING", "HAS_REACHED_TARGET", None),
        ]
    );
    assert_eq!(
        out.replies[1].content,
        Content::String {
            encoding: 3,
            text: "0".into()
        }
    );
    // MOVE_TO_TARGET before the alignment converged: not ready.
    let out = cmd(&mut w, "7", "MOVE_TO_TARGET");
    assert_eq!(shape(&out), phase_replies("7", "MOVE_TO_TARGET", Some(13)));
    assert!(out.actions.is_empty());
    // The alignment, ended by the phase change, is asked for again.
    let out = cmd(&mut w, "8", "TARGETING");
    let align = moved(&out)
        .expect("re-entering TARGETING aligns again")
        .clone();
    assert!(w.on_motion_ended(align.id, true).replies.is_empty());
    assert!(w.aligned());
    let out = poll(&mut w);
    assert_eq!(
        out.replies[1].content,
        Content::String {
            encoding: 3,
            text: "1".into()
        }
    );

    let out = cmd(&mut w, "9", "MOVE_TO_TARGET");
    assert_eq!(shape(&out), phase_replies("9", "MOVE_TO_TARGET", Some(1)));
    let insert = moved(&out).expect("MOVE_TO_TARGET inserts").clone();
    assert!(
        matches!(out.actions.as_slice(), [Action::Insert(_)]),
        "an insert, for a needle strategy to take: {:?}",
        out.actions
    );
    assert_relative_eq!(
        insert.robot_mm,
        frames().scanner_from_robot.inverse() * target,
        epsilon = 1e-4
    );
    // Positions while moving, one a period.
    assert_eq!(w.on_tick(1_000).len(), 1);
    assert!(w.on_tick(50_000_000).is_empty());
    assert_eq!(w.on_tick(101_000_000).len(), 1);
    w.on_tracked(q);
    let out = w.on_motion_ended(insert.id, true);
    assert_eq!(shape(&out), vec![s("TRANSFORM", "CURRENT_POSITION", None)]);
    let Content::Transform { matrix } = &out.replies[0].content else {
        unreachable!()
    };
    assert_relative_eq!(
        rigid(matrix).unwrap().translation.vector,
        target.coords,
        epsilon = 1e-3
    );
    assert!(w.reached());
    assert!(w.on_tick(300_000_000).is_empty(), "nothing more unasked");

    let out = cmd(&mut w, "10", "MANUAL");
    assert_eq!(shape(&out), phase_replies("10", "MANUAL", Some(1)));
    let out = cmd(&mut w, "11", "STOP");
    assert_eq!(shape(&out), phase_replies("11", "STOP", Some(1)));
    assert_eq!(out.actions, vec![Action::Stop]);
    let out = cmd(&mut w, "12", "EMERGENCY");
    assert_eq!(shape(&out), phase_replies("12", "EMERGENCY", Some(1)));
    assert_eq!(out.actions, vec![Action::Emergency]);
    assert!(w.drives_off());
    assert_eq!(
        w.report().phases,
        vec![
            Phase::StartUp,
            Phase::Planning,
            Phase::Calibration,
            Phase::Targeting,
            Phase::MoveToTarget,
            Phase::Targeting,
            Phase::MoveToTarget,
            Phase::Manual,
            Phase::Stop,
            Phase::Emergency
        ]
    );
}

#[test]
fn normal_workflow_2013_moves_once_and_reports_on_target() {
    let mut w = workflow(Dialect::Brp2013);
    assert_eq!(
        shape(&cmd(&mut w, "1", "START_UP")),
        phase_replies("1", "START_UP", Some(1))
    );
    // PLANNING and CALIBRATION send no phase STATUS on entry.
    assert_eq!(
        shape(&cmd(&mut w, "2", "PLANNING")),
        phase_replies("2", "", None)
    );
    assert_eq!(
        shape(&cmd(&mut w, "3", "CALIBRATION")),
        phase_replies("3", "", None)
    );
    let out = clb(&mut w, "4");
    assert_eq!(
        shape(&out),
        vec![
            s("TRANSFORM", "ACK_4", None),
            s("STATUS", "CALIBRATION", Some(1))
        ]
    );
    assert_eq!(
        shape(&cmd(&mut w, "5", "TARGETING")),
        phase_replies("5", "TARGETING", Some(1))
    );
    let (target, q) = reachable();
    let out = tgt(&mut w, "6", target);
    assert_eq!(shape(&out).len(), 3);
    assert!(out.actions.is_empty(), "TARGETING does not move in 2013");
    let out = cmd(&mut w, "7", "MOVE_TO_TARGET");
    // The phase STATUS comes once the target is reached.
    assert_eq!(shape(&out), phase_replies("7", "", None));
    let go = moved(&out)
        .expect("MOVE_TO_TARGET aligns and inserts")
        .clone();
    assert_relative_eq!(
        go.robot_mm,
        frames().scanner_from_robot.inverse() * target,
        epsilon = 1e-4
    );
    assert_eq!(w.on_tick(5).len(), 1);
    w.on_tracked(q);
    let out = w.on_motion_ended(go.id, true);
    assert_eq!(
        shape(&out),
        vec![
            s("STATUS", "MOVE_TO_TARGET", Some(1)),
            s("TRANSFORM", "CURRENT_POSITION", None)
        ]
    );
    assert!(w.aligned() && w.reached());
}

#[test]
fn targeting_before_calibration_is_not_ready_in_each_dialect() {
    for (dialect, code) in [(Dialect::Brp2021, 5), (Dialect::Brp2013, 13)] {
        let mut w = workflow(dialect);
        cmd(&mut w, "1", "START_UP");
        let out = cmd(&mut w, "2", "TARGETING");
        assert_eq!(
            shape(&out),
            phase_replies("2", "TARGETING", Some(code)),
            "{dialect:?}"
        );
        assert_eq!(w.phase(), Phase::Targeting);
        let out = tgt(&mut w, "3", reachable().0);
        assert_eq!(
            shape(&out),
            vec![
                s("TRANSFORM", "ACK_3", None),
                s("STATUS", "TARGET", Some(13))
            ]
        );
        assert!(out.actions.is_empty(), "{dialect:?}: nothing moves");
    }
}

fn calibrated(dialect: Dialect) -> Workflow {
    calibrated_retracting(dialect, NavigationConfig::default())
}

fn calibrated_retracting(dialect: Dialect, retract: NavigationConfig) -> Workflow {
    let mut w = workflow_retracting(dialect, retract);
    cmd(&mut w, "1", "START_UP");
    cmd(&mut w, "2", "CALIBRATION");
    clb(&mut w, "3");
    cmd(&mut w, "4", "TARGETING");
    w
}

#[test]
fn a_calibration_that_is_not_rigid_is_refused_and_not_used() {
    let mut w = workflow(Dialect::Brp2021);
    cmd(&mut w, "1", "START_UP");
    cmd(&mut w, "2", "CALIBRATION");
    let mut m = matrix_of(&frames().scanner_from_robot);
    m[0][0] *= 2.0;
    let out = w.on_message(&msg("CLB_3", Content::Transform { matrix: m }));
    assert_eq!(out.replies[0].content, Content::Transform { matrix: m });
    let (code, _, name, text) = status_of(&out.replies[1]);
    assert_eq!((code, name), (10, "CONFIG_ERROR"));
    assert!(text.contains("not orthonormal"), "{text}");
    // A reflection and a NaN, each named.
    let mut reflect = [
        [1.0, 0.0, 0.0, 0.0],
        [0.0, 1.0, 0.0, 0.0],
        [0.0, 0.0, -1.0, 0.0],
    ];
    let out = w.on_message(&msg("CLB_4", Content::Transform { matrix: reflect }));
    assert!(status_of(&out.replies[1]).3.contains("reflection"));
    reflect[1][3] = f32::NAN;
    let out = w.on_message(&msg("CLB_5", Content::Transform { matrix: reflect }));
    assert!(status_of(&out.replies[1]).3.contains("not finite"));
    // Not used: TARGETING is still not ready.
    let out = cmd(&mut w, "6", "TARGETING");
    assert_eq!(status_of(&out.replies[2]).0, 5);
}

#[test]
fn an_out_of_range_target_names_the_joint_and_amount() {
    let mut w = calibrated(Dialect::Brp2021);
    let q = Joints {
        translation_mm: 20.0,
        rotation_rad: 0.1,
        insertion_mm: 120.0,
    };
    let far = frames().scanner_from_robot * robot().tip(&q);
    let out = tgt(&mut w, "5", far);
    assert_eq!(
        shape(&out),
        vec![
            s("TRANSFORM", "ACK_5", None),
            s("STATUS", "TARGET", Some(10))
        ]
    );
    let (_, subcode, _, text) = status_of(&out.replies[1]);
    assert_eq!(subcode, SUBCODE_OUT_OF_REACH);
    assert!(
        text.contains("insertion") && text.contains("above its limit"),
        "{text}"
    );
    assert!(out.actions.is_empty());
    // And no target is accepted: MOVE_TO_TARGET is not ready.
    let out = cmd(&mut w, "6", "MOVE_TO_TARGET");
    assert_eq!(status_of(&out.replies[2]).0, 13);
    assert!(status_of(&out.replies[2]).3.contains("no target"));
}

#[test]
fn move_to_target_without_a_target_or_from_manual_moves_nothing() {
    for dialect in [Dialect::Brp2021, Dialect::Brp2013] {
        let mut w = calibrated(dialect);
        let out = cmd(&mut w, "5", "MOVE_TO_TARGET");
        assert_eq!(status_of(&out.replies[2]).0, 13, "{dialect:?}");
        assert!(out.actions.is_empty());
        cmd(&mut w, "6", "TARGETING");
        let out = tgt(&mut w, "7", reachable().0);
        if let Some(a) = moved(&out) {
            let id = a.id;
            w.on_motion_ended(id, true);
        }
        cmd(&mut w, "8", "MANUAL");
        let out = cmd(&mut w, "9", "MOVE_TO_TARGET");
        assert_eq!(shape(&out), phase_replies("9", "MOVE_TO_TARGET", Some(13)));
        assert!(status_of(&out.replies[2]).3.contains("MANUAL"));
        assert!(
            out.actions.is_empty(),
            "{dialect:?}: nothing moves from MANUAL"
        );
    }
}

#[test]
fn stop_and_emergency_mid_motion_hold_and_stop_goes_back_only_where_it_was() {
    let mut w = calibrated(Dialect::Brp2021);
    let out = tgt(&mut w, "5", reachable().0);
    let align = moved(&out).unwrap().clone();
    w.on_motion_ended(align.id, true);
    let out = cmd(&mut w, "6", "MOVE_TO_TARGET");
    let insert = moved(&out).unwrap().clone();
    let out = cmd(&mut w, "7", "STOP");
    assert_eq!(out.actions, vec![Action::Stop]);
    // After the phase replies, the motion's last position (the loop has
    // not said where the needle is, so it is not ready).
    assert_eq!(
        shape(&out),
        vec![
            s("STRING", "ACK_7", None),
            s("STATUS", "CURRENT_STATUS", Some(1)),
            s("STATUS", "STOP", Some(1)),
            s("STATUS", "CURRENT_POSITION", Some(13)),
        ]
    );
    // The motion ended: its late result changes nothing.
    assert!(w.on_motion_ended(insert.id, true).replies.is_empty());
    assert!(!w.reached());
    let out = cmd(&mut w, "8", "PLANNING");
    assert_eq!(shape(&out), phase_replies("8", "PLANNING", Some(5)));
    assert_eq!(status_of(&out.replies[1]).2, "STOP");
    assert!(
        status_of(&out.replies[2])
            .3
            .contains("stopped in MOVE_TO_TARGET")
    );
    // Back where it was stopped: the insertion resumes.
    let out = cmd(&mut w, "9", "MOVE_TO_TARGET");
    assert_eq!(status_of(&out.replies[2]).0, 1);
    assert!(moved(&out).is_some());
    let out = cmd(&mut w, "10", "EMERGENCY");
    assert_eq!(out.actions, vec![Action::Emergency]);
    for phase in ["PLANNING", "TARGETING", "MOVE_TO_TARGET", "MANUAL"] {
        let out = cmd(&mut w, "11", phase);
        assert_eq!(status_of(&out.replies[2]).0, 5, "{phase} after EMERGENCY");
        assert!(out.actions.is_empty());
    }
    let out = cmd(&mut w, "12", "START_UP");
    assert_eq!(out.actions, vec![Action::Enable]);
    assert!(!w.drives_off());
}

#[test]
fn a_disconnect_mid_motion_is_a_stop_and_a_new_session_starts_undefined() {
    let mut w = calibrated(Dialect::Brp2021);
    tgt(&mut w, "5", reachable().0);
    assert_eq!(w.end_session().actions, vec![Action::Stop]);
    let report = w.begin_session();
    assert!(
        report
            .log
            .iter()
            .any(|l| l.contains("went away mid-motion")),
        "{report:?}"
    );
    assert_eq!(w.phase(), Phase::Undefined);
    let out = cmd(&mut w, "1", "TARGETING");
    assert_eq!(status_of(&out.replies[2]).0, 5);
    assert!(
        w.end_session().actions.is_empty(),
        "not moving: nothing to stop"
    );
}

#[test]
fn unknown_phases_and_strings_are_answered() {
    let mut w = workflow(Dialect::Brp2021);
    let out = cmd(&mut w, "1", "DANCE");
    assert_eq!(shape(&out), phase_replies("1", "DANCE", Some(5)));
    assert_eq!(status_of(&out.replies[1]).2, "UNDEFINED");
    let out = cmd(&mut w, "2", "UNDEFINED");
    assert_eq!(status_of(&out.replies[2]).0, 5);
    let out = w.on_message(&msg(
        "WHATEVER",
        Content::String {
            encoding: 3,
            text: "x".into(),
        },
    ));
    assert_eq!(shape(&out), vec![s("STATUS", "ACK_WHATEVER", Some(0))]);
    let out = w.on_message(&msg(
        "CURRENT_STATUS",
        Content::String {
            encoding: 3,
            text: String::new(),
        },
    ));
    assert_eq!(status_of(&out.replies[0]).2, "UNDEFINED");
    // Before the loop has said where the needle is, the position is not ready.
    let out = w.on_message(&msg(
        "CURRENT_POSITION",
        Content::String {
            encoding: 3,
            text: String::new(),
        },
    ));
    assert_eq!(status_of(&out.replies[0]).0, 13);
    // A long query id is cut to the 20 bytes a device name has.
    let out = cmd(&mut w, "0123456789012345678", "START_UP");
    assert_eq!(out.replies[0].device, "ACK_0123456789012345");
}

#[test]
fn a_point_list_outside_a_session_is_the_target_queue() {
    let mut w = workflow(Dialect::Brp2021);
    let (a, _) = reachable();
    let b = a + Vector3::new(1.0, 0.0, 0.0);
    let point = |name: &str, p: Point3<f64>| igtl::PointElement {
        name: name.into(),
        group: "GROUP_0".into(),
        rgba: [255; 4],
        position: [p.x as f32, p.y as f32, p.z as f32],
        diameter: 1.0,
        owner: String::new(),
    };
    let out = w.on_message(&msg(
        "F",
        Content::Point {
            points: vec![point("apex-left", a), point("", b)],
        },
    ));
    assert_eq!(shape(&out), vec![s("STATUS", "ACK_F", Some(1))]);
    let [Action::Queue(targets)] = out.actions.as_slice() else {
        panic!("{out:?}")
    };
    assert_eq!(targets.len(), 2);
    assert_eq!(targets[0].label, "apex-left");
    assert_eq!(targets[1].label, "F-1");
    assert_ne!(targets[0].id, targets[1].id);
    assert_relative_eq!(
        targets[0].robot_mm,
        frames().scanner_from_robot.inverse() * a,
        epsilon = 1e-3
    );
    // Inside a BRP session it is refused.
    cmd(&mut w, "1", "START_UP");
    let out = w.on_message(&msg(
        "F",
        Content::Point {
            points: vec![point("x", a)],
        },
    ));
    assert_eq!(status_of(&out.replies[0]).0, 5);
    assert!(out.actions.is_empty());
}

#[test]
fn a_client_without_control_gets_polls_but_not_commands() {
    let mut w = workflow(Dialect::Brp2021);
    let replies = w.refuse(
        &msg(
            "CMD_1",
            Content::String {
                encoding: 3,
                text: "START_UP".into(),
            },
        ),
        "another client controls the robot",
    );
    assert_eq!(replies.len(), 1);
    assert_eq!(replies[0].device, "CMD_1");
    assert_eq!(status_of(&replies[0]).0, 5);
    assert_eq!(w.phase(), Phase::Undefined);
    let replies = w.refuse(
        &msg(
            "CURRENT_STATUS",
            Content::String {
                encoding: 3,
                text: String::new(),
            },
        ),
        "x",
    );
    assert_eq!(status_of(&replies[0]).2, "UNDEFINED");
}

#[test]
fn the_discrepancy_between_registrations_is_reported() {
    let mut w = workflow(Dialect::Brp2021);
    cmd(&mut w, "1", "START_UP");
    cmd(&mut w, "2", "CALIBRATION");
    let off = Isometry3::from_parts(
        Translation3::new(0.6, 0.8, 0.0),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 1f64.to_radians()),
    );
    let m = matrix_of(&(off * frames().scanner_from_robot));
    let out = w.on_message(&msg("CLB_3", Content::Transform { matrix: m }));
    let text = status_of(&out.replies[1]).3.to_string();
    assert!(text.contains("1.000 mm and 1.000°"), "{text}");
}

/// Another reachable target, sideways of [`reachable`]'s (scanner frame).
fn reachable_elsewhere() -> (Point3<f64>, Joints) {
    let q = Joints {
        translation_mm: 12.0,
        rotation_rad: -0.2,
        insertion_mm: 60.0,
    };
    (frames().scanner_from_robot * robot().tip(&q), q)
}

#[test]
fn an_alignment_with_the_needle_in_retracts_it_where_it_is_first() {
    let lo = robot().workspace().insertion_mm.lo();
    let mut w = calibrated(Dialect::Brp2021);
    // The needle is in at the first target (the loop says so).
    let (_, first) = reachable();
    w.on_tracked(first);
    let (target, q) = reachable_elsewhere();
    let out = tgt(&mut w, "5", target);
    let retract = moved(&out).expect("the retract").clone();
    assert!(retract.label.ends_with(" retract"), "{retract:?}");
    // Where the needle is, at its least insertion: no sideways motion.
    let back = robot().reach(&retract.robot_mm).unwrap();
    assert_relative_eq!(back.translation_mm, first.translation_mm, epsilon = 1e-4);
    assert_relative_eq!(back.rotation_rad, first.rotation_rad, epsilon = 1e-6);
    assert_relative_eq!(back.insertion_mm, lo, epsilon = 1e-4);
    assert!(w.on_tick(1).is_empty(), "no position while aligning");
    assert!(!w.aligned());
    // Retracted: now the alignment, to the new target's joints.
    w.on_tracked(back);
    let out = w.on_motion_ended(retract.id, true);
    assert!(out.replies.is_empty(), "{out:?}");
    let align = moved(&out).expect("the alignment").clone();
    assert!(align.label.ends_with(" align"), "{align:?}");
    let aligned_q = robot().reach(&align.robot_mm).unwrap();
    assert_relative_eq!(aligned_q.translation_mm, q.translation_mm, epsilon = 1e-4);
    assert_relative_eq!(aligned_q.insertion_mm, lo, epsilon = 1e-4);
    w.on_tracked(aligned_q);
    w.on_motion_ended(align.id, true);
    assert!(w.aligned());
    assert_eq!(w.report().motions_converged, 2);
}

#[test]
fn a_needle_in_its_guide_or_going_straight_in_needs_no_retract() {
    let lo = robot().workspace().insertion_mm.lo();
    let (target, q) = reachable();
    // In its guide (within `retract_past_mm` of the least insertion), sideways.
    let mut w = calibrated(Dialect::Brp2021);
    let (_, other) = reachable_elsewhere();
    w.on_tracked(Joints {
        insertion_mm: lo + NavigationConfig::default().retract_past_mm / 2.0,
        ..other
    });
    let out = tgt(&mut w, "5", target);
    assert!(moved(&out).unwrap().label.ends_with(" align"));
    // In, but already at the target's translation and rotation (2013: the
    // one motion only changes the insertion).
    let mut w = calibrated(Dialect::Brp2013);
    w.on_tracked(Joints {
        insertion_mm: q.insertion_mm - 10.0,
        ..q
    });
    tgt(&mut w, "5", target);
    let out = cmd(&mut w, "6", "MOVE_TO_TARGET");
    assert_eq!(moved(&out).unwrap().label, "5");
}

#[test]
fn a_retract_that_does_not_converge_is_a_time_out_and_moves_no_further() {
    // 2013: MOVE_TO_TARGET from a needle in elsewhere retracts first, and
    // the position streams throughout, since the motion is toward the target.
    let mut w = calibrated(Dialect::Brp2013);
    let (_, first) = reachable();
    w.on_tracked(first);
    let (target, _) = reachable_elsewhere();
    tgt(&mut w, "5", target);
    let out = cmd(&mut w, "6", "MOVE_TO_TARGET");
    let retract = moved(&out).expect("the retract").clone();
    assert_eq!(retract.label, "5 retract");
    assert_eq!(w.on_tick(1).len(), 1);
    let out = w.on_motion_ended(retract.id, false);
    assert_eq!(
        shape(&out),
        vec![s("STATUS", "MOVE_TO_TARGET", Some(status_code::TIME_OUT))]
    );
    assert!(status_of(&out.replies[0]).3.contains("did not retract"));
    assert!(out.actions.is_empty(), "nothing after a failed retract");
    assert!(!w.aligned() && !w.reached());
    assert!(w.on_tick(1_000_000_000).is_empty(), "no motion in hand");
}

#[test]
fn the_retract_rule_is_the_robot_configurations() {
    // A needle 1 mm past the least insertion, aligned elsewhere: in, by the
    // default rule (0.5 mm); still in its guide for a robot whose guide
    // reaches 2 mm further.
    let lo = robot().workspace().insertion_mm.lo();
    let (target, _) = reachable();
    let (_, other) = reachable_elsewhere();
    let at = Joints {
        insertion_mm: lo + 1.0,
        ..other
    };
    let label = |retract: NavigationConfig| {
        let mut w = calibrated_retracting(Dialect::Brp2021, retract);
        w.on_tracked(at);
        let out = tgt(&mut w, "5", target);
        moved(&out).expect("a motion").label.clone()
    };
    assert!(label(NavigationConfig::default()).ends_with(" retract"));
    let long_guide = NavigationConfig {
        retract_past_mm: 2.0,
        ..NavigationConfig::default()
    };
    assert!(label(long_guide).ends_with(" align"));
    // Sideways by less than the rule's thresholds is no sideways motion.
    let tolerant = NavigationConfig {
        sideways_mm: 1e3,
        sideways_deg: 1e3,
        ..NavigationConfig::default()
    };
    assert!(label(tolerant).ends_with(" align"));
}

#[test]
fn a_start_up_the_drives_do_not_answer_is_not_ready() {
    for dialect in [Dialect::Brp2021, Dialect::Brp2013] {
        let mut w = workflow(dialect);
        let out = cmd_unanswered(&mut w, "1", "START_UP");
        assert_eq!(out.actions, vec![Action::Enable]);
        // The acceptance test's test 2: ACK, CURRENT_STATUS START_UP, and
        // once the drives have answered, STATUS START_UP 13.
        assert_eq!(
            shape(&out),
            vec![
                s("STRING", "ACK_1", None),
                s("STATUS", "CURRENT_STATUS", Some(1)),
            ],
            "{dialect:?}"
        );
        let answer = w.on_drives_answer(
            false,
            "insertion: not-ready: the drive reports itself not ready",
        );
        assert_eq!(shape(&answer), vec![s("STATUS", "START_UP", Some(13))]);
        assert!(
            status_of(&answer.replies[0])
                .3
                .contains("insertion: not-ready")
        );
        // No answer twice.
        assert!(w.on_drives_answer(true, "").replies.is_empty());
    }
}

#[test]
fn a_start_up_without_an_answer_times_out_not_ready() {
    let mut w = workflow(Dialect::Brp2013).with_start_up_answer_ns(500_000_000);
    cmd_unanswered(&mut w, "1", "START_UP");
    assert!(w.on_tick(1_000_000_000).is_empty(), "the wait starts");
    assert!(w.on_tick(1_400_000_000).is_empty());
    let late = w.on_tick(1_500_000_000);
    assert_eq!(late.len(), 1);
    let Content::Status { code, message, .. } = &late[0].content else {
        panic!("{late:?}")
    };
    assert_eq!(*code, 13);
    assert!(
        message.contains("did not answer within 500 ms"),
        "{message}"
    );
}

#[test]
fn a_drive_fault_mid_motion_is_status_18_under_the_phase_and_motion_is_refused_until_start_up() {
    let mut w = calibrated(Dialect::Brp2021);
    let out = tgt(&mut w, "5", reachable().0);
    assert!(moved(&out).is_some(), "aligning");
    let out = w.on_drive_fault("rotation: stall: 2.40° from its setpoint for 100 ms");
    assert_eq!(shape(&out), vec![s("STATUS", "TARGETING", Some(18))]);
    assert_eq!(
        status_of(&out.replies[0]).3,
        "rotation: stall: 2.40° from its setpoint for 100 ms"
    );
    assert!(
        w.on_tick(10_000_000_000).is_empty(),
        "no position after the fault"
    );
    // Motion is refused while the fault is latched.
    let out = cmd(&mut w, "6", "MOVE_TO_TARGET");
    assert_eq!(status_of(&out.replies[2]).0, 18);
    assert!(out.actions.is_empty());
    let out = tgt(&mut w, "7", reachable().0);
    assert!(moved(&out).is_none());
    // START_UP the drives answer clears it.
    let out = cmd(&mut w, "8", "START_UP");
    assert_eq!(status_of(out.replies.last().unwrap()).0, 1);
    assert_eq!(w.drive_fault(), None);
}

#[test]
fn stale_drives_mid_motion_are_status_7_under_the_phase_and_the_motion_goes_on() {
    let mut w = calibrated(Dialect::Brp2021);
    assert!(
        w.on_drives_stale("drives: stale").replies.is_empty(),
        "no motion, nothing to tell"
    );
    let out = tgt(&mut w, "5", reachable().0);
    let align = moved(&out).expect("aligning").clone();
    let out = w.on_drives_stale("drives: stale: no joint state for 250 ms");
    assert_eq!(shape(&out), vec![s("STATUS", "TARGETING", Some(7))]);
    assert_eq!(status_of(&out.replies[0]).2, "DRIVES_STALE");
    assert!(out.actions.is_empty(), "the motion in hand goes on");
    assert_eq!(w.drive_fault(), None, "not a fault");
    // The motion ends as ever once the drives read again.
    w.on_motion_ended(align.id, true);
    assert!(w.aligned());
}

#[test]
fn with_the_observed_tip_current_position_is_the_tip_reading_along_the_tracked_needle() {
    let poll = |w: &mut Workflow| -> Isometry3<f64> {
        let out = w.on_message(&msg(
            "CURRENT_POSITION",
            Content::String {
                encoding: 3,
                text: String::new(),
            },
        ));
        match &out.replies[0].content {
            Content::Transform { matrix } => rigid(matrix).unwrap(),
            other => panic!("{other:?}"),
        }
    };
    let q = Joints {
        translation_mm: 10.0,
        rotation_rad: 0.1,
        insertion_mm: 50.0,
    };
    let straight = frames().scanner_from_robot * needle_frame(&q, robot().exit_angle());
    let bent_tip = robot().tip(&q) + Vector3::new(0.0, 2.5, -1.0);
    for observed in [false, true] {
        let mut w = workflow(Dialect::Brp2021).with_needle_in_tissue(observed.then_some(20.2));
        w.on_tracked(q);
        assert_relative_eq!(poll(&mut w), straight, epsilon = 1e-3);
        w.on_tip(bent_tip);
        let p = poll(&mut w);
        let expected = if observed {
            frames().scanner_from_robot * bent_tip
        } else {
            straight * Point3::origin()
        };
        assert_relative_eq!(p * Point3::origin(), expected, epsilon = 1e-3);
        assert_relative_eq!(p.rotation, straight.rotation, epsilon = 1e-5);
    }
}

#[test]
fn retract_needle_draws_the_needle_back_where_it_is_and_only_for_the_controlling_client() {
    let retract = |w: &mut Workflow| {
        w.on_message(&msg(
            RETRACT_NEEDLE,
            Content::String {
                encoding: 3,
                text: RETRACT_NEEDLE.into(),
            },
        ))
    };
    let standoff = 20.2;
    let mut w = calibrated(Dialect::Brp2021).with_needle_in_tissue(Some(standoff));
    // Nothing to retract before a target.
    let out = retract(&mut w);
    assert_eq!(shape(&out), vec![s("STATUS", RETRACT_NEEDLE, Some(13))]);
    assert!(out.actions.is_empty());
    let (target, q) = reachable();
    let out = tgt(&mut w, "5", target);
    let align = moved(&out).unwrap().clone();
    w.on_motion_ended(align.id, true);
    let out = cmd(&mut w, "6", "MOVE_TO_TARGET");
    let insert = moved(&out).unwrap().clone();
    w.on_tracked(q);
    w.on_motion_ended(insert.id, true);
    assert!(w.reached());
    // At the target: back to the least insertion, translation and rotation
    // where they are; positions stream while it goes.
    let out = retract(&mut w);
    assert_eq!(shape(&out), vec![s("STATUS", RETRACT_NEEDLE, Some(1))]);
    let [Action::Withdraw(back)] = out.actions.as_slice() else {
        panic!("{:?}", out.actions)
    };
    // To the standoff, out of tissue, not the workspace's least.
    assert_relative_eq!(
        back.robot_mm,
        robot().tip(&Joints {
            insertion_mm: standoff,
            ..q
        }),
        epsilon = 1e-9
    );
    assert!(!w.reached());
    assert_eq!(w.on_tick(1).len(), 1, "its position while it moves");
    let out = w.on_motion_ended(back.id, true);
    assert_eq!(shape(&out), vec![s("TRANSFORM", "CURRENT_POSITION", None)]);
    // From a client that does not control the robot: refused.
    let refused = w.refuse(
        &msg(
            RETRACT_NEEDLE,
            Content::String {
                encoding: 3,
                text: RETRACT_NEEDLE.into(),
            },
        ),
        "not the controlling client",
    );
    assert_eq!(status_of(&refused[0]).0, status_code::ACCESS_DENIED);
}
