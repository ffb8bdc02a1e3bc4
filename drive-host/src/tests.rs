use proptest::prelude::*;

use super::*;

/// A call the host made to its drive.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Call {
    On,
    Off,
    Hold,
    Write(f64),
}

/// A drive that keeps what it was told, and can be made to fail.
#[derive(Debug, Default)]
struct Recorder {
    calls: Vec<(Call, u64)>,
    broken: bool,
}

#[derive(Debug, thiserror::Error)]
#[error("the drive is broken")]
struct Broken;

impl Recorder {
    fn call(&mut self, c: Call, now_ns: u64) -> Result<(), Broken> {
        if self.broken {
            return Err(Broken);
        }
        self.calls.push((c, now_ns));
        Ok(())
    }

    fn take(&mut self) -> Vec<Call> {
        self.calls.drain(..).map(|(c, _)| c).collect()
    }
}

impl Drive for Recorder {
    type Error = Broken;
    fn activate(&mut self, now_ns: u64) -> Result<(), Broken> {
        self.call(Call::On, now_ns)
    }
    fn deactivate(&mut self, now_ns: u64) -> Result<(), Broken> {
        self.call(Call::Off, now_ns)
    }
    fn hold(&mut self, now_ns: u64) -> Result<(), Broken> {
        self.call(Call::Hold, now_ns)
    }
    fn write(&mut self, joints: [f64; 3], now_ns: u64) -> Result<(), Broken> {
        self.call(Call::Write(joints[0]), now_ns)
    }
}

const WATCHDOG_NS: u64 = 100_000_000;

fn host() -> DriveHost<Recorder> {
    DriveHost::new(
        Recorder::default(),
        HostConfig {
            command_watchdog_ns: Some(WATCHDOG_NS),
            ..HostConfig::default()
        },
    )
}

/// A setpoint numbered `seq` to translation `t` mm.
fn sp(seq: u64, status: SetpointStatus, t: f64) -> JointSetpoint {
    JointSetpoint::to_joints(seq, status, [t, 0.0, 40.0], 0)
}

use SetpointStatus::{DrivesOff, DrivesOn, Holding, OnTarget, Servo};

#[test]
fn setpoints_in_order_are_written_and_one_not_newer_is_refused_and_a_gap_counted() {
    let mut h = host();
    h.take(&[sp(1, Servo, 1.0)], 0).unwrap();
    h.take(&[sp(4, Servo, 2.0)], 1).unwrap();
    assert_eq!(h.take(&[sp(4, Servo, 9.0)], 2).unwrap(), None);
    assert_eq!(h.take(&[sp(3, Servo, 9.0)], 3).unwrap(), None);
    assert_eq!(h.drive_mut().take(), [Call::Write(1.0), Call::Write(2.0)]);
    let c = &h.counts().setpoints;
    assert_eq!((c.processed, c.lost, c.rejected["not_newer"]), (2, 2, 2));
    // The controller restarted: its sequence begins again, and is taken.
    h.new_commander();
    assert!(h.take(&[sp(0, Servo, 3.0)], 4).unwrap().is_some());
    assert_eq!(h.drive_mut().take(), [Call::Write(3.0)]);
    assert_eq!(h.counts().commander_restarts, 1);
}

