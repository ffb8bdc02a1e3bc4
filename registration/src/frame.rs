//! The marker frame M (design §2): from three markers, and the least-squares
//! rigid fit of a marker model to N ≥ 3 measured markers.

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

/// Markers closer than this, or a third marker closer than this to the line of
/// the first two, make a degenerate frame (mm). It is a numerical bound, far
/// below any marker spacing a real tool has; gating on fit quality is separate.
pub const DEGENERATE_TOLERANCE_MM: f64 = 1e-3;

/// Why markers do not define a frame.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FrameError {
    /// A coordinate is NaN or infinite.
    #[error("marker m{marker} has a non-finite coordinate")]
    NonFinite {
        /// 1-based marker number.
        marker: usize,
    },
    /// Two markers coincide.
    #[error("markers m{a} and m{b} coincide ({distance_mm:.6} mm apart)")]
    Coincident {
        /// 1-based marker number.
        a: usize,
        /// 1-based marker number.
        b: usize,
        /// Their distance (mm).
        distance_mm: f64,
    },
    /// The markers lie on one line.
    #[error("markers are collinear (spread across their line {spread_mm:.6} mm)")]
    Collinear {
        /// The markers' distance from their common line: for three markers the
        /// distance of m3 from the line m1–m2 (mm).
        spread_mm: f64,
    },
    /// Fewer than three markers seen.
    #[error("{seen} markers seen, a frame needs at least 3")]
    TooFewMarkers {
        /// Markers with a reading.
        seen: usize,
    },
    /// Model and measurement disagree on how many markers there are.
    #[error("{measured} markers measured for a model of {model}")]
    CountMismatch {
        /// Markers in the model.
        model: usize,
        /// Markers in the measurement.
        measured: usize,
    },
}

/// `scanner_from_marker` from three markers in scanner coordinates:
/// x̂ = unit(m2 − m1), ẑ = unit(x̂ × (m3 − m1)), ŷ = ẑ × x̂, origin at the centroid.
///
/// ```
/// use nalgebra::Point3;
/// let f = registration::marker_frame(
///     &Point3::new(0.0, 0.0, 0.0), &Point3::new(10.0, 0.0, 0.0), &Point3::new(0.0, 10.0, 0.0),
/// ).unwrap();
/// assert!((f.translation.vector - nalgebra::Vector3::new(10.0 / 3.0, 10.0 / 3.0, 0.0)).norm() < 1e-12);
/// assert!(registration::marker_frame(
///     &Point3::new(0.0, 0.0, 0.0), &Point3::new(1.0, 0.0, 0.0), &Point3::new(2.0, 0.0, 0.0),
/// ).is_err());
/// ```
pub fn marker_frame(
    m1: &Point3<f64>,
    m2: &Point3<f64>,
    m3: &Point3<f64>,
) -> Result<Isometry3<f64>, FrameError> {
    for (i, m) in [m1, m2, m3].iter().enumerate() {
        if m.iter().any(|v| !v.is_finite()) {
            return Err(FrameError::NonFinite { marker: i + 1 });
        }
    }
    for (a, b, pa, pb) in [(1, 2, m1, m2), (1, 3, m1, m3), (2, 3, m2, m3)] {
        let distance_mm = (pb - pa).norm();
        if distance_mm < DEGENERATE_TOLERANCE_MM {
            return Err(FrameError::Coincident { a, b, distance_mm });
        }
    }
    let x = (m2 - m1).normalize();
    let across = x.cross(&(m3 - m1));
    let spread_mm = across.norm();
    if spread_mm < DEGENERATE_TOLERANCE_MM {
        return Err(FrameError::Collinear { spread_mm });
    }
    let z = across / spread_mm;
    let y = z.cross(&x);
    let rotation = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
    let origin = (m1.coords + m2.coords + m3.coords) / 3.0;
    Ok(Isometry3::from_parts(
        Translation3::from(origin),
        UnitQuaternion::from_rotation_matrix(&rotation),
    ))
}

/// The rigid pose of a marker model fitted to measured markers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigidFit {
    /// Maps marker-frame (model) coordinates to scanner coordinates.
    pub scanner_from_marker: Isometry3<f64>,
    /// Fiducial registration error: RMS distance between the moved model and
    /// the measured markers that were used (mm).
    pub fre_mm: f64,
    /// How many markers had a reading and were used.
    pub markers_used: usize,
}

