//! Temporal calibration: how late tracking is against the encoders.
//!
//! As PLUS does for a tracker against a reference, the tracked motion is
//! compared with the encoders' at every candidate delay, and the delay that
//! explains it best is the estimate. Here the comparison is a regression
//! per joint: the joint tracking measured at `t` against the encoder
//! reading at `t − delay` passed through the joint's own lag behind its
//! motor (first order, `lag`), with a scale and an offset (the actuator's
//! errors) and a term for the direction it last moved (the backlash). The
//! lag is fitted jointly, because a joint that trails its motor looks, in
//! slow motion, like a later tracker; a recording with steps
//! (`tracker-feed synth-temporal`) tells the two apart.
//!
//! At the delay and lag found, the same regression is each drive's
//! transmission (scale, offset, backlash: [`Transmission`], the model the
//! controller predicts the encoder-to-joint bias with), reported with its
//! standard errors.
//!
//! "Best" is the likelihood's: residuals Gaussian, each joint with a noise
//! of its own, so a joint counts by its precision (the insertion, seen only
//! on noisy tip readings, less than the marker-tracked joints).
//!
//! Search: a coarse grid over delay and lag, a fine one about the best,
//! and a parabola through the three best delays. Uncertainty: the
//! delete-a-block jackknife over ten contiguous blocks of the tracked
//! samples. Pure: the caller passes both streams on one time base.

use formats::joints::JointRow;
use formats::outputs::TemporalTruth;
use nalgebra::{Matrix3, Vector3};
use robot_model::Joint;
pub use robot_model::Transmission;
use shared_types::stats::SampleCounts;
use shared_types::wire::{PoseStatus, TooManyMarkers};

/// Where to look, and what counts as motion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DelaySearch {
    /// Delays from `−earliest_ms` to `latest_ms` are tried (ms); a best
    /// delay at either end is refused.
    pub latest_ms: f64,
    /// How far before the encoders tracking may be (ms): a little room
    /// below zero, so that a delay of zero is found, not hit.
    pub earliest_ms: f64,
    /// The longest joint lag tried (ms).
    pub max_lag_ms: f64,
    /// Least range over the recording for a joint to count as moving
    /// (mm, rad, mm).
    pub min_motion: [f64; 3],
    /// Fewest tracked samples inside the encoders' span.
    pub min_poses: usize,
}

impl Default for DelaySearch {
    fn default() -> Self {
        Self {
            latest_ms: 1000.0,
            earliest_ms: 50.0,
            max_lag_ms: 100.0,
            min_motion: [2.0, 2f64.to_radians(), 2.0],
            min_poses: 30,
        }
    }
}

/// The estimate, as `registration temporal-calibrate --json` prints it
/// (`estimate`).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DelayEstimate {
    /// How long before its stamp a tracked sample was acquired, against
    /// the encoders' clock (ms).
    pub delay_ms: f64,
    /// Its standard error (jackknife, ms).
    pub delay_sigma_ms: f64,
    /// The joints' lag behind their motors (ms).
    pub lag_ms: f64,
    /// Its standard error (ms).
    pub lag_sigma_ms: f64,
    /// Tracked samples used.
    pub poses_used: usize,
    /// Joints compared.
    pub joints: Vec<Joint>,
    /// RMS of what the fit leaves, per joint compared (mm, °, mm).
    pub rms_residual: Vec<f64>,
    /// Each compared joint's transmission at the delay and lag found.
    pub transmissions: Vec<Transmission>,
}

impl DelayEstimate {
    /// What a calibration file keeps of it: the delay, the lag and the
    /// transmissions.
    pub fn timing(&self) -> formats::calibration::TrackingTiming {
        formats::calibration::TrackingTiming {
            delay_ms: self.delay_ms,
            delay_sigma_ms: self.delay_sigma_ms,
            lag_ms: self.lag_ms,
            transmissions: self.transmissions.clone(),
        }
    }
}

