//! The marker frame M (design §2): from three markers, and the least-squares
//! rigid fit of a marker model to N ≥ 3 measured markers.

use nalgebra::{
    Isometry3, Matrix3, Matrix4, Point3, Quaternion, Rotation3, Translation3, UnitQuaternion,
    Vector3, Vector4,
};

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
/// frame, `None` for a marker not seen).
///
/// The rotation is Horn's unit quaternion: the eigenvector of the largest
/// eigenvalue of the 4×4 matrix built from the cross-covariance, the
/// eigenvalue found by Newton's method on its characteristic polynomial
/// (Theobald's QCP) and the eigenvector as a column of the adjugate. That
/// is a proper rotation by construction, and it takes a fraction of the time
/// of an SVD (this runs on every tracker sample, on the control path). When
/// the largest eigenvalue is not well apart from the next (markers close to
/// a mirror image of the model, where the best rotation is barely
/// determined), the fit falls back to Arun/Kabsch by SVD with the reflection
/// correction `diag(1, 1, det)`; both give the same least-squares rotation.
pub fn fit_rigid(
    model: &[Point3<f64>],
    measured: &[Option<Point3<f64>>],
) -> Result<RigidFit, FrameError> {
    fit_rigid_with(model, measured, Rotation::Fastest)
}

/// How [`fit_rigid_with`] finds the rotation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Rotation {
    /// Horn's quaternion, by SVD where it is not well determined.
    Fastest,
    /// Always by SVD (the reference the tests hold the quaternion to).
    #[cfg(test)]
    Svd,
}

