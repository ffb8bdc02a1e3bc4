//! The robot's drives on a loop of their own (`--robot`): the drive host
//! over the ros2_control driver, woken by the controller's setpoints and
//! every [`ROBOT_TICK`] for the driver's readings, so neither waits on the
//! viewers' topics or the bag. What it hears from the driver and sends it
//! goes to the bridge's main loop for the bag.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Sender, SyncSender};
use std::time::Duration;

use anyhow::{Result, anyhow};
use drive_host::faults::FaultBounds;
use drive_host::readings::ReadingWatch;
use drive_host::stops::StopRecord;
use drive_host::{DriveHost, HostConfig, HostCounts};
use robot_model::ServoConfig;
use ros_bridge::frames::RosClock;
use ros_bridge::msg::{Float64MultiArray, JointState as RosJointState};
use ros_bridge::robot::{DriverCounts, DriverLink, Ros2ControlDrive};
use shared_types::clock::monotonic_ns;
use shared_types::wire::{JointSetpoint, JointState};
use transport::link::{Sink, Wait, Waker};
use transport::sequenced::drain_by_publisher;
use transport::services::{IoxLink, Services, WaitMode, stop_requested};

use crate::dds::Driver;

/// The longest a driver's reading waits to become the loop's encoder
/// reading: its readings arrive on DDS, which does not wake the loop.
const ROBOT_TICK: Duration = Duration::from_millis(1);

/// What passed between the bridge and the driver, for the bag.
pub enum Traffic {
    /// A reading, as the driver sent it.
    Reading(RosJointState),
    /// A command, as it was sent.
    Command(Float64MultiArray),
}

/// What the drive loop did, at its end.
pub struct DrivesEnd {
    /// The readings' and commands' account.
    pub driver: DriverCounts,
    /// The host's: the setpoints, the switches, the watchdog.
    pub host: HostCounts,
    /// What each hold did to the motors, by the readings.
    pub stops: Vec<StopRecord>,
    /// Readings that could not be decoded.
    pub undecodable: u64,
    /// The command topic and how many it carried.
    pub command_topic: (String, u64),
}

/// Where the loop starts from.
pub struct DrivesStart {
    pub services: Services,
    pub wait: WaitMode,
    pub driver: Driver,
    pub link: DriverLink,
    pub host: HostConfig,
    /// The drives' fault rules' bounds, each reading judged by.
    pub faults: FaultBounds,
    /// The servo's limits, its holds' braking judged by.
    pub servo: ServoConfig,
    pub clock: RosClock,
}

/// Runs the drives until `stop` (or a stop signal); says on `listening`
/// once it takes setpoints and publishes readings.
pub fn run(
    start: DrivesStart,
    stop: &Arc<AtomicBool>,
    listening: &SyncSender<()>,
    traffic: &Sender<Traffic>,
) -> Result<DrivesEnd> {
    let DrivesStart {
        services,
        wait,
        mut driver,
        link,
        host,
        faults,
        servo,
        mut clock,
    } = start;
    let mut iox = IoxLink::new(&services, "ros-bridge-drives", wait)?;
    let mut setpoints = iox.source::<JointSetpoint>(&services.setpoints())?;
    let mut encoders = iox.sink::<JointState>(&services.joint_states())?;
    let (_node, mut wake) = iox.into_waker();
    let mut host = DriveHost::new(Ros2ControlDrive::new(link, &servo), host);
    let mut watch = ReadingWatch::new(faults);
    let _ = listening.send(());
    let mut readings = Vec::new();
    let mut drained = Vec::with_capacity(transport::services::SUBSCRIBER_BUFFER);
    loop {
        let outcome = wake.wait(ROBOT_TICK)?;
        clock = crate::kept_time(clock);
        readings.clear();
        if driver.take_readings(&mut readings) {
            eprintln!(
                "ros-bridge: {}: a new writer: the driver restarted; nothing moves until a START_UP",
                driver.joint_states_topic
            );
            host.driver_restarted();
        }
        if let Some(states) = driver.take_interfaces() {
            host.drive_mut().link.on_interfaces(&states);
        }
        for reading in readings.drain(..) {
            take_reading(
                &mut host,
                &mut watch,
                &reading,
                clock,
                &mut encoders,
                &driver.joint_states_topic,
            )?;
            let _ = traffic.send(Traffic::Reading(reading));
        }
        drain_by_publisher(&mut setpoints, &mut drained, |batch, new_commander| {
            if new_commander {
                eprintln!(
                    "ros-bridge: setpoints from a new publisher (controller restarted): its sequence starts again"
                );
                host.new_commander();
            }
            let now = monotonic_ns();
            let Ok(acted) = host.take(batch, now);
            if let Some(sp) = acted {
                host.drive_mut().acted(sp.status(), now);
            }
            Ok::<(), anyhow::Error>(())
        })?;
        let Ok(_) = host.watch(monotonic_ns());
        for command in host.drive_mut().take_commands() {
            driver.command.send(command.clone())?;
            let _ = traffic.send(Traffic::Command(command));
        }
        if outcome == Wait::Stop || stop_requested() || stop.load(Ordering::Relaxed) {
            break;
        }
    }
    Ok(DrivesEnd {
        driver: host.drive().link.counts.clone(),
        host: host.counts().clone(),
        stops: host.drive().stop_records(),
        undecodable: driver.undecodable,
        command_topic: driver.command.published(),
    })
}

