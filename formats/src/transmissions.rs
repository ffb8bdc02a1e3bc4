//! The drives' transmissions as a file gives them: what `registration
//! temporal-calibrate --json` printed, or a calibration `guidance
//! calibrate` measured. Read by the drive host's processes (the simulated
//! feed, the ROS bridge's drives), which apply them, and by the
//! controller, which predicts the bias left by their errors.

/// Why a transmissions file is refused.
#[derive(Debug, thiserror::Error)]
pub enum TransmissionsError {
    /// Not JSON (serde_json's message names the line and column).
    #[error("not JSON: {0}")]
    Json(String),
    /// A transmission with a field missing or of the wrong kind.
    #[error("{key}: {message}")]
    Field {
        /// Where the list is (`estimate.transmissions`, `timing.transmissions`).
        key: &'static str,
        /// What is wrong.
        message: String,
    },
    /// JSON, but neither file that holds transmissions.
    #[error(
        "no `estimate.transmissions` or `timing.transmissions` (expected the output of \
         `registration temporal-calibrate --json`, or a calibration `guidance calibrate` measured)"
    )]
    Missing,
    /// A transmission no drive has.
    #[error("{key}")]
    Invalid {
        /// Where the list is.
        key: &'static str,
        /// What is wrong.
        #[source]
        error: robot_model::TransmissionError,
    },
}

/// Each drive's transmission, by joint, from what `registration
/// temporal-calibrate --json` printed (`estimate.transmissions`) or from a
/// calibration file whose timing was measured (`timing.transmissions`).
pub fn transmissions_from_json(
    text: &str,
) -> Result<[Option<robot_model::Transmission>; 3], TransmissionsError> {
    let value: serde_json::Value =
        serde_json::from_str(text).map_err(|e| TransmissionsError::Json(e.to_string()))?;
    let (key, list) = [
        ("estimate", "estimate.transmissions"),
        ("timing", "timing.transmissions"),
    ]
    .into_iter()
    .find_map(|(section, key)| Some((key, value.get(section)?.get("transmissions")?)))
    .ok_or(TransmissionsError::Missing)?;
    let list: Vec<robot_model::Transmission> =
        serde_json::from_value(list.clone()).map_err(|e| TransmissionsError::Field {
            key,
            message: e.to_string(),
        })?;
    robot_model::transmissions_by_joint(&list)
        .map_err(|error| TransmissionsError::Invalid { key, error })
}

/// A transmissions file refused, named.
#[derive(Debug, thiserror::Error)]
pub enum TransmissionsFileError {
    /// It could not be read.
    #[error("cannot read {path}: {message}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        message: String,
    },
    /// It was read, and is not transmissions.
    #[error("{path}")]
    Content {
        /// The file.
        path: String,
        /// What is wrong.
        #[source]
        error: TransmissionsError,
    },
}

/// [`transmissions_from_json`] of the file at `path`; errors name the file.
pub fn read_transmissions_file(
    path: &std::path::Path,
) -> Result<[Option<robot_model::Transmission>; 3], TransmissionsFileError> {
    let name = || path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| TransmissionsFileError::Io {
        path: name(),
        message: e.to_string(),
    })?;
    transmissions_from_json(&text).map_err(|error| TransmissionsFileError::Content {
        path: name(),
        error,
    })
}

/// [`read_transmissions_file`] where a path is given; none for every
/// joint where not.
pub fn read_optional(
    path: Option<&std::path::Path>,
) -> Result<[Option<robot_model::Transmission>; 3], TransmissionsFileError> {
    path.map_or(Ok([None; 3]), read_transmissions_file)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_transmissions_file_is_read_by_joint_and_bad_ones_say_where() {
        let good = r#"{"estimate": {"delay_ms": 0.1, "transmissions": [
            {"joint": "rotation", "scale": 0.986, "scale_sigma": 0.0015,
             "offset": 1.02, "offset_sigma": 0.007, "backlash": 0.21, "backlash_sigma": 0.02}]}}"#;
        let t = transmissions_from_json(good).unwrap();
        assert!(t[0].is_none() && t[2].is_none());
        assert_eq!(t[1].map(|t| t.backlash), Some(Some(0.21)));
        let e = transmissions_from_json("{\"estimate\":").unwrap_err();
        assert!(e.to_string().contains("line 1"), "{e}");
        let e = transmissions_from_json(r#"{"delay_ms": 3}"#).unwrap_err();
        assert!(matches!(e, TransmissionsError::Missing), "{e}");
        // A calibration that holds them.
        let calibrated = good.replace("\"estimate\"", "\"timing\"");
        assert_eq!(transmissions_from_json(&calibrated).unwrap(), t);
        let e = transmissions_from_json(&calibrated.replace("\"scale\": 0.986", "\"scale\": -1"));
        assert!(
            e.unwrap_err()
                .to_string()
                .starts_with("timing.transmissions")
        );
        let e = transmissions_from_json(&good.replace("\"scale\": 0.986", "\"scale\": -1"));
        let e = e.unwrap_err();
        let chain = format!("{e}: {}", std::error::Error::source(&e).unwrap());
        assert_eq!(
            chain,
            "estimate.transmissions: rotation: scale = -1: a finite number > 0"
        );
        let e = transmissions_from_json(&good.replace("\"scale_sigma\": 0.0015,", ""));
        assert!(
            e.unwrap_err()
                .to_string()
                .contains("missing field `scale_sigma`")
        );
    }
}
