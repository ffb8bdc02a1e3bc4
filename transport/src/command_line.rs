//! A child's command line from its own flags' type.
//!
//! The launcher fills in the child's clap struct (`controller::args::RunArgs`,
//! say) and [`flags_of`] writes the flags that parse back into it: each field
//! is written under the flag its clap definition names, so a flag renamed in
//! the child is followed, and one retyped or removed fails the launcher's
//! build, where a command line spelled by hand went on naming what no longer
//! was. [`round_trip`] is the check each child's tests make of its struct.
//!
//! Fields are read through serde (`Serialize`, fields under their Rust
//! names, which are clap's ids); a value enum serialises under its clap name
//! (`#[serde(rename_all = "kebab-case")]`), which the writer checks against
//! the flag's possible values. A value equal to its flag's default is not
//! written.

use clap::{ArgAction, Command};
use serde::Serialize;
use serde_json::Value;

/// Flags that cannot be written.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CommandLineError {
    /// The struct did not serialise to named fields.
    #[error("the flags do not serialise to named fields: {0}")]
    NotFields(String),
    /// A field with no flag of its id (a field serde names otherwise than
    /// clap).
    #[error("field `{0}`: no flag has that id")]
    NoFlag(String),
    /// A field whose value no flag can carry.
    #[error("field `{field}` (--{flag}): {reason}")]
    Unwritable {
        /// The field.
        field: String,
        /// Its flag.
        flag: String,
        /// Why.
        reason: String,
    },
}

/// The flags (no program, no subcommand) that a command of `T`'s flags
/// parses back into `args`.
pub fn flags_of<T: clap::Args + Serialize>(args: &T) -> Result<Vec<String>, CommandLineError> {
    command_line(&T::augment_args(Command::new("flags")), args)
}

/// The flags that `command` parses back into `args`, a struct of its
/// fields (flattened structs nested as they are in `args`).
pub fn command_line<T: Serialize>(
    command: &Command,
    args: &T,
) -> Result<Vec<String>, CommandLineError> {
    let value =
        serde_json::to_value(args).map_err(|e| CommandLineError::NotFields(e.to_string()))?;
    let mut fields = Vec::new();
    gather(value, &mut fields)?;
    if let Some((field, _)) = fields.iter().find(|(field, _)| {
        !command
            .get_arguments()
            .any(|a| a.get_id().as_str() == field)
    }) {
        return Err(CommandLineError::NoFlag(field.clone()));
    }
    // In the order the flags are defined, as `--help` lists them.
    let mut out = Vec::new();
    for arg in command.get_arguments() {
        if let Some((field, value)) = fields.iter().find(|(f, _)| f == arg.get_id().as_str()) {
            write_flag(arg, field, value, &mut out)?;
        }
    }
    Ok(out)
}

/// The fields of `value`, a struct, and of the structs flattened into it.
fn gather(value: Value, fields: &mut Vec<(String, Value)>) -> Result<(), CommandLineError> {
    let Value::Object(map) = value else {
        return Err(CommandLineError::NotFields(value.to_string()));
    };
    for (field, value) in map {
        if value.is_object() {
            gather(value, fields)?;
        } else {
            fields.push((field, value));
        }
    }
    Ok(())
}

fn write_flag(
    arg: &clap::Arg,
    field: &str,
    value: &Value,
    out: &mut Vec<String>,
) -> Result<(), CommandLineError> {
    let unwritable = |reason: String| CommandLineError::Unwritable {
        field: field.to_string(),
        flag: arg.get_long().unwrap_or_default().to_string(),
        reason,
    };
    let Some(long) = arg.get_long() else {
        return Err(unwritable("a positional argument".into()));
    };
    let scalar = |v: &Value| -> Result<String, CommandLineError> {
        let text = match v {
            Value::String(s) => s.clone(),
            Value::Number(n) => n.to_string(),
            Value::Bool(b) => b.to_string(),
            other => return Err(unwritable(format!("{other} is not one value"))),
        };
        let possible = arg.get_possible_values();
        if !possible.is_empty() && !possible.iter().any(|p| p.matches(&text, false)) {
            return Err(unwritable(format!(
                "`{text}` is none of its values ({})",
                possible
                    .iter()
                    .map(|p| p.get_name())
                    .collect::<Vec<_>>()
                    .join(", ")
            )));
        }
        Ok(text)
    };
    match (arg.get_action(), value) {
        (ArgAction::SetTrue, Value::Bool(true)) | (ArgAction::SetFalse, Value::Bool(false)) => {
            out.push(format!("--{long}"));
        }
        (ArgAction::SetTrue | ArgAction::SetFalse, Value::Bool(_)) => {}
        (ArgAction::SetTrue | ArgAction::SetFalse, other) => {
            return Err(unwritable(format!("{other} for a switch")));
        }
        (_, Value::Null) => {}
        (action, Value::Array(items)) => match (action, arg.get_value_delimiter()) {
            (_, _) if items.is_empty() => {}
            (_, Some(delimiter)) => {
                let joined: Result<Vec<String>, _> = items.iter().map(&scalar).collect();
                out.push(format!("--{long}={}", joined?.join(&delimiter.to_string())));
            }
            (ArgAction::Append, None) => {
                for item in items {
                    out.push(format!("--{long}={}", scalar(item)?));
                }
            }
            _ => return Err(unwritable("a list for a flag that takes one value".into())),
        },
        (_, v) => {
            let text = scalar(v)?;
            // A value that is the flag's default is left to it: the line
            // stays short, and a flag in conflict with another is not
            // written where only its default was meant.
            let is_default = match arg.get_default_values() {
                [default] => {
                    let default = default.to_string_lossy();
                    default == text
                        || matches!(
                            (default.parse::<f64>(), text.parse::<f64>()),
                            (Ok(a), Ok(b)) if a == b
                        )
                }
                _ => false,
            };
            if !is_default {
                out.push(format!("--{long}={text}"));
            }
        }
    }
    Ok(())
}