/// Least-squares rigid fit of `model` (marker frame) to `measured` (scanner
/// frame, `None` for a marker not seen): Arun/Kabsch by SVD of the
/// cross-covariance, with the reflection correction `diag(1, 1, det)`.
pub fn fit_rigid(
    model: &[Point3<f64>],
    measured: &[Option<Point3<f64>>],
) -> Result<RigidFit, FrameError> {
    if model.len() != measured.len() {
        return Err(FrameError::CountMismatch {
            model: model.len(),
            measured: measured.len(),
        });
    }
    // The pairs are walked a few times rather than collected: this runs for
    // every tracker sample and allocates nothing.
    let pairs = || {
        model
            .iter()
            .zip(measured)
            .filter_map(|(a, b)| b.as_ref().map(|b| (a, b)))
    };
    let mut n = 0usize;
    let (mut model_sum, mut meas_sum) = (Vector3::zeros(), Vector3::zeros());
    for (i, (a, b)) in model.iter().zip(measured).enumerate() {
        if let Some(b) = b {
            if b.iter().chain(a.iter()).any(|v| !v.is_finite()) {
                return Err(FrameError::NonFinite { marker: i + 1 });
            }
            n += 1;
            model_sum += a.coords;
            meas_sum += b.coords;
        }
    }
    if n < 3 {
        return Err(FrameError::TooFewMarkers { seen: n });
    }
    let inv_n = 1.0 / n as f64;
    let model_c = model_sum * inv_n;
    let meas_c = meas_sum * inv_n;
    check_spread(pairs().map(|(_, b)| b.coords - meas_c))?;
    check_spread(pairs().map(|(a, _)| a.coords - model_c))?;
    let h = pairs().fold(Matrix3::zeros(), |h, (a, b)| {
        h + (a.coords - model_c) * (b.coords - meas_c).transpose()
    });
    let svd = h.svd(true, true);
    let (u, v_t) = (svd.u.expect("computed"), svd.v_t.expect("computed"));
    let v = v_t.transpose();
    let d = (v * u.transpose()).determinant().signum();
    let r = v * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * u.transpose();
    // r is orthonormal by construction; `from_matrix` would re-orthonormalise
    // it iteratively, which costs more than the whole fit.
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    let t = meas_c - rotation * model_c;
    let scanner_from_marker = Isometry3::from_parts(Translation3::from(t), rotation);
    let sq: f64 = pairs()
        .map(|(a, b)| (scanner_from_marker * a - b).norm_squared())
        .sum();
    Ok(RigidFit {
        scanner_from_marker,
        fre_mm: (sq * inv_n).sqrt(),
        markers_used: n,
    })
}

/// The eigenvalues of a symmetric 3×3 matrix, smallest first, in closed form
/// (the trigonometric solution of the characteristic cubic): a few dozen
/// flops instead of an iterative decomposition, for a check run on every sample.
fn symmetric_eigenvalues_ascending(m: &Matrix3<f64>) -> [f64; 3] {
    let off = m[(0, 1)].powi(2) + m[(0, 2)].powi(2) + m[(1, 2)].powi(2);
    let mut values = if off == 0.0 {
        [m[(0, 0)], m[(1, 1)], m[(2, 2)]]
    } else {
        let q = m.trace() / 3.0;
        let p2 =
            (m[(0, 0)] - q).powi(2) + (m[(1, 1)] - q).powi(2) + (m[(2, 2)] - q).powi(2) + 2.0 * off;
        let p = (p2 / 6.0).sqrt();
        let b = (m - Matrix3::identity() * q) / p;
        let phi = (b.determinant() / 2.0).clamp(-1.0, 1.0).acos() / 3.0;
        let largest = q + 2.0 * p * phi.cos();
        let smallest = q + 2.0 * p * (phi + 2.0 * std::f64::consts::FRAC_PI_3).cos();
        [smallest, 3.0 * q - largest - smallest, largest]
    };
    values.sort_by(f64::total_cmp);
    values
}

