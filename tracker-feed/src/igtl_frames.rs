//! Marker frames out of an OpenIGTLink stream (a PlusServer-style tracker
//! server), decided without I/O.
//!
//! A tracker server sends one TRANSFORM (or POSITION) per tool per frame, all
//! stamped with the frame's time. A frame is complete when every tool the
//! markers name has reported with that timestamp; it ends early, with the
//! missing tools as markers not seen, when a message with a newer timestamp
//! arrives, when a tool reports twice, or when it has waited
//! [`FrameAssembler::flush_stale`]'s limit. A
//! `TransformStatus` metadata other than `OK` (PLUS writes `INVALID` for a
//! tool out of view) is a marker not seen.
//!
//! The needle tip's tool, if named, is seen only now and then (a tip coil,
//! or the tip found on a confirmation image). A frame waits for it once
//! the server has sent it at all: PLUS sends every tool each frame, an
//! unseen one as `INVALID`; a server that sends the tip only when it sees
//! it does not hold every frame back by `--frame-wait-ms`.

use std::collections::BTreeMap;

use formats::plus::MarkerSource;
use igtl::{Content, Message};
use nalgebra::{Matrix4, Point3, Quaternion, UnitQuaternion, Vector4};

/// A frame: its source timestamp and each marker, `None` where not seen.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// The server's timestamp of the frame (ns of its clock).
    pub source_t_ns: u64,
    /// One entry per marker source, in order.
    pub markers: Vec<Option<Point3<f64>>>,
    /// The needle tip, if its tool reported it seen in this frame.
    pub tip: Option<Point3<f64>>,
}

pub use shared_types::figures::MessageCounts;

struct Pending {
    source_t_ns: u64,
    started_ns: u64,
    /// Device → its pose, or `None` for a report that was not OK.
    tools: BTreeMap<String, Option<Matrix4<f64>>>,
}

/// Groups tool reports into frames.
pub struct FrameAssembler {
    markers: Vec<MarkerSource>,
    tip: Option<MarkerSource>,
    /// The devices a frame waits for: the markers', and the tip's once seen.
    devices: Vec<String>,
    pending: Option<Pending>,
    /// The last frame published with tools missing: its stamp and the tools it had.
    last_incomplete: Option<(u64, Vec<String>)>,
    /// The counts so far.
    pub counts: MessageCounts,
}

impl FrameAssembler {
    /// An assembler for these markers and, if named, the tip's tool.
    pub fn new(markers: Vec<MarkerSource>, tip: Option<MarkerSource>) -> Self {
        let mut devices: Vec<String> = markers.iter().map(|m| m.name.clone()).collect();
        devices.sort();
        devices.dedup();
        Self {
            markers,
            tip,
            devices,
            pending: None,
            last_incomplete: None,
            counts: MessageCounts::default(),
        }
    }

    /// The tool's pose a TRANSFORM or POSITION carries; any other type is
    /// counted and gives none.
    fn pose_of(&mut self, message: &Message) -> Option<Matrix4<f64>> {
        Some(match &message.content {
            Content::Transform { matrix } => {
                let mut m = Matrix4::identity();
                for (r, row) in matrix.iter().enumerate() {
                    for (c, v) in row.iter().enumerate() {
                        m[(r, c)] = f64::from(*v);
                    }
                }
                m
            }
            Content::Position {
                position,
                quaternion,
            } => {
                let rotation = quaternion.map_or(UnitQuaternion::identity(), |[x, y, z, w]| {
                    UnitQuaternion::from_quaternion(Quaternion::new(
                        f64::from(w),
                        f64::from(x),
                        f64::from(y),
                        f64::from(z),
                    ))
                });
                let mut m = rotation.to_homogeneous();
                for (i, v) in position.iter().enumerate() {
                    m[(i, 3)] = f64::from(*v);
                }
                m
            }
            other => {
                *self
                    .counts
                    .other_types
                    .entry(other.type_name().to_string())
                    .or_default() += 1;
                return None;
            }
        })
    }

