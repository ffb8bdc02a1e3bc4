//! Robot calibration from rotation sweeps and needle-tip readings (design §3).

use std::fmt;

use formats::calibration::{Calibration, CalibrationQuality, CircleQuality};
use formats::feed::FeedSample;
use nalgebra::{
    Isometry3, Matrix3, Point3, Rotation3, Translation3, Unit, UnitQuaternion, Vector3,
};

use crate::fit::{self, Circle, FitError, Line, Rejection, RobustFit};
use crate::frame::{FrameError, fit_rigid, marker_frame};

/// Which input a calibration error is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Input {
    /// A sweep, by its index in the order given (0-based).
    Sweep(usize),
    /// The needle file (tip readings at the home pose).
    Needle,
}

impl fmt::Display for Input {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Input::Sweep(i) => write!(f, "sweep {}", i + 1),
            Input::Needle => f.write_str("needle file"),
        }
    }
}

/// Settings of the calibration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CalibrationOptions {
    /// Outlier rejection for every fit.
    pub rejection: Rejection,
    /// The smallest arc a sweep must span for its circles to locate the axis
    /// (degrees). Below it the centre of a circle is poorly determined.
    pub min_arc_deg: f64,
    /// Readings of a marker a sweep must have for its circle (after rejection).
    pub min_points_per_circle: usize,
    /// How far recorded translation may vary within one sweep (mm).
    pub max_translation_spread_mm: f64,
    /// How far a needle-file sample may be from the home pose (mm, and degrees
    /// for rotation) where joint values are recorded.
    pub home_tolerance: f64,
    /// Tip readings closer in depth than this count as the same depth (mm).
    pub min_depth_separation_mm: f64,
}

impl Default for CalibrationOptions {
    fn default() -> Self {
        Self {
            rejection: Rejection::default(),
            min_arc_deg: 45.0,
            min_points_per_circle: 10,
            max_translation_spread_mm: 0.5,
            home_tolerance: 0.5,
            min_depth_separation_mm: 1.0,
        }
    }
}

impl CalibrationOptions {
    /// The same calibration with plain least-squares fits (no outlier
    /// rejection): for showing what the rejection is worth.
    pub fn plain_least_squares() -> Self {
        Self {
            rejection: Rejection::none(),
            ..Self::default()
        }
    }
}

