//! Turning `--left` / `--right` (files, folders or globs) into stereo pairs.

use std::path::{Component, Path, PathBuf};

use anyhow::{bail, Context, Result};
use mcstereo::io::pairing::{pair_by_name, Pairing, Side, Unpaired, View};

/// One side's inputs: the root their names are taken below, and a file (its
/// folder as the root), every image in a folder (the folder), or a glob's
/// files (the glob's leading folders without a wildcard), sorted by name.
struct Inputs {
    root: PathBuf,
    files: Vec<PathBuf>,
    single_file: bool,
}

impl Inputs {
    fn side(&self) -> Side<'_> {
        Side {
            root: &self.root,
            files: &self.files,
        }
    }
}

/// Unpaired images listed one per line before the error; more are counted.
const LISTED_UNPAIRED: usize = 5;

fn expand(arg: &str, side: &str) -> Result<Inputs> {
    let path = Path::new(arg);
    let (root, mut files, single_file) = if path.is_dir() {
        (path.to_path_buf(), folder_images(path, arg, side)?, false)
    } else if path.exists() {
        let root = path.parent().unwrap_or(Path::new("")).to_path_buf();
        (root, vec![path.to_path_buf()], true)
    } else if arg.contains(['*', '?', '[']) {
        let files = glob::glob(arg)
            .with_context(|| format!("--{side} {arg}: invalid glob pattern"))?
            .filter_map(|p| p.ok())
            .filter(|p| p.is_file())
            .collect();
        (glob_root(path), files, false)
    } else {
        bail!("--{side} {arg}: no such file or folder");
    };
    if files.is_empty() {
        bail!("--{side} {arg}: matches no images");
    }
    files.sort();
    Ok(Inputs {
        root,
        files,
        single_file,
    })
}

fn folder_images(path: &Path, arg: &str, side: &str) -> Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    for entry in std::fs::read_dir(path)
        .with_context(|| format!("--{side} {arg}: cannot read the folder"))?
    {
        let p = entry
            .with_context(|| format!("--{side} {arg}: cannot read the folder"))?
            .path();
        if p.is_file() && mcstereo::io::is_input_image(&p) {
            files.push(p);
        }
    }
    Ok(files)
}

/// The folders of `pattern` before its first component with a wildcard.
fn glob_root(pattern: &Path) -> PathBuf {
    pattern
        .components()
        .take_while(|c| !c.as_os_str().to_string_lossy().contains(['*', '?', '[']))
        .filter(|c| !matches!(c, Component::CurDir))
        .collect()
}

/// Pairs left and right inputs by name (see [`mcstereo::io::pairing`]); two
/// single files are one pair whatever their names. Unpaired images are listed
/// through `say` (the binary's stderr: this file is also compiled into a fuzz
/// target, which has no stderr module), and are an error unless `allow_unpaired`.
pub fn pair(
    left: &str,
    right: &str,
    allow_unpaired: bool,
    say: &mut dyn FnMut(&str) -> Result<()>,
) -> Result<Vec<(PathBuf, PathBuf)>> {
    let (l, r) = (expand(left, "left")?, expand(right, "right")?);
    if l.single_file && r.single_file {
        return Ok(l.files.into_iter().zip(r.files).collect());
    }
    let Pairing { pairs, unpaired } = pair_by_name(l.side(), r.side())?;
    if unpaired.is_empty() {
        return Ok(pairs);
    }
    list_unpaired(&unpaired, say)?;
    let counts = unpaired_counts(&unpaired, pairs.len());
    let matched = match pairs.len() {
        1 => "the 1 matched pair".to_string(),
        n => format!("the {n} matched pairs"),
    };
    if pairs.is_empty() {
        bail!("{counts}: no pair to run; see docs/cli.md for how names pair");
    }
    if !allow_unpaired {
        bail!("{counts}: add the missing images, or pass --allow-unpaired to run {matched} without them");
    }
    say(&format!(
        "note: {counts}; --allow-unpaired: running {matched}"
    ))?;
    Ok(pairs)
}

/// "3 images have no partner by name (1 of 4 --left, 2 of 5 --right)".
fn unpaired_counts(unpaired: &[Unpaired], pairs: usize) -> String {
    let lefts = unpaired.iter().filter(|u| u.view == View::Left).count();
    let rights = unpaired.len() - lefts;
    let images = match unpaired.len() {
        1 => "1 image has".to_string(),
        n => format!("{n} images have"),
    };
    format!(
        "{images} no partner by name ({lefts} of {} --left, {rights} of {} --right)",
        lefts + pairs,
        rights + pairs
    )
}

/// One line per unpaired image, the first [`LISTED_UNPAIRED`] of them, then a count.
fn list_unpaired(unpaired: &[Unpaired], say: &mut dyn FnMut(&str) -> Result<()>) -> Result<()> {
    for u in unpaired.iter().take(LISTED_UNPAIRED) {
        let (flag, other) = match u.view {
            View::Left => ("--left", "right"),
            View::Right => ("--right", "left"),
        };
        say(&format!(
            "{flag} {} has no {other} image (expected a name like {})",
            u.path.display(),
            u.expected.display()
        ))?;
    }
    if unpaired.len() > LISTED_UNPAIRED {
        say(&format!(
            "... and {} more images without a partner",
            unpaired.len() - LISTED_UNPAIRED
        ))?;
    }
    Ok(())
}

/// A `--pairs` list: one line of `columns` paths per pair, split as a shell
/// splits words (quotes and backslashes keep spaces in a path; a `#` that
/// starts a word comments out the rest of the line); the last `optional`
/// columns may be left out. Paths are relative to the list's folder. A UTF-8
/// byte-order mark (which some editors write) is skipped; a control character
/// (NUL, escape, a quoted tab...) in a path is refused here, before any model runs.
pub fn read_list(list: &Path, columns: &[&str], optional: usize) -> Result<Vec<Vec<PathBuf>>> {
    let text = mcstereo::io::read_text(list, mcstereo::io::MAX_TEXT_BYTES).context("--pairs")?;
    let text = text.strip_prefix('\u{feff}').unwrap_or(&text);
    let base = list.parent().unwrap_or(Path::new("."));
    let mut rows = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let Some(fields) = shlex::split(line) else {
            bail!(
                "--pairs {} line {}: a quote is not closed (or the line ends in a backslash)",
                list.display(),
                n + 1
            );
        };
        if fields.is_empty() {
            continue; // blank, or only a comment
        }
        if !(columns.len() - optional..=columns.len()).contains(&fields.len()) {
            bail!(
                "--pairs {} line {}: expected {}",
                list.display(),
                n + 1,
                columns.join(" ")
            );
        }
        refuse_control_characters(list, n + 1, &fields, columns)?;
        rows.push(fields.iter().map(|f| base.join(f)).collect());
    }
    if rows.is_empty() {
        bail!("--pairs {}: no pairs listed", list.display());
    }
    Ok(rows)
}

/// The output column, above all, must not reach the writer with a NUL in it
/// (which fails only after the model ran) or an escape (which a terminal runs).
fn refuse_control_characters(
    list: &Path,
    line: usize,
    fields: &[String],
    columns: &[&str],
) -> Result<()> {
    for (field, column) in fields.iter().zip(columns) {
        if let Some(c) = field.chars().find(|c| c.is_control()) {
            bail!(
                "--pairs {} line {line}: column {} holds a control character (U+{:04X}); paths with control characters are refused",
                list.display(),
                column.trim_matches(['[', ']']),
                u32::from(c)
            );
        }
    }
    Ok(())
}
