//! The house keeps its shape: crates in floors that only look down, no
//! import circle between the files of a crate, and one build of each crate
//! for the launcher, its process binaries and the tests alike.
//!
//! These read the workspace as cargo sees it (`cargo metadata`, `cargo
//! tree`) and the sources as written, so a new dependency upward, a new
//! circle or a feature that splits the build fails here, by name.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::Command;

/// The floors, lowest first (docs/design.md, "Layout").
const FLOORS: [&[&str]; 4] = [
    &[
        "shared-types",
        "formats",
        "transport",
        "robot-model",
        "drive-host",
        "igtl",
        "simulator",
    ],
    &[
        "tracker-feed",
        "registration",
        "controller",
        "workflow",
        "igtl-bridge",
        "ros-bridge",
    ],
    &["guidance", "bench"],
    &["integration-tests"],
];

/// Dependencies within a floor that the design names: formats, transport
/// and the drive host carry shared-types' payloads, the host takes its
/// bounds from the robot's configuration, a calibration file holds the
/// drives' measured transmissions (robot-model's), the simulator is built
/// from the robot model and writes its recordings and truth in the
/// formats' files, the bridge serves the workflow's phase
/// machine, and `guidance bench` is a call into the benchmark. Any other edge
/// within a floor fails the test.
const SIDEWAYS: [(&str, &str); 10] = [
    ("formats", "shared-types"),
    ("formats", "robot-model"),
    ("transport", "shared-types"),
    ("drive-host", "shared-types"),
    ("drive-host", "robot-model"),
    ("simulator", "shared-types"),
    ("simulator", "formats"),
    ("simulator", "robot-model"),
    ("igtl-bridge", "workflow"),
    ("guidance", "bench"),
];

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("workspace root")
        .to_path_buf()
}

fn cargo(args: &[&str]) -> String {
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let out = Command::new(cargo)
        .current_dir(workspace())
        .args(args)
        .output()
        .expect("run cargo");
    assert!(
        out.status.success(),
        "cargo {args:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("cargo prints UTF-8")
}

fn floor_of(name: &str) -> usize {
    FLOORS
        .iter()
        .position(|f| f.contains(&name))
        .unwrap_or_else(|| {
            panic!("crate {name} is on no floor: add it to FLOORS and to docs/design.md")
        })
}

/// Each workspace crate with its workspace dependencies (normal and dev), and
/// its manifest's directory.
fn workspace_crates() -> BTreeMap<String, (PathBuf, BTreeSet<String>)> {
    let meta: serde_json::Value =
        serde_json::from_str(&cargo(&["metadata", "--format-version", "1", "--no-deps"]))
            .expect("cargo metadata is JSON");
    let packages = meta["packages"].as_array().expect("packages");
    let names: BTreeSet<String> = packages
        .iter()
        .map(|p| p["name"].as_str().expect("name").to_string())
        .collect();
    packages
        .iter()
        .map(|p| {
            let deps = p["dependencies"]
                .as_array()
                .expect("dependencies")
                .iter()
                .map(|d| d["name"].as_str().expect("dependency name").to_string())
                .filter(|d| names.contains(d))
                .collect();
            let dir = Path::new(p["manifest_path"].as_str().expect("manifest_path"))
                .parent()
                .expect("manifest directory")
                .to_path_buf();
            (p["name"].as_str().expect("name").to_string(), (dir, deps))
        })
        .collect()
}

#[test]
fn crates_stand_at_the_top_level_in_floors_that_only_look_down() {
    let root = workspace();
    let crates = workspace_crates();
    let mut wrong = Vec::new();
    for (name, (dir, deps)) in &crates {
        let expected = if name == "integration-tests" {
            root.join("tests")
        } else {
            root.join(name)
        };
        if *dir != expected {
            wrong.push(format!(
                "{name} lives in {}, not {}",
                dir.display(),
                expected.display()
            ));
        }
        for dep in deps {
            let (from, to) = (floor_of(name), floor_of(dep));
            let sideways_named = SIDEWAYS.contains(&(name.as_str(), dep.as_str()));
            if to > from || (to == from && !sideways_named) {
                wrong.push(format!(
                    "{name} (floor {from}) depends on {dep} (floor {to})"
                ));
            }
        }
    }
    // Every crate the design names is there.
    for name in FLOORS.iter().flat_map(|f| f.iter()) {
        if !crates.contains_key(*name) {
            wrong.push(format!("{name} is on a floor but not in the workspace"));
        }
    }
    assert!(wrong.is_empty(), "{}", wrong.join("\n"));
}

/// The top-level modules of a crate's `src` (a file or a directory each),
/// with the files that make each up.
fn modules(src: &Path) -> BTreeMap<String, Vec<PathBuf>> {
    let mut modules = BTreeMap::new();
    for entry in std::fs::read_dir(src).expect("read src") {
        let path = entry.expect("dir entry").path();
        let name = path
            .file_stem()
            .and_then(|s| s.to_str())
            .expect("UTF-8 file name")
            .to_string();
        if path.is_dir() {
            modules.insert(name, rust_files(&path));
        } else if path.extension().is_some_and(|x| x == "rs") && name != "lib" && name != "main" {
            modules.insert(name, vec![path]);
        }
    }
    modules
}

/// Every `.rs` file below `dir`.
fn rust_files(dir: &Path) -> Vec<PathBuf> {
    let mut files = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for e in std::fs::read_dir(&dir).expect("read dir") {
            let p = e.expect("dir entry").path();
            if p.is_dir() {
                stack.push(p);
            } else if p.extension().is_some_and(|x| x == "rs") {
                files.push(p);
            }
        }
    }
    files
}