/// Why the recordings do not give a calibration; each says what is missing.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibrationError {
    /// Fewer than two sweeps.
    #[error(
        "{given} sweep(s) given; the axis needs at least 2 rotation sweeps at different translations"
    )]
    TooFewSweeps {
        /// Sweeps given.
        given: usize,
    },
    /// An input with no samples.
    #[error("{input} has no samples")]
    Empty {
        /// The input.
        input: Input,
    },
    /// Inputs with different numbers of markers.
    #[error("{input} has {found} markers, {expected_from} has {expected}")]
    MarkerCountMismatch {
        /// The input that differs.
        input: Input,
        /// Its marker count.
        found: usize,
        /// The input it was compared with.
        expected_from: Input,
        /// That input's marker count.
        expected: usize,
    },
    /// A NaN or infinite value.
    #[error("{input}, sample seq {seq}: {what} is not finite")]
    NonFinite {
        /// The input.
        input: Input,
        /// The sample's sequence number.
        seq: u64,
        /// Which value, e.g. `m2` or `tip`.
        what: String,
    },
    /// A sweep without recorded translation, which orients the axis.
    #[error("{input} records no translation_mm; sweeps need it to orient the axis")]
    NoTranslation {
        /// The sweep.
        input: Input,
    },
    /// Translation changes within a sweep.
    #[error(
        "{input}: translation_mm varies by {spread_mm:.3} mm within the sweep (at most {allowed_mm} mm); a sweep turns at one translation"
    )]
    TranslationVaries {
        /// The sweep.
        input: Input,
        /// Max − min recorded translation (mm).
        spread_mm: f64,
        /// The allowed spread (mm).
        allowed_mm: f64,
    },
    /// All sweeps at one translation.
    #[error(
        "all sweeps are at translation {translation_mm:.3} mm; the axis needs sweeps at different translations"
    )]
    SameTranslation {
        /// The common translation (mm).
        translation_mm: f64,
    },
    /// Too few readings of a marker in a sweep.
    #[error(
        "{input}, marker m{marker}: {points} usable readings, need at least {needed} for its circle"
    )]
    TooFewReadings {
        /// The sweep.
        input: Input,
        /// 1-based marker number.
        marker: usize,
        /// Readings kept.
        points: usize,
        /// Readings needed.
        needed: usize,
    },
    /// A sweep that turns too little.
    #[error(
        "{input}, marker m{marker}: the sweep spans {arc_deg:.1}° of rotation, need at least {needed_deg}°"
    )]
    ArcTooSmall {
        /// The sweep.
        input: Input,
        /// 1-based marker number.
        marker: usize,
        /// Arc the readings span (degrees).
        arc_deg: f64,
        /// Required arc (degrees).
        needed_deg: f64,
    },
    /// A circle that could not be fitted.
    #[error("{input}, marker m{marker}: circle fit failed: {source}")]
    Circle {
        /// The sweep.
        input: Input,
        /// 1-based marker number.
        marker: usize,
        /// Why.
        source: FitError,
    },
    /// The circle centres give no axis.
    #[error("axis fit through the circle centres failed: {0}")]
    Axis(FitError),
    /// A tip reading without its insertion depth.
    #[error(
        "needle file, sample seq {seq}: tip reading has no insertion_mm; the depths orient the needle"
    )]
    TipWithoutInsertion {
        /// The sample's sequence number.
        seq: u64,
    },
    /// Not enough distinct depths.
    #[error(
        "needle file has tip readings at {distinct} distinct insertion depth(s); need at least 2 (at least {separation_mm} mm apart)"
    )]
    TooFewTipDepths {
        /// Distinct depths found.
        distinct: usize,
        /// The separation that makes two depths distinct (mm).
        separation_mm: f64,
    },
    /// The needle line could not be fitted.
    #[error("needle line fit through the tip readings failed: {0}")]
    Needle(FitError),
    /// The needle file is not at the home pose.
    #[error(
        "needle file, sample seq {seq}: {joint} is {value:.3}, but tip readings must be taken at the home pose (translation 0, rotation 0)"
    )]
    NotAtHome {
        /// The sample's sequence number.
        seq: u64,
        /// `"translation_mm"` or `"rotation_deg"`.
        joint: &'static str,
        /// The recorded value (mm or degrees).
        value: f64,
    },
    /// A marker never seen at the home pose.
    #[error("marker m{marker} is never seen in the needle file, so the marker model lacks it")]
    MarkerNotSeenAtHome {
        /// 1-based marker number.
        marker: usize,
    },
    /// The home-pose markers make no frame.
    #[error("home-pose markers make no frame: {0}")]
    HomeFrame(FrameError),
    /// The needle runs along the axis.
    #[error(
        "needle line is parallel to the axis ({angle_deg:.3}° apart); the exit angle must be well away from 0°"
    )]
    NeedleAlongAxis {
        /// Angle between needle and axis (degrees).
        angle_deg: f64,
    },
}

impl CalibrationError {
    /// The input the error is about, where it is about one.
    pub fn input(&self) -> Option<Input> {
        use CalibrationError::*;
        match self {
            Empty { input }
            | MarkerCountMismatch { input, .. }
            | NonFinite { input, .. }
            | NoTranslation { input }
            | TranslationVaries { input, .. }
            | TooFewReadings { input, .. }
            | ArcTooSmall { input, .. }
            | Circle { input, .. } => Some(*input),
            TipWithoutInsertion { .. }
            | TooFewTipDepths { .. }
            | Needle(_)
            | NotAtHome { .. }
            | MarkerNotSeenAtHome { .. }
            | HomeFrame(_) => Some(Input::Needle),
            TooFewSweeps { .. } | SameTranslation { .. } | Axis(_) | NeedleAlongAxis { .. } => None,
        }
    }
}

/// A fitted circle and where it came from.
struct SweepCircle {
    sweep: usize,
    marker: usize,
    fit: RobustFit<Circle>,
    points: usize,
    arc_deg: f64,
}

