//! How a process started by `guidance run` makes sure it never outlives it.
//!
//! The launcher stops its children in pipeline order when a run ends, and
//! kills what is left when it fails; but a launcher killed with SIGKILL gets
//! no say. So the launcher names itself in [`LAUNCHER_PID_ENV`], and each
//! process it starts asks the kernel for SIGTERM when its parent dies
//! (`PR_SET_PDEATHSIG`) and checks that the parent is still the launcher (it
//! may have died before the request). SIGTERM, not SIGKILL: the process then
//! ends as it would on Ctrl-C, and iceoryx2 removes its resources.

/// The environment variable in which the launcher passes its process id.
pub const LAUNCHER_PID_ENV: &str = "NEEDLE_BRIDGE_LAUNCHER_PID";

/// Why a supervised process must not run on.
#[derive(Debug, thiserror::Error)]
pub enum SupervisionError {
    /// The variable is not a process id.
    #[error("{LAUNCHER_PID_ENV}={0:?} is not a process id")]
    BadPid(String),
    /// The kernel refused the parent-death signal.
    #[error("cannot ask for a signal on the launcher's death: {0}")]
    Prctl(std::io::Error),
    /// The launcher has already gone.
    #[error("the launcher (pid {0}) has already gone")]
    LauncherGone(i32),
}

/// Ties this process's life to the launcher's, if a launcher started it
/// (call once, first thing in `main`, before any thread starts). Without
/// [`LAUNCHER_PID_ENV`] it does nothing: a process started by hand runs on
/// its own.
pub fn follow_launcher() -> Result<(), SupervisionError> {
    let Ok(text) = std::env::var(LAUNCHER_PID_ENV) else {
        return Ok(());
    };
    let pid: i32 = text
        .trim()
        .parse()
        .map_err(|_| SupervisionError::BadPid(text.clone()))?;
    rustix::process::set_parent_process_death_signal(Some(rustix::process::Signal::TERM))
        .map_err(|e| SupervisionError::Prctl(e.into()))?;
    let parent = rustix::process::getppid().map_or(0, |p| p.as_raw_nonzero().get());
    if parent != pid {
        return Err(SupervisionError::LauncherGone(pid));
    }
    Ok(())
}