/// Why there is no estimate.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TemporalError {
    /// A stream goes back in time.
    #[error("{stream} row {index}: t_ns goes back in time")]
    Unordered {
        /// `tracking` or `encoders`.
        stream: &'static str,
        /// The row (from 0).
        index: usize,
    },
    /// A reading that is not a number.
    #[error("{stream} row {index}: a joint value is not finite")]
    NonFinite {
        /// `tracking` or `encoders`.
        stream: &'static str,
        /// The row (from 0).
        index: usize,
    },
    /// Too few tracked samples overlap the encoders.
    #[error(
        "{used} tracked samples fall within the encoders' span (less the delays searched); at least {needed} are needed"
    )]
    TooFewPoses {
        /// How many overlap.
        used: usize,
        /// How many are needed.
        needed: usize,
    },
    /// Nothing moved enough to time.
    #[error(
        "no joint moved enough to time (encoder ranges: translation {0:.3} mm, rotation {1:.3}°, insertion {2:.3} mm); record with motion"
    )]
    NoMotion(f64, f64, f64),
    /// The best delay is at the end of the search.
    #[error(
        "the best delay, {delay_ms:.1} ms, is at the end of the search ({earliest_ms:.0} … {latest_ms:.0} ms): widen it"
    )]
    AtEdge {
        /// The best delay found.
        delay_ms: f64,
        /// The earliest delay searched (ms).
        earliest_ms: f64,
        /// The latest delay searched (ms).
        latest_ms: f64,
    },
}

const BLOCKS: usize = 10;

/// One joint's encoder stream, filtered through a lag.
struct Filtered {
    value: Vec<f64>,
    direction: Vec<f64>,
}

/// The encoders of the moving joints, with what each lag makes of them.
struct Encoders {
    t_ns: Vec<f64>,
    raw: Vec<(usize, Vec<f64>)>,
}

impl Encoders {
    /// Each joint's readings through a first-order lag of `lag_ms`, and the
    /// direction it last moved, through the same lag.
    fn filtered(&self, lag_ms: f64) -> Vec<Filtered> {
        self.raw
            .iter()
            .map(|(_, v)| {
                let mut value = Vec::with_capacity(v.len());
                let mut direction = Vec::with_capacity(v.len());
                let (mut y, mut d, mut last_dir) = (v[0], 0.0, 0.0);
                for k in 0..v.len() {
                    if k > 0 {
                        let dt_ms = (self.t_ns[k] - self.t_ns[k - 1]) / 1e6;
                        let step = v[k] - v[k - 1];
                        if step.abs() > 1e-9 {
                            last_dir = step.signum();
                        }
                        let follow = if lag_ms > 0.0 {
                            1.0 - (-dt_ms / lag_ms).exp()
                        } else {
                            1.0
                        };
                        y += (v[k] - y) * follow;
                        d += (last_dir - d) * follow;
                    }
                    value.push(y);
                    direction.push(d);
                }
                Filtered { value, direction }
            })
            .collect()
    }

    /// Linear interpolation of `series` at `t_ns`.
    fn at(&self, series: &[f64], t_ns: f64) -> f64 {
        let k = self.t_ns.partition_point(|t| *t <= t_ns);
        if k == 0 {
            return series[0];
        }
        if k >= self.t_ns.len() {
            return series[series.len() - 1];
        }
        let (t0, t1) = (self.t_ns[k - 1], self.t_ns[k]);
        let w = if t1 > t0 {
            (t_ns - t0) / (t1 - t0)
        } else {
            0.0
        };
        series[k - 1] + w * (series[k] - series[k - 1])
    }
}

/// The tracked samples used, per moving joint: (t_ns, value, its block).
struct Tracked {
    per_joint: Vec<Vec<(f64, f64, usize)>>,
}

/// One joint's regression at one delay and lag: `joint = scale · encoder
/// + offset + side_term · side`, where `side` is the direction the motor
/// last moved (through the lag), so `side_term` is minus half the backlash.
struct JointFit {
    /// `[scale, offset, side_term]`, internal units.
    beta: Vector3<f64>,
    /// Residual sum of squares.
    rss: f64,
    /// Samples fitted.
    n: f64,
    /// Whether the motor was seen to have last moved both ways: without,
    /// the side term is not the backlash.
    both_sides: bool,
}

