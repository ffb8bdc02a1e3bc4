//! The guidance loop closed in one process through the pure libraries: the
//! simulated plant with its encoders and its scanner's rate and latency
//! (tracker-feed), the pose estimator (registration) and the servo
//! (controller), stepped at 1 kHz of simulated time, no transport, no clock.
//! Deterministic for a seed, so a test on it asserts what must hold and a
//! sweep over seeds (`examples/servo_sweep.rs`) shows the spread.

use controller::servo::{Controller, Options, ServoMode, TargetResult, TargetSpec, TrackedPose};
use drive_host::ReadingMarks;
use drive_host::faults::FaultBounds;
use drive_host::readings::ReadingWatch;
use drive_host::transmissions::JointSpace;
use formats::calibration::Calibration;
use guidance::calibration_step::{temporal_recording_s, transmission_recording};
use nalgebra::Point3;
use rand::{SeedableRng, rngs::StdRng};
use registration::temporal::{DelaySearch, estimate_delay, tracked_joints};
use registration::{CalibrationOptions, PoseEstimator, Registrar, calibrate};
use robot_model::{
    ExitAngle, Joints, MAX_ENCODER_RATE_HZ, Transmission, forward, inverse, transmissions_by_joint,
};
use shared_types::wire::{JointState, PoseStatus};
use simulator::SimulatedConfig;
use simulator::plant::Simulation;
use simulator::score::{Scorecard, TargetTruth};
use simulator::synthetic::{CalibrationRecordingSpec, SyntheticRobot, record_calibration};
use simulator::temporal::{TemporalPlan, record_steps};
use simulator::timing::TrackerTiming;
use simulator::tissue::InsertionRecord;

/// Targets across the workspace, in robot coordinates (mm): the built-in
/// targets that are reachable.
pub const TARGETS: [(u32, [f64; 3]); 4] = [
    (1, [-40.0, 0.0, 50.0]),   // t 10, θ 0, L 56.6
    (2, [-30.0, 8.0, 45.0]),   // t 14, θ −14.9°, L 43.9
    (3, [-50.0, -15.0, 70.0]), // t 17.8, θ 16.7°, L 73.8
    (4, [-25.0, 0.0, 55.0]),   // t 30, θ 0, L 35.4
];

const MS: u64 = 1_000_000;

/// The robot of `config`'s plant, and the calibration of it every flight
/// registers with (from a synthetic calibration recording).
pub(crate) fn calibrated_robot(config: &SimulatedConfig) -> (SyntheticRobot, Calibration) {
    let mut rng = StdRng::seed_from_u64(config.plant.seed);
    let robot = SyntheticRobot::random(&mut rng, config.plant.markers, ExitAngle::SEED);
    let rec = record_calibration(
        &robot,
        &CalibrationRecordingSpec::default(),
        &mut StdRng::seed_from_u64(99),
    );
    let sweeps: Vec<&[_]> = rec.sweeps.iter().map(Vec::as_slice).collect();
    let cal = calibrate(&sweeps, &rec.needle, &CalibrationOptions::default())
        .expect("the synthetic recording calibrates");
    (robot, cal)
}

/// The drives' transmissions as temporal calibration measures them on
/// `config`'s plant, from the recording `guidance run` makes before a run
/// (`transmission_recording`: 40 s of the robot stepping, tracked at 10 Hz
/// with acquisition stamps), registered with the flights' calibration and
/// fitted by `registration`'s temporal calibration.
pub fn measured_transmissions(config: &SimulatedConfig) -> [Option<Transmission>; 3] {
    let (robot, cal) = calibrated_robot(config);
    let scanner = transmission_recording();
    let schedule = scanner
        .flags(config.plant.encoder_rate_hz)
        .schedule(MAX_ENCODER_RATE_HZ)
        .expect("valid tracker flags");
    let plan = TemporalPlan::steps(schedule, scanner.stamps, temporal_recording_s(scanner.rate));
    let workspace = *config
        .robot()
        .expect("a configuration RobotConfig accepted describes a robot")
        .workspace();
    let recording = record_steps(
        Simulation::new(robot, config.plant),
        &workspace,
        &plan,
        &mut StdRng::seed_from_u64(7),
    )
    .expect("the plant has encoders");
    let mut registrar = Registrar::new(&cal, config.registration);
    let (tracked, _) = tracked_joints(&mut registrar, &recording.feed).expect("4 markers");
    let estimate = estimate_delay(&tracked, &recording.encoders, &DelaySearch::default())
        .expect("a recording with steps times");
    transmissions_by_joint(&estimate.transmissions).expect("one transmission a joint")
}

