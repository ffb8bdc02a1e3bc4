//! The check every section of the robot configuration makes of its
//! numbers, and the error that names the field it refuses. Public for the
//! sections a crate above keeps (the simulator's `[plant]`), so that they
//! name their fields as these do.

/// A setting refused: its TOML path and what is wrong with its value.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("field `{field}`: {reason}")]
pub struct SettingError {
    /// TOML path of the field, e.g. `needle.image_every_s`.
    pub field: &'static str,
    /// What is wrong with it.
    pub reason: String,
}

/// Refuses the first of `fields` that `ok` refuses: its value "must
/// `must`".
pub fn require(
    fields: &[(&'static str, f64)],
    ok: impl Fn(f64) -> bool,
    must: &str,
) -> Result<(), SettingError> {
    match fields.iter().find(|(_, v)| !ok(*v)) {
        Some(&(field, value)) => Err(SettingError {
            field,
            reason: format!("{value} must {must}"),
        }),
        None => Ok(()),
    }
}

/// Each named field of a section with its TOML path, `section.field`, for
/// [`require`]: the path is made from the field's own name, so it cannot
/// drift from the field it names.
#[macro_export]
macro_rules! fields {
    ($section:literal, $of:expr, [$($field:ident),* $(,)?]) => {
        [$((concat!($section, ".", stringify!($field)), $of.$field)),*]
    };
}
pub use crate::fields;
