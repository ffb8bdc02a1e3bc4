//! What each process reports of its run beside its latency and its counts:
//! its figures, typed, one struct per process ([`Figures`], written as the
//! stats' `process` and `extra`). The process writes them and the launcher
//! reads them through the same struct, so a renamed or retyped field fails
//! to build or to read, and never drifts silently.

mod bridges;
mod controller;
mod feed;

pub use bridges::{
    BagFigures, ClientFigures, DriverCounts, DriverFigures, Exposure, IgtlBridgeFigures,
    NavigationFigures, RecorderFigures, RegistrationFigures, RosBridgeFigures, RosControlFigures,
    SessionFigures,
};
pub use controller::{
    ControllerFigures, ControllerRun, FaultRecord, HoldReason, HoldSpell, InsertionRecord, Law,
    NavigationRecord, NeedleFigures, SeqRange, TargetResult,
};
pub use feed::{
    FeedFigures, FinalJoints, HoldMotion, HostCounts, MessageCounts, PlantFigures, StopRecord,
    StruckFault, TissueInsertion, TrackerConnections, TrackerLinkFigures, TrackingFigures,
    TruthFigures,
};

use serde::{Deserialize, Serialize};

use crate::process::Process;

/// A process's figures, by the process: the stats' `process` names the
/// variant and `extra` holds its struct. The benchmark's stages and the
/// launcher have none beyond the stats' own.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "process", content = "extra", rename_all = "kebab-case")]
pub enum Figures {
    /// `tracker-feed`, whichever source it ran.
    TrackerFeed(FeedFigures),
    /// `tracker-feed record`.
    TrackerFeedRecorder(RecorderFigures),
    /// `registration`.
    Registration(RegistrationFigures),
    /// `controller`.
    Controller(Box<ControllerFigures>),
    /// `igtl-bridge`.
    IgtlBridge(Box<IgtlBridgeFigures>),
    /// `ros-bridge`.
    RosBridge(RosBridgeFigures),
    /// `guidance`.
    Guidance,
    /// The benchmark's raw iceoryx2 echo.
    RawEcho,
    /// The benchmark's monitor stage.
    Monitor,
    /// The benchmark's echo stage.
    Echo,
}

impl Figures {
    /// `process`'s figures, each at its default: what a process reports
    /// before its run has filled them in.
    pub fn empty(process: Process) -> Self {
        match process {
            Process::TrackerFeed => Self::TrackerFeed(FeedFigures::default()),
            Process::TrackerFeedRecorder => Self::TrackerFeedRecorder(RecorderFigures::default()),
            Process::Registration => Self::Registration(RegistrationFigures::default()),
            Process::Controller => Self::Controller(Box::default()),
            Process::IgtlBridge => Self::IgtlBridge(Box::default()),
            Process::RosBridge => Self::RosBridge(RosBridgeFigures::default()),
            Process::Guidance => Self::Guidance,
            Process::RawEcho => Self::RawEcho,
            Process::Monitor => Self::Monitor,
            Process::Echo => Self::Echo,
        }
    }

    /// Whose they are.
    pub fn process(&self) -> Process {
        match self {
            Self::TrackerFeed(_) => Process::TrackerFeed,
            Self::TrackerFeedRecorder(_) => Process::TrackerFeedRecorder,
            Self::Registration(_) => Process::Registration,
            Self::Controller(_) => Process::Controller,
            Self::IgtlBridge(_) => Process::IgtlBridge,
            Self::RosBridge(_) => Process::RosBridge,
            Self::Guidance => Process::Guidance,
            Self::RawEcho => Process::RawEcho,
            Self::Monitor => Process::Monitor,
            Self::Echo => Process::Echo,
        }
    }

    /// The CPU time the process counts as its work (ns): its loop's thread
    /// for the registration and the controller, the feed's threads, the
    /// whole process for a bridge; none where it counts none.
    pub fn cpu_ns(&self) -> Option<u64> {
        match self {
            Self::TrackerFeed(f) => f.cpu_ns,
            Self::Registration(f) => Some(f.cpu_ns),
            Self::Controller(f) => Some(f.cpu_ns),
            Self::IgtlBridge(f) => Some(f.cpu_ns),
            Self::RosBridge(f) => Some(f.cpu_ns),
            Self::TrackerFeedRecorder(_)
            | Self::Guidance
            | Self::RawEcho
            | Self::Monitor
            | Self::Echo => None,
        }
    }
}

/// A process's figures struct: which variant of [`Figures`] it is, so a
/// reader asks for the struct and gets it, or nothing.
pub trait ProcessFigures: Sized {
    /// The struct, where `figures` are this process's.
    fn of(figures: &Figures) -> Option<&Self>;
    /// The struct as [`Figures`].
    fn into_figures(self) -> Figures;
}

/// Implements [`ProcessFigures`] for each struct of a variant (boxed or
/// not: `borrow` and `into` see through the box).
macro_rules! process_figures {
    ($($ty:ty => $variant:ident),* $(,)?) => {$(
        impl ProcessFigures for $ty {
            fn of(figures: &Figures) -> Option<&Self> {
                match figures {
                    Figures::$variant(f) => Some(std::borrow::Borrow::borrow(f)),
                    _ => None,
                }
            }
            fn into_figures(self) -> Figures {
                Figures::$variant(self.into())
            }
        }
    )*};
}

process_figures! {
    FeedFigures => TrackerFeed,
    RecorderFigures => TrackerFeedRecorder,
    RegistrationFigures => Registration,
    ControllerFigures => Controller,
    IgtlBridgeFigures => IgtlBridge,
    RosBridgeFigures => RosBridge,
}

/// A map by target id, written with the ids as JSON's string keys and read
/// back from them. Read through a flattened struct (the plant's figures),
/// serde hands the keys over as strings, which a `u32` key refuses: so the
/// ids are parsed here, and one that is not a number is named.
pub(crate) mod by_target_id {
    use std::collections::BTreeMap;

    use serde::de::Error as _;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    pub fn serialize<S: Serializer, T: Serialize>(
        map: &BTreeMap<u32, T>,
        serializer: S,
    ) -> Result<S::Ok, S::Error> {
        map.serialize(serializer)
    }

    pub fn deserialize<'de, D: Deserializer<'de>, T: Deserialize<'de>>(
        deserializer: D,
    ) -> Result<BTreeMap<u32, T>, D::Error> {
        BTreeMap::<String, T>::deserialize(deserializer)?
            .into_iter()
            .map(|(id, v)| {
                id.parse()
                    .map(|id| (id, v))
                    .map_err(|_| D::Error::custom(format!("target id `{id}` is not a number")))
            })
            .collect()
    }
}

#[cfg(test)]
pub(crate) mod tests;