/// One of the driver's readings, to the loop as an encoder reading (judged
/// by the fault rules, and marked with the fault latched and what the host
/// does to the drives: a restarted driver awaiting its START_UP, a hold
/// short; and into the stop record), or refused: the first of each reason
/// said, all counted.
fn take_reading(
    host: &mut DriveHost<Ros2ControlDrive>,
    watch: &mut ReadingWatch,
    reading: &RosJointState,
    clock: RosClock,
    encoders: &mut impl Sink<JointState>,
    topic: &str,
) -> Result<()> {
    let now = monotonic_ns();
    match host.drive_mut().link.on_joint_state(reading, clock, now) {
        Ok(mut j) => {
            if let Some(found) = watch.mark(&mut j, &host.marks(), now) {
                eprintln!(
                    "ros-bridge: drive fault: {}",
                    drive_host::faults::Detected::of(found).text()
                );
            }
            host.drive_mut().on_reading(&j);
            encoders.send(j)?;
        }
        Err(why) if host.drive().link.counts.refused.get(why.key()) == Some(&1) => {
            eprintln!("ros-bridge: {topic} reading refused: {why}");
        }
        Err(_) => {}
    }
    Ok(())
}

/// The drive loop on a thread of its own; told to stop when dropped.
pub struct DriveLoop {
    thread: Option<std::thread::JoinHandle<Result<DrivesEnd>>>,
    stop: Arc<AtomicBool>,
}

impl DriveLoop {
    /// The loop started, once it listens.
    pub fn spawn(start: DrivesStart, traffic: Sender<Traffic>) -> Result<Self> {
        let stop = Arc::new(AtomicBool::new(false));
        let (listening, listening_rx) = std::sync::mpsc::sync_channel(1);
        let thread = {
            let stop = stop.clone();
            std::thread::Builder::new()
                .name("drives".into())
                .spawn(move || run(start, &stop, &listening, &traffic))?
        };
        if listening_rx.recv().is_err() {
            // It ended before it listened: its error is the one to tell.
            return match thread.join() {
                Ok(Err(e)) => Err(e),
                _ => Err(anyhow!("the drive loop ended before it listened")),
            };
        }
        Ok(Self {
            thread: Some(thread),
            stop,
        })
    }

    /// Stops the loop and waits for its account.
    pub fn end(mut self) -> Result<DrivesEnd> {
        self.stop.store(true, Ordering::Relaxed);
        match self.thread.take().map(std::thread::JoinHandle::join) {
            Some(Ok(end)) => end,
            _ => Err(anyhow!("the drive loop panicked")),
        }
    }
}

impl Drop for DriveLoop {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

#[cfg(test)]
mod tests {
    //! The drive host's hold short on this backend: the ros2_control
    //! driver's commands and the readings the loop gets, as a drive loop
    //! that woke late (a starved thread) lives them.
    use super::*;
    use robot_model::Ros2RobotConfig;
    use ros_bridge::msg::Header;
    use shared_types::wire::SetpointStatus;

    const CLOCK: RosClock = RosClock {
        wall_minus_monotonic_ns: 1_000_000_000_000,
    };

