//! Helpers for the integration tests: the real binaries, built and current.
//!
//! A test crate cannot ask cargo for another package's binaries, so the first
//! test that needs one builds them ([`guidance::build_binaries`], the same
//! function the launcher uses) with the profile the tests were built with, and
//! every test then runs the binaries from that target directory. That way
//! `cargo test --workspace` never runs a stale binary.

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
        let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
        let workspace = Path::new(env!("CARGO_MANIFEST_DIR"))
            .parent()
            .expect("workspace root");
        guidance::build_binaries(&cargo, workspace, &dir, true)
            .expect("build the workspace binaries");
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

/// A service prefix no other test or run shares.
pub fn unique_prefix(test: &str) -> String {
    use std::sync::atomic::{AtomicU32, Ordering};
    static N: AtomicU32 = AtomicU32::new(0);
    format!(
        "nbt-{test}-{}-{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    )
}

/// A running binary, killed if the test ends before it does.
pub struct Proc {
    /// The child.
    pub child: std::process::Child,
    /// Its stderr log.
    pub log: PathBuf,
}

impl Proc {
    /// Starts `name` with `args`, stderr to `dir/<log_name>.log`.
    pub fn start<S: AsRef<std::ffi::OsStr>>(
        name: &str,
        args: &[S],
        dir: &Path,
        log_name: &str,
    ) -> Self {
        let log = dir.join(format!("{log_name}.log"));
        let child = bin(name)
            .args(args)
            .stdin(std::process::Stdio::null())
            .stdout(std::process::Stdio::null())
            .stderr(std::fs::File::create(&log).expect("create log"))
            .spawn()
            .expect("spawn binary");
        Self { child, log }
    }

    /// Asks it to stop (SIGINT) and waits, at most 10 s.
    pub fn interrupt(&mut self) -> std::process::ExitStatus {
        let pid = rustix::process::Pid::from_child(&self.child);
        let _ = rustix::process::kill_process(pid, rustix::process::Signal::INT);
        self.wait(std::time::Duration::from_secs(10))
    }

    /// Waits for it to end, at most `timeout`; panics (with its log) past that.
    pub fn wait(&mut self, timeout: std::time::Duration) -> std::process::ExitStatus {
        let start = std::time::Instant::now();
        loop {
            if let Some(s) = self.child.try_wait().expect("try_wait") {
                return s;
            }
            if start.elapsed() > timeout {
                let _ = self.child.kill();
                panic!(
                    "process did not end in {timeout:?}; log:\n{}",
                    self.log_text()
                );
            }
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
    }

    /// Its stderr so far.
    pub fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if self.child.try_wait().ok().flatten().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Calibrates the default simulated robot (seed and markers of the default
/// `[plant]`) into `dir/calibration.json` through the real binaries.
pub fn calibrate_default_robot(dir: &Path) -> PathBuf {
    let rec = dir.join("rec");
    let out = run(
        "tracker-feed",
        [
            "synth-calibration",
            "--json",
            "--seed",
            "1",
            "--markers",
            "4",
            "--out-dir",
            rec.to_str().expect("utf-8 path"),
        ],
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let files = stdout_json(&out);
    let cal = dir.join("calibration.json");
    let mut args = vec!["calibrate".to_string()];
    for s in files["sweeps"].as_array().expect("sweeps") {
        args.extend(["--sweep".into(), s.as_str().expect("path").into()]);
    }
    args.extend([
        "--needle".into(),
        files["needle"].as_str().expect("path").into(),
    ]);
    args.extend(["--out".into(), cal.to_str().expect("utf-8 path").into()]);
    let out = run("registration", &args);
    assert!(out.status.success(), "{}", stderr(&out));
    cal
}