/// Each moving joint's regression at one delay and lag, the samples of
/// `skip` (a block) left out.
fn fit_joints(
    encoders: &Encoders,
    filtered: &[Filtered],
    tracked: &Tracked,
    delay_ms: f64,
    skip: Option<usize>,
) -> Vec<JointFit> {
    filtered
        .iter()
        .zip(&tracked.per_joint)
        .map(|(f, samples)| {
            let mut xtx = Matrix3::<f64>::zeros();
            let mut xty = Vector3::<f64>::zeros();
            let mut n = 0.0;
            let (mut up, mut down) = (false, false);
            let rows: Vec<(Vector3<f64>, f64)> = samples
                .iter()
                .filter(|(_, _, b)| Some(*b) != skip)
                .map(|(t, y, _)| {
                    let at = t - delay_ms * 1e6;
                    let x = Vector3::new(
                        encoders.at(&f.value, at),
                        1.0,
                        encoders.at(&f.direction, at),
                    );
                    (x, *y)
                })
                .collect();
            for (x, y) in &rows {
                xtx += x * x.transpose();
                xty += x * *y;
                n += 1.0;
                up |= x[2] > 0.5;
                down |= x[2] < -0.5;
            }
            // A recording that never turns back has no backlash to see.
            xtx[(2, 2)] += 1e-9 * n;
            let beta = xtx.try_inverse().map_or(Vector3::zeros(), |inv| inv * xty);
            let rss: f64 = rows.iter().map(|(x, y)| (y - x.dot(&beta)).powi(2)).sum();
            JointFit {
                beta,
                rss,
                n,
                both_sides: up && down,
            }
        })
        .collect()
}

/// The regressions' misfit at one delay and lag, the samples of `skip`
/// left out: minus the log-likelihood of Gaussian residuals with a noise
/// of each joint's own, `Σ n·ln(rss/n)` up to constants. Each joint then
/// counts by its precision: a noisy tip reading moves the delay less than a
/// precise marker pose.
fn cost(
    encoders: &Encoders,
    filtered: &[Filtered],
    tracked: &Tracked,
    delay_ms: f64,
    skip: Option<usize>,
) -> f64 {
    fit_joints(encoders, filtered, tracked, delay_ms, skip)
        .iter()
        .map(|f| f.n * (f.rss / f.n).max(1e-30).ln())
        .sum()
}

/// The best (delay, lag) over a grid, the cost there.
fn best_on_grid(
    encoders: &Encoders,
    tracked: &Tracked,
    delays_ms: &[f64],
    lags_ms: &[f64],
    skip: Option<usize>,
) -> (f64, f64, f64) {
    let mut best = (f64::NAN, f64::NAN, f64::INFINITY);
    for &lag in lags_ms {
        let filtered = encoders.filtered(lag);
        for &d in delays_ms {
            let c = cost(encoders, &filtered, tracked, d, skip);
            if c < best.2 {
                best = (d, lag, c);
            }
        }
    }
    best
}

fn grid(from: f64, to: f64, step: f64) -> Vec<f64> {
    let n = ((to - from) / step).floor() as usize;
    (0..=n).map(|i| from + i as f64 * step).collect()
}

/// The fine search about `(delay, lag)` and the parabola through the best
/// three delays at the best lag.
fn refine(
    encoders: &Encoders,
    tracked: &Tracked,
    delay_ms: f64,
    lag_ms: f64,
    max_lag_ms: f64,
    skip: Option<usize>,
) -> (f64, f64) {
    const STEP: f64 = 0.5;
    let delays = grid(delay_ms - 6.0, delay_ms + 6.0, STEP);
    let lags = grid((lag_ms - 6.0).max(0.0), (lag_ms + 6.0).min(max_lag_ms), 1.0);
    let (d, lag, c0) = best_on_grid(encoders, tracked, &delays, &lags, skip);
    let filtered = encoders.filtered(lag);
    let cm = cost(encoders, &filtered, tracked, d - STEP, skip);
    let cp = cost(encoders, &filtered, tracked, d + STEP, skip);
    let lag_shift = if lag >= 1.0 && lag + 1.0 <= max_lag_ms {
        let lm = cost(encoders, &encoders.filtered(lag - 1.0), tracked, d, skip);
        let lp = cost(encoders, &encoders.filtered(lag + 1.0), tracked, d, skip);
        vertex(lm, c0, lp)
    } else {
        0.0
    };
    (d + vertex(cm, c0, cp) * STEP, lag + lag_shift)
}

