//! The needle in tissue, per target (design §10): what the controller's
//! needle strategy did (`extra.needle` of its stats: each insertion, the
//! bend it learned and the miss it predicted) joined with what the plant
//! lived (the feed's figures: each insertion's true curvature, deflection,
//! sweep and the target's displacement, and the true tip error of each
//! motion). Pure: the caller passes the figures.

use std::collections::BTreeMap;

use serde::Serialize;
use shared_types::figures::{NeedleFigures, TissueInsertion, TruthFigures};

/// One insertion of a target.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct NeedleInsertion {
    /// 1 for the target's first.
    pub attempt: u32,
    /// The motion's id with the controller.
    pub id: u32,
    /// The true tip error against the pushed target as the insertion ended
    /// (drawn back, or on target) (mm).
    pub true_error_mm: Option<f64>,
    /// The curvature the tissue gave it (1/mm).
    pub true_curvature_per_mm: Option<f64>,
    /// The curvature the strategy estimated from the tip readings (1/mm).
    pub estimated_curvature_per_mm: Option<f64>,
    /// The bevel's direction it estimated (°, as `bevel_deg` reckons it).
    pub estimated_bevel_deg: Option<f64>,
    /// The miss it predicted when it judged the insertion (mm).
    pub predicted_miss_mm: Option<f64>,
    /// How far the tissue had pushed the target as the tip went deepest (mm).
    pub target_displacement_mm: Option<f64>,
    /// How far the confirmation images showed it pushed, the tip at depth
    /// (mm), where they did.
    pub seen_displacement_mm: Option<f64>,
    /// The tip's sideways deflection from the straight line, deepest (mm).
    pub deflection_mm: Option<f64>,
    /// The most the shaft moved sideways in tissue (mm).
    pub sweep_mm: Option<f64>,
    /// Whether it was drawn back for another.
    pub retracted: bool,
}

/// One target under the needle strategy.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct NeedleTarget {
    /// The target's id.
    pub target: u32,
    /// Each insertion, in order.
    pub insertions: Vec<NeedleInsertion>,
    /// The true error where its last insertion ended (mm).
    pub true_error_mm: Option<f64>,
    /// The most sweep of its insertions (mm).
    pub sweep_mm: f64,
    /// From its first insertion's entry into tissue to its last one's
    /// deepest (s of the plant's clock).
    pub time_in_tissue_s: Option<f64>,
    /// Why it ended as it did where that is not on target: its last
    /// insertion predicted to miss with no insertion left (compensated).
    pub note: Option<String>,
}

/// The needle section of the report.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct NeedleReport {
    /// `straight` or `compensated`.
    pub strategy: String,
    /// Each target the strategy had, in order.
    pub targets: Vec<NeedleTarget>,
    /// The true errors' median and 90th percentile over the targets (mm).
    pub true_error_median_mm: Option<f64>,
    /// See `true_error_median_mm`.
    pub true_error_p90_mm: Option<f64>,
    /// Insertions per target: mean and most.
    pub insertions_mean: Option<f64>,
    /// See `insertions_mean`.
    pub insertions_max: usize,
    /// The most sweep of any insertion (mm).
    pub sweep_max_mm: f64,
}

/// The needle report from the controller's `extra.needle`, the plant's
/// `extra.needle_insertions` and its truth; `None` when the controller ran
/// no needle strategy.
pub fn build(
    strategy: &NeedleFigures,
    lived: &[TissueInsertion],
    truth: &BTreeMap<u32, TruthFigures>,
) -> Option<NeedleReport> {
    let name = strategy.strategy.clone();
    let max_insertions = Some(strategy.max_insertions);
    let lived_by_id = |id: u32| {
        // The last the plant lived for this motion (a motion goes into
        // tissue once).
        lived.iter().rev().find(|r| r.target_id == Some(id))
    };
    let mut order: Vec<u32> = Vec::new();
    let mut by_target: BTreeMap<u32, Vec<NeedleInsertion>> = BTreeMap::new();
    for l in &strategy.insertions {
        let (target, id) = (l.target, l.id);
        let plant = lived_by_id(id);
        if !order.contains(&target) {
            order.push(target);
        }
        by_target.entry(target).or_default().push(NeedleInsertion {
            attempt: l.attempt,
            id,
            true_error_mm: truth.get(&id).map(|t| t.error_mm),
            true_curvature_per_mm: plant.map(|r| r.curvature_per_mm),
            estimated_curvature_per_mm: l.learned_curvature_per_mm,
            estimated_bevel_deg: l.learned_bevel_deg,
            predicted_miss_mm: l.predicted_miss_mm,
            target_displacement_mm: plant.map(|r| r.target_displacement_mm),
            seen_displacement_mm: l.seen_push_mm,
            deflection_mm: plant.map(|r| r.deflection_mm),
            sweep_mm: plant.map(|r| r.sweep_mm),
            retracted: l.retracted,
        });
    }
    let targets: Vec<NeedleTarget> = order
        .iter()
        .map(|target| {
            let insertions = by_target.remove(target).unwrap_or_default();
            // The straight strategy never means to insert again.
            let limit = max_insertions.filter(|_| name == "compensated");
            target_of(*target, insertions, lived, limit)
        })
        .collect();
    let mut errors: Vec<f64> = targets.iter().filter_map(|t| t.true_error_mm).collect();
    errors.sort_by(f64::total_cmp);
    let counts: Vec<usize> = targets.iter().map(|t| t.insertions.len()).collect();
    Some(NeedleReport {
        strategy: name,
        true_error_median_mm: quantile(&errors, 0.5),
        true_error_p90_mm: quantile(&errors, 0.9),
        insertions_mean: (!counts.is_empty())
            .then(|| counts.iter().sum::<usize>() as f64 / counts.len() as f64),
        insertions_max: counts.iter().copied().max().unwrap_or(0),
        sweep_max_mm: lived.iter().map(|r| r.sweep_mm).fold(0.0, f64::max),
        targets,
    })
}

