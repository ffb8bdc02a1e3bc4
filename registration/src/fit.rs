//! Robust geometric fits: plane, circle in 3-D, and line (design §3).
//!
//! Outliers are rejected with one rule throughout: a point whose residual lies
//! beyond `median + k · 1.4826 · MAD` of the current residuals is left out, the
//! shape is refitted on the rest, and this repeats until the set of kept points
//! stops changing. 1.4826 · MAD estimates σ for normal noise; with the default
//! `k = 4` a normally distributed residual is rejected about once in 10⁴.

use nalgebra::{Matrix3, Point2, Point3, Unit, Vector2, Vector3};

/// Residuals below this are equal as far as the rejection rule goes (mm). Without
/// a floor, noise-free data (MAD = 0) would reject points over rounding alone.
const RESIDUAL_FLOOR_MM: f64 = 1e-6;

/// How outliers are rejected.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rejection {
    /// `k` in `median + k · 1.4826 · MAD`; `f64::INFINITY` keeps every point.
    pub mad_multiple: f64,
    /// Whether the line fit starts from the least-median-of-squares line through
    /// a pair of points (robust to a large share of outliers) or from the plain
    /// least-squares line.
    pub robust_start: bool,
    /// Refits before giving up on convergence (the last fit is kept).
    pub max_iterations: usize,
}

impl Default for Rejection {
    fn default() -> Self {
        Self {
            mad_multiple: 4.0,
            robust_start: true,
            max_iterations: 20,
        }
    }
}

impl Rejection {
    /// Plain least squares: every point kept, no robust start.
    pub fn none() -> Self {
        Self {
            mad_multiple: f64::INFINITY,
            robust_start: false,
            max_iterations: 1,
        }
    }
}

/// Why a shape could not be fitted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FitError {
    /// Fewer points than the shape needs.
    #[error("{given} points, need at least {needed}")]
    TooFewPoints {
        /// Points given (or kept after rejection).
        given: usize,
        /// Points the shape needs.
        needed: usize,
    },
    /// The points do not determine the shape (all coincident, or collinear for
    /// a circle).
    #[error("points are degenerate for a {shape}: {why}")]
    Degenerate {
        /// `"plane"`, `"circle"` or `"line"`.
        shape: &'static str,
        /// What is degenerate.
        why: &'static str,
    },
}

/// A plane through `point` with unit `normal` (sign arbitrary).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plane {
    /// A point on the plane (the centroid of the fitted points).
    pub point: Point3<f64>,
    /// Unit normal.
    pub normal: Unit<Vector3<f64>>,
}

/// A line through `point` along unit `direction`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Line {
    /// A point on the line (the centroid of the kept points).
    pub point: Point3<f64>,
    /// Unit direction (sign arbitrary unless the caller orients it).
    pub direction: Unit<Vector3<f64>>,
}

impl Line {
    /// Distance of `p` from the line.
    pub fn distance(&self, p: &Point3<f64>) -> f64 {
        let v = p - self.point;
        (v - self.direction.into_inner() * v.dot(&self.direction)).norm()
    }

    /// The point of the line nearest `p`.
    pub fn closest_point(&self, p: &Point3<f64>) -> Point3<f64> {
        self.point + self.direction.into_inner() * (p - self.point).dot(&self.direction)
    }

    /// The point of this line nearest `other`, and the distance between the
    /// lines; `None` for parallel lines, where no single point is nearest.
    pub fn closest_approach(&self, other: &Line) -> Option<(Point3<f64>, f64)> {
        let (d1, d2) = (self.direction.into_inner(), other.direction.into_inner());
        let w = self.point - other.point;
        let b = d1.dot(&d2);
        let denom = 1.0 - b * b;
        if denom < 1e-12 {
            return None;
        }
        let (d, e) = (d1.dot(&w), d2.dot(&w));
        let s = (b * e - d) / denom;
        let t = (e - b * d) / denom;
        let p1 = self.point + d1 * s;
        let p2 = other.point + d2 * t;
        Some((p1, (p1 - p2).norm()))
    }
}

/// A circle in 3-D.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Circle {
    /// Centre (mm).
    pub centre: Point3<f64>,
    /// Unit normal of the circle's plane (sign arbitrary).
    pub normal: Unit<Vector3<f64>>,
    /// Radius (mm).
    pub radius: f64,
}