#[test]
fn emergency_switches_the_drives_off_once_and_nothing_moves_them_until_drives_on() {
    let mut h = host();
    h.take(&[sp(1, Servo, 1.0)], 0).unwrap();
    let off = h.take(&[sp(2, DrivesOff, 1.5)], 1).unwrap();
    assert_eq!(off.map(|s| s.status()), Some(Some(DrivesOff)));
    assert!(h.drives_off());
    // Neither another EMERGENCY, a motion nor a hold reaches the drives.
    for (seq, status) in [(3, DrivesOff), (4, Servo), (5, Holding), (6, OnTarget)] {
        assert_eq!(h.take(&[sp(seq, status, 7.0)], 2).unwrap(), None);
    }
    // Switched on, holding at the DrivesOn setpoint's joints; then moving.
    h.take(&[sp(7, DrivesOn, 1.2)], 3).unwrap();
    h.take(&[sp(8, Servo, 2.0)], 4).unwrap();
    assert!(!h.drives_off());
    assert_eq!(
        h.drive_mut().take(),
        [
            Call::Write(1.0),
            Call::Off,
            Call::On,
            Call::Write(1.2),
            Call::Write(2.0)
        ]
    );
    let c = h.counts();
    assert_eq!((c.switched_off, c.switched_on), (1, 1));
    assert_eq!(c.setpoints.rejected["drives_off"], 4);
    // A DrivesOn with the drives on is a hold at its joints, no switch.
    h.take(&[sp(9, DrivesOn, 2.5)], 5).unwrap();
    assert_eq!(h.drive_mut().take(), [Call::Write(2.5)]);
}

#[test]
fn of_a_batch_only_the_newest_is_written_and_an_emergency_in_it_drops_the_motion_before_it() {
    let mut h = host();
    let batch = [sp(1, Servo, 1.0), sp(2, Servo, 2.0), sp(3, Servo, 3.0)];
    assert_eq!(h.take(&batch, 0).unwrap().map(|s| s.seq), Some(3));
    assert_eq!(h.drive_mut().take(), [Call::Write(3.0)]);
    assert_eq!(h.counts().setpoints.superseded, 2);
    // A motion, EMERGENCY, a motion: off, and nothing written.
    let batch = [sp(4, Servo, 4.0), sp(5, DrivesOff, 4.0), sp(6, Servo, 5.0)];
    assert_eq!(h.take(&batch, 1).unwrap().map(|s| s.seq), Some(5));
    assert_eq!(h.drive_mut().take(), [Call::Off]);
    // Switched on and moved in one batch: on, then the motion alone.
    let batch = [sp(7, DrivesOn, 4.0), sp(8, Servo, 6.0)];
    h.take(&batch, 2).unwrap();
    assert_eq!(h.drive_mut().take(), [Call::On, Call::Write(6.0)]);
    let c = &h.counts().setpoints;
    assert_eq!(
        (c.processed, c.superseded, c.rejected["drives_off"]),
        (3, 4, 1)
    );
}

#[test]
fn the_watchdog_holds_a_motion_no_setpoint_follows_once_and_never_a_standstill() {
    let mut h = host();
    h.take(&[sp(1, Servo, 1.0)], 1_000).unwrap();
    assert_eq!(h.watchdog_due_ns(), Some(1_000 + WATCHDOG_NS));
    assert!(!h.watch(1_000 + WATCHDOG_NS - 1).unwrap());
    // A setpoint in time starts the bound again.
    h.take(&[sp(2, Servo, 2.0)], 50_000_000).unwrap();
    assert!(!h.watch(1_000 + WATCHDOG_NS).unwrap());
    assert!(h.watch(50_000_000 + WATCHDOG_NS).unwrap());
    assert!(!h.watch(u64::MAX).unwrap(), "it holds once");
    assert_eq!(
        h.drive_mut().take(),
        [Call::Write(1.0), Call::Write(2.0), Call::Hold]
    );
    // A hold or a target reached is meant to stand: silence after it is not
    // a lost controller; nor is it with the drives off.
    for (seq, status) in [(3, Holding), (4, OnTarget), (5, DrivesOff)] {
        h.take(&[sp(seq, status, 3.0)], 0).unwrap();
        assert_eq!(h.watchdog_due_ns(), None, "{status:?}");
        assert!(!h.watch(u64::MAX).unwrap());
    }
    assert_eq!(h.counts().watchdog_holds, 1);
    // Without a bound there is no watchdog.
    let mut h = DriveHost::new(
        Recorder::default(),
        HostConfig {
            command_watchdog_ns: None,
            ..HostConfig::default()
        },
    );
    h.take(&[sp(1, Servo, 1.0)], 0).unwrap();
    assert!(!h.watch(u64::MAX).unwrap());
}

