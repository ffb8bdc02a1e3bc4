//! A real robot through its ros2_control driver (`ros-bridge --robot`):
//! the driver's `/joint_states` (a `joint_state_broadcaster`) become the
//! loop's encoder readings, and the controller's setpoints become the
//! driver's position command (a `forward_command_controller`'s
//! std_msgs/Float64MultiArray), both through the `[ros2]` mapping of names,
//! signs and offsets.
//!
//! The readings are stamped with the driver's own stamp (its acquisition,
//! as ROS time) where that is plausible on this host's clock: not in the
//! future and not older than [`MAX_STAMP_AGE_NS`]. Otherwise, a driver on
//! another host with its clock off, they are stamped on arrival and
//! counted so.

use drive_host::Drive;
use drive_host::stops::{Present, StopRecord, StopWatch, in_degrees};
use robot_model::{Ros2RobotConfig, ServoConfig};
use shared_types::wire::{JointState, SetpointStatus};

use crate::frames::RosClock;
use crate::msg::{self, Float64MultiArray};

/// Two readings further apart than this tell no speed (ns): the motors'
/// place and speed as a hold arrives are then the last reading's, still.
const READINGS_FOR_SPEED_NS: u64 = 50_000_000;

/// A driver's stamp older than this at arrival is not believed (ns).
pub const MAX_STAMP_AGE_NS: u64 = 1_000_000_000;
/// Nor one more than this ahead of this host's clock (ns).
pub const MAX_STAMP_LEAD_NS: u64 = 5_000_000;

/// Why a driver's reading did not become an encoder reading.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReadingRefused {
    /// It names none of the configured joints, or none with a finite position.
    #[error("names none of the joints {expected:?} with a finite position (it names {named:?})")]
    NoJoint {
        /// The configured driver names.
        expected: Vec<String>,
        /// The names it carries.
        named: Vec<String>,
    },
    /// Its names and positions differ in number.
    #[error("{names} names against {positions} positions")]
    Mismatched {
        /// How many names.
        names: usize,
        /// How many positions.
        positions: usize,
    },
}

impl ReadingRefused {
    /// The reason's key in the stats.
    pub fn key(&self) -> &'static str {
        match self {
            ReadingRefused::NoJoint { .. } => "no_configured_joint",
            ReadingRefused::Mismatched { .. } => "names_and_positions_differ",
        }
    }
}

pub use shared_types::figures::DriverCounts;

/// The mapping between the driver and the loop, and its account.
#[derive(Debug, Clone)]
pub struct DriverLink {
    config: Ros2RobotConfig,
    seq: u64,
    /// The last complete reading, ours (mm, rad, mm): where the motors
    /// are, as far as the driver has said.
    last_joints: Option<[f64; 3]>,
    /// Which of our joints the driver last said is at its limit switch.
    at_limit: [bool; 3],
    /// The account so far.
    pub counts: DriverCounts,
}

impl DriverLink {
    /// A link through this (checked) mapping.
    pub fn new(config: Ros2RobotConfig) -> Self {
        Self {
            config,
            seq: 0,
            last_joints: None,
            at_limit: [false; 3],
            counts: DriverCounts::default(),
        }
    }

    /// What the driver's state interfaces say of its limits
    /// (`[ros2] limit_interface`): a joint whose interface reads 0.5 or
    /// more is at its limit switch until one reads less. A joint the
    /// message does not name keeps what was said of it.
    pub fn on_interfaces(&mut self, states: &msg::DynamicJointState) {
        let Some(limit) = &self.config.limit_interface else {
            return;
        };
        for driver in &self.config.joints {
            let value = states
                .joint_names
                .iter()
                .position(|n| *n == driver.name)
                .and_then(|k| states.interface_values.get(k))
                .and_then(|v| {
                    let k = v.interface_names.iter().position(|n| n == limit)?;
                    v.values.get(k).copied()
                })
                .filter(|v| v.is_finite());
            if let Some(v) = value {
                self.at_limit[driver.joint.index()] = v >= 0.5;
            }
        }
    }

