//! Parsing helpers for command-line values the processes share.

/// Parses `X,Y,Z` (three numbers, commas, optional spaces) as given to
/// `--marker` and similar flags; the message says what was wrong.
///
/// ```
/// assert_eq!(formats::cli::parse_triple("-1.5, 2,3e1"), Ok([-1.5, 2.0, 30.0]));
/// assert!(formats::cli::parse_triple("1,2").is_err());
/// ```
pub fn parse_triple(text: &str) -> Result<[f64; 3], String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    let [x, y, z] = parts.as_slice() else {
        return Err(format!(
            "`{text}` has {} value(s); expected X,Y,Z",
            parts.len()
        ));
    };
    let number = |s: &str| {
        s.parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| format!("`{s}` in `{text}` is not a finite number"))
    };
    Ok([number(x)?, number(y)?, number(z)?])
}