#[test]
fn a_restarted_driver_takes_nothing_until_drives_on_and_is_counted() {
    let mut h = host();
    h.take(&[sp(1, Servo, 1.0)], 0).unwrap();
    h.driver_restarted();
    assert!(marked(&h).restarted());
    assert!(!h.watch(u64::MAX).unwrap(), "no watchdog over a restart");
    // Motions, holds and a fault's brake: none reaches it.
    for (seq, status) in [(2, Servo), (3, Holding), (4, SetpointStatus::Faulted)] {
        assert_eq!(h.take(&[sp(seq, status, 9.0)], 1).unwrap(), None);
    }
    // EMERGENCY still switches it off; the START_UP's DrivesOn switches on.
    h.take(&[sp(5, DrivesOff, 9.0)], 2).unwrap();
    h.take(&[sp(6, DrivesOn, 1.5), sp(7, Servo, 2.0)], 3)
        .unwrap();
    assert!(!marked(&h).restarted() && !h.drives_off());
    assert_eq!(
        h.drive_mut().take(),
        [Call::Write(1.0), Call::Off, Call::On, Call::Write(2.0)]
    );
    let c = h.counts();
    assert_eq!((c.driver_restarts, c.switched_on), (1, 1));
    assert_eq!(c.setpoints.rejected["driver_restarted"], 3);
    // A DrivesOn alone, after a restart with the drives on, switches on too.
    h.driver_restarted();
    h.take(&[sp(8, DrivesOn, 2.0)], 4).unwrap();
    assert!(!marked(&h).restarted());
    assert_eq!(h.drive_mut().take(), [Call::On, Call::Write(2.0)]);
}

#[test]
fn an_unknown_status_is_refused_and_a_drive_that_fails_is_told() {
    let mut h = host();
    let mut odd = sp(1, Servo, 1.0);
    odd.status = 99;
    assert_eq!(h.take(&[odd], 0).unwrap(), None);
    assert_eq!(h.counts().setpoints.rejected["unknown_status"], 1);
    assert!(h.drive_mut().take().is_empty());
    h.drive_mut().broken = true;
    assert!(h.take(&[sp(2, Servo, 1.0)], 0).is_err());
    assert!(h.take(&[sp(3, DrivesOff, 1.0)], 0).is_err());
}

/// A reading as the host marks it now.
fn marked(h: &DriveHost<Recorder>) -> JointState {
    let mut r = JointState::new(0, 0, [0.0; 3]);
    h.marks().apply(&mut r);
    r
}

