//! `guidance calibrate --robot ros2`: a real robot calibrated through the
//! loop's own processes. The ROS bridge links the robot's ros2_control
//! driver (`--robot`), `tracker-feed igtl` brings the markers and the tip;
//! the launcher drives the planned motions as setpoints and records what
//! the tracker and the encoders saw:
//!
//! - the spatial motions (`registration::motion`: rotation sweeps at several
//!   translations, the needle inserted at home), each marker sample filed
//!   by its acquisition (its arrival less the tracker's delay) as a sweep
//!   or needle feed file, for `registration calibrate`;
//! - then every joint stepping about the workspace's middle
//!   (`simulator::temporal::Steps`, the motion the simulated robot's
//!   temporal calibration records), for `registration temporal-calibrate`:
//!   the tracker's delay and each drive's transmission.
//!
//! The two fits need each other (the sweeps are filed by the delay, the
//! steps are read through the calibration), so they take turns on the one
//! recording until the delay no longer moves. The calibration file holds
//! the delay and the transmissions (`timing`); `guidance run` takes both
//! from it.

use shared_types::process::Process;
use std::path::{Path, PathBuf};
use std::rc::Rc;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use formats::calibration::Calibration;
use formats::feed::{FeedLayout, FeedSample, RecordedJoints, write_feed_file};
use formats::joints::{JointRow, write_joints_file};
use guidance::calibration_step::{command, temporal_args};
use guidance::supervisor::{Binaries, Supervisor};
use rand::SeedableRng;
use registration::motion::{CalibrationMotion, MotionOptions, WindowRole};
use registration::temporal::DelayEstimate;
use shared_types::clock::monotonic_ns;
use shared_types::wire::{JointSetpoint, JointState, MarkerSample, SetpointStatus};
use simulator::SimulatedConfig;
use simulator::temporal::Steps;
use transport::link::Source;
use transport::placement::{Placement, WaitChoice};
use transport::services::{
    Events, IoxLink, IoxSource, Outbox, RemoveOnDrop, Services, WaitMode, terminating,
};

use crate::live_robot::{self, Backend, RobotKind, TrackerSource};

#[derive(clap::Args)]
pub struct CalibrateArgs {
    /// The robot to calibrate: `ros2`, a real robot through its ros2_control
    /// driver (`[ros2]` in --config). The simulated robot is calibrated by
    /// `guidance run` itself.
    #[arg(long, value_enum)]
    robot: RobotKind,
    /// The markers and the needle tip: `igtl:HOST:PORT`, an OpenIGTLink
    /// tracker server, the tools named by `[tracker]` in --config.
    #[arg(long, value_name = "igtl:HOST:PORT")]
    tracker: TrackerSource,
    /// Robot configuration (TOML): `[ros2]`, `[tracker]`, the limits and
    /// the servo's speeds the motions keep to.
    #[arg(long)]
    config: PathBuf,
    /// Where to write the calibration (JSON, as `registration calibrate
    /// --out` writes it).
    #[arg(long)]
    out: PathBuf,
    /// The tracker's latency (ms), when it is not measured (`--steps-s
    /// 0`): a sample's acquisition is its arrival less this.
    #[arg(long, value_name = "MS")]
    tracking_delay_ms: Option<f64>,
    /// How long every joint steps, after the spatial motions, for the
    /// tracker's delay and the drives' transmissions (s); 0: neither is
    /// measured, and --tracking-delay-ms says the delay.
    #[arg(long, value_name = "S", default_value_t = 40.0)]
    steps_s: f64,
    /// The largest step from the workspace's middle (mm for translation
    /// and insertion, ° for rotation); smaller where the range is. The
    /// wider the steps, the better the scales, and with them the offsets
    /// (at the encoders' zero, far from where the steps are).
    #[arg(long, value_name = "MM_OR_DEG", default_value_t = 20.0)]
    step_size: f64,
    /// Seeds the steps' random places and times.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Rotation sweeps, spread over the translation range.
    #[arg(long, default_value_t = 3)]
    sweeps: usize,
    /// Needle depths read at home, spread over the insertion range.
    #[arg(long, default_value_t = 5)]
    depths: usize,
    /// The arc each sweep turns through, centred on home (°); the robot
    /// must be free to turn through it. Default: the workspace's rotation
    /// range. A wider arc fits the axis better (docs/design.md §11).
    #[arg(long, value_name = "DEG")]
    arc_deg: Option<f64>,
    /// How fast a sweep turns (°/s).
    #[arg(long, default_value_t = 10.0)]
    sweep_deg_s: f64,
    /// The share of the servo's speed limits the moves use.
    #[arg(long, default_value_t = 0.5)]
    speed_share: f64,
    /// Rest after each move before its samples count (s).
    #[arg(long, default_value_t = 0.5)]
    settle_s: f64,
    /// How long each needle depth is held and its tip readings recorded (s).
    #[arg(long, default_value_t = 1.0)]
    needle_hold_s: f64,
    /// Let DDS use every network interface (a driver on another host).
    #[arg(long)]
    ros2_network: bool,
    /// Service prefix (default: one unique to this calibration).
    #[arg(long)]
    prefix: Option<String>,
    /// Keep the recordings and logs here (default: a temporary directory,
    /// removed after a calibration that worked).
    #[arg(long)]
    run_dir: Option<PathBuf>,
}

