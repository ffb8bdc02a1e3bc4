//! `[zframe]`: the Z-frame's place on the robot, and the one check of a
//! rigid transform read from a file.

use super::*;

/// The Z-frame's mechanical place on the robot.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ZFrameConfig {
    /// `robot_from_zframe`, the 4×4 homogeneous matrix row by row (mm).
    pub robot_from_zframe: [[f64; 4]; 4],
}

impl Default for ZFrameConfig {
    fn default() -> Self {
        Self {
            robot_from_zframe: [
                [1.0, 0.0, 0.0, 0.0],
                [0.0, 1.0, 0.0, 0.0],
                [0.0, 0.0, 1.0, 0.0],
                [0.0, 0.0, 0.0, 1.0],
            ],
        }
    }
}

/// How far a rigid transform's rotation may be from orthonormal (and a
/// homogeneous row from `0 0 0 1`) and still count as one, wherever one is
/// read: a calibration file, a configuration, the navigation's CLB_ (whose
/// float32 carries about 7 digits; a file written by hand to 6 decimals
/// is off by about 1e-6). 1e-4 of a rotation is 0.006°.
pub const RIGID_TOLERANCE: f64 = 1e-4;

/// The rigid transform of a homogeneous matrix's top three rows, or why it
/// is not one: every value finite, the rotation orthonormal, its
/// determinant +1.
pub fn rigid_from_rows(rows: &[[f64; 4]; 3]) -> Result<Isometry3<f64>, String> {
    if rows.iter().flatten().any(|v| !v.is_finite()) {
        return Err("the matrix has a value that is not finite".into());
    }
    let r = Matrix3::from_fn(|i, j| rows[i][j]);
    let off = (r.transpose() * r - Matrix3::identity()).abs().max();
    if off > RIGID_TOLERANCE {
        return Err(format!(
            "the rotation is not orthonormal (RᵀR differs from I by {off:.2e})"
        ));
    }
    let det = r.determinant();
    if det < 0.0 {
        return Err(format!(
            "the rotation has determinant {det:.4}: a reflection, not a rotation"
        ));
    }
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    Ok(Isometry3::from_parts(
        Translation3::new(rows[0][3], rows[1][3], rows[2][3]),
        rotation,
    ))
}

/// The rigid transform of a whole homogeneous matrix (4 rows of 4), or why
/// it is not one: its bottom row `0 0 0 1` within [`RIGID_TOLERANCE`], and
/// its top three rows as [`rigid_from_rows`] reads them.
pub fn rigid_from_homogeneous(rows: &[[f64; 4]; 4]) -> Result<Isometry3<f64>, String> {
    let off_by = |(v, want): (&f64, f64)| !v.is_finite() || (v - want).abs() > RIGID_TOLERANCE;
    if rows[3].iter().zip([0.0, 0.0, 0.0, 1.0]).any(off_by) {
        return Err(format!(
            "the bottom row is {:?}; a rigid transform's is [0, 0, 0, 1]",
            rows[3]
        ));
    }
    rigid_from_rows(&[rows[0], rows[1], rows[2]])
}

impl ZFrameConfig {
    /// `robot_from_zframe` as a rigid transform.
    pub fn robot_from_zframe(&self) -> Result<Isometry3<f64>, ConfigError> {
        let m = self.robot_from_zframe;
        let invalid = |reason: String| ConfigError::Invalid {
            field: "zframe.robot_from_zframe",
            reason,
        };
        rigid_from_homogeneous(&m).map_err(invalid)
    }
}