/// The module names after `prefix` (`crate::` or `super::`) on a line.
fn named_after<'a>(line: &'a str, prefix: &str) -> impl Iterator<Item = &'a str> {
    line.match_indices(prefix).filter_map(move |(at, _)| {
        let preceded_by_word = line[..at]
            .chars()
            .next_back()
            .is_some_and(|c| c.is_alphanumeric() || c == '_');
        let rest = &line[at + prefix.len()..];
        let end = rest
            .find(|c: char| !(c.is_alphanumeric() || c == '_'))
            .unwrap_or(rest.len());
        (!preceded_by_word && end > 0).then(|| &rest[..end])
    })
}

/// A circle among `edges`, as the modules in order, if there is one.
fn circle(edges: &BTreeMap<String, BTreeSet<String>>) -> Option<Vec<String>> {
    fn visit(
        at: &str,
        edges: &BTreeMap<String, BTreeSet<String>>,
        path: &mut Vec<String>,
        done: &mut BTreeSet<String>,
    ) -> Option<Vec<String>> {
        if let Some(start) = path.iter().position(|p| p == at) {
            let mut found = path[start..].to_vec();
            found.push(at.to_string());
            return Some(found);
        }
        if done.contains(at) {
            return None;
        }
        path.push(at.to_string());
        for next in &edges[at] {
            if let Some(found) = visit(next, edges, path, done) {
                return Some(found);
            }
        }
        path.pop();
        done.insert(at.to_string());
        None
    }
    let mut done = BTreeSet::new();
    edges
        .keys()
        .find_map(|m| visit(m, edges, &mut Vec::new(), &mut done))
}

#[test]
fn no_crate_has_an_import_circle_between_its_files() {
    let mut circles = Vec::new();
    for (name, (dir, _)) in workspace_crates() {
        let src = dir.join("src");
        if !src.is_dir() {
            continue;
        }
        let modules = modules(&src);
        let mut edges: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
        for (module, files) in &modules {
            let uses = edges.entry(module.clone()).or_default();
            for file in files {
                let text = std::fs::read_to_string(file).expect("read source");
                for line in text.lines().map(str::trim).filter(|l| !l.starts_with("//")) {
                    let mut named: Vec<&str> = named_after(line, "crate::").collect();
                    // In a one-file module `super` is the crate root.
                    if files.len() == 1 {
                        named.extend(named_after(line, "super::"));
                    }
                    for other in named {
                        if other != module && modules.contains_key(other) {
                            uses.insert(other.to_string());
                        }
                    }
                }
            }
        }
        if let Some(found) = circle(&edges) {
            circles.push(format!("{name}: {}", found.join(" → ")));
        }
    }
    assert!(
        circles.is_empty(),
        "import circles:\n{}",
        circles.join("\n")
    );
}

