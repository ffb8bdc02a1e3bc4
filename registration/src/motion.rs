//! The motions a calibration of a real robot records, planned ahead as a
//! timeline of setpoints (no clock, no I/O: the caller gives the time).
//!
//! The seed's calibration: rotation sweeps at two or more translations,
//! the needle retracted, so every marker traces a circle about the axis;
//! then tip readings at several insertions at the home pose, so the needle
//! line and the insertion's zero are seen. Every motion is a linear ramp
//! at a share of the servo's speed limits, the needle is drawn back before
//! the robot turns or translates, and each move ends with a settle, so a
//! window opens only on a robot at rest where it should be. A sweep's
//! window is its whole turn (a circle needs no rotation values, only one
//! translation); a needle window is a hold at one depth.
//!
//! What a window records is the commanded joints: at rest the drives read
//! them, and a calibration made so is in the drives' own terms (the
//! robot's home is the drives' zero).

use robot_model::Workspace;

/// Which file a window's samples go to.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum WindowRole {
    /// Sweep `k` (0-based), at this translation (mm).
    Sweep {
        /// The sweep's index.
        index: usize,
        /// Its translation (mm).
        translation_mm: f64,
    },
    /// A needle depth at home.
    Needle {
        /// The insertion held (mm).
        insertion_mm: f64,
    },
}

/// A span of the timeline whose samples (by their acquisition time) are
/// recorded.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Window {
    /// When it opens (s from the plan's start).
    pub start_s: f64,
    /// When it closes (s).
    pub end_s: f64,
    /// What it records.
    pub role: WindowRole,
}

/// One linear ramp of the joints (translation mm, rotation rad, insertion
/// mm), then a hold until `end_s`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Ramp {
    start_s: f64,
    ramp_end_s: f64,
    end_s: f64,
    from: [f64; 3],
    to: [f64; 3],
}

/// How the calibration moves.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionOptions {
    /// Rotation sweeps, spread over the translation range (≥ 2).
    pub sweeps: usize,
    /// Needle depths, spread over the insertion range (≥ 2).
    pub depths: usize,
    /// The arc each sweep turns through, centred on home (rad): the
    /// robot's mechanical range, which may exceed the workspace's (a
    /// calibration is made without a patient). `None`: the workspace's
    /// rotation range. A wider arc fits the axis better: 53° gave 0.41°
    /// of axis error on the synthetic robot, 90° 0.09° (docs/design.md §11).
    pub arc_rad: Option<f64>,
    /// The servo's fastest translation and insertion (mm/s).
    pub max_speed_mm_s: f64,
    /// Its fastest rotation (°/s).
    pub max_speed_deg_s: f64,
    /// The share of those speeds the moves use (0–1].
    pub speed_share: f64,
    /// How fast a sweep turns (°/s): slow enough for the tracker to see
    /// the circle densely (at 10 Hz and 10 °/s, a reading a degree).
    pub sweep_deg_s: f64,
    /// Rest after each move before a window opens (s): the drives' lag and
    /// the joints' behind them.
    pub settle_s: f64,
    /// How long each needle depth is held and recorded (s).
    pub needle_hold_s: f64,
}

impl Default for MotionOptions {
    fn default() -> Self {
        Self {
            sweeps: 3,
            depths: 5,
            arc_rad: None,
            max_speed_mm_s: 10.0,
            max_speed_deg_s: 20.0,
            speed_share: 0.5,
            sweep_deg_s: 10.0,
            settle_s: 0.5,
            needle_hold_s: 1.0,
        }
    }
}

/// A plan that cannot be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MotionError {
    /// An option out of its range.
    #[error("{option} {value}: {must}")]
    Option {
        /// The option's name.
        option: &'static str,
        /// Its value.
        value: f64,
        /// What it must be.
        must: &'static str,
    },
    /// The workspace leaves no room for the motions.
    #[error("the workspace {0}")]
    Workspace(String),
}

/// The calibration's timeline.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationMotion {
    ramps: Vec<Ramp>,
    /// The windows, in time order.
    pub windows: Vec<Window>,
}

