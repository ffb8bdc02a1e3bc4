use super::*;

#[test]
fn recorded_joints_survive_the_wire() {
    let m = MarkerSample::new(
        9,
        12345,
        777,
        &[Some(Point3::new(1.0, 2.0, 3.0)), None],
        Some(Point3::new(7.0, 8.0, 9.0)),
        [Some(3.0), None, Some(40.0)],
    )
    .unwrap();
    assert_eq!(m.acquired_ns, 777);
    assert_eq!(m.source_t_ns, 12345);
    assert_eq!(m.recorded_joints(), [Some(3.0), None, Some(40.0)]);
    assert_eq!(
        m.markers().collect::<Vec<_>>(),
        [Some(Point3::new(1.0, 2.0, 3.0)), None]
    );
    assert_eq!(m.tip(), Some(Point3::new(7.0, 8.0, 9.0)));
}

#[test]
fn seventeen_markers_do_not_fit() {
    let err = MarkerSample::new(1, 0, 0, &[None; 17], None, [None; 3]).unwrap_err();
    assert_eq!(err.markers, 17);
}

#[test]
fn pose_round_trips_its_isometry() {
    let t = Isometry3::new(
        nalgebra::Vector3::new(1.0, 2.0, 3.0),
        nalgebra::Vector3::new(0.3, -0.2, 0.1),
    );
    let mut p = PoseEstimate::empty(
        &MarkerSample::new(0, 0, 0, &[None; 3], None, [None; 3]).unwrap(),
        PoseStatus::Ok,
    );
    p.set_scanner_from_marker(&t);
    assert!((p.scanner_from_marker().to_homogeneous() - t.to_homogeneous()).amax() < 1e-12);
    for s in PoseStatus::ALL {
        assert_eq!(PoseStatus::from_code(s as u32), Some(s));
    }
}

#[test]
fn payloads_are_fixed_size() {
    // Sizes are part of the wire contract: a change here is a new type name.
    assert_eq!(
        std::mem::size_of::<MarkerSample>(),
        8 * 4 + 16 * 3 * 8 + 24 + 24 + 24 + 8
    );
    // v4: the drive host's latched fault (when, two figures, kind, joint);
    // v5: the encoders before the transmissions (24).
    assert_eq!(
        std::mem::size_of::<JointState>(),
        8 * 3 + 24 + 24 + 8 + 8 + 24 + 8 + 16 + 8
    );
    assert_eq!(
        std::mem::size_of::<PoseEstimate>(),
        8 * 4 + 24 + 32 + 8 * 6 + 24 + 24 + 16
    );
    assert_eq!(
        std::mem::size_of::<JointSetpoint>(),
        8 * 6 + 24 + 24 + 24 + 8 + 8
    );
    assert_eq!(std::mem::size_of::<TargetEvent>(), 16 + 24 + 8 + 120);
    let e = TargetEvent::new(1, 2, 3, [0.0; 3], TargetOutcome::Refused, &"é".repeat(100));
    assert_eq!(e.reason(), "é".repeat(60));
    assert_eq!(e.outcome(), Some(TargetOutcome::Refused));
    assert_eq!(
        std::mem::size_of::<NavigationCommand>(),
        16 + 24 + 12 + TARGET_LABEL_BYTES + 4
    );
    let c = NavigationCommand::target(
        1,
        2,
        NavigationKind::Queue,
        7,
        "apex-left",
        [1.0, 2.0, 3.0],
        TargetFrameCode::Scanner,
    );
    assert_eq!(c.label(), "apex-left");
    assert_eq!(c.kind(), Some(NavigationKind::Queue));
    for code in 1..=5 {
        assert_eq!(
            NavigationKind::from_code(code).map(|k| k as u32),
            Some(code)
        );
    }
    assert_eq!(NavigationKind::from_code(0), None);
    for code in 0..=6 {
        assert_eq!(
            SetpointStatus::from_code(code).map(|s| s as u32),
            Some(code)
        );
    }
    assert_eq!(
        std::mem::size_of::<DriveEvent>(),
        24 + 16 + TARGET_REASON_BYTES
    );
    let d = DriveEvent::new(
        1,
        2,
        None,
        DriveState::Fault,
        DriveFault::Stall,
        Some(2),
        "insertion: stall",
    );
    assert_eq!(d.answers(), None);
    assert_eq!(
        DriveEvent::new(1, 2, Some(0), DriveState::Ready, DriveFault::None, None, "").answers(),
        Some(0)
    );
    assert_eq!(
        (d.state(), d.fault(), d.joint(), d.text().as_str()),
        (
            Some(DriveState::Fault),
            Some(DriveFault::Stall),
            Some(2),
            "insertion: stall"
        )
    );
    for f in DriveFault::ALL {
        assert_eq!(DriveFault::from_code(f as u32), Some(f));
    }
    let mut j = JointState::new(0, 0, [0.0; 3]);
    j.drive_flags = JointState::not_ready_flag(1) | JointState::limit_flag(2);
    assert!(j.not_ready(1) && !j.not_ready(2) && j.limit_tripped(2) && !j.limit_tripped(1));
}

#[test]
fn a_reading_carries_the_host_s_fault_mark_and_none_by_default() {
    let mut r = JointState::new(1, 2, [0.0; 3]);
    assert_eq!(r.fault_mark(), None);
    let mark = FaultMark {
        fault: DriveFault::Stall,
        joint: Some(2),
        at_ns: 7,
        seen: [2.5, 100.0],
    };
    r.set_fault_mark(&mark);
    assert_eq!(r.fault_mark(), Some(mark));
    r.set_fault_mark(&FaultMark {
        joint: None,
        ..mark
    });
    assert_eq!(r.fault_mark().map(|m| m.joint), Some(None));
    // A code this build does not know is read as none.
    r.fault = 99;
    assert_eq!(r.fault_mark(), None);
}
