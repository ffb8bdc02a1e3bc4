//! The processes of needle-bridge, by name: what a process's stats say it
//! is, and what the launcher starts, waits for and reports on. One enum, so
//! a name compared or spelled wrong fails to build.

use serde::{Deserialize, Serialize};

/// A needle-bridge process (its stats' `process`, its child's name).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Process {
    /// The marker samples' publisher, and the simulated robot's or the
    /// recorded feed's drives.
    TrackerFeed,
    /// `tracker-feed record`: a feed written to a file.
    TrackerFeedRecorder,
    /// Markers to the robot's pose.
    Registration,
    /// Targets to joint setpoints.
    Controller,
    /// The OpenIGTLink server (3D Slicer, a navigation).
    IgtlBridge,
    /// The ROS 2 view, and a ros2_control robot's driver.
    RosBridge,
    /// The launcher (`guidance`), which starts and watches the others.
    Guidance,
    /// The benchmark's raw iceoryx2 echo.
    RawEcho,
    /// The benchmark's monitor stage.
    Monitor,
    /// The benchmark's echo stage.
    Echo,
}

impl Process {
    /// The processes of a guidance run, in the order they start.
    pub const GUIDANCE: [Process; 5] = [
        Process::TrackerFeed,
        Process::Registration,
        Process::Controller,
        Process::IgtlBridge,
        Process::RosBridge,
    ];

    /// Its name, as its stats and the logs spell it.
    pub const fn name(self) -> &'static str {
        match self {
            Process::TrackerFeed => "tracker-feed",
            Process::TrackerFeedRecorder => "tracker-feed-recorder",
            Process::Registration => "registration",
            Process::Controller => "controller",
            Process::IgtlBridge => "igtl-bridge",
            Process::RosBridge => "ros-bridge",
            Process::Guidance => "guidance",
            Process::RawEcho => "raw-echo",
            Process::Monitor => "monitor",
            Process::Echo => "echo",
        }
    }
}

impl std::fmt::Display for Process {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_process_is_written_and_read_by_its_name() {
        for p in [
            Process::TrackerFeed,
            Process::TrackerFeedRecorder,
            Process::Registration,
            Process::Controller,
            Process::IgtlBridge,
            Process::RosBridge,
            Process::Guidance,
            Process::RawEcho,
            Process::Monitor,
            Process::Echo,
        ] {
            let json = serde_json::to_string(&p).unwrap();
            assert_eq!(json, format!("\"{}\"", p.name()));
            assert_eq!(serde_json::from_str::<Process>(&json).unwrap(), p);
        }
        assert!(serde_json::from_str::<Process>("\"controler\"").is_err());
    }
}
