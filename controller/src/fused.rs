//! The fused servo's parts: the encoder-to-joint bias each pose corrects,
//! and the approach that measures it near the target before arriving.
//!
//! The encoders read the motor side of each joint, fast and precise, but the
//! joint itself is off by the transmission: scale and offset errors,
//! backlash, and a lag behind the motor. Between poses the controller knows
//! the joints as `encoders + bias`; each pose, matched against the encoders
//! *at its acquisition time*, says what the bias was then: `q̂ − e(t)`.
//!
//! Three decisions keep that honest at any tracking rate and latency:
//! - Only a pose acquired while the drive had been still for `settle_s`
//!   corrects the bias. A moving joint lags its motor, and a pose then
//!   would teach the lag as bias.
//! - The bias depends on where the joint is (a scale error), so after a move
//!   of more than `new_place_*` it is measured afresh: the still samples of a
//!   place are averaged with equal weight until they span `τ`
//!   (`bias_time_constant_s`); after that each still pose moves it by
//!   `1 − exp(−Δt/τ)` of the way, so the filter is the same in time at 1 Hz
//!   and at 500 Hz.
//! - A target is approached in two legs: the first stops short of the goal
//!   by a share of each joint's move, where the bias is measured; the second
//!   closes the rest with that bias. The needle comes to the target from one
//!   side and does not overshoot it by the change of the bias over the move.
//!   The stand-off is a share of the move, unless the drive's transmission
//!   is calibrated: then the bias at the goal is predicted from the bias
//!   here, the first leg stops short by a few standard errors of that
//!   prediction, and the prediction is the new place's prior
//!   ([`JointBias::begin_predicted_place`]).

use robot_model::ServoConfig;

/// The bias of one joint: `joint − encoder`, in the joint's units, with how
/// well it is known.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct JointBias {
    value: Option<f64>,
    /// Samples acquired before this belong to the place before (ns).
    place_from_ns: u64,
    /// The next sample begins a new place.
    new_place: bool,
    /// What the drive's transmission predicted of this place's bias before
    /// a pose measured it: mean and variance, weighed with the samples.
    prior: Option<(f64, f64)>,
    /// The mean of this place's samples while they are averaged.
    sample_mean: f64,
    /// Acquisition time of the first and the last sample of this place.
    first_ns: u64,
    last_ns: u64,
    samples: u32,
    /// Samples the value is worth: the count while they are averaged with
    /// equal weight, then fixed (the exponential filter forgets as fast as
    /// it learns).
    worth: u32,
    /// Welford's sum of squared deviations of this place's samples.
    m2: f64,
    /// The tracker's noise on this joint (variance of one sample), pooled
    /// over places, once a place has had two samples.
    noise_var: Option<f64>,
    /// Degrees of freedom behind `noise_var`, capped so it follows a change.
    noise_dof: f64,
}

/// The most degrees of freedom the pooled noise keeps.
const NOISE_DOF_MAX: f64 = 500.0;

/// How the bias is filtered, in time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BiasFilter {
    /// The filter's time constant (s): a place's samples are averaged with
    /// equal weight until they span it, then exponentially.
    pub time_constant_s: f64,
}

impl BiasFilter {
    /// The filter under `config`.
    pub fn of(config: &ServoConfig) -> Self {
        Self {
            time_constant_s: config.bias_time_constant_s,
        }
    }
}

/// Each joint's travel after which its bias is measured afresh, in internal
/// units (mm, rad, mm).
pub fn new_place_travel(config: &ServoConfig) -> [f64; 3] {
    [
        config.new_place_mm,
        config.new_place_deg.to_radians(),
        config.new_place_mm,
    ]
}

/// Each joint's least stand-off, in internal units (mm, rad, mm).
pub fn least_stand_off(config: &ServoConfig) -> [f64; 3] {
    [
        config.approach_min_mm,
        config.approach_min_deg.to_radians(),
        config.approach_min_mm,
    ]
}

