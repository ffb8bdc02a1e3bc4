//! The bridge's side of the ROS graph: one DDS participant and node
//! (`/needle_bridge`), its publishers and, with `--control`, its
//! subscriptions, with the QoS ROS 2 gives each kind of topic.

use std::collections::BTreeMap;
use std::net::IpAddr;

use anyhow::{Context as _, Result, anyhow};
use robot_model::Ros2RobotConfig;
use ros_bridge::control::RosControl;
use ros_bridge::msg::{
    DiagnosticArray, DynamicJointState, Float64MultiArray, JointState, MarkerArray, PoseStamped,
    RosType, StringMsg, TfMessage,
};
use ros2_client::{
    Context, MessageTypeName, Name, Node, NodeName, NodeOptions, Publisher, QosProfile,
    Subscription,
    qos::{Durability, History, Reliability, WhenFull},
};
use serde::Serialize;
use shared_types::wire::NavigationCommand;

use crate::record::Recorder;

/// At most this many messages of one subscription are read per step, so a
/// flood cannot starve the loop.
const MAX_TAKEN_PER_STEP: usize = 64;

/// ROS 2's sensor-data profile: best effort, the newest few.
fn sensor_data() -> QosProfile {
    QosProfile::publisher_default()
        .reliability(Reliability::BestEffort)
        .durability(Durability::Volatile)
        .history(History::KeepLast { depth: 5 })
}

/// Latched: reliable and transient local, so a late subscriber (RViz
/// started after the bridge) gets the last one.
fn latched() -> QosProfile {
    QosProfile::publisher_default()
        .reliability(Reliability::Reliable {
            when_full: WhenFull::DEFAULT,
        })
        .durability(Durability::TransientLocal)
        .history(History::KeepLast { depth: 1 })
}

/// ROS 2's default: reliable, volatile, the last ten.
fn reliable() -> QosProfile {
    QosProfile::publisher_default()
        .reliability(Reliability::Reliable {
            when_full: WhenFull::DEFAULT,
        })
        .durability(Durability::Volatile)
        .history(History::KeepLast { depth: 10 })
}

/// A publisher of one topic, counting what it published.
pub struct Out<M: Serialize + std::fmt::Debug> {
    topic: String,
    publisher: Publisher<M>,
    published: u64,
}

impl<M: Serialize + std::fmt::Debug + RosType> Out<M> {
    fn open(node: &mut Node, topic: &str, qos: QosProfile) -> Result<Self> {
        let t = topic_of::<M>(node, topic, &qos)?;
        let publisher = node
            .create_publisher::<M>(&t, None)
            .map_err(|e| anyhow!("publish {topic}: {e:?}"))?;
        Ok(Self {
            topic: topic.to_string(),
            publisher,
            published: 0,
        })
    }

    /// Hands `message` to DDS (and to the bag, if one is recorded).
    pub fn publish(&mut self, message: M, recorder: &mut Recorder) -> Result<()> {
        recorder.record(&self.topic, &message);
        self.send(message)
    }

    /// Hands `message` to DDS alone (a loop without the bag, which is
    /// given it by other means).
    pub fn send(&mut self, message: M) -> Result<()> {
        self.publisher
            .publish(message)
            .map_err(|e| anyhow!("publish on {}: {e:?}", self.topic))?;
        self.published += 1;
        Ok(())
    }

    /// The topic and how many messages it carried.
    pub fn published(&self) -> (String, u64) {
        (self.topic.clone(), self.published)
    }
}

/// `topic` (absolute) on the graph: `/needle_bridge/targets` is base name
/// `targets` in namespace `/needle_bridge`.
fn topic_of<M: RosType>(node: &mut Node, topic: &str, qos: &QosProfile) -> Result<rustdds::Topic> {
    let (namespace, base) = match topic.rsplit_once('/') {
        Some(("", base)) => ("/", base),
        Some((namespace, base)) => (namespace, base),
        None => ("/", topic),
    };
    let name = Name::new(namespace, base).map_err(|e| anyhow!("topic {topic}: {e:?}"))?;
    node.create_topic(&name, MessageTypeName::new(M::PACKAGE, M::NAME), qos)
        .map_err(|e| anyhow!("create topic {topic}: {e:?}"))
}