#[test]
fn the_circle_finder_finds_a_circle() {
    // The shape shared-types had before transport moved out of it.
    let edges: BTreeMap<String, BTreeSet<String>> = [
        ("link", &["transport"][..]),
        ("transport", &["link", "placement"][..]),
        ("placement", &["link"][..]),
        ("wire", &[][..]),
    ]
    .into_iter()
    .map(|(m, to)| (m.to_string(), to.iter().map(|s| s.to_string()).collect()))
    .collect();
    let found = circle(&edges).expect("a circle");
    assert_eq!(found.first(), found.last());
    assert!(found.len() >= 3, "{found:?}");
    assert_eq!(
        named_after(
            "use crate::link::{Sink}; x = crate::clock::now(); mycrate::no",
            "crate::"
        )
        .collect::<Vec<_>>(),
        ["link", "clock"]
    );
}

/// Each package of a build with the features cargo resolves for it. Only
/// normal edges: a build script's dependencies are compiled apart from the
/// code's whatever their features, so they are not a second build of it.
fn resolved_features(args: &[&str]) -> BTreeMap<String, String> {
    let mut all = vec!["tree", "--locked", "--prefix", "none", "-f", "{p}|{f}"];
    all.extend_from_slice(args);
    cargo(&all)
        .lines()
        .filter_map(|l| {
            let (package, features) = l.trim_end_matches(" (*)").split_once('|')?;
            Some((package.trim().to_string(), features.trim().to_string()))
        })
        .collect()
}

#[test]
fn the_launcher_its_processes_and_the_tests_build_each_crate_once() {
    // What README's `cargo run --release -p guidance -- run` builds first.
    let launcher = resolved_features(&["-p", "guidance", "-e", "normal"]);
    // What the launcher then builds (guidance::build_binaries).
    let mut processes_args = vec!["-e", "normal"];
    for p in guidance::PROCESS_PACKAGES {
        processes_args.extend(["-p", p.name()]);
    }
    let processes = resolved_features(&processes_args);
    // What `cargo test --workspace` builds, dev-dependencies included.
    let tests = resolved_features(&["--workspace", "-e", "normal,dev"]);
    assert!(
        launcher.len() > 20,
        "cargo tree printed too little: {launcher:?}"
    );
    let mut split = Vec::new();
    for (package, features) in &processes {
        for (build, other) in [("the launcher's", &launcher), ("the tests'", &tests)] {
            if let Some(theirs) = other.get(package)
                && theirs != features
            {
                split.push(format!(
                    "{package}: [{features}] for the process binaries, [{theirs}] in {build} build"
                ));
            }
        }
        if !launcher.contains_key(package) && !package.starts_with("igtl-bridge ") {
            split.push(format!(
                "{package} is built for the process binaries but not for the launcher"
            ));
        }
    }
    assert!(
        split.is_empty(),
        "a crate would compile twice (give the workspace dependency the union of its features):\n{}",
        split.join("\n")
    );
}

/// Lines from each `impl` at the start of a line to its closing brace, with
/// where it starts. Strings, characters and comments are set aside before
/// the braces are counted.
fn impl_blocks(text: &str) -> Vec<(usize, usize)> {
    let lines: Vec<String> = text.lines().map(code_of).collect();
    let mut blocks = Vec::new();
    for (start, line) in lines.iter().enumerate() {
        let head = line.trim_start();
        if !(head.starts_with("impl ") || head.starts_with("impl<")) {
            continue;
        }
        let mut depth = 0i64;
        let mut opened = false;
        for (end, l) in lines.iter().enumerate().skip(start) {
            for c in l.chars() {
                match c {
                    '{' => {
                        depth += 1;
                        opened = true;
                    }
                    '}' => depth -= 1,
                    _ => {}
                }
            }
            if opened && depth <= 0 {
                blocks.push((start + 1, end - start + 1));
                break;
            }
        }
    }
    blocks
}

/// A line with its string and character literals emptied and its `//`
/// comment cut.
fn code_of(line: &str) -> String {
    let mut out = String::new();
    let mut chars = line.chars().peekable();
    let mut in_string = false;
    while let Some(c) = chars.next() {
        match (in_string, c) {
            (true, '\\') => {
                chars.next();
            }
            (true, '"') => in_string = false,
            (true, _) => {}
            (false, '"') => in_string = true,
            (false, '/') if chars.peek() == Some(&'/') => break,
            (false, '\'') => {
                // A character literal ('{', '\n'), not a lifetime ('a).
                let rest: String = chars.clone().take(3).collect();
                if rest.starts_with('\\') {
                    chars.nth(2);
                } else if rest.chars().nth(1) == Some('\'') {
                    chars.nth(1);
                }
            }
            (false, _) => out.push(c),
        }
    }
    out
}