#[test]
fn a_hold_drained_with_motion_it_overtook_holds_at_the_last_command_taken() {
    let mut h = host();
    let held = |h: &DriveHost<Recorder>| marked(h).held_short();
    h.take(&[sp(1, Servo, 1.0)], 0).unwrap();
    h.drive_mut().take();
    assert_eq!(held(&h), None);
    // The drives took 1.0; the controller's steps to 1.2 and 1.4 and its
    // STOP's hold, 0.05 past its last command, come together (a starved
    // thread, a slow link): the drives are held at 1.0, where they were
    // going, and so is the hold's ramp to rest after it. The readings say
    // where, and since which setpoint.
    let batch = [sp(2, Servo, 1.2), sp(3, Servo, 1.4), sp(4, Holding, 1.45)];
    let acted = h.take(&batch, 1).unwrap().unwrap();
    assert_eq!((acted.seq, acted.joints), (4, [1.0, 0.0, 40.0]));
    assert_eq!(held(&h), Some((4, [1.0, 0.0, 40.0])));
    h.take(&[sp(5, Holding, 1.5)], 2).unwrap();
    h.take(&[sp(6, SetpointStatus::Faulted, 1.6)], 3).unwrap();
    assert_eq!(
        h.drive_mut().take(),
        [Call::Write(1.0), Call::Write(1.0), Call::Write(1.0)]
    );
    assert_eq!(h.counts().holds_short_of_untaken_motion, 1);
    assert_eq!(held(&h), Some((4, [1.0, 0.0, 40.0])), "the first hold's");
    // A motion ends it; a hold on its own, or after a hold, is written
    // where it says.
    h.take(&[sp(7, Servo, 2.0)], 4).unwrap();
    assert_eq!(held(&h), None);
    h.take(&[sp(8, Holding, 2.1)], 5).unwrap();
    h.take(&[sp(9, Holding, 2.2), sp(10, Holding, 2.3)], 6)
        .unwrap();
    assert_eq!(
        h.drive_mut().take(),
        [Call::Write(2.0), Call::Write(2.1), Call::Write(2.3)]
    );
    assert_eq!(held(&h), None);
    // A motion overtaking a motion is the newest, as ever.
    h.take(&[sp(11, Servo, 3.0), sp(12, Servo, 3.5)], 7)
        .unwrap();
    assert_eq!(h.drive_mut().take(), [Call::Write(3.5)]);
    assert_eq!(h.counts().holds_short_of_untaken_motion, 1);
    // Switched off, and on at 3.5 (a command the drives took): a hold that
    // overtook motion holds there.
    h.take(&[sp(13, DrivesOff, 3.5)], 8).unwrap();
    h.take(&[sp(14, DrivesOn, 3.5)], 9).unwrap();
    h.drive_mut().take();
    h.take(&[sp(15, Servo, 3.6), sp(16, Holding, 3.7)], 10)
        .unwrap();
    assert_eq!(h.drive_mut().take(), [Call::Write(3.5)]);
    // A new commander's seqs start again: the old one's hold short is not
    // told to it.
    h.new_commander();
    assert_eq!(held(&h), None);
}

#[test]
fn a_restarted_driver_s_readings_say_so_until_its_start_up() {
    let mut h = host();
    let flags = |h: &DriveHost<Recorder>| marked(h).restarted();
    assert!(!flags(&h));
    h.driver_restarted();
    assert!(flags(&h));
    h.take(&[sp(1, DrivesOn, 0.0)], 1).unwrap();
    assert!(!flags(&h));
}

fn any_status() -> impl Strategy<Value = SetpointStatus> {
    prop_oneof![
        Just(Servo),
        Just(SetpointStatus::OpenLoop),
        Just(Holding),
        Just(OnTarget),
        Just(DrivesOff),
        Just(DrivesOn),
        Just(SetpointStatus::Faulted),
    ]
}

proptest! {
    /// Whatever arrives, in whatever batches and order: every setpoint is
    /// written, superseded or refused, and nothing is written with the
    /// drives off.
    #[test]
    fn every_setpoint_is_accounted_for_and_none_moves_switched_off_drives(
        batches in prop::collection::vec(
            prop::collection::vec((0u64..40, any_status()), 0..5),
            0..30,
        )
    ) {
        let mut h = host();
        let mut given = 0;
        let mut off = false;
        for (k, batch) in batches.iter().enumerate() {
            let batch: Vec<_> = batch.iter().map(|&(seq, s)| sp(seq, s, k as f64)).collect();
            given += batch.len() as u64;
            h.take(&batch, k as u64).unwrap();
            for call in h.drive_mut().take() {
                match call {
                    Call::Off => off = true,
                    Call::On => off = false,
                    Call::Write(_) | Call::Hold => prop_assert!(!off, "moved while off"),
                }
            }
            prop_assert_eq!(off, h.drives_off());
        }
        let c = &h.counts().setpoints;
        let rejected: u64 = c.rejected.values().sum();
        prop_assert_eq!(c.processed + c.superseded + rejected, given);
    }
}

/// The fault rules at the readings, with `[faults]`' defaults.
fn reading_watch() -> crate::readings::ReadingWatch {
    crate::readings::ReadingWatch::new(crate::faults::FaultBounds::new(
        &robot_model::FaultsConfig::default(),
        &robot_model::ServoConfig::default(),
    ))
}