/// A real robot's driver on the graph (`--robot`): its joint states in,
/// its position command out.
pub struct Driver {
    /// The driver's `/joint_states` (best effort: it matches a
    /// broadcaster of either reliability).
    pub joint_states: Subscription<JointState>,
    /// Its topic, for the bag.
    pub joint_states_topic: String,
    /// The position command (reliable, as ros2_control subscribes).
    pub command: Out<Float64MultiArray>,
    /// Its `/dynamic_joint_states`, where `[ros2] limit_interface` is
    /// given: the limit switches.
    pub interfaces: Option<Subscription<DynamicJointState>>,
    /// Readings that could not be decoded.
    pub undecodable: u64,
    /// The DDS writer of the newest reading: a driver that pauses keeps
    /// it, one that restarts (a new process) has a new one.
    pub writer: Option<ros2_client::gid::Gid>,
}

impl Driver {
    /// The readings that arrived since the last call, at most a step's
    /// worth; whether one came from a new writer (the driver restarted).
    pub fn take_readings(&mut self, out: &mut Vec<JointState>) -> bool {
        let mut restarted = false;
        for _ in 0..MAX_TAKEN_PER_STEP {
            match self.joint_states.take() {
                Ok(Some((msg, info))) => {
                    let writer = info.publisher_gid();
                    restarted |= self.writer.replace(writer).is_some_and(|w| w != writer);
                    out.push(msg);
                }
                Ok(None) => break,
                Err(e) => {
                    self.undecodable += 1;
                    eprintln!(
                        "ros-bridge: {}: cannot decode: {e:?}",
                        self.joint_states_topic
                    );
                }
            }
        }
        restarted
    }

    /// The newest of the driver's state interfaces since the last call.
    pub fn take_interfaces(&mut self) -> Option<DynamicJointState> {
        let subscription = self.interfaces.as_mut()?;
        let mut newest = None;
        for _ in 0..MAX_TAKEN_PER_STEP {
            match subscription.take() {
                Ok(Some((msg, _))) => newest = Some(msg),
                Ok(None) => break,
                Err(e) => {
                    self.undecodable += 1;
                    eprintln!("ros-bridge: dynamic joint states: cannot decode: {e:?}");
                }
            }
        }
        newest
    }
}

/// The bridge's topics.
pub struct Graph {
    _context: Context,
    _node: Node,
    /// None with a robot driver, which publishes its own.
    pub joint_states: Option<Out<JointState>>,
    pub tf: Out<TfMessage>,
    pub tf_static: Out<TfMessage>,
    pub robot_description: Out<StringMsg>,
    pub end_effector: Out<PoseStamped>,
    pub targets: Out<MarkerArray>,
    pub diagnostics: Out<DiagnosticArray>,
    control: Option<(Subscription<PoseStamped>, Subscription<StringMsg>)>,
    /// The robot's driver, with `--robot`, until the drive loop takes it.
    pub driver: Option<Driver>,
}

impl Graph {
    /// A participant on `domain` (on the interface of `only` alone, if
    /// given), its node and topics; with `control` the subscriptions too,
    /// and with `robot` its driver's topics.
    pub fn open(
        domain: u16,
        only: Option<IpAddr>,
        control: bool,
        robot: Option<&Ros2RobotConfig>,
    ) -> Result<Self> {
        let mut builder = rustdds::DomainParticipantBuilder::new(domain);
        if let Some(address) = only {
            builder = builder.with_only_networks([address]);
        }
        let participant = builder
            .build()
            .map_err(|e| anyhow!("DDS participant on domain {domain}: {e:?}"))?;
        let context = Context::from_domain_participant(participant)
            .map_err(|e| anyhow!("ROS 2 context: {e:?}"))?;
        let mut node = context
            .new_node(
                NodeName::new("/", "needle_bridge").map_err(|e| anyhow!("node name: {e:?}"))?,
                NodeOptions::new(),
            )
            .map_err(|e| anyhow!("ROS 2 node: {e:?}"))?;
        let control = if control {
            Some((
                subscribe(&mut node, "desired_position")?,
                subscribe(&mut node, "desired_command")?,
            ))
        } else {
            None
        };
        let driver = match robot {
            Some(r) => Some(Driver {
                joint_states: {
                    let t =
                        topic_of::<JointState>(&mut node, &r.joint_states_topic, &sensor_data())?;
                    node.create_subscription::<JointState>(&t, None)
                        .map_err(|e| anyhow!("subscribe to {}: {e:?}", r.joint_states_topic))?
                },
                joint_states_topic: r.joint_states_topic.clone(),
                command: Out::open(&mut node, &r.command_topic, reliable())?,
                interfaces: match &r.limit_interface {
                    Some(_) => {
                        let t = topic_of::<DynamicJointState>(
                            &mut node,
                            &r.dynamic_joint_states_topic,
                            &sensor_data(),
                        )?;
                        Some(
                            node.create_subscription::<DynamicJointState>(&t, None)
                                .map_err(|e| {
                                    anyhow!("subscribe to {}: {e:?}", r.dynamic_joint_states_topic)
                                })?,
                        )
                    }
                    None => None,
                },
                undecodable: 0,
                writer: None,
            }),
            None => None,
        };
        let joint_states = match driver {
            Some(_) => None,
            None => Some(Out::open(&mut node, "/joint_states", sensor_data())?),
        };
        Ok(Self {
            joint_states,
            tf: Out::open(&mut node, "/tf", sensor_data())?,
            tf_static: Out::open(&mut node, "/tf_static", latched())?,
            robot_description: Out::open(&mut node, "/robot_description", latched())?,
            end_effector: Out::open(&mut node, "/end_effector_pose", sensor_data())?,
            targets: Out::open(&mut node, "/needle_bridge/targets", latched())?,
            diagnostics: Out::open(&mut node, "/diagnostics", reliable())?,
            control,
            driver,
            _node: node,
            _context: context,
        })
    }