/// Where the parabola through costs at −1, 0, +1 steps bottoms out (steps).
fn vertex(minus: f64, at: f64, plus: f64) -> f64 {
    let curvature = minus - 2.0 * at + plus;
    if curvature > 0.0 {
        (0.5 * (minus - plus) / curvature).clamp(-1.0, 1.0)
    } else {
        0.0
    }
}

/// Times `tracked` (the joints tracking measured, stamped as the tracker
/// stamps) against `encoders` (the drives' readings), both on one clock.
/// Joint values in internal units (mm, rad, mm).
#[allow(
    clippy::too_many_lines,
    reason = "the temporal fit is one computation: the delay search, then each joint's transmission with its errors, in the order the derivation gives"
)]
pub fn estimate_delay(
    tracked: &[JointRow],
    encoders: &[JointRow],
    search: &DelaySearch,
) -> Result<DelayEstimate, TemporalError> {
    for (stream, rows) in [("tracking", tracked), ("encoders", encoders)] {
        if let Some(i) = rows.windows(2).position(|w| w[1].t_ns < w[0].t_ns) {
            return Err(TemporalError::Unordered {
                stream,
                index: i + 1,
            });
        }
        if let Some(index) = rows
            .iter()
            .position(|r| r.joints.iter().flatten().any(|v| !v.is_finite()))
        {
            return Err(TemporalError::NonFinite { stream, index });
        }
    }
    // The joints the encoders saw move, each with all its readings.
    let mut ranges = [0.0; 3];
    let mut raw = Vec::new();
    for (j, range) in ranges.iter_mut().enumerate() {
        let values: Option<Vec<f64>> = encoders.iter().map(|r| r.joints[j]).collect();
        let Some(values) = values.filter(|v| !v.is_empty()) else {
            continue;
        };
        let (lo, hi) = values
            .iter()
            .fold((f64::MAX, f64::MIN), |(l, h), v| (l.min(*v), h.max(*v)));
        *range = hi - lo;
        let tracked_here = tracked.iter().filter(|r| r.joints[j].is_some()).count();
        if *range >= search.min_motion[j] && tracked_here > 0 {
            raw.push((j, values));
        }
    }
    if raw.is_empty() {
        return Err(TemporalError::NoMotion(
            ranges[0],
            ranges[1].to_degrees(),
            ranges[2],
        ));
    }
    let encoders = Encoders {
        t_ns: encoders.iter().map(|r| r.t_ns as f64).collect(),
        raw,
    };
    // Samples whose every candidate moment lies inside the encoders' span
    // (and the lag's settling at the start), so each delay is judged on
    // the same samples.
    let first = encoders.t_ns[0] + (search.latest_ms + 5.0 * search.max_lag_ms) * 1e6;
    let last = encoders.t_ns[encoders.t_ns.len() - 1] + search.earliest_ms * 1e6;
    let inside: Vec<&JointRow> = tracked
        .iter()
        .filter(|r| (first..=last).contains(&(r.t_ns as f64)))
        .collect();
    if inside.len() < search.min_poses.max(BLOCKS) {
        return Err(TemporalError::TooFewPoses {
            used: inside.len(),
            needed: search.min_poses.max(BLOCKS),
        });
    }
    let block_of = |i: usize| i * BLOCKS / inside.len();
    let tracked = Tracked {
        per_joint: encoders
            .raw
            .iter()
            .map(|(j, _)| {
                inside
                    .iter()
                    .enumerate()
                    .filter_map(|(i, r)| r.joints[*j].map(|v| (r.t_ns as f64, v, block_of(i))))
                    .collect()
            })
            .collect(),
    };

    let (lo, hi) = (-search.earliest_ms, search.latest_ms);
    let coarse = 5.0;
    let (d0, lag0, _) = best_on_grid(
        &encoders,
        &tracked,
        &grid(lo, hi, coarse),
        &grid(0.0, search.max_lag_ms, coarse),
        None,
    );
    if d0 <= lo + coarse / 2.0 || d0 >= hi - coarse / 2.0 {
        return Err(TemporalError::AtEdge {
            delay_ms: d0,
            earliest_ms: lo,
            latest_ms: hi,
        });
    }
    let (delay_ms, lag_ms) = refine(&encoders, &tracked, d0, lag0, search.max_lag_ms, None);
    let leave_one_out: Vec<(f64, f64)> = (0..BLOCKS)
        .map(|b| {
            refine(
                &encoders,
                &tracked,
                delay_ms,
                lag_ms,
                search.max_lag_ms,
                Some(b),
            )
        })
        .collect();
    let sigma_of = |pick: fn(&(f64, f64)) -> f64| {
        jackknife_sigma(&leave_one_out.iter().map(pick).collect::<Vec<_>>())
    };
    let fits = fit_joints(
        &encoders,
        &encoders.filtered(lag_ms),
        &tracked,
        delay_ms,
        None,
    );
    // Each block's transmissions where its own leave-one-out search put
    // the delay and the lag: the jackknife then carries their
    // uncertainty into the transmissions'.
    let fits_without: Vec<Vec<JointFit>> = leave_one_out
        .iter()
        .enumerate()
        .map(|(b, (d, lag))| fit_joints(&encoders, &encoders.filtered(*lag), &tracked, *d, Some(b)))
        .collect();
    let transmissions = encoders
        .raw
        .iter()
        .enumerate()
        .map(|(i, (j, _))| {
            let without = |k: usize| {
                fits_without
                    .iter()
                    .map(|f| f[i].beta[k])
                    .collect::<Vec<_>>()
            };
            let sigma = |k: usize| jackknife_sigma(&without(k));
            let (scale_sigma, offset_sigma) = (sigma(0), sigma(1));
            let correlation =
                jackknife_covariance(&without(0), &without(1)) / (scale_sigma * offset_sigma);
            let joint = Joint::ALL[*j];
            let shown = |v: f64| joint.to_display_units(v);
            let fit = &fits[i];
            Transmission {
                joint,
                scale: fit.beta[0],
                scale_sigma,
                offset: shown(fit.beta[1]),
                offset_sigma: shown(offset_sigma),
                scale_offset_correlation: correlation.is_finite().then_some(correlation),
                backlash: fit.both_sides.then(|| shown(-2.0 * fit.beta[2])),
                backlash_sigma: fit.both_sides.then(|| shown(2.0 * sigma(2))),
            }
        })
        .collect();
    Ok(DelayEstimate {
        delay_ms,
        delay_sigma_ms: sigma_of(|e| e.0),
        lag_ms,
        lag_sigma_ms: sigma_of(|e| e.1),
        poses_used: inside.len(),
        joints: encoders.raw.iter().map(|(j, _)| Joint::ALL[*j]).collect(),
        rms_residual: encoders
            .raw
            .iter()
            .zip(&fits)
            .map(|((j, _), f)| Joint::ALL[*j].to_display_units((f.rss / f.n).sqrt()))
            .collect(),
        transmissions,
    })
}