/// Each joint's still tolerance, in internal units (mm, rad, mm).
pub fn still_tolerance(config: &ServoConfig) -> [f64; 3] {
    [
        config.still_mm,
        config.still_deg.to_radians(),
        config.still_mm,
    ]
}

impl JointBias {
    /// The bias, once a still pose has measured it.
    pub fn value(&self) -> Option<f64> {
        self.value
    }

    /// The joint is about to move to a new place, from `from_ns`: its bias
    /// is measured afresh there, from samples acquired since.
    pub fn begin_place(&mut self, from_ns: u64) {
        self.new_place = true;
        self.place_from_ns = from_ns;
        self.prior = None;
    }

    /// As [`JointBias::begin_place`], where the bias at the new place is
    /// predicted (the drive's transmission from the bias here) to `mean`
    /// with `variance`: the place's samples refine the prediction rather
    /// than replace it, each weighed by the tracker's noise.
    pub fn begin_predicted_place(&mut self, from_ns: u64, mean: f64, variance: f64) {
        self.begin_place(from_ns);
        self.prior = (variance > 0.0 && variance.is_finite()).then_some((mean, variance));
    }

    /// The samples' mean, weighed with the prior where there is one and
    /// the tracker's noise is known.
    fn with_prior(&self, mean: f64) -> f64 {
        match (self.prior, self.noise_variance()) {
            (Some((prior, prior_var)), Some(noise)) if noise > 0.0 => {
                let (w_prior, w_samples) = (1.0 / prior_var, f64::from(self.worth) / noise);
                (prior * w_prior + mean * w_samples) / (w_prior + w_samples)
            }
            _ => mean,
        }
    }

    /// The encoders it was measured against are gone (a new robot, or the
    /// same one restarted): the value and the place go; the tracker's noise,
    /// learned over the places before, stays.
    pub fn forget(&mut self) {
        self.pool_noise();
        *self = Self {
            noise_var: self.noise_var,
            noise_dof: self.noise_dof,
            ..Self::default()
        };
    }

    /// A still pose acquired at `t_ns` measured `joint` where the encoder
    /// read `encoder`.
    pub fn update(&mut self, joint: f64, encoder: f64, t_ns: u64, filter: &BiasFilter) {
        if t_ns < self.place_from_ns {
            // Acquired before the joint left the place before.
            return;
        }
        let sample = joint - encoder;
        let moved = self.new_place;
        match self.value {
            Some(v) if !moved && t_ns > self.last_ns => {
                self.samples += 1;
                let averaging = ((t_ns - self.first_ns) as f64) < filter.time_constant_s * 1e9;
                let value = if averaging {
                    let delta = sample - self.sample_mean;
                    self.sample_mean += delta / f64::from(self.samples);
                    self.m2 += delta * (sample - self.sample_mean);
                    self.worth = self.samples;
                    self.with_prior(self.sample_mean)
                } else {
                    let dt_s = (t_ns - self.last_ns) as f64 / 1e9;
                    let alpha = 1.0 - (-dt_s / filter.time_constant_s).exp();
                    v + alpha * (sample - v)
                };
                self.value = Some(value);
                self.last_ns = t_ns;
            }
            Some(_) if !moved => {}
            _ => {
                self.pool_noise();
                *self = Self {
                    value: Some(sample),
                    place_from_ns: self.place_from_ns,
                    new_place: false,
                    prior: self.prior,
                    sample_mean: sample,
                    first_ns: t_ns,
                    last_ns: t_ns,
                    samples: 1,
                    worth: 1,
                    m2: 0.0,
                    noise_var: self.noise_var,
                    noise_dof: self.noise_dof,
                };
                self.value = Some(self.with_prior(sample));
            }
        }
    }

    /// Folds this place's spread into the pooled noise.
    fn pool_noise(&mut self) {
        let dof = f64::from(self.worth.saturating_sub(1));
        if dof < 1.0 {
            return;
        }
        let var = self.m2 / dof;
        let (pooled, n) = (self.noise_var.unwrap_or(var), self.noise_dof);
        self.noise_var = Some((pooled * n + var * dof) / (n + dof));
        self.noise_dof = (n + dof).min(NOISE_DOF_MAX);
        self.m2 = 0.0;
        self.worth = 1;
    }