/// A reading of the drives at translation `t` (mm), `flags` besides
/// [`JointState::DRIVEN`], judged at `now_ns` against what `h` did.
fn judged(
    w: &mut crate::readings::ReadingWatch,
    h: &DriveHost<Recorder>,
    t: f64,
    flags: u32,
    now_ns: u64,
) -> (JointState, Option<shared_types::wire::FaultMark>) {
    let mut r = JointState::new(0, now_ns, [t, 0.0, 40.0]);
    r.drive_flags = JointState::DRIVEN | flags;
    let found = w.mark(&mut r, &h.marks(), now_ns);
    (r, found)
}

const MS: u64 = 1_000_000;

#[test]
fn a_stall_is_found_at_the_readings_latched_on_each_until_a_start_up_reaches_the_host() {
    use shared_types::wire::DriveFault;
    let (mut h, mut w) = (host(), reading_watch());
    h.take(&[sp(1, Servo, 10.0)], 0).unwrap();
    // The motor stays at 5 mm, 5 mm short of its command (the bound is 2).
    let mut first = None;
    for t in 0..200 {
        let (r, found) = judged(&mut w, &h, 5.0, 0, t * MS);
        if let Some(f) = found {
            assert!(first.is_none(), "found once");
            first = Some(f);
        }
        if first.is_some() {
            assert_eq!(r.fault_mark(), first, "every reading carries the latch");
        }
    }
    let f = first.expect("a stall");
    assert_eq!(
        (f.fault, f.joint, f.at_ns),
        (DriveFault::Stall, Some(0), 100 * MS)
    );
    assert_eq!(
        crate::faults::Detected::of(f).text(),
        "translation: stall: 5.00 mm from its setpoint for 100 ms"
    );
    // The START_UP the controller answers ready sends `drives_on`: the
    // latch is cleared, and the checks start again from then.
    h.take(&[sp(2, DrivesOn, 5.0)], 200 * MS).unwrap();
    let (r, found) = judged(&mut w, &h, 5.0, 0, 201 * MS);
    assert_eq!((r.fault_mark(), found), (None, None));
    h.take(&[sp(3, Servo, 10.0)], 202 * MS).unwrap();
    let again = (202..400)
        .find_map(|t| judged(&mut w, &h, 5.0, 0, t * MS).1)
        .expect("still stalled: found again");
    assert_eq!(again.at_ns, 302 * MS);
}

#[test]
fn the_host_s_own_command_is_the_judge_a_hold_short_and_a_watchdog_hold_are_no_stall() {
    let (mut h, mut w) = (host(), reading_watch());
    h.take(&[sp(1, Servo, 1.0)], 0).unwrap();
    // A STOP drained with motion it overtook: held at 1.0, not at 4.05.
    h.take(
        &[sp(2, Servo, 3.0), sp(3, Servo, 4.0), sp(4, Holding, 4.05)],
        MS,
    )
    .unwrap();
    for t in 1..400 {
        let (_, found) = judged(&mut w, &h, 1.0, 0, t * MS);
        assert_eq!(found, None, "held short at 1.0 mm, standing there");
    }
    // A motion nothing follows: held where the motors are, and no stall
    // judged against the motion's command it never reached.
    h.take(&[sp(5, Servo, 20.0)], 400 * MS).unwrap();
    let mut held = false;
    for t in 400..1000 {
        held |= h.watch(t * MS).unwrap();
        if held {
            assert_eq!(judged(&mut w, &h, 2.0, 0, t * MS).1, None, "{t} ms");
        }
    }
    assert!(held, "the watchdog held");
}