/// The joints tracking measured, sample by sample, as `registrar`
/// registers a recorded feed (stamped as the feed is); the samples it
/// refused are counted by reason, not lost.
pub fn tracked_joints(
    registrar: &mut crate::Registrar,
    samples: &[formats::feed::FeedSample],
) -> Result<(Vec<JointRow>, SampleCounts), TooManyMarkers> {
    let mut counts = SampleCounts::default();
    let mut tracked = Vec::with_capacity(samples.len());
    for s in samples {
        let pose = registrar.register(&s.to_wire(s.t_ns)?, None);
        match pose.status() {
            Some(PoseStatus::Ok) => {
                counts.processed += 1;
                tracked.push(JointRow {
                    seq: s.seq,
                    t_ns: s.t_ns,
                    joints: [
                        Some(pose.measured_translation_mm),
                        Some(pose.measured_rotation_rad),
                        (pose.has_insertion != 0).then_some(pose.measured_insertion_mm),
                    ],
                });
            }
            status => counts.reject(status.map_or("unknown_status", PoseStatus::name)),
        }
    }
    Ok((tracked, counts))
}

/// A drive's transmission for the user, beside the simulator's where
/// `truth` (a synth-temporal truth.json) gives it.
pub fn describe_transmission(t: &Transmission, truth: Option<&TemporalTruth>) -> String {
    let unit = t.joint.display_unit();
    let true_value = |of: fn(&TemporalTruth) -> [f64; 3]| {
        let v = truth.map(|truth| of(truth)[t.joint.index()]);
        v.map_or(String::new(), |v| format!(" (simulator {v})"))
    };
    let backlash = match (t.backlash, t.backlash_sigma) {
        (Some(b), Some(s)) => format!("{b:.3} ± {s:.3}{unit}{}", true_value(|t| t.backlash)),
        _ => "not seen (the motor never turned back)".to_string(),
    };
    format!(
        "{} transmission: scale {:.4} ± {:.4}{}, offset {:.3} ± {:.3}{unit}{}, backlash {backlash}",
        t.joint,
        t.scale,
        t.scale_sigma,
        true_value(|t| t.scale),
        t.offset,
        t.offset_sigma,
        true_value(|t| t.offset),
    )
}