    /// The driver's reading as an encoder reading of the loop, arrived at
    /// `now_ns` (monotonic); refused, and counted, if it carries none of
    /// the joints.
    pub fn on_joint_state(
        &mut self,
        reading: &msg::JointState,
        clock: RosClock,
        now_ns: u64,
    ) -> Result<JointState, ReadingRefused> {
        self.counts.received += 1;
        let refused = |counts: &mut DriverCounts, why: ReadingRefused| {
            *counts.refused.entry(why.key().into()).or_default() += 1;
            Err(why)
        };
        if reading.name.len() != reading.position.len() {
            let why = ReadingRefused::Mismatched {
                names: reading.name.len(),
                positions: reading.position.len(),
            };
            return refused(&mut self.counts, why);
        }
        let mut joints = [0.0; 3];
        let mut known_mask = 0;
        for driver in &self.config.joints {
            let i = driver.joint.index();
            let value = reading
                .name
                .iter()
                .position(|n| *n == driver.name)
                .map(|k| reading.position[k])
                .filter(|v| v.is_finite());
            if let Some(v) = value {
                joints[i] = driver.from_driver(v);
                known_mask |= 1 << i;
            }
        }
        if known_mask == 0 {
            let why = ReadingRefused::NoJoint {
                expected: self.config.joints.iter().map(|j| j.name.clone()).collect(),
                named: reading.name.clone(),
            };
            return refused(&mut self.counts, why);
        }
        let stamped = clock.monotonic_ns(&reading.header.stamp);
        let plausible = stamped <= now_ns + MAX_STAMP_LEAD_NS
            && now_ns.saturating_sub(stamped) <= MAX_STAMP_AGE_NS;
        let acquired_ns = if plausible {
            stamped.min(now_ns)
        } else {
            self.counts.stamped_on_arrival += 1;
            now_ns
        };
        if known_mask != JointState::ALL_KNOWN {
            self.counts.partial += 1;
        } else {
            self.last_joints = Some(joints);
        }
        self.seq += 1;
        self.counts.published += 1;
        Ok(JointState {
            source_t_ns: acquired_ns,
            known_mask,
            drive_flags: (0..3)
                .filter(|&j| self.at_limit[j])
                .fold(JointState::DRIVEN, |f, j| f | JointState::limit_flag(j)),
            ..JointState::new(self.seq, acquired_ns, joints)
        })
    }

    /// Ours (mm, rad, mm) as the driver's command, in its joints' order.
    pub fn driver_command(&self, joints: &[f64; 3]) -> Float64MultiArray {
        Float64MultiArray {
            layout: msg::MultiArrayLayout::default(),
            data: self
                .config
                .joints
                .iter()
                .map(|d| d.to_driver(joints[d.joint.index()]))
                .collect(),
        }
    }
}

/// A ros2_control driver as the drive host drives it: each command goes
/// into an outbox that the process publishes on the driver's command topic.
/// A forward command controller has no switch of its own, so off is a
/// command to stand where the driver last read the motors (nothing, before
/// a complete reading), and on lets the commands flow again.
///
/// It keeps each hold's stop record from the driver's readings, as the
/// plant keeps its own from its truth: the motors' place and speed as the
/// hold was written (the last reading carried forward at the speed of the
/// last two), then every reading until a motion follows.
#[derive(Debug, Clone)]
pub struct Ros2ControlDrive {
    /// The mapping of names, signs and offsets, and the readings' account.
    pub link: DriverLink,
    outbox: Vec<Float64MultiArray>,
    /// The last two complete readings (acquired ns; mm, °, mm), newest last.
    trail: [Option<(u64, [f64; 3])>; 2],
    stops: StopWatch,
}

impl Ros2ControlDrive {
    /// The drive behind `link`, nothing sent yet, its holds judged at the
    /// servo's hardest braking.
    pub fn new(link: DriverLink, servo: &ServoConfig) -> Self {
        Self {
            link,
            outbox: Vec::new(),
            trail: [None; 2],
            stops: StopWatch::for_servo(servo),
        }
    }

