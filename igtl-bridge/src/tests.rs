use super::*;
use approx::assert_relative_eq;
use nalgebra::{Translation3, UnitQuaternion, Vector3};
use shared_types::wire::{MarkerSample, TargetOutcome};

const MS: u64 = 1_000_000;

fn base() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(10.0, -20.0, 30.0),
        UnitQuaternion::from_euler_angles(0.1, -0.2, 0.3),
    )
}

fn bridge(rate_hz: Option<f64>) -> Bridge {
    Bridge::new(BridgeConfig::with_rate(rate_hz), base(), ExitAngle::SEED)
}

fn pose(seq: u64, t_ns: u64, status: PoseStatus) -> PoseEstimate {
    let sample = MarkerSample {
        seq: seq + 100,
        acquired_ns: t_ns,
        ..zeroed_sample()
    };
    let mut p = PoseEstimate::empty(&sample, status);
    p.seq = seq;
    p.registered_ns = t_ns + 50_000;
    p.set_scanner_from_marker(&Isometry3::new(
        Vector3::new(seq as f64, 2.0, 3.0),
        Vector3::new(0.0, 0.0, 0.01 * seq as f64),
    ));
    p
}

fn zeroed_sample() -> MarkerSample {
    MarkerSample {
        seq: 0,
        acquired_ns: 0,
        published_ns: 0,
        source_t_ns: 0,
        markers_mm: [[0.0; 3]; shared_types::MAX_MARKERS],
        tip_mm: [0.0; 3],
        joints: [0.0; 3],
        image_target_mm: [0.0; 3],
        marker_count: 3,
        seen_mask: 0b111,
        has_tip: 0,
        joints_known_mask: 0,
        has_image_target: 0,
        reserved: [0; 2],
    }
}

fn setpoint(seq: u64, t_ns: u64, target_id: u32) -> JointSetpoint {
    JointSetpoint {
        seq,
        source_seq: seq + 100,
        acquired_ns: t_ns,
        registered_ns: t_ns + 10,
        encoders_ns: 0,
        commanded_ns: t_ns + 20,
        joints: [1.0, 0.1, 50.0],
        predicted_joints: [2.0, -0.2, 60.0],
        target_scanner_mm: [-40.0, 1.0, 40.0],
        predicted_tip_error_mm: 0.5,
        target_id,
        status: 0,
    }
}

fn devices(out: &[Outgoing]) -> Vec<&str> {
    out.iter().map(|o| o.message.device_name.as_str()).collect()
}

#[test]
fn rate_limit_sends_the_freshest_and_accounts_for_every_pose() {
    let mut b = bridge(Some(60.0));
    let mut out = Vec::new();
    // One second at 500 Hz, one pose per call, the odd bad one.
    let mut bad = 0;
    for i in 0..500u64 {
        let status = if i % 50 == 7 {
            bad += 1;
            PoseStatus::FreTooHigh
        } else {
            PoseStatus::Ok
        };
        b.on_poses(
            &[pose(i, i * 2 * MS, status)],
            Arrival::Fresh,
            i * 2 * MS,
            &mut out,
        );
    }
    b.on_tick(1000 * MS, &mut out);
    b.finish();
    let markers: Vec<&Outgoing> = out
        .iter()
        .filter(|o| o.message.device_name == device::MARKER)
        .collect();
    // One per 16.67 ms slot, on 2 ms samples: every 18 ms.
    assert!((55..=61).contains(&markers.len()), "{}", markers.len());
    let c = &b.pose_counts;
    assert_eq!(c.processed, markers.len() as u64);
    assert_eq!(c.rejected.get("fre_too_high"), Some(&bad));
    assert_eq!(c.total(), 500, "{c:?}");
    // Each one is the freshest pose when its slot came.
    let seqs: Vec<u64> = markers
        .iter()
        .map(|o| o.message.meta(SOURCE_SEQ_KEY).unwrap().parse().unwrap())
        .collect();
    assert!(seqs.windows(2).all(|w| w[1] >= w[0] + 8), "{seqs:?}");
}

#[test]
fn every_sample_mode_sends_each_usable_pose() {
    let mut b = bridge(None);
    let mut out = Vec::new();
    for i in 0..20u64 {
        b.on_poses(
            &[pose(i, i * MS, PoseStatus::Ok)],
            Arrival::Fresh,
            i * MS,
            &mut out,
        );
    }
    assert_eq!(devices(&out), vec![device::MARKER; 20]);
    assert_eq!(b.pose_counts.processed, 20);
}

#[test]
fn marker_transform_is_the_pose_in_float32() {
    let mut b = bridge(None);
    let mut out = Vec::new();
    let p = pose(3, 7 * MS, PoseStatus::Ok);
    b.on_poses(&[p], Arrival::Fresh, 7 * MS, &mut out);
    let Content::Transform { matrix } = out[0].message.content else {
        panic!("not a transform")
    };
    let h = p.scanner_from_marker().to_homogeneous();
    for r in 0..3 {
        for c in 0..4 {
            assert_eq!(matrix[r][c], h[(r, c)] as f32);
        }
    }
    assert_eq!(out[0].message.meta(SOURCE_SEQ_KEY), Some("103"));
    assert_eq!(out[0].message.meta("TransformStatus"), Some("OK"));
    assert_eq!(
        out[0].origin,
        Origin::Pose {
            registered_ns: p.registered_ns
        }
    );
}