    /// The standard error of the bias (joint units): the tracker's noise on
    /// this joint, as learned from the spread of the samples, over the root
    /// of the samples the value is worth, combined with the prediction's
    /// where the place had one; `None` until a spread is known.
    pub fn standard_error(&self) -> Option<f64> {
        self.value?;
        let noise = self.noise_variance()?;
        let samples_weight = f64::from(self.worth.max(1)) / noise;
        let prior_weight = self.prior.map_or(0.0, |(_, var)| 1.0 / var);
        Some((1.0 / (samples_weight + prior_weight)).sqrt())
    }

    /// The tracker's noise on this joint (variance of one sample): pooled
    /// over the places before and this one's spread.
    fn noise_variance(&self) -> Option<f64> {
        let here = (self.worth >= 2).then(|| self.m2 / f64::from(self.worth - 1));
        match (self.noise_var, here) {
            (Some(pooled), Some(here)) => {
                let dof = f64::from(self.worth - 1);
                Some((pooled * self.noise_dof + here * dof) / (self.noise_dof + dof))
            }
            (pooled, here) => pooled.or(here),
        }
    }

    /// Whether the bias was measured here since `since_ns` and is settled:
    /// a sample acquired since then, from a place measured by at least
    /// `needs.samples` samples over `needs.span_ns`.
    pub fn fresh_since(&self, since_ns: u64, needs: &Maturity) -> bool {
        let span = self.last_ns.saturating_sub(self.first_ns);
        self.value.is_some()
            && self.last_ns >= since_ns
            && self.samples >= needs.samples
            && (span >= needs.span_ns || needs.samples <= 1)
    }
}

/// What a bias needs before the last approach uses it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Maturity {
    /// Samples of the place.
    pub samples: u32,
    /// Time they span (ns).
    pub span_ns: u64,
}

impl Maturity {
    /// `config`'s `bias_samples` over `bias_average_s`, or fewer (down to
    /// one) when a tracker of `period_ns` would take longer than
    /// `bias_wait_s` to deliver them.
    pub fn of(config: &ServoConfig, period_ns: Option<u64>) -> Self {
        let wanted = config.bias_samples.max(1);
        let affordable = period_ns.map_or(wanted, |p| {
            1 + (config.bias_wait_s * 1e9 / p.max(1) as f64)
                .floor()
                .min(f64::from(wanted)) as u32
        });
        Self {
            samples: wanted.min(affordable),
            span_ns: (config.bias_average_s * 1e9) as u64,
        }
    }
}

/// Which leg of the approach a target is on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Leg {
    /// Back past the goal, to come at it again from its side (a joint the
    /// last leg found beyond its goal).
    Retreat,
    /// Toward the goal less the stand-off.
    First,
    /// The rest, with the bias measured at the end of the first: short of
    /// the goal by the bias's uncertainty, closing in as it shrinks, never
    /// back (a drive turned back goes through its backlash, and the bias
    /// with it).
    Last,
}

/// The stand-off of each joint for a move from `from` to `to` (motor
/// positions): the share `fraction` of the move, at least `min[j]`, on the
/// side the joint comes from; none for a joint that moves less than `min[j]`.
pub fn stand_off(from: [f64; 3], to: [f64; 3], fraction: f64, min: [f64; 3]) -> [f64; 3] {
    std::array::from_fn(|j| {
        let delta = to[j] - from[j];
        if delta.abs() <= min[j] {
            0.0
        } else {
            delta.signum() * (fraction * delta.abs()).max(min[j])
        }
    })
}

