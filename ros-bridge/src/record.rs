//! `--bag FILE.mcap`: every message the bridge publishes, and the marker
//! samples, written to a ROS 2 bag as it goes.

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use ros_bridge::bag::Bag;
use ros_bridge::msg::RosType;
use serde::Serialize;
use shared_types::figures::BagFigures;

/// The bag being recorded, if one was asked for.
pub struct Recorder {
    bag: Option<Bag<BufWriter<File>>>,
    path: Option<PathBuf>,
    /// Why recording stopped early, if it did.
    failure: Option<String>,
}

impl Recorder {
    /// Records to `path`, if given (the file is replaced).
    pub fn open(path: Option<&Path>) -> Result<Self> {
        let bag = match path {
            Some(p) => {
                let file =
                    File::create(p).with_context(|| format!("cannot create {}", p.display()))?;
                Some(Bag::new(BufWriter::new(file)).with_context(|| format!("{}", p.display()))?)
            }
            None => None,
        };
        Ok(Self {
            bag,
            path: path.map(Path::to_path_buf),
            failure: None,
        })
    }

    /// Whether a bag is being recorded.
    pub fn recording(&self) -> bool {
        self.bag.is_some()
    }

    /// Writes `message` on `topic`, logged at the system clock's now. A
    /// bag that cannot be written (a full disk) is closed with a warning,
    /// and the stats say why; the bridge goes on.
    pub fn record<M: RosType + Serialize>(&mut self, topic: &str, message: &M) {
        let Some(bag) = self.bag.as_mut() else {
            return;
        };
        let now_ns = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64);
        if let Err(e) = bag.write(topic, message, now_ns) {
            let why = format!(
                "{}: {e}",
                self.path.as_deref().unwrap_or(Path::new("")).display()
            );
            eprintln!("ros-bridge: warning: the bag stops here: {why}");
            self.failure = Some(why);
            self.bag = None;
        }
    }

    /// Completes the bag; what it holds, for the stats.
    pub fn finish(&mut self) -> Option<BagFigures> {
        let path = self.path.as_ref()?;
        let written = match self.bag.take().map(Bag::finish) {
            Some(Ok(written)) => Some(written),
            Some(Err(e)) => {
                self.failure = Some(format!("{}: {e}", path.display()));
                None
            }
            None => None,
        };
        Some(BagFigures {
            file: path.display().to_string(),
            messages: written,
            failure: self.failure.clone(),
        })
    }
}