/// `T` as its flags' defaults make it, with `given` (the flags that have
/// none): the fields a launcher leaves to the child start from here, so
/// their defaults stay the child's.
pub fn parsed<T: clap::Args + clap::FromArgMatches>(given: &[&str]) -> Result<T, clap::Error> {
    let matches = T::augment_args(Command::new("flags"))
        .try_get_matches_from(std::iter::once("flags").chain(given.iter().copied()))?;
    T::from_arg_matches(&matches)
}

/// Whether `args` survives its command line: written by [`flags_of`] and
/// parsed back, it serialises as it did. Each child's tests call this on
/// its flags' struct, filled in, so a field the writer cannot carry (or a
/// value enum serialised under another name than clap's) fails there.
pub fn round_trip<T: clap::Args + clap::FromArgMatches + Serialize>(
    args: &T,
) -> Result<(), String> {
    let flags = flags_of(args).map_err(|e| e.to_string())?;
    let matches = T::augment_args(Command::new("flags"))
        .try_get_matches_from(std::iter::once("flags".to_string()).chain(flags.iter().cloned()))
        .map_err(|e| format!("{flags:?} do not parse: {e}"))?;
    let back = T::from_arg_matches(&matches).map_err(|e| format!("{flags:?}: {e}"))?;
    let (before, after) = (serde_json::to_value(args), serde_json::to_value(&back));
    match (before, after) {
        (Ok(a), Ok(b)) if a == b => Ok(()),
        (a, b) => Err(format!(
            "{flags:?} parse back otherwise: {a:?} became {b:?}"
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    #[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
    #[serde(rename_all = "kebab-case")]
    enum Mode {
        Fused,
        EncodersOnly,
    }

    #[derive(Debug, clap::Args, Serialize)]
    struct Inner {
        #[arg(long)]
        rate_hz: f64,
    }

    #[derive(Debug, clap::Args, Serialize)]
    struct Flags {
        #[arg(long)]
        calibration: PathBuf,
        #[arg(long)]
        targets: Option<PathBuf>,
        #[arg(long, value_enum, default_value_t = Mode::Fused)]
        servo: Mode,
        #[arg(long)]
        open_loop: bool,
        #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
        offset_ms: f64,
        #[arg(long = "fault")]
        faults: Vec<String>,
        #[arg(long, value_delimiter = ',')]
        markers: Vec<String>,
        #[command(flatten)]
        inner: Inner,
    }

    fn flags() -> Flags {
        Flags {
            calibration: "/run/cal.json".into(),
            targets: None,
            servo: Mode::EncodersOnly,
            open_loop: true,
            offset_ms: -5.5,
            faults: vec!["stall@2".into(), "limit@3".into()],
            markers: vec!["A".into(), "B".into()],
            inner: Inner { rate_hz: 10.0 },
        }
    }

    #[test]
    fn every_kind_of_flag_is_written_as_its_definition_names_it_and_parses_back() {
        let written = flags_of(&flags()).unwrap();
        assert_eq!(
            written,
            [
                "--calibration=/run/cal.json",
                "--servo=encoders-only",
                "--open-loop",
                "--offset-ms=-5.5",
                "--fault=stall@2",
                "--fault=limit@3",
                "--markers=A,B",
                "--rate-hz=10.0",
            ]
        );
        round_trip(&flags()).unwrap();
        let off = Flags {
            open_loop: false,
            faults: Vec::new(),
            ..flags()
        };
        round_trip(&off).unwrap();
        assert!(
            !flags_of(&off)
                .unwrap()
                .iter()
                .any(|f| f.starts_with("--open-loop"))
        );
    }

    #[test]
    fn a_field_clap_does_not_know_and_an_enum_under_another_name_are_refused_by_name() {
        #[derive(Serialize)]
        struct Renamed {
            calibration_file: String,
        }
        let command = <Flags as clap::Args>::augment_args(Command::new("flags"));
        assert_eq!(
            command_line(
                &command,
                &Renamed {
                    calibration_file: "x".into()
                }
            ),
            Err(CommandLineError::NoFlag("calibration_file".into()))
        );
        #[derive(Serialize)]
        struct WrongName {
            servo: &'static str,
        }
        let e = command_line(
            &command,
            &WrongName {
                servo: "EncodersOnly",
            },
        )
        .unwrap_err();
        assert!(
            e.to_string()
                .contains("`EncodersOnly` is none of its values"),
            "{e}"
        );
    }
}