/// How far a drive may stand from the plan when a window opens: further,
/// the robot is not following (mm; the same number in degrees for rotation).
const FOLLOWING_TOLERANCE: f64 = 2.0;
/// How often the setpoint is sent while the plan runs.
const SETPOINT_PERIOD: Duration = Duration::from_millis(10);
/// How long samples are still taken after the spatial motion ends, for
/// those acquired in its last window and not yet arrived (s), beyond a
/// delay given.
const ARRIVAL_TAIL_S: f64 = 1.0;
/// The shortest and longest rest at each step's place (s): as the
/// simulated robot's.
const STEP_DWELL_S: [f64; 2] = [0.3, 0.9];
/// The rest at the steps' centre before they begin (s).
const STEP_SETTLE_S: f64 = 1.0;
/// The fits take turns until the delay moves less than this (ms)…
const DELAY_SETTLED_MS: f64 = 0.5;
/// … or this many times.
const MAX_ROUNDS: usize = 4;

pub fn calibrate(args: &CalibrateArgs) -> Result<()> {
    if args.robot != RobotKind::Ros2 {
        bail!(
            "--robot sim: the simulated robot is calibrated by `guidance run`; calibrate a real one with --robot ros2"
        );
    }
    check_timing_flags(args)?;
    let config = SimulatedConfig::read(Some(&args.config))?;
    live_robot::check(&config, Some(&args.tracker), Some(&args.config))?;
    let options = MotionOptions {
        sweeps: args.sweeps,
        depths: args.depths,
        arc_rad: args.arc_deg.map(f64::to_radians),
        max_speed_mm_s: config.servo.max_speed_mm_s,
        max_speed_deg_s: config.servo.max_speed_deg_s,
        speed_share: args.speed_share,
        sweep_deg_s: args.sweep_deg_s,
        settle_s: args.settle_s,
        needle_hold_s: args.needle_hold_s,
    };
    let workspace = *config.with_needle_travel()?.robot()?.workspace();
    // The plan is checked before anything starts; it is made again from
    // where the drives are.
    CalibrationMotion::plan(
        [0.0, 0.0, workspace.insertion_mm.lo()],
        &workspace,
        &options,
    )?;
    let prefix = format!(
        "nb-cal-{}-{}",
        std::process::id(),
        monotonic_ns() % 1_000_000
    );
    let dir = args
        .run_dir
        .clone()
        .unwrap_or_else(|| std::env::temp_dir().join(format!("needle-bridge-{prefix}")));
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let services = Services::new(&prefix);
    let _cleanup = RemoveOnDrop(services.clone());
    let outcome = record_and_calibrate(args, &config, &services, &dir, &workspace, &options);
    if args.run_dir.is_none() && outcome.is_ok() {
        let _ = std::fs::remove_dir_all(&dir);
    } else {
        eprintln!("guidance: recordings and logs in {}", dir.display());
    }
    outcome
}

