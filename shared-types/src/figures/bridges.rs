//! The registration's, the two bridges' and the recorder's figures.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::feed::{HostCounts, StopRecord};
use crate::stats::{SampleCounts, WaitStats};

/// The registration's figures.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RegistrationFigures {
    /// Spells in which the markers went stale.
    pub stale_spells: u64,
    /// The markers' stale time (ms).
    pub stale_after_ms: f64,
    /// New marker publishers (a restarted feed).
    pub source_restarts: u64,
    /// Spells of refused marker frames it reported.
    pub refusal_spells: u64,
    /// Its loop's CPU time from its first sample (ns).
    pub cpu_ns: u64,
    /// What its waits did.
    pub wait: WaitStats,
}

/// How far the navigation's command port reaches, and who may command on
/// it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Exposure {
    /// Loopback: only this host reaches it.
    ThisHost,
    /// TLS 1.3 with client certificates, wherever it listens: only a
    /// certificate of the client CA connects, and only an operator's
    /// commands.
    Authenticated,
    /// Other hosts reach it, unauthenticated: `--insecure-network` given.
    InsecureNetwork,
}

/// The OpenIGTLink bridge's figures.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct IgtlBridgeFigures {
    /// The address its (control or only) port listens on.
    pub listen: String,
    /// The viewers' port's address, where it has one.
    pub viewers_listen: Option<String>,
    /// The viewers' port's clients, where it has one.
    pub viewer_clients: Option<ClientFigures>,
    /// What became of the controller's setpoints.
    pub setpoints: SampleCounts,
    /// Messages sent, by device name.
    pub messages_sent: BTreeMap<String, u64>,
    /// The (control or only) port's clients.
    pub clients: ClientFigures,
    /// The navigation side: sessions, commands, refusals.
    pub navigation: NavigationFigures,
    /// How far the command port reached, with control on.
    pub control_exposure: Option<Exposure>,
    /// The whole process's CPU time, threads and all (ns): what the
    /// bridge costs the host.
    pub cpu_ns: u64,
}

/// One OpenIGTLink port's clients.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ClientFigures {
    /// Clients accepted.
    pub accepted: u64,
    /// Whether the port spoke TLS.
    pub tls: bool,
    /// Clients authenticated, by role (`operator`, `viewer`).
    pub authenticated: BTreeMap<String, u64>,
    /// Clients closed, by reason (`stalled`, `idle`, `bridge_stopped`, …).
    pub closed: BTreeMap<String, u64>,
    /// Messages received, by type.
    pub received: BTreeMap<String, u64>,
    /// Clients connected as the bridge stopped.
    pub connected: u64,
    /// Clients that spoke header version 2 to it.
    pub upgraded_to_version_2: u64,
    /// The header version the port was forced to (`--igtl-version`).
    pub forced_version: Option<u16>,
}

/// The navigation side of the OpenIGTLink bridge.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct NavigationFigures {
    /// Whether clients could drive the robot (`--control`).
    pub control: bool,
    /// The sessions (a client taking control), the first ones kept.
    pub sessions: Vec<SessionFigures>,
    /// Sessions past those kept.
    pub sessions_dropped: u64,
    /// Commands refused (control off, not the controlling client, …).
    pub commands_refused: u64,
    /// Of those, sent with a viewer's certificate.
    pub commands_refused_viewer: u64,
    /// Commands passed to the controller, by kind.
    pub commands_to_controller: BTreeMap<String, u64>,
    /// Whether EMERGENCY had the drives off as the bridge stopped.
    pub drives_off_at_exit: bool,
    /// The hop its commands' latency is under.
    pub hop: String,
}

/// One navigation session (a client in control), as the workflow lived it.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SessionFigures {
    /// The client (its address).
    pub client: String,
    /// The ProstateBRP dialect spoken (`2021`, `2013`).
    pub dialect: Option<String>,
    /// Messages taken, by kind (`CMD`, `CLB`, `TGT`, `poll`, `POINT`, …).
    pub received: BTreeMap<String, u64>,
    /// Phases entered, in order, by the protocol's names (`START_UP`, …).
    pub phases: Vec<String>,
    /// Transitions refused.
    pub denied: u64,
    /// Targets accepted (reachable, calibrated, in the right phase).
    pub targets_accepted: u64,
    /// Targets refused (out of reach, not ready, not finite).
    pub targets_refused: u64,
    /// Motions that ended on target.
    pub motions_converged: u64,
    /// Motions that ended without converging (timed out, stopped, replaced).
    pub motions_not_converged: u64,
    /// What happened, one line each (the first ones).
    pub log: Vec<String>,
    /// Lines not kept.
    pub log_dropped: u64,
}

/// The ROS 2 bridge's figures.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RosBridgeFigures {
    /// What became of the poses it showed.
    pub poses: SampleCounts,
    /// Messages published, by topic.
    pub topics: BTreeMap<String, u64>,
    /// The bag it recorded, with `--bag`.
    pub bag: Option<BagFigures>,
    /// A ros2_control robot's driver, with `--robot`.
    pub driver: Option<DriverFigures>,
    /// The commands taken from ROS, with control on.
    pub control: Option<RosControlFigures>,
    /// The whole process's CPU time, threads and all (ns).
    pub cpu_ns: u64,
}

/// A bag the ROS 2 bridge recorded.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct BagFigures {
    /// Its file.
    pub file: String,
    /// Messages written, by topic; none where it could not be completed.
    pub messages: Option<BTreeMap<String, u64>>,
    /// Why it stopped recording, if it did.
    pub failure: Option<String>,
}

/// What the drive loop did with a ros2_control robot's driver.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct DriverFigures {
    /// The readings' and commands' account.
    pub counts: DriverCounts,
    /// The drive host's: the setpoints, the switches, the watchdog.
    pub host: HostCounts,
    /// What each hold did to the motors, by the readings.
    pub stops: Vec<StopRecord>,
    /// Readings that could not be decoded.
    pub undecodable: u64,
}

/// What became of the driver's readings and of the commands.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct DriverCounts {
    /// Readings taken from DDS.
    pub received: u64,
    /// Readings published to the loop as encoder readings.
    pub published: u64,
    /// Of those, missing one or two of the joints.
    pub partial: u64,
    /// Of those, stamped on arrival (the driver's stamp implausible).
    pub stamped_on_arrival: u64,
    /// Readings refused, by reason.
    pub refused: BTreeMap<String, u64>,
    /// Commands sent to the driver.
    pub commands_sent: u64,
}

/// The commands the ROS 2 bridge took from ROS.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RosControlFigures {
    /// Messages acted on.
    pub accepted: u64,
    /// Messages refused, by reason.
    pub refused: BTreeMap<String, u64>,
}

/// `tracker-feed record`'s figures (its markers are its `consumed`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RecorderFigures {
    /// What became of the joint states, where it recorded them.
    pub joint_states: Option<SampleCounts>,
}