    /// A message arrived at `now_ns`; returns the frames it completes (at
    /// most two: the one it ended, and its own if it completes that).
    pub fn on_message(&mut self, message: &Message, now_ns: u64, out: &mut Vec<Frame>) {
        let Some(pose) = self.pose_of(message) else {
            return;
        };
        let device = &message.device_name;
        if self.tip.as_ref().is_some_and(|t| &t.name == device) && !self.devices.contains(device) {
            self.devices.push(device.clone());
        }
        if !self.devices.contains(device) {
            *self.counts.other_devices.entry(device.clone()).or_default() += 1;
            return;
        }
        let ok = message
            .meta("TransformStatus")
            .is_none_or(|s| s.eq_ignore_ascii_case("OK"))
            && pose.iter().all(|v| v.is_finite());
        let t = message.timestamp.to_ns();
        // A straggler of a frame already published without it (it waited
        // past --frame-wait-ms): late, not the start of a second frame.
        if self.pending.is_none()
            && self
                .last_incomplete
                .as_ref()
                .is_some_and(|(at, tools)| *at == t && !tools.contains(device))
        {
            self.counts.late += 1;
            return;
        }
        match &self.pending {
            Some(p) if t < p.source_t_ns => {
                self.counts.late += 1;
                return;
            }
            // A newer frame, or a tool reporting twice (a server that does
            // not stamp its frames): the frame in hand is over.
            Some(p) if t > p.source_t_ns || p.tools.contains_key(device) => self.emit(out),
            _ => {}
        }
        let pending = self.pending.get_or_insert_with(|| Pending {
            source_t_ns: t,
            started_ns: now_ns,
            tools: BTreeMap::new(),
        });
        pending.tools.insert(device.clone(), ok.then_some(pose));
        let counter = if ok {
            &mut self.counts.used
        } else {
            &mut self.counts.invalid
        };
        *counter.entry(device.clone()).or_default() += 1;
        if self.devices.iter().all(|d| pending.tools.contains_key(d)) {
            self.emit(out);
        }
    }

    /// Ends a frame that has waited longer than `max_wait_ns` for its tools.
    pub fn flush_stale(&mut self, now_ns: u64, max_wait_ns: u64, out: &mut Vec<Frame>) {
        if self
            .pending
            .as_ref()
            .is_some_and(|p| now_ns.saturating_sub(p.started_ns) > max_wait_ns)
        {
            self.emit(out);
        }
    }

    /// Ends the frame in hand (the connection went away).
    pub fn finish(&mut self, out: &mut Vec<Frame>) {
        self.emit(out);
    }

