use super::*;
use crate::stats::SampleCounts;
use crate::wire::SetpointStatus;

/// The controller's figures with every optional part present (a map keyed
/// by target id and enums inside among them).
pub(crate) fn full() -> ControllerFigures {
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