/// The delete-a-block jackknife's standard error from the estimates each
/// left-out block gave.
fn jackknife_sigma(leave_one_out: &[f64]) -> f64 {
    jackknife_covariance(leave_one_out, leave_one_out).sqrt()
}

/// The same jackknife's covariance of two estimates, each from the same
/// left-out blocks in the same order.
fn jackknife_covariance(a: &[f64], b: &[f64]) -> f64 {
    let k = a.len() as f64;
    let (mean_a, mean_b) = (a.iter().sum::<f64>() / k, b.iter().sum::<f64>() / k);
    (k - 1.0) / k
        * a.iter()
            .zip(b)
            .map(|(x, y)| (x - mean_a) * (y - mean_b))
            .sum::<f64>()
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    /// A joint stepping at irregular times: encoders at 1 kHz, the joint
    /// `lag_ms` behind its motor, scaled by 1.02, offset by 1 mm and with
    /// 0.3 mm of backlash, tracked at 10 Hz and stamped `delay_ms` late.
    fn streams(delay_ms: u64, lag_ms: f64) -> (Vec<JointRow>, Vec<JointRow>) {
        streams_turning(delay_ms, lag_ms, true)
    }

    /// The same, the joint stepping only forward unless it `turns_back`.
    fn streams_turning(
        delay_ms: u64,
        lag_ms: f64,
        turns_back: bool,
    ) -> (Vec<JointRow>, Vec<JointRow>) {
        let mut encoders = Vec::new();
        let mut tracked = Vec::new();
        let (mut motor, mut drive, mut joint) = (0.0f64, 0.0f64, 0.0f64);
        let half_backlash = 0.15;
        let mut history = Vec::new();
        let mut x = 12345u64;
        let mut next_step = 0u64;
        for k in 0..40_000u64 {
            let t = k * MS;
            if t >= next_step {
                // A small deterministic generator: places and dwells that
                // repeat nothing.
                x = x
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                motor = if turns_back {
                    ((x >> 33) % 2000) as f64 / 100.0 - 10.0
                } else {
                    motor + 0.2 + ((x >> 33) % 100) as f64 / 100.0
                };
                next_step = t + (300 + (x >> 20) % 600) * MS;
            }
            let input = 1.02 * motor + 1.0;
            drive = drive.clamp(input - half_backlash, input + half_backlash);
            joint += (drive - joint) * (1.0 - (-1.0 / lag_ms).exp());
            history.push(joint);
            encoders.push(JointRow {
                seq: k,
                t_ns: t,
                joints: [Some(motor), None, None],
            });
            // Acquired at t = 100 ms multiples + 37 ms, stamped on arrival.
            if k % 100 == 37 {
                tracked.push(JointRow {
                    seq: k / 100,
                    t_ns: t + delay_ms * MS,
                    joints: [Some(joint), None, None],
                });
            }
        }
        (tracked, encoders)
    }

    #[test]
    fn a_delay_and_a_lag_are_told_apart_on_steps() {
        let (tracked, encoders) = streams(150, 30.0);
        let e = estimate_delay(&tracked, &encoders, &DelaySearch::default()).unwrap();
        assert!((e.delay_ms - 150.0).abs() < 2.0, "{e:?}");
        assert!((e.lag_ms - 30.0).abs() < 3.0, "{e:?}");
        assert!(e.delay_sigma_ms < 2.0, "{e:?}");
        assert_eq!(e.joints, vec![Joint::Translation]);
        let t = &e.transmissions[0];
        assert_eq!(t.joint, Joint::Translation);
        assert!((t.scale - 1.02).abs() < 1e-3, "{t:?}");
        assert!((t.offset - 1.0).abs() < 0.02, "{t:?}");
        let backlash = t.backlash.expect("it stepped both ways");
        assert!((backlash - 0.3).abs() < 0.02, "{t:?}");
        assert!(
            t.scale_sigma < 1e-3 && t.backlash_sigma.unwrap() < 0.02,
            "{t:?}"
        );
        let r = t.scale_offset_correlation.expect("the jackknife gives it");
        assert!((-1.0..=1.0).contains(&r), "{t:?}");
        let (tracked, encoders) = streams(0, 30.0);
        let e = estimate_delay(&tracked, &encoders, &DelaySearch::default()).unwrap();
        assert!(e.delay_ms.abs() < 2.0, "a delay of zero is found: {e:?}");
    }

    #[test]
    fn a_motor_that_never_turns_back_shows_no_backlash() {
        let (tracked, encoders) = streams_turning(150, 30.0, false);
        let e = estimate_delay(&tracked, &encoders, &DelaySearch::default()).unwrap();
        assert!((e.delay_ms - 150.0).abs() < 2.0, "{e:?}");
        let t = &e.transmissions[0];
        assert_eq!((t.backlash, t.backlash_sigma), (None, None), "{t:?}");
        assert!((t.scale - 1.02).abs() < 1e-3, "{t:?}");
    }

    #[test]
    fn what_cannot_be_timed_is_refused_with_why() {
        let (tracked, encoders) = streams(150, 30.0);
        let still: Vec<JointRow> = encoders
            .iter()
            .map(|r| JointRow {
                joints: [Some(1.0), None, None],
                ..*r
            })
            .collect();
        assert!(matches!(
            estimate_delay(&tracked, &still, &DelaySearch::default()),
            Err(TemporalError::NoMotion(..))
        ));
        assert!(matches!(
            estimate_delay(&tracked[..20], &encoders, &DelaySearch::default()),
            Err(TemporalError::TooFewPoses { .. })
        ));
        let mut backwards = tracked.clone();
        backwards.swap(3, 4);
        assert_eq!(
            estimate_delay(&backwards, &encoders, &DelaySearch::default()),
            Err(TemporalError::Unordered {
                stream: "tracking",
                index: 4
            })
        );
        let mut broken = encoders.clone();
        broken[7].joints[0] = Some(f64::NAN);
        assert_eq!(
            estimate_delay(&tracked, &broken, &DelaySearch::default()),
            Err(TemporalError::NonFinite {
                stream: "encoders",
                index: 7
            })
        );
        let short = DelaySearch {
            latest_ms: 100.0,
            ..DelaySearch::default()
        };
        assert!(matches!(
            estimate_delay(&tracked, &encoders, &short),
            Err(TemporalError::AtEdge { .. })
        ));
    }
}