impl Circle {
    /// 3-D distance of `p` from the circle: `√(h² + (ρ − r)²)` with `h` the
    /// out-of-plane offset and `ρ` the in-plane distance from the centre.
    pub fn distance(&self, p: &Point3<f64>) -> f64 {
        let v = p - self.centre;
        let h = v.dot(&self.normal);
        let rho = (v - self.normal.into_inner() * h).norm();
        h.hypot(rho - self.radius)
    }
}

/// A robust fit's result: the shape, which points it kept, and how well they fit.
#[derive(Debug, Clone, PartialEq)]
pub struct RobustFit<S> {
    /// The fitted shape.
    pub shape: S,
    /// `inliers[i]` is whether point `i` was kept.
    pub inliers: Vec<bool>,
    /// RMS residual of the kept points (mm).
    pub rms: f64,
}

impl<S> RobustFit<S> {
    /// Points rejected as outliers.
    pub fn rejected(&self) -> usize {
        self.inliers.iter().filter(|k| !**k).count()
    }
}

fn centroid<'a>(points: impl Iterator<Item = &'a Point3<f64>>) -> Option<Point3<f64>> {
    let (sum, n) = points.fold((Vector3::zeros(), 0usize), |(s, n), p| {
        (s + p.coords, n + 1)
    });
    (n > 0).then(|| Point3::from(sum / n as f64))
}

/// Eigenvalues (ascending) and eigenvectors of the points' scatter about `c`.
fn scatter_eigen(points: &[Point3<f64>], c: &Point3<f64>) -> ([f64; 3], [Vector3<f64>; 3]) {
    let scatter = points.iter().fold(Matrix3::zeros(), |m, p| {
        let v = p - c;
        m + v * v.transpose()
    });
    let eig = scatter.symmetric_eigen();
    let mut order = [0, 1, 2];
    order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    (
        order.map(|i| eig.eigenvalues[i]),
        order.map(|i| eig.eigenvectors.column(i).into_owned()),
    )
}

/// The centroid of a point set and the eigenvalues (ascending) and
/// eigenvectors of the scatter about it: what plane and line fits read their
/// shape from.
struct PrincipalAxes {
    centroid: Point3<f64>,
    values: [f64; 3],
    vectors: [Vector3<f64>; 3],
}

/// The principal axes of at least `needed` points.
fn principal_axes(points: &[Point3<f64>], needed: usize) -> Result<PrincipalAxes, FitError> {
    let centroid = centroid(points.iter())
        .filter(|_| points.len() >= needed)
        .ok_or(FitError::TooFewPoints {
            given: points.len(),
            needed,
        })?;
    let (values, vectors) = scatter_eigen(points, &centroid);
    Ok(PrincipalAxes {
        centroid,
        values,
        vectors,
    })
}

/// Least-squares plane (total least squares, by the scatter's eigenvectors).
pub fn fit_plane(points: &[Point3<f64>]) -> Result<Plane, FitError> {
    let PrincipalAxes {
        centroid: c,
        values,
        vectors,
    } = principal_axes(points, 3)?;
    // The middle eigenvalue measures the spread across the dominant direction:
    // relative to it below 1e-12 (a spread ratio of 1e-6), the points are
    // collinear to rounding and the plane is not determined.
    if values[2] < 1e-18 || values[1] <= 1e-12 * values[2] {
        return Err(FitError::Degenerate {
            shape: "plane",
            why: "points are collinear or coincident",
        });
    }
    Ok(Plane {
        point: c,
        normal: Unit::new_normalize(vectors[0]),
    })
}

/// Least-squares line (total least squares).
pub fn fit_line(points: &[Point3<f64>]) -> Result<Line, FitError> {
    let PrincipalAxes {
        centroid: c,
        values,
        vectors,
    } = principal_axes(points, 2)?;
    if values[2] < 1e-18 {
        return Err(FitError::Degenerate {
            shape: "line",
            why: "all points coincide",
        });
    }
    Ok(Line {
        point: c,
        direction: Unit::new_normalize(vectors[2]),
    })
}

/// Two unit vectors spanning the plane normal to unit `n`, with `u × v = n`.
fn plane_basis(n: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let helper = if n.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let u = n.cross(&helper).normalize();
    (u, n.cross(&u))
}