/// One flight over the targets.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Flight {
    /// The servo.
    pub mode: ServoMode,
    /// Tracking samples per second.
    pub rate_hz: f64,
    /// Each sample delivered this late (ms) …
    pub latency_ms: u64,
    /// … ± this (ms).
    pub jitter_ms: u64,
    /// Seed of the tracker's noise (the robot is always the default plant's).
    pub noise_seed: u64,
    /// The drives' calibrated transmissions the controller is given, by
    /// joint (none: it measures every place's bias afresh).
    pub transmissions: [Option<Transmission>; 3],
}

/// How each target went: the controller's result and the plant's truth.
pub type Outcome = Vec<(TargetResult, TargetTruth)>;

/// Flies every target with the default robot (plant errors, encoders at
/// 1 kHz, servo settings), for at most 120 s of simulated time.
pub fn fly(flight: &Flight) -> Outcome {
    fly_with(flight, &SimulatedConfig::defaults())
}

/// [`fly`] with the plant and servo of `config` (a robot configuration
/// file's contents): to try servo settings before a run of the processes.
pub fn fly_with(flight: &Flight, config: &SimulatedConfig) -> Outcome {
    fly_targets(flight, config, &TARGETS)
}

/// [`fly_with`] over `targets` (id, robot coordinates in mm) instead of the
/// built-in ones.
pub fn fly_targets(
    flight: &Flight,
    config: &SimulatedConfig,
    targets: &[(u32, [f64; 3])],
) -> Outcome {
    fly_plan(flight, config, targets, None).0
}

/// The feed process killed and restarted during a flight: a new simulated
/// robot at its home pose, with no command until the controller sends one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FeedRestart {
    /// The feed dies this long (ms) after the controller first commands …
    pub after_ms: u64,
    /// … this target.
    pub target_id: u32,
    /// The new feed's encoders read from this long (ms) after the death …
    pub encoders_back_ms: u64,
    /// … and its tracker acquires from this long after it (registration
    /// takes longer to deliver a pose than the encoders take to arrive).
    pub tracking_back_ms: u64,
}

/// [`fly_with`] with the feed restarted as `restart` says.
pub fn fly_restarting(flight: &Flight, config: &SimulatedConfig, restart: FeedRestart) -> Outcome {
    fly_plan(flight, config, &TARGETS, Some(restart)).0
}

/// A flight with the needle in tissue (`config.needle`): each target's
/// outcome, and each insertion into tissue with the target it was made for.
pub struct NeedleFlight {
    /// As [`fly_with`] gives it, the truth against the displaced target.
    pub outcome: Outcome,
    /// Every insertion in order, with the id of the target being reached.
    pub insertions: Vec<(u32, InsertionRecord)>,
}

/// [`fly_with`] over the built-in targets with `config`'s `[needle]`: the
/// tissue's draws follow the flight's noise seed.
pub fn fly_needle(flight: &Flight, config: &SimulatedConfig) -> NeedleFlight {
    let (outcome, insertions) = fly_plan(flight, config, &TARGETS, None);
    NeedleFlight {
        outcome,
        insertions,
    }
}

pub use controller::needle::STANDOFF_MM;

/// The built-in targets as a straight strategy that aligns out of tissue
/// flies them: for each, a retract where the needle is (after the first),
/// an align to its translation and rotation with the tip [`STANDOFF_MM`]
/// short of the tissue, then the insertion to it. The retract and align
/// are targets of their own (ids 100 + id and 200 + id); the insertion
/// keeps the target's id. Retracts and insertions move the insertion
/// alone. The insertion joint's travel is opened down to `park_mm` for it.
pub fn fly_needle_straight(flight: &Flight, config: &SimulatedConfig) -> NeedleFlight {
    fly_needle_aimed(flight, config, &Aim::Straight)
}