    /// The latched topics' one message each.
    pub fn publish_static(
        &mut self,
        tf_static: &TfMessage,
        urdf: &str,
        recorder: &mut Recorder,
    ) -> Result<()> {
        self.tf_static.publish(tf_static.clone(), recorder)?;
        self.robot_description
            .publish(StringMsg { data: urdf.into() }, recorder)
    }

    /// What arrived on the control topics, as commands to send, in order;
    /// what cannot be decoded or is refused is counted (and logged).
    pub fn take_control(&self, control: &mut RosControl, now_ns: u64) -> Vec<NavigationCommand> {
        let Some((positions, commands)) = &self.control else {
            return Vec::new();
        };
        let mut out = Vec::new();
        for _ in 0..MAX_TAKEN_PER_STEP {
            match positions.take() {
                Ok(Some((msg, _))) => match control.on_desired_position(&msg, now_ns) {
                    Ok(c) => out.extend(c),
                    Err(why) => eprintln!("ros-bridge: /desired_position refused: {why}"),
                },
                Ok(None) => break,
                Err(e) => {
                    control.undecodable();
                    eprintln!("ros-bridge: /desired_position: cannot decode: {e:?}");
                }
            }
        }
        for _ in 0..MAX_TAKEN_PER_STEP {
            match commands.take() {
                Ok(Some((msg, _))) => match control.on_desired_command(&msg, now_ns) {
                    Ok(c) => out.extend(c),
                    Err(why) => eprintln!("ros-bridge: /desired_command refused: {why}"),
                },
                Ok(None) => break,
                Err(e) => {
                    control.undecodable();
                    eprintln!("ros-bridge: /desired_command: cannot decode: {e:?}");
                }
            }
        }
        out
    }

    /// Messages published, by topic (the driver's command is the drive
    /// loop's count).
    pub fn published_by_topic(&self) -> BTreeMap<String, u64> {
        let count = |o: &Out<_>| (o.topic.clone(), o.published);
        let mut counts: BTreeMap<String, u64> = [
            count(&self.tf),
            count(&self.tf_static),
            (
                self.robot_description.topic.clone(),
                self.robot_description.published,
            ),
            (self.end_effector.topic.clone(), self.end_effector.published),
            (self.targets.topic.clone(), self.targets.published),
            (self.diagnostics.topic.clone(), self.diagnostics.published),
        ]
        .into_iter()
        .collect();
        if let Some(j) = &self.joint_states {
            counts.insert(j.topic.clone(), j.published);
        }
        counts
    }
}

fn subscribe<M: RosType + serde::de::DeserializeOwned + 'static>(
    node: &mut Node,
    topic: &str,
) -> Result<Subscription<M>> {
    let name = Name::new("/", topic).map_err(|e| anyhow!("topic /{topic}: {e:?}"))?;
    let t = node
        .create_topic(
            &name,
            MessageTypeName::new(M::PACKAGE, M::NAME),
            &reliable(),
        )
        .map_err(|e| anyhow!("create topic /{topic}: {e:?}"))?;
    node.create_subscription::<M>(&t, None)
        .map_err(|e| anyhow!("subscribe to /{topic}: {e:?}"))
        .context("ROS 2 control")
}
