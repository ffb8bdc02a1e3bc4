//! The run's report: completed from what the launcher witnessed, written,
//! and printed.

use super::*;

/// What the processes' own stats cannot say after a restart: targets a
/// killed controller had finished (known from its events), and, since a
/// killed process's counts died with it, the launcher's account of the
/// streams, which covers the whole run.
pub(super) fn complete_from_the_streams(
    report: &mut report::Report,
    watched: &Watched,
    audit: &Audit,
    account: &guidance::audit::AuditSummary,
) {
    let reported: Vec<u32> = report.targets.iter().map(|t| t.id).collect();
    let earlier: Vec<report::TargetReport> = watched
        .target_events
        .iter()
        .filter(|e| !reported.contains(&e.target_id))
        .map(report::TargetReport::from_event)
        .collect();
    report.targets.splice(0..0, earlier);
    if !audit.restarts.is_empty() {
        report.samples = report::SampleReport {
            published: account.published,
            processed: account.processed,
            superseded: account.superseded,
            rejected: account.rejected.clone(),
            lost: account.in_gaps,
            lost_at_end: 0,
        };
    }
}

/// Writes the report JSON to `path`, and each hop's histogram beside it.
pub(super) fn write_report(
    path: &Path,
    report: &report::Report,
    histograms: &BTreeMap<String, Latency>,
) -> Result<()> {
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("cannot create {}", parent.display()))?;
    }
    let text = serde_json::to_string_pretty(report).context("report")?;
    std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))?;
    for (hop, h) in histograms {
        let file = path.with_extension(format!("{hop}.hdr.txt"));
        std::fs::write(&file, h.percentile_distribution())
            .with_context(|| format!("cannot write {}", file.display()))?;
    }
    eprintln!("guidance: report in {}", path.display());
    Ok(())
}

/// Writes the run's tables to stdout. A reader that went away (`guidance run
/// | head`) is not a failure of the run: the report file is still written.
pub(super) fn print_tables(text: &str) -> Result<()> {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    match out.write_all(text.as_bytes()).and_then(|()| out.flush()) {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        other => other.context("cannot write the tables to stdout"),
    }
}
