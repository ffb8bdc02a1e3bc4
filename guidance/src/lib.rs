//! guidance: the launcher, its parts, and the benchmark.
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
#![deny(missing_docs)]

pub mod audit;
pub mod bench;
pub mod calibration_step;
pub mod report;
pub mod supervisor;

/// Built-in targets, in robot coordinates (mm): four across the workspace and
/// one out of reach (rotation 45°, beyond the ±26.6° limit).
pub const BUILT_IN_TARGETS: [(u32, [f64; 3]); 5] = [
    (1, [-40.0, 0.0, 50.0]),
    (2, [-30.0, 8.0, 45.0]),
    (3, [-40.0, -40.0, 60.0]),
    (4, [-50.0, -15.0, 70.0]),
    (5, [-25.0, 0.0, 55.0]),
];

/// The built-in targets as a targets file (robot frame).
pub fn built_in_targets_csv() -> String {
    let mut text = String::from("id,x_mm,y_mm,z_mm\n");
    for (id, [x, y, z]) in BUILT_IN_TARGETS {
        text.push_str(&format!("{id},{x},{y},{z}\n"));
    }
    text
}

/// Builds every binary of the workspace at `workspace` into `bin_dir`
/// (`<target>/<profile>`), with the profile that directory belongs to.
///
/// `cargo run -p guidance` builds only the launcher, and a launcher that ran
/// stale process binaries would report on code that is no longer there, so
/// when the launcher (or a test) runs under cargo it builds the rest first;
/// when nothing changed this is a no-op of a fraction of a second. With
/// `quiet`, cargo's progress is not shown.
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
        .args(["build", "--workspace", "--bins", "--profile", &profile])
        .args(quiet.then_some("--quiet"))
        .arg("--target-dir")
        .arg(target_dir)
        .status()
        .map_err(|e| format!("cannot run cargo: {e}"))?;
    if status.success() {
        Ok(())
    } else {
        Err(format!(
            "cargo build --workspace --bins --profile {profile} failed ({status})"
        ))
    }
}
