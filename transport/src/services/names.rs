//! The services of one run: their names under its prefix, its nodes, and
//! what iceoryx2 leaves of it in `/dev/shm` and `/tmp/iceoryx2`, removed once
//! no process of the run is alive.

use super::*;

/// Where iceoryx2 keeps shared memory on Linux.
pub(super) const SHM_DIR: &str = "/dev/shm";

/// The services of one run.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Services {
    prefix: String,
}

impl Services {
    /// The services under `prefix`.
    pub fn new(prefix: &str) -> Self {
        Self {
            prefix: prefix.to_string(),
        }
    }

    /// The prefix.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// Marker samples, tracker-feed → registration.
    pub fn markers(&self) -> String {
        format!("{}/markers", self.prefix)
    }

    /// Joint states (the drives' encoders), tracker-feed → controller.
    pub fn joint_states(&self) -> String {
        format!("{}/joint-states", self.prefix)
    }

    /// Pose estimates, registration → controller.
    pub fn poses(&self) -> String {
        format!("{}/poses", self.prefix)
    }

    /// Joint setpoints, controller → robot (the plant).
    pub fn setpoints(&self) -> String {
        format!("{}/setpoints", self.prefix)
    }

    /// How targets ended, controller → viewers.
    pub fn target_events(&self) -> String {
        format!("{}/target-events", self.prefix)
    }

    /// The drives' state (ready, not ready, a fault), controller → the
    /// navigation's bridge and the launcher.
    pub fn drive_events(&self) -> String {
        format!("{}/drive-events", self.prefix)
    }

    /// Navigation commands (targets, stop, emergency), the OpenIGTLink
    /// bridge → controller.
    pub fn navigation(&self) -> String {
        format!("{}/navigation", self.prefix)
    }