    /// The commands to publish, oldest first.
    pub fn take_commands(&mut self) -> std::vec::Drain<'_, Float64MultiArray> {
        self.outbox.drain(..)
    }

    fn send(&mut self, joints: &[f64; 3]) {
        self.outbox.push(self.link.driver_command(joints));
        self.link.counts.commands_sent += 1;
    }

    /// A reading the loop took: a complete one is where the motors are
    /// (its encoders, before the transmissions).
    pub fn on_reading(&mut self, reading: &JointState) {
        if reading.known_mask != JointState::ALL_KNOWN {
            return;
        }
        let motors = in_degrees(reading.actuator_joints);
        self.trail = [self.trail[1], Some((reading.acquired_ns, motors))];
        self.stops.see(motors, None);
    }

    /// The host acted on a setpoint of `status` at `now_ns`: a hold begins
    /// a stop record (none before the first complete reading: nothing says
    /// where the motors are), a motion ends it.
    pub fn acted(&mut self, status: Option<SetpointStatus>, now_ns: u64) {
        let [before, Some(last)] = self.trail else {
            self.stops.released();
            return;
        };
        self.stops.acted(status, now_ns as f64 / 1e9, || {
            present(before, last, now_ns)
        });
    }

    /// Each hold's record (its `at_s` on this host's monotonic clock).
    pub fn stop_records(&self) -> Vec<StopRecord> {
        self.stops.records()
    }
}

/// The motors at `now_ns` by the last complete reading, carried forward at
/// the speed of it and the one `before`, when they are close enough to
/// tell one; else where the last put them, at a speed not known.
fn present(before: Option<(u64, [f64; 3])>, last: (u64, [f64; 3]), now_ns: u64) -> Present {
    let (t1, x1) = last;
    match before {
        Some((t0, x0))
            if t1 > t0
                && t1 - t0 <= READINGS_FOR_SPEED_NS
                && now_ns.saturating_sub(t1) <= READINGS_FOR_SPEED_NS =>
        {
            let dt_s = (t1 - t0) as f64 / 1e9;
            let ahead_s = now_ns.saturating_sub(t1) as f64 / 1e9;
            let speed: [f64; 3] = std::array::from_fn(|j| (x1[j] - x0[j]) / dt_s);
            Present {
                motors: std::array::from_fn(|j| x1[j] + speed[j] * ahead_s),
                carried_forward: true,
                speed: Some(speed),
                joints: None,
            }
        }
        _ => Present {
            motors: x1,
            carried_forward: false,
            speed: None,
            joints: None,
        },
    }
}

impl Drive for Ros2ControlDrive {
    type Error = std::convert::Infallible;

    fn hold(&mut self, _now_ns: u64) -> Result<(), Self::Error> {
        if let Some(here) = self.link.last_joints {
            self.send(&here);
        }
        Ok(())
    }