/// The tracker's delay is measured by the steps or given, never both.
fn check_timing_flags(args: &CalibrateArgs) -> Result<()> {
    if !(args.steps_s.is_finite() && args.steps_s >= 0.0) {
        bail!("--steps-s {}: expected a time ≥ 0 s", args.steps_s);
    }
    if !(args.step_size.is_finite() && args.step_size > 0.0) {
        bail!("--step-size {}: expected a size > 0", args.step_size);
    }
    match args.tracking_delay_ms {
        Some(ms) if args.steps_s > 0.0 => bail!(
            "--tracking-delay-ms {ms}: the steps measure the tracker's delay; give it only with --steps-s 0"
        ),
        None if args.steps_s == 0.0 => {
            bail!("--steps-s 0 measures no delay: give the tracker's with --tracking-delay-ms")
        }
        Some(ms) if !(ms.is_finite() && (0.0..=5000.0).contains(&ms)) => {
            bail!("--tracking-delay-ms {ms}: a tracker's delay lies in 0 … 5000 ms")
        }
        _ => {}
    }
    Ok(())
}

fn record_and_calibrate(
    args: &CalibrateArgs,
    config: &SimulatedConfig,
    services: &Services,
    dir: &Path,
    workspace: &robot_model::Workspace,
    options: &MotionOptions,
) -> Result<()> {
    let binaries = Binaries::beside_this_executable()?;
    let node = Rc::new(services.node("guidance")?);
    let link = IoxLink::on(node.clone(), WaitMode::Block);
    let mut ports = Ports {
        setpoints: Outbox::open(&node, &services.setpoints())?,
        seq: 0,
        markers: link.polled(&services.markers())?,
        joint_states: link.polled(&services.joint_states())?,
    };
    let mut children = Supervisor::new(
        binaries.clone(),
        dir,
        services.prefix(),
        WaitChoice::Block,
        Placement::None,
    );
    let recorded = (|| -> Result<(Swept, Option<Stepped>)> {
        let interrupted = || terminating(&node);
        let robot = Backend::Ros2Control {
            tracker: Some(&args.tracker),
        };
        // A robot being calibrated: no calibration yet, the drives behind
        // the bridge; the rest as the bridge's defaults have it.
        let defaults: ros_bridge::args::BridgeArgs = transport::command_line::parsed(&["--robot"])?;
        let bridge = ros_bridge::args::BridgeArgs {
            config: Some(args.config.clone()),
            robot: robot.drives_behind_ros_bridge(),
            network: args.ros2_network,
            ..defaults
        };
        live_robot::start_ros_bridge(&mut children, dir, bridge, &interrupted)?;
        robot.start_feed(&mut children, config, None, None, 1)?;
        let start = first_readings(&mut children, &mut ports, &interrupted, config)?;
        let motion = CalibrationMotion::plan(start, workspace, options)?;
        eprintln!(
            "guidance: calibrating: {} sweeps and {} needle depths, {:.0} s of motion",
            options.sweeps,
            options.depths,
            motion.duration_s()
        );
        let tail_s = ARRIVAL_TAIL_S + args.tracking_delay_ms.unwrap_or(0.0) * 1e-3;
        let swept = drive(motion, &mut ports, &node, tail_s)?;
        let stepped = if args.steps_s > 0.0 {
            let speed = [
                options.max_speed_mm_s * options.speed_share,
                (options.max_speed_deg_s * options.speed_share).to_radians(),
                options.max_speed_mm_s * options.speed_share,
            ];
            let steps =
                Steps::about_the_middle(workspace, [args.step_size; 3], STEP_DWELL_S, Some(speed))
                    .starting_at(swept.last_setpoint, STEP_SETTLE_S);
            eprintln!(
                "guidance: stepping every joint for {:.0} s: the tracker's delay and the drives' transmissions",
                args.steps_s
            );
            Some(step(steps, args, &mut ports, &node)?)
        } else {
            None
        };
        Ok((swept, stepped))
    })();
    children.stop_in_order(
        &[Process::TrackerFeed, Process::RosBridge],
        Duration::from_secs(5),
        || {},
    );
    let (swept, stepped) = recorded?;
    let markers = config.tracker.markers.len();
    let stepped = stepped.map(|s| s.write(dir, markers)).transpose()?;
    fit(args, &binaries, (dir, markers), &swept, stepped.as_ref())?;
    eprintln!("guidance: calibration written to {}", args.out.display());
    Ok(())
}

struct Ports {
    setpoints: Outbox<JointSetpoint>,
    /// The last setpoint's sequence number.
    seq: u64,
    markers: IoxSource<MarkerSample>,
    joint_states: IoxSource<JointState>,
}

