//! Who may command the robot over a network (`[security]`): the operators,
//! by their client certificates' subjects. Every other certificate the
//! client CA signed is a viewer (design §12; `transport::tls` matches
//! them).

use serde::{Deserialize, Serialize};

use crate::SettingError;

/// The operators' certificate subjects.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SecurityConfig {
    /// `"CN=…"`: a client certificate whose subject's common name is one
    /// of these may command; none by default, so that a CA's every
    /// certificate is a viewer until an operator is named.
    pub operators: Vec<String>,
}

impl SecurityConfig {
    /// Refuses an entry that names no common name, or one named twice.
    pub fn check(&self) -> Result<(), SettingError> {
        for (i, entry) in self.operators.iter().enumerate() {
            let invalid = |reason: String| SettingError {
                field: "security.operators",
                reason,
            };
            let Some(name) = entry.strip_prefix("CN=") else {
                return Err(invalid(format!(
                    "entry {} `{entry}` is not `CN=<common name>`",
                    i + 1
                )));
            };
            if name.trim().is_empty() || name.trim() != name {
                return Err(invalid(format!(
                    "entry {} `{entry}`: the common name is empty or starts or ends with a space",
                    i + 1
                )));
            }
            if self.operators[..i].contains(entry) {
                return Err(invalid(format!("entry {} `{entry}` is named twice", i + 1)));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn operators(entries: &[&str]) -> SecurityConfig {
        SecurityConfig {
            operators: entries.iter().map(|e| e.to_string()).collect(),
        }
    }

    #[test]
    fn common_names_are_taken() {
        operators(&["CN=Dr. Tuncali", "CN=Console 2"])
            .check()
            .unwrap();
        SecurityConfig::default().check().unwrap();
    }

    #[test]
    fn entries_that_name_no_one_are_refused_by_position() {
        for (entries, says) in [
            (
                &["Dr. Tuncali"][..],
                "entry 1 `Dr. Tuncali` is not `CN=<common name>`",
            ),
            (
                &["CN=a", "CN="][..],
                "entry 2 `CN=`: the common name is empty",
            ),
            (&["CN=a", "CN=a"][..], "entry 2 `CN=a` is named twice"),
        ] {
            let e = operators(entries).check().unwrap_err();
            assert_eq!(e.field, "security.operators");
            assert!(e.reason.starts_with(says), "{}", e.reason);
        }
    }
}