    /// What the loop was sent.
    #[derive(Default)]
    struct Loop(Vec<JointState>);

    impl Sink<JointState> for Loop {
        fn send(&mut self, value: JointState) -> Result<usize, transport::link::LinkError> {
            self.0.push(value);
            Ok(1)
        }
        fn subscribers(&mut self) -> usize {
            1
        }
    }

    /// The driver's reading of the motors at `joints` (mm, rad, mm).
    fn reading(link: &DriverLink, joints: [f64; 3], now_ns: u64) -> RosJointState {
        let config = Ros2RobotConfig::default();
        RosJointState {
            header: Header {
                stamp: CLOCK.stamp(now_ns),
                frame_id: String::new(),
            },
            name: config.joints.iter().map(|d| d.name.clone()).collect(),
            position: link.driver_command(&joints).data,
            ..RosJointState::default()
        }
    }

    fn sp(seq: u64, status: SetpointStatus, translation_mm: f64) -> JointSetpoint {
        JointSetpoint::to_joints(seq, status, [translation_mm, 0.0, 40.0], 0)
    }

    #[test]
    fn a_hold_drained_with_motion_holds_the_driver_at_its_last_command_and_the_readings_say_so() {
        let link = DriverLink::new(Ros2RobotConfig::default());
        let to_driver = |joints: [f64; 3]| link.driver_command(&joints).data;
        let mut host = DriveHost::new(
            Ros2ControlDrive::new(link.clone(), &ServoConfig::default()),
            HostConfig {
                command_watchdog_ns: None,
                ..HostConfig::default()
            },
        );
        let mut to_loop = Loop::default();
        let mut watch = ReadingWatch::new(FaultBounds::new(
            &robot_model::FaultsConfig::default(),
            &ServoConfig::default(),
        ));
        let now = monotonic_ns();
        let at = |translation_mm| [translation_mm, 0.0, 40.0];
        take_reading(
            &mut host,
            &mut watch,
            &reading(&link, at(1.0), now),
            CLOCK,
            &mut to_loop,
            "/joint_states",
        )
        .unwrap();
        let Ok(_) = host.take(&[sp(1, SetpointStatus::Servo, 1.0)], now);
        let sent: Vec<Vec<f64>> = host.drive_mut().take_commands().map(|c| c.data).collect();
        assert_eq!(sent, [to_driver(at(1.0))]);
        // The controller's steps to 1.2 and 1.4 mm and its STOP's hold
        // reach the late loop together: the driver is held at 1.0 mm, the
        // command it took, not sent on to 1.45 mm.
        let batch = [
            sp(2, SetpointStatus::Servo, 1.2),
            sp(3, SetpointStatus::Servo, 1.4),
            sp(4, SetpointStatus::Holding, 1.45),
        ];
        let Ok(_) = host.take(&batch, now + 1);
        let sent: Vec<Vec<f64>> = host.drive_mut().take_commands().map(|c| c.data).collect();
        assert_eq!(sent, [to_driver(at(1.0))]);
        assert_eq!(host.counts().holds_short_of_untaken_motion, 1);
        // The readings the loop gets from then on say so: held short since
        // setpoint 4, at 1.0 mm, so the controller takes that for its
        // command instead of judging the drives a stall.
        take_reading(
            &mut host,
            &mut watch,
            &reading(&link, at(1.0), now + 2),
            CLOCK,
            &mut to_loop,
            "/joint_states",
        )
        .unwrap();
        let before = to_loop.0[0];
        let after = to_loop.0[1];
        assert_eq!(before.held_short(), None);
        let (seq, joints) = after.held_short().expect("marked held short");
        assert_eq!(seq, 4);
        for (held, want) in joints.iter().zip(at(1.0)) {
            assert!((held - want).abs() < 1e-9, "{joints:?}");
        }
        // A motion ends it.
        let Ok(_) = host.take(&[sp(5, SetpointStatus::Servo, 2.0)], now + 3);
        take_reading(
            &mut host,
            &mut watch,
            &reading(&link, at(1.1), now + 4),
            CLOCK,
            &mut to_loop,
            "/joint_states",
        )
        .unwrap();
        assert_eq!(to_loop.0[2].held_short(), None);
    }
}
