//! How names and lists are shown in messages: control characters escaped, so
//! that a file named with a newline or an escape sequence cannot rewrite the
//! terminal, and long lists cut to their first items and a count, so that one
//! error stays one readable line.

use std::fmt::{self, Display, Write};

/// `value` as it displays, with every control character escaped the way
/// `ls --quoting-style=escape` shows it: `\n`, `\t` and the other C escapes,
/// `\033` (octal, per UTF-8 byte) for the rest, C1 controls included.
/// Backslashes are left alone, so that escaping an escaped text changes
/// nothing (a message escaped by the library and again by the CLI reads once).
#[derive(Debug, Clone, Copy)]
pub struct Escaped<T>(pub T);

impl<T: Display> Display for Escaped<T> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(EscapingWriter(f), "{}", self.0)
    }
}

/// Passes text through to a formatter, escaping control characters.
struct EscapingWriter<'a, 'b>(&'a mut fmt::Formatter<'b>);

impl Write for EscapingWriter<'_, '_> {
    fn write_str(&mut self, s: &str) -> fmt::Result {
        for c in s.chars() {
            match c {
                '\x07' => self.0.write_str("\\a")?,
                '\x08' => self.0.write_str("\\b")?,
                '\t' => self.0.write_str("\\t")?,
                '\n' => self.0.write_str("\\n")?,
                '\x0b' => self.0.write_str("\\v")?,
                '\x0c' => self.0.write_str("\\f")?,
                '\r' => self.0.write_str("\\r")?,
                c if c.is_control() => {
                    for byte in c.encode_utf8(&mut [0; 4]).bytes() {
                        write!(self.0, "\\{byte:03o}")?;
                    }
                }
                c => self.0.write_char(c)?,
            }
        }
        Ok(())
    }
}

/// How many items [`cut_list`] shows before the count of the rest.
pub const LISTED_ITEMS: usize = 10;

/// The first [`LISTED_ITEMS`] items joined by `separator`, then
/// ` and N more` for the rest, if any.
pub fn cut_list<T: Display>(items: &[T], separator: &str) -> String {
    let shown = items.len().min(LISTED_ITEMS);
    let mut text = String::new();
    for (i, item) in items[..shown].iter().enumerate() {
        if i > 0 {
            text.push_str(separator);
        }
        // Writing to a String cannot fail.
        let _ = write!(text, "{item}");
    }
    if items.len() > shown {
        let _ = write!(text, " and {} more", items.len() - shown);
    }
    text
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn control_characters_are_escaped_as_ls_does() {
        let name = "a\nb\tc\x1b[2Jd\re\x07\x7f\u{9b}f";
        assert_eq!(
            Escaped(name).to_string(),
            "a\\nb\\tc\\033[2Jd\\re\\a\\177\\302\\233f"
        );
        let path = std::path::Path::new("dir/évé\n.png");
        assert_eq!(Escaped(path.display()).to_string(), "dir/évé\\n.png");
    }

    #[test]
    fn escaping_twice_is_escaping_once() {
        let once = Escaped("x\x1by\\n").to_string();
        assert_eq!(once, "x\\033y\\n");
        assert_eq!(Escaped(&once).to_string(), once);
    }

    #[test]
    fn long_lists_are_cut_to_their_first_items_and_a_count() {
        let items: Vec<usize> = (0..20).collect();
        assert_eq!(
            cut_list(&items, ", "),
            "0, 1, 2, 3, 4, 5, 6, 7, 8, 9 and 10 more"
        );
        assert_eq!(
            cut_list(&items[..LISTED_ITEMS], "; "),
            "0; 1; 2; 3; 4; 5; 6; 7; 8; 9"
        );
        assert_eq!(cut_list::<&str>(&[], ", "), "");
    }
}