impl CalibrationMotion {
    /// The plan from the drives at `start` (mm, rad, mm) inside `workspace`.
    pub fn plan(
        start: [f64; 3],
        workspace: &Workspace,
        options: &MotionOptions,
    ) -> Result<Self, MotionError> {
        check(options)?;
        let (t, r, l) = (
            &workspace.translation_mm,
            &workspace.rotation_rad,
            &workspace.insertion_mm,
        );
        if t.hi() - t.lo() < 1.0 || r.hi() - r.lo() < 5f64.to_radians() || l.hi() - l.lo() < 1.0 {
            return Err(MotionError::Workspace(format!(
                "spans translation {:.1}–{:.1} mm, rotation {:.1}–{:.1}°, insertion {:.1}–{:.1} mm: a calibration needs at least 1 mm, 5° and 1 mm",
                t.lo(),
                t.hi(),
                r.lo().to_degrees(),
                r.hi().to_degrees(),
                l.lo(),
                l.hi()
            )));
        }
        let (turn_lo, turn_hi) = options
            .arc_rad
            .map_or((r.lo(), r.hi()), |arc| (-arc / 2.0, arc / 2.0));
        if !(t.contains(0.0) && r.contains(0.0)) {
            return Err(MotionError::Workspace(
                "leaves out home (translation 0, rotation 0), where the needle is read".into(),
            ));
        }
        let mut plan = Planner {
            options: *options,
            at: start,
            now_s: 0.0,
            ramps: Vec::new(),
            windows: Vec::new(),
        };
        let retracted = l.lo();
        plan.move_to([start[0], start[1], retracted]);
        let spread =
            |lo: f64, hi: f64, n: usize, k: usize| lo + (hi - lo) * k as f64 / (n - 1) as f64;
        for k in 0..options.sweeps {
            let translation_mm = spread(t.lo(), t.hi(), options.sweeps, k);
            let (from, to) = if k % 2 == 0 {
                (turn_lo, turn_hi)
            } else {
                (turn_hi, turn_lo)
            };
            plan.move_to([translation_mm, from, retracted]);
            plan.sweep(
                [translation_mm, to, retracted],
                WindowRole::Sweep {
                    index: k,
                    translation_mm,
                },
            );
        }
        plan.move_to([0.0, 0.0, retracted]);
        for k in 0..options.depths {
            let insertion_mm = spread(l.lo(), l.hi(), options.depths, k);
            plan.move_to([0.0, 0.0, insertion_mm]);
            plan.hold(WindowRole::Needle { insertion_mm });
        }
        plan.move_to([0.0, 0.0, retracted]);
        Ok(Self {
            ramps: plan.ramps,
            windows: plan.windows,
        })
    }

    /// The setpoint at `t_s` (s from the start): where the ramp in hand is
    /// then, the last one's end after the plan.
    pub fn setpoint_at(&self, t_s: f64) -> [f64; 3] {
        let Some(ramp) = self
            .ramps
            .iter()
            .find(|r| t_s < r.end_s)
            .or(self.ramps.last())
        else {
            return [0.0; 3];
        };
        let span = ramp.ramp_end_s - ramp.start_s;
        let f = if span > 0.0 {
            ((t_s - ramp.start_s) / span).clamp(0.0, 1.0)
        } else {
            1.0
        };
        std::array::from_fn(|j| ramp.from[j] + f * (ramp.to[j] - ramp.from[j]))
    }

    /// How long the plan lasts (s).
    pub fn duration_s(&self) -> f64 {
        self.ramps.last().map_or(0.0, |r| r.end_s)
    }

    /// The window a sample acquired at `t_s` belongs to, if any.
    pub fn window_at(&self, t_s: f64) -> Option<&Window> {
        self.windows
            .iter()
            .find(|w| (w.start_s..=w.end_s).contains(&t_s))
    }
}

fn check(o: &MotionOptions) -> Result<(), MotionError> {
    let bad = |option, value: f64, must| {
        Err(MotionError::Option {
            option,
            value,
            must,
        })
    };
    if o.sweeps < 2 {
        return bad(
            "sweeps",
            o.sweeps as f64,
            "a calibration needs two sweeps or more",
        );
    }
    if o.depths < 2 {
        return bad(
            "depths",
            o.depths as f64,
            "the needle line needs two depths or more",
        );
    }
    for (option, value) in [
        ("max_speed_mm_s", o.max_speed_mm_s),
        ("max_speed_deg_s", o.max_speed_deg_s),
        ("sweep_deg_s", o.sweep_deg_s),
        ("needle_hold_s", o.needle_hold_s),
    ] {
        if !(value.is_finite() && value > 0.0) {
            return bad(option, value, "must be > 0");
        }
    }
    if let Some(arc) = o.arc_rad {
        if !(arc.is_finite() && arc >= 5f64.to_radians() && arc <= std::f64::consts::TAU) {
            return bad("arc_deg", arc.to_degrees(), "must lie in 5–360°");
        }
    }
    if !(o.speed_share > 0.0 && o.speed_share <= 1.0) {
        return bad("speed_share", o.speed_share, "must lie in (0, 1]");
    }
    if !(o.settle_s.is_finite() && o.settle_s >= 0.0) {
        return bad("settle_s", o.settle_s, "must be ≥ 0");
    }
    Ok(())
}

struct Planner {
    options: MotionOptions,
    at: [f64; 3],
    now_s: f64,
    ramps: Vec<Ramp>,
    windows: Vec<Window>,
}

impl Planner {
    /// A ramp to `to` at the speeds' share, `rest_s` of hold after it.
    fn ramp(&mut self, to: [f64; 3], speeds: [f64; 3], rest_s: f64) -> (f64, f64) {
        let ramp_s = (0..3)
            .map(|j| (to[j] - self.at[j]).abs() / speeds[j])
            .fold(0.0, f64::max);
        let start_s = self.now_s;
        let ramp_end_s = start_s + ramp_s;
        self.ramps.push(Ramp {
            start_s,
            ramp_end_s,
            end_s: ramp_end_s + rest_s,
            from: self.at,
            to,
        });
        self.at = to;
        self.now_s = ramp_end_s + rest_s;
        (start_s, ramp_end_s)
    }