    fn emit(&mut self, out: &mut Vec<Frame>) {
        let Some(p) = self.pending.take() else {
            return;
        };
        if self.devices.iter().all(|d| p.tools.contains_key(d)) {
            self.last_incomplete = None;
        } else {
            self.counts.incomplete_frames += 1;
            self.last_incomplete = Some((p.source_t_ns, p.tools.keys().cloned().collect()));
        }
        let point_of = |m: &MarkerSource| {
            let pose = (*p.tools.get(&m.name)?)?;
            let [x, y, z] = m.point_in_tool_mm.unwrap_or([0.0; 3]);
            let h = pose * Vector4::new(x, y, z, 1.0);
            Some(Point3::new(h.x, h.y, h.z))
        };
        out.push(Frame {
            source_t_ns: p.source_t_ns,
            markers: self.markers.iter().map(point_of).collect(),
            tip: self.tip.as_ref().and_then(point_of),
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use igtl::Timestamp;

    fn names() -> Vec<MarkerSource> {
        ["AToTracker", "BToTracker", "BToTracker@0/0/10"]
            .iter()
            .map(|s| s.parse().expect("marker"))
            .collect()
    }

    fn report(device: &str, t_ns: u64, at: [f32; 3], status: Option<&str>) -> Message {
        let mut m = Message::new(
            device,
            Timestamp::from_ns(t_ns),
            Content::Transform {
                matrix: [
                    [1.0, 0.0, 0.0, at[0]],
                    [0.0, 1.0, 0.0, at[1]],
                    [0.0, 0.0, 1.0, at[2]],
                ],
            },
        );
        if let Some(s) = status {
            m.metadata.push(("TransformStatus".into(), s.into()));
        }
        m
    }

    #[test]
    fn a_frame_completes_when_every_tool_reported() {
        let mut a = FrameAssembler::new(names(), None);
        let mut out = Vec::new();
        a.on_message(
            &report("AToTracker", 1_000, [1.0, 2.0, 3.0], None),
            0,
            &mut out,
        );
        assert!(out.is_empty());
        a.on_message(&report("Other", 1_000, [0.0; 3], None), 0, &mut out);
        a.on_message(
            &report("BToTracker", 1_000, [4.0, 5.0, 6.0], Some("OK")),
            0,
            &mut out,
        );
        assert_eq!(
            out,
            [Frame {
                source_t_ns: 1_000,
                markers: vec![
                    Some(Point3::new(1.0, 2.0, 3.0)),
                    Some(Point3::new(4.0, 5.0, 6.0)),
                    Some(Point3::new(4.0, 5.0, 16.0)),
                ],
                tip: None,
            }]
        );
        assert_eq!(a.counts.other_devices["Other"], 1);
    }

    #[test]
    fn invalid_and_missing_tools_are_markers_not_seen() {
        let mut a = FrameAssembler::new(names(), None);
        let mut out = Vec::new();
        a.on_message(
            &report("AToTracker", 1_000, [1.0; 3], Some("INVALID")),
            0,
            &mut out,
        );
        a.on_message(&report("BToTracker", 1_000, [2.0; 3], None), 0, &mut out);
        assert_eq!(out[0].markers[0], None);
        assert!(out[0].markers[1].is_some());
        // Frame 2 has only A; frame 3's first report ends it.
        a.on_message(&report("AToTracker", 2_000, [1.0; 3], None), 0, &mut out);
        a.on_message(&report("AToTracker", 3_000, [1.0; 3], None), 0, &mut out);
        assert_eq!(out.len(), 2);
        assert_eq!(out[1].source_t_ns, 2_000);
        assert_eq!(out[1].markers[1..], [None, None]);
        assert_eq!(a.counts.incomplete_frames, 1);
        assert_eq!(a.counts.invalid["AToTracker"], 1);
        // A late report of frame 2 is dropped; a stale frame is flushed.
        a.on_message(&report("BToTracker", 2_000, [1.0; 3], None), 10, &mut out);
        assert_eq!(a.counts.late, 1);
        a.flush_stale(5_000_000, 10_000_000, &mut out);
        assert_eq!(out.len(), 2);
        a.flush_stale(20_000_000, 10_000_000, &mut out);
        assert_eq!(out.len(), 3);
        assert_eq!(out[2].source_t_ns, 3_000);
        // B of that frame, after it was published without it: late.
        a.on_message(
            &report("BToTracker", 3_000, [1.0; 3], None),
            30_000_000,
            &mut out,
        );
        assert_eq!((out.len(), a.counts.late), (3, 2));
    }

    #[test]
    fn positions_count_as_tools() {
        let mut a = FrameAssembler::new(names(), None);
        let mut out = Vec::new();
        for (device, p) in [
            ("AToTracker", [1.0, 0.0, 0.0]),
            ("BToTracker", [0.0, 1.0, 0.0]),
        ] {
            let m = Message::new(
                device,
                Timestamp::from_ns(5),
                Content::Position {
                    position: p,
                    quaternion: Some([0.0, 0.0, 0.0, 1.0]),
                },
            );
            a.on_message(&m, 0, &mut out);
        }
        assert_eq!(out[0].markers[2], Some(Point3::new(0.0, 1.0, 10.0)));
    }

    #[test]
    fn the_tip_is_waited_for_once_the_server_has_sent_it() {
        let tip: MarkerSource = "TipToTracker".parse().expect("tip");
        let mut a = FrameAssembler::new(names(), Some(tip));
        let mut out = Vec::new();
        // Before the tip has come, the markers alone complete a frame.
        a.on_message(&report("AToTracker", 1_000, [1.0; 3], None), 0, &mut out);
        a.on_message(&report("BToTracker", 1_000, [2.0; 3], None), 0, &mut out);
        assert_eq!((out.len(), out[0].tip), (1, None));
        // Sent (not seen), then seen: each later frame waits for it.
        a.on_message(
            &report("TipToTracker", 2_000, [0.0; 3], Some("INVALID")),
            0,
            &mut out,
        );
        a.on_message(&report("AToTracker", 2_000, [1.0; 3], None), 0, &mut out);
        a.on_message(&report("BToTracker", 2_000, [2.0; 3], None), 0, &mut out);
        assert_eq!((out.len(), out[1].tip), (2, None));
        a.on_message(&report("AToTracker", 3_000, [1.0; 3], None), 0, &mut out);
        a.on_message(&report("BToTracker", 3_000, [2.0; 3], None), 0, &mut out);
        assert_eq!(out.len(), 2, "the frame waits for the tip");
        a.on_message(
            &report("TipToTracker", 3_000, [7.0, 8.0, 9.0], None),
            0,
            &mut out,
        );
        assert_eq!(out[2].tip, Some(Point3::new(7.0, 8.0, 9.0)));
        assert_eq!(a.counts.incomplete_frames, 0);
    }
}