/// A target's line from its insertions.
fn target_of(
    target: u32,
    insertions: Vec<NeedleInsertion>,
    lived: &[TissueInsertion],
    max_insertions: Option<u32>,
) -> NeedleTarget {
    let ids: Vec<u32> = insertions.iter().map(|i| i.id).collect();
    let of_target = |r: &&TissueInsertion| r.target_id.is_some_and(|id| ids.contains(&id));
    let entered = lived
        .iter()
        .filter(of_target)
        .filter_map(|r| r.entered_s)
        .reduce(f64::min);
    let deepest = lived
        .iter()
        .filter(of_target)
        .filter_map(|r| r.deepest_s)
        .reduce(f64::max);
    let last = insertions.last();
    let note = last.and_then(|l| {
        let miss = l.predicted_miss_mm?;
        let spent = max_insertions.is_some_and(|m| l.attempt >= m);
        (spent && miss > controller::needle::MISS_TOLERANCE_MM).then(|| {
            format!(
                "{} insertion(s), all there are: the last, aimed with what the others taught, predicted to miss by {miss:.2} mm",
                l.attempt
            )
        })
    });
    NeedleTarget {
        target,
        true_error_mm: last.and_then(|l| l.true_error_mm),
        sweep_mm: insertions
            .iter()
            .filter_map(|i| i.sweep_mm)
            .fold(0.0, f64::max),
        time_in_tissue_s: entered.zip(deepest).map(|(a, b)| b - a),
        note,
        insertions,
    }
}

/// The `q` quantile of sorted `values`, linear between ranks (the median of
/// an even count is the mean of the middle two).
fn quantile(sorted: &[f64], q: f64) -> Option<f64> {
    let last = sorted.len().checked_sub(1)?;
    let at = q.clamp(0.0, 1.0) * last as f64;
    let (lo, hi) = (at.floor() as usize, at.ceil() as usize);
    Some(sorted[lo] + (sorted[hi] - sorted[lo]) * (at - lo as f64))
}

