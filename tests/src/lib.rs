//! Helpers for the integration tests: the real binaries, built and current.
//!
//! A test crate cannot ask cargo for another package's binaries, so the first
//! test that needs one runs `cargo build --bins` for the workspace, with the
//! profile the tests were built with, and every test then runs the binaries
//! from that target directory. That way `cargo test --workspace` never runs a
//! stale binary.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

/// The directory holding the workspace binaries for this test build's profile.
fn bin_dir() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        // target/<profile>/deps/<test binary>
        let exe = std::env::current_exe().expect("test executable path");
        let dir = exe
            .parent()
            .and_then(Path::parent)
            .expect("target/<profile>")
            .to_path_buf();
        let profile = match dir.file_name().and_then(|n| n.to_str()) {
            Some("debug") | None => "dev".to_string(),
            Some(other) => other.to_string(),
        };
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let workspace = Path::new(env!("CARGO_MANIFEST_DIR"))
            .parent()
            .expect("workspace root");
        let target_dir = dir.parent().expect("target dir");
        let status = Command::new(cargo)
            .current_dir(workspace)
            .args([
                "build",
                "--workspace",
                "--bins",
                "--quiet",
                "--profile",
                &profile,
            ])
            .arg("--target-dir")
            .arg(target_dir)
            .status()
            .expect("run cargo build for the binaries");
        assert!(status.success(), "cargo build --bins failed");
        dir
    })
}

/// A command for one of the workspace's binaries (`controller`, `registration`, `tracker-feed`, …).
pub fn bin(name: &str) -> Command {
    let path = bin_dir().join(name);
    assert!(path.exists(), "binary {} not built", path.display());
    Command::new(path)
}

/// Runs a binary with arguments and returns what it did.
pub fn run<I, S>(name: &str, args: I) -> Output
where
    I: IntoIterator<Item = S>,
    S: AsRef<std::ffi::OsStr>,
{
    bin(name).args(args).output().expect("run binary")
}

/// Stdout parsed as one JSON object; panics with the output if it is not one.
pub fn stdout_json(output: &Output) -> serde_json::Value {
    let text = String::from_utf8_lossy(&output.stdout);
    serde_json::from_str(text.trim()).unwrap_or_else(|e| {
        panic!(
            "stdout is not one JSON object ({e}):\n{text}\nstderr:\n{}",
            String::from_utf8_lossy(&output.stderr)
        )
    })
}

/// Stderr as text.
pub fn stderr(output: &Output) -> String {
    String::from_utf8_lossy(&output.stderr).into_owned()
}
