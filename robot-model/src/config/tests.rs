#[test]
fn a_needle_section_parses_with_its_layers_and_a_bad_field_is_named() {
    use crate::needle::CurvatureProfile;
    assert_eq!(RobotConfig::default().needle, None);
    let c = RobotConfig::from_toml_str(
        "[needle]\ncurvature_per_mm = 0.003\nlayers = [{ from_mm = 10.0, curvature_per_mm = 0.001 }]\n",
    )
    .unwrap();
    let n = c.needle.expect("[needle] given");
    assert_eq!(n.curvature_per_mm, 0.003);
    assert_eq!(n.tissue_entry_mm, 21.2);
    assert_eq!(
        n.mean_profile(),
        CurvatureProfile::new(vec![(0.0, 0.003), (10.0, 0.001)])
    );
    let typo = RobotConfig::from_toml_str("[needle]\nbevel = 0.0\n").unwrap_err();
    assert!(typo.to_string().contains("bevel"), "{typo}");
    let zero = RobotConfig::from_toml_str("[needle]\nimage_every_s = 0.0\n").unwrap_err();
    assert!(zero.to_string().contains("needle.image_every_s"), "{zero}");
}

use super::*;
use approx::assert_relative_eq;

#[test]
fn the_seed_reaches_every_built_in_target_but_the_one_at_45_degrees() {
    let robot = RobotConfig::default().robot().unwrap();
    let reached: Vec<bool> = BUILT_IN_TARGETS
        .iter()
        .map(|(_, p)| robot.reach(&nalgebra::Point3::from(*p)).is_ok())
        .collect();
    // Target 3, (−40, −40, 60), lies at 45° of rotation.
    assert_eq!(reached, [true, true, false, true, true]);
}

#[test]
fn seed_defaults_give_the_seed_workspace() {
    let robot = RobotConfig::default().robot().unwrap();
    let w = robot.workspace();
    assert_eq!((w.translation_mm.lo(), w.translation_mm.hi()), (0.0, 40.0));
    assert_relative_eq!(w.rotation_rad.hi().to_degrees(), 26.565, epsilon = 5e-4);
    assert_relative_eq!(w.rotation_rad.lo(), -w.rotation_rad.hi());
    assert_relative_eq!(w.insertion_mm.lo(), 28.284, epsilon = 5e-4);
    assert_relative_eq!(w.insertion_mm.hi(), 84.853, epsilon = 5e-4);
    assert_relative_eq!(robot.exit_angle().degrees(), 45.0);
}

#[test]
fn empty_file_is_the_seed_configuration() {
    assert_eq!(
        RobotConfig::from_toml_str("").unwrap(),
        RobotConfig::default()
    );
}

#[test]
fn explicit_limit_overrides_only_its_joint() {
    let c = RobotConfig::from_toml_str("[limits]\nrotation_deg = [-10.0, 20.0]\n").unwrap();
    let w = *c.robot().unwrap().workspace();
    assert_relative_eq!(w.rotation_rad.lo().to_degrees(), -10.0, epsilon = 1e-12);
    assert_relative_eq!(w.rotation_rad.hi().to_degrees(), 20.0, epsilon = 1e-12);
    assert_relative_eq!(w.insertion_mm.hi(), 84.853, epsilon = 5e-4);
}

#[test]
fn inverted_limits_name_the_field() {
    let err = RobotConfig::from_toml_str("[limits]\ninsertion_mm = [80.0, 30.0]\n").unwrap_err();
    assert_eq!(
        err.to_string(),
        "field `limits.insertion_mm`: [80, 30] is not a range: need finite lo ≤ hi"
    );
}

#[test]
fn unknown_field_is_an_error_with_its_line() {
    let err = RobotConfig::from_toml_str("exit_angle_deg = 45.0\nexit_angel = 3\n").unwrap_err();
    let text = err.to_string();
    assert!(
        text.contains("line 2") && text.contains("exit_angel"),
        "{text}"
    );
}

#[test]
fn bad_exit_angle_names_the_field() {
    let err = RobotConfig::from_toml_str("exit_angle_deg = 0.0\n").unwrap_err();
    assert!(
        err.to_string().starts_with("field `exit_angle_deg`"),
        "{err}"
    );
}

#[test]
fn the_navigation_rule_is_read_and_checked() {
    let c = RobotConfig::from_toml_str("[navigation]\nretract_past_mm = 2.0\n").unwrap();
    assert_eq!(c.navigation.retract_past_mm, 2.0);
    assert_eq!(
        c.navigation.sideways_mm, 0.05,
        "the rest keep their defaults"
    );
    let err = RobotConfig::from_toml_str("[navigation]\nsideways_deg = -1\n").unwrap_err();
    assert_eq!(
        err.to_string(),
        "field `navigation.sideways_deg`: -1 must be ≥ 0"
    );
}

