//! Helpers for the integration tests: the real binaries, built and current.
//!
//! A test crate cannot ask cargo for another package's binaries, so the first
//! test that needs one builds them ([`guidance::build_binaries`], the same
//! function the launcher uses) with the profile the tests were built with, and
//! every test then runs the binaries from that target directory. That way
//! `cargo test --workspace` never runs a stale binary.

pub mod closed_loop;
pub mod needle_flight;
pub mod stops;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use std::sync::OnceLock;

/// The directory holding the workspace binaries for this test build's
/// profile, built and current.
pub fn bin_dir() -> &'static Path {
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

/// A service prefix no other test or run shares. Dropped after the test's
/// processes have ended, it removes whatever iceoryx2 left of the prefix,
/// so a test leaves nothing in `/dev/shm` or `/tmp/iceoryx2`, even when it
/// fails or kills a process.
pub struct TestPrefix {
    name: String,
    _cleanup: transport::services::RemoveOnDrop,
}

impl std::ops::Deref for TestPrefix {
    type Target = String;
    fn deref(&self) -> &String {
        &self.name
    }
}

impl AsRef<std::ffi::OsStr> for TestPrefix {
    fn as_ref(&self) -> &std::ffi::OsStr {
        self.name.as_ref()
    }
}

impl std::fmt::Display for TestPrefix {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.name)
    }
}

/// A path as a command-line argument.
pub fn path(p: &Path) -> String {
    p.display().to_string()
}