#[test]
fn a_self_test_s_step_is_the_self_test_s_to_judge_but_a_lost_encoder_is_found() {
    use shared_types::wire::DriveFault;
    use shared_types::wire::SetpointStatus::SelfTest;
    let (mut h, mut w) = (host(), reading_watch());
    h.take(&[sp(1, SelfTest, 0.5)], 0).unwrap();
    // A frozen encoder under a self-test step: not judged here, so the
    // self-test names it.
    let frozen = JointState::repeated_flag(0);
    for t in 0..400 {
        assert_eq!(judged(&mut w, &h, 0.0, frozen, t * MS).1, None);
    }
    // The same under a motion is a freeze.
    h.take(&[sp(2, Servo, 0.5)], 400 * MS).unwrap();
    let f = (400..600)
        .find_map(|t| judged(&mut w, &h, 0.0, frozen, t * MS).1)
        .expect("a freeze");
    assert_eq!((f.fault, f.joint), (DriveFault::EncoderFreeze, Some(0)));
    // Under a self-test step, a joint no longer read is lost.
    let (mut h, mut w) = (host(), reading_watch());
    h.take(&[sp(1, SelfTest, 0.5)], 0).unwrap();
    let lost = (0..600)
        .find_map(|t| {
            let mut r = JointState::new(0, t * MS, [0.0, 0.0, 40.0]);
            r.drive_flags = JointState::DRIVEN;
            if t > 10 {
                r.known_mask = 0b011;
            }
            w.mark(&mut r, &h.marks(), t * MS)
        })
        .expect("a loss");
    assert_eq!((lost.fault, lost.joint), (DriveFault::EncoderLoss, Some(2)));
}

/// A host whose translation drive turns 0.98 mm of joint per mm of
/// encoder, the joint 5 mm on where the encoder reads 0 (beyond the
/// following error, 2 mm).
fn geared_host() -> DriveHost<Recorder> {
    let translation = robot_model::Transmission {
        joint: robot_model::Joint::Translation,
        scale: 0.98,
        scale_sigma: 0.001,
        offset: 5.0,
        offset_sigma: 0.05,
        scale_offset_correlation: None,
        backlash: None,
        backlash_sigma: None,
    };
    DriveHost::new(
        Recorder::default(),
        HostConfig {
            command_watchdog_ns: Some(WATCHDOG_NS),
            joint_space: transmissions::JointSpace::new([Some(translation), None, None]),
        },
    )
}

#[test]
fn the_host_writes_motors_and_reads_joints_through_the_transmissions() {
    use SetpointStatus::*;
    let (mut h, mut w) = (geared_host(), reading_watch());
    // Before any setpoint, a reading is already in joint space.
    let (r, _) = judged(&mut w, &h, 10.0, 0, 0);
    assert!(r.transmitted());
    assert!((r.joints[0] - 14.8).abs() < 1e-12, "{:?}", r.joints);
    assert_eq!(r.actuator_joints[0], 10.0);
    // A setpoint to joint 24.6 mm is the motor at 20 mm.
    h.take(&[sp(1, Servo, 24.6)], MS).unwrap();
    let Call::Write(motor) = h.drive_mut().take()[0] else {
        panic!("a write")
    };
    assert!((motor - 20.0).abs() < 1e-12, "{motor}");
    // The encoders at the motor's command follow it: no stall, whatever
    // the joint reads; at the joint's number they would not.
    for t in 1..=400 {
        let (r, found) = judged(&mut w, &h, 20.0, 0, MS + t * MS);
        assert_eq!(found, None, "at {t} ms");
        assert!((r.joints[0] - 24.6).abs() < 1e-12);
    }
    let (mut h2, mut w2) = (geared_host(), reading_watch());
    h2.take(&[sp(1, Servo, 24.6)], MS).unwrap();
    let stalled = (1..=400).find_map(|t| judged(&mut w2, &h2, 24.6, 0, MS + t * MS).1);
    assert!(
        stalled.is_some(),
        "an encoder at the joint's number is short of the motor's"
    );
    // A hold that overtook motion holds at the last joints written, and
    // the readings tell them in joint space, the controller's own.
    h.take(&[sp(2, Servo, 34.4), sp(3, Holding, 34.4)], 500 * MS)
        .unwrap();
    let Call::Write(held) = h.drive_mut().take()[0] else {
        panic!("a write")
    };
    assert!((held - 20.0).abs() < 1e-12, "{held}");
    let (r, _) = judged(&mut w, &h, 20.0, 0, 501 * MS);
    assert_eq!(r.held_short(), Some((3, [24.6, 0.0, 40.0])));
}