/// Least-squares circle in 3-D: the plane first, then the circle in it
/// (algebraic Kåsa fit, refined by Gauss–Newton on the geometric distance).
pub fn fit_circle(points: &[Point3<f64>]) -> Result<Circle, FitError> {
    let plane = fit_plane(points)?;
    let n = plane.normal.into_inner();
    let (u, v) = plane_basis(&n);
    let flat: Vec<Point2<f64>> = points
        .iter()
        .map(|p| {
            let d = p - plane.point;
            Point2::new(d.dot(&u), d.dot(&v))
        })
        .collect();
    let (centre, radius) = fit_circle_2d(&flat)?;
    Ok(Circle {
        centre: plane.point + u * centre.x + v * centre.y,
        normal: plane.normal,
        radius,
    })
}

fn fit_circle_2d(points: &[Point2<f64>]) -> Result<(Point2<f64>, f64), FitError> {
    let degenerate = FitError::Degenerate {
        shape: "circle",
        why: "points are collinear",
    };
    // Kåsa: x² + y² + a x + b y + c = 0, linear in (a, b, c).
    let mut ata = Matrix3::zeros();
    let mut atb = Vector3::zeros();
    for p in points {
        let row = Vector3::new(p.x, p.y, 1.0);
        ata += row * row.transpose();
        atb -= row * (p.x * p.x + p.y * p.y);
    }
    let abc = ata.lu().solve(&atb).ok_or(degenerate.clone())?;
    let mut centre = Point2::new(-abc.x / 2.0, -abc.y / 2.0);
    let r2 = centre.coords.norm_squared() - abc.z;
    if !(r2.is_finite() && r2 > 0.0) {
        return Err(degenerate);
    }
    let mut radius = r2.sqrt();
    // Gauss–Newton on e_i = |p_i − c| − r.
    for _ in 0..50 {
        let mut jtj = Matrix3::zeros();
        let mut jte = Vector3::zeros();
        for p in points {
            let d: Vector2<f64> = p - centre;
            let dist = d.norm();
            if dist < 1e-12 {
                continue;
            }
            let j = Vector3::new(-d.x / dist, -d.y / dist, -1.0);
            let e = dist - radius;
            jtj += j * j.transpose();
            jte += j * e;
        }
        let Some(step) = jtj.lu().solve(&(-jte)) else {
            break;
        };
        centre += Vector2::new(step.x, step.y);
        radius += step.z;
        if step.norm() < 1e-12 * (1.0 + radius) {
            break;
        }
    }
    if !(radius.is_finite() && radius > 0.0) {
        return Err(degenerate);
    }
    Ok((centre, radius))
}

/// The residual below which a point is kept: `median + k · 1.4826 · MAD`.
fn inlier_threshold(residuals: &[f64], mad_multiple: f64) -> f64 {
    if mad_multiple.is_infinite() {
        return f64::INFINITY;
    }
    let med = median(residuals.to_vec());
    let mad = median(residuals.iter().map(|r| (r - med).abs()).collect());
    (med + mad_multiple * 1.4826 * mad).max(RESIDUAL_FLOOR_MM)
}

/// Median of a non-empty list (0 for an empty one).
pub fn median(mut values: Vec<f64>) -> f64 {
    if values.is_empty() {
        return 0.0;
    }
    values.sort_by(f64::total_cmp);
    let n = values.len();
    if n % 2 == 1 {
        values[n / 2]
    } else {
        0.5 * (values[n / 2 - 1] + values[n / 2])
    }
}

/// Iterates fit → residuals → reject until the kept set is stable.
fn reject_and_refit<S>(
    points: &[Point3<f64>],
    mut inliers: Vec<bool>,
    rejection: &Rejection,
    needed: usize,
    fit: impl Fn(&[Point3<f64>]) -> Result<S, FitError>,
    distance: impl Fn(&S, &Point3<f64>) -> f64,
) -> Result<RobustFit<S>, FitError> {
    let kept = |inliers: &[bool]| -> Vec<Point3<f64>> {
        points
            .iter()
            .zip(inliers)
            .filter(|(_, k)| **k)
            .map(|(p, _)| *p)
            .collect()
    };
    let mut shape = fit(&kept(&inliers))?;
    for _ in 0..rejection.max_iterations {
        let residuals: Vec<f64> = points.iter().map(|p| distance(&shape, p)).collect();
        let kept_residuals: Vec<f64> = residuals
            .iter()
            .zip(&inliers)
            .filter(|(_, k)| **k)
            .map(|(r, _)| *r)
            .collect();
        let threshold = inlier_threshold(&kept_residuals, rejection.mad_multiple);
        let next: Vec<bool> = residuals.iter().map(|r| *r <= threshold).collect();
        let count = next.iter().filter(|k| **k).count();
        if count < needed {
            return Err(FitError::TooFewPoints {
                given: count,
                needed,
            });
        }
        if next == inliers {
            break;
        }
        inliers = next;
        shape = fit(&kept(&inliers))?;
    }
    let kept_points = kept(&inliers);
    let rms = (kept_points
        .iter()
        .map(|p| distance(&shape, p).powi(2))
        .sum::<f64>()
        / kept_points.len() as f64)
        .sqrt();
    Ok(RobustFit {
        shape,
        inliers,
        rms,
    })
}

