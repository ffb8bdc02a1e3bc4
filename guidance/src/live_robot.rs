//! A real robot and a live tracker, for `guidance run` and `guidance
//! calibrate`: which robot (`--robot`), where its markers come from
//! (`--tracker igtl:HOST:PORT`), and the children that stand in for the
//! simulation (`tracker-feed igtl` with the `[tracker]` tools, `ros-bridge
//! --robot` with the `[ros2]` mapping).

use shared_types::process::Process;
use std::path::Path;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use formats::plus::MarkerSource;
use guidance::supervisor::Supervisor;
use simulator::SimulatedConfig;
use transport::command_line::flags_of;

/// How long start-up waits for each thing it waits for (the bridges, the
/// pipeline, the first samples).
pub const START_UP_TIMEOUT: Duration = Duration::from_secs(30);

/// Which robot a run drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum RobotKind {
    /// The simulated robot and scanner (`tracker-feed sim`).
    Sim,
    /// A real robot through its ros2_control driver over DDS (`[ros2]` in
    /// --config), tracked by a live tracker (--tracker).
    Ros2,
}

/// The robot a run drives, with what comes with it. What differs between
/// the simulated robot and a real one is said here, once, by what each
/// backend does; the launcher asks, and does not ask which it is.
#[derive(Debug, Clone, Copy)]
pub enum Backend<'a> {
    /// `tracker-feed sim`: the plant, its drives and its scanner in one
    /// process, timed by `scanner`, with `faults` injected.
    Simulated {
        /// The simulated scanner and encoders.
        scanner: &'a simulator::timing::ScannerArgs,
        /// The faults injected into the plant.
        faults: &'a [simulator::faults::FaultSpec],
    },
    /// A real robot through its ros2_control driver (`ros-bridge --robot`),
    /// its markers from a live tracker (`tracker-feed igtl`).
    Ros2Control {
        /// The tracker (refused at start when missing).
        tracker: Option<&'a TrackerSource>,
    },
}

impl Backend<'_> {
    /// Whether the launcher can record this robot in simulated time before
    /// the run, to calibrate it and measure its tracker's delay and
    /// transmissions. A real robot brings them in its calibration.
    pub fn records_in_simulated_time(&self) -> bool {
        matches!(self, Self::Simulated { .. })
    }

    /// Whether the drives are behind the ROS bridge (the driver's link),
    /// and so the bridge runs whatever else the run asks of it.
    pub fn drives_behind_ros_bridge(&self) -> bool {
        matches!(self, Self::Ros2Control { .. })
    }

    /// Whether the robot's drives read (the controller's `--encoders`): the
    /// simulated plant's unless its encoder rate is 0, a ros2_control
    /// robot's always. Told so, the controller waits for their readings
    /// however late their publisher starts, where on its own it would
    /// take a stream without a publisher for a robot without encoders.
    pub fn encoders_read(&self, config: &SimulatedConfig) -> bool {
        match self {
            Self::Simulated { scanner, .. } => {
                scanner.flags(config.plant.encoder_rate_hz).encoder_rate_hz > 0.0
            }
            Self::Ros2Control { .. } => true,
        }
    }

    /// How many listen to the joint states, the ROS bridge running or not:
    /// the controller and the launcher's witness, and the bridge where the
    /// feed publishes them (it publishes a real robot's itself).
    pub fn joint_state_subscribers(&self, ros_bridge: bool) -> usize {
        2 + usize::from(ros_bridge && !self.drives_behind_ros_bridge())
    }

    /// The flags only the simulated robot takes, and those a real one
    /// needs, refused by name: `given` says which of --tracker, --fault,
    /// --calibration and --tracking-delay-ms the user gave.
    pub fn check(
        &self,
        config: &SimulatedConfig,
        config_path: Option<&Path>,
        given: Given<'_>,
    ) -> Result<()> {
        match self {
            Self::Simulated { .. } if given.tracker || given.calibration.is_some() => bail!(
                "--tracker and --calibration are for --robot ros2: the simulated robot has its own scanner and is calibrated by the run"
            ),
            Self::Simulated { .. } => Ok(()),
            Self::Ros2Control { tracker } => {
                check(config, *tracker, config_path)?;
                if given.faults {
                    bail!("--fault injects into the simulated robot; --robot ros2 simulates none");
                }
                let Some(calibration) = given.calibration else {
                    bail!(
                        "--robot ros2 needs --calibration FILE: calibrate the robot first (guidance calibrate --robot ros2)"
                    );
                };
                let calibration = formats::calibration::Calibration::read_file(calibration)
                    .context("--calibration")?;
                // A live tracker's samples are stamped on arrival: the loop
                // must know how late they are.
                if !given.tracking_delay && calibration.timing.is_none() {
                    bail!(
                        "--robot ros2 needs the tracker's delay (a live tracker's samples are stamped on arrival): \
                         its calibration has none measured (`guidance calibrate --robot ros2` measures it unless --steps-s 0); \
                         give --tracking-delay-ms"
                    );
                }
                Ok(())
            }
        }
    }

    /// Starts the process that brings the markers (and for the simulated
    /// robot, the drives too), publishing once `subscribers` listen;
    /// `config_file` is the run's `--config`.
    pub fn start_feed(
        &self,
        children: &mut Supervisor,
        config: &SimulatedConfig,
        config_file: Option<&Path>,
        transmissions: Option<&Path>,
        subscribers: usize,
    ) -> Result<()> {
        match self {
            Self::Simulated { scanner, faults } => {
                let sim = tracker_feed::args::SimArgs {
                    scanner: (*scanner).clone(),
                    config: config_file.map(Path::to_path_buf),
                    duration: None,
                    wait_for_subscribers: subscribers,
                    faults: faults.to_vec(),
                    transmissions: transmissions.map(Path::to_path_buf),
                };
                children.spawn(
                    Process::TrackerFeed,
                    [vec!["sim".to_string()], flags_of(&sim)?].concat(),
                )?;
                Ok(())
            }
            Self::Ros2Control { tracker } => {
                let tracker = tracker.context("--robot ros2 needs --tracker")?;
                start_tracker_feed(children, config, tracker, subscribers)
            }
        }
    }
}