#[test]
fn needle_is_the_predicted_tip_with_z_along_the_needle() {
    let mut b = bridge(None);
    let mut out = Vec::new();
    b.on_setpoints(&[setpoint(1, 5 * MS, 4)], Arrival::Fresh, 5 * MS, &mut out);
    assert_eq!(devices(&out), [device::TARGET, device::NEEDLE]);
    let Content::Transform { matrix } = out[1].message.content else {
        panic!()
    };
    let q = Joints {
        translation_mm: 2.0,
        rotation_rad: -0.2,
        insertion_mm: 60.0,
    };
    let tip = base() * robot_model::forward(&q, ExitAngle::SEED);
    for i in 0..3 {
        assert_relative_eq!(f64::from(matrix[i][3]), tip[i], epsilon = 1e-4);
    }
    let exit = base() * nalgebra::Point3::new(0.0, 0.0, 2.0);
    let along = (tip - exit).normalize();
    for i in 0..3 {
        assert_relative_eq!(f64::from(matrix[i][2]), along[i], epsilon = 1e-6);
    }
    // The same target again is not sent again.
    out.clear();
    b.on_setpoints(&[setpoint(2, 6 * MS, 4)], Arrival::Fresh, 6 * MS, &mut out);
    assert_eq!(devices(&out), [device::NEEDLE]);
}

#[test]
fn stale_tracking_and_recovery_are_statuses() {
    let mut b = bridge(Some(60.0));
    let mut out = Vec::new();
    b.on_tick(0, &mut out);
    assert_eq!(devices(&out), [device::ROBOT], "no status before any pose");
    out.clear();
    b.on_poses(
        &[pose(0, 10 * MS, PoseStatus::Ok)],
        Arrival::Fresh,
        10 * MS,
        &mut out,
    );
    b.on_tick(200 * MS, &mut out);
    assert!(
        !devices(&out).contains(&device::STATUS),
        "{:?}",
        devices(&out)
    );
    b.on_tick(211 * MS, &mut out);
    let status: Vec<&Outgoing> = out
        .iter()
        .filter(|o| o.message.device_name == device::STATUS)
        .collect();
    assert_eq!(status.len(), 1);
    assert!(matches!(
        &status[0].message.content,
        Content::Status { code: status_code::TIME_OUT, error_name, .. } if error_name == "StaleTracking"
    ));
    out.clear();
    b.on_tick(300 * MS, &mut out);
    assert!(out.is_empty(), "stale is said once");
    b.on_poses(
        &[pose(1, 400 * MS, PoseStatus::Ok)],
        Arrival::Fresh,
        400 * MS,
        &mut out,
    );
    assert!(matches!(
        &out[0].message.content,
        Content::Status { code: status_code::OK, error_name, .. } if error_name == "TrackingOK"
    ));
    // A new client hears the last status.
    let hello = b.greeting(401 * MS);
    assert_eq!(devices(&hello), [device::ROBOT, device::STATUS]);
}

#[test]
fn a_refused_target_is_a_status_with_the_reason() {
    let mut b = bridge(None);
    let mut out = Vec::new();
    let e = TargetEvent::new(
        0,
        1,
        3,
        [0.0; 3],
        TargetOutcome::Refused,
        "rotation 45.000° is 18.435° above its limit",
    );
    b.on_target_event(&e, 1, &mut out);
    assert_eq!(
        out[0].message.content,
        Content::Status {
            code: status_code::ILLEGAL_INSTRUCTION,
            subcode: 0,
            error_name: "TargetRefused".into(),
            message: "target 3 refused: rotation 45.000° is 18.435° above its limit".into(),
        }
    );
}

#[test]
fn a_target_that_ends_with_a_note_tells_it_and_one_without_tells_only_how_it_ended() {
    let mut b = bridge(None);
    let mut out = Vec::new();
    let noted = TargetEvent::new(
        0,
        1,
        7,
        [0.0; 3],
        TargetOutcome::NotConverged,
        "insertion 1 of 3: predicted miss 1.40 mm; drawn back for another insertion",
    );
    b.on_target_event(&noted, 1, &mut out);
    let plain = TargetEvent::new(1, 2, 8, [0.0; 3], TargetOutcome::Converged, "");
    b.on_target_event(&plain, 2, &mut out);
    let texts: Vec<&str> = out
        .iter()
        .map(|o| match &o.message.content {
            Content::Status { message, .. } => message.as_str(),
            other => panic!("{other:?}"),
        })
        .collect();
    assert_eq!(
        texts,
        [
            "target 7 ended without converging: insertion 1 of 3: predicted miss 1.40 mm; drawn back for another insertion",
            "target 8 converged",
        ]
    );
}