/// Waits for the driver's first whole reading and the tracker's first
/// sample; where the drives are.
fn first_readings(
    children: &mut Supervisor,
    ports: &mut Ports,
    interrupted: &impl Fn() -> bool,
    config: &SimulatedConfig,
) -> Result<[f64; 3]> {
    let mut drives = None;
    let mut tracked = false;
    children
        .wait_until(
            &format!(
                "the robot's joint states (on {}) and the tracker's first marker sample",
                config.ros2.joint_states_topic
            ),
            live_robot::START_UP_TIMEOUT,
            interrupted,
            || {
                while let Some(j) = ports
                    .joint_states
                    .try_receive()
                    .map_err(|e| e.to_string())?
                {
                    if j.known_mask == JointState::ALL_KNOWN {
                        drives = Some(j.joints);
                    }
                }
                while ports
                    .markers
                    .try_receive()
                    .map_err(|e| e.to_string())?
                    .is_some()
                {
                    tracked = true;
                }
                Ok(drives.is_some() && tracked && ports.setpoints.subscribers() > 0)
            },
        )
        .context("start-up")?;
    Ok(drives.unwrap_or_default())
}

/// The recorded samples, by window, and those that fell in none (the
/// robot moving between windows): every sample taken is one or the other.
#[derive(Default)]
struct Recording {
    sweeps: Vec<Vec<FeedSample>>,
    needle: Vec<FeedSample>,
    between_windows: u64,
}

/// The feed files written.
struct Files {
    sweeps: Vec<PathBuf>,
    needle: PathBuf,
}

/// The spatial motion as the tracker saw it: every marker sample taken,
/// stamped on arrival, against the motion's start.
struct Swept {
    motion: CalibrationMotion,
    start_ns: u64,
    samples: Vec<MarkerSample>,
    /// Where the motion ended: the steps start there.
    last_setpoint: [f64; 3],
}

impl Swept {
    /// Each sample filed by the window it was acquired in, `delay_ms`
    /// before its arrival, with the joints the plan commanded then.
    fn file(&self, delay_ms: f64) -> Recording {
        let delay_ns = (delay_ms.max(0.0) * 1e6) as u64;
        let mut recording = Recording::default();
        for sample in &self.samples {
            let acquired_s = sample
                .acquired_ns
                .saturating_sub(delay_ns)
                .saturating_sub(self.start_ns) as f64
                * 1e-9;
            match self.motion.window_at(acquired_s) {
                None => recording.between_windows += 1,
                Some(w) => recording.file(
                    FeedSample::from_wire(sample),
                    w.role,
                    self.motion.setpoint_at(acquired_s),
                ),
            }
        }
        recording
    }
}

/// Runs the plan, and `tail_s` beyond it: the setpoint of each moment
/// sent, every marker sample kept, and the drives checked against the plan
/// as each window opens.
fn drive(
    motion: CalibrationMotion,
    ports: &mut Ports,
    node: &iceoryx2::prelude::Node<Events>,
    tail_s: f64,
) -> Result<Swept> {
    let start_ns = monotonic_ns();
    let at_s = |ns: u64| ns.saturating_sub(start_ns) as f64 * 1e-9;
    let mut samples = Vec::new();
    let mut drives: Option<[f64; 3]> = None;
    let mut checked = 0;
    let end_s = motion.duration_s() + tail_s;
    while at_s(monotonic_ns()) < end_s {
        if terminating(node) {
            bail!("interrupted");
        }
        let now = monotonic_ns();
        ports.send(motion.setpoint_at(at_s(now)), now)?;
        while let Some(j) = ports.joint_states.try_receive()? {
            if j.known_mask == JointState::ALL_KNOWN {
                drives = Some(j.joints);
            }
        }
        // A window opens on a robot where the plan put it.
        if let Some(w) = motion
            .windows
            .get(checked)
            .filter(|w| at_s(now) >= w.start_s)
        {
            let planned = motion.setpoint_at(w.start_s);
            let off = drives.map(|d| {
                (0..3)
                    .map(|j| {
                        (d[j] - planned[j]).abs()
                            * if j == 1 {
                                180.0 / std::f64::consts::PI
                            } else {
                                1.0
                            }
                    })
                    .fold(0.0, f64::max)
            });
            match off {
                Some(off) if off <= FOLLOWING_TOLERANCE => checked += 1,
                _ => bail!(
                    "the robot is not following: at {:.1} s of the plan its drives read {:?}, the plan {:?} (mm, rad, mm)",
                    w.start_s,
                    drives,
                    planned
                ),
            }
        }
        while let Some(sample) = ports.markers.try_receive()? {
            samples.push(sample);
        }
        std::thread::sleep(SETPOINT_PERIOD);
    }
    let last_setpoint = motion.setpoint_at(motion.duration_s());
    Ok(Swept {
        motion,
        start_ns,
        samples,
        last_setpoint,
    })
}