/// Circle fit with outlier rejection.
pub fn fit_circle_robust(
    points: &[Point3<f64>],
    rejection: &Rejection,
) -> Result<RobustFit<Circle>, FitError> {
    reject_and_refit(
        points,
        vec![true; points.len()],
        rejection,
        3,
        fit_circle,
        Circle::distance,
    )
}

/// Pairs tried by the least-median-of-squares start, at most.
const MAX_LMEDS_PAIRS: usize = 4096;

/// Line fit with outlier rejection. With `robust_start`, the first inlier set
/// comes from the least-median-of-squares line through a pair of the points, so
/// that even one far outlier among a handful (a tip reading off by 6 mm among
/// eight) cannot drag the starting line toward itself.
pub fn fit_line_robust(
    points: &[Point3<f64>],
    rejection: &Rejection,
) -> Result<RobustFit<Line>, FitError> {
    let n = points.len();
    let mut inliers = vec![true; n];
    if rejection.robust_start && n >= 3 {
        let pairs = n * (n - 1) / 2;
        let stride = pairs.div_ceil(MAX_LMEDS_PAIRS).max(1);
        let mut best: Option<(f64, Line)> = None;
        let mut k = 0usize;
        for i in 0..n {
            for j in (i + 1)..n {
                k += 1;
                if k % stride != 0 {
                    continue;
                }
                let d = points[j] - points[i];
                if d.norm() < RESIDUAL_FLOOR_MM {
                    continue;
                }
                let line = Line {
                    point: points[i],
                    direction: Unit::new_normalize(d),
                };
                let med = median(points.iter().map(|p| line.distance(p)).collect());
                if best.as_ref().is_none_or(|(m, _)| med < *m) {
                    best = Some((med, line));
                }
            }
        }
        if let Some((_, line)) = best {
            let residuals: Vec<f64> = points.iter().map(|p| line.distance(p)).collect();
            let threshold = inlier_threshold(&residuals, rejection.mad_multiple);
            inliers = residuals.iter().map(|r| *r <= threshold).collect();
            if inliers.iter().filter(|k| **k).count() < 2 {
                inliers = vec![true; n];
            }
        }
    }
    reject_and_refit(points, inliers, rejection, 2, fit_line, Line::distance)
}

