//! The README's Rust example is the crate's doctest: `cargo test --doc` runs the
//! example of `src/lib.rs`, and this test checks that the README shows that same
//! program, with the lines rustdoc hides (`# `, the fixture paths) left out.

use std::path::Path;

fn read(name: &str) -> String {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(name);
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The lines between the first line that is exactly `open` and the next "```".
fn fenced_block<'a>(lines: impl IntoIterator<Item = &'a str>, open: &str) -> Vec<&'a str> {
    let mut lines = lines.into_iter().skip_while(|l| *l != open);
    assert!(lines.next().is_some(), "no {open:?} block");
    lines.take_while(|l| *l != "```").collect()
}

/// A doc comment line as rustdoc sees it: `//! text` gives `text`.
fn doc_text(line: &str) -> Option<&str> {
    let text = line.strip_prefix("//!")?;
    Some(text.strip_prefix(' ').unwrap_or(text))
}

/// Whether rustdoc hides this line of an example (`# ` after any indentation).
fn hidden(line: &str) -> bool {
    let trimmed = line.trim_start();
    trimmed == "#" || trimmed.starts_with("# ")
}

#[test]
fn readme_rust_example_is_the_crate_doctest() {
    let readme = read("README.md");
    let shown = fenced_block(readme.lines(), "```rust");
    let lib = read("src/lib.rs");
    let doc: Vec<&str> = lib.lines().map_while(doc_text).collect();
    let doctest: Vec<&str> = fenced_block(doc, "```")
        .into_iter()
        .filter(|l| !hidden(l))
        .collect();
    assert!(!shown.is_empty(), "the README's ```rust block is empty");
    assert_eq!(
        shown.join("\n"),
        doctest.join("\n"),
        "README.md's ```rust block differs from the doctest of src/lib.rs (hidden lines removed)"
    );
}

/// The README is read before anything else and docs/performance.md is the
/// reference a reader looks a number up in: both stay short enough to read
/// whole (history goes to docs/journal/).
#[test]
fn readme_and_performance_reference_stay_short() {
    for (name, most) in [("README.md", 450), ("docs/performance.md", 300)] {
        let lines = read(name).lines().count();
        assert!(
            lines <= most,
            "{name} has {lines} lines, at most {most} are allowed"
        );
    }
}