/// Calibrates the robot from rotation sweeps (each at one translation, recorded
/// in `translation_mm`) and a needle file (tip readings with `insertion_mm` at
/// the home pose, with the markers).
#[allow(
    clippy::too_many_lines,
    reason = "one computation, read top to bottom: circles, axis, needle line, frame, quality; each step is a named fit"
)]
pub fn calibrate(
    sweeps: &[&[FeedSample]],
    needle: &[FeedSample],
    options: &CalibrationOptions,
) -> Result<Calibration, CalibrationError> {
    if sweeps.len() < 2 {
        return Err(CalibrationError::TooFewSweeps {
            given: sweeps.len(),
        });
    }
    let marker_count = check_inputs(sweeps, needle)?;
    let translations = sweeps
        .iter()
        .enumerate()
        .map(|(i, s)| sweep_translation(Input::Sweep(i), s, options))
        .collect::<Result<Vec<_>, _>>()?;

    // 1. A circle per sweep and marker.
    let mut circles = Vec::new();
    for (s, samples) in sweeps.iter().enumerate() {
        for k in 0..marker_count {
            circles.push(fit_sweep_circle(s, k, samples, options)?);
        }
    }

    // 2. The axis through the centres, oriented toward higher translation.
    let centres: Vec<Point3<f64>> = circles.iter().map(|c| c.fit.shape.centre).collect();
    let axis_fit =
        fit::fit_line_robust(&centres, &options.rejection).map_err(CalibrationError::Axis)?;
    let axis = orient_axis(&axis_fit, &circles, &translations)?;

    // 3. The needle line, oriented toward deeper insertion.
    let (tips, depths) = tip_readings(needle, options)?;
    let needle_fit =
        fit::fit_line_robust(&tips, &options.rejection).map_err(CalibrationError::Needle)?;
    let needle_line = orient_toward_depth(needle_fit.shape, &tips, &depths);

    // 4. The robot frame. The free needle line gives the skew figure; the
    //    frame uses the needle line refitted so that it meets the axis.
    let (free_origin, skew_mm) =
        axis.closest_approach(&needle_line)
            .ok_or_else(|| CalibrationError::NeedleAlongAxis {
                angle_deg: needle_line
                    .direction
                    .dot(&axis.direction)
                    .abs()
                    .min(1.0)
                    .acos()
                    .to_degrees(),
            })?;
    let kept_tips: Vec<(Point3<f64>, f64)> = tips
        .iter()
        .zip(&depths)
        .zip(&needle_fit.inliers)
        .filter(|(_, k)| **k)
        .map(|((p, d), _)| (*p, *d))
        .collect();
    let (origin, n) = needle_from_axis(&axis, &kept_tips)?;
    let z = axis.direction.into_inner();
    let exit_angle_rad = n.dot(&z).clamp(-1.0, 1.0).acos();
    let y = n.cross(&z).normalize();
    let x = y.cross(&z);
    let rotation = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
    let scanner_from_robot = Isometry3::from_parts(
        Translation3::from(origin.coords),
        UnitQuaternion::from_rotation_matrix(&rotation),
    );

    // 5. The marker body at home.
    let home = marker_model(needle, marker_count)?;
    let robot_from_marker_home = scanner_from_robot.inverse() * home.scanner_from_marker;

    let free_n = needle_line.direction.into_inner();
    let insertion_zero_offset_mm = Some(
        kept_tips
            .iter()
            .map(|(p, d)| (p - free_origin).dot(&free_n) - d)
            .sum::<f64>()
            / kept_tips.len() as f64,
    );
    let kept_circles = || {
        circles
            .iter()
            .zip(&axis_fit.inliers)
            .filter(|(_, k)| **k)
            .map(|(c, _)| c)
    };
    let axis_normal_max_deg = kept_circles()
        .map(|c| {
            c.fit
                .shape
                .normal
                .dot(&z)
                .abs()
                .min(1.0)
                .acos()
                .to_degrees()
        })
        .fold(0.0, f64::max);
    let quality = CalibrationQuality {
        circles: circles
            .iter()
            .zip(&axis_fit.inliers)
            .map(|(c, kept)| CircleQuality {
                sweep: c.sweep,
                marker: c.marker + 1,
                points: c.points,
                points_rejected: c.fit.rejected(),
                rms_mm: c.fit.rms,
                radius_mm: c.fit.shape.radius,
                arc_deg: c.arc_deg,
                rejected: !kept,
            })
            .collect(),
        circles_rejected: axis_fit.rejected(),
        axis_rms_mm: axis_fit.rms,
        axis_normal_max_deg,
        tip_readings_used: tips.len() - needle_fit.rejected(),
        tip_readings_rejected: needle_fit.rejected(),
        needle_rms_mm: needle_fit.rms,
        axis_needle_skew_mm: skew_mm,
        insertion_zero_offset_mm,
        marker_model_fre_mm: home.fre_mm,
    };
    Ok(Calibration {
        scanner_from_robot,
        robot_from_marker_home,
        exit_angle_rad,
        marker_model_mm: home.model,
        quality: Some(quality),
        timing: None,
    })
}