/// Where an approach that aligns out of tissue aims the needle.
#[derive(Debug, Clone, PartialEq)]
pub enum Aim {
    /// At the target, as a straight line.
    Straight,
    /// Where a model's mean bend and push put the bent tip on the target
    /// (`robot_model::needle::aim`), once, with no correction. The model
    /// may differ from the plant's tissue: the test of a model that is
    /// wrong.
    Bent(robot_model::NeedleConfig),
}

/// [`fly_needle_straight`], aimed as `aim` says. The plant judges each
/// insertion at its target, wherever the needle was aimed.
pub fn fly_needle_aimed(flight: &Flight, config: &SimulatedConfig, aim: &Aim) -> NeedleFlight {
    let (opened, standoff) = opened_to_standoff(config);
    let exit = opened.robot().expect("opened limits").exit_angle();
    let mut plan: Vec<(u32, [f64; 3])> = Vec::new();
    let mut previous: Option<Joints> = None;
    let at = |q: &Joints, insertion_mm: f64| {
        let tip = forward(&Joints { insertion_mm, ..*q }, exit);
        [tip.x, tip.y, tip.z]
    };
    for &(id, p) in &TARGETS {
        let target = Point3::from(p);
        let q = match aim {
            Aim::Straight => inverse(&target, exit).expect("off the axis"),
            Aim::Bent(model) => {
                robot_model::needle::aim(&target, exit, model, &model.mean_profile(), true)
                    .expect("reachable")
            }
        };
        if let Some(before) = previous {
            plan.push((100 + id, at(&before, standoff)));
        }
        plan.push((200 + id, at(&q, standoff)));
        plan.push((id, at(&q, q.insertion_mm)));
        previous = Some(q);
    }
    let judged = |id: u32| TARGETS.iter().find(|(t, _)| *t == id).map(|(_, p)| *p);
    // Retracts and insertions move the insertion alone: the needle is in
    // tissue for them.
    let mut insert_only = InsertOnly(
        plan.iter()
            .map(|(id, _)| *id)
            .filter(|id| *id < 200)
            .collect(),
    );
    let (outcome, insertions) =
        fly_plan_judged(flight, &opened, &plan, &judged, None, &mut insert_only);
    NeedleFlight {
        outcome: outcome.into_iter().filter(|(r, _)| r.id < 100).collect(),
        insertions,
    }
}

/// `config` with the insertion joint's travel opened down to `park_mm`
/// (`RobotConfig::with_needle_travel`), and the standoff out of tissue the
/// needle aligns at (mm of insertion). `config` must have `[needle]`.
pub(crate) fn opened_to_standoff(config: &SimulatedConfig) -> (SimulatedConfig, f64) {
    let needle = config.needle.as_ref().expect("[needle]");
    let standoff = needle.standoff_insertion_mm();
    let opened = config
        .with_needle_travel()
        .expect("a configuration RobotConfig accepted");
    (opened, standoff)
}

/// The plant of a flight: the configuration's, with its needle in tissue
/// where `[needle]` is given.
fn plant(robot: &SyntheticRobot, config: &SimulatedConfig, seed: u64) -> Simulation {
    let sim = Simulation::new(robot.clone(), config.plant);
    match config.needle.clone() {
        Some(needle) => sim.with_needle(needle, seed),
        None => sim,
    }
}

fn fly_plan(
    flight: &Flight,
    config: &SimulatedConfig,
    targets: &[(u32, [f64; 3])],
    restart: Option<FeedRestart>,
) -> (Outcome, Vec<(u32, InsertionRecord)>) {
    fly_plan_judged(
        flight,
        config,
        targets,
        &|_| None,
        restart,
        &mut NoNavigator,
    )
}

