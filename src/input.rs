//! Reading input files: a size cap per kind of file, so that a path pointed at a device or a
//! huge file fails with a message instead of filling memory, and the rule that a refused file's
//! content is never echoed back (only short tokens that look like a name or a number are quoted).

use std::io::Read;
use std::path::Path;

/// The largest design file read (bytes).
pub const MAX_DESIGN_BYTES: u64 = 4 << 20;
/// The largest map or cycle table read (bytes).
pub const MAX_TABLE_BYTES: u64 = 64 << 20;
/// The largest summary or progress record read (bytes).
pub const MAX_RECORD_BYTES: u64 = 64 << 20;

/// The bytes of `path`, at most `max` of them; the error is the reason, without the content.
pub fn read_capped(path: &Path, max: u64) -> std::result::Result<Vec<u8>, String> {
    // Inputs are regular files: checked before the open, which on a FIFO would wait for a
    // writer forever, and a device has no end to cap.
    let m = std::fs::metadata(path).map_err(|e| e.to_string())?;
    if m.is_dir() {
        return Err("is a folder, not a file".into());
    }
    if !m.is_file() {
        return Err(format!(
            "is {}, not a regular file: inputs are read from regular files only (a device or a stream has no size to hold to the limit of {max} bytes)",
            crate::report::kind_of(&m.file_type())
        ));
    }
    let f = std::fs::File::open(path).map_err(|e| e.to_string())?;
    if let Ok(m) = f.metadata() {
        if m.is_dir() {
            return Err("is a folder, not a file".into());
        }
        if m.is_file() && m.len() > max {
            return Err(format!(
                "is {} bytes, over the limit of {} bytes for this kind of file",
                m.len(),
                max
            ));
        }
    }
    let mut bytes = Vec::new();
    f.take(max + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| e.to_string())?;
    if bytes.len() as u64 > max {
        return Err(format!(
            "holds more than the limit of {max} bytes for this kind of file (is it a device or a stream?)"
        ));
    }
    Ok(bytes)
}

/// [`read_capped`] as UTF-8 text.
pub fn read_text(path: &Path, max: u64) -> std::result::Result<String, String> {
    let bytes = read_capped(path, max)?;
    String::from_utf8(bytes).map_err(|e| {
        format!(
            "not UTF-8 text (invalid byte at offset {})",
            e.utf8_error().valid_up_to()
        )
    })
}

/// `token` itself when it looks like a column name, a key or a number (at most 32 printable
/// ASCII characters, no quotes or `=`), else `<N characters, not shown>`: an error about a file
/// that is not what it should be never prints that file's content.
pub fn shown(token: &str) -> String {
    let plain = token.len() <= 32
        && token
            .chars()
            .all(|c| (c.is_ascii_graphic() || c == ' ') && !"\"'`=".contains(c));
    if plain {
        token.to_string()
    } else {
        format!("<{} characters, not shown>", token.chars().count())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stream_is_cut_at_the_cap() {
        let e = read_capped(Path::new("/dev/zero"), 1000).unwrap_err();
        assert!(e.contains("limit of 1000 bytes"), "{e}");
        assert!(e.contains("character device"), "{e}");
    }

    #[test]
    fn only_name_like_tokens_are_quoted() {
        assert_eq!(shown("speed_kph"), "speed_kph");
        assert_eq!(shown("?"), "?");
        assert!(!shown("name = \"secret\"").contains("secret"));
    }
}