/// Checks that every input has samples, one marker count, and finite values;
/// returns the marker count.
fn check_inputs(
    sweeps: &[&[FeedSample]],
    needle: &[FeedSample],
) -> Result<usize, CalibrationError> {
    let inputs = sweeps
        .iter()
        .enumerate()
        .map(|(i, s)| (Input::Sweep(i), *s))
        .chain(std::iter::once((Input::Needle, needle)));
    let mut expected: Option<(Input, usize)> = None;
    for (input, samples) in inputs {
        let first = samples.first().ok_or(CalibrationError::Empty { input })?;
        let count = first.markers.len();
        match expected {
            None => expected = Some((input, count)),
            Some((from, n)) if n != count => {
                return Err(CalibrationError::MarkerCountMismatch {
                    input,
                    found: count,
                    expected_from: from,
                    expected: n,
                });
            }
            Some(_) => {}
        }
        for s in samples {
            let non_finite = |what: String| CalibrationError::NonFinite {
                input,
                seq: s.seq,
                what,
            };
            for (k, m) in s.markers.iter().enumerate() {
                if m.is_some_and(|p| p.iter().any(|v| !v.is_finite())) {
                    return Err(non_finite(format!("m{}", k + 1)));
                }
            }
            if s.tip.is_some_and(|p| p.iter().any(|v| !v.is_finite())) {
                return Err(non_finite("tip".into()));
            }
            let j = &s.joints;
            for (name, v) in [
                ("translation_mm", j.translation_mm),
                ("rotation_deg", j.rotation_rad),
                ("insertion_mm", j.insertion_mm),
            ] {
                if v.is_some_and(|v| !v.is_finite()) {
                    return Err(non_finite(name.into()));
                }
            }
        }
    }
    Ok(expected.map_or(0, |(_, n)| n))
}

/// The sweep's translation: the median of its recorded values, which must agree.
fn sweep_translation(
    input: Input,
    samples: &[FeedSample],
    options: &CalibrationOptions,
) -> Result<f64, CalibrationError> {
    let values: Vec<f64> = samples
        .iter()
        .filter_map(|s| s.joints.translation_mm)
        .collect();
    if values.is_empty() {
        return Err(CalibrationError::NoTranslation { input });
    }
    let (lo, hi) = values
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(*v), hi.max(*v))
        });
    if hi - lo > options.max_translation_spread_mm {
        return Err(CalibrationError::TranslationVaries {
            input,
            spread_mm: hi - lo,
            allowed_mm: options.max_translation_spread_mm,
        });
    }
    Ok(fit::median(values))
}

fn fit_sweep_circle(
    sweep: usize,
    marker: usize,
    samples: &[FeedSample],
    options: &CalibrationOptions,
) -> Result<SweepCircle, CalibrationError> {
    let input = Input::Sweep(sweep);
    let points: Vec<Point3<f64>> = samples.iter().filter_map(|s| s.markers[marker]).collect();
    let needed = options.min_points_per_circle.max(3);
    let too_few = |points| CalibrationError::TooFewReadings {
        input,
        marker: marker + 1,
        points,
        needed,
    };
    if points.len() < needed {
        return Err(too_few(points.len()));
    }
    let fit =
        fit::fit_circle_robust(&points, &options.rejection).map_err(|source| match source {
            FitError::TooFewPoints { given, .. } => too_few(given),
            source => CalibrationError::Circle {
                input,
                marker: marker + 1,
                source,
            },
        })?;
    let kept: Vec<Point3<f64>> = points
        .iter()
        .zip(&fit.inliers)
        .filter(|(_, k)| **k)
        .map(|(p, _)| *p)
        .collect();
    if kept.len() < needed {
        return Err(too_few(kept.len()));
    }
    let arc_deg = fit::arc_span(&fit.shape, &kept).to_degrees();
    if arc_deg < options.min_arc_deg {
        return Err(CalibrationError::ArcTooSmall {
            input,
            marker: marker + 1,
            arc_deg,
            needed_deg: options.min_arc_deg,
        });
    }
    Ok(SweepCircle {
        sweep,
        marker,
        fit,
        points: points.len(),
        arc_deg,
    })
}