fn fit_rigid_with(
    model: &[Point3<f64>],
    measured: &[Option<Point3<f64>>],
    how: Rotation,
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
    let (mut h, mut spread) = (Matrix3::zeros(), 0.0);
    for (a, b) in pairs() {
        let (a, b) = (a.coords - model_c, b.coords - meas_c);
        h += a * b.transpose();
        spread += a.norm_squared() + b.norm_squared();
    }
    let quaternion = match how {
        Rotation::Fastest => horn_quaternion(&h, 0.5 * spread),
        #[cfg(test)]
        Rotation::Svd => None,
    };
    let rotation = quaternion.unwrap_or_else(|| kabsch_rotation(&h));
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

/// The rotation that maximises Σ bᵢ · R aᵢ for the cross-covariance
/// `h` = Σ aᵢ bᵢᵀ of centred points, as Horn's unit quaternion; `bound` is
/// (Σ|aᵢ|² + Σ|bᵢ|²)/2, an upper bound of the largest eigenvalue where
/// Newton's method starts. None where the largest eigenvalue is not well
/// apart from the next, so that the quaternion is poorly determined.
fn horn_quaternion(h: &Matrix3<f64>, bound: f64) -> Option<UnitQuaternion<f64>> {
    let (sxx, sxy, sxz) = (h[(0, 0)], h[(0, 1)], h[(0, 2)]);
    let (syx, syy, syz) = (h[(1, 0)], h[(1, 1)], h[(1, 2)]);
    let (szx, szy, szz) = (h[(2, 0)], h[(2, 1)], h[(2, 2)]);
    // Horn's matrix, in (w, x, y, z); its trace is 0.
    let k = Matrix4::new(
        sxx + syy + szz,
        syz - szy,
        szx - sxz,
        sxy - syx,
        syz - szy,
        sxx - syy - szz,
        sxy + syx,
        szx + sxz,
        szx - sxz,
        sxy + syx,
        -sxx + syy - szz,
        syz + szy,
        sxy - syx,
        szx + sxz,
        syz + szy,
        -sxx - syy + szz,
    );
    // det(λI − K) = λ⁴ + c2 λ² + c1 λ + c0.
    let c2 = -2.0 * h.norm_squared();
    let c1 = -8.0 * h.determinant();
    let c0 = k.determinant();
    let mut lambda = bound;
    for _ in 0..50 {
        let l2 = lambda * lambda;
        let p = (l2 + c2) * l2 + c1 * lambda + c0;
        let dp = 4.0 * l2 * lambda + 2.0 * c2 * lambda + c1;
        if dp <= 0.0 {
            break;
        }
        let step = p / dp;
        lambda -= step;
        if step.abs() <= 1e-13 * lambda.abs() {
            break;
        }
    }
    if !(lambda.is_finite() && lambda > 0.0) {
        return None;
    }
    // adj(K − λI) = P q qᵀ, with P the product of the other eigenvalues'
    // distances from λ: its diagonal is P qᵢ², so the column of the largest
    // diagonal cofactor is the best determined, and a small P says the
    // largest eigenvalue is not alone.
    let a = k - Matrix4::identity() * lambda;
    let diagonal = Vector4::from_fn(|i, _| cofactor(&a, i, i));
    let col = diagonal.iamax();
    if diagonal[col].abs() < 1e-4 * lambda.powi(3) / 4.0 {
        return None;
    }
    let best = Vector4::from_fn(|row, _| cofactor(&a, row, col));
    let q = Quaternion::new(best[0], best[1], best[2], best[3]);
    Some(UnitQuaternion::from_quaternion(q))
}

/// The cofactor of entry (`row`, `col`) of a 4×4 matrix.
fn cofactor(a: &Matrix4<f64>, row: usize, col: usize) -> f64 {
    let others = |skip: usize| {
        let mut idx = [0usize; 3];
        for (slot, i) in idx.iter_mut().zip((0..4).filter(|&i| i != skip)) {
            *slot = i;
        }
        idx
    };
    let (r, c) = (others(row), others(col));
    let minor = Matrix3::from_fn(|i, j| a[(r[i], c[j])]).determinant();
    if (row + col) % 2 == 0 { minor } else { -minor }
}

/// The same rotation as [`horn_quaternion`] by Arun/Kabsch: the SVD of `h`
/// with the reflection correction `diag(1, 1, det)`.
fn kabsch_rotation(h: &Matrix3<f64>) -> UnitQuaternion<f64> {
    let svd = h.svd(true, true);
    let (u, v_t) = (svd.u.expect("computed"), svd.v_t.expect("computed"));
    let v = v_t.transpose();
    let d = (v * u.transpose()).determinant().signum();
    let r = v * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * u.transpose();
    // r is orthonormal by construction; `from_matrix` would re-orthonormalise
    // it iteratively, which costs more than the whole fit.
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r))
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

    /// A model of 3–8 markers spread like a tool's (tens of mm), moved by
    /// any rigid motion, each measured with up to ±`noise` mm per axis.
    fn arb_noisy_fit(
        noise: f64,
    ) -> impl Strategy<Value = (Vec<Point3<f64>>, Vec<Option<Point3<f64>>>)> {
        (
            proptest::collection::vec(arb_point(), 3..9),
            arb_isometry(),
            proptest::collection::vec((-1.0..1.0f64, -1.0..1.0f64, -1.0..1.0f64), 8),
        )
            .prop_filter("markers off one line", |(model, _, _)| {
                let c =
                    model.iter().fold(Vector3::zeros(), |s, p| s + p.coords) / model.len() as f64;
                let scatter = model.iter().fold(Matrix3::zeros(), |m, p| {
                    let v = p.coords - c;
                    m + v * v.transpose()
                });
                symmetric_eigenvalues_ascending(&scatter)[1] > 25.0
            })
            .prop_map(move |(model, motion, jitter)| {
                let measured = model
                    .iter()
                    .zip(jitter)
                    .map(|(p, (x, y, z))| Some(motion * p + Vector3::new(x, y, z) * noise))
                    .collect();
                (model, measured)
            })
    }

    proptest! {
        #[test]
        fn the_quaternion_fit_equals_the_svd_fit(
            (model, measured) in arb_noisy_fit(0.5),
        ) {
            let fast = fit_rigid(&model, &measured).unwrap();
            let svd = fit_rigid_with(&model, &measured, Rotation::Svd).unwrap();
            let angle = fast.scanner_from_marker.rotation.angle_to(&svd.scanner_from_marker.rotation);
            prop_assert!(angle < 1e-9, "rotations {angle} rad apart");
            let shift = (fast.scanner_from_marker.translation.vector
                - svd.scanner_from_marker.translation.vector).norm();
            prop_assert!(shift < 1e-7, "translations {shift} mm apart");
            prop_assert!((fast.fre_mm - svd.fre_mm).abs() < 1e-9);
            // The least-squares optimum: no nearby rotation fits better.
            prop_assert!(fast.fre_mm <= svd.fre_mm + 1e-12);
        }

        #[test]
        fn the_quaternion_is_well_determined_on_tool_like_markers(
            (model, measured) in arb_noisy_fit(0.2),
        ) {
            // The fast path serves real tools: the SVD is the exception.
            let c = |pts: &mut dyn Iterator<Item = Vector3<f64>>| {
                let v: Vec<_> = pts.collect();
                let m = v.iter().sum::<Vector3<f64>>() / v.len() as f64;
                v.into_iter().map(move |p| p - m).collect::<Vec<_>>()
            };
            let a = c(&mut model.iter().map(|p| p.coords));
            let b = c(&mut measured.iter().map(|p| p.unwrap().coords));
            let h = a.iter().zip(&b).fold(Matrix3::zeros(), |h, (a, b)| h + a * b.transpose());
            let bound = 0.5 * a.iter().chain(&b).map(|v| v.norm_squared()).sum::<f64>();
            prop_assert!(horn_quaternion(&h, bound).is_some());
        }
    }

    #[test]
    fn a_mirror_image_leaves_the_quaternion_to_the_svd() {
        // A regular tetrahedron mirrored through the x–y plane: the identity
        // and a half turn about x fit it alike, so the best rotation is not
        // unique, and the quaternion says so.
        let model = [
            Point3::new(10.0, 10.0, 10.0),
            Point3::new(10.0, -10.0, -10.0),
            Point3::new(-10.0, 10.0, -10.0),
            Point3::new(-10.0, -10.0, 10.0),
        ];
        let measured: Vec<Vector3<f64>> =
            model.iter().map(|p| Vector3::new(p.x, p.y, -p.z)).collect();
        let h = model
            .iter()
            .zip(&measured)
            .fold(Matrix3::zeros(), |h, (a, b)| h + a.coords * b.transpose());
        let bound = 0.5
            * model
                .iter()
                .map(|p| p.coords.norm_squared())
                .chain(measured.iter().map(|v| v.norm_squared()))
                .sum::<f64>();
        assert!(horn_quaternion(&h, bound).is_none());
        let measured: Vec<_> = measured
            .into_iter()
            .map(|v| Some(Point3::from(v)))
            .collect();
        let fast = fit_rigid(&model, &measured).unwrap();
        let svd = fit_rigid_with(&model, &measured, Rotation::Svd).unwrap();
        assert_eq!(fast, svd);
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
