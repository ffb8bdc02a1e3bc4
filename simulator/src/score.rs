//! How the simulated robot truly did on each target: the plant knows the
//! true needle tip, so it scores what the controller can only estimate.
//!
//! A target's time runs from the first setpoint for it. Per target:
//! - `error_mm`: the true tip error when the target ended (its last setpoint);
//! - `time_to_converge_s`: until the true error came within tolerance for the
//!   last time (and stayed there to the end), so a needle that passes
//!   through and out again has not converged yet;
//! - `overshoot_mm`: the largest true error after it first came within
//!   tolerance (0 if it never left; more than the tolerance if it did).
//!
//! Pure: the caller passes the times and errors.

use std::collections::BTreeMap;

/// One target's truth.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TargetTruth {
    /// The true tip error at the target's last setpoint (mm).
    pub error_mm: f64,
    /// From its first setpoint until it came within tolerance for good (s).
    pub time_to_converge_s: Option<f64>,
    /// The largest true error after it first came within tolerance (mm).
    pub overshoot_mm: Option<f64>,
    #[serde(skip)]
    started_ns: u64,
    #[serde(skip)]
    within_since_ns: Option<u64>,
    #[serde(skip)]
    first_within: bool,
}

/// The truth of every target so far, by id.
#[derive(Debug, Clone, Default)]
pub struct Scorecard {
    on_target_mm: f64,
    targets: BTreeMap<u32, TargetTruth>,
}

impl Scorecard {
    /// A scorecard with the controller's tolerance.
    pub fn new(on_target_mm: f64) -> Self {
        Self {
            on_target_mm,
            targets: BTreeMap::new(),
        }
    }

    /// The true tip error of target `id` at `t_ns` (while it is the target
    /// of the latest setpoint).
    pub fn record(&mut self, id: u32, error_mm: f64, t_ns: u64) {
        let tol = self.on_target_mm;
        let truth = self.targets.entry(id).or_insert(TargetTruth {
            error_mm,
            time_to_converge_s: None,
            overshoot_mm: None,
            started_ns: t_ns,
            within_since_ns: None,
            first_within: false,
        });
        truth.error_mm = error_mm;
        if truth.first_within {
            truth.overshoot_mm = Some(truth.overshoot_mm.unwrap_or(0.0).max(error_mm));
        }
        if error_mm <= tol {
            if truth.within_since_ns.is_none() {
                truth.within_since_ns = Some(t_ns);
                truth.time_to_converge_s = Some((t_ns - truth.started_ns) as f64 / 1e9);
            }
            truth.first_within = true;
            truth.overshoot_mm.get_or_insert(error_mm);
        } else {
            truth.within_since_ns = None;
            truth.time_to_converge_s = None;
        }
    }

    /// Every target's truth so far.
    pub fn targets(&self) -> &BTreeMap<u32, TargetTruth> {
        &self.targets
    }

    /// Each target's truth, as the feed's figures carry it.
    pub fn truth(&self) -> BTreeMap<u32, shared_types::figures::TruthFigures> {
        self.targets
            .iter()
            .map(|(&id, t)| {
                let figures = shared_types::figures::TruthFigures {
                    error_mm: t.error_mm,
                    time_to_converge_s: t.time_to_converge_s,
                    overshoot_mm: t.overshoot_mm,
                };
                (id, figures)
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn a_target_converges_when_it_comes_in_for_good_and_overshoot_is_what_followed() {
        let mut card = Scorecard::new(0.3);
        for (t, e) in [(0, 5.0), (100, 0.2), (200, 0.5), (300, 0.25), (400, 0.1)] {
            card.record(7, e, 1000 * MS + t * MS);
        }
        let truth = card.targets()[&7];
        assert_eq!(
            truth.time_to_converge_s,
            Some(0.3),
            "came in for good at 300 ms"
        );
        assert_eq!(truth.overshoot_mm, Some(0.5));
        assert_eq!(truth.error_mm, 0.1);
        card.record(8, 1.0, 0);
        assert_eq!(card.targets()[&8].time_to_converge_s, None);
        assert_eq!(card.targets()[&8].overshoot_mm, None);
    }
}