    /// iceoryx2's file prefix for this run: the service prefix with anything
    /// but letters, digits, `-` and `_` replaced, and a `_` after it, so that
    /// no run's prefix is the start of another's.
    fn file_prefix(&self) -> String {
        self.prefix
            .chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                    c
                } else {
                    '_'
                }
            })
            .chain("_".chars())
            .collect()
    }

    /// The iceoryx2 configuration that isolates this run: its file prefix is
    /// derived from the service prefix.
    pub fn config(&self) -> Result<Config, TransportError> {
        let mut config = Config::default();
        config.global.prefix =
            FileName::new(self.file_prefix().as_bytes()).map_err(fail(|| {
                format!("prefix `{}` as a file prefix", self.prefix)
            }))?;
        Ok(config)
    }

    /// Every file and directory iceoryx2 keeps for this run, in shared memory
    /// (`/dev/shm`) and under its root directory (`/tmp/iceoryx2`: event
    /// sockets, node and service records). Empty once a run has cleaned up.
    pub fn leftovers(&self) -> Vec<std::path::PathBuf> {
        let start = self.file_prefix();
        let ours = |e: &std::fs::DirEntry| e.file_name().to_string_lossy().starts_with(&start);
        let list = |dir: &std::path::Path| -> Vec<std::fs::DirEntry> {
            std::fs::read_dir(dir)
                .map(|d| d.flatten().collect())
                .unwrap_or_default()
        };
        let root = self.root_dir();
        let mut found: Vec<std::path::PathBuf> = Vec::new();
        for dir in [
            std::path::PathBuf::from(SHM_DIR),
            root.clone(),
            root.join("services"),
            root.join("nodes"),
        ] {
            found.extend(list(&dir).iter().filter(|e| ours(e)).map(|e| e.path()));
        }
        // A node's directory is named by its id alone; it is ours when what
        // it holds is.
        for node_dir in list(&root.join("nodes")) {
            if !node_dir.file_type().is_ok_and(|t| t.is_dir()) {
                continue;
            }
            let inside = list(&node_dir.path());
            if !inside.is_empty() && inside.iter().all(&ours) {
                found.extend(inside.iter().map(|e| e.path()));
                found.push(node_dir.path());
            }
        }
        found
    }

    /// Whether a process still has a node of this run alive.
    pub fn has_live_nodes(&self) -> bool {
        let Ok(config) = self.config() else {
            return false;
        };
        let mut alive = false;
        // A listing that fails finds nothing alive to protect.
        let _ = Node::<Events>::list(&config, |state| {
            alive |= match state {
                iceoryx2::node::NodeState::Alive(view) => {
                    owner_runs(iceoryx2::node::NodeView::id(&view))
                }
                _ => false,
            };
            if alive {
                CallbackProgression::Stop
            } else {
                CallbackProgression::Continue
            }
        });
        alive
    }

    /// Removes what [`Self::leftovers`] finds, once no node of the run is
    /// alive: iceoryx2 removes a service when its last port goes, but not the
    /// node-id counter (`<prefix>_…_node.….global_mgmt`), and a process that
    /// was killed leaves all of its resources. While a node is alive (a
    /// recorder someone attached to the run, say) nothing is removed: its
    /// owner cleans up. Returns how many files and directories were removed.
    pub fn remove_leftovers(&self) -> usize {
        if self.has_live_nodes() {
            return 0;
        }
        let mut removed = 0;
        // Files before the directories that held them.
        let (dirs, files): (Vec<_>, Vec<_>) =
            self.leftovers().into_iter().partition(|p| p.is_dir());
        for p in files.iter().chain(&dirs) {
            let gone = if p.is_dir() {
                std::fs::remove_dir(p)
            } else {
                std::fs::remove_file(p)
            };
            removed += usize::from(gone.is_ok());
        }
        removed
    }

    fn root_dir(&self) -> std::path::PathBuf {
        std::path::PathBuf::from(Config::default().global.root_path().to_string())
    }

    /// A node of this run, named for the process (its name shows in `iox2 node list`).
    pub fn node(&self, name: &str) -> Result<Node<Events>, TransportError> {
        self.node_of::<Events>(name)
    }

    /// A node of this run on the iceoryx2 service type `S`.
    pub fn node_of<S: Service>(&self, name: &str) -> Result<Node<S>, TransportError> {
        let config = self.config()?;
        NodeBuilder::new()
            .config(&config)
            .name(&NodeName::new(name).map_err(fail(|| format!("node name `{name}`")))?)
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<S>()
            .map_err(fail(|| format!("create node `{name}`")))
            .inspect(|_| self.restrict_global_segment())
    }

    /// iceoryx2 creates every resource of a run readable and writable by its
    /// user only, except the node-id counter (`<prefix>_…_node.….global_mgmt`
    /// in /dev/shm), which it leaves writable by everyone so that other users
    /// can create nodes. A run's processes are one user's, so the counter is
    /// made the user's own too; any other user is kept out of the run.
    fn restrict_global_segment(&self) {
        use std::os::unix::fs::PermissionsExt;
        let Ok(entries) = std::fs::read_dir(SHM_DIR) else {
            return;
        };
        let start = format!("{}_", self.prefix);
        for entry in entries.flatten() {
            let name = entry.file_name();
            let name = name.to_string_lossy();
            if !(name.starts_with(&start) && name.ends_with(".global_mgmt")) {
                continue;
            }
            if let Ok(meta) = entry.metadata() {
                if meta.permissions().mode() & 0o077 != 0 {
                    // Fails harmlessly on a file another user created.
                    let _ = std::fs::set_permissions(
                        entry.path(),
                        std::fs::Permissions::from_mode(0o600),
                    );
                }
            }
        }
    }

    /// Subscribers connected to the service `name` (carrying `T`) right now.
    pub fn subscribers<T>(&self, node: &Node<Events>, name: &str) -> Result<usize, TransportError>
    where
        T: Debug + Copy + ZeroCopySend + 'static,
    {
        Ok(open_pubsub::<T, Events>(node, name)?
            .0
            .dynamic_config()
            .number_of_subscribers())
    }

    /// Whether the markers service has at least `markers` subscribers, the
    /// poses service at least `poses` and the joint states `joint_states`: a
    /// feed started then publishes nothing to nobody.
    pub fn connected(
        &self,
        node: &Node<Events>,
        markers: usize,
        poses: usize,
        joint_states: usize,
    ) -> Result<bool, TransportError> {
        Ok(
            self.subscribers::<MarkerSample>(node, &self.markers())? >= markers
                && self.subscribers::<PoseEstimate>(node, &self.poses())? >= poses
                && self.subscribers::<JointState>(node, &self.joint_states())? >= joint_states,
        )
    }
}

/// Owns a run's prefix for whoever made it (the launcher, the benchmark, a
/// test): when dropped, after the run's processes have ended, it removes
/// what iceoryx2 left of the prefix ([`Services::remove_leftovers`]).
#[derive(Debug)]
pub struct RemoveOnDrop(pub Services);

impl Drop for RemoveOnDrop {
    fn drop(&mut self) {
        self.0.remove_leftovers();
    }
}

/// Whether the process that made node `id` still runs. iceoryx2 tells a
/// node alive by a lock on its monitor file, and it opens that file without
/// close-on-exec, so the children a launcher spawns hold their launcher's
/// lock too. A launcher killed by SIGKILL is a zombie until its parent
/// reaps it, and its node stays "alive" through its children until the
/// last of them has gone, after its own sweep (seen beside two busy
/// threads: a killed run left its launcher's 31 files every time). So a
/// node whose maker is gone or a zombie is not alive; one whose maker
/// cannot be told counts as running.
pub(super) fn owner_runs(id: &iceoryx2::identifiers::UniqueNodeId) -> bool {
    id.pid::<Events>()
        .map_or(true, |pid| process_runs(pid.value()))
}

/// Whether process `pid` runs: it exists and is not a zombie.
pub(super) fn process_runs(pid: i32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Err(e) => e.kind() != std::io::ErrorKind::NotFound,
        // `pid (comm) state …`: the name may hold a parenthesis itself.
        Ok(stat) => !stat
            .rsplit_once(')')
            .is_some_and(|(_, rest)| rest.trim_start().starts_with(['Z', 'X'])),
    }
}
