//! The calibrated robot as URDF, for `/robot_description`: what RViz draws
//! and what any URDF library turns `/joint_states` into `/tf` with.
//!
//! The chain is `robot_base` → prismatic `translation` along z →
//! `carriage` → revolute `rotation` about z → `guide` → fixed, turned by
//! the calibrated exit angle about −y → `needle_base` → prismatic
//! `insertion` along z → `needle_tip`: `Tz(t) · Rz(θ) · Ry(−a) · Tz(L)`,
//! the loop's own [`robot_model::needle_frame`], so the tip a URDF tool
//! computes is the tip the loop computes. The joints' limits are the
//! workspace (the insertion's down to the park position), in m and rad.

use std::fmt::Write as _;

use robot_model::{ExitAngle, Workspace};

use crate::frames::{M_PER_MM, name};

/// The robot's name in the URDF.
pub const ROBOT_NAME: &str = "needle_bridge_robot";

/// The joints' speed limits (m/s, rad/s), for the URDF's `<limit>`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpeedLimits {
    /// Translation and insertion (m/s).
    pub linear_m_s: f64,
    /// Rotation (rad/s).
    pub angular_rad_s: f64,
}

/// The URDF of the robot with `exit_angle` inside `workspace`.
pub fn robot_description(
    exit_angle: ExitAngle,
    workspace: &Workspace,
    speeds: SpeedLimits,
) -> String {
    let mut urdf = String::new();
    let _ = writeln!(urdf, r#"<?xml version="1.0"?>"#);
    let _ = writeln!(urdf, r#"<robot name="{ROBOT_NAME}">"#);
    for link in [
        name::ROBOT_BASE,
        "carriage",
        "guide",
        "needle_base",
        name::NEEDLE_TIP,
    ] {
        let _ = writeln!(urdf, r#"  <link name="{link}"/>"#);
    }
    let t = workspace.translation_mm;
    let r = workspace.rotation_rad;
    let l = workspace.insertion_mm;
    let joint = |urdf: &mut String, name: &str, kind: &str, parent: &str, child: &str| {
        let _ = writeln!(urdf, r#"  <joint name="{name}" type="{kind}">"#);
        let _ = writeln!(urdf, r#"    <parent link="{parent}"/>"#);
        let _ = writeln!(urdf, r#"    <child link="{child}"/>"#);
    };
    joint(
        &mut urdf,
        "translation",
        "prismatic",
        name::ROBOT_BASE,
        "carriage",
    );
    limits(
        &mut urdf,
        t.lo() * M_PER_MM,
        t.hi() * M_PER_MM,
        speeds.linear_m_s,
    );
    joint(&mut urdf, "rotation", "revolute", "carriage", "guide");
    limits(&mut urdf, r.lo(), r.hi(), speeds.angular_rad_s);
    joint(&mut urdf, "exit_angle", "fixed", "guide", "needle_base");
    let _ = writeln!(
        urdf,
        r#"    <origin xyz="0 0 0" rpy="0 {:.17e} 0"/>"#,
        -exit_angle.radians()
    );
    let _ = writeln!(urdf, "  </joint>");
    joint(
        &mut urdf,
        "insertion",
        "prismatic",
        "needle_base",
        name::NEEDLE_TIP,
    );
    limits(
        &mut urdf,
        l.lo() * M_PER_MM,
        l.hi() * M_PER_MM,
        speeds.linear_m_s,
    );
    let _ = writeln!(urdf, "</robot>");
    urdf
}

/// A moving joint's axis (z) and limits, and its closing tag.
fn limits(urdf: &mut String, lower: f64, upper: f64, velocity: f64) {
    let _ = writeln!(urdf, r#"    <origin xyz="0 0 0" rpy="0 0 0"/>"#);
    let _ = writeln!(urdf, r#"    <axis xyz="0 0 1"/>"#);
    let _ = writeln!(
        urdf,
        r#"    <limit lower="{lower:.17e}" upper="{upper:.17e}" effort="0" velocity="{velocity:.17e}"/>"#
    );
    let _ = writeln!(urdf, "  </joint>");
}

#[cfg(test)]
mod tests {
    use super::*;
    use robot_model::RobotConfig;

    fn description() -> (String, robot_model::Robot) {
        let robot = RobotConfig::default().robot().expect("the default robot");
        let urdf = robot_description(
            robot.exit_angle(),
            robot.workspace(),
            SpeedLimits {
                linear_m_s: 0.2,
                angular_rad_s: 3.0,
            },
        );
        (urdf, robot)
    }

    #[test]
    fn the_chain_runs_from_the_base_to_the_tip_through_the_three_joints() {
        let (urdf, _) = description();
        let order: Vec<usize> = [
            r#"<joint name="translation" type="prismatic">"#,
            r#"<joint name="rotation" type="revolute">"#,
            r#"<joint name="exit_angle" type="fixed">"#,
            r#"<joint name="insertion" type="prismatic">"#,
        ]
        .iter()
        .map(|j| urdf.find(j).unwrap_or_else(|| panic!("{j} missing")))
        .collect();
        assert!(order.windows(2).all(|w| w[0] < w[1]), "{urdf}");
        assert!(urdf.contains(r#"<child link="needle_tip"/>"#));
        assert!(urdf.contains(r#"<parent link="robot_base"/>"#));
    }

    #[test]
    fn the_limits_are_the_workspace_in_metres_and_radians() {
        let (urdf, robot) = description();
        let w = robot.workspace();
        let lower: Vec<f64> = urdf
            .match_indices(r#"lower=""#)
            .map(|(i, m)| {
                let rest = &urdf[i + m.len()..];
                rest[..rest.find('"').expect("closing quote")]
                    .parse()
                    .expect("a number")
            })
            .collect();
        assert_eq!(
            lower,
            vec![
                w.translation_mm.lo() * 1e-3,
                w.rotation_rad.lo(),
                w.insertion_mm.lo() * 1e-3
            ]
        );
        let turn = format!("rpy=\"0 {:.17e} 0\"", -robot.exit_angle().radians());
        assert!(urdf.contains(&turn), "{urdf}");
    }
}