/// The steps as the tracker and the encoders saw them, on one clock: the
/// marker samples stamped on arrival, the readings by the driver's stamps.
struct Stepped {
    feed: Vec<FeedSample>,
    encoders: Vec<JointRow>,
}

/// The steps' files for `registration temporal-calibrate`.
struct SteppedFiles {
    feed: PathBuf,
    joints: PathBuf,
}

/// The spatial and temporal fits in turns on the recording, until the
/// delay the sweeps are filed by is the one the steps measure; the
/// calibration, with the steps' timing, written to `--out`.
fn fit(
    args: &CalibrateArgs,
    binaries: &Binaries,
    (dir, markers): (&Path, usize),
    swept: &Swept,
    stepped: Option<&SteppedFiles>,
) -> Result<()> {
    let mut delay_ms = args.tracking_delay_ms.unwrap_or(0.0);
    let spatial = dir.join("calibration-spatial.json");
    let mut round = 0;
    let (summary, estimate) = loop {
        round += 1;
        let files = swept.file(delay_ms).write(dir, markers)?;
        let summary =
            binaries.run_to_end(Process::Registration, &files.calibrate_args(&spatial)?)?;
        let Some(stepped) = stepped else {
            break (summary, None);
        };
        let estimate = stepped.estimate(binaries, &spatial, args.config.as_path())?;
        eprintln!(
            "guidance: round {round}: the sweeps filed {delay_ms:.1} ms late; the steps say {:.1} ± {:.1} ms (joint lag {:.1} ms)",
            estimate.delay_ms, estimate.delay_sigma_ms, estimate.lag_ms
        );
        let settled = (estimate.delay_ms - delay_ms).abs() < DELAY_SETTLED_MS;
        delay_ms = estimate.delay_ms;
        if settled || round == MAX_ROUNDS {
            if !settled {
                eprintln!(
                    "guidance: warning: the delay still moved after {MAX_ROUNDS} rounds; the last is kept"
                );
            }
            break (summary, Some(estimate));
        }
    };
    print!("{}", String::from_utf8_lossy(&summary));
    let mut calibration = Calibration::read_file(&spatial)?;
    if let Some(estimate) = estimate {
        for t in &estimate.transmissions {
            eprintln!(
                "guidance: {}",
                registration::temporal::describe_transmission(t, None)
            );
        }
        calibration.timing = Some(estimate.timing());
    }
    std::fs::write(&args.out, calibration.to_json())
        .with_context(|| format!("cannot write {}", args.out.display()))?;
    Ok(())
}

/// Runs `steps` for `--steps-s` after their way to the centre, keeping
/// every marker sample and encoder reading.
fn step(
    mut steps: Steps,
    args: &CalibrateArgs,
    ports: &mut Ports,
    node: &iceoryx2::prelude::Node<Events>,
) -> Result<Stepped> {
    let mut rng = rand::rngs::StdRng::seed_from_u64(args.seed);
    let start_ns = monotonic_ns();
    let end_ns = start_ns + steps.first_step_ns() + (args.steps_s * 1e9) as u64;
    let mut stepped = Stepped {
        feed: Vec::new(),
        encoders: Vec::new(),
    };
    while monotonic_ns() < end_ns {
        if terminating(node) {
            bail!("interrupted");
        }
        let now = monotonic_ns();
        ports.send(steps.setpoint_at(now - start_ns, &mut rng), now)?;
        while let Some(j) = ports.joint_states.try_receive()? {
            stepped.encoders.push(JointRow::from_wire(&j));
        }
        while let Some(wire) = ports.markers.try_receive()? {
            // On the encoders' clock: a live tracker's own stamps are on its.
            let mut sample = FeedSample::from_wire(&wire);
            sample.t_ns = wire.acquired_ns;
            stepped.feed.push(sample);
        }
        std::thread::sleep(SETPOINT_PERIOD);
    }
    Ok(stepped)
}