/// One step of `dt_s` of the command toward `goal`, the joints in step so
/// they arrive together (a straight line in joint space, so the tip comes
/// in along a line, not round a corner): the joint with the longest way to
/// go at its own limits sets the pace. A joint's limit is `max_speed[j]`,
/// and no faster than it can brake to rest at the goal with `max_decel[j]`
/// (`v ≤ √(2 a d)`).
pub fn slew(
    command: [f64; 3],
    goal: [f64; 3],
    max_speed: [f64; 3],
    max_decel: [f64; 3],
    dt_s: f64,
) -> [f64; 3] {
    let remaining: [f64; 3] = std::array::from_fn(|j| goal[j] - command[j]);
    let time_to_go = (0..3)
        .map(|j| {
            let d = remaining[j].abs();
            let speed = max_speed[j].min((2.0 * max_decel[j] * d).sqrt());
            if speed > 0.0 { d / speed } else { 0.0 }
        })
        .fold(0.0, f64::max);
    let share = if time_to_go <= dt_s {
        1.0
    } else {
        dt_s / time_to_go
    };
    std::array::from_fn(|j| command[j] + remaining[j] * share)
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn filter() -> BiasFilter {
        BiasFilter {
            time_constant_s: 0.2,
        }
    }

    #[test]
    fn the_standard_error_shrinks_with_the_samples_and_the_noise_is_learned_over_places() {
        let f = filter();
        let mut b = JointBias::default();
        b.update(1.0, 0.0, 0, &f);
        assert_eq!(b.standard_error(), None, "one sample: no spread yet");
        // ±0.2 about 1.0: a sample variance of 0.04·n/(n−1).
        for i in 1..=20u64 {
            let x = if i % 2 == 0 { 1.2 } else { 0.8 };
            b.update(x, 0.0, i * MS, &f);
        }
        let se = b.standard_error().unwrap();
        assert!(
            (se - (0.04f64 * 21.0 / 20.0 / 21.0).sqrt()).abs() < 0.01,
            "{se}"
        );
        // A new place: one sample, but the noise learned before still holds.
        b.begin_place(300 * MS);
        b.update(5.0, 10.0, 400 * MS, &f);
        let se = b.standard_error().unwrap();
        assert!((0.15..0.25).contains(&se), "{se}");
        // New encoders: the value goes, the tracker's noise stays.
        b.forget();
        assert_eq!((b.value(), b.standard_error()), (None, None));
        b.update(7.0, 0.0, 500 * MS, &f);
        assert_eq!(b.value(), Some(7.0));
        let se = b.standard_error().unwrap();
        assert!((0.15..0.25).contains(&se), "{se}");
    }

    #[test]
    fn a_predicted_place_weighs_the_prediction_with_its_samples_by_their_noise() {
        let f = filter();
        let mut b = JointBias::default();
        // A first place teaches the tracker's noise: ±0.2, a variance of
        // 0.04 · 20/19 over 20 samples.
        for i in 0..20u64 {
            let x = if i % 2 == 0 { 1.2 } else { 0.8 };
            b.update(x, 0.0, i * MS, &f);
        }
        let noise = 0.04 * 20.0 / 19.0;
        // The next place is predicted at 2.0 with the variance of one sample.
        b.begin_predicted_place(100 * MS, 2.0, noise);
        b.update(2.6, 0.0, 110 * MS, &f);
        assert!((b.value().unwrap() - 2.3).abs() < 1e-9, "{:?}", b.value());
        let se = b.standard_error().unwrap();
        assert!((se - (noise / 2.0).sqrt()).abs() < 1e-9, "{se}");
        // Two samples: worth twice the prediction, by the noise now pooled
        // with this place's spread (none: 19 degrees of freedom and 1).
        b.update(2.6, 0.0, 120 * MS, &f);
        let (w_prior, w_samples) = (1.0 / noise, 2.0 / (noise * 19.0 / 20.0));
        let expected = (2.0 * w_prior + 2.6 * w_samples) / (w_prior + w_samples);
        assert!((b.value().unwrap() - expected).abs() < 1e-9);
        // A place begun without a prediction is its samples alone.
        b.begin_place(200 * MS);
        b.update(3.0, 0.0, 210 * MS, &f);
        assert_eq!(b.value(), Some(3.0));
    }

    #[test]
    fn a_new_place_is_measured_afresh_and_averaged_then_filtered_in_time() {
        let f = filter();
        let mut b = JointBias::default();
        b.update(11.0, 10.0, 0, &f);
        assert_eq!(b.value(), Some(1.0));
        // Averaged with equal weight while they span less than τ (200 ms).
        b.update(11.2, 10.0, 10 * MS, &f);
        assert!((b.value().unwrap() - 1.1).abs() < 1e-12);
        // After that, one pose 200 ms later moves it 1 − 1/e of the way.
        b.update(12.1, 10.0, 210 * MS, &f);
        let expected = 1.1 + (1.0 - (-1.0f64).exp()) * (2.1 - 1.1);
        assert!((b.value().unwrap() - expected).abs() < 1e-12);
        // The joint leaves for a new place at 300 ms: a pose acquired before
        // that is of the old place and is not taken; the first after it is
        // the new place's first.
        b.begin_place(300 * MS);
        b.update(40.0, 10.0, 290 * MS, &f);
        assert!((b.value().unwrap() - expected).abs() < 1e-12);
        b.update(25.5, 25.0, 400 * MS, &f);
        assert_eq!(b.value(), Some(0.5));
    }

    #[test]
    fn fresh_needs_samples_since_unless_the_tracker_is_too_slow_to_wait_for_them() {
        // Three samples wanted, half a second to wait for them.
        let config = ServoConfig {
            bias_samples: 3,
            bias_wait_s: 0.5,
            ..ServoConfig::default()
        };
        let fast = Maturity::of(&config, Some(2 * MS));
        let ten_hz = Maturity::of(&config, Some(100 * MS));
        let one_hz = Maturity::of(&config, Some(1000 * MS));
        assert_eq!((fast.samples, ten_hz.samples, one_hz.samples), (3, 3, 1));
        let f = filter();
        let mut b = JointBias::default();
        b.update(1.0, 0.0, 100 * MS, &f);
        assert!(
            b.fresh_since(50 * MS, &one_hz),
            "one 1 Hz pose is all there is"
        );
        assert!(!b.fresh_since(50 * MS, &ten_hz));
        assert!(!b.fresh_since(150 * MS, &one_hz), "none since");
        for t in [102, 104] {
            b.update(1.0, 0.0, t * MS, &f);
        }
        assert!(
            !b.fresh_since(50 * MS, &fast),
            "three, but over 4 ms, not 50"
        );
        b.update(1.0, 0.0, 160 * MS, &f);
        assert!(b.fresh_since(50 * MS, &fast));
    }

    #[test]
    fn the_stand_off_is_a_share_of_the_move_on_the_side_it_comes_from() {
        let s = stand_off([0.0, 0.5, 60.0], [20.0, 0.6, 40.0], 0.05, [0.3, 0.3, 0.3]);
        assert_eq!(s, [1.0, 0.0, -1.0]);
        let s = stand_off([0.0; 3], [2.0, 0.0, 0.0], 0.05, [0.3; 3]);
        assert_eq!(s[0], 0.3, "at least the least stand-off");
        // 100/s for 1 ms: 0.1 of 1; the others in step, a tenth of their way.
        let next = slew([0.0; 3], [1.0, -0.5, 0.05], [100.0; 3], [1e9; 3], 1e-3);
        assert!((next[0] - 0.1).abs() < 1e-12);
        assert!((next[1] + 0.05).abs() < 1e-12 && (next[2] - 0.005).abs() < 1e-12);
        // Braking: from 0.05 away at 2/s² the speed is at most √(2·2·0.05).
        let next = slew([0.0; 3], [0.0, 0.0, 0.05], [100.0; 3], [2.0; 3], 1e-3);
        assert!((next[2] - (2.0f64 * 2.0 * 0.05).sqrt() * 1e-3).abs() < 1e-12);
        let mut c = [0.0; 3];
        for _ in 0..10_000 {
            c = slew(c, [1.0; 3], [100.0; 3], [50.0; 3], 1e-3);
        }
        assert_eq!(c, [1.0; 3], "lands on the goal");
    }
}
