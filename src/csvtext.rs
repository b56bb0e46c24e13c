//! The CSV reader that maps (`maps.rs`) and drive cycles (`cycle.rs`) share: comment-aware and
//! line-exact, so that every message can name the file's own line.
//!
//! A line that is blank or starts with `#` (after trimming) is skipped; every other line is one
//! record, its cells trimmed. Quoting follows the `csv` crate within a line; a quoted cell does
//! not continue onto the next line.

/// One data line: its 1-based line number in the file (comment and blank lines counted) and its
/// trimmed cells.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Row {
    pub line: u64,
    pub cells: Vec<String>,
}

/// The data rows of `text`. The error is the line and the CSV parser's message.
pub fn rows(text: &str) -> Result<Vec<Row>, (u64, String)> {
    let mut rows = Vec::new();
    for (k, raw) in text.lines().enumerate() {
        let line = k as u64 + 1;
        let trimmed = raw.trim();
        if trimmed.is_empty() || trimmed.starts_with('#') {
            continue;
        }
        let mut reader = csv::ReaderBuilder::new()
            .has_headers(false)
            .flexible(true)
            .trim(csv::Trim::All)
            .from_reader(trimmed.as_bytes());
        // A carriage return alone inside a line ends a record: each record is a row of the line.
        for record in reader.records() {
            let record = record.map_err(|e| (line, e.to_string()))?;
            rows.push(Row {
                line,
                cells: record.iter().map(str::to_string).collect(),
            });
        }
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cells(r: &Row) -> Vec<&str> {
        r.cells.iter().map(String::as_str).collect()
    }

    #[test]
    fn comments_and_blank_lines_are_skipped_and_lines_kept() {
        let text = "# header comment\n\n  a , b \n\t# indented comment\n1,2\r\n\n 3 ,\"4,5\"\n";
        let r = rows(text).unwrap();
        assert_eq!(r.iter().map(|r| r.line).collect::<Vec<_>>(), vec![3, 5, 7]);
        assert_eq!(cells(&r[0]), vec!["a", "b"]);
        assert_eq!(cells(&r[1]), vec!["1", "2"]);
        assert_eq!(cells(&r[2]), vec!["3", "4,5"]);
    }

    #[test]
    fn ragged_and_empty_cells_are_kept_for_the_caller() {
        let r = rows("x,y\n,,\n1\n").unwrap();
        assert_eq!(cells(&r[1]), vec!["", "", ""]);
        assert_eq!((r[2].line, cells(&r[2])), (3, vec!["1"]));
        assert!(rows("# only\n\n").unwrap().is_empty());
    }

    #[test]
    fn a_quote_does_not_run_onto_the_next_line() {
        let r = rows("t,v\n0,\"5\n2\",0\n").unwrap();
        assert_eq!(r.len(), 3);
        assert_eq!((r[1].line, cells(&r[1])), (2, vec!["0", "5"]));
        assert_eq!((r[2].line, r[2].cells.len()), (3, 2));
    }
}