/// The angle (rad) that the points span around `circle`, seen along its normal:
/// 2π minus the largest angular gap between neighbouring points.
pub fn arc_span(circle: &Circle, points: &[Point3<f64>]) -> f64 {
    let n = circle.normal.into_inner();
    let (u, v) = plane_basis(&n);
    let mut angles: Vec<f64> = points
        .iter()
        .map(|p| {
            let d = p - circle.centre;
            d.dot(&v).atan2(d.dot(&u))
        })
        .collect();
    if angles.len() < 2 {
        return 0.0;
    }
    angles.sort_by(f64::total_cmp);
    let wrap = angles[0] + std::f64::consts::TAU - angles[angles.len() - 1];
    let largest_gap = angles.windows(2).map(|w| w[1] - w[0]).fold(wrap, f64::max);
    std::f64::consts::TAU - largest_gap
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use nalgebra::{Rotation3, UnitQuaternion};

    fn circle_points(
        centre: Point3<f64>,
        normal: Vector3<f64>,
        r: f64,
        arc: f64,
        n: usize,
    ) -> Vec<Point3<f64>> {
        let rot = UnitQuaternion::rotation_between(&Vector3::z(), &normal)
            .unwrap_or_else(UnitQuaternion::identity);
        (0..n)
            .map(|i| {
                let t = arc * i as f64 / (n - 1) as f64;
                centre + rot * Vector3::new(r * t.cos(), r * t.sin(), 0.0)
            })
            .collect()
    }

    #[test]
    fn noise_free_circle_is_recovered_exactly() {
        let c = Point3::new(10.0, -4.0, 7.0);
        let normal = Vector3::new(0.3, -0.2, 1.0).normalize();
        let pts = circle_points(c, normal, 23.0, 1.5, 40);
        let fit = fit_circle_robust(&pts, &Rejection::default()).unwrap();
        assert_relative_eq!(fit.shape.centre, c, epsilon = 1e-9);
        assert_relative_eq!(fit.shape.radius, 23.0, epsilon = 1e-9);
        assert_relative_eq!(fit.shape.normal.dot(&normal).abs(), 1.0, epsilon = 1e-12);
        assert_eq!(fit.rejected(), 0);
        assert_relative_eq!(arc_span(&fit.shape, &pts), 1.5, epsilon = 1e-9);
    }

    #[test]
    fn circle_spikes_are_rejected_and_the_centre_survives() {
        let c = Point3::new(0.0, 0.0, 50.0);
        let mut pts = circle_points(c, Vector3::z(), 20.0, std::f64::consts::TAU * 0.99, 100);
        for (k, i) in [3usize, 30, 61].iter().enumerate() {
            pts[*i] += Vector3::new(9.0, -6.0 + k as f64, 5.0);
        }
        let fit = fit_circle_robust(&pts, &Rejection::default()).unwrap();
        assert_eq!(fit.rejected(), 3);
        assert!(!fit.inliers[3] && !fit.inliers[30] && !fit.inliers[61]);
        assert_relative_eq!(fit.shape.centre, c, epsilon = 1e-8);
        let plain = fit_circle_robust(&pts, &Rejection::none()).unwrap();
        assert!(
            (plain.shape.centre - c).norm() > 0.1,
            "spikes should bias a plain fit"
        );
    }

    #[test]
    fn collinear_points_are_no_circle() {
        let pts: Vec<_> = (0..10)
            .map(|i| Point3::new(i as f64, 2.0 * i as f64, 0.0))
            .collect();
        assert!(matches!(fit_circle(&pts), Err(FitError::Degenerate { .. })));
        assert!(matches!(
            fit_circle(&pts[..2]),
            Err(FitError::TooFewPoints {
                given: 2,
                needed: 3
            })
        ));
    }

    #[test]
    fn line_through_eight_readings_ignores_the_one_off_by_six_mm() {
        let dir = Vector3::new(-1.0, 0.2, 1.0).normalize();
        let origin = Point3::new(5.0, 5.0, 5.0);
        let mut pts: Vec<_> = (0..8)
            .map(|i| origin + dir * (30.0 + 7.0 * i as f64))
            .collect();
        let perp = dir.cross(&Vector3::z()).normalize();
        pts[5] += perp * 6.0;
        let fit = fit_line_robust(&pts, &Rejection::default()).unwrap();
        assert_eq!(
            fit.inliers,
            vec![true, true, true, true, true, false, true, true]
        );
        assert_relative_eq!(fit.shape.direction.dot(&dir).abs(), 1.0, epsilon = 1e-12);
        let plain = fit_line_robust(&pts, &Rejection::none()).unwrap();
        let tilt = plain
            .shape
            .direction
            .dot(&dir)
            .abs()
            .min(1.0)
            .acos()
            .to_degrees();
        assert!(tilt > 1.0, "plain fit tilt {tilt}°");
    }

    #[test]
    fn closest_approach_of_skew_lines() {
        let a = Line {
            point: Point3::origin(),
            direction: Vector3::z_axis(),
        };
        let b = Line {
            point: Point3::new(0.0, 2.0, 5.0),
            direction: Vector3::x_axis(),
        };
        let (p, d) = a.closest_approach(&b).unwrap();
        assert_relative_eq!(p, Point3::new(0.0, 0.0, 5.0), epsilon = 1e-12);
        assert_relative_eq!(d, 2.0, epsilon = 1e-12);
        assert!(a.closest_approach(&a).is_none());
    }

    #[test]
    fn plane_of_collinear_points_is_refused() {
        let rot = Rotation3::from_euler_angles(0.1, 0.2, 0.3);
        let pts: Vec<_> = (0..5)
            .map(|i| Point3::from(rot * Vector3::new(i as f64, 0.0, 0.0)))
            .collect();
        assert!(matches!(
            fit_plane(&pts),
            Err(FitError::Degenerate { shape: "plane", .. })
        ));
    }
}