/// What a navigator driving a flight sees each millisecond: the time, the
/// controller (to read and to give targets), the encoders, and the tip
/// readings delivered this step, in the calibration's robot frame.
pub struct NavigatorView<'a> {
    /// Simulated time (ns).
    pub now_ns: u64,
    /// The controller, to read its results and hand it targets.
    pub controller: &'a mut Controller,
    /// The encoders' reading now.
    pub encoders: Joints,
    /// Tip readings delivered now (robot frame, as the calibration maps them).
    pub tips: &'a [Point3<f64>],
    /// Targets seen on confirmation images delivered now (robot frame, as
    /// registration maps them).
    pub images: &'a [Point3<f64>],
}

/// Drives a flight's targets beyond the list it began with: called every
/// millisecond, before the flight looks whether the controller is done.
pub trait Navigator {
    /// One millisecond's look.
    fn step(&mut self, view: NavigatorView<'_>);
}

/// Marks its targets insert-only ([`Controller::insert_only`]) at the
/// first step.
struct InsertOnly(Vec<u32>);

impl Navigator for InsertOnly {
    fn step(&mut self, view: NavigatorView<'_>) {
        for id in self.0.drain(..) {
            view.controller.insert_only(id);
        }
    }
}

/// A flight of a fixed target list.
struct NoNavigator;

impl Navigator for NoNavigator {
    fn step(&mut self, _: NavigatorView<'_>) {}
}

/// [`fly_plan`], the plant judging a target at `judged_at(id)` (robot
/// coordinates in mm) where it gives one instead of where the controller
/// was sent (an aim that is not the target), and `navigator` driving the
/// targets as it goes.
pub(crate) fn fly_plan_judged(
    flight: &Flight,
    config: &SimulatedConfig,
    targets: &[(u32, [f64; 3])],
    judged_at: &dyn Fn(u32) -> Option<[f64; 3]>,
    restart: Option<FeedRestart>,
    navigator: &mut dyn Navigator,
) -> (Outcome, Vec<(u32, InsertionRecord)>) {
    let (robot, cal) = calibrated_robot(config);
    let estimator = PoseEstimator::new(&cal, config.registration);
    let mut sim = plant(&robot, config, flight.noise_seed);
    // The target each insertion into tissue was made for, in order.
    let mut insertion_targets: Vec<u32> = Vec::new();
    let mut tips: Vec<Point3<f64>> = Vec::new();
    let mut images: Vec<Point3<f64>> = Vec::new();
    let mut rng = StdRng::seed_from_u64(flight.noise_seed);
    // Targets are given in robot coordinates and mapped with the *true* pose,
    // so the true error includes the calibration's own error.
    let specs: Vec<TargetSpec> = targets
        .iter()
        .map(|&(id, p)| {
            let scanner_mm = robot.scanner_from_robot * Point3::from(p);
            TargetSpec {
                id,
                robot_mm: cal.robot_from_scanner() * scanner_mm,
                scanner_mm,
            }
        })
        .collect();
    let options = Options {
        mode: flight.mode,
        tracking_delay_ns: 0,
        transmissions: flight.transmissions,
        faults: config.faults,
        // Simulated time asks no publisher: what `--encoders` says is not read.
        ..Options::default()
    };
    let robot_model = config
        .robot()
        .expect("a configuration RobotConfig accepted describes a robot");
    // The fault rules as the drives' backends run them, on the readings
    // before the controller sees them: a flight must trip none.
    let bounds = FaultBounds::new(&options.faults, &config.servo);
    let mut watch = ReadingWatch::new(bounds);
    // The drives through the transmissions the controller is given, as a
    // drive host given them puts them.
    let joint_space = JointSpace::new(flight.transmissions);
    let mut marks = ReadingMarks::through(joint_space);
    let mut controller = Controller::new(robot_model, config.servo, options, specs);
    let tracker = |start_ns: u64| {
        TrackerTiming::new(
            start_ns,
            (1e9 / flight.rate_hz) as u64,
            flight.latency_ms * MS,
            flight.jitter_ms * MS,
            None,
        )
    };
    let mut timing = tracker(0);
    let mut card = Scorecard::new(config.servo.on_target_mm);
    let mut target: Option<(u32, Point3<f64>)> = None;
    // When the feed dies, once the restart's target has been commanded.
    let mut died_ns: Option<u64> = None;
    let mut restarted = false;
    for now in (1..120_000u64).map(|ms| ms * MS) {
        if let Some((r, died)) = restart.zip(died_ns).filter(|(_, d)| now >= *d) {
            if !restarted {
                restarted = true;
                sim = plant(&robot, config, flight.noise_seed);
                (watch, marks) = (
                    ReadingWatch::new(bounds),
                    ReadingMarks::through(joint_space),
                );
                timing = tracker(died + r.tracking_back_ms * MS);
            }
            let back_ns = died + r.encoders_back_ms * MS;
            if now < back_ns {
                // Dead: nothing read or delivered; no one hears a setpoint.
                let _ = controller.step(now);
                continue;
            }
            if now == back_ns {
                // The encoders' new publisher, as the process sees it.
                controller.encoders_restarted();
            }
        }
        sim.advance(1e-3);
        if let (Some(tissue), Some((id, _))) = (sim.tissue(), target) {
            if tissue.insertions().len() > insertion_targets.len() {
                insertion_targets.push(id);
            }
        }
        let e = sim.encoders();
        // On the wire, as the plant sends it: drives that take the
        // setpoints, so the fault checks judge them as in a run.
        let mut reading = JointState::new(now / MS, now, e.to_array());
        reading.drive_flags = JointState::DRIVEN;
        watch.mark(&mut reading, &marks, now);
        controller
            .on_joint_state_wire(&reading, now)
            .expect("readings in order");
        if timing.acquisition_due(now) {
            let sample = sim.observe(now, &mut rng);
            let image = target.and_then(|(_, p)| sim.image(now, &p));
            timing.acquired(now, (sample, image), &mut rng);
        }
        tips.clear();
        images.clear();
        while let Some((sample, image)) = timing.deliver(now) {
            if let Some(tip) = sample.tip {
                tips.push(cal.robot_from_scanner() * tip);
            }
            let mut wire = sample.to_wire(sample.t_ns).expect("4 markers");
            wire.set_image_target(image);
            let pose = estimator.estimate_sample(&wire, now);
            match pose.status() {
                Some(PoseStatus::Ok) => {
                    images.extend(pose.image_target_robot());
                    let tracked = TrackedPose::from_wire(&pose);
                    controller.on_pose(&tracked, now).expect("a matched pose");
                }
                Some(status) => controller.on_refused(status, now),
                None => unreachable!("the estimator writes known codes"),
            }
        }
        if let Some(c) = controller.step(now) {
            let motors = joint_space.actuator(c.joints.to_array());
            sim.command(&Joints::from(motors));
            marks = ReadingMarks::commanded(joint_space, c.joints.to_array(), c.status);
            let scanner_mm = judged_at(c.target.id).map_or(c.target.scanner_mm, |p| {
                robot.scanner_from_robot * Point3::from(p)
            });
            target = Some((c.target.id, scanner_mm));
        }
        if let (Some(r), None, Some((id, _))) = (restart, died_ns, target) {
            if id == r.target_id {
                died_ns = Some(now + r.after_ms * MS);
            }
        }
        if let Some((id, p)) = target {
            card.record(id, sim.score_target(id, &p, now as f64 / 1e9), now);
        }
        navigator.step(NavigatorView {
            now_ns: now,
            controller: &mut controller,
            encoders: e,
            tips: &tips,
            images: &images,
        });
        if controller.done() {
            break;
        }
    }
    controller.finish();
    // A result with no setpoint of its own has no truth: one that stands
    // for another's (`Controller::end_as`, a navigation's insert). Flights
    // that count their targets' outcomes catch any other.
    let outcome = controller
        .results()
        .iter()
        .filter_map(|r| card.targets().get(&r.id).map(|truth| (r.clone(), *truth)))
        .collect();
    let insertions = sim
        .tissue()
        .map(|t| insertion_targets.into_iter().zip(t.insertions()).collect())
        .unwrap_or_default();
    (outcome, insertions)
}
