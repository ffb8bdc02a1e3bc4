//! The front door as a new user meets it: README.md short, its two
//! fresh-machine commands there, every link of it and of the guides found;
//! the guide's by-hand example (docs/guides/the-loop.md) run line by line
//! in the order written, with the built binaries on `PATH`; and the mistake
//! it warns about, a calibration of another robot, which must say why
//! nothing works.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use integration_tests::{Proc, bin_dir, unique_prefix};

/// A file of the repository, by its path from the top.
fn repository_file(path: &str) -> String {
    let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(path);
    std::fs::read_to_string(&file).unwrap_or_else(|e| panic!("{}: {e}", file.display()))
}

/// The shell lines of `file`'s fenced block after `marker`.
fn guide_block(file: &str, marker: &str) -> Vec<String> {
    let guide = repository_file(file);
    let after = guide
        .split_once(marker)
        .unwrap_or_else(|| panic!("{file} has no `{marker}`"))
        .1;
    let block = after
        .split_once("```sh\n")
        .and_then(|(_, rest)| rest.split_once("\n```"))
        .expect("a ```sh block after the marker")
        .0;
    block
        .lines()
        // A comment starts at `  #`; the guide's commands have no `#` of their own.
        .map(|l| {
            l.split_once("  #")
                .map_or(l, |(cmd, _)| cmd)
                .trim()
                .to_string()
        })
        .filter(|l| !l.is_empty())
        .collect()
}

/// `sh -c line` in `dir`, with the workspace's binaries first on `PATH`.
fn shell(line: &str, dir: &Path) -> Command {
    let path = format!(
        "{}:{}",
        bin_dir().display(),
        std::env::var("PATH").unwrap_or_default()
    );
    let mut c = Command::new("sh");
    c.arg("-c").arg(line).current_dir(dir).env("PATH", path);
    c
}

/// `line` started in the background in `dir` (as `line &` would), stderr
/// to `dir/<log>.log`.
fn background(line: &str, dir: &Path, log: &str) -> Proc {
    let log = dir.join(format!("{log}.log"));
    let child = shell(&format!("exec {line}"), dir)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log).expect("log"))
        .spawn()
        .expect("spawn");
    Proc { child, log }
}