    fn move_to(&mut self, to: [f64; 3]) {
        let o = self.options;
        let linear = o.max_speed_mm_s * o.speed_share;
        let angular = (o.max_speed_deg_s * o.speed_share).to_radians();
        self.ramp(to, [linear, angular, linear], o.settle_s);
    }

    fn sweep(&mut self, to: [f64; 3], role: WindowRole) {
        let angular = self.options.sweep_deg_s.to_radians();
        let (start_s, end_s) = self.ramp(
            to,
            [f64::INFINITY, angular, f64::INFINITY],
            self.options.settle_s,
        );
        self.windows.push(Window {
            start_s,
            end_s,
            role,
        });
    }

    fn hold(&mut self, role: WindowRole) {
        let start_s = self.now_s;
        let end_s = start_s + self.options.needle_hold_s;
        self.ramp(self.at, [1.0; 3], self.options.needle_hold_s);
        self.windows.push(Window {
            start_s,
            end_s,
            role,
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use robot_model::RobotConfig;

    fn workspace() -> Workspace {
        *RobotConfig::default().robot().expect("robot").workspace()
    }

    #[test]
    fn the_plan_sweeps_each_translation_then_reads_the_needle_at_home() {
        let w = workspace();
        let plan =
            CalibrationMotion::plan([5.0, 0.1, 60.0], &w, &MotionOptions::default()).expect("plan");
        let sweeps: Vec<f64> = plan
            .windows
            .iter()
            .filter_map(|w| match w.role {
                WindowRole::Sweep { translation_mm, .. } => Some(translation_mm),
                WindowRole::Needle { .. } => None,
            })
            .collect();
        assert_eq!(sweeps, [w.translation_mm.lo(), 20.0, w.translation_mm.hi()]);
        let depths = plan
            .windows
            .iter()
            .filter(|w| matches!(w.role, WindowRole::Needle { .. }))
            .count();
        assert_eq!(depths, 5);
        // The needle comes back first, before anything turns or moves.
        let first = plan.setpoint_at(0.0);
        assert_eq!(first, [5.0, 0.1, 60.0]);
        let retracted = plan.setpoint_at(plan.ramps[0].ramp_end_s);
        assert_eq!(retracted, [5.0, 0.1, w.insertion_mm.lo()]);
        // Within a sweep the translation holds and the rotation turns end to end.
        let s = plan.windows[1];
        let (a, b) = (plan.setpoint_at(s.start_s), plan.setpoint_at(s.end_s));
        assert_eq!((a[0], b[0]), (20.0, 20.0));
        assert!(
            (a[1] - w.rotation_rad.hi()).abs() < 1e-12
                && (b[1] - w.rotation_rad.lo()).abs() < 1e-12
        );
        // A needle window holds its depth at home, and the plan ends retracted.
        let n = plan
            .windows
            .iter()
            .find(|w| matches!(w.role, WindowRole::Needle { .. }))
            .expect("needle");
        let WindowRole::Needle { insertion_mm } = n.role else {
            unreachable!()
        };
        assert_eq!(
            plan.setpoint_at((n.start_s + n.end_s) / 2.0),
            [0.0, 0.0, insertion_mm]
        );
        assert_eq!(
            plan.setpoint_at(plan.duration_s() + 1.0),
            [0.0, 0.0, w.insertion_mm.lo()]
        );
        // Windows never overlap, and each is a robot at rest or sweeping.
        for pair in plan.windows.windows(2) {
            assert!(pair[0].end_s < pair[1].start_s);
        }
        assert!(
            plan.window_at(n.start_s + 0.01)
                .is_some_and(|w| w.role == n.role)
        );
    }

    #[test]
    fn bad_options_and_a_workspace_without_home_are_refused_by_name() {
        let w = workspace();
        let o = MotionOptions {
            sweeps: 1,
            ..MotionOptions::default()
        };
        let e = CalibrationMotion::plan([0.0; 3], &w, &o).unwrap_err();
        assert!(e.to_string().starts_with("sweeps 1"), "{e}");
        let o = MotionOptions {
            speed_share: 0.0,
            ..MotionOptions::default()
        };
        assert!(
            CalibrationMotion::plan([0.0; 3], &w, &o)
                .unwrap_err()
                .to_string()
                .contains("speed_share")
        );
        let config = RobotConfig {
            limits: robot_model::JointLimitsDeg {
                translation_mm: Some([5.0, 40.0]),
                ..robot_model::JointLimitsDeg::default()
            },
            ..RobotConfig::default()
        };
        let w = *config.robot().expect("robot").workspace();
        let e =
            CalibrationMotion::plan([5.0, 0.0, 30.0], &w, &MotionOptions::default()).unwrap_err();
        assert!(e.to_string().contains("home"), "{e}");
    }
}
