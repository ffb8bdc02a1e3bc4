//! Plain numeric CSV, line by line, with exact line numbers.
//!
//! The csv crate's record positions skip blank lines (a record on line 3 is
//! reported as line 2), and an error must point at the right line; the files
//! this crate reads are numeric with no quoting, so splitting on commas is
//! the whole format.

use std::io::{BufRead, BufReader, Read};

/// Longest line read (bytes): a feed row of 8 markers, tip and joints is
/// under 500; anything near this is not a feed, and is not buffered whole.
pub(crate) const MAX_LINE_BYTES: u64 = 64 * 1024;

/// The lines of a CSV text.
pub(crate) struct CsvLines<R: Read> {
    reader: BufReader<R>,
    line_number: u64,
    line: String,
}

impl<R: Read> CsvLines<R> {
    pub(crate) fn new(reader: R) -> Self {
        Self {
            reader: BufReader::new(reader),
            line_number: 0,
            line: String::new(),
        }
    }

    /// The 1-based number of the line last read (0 before the first).
    pub(crate) fn line_number(&self) -> u64 {
        self.line_number
    }

    /// The trimmed cells of the next non-blank line; `None` at the end.
    pub(crate) fn next_cells(&mut self) -> std::io::Result<Option<Vec<String>>> {
        loop {
            self.line.clear();
            let read = (&mut self.reader)
                .take(MAX_LINE_BYTES + 1)
                .read_line(&mut self.line)?;
            self.line_number += 1;
            if read as u64 > MAX_LINE_BYTES {
                return Err(std::io::Error::new(
                    std::io::ErrorKind::InvalidData,
                    format!("line longer than {MAX_LINE_BYTES} bytes"),
                ));
            }
            if read == 0 {
                return Ok(None);
            }
            if !self.line.trim().is_empty() {
                break;
            }
        }
        Ok(Some(
            self.line
                .trim_end_matches(['\n', '\r'])
                .split(',')
                .map(|c| c.trim().to_string())
                .collect(),
        ))
    }
}