/// The longest an `impl` block may be (design.md, "Read in one sitting"): past it, a
/// reader cannot find a job by its name.
const IMPL_LINES_AT_MOST: usize = 400;

#[test]
fn no_impl_block_is_longer_than_a_reader_can_hold() {
    let mut long = Vec::new();
    for (name, (dir, _)) in workspace_crates() {
        let src = dir.join("src");
        if !src.is_dir() {
            continue;
        }
        // Every file, lib.rs and main.rs among them.
        for file in rust_files(&src) {
            let text = std::fs::read_to_string(&file).expect("read source");
            for (line, length) in impl_blocks(&text) {
                if length > IMPL_LINES_AT_MOST {
                    long.push(format!("{name}: {}:{line}: {length} lines", file.display()));
                }
            }
        }
    }
    assert!(
        long.is_empty(),
        "impl blocks over {IMPL_LINES_AT_MOST} lines:\n{}",
        long.join("\n")
    );
}

#[test]
fn impl_blocks_are_measured_to_their_closing_brace() {
    let text = "impl A {\n    fn f() { let s = \"}\"; let c = '{'; }\n    // }\n}\nimpl<T> B<T> for C {}\n";
    assert_eq!(impl_blocks(text), [(1, 4), (5, 1)]);
}

/// Where unsafe code may be: the workspace denies it, and one module allows
/// it, for the C library's POSIX timers (design.md, "Unsafe code").
const UNSAFE_ALLOWED_IN: &str = "transport/src/alarm.rs";

#[test]
fn unsafe_code_is_allowed_in_one_module_only() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("workspace root");
    let manifest = std::fs::read_to_string(root.join("Cargo.toml")).expect("read Cargo.toml");
    assert!(
        manifest.contains("unsafe_code = \"deny\""),
        "the workspace denies unsafe code"
    );
    // Spelt in two pieces, so that this file does not match itself.
    let allow = ["allow(", "unsafe_code)"].concat();
    let mut allowed = Vec::new();
    for (_, (dir, _)) in workspace_crates() {
        for file in rust_files(&dir) {
            let text = std::fs::read_to_string(&file).expect("read source");
            if text.contains(&allow) {
                let rel = file.strip_prefix(root).expect("in the workspace");
                allowed.push(rel.display().to_string());
            }
        }
    }
    assert_eq!(allowed, vec![UNSAFE_ALLOWED_IN.to_string()]);
}

/// The one home of the drives' safety rules (design.md, "The drive seam").
const DRIVE_HOST: &str = "drive-host";

/// Where setpoints are made or defined, not taken by a drive: the
/// controller's `drives_off` is its own record that it sent EMERGENCY (it
/// refuses a motion then), and shared-types defines the statuses.
const COMMANDERS: [&str; 2] = ["controller", "shared-types"];

/// What in `text` (a source file's) keeps a drive rule of the host's: a
/// check of a sequence, or a drives-off latch, in a file that takes
/// setpoints to a drive. A viewer's own sequence check (the bridges') is
/// not one: it commands nothing.
fn drive_rules_kept_in(text: &str) -> Vec<String> {
    let code: Vec<String> = text
        .lines()
        .take_while(|l| !l.starts_with("#[cfg(test)]"))
        .map(code_of)
        .collect();
    let has = |word: &str| code.iter().any(|l| l.contains(word));
    let takes_setpoints = has("JointSetpoint");
    let drives =
        has("Drive for ") || has("DriveHost") || has("driver_command") || has("sim.command(");
    let mut kept = Vec::new();
    if takes_setpoints && drives {
        for (n, line) in code.iter().enumerate() {
            let latch = [
                "drives_off:",
                "drives_off =",
                "drives_off |=",
                "mut drives_off",
            ]
            .iter()
            .any(|w| line.contains(w));
            let sequence = line.contains("SequenceTracker") || line.contains("SequenceCheck");
            if latch || sequence {
                kept.push(format!("line {}: {}", n + 1, line.trim()));
            }
        }
    }
    kept
}

/// Every line `find` finds in the sources of the crates `skip` does not
/// name, with its file.
fn found_in_crates(skip: impl Fn(&str) -> bool, find: fn(&str) -> Vec<String>) -> Vec<String> {
    let root = workspace();
    let mut found = Vec::new();
    for (name, (dir, _)) in workspace_crates() {
        if skip(&name) {
            continue;
        }
        for file in rust_files(&dir.join("src")) {
            let text = std::fs::read_to_string(&file).expect("read source");
            for line in find(&text) {
                let rel = file.strip_prefix(&root).unwrap_or(&file);
                found.push(format!("{}: {line}", rel.display()));
            }
        }
    }
    found
}

