//! Open-loop action sequences read from a CSV file: one `a0,a1` per line, each in [-1, 1], no header.
//!
//! A bad line is an error naming its line number and what is wrong with it, so a hand-edited file is easy to fix.
//! Blank lines (e.g. a trailing newline) are skipped.

use std::path::Path;

/// A line that is not a legal action.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ActionFileError {
    #[error("cannot read action file {path}: {message}")]
    Read { path: String, message: String },
    #[error(
        "action file line {line}: {message} (got {text:?}; expected `a0,a1` with both in [-1, 1])"
    )]
    BadLine {
        line: usize,
        text: String,
        message: String,
    },
    #[error("action file {path} has no actions")]
    Empty { path: String },
}

/// Parses the text of an action file.
pub fn parse_actions(text: &str) -> Result<Vec<[f32; 2]>, ActionFileError> {
    let mut actions = Vec::new();
    for (index, raw) in text.lines().enumerate() {
        let line = index + 1;
        let trimmed = raw.trim();
        if trimmed.is_empty() {
            continue;
        }
        let bad = |message: String| ActionFileError::BadLine {
            line,
            text: raw.to_string(),
            message,
        };
        let fields: Vec<&str> = trimmed.split(',').map(str::trim).collect();
        if fields.len() != 2 {
            return Err(bad(format!("{} fields instead of 2", fields.len())));
        }
        let mut action = [0.0f32; 2];
        for (k, field) in fields.iter().enumerate() {
            let value: f32 = field
                .parse()
                .map_err(|_| bad(format!("a{k} = {field:?} is not a number")))?;
            if !value.is_finite() || !(-1.0..=1.0).contains(&value) {
                return Err(bad(format!("a{k} = {value} is outside [-1, 1]")));
            }
            action[k] = value;
        }
        actions.push(action);
    }
    Ok(actions)
}

/// Reads and parses an action file; an empty one is an error.
pub fn read_actions(path: &Path) -> Result<Vec<[f32; 2]>, ActionFileError> {
    let text = std::fs::read_to_string(path).map_err(|e| ActionFileError::Read {
        path: path.display().to_string(),
        message: e.to_string(),
    })?;
    let actions = parse_actions(&text)?;
    if actions.is_empty() {
        return Err(ActionFileError::Empty {
            path: path.display().to_string(),
        });
    }
    Ok(actions)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_lines_and_skips_blank_ones() {
        let actions = parse_actions("1,0\n -0.5 , 0.25\n\n0,-1\n").unwrap();
        assert_eq!(actions, vec![[1.0, 0.0], [-0.5, 0.25], [0.0, -1.0]]);
    }

    #[test]
    fn bad_lines_are_named_by_number() {
        let cases = [
            ("1,0\n0.5\n", 2, "1 fields"),
            ("1,0\n0,0\nx,0\n", 3, "not a number"),
            ("1.5,0\n", 1, "outside"),
            ("0,NaN\n", 1, "outside"),
            ("0,0,0\n", 1, "3 fields"),
        ];
        for (text, line, what) in cases {
            let err = parse_actions(text).unwrap_err();
            let message = err.to_string();
            assert!(
                matches!(err, ActionFileError::BadLine { line: l, .. } if l == line),
                "{text:?}: {message}"
            );
            assert!(
                message.contains(&format!("line {line}")) && message.contains(what),
                "{message}"
            );
        }
    }
}