/// The needle table: a line a target, then the figures over them.
pub fn table(n: &NeedleReport) -> String {
    let mm = |v: Option<f64>| v.map_or("—".to_string(), |v| format!("{v:.2}"));
    let mut out = format!(
        "\nneedle in tissue, strategy {}:\ntarget  insertions  true err mm (each insertion)  est/true curvature 1/mm  pushed mm seen/true  sweep mm  in tissue s  note\n",
        n.strategy
    );
    for t in &n.targets {
        let each: Vec<String> = t.insertions.iter().map(|i| mm(i.true_error_mm)).collect();
        let curvature: Vec<String> = t
            .insertions
            .iter()
            .map(|i| {
                format!(
                    "{}/{}",
                    i.estimated_curvature_per_mm
                        .map_or("—".into(), |k| format!("{k:.4}")),
                    i.true_curvature_per_mm
                        .map_or("—".into(), |k| format!("{k:.4}"))
                )
            })
            .collect();
        let pushed = t.insertions.last().map(|i| {
            format!(
                "{}/{}",
                mm(i.seen_displacement_mm),
                mm(i.target_displacement_mm)
            )
        });
        out.push_str(&format!(
            "{:>6}  {:>10}  {:>28}  {:>24}  {:>20}  {:>8}  {:>11}  {}\n",
            t.target,
            t.insertions.len(),
            each.join(" → "),
            curvature.join(" "),
            pushed.unwrap_or_else(|| "—".into()),
            format!("{:.3}", t.sweep_mm),
            t.time_in_tissue_s.map_or("—".into(), |s| format!("{s:.1}")),
            t.note.as_deref().unwrap_or("")
        ));
    }
    out.push_str(&format!(
        "true error over targets: median {} mm, p90 {} mm; insertions per target: mean {}, most {}; sweep up to {:.3} mm\n",
        mm(n.true_error_median_mm),
        mm(n.true_error_p90_mm),
        n.insertions_mean.map_or("—".into(), |m| format!("{m:.2}")),
        n.insertions_max,
        n.sweep_max_mm
    ));
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    /// The strategy's figures as a controller's stats file has them.
    fn figures(json: serde_json::Value) -> NeedleFigures {
        serde_json::from_value(json).expect("the needle's figures")
    }

    fn truth(error_mm: f64) -> TruthFigures {
        TruthFigures {
            error_mm,
            time_to_converge_s: None,
            overshoot_mm: None,
        }
    }

    /// The plant's insertions as a feed's stats file has them.
    fn lived(json: serde_json::Value) -> Vec<TissueInsertion> {
        serde_json::from_value(json).expect("the plant's insertions")
    }

    #[test]
    fn insertions_join_the_plant_by_motion_and_the_last_gives_the_target_its_error() {
        let strategy = figures(serde_json::json!({
            "strategy": "compensated",
            "max_insertions": 3,
            "insertions": [
                { "target": 5, "attempt": 1, "id": 10051, "learned_curvature_per_mm": 0.0031,
                  "learned_bevel_deg": 80.0, "predicted_miss_mm": 1.4, "retracted": true },
                { "target": 5, "attempt": 2, "id": 10052, "learned_curvature_per_mm": 0.0030,
                  "learned_bevel_deg": 85.0, "predicted_miss_mm": 0.2, "retracted": false,
                  "seen_push_mm": 1.3 },
                { "target": 1, "attempt": 1, "id": 10011, "learned_curvature_per_mm": null,
                  "learned_bevel_deg": null, "predicted_miss_mm": null, "retracted": false },
            ],
        }));
        let plant = lived(serde_json::json!([
            { "curvature_per_mm": 0.0032, "deepest_mm": 30.0, "deflection_mm": 2.0, "sweep_mm": 0.001,
              "target_id": 10051, "target_displacement_mm": 1.0, "entered_s": 3.0, "deepest_s": 4.0 },
            // A retract's motion is not an insertion of the strategy's.
            { "curvature_per_mm": 0.0029, "deepest_mm": 32.0, "deflection_mm": 2.5, "sweep_mm": 0.004,
              "target_id": 10052, "target_displacement_mm": 1.5, "entered_s": 6.0, "deepest_s": 8.5 },
        ]));
        let truth: BTreeMap<u32, TruthFigures> = [
            (10051, truth(1.2)),
            (10052, truth(0.3)),
            (10011, truth(0.1)),
        ]
        .into();
        let n = build(&strategy, &plant, &truth).unwrap();
        assert_eq!(n.strategy, "compensated");
        assert_eq!(
            n.targets.iter().map(|t| t.target).collect::<Vec<_>>(),
            [5, 1],
            "in the order they were inserted"
        );
        let five = &n.targets[0];
        assert_eq!(five.insertions.len(), 2);
        assert_eq!(five.true_error_mm, Some(0.3), "the last insertion's");
        assert_eq!(five.insertions[0].true_error_mm, Some(1.2));
        assert_eq!(five.insertions[0].true_curvature_per_mm, Some(0.0032));
        assert_eq!(five.insertions[1].target_displacement_mm, Some(1.5));
        assert_eq!(five.insertions[1].seen_displacement_mm, Some(1.3));
        assert_eq!(five.insertions[0].seen_displacement_mm, None);
        assert_eq!(five.sweep_mm, 0.004);
        assert_eq!(five.time_in_tissue_s, Some(5.5));
        assert_eq!(five.note, None, "on its second insertion of three");
        let one = &n.targets[1];
        assert_eq!(one.insertions[0].true_curvature_per_mm, None);
        assert_relative_eq!(n.true_error_median_mm.unwrap(), 0.2, epsilon = 1e-12);
        assert_relative_eq!(n.true_error_p90_mm.unwrap(), 0.28, epsilon = 1e-12);
        assert_eq!(n.insertions_mean, Some(1.5));
        assert_eq!(n.insertions_max, 2);
        assert!(table(&n).contains("1.20 → 0.30"), "{}", table(&n));
    }

    #[test]
    fn a_target_whose_last_insertion_still_misses_says_so() {
        let strategy = figures(serde_json::json!({
            "strategy": "compensated",
            "max_insertions": 3,
            "insertions": [
                { "target": 2, "attempt": 3, "id": 10023, "predicted_miss_mm": 0.9, "retracted": false },
            ],
        }));
        let n = build(&strategy, &[], &BTreeMap::new()).unwrap();
        let note = n.targets[0].note.as_deref().unwrap();
        assert!(
            note.contains("3 insertion(s)") && note.contains("0.90 mm"),
            "{note}"
        );
    }
}
