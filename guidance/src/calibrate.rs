//! `guidance calibrate --robot ros2`: a real robot calibrated through the
//! loop's own processes. The ROS bridge links the robot's ros2_control
//! driver (`--robot`), `tracker-feed igtl` brings the markers and the tip;
//! the launcher drives the planned motions (`registration::motion`: rotation
//! sweeps at several translations, the needle inserted at home) as
//! setpoints, files each marker sample acquired in a window (by its arrival
//! less the tracker's delay) as a sweep or needle feed file, and runs
//! `registration calibrate` on them.

use std::path::{Path, PathBuf};
use std::rc::Rc;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use formats::feed::{FeedLayout, FeedSample, FeedWriter, RecordedJoints};
use guidance::supervisor::{Binaries, Supervisor};
use registration::motion::{CalibrationMotion, MotionOptions, WindowRole};
use robot_model::RobotConfig;
use shared_types::clock::monotonic_ns;
use shared_types::wire::{JointSetpoint, JointState, MarkerSample, SetpointStatus};
use transport::link::Source;
use transport::placement::{Placement, WaitChoice};
use transport::services::{
    Events, IoxLink, IoxSource, Outbox, RemoveOnDrop, Services, WaitMode, terminating,
};

use crate::live_robot::{self, RobotKind, TrackerSource};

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
    /// The tracker's latency (ms): a sample's acquisition is its arrival
    /// less this.
    #[arg(long, value_name = "MS")]
    tracking_delay_ms: f64,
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

pub fn calibrate(args: &CalibrateArgs) -> Result<()> {
    if args.robot != RobotKind::Ros2 {
        bail!(
            "--robot sim: the simulated robot is calibrated by `guidance run`; calibrate a real one with --robot ros2"
        );
    }
    let config = RobotConfig::read_file(Some(&args.config))?;
    live_robot::check(&config, Some(&args.tracker), Some(&args.config))?;
    if !(args.tracking_delay_ms.is_finite() && (0.0..=5000.0).contains(&args.tracking_delay_ms)) {
        bail!(
            "--tracking-delay-ms {}: a tracker's delay lies in 0 … 5000 ms",
            args.tracking_delay_ms
        );
    }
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

fn record_and_calibrate(
    args: &CalibrateArgs,
    config: &RobotConfig,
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
    let recorded = (|| {
        let interrupted = || terminating(&node);
        let mut bridge = vec!["--config".to_string(), args.config.display().to_string()];
        bridge.push("--robot".into());
        if args.ros2_network {
            bridge.push("--network".into());
        }
        live_robot::start_ros_bridge(&mut children, dir, bridge, &interrupted)?;
        live_robot::start_tracker_feed(&mut children, config, &args.tracker, 1)?;
        let start = first_readings(&mut children, &mut ports, &interrupted, config)?;
        let motion = CalibrationMotion::plan(start, workspace, options)?;
        eprintln!(
            "guidance: calibrating: {} sweeps and {} needle depths, {:.0} s of motion",
            options.sweeps,
            options.depths,
            motion.duration_s()
        );
        drive(&motion, &mut ports, &node, args.tracking_delay_ms)
    })();
    children.stop_in_order(
        &["tracker-feed", "ros-bridge"],
        Duration::from_secs(5),
        || {},
    );
    let recording = recorded?;
    let files = recording.write(dir, config.tracker.markers.len())?;
    let mut calibrate = vec!["calibrate".to_string()];
    for s in &files.sweeps {
        calibrate.extend(["--sweep".into(), s.display().to_string()]);
    }
    calibrate.extend([
        "--needle".into(),
        files.needle.display().to_string(),
        "--out".into(),
        args.out.display().to_string(),
    ]);
    let summary = binaries.run_to_end("registration", &calibrate)?;
    print!("{}", String::from_utf8_lossy(&summary));
    eprintln!("guidance: calibration written to {}", args.out.display());
    Ok(())
}

struct Ports {
    setpoints: Outbox<JointSetpoint>,
    markers: IoxSource<MarkerSample>,
    joint_states: IoxSource<JointState>,
}

/// Waits for the driver's first whole reading and the tracker's first
/// sample; where the drives are.
fn first_readings(
    children: &mut Supervisor,
    ports: &mut Ports,
    interrupted: &impl Fn() -> bool,
    config: &RobotConfig,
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

/// Runs the plan: the setpoint of each moment sent, the samples filed by
/// window, and the drives checked against the plan as each window opens.
fn drive(
    motion: &CalibrationMotion,
    ports: &mut Ports,
    node: &iceoryx2::prelude::Node<Events>,
    delay_ms: f64,
) -> Result<Recording> {
    let start_ns = monotonic_ns();
    let at_s = |ns: u64| ns.saturating_sub(start_ns) as f64 * 1e-9;
    let delay_ns = (delay_ms * 1e6) as u64;
    let mut recording = Recording::default();
    let mut drives: Option<[f64; 3]> = None;
    let mut checked = 0;
    let mut seq = 0;
    let end_s = motion.duration_s() + delay_ms * 1e-3;
    while at_s(monotonic_ns()) < end_s {
        if terminating(node) {
            bail!("interrupted");
        }
        let now = monotonic_ns();
        let joints = motion.setpoint_at(at_s(now));
        seq += 1;
        ports.setpoints.send(setpoint(seq, now, joints))?;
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
            let acquired_s = at_s(sample.acquired_ns.saturating_sub(delay_ns));
            match motion.window_at(acquired_s) {
                None => recording.between_windows += 1,
                Some(w) => recording.file(
                    FeedSample::from_wire(&sample),
                    w.role,
                    motion.setpoint_at(acquired_s),
                ),
            }
        }
        std::thread::sleep(SETPOINT_PERIOD);
    }
    Ok(recording)
}

fn setpoint(seq: u64, now_ns: u64, joints: [f64; 3]) -> JointSetpoint {
    JointSetpoint::to_joints(seq, SetpointStatus::Servo, joints, now_ns)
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
            let file = std::fs::File::create(path)
                .with_context(|| format!("cannot write {}", path.display()))?;
            let mut w = FeedWriter::new(std::io::BufWriter::new(file), layout)?;
            for s in samples {
                w.write(s)?;
            }
            w.finish()?;
            Ok(())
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