    fn write(&mut self, joints: [f64; 3], _now_ns: u64) -> Result<(), Self::Error> {
        self.send(&joints);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::Header;
    use robot_model::{DriverJoint, Joint};

    fn mapping() -> Ros2RobotConfig {
        let joint = |name: &str, joint, sign, offset_m_or_rad| DriverJoint {
            name: name.into(),
            joint,
            sign,
            offset_m_or_rad,
        };
        Ros2RobotConfig {
            joints: vec![
                joint("feed", Joint::Insertion, 1.0, 0.0),
                joint("slide", Joint::Translation, -1.0, 0.01),
                joint("turn", Joint::Rotation, 1.0, 0.0),
            ],
            ..Ros2RobotConfig::default()
        }
    }

    const CLOCK: RosClock = RosClock {
        wall_minus_monotonic_ns: 1_000_000_000_000,
    };

    fn reading(stamp_mono_ns: u64, names: &[&str], positions: &[f64]) -> msg::JointState {
        msg::JointState {
            header: Header {
                stamp: CLOCK.stamp(stamp_mono_ns),
                frame_id: String::new(),
            },
            name: names.iter().map(|s| s.to_string()).collect(),
            position: positions.to_vec(),
            ..msg::JointState::default()
        }
    }

    #[test]
    fn a_reading_maps_names_signs_and_offsets_and_keeps_its_stamp() {
        let mut link = DriverLink::new(mapping());
        let now = 50_000_000_000;
        let r = reading(
            now - 2_000_000,
            &["turn", "slide", "feed", "other"],
            &[0.1, 0.0, 0.05, 9.0],
        );
        let j = link.on_joint_state(&r, CLOCK, now).expect("reading");
        assert_eq!(j.known_mask, JointState::ALL_KNOWN);
        assert!((j.joints[0] - 10.0).abs() < 1e-9, "{:?}", j.joints);
        assert!((j.joints[1] - 0.1).abs() < 1e-12);
        assert!((j.joints[2] - 50.0).abs() < 1e-9);
        assert_eq!(j.acquired_ns, now - 2_000_000);
        assert_eq!(j.drive_flags, JointState::DRIVEN);
        // The command goes back in the driver's order and units.
        let c = link.driver_command(&j.joints);
        assert!(
            (c.data[0] - 0.05).abs() < 1e-12
                && c.data[1].abs() < 1e-12
                && (c.data[2] - 0.1).abs() < 1e-12
        );
    }

    #[test]
    fn a_limit_interface_flags_its_joint_until_it_reads_off() {
        let states = |value: f64| msg::DynamicJointState {
            joint_names: vec!["feed".into(), "turn".into()],
            interface_values: vec![
                msg::InterfaceValue {
                    interface_names: vec!["position".into(), "limit".into()],
                    values: vec![0.05, value],
                },
                msg::InterfaceValue {
                    interface_names: vec!["position".into()],
                    values: vec![0.1],
                },
            ],
            ..msg::DynamicJointState::default()
        };
        let now = 50_000_000_000;
        let r = reading(now, &["turn", "slide", "feed"], &[0.1, 0.0, 0.05]);
        // Without `limit_interface` the driver says nothing of its limits.
        let mut silent = DriverLink::new(mapping());
        silent.on_interfaces(&states(1.0));
        let j = silent.on_joint_state(&r, CLOCK, now).unwrap();
        assert_eq!(j.drive_flags, JointState::DRIVEN);
        let mut link = DriverLink::new(Ros2RobotConfig {
            limit_interface: Some("limit".into()),
            ..mapping()
        });
        link.on_interfaces(&states(1.0));
        let j = link.on_joint_state(&r, CLOCK, now).unwrap();
        assert!(
            j.limit_tripped(Joint::Insertion.index()),
            "{:b}",
            j.drive_flags
        );
        assert!(!j.limit_tripped(Joint::Rotation.index()));
        link.on_interfaces(&states(0.0));
        let j = link.on_joint_state(&r, CLOCK, now).unwrap();
        assert_eq!(j.drive_flags, JointState::DRIVEN);
    }

    #[test]
    fn an_implausible_stamp_is_replaced_by_arrival_and_bad_readings_are_counted() {
        let mut link = DriverLink::new(mapping());
        let now = 50_000_000_000;
        let j = link
            .on_joint_state(&reading(now + 1_000_000_000, &["turn"], &[0.2]), CLOCK, now)
            .expect("partial reading");
        assert_eq!((j.acquired_ns, j.known_mask), (now, 0b010));
        let e = link
            .on_joint_state(&reading(now, &["x"], &[1.0]), CLOCK, now)
            .unwrap_err();
        assert!(e.to_string().contains("\"feed\""), "{e}");
        let e = link
            .on_joint_state(&reading(now, &["turn"], &[]), CLOCK, now)
            .unwrap_err();
        assert_eq!(e.key(), "names_and_positions_differ");
        assert!(
            link.on_joint_state(&reading(now, &["turn"], &[f64::NAN]), CLOCK, now)
                .is_err()
        );
        let c = &link.counts;
        assert_eq!(
            (c.received, c.published, c.partial, c.stamped_on_arrival),
            (4, 1, 1, 1)
        );
        assert_eq!(c.refused["no_configured_joint"], 2);
        assert_eq!(c.refused["names_and_positions_differ"], 1);
    }

    #[test]
    fn through_the_host_emergency_stops_where_the_driver_read_the_motors_and_sends_nothing_until_drives_on()
     {
        use drive_host::{DriveHost, HostConfig};
        use shared_types::wire::{JointSetpoint, SetpointStatus};
        let mut host = DriveHost::new(
            Ros2ControlDrive::new(DriverLink::new(mapping()), &ServoConfig::default()),
            HostConfig {
                command_watchdog_ns: Some(1_000_000_000),
                ..HostConfig::default()
            },
        );
        let now = 50_000_000_000;
        let mut seq = 0;
        let mut setpoint = |status: SetpointStatus, t: f64| {
            seq += 1;
            JointSetpoint::to_joints(seq, status, [t, 0.0, 40.0], now)
        };
        host.drive_mut()
            .link
            .on_joint_state(
                &reading(now, &["feed", "slide", "turn"], &[0.04, -0.01, 0.0]),
                CLOCK,
                now,
            )
            .expect("reading");
        let batch = [
            setpoint(SetpointStatus::Servo, 5.0),
            setpoint(SetpointStatus::Servo, 6.0),
        ];
        host.take(&batch, now).unwrap();
        let sent: Vec<_> = host.drive_mut().take_commands().collect();
        assert_eq!(sent.len(), 1, "the newest alone");
        assert!((sent[0].data[1] - (0.01 - 0.006)).abs() < 1e-12);
        // Off: the last reading (translation 20 mm), once.
        let off = [
            setpoint(SetpointStatus::DrivesOff, 7.0),
            setpoint(SetpointStatus::DrivesOff, 7.0),
            setpoint(SetpointStatus::Servo, 8.0),
        ];
        host.take(&off, now).unwrap();
        let sent: Vec<_> = host.drive_mut().take_commands().collect();
        assert_eq!(sent.len(), 1, "{sent:?}");
        assert!((sent[0].data[1] - (0.01 - 0.020)).abs() < 1e-12, "{sent:?}");
        let on = [
            setpoint(SetpointStatus::DrivesOn, 9.0),
            setpoint(SetpointStatus::Servo, 9.5),
        ];
        host.take(&on, now).unwrap();
        let sent: Vec<_> = host.drive_mut().take_commands().collect();
        assert_eq!(sent.len(), 1);
        assert!((sent[0].data[1] - (0.01 - 0.0095)).abs() < 1e-12);
        // The watchdog holds a motion the controller abandoned where the
        // driver last read the motors.
        assert!(host.watch(now + 1_000_000_000).unwrap());
        let sent: Vec<_> = host.drive_mut().take_commands().collect();
        assert!((sent[0].data[1] - (0.01 - 0.020)).abs() < 1e-12, "{sent:?}");
        assert_eq!(host.drive().link.counts.commands_sent, 4);
        let c = host.counts();
        assert_eq!(c.setpoints.total(), 7);
        assert_eq!(c.setpoints.rejected["drives_off"], 2);
    }

    /// A hold's record from the readings: the motors' place carried forward
    /// from the last reading at the speed of the last two, how far they went
    /// on, braking at the servo's limit; nothing before the first reading.
    #[test]
    fn a_hold_is_recorded_from_the_readings_where_the_motors_were_as_it_was_written() {
        const MS: u64 = 1_000_000;
        let mut drive = Ros2ControlDrive::new(DriverLink::new(mapping()), &ServoConfig::default());
        drive.acted(Some(SetpointStatus::Holding), 0);
        assert!(drive.stop_records().is_empty(), "no reading, no record");
        let at = |ms: u64, insertion_mm: f64| JointState {
            drive_flags: JointState::DRIVEN,
            ..JointState::new(ms, ms * MS, [10.0, 0.0, insertion_mm])
        };
        // The insertion at 20 mm/s, read every 5 ms; the hold 2 ms after
        // the last reading, at 40.14 mm.
        drive.on_reading(&at(100, 40.0));
        drive.on_reading(&at(105, 40.1));
        drive.acted(Some(SetpointStatus::Holding), 107 * MS);
        for (ms, x) in [(110, 40.3), (115, 40.4), (120, 40.4)] {
            drive.on_reading(&at(ms, x));
        }
        drive.acted(Some(SetpointStatus::Servo), 125 * MS);
        drive.on_reading(&at(130, 45.0));
        let records = drive.stop_records();
        assert_eq!(records.len(), 1, "{records:?}");
        let r = records[0];
        assert!((r.motor_speed.unwrap()[2] - 20.0).abs() < 1e-9, "{r:?}");
        let a = ServoConfig::default().max_decel_mm_s2;
        assert!(
            (r.braking.unwrap()[2] - 400.0 / (2.0 * a)).abs() < 1e-12,
            "{r:?}"
        );
        assert!((r.motor_travel[2] - 0.26).abs() < 1e-9, "{r:?}");
        assert_eq!(r.motor_back, [0.0; 3]);
        assert_eq!((r.joint_travel, r.joint_back), (None, None));
    }

    /// The ros2_control robot test's case, in simulated time: a first-order
    /// motor (20 ms) following a command at 12 mm/s, read every 5 ms, each
    /// reading 1 ms in flight; the STOP written 0.5 ms after a reading was
    /// acquired, before it arrived, holds the motor at the last command,
    /// which reaches it 1 ms later. That reading lies 0.006 mm behind the
    /// place carried forward to the hold (the robot test's records showed
    /// 0.0044–0.0072 mm "back"), yet the motor never turned.
    #[test]
    fn a_reading_in_flight_as_the_hold_was_written_is_not_a_motion_back() {
        const MS: u64 = 1_000_000;
        const STEP_NS: u64 = 100_000;
        let (tau_s, speed) = (0.02, 12.0);
        let servo = ServoConfig {
            max_decel_mm_s2: 400.0,
            ..ServoConfig::default()
        };
        let mut drive = Ros2ControlDrive::new(DriverLink::new(mapping()), &servo);
        let (mut command, mut motor) = (40.0, 40.0 - speed * tau_s);
        let mut hold: Option<(u64, f64)> = None; // (reaches the motor, joint)
        let mut in_flight = std::collections::VecDeque::new();
        let mut least_ahead = f64::INFINITY;
        for tick in 0..3_000u64 {
            let now = tick * STEP_NS;
            let dt_s = STEP_NS as f64 / 1e9;
            match hold {
                Some((reaches, held)) if now >= reaches => command = held,
                Some(_) => {}
                None => command += speed * dt_s,
            }
            motor += (command - motor) * (1.0 - (-dt_s / tau_s).exp());
            least_ahead = least_ahead.min(command - motor);
            if now % (5 * MS) == 0 {
                in_flight.push_back(JointState {
                    drive_flags: JointState::DRIVEN,
                    ..JointState::new(tick, now, [10.0, 0.0, motor])
                });
            }
            while in_flight.front().is_some_and(|r| r.acquired_ns + MS <= now) {
                drive.on_reading(&in_flight.pop_front().expect("a reading"));
            }
            if now == 45 * MS + MS / 2 {
                hold = Some((now + MS, command));
                drive.acted(Some(SetpointStatus::Holding), now);
            }
        }
        assert!(least_ahead >= 0.0, "the motor passed its command");
        let r = drive.stop_records()[0];
        assert!((r.motor_speed.unwrap()[2] - speed).abs() < 0.01, "{r:?}");
        assert_eq!(r.motor_back, [0.0; 3], "{r:?}");
        assert!(r.motor_travel[2] <= r.braking.unwrap()[2] + 0.1, "{r:?}");
    }
}