fn wait_until_ended(p: &mut Proc, limit: Duration) -> bool {
    let start = Instant::now();
    while start.elapsed() < limit {
        if p.child.try_wait().expect("try_wait").is_some() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    false
}

#[test]
fn the_by_hand_example_runs_as_written_in_the_order_written() {
    let lines = guide_block(
        "docs/guides/the-loop.md",
        "<!-- by hand: run as written by tests/tests/suite/readme.rs -->",
    );
    assert!(lines.len() >= 7, "{lines:?}");
    let dir = tempfile::tempdir().expect("temp dir");
    let d = dir.path();
    // The one change: a prefix of the test's own instead of `demo`.
    let prefix = unique_prefix("readme");
    let mut started: Vec<(String, Proc)> = Vec::new();
    for (i, line) in lines.iter().enumerate() {
        let line = line.replace("--prefix demo", &format!("--prefix {prefix}"));
        if let Some(job) = line.strip_prefix("wait %") {
            // Job control: wait for the job-th command started with `&`.
            let job: usize = job.trim().parse().expect("a job number");
            let (l, p) = &mut started[job - 1];
            assert!(
                wait_until_ended(p, Duration::from_secs(60)),
                "`{l}` did not end"
            );
        } else if let Some(cmd) = line.strip_suffix('&') {
            let p = background(cmd, d, &format!("line-{i}"));
            started.push((line.clone(), p));
        } else {
            let out = shell(&line, d).output().expect("run");
            assert!(
                out.status.success(),
                "`{line}` failed ({}):\n{}",
                out.status,
                String::from_utf8_lossy(&out.stderr)
            );
        }
    }
    let by = |name: &str| {
        started
            .iter()
            .position(|(l, _)| l.starts_with(name))
            .unwrap_or_else(|| panic!("no `{name}` line"))
    };
    let (controller, recorder, registration) = (
        by("controller run"),
        by("tracker-feed record"),
        by("registration run"),
    );
    // The recorder ends a second after the feed; the controller when its
    // targets are done, or else on Ctrl-C like registration.
    assert!(wait_until_ended(
        &mut started[recorder].1,
        Duration::from_secs(30)
    ));
    if !wait_until_ended(&mut started[controller].1, Duration::from_secs(5)) {
        started[controller].1.interrupt_ok();
    }
    started[registration].1.interrupt_ok();
    for (line, p) in &mut started {
        let status = p.wait(Duration::from_secs(10));
        assert!(status.success(), "`{line}`: {status}\n{}", p.log_text());
    }
    let controller_log = started[controller].1.log_text();
    for id in [1, 2] {
        assert!(
            controller_log.contains(&format!("controller: target {id} ")),
            "target {id} not reported:\n{controller_log}"
        );
    }
    assert!(
        !controller_log.contains("every pose refused"),
        "the example's calibration is of the simulated robot:\n{controller_log}"
    );
    let recorder_log = started[recorder].1.log_text();
    let recorded = formats::feed::read_feed_file(&d.join("recorded.csv"))
        .expect("recorded.csv")
        .1;
    assert!(!recorded.is_empty());
    assert!(
        recorder_log.contains(&format!(
            "wrote {0} of {0} samples received",
            recorded.len()
        )),
        "{recorder_log}"
    );
    let poses = std::fs::read_to_string(d.join("poses.csv")).expect("poses.csv");
    assert_eq!(
        poses.lines().count(),
        recorded.len() + 1,
        "a pose row for every recorded sample, and the header"
    );
}

#[test]
fn a_calibration_of_another_robot_says_why_in_registration_and_controller() {
    let dir = tempfile::tempdir().expect("temp dir");
    let d = dir.path();
    let prefix = unique_prefix("other-robot");
    let run = |line: &str| {
        let out = shell(line, d).output().expect("run");
        assert!(
            out.status.success(),
            "`{line}`: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    };
    // The guide's calibration section records seed 7; the simulator is seed 1.
    run("tracker-feed synth-calibration --out-dir rec --seed 7");
    run(
        "registration calibrate --sweep rec/sweep_1.csv --sweep rec/sweep_2.csv --sweep rec/sweep_3.csv --needle rec/needle.csv --out calibration.json",
    );
    std::fs::write(d.join("targets.csv"), "id,x_mm,y_mm,z_mm\n1,-40,0,50\n").expect("targets");
    let mut registration = background(
        &format!("registration run --calibration calibration.json --prefix {prefix}"),
        d,
        "registration",
    );
    let mut controller = background(
        &format!(
            "controller run --calibration calibration.json --targets targets.csv --target-frame robot --prefix {prefix}"
        ),
        d,
        "controller",
    );
    let mut feed = background(
        &format!("tracker-feed sim --prefix {prefix} --wait-for-subscribers 1 --duration 3"),
        d,
        "feed",
    );
    feed.wait_ok(Duration::from_secs(60));
    controller.interrupt_ok();
    registration.interrupt_ok();
    let cause =
        "the calibration's marker model or base does not match this robot, or the base moved";
    let reg = registration.log_text();
    let said: Vec<&str> = reg
        .lines()
        .filter(|l| l.contains("every pose refused"))
        .collect();
    assert_eq!(said.len(), 1, "said once per spell:\n{reg}");
    assert!(
        said[0].contains("fre_too_high") && said[0].contains(cause),
        "{reg}"
    );
    let ctl = controller.log_text();
    let line = ctl
        .lines()
        .find(|l| l.starts_with("controller: target 1 not converged"))
        .unwrap_or_else(|| panic!("{ctl}"));
    assert!(
        line.contains("every pose refused")
            && line.contains("fre_too_high")
            && line.contains(cause),
        "{line}"
    );
}

/// The front door: README.md fits a newcomer's five minutes (at most 250
/// lines), names the two commands of a fresh machine, and every relative
/// link in it, the guides, the design's documents and the decisions leads
/// to a file that exists.
#[test]
fn the_readme_is_short_and_every_link_of_it_and_the_docs_is_found() {
    let readme = repository_file("README.md");
    let lines = readme.lines().count();
    assert!(lines <= 250, "README.md has {lines} lines");
    for command in [
        "cargo run --release -p guidance -- run",
        "cargo test --workspace",
    ] {
        assert!(
            readme.contains(&format!("```sh\n{command}\n```")),
            "no `{command}` block"
        );
    }
    let top = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let markdown_in = |dir: &str| -> Vec<String> {
        std::fs::read_dir(top.join(dir))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|name| name.ends_with(".md"))
            .map(|name| format!("{dir}/{name}"))
            .collect()
    };
    let guides = markdown_in("docs/guides");
    assert!(guides.len() >= 6, "{guides:?}");
    let mut missing = Vec::new();
    let docs = ["README.md".to_string(), "BENCHMARKS.md".to_string()]
        .into_iter()
        .chain(guides)
        .chain(markdown_in("docs"))
        .chain(markdown_in("docs/decisions"));
    for file in docs {
        let text = repository_file(&file);
        let dir = top.join(&file).parent().unwrap().to_path_buf();
        for link in text.split("](").skip(1) {
            let Some(target) = link.split(')').next() else {
                continue;
            };
            let target = target.split('#').next().unwrap_or_default();
            if target.is_empty() || target.contains("://") {
                continue;
            }
            if !dir.join(target).exists() {
                missing.push(format!("{file}: {target}"));
            }
        }
    }
    assert!(missing.is_empty(), "links to nothing: {missing:?}");
}

/// The decisions are records (docs/decisions/NNNN-title.md): numbered
/// from 0001 without a gap, each with its title and status, listed once in
/// the index; a record superseded by another is named by that one as
/// superseded, and the other way round, so a status cannot point at a
/// record that does not say it.
#[test]
fn every_decision_is_a_record_with_a_status_and_the_index_lists_it() {
    let top = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let dir = top.join("docs/decisions");
    let mut records: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|name| name != "README.md")
        .collect();
    records.sort();
    assert!(records.len() >= 100, "{records:?}");
    let index = repository_file("docs/decisions/README.md");
    let status_of = |text: &str| -> String {
        text.lines()
            .find_map(|l| l.strip_prefix("- Status: "))
            .unwrap_or_default()
            .to_string()
    };
    let mut wrong = Vec::new();
    for (i, name) in records.iter().enumerate() {
        let number = format!("{:04}", i + 1);
        if !(name.starts_with(&format!("{number}-")) && name.ends_with(".md")) {
            wrong.push(format!("{name}: expected record {number}-….md"));
            continue;
        }
        let text = repository_file(&format!("docs/decisions/{name}"));
        if !text.starts_with(&format!("# {number}. ")) {
            wrong.push(format!("{name}: its first line is not `# {number}. Title`"));
        }
        let status = status_of(&text);
        if !(status.starts_with("accepted") || status.starts_with("superseded by ")) {
            wrong.push(format!("{name}: status `{status}`"));
        }
        if index.matches(&format!("]({name})")).count() != 1 {
            wrong.push(format!("{name}: not listed once in the index"));
        }
        // Each "superseded … by [NNNN](file)" is answered by that file's
        // "supersedes [this]".
        let by = status
            .split("supersedes")
            .next()
            .unwrap_or_default()
            .split("](")
            .skip(1)
            .filter_map(|l| l.split(')').next());
        for other in by {
            let theirs = std::fs::read_to_string(dir.join(other)).unwrap_or_default();
            let their_status = status_of(&theirs);
            let (_, supersedes) = their_status.split_once("supersedes").unwrap_or_default();
            if !supersedes.contains(&format!("]({name})")) {
                wrong.push(format!(
                    "{name}: superseded by {other}, which does not say so"
                ));
            }
        }
    }
    assert!(wrong.is_empty(), "{wrong:#?}");
}