/// Which of the flags a backend is particular about the user gave.
#[derive(Debug, Clone, Copy)]
pub struct Given<'a> {
    /// --tracker.
    pub tracker: bool,
    /// --fault, any.
    pub faults: bool,
    /// --calibration.
    pub calibration: Option<&'a Path>,
    /// --tracking-delay-ms.
    pub tracking_delay: bool,
}

/// A live tracker: `igtl:HOST:PORT`, an OpenIGTLink server (a scanner's
/// tracking, or PlusServer).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TrackerSource {
    /// HOST:PORT.
    pub address: String,
}

impl std::str::FromStr for TrackerSource {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s.strip_prefix("igtl:") {
            Some(address)
                if address
                    .rsplit_once(':')
                    .is_some_and(|(h, p)| !h.is_empty() && p.parse::<u16>().is_ok()) =>
            {
                Ok(Self {
                    address: address.to_string(),
                })
            }
            _ => Err(format!(
                "`{s}`: expected igtl:HOST:PORT (an OpenIGTLink tracker server, PlusServer's port is 18944)"
            )),
        }
    }
}

/// The live robot's flags, checked against the configuration: the tracker
/// and the `[tracker]` tools it needs.
pub fn check(
    config: &SimulatedConfig,
    tracker: Option<&TrackerSource>,
    config_path: Option<&Path>,
) -> Result<()> {
    if tracker.is_none() {
        bail!(
            "--robot ros2 needs --tracker igtl:HOST:PORT: the markers come from the scanner or PlusServer"
        );
    }
    if config.tracker.markers.is_empty() {
        bail!(
            "--robot ros2: the robot configuration{} has no [tracker] markers: name the tools that are the markers (and the needle tip's)",
            config_path
                .map(|p| format!(" {}", p.display()))
                .unwrap_or_default()
        );
    }
    for m in config.tracker.markers.iter().chain(&config.tracker.tip) {
        m.parse::<MarkerSource>()
            .map_err(|e| anyhow::anyhow!("robot configuration [tracker]: {e}"))?;
    }
    Ok(())
}

/// Starts `tracker-feed igtl` on `tracker`, the `[tracker]` tools as its
/// markers and tip, publishing once `subscribers` listen.
fn start_tracker_feed(
    children: &mut Supervisor,
    config: &SimulatedConfig,
    tracker: &TrackerSource,
    subscribers: usize,
) -> Result<()> {
    let parse = |name: &String| {
        name.parse::<MarkerSource>()
            .map_err(|e| anyhow::anyhow!("[tracker] of the robot configuration: {e}"))
    };
    let defaults: tracker_feed::args::IgtlArgs =
        transport::command_line::parsed(&["--connect=-", "--markers=-"])?;
    let igtl = tracker_feed::args::IgtlArgs {
        connect: tracker.address.clone(),
        markers: config
            .tracker
            .markers
            .iter()
            .map(parse)
            .collect::<Result<_>>()?,
        tip: config.tracker.tip.as_ref().map(parse).transpose()?,
        wait_for_subscribers: subscribers,
        // How it waits for frames and reconnects: the feed's own defaults.
        ..defaults
    };
    children.spawn(
        Process::TrackerFeed,
        [vec!["igtl".to_string()], flags_of(&igtl)?].concat(),
    )?;
    Ok(())
}

/// Starts `ros-bridge` with `bridge` and waits until it is on the graph.
pub fn start_ros_bridge(
    children: &mut Supervisor,
    run_dir: &Path,
    bridge: ros_bridge::args::BridgeArgs,
    interrupted: &impl Fn() -> bool,
) -> Result<()> {
    let ready_file = run_dir.join("ros-ready");
    let _ = std::fs::remove_file(&ready_file);
    let bridge = ros_bridge::args::BridgeArgs {
        ready_file: Some(ready_file.clone()),
        ..bridge
    };
    children.spawn(Process::RosBridge, flags_of(&bridge)?)?;
    children
        .wait_until(
            "ros-bridge on the ROS 2 graph",
            START_UP_TIMEOUT,
            interrupted,
            || Ok(ready_file.exists()),
        )
        .context("the ROS bridge")?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_tracker_is_igtl_host_port() {
        let t: TrackerSource = "igtl:127.0.0.1:18944".parse().expect("tracker");
        assert_eq!(t.address, "127.0.0.1:18944");
        assert!("igtl:host".parse::<TrackerSource>().is_err());
        assert!(
            "plus:host:1"
                .parse::<TrackerSource>()
                .unwrap_err()
                .contains("igtl:HOST:PORT")
        );
        assert!("igtl::1".parse::<TrackerSource>().is_err());
    }
}