/// Orients the axis from the lowest-translation sweep toward the highest: the
/// same marker's centre moves along +ẑ when the translation grows.
fn orient_axis(
    axis: &RobustFit<Line>,
    circles: &[SweepCircle],
    translations: &[f64],
) -> Result<Line, CalibrationError> {
    let by_translation = |pick: fn(f64, f64) -> bool| {
        (0..translations.len())
            .reduce(|a, b| {
                if pick(translations[b], translations[a]) {
                    b
                } else {
                    a
                }
            })
            .expect("at least two sweeps")
    };
    let (low, high) = (by_translation(|a, b| a < b), by_translation(|a, b| a > b));
    if translations[high] - translations[low] < 1e-9 {
        return Err(CalibrationError::SameTranslation {
            translation_mm: translations[low],
        });
    }
    let d = axis.shape.direction.into_inner();
    let centre = |s: usize, k: usize| {
        circles
            .iter()
            .find(|c| c.sweep == s && c.marker == k)
            .map(|c| c.fit.shape.centre)
    };
    let along: f64 = circles
        .iter()
        .filter(|c| c.sweep == low)
        .filter_map(|c| Some((centre(high, c.marker)? - c.fit.shape.centre).dot(&d)))
        .sum();
    let direction = if along >= 0.0 {
        axis.shape.direction
    } else {
        -axis.shape.direction
    };
    Ok(Line {
        point: axis.shape.point,
        direction,
    })
}

/// Tip readings and their depths; refuses readings without a depth, samples
/// away from home, and fewer than two distinct depths.
fn tip_readings(
    needle: &[FeedSample],
    options: &CalibrationOptions,
) -> Result<(Vec<Point3<f64>>, Vec<f64>), CalibrationError> {
    let mut tips = Vec::new();
    let mut depths = Vec::new();
    for s in needle {
        for (joint, value) in [
            ("translation_mm", s.joints.translation_mm),
            ("rotation_deg", s.joints.rotation_rad.map(f64::to_degrees)),
        ] {
            if let Some(value) = value.filter(|v| v.abs() > options.home_tolerance) {
                return Err(CalibrationError::NotAtHome {
                    seq: s.seq,
                    joint,
                    value,
                });
            }
        }
        if let Some(tip) = s.tip {
            let depth = s
                .joints
                .insertion_mm
                .ok_or(CalibrationError::TipWithoutInsertion { seq: s.seq })?;
            tips.push(tip);
            depths.push(depth);
        }
    }
    let mut sorted = depths.clone();
    sorted.sort_by(f64::total_cmp);
    let distinct = sorted
        .windows(2)
        .filter(|w| w[1] - w[0] >= options.min_depth_separation_mm)
        .count()
        + usize::from(!sorted.is_empty());
    if distinct < 2 {
        return Err(CalibrationError::TooFewTipDepths {
            distinct,
            separation_mm: options.min_depth_separation_mm,
        });
    }
    Ok((tips, depths))
}

/// The needle as the kinematics of design §4 have it: a line that leaves the
/// axis at the origin, with each tip at its recorded insertion depth along it
/// (`tip = origin + L·n̂`). Returns the origin and the needle direction.
///
/// In axis coordinates each tip has an axial position `z` and a radial offset
/// `r ⊥ ẑ`; the model is `r = L sin a · û` and `z = z₀ + L cos a`. The azimuth
/// `û ∝ Σ L r` is read with each tip's full lever from the axis (15–60 mm), not
/// with the readings' span, and fixes x̂. For the exit angle `a` the residual
/// is minimised by Newton's method, with `z₀` solved in closed form. A free
/// line through the readings extrapolated back to the axis would put the origin
/// several times further off; its skew and zero offset are still reported.
fn needle_from_axis(
    axis: &Line,
    tips: &[(Point3<f64>, f64)],
) -> Result<(Point3<f64>, Vector3<f64>), CalibrationError> {
    let z = axis.direction.into_inner();
    let split: Vec<(Vector3<f64>, f64, f64)> = tips
        .iter()
        .map(|(p, depth)| {
            let v = p - axis.point;
            let along = v.dot(&z);
            (v - z * along, along, *depth)
        })
        .collect();
    let lever = split
        .iter()
        .fold(Vector3::zeros(), |s, (r, _, l)| s + r * *l);
    let along_axis = || CalibrationError::NeedleAlongAxis { angle_deg: 0.0 };
    if lever.norm() < 1e-9 {
        return Err(along_axis());
    }
    let u = lever.normalize();
    let n = split.len() as f64;
    let mean_z = split.iter().map(|(_, z, _)| z).sum::<f64>() / n;
    let mean_l = split.iter().map(|(_, _, l)| l).sum::<f64>() / n;
    // f(a) = Q sin²a + S cos²a − 2P sin a − 2R cos a, the residual up to a constant.
    let p = split.iter().map(|(r, _, l)| r.dot(&u) * l).sum::<f64>();
    let q = split.iter().map(|(_, _, l)| l * l).sum::<f64>();
    let r = split
        .iter()
        .map(|(_, z, l)| (z - mean_z) * (l - mean_l))
        .sum::<f64>();
    let s = split
        .iter()
        .map(|(_, _, l)| (l - mean_l).powi(2))
        .sum::<f64>();
    let mut a = (p / q).atan2(if s > 0.0 { r / s } else { 0.0 });
    for _ in 0..30 {
        let (sin, cos) = a.sin_cos();
        let d1 = -2.0 * p * cos + 2.0 * r * sin + (q - s) * (2.0 * a).sin();
        let d2 = 2.0 * p * sin + 2.0 * r * cos + 2.0 * (q - s) * (2.0 * a).cos();
        if d2 <= 0.0 {
            break;
        }
        let step = d1 / d2;
        a -= step;
        if step.abs() < 1e-14 {
            break;
        }
    }
    if !(a > 1e-6 && a < std::f64::consts::PI - 1e-6) {
        return Err(CalibrationError::NeedleAlongAxis {
            angle_deg: a.to_degrees(),
        });
    }
    let (sin, cos) = a.sin_cos();
    let z0 = mean_z - mean_l * cos;
    Ok((axis.point + z * z0, u * sin + z * cos))
}

