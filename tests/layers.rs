//! The library's layers, from the bottom: the leaves (errors, messages,
//! bounded reads, atomic writing, the test helpers) ← `model` (on the
//! `mcstereo-kernels` crate, which cannot use this one at all) ←
//! `checkpoint` ← `MCStereo` and its `Builder` ← `io`, `geometry`, `eval`,
//! `predict`, `verify` ← the binary (which sees only the public API). A
//! module may use its own layer and those below; this test reads every
//! `crate::X` of src/ outside tests and fails, naming file and line, on one
//! that runs back up.

use std::path::{Path, PathBuf};

/// Each top module of src/ and its layer, bottom first.
const LAYERS: &[(&str, usize)] = &[
    ("error", 0),
    ("message", 0),
    ("bounded_read", 0),
    ("atomic", 0),
    ("testing", 0),
    ("model", 1),
    ("checkpoint", 2),
    ("builder", 3),
    ("stereo", 3),
    ("io", 4),
    ("geometry", 4),
    ("eval", 4),
    ("predict", 4),
    ("verify", 4),
];

fn layer(module: &str) -> Option<usize> {
    LAYERS.iter().find(|(m, _)| *m == module).map(|&(_, l)| l)
}

#[test]
fn no_module_uses_a_layer_above_its_own() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut wrong = Vec::new();
    for file in library_files(&src) {
        let relative = file.strip_prefix(&src).unwrap();
        let module = top_module(relative);
        let Some(own) = layer(&module) else {
            wrong.push(format!(
                "src/{}: module {module} has no layer in LAYERS",
                relative.display()
            ));
            continue;
        };
        let text = std::fs::read_to_string(&file).unwrap();
        for (n, used) in crate_uses(&text) {
            match layer(&used) {
                Some(l) if l <= own => {}
                Some(l) => wrong.push(format!(
                    "src/{}:{n}: {module} (layer {own}) uses crate::{used} (layer {l})",
                    relative.display()
                )),
                None => wrong.push(format!(
                    "src/{}:{n}: crate::{used} has no layer in LAYERS",
                    relative.display()
                )),
            }
        }
    }
    assert!(
        wrong.is_empty(),
        "arrows back up the layers:\n{}",
        wrong.join("\n")
    );
}

/// The checker itself, on text it must flag and text it must pass.
#[test]
fn the_check_sees_uses_in_code_and_skips_comments_and_tests() {
    let text = "use crate::io::write_atomic;\n\
                // crate::verify in a comment\n\
                /// [`crate::predict`] in a doc comment\n\
                fn f() { crate::model::check_iters(1); }\n\
                #[cfg(test)]\n\
                mod tests {\n    use crate::eval;\n}\n\
                fn g() { crate::geometry::x(); }\n";
    let found: Vec<(usize, String)> = crate_uses(text);
    let expected = [(1, "io"), (4, "model"), (9, "geometry")].map(|(n, m)| (n, m.to_string()));
    assert_eq!(found, expected);
}

/// Every .rs file of the library: src/ without the binary (main.rs, cli/)
/// and the root that re-exports.
fn library_files(dir: &Path) -> Vec<PathBuf> {
    let mut files = Vec::new();
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            if !path.ends_with("cli") {
                files.extend(library_files(&path));
            }
        } else if path.extension().is_some_and(|e| e == "rs")
            && !path.ends_with("main.rs")
            && !path.ends_with("lib.rs")
        {
            files.push(path);
        }
    }
    files.sort();
    files
}

/// `model` for model/mod.rs and model/update.rs, `error` for error.rs.
fn top_module(relative: &Path) -> String {
    let first = relative.components().next().unwrap().as_os_str();
    let first = Path::new(first);
    first.file_stem().unwrap().to_string_lossy().into_owned()
}

/// (line, module) of every `crate::module` outside comments and the items
/// under `#[cfg(test)]`.
fn crate_uses(text: &str) -> Vec<(usize, String)> {
    let mut uses = Vec::new();
    // The indentation of the item under `#[cfg(test)]` being skipped.
    let mut test_indent: Option<String> = None;
    for (i, line) in text.lines().enumerate() {
        let code = line.trim_start();
        let indent = &line[..line.len() - code.len()];
        if let Some(item) = &test_indent {
            let closes = line == format!("{item}}}");
            let one_line = indent == item && !code.starts_with('#') && code.ends_with(';');
            if closes || one_line {
                test_indent = None;
            }
            continue;
        }
        if code.starts_with("#[cfg(test)]") {
            test_indent = Some(indent.to_string());
            continue;
        }
        if code.starts_with("//") {
            continue;
        }
        for (at, _) in code.match_indices("crate::") {
            let rest = &code[at + "crate::".len()..];
            let name: String = rest
                .chars()
                .take_while(|c| c.is_alphanumeric() || *c == '_')
                .collect();
            if !name.is_empty() {
                uses.push((i + 1, name));
            }
        }
    }
    uses
}