/// Refuses centred points that are coincident or collinear.
fn check_spread(centred: impl Iterator<Item = Vector3<f64>>) -> Result<(), FrameError> {
    let scatter = centred.fold(Matrix3::zeros(), |m, v| m + v * v.transpose());
    let tol2 = DEGENERATE_TOLERANCE_MM * DEGENERATE_TOLERANCE_MM;
    let mut values = symmetric_eigenvalues_ascending(&scatter);
    // Near a double root the closed form loses digits (~1e-8 of the largest
    // value); close to the bounds the iterative decomposition decides.
    if values[1] < 1e4 * tol2 {
        values = scatter.symmetric_eigenvalues().into();
        values.sort_by(f64::total_cmp);
    }
    if values[2] < tol2 {
        return Err(FrameError::Coincident {
            a: 1,
            b: 2,
            distance_mm: values[2].max(0.0).sqrt(),
        });
    }
    if values[1] < tol2 {
        return Err(FrameError::Collinear {
            spread_mm: values[1].max(0.0).sqrt(),
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    proptest::proptest! {
        #[test]
        fn closed_form_eigenvalues_match_the_iterative_ones(
            v in proptest::collection::vec(-50.0f64..50.0, 12),
        ) {
            // A scatter matrix of four points, as the fit builds it.
            let scatter = v.chunks(3).fold(Matrix3::zeros(), |m, c| {
                let p = Vector3::new(c[0], c[1], c[2]);
                m + p * p.transpose()
            });
            let mut expected: [f64; 3] = scatter.symmetric_eigenvalues().into();
            expected.sort_by(f64::total_cmp);
            let got = symmetric_eigenvalues_ascending(&scatter);
            let scale = expected[2].abs().max(1.0);
            for (g, e) in got.iter().zip(expected) {
                proptest::prop_assert!((g - e).abs() <= 1e-9 * scale, "{got:?} vs {expected:?}");
            }
        }
    }
    use approx::assert_relative_eq;
    use proptest::prelude::*;

    fn arb_point() -> impl Strategy<Value = Point3<f64>> {
        (-100.0..100.0f64, -100.0..100.0f64, -100.0..100.0f64)
            .prop_map(|(x, y, z)| Point3::new(x, y, z))
    }

    fn arb_isometry() -> impl Strategy<Value = Isometry3<f64>> {
        (arb_point(), -3.0..3.0f64, -3.0..3.0f64, -3.0..3.0f64)
            .prop_map(|(t, a, b, c)| Isometry3::new(t.coords, Vector3::new(a, b, c)))
    }

    /// Three markers well apart and well off each other's line.
    fn arb_markers() -> impl Strategy<Value = [Point3<f64>; 3]> {
        (arb_point(), arb_point(), arb_point())
            .prop_filter("well-conditioned triangle", |(a, b, c)| {
                (b - a).norm() > 5.0 && (b - a).normalize().cross(&(c - a)).norm() > 5.0
            })
            .prop_map(|(a, b, c)| [a, b, c])
    }

    proptest! {
        #[test]
        fn frame_is_orthonormal_and_right_handed([m1, m2, m3] in arb_markers()) {
            let f = marker_frame(&m1, &m2, &m3).unwrap();
            let r = f.rotation.to_rotation_matrix().into_inner();
            prop_assert!((r.transpose() * r - Matrix3::identity()).amax() < 1e-12);
            prop_assert!((r.determinant() - 1.0).abs() < 1e-12);
            // x̂ points from m1 to m2; m3 − m1 lies on the +y side of the x–y
            // plane; the origin is the centroid.
            let [l1, l2, l3] = [m1, m2, m3].map(|m| f.inverse() * m);
            let (along, across) = (l2 - l1, l3 - l1);
            prop_assert!(along.x > 0.0 && along.y.abs() < 1e-9 && along.z.abs() < 1e-9);
            prop_assert!(across.y > 0.0 && across.z.abs() < 1e-9);
            prop_assert!((l1.coords + l2.coords + l3.coords).norm() < 1e-9);
        }

        #[test]
        fn frame_moves_with_any_rigid_motion([m1, m2, m3] in arb_markers(), motion in arb_isometry()) {
            let before = marker_frame(&m1, &m2, &m3).unwrap();
            let after = marker_frame(&(motion * m1), &(motion * m2), &(motion * m3)).unwrap();
            let expected = motion * before;
            prop_assert!((after.to_homogeneous() - expected.to_homogeneous()).amax() < 1e-9);
        }

        #[test]
        fn svd_fit_equals_the_three_point_frame_on_noise_free_markers(
            [m1, m2, m3] in arb_markers(),
            extra in proptest::collection::vec(arb_point(), 0..5),
        ) {
            let frame = marker_frame(&m1, &m2, &m3).unwrap();
            let mut scanner: Vec<Point3<f64>> = vec![m1, m2, m3];
            scanner.extend(extra);
            let model: Vec<Point3<f64>> = scanner.iter().map(|p| frame.inverse() * p).collect();
            let measured: Vec<Option<Point3<f64>>> = scanner.iter().copied().map(Some).collect();
            let fit = fit_rigid(&model, &measured).unwrap();
            prop_assert!((fit.scanner_from_marker.to_homogeneous() - frame.to_homogeneous()).amax() < 1e-9);
            prop_assert!(fit.fre_mm < 1e-9);
        }
    }

    #[test]
    fn degenerate_marker_sets_are_refused() {
        let o = Point3::origin();
        let x = Point3::new(10.0, 0.0, 0.0);
        assert!(matches!(
            marker_frame(&o, &o, &x),
            Err(FrameError::Coincident { a: 1, b: 2, .. })
        ));
        assert!(matches!(
            marker_frame(&o, &x, &x),
            Err(FrameError::Coincident { a: 2, b: 3, .. })
        ));
        assert!(matches!(
            marker_frame(&o, &x, &Point3::new(20.0, 0.0, 0.0)),
            Err(FrameError::Collinear { .. })
        ));
        assert!(matches!(
            marker_frame(&o, &x, &Point3::new(5.0, f64::NAN, 0.0)),
            Err(FrameError::NonFinite { marker: 3 })
        ));
        let model = [o, x, Point3::new(0.0, 10.0, 0.0)];
        assert!(matches!(
            fit_rigid(&model, &[Some(o), None, Some(x)]),
            Err(FrameError::TooFewMarkers { seen: 2 })
        ));
        assert!(matches!(
            fit_rigid(&model, &[Some(o), Some(x)]),
            Err(FrameError::CountMismatch { .. })
        ));
        let line = [Some(o), Some(x), Some(Point3::new(30.0, 0.0, 0.0))];
        assert!(matches!(
            fit_rigid(&model, &line),
            Err(FrameError::Collinear { .. })
        ));
        let inf = [Some(o), Some(x), Some(Point3::new(f64::INFINITY, 0.0, 0.0))];
        assert!(matches!(
            fit_rigid(&model, &inf),
            Err(FrameError::NonFinite { marker: 3 })
        ));
    }

    #[test]
    fn mirrored_markers_get_a_rotation_not_a_reflection() {
        let model = [
            Point3::new(-10.0, -5.0, 0.0),
            Point3::new(10.0, -5.0, 0.0),
            Point3::new(0.0, 10.0, 0.0),
            Point3::new(0.0, 0.0, 8.0),
        ];
        // The mirror image of the model through the x–y plane.
        let measured: Vec<_> = model
            .iter()
            .map(|p| Some(Point3::new(p.x, p.y, -p.z)))
            .collect();
        let fit = fit_rigid(&model, &measured).unwrap();
        let r = fit
            .scanner_from_marker
            .rotation
            .to_rotation_matrix()
            .into_inner();
        assert_relative_eq!(r.determinant(), 1.0, epsilon = 1e-12);
        assert!(
            fit.fre_mm > 1.0,
            "a mirror cannot be fitted rigidly: FRE {}",
            fit.fre_mm
        );
    }

    #[test]
    fn fre_reports_the_noise_of_one_displaced_marker() {
        let model = [
            Point3::new(-10.0, -5.0, 0.0),
            Point3::new(10.0, -5.0, 0.0),
            Point3::new(0.0, 10.0, 0.0),
            Point3::new(0.0, 0.0, 8.0),
        ];
        let mut measured: Vec<_> = model.iter().map(|p| Some(*p)).collect();
        measured[3] = Some(Point3::new(0.0, 0.0, 9.0));
        let fit = fit_rigid(&model, &measured).unwrap();
        assert!(fit.fre_mm > 0.2 && fit.fre_mm < 0.5, "FRE {}", fit.fre_mm);
        assert_eq!(fit.markers_used, 4);
    }
}