impl Recording {
    /// Files `sample` under `role`, with the joints the plan commanded
    /// when it was acquired.
    fn file(&mut self, mut sample: FeedSample, role: WindowRole, commanded: [f64; 3]) {
        match role {
            WindowRole::Sweep {
                index,
                translation_mm,
            } => {
                if self.sweeps.len() <= index {
                    self.sweeps.resize_with(index + 1, Vec::new);
                }
                sample.tip = None;
                sample.joints = RecordedJoints {
                    translation_mm: Some(translation_mm),
                    rotation_rad: Some(commanded[1]),
                    insertion_mm: Some(commanded[2]),
                };
                self.sweeps[index].push(sample);
            }
            WindowRole::Needle { insertion_mm } => {
                sample.joints = RecordedJoints {
                    translation_mm: Some(0.0),
                    rotation_rad: Some(0.0),
                    insertion_mm: Some(insertion_mm),
                };
                self.needle.push(sample);
            }
        }
    }

    fn write(&self, dir: &Path, markers: usize) -> Result<Files> {
        let layout = FeedLayout::new(markers)?.with_joints();
        let write = |path: &Path, samples: &[FeedSample], layout: FeedLayout| -> Result<()> {
            write_feed_file(path, layout, samples)
                .with_context(|| format!("cannot write {}", path.display()))
        };
        let mut sweeps = Vec::new();
        for (k, samples) in self.sweeps.iter().enumerate() {
            let path = dir.join(format!("sweep_{}.csv", k + 1));
            write(&path, samples, layout)?;
            eprintln!("guidance: sweep {}: {} samples", k + 1, samples.len());
            sweeps.push(path);
        }
        let needle = dir.join("needle.csv");
        write(&needle, &self.needle, layout.with_tip())?;
        let tips = self.needle.iter().filter(|s| s.tip.is_some()).count();
        eprintln!(
            "guidance: {} marker samples between windows (the robot moving), not recorded",
            self.between_windows
        );
        eprintln!(
            "guidance: needle: {} samples, {tips} with the tip seen",
            self.needle.len()
        );
        Ok(Files { sweeps, needle })
    }
}

impl Stepped {
    fn write(&self, dir: &Path, markers: usize) -> Result<SteppedFiles> {
        let layout = FeedLayout::new(markers)?.with_tip();
        let files = SteppedFiles {
            feed: dir.join("steps.csv"),
            joints: dir.join("steps-joints.csv"),
        };
        write_feed_file(&files.feed, layout, &self.feed)
            .with_context(|| format!("cannot write {}", files.feed.display()))?;
        write_joints_file(&files.joints, &self.encoders)
            .with_context(|| format!("cannot write {}", files.joints.display()))?;
        eprintln!(
            "guidance: steps: {} marker samples, {} encoder readings",
            self.feed.len(),
            self.encoders.len()
        );
        Ok(files)
    }
}

impl SteppedFiles {
    /// `registration temporal-calibrate` on the steps, read through
    /// `calibration`.
    fn estimate(
        &self,
        binaries: &Binaries,
        calibration: &Path,
        config: &Path,
    ) -> Result<DelayEstimate> {
        let temporal = temporal_args(
            (self.feed.clone(), self.joints.clone()),
            calibration,
            Some(config),
            None,
        )?;
        let out = binaries.run_to_end(
            Process::Registration,
            &command("temporal-calibrate", &temporal)?,
        )?;
        let out: registration::outputs::TemporallyCalibrated = serde_json::from_slice(&out)
            .context("registration temporal-calibrate: unexpected output")?;
        Ok(out.estimate)
    }
}

impl Files {
    /// `registration calibrate`'s arguments for these files, its
    /// calibration written to `out`.
    fn calibrate_args(&self, out: &Path) -> Result<Vec<String>> {
        let calibrate = registration::args::CalibrateArgs {
            sweeps: self.sweeps.clone(),
            needle: self.needle.clone(),
            out: out.to_path_buf(),
            truth: None,
            plain_least_squares: false,
            json: false,
        };
        Ok(command("calibrate", &calibrate)?)
    }
}

impl Ports {
    /// Sends the servo setpoint `joints`, the next in sequence.
    fn send(&mut self, joints: [f64; 3], now_ns: u64) -> Result<()> {
        self.seq += 1;
        self.setpoints.send(JointSetpoint::to_joints(
            self.seq,
            SetpointStatus::Servo,
            joints,
            now_ns,
        ))?;
        Ok(())
    }
}