#[test]
fn the_drives_rules_are_kept_once_in_the_drive_host() {
    let root = workspace();
    let elsewhere = found_in_crates(
        |name| name == DRIVE_HOST || COMMANDERS.contains(&name),
        drive_rules_kept_in,
    );
    assert!(
        elsewhere.is_empty(),
        "a drive rule kept outside {DRIVE_HOST}:\n{}",
        elsewhere.join("\n")
    );
    // And the host keeps them.
    let host = std::fs::read_to_string(root.join(DRIVE_HOST).join("src/lib.rs")).expect("host");
    assert!(host.contains("SequenceTracker") && host.contains("drives_off: bool"));
}

/// What in `text` (a source file's code, its tests left out) judges the
/// drives' readings for a fault: a fault mark made, or the monitor's
/// judging calls.
fn fault_judged_in(text: &str) -> Vec<String> {
    code_lines_where(text, |l| {
        l.contains("FaultMark {") || l.contains(".reading(") && l.contains("monitor")
    })
}

/// The lines of `text`'s code (its tests and comments left out) that
/// `found` finds, numbered.
fn code_lines_where(text: &str, found: impl Fn(&str) -> bool) -> Vec<String> {
    text.lines()
        .take_while(|l| !l.starts_with("#[cfg(test)]"))
        .map(code_of)
        .enumerate()
        .filter(|(_, l)| found(l))
        .map(|(n, l)| format!("line {}: {}", n + 1, l.trim()))
        .collect()
}

#[test]
fn the_drives_fault_rules_judge_at_the_drive_host_alone() {
    let root = workspace();
    // shared-types defines the mark the host writes.
    let elsewhere = found_in_crates(
        |name| name == DRIVE_HOST || name == "shared-types",
        fault_judged_in,
    );
    assert!(
        elsewhere.is_empty(),
        "a fault judged outside {DRIVE_HOST}:\n{}",
        elsewhere.join("\n")
    );
    // The monitor's judging is the host's own: no crate above can call it.
    let rules =
        std::fs::read_to_string(root.join(DRIVE_HOST).join("src/faults.rs")).expect("rules");
    assert!(rules.contains("pub(crate) fn reading(") && rules.contains("pub(crate) fn check("));
    assert_eq!(
        fault_judged_in("let m = FaultMark {\n    fault,\n};\nself.monitor.reading(s, c, t);\n")
            .len(),
        2
    );
}

/// What in `text` (its tests left out) puts a drive's reading or command
/// through its transmission.
fn transmission_applied_in(text: &str) -> Vec<String> {
    code_lines_where(text, |l| {
        l.contains("joint_from_actuator(") || l.contains("actuator_from_joint(")
    })
}

#[test]
fn the_transmissions_are_applied_at_the_drive_host_alone() {
    // robot-model defines them; the host applies them.
    let elsewhere = found_in_crates(
        |name| name == DRIVE_HOST || name == "robot-model",
        transmission_applied_in,
    );
    assert!(
        elsewhere.is_empty(),
        "a transmission applied outside {DRIVE_HOST}:\n{}",
        elsewhere.join("\n")
    );
    let host = std::fs::read_to_string(workspace().join(DRIVE_HOST).join("src/transmissions.rs"))
        .expect("the host's transmissions");
    assert_eq!(transmission_applied_in(&host).len(), 2);
}

#[test]
fn a_second_latch_or_sequence_check_beside_a_drive_is_found() {
    // What ros-bridge's driver link held before the host.
    let before = "use shared_types::wire::JointSetpoint;\nstruct DriverLink {\n    drives_off: bool,\n}\nfn command(&mut self, s: &[JointSetpoint]) { self.driver_command(&j); }\n";
    assert_eq!(drive_rules_kept_in(before), ["line 3: drives_off: bool,"]);
    let sequence = "fn f(sp: JointSetpoint) { let mut seq = SequenceTracker::default(); s.sim.command(&j); }\n";
    assert_eq!(drive_rules_kept_in(sequence).len(), 1);
    // A viewer's sequence check commands nothing; a test is not the code.
    let viewer = "fn on_setpoints(s: &[JointSetpoint]) { let t = SequenceTracker::default(); }\n";
    assert!(drive_rules_kept_in(viewer).is_empty());
    let test =
        "impl Drive for X {}\n#[cfg(test)]\nmod tests { let drives_off = true; JointSetpoint }\n";
    assert!(drive_rules_kept_in(test).is_empty());
}

