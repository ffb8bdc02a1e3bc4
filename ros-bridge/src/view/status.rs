//! What the view says of the loop beside the robot's state:
//! `/needle_bridge/targets` and `/diagnostics`.

use nalgebra::Point3;
use shared_types::stats::SampleCounts;
use shared_types::wire::{JointState as Encoders, PoseStatus};

use super::{RosView, hop};
use crate::frames::{name, point_m};
use crate::msg::{
    DiagnosticArray, DiagnosticStatus, Header, KeyValue, Marker, MarkerArray, Pose, Vector3,
};

impl RosView {
    /// `/needle_bridge/targets` if a target started or ended since the
    /// last call.
    pub fn targets_if_changed(&mut self, now_ns: u64) -> Option<MarkerArray> {
        if !std::mem::take(&mut self.targets_changed) {
            return None;
        }
        Some(self.targets(now_ns))
    }

    /// `/needle_bridge/targets`: per target a sphere coloured by its state
    /// and its id and state as text above it, in `scanner`.
    pub fn targets(&self, now_ns: u64) -> MarkerArray {
        let header = Header {
            stamp: self.clock.stamp(now_ns),
            frame_id: name::SCANNER.into(),
        };
        let mut markers = Vec::with_capacity(2 * self.targets.len());
        for (&id, t) in &self.targets {
            let at = |lift_mm: f64| Pose {
                position: point_m(&Point3::new(
                    t.scanner_mm[0],
                    t.scanner_mm[1],
                    t.scanner_mm[2] + lift_mm,
                )),
                ..Pose::default()
            };
            let marker = |ns: &str, kind: i32, pose: Pose, size_m: f64, text: String| Marker {
                header: header.clone(),
                ns: ns.into(),
                id: id as i32,
                kind,
                action: Marker::ADD,
                pose,
                scale: Vector3 {
                    x: size_m,
                    y: size_m,
                    z: size_m,
                },
                color: t.state.color(),
                text,
                ..Marker::default()
            };
            markers.push(marker(
                "targets",
                Marker::SPHERE,
                at(0.0),
                0.003,
                String::new(),
            ));
            let text = if t.note.is_empty() {
                format!("target {id}: {}", t.state.name())
            } else {
                format!("target {id}: {} ({})", t.state.name(), t.note)
            };
            markers.push(marker(
                "target_labels",
                Marker::TEXT_VIEW_FACING,
                at(6.0),
                0.004,
                text,
            ));
        }
        MarkerArray { markers }
    }

    /// `/diagnostics` if one is due.
    /// Due every `diagnostics_every_ns`, and at once when the encoders go
    /// stale or come back: a driver that stops is told when it stops.
    pub fn diagnostics_if_due(&mut self, now_ns: u64) -> Option<DiagnosticArray> {
        let stale = self.encoders_stale(now_ns).is_some();
        if stale == self.stale_encoders_shown
            && self
                .last_diagnostics_ns
                .is_some_and(|t| now_ns.saturating_sub(t) < self.config.diagnostics_every_ns)
        {
            return None;
        }
        self.last_diagnostics_ns = Some(now_ns);
        self.stale_encoders_shown = stale;
        Some(self.diagnostics(now_ns))
    }

    /// Why the encoders are stale at `now_ns` (none since one came for
    /// the stale time), if they are; before the first, they are not yet.
    pub fn encoders_stale(&self, now_ns: u64) -> Option<String> {
        let since = now_ns.saturating_sub(self.last_reading_ns?);
        (since > self.config.encoders_stale_after_ns)
            .then(|| format!("stale: no encoder reading for {:.0} ms", since as f64 / 1e6))
    }

    /// Whether tracking is stale at `now_ns`, and why, if it is.
    pub fn tracking(&self, now_ns: u64) -> Result<(), String> {
        match self.last_usable_pose_ns {
            None => Err(match self.last_pose_status {
                None => "no pose yet".into(),
                Some(s) => format!("no usable pose yet (last: {})", s.name()),
            }),
            Some(t) if now_ns.saturating_sub(t) > self.config.stale_after_ns => Err(format!(
                "stale: no usable pose for {:.0} ms (last: {})",
                now_ns.saturating_sub(t) as f64 / 1e6,
                self.last_pose_status.map_or("none", PoseStatus::name)
            )),
            Some(_) => Ok(()),
        }
    }

    /// The loop's state: tracking, the drives, the hops, the accounting.
    pub fn diagnostics(&self, now_ns: u64) -> DiagnosticArray {
        let tracking = match self.tracking(now_ns) {
            Ok(()) => (DiagnosticStatus::OK, "tracking".to_string()),
            Err(why) if self.last_usable_pose_ns.is_none() => (DiagnosticStatus::STALE, why),
            Err(why) => (DiagnosticStatus::ERROR, why),
        };
        let drives = match (&self.drives, self.encoders_stale(now_ns)) {
            (Some(fault), _) => (DiagnosticStatus::ERROR, fault.clone()),
            (None, Some(stale)) => (DiagnosticStatus::STALE, stale),
            (None, None)
                if (0..3).any(|j| self.encoder_flags & Encoders::not_ready_flag(j) != 0) =>
            {
                (DiagnosticStatus::WARN, "a drive reports not ready".into())
            }
            (None, _) => (DiagnosticStatus::OK, "ready".into()),
        };
        let mut hops = Vec::new();
        for (hop, latency) in [
            ("markers_to_pose", &self.markers_to_pose),
            ("pose_to_setpoint", &self.pose_to_setpoint),
            (hop::ENCODERS_TO_ROS, &self.encoders_to_ros),
            (hop::POSE_TO_ROS, &self.pose_to_ros),
        ] {
            let s = latency.summary();
            hops.push(value(
                &format!("{hop} p50 us"),
                format!("{:.1}", s.p50_ns as f64 / 1e3),
            ));
            hops.push(value(
                &format!("{hop} p99 us"),
                format!("{:.1}", s.p99_ns as f64 / 1e3),
            ));
            hops.push(value(&format!("{hop} count"), s.count.to_string()));
        }
        let mut accounting = counts("joint_states", &self.joint_counts);
        accounting.extend(counts("poses", &self.pose_counts));
        let status = |(level, message): (u8, String), what: &str, values| DiagnosticStatus {
            level,
            name: format!("needle_bridge: {what}"),
            message,
            hardware_id: crate::urdf::ROBOT_NAME.into(),
            values,
        };
        DiagnosticArray {
            header: Header {
                stamp: self.clock.stamp(now_ns),
                frame_id: String::new(),
            },
            status: vec![
                status(tracking, "tracking", Vec::new()),
                status(drives, "drives", Vec::new()),
                status((DiagnosticStatus::OK, "per hop".into()), "latency", hops),
                status(
                    (DiagnosticStatus::OK, "every sample accounted for".into()),
                    "accounting",
                    accounting,
                ),
            ],
        }
    }
}

fn value(key: &str, value: String) -> KeyValue {
    KeyValue {
        key: key.into(),
        value,
    }
}

/// A stream's counts as diagnostic values, `<stream> <what>`.
fn counts(stream: &str, c: &SampleCounts) -> Vec<KeyValue> {
    let mut values = vec![
        value(&format!("{stream} processed"), c.processed.to_string()),
        value(&format!("{stream} superseded"), c.superseded.to_string()),
        value(&format!("{stream} lost"), c.lost.to_string()),
    ];
    for (reason, n) in &c.rejected {
        values.push(value(&format!("{stream} rejected {reason}"), n.to_string()));
    }
    values
}
