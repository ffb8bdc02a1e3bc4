//! The gates that need the stream's history, not just one sample: time order
//! and marker jumps. Pure: the sample's own timestamp is the clock.
//!
//! Precedence, in `Registrar::register`: time order first; then what makes a
//! sample unusable on its own (non-finite, too few markers, degenerate, the
//! wrong marker count); then a jump; then the fit's quality (FRE, base
//! motion). A spike on one marker is thus named a jump, not a bad fit.

use nalgebra::Point3;
use robot_model::RegistrationConfig;
use shared_types::MAX_MARKERS;
use shared_types::wire::{MarkerSample, PoseStatus};

/// The last usable sample's markers, the jump gate's reference.
#[derive(Debug, Clone, Copy)]
struct Reference {
    t_ns: u64,
    markers: [Option<Point3<f64>>; MAX_MARKERS],
}

/// Refuses a sample whose timestamp goes backwards, or one of whose markers
/// jumped further than `max_marker_jump_mm` (plus what it can have travelled
/// at `max_marker_speed_mm_s`) from the last usable sample, within
/// `jump_window_ms` of it; after a longer gap there is no reference.
#[derive(Debug, Clone)]
pub struct StreamGate {
    max_jump_mm: f64,
    max_speed_mm_ns: f64,
    window_ns: u64,
    last_t_ns: Option<u64>,
    reference: Option<Reference>,
}

impl StreamGate {
    /// A gate with the configured bounds.
    pub fn new(config: &RegistrationConfig) -> Self {
        Self {
            max_jump_mm: config.max_marker_jump_mm,
            max_speed_mm_ns: config.max_marker_speed_mm_s / 1e9,
            window_ns: (config.jump_window_ms * 1e6) as u64,
            last_t_ns: None,
            reference: None,
        }
    }

    /// A gate with the same bounds and no history.
    pub fn new_like(other: &Self) -> Self {
        Self {
            last_t_ns: None,
            reference: None,
            ..other.clone()
        }
    }

    /// `TimeBackwards` if `sample` is older than the sample before it; a
    /// sample refused for its time does not move the time on.
    pub fn check_time(&mut self, sample: &MarkerSample) -> Option<PoseStatus> {
        let t = sample.source_t_ns;
        if self.last_t_ns.is_some_and(|last| t < last) {
            return Some(PoseStatus::TimeBackwards);
        }
        self.last_t_ns = Some(t);
        None
    }

    /// Whether a (finite) marker of `sample` is further than the gate from
    /// the same marker of the last usable sample, within the window.
    pub fn jumped(&self, sample: &MarkerSample) -> bool {
        let t = sample.source_t_ns;
        let Some(r) = self
            .reference
            .filter(|r| t.saturating_sub(r.t_ns) <= self.window_ns)
        else {
            return false;
        };
        let bound = self.max_jump_mm + self.max_speed_mm_ns * t.saturating_sub(r.t_ns) as f64;
        sample
            .markers()
            .zip(r.markers)
            .any(|(now, before)| match (now, before) {
                (Some(a), Some(b)) => {
                    a.coords.iter().all(|v| v.is_finite()) && (a - b).norm() > bound
                }
                _ => false,
            })
    }

    /// `sample` gave a usable pose: it becomes the reference.
    pub fn accept(&mut self, sample: &MarkerSample) {
        let mut markers = [None; MAX_MARKERS];
        for (slot, m) in markers.iter_mut().zip(sample.markers()) {
            *slot = m;
        }
        self.reference = Some(Reference {
            t_ns: sample.source_t_ns,
            markers,
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use formats::feed::{FeedSample, RecordedJoints};

    fn sample(t_ms: u64, first_x: f64) -> MarkerSample {
        let s = FeedSample {
            seq: t_ms,
            t_ns: t_ms * 1_000_000,
            markers: vec![
                Some(Point3::new(first_x, 0.0, 0.0)),
                Some(Point3::new(0.0, 10.0, 0.0)),
                None,
            ],
            tip: None,
            joints: RecordedJoints::default(),
        };
        s.to_wire(0).expect("fits")
    }

    #[test]
    fn time_going_backwards_is_refused_and_does_not_move_time() {
        let mut g = StreamGate::new(&RegistrationConfig::default());
        assert_eq!(g.check_time(&sample(10, 0.0)), None);
        assert_eq!(
            g.check_time(&sample(9, 0.0)),
            Some(PoseStatus::TimeBackwards)
        );
        assert_eq!(
            g.check_time(&sample(10, 0.0)),
            None,
            "equal times are not backwards"
        );
        assert_eq!(g.check_time(&sample(11, 0.0)), None);
    }

    #[test]
    fn a_jump_beyond_the_gate_and_the_travel_since_counts_within_the_window() {
        let mut g = StreamGate::new(&RegistrationConfig::default());
        assert!(!g.jumped(&sample(0, 0.0)), "no reference yet");
        g.accept(&sample(0, 0.0));
        // 5 mm, plus 400 mm/s for the time since the reference.
        assert!(!g.jumped(&sample(2, 5.7)));
        assert!(g.jumped(&sample(4, 6.7)));
        // 50 ms later a marker may have moved 20 mm more.
        assert!(!g.jumped(&sample(50, 24.0)));
        assert!(g.jumped(&sample(50, 26.0)));
        assert!(
            !g.jumped(&sample(4, f64::INFINITY)),
            "non-finite is not a jump"
        );
        // After the window there is no reference: the robot may have moved.
        assert!(!g.jumped(&sample(101, 9.0)));
    }
}
