//! The launcher's children: started with the run's prefix, watched,
//! restarted, stopped in order, and never left behind.
//!
//! Three rules make a run end cleanly however it ends:
//! - a child that ends during start-up ends the start-up at once, with its
//!   name, its exit status and the last lines of its log
//!   ([`Supervisor::wait_until`]);
//! - the supervisor stops every child it still has when it is dropped, so a
//!   launcher that fails half-way leaves none running;
//! - each child is told the launcher's pid ([`LAUNCHER_PID_ENV`]) and asks
//!   the kernel for SIGTERM when the launcher dies, so not even a launcher
//!   killed with SIGKILL leaves children behind.

use shared_types::process::Process;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use transport::placement::{Placement, WaitChoice};
use transport::services::WaitMode;
use transport::supervised::LAUNCHER_PID_ENV;

/// Lines of a child's log a failure shows.
pub const LOG_LINES_SHOWN: usize = 10;

/// Why the supervisor could not do what was asked.
#[derive(Debug, thiserror::Error)]
pub enum SupervisorError {
    /// A binary is not where the launcher is.
    #[error("{} not found beside guidance; build the whole workspace (cargo build --release)", path.display())]
    MissingBinary {
        /// Where it was looked for.
        path: PathBuf,
    },
    /// The launcher cannot tell where it is.
    #[error("cannot find the guidance executable: {0}")]
    NoExecutable(std::io::Error),
    /// A process could not be started.
    #[error("cannot start {process}: {source}")]
    Spawn {
        /// Which.
        process: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// A log file could not be made.
    #[error("cannot create {}: {source}", path.display())]
    Log {
        /// The log.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// A set-up step ran and failed.
    #[error("{process} {command} failed ({status}):\n{stderr}")]
    StepFailed {
        /// Which binary.
        process: String,
        /// Its arguments.
        command: String,
        /// How it ended.
        status: String,
        /// What it said.
        stderr: String,
    },
    /// A child ended while the run was starting.
    #[error("{process} ended during start-up ({status}); the last lines of {}:\n{last_lines}", log.display())]
    EndedDuringStartUp {
        /// Which child.
        process: String,
        /// How it ended (`exit 1`, `signal 9`).
        status: String,
        /// Its log.
        log: PathBuf,
        /// The end of its log, as it wrote it.
        last_lines: String,
    },
    /// What start-up waited for did not happen in time.
    #[error("{what}: not after {after:?}{detail}")]
    StartUpTimedOut {
        /// What was waited for.
        what: String,
        /// How long.
        after: Duration,
        /// The children's last words.
        detail: String,
    },
    /// Start-up was interrupted (SIGINT or SIGTERM).
    #[error("interrupted during start-up")]
    Interrupted,
    /// The check start-up waits on failed.
    #[error("{what}: {detail}")]
    Check {
        /// What was checked.
        what: String,
        /// Why it failed.
        detail: String,
    },
}

/// Where the process binaries are: beside the launcher.
#[derive(Debug, Clone)]
pub struct Binaries {
    dir: PathBuf,
}

impl Binaries {
    /// The directory of the running executable.
    pub fn beside_this_executable() -> Result<Self, SupervisorError> {
        let exe = std::env::current_exe().map_err(SupervisorError::NoExecutable)?;
        let dir = exe.parent().map(Path::to_path_buf).ok_or_else(|| {
            SupervisorError::NoExecutable(std::io::Error::other("it has no directory"))
        })?;
        Ok(Self { dir })
    }

    /// Binaries in `dir`.
    pub fn in_dir(dir: &Path) -> Self {
        Self {
            dir: dir.to_path_buf(),
        }
    }

    /// The path of `process`'s binary, which must exist.
    pub fn path(&self, process: Process) -> Result<PathBuf, SupervisorError> {
        let path = self.dir.join(process.name());
        if path.exists() {
            Ok(path)
        } else {
            Err(SupervisorError::MissingBinary { path })
        }
    }

    /// Runs `name` with `args` to its end (a set-up step): its stdout, or
    /// its stderr in the error.
    pub fn run_to_end(&self, name: Process, args: &[String]) -> Result<Vec<u8>, SupervisorError> {
        let out = Command::new(self.path(name)?)
            .args(args)
            .stdin(Stdio::null())
            .output()
            .map_err(|source| SupervisorError::Spawn {
                process: name.to_string(),
                source,
            })?;
        if !out.status.success() {
            return Err(SupervisorError::StepFailed {
                process: name.to_string(),
                command: args.join(" "),
                status: describe(&out.status),
                stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
            });
        }
        Ok(out.stdout)
    }
}

/// `exit 1`, `signal 9`: how a process ended, as the report says it.
pub fn describe(s: &ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (s.code(), s.signal()) {
        (Some(c), _) => format!("exit {c}"),
        (None, Some(sig)) => format!("signal {sig}"),
        _ => s.to_string(),
    }
}

/// The last `lines` lines of `text`.
pub fn tail(text: &str, lines: usize) -> String {
    let all: Vec<&str> = text.lines().collect();
    all[all.len().saturating_sub(lines)..].join("\n")
}

/// A child that died and waits to be started again.
#[derive(Debug, Clone, Copy)]
pub struct Down {
    /// When it was found dead, from the start of the run (s).
    pub at_s: f64,
    /// How it ended.
    pub status: ExitStatus,
}

/// One child process of the run.
#[derive(Debug)]
pub struct Child {
    /// Which process (its binary's name).
    pub name: Process,
    process: std::process::Child,
    status: Option<ExitStatus>,
    /// Its stats file (`--stats`).
    pub stats: PathBuf,
    /// Its stderr.
    pub log: PathBuf,
    args: Vec<String>,
    /// Times it was started again.
    pub restarts: u32,
    /// Died, and not yet started again.
    pub down: Option<Down>,
}

impl Child {
    /// Its exit status, once it has ended.
    pub fn poll(&mut self) -> Option<ExitStatus> {
        if self.status.is_none() {
            self.status = self.process.try_wait().ok().flatten();
        }
        self.status
    }

    /// Its process id.
    pub fn pid(&self) -> u32 {
        self.process.id()
    }

    /// The end of its log.
    pub fn last_lines(&self, lines: usize) -> String {
        tail(
            &std::fs::read_to_string(&self.log).unwrap_or_default(),
            lines,
        )
    }

    /// Asks it to stop (SIGINT), waits calling `meanwhile` every 5 ms, and
    /// kills it after `grace`.
    pub fn stop(&mut self, grace: Duration, mut meanwhile: impl FnMut()) -> ExitStatus {
        if let Some(s) = self.poll() {
            return s;
        }
        let pid = rustix::process::Pid::from_child(&self.process);
        let _ = rustix::process::kill_process(pid, rustix::process::Signal::INT);
        let start = Instant::now();
        while start.elapsed() < grace {
            meanwhile();
            if let Some(s) = self.poll() {
                return s;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        let _ = self.process.kill();
        let s = match self.process.wait() {
            Ok(s) => s,
            // Already reaped: nothing is left of it to wait for.
            Err(_) => self.status.unwrap_or_else(killed),
        };
        self.status = Some(s);
        s
    }
}

/// The status of a process ended by SIGKILL.
fn killed() -> ExitStatus {
    use std::os::unix::process::ExitStatusExt;
    ExitStatus::from_raw(9)
}

/// How a child ended when the run stopped it.
#[derive(Debug, Clone)]
pub struct Ended {
    /// Which.
    pub name: Process,
    /// How.
    pub status: ExitStatus,
    /// Whether it was still running when the stop began (not dead already).
    pub was_running: bool,
    /// Times it was restarted.
    pub restarts: u32,
}

/// The run's children, under one prefix and wait mode.
pub struct Supervisor {
    binaries: Binaries,
    dir: PathBuf,
    prefix: String,
    wait: WaitChoice,
    placement: Placement,
    cores: usize,
    children: Vec<Child>,
}

impl Supervisor {
    /// Children of `binaries`, with logs and stats in `dir`, on `prefix`,
    /// waiting for input as `wait` says, placed on the CPUs as `placement`
    /// says.
    pub fn new(
        binaries: Binaries,
        dir: &Path,
        prefix: &str,
        wait: WaitChoice,
        placement: Placement,
    ) -> Self {
        Self {
            binaries,
            dir: dir.to_path_buf(),
            prefix: prefix.to_string(),
            wait,
            placement,
            cores: available_cores(),
            children: Vec::new(),
        }
    }

    /// How `name` waits for input in this run.
    pub fn wait_of(&self, name: Process) -> WaitMode {
        self.placement.wait_of(name.name(), self.cores, self.wait)
    }

    /// Starts `name` with `args` (its own flags, as its typed command line
    /// writes them) and the run's `--prefix`, `--wait`, `--stats` and
    /// placement (`--cpu`, `--fifo-priority`); its stderr goes to
    /// `<dir>/<name>.log`.
    pub fn spawn(&mut self, name: Process, args: Vec<String>) -> Result<(), SupervisorError> {
        let stats = self.dir.join(format!("{name}.stats.json"));
        let log = self.dir.join(format!("{name}.log"));
        let process = self.start(name, &self.command_line(name, &args, &stats)?, &log, false)?;
        self.children.push(Child {
            name,
            process,
            status: None,
            stats,
            log,
            args,
            restarts: 0,
            down: None,
        });
        Ok(())
    }

    /// `args` and the flags every process shares, as this run gives them
    /// to `name` (`ProcessArgs`, written by its typed command line).
    fn command_line(
        &self,
        name: Process,
        args: &[String],
        stats: &Path,
    ) -> Result<Vec<String>, SupervisorError> {
        let wait = self.wait_of(name);
        let placed = self.placement.of(name.name(), self.cores, wait);
        let shared = transport::services::ProcessArgs {
            prefix: Some(self.prefix.clone()),
            wait,
            stats: Some(stats.to_path_buf()),
            cpu: placed.cpu,
            fifo_priority: placed.fifo_priority,
        };
        let shared =
            transport::command_line::flags_of(&shared).map_err(|e| SupervisorError::Spawn {
                process: name.to_string(),
                source: std::io::Error::other(e.to_string()),
            })?;
        Ok([args.to_vec(), shared].concat())
    }

    fn start(
        &self,
        name: Process,
        args: &[String],
        log: &Path,
        append: bool,
    ) -> Result<std::process::Child, SupervisorError> {
        let log_file = std::fs::OpenOptions::new()
            .create(true)
            .write(true)
            .append(append)
            .truncate(!append)
            .open(log)
            .map_err(|source| SupervisorError::Log {
                path: log.to_path_buf(),
                source,
            })?;
        Command::new(self.binaries.path(name)?)
            .args(args)
            .env(LAUNCHER_PID_ENV, std::process::id().to_string())
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(log_file)
            .spawn()
            .map_err(|source| SupervisorError::Spawn {
                process: name.to_string(),
                source,
            })
    }

    /// The children, in the order they were started.
    pub fn children(&self) -> &[Child] {
        &self.children
    }

    /// The child called `name`.
    pub fn child(&self, name: Process) -> Option<&Child> {
        self.children.iter().find(|c| c.name == name)
    }

    /// The child called `name`, to change.
    pub fn child_mut(&mut self, name: Process) -> Option<&mut Child> {
        self.children.iter_mut().find(|c| c.name == name)
    }

    /// Polls every 2 ms until `ready` says so, at most `timeout`. A child
    /// that ends meanwhile ends the wait at once
    /// ([`SupervisorError::EndedDuringStartUp`]), as does `interrupted`.
    pub fn wait_until(
        &mut self,
        what: &str,
        timeout: Duration,
        interrupted: impl Fn() -> bool,
        mut ready: impl FnMut() -> Result<bool, String>,
    ) -> Result<(), SupervisorError> {
        let start = Instant::now();
        loop {
            if let Some(c) = self
                .children
                .iter_mut()
                .find_map(|c| c.poll().is_some().then_some(c))
            {
                return Err(SupervisorError::EndedDuringStartUp {
                    process: c.name.to_string(),
                    status: describe(&c.poll().unwrap_or_else(killed)),
                    log: c.log.clone(),
                    last_lines: c.last_lines(LOG_LINES_SHOWN),
                });
            }
            if ready().map_err(|detail| SupervisorError::Check {
                what: what.to_string(),
                detail,
            })? {
                return Ok(());
            }
            if interrupted() {
                return Err(SupervisorError::Interrupted);
            }
            if start.elapsed() > timeout {
                let detail: String = self
                    .children
                    .iter()
                    .map(|c| {
                        format!(
                            "\n{} (still running), its last lines:\n{}",
                            c.name,
                            c.last_lines(5)
                        )
                    })
                    .collect();
                return Err(SupervisorError::StartUpTimedOut {
                    what: what.to_string(),
                    after: timeout,
                    detail,
                });
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    /// A child that has ended and is not yet known to be down.
    pub fn newly_ended(&mut self) -> Option<&mut Child> {
        self.children
            .iter_mut()
            .find_map(|c| (c.down.is_none() && c.poll().is_some()).then_some(c))
    }

    /// A child that has been down for at least `delay` at `now_s` into the run.
    pub fn due_for_restart(&mut self, now_s: f64, delay: Duration) -> Option<Process> {
        self.children
            .iter()
            .find(|c| {
                c.down
                    .is_some_and(|d| now_s - d.at_s >= delay.as_secs_f64())
            })
            .map(|c| c.name)
    }

    /// Starts `name` again, with `args` in place of its own flags if given
    /// (a restarted controller skips the targets already done), its log
    /// continued.
    pub fn restart(
        &mut self,
        name: Process,
        args: Option<Vec<String>>,
    ) -> Result<u32, SupervisorError> {
        let Some(i) = self.children.iter().position(|c| c.name == name) else {
            return Err(SupervisorError::Spawn {
                process: name.to_string(),
                source: std::io::Error::other("not a child of this run"),
            });
        };
        if let Some(args) = args {
            self.children[i].args = args;
        }
        let (log, stats) = (self.children[i].log.clone(), self.children[i].stats.clone());
        let line = self.command_line(name, &self.children[i].args, &stats)?;
        let process = self.start(name, &line, &log, true)?;
        let c = &mut self.children[i];
        c.process = process;
        c.status = None;
        c.down = None;
        c.restarts += 1;
        Ok(c.restarts)
    }

    /// Stops the children named in `order`, one after the other (so each
    /// consumer drains what its source sent), each given `grace`;
    /// `meanwhile` runs every 5 ms while one stops.
    pub fn stop_in_order(
        &mut self,
        order: &[Process],
        grace: Duration,
        mut meanwhile: impl FnMut(),
    ) -> Vec<Ended> {
        let mut ended = Vec::new();
        for name in order {
            let Some(c) = self.children.iter_mut().find(|c| c.name == *name) else {
                continue;
            };
            let was_running = c.poll().is_none();
            let status = c.stop(grace, &mut meanwhile);
            ended.push(Ended {
                name: c.name,
                status,
                was_running,
                restarts: c.restarts,
            });
        }
        ended
    }
}

impl Drop for Supervisor {
    /// Whatever is still running is stopped: SIGINT, then SIGKILL after a
    /// second. A run that ends in an error leaves no child behind.
    fn drop(&mut self) {
        for c in &mut self.children {
            c.stop(Duration::from_secs(1), || {});
        }
    }
}

/// The CPUs this process may use (its affinity), which the placements
/// share out.
pub fn available_cores() -> usize {
    std::thread::available_parallelism().map_or(1, usize::from)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A directory of stand-in "binaries": shell scripts.
    fn scripts(entries: &[(&str, &str)]) -> tempfile::TempDir {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().expect("temp dir");
        for (name, body) in entries {
            let path = dir.path().join(name);
            std::fs::write(&path, format!("#!/bin/sh\n{body}\n")).expect("write script");
            std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o755)).expect("chmod");
        }
        dir
    }

    fn alive(pid: u32) -> bool {
        // A zombie is not alive: it has ended and waits to be reaped.
        std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|s| {
            !s.rsplit(')')
                .next()
                .unwrap_or("")
                .trim_start()
                .starts_with('Z')
        })
    }

    #[test]
    fn a_child_that_ends_during_start_up_ends_it_with_its_name_status_and_words() {
        let bins = scripts(&[
            ("tracker-feed", "exec sleep 60"),
            (
                "registration",
                "echo 'registration: error: targets.csv:2: column id: T0 is not a whole number' >&2; exit 1",
            ),
        ]);
        let run = tempfile::tempdir().expect("temp dir");
        let mut s = Supervisor::new(
            Binaries::in_dir(bins.path()),
            run.path(),
            "p",
            WaitChoice::Block,
            Placement::None,
        );
        s.spawn(Process::TrackerFeed, vec![]).expect("spawn");
        s.spawn(Process::Registration, vec![]).expect("spawn");
        let patient = s.child(Process::TrackerFeed).expect("patient").pid();
        let err = s
            .wait_until(
                "wait for nothing",
                Duration::from_secs(600),
                || false,
                || Ok(false),
            )
            .expect_err("registration ends the start-up");
        let text = err.to_string();
        assert!(
            text.starts_with("registration ended during start-up (exit 1)"),
            "{text}"
        );
        assert!(
            text.contains("registration: error: targets.csv:2: column id"),
            "{text}"
        );
        assert_eq!(
            text.matches("registration: error").count(),
            1,
            "the prefix once: {text}"
        );
        assert!(alive(patient));
        drop(s);
        assert!(!alive(patient), "no child outlives the supervisor");
    }

    #[test]
    fn a_restarted_child_runs_with_its_arguments_and_the_extra_ones() {
        let bins = scripts(&[("controller", "echo \"$@\" >&2; exit 3")]);
        let run = tempfile::tempdir().expect("temp dir");
        let mut s = Supervisor::new(
            Binaries::in_dir(bins.path()),
            run.path(),
            "pfx",
            WaitChoice::Spin,
            Placement::None,
        );
        s.spawn(Process::Controller, vec!["run".into()])
            .expect("spawn");
        let status = loop {
            if let Some(c) = s.newly_ended() {
                break c.poll().expect("ended");
            }
            std::thread::sleep(Duration::from_millis(5));
        };
        assert_eq!(describe(&status), "exit 3");
        s.child_mut(Process::Controller).expect("child").down = Some(Down { at_s: 0.0, status });
        assert_eq!(s.due_for_restart(0.1, Duration::from_millis(500)), None);
        assert_eq!(
            s.due_for_restart(0.6, Duration::from_millis(500)),
            Some(Process::Controller)
        );
        assert_eq!(
            s.restart(
                Process::Controller,
                Some(vec!["run".into(), "--skip-targets=2".into()])
            )
            .expect("restart"),
            1
        );
        let c = s.child_mut(Process::Controller).expect("child");
        let status = loop {
            if let Some(status) = c.poll() {
                break status;
            }
            std::thread::sleep(Duration::from_millis(5));
        };
        assert_eq!(describe(&status), "exit 3");
        let log = std::fs::read_to_string(&c.log).expect("log");
        let lines: Vec<&str> = log.lines().collect();
        let stats = run
            .path()
            .join("controller.stats.json")
            .display()
            .to_string();
        assert_eq!(
            lines,
            [
                format!("run --prefix=pfx --wait=spin --stats={stats}"),
                format!("run --skip-targets=2 --prefix=pfx --wait=spin --stats={stats}"),
            ]
        );
    }

    #[test]
    fn a_missing_binary_is_named() {
        let bins = tempfile::tempdir().expect("temp dir");
        let err = Binaries::in_dir(bins.path())
            .run_to_end(Process::Registration, &[])
            .expect_err("missing");
        assert!(
            err.to_string()
                .contains("registration not found beside guidance"),
            "{err}"
        );
    }
}
