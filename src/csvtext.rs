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

/// The data rows of `text`. The error is the line and the CSV parser's message (none arises
/// from a `&str`: the parser's only errors are of UTF-8; kept for the callers' messages).
///
/// One `csv_core` reader serves every line, reset at each (a reader built per line costs more
/// than the parse: docs/PERFORMANCE.md "Loading").
pub fn rows(text: &str) -> Result<Vec<Row>, (u64, String)> {
    use csv_core::ReadRecordResult as R;
    let mut reader = csv_core::Reader::new();
    let mut out = vec![0u8; 1024];
    let mut ends = vec![0usize; 64];
    let mut rows = Vec::new();
    for (k, raw) in text.lines().enumerate() {
        let line = k as u64 + 1;
        let trimmed = raw.trim();
        if trimmed.is_empty() || trimmed.starts_with('#') {
            continue;
        }
        reader.reset();
        let mut input = trimmed.as_bytes();
        let (mut n_out, mut n_ends) = (0, 0);
        // A carriage return alone inside a line ends a record: each record is a row of the line.
        // An empty input after the line's bytes is the parser's end of input.
        loop {
            let (result, n_in, o, e) =
                reader.read_record(input, &mut out[n_out..], &mut ends[n_ends..]);
            input = &input[n_in..];
            n_out += o;
            n_ends += e;
            match result {
                R::InputEmpty => {}
                R::OutputFull => out.resize(out.len() * 2, 0),
                R::OutputEndsFull => ends.resize(ends.len() * 2, 0),
                R::Record => {
                    let mut cells = Vec::with_capacity(n_ends);
                    let mut start = 0;
                    for &end in &ends[..n_ends] {
                        let cell = std::str::from_utf8(&out[start..end])
                            .map_err(|e| (line, format!("invalid UTF-8: {e}")))?;
                        cells.push(cell.trim().to_string());
                        start = end;
                    }
                    rows.push(Row { line, cells });
                    (n_out, n_ends) = (0, 0);
                }
                R::End => break,
            }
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

    /// The reader built per line that `rows` replaced, as the reference of its rows.
    fn rows_per_line_reader(text: &str) -> Vec<Row> {
        let mut rows = Vec::new();
        for (k, raw) in text.lines().enumerate() {
            let trimmed = raw.trim();
            if trimmed.is_empty() || trimmed.starts_with('#') {
                continue;
            }
            let mut reader = csv::ReaderBuilder::new()
                .has_headers(false)
                .flexible(true)
                .trim(csv::Trim::All)
                .from_reader(trimmed.as_bytes());
            for record in reader.records() {
                rows.push(Row {
                    line: k as u64 + 1,
                    cells: record.unwrap().iter().map(str::to_string).collect(),
                });
            }
        }
        rows
    }

    #[test]
    fn one_reader_gives_the_rows_of_a_reader_per_line() {
        let long = format!("{},x\n", "9".repeat(5000));
        let many = format!("{}\n", vec!["1"; 300].join(","));
        for text in [
            "# c\n a , b \n1,2\r\n\n 3 ,\"4,5\"\n",
            "x,y\n,,\n1\n",
            "t,v\n0,\"5\n2\",0\n",
            "1,2\r3,4\n5\r\r6\n",
            "\"a\"\"b\",c\n\"\",\n \" q \" , r\n",
            "é, ü ,\u{a0}x\u{a0}\n",
            long.as_str(),
            many.as_str(),
        ] {
            assert_eq!(rows(text).unwrap(), rows_per_line_reader(text), "{text:?}");
        }
    }

    #[test]
    fn a_quote_does_not_run_onto_the_next_line() {
        let r = rows("t,v\n0,\"5\n2\",0\n").unwrap();
        assert_eq!(r.len(), 3);
        assert_eq!((r[1].line, cells(&r[1])), (2, vec!["0", "5"]));
        assert_eq!((r[2].line, r[2].cells.len()), (3, 2));
    }
}