#[test]
fn negative_anatomy_names_the_field() {
    let err = RobotConfig::from_toml_str("[anatomy]\nprobe_radius_mm = -1.0\n").unwrap_err();
    assert!(err.to_string().contains("anatomy.probe_radius_mm"), "{err}");
}

#[test]
fn loop_settings_out_of_range_name_the_field() {
    let err = RobotConfig::from_toml_str("[servo.tracking]\ngain = 1.5\n").unwrap_err();
    assert_eq!(
        err.to_string(),
        "field `servo.tracking.gain`: 1.5 must lie in 0 … 1"
    );
    let err = RobotConfig::from_toml_str("[servo]\nmax_speed_mm_s = -3\n").unwrap_err();
    assert_eq!(
        err.to_string(),
        "field `servo.max_speed_mm_s`: -3 must be > 0"
    );
    let err = RobotConfig::from_toml_str("[servo]\nstale_timeout_ms = 0\n").unwrap_err();
    assert!(
        err.to_string()
            .starts_with("field `servo.stale_timeout_ms`"),
        "{err}"
    );
}

/// A `[plant]` for the tests: what a simulator's section does, the robot
/// model's reader must let it do.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
struct TestPlant {
    markers: usize,
}

impl PlantSection for TestPlant {
    fn check(&self) -> Result<(), crate::SettingError> {
        if self.markers > 16 {
            return Err(crate::SettingError {
                field: "plant.markers",
                reason: format!("{} markers", self.markers),
            });
        }
        Ok(())
    }
}

#[test]
fn a_plant_section_is_read_in_the_same_pass_and_checked_with_the_rest() {
    let c =
        RobotConfig::<TestPlant>::parse("exit_angle_deg = 40.0\n[plant]\nmarkers = 5\n").unwrap();
    assert_eq!((c.exit_angle_deg, c.plant.markers), (40.0, 5));
    let err = RobotConfig::<TestPlant>::parse("[plant]\nmarkers = 17\n").unwrap_err();
    assert_eq!(err.to_string(), "field `plant.markers`: 17 markers");
    // A mistake in the section is the TOML reader's, with its line.
    let err = RobotConfig::<TestPlant>::parse("exit_angle_deg = 40.0\n[plant]\nlag = 0.1\n")
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("line 3") && err.contains("unknown field `lag`"),
        "{err}"
    );
}

#[test]
fn a_process_that_runs_no_simulator_keeps_the_plant_as_written() {
    let c = RobotConfig::from_toml_str("[plant]\nmarkers = 17\nlag = 0.1\n").unwrap();
    let again = RobotConfig::<TestPlant>::parse(&c.to_toml_string()).unwrap_err();
    assert!(again.to_string().contains("unknown field `lag`"), "{again}");
    // The sections beside it are checked as ever.
    let err = RobotConfig::from_toml_str("[plant]\nmarkers = 5\n[servo]\nmax_speed_mm_s = -3\n")
        .unwrap_err();
    assert_eq!(
        err.to_string(),
        "field `servo.max_speed_mm_s`: -3 must be > 0"
    );
}

#[test]
fn configuration_round_trips_through_toml() {
    let mut c = RobotConfig::default();
    c.limits.rotation_deg = Some([-12.5, 12.5]);
    assert_eq!(RobotConfig::from_toml_str(&c.to_toml_string()).unwrap(), c);
}

#[test]
fn the_zframe_is_read_and_must_be_rigid() {
    let c = RobotConfig::from_toml_str(
        "[zframe]\nrobot_from_zframe = [[1,0,0,5],[0,1,0,0],[0,0,1,-2],[0,0,0,1]]\n",
    )
    .unwrap();
    let t = c.zframe.robot_from_zframe().unwrap();
    assert_eq!(t.translation.vector, nalgebra::Vector3::new(5.0, 0.0, -2.0));
    let e = RobotConfig::from_toml_str(
        "[zframe]\nrobot_from_zframe = [[2,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]\n",
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.starts_with("field `zframe.robot_from_zframe`: the rotation is not orthonormal"),
        "{e}"
    );
    let e = RobotConfig::from_toml_str(
        "[zframe]\nrobot_from_zframe = [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,1,1]]\n",
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("the bottom row is [0.0, 0.0, 1.0, 1.0]"), "{e}");
}

#[test]
fn the_travel_opens_to_the_park_with_a_needle_and_not_without() {
    let plain = RobotConfig::default();
    assert_eq!(plain.with_needle_travel().unwrap(), plain);
    let needled = RobotConfig::from_toml_str("[needle]\npark_mm = 5.0\n").unwrap();
    let opened = needled.with_needle_travel().unwrap();
    let range = opened.robot().unwrap().workspace().insertion_mm;
    let seed = plain.robot().unwrap().workspace().insertion_mm;
    assert_eq!((range.lo(), range.hi()), (5.0, seed.hi()));
}