#[test]
fn the_drives_state_is_the_viewers_status_and_a_new_client_hears_the_last() {
    use shared_types::wire::{DriveEvent, DriveFault, DriveState};
    let mut b = bridge(None);
    let mut out = Vec::new();
    let fault = DriveEvent::new(
        0,
        1,
        None,
        DriveState::Fault,
        DriveFault::Stall,
        Some(2),
        "insertion: stall: 2.40 mm from its setpoint for 100 ms",
    );
    b.on_drive_event(&fault, 1, &mut out);
    assert_eq!(
        out[0].message.content,
        Content::Status {
            code: status_code::HARDWARE_FAULT,
            subcode: 0,
            error_name: "HardwareFault".into(),
            message: "insertion: stall: 2.40 mm from its setpoint for 100 ms".into(),
        }
    );
    let hello = b.greeting(2);
    assert_eq!(
        hello.last().unwrap().message.content,
        out[0].message.content
    );
    let answer = DriveEvent::new(
        1,
        3,
        Some(4),
        DriveState::NotReady,
        DriveFault::Limit,
        Some(1),
        "rotation: limit: its limit switch tripped",
    );
    out.clear();
    b.on_drive_event(&answer, 3, &mut out);
    let Content::Status {
        code, error_name, ..
    } = &out[0].message.content
    else {
        panic!("{out:?}")
    };
    assert_eq!(
        (*code, error_name.as_str()),
        (status_code::DEVICE_NOT_READY, "DrivesNotReady")
    );
}

#[test]
fn every_message_encodes_and_version_1_has_no_metadata() {
    let mut b = Bridge::new(BridgeConfig::with_rate(None), base(), ExitAngle::SEED);
    let mut out = Vec::new();
    b.on_poses(&[pose(0, MS, PoseStatus::Ok)], Arrival::Fresh, MS, &mut out);
    b.on_setpoints(&[setpoint(0, MS, 1)], Arrival::Fresh, MS, &mut out);
    b.on_tick(500 * MS, &mut out);
    assert!(out.len() >= 5);
    for version in [1u16, 2] {
        let mut bytes = Vec::new();
        for o in &out {
            let m = in_version(&o.message, version);
            assert_eq!(m.version, version);
            let is_transform = matches!(m.content, Content::Transform { .. });
            assert_eq!(
                m.meta("TransformStatus").is_some(),
                version == 2 && is_transform
            );
            if version == 1 {
                assert!(m.metadata.is_empty());
            }
            igtl::encode(&m, &mut bytes).expect("encodes");
        }
    }
}

#[test]
fn the_last_pose_reaches_the_viewer_after_the_linger() {
    let mut b = bridge(Some(60.0));
    let mut out = Vec::new();
    b.on_poses(&[pose(0, 0, PoseStatus::Ok)], Arrival::Fresh, 0, &mut out);
    b.on_poses(
        &[pose(1, 2 * MS, PoseStatus::Ok)],
        Arrival::Fresh,
        2 * MS,
        &mut out,
    );
    let markers = |out: &[Outgoing]| {
        out.iter()
            .filter(|o| o.message.device_name == device::MARKER)
            .map(|o| o.message.meta(SOURCE_SEQ_KEY).unwrap_or("").to_string())
            .collect::<Vec<_>>()
    };
    assert_eq!(markers(&out), ["100"], "the second waits for its slot");
    b.on_tick(17 * MS, &mut out);
    assert_eq!(
        markers(&out),
        ["100"],
        "slot open, but a newer pose may come"
    );
    b.on_tick(23 * MS, &mut out);
    assert_eq!(markers(&out), ["100", "101"], "none came: the last is sent");
    assert_eq!(b.pose_counts.processed, 2);
}

#[test]
fn a_backlog_waits_for_a_fresh_sample_and_the_quiet_time_is_the_next_slot() {
    let mut b = bridge(Some(50.0));
    let mut out = Vec::new();
    assert_eq!(b.quiet_until_ns(), None, "nothing sent yet: listen");
    b.on_poses(&[pose(0, 0, PoseStatus::Ok)], Arrival::Fresh, 0, &mut out);
    assert_eq!(out.len(), 1);
    assert_eq!(
        b.quiet_until_ns(),
        Some(20 * MS),
        "next pose slot at 1/50 s"
    );
    // Slept until the slot: what piled up is not sent as it is...
    b.on_poses(
        &[
            pose(1, 10 * MS, PoseStatus::Ok),
            pose(2, 18 * MS, PoseStatus::Ok),
        ],
        Arrival::Backlog,
        20 * MS,
        &mut out,
    );
    assert_eq!(out.len(), 1);
    // ...the next arrival is, and the backlog counts as superseded.
    b.on_poses(
        &[pose(3, 21 * MS, PoseStatus::Ok)],
        Arrival::Fresh,
        21 * MS,
        &mut out,
    );
    assert_eq!(out.len(), 2);
    assert_eq!(out[1].message.meta(SOURCE_SEQ_KEY), Some("103"));
    let c = &b.pose_counts;
    assert_eq!((c.processed, c.superseded), (2, 2));
    assert_eq!(
        bridge(None).quiet_until_ns(),
        None,
        "every sample: always listen"
    );
}
