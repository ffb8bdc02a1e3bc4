//! What a process writes at exit (`--stats`): what it published and
//! consumed, its hops' latency, where it ran, and its own figures.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::figures::{Figures, ProcessFigures};
use crate::process::Process;
use crate::stats::{Applied, Latency, SampleCounts};

/// What a process reports at exit.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ProcessStats {
    /// Samples it published.
    pub published: u64,
    /// What became of the samples it consumed (its input service).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub consumed: Option<SampleCounts>,
    /// Its hops' histograms, by hop name.
    pub hops: BTreeMap<String, Vec<[u64; 2]>>,
    /// Where its placement put it (CPU, priority), where it was placed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub placement: Option<Applied>,
    /// Which process, and its own figures (targets, holds, …): written
    /// as `process` and `extra`.
    #[serde(flatten)]
    pub figures: Figures,
}

impl ProcessStats {
    /// Stats of `process` with no figures yet.
    pub fn new(process: Process) -> Self {
        Self {
            published: 0,
            consumed: None,
            hops: BTreeMap::new(),
            placement: None,
            figures: Figures::empty(process),
        }
    }

    /// Which process.
    pub fn process(&self) -> Process {
        self.figures.process()
    }

    /// Stores the process's figures: its own process's, which a debug
    /// build checks (another's would make the stats another process's).
    pub fn set_figures<F: ProcessFigures>(&mut self, figures: F) {
        let figures = figures.into_figures();
        debug_assert_eq!(
            figures.process(),
            self.process(),
            "another process's figures"
        );
        self.figures = figures;
    }

    /// The process's figures as the struct `F`, if they are `F`'s process's.
    pub fn figures<F: ProcessFigures>(&self) -> Option<&F> {
        F::of(&self.figures)
    }

    /// Stores a hop's histogram.
    pub fn set_hop(&mut self, name: &str, latency: &Latency) {
        self.hops.insert(name.to_string(), latency.buckets());
    }

    /// A hop's histogram, empty if absent.
    pub fn hop(&self, name: &str) -> Latency {
        self.hops
            .get(name)
            .map_or_else(Latency::default, |b| Latency::from_buckets(b))
    }

    /// Writes the stats as JSON to `path`.
    pub fn write(&self, path: &std::path::Path) -> std::io::Result<()> {
        let text = serde_json::to_string_pretty(self).map_err(std::io::Error::other)?;
        std::fs::write(path, text)
    }

    /// Reads stats written by [`ProcessStats::write`].
    pub fn read(path: &std::path::Path) -> Result<Self, String> {
        let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
        serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::figures::tests::full;
    use crate::figures::{
        ControllerFigures, DriverFigures, Exposure, FeedFigures, IgtlBridgeFigures, PlantFigures,
        RecorderFigures, RegistrationFigures, RosBridgeFigures, SessionFigures, TruthFigures,
    };

    /// Every process's figures through its stats file: written as `process`
    /// and `extra`, read back as they were, whatever maps they hold.
    #[test]
    fn every_processs_figures_read_back_through_its_stats() {
        let mut igtl = IgtlBridgeFigures {
            listen: "127.0.0.1:18944".into(),
            control_exposure: Some(Exposure::Authenticated),
            cpu_ns: 3,
            ..Default::default()
        };
        igtl.clients.closed.insert("stalled".into(), 1);
        igtl.navigation.sessions.push(SessionFigures {
            client: "127.0.0.1:5000".into(),
            dialect: Some("2021".into()),
            phases: vec!["START_UP".into()],
            ..Default::default()
        });
        let mut ros = RosBridgeFigures {
            driver: Some(DriverFigures {
                stops: vec![],
                undecodable: 1,
                ..Default::default()
            }),
            ..Default::default()
        };
        ros.topics.insert("/joint_states".into(), 40);
        let figures = [
            full().into_figures(),
            FeedFigures {
                cpu_ns: Some(5),
                plant: Some(PlantFigures {
                    truth: [(
                        7,
                        TruthFigures {
                            error_mm: 0.1,
                            time_to_converge_s: Some(2.0),
                            overshoot_mm: None,
                        },
                    )]
                    .into(),
                    ..Default::default()
                }),
                ..Default::default()
            }
            .into_figures(),
            RegistrationFigures {
                stale_spells: 2,
                cpu_ns: 9,
                ..Default::default()
            }
            .into_figures(),
            igtl.into_figures(),
            ros.into_figures(),
            RecorderFigures {
                joint_states: Some(SampleCounts::default()),
            }
            .into_figures(),
            Figures::Monitor,
        ];
        for f in figures {
            let process = f.process();
            let mut stats = ProcessStats::new(process);
            stats.placement = Some(Applied {
                cpu: Some(1),
                fifo_priority: None,
            });
            stats.figures = f.clone();
            let json = serde_json::to_value(&stats).unwrap();
            assert_eq!(json["process"], process.name(), "{json}");
            let back: ProcessStats = serde_json::from_value(json).unwrap();
            assert_eq!(back.figures, f, "{process}");
            assert_eq!(back.process(), process);
            assert_eq!(back.placement, stats.placement);
        }
    }

    /// Figures under the wrong process, or one of their fields renamed, make
    /// the stats fail to read, naming the field: not a figure silently gone.
    #[test]
    fn stats_with_figures_not_their_processs_do_not_read() {
        let mut stats = ProcessStats::new(Process::Controller);
        stats.set_figures(full());
        let mut json = serde_json::to_value(&stats).unwrap();
        assert!(stats.figures::<ControllerFigures>().is_some());
        assert!(stats.figures::<FeedFigures>().is_none());
        json["process"] = "registration".into();
        let e = serde_json::from_value::<ProcessStats>(json.clone()).unwrap_err();
        assert!(
            e.to_string().contains("missing field `stale_spells`"),
            "{e}"
        );
        json["process"] = "controller".into();
        let holds = json["extra"]["holds"].take();
        json["extra"].as_object_mut().unwrap().remove("holds");
        json["extra"]["hold_count"] = holds;
        let e = serde_json::from_value::<ProcessStats>(json).unwrap_err();
        assert!(e.to_string().contains("missing field `holds`"), "{e}");
    }
}
