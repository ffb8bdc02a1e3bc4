//! guidance: the launcher and its parts.
//!
//! `guidance run` does the real workflow on the embedded default: a simulated
//! calibration recording and `registration calibrate` on it
//! ([`calibration_step`]), then the processes over shared memory under a
//! prefix of their own, started, watched, restarted and stopped by the
//! [`supervisor`], and at the end the [`report`]. The binary's `run` only
//! wires these together. The key decision is that the launcher measures
//! nothing itself for the report: each hop is measured by the process at its
//! end, and the launcher only adds histograms and counts up, so the report
//! says what the processes saw. The one exception is the [`audit`]: a
//! process killed with SIGKILL writes no stats, so the launcher also
//! classifies every marker sample from the streams, as they stream, and
//! times the restarts.
//!
//! One job: the launcher (supervisor, calibration step, report, grid). It is
//! the top floor: it may depend on every process crate, and on `bench`, whose
//! benchmark `guidance bench` runs; nothing depends on it but the tests.
#![deny(missing_docs)]

use shared_types::process::Process;

pub mod audit;
pub mod calibration_step;
pub mod certs;
pub mod needle_report;
pub mod report;
pub mod run_section;
pub mod supervisor;

/// The built-in targets as a targets file (robot frame).
pub fn built_in_targets_csv() -> String {
    let mut text = String::from("id,x_mm,y_mm,z_mm\n");
    for (id, [x, y, z]) in robot_model::BUILT_IN_TARGETS {
        text.push_str(&format!("{id},{x},{y},{z}\n"));
    }
    text
}

/// The packages whose binaries a run starts, the launcher's own among them.
pub const PROCESS_PACKAGES: [Process; 6] = [
    Process::TrackerFeed,
    Process::Registration,
    Process::Controller,
    Process::IgtlBridge,
    Process::RosBridge,
    Process::Guidance,
];

/// Builds the binaries of [`PROCESS_PACKAGES`] of the workspace at
/// `workspace` into `bin_dir` (`<target>/<profile>`), with the profile that
/// directory belongs to.
///
/// `cargo run -p guidance` builds only the launcher, and a launcher that ran
/// stale process binaries would report on code that is no longer there, so
/// when the launcher (or a test) runs under cargo it builds the rest first;
/// when nothing changed this is a no-op of a fraction of a second. With
/// `quiet`, cargo's progress is not shown.
///
/// Only these packages, not `--workspace`: cargo unifies features over the
/// packages it builds, and the tests' crate would turn on features (and so
/// compile every dependent crate again) that `cargo run -p guidance` did
/// not. The launcher depends on every process crate but the bridges, whose
/// dependencies are a subset (and ros-bridge's DDS, which no other crate
/// has), so this build resolves as the launcher's did.
pub fn build_binaries(
    cargo: &std::ffi::OsStr,
    workspace: &std::path::Path,
    bin_dir: &std::path::Path,
    quiet: bool,
) -> Result<(), String> {
    let profile = match bin_dir.file_name().and_then(|n| n.to_str()) {
        Some("debug") | None => "dev".to_string(),
        Some(other) => other.to_string(),
    };
    let target_dir = bin_dir
        .parent()
        .ok_or_else(|| format!("{} has no parent target directory", bin_dir.display()))?;
    let status = std::process::Command::new(cargo)
        .current_dir(workspace)
        .args(["build", "--bins", "--profile", &profile])
        .args(PROCESS_PACKAGES.iter().flat_map(|p| ["-p", p.name()]))
        .args(quiet.then_some("--quiet"))
        .arg("--target-dir")
        .arg(target_dir)
        .status()
        .map_err(|e| format!("cannot run cargo: {e}"))?;
    if status.success() {
        Ok(())
    } else {
        Err(format!(
            "cargo build --bins --profile {profile} of {} failed ({status})",
            PROCESS_PACKAGES.map(Process::name).join(", ")
        ))
    }
}
