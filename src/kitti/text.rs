//! Shared helpers for KITTI's whitespace and comma separated text formats.

use crate::error::{Error, ParseKind, Result};
use std::path::Path;

/// A cursor over one line's tokens that reports errors at `path:line`.
pub(crate) struct Fields<'a> {
    pub path: &'a Path,
    pub line: usize,
    pub tokens: Vec<&'a str>,
}

impl<'a> Fields<'a> {
    /// Splits `text` on whitespace, or on commas when `comma` is set.
    pub fn new(path: &'a Path, line: usize, text: &'a str, comma: bool) -> Self {
        let tokens = if comma {
            text.split(',').map(str::trim).collect()
        } else {
            text.split_whitespace().collect()
        };
        Self { path, line, tokens }
    }

    pub fn err(&self, kind: ParseKind) -> Error {
        Error::parse(self.path, self.line, kind)
    }

    pub fn expect_columns(&self, allowed: &[usize], min_extra: Option<usize>) -> Result<()> {
        let n = self.tokens.len();
        let ok = allowed.contains(&n) || min_extra.is_some_and(|m| n >= m);
        if ok {
            return Ok(());
        }
        let mut expected = allowed
            .iter()
            .map(usize::to_string)
            .collect::<Vec<_>>()
            .join(" or ");
        if let Some(m) = min_extra {
            expected.push_str(&format!(" (or {m} and more)"));
        }
        Err(self.err(ParseKind::ColumnCount { expected, found: n }))
    }

    /// The token at 0-based index `i`.
    pub fn str(&self, i: usize) -> &'a str {
        self.tokens.get(i).copied().unwrap_or("")
    }

    /// A finite f64 at 0-based index `i`.
    pub fn f64(&self, i: usize) -> Result<f64> {
        parse_f64(self.path, self.line, i + 1, self.str(i))
    }

    /// An integer at 0-based index `i`.
    pub fn i64(&self, i: usize) -> Result<i64> {
        let t = self.str(i);
        t.parse::<i64>().map_err(|_| {
            self.err(ParseKind::NotANumber {
                column: i + 1,
                token: t.to_string(),
            })
        })
    }

    /// An integer that may be written as a float with no fraction (`2.000000`).
    pub fn int_like(&self, i: usize) -> Result<i64> {
        if let Ok(v) = self.str(i).parse::<i64>() {
            return Ok(v);
        }
        let v = self.f64(i)?;
        if v.fract() != 0.0 || v.abs() > 1e15 {
            return Err(self.err(ParseKind::OutOfRange {
                column: i + 1,
                what: format!("{v} is not a whole number"),
            }));
        }
        Ok(v as i64)
    }

    pub fn frame(&self, i: usize) -> Result<u32> {
        let v = self.i64(i)?;
        u32::try_from(v).map_err(|_| {
            self.err(ParseKind::OutOfRange {
                column: i + 1,
                what: format!("frame {v} is negative or too large"),
            })
        })
    }
}

/// The largest magnitude a number of a text input may have. Far above any real value (pixels,
/// metres, degrees, scores), far enough below f64's limit that sums, squares and means of
/// such numbers stay finite: a number that does not fit is an error where it enters, not an
/// infinity in the tool's own output.
pub const MAX_MAGNITUDE: f64 = 1e9;

/// Parses a finite f64 within ±[`MAX_MAGNITUDE`], naming the column on failure.
pub(crate) fn parse_f64(path: &Path, line: usize, column: usize, token: &str) -> Result<f64> {
    match token.parse::<f64>() {
        Ok(v) if v.is_finite() && v.abs() > MAX_MAGNITUDE => Err(Error::parse(
            path,
            line,
            ParseKind::OutOfRange {
                column,
                what: format!("{token} is too large (numbers beyond ±1e9 are refused)"),
            },
        )),
        Ok(v) if v.is_finite() => Ok(v),
        Ok(_) => Err(Error::parse(
            path,
            line,
            ParseKind::NotFinite {
                column,
                token: token.to_string(),
            },
        )),
        Err(_) => Err(Error::parse(
            path,
            line,
            ParseKind::NotANumber {
                column,
                token: token.to_string(),
            },
        )),
    }
}

/// The non-blank lines of `text` with their 1-based numbers (a leading UTF-8 byte-order
/// mark, as Windows editors write, is not part of the first line).
pub(crate) fn lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.strip_prefix('\u{feff}')
        .unwrap_or(text)
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim_end_matches('\r')))
        .filter(|(_, l)| !l.trim().is_empty())
}