/// Where the processes' and the launcher's contracts are written: the
/// stats and figures every process writes (shared-types), the launcher's
/// report and its run section, and what the launcher reads of the
/// calibration binaries' `--json` output.
const CONTRACTS: [&str; 4] = [
    "shared-types/src",
    "guidance/src/report.rs",
    "guidance/src/run_section.rs",
    "guidance/src/calibration_step.rs",
];

/// The lines of `text` (a source file's code, its tests left out) that
/// hold an untyped JSON value: a field any key fits into, which a renamed
/// key leaves silently empty.
fn untyped_json_in(text: &str) -> Vec<String> {
    code_lines_where(text, |l| l.contains("json::Value") || l.contains("json!("))
}

#[test]
fn the_contracts_between_the_processes_and_the_launcher_are_typed() {
    let root = workspace();
    let mut untyped = Vec::new();
    for contract in CONTRACTS {
        let path = root.join(contract);
        let files = if path.is_dir() {
            rust_files(&path)
        } else {
            vec![path]
        };
        for file in files {
            if file.file_name().is_some_and(|n| n == "tests.rs") {
                continue;
            }
            let text = std::fs::read_to_string(&file).expect("read source");
            for line in untyped_json_in(&text) {
                let rel = file.strip_prefix(&root).unwrap_or(&file);
                untyped.push(format!("{}: {line}", rel.display()));
            }
        }
    }
    assert!(
        untyped.is_empty(),
        "an untyped JSON value in a contract:\n{}",
        untyped.join("\n")
    );
}

#[test]
fn an_untyped_json_value_is_found_but_not_in_tests_or_comments() {
    let field =
        "pub struct S {\n    /// Not a serde_json::Value.\n    pub extra: serde_json::Value,\n}\n";
    assert_eq!(
        untyped_json_in(field),
        ["line 3: pub extra: serde_json::Value,"]
    );
    assert_eq!(untyped_json_in("let v = json!({ \"k\": 1 });\n").len(), 1);
    let test = "pub struct S;\n#[cfg(test)]\nmod tests { let v: serde_json::Value = x; }\n";
    assert!(untyped_json_in(test).is_empty());
}

/// The longest a source file may be (design.md, "Read in one sitting")
/// unless its top says why it is one job all the same.
const MOST_LINES: usize = 800;

/// What a longer file's top says, in its `//!` lines.
const LONG_FILE_NOTE: &str = "One job, longer than 800 lines:";

/// Whether `path` is a test's file: the test crate's, a crate's `tests/`,
/// or a module of tests (`tests.rs`, `*_tests.rs`).
fn is_test_file(root: &Path, path: &Path) -> bool {
    let rel = path.strip_prefix(root).unwrap_or(path);
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
    rel.starts_with("tests")
        || rel.components().any(|c| c.as_os_str() == "tests")
        || name == "tests.rs"
        || name.ends_with("_tests.rs")
}

#[test]
fn no_source_file_is_longer_than_a_reader_can_hold_unless_it_says_why() {
    let root = workspace();
    let mut long = Vec::new();
    for (_, (dir, _)) in workspace_crates() {
        for file in rust_files(&dir) {
            if is_test_file(&root, &file) || file.starts_with(root.join("target")) {
                continue;
            }
            let text = std::fs::read_to_string(&file).expect("read source");
            let lines = text.lines().count();
            let says_why = text
                .lines()
                .take_while(|l| l.starts_with("//!") || l.trim().is_empty())
                .any(|l| l.contains(LONG_FILE_NOTE));
            if lines > MOST_LINES && !says_why {
                let rel = file.strip_prefix(&root).unwrap_or(&file);
                long.push(format!("{}: {lines} lines", rel.display()));
            }
        }
    }
    assert!(
        long.is_empty(),
        "longer than {MOST_LINES} lines, and not saying why at the top (`//! {LONG_FILE_NOTE} …`):\n{}",
        long.join("\n")
    );
    // And the test's own notion of a test file.
    assert!(is_test_file(&root, &root.join("bench/tests/no_alloc.rs")));
    assert!(is_test_file(
        &root,
        &root.join("igtl-bridge/src/server_tests.rs")
    ));
    assert!(!is_test_file(&root, &root.join("guidance/src/run/mod.rs")));
}