/// A service prefix no other test or run shares, cleaned up when dropped.
pub fn unique_prefix(test: &str) -> TestPrefix {
    use std::sync::atomic::{AtomicU32, Ordering};
    static N: AtomicU32 = AtomicU32::new(0);
    let name = format!(
        "nbt-{test}-{}-{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    );
    TestPrefix {
        _cleanup: transport::services::RemoveOnDrop(transport::services::Services::new(&name)),
        name,
    }
}

/// Asserts that nothing of `prefix` is left in shared memory or iceoryx2's
/// directory: the run that used it cleaned up after itself.
pub fn assert_no_leftovers(prefix: &str) {
    let left = transport::services::Services::new(prefix).leftovers();
    assert!(
        left.is_empty(),
        "the run left {} file(s) of prefix {prefix}: {left:?}",
        left.len()
    );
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

    /// Waits (at most `timeout`) until `file` exists; panics, with its
    /// log, if it ends or the time runs out first.
    pub fn wait_for_file(&mut self, file: &Path, timeout: std::time::Duration) {
        let start = std::time::Instant::now();
        while !file.exists() {
            if let Some(status) = self.child.try_wait().expect("try_wait") {
                panic!(
                    "ended ({status}) before {} existed:\n{}",
                    file.display(),
                    self.log_text()
                );
            }
            assert!(
                start.elapsed() < timeout,
                "{} did not exist after {timeout:?}:\n{}",
                file.display(),
                self.log_text()
            );
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
    }

    /// Waits (at most `timeout`) and asserts it succeeded, with its log if not.
    pub fn wait_ok(&mut self, timeout: std::time::Duration) {
        let status = self.wait(timeout);
        assert!(status.success(), "{status}; log:\n{}", self.log_text());
    }

    /// Interrupts it and asserts it ended cleanly, with its log if not.
    pub fn interrupt_ok(&mut self) {
        let status = self.interrupt();
        assert!(status.success(), "{status}; log:\n{}", self.log_text());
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

/// What makes a network namespace a test's own network: loopback up, with
/// multicast on and routed, so DDS discovers by multicast and no packet
/// leaves the namespace; then a process that holds it until killed.
const OWN_NETWORK: &str = "ip link set lo up && ip link set lo multicast on && \
    ip route add 239.0.0.0/8 dev lo && exec sleep 3600";

/// Waits (at most `timeout`) until `ready`: a test waits for what it then
/// asserts, not for a time that load can stretch. Panics naming `what`.
pub fn wait_for(what: &str, timeout: std::time::Duration, mut ready: impl FnMut() -> bool) {
    let start = std::time::Instant::now();
    while !ready() {
        assert!(start.elapsed() < timeout, "timed out waiting for {what}");
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
}

/// A network namespace of the test's own (`unshare -n`: loopback only),
/// held by a sleeping process for as long as this lives, so processes can
/// join it in any order ([`OwnNetwork::command`]).
pub struct OwnNetwork {
    holder: Proc,
}

impl OwnNetwork {
    /// Makes the namespace; its holder logs into `dir/network.log`.
    pub fn new(dir: &Path) -> Self {
        let mut command = Command::new("unshare");
        command.args(["-n", "--", "sh", "-c", OWN_NETWORK]);
        // Ready once the holder sleeps: its loopback is then up.
        Self::held(Proc::spawn(command, dir, "network"))
    }

    /// Two networks joined by a veth pair, as two hosts on one link:
    /// 10.77.0.1 and 10.77.0.2, multicast routed over the link (and each
    /// network's own loopback up), nothing else. Made from this namespace,
    /// so it needs root; the pair goes when the networks do.
    pub fn pair(dir: &Path) -> (Self, Self) {
        use std::sync::atomic::{AtomicU32, Ordering};
        static N: AtomicU32 = AtomicU32::new(0);
        let hold = |name: &str| {
            let mut command = Command::new("unshare");
            command.args([
                "-n",
                "--",
                "sh",
                "-c",
                "ip link set lo up && exec sleep 3600",
            ]);
            Self::held(Proc::spawn(command, dir, name))
        };
        let (a, b) = (hold("network-a"), hold("network-b"));
        let n = N.fetch_add(1, Ordering::Relaxed);
        let tag = format!("{}{n}", std::process::id() % 100_000);
        let (end_a, end_b) = (format!("nb{tag}a"), format!("nb{tag}b"));
        let ip = |args: &[&str]| {
            let out = Command::new("ip").args(args).output().expect("run ip");
            assert!(
                out.status.success(),
                "ip {args:?}: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        };
        ip(&[
            "link", "add", &end_a, "type", "veth", "peer", "name", &end_b,
        ]);
        for (net, end, address) in [(&a, &end_a, "10.77.0.1/24"), (&b, &end_b, "10.77.0.2/24")] {
            let pid = net.holder.child.id().to_string();
            ip(&["link", "set", end, "netns", &pid]);
            let inside = |args: &[&str]| {
                let out = net
                    .command(Path::new("ip"))
                    .args(args)
                    .output()
                    .expect("run ip");
                assert!(
                    out.status.success(),
                    "ip {args:?} in {pid}: {}",
                    String::from_utf8_lossy(&out.stderr)
                );
            };
            inside(&["addr", "add", address, "dev", end]);
            inside(&["link", "set", end, "up", "multicast", "on"]);
            inside(&["route", "add", "239.0.0.0/8", "dev", end]);
        }
        (a, b)
    }

    /// The network of `holder`, once it sleeps (its setup done).
    fn held(holder: Proc) -> Self {
        let start = std::time::Instant::now();
        loop {
            let comm = std::fs::read_to_string(format!("/proc/{}/comm", holder.child.id()))
                .unwrap_or_default();
            if comm.trim() == "sleep" {
                return Self { holder };
            }
            assert!(
                start.elapsed() < std::time::Duration::from_secs(30),
                "the network namespace was not made (unshare -n needs root):\n{}",
                holder.log_text()
            );
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
    }

    /// `program` in this network.
    pub fn command(&self, program: &Path) -> Command {
        let mut c = Command::new("nsenter");
        c.arg(format!("--net=/proc/{}/ns/net", self.holder.child.id()))
            .arg("--")
            .arg(program);
        c
    }
}

impl Proc {
    /// Starts `command`, stderr to `dir/<log_name>.log`, stdout to
    /// `dir/<log_name>.out`.
    pub fn spawn(mut command: Command, dir: &Path, log_name: &str) -> Self {
        let log = dir.join(format!("{log_name}.log"));
        let child = command
            .stdin(std::process::Stdio::null())
            .stdout(std::fs::File::create(dir.join(format!("{log_name}.out"))).expect("create log"))
            .stderr(std::fs::File::create(&log).expect("create log"))
            .spawn()
            .expect("spawn");
        Self { child, log }
    }
}

/// The sum of a JSON object of counts (`{"reason": n, …}`), as the stats
/// give counts by reason.
/// A drive's transmission as temporal calibration measured it (`measured`,
/// as `registration temporal-calibrate` writes one) against its truth
/// (scale, offset, backlash; offsets in mm, ° for rotation): the scale
/// within 0.5 %, the offset within 0.1 mm (0.1°), the backlash within 0.05
/// mm (0.05°).
pub fn assert_transmission_near(measured: &serde_json::Value, truth: [f64; 3]) {
    let joint = &measured["joint"];
    let off = |key: &str, truth: f64| measured[key].as_f64().unwrap() - truth;
    let (scale, offset, backlash) = (
        off("scale", truth[0]),
        off("offset", truth[1]),
        off("backlash", truth[2]),
    );
    eprintln!(
        "{joint}: scale {scale:+.5}, offset {offset:+.4}, backlash {backlash:+.4} from the truth"
    );
    assert!(
        scale.abs() <= 0.005 * truth[0],
        "{joint}: scale {measured} against {truth:?}"
    );
    assert!(
        offset.abs() <= 0.1,
        "{joint}: offset {measured} against {truth:?}"
    );
    assert!(
        backlash.abs() <= 0.05,
        "{joint}: backlash {measured} against {truth:?}"
    );
}

/// The suite's targets are the identity (tests 1, 5 and 9) and (20, 40, 50)
/// (tests 6 and 7) in the image, with the identity as the Z-frame
/// registration: with `robot_from_zframe` the identity the first is the
/// robot's origin, on the axis, where no needle goes. The Z-frame here sits
/// turned and in front of the needle, so that both are reachable and far
/// apart: the identity at t 3.4 mm, θ 1.4°, L 40.5 mm, and (20, 40, 50) at
/// t 33.6 mm, θ 18.5°, L 81.6 mm; the motions between them stream positions
/// long enough for tests 6 and 7 to stop them.
pub const ZFRAME_IN_FRONT: &str = "[zframe]\nrobot_from_zframe = [[0.737615077960196, -0.5714374559006775, -0.3596988056131619, -28.6], [0.038948208718285415, 0.5678329361920333, -0.8222218639839074, -0.7], [0.6740971990769661, 0.5924736201463281, 0.44109860079951924, 32.0], [0.0, 0.0, 0.0, 1.0]]\n";

/// `guidance run` serving a navigation over OpenIGTLink, its control and
/// viewers' ports picked by the system (written to the run directory's
/// `igtl-port` and `igtl-viewer-port`).
pub const SERVE_THE_NAVIGATION: [&str; 6] = [
    "run",
    "--igtl",
    "0",
    "--igtl-control",
    "--igtl-viewer-port",
    "0",
];

pub fn sum_of(counts: &serde_json::Value) -> u64 {
    counts
        .as_object()
        .expect("counts by reason")
        .values()
        .map(|v| v.as_u64().expect("a count"))
        .sum()
}

/// Debian's stunnel4, the TLS tunnel a Slicer or PLUS computer runs in
/// front of the robot's TLS port. `.ci/run` installs it; on a machine
/// without it the test installs it where it may (as root), and otherwise
/// says what to install.
pub fn need_stunnel() {
    static INSTALLED: OnceLock<()> = OnceLock::new();
    INSTALLED.get_or_init(|| {
        if Path::new("/usr/bin/stunnel4").exists() {
            return;
        }
        assert!(
            rustix::process::geteuid().is_root(),
            "stunnel4 is missing: apt-get install stunnel4"
        );
        for args in [
            &["update", "-qq"][..],
            &["install", "-y", "-qq", "stunnel4"][..],
        ] {
            let out = Command::new("apt-get")
                .args(args)
                .output()
                .expect("run apt-get");
            assert!(
                out.status.success(),
                "apt-get {args:?}: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
    });
}

/// The path of a Python test peer, `tests/python/<script>`.
pub fn python_script(script: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("python")
        .join(script)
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

/// The Python of a virtual environment with the test peers' packages
/// (`tests/python/requirements.txt`: pyigtl, a real OpenIGTLink
/// implementation), made on first use in `target/pyigtl-venv` from the
/// machine's `python3` and PyPI by `tests/python/make-venv` (which CI runs
/// beside its build, so the suite finds it made). Part of the test command,
/// so a fresh machine needs nothing but Python 3 with venv and pip.
pub fn pyigtl_python() -> &'static Path {
    static PYTHON: OnceLock<PathBuf> = OnceLock::new();
    PYTHON.get_or_init(|| {
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("python/make-venv");
        // target/<profile>/deps/<test binary> → target/pyigtl-venv
        let target = bin_dir().parent().expect("target directory");
        let venv = target.join("pyigtl-venv");
        let out = Command::new("sh")
            .arg(&script)
            .arg(&venv)
            .output()
            .expect("run tests/python/make-venv");
        assert!(
            out.status.success(),
            "{} {} failed (Python 3 with venv and pip is needed for the test peers):\n{}",
            script.display(),
            venv.display(),
            String::from_utf8_lossy(&out.stderr)
        );
        venv.join("bin/python")
    })
}

/// A Python test peer (`tests/python/<script>`) run with the pyigtl venv.
pub fn python_peer<S: AsRef<std::ffi::OsStr>>(
    script: &str,
    args: &[S],
    dir: &Path,
    log_name: &str,
) -> Proc {
    let mut command = Command::new(pyigtl_python());
    command.arg(python_script(script)).args(args);
    Proc::spawn(command, dir, log_name)
}

/// The port a launcher wrote to `file` once listening, waiting for it (at
/// most 60 s, then failing with `run`'s log).
pub fn read_port_file(file: &Path, run: &Proc) -> u16 {
    let start = std::time::Instant::now();
    loop {
        if let Some(port) = std::fs::read_to_string(file)
            .ok()
            .and_then(|t| t.trim().parse().ok())
        {
            return port;
        }
        assert!(
            start.elapsed() < std::time::Duration::from_secs(60),
            "no port file {} from the run:\n{}",
            file.display(),
            run.log_text()
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}

/// A TCP port that was free a moment ago (for peers that need one given).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("a free port")
        .port()
}

/// `n` samples of the default simulated robot held at `q` (4 markers, 500 Hz
/// stamps, no tip readings), with the tracker's noise and, where `faults`,
/// its dropouts and spikes.
pub fn simulated_samples(
    q: robot_model::Joints,
    n: usize,
    faults: bool,
) -> Vec<formats::feed::FeedSample> {
    use rand::SeedableRng;
    let plant = simulator::PlantConfig {
        tip_every_s: 0.0,
        spike_fraction: if faults { 0.02 } else { 0.0 },
        dropout_fraction: if faults { 0.05 } else { 0.0 },
        ..simulator::PlantConfig::default()
    };
    let mut rng = rand::rngs::StdRng::seed_from_u64(plant.seed);
    let robot = simulator::synthetic::SyntheticRobot::random(
        &mut rng,
        plant.markers,
        robot_model::ExitAngle::SEED,
    );
    let mut sim = simulator::plant::Simulation::new(robot, plant);
    sim.command(&q);
    (0..n)
        .map(|i| sim.sample(0.002, 1_000_000 + i as u64 * 2_000_000, &mut rng))
        .collect()
}

/// Writes samples as a feed CSV (4 markers, tip and joint columns).
pub fn write_feed(path: &Path, samples: &[formats::feed::FeedSample]) {
    use formats::feed::{FeedLayout, FeedWriter};
    let mut w = FeedWriter::new(
        std::fs::File::create(path).expect("create feed"),
        FeedLayout::new(4).expect("layout").with_tip().with_joints(),
    )
    .expect("feed writer");
    for s in samples {
        w.write(s).expect("write sample");
    }
    w.finish().expect("finish feed");
}

/// Writes `n` samples of the default simulated robot held at `q`, with the
/// tracker's faults (noise, dropouts, spikes), as a feed CSV; returns them.
pub fn write_simulated_feed(
    path: &Path,
    q: robot_model::Joints,
    n: usize,
) -> Vec<formats::feed::FeedSample> {
    let samples = simulated_samples(q, n, true);
    write_feed(path, &samples);
    samples
}

/// A servo that never finishes its target (never close enough, never timed
/// out), so the loop runs as long as its feed does.
pub const ENDLESS_SERVO: &str = "[servo]\ntarget_timeout_s = 600.0\non_target_mm = 0.000001\n";

/// registration and controller running on a calibration of the default
/// robot, with the endless servo of tracking alone, waiting for a feed.
pub struct EndlessLoop {
    /// The run's directory (logs, stats, files).
    pub dir: tempfile::TempDir,
    /// The calibration file.
    pub calibration: PathBuf,
    /// The robot configuration (`ENDLESS_SERVO`).
    pub config: PathBuf,
    /// `registration run`, stats in `registration.json`.
    pub registration: Proc,
    /// `controller run`, stats in `controller.json`.
    pub controller: Proc,
    /// The service prefix. Last, so that it is dropped, and its leftovers
    /// removed, after the processes.
    pub prefix: TestPrefix,
}

impl EndlessLoop {
    /// Starts the two on `targets` (a targets CSV, robot frame).
    pub fn start(name: &str, targets: &str) -> Self {
        let dir = tempfile::tempdir().expect("temp dir");
        let d = dir.path();
        let calibration = calibrate_default_robot(d);
        let config = d.join("robot.toml");
        std::fs::write(&config, ENDLESS_SERVO).expect("write config");
        let target_file = d.join("targets.csv");
        std::fs::write(&target_file, targets).expect("write targets");
        let prefix = unique_prefix(name);
        let show = |p: &Path| p.display().to_string();
        let common = [
            "--prefix".to_string(),
            prefix.clone(),
            "--config".into(),
            show(&config),
            "--calibration".into(),
            show(&calibration),
        ];
        let registration = Proc::start(
            "registration",
            &[
                vec![
                    "run".to_string(),
                    "--stats".into(),
                    show(&d.join("registration.json")),
                ],
                common.to_vec(),
            ]
            .concat(),
            d,
            "registration",
        );
        let controller = Proc::start(
            "controller",
            &[
                vec![
                    "run".to_string(),
                    "--targets".into(),
                    show(&target_file),
                    "--target-frame".into(),
                    "robot".into(),
                    // The feeds these loops replay have no encoders: the
                    // servo of tracking alone, a setpoint per pose.
                    "--servo".into(),
                    "tracking".into(),
                    "--stats".into(),
                    show(&d.join("controller.json")),
                ],
                common.to_vec(),
            ]
            .concat(),
            d,
            "controller",
        );
        Self {
            dir,
            calibration,
            config,
            registration,
            controller,
            prefix,
        }
    }

    /// Runs the simulated robot on the loop for `seconds` (closed through the setpoints).
    pub fn run_sim(&self, seconds: f64) {
        let mut feed = Proc::start(
            "tracker-feed",
            &[
                "sim",
                "--duration",
                &seconds.to_string(),
                "--wait-for-subscribers",
                "1",
                "--prefix",
                &self.prefix,
            ],
            self.dir.path(),
            "feed",
        );
        feed.wait_ok(std::time::Duration::from_secs(60));
    }

    /// Stops both, asserting they end cleanly (the directory stays).
    pub fn stop(&mut self) {
        self.controller.interrupt_ok();
        self.registration.interrupt_ok();
    }
}

/// A test's own subscriber to one service of a run, sleeping on its event.
pub struct Witness<T: std::fmt::Debug + Copy + iceoryx2::prelude::ZeroCopySend + 'static> {
    source: transport::services::IoxSource<T>,
    wake: transport::link::Waiter<transport::services::IoxInputs>,
    node: std::rc::Rc<iceoryx2::prelude::Node<transport::services::Events>>,
}

impl<T: std::fmt::Debug + Copy + iceoryx2::prelude::ZeroCopySend + 'static> Witness<T> {
    /// Subscribes to `service` (a name of `Services`) of the run `prefix`.
    pub fn open(prefix: &str, service: impl Fn(&transport::services::Services) -> String) -> Self {
        let services = transport::services::Services::new(prefix);
        let mut link = transport::services::IoxLink::new(
            &services,
            "test-witness",
            transport::link::WaitMode::Block,
        )
        .expect("witness node");
        let source = link.source::<T>(&service(&services)).expect("subscribe");
        let (node, wake) = link.into_waker();
        Self { source, wake, node }
    }

    /// Sleeps until a sample may have arrived, at most `timeout`.
    pub fn wait(&mut self, timeout: std::time::Duration) {
        use transport::link::Waker;
        self.wake.wait(timeout).expect("wait");
    }

    /// The next sample, if one is waiting.
    pub fn try_receive(&mut self) -> Option<T> {
        use transport::link::Source;
        self.source.try_receive().expect("receive")
    }

    /// Everything waiting now.
    pub fn drain(&mut self) -> Vec<T> {
        std::iter::from_fn(|| self.try_receive()).collect()
    }

    /// The witness's node (for service queries).
    pub fn node(&self) -> &iceoryx2::prelude::Node<transport::services::Events> {
        &self.node
    }
}

/// Runs `guidance run` and, with `watch`, subscribes to its setpoints beside
/// it to see with its own eyes which targets got setpoints. Returns the
/// report and those ids. Without `watch` nothing but the run uses its
/// prefix, and the run must leave nothing of it behind.
pub fn guidance(
    extra: &[&str],
    watch: bool,
) -> (
    serde_json::Value,
    std::collections::BTreeSet<u32>,
    tempfile::TempDir,
) {
    let dir = tempfile::tempdir().unwrap();
    let prefix = unique_prefix("guidance");
    let mut witness = watch.then(|| {
        Witness::<shared_types::wire::JointSetpoint>::open(
            &prefix,
            transport::services::Services::setpoints,
        )
    });
    let report = dir.path().join("report.json");
    let mut args = vec![
        "run".to_string(),
        "--quiet".into(),
        "--prefix".into(),
        prefix.clone(),
        "--report".into(),
        report.display().to_string(),
        "--run-dir".into(),
        dir.path().join("run").display().to_string(),
    ];
    if !extra.contains(&"--duration") {
        args.extend(["--duration".into(), "60".into()]);
    }
    args.extend(extra.iter().map(|s| s.to_string()));
    let mut run = Proc::start("guidance", &args, dir.path(), "guidance");
    let mut seen = std::collections::BTreeSet::new();
    let start = std::time::Instant::now();
    loop {
        match &mut witness {
            Some(witness) => {
                witness.wait(std::time::Duration::from_millis(20));
                seen.extend(witness.drain().iter().map(|sp| sp.target_id));
            }
            None => std::thread::sleep(std::time::Duration::from_millis(20)),
        }
        if run.child.try_wait().unwrap().is_some() {
            break;
        }
        assert!(
            start.elapsed() < std::time::Duration::from_secs(90),
            "guidance run did not finish:\n{}",
            run.log_text()
        );
    }
    let status = run.wait(std::time::Duration::from_secs(1));
    assert!(
        status.success(),
        "guidance run failed ({status}):\n{}",
        run.log_text()
    );
    if !watch {
        assert_no_leftovers(&prefix);
    }
    let text = std::fs::read_to_string(&report).unwrap();
    (serde_json::from_str(&text).unwrap(), seen, dir)
}

/// Target `id` of a report.
pub fn target(report: &serde_json::Value, id: u64) -> &serde_json::Value {
    report["targets"]
        .as_array()
        .unwrap()
        .iter()
        .find(|t| t["id"] == id)
        .unwrap_or_else(|| panic!("no target {id}"))
}

/// Every reachable built-in target (1, 2, 4, 5) converged, its true tip
/// error (the plant's) at most 0.5 mm; target 3 refused.
pub fn every_reachable_target_converged(report: &serde_json::Value) {
    for id in [1, 2, 4, 5] {
        let t = target(report, id);
        assert_eq!(t["converged"], true, "target {id}: {t}");
        let true_error = t["true_error_mm"].as_f64().unwrap();
        assert!(
            true_error <= 0.5,
            "target {id}: true tip error {true_error} mm"
        );
        assert!(
            t["tracked_time_to_converge_s"].as_f64().is_some(),
            "target {id}: {t}"
        );
        // The plant's own time: a tip that ended within tolerance (0.3 mm)
        // came within it for good at some moment.
        if true_error <= 0.3 {
            assert!(
                t["time_to_converge_s"].as_f64().is_some(),
                "target {id}: {t}"
            );
            assert!(t["overshoot_mm"].as_f64().is_some(), "target {id}: {t}");
        }
    }
    assert_eq!(target(report, 3)["reachable"], false);
}

/// Busy threads at normal priority, one per CPU, spinning until dropped:
/// the load a robot's computer always has beside the loop (a viewer
/// rendering, a recorder, a build).
pub struct BusyThreads {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    threads: Vec<std::thread::JoinHandle<()>>,
}

impl BusyThreads {
    /// One busy thread per CPU this process may run on.
    pub fn one_per_cpu() -> Self {
        let n = std::thread::available_parallelism().map_or(2, std::num::NonZero::get);
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let threads = (0..n)
            .map(|_| {
                let stop = stop.clone();
                std::thread::spawn(move || {
                    let mut x = 0u64;
                    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                        x = std::hint::black_box(
                            x.wrapping_mul(6364136223846793005).wrapping_add(1),
                        );
                    }
                })
            })
            .collect();
        Self { stop, threads }
    }
}

impl Drop for BusyThreads {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}