/// Orients a line through tip readings so that deeper readings lie further along it.
fn orient_toward_depth(line: Line, tips: &[Point3<f64>], depths: &[f64]) -> Line {
    let d = line.direction.into_inner();
    let mean_depth = depths.iter().sum::<f64>() / depths.len() as f64;
    let along: f64 = tips
        .iter()
        .zip(depths)
        .map(|(p, depth)| (depth - mean_depth) * (p - line.point).dot(&d))
        .sum();
    Line {
        point: line.point,
        direction: if along >= 0.0 {
            line.direction
        } else {
            Unit::new_unchecked(-d)
        },
    }
}

/// The marker body as seen at the home pose.
struct HomeMarkers {
    /// Marker coordinates in the three-point frame of m1…m3 (mm).
    model: Vec<Point3<f64>>,
    /// That frame at home, in scanner coordinates.
    scanner_from_marker: Isometry3<f64>,
    /// Median FRE of the individual home-pose samples against the model (mm).
    fre_mm: f64,
}

/// The marker model from the home-pose readings of the needle file: each
/// marker's robust position (median, then the mean of the readings near it),
/// expressed in the three-point frame of m1…m3.
fn marker_model(
    needle: &[FeedSample],
    marker_count: usize,
) -> Result<HomeMarkers, CalibrationError> {
    let mut home = Vec::with_capacity(marker_count);
    for k in 0..marker_count {
        let readings: Vec<Point3<f64>> = needle.iter().filter_map(|s| s.markers[k]).collect();
        if readings.is_empty() {
            return Err(CalibrationError::MarkerNotSeenAtHome { marker: k + 1 });
        }
        home.push(robust_location(&readings));
    }
    let scanner_from_marker =
        marker_frame(&home[0], &home[1], &home[2]).map_err(CalibrationError::HomeFrame)?;
    let model: Vec<Point3<f64>> = home
        .iter()
        .map(|p| scanner_from_marker.inverse() * p)
        .collect();
    let fres: Vec<f64> = needle
        .iter()
        .filter_map(|s| fit_rigid(&model, &s.markers).ok())
        .map(|f| f.fre_mm)
        .collect();
    Ok(HomeMarkers {
        model,
        scanner_from_marker,
        fre_mm: fit::median(fres),
    })
}

/// A static point read several times: the coordinate-wise median, then the
/// mean of the readings within six times the median distance from it, so that
/// spikes are left out (at least half the readings are always kept).
fn robust_location(readings: &[Point3<f64>]) -> Point3<f64> {
    let axis = |i: usize| fit::median(readings.iter().map(|p| p[i]).collect());
    let med = Point3::new(axis(0), axis(1), axis(2));
    let distances: Vec<f64> = readings.iter().map(|p| (p - med).norm()).collect();
    let threshold = (6.0 * fit::median(distances.clone())).max(1e-6);
    let near: Vec<&Point3<f64>> = readings
        .iter()
        .zip(&distances)
        .filter(|(_, d)| **d <= threshold)
        .map(|(p, _)| p)
        .collect();
    let sum = near.iter().fold(Vector3::zeros(), |s, p| s + p.coords);
    Point3::from(sum / near.len() as f64)
}
